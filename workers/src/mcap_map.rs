//! The topics map of an MCAP ingest (`radlab ingest FILE.mcap --map
//! topics.toml`): which topics carry which sensor, the frame names, and
//! scalar calibrations a bag has no standard message for. Every key is
//! optional; the defaults are the contract's (docs/design/interfaces.md, "MCAP ingest").
//!
//! ```toml
//! [topics]
//! lidar = "/lidar/points"            # sensor_msgs/msg/PointCloud2
//! radar = "/radar/b_scan_png"        # sensor_msgs/msg/CompressedImage (Boreas polar PNG)
//! navtech_fft = "/radar_data/fft_data"  # or Navtech's driver: one RadarFftDataMessage per azimuth
//! navtech_config = "/radar_data/configuration_data"  # and its RadarConfigurationMessage
//! lidar_odom = "/applanix/lidar_odom" # nav_msgs/msg/Odometry
//! radar_odom = "/applanix/radar_odom" # nav_msgs/msg/Odometry
//! tf_static = "/tf_static"           # tf2_msgs/msg/TFMessage
//!
//! [frames]
//! applanix = "applanix"
//! lidar = "lidar"
//! radar = "radar"
//!
//! [calibration]                      # default: the bag's `misc_calibrations`
//! radar_offset_m = -0.31             # metadata record, else Boreas' defaults
//! radar_doppler_beta_s = 0.049
//! wheel_radius_m = 0.34
//! radar_resolution_m = 0.04381       # Navtech messages only: instead of the
//!                                    # configuration message's bin_size
//! ```

use serde::Deserialize;

use crate::{Error, Result};

/// The whole map.
#[derive(Debug, Clone, Default, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TopicMap {
    #[serde(default)]
    pub topics: Topics,
    #[serde(default)]
    pub frames: Frames,
    #[serde(default)]
    pub calibration: CalibrationOverrides,
}

/// Topic names.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Topics {
    pub lidar: String,
    pub radar: String,
    /// Navtech driver: per-azimuth FFT messages (radar scans are assembled
    /// from them; see `radlab_core::ros2::navtech`).
    pub navtech_fft: String,
    /// Navtech driver: the radar configuration messages.
    pub navtech_config: String,
    pub lidar_odom: String,
    pub radar_odom: String,
    pub tf_static: String,
}

impl Default for Topics {
    fn default() -> Self {
        Topics {
            lidar: "/lidar/points".into(),
            radar: "/radar/b_scan_png".into(),
            navtech_fft: "/radar_data/fft_data".into(),
            navtech_config: "/radar_data/configuration_data".into(),
            lidar_odom: "/applanix/lidar_odom".into(),
            radar_odom: "/applanix/radar_odom".into(),
            tf_static: "/tf_static".into(),
        }
    }
}

/// Frame ids: the PointCloud2 / CompressedImage `header.frame_id`, the
/// Odometry `child_frame_id`, and the `/tf_static` frames.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Frames {
    pub applanix: String,
    pub lidar: String,
    pub radar: String,
}

impl Default for Frames {
    fn default() -> Self {
        Frames {
            applanix: "applanix".into(),
            lidar: "lidar".into(),
            radar: "radar".into(),
        }
    }
}

/// Scalar calibrations (Boreas `misc_calibrations.yaml`).
#[derive(Debug, Clone, Default, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CalibrationOverrides {
    pub radar_offset_m: Option<f64>,
    pub radar_doppler_beta_s: Option<f64>,
    pub wheel_radius_m: Option<f64>,
    /// Range bin spacing of scans assembled from Navtech messages, m.
    pub radar_resolution_m: Option<f64>,
}

/// Parse a topics map; errors name `source_name`, the line and the key.
pub fn parse_topic_map(text: &str, source_name: &str) -> Result<TopicMap> {
    let map: TopicMap = toml::from_str(text).map_err(|e| {
        let at = e
            .span()
            .map(|s| {
                let line = text[..s.start.min(text.len())].matches('\n').count() + 1;
                format!(" (line {line})")
            })
            .unwrap_or_default();
        Error::input(format!("{source_name}{at}"), e.message().to_string())
    })?;
    let c = &map.calibration;
    for (key, v) in [
        ("calibration.radar_offset_m", c.radar_offset_m),
        ("calibration.radar_doppler_beta_s", c.radar_doppler_beta_s),
        ("calibration.wheel_radius_m", c.wheel_radius_m),
        ("calibration.radar_resolution_m", c.radar_resolution_m),
    ] {
        if let Some(v) = v
            && !v.is_finite()
        {
            return Err(Error::input(
                source_name,
                format!("{key}: {v} is not finite"),
            ));
        }
    }
    let t = &map.topics;
    let all = [
        &t.lidar,
        &t.radar,
        &t.navtech_fft,
        &t.navtech_config,
        &t.lidar_odom,
        &t.radar_odom,
        &t.tf_static,
    ];
    for (i, a) in all.iter().enumerate() {
        if a.is_empty() {
            return Err(Error::input(source_name, "topics: a topic name is empty"));
        }
        if all[..i].contains(a) {
            return Err(Error::input(
                source_name,
                format!("topics: `{a}` is mapped to two sensors"),
            ));
        }
    }
    Ok(map)
}

/// The metadata record radlab writes with the Boreas scalar calibrations
/// (keys as in `misc_calibrations.yaml`).
pub const MISC_CALIBRATION_METADATA: &str = "misc_calibrations";

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_and_overrides() {
        assert_eq!(parse_topic_map("", "m.toml").unwrap(), TopicMap::default());
        let m = parse_topic_map(
            "[topics]\nradar = \"/navtech/png\"\n[calibration]\nradar_offset_m = -0.2\n",
            "m.toml",
        )
        .unwrap();
        assert_eq!(m.topics.radar, "/navtech/png");
        assert_eq!(m.topics.lidar, "/lidar/points");
        assert_eq!(m.calibration.radar_offset_m, Some(-0.2));
    }

    #[test]
    fn errors_name_file_line_and_key() {
        let e = parse_topic_map("[topics]\n\nlidr = \"/x\"\n", "m.toml")
            .unwrap_err()
            .to_string();
        assert!(e.contains("m.toml (line 3)") && e.contains("lidr"), "{e}");
        let e = parse_topic_map("[topics]\nlidar = \"/a\"\nradar = \"/a\"\n", "m.toml")
            .unwrap_err()
            .to_string();
        assert!(e.contains("two sensors"), "{e}");
    }
}
