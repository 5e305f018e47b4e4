//! Ingest of a ROS 2 MCAP bag (`radlab ingest FILE.mcap [--map topics.toml]`,
//! `POST /sequences` with an `.mcap` path): the same sequence rows as the
//! folder ingest of the same drive ([`crate::ingest`]), with every scan and
//! sweep referenced in place as a slice of the bag ([`radlab_store::bag`]).
//!
//! - **Streaming**: one reader thread reads the bag front to back once
//!   (never seeking), through the `mcap` crate's sans-io linear reader
//!   ([`mcap_io::stream_records`]: the crate parses records, decompresses
//!   each chunk with zstd or lz4 and checks its CRC; radlab hashes every
//!   byte with BLAKE3 and computes where each message lies). At most one
//!   chunk is in memory; every mapped message is decoded fully and a small
//!   summary per scan goes to the database writer through a bounded
//!   channel. Poses (a few hundred bytes per sample) and `/tf_static` are
//!   kept until the end.
//! - **Atomic** and **idempotent** like the folder ingest: one transaction;
//!   the canonical path of the bag identifies the sequence.
//! - **Errors name the place**: `<bag>: topic T, message i (bag message n)
//!   (field F): what`, where `i` counts the messages of that topic from 0.
//!   Checked: chunk CRC and decompression, the schema of every mapped topic
//!   (and `cdr` encoding), CDR layout, PointCloud2 fields, the radar PNG's
//!   size (through the Boreas decoder), strictly increasing `header.stamp`
//!   per topic, frame ids, pose coverage of every scan, the two
//!   `/tf_static` transforms.
//!
//! - **Navtech driver messages**: on the map's `navtech_fft` topic, one
//!   `RadarFftDataMessage` per azimuth (and `RadarConfigurationMessage`s on
//!   `navtech_config`, see [`radlab_core::ros2::navtech`]) are assembled
//!   into rotations (a new one starts when the encoder count does not
//!   increase), each encoded as a Boreas polar PNG and stored as a blob
//!   (a rotation spans hundreds of messages, so it is not one slice of the
//!   bag). Partial first / last rotations are dropped.
//!
//! Not read from a bag: labels and detector views (post them with
//! `POST /sequences/{id}/detections`).

use std::collections::HashMap;
use std::fs::File;
use std::path::Path;

use radlab_core::boreas::radar::{ENCODER_SIZE, MIN_AZIMUTHS, RadarScan, encode_radar_png};
use radlab_core::boreas::{
    MiscCalibration, PoseSample, PoseTrack, RadarDecodeOptions, decode_radar_png,
};
use radlab_core::ros2::{
    CdrReader, CompressedImage, Odometry, PointCloud2, TfMessage, TransformStamped, navtech,
    pointcloud_to_lidar_points,
};
use radlab_store::bag::{self, Compression, MESSAGE_DATA_START, NewSlice, SlicePayload};
use radlab_store::sequences::{self, CalibrationRecord, NewRadarScan, isometry_to_rows};
use radlab_store::{Store, files, now_us};

use crate::ingest::{IngestOptions, IngestOutcome, Progress};
use crate::mcap_io::mcap::records::{ChunkHeader, Record};
use crate::mcap_io::{self, Place, StreamError};
use crate::mcap_map::{TopicMap, parse_topic_map};
use crate::{Error, Result};

pub use crate::mcap_map::MISC_CALIBRATION_METADATA;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
enum Role {
    Lidar,
    Radar,
    LidarOdom,
    RadarOdom,
    TfStatic,
    NavtechFft,
    NavtechConfig,
}

impl Role {
    /// The schema names accepted on the role's topic.
    fn schemas(&self) -> &'static [&'static str] {
        match self {
            Role::Lidar => &[PointCloud2::SCHEMA],
            Role::Radar => &[CompressedImage::SCHEMA],
            Role::LidarOdom | Role::RadarOdom => &[Odometry::SCHEMA],
            Role::TfStatic => &[TfMessage::SCHEMA],
            Role::NavtechFft => &navtech::FFT_SCHEMAS,
            Role::NavtechConfig => &navtech::CONFIG_SCHEMAS,
        }
    }
}

/// The rotation being assembled from Navtech per-azimuth messages.
#[derive(Default)]
struct NavtechScan {
    timestamps_us: Vec<i64>,
    encoders: Vec<u16>,
    power: Vec<u8>,
    num_bins: usize,
    /// `<bag>: topic T, message i` of the first azimuth.
    first_source: String,
    topic: String,
}

/// Navtech state of the reader.
#[derive(Default)]
struct Navtech {
    /// Layouts by schema id (read from the bag's schema text).
    layouts: HashMap<u16, navtech::MsgLayout>,
    config: Option<(navtech::RadarConfiguration, String)>,
    scan: NavtechScan,
    last_encoder: Option<u16>,
    scans: usize,
    /// Leading / trailing partial rotations dropped.
    partial: usize,
}

/// Where a message's data sits in the bag.
#[derive(Debug, Clone, Copy)]
struct Loc {
    chunk: Option<(i64, i64, i64)>,
    compression: Compression,
    data_offset: i64,
    data_length: i64,
}

/// One scan or sweep read, hashed and decoded by the reader thread.
struct ReadScan {
    topic: String,
    t_us: i64,
    size_bytes: i64,
    blake3: String,
    /// Kept only when copying into the blob store.
    bytes: Option<Vec<u8>>,
    loc: Loc,
    kind: ScanKind,
    /// Bytes of the bag read so far (progress).
    bag_pos: u64,
    /// `<bag>: topic T, message i` (for later errors).
    source: String,
}

enum ScanKind {
    Radar(NewRadarScan),
    Lidar { num_points: i64 },
}

/// What the reader knows at the end of the bag.
struct ReaderEnd {
    blake3: String,
    bytes_read: u64,
    lidar_poses: Vec<PoseSample>,
    radar_poses: Vec<PoseSample>,
    transforms: Vec<(TransformStamped, String)>,
    misc_metadata: Option<(MiscCalibration, String)>,
}

struct ChannelInfo {
    topic: String,
    schema: String,
    schema_id: u16,
    encoding: String,
    role: Option<Role>,
    /// Messages seen on this channel's topic so far.
    count: u64,
    last_stamp_us: Option<i64>,
}

/// The reader: everything except the database.
struct Reader {
    bag_name: String,
    map: TopicMap,
    roles: HashMap<String, Role>,
    /// Schema id -> (name, encoding, data).
    schemas: HashMap<u16, (String, String, Vec<u8>)>,
    channels: HashMap<u16, ChannelInfo>,
    messages: u64,
    keep_bytes: bool,
    decode: RadarDecodeOptions,
    lidar_poses: Vec<PoseSample>,
    radar_poses: Vec<PoseSample>,
    transforms: Vec<(TransformStamped, String)>,
    misc_metadata: Option<(MiscCalibration, String)>,
    /// The last message read (for errors about a later corrupt chunk).
    last: Option<String>,
    navtech: Navtech,
    /// Messages on the CompressedImage radar topic.
    png_scans: usize,
}

impl Reader {
    fn chunk_error(&self, offset: u64, header: &ChunkHeader, m: String) -> Error {
        Error::input(
            &self.bag_name,
            format!(
                "corrupt chunk at byte {offset} (log times {}..{} ns, after bag message {}{}): {m}",
                header.message_start_time,
                header.message_end_time,
                self.messages,
                self.last
                    .as_ref()
                    .map(|l| format!("; last message read: {l}"))
                    .unwrap_or_default()
            ),
        )
    }

    /// One record of the data section or of a chunk (as parsed by the
    /// `mcap` crate); `loc(n)` places the byte `n` bytes into the record.
    fn record(
        &mut self,
        record: Record<'_>,
        loc: impl Fn(usize) -> Loc,
        bag_pos: u64,
        out: &mut dyn FnMut(ReadScan) -> Result<()>,
    ) -> Result<()> {
        match record {
            Record::Schema { header, data } => {
                self.schemas
                    .insert(header.id, (header.name, header.encoding, data.into_owned()));
            }
            Record::Channel(c) => {
                let (schema, _, _) = self.schemas.get(&c.schema_id).cloned().unwrap_or_default();
                let role = self.roles.get(&c.topic).copied();
                // A channel defined again (in another chunk) keeps its count
                // and last stamp.
                let count = self
                    .channels
                    .values()
                    .filter(|o| o.topic == c.topic)
                    .map(|o| o.count)
                    .max()
                    .unwrap_or(0);
                let last_stamp_us = self.channels.get(&c.id).and_then(|o| o.last_stamp_us);
                self.channels.insert(
                    c.id,
                    ChannelInfo {
                        topic: c.topic,
                        schema,
                        schema_id: c.schema_id,
                        encoding: c.message_encoding,
                        role,
                        count,
                        last_stamp_us,
                    },
                );
            }
            Record::Metadata(m) if m.name == MISC_CALIBRATION_METADATA => {
                let source = format!("{}: metadata `{}`", self.bag_name, m.name);
                let mut c = MiscCalibration::default();
                for (key, slot) in [
                    ("radar_offset", &mut c.radar_offset_m),
                    ("radar_doppler_beta", &mut c.radar_doppler_beta_s),
                    ("wheel_radius", &mut c.wheel_radius_m),
                ] {
                    if let Some(v) = m.metadata.get(key) {
                        *slot = v
                            .trim()
                            .parse::<f64>()
                            .ok()
                            .filter(|x| x.is_finite())
                            .ok_or_else(|| {
                                Error::input(
                                    &source,
                                    format!("key {key}: `{v}` is not a finite number"),
                                )
                            })?;
                    }
                }
                self.misc_metadata = Some((c, source));
            }
            Record::Message { header, data } => {
                let channel_id = header.channel_id;
                let data: &[u8] = &data;
                self.messages += 1;
                let bag_index = self.messages - 1;
                let Some(ch) = self.channels.get_mut(&channel_id) else {
                    return Err(Error::input(
                        &self.bag_name,
                        format!(
                            "bag message {bag_index} (near byte {bag_pos}) is on channel {channel_id}, which no Channel record defined"
                        ),
                    ));
                };
                let index = ch.count;
                ch.count += 1;
                let Some(role) = ch.role else {
                    return Ok(());
                };
                let source = format!(
                    "{}: topic {}, message {index} (bag message {bag_index})",
                    self.bag_name, ch.topic
                );
                self.last = Some(source.clone());
                let field_err =
                    |field: &str, m: String| Error::input(format!("{source} (field {field})"), m);
                if !role.schemas().contains(&ch.schema.as_str()) {
                    let hint = if navtech::FFT_SCHEMAS.contains(&ch.schema.as_str()) {
                        "; Navtech's per-azimuth driver messages are read from the topic [topics] navtech_fft of the map"
                    } else {
                        ""
                    };
                    return Err(field_err(
                        "schema",
                        format!(
                            "unknown schema `{}` on a mapped topic: expected `{}`{hint}",
                            ch.schema,
                            role.schemas().join("` or `")
                        ),
                    ));
                }
                if ch.encoding != "cdr" {
                    return Err(field_err(
                        "message_encoding",
                        format!("`{}` is not `cdr` (ROS 2)", ch.encoding),
                    ));
                }
                let mut r = CdrReader::new(data, &source)?;
                let frames = &self.map.frames;
                let check_stamp = |ch: &mut ChannelInfo, t_us: i64| -> Result<()> {
                    if let Some(prev) = ch.last_stamp_us
                        && t_us <= prev
                    {
                        return Err(field_err(
                            "header.stamp",
                            format!(
                                "timestamps going backwards: {t_us} us is not after {prev} us of message {}",
                                index - 1
                            ),
                        ));
                    }
                    ch.last_stamp_us = Some(t_us);
                    Ok(())
                };
                let check_frame = |field: &str, got: &str, want: &str| -> Result<()> {
                    if got != want {
                        return Err(field_err(
                            field,
                            format!(
                                "frame `{got}`, expected `{want}` (set [frames] in the topics map)"
                            ),
                        ));
                    }
                    Ok(())
                };
                let loc = loc(MESSAGE_DATA_START);
                let loc = Loc {
                    data_length: data.len() as i64,
                    ..loc
                };
                match role {
                    Role::NavtechFft | Role::NavtechConfig => {
                        let schema_id = ch.schema_id;
                        if !self.navtech.layouts.contains_key(&schema_id) {
                            let text = self
                                .schemas
                                .get(&schema_id)
                                .map(|s| String::from_utf8_lossy(&s.2).into_owned())
                                .unwrap_or_default();
                            let layout = navtech::MsgLayout::parse(
                                &text,
                                &format!("{source} (schema `{}`)", ch.schema),
                            )?;
                            self.navtech.layouts.insert(schema_id, layout);
                        }
                        let layout = &self.navtech.layouts[&schema_id];
                        if role == Role::NavtechConfig {
                            let c = navtech::RadarConfiguration::decode(layout, &mut r)?;
                            if let Some((prev, _)) = &self.navtech.config
                                && (prev.encoder_size != c.encoder_size
                                    || prev.bin_size_m != c.bin_size_m)
                            {
                                return Err(field_err(
                                    "bin_size",
                                    format!(
                                        "the radar configuration changed within the bag (encoder_size {} -> {}, bin_size {} -> {} m): split the bag",
                                        prev.encoder_size,
                                        c.encoder_size,
                                        prev.bin_size_m,
                                        c.bin_size_m
                                    ),
                                ));
                            }
                            self.navtech.config = Some((c, source));
                            return Ok(());
                        }
                        let az = navtech::FftAzimuth::decode(layout, &mut r)?;
                        check_frame("header.frame_id", &az.header.frame_id, &frames.radar)?;
                        let t_us = az.header.stamp.to_us();
                        check_stamp(ch, t_us)?;
                        let topic = ch.topic.clone();
                        let wrapped = self.navtech.last_encoder.is_some_and(|p| az.azimuth <= p);
                        if wrapped {
                            self.flush_navtech(false, out)?;
                        }
                        self.navtech.last_encoder = Some(az.azimuth);
                        let n = &mut self.navtech.scan;
                        if n.timestamps_us.is_empty() {
                            n.num_bins = az.data.len();
                            n.first_source = source.clone();
                            n.topic = topic;
                        } else if az.data.len() != n.num_bins {
                            return Err(field_err(
                                "data",
                                format!(
                                    "{} range bins, the earlier azimuths of this rotation have {}",
                                    az.data.len(),
                                    n.num_bins
                                ),
                            ));
                        }
                        n.timestamps_us.push(t_us);
                        n.encoders.push(az.azimuth);
                        n.power.extend_from_slice(az.data);
                    }
                    Role::Radar => {
                        self.png_scans += 1;
                        let img = CompressedImage::decode(&mut r)?;
                        check_frame("header.frame_id", &img.header.frame_id, &frames.radar)?;
                        if !img.format.to_ascii_lowercase().contains("png") {
                            return Err(field_err(
                                "format",
                                format!("`{}` is not png (the Boreas polar radar PNG)", img.format),
                            ));
                        }
                        let t_us = img.header.stamp.to_us();
                        check_stamp(ch, t_us)?;
                        let topic = ch.topic.clone();
                        let scan = decode_radar_png(
                            img.data,
                            &format!("{source} (field data)"),
                            &self.decode,
                        )?;
                        out(ReadScan {
                            topic,
                            t_us,
                            size_bytes: img.data.len() as i64,
                            blake3: files::hash_hex(img.data),
                            bytes: self.keep_bytes.then(|| img.data.to_vec()),
                            loc,
                            kind: ScanKind::Radar(NewRadarScan {
                                idx: 0,
                                timestamp_us: t_us,
                                file_id: 0,
                                num_azimuths: scan.num_azimuths() as i64,
                                num_bins: scan.num_bins as i64,
                                resolution_m: scan.resolution_m,
                                first_row_us: scan.timestamps_us[0],
                                last_row_us: *scan.timestamps_us.last().unwrap_or(&t_us),
                            }),
                            bag_pos,
                            source,
                        })?;
                    }
                    Role::Lidar => {
                        let cloud = PointCloud2::decode(&mut r)?;
                        check_frame("header.frame_id", &cloud.header.frame_id, &frames.lidar)?;
                        let t_us = cloud.header.stamp.to_us();
                        check_stamp(ch, t_us)?;
                        let topic = ch.topic.clone();
                        let (points, _dropped) = pointcloud_to_lidar_points(&cloud, &source)?;
                        let mut bin = Vec::with_capacity(points.len() * 24);
                        radlab_core::boreas::encode_lidar_bin(&points, &mut bin);
                        out(ReadScan {
                            topic,
                            t_us,
                            size_bytes: bin.len() as i64,
                            blake3: files::hash_hex(&bin),
                            bytes: self.keep_bytes.then_some(bin),
                            loc,
                            kind: ScanKind::Lidar {
                                num_points: points.len() as i64,
                            },
                            bag_pos,
                            source,
                        })?;
                    }
                    Role::LidarOdom | Role::RadarOdom => {
                        let m = Odometry::decode(&mut r)?;
                        let want = if role == Role::LidarOdom {
                            &frames.lidar
                        } else {
                            &frames.radar
                        };
                        check_frame("child_frame_id", &m.child_frame_id, want)?;
                        check_stamp(ch, m.header.stamp.to_us())?;
                        let p = m.to_pose_sample(&source)?;
                        if role == Role::LidarOdom {
                            self.lidar_poses.push(p);
                        } else {
                            self.radar_poses.push(p);
                        }
                    }
                    Role::TfStatic => {
                        let m = TfMessage::decode(&mut r)?;
                        for (i, t) in m.transforms.into_iter().enumerate() {
                            self.transforms
                                .push((t, format!("{source} (field transforms[{i}])")));
                        }
                    }
                }
            }
            _ => {}
        }
        Ok(())
    }

    /// The rotation assembled so far as a scan: encoded as a Boreas polar
    /// PNG (kept as a blob: it spans hundreds of messages, so it is no slice
    /// of the bag) and handed to `out`. A rotation with fewer than
    /// [`MIN_AZIMUTHS`] azimuths is dropped when it is the first or the last
    /// of the bag (recording started or stopped mid-rotation) and refused
    /// anywhere else.
    fn flush_navtech(
        &mut self,
        at_end: bool,
        out: &mut dyn FnMut(ReadScan) -> Result<()>,
    ) -> Result<()> {
        let scan = std::mem::take(&mut self.navtech.scan);
        if scan.timestamps_us.is_empty() {
            return Ok(());
        }
        if scan.timestamps_us.len() < MIN_AZIMUTHS && (self.navtech.scans == 0 || at_end) {
            self.navtech.partial += 1;
            return Ok(());
        }
        let source = &scan.first_source;
        let (encoder_size, config_resolution) = match &self.navtech.config {
            Some((c, _)) => (c.encoder_size, Some(c.bin_size_m)),
            None => (ENCODER_SIZE as u16, None),
        };
        let Some(resolution_m) = self
            .map
            .calibration
            .radar_resolution_m
            .or(config_resolution)
        else {
            return Err(Error::input(
                format!("{source} (field data)"),
                format!(
                    "no radar configuration message on topic {} before this rotation, so its range resolution is unknown (or set [calibration] radar_resolution_m in the map)",
                    self.map.topics.navtech_config
                ),
            ));
        };
        let encoders = scan
            .encoders
            .iter()
            .map(|e| {
                if u32::from(encoder_size) == ENCODER_SIZE {
                    *e
                } else {
                    ((u64::from(*e) * u64::from(ENCODER_SIZE) + u64::from(encoder_size) / 2)
                        / u64::from(encoder_size)) as u16
                }
            })
            .collect();
        let rows = scan.timestamps_us.len();
        let polar = RadarScan {
            timestamps_us: scan.timestamps_us,
            encoders,
            chirp_bytes: vec![255; rows],
            num_bins: scan.num_bins,
            power: scan.power,
            resolution_m,
            range_offset_m: self.decode.range_offset_m,
        };
        let png = encode_radar_png(&polar).map_err(|e| {
            Error::input(
                format!("{source} (rotation of {rows} azimuths)"),
                e.to_string(),
            )
        })?;
        let t_us = polar.timestamp_us();
        self.navtech.scans += 1;
        out(ReadScan {
            topic: scan.topic,
            t_us,
            size_bytes: png.len() as i64,
            blake3: files::hash_hex(&png),
            bytes: Some(png),
            loc: Loc {
                chunk: None,
                compression: Compression::None,
                data_offset: 0,
                data_length: 0,
            },
            kind: ScanKind::Radar(NewRadarScan {
                idx: 0,
                timestamp_us: t_us,
                file_id: 0,
                num_azimuths: rows as i64,
                num_bins: polar.num_bins as i64,
                resolution_m,
                first_row_us: polar.timestamps_us[0],
                last_row_us: *polar.timestamps_us.last().unwrap_or(&t_us),
            }),
            bag_pos: 0,
            source: scan.first_source.clone(),
        })
    }

    /// At the end of the bag: the last rotation, and the check that radar
    /// scans came from one source only.
    fn finish_navtech(&mut self, out: &mut dyn FnMut(ReadScan) -> Result<()>) -> Result<()> {
        self.flush_navtech(true, out)?;
        if self.navtech.scans > 0 && self.png_scans > 0 {
            return Err(Error::input(
                &self.bag_name,
                format!(
                    "radar scans on both {} (CompressedImage) and {} (Navtech FFT messages): map only one of them",
                    self.map.topics.radar, self.map.topics.navtech_fft
                ),
            ));
        }
        Ok(())
    }

    /// Read the whole bag (streamed by [`mcap_io::stream_records`]),
    /// calling `out` for every scan and sweep.
    fn run(
        mut self,
        path: &Path,
        out: &mut dyn FnMut(ReadScan) -> Result<()>,
    ) -> Result<ReaderEnd> {
        let file = File::open(path)
            .map_err(|e| Error::input(&self.bag_name, format!("cannot open: {e}")))?;
        let mut hasher = blake3::Hasher::new();
        let read = std::cell::Cell::new(0u64);
        // After DataEnd: the summary section (repeated schemas, channels,
        // indexes), hashed but not interpreted.
        let mut in_summary = false;
        let streamed = mcap_io::stream_records(
            file,
            |b| {
                hasher.update(b);
                read.set(read.get() + b.len() as u64);
            },
            |place, record| -> Result<()> {
                match &record {
                    Record::DataEnd(_) => in_summary = true,
                    Record::Footer(_) | Record::Header(_) => {}
                    _ if in_summary => {}
                    _ => {
                        let loc = |data_in_rec: usize| match place {
                            Place::File(offset) => Loc {
                                chunk: None,
                                compression: Compression::None,
                                data_offset: (offset as usize + data_in_rec) as i64,
                                data_length: 0,
                            },
                            Place::Chunk { chunk, offset } => match chunk.compression {
                                Compression::None => Loc {
                                    chunk: None,
                                    compression: Compression::None,
                                    data_offset: (chunk.records_offset + offset) as i64
                                        + data_in_rec as i64,
                                    data_length: 0,
                                },
                                compression => Loc {
                                    chunk: Some((
                                        chunk.records_offset as i64,
                                        chunk.records_len as i64,
                                        chunk.header.uncompressed_size as i64,
                                    )),
                                    compression,
                                    data_offset: offset as i64 + data_in_rec as i64,
                                    data_length: 0,
                                },
                            },
                        };
                        self.record(record, loc, read.get(), out)?;
                    }
                }
                Ok(())
            },
        );
        let end = match streamed {
            Ok(end) => end,
            Err(StreamError::Visit(e)) => return Err(e),
            Err(StreamError::Io(e)) => {
                return Err(Error::input(
                    &self.bag_name,
                    format!("byte {}: cannot read: {e}", read.get()),
                ));
            }
            Err(StreamError::Mcap {
                chunk: Some(c),
                message,
                ..
            }) => return Err(self.chunk_error(c.record_offset, &c.header, message)),
            Err(StreamError::Mcap { at, message, .. }) => {
                return Err(Error::input(
                    &self.bag_name,
                    format!("byte {at}: {message}"),
                ));
            }
        };
        self.finish_navtech(out)?;
        Ok(ReaderEnd {
            blake3: hasher.finalize().to_hex().to_string(),
            bytes_read: end.bytes_read,
            lidar_poses: self.lidar_poses,
            radar_poses: self.radar_poses,
            transforms: self.transforms,
            misc_metadata: self.misc_metadata,
        })
    }
}

/// The transform `parent -> child` (`T_parent_child`) from `/tf_static`; the
/// inverse direction is accepted too.
fn find_transform(
    transforms: &[(TransformStamped, String)],
    parent: &str,
    child: &str,
    bag: &str,
    topic: &str,
) -> Result<nalgebra::Isometry3<f64>> {
    for (t, source) in transforms {
        if t.header.frame_id == parent && t.child_frame_id == child {
            return Ok(t.isometry(source, "transform")?);
        }
        if t.header.frame_id == child && t.child_frame_id == parent {
            return Ok(t.isometry(source, "transform")?.inverse());
        }
    }
    let found: Vec<String> = transforms
        .iter()
        .map(|(t, _)| format!("{} -> {}", t.header.frame_id, t.child_frame_id))
        .collect();
    Err(Error::input(
        bag,
        format!(
            "topic {topic}: no transform {parent} -> {child} (T_{parent}_{child}); found: [{}]",
            found.join(", ")
        ),
    ))
}

/// Ingest the MCAP bag at `path` (`opts.map`: a topics map file).
pub async fn ingest_mcap(
    store: &Store,
    path: &Path,
    opts: &IngestOptions,
    progress: &dyn Progress,
) -> Result<IngestOutcome> {
    // Blobs this ingest created (assembled Navtech scans): removed again
    // when it fails, so a failed ingest leaves nothing behind.
    let mut new_blobs: Vec<String> = Vec::new();
    let r = ingest_mcap_inner(store, path, opts, progress, &mut new_blobs).await;
    if r.is_err()
        && !new_blobs.is_empty()
        && let Err(c) = store.delete_unreferenced_blobs(&new_blobs).await
    {
        tracing::warn!(
            "failed MCAP ingest: cannot remove its {} new blobs: {c}",
            new_blobs.len()
        );
    }
    r
}

async fn ingest_mcap_inner(
    store: &Store,
    path: &Path,
    opts: &IngestOptions,
    progress: &dyn Progress,
    new_blobs: &mut Vec<String>,
) -> Result<IngestOutcome> {
    let bag_path = path
        .canonicalize()
        .map_err(|e| Error::input(path.display().to_string(), format!("cannot open bag: {e}")))?;
    let bag_str = bag_path.display().to_string();
    let bag_file_name = bag_path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| bag_str.clone());
    let name = opts.name.clone().unwrap_or_else(|| {
        bag_path
            .file_stem()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_else(|| bag_str.clone())
    });
    let map = match &opts.map {
        Some(m) => {
            let text = std::fs::read_to_string(m)
                .map_err(|e| Error::input(m.display().to_string(), format!("cannot read: {e}")))?;
            parse_topic_map(&text, &m.display().to_string())?
        }
        None => TopicMap::default(),
    };

    if let Some(existing) = sequences::find_sequence_by_root(&store.pool, &bag_str).await? {
        return crate::ingest::existing_outcome(store, existing).await;
    }

    let size_bytes = std::fs::metadata(&bag_path)
        .map_err(|e| Error::input(&bag_str, format!("cannot stat: {e}")))?
        .len();
    let t = &map.topics;
    let roles: HashMap<String, Role> = [
        (t.lidar.clone(), Role::Lidar),
        (t.radar.clone(), Role::Radar),
        (t.navtech_fft.clone(), Role::NavtechFft),
        (t.navtech_config.clone(), Role::NavtechConfig),
        (t.lidar_odom.clone(), Role::LidarOdom),
        (t.radar_odom.clone(), Role::RadarOdom),
        (t.tf_static.clone(), Role::TfStatic),
    ]
    .into_iter()
    .collect();
    let reader = Reader {
        bag_name: bag_str.clone(),
        map: map.clone(),
        roles,
        schemas: HashMap::new(),
        channels: HashMap::new(),
        messages: 0,
        keep_bytes: opts.copy,
        decode: RadarDecodeOptions {
            resolution_m: None,
            range_offset_m: map
                .calibration
                .radar_offset_m
                .unwrap_or(MiscCalibration::default().radar_offset_m),
        },
        lidar_poses: Vec::new(),
        radar_poses: Vec::new(),
        transforms: Vec::new(),
        misc_metadata: None,
        last: None,
        navtech: Navtech::default(),
        png_scans: 0,
    };

    let mut tx = store
        .pool
        .begin()
        .await
        .map_err(radlab_store::Error::from)?;
    let created_us = now_us();
    let placeholder = CalibrationRecord {
        T_applanix_lidar: isometry_to_rows(&nalgebra::Isometry3::identity()),
        T_radar_lidar: isometry_to_rows(&nalgebra::Isometry3::identity()),
        radar_offset_m: 0.0,
        radar_doppler_beta_s: 0.0,
        wheel_radius_m: 0.0,
    };
    let sequence_id = sequences::insert_sequence(
        &mut tx,
        &name,
        &bag_str,
        opts.copy,
        &placeholder,
        created_us,
    )
    .await?;
    // The bag itself: size now, hash once it has been read.
    let bag_file_id = sequences::insert_file(
        &mut tx,
        sequence_id,
        &bag_file_name,
        "in-place",
        &bag_str,
        size_bytes as i64,
        "",
    )
    .await?;

    let (sender, mut receiver) = tokio::sync::mpsc::channel::<ReadScan>(8);
    let reader_path = bag_path.clone();
    let reader_thread = std::thread::spawn(move || {
        reader.run(&reader_path, &mut |s| {
            sender.blocking_send(s).map_err(|_| Error::Cancelled)
        })
    });

    let mut outcome: Result<()> = Ok(());
    let (mut radar_n, mut lidar_n) = (0i64, 0i64);
    let mut radar_stamps: Vec<(i64, String)> = Vec::new();
    let mut lidar_stamps: Vec<(i64, String)> = Vec::new();
    let mut spans: Option<(i64, i64)> = None;
    let mut widen = |a: i64, b: i64| {
        spans = Some(match spans {
            None => (a, b),
            Some((x, y)) => (x.min(a), y.max(b)),
        })
    };
    while let Some(s) = receiver.recv().await {
        let bag_pos = s.bag_pos;
        let step = async {
            let rel_path = format!("{bag_file_name}#{}/{}", s.topic, s.t_us);
            let (storage, location) = match s.bytes {
                Some(bytes) => {
                    let (key, created) = store.put_blob_new(&s.blake3, bytes).await?;
                    if created {
                        new_blobs.push(key.clone());
                    }
                    ("blob", key)
                }
                None => ("in-place", bag_str.clone()),
            };
            let file_id = sequences::insert_file(
                &mut tx,
                sequence_id,
                &rel_path,
                storage,
                &location,
                s.size_bytes,
                &s.blake3,
            )
            .await?;
            if storage == "in-place" {
                let payload = match s.kind {
                    ScanKind::Radar(_) => SlicePayload::CompressedImageData,
                    ScanKind::Lidar { .. } => SlicePayload::PointCloud2BoreasBin,
                };
                bag::insert_slice(
                    &mut tx,
                    &NewSlice {
                        file_id,
                        container_id: bag_file_id,
                        chunk: s.loc.chunk,
                        compression: s.loc.compression,
                        data_offset: s.loc.data_offset,
                        data_length: s.loc.data_length,
                        payload,
                    },
                )
                .await?;
            }
            match s.kind {
                ScanKind::Radar(mut scan) => {
                    scan.idx = radar_n;
                    scan.file_id = file_id;
                    radar_n += 1;
                    widen(scan.first_row_us.min(s.t_us), scan.last_row_us.max(s.t_us));
                    sequences::insert_radar_scan(&mut tx, sequence_id, &scan).await?;
                    radar_stamps.push((s.t_us, s.source));
                }
                ScanKind::Lidar { num_points } => {
                    widen(s.t_us, s.t_us);
                    sequences::insert_lidar_frame(
                        &mut tx,
                        sequence_id,
                        lidar_n,
                        s.t_us,
                        file_id,
                        num_points,
                    )
                    .await?;
                    lidar_n += 1;
                    lidar_stamps.push((s.t_us, s.source));
                }
            }
            Ok::<(), Error>(())
        };
        if let Err(e) = step.await {
            outcome = Err(e);
            break;
        }
        let done = (radar_n + lidar_n) as u64;
        if done.is_multiple_of(16)
            && !progress.report(
                0.95 * bag_pos as f64 / size_bytes.max(1) as f64,
                &format!("{radar_n} radar scans, {lidar_n} lidar frames"),
            )
        {
            outcome = Err(Error::Cancelled);
            break;
        }
    }
    drop(receiver);
    let end = reader_thread
        .join()
        .map_err(|_| Error::Internal("MCAP reader thread panicked".into()))?;
    outcome?;
    let end = end?;
    if end.bytes_read != size_bytes {
        return Err(Error::input(
            &bag_str,
            format!(
                "changed while being read: {} bytes read, {size_bytes} at the start",
                end.bytes_read
            ),
        ));
    }

    // Poses, coverage, calibration.
    let topics = &map.topics;
    let check_cover = |poses: Vec<PoseSample>,
                       stamps: &[(i64, String)],
                       odom_topic: &str|
     -> Result<Option<PoseTrack>> {
        if stamps.is_empty() && poses.is_empty() {
            return Ok(None);
        }
        if poses.is_empty() {
            return Err(Error::input(
                &bag_str,
                format!(
                    "topic {odom_topic}: no messages, but the sensor has data, so its poses are required"
                ),
            ));
        }
        let track = PoseTrack::new(poses, &format!("{bag_str}: topic {odom_topic}"))?;
        for (t_us, source) in stamps {
            if !track.contains(*t_us) {
                let (a, b) = track.span_us();
                return Err(Error::input(
                    format!("{source} (field header.stamp)"),
                    format!(
                        "sensor timestamp {t_us} us is outside the pose span [{a}, {b}] of topic {odom_topic}"
                    ),
                ));
            }
        }
        Ok(Some(track))
    };
    if radar_n == 0 && lidar_n == 0 {
        return Err(Error::input(
            &bag_str,
            format!(
                "no messages on topics {} or {}: nothing to ingest (see --map)",
                topics.radar, topics.lidar
            ),
        ));
    }
    let radar_track = check_cover(end.radar_poses, &radar_stamps, &topics.radar_odom)?;
    let lidar_track = check_cover(end.lidar_poses, &lidar_stamps, &topics.lidar_odom)?;
    let f = &map.frames;
    let t_applanix_lidar = find_transform(
        &end.transforms,
        &f.applanix,
        &f.lidar,
        &bag_str,
        &topics.tf_static,
    )?;
    let t_radar_lidar = find_transform(
        &end.transforms,
        &f.radar,
        &f.lidar,
        &bag_str,
        &topics.tf_static,
    )?;
    let misc = end.misc_metadata.map(|m| m.0).unwrap_or_default();
    let c = &map.calibration;
    let calibration = CalibrationRecord {
        T_applanix_lidar: isometry_to_rows(&t_applanix_lidar),
        T_radar_lidar: isometry_to_rows(&t_radar_lidar),
        radar_offset_m: c.radar_offset_m.unwrap_or(misc.radar_offset_m),
        radar_doppler_beta_s: c.radar_doppler_beta_s.unwrap_or(misc.radar_doppler_beta_s),
        wheel_radius_m: c.wheel_radius_m.unwrap_or(misc.wheel_radius_m),
    };
    sequences::set_sequence_calibration(&mut tx, sequence_id, &calibration).await?;
    sequences::set_file_hash(&mut tx, bag_file_id, &end.blake3).await?;
    if let Some(t) = &radar_track {
        sequences::insert_poses(&mut tx, sequence_id, "radar", t.samples()).await?;
    }
    if let Some(t) = &lidar_track {
        sequences::insert_poses(&mut tx, sequence_id, "lidar", t.samples()).await?;
    }
    if let Some((a, b)) = spans {
        sequences::set_sequence_span(&mut tx, sequence_id, a, b).await?;
    }
    tx.commit().await.map_err(radlab_store::Error::from)?;
    progress.report(1.0, "ingested");
    Ok(IngestOutcome {
        sequence_id,
        name,
        created: true,
        radar_scans: radar_n as usize,
        lidar_frames: lidar_n as usize,
        label_versions: Vec::new(),
        detection_sets: 0,
    })
}
