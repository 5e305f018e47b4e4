//! Detection AP and tracking metrics with TrackEval's exact conventions
//! (see docs/design/metrics.md).
//!
//! Input is one sequence of [`EvalFrame`]s (reference and predicted
//! [`EvalBox`]es per frame). [`evaluate`] returns the contract's
//! [`MetricsReport`]; [`evaluate_detailed`] returns every intermediate
//! TrackEval field as well ([`Evaluation`]).
//!
//! - Similarity: rotated BEV IoU ([`crate::geometry::bev_iou`]), computed once
//!   per frame (sparse) and shared by HOTA, CLEAR, Identity and AP.
//! - HOTA: alphas 0.05..0.95, one assignment per frame on
//!   `global_alignment * IoU`, TrackEval's LocA and early-exit quirks.
//! - CLEAR and Identity at IoU 0.5 with TrackEval's matching (previous
//!   timestep bonus, Frag and MT rules, global identity matching).
//! - AP at IoU 0.3 / 0.5 / 0.7: score floor 0.05, stable sort, greedy
//!   matching, all-point interpolation.
//! - `MAE_V`: mean planar velocity error over CLEAR matches with a velocity
//!   on both sides (explicit `vx`/`vy`, else backward finite difference to
//!   the same id's previous box when both have a time).
//! - Speed bins: a frame's speed is the mean speed of its reference boxes
//!   that have a velocity (frames without one are in no bin); per bin,
//!   MOTA, IDF1, IDSW per 1000 reference boxes and MAE_V are computed from
//!   the per-frame counts of the sequence-level CLEAR and Identity
//!   matchings (so the bins add up to the totals; no re-matching per bin).
//!
//! Tracking metrics use every prediction (no score floor). Ids: boxes
//! without an id are tracks of their own; an id repeated within one frame
//! is treated as a new track from the repeated box on (TrackEval requires
//! unique ids per frame; [`frames_from_documents`] and [`parse_fixture`]
//! reject such input).

pub mod ap;
pub mod assignment;
pub mod clear;
mod documents;
mod fixture;
pub mod hota;
pub mod identity;
mod prepare;
pub mod report;

use serde::{Deserialize, Serialize};

use crate::geometry::BevBox;
pub use ap::{AP_IOU_THRESHOLDS, AP_SCORE_FLOOR, ApEvent, ApMatching, ApResult, average_precision};
pub use assignment::{AssignmentSolver, linear_sum_assignment};
pub use clear::{ClearMatch, ClearResult};
pub use documents::frames_from_documents;
pub use fixture::parse_fixture;
pub use hota::{HotaPerAlpha, HotaResult, hota_alphas};
pub use identity::IdentityResult;
pub use report::{ApByThreshold, DetectionReport, MetricsReport, SpeedBinReport, TrackingReport};

/// IoU threshold of CLEAR and Identity (TrackEval's default).
pub const TRACKING_IOU_THRESHOLD: f64 = 0.5;

/// Edges of the speed bins, m/s: `[0, 5)`, `[5, 10)`, `[10, 18)`,
/// `[18, 25)`, `[25, inf)`.
pub const SPEED_BIN_EDGES: [f64; 6] = [0.0, 5.0, 10.0, 18.0, 25.0, f64::INFINITY];

/// One box to evaluate (reference or prediction).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EvalBox {
    /// Track id, unique within a frame; `None` for an untracked box (a track
    /// of its own).
    pub id: Option<u64>,
    /// The box in a bird's-eye-view plane shared by both sides.
    pub bbox: BevBox,
    /// Confidence (predictions; AP drops those below 0.05). Ignored for
    /// reference boxes.
    pub score: f64,
    /// Planar velocity, m/s, in the axes of `bbox`. When absent it is taken
    /// by backward finite difference to the same id's previous box, if both
    /// have a time.
    pub vx: Option<f64>,
    pub vy: Option<f64>,
    /// The instant this box holds, seconds; defaults to the frame's time.
    pub time_s: Option<f64>,
}

impl EvalBox {
    /// A box with id and score, no velocity, at its frame's time.
    pub fn new(id: Option<u64>, bbox: BevBox, score: f64) -> Self {
        EvalBox {
            id,
            bbox,
            score,
            vx: None,
            vy: None,
            time_s: None,
        }
    }

    /// The same box with an explicit velocity.
    pub fn with_velocity(self, vx: f64, vy: f64) -> Self {
        EvalBox {
            vx: Some(vx),
            vy: Some(vy),
            ..self
        }
    }
}

/// One frame (timestep) of a sequence.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct EvalFrame {
    /// Frame time, seconds (any origin); used for finite-difference
    /// velocities.
    pub time_s: Option<f64>,
    /// Reference (ground-truth) boxes.
    pub reference: Vec<EvalBox>,
    /// Predicted boxes.
    pub predictions: Vec<EvalBox>,
}

/// Which metric families to compute.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum EvalKind {
    /// AP only.
    Detection,
    /// HOTA, CLEAR, Identity, MAE_V and speed bins.
    Tracking,
    /// Everything.
    Both,
}

impl std::str::FromStr for EvalKind {
    type Err = crate::Error;

    /// `detection`, `tracking` or `both` (as on the command line).
    fn from_str(s: &str) -> crate::Result<Self> {
        match s {
            "detection" => Ok(EvalKind::Detection),
            "tracking" => Ok(EvalKind::Tracking),
            "both" => Ok(EvalKind::Both),
            other => Err(crate::Error::invalid(
                "kind",
                format!("expected detection, tracking or both, found {other:?}"),
            )),
        }
    }
}

impl EvalKind {
    fn detection(self) -> bool {
        matches!(self, EvalKind::Detection | EvalKind::Both)
    }
    fn tracking(self) -> bool {
        matches!(self, EvalKind::Tracking | EvalKind::Both)
    }
}

/// Sizes of the evaluated sequence.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Counts {
    pub num_frames: u64,
    pub num_gt_dets: u64,
    pub num_pred_dets: u64,
    pub num_gt_ids: u64,
    pub num_pred_ids: u64,
}

/// Velocity error over CLEAR matches.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct VelocityResult {
    /// CLEAR matches.
    pub num_pairs_total: u64,
    /// CLEAR matches with a velocity on both sides.
    pub num_pairs_with_velocity: u64,
    /// Mean planar velocity error, m/s (`None` without pairs).
    pub mae_v: Option<f64>,
}

/// Tracking results in full.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrackingResult {
    pub hota: HotaResult,
    pub clear: ClearResult,
    pub identity: IdentityResult,
    pub velocity: VelocityResult,
    /// Every CLEAR match in frame order.
    pub clear_matches: Vec<ClearMatch>,
    pub speed_bins: Vec<SpeedBinReport>,
}

/// Everything [`evaluate_detailed`] computes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Evaluation {
    pub counts: Counts,
    /// AP at 0.3, 0.5, 0.7 (detection kinds).
    pub detection: Option<Vec<ApResult>>,
    /// Tracking kinds.
    pub tracking: Option<TrackingResult>,
}

impl Evaluation {
    /// The contract's metrics object.
    pub fn report(&self) -> MetricsReport {
        let detection = self.detection.as_ref().map(|aps| DetectionReport {
            ap: ApByThreshold {
                iou_0_3: aps[0].AP,
                iou_0_5: aps[1].AP,
                iou_0_7: aps[2].AP,
            },
            num_reference: self.counts.num_gt_dets,
            num_predictions: aps[0].num_pred,
        });
        let tracking = self.tracking.as_ref().map(|t| TrackingReport {
            HOTA: t.hota.HOTA,
            DetA: t.hota.DetA,
            AssA: t.hota.AssA,
            LocA: t.hota.LocA,
            MOTA: t.clear.MOTA,
            MOTP: t.clear.MOTP,
            IDF1: t.identity.IDF1,
            IDP: t.identity.IDP,
            IDR: t.identity.IDR,
            IDSW: t.clear.IDSW,
            Frag: t.clear.Frag,
            FP: t.clear.CLR_FP,
            FN: t.clear.CLR_FN,
            TP: t.clear.CLR_TP,
            MT: t.clear.MT,
            PT: t.clear.PT,
            ML: t.clear.ML,
            MAE_V: t.velocity.mae_v,
        });
        let speed_bins = self
            .tracking
            .as_ref()
            .map(|t| t.speed_bins.clone())
            .unwrap_or_default();
        MetricsReport {
            detection,
            tracking,
            speed_bins,
        }
    }
}

/// Evaluate one sequence and return the contract's metrics object.
pub fn evaluate(frames: &[EvalFrame], kind: EvalKind) -> MetricsReport {
    evaluate_detailed(frames, kind).report()
}

/// Evaluate one sequence and keep every TrackEval field, the AP curves and
/// the CLEAR matches.
pub fn evaluate_detailed(frames: &[EvalFrame], kind: EvalKind) -> Evaluation {
    let p = prepare::Prepared::new(frames);
    let counts = Counts {
        num_frames: frames.len() as u64,
        num_gt_dets: p.num_gt_dets() as u64,
        num_pred_dets: p.num_tr_dets() as u64,
        num_gt_ids: p.num_gt_ids as u64,
        num_pred_ids: p.num_tr_ids as u64,
    };
    let detection = kind.detection().then(|| {
        let order = ap::ranked(frames);
        AP_IOU_THRESHOLDS
            .iter()
            .map(|&t| ap::compute(&p, &order, t, ApMatching::Greedy))
            .collect()
    });
    let tracking = kind.tracking().then(|| {
        let mut solver = AssignmentSolver::new();
        let hota = hota::compute(&p, &mut solver);
        let (clear, clear_matches, frame_counts) =
            clear::compute(&p, TRACKING_IOU_THRESHOLD, &mut solver);
        let (identity, frame_idtp) = identity::compute(&p, TRACKING_IOU_THRESHOLD, &mut solver);
        let (velocity, speed_bins) =
            velocity_and_bins(frames, &p, &clear_matches, &frame_counts, &frame_idtp);
        TrackingResult {
            hota,
            clear,
            identity,
            velocity,
            clear_matches,
            speed_bins,
        }
    });
    Evaluation {
        counts,
        detection,
        tracking,
    }
}

/// Velocity of every box of one side: explicit, else backward finite
/// difference to the previous box of the same (dense) id.
fn side_velocities<'a>(
    frames: &'a [EvalFrame],
    side: impl Fn(&'a EvalFrame) -> &'a [EvalBox],
    dense: &[u32],
    num_ids: usize,
) -> Vec<Option<[f64; 2]>> {
    let mut last: Vec<Option<(f64, f64, f64)>> = vec![None; num_ids]; // (t, x, y)
    let mut out = Vec::with_capacity(dense.len());
    let mut k = 0;
    for f in frames {
        for b in side(f) {
            let id = dense[k] as usize;
            k += 1;
            let t = b.time_s.or(f.time_s).filter(|t| t.is_finite());
            let explicit = match (b.vx, b.vy) {
                (Some(vx), Some(vy)) if vx.is_finite() && vy.is_finite() => Some([vx, vy]),
                _ => None,
            };
            let v = explicit.or_else(|| {
                let (t0, x0, y0) = last[id]?;
                let t = t?;
                let dt = t - t0;
                (dt > 0.0).then(|| [(b.bbox.x - x0) / dt, (b.bbox.y - y0) / dt])
            });
            out.push(v.filter(|v| v[0].is_finite() && v[1].is_finite()));
            if let Some(t) = t {
                last[id] = Some((t, b.bbox.x, b.bbox.y));
            }
        }
    }
    out
}

fn velocity_and_bins(
    frames: &[EvalFrame],
    p: &prepare::Prepared,
    matches: &[ClearMatch],
    counts: &[clear::FrameCounts],
    idtp: &[u64],
) -> (VelocityResult, Vec<SpeedBinReport>) {
    let gt_v = side_velocities(frames, |f| &f.reference, &p.gt_ids, p.num_gt_ids);
    let tr_v = side_velocities(frames, |f| &f.predictions, &p.tr_ids, p.num_tr_ids);
    let nb = SPEED_BIN_EDGES.len() - 1;

    // Bin of each frame by mean reference speed.
    let frame_bin: Vec<Option<usize>> = p
        .frames
        .iter()
        .map(|f| {
            let (mut sum, mut n) = (0.0, 0usize);
            for v in gt_v[f.gt_start..f.gt_start + f.n_gt].iter().flatten() {
                sum += v[0].hypot(v[1]);
                n += 1;
            }
            if n == 0 {
                return None;
            }
            let s = sum / n as f64;
            (0..nb).find(|&b| s >= SPEED_BIN_EDGES[b] && s < SPEED_BIN_EDGES[b + 1])
        })
        .collect();

    let mut err_sum = 0.0;
    let mut err_n = 0u64;
    let mut bin_err = vec![(0.0f64, 0u64); nb];
    for m in matches {
        let f = &p.frames[m.frame];
        if let (Some(g), Some(t)) = (gt_v[f.gt_start + m.gt], tr_v[f.tr_start + m.pred]) {
            let e = (t[0] - g[0]).hypot(t[1] - g[1]);
            err_sum += e;
            err_n += 1;
            if let Some(b) = frame_bin[m.frame] {
                bin_err[b].0 += e;
                bin_err[b].1 += 1;
            }
        }
    }
    let velocity = VelocityResult {
        num_pairs_total: matches.len() as u64,
        num_pairs_with_velocity: err_n,
        mae_v: (err_n > 0).then(|| err_sum / err_n as f64),
    };

    #[derive(Default, Clone, Copy)]
    struct Acc {
        frames: u64,
        n_gt: u64,
        n_tr: u64,
        tp: u64,
        fn_: u64,
        fp: u64,
        idsw: u64,
        idtp: u64,
    }
    let mut acc = vec![Acc::default(); nb];
    for (fi, f) in p.frames.iter().enumerate() {
        if let Some(b) = frame_bin[fi] {
            let a = &mut acc[b];
            a.frames += 1;
            a.n_gt += f.n_gt as u64;
            a.n_tr += f.n_tr as u64;
            a.tp += counts[fi].tp;
            a.fn_ += counts[fi].fn_;
            a.fp += counts[fi].fp;
            a.idsw += counts[fi].idsw;
            a.idtp += idtp[fi];
        }
    }
    // HOTA per bin: the bin's frames as one sequence.
    let mut solver = AssignmentSolver::new();
    let bin_hota: Vec<Option<f64>> = (0..nb)
        .map(|b| {
            if acc[b].frames == 0 {
                return None;
            }
            let sub: Vec<EvalFrame> = frames
                .iter()
                .zip(&frame_bin)
                .filter(|(_, fb)| **fb == Some(b))
                .map(|(f, _)| f.clone())
                .collect();
            let ps = prepare::Prepared::new(&sub);
            Some(hota::compute(&ps, &mut solver).HOTA)
        })
        .collect();
    let bins = (0..nb)
        .map(|b| {
            let a = acc[b];
            let hi = SPEED_BIN_EDGES[b + 1];
            let some = a.frames > 0;
            let (tp, fn_, fp, idsw) = (a.tp as f64, a.fn_ as f64, a.fp as f64, a.idsw as f64);
            let idtp = a.idtp as f64;
            let idfn = (a.n_gt - a.idtp) as f64;
            let idfp = (a.n_tr - a.idtp) as f64;
            SpeedBinReport {
                min_mps: SPEED_BIN_EDGES[b],
                max_mps: hi.is_finite().then_some(hi),
                frames: a.frames,
                HOTA: bin_hota[b],
                MOTA: some.then(|| (tp - fp - idsw) / (tp + fn_).max(1.0)),
                IDF1: some.then(|| idtp / (idtp + 0.5 * idfp + 0.5 * idfn).max(1.0)),
                IDSW_per_1000: (some && a.n_gt > 0).then(|| 1000.0 * idsw / a.n_gt as f64),
                MAE_V: (bin_err[b].1 > 0).then(|| bin_err[b].0 / bin_err[b].1 as f64),
            }
        })
        .collect();
    (velocity, bins)
}

#[cfg(test)]
mod tests;
