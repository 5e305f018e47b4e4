//! The review queue over the real binary on a fresh database: a version
//! with the moving vehicles' tracks removed and one box shifted is
//! imported; before the queue exists the route answers 409
//! `queue_not_computed` naming the job; the `review-queue` job (HTTP) and
//! `radlab review-queue` (command line) compute and serve the same ranked
//! items; radar-only items sit on the removed vehicles with proposal boxes
//! at their own t*; the shifted box is a `track_jump`; bad queries are 400
//! naming the parameter.

use crate::common;

use std::collections::{BTreeMap, BTreeSet};
use std::time::{Duration, Instant};

use common::{Env, Server, client_with_token};
use serde_json::{Value, json};

async fn get(c: &reqwest::Client, url: &str) -> (u16, Value) {
    let r = c.get(url).send().await.unwrap();
    let s = r.status().as_u16();
    (s, r.json().await.unwrap_or(Value::Null))
}

async fn wait_job(c: &reqwest::Client, server: &Server, id: i64) -> Value {
    let t0 = Instant::now();
    loop {
        let (_, j) = get(c, &server.api(&format!("/jobs/{id}"))).await;
        if matches!(
            j["status"].as_str(),
            Some("succeeded" | "failed" | "cancelled")
        ) {
            return j;
        }
        assert!(t0.elapsed() < Duration::from_secs(300), "job {id}: {j}");
        tokio::time::sleep(Duration::from_millis(200)).await;
    }
}

fn speed(b: &Value) -> f64 {
    b["vx"]
        .as_f64()
        .unwrap_or(0.0)
        .hypot(b["vy"].as_f64().unwrap_or(0.0))
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn review_queue_finds_removed_vehicles_and_a_shifted_box() {
    let env = Env::new();
    let (seq_dir, sid) = env.ingest_sim();
    // The truth at t*, minus every moving vehicle within 50 m, and one box
    // of the longest remaining track shifted sideways by 2 m.
    let mut doc: Value = serde_json::from_slice(
        &std::fs::read(seq_dir.join("groundtruth/radar_boxes.json")).unwrap(),
    )
    .unwrap();
    let mut removed: BTreeSet<String> = BTreeSet::new();
    for s in doc["scans"].as_array().unwrap() {
        for b in s["boxes"].as_array().unwrap() {
            let r = b["x"].as_f64().unwrap().hypot(b["y"].as_f64().unwrap());
            if speed(b) >= 5.0 && r <= 50.0 {
                removed.insert(b["track_id"].as_str().unwrap().to_string());
            }
        }
    }
    assert!(
        !removed.is_empty(),
        "the drive has moving vehicles near the radar"
    );
    let mut removed_boxes: Vec<(i64, f64, f64)> = Vec::new();
    let mut counts: BTreeMap<String, usize> = BTreeMap::new();
    for s in doc["scans"].as_array_mut().unwrap() {
        let ts = s["timestamp_us"].as_i64().unwrap();
        let boxes = s["boxes"].as_array_mut().unwrap();
        boxes.retain(|b| {
            let id = b["track_id"].as_str().unwrap();
            if removed.contains(id) {
                removed_boxes.push((ts, b["x"].as_f64().unwrap(), b["y"].as_f64().unwrap()));
                false
            } else {
                *counts.entry(id.to_string()).or_default() += 1;
                true
            }
        });
    }
    let (longest, n) = counts.iter().max_by_key(|(_, n)| **n).unwrap();
    assert!(*n >= 5, "a track to shift: {counts:?}");
    let scans = doc["scans"].as_array_mut().unwrap();
    let mid = scans.len() / 2;
    let shifted_ts = scans[mid]["timestamp_us"].as_i64().unwrap();
    let b = scans[mid]["boxes"]
        .as_array_mut()
        .unwrap()
        .iter_mut()
        .find(|b| b["track_id"] == longest.as_str())
        .expect("the longest track is in the middle scan");
    b["y"] = json!(b["y"].as_f64().unwrap() + 2.0);
    let file = env.path().join("under_review.json");
    std::fs::write(&file, serde_json::to_vec(&doc).unwrap()).unwrap();
    let v = env.run_json(&[
        "import-labels",
        &sid.to_string(),
        "--file",
        file.to_str().unwrap(),
        "--kind",
        "radar",
    ])["label_version_id"]
        .as_i64()
        .unwrap();

    let server = env.serve_workers(1, &[]);
    let viewer = client_with_token(&env.add_user("view", "viewer"));
    let admin = server.client();
    let url = server.api(&format!("/label-versions/{v}/review-queue"));

    // Not computed yet: 409 naming the job and the command.
    let (s, e) = get(&viewer, &url).await;
    assert_eq!(s, 409, "{e}");
    assert_eq!(e["error"]["code"], "queue_not_computed");
    let msg = e["error"]["message"].as_str().unwrap();
    assert!(
        msg.contains("review-queue") && msg.contains(&format!("radlab review-queue {v}")),
        "{msg}"
    );
    // A viewer cannot start the job.
    let r = viewer
        .post(server.api("/jobs"))
        .json(&json!({"kind": "review-queue", "params": {"version": v}}))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status().as_u16(), 403);
    // Bad params name the field; nothing runs.
    let r = admin
        .post(server.api("/jobs"))
        .json(&json!({"kind": "review-queue", "params": {"version": v, "proposals": {"min_hits": 0}}}))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status().as_u16(), 400);
    let body: Value = r.json().await.unwrap();
    assert_eq!(
        body["error"]["field"], "params.proposals.min_hits",
        "{body}"
    );

    // The job.
    let r = admin
        .post(server.api("/jobs"))
        .json(&json!({"kind": "review-queue", "params": {"version": v}}))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status().as_u16(), 202);
    let job: Value = r.json().await.unwrap();
    let job = wait_job(&admin, &server, job["id"].as_i64().unwrap()).await;
    assert_eq!(job["status"], "succeeded", "{job}");
    println!("review-queue job result: {}", job["result"]);

    let (s, q) = get(&viewer, &format!("{url}?limit=10000")).await;
    assert_eq!(s, 200, "{q}");
    let items = q["items"].as_array().unwrap();
    assert_eq!(q["total"].as_i64().unwrap() as usize, items.len());
    assert_eq!(q["job_id"], job["id"]);
    let scores: Vec<f64> = items.iter().map(|i| i["score"].as_f64().unwrap()).collect();
    assert!(
        scores.windows(2).all(|w| w[0] >= w[1]),
        "ranked: {scores:?}"
    );
    assert!(scores.iter().all(|s| (0.0..=1.0).contains(s)));

    // Radar-only items: on the removed vehicles, proposal boxes at t*.
    let radar_only: Vec<&Value> = items.iter().filter(|i| i["kind"] == "radar_only").collect();
    let mut on_removed = 0;
    for it in &radar_only {
        let b = &it["box"];
        assert_eq!(b["source"], "proposal", "{it}");
        let ts = it["timestamp_us"].as_i64().unwrap();
        let t = b["t_us"].as_i64().unwrap();
        assert!(
            (t - ts).abs() <= 250_000,
            "t* within the scan's sweep: {it}"
        );
        let (x, y) = (it["x"].as_f64().unwrap(), it["y"].as_f64().unwrap());
        if removed_boxes
            .iter()
            .any(|&(rt, rx, ry)| rt == ts && (rx - x).hypot(ry - y) <= 2.5)
        {
            on_removed += 1;
        }
    }
    println!(
        "radar_only items: {} of which {on_removed} on the {} removed vehicle boxes",
        radar_only.len(),
        removed_boxes.len()
    );
    assert!(on_removed >= 1, "{radar_only:#?}");
    // The per-vehicle Doppler speed of the proposed boxes.
    let with_v: Vec<f64> = radar_only
        .iter()
        .filter_map(|it| it["box"]["doppler"]["v_long"].as_f64())
        .collect();
    let speeds: Vec<f64> = radar_only
        .iter()
        .filter(|it| it["box"]["doppler"]["v_long"].is_f64())
        .map(|it| speed(&it["box"]))
        .collect();
    let mut err: Vec<f64> = with_v
        .iter()
        .zip(&speeds)
        .map(|(v, s)| (v.abs() - s).abs())
        .collect();
    err.sort_by(f64::total_cmp);
    println!(
        "Doppler v_long on {} of {} radar_only boxes; median | |v_long| - track speed | {:?} m/s",
        with_v.len(),
        radar_only.len(),
        err.get(err.len() / 2)
    );
    assert!(!with_v.is_empty(), "no proposal has a Doppler speed");
    assert!(err[err.len() / 2] < 4.0, "{err:?}");
    assert!(
        radar_only.iter().all(|it| it["box"]["doppler"].is_object()),
        "every proposal was estimated (or rejected with its pair counts)"
    );
    assert!(
        on_removed * 2 >= radar_only.len(),
        "most proposals are on removed vehicles: {on_removed} of {}",
        radar_only.len()
    );
    // The shifted box.
    let jump = items
        .iter()
        .find(|i| i["kind"] == "track_jump" && i["timestamp_us"] == shifted_ts)
        .unwrap_or_else(|| panic!("no track_jump at the shifted box: {items:#?}"));
    assert!(jump["reason"].as_str().unwrap().contains("m off"), "{jump}");
    assert!(jump["box_id"].is_string());

    // Filter, paging, bad queries.
    let (_, only) = get(&viewer, &format!("{url}?kind=radar_only&limit=2")).await;
    assert_eq!(only["total"].as_i64().unwrap() as usize, radar_only.len());
    assert!(only["items"].as_array().unwrap().len() <= 2);
    assert!(
        only["items"]
            .as_array()
            .unwrap()
            .iter()
            .all(|i| i["kind"] == "radar_only")
    );
    for (q, field) in [
        ("kind=radar-only", "kind"),
        ("limit=0", "limit"),
        ("offset=-1", "offset"),
    ] {
        let (s, e) = get(&viewer, &format!("{url}?{q}")).await;
        assert_eq!(s, 400, "{q}: {e}");
        assert_eq!(e["error"]["field"], field, "{q}: {e}");
    }
    let (s, _) = get(&viewer, &server.api("/label-versions/99999/review-queue")).await;
    assert_eq!(s, 404);

    // The command line serves the stored queue (same items), and
    // recomputes on request to the same ranking.
    for extra in [&[][..], &["--recompute"][..]] {
        let mut args = vec!["review-queue".to_string(), v.to_string()];
        args.extend(extra.iter().map(|s| s.to_string()));
        let args: Vec<&str> = args.iter().map(String::as_str).collect();
        let out = env.run(&args);
        assert!(out.status.success(), "{}", common::stderr_of(&out));
        let lines: Vec<Value> = String::from_utf8(out.stdout)
            .unwrap()
            .lines()
            .map(|l| serde_json::from_str(l).unwrap())
            .collect();
        assert_eq!(lines.len(), items.len(), "{extra:?}");
        for (a, b) in lines.iter().zip(items) {
            assert_eq!(a["kind"], b["kind"]);
            assert_eq!(a["timestamp_us"], b["timestamp_us"]);
            assert!((a["score"].as_f64().unwrap() - b["score"].as_f64().unwrap()).abs() < 1e-12);
        }
    }
    let out = env.run(&["review-queue", &v.to_string(), "--kind", "bogus"]);
    assert!(!out.status.success());
    assert!(
        common::stderr_of(&out).contains("--kind"),
        "{}",
        common::stderr_of(&out)
    );
}

/// The queue as the last stage of a label run, its support kinds, and
/// `prediction_conflict` against a prediction version: the pipeline's
/// default run ends with `review-queue` on the Doppler stage's output; a
/// prediction version made of the truth with one extra confident box and
/// one box of a long track left out gives a proposal item at the extra box
/// (with the box, to accept) and a missing-prediction item on the left-out
/// box; a prediction version that does not exist is refused naming
/// `params.predictions`.
#[test]
fn label_runs_end_with_the_queue_and_predictions_conflict() {
    let env = Env::new();
    let (seq_dir, sid) = env.ingest_sim();
    let sid_s = sid.to_string();
    let run = env.run_json(&["label", &sid_s, "--wait"]);
    assert_eq!(run["jobs"]["review-queue"], "succeeded", "{run}");
    let v_doppler = run["versions"]["radar"]
        .as_i64()
        .expect("the radar version");
    let out = env.run(&["review-queue", &v_doppler.to_string()]);
    assert!(out.status.success(), "{}", common::stderr_of(&out));
    assert!(
        !common::stderr_of(&out).contains("computed the review queue"),
        "the run's queue is served, not recomputed: {}",
        common::stderr_of(&out)
    );
    let items: Vec<Value> = String::from_utf8(out.stdout)
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert!(
        items
            .iter()
            .all(|i| (0.0..=1.0).contains(&i["score"].as_f64().unwrap())),
        "{items:#?}"
    );

    // Predictions: the truth, one box of the longest track left out, and a
    // confident box where no vehicle is.
    let truth_v = env.import_truth(&seq_dir, sid);
    let mut doc: Value = serde_json::from_slice(
        &std::fs::read(seq_dir.join("groundtruth/radar_boxes.json")).unwrap(),
    )
    .unwrap();
    let mut counts: BTreeMap<String, usize> = BTreeMap::new();
    for s in doc["scans"].as_array().unwrap() {
        for b in s["boxes"].as_array().unwrap() {
            *counts
                .entry(b["track_id"].as_str().unwrap().to_string())
                .or_default() += 1;
        }
    }
    let (longest, _) = counts.iter().max_by_key(|(_, n)| **n).unwrap();
    let scans = doc["scans"].as_array_mut().unwrap();
    let mid = scans.len() / 2;
    let mid_ts = scans[mid]["timestamp_us"].as_i64().unwrap();
    let boxes = scans[mid]["boxes"].as_array_mut().unwrap();
    let k = boxes
        .iter()
        .position(|b| b["track_id"] == longest.as_str())
        .expect("the longest track in the middle scan");
    let left_out = boxes.remove(k);
    let mut extra = boxes.first().cloned().unwrap_or_else(|| left_out.clone());
    extra["x"] = json!(-55.0);
    extra["y"] = json!(41.0);
    extra["track_id"] = json!("ghost");
    boxes.push(extra);
    for s in doc["scans"].as_array_mut().unwrap() {
        for b in s["boxes"].as_array_mut().unwrap() {
            b["score"] = json!(0.9);
        }
    }
    let file = env.path().join("predictions.json");
    std::fs::write(&file, serde_json::to_vec(&doc).unwrap()).unwrap();
    let p = env.run_json(&[
        "import-labels",
        &sid_s,
        "--file",
        file.to_str().unwrap(),
        "--kind",
        "predictions",
    ])["label_version_id"]
        .as_i64()
        .unwrap();
    let out = env.run(&[
        "review-queue",
        &truth_v.to_string(),
        "--predictions",
        &p.to_string(),
        "--kind",
        "prediction_conflict",
    ]);
    assert!(out.status.success(), "{}", common::stderr_of(&out));
    let items: Vec<Value> = String::from_utf8(out.stdout)
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(items.len(), 2, "{items:#?}");
    let ghost = items
        .iter()
        .find(|i| i["box"].is_object())
        .expect("the extra prediction");
    assert_eq!(ghost["timestamp_us"], mid_ts);
    assert!(
        (ghost["x"].as_f64().unwrap() + 55.0).abs() < 1e-9,
        "{ghost}"
    );
    assert_eq!(ghost["box"]["source"], "proposal");
    assert!(
        ghost["reason"].as_str().unwrap().contains("score 0.90"),
        "{ghost}"
    );
    let missing = items
        .iter()
        .find(|i| i["box_id"].is_string())
        .expect("the left-out box");
    assert_eq!(missing["timestamp_us"], mid_ts);
    assert!(
        (missing["x"].as_f64().unwrap() - left_out["x"].as_f64().unwrap()).abs() < 1e-9,
        "{missing}"
    );
    // The ghost, confident, ranks above the label the detector missed once.
    assert!(ghost["score"].as_f64() > missing["score"].as_f64());

    let out = env.run(&[
        "review-queue",
        &truth_v.to_string(),
        "--predictions",
        "99999",
    ]);
    assert!(!out.status.success());
    let err = common::stderr_of(&out);
    assert!(
        err.contains("params.predictions") && err.contains("99999"),
        "{err}"
    );
}
