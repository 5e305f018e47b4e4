//! Smooth analytic trajectories.
//!
//! Every moving thing (ego and traffic) follows a [`Path`] (a chain of
//! straight and circular pieces in the ENU ground plane) with a longitudinal
//! arc-length profile `s(t)` and a lateral offset profile `d(t)` (positive to
//! the left of the path direction). Both profiles are built from
//! [`SmoothProfile`]s: between knots the rate changes by the quintic
//! smoothstep `S(τ) = 10τ³ − 15τ⁴ + 6τ⁵`, so acceleration (and, for `d`,
//! lateral acceleration) is continuous and zero at every knot: no jumps in
//! acceleration anywhere, and the pose at any time is a closed form.

use nalgebra::Vector2;

/// Quintic smoothstep S(τ) on [0, 1].
#[inline]
pub fn smoothstep5(tau: f64) -> f64 {
    let t = tau.clamp(0.0, 1.0);
    t * t * t * (10.0 + t * (-15.0 + 6.0 * t))
}

/// ∫₀^τ S(x) dx.
#[inline]
fn smoothstep5_integral(tau: f64) -> f64 {
    let t = tau.clamp(0.0, 1.0);
    let t4 = t * t * t * t;
    t4 * (2.5 + t * (-3.0 + t))
}

/// A scalar rate profile: value `v(t)` moves between knot values with a
/// quintic smoothstep over each transition, and holds before the first and
/// after the last knot. `integral(t)` is ∫ v from `t0` (closed form).
#[derive(Debug, Clone)]
pub struct SmoothProfile {
    /// Transitions: (start time s, duration s, from, to), sorted, non-overlapping.
    transitions: Vec<(f64, f64, f64, f64)>,
    initial: f64,
    t0: f64,
    /// ∫ v from t0 to the start of transition i.
    cumulative: Vec<f64>,
}

impl SmoothProfile {
    /// Constant value `v` for all time; integral measured from `t0`.
    pub fn constant(v: f64, t0: f64) -> Self {
        SmoothProfile {
            transitions: Vec::new(),
            initial: v,
            t0,
            cumulative: Vec::new(),
        }
    }

    /// Start at `initial`, then for each `(start_s, duration_s, target)` move
    /// smoothly to `target`. Transitions must be sorted and not overlap (a
    /// transition starting before the previous one ends is pushed back).
    pub fn new(initial: f64, t0: f64, steps: &[(f64, f64, f64)]) -> Self {
        let mut transitions = Vec::with_capacity(steps.len());
        let mut from = initial;
        let mut earliest = t0;
        for &(start, dur, to) in steps {
            let start = start.max(earliest);
            let dur = dur.max(1e-3);
            transitions.push((start, dur, from, to));
            from = to;
            earliest = start + dur;
        }
        let mut cumulative = Vec::with_capacity(transitions.len());
        let mut acc = 0.0;
        let mut t_prev = t0;
        let mut v_prev = initial;
        for &(start, dur, a, b) in &transitions {
            acc += v_prev * (start - t_prev);
            cumulative.push(acc);
            acc += a * dur + (b - a) * dur * smoothstep5_integral(1.0);
            t_prev = start + dur;
            v_prev = b;
        }
        SmoothProfile {
            transitions,
            initial,
            t0,
            cumulative,
        }
    }

    /// Whether the value is 0 at all times.
    pub fn is_always_zero(&self) -> bool {
        self.initial == 0.0 && self.transitions.iter().all(|t| t.3 == 0.0)
    }

    /// Index of the last transition starting at or before `t`.
    fn find(&self, t: f64) -> Option<usize> {
        let i = self.transitions.partition_point(|tr| tr.0 <= t);
        i.checked_sub(1)
    }

    /// v(t).
    pub fn value(&self, t: f64) -> f64 {
        match self.find(t) {
            None => self.initial,
            Some(i) => {
                let (start, dur, a, b) = self.transitions[i];
                a + (b - a) * smoothstep5((t - start) / dur)
            }
        }
    }

    /// ∫_{t0}^{t} v dt (negative for t < t0).
    pub fn integral(&self, t: f64) -> f64 {
        match self.find(t) {
            None => self.initial * (t - self.t0),
            Some(i) => {
                let (start, dur, a, b) = self.transitions[i];
                let tau = (t - start) / dur;
                if tau <= 1.0 {
                    self.cumulative[i] + a * (t - start) + (b - a) * dur * smoothstep5_integral(tau)
                } else {
                    self.cumulative[i] + a * dur + (b - a) * dur * 0.5 + b * (t - start - dur)
                }
            }
        }
    }
}

/// The curvature law of one path piece (curvature in 1/m, positive turns
/// left). Curvature is continuous across pieces when the pieces are chained
/// sensibly (a [`Curve::Blend`] between a straight and an arc, a
/// [`Curve::Turn`] between straights), so lateral acceleration has no steps.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Curve {
    /// Constant curvature (0 for a straight) over `length_m`.
    Arc { length_m: f64, curvature_inv_m: f64 },
    /// Curvature moving from `from` to `to` with the quintic smoothstep.
    Blend {
        length_m: f64,
        from_inv_m: f64,
        to_inv_m: f64,
    },
    /// A turn by `angle_rad` with curvature `κmax·sin²(π x/L)` (zero at both
    /// ends), as a vehicle turning at an intersection.
    Turn { length_m: f64, angle_rad: f64 },
}

impl Curve {
    /// A straight piece.
    pub fn straight(length_m: f64) -> Self {
        Curve::Arc {
            length_m,
            curvature_inv_m: 0.0,
        }
    }

    fn length(&self) -> f64 {
        match *self {
            Curve::Arc { length_m, .. }
            | Curve::Blend { length_m, .. }
            | Curve::Turn { length_m, .. } => length_m,
        }
    }

    /// (curvature, heading change) at local arc length x (closed forms).
    fn at(&self, x: f64) -> (f64, f64) {
        match *self {
            Curve::Arc {
                curvature_inv_m, ..
            } => (curvature_inv_m, curvature_inv_m * x),
            Curve::Blend {
                length_m,
                from_inv_m,
                to_inv_m,
            } => {
                let tau = x / length_m;
                (
                    from_inv_m + (to_inv_m - from_inv_m) * smoothstep5(tau),
                    from_inv_m * x + (to_inv_m - from_inv_m) * length_m * smoothstep5_integral(tau),
                )
            }
            Curve::Turn {
                length_m,
                angle_rad,
            } => {
                let k_max = 2.0 * angle_rad / length_m;
                let w = std::f64::consts::PI * x / length_m;
                (
                    k_max * w.sin().powi(2),
                    k_max * (0.5 * x - length_m / (4.0 * std::f64::consts::PI) * (2.0 * w).sin()),
                )
            }
        }
    }
}

/// Spacing of the stored centre-line positions, m.
const PATH_DS_M: f64 = 0.5;

/// A chain of [`Curve`] pieces, parameterised by arc length `s` from the
/// start. Heading and curvature are closed forms; positions are the exact
/// integral of the heading (3-point Gauss–Legendre per 0.5 m cell, error
/// ~1e-12 m). Beyond either end the path continues straight.
#[derive(Debug, Clone)]
pub struct Path {
    pieces: Vec<Curve>,
    /// Arc length and heading at the start of each piece.
    s_start: Vec<f64>,
    h_start: Vec<f64>,
    /// Positions every [`PATH_DS_M`] from s = 0.
    samples: Vec<Vector2<f64>>,
    length: f64,
}

const GAUSS3: [(f64, f64); 3] = [
    (-0.774_596_669_241_483_4, 5.0 / 9.0),
    (0.0, 8.0 / 9.0),
    (0.774_596_669_241_483_4, 5.0 / 9.0),
];

impl Path {
    /// A path starting at `start_xy_m` with `heading0_rad` (counter-clockwise
    /// from east) made of `pieces`.
    pub fn new(start_xy_m: Vector2<f64>, heading0_rad: f64, pieces: &[Curve]) -> Self {
        let mut s_start = Vec::with_capacity(pieces.len());
        let mut h_start = Vec::with_capacity(pieces.len());
        let (mut s, mut h) = (0.0, heading0_rad);
        for p in pieces {
            s_start.push(s);
            h_start.push(h);
            h += p.at(p.length()).1;
            s += p.length();
        }
        let mut path = Path {
            pieces: pieces.to_vec(),
            s_start,
            h_start,
            samples: vec![start_xy_m],
            length: s,
        };
        let n = (s / PATH_DS_M).ceil() as usize + 1;
        let mut p = start_xy_m;
        for k in 0..n {
            p += path.integrate(k as f64 * PATH_DS_M, PATH_DS_M);
            path.samples.push(p);
        }
        path
    }

    /// A straight line.
    pub fn straight(start_xy_m: Vector2<f64>, heading_rad: f64, length_m: f64) -> Self {
        Path::new(start_xy_m, heading_rad, &[Curve::straight(length_m)])
    }

    /// ∫ (cos h, sin h) ds over [s0, s0 + len] (len ≤ one cell).
    fn integrate(&self, s0: f64, len: f64) -> Vector2<f64> {
        let mut acc = Vector2::zeros();
        for (x, w) in GAUSS3 {
            let (_, h) = self.curvature_heading(s0 + 0.5 * len * (1.0 + x));
            acc += w * Vector2::new(h.cos(), h.sin());
        }
        acc * (0.5 * len)
    }

    /// Total length, m.
    pub fn length_m(&self) -> f64 {
        self.length
    }

    /// (curvature, heading) at arc length s (straight beyond the ends).
    fn curvature_heading(&self, s: f64) -> (f64, f64) {
        if s <= 0.0 {
            return (0.0, self.h_start.first().copied().unwrap_or(0.0));
        }
        if s >= self.length {
            let i = self.pieces.len() - 1;
            let p = &self.pieces[i];
            return (0.0, self.h_start[i] + p.at(p.length()).1);
        }
        let i = self.s_start.partition_point(|&a| a <= s).saturating_sub(1);
        let (k, dh) = self.pieces[i].at(s - self.s_start[i]);
        (k, self.h_start[i] + dh)
    }

    /// Centre-line point, heading and curvature at arc length `s`.
    pub fn frame_at(&self, s: f64) -> (Vector2<f64>, f64, f64) {
        let (k, h) = self.curvature_heading(s);
        let p = if s <= 0.0 {
            self.samples[0] + s * Vector2::new(h.cos(), h.sin())
        } else if s >= self.length {
            let (_, h_end) = self.curvature_heading(self.length);
            let idx = (self.length / PATH_DS_M).floor() as usize;
            let base = self.samples[idx]
                + self.integrate(idx as f64 * PATH_DS_M, self.length - idx as f64 * PATH_DS_M);
            base + (s - self.length) * Vector2::new(h_end.cos(), h_end.sin())
        } else {
            let idx = ((s / PATH_DS_M).floor() as usize).min(self.samples.len() - 1);
            let s0 = idx as f64 * PATH_DS_M;
            self.samples[idx] + self.integrate(s0, s - s0)
        };
        (p, h, k)
    }

    /// Point at arc length `s` and lateral offset `d` (left positive).
    pub fn point(&self, s: f64, d: f64) -> Vector2<f64> {
        let (p, h, _) = self.frame_at(s);
        p + d * Vector2::new(-h.sin(), h.cos())
    }
}

/// A planar rigid-body state in ENU: position of the reference point,
/// heading (counter-clockwise from east), velocity and yaw rate.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlanarState {
    pub xy_m: Vector2<f64>,
    pub yaw_rad: f64,
    pub v_xy_mps: Vector2<f64>,
    pub yaw_rate_radps: f64,
}

/// A trajectory: path + longitudinal speed profile + lateral offset profile.
/// `reverse` drives the path backwards (opposite carriageway): `s` then
/// decreases with the speed and the heading is turned by π.
#[derive(Debug, Clone)]
pub struct Trajectory {
    pub path: std::sync::Arc<Path>,
    /// Arc length at the profile's reference time, m.
    pub s0_m: f64,
    /// Speed along the path, m/s (>= 0).
    pub speed: SmoothProfile,
    /// Lateral offset, m (left of the path direction positive).
    pub lateral: SmoothProfile,
    pub reverse: bool,
}

impl Trajectory {
    /// (s, ds/dt, d, dd/dt) at time `t_s`.
    fn sd(&self, t_s: f64) -> (f64, f64, f64, f64) {
        let dir = if self.reverse { -1.0 } else { 1.0 };
        let s = self.s0_m + dir * self.speed.integral(t_s);
        let sdot = dir * self.speed.value(t_s);
        let d = self.lateral.value(t_s);
        let h = 1e-3;
        let ddot = (self.lateral.value(t_s + h) - self.lateral.value(t_s - h)) / (2.0 * h);
        (s, sdot, d, ddot)
    }

    /// Position and heading (analytic).
    pub fn pose(&self, t_s: f64) -> (Vector2<f64>, f64) {
        let (s, sdot, d, ddot) = self.sd(t_s);
        let (p, h, k) = self.path.frame_at(s);
        let xy = p + d * Vector2::new(-h.sin(), h.cos());
        // Heading of the velocity relative to the path tangent; when standing
        // still (no lateral motion then) the vehicle points along the path.
        let along = sdot * (1.0 - k * d);
        let base = if self.reverse {
            h + std::f64::consts::PI
        } else {
            h
        };
        let speed_along = along.abs();
        let lat = if self.reverse { -ddot } else { ddot };
        let slip = if speed_along > 0.05 {
            lat.atan2(speed_along)
        } else {
            0.0
        };
        (xy, wrap_pi(base + slip))
    }

    /// Full planar state; velocity and yaw rate by central differences of
    /// the analytic pose (h = 1 ms, error ~1e-6 relative).
    pub fn state(&self, t_s: f64) -> PlanarState {
        let h = 1e-3;
        let (p, yaw) = self.pose(t_s);
        let (pa, ya) = self.pose(t_s - h);
        let (pb, yb) = self.pose(t_s + h);
        PlanarState {
            xy_m: p,
            yaw_rad: yaw,
            v_xy_mps: (pb - pa) / (2.0 * h),
            yaw_rate_radps: wrap_pi(yb - ya) / (2.0 * h),
        }
    }
}

/// Wraps an angle to (−π, π].
pub fn wrap_pi(a: f64) -> f64 {
    let two_pi = std::f64::consts::TAU;
    let mut x = a % two_pi;
    if x <= -std::f64::consts::PI {
        x += two_pi;
    } else if x > std::f64::consts::PI {
        x -= two_pi;
    }
    x
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::Arc;

    #[test]
    fn profile_integral_matches_numeric() {
        let p = SmoothProfile::new(10.0, 0.0, &[(2.0, 3.0, 0.0), (8.0, 4.0, 12.0)]);
        let mut acc = 0.0;
        let dt = 1e-4;
        for i in 0..150_000 {
            acc += p.value((i as f64 + 0.5) * dt) * dt;
        }
        assert!(
            (acc - p.integral(15.0)).abs() < 1e-3,
            "{acc} vs {}",
            p.integral(15.0)
        );
        assert_eq!(p.value(6.0), 0.0);
        assert!((p.value(20.0) - 12.0).abs() < 1e-12);
    }

    #[test]
    fn arc_path_is_continuous_and_heading_follows_curvature() {
        let path = Path::new(
            Vector2::new(5.0, -3.0),
            0.3,
            &[
                Curve::straight(100.0),
                Curve::Arc {
                    length_m: 200.0,
                    curvature_inv_m: 1.0 / 500.0,
                },
                Curve::straight(100.0),
            ],
        );
        for i in 0..400 {
            let s = i as f64;
            let a = path.point(s, 0.0);
            let b = path.point(s + 0.01, 0.0);
            assert!(((b - a).norm() - 0.01).abs() < 1e-6);
        }
        let (_, h, _) = path.frame_at(300.0);
        assert!((h - (0.3 + 200.0 / 500.0)).abs() < 1e-9);
    }

    #[test]
    fn arc_positions_match_the_closed_form_circle() {
        let r = 40.0;
        let path = Path::new(
            Vector2::zeros(),
            0.0,
            &[Curve::Arc {
                length_m: 100.0,
                curvature_inv_m: 1.0 / r,
            }],
        );
        for s in [0.3, 17.7, 63.1, 99.9] {
            let p = path.point(s, 0.0);
            let exact = Vector2::new(r * (s / r).sin(), r * (1.0 - (s / r).cos()));
            assert!((p - exact).norm() < 1e-9, "{p} vs {exact}");
        }
    }

    #[test]
    fn turn_has_continuous_curvature_and_turns_by_its_angle() {
        let path = Path::new(
            Vector2::zeros(),
            0.0,
            &[
                Curve::straight(10.0),
                Curve::Turn {
                    length_m: 18.0,
                    angle_rad: -std::f64::consts::FRAC_PI_2,
                },
                Curve::straight(10.0),
            ],
        );
        let (_, h, k) = path.frame_at(38.0);
        assert!((h + std::f64::consts::FRAC_PI_2).abs() < 1e-12 && k == 0.0);
        let mut prev = 0.0;
        for i in 0..=400 {
            let (_, _, k) = path.frame_at(i as f64 * 0.1);
            assert!(
                (k - prev).abs() < 0.01,
                "curvature jump at {}",
                i as f64 * 0.1
            );
            prev = k;
        }
    }

    #[test]
    fn trajectory_velocity_matches_speed() {
        let path = Arc::new(Path::new(
            Vector2::zeros(),
            1.0,
            &[Curve::Arc {
                length_m: 1000.0,
                curvature_inv_m: 1.0 / 300.0,
            }],
        ));
        let tr = Trajectory {
            path,
            s0_m: 10.0,
            speed: SmoothProfile::constant(20.0, 0.0),
            lateral: SmoothProfile::constant(-2.0, 0.0),
            reverse: false,
        };
        let st = tr.state(3.0);
        // On an arc with offset d the speed over ground is v (1 - k d).
        assert!((st.v_xy_mps.norm() - 20.0 * (1.0 + 2.0 / 300.0)).abs() < 1e-4);
        assert!((st.yaw_rate_radps - 20.0 / 300.0).abs() < 1e-5);
        let tr_rev = Trajectory {
            reverse: true,
            ..tr.clone()
        };
        let st2 = tr_rev.state(3.0);
        assert!(
            st2.v_xy_mps
                .dot(&Vector2::new(st2.yaw_rad.cos(), st2.yaw_rad.sin()))
                > 19.0
        );
    }
}
