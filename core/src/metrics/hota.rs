//! HOTA exactly as TrackEval's `hota.py` computes it for one sequence.

use serde::{Deserialize, Serialize};

use super::assignment::AssignmentSolver;
use super::prepare::{Prepared, is_matching};

/// Machine epsilon, TrackEval's `np.finfo('float').eps`.
pub(crate) const EPS: f64 = f64::EPSILON;

/// Number of HOTA alphas.
pub const NUM_ALPHAS: usize = 19;

/// The 19 alphas 0.05, 0.10, ..., 0.95 as `np.arange(0.05, 0.99, 0.05)`
/// produces them (`0.05 + i * 0.05`).
pub fn hota_alphas() -> [f64; NUM_ALPHAS] {
    std::array::from_fn(|i| 0.05 + i as f64 * 0.05)
}

/// Per-alpha HOTA arrays (index i for alpha `hota_alphas()[i]`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[allow(non_snake_case)]
pub struct HotaPerAlpha {
    pub alpha: Vec<f64>,
    pub HOTA: Vec<f64>,
    pub DetA: Vec<f64>,
    pub AssA: Vec<f64>,
    pub DetRe: Vec<f64>,
    pub DetPr: Vec<f64>,
    pub AssRe: Vec<f64>,
    pub AssPr: Vec<f64>,
    pub LocA: Vec<f64>,
    pub OWTA: Vec<f64>,
    pub HOTA_TP: Vec<f64>,
    pub HOTA_FN: Vec<f64>,
    pub HOTA_FP: Vec<f64>,
}

/// TrackEval's HOTA result: alpha means plus the per-alpha arrays.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[allow(non_snake_case)]
pub struct HotaResult {
    pub HOTA: f64,
    pub DetA: f64,
    pub AssA: f64,
    pub DetRe: f64,
    pub DetPr: f64,
    pub AssRe: f64,
    pub AssPr: f64,
    pub LocA: f64,
    pub OWTA: f64,
    #[serde(rename = "HOTA(0)")]
    pub HOTA_0: f64,
    #[serde(rename = "LocA(0)")]
    pub LocA_0: f64,
    #[serde(rename = "HOTALocA(0)")]
    pub HOTALocA_0: f64,
    pub per_alpha: HotaPerAlpha,
}

fn mean(v: &[f64]) -> f64 {
    v.iter().sum::<f64>() / v.len() as f64
}

/// Compute HOTA. `solver` is reused scratch.
pub(crate) fn compute(p: &Prepared, solver: &mut AssignmentSolver) -> HotaResult {
    let alphas = hota_alphas();
    let mut tp = [0.0f64; NUM_ALPHAS];
    let mut fn_ = [0.0f64; NUM_ALPHAS];
    let mut fp = [0.0f64; NUM_ALPHAS];
    let mut loca = [0.0f64; NUM_ALPHAS];
    let mut ass_a = [0.0f64; NUM_ALPHAS];
    let mut ass_re = [0.0f64; NUM_ALPHAS];
    let mut ass_pr = [0.0f64; NUM_ALPHAS];

    let n_gt_dets = p.num_gt_dets();
    let n_tr_dets = p.num_tr_dets();
    if n_tr_dets == 0 || n_gt_dets == 0 {
        // TrackEval's early exits: everything FN (or FP), LocA = 1.
        if n_tr_dets == 0 {
            fn_ = [n_gt_dets as f64; NUM_ALPHAS];
        } else {
            fp = [n_tr_dets as f64; NUM_ALPHAS];
        }
        loca = [1.0; NUM_ALPHAS];
        return finish(&alphas, tp, fn_, fp, loca, ass_a, ass_re, ass_pr, true);
    }

    // Pass 1: the global association prior.
    let mut potential = vec![0.0f64; p.pairs.len()];
    let mut gt_count = vec![0.0f64; p.num_gt_ids];
    let mut tr_count = vec![0.0f64; p.num_tr_ids];
    let mut rowsum: Vec<f64> = Vec::new();
    let mut colsum: Vec<f64> = Vec::new();
    for f in &p.frames {
        for &g in &p.gt_ids[f.gt_start..f.gt_start + f.n_gt] {
            gt_count[g as usize] += 1.0;
        }
        for &k in &p.tr_ids[f.tr_start..f.tr_start + f.n_tr] {
            tr_count[k as usize] += 1.0;
        }
        if f.e_start == f.e_end {
            continue;
        }
        rowsum.clear();
        rowsum.resize(f.n_gt, 0.0);
        colsum.clear();
        colsum.resize(f.n_tr, 0.0);
        let es = &p.entries[f.e_start..f.e_end];
        for e in es {
            rowsum[e.row as usize] += e.iou;
            colsum[e.col as usize] += e.iou;
        }
        for (e, &pi) in es.iter().zip(&p.entry_pair[f.e_start..f.e_end]) {
            let denom = colsum[e.col as usize] + rowsum[e.row as usize] - e.iou;
            if denom > EPS {
                potential[pi as usize] += e.iou / denom;
            }
        }
    }
    let global: Vec<f64> = p
        .pairs
        .iter()
        .zip(&potential)
        .map(|(&(g, k), &pot)| pot / (gt_count[g as usize] + tr_count[k as usize] - pot))
        .collect();

    // Pass 2: one assignment per frame, thresholded at every alpha.
    const NO_SLOT: u32 = u32::MAX;
    let mut slot_of_pair = vec![NO_SLOT; p.pairs.len()];
    let mut slots: Vec<(u32, [u32; NUM_ALPHAS])> = Vec::new();
    let mut seen_r: Vec<bool> = Vec::new();
    let mut seen_c: Vec<bool> = Vec::new();
    let mut cost: Vec<f64> = Vec::new();
    let mut cell_entry: Vec<u32> = Vec::new();
    let mut matched: Vec<(f64, u32)> = Vec::new(); // (similarity, pair)
    for f in &p.frames {
        if f.n_gt == 0 {
            for v in &mut fp {
                *v += f.n_tr as f64;
            }
            continue;
        }
        if f.n_tr == 0 {
            for v in &mut fn_ {
                *v += f.n_gt as f64;
            }
            continue;
        }
        let es = &p.entries[f.e_start..f.e_end];
        let eps_pair = &p.entry_pair[f.e_start..f.e_end];
        matched.clear();
        seen_r.resize(seen_r.len().max(f.n_gt), false);
        seen_c.resize(seen_c.len().max(f.n_tr), false);
        let positive = es
            .iter()
            .zip(eps_pair)
            .filter(|(e, pi)| global[**pi as usize] * e.iou > 0.0)
            .map(|(e, _)| (e.row, e.col));
        if is_matching(positive, &mut seen_r, &mut seen_c) {
            // Every positive score is in any optimal assignment.
            for (e, &pi) in es.iter().zip(eps_pair) {
                if global[pi as usize] * e.iou > 0.0 {
                    matched.push((e.iou, pi));
                }
            }
        } else {
            let (nr, nc) = (f.n_gt, f.n_tr);
            cost.clear();
            cost.resize(nr * nc, -0.0);
            cell_entry.clear();
            cell_entry.resize(nr * nc, u32::MAX);
            for (i, (e, &pi)) in es.iter().zip(eps_pair).enumerate() {
                let cell = e.row as usize * nc + e.col as usize;
                cost[cell] = -(global[pi as usize] * e.iou);
                cell_entry[cell] = i as u32;
            }
            let pairs = solver.solve(&cost, nr, nc).expect("finite HOTA scores");
            for &(r, c) in pairs {
                let ei = cell_entry[r * nc + c];
                if ei != u32::MAX {
                    matched.push((es[ei as usize].iou, eps_pair[ei as usize]));
                }
            }
        }
        for (a, &alpha) in alphas.iter().enumerate() {
            let mut n = 0usize;
            let mut sim_sum = 0.0;
            for &(sim, pi) in &matched {
                if sim >= alpha - EPS {
                    n += 1;
                    sim_sum += sim;
                    let slot = &mut slot_of_pair[pi as usize];
                    if *slot == NO_SLOT {
                        *slot = slots.len() as u32;
                        slots.push((pi, [0; NUM_ALPHAS]));
                    }
                    slots[*slot as usize].1[a] += 1;
                }
            }
            if n > 0 {
                loca[a] += sim_sum;
            }
            tp[a] += n as f64;
            fn_[a] += (f.n_gt - n) as f64;
            fp[a] += (f.n_tr - n) as f64;
        }
    }

    for (pi, counts) in &slots {
        let (g, k) = p.pairs[*pi as usize];
        let gc = gt_count[g as usize];
        let tc = tr_count[k as usize];
        for a in 0..NUM_ALPHAS {
            let m = counts[a] as f64;
            if m == 0.0 {
                continue;
            }
            ass_a[a] += m * (m / (gc + tc - m).max(1.0));
            ass_re[a] += m * (m / gc.max(1.0));
            ass_pr[a] += m * (m / tc.max(1.0));
        }
    }
    for a in 0..NUM_ALPHAS {
        let d = tp[a].max(1.0);
        ass_a[a] /= d;
        ass_re[a] /= d;
        ass_pr[a] /= d;
        loca[a] = loca[a].max(1e-10) / tp[a].max(1e-10);
    }
    finish(&alphas, tp, fn_, fp, loca, ass_a, ass_re, ass_pr, false)
}

#[allow(clippy::too_many_arguments)]
fn finish(
    alphas: &[f64; NUM_ALPHAS],
    tp: [f64; NUM_ALPHAS],
    fn_: [f64; NUM_ALPHAS],
    fp: [f64; NUM_ALPHAS],
    loca: [f64; NUM_ALPHAS],
    ass_a: [f64; NUM_ALPHAS],
    ass_re: [f64; NUM_ALPHAS],
    ass_pr: [f64; NUM_ALPHAS],
    early_exit: bool,
) -> HotaResult {
    let det_re: Vec<f64>;
    let det_pr: Vec<f64>;
    let det_a: Vec<f64>;
    let hota: Vec<f64>;
    let owta: Vec<f64>;
    if early_exit {
        // TrackEval returns before computing the final fields: all zero.
        det_re = vec![0.0; NUM_ALPHAS];
        det_pr = det_re.clone();
        det_a = det_re.clone();
        hota = det_re.clone();
        owta = det_re.clone();
    } else {
        det_re = (0..NUM_ALPHAS)
            .map(|a| tp[a] / (tp[a] + fn_[a]).max(1.0))
            .collect();
        det_pr = (0..NUM_ALPHAS)
            .map(|a| tp[a] / (tp[a] + fp[a]).max(1.0))
            .collect();
        det_a = (0..NUM_ALPHAS)
            .map(|a| tp[a] / (tp[a] + fn_[a] + fp[a]).max(1.0))
            .collect();
        hota = (0..NUM_ALPHAS)
            .map(|a| (det_a[a] * ass_a[a]).sqrt())
            .collect();
        owta = (0..NUM_ALPHAS)
            .map(|a| (det_re[a] * ass_a[a]).sqrt())
            .collect();
    }
    let per_alpha = HotaPerAlpha {
        alpha: alphas.to_vec(),
        HOTA: hota,
        DetA: det_a,
        AssA: ass_a.to_vec(),
        DetRe: det_re,
        DetPr: det_pr,
        AssRe: ass_re.to_vec(),
        AssPr: ass_pr.to_vec(),
        LocA: loca.to_vec(),
        OWTA: owta,
        HOTA_TP: tp.to_vec(),
        HOTA_FN: fn_.to_vec(),
        HOTA_FP: fp.to_vec(),
    };
    let hota0 = per_alpha.HOTA[0];
    let loca0 = per_alpha.LocA[0];
    HotaResult {
        HOTA: mean(&per_alpha.HOTA),
        DetA: mean(&per_alpha.DetA),
        AssA: mean(&per_alpha.AssA),
        DetRe: mean(&per_alpha.DetRe),
        DetPr: mean(&per_alpha.DetPr),
        AssRe: mean(&per_alpha.AssRe),
        AssPr: mean(&per_alpha.AssPr),
        LocA: mean(&per_alpha.LocA),
        OWTA: mean(&per_alpha.OWTA),
        HOTA_0: hota0,
        LocA_0: loca0,
        HOTALocA_0: if early_exit { 0.0 } else { hota0 * loca0 },
        per_alpha,
    }
}
