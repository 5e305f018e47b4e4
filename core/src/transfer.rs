//! Transfer of refined lidar tracks to spinning-radar scans at the
//! azimuth-crossing time t* (the paper's stage (e), equations 1–2), and the
//! nearest-lidar-frame baseline.
//!
//! For one radar scan (its per-row `timestamps_us` and `azimuths_rad`, as in
//! [`crate::boreas::RadarScan`]) and a refined track overlapping it in time:
//!
//! 1. the overlap `[max(scan start, track start), min(scan end, track end)]`
//!    (track span widened by [`TransferConfig::track_margin_us`]);
//! 2. the trajectory's box centre at both ends, in radar coordinates through
//!    the radar pose at that end (`T_enu_radar(t)` from the radar pose track);
//! 3. the beam time at each centre's azimuth (linear between rows); t* is
//!    their mean. When the two beam times lie more than half a scan apart the
//!    vehicle sits on the azimuth seam (seen at the start and at the end of
//!    the scan): the end whose own beam time is self-consistent
//!    (`|beam(az(t)) − t|` smallest) is used instead of the mean;
//!    [`TransferConfig::fixed_point_iterations`] optionally refines t* by
//!    `t ← beam(az(centre(t)))`;
//! 4. `T_R(t*) = T_enu_radar(t*)⁻¹ · T_enu_box(t*)` and
//!    `v_R(t*) = C_enu_radar(t*)ᵀ · v_enu(t*)` (the paper's
//!    `T_WR⁻¹ T_WL T_L` and `C_WRᵀ C_WL v_L` with the track already in the
//!    world frame W = ENU).
//!
//! Output boxes are radlab-json [`LabelBox`]es in the radar frame (x
//! forward, y right, z down; yaw of the length axis from +x toward +y),
//! with `t_us = t*` and the absolute velocity in radar axes.
//!
//! Radar poses are interpolated with [`PoseTrack::interpolate`]; up to
//! [`TransferConfig::pose_extrapolation_us`] beyond the pose track's span
//! (the first and last half scan, since radar poses sit at row 199) a
//! constant-velocity extrapolation from the end sample is used.

#![allow(non_snake_case)]

use nalgebra::{Isometry3, Point3, Translation3, Vector3};

use crate::boreas::poses::{PoseSample, PoseTrack};
use crate::boreas::so3;
use crate::labels::LabelBox;
use crate::trajectory::RefinedTrack;
use crate::{Error, Result};

/// Tuning of the transfer.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TransferConfig {
    /// Only transfer tracks with `keep` (refined score >= threshold).
    pub only_kept: bool,
    /// A track's time span is widened by this much on each side when
    /// intersecting it with a scan, µs (half a 10 Hz lidar frame).
    pub track_margin_us: i64,
    /// Boxes whose centre is farther than this from the radar at t* are dropped, m.
    pub max_range_m: f64,
    /// Extra fixed-point refinements of t* (0 = the paper's estimate).
    pub fixed_point_iterations: usize,
    /// Constant-velocity extrapolation allowed beyond the pose track, µs.
    pub pose_extrapolation_us: i64,
}

impl Default for TransferConfig {
    fn default() -> Self {
        TransferConfig {
            only_kept: true,
            track_margin_us: 50_000,
            max_range_m: 150.0,
            fixed_point_iterations: 0,
            pose_extrapolation_us: 200_000,
        }
    }
}

/// The per-row timing of one scan: timestamps (µs) and azimuths (rad, from
/// radar +x toward +y, strictly increasing within [0, 2π)).
#[derive(Debug, Clone, Copy)]
pub struct ScanTiming<'a> {
    pub timestamps_us: &'a [i64],
    pub azimuths_rad: &'a [f64],
}

impl<'a> ScanTiming<'a> {
    /// Checks lengths (>= 2, equal), increasing azimuths and timestamps.
    pub fn new(timestamps_us: &'a [i64], azimuths_rad: &'a [f64]) -> Result<Self> {
        if timestamps_us.len() != azimuths_rad.len() || timestamps_us.len() < 2 {
            return Err(Error::invalid(
                "scan",
                format!(
                    "{} timestamps and {} azimuths (need the same number, at least 2)",
                    timestamps_us.len(),
                    azimuths_rad.len()
                ),
            ));
        }
        if let Some(i) = (1..azimuths_rad.len()).find(|&i| {
            azimuths_rad[i].partial_cmp(&azimuths_rad[i - 1]) != Some(std::cmp::Ordering::Greater)
                || timestamps_us[i] < timestamps_us[i - 1]
        }) {
            return Err(Error::invalid(
                "scan",
                format!("row {i}: azimuths must increase and timestamps must not decrease"),
            ));
        }
        Ok(ScanTiming {
            timestamps_us,
            azimuths_rad,
        })
    }

    /// First and last row time, µs.
    pub fn span_us(&self) -> (i64, i64) {
        (
            self.timestamps_us[0],
            self.timestamps_us[self.timestamps_us.len() - 1],
        )
    }

    /// Beam time at azimuth `az` (any angle; wrapped to [0, 2π)), µs:
    /// linear between the bracketing rows; in the seam gap beyond the last
    /// row, the circularly nearer end row.
    pub fn beam_time_us(&self, az: f64) -> f64 {
        let tau = std::f64::consts::TAU;
        let a = az.rem_euclid(tau);
        let az_r = self.azimuths_rad;
        let ts = self.timestamps_us;
        let n = az_r.len();
        let i = az_r.partition_point(|&x| x <= a);
        if i == 0 || i == n {
            let d_first = (az_r[0] - a).rem_euclid(tau);
            let d_last = (a - az_r[n - 1]).rem_euclid(tau);
            return if d_first < d_last {
                ts[0] as f64
            } else {
                ts[n - 1] as f64
            };
        }
        let r = (a - az_r[i - 1]) / (az_r[i] - az_r[i - 1]);
        ts[i - 1] as f64 + r * (ts[i] - ts[i - 1]) as f64
    }
}

/// `T_enu_sensor` at `t_us` from a pose track, with constant-velocity
/// extrapolation up to `max_extra_us` beyond its span.
pub fn sensor_pose_at(poses: &PoseTrack, t_us: i64, max_extra_us: i64) -> Result<PoseSample> {
    let (a, b) = poses.span_us();
    if (a..=b).contains(&t_us) {
        return poses.interpolate(t_us);
    }
    let s = if t_us < a {
        &poses.samples()[0]
    } else {
        &poses.samples()[poses.samples().len() - 1]
    };
    let dt_us = t_us - s.t_us;
    if dt_us.abs() > max_extra_us {
        return poses.interpolate(t_us); // the span error
    }
    let dt = dt_us as f64 * 1e-6;
    let p = s.T_enu_sensor.translation.vector + s.v_enu_mps * dt;
    let q = s.T_enu_sensor.rotation * so3::exp_q(&(s.w_sensor_radps * dt));
    Ok(PoseSample {
        t_us,
        T_enu_sensor: Isometry3::from_parts(Translation3::from(p), q),
        v_enu_mps: s.v_enu_mps,
        w_sensor_radps: s.w_sensor_radps,
    })
}

/// Result of one scan's transfer.
#[derive(Debug, Clone, Default)]
pub struct ScanTransfer {
    pub boxes: Vec<LabelBox>,
    /// Track/scan pairs skipped because a pose or the trajectory was not
    /// available at the needed time.
    pub skipped: usize,
}

/// A world box pose and velocity in the radar frame at the same instant:
/// centre `(x, y, z)`, yaw of the length axis from +x toward +y, velocity
/// in radar axes: `T_R = T_enu_radar⁻¹ · T_enu_box`, `v_R = C_enu_radarᵀ v_enu`.
pub fn in_radar_frame(
    T_enu_radar: &Isometry3<f64>,
    T_enu_box: &Isometry3<f64>,
    v_enu_mps: &Vector3<f64>,
) -> ([f64; 3], f64, [f64; 3]) {
    let T_r_box = T_enu_radar.inverse() * T_enu_box;
    let axis = T_r_box.rotation * Vector3::x();
    let v = T_enu_radar.rotation.inverse() * v_enu_mps;
    let c = T_r_box.translation.vector;
    ([c.x, c.y, c.z], axis.y.atan2(axis.x), [v.x, v.y, v.z])
}

fn radar_box(
    track: &RefinedTrack,
    T_enu_radar: &Isometry3<f64>,
    t_us: i64,
    source: &str,
) -> LabelBox {
    let st = track.trajectory.box_at_unbounded(t_us);
    let (c, yaw, v) = in_radar_frame(T_enu_radar, &st.T_enu_box, &st.velocity_enu_mps);
    LabelBox {
        track_id: Some(track.track_id.clone()),
        class: track.class.clone(),
        x: c[0],
        y: c[1],
        z: Some(c[2]),
        yaw,
        l: track.l,
        w: track.w,
        h: Some(track.h),
        vx: Some(v[0]),
        vy: Some(v[1]),
        score: Some(track.score),
        t_us: Some(t_us),
        doppler: None,
        source: Some(source.to_string()),
        box_id: None,
        keyframe: None,
    }
}

/// The azimuth-crossing time t* of `track` in `scan` (µs), or `None`
/// without a temporal overlap. Errors only for missing radar poses.
pub fn crossing_time_us(
    track: &RefinedTrack,
    scan: &ScanTiming<'_>,
    radar_poses: &PoseTrack,
    cfg: &TransferConfig,
) -> Result<Option<i64>> {
    let (s0, s1) = scan.span_us();
    let (a, b) = track.trajectory.span_us();
    let (o0, o1) = (
        s0.max(a - cfg.track_margin_us),
        s1.min(b + cfg.track_margin_us),
    );
    if o0 > o1 {
        return Ok(None);
    }
    let azimuth_at = |t: i64| -> Result<f64> {
        let p = track.trajectory.box_at_unbounded(t).centre_enu();
        let r = sensor_pose_at(radar_poses, t, cfg.pose_extrapolation_us)?;
        let q = r.T_enu_sensor.inverse() * Point3::from(p);
        Ok(q.y.atan2(q.x))
    };
    crossing_time_between(scan, (o0, o1), azimuth_at, cfg.fixed_point_iterations).map(Some)
}

/// t* (µs) of a target whose azimuth in the radar frame at time `t` is
/// `azimuth_at(t)`, within the window `[o0, o1]` of one scan: the beam
/// times at the target's azimuth at both ends, averaged (the paper's
/// estimate), or on the azimuth seam the self-consistent end; then
/// `fixed_point_iterations` refinements `t <- beam(az(t))`. The one
/// definition of t*: the transfer stage and manual annotation both use it.
pub fn crossing_time_between(
    scan: &ScanTiming<'_>,
    (o0, o1): (i64, i64),
    azimuth_at: impl Fn(i64) -> Result<f64>,
    fixed_point_iterations: usize,
) -> Result<i64> {
    let (s0, s1) = scan.span_us();
    let b0 = scan.beam_time_us(azimuth_at(o0)?);
    let b1 = scan.beam_time_us(azimuth_at(o1)?);
    let half = 0.5 * (s1 - s0) as f64;
    let mut t = if (b0 - b1).abs() <= half {
        0.5 * (b0 + b1)
    } else {
        let resid = |c: f64| -> Result<f64> {
            Ok((scan.beam_time_us(azimuth_at(c.round() as i64)?) - c).abs())
        };
        if resid(b0)? <= resid(b1)? { b0 } else { b1 }
    };
    for _ in 0..fixed_point_iterations {
        t = scan.beam_time_us(azimuth_at(t.round() as i64)?);
    }
    Ok(t.round() as i64)
}

/// Transfers every (kept) track overlapping `scan` into its radar frame at t*.
pub fn transfer_scan(
    scan: &ScanTiming<'_>,
    radar_poses: &PoseTrack,
    tracks: &[RefinedTrack],
    cfg: &TransferConfig,
) -> ScanTransfer {
    let mut out = ScanTransfer::default();
    for track in tracks.iter().filter(|t| t.keep || !cfg.only_kept) {
        let t_star = match crossing_time_us(track, scan, radar_poses, cfg) {
            Ok(Some(t)) => t,
            Ok(None) => continue,
            Err(_) => {
                out.skipped += 1;
                continue;
            }
        };
        if !track.trajectory.covers(t_star) {
            out.skipped += 1;
            continue;
        }
        let Ok(r) = sensor_pose_at(radar_poses, t_star, cfg.pose_extrapolation_us) else {
            out.skipped += 1;
            continue;
        };
        let b = radar_box(track, &r.T_enu_sensor, t_star, "trajectory-t*");
        if b.x.hypot(b.y) <= cfg.max_range_m {
            out.boxes.push(b);
        }
    }
    out
}

/// Nearest-lidar-frame baseline: each (kept) track's trajectory box at the
/// lidar frame nearest the scan timestamp `scan_time_us` (the lidar pose
/// samples are the frames), carried into the radar frame with the lidar
/// pose at that frame and the static `T_radar_lidar`, ignoring target and
/// ego motion between the two instants. Boxes carry `t_us` = the lidar
/// frame's time.
pub fn transfer_scan_nearest_frame(
    scan_time_us: i64,
    lidar_poses: &PoseTrack,
    T_radar_lidar: &Isometry3<f64>,
    tracks: &[RefinedTrack],
    cfg: &TransferConfig,
) -> ScanTransfer {
    let mut out = ScanTransfer::default();
    let frames = lidar_poses.samples();
    let i = frames.partition_point(|s| s.t_us < scan_time_us);
    let nearest = [i.checked_sub(1), (i < frames.len()).then_some(i)]
        .into_iter()
        .flatten()
        .min_by_key(|&j| ((frames[j].t_us - scan_time_us).abs(), frames[j].t_us));
    let Some(j) = nearest else {
        return out;
    };
    let lidar = &frames[j];
    let T_enu_radar_equiv = lidar.T_enu_sensor * T_radar_lidar.inverse();
    for track in tracks.iter().filter(|t| t.keep || !cfg.only_kept) {
        let (a, b) = track.trajectory.span_us();
        if lidar.t_us < a - cfg.track_margin_us || lidar.t_us > b + cfg.track_margin_us {
            continue;
        }
        let bx = radar_box(track, &T_enu_radar_equiv, lidar.t_us, "nearest-lidar-frame");
        if bx.x.hypot(bx.y) <= cfg.max_range_m {
            out.boxes.push(bx);
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::trajectory::{RefineConfig, TrackBox, TrackInput, refine_track};
    use nalgebra::{Matrix3, Rotation3, UnitQuaternion};

    const T0: i64 = 1_000_000_000;

    /// Radar at the origin facing east (x east, y south, z down), static.
    fn radar_poses() -> PoseTrack {
        let c = Rotation3::from_matrix_unchecked(Matrix3::new(
            1.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, -1.0,
        ));
        let q = UnitQuaternion::from_rotation_matrix(&c);
        let samples = (0..20)
            .map(|k| PoseSample {
                t_us: T0 + k * 250_000,
                T_enu_sensor: Isometry3::from_parts(Translation3::new(0.0, 0.0, 2.0), q),
                v_enu_mps: Vector3::zeros(),
                w_sensor_radps: Vector3::zeros(),
            })
            .collect();
        PoseTrack::new(samples, "test radar").unwrap()
    }

    fn parked(x: f64, y: f64) -> RefinedTrack {
        let boxes = (0..40)
            .map(|k| TrackBox {
                t_us: T0 + k * 100_000,
                x,
                y,
                z: 0.8,
                yaw_rad: 0.0,
                l: 4.5,
                w: 1.9,
                h: 1.6,
                score: 0.9,
                velocity_enu_mps: None,
            })
            .collect();
        let t = TrackInput {
            track_id: "p".into(),
            class: "Car".into(),
            boxes,
        };
        refine_track(&t, &RefineConfig::default()).unwrap()
    }

    fn scan(start_us: i64) -> (Vec<i64>, Vec<f64>) {
        let ts = (0..400).map(|i| start_us + i * 625).collect();
        let az = (0..400)
            .map(|i| (i as f64 + 0.5) * std::f64::consts::TAU / 400.0)
            .collect();
        (ts, az)
    }

    #[test]
    fn beam_time_interpolates_and_handles_the_seam() {
        let (ts, az) = scan(T0);
        let s = ScanTiming::new(&ts, &az).unwrap();
        let step = std::f64::consts::TAU / 400.0;
        assert!((s.beam_time_us(10.5 * step) - (T0 + 6250) as f64).abs() < 1e-6);
        assert!((s.beam_time_us(10.75 * step) - (T0 + 6250) as f64 - 156.25).abs() < 1e-6);
        // In the seam gap: just before 2π is the end, just after 0 the start.
        assert_eq!(s.beam_time_us(-0.1 * step), ts[399] as f64);
        assert_eq!(s.beam_time_us(0.1 * step), ts[0] as f64);
        assert!(ScanTiming::new(&ts[..3], &az[..2]).is_err());
        let mut bad = az.clone();
        bad[5] = bad[4];
        let e = ScanTiming::new(&ts, &bad).unwrap_err().to_string();
        assert!(e.contains("row 5"), "{e}");
    }

    #[test]
    fn t_star_is_the_beam_time_at_the_vehicle_azimuth() {
        let poses = radar_poses();
        let (ts, az) = scan(T0 + 1_000_000);
        let timing = ScanTiming::new(&ts, &az).unwrap();
        let cfg = TransferConfig::default();
        // 20 m east and 20 m south: radar (20, 20), azimuth 45°, row 49.5.
        let t = parked(20.0, -20.0);
        let t_star = crossing_time_us(&t, &timing, &poses, &cfg)
            .unwrap()
            .unwrap();
        assert!(
            (t_star - (T0 + 1_000_000 + 49 * 625 + 312)).abs() <= 1,
            "{t_star}"
        );
        let out = transfer_scan(&timing, &poses, std::slice::from_ref(&t), &cfg);
        let b = &out.boxes[0];
        assert!(
            (b.x - 20.0).abs() < 1e-3 && (b.y - 20.0).abs() < 1e-3,
            "{b:?}"
        );
        assert!(
            b.yaw.abs() < 1e-3 && (b.z.unwrap() - 1.2).abs() < 1e-3,
            "{b:?}"
        );
        // Straight ahead but slightly left (azimuth just below 2π): the beam
        // sees it at the end of the scan, not in the middle.
        let t = parked(30.0, 0.05);
        let t_star = crossing_time_us(&t, &timing, &poses, &cfg)
            .unwrap()
            .unwrap();
        assert!(t_star > ts[390], "{t_star} vs end {}", ts[399]);
        // No overlap: a scan after the track.
        let (ts2, az2) = scan(T0 + 9_000_000);
        let late = ScanTiming::new(&ts2, &az2).unwrap();
        assert_eq!(crossing_time_us(&t, &late, &poses, &cfg).unwrap(), None);
    }

    #[test]
    fn sensor_pose_extrapolates_a_little_only() {
        let poses = radar_poses();
        let (_, b) = poses.span_us();
        assert!(sensor_pose_at(&poses, b + 100_000, 200_000).is_ok());
        assert!(sensor_pose_at(&poses, b + 300_000, 200_000).is_err());
    }
}
