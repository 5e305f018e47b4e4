//! Boreas calibration files (docs/design/boreas-format.md §7): 4×4 rigid transforms
//! `calib/T_a_b.txt` (p_a = T_a_b · p_b) and the Boreas-RT scalar
//! calibrations `calib/misc_calibrations.yaml`.

#![allow(non_snake_case)]

use nalgebra::{Isometry3, Matrix3, Matrix4, Rotation3, Translation3, UnitQuaternion, Vector3};

use crate::{Error, Result};

/// Tolerance on `RᵀR = I` and `det R = +1` when reading a transform.
pub const RIGID_TOLERANCE: f64 = 1e-3;
/// Tolerance on the last row `0 0 0 1`.
const LAST_ROW_TOLERANCE: f64 = 1e-6;

/// Parses a 4×4 whitespace-separated matrix (numpy `savetxt` style; blank
/// lines and `#` comments skipped) into a rigid transform.
///
/// Errors name `source_name` and the line: a row without 4 numbers, more or
/// fewer than 4 rows, a non-finite value, a last row other than `0 0 0 1`, or
/// a rotation block that is not a rotation (`RᵀR` differs from I by more than
/// 1e-3, or `det R` is not +1). The rotation is re-orthonormalised (nearest
/// rotation via SVD), since the real files carry ~1e-4 rounding.
pub fn parse_transform_txt(text: &str, source_name: &str) -> Result<Isometry3<f64>> {
    let mut m = Matrix4::<f64>::zeros();
    let mut rows = 0usize;
    for (idx, raw) in text.lines().enumerate() {
        let line_no = idx + 1;
        let line = raw.split('#').next().unwrap_or("").trim();
        if line.is_empty() {
            continue;
        }
        let at = Some(format!("line {line_no}"));
        if rows == 4 {
            return Err(Error::format(
                source_name,
                at,
                "a 4x4 transform has 4 rows, found a 5th",
            ));
        }
        let fields: Vec<&str> = line.split_whitespace().collect();
        if fields.len() != 4 {
            return Err(Error::format(
                source_name,
                at,
                format!("a 4x4 transform row has 4 numbers, found {}", fields.len()),
            ));
        }
        for (c, f) in fields.iter().enumerate() {
            let v: f64 = f.parse().map_err(|_| {
                Error::format(
                    source_name,
                    Some(format!("line {line_no}, column {}", c + 1)),
                    format!("`{f}` is not a number"),
                )
            })?;
            if !v.is_finite() {
                return Err(Error::format(
                    source_name,
                    Some(format!("line {line_no}, column {}", c + 1)),
                    format!("`{f}` is not finite"),
                ));
            }
            m[(rows, c)] = v;
        }
        rows += 1;
    }
    if rows != 4 {
        return Err(Error::format(
            source_name,
            Some(format!("line {}", text.lines().count())),
            format!("a 4x4 transform has 4 rows, found {rows}"),
        ));
    }
    let last = m.row(3);
    if (last[0].abs().max(last[1].abs()).max(last[2].abs())) > LAST_ROW_TOLERANCE
        || (last[3] - 1.0).abs() > LAST_ROW_TOLERANCE
    {
        return Err(Error::format(
            source_name,
            Some("row 4".into()),
            format!(
                "not a rigid transform: last row is [{} {} {} {}], expected [0 0 0 1]",
                last[0], last[1], last[2], last[3]
            ),
        ));
    }
    let r: Matrix3<f64> = m.fixed_view::<3, 3>(0, 0).into_owned();
    let ortho_err = (r.transpose() * r - Matrix3::identity()).abs().max();
    let det = r.determinant();
    if ortho_err > RIGID_TOLERANCE || (det - 1.0).abs() > RIGID_TOLERANCE {
        return Err(Error::format(
            source_name,
            Some("rows 1-3, columns 1-3".into()),
            format!(
                "not a rigid transform: rotation block has max |RᵀR − I| = {ortho_err:.3e} and det = {det:.6} (need RᵀR = I within {RIGID_TOLERANCE} and det = +1)"
            ),
        ));
    }
    let rot = nearest_rotation(&r);
    let t = Vector3::new(m[(0, 3)], m[(1, 3)], m[(2, 3)]);
    Ok(Isometry3::from_parts(
        Translation3::from(t),
        UnitQuaternion::from_rotation_matrix(&rot),
    ))
}

/// Nearest rotation (Frobenius norm) to an almost-rotation matrix: `U Vᵀ` of its SVD.
fn nearest_rotation(r: &Matrix3<f64>) -> Rotation3<f64> {
    let svd = r.svd(true, true);
    let (u, vt) = (svd.u.expect("u"), svd.v_t.expect("v_t"));
    let mut q = u * vt;
    if q.determinant() < 0.0 {
        // Cannot happen for det ≈ +1 input, kept for safety.
        let mut u2 = u;
        u2.column_mut(2).neg_mut();
        q = u2 * vt;
    }
    Rotation3::from_matrix_unchecked(q)
}

/// Writes `T` as a 4×4 whitespace-separated matrix, one row per line, in
/// shortest round-trip notation (parses back exactly up to the
/// quaternion-to-matrix conversion, ~1e-16).
pub fn write_transform_txt(T: &Isometry3<f64>, out: &mut String) {
    use std::fmt::Write;
    let m = T.to_homogeneous();
    for r in 0..4 {
        for c in 0..4 {
            if c > 0 {
                out.push(' ');
            }
            // Avoid "-0" for exact zeros.
            let v = if m[(r, c)] == 0.0 { 0.0 } else { m[(r, c)] };
            let _ = write!(out, "{v}");
        }
        out.push('\n');
    }
}

/// Boreas-RT scalar calibrations (`calib/misc_calibrations.yaml`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MiscCalibration {
    /// Additive radar range offset, m (`radar_offset`, default −0.31).
    pub radar_offset_m: f64,
    /// Doppler range-shift factor β, s (`radar_doppler_beta`, default 0.049;
    /// pyboreas calls it unitless).
    pub radar_doppler_beta_s: f64,
    /// Wheel radius, m (`wheel_radius`, default 0.34).
    pub wheel_radius_m: f64,
}

impl Default for MiscCalibration {
    fn default() -> Self {
        MiscCalibration {
            radar_offset_m: -0.31,
            radar_doppler_beta_s: 0.049,
            wheel_radius_m: 0.34,
        }
    }
}

/// Parses a flat `key: value` YAML file. Keys read: `radar_offset`,
/// `radar_doppler_beta`, `wheel_radius`; others are ignored, as are comments
/// (`#`), blank lines, document markers and indented or list lines (nested
/// values of unknown keys). Missing keys keep the defaults. A known key with
/// a value that is not a finite number is an error naming the line and key.
pub fn parse_misc_calibrations(text: &str, source_name: &str) -> Result<MiscCalibration> {
    let mut c = MiscCalibration::default();
    for (idx, raw) in text.lines().enumerate() {
        let line_no = idx + 1;
        if raw.starts_with([' ', '\t', '-']) && !raw.starts_with("---") {
            continue;
        }
        let line = strip_yaml_comment(raw).trim();
        if line.is_empty() || line == "---" || line == "..." {
            continue;
        }
        let Some((key, value)) = line.split_once(':') else {
            return Err(Error::format(
                source_name,
                Some(format!("line {line_no}")),
                format!("expected `key: value`, found `{line}`"),
            ));
        };
        let key = key.trim().trim_matches(['"', '\'']);
        let slot = match key {
            "radar_offset" => &mut c.radar_offset_m,
            "radar_doppler_beta" => &mut c.radar_doppler_beta_s,
            "wheel_radius" => &mut c.wheel_radius_m,
            _ => continue,
        };
        let value = value.trim().trim_matches(['"', '\'']);
        match value.parse::<f64>() {
            Ok(v) if v.is_finite() => *slot = v,
            _ => {
                return Err(Error::format(
                    source_name,
                    Some(format!("line {line_no}, key {key}")),
                    format!("`{value}` is not a finite number"),
                ));
            }
        }
    }
    Ok(c)
}

/// Removes a YAML comment: `#` at the start or after whitespace.
fn strip_yaml_comment(line: &str) -> &str {
    let b = line.as_bytes();
    for i in 0..b.len() {
        if b[i] == b'#' && (i == 0 || b[i - 1].is_ascii_whitespace()) {
            return &line[..i];
        }
    }
    line
}

/// Writes the three keys as flat YAML (parses back exactly).
pub fn write_misc_calibrations(c: &MiscCalibration, out: &mut String) {
    use std::fmt::Write;
    let _ = writeln!(out, "radar_offset: {}", c.radar_offset_m);
    let _ = writeln!(out, "radar_doppler_beta: {}", c.radar_doppler_beta_s);
    let _ = writeln!(out, "wheel_radius: {}", c.wheel_radius_m);
}

#[cfg(test)]
mod tests {
    use super::*;

    const OBJECTS_T_RADAR_LIDAR: &str = "9.992278543886063957e-01 3.928988437170594095e-02 0.000000000000000000e+00 0.000000000000000000e+00
3.928988437170594095e-02 -9.992278543886063957e-01 0.000000000000000000e+00 0.000000000000000000e+00
0.000000000000000000e+00 0.000000000000000000e+00 -1.000000000000000000e+00 2.099999999999999922e-01
0.000000000000000000e+00 0.000000000000000000e+00 0.000000000000000000e+00 1.000000000000000000e+00
";

    #[test]
    fn parses_and_round_trips() {
        let t = parse_transform_txt(OBJECTS_T_RADAR_LIDAR, "T_radar_lidar.txt").unwrap();
        assert!((t.translation.vector.z - 0.21).abs() < 1e-15);
        let mut s = String::new();
        write_transform_txt(&t, &mut s);
        let t2 = parse_transform_txt(&s, "again.txt").unwrap();
        assert!((t.to_homogeneous() - t2.to_homogeneous()).abs().max() < 1e-14);
    }

    #[test]
    fn rejects_non_rigid_and_non_4x4() {
        let scaled = OBJECTS_T_RADAR_LIDAR.replacen("9.992278543886063957e-01", "1.2", 1);
        let e = parse_transform_txt(&scaled, "T_bad.txt")
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("T_bad.txt") && e.contains("not a rigid transform"),
            "{e}"
        );
        let three_cols = "1 0 0\n0 1 0\n0 0 1\n";
        let e = parse_transform_txt(three_cols, "T_3.txt")
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("T_3.txt") && e.contains("line 1") && e.contains("found 3"),
            "{e}"
        );
        let reflect = "1 0 0 0\n0 1 0 0\n0 0 -1 0\n0 0 0 1\n";
        let e = parse_transform_txt(reflect, "T_r.txt")
            .unwrap_err()
            .to_string();
        assert!(e.contains("det"), "{e}");
        let last = "1 0 0 0\n0 1 0 0\n0 0 1 0\n0 0 1 1\n";
        let e = parse_transform_txt(last, "T_l.txt")
            .unwrap_err()
            .to_string();
        assert!(e.contains("last row"), "{e}");
    }

    #[test]
    fn misc_calibrations() {
        let text = "# Boreas-RT\nradar_offset: -0.25 # m\nwheel_radius: 0.35\nother:\n  - 1\nradar_doppler_beta: 0.05\n";
        let c = parse_misc_calibrations(text, "misc.yaml").unwrap();
        assert_eq!(
            c,
            MiscCalibration {
                radar_offset_m: -0.25,
                radar_doppler_beta_s: 0.05,
                wheel_radius_m: 0.35
            }
        );
        let mut s = String::new();
        write_misc_calibrations(&c, &mut s);
        assert_eq!(parse_misc_calibrations(&s, "w.yaml").unwrap(), c);
        assert_eq!(
            parse_misc_calibrations("", "e.yaml").unwrap(),
            MiscCalibration::default()
        );
        let e = parse_misc_calibrations("a: 1\nradar_offset: abc\n", "bad.yaml")
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("bad.yaml") && e.contains("line 2") && e.contains("radar_offset"),
            "{e}"
        );
    }
}
