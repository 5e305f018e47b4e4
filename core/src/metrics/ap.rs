//! Single-class detection AP with the project convention (docs/design/metrics.md §8.2):
//! predictions with score >= 0.05, one global stable sort by (descending
//! score, frame, index in frame), greedy matching of each prediction to the
//! best unmatched reference of its frame with IoU >= threshold, all-point
//! interpolated AP.

use serde::{Deserialize, Serialize};

use super::EvalFrame;
use super::prepare::Prepared;

/// Predictions below this score are dropped before AP.
pub const AP_SCORE_FLOOR: f64 = 0.05;
/// The IoU thresholds of the report.
pub const AP_IOU_THRESHOLDS: [f64; 3] = [0.3, 0.5, 0.7];

/// One scored prediction in rank order.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ApEvent {
    pub frame: usize,
    /// Index of the prediction in its frame.
    pub pred: usize,
    pub score: f64,
    /// Index of the matched reference box in the frame (true positives).
    pub gt: Option<usize>,
    /// IoU with the best candidate reference (greedy: still unmatched; VOC:
    /// any), 0 if none.
    pub iou: f64,
    pub tp: bool,
}

/// AP at one IoU threshold, with the comparison variants of docs/design/metrics.md.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[allow(non_snake_case)]
pub struct ApResult {
    pub iou_threshold: f64,
    pub num_gt: u64,
    /// Predictions scored (score >= the floor).
    pub num_pred: u64,
    pub tp: u64,
    pub fp: u64,
    /// All-point interpolated AP; `None` without reference boxes.
    pub AP: Option<f64>,
    pub AP_11pt: Option<f64>,
    pub AP_R40: Option<f64>,
    pub AP_coco101: Option<f64>,
    pub max_recall: f64,
    pub precision_at_max_recall: f64,
    pub recall_curve: Vec<f64>,
    pub precision_curve: Vec<f64>,
    pub events: Vec<ApEvent>,
}

/// How a prediction is matched to a reference box.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ApMatching {
    /// The project convention: the best still-unmatched reference of the
    /// frame, true positive if its IoU >= threshold.
    Greedy,
    /// PASCAL VOC / DOTA devkit (for comparison): the best reference of the
    /// frame, matched or not; true positive if its IoU > threshold
    /// (strict) and it was not detected yet, so a duplicate never falls back
    /// to a second-best reference.
    Voc,
}

/// Prediction order shared by all thresholds.
pub(crate) fn ranked(frames: &[EvalFrame]) -> Vec<(usize, usize, f64)> {
    let mut order: Vec<(usize, usize, f64)> = frames
        .iter()
        .enumerate()
        .flat_map(|(fi, f)| {
            f.predictions
                .iter()
                .enumerate()
                .map(move |(pi, p)| (fi, pi, p.score))
        })
        .filter(|&(_, _, s)| s >= AP_SCORE_FLOOR)
        .collect();
    // Stable: equal scores keep (frame, index) order.
    order.sort_by(|a, b| b.2.total_cmp(&a.2));
    order
}

/// max(prec[rec >= t]) or 0.
fn interp_at(rec: &[f64], prec_env: &[f64], t: f64) -> f64 {
    // rec is non-decreasing; prec_env[i] = max(prec[i..]).
    let i = rec.partition_point(|&r| r < t);
    if i < prec_env.len() { prec_env[i] } else { 0.0 }
}

pub(crate) fn compute(
    p: &Prepared,
    order: &[(usize, usize, f64)],
    threshold: f64,
    matching: ApMatching,
) -> ApResult {
    let greedy = matching == ApMatching::Greedy;
    let num_gt = p.num_gt_dets() as u64;
    let mut matched = vec![false; p.num_gt_dets()];
    let mut events = Vec::with_capacity(order.len());
    let mut tp_cum = 0u64;
    let mut fp_cum = 0u64;
    let mut rec = Vec::with_capacity(order.len());
    let mut prec = Vec::with_capacity(order.len());
    for &(fi, pi, score) in order {
        let f = &p.frames[fi];
        let mut best = 0.0f64;
        let mut best_row = None;
        for e in &p.entries[f.e_start..f.e_end] {
            if e.col as usize == pi
                && (!greedy || !matched[f.gt_start + e.row as usize])
                && e.iou > best
            {
                best = e.iou;
                best_row = Some(e.row as usize);
            }
        }
        let tp = match (best_row, greedy) {
            (None, _) => false,
            (Some(_), true) => best >= threshold,
            (Some(r), false) => best > threshold && !matched[f.gt_start + r],
        };
        if tp {
            matched[f.gt_start + best_row.unwrap_or(0)] = true;
            tp_cum += 1;
        } else {
            fp_cum += 1;
        }
        events.push(ApEvent {
            frame: fi,
            pred: pi,
            score,
            gt: if tp { best_row } else { None },
            iou: best,
            tp,
        });
        if num_gt > 0 {
            rec.push(tp_cum as f64 / num_gt as f64);
        } else {
            rec.push(0.0);
        }
        prec.push(tp_cum as f64 / (tp_cum + fp_cum) as f64);
    }
    // Monotone envelope.
    let mut env = prec.clone();
    for i in (0..env.len().saturating_sub(1)).rev() {
        env[i] = env[i].max(env[i + 1]);
    }
    let (ap, ap11, ap40, ap101) = if num_gt == 0 {
        (None, None, None, None)
    } else {
        // All-point: mrec = [0, rec, 1], mpre = [0, prec, 0].
        let mut mrec = Vec::with_capacity(rec.len() + 2);
        mrec.push(0.0);
        mrec.extend_from_slice(&rec);
        mrec.push(1.0);
        let mut mpre = Vec::with_capacity(prec.len() + 2);
        mpre.push(0.0);
        mpre.extend_from_slice(&prec);
        mpre.push(0.0);
        for i in (0..mpre.len() - 1).rev() {
            mpre[i] = mpre[i].max(mpre[i + 1]);
        }
        let mut ap = 0.0;
        for i in 0..mrec.len() - 1 {
            if mrec[i + 1] != mrec[i] {
                ap += (mrec[i + 1] - mrec[i]) * mpre[i + 1];
            }
        }
        let sum_at =
            |ts: &mut dyn Iterator<Item = f64>| ts.map(|t| interp_at(&rec, &env, t)).sum::<f64>();
        let ap11 = sum_at(&mut (0..=10).map(|i| i as f64 / 10.0)) / 11.0;
        let ap40 = sum_at(&mut (1..=40).map(|i| i as f64 / 40.0)) / 40.0;
        let ap101 = sum_at(&mut (0..=100).map(|i| i as f64 / 100.0)) / 101.0;
        (Some(ap), Some(ap11), Some(ap40), Some(ap101))
    };
    let max_recall = rec.last().copied().unwrap_or(0.0);
    let precision_at_max_recall = prec.last().copied().unwrap_or(0.0);
    ApResult {
        iou_threshold: threshold,
        num_gt,
        num_pred: order.len() as u64,
        tp: tp_cum,
        fp: fp_cum,
        AP: ap,
        AP_11pt: ap11,
        AP_R40: ap40,
        AP_coco101: ap101,
        max_recall,
        precision_at_max_recall,
        recall_curve: rec,
        precision_curve: prec,
        events,
    }
}

/// AP at IoU 0.3 / 0.5 / 0.7 with the given matching rule (score floor
/// 0.05, stable sort by descending score, all-point interpolation). The
/// metrics object uses [`ApMatching::Greedy`].
pub fn average_precision(frames: &[EvalFrame], matching: ApMatching) -> Vec<ApResult> {
    let p = Prepared::new(frames);
    let order = ranked(frames);
    AP_IOU_THRESHOLDS
        .iter()
        .map(|&t| compute(&p, &order, t, matching))
        .collect()
}
