//! Lie-group tools for SE(3) in the STEAM / lgmath convention
//! (docs/design/trajectory-gp.md §1–2): tangent vectors `ξ = [ρ; φ]` with the
//! **translation first**, left perturbations `T ← exp(δ^) T`, and the 6×6
//! left Jacobian `𝒥(ξ)` with `exp((ξ + δ)^) ≈ exp((𝒥(ξ) δ)^) exp(ξ^)`.
//!
//! SE(3) elements are [`Isometry3`] (rotation `C`, translation `r`), so they
//! interoperate with the rest of the crate. SO(3) pieces come from
//! [`crate::boreas::so3`] (exp/log, right Jacobian), which this module extends:
//! the SO(3) left Jacobian is `J_l(φ) = J_r(−φ)`.
//!
//! Closed forms switch to their Taylor series below [`SERIES_ANGLE_RAD`],
//! where the closed forms lose digits to cancellation.

use nalgebra::{Isometry3, Matrix3, Matrix6, Translation3, Vector3, Vector6};

use crate::boreas::so3;

pub use so3::hat;

/// Below this rotation angle (rad) the coefficients of [`q_matrix`] use
/// their Taylor series (the closed form of the third coefficient loses
/// `~1e-16 / θ⁴` relative accuracy).
pub const SERIES_ANGLE_RAD: f64 = 0.02;

/// Translation part `ρ` of a tangent vector `[ρ; φ]`.
pub fn rho(xi: &Vector6<f64>) -> Vector3<f64> {
    xi.fixed_rows::<3>(0).into_owned()
}

/// Rotation part `φ` of a tangent vector `[ρ; φ]`.
pub fn phi(xi: &Vector6<f64>) -> Vector3<f64> {
    xi.fixed_rows::<3>(3).into_owned()
}

/// `[ρ; φ]` from its parts.
pub fn join(rho: &Vector3<f64>, phi: &Vector3<f64>) -> Vector6<f64> {
    Vector6::new(rho.x, rho.y, rho.z, phi.x, phi.y, phi.z)
}

/// SO(3) left Jacobian `J(φ) = 1 + ((1 − cos θ)/θ²) φ^ + ((θ − sin θ)/θ³) (φ^)²`.
pub fn so3_left_jacobian(phi: &Vector3<f64>) -> Matrix3<f64> {
    so3::right_jacobian(&(-phi))
}

/// Inverse of [`so3_left_jacobian`].
pub fn so3_left_jacobian_inv(phi: &Vector3<f64>) -> Matrix3<f64> {
    so3::right_jacobian_inv(&(-phi))
}

/// SE(3) exponential `exp(ξ^) = [[C, J(φ) ρ], [0, 1]]`, `C = exp(φ^)`.
pub fn exp(xi: &Vector6<f64>) -> Isometry3<f64> {
    let (r, p) = (rho(xi), phi(xi));
    let q = so3::exp_q(&p);
    Isometry3::from_parts(Translation3::from(so3_left_jacobian(&p) * r), q)
}

/// SE(3) logarithm `ln(T)^∨ = [J(φ)⁻¹ r; φ]` with `φ = ln(C)^∨`, `|φ| <= π`.
pub fn log(t: &Isometry3<f64>) -> Vector6<f64> {
    let p = so3::log_q(&t.rotation);
    let r = so3_left_jacobian_inv(&p) * t.translation.vector;
    join(&r, &p)
}

/// The 6×6 curly hat `ξ^⋏ = [[φ^, ρ^], [0, φ^]]`.
pub fn curly_hat(xi: &Vector6<f64>) -> Matrix6<f64> {
    let mut m = Matrix6::zeros();
    let ph = hat(&phi(xi));
    m.fixed_view_mut::<3, 3>(0, 0).copy_from(&ph);
    m.fixed_view_mut::<3, 3>(0, 3).copy_from(&hat(&rho(xi)));
    m.fixed_view_mut::<3, 3>(3, 3).copy_from(&ph);
    m
}

/// Adjoint `Ad(T) = [[C, r^ C], [0, C]]`, with `Ad(T) ξ = (T ξ^ T⁻¹)^∨`.
pub fn adjoint(t: &Isometry3<f64>) -> Matrix6<f64> {
    let c = t.rotation.to_rotation_matrix().into_inner();
    let mut m = Matrix6::zeros();
    m.fixed_view_mut::<3, 3>(0, 0).copy_from(&c);
    m.fixed_view_mut::<3, 3>(0, 3)
        .copy_from(&(hat(&t.translation.vector) * c));
    m.fixed_view_mut::<3, 3>(3, 3).copy_from(&c);
    m
}

/// Barfoot's `Q(ξ)`, the upper-right block of the SE(3) left Jacobian
/// (docs/design/trajectory-gp.md §2.2), with Taylor coefficients `1/6, 1/24, 1/120`
/// (and their θ² terms) below [`SERIES_ANGLE_RAD`].
pub fn q_matrix(xi: &Vector6<f64>) -> Matrix3<f64> {
    let (r, p) = (rho(xi), phi(xi));
    let rx = hat(&r);
    let px = hat(&p);
    let t = p.norm();
    let t2 = t * t;
    let (c1, c2, c3) = if t < SERIES_ANGLE_RAD {
        (
            1.0 / 6.0 - t2 / 120.0,
            1.0 / 24.0 - t2 / 720.0,
            1.0 / 120.0 - t2 / 2520.0,
        )
    } else {
        let (s, c) = t.sin_cos();
        (
            (t - s) / (t2 * t),
            (t2 + 2.0 * c - 2.0) / (2.0 * t2 * t2),
            (2.0 * t - 3.0 * s + t * c) / (2.0 * t2 * t2 * t),
        )
    };
    let pxrx = px * rx;
    let rxpx = rx * px;
    let pxrxpx = pxrx * px;
    rx * 0.5
        + (pxrx + rxpx + pxrxpx) * c1
        + (px * pxrx + rxpx * px - pxrxpx * 3.0) * c2
        + (pxrxpx * px + px * pxrxpx) * c3
}

/// SE(3) left Jacobian `𝒥(ξ) = [[J, Q], [0, J]]`.
pub fn left_jacobian(xi: &Vector6<f64>) -> Matrix6<f64> {
    let j = so3_left_jacobian(&phi(xi));
    let q = q_matrix(xi);
    let mut m = Matrix6::zeros();
    m.fixed_view_mut::<3, 3>(0, 0).copy_from(&j);
    m.fixed_view_mut::<3, 3>(0, 3).copy_from(&q);
    m.fixed_view_mut::<3, 3>(3, 3).copy_from(&j);
    m
}

/// Inverse SE(3) left Jacobian `𝒥⁻¹ = [[J⁻¹, −J⁻¹ Q J⁻¹], [0, J⁻¹]]`.
pub fn left_jacobian_inv(xi: &Vector6<f64>) -> Matrix6<f64> {
    let ji = so3_left_jacobian_inv(&phi(xi));
    let q = q_matrix(xi);
    let mut m = Matrix6::zeros();
    m.fixed_view_mut::<3, 3>(0, 0).copy_from(&ji);
    m.fixed_view_mut::<3, 3>(0, 3).copy_from(&(-ji * q * ji));
    m.fixed_view_mut::<3, 3>(3, 3).copy_from(&ji);
    m
}

/// `𝒥(ξ)` from its series `Σ_{n≥0} (ξ^⋏)ⁿ / (n+1)!` truncated after `terms`
/// terms (a reference for tests; converges for any ξ, slowly for large θ).
pub fn left_jacobian_series(xi: &Vector6<f64>, terms: usize) -> Matrix6<f64> {
    let a = curly_hat(xi);
    let mut term = Matrix6::identity();
    let mut sum = Matrix6::identity();
    for n in 1..terms {
        term = term * a / (n as f64 + 1.0);
        sum += term;
    }
    sum
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;
    use std::f64::consts::PI;

    fn close6(a: &Matrix6<f64>, b: &Matrix6<f64>, tol: f64) -> bool {
        (a - b).abs().max() < tol
    }

    /// Tangent vectors with rotation angle in `[theta_lo, theta_hi]`.
    fn xi_strategy(theta_lo: f64, theta_hi: f64) -> impl Strategy<Value = Vector6<f64>> {
        (
            prop::array::uniform3(-5.0..5.0f64),
            prop::array::uniform3(-1.0..1.0f64),
            theta_lo..theta_hi,
        )
            .prop_filter_map("axis", move |(r, a, th)| {
                let axis = Vector3::new(a[0], a[1], a[2]);
                (axis.norm() > 0.1).then(|| join(&Vector3::from(r), &(axis.normalize() * th)))
            })
    }

    fn any_xi() -> impl Strategy<Value = Vector6<f64>> {
        prop_oneof![
            xi_strategy(0.0, 1e-6),
            xi_strategy(1e-6, 0.05),
            xi_strategy(0.05, 3.0),
            xi_strategy(3.0, PI - 1e-4),
        ]
    }

    #[test]
    fn known_values() {
        // Pure translation: exp is the translation, 𝒥 has Q = ½ ρ^.
        let xi = Vector6::new(1.0, 2.0, 3.0, 0.0, 0.0, 0.0);
        let t = exp(&xi);
        assert!((t.translation.vector - Vector3::new(1.0, 2.0, 3.0)).norm() < 1e-15);
        let j = left_jacobian(&xi);
        assert!((j.fixed_view::<3, 3>(0, 3) - hat(&rho(&xi)) * 0.5).norm() < 1e-15);
        // Rotation by π/2 about z with ρ = (1, 0, 0): translation J(φ)ρ =
        // (sin θ/θ, (1 − cos θ)/θ, 0) = (2/π, 2/π, 0) (the screw's chord).
        let xi = Vector6::new(1.0, 0.0, 0.0, 0.0, 0.0, PI / 2.0);
        let t = exp(&xi);
        let r = t.translation.vector;
        assert!(
            (r - Vector3::new(2.0 / PI, 2.0 / PI, 0.0)).norm() < 1e-14,
            "{r}"
        );
        assert!(((t.rotation * Vector3::x()) - Vector3::y()).norm() < 1e-15);
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(300))]

        #[test]
        fn exp_log_round_trip(xi in any_xi()) {
            let t = exp(&xi);
            let back = log(&t);
            prop_assert!((back - xi).norm() < 1e-8 * (1.0 + xi.norm()), "{xi} -> {back}");
            let t2 = exp(&back);
            prop_assert!((t2.to_homogeneous() - t.to_homogeneous()).norm() < 1e-10);
        }

        #[test]
        fn left_jacobian_matches_finite_differences(xi in any_xi()) {
            // exp((ξ + h e_i)^) exp(ξ^)⁻¹ ≈ exp((h 𝒥 e_i)^).
            let j = left_jacobian(&xi);
            let t0_inv = exp(&xi).inverse();
            let h = 1e-6;
            for i in 0..6 {
                let mut d = Vector6::zeros();
                d[i] = h;
                let plus = log(&(exp(&(xi + d)) * t0_inv));
                let minus = log(&(exp(&(xi - d)) * t0_inv));
                let num = (plus - minus) / (2.0 * h);
                prop_assert!((num - j.column(i)).norm() < 1e-6 * (1.0 + xi.norm()),
                    "col {i}: {num} vs {}", j.column(i));
            }
        }

        #[test]
        fn inverse_jacobian_is_inverse_and_log_perturbation(xi in any_xi()) {
            let j = left_jacobian(&xi);
            let ji = left_jacobian_inv(&xi);
            prop_assert!(close6(&(j * ji), &Matrix6::identity(), 1e-9 * (1.0 + xi.norm_squared())));
            // ln(exp(δ^) T)^∨ ≈ ln(T)^∨ + 𝒥⁻¹ δ.
            let t = exp(&xi);
            let h = 1e-6;
            for i in 0..6 {
                let mut d = Vector6::zeros();
                d[i] = h;
                let num = (log(&(exp(&d) * t)) - log(&(exp(&(-d)) * t))) / (2.0 * h);
                prop_assert!((num - ji.column(i)).norm() < 1e-5 * (1.0 + xi.norm_squared()),
                    "col {i}: {num} vs {}", ji.column(i));
            }
        }

        #[test]
        fn series_and_adjoint_identities(xi in xi_strategy(0.0, 2.0), d in prop::array::uniform6(-1.0..1.0f64)) {
            let j = left_jacobian(&xi);
            prop_assert!(close6(&j, &left_jacobian_series(&xi, 40), 1e-9 * (1.0 + xi.norm_squared())));
            // Ad(exp ξ) = 1 + ξ^⋏ 𝒥(ξ).
            let t = exp(&xi);
            let ad = adjoint(&t);
            prop_assert!(close6(&ad, &(Matrix6::identity() + curly_hat(&xi) * j), 1e-9 * (1.0 + xi.norm_squared())));
            // T exp(δ^) T⁻¹ = exp((Ad(T) δ)^).
            let d = Vector6::from_column_slice(&d);
            let lhs = t * exp(&d) * t.inverse();
            let rhs = exp(&(ad * d));
            prop_assert!((lhs.to_homogeneous() - rhs.to_homogeneous()).norm() < 1e-9 * (1.0 + xi.norm_squared()));
            // a^⋏ b = −b^⋏ a.
            prop_assert!((curly_hat(&xi) * d + curly_hat(&d) * xi).norm() < 1e-12 * (1.0 + xi.norm()));
        }
    }
}
