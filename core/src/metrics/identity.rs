//! Identity metrics (IDF1, IDP, IDR) as TrackEval's `identity.py`.
//!
//! TrackEval solves one global assignment on a `(G + K) x (G + K)` matrix
//! of `fn + fp` costs padded with 1e10. Matching reference id `g` to
//! prediction id `k` costs `n_g + n_k - 2 m_gk` (with `m_gk` the frames
//! where their IoU reaches the threshold), leaving either unmatched costs
//! `n_g` (or `n_k`), so the optimum is the maximum-weight bipartite matching
//! of `m` and `IDTP = max sum m`, whatever optimal assignment a solver
//! picks. It is computed here per connected component of the sparse graph
//! of `m > 0`, which gives the same totals without the dense matrix.

use serde::{Deserialize, Serialize};

use super::assignment::AssignmentSolver;
use super::prepare::Prepared;

/// TrackEval's Identity result.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[allow(non_snake_case)]
pub struct IdentityResult {
    pub IDF1: f64,
    pub IDR: f64,
    pub IDP: f64,
    pub IDTP: u64,
    pub IDFN: u64,
    pub IDFP: u64,
}

/// Per-frame identity true positives (for speed bins).
pub(crate) type FrameIdtp = Vec<u64>;

fn find(parent: &mut [u32], mut x: u32) -> u32 {
    while parent[x as usize] != x {
        let up = parent[parent[x as usize] as usize];
        parent[x as usize] = up;
        x = up;
    }
    x
}

/// Compute Identity at `threshold`; also returns IDTP per frame.
pub(crate) fn compute(
    p: &Prepared,
    threshold: f64,
    solver: &mut AssignmentSolver,
) -> (IdentityResult, FrameIdtp) {
    let n_gt = p.num_gt_dets() as u64;
    let n_tr = p.num_tr_dets() as u64;
    let mut per_frame = vec![0u64; p.frames.len()];
    if n_tr == 0 || n_gt == 0 {
        // TrackEval's early exits (final fields not computed).
        let r = IdentityResult {
            IDF1: 0.0,
            IDR: 0.0,
            IDP: 0.0,
            IDTP: 0,
            IDFN: n_gt,
            IDFP: n_tr,
        };
        return (r, per_frame);
    }
    // m per pair.
    let mut m = vec![0u64; p.pairs.len()];
    for (e, &pi) in p.entries.iter().zip(&p.entry_pair) {
        if e.iou >= threshold {
            m[pi as usize] += 1;
        }
    }
    // Components over nodes: gt ids 0..G, tracker ids G..G+K.
    let g_n = p.num_gt_ids;
    let total = g_n + p.num_tr_ids;
    let mut parent: Vec<u32> = (0..total as u32).collect();
    for (pi, &(g, k)) in p.pairs.iter().enumerate() {
        if m[pi] > 0 {
            let a = find(&mut parent, g);
            let b = find(&mut parent, g_n as u32 + k);
            if a != b {
                parent[a.max(b) as usize] = a.min(b);
            }
        }
    }
    // Group the positive pairs by component root.
    let mut by_root: Vec<(u32, u32)> = Vec::new(); // (root, pair)
    for (pi, &(g, _)) in p.pairs.iter().enumerate() {
        if m[pi] > 0 {
            by_root.push((find(&mut parent, g), pi as u32));
        }
    }
    by_root.sort_unstable();
    const NONE: u32 = u32::MAX;
    let mut match_of_gt = vec![NONE; g_n];
    let mut idtp = 0u64;
    let mut local_of: Vec<u32> = vec![NONE; total];
    let mut rows: Vec<u32> = Vec::new();
    let mut cols: Vec<u32> = Vec::new();
    let mut cost: Vec<f64> = Vec::new();
    let mut start = 0;
    while start < by_root.len() {
        let root = by_root[start].0;
        let mut end = start;
        while end < by_root.len() && by_root[end].0 == root {
            end += 1;
        }
        let comp = &by_root[start..end];
        if comp.len() == 1 {
            let pi = comp[0].1 as usize;
            let (g, k) = p.pairs[pi];
            match_of_gt[g as usize] = k;
            idtp += m[pi];
        } else {
            rows.clear();
            cols.clear();
            for &(_, pi) in comp {
                let (g, k) = p.pairs[pi as usize];
                let gi = g as usize;
                let ki = g_n + k as usize;
                if local_of[gi] == NONE {
                    local_of[gi] = rows.len() as u32;
                    rows.push(g);
                }
                if local_of[ki] == NONE {
                    local_of[ki] = cols.len() as u32;
                    cols.push(k);
                }
            }
            let (nr, nc) = (rows.len(), cols.len());
            cost.clear();
            cost.resize(nr * nc, 0.0);
            for &(_, pi) in comp {
                let (g, k) = p.pairs[pi as usize];
                let r = local_of[g as usize] as usize;
                let c = local_of[g_n + k as usize] as usize;
                cost[r * nc + c] = -(m[pi as usize] as f64);
            }
            let pairs = solver.solve(&cost, nr, nc).expect("finite identity costs");
            for &(r, c) in pairs {
                let w = -cost[r * nc + c];
                if w > 0.0 {
                    match_of_gt[rows[r] as usize] = cols[c];
                    idtp += w as u64;
                }
            }
            for &g in &rows {
                local_of[g as usize] = NONE;
            }
            for &k in &cols {
                local_of[g_n + k as usize] = NONE;
            }
        }
        start = end;
    }
    // Attribute IDTP to frames.
    for (fi, f) in p.frames.iter().enumerate() {
        let gts = &p.gt_ids[f.gt_start..f.gt_start + f.n_gt];
        let trs = &p.tr_ids[f.tr_start..f.tr_start + f.n_tr];
        for e in &p.entries[f.e_start..f.e_end] {
            if e.iou >= threshold
                && match_of_gt[gts[e.row as usize] as usize] == trs[e.col as usize]
            {
                per_frame[fi] += 1;
            }
        }
    }
    let idfn = n_gt - idtp;
    let idfp = n_tr - idtp;
    let (tp, fn_, fp) = (idtp as f64, idfn as f64, idfp as f64);
    let r = IdentityResult {
        IDF1: tp / (tp + 0.5 * fp + 0.5 * fn_).max(1.0),
        IDR: tp / (tp + fn_).max(1.0),
        IDP: tp / (tp + fp).max(1.0),
        IDTP: idtp,
        IDFN: idfn,
        IDFP: idfp,
    };
    (r, per_frame)
}
