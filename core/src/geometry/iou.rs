//! Rotated bird's-eye-view IoU of two [`BevBox`]es by exact convex polygon
//! clipping.
//!
//! The intersection of two rectangles is computed with Sutherland–Hodgman
//! clipping of one rectangle by the four edges of the other, on stack arrays
//! (no allocation). Both rectangles are built counter-clockwise (in the
//! `(x, y)` plane, whatever its handedness), and coordinates are taken
//! relative to the first box's centre to limit cancellation far from the
//! origin. Two boxes whose circumscribed circles do not touch are rejected
//! before any clipping.
//!
//! Bad input never panics and never yields NaN: a box with a non-finite
//! field or a non-positive length or width has no area, so every IoU and
//! intersection area involving it is `0.0`.

use super::BevBox;

/// A point of the plane.
type P = [f64; 2];

/// At most 4 + 4 vertices can result from clipping a quadrilateral by four
/// half-planes; the extra room keeps rounding-induced extra points safe.
const MAX_VERTS: usize = 16;

/// Whether the box has finite fields and positive size.
#[inline]
fn is_valid(b: &BevBox) -> bool {
    b.x.is_finite()
        && b.y.is_finite()
        && b.yaw.is_finite()
        && b.l.is_finite()
        && b.w.is_finite()
        && b.l > 0.0
        && b.w > 0.0
}

/// The four corners of `b` relative to `origin`, counter-clockwise.
#[inline]
fn corners(b: &BevBox, origin: P) -> [P; 4] {
    let (s, c) = b.yaw.sin_cos();
    let cx = b.x - origin[0];
    let cy = b.y - origin[1];
    let hl = 0.5 * b.l;
    let hw = 0.5 * b.w;
    // Half-length along the heading, half-width across it.
    let (lx, ly) = (hl * c, hl * s);
    let (wx, wy) = (-hw * s, hw * c);
    [
        [cx + lx - wx, cy + ly - wy],
        [cx + lx + wx, cy + ly + wy],
        [cx - lx + wx, cy - ly + wy],
        [cx - lx - wx, cy - ly - wy],
    ]
}

/// Signed distance-like value of `p` relative to the directed edge a -> b:
/// positive on the left (inside for a counter-clockwise polygon).
#[inline]
fn side(a: P, b: P, p: P) -> f64 {
    (b[0] - a[0]) * (p[1] - a[1]) - (b[1] - a[1]) * (p[0] - a[0])
}

/// Intersection area of two valid boxes (no validity check).
fn clipped_area(a: &BevBox, b: &BevBox) -> f64 {
    let ra2 = 0.25 * (a.l * a.l + a.w * a.w);
    let rb2 = 0.25 * (b.l * b.l + b.w * b.w);
    let dx = b.x - a.x;
    let dy = b.y - a.y;
    let d2 = dx * dx + dy * dy;
    // Circumradius early-out: (ra + rb)^2 = ra2 + rb2 + 2 sqrt(ra2 rb2).
    let reach = ra2 + rb2 + 2.0 * (ra2 * rb2).sqrt();
    if d2 > reach {
        return 0.0;
    }
    let origin = [a.x, a.y];
    let subject = corners(a, origin);
    let clip = corners(b, origin);

    let mut buf_a = [[0.0f64; 2]; MAX_VERTS];
    let mut buf_b = [[0.0f64; 2]; MAX_VERTS];
    buf_a[..4].copy_from_slice(&subject);
    let mut n = 4usize;
    let (mut cur, mut next) = (&mut buf_a, &mut buf_b);

    for e in 0..4 {
        let ea = clip[e];
        let eb = clip[(e + 1) % 4];
        let mut m = 0usize;
        for i in 0..n {
            let p = cur[i];
            let q = cur[(i + 1) % n];
            let dp = side(ea, eb, p);
            let dq = side(ea, eb, q);
            let p_in = dp >= 0.0;
            let q_in = dq >= 0.0;
            if p_in {
                if m < MAX_VERTS {
                    next[m] = p;
                    m += 1;
                }
                if !q_in {
                    // Leaving: dp >= 0 > dq, so dp - dq > 0.
                    let t = dp / (dp - dq);
                    if m < MAX_VERTS {
                        next[m] = [p[0] + t * (q[0] - p[0]), p[1] + t * (q[1] - p[1])];
                        m += 1;
                    }
                }
            } else if q_in {
                // Entering: dq >= 0 > dp, so dq - dp > 0.
                let t = dp / (dp - dq);
                if m < MAX_VERTS {
                    next[m] = [p[0] + t * (q[0] - p[0]), p[1] + t * (q[1] - p[1])];
                    m += 1;
                }
            }
        }
        n = m;
        if n < 3 {
            return 0.0;
        }
        std::mem::swap(&mut cur, &mut next);
    }

    let mut twice = 0.0;
    for i in 0..n {
        let p = cur[i];
        let q = cur[(i + 1) % n];
        twice += p[0] * q[1] - q[0] * p[1];
    }
    let area = 0.5 * twice.abs();
    if area.is_finite() { area } else { 0.0 }
}

/// Area of the intersection of two rotated boxes, in squared units of the
/// inputs. `0.0` for disjoint boxes and for any invalid box (non-finite
/// field, non-positive size).
pub fn bev_intersection_area(a: &BevBox, b: &BevBox) -> f64 {
    if !is_valid(a) || !is_valid(b) {
        return 0.0;
    }
    let area = clipped_area(a, b);
    // The intersection can never exceed either box.
    area.min(a.l * a.w).min(b.l * b.w).max(0.0)
}

/// Rotated bird's-eye-view intersection over union of two boxes, in
/// `[0, 1]`. `0.0` (never NaN, never a panic) for disjoint boxes and for
/// any invalid box (non-finite field, non-positive length or width).
pub fn bev_iou(a: &BevBox, b: &BevBox) -> f64 {
    if !is_valid(a) || !is_valid(b) {
        return 0.0;
    }
    let inter = clipped_area(a, b);
    if inter <= 0.0 {
        return 0.0;
    }
    let area_a = a.l * a.w;
    let area_b = b.l * b.w;
    let inter = inter.min(area_a).min(area_b);
    let union = area_a + area_b - inter;
    let iou = inter / union;
    if iou.is_finite() {
        iou.clamp(0.0, 1.0)
    } else {
        0.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;
    use std::f64::consts::PI;

    fn bx(x: f64, y: f64, l: f64, w: f64, yaw: f64) -> BevBox {
        BevBox { x, y, l, w, yaw }
    }

    /// A slow, independent oracle: collect every corner of one box inside
    /// the other plus every edge-edge crossing, order the points by angle
    /// around their mean and take the shoelace area.
    fn hull_area(a: &BevBox, b: &BevBox) -> f64 {
        let ca = corners(a, [0.0, 0.0]);
        let cb = corners(b, [0.0, 0.0]);
        let inside =
            |poly: &[P; 4], p: P| (0..4).all(|e| side(poly[e], poly[(e + 1) % 4], p) >= -1e-12);
        let mut pts: Vec<P> = Vec::new();
        for &p in &ca {
            if inside(&cb, p) {
                pts.push(p);
            }
        }
        for &p in &cb {
            if inside(&ca, p) {
                pts.push(p);
            }
        }
        for i in 0..4 {
            let (p1, p2) = (ca[i], ca[(i + 1) % 4]);
            for j in 0..4 {
                let (q1, q2) = (cb[j], cb[(j + 1) % 4]);
                let r = [p2[0] - p1[0], p2[1] - p1[1]];
                let s = [q2[0] - q1[0], q2[1] - q1[1]];
                let den = r[0] * s[1] - r[1] * s[0];
                if den.abs() < 1e-15 {
                    continue;
                }
                let qp = [q1[0] - p1[0], q1[1] - p1[1]];
                let t = (qp[0] * s[1] - qp[1] * s[0]) / den;
                let u = (qp[0] * r[1] - qp[1] * r[0]) / den;
                if (0.0..=1.0).contains(&t) && (0.0..=1.0).contains(&u) {
                    pts.push([p1[0] + t * r[0], p1[1] + t * r[1]]);
                }
            }
        }
        if pts.len() < 3 {
            return 0.0;
        }
        let mx = pts.iter().map(|p| p[0]).sum::<f64>() / pts.len() as f64;
        let my = pts.iter().map(|p| p[1]).sum::<f64>() / pts.len() as f64;
        pts.sort_by(|p, q| {
            let ap = (p[1] - my).atan2(p[0] - mx);
            let aq = (q[1] - my).atan2(q[0] - mx);
            ap.total_cmp(&aq)
        });
        let mut twice = 0.0;
        for i in 0..pts.len() {
            let p = pts[i];
            let q = pts[(i + 1) % pts.len()];
            twice += p[0] * q[1] - q[0] * p[1];
        }
        0.5 * twice.abs()
    }

    /// Point-sampling oracle on a regular grid over the first box.
    fn grid_iou(a: &BevBox, b: &BevBox, n: usize) -> f64 {
        let inside = |bb: &BevBox, x: f64, y: f64| {
            let (s, c) = bb.yaw.sin_cos();
            let dx = x - bb.x;
            let dy = y - bb.y;
            let u = dx * c + dy * s;
            let v = -dx * s + dy * c;
            u.abs() <= 0.5 * bb.l && v.abs() <= 0.5 * bb.w
        };
        let (s, c) = a.yaw.sin_cos();
        let mut hits = 0usize;
        for i in 0..n {
            for j in 0..n {
                let u = ((i as f64 + 0.5) / n as f64 - 0.5) * a.l;
                let v = ((j as f64 + 0.5) / n as f64 - 0.5) * a.w;
                let x = a.x + u * c - v * s;
                let y = a.y + u * s + v * c;
                if inside(b, x, y) {
                    hits += 1;
                }
            }
        }
        let inter = hits as f64 / (n * n) as f64 * a.l * a.w;
        inter / (a.l * a.w + b.l * b.w - inter)
    }

    #[test]
    fn known_values() {
        let a = bx(0.0, 0.0, 4.0, 2.0, 0.0);
        assert_eq!(bev_iou(&a, &a), 1.0);
        assert_eq!(bev_iou(&a, &bx(0.0, 0.0, 2.0, 2.0, 0.0)), 0.5);
        // Shift by 1 along the length: overlap 3 x 2 = 6, union 10.
        assert!((bev_iou(&a, &bx(1.0, 0.0, 4.0, 2.0, 0.0)) - 0.6).abs() < 1e-15);
        // Square rotated 90 degrees onto itself.
        let sq = bx(3.0, -2.0, 2.0, 2.0, 0.3);
        let sq90 = bx(3.0, -2.0, 2.0, 2.0, 0.3 + PI / 2.0);
        assert!((bev_iou(&sq, &sq90) - 1.0).abs() < 1e-12);
        // A 4 x 2 box and the same box turned 90 degrees: a 2 x 2 overlap.
        let turned = bx(0.0, 0.0, 4.0, 2.0, PI / 2.0);
        assert!((bev_iou(&a, &turned) - 4.0 / 12.0).abs() < 1e-12);
        assert!((bev_intersection_area(&a, &turned) - 4.0).abs() < 1e-12);
        assert_eq!(bev_iou(&a, &bx(100.0, 0.0, 4.0, 2.0, 0.0)), 0.0);
        // Touching edges only: zero area.
        assert_eq!(bev_iou(&a, &bx(4.0, 0.0, 4.0, 2.0, 0.0)), 0.0);
    }

    #[test]
    fn bad_input_is_zero_not_nan() {
        let a = bx(0.0, 0.0, 4.0, 2.0, 0.0);
        for b in [
            bx(f64::NAN, 0.0, 4.0, 2.0, 0.0),
            bx(0.0, f64::INFINITY, 4.0, 2.0, 0.0),
            bx(0.0, 0.0, f64::NAN, 2.0, 0.0),
            bx(0.0, 0.0, 4.0, -2.0, 0.0),
            bx(0.0, 0.0, 0.0, 2.0, 0.0),
            bx(0.0, 0.0, 4.0, 2.0, f64::NAN),
            bx(0.0, 0.0, 4.0, 2.0, f64::NEG_INFINITY),
        ] {
            assert_eq!(bev_iou(&a, &b), 0.0, "{b:?}");
            assert_eq!(bev_iou(&b, &a), 0.0, "{b:?}");
            assert_eq!(bev_intersection_area(&a, &b), 0.0, "{b:?}");
        }
        // Huge but finite sizes must not produce NaN.
        let h = bx(0.0, 0.0, 1e300, 1e300, 0.1);
        let v = bev_iou(&h, &h);
        assert!(!v.is_nan() && (0.0..=1.0).contains(&v));
        let tiny = bx(0.0, 0.0, 1e-300, 1e-300, 0.1);
        let v = bev_iou(&tiny, &tiny);
        assert!(!v.is_nan() && (0.0..=1.0).contains(&v));
    }

    fn arb_box() -> impl Strategy<Value = BevBox> {
        (
            -6.0..6.0f64,
            -6.0..6.0f64,
            0.1..8.0f64,
            0.1..8.0f64,
            -PI..PI,
        )
            .prop_map(|(x, y, l, w, yaw)| bx(x, y, l, w, yaw))
    }

    proptest! {
        #[test]
        fn symmetric_and_bounded(a in arb_box(), b in arb_box()) {
            let ab = bev_iou(&a, &b);
            let ba = bev_iou(&b, &a);
            prop_assert!((0.0..=1.0).contains(&ab));
            prop_assert!((ab - ba).abs() < 1e-9, "{ab} vs {ba}");
        }

        #[test]
        fn identical_is_one(a in arb_box()) {
            prop_assert!((bev_iou(&a, &a) - 1.0).abs() < 1e-12);
        }

        #[test]
        fn far_apart_is_zero(a in arb_box(), b in arb_box(), ang in -PI..PI) {
            // Centres within 12 sqrt 2 ~ 17 of each other and circumradii at
            // most 4 sqrt 2 ~ 5.7: a 40 shift always separates them.
            let shift = 40.0;
            let far = BevBox { x: b.x + shift * ang.cos(), y: b.y + shift * ang.sin(), ..b };
            prop_assert_eq!(bev_iou(&a, &far), 0.0);
        }

        #[test]
        fn rigid_motion_invariant(a in arb_box(), b in arb_box(), th in -PI..PI, tx in -100.0..100.0f64, ty in -100.0..100.0f64) {
            let (s, c) = th.sin_cos();
            let mv = |q: &BevBox| BevBox { x: c * q.x - s * q.y + tx, y: s * q.x + c * q.y + ty, yaw: q.yaw + th, ..*q };
            let before = bev_iou(&a, &b);
            let after = bev_iou(&mv(&a), &mv(&b));
            prop_assert!((before - after).abs() < 1e-9, "{before} vs {after}");
        }

        #[test]
        fn agrees_with_hull_oracle(a in arb_box(), b in arb_box()) {
            let fast = bev_intersection_area(&a, &b);
            let slow = hull_area(&a, &b);
            prop_assert!((fast - slow).abs() < 1e-9 * (1.0 + slow), "{fast} vs {slow}");
        }
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(64))]
        #[test]
        fn agrees_with_grid_sampling(a in arb_box(), b in arb_box()) {
            let fast = bev_iou(&a, &b);
            let slow = grid_iou(&a, &b, 300);
            prop_assert!((fast - slow).abs() < 0.02, "{fast} vs {slow}");
        }
    }
}
