//! Moving boxes between sensor frames.

use nalgebra::{Isometry3, Point3, Vector3};

use super::BevBox;

/// A box pose in some frame: centre and the length-axis yaw measured from
/// +x toward +y of that frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FramedBox {
    pub centre: Point3<f64>,
    pub yaw: f64,
}

/// Wrap an angle to (-pi, pi].
pub fn wrap_angle(a: f64) -> f64 {
    let tau = std::f64::consts::TAU;
    let mut w = a.rem_euclid(tau);
    if w > std::f64::consts::PI {
        w -= tau;
    }
    w
}

/// The length axis of a Boreas lidar label with `rotation_z = yaw`:
/// pyboreas builds the box rotation as Cz_passive(yaw), so the axis is
/// (cos yaw, -sin yaw, 0) in the lidar frame.
pub fn boreas_length_axis(yaw: f64) -> Vector3<f64> {
    Vector3::new(yaw.cos(), -yaw.sin(), 0.0)
}

/// Express a Boreas-convention lidar box (centre in the lidar frame,
/// `rotation_z`) in the frame `dst` given `T_dst_lidar`; the result's yaw is
/// the angle of the length axis projected on dst's x-y plane, from +x toward
/// +y (for the radar frame: the contract's radar yaw).
#[allow(non_snake_case)]
pub fn boreas_lidar_box_to(
    T_dst_lidar: &Isometry3<f64>,
    centre_lidar: Point3<f64>,
    rotation_z: f64,
) -> FramedBox {
    let centre = T_dst_lidar * centre_lidar;
    let axis = T_dst_lidar.rotation * boreas_length_axis(rotation_z);
    FramedBox {
        centre,
        yaw: wrap_angle(axis.y.atan2(axis.x)),
    }
}

impl FramedBox {
    /// The bird's-eye-view rectangle of this box with size `l` x `w`.
    pub fn bev(&self, l: f64, w: f64) -> BevBox {
        BevBox {
            x: self.centre.x,
            y: self.centre.y,
            l,
            w,
            yaw: self.yaw,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion};

    #[test]
    fn wrap_angle_range() {
        for a in [
            -10.0,
            -std::f64::consts::PI,
            0.0,
            3.0,
            std::f64::consts::PI,
            7.0,
        ] {
            let w = wrap_angle(a);
            assert!(
                w > -std::f64::consts::PI && w <= std::f64::consts::PI,
                "{a} -> {w}"
            );
            assert!(
                ((a - w) / std::f64::consts::TAU).fract().abs() < 1e-9
                    || ((a - w) / std::f64::consts::TAU).fract().abs() > 1.0 - 1e-9
            );
        }
    }

    #[test]
    fn radar_frame_of_objects_v1_flips_y() {
        // objects-v1 T_radar_lidar is close to diag(1, -1, -1): a box heading
        // along lidar +y (rotation_z = -pi/2 in the Boreas convention) points
        // along radar -y, i.e. radar yaw -pi/2.
        let r = nalgebra::Rotation3::from_matrix_unchecked(nalgebra::Matrix3::new(
            1.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, -1.0,
        ));
        let t = Isometry3::from_parts(
            Translation3::new(0.0, 0.0, 0.21),
            UnitQuaternion::from_rotation_matrix(&r),
        );
        let b = boreas_lidar_box_to(
            &t,
            Point3::new(10.0, 5.0, 0.0),
            -std::f64::consts::FRAC_PI_2,
        );
        assert!((b.centre.x - 10.0).abs() < 1e-12 && (b.centre.y + 5.0).abs() < 1e-12);
        assert!(
            (b.yaw + std::f64::consts::FRAC_PI_2).abs() < 1e-12,
            "{}",
            b.yaw
        );
    }
}
