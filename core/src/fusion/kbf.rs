//! Kernel box fusion (KBF) of one frame's detector views.
//!
//! Follows the structure of MS3D++'s `label_fusion` (ball query of box
//! centres, vote threshold, kernel-density estimates per group, BEV NMS)
//! with the paper's parameters as defaults (radius 0.5 m, at least 3 views)
//! and these deliberate differences (see docs/design/fusion-tracking.md):
//!
//! - **Grouping is greedy by score**: the highest-scoring unused box seeds a
//!   ball of `radius_m` (3-D centre distance) over unused boxes; a view
//!   contributes at most one box (its best) and a group needs
//!   `min_views` distinct views. An accepted group consumes its members and
//!   every unused box within `radius_m` of the fused centre. MS3D instead
//!   fuses every box's ball and lets NMS remove the heavy overlap; the
//!   greedy form gives the same boxes at a fraction of the cost. NMS still
//!   runs afterwards (per class, rotated BEV IoU).
//! - Votes are counted per **view** (detection set), not per unique centre.
//! - **Heading**: kernel density on the doubled angle (an axial von Mises
//!   kernel `exp((cos 2Δ − 1) / (4 σ²))`, ≈ Gaussian of std σ for small Δ),
//!   so θ and θ + π vote for the same axis; the peak is refined by axial
//!   mean shift, then the direction along that axis is decided by a
//!   kernel-weighted vote of the members (`Σ wᵢ Kᵢ cos(θᵢ − θ̂) < 0` ⇒ flip).
//!   MS3D's KDE on sin θ merges θ with π − θ instead and cannot resolve
//!   flips near θ ≈ 0 or π.
//! - Every estimate is a kernel-density **peak**: the member of highest
//!   density (selection, as MS3D), refined by mean shift to the local maximum
//!   of the weighted KDE. Kernel covariance = weighted sample covariance ×
//!   bandwidth², with a floor (`min_std_*`), so groups of 1–3 members never
//!   fail (no exception-driven fallbacks). Weights are the scores.
//! - Deterministic and independent of input order up to exact score ties
//!   (ties break by view index, then box index).

use super::{BoxClass, DetBox};
use crate::geometry::bev_iou;

/// KBF parameters (paper defaults).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct KbfConfig {
    /// Ball radius on box centres, m (paper: 0.5).
    pub radius_m: f64,
    /// Minimum number of distinct views supporting a group (paper: 3).
    pub min_views: usize,
    /// Boxes at or below this score are ignored (MS3D: 0.1).
    pub min_input_score: f64,
    /// Bandwidth factor of the centre KDE (MS3D bw_c = 1.0).
    pub centre_bandwidth: f64,
    /// Bandwidth factor of the size KDEs (MS3D bw_dim = 2.0).
    pub size_bandwidth: f64,
    /// Std of the heading kernel, rad (MS3D bw_ry = 0.1).
    pub heading_bandwidth_rad: f64,
    /// Bandwidth factor of the score KDE (MS3D bw_score = 2.0).
    pub score_bandwidth: f64,
    /// Floor of the kernel std of positions, m.
    pub min_std_position_m: f64,
    /// Floor of the kernel std of sizes, m.
    pub min_std_size_m: f64,
    /// Floor of the kernel std of scores.
    pub min_std_score: f64,
    /// BEV IoU above which the lower-scored fused box of a class is removed
    /// (MS3D vehicles: 0.1).
    pub nms_iou: f64,
    /// Times the ball is re-centred on its members' weighted centre (0 =
    /// MS3D's ball around the seed box only).
    pub recentre_iters: usize,
}

impl Default for KbfConfig {
    fn default() -> Self {
        KbfConfig {
            radius_m: 0.5,
            min_views: 3,
            min_input_score: 0.1,
            centre_bandwidth: 1.0,
            size_bandwidth: 2.0,
            heading_bandwidth_rad: 0.1,
            score_bandwidth: 2.0,
            min_std_position_m: 0.02,
            min_std_size_m: 0.02,
            min_std_score: 0.01,
            nms_iou: 0.1,
            recentre_iters: 2,
        }
    }
}

/// One fused box with its support.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FusedBox {
    pub det: DetBox,
    /// Distinct views in the group.
    pub num_views: usize,
}

/// A candidate box of the class being fused, in `KbfScratch::by_x`.
#[derive(Debug, Clone, Copy)]
struct Entry {
    b: DetBox,
    view: u32,
    index: u32,
}

/// Reusable buffers of [`fuse_frame`].
#[derive(Debug, Default, Clone)]
pub struct KbfScratch {
    /// (class, view, index) of every valid box above the input score.
    valid: Vec<(u8, u32, u32)>,
    /// Candidate boxes of the current class, sorted by (x, view, index).
    by_x: Vec<Entry>,
    /// (score, view, index, position in `by_x`), by descending score.
    order: Vec<(f64, u32, u32, u32)>,
    used: Vec<bool>,
    best_of_view: Vec<usize>,
    members: Vec<usize>,
    prev: Vec<usize>,
    boxes: Vec<DetBox>,
    vals: Vec<f64>,
    wts: Vec<f64>,
    xy: Vec<[f64; 2]>,
    out: Vec<FusedBox>,
    /// Bounding-circle radii of the NMS survivors of the current class.
    kept_r: Vec<f64>,
}

const MAX_SHIFT_ITERS: usize = 30;

/// Fuses the views of one frame: `views[v]` are the boxes of view `v`.
/// Boxes failing [`DetBox::check`] are ignored (validate input first with
/// [`super::validate_view_frame`]). Output is sorted by class, then by
/// descending score.
pub fn fuse_frame(views: &[&[DetBox]], cfg: &KbfConfig, s: &mut KbfScratch) -> Vec<FusedBox> {
    let mut result = Vec::new();
    s.valid.clear();
    for (v, boxes) in views.iter().enumerate() {
        for (i, b) in boxes.iter().enumerate() {
            if b.score > cfg.min_input_score && b.check().is_ok() {
                s.valid.push((b.class.index() as u8, v as u32, i as u32));
            }
        }
    }
    if s.best_of_view.len() != views.len() {
        s.best_of_view.clear();
        s.best_of_view.resize(views.len(), usize::MAX);
    }
    let r2 = cfg.radius_m * cfg.radius_m;
    for class in BoxClass::ALL {
        s.by_x.clear();
        s.by_x.extend(
            s.valid
                .iter()
                .filter(|e| e.0 as usize == class.index())
                .map(|&(_, v, i)| Entry {
                    b: views[v as usize][i as usize],
                    view: v,
                    index: i,
                }),
        );
        if s.by_x.is_empty() {
            continue;
        }
        s.by_x.sort_unstable_by(|a, b| {
            a.b.x
                .total_cmp(&b.b.x)
                .then(a.view.cmp(&b.view))
                .then(a.index.cmp(&b.index))
        });
        let n = s.by_x.len();
        s.order.clear();
        s.order.extend(
            s.by_x
                .iter()
                .enumerate()
                .map(|(k, e)| (e.b.score, e.view, e.index, k as u32)),
        );
        s.order
            .sort_unstable_by(|a, b| b.0.total_cmp(&a.0).then(a.1.cmp(&b.1)).then(a.2.cmp(&b.2)));
        s.used.clear();
        s.used.resize(n, false);
        s.out.clear();
        for oi in 0..n {
            let seed = s.order[oi].3 as usize;
            if s.used[seed] {
                continue;
            }
            let c = s.by_x[seed].b;
            // Ball query over unused boxes (best box per view) around the
            // seed, then around the group's weighted centre (recentring
            // moves the ball onto the density peak of noisy views).
            ball_query(s, [c.x, c.y, c.z], r2, cfg.radius_m);
            for _ in 0..cfg.recentre_iters {
                if s.members.is_empty() {
                    break;
                }
                let (mut cx, mut cy, mut cz, mut sw) = (0.0, 0.0, 0.0, 0.0);
                for &m in &s.members {
                    let b = &s.by_x[m].b;
                    cx += b.score * b.x;
                    cy += b.score * b.y;
                    cz += b.score * b.z;
                    sw += b.score;
                }
                std::mem::swap(&mut s.members, &mut s.prev);
                ball_query(s, [cx / sw, cy / sw, cz / sw], r2, cfg.radius_m);
                if s.members.len() < s.prev.len() {
                    std::mem::swap(&mut s.members, &mut s.prev);
                    break;
                }
                if s.members == s.prev {
                    break;
                }
            }
            if s.members.len() < cfg.min_views {
                continue;
            }
            let fused = estimate(cfg, s, class);
            for &m in &s.members {
                s.used[m] = true;
            }
            let lo = s.by_x.partition_point(|e| e.b.x < fused.x - cfg.radius_m);
            for k in lo..n {
                let b = &s.by_x[k].b;
                if b.x > fused.x + cfg.radius_m {
                    break;
                }
                let d2 =
                    (b.x - fused.x).powi(2) + (b.y - fused.y).powi(2) + (b.z - fused.z).powi(2);
                if d2 <= r2 {
                    s.used[k] = true;
                }
            }
            s.out.push(FusedBox {
                det: fused,
                num_views: s.members.len(),
            });
        }
        // NMS, highest score first (stable for ties: creation order). Two
        // boxes whose bounding circles are disjoint have IoU 0, so the
        // rotated-polygon IoU runs only for boxes that can overlap.
        s.out.sort_by(|a, b| b.det.score.total_cmp(&a.det.score));
        let start = result.len();
        s.kept_r.clear();
        for f in &s.out {
            let bev = f.det.bev();
            let r = 0.5 * f.det.l.hypot(f.det.w);
            let suppressed =
                result[start..]
                    .iter()
                    .zip(&s.kept_r)
                    .any(|(k, &rk): (&FusedBox, &f64)| {
                        let d2 = (k.det.x - f.det.x).powi(2) + (k.det.y - f.det.y).powi(2);
                        let reach = r + rk;
                        (d2 <= reach * reach || cfg.nms_iou < 0.0)
                            && bev_iou(&k.det.bev(), &bev) > cfg.nms_iou
                    });
            if suppressed {
                continue;
            }
            result.push(*f);
            s.kept_r.push(r);
        }
    }
    result
}

/// Unused boxes within the ball of squared radius `r2` around `c`, at most
/// one per view (its highest score), into `s.members` sorted by view.
fn ball_query(s: &mut KbfScratch, c: [f64; 3], r2: f64, r: f64) {
    s.members.clear();
    let n = s.by_x.len();
    let lo = s.by_x.partition_point(|e| e.b.x < c[0] - r);
    for k in lo..n {
        let e = &s.by_x[k];
        let b = &e.b;
        if b.x > c[0] + r {
            break;
        }
        if s.used[k] {
            continue;
        }
        let d2 = (b.x - c[0]).powi(2) + (b.y - c[1]).powi(2) + (b.z - c[2]).powi(2);
        if d2 > r2 {
            continue;
        }
        let v = e.view as usize;
        let cur = s.best_of_view[v];
        if cur == usize::MAX {
            s.best_of_view[v] = k;
            s.members.push(v);
        } else {
            // Highest score wins; ties go to the lower box index.
            let old = &s.by_x[cur];
            if b.score > old.b.score || (b.score == old.b.score && e.index < old.index) {
                s.best_of_view[v] = k;
            }
        }
    }
    // `members` holds views; turn them into boxes sorted by view.
    s.members.sort_unstable();
    for m in s.members.iter_mut() {
        let v = *m;
        *m = s.best_of_view[v];
        s.best_of_view[v] = usize::MAX;
    }
}

/// Kernel-density estimates of the group in `s.members`.
fn estimate(cfg: &KbfConfig, s: &mut KbfScratch, class: BoxClass) -> DetBox {
    s.boxes.clear();
    s.boxes.extend(s.members.iter().map(|&k| s.by_x[k].b));
    let boxes = &s.boxes;
    s.wts.clear();
    let total: f64 = boxes.iter().map(|b| b.score).sum();
    s.wts.extend(boxes.iter().map(|b| b.score / total));
    // Centre in x-y: 2-D KDE peak.
    s.xy.clear();
    s.xy.extend(boxes.iter().map(|b| [b.x, b.y]));
    let [x, y] = peak_2d(&s.xy, &s.wts, cfg.centre_bandwidth, cfg.min_std_position_m);
    let one = |f: &dyn Fn(&DetBox) -> f64, bw: f64, floor: f64, vals: &mut Vec<f64>| {
        vals.clear();
        vals.extend(boxes.iter().map(f));
        peak_1d(vals, &s.wts, bw, floor)
    };
    let z = one(
        &|b| b.z,
        cfg.centre_bandwidth,
        cfg.min_std_position_m,
        &mut s.vals,
    );
    let l = one(
        &|b| b.l,
        cfg.size_bandwidth,
        cfg.min_std_size_m,
        &mut s.vals,
    );
    let w = one(
        &|b| b.w,
        cfg.size_bandwidth,
        cfg.min_std_size_m,
        &mut s.vals,
    );
    let h = one(
        &|b| b.h,
        cfg.size_bandwidth,
        cfg.min_std_size_m,
        &mut s.vals,
    );
    let score = one(
        &|b| b.score,
        cfg.score_bandwidth,
        cfg.min_std_score,
        &mut s.vals,
    );
    s.vals.clear();
    s.vals.extend(boxes.iter().map(|b| b.yaw));
    let yaw = heading_peak(&s.vals, &s.wts, cfg.heading_bandwidth_rad);
    DetBox {
        class,
        x,
        y,
        z,
        l: l.max(1e-3),
        w: w.max(1e-3),
        h: h.max(1e-3),
        yaw,
        score: score.clamp(0.0, 1.0),
    }
}

/// Members up to which the pairwise kernel matrix lives on the stack.
const SYM_STACK: usize = 16 * 16;

/// An `n × n` buffer: `stack` when it fits, else `heap`.
fn sym_buffer<'a>(
    n: usize,
    stack: &'a mut [f64; SYM_STACK],
    heap: &'a mut Vec<f64>,
) -> &'a mut [f64] {
    if n * n <= SYM_STACK {
        &mut stack[..n * n]
    } else {
        heap.resize(n * n, 0.0);
        heap
    }
}

/// Weighted variance with the unbiased (reliability-weights) correction,
/// floored at `floor²`. `w` sums to 1.
fn weighted_var(v: &[f64], w: &[f64], floor: f64) -> (f64, f64) {
    let mean: f64 = v.iter().zip(w).map(|(a, b)| a * b).sum();
    let s2: f64 = w.iter().map(|b| b * b).sum();
    let raw: f64 = v.iter().zip(w).map(|(a, b)| b * (a - mean).powi(2)).sum();
    let var = if 1.0 - s2 > 1e-12 {
        raw / (1.0 - s2)
    } else {
        0.0
    };
    (mean, var.max(floor * floor))
}

/// Peak of the weighted 1-D Gaussian KDE with kernel variance
/// `bw² · max(var, floor²)`: mean shift from the weighted median.
pub fn peak_1d(v: &[f64], w: &[f64], bw: f64, floor: f64) -> f64 {
    if v.len() == 1 {
        return v[0];
    }
    let (_, var) = weighted_var(v, w, floor);
    let inv = 1.0 / (2.0 * bw * bw * var);
    // Weighted median.
    let mut stack = [(0.0f64, 0.0f64); 32];
    let mut heap = Vec::new();
    let pairs: &mut [(f64, f64)] = if v.len() <= 32 {
        &mut stack[..v.len()]
    } else {
        heap.resize(v.len(), (0.0, 0.0));
        &mut heap
    };
    for (p, (a, b)) in pairs.iter_mut().zip(v.iter().zip(w)) {
        *p = (*a, *b);
    }
    pairs.sort_unstable_by(|a, b| a.0.total_cmp(&b.0));
    let mut acc = 0.0;
    let mut x = pairs[pairs.len() - 1].0;
    for &(a, b) in pairs.iter() {
        acc += b;
        if acc >= 0.5 {
            x = a;
            break;
        }
    }
    let tol = 1e-3 * bw * var.sqrt();
    let h2 = bw * bw * var;
    for _ in 0..MAX_SHIFT_ITERS {
        // Gradient and curvature of the KDE (up to a positive factor):
        // g = Σ kᵢ (vᵢ − x), c = Σ kᵢ ((vᵢ − x)² / h² − 1).
        let (mut g, mut c, mut den) = (0.0, 0.0, 0.0);
        for (a, b) in v.iter().zip(w) {
            let d = a - x;
            let k = b * (-d * d * inv).exp();
            g += k * d;
            c += k * (d * d / h2 - 1.0);
            den += k;
        }
        if den <= 0.0 {
            break;
        }
        // Newton step where the density is concave, else a mean-shift step.
        let step = if c < 0.0 { -g / c } else { g / den };
        let step = step.clamp(-3.0 * h2.sqrt(), 3.0 * h2.sqrt());
        x += step;
        if step.abs() < tol {
            break;
        }
    }
    x
}

/// Peak of the weighted 2-D Gaussian KDE (kernel covariance = weighted
/// covariance × bw², floored): the member of highest density, refined by
/// mean shift.
pub fn peak_2d(p: &[[f64; 2]], w: &[f64], bw: f64, floor: f64) -> [f64; 2] {
    if p.len() == 1 {
        return p[0];
    }
    let mx: f64 = p.iter().zip(w).map(|(a, b)| a[0] * b).sum();
    let my: f64 = p.iter().zip(w).map(|(a, b)| a[1] * b).sum();
    let s2: f64 = w.iter().map(|b| b * b).sum();
    let corr = if 1.0 - s2 > 1e-12 {
        1.0 / (1.0 - s2)
    } else {
        0.0
    };
    let (mut sxx, mut sxy, mut syy) = (0.0, 0.0, 0.0);
    for (a, b) in p.iter().zip(w) {
        let (dx, dy) = (a[0] - mx, a[1] - my);
        sxx += b * dx * dx;
        sxy += b * dx * dy;
        syy += b * dy * dy;
    }
    let f2 = floor * floor;
    let (sxx, sxy, syy) = (
        (sxx * corr + f2) * bw * bw,
        sxy * corr * bw * bw,
        (syy * corr + f2) * bw * bw,
    );
    let det = sxx * syy - sxy * sxy;
    // Inverse of [[sxx, sxy], [sxy, syy]] (det > 0 thanks to the floor).
    let (ixx, ixy, iyy) = (syy / det, -sxy / det, sxx / det);
    let kern =
        |dx: f64, dy: f64| (-0.5 * (ixx * dx * dx + 2.0 * ixy * dx * dy + iyy * dy * dy)).exp();
    // Density at every member: the kernel is symmetric (bit for bit: the
    // quadratic form of (−dx, −dy) equals that of (dx, dy)), so each pair
    // is evaluated once; the sums keep the member order.
    let n = p.len();
    let mut stack = [0.0f64; SYM_STACK];
    let mut heap = Vec::new();
    let k = sym_buffer(n, &mut stack, &mut heap);
    for i in 0..n {
        k[i * n + i] = kern(0.0, 0.0);
        for j in i + 1..n {
            let v = kern(p[j][0] - p[i][0], p[j][1] - p[i][1]);
            k[i * n + j] = v;
            k[j * n + i] = v;
        }
    }
    let mut best = (f64::NEG_INFINITY, 0usize);
    for i in 0..n {
        let d: f64 = k[i * n..(i + 1) * n]
            .iter()
            .zip(w)
            .map(|(kv, b)| b * kv)
            .sum();
        if d > best.0 {
            best = (d, i);
        }
    }
    let mut x = p[best.1];
    let tol = 1e-3 * sxx.min(syy).sqrt().max(1e-9);
    for _ in 0..MAX_SHIFT_ITERS {
        let (mut nx, mut ny, mut den) = (0.0, 0.0, 0.0);
        for (q, b) in p.iter().zip(w) {
            let k = b * kern(q[0] - x[0], q[1] - x[1]);
            nx += k * q[0];
            ny += k * q[1];
            den += k;
        }
        if den <= 0.0 {
            break;
        }
        let n = [nx / den, ny / den];
        let done = (n[0] - x[0]).abs() < tol && (n[1] - x[1]).abs() < tol;
        x = n;
        if done {
            break;
        }
    }
    x
}

/// Heading peak with the 180° ambiguity resolved: axial KDE on the doubled
/// angle (member selection + axial mean shift), then a kernel-weighted
/// direction vote. Returns an angle in (−π, π].
pub fn heading_peak(yaw: &[f64], w: &[f64], sigma_rad: f64) -> f64 {
    use crate::geometry::frames::wrap_angle;
    if yaw.len() == 1 {
        return wrap_angle(yaw[0]);
    }
    let inv = 1.0 / (4.0 * sigma_rad * sigma_rad);
    // Doubled-angle unit vectors: K(θᵢ − a) = exp((cos 2θᵢ cos 2a + sin 2θᵢ sin 2a − 1) / (4σ²)).
    let mut d2 = [(0.0f64, 0.0f64); 64];
    let mut d2v = Vec::new();
    let dbl: &mut [(f64, f64)] = if yaw.len() <= 64 {
        &mut d2[..yaw.len()]
    } else {
        d2v.resize(yaw.len(), (0.0, 0.0));
        &mut d2v
    };
    for (d, y) in dbl.iter_mut().zip(yaw) {
        let (s, c) = (2.0 * y).sin_cos();
        *d = (c, s);
    }
    let kern = |c: f64, s: f64, a: (f64, f64)| ((c * a.0 + s * a.1 - 1.0) * inv).exp();
    // Symmetric kernel (products commute exactly): each pair once.
    let n = yaw.len();
    let mut stack = [0.0f64; SYM_STACK];
    let mut heap = Vec::new();
    let k = sym_buffer(n, &mut stack, &mut heap);
    for i in 0..n {
        k[i * n + i] = kern(dbl[i].0, dbl[i].1, dbl[i]);
        for j in i + 1..n {
            let v = kern(dbl[j].0, dbl[j].1, dbl[i]);
            k[i * n + j] = v;
            k[j * n + i] = v;
        }
    }
    let mut best = (f64::NEG_INFINITY, 0usize);
    for i in 0..n {
        let d: f64 = k[i * n..(i + 1) * n]
            .iter()
            .zip(w)
            .map(|(kv, c)| c * kv)
            .sum();
        if d > best.0 {
            best = (d, i);
        }
    }
    let mut axis = yaw[best.1];
    let mut a2 = dbl[best.1];
    for _ in 0..MAX_SHIFT_ITERS {
        let (mut sx, mut sy) = (0.0, 0.0);
        for (b, c) in dbl.iter().zip(w) {
            let k = c * kern(b.0, b.1, a2);
            sx += k * b.0;
            sy += k * b.1;
        }
        if sx == 0.0 && sy == 0.0 {
            break;
        }
        // The doubled mean angle, halved onto the branch nearest `axis`.
        let half = 0.5 * sy.atan2(sx);
        let next = if wrap_angle(half - axis).abs() > std::f64::consts::FRAC_PI_2 {
            half + std::f64::consts::PI
        } else {
            half
        };
        let done = wrap_angle(next - axis).abs() < 1e-3 * sigma_rad;
        axis = next;
        let (s, c) = (2.0 * axis).sin_cos();
        a2 = (c, s);
        if done {
            break;
        }
    }
    let (sa, ca) = axis.sin_cos();
    let vote: f64 = yaw
        .iter()
        .zip(dbl.iter())
        .zip(w)
        .map(|((b, d), c)| {
            let (sb, cb) = b.sin_cos();
            c * kern(d.0, d.1, a2) * (cb * ca + sb * sa)
        })
        .sum();
    wrap_angle(if vote < 0.0 {
        axis + std::f64::consts::PI
    } else {
        axis
    })
}

/// The implementation before issue 6's optimisation, kept verbatim as the
/// reference the optimised [`fuse_frame`] must reproduce bit for bit.
#[cfg(test)]
mod reference {
    use super::{BoxClass, DetBox, FusedBox, KbfConfig, MAX_SHIFT_ITERS, bev_iou, peak_1d};

    #[derive(Debug, Default, Clone)]
    pub(super) struct RefScratch {
        by_x: Vec<(f64, u32, u32)>,
        order: Vec<usize>,
        used: Vec<bool>,
        best_of_view: Vec<usize>,
        members: Vec<usize>,
        vals: Vec<f64>,
        wts: Vec<f64>,
        xy: Vec<[f64; 2]>,
        out: Vec<FusedBox>,
    }

    pub(super) fn fuse_frame(
        views: &[&[DetBox]],
        cfg: &KbfConfig,
        s: &mut RefScratch,
    ) -> Vec<FusedBox> {
        let mut result = Vec::new();
        for class in BoxClass::ALL {
            s.by_x.clear();
            for (v, boxes) in views.iter().enumerate() {
                for (i, b) in boxes.iter().enumerate() {
                    if b.class == class && b.score > cfg.min_input_score && b.check().is_ok() {
                        s.by_x.push((b.x, v as u32, i as u32));
                    }
                }
            }
            if s.by_x.is_empty() {
                continue;
            }
            s.by_x
                .sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)).then(a.2.cmp(&b.2)));
            let n = s.by_x.len();
            s.order.clear();
            s.order.extend(0..n);
            {
                let by_x = &s.by_x;
                s.order.sort_by(|&a, &b| {
                    let (ba, bb) = (
                        views[by_x[a].1 as usize][by_x[a].2 as usize].score,
                        views[by_x[b].1 as usize][by_x[b].2 as usize].score,
                    );
                    bb.total_cmp(&ba)
                        .then(by_x[a].1.cmp(&by_x[b].1))
                        .then(by_x[a].2.cmp(&by_x[b].2))
                });
            }
            s.used.clear();
            s.used.resize(n, false);
            s.out.clear();
            let r2 = cfg.radius_m * cfg.radius_m;
            let get = |k: usize, s: &RefScratch| get_box(views, &s.by_x, k);
            for oi in 0..n {
                let seed = s.order[oi];
                if s.used[seed] {
                    continue;
                }
                let c = get(seed, s);
                // Ball query over unused boxes (best box per view) around the
                // seed, then around the group's weighted centre (recentring
                // moves the ball onto the density peak of noisy views).
                ball_query(views, s, [c.x, c.y, c.z], r2, cfg.radius_m);
                for _ in 0..cfg.recentre_iters {
                    if s.members.is_empty() {
                        break;
                    }
                    let (mut cx, mut cy, mut cz, mut sw) = (0.0, 0.0, 0.0, 0.0);
                    for &m in &s.members {
                        let b = get_box(views, &s.by_x, m);
                        cx += b.score * b.x;
                        cy += b.score * b.y;
                        cz += b.score * b.z;
                        sw += b.score;
                    }
                    let prev = std::mem::take(&mut s.members);
                    ball_query(views, s, [cx / sw, cy / sw, cz / sw], r2, cfg.radius_m);
                    if s.members.len() < prev.len() {
                        s.members = prev;
                        break;
                    }
                    if s.members == prev {
                        break;
                    }
                }
                if s.members.len() < cfg.min_views {
                    continue;
                }
                let fused = estimate(views, cfg, s, class);
                for &m in &s.members {
                    s.used[m] = true;
                }
                let lo = s.by_x.partition_point(|e| e.0 < fused.x - cfg.radius_m);
                for k in lo..n {
                    if s.by_x[k].0 > fused.x + cfg.radius_m {
                        break;
                    }
                    let b = get(k, s);
                    let d2 =
                        (b.x - fused.x).powi(2) + (b.y - fused.y).powi(2) + (b.z - fused.z).powi(2);
                    if d2 <= r2 {
                        s.used[k] = true;
                    }
                }
                s.out.push(FusedBox {
                    det: fused,
                    num_views: s.members.len(),
                });
            }
            // NMS, highest score first (stable for ties: creation order).
            s.out.sort_by(|a, b| b.det.score.total_cmp(&a.det.score));
            let start = result.len();
            for f in &s.out {
                let bev = f.det.bev();
                if result[start..]
                    .iter()
                    .any(|k: &FusedBox| bev_iou(&k.det.bev(), &bev) > cfg.nms_iou)
                {
                    continue;
                }
                result.push(*f);
            }
        }
        result
    }

    fn ball_query(views: &[&[DetBox]], s: &mut RefScratch, c: [f64; 3], r2: f64, r: f64) {
        s.members.clear();
        if s.best_of_view.len() != views.len() {
            s.best_of_view.clear();
            s.best_of_view.resize(views.len(), usize::MAX);
        }
        let n = s.by_x.len();
        let lo = s.by_x.partition_point(|e| e.0 < c[0] - r);
        for k in lo..n {
            if s.by_x[k].0 > c[0] + r {
                break;
            }
            if s.used[k] {
                continue;
            }
            let b = get_box(views, &s.by_x, k);
            let d2 = (b.x - c[0]).powi(2) + (b.y - c[1]).powi(2) + (b.z - c[2]).powi(2);
            if d2 > r2 {
                continue;
            }
            let v = s.by_x[k].1 as usize;
            let cur = s.best_of_view[v];
            if cur == usize::MAX {
                s.best_of_view[v] = k;
                s.members.push(v);
            } else {
                // Highest score wins; ties go to the lower box index.
                let old = get_box(views, &s.by_x, cur);
                if b.score > old.score || (b.score == old.score && s.by_x[k].2 < s.by_x[cur].2) {
                    s.best_of_view[v] = k;
                }
            }
        }
        // `members` holds views; turn them into boxes sorted by view.
        s.members.sort_unstable();
        for m in s.members.iter_mut() {
            let v = *m;
            *m = s.best_of_view[v];
            s.best_of_view[v] = usize::MAX;
        }
    }

    fn get_box(views: &[&[DetBox]], by_x: &[(f64, u32, u32)], k: usize) -> DetBox {
        let (_, v, i) = by_x[k];
        views[v as usize][i as usize]
    }

    fn estimate(
        views: &[&[DetBox]],
        cfg: &KbfConfig,
        s: &mut RefScratch,
        class: BoxClass,
    ) -> DetBox {
        let by_x = &s.by_x;
        let boxes: Vec<DetBox> = s.members.iter().map(|&k| get_box(views, by_x, k)).collect();
        s.wts.clear();
        let total: f64 = boxes.iter().map(|b| b.score).sum();
        s.wts.extend(boxes.iter().map(|b| b.score / total));
        // Centre in x-y: 2-D KDE peak.
        s.xy.clear();
        s.xy.extend(boxes.iter().map(|b| [b.x, b.y]));
        let [x, y] = peak_2d(&s.xy, &s.wts, cfg.centre_bandwidth, cfg.min_std_position_m);
        let one = |f: &dyn Fn(&DetBox) -> f64, bw: f64, floor: f64, vals: &mut Vec<f64>| {
            vals.clear();
            vals.extend(boxes.iter().map(f));
            peak_1d(vals, &s.wts, bw, floor)
        };
        let z = one(
            &|b| b.z,
            cfg.centre_bandwidth,
            cfg.min_std_position_m,
            &mut s.vals,
        );
        let l = one(
            &|b| b.l,
            cfg.size_bandwidth,
            cfg.min_std_size_m,
            &mut s.vals,
        );
        let w = one(
            &|b| b.w,
            cfg.size_bandwidth,
            cfg.min_std_size_m,
            &mut s.vals,
        );
        let h = one(
            &|b| b.h,
            cfg.size_bandwidth,
            cfg.min_std_size_m,
            &mut s.vals,
        );
        let score = one(
            &|b| b.score,
            cfg.score_bandwidth,
            cfg.min_std_score,
            &mut s.vals,
        );
        s.vals.clear();
        s.vals.extend(boxes.iter().map(|b| b.yaw));
        let yaw = heading_peak(&s.vals, &s.wts, cfg.heading_bandwidth_rad);
        DetBox {
            class,
            x,
            y,
            z,
            l: l.max(1e-3),
            w: w.max(1e-3),
            h: h.max(1e-3),
            yaw,
            score: score.clamp(0.0, 1.0),
        }
    }

    pub(super) fn peak_2d(p: &[[f64; 2]], w: &[f64], bw: f64, floor: f64) -> [f64; 2] {
        if p.len() == 1 {
            return p[0];
        }
        let mx: f64 = p.iter().zip(w).map(|(a, b)| a[0] * b).sum();
        let my: f64 = p.iter().zip(w).map(|(a, b)| a[1] * b).sum();
        let s2: f64 = w.iter().map(|b| b * b).sum();
        let corr = if 1.0 - s2 > 1e-12 {
            1.0 / (1.0 - s2)
        } else {
            0.0
        };
        let (mut sxx, mut sxy, mut syy) = (0.0, 0.0, 0.0);
        for (a, b) in p.iter().zip(w) {
            let (dx, dy) = (a[0] - mx, a[1] - my);
            sxx += b * dx * dx;
            sxy += b * dx * dy;
            syy += b * dy * dy;
        }
        let f2 = floor * floor;
        let (sxx, sxy, syy) = (
            (sxx * corr + f2) * bw * bw,
            sxy * corr * bw * bw,
            (syy * corr + f2) * bw * bw,
        );
        let det = sxx * syy - sxy * sxy;
        // Inverse of [[sxx, sxy], [sxy, syy]] (det > 0 thanks to the floor).
        let (ixx, ixy, iyy) = (syy / det, -sxy / det, sxx / det);
        let kern =
            |dx: f64, dy: f64| (-0.5 * (ixx * dx * dx + 2.0 * ixy * dx * dy + iyy * dy * dy)).exp();
        let mut best = (f64::NEG_INFINITY, 0usize);
        for (i, a) in p.iter().enumerate() {
            let d: f64 = p
                .iter()
                .zip(w)
                .map(|(q, b)| b * kern(q[0] - a[0], q[1] - a[1]))
                .sum();
            if d > best.0 {
                best = (d, i);
            }
        }
        let mut x = p[best.1];
        let tol = 1e-3 * sxx.min(syy).sqrt().max(1e-9);
        for _ in 0..MAX_SHIFT_ITERS {
            let (mut nx, mut ny, mut den) = (0.0, 0.0, 0.0);
            for (q, b) in p.iter().zip(w) {
                let k = b * kern(q[0] - x[0], q[1] - x[1]);
                nx += k * q[0];
                ny += k * q[1];
                den += k;
            }
            if den <= 0.0 {
                break;
            }
            let n = [nx / den, ny / den];
            let done = (n[0] - x[0]).abs() < tol && (n[1] - x[1]).abs() < tol;
            x = n;
            if done {
                break;
            }
        }
        x
    }

    pub(super) fn heading_peak(yaw: &[f64], w: &[f64], sigma_rad: f64) -> f64 {
        use crate::geometry::frames::wrap_angle;
        if yaw.len() == 1 {
            return wrap_angle(yaw[0]);
        }
        let inv = 1.0 / (4.0 * sigma_rad * sigma_rad);
        // Doubled-angle unit vectors: K(θᵢ − a) = exp((cos 2θᵢ cos 2a + sin 2θᵢ sin 2a − 1) / (4σ²)).
        let mut d2 = [(0.0f64, 0.0f64); 64];
        let mut d2v = Vec::new();
        let dbl: &mut [(f64, f64)] = if yaw.len() <= 64 {
            &mut d2[..yaw.len()]
        } else {
            d2v.resize(yaw.len(), (0.0, 0.0));
            &mut d2v
        };
        for (d, y) in dbl.iter_mut().zip(yaw) {
            let (s, c) = (2.0 * y).sin_cos();
            *d = (c, s);
        }
        let kern = |c: f64, s: f64, a: (f64, f64)| ((c * a.0 + s * a.1 - 1.0) * inv).exp();
        let mut best = (f64::NEG_INFINITY, 0usize);
        for (i, a) in dbl.iter().enumerate() {
            let d: f64 = dbl.iter().zip(w).map(|(b, c)| c * kern(b.0, b.1, *a)).sum();
            if d > best.0 {
                best = (d, i);
            }
        }
        let mut axis = yaw[best.1];
        let mut a2 = dbl[best.1];
        for _ in 0..MAX_SHIFT_ITERS {
            let (mut sx, mut sy) = (0.0, 0.0);
            for (b, c) in dbl.iter().zip(w) {
                let k = c * kern(b.0, b.1, a2);
                sx += k * b.0;
                sy += k * b.1;
            }
            if sx == 0.0 && sy == 0.0 {
                break;
            }
            // The doubled mean angle, halved onto the branch nearest `axis`.
            let half = 0.5 * sy.atan2(sx);
            let next = if wrap_angle(half - axis).abs() > std::f64::consts::FRAC_PI_2 {
                half + std::f64::consts::PI
            } else {
                half
            };
            let done = wrap_angle(next - axis).abs() < 1e-3 * sigma_rad;
            axis = next;
            let (s, c) = (2.0 * axis).sin_cos();
            a2 = (c, s);
            if done {
                break;
            }
        }
        let (sa, ca) = axis.sin_cos();
        let vote: f64 = yaw
            .iter()
            .zip(dbl.iter())
            .zip(w)
            .map(|((b, d), c)| {
                let (sb, cb) = b.sin_cos();
                c * kern(d.0, d.1, a2) * (cb * ca + sb * sa)
            })
            .sum();
        wrap_angle(if vote < 0.0 {
            axis + std::f64::consts::PI
        } else {
            axis
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// Views of a frame from proptest draws: `objs` objects seen by each of
    /// `n_views` views with noise, misses, flips, a class mix and clutter.
    fn frame(n_views: usize, objs: &[(f64, f64, f64, u8)], noise: &[f64]) -> Vec<Vec<DetBox>> {
        let mut k = 0;
        let mut nz = || {
            k += 1;
            noise[k % noise.len()]
        };
        (0..n_views)
            .map(|v| {
                let mut boxes = Vec::new();
                for &(x, y, yaw, c) in objs {
                    if nz() > 0.8 {
                        continue;
                    }
                    let flip = if nz() > 0.9 {
                        std::f64::consts::PI
                    } else {
                        0.0
                    };
                    boxes.push(DetBox {
                        class: BoxClass::ALL[(c % 4) as usize],
                        x: x + 0.3 * nz() - 0.15,
                        y: y + 0.3 * nz() - 0.15,
                        z: -1.0 + 0.1 * nz(),
                        l: 4.5 + 0.4 * nz(),
                        w: 1.9 + 0.2 * nz(),
                        h: 1.6 + 0.2 * nz(),
                        yaw: yaw + 0.1 * nz() + flip,
                        score: 0.05 + 0.9 * nz(),
                    });
                }
                // A clutter box and an exact duplicate of another view's box.
                boxes.push(DetBox {
                    class: BoxClass::Car,
                    x: 40.0 * nz() - 20.0,
                    y: 40.0 * nz() - 20.0,
                    z: -1.0,
                    l: 4.0,
                    w: 1.8,
                    h: 1.5,
                    yaw: 3.0 * nz(),
                    score: 0.5 * nz(),
                });
                if v > 0 && !objs.is_empty() {
                    let (x, y, yaw, _) = objs[v % objs.len()];
                    boxes.push(DetBox {
                        class: BoxClass::Car,
                        x,
                        y,
                        z: -1.0,
                        l: 4.5,
                        w: 1.9,
                        h: 1.6,
                        yaw,
                        score: 0.7,
                    });
                }
                boxes
            })
            .collect()
    }

    proptest! {
        /// The optimised fusion gives exactly (bit for bit) what the
        /// straightforward implementation gives, scratch reused or not.
        #[test]
        fn optimised_fusion_equals_the_reference(
            objs in proptest::collection::vec((-30.0..30.0f64, -30.0..30.0f64, -3.2..3.2f64, 0u8..8), 0..25),
            noise in proptest::collection::vec(0.0..1.0f64, 1..200),
            n_views in 1usize..14,
            radius_m in prop_oneof![Just(0.5), 0.2..2.0f64],
            min_views in 1usize..5,
        ) {
            let views = frame(n_views, &objs, &noise);
            let refs: Vec<&[DetBox]> = views.iter().map(|v| v.as_slice()).collect();
            let cfg = KbfConfig { radius_m, min_views, ..KbfConfig::default() };
            let want = reference::fuse_frame(&refs, &cfg, &mut reference::RefScratch::default());
            let mut scratch = KbfScratch::default();
            // Dirty the scratch with another frame first.
            let other = frame(3, &[(1.0, 2.0, 0.3, 0)], &[0.5, 0.1, 0.7]);
            let orefs: Vec<&[DetBox]> = other.iter().map(|v| v.as_slice()).collect();
            let _ = fuse_frame(&orefs, &cfg, &mut scratch);
            let got = fuse_frame(&refs, &cfg, &mut scratch);
            prop_assert_eq!(got, want);
        }

        #[test]
        fn symmetric_kernel_peaks_equal_the_reference(
            p in proptest::collection::vec((-3.0..3.0f64, -3.0..3.0f64, -4.0..4.0f64, 0.05..1.0f64), 1..24),
        ) {
            let xy: Vec<[f64; 2]> = p.iter().map(|q| [q.0, q.1]).collect();
            let yaw: Vec<f64> = p.iter().map(|q| q.2).collect();
            let total: f64 = p.iter().map(|q| q.3).sum();
            let w: Vec<f64> = p.iter().map(|q| q.3 / total).collect();
            prop_assert_eq!(peak_2d(&xy, &w, 1.0, 0.02), reference::peak_2d(&xy, &w, 1.0, 0.02));
            prop_assert_eq!(heading_peak(&yaw, &w, 0.1).to_bits(), reference::heading_peak(&yaw, &w, 0.1).to_bits());
        }
    }
}
