//! Boreas pose CSVs (`applanix/<sensor>_poses.csv`, `gps_post_process.csv`;
//! docs/design/boreas-format.md §6) and pose interpolation.
//!
//! Columns, parsed **by position** (header names vary: `GPSTime,...`,
//! `ROSTime,...`, or no header at all):
//!
//! `t, x, y, z, vx, vy, vz, roll, pitch, heading, wz, wy, wx`
//!
//! - `t`: the time unit is detected once per file from the first data row:
//!   a decimal number is seconds (`gps_post_process.csv`), an integer with
//!   up to 17 digits is µs (the sensor pose files, 16 digits), an integer
//!   with 18 or more digits is ns (some pyboreas demo files, 19 digits).
//!   Every row must use the same notation (a seconds file may have rows
//!   without decimals after a first row with them; Python-written seconds
//!   always carry a decimal point). Everything becomes integer µs (seconds
//!   are converted from their decimal text exactly; ns are rounded to the
//!   nearest µs).
//! - `x, y, z`: sensor position in ENU, m. `vx, vy, vz`: sensor velocity
//!   over ground, expressed in ENU, m/s.
//! - `roll, pitch, heading`, rad: `C_enu_sensor = Cx(roll) · Cy(pitch) · Cz(heading)`
//!   with the **passive** elementary matrices of §6.2
//!   (`Cz(y) = [[cos y, sin y, 0], [−sin y, cos y, 0], [0, 0, 1]]` etc.).
//!   This product is used directly as the rotation block of
//!   `T_enu_sensor = [[C_enu_sensor, p], [0, 1]]`, which maps sensor-frame
//!   points into ENU (pyboreas `get_transform`). Checked on real data: the
//!   body-frame velocity `C_enu_sensorᵀ · v_enu` of a driving sequence is
//!   positive along sensor x for the objects-v1 lidar poses and the
//!   2021-09-02 radar poses (tests/real_data.rs); the transpose reading
//!   would make it negative.
//! - `wz, wy, wx` (note the reversed order): angular velocity of the sensor
//!   w.r.t. ENU, expressed in the sensor frame, rad/s; i.e.
//!   `d/dt C_enu_sensor = C_enu_sensor · ω^`. Checked on real data: while
//!   turning, the yaw rate finite-differenced from consecutive rotations
//!   matches the recorded one (with the opposite sign an ENU-frame reading
//!   would give for the z-down radar).
//!
//! [`PoseTrack::interpolate`] is a cubic Hermite spline on position (with
//! the ENU velocities) and on SO(3) (with the body rates); see its docs for
//! the choice and its measured accuracy.

#![allow(non_snake_case)]

use nalgebra::{Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion, Vector3};

use super::so3;
use crate::{Error, Result};

/// Names of the 13 columns, by position.
pub const POSE_COLUMNS: [&str; 13] = [
    "t", "x", "y", "z", "vx", "vy", "vz", "roll", "pitch", "heading", "wz", "wy", "wx",
];

/// The header [`write_pose_csv`] writes (the pyboreas demo files' header).
pub const POSE_CSV_HEADER: &str = "GPSTime,easting,northing,altitude,vel_east,vel_north,vel_up,roll,pitch,heading,angvel_z,angvel_y,angvel_x";

/// One pose row: the sensor's pose, velocity and angular velocity at `t_us`.
#[derive(Debug, Clone, PartialEq)]
pub struct PoseSample {
    /// UTC time, µs.
    pub t_us: i64,
    /// Maps sensor-frame coordinates into ENU.
    pub T_enu_sensor: Isometry3<f64>,
    /// Sensor velocity over ground, ENU axes, m/s.
    pub v_enu_mps: Vector3<f64>,
    /// Angular velocity of the sensor w.r.t. ENU, sensor axes, rad/s
    /// (`d/dt C_enu_sensor = C_enu_sensor · ω^`).
    pub w_sensor_radps: Vector3<f64>,
}

impl PoseSample {
    /// Builds a sample from the 12 numeric columns after `t` of a Boreas pose
    /// row: `x, y, z, vx, vy, vz, roll, pitch, heading, wz, wy, wx`.
    pub fn from_boreas_columns(t_us: i64, c: &[f64; 12]) -> Self {
        let rot = rotation_from_rpy(c[6], c[7], c[8]);
        PoseSample {
            t_us,
            T_enu_sensor: Isometry3::from_parts(
                Translation3::new(c[0], c[1], c[2]),
                UnitQuaternion::from_rotation_matrix(&rot),
            ),
            v_enu_mps: Vector3::new(c[3], c[4], c[5]),
            w_sensor_radps: Vector3::new(c[11], c[10], c[9]),
        }
    }

    /// The 12 numeric columns after `t` (inverse of [`Self::from_boreas_columns`]).
    pub fn boreas_columns(&self) -> [f64; 12] {
        let p = self.T_enu_sensor.translation.vector;
        let (r, pi, h) = rpy_from_rotation(&self.T_enu_sensor.rotation.to_rotation_matrix());
        let v = self.v_enu_mps;
        let w = self.w_sensor_radps;
        [p.x, p.y, p.z, v.x, v.y, v.z, r, pi, h, w.z, w.y, w.x]
    }

    /// Linear velocity in sensor axes, m/s: `C_enu_sensorᵀ · v_enu`.
    pub fn body_velocity_mps(&self) -> Vector3<f64> {
        self.T_enu_sensor.rotation.inverse() * self.v_enu_mps
    }
}

/// Passive elementary rotation about x (docs/design/boreas-format.md §6.2).
fn cx(a: f64) -> Matrix3<f64> {
    let (s, c) = a.sin_cos();
    Matrix3::new(1.0, 0.0, 0.0, 0.0, c, s, 0.0, -s, c)
}

/// Passive elementary rotation about y.
fn cy(a: f64) -> Matrix3<f64> {
    let (s, c) = a.sin_cos();
    Matrix3::new(c, 0.0, -s, 0.0, 1.0, 0.0, s, 0.0, c)
}

/// Passive elementary rotation about z.
fn cz(a: f64) -> Matrix3<f64> {
    let (s, c) = a.sin_cos();
    Matrix3::new(c, s, 0.0, -s, c, 0.0, 0.0, 0.0, 1.0)
}

/// `C_enu_sensor = Cx(roll) · Cy(pitch) · Cz(heading)` with passive elementary
/// matrices (pyboreas `yawPitchRollToRot(heading, pitch, roll)`).
pub fn rotation_from_rpy(roll: f64, pitch: f64, heading: f64) -> Rotation3<f64> {
    Rotation3::from_matrix_unchecked(cx(roll) * cy(pitch) * cz(heading))
}

/// Inverse of [`rotation_from_rpy`]: `(roll, pitch, heading)` with pitch in
/// [−π/2, π/2] and roll, heading in (−π, π]. At gimbal lock (|pitch| = π/2)
/// heading is set to 0.
///
/// With `C = Cx(r) Cy(p) Cz(y)`: `C[0][0] = cos p cos y`, `C[0][1] = cos p sin y`,
/// `C[0][2] = −sin p`, `C[1][2] = sin r cos p`, `C[2][2] = cos r cos p`.
pub fn rpy_from_rotation(c: &Rotation3<f64>) -> (f64, f64, f64) {
    let m = c.matrix();
    let cp = m[(0, 0)].hypot(m[(0, 1)]);
    let pitch = (-m[(0, 2)]).atan2(cp);
    if cp > 1e-12 {
        let heading = m[(0, 1)].atan2(m[(0, 0)]);
        let roll = m[(1, 2)].atan2(m[(2, 2)]);
        (roll, pitch, heading)
    } else {
        // cos p = 0: heading and roll are coupled; take heading = 0 and then
        // C[1] = [sin r sin p, cos r, 0], C[2] = [cos r sin p, −sin r, 0].
        let roll = (-m[(2, 1)]).atan2(m[(1, 1)]);
        (roll, pitch, 0.0)
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum TimeUnit {
    Seconds,
    Micros,
    Nanos,
}

impl TimeUnit {
    fn name(self) -> &'static str {
        match self {
            TimeUnit::Seconds => "decimal seconds",
            TimeUnit::Micros => "integer microseconds",
            TimeUnit::Nanos => "integer nanoseconds",
        }
    }

    fn detect(field: &str) -> TimeUnit {
        let digits = field.trim_start_matches(['-', '+']);
        if digits.bytes().all(|b| b.is_ascii_digit()) {
            if digits.len() >= 18 {
                TimeUnit::Nanos
            } else {
                TimeUnit::Micros
            }
        } else {
            TimeUnit::Seconds
        }
    }
}

/// Parses a time field into µs in the file's unit; `Err(msg)` on failure.
fn parse_time_us(field: &str, unit: TimeUnit) -> std::result::Result<i64, String> {
    let found = TimeUnit::detect(field);
    let integer_ok = matches!((unit, found), (TimeUnit::Seconds, TimeUnit::Micros));
    if found != unit && !integer_ok {
        return Err(format!(
            "time `{field}` is written as {}, but the file's first row uses {}",
            found.name(),
            unit.name()
        ));
    }
    let bad = || format!("time `{field}` is not a number");
    match unit {
        TimeUnit::Micros => field.parse::<i64>().map_err(|_| bad()),
        TimeUnit::Nanos => {
            let ns = field.parse::<i128>().map_err(|_| bad())?;
            // Checked: a 39-digit time near i128::MAX would overflow the rounding.
            let us = ns
                .checked_add(if ns >= 0 { 500 } else { -500 })
                .ok_or_else(bad)?
                / 1000;
            i64::try_from(us).map_err(|_| bad())
        }
        TimeUnit::Seconds => seconds_text_to_us(field).ok_or_else(bad),
    }
}

/// Converts decimal seconds text to µs, exactly for plain decimals (rounding
/// the 7th fractional digit half away from zero), via f64 for exponent notation.
fn seconds_text_to_us(field: &str) -> Option<i64> {
    if field.contains(['e', 'E']) {
        let s: f64 = field.parse().ok()?;
        let us = (s * 1e6).round();
        return (us.is_finite() && us.abs() < 9.2e18).then_some(us as i64);
    }
    let (neg, body) = match field.strip_prefix('-') {
        Some(b) => (true, b),
        None => (false, field.strip_prefix('+').unwrap_or(field)),
    };
    let (int_part, frac_part) = body.split_once('.').unwrap_or((body, ""));
    if int_part.is_empty() && frac_part.is_empty() {
        return None;
    }
    if !int_part.bytes().all(|b| b.is_ascii_digit())
        || !frac_part.bytes().all(|b| b.is_ascii_digit())
    {
        return None;
    }
    let int: i64 = if int_part.is_empty() {
        0
    } else {
        int_part.parse().ok()?
    };
    let mut frac: i64 = 0;
    for i in 0..6 {
        let d = frac_part
            .as_bytes()
            .get(i)
            .map_or(0, |b| i64::from(b - b'0'));
        frac = frac * 10 + d;
    }
    if frac_part.as_bytes().get(6).is_some_and(|&b| b >= b'5') {
        frac += 1;
    }
    let us = int.checked_mul(1_000_000)?.checked_add(frac)?;
    Some(if neg { -us } else { us })
}

fn looks_numeric(field: &str) -> bool {
    field
        .trim()
        .bytes()
        .next()
        .is_some_and(|b| b.is_ascii_digit() || matches!(b, b'-' | b'+' | b'.'))
}

/// Parses a Boreas pose CSV (see the module docs for columns, units and frames).
///
/// Errors name `source_name`, the line (1-based) and, where it applies, the
/// column: a row without exactly 13 columns, a non-numeric or non-finite
/// value, a time in another notation than the first row's, or a timestamp
/// that does not increase strictly. A header line is allowed only as the
/// first non-blank line; blank lines are skipped.
pub fn parse_pose_csv(text: &str, source_name: &str) -> Result<Vec<PoseSample>> {
    let mut samples: Vec<PoseSample> = Vec::new();
    let mut unit: Option<TimeUnit> = None;
    let mut seen_line = false;
    let mut prev_line = 0usize;
    for (idx, raw) in text.lines().enumerate() {
        let line_no = idx + 1;
        let line = raw.trim();
        if line.is_empty() {
            continue;
        }
        let first_line = !seen_line;
        seen_line = true;
        let fields: Vec<&str> = line.split(',').map(str::trim).collect();
        if first_line && !looks_numeric(fields[0]) {
            continue; // header, names vary: parse by position
        }
        if fields.len() != POSE_COLUMNS.len() {
            return Err(Error::format(
                source_name,
                Some(format!("line {line_no}")),
                format!(
                    "expected {} comma-separated columns (t,x,y,z,vx,vy,vz,roll,pitch,heading,wz,wy,wx), found {}",
                    POSE_COLUMNS.len(),
                    fields.len()
                ),
            ));
        }
        let at = |col: usize| {
            Some(format!(
                "line {line_no}, column {} ({})",
                col + 1,
                POSE_COLUMNS[col]
            ))
        };
        let u = *unit.get_or_insert_with(|| TimeUnit::detect(fields[0]));
        let t_us = parse_time_us(fields[0], u).map_err(|m| Error::format(source_name, at(0), m))?;
        let mut cols = [0.0f64; 12];
        for (k, f) in fields[1..].iter().enumerate() {
            let v: f64 = f.parse().map_err(|_| {
                Error::format(source_name, at(k + 1), format!("`{f}` is not a number"))
            })?;
            if !v.is_finite() {
                return Err(Error::format(
                    source_name,
                    at(k + 1),
                    format!("value `{f}` is not finite"),
                ));
            }
            cols[k] = v;
        }
        if let Some(prev) = samples.last()
            && t_us <= prev.t_us
        {
            return Err(Error::format(
                source_name,
                Some(format!("line {line_no}")),
                format!(
                    "timestamps must increase strictly: {t_us} us follows {} us (line {prev_line})",
                    prev.t_us
                ),
            ));
        }
        prev_line = line_no;
        samples.push(PoseSample::from_boreas_columns(t_us, &cols));
    }
    Ok(samples)
}

/// Writes samples as a Boreas pose CSV: header [`POSE_CSV_HEADER`], integer µs
/// timestamps, floats in shortest round-trip notation. Parsing the output
/// gives back the samples to ~1e-12 (the rotation passes through
/// roll/pitch/heading).
pub fn write_pose_csv(samples: &[PoseSample], out: &mut String) {
    use std::fmt::Write;
    out.push_str(POSE_CSV_HEADER);
    out.push('\n');
    for s in samples {
        let _ = write!(out, "{}", s.t_us);
        for v in s.boreas_columns() {
            let _ = write!(out, ",{v}");
        }
        out.push('\n');
    }
}

/// A time-sorted pose track with SE(3) interpolation.
#[derive(Debug, Clone)]
pub struct PoseTrack {
    samples: Vec<PoseSample>,
    source_name: String,
}

impl PoseTrack {
    /// A track from at least one sample with strictly increasing `t_us`.
    pub fn new(samples: Vec<PoseSample>, source_name: &str) -> Result<Self> {
        if samples.is_empty() {
            return Err(Error::invalid(
                "samples",
                format!("pose track {source_name} has no samples"),
            ));
        }
        if let Some(i) = (1..samples.len()).find(|&i| samples[i].t_us <= samples[i - 1].t_us) {
            return Err(Error::invalid(
                "samples",
                format!(
                    "pose track {source_name}: sample {i} at {} us does not come after sample {} at {} us",
                    samples[i].t_us,
                    i - 1,
                    samples[i - 1].t_us
                ),
            ));
        }
        Ok(PoseTrack {
            samples,
            source_name: source_name.to_string(),
        })
    }

    /// Parses a pose CSV ([`parse_pose_csv`]) into a track.
    pub fn parse(text: &str, source_name: &str) -> Result<Self> {
        PoseTrack::new(parse_pose_csv(text, source_name)?, source_name)
    }

    /// The samples, sorted by time.
    pub fn samples(&self) -> &[PoseSample] {
        &self.samples
    }

    /// The name the track was built with (used in error messages).
    pub fn source_name(&self) -> &str {
        &self.source_name
    }

    /// First and last sample time, µs.
    pub fn span_us(&self) -> (i64, i64) {
        (
            self.samples[0].t_us,
            self.samples[self.samples.len() - 1].t_us,
        )
    }

    /// Whether `t_us` lies within [`Self::span_us`].
    pub fn contains(&self, t_us: i64) -> bool {
        let (a, b) = self.span_us();
        (a..=b).contains(&t_us)
    }

    /// The pose at `t_us`, interpolated between the neighbouring samples.
    ///
    /// On the segment `[t0, t1]` with `h = t1 − t0` (s) and `τ = (t − t0)/h`:
    ///
    /// - position: cubic Hermite spline through `p0, p1` with the ENU
    ///   velocities `v0, v1` as end tangents; the returned `v_enu_mps` is its
    ///   time derivative.
    /// - rotation: `C(τ) = C0 · Exp(φ(τ))` where `φ` is the cubic Hermite
    ///   curve in the tangent space with `φ(0) = 0`, `φ'(0) = h ω0`,
    ///   `φ(1) = ξ = Log(C0ᵀ C1)`, `φ'(1) = h J_r⁻¹(ξ) ω1` (body-frame
    ///   angular velocities); the returned `w_sensor_radps` is
    ///   `J_r(φ) φ'(τ) / h`.
    ///
    /// Both are C¹ in time, pass exactly through the samples and reproduce
    /// the samples' velocities at the sample times; at a sample time the
    /// sample itself is returned. Outside the span:
    /// `Err(Error::Invalid { field: "timestamp_us", .. })`.
    ///
    /// Accuracy, checked by dropping every other real sample and predicting
    /// it (tests/real_data.rs): on boreas-2021-09-02 the position error is
    /// about half (lidar, 10 Hz) to a fifth (radar, 4 Hz) of linear
    /// interpolation's, a few mm; the rotation matches the geodesic (SLERP)
    /// within noise (~1e-3 rad; the recorded roll/pitch rates carry
    /// vibration). The velocity is the trajectory's derivative, so it inherits
    /// 1.5x any disagreement between a file's positions and velocity columns;
    /// use [`Self::velocity_blend`] for the recorded velocities instead.
    pub fn interpolate(&self, t_us: i64) -> Result<PoseSample> {
        self.check_span(t_us)?;
        let i = match self.samples.binary_search_by_key(&t_us, |s| s.t_us) {
            Ok(i) => return Ok(self.samples[i].clone()),
            Err(i) => i, // samples[i-1].t < t < samples[i].t, 1 <= i < len
        };
        Ok(interpolate_segment(
            &self.samples[i - 1],
            &self.samples[i],
            t_us,
        ))
    }
}

impl PoseTrack {
    /// Linear blend of the *recorded* velocities of the neighbouring samples
    /// at `t_us`: `(v_enu_mps, w_sensor_radps)`. Unlike the velocities of
    /// [`Self::interpolate`] (the derivative of the interpolated trajectory)
    /// this ignores the positions, so it is the better velocity estimate for
    /// files whose velocity columns disagree with their positions
    /// (boreas-objects-v1: up to 1.3 m/s). Same span rule as `interpolate`.
    pub fn velocity_blend(&self, t_us: i64) -> Result<(Vector3<f64>, Vector3<f64>)> {
        self.check_span(t_us)?;
        match self.samples.binary_search_by_key(&t_us, |s| s.t_us) {
            Ok(i) => Ok((self.samples[i].v_enu_mps, self.samples[i].w_sensor_radps)),
            Err(i) => {
                let (a, b) = (&self.samples[i - 1], &self.samples[i]);
                // abs_diff: the span of two i64 times may not fit an i64.
                let tau = t_us.abs_diff(a.t_us) as f64 / b.t_us.abs_diff(a.t_us) as f64;
                Ok((
                    a.v_enu_mps.lerp(&b.v_enu_mps, tau),
                    a.w_sensor_radps.lerp(&b.w_sensor_radps, tau),
                ))
            }
        }
    }

    fn check_span(&self, t_us: i64) -> Result<()> {
        let (a, b) = self.span_us();
        if t_us < a || t_us > b {
            return Err(Error::invalid(
                "timestamp_us",
                format!(
                    "{t_us} us is outside the pose span [{a}, {b}] of {}",
                    self.source_name
                ),
            ));
        }
        Ok(())
    }
}

/// Hermite interpolation between two samples, `s0.t_us < t_us < s1.t_us`.
fn interpolate_segment(s0: &PoseSample, s1: &PoseSample, t_us: i64) -> PoseSample {
    // abs_diff: the span of two i64 times may not fit an i64.
    let span_us = s1.t_us.abs_diff(s0.t_us) as f64;
    let h = span_us * 1e-6;
    let tau = t_us.abs_diff(s0.t_us) as f64 / span_us;
    let (t2, t3) = (tau * tau, tau * tau * tau);
    // Hermite basis and derivatives w.r.t. tau (h00 = 1 − h01 is folded into
    // the displacement form p0 + h01 (p1 − p0) + ...).
    let h10 = t3 - 2.0 * t2 + tau;
    let h01 = -2.0 * t3 + 3.0 * t2;
    let h11 = t3 - t2;
    let d10 = 3.0 * t2 - 4.0 * tau + 1.0;
    let d01 = -6.0 * t2 + 6.0 * tau;
    let d11 = 3.0 * t2 - 2.0 * tau;

    let p0 = s0.T_enu_sensor.translation.vector;
    let p1 = s1.T_enu_sensor.translation.vector;
    let (v0, v1) = (s0.v_enu_mps, s1.v_enu_mps);
    // Interpolate the displacement from p0 to keep precision with UTM-sized coordinates.
    let dp = p1 - p0;
    let p = p0 + dp * h01 + v0 * (h * h10) + v1 * (h * h11);
    let v = dp * (d01 / h) + v0 * d10 + v1 * d11;

    let q0 = s0.T_enu_sensor.rotation;
    let q1 = s1.T_enu_sensor.rotation;
    let xi = so3::log_q(&(q0.inverse() * q1));
    let m0 = s0.w_sensor_radps * h;
    let m1 = so3::right_jacobian_inv(&xi) * s1.w_sensor_radps * h;
    let phi = xi * h01 + m0 * h10 + m1 * h11;
    let dphi = xi * d01 + m0 * d10 + m1 * d11;
    let q = q0 * so3::exp_q(&phi);
    let w = so3::right_jacobian(&phi) * dphi / h;

    PoseSample {
        t_us,
        T_enu_sensor: Isometry3::from_parts(Translation3::from(p), q),
        v_enu_mps: v,
        w_sensor_radps: w,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample(t_us: i64, c: [f64; 12]) -> PoseSample {
        PoseSample::from_boreas_columns(t_us, &c)
    }

    #[test]
    fn rpy_round_trip() {
        for (r, p, y) in [
            (0.1, -0.2, 0.3),
            (3.1, 0.03, -2.9),
            (-1.0, 1.2, 2.0),
            (0.0, 0.0, 0.0),
        ] {
            let c = rotation_from_rpy(r, p, y);
            let (r2, p2, y2) = rpy_from_rotation(&c);
            let c2 = rotation_from_rpy(r2, p2, y2);
            assert!((c.matrix() - c2.matrix()).norm() < 1e-12);
            assert!((r - r2).abs() < 1e-12 && (p - p2).abs() < 1e-12 && (y - y2).abs() < 1e-12);
        }
        // Gimbal lock still reproduces the matrix.
        let c = rotation_from_rpy(0.4, std::f64::consts::FRAC_PI_2, 0.0);
        let (r2, p2, y2) = rpy_from_rotation(&c);
        assert!((c.matrix() - rotation_from_rpy(r2, p2, y2).matrix()).norm() < 1e-9);
    }

    #[test]
    fn heading_gives_minus_heading_direction() {
        // docs/design/boreas-format.md §6.2: sensor x points at angle −heading from East.
        let s = sample(
            0,
            [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.5, 0.0, 0.0, 0.0],
        );
        let x_axis = s.T_enu_sensor.rotation * Vector3::x();
        assert!((x_axis.y.atan2(x_axis.x) + 0.5).abs() < 1e-12);
    }

    #[test]
    fn time_units() {
        let row = ",1,2,3,0,0,0,0,0,0,0,0,0\n";
        let us = parse_pose_csv(&format!("1630597331027681{row}"), "us.csv").unwrap();
        assert_eq!(us[0].t_us, 1_630_597_331_027_681);
        let ns = parse_pose_csv(&format!("1628184886551599081{row}"), "ns.csv").unwrap();
        assert_eq!(ns[0].t_us, 1_628_184_886_551_599);
        let s = parse_pose_csv(
            &format!("GPSTime,a,b,c,d,e,f,g,h,i,j,k,l\n1630597331.0276815{row}1630597332{row}"),
            "s.csv",
        )
        .unwrap();
        assert_eq!(s[0].t_us, 1_630_597_331_027_682);
        assert_eq!(s[1].t_us, 1_630_597_332_000_000);
        let e = parse_pose_csv(&format!("1630597331.5{row}1630597332000000{row}"), "m.csv");
        assert!(e.is_err());
    }

    #[test]
    fn bad_rows() {
        let good = "1,0,0,0,0,0,0,0,0,0,0,0,0\n";
        let e = parse_pose_csv(&format!("{good}2,0,0,0,0,0,0,0,0,0,0,0\n"), "p.csv")
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("p.csv") && e.contains("line 2") && e.contains("found 12"),
            "{e}"
        );
        let e = parse_pose_csv(&format!("{good}2,0,0,NaN,0,0,0,0,0,0,0,0,0\n"), "p.csv")
            .unwrap_err()
            .to_string();
        assert!(e.contains("line 2") && e.contains("column 4 (z)"), "{e}");
        let e = parse_pose_csv(&format!("{good}{good}"), "p.csv")
            .unwrap_err()
            .to_string();
        assert!(e.contains("line 2") && e.contains("increase"), "{e}");
    }

    #[test]
    fn write_parse_round_trip() {
        let samples = vec![
            sample(
                10,
                [
                    1.5, 2.0, -3.0, 0.1, 0.2, 0.3, 3.1, 0.03, -2.0, 0.01, -0.02, 0.03,
                ],
            ),
            sample(
                20,
                [
                    623423.4518832434,
                    4848820.6,
                    153.5,
                    1e-20,
                    0.0,
                    0.0,
                    -0.1,
                    0.2,
                    1.0,
                    0.0,
                    0.0,
                    0.0,
                ],
            ),
        ];
        let mut text = String::new();
        write_pose_csv(&samples, &mut text);
        let back = parse_pose_csv(&text, "rt.csv").unwrap();
        for (a, b) in samples.iter().zip(&back) {
            assert_eq!(a.t_us, b.t_us);
            assert!(
                (a.T_enu_sensor.translation.vector - b.T_enu_sensor.translation.vector).norm()
                    < 1e-9
            );
            assert!(a.T_enu_sensor.rotation.angle_to(&b.T_enu_sensor.rotation) < 1e-9);
            assert!((a.v_enu_mps - b.v_enu_mps).norm() < 1e-9);
            assert!((a.w_sensor_radps - b.w_sensor_radps).norm() < 1e-9);
        }
    }

    #[test]
    fn interpolation_is_exact_for_constant_twist() {
        // Constant velocity straight line + constant body rate about z:
        // position linear, rotation C0 Exp(t ω).
        let w = Vector3::new(0.0, 0.0, 0.4);
        let v = Vector3::new(2.0, -1.0, 0.5);
        let make = |t_us: i64| {
            let t = t_us as f64 * 1e-6;
            let c = rotation_from_rpy(0.1, -0.05, 0.3) * so3::exp(&(w * t));
            PoseSample {
                t_us,
                T_enu_sensor: Isometry3::from_parts(
                    Translation3::from(v * t),
                    UnitQuaternion::from_rotation_matrix(&c),
                ),
                v_enu_mps: v,
                w_sensor_radps: w,
            }
        };
        let track = PoseTrack::new(vec![make(0), make(500_000), make(1_000_000)], "twist").unwrap();
        for t in [1, 123_456, 499_999, 500_001, 777_777, 999_999] {
            let got = track.interpolate(t).unwrap();
            let want = make(t);
            assert!(
                (got.T_enu_sensor.translation.vector - want.T_enu_sensor.translation.vector).norm()
                    < 1e-9
            );
            assert!(
                got.T_enu_sensor
                    .rotation
                    .angle_to(&want.T_enu_sensor.rotation)
                    < 1e-9
            );
            assert!((got.v_enu_mps - v).norm() < 1e-9);
            assert!((got.w_sensor_radps - w).norm() < 1e-9);
        }
        let e = track.interpolate(1_000_001).unwrap_err().to_string();
        assert!(
            e.contains("timestamp_us") && e.contains("twist") && e.contains("[0, 1000000]"),
            "{e}"
        );
    }

    /// Found with an input written for the `pose_csv` fuzz target (two
    /// minutes of fuzzing from the seeds did not reach it): a nanosecond
    /// time near i128::MAX overflowed the rounding to µs (a panic with
    /// overflow checks, as in debug and fuzz builds).
    #[test]
    fn nanosecond_time_near_i128_max_is_an_error() {
        let text = std::str::from_utf8(include_bytes!(
            "../../../fuzz/regressions/pose_csv/ns_time_near_i128_max.csv"
        ))
        .unwrap();
        let e = parse_pose_csv(text, "ns.csv").unwrap_err().to_string();
        assert!(
            e.contains("ns.csv") && e.contains("line 1, column 1") && e.contains("not a number"),
            "{e}"
        );
    }

    /// Found with an input written for the `pose_csv` fuzz target (its
    /// harness interpolates every parsed track): two rows 1.8e19 µs apart
    /// (seconds ±9e12, which parse) overflowed `t1 - t0` in interpolation.
    #[test]
    fn interpolation_across_more_than_i64_max_us_does_not_overflow() {
        let text = std::str::from_utf8(include_bytes!(
            "../../../fuzz/regressions/pose_csv/span_over_i64_max.csv"
        ))
        .unwrap();
        let track = PoseTrack::parse(text, "span.csv").unwrap();
        assert_eq!(
            track.span_us(),
            (-9_000_000_000_000_000_000, 9_000_000_000_000_000_000)
        );
        let m = track.interpolate(0).unwrap();
        assert!(m.T_enu_sensor.translation.vector.norm() < 1e-9);
        let (v, w) = track.velocity_blend(0).unwrap();
        assert!(v.norm() < 1e-9 && w.norm() < 1e-9);
    }

    #[test]
    fn interpolated_velocities_match_finite_differences() {
        let s0 = sample(
            0,
            [0.0, 0.0, 0.0, 1.0, 2.0, 0.0, 0.1, 0.2, 0.3, 0.5, -0.2, 0.3],
        );
        let s1 = sample(
            200_000,
            [0.3, 0.3, 0.1, 2.0, 1.0, 0.5, 0.15, 0.1, 0.5, -0.3, 0.1, 0.2],
        );
        let track = PoseTrack::new(vec![s0, s1], "fd").unwrap();
        let t = 87_000;
        let dt_us = 10;
        let a = track.interpolate(t - dt_us).unwrap();
        let b = track.interpolate(t + dt_us).unwrap();
        let m = track.interpolate(t).unwrap();
        let dt = 2.0 * dt_us as f64 * 1e-6;
        let v_fd = (b.T_enu_sensor.translation.vector - a.T_enu_sensor.translation.vector) / dt;
        assert!(
            (v_fd - m.v_enu_mps).norm() < 1e-6,
            "{v_fd} vs {}",
            m.v_enu_mps
        );
        let ca = a.T_enu_sensor.rotation.to_rotation_matrix();
        let cb = b.T_enu_sensor.rotation.to_rotation_matrix();
        let w_fd = so3::log(&(ca.inverse() * cb)) / dt;
        assert!(
            (w_fd - m.w_sensor_radps).norm() < 1e-5,
            "{w_fd} vs {}",
            m.w_sensor_radps
        );
    }
}

#[cfg(test)]
mod proptests {
    use super::*;
    use proptest::prelude::*;

    fn columns() -> impl Strategy<Value = [f64; 12]> {
        (
            prop::array::uniform3(-1e6f64..1e6),
            prop::array::uniform3(-40.0f64..40.0),
            -3.1f64..3.1,
            -1.5f64..1.5,
            -3.1f64..3.1,
            prop::array::uniform3(-2.0f64..2.0),
        )
            .prop_map(|(p, v, r, pi, h, w)| {
                [
                    p[0], p[1], p[2], v[0], v[1], v[2], r, pi, h, w[0], w[1], w[2],
                ]
            })
    }

    proptest! {
        // No regression files: this crate keeps its property tests stateless.
        #![proptest_config(ProptestConfig::default())]
        #[test]
        fn write_parse_round_trip(
            t0 in 1_500_000_000_000_000i64..1_800_000_000_000_000,
            steps in prop::collection::vec(1i64..1_000_000, 1..10),
            cols in prop::collection::vec(columns(), 10),
        ) {
            let mut t = t0;
            let samples: Vec<PoseSample> = steps
                .iter()
                .zip(&cols)
                .map(|(dt, c)| {
                    t += dt;
                    PoseSample::from_boreas_columns(t, c)
                })
                .collect();
            let mut text = String::new();
            write_pose_csv(&samples, &mut text);
            let back = parse_pose_csv(&text, "p.csv").unwrap();
            prop_assert_eq!(back.len(), samples.len());
            for (a, b) in samples.iter().zip(&back) {
                prop_assert_eq!(a.t_us, b.t_us);
                let dp = a.T_enu_sensor.translation.vector - b.T_enu_sensor.translation.vector;
                prop_assert!(dp.norm() < 1e-9);
                prop_assert!(a.T_enu_sensor.rotation.angle_to(&b.T_enu_sensor.rotation) < 1e-9);
                prop_assert!((a.v_enu_mps - b.v_enu_mps).norm() < 1e-9);
                prop_assert!((a.w_sensor_radps - b.w_sensor_radps).norm() < 1e-9);
            }
        }

        /// Exact at the samples and continuous on both sides of them, for any
        /// (even physically inconsistent) samples.
        #[test]
        fn interpolation_exact_and_continuous(
            c0 in columns(), c1 in columns(), c2 in columns(),
            h1 in 10_000i64..500_000, h2 in 10_000i64..500_000,
        ) {
            let s = [
                PoseSample::from_boreas_columns(0, &c0),
                PoseSample::from_boreas_columns(h1, &c1),
                PoseSample::from_boreas_columns(h1 + h2, &c2),
            ];
            let track = PoseTrack::new(s.to_vec(), "synthetic").unwrap();
            // First-order bounds on the spline's speed, rate and acceleration over a
            // segment (1 us is <= 1e-4 of a segment, hence the 1e-3 relative slack).
            let bounds = |a: &PoseSample, b: &PoseSample| {
                let h = (b.t_us - a.t_us) as f64 * 1e-6;
                let dp = (b.T_enu_sensor.translation.vector - a.T_enu_sensor.translation.vector).norm();
                let (v0, v1) = (a.v_enu_mps.norm(), b.v_enu_mps.norm());
                let xi = a.T_enu_sensor.rotation.angle_to(&b.T_enu_sensor.rotation);
                let (w0, w1) = (a.w_sensor_radps.norm(), b.w_sensor_radps.norm());
                let speed = 1.5 * dp / h + v0 + v1;
                let rate = 2.0 * (1.5 * xi / h + w0 + 10.0 * w1);
                let accel = (6.0 * dp / h + 4.0 * v0 + 2.0 * v1) / h;
                (speed, rate, accel)
            };
            for (k, sk) in s.iter().enumerate() {
                let at = track.interpolate(sk.t_us).unwrap();
                prop_assert_eq!(&at, sk);
                for dt in [-1i64, 1] {
                    let seg = match (k, dt) {
                        (0, -1) | (2, 1) => continue,
                        (_, -1) => (&s[k - 1], sk),
                        _ => (sk, &s[k + 1]),
                    };
                    let (speed, rate, accel) = bounds(seg.0, seg.1);
                    let near = track.interpolate(sk.t_us + dt).unwrap();
                    let dp = (near.T_enu_sensor.translation.vector - sk.T_enu_sensor.translation.vector).norm();
                    prop_assert!(dp <= speed * 1e-6 * (1.0 + 1e-3) + 1e-9, "{} > {}", dp, speed * 1e-6);
                    let da = near.T_enu_sensor.rotation.angle_to(&sk.T_enu_sensor.rotation);
                    prop_assert!(da <= rate * 1e-6 * (1.0 + 1e-3) + 1e-9, "{} > {}", da, rate * 1e-6);
                    let dv = (near.v_enu_mps - sk.v_enu_mps).norm();
                    prop_assert!(dv <= accel * 1e-6 * (1.0 + 1e-3) + 1e-9, "{} > {}", dv, accel * 1e-6);
                }
            }
        }
    }
}
