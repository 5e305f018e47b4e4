//! Typed stage configs through the real binary: refused when posted (CLI
//! `--set`, label runs, schedules, jobs), recorded in the versions'
//! provenance, followed by the transfer stage, and reused when nothing
//! changed.

use crate::common;

use common::{Env, stderr_of};
use serde_json::{Value, json};

fn versions(env: &Env, sid: i64) -> Vec<Value> {
    let out = env.run(&["versions", &sid.to_string()]);
    assert!(out.status.success(), "{}", stderr_of(&out));
    String::from_utf8_lossy(&out.stdout)
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect()
}

fn export(env: &Env, v: i64) -> Value {
    let path = env.path().join(format!("export-{v}.json"));
    env.run_json(&["export", &v.to_string(), "--out", path.to_str().unwrap()]);
    serde_json::from_slice(&std::fs::read(path).unwrap()).unwrap()
}

#[test]
fn configs_are_recorded_followed_and_reused() {
    let env = Env::new();
    let (_dir, sid) = env.ingest_sim();
    let sid_s = sid.to_string();
    let stages = "fuse,track,refine,transfer";

    let first = env.run_json(&["label", &sid_s, "--stages", stages, "--wait"]);
    let v = &first["versions"];
    let (fused, tracks, refined, radar) = (
        v["lidar-fused"].as_i64().unwrap(),
        v["lidar-tracks"].as_i64().unwrap(),
        v["lidar-refined"].as_i64().unwrap(),
        v["radar"].as_i64().unwrap(),
    );
    let n_before = versions(&env, sid).len();

    // Provenance: the resolved config with the paper's defaults.
    let all = versions(&env, sid);
    let refine_v = all.iter().find(|x| x["id"] == refined).unwrap();
    assert_eq!(refine_v["params"]["job_kind"], "refine");
    assert_eq!(refine_v["params"]["inputs"], json!([tracks]));
    assert!(refine_v["params"]["config"]["config"]["qc_diag"].is_array());
    assert!(refine_v["params"]["fingerprint"].is_string());
    let transfer_v = all.iter().find(|x| x["id"] == radar).unwrap();
    assert_eq!(transfer_v["params"]["config"]["method"], "t-star");

    // The same run again reuses every stage: no new version.
    let again = env.run_json(&["label", &sid_s, "--stages", stages, "--wait"]);
    assert_eq!(again["versions"], first["versions"]);
    assert_eq!(versions(&env, sid).len(), n_before, "a rerun wrote copies");

    // A changed refine parameter: fuse and track are reused, refine and
    // transfer recomputed, and the transfer follows the new trajectories.
    let changed = env.run_json(&[
        "label",
        &sid_s,
        "--stages",
        stages,
        "--wait",
        "--set",
        "refine.config.sigma_position_m=[2.0,2.0,2.0]",
        "--set",
        "refine.config.max_iterations=1",
    ]);
    let c = &changed["versions"];
    assert_eq!(c["lidar-fused"], fused);
    assert_eq!(c["lidar-tracks"], tracks);
    let refined2 = c["lidar-refined"].as_i64().unwrap();
    let radar2 = c["radar"].as_i64().unwrap();
    assert_ne!(refined2, refined);
    assert_ne!(radar2, radar);
    let all = versions(&env, sid);
    let r2 = all.iter().find(|x| x["id"] == refined2).unwrap();
    assert_eq!(r2["params"]["config"]["config"]["max_iterations"], 1);
    let (a, b) = (export(&env, radar), export(&env, radar2));
    let boxes = |d: &Value| -> Vec<Value> {
        d["scans"]
            .as_array()
            .unwrap()
            .iter()
            .flat_map(|s| s["boxes"].as_array().unwrap().clone())
            .collect()
    };
    assert!(!boxes(&a).is_empty());
    assert_ne!(
        boxes(&a),
        boxes(&b),
        "the transfer ignored the refine stage's changed config"
    );

    // The nearest-frame baseline is a transfer parameter.
    let nf = env.run_json(&[
        "label",
        &sid_s,
        "--stages",
        "transfer",
        "--wait",
        "--set",
        "transfer.method=nearest-frame",
    ]);
    assert_ne!(nf["versions"]["radar"], radar2);
}

#[test]
fn bad_stage_params_are_refused_when_posted() {
    let env = Env::new();
    let (_dir, sid) = env.ingest_sim();
    let sid_s = sid.to_string();
    let before = env.db_counts();
    for (set, field) in [
        ("fuse.method=nearest-frame", "method"),
        ("transfer.method=bogus", "params.transfer.method"),
        ("doppler.buffer_m=-5", "params.doppler.buffer_m"),
        ("refine.config.no_such_key=1", "no_such_key"),
        ("fuse.kbf.radius_m=-1", "params.fuse.kbf.radius_m"),
    ] {
        let out = env.run(&["label", &sid_s, "--set", set]);
        assert!(!out.status.success(), "--set {set} was accepted");
        let err = stderr_of(&out);
        assert!(err.contains(field), "--set {set}: {err}");
    }
    let out = env.run(&["label", &sid_s, "--stages", "fuse,bogus"]);
    assert!(stderr_of(&out).contains("stages[1]"), "{}", stderr_of(&out));
    assert_eq!(env.db_counts(), before, "a refused run wrote rows");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bad_params_are_refused_over_http_naming_the_field() {
    let env = Env::new();
    let (_dir, sid) = env.ingest_sim();
    let server = env.serve_workers(0, &[]);
    let client = server.client();
    let url = env.db_url();
    let counts = move || common::db_counts_url(&url);
    let before = counts();
    let cases = [
        (
            "/jobs",
            json!({"kind": "fuse", "sequence_id": sid, "params": {"method": "nearest-frame"}}),
            "method",
        ),
        (
            "/jobs",
            json!({"kind": "fuse", "params": {}}),
            "sequence_id",
        ),
        (
            "/jobs",
            json!({"kind": "track-radar", "sequence_id": sid, "params": {"prior": "psychic"}}),
            "params.prior",
        ),
        (
            &format!("/sequences/{sid}/label-runs") as &str,
            json!({"params": {"transfer": {"method": "bogus"}}}),
            "params.transfer.method",
        ),
        (
            &format!("/sequences/{sid}/label-runs"),
            json!({"params": {"doppler": {"buffer_m": -5}}}),
            "params.doppler.buffer_m",
        ),
        (
            &format!("/sequences/{sid}/label-runs"),
            json!({"stages": []}),
            "stages",
        ),
        (
            "/schedules",
            json!({"cron": "0 0 * * *", "sequences": [sid], "stages": ["fuse"],
                   "params": {"fuse": {"kbf": {"no_such_key": 1}}}}),
            "no_such_key",
        ),
    ];
    for (path, body, field) in cases {
        let r = client
            .post(server.api(path))
            .json(&body)
            .send()
            .await
            .unwrap();
        let status = r.status().as_u16();
        let v: Value = r.json().await.unwrap_or(Value::Null);
        assert_eq!(status, 400, "{path} {body}: {v}");
        let msg = v["error"]["message"].as_str().unwrap_or_default();
        assert!(msg.contains(field), "{path} {body}: {v}");
    }
    assert_eq!(counts(), before, "a refused request wrote rows");
}
