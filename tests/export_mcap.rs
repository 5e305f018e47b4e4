//! The `mcap` export, end to end over the real binary: a simulated drive is
//! ingested, its truth radar boxes imported, `radlab export V --format mcap`
//! writes one file, and the official Python readers (`mcap` +
//! `mcap-protobuf-support`, from scripts/requirements-test.txt, run with
//! `RADLAB_TEST_PYTHON`) decode every message with the protobuf descriptors
//! stored in the file. The test compares what they read with the version
//! (its radlab-json export) and the drive's lidar files, and prints the
//! export's throughput (no timing assertion).

use crate::common;

use std::collections::BTreeMap;
use std::path::Path;
use std::process::Command;
use std::time::Instant;

use common::{Env, stderr_of};
use serde_json::Value;

/// Reads the MCAP at argv[1] and prints one JSON summary of what it holds.
const READER: &str = r#"
import json, sys
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory
from google.protobuf import descriptor_pb2

def ns(ts):
    return ts.seconds * 1_000_000_000 + ts.nanos

out = {"schemas": {}, "channels": {}, "topics": {}, "file_order_ok": True, "metadata": {}}
with open(sys.argv[1], "rb") as f:
    reader = make_reader(f, decoder_factories=[DecoderFactory()])
    summary = reader.get_summary()
    for s in summary.schemas.values():
        fds = descriptor_pb2.FileDescriptorSet()
        fds.ParseFromString(s.data)
        names = [f"{fd.package}.{m.name}" for fd in fds.file for m in fd.message_type]
        out["schemas"][s.name] = {"encoding": s.encoding, "defines_itself": s.name in names}
    for c in summary.channels.values():
        out["channels"][c.topic] = {
            "schema": summary.schemas[c.schema_id].name,
            "message_encoding": c.message_encoding,
        }
    out["statistics"] = {
        summary.channels[k].topic: v for k, v in summary.statistics.channel_message_counts.items()
    }
    for m in reader.iter_metadata():
        out["metadata"][m.name] = dict(m.metadata)
    last = -1
    for schema, channel, message, proto in reader.iter_decoded_messages(log_time_order=False):
        if message.log_time < last:
            out["file_order_ok"] = False
        last = message.log_time
        assert message.publish_time == message.log_time
        t = out["topics"].setdefault(channel.topic, {"count": 0, "stamp_matches_log_time": True})
        t["count"] += 1
        topic = channel.topic
        if topic == "/radar/cartesian":
            t["stamp_matches_log_time"] &= ns(proto.timestamp) == message.log_time
            t.setdefault("frame_ids", []).append(proto.frame_id)
            t.setdefault("formats", []).append(proto.format)
            d = bytes(proto.data)
            t.setdefault("png", []).append(d[:8] == b"\x89PNG\r\n\x1a\n")
            t.setdefault("width", []).append(int.from_bytes(d[16:20], "big"))
            t.setdefault("log_us", []).append(message.log_time // 1000)
        elif topic == "/labels/boxes":
            t.setdefault("entities", []).append(len(proto.entities))
            cubes = []
            for e in proto.entities:
                t["stamp_matches_log_time"] &= ns(e.timestamp) == message.log_time
                t.setdefault("frame_ids", []).append(e.frame_id)
                for c in e.cubes:
                    p, q, s = c.pose.position, c.pose.orientation, c.size
                    cubes.append([p.x, p.y, p.z, q.x, q.y, q.z, q.w, s.x, s.y, s.z])
            t.setdefault("cubes", []).append(cubes)
            t.setdefault("log_us", []).append(message.log_time // 1000)
        elif topic == "/lidar/points":
            t["stamp_matches_log_time"] &= ns(proto.timestamp) == message.log_time
            t.setdefault("frame_ids", []).append(proto.frame_id)
            t.setdefault("points", []).append(len(proto.data) // proto.point_stride)
            t.setdefault("whole_points", []).append(len(proto.data) % proto.point_stride == 0)
            t["fields"] = [[fl.name, fl.offset, fl.type] for fl in proto.fields]
            t.setdefault("log_us", []).append(message.log_time // 1000)
        elif topic == "/tf":
            for tr in proto.transforms:
                t["stamp_matches_log_time"] &= ns(tr.timestamp) == message.log_time
                pair = f"{tr.parent_frame_id}->{tr.child_frame_id}"
                t.setdefault("pairs", {}).setdefault(pair, 0)
                t["pairs"][pair] += 1
                q = tr.rotation
                t.setdefault("unit_rotations", True)
                t["unit_rotations"] &= abs(q.x**2 + q.y**2 + q.z**2 + q.w**2 - 1) < 1e-9
print(json.dumps(out))
"#;

fn read_mcap(path: &Path) -> Value {
    let python = common::python();
    let o = Command::new(&python)
        .args(["-c", READER, path.to_str().unwrap()])
        .output()
        .unwrap_or_else(|e| panic!("run {python}: {e}"));
    assert!(
        o.status.success(),
        "the Python MCAP reader ({python}; needs scripts/requirements-test.txt) failed: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    serde_json::from_slice(&o.stdout).expect("reader prints JSON")
}

fn u64s(v: &Value) -> Vec<u64> {
    v.as_array()
        .unwrap_or_else(|| panic!("{v} is not an array"))
        .iter()
        .map(|x| x.as_u64().unwrap())
        .collect()
}

#[test]
fn mcap_export_opens_with_the_protobuf_descriptors_it_carries() {
    let env = Env::new();
    let (seq_dir, sid) = env.ingest_sim();
    let version = env.import_truth(&seq_dir, sid);
    let v = version.to_string();

    // The version as radlab-json: the scans and boxes to expect.
    let json_path = env.path().join("v.json");
    env.run_json(&[
        "export",
        &v,
        "--format",
        "radlab-json",
        "--out",
        json_path.to_str().unwrap(),
    ]);
    let doc: Value = serde_json::from_slice(&std::fs::read(&json_path).unwrap()).unwrap();
    let scans = doc["scans"].as_array().unwrap();
    let scan_us: Vec<u64> = scans
        .iter()
        .map(|s| s["timestamp_us"].as_u64().unwrap())
        .collect();
    let boxes_per_scan: Vec<usize> = scans
        .iter()
        .map(|s| s["boxes"].as_array().unwrap().len())
        .collect();
    let total_boxes: usize = boxes_per_scan.iter().sum();
    assert!(scans.len() >= 4 && total_boxes > 0, "the drive has boxes");
    assert!(
        boxes_per_scan.contains(&0) || scans.len() > 1,
        "at least two scans"
    );

    // The lidar frames of the drive within [first scan, last scan].
    let (first, last) = (scan_us[0], *scan_us.last().unwrap());
    let mut lidar_us: Vec<u64> = std::fs::read_dir(seq_dir.join("lidar"))
        .unwrap()
        .filter_map(|e| {
            let name = e.unwrap().file_name().into_string().unwrap();
            name.strip_suffix(".bin")?.parse().ok()
        })
        .filter(|t| (first..=last).contains(t))
        .collect();
    lidar_us.sort();
    assert!(!lidar_us.is_empty(), "lidar frames inside the span");

    let out = env.path().join("drive.mcap");
    let started = Instant::now();
    let summary = env.run_json(&[
        "export",
        &v,
        "--format",
        "mcap",
        "--out",
        out.to_str().unwrap(),
    ]);
    let secs = started.elapsed().as_secs_f64();
    let size = std::fs::metadata(&out).unwrap().len();
    assert_eq!(summary["files"], 1);
    assert_eq!(summary["scans"], scans.len());
    assert_eq!(summary["boxes"], total_boxes);
    assert_eq!(summary["bytes"], size, "bytes = the file's size");
    assert!(
        !env.path().join("drive.mcap.partial").exists(),
        "the partial file was renamed"
    );
    eprintln!(
        "bench export mcap: {} scans, {} boxes, {} lidar frames, {:.2} MB in {secs:.2} s \
         (whole CLI run): {:.1} scans/s, {:.0} boxes/s, {:.1} MB/s",
        scans.len(),
        total_boxes,
        lidar_us.len(),
        size as f64 / 1e6,
        scans.len() as f64 / secs,
        total_boxes as f64 / secs,
        size as f64 / 1e6 / secs,
    );

    let r = read_mcap(&out);
    // The four schemas, protobuf FileDescriptorSets that define their message.
    let want: BTreeMap<&str, &str> = [
        ("/radar/cartesian", "foxglove.CompressedImage"),
        ("/labels/boxes", "foxglove.SceneUpdate"),
        ("/lidar/points", "foxglove.PointCloud"),
        ("/tf", "foxglove.FrameTransforms"),
    ]
    .into();
    assert_eq!(
        r["schemas"].as_object().unwrap().len(),
        4,
        "{}",
        r["schemas"]
    );
    for (topic, schema) in &want {
        let s = &r["schemas"][*schema];
        assert_eq!(s["encoding"], "protobuf", "{schema}: {s}");
        assert_eq!(s["defines_itself"], true, "{schema}");
        let c = &r["channels"][*topic];
        assert_eq!(c["schema"], *schema, "{topic}");
        assert_eq!(c["message_encoding"], "protobuf", "{topic}");
        // At least one message of each schema decoded, stamps = log times.
        let t = &r["topics"][*topic];
        assert!(t["count"].as_u64().unwrap() > 0, "{topic}: no message");
        assert_eq!(t["stamp_matches_log_time"], true, "{topic}");
        assert_eq!(r["statistics"][*topic], t["count"], "{topic}: statistics");
    }
    assert_eq!(r["file_order_ok"], true, "messages in time order");

    // Images: one PNG per scan, at the scan's time, in the radar frame.
    let img = &r["topics"]["/radar/cartesian"];
    assert_eq!(img["count"], scans.len());
    assert_eq!(u64s(&img["log_us"]), scan_us);
    assert!(img["png"].as_array().unwrap().iter().all(|p| p == true));
    assert!(u64s(&img["width"]).iter().all(|w| *w == 1152));
    assert!(
        img["formats"]
            .as_array()
            .unwrap()
            .iter()
            .all(|f| f == "png")
    );
    assert!(
        img["frame_ids"]
            .as_array()
            .unwrap()
            .iter()
            .all(|f| f == "radar")
    );

    // Boxes: exactly one SceneUpdate per label scan, one cube per box.
    let bx = &r["topics"]["/labels/boxes"];
    assert_eq!(bx["count"], scans.len());
    assert_eq!(u64s(&bx["log_us"]), scan_us);
    assert!(u64s(&bx["entities"]).iter().all(|n| *n == 1));
    assert!(
        bx["frame_ids"]
            .as_array()
            .unwrap()
            .iter()
            .all(|f| f == "radar")
    );
    let cubes = bx["cubes"].as_array().unwrap();
    let cube_counts: Vec<usize> = cubes.iter().map(|c| c.as_array().unwrap().len()).collect();
    assert_eq!(
        cube_counts, boxes_per_scan,
        "cubes per scan = boxes per scan"
    );
    assert_eq!(cube_counts.iter().sum::<usize>(), total_boxes);
    // Pose, yaw quaternion (about +z of the z-down radar frame) and size.
    for (scan, cs) in scans.iter().zip(cubes) {
        for (b, c) in scan["boxes"]
            .as_array()
            .unwrap()
            .iter()
            .zip(cs.as_array().unwrap())
        {
            let c: Vec<f64> = c
                .as_array()
                .unwrap()
                .iter()
                .map(|x| x.as_f64().unwrap())
                .collect();
            let f = |k: &str| b[k].as_f64();
            let yaw = f("yaw").unwrap();
            let want = [
                f("x").unwrap(),
                f("y").unwrap(),
                f("z").unwrap_or(0.0),
                0.0,
                0.0,
                (yaw / 2.0).sin(),
                (yaw / 2.0).cos(),
                f("l").unwrap(),
                f("w").unwrap(),
                f("h").unwrap_or(1.5),
            ];
            for (k, (g, w)) in c.iter().zip(want).enumerate() {
                assert!(
                    (g - w).abs() < 1e-9,
                    "box {b}: cube field {k} is {g}, want {w}"
                );
            }
        }
    }

    // Lidar: every frame in the span, whole points in the Boreas layout.
    let li = &r["topics"]["/lidar/points"];
    assert_eq!(u64s(&li["log_us"]), lidar_us);
    assert!(
        li["frame_ids"]
            .as_array()
            .unwrap()
            .iter()
            .all(|f| f == "lidar")
    );
    assert!(
        li["whole_points"]
            .as_array()
            .unwrap()
            .iter()
            .all(|w| w == true)
    );
    assert!(u64s(&li["points"]).iter().all(|n| *n > 0));
    let names: Vec<&str> = li["fields"]
        .as_array()
        .unwrap()
        .iter()
        .map(|f| f[0].as_str().unwrap())
        .collect();
    assert_eq!(names, ["x", "y", "z", "intensity", "ring", "t"]);

    // Transforms: the static radar -> lidar once, world -> radar per scan.
    let tf = &r["topics"]["/tf"];
    assert_eq!(tf["pairs"]["radar->lidar"], 1, "{tf}");
    assert_eq!(tf["pairs"]["world->radar"], scans.len(), "{tf}");
    assert_eq!(tf["unit_rotations"], true);

    let meta = &r["metadata"]["radlab"];
    assert_eq!(meta["label_version_id"], v);
    assert_eq!(meta["boxes"], total_boxes.to_string());
    assert_eq!(meta["lidar_frames"], lidar_us.len().to_string());
}

#[test]
fn mcap_export_refuses_a_lidar_frame_version_and_leaves_nothing() {
    let env = Env::new();
    let (seq_dir, sid) = env.ingest_sim();
    // The lidar-frame truth, imported as a lidar version.
    let file = seq_dir.join("groundtruth/lidar_boxes.json");
    if !file.exists() {
        panic!("the simulated drive has no {}", file.display());
    }
    let imported = env.run_json(&[
        "import-labels",
        &sid.to_string(),
        "--file",
        file.to_str().unwrap(),
        "--kind",
        "lidar-reference",
    ]);
    let v = imported["label_version_id"].as_i64().unwrap().to_string();
    let out = env.path().join("lidar.mcap");
    let o = env.run(&[
        "export",
        &v,
        "--format",
        "mcap",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(!o.status.success());
    assert!(stderr_of(&o).contains("radar-frame"), "{}", stderr_of(&o));
    assert!(!out.exists() && !env.path().join("lidar.mcap.partial").exists());
}
