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
//! Navtech's own ROS 2 driver publishes one message per azimuth
//! (`FftDataMessage` / `RadarFftDataMessage`: header, angle, azimuth,
//! sweep counter, NTP seconds and split seconds, `uint8[] data`) plus a
//! configuration message. Reassembling scans from those is not supported
//! yet: the ingest refuses such a topic naming the schema (see
//! `workers::ingest_mcap`); record the Boreas polar PNG as a
//! `CompressedImage` instead.

pub mod cdr;
pub mod msgs;
pub mod pointcloud;

pub use cdr::{CdrReader, CdrWriter};
pub use msgs::{
    CompressedImage, Header, Odometry, PointCloud2, PointField, TfMessage, Time, TransformStamped,
};
pub use pointcloud::{LidarFieldLayout, pointcloud_to_lidar_points};
