//! Exports and datasets over the real binary on a fresh database, each
//! format read back by a reader written from its format's convention:
//!
//! - radlab-json -> import -> export is identical (but for the new id);
//!   ndjson lines are the document's scans;
//! - boreas: every line parses as pyboreas reads it and gives the radar
//!   box's corners through `Cz_passive(rotation_z)`;
//! - radiate: a reader written from the RADIATE SDK's convention (top-left
//!   of the unrotated box in pixels, rotated counter-clockwise on the image
//!   about its centre; metric x = (u - 576)·res right, y = (576 - v)·res
//!   forward) gives every box back with IoU >= 0.999, in the right frame;
//! - kitti: one line per box with the radar-frame centre and yaw;
//! - coco: counts, categories and boxes as pycocotools reads them (when
//!   the test Python is there);
//! - the three image conditions: the groundtruth and estimated images
//!   differ from raw on a moving drive and agree with each other;
//! - datasets: create (admin only; a read-only token is refused), the
//!   build job, samples by split with boxes and previous frames, a tar
//!   export with range requests, byte-identical manifests and exports from
//!   the same inputs, and bad requests answered 422 naming the field.

use crate::common;

use std::collections::BTreeMap;
use std::path::Path;
use std::time::{Duration, Instant};

use common::{Env, Server, client_with_token};
use radlab_core::geometry::{BevBox, bev_iou};
use serde_json::{Value, json};

fn read_json(p: &Path) -> Value {
    serde_json::from_slice(&std::fs::read(p).unwrap_or_else(|e| panic!("{}: {e}", p.display())))
        .unwrap_or_else(|e| panic!("{}: {e}", p.display()))
}

fn f(v: &Value, k: &str) -> f64 {
    v[k].as_f64().unwrap_or_else(|| panic!("{k} of {v}"))
}

fn truth_boxes(doc: &Value) -> Vec<(i64, Value)> {
    let mut out = Vec::new();
    for s in doc["scans"].as_array().unwrap() {
        for b in s["boxes"].as_array().unwrap() {
            out.push((s["timestamp_us"].as_i64().unwrap(), b.clone()));
        }
    }
    out
}

fn bev(b: &Value) -> BevBox {
    BevBox {
        x: f(b, "x"),
        y: f(b, "y"),
        l: f(b, "l"),
        w: f(b, "w"),
        yaw: f(b, "yaw"),
    }
}

/// A RADIATE box as the SDK reads it, in radlab's radar frame: the SDK's
/// corners (rotation negated, standard rotation in (u, v) about the
/// centre), taken to metric, then to (x forward, y right).
fn radiate_reader(bbox: &Value, res: f64, origin: f64) -> BevBox {
    let p = bbox["position"].as_array().unwrap();
    let (x, y, w, h) = (
        p[0].as_f64().unwrap(),
        p[1].as_f64().unwrap(),
        p[2].as_f64().unwrap(),
        p[3].as_f64().unwrap(),
    );
    let a = -bbox["rotation"].as_f64().unwrap().to_radians();
    let (cu, cv) = (x + w / 2.0, y + h / 2.0);
    let corners: Vec<(f64, f64)> = [(x, y), (x + w, y), (x + w, y + h), (x, y + h)]
        .iter()
        .map(|&(u, v)| {
            let (du, dv) = (u - cu, v - cv);
            let (ru, rv) = (
                cu + a.cos() * du - a.sin() * dv,
                cv + a.sin() * du + a.cos() * dv,
            );
            // SDK metric frame: right, forward.
            let (xm, ym) = ((ru - origin) * res, (origin - rv) * res);
            // radlab radar frame: x forward, y right.
            (ym, xm)
        })
        .collect();
    let cx = corners.iter().map(|c| c.0).sum::<f64>() / 4.0;
    let cy = corners.iter().map(|c| c.1).sum::<f64>() / 4.0;
    let e01 = (corners[1].0 - corners[0].0, corners[1].1 - corners[0].1);
    let e12 = (corners[2].0 - corners[1].0, corners[2].1 - corners[1].1);
    let (l01, l12) = (e01.0.hypot(e01.1), e12.0.hypot(e12.1));
    let (long, l, w) = if l12 >= l01 {
        (e12, l12, l01)
    } else {
        (e01, l01, l12)
    };
    BevBox {
        x: cx,
        y: cy,
        l,
        w,
        yaw: long.1.atan2(long.0),
    }
}

fn python_available() -> bool {
    std::env::var("RADLAB_TEST_PYTHON").is_ok()
}

fn run_python(script: &str, args: &[&str]) -> String {
    let out = std::process::Command::new(common::python())
        .arg("-c")
        .arg(script)
        .args(args)
        .output()
        .expect("run python");
    assert!(
        out.status.success(),
        "python failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

#[test]
fn every_format_reads_back_as_its_convention_says() {
    let env = Env::new();
    let (seq_dir, sid) = env.ingest_sim();
    let v = env.import_truth(&seq_dir, sid);
    let out = env.path().join("out");
    std::fs::create_dir_all(&out).unwrap();
    let vs = v.to_string();
    let export = |format: &str, name: &str, extra: &[&str]| -> std::path::PathBuf {
        let p = out.join(name);
        let ps = p.to_str().unwrap().to_string();
        let mut args: Vec<&str> = vec!["export", &vs, "--format", format, "--out", &ps];
        args.extend_from_slice(extra);
        let r = env.run_json(&args);
        assert_eq!(r["path"].as_str().unwrap(), ps);
        p
    };

    // radlab-json round trip.
    let doc_path = export("radlab-json", "a.json", &[]);
    let doc = read_json(&doc_path);
    let truth = truth_boxes(&doc);
    assert!(truth.len() > 20, "the drive has boxes: {}", truth.len());
    let scans = doc["scans"].as_array().unwrap().len();
    let imported = env.run_json(&[
        "import-labels",
        &sid.to_string(),
        "--file",
        doc_path.to_str().unwrap(),
        "--kind",
        "radar",
    ])["label_version_id"]
        .as_i64()
        .unwrap();
    let p2 = out.join("b.json");
    env.run_json(&[
        "export",
        &imported.to_string(),
        "--out",
        p2.to_str().unwrap(),
    ]);
    let mut doc2 = read_json(&p2);
    assert_eq!(doc2["label_version_id"], json!(imported));
    doc2["label_version_id"] = doc["label_version_id"].clone();
    assert_eq!(doc2, doc, "radlab-json -> import -> export");

    // ndjson: the document's scans, one per line.
    let nd = std::fs::read_to_string(export("ndjson", "a.ndjson", &[])).unwrap();
    let lines: Vec<Value> = nd
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(
        lines.as_slice(),
        doc["scans"].as_array().unwrap().as_slice()
    );

    let folder = doc["sequence"].as_str().unwrap().to_string();

    // boreas: pyboreas' line format; the radar box's length axis through
    // Cz_passive(rotation_z) is (cos r, -sin r).
    let bdir = export("boreas", "boreas", &[])
        .join(&folder)
        .join("labels_detection_radar");
    let mut n_lines = 0;
    for s in doc["scans"].as_array().unwrap() {
        let ts = s["timestamp_us"].as_i64().unwrap();
        let text = std::fs::read_to_string(bdir.join(format!("{ts}.txt"))).unwrap();
        let boxes = s["boxes"].as_array().unwrap();
        let rows: Vec<Vec<&str>> = text.lines().map(|l| l.split(' ').collect()).collect();
        assert_eq!(rows.len(), boxes.len(), "scan {ts}");
        for (r, b) in rows.iter().zip(boxes) {
            assert!(r.len() == 10 || r.len() == 11, "{r:?}");
            assert_eq!(r[1], b["class"].as_str().unwrap());
            let num = |k: usize| r[k].parse::<f64>().unwrap();
            assert!((num(2) - f(b, "l")).abs() < 1e-9 && (num(3) - f(b, "w")).abs() < 1e-9);
            assert!((num(5) - f(b, "x")).abs() < 1e-9 && (num(6) - f(b, "y")).abs() < 1e-9);
            let rot = num(8);
            let yaw = f(b, "yaw");
            assert!((rot.cos() - yaw.cos()).abs() < 1e-9 && (-rot.sin() - yaw.sin()).abs() < 1e-9);
            n_lines += 1;
        }
    }
    assert_eq!(n_lines, truth.len());

    // radiate: the SDK's reader gives the boxes back.
    let rdir = export("radiate", "radiate", &[]).join(&folder);
    let anns = read_json(&rdir.join("annotations/annotations.json"));
    let frames = read_json(&rdir.join("radlab_frames.json"));
    assert_eq!(frames.as_object().unwrap().len(), scans);
    let mut by_key: BTreeMap<(i64, String), Value> = BTreeMap::new();
    for (ts, b) in &truth {
        by_key.insert(
            (*ts, b["track_id"].as_str().unwrap().to_string()),
            b.clone(),
        );
    }
    let mut matched = 0;
    let mut worst = 1.0f64;
    for o in anns.as_array().unwrap() {
        assert!(o["id"].is_u64() && o["class_name"].is_string());
        let bboxes = o["bboxes"].as_array().unwrap();
        assert_eq!(bboxes.len(), scans, "one entry per frame");
        for (i, bb) in bboxes.iter().enumerate() {
            if bb.as_object().unwrap().is_empty() {
                continue;
            }
            let ts = frames[(i + 1).to_string()].as_i64().unwrap();
            let t = &by_key[&(ts, o["track_id"].as_str().unwrap().to_string())];
            let got = radiate_reader(bb, 0.173611, 576.0);
            let iou = bev_iou(&got, &bev(t));
            worst = worst.min(iou);
            matched += 1;
        }
    }
    assert_eq!(matched, truth.len());
    eprintln!("RADIATE read back by the SDK's convention: {matched} boxes, worst IoU {worst:.6}");
    assert!(worst >= 0.999, "worst RADIATE IoU {worst}");
    let png = std::fs::read(rdir.join("Navtech_Cartesian/000001.png")).unwrap();
    let img = image::load_from_memory(&png).unwrap();
    assert_eq!((img.width(), img.height()), (1152, 1152));

    // kitti: one line per box, radar-frame centre and yaw.
    let kdir = export("kitti", "kitti", &[]).join(&folder);
    for (k, s) in doc["scans"].as_array().unwrap().iter().enumerate() {
        let text = std::fs::read_to_string(kdir.join(format!("label_2/{:06}.txt", k + 1))).unwrap();
        let boxes = s["boxes"].as_array().unwrap();
        assert_eq!(text.lines().count(), boxes.len());
        for (l, b) in text.lines().zip(boxes) {
            let r: Vec<&str> = l.split(' ').collect();
            assert_eq!(r[0], b["class"].as_str().unwrap());
            let num = |k: usize| r[k].parse::<f64>().unwrap();
            assert!((num(11) - f(b, "x")).abs() < 1e-9 && (num(12) - f(b, "y")).abs() < 1e-9);
            assert!((num(14) - f(b, "yaw")).abs() < 1e-9);
            assert!(
                num(4) <= num(6) && num(5) <= num(7),
                "left <= right, top <= bottom"
            );
        }
        assert!(kdir.join(format!("image_2/{:06}.png", k + 1)).is_file());
    }

    // coco: counts; pycocotools when the test Python is there.
    let cdir = export("coco", "coco", &[]).join(&folder);
    let coco = read_json(&cdir.join("annotations.json"));
    assert_eq!(coco["images"].as_array().unwrap().len(), scans);
    assert_eq!(coco["annotations"].as_array().unwrap().len(), truth.len());
    for a in coco["annotations"].as_array().unwrap() {
        let bb = a["bbox"].as_array().unwrap();
        let r = a["rbox"].as_array().unwrap();
        // The axis-aligned box holds the rotated box's centre.
        let (cu, cv) = (r[0].as_f64().unwrap(), r[1].as_f64().unwrap());
        let (x, y, w, h) = (
            bb[0].as_f64().unwrap(),
            bb[1].as_f64().unwrap(),
            bb[2].as_f64().unwrap(),
            bb[3].as_f64().unwrap(),
        );
        assert!((x + w / 2.0 - cu).abs() < 1e-6 && (y + h / 2.0 - cv).abs() < 1e-6);
    }
    if python_available() {
        let script = "import sys\nfrom pycocotools.coco import COCO\nc = COCO(sys.argv[1])\nprint(len(c.getImgIds()), len(c.getAnnIds()), len(c.getCatIds()), sum(1 for a in c.loadAnns(c.getAnnIds()) if c.annToMask(a).sum() > 0))";
        let got = run_python(script, &[cdir.join("annotations.json").to_str().unwrap()]);
        // pycocotools prints its progress first: the counts are the last line.
        let n: Vec<usize> = got
            .lines()
            .last()
            .unwrap()
            .split_whitespace()
            .map(|x| x.parse().unwrap())
            .collect();
        assert_eq!(n[0], scans);
        assert_eq!(n[1], truth.len());
        assert_eq!(n[2], 4);
        // Every box inside the image rasterises to pixels.
        assert!(n[3] * 10 >= truth.len() * 9, "{n:?}");
    } else {
        common::paths::skipped("RADLAB_TEST_PYTHON unset: the pycocotools check did not run");
    }

    // Errors: an unknown format and frames out of range name the option.
    let bad = env.run(&[
        "export",
        &v.to_string(),
        "--format",
        "tfrecord",
        "--out",
        out.join("x").to_str().unwrap(),
    ]);
    assert!(!bad.status.success());
    assert!(common::stderr_of(&bad).contains("tfrecord"));
    let bad = env.run(&[
        "export",
        &v.to_string(),
        "--format",
        "radiate",
        "--frames",
        "0",
        "--out",
        out.join("y").to_str().unwrap(),
    ]);
    assert!(
        common::stderr_of(&bad).contains("frames"),
        "{}",
        common::stderr_of(&bad)
    );
    assert!(
        !out.join("y").exists() && !out.join("y.partial").exists(),
        "nothing half-written"
    );
}

/// Mean absolute difference of two grey images.
fn mad(a: &image::GrayImage, b: &image::GrayImage) -> f64 {
    a.pixels()
        .zip(b.pixels())
        .map(|(p, q)| (p.0[0] as f64 - q.0[0] as f64).abs())
        .sum::<f64>()
        / (a.width() * a.height()) as f64
}

#[test]
fn the_three_image_conditions_differ_where_they_should() {
    let env = Env::new();
    let (_, sid) = env.ingest_sim();
    // The stored Doppler ego velocity for image=estimated.
    let ego = env.run(&["ego-velocity", &sid.to_string()]);
    assert!(ego.status.success(), "{}", common::stderr_of(&ego));
    let seq_dir = env.path().join("drive");
    let v = env.import_truth(&seq_dir, sid);
    let load = |cond: &str| -> Vec<image::GrayImage> {
        let p = env.path().join(format!("img-{cond}"));
        env.run_json(&[
            "export",
            &v.to_string(),
            "--format",
            "kitti",
            "--image",
            cond,
            "--frames",
            "2",
            "--width-px",
            "400",
            "--resolution-m",
            "0.25",
            "--out",
            p.to_str().unwrap(),
        ]);
        let seq = std::fs::read_dir(&p)
            .unwrap()
            .next()
            .unwrap()
            .unwrap()
            .path();
        let info = read_json(&seq.join("radlab_image.json"));
        assert_eq!(info["image_condition"], json!(cond));
        // Multi-frame samples name the previous frame and its pose.
        let samples = std::fs::read_to_string(seq.join("radlab_samples.ndjson")).unwrap();
        let second: Value = serde_json::from_str(samples.lines().nth(1).unwrap()).unwrap();
        assert_eq!(second["previous"][0]["frame"], json!(1));
        assert_eq!(
            second["previous"][0]["T_current_previous"]
                .as_array()
                .unwrap()
                .len(),
            16
        );
        let mut out = Vec::new();
        for k in 1..=4 {
            let png = std::fs::read(seq.join(format!("image_2/{k:06}.png"))).unwrap();
            out.push(image::load_from_memory(&png).unwrap().to_luma8());
        }
        out
    };
    let raw = load("raw");
    let gt = load("groundtruth");
    let est = load("estimated");
    let d_raw_gt: f64 = raw.iter().zip(&gt).map(|(a, b)| mad(a, b)).sum::<f64>() / 4.0;
    let d_est_gt: f64 = est.iter().zip(&gt).map(|(a, b)| mad(a, b)).sum::<f64>() / 4.0;
    eprintln!(
        "mean abs difference: raw vs groundtruth {d_raw_gt:.3}, estimated vs groundtruth {d_est_gt:.3}"
    );
    assert!(
        d_raw_gt > 0.05,
        "undistortion changed the images of a moving drive: {d_raw_gt}"
    );
    assert!(
        d_est_gt < d_raw_gt,
        "the estimated ego velocity undistorts like the true one"
    );
}

async fn get(c: &reqwest::Client, url: &str) -> (u16, Value) {
    let r = c.get(url).send().await.unwrap();
    let s = r.status().as_u16();
    (s, r.json().await.unwrap_or(Value::Null))
}

async fn post_dataset(c: &reqwest::Client, server: &Server, body: &Value) -> reqwest::Response {
    c.post(server.api("/datasets"))
        .json(body)
        .send()
        .await
        .unwrap()
}

async fn wait_ready(c: &reqwest::Client, server: &Server, id: i64) -> Value {
    let t0 = Instant::now();
    loop {
        let (_, d) = get(c, &server.api(&format!("/datasets/{id}"))).await;
        if matches!(d["status"].as_str(), Some("ready" | "failed")) {
            return d;
        }
        assert!(t0.elapsed() < Duration::from_secs(300), "dataset {id}: {d}");
        tokio::time::sleep(Duration::from_millis(200)).await;
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn datasets_build_list_samples_and_export_reproducibly() {
    let env = Env::new();
    // Two drives of one route and one of another.
    let mut seqs = Vec::new();
    for name in ["drive-a", "drive-b", "drive-c"] {
        let dir = common::sim_copy(env.path(), name);
        let r = env.run_json(&["ingest", dir.to_str().unwrap(), "--name", name]);
        let sid = r["sequence_id"].as_i64().unwrap();
        let v = env.import_truth(&dir, sid);
        let route = if name == "drive-c" {
            "highway"
        } else {
            "urban"
        };
        // The simulator's radlab_meta.json gave the route at ingest.
        let r = env.run_json(&["sequence", "set", name, "--weather", "clear"]);
        assert_eq!(r["route"], json!("sim-mixed"), "{r}");
        env.run_json(&["sequence", "set", name, "--route", route]);
        seqs.push((sid, v));
    }
    // A malformed radlab_meta.json fails the ingest, naming file and field.
    let bad = common::sim_copy(env.path(), "drive-bad");
    std::fs::write(bad.join("radlab_meta.json"), r#"{"route": 5}"#).unwrap();
    let out = env.run(&["ingest", bad.to_str().unwrap()]);
    assert!(!out.status.success());
    let err = common::stderr_of(&out);
    assert!(
        err.contains("radlab_meta.json") && err.contains("route"),
        "{err}"
    );
    let server = env.serve(&[]);
    let admin = server.client();
    let viewer = client_with_token(&env.add_user("trainer", "viewer"));
    let items: Vec<Value> = seqs
        .iter()
        .map(|(s, v)| json!({"sequence_id": s, "label_version_id": v}))
        .collect();
    let body = json!({
        "name": "ds-1", "items": items,
        "split": {"train": [seqs[0].0, seqs[2].0], "val": [], "test": [seqs[1].0]},
        "options": {"frames": 2}
    });
    // A viewer may not create one.
    let r = post_dataset(&viewer, &server, &body).await;
    assert_eq!(r.status().as_u16(), 403);
    // Bad requests name the field, and store nothing.
    for (bad, field) in [
        (
            json!({"name": "x", "items": items, "split_paper": false}),
            "split",
        ),
        (
            json!({"name": "x", "items": items, "split": {"train": [seqs[0].0, seqs[1].0], "test": [seqs[1].0]}}),
            "split.test[0]",
        ),
        (
            json!({"name": "x", "items": [{"sequence_id": seqs[0].0, "label_version_id": seqs[1].1}], "split": {"train": [seqs[0].0]}}),
            "items[0].label_version_id",
        ),
        (
            json!({"name": "x", "items": items, "split": {"train": [seqs[0].0]}}),
            "items[1].sequence_id",
        ),
        (
            json!({"name": "x", "items": items, "split_paper": true, "options": {"frames": 99}}),
            "options.frames",
        ),
    ] {
        let r = post_dataset(&admin, &server, &bad).await;
        let s = r.status().as_u16();
        let e: Value = r.json().await.unwrap();
        assert_eq!(s, 422, "{bad}: {e}");
        assert!(
            e["error"]["message"].as_str().unwrap().contains(field),
            "{field}: {e}"
        );
    }
    let (_, list) = get(&admin, &server.api("/datasets")).await;
    assert_eq!(
        list["total"],
        json!(0),
        "nothing stored by the bad requests"
    );

    let r = post_dataset(&admin, &server, &body).await;
    assert_eq!(r.status().as_u16(), 202);
    let acc: Value = r.json().await.unwrap();
    let id = acc["dataset_id"].as_i64().unwrap();
    assert_eq!(acc["job"]["kind"], json!("dataset-build"));
    let d = wait_ready(&admin, &server, id).await;
    assert_eq!(d["status"], json!("ready"), "{d}");
    let per_seq = read_json(&env.path().join("drive-a/groundtruth/radar_boxes.json"))["scans"]
        .as_array()
        .unwrap()
        .len() as i64;
    assert_eq!(d["samples"]["train"], json!(2 * per_seq));
    assert_eq!(d["samples"]["test"], json!(per_seq));
    let m = &d["manifest"];
    assert_eq!(m["items"].as_array().unwrap().len(), 3);
    assert!(m["items"][0]["files"].as_array().unwrap().len() > 5);
    assert_eq!(
        m["items"][0]["label_version"]["radlab_json_blake3"]
            .as_str()
            .unwrap()
            .len(),
        64
    );

    // A read-only token of an admin reads samples but cannot write.
    let ro = env.run_json(&["token", "create", "--user", "admin", "--read-only"])["token"]
        .as_str()
        .unwrap()
        .to_string();
    let ro = client_with_token(&ro);
    let r = post_dataset(&ro, &server, &body).await;
    assert_eq!(r.status().as_u16(), 403);
    let (s, page) = get(
        &ro,
        &server.api(&format!("/datasets/{id}/samples?split=test&limit=3")),
    )
    .await;
    assert_eq!(s, 200, "{page}");
    assert_eq!(page["total"], json!(per_seq));
    let items = page["items"].as_array().unwrap();
    assert_eq!(items.len(), 3);
    assert!(
        items
            .iter()
            .all(|s| s["split"] == json!("test") && s["route"] == json!("urban"))
    );
    let with_boxes = items
        .iter()
        .find(|s| s["num_boxes"].as_i64().unwrap() > 0)
        .unwrap();
    assert_eq!(
        with_boxes["boxes"].as_array().unwrap().len() as i64,
        with_boxes["num_boxes"].as_i64().unwrap()
    );
    assert_eq!(items[1]["previous"].as_array().unwrap().len(), 1);
    assert_eq!(items[1]["previous"][0]["ordinal"], items[0]["ordinal"]);
    let img = ro
        .get(format!(
            "{}{}",
            server.url,
            items[0]["image_url"].as_str().unwrap()
        ))
        .send()
        .await
        .unwrap();
    assert_eq!(img.status().as_u16(), 200);
    let (_, hw) = get(
        &ro,
        &server.api(&format!("/datasets/{id}/samples?route=highway")),
    )
    .await;
    assert_eq!(hw["total"], json!(per_seq));
    let (s, _) = get(
        &ro,
        &server.api(&format!("/datasets/{id}/samples?split=bogus")),
    )
    .await;
    assert_eq!(s, 400);

    // The export: a tar with Content-Length, an ETag and ranges.
    let url = server.api(&format!("/datasets/{id}/export?format=radiate"));
    let r = ro.get(&url).send().await.unwrap();
    assert_eq!(r.status().as_u16(), 200);
    let etag = r.headers()["etag"].to_str().unwrap().to_string();
    let full = r.bytes().await.unwrap().to_vec();
    assert!(full.len() > 10_000);
    let r = ro
        .get(&url)
        .header("range", "bytes=1000-1999")
        .header("if-range", &etag)
        .send()
        .await
        .unwrap();
    assert_eq!(r.status().as_u16(), 206);
    assert_eq!(r.bytes().await.unwrap().as_ref(), &full[1000..2000]);
    let r = ro
        .get(&url)
        .header("if-none-match", &etag)
        .send()
        .await
        .unwrap();
    assert_eq!(r.status().as_u16(), 304);
    // The tar opens with Python's tarfile and holds the layout.
    let tar_path = env.path().join("ds.tar");
    std::fs::write(&tar_path, &full).unwrap();
    let names = run_python(
        "import sys, tarfile\nt = tarfile.open(sys.argv[1])\nprint('\\n'.join(sorted(t.getnames())))",
        &[tar_path.to_str().unwrap()],
    );
    for want in [
        "manifest.json",
        "splits/train.txt",
        "train/drive-a/annotations/annotations.json",
        "test/drive-b/Navtech_Cartesian/000001.png",
        "train/drive-c/radlab_frames.json",
    ] {
        assert!(
            names.lines().any(|l| l == want),
            "{want} missing from {names}"
        );
    }

    // The same inputs again: byte-identical manifest and export.
    let mut body2 = body.clone();
    body2["name"] = json!("ds-2");
    let r = post_dataset(&admin, &server, &body2).await;
    let id2 = r.json::<Value>().await.unwrap()["dataset_id"]
        .as_i64()
        .unwrap();
    let d2 = wait_ready(&admin, &server, id2).await;
    assert_eq!(d2["manifest_blake3"], d["manifest_blake3"]);
    let full2 = ro
        .get(server.api(&format!("/datasets/{id2}/export?format=radiate")))
        .send()
        .await
        .unwrap()
        .bytes()
        .await
        .unwrap();
    assert!(
        full2.as_ref() == full.as_slice(),
        "a rebuild gives the same bytes"
    );
    // The name is taken.
    let r = post_dataset(&admin, &server, &body2).await;
    assert_eq!(r.status().as_u16(), 409);

    // The paper's split from the routes: urban has 2 sequences (all train),
    // highway 1 (train).
    let r = admin
        .post(server.api("/datasets"))
        .json(&json!({"name": "paper", "items": items_of(&seqs), "split_paper": true}))
        .send()
        .await
        .unwrap();
    let pid = r.json::<Value>().await.unwrap()["dataset_id"]
        .as_i64()
        .unwrap();
    let p = wait_ready(&admin, &server, pid).await;
    assert_eq!(p["split"]["train"].as_array().unwrap().len(), 3, "{p}");
    drop(server);
}

fn items_of(seqs: &[(i64, i64)]) -> Vec<Value> {
    seqs.iter()
        .map(|(s, v)| json!({"sequence_id": s, "label_version_id": v}))
        .collect()
}

/// Median |lag| (bins) between adjacent rows of opposite chirp: where the
/// static clutter of row i+1 sits relative to row i.
fn median_chirp_lag(scan: &radlab_core::boreas::RadarScan, beta: f64) -> f64 {
    use radlab_core::doppler::{EgoParams, FilteredScan, RowCorrelator};
    let p = EgoParams::published(beta);
    let mut c = RowCorrelator::new(p.preprocess, scan.num_bins, scan.resolution_m).unwrap();
    let mut filtered = FilteredScan::default();
    c.filter_scan(scan, &mut filtered).unwrap();
    let mut lags = Vec::new();
    c.correlate_adjacent(&filtered, &mut lags);
    let mut v: Vec<f64> = lags
        .iter()
        .filter(|l| scan.chirp(l.row) != scan.chirp(l.row + 1))
        .map(|l| f64::from(l.lag_bins.abs()))
        .collect();
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// The undistortion every image export applies (`undistort` with
/// `UndistortOptions::full`, the ego velocity of the condition) puts the
/// static clutter of adjacent up/down-chirp rows on the same range bins;
/// the raw scan does not. On a simulated highway drive (~28 m/s), with the
/// truth's ego velocity.
#[test]
fn undistorted_scans_align_adjacent_chirp_rows() {
    use radlab_core::boreas::{RadarDecodeOptions, decode_radar_png};
    use radlab_core::doppler::{UndistortOptions, undistort};
    let env = Env::new();
    let out = env.path().join("sim");
    let r = env.run_json(&[
        "simulate",
        "--out",
        out.to_str().unwrap(),
        "--scenario",
        "highway",
        "--seconds",
        "1.5",
        "--seed",
        "3",
    ]);
    let dir = std::path::PathBuf::from(r["path"].as_str().unwrap());
    let truth = read_json(&dir.join("groundtruth/radar_boxes.json"));
    let scan0 = &truth["scans"][2];
    let ts = scan0["timestamp_us"].as_i64().unwrap();
    let (vx, vy) = (f(&scan0["ego"], "vx"), f(&scan0["ego"], "vy"));
    assert!(vx.hypot(vy) > 20.0, "a highway drive: {vx}, {vy}");
    let png = std::fs::read(dir.join(format!("radar/{ts}.png"))).unwrap();
    let misc = radlab_core::boreas::calib::parse_misc_calibrations(
        &std::fs::read_to_string(dir.join("calib/misc_calibrations.yaml")).unwrap(),
        "misc_calibrations.yaml",
    )
    .unwrap();
    let beta = misc.radar_doppler_beta_s;
    let opts = RadarDecodeOptions {
        resolution_m: None,
        range_offset_m: misc.radar_offset_m,
    };
    let scan = decode_radar_png(&png, "scan", &opts).unwrap();
    let und = undistort(&scan, vx, vy, &UndistortOptions::full(beta)).unwrap();
    let (raw_lag, und_lag) = (median_chirp_lag(&scan, beta), median_chirp_lag(&und, beta));
    eprintln!(
        "median |lag| of adjacent up/down rows: raw {raw_lag} bins, undistorted {und_lag} bins"
    );
    assert!(
        raw_lag >= 5.0,
        "raw rows are shifted by the Doppler effect: {raw_lag}"
    );
    assert!(und_lag <= 1.0, "undistorted rows align: {und_lag}");
}
