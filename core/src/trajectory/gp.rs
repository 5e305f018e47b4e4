//! The WNOA (constant-velocity) Gaussian-process trajectory on SE(3)
//! (docs/design/trajectory-gp.md §3–6, STEAM conventions): knot states, the prior
//! factor with its Jacobians, and queries at any time.
//!
//! State of knot k: `T_k = T_{v,enu}` (maps ENU points into the vehicle
//! box frame: x along the box length, y left, z up, origin at the box
//! centre) and `ϖ_k = −[v_body; ω_body] ∈ ℝ⁶` (STEAM sign, translation
//! first), so `Ṫ_k = ϖ_k^ T_k`. Times are seconds relative to the
//! trajectory's first knot, computed from integer µs.

#![allow(non_snake_case)]

use nalgebra::{Isometry3, Matrix6, SMatrix, Vector3, Vector6};

use crate::lie;
use crate::{Error, Result};

/// One knot: time, pose `T_{v,enu}` and STEAM body velocity `ϖ`.
#[derive(Debug, Clone, PartialEq)]
pub struct Knot {
    pub t_us: i64,
    /// ENU → vehicle box frame.
    pub T_v_enu: Isometry3<f64>,
    /// `−[v_body; ω_body]` (m/s, rad/s, vehicle axes).
    pub varpi: Vector6<f64>,
}

/// Process covariance `Q(Δt)` of the WNOA prior for `Q_c = diag(qc)`.
pub fn q_matrix(dt_s: f64, qc: &[f64; 6]) -> SMatrix<f64, 12, 12> {
    let mut q = SMatrix::<f64, 12, 12>::zeros();
    for i in 0..6 {
        q[(i, i)] = dt_s.powi(3) / 3.0 * qc[i];
        q[(i, i + 6)] = dt_s.powi(2) / 2.0 * qc[i];
        q[(i + 6, i)] = dt_s.powi(2) / 2.0 * qc[i];
        q[(i + 6, i + 6)] = dt_s * qc[i];
    }
    q
}

/// `Q(Δt)⁻¹` in closed form (`getQinv`).
pub fn q_inverse(dt_s: f64, qc: &[f64; 6]) -> SMatrix<f64, 12, 12> {
    let mut q = SMatrix::<f64, 12, 12>::zeros();
    for i in 0..6 {
        let w = 1.0 / qc[i];
        q[(i, i)] = 12.0 / dt_s.powi(3) * w;
        q[(i, i + 6)] = -6.0 / dt_s.powi(2) * w;
        q[(i + 6, i)] = -6.0 / dt_s.powi(2) * w;
        q[(i + 6, i + 6)] = 4.0 / dt_s * w;
    }
    q
}

/// Prior error `e = [ξ₂₁ − Δt ϖ₁; 𝒥(ξ₂₁)⁻¹ ϖ₂ − ϖ₁]` between consecutive
/// knots and its Jacobians w.r.t. `(δT₁, δϖ₁)` and `(δT₂, δϖ₂)` (left
/// pose perturbations), docs/design/trajectory-gp.md §5.
pub fn prior_error(
    k1: &Knot,
    k2: &Knot,
) -> (
    SMatrix<f64, 12, 1>,
    SMatrix<f64, 12, 12>,
    SMatrix<f64, 12, 12>,
) {
    let dt = (k2.t_us - k1.t_us) as f64 * 1e-6;
    let t21 = k2.T_v_enu * k1.T_v_enu.inverse();
    let xi21 = lie::log(&t21);
    let jinv = lie::left_jacobian_inv(&xi21);
    let mut e = SMatrix::<f64, 12, 1>::zeros();
    e.fixed_rows_mut::<6>(0).copy_from(&(xi21 - k1.varpi * dt));
    e.fixed_rows_mut::<6>(6)
        .copy_from(&(jinv * k2.varpi - k1.varpi));
    let ad = lie::adjoint(&t21);
    let w2 = lie::curly_hat(&k2.varpi) * 0.5;
    let mut f = SMatrix::<f64, 12, 12>::zeros();
    f.fixed_view_mut::<6, 6>(0, 0).copy_from(&(-(jinv * ad)));
    f.fixed_view_mut::<6, 6>(0, 6)
        .copy_from(&(-Matrix6::identity() * dt));
    f.fixed_view_mut::<6, 6>(6, 0)
        .copy_from(&(-(w2 * jinv * ad)));
    f.fixed_view_mut::<6, 6>(6, 6)
        .copy_from(&(-Matrix6::identity()));
    let mut g = SMatrix::<f64, 12, 12>::zeros();
    g.fixed_view_mut::<6, 6>(0, 0).copy_from(&jinv);
    g.fixed_view_mut::<6, 6>(6, 0).copy_from(&(w2 * jinv));
    g.fixed_view_mut::<6, 6>(6, 6).copy_from(&jinv);
    (e, f, g)
}

/// GP interpolation between two knots at `t_us` (`k1.t_us < t_us < k2.t_us`),
/// docs/design/trajectory-gp.md §6.1: returns `(T(t), ϖ(t))`.
pub fn interpolate(k1: &Knot, k2: &Knot, t_us: i64) -> (Isometry3<f64>, Vector6<f64>) {
    let big_t = (k2.t_us - k1.t_us) as f64 * 1e-6;
    let tau = (t_us - k1.t_us) as f64 * 1e-6;
    let r = tau / big_t;
    let psi11 = 3.0 * r * r - 2.0 * r * r * r;
    let psi12 = tau * (r * r - r);
    let psi21 = 6.0 * (r - r * r) / big_t;
    let psi22 = 3.0 * r * r - 2.0 * r;
    let lam12 = tau - big_t * psi11 - psi12;
    let lam22 = 1.0 - big_t * psi21 - psi22;
    let xi21 = lie::log(&(k2.T_v_enu * k1.T_v_enu.inverse()));
    let jw2 = lie::left_jacobian_inv(&xi21) * k2.varpi;
    let xi_t1 = k1.varpi * lam12 + xi21 * psi11 + jw2 * psi12;
    let xi_dot = k1.varpi * lam22 + xi21 * psi21 + jw2 * psi22;
    let pose = lie::exp(&xi_t1) * k1.T_v_enu;
    let varpi = lie::left_jacobian(&xi_t1) * xi_dot;
    (pose, varpi)
}

/// Constant-velocity extrapolation from a knot: `T(t) = exp(((t − t_k) ϖ_k)^) T_k`.
pub fn extrapolate(k: &Knot, t_us: i64) -> Isometry3<f64> {
    let dt = (t_us - k.t_us) as f64 * 1e-6;
    lie::exp(&(k.varpi * dt)) * k.T_v_enu
}

/// A box state read from a trajectory, in ENU.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BoxState {
    pub t_us: i64,
    /// Box frame → ENU (x along the length axis, z up).
    pub T_enu_box: Isometry3<f64>,
    /// Velocity of the box centre over ground, ENU axes, m/s.
    pub velocity_enu_mps: Vector3<f64>,
    /// Angular velocity, box axes, rad/s.
    pub omega_box_radps: Vector3<f64>,
}

impl BoxState {
    fn from_state(t_us: i64, T_v_enu: &Isometry3<f64>, varpi: &Vector6<f64>) -> Self {
        let T_enu_box = T_v_enu.inverse();
        BoxState {
            t_us,
            T_enu_box,
            velocity_enu_mps: T_enu_box.rotation * (-lie::rho(varpi)),
            omega_box_radps: -lie::phi(varpi),
        }
    }

    /// Box centre in ENU, m.
    pub fn centre_enu(&self) -> Vector3<f64> {
        self.T_enu_box.translation.vector
    }

    /// ENU yaw of the length axis, counter-clockwise from east, rad in (−π, π].
    pub fn yaw_enu_rad(&self) -> f64 {
        let a = self.T_enu_box.rotation * Vector3::x();
        a.y.atan2(a.x)
    }
}

/// A fitted trajectory: knots sorted by strictly increasing time.
#[derive(Debug, Clone, PartialEq)]
pub struct Trajectory {
    pub knots: Vec<Knot>,
    /// How far (µs) queries may go beyond the first and last knot.
    pub max_extrapolation_us: i64,
}

impl Trajectory {
    /// First and last knot time, µs.
    pub fn span_us(&self) -> (i64, i64) {
        (self.knots[0].t_us, self.knots[self.knots.len() - 1].t_us)
    }

    /// Whether `t_us` is within the span extended by `max_extrapolation_us`.
    pub fn covers(&self, t_us: i64) -> bool {
        let (a, b) = self.span_us();
        t_us >= a - self.max_extrapolation_us && t_us <= b + self.max_extrapolation_us
    }

    /// `(T_{v,enu}(t), ϖ(t))` at any time, without the extrapolation limit:
    /// interpolation inside, the knot state at a knot, constant velocity outside.
    pub fn state_unbounded(&self, t_us: i64) -> (Isometry3<f64>, Vector6<f64>) {
        let n = self.knots.len();
        match self.knots.binary_search_by_key(&t_us, |k| k.t_us) {
            Ok(i) => (self.knots[i].T_v_enu, self.knots[i].varpi),
            Err(0) => (extrapolate(&self.knots[0], t_us), self.knots[0].varpi),
            Err(i) if i == n => (
                extrapolate(&self.knots[n - 1], t_us),
                self.knots[n - 1].varpi,
            ),
            Err(i) => interpolate(&self.knots[i - 1], &self.knots[i], t_us),
        }
    }

    /// The box state at `t_us`; `Err(Invalid { field: "t_us" })` beyond the
    /// allowed extrapolation.
    pub fn box_at(&self, t_us: i64) -> Result<BoxState> {
        if !self.covers(t_us) {
            let (a, b) = self.span_us();
            return Err(Error::invalid(
                "t_us",
                format!(
                    "{t_us} us is outside the trajectory span [{a}, {b}] us extended by {} us",
                    self.max_extrapolation_us
                ),
            ));
        }
        Ok(self.box_at_unbounded(t_us))
    }

    /// [`Self::box_at`] without the extrapolation limit.
    pub fn box_at_unbounded(&self, t_us: i64) -> BoxState {
        let (T, w) = self.state_unbounded(t_us);
        BoxState::from_state(t_us, &T, &w)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn knot(t_us: i64, xi: [f64; 6], w: [f64; 6]) -> Knot {
        Knot {
            t_us,
            T_v_enu: lie::exp(&Vector6::from_column_slice(&xi)),
            varpi: Vector6::from_column_slice(&w),
        }
    }

    fn perturb(k: &Knot, d: &SMatrix<f64, 12, 1>) -> Knot {
        Knot {
            t_us: k.t_us,
            T_v_enu: lie::exp(&d.fixed_rows::<6>(0).into_owned()) * k.T_v_enu,
            varpi: k.varpi + d.fixed_rows::<6>(6),
        }
    }

    #[test]
    fn q_inverse_is_inverse() {
        let qc = [1.0, 0.1, 0.01, 0.001, 0.002, 0.05];
        for dt in [0.1, 1.0, 2.39] {
            let p = q_matrix(dt, &qc) * q_inverse(dt, &qc);
            assert!((p - SMatrix::<f64, 12, 12>::identity()).abs().max() < 1e-9);
        }
    }

    #[test]
    fn constant_velocity_is_free_and_interpolation_is_exact() {
        // A knot pair generated by the constant-velocity model has zero prior
        // error, and interpolation reproduces the motion exactly.
        let k1 = knot(
            0,
            [3.0, -1.0, 0.2, 0.01, -0.02, 0.4],
            [-25.0, 0.3, 0.0, 0.0, 0.0, -0.2],
        );
        let k2 = Knot {
            t_us: 400_000,
            T_v_enu: extrapolate(&k1, 400_000),
            varpi: k1.varpi,
        };
        let (e, _, _) = prior_error(&k1, &k2);
        assert!(e.norm() < 1e-10, "{e}");
        for t in [1, 100_000, 250_000, 399_999] {
            let (p, w) = interpolate(&k1, &k2, t);
            let truth = extrapolate(&k1, t);
            assert!((p.to_homogeneous() - truth.to_homogeneous()).norm() < 1e-9);
            assert!((w - k1.varpi).norm() < 1e-9);
        }
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(200))]

        /// The prior Jacobians against central finite differences. The
        /// velocity rows use the first-order identity 𝒥(ξ)⁻¹ϖ ≈ ϖ + ½ϖ^⋏ξ
        /// (STEAM), so they are checked to a tolerance proportional to |ξ₂₁||ϖ₂|;
        /// the pose rows exactly.
        #[test]
        fn prior_jacobians_match_finite_differences(
            xi in prop::array::uniform6(-0.5..0.5f64),
            w1 in prop::array::uniform6(-2.0..2.0f64),
            w2 in prop::array::uniform6(-2.0..2.0f64),
            dxi in prop::array::uniform6(-0.3..0.3f64),
        ) {
            let k1 = knot(0, xi, w1);
            let mut x2 = xi;
            for i in 0..6 { x2[i] += dxi[i]; }
            let k2 = knot(150_000, x2, w2);
            let (_, f, g) = prior_error(&k1, &k2);
            let xi21 = lie::log(&(k2.T_v_enu * k1.T_v_enu.inverse()));
            let tol_v = 1e-5 + 0.5 * xi21.norm() * k2.varpi.norm();
            let h = 1e-6;
            for i in 0..12 {
                let mut d = SMatrix::<f64, 12, 1>::zeros();
                d[i] = h;
                let (ep, _, _) = prior_error(&perturb(&k1, &d), &k2);
                let (em, _, _) = prior_error(&perturb(&k1, &(-d)), &k2);
                let num1 = (ep - em) / (2.0 * h);
                let (ep, _, _) = prior_error(&k1, &perturb(&k2, &d));
                let (em, _, _) = prior_error(&k1, &perturb(&k2, &(-d)));
                let num2 = (ep - em) / (2.0 * h);
                for r in 0..6 {
                    prop_assert!((num1[r] - f[(r, i)]).abs() < 1e-5, "F[{r},{i}] {} vs {}", num1[r], f[(r, i)]);
                    prop_assert!((num2[r] - g[(r, i)]).abs() < 1e-5, "E[{r},{i}] {} vs {}", num2[r], g[(r, i)]);
                }
                for r in 6..12 {
                    prop_assert!((num1[r] - f[(r, i)]).abs() < tol_v, "F[{r},{i}] {} vs {}", num1[r], f[(r, i)]);
                    prop_assert!((num2[r] - g[(r, i)]).abs() < tol_v, "E[{r},{i}] {} vs {}", num2[r], g[(r, i)]);
                }
            }
        }

        /// Interpolation is continuous at the knots and its velocity is the
        /// derivative of its pose: T(t + h) T(t)⁻¹ ≈ exp((h ϖ(t))^).
        #[test]
        fn interpolated_velocity_is_pose_derivative(
            xi in prop::array::uniform6(-0.5..0.5f64),
            w1 in prop::array::uniform6(-3.0..3.0f64),
            w2 in prop::array::uniform6(-3.0..3.0f64),
            dxi in prop::array::uniform6(-0.5..0.5f64),
            r in 0.01..0.99f64,
        ) {
            let k1 = knot(0, xi, w1);
            let mut x2 = xi;
            for i in 0..6 { x2[i] += dxi[i]; }
            let k2 = knot(200_000, x2, w2);
            let t = (r * 200_000.0) as i64;
            let (p, w) = interpolate(&k1, &k2, t);
            let (pp, _) = interpolate(&k1, &k2, t + 10);
            let (pm, _) = interpolate(&k1, &k2, t - 10);
            let num = lie::log(&(pp * pm.inverse())) / 20e-6;
            prop_assert!((num - w).norm() < 1e-4 * (1.0 + w.norm()), "{num} vs {w}");
            let (p0, w0) = interpolate(&k1, &k2, 1);
            prop_assert!((p0.to_homogeneous() - k1.T_v_enu.to_homogeneous()).norm() < 1e-4);
            prop_assert!((w0 - k1.varpi).norm() < 1e-2);
            let (p1, w1i) = interpolate(&k1, &k2, 199_999);
            prop_assert!((p1.to_homogeneous() - k2.T_v_enu.to_homogeneous()).norm() < 1e-4);
            prop_assert!((w1i - k2.varpi).norm() < 1e-2);
            let _ = p;
        }
    }
}
