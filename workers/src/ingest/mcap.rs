//! Ingest of a ROS 2 MCAP bag (`radlab ingest FILE.mcap [--map topics.toml]`,
//! `POST /sequences` with an `.mcap` path): the same sequence rows as the
//! folder ingest of the same drive ([`crate::ingest`]), with every scan and
//! sweep referenced in place as a slice of the bag ([`radlab_store::bag`]).
//!
//! - **Streaming**: one reader thread reads the bag front to back once
//!   (never seeking, never holding more than one chunk), hashes it (BLAKE3),
//!   decompresses each chunk (zstd, lz4 or none), checks its CRC, decodes
//!   every mapped message fully and hands a small summary per scan to the
//!   database writer through a bounded channel. Poses (a few hundred bytes
//!   per sample) and `/tf_static` are kept until the end.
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
//! Not read from a bag: labels and detector views (post them with
//! `POST /sequences/{id}/detections`); Navtech's per-azimuth driver
//! messages (refused with a message saying so, see [`radlab_core::ros2`]).

use std::collections::HashMap;
use std::fs::File;
use std::io::{BufReader, Read};
use std::path::Path;

use radlab_core::boreas::{
    MiscCalibration, PoseSample, PoseTrack, RadarDecodeOptions, decode_radar_png,
};
use radlab_core::ros2::{
    CdrReader, CompressedImage, Odometry, PointCloud2, TfMessage, TransformStamped,
    pointcloud_to_lidar_points,
};
use radlab_store::bag::{self, Compression, MESSAGE_DATA_START, NewSlice, SlicePayload};
use radlab_store::sequences::{self, CalibrationRecord, NewRadarScan, isometry_to_rows};
use radlab_store::{Store, files, now_us};

use crate::ingest::{IngestOptions, IngestOutcome, Progress};
use crate::mcap_io::{self, ChunkHeader, op};
use crate::mcap_map::{TopicMap, parse_topic_map};
use crate::{Error, Result};

const MAGIC: &[u8; 8] = mcap_io::MAGIC;
/// Refuse records larger than this (a corrupt length field would otherwise
/// ask for an absurd allocation).
const MAX_RECORD_BYTES: u64 = 1 << 31;
pub use crate::mcap_map::MISC_CALIBRATION_METADATA;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
enum Role {
    Lidar,
    Radar,
    LidarOdom,
    RadarOdom,
    TfStatic,
}

impl Role {
    fn schema(&self) -> &'static str {
        match self {
            Role::Lidar => PointCloud2::SCHEMA,
            Role::Radar => CompressedImage::SCHEMA,
            Role::LidarOdom | Role::RadarOdom => Odometry::SCHEMA,
            Role::TfStatic => TfMessage::SCHEMA,
        }
    }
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
    encoding: String,
    role: Option<Role>,
    /// Messages seen on this channel's topic so far.
    count: u64,
    last_stamp_us: Option<i64>,
}

/// A hashing, position-counting reader over the bag.
struct BagReader {
    r: BufReader<File>,
    pos: u64,
    hasher: blake3::Hasher,
    name: String,
}

impl BagReader {
    fn read_exact(&mut self, buf: &mut [u8]) -> Result<()> {
        self.r.read_exact(buf).map_err(|e| {
            Error::input(
                &self.name,
                format!("byte {}: truncated or unreadable ({e})", self.pos),
            )
        })?;
        self.hasher.update(buf);
        self.pos += buf.len() as u64;
        Ok(())
    }
    /// `Ok(None)` at a clean end of file.
    fn record_header(&mut self) -> Result<Option<(u8, u64)>> {
        let mut h = [0u8; 9];
        let n = read_some(&mut self.r, &mut h).map_err(|e| Error::input(&self.name, e))?;
        if n == 0 {
            return Ok(None);
        }
        if n < 9 {
            return Err(Error::input(
                &self.name,
                format!("byte {}: truncated record header", self.pos),
            ));
        }
        self.hasher.update(&h);
        self.pos += 9;
        let len = u64::from_le_bytes(h[1..9].try_into().expect("8 bytes"));
        Ok(Some((h[0], len)))
    }
    fn body(&mut self, len: u64, buf: &mut Vec<u8>) -> Result<()> {
        if len > MAX_RECORD_BYTES {
            return Err(Error::input(
                &self.name,
                format!(
                    "byte {}: record of {len} bytes is larger than {MAX_RECORD_BYTES} (corrupt length?)",
                    self.pos - 9
                ),
            ));
        }
        buf.resize(len as usize, 0);
        self.read_exact(buf)
    }
    /// Hash the rest (bytes after the end magic are hashed too).
    fn finish(mut self) -> Result<(String, u64)> {
        let mut buf = vec![0u8; 1 << 16];
        loop {
            let n = self
                .r
                .read(&mut buf)
                .map_err(|e| Error::input(&self.name, format!("cannot read: {e}")))?;
            if n == 0 {
                break;
            }
            self.hasher.update(&buf[..n]);
            self.pos += n as u64;
        }
        Ok((self.hasher.finalize().to_hex().to_string(), self.pos))
    }
}

fn read_some(r: &mut impl Read, buf: &mut [u8]) -> std::result::Result<usize, String> {
    let mut n = 0;
    while n < buf.len() {
        match r.read(&mut buf[n..]) {
            Ok(0) => break,
            Ok(k) => n += k,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(e) => return Err(format!("cannot read: {e}")),
        }
    }
    Ok(n)
}

/// The reader: everything except the database.
struct Reader {
    bag_name: String,
    map: TopicMap,
    roles: HashMap<String, Role>,
    schemas: HashMap<u16, (String, String)>,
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

    /// One record of the data section or of a chunk.
    fn record(
        &mut self,
        opcode: u8,
        body: &[u8],
        loc: impl Fn(usize) -> Loc,
        bag_pos: u64,
        out: &mut dyn FnMut(ReadScan) -> Result<()>,
    ) -> Result<()> {
        match opcode {
            op::SCHEMA | op::CHANNEL | op::METADATA => {
                let bad = |e: String| {
                    Error::input(
                        &self.bag_name,
                        format!("record {opcode:#04x} near byte {bag_pos}: {e}"),
                    )
                };
                match opcode {
                    op::SCHEMA => {
                        let sch = mcap_io::Schema::parse(body).map_err(bad)?;
                        self.schemas.insert(sch.id, (sch.name, sch.encoding));
                    }
                    op::CHANNEL => {
                        let c = mcap_io::Channel::parse(body).map_err(bad)?;
                        let (schema, _) =
                            self.schemas.get(&c.schema_id).cloned().unwrap_or_default();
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
                                encoding: c.message_encoding,
                                role,
                                count,
                                last_stamp_us,
                            },
                        );
                    }
                    _ => {
                        let m = mcap_io::Metadata::parse(body).map_err(bad)?;
                        if m.name == MISC_CALIBRATION_METADATA {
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
                    }
                }
            }
            op::MESSAGE => {
                if body.len() < MESSAGE_DATA_START - 9 {
                    return Err(Error::input(
                        &self.bag_name,
                        format!(
                            "message record near byte {bag_pos} is {} bytes, too short",
                            body.len()
                        ),
                    ));
                }
                let channel_id = u16::from_le_bytes([body[0], body[1]]);
                let data = &body[MESSAGE_DATA_START - 9..];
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
                if ch.schema != role.schema() {
                    let hint = if ch.schema.to_ascii_lowercase().contains("navtech")
                        || ch.schema.contains("FftData")
                    {
                        "; Navtech's per-azimuth driver messages are not supported yet: publish the Boreas polar PNG as sensor_msgs/msg/CompressedImage"
                    } else {
                        ""
                    };
                    return Err(field_err(
                        "schema",
                        format!(
                            "unknown schema `{}` on a mapped topic: expected `{}`{hint}",
                            ch.schema,
                            role.schema()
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
                    Role::Radar => {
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

    /// Read the whole bag, calling `out` for every scan and sweep.
    fn run(
        mut self,
        path: &Path,
        out: &mut dyn FnMut(ReadScan) -> Result<()>,
    ) -> Result<ReaderEnd> {
        let file = File::open(path)
            .map_err(|e| Error::input(&self.bag_name, format!("cannot open: {e}")))?;
        let mut br = BagReader {
            r: BufReader::with_capacity(1 << 20, file),
            pos: 0,
            hasher: blake3::Hasher::new(),
            name: self.bag_name.clone(),
        };
        let mut magic = [0u8; 8];
        br.read_exact(&mut magic)?;
        if &magic != MAGIC {
            return Err(Error::input(
                &self.bag_name,
                "not an MCAP file (the first 8 bytes are not the MCAP magic)",
            ));
        }
        let mut body = Vec::new();
        let mut records = Vec::new();
        let mut saw_footer = false;
        // After DataEnd: the summary section (repeated schemas, channels,
        // indexes), hashed but not interpreted.
        let mut in_summary = false;
        while let Some((opcode, len)) = br.record_header()? {
            let record_start = br.pos - 9;
            br.body(len, &mut body)?;
            let body_start = br.pos - len;
            match opcode {
                op::FOOTER => {
                    saw_footer = true;
                    break;
                }
                op::DATA_END => in_summary = true,
                _ if in_summary => {}
                op::CHUNK => {
                    let header = ChunkHeader::parse(&body).map_err(|e| {
                        Error::input(
                            &self.bag_name,
                            format!("corrupt chunk at byte {record_start}: {e}"),
                        )
                    })?;
                    let data = &body[header.records_at..header.records_at + header.records_len];
                    let records_offset = body_start + header.records_at as u64;
                    let Some(compression) = Compression::from_mcap(&header.compression) else {
                        return Err(self.chunk_error(
                            record_start,
                            &header,
                            format!(
                                "unknown compression `{}` (radlab reads zstd, lz4 and none)",
                                header.compression
                            ),
                        ));
                    };
                    bag::decompress_chunk(
                        compression,
                        data,
                        header.uncompressed_size as usize,
                        &mut records,
                    )
                    .map_err(|m| self.chunk_error(record_start, &header, m))?;
                    if header.uncompressed_crc != 0 {
                        let crc = crc32fast::hash(&records);
                        if crc != header.uncompressed_crc {
                            return Err(self.chunk_error(
                                record_start,
                                &header,
                                format!(
                                    "CRC of the decompressed records is {crc:#010x}, the chunk says {:#010x}",
                                    header.uncompressed_crc
                                ),
                            ));
                        }
                    }
                    let compressed_len = data.len() as i64;
                    let mut p = 0usize;
                    while p < records.len() {
                        if p + 9 > records.len() {
                            return Err(self.chunk_error(
                                record_start,
                                &header,
                                format!("truncated record header at offset {p} of the records"),
                            ));
                        }
                        let opc = records[p];
                        let l =
                            u64::from_le_bytes(records[p + 1..p + 9].try_into().expect("8 bytes"))
                                as usize;
                        let end = p
                            .checked_add(9)
                            .and_then(|s| s.checked_add(l))
                            .filter(|e| *e <= records.len());
                        let Some(end) = end else {
                            return Err(self.chunk_error(
                                record_start,
                                &header,
                                format!(
                                    "record at offset {p} of the records runs past the chunk's end"
                                ),
                            ));
                        };
                        let rec_start = p;
                        let loc = |data_in_rec: usize| match compression {
                            Compression::None => Loc {
                                chunk: None,
                                compression,
                                data_offset: records_offset as i64
                                    + (rec_start + data_in_rec) as i64,
                                data_length: 0,
                            },
                            _ => Loc {
                                chunk: Some((
                                    records_offset as i64,
                                    compressed_len,
                                    header.uncompressed_size as i64,
                                )),
                                compression,
                                data_offset: (rec_start + data_in_rec) as i64,
                                data_length: 0,
                            },
                        };
                        let rec_body = &records[p + 9..end];
                        self.record(opc, rec_body, loc, br.pos, out)?;
                        p = end;
                    }
                }
                _ => {
                    let loc = |data_in_rec: usize| Loc {
                        chunk: None,
                        compression: Compression::None,
                        data_offset: (record_start as usize + data_in_rec) as i64,
                        data_length: 0,
                    };
                    self.record(opcode, &body, loc, br.pos, out)?;
                }
            }
        }
        if !saw_footer {
            return Err(Error::input(
                &self.bag_name,
                format!(
                    "byte {}: the file ends without a footer (truncated bag?)",
                    br.pos
                ),
            ));
        }
        let (blake3, bytes_read) = br.finish()?;
        Ok(ReaderEnd {
            blake3,
            bytes_read,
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
                Some(bytes) => ("blob", store.put_blob(&s.blake3, bytes).await?),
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
