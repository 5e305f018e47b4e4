//! A Boreas / Boreas-RT drive folder written as a ROS 2 MCAP bag in the
//! layout [`crate::ingest::mcap`] reads by default (docs/design/interfaces.md, "MCAP
//! ingest"): radar PNGs as `sensor_msgs/msg/CompressedImage`, lidar `.bin`
//! sweeps as `sensor_msgs/msg/PointCloud2` (`x, y, z, intensity` float32,
//! `ring` uint16, `t` float64 s relative to the stamp), the pose CSVs as
//! `nav_msgs/msg/Odometry` (twist in the body frame), the calibration as
//! `/tf_static` and the scalar calibrations as the `misc_calibrations`
//! metadata record. Messages are written in time order, one file at a time
//! (streaming: at most one scan in memory), chunked and compressed by the
//! `mcap` crate's `Writer` ([`crate::mcap_io::open_writer`]: zstd, lz4 or
//! none, with its message indexes and summary section).

use std::fs::File;
use std::io::BufWriter;
use std::path::Path;

use radlab_core::boreas::radar::ENCODER_SIZE;
use radlab_core::boreas::{
    RadarDecodeOptions, decode_lidar_bin, decode_radar_png, parse_misc_calibrations,
    parse_pose_csv, parse_transform_txt,
};
use radlab_core::ros2::msgs::schema_text;
use radlab_core::ros2::navtech;
use radlab_core::ros2::pointcloud::{BOREAS_POINT_STEP, boreas_point_fields, lidar_points_to_data};
use radlab_core::ros2::{
    CompressedImage, Header, Odometry, PointCloud2, TfMessage, Time, TransformStamped,
};

use crate::inputs::{list_timestamped, read_text};
use crate::mcap_io::mcap::records::MessageHeader;
use crate::mcap_io::{mcap, open_writer};
use crate::mcap_map::MISC_CALIBRATION_METADATA;
use crate::mcap_map::TopicMap;
use crate::{Error, Result};
use radlab_store::bag::Compression;

/// Chunk compression of the written bag.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BagCompression {
    Zstd,
    Lz4,
    None,
}

/// How the radar scans are written.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum RadarMessages {
    /// One `sensor_msgs/msg/CompressedImage` per scan carrying the Boreas
    /// polar PNG (the contract's default).
    #[default]
    CompressedImage,
    /// As Navtech's ROS 2 driver publishes them: one
    /// `messages/msg/RadarFftDataMessage` per azimuth and a
    /// `messages/msg/RadarConfigurationMessage` every 4 rotations (see
    /// [`radlab_core::ros2::navtech`]); the azimuths' own timestamps are
    /// shifted with the repeats.
    NavtechFft,
}

/// What was written.
#[derive(Debug, Clone, serde::Serialize)]
pub struct BagSummary {
    pub path: String,
    pub bytes: u64,
    pub messages: u64,
    pub radar_scans: usize,
    pub lidar_frames: usize,
}

fn io_err(path: &Path) -> impl Fn(mcap::McapError) -> Error + '_ {
    move |e| {
        Error::input(
            path.display().to_string(),
            format!("cannot write the bag: {e}"),
        )
    }
}

#[derive(PartialEq, Eq, PartialOrd, Ord)]
enum Item {
    // Order within one timestamp: poses before the scans they cover.
    LidarPose(usize),
    RadarPose(usize),
    Radar(usize),
    Lidar(usize),
}

/// Write the drive folder `root` as the bag `out` (which must not exist).
pub fn write_folder_as_mcap(
    root: &Path,
    out: &Path,
    compression: BagCompression,
) -> Result<BagSummary> {
    write_folder_as_mcap_with(root, out, compression, 1, RadarMessages::CompressedImage)
}

/// As [`write_folder_as_mcap_with`] with the radar as CompressedImage.
pub fn write_folder_as_mcap_repeated(
    root: &Path,
    out: &Path,
    compression: BagCompression,
    repeats: usize,
) -> Result<BagSummary> {
    write_folder_as_mcap_with(
        root,
        out,
        compression,
        repeats,
        RadarMessages::CompressedImage,
    )
}

/// As [`write_folder_as_mcap`], with the whole drive written `repeats` times
/// one after the other (each copy's message stamps and poses shifted by the
/// drive's span plus 1 s; the radar PNGs' own row timestamps are not
/// rewritten). For benchmarks that need a bag of many GB from a short
/// simulation. `radar` chooses the radar messages.
pub fn write_folder_as_mcap_with(
    root: &Path,
    out: &Path,
    compression: BagCompression,
    repeats: usize,
    radar: RadarMessages,
) -> Result<BagSummary> {
    if out.exists() {
        return Err(Error::input(
            out.display().to_string(),
            "already exists: write the bag to a new path",
        ));
    }
    let topics = TopicMap::default();
    let (t, f) = (&topics.topics, &topics.frames);
    let calib = root.join("calib");
    let t_al = parse_transform_txt(
        &read_text(&calib.join("T_applanix_lidar.txt"))?,
        "calib/T_applanix_lidar.txt",
    )?;
    let t_rl = parse_transform_txt(
        &read_text(&calib.join("T_radar_lidar.txt"))?,
        "calib/T_radar_lidar.txt",
    )?;
    let misc_path = calib.join("misc_calibrations.yaml");
    let misc = if misc_path.is_file() {
        parse_misc_calibrations(&read_text(&misc_path)?, "calib/misc_calibrations.yaml")?
    } else {
        Default::default()
    };
    let poses = |sensor: &str| -> Result<Vec<radlab_core::boreas::PoseSample>> {
        let p = root.join("applanix").join(format!("{sensor}_poses.csv"));
        if !p.is_file() {
            return Ok(Vec::new());
        }
        Ok(parse_pose_csv(
            &read_text(&p)?,
            &format!("applanix/{sensor}_poses.csv"),
        )?)
    };
    let (lidar_poses, radar_poses) = (poses("lidar")?, poses("radar")?);
    let list = |dir: &str, ext: &str| -> Result<Vec<(i64, std::path::PathBuf)>> {
        let d = root.join(dir);
        if d.is_dir() {
            list_timestamped(&d, ext)
        } else {
            Ok(Vec::new())
        }
    };
    let (radar_files, lidar_files) = (list("radar", "png")?, list("lidar", "bin")?);

    let mut items: Vec<(i64, Item)> = Vec::new();
    items.extend(
        lidar_poses
            .iter()
            .enumerate()
            .map(|(i, p)| (p.t_us, Item::LidarPose(i))),
    );
    items.extend(
        radar_poses
            .iter()
            .enumerate()
            .map(|(i, p)| (p.t_us, Item::RadarPose(i))),
    );
    items.extend(
        radar_files
            .iter()
            .enumerate()
            .map(|(i, (t, _))| (*t, Item::Radar(i))),
    );
    items.extend(
        lidar_files
            .iter()
            .enumerate()
            .map(|(i, (t, _))| (*t, Item::Lidar(i))),
    );
    items.sort();
    let first_us = items.first().map(|i| i.0).unwrap_or(0);
    let last_us = items.last().map(|i| i.0).unwrap_or(0);
    let period_us = last_us - first_us + 1_000_000;

    let file = File::create(out)
        .map_err(|e| Error::input(out.display().to_string(), format!("cannot create: {e}")))?;
    let e = io_err(out);
    let mut w = open_writer(
        BufWriter::with_capacity(1 << 20, file),
        match compression {
            BagCompression::Zstd => Compression::Zstd,
            BagCompression::Lz4 => Compression::Lz4,
            BagCompression::None => Compression::None,
        },
        concat!("radlab ", env!("CARGO_PKG_VERSION")),
    )
    .map_err(&e)?;
    w.write_metadata(&mcap::records::Metadata {
        name: MISC_CALIBRATION_METADATA.to_string(),
        metadata: [
            (
                "radar_offset".to_string(),
                format!("{}", misc.radar_offset_m),
            ),
            (
                "radar_doppler_beta".to_string(),
                format!("{}", misc.radar_doppler_beta_s),
            ),
            (
                "wheel_radius".to_string(),
                format!("{}", misc.wheel_radius_m),
            ),
        ]
        .into_iter()
        .collect(),
    })
    .map_err(&e)?;
    let channel = |w: &mut mcap::Writer<_>, schema: &str, text: String, topic: &str| {
        let s = w.add_schema(schema, "ros2msg", text.as_bytes())?;
        w.add_channel(s, topic, "cdr", &crate::mcap_io::no_metadata())
    };
    let ch_tf = channel(
        &mut w,
        TfMessage::SCHEMA,
        schema_text::tf_message(),
        &t.tf_static,
    )
    .map_err(&e)?;
    let ch_radar = channel(
        &mut w,
        CompressedImage::SCHEMA,
        schema_text::compressed_image(),
        &t.radar,
    )
    .map_err(&e)?;
    let ch_lidar = channel(
        &mut w,
        PointCloud2::SCHEMA,
        schema_text::point_cloud2(),
        &t.lidar,
    )
    .map_err(&e)?;
    let ch_lodom = channel(
        &mut w,
        Odometry::SCHEMA,
        schema_text::odometry(),
        &t.lidar_odom,
    )
    .map_err(&e)?;
    let ch_rodom = channel(
        &mut w,
        Odometry::SCHEMA,
        schema_text::odometry(),
        &t.radar_odom,
    )
    .map_err(&e)?;
    let (ch_fft, ch_cfg) = if radar == RadarMessages::NavtechFft {
        let fft = channel(
            &mut w,
            navtech::FFT_SCHEMAS[0],
            navtech::schema_text_fft(),
            &t.navtech_fft,
        )
        .map_err(&e)?;
        let cfg = channel(
            &mut w,
            navtech::CONFIG_SCHEMAS[0],
            navtech::schema_text_config(),
            &t.navtech_config,
        )
        .map_err(&e)?;
        (fft, cfg)
    } else {
        (0, 0)
    };
    let mut radar_written = 0usize;
    let mut messages = 0u64;
    let mut put = |w: &mut mcap::Writer<_>, channel_id: u16, t_us: i64, data: &[u8]| {
        let t_ns = (t_us.max(0) as u64) * 1000;
        w.write_to_known_channel(
            &MessageHeader {
                channel_id,
                sequence: messages as u32,
                log_time: t_ns,
                publish_time: t_ns,
            },
            data,
        )
        .map_err(&e)?;
        messages += 1;
        Ok::<(), Error>(())
    };
    let stamp0 = Time::from_us(first_us);
    let tf = TfMessage {
        transforms: vec![
            TransformStamped::from_isometry(&f.applanix, &f.lidar, &t_al, stamp0),
            TransformStamped::from_isometry(&f.radar, &f.lidar, &t_rl, stamp0),
        ],
    };
    put(&mut w, ch_tf, first_us, &tf.encode())?;
    for r in 0..repeats.max(1) {
        let shift = r as i64 * period_us;
        for (t_us, item) in &items {
            let t_us = &(t_us + shift);
            match item {
                Item::LidarPose(i) => {
                    let p = shifted(&lidar_poses[*i], shift);
                    let m = Odometry::from_pose_sample(&p, "enu", &f.lidar);
                    put(&mut w, ch_lodom, *t_us, &m.encode())?;
                }
                Item::RadarPose(i) => {
                    let p = shifted(&radar_poses[*i], shift);
                    let m = Odometry::from_pose_sample(&p, "enu", &f.radar);
                    put(&mut w, ch_rodom, *t_us, &m.encode())?;
                }
                Item::Radar(i) => {
                    let p = &radar_files[*i].1;
                    let png = std::fs::read(p).map_err(|err| {
                        Error::input(p.display().to_string(), format!("cannot read: {err}"))
                    })?;
                    if radar == RadarMessages::NavtechFft {
                        let scan = decode_radar_png(
                            &png,
                            &p.display().to_string(),
                            &RadarDecodeOptions {
                                resolution_m: None,
                                range_offset_m: misc.radar_offset_m,
                            },
                        )?;
                        if radar_written.is_multiple_of(4) {
                            let t0 = scan.timestamps_us[0] + shift;
                            let c = navtech::RadarConfiguration {
                                header: Header {
                                    stamp: Time::from_us(t0),
                                    frame_id: f.radar.clone(),
                                },
                                azimuth_samples: scan.num_azimuths() as u16,
                                encoder_size: ENCODER_SIZE as u16,
                                bin_size_m: scan.resolution_m,
                                range_in_bins: scan.num_bins as u16,
                                expected_rotation_rate: 4,
                            };
                            put(&mut w, ch_cfg, t0, &c.encode())?;
                        }
                        for row in 0..scan.num_azimuths() {
                            let tr = scan.timestamps_us[row] + shift;
                            let enc = scan.encoders[row];
                            let m = navtech::FftAzimuth {
                                header: Header {
                                    stamp: Time::from_us(tr),
                                    frame_id: f.radar.clone(),
                                },
                                azimuth: enc,
                                angle_deg: f64::from(enc) * 360.0 / f64::from(ENCODER_SIZE),
                                sweep_counter: radar_written as u16,
                                ntp_seconds: tr.div_euclid(1_000_000) as u32,
                                ntp_split_seconds: (tr.rem_euclid(1_000_000) * 1000) as u32,
                                data: scan.row_power(row),
                            };
                            put(&mut w, ch_fft, tr, &m.encode()?)?;
                        }
                    } else {
                        let m = CompressedImage {
                            header: Header {
                                stamp: Time::from_us(*t_us),
                                frame_id: f.radar.clone(),
                            },
                            format: "png".into(),
                            data: &png,
                        };
                        put(&mut w, ch_radar, *t_us, &m.encode())?;
                    }
                    radar_written += 1;
                }
                Item::Lidar(i) => {
                    let p = &lidar_files[*i].1;
                    let name = p.display().to_string();
                    let bytes = std::fs::read(p)
                        .map_err(|err| Error::input(&name, format!("cannot read: {err}")))?;
                    let points = decode_lidar_bin(&bytes, &name)?;
                    let data = lidar_points_to_data(&points);
                    let m = PointCloud2 {
                        header: Header {
                            stamp: Time::from_us(*t_us),
                            frame_id: f.lidar.clone(),
                        },
                        height: 1,
                        width: points.len() as u32,
                        fields: boreas_point_fields(),
                        is_bigendian: false,
                        point_step: BOREAS_POINT_STEP as u32,
                        row_step: (BOREAS_POINT_STEP * points.len()) as u32,
                        data: &data,
                        is_dense: true,
                    };
                    put(&mut w, ch_lidar, *t_us, &m.encode())?;
                }
            }
        }
    }
    w.finish().map_err(&e)?;
    let mut bw = w.into_inner();
    std::io::Write::flush(&mut bw).map_err(|err| e(err.into()))?;
    drop(bw);
    let bytes = std::fs::metadata(out).map_err(|err| e(err.into()))?.len();
    Ok(BagSummary {
        path: out.display().to_string(),
        bytes,
        messages,
        radar_scans: radar_files.len() * repeats.max(1),
        lidar_frames: lidar_files.len() * repeats.max(1),
    })
}

fn shifted(p: &radlab_core::boreas::PoseSample, shift_us: i64) -> radlab_core::boreas::PoseSample {
    let mut p = p.clone();
    p.t_us += shift_us;
    p
}
