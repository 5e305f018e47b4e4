//! ROS 2 messages radlab reads from (and writes into) MCAP bags, as pure CDR
//! codecs over byte buffers (see [`cdr`]).
//!
//! Supported (field lists from the ROS 2 `common_interfaces` and
//! `rcl_interfaces` `.msg` files, Humble/Jazzy, which did not change them):
//! `builtin_interfaces/msg/Time`, `std_msgs/msg/Header`,
//! `sensor_msgs/msg/PointCloud2` (+ `PointField`), `sensor_msgs/msg/CompressedImage`,
//! `nav_msgs/msg/Odometry`, `tf2_msgs/msg/TFMessage` (+
//! `geometry_msgs/msg/TransformStamped`).
//!
//! Navtech's own ROS 2 driver messages (one `RadarFftDataMessage` per
//! azimuth plus a `RadarConfigurationMessage`) are decoded by [`navtech`];
//! the ingest assembles them into Boreas-equivalent polar scans.

pub mod cdr;
pub mod msgs;
pub mod navtech;
pub mod pointcloud;

pub use cdr::{CdrReader, CdrWriter};
pub use msgs::{
    CompressedImage, Header, Odometry, PointCloud2, PointField, TfMessage, Time, TransformStamped,
};
pub use pointcloud::{LidarFieldLayout, pointcloud_to_lidar_points};
