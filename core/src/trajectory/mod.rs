//! Continuous-time trajectory refinement of lidar tracks (the paper's
//! stage (d), "Fit trajectories").
//!
//! Input: [`TrackInput`]s, each a time-ordered list of world-frame (ENU)
//! boxes with one track id (the tracker's output converted by the caller).
//! [`refine_tracks`] then, per track:
//!
//! 1. drops duplicate box times (keeps the higher score);
//! 2. resolves 180° heading flips against the local direction of motion
//!    (or, for a static track, the majority heading) — see
//!    [`resolve_heading_flips`]; a heading flipped for a whole track stays
//!    flipped, like in the paper;
//! 3. fits a WNOA GP trajectory on SE(3) ([`gp`]) with knots at the box
//!    times, box pose and velocity measurements under a Cauchy loss
//!    (a poor detection's lateral jump or a sideways box is down-weighted),
//!    a soft non-holonomic prior, Gauss–Newton and the O(K)
//!    block-tridiagonal Cholesky ([`blocktri`]);
//!
//! then merges fragments of one vehicle separated by a gap of up to a few
//! seconds ([`RefineConfig::merge_max_gap_us`]) when each fragment's
//! constant-velocity extrapolation meets the other, refits the merged
//! tracks, and refines each track's score from how well its boxes agree
//! with the fitted trajectory ([`refined_score`]). Tracks with a refined
//! score `>= score_threshold` (0.8, the paper's) are marked `keep`.

pub mod blocktri;
pub mod fit;
pub mod gp;

use crate::geometry::frames::wrap_angle;
use crate::{Error, Result};

pub use gp::{BoxState, Knot, Trajectory};

/// One box of a track, in the world (ENU) frame.
#[derive(Debug, Clone, PartialEq)]
pub struct TrackBox {
    /// Box time (lidar frame mid-time), µs.
    pub t_us: i64,
    /// Box centre in ENU, m.
    pub x: f64,
    pub y: f64,
    pub z: f64,
    /// ENU yaw of the box length axis, counter-clockwise from east (+x)
    /// toward north (+y): the axis is `(cos yaw, sin yaw, 0)`. (Not the
    /// Boreas label convention, whose lidar-frame axis is `(cos, −sin)`.)
    pub yaw_rad: f64,
    /// Length, width, height, m.
    pub l: f64,
    pub w: f64,
    pub h: f64,
    /// Detection / track confidence in [0, 1].
    pub score: f64,
    /// Planar velocity over ground in ENU (east, north), m/s, if the tracker gives one.
    pub velocity_enu_mps: Option<[f64; 2]>,
}

impl TrackBox {
    /// A world-frame box from a Boreas-convention lidar label (centre in the
    /// lidar frame, `rotation_z` with length axis `(cos, −sin)` in the
    /// lidar frame) and the lidar pose `T_enu_lidar` at the label's time.
    /// The label's score (or 1 without one) becomes the box score; no velocity.
    #[allow(non_snake_case)]
    pub fn from_boreas_lidar_label(
        label: &crate::boreas::BoreasLabel,
        T_enu_lidar: &nalgebra::Isometry3<f64>,
        t_us: i64,
    ) -> Self {
        let c = T_enu_lidar * nalgebra::Point3::new(label.x, label.y, label.z);
        let axis =
            T_enu_lidar.rotation * crate::geometry::frames::boreas_length_axis(label.rotation_z);
        TrackBox {
            t_us,
            x: c.x,
            y: c.y,
            z: c.z,
            yaw_rad: axis.y.atan2(axis.x),
            l: label.l,
            w: label.w,
            h: label.h,
            score: label.score.unwrap_or(1.0),
            velocity_enu_mps: None,
        }
    }
}

/// A track: its id, class and boxes (sorted by time or not; refinement sorts).
#[derive(Debug, Clone, PartialEq)]
pub struct TrackInput {
    pub track_id: String,
    pub class: String,
    pub boxes: Vec<TrackBox>,
}

/// Tuning of [`refine_tracks`].
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RefineConfig {
    /// WNOA power spectral density `Q_c` in the box frame, order
    /// (ρx longitudinal, ρy lateral, ρz, φx roll, φy pitch, φz yaw); m²/s³, rad²/s³.
    pub qc_diag: [f64; 6],
    /// Box position noise (longitudinal, lateral, vertical), m.
    pub sigma_position_m: [f64; 3],
    /// Box rotation noise (roll, pitch, yaw), rad.
    pub sigma_rotation_rad: [f64; 3],
    /// Box velocity noise, m/s (used when boxes carry velocities).
    pub sigma_velocity_mps: f64,
    /// Soft prior that lateral and vertical body velocity are 0, m/s.
    pub sigma_nonholonomic_mps: f64,
    /// Very weak zero prior on every knot velocity (keeps one-box tracks well posed).
    pub sigma_velocity_prior: f64,
    /// Cauchy loss scale in units of sigma.
    pub cauchy_c: f64,
    pub max_iterations: usize,
    /// Gauss–Newton stops when the largest update component is below this.
    pub convergence_step: f64,
    /// Queries may extrapolate this far beyond a track's first and last box, µs.
    pub max_extrapolation_us: i64,
    /// Local speed (m/s, over ±`flip_window_us`) above which the direction
    /// of motion decides heading flips.
    pub flip_min_speed_mps: f64,
    pub flip_window_us: i64,
    /// Fragment merging: largest gap between one fragment's last box and
    /// the next one's first, µs (0 disables merging).
    pub merge_max_gap_us: i64,
    /// Position gate at the gap's ends: `merge_gate_m + merge_gate_mps · gap_s`.
    pub merge_gate_m: f64,
    pub merge_gate_mps: f64,
    /// Largest heading difference (mod π) and length difference at the junction.
    pub merge_max_yaw_rad: f64,
    pub merge_max_length_diff_m: f64,
    /// Largest speed difference between the fragments at the junction, m/s.
    pub merge_max_speed_diff_mps: f64,
    /// A track whose fitted centre moves less than `static_max_displacement_m`
    /// from first to last box and never faster than `static_max_speed_mps`
    /// is refit as a parked car with `Q_c` scaled by `static_qc_scale`.
    pub static_max_displacement_m: f64,
    pub static_max_speed_mps: f64,
    pub static_qc_scale: f64,
    /// Refined-score formula, see [`refined_score`].
    pub score_weight_detector: f64,
    pub score_sigma_m: f64,
    pub score_sigma_yaw_rad: f64,
    pub score_min_boxes: usize,
    /// Tracks with a refined score at least this go on to radar (the paper: 0.8).
    pub score_threshold: f64,
}

impl Default for RefineConfig {
    fn default() -> Self {
        RefineConfig {
            qc_diag: [0.5, 0.05, 0.01, 0.001, 0.001, 0.05],
            sigma_position_m: [0.3, 0.3, 0.3],
            sigma_rotation_rad: [0.05, 0.05, 0.15],
            sigma_velocity_mps: 1.0,
            sigma_nonholonomic_mps: 0.3,
            sigma_velocity_prior: 100.0,
            cauchy_c: 2.0,
            max_iterations: 15,
            convergence_step: 1e-5,
            max_extrapolation_us: 300_000,
            flip_min_speed_mps: 1.5,
            flip_window_us: 500_000,
            merge_max_gap_us: 4_000_000,
            merge_gate_m: 1.5,
            merge_gate_mps: 0.75,
            merge_max_yaw_rad: 0.5,
            merge_max_length_diff_m: 1.5,
            merge_max_speed_diff_mps: 3.0,
            static_max_displacement_m: 1.0,
            static_max_speed_mps: 1.0,
            static_qc_scale: 1e-3,
            score_weight_detector: 0.2,
            score_sigma_m: 0.7,
            score_sigma_yaw_rad: 0.3,
            score_min_boxes: 5,
            score_threshold: 0.8,
        }
    }
}

/// A refined track.
#[derive(Debug, Clone)]
pub struct RefinedTrack {
    pub track_id: String,
    pub class: String,
    /// Ids of the input tracks merged into this one, in time order (just
    /// `[track_id]` when nothing was merged).
    pub merged_from: Vec<String>,
    pub trajectory: Trajectory,
    /// Median box size, m.
    pub l: f64,
    pub w: f64,
    pub h: f64,
    /// The boxes used (sorted, deduplicated, headings flip-resolved).
    pub boxes: Vec<TrackBox>,
    /// Number of boxes whose heading was turned by π.
    pub flips_resolved: usize,
    /// Boxes the robust loss down-weighted below 0.5 (position or heading).
    pub outliers: usize,
    /// Mean input box score.
    pub input_score: f64,
    /// Mean box/trajectory agreement in [0, 1] (see [`refined_score`]).
    pub agreement: f64,
    /// Refined score in [0, 1].
    pub score: f64,
    /// `score >= score_threshold`.
    pub keep: bool,
    /// Refit as a parked vehicle (see [`RefineConfig::static_qc_scale`]).
    pub is_static: bool,
    pub iterations: usize,
}

impl RefinedTrack {
    /// Box state at `t_us` (within the extrapolation limit).
    pub fn box_at(&self, t_us: i64) -> Result<BoxState> {
        self.trajectory.box_at(t_us)
    }
}

/// Sorts boxes by time and drops duplicate times (keeping the higher score).
fn sorted_unique(mut boxes: Vec<TrackBox>) -> Vec<TrackBox> {
    boxes.sort_by(|a, b| a.t_us.cmp(&b.t_us).then(b.score.total_cmp(&a.score)));
    boxes.dedup_by_key(|b| b.t_us);
    boxes
}

/// Turns box headings by π where they disagree (by more than 90°) with a
/// reference heading, and returns how many were turned. `boxes` must be
/// sorted by time.
///
/// The reference for a box is the local direction of motion (positions
/// over ±`flip_window_us`) where the local speed exceeds
/// `flip_min_speed_mps`, turned by π if most moving boxes face against
/// their motion (a reversing car, or a track flipped throughout — which
/// therefore stays flipped); slow boxes take the reference of the nearest
/// moving box, and a track without moving boxes uses its majority heading
/// (the doubled-angle mean axis, oriented by a vote).
pub fn resolve_heading_flips(boxes: &mut [TrackBox], cfg: &RefineConfig) -> usize {
    let n = boxes.len();
    if n < 2 {
        return 0;
    }
    let mut dir: Vec<Option<f64>> = vec![None; n];
    let (mut lo, mut hi) = (0usize, 0usize);
    for i in 0..n {
        let t = boxes[i].t_us;
        while boxes[lo].t_us < t - cfg.flip_window_us {
            lo += 1;
        }
        while hi + 1 < n && boxes[hi + 1].t_us <= t + cfg.flip_window_us {
            hi += 1;
        }
        let dt = (boxes[hi].t_us - boxes[lo].t_us) as f64 * 1e-6;
        if dt <= 0.0 {
            continue;
        }
        let (dx, dy) = (boxes[hi].x - boxes[lo].x, boxes[hi].y - boxes[lo].y);
        if dx.hypot(dy) / dt > cfg.flip_min_speed_mps {
            dir[i] = Some(dy.atan2(dx));
        }
    }
    let vote: f64 = (0..n)
        .filter_map(|i| dir[i].map(|d| (boxes[i].yaw_rad - d).cos().signum()))
        .sum();
    let moving: Vec<usize> = (0..n).filter(|&i| dir[i].is_some()).collect();
    let reference: Vec<f64> = if moving.is_empty() {
        let (s, c) = boxes.iter().fold((0.0, 0.0), |(s, c), b| {
            (s + (2.0 * b.yaw_rad).sin(), c + (2.0 * b.yaw_rad).cos())
        });
        let mut axis = 0.5 * s.atan2(c);
        let v: f64 = boxes
            .iter()
            .map(|b| (b.yaw_rad - axis).cos().signum())
            .sum();
        if v < 0.0 {
            axis += std::f64::consts::PI;
        }
        vec![axis; n]
    } else {
        let turn = if vote < 0.0 {
            std::f64::consts::PI
        } else {
            0.0
        };
        (0..n)
            .map(|i| {
                let j = match dir[i] {
                    Some(_) => i,
                    None => *moving
                        .iter()
                        .min_by_key(|&&j| (boxes[j].t_us - boxes[i].t_us).abs())
                        .unwrap_or(&i),
                };
                dir[j].unwrap_or(0.0) + turn
            })
            .collect()
    };
    let mut flipped = 0;
    for (b, r) in boxes.iter_mut().zip(reference) {
        if wrap_angle(b.yaw_rad - r).abs() > std::f64::consts::FRAC_PI_2 {
            b.yaw_rad = wrap_angle(b.yaw_rad + std::f64::consts::PI);
            flipped += 1;
        }
    }
    flipped
}

/// Refined score of a track from its boxes and fitted trajectory:
///
/// `score = min(1, n / score_min_boxes) · (α · mean box score + (1 − α) · A)`
///
/// with `α = score_weight_detector` and the agreement
/// `A = mean_i exp(−½ (d_i/σ_d)²) · exp(−½ (δ_i/σ_ψ)²)`, where `d_i` is the
/// planar distance between box i's centre and the trajectory at its time and
/// `δ_i` their heading difference modulo π (a flip the fit resolved does not
/// count against the track). The paper does not give its formula; this one
/// keeps well-aligned low-confidence tracks (0.4 with A ≈ 0.98 gives 0.86)
/// and drops badly aligned confident ones (0.95 with A ≈ 0.6 gives 0.67).
/// Returns `(score, A)`.
pub fn refined_score(boxes: &[TrackBox], traj: &Trajectory, cfg: &RefineConfig) -> (f64, f64) {
    if boxes.is_empty() {
        return (0.0, 0.0);
    }
    let mut a = 0.0;
    let mut s = 0.0;
    for b in boxes {
        let st = traj.box_at_unbounded(b.t_us);
        let c = st.centre_enu();
        let d = (c.x - b.x).hypot(c.y - b.y);
        let mut dy = wrap_angle(st.yaw_enu_rad() - b.yaw_rad).abs();
        if dy > std::f64::consts::FRAC_PI_2 {
            dy = std::f64::consts::PI - dy;
        }
        a += (-0.5 * (d / cfg.score_sigma_m).powi(2)).exp()
            * (-0.5 * (dy / cfg.score_sigma_yaw_rad).powi(2)).exp();
        s += b.score.clamp(0.0, 1.0);
    }
    let n = boxes.len() as f64;
    let (a, s) = (a / n, s / n);
    let len = (n / cfg.score_min_boxes.max(1) as f64).min(1.0);
    let alpha = cfg.score_weight_detector;
    (len * (alpha * s + (1.0 - alpha) * a), a)
}

/// Whether a first fit looks parked: small net displacement and speed.
fn is_static_fit(traj: &Trajectory, cfg: &RefineConfig) -> bool {
    let k = &traj.knots;
    let p0 = k[0].T_v_enu.inverse().translation.vector;
    let p1 = k[k.len() - 1].T_v_enu.inverse().translation.vector;
    (p1 - p0).xy().norm() < cfg.static_max_displacement_m
        && k.iter()
            .all(|kn| crate::lie::rho(&kn.varpi).xy().norm() < cfg.static_max_speed_mps)
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// Refines one track (steps 1–3 of the module docs plus scoring).
pub fn refine_track(track: &TrackInput, cfg: &RefineConfig) -> Result<RefinedTrack> {
    refine_boxes(
        track.track_id.clone(),
        track.class.clone(),
        vec![track.track_id.clone()],
        track.boxes.clone(),
        cfg,
    )
}

fn refine_boxes(
    track_id: String,
    class: String,
    merged_from: Vec<String>,
    boxes: Vec<TrackBox>,
    cfg: &RefineConfig,
) -> Result<RefinedTrack> {
    let mut boxes = sorted_unique(boxes);
    if boxes.is_empty() {
        return Err(Error::invalid(
            "boxes",
            format!("track {track_id} has no boxes"),
        ));
    }
    if let Some(b) = boxes.iter().find(|b| {
        ![b.x, b.y, b.z, b.yaw_rad, b.l, b.w, b.h, b.score]
            .iter()
            .all(|v| v.is_finite())
    }) {
        return Err(Error::invalid(
            "boxes",
            format!(
                "track {track_id}: box at {} us has a non-finite value",
                b.t_us
            ),
        ));
    }
    let flips_resolved = resolve_heading_flips(&mut boxes, cfg);
    let fit_err = |e: Error| Error::invalid("track", format!("track {track_id}: {e}"));
    let mut out = fit::fit_boxes(&boxes, cfg).map_err(fit_err)?;
    let mut is_static = false;
    if boxes.len() >= 3 && is_static_fit(&out.trajectory, cfg) {
        let scfg = RefineConfig {
            qc_diag: cfg.qc_diag.map(|q| q * cfg.static_qc_scale),
            ..cfg.clone()
        };
        out = fit::fit_boxes(&boxes, &scfg).map_err(fit_err)?;
        is_static = true;
    }
    let outliers = out
        .position_weights
        .iter()
        .zip(&out.rotation_weights)
        .filter(|(p, r)| **p < 0.5 || **r < 0.5)
        .count();
    let (score, agreement) = refined_score(&boxes, &out.trajectory, cfg);
    let input_score = boxes.iter().map(|b| b.score).sum::<f64>() / boxes.len() as f64;
    Ok(RefinedTrack {
        track_id,
        class,
        merged_from,
        l: median(boxes.iter().map(|b| b.l).collect()),
        w: median(boxes.iter().map(|b| b.w).collect()),
        h: median(boxes.iter().map(|b| b.h).collect()),
        trajectory: out.trajectory,
        boxes,
        flips_resolved,
        outliers,
        input_score,
        agreement,
        keep: score >= cfg.score_threshold,
        score,
        is_static,
        iterations: out.iterations,
    })
}

/// Cost of appending fragment `b` after fragment `a`, or `None` if they do
/// not qualify: same class, `b` starts after `a` ends within the gap
/// limit, similar length, heading (mod π) and speed at the junction, and
/// each one's constant-velocity extrapolation meets the other's end box.
fn merge_cost(a: &RefinedTrack, b: &RefinedTrack, cfg: &RefineConfig) -> Option<f64> {
    if a.class != b.class {
        return None;
    }
    let (_, a1) = a.trajectory.span_us();
    let (b0, _) = b.trajectory.span_us();
    let gap = b0 - a1;
    if gap <= 0 || gap > cfg.merge_max_gap_us {
        return None;
    }
    if (a.l - b.l).abs() > cfg.merge_max_length_diff_m {
        return None;
    }
    let fwd = a.trajectory.box_at_unbounded(b0);
    let bwd = b.trajectory.box_at_unbounded(a1);
    let b_start = b.trajectory.box_at_unbounded(b0);
    let a_end = a.trajectory.box_at_unbounded(a1);
    let d1 = (fwd.centre_enu() - b_start.centre_enu()).xy().norm();
    let d2 = (bwd.centre_enu() - a_end.centre_enu()).xy().norm();
    let gate = cfg.merge_gate_m + cfg.merge_gate_mps * gap as f64 * 1e-6;
    let mut dyaw = wrap_angle(a_end.yaw_enu_rad() - b_start.yaw_enu_rad()).abs();
    if dyaw > std::f64::consts::FRAC_PI_2 {
        dyaw = std::f64::consts::PI - dyaw;
    }
    let dv = (a_end.velocity_enu_mps.norm() - b_start.velocity_enu_mps.norm()).abs();
    (d1 <= gate
        && d2 <= gate
        && dyaw <= cfg.merge_max_yaw_rad
        && dv <= cfg.merge_max_speed_diff_mps)
        .then_some(0.5 * (d1 + d2))
}

/// Refines every track, merges fragments and refits the merged ones.
///
/// Output order: by first box time, then track id. Tracks that fail to fit
/// (an empty or non-finite track) are returned as errors in the second
/// vector with their ids rather than aborting the batch.
pub fn refine_tracks(
    tracks: &[TrackInput],
    cfg: &RefineConfig,
) -> (Vec<RefinedTrack>, Vec<(String, Error)>) {
    let mut errors = Vec::new();
    let mut refined: Vec<RefinedTrack> = Vec::with_capacity(tracks.len());
    for t in tracks {
        match refine_track(t, cfg) {
            Ok(r) => refined.push(r),
            Err(e) => errors.push((t.track_id.clone(), e)),
        }
    }
    refined.sort_by(|a, b| {
        a.trajectory
            .span_us()
            .0
            .cmp(&b.trajectory.span_us().0)
            .then(a.track_id.cmp(&b.track_id))
    });
    if cfg.merge_max_gap_us <= 0 || refined.len() < 2 {
        return (refined, errors);
    }
    // Candidate pairs (a before b), greedily accepted by increasing cost.
    let mut cands: Vec<(f64, usize, usize)> = Vec::new();
    for i in 0..refined.len() {
        let a1 = refined[i].trajectory.span_us().1;
        for j in 0..refined.len() {
            let b0 = refined[j].trajectory.span_us().0;
            if i == j || b0 <= a1 || b0 - a1 > cfg.merge_max_gap_us {
                continue;
            }
            if let Some(c) = merge_cost(&refined[i], &refined[j], cfg) {
                cands.push((c, i, j));
            }
        }
    }
    cands.sort_by(|x, y| x.0.total_cmp(&y.0).then(x.1.cmp(&y.1)).then(x.2.cmp(&y.2)));
    let mut next: Vec<Option<usize>> = vec![None; refined.len()];
    let mut has_prev = vec![false; refined.len()];
    for (_, i, j) in cands {
        if next[i].is_none() && !has_prev[j] {
            next[i] = Some(j);
            has_prev[j] = true;
        }
    }
    let mut out = Vec::with_capacity(refined.len());
    // A chain's boxes are refit from the inputs (headings re-resolved on the joined track).
    let mut slots: Vec<Option<RefinedTrack>> = refined.into_iter().map(Some).collect();
    for start in 0..slots.len() {
        if has_prev[start] || slots[start].is_none() {
            continue;
        }
        let mut chain = vec![start];
        while let Some(j) = next[*chain.last().unwrap_or(&start)] {
            chain.push(j);
        }
        if chain.len() == 1 {
            if let Some(t) = slots[start].take() {
                out.push(t);
            }
            continue;
        }
        let parts: Vec<RefinedTrack> = chain.iter().filter_map(|&k| slots[k].take()).collect();
        let ids: Vec<String> = parts.iter().flat_map(|p| p.merged_from.clone()).collect();
        let boxes: Vec<TrackBox> = tracks
            .iter()
            .filter(|t| ids.contains(&t.track_id))
            .flat_map(|t| t.boxes.iter().cloned())
            .collect();
        match refine_boxes(
            parts[0].track_id.clone(),
            parts[0].class.clone(),
            ids,
            boxes,
            cfg,
        ) {
            Ok(r) => out.push(r),
            Err(e) => {
                errors.push((parts[0].track_id.clone(), e));
                out.extend(parts);
            }
        }
    }
    out.sort_by(|a, b| {
        a.trajectory
            .span_us()
            .0
            .cmp(&b.trajectory.span_us().0)
            .then(a.track_id.cmp(&b.track_id))
    });
    (out, errors)
}
