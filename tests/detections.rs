//! Detector inputs through the API, over a real `radlab serve`:
//! `POST /sequences/{id}/detections` (validation with view, frame, box and
//! field named, nothing stored on error, 409 on a duplicate view, the new
//! set fuses and fires an on-new-detections schedule) and
//! `GET /lidar-frames/{id}/points?deskew=&sweeps=` against core's
//! `deskew_to_mid` and the simulator's ground-truth lidar poses.

use crate::common;

use std::path::Path;
use std::time::{Duration, Instant};

use common::{Env, Server, sim_copy, stderr_of, stdout_json};
use nalgebra::{Isometry3, Point3, Vector2};
use radlab_core::boreas::{LidarPoint, PoseTrack, decode_lidar_bin, parse_label_file};
use radlab_core::lidar_ops::deskew_to_mid;
use radlab_core::sim::frames::Rig;
use radlab_core::sim::world::World;
use radlab_core::sim::{Scenario, SimConfig};
use serde_json::{Value, json};

fn rt() -> tokio::runtime::Runtime {
    tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .expect("runtime")
}

fn get(url: &str) -> Value {
    rt().block_on(async {
        let r = common::client_for(url).get(url).send().await.expect("GET");
        let status = r.status();
        let v: Value = r.json().await.expect("json");
        assert!(status.is_success(), "GET {url}: {status} {v}");
        v
    })
}

/// GET returning status, headers and body bytes.
fn get_raw(url: &str) -> (u16, reqwest::header::HeaderMap, Vec<u8>) {
    rt().block_on(async {
        let r = common::client_for(url).get(url).send().await.expect("GET");
        let status = r.status().as_u16();
        let headers = r.headers().clone();
        (status, headers, r.bytes().await.expect("body").to_vec())
    })
}

fn post_bytes(url: &str, body: Vec<u8>) -> (u16, Value) {
    rt().block_on(async {
        let r = common::client_for(url)
            .post(url)
            .header("content-type", "application/json")
            .body(body)
            .send()
            .await
            .expect("POST");
        let status = r.status().as_u16();
        let text = r.text().await.expect("body");
        (
            status,
            serde_json::from_str(&text).unwrap_or(Value::String(text)),
        )
    })
}

fn post(url: &str, body: &Value) -> (u16, Value) {
    post_bytes(url, serde_json::to_vec(body).unwrap())
}

fn wait_until<F: FnMut() -> bool>(what: &str, timeout: Duration, mut f: F) {
    let deadline = Instant::now() + timeout;
    while !f() {
        assert!(Instant::now() < deadline, "timed out waiting for {what}");
        std::thread::sleep(Duration::from_millis(50));
    }
}

fn ingest(env: &Env, dir: &Path) -> i64 {
    let out = env.run(&["ingest", dir.to_str().unwrap()]);
    assert!(out.status.success(), "{}", stderr_of(&out));
    stdout_json(&out)["sequence_id"].as_i64().unwrap()
}

/// The request body of one view from its `detections/<view>/` folder.
fn body_from_folder(view: &str, dir: &Path) -> (Value, usize) {
    let mut files: Vec<_> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    files.sort();
    let mut n = 0;
    let frames: Vec<Value> = files
        .iter()
        .map(|p| {
            let t_us: i64 = p.file_stem().unwrap().to_str().unwrap().parse().unwrap();
            let labels = parse_label_file(
                &std::fs::read_to_string(p).unwrap(),
                &p.display().to_string(),
            )
            .unwrap();
            n += labels.len();
            json!({"timestamp_us": t_us, "boxes": labels.iter().map(|l| json!({
                "class": l.class, "x": l.x, "y": l.y, "z": l.z, "l": l.l, "w": l.w, "h": l.h,
                "yaw": l.rotation_z, "score": l.score.unwrap(), "num_points": l.num_points,
            })).collect::<Vec<_>>()})
        })
        .collect();
    (json!({"view": view, "frames": frames}), n)
}

#[test]
fn posted_detections_are_validated_stored_once_fused_and_fire_schedules() {
    let env = Env::new();
    let dir = sim_copy(env.path(), "drive");
    // The sequence starts with two detection views (fusion needs three
    // supporting views, KbfConfig::min_views); the third comes by POST.
    let views_dir = env.path().join("views");
    std::fs::rename(dir.join("detections"), &views_dir).unwrap();
    std::fs::create_dir(dir.join("detections")).unwrap();
    for kept in ["pvrcnn-anchor_sweeps2_tta1", "pvrcnn-center_sweeps2_tta1"] {
        std::fs::rename(views_dir.join(kept), dir.join("detections").join(kept)).unwrap();
    }
    let view = "pvrcnn-anchor_sweeps1_tta0";
    let (body, n_boxes) = body_from_folder(view, &views_dir.join(view));
    let n_frames = body["frames"].as_array().unwrap().len();
    assert!(
        n_frames >= 10 && n_boxes >= 20,
        "{n_frames} frames, {n_boxes} boxes"
    );
    let seq = ingest(&env, &dir);
    let srv = env.serve_workers(
        1,
        &[
            ("RADLAB_POLL_MS", "20"),
            ("RADLAB_SCHEDULER_TICK_MS", "100"),
        ],
    );
    let url = srv.api(&format!("/sequences/{seq}/detections"));
    let (st, sched) = post(
        &srv.api("/schedules"),
        &json!({"on_new_detections": true, "sequences": [seq], "stages": ["fuse"]}),
    );
    assert_eq!(st, 201, "{sched}");
    // With two views, no group reaches three supporting views: no boxes.
    let (st, run) = post(
        &srv.api(&format!("/sequences/{seq}/label-runs")),
        &json!({"stages": ["fuse"]}),
    );
    assert_eq!(st, 202, "{run}");
    let early = run["jobs"][0]["id"].as_i64().unwrap();
    let job = |id: i64| get(&srv.api(&format!("/jobs/{id}")));
    wait_until("the early fuse job", Duration::from_secs(30), || {
        job(early)["status"] == "succeeded"
    });
    assert_eq!(job(early)["result"]["boxes"], 0, "{}", job(early));

    // Every bad request is refused with the view, frame, box and field
    // named, and leaves every table as it was.
    let before = env.db_counts();
    let n_in = |i: usize| body["frames"][i]["boxes"].as_array().unwrap().len();
    let last = (1..n_frames).rev().find(|&i| n_in(i) > 0).unwrap();
    let t_last = body["frames"][last]["timestamp_us"].as_i64().unwrap();
    let nb_last = body["frames"][last]["boxes"].as_array().unwrap().len();
    assert!(nb_last >= 1, "the last frame has boxes");
    let j = nb_last - 1;
    let frame_at = format!("frames[{last}] (timestamp_us {t_last})");
    let box_at = format!("{frame_at}, boxes[{j}]");
    let with = |f: &dyn Fn(&mut Value)| {
        let mut b = body.clone();
        f(&mut b);
        b
    };
    let cases: Vec<(Value, u16, Vec<String>)> = vec![
        (
            with(&|b| b["frames"][last]["boxes"][j]["score"] = json!(1.5)),
            422,
            vec![box_at.clone(), "field score must be in [0, 1]".into()],
        ),
        (
            with(&|b| b["frames"][last]["boxes"][j]["w"] = json!(0.0)),
            422,
            vec![box_at.clone(), "field w must be a positive size".into()],
        ),
        (
            with(&|b| b["frames"][last]["boxes"][j]["class"] = json!("Truck")),
            422,
            vec![box_at.clone(), "unknown class \"Truck\"".into()],
        ),
        (
            with(&|b| b["frames"][last]["boxes"][j]["x"] = json!("NaN")),
            400,
            vec![box_at.clone(), "field x must be a number".into()],
        ),
        (
            with(&|b| {
                b["frames"][last]["boxes"][j]
                    .as_object_mut()
                    .unwrap()
                    .remove("yaw");
            }),
            400,
            vec![box_at.clone(), "field yaw is missing".into()],
        ),
        (
            with(&|b| b["frames"][last]["timestamp_us"] = json!(t_last + 1)),
            422,
            vec![
                format!("frames[{last}] (timestamp_us {})", t_last + 1),
                "no lidar frame".into(),
            ],
        ),
        (
            with(&|b| b["frames"][last]["timestamp_us"] = b["frames"][0]["timestamp_us"].clone()),
            422,
            vec!["same lidar frame as frames[0]".into()],
        ),
        (
            with(&|b| b["view"] = json!("../escape")),
            400,
            vec!["field view".into()],
        ),
    ];
    for (bad, status, want) in &cases {
        let (st, e) = post(&url, bad);
        assert_eq!(st, *status, "{want:?}: {e}");
        assert!(e["error"]["code"].is_string(), "{e}");
        let m = e["error"]["message"].as_str().unwrap();
        for w in want {
            assert!(m.contains(w.as_str()), "message {m:?} does not name {w:?}");
        }
        if *status == 422 || want[0].starts_with("frames") {
            assert!(m.contains(&format!("view {view:?}")), "{m}");
        }
    }
    // Not JSON, a number out of range, an unknown sequence.
    let (st, e) = post_bytes(&url, b"{\"view\": \"v\", \"frames\": [".to_vec());
    assert_eq!(st, 400, "{e}");
    let text = serde_json::to_string(&body).unwrap();
    let huge = text.replacen("\"x\":", "\"x\":1e999,\"y0\":", 1);
    let (st, e) = post_bytes(&url, huge.into_bytes());
    assert_eq!(st, 400, "{e}");
    let (st, e) = post(&srv.api("/sequences/424242/detections"), &body);
    assert_eq!(st, 404, "{e}");
    assert_eq!(env.db_counts(), before, "a refused request wrote");

    // The good body: 201 with the set, every box stored, one event.
    let (st, set) = post(&url, &body);
    assert_eq!(st, 201, "{set}");
    assert_eq!(set["sequence_id"], seq);
    assert_eq!(set["view"], view);
    assert_eq!(set["num_boxes"], n_boxes);
    assert!(set["id"].is_i64() && set["created_us"].is_i64(), "{set}");
    let after = env.db_counts();
    assert_eq!(after["detection_sets"], before["detection_sets"] + 1);
    assert_eq!(after["detections"], before["detections"] + n_boxes as i64);
    assert_eq!(
        after["detection_events"],
        before["detection_events"] + 1,
        "the detection_sets_arrived trigger"
    );
    let listed = get(&srv.api(&format!("/sequences/{seq}/detection-sets")));
    assert_eq!(listed["total"], 3);
    assert!(
        listed["items"].as_array().unwrap().contains(&set),
        "{listed}"
    );

    // The same view again: 409, nothing written.
    let (st, e) = post(&url, &body);
    assert_eq!(st, 409, "{e}");
    assert!(
        e["error"]["message"].as_str().unwrap().contains(view),
        "{e}"
    );
    let now = env.db_counts();
    for t in ["detection_sets", "detections", "detection_events"] {
        assert_eq!(now[t], after[t], "{t} after a 409");
    }

    // The schedule fires a label run whose fuse job reads the new set.
    let runs = |env: &Env| env.db_counts()["label_runs"];
    wait_until("the schedule to fire", Duration::from_secs(30), || {
        runs(&env) > after["label_runs"]
    });
    let jobs = get(&srv.api("/jobs?limit=100"));
    let fuse: Vec<&Value> = jobs["items"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|j| j["kind"] == "fuse" && j["id"] != early)
        .collect();
    assert_eq!(fuse.len(), 1, "{fuse:?}");
    wait_until("the scheduled fuse job", Duration::from_secs(60), || {
        job(fuse[0]["id"].as_i64().unwrap())["status"] == "succeeded"
    });
    let done = job(fuse[0]["id"].as_i64().unwrap());
    assert!(done["result"]["boxes"].as_i64().unwrap() > 0, "{done}");

    // A body above axum's 2 MiB default: 1000 boxes in every frame.
    let mut big = body.clone();
    big["view"] = json!("big-view");
    let proto = body["frames"][last]["boxes"][0].clone();
    for f in big["frames"].as_array_mut().unwrap() {
        f["boxes"] = Value::Array(vec![proto.clone(); 1000]);
    }
    let bytes = serde_json::to_vec(&big).unwrap();
    assert!(bytes.len() > 2_200_000, "{} bytes", bytes.len());
    let (st, set) = post_bytes(&url, bytes);
    assert_eq!(st, 201, "{set}");
    assert_eq!(set["num_boxes"], 1000 * n_frames);
    drop(srv);
}

/// A bad line in a `detections/<view>/` file fails the whole ingest with
/// the view, the frame and the line named, and stores nothing.
#[test]
fn bad_detection_files_fail_ingest_with_view_frame_and_line_named() {
    let env = Env::new();
    let view = "pvrcnn-center_sweeps2_tta1";
    let src = sim_copy(env.path(), "template");
    let mut files: Vec<_> = std::fs::read_dir(src.join("detections").join(view))
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| std::fs::read_to_string(p).unwrap().lines().count() >= 2)
        .collect();
    files.sort();
    let t_us: i64 = files[0]
        .file_stem()
        .unwrap()
        .to_str()
        .unwrap()
        .parse()
        .unwrap();
    // Field k (0-based) of line 2 replaced by `value`.
    let cases: [(usize, &str, &str); 5] = [
        (10, "1.5", "score must be in [0, 1]"),
        (1, "Truck", "unknown class `Truck`"),
        (3, "0", "box size must be positive"),
        (5, "nan", "is not finite"),
        (10, "", "no score column"),
    ];
    for (k, (field, value, want)) in cases.iter().enumerate() {
        let dir = sim_copy(env.path(), &format!("bad-{k}"));
        let file = dir.join(format!("detections/{view}/{t_us}.txt"));
        let text = std::fs::read_to_string(&file).unwrap();
        let mut lines: Vec<String> = text.lines().map(str::to_string).collect();
        let mut f: Vec<&str> = lines[1].split_whitespace().collect();
        if value.is_empty() {
            f.truncate(*field);
        } else {
            f[*field] = value;
        }
        lines[1] = f.join(" ");
        std::fs::write(&file, lines.join("\n") + "\n").unwrap();
        let out = env.run(&["ingest", dir.to_str().unwrap()]);
        assert!(!out.status.success(), "case {k} ingested");
        let err = stderr_of(&out);
        for w in [
            format!("detections/{view}/{t_us}.txt"),
            "line 2".to_string(),
            want.to_string(),
        ] {
            assert!(err.contains(&w), "case {k}: {err:?} does not name {w:?}");
        }
    }
    // A file of a frame that does not exist.
    let dir = sim_copy(env.path(), "bad-frame");
    let d = dir.join(format!("detections/{view}"));
    std::fs::rename(
        d.join(format!("{t_us}.txt")),
        d.join(format!("{}.txt", t_us + 7)),
    )
    .unwrap();
    let out = env.run(&["ingest", dir.to_str().unwrap()]);
    assert!(!out.status.success());
    let err = stderr_of(&out);
    assert!(
        err.contains(&format!("detections/{view}/{}.txt", t_us + 7))
            && err.contains("no lidar frame"),
        "{err}"
    );
    let counts = env.db_counts();
    assert!(
        counts.iter().all(|(t, n)| *n == 0 || t == "jobs"),
        "a failed ingest stored rows: {counts:?}"
    );
}

struct DirSink(std::path::PathBuf);

impl radlab_core::sim::SimSink for DirSink {
    fn write_file(&mut self, rel: &str, bytes: &[u8]) -> radlab_core::Result<()> {
        let p = self.0.join(rel);
        std::fs::create_dir_all(p.parent().expect("parent")).expect("mkdir");
        std::fs::write(p, bytes).expect("write");
        Ok(())
    }
}

/// The drive of the points test: highway seed 4 moves at about 27 m/s
/// through a 0.03 rad/s curve near t = 0.9 s (the simulator's truth).
fn points_config() -> SimConfig {
    SimConfig {
        scenario: Scenario::Highway,
        seconds: 2.0,
        seed: 4,
        tiny_lidar: true,
        ..SimConfig::default()
    }
}

/// Ground-truth `T_enu_lidar` at `t_us + dt_s` (the simulator's own rig
/// and ego trajectory).
fn truth_pose(world: &World, rig: &Rig, cfg: &SimConfig, t_us: i64, dt_s: f64) -> Isometry3<f64> {
    rig.t_enu_sensor(
        &world.ego,
        (t_us - cfg.start_time_us) as f64 * 1e-6 + dt_s,
        &rig.t_applanix_lidar,
    )
}

fn p3(p: &LidarPoint) -> Point3<f64> {
    Point3::new(p.x as f64, p.y as f64, p.z as f64)
}

/// Signed distance of an ENU point to a static obstacle's footprint
/// boundary (2-D; within the obstacle's height span).
fn obstacle_distance(world: &World, q: &Point3<f64>) -> Option<f64> {
    world
        .obstacles
        .iter()
        .filter(|o| q.z >= o.z_min_m - 0.2 && q.z <= o.z_max_m + 0.2)
        .map(|o| {
            let d = Vector2::new(q.x, q.y) - o.center_xy_m;
            let (s, c) = o.yaw_rad.sin_cos();
            let local = Vector2::new(c * d.x + s * d.y, -s * d.x + c * d.y);
            let e = Vector2::new(
                local.x.abs() - o.length_m / 2.0,
                local.y.abs() - o.width_m / 2.0,
            );
            let outside = Vector2::new(e.x.max(0.0), e.y.max(0.0)).norm();
            (outside + e.x.max(e.y).min(0.0)).abs()
        })
        .min_by(|a, b| a.total_cmp(b))
}

fn rms(v: &[f64]) -> f64 {
    (v.iter().map(|x| x * x).sum::<f64>() / v.len() as f64).sqrt()
}

fn percentile(v: &[f64], p: f64) -> f64 {
    let mut s = v.to_vec();
    s.sort_by(|a, b| a.total_cmp(b));
    s[((s.len() - 1) as f64 * p).round() as usize]
}

#[test]
fn deskewed_and_accumulated_points_match_core_and_the_simulators_truth() {
    let env = Env::new();
    let cfg = points_config();
    let dir = env.path().join("urban");
    radlab_core::sim::simulate(&cfg, &mut DirSink(dir.clone())).expect("simulate");
    let seq = ingest(&env, &dir);
    let srv = env.serve_workers(0, &[]);
    let frames = get(&srv.api(&format!("/sequences/{seq}/lidar-frames?limit=1000")));
    let frames = frames["items"].as_array().unwrap().clone();
    assert!(frames.len() >= 15, "{} frames", frames.len());
    let world = World::build(cfg.scenario, cfg.seconds, cfg.seed);
    let rig = Rig::default();
    let poses = PoseTrack::parse(
        &std::fs::read_to_string(dir.join("applanix/lidar_poses.csv")).unwrap(),
        "lidar_poses.csv",
    )
    .unwrap();

    // The frame where the ego moves fastest while turning (from the truth).
    let score = |f: &Value| {
        let t_s = (f["timestamp_us"].as_i64().unwrap() - cfg.start_time_us) as f64 * 1e-6;
        let st = world.ego.state(t_s);
        st.v_xy_mps.norm() * st.yaw_rate_radps.abs().min(0.3)
    };
    let pick = frames[2..]
        .iter()
        .max_by(|a, b| score(a).total_cmp(&score(b)))
        .unwrap()
        .clone();
    let idx = pick["idx"].as_i64().unwrap() as usize;
    let t_us = pick["timestamp_us"].as_i64().unwrap();
    let st = world.ego.state((t_us - cfg.start_time_us) as f64 * 1e-6);
    let (speed, yaw_rate) = (st.v_xy_mps.norm(), st.yaw_rate_radps);
    eprintln!("frame {idx}: ego {speed:.2} m/s, yaw rate {yaw_rate:.3} rad/s");
    assert!(
        speed > 20.0 && yaw_rate.abs() > 0.02,
        "the drive must move and turn: {speed} m/s, {yaw_rate} rad/s"
    );
    let fid = pick["id"].as_i64().unwrap();
    let pts_url = |q: &str| srv.api(&format!("/lidar-frames/{fid}/points{q}"));

    // Raw: the file as stored.
    let (st, h, raw_bytes) = get_raw(&pts_url(""));
    assert_eq!(st, 200);
    let raw = decode_lidar_bin(&raw_bytes, "raw").unwrap();
    let file = std::fs::read(dir.join(format!("lidar/{t_us}.bin"))).unwrap();
    assert_eq!(raw_bytes, file);
    assert_eq!(h["x-radlab-num-points"], raw.len().to_string().as_str());
    assert_eq!(h["x-radlab-sweeps"], "1");

    // deskew=true equals core's deskew_to_mid with the recorded pose.
    let (st, h, d_bytes) = get_raw(&pts_url("?deskew=true"));
    assert_eq!(st, 200);
    assert_eq!(h["x-radlab-deskewed"], "true");
    let deskewed = decode_lidar_bin(&d_bytes, "deskewed").unwrap();
    let pose = poses.interpolate(t_us).unwrap();
    let expect = deskew_to_mid(&raw, &pose.body_velocity_mps(), &pose.w_sensor_radps);
    assert_eq!(deskewed.len(), expect.len());
    for (a, b) in deskewed.iter().zip(&expect) {
        assert!((p3(a) - p3(b)).norm() < 1e-5, "{a:?} vs {b:?}");
        assert_eq!(
            (a.t_s, a.laser_id, a.intensity),
            (b.t_s, b.laser_id, b.intensity)
        );
    }

    // Against the truth: each point's exact place in the mid frame is
    // T_enu_lidar(mid)^-1 T_enu_lidar(t_mid + t_s) p.
    let mid_inv = truth_pose(&world, &rig, &cfg, t_us, 0.0).inverse();
    let truth: Vec<Point3<f64>> = raw
        .iter()
        .map(|p| mid_inv * truth_pose(&world, &rig, &cfg, t_us, p.t_s as f64) * p3(p))
        .collect();
    let err_raw: Vec<f64> = raw
        .iter()
        .zip(&truth)
        .map(|(p, q)| (p3(p) - q).norm())
        .collect();
    let err_desk: Vec<f64> = deskewed
        .iter()
        .zip(&truth)
        .map(|(p, q)| (p3(p) - q).norm())
        .collect();
    let (rr, rd) = (rms(&err_raw), rms(&err_desk));
    let (pr, pd) = (percentile(&err_raw, 0.99), percentile(&err_desk, 0.99));
    eprintln!("vs truth: raw rms {rr:.4} m p99 {pr:.4} m; deskewed rms {rd:.6} m p99 {pd:.6} m");
    // Raw points of the sweep's ends are off by about speed x 50 ms.
    assert!(rr > 0.01 * speed, "raw rms {rr}");
    assert!(pd < 0.02 && rd < rr / 10.0, "deskewed rms {rd}, p99 {pd}");

    // A static structure is sharper: distance of obstacle points (by the
    // truth) to the obstacle's surface, placed with the mid pose.
    let mid = truth_pose(&world, &rig, &cfg, t_us, 0.0);
    let on_obstacle: Vec<usize> = (0..raw.len())
        .filter(|&i| {
            let q = mid * truth[i];
            q.z > 0.3 && obstacle_distance(&world, &q).is_some_and(|d| d < 0.1)
        })
        .collect();
    assert!(
        on_obstacle.len() >= 30,
        "{} obstacle points",
        on_obstacle.len()
    );
    let surf = |pts: &[LidarPoint]| -> Vec<f64> {
        on_obstacle
            .iter()
            .map(|&i| obstacle_distance(&world, &(mid * p3(&pts[i]))).unwrap_or(9.0))
            .collect()
    };
    let (sr, sd) = (rms(&surf(&raw)), rms(&surf(&deskewed)));
    eprintln!(
        "{} static-obstacle points: surface distance rms raw {sr:.4} m, deskewed {sd:.4} m",
        on_obstacle.len()
    );
    // Range noise is 2 cm (core/src/sim/lidar.rs).
    assert!(sd < 0.04 && sd < sr / 3.0, "raw {sr}, deskewed {sd}");

    // sweeps=3: the three frames' points, this frame first, then newest
    // first; t_s relative to this frame; every point where the truth puts
    // it in this frame.
    let (st, h, acc_bytes) = get_raw(&pts_url("?deskew=true&sweeps=3"));
    assert_eq!(st, 200);
    let acc = decode_lidar_bin(&acc_bytes, "acc").unwrap();
    let n3: i64 = (0..3)
        .map(|k| frames[idx - k]["num_points"].as_i64().unwrap())
        .sum();
    assert_eq!(acc.len() as i64, n3);
    assert_eq!(h["x-radlab-num-points"], n3.to_string().as_str());
    assert_eq!(h["x-radlab-sweeps"], "3");
    let js = get(&pts_url("?deskew=true&sweeps=3&format=json"));
    assert_eq!(js["sweeps"], 3);
    assert_eq!(js["num_points"], n3);
    let mut offset = 0;
    let mut errs = Vec::new();
    let mut prev_surface = Vec::new();
    for k in 0..3 {
        let f = &frames[idx - k];
        let src = &js["sources"][k];
        assert_eq!(src["frame_id"], f["id"]);
        let n = src["num_points"].as_i64().unwrap() as usize;
        assert_eq!(n as i64, f["num_points"].as_i64().unwrap());
        let tk = f["timestamp_us"].as_i64().unwrap();
        let rk = decode_lidar_bin(
            &std::fs::read(dir.join(format!("lidar/{tk}.bin"))).unwrap(),
            "prev",
        )
        .unwrap();
        for (p, r) in acc[offset..offset + n].iter().zip(&rk) {
            let q = mid_inv * truth_pose(&world, &rig, &cfg, tk, r.t_s as f64) * p3(r);
            errs.push((p3(p) - q).norm());
            let dt = r.t_s as f64 + (tk - t_us) as f64 * 1e-6;
            assert!((p.t_s as f64 - dt).abs() < 1e-6, "t_s {} vs {dt}", p.t_s);
            if k > 0 {
                let w = mid * q;
                if w.z > 0.3 && obstacle_distance(&world, &w).is_some_and(|d| d < 0.1) {
                    prev_surface.push(obstacle_distance(&world, &(mid * p3(p))).unwrap());
                }
            }
        }
        offset += n;
    }
    let (ea, pa) = (rms(&errs), percentile(&errs, 0.99));
    let sp = rms(&prev_surface);
    eprintln!(
        "sweeps=3 vs truth: rms {ea:.6} m, p99 {pa:.6} m; {} previous-frame obstacle points, surface rms {sp:.4} m",
        prev_surface.len()
    );
    assert!(pa < 0.03, "accumulated p99 {pa}");
    assert!(prev_surface.len() >= 30 && sp < 0.05, "{sp}");

    // The start of the sequence has fewer sweeps; bad values name the parameter.
    let first = frames[0]["id"].as_i64().unwrap();
    let (st, h, _) = get_raw(&srv.api(&format!("/lidar-frames/{first}/points?sweeps=3")));
    assert_eq!(st, 200);
    assert_eq!(h["x-radlab-sweeps"], "1");
    assert_eq!(h["x-radlab-sweeps-requested"], "3");
    for (q, name) in [
        ("sweeps=0", "sweeps"),
        ("sweeps=11", "sweeps"),
        ("sweeps=two", "sweeps"),
        ("deskew=maybe", "deskew"),
        ("format=xml", "format"),
    ] {
        let (st, _, b) = get_raw(&pts_url(&format!("?{q}")));
        assert_eq!(st, 400, "{q}");
        let e: Value = serde_json::from_slice(&b).unwrap();
        let m = e["error"]["message"].as_str().unwrap();
        assert!(m.contains(&format!("query parameter {name}")), "{q}: {m}");
    }
    let (st, _, _) = get_raw(&srv.api("/lidar-frames/999999/points?deskew=true"));
    assert_eq!(st, 404);
    drop::<Server>(srv);
}

#[test]
fn openapi_documents_both_endpoints() {
    let env = Env::new();
    let srv = env.serve_workers(0, &[]);
    let doc = get(&srv.api("/openapi.json"));
    let post = &doc["paths"]["/api/v1/sequences/{id}/detections"]["post"];
    assert!(post["responses"]["201"].is_object(), "{post}");
    assert!(post["responses"]["409"].is_object(), "{post}");
    let points = &doc["paths"]["/api/v1/lidar-frames/{id}/points"]["get"];
    let names: Vec<&str> = points["parameters"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| p["name"].as_str().unwrap())
        .collect();
    for n in ["deskew", "sweeps", "format"] {
        assert!(names.contains(&n), "{names:?}");
    }
}
