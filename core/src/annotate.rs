//! Manual radar annotation: the time a drawn box holds, and keyframe
//! interpolation of a track in the world frame at each box's own t*.
//!
//! A spinning radar sees each azimuth at a different time, so a box drawn
//! on a scan image holds the instant the beam crossed the vehicle: the beam
//! time at the azimuth of the box centre ([`drawn_box_time_us`]; the same
//! t* definition as the transfer stage, [`crate::transfer`]). Its
//! coordinates are radar coordinates at that instant.
//!
//! Interpolation between keyframes (radar boxes at their own t*) runs in
//! the world (ENU) frame: every keyframe is lifted to ENU through the radar
//! pose at its t*, a path is fitted through them, and each scan in between
//! gets the path's box at *its* t*, found by the fixed point
//! `t <- beam(azimuth of centre(t) in the radar frame at t)` (t* depends on
//! where the box is) through [`crate::transfer::crossing_time_between`].
//!
//! Paths ([`InterpolationMethod`]):
//! - `constant-velocity`: straight segments between consecutive keyframes,
//!   position and heading linear in time (constant velocity and yaw rate
//!   per segment);
//! - `gp`: the WNOA GP of the refine stage ([`crate::trajectory::fit`],
//!   Barfoot, *State Estimation for Robotics*, §11.3), fitted to the
//!   keyframes with tight measurement noise, so the path passes through
//!   them with continuous velocity;
//! - `auto`: `gp` with three or more keyframes, else `constant-velocity`;
//! - `linear`: the baseline of image label tools (CVAT, Segments.ai): box
//!   parameters linear in the radar frame between keyframes, at the scan
//!   timestamps, ignoring ego motion and the beam time. Kept for comparison.
//!
//! Deviations: none from the paper (it has no manual annotation); the GP
//! noise for keyframes (`KEYFRAME_SIGMA_*`) is our choice.

#![allow(non_snake_case)]

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};

use crate::boreas::poses::PoseTrack;
use crate::geometry::frames::wrap_angle;
use crate::labels::LabelBox;
use crate::trajectory::{RefineConfig, TrackBox, Trajectory, fit::fit_boxes};
use crate::transfer::{ScanTiming, crossing_time_between, in_radar_frame, sensor_pose_at};
use crate::{Error, Result};

/// Fixed-point refinements of an interpolated box's t*.
pub const FIXED_POINT_ITERATIONS: usize = 3;
/// Constant-velocity radar pose extrapolation allowed beyond the pose
/// track, µs (as [`crate::transfer::TransferConfig`]'s default).
pub const POSE_EXTRAPOLATION_US: i64 = 200_000;
/// Keyframe position noise of the GP fit, m.
pub const KEYFRAME_SIGMA_POSITION_M: f64 = 0.02;
/// Keyframe rotation noise of the GP fit, rad.
pub const KEYFRAME_SIGMA_ROTATION_RAD: f64 = 0.005;

/// The instant (µs) a box drawn with centre `(x_m, y_m)` on a scan holds:
/// the beam time at the centre's azimuth.
pub fn drawn_box_time_us(scan: &ScanTiming<'_>, x_m: f64, y_m: f64) -> i64 {
    scan.beam_time_us(y_m.atan2(x_m)).round() as i64
}

/// How boxes between keyframes are computed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum InterpolationMethod {
    /// `gp` with three or more keyframes, else `constant-velocity`.
    #[default]
    Auto,
    ConstantVelocity,
    Gp,
    /// Radar-frame box parameters linear between keyframes at scan timestamps.
    Linear,
}

/// A keyframe lifted to the world frame.
#[derive(Debug, Clone, PartialEq)]
pub struct WorldKeyframe {
    /// The keyframe box's own time, µs.
    pub t_us: i64,
    /// Box centre in ENU, m.
    pub centre_enu: Vector3<f64>,
    /// ENU yaw of the length axis, counter-clockwise from east, rad.
    pub yaw_enu_rad: f64,
}

/// Lifts a radar-frame box holding instant `t_us` to ENU through the radar
/// pose `T_enu_radar` at that instant.
pub fn lift_keyframe(b: &LabelBox, t_us: i64, T_enu_radar: &Isometry3<f64>) -> WorldKeyframe {
    let c_r = Vector3::new(b.x, b.y, b.z.unwrap_or(0.0));
    let axis_r = Vector3::new(b.yaw.cos(), b.yaw.sin(), 0.0);
    let c = T_enu_radar * nalgebra::Point3::from(c_r);
    let axis = T_enu_radar.rotation * axis_r;
    WorldKeyframe {
        t_us,
        centre_enu: c.coords,
        yaw_enu_rad: axis.y.atan2(axis.x),
    }
}

/// A path through keyframes in ENU.
#[derive(Debug, Clone)]
pub enum WorldPath {
    /// Straight segments, heading linear per segment (unwrapped yaws).
    Segments(Vec<WorldKeyframe>),
    /// The WNOA GP through the keyframes.
    Gp(Trajectory),
}

/// Box pose (z up, x along the length axis) and velocity in ENU at one instant.
#[derive(Debug, Clone, PartialEq)]
pub struct WorldBox {
    pub T_enu_box: Isometry3<f64>,
    pub velocity_enu_mps: Vector3<f64>,
}

fn enu_pose(c: &Vector3<f64>, yaw: f64) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::from(*c),
        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw),
    )
}

impl WorldPath {
    /// Fits the path of `method` (not `linear`, which has no world path)
    /// through keyframes sorted by strictly increasing `t_us` (at least 2).
    pub fn fit(keyframes: &[WorldKeyframe], method: InterpolationMethod) -> Result<WorldPath> {
        if keyframes.len() < 2 {
            return Err(Error::invalid(
                "keyframes",
                format!(
                    "interpolation needs at least 2 keyframes, got {}",
                    keyframes.len()
                ),
            ));
        }
        if let Some(i) = (1..keyframes.len()).find(|&i| keyframes[i].t_us <= keyframes[i - 1].t_us)
        {
            return Err(Error::invalid(
                "keyframes",
                format!("keyframe {i} does not come after keyframe {}", i - 1),
            ));
        }
        let use_gp = match method {
            InterpolationMethod::Gp => true,
            InterpolationMethod::Auto => keyframes.len() >= 3,
            InterpolationMethod::ConstantVelocity => false,
            InterpolationMethod::Linear => {
                return Err(Error::invalid(
                    "method",
                    "linear interpolation runs in the radar frame, not on a world path",
                ));
            }
        };
        // Unwrap the yaws so consecutive headings differ by less than pi.
        let mut kfs = keyframes.to_vec();
        for i in 1..kfs.len() {
            let d = wrap_angle(kfs[i].yaw_enu_rad - kfs[i - 1].yaw_enu_rad);
            kfs[i].yaw_enu_rad = kfs[i - 1].yaw_enu_rad + d;
        }
        if !use_gp {
            return Ok(WorldPath::Segments(kfs));
        }
        let boxes: Vec<TrackBox> = kfs
            .iter()
            .map(|k| TrackBox {
                t_us: k.t_us,
                x: k.centre_enu.x,
                y: k.centre_enu.y,
                z: k.centre_enu.z,
                yaw_rad: wrap_angle(k.yaw_enu_rad),
                l: 4.0,
                w: 2.0,
                h: 1.5,
                score: 1.0,
                velocity_enu_mps: None,
            })
            .collect();
        let cfg = RefineConfig {
            sigma_position_m: [KEYFRAME_SIGMA_POSITION_M; 3],
            sigma_rotation_rad: [KEYFRAME_SIGMA_ROTATION_RAD; 3],
            max_extrapolation_us: i64::MAX / 4,
            ..RefineConfig::default()
        };
        Ok(WorldPath::Gp(fit_boxes(&boxes, &cfg)?.trajectory))
    }

    /// The box at `t_us` (constant velocity beyond the ends).
    pub fn at(&self, t_us: i64) -> WorldBox {
        match self {
            WorldPath::Gp(traj) => {
                let s = traj.box_at_unbounded(t_us);
                WorldBox {
                    T_enu_box: s.T_enu_box,
                    velocity_enu_mps: s.velocity_enu_mps,
                }
            }
            WorldPath::Segments(k) => {
                let n = k.len();
                let i = k.partition_point(|f| f.t_us <= t_us).clamp(1, n - 1);
                let (a, b) = (&k[i - 1], &k[i]);
                let dt_s = (b.t_us - a.t_us) as f64 * 1e-6;
                let s = (t_us - a.t_us) as f64 * 1e-6 / dt_s;
                let c = a.centre_enu + (b.centre_enu - a.centre_enu) * s;
                let yaw = a.yaw_enu_rad + (b.yaw_enu_rad - a.yaw_enu_rad) * s;
                WorldBox {
                    T_enu_box: enu_pose(&c, yaw),
                    velocity_enu_mps: (b.centre_enu - a.centre_enu) / dt_s,
                }
            }
        }
    }
}

/// An interpolated box in one scan's radar frame at its own t*.
#[derive(Debug, Clone, PartialEq)]
pub struct PlacedBox {
    pub t_us: i64,
    pub x: f64,
    pub y: f64,
    pub z: f64,
    pub yaw: f64,
    pub vx: f64,
    pub vy: f64,
}

/// The path's box in `scan` at its own azimuth-crossing time.
pub fn place_in_scan(
    path: &WorldPath,
    scan: &ScanTiming<'_>,
    radar_poses: &PoseTrack,
) -> Result<PlacedBox> {
    let azimuth_at = |t: i64| -> Result<f64> {
        let c = path.at(t).T_enu_box.translation.vector;
        let r = sensor_pose_at(radar_poses, t, POSE_EXTRAPOLATION_US)?;
        let q = r.T_enu_sensor.inverse() * nalgebra::Point3::from(c);
        Ok(q.y.atan2(q.x))
    };
    let t_star = crossing_time_between(scan, scan.span_us(), azimuth_at, FIXED_POINT_ITERATIONS)?;
    let r = sensor_pose_at(radar_poses, t_star, POSE_EXTRAPOLATION_US)?;
    let wb = path.at(t_star);
    let (c, yaw, v) = in_radar_frame(&r.T_enu_sensor, &wb.T_enu_box, &wb.velocity_enu_mps);
    Ok(PlacedBox {
        t_us: t_star,
        x: c[0],
        y: c[1],
        z: c[2],
        yaw,
        vx: v[0],
        vy: v[1],
    })
}

/// The image-tool baseline: centre and yaw linear in the radar frame
/// between keyframe `a` on the scan at `ta_us` and `b` on the scan at
/// `tb_us`, evaluated at the scan timestamp `t_us`: `(x, y, yaw)`.
pub fn linear_in_radar_frame(
    a: &LabelBox,
    ta_us: i64,
    b: &LabelBox,
    tb_us: i64,
    t_us: i64,
) -> (f64, f64, f64) {
    let s = (t_us - ta_us) as f64 / (tb_us - ta_us) as f64;
    (
        a.x + (b.x - a.x) * s,
        a.y + (b.y - a.y) * s,
        wrap_angle(a.yaw + wrap_angle(b.yaw - a.yaw) * s),
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::boreas::poses::PoseSample;

    /// A radar driving east at `v` m/s from the origin, x forward (east),
    /// y right (south), z down.
    fn radar_poses(v: f64) -> PoseTrack {
        let flip = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI);
        let samples = (0..=40)
            .map(|i| {
                let t_us = i * 100_000;
                PoseSample {
                    t_us,
                    T_enu_sensor: Isometry3::from_parts(
                        Translation3::new(v * t_us as f64 * 1e-6, 0.0, 0.0),
                        flip,
                    ),
                    v_enu_mps: Vector3::new(v, 0.0, 0.0),
                    w_sensor_radps: Vector3::zeros(),
                }
            })
            .collect();
        PoseTrack::new(samples, "test").unwrap()
    }

    /// 400 rows over 250 ms starting at `t0_us`, azimuth i * 2π / 400.
    fn scan(t0_us: i64) -> (Vec<i64>, Vec<f64>) {
        let ts = (0..400).map(|i| t0_us + i * 625).collect();
        let az = (0..400)
            .map(|i| i as f64 * std::f64::consts::TAU / 400.0)
            .collect();
        (ts, az)
    }

    fn radar_box(x: f64, y: f64, yaw: f64) -> LabelBox {
        LabelBox {
            track_id: Some("t".into()),
            class: "Car".into(),
            x,
            y,
            z: Some(0.0),
            yaw,
            l: 4.5,
            w: 1.9,
            h: None,
            vx: None,
            vy: None,
            score: None,
            t_us: None,
            doppler: None,
            source: None,
            box_id: None,
            keyframe: None,
        }
    }

    #[test]
    fn a_drawn_box_holds_the_beam_time_at_its_azimuth() {
        let (ts, az) = scan(1_000_000);
        let timing = ScanTiming::new(&ts, &az).unwrap();
        // Straight ahead: row 0. Right (+y, azimuth pi/2): row 100.
        assert_eq!(drawn_box_time_us(&timing, 20.0, 0.0), 1_000_000);
        assert_eq!(drawn_box_time_us(&timing, 0.0, 20.0), 1_000_000 + 100 * 625);
        // Halfway between rows 50 and 51.
        let a = (50.5f64 * std::f64::consts::TAU / 400.0).tan();
        assert_eq!(
            drawn_box_time_us(&timing, 10.0, 10.0 * a),
            1_000_000 + 50 * 625 + 313
        );
    }

    /// A car overtaking on a straight road at constant speed: constant
    /// velocity and GP interpolation recover the truth at t* in every scan
    /// between keyframes, while the radar-frame linear baseline is off by
    /// the ego and target motion between the scan timestamp and t*.
    #[test]
    fn straight_overtake_is_exact_in_the_world_frame() {
        let v_ego = 20.0;
        let poses = radar_poses(v_ego);
        // Car 3.5 m to the right (south), starting 10 m ahead, at 30 m/s east.
        let car = |t_us: i64| Vector3::new(10.0 + 30.0 * t_us as f64 * 1e-6, -3.5, 0.0);
        let scans: Vec<(Vec<i64>, Vec<f64>)> = (0..9).map(|k| scan(250_000 * k as i64)).collect();
        // Truth radar box of the car in scan k at its t*.
        let truth_in = |k: usize| -> PlacedBox {
            let timing = ScanTiming::new(&scans[k].0, &scans[k].1).unwrap();
            let path = WorldPath::Segments(vec![
                WorldKeyframe {
                    t_us: 0,
                    centre_enu: car(0),
                    yaw_enu_rad: 0.0,
                },
                WorldKeyframe {
                    t_us: 4_000_000,
                    centre_enu: car(4_000_000),
                    yaw_enu_rad: 0.0,
                },
            ]);
            place_in_scan(&path, &timing, &poses).unwrap()
        };
        let kf = |k: usize| {
            let p = truth_in(k);
            let pose = sensor_pose_at(&poses, p.t_us, 0).unwrap();
            let b = radar_box(p.x, p.y, p.yaw);
            (
                lift_keyframe(&b, p.t_us, &pose.T_enu_sensor),
                b,
                scans[k].0[0],
            )
        };
        let (k0, b0, ts0) = kf(0);
        let (k4, b4, ts4) = kf(4);
        let (k8, _, _) = kf(8);
        for method in [
            InterpolationMethod::ConstantVelocity,
            InterpolationMethod::Gp,
        ] {
            let kfs = if method == InterpolationMethod::Gp {
                vec![k0.clone(), k4.clone(), k8.clone()]
            } else {
                vec![k0.clone(), k4.clone()]
            };
            let path = WorldPath::fit(&kfs, method).unwrap();
            for k in 1..4 {
                let timing = ScanTiming::new(&scans[k].0, &scans[k].1).unwrap();
                let got = place_in_scan(&path, &timing, &poses).unwrap();
                let want = truth_in(k);
                let e = (got.x - want.x).hypot(got.y - want.y);
                assert!(e < 0.02, "{method:?} scan {k}: {e} m");
                assert!(
                    (got.t_us - want.t_us).abs() <= 2,
                    "{method:?} scan {k}: t* {} vs {}",
                    got.t_us,
                    want.t_us
                );
                // Relative speed 10 m/s along +x of the radar; absolute 30 m/s.
                assert!(
                    (got.vx - 30.0).abs() < 0.05 && got.vy.abs() < 0.05,
                    "{got:?}"
                );
                assert!(got.yaw.abs() < 1e-3, "{got:?}");
            }
        }
        // The baseline at scan 2, at the scan timestamp: close here (the
        // car's azimuth, so its t* offset, barely changes between scans);
        // the simulated drives (tests/annotate_interp.rs) show where it fails.
        let timing2 = ScanTiming::new(&scans[2].0, &scans[2].1).unwrap();
        let want = truth_in(2);
        let (x, y, _) = linear_in_radar_frame(&b0, ts0, &b4, ts4, timing2.span_us().0);
        assert!((x - want.x).hypot(y - want.y) < 0.5);
    }

    #[test]
    fn fewer_than_two_keyframes_or_unsorted_are_refused() {
        let k = WorldKeyframe {
            t_us: 0,
            centre_enu: Vector3::zeros(),
            yaw_enu_rad: 0.0,
        };
        assert!(WorldPath::fit(&[k.clone()], InterpolationMethod::Auto).is_err());
        assert!(WorldPath::fit(&[k.clone(), k.clone()], InterpolationMethod::Auto).is_err());
        let k2 = WorldKeyframe {
            t_us: 10,
            ..k.clone()
        };
        assert!(WorldPath::fit(&[k, k2], InterpolationMethod::Linear).is_err());
    }

    #[test]
    fn headings_interpolate_across_the_wrap() {
        let a = WorldKeyframe {
            t_us: 0,
            centre_enu: Vector3::zeros(),
            yaw_enu_rad: 3.1,
        };
        let b = WorldKeyframe {
            t_us: 1_000_000,
            centre_enu: Vector3::new(1.0, 0.0, 0.0),
            yaw_enu_rad: -3.1,
        };
        let p = WorldPath::fit(&[a, b], InterpolationMethod::ConstantVelocity).unwrap();
        let m = p.at(500_000);
        let axis = m.T_enu_box.rotation * Vector3::x();
        let yaw = axis.y.atan2(axis.x);
        assert!((yaw.abs() - std::f64::consts::PI).abs() < 1e-9, "{yaw}");
    }
}
