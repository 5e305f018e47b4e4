//! Small SO(3) helpers used by pose interpolation: exponential and logarithm
//! maps and the *right* Jacobian with its inverse.
//!
//! Convention: `Exp(φ + δ) ≈ Exp(φ) · Exp(J_r(φ) δ)` (right Jacobian, as in
//! Solà et al.); for a rotation `C(t)` with body-frame angular velocity `ω`,
//! `dC/dt = C · ω^`, and `C(t) = C0 · Exp(φ(t))` gives `ω = J_r(φ) · dφ/dt`.

use nalgebra::{Matrix3, Quaternion, Rotation3, UnitQuaternion, Vector3};

/// Below this angle (rad) closed forms are replaced by their Taylor series.
const SMALL_ANGLE_RAD: f64 = 1e-5;

/// The skew-symmetric matrix `v^` with `v^ · w = v × w`.
pub fn hat(v: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -v.z, v.y, v.z, 0.0, -v.x, -v.y, v.x, 0.0)
}

/// Exponential map: rotation by angle `|φ|` about `φ / |φ|` (active), as a
/// unit quaternion (accurate down to zero angle).
pub fn exp_q(phi: &Vector3<f64>) -> UnitQuaternion<f64> {
    let theta = phi.norm();
    let half = 0.5 * theta;
    // sin(θ/2)/θ without cancellation near zero.
    let k = if theta < SMALL_ANGLE_RAD {
        0.5 - theta * theta / 48.0
    } else {
        half.sin() / theta
    };
    UnitQuaternion::new_unchecked(Quaternion::new(half.cos(), phi.x * k, phi.y * k, phi.z * k))
}

/// Logarithm map of a unit quaternion, `φ` with `|φ| <= π`
/// (uses `2 atan2(|v|, w)`, accurate near the identity, unlike `acos`).
pub fn log_q(q: &UnitQuaternion<f64>) -> Vector3<f64> {
    let (mut w, mut v) = (q.w, q.imag());
    if w < 0.0 {
        w = -w;
        v = -v;
    }
    let n = v.norm();
    let k = if n < 1e-300 {
        2.0 / w
    } else {
        2.0 * n.atan2(w) / n
    };
    v * k
}

/// Exponential map as a rotation matrix (see [`exp_q`]).
pub fn exp(phi: &Vector3<f64>) -> Rotation3<f64> {
    exp_q(phi).to_rotation_matrix()
}

/// Logarithm map of a rotation matrix (see [`log_q`]).
pub fn log(c: &Rotation3<f64>) -> Vector3<f64> {
    log_q(&UnitQuaternion::from_rotation_matrix(c))
}

/// Right Jacobian `J_r(φ) = I − (1 − cos θ)/θ² φ^ + (θ − sin θ)/θ³ φ^²`.
pub fn right_jacobian(phi: &Vector3<f64>) -> Matrix3<f64> {
    let theta = phi.norm();
    let k = hat(phi);
    let k2 = k * k;
    let (a, b) = if theta < SMALL_ANGLE_RAD {
        let t2 = theta * theta;
        (0.5 - t2 / 24.0, 1.0 / 6.0 - t2 / 120.0)
    } else {
        let t2 = theta * theta;
        (
            (1.0 - theta.cos()) / t2,
            (theta - theta.sin()) / (t2 * theta),
        )
    };
    Matrix3::identity() - k * a + k2 * b
}

/// Inverse right Jacobian
/// `J_r⁻¹(φ) = I + ½ φ^ + (1/θ² − (1 + cos θ)/(2 θ sin θ)) φ^²`.
pub fn right_jacobian_inv(phi: &Vector3<f64>) -> Matrix3<f64> {
    let theta = phi.norm();
    let k = hat(phi);
    let k2 = k * k;
    let c = if theta < SMALL_ANGLE_RAD {
        let t2 = theta * theta;
        1.0 / 12.0 + t2 / 720.0
    } else {
        1.0 / (theta * theta) - (1.0 + theta.cos()) / (2.0 * theta * theta.sin())
    };
    Matrix3::identity() + k * 0.5 + k2 * c
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn jacobians_are_inverse_and_match_finite_differences() {
        for phi in [
            Vector3::new(0.3, -0.2, 0.9),
            Vector3::new(1e-7, 2e-7, -1e-7),
            Vector3::new(0.0, 2.5, 0.1),
        ] {
            let jr = right_jacobian(&phi);
            let ji = right_jacobian_inv(&phi);
            assert!((jr * ji - Matrix3::identity()).norm() < 1e-10);
            let eps = 1e-6;
            for i in 0..3 {
                let mut d = Vector3::zeros();
                d[i] = eps;
                let lhs = exp(&phi).inverse() * exp(&(phi + d));
                let num = log(&lhs) / eps;
                assert!(
                    (num - jr.column(i)).norm() < 1e-5,
                    "{num} vs {}",
                    jr.column(i)
                );
            }
        }
    }
}
