//! Online tracking of spinning-radar boxes with a birth-velocity prior (the
//! project paper, Section III-C "Doppler Velocity Prior for Tracking", and
//! its Table III / Fig. 5 experiment: the same tracker, varying only the
//! velocity a new track starts with).
//!
//! [`track_radar`] runs the one tracker of [`crate::tracking`] online over
//! radar-frame box scans (4 Hz) and returns, per scan, the confirmed tracks'
//! boxes in the radar frame.
//!
//! # Frames and velocities
//!
//! - Radar frame (radlab-json `frame: "radar"`, Boreas radar convention):
//!   x forward, y right, z down; a box `yaw` is the length axis' angle from
//!   +x toward +y, i.e. the axis is `(cos yaw, sin yaw, 0)` in radar axes.
//! - World frame: ENU through `T_enu_radar(t)` of the radar pose track
//!   ([`PoseTrack`], maps radar-frame points into ENU). Each box is taken to
//!   the world with the pose at **its own time** `t_us` (t*, the
//!   azimuth-crossing time of the truth or transferred boxes; the scan
//!   timestamp when absent), and a track box goes back with the pose at the
//!   time of the box it was updated with, so an unchanged box round-trips
//!   exactly. Poses are interpolated ([`PoseTrack::interpolate`]); boxes of
//!   the first and last half scan lie outside a pose track sampled at scan
//!   timestamps and use a constant-velocity extrapolation of up to
//!   [`RADAR_POSE_EXTRAPOLATION_US`] ([`crate::transfer::sensor_pose_at`]).
//! - **Box times** ([`RadarTrackOptions::predict_to_box_time`], on by
//!   default): a track is predicted to each box's own time t* for
//!   association and update ([`Tracker::step_with`]), since the boxes of one
//!   scan are up to a scan (250 ms) apart. With it off (the behaviour before
//!   issue 18, kept for the comparison) every box is taken at the scan
//!   timestamp: the within-scan offset `t* − t_scan` then shifts a vehicle
//!   by `v (t* − t_scan)` (3.75 m at 30 m/s and 125 ms), nearly constant
//!   along a track but jumping when a vehicle crosses the scan's start
//!   azimuth or when boxes of a track land on either side of it.
//! - **Box velocities `vx`, `vy` are absolute** (over ground) and expressed
//!   in the radar axes at the box time: `v_R = C_enu_radarᵀ · v_enu`, *not*
//!   relative to the ego (radlab-json docs of [`LabelBox`]; the simulator's
//!   `sim::truth::box_in_sensor` rotates the vehicle's ENU velocity into the
//!   radar axes without subtracting the ego's; the transfer stage writes
//!   `C_enu_radar(t*)ᵀ · v_enu(t*)`). World velocity:
//!   `v_enu = C_enu_radar · (vx, vy, 0)` (the vertical component of a
//!   radar-frame velocity is not stored and taken as 0).
//! - **`doppler.v_long` is absolute** too: the vehicle estimator
//!   ([`crate::doppler::VehicleDopplerEstimator`]) runs on the
//!   ego-Doppler-corrected scan, so the residual Doppler is the target's own
//!   velocity over ground projected on the beams (docs/design/doppler.md §6.5); `v_long`
//!   is the signed speed along the box length axis `(cos yaw, sin yaw)` in
//!   radar axes (after the estimator's 2 m/s deadband, so small speeds are
//!   exactly 0). The paper's prior is `v̂ [cos ψ, sin ψ]` in radar axes,
//!   rotated to the world like any radar-frame velocity. The heading's 180°
//!   ambiguity cancels (ψ + π flips `v̂`).
//! - Output `vx`, `vy`: the track's world velocity rotated back into the
//!   radar axes of the output box's time (absolute, same convention as the
//!   input).
//!
//! # Birth priors ([`BirthPrior`])
//!
//! - `Zero`: every track starts at rest with the tracker's wide
//!   `init_velocity_std_mps` (the paper's "zero init.").
//! - `Doppler`: a box with `doppler.v_long = Some(v)` starts its track with
//!   `v [cos yaw, sin yaw]` (std `birth_velocity_std_mps`); a box without a
//!   `doppler` or with `v_long: null` gets no prior (as `Zero`).
//! - `GroundTruth`: the box's own `vx`, `vy` (a box without them gets no
//!   prior), the paper's privileged GT-velocity prior.
//!
//! - `DopplerMeasurement` (issue 18, the paper's stated next step): Doppler
//!   as a measurement, not only a birth prior. Every box with
//!   `doppler.v_long = Some(v)` is a 1-D measurement of the track velocity
//!   along the box heading, `v = (cos ψ, sin ψ) · v_track`, with variance
//!   `σ²` from `doppler.v_long_std` (default [`DOPPLER_DEFAULT_STD_MPS`]
//!   when absent, floored at [`DOPPLER_MIN_STD_MPS`]; a deadband zero gets
//!   at least the variance of the deadband, `(2 m/s)²/3`). It is applied
//!   with the position update only when `ν²/S ≤` [`DOPPLER_GATE_CHI2`]
//!   (χ²₁ at 99 %), so a wrong estimate cannot drag a track. At birth (ungated) the
//!   track starts at rest with the wide `init_velocity_std_mps`, then takes
//!   the measurement and a zero across-heading velocity with
//!   `birth_velocity_std_mps` (the paper's along-the-axis assumption), i.e.
//!   the anisotropic prior of docs/design/fusion-tracking.md §8: tight along the
//!   heading, loose across it.
//!
//! `Zero`, `Doppler` and `GroundTruth` only affect births: association,
//! update and output are the same for the three.

#![allow(non_snake_case)]

use nalgebra::{Isometry3, Point3, Vector3};

use super::{AxisVelocity, BoxExtras, Tracker, TrackerConfig, WorldBox};
use crate::boreas::poses::PoseTrack;
use crate::fusion::BoxClass;
use crate::geometry::frames::wrap_angle;
use crate::labels::{DopplerEstimate, LabelBox, LabelScan};
use crate::transfer::sensor_pose_at;
use crate::{Error, Result};

/// How far beyond the radar pose track a box time may lie (constant-velocity
/// extrapolation), µs: one 4 Hz scan, since poses sampled at scan timestamps
/// (row 199) leave half a scan uncovered at each end of a sequence.
pub const RADAR_POSE_EXTRAPOLATION_US: i64 = 250_000;

/// Height used for a box without `h`, m (a car; the BEV tracker only
/// smooths it).
pub const DEFAULT_BOX_HEIGHT_M: f64 = 1.5;

/// Doppler measurement std when a box has no `doppler.v_long_std`, m/s
/// (the paper: errors "typically 1–2 m/s", Section IV-C).
pub const DOPPLER_DEFAULT_STD_MPS: f64 = 1.5;
/// Floor of the Doppler measurement std, m/s: the estimate assumes motion
/// along the box axis, which a turning or sliding vehicle breaks by more
/// than the pair spread shows.
pub const DOPPLER_MIN_STD_MPS: f64 = 0.5;
/// Gate of the Doppler measurement on `ν²/S` (χ² with 1 dof, 99 %).
pub const DOPPLER_GATE_CHI2: f64 = 6.635;

/// Options of [`track_radar_with`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RadarTrackOptions {
    /// Predict tracks to each box's own time `t_us` (default true; false:
    /// the scan timestamp for every box, the behaviour before issue 18).
    pub predict_to_box_time: bool,
}

impl Default for RadarTrackOptions {
    fn default() -> Self {
        RadarTrackOptions {
            predict_to_box_time: true,
        }
    }
}

/// The velocity a new radar track starts with.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BirthPrior {
    /// At rest, wide velocity uncertainty (the paper's zero init.).
    Zero,
    /// The box's single-scan Doppler speed `doppler.v_long` along its heading.
    Doppler,
    /// The box's own (ground-truth) `vx`, `vy`.
    GroundTruth,
    /// `doppler.v_long` with its variance as a gated measurement of every
    /// box (module docs).
    DopplerMeasurement,
}

impl BirthPrior {
    /// All choices, in the paper's table order, then radlab's measurement.
    pub const ALL: [BirthPrior; 4] = [
        BirthPrior::Zero,
        BirthPrior::Doppler,
        BirthPrior::GroundTruth,
        BirthPrior::DopplerMeasurement,
    ];

    /// `"zero"`, `"doppler"`, `"groundtruth"` or `"doppler-measurement"`
    /// (exact spelling).
    pub fn parse(s: &str) -> Option<BirthPrior> {
        BirthPrior::ALL.into_iter().find(|p| p.as_str() == s)
    }

    /// The name [`Self::parse`] accepts.
    pub fn as_str(&self) -> &'static str {
        match self {
            BirthPrior::Zero => "zero",
            BirthPrior::Doppler => "doppler",
            BirthPrior::GroundTruth => "groundtruth",
            BirthPrior::DopplerMeasurement => "doppler-measurement",
        }
    }
}

impl std::fmt::Display for BirthPrior {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// The lidar tracker's config ([`TrackerConfig::default`]) for 4 Hz radar
/// boxes. Every time constant of the tracker is in seconds, so the filter
/// (process noise, random walks, track death after `max_unmatched_s`) needs
/// no rescaling for the lower rate. Changed fields:
///
/// - `min_hits`: 3 → 1. MCTrack confirms a track at birth (its tentative
///   status was found unnecessary; docs/design/fusion-tracking.md §3.5), and the paper
///   runs MCTrack. At 4 Hz, three hits cost the first 0.5 s of every track
///   (two scans of misses), 1.25 s of drive at 10 Hz-equivalent frames.
/// - `birth_velocity_std_mps`: 1 → 2 m/s. A radar prior is a single-scan
///   Doppler estimate whose error the paper reports as "typically 1–2 m/s"
///   (82.3 % within 2 m/s, heavy tails; Section IV-C), not a lidar
///   velocity. The same std is used for the ground-truth prior, so the
///   three priors differ only in the birth velocity itself (as in the
///   paper's experiment).
///
/// Unchanged on purpose: `gate_distance_m` (10 m is 40 m/s of unpredicted
/// motion over one scan, more than any vehicle), the Ro_GDIoU thresholds
/// (MCTrack's, independent of the rate), `position_std_m` (the input boxes
/// carry no uncertainty; keeping the lidar value keeps the experiment about
/// the prior), `online_max_predicted_frames = 0` (report only tracks
/// supported by a box in this scan, like MCTrack's car classes).
pub fn radar_tracker_config() -> TrackerConfig {
    TrackerConfig {
        min_hits: 1,
        birth_velocity_std_mps: 2.0,
        ..TrackerConfig::default()
    }
}

/// Planar velocity `(vx, vy, 0)` in radar axes, in ENU axes (x, y).
fn radar_velocity_to_world(T_enu_radar: &Isometry3<f64>, v: [f64; 2]) -> [f64; 2] {
    let w = T_enu_radar.rotation * Vector3::new(v[0], v[1], 0.0);
    [w.x, w.y]
}

/// Planar ENU velocity `(vx, vy, 0)` in radar axes (x, y).
fn world_velocity_to_radar(T_enu_radar: &Isometry3<f64>, v: [f64; 2]) -> [f64; 2] {
    let r = T_enu_radar.rotation.inverse() * Vector3::new(v[0], v[1], 0.0);
    [r.x, r.y]
}

/// A radar-frame box (radar yaw, z down) as a world box; `z_radar` is the
/// radar-frame z of the centre.
fn radar_box_to_world(
    b: &LabelBox,
    class: BoxClass,
    z_radar: f64,
    h: f64,
    T_enu_radar: &Isometry3<f64>,
) -> WorldBox {
    let c = T_enu_radar * Point3::new(b.x, b.y, z_radar);
    let axis = T_enu_radar.rotation * Vector3::new(b.yaw.cos(), b.yaw.sin(), 0.0);
    WorldBox {
        class,
        x: c.x,
        y: c.y,
        z: c.z,
        l: b.l,
        w: b.w,
        h,
        yaw: wrap_angle(axis.y.atan2(axis.x)),
        score: b.score.unwrap_or(1.0),
        init_velocity: None,
    }
}

/// World centre and yaw (from +x toward +y of ENU) in the radar frame:
/// `(x, y, z, yaw)`.
fn world_pose_to_radar(
    x: f64,
    y: f64,
    z: f64,
    yaw: f64,
    T_enu_radar: &Isometry3<f64>,
) -> (f64, f64, f64, f64) {
    let inv = T_enu_radar.inverse();
    let c = inv * Point3::new(x, y, z);
    let axis = inv.rotation * Vector3::new(yaw.cos(), yaw.sin(), 0.0);
    (c.x, c.y, c.z, wrap_angle(axis.y.atan2(axis.x)))
}

/// The birth velocity of box `b` (radar axes, m/s) under `prior`.
fn prior_velocity_radar(b: &LabelBox, prior: BirthPrior) -> Option<[f64; 2]> {
    match prior {
        BirthPrior::Zero | BirthPrior::DopplerMeasurement => None,
        BirthPrior::Doppler => {
            let v = b.doppler.and_then(|d: DopplerEstimate| d.v_long)?;
            Some([v * b.yaw.cos(), v * b.yaw.sin()])
        }
        BirthPrior::GroundTruth => Some([b.vx?, b.vy?]),
    }
}

/// The Doppler measurement of box `b` in world axes (`T` its pose), under
/// [`BirthPrior::DopplerMeasurement`].
fn doppler_measurement(
    b: &LabelBox,
    T: &Isometry3<f64>,
    cfg: &TrackerConfig,
) -> Option<AxisVelocity> {
    let d = b.doppler?;
    let v = d.v_long?;
    let std = d
        .v_long_std
        .filter(|s| s.is_finite() && *s > 0.0)
        .unwrap_or(DOPPLER_DEFAULT_STD_MPS)
        .max(DOPPLER_MIN_STD_MPS);
    let mut var = std * std;
    if v == 0.0 {
        // A deadband zero: the raw estimate was anywhere in (−2, 2) m/s.
        var = var.max(4.0 / 3.0);
    }
    let axis = radar_velocity_to_world(T, [b.yaw.cos(), b.yaw.sin()]);
    let n = axis[0].hypot(axis[1]);
    Some(AxisVelocity {
        axis: [axis[0] / n, axis[1] / n],
        v_mps: v,
        var_m2ps2: var,
        gate_chi2: DOPPLER_GATE_CHI2,
        birth_across_var_m2ps2: Some(cfg.birth_velocity_std_mps.powi(2)),
    })
}

/// What the output needs of an input box: its pose time and what to copy.
#[derive(Debug, Clone, Copy)]
struct InputInfo {
    t_us: i64,
    T_enu_radar: Isometry3<f64>,
    has_z: bool,
    has_h: bool,
    doppler: Option<DopplerEstimate>,
}

/// Online radar tracking of radar-frame box scans (one [`LabelScan`] per
/// radar scan, strictly increasing `timestamp_us`), in the world frame
/// through `radar_poses` (`T_enu_radar` at each box's `t_us`, else at the
/// scan timestamp; see the module docs for frames and velocities).
///
/// Birth velocity per `prior`: `Zero` none; `Doppler` `doppler.v_long`
/// along the box heading (no prior when `doppler` or `v_long` is absent);
/// `GroundTruth` the box's `vx`, `vy` (no prior when absent).
///
/// Output: the same scans (same `timestamp_us`, same order, `ego` copied),
/// each holding the boxes of the tracks confirmed in that scan, sorted by
/// track id, in the radar frame: `track_id` (decimal string of the tracker
/// id), the track's filtered pose and size, `vx`/`vy` (absolute, radar axes
/// at the box time), `score` (the matched box's, 1 when it has none),
/// `t_us` (the matched box's time; the scan timestamp for a predicted box),
/// `source: "auto"`, `doppler` copied from the matched input box, `class`;
/// `z`/`h` only when the matched box has them.
///
/// Errors name the scan (index and timestamp) and box: an invalid box
/// ([`LabelBox::check`]), a class the tracker does not know
/// ([`BoxClass::parse`]), a box time too far outside `radar_poses`, scans
/// out of order.
pub fn track_radar(
    scans: &[LabelScan],
    radar_poses: &PoseTrack,
    prior: BirthPrior,
    cfg: &TrackerConfig,
) -> Result<Vec<LabelScan>> {
    track_radar_with(
        scans,
        radar_poses,
        prior,
        cfg,
        &RadarTrackOptions::default(),
    )
}

/// [`track_radar`] with explicit [`RadarTrackOptions`].
pub fn track_radar_with(
    scans: &[LabelScan],
    radar_poses: &PoseTrack,
    prior: BirthPrior,
    cfg: &TrackerConfig,
    opts: &RadarTrackOptions,
) -> Result<Vec<LabelScan>> {
    let mut extras: Vec<BoxExtras> = Vec::new();
    let mut tracker = Tracker::new(cfg.clone());
    let mut out = Vec::with_capacity(scans.len());
    let mut world = Vec::new();
    let mut info: Vec<InputInfo> = Vec::new();
    // Last matched score per track id (for predicted boxes).
    let mut last_score: std::collections::HashMap<u64, f64> = std::collections::HashMap::new();
    for (si, scan) in scans.iter().enumerate() {
        let ts = scan.timestamp_us;
        let at = |bi: usize| format!("radar track scan {si} (timestamp_us {ts}), box {bi}");
        if si > 0 && ts <= scans[si - 1].timestamp_us {
            return Err(Error::invalid(
                "timestamp_us",
                format!(
                    "radar track scan {si} at {ts} us does not come after scan {} at {} us",
                    si - 1,
                    scans[si - 1].timestamp_us
                ),
            ));
        }
        world.clear();
        info.clear();
        extras.clear();
        for (bi, b) in scan.boxes.iter().enumerate() {
            b.check()
                .map_err(|m| Error::invalid("box", format!("{}: {m}", at(bi))))?;
            let class = BoxClass::parse(&b.class).ok_or_else(|| {
                Error::invalid(
                    "class",
                    format!(
                        "{}: unknown class {:?} (expected one of Car, Pedestrian, Cyclist, Misc)",
                        at(bi),
                        b.class
                    ),
                )
            })?;
            let t_us = b.t_us.unwrap_or(ts);
            let pose =
                sensor_pose_at(radar_poses, t_us, RADAR_POSE_EXTRAPOLATION_US).map_err(|e| {
                    Error::invalid(
                        "radar pose",
                        format!(
                            "{}: no radar pose at box time {t_us} us in {}: {e}",
                            at(bi),
                            radar_poses.source_name()
                        ),
                    )
                })?;
            let T = pose.T_enu_sensor;
            let mut wb = radar_box_to_world(
                b,
                class,
                b.z.unwrap_or(0.0),
                b.h.unwrap_or(DEFAULT_BOX_HEIGHT_M),
                &T,
            );
            wb.init_velocity =
                prior_velocity_radar(b, prior).map(|v| radar_velocity_to_world(&T, v));
            world.push(wb);
            extras.push(BoxExtras {
                t_us: opts.predict_to_box_time.then_some(t_us),
                velocity: if prior == BirthPrior::DopplerMeasurement {
                    doppler_measurement(b, &T, cfg)
                } else {
                    None
                },
            });
            info.push(InputInfo {
                t_us,
                T_enu_radar: T,
                has_z: b.z.is_some(),
                has_h: b.h.is_some(),
                doppler: b.doppler,
            });
        }
        let outputs = tracker.step_with(ts, &world, &extras).map_err(|e| {
            Error::invalid("radar track", format!("scan {si} (timestamp_us {ts}): {e}"))
        })?;
        let mut boxes = Vec::with_capacity(outputs.len());
        let mut scan_pose: Option<Isometry3<f64>> = None;
        for o in outputs {
            let tb = &o.tbox;
            let (T, t_us, has_z, has_h, doppler, score) = match o.det_index {
                Some(d) => {
                    let i = &info[d];
                    let s = scan.boxes[d].score.unwrap_or(1.0);
                    last_score.insert(o.id, s);
                    (i.T_enu_radar, i.t_us, i.has_z, i.has_h, i.doppler, s)
                }
                None => {
                    let T = match scan_pose {
                        Some(T) => T,
                        None => {
                            let p = sensor_pose_at(radar_poses, ts, RADAR_POSE_EXTRAPOLATION_US)
                                .map_err(|e| {
                                    Error::invalid(
                                        "radar pose",
                                        format!(
                                            "radar track scan {si}: no radar pose at the scan time {ts} us: {e}"
                                        ),
                                    )
                                })?;
                            scan_pose = Some(p.T_enu_sensor);
                            p.T_enu_sensor
                        }
                    };
                    let s = last_score.get(&o.id).copied().unwrap_or(1.0);
                    (T, ts, true, true, None, s)
                }
            };
            let (x, y, z, yaw) = world_pose_to_radar(tb.x, tb.y, tb.z, tb.yaw, &T);
            let v = world_velocity_to_radar(&T, [tb.vx, tb.vy]);
            boxes.push((
                o.id,
                LabelBox {
                    track_id: Some(o.id.to_string()),
                    class: o.class.as_str().to_string(),
                    x,
                    y,
                    z: has_z.then_some(z),
                    yaw,
                    l: tb.l,
                    w: tb.w,
                    h: has_h.then_some(tb.h),
                    vx: Some(v[0]),
                    vy: Some(v[1]),
                    score: Some(score),
                    t_us: Some(t_us),
                    doppler,
                    source: Some("auto".to_string()),
                    box_id: None,
                    keyframe: None,
                },
            ));
        }
        boxes.sort_by_key(|(id, _)| *id);
        out.push(LabelScan {
            timestamp_us: ts,
            ego: scan.ego,
            boxes: boxes.into_iter().map(|(_, b)| b).collect(),
        });
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::boreas::poses::PoseSample;
    use nalgebra::{Translation3, UnitQuaternion};
    use proptest::prelude::*;

    const T0_US: i64 = 1_700_000_000_000_000;
    const SCAN_US: i64 = 250_000;

    /// A z-down radar frame (x forward, y right) whose forward axis points
    /// along ENU heading `heading` (from east toward north), with small
    /// roll/pitch, at `p`.
    fn radar_pose(p: [f64; 3], heading: f64, roll: f64, pitch: f64) -> Isometry3<f64> {
        // z-down frame: radar x = forward, y = right, z = down.
        let flip = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI);
        let q = UnitQuaternion::from_euler_angles(roll, pitch, heading) * flip;
        Isometry3::from_parts(Translation3::new(p[0], p[1], p[2]), q)
    }

    /// Radar poses of an ego driving at `speed` along a circle of yaw rate
    /// `w` (rad/s), sampled at the scan timestamps (n scans + margin).
    fn ego_track(n: usize, speed: f64, w: f64) -> (PoseTrack, impl Fn(f64) -> Isometry3<f64>) {
        let pose_at = move |t: f64| {
            let h = 0.3 + w * t;
            let (x, y) = if w.abs() > 1e-12 {
                (
                    speed / w * ((0.3 + w * t).sin() - 0.3f64.sin()),
                    -speed / w * ((0.3 + w * t).cos() - 0.3f64.cos()),
                )
            } else {
                (speed * t * 0.3f64.cos(), speed * t * 0.3f64.sin())
            };
            radar_pose([x, y, 2.0], h, 0.0, 0.0)
        };
        let samples = (0..n + 2)
            .map(|k| {
                let t = k as f64 * 0.25;
                let T = pose_at(t);
                let h = 0.3 + w * t;
                // Body rates in radar axes: yaw rate about ENU z is about
                // radar -z (z down).
                PoseSample {
                    t_us: T0_US + k as i64 * SCAN_US,
                    T_enu_sensor: T,
                    v_enu_mps: Vector3::new(speed * h.cos(), speed * h.sin(), 0.0),
                    w_sensor_radps: Vector3::new(0.0, 0.0, -w),
                }
            })
            .collect();
        (PoseTrack::new(samples, "test poses").unwrap(), pose_at)
    }

    /// Scans of one vehicle moving at world velocity `v_enu` from `p0`,
    /// seen from the ego of [`ego_track`]; box times t_scan + `dt_us`.
    fn vehicle_scans(
        n: usize,
        pose_at: &dyn Fn(f64) -> Isometry3<f64>,
        p0: [f64; 2],
        v_enu: [f64; 2],
        dt_us: i64,
    ) -> Vec<LabelScan> {
        let heading = v_enu[1].atan2(v_enu[0]);
        (0..n)
            .map(|k| {
                let ts = T0_US + k as i64 * SCAN_US;
                let t_box = ts + dt_us;
                let t = (t_box - T0_US) as f64 * 1e-6;
                let T = pose_at(t);
                let c = Point3::new(p0[0] + v_enu[0] * t, p0[1] + v_enu[1] * t, 0.8);
                // Radar-frame view computed independently of the code under
                // test: projections on the radar axes expressed in ENU.
                let (fwd, right, down) = (
                    T.rotation * Vector3::x(),
                    T.rotation * Vector3::y(),
                    T.rotation * Vector3::z(),
                );
                let rel = c - Point3::from(T.translation.vector);
                let (x, y, z) = (rel.dot(&fwd), rel.dot(&right), rel.dot(&down));
                let axis = Vector3::new(heading.cos(), heading.sin(), 0.0);
                let yaw = axis.dot(&right).atan2(axis.dot(&fwd));
                let ve = Vector3::new(v_enu[0], v_enu[1], 0.0);
                let v = [ve.dot(&fwd), ve.dot(&right)];
                LabelScan {
                    timestamp_us: ts,
                    ego: None,
                    boxes: vec![LabelBox {
                        track_id: Some("truth".into()),
                        class: "Car".into(),
                        x,
                        y,
                        z: Some(z),
                        yaw,
                        l: 4.5,
                        w: 1.9,
                        h: Some(1.5),
                        vx: Some(v[0]),
                        vy: Some(v[1]),
                        score: Some(0.9),
                        t_us: Some(t_box),
                        doppler: Some(DopplerEstimate {
                            v_long: Some(v_enu[0].hypot(v_enu[1])),
                            pairs_used: 5,
                            pairs_total: 6,
                            v_long_std: None,
                        }),
                        source: None,
                        box_id: None,
                        keyframe: None,
                    }],
                }
            })
            .collect()
    }

    #[test]
    fn prior_names_round_trip() {
        for p in BirthPrior::ALL {
            assert_eq!(BirthPrior::parse(p.as_str()), Some(p));
            assert_eq!(p.to_string(), p.as_str());
        }
        assert_eq!(BirthPrior::parse("Doppler"), None);
        assert_eq!(BirthPrior::parse("gt"), None);
        assert_eq!(
            BirthPrior::parse("doppler-measurement"),
            Some(BirthPrior::DopplerMeasurement)
        );
    }

    #[test]
    fn radar_config_changes_only_documented_fields() {
        let (r, d) = (radar_tracker_config(), TrackerConfig::default());
        assert_eq!(r.min_hits, 1);
        assert_eq!(r.birth_velocity_std_mps, 2.0);
        let mut r2 = r.clone();
        r2.min_hits = d.min_hits;
        r2.birth_velocity_std_mps = d.birth_velocity_std_mps;
        assert_eq!(r2, d);
    }

    // Note on what these tests can see: for a level z-down radar the planar
    // block of C_enu_radar is a reflection (its own inverse), so using C
    // where Cᵀ belongs is not a mistake there; a missing rotation, a missing
    // y flip or an ego-relative velocity is, and fails these tests (checked
    // by mutation while writing them).

    /// Zero prior: the filter learns the velocity from positions alone, so
    /// its output velocity in radar axes must come out as the input's
    /// absolute radar-axes velocity, for a turning, moving ego, with box
    /// times off the scan times. A relative/absolute or frame mix-up shows
    /// as an error of the ego's speed (20 m/s) or a rotated vector.
    #[test]
    fn zero_prior_velocity_is_absolute_in_radar_axes() {
        let n = 24;
        let (poses, pose_at) = ego_track(n, 20.0, 0.2);
        let scans = vehicle_scans(n, &pose_at, [30.0, 5.0], [-8.0, 12.0], 40_000);
        let cfg = radar_tracker_config();
        let out = track_radar(&scans, &poses, BirthPrior::Zero, &cfg).unwrap();
        assert_eq!(out.len(), n);
        for (k, (o, i)) in out.iter().zip(&scans).enumerate() {
            assert_eq!(o.timestamp_us, i.timestamp_us);
            assert_eq!(o.boxes.len(), 1, "scan {k}");
            let (ob, ib) = (&o.boxes[0], &i.boxes[0]);
            assert_eq!(ob.track_id.as_deref(), Some("0"), "scan {k}: one track");
            assert_eq!(ob.source.as_deref(), Some("auto"));
            assert_eq!(ob.t_us, ib.t_us);
            assert_eq!(ob.doppler, ib.doppler);
            assert_eq!(ob.score, Some(0.9));
            // Position: the filter sits within a few cm of exact boxes.
            let e = (ob.x - ib.x).hypot(ob.y - ib.y);
            assert!(e < 0.3, "scan {k}: position error {e} m");
            if k >= 8 {
                let ev = (ob.vx.unwrap() - ib.vx.unwrap()).hypot(ob.vy.unwrap() - ib.vy.unwrap());
                assert!(ev < 0.3, "scan {k}: velocity error {ev} m/s");
            }
        }
    }

    /// The Doppler and ground-truth priors put the right velocity on the
    /// birth box (min_hits = 1: the first output is the birth state).
    #[test]
    fn priors_seed_the_birth_velocity_in_radar_axes() {
        let (poses, pose_at) = ego_track(4, 25.0, -0.1);
        // Truth world velocity along heading 2.0 rad at 30 m/s.
        let v_enu = [30.0 * 2.0f64.cos(), 30.0 * 2.0f64.sin()];
        let scans = vehicle_scans(3, &pose_at, [40.0, -20.0], v_enu, -60_000);
        let cfg = radar_tracker_config();
        let ib = &scans[0].boxes[0];
        for prior in [BirthPrior::Doppler, BirthPrior::GroundTruth] {
            let out = track_radar(&scans[..1], &poses, prior, &cfg).unwrap();
            let ob = &out[0].boxes[0];
            let e = (ob.vx.unwrap() - ib.vx.unwrap()).hypot(ob.vy.unwrap() - ib.vy.unwrap());
            assert!(e < 1e-9, "{prior}: birth velocity error {e}");
            assert!((ob.x - ib.x).abs() < 1e-9 && (ob.y - ib.y).abs() < 1e-9);
            assert!(wrap_angle(ob.yaw - ib.yaw).abs() < 1e-9);
            assert!((ob.z.unwrap() - ib.z.unwrap()).abs() < 1e-9);
        }
        // Heading ambiguity: the flipped box with the negated v_long gives
        // the same prior.
        let mut flipped = scans[..1].to_vec();
        let b = &mut flipped[0].boxes[0];
        b.yaw = wrap_angle(b.yaw + std::f64::consts::PI);
        b.doppler.as_mut().unwrap().v_long = Some(-30.0);
        let out = track_radar(&flipped, &poses, BirthPrior::Doppler, &cfg).unwrap();
        let ob = &out[0].boxes[0];
        assert!((ob.vx.unwrap() - ib.vx.unwrap()).abs() < 1e-9);
        assert!((ob.vy.unwrap() - ib.vy.unwrap()).abs() < 1e-9);
        // Zero prior and a null v_long: at rest.
        let mut null = scans[..1].to_vec();
        null[0].boxes[0].doppler.as_mut().unwrap().v_long = None;
        for (prior, s) in [
            (BirthPrior::Zero, &scans[..1]),
            (BirthPrior::Doppler, &null[..]),
        ] {
            let out = track_radar(s, &poses, prior, &cfg).unwrap();
            let ob = &out[0].boxes[0];
            // At rest in the world = zero absolute velocity in radar axes.
            assert!(ob.vx.unwrap().hypot(ob.vy.unwrap()) < 1e-9, "{prior}");
        }
    }

    /// A fast vehicle (30 m/s, 7.5 m per scan): zero init. cannot associate
    /// its second box (the stationary prediction is a box length behind),
    /// the Doppler prior can.
    #[test]
    fn doppler_prior_keeps_a_fast_vehicle_in_one_track() {
        let n = 12;
        let (poses, pose_at) = ego_track(n, 0.0, 0.0);
        let scans = vehicle_scans(n, &pose_at, [-40.0, 10.0], [30.0, 0.0], 0);
        let cfg = radar_tracker_config();
        let ids = |prior| {
            let out = track_radar(&scans, &poses, prior, &cfg).unwrap();
            let mut ids: Vec<String> = out
                .iter()
                .flat_map(|s| s.boxes.iter().map(|b| b.track_id.clone().unwrap()))
                .collect();
            ids.dedup();
            ids.len()
        };
        assert_eq!(ids(BirthPrior::Doppler), 1);
        assert_eq!(ids(BirthPrior::GroundTruth), 1);
        assert!(ids(BirthPrior::Zero) > 1);
    }

    /// Boxes of one scan are up to a scan apart: with each box at its own
    /// t* (alternating ±110 ms around the scan time) the tracker predicted
    /// to the box time keeps one track at the true velocity; predicting
    /// every box to the scan time sees ±3.3 m jumps and splits the vehicle
    /// into two interleaved tracks.
    #[test]
    fn predicting_to_the_box_time_follows_scattered_box_times() {
        let n = 20;
        let (poses, pose_at) = ego_track(n + 1, 10.0, 0.0);
        let v_enu = [30.0, 0.0];
        let mut scans = Vec::new();
        for k in 0..n {
            let dt = if k % 2 == 0 { 110_000 } else { -110_000 };
            let mut s = vehicle_scans(k + 1, &pose_at, [-20.0, 15.0], v_enu, dt);
            scans.push(s.pop().unwrap());
        }
        let cfg = radar_tracker_config();
        let run = |box_time: bool| {
            let out = track_radar_with(
                &scans,
                &poses,
                BirthPrior::GroundTruth,
                &cfg,
                &RadarTrackOptions {
                    predict_to_box_time: box_time,
                },
            )
            .unwrap();
            let mut ids = std::collections::BTreeSet::new();
            let mut worst_v: f64 = 0.0;
            // Scans whose reported track differs from the previous scan's.
            let mut switches = 0usize;
            let mut last: Option<String> = None;
            for (k, (o, i)) in out.iter().zip(&scans).enumerate() {
                let id = o.boxes.first().and_then(|b| b.track_id.clone());
                if k > 0 && id != last {
                    switches += 1;
                }
                last = id;
                for b in &o.boxes {
                    ids.insert(b.track_id.clone().unwrap());
                    if k >= 4 {
                        let ib = &i.boxes[0];
                        let e =
                            (b.vx.unwrap() - ib.vx.unwrap()).hypot(b.vy.unwrap() - ib.vy.unwrap());
                        worst_v = worst_v.max(e);
                    }
                }
            }
            (ids.len(), worst_v, switches)
        };
        let (ids_t, ev_t, sw_t) = run(true);
        let (ids_s, _, sw_s) = run(false);
        assert_eq!((ids_t, sw_t), (1, 0));
        assert!(ev_t < 0.5, "box-time velocity error {ev_t} m/s");
        // At the scan time consecutive boxes are 0.9 m or 14.1 m apart
        // instead of 7.5 m: the even and the odd scans each form a track of
        // their own (predicted over two scans), and the reported id changes
        // every scan.
        assert!(ids_s >= 2, "scan-time tracks {ids_s}");
        assert!(sw_s >= n - 2, "scan-time id changes {sw_s}");
    }

    /// Doppler as a measurement: a correct v_long pins the along-heading
    /// velocity from the first box; a wild v_long (60 m/s off) on later
    /// boxes is gated out and cannot drag the track; a box without a
    /// Doppler estimate is a plain position update.
    #[test]
    fn doppler_measurement_is_gated() {
        let n = 16;
        let (poses, pose_at) = ego_track(n + 1, 15.0, 0.05);
        let v_enu = [20.0 * 0.4f64.cos(), 20.0 * 0.4f64.sin()];
        let mut scans = vehicle_scans(n, &pose_at, [30.0, -10.0], v_enu, 30_000);
        for s in &mut scans {
            s.boxes[0].doppler.as_mut().unwrap().v_long_std = Some(0.5);
        }
        let cfg = radar_tracker_config();
        let out = track_radar(&scans, &poses, BirthPrior::DopplerMeasurement, &cfg).unwrap();
        let err = |o: &LabelBox, i: &LabelBox| {
            (o.vx.unwrap() - i.vx.unwrap()).hypot(o.vy.unwrap() - i.vy.unwrap())
        };
        // Birth: along-heading speed from the measurement, across ~0.
        let e0 = err(&out[0].boxes[0], &scans[0].boxes[0]);
        assert!(e0 < 0.5, "birth velocity error {e0}");
        let mut bad = scans.clone();
        for s in bad.iter_mut().skip(3).step_by(2) {
            s.boxes[0].doppler.as_mut().unwrap().v_long = Some(-40.0);
        }
        for s in bad.iter_mut().skip(4).step_by(4) {
            s.boxes[0].doppler = None;
        }
        let out_bad = track_radar(&bad, &poses, BirthPrior::DopplerMeasurement, &cfg).unwrap();
        for (k, (o, i)) in out_bad.iter().zip(&scans).enumerate() {
            assert_eq!(o.boxes[0].track_id.as_deref(), Some("0"), "scan {k}");
            let e = err(&o.boxes[0], &i.boxes[0]);
            assert!(
                e < 1.0,
                "scan {k}: velocity error {e} m/s with gated outliers"
            );
        }
        // Without the gate the outliers would drag: check the gate matters
        // by applying the same wrong value as the only measurement at birth
        // (no previous state to gate against): the birth follows it.
        let out_b = track_radar(&bad[3..4], &poses, BirthPrior::DopplerMeasurement, &cfg).unwrap();
        assert!(err(&out_b[0].boxes[0], &scans[3].boxes[0]) > 30.0);
    }

    #[test]
    fn errors_name_scan_and_box() {
        let (poses, pose_at) = ego_track(4, 10.0, 0.0);
        let scans = vehicle_scans(3, &pose_at, [20.0, 0.0], [5.0, 0.0], 0);
        let cfg = radar_tracker_config();
        let mut bad = scans.clone();
        bad[1].boxes[0].class = "Tram".into();
        let e = track_radar(&bad, &poses, BirthPrior::Zero, &cfg)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("scan 1") && e.contains("box 0") && e.contains("Tram"),
            "{e}"
        );
        let mut bad = scans.clone();
        bad[2].boxes[0].l = -1.0;
        let e = track_radar(&bad, &poses, BirthPrior::Zero, &cfg)
            .unwrap_err()
            .to_string();
        assert!(e.contains("scan 2") && e.contains("field l"), "{e}");
        let mut bad = scans.clone();
        bad[2].timestamp_us = bad[1].timestamp_us;
        let e = track_radar(&bad, &poses, BirthPrior::Zero, &cfg)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("scan 2") && e.contains("does not come after"),
            "{e}"
        );
        let mut bad = scans.clone();
        bad[0].boxes[0].t_us = Some(T0_US - 10_000_000);
        let e = track_radar(&bad, &poses, BirthPrior::Zero, &cfg)
            .unwrap_err()
            .to_string();
        assert!(e.contains("scan 0") && e.contains("radar pose"), "{e}");
    }

    proptest! {
        /// Radar → world → radar is the identity on the centre and, for a
        /// level radar, on the yaw; velocities round-trip exactly in the
        /// plane; a tilted radar changes the yaw by second-order terms only.
        #[test]
        fn radar_world_round_trip(
            x in -100.0..100.0f64, y in -100.0..100.0f64, z in -2.0..2.0f64,
            yaw in -3.1..3.1f64, heading in -3.1..3.1f64,
            roll in -0.03..0.03f64, pitch in -0.03..0.03f64,
            vx in -40.0..40.0f64, vy in -40.0..40.0f64,
        ) {
            let b = LabelBox {
                track_id: None, class: "Car".into(), x, y, z: Some(z), yaw,
                l: 4.0, w: 2.0, h: Some(1.5), vx: None, vy: None, score: None,
                t_us: None, doppler: None, source: None, box_id: None, keyframe: None,
            };
            for (r, p, tol) in [(0.0, 0.0, 1e-9), (roll, pitch, 2e-3)] {
                let T = radar_pose([500.0, -300.0, 2.0], heading, r, p);
                let w = radar_box_to_world(&b, BoxClass::Car, z, 1.5, &T);
                let (x2, y2, z2, yaw2) = world_pose_to_radar(w.x, w.y, w.z, w.yaw, &T);
                prop_assert!((x2 - x).abs() < 1e-9 && (y2 - y).abs() < 1e-9 && (z2 - z).abs() < 1e-9);
                prop_assert!(wrap_angle(yaw2 - yaw).abs() < tol, "yaw {} -> {}", yaw, yaw2);
                // A radar-z-down frame mirrors angles: world yaw = heading − radar yaw
                // (level radar).
                if r == 0.0 {
                    prop_assert!(wrap_angle(w.yaw - (heading - yaw)).abs() < 1e-9);
                }
                let vw = radar_velocity_to_world(&T, [vx, vy]);
                let vr = world_velocity_to_radar(&T, vw);
                prop_assert!((vw[0].hypot(vw[1]) - vx.hypot(vy)).abs() < 2e-3 * (1.0 + vx.hypot(vy)));
                if r == 0.0 {
                    prop_assert!((vr[0] - vx).abs() < 1e-9 && (vr[1] - vy).abs() < 1e-9);
                }
            }
        }
    }
}
