//! The durable queue over real processes: kill -9 workers mid-job, two
//! workers on one SQLite file, idempotent label runs, cooperative cancel,
//! schedules with two workers, job validation, dependencies, diff and the
//! radlab-json export round trip.

use crate::common;

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};
use std::process::{Child, Stdio};
use std::time::{Duration, Instant};

use common::{Env, Server, sim_copy, stderr_of, stdout_json};
use rand::{Rng, SeedableRng};
use serde_json::{Value, json};

fn rt() -> tokio::runtime::Runtime {
    tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .expect("runtime")
}

/// Runs `f` with a fresh one-connection pool on `env`'s database, in one
/// runtime: a pool must not outlive the runtime its connections were made
/// in (a Postgres connection's socket belongs to that runtime's reactor;
/// using it from the next runtime fails with "Tokio context is being
/// shutdown").
fn with_pool<T, F, Fut>(env: &Env, f: F) -> T
where
    F: FnOnce(radlab_store::DbPool) -> Fut,
    Fut: std::future::Future<Output = T>,
{
    let url = env.db_url();
    rt().block_on(async move {
        let p = radlab_store::connect(&url, 1).await.expect("open db");
        let out = f(p.clone()).await;
        p.close().await;
        out
    })
}

fn scalar(env: &Env, sql: &str) -> i64 {
    env.scalar(sql)
}

fn http(url: &str) -> reqwest::Client {
    common::client_for(url)
}

fn get(url: &str) -> Value {
    rt().block_on(async {
        let r = http(url).get(url).send().await.expect("GET");
        let status = r.status();
        let v: Value = r.json().await.expect("json");
        assert!(status.is_success(), "GET {url}: {status} {v}");
        v
    })
}

fn post(url: &str, body: &Value) -> (u16, Value) {
    rt().block_on(async {
        let r = http(url).post(url).json(body).send().await.expect("POST");
        let status = r.status().as_u16();
        let text = r.text().await.expect("body");
        (
            status,
            serde_json::from_str(&text).unwrap_or(Value::String(text)),
        )
    })
}

/// Ingest a copy of the simulated drive; returns the sequence id and its
/// lidar-reference (ground truth) version.
fn ingest_sim(env: &Env) -> (i64, i64) {
    let seq = sim_copy(env.path(), "drive");
    let out = env.run(&["ingest", seq.to_str().unwrap()]);
    assert!(out.status.success(), "{}", stderr_of(&out));
    let v = stdout_json(&out);
    let version = v["label_versions"][0].as_i64().expect("a label version");
    (v["sequence_id"].as_i64().unwrap(), version)
}

/// A synthetic radlab-json document of `scans` scans with `per_scan` boxes
/// (lidar frame), imported as a `lidar-reference` version.
fn import_big(env: &Env, seq: i64, scans: usize, per_scan: usize) -> i64 {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
    let doc = json!({
        "format": "radlab-json", "version": 1, "kind": "lidar-reference", "frame": "lidar",
        "scans": (0..scans).map(|i| json!({
            "timestamp_us": 1_700_000_000_000_000i64 + i as i64 * 100_000,
            "boxes": (0..per_scan).map(|k| json!({
                "track_id": format!("t{k}"), "class": "Car",
                "x": rng.random_range(-50.0..50.0), "y": rng.random_range(-50.0..50.0), "z": 0.5,
                "yaw": rng.random_range(-3.0..3.0), "l": 4.5, "w": 1.9, "h": 1.6,
            })).collect::<Vec<_>>(),
        })).collect::<Vec<_>>(),
    });
    let file = env.path().join(format!("big-{scans}x{per_scan}.json"));
    std::fs::write(&file, serde_json::to_vec(&doc).unwrap()).unwrap();
    // Synthetic timestamps, not the drive's frames: unchecked.
    let out = env.run(&[
        "import-labels",
        &seq.to_string(),
        "--file",
        file.to_str().unwrap(),
        "--unchecked",
    ]);
    assert!(out.status.success(), "{}", stderr_of(&out));
    stdout_json(&out)["label_version_id"].as_i64().unwrap()
}

fn spawn_worker(env: &Env, concurrency: usize, extra_env: &[(&str, &str)]) -> Child {
    let mut c = env.command();
    c.args(["worker", "--concurrency", &concurrency.to_string()])
        .env("RADLAB_LEASE_MS", "1000")
        .env("RADLAB_POLL_MS", "20")
        .env("RADLAB_SCHEDULER_TICK_MS", "0")
        .stdout(Stdio::null())
        .stderr(Stdio::null());
    for (k, v) in extra_env {
        c.env(k, v);
    }
    c.spawn().expect("spawn radlab worker")
}

fn sigterm_and_wait(mut child: Child) -> std::process::ExitStatus {
    let st = std::process::Command::new("kill")
        .args(["-TERM", &child.id().to_string()])
        .status()
        .expect("kill -TERM");
    assert!(st.success());
    let deadline = Instant::now() + Duration::from_secs(30);
    loop {
        if let Some(s) = child.try_wait().expect("wait") {
            return s;
        }
        assert!(Instant::now() < deadline, "worker ignored SIGTERM");
        std::thread::sleep(Duration::from_millis(20));
    }
}

fn wait_until<F: FnMut() -> bool>(what: &str, timeout: Duration, mut f: F) {
    let deadline = Instant::now() + timeout;
    while !f() {
        assert!(Instant::now() < deadline, "timed out waiting for {what}");
        std::thread::sleep(Duration::from_millis(50));
    }
}

fn job(srv: &Server, id: i64) -> Value {
    get(&srv.api(&format!("/jobs/{id}")))
}

fn box_count(env: &Env, version: i64) -> i64 {
    scalar(
        env,
        &format!("SELECT COUNT(*) FROM label_boxes WHERE label_version_id = {version}"),
    )
}

#[test]
fn kill_9_mid_job_ten_times_loses_nothing_duplicates_nothing_leaves_no_half_version() {
    let env = Env::new();
    let (seq, _) = ingest_sim(&env);
    let source = import_big(&env, seq, 3000, 2);
    let source_boxes = box_count(&env, source);
    assert_eq!(source_boxes, 6_000);
    let srv = env.serve_workers(0, &[]);
    let versions_before = scalar(&env, "SELECT COUNT(*) FROM label_versions");
    let ids: Vec<i64> = (0..10)
        .map(|_| {
            let (st, j) = post(
                &srv.api("/jobs"),
                &json!({"kind": "clone-version", "sequence_id": seq, "max_attempts": 100,
                        "params": {"version": source, "chunk_scans": 4}}),
            );
            assert_eq!(st, 202, "{j}");
            j["id"].as_i64().unwrap()
        })
        .collect();

    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(2026);
    let mut kills_mid_job = 0;
    let mut rounds = 0;
    while kills_mid_job < 10 && rounds < 25 {
        rounds += 1;
        let mut w = spawn_worker(&env, 2, &[]);
        let holds = format!(
            "SELECT COUNT(*) FROM jobs WHERE status = 'running' AND lease_owner LIKE 'worker-{}-%'",
            w.id()
        );
        // Kill once the worker is inside a job, at a random moment of it.
        let started = Instant::now();
        while scalar(&env, &holds) == 0 && started.elapsed() < Duration::from_secs(8) {
            std::thread::sleep(Duration::from_millis(10));
        }
        std::thread::sleep(Duration::from_millis(rng.random_range(5..200)));
        let mid_job = scalar(&env, &holds) > 0;
        w.kill().expect("kill -9");
        w.wait().expect("reap");
        if mid_job {
            kills_mid_job += 1;
        }
    }
    assert_eq!(
        kills_mid_job, 10,
        "only {kills_mid_job} of {rounds} kills landed mid-job"
    );
    // A partial version may exist now, but never visibly.
    let visible: Vec<i64> = get(&srv.api(&format!("/sequences/{seq}/label-versions")))["items"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v["id"].as_i64().unwrap())
        .collect();
    for v in &visible {
        let building = scalar(
            &env,
            &format!("SELECT COUNT(*) FROM label_versions WHERE id = {v} AND state = 'building'"),
        );
        assert_eq!(building, 0, "a building version {v} was listed");
    }

    let w = spawn_worker(&env, 2, &[]);
    wait_until("all ten jobs to succeed", Duration::from_secs(180), || {
        let states: Vec<Value> = ids.iter().map(|&id| job(&srv, id)).collect();
        if let Some(f) = states
            .iter()
            .find(|j| j["status"] == "failed" || j["status"] == "cancelled")
        {
            panic!("a job ended without success: {f}");
        }
        states.iter().all(|j| j["status"] == "succeeded")
    });
    let st = sigterm_and_wait(w);
    assert!(st.success(), "worker exit {st:?}");

    let mut made = BTreeSet::new();
    for &id in &ids {
        let j = job(&srv, id);
        assert_eq!(j["status"], "succeeded", "{j}");
        let n = scalar(
            &env,
            &format!("SELECT COUNT(*) FROM label_versions WHERE job_id = {id}"),
        );
        assert_eq!(n, 1, "job {id} left {n} versions");
        let v = j["result"]["label_version_id"].as_i64().unwrap();
        assert!(made.insert(v));
        assert_eq!(box_count(&env, v), source_boxes, "version {v} is not whole");
        let lv = get(&srv.api(&format!("/label-versions/{v}")));
        assert_eq!(lv["stats"]["num_boxes"], source_boxes);
        assert_eq!(lv["parents"], json!([source]));
        assert_eq!(lv["job_id"], id);
    }
    assert_eq!(
        scalar(
            &env,
            "SELECT COUNT(*) FROM label_versions WHERE state = 'building'"
        ),
        0
    );
    assert_eq!(
        scalar(&env, "SELECT COUNT(*) FROM label_versions"),
        versions_before + 10
    );
    let attempts = scalar(&env, "SELECT CAST(SUM(attempts) AS BIGINT) FROM jobs");
    assert!(
        attempts > 10,
        "the kills cost no retries? attempts {attempts}"
    );
}

#[test]
fn two_worker_processes_work_off_1000_jobs_each_exactly_once() {
    let env = Env::new();
    let srv = env.serve_workers(0, &[]);
    rt().block_on(async {
        let c = srv.client();
        for i in 0..1000 {
            let r = c
                .post(srv.api("/jobs"))
                .json(&json!({"kind": "noop", "params": {}, "idempotency_key": format!("n{i}")}))
                .send()
                .await
                .unwrap();
            assert_eq!(r.status().as_u16(), 202);
        }
    });
    assert_eq!(scalar(&env, "SELECT COUNT(*) FROM jobs"), 1000);
    let a = spawn_worker(&env, 4, &[]);
    let b = spawn_worker(&env, 4, &[]);
    wait_until("1000 jobs done", Duration::from_secs(90), || {
        scalar(&env, "SELECT COUNT(*) FROM jobs WHERE status = 'succeeded'") == 1000
    });
    assert!(sigterm_and_wait(a).success());
    assert!(sigterm_and_wait(b).success());
    assert_eq!(scalar(&env, "SELECT COUNT(*) FROM jobs"), 1000);
    assert_eq!(
        scalar(
            &env,
            "SELECT COUNT(*) FROM jobs WHERE status = 'succeeded' AND attempts = 1"
        ),
        1000,
        "a job was claimed twice"
    );
    let worker = if common::on_postgres() {
        "CAST(result_json AS json)->>'worker'"
    } else {
        "json_extract(result_json, '$.worker')"
    };
    let per_worker: Vec<(String, i64)> = with_pool(&env, |p| async move {
        sqlx::query_as(sqlx::AssertSqlSafe(format!(
            "SELECT {worker}, COUNT(*) FROM jobs GROUP BY 1 ORDER BY 1"
        )))
        .fetch_all(&p)
        .await
        .unwrap()
    });
    assert_eq!(per_worker.len(), 2, "{per_worker:?}");
    assert_eq!(per_worker.iter().map(|w| w.1).sum::<i64>(), 1000);
    assert!(per_worker.iter().all(|w| w.1 > 0), "{per_worker:?}");
}

#[test]
fn a_label_run_posted_twice_with_one_key_is_created_once() {
    let env = Env::new();
    let (seq, reference) = ingest_sim(&env);
    let srv = env.serve_workers(1, &[("RADLAB_POLL_MS", "20")]);
    let url = srv.api(&format!("/sequences/{seq}/label-runs"));
    // An unknown stage: a clear 400 naming it.
    let (st, e) = post(&url, &json!({"stages": ["frobnicate"]}));
    assert_eq!(st, 400, "{e}");
    assert!(
        e["error"]["message"]
            .as_str()
            .unwrap()
            .contains("stages[0]"),
        "{e}"
    );
    let (st, e) = post(&url, &json!({"stages": ["review-copy", "frobnicate"]}));
    assert_eq!(st, 400, "{e}");
    assert!(
        e["error"]["message"]
            .as_str()
            .unwrap()
            .contains("stages[1]"),
        "{e}"
    );

    let body = json!({"stages": ["review-copy"], "idempotency_key": "nightly-1"});
    let (st1, first) = post(&url, &body);
    let (st2, second) = post(&url, &body);
    assert_eq!((st1, st2), (202, 202), "{first} {second}");
    assert_eq!(first["run_id"], second["run_id"]);
    let ids = |v: &Value| -> Vec<i64> {
        v["jobs"]
            .as_array()
            .unwrap()
            .iter()
            .map(|j| j["id"].as_i64().unwrap())
            .collect()
    };
    assert_eq!(ids(&first), ids(&second));
    assert_eq!(ids(&first).len(), 1);
    assert_eq!(scalar(&env, "SELECT COUNT(*) FROM label_runs"), 1);
    assert_eq!(
        scalar(&env, "SELECT COUNT(*) FROM jobs WHERE run_id IS NOT NULL"),
        1
    );
    let jid = ids(&first)[0];
    wait_until("the run's job", Duration::from_secs(30), || {
        job(&srv, jid)["status"] == "succeeded"
    });
    let made = job(&srv, jid)["result"]["label_version_id"]
        .as_i64()
        .unwrap();
    let v = get(&srv.api(&format!("/label-versions/{made}")));
    assert_eq!(v["kind"], "manual");
    assert_eq!(v["parents"], json!([reference]));
    // The CLI with --wait on the same key prints the same run's versions.
    let out = env.run(&[
        "label",
        &seq.to_string(),
        "--stages",
        "review-copy",
        "--wait",
        "--idempotency-key",
        "nightly-1",
    ]);
    assert!(out.status.success(), "{}", stderr_of(&out));
    let o = stdout_json(&out);
    assert_eq!(o["run_id"], first["run_id"]);
    assert_eq!(o["versions"]["manual"], made);
    assert_eq!(scalar(&env, "SELECT COUNT(*) FROM label_runs"), 1);
}

#[test]
fn a_cancelled_running_job_stops_within_one_step_and_its_output_never_shows() {
    let env = Env::new();
    let (seq, _) = ingest_sim(&env);
    let source = import_big(&env, seq, 12000, 1);
    let srv = env.serve_workers(1, &[("RADLAB_POLL_MS", "20")]);
    let boxes_before = scalar(&env, "SELECT COUNT(*) FROM label_boxes");
    let (st, j) = post(
        &srv.api("/jobs"),
        &json!({"kind": "clone-version", "sequence_id": seq, "params": {"version": source, "chunk_scans": 4}}),
    );
    assert_eq!(st, 202, "{j}");
    let id = j["id"].as_i64().unwrap();
    wait_until("the copy to be under way", Duration::from_secs(30), || {
        let j = job(&srv, id);
        j["status"] == "running" && j["progress"].as_f64().unwrap() > 0.02
    });
    // Partial output exists only as an invisible building version.
    let building = scalar(
        &env,
        &format!("SELECT COUNT(*) FROM label_versions WHERE job_id = {id} AND state = 'building'"),
    );
    assert_eq!(building, 1);
    let listed = get(&srv.api(&format!("/sequences/{seq}/label-versions")))["items"].clone();
    assert!(listed.as_array().unwrap().iter().all(|v| v["job_id"] != id));
    let p_before = job(&srv, id)["progress"].as_f64().unwrap();
    let (st, c) = post(&srv.api(&format!("/jobs/{id}/cancel")), &json!({}));
    assert_eq!(st, 200, "{c}");
    wait_until("the job to stop", Duration::from_secs(20), || {
        job(&srv, id)["status"] == "cancelled"
    });
    let j = job(&srv, id);
    let msg = j["message"].as_str().unwrap().to_string();
    // "cancelled at progress P (copying chunk K of N)": it stopped at its
    // next step: far from the end, not after running on.
    let k_of_n: Vec<f64> = msg
        .rsplit("chunk ")
        .next()
        .unwrap()
        .trim_end_matches(')')
        .split(" of ")
        .map(|s| s.trim().parse().unwrap())
        .collect();
    assert_eq!(k_of_n.len(), 2, "{msg}");
    assert!(
        k_of_n[0] / k_of_n[1] >= p_before,
        "{msg} vs progress {p_before}"
    );
    assert!(k_of_n[0] < k_of_n[1], "ran to the end: {msg}");
    assert!(j["result"].is_null());
    assert_eq!(
        scalar(
            &env,
            &format!("SELECT COUNT(*) FROM label_versions WHERE job_id = {id}")
        ),
        0,
        "partial output left behind"
    );
    assert_eq!(
        scalar(&env, "SELECT COUNT(*) FROM label_boxes"),
        boxes_before
    );
}

#[test]
fn a_two_second_schedule_with_two_workers_fires_once_per_period() {
    let env = Env::new();
    let (seq, _) = ingest_sim(&env);
    let srv = env.serve_workers(0, &[]);
    let (st, s) = post(
        &srv.api("/schedules"),
        &json!({"cron": "*/2 * * * * *", "sequences": [seq], "stages": ["review-copy"]}),
    );
    assert_eq!(st, 201, "{s}");
    let sid = s["id"].as_i64().unwrap();
    let tick = [("RADLAB_SCHEDULER_TICK_MS", "50")];
    let a = spawn_worker(&env, 1, &tick);
    let b = spawn_worker(&env, 1, &tick);
    std::thread::sleep(Duration::from_millis(9_000));
    let del = rt().block_on(async {
        let d = srv
            .client()
            .delete(srv.api(&format!("/schedules/{sid}")))
            .send()
            .await
            .unwrap();
        d.status().as_u16()
    });
    // Read the fires before the delete cascaded them away: from the runs.
    assert_eq!(del, 204);
    assert!(sigterm_and_wait(a).success());
    assert!(sigterm_and_wait(b).success());
    let runs: Vec<(i64, String)> = with_pool(&env, |p| async move {
        sqlx::query_as(
            "SELECT id, idempotency_key FROM label_runs WHERE schedule_id = $1 ORDER BY id",
        )
        .bind(sid)
        .fetch_all(&p)
        .await
        .unwrap()
    });
    // Keys are schedule:<id>:cron:<fire_us>:seq:<seq>.
    let fires: Vec<i64> = runs
        .iter()
        .map(|(_, k)| k.split(':').nth(3).unwrap().parse().unwrap())
        .collect();
    let unique: BTreeSet<i64> = fires.iter().copied().collect();
    assert_eq!(
        unique.len(),
        fires.len(),
        "an occurrence fired twice: {fires:?}"
    );
    assert!(
        (3..=5).contains(&fires.len()),
        "{} fires in 9 s: {fires:?}",
        fires.len()
    );
    for w in fires.windows(2) {
        assert_eq!(
            w[1] - w[0],
            2_000_000,
            "a period was skipped or doubled: {fires:?}"
        );
    }
    for f in &fires {
        assert_eq!(f % 2_000_000, 0, "fire at {f} is not on the cron grid");
    }
}

#[test]
fn unknown_kinds_and_malformed_params_are_400_naming_the_field() {
    let env = Env::new();
    let srv = env.serve_workers(0, &[]);
    for (body, field) in [
        (json!({"kind": "frobnicate"}), "kind"),
        (json!({"params": {}}), "kind"),
        (
            json!({"kind": "clone-version", "params": {}}),
            "params.version",
        ),
        (
            json!({"kind": "clone-version", "params": {"version": "seven"}}),
            "params.version",
        ),
        (
            json!({"kind": "clone-version", "params": {"version": 1, "chunk_scans": 0}}),
            "params.chunk_scans",
        ),
        (
            json!({"kind": "noop", "params": {"bogus": 1}}),
            "params.bogus",
        ),
        (json!({"kind": "noop", "params": [1, 2]}), "params"),
        (
            json!({"kind": "ingest", "params": {"path": 5}}),
            "params.path",
        ),
        (json!({"kind": "noop", "max_attempts": 0}), "max_attempts"),
        (
            json!({"kind": "noop", "depends_on": [424242]}),
            "depends_on[0]",
        ),
        (json!({"kind": "noop", "colour": "red"}), "colour"),
    ] {
        let (st, e) = post(&srv.api("/jobs"), &body);
        assert_eq!(st, 400, "{body} -> {e}");
        let m = e["error"]["message"].as_str().unwrap();
        assert!(
            m.contains(field),
            "{body}: message {m:?} does not name {field}"
        );
    }
    let (st, e) = post(
        &srv.api("/schedules"),
        &json!({"cron": "every tuesday", "sequences": [1], "stages": ["review-copy"]}),
    );
    assert_eq!(st, 400, "{e}");
    assert!(
        e["error"]["message"].as_str().unwrap().contains("cron"),
        "{e}"
    );
    assert_eq!(scalar(&env, "SELECT COUNT(*) FROM jobs"), 0);
}

#[test]
fn a_failed_dependency_fails_its_dependants_with_the_reason() {
    let env = Env::new();
    let srv = env.serve_workers(1, &[("RADLAB_POLL_MS", "20")]);
    let (_, a) = post(
        &srv.api("/jobs"),
        &json!({"kind": "noop", "params": {"sleep_ms": 300}}),
    );
    let (_, bad) = post(
        &srv.api("/jobs"),
        &json!({"kind": "clone-version", "params": {"version": 999999}, "depends_on": [a["id"]]}),
    );
    let (_, after_bad) = post(
        &srv.api("/jobs"),
        &json!({"kind": "noop", "depends_on": [bad["id"]]}),
    );
    let (_, chain) = post(
        &srv.api("/jobs"),
        &json!({"kind": "noop", "depends_on": [after_bad["id"]]}),
    );
    let (_, after_a) = post(
        &srv.api("/jobs"),
        &json!({"kind": "noop", "depends_on": [a["id"]]}),
    );
    let id = |v: &Value| v["id"].as_i64().unwrap();
    wait_until("the DAG to settle", Duration::from_secs(30), || {
        [&a, &bad, &after_bad, &chain, &after_a].iter().all(|j| {
            matches!(
                job(&srv, id(j))["status"].as_str(),
                Some("succeeded" | "failed")
            )
        })
    });
    assert_eq!(job(&srv, id(&a))["status"], "succeeded");
    assert_eq!(job(&srv, id(&after_a))["status"], "succeeded");
    let b = job(&srv, id(&bad));
    assert_eq!(b["status"], "failed");
    assert!(b["error"].as_str().unwrap().contains("999999"), "{b}");
    assert_eq!(b["attempts"], 1, "a bad parameter is not retried");
    for j in [&after_bad, &chain] {
        let j = job(&srv, id(j));
        assert_eq!(j["status"], "failed");
        assert_eq!(j["attempts"], 0, "a dependant must never start");
        let e = j["error"].as_str().unwrap();
        assert!(
            e.contains(&format!("dependency job {}", id(&bad)))
                || e.contains(&format!("dependency job {}", id(&after_bad))),
            "{e}"
        );
        assert!(e.contains("999999"), "the reason travels: {e}");
    }
}

fn normalise_id(bytes: &[u8]) -> String {
    let s = String::from_utf8(bytes.to_vec()).unwrap();
    let start = s.find("\"label_version_id\":").expect("id field") + "\"label_version_id\":".len();
    let end = start + s[start..].find(',').unwrap();
    format!("{}{}{}", &s[..start], "ID", &s[end..])
}

#[test]
fn radlab_json_export_import_export_is_byte_identical() {
    let env = Env::new();
    let (seq, reference) = ingest_sim(&env);
    let a = env.path().join("a.json");
    let out = env.run(&[
        "export",
        &reference.to_string(),
        "--out",
        a.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", stderr_of(&out));
    let out = env.run(&[
        "import-labels",
        &seq.to_string(),
        "--file",
        a.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", stderr_of(&out));
    let again = stdout_json(&out)["label_version_id"].as_i64().unwrap();
    assert_ne!(again, reference);
    let b = env.path().join("b.json");
    let out = env.run(&["export", &again.to_string(), "--out", b.to_str().unwrap()]);
    assert!(out.status.success(), "{}", stderr_of(&out));
    let (ba, bb) = (std::fs::read(&a).unwrap(), std::fs::read(&b).unwrap());
    assert!(ba.len() > 1000);
    // Identical except the one field that names the version itself.
    assert_eq!(normalise_id(&ba), normalise_id(&bb));
    // The streamed HTTP export is the same bytes as the CLI's, and as the
    // whole-document serialisation.
    let srv = env.serve_workers(0, &[]);
    let http_bytes = rt().block_on(async {
        srv.client()
            .get(srv.api(&format!("/label-versions/{reference}/export")))
            .send()
            .await
            .unwrap()
            .bytes()
            .await
            .unwrap()
    });
    assert_eq!(&http_bytes[..], &ba[..]);
    let doc = radlab_core::labels::LabelDocument::from_json_slice(&ba, "a.json").unwrap();
    assert_eq!(serde_json::to_vec(&doc).unwrap(), ba);
    assert!(
        doc.scans
            .windows(2)
            .all(|w| w[0].timestamp_us < w[1].timestamp_us)
    );
}

#[test]
fn diff_reports_added_removed_and_moved_boxes() {
    let env = Env::new();
    let (seq, reference) = ingest_sim(&env);
    let a = env.path().join("a.json");
    assert!(
        env.run(&[
            "export",
            &reference.to_string(),
            "--out",
            a.to_str().unwrap()
        ])
        .status
        .success()
    );
    let mut doc: Value = serde_json::from_slice(&std::fs::read(&a).unwrap()).unwrap();
    let scans = doc["scans"].as_array_mut().unwrap();
    let busy = scans
        .iter()
        .position(|s| s["boxes"].as_array().unwrap().len() >= 2)
        .expect("a scan with 2 boxes");
    let boxes = scans[busy]["boxes"].as_array_mut().unwrap();
    let moved_x = boxes[0]["x"].as_f64().unwrap() + 2.0;
    boxes[0]["x"] = json!(moved_x);
    boxes.remove(1);
    boxes.push(json!({"class": "Car", "x": 500.0, "y": 500.0, "yaw": 0.0, "l": 4.0, "w": 2.0}));
    let total: usize = scans
        .iter()
        .map(|s| s["boxes"].as_array().unwrap().len())
        .sum();
    let b = env.path().join("b.json");
    std::fs::write(&b, serde_json::to_vec(&doc).unwrap()).unwrap();
    let out = env.run(&[
        "import-labels",
        &seq.to_string(),
        "--file",
        b.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", stderr_of(&out));
    let edited = stdout_json(&out)["label_version_id"].as_i64().unwrap();
    let srv = env.serve_workers(0, &[]);
    let d = get(&srv.api(&format!("/label-versions/{reference}/diff/{edited}")));
    assert_eq!(d["num_moved"], 1, "{d}");
    assert_eq!(d["num_removed"], 1, "{d}");
    assert_eq!(d["num_added"], 1, "{d}");
    assert_eq!(
        d["num_unchanged"].as_u64().unwrap() as usize,
        total - 2,
        "{d}"
    );
    assert!((d["moved"][0]["distance_m"].as_f64().unwrap() - 2.0).abs() < 1e-9);
    assert_eq!(d["added"][0]["box"]["x"], 500.0);
    let same = get(&srv.api(&format!("/label-versions/{reference}/diff/{reference}")));
    assert_eq!(
        (
            same["num_added"].as_u64(),
            same["num_removed"].as_u64(),
            same["num_moved"].as_u64()
        ),
        (Some(0), Some(0), Some(0))
    );
}

#[allow(dead_code)]
fn unused(_: &Path, _: PathBuf, _: BTreeMap<(), ()>) {}

/// The scale-out guarantee: four worker processes drain 10,000 jobs, each
/// exactly once, while a worker is killed with SIGKILL ten times mid-run
/// (and started again). On Postgres (`RADLAB_TEST_DB=postgres`) the claims
/// race for rows with `FOR UPDATE SKIP LOCKED`; on SQLite they serialise.
#[test]
fn four_worker_processes_drain_10000_jobs_exactly_once_through_ten_kill_9s() {
    const N: i64 = 10_000;
    let env = Env::new();
    let (url, data) = (env.db_url(), env.path().join("radlab-data"));
    rt().block_on(async {
        let store = radlab_store::Store::open(&url, &data).await.unwrap();
        let mut tx = store.pool.begin().await.unwrap();
        for _ in 0..N {
            // 25 ms a job: 16 slots need at least 15.6 s for the queue,
            // so all ten kills (about 6 s) fall mid-run even on Postgres,
            // whose claims are fast (at 10 ms the queue could drain before
            // the last kills, which then found nothing in hand).
            let job = radlab_store::jobs::NewJob::new("noop", json!({"sleep_ms": 25}));
            radlab_store::jobs::enqueue_in(&mut tx, &job).await.unwrap();
        }
        tx.commit().await.unwrap();
        store.pool.close().await;
    });
    let cfg = [("RADLAB_LEASE_MS", "3000")];
    let mut workers: Vec<Child> = (0..4).map(|_| spawn_worker(&env, 4, &cfg)).collect();
    let mut killed_with_jobs_in_hand = 0;
    for k in 0..10 {
        std::thread::sleep(Duration::from_millis(600));
        let victim = &mut workers[k % 4];
        let holds = scalar(
            &env,
            &format!(
                "SELECT COUNT(*) FROM jobs WHERE status = 'running' AND lease_owner LIKE 'worker-{}-%'",
                victim.id()
            ),
        );
        killed_with_jobs_in_hand += i64::from(holds > 0);
        victim.kill().expect("kill -9");
        victim.wait().expect("reap");
        *victim = spawn_worker(&env, 4, &cfg);
    }
    wait_until("10,000 jobs done", Duration::from_secs(600), || {
        scalar(
            &env,
            "SELECT COUNT(*) FROM jobs WHERE status IN ('queued', 'running')",
        ) == 0
    });
    for w in workers {
        assert!(sigterm_and_wait(w).success());
    }
    assert_eq!(
        scalar(&env, "SELECT COUNT(*) FROM jobs"),
        N,
        "jobs appeared or vanished"
    );
    assert_eq!(
        scalar(&env, "SELECT COUNT(*) FROM jobs WHERE status = 'succeeded'"),
        N,
        "a job was lost (failed: {})",
        scalar(
            &env,
            "SELECT COUNT(*) FROM jobs WHERE status <> 'succeeded'"
        )
    );
    // Each success was recorded once, by the lease holder. Claims beyond
    // one per job come from the kills (at most 4 jobs in hand each, which
    // may be hit again) and from leases that ran out on a loaded machine:
    // a handful, not a job taken twice at once on every claim.
    let extra_claims = scalar(&env, "SELECT CAST(SUM(attempts) AS BIGINT) FROM jobs") - N;
    assert!(
        (0..=10 * 4 * 2).contains(&extra_claims),
        "{extra_claims} claims beyond one per job after 10 kills of 4-job workers"
    );
    assert!(killed_with_jobs_in_hand >= 5, "the kills missed the run");
    eprintln!(
        "10 kills (≥{killed_with_jobs_in_hand} mid-run): {extra_claims} jobs re-claimed after a lost lease"
    );
}
