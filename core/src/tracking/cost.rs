//! Ro_GDIoU (MCTrack's BEV association similarity) of two rotated boxes:
//!
//! `RoGDIoU = IoU − w1 (C − U)/C − w2 ρ²/c²`
//!
//! with `U` the union area, `C` the area of the minimum-area rotated
//! rectangle enclosing the 8 corners of both boxes (rotating calipers on
//! their convex hull), `ρ` the centre distance and `c` the diagonal of that
//! rectangle. The association cost is `1 − RoGDIoU` (in [0, 3] for
//! w1 = w2 = 1).

use crate::geometry::{BevBox, bev_intersection_area};

type P = [f64; 2];

fn corners(b: &BevBox, o: P) -> [P; 4] {
    let (s, c) = b.yaw.sin_cos();
    let (cx, cy) = (b.x - o[0], b.y - o[1]);
    let (lx, ly) = (0.5 * b.l * c, 0.5 * b.l * s);
    let (wx, wy) = (-0.5 * b.w * s, 0.5 * b.w * c);
    [
        [cx + lx + wx, cy + ly + wy],
        [cx - lx + wx, cy - ly + wy],
        [cx - lx - wx, cy - ly - wy],
        [cx + lx - wx, cy + ly - wy],
    ]
}

fn cross(o: P, a: P, b: P) -> f64 {
    (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])
}

/// Minimum-area enclosing rectangle of the two boxes: `(area, diagonal²)`.
pub fn min_enclosing_rect(a: &BevBox, b: &BevBox) -> (f64, f64) {
    let o = [a.x, a.y];
    let mut pts = [[0.0; 2]; 8];
    pts[..4].copy_from_slice(&corners(a, o));
    pts[4..].copy_from_slice(&corners(b, o));
    pts.sort_by(|p, q| p[0].total_cmp(&q[0]).then(p[1].total_cmp(&q[1])));
    // Andrew's monotone chain.
    let mut hull = [[0.0; 2]; 16];
    let mut k = 0;
    for &p in &pts {
        while k >= 2 && cross(hull[k - 2], hull[k - 1], p) <= 0.0 {
            k -= 1;
        }
        hull[k] = p;
        k += 1;
    }
    let lower = k + 1;
    for &p in pts.iter().rev().skip(1) {
        while k >= lower && cross(hull[k - 2], hull[k - 1], p) <= 0.0 {
            k -= 1;
        }
        hull[k] = p;
        k += 1;
    }
    let n = k.saturating_sub(1).max(1);
    let hull = &hull[..n];
    let mut best = (f64::INFINITY, 0.0);
    for i in 0..n {
        let (p, q) = (hull[i], hull[(i + 1) % n]);
        let (dx, dy) = (q[0] - p[0], q[1] - p[1]);
        let len = (dx * dx + dy * dy).sqrt();
        if len < 1e-12 {
            continue;
        }
        let (ux, uy) = (dx / len, dy / len);
        let (mut a0, mut a1, mut b0, mut b1) = (
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::INFINITY,
            f64::NEG_INFINITY,
        );
        for h in hull {
            let s = h[0] * ux + h[1] * uy;
            let t = -h[0] * uy + h[1] * ux;
            a0 = a0.min(s);
            a1 = a1.max(s);
            b0 = b0.min(t);
            b1 = b1.max(t);
        }
        let area = (a1 - a0) * (b1 - b0);
        if area < best.0 {
            best = (area, (a1 - a0).powi(2) + (b1 - b0).powi(2));
        }
    }
    if !best.0.is_finite() {
        return (0.0, 0.0);
    }
    best
}

/// Ro_GDIoU of `a` and `b` with weights `w1` (enclosing-area term) and `w2`
/// (centre-distance term). Degenerate boxes give −(w1 + w2).
pub fn ro_gdiou(a: &BevBox, b: &BevBox, w1: f64, w2: f64) -> f64 {
    let (aa, ab) = (a.l * a.w, b.l * b.w);
    if !(aa > 0.0 && ab > 0.0) {
        return -(w1 + w2);
    }
    let inter = bev_intersection_area(a, b);
    let union = aa + ab - inter;
    let (c_area, c_diag2) = min_enclosing_rect(a, b);
    let iou = if union > 0.0 { inter / union } else { 0.0 };
    let enclose = if c_area > 0.0 {
        ((c_area - union) / c_area).max(0.0)
    } else {
        0.0
    };
    let rho2 = (a.x - b.x).powi(2) + (a.y - b.y).powi(2);
    let dist = if c_diag2 > 0.0 { rho2 / c_diag2 } else { 0.0 };
    iou - w1 * enclose - w2 * dist
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn bx(x: f64, y: f64, l: f64, w: f64, yaw: f64) -> BevBox {
        BevBox { x, y, l, w, yaw }
    }

    #[test]
    fn identical_boxes_score_one() {
        let a = bx(3.0, -2.0, 4.5, 1.8, 0.4);
        assert!((ro_gdiou(&a, &a, 1.0, 1.0) - 1.0).abs() < 1e-9);
    }

    #[test]
    fn axis_aligned_known_value() {
        // Two 2x1 boxes, centres 3 m apart along x: IoU 0, enclosing rect
        // 5 x 1 (area 5, diag² 26), union 4, rho² 9:
        // RoGDIoU = 0 - (5 - 4)/5 - 9/26.
        let a = bx(0.0, 0.0, 2.0, 1.0, 0.0);
        let b = bx(3.0, 0.0, 2.0, 1.0, 0.0);
        let want = -0.2 - 9.0 / 26.0;
        assert!((ro_gdiou(&a, &b, 1.0, 1.0) - want).abs() < 1e-9);
        // Rotating the whole scene changes nothing (minimum-area rectangle).
        let r = 0.7f64;
        let (s, c) = r.sin_cos();
        let a2 = bx(0.0, 0.0, 2.0, 1.0, r);
        let b2 = bx(3.0 * c, 3.0 * s, 2.0, 1.0, r);
        assert!((ro_gdiou(&a2, &b2, 1.0, 1.0) - want).abs() < 1e-9);
    }

    proptest! {
        #[test]
        fn bounded_and_symmetric(x in -20.0..20.0f64, y in -20.0..20.0f64, l in 0.5..8.0f64,
                                 w in 0.5..3.0f64, ya in -4.0..4.0f64, yb in -4.0..4.0f64) {
            let a = bx(0.0, 0.0, 4.0, 2.0, ya);
            let b = bx(x, y, l, w, yb);
            let g = ro_gdiou(&a, &b, 1.0, 1.0);
            let g2 = ro_gdiou(&b, &a, 1.0, 1.0);
            prop_assert!((-2.0 - 1e-9..=1.0 + 1e-9).contains(&g), "{g}");
            prop_assert!((g - g2).abs() < 1e-7, "{g} vs {g2}");
            let (area, _) = min_enclosing_rect(&a, &b);
            prop_assert!(area + 1e-9 >= 8.0f64.max(l * w));
        }
    }
}
