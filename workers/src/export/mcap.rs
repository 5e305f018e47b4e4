//! The `mcap` export: one MCAP file with Foxglove's protobuf schemas that
//! opens in Foxglove and Rerun (docs/design/interfaces.md, "Datasets and exports").
//!
//! | topic | schema | frame | one message per |
//! | --- | --- | --- | --- |
//! | `/radar/cartesian` | `foxglove.CompressedImage` (`png`) | `radar` | scan |
//! | `/labels/boxes` | `foxglove.SceneUpdate` | `radar` | label scan (also when it has no box) |
//! | `/lidar/points` | `foxglove.PointCloud` | `lidar` | lidar frame in the exported span |
//! | `/tf` | `foxglove.FrameTransforms` | `world -> radar`, `radar -> lidar` | scan (+ one static) |
//!
//! **Schemas.** The message types and their schemas come from the `foxglove`
//! crate (the Foxglove SDK, `foxglove::messages`, built without its default
//! features): each schema record holds the crate's serialized
//! `google.protobuf.FileDescriptorSet` of the message (schema encoding
//! `protobuf`), and every channel's message encoding is `protobuf`, as the
//! MCAP registry's well-known encodings define them
//! (<https://mcap.dev/spec/registry>, "protobuf"). Messages are prost
//! encodings of those types. Field meanings are from Foxglove's schema
//! reference (<https://docs.foxglove.dev/docs/visualization/message-schemas/>,
//! generated from `foxglove-sdk/schemas/proto/foxglove/*.proto`).
//!
//! **Times.** `log_time = publish_time =` the scan's (or lidar frame's)
//! timestamp in ns (radlab's µs × 1000), and every message's own
//! `timestamp` is the same instant. Messages are written in time order:
//! lidar frames are merged in between the scans (a frame at the same
//! microsecond as a scan comes first), and within one scan the transform,
//! then the image, then the boxes.
//!
//! **Frames.** `world` is the ENU frame of the sequence's radar poses. The
//! radar frame is Boreas' (x forward, y right, z down; right-handed).
//! `/tf` carries, per scan, `world -> radar` = `T_enu_radar` of the radar
//! pose track interpolated at the scan time (Foxglove's FrameTransform is
//! the child frame's pose in the parent: translation = the child origin in
//! the parent, rotation = the child's orientation), and one static
//! `radar -> lidar` = the calibration's `T_radar_lidar` (maps lidar points
//! into the radar frame, i.e. the lidar's pose in the radar frame), written
//! as the file's first message. A sequence without radar poses gets no
//! `world -> radar`; a scan outside the pose track's span gets none either
//! (counted in the metadata record).
//!
//! **Boxes.** One `SceneEntity` per label scan, id `boxes` (so each scan's
//! entity replaces the previous one), `frame_id` `radar`, timestamp = the
//! scan time, `frame_locked = false` (a box keeps its world place between
//! scans). One `CubePrimitive` per box: position `(x, y, z)` in the radar
//! frame (`z` = 0, the radar's height, when the box has none), size
//! `(l, w, h)` along the cube's own axes (`h` defaults to
//! [`DEFAULT_HEIGHT_M`]), colour by class ([`class_color`]). A box's yaw
//! runs from +x toward +y, which in the right-handed z-down radar frame is
//! a rotation by `+yaw` about `+z`, so its orientation is the quaternion
//! `(x, y, z, w) = (0, 0, sin(yaw/2), cos(yaw/2))`: it turns the cube's
//! length axis (local +x) onto `(cos yaw, sin yaw, 0)`. Each box also gets a
//! billboard `TextPrimitive` (class and track) above it, and the entity's
//! metadata names each cube's class, track and box id
//! (`box.<i>.class`, `box.<i>.track_id`, `box.<i>.box_id`, `i` = the cube's
//! index).
//!
//! **Lidar.** The lidar frames whose timestamps lie in
//! `[first scan, last scan]` of the version, each read through the store
//! (size and hash checked) one at a time. A frame's `.bin` bytes are the
//! point data as they are (stride 24: `x, y, z, intensity, ring, t` as
//! little-endian float32, the Boreas layout), except that a frame of more
//! than [`MAX_POINTS_PER_FRAME`] points is **subsampled** to every k-th
//! point (k = ⌈n / MAX⌉; counted in the metadata record), to keep
//! the file and Foxglove's memory bounded on dense sweeps.
//!
//! **Memory and threads.** Images come from [`ScanStream`] a chunk of
//! [`super::scans::CHUNK_SCANS`] scans at a time and lidar frames one at a
//! time; encoded messages go through a bounded queue of [`QUEUE_MESSAGES`]
//! to one blocking writer task that owns the `mcap::Writer` (zstd chunks of
//! [`CHUNK_BYTES`]), so compression and file I/O stay off the async
//! threads and memory is flat in the drive's length.
//!
//! `opts.frames` does not apply (every scan is its own message; the
//! transforms relate any two). A metadata record `radlab` names the
//! version, sequence, image condition and geometry, and the counts.

#![allow(non_snake_case)] // transform names: T_a_b

use std::collections::BTreeMap;
use std::io::Write as _;
use std::path::{Path, PathBuf};

use foxglove::Encode;
use foxglove::bytes::Bytes;
use foxglove::messages::{
    Color, CompressedImage, CubePrimitive, FrameTransform, FrameTransforms, KeyValuePair,
    PackedElementField, PointCloud, Pose, Quaternion, SceneEntity, SceneUpdate, TextPrimitive,
    Timestamp, Vector3, packed_element_field::NumericType,
};
use nalgebra::Isometry3;
use radlab_core::boreas::PoseTrack;
use radlab_core::boreas::lidar::LIDAR_POINT_BYTES;
use radlab_core::labels::LabelScan;
use radlab_store::Store;
use radlab_store::sequences::{self, LidarFrameRow};
use tokio::sync::mpsc;

use super::scans::ScanStream;
use super::text::DEFAULT_HEIGHT_M;
use super::{ExportOptions, ExportSummary, Progress, VersionCtx};
use crate::mcap_io::mcap;
use crate::{Error, Result};

/// Radar Cartesian images.
pub const TOPIC_IMAGE: &str = "/radar/cartesian";
/// Label boxes.
pub const TOPIC_BOXES: &str = "/labels/boxes";
/// Lidar points.
pub const TOPIC_POINTS: &str = "/lidar/points";
/// Transforms.
pub const TOPIC_TF: &str = "/tf";

pub const FRAME_WORLD: &str = "world";
pub const FRAME_RADAR: &str = "radar";
pub const FRAME_LIDAR: &str = "lidar";
/// Id of the one entity of each boxes message.
pub const ENTITY_ID: &str = "boxes";

/// Most points a lidar message carries (denser frames are subsampled).
pub const MAX_POINTS_PER_FRAME: usize = 1 << 18;
/// Uncompressed bytes per MCAP chunk.
pub const CHUNK_BYTES: u64 = 4 << 20;
/// Encoded messages queued for the writer task.
pub const QUEUE_MESSAGES: usize = 8;

/// The four channels, in registration order.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Topic {
    Image = 0,
    Boxes = 1,
    Points = 2,
    Tf = 3,
}

/// (topic, schema name, schema data) of every channel.
fn channels() -> [(&'static str, foxglove::Schema); 4] {
    let schema = |s: Option<foxglove::Schema>| s.expect("foxglove messages have schemas");
    [
        (TOPIC_IMAGE, schema(CompressedImage::get_schema())),
        (TOPIC_BOXES, schema(SceneUpdate::get_schema())),
        (TOPIC_POINTS, schema(PointCloud::get_schema())),
        (TOPIC_TF, schema(FrameTransforms::get_schema())),
    ]
}

/// `t_us` as a Foxglove timestamp (the epoch on; radlab times are µs).
pub fn timestamp(t_us: i64) -> Result<Timestamp> {
    let sec = t_us.div_euclid(1_000_000);
    let nsec = (t_us.rem_euclid(1_000_000) * 1000) as u32;
    let sec = u32::try_from(sec).map_err(|_| {
        Error::input(
            format!("timestamp {t_us} us"),
            "lies outside the MCAP / Foxglove time range (1970..2106)",
        )
    })?;
    Ok(Timestamp::new(sec, nsec))
}

/// `t_us` in ns (the MCAP log time); `t_us` checked by [`timestamp`].
fn log_time_ns(t_us: i64) -> u64 {
    t_us as u64 * 1000
}

/// The orientation of a radar box of yaw `yaw` (from +x toward +y, about
/// +z down): a rotation by `yaw` about +z.
pub fn yaw_quaternion(yaw: f64) -> Quaternion {
    let (s, c) = (yaw / 2.0).sin_cos();
    Quaternion {
        x: 0.0,
        y: 0.0,
        z: s,
        w: c,
    }
}

/// Translation and rotation of a rigid transform.
pub fn parts(t: &Isometry3<f64>) -> (Vector3, Quaternion) {
    let v = t.translation.vector;
    let q = t.rotation.quaternion();
    (
        Vector3 {
            x: v.x,
            y: v.y,
            z: v.z,
        },
        Quaternion {
            x: q.i,
            y: q.j,
            z: q.k,
            w: q.w,
        },
    )
}

/// The cube colour of a class (translucent).
pub fn class_color(class: &str) -> Color {
    let (r, g, b) = match class {
        "Car" => (0.2, 0.6, 1.0),
        "Pedestrian" => (1.0, 0.6, 0.1),
        "Cyclist" => (0.3, 0.9, 0.3),
        _ => (0.9, 0.3, 0.9),
    };
    Color { r, g, b, a: 0.5 }
}

/// The boxes of one label scan as one scene update (one entity, one cube
/// per box).
pub fn scene_update(scan: &LabelScan) -> Result<SceneUpdate> {
    let ts = timestamp(scan.timestamp_us)?;
    let mut cubes = Vec::with_capacity(scan.boxes.len());
    let mut texts = Vec::with_capacity(scan.boxes.len());
    let mut metadata = Vec::with_capacity(2 * scan.boxes.len());
    for (i, b) in scan.boxes.iter().enumerate() {
        let h = b.h.unwrap_or(DEFAULT_HEIGHT_M);
        let z = b.z.unwrap_or(0.0);
        let colour = class_color(&b.class);
        cubes.push(CubePrimitive {
            pose: Some(Pose {
                position: Some(Vector3 { x: b.x, y: b.y, z }),
                orientation: Some(yaw_quaternion(b.yaw)),
            }),
            size: Some(Vector3 {
                x: b.l,
                y: b.w,
                z: h,
            }),
            color: Some(colour),
        });
        let label = match &b.track_id {
            Some(t) => format!("{} {t}", b.class),
            None => b.class.clone(),
        };
        texts.push(TextPrimitive {
            pose: Some(Pose {
                // Above the box: -z is up in the radar frame.
                position: Some(Vector3 {
                    x: b.x,
                    y: b.y,
                    z: z - h / 2.0 - 0.5,
                }),
                orientation: Some(yaw_quaternion(0.0)),
            }),
            billboard: true,
            font_size: 14.0,
            scale_invariant: true,
            color: Some(Color { a: 1.0, ..colour }),
            text: label,
        });
        let mut kv = |k: &str, v: &str| {
            metadata.push(KeyValuePair {
                key: format!("box.{i}.{k}"),
                value: v.to_string(),
            })
        };
        kv("class", &b.class);
        if let Some(t) = &b.track_id {
            kv("track_id", t);
        }
        if let Some(id) = &b.box_id {
            kv("box_id", id);
        }
    }
    Ok(SceneUpdate {
        deletions: Vec::new(),
        entities: vec![SceneEntity {
            timestamp: Some(ts),
            frame_id: FRAME_RADAR.to_string(),
            id: ENTITY_ID.to_string(),
            lifetime: None,
            frame_locked: false,
            metadata,
            cubes,
            texts,
            ..Default::default()
        }],
    })
}

/// A scan's Cartesian PNG as a compressed image.
pub fn compressed_image(t_us: i64, png: Vec<u8>) -> Result<CompressedImage> {
    Ok(CompressedImage {
        timestamp: Some(timestamp(t_us)?),
        frame_id: FRAME_RADAR.to_string(),
        data: Bytes::from(png),
        format: "png".to_string(),
    })
}

/// A lidar `.bin` (the Boreas layout) as a point cloud in the lidar frame,
/// subsampled to at most [`MAX_POINTS_PER_FRAME`] points; also answers
/// whether it was subsampled.
pub fn point_cloud(t_us: i64, bin: Vec<u8>, name: &str) -> Result<(PointCloud, bool)> {
    if !bin.len().is_multiple_of(LIDAR_POINT_BYTES) {
        return Err(Error::input(
            name,
            format!(
                "is {} bytes, not a multiple of {LIDAR_POINT_BYTES} bytes per point",
                bin.len()
            ),
        ));
    }
    let n = bin.len() / LIDAR_POINT_BYTES;
    let (data, subsampled) = if n > MAX_POINTS_PER_FRAME {
        let k = n.div_ceil(MAX_POINTS_PER_FRAME);
        let kept: Vec<u8> = bin
            .chunks_exact(LIDAR_POINT_BYTES)
            .step_by(k)
            .flatten()
            .copied()
            .collect();
        (kept, true)
    } else {
        (bin, false)
    };
    let fields = ["x", "y", "z", "intensity", "ring", "t"]
        .iter()
        .enumerate()
        .map(|(k, name)| PackedElementField {
            name: name.to_string(),
            offset: 4 * k as u32,
            r#type: NumericType::Float32 as i32,
        })
        .collect();
    Ok((
        PointCloud {
            timestamp: Some(timestamp(t_us)?),
            frame_id: FRAME_LIDAR.to_string(),
            pose: Some(Pose {
                position: Some(Vector3::default()),
                orientation: Some(yaw_quaternion(0.0)),
            }),
            point_stride: LIDAR_POINT_BYTES as u32,
            fields,
            data: Bytes::from(data),
        },
        subsampled,
    ))
}

/// One transform `parent -> child` (the child's pose in the parent).
pub fn frame_transform(
    t_us: i64,
    parent: &str,
    child: &str,
    T_parent_child: &Isometry3<f64>,
) -> Result<FrameTransform> {
    let (translation, rotation) = parts(T_parent_child);
    Ok(FrameTransform {
        timestamp: Some(timestamp(t_us)?),
        parent_frame_id: parent.to_string(),
        child_frame_id: child.to_string(),
        translation: Some(translation),
        rotation: Some(rotation),
    })
}

/// What the writer task is sent.
enum Out {
    Message {
        topic: Topic,
        log_time: u64,
        data: Vec<u8>,
    },
    Metadata(BTreeMap<String, String>),
}

/// The writer task: owns the file and the `mcap::Writer`; answers the
/// file's size.
fn write_file(path: PathBuf, mut rx: mpsc::Receiver<Out>) -> Result<u64> {
    let name = path.display().to_string();
    let io = |e: std::io::Error| Error::input(name.clone(), format!("cannot write: {e}"));
    let mc = |e: mcap::McapError| Error::input(name.clone(), format!("cannot write MCAP: {e}"));
    let file = std::fs::File::create(&path)
        .map_err(|e| Error::input(name.clone(), format!("cannot create: {e}")))?;
    let mut w = mcap::WriteOptions::new()
        .profile("")
        .library(concat!("radlab ", env!("CARGO_PKG_VERSION")))
        .compression(Some(mcap::Compression::Zstd))
        .chunk_size(Some(CHUNK_BYTES))
        .create(std::io::BufWriter::with_capacity(1 << 20, file))
        .map_err(mc)?;
    let mut ids = Vec::with_capacity(4);
    for (topic, schema) in channels() {
        let sid = w
            .add_schema(&schema.name, &schema.encoding, &schema.data)
            .map_err(mc)?;
        let cid = w
            .add_channel(sid, topic, "protobuf", &BTreeMap::new())
            .map_err(mc)?;
        ids.push(cid);
    }
    let mut sequence = [0u32; 4];
    while let Some(out) = rx.blocking_recv() {
        match out {
            Out::Message {
                topic,
                log_time,
                data,
            } => {
                let k = topic as usize;
                sequence[k] += 1;
                let header = mcap::records::MessageHeader {
                    channel_id: ids[k],
                    sequence: sequence[k],
                    log_time,
                    publish_time: log_time,
                };
                w.write_to_known_channel(&header, &data).map_err(mc)?;
            }
            Out::Metadata(metadata) => {
                w.write_metadata(&mcap::records::Metadata {
                    name: "radlab".to_string(),
                    metadata,
                })
                .map_err(mc)?;
            }
        }
    }
    w.finish().map_err(mc)?;
    let mut inner = w.into_inner();
    inner.flush().map_err(io)?;
    let file = inner
        .into_inner()
        .map_err(|e| io(std::io::Error::other(e.to_string())))?;
    file.sync_all().map_err(io)?;
    Ok(file.metadata().map_err(io)?.len())
}

/// The producer's end of the writer queue.
struct Sink {
    tx: mpsc::Sender<Out>,
}

impl Sink {
    /// Queue `msg`; `false` when the writer task has stopped (its result
    /// says why).
    async fn send(&self, topic: Topic, t_us: i64, msg: &impl prost::Message) -> bool {
        let out = Out::Message {
            topic,
            log_time: log_time_ns(t_us),
            data: msg.encode_to_vec(),
        };
        self.tx.send(out).await.is_ok()
    }
}

/// Counts the export reports.
#[derive(Debug, Default)]
struct Counts {
    scans: usize,
    boxes: usize,
    lidar_frames: usize,
    lidar_subsampled: usize,
    scans_without_pose: usize,
}

pub async fn write(
    store: &Store,
    ctx: &VersionCtx,
    opts: &ExportOptions,
    out: &Path,
    progress: Progress<'_>,
) -> Result<ExportSummary> {
    let (tx, rx) = mpsc::channel(QUEUE_MESSAGES);
    let path = out.to_path_buf();
    let writer = tokio::task::spawn_blocking(move || write_file(path, rx));
    let produced = produce(store, ctx, opts, &Sink { tx }, progress).await;
    // The sink is dropped: the writer finishes the file (or has failed).
    let written = match writer.await {
        Ok(r) => r,
        Err(e) if e.is_panic() => std::panic::resume_unwind(e.into_panic()),
        Err(e) => Err(Error::Internal(format!("MCAP writer task: {e}"))),
    };
    // A writer error is the cause of a producer's "writer stopped".
    let bytes = written?;
    let counts = produced?;
    Ok(ExportSummary {
        label_version_id: ctx.version.id,
        scans: counts.scans,
        boxes: counts.boxes,
        files: 1,
        bytes,
    })
}

fn writer_stopped() -> Error {
    Error::Internal("the MCAP writer task stopped".into())
}

/// Reads, encodes and queues every message in time order.
async fn produce(
    store: &Store,
    ctx: &VersionCtx,
    opts: &ExportOptions,
    sink: &Sink,
    progress: Progress<'_>,
) -> Result<Counts> {
    let pool = &store.pool;
    let seq = ctx.sequence.id;
    let calib = ctx.sequence.calibration()?;
    let mut stream = ScanStream::open(store, ctx, opts, true).await?;
    let total = stream.total();
    let mut counts = Counts::default();
    progress(0, total);
    let (Some(&first_us), Some(&last_us)) = (
        stream.timestamps_us().first(),
        stream.timestamps_us().last(),
    ) else {
        // No scans: the channels and their schemas only.
        sink.tx
            .send(Out::Metadata(metadata(ctx, opts, &counts)))
            .await
            .map_err(|_| writer_stopped())?;
        return Ok(counts);
    };
    let poses = {
        let samples = sequences::load_poses(pool, seq, "radar").await?;
        if samples.is_empty() {
            None
        } else {
            Some(PoseTrack::new(
                samples,
                &format!("sequence {seq} radar poses"),
            )?)
        }
    };
    let (all_lidar, _) = sequences::list_lidar_frames(pool, seq, 0, i64::MAX).await?;
    let lidar: Vec<LidarFrameRow> = all_lidar
        .into_iter()
        .filter(|r| (first_us..=last_us).contains(&r.timestamp_us))
        .collect();
    let mut next_lidar = 0usize;

    // The static radar -> lidar first.
    let stat = FrameTransforms {
        transforms: vec![frame_transform(
            first_us,
            FRAME_RADAR,
            FRAME_LIDAR,
            &calib.T_radar_lidar_isometry(),
        )?],
    };
    if !sink.send(Topic::Tf, first_us, &stat).await {
        return Err(writer_stopped());
    }
    loop {
        let chunk = stream.next_chunk().await?;
        if chunk.is_empty() {
            break;
        }
        for scan in chunk {
            let t_us = scan.scan.timestamp_us;
            while next_lidar < lidar.len() && lidar[next_lidar].timestamp_us <= t_us {
                send_lidar(store, &lidar[next_lidar], sink, &mut counts).await?;
                next_lidar += 1;
            }
            let pose = poses.as_ref().and_then(|p| p.interpolate(t_us).ok());
            match pose {
                Some(p) => {
                    let tf = FrameTransforms {
                        transforms: vec![frame_transform(
                            t_us,
                            FRAME_WORLD,
                            FRAME_RADAR,
                            &p.T_enu_sensor,
                        )?],
                    };
                    if !sink.send(Topic::Tf, t_us, &tf).await {
                        return Err(writer_stopped());
                    }
                }
                None => counts.scans_without_pose += 1,
            }
            let png = scan
                .image
                .ok_or_else(|| Error::Internal("image stream without image".into()))?
                .png;
            let img = compressed_image(t_us, png)?;
            if !sink.send(Topic::Image, t_us, &img).await {
                return Err(writer_stopped());
            }
            drop(img);
            let boxes = scene_update(&scan.scan)?;
            if !sink.send(Topic::Boxes, t_us, &boxes).await {
                return Err(writer_stopped());
            }
            counts.scans += 1;
            counts.boxes += scan.scan.boxes.len();
        }
        progress(counts.scans, total);
    }
    for row in &lidar[next_lidar..] {
        send_lidar(store, row, sink, &mut counts).await?;
    }
    sink.tx
        .send(Out::Metadata(metadata(ctx, opts, &counts)))
        .await
        .map_err(|_| writer_stopped())?;
    Ok(counts)
}

async fn send_lidar(
    store: &Store,
    row: &LidarFrameRow,
    sink: &Sink,
    counts: &mut Counts,
) -> Result<()> {
    let file = sequences::get_file(&store.pool, row.file_id).await?;
    let bytes = store.read_file(&file).await?;
    let (cloud, subsampled) = point_cloud(
        row.timestamp_us,
        bytes,
        &format!("{} of sequence {}", file.rel_path, row.sequence_id),
    )?;
    if !sink.send(Topic::Points, row.timestamp_us, &cloud).await {
        return Err(writer_stopped());
    }
    counts.lidar_frames += 1;
    counts.lidar_subsampled += subsampled as usize;
    Ok(())
}

fn metadata(ctx: &VersionCtx, opts: &ExportOptions, c: &Counts) -> BTreeMap<String, String> {
    let mut m = BTreeMap::new();
    let mut put = |k: &str, v: String| {
        m.insert(k.to_string(), v);
    };
    put("label_version_id", ctx.version.id.to_string());
    put("sequence", ctx.sequence.name.clone());
    put("image_condition", opts.image.as_str().to_string());
    put("resolution_m", opts.resolution_m.to_string());
    put("width_px", opts.width_px.to_string());
    put("scans", c.scans.to_string());
    put("boxes", c.boxes.to_string());
    put("lidar_frames", c.lidar_frames.to_string());
    put("lidar_frames_subsampled", c.lidar_subsampled.to_string());
    put("max_points_per_frame", MAX_POINTS_PER_FRAME.to_string());
    put("scans_without_pose", c.scans_without_pose.to_string());
    put(
        "radar_frame",
        "x forward, y right, z down; box yaw from +x toward +y (about +z)".to_string(),
    );
    m
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{UnitQuaternion, Vector3 as V3};
    use prost::Message as _;
    use radlab_core::labels::LabelBox;
    use serde_json::json;

    fn bx(v: serde_json::Value) -> LabelBox {
        serde_json::from_value(v).unwrap()
    }

    fn scan() -> LabelScan {
        LabelScan {
            timestamp_us: 1_700_000_000_123_456,
            ego: None,
            boxes: vec![
                bx(
                    json!({"class": "Car", "track_id": "7", "x": 10.0, "y": -2.0,
                          "yaw": 0.5, "l": 4.5, "w": 1.9}),
                ),
                bx(json!({"class": "Pedestrian", "x": 3.0, "y": 4.0, "z": 1.2,
                          "yaw": -2.0, "l": 0.6, "w": 0.6, "h": 1.8, "box_id": "b1"})),
            ],
        }
    }

    #[test]
    fn timestamps_split_seconds_and_nanoseconds() {
        let t = timestamp(1_700_000_000_123_456).unwrap();
        assert_eq!((t.sec(), t.nsec()), (1_700_000_000, 123_456_000));
        assert_eq!(
            log_time_ns(1_700_000_000_123_456),
            1_700_000_000_123_456_000
        );
        assert!(timestamp(-1).is_err());
        assert!(timestamp((u32::MAX as i64 + 1) * 1_000_000).is_err());
    }

    #[test]
    fn yaw_turns_the_length_axis_from_x_toward_y() {
        for yaw in [0.0, 0.5, std::f64::consts::FRAC_PI_2, -2.0, 3.0] {
            let q = yaw_quaternion(yaw);
            let r = UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(q.w, q.x, q.y, q.z));
            let axis = r * V3::x();
            assert!((axis - V3::new(yaw.cos(), yaw.sin(), 0.0)).norm() < 1e-12);
        }
        // 90°: +x (forward) onto +y (right).
        let q = yaw_quaternion(std::f64::consts::FRAC_PI_2);
        let r = UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(q.w, q.x, q.y, q.z));
        assert!((r * V3::x() - V3::y()).norm() < 1e-12);
    }

    #[test]
    fn scene_update_round_trips_through_protobuf() {
        let s = scan();
        let msg = scene_update(&s).unwrap();
        let back = SceneUpdate::decode(msg.encode_to_vec().as_slice()).unwrap();
        assert_eq!(back, msg);
        assert_eq!(back.entities.len(), 1);
        let e = &back.entities[0];
        assert_eq!(
            (e.id.as_str(), e.frame_id.as_str()),
            (ENTITY_ID, FRAME_RADAR)
        );
        let ts = e.timestamp.unwrap();
        assert_eq!((ts.sec(), ts.nsec()), (1_700_000_000, 123_456_000));
        assert_eq!(e.cubes.len(), 2);
        let c0 = &e.cubes[0];
        let p0 = c0.pose.unwrap().position.unwrap();
        assert_eq!((p0.x, p0.y, p0.z), (10.0, -2.0, 0.0));
        let z0 = c0.size.unwrap();
        assert_eq!((z0.x, z0.y, z0.z), (4.5, 1.9, DEFAULT_HEIGHT_M));
        assert_eq!(c0.color.unwrap(), class_color("Car"));
        let c1 = &e.cubes[1];
        assert_eq!(c1.pose.unwrap().position.unwrap().z, 1.2);
        assert_eq!(c1.size.unwrap().z, 1.8);
        assert_eq!(c1.pose.unwrap().orientation.unwrap(), yaw_quaternion(-2.0));
        let meta: BTreeMap<_, _> = e
            .metadata
            .iter()
            .map(|kv| (kv.key.as_str(), kv.value.as_str()))
            .collect();
        assert_eq!(meta["box.0.class"], "Car");
        assert_eq!(meta["box.0.track_id"], "7");
        assert_eq!(meta["box.1.class"], "Pedestrian");
        assert_eq!(meta["box.1.box_id"], "b1");
        assert!(!meta.contains_key("box.1.track_id"));
        assert_eq!(e.texts[0].text, "Car 7");
        // A scan without boxes still has its entity (it replaces the last).
        let empty = LabelScan { boxes: vec![], ..s };
        let m = scene_update(&empty).unwrap();
        assert_eq!(m.entities.len(), 1);
        assert!(m.entities[0].cubes.is_empty());
    }

    #[test]
    fn image_round_trips_through_protobuf() {
        let png = vec![0x89, b'P', b'N', b'G', 1, 2, 3];
        let msg = compressed_image(5_000_001, png.clone()).unwrap();
        let back = CompressedImage::decode(msg.encode_to_vec().as_slice()).unwrap();
        assert_eq!(back.data.as_ref(), png.as_slice());
        assert_eq!(back.format, "png");
        assert_eq!(back.frame_id, FRAME_RADAR);
        let ts = back.timestamp.unwrap();
        assert_eq!((ts.sec(), ts.nsec()), (5, 1000));
    }

    #[test]
    fn point_clouds_keep_the_bin_layout_and_subsample_dense_frames() {
        let mut bin = Vec::new();
        for i in 0..10 {
            for v in [i as f32, 2.0, 3.0, 4.0, 5.0, 0.01] {
                bin.extend_from_slice(&v.to_le_bytes());
            }
        }
        let (pc, sub) = point_cloud(1, bin.clone(), "x.bin").unwrap();
        assert!(!sub);
        let back = PointCloud::decode(pc.encode_to_vec().as_slice()).unwrap();
        assert_eq!(back.data.as_ref(), bin.as_slice());
        assert_eq!(back.point_stride, 24);
        let names: Vec<_> = back.fields.iter().map(|f| f.name.as_str()).collect();
        assert_eq!(names, ["x", "y", "z", "intensity", "ring", "t"]);
        assert!(
            back.fields
                .iter()
                .all(|f| f.r#type == NumericType::Float32 as i32)
        );
        assert_eq!(back.fields[2].offset, 8);
        assert!(point_cloud(1, vec![0; 25], "bad.bin").is_err());
        // Dense: every k-th point, at most the cap.
        let n = MAX_POINTS_PER_FRAME * 2 + 1;
        let dense: Vec<u8> = (0..n)
            .flat_map(|i| {
                let mut p = [0u8; 24];
                p[..4].copy_from_slice(&(i as f32).to_le_bytes());
                p
            })
            .collect();
        let (pc, sub) = point_cloud(1, dense, "d.bin").unwrap();
        assert!(sub);
        let kept = pc.data.len() / 24;
        assert!(kept <= MAX_POINTS_PER_FRAME, "{kept}");
        let x1 = f32::from_le_bytes(pc.data[24..28].try_into().unwrap());
        assert_eq!(x1, 3.0); // k = 3
    }

    #[test]
    fn transforms_are_the_child_pose_in_the_parent() {
        let t = Isometry3::from_parts(
            nalgebra::Translation3::new(1.0, 2.0, 3.0),
            UnitQuaternion::from_euler_angles(0.1, -0.2, 0.3),
        );
        let ft = frame_transform(10, FRAME_WORLD, FRAME_RADAR, &t).unwrap();
        let back = FrameTransforms::decode(
            FrameTransforms {
                transforms: vec![ft],
            }
            .encode_to_vec()
            .as_slice(),
        )
        .unwrap();
        let f = &back.transforms[0];
        assert_eq!(
            (f.parent_frame_id.as_str(), f.child_frame_id.as_str()),
            ("world", "radar")
        );
        let tr = f.translation.unwrap();
        assert_eq!((tr.x, tr.y, tr.z), (1.0, 2.0, 3.0));
        let q = f.rotation.unwrap();
        let r = UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(q.w, q.x, q.y, q.z));
        // The child's x axis in the parent is the transform's first column.
        assert!((r * V3::x() - t.rotation * V3::x()).norm() < 1e-12);
    }

    #[test]
    fn schemas_are_protobuf_file_descriptor_sets() {
        let names: Vec<_> = channels().iter().map(|(_, s)| s.name.clone()).collect();
        assert_eq!(
            names,
            [
                "foxglove.CompressedImage",
                "foxglove.SceneUpdate",
                "foxglove.PointCloud",
                "foxglove.FrameTransforms"
            ]
        );
        for (_, s) in channels() {
            assert_eq!(s.encoding, "protobuf");
            let fds = prost_types::FileDescriptorSet::decode(s.data.as_ref()).unwrap();
            let full: Vec<String> = fds
                .file
                .iter()
                .flat_map(|f| {
                    let pkg = f.package().to_string();
                    f.message_type
                        .iter()
                        .map(move |m| format!("{pkg}.{}", m.name()))
                })
                .collect();
            assert!(full.contains(&s.name), "{} not in {full:?}", s.name);
        }
    }
}
