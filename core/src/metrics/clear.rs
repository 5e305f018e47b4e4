//! CLEAR MOT exactly as TrackEval's `clear.py` computes it for one sequence.

use serde::{Deserialize, Serialize};

use super::assignment::AssignmentSolver;
use super::hota::EPS;
use super::prepare::{Prepared, is_matching};

/// TrackEval's CLEAR result (all fields of `clear.py`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[allow(non_snake_case)]
pub struct ClearResult {
    pub MOTA: f64,
    pub MOTP: f64,
    pub MODA: f64,
    pub CLR_Re: f64,
    pub CLR_Pr: f64,
    pub MTR: f64,
    pub PTR: f64,
    pub MLR: f64,
    pub sMOTA: f64,
    pub CLR_F1: f64,
    pub FP_per_frame: f64,
    pub MOTAL: f64,
    pub MOTP_sum: f64,
    pub CLR_TP: u64,
    pub CLR_FN: u64,
    pub CLR_FP: u64,
    pub IDSW: u64,
    pub MT: u64,
    pub PT: u64,
    pub ML: u64,
    pub Frag: u64,
    pub CLR_Frames: u64,
}

/// One CLEAR match: reference box `gt` and prediction `pred` (indices
/// within frame `frame`), their IoU and whether it is an id switch.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ClearMatch {
    pub frame: usize,
    pub gt: usize,
    pub pred: usize,
    pub iou: f64,
    pub idsw: bool,
}

/// Per-frame CLEAR counts (for speed bins).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub(crate) struct FrameCounts {
    pub tp: u64,
    pub fn_: u64,
    pub fp: u64,
    pub idsw: u64,
}

const NONE: u32 = u32::MAX;

/// Compute CLEAR at `threshold`; also returns every match and per-frame
/// counts.
pub(crate) fn compute(
    p: &Prepared,
    threshold: f64,
    solver: &mut AssignmentSolver,
) -> (ClearResult, Vec<ClearMatch>, Vec<FrameCounts>) {
    let mut res = ClearResult {
        MOTA: 0.0,
        MOTP: 0.0,
        MODA: 0.0,
        CLR_Re: 0.0,
        CLR_Pr: 0.0,
        MTR: 0.0,
        PTR: 0.0,
        MLR: 0.0,
        sMOTA: 0.0,
        CLR_F1: 0.0,
        FP_per_frame: 0.0,
        MOTAL: 0.0,
        MOTP_sum: 0.0,
        CLR_TP: 0,
        CLR_FN: 0,
        CLR_FP: 0,
        IDSW: 0,
        MT: 0,
        PT: 0,
        ML: 0,
        Frag: 0,
        CLR_Frames: 0,
    };
    let mut counts = vec![FrameCounts::default(); p.frames.len()];
    let mut matches = Vec::new();
    let n_gt_dets = p.num_gt_dets();
    let n_tr_dets = p.num_tr_dets();
    // TrackEval's early exits (final fields are not computed).
    if n_tr_dets == 0 {
        res.CLR_FN = n_gt_dets as u64;
        res.ML = p.num_gt_ids as u64;
        res.MLR = 1.0;
        for (c, f) in counts.iter_mut().zip(&p.frames) {
            c.fn_ = f.n_gt as u64;
        }
        return (res, matches, counts);
    }
    if n_gt_dets == 0 {
        res.CLR_FP = n_tr_dets as u64;
        res.MLR = 1.0;
        for (c, f) in counts.iter_mut().zip(&p.frames) {
            c.fp = f.n_tr as u64;
        }
        return (res, matches, counts);
    }

    let g_n = p.num_gt_ids;
    let mut gt_id_count = vec![0u64; g_n];
    let mut gt_matched_count = vec![0u64; g_n];
    let mut gt_frag_count = vec![0u64; g_n];
    let mut prev_tracker_id = vec![NONE; g_n];
    let mut prev_timestep_tracker_id = vec![NONE; g_n];
    // The ids whose prev_timestep entry is set, to reset them cheaply.
    let mut set_last: Vec<u32> = Vec::new();

    let thr = threshold - EPS;
    let mut seen_r: Vec<bool> = Vec::new();
    let mut seen_c: Vec<bool> = Vec::new();
    let mut cost: Vec<f64> = Vec::new();
    let mut score_cell: Vec<f64> = Vec::new();
    let mut frame_matches: Vec<(usize, usize, f64)> = Vec::new();
    let mut was_tracked: Vec<bool> = Vec::new();
    for (fi, f) in p.frames.iter().enumerate() {
        if f.n_gt == 0 {
            res.CLR_FP += f.n_tr as u64;
            counts[fi].fp = f.n_tr as u64;
            continue;
        }
        let gts = &p.gt_ids[f.gt_start..f.gt_start + f.n_gt];
        if f.n_tr == 0 {
            res.CLR_FN += f.n_gt as u64;
            counts[fi].fn_ = f.n_gt as u64;
            for &g in gts {
                gt_id_count[g as usize] += 1;
            }
            continue;
        }
        let trs = &p.tr_ids[f.tr_start..f.tr_start + f.n_tr];
        let es = &p.entries[f.e_start..f.e_end];
        let score = |row: u32, col: u32, iou: f64| -> f64 {
            let bonus = prev_timestep_tracker_id[gts[row as usize] as usize] == trs[col as usize];
            1000.0 * f64::from(u8::from(bonus)) + iou
        };
        frame_matches.clear();
        seen_r.resize(seen_r.len().max(f.n_gt), false);
        seen_c.resize(seen_c.len().max(f.n_tr), false);
        let positive = es.iter().filter(|e| e.iou >= thr).map(|e| (e.row, e.col));
        if is_matching(positive, &mut seen_r, &mut seen_c) {
            for e in es.iter().filter(|e| e.iou >= thr) {
                // score >= thr > eps: always kept.
                frame_matches.push((e.row as usize, e.col as usize, e.iou));
            }
        } else {
            let (nr, nc) = (f.n_gt, f.n_tr);
            cost.clear();
            cost.resize(nr * nc, -0.0);
            score_cell.clear();
            score_cell.resize(nr * nc, 0.0);
            for e in es.iter().filter(|e| e.iou >= thr) {
                let cell = e.row as usize * nc + e.col as usize;
                let s = score(e.row, e.col, e.iou);
                cost[cell] = -s;
                score_cell[cell] = s;
            }
            let pairs = solver.solve(&cost, nr, nc).expect("finite CLEAR scores");
            for &(r, c) in pairs {
                if score_cell[r * nc + c] > EPS {
                    // The similarity of a positive cell.
                    let iou = es
                        .iter()
                        .find(|e| e.row as usize == r && e.col as usize == c)
                        .map_or(0.0, |e| e.iou);
                    frame_matches.push((r, c, iou));
                }
            }
        }

        let mut sim_sum = 0.0;
        let mut idsw_t = 0u64;
        for &g in gts {
            gt_id_count[g as usize] += 1;
        }
        // Id switches use the state before this frame's update.
        for &(r, c, iou) in &frame_matches {
            let g = gts[r] as usize;
            let k = trs[c];
            let prev = prev_tracker_id[g];
            let idsw = prev != NONE && prev != k;
            if idsw {
                idsw_t += 1;
            }
            matches.push(ClearMatch {
                frame: fi,
                gt: r,
                pred: c,
                iou,
                idsw,
            });
        }
        // not_previously_tracked is read before the reset.
        was_tracked.clear();
        was_tracked.extend(
            frame_matches
                .iter()
                .map(|&(r, _, _)| prev_timestep_tracker_id[gts[r] as usize] != NONE),
        );
        for &g in &set_last {
            prev_timestep_tracker_id[g as usize] = NONE;
        }
        set_last.clear();
        for (&(r, c, iou), &was) in frame_matches.iter().zip(&was_tracked) {
            let g = gts[r] as usize;
            let k = trs[c];
            gt_matched_count[g] += 1;
            prev_tracker_id[g] = k;
            prev_timestep_tracker_id[g] = k;
            set_last.push(g as u32);
            if !was {
                gt_frag_count[g] += 1;
            }
            sim_sum += iou;
        }
        let n = frame_matches.len() as u64;
        res.IDSW += idsw_t;
        res.CLR_TP += n;
        res.CLR_FN += f.n_gt as u64 - n;
        res.CLR_FP += f.n_tr as u64 - n;
        if n > 0 {
            res.MOTP_sum += sim_sum;
        }
        counts[fi] = FrameCounts {
            tp: n,
            fn_: f.n_gt as u64 - n,
            fp: f.n_tr as u64 - n,
            idsw: idsw_t,
        };
    }

    for g in 0..g_n {
        if gt_id_count[g] == 0 {
            continue;
        }
        let ratio = gt_matched_count[g] as f64 / gt_id_count[g] as f64;
        if ratio > 0.8 {
            res.MT += 1;
        } else if ratio >= 0.2 {
            res.PT += 1;
        }
    }
    res.ML = g_n as u64 - res.MT - res.PT;
    res.Frag = gt_frag_count
        .iter()
        .filter(|&&c| c > 0)
        .map(|&c| c - 1)
        .sum();
    res.CLR_Frames = p.frames.len() as u64;
    finish(&mut res);
    (res, matches, counts)
}

/// TrackEval's `_compute_final_fields` of CLEAR.
fn finish(r: &mut ClearResult) {
    let tp = r.CLR_TP as f64;
    let fn_ = r.CLR_FN as f64;
    let fp = r.CLR_FP as f64;
    let idsw = r.IDSW as f64;
    let num_gt_ids = (r.MT + r.ML + r.PT) as f64;
    r.MTR = r.MT as f64 / num_gt_ids.max(1.0);
    r.PTR = r.PT as f64 / num_gt_ids.max(1.0);
    r.MLR = r.ML as f64 / num_gt_ids.max(1.0);
    r.CLR_Re = tp / (tp + fn_).max(1.0);
    r.CLR_Pr = tp / (tp + fp).max(1.0);
    r.MODA = (tp - fp) / (tp + fn_).max(1.0);
    r.MOTA = (tp - fp - idsw) / (tp + fn_).max(1.0);
    r.MOTP = r.MOTP_sum / tp.max(1.0);
    r.sMOTA = (r.MOTP_sum - fp - idsw) / (tp + fn_).max(1.0);
    r.CLR_F1 = tp / (tp + 0.5 * fn_ + 0.5 * fp).max(1.0);
    r.FP_per_frame = fp / (r.CLR_Frames as f64).max(1.0);
    let safe_log_idsw = if r.IDSW > 0 { idsw.log10() } else { idsw };
    r.MOTAL = (tp - fp - safe_log_idsw) / (tp + fn_).max(1.0);
}
