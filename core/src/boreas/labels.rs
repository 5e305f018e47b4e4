//! Boreas 3D box label files (docs/design/boreas-format.md §8):
//! `<labelFolder>/<lidar_us>.txt`, one box per line,
//!
//! `uuid class l w h x y z rotation_z numPoints [score]`
//!
//! space-separated. `l, w, h` (m) are length, width, height; `x, y, z` (m)
//! the box centre in the lidar frame; `rotation_z` (rad) the yaw in the
//! pyboreas convention: the box rotation is `Cz_passive(yaw)`, so the length
//! axis in the lidar frame is `(cos yaw, −sin yaw, 0)`. `numPoints` may be
//! `None`; `score` is present in prediction files only.

use crate::{Error, Result};

/// One label line.
#[derive(Debug, Clone, PartialEq)]
pub struct BoreasLabel {
    /// Track id (consistent across frames); any token for detections.
    pub uuid: String,
    /// One of [`KNOWN_CLASSES`].
    pub class: String,
    /// Length, m (along the length axis).
    pub l: f64,
    /// Width, m.
    pub w: f64,
    /// Height, m.
    pub h: f64,
    /// Centre x, m, lidar frame.
    pub x: f64,
    /// Centre y, m, lidar frame.
    pub y: f64,
    /// Centre z, m, lidar frame.
    pub z: f64,
    /// Yaw, rad, pyboreas convention (length axis `(cos, −sin)`).
    pub rotation_z: f64,
    /// Lidar points in the box; `None` when the file says `None`.
    pub num_points: Option<u32>,
    /// Detection score in [0, 1]; `None` for reference labels.
    pub score: Option<f64>,
}

impl BoreasLabel {
    /// Unit length axis in the lidar x-y plane: `(cos yaw, −sin yaw)` (pyboreas convention).
    pub fn length_axis_lidar(&self) -> (f64, f64) {
        (self.rotation_z.cos(), -self.rotation_z.sin())
    }
}

/// The classes of Boreas objects (Misc = bus, truck, streetcar, train).
pub const KNOWN_CLASSES: [&str; 4] = ["Car", "Pedestrian", "Cyclist", "Misc"];

const FIELD_NAMES: [&str; 11] = [
    "uuid",
    "class",
    "l",
    "w",
    "h",
    "x",
    "y",
    "z",
    "rotation_z",
    "numPoints",
    "score",
];

/// Parses a label file. Blank lines are skipped; an empty file has no boxes.
///
/// Errors name `source_name`, the line and the field: a line without 10 or
/// 11 fields, an unknown class, a non-numeric or non-finite number, a
/// non-positive size, a bad `numPoints`, or a score outside [0, 1].
pub fn parse_label_file(text: &str, source_name: &str) -> Result<Vec<BoreasLabel>> {
    let mut labels = Vec::new();
    for (idx, raw) in text.lines().enumerate() {
        let line_no = idx + 1;
        let line = raw.trim();
        if line.is_empty() {
            continue;
        }
        let f: Vec<&str> = line.split_whitespace().collect();
        if f.len() != 10 && f.len() != 11 {
            return Err(Error::format(
                source_name,
                Some(format!("line {line_no}")),
                format!(
                    "expected 10 fields (uuid class l w h x y z rotation_z numPoints) or 11 (with score), found {}",
                    f.len()
                ),
            ));
        }
        let at = |k: usize| {
            Some(format!(
                "line {line_no}, field {} ({})",
                k + 1,
                FIELD_NAMES[k]
            ))
        };
        if !KNOWN_CLASSES.contains(&f[1]) {
            return Err(Error::format(
                source_name,
                at(1),
                format!(
                    "unknown class `{}`; expected one of {KNOWN_CLASSES:?}",
                    f[1]
                ),
            ));
        }
        let mut nums = [0.0f64; 7];
        for k in 2..9 {
            let v: f64 = f[k].parse().map_err(|_| {
                Error::format(source_name, at(k), format!("`{}` is not a number", f[k]))
            })?;
            if !v.is_finite() {
                return Err(Error::format(
                    source_name,
                    at(k),
                    format!("`{}` is not finite", f[k]),
                ));
            }
            if k <= 4 && v <= 0.0 {
                return Err(Error::format(
                    source_name,
                    at(k),
                    format!("box size must be positive, got {}", f[k]),
                ));
            }
            nums[k - 2] = v;
        }
        let num_points = if f[9] == "None" {
            None
        } else {
            Some(f[9].parse::<u32>().map_err(|_| {
                Error::format(
                    source_name,
                    at(9),
                    format!("`{}` is neither a non-negative integer nor `None`", f[9]),
                )
            })?)
        };
        let score = match f.get(10) {
            None => None,
            Some(s) => {
                let v: f64 = s.parse().map_err(|_| {
                    Error::format(source_name, at(10), format!("`{s}` is not a number"))
                })?;
                if !(0.0..=1.0).contains(&v) {
                    return Err(Error::format(
                        source_name,
                        at(10),
                        format!("score must be in [0, 1], got {s}"),
                    ));
                }
                Some(v)
            }
        };
        labels.push(BoreasLabel {
            uuid: f[0].to_string(),
            class: f[1].to_string(),
            l: nums[0],
            w: nums[1],
            h: nums[2],
            x: nums[3],
            y: nums[4],
            z: nums[5],
            rotation_z: nums[6],
            num_points,
            score,
        });
    }
    Ok(labels)
}

/// Writes labels one per line with `{}` (shortest round-trip) numbers;
/// `numPoints` `None` is written as `None`, the score only when present.
/// Parsing the output gives back exactly the same labels.
pub fn write_label_file(labels: &[BoreasLabel], out: &mut String) {
    use std::fmt::Write;
    for b in labels {
        let _ = write!(
            out,
            "{} {} {} {} {} {} {} {} {} ",
            b.uuid, b.class, b.l, b.w, b.h, b.x, b.y, b.z, b.rotation_z
        );
        match b.num_points {
            Some(n) => {
                let _ = write!(out, "{n}");
            }
            None => out.push_str("None"),
        }
        if let Some(s) = b.score {
            let _ = write!(out, " {s}");
        }
        out.push('\n');
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const LINE: &str = "070b7c14-6d3d-481b-a2de-b5d61d0fd4d7 Car 4.714 2.123 1.681 -4.07860212693 -32.5713168804 -0.00723842866068 1.5368577939200003 208";

    #[test]
    fn parse_write_round_trip() {
        let text = format!("{LINE}\n\nabc Misc 10 3 3.5 1 2 3 -0.5 None 0.75\n");
        let labels = parse_label_file(&text, "l.txt").unwrap();
        assert_eq!(labels.len(), 2);
        assert_eq!(labels[0].num_points, Some(208));
        assert_eq!(labels[0].rotation_z, 1.5368577939200003);
        assert_eq!(labels[1].num_points, None);
        assert_eq!(labels[1].score, Some(0.75));
        let mut out = String::new();
        write_label_file(&labels, &mut out);
        assert!(out.starts_with(LINE), "{out}");
        assert_eq!(parse_label_file(&out, "o.txt").unwrap(), labels);
        let (cx, cy) = labels[1].length_axis_lidar();
        assert!((cx - 0.5f64.cos()).abs() < 1e-15 && (cy - 0.5f64.sin()).abs() < 1e-15);
    }

    #[test]
    fn bad_lines() {
        let cases = [
            ("a Car 1 1 1 NaN 0 0 0 5", "field 6 (x)"),
            ("a Car 1 1 1 0 0 0 0", "found 9"),
            ("a Truck 1 1 1 0 0 0 0 5", "field 2 (class)"),
            ("a Car 0 1 1 0 0 0 0 5", "field 3 (l)"),
            ("a Car 1 1 1 0 0 0 0 5 1.5", "field 11 (score)"),
            ("a Car 1 1 1 0 0 0 inf 5", "field 9 (rotation_z)"),
            ("a Car 1 1 1 0 0 0 0 -3", "field 10 (numPoints)"),
        ];
        for (line, want) in cases {
            let text = format!("{LINE}\n{line}\n");
            let e = parse_label_file(&text, "bad.txt").unwrap_err().to_string();
            assert!(
                e.contains("bad.txt") && e.contains("line 2") && e.contains(want),
                "{e}"
            );
        }
    }
}

#[cfg(test)]
mod proptests {
    use super::*;
    use proptest::prelude::*;

    fn label() -> impl Strategy<Value = BoreasLabel> {
        (
            "[0-9a-f]{8}(-[0-9a-f]{4}){3}-[0-9a-f]{12}",
            0usize..4,
            prop::array::uniform3(1e-3f64..50.0),
            prop::array::uniform3(-100.0f64..100.0),
            -3.15f64..3.15,
            prop::option::of(any::<u32>()),
            prop::option::of(0.0f64..=1.0),
        )
            .prop_map(|(uuid, c, lwh, xyz, yaw, n, score)| BoreasLabel {
                uuid,
                class: KNOWN_CLASSES[c].to_string(),
                l: lwh[0],
                w: lwh[1],
                h: lwh[2],
                x: xyz[0],
                y: xyz[1],
                z: xyz[2],
                rotation_z: yaw,
                num_points: n,
                score,
            })
    }

    proptest! {
        // No regression files: this crate keeps its property tests stateless.
        #![proptest_config(ProptestConfig::default())]
        #[test]
        fn write_parse_is_exact(labels in prop::collection::vec(label(), 0..20)) {
            let mut text = String::new();
            write_label_file(&labels, &mut text);
            prop_assert_eq!(parse_label_file(&text, "p.txt").unwrap(), labels);
        }
    }
}
