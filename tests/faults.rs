//! Fault tests (issue 20) over the real binary on fresh databases: a label
//! run whose worker is killed with SIGKILL and stopped with SIGTERM in the
//! middle of every stage kind it runs (fuse, track, refine, transfer,
//! doppler, review-queue) ends with exactly the labels of a run that was
//! never interrupted, no failed job and no half-written version.
//!
//! (Locked and read-only databases: `tests/hardening.rs`; kill -9 of many
//! workers over 10,000 jobs: `tests/queue.rs`.)

use crate::common;

use std::collections::BTreeMap;
use std::process::{Child, Stdio};
use std::time::{Duration, Instant};

use common::{Env, sim_copy, stderr_of, stdout_json};

/// One text value (or none) of a query on `env`'s database.
fn text(env: &Env, sql: &str) -> Option<String> {
    let url = env.db_url();
    let sql = sql.to_string();
    std::thread::spawn(move || {
        tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .unwrap()
            .block_on(async move {
                let pool = radlab_store::connect(&url, 1).await.expect("open db");
                let v: Option<String> = sqlx::query_scalar(sqlx::AssertSqlSafe(sql.clone()))
                    .fetch_optional(&pool)
                    .await
                    .unwrap_or_else(|e| panic!("{sql}: {e}"));
                pool.close().await;
                v
            })
    })
    .join()
    .unwrap()
}

/// One open connection to `env`'s database, on a runtime of its own (the
/// pool is used only in the runtime that made it), for polling fast
/// enough to catch a short job while it runs.
struct Poller {
    rt: tokio::runtime::Runtime,
    pool: radlab_store::DbPool,
}

impl Poller {
    fn new(env: &Env) -> Self {
        let rt = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .unwrap();
        let pool = rt
            .block_on(radlab_store::connect(&env.db_url(), 1))
            .expect("open db");
        Poller { rt, pool }
    }

    fn text(&self, sql: &str) -> Option<String> {
        self.rt.block_on(async {
            sqlx::query_scalar(sqlx::AssertSqlSafe(sql.to_string()))
                .fetch_optional(&self.pool)
                .await
                .unwrap_or_else(|e| panic!("{sql}: {e}"))
        })
    }
}

fn ingest(env: &Env) -> i64 {
    let seq = sim_copy(env.path(), "drive");
    let v = env.run_json(&["ingest", seq.to_str().unwrap()]);
    v["sequence_id"].as_i64().unwrap()
}

fn spawn_worker(env: &Env) -> Child {
    env.command()
        .args(["worker", "--concurrency", "1"])
        .env("RADLAB_LEASE_MS", "1000")
        .env("RADLAB_POLL_MS", "10")
        .env("RADLAB_SCHEDULER_TICK_MS", "0")
        // SIGTERM releases the job in hand at its next step at once (the
        // default lets it finish for 10 s first).
        .env("RADLAB_SHUTDOWN_GRACE_MS", "0")
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("spawn radlab worker")
}

fn signal(child: &Child, sig: &str) {
    let st = std::process::Command::new("kill")
        .args([sig, &child.id().to_string()])
        .status()
        .expect("kill");
    assert!(st.success(), "kill {sig}");
}

fn wait_exit(child: &mut Child) {
    let deadline = Instant::now() + Duration::from_secs(60);
    while child.try_wait().expect("wait").is_none() {
        if Instant::now() > deadline {
            child.kill().ok();
            child.wait().ok();
            panic!("the worker did not exit");
        }
        std::thread::sleep(Duration::from_millis(10));
    }
}

/// Every published version of `sid` exported as ndjson (boxes only, no
/// ids or times), keyed by the stage of the job that wrote it (or its kind
/// for the ingested ones).
fn labels_by_stage(env: &Env, sid: i64) -> BTreeMap<String, Vec<u8>> {
    let listed = env.run(&["versions", &sid.to_string()]);
    assert!(listed.status.success(), "{}", stderr_of(&listed));
    let mut out = BTreeMap::new();
    for line in String::from_utf8_lossy(&listed.stdout).lines() {
        let v: serde_json::Value = serde_json::from_str(line).unwrap();
        let id = v["id"].as_i64().unwrap();
        let key = match v["job_id"].as_i64() {
            Some(job) => text(env, &format!("SELECT kind FROM jobs WHERE id = {job}")).unwrap(),
            None => format!("{} (no job)", v["kind"].as_str().unwrap()),
        };
        let file = env.path().join(format!("export-{id}.ndjson"));
        let o = env.run(&[
            "export",
            &id.to_string(),
            "--format",
            "ndjson",
            "--out",
            file.to_str().unwrap(),
        ]);
        assert!(o.status.success(), "{}", stderr_of(&o));
        let bytes = std::fs::read(&file).unwrap();
        assert!(
            out.insert(key.clone(), bytes).is_none(),
            "two versions of {key}"
        );
    }
    out
}

#[test]
fn sigkill_and_sigterm_during_every_stage_kind_change_no_label() {
    // The run that is never interrupted.
    let clean = Env::new();
    let sid_clean = ingest(&clean);
    let o = clean.run(&["label", &sid_clean.to_string(), "--wait"]);
    assert!(o.status.success(), "{}", stderr_of(&o));
    let want = labels_by_stage(&clean, sid_clean);
    let kinds: Vec<String> = want
        .keys()
        .filter(|k| !k.ends_with("(no job)"))
        .cloned()
        .collect();
    assert!(kinds.len() >= 5, "stages of a label run: {kinds:?}");

    // The same run, its worker signalled in the middle of every stage kind:
    // first SIGKILL (the attempt is lost, the lease runs out, the job is
    // claimed again), then SIGTERM (the job is released and claimed again).
    let env = Env::new();
    let sid = ingest(&env);
    let run = stdout_json(&env.run(&["label", &sid.to_string()]));
    assert!(run["run_id"].as_i64().is_some(), "{run}");
    let mut hits: BTreeMap<String, Vec<&str>> = BTreeMap::new();
    let poller = Poller::new(&env);
    let deadline = Instant::now() + Duration::from_secs(600);
    loop {
        let pending = env.scalar("SELECT COUNT(*) FROM jobs WHERE status IN ('queued', 'running')");
        if pending == 0 {
            break;
        }
        assert!(Instant::now() < deadline, "the run did not finish");
        let mut w = spawn_worker(&env);
        let held = format!(
            "SELECT CAST(id AS TEXT) || ' ' || kind FROM jobs WHERE status = 'running' \
             AND lease_owner LIKE 'worker-{}-%'",
            w.id()
        );
        // Follow this worker; signal it inside the first job of a kind that
        // has not yet had both signals.
        let mut sent: Option<(String, String, &str)> = None;
        let t0 = Instant::now();
        while t0.elapsed() < Duration::from_secs(120) {
            if let Some(h) = poller.text(&held) {
                let (id, kind) = h.split_once(' ').unwrap();
                let sig = match hits.get(kind).map_or(0, Vec::len) {
                    0 => Some("-KILL"),
                    1 => Some("-TERM"),
                    _ => None,
                };
                if let Some(sig) = sig {
                    signal(&w, sig);
                    sent = Some((id.to_string(), kind.to_string(), sig));
                    break;
                }
            }
            let pending = poller.text(
                "SELECT CAST(COUNT(*) AS TEXT) FROM jobs WHERE status IN ('queued', 'running')",
            );
            if pending.as_deref() == Some("0") {
                break;
            }
            std::thread::sleep(Duration::from_millis(2));
        }
        if sent.is_none() {
            signal(&w, "-TERM");
        }
        wait_exit(&mut w);
        if let Some((id, kind, sig)) = sent {
            // A SIGKILL counts when the job had not ended first (it is left
            // running with a dead lease); a SIGTERM when the worker released
            // it (queued again) rather than finishing it on the way out.
            let status = text(&env, &format!("SELECT status FROM jobs WHERE id = {id}")).unwrap();
            let landed = match sig {
                "-KILL" => status == "running",
                _ => status == "queued",
            };
            if landed {
                hits.entry(kind).or_default().push(sig);
            } else {
                eprintln!("{sig} during {kind}: the job ended {status}");
            }
        }
    }
    eprintln!("signals landed mid-job: {hits:?}");
    for k in &kinds {
        assert_eq!(
            hits.get(k).map(Vec::as_slice),
            Some(&["-KILL", "-TERM"][..]),
            "stage kind {k}: {hits:?}"
        );
    }
    assert_eq!(
        env.scalar("SELECT COUNT(*) FROM jobs WHERE status <> 'succeeded'"),
        0,
        "a job failed"
    );
    assert_eq!(
        env.scalar("SELECT COUNT(*) FROM label_versions WHERE state = 'building'"),
        0,
        "a half-written version is left"
    );
    let attempts = env.scalar("SELECT CAST(SUM(attempts) AS BIGINT) FROM jobs");
    assert!(attempts as usize > kinds.len(), "attempts {attempts}");
    let got = labels_by_stage(&env, sid);
    assert_eq!(
        got.keys().collect::<Vec<_>>(),
        want.keys().collect::<Vec<_>>()
    );
    for (k, w) in &want {
        assert!(w == &got[k], "the {k} labels differ after the faults");
    }
}
