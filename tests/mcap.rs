//! MCAP / ROS 2 ingest (issue 17), end to end over the real binary:
//! - a bag written by the official Python `mcap` + `mcap-ros2-support`
//!   packages (tests/mcap_from_folder.py, run by the test virtualenv of
//!   `RADLAB_TEST_PYTHON`, which has them: scripts/requirements-test.txt)
//!   ingests to the same scans, frames, poses and calibration as the folder
//!   ingest of the same simulated drive, reads back the same bytes through
//!   the API (seeking into the bag), and `radlab label` gives the same
//!   radar-label export;
//! - `radlab simulate --format mcap` (the Rust writer) does the same;
//! - every bad input names topic, message index and field, stores nothing.

use crate::common;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;

use common::{Env, sim_copy, stderr_of};
use radlab_core::ros2::{CdrReader, PointCloud2, Time};
use serde_json::Value;

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// The test virtualenv's Python (`RADLAB_TEST_PYTHON`, made by
/// scripts/test.sh from scripts/requirements-test.txt), checked to import
/// the official packages; fails loudly rather than skipping.
fn ensure_python_mcap() -> String {
    let python = std::env::var("RADLAB_TEST_PYTHON").unwrap_or_else(|_| {
        panic!(
            "RADLAB_TEST_PYTHON is unset: run scripts/test.sh, or set it to a Python with \
             `pip install -r scripts/requirements-test.txt` (mcap, mcap-ros2-support, pillow)"
        )
    });
    let out = Command::new(&python)
        .args(["-c", "import mcap, mcap_ros2.writer, PIL"])
        .output()
        .unwrap_or_else(|e| panic!("run {python}: {e}"));
    assert!(
        out.status.success(),
        "{python} lacks mcap / mcap_ros2 / Pillow (pip install -r scripts/requirements-test.txt): {}",
        String::from_utf8_lossy(&out.stderr)
    );
    python
}

fn python_bag(drive: &Path, out: &Path, compression: &str) {
    let python = ensure_python_mcap();
    let o = Command::new(&python)
        .arg(repo().join("tests/mcap_from_folder.py"))
        .args([
            drive.to_str().unwrap(),
            out.to_str().unwrap(),
            "--compression",
            compression,
        ])
        .output()
        .expect("run the test Python");
    assert!(
        o.status.success(),
        "mcap_from_folder.py failed: {}",
        String::from_utf8_lossy(&o.stderr)
    );
}

/// Rows of `sql` (every column as JSON), from the database at `db`.
fn rows(db: &Path, sql: &str, sid: i64) -> Vec<Vec<Value>> {
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .unwrap();
    rt.block_on(async {
        use sqlx::{Row, TypeInfo, ValueRef};
        let pool = sqlx::SqlitePool::connect(&format!("sqlite://{}", db.display()))
            .await
            .unwrap();
        let got = sqlx::query(sqlx::AssertSqlSafe(sql.to_string()))
            .bind(sid)
            .fetch_all(&pool)
            .await
            .unwrap();
        let out = got
            .iter()
            .map(|r| {
                (0..r.columns().len())
                    .map(|i| {
                        let raw = r.try_get_raw(i).unwrap();
                        if raw.is_null() {
                            return Value::Null;
                        }
                        match raw.type_info().name() {
                            "INTEGER" => Value::from(r.get::<i64, _>(i)),
                            "REAL" => Value::from(r.get::<f64, _>(i)),
                            _ => Value::from(r.get::<String, _>(i)),
                        }
                    })
                    .collect()
            })
            .collect();
        pool.close().await;
        out
    })
}

fn assert_close(a: &Value, b: &Value, tol: f64, what: &str) {
    match (a, b) {
        (Value::Number(x), Value::Number(y)) if x.is_f64() || y.is_f64() => {
            let (x, y) = (x.as_f64().unwrap(), y.as_f64().unwrap());
            assert!(
                (x - y).abs() <= tol * (1.0 + x.abs().max(y.abs())),
                "{what}: {x} vs {y}"
            );
        }
        (Value::Array(x), Value::Array(y)) => {
            assert_eq!(x.len(), y.len(), "{what}: lengths");
            for (i, (p, q)) in x.iter().zip(y).enumerate() {
                assert_close(p, q, tol, &format!("{what}[{i}]"));
            }
        }
        (Value::Object(x), Value::Object(y)) => {
            let kx: Vec<_> = x.keys().collect();
            let ky: Vec<_> = y.keys().collect();
            assert_eq!(kx, ky, "{what}: keys");
            for (k, p) in x {
                assert_close(p, &y[k], tol, &format!("{what}.{k}"));
            }
        }
        _ => assert_eq!(a, b, "{what}"),
    }
}

/// The folder sequence `f` and the bag sequence `b` hold the same scans
/// (same payload sizes and hashes), frames, poses and calibration.
fn assert_same_sequence(db: &Path, f: i64, b: i64) {
    let scans = "SELECT r.idx, r.timestamp_us, r.num_azimuths, r.num_bins, r.resolution_m, r.first_row_us, \
                 r.last_row_us, fl.size_bytes, fl.blake3 FROM radar_scans r JOIN files fl ON fl.id = r.file_id \
                 WHERE r.sequence_id = ? ORDER BY r.idx";
    let (sf, sb) = (rows(db, scans, f), rows(db, scans, b));
    assert!(!sf.is_empty());
    assert_eq!(sf, sb, "radar scans (with payload size and BLAKE3)");
    let frames = "SELECT l.idx, l.timestamp_us, l.num_points, fl.size_bytes, fl.blake3 FROM lidar_frames l \
                  JOIN files fl ON fl.id = l.file_id WHERE l.sequence_id = ? ORDER BY l.idx";
    let (lf, lb) = (rows(db, frames, f), rows(db, frames, b));
    assert!(!lf.is_empty());
    assert_eq!(lf, lb, "lidar frames (with payload size and BLAKE3)");
    let poses = "SELECT sensor, t_us, x_m, y_m, z_m, qw, qx, qy, qz, vx_enu_mps, vy_enu_mps, vz_enu_mps, \
                 wx_radps, wy_radps, wz_radps FROM poses WHERE sequence_id = ? ORDER BY sensor, t_us";
    let (pf, pb) = (rows(db, poses, f), rows(db, poses, b));
    assert!(pf.len() > 10);
    // Odometry carries a quaternion and the body-frame twist where the CSV
    // has roll/pitch/heading and the ENU velocity: equal to rounding.
    assert_close(&Value::from(pf), &Value::from(pb), 1e-12, "poses");
    let seq = "SELECT start_us, end_us, calibration_json FROM sequences WHERE id = ?";
    let (qf, qb) = (rows(db, seq, f), rows(db, seq, b));
    assert_eq!(qf[0][..2], qb[0][..2], "time span");
    let cf: Value = serde_json::from_str(qf[0][2].as_str().unwrap()).unwrap();
    let cb: Value = serde_json::from_str(qb[0][2].as_str().unwrap()).unwrap();
    assert_close(&cf, &cb, 1e-12, "calibration");
}

/// Post the folder's detector views to the bag sequence (a bag carries no
/// detections), through the API, as a detector would.
async fn post_detections(server: &common::Server, drive: &Path, sid: i64) {
    let client = server.client();
    let det = drive.join("detections");
    let mut views: Vec<PathBuf> = std::fs::read_dir(&det)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.is_dir())
        .collect();
    views.sort();
    assert!(!views.is_empty(), "the simulated drive has detector views");
    for v in views {
        let mut files: Vec<PathBuf> = std::fs::read_dir(&v)
            .unwrap()
            .map(|e| e.unwrap().path())
            .collect();
        files.sort();
        let frames: Vec<Value> = files
            .iter()
            .map(|p| {
                let t: i64 = p.file_stem().unwrap().to_str().unwrap().parse().unwrap();
                let labels = radlab_core::boreas::parse_label_file(
                    &std::fs::read_to_string(p).unwrap(),
                    &p.display().to_string(),
                )
                .unwrap();
                let boxes: Vec<Value> = labels
                    .iter()
                    .map(|l| {
                        let mut b = serde_json::json!({"class": l.class, "x": l.x, "y": l.y, "z": l.z,
                            "l": l.l, "w": l.w, "h": l.h, "yaw": l.rotation_z, "score": l.score});
                        if let Some(n) = l.num_points {
                            b["num_points"] = n.into();
                        }
                        b
                    })
                    .collect();
                serde_json::json!({"timestamp_us": t, "boxes": boxes})
            })
            .collect();
        let view = v.file_name().unwrap().to_str().unwrap();
        let r = client
            .post(server.api(&format!("/sequences/{sid}/detections")))
            .json(&serde_json::json!({"view": view, "frames": frames}))
            .send()
            .await
            .unwrap();
        let status = r.status().as_u16();
        assert_eq!(status, 201, "{}", r.text().await.unwrap());
    }
}

/// `radlab label SID --wait`, then the radar version's export (sequence name
/// and version id removed).
fn label_export(env: &Env, sid: i64) -> Value {
    let v = env.run_json(&["label", &sid.to_string(), "--wait"]);
    let radar = v["versions"]["radar"].as_i64().expect("a radar version");
    let out = env.path().join(format!("export-{sid}.json"));
    env.run_json(&["export", &radar.to_string(), "--out", out.to_str().unwrap()]);
    let mut doc: Value = serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
    let o = doc.as_object_mut().unwrap();
    o.remove("sequence");
    o.remove("label_version_id");
    doc
}

fn ingest(env: &Env, path: &Path) -> i64 {
    env.run_json(&["ingest", path.to_str().unwrap()])["sequence_id"]
        .as_i64()
        .unwrap()
}

#[test]
fn python_bag_ingests_like_the_folder_and_labels_the_same() {
    let env = Env::new();
    let drive = sim_copy(env.path(), "drive");
    let bag = env.path().join("drive-py.mcap");
    python_bag(&drive, &bag, "lz4");
    let f = ingest(&env, &drive);
    let b = ingest(&env, &bag);
    assert_ne!(f, b);
    assert_same_sequence(&env.db_path(), f, b);
    // Idempotent: the same bag again is the same sequence, nothing added.
    let before = env.db_counts();
    assert_eq!(ingest(&env, &bag), b);
    assert_eq!(env.db_counts(), before);

    // Reading back seeks into the bag: the same bytes as the folder's files.
    let server = env.serve(&[]);
    let rt = tokio::runtime::Runtime::new().unwrap();
    rt.block_on(async {
        let client = server.client();
        for kind in ["radar-scans", "lidar-frames"] {
            let mut ids = Vec::new();
            for sid in [f, b] {
                let v: Value = client
                    .get(server.api(&format!("/sequences/{sid}/{kind}?limit=1000")))
                    .send()
                    .await
                    .unwrap()
                    .json()
                    .await
                    .unwrap();
                let list: Vec<i64> = v["items"]
                    .as_array()
                    .unwrap()
                    .iter()
                    .map(|i| i["id"].as_i64().unwrap())
                    .collect();
                ids.push(list);
            }
            assert_eq!(ids[0].len(), ids[1].len());
            assert!(!ids[0].is_empty());
            for (i, (x, y)) in ids[0].iter().zip(&ids[1]).enumerate().step_by(5) {
                let mut got = Vec::new();
                for id in [*x, *y] {
                    let path = if kind == "radar-scans" {
                        format!("/radar-scans/{id}/polar.png")
                    } else {
                        format!("/lidar-frames/{id}/points?format=binary")
                    };
                    let r = client.get(server.api(&path)).send().await.unwrap();
                    assert_eq!(r.status().as_u16(), 200, "{kind} {id}");
                    got.push(r.bytes().await.unwrap());
                }
                assert_eq!(
                    got[0], got[1],
                    "{kind} #{i}: bag read differs from folder read"
                );
            }
        }
        post_detections(&server, &drive, b).await;
    });
    drop(server);
    let det = "SELECT s.view, d.frame_timestamp_us, d.class, d.x, d.y, d.z, d.l, d.w, d.h, d.yaw, d.score, \
               d.num_points FROM detections d JOIN detection_sets s ON s.id = d.detection_set_id \
               WHERE s.sequence_id = ? ORDER BY s.view, d.frame_timestamp_us, d.rowid";
    assert_eq!(
        rows(&env.db_path(), det, f),
        rows(&env.db_path(), det, b),
        "detections"
    );

    let (ef, eb) = (label_export(&env, f), label_export(&env, b));
    let n_boxes: usize = ef["scans"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| s["boxes"].as_array().unwrap().len())
        .sum();
    assert!(n_boxes > 0, "the pipeline produced radar boxes");
    if ef != eb {
        // Only float rounding of the pose conversion may differ.
        assert_close(&ef, &eb, 1e-9, "radar export");
        eprintln!("radar exports equal to 1e-9 (not byte-identical)");
    } else {
        eprintln!("radar exports identical ({n_boxes} boxes)");
    }
}

#[test]
fn rust_writer_bag_matches_the_folder() {
    let env = Env::new();
    let args = [
        "--seconds",
        "2",
        "--seed",
        "11",
        "--tiny-lidar",
        "--scenario",
        "mixed",
    ];
    let folder = env.run_json(&[&["simulate", "--out", "a"][..], &args].concat());
    let bag = env.run_json(
        &[
            &[
                "simulate",
                "--out",
                "b",
                "--format",
                "mcap",
                "--compression",
                "zstd",
            ][..],
            &args,
        ]
        .concat(),
    );
    let bag_path = env.path().join(bag["path"].as_str().unwrap());
    assert!(bag_path.is_file() && bag_path.extension().unwrap() == "mcap");
    assert!(
        env.path()
            .join(bag["truth"].as_str().unwrap())
            .join("radar_boxes.json")
            .is_file()
    );
    let f = ingest(&env, Path::new(folder["path"].as_str().unwrap()));
    let b =
        env.run_json(&["ingest", bag_path.to_str().unwrap(), "--name", "zstd-bag"])["sequence_id"]
            .as_i64()
            .unwrap();
    assert_same_sequence(&env.db_path(), f, b);
    // Uncompressed chunks: slices point straight into the bag.
    let bag2 = env.run_json(
        &[
            &[
                "simulate",
                "--out",
                "c",
                "--format",
                "mcap",
                "--compression",
                "none",
            ][..],
            &args,
        ]
        .concat(),
    );
    let c = env.run_json(&[
        "ingest",
        bag2["path"].as_str().unwrap(),
        "--name",
        "uncompressed",
    ])["sequence_id"]
        .as_i64()
        .unwrap();
    assert_same_sequence(&env.db_path(), f, c);
    let n: Vec<Vec<Value>> = rows(
        &env.db_path(),
        "SELECT COUNT(*) FROM file_slices s JOIN files f ON f.id = s.file_id WHERE f.sequence_id = ? AND s.chunk_offset IS NULL",
        c,
    );
    assert!(n[0][0].as_i64().unwrap() > 0);
}

// --- bad inputs --------------------------------------------------------------

/// Rewrite `src` into `dst` message by message; `edit(topic, index in topic,
/// schema name, data)` may change the schema name and the data.
fn rewrite_bag(
    src: &Path,
    dst: &Path,
    mut edit: impl FnMut(&str, usize, &mut String, &mut Vec<u8>),
) {
    use radlab_workers::mcap_io::{mcap, open_writer, read_all_messages};
    let bytes = std::fs::read(src).unwrap();
    let mut w = open_writer(
        std::io::BufWriter::new(std::fs::File::create(dst).unwrap()),
        radlab_store::bag::Compression::Zstd,
        "radlab tests",
    )
    .unwrap();
    let mut channels: BTreeMap<(String, String), u16> = BTreeMap::new();
    let mut counts: BTreeMap<String, usize> = BTreeMap::new();
    for (topic, schema, text, header, data) in read_all_messages(&bytes).unwrap() {
        let mut name = schema;
        let idx = counts.entry(topic.clone()).or_default();
        let mut data = data;
        edit(&topic, *idx, &mut name, &mut data);
        *idx += 1;
        let key = (topic.clone(), name.clone());
        let ch = match channels.get(&key) {
            Some(c) => *c,
            None => {
                let s = w.add_schema(&name, "ros2msg", &text).unwrap();
                let c = w.add_channel(s, &topic, "cdr", &BTreeMap::new()).unwrap();
                channels.insert(key, c);
                c
            }
        };
        let h = mcap::records::MessageHeader {
            channel_id: ch,
            ..header
        };
        w.write_to_known_channel(&h, &data).unwrap();
    }
    w.finish().unwrap();
}

/// Set the `header.stamp` of a CDR message whose first field is a Header.
fn set_stamp(data: &mut [u8], t: Time) {
    data[4..8].copy_from_slice(&t.sec.to_le_bytes());
    data[8..12].copy_from_slice(&t.nanosec.to_le_bytes());
}
fn get_stamp(data: &[u8]) -> Time {
    Time {
        sec: i32::from_le_bytes(data[4..8].try_into().unwrap()),
        nanosec: u32::from_le_bytes(data[8..12].try_into().unwrap()),
    }
}

/// A 100 x 400 grey PNG (a radar image of the wrong size).
fn small_png() -> Vec<u8> {
    let mut out = Vec::new();
    {
        let mut e = png::Encoder::new(&mut out, 100, 400);
        e.set_color(png::ColorType::Grayscale);
        e.set_depth(png::BitDepth::Eight);
        let mut w = e.write_header().unwrap();
        w.write_image_data(&vec![7u8; 100 * 400]).unwrap();
    }
    out
}

/// The byte offset of the `n`-th chunk record's compressed records.
fn chunk_data_offset(bytes: &[u8], n: usize) -> (usize, usize) {
    let mut p = 8;
    let mut seen = 0;
    while p + 9 <= bytes.len() {
        let op = bytes[p];
        let len = u64::from_le_bytes(bytes[p + 1..p + 9].try_into().unwrap()) as usize;
        if op == 0x06 {
            if seen == n {
                let body = &bytes[p + 9..p + 9 + len];
                let clen = u32::from_le_bytes(body[28..32].try_into().unwrap()) as usize;
                let start = p + 9 + 32 + clen + 8;
                return (start, p + 9 + len);
            }
            seen += 1;
        }
        p += 9 + len;
    }
    panic!("bag has fewer than {} chunks", n + 1);
}

#[test]
fn bad_bags_name_topic_message_and_field_and_store_nothing() {
    let env = Env::new();
    let drive = sim_copy(env.path(), "drive");
    let good = env.path().join("good.mcap");
    radlab_workers::mcap_write::write_folder_as_mcap(
        &drive,
        &good,
        radlab_workers::mcap_write::BagCompression::Zstd,
    )
    .unwrap();
    // A sequence already stored: a failed ingest must leave it as it is.
    ingest(&env, &drive);

    let mut cases: Vec<(&str, PathBuf, Vec<&str>)> = Vec::new();
    // Corrupt chunk: bytes flipped inside the third chunk's compressed data.
    let corrupt = env.path().join("corrupt.mcap");
    let mut bytes = std::fs::read(&good).unwrap();
    let (a, b) = chunk_data_offset(&bytes, 2);
    for x in &mut bytes[a + (b - a) / 2..a + (b - a) / 2 + 64] {
        *x ^= 0x5a;
    }
    std::fs::write(&corrupt, &bytes).unwrap();
    cases.push((
        "corrupt chunk",
        corrupt,
        vec![
            "corrupt chunk at byte",
            "last message read:",
            "topic /radar/b_scan_png",
        ],
    ));

    let unknown = env.path().join("unknown-schema.mcap");
    rewrite_bag(&good, &unknown, |topic, _, name, _| {
        if topic == "/lidar/points" {
            *name = "sensor_msgs/msg/LaserScan".into();
        }
    });
    cases.push((
        "unknown schema",
        unknown,
        vec![
            "topic /lidar/points, message 0",
            "field schema",
            "sensor_msgs/msg/LaserScan",
        ],
    ));

    let no_z = env.path().join("no-z.mcap");
    rewrite_bag(&good, &no_z, |topic, i, _, data| {
        if topic == "/lidar/points" && i == 3 {
            let src = "m";
            let mut c = PointCloud2::decode(&mut CdrReader::new(data, src).unwrap()).unwrap();
            c.fields.retain(|f| f.name != "z");
            *data = c.encode();
        }
    });
    cases.push((
        "PointCloud2 without z",
        no_z,
        vec!["topic /lidar/points, message 3", "field fields", "`z`"],
    ));

    let small = env.path().join("small-radar.mcap");
    rewrite_bag(&good, &small, |topic, i, _, data| {
        if topic == "/radar/b_scan_png" && i == 2 {
            let mut img =
                radlab_core::ros2::CompressedImage::decode(&mut CdrReader::new(data, "m").unwrap())
                    .unwrap();
            let png = small_png();
            img.data = &png;
            *data = img.encode();
        }
    });
    cases.push((
        "radar image of the wrong size",
        small,
        vec!["topic /radar/b_scan_png, message 2", "field data", "width"],
    ));

    let back = env.path().join("backwards.mcap");
    let mut prev = Time::default();
    rewrite_bag(&good, &back, |topic, i, _, data| {
        if topic == "/lidar/points" {
            if i == 5 {
                let t = Time::from_us(prev.to_us() - 1000);
                set_stamp(data, t);
            }
            prev = get_stamp(data);
        }
    });
    cases.push((
        "timestamps going backwards",
        back,
        vec![
            "topic /lidar/points, message 5",
            "field header.stamp",
            "going backwards",
        ],
    ));

    for (what, path, needles) in cases {
        let before = env.db_counts();
        let out = env.run(&["ingest", path.to_str().unwrap()]);
        let err = stderr_of(&out);
        assert!(!out.status.success(), "{what}: ingest succeeded");
        for n in needles {
            assert!(err.contains(n), "{what}: error lacks {n:?}: {err}");
        }
        assert!(
            err.contains(path.to_str().unwrap()),
            "{what}: error names the bag: {err}"
        );
        assert_eq!(env.db_counts(), before, "{what}: something was stored");
    }
    // The good bag still ingests.
    ingest(&env, &good);
}

// --- Navtech's ROS 2 driver messages -----------------------------------------

/// The radar scans of sequence `sid`: rows of `radar_scans` and the decoded
/// polar PNG of each (from the folder's file or the blob store).
fn radar_polar(env: &Env, sid: i64) -> Vec<(Vec<Value>, radlab_core::boreas::RadarScan)> {
    let q = "SELECT r.idx, r.timestamp_us, r.num_azimuths, r.num_bins, r.resolution_m, r.first_row_us, \
             r.last_row_us, fl.storage, fl.location FROM radar_scans r JOIN files fl ON fl.id = r.file_id \
             WHERE r.sequence_id = ? ORDER BY r.idx";
    rows(&env.db_path(), q, sid)
        .into_iter()
        .map(|mut r| {
            let location = r.pop().unwrap();
            let storage = r.pop().unwrap();
            let location = location.as_str().unwrap();
            let path = if storage.as_str() == Some("blob") {
                env.path().join("radlab-data/blobs").join(location)
            } else {
                PathBuf::from(location)
            };
            let png = std::fs::read(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
            let scan = radlab_core::boreas::decode_radar_png(
                &png,
                "scan",
                &radlab_core::boreas::RadarDecodeOptions {
                    resolution_m: None,
                    range_offset_m: -0.31,
                },
            )
            .unwrap();
            (r, scan)
        })
        .collect()
}

/// Same scans (times, azimuths, encoder counts, range bins, resolution) as
/// the folder; the driver's messages carry no chirp direction, so every row
/// of a Navtech scan is flagged 255.
fn assert_same_radar_as_folder(env: &Env, f: i64, n: i64, what: &str) {
    let (a, b) = (radar_polar(env, f), radar_polar(env, n));
    assert!(!a.is_empty());
    assert_eq!(a.len(), b.len(), "{what}: scan count");
    for ((ra, sa), (rb, sb)) in a.iter().zip(&b) {
        assert_eq!(ra, rb, "{what}: radar_scans row");
        assert_eq!(sa.timestamps_us, sb.timestamps_us, "{what}: row times");
        assert_eq!(sa.encoders, sb.encoders, "{what}: encoders");
        assert_eq!(sa.power, sb.power, "{what}: range bins");
        assert!(
            sb.chirp_bytes.iter().all(|c| *c == 255),
            "{what}: chirp flags"
        );
    }
}

#[test]
fn navtech_driver_bags_ingest_to_the_folders_scans() {
    let env = Env::new();
    let drive = sim_copy(env.path(), "drive");
    let f = ingest(&env, &drive);
    // Our writer (Navtech's byte-array layout, lz4).
    let ours = env.path().join("navtech-rust.mcap");
    radlab_workers::mcap_write::write_folder_as_mcap_with(
        &drive,
        &ours,
        radlab_workers::mcap_write::BagCompression::Lz4,
        1,
        radlab_workers::mcap_write::RadarMessages::NavtechFft,
    )
    .unwrap();
    let n = ingest(&env, &ours);
    assert_same_radar_as_folder(&env, f, n, "rust-written Navtech bag");
    // Lidar, poses and calibration as for any bag.
    let frames = "SELECT l.idx, l.timestamp_us, l.num_points, fl.blake3 FROM lidar_frames l \
                  JOIN files fl ON fl.id = l.file_id WHERE l.sequence_id = ? ORDER BY l.idx";
    assert_eq!(
        rows(&env.db_path(), frames, f),
        rows(&env.db_path(), frames, n)
    );

    // The official Python writer, same layout (Pillow reads the PNG rows).
    let python = ensure_python_mcap();
    let py = env.path().join("navtech-py.mcap");
    let o = Command::new(&python)
        .arg(repo().join("tests/mcap_from_folder.py"))
        .args([
            drive.to_str().unwrap(),
            py.to_str().unwrap(),
            "--compression",
            "zstd",
            "--radar",
            "navtech",
        ])
        .output()
        .expect("run the test Python");
    assert!(
        o.status.success(),
        "mcap_from_folder.py --radar navtech: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    let p = ingest(&env, &py);
    assert_same_radar_as_folder(&env, f, p, "python-written Navtech bag");

    // A rotation whose azimuths change their bin count: named, nothing stored.
    let bad = env.path().join("navtech-bad.mcap");
    rewrite_bag(&ours, &bad, |topic, i, _, data| {
        if topic == "/radar_data/fft_data" && i == 1000 {
            let layout = radlab_core::ros2::navtech::MsgLayout::parse(
                &radlab_core::ros2::navtech::schema_text_fft(),
                "s",
            )
            .unwrap();
            let mut m = radlab_core::ros2::navtech::FftAzimuth::decode(
                &layout,
                &mut CdrReader::new(data, "m").unwrap(),
            )
            .unwrap();
            let short = m.data[..100].to_vec();
            m.data = &short;
            *data = m.encode().unwrap();
        }
    });
    let before = env.db_counts();
    let out = env.run(&["ingest", bad.to_str().unwrap()]);
    let err = stderr_of(&out);
    assert!(!out.status.success());
    for needle in [
        "topic /radar_data/fft_data, message 1000",
        "field data",
        "100 range bins",
    ] {
        assert!(err.contains(needle), "error lacks {needle:?}: {err}");
    }
    assert_eq!(env.db_counts(), before, "something was stored");

    // On a fresh store the scans assembled before the bad message were
    // new blobs: the failed ingest removes them again.
    let fresh = Env::new();
    let out = fresh.run(&["ingest", bad.to_str().unwrap()]);
    assert!(!out.status.success());
    let blobs = fresh.path().join("radlab-data/blobs");
    let mut left = Vec::new();
    let mut stack = vec![blobs.clone()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).into_iter().flatten().flatten() {
            if e.path().is_dir() {
                stack.push(e.path());
            } else {
                left.push(e.path());
            }
        }
    }
    assert!(
        left.is_empty(),
        "a failed Navtech ingest left blobs: {left:?}"
    );
}
