//! Fuzz harnesses of every decoder of this crate, shared by the `cargo fuzz`
//! targets in `fuzz/` and by the ordinary test `tests/fuzz_corpus.rs`, which
//! replays the committed seeds and regression inputs on stable Rust.
//!
//! Each [`Harness`] takes arbitrary bytes, feeds them to one decoder and
//! checks what the decoder promises:
//!
//! - it never panics: bad input is an [`crate::Error`];
//! - what it accepts survives its encoder where one exists (decode, encode,
//!   decode gives the same value, or the same bytes for the CDR codecs);
//! - it allocates at most [`Harness::alloc_bound`] bytes for an input of a
//!   given length (live bytes at the peak of one call, the harness's own
//!   round trip included). The fuzz targets check this bound with a counting
//!   allocator; the bound is stated here so that a decoder change that needs
//!   more is a visible change of this file.
//!
//! A harness panics only when a check fails: that is the finding.
//!
//! Input framing of the harnesses that need more than one buffer: the
//! first byte picks the message type (`ros2_msgs`, `navtech`), and the
//! `navtech` harness with a custom schema splits the rest at its first NUL
//! (schema text before, CDR message after).

use crate::boreas::{
    MAX_DEFLATE_RATIO, PoseTrack, RadarDecodeOptions, decode_lidar_bin, decode_radar_png,
    encode_lidar_bin, encode_radar_png, parse_label_file, parse_misc_calibrations, parse_pose_csv,
    parse_transform_txt, write_label_file, write_transform_txt,
};
use crate::detection_upload::{DetectionUpload, check_view_name, parse_upload};
use crate::fusion::BoxClass;
use crate::labels::LabelDocument;
use crate::ros2::navtech::{
    FftAzimuth, MsgLayout, RadarConfiguration, schema_text_config, schema_text_fft,
};
use crate::ros2::{
    CdrReader, CompressedImage, Odometry, PointCloud2, TfMessage, pointcloud_to_lidar_points,
};

/// Allocation slack every harness gets regardless of input length: error
/// messages, the PNG decoder's fixed buffers (zlib window, row buffers).
const SLACK_BYTES: usize = 4 << 20;

/// One fuzzed decoder.
#[derive(Debug, Clone, Copy)]
pub struct Harness {
    /// The `cargo fuzz` target name, also the folder of its seeds
    /// (`fuzz/seeds/<name>`) and regressions (`fuzz/regressions/<name>`).
    pub name: &'static str,
    /// What it decodes (for the table of docs/fuzzing.md).
    pub decodes: &'static str,
    /// Runs the decoder on `data`; panics only when a check fails.
    pub run: fn(&[u8]),
    /// Factor of the allocation bound: at most `bytes_per_input_byte *
    /// len + 4 MiB` live bytes during one [`Harness::run`].
    pub bytes_per_input_byte: usize,
}

impl Harness {
    /// Most live bytes one [`Harness::run`] on `input_len` bytes may
    /// allocate.
    pub fn alloc_bound(&self, input_len: usize) -> usize {
        input_len
            .saturating_mul(self.bytes_per_input_byte)
            .saturating_add(SLACK_BYTES)
    }
}

/// Every harness, one per `cargo fuzz` target.
pub const HARNESSES: &[Harness] = &[
    Harness {
        name: "radar_png",
        decodes: "boreas::radar::decode_radar_png (polar PNG scans)",
        run: radar_png,
        // The image buffer (at most the deflate ratio times the input), then
        // the round trip's raw image, PNG and second decode; the input with
        // its CRCs repaired.
        bytes_per_input_byte: 4 * MAX_DEFLATE_RATIO + 1,
    },
    Harness {
        name: "lidar_bin",
        decodes: "boreas::lidar::decode_lidar_bin (.bin point files)",
        run: lidar_bin,
        // 24-byte points from 24 input bytes, and the re-encoded bytes.
        bytes_per_input_byte: 4,
    },
    Harness {
        name: "pose_csv",
        decodes: "boreas::poses::parse_pose_csv, PoseTrack (pose CSVs)",
        run: pose_csv,
        // A 112-byte sample from a row of at least 25 bytes, doubled by
        // vector growth; the per-line field list.
        bytes_per_input_byte: 32,
    },
    Harness {
        name: "calib",
        decodes: "boreas::calib::parse_transform_txt, parse_misc_calibrations",
        run: calib,
        bytes_per_input_byte: 16,
    },
    Harness {
        name: "boreas_labels",
        decodes: "boreas::labels::parse_label_file (Boreas label lines)",
        run: boreas_labels,
        // A ~130-byte label from a line of at least 21 bytes, doubled by
        // vector growth, and the written text.
        bytes_per_input_byte: 32,
    },
    Harness {
        name: "radlab_json",
        decodes: "labels::LabelDocument::from_json_slice (radlab-json v1)",
        run: radlab_json,
        // A ~300-byte box from ~45 bytes of JSON, doubled by vector growth,
        // and the round trip.
        bytes_per_input_byte: 64,
    },
    Harness {
        name: "detections_body",
        decodes: "detection_upload::parse_upload (POST /sequences/{id}/detections bodies)",
        run: detections_body,
        // serde_json's value tree (a 32-byte value from 2 bytes, `[0,0`,
        // doubled by vector growth; map nodes), the parsed labels and the
        // round trip's body and second parse.
        bytes_per_input_byte: 96,
    },
    Harness {
        name: "ros2_msgs",
        decodes: "ros2::cdr + ros2::msgs (PointCloud2, CompressedImage, Odometry, TFMessage)",
        run: ros2_msgs,
        bytes_per_input_byte: 32,
    },
    Harness {
        name: "ros2_pointcloud",
        decodes: "ros2::pointcloud::pointcloud_to_lidar_points",
        run: ros2_pointcloud,
        // A 24-byte point from as little as 4 bytes of point data.
        bytes_per_input_byte: 16,
    },
    Harness {
        name: "navtech",
        decodes: "ros2::navtech (MsgLayout, FftAzimuth, RadarConfiguration)",
        run: navtech,
        bytes_per_input_byte: 32,
    },
];

/// The harness of target `name`.
pub fn harness(name: &str) -> Option<&'static Harness> {
    HARNESSES.iter().find(|h| h.name == name)
}

/// CRC-32 (IEEE, as PNG chunks use it), bit by bit: fuzz inputs are small.
fn crc32(parts: &[&[u8]]) -> u32 {
    let mut c = 0xFFFF_FFFFu32;
    for &b in parts.iter().flat_map(|p| p.iter()) {
        c ^= u32::from(b);
        for _ in 0..8 {
            c = if c & 1 != 0 {
                0xEDB8_8320 ^ (c >> 1)
            } else {
                c >> 1
            };
        }
    }
    !c
}

/// `png` with the CRC of every complete chunk recomputed, or `None` when
/// they were all right. Without this, almost every mutation of a chunk is
/// refused for its CRC and the decoder behind it is never reached.
fn with_png_crcs_fixed(png: &[u8]) -> Option<Vec<u8>> {
    let mut out = png.to_vec();
    let mut at = 8;
    let mut changed = false;
    while let Some(head) = out.get(at..at + 8) {
        let len = u32::from_be_bytes([head[0], head[1], head[2], head[3]]) as usize;
        let Some(end) = (at + 8).checked_add(len).filter(|&e| e + 4 <= out.len()) else {
            break;
        };
        let crc = crc32(&[&out[at + 4..end]]).to_be_bytes();
        changed |= out[end..end + 4] != crc;
        out[end..end + 4].copy_from_slice(&crc);
        at = end + 4;
    }
    changed.then_some(out)
}

/// Polar radar PNG: decode the input, and again with its chunk CRCs
/// repaired; an accepted scan re-encodes to a PNG that decodes to the same
/// scan.
pub fn radar_png(data: &[u8]) {
    radar_png_once(data);
    if let Some(fixed) = with_png_crcs_fixed(data) {
        radar_png_once(&fixed);
    }
}

fn radar_png_once(data: &[u8]) {
    let opts = RadarDecodeOptions::default();
    let Ok(scan) = decode_radar_png(data, "fuzz.png", &opts) else {
        return;
    };
    let _ = (scan.timestamp_us(), scan.row_power(scan.num_azimuths() - 1));
    let png = encode_radar_png(&scan).expect("a decoded scan encodes");
    let back = decode_radar_png(&png, "fuzz-again.png", &opts).expect("an encoded scan decodes");
    assert_eq!(back, scan, "radar PNG round trip");
}

/// Lidar `.bin`: decode; an accepted file re-encodes to the same bytes.
pub fn lidar_bin(data: &[u8]) {
    let Ok(points) = decode_lidar_bin(data, "fuzz.bin") else {
        return;
    };
    let mut out = Vec::new();
    encode_lidar_bin(&points, &mut out);
    assert_eq!(out, data, "lidar .bin round trip");
}

/// Pose CSV: parse; an accepted file makes a track that interpolates
/// inside its span.
pub fn pose_csv(data: &[u8]) {
    let text = String::from_utf8_lossy(data);
    let Ok(samples) = parse_pose_csv(&text, "fuzz.csv") else {
        return;
    };
    if samples.is_empty() {
        return;
    }
    let track = PoseTrack::new(samples, "fuzz.csv").expect("parsed samples make a track");
    let (a, b) = track.span_us();
    // The midpoint in i128: a + b may overflow i64.
    let mid = ((i128::from(a) + i128::from(b)) / 2) as i64;
    for t in [a, mid, b] {
        track.interpolate(t).expect("inside the span");
        track.velocity_blend(t).expect("inside the span");
    }
}

/// Calibration text: parse as a 4x4 transform and as misc calibrations; an
/// accepted transform writes text that parses again.
pub fn calib(data: &[u8]) {
    let text = String::from_utf8_lossy(data);
    if let Ok(t) = parse_transform_txt(&text, "fuzz.txt") {
        let mut out = String::new();
        write_transform_txt(&t, &mut out);
        parse_transform_txt(&out, "fuzz-again.txt").expect("a written transform parses");
    }
    let _ = parse_misc_calibrations(&text, "fuzz.yaml");
}

/// Boreas label lines: parse; accepted labels write text that parses to the
/// same labels.
pub fn boreas_labels(data: &[u8]) {
    let text = String::from_utf8_lossy(data);
    let Ok(labels) = parse_label_file(&text, "fuzz.txt") else {
        return;
    };
    let mut out = String::new();
    write_label_file(&labels, &mut out);
    let back = parse_label_file(&out, "fuzz-again.txt").expect("written labels parse");
    assert_eq!(back, labels, "label file round trip");
}

/// radlab-json: parse and validate; an accepted document serialises to JSON
/// that parses to the same document.
pub fn radlab_json(data: &[u8]) {
    let Ok(doc) = LabelDocument::from_json_slice(data, "fuzz.json") else {
        return;
    };
    let json = serde_json::to_vec(&doc).expect("a document serialises");
    let back = LabelDocument::from_json_slice(&json, "fuzz-again.json")
        .expect("a serialised document parses");
    assert_eq!(back, doc, "radlab-json round trip");
}

/// The lidar frame timestamps the `detections_body` harness validates
/// against (the seeds use them).
pub const DETECTION_FRAMES_US: [i64; 4] = [100, 200, 300, 1_600_000_000_000_000];

/// The body `parse_upload` would accept for `upload`.
fn detection_body_of(upload: &DetectionUpload) -> Vec<u8> {
    let frames: Vec<serde_json::Value> = upload
        .frames
        .iter()
        .map(|(t_us, boxes)| {
            let boxes: Vec<serde_json::Value> = boxes
                .iter()
                .map(|b| {
                    serde_json::json!({"class": b.class, "x": b.x, "y": b.y, "z": b.z,
                        "l": b.l, "w": b.w, "h": b.h, "yaw": b.rotation_z, "score": b.score,
                        "num_points": b.num_points, "track_id": b.uuid})
                })
                .collect();
            serde_json::json!({"timestamp_us": t_us, "boxes": boxes})
        })
        .collect();
    serde_json::to_vec(&serde_json::json!({"view": upload.view, "frames": frames}))
        .expect("a body serialises")
}

/// Detections bodies: parse and validate against [`DETECTION_FRAMES_US`];
/// an accepted body holds only what the route promises (a safe view name,
/// known frames each once, known classes, finite values, positive sizes,
/// scores in [0, 1]) and re-serialises to a body that parses the same.
pub fn detections_body(data: &[u8]) {
    let Ok(upload) = parse_upload(data, &DETECTION_FRAMES_US) else {
        return;
    };
    assert!(check_view_name(&upload.view).is_ok(), "accepted view name");
    assert!(!upload.frames.is_empty(), "accepted an empty frame list");
    let mut seen = std::collections::BTreeSet::new();
    for (t_us, boxes) in &upload.frames {
        assert!(DETECTION_FRAMES_US.contains(t_us), "accepted frame {t_us}");
        assert!(seen.insert(*t_us), "accepted frame {t_us} twice");
        for b in boxes {
            assert!(
                BoxClass::parse(&b.class).is_some(),
                "accepted class {:?}",
                b.class
            );
            for v in [b.x, b.y, b.z, b.rotation_z] {
                assert!(v.is_finite(), "accepted a non-finite pose value {v}");
            }
            for s in [b.l, b.w, b.h] {
                assert!(s.is_finite() && s > 0.0, "accepted size {s}");
            }
            let score = b.score.expect("a score");
            assert!((0.0..=1.0).contains(&score), "accepted score {score}");
        }
    }
    let body = detection_body_of(&upload);
    let back = parse_upload(&body, &DETECTION_FRAMES_US).expect("a re-serialised body parses");
    assert_eq!(back.view, upload.view, "view round trip");
    assert_eq!(back.frames, upload.frames, "detections round trip");
}

/// Decodes `bytes` as message type `kind` (0 PointCloud2, 1
/// CompressedImage, 2 Odometry, 3 TFMessage) and re-encodes it.
fn ros2_round(kind: u8, bytes: &[u8]) -> Option<Vec<u8>> {
    let mut r = CdrReader::new(bytes, "fuzz").ok()?;
    Some(match kind % 4 {
        0 => {
            let m = PointCloud2::decode(&mut r).ok()?;
            let _ = pointcloud_to_lidar_points(&m, "fuzz");
            m.encode()
        }
        1 => CompressedImage::decode(&mut r).ok()?.encode(),
        2 => {
            let m = Odometry::decode(&mut r).ok()?;
            let _ = m.to_pose_sample("fuzz");
            m.encode()
        }
        _ => {
            let m = TfMessage::decode(&mut r).ok()?;
            for (i, t) in m.transforms.iter().enumerate() {
                let _ = t.isometry("fuzz", &format!("transforms[{i}]"));
            }
            m.encode()
        }
    })
}

/// ROS 2 CDR messages: the first byte picks the type, the rest is the
/// message. An accepted message re-encodes (little-endian) to bytes that
/// decode and re-encode to the same bytes.
pub fn ros2_msgs(data: &[u8]) {
    let Some((&kind, msg)) = data.split_first() else {
        return;
    };
    let Some(once) = ros2_round(kind, msg) else {
        return;
    };
    let twice = ros2_round(kind, &once).expect("a re-encoded message decodes");
    assert_eq!(twice, once, "CDR re-encoding is not a fixpoint");
}

/// PointCloud2 to lidar points: the whole input is one CDR message.
pub fn ros2_pointcloud(data: &[u8]) {
    let Ok(mut r) = CdrReader::new(data, "fuzz") else {
        return;
    };
    let Ok(cloud) = PointCloud2::decode(&mut r) else {
        return;
    };
    if let Ok((points, dropped)) = pointcloud_to_lidar_points(&cloud, "fuzz") {
        let n = cloud.width as usize * cloud.height as usize;
        assert_eq!(points.len() + dropped, n, "every point kept or dropped");
    }
}

/// Navtech driver messages. First byte: 0 an FFT message and 1 a
/// configuration message with the driver's byte-array schemas, 2 a
/// configuration with the later native-typed schema; any other value
/// splits the rest at its first NUL into a schema text and a message and
/// decodes the message as both kinds.
pub fn navtech(data: &[u8]) {
    const NATIVE_CONFIG: &str = "std_msgs/Header header\nuint16 azimuth_samples\nuint16 encoder_size\nuint16 azimuth_offset\nfloat32 bin_size\nuint16 range_in_bins\nuint16 expected_rotation_rate\nfloat32 range_gain\nfloat32 range_offset\n";
    let Some((&kind, rest)) = data.split_first() else {
        return;
    };
    let decode = |schema: &str, msg: &[u8], fft: bool, config: bool| {
        let Ok(layout) = MsgLayout::parse(schema, "fuzz schema") else {
            return;
        };
        if fft && let Ok(mut r) = CdrReader::new(msg, "fuzz") {
            let _ = FftAzimuth::decode(&layout, &mut r);
        }
        if config && let Ok(mut r) = CdrReader::new(msg, "fuzz") {
            let _ = RadarConfiguration::decode(&layout, &mut r);
        }
    };
    match kind {
        0 => decode(&schema_text_fft(), rest, true, false),
        1 => decode(&schema_text_config(), rest, false, true),
        2 => decode(NATIVE_CONFIG, rest, false, true),
        _ => {
            let cut = rest.iter().position(|&b| b == 0).unwrap_or(rest.len());
            let schema = String::from_utf8_lossy(&rest[..cut]);
            let msg = rest.get(cut + 1..).unwrap_or(&[]);
            decode(&schema, msg, true, true);
        }
    }
}
