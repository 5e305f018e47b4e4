//! Sensor frames and extrinsics of the simulated platform.
//!
//! Frames (all right-handed):
//! - ENU world: x east, y north, z up; the ground is the plane z = 0.
//! - body: the ego's planar state frame, x forward, y left, z up, at the
//!   Applanix origin's ground projection rotated by the ego heading.
//! - Applanix: x right, y forward, z up (docs/design/boreas-format.md §7.2), origin
//!   [`APPLANIX_HEIGHT_M`] above the ground.
//! - lidar: yawed like the real `boreas-2021-09-02-11-42` extrinsic (lidar x
//!   points ~47° to the right of forward), z up.
//! - radar: x forward (with the small yaw misalignment of the real
//!   objects-v1 extrinsic, 0.0393 rad), y right, z down (mounted
//!   upside-down), 0.21 m above the lidar origin like the real
//!   `T_radar_lidar` (lidar origin at z = +0.21 in the z-down radar frame).

use nalgebra::{Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion, Vector3};

/// Height of the Applanix origin above the ground, m.
pub const APPLANIX_HEIGHT_M: f64 = 1.60;

/// Yaw of the lidar x axis relative to the Applanix x axis (right), taken
/// from the real 2021-09-02 `T_applanix_lidar` (atan2(0.677672, 0.735364)).
pub fn lidar_yaw_in_applanix_rad() -> f64 {
    0.677672_f64.atan2(0.735364)
}

/// Radar yaw misalignment (real objects-v1 `T_radar_lidar`: 0.039290 off-diagonal).
pub const RADAR_MISALIGNMENT_RAD: f64 = 0.039300;

fn iso(c: Matrix3<f64>, t: Vector3<f64>) -> Isometry3<f64> {
    let rot = Rotation3::from_matrix_unchecked(c);
    Isometry3::from_parts(
        Translation3::from(t),
        UnitQuaternion::from_rotation_matrix(&rot),
    )
}

/// `T_applanix_lidar`: lidar → Applanix. Translation of the real file.
pub fn t_applanix_lidar() -> Isometry3<f64> {
    let a = lidar_yaw_in_applanix_rad();
    let c = Matrix3::new(a.cos(), -a.sin(), 0.0, a.sin(), a.cos(), 0.0, 0.0, 0.0, 1.0);
    iso(c, Vector3::new(0.02492, -0.01344, 0.31601))
}

/// `T_applanix_radar`: radar → Applanix. Radar x ≈ forward (Applanix +y)
/// turned by [`RADAR_MISALIGNMENT_RAD`] toward the right, y right, z down.
pub fn t_applanix_radar() -> Isometry3<f64> {
    let d = RADAR_MISALIGNMENT_RAD;
    // Columns: radar axes expressed in Applanix coordinates.
    let x = Vector3::new(d.sin(), d.cos(), 0.0);
    let y = Vector3::new(d.cos(), -d.sin(), 0.0);
    let z = Vector3::new(0.0, 0.0, -1.0);
    let c = Matrix3::from_columns(&[x, y, z]);
    let t = t_applanix_lidar().translation.vector + Vector3::new(0.0, 0.0, 0.21);
    iso(c, t)
}

/// `T_radar_lidar` = `T_applanix_radar⁻¹ · T_applanix_lidar`.
pub fn t_radar_lidar() -> Isometry3<f64> {
    t_applanix_radar().inverse() * t_applanix_lidar()
}

/// Intrinsics of the simulated (rectified) front camera: fx, fy, cx, cy in
/// px, those of the real objects-v1 `P_camera.txt` (2448 × 2048 images).
/// The simulator writes no images; the camera calibration is there because
/// pyboreas' `Calib` loads `P_camera.txt` and `T_camera_lidar.txt` for
/// every sequence.
pub const CAMERA_INTRINSICS_PX: [f64; 4] = [1460.98, 1460.93, 1230.0, 1035.08];

/// `P_camera`: the 4 × 4 projection `[fx 0 cx 0; 0 fy cy 0; 0 0 1 0; 0 0 0 1]`
/// as Boreas ships it (docs/design/boreas-format.md §7.1).
pub fn p_camera() -> nalgebra::Matrix4<f64> {
    let [fx, fy, cx, cy] = CAMERA_INTRINSICS_PX;
    nalgebra::Matrix4::new(
        fx, 0.0, cx, 0.0, 0.0, fy, cy, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0,
    )
}

/// `T_applanix_camera`: camera → Applanix. The optical frame looks forward
/// (z = Applanix +y), x right (Applanix +x), y down (Applanix −z); the
/// camera sits 0.30 m ahead of and 0.10 m below the lidar origin.
pub fn t_applanix_camera() -> Isometry3<f64> {
    let c = Matrix3::from_columns(&[
        Vector3::new(1.0, 0.0, 0.0),
        Vector3::new(0.0, 0.0, -1.0),
        Vector3::new(0.0, 1.0, 0.0),
    ]);
    let t = t_applanix_lidar().translation.vector + Vector3::new(0.0, 0.30, -0.10);
    iso(c, t)
}

/// `T_camera_lidar` = `T_applanix_camera⁻¹ · T_applanix_lidar`.
pub fn t_camera_lidar() -> Isometry3<f64> {
    t_applanix_camera().inverse() * t_applanix_lidar()
}

/// `T_body_applanix`: Applanix → body (x forward, y left, z up).
pub fn t_body_applanix() -> Isometry3<f64> {
    // Applanix x (right) = body −y; Applanix y (forward) = body +x.
    let c = Matrix3::from_columns(&[
        Vector3::new(0.0, -1.0, 0.0),
        Vector3::new(1.0, 0.0, 0.0),
        Vector3::new(0.0, 0.0, 1.0),
    ]);
    iso(c, Vector3::new(0.0, 0.0, APPLANIX_HEIGHT_M))
}

/// `T_enu_body` for a planar pose (x, y, heading counter-clockwise from east).
pub fn t_enu_body(x_m: f64, y_m: f64, yaw_rad: f64) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(x_m, y_m, 0.0),
        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw_rad),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn radar_is_forward_right_down_and_lidar_is_yawed() {
        let tb = t_body_applanix() * t_applanix_radar();
        let x = tb.rotation * Vector3::x();
        let y = tb.rotation * Vector3::y();
        let z = tb.rotation * Vector3::z();
        assert!(x.x > 0.999 && y.y < -0.999 && z.z < -0.999, "{x} {y} {z}");
        let lx = (t_body_applanix() * t_applanix_lidar()).rotation * Vector3::x();
        let ang = lx.y.atan2(lx.x).to_degrees();
        assert!(
            (ang + 47.3).abs() < 0.5,
            "lidar x at {ang} deg (left positive)"
        );
        // The camera looks forward (optical z = body +x), y down.
        let cam = (t_body_applanix() * t_applanix_camera()).rotation;
        assert!((cam * Vector3::z()).x > 0.999 && (cam * Vector3::y()).z < -0.999);
        let p = t_camera_lidar() * nalgebra::Point3::origin();
        assert!(
            (p - nalgebra::Point3::new(0.0, -0.10, -0.30)).norm() < 1e-9,
            "{p}"
        );
        // Lidar origin sits 0.21 m below the radar: +0.21 along the radar's z-down axis.
        let p = t_radar_lidar() * nalgebra::Point3::origin();
        assert!((p.z - 0.21).abs() < 1e-9 && p.x.abs() < 1e-9 && p.y.abs() < 1e-9);
        // Real 2021-09-02-derived C_lidar_radar ≈ [[0.687,0.727,·],[0.727,−0.687,·],[·,·,−1]].
        let c = t_radar_lidar().inverse().rotation.to_rotation_matrix();
        let m = c.matrix();
        assert!(
            (m[(0, 0)] - 0.70).abs() < 0.05
                && (m[(0, 1)] - 0.71).abs() < 0.05
                && (m[(1, 1)] + 0.70).abs() < 0.05,
            "{m}"
        );
    }
}

/// Poses of the ego's sensors, from the ego trajectory (analytic).
#[derive(Debug, Clone)]
pub struct Rig {
    pub t_body_applanix: Isometry3<f64>,
    pub t_applanix_lidar: Isometry3<f64>,
    pub t_applanix_radar: Isometry3<f64>,
}

impl Default for Rig {
    fn default() -> Self {
        Rig {
            t_body_applanix: t_body_applanix(),
            t_applanix_lidar: t_applanix_lidar(),
            t_applanix_radar: t_applanix_radar(),
        }
    }
}

/// A sensor's pose, velocity over ground (ENU axes) and angular velocity
/// (sensor axes) at one instant.
#[derive(Debug, Clone, Copy)]
pub struct SensorState {
    pub t_enu_sensor: Isometry3<f64>,
    pub v_enu_mps: Vector3<f64>,
    pub w_sensor_radps: Vector3<f64>,
}

impl Rig {
    /// `T_enu_applanix` at `t_s`.
    pub fn t_enu_applanix(&self, ego: &super::traj::Trajectory, t_s: f64) -> Isometry3<f64> {
        let (p, yaw) = ego.pose(t_s);
        t_enu_body(p.x, p.y, yaw) * self.t_body_applanix
    }

    /// `T_enu_sensor` for a sensor mounted at `t_applanix_sensor`.
    pub fn t_enu_sensor(
        &self,
        ego: &super::traj::Trajectory,
        t_s: f64,
        t_applanix_sensor: &Isometry3<f64>,
    ) -> Isometry3<f64> {
        self.t_enu_applanix(ego, t_s) * t_applanix_sensor
    }

    /// Pose, velocity and angular velocity of a sensor (central differences, 1 ms).
    pub fn sensor_state(
        &self,
        ego: &super::traj::Trajectory,
        t_s: f64,
        t_applanix_sensor: &Isometry3<f64>,
    ) -> SensorState {
        let h = 1e-3;
        let t = self.t_enu_sensor(ego, t_s, t_applanix_sensor);
        let a = self.t_enu_sensor(ego, t_s - h, t_applanix_sensor);
        let b = self.t_enu_sensor(ego, t_s + h, t_applanix_sensor);
        let v = (b.translation.vector - a.translation.vector) / (2.0 * h);
        let yaw_rate = ego.state(t_s).yaw_rate_radps;
        let w = t.rotation.inverse() * Vector3::new(0.0, 0.0, yaw_rate);
        SensorState {
            t_enu_sensor: t,
            v_enu_mps: v,
            w_sensor_radps: w,
        }
    }
}
