//! Ingest over the real binary: real Boreas labels, idempotency, and every
//! bad input named with its file and row/line while the database stays as
//! it was.

use crate::common;

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

use common::{Env, fixtures, sim_copy, stderr_of, stdout_json};
use radlab_core::boreas::{LidarPoint, encode_lidar_bin};

/// A sequence directory made of the real boreas-objects-v1 calibration,
/// lidar poses and 100 label files, with a tiny lidar file per labelled
/// frame (the public demo has no real point files).
fn objects_v1_sequence(dst: &Path) -> std::path::PathBuf {
    let real = fixtures().join("data/real/boreas-objects-v1");
    let root = dst.join("boreas-objects-v1");
    common::copy_dir(&real.join("calib"), &root.join("calib"));
    common::copy_dir(&real.join("applanix"), &root.join("applanix"));
    common::copy_dir(
        &real.join("labels_detection"),
        &root.join("labels_detection"),
    );
    std::fs::create_dir_all(root.join("lidar")).unwrap();
    for e in std::fs::read_dir(root.join("labels_detection")).unwrap() {
        let stem = e
            .unwrap()
            .path()
            .file_stem()
            .unwrap()
            .to_string_lossy()
            .into_owned();
        let mut bytes = Vec::new();
        let pts: Vec<LidarPoint> = (0..10)
            .map(|i| LidarPoint {
                x: i as f32,
                y: 1.0,
                z: -1.5,
                intensity: 10.0,
                laser_id: (i % 128) as f32,
                t_s: -0.05 + 0.01 * i as f32,
            })
            .collect();
        encode_lidar_bin(&pts, &mut bytes);
        std::fs::write(root.join("lidar").join(format!("{stem}.bin")), bytes).unwrap();
    }
    root
}

#[test]
fn real_labels_import_with_their_totals_and_track_ids() {
    let env = Env::new();
    let seq = objects_v1_sequence(env.path());
    let out = env.run(&["ingest", seq.to_str().unwrap()]);
    assert!(out.status.success(), "{}", stderr_of(&out));
    let v = stdout_json(&out);
    assert_eq!(v["lidar_frames"], 100);
    let version = v["label_versions"][0]
        .as_i64()
        .expect("a lidar-reference version");

    // Independent count straight from the files.
    let mut file_classes: BTreeMap<String, u64> = BTreeMap::new();
    let mut file_tracks = BTreeSet::new();
    for e in std::fs::read_dir(seq.join("labels_detection")).unwrap() {
        for line in std::fs::read_to_string(e.unwrap().path())
            .unwrap()
            .lines()
            .filter(|l| !l.trim().is_empty())
        {
            let f: Vec<&str> = line.split_whitespace().collect();
            *file_classes.entry(f[1].to_string()).or_default() += 1;
            file_tracks.insert(f[0].to_string());
        }
    }
    // The totals the reference documents for these 100 files.
    assert_eq!(file_classes.get("Car"), Some(&2125));
    assert_eq!(file_classes.get("Misc"), Some(&23));
    assert_eq!(file_classes.get("Pedestrian"), Some(&11));

    let export = env.path().join("ref.json");
    let out = env.run(&[
        "export",
        &version.to_string(),
        "--out",
        export.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", stderr_of(&out));
    let doc: serde_json::Value = serde_json::from_slice(&std::fs::read(&export).unwrap()).unwrap();
    assert_eq!(doc["format"], "radlab-json");
    assert_eq!(doc["frame"], "lidar");
    assert_eq!(doc["scans"].as_array().unwrap().len(), 100);
    let mut classes: BTreeMap<String, u64> = BTreeMap::new();
    let mut tracks = BTreeSet::new();
    for s in doc["scans"].as_array().unwrap() {
        for b in s["boxes"].as_array().unwrap() {
            *classes
                .entry(b["class"].as_str().unwrap().to_string())
                .or_default() += 1;
            tracks.insert(b["track_id"].as_str().unwrap().to_string());
        }
    }
    assert_eq!(classes, file_classes);
    assert_eq!(tracks, file_tracks);

    let versions = env.run(&["versions", "boreas-objects-v1"]);
    let line: serde_json::Value = serde_json::from_str(
        String::from_utf8_lossy(&versions.stdout)
            .lines()
            .next()
            .unwrap(),
    )
    .unwrap();
    assert_eq!(line["kind"], "lidar-reference");
    assert_eq!(line["stats"]["num_boxes"], 2159);
    assert_eq!(line["stats"]["num_tracks"], file_tracks.len());
}

#[test]
fn ingesting_the_same_directory_twice_gives_the_same_sequence() {
    let env = Env::new();
    let seq = sim_copy(env.path(), "drive");
    let a = env.run(&["ingest", seq.to_str().unwrap()]);
    assert!(a.status.success(), "{}", stderr_of(&a));
    let before = env.db_counts();
    // Through a different spelling of the same path.
    let other = env.path().join("./drive/../drive");
    let b = env.run(&["ingest", other.to_str().unwrap()]);
    assert!(b.status.success(), "{}", stderr_of(&b));
    assert_eq!(
        stdout_json(&a)["sequence_id"],
        stdout_json(&b)["sequence_id"]
    );
    assert_eq!(stdout_json(&b)["created"], false);
    assert_eq!(env.db_counts(), before, "a second ingest must not add rows");
    assert!(
        before["radar_scans"] > 0 && before["lidar_frames"] > 0 && before["detection_sets"] == 12
    );
}

/// Ingest a corrupted copy into a database that already holds a good
/// sequence; the error must name `file_part` and `where_part`, and no row
/// may change.
fn assert_rejected(corrupt: impl FnOnce(&Path), file_part: &str, where_part: &str) {
    let env = Env::new();
    let good = sim_copy(env.path(), "good");
    let ok = env.run(&["ingest", good.to_str().unwrap()]);
    assert!(ok.status.success(), "{}", stderr_of(&ok));
    let before = env.db_counts();
    let bad = sim_copy(env.path(), "bad");
    corrupt(&bad);
    let out = env.run(&["ingest", bad.to_str().unwrap()]);
    let err = stderr_of(&out);
    assert!(
        !out.status.success(),
        "a corrupt sequence was accepted: {err}"
    );
    assert!(
        err.contains(file_part),
        "error does not name {file_part:?}: {err}"
    );
    assert!(
        err.contains(where_part),
        "error does not say {where_part:?}: {err}"
    );
    assert_eq!(
        env.db_counts(),
        before,
        "a failed ingest left rows behind ({err})"
    );
}

fn radar_files(seq: &Path) -> Vec<std::path::PathBuf> {
    let mut v: Vec<_> = std::fs::read_dir(seq.join("radar"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    v.sort();
    v
}

/// Raw 8-bit rows of a grey PNG, and its size.
fn png_rows(bytes: &[u8]) -> (Vec<u8>, u32, u32) {
    let dec = png::Decoder::new(std::io::Cursor::new(bytes));
    let mut reader = dec.read_info().unwrap();
    let mut buf = vec![0; reader.output_buffer_size().unwrap()];
    let info = reader.next_frame(&mut buf).unwrap();
    buf.truncate(info.buffer_size());
    (buf, info.width, info.height)
}

fn grey_png(data: &[u8], width: u32, height: u32) -> Vec<u8> {
    let mut out = Vec::new();
    let mut enc = png::Encoder::new(&mut out, width, height);
    enc.set_color(png::ColorType::Grayscale);
    enc.set_depth(png::BitDepth::Eight);
    enc.write_header().unwrap().write_image_data(data).unwrap();
    out
}

#[test]
fn truncated_png_is_rejected() {
    assert_rejected(
        |seq| {
            let f = radar_files(seq)[1].clone();
            let bytes = std::fs::read(&f).unwrap();
            std::fs::write(&f, &bytes[..bytes.len() / 2]).unwrap();
        },
        "radar/",
        "PNG",
    );
}

#[test]
fn wrong_png_width_is_rejected() {
    assert_rejected(
        |seq| {
            let f = radar_files(seq)[0].clone();
            std::fs::write(&f, grey_png(&vec![0u8; 400 * 1000], 1000, 400)).unwrap();
        },
        "radar/",
        "width",
    );
}

#[test]
fn non_monotonic_azimuth_timestamps_are_rejected() {
    assert_rejected(
        |seq| {
            let f = radar_files(seq)[2].clone();
            let (mut rows, w, h) = png_rows(&std::fs::read(&f).unwrap());
            let stride = w as usize;
            // Row 10 gets row 9's timestamp minus 1 us.
            let t9 = i64::from_le_bytes(rows[9 * stride..9 * stride + 8].try_into().unwrap());
            rows[10 * stride..10 * stride + 8].copy_from_slice(&(t9 - 1).to_le_bytes());
            std::fs::write(&f, grey_png(&rows, w, h)).unwrap();
        },
        "radar/",
        "row 10",
    );
}

#[test]
fn twelve_column_pose_csv_row_is_rejected() {
    assert_rejected(
        |seq| {
            let p = seq.join("applanix/radar_poses.csv");
            let text = std::fs::read_to_string(&p).unwrap();
            let mut lines: Vec<String> = text.lines().map(str::to_string).collect();
            let cut = lines[3].rsplit_once(',').unwrap().0.to_string();
            lines[3] = cut;
            std::fs::write(&p, lines.join("\n") + "\n").unwrap();
        },
        "applanix/radar_poses.csv",
        "line 4",
    );
}

#[test]
fn nan_in_a_label_line_is_rejected() {
    assert_rejected(
        |seq| {
            let mut files: Vec<_> = std::fs::read_dir(seq.join("labels_detection"))
                .unwrap()
                .map(|e| e.unwrap().path())
                .collect();
            files.sort();
            let f = &files[0];
            let text = std::fs::read_to_string(f).unwrap();
            let mut lines: Vec<String> = text.lines().map(str::to_string).collect();
            let mut fields: Vec<String> = lines[1].split_whitespace().map(str::to_string).collect();
            fields[5] = "NaN".into();
            lines[1] = fields.join(" ");
            std::fs::write(f, lines.join("\n") + "\n").unwrap();
        },
        "labels_detection/",
        "line 2",
    );
}

#[test]
fn non_rigid_calibration_is_rejected() {
    assert_rejected(
        |seq| {
            std::fs::write(
                seq.join("calib/T_radar_lidar.txt"),
                "2 0 0 0\n0 1 0 0\n0 0 1 0\n0 0 0 1\n",
            )
            .unwrap();
        },
        "calib/T_radar_lidar.txt",
        "rigid",
    );
}

#[test]
fn non_4x4_calibration_is_rejected() {
    assert_rejected(
        |seq| {
            std::fs::write(
                seq.join("calib/T_applanix_lidar.txt"),
                "1 0 0 0\n0 1 0 0\n0 0 1 0\n",
            )
            .unwrap();
        },
        "calib/T_applanix_lidar.txt",
        "4",
    );
}

#[test]
fn missing_calib_is_rejected() {
    assert_rejected(
        |seq| std::fs::remove_dir_all(seq.join("calib")).unwrap(),
        "bad",
        "calib/",
    );
}

#[test]
fn sensor_timestamp_outside_the_pose_span_is_rejected() {
    assert_rejected(
        |seq| {
            let files = radar_files(seq);
            let last = files.last().unwrap();
            let t: i64 = last.file_stem().unwrap().to_string_lossy().parse().unwrap();
            let late = t + 60_000_000;
            // A valid scan whose own rows are consistent, far beyond the poses.
            let (mut rows, w, h) = png_rows(&std::fs::read(last).unwrap());
            for r in 0..h as usize {
                let off = r * w as usize;
                let tr = i64::from_le_bytes(rows[off..off + 8].try_into().unwrap()) + 60_000_000;
                rows[off..off + 8].copy_from_slice(&tr.to_le_bytes());
            }
            std::fs::write(seq.join(format!("radar/{late}.png")), grey_png(&rows, w, h)).unwrap();
        },
        "radar/",
        "outside the pose span",
    );
}
