//! Geometry shared by every stage: planar boxes and (later) rigid transforms.

pub mod iou;

pub use iou::{bev_intersection_area, bev_iou};

/// A rotated rectangle in a bird's-eye-view plane.
///
/// `yaw` is the angle of the length axis measured from +x toward +y (for the
/// radar frame: clockwise seen from above, since y points right). Corners are
/// `centre ± l/2 (cos yaw, sin yaw) ± w/2 (-sin yaw, cos yaw)`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BevBox {
    pub x: f64,
    pub y: f64,
    pub l: f64,
    pub w: f64,
    pub yaw: f64,
}

pub mod frames;
