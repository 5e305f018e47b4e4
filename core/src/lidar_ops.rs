//! Lidar point preprocessing of the paper: deskewing a scan to its mid
//! timestamp with the constant body-rate model (Burnett et al., Boreas
//! 2023) and accumulating previous sweeps into the current frame.
//!
//! Constant body rate: over one sweep the lidar moves with a constant
//! body-frame twist `ϖ = (v, ω)` (linear and angular velocity in lidar
//! axes at the mid time), so `T_enu_lidar(t_mid + τ) = T_enu_lidar(t_mid) ·
//! Exp(τ ϖ^)`. A point measured at offset `τ = t_s` in the lidar frame of
//! its own instant is, in the mid frame, `p_mid = Exp(τ ϖ^) · p`, with the
//! SE(3) exponential `Exp(τ ϖ^) = [Exp_SO3(τ ω), J_l(τ ω) τ v]`.

use nalgebra::{Isometry3, Point3, Vector3};

use crate::boreas::lidar::LidarPoint;
use crate::boreas::poses::PoseSample;
use crate::boreas::so3;

/// Deskews `points` (each in the lidar frame at its own time `t_s`, s
/// relative to the scan's mid timestamp) into the lidar frame at the mid
/// timestamp, given the body-frame velocity `v_lidar_mps` and angular
/// velocity `w_lidar_radps` of the lidar at that time. `t_s` and the other
/// fields are kept.
pub fn deskew_to_mid(
    points: &[LidarPoint],
    v_lidar_mps: &Vector3<f64>,
    w_lidar_radps: &Vector3<f64>,
) -> Vec<LidarPoint> {
    points
        .iter()
        .map(|p| {
            let tau = p.t_s as f64;
            let phi = w_lidar_radps * tau;
            let rot = so3::exp(&phi);
            // Left Jacobian J_l(φ) = J_r(−φ).
            let trans = so3::right_jacobian(&(-phi)) * (v_lidar_mps * tau);
            let q = rot * Vector3::new(p.x as f64, p.y as f64, p.z as f64) + trans;
            LidarPoint {
                x: q.x as f32,
                y: q.y as f32,
                z: q.z as f32,
                ..*p
            }
        })
        .collect()
}

/// [`deskew_to_mid`] with the twist of the lidar pose sample at the mid
/// timestamp (`PoseSample::body_velocity_mps`, `w_sensor_radps`).
pub fn deskew_with_pose(points: &[LidarPoint], pose_mid: &PoseSample) -> Vec<LidarPoint> {
    deskew_to_mid(
        points,
        &pose_mid.body_velocity_mps(),
        &pose_mid.w_sensor_radps,
    )
}

/// One earlier sweep to accumulate: its pose `T_enu_lidar` and time (its
/// mid timestamp) and its points (normally already deskewed).
#[allow(non_snake_case)]
#[derive(Debug, Clone, Copy)]
pub struct Sweep<'a> {
    pub t_us: i64,
    pub T_enu_lidar: &'a Isometry3<f64>,
    pub points: &'a [LidarPoint],
}

/// Accumulates sweeps into the lidar frame of `current`: the current points
/// unchanged, then each sweep of `previous` mapped by
/// `T_lidar_cur_enu · T_enu_lidar_prev`, with `t_s` shifted to be relative
/// to the current timestamp (so older points have more negative `t_s`).
pub fn accumulate_sweeps(current: Sweep<'_>, previous: &[Sweep<'_>]) -> Vec<LidarPoint> {
    let n: usize = current.points.len() + previous.iter().map(|s| s.points.len()).sum::<usize>();
    let mut out = Vec::with_capacity(n);
    out.extend_from_slice(current.points);
    let inv = current.T_enu_lidar.inverse();
    for s in previous {
        let t = inv * s.T_enu_lidar;
        let dt_s = (s.t_us - current.t_us) as f64 * 1e-6;
        out.extend(s.points.iter().map(|p| {
            let q = t * Point3::new(p.x as f64, p.y as f64, p.z as f64);
            LidarPoint {
                x: q.x as f32,
                y: q.y as f32,
                z: q.z as f32,
                t_s: (p.t_s as f64 + dt_s) as f32,
                ..*p
            }
        }));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion};
    use proptest::prelude::*;

    /// SE(3) exponential of the body twist over τ, built independently by
    /// integrating 2000 small steps.
    fn integrate(v: Vector3<f64>, w: Vector3<f64>, tau: f64) -> Isometry3<f64> {
        let n = 2000;
        let h = tau / n as f64;
        let mut t = Isometry3::identity();
        for _ in 0..n {
            let step = Isometry3::from_parts(
                Translation3::from(v * h),
                UnitQuaternion::from_scaled_axis(w * h),
            );
            t *= step;
        }
        t
    }

    proptest! {
        #[test]
        fn deskew_matches_integrated_motion(
            vx in -30.0..30.0f64, vy in -3.0..3.0f64, wz in -1.0..1.0f64, wx in -0.1..0.1f64,
            px in -50.0..50.0f64, py in -50.0..50.0f64, tau in -0.05..0.05f64)
        {
            let (v, w) = (Vector3::new(vx, vy, 0.2), Vector3::new(wx, 0.05, wz));
            // A point fixed in the mid frame at q; measured at τ in the frame T_mid_t.
            let q = Point3::new(px, py, 1.0);
            let t_mid_t = integrate(v, w, tau);
            let p = t_mid_t.inverse() * q;
            let pt = LidarPoint { x: p.x as f32, y: p.y as f32, z: p.z as f32, t_s: tau as f32, ..Default::default() };
            let out = deskew_to_mid(&[pt], &v, &w)[0];
            let err = ((out.x as f64 - q.x).powi(2) + (out.y as f64 - q.y).powi(2) + (out.z as f64 - q.z).powi(2)).sqrt();
            // f32 storage (~4e-6 m at 50 m) and the 2000-step integration.
            prop_assert!(err < 2e-4, "error {err} m");
        }
    }

    #[test]
    fn zero_rate_is_identity_and_accumulation_maps_frames() {
        let pts = vec![LidarPoint {
            x: 1.0,
            y: 2.0,
            z: 3.0,
            t_s: 0.03,
            ..Default::default()
        }];
        let d = deskew_to_mid(&pts, &Vector3::zeros(), &Vector3::zeros());
        assert_eq!(d, pts);
        // Previous frame 1 m behind along x (ENU): its point at x = 1 is x = 0 now.
        let cur = Isometry3::translation(11.0, 0.0, 0.0);
        let prev = Isometry3::translation(10.0, 0.0, 0.0);
        let acc = accumulate_sweeps(
            Sweep {
                t_us: 1_100_000,
                T_enu_lidar: &cur,
                points: &[],
            },
            &[Sweep {
                t_us: 1_000_000,
                T_enu_lidar: &prev,
                points: &pts,
            }],
        );
        assert_eq!(acc.len(), 1);
        assert!((acc[0].x - 0.0).abs() < 1e-6 && (acc[0].y - 2.0).abs() < 1e-6);
        assert!((acc[0].t_s - (0.03 - 0.1)).abs() < 1e-6);
    }
}
