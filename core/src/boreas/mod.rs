//! Boreas / Boreas-RT codecs: radar polar PNGs, lidar `.bin` files, pose
//! CSVs (with pose interpolation), calibration files, 3D box label files,
//! and polar-to-Cartesian radar rendering.
//!
//! Every decoder takes bytes or text plus a `source_name` (usually the file
//! path) that every error message names, together with the line, row or
//! field at fault. Formats and conventions: docs/design/boreas-format.md and the
//! module docs.

pub mod calib;
pub mod cartesian;
pub mod labels;
pub mod lidar;
pub mod poses;
pub mod radar;
pub mod so3;

pub use calib::{
    MiscCalibration, parse_misc_calibrations, parse_transform_txt, write_misc_calibrations,
    write_transform_txt,
};
pub use cartesian::{
    CartesianGrid, CartesianParams, encode_grey_png, metric_to_pixel, pixel_to_metric,
    render_cartesian,
};
pub use labels::{BoreasLabel, KNOWN_CLASSES, parse_label_file, write_label_file};
pub use lidar::{LIDAR_POINT_BYTES, LidarPoint, decode_lidar_bin, encode_lidar_bin};
pub use poses::{
    PoseSample, PoseTrack, parse_pose_csv, rotation_from_rpy, rpy_from_rotation, write_pose_csv,
};
pub use radar::{
    Chirp, DEFAULT_RANGE_OFFSET_M, ENCODER_SIZE, MAX_DEFLATE_RATIO, METADATA_BYTES, RES_AFTER_M,
    RES_BEFORE_M, RESOLUTION_UPGRADE_TIME_US, RadarDecodeOptions, RadarScan, decode_radar_png,
    encode_radar_png, resolution_for_timestamp,
};
