//! Review and annotation over the real binary and HTTP on a fresh
//! database: drafts, scan edits with ETag / If-Match (428, 409 with the
//! current state, 422 naming ops[i] and the field), two writers of one
//! scan, history, undo and redo, roles, reviews and their summary,
//! comments, publishing (immutable from then on, box ids kept), keyframe
//! interpolation at each box's own t* against the simulator's truth,
//! re-interpolation after a keyframe edit, split and merge, and the
//! Doppler hint.

use crate::common;

use std::collections::BTreeMap;

use common::{Env, Server, client_with_token};
use radlab_core::boreas::{RadarDecodeOptions, decode_radar_png};
use serde_json::{Value, json};

fn rt() -> tokio::runtime::Runtime {
    tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .unwrap()
}

struct Ctx {
    env: Env,
    server: Server,
    seq_dir: std::path::PathBuf,
    sid: i64,
    truth: i64,
    annotator: reqwest::Client,
    reviewer: reqwest::Client,
    viewer: reqwest::Client,
}

fn setup() -> Ctx {
    let env = Env::new();
    let (seq_dir, sid) = env.ingest_sim();
    let truth = env.import_truth(&seq_dir, sid);
    let annotator = client_with_token(&env.add_user("ann", "annotator"));
    let reviewer = client_with_token(&env.add_user("rev", "reviewer"));
    let viewer = client_with_token(&env.add_user("view", "viewer"));
    let server = env.serve_workers(0, &[]);
    Ctx {
        env,
        server,
        seq_dir,
        sid,
        truth,
        annotator,
        reviewer,
        viewer,
    }
}

async fn send(req: reqwest::RequestBuilder) -> (u16, Value, reqwest::header::HeaderMap) {
    let r = req.send().await.unwrap();
    let status = r.status().as_u16();
    let headers = r.headers().clone();
    let body = r.bytes().await.unwrap();
    (
        status,
        serde_json::from_slice(&body).unwrap_or(Value::Null),
        headers,
    )
}

impl Ctx {
    fn api(&self, p: &str) -> String {
        self.server.api(p)
    }
    async fn draft(&self, parent: i64) -> i64 {
        let (s, v, _) = send(
            self.annotator
                .post(self.api(&format!("/label-versions/{parent}/drafts"))),
        )
        .await;
        assert_eq!(s, 201, "{v}");
        assert_eq!(v["state"], "draft");
        assert_eq!(v["parents"], json!([parent]));
        v["id"].as_i64().unwrap()
    }
    async fn scan(&self, v: i64, ts: i64) -> Value {
        let (s, b, h) = send(
            self.viewer
                .get(self.api(&format!("/label-versions/{v}/scans/{ts}"))),
        )
        .await;
        assert_eq!(s, 200, "{b}");
        assert_eq!(h["etag"].to_str().unwrap(), b["etag"].as_str().unwrap());
        b
    }
    async fn patch(
        &self,
        client: &reqwest::Client,
        v: i64,
        ts: i64,
        etag: Option<&str>,
        ops: Value,
    ) -> (u16, Value) {
        let mut req = client
            .patch(self.api(&format!("/label-versions/{v}/scans/{ts}")))
            .json(&json!({ "ops": ops }));
        if let Some(e) = etag {
            req = req.header("if-match", e);
        }
        let (s, b, _) = send(req).await;
        (s, b)
    }
    async fn history_total(&self, v: i64) -> i64 {
        let (_, h, _) = send(
            self.viewer
                .get(self.api(&format!("/label-versions/{v}/history"))),
        )
        .await;
        h["total"].as_i64().unwrap()
    }
    async fn scan_timestamps(&self) -> Vec<i64> {
        let (_, b, _) = send(
            self.viewer
                .get(self.api(&format!("/sequences/{}/radar-scans?limit=1000", self.sid))),
        )
        .await;
        b["items"]
            .as_array()
            .unwrap()
            .iter()
            .map(|s| s["timestamp_us"].as_i64().unwrap())
            .collect()
    }
}

fn find<'a>(boxes: &'a Value, id: &str) -> Option<&'a Value> {
    boxes.as_array().unwrap().iter().find(|b| b["box_id"] == id)
}

/// The beam time at azimuth `az` from the scan file's rows, written here
/// from the Boreas definition (row timestamps, encoder azimuths) without
/// radlab's helper.
fn beam_time_from_file(png: &[u8], az: f64) -> f64 {
    let scan = decode_radar_png(png, "scan.png", &RadarDecodeOptions::default()).unwrap();
    let a = az.rem_euclid(std::f64::consts::TAU);
    let n = scan.num_azimuths();
    for i in 0..n - 1 {
        let (a0, a1) = (scan.azimuth_rad(i), scan.azimuth_rad(i + 1));
        if a0 <= a && a < a1 {
            let r = (a - a0) / (a1 - a0);
            return scan.timestamps_us[i] as f64
                + r * (scan.timestamps_us[i + 1] - scan.timestamps_us[i]) as f64;
        }
    }
    panic!("azimuth {a} in the seam")
}

#[test]
fn drafts_edits_conflicts_undo_reviews_and_publish() {
    let c = setup();
    rt().block_on(async {
        let ts_all = c.scan_timestamps().await;
        let ts = ts_all[1];
        let d = c.draft(c.truth).await;
        // The draft lists the parent's scans and boxes with the parent's ids.
        let (_, scans, _) = send(c.viewer.get(c.api(&format!("/label-versions/{d}/scans")))).await;
        let (_, pscans, _) = send(c.viewer.get(c.api(&format!("/label-versions/{}/scans", c.truth)))).await;
        assert_eq!(scans["items"], pscans["items"]);
        let parent_scan = c.scan(c.truth, ts).await;
        let s0 = c.scan(d, ts).await;
        assert_eq!(s0["boxes"], parent_scan["boxes"]);
        let n0 = s0["boxes"].as_array().unwrap().len();
        assert!(n0 >= 2, "scan {ts} has {n0} boxes");
        let first_id = s0["boxes"][0]["box_id"].as_str().unwrap().to_string();
        assert_eq!(first_id, format!("{ts}.0"), "pipeline boxes get derived ids");
        let etag0 = s0["etag"].as_str().unwrap().to_string();

        // 428 without If-Match; nothing written.
        let add = json!([{"op": "add", "box": {"box_id": "mine-1", "class": "Car", "x": 20.0, "y": 12.0, "yaw": 0.3, "l": 4.4, "w": 1.8}}]);
        let (s, b) = c.patch(&c.annotator, d, ts, None, add.clone()).await;
        assert_eq!((s, b["error"]["code"].as_str()), (428, Some("precondition_required")), "{b}");
        assert_eq!(c.history_total(d).await, 0);
        // A viewer cannot edit; a published version cannot be edited.
        let (s, _) = c.patch(&c.viewer, d, ts, Some(&etag0), add.clone()).await;
        assert_eq!(s, 403);
        let (s, b) = c.patch(&c.annotator, c.truth, ts, parent_scan["etag"].as_str(), add.clone()).await;
        assert_eq!((s, b["error"]["code"].as_str()), (409, Some("version_published")), "{b}");
        // 422s name ops[i] and the field.
        let (s, b) = c.patch(&c.annotator, d, ts, Some(&etag0), json!([{"op": "update", "box_id": "nope", "set": {"x": 1.0}}])).await;
        assert_eq!(s, 422, "{b}");
        assert!(b["error"]["message"].as_str().unwrap().contains("ops[0].box_id"), "{b}");
        let (s, b) = c.patch(&c.annotator, d, ts, Some(&etag0), json!([{"op": "delete", "box_id": first_id}, {"op": "update", "box_id": first_id, "set": {"l": -1.0}}])).await;
        assert_eq!(s, 422, "{b}");
        assert!(b["error"]["message"].as_str().unwrap().contains("ops[1].set.l"), "{b}");
        let (s, b) = c.patch(&c.annotator, d, ts, Some(&etag0), json!([{"op": "add", "box": {"class": "Car", "x": 1.0, "y": 1.0, "yaw": 0.0, "l": 4.0, "w": 2.0, "colour": "red"}}])).await;
        assert!(s == 400 || s == 422, "{s} {b}");
        assert!(b["error"]["message"].as_str().unwrap().contains("colour"), "{b}");
        assert_eq!(c.history_total(d).await, 0, "refused edits write nothing");

        // Add a box: it gets its azimuth-crossing time from the scan's rows.
        let (s, b) = c.patch(&c.annotator, d, ts, Some(&etag0), add.clone()).await;
        assert_eq!(s, 200, "{b}");
        let mine = find(&b["boxes"], "mine-1").expect("added box");
        assert_eq!(mine["source"], "manual");
        let png = std::fs::read(c.seq_dir.join(format!("radar/{ts}.png"))).unwrap();
        let want_t = beam_time_from_file(&png, 12.0f64.atan2(20.0));
        assert!((mine["t_us"].as_f64().unwrap() - want_t).abs() <= 1.0, "t_us {} vs beam time {want_t}", mine["t_us"]);
        let etag1 = b["etag"].as_str().unwrap().to_string();
        assert_ne!(etag1, etag0);
        let add_edit = b["edit_id"].as_i64().unwrap();

        // A stale etag: 409 edit_conflict with the current state; nothing written.
        let (s, b) = c.patch(&c.annotator, d, ts, Some(&etag0), json!([{"op": "update", "box_id": first_id, "set": {"x": 99.0}}])).await;
        assert_eq!((s, b["error"]["code"].as_str()), (409, Some("edit_conflict")), "{b}");
        assert_eq!(b["current"]["etag"], etag1.as_str());
        assert!(find(&b["current"]["boxes"], "mine-1").is_some());
        assert_eq!(c.history_total(d).await, 1);

        // Two writers with the same etag at once: exactly one wins.
        let op_a = json!([{"op": "update", "box_id": "mine-1", "set": {"x": 21.0}}]);
        let op_b = json!([{"op": "update", "box_id": "mine-1", "set": {"x": 22.0}}]);
        let other = client_with_token(&c.env.add_user("ann2", "annotator"));
        let ((sa, _), (sb, bb)) = tokio::join!(
            c.patch(&c.annotator, d, ts, Some(&etag1), op_a),
            c.patch(&other, d, ts, Some(&etag1), op_b)
        );
        let mut codes = [sa, sb];
        codes.sort();
        assert_eq!(codes, [200, 409], "{sa} {sb} {bb}");
        let now = c.scan(d, ts).await;
        let x = find(&now["boxes"], "mine-1").unwrap()["x"].as_f64().unwrap();
        assert_eq!(x, if sa == 200 { 21.0 } else { 22.0 }, "the winner's edit, not the loser's");
        assert_eq!(c.history_total(d).await, 2);
        // The loser retries on the current state and wins.
        let (s, b) = c.patch(&other, d, ts, Some(now["etag"].as_str().unwrap()), json!([{"op": "update", "box_id": "mine-1", "set": {"x": 23.0, "yaw": 0.5}}])).await;
        assert_eq!(s, 200, "{b}");
        let retry_edit = b["edit_id"].as_i64().unwrap();

        // History with authors; undo and redo.
        let (_, h, _) = send(c.viewer.get(c.api(&format!("/label-versions/{d}/history")))).await;
        assert_eq!(h["total"], 3);
        assert_eq!(h["items"][0]["edit_id"], retry_edit);
        assert_eq!(h["items"][0]["user"], "ann2");
        assert_eq!(h["items"][2]["user"], "ann");
        let (s, b, _) = send(c.annotator.post(c.api(&format!("/label-versions/{d}/edits/{retry_edit}/undo")))).await;
        assert_eq!(s, 200, "{b}");
        let undo_edit = b["edit_id"].as_i64().unwrap();
        let x = find(&b["boxes"], "mine-1").unwrap()["x"].as_f64().unwrap();
        assert!(x == 21.0 || x == 22.0, "undo restores the state before the retry: {x}");
        let (s, b, _) = send(c.annotator.post(c.api(&format!("/label-versions/{d}/edits/{undo_edit}/undo")))).await;
        assert_eq!(s, 200, "redo: {b}");
        assert_eq!(find(&b["boxes"], "mine-1").unwrap()["x"], 23.0);
        // Undo of the add now conflicts (the box changed since); an undone edit cannot be undone twice.
        let (s, b, _) = send(c.annotator.post(c.api(&format!("/label-versions/{d}/edits/{add_edit}/undo")))).await;
        assert_eq!((s, b["error"]["code"].as_str()), (409, Some("undo_conflict")), "{b}");
        let (s, _, _) = send(c.annotator.post(c.api(&format!("/label-versions/{d}/edits/{retry_edit}/undo")))).await;
        assert_eq!(s, 409);
        // Delete a parent box.
        let cur = c.scan(d, ts).await;
        let (s, b) = c.patch(&c.annotator, d, ts, cur["etag"].as_str(), json!([{"op": "delete", "box_id": first_id}])).await;
        assert_eq!(s, 200, "{b}");
        assert!(find(&b["boxes"], &first_id).is_none());

        // Reviews: reviewer only; the summary counts every scan.
        let put = |client: &reqwest::Client, t: i64, state: &str| {
            client
                .put(c.api(&format!("/label-versions/{d}/reviews/{t}")))
                .json(&json!({"state": state, "comment": "checked"}))
        };
        let (s, _, _) = send(put(&c.annotator, ts, "accepted")).await;
        assert_eq!(s, 403);
        let (s, b, _) = send(put(&c.reviewer, ts, "accepted")).await;
        assert_eq!(s, 200, "{b}");
        assert_eq!(b["user"], "rev");
        let (s, _, _) = send(put(&c.reviewer, ts_all[2], "needs_fix")).await;
        assert_eq!(s, 200);
        let (s, b, _) = send(put(&c.reviewer, 123, "accepted")).await;
        assert_eq!(s, 404, "{b}");
        let (_, r, _) = send(c.viewer.get(c.api(&format!("/label-versions/{d}/reviews")))).await;
        let n_scans = scans["total"].as_i64().unwrap();
        assert_eq!(r["summary"], json!({"accepted": 1, "rejected": 0, "needs_fix": 1, "unreviewed": n_scans - 2}));
        assert_eq!(r["items"][0]["timestamp_us"], ts);
        assert_eq!(r["items"][0]["comment"], "checked");
        let (_, sl, _) = send(c.viewer.get(c.api(&format!("/label-versions/{d}/scans")))).await;
        let row = sl["items"].as_array().unwrap().iter().find(|s| s["timestamp_us"] == ts).unwrap();
        assert_eq!(row["review_state"], "accepted");
        assert_eq!(row["num_boxes"].as_i64().unwrap(), n0 as i64, "one added, one deleted");
        // Track reviews.
        let track = s0["boxes"][1]["track_id"].as_str().unwrap().to_string();
        let (s, b, _) = send(c.reviewer.put(c.api(&format!("/label-versions/{d}/track-reviews/{track}"))).json(&json!({"state": "rejected"}))).await;
        assert_eq!(s, 200, "{b}");
        let (_, tr, _) = send(c.viewer.get(c.api(&format!("/label-versions/{d}/track-reviews")))).await;
        assert_eq!(tr["items"][0]["track_id"], track.as_str());
        assert_eq!(tr["items"][0]["state"], "rejected");
        // Comments anchored to a point and a box.
        let (s, b, _) = send(c.annotator.post(c.api(&format!("/label-versions/{d}/comments"))).json(&json!({"timestamp_us": ts, "x": 20.0, "y": 12.0, "box_id": "mine-1", "text": "truck, not car?"}))).await;
        assert_eq!(s, 201, "{b}");
        let (s, _, _) = send(c.annotator.post(c.api(&format!("/label-versions/{d}/comments"))).json(&json!({"timestamp_us": ts, "x": 20.0, "y": 12.0, "text": ""}))).await;
        assert_eq!(s, 422);
        let (_, cl, _) = send(c.viewer.get(c.api(&format!("/label-versions/{d}/comments?timestamp_us={ts}")))).await;
        assert_eq!(cl["total"], 1);
        assert_eq!(cl["items"][0]["user"], "ann");

        // Publish: reviewer only; then immutable, with the edits in the export.
        let (s, _, _) = send(c.annotator.post(c.api(&format!("/label-versions/{d}/publish")))).await;
        assert_eq!(s, 403);
        let (s, v, _) = send(c.reviewer.post(c.api(&format!("/label-versions/{d}/publish")))).await;
        assert_eq!(s, 200, "{v}");
        assert_eq!(v["state"], "published");
        let (s, b) = c.patch(&c.annotator, d, ts, cur["etag"].as_str(), json!([{"op": "delete", "box_id": "mine-1"}])).await;
        assert_eq!((s, b["error"]["code"].as_str()), (409, Some("version_published")));
        let (s, _, _) = send(c.reviewer.post(c.api(&format!("/label-versions/{d}/publish")))).await;
        assert_eq!(s, 409);
        let (_, doc, _) = send(c.viewer.get(c.api(&format!("/label-versions/{d}/export")))).await;
        let scan = doc["scans"].as_array().unwrap().iter().find(|s| s["timestamp_us"] == ts).unwrap();
        assert!(find(&scan["boxes"], "mine-1").is_some(), "{scan}");
        assert!(find(&scan["boxes"], &first_id).is_none());
        assert_eq!(doc["scans"].as_array().unwrap().len() as i64, n_scans);
        // A draft of the published draft keeps every box id.
        let d2 = c.draft(d).await;
        let s2 = c.scan(d2, ts).await;
        let ids = |v: &Value| v["boxes"].as_array().unwrap().iter().map(|b| b["box_id"].clone()).collect::<Vec<_>>();
        assert_eq!(ids(&s2), ids(&c.scan(d, ts).await));
        // A draft of a draft is refused.
        let (s, b, _) = send(c.annotator.post(c.api(&format!("/label-versions/{d2}/drafts")))).await;
        assert_eq!(s, 409, "{b}");
    });
}

#[test]
fn keyframes_interpolate_at_t_star_split_merge_and_doppler_hint() {
    let c = setup();
    rt().block_on(async {
        let ts_all = c.scan_timestamps().await;
        let d = c.draft(c.truth).await;
        // Truth boxes of the draft by track over the first 5 scans.
        let mut by_track: BTreeMap<String, Vec<(i64, Value)>> = BTreeMap::new();
        for &ts in &ts_all[..5] {
            for b in c.scan(d, ts).await["boxes"].as_array().unwrap() {
                by_track.entry(b["track_id"].as_str().unwrap().to_string()).or_default().push((ts, b.clone()));
            }
        }
        // The fastest vehicle present on all five scans.
        let speed = |b: &Value| b["vx"].as_f64().unwrap().hypot(b["vy"].as_f64().unwrap());
        let (track, boxes) = by_track
            .iter()
            .filter(|(_, v)| v.len() == 5)
            .max_by(|a, b| speed(&a.1[0].1).partial_cmp(&speed(&b.1[0].1)).unwrap())
            .expect("a vehicle on five scans");
        assert!(speed(&boxes[0].1) > 3.0, "the vehicle moves: {}", speed(&boxes[0].1));
        // Keyframes on scans 0 and 4; the truth boxes of scans 1..3 deleted.
        for (i, (ts, b)) in boxes.iter().enumerate() {
            let etag = c.scan(d, *ts).await["etag"].as_str().unwrap().to_string();
            let id = b["box_id"].as_str().unwrap();
            let op = if i == 0 || i == 4 {
                json!([{"op": "update", "box_id": id, "set": {"keyframe": true}}])
            } else {
                json!([{"op": "delete", "box_id": id}])
            };
            let (s, r) = c.patch(&c.annotator, d, *ts, Some(&etag), op).await;
            assert_eq!(s, 200, "{r}");
        }
        let interp = |method: &str| {
            c.annotator
                .post(c.api(&format!("/label-versions/{d}/tracks/{track}/interpolate")))
                .json(&json!({"method": method}))
        };
        let (s, t, _) = send(interp("constant-velocity")).await;
        assert_eq!(s, 200, "{t}");
        let first5: Vec<i64> = boxes.iter().map(|(ts, _)| *ts).collect();
        let tb: Vec<&Value> = t["boxes"].as_array().unwrap().iter().filter(|b| first5.contains(&b["timestamp_us"].as_i64().unwrap())).collect();
        assert_eq!(tb.len(), 5, "{t}");
        let mut worst: f64 = 0.0;
        for i in 1..4 {
            let (ts, truth) = &boxes[i];
            assert_eq!(tb[i]["timestamp_us"], *ts);
            assert_eq!(tb[i]["source"], "interpolated");
            let e = (tb[i]["x"].as_f64().unwrap() - truth["x"].as_f64().unwrap())
                .hypot(tb[i]["y"].as_f64().unwrap() - truth["y"].as_f64().unwrap());
            let dt = (tb[i]["t_us"].as_i64().unwrap() - truth["t_us"].as_i64().unwrap()).abs();
            worst = worst.max(e);
            // The simulator's truth at t*: constant velocity is exact for a
            // straight constant-speed vehicle, within curvature otherwise.
            assert!(e < 0.5, "scan {i}: {e} m from the truth at t*");
            // A near vehicle spans many azimuths: t* of its centre moves
            // fast with where it is; 10 ms is 4 % of a scan.
            assert!(dt < 10_000, "scan {i}: t* {dt} us from the truth's");
            println!("scan {i}: {e:.3} m, t* {dt} us from the truth");
        }
        println!("interpolated {track} at {:.1} m/s: worst centre error {worst:.3} m", speed(&boxes[0].1));
        // Reload: all there, in every scan.
        for (ts, _) in &boxes[1..4] {
            let s = c.scan(d, *ts).await;
            let b = s["boxes"].as_array().unwrap().iter().find(|b| b["track_id"] == track.as_str()).unwrap();
            assert_eq!(b["source"], "interpolated");
        }
        // Moving the last keyframe re-interpolates its neighbours.
        let (ts4, b4) = &boxes[4];
        let etag = c.scan(d, *ts4).await["etag"].as_str().unwrap().to_string();
        let x2_before = c.scan(d, boxes[2].0).await["boxes"].as_array().unwrap().iter().find(|b| b["track_id"] == track.as_str()).unwrap()["x"].as_f64().unwrap();
        let (s, r) = c.patch(&c.annotator, d, *ts4, Some(&etag), json!([{"op": "update", "box_id": b4["box_id"], "set": {"x": b4["x"].as_f64().unwrap() + 2.0}}])).await;
        assert_eq!(s, 200, "{r}");
        let x2_after = c.scan(d, boxes[2].0).await["boxes"].as_array().unwrap().iter().find(|b| b["track_id"] == track.as_str()).unwrap()["x"].as_f64().unwrap();
        assert!((x2_after - x2_before - 1.0).abs() < 0.35, "scan 2 moved {} m (half of 2 m expected)", x2_after - x2_before);
        // Fewer than two keyframes: 422.
        // Another vehicle seen on scan 2 (so it overlaps the split-off part).
        let other = by_track
            .iter()
            .find(|(k, v)| *k != track && v.iter().any(|(ts, _)| *ts == boxes[2].0))
            .map(|(k, _)| k)
            .expect("another vehicle on scan 2");
        let (s, b, _) = send(c.annotator.post(c.api(&format!("/label-versions/{d}/tracks/{other}/interpolate")))).await;
        assert_eq!(s, 422, "{b}");
        // Split at scan 2, merge back.
        let (s, t, _) = send(c.annotator.post(c.api(&format!("/label-versions/{d}/tracks/{track}/split"))).json(&json!({"from_timestamp_us": boxes[2].0, "new_track_id": "split-off"}))).await;
        assert_eq!(s, 200, "{t}");
        let n_track = t["boxes"].as_array().unwrap().len();
        assert!(n_track >= 3, "{t}");
        let (_, rest, _) = send(c.viewer.get(c.api(&format!("/label-versions/{d}/tracks/{track}")))).await;
        assert_eq!(rest["boxes"].as_array().unwrap().len(), 2);
        let (s, b, _) = send(c.annotator.post(c.api(&format!("/label-versions/{d}/tracks/{other}/merge"))).json(&json!({"into": "split-off"}))).await;
        assert_eq!((s, b["error"]["code"].as_str()), (409, Some("track_overlap")), "{b}");
        let (s, t, _) = send(c.annotator.post(c.api(&format!("/label-versions/{d}/tracks/split-off/merge"))).json(&json!({"into": track}))).await;
        assert_eq!(s, 200, "{t}");
        assert_eq!(t["boxes"].as_array().unwrap().len(), n_track + 2);
        let (s, b, _) = send(c.viewer.post(c.api(&format!("/label-versions/{d}/tracks/{track}/split"))).json(&json!({"from_timestamp_us": boxes[2].0}))).await;
        assert_eq!(s, 403, "{b}");

        // Doppler hint on the truth boxes of one scan: v_long against the
        // truth's speed along the box axis.
        let ts = ts_all[3];
        let mut errs = Vec::new();
        for b in c.scan(c.truth, ts).await["boxes"].as_array().unwrap() {
            let body = json!({"x": b["x"], "y": b["y"], "yaw": b["yaw"], "l": b["l"], "w": b["w"]});
            let (s, h, _) = send(c.annotator.post(c.api(&format!("/label-versions/{}/scans/{ts}/doppler-hint", c.truth))).json(&body)).await;
            assert_eq!(s, 200, "{h}");
            assert!(h["pairs_used"].as_u64().unwrap() <= h["pairs_total"].as_u64().unwrap());
            assert_eq!(h["ego_source"], "groundtruth", "no ego-doppler job ran");
            let yaw = b["yaw"].as_f64().unwrap();
            let want = b["vx"].as_f64().unwrap() * yaw.cos() + b["vy"].as_f64().unwrap() * yaw.sin();
            // Moving vehicles only (parked ones read 0 trivially).
            if let Some(v) = h["v_long"].as_f64()
                && want.abs() > 3.0
            {
                errs.push((v - want).abs());
            }
        }
        errs.sort_by(|a, b| a.partial_cmp(b).unwrap());
        assert!(errs.len() >= 3, "{} moving-vehicle estimates in scan {ts}", errs.len());
        let median = errs[errs.len() / 2];
        println!("doppler hints on scan {ts}: {} moving vehicles, median |v_long - truth| {median:.2} m/s", errs.len());
        assert!(median < 2.0, "median error {median} m/s ({errs:?})");
        let (s, _, _) = send(c.viewer.post(c.api(&format!("/label-versions/{}/scans/{ts}/doppler-hint", c.truth))).json(&json!({"x": 1.0, "y": 1.0, "yaw": 0.0, "l": 4.0, "w": 2.0}))).await;
        assert_eq!(s, 403);
    });
}
