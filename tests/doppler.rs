//! The Doppler stages end to end over the real binary and HTTP: ego
//! velocities (CLI, API, undistorted images), the per-vehicle `doppler`
//! job, and radar tracking with the three birth priors, on a simulated
//! drive whose ground truth (`groundtruth/radar_boxes.json`) gives the true
//! ego velocity and box velocities of every scan.

use crate::common;

use std::collections::HashMap;

use common::{Env, stderr_of, stdout_json};
use radlab_core::boreas::{RadarDecodeOptions, decode_radar_png};
use radlab_core::labels::LabelDocument;
use serde_json::{Value, json};

fn median(mut v: Vec<f64>) -> f64 {
    assert!(!v.is_empty());
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn truth(seq: &std::path::Path) -> LabelDocument {
    let p = seq.join("groundtruth/radar_boxes.json");
    LabelDocument::from_json_slice(&std::fs::read(&p).unwrap(), "radar_boxes.json").unwrap()
}

async fn get(client: &reqwest::Client, url: &str) -> (u16, reqwest::header::HeaderMap, Vec<u8>) {
    let r = client.get(url).send().await.unwrap();
    let status = r.status().as_u16();
    let headers = r.headers().clone();
    (status, headers, r.bytes().await.unwrap().to_vec())
}

/// The `x-radlab-ego-velocity: vx,vy` header of an undistorted image.
fn ego_header(h: &reqwest::header::HeaderMap) -> Vec<f64> {
    h["x-radlab-ego-velocity"]
        .to_str()
        .unwrap()
        .split(',')
        .map(|x| x.parse().unwrap())
        .collect()
}

fn json_of(bytes: &[u8]) -> Value {
    serde_json::from_slice(bytes).unwrap_or(Value::Null)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn ego_velocity_cli_api_and_undistorted_images() {
    let env = Env::new();
    let (seq, sid) = env.ingest_sim();
    let truth = truth(&seq);
    let ego_truth: HashMap<i64, (f64, f64)> = truth
        .scans
        .iter()
        .map(|s| (s.timestamp_us, s.ego.map(|e| (e.vx, e.vy)).unwrap()))
        .collect();

    let server = env.serve(&[]);
    let client = server.client();
    let scans = json_of(
        &get(
            &client,
            &server.api(&format!("/sequences/{sid}/radar-scans?limit=1000")),
        )
        .await
        .2,
    );
    let n_scans = scans["total"].as_i64().unwrap();
    let scan0 = scans["items"][0]["id"].as_i64().unwrap();
    let t0 = scans["items"][0]["timestamp_us"].as_i64().unwrap();

    // Before the estimate exists: an empty list, and a 409 that says what to run.
    let (status, _, body) = get(
        &client,
        &server.api(&format!("/sequences/{sid}/ego-velocities")),
    )
    .await;
    assert_eq!(status, 200);
    assert_eq!(json_of(&body)["total"], 0);
    let (status, _, body) = get(
        &client,
        &server.api(&format!(
            "/radar-scans/{scan0}/cartesian.png?undistort=estimated"
        )),
    )
    .await;
    assert_eq!(status, 409, "{}", String::from_utf8_lossy(&body));
    let e = json_of(&body);
    assert_eq!(e["error"]["code"], "ego_not_estimated");
    assert!(
        e["error"]["message"]
            .as_str()
            .unwrap()
            .contains("ego-doppler"),
        "{e}"
    );
    let (status, _, body) = get(
        &client,
        &server.api(&format!(
            "/radar-scans/{scan0}/cartesian.png?undistort=sideways"
        )),
    )
    .await;
    assert_eq!(status, 400);
    assert!(
        json_of(&body)["error"]["message"]
            .as_str()
            .unwrap()
            .contains("undistort")
    );

    // The command line computes and stores them, one JSON line per scan.
    let out = env.run(&["ego-velocity", &sid.to_string()]);
    assert!(out.status.success(), "{}", stderr_of(&out));
    let lines: Vec<Value> = String::from_utf8_lossy(&out.stdout)
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(lines.len() as i64, n_scans);
    let mut errs = Vec::new();
    for l in &lines {
        let (gx, gy) = ego_truth[&l["timestamp_us"].as_i64().unwrap()];
        let (vx, vy) = (l["vx"].as_f64().unwrap(), l["vy"].as_f64().unwrap());
        assert!(l["inliers"].as_i64().unwrap() >= 10, "{l}");
        errs.push((vx - gx).hypot(vy - gy));
    }
    let med = median(errs.clone());
    eprintln!(
        "ego velocity error over {} scans: median {med:.3} m/s, all {errs:.2?}",
        errs.len()
    );
    // One lag bin of one pair is ~0.44 m/s at beta 0.049 s; the scan-level
    // fit over ~400 pairs is well inside it.
    assert!(med < 0.5, "median ego error {med} m/s");

    // The API serves the same rows; a second CLI call reuses them.
    let (_, _, body) = get(
        &client,
        &server.api(&format!("/sequences/{sid}/ego-velocities?limit=1000")),
    )
    .await;
    let api = json_of(&body);
    assert_eq!(api["total"].as_i64(), Some(n_scans));
    assert_eq!(api["items"][0]["vx"], lines[0]["vx"]);
    assert_eq!(api["items"][0]["method"], "averaged-pairs");
    let again = env.run(&["ego-velocity", &sid.to_string()]);
    assert_eq!(again.stdout, out.stdout);
    assert!(!stderr_of(&again).contains("estimated the ego velocity"));

    // Undistorted images: estimated and ground truth differ from the raw
    // one, and the ground-truth velocity is the GNSS-INS radar velocity.
    let (_, _, raw) = get(
        &client,
        &server.api(&format!("/radar-scans/{scan0}/cartesian.png")),
    )
    .await;
    let (status, h, est) = get(
        &client,
        &server.api(&format!(
            "/radar-scans/{scan0}/cartesian.png?undistort=estimated"
        )),
    )
    .await;
    assert_eq!(status, 200);
    assert_ne!(est, raw);
    let v = ego_header(&h);
    assert!((v[0] - lines[0]["vx"].as_f64().unwrap()).abs() < 1e-3);
    let (status, h, gt) = get(
        &client,
        &server.api(&format!(
            "/radar-scans/{scan0}/cartesian.png?undistort=groundtruth"
        )),
    )
    .await;
    assert_eq!(status, 200);
    assert_ne!(gt, raw);
    let v = ego_header(&h);
    let (gx, gy) = ego_truth[&t0];
    assert!(
        (v[0] - gx).abs() < 0.05 && (v[1] - gy).abs() < 0.05,
        "{v:?} vs ({gx}, {gy})"
    );
    // The polar form is a valid RAS6 PNG of the same geometry.
    let (status, _, polar) = get(
        &client,
        &server.api(&format!(
            "/radar-scans/{scan0}/polar.png?undistort=groundtruth"
        )),
    )
    .await;
    assert_eq!(status, 200);
    let (_, _, polar_raw) = get(
        &client,
        &server.api(&format!("/radar-scans/{scan0}/polar.png")),
    )
    .await;
    let a = decode_radar_png(&polar, "undistorted", &RadarDecodeOptions::default()).unwrap();
    let b = decode_radar_png(&polar_raw, "raw", &RadarDecodeOptions::default()).unwrap();
    assert_eq!(
        (a.num_azimuths(), a.num_bins),
        (b.num_azimuths(), b.num_bins)
    );
    assert_eq!(a.timestamps_us, b.timestamps_us);
    assert_ne!(polar, polar_raw);
}

/// Per-vehicle Doppler over the simulator's truth radar boxes imported as a
/// radar version, through `radlab doppler VERSION --wait`.
#[test]
fn doppler_job_on_truth_boxes() {
    let env = Env::new();
    let (seq, sid) = env.ingest_sim();
    let truth_v = env.import_truth(&seq, sid);

    // A lidar-frame version is refused, naming it; no version is written.
    let lidar_v = 1.to_string(); // labels_detection/ at ingest
    let before = env.db_counts();
    let out = env.run(&["doppler", &lidar_v, "--wait"]);
    assert!(!out.status.success());
    let err = stderr_of(&out);
    assert!(
        err.contains("label version 1") && err.contains("lidar frame"),
        "{err}"
    );
    let after = env.db_counts();
    assert_eq!(before["label_versions"], after["label_versions"]);
    assert_eq!(before["label_boxes"], after["label_boxes"]);

    let out = env.run(&["doppler", &truth_v.to_string(), "--wait"]);
    assert!(out.status.success(), "{}", stderr_of(&out));
    let res = stdout_json(&out);
    let v = res["label_version_id"].as_i64().unwrap();
    let export = env.path().join("doppler.json");
    let out = env.run(&["export", &v.to_string(), "--out", export.to_str().unwrap()]);
    assert!(out.status.success(), "{}", stderr_of(&out));
    let doc =
        LabelDocument::from_json_slice(&std::fs::read(&export).unwrap(), "doppler.json").unwrap();
    let truth = truth(&seq);
    assert_eq!(doc.scans.len(), truth.scans.len());
    let (mut n, mut est, mut within) = (0usize, 0usize, 0usize);
    let mut errs = Vec::new();
    for (s, t) in doc.scans.iter().zip(&truth.scans) {
        assert_eq!(s.timestamp_us, t.timestamp_us);
        assert!(s.ego.is_some(), "every scan records the ego velocity used");
        assert_eq!(s.boxes.len(), t.boxes.len());
        for (b, tb) in s.boxes.iter().zip(&t.boxes) {
            n += 1;
            let d = b.doppler.as_ref().expect("every box carries doppler");
            assert!(d.pairs_used <= d.pairs_total);
            if let Some(vl) = d.v_long {
                est += 1;
                let true_long = tb.vx.unwrap() * tb.yaw.cos() + tb.vy.unwrap() * tb.yaw.sin();
                errs.push((vl - true_long).abs());
                if (vl - true_long).abs() <= 2.0 {
                    within += 1;
                }
            }
        }
    }
    eprintln!(
        "doppler job on {n} truth boxes: {est} estimated ({:.1} %), {within} within 2 m/s ({:.1} % of estimated); result {res}",
        100.0 * est as f64 / n as f64,
        100.0 * within as f64 / est.max(1) as f64
    );
    assert_eq!(
        res["result"]["doppler_estimated"].as_u64(),
        Some(est as u64)
    );
    assert!(est > 0, "no box estimated");
    // The paper reports 82.3 % of estimates within 2 m/s; the median error
    // must at least be inside that band.
    assert!(
        median(errs.clone()) <= 2.0,
        "median |v_long error| {errs:?}"
    );
}

/// `radlab track-radar` with the three priors over the truth radar boxes
/// (after `radlab doppler`), each scored against the truth with `radlab eval`.
#[test]
fn track_radar_with_three_priors() {
    let env = Env::new();
    let (seq, sid_n) = env.ingest_sim();
    let sid = sid_n.to_string();
    let truth_file = seq.join("groundtruth/radar_boxes.json");
    let truth_v = env.import_truth(&seq, sid_n).to_string();

    // The Doppler prior before the doppler stage ran: refused with the fix.
    let before = env.db_counts();
    let out = env.run(&[
        "track-radar",
        &sid,
        "--boxes",
        &truth_v,
        "--prior",
        "doppler",
        "--wait",
    ]);
    assert!(!out.status.success());
    assert!(
        stderr_of(&out).contains(&format!("radlab doppler {truth_v}")),
        "{}",
        stderr_of(&out)
    );
    let out = env.run(&[
        "track-radar",
        &sid,
        "--boxes",
        &truth_v,
        "--prior",
        "sideways",
    ]);
    assert!(!out.status.success());
    assert!(
        stderr_of(&out).contains("params.prior"),
        "{}",
        stderr_of(&out)
    );
    let after = env.db_counts();
    assert_eq!(before["label_versions"], after["label_versions"]);

    let out = env.run(&["doppler", &truth_v, "--wait"]);
    assert!(out.status.success(), "{}", stderr_of(&out));
    let dop_v = stdout_json(&out)["label_version_id"]
        .as_i64()
        .unwrap()
        .to_string();
    let mut mota = HashMap::new();
    for prior in ["zero", "doppler", "groundtruth"] {
        let out = env.run(&[
            "track-radar",
            &sid,
            "--boxes",
            &dop_v,
            "--prior",
            prior,
            "--wait",
        ]);
        assert!(out.status.success(), "{prior}: {}", stderr_of(&out));
        let res = stdout_json(&out);
        assert_eq!(res["result"]["prior"], prior);
        let v = res["label_version_id"].as_i64().unwrap();
        let file = env.path().join(format!("tracks-{prior}.json"));
        let out = env.run(&["export", &v.to_string(), "--out", file.to_str().unwrap()]);
        assert!(out.status.success(), "{}", stderr_of(&out));
        let doc = LabelDocument::from_json_slice(&std::fs::read(&file).unwrap(), "tracks").unwrap();
        assert_eq!(doc.kind.as_deref(), Some("radar-tracks"));
        assert!(
            doc.scans
                .iter()
                .flat_map(|s| &s.boxes)
                .all(|b| b.track_id.is_some())
        );
        let out = env.run(&[
            "eval",
            "--reference",
            truth_file.to_str().unwrap(),
            "--predictions",
            file.to_str().unwrap(),
            "--kind",
            "tracking",
        ]);
        assert!(out.status.success(), "{}", stderr_of(&out));
        let m = stdout_json(&out);
        eprintln!(
            "prior {prior}: tracks {} {}",
            res["result"]["tracks"], m["tracking"]
        );
        mota.insert(
            prior,
            (
                m["tracking"]["MOTA"].as_f64().unwrap(),
                m["tracking"]["MAE_V"].as_f64().unwrap(),
            ),
        );
    }
    // Truth boxes in, so detection is perfect and association is what is
    // left. This 2 s mixed drive is slow (the highway figures of Table III
    // are the core harness's): every prior tracks it, and the prior's value
    // shows in the velocity error of young tracks, ground truth < Doppler < zero.
    for (p, (m, _)) in &mota {
        assert!(*m >= 0.9, "{p}: {mota:?}");
    }
    assert!(mota["groundtruth"].0 >= 0.95, "{mota:?}");
    assert!(mota["groundtruth"].1 < mota["doppler"].1, "{mota:?}");
    assert!(mota["doppler"].1 < mota["zero"].1, "{mota:?}");
}

/// The doppler stage on a sequence without stored ego velocities estimates
/// them in its own pass over the scans (each scan decoded once); the
/// result is the same as an `ego-velocity` job first and the stage after
/// it: the same ego velocity on every scan and the same `doppler` on every
/// box, and the same stored ego rows.
#[test]
fn one_pass_doppler_equals_ego_job_then_doppler() {
    let mut docs = Vec::new();
    for ego_first in [false, true] {
        let env = Env::new();
        let (seq, sid) = env.ingest_sim();
        let truth_v = env.import_truth(&seq, sid);
        if ego_first {
            let out = env.run(&["ego-velocity", &sid.to_string()]);
            assert!(out.status.success(), "{}", stderr_of(&out));
        }
        let out = env.run(&["doppler", &truth_v.to_string(), "--wait"]);
        assert!(out.status.success(), "{}", stderr_of(&out));
        let res = stdout_json(&out);
        assert_eq!(
            res["result"]["ego_estimated_in_pass"],
            json!(!ego_first),
            "{res}"
        );
        let timing = &res["result"]["timing_s"];
        assert!(timing["compute"].as_f64().unwrap() > 0.0, "{res}");
        let v = res["label_version_id"].as_i64().unwrap();
        let export = env.path().join("doppler.json");
        let out = env.run(&["export", &v.to_string(), "--out", export.to_str().unwrap()]);
        assert!(out.status.success(), "{}", stderr_of(&out));
        let doc = LabelDocument::from_json_slice(&std::fs::read(&export).unwrap(), "doppler.json")
            .unwrap();
        let rows = env.scalar(
            "SELECT COUNT(*) FROM radar_ego_velocities WHERE vx_mps IS NOT NULL AND vy_mps IS NOT NULL",
        );
        docs.push((doc, rows));
    }
    let ((a, rows_a), (b, rows_b)) = (&docs[0], &docs[1]);
    assert!(*rows_a > 0);
    assert_eq!(rows_a, rows_b, "accepted stored ego rows");
    assert_eq!(a.scans.len(), b.scans.len());
    let mut estimated = 0;
    for (sa, sb) in a.scans.iter().zip(&b.scans) {
        assert_eq!(sa.timestamp_us, sb.timestamp_us);
        assert_eq!(sa.ego, sb.ego, "scan {}", sa.timestamp_us);
        assert!(sa.ego.is_some());
        assert_eq!(sa.boxes.len(), sb.boxes.len());
        for (ba, bb) in sa.boxes.iter().zip(&sb.boxes) {
            assert_eq!(ba.doppler, bb.doppler, "scan {}", sa.timestamp_us);
            estimated += usize::from(ba.doppler.as_ref().is_some_and(|d| d.v_long.is_some()));
        }
    }
    assert!(estimated > 10, "{estimated} estimates");
}

/// A radar detector view of the simulator (`radar_detections/<view>/`, one
/// radlab-json document per scan) imports as one predictions version with
/// `radlab import-labels --file <folder>`, checked as an API import: a file
/// with an unknown class is refused, naming the file and the box, and
/// nothing is stored.
#[test]
fn a_radar_detector_view_folder_imports_as_one_version() {
    let env = Env::new();
    let (seq, sid) = env.ingest_sim();
    let dir = seq.join("radar_detections/rafd");
    let mut boxes = 0usize;
    let mut files = 0usize;
    for e in std::fs::read_dir(&dir).unwrap() {
        let p = e.unwrap().path();
        let d = LabelDocument::from_json_slice(&std::fs::read(&p).unwrap(), "f").unwrap();
        boxes += d.scans.iter().map(|s| s.boxes.len()).sum::<usize>();
        files += 1;
    }
    assert!(files > 5 && boxes > 0, "{files} files, {boxes} boxes");
    let v = env.run_json(&[
        "import-labels",
        &sid.to_string(),
        "--file",
        dir.to_str().unwrap(),
        "--kind",
        "predictions",
    ]);
    let id = v["label_version_id"].as_i64().unwrap();
    let n = env.scalar(&format!(
        "SELECT COUNT(*) FROM label_boxes WHERE label_version_id = {id}"
    ));
    assert_eq!(n as usize, boxes);
    // One bad file: refused, named, nothing stored.
    let bad_dir = env.path().join("bad_view");
    common::copy_dir(&dir, &bad_dir);
    let mut names: Vec<_> = std::fs::read_dir(&bad_dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    names.sort();
    let victim = names
        .iter()
        .find(|p| {
            let d = LabelDocument::from_json_slice(&std::fs::read(p).unwrap(), "f").unwrap();
            d.scans.iter().any(|s| !s.boxes.is_empty())
        })
        .unwrap()
        .clone();
    let text = std::fs::read_to_string(&victim).unwrap();
    let text = text.replacen("\"class\":\"Car\"", "\"class\":\"Truck\"", 1);
    assert!(text.contains("Truck"), "no Car box in {}", victim.display());
    std::fs::write(&victim, text).unwrap();
    let before = env.db_counts();
    let out = env.run(&[
        "import-labels",
        &sid.to_string(),
        "--file",
        bad_dir.to_str().unwrap(),
        "--kind",
        "predictions",
    ]);
    assert!(!out.status.success());
    let err = stderr_of(&out);
    let fname = victim.file_name().unwrap().to_str().unwrap();
    assert!(err.contains(fname) && err.contains(".class"), "{err}");
    assert_eq!(env.db_counts(), before);
}
