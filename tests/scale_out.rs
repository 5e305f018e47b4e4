//! Scale-out (issue 19): the same binary on PostgreSQL with blobs in an
//! S3-compatible object store gives the same labels as on SQLite with local
//! blobs, and `radlab migrate-db` moves a deployment between the two
//! without losing a row or changing an export.
//!
//! Needs the local PostgreSQL server (`RADLAB_TEST_PG`) and, for the object
//! store, moto's S3 server from the test virtualenv (`RADLAB_TEST_PYTHON`,
//! set by `scripts/test.sh`).

use crate::common;

use std::collections::BTreeMap;
use std::net::TcpListener;
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use common::{Env, db_counts_url, stderr_of, stdout_json};

/// moto's S3 server on a free loopback port, killed on drop.
struct S3 {
    child: Child,
    endpoint: String,
}

impl Drop for S3 {
    fn drop(&mut self) {
        self.child.kill().ok();
        self.child.wait().ok();
    }
}

fn free_port() -> u16 {
    TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

fn rt() -> tokio::runtime::Runtime {
    tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .unwrap()
}

fn start_s3(bucket: &str) -> S3 {
    let port = free_port();
    let child = Command::new(common::python())
        .args([
            "-m",
            "moto.server",
            "-H",
            "127.0.0.1",
            "-p",
            &port.to_string(),
        ])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("start moto's S3 server (pip install 'moto[server]')");
    let endpoint = format!("http://127.0.0.1:{port}");
    let s3 = S3 { child, endpoint };
    let deadline = Instant::now() + Duration::from_secs(60);
    rt().block_on(async {
        let c = reqwest::Client::new();
        loop {
            // Creating the bucket is also the readiness probe.
            match c.put(format!("{}/{bucket}", s3.endpoint)).send().await {
                Ok(r) if r.status().is_success() => break,
                _ if Instant::now() < deadline => {
                    tokio::time::sleep(Duration::from_millis(200)).await
                }
                Ok(r) => panic!("creating bucket {bucket}: {}", r.status()),
                Err(e) => panic!("moto never came up on {}: {e}", s3.endpoint),
            }
        }
    });
    s3
}

/// The keys stored in `bucket` below `prefix`.
fn s3_keys(s3: &S3, bucket: &str, prefix: &str) -> Vec<String> {
    let body = rt().block_on(async {
        reqwest::Client::new()
            .get(format!(
                "{}/{bucket}?list-type=2&prefix={prefix}",
                s3.endpoint
            ))
            .send()
            .await
            .unwrap()
            .text()
            .await
            .unwrap()
    });
    body.split("<Key>")
        .skip(1)
        .filter_map(|s| s.split("</Key>").next())
        .map(str::to_string)
        .collect()
}

fn s3_env<'a>(s3: &'a S3, blobs: &'a str) -> Vec<(&'static str, &'a str)> {
    vec![
        ("RADLAB_BLOBS", blobs),
        ("AWS_ENDPOINT", s3.endpoint.as_str()),
        ("AWS_ALLOW_HTTP", "true"),
        ("AWS_ACCESS_KEY_ID", "testing"),
        ("AWS_SECRET_ACCESS_KEY", "testing"),
        ("AWS_REGION", "us-east-1"),
    ]
}

fn run(env: &Env, extra: &[(&str, &str)], args: &[&str]) -> serde_json::Value {
    let mut c = env.command();
    for (k, v) in extra {
        c.env(k, v);
    }
    let out = c.args(args).output().expect("run radlab");
    assert!(out.status.success(), "radlab {args:?}: {}", stderr_of(&out));
    stdout_json(&out)
}

/// Every label version's id and its export in each format that carries
/// only labels (no creation times).
fn exports(env: &Env, extra: &[(&str, &str)], sid: i64, out: &Path) -> BTreeMap<String, Vec<u8>> {
    let mut c = env.command();
    for (k, v) in extra {
        c.env(k, v);
    }
    let listed = c.args(["versions", &sid.to_string()]).output().unwrap();
    assert!(listed.status.success(), "{}", stderr_of(&listed));
    // Every published version (drafts do not export).
    let ids: Vec<i64> = String::from_utf8_lossy(&listed.stdout)
        .lines()
        .map(|l| serde_json::from_str::<serde_json::Value>(l).unwrap())
        .filter(|v| v["edit_state"] != "draft" && v["state"] != "draft")
        .map(|v| v["id"].as_i64().unwrap())
        .collect();
    assert!(ids.len() >= 6, "a label run leaves its versions: {ids:?}");
    std::fs::create_dir_all(out).unwrap();
    let mut got = BTreeMap::new();
    for id in ids {
        for format in ["ndjson", "radlab-json"] {
            let file = out.join(format!("{id}.{format}"));
            run(
                env,
                extra,
                &[
                    "export",
                    &id.to_string(),
                    "--format",
                    format,
                    "--out",
                    file.to_str().unwrap(),
                ],
            );
            let mut bytes = std::fs::read(&file).unwrap();
            if format == "radlab-json" {
                // The document's provenance carries its creation time.
                let mut v: serde_json::Value = serde_json::from_slice(&bytes).unwrap();
                strip_times(&mut v);
                bytes = serde_json::to_vec(&v).unwrap();
            }
            got.insert(format!("version {id} as {format}"), bytes);
        }
    }
    got
}

fn strip_times(v: &mut serde_json::Value) {
    match v {
        serde_json::Value::Object(m) => {
            m.retain(|k, _| k != "created_us" && k != "published_us" && k != "code_version");
            m.values_mut().for_each(strip_times);
        }
        serde_json::Value::Array(a) => a.iter_mut().for_each(strip_times),
        _ => {}
    }
}

fn label_run(env: &Env, extra: &[(&str, &str)]) -> i64 {
    let seq = common::sim_copy(env.path(), "drive");
    let v = run(env, extra, &["ingest", seq.to_str().unwrap(), "--copy"]);
    let sid = v["sequence_id"].as_i64().unwrap();
    run(env, extra, &["label", &sid.to_string(), "--wait"]);
    sid
}

#[test]
fn a_label_run_gives_identical_exports_on_sqlite_and_on_postgres_with_s3() {
    let lite = Env::with_postgres(false);
    let sid = label_run(&lite, &[]);
    let want = exports(&lite, &[], sid, &lite.path().join("exports"));

    let bucket = "radlab-test";
    let s3 = start_s3(bucket);
    let blobs = format!("s3://{bucket}/deployment-a");
    let extra = s3_env(&s3, &blobs);
    let pg = Env::with_postgres(true);
    let sid_pg = label_run(&pg, &extra);
    let got = exports(&pg, &extra, sid_pg, &pg.path().join("exports"));

    // The copied files went to the object store, not to the data dir.
    let keys = s3_keys(&s3, bucket, "deployment-a/");
    let files = pg.scalar("SELECT COUNT(*) FROM files WHERE storage = 'blob'");
    assert!(files > 10, "{files} blob files");
    // Blobs are content-addressed: one object per distinct stored content.
    let objects = pg.scalar("SELECT COUNT(DISTINCT location) FROM files WHERE storage = 'blob'");
    assert_eq!(
        keys.len() as i64,
        objects,
        "objects in the bucket: {keys:?}"
    );
    let local = pg.path().join("radlab-data/blobs");
    let local_files = walk(&local);
    assert_eq!(local_files, 0, "blobs were written to {}", local.display());

    assert_eq!(
        want.keys().collect::<Vec<_>>(),
        got.keys().collect::<Vec<_>>()
    );
    for (k, w) in &want {
        assert!(w == &got[k], "{k} differs between SQLite and Postgres + S3");
    }
}

fn walk(dir: &Path) -> usize {
    let Ok(rd) = std::fs::read_dir(dir) else {
        return 0;
    };
    rd.map(|e| {
        let p = e.unwrap().path();
        if p.is_dir() { walk(&p) } else { 1 }
    })
    .sum()
}

#[test]
fn migrate_db_round_trip_keeps_every_row_and_every_export() {
    let lite = Env::with_postgres(false);
    let sid = label_run(&lite, &[]);
    // Review work too: a draft of the radar version with two edits, one undone.
    let radar = lite.scalar("SELECT MAX(id) FROM label_versions WHERE kind = 'radar'");
    let ts = lite.scalar(&format!(
        "SELECT MIN(frame_timestamp_us) FROM label_scans WHERE label_version_id = {radar}"
    ));
    let server = lite.serve_workers(0, &[]);
    rt().block_on(async {
        let c = server.client();
        let d: serde_json::Value = c
            .post(server.api(&format!("/label-versions/{radar}/drafts")))
            .send()
            .await
            .unwrap()
            .json()
            .await
            .unwrap();
        let d = d["id"].as_i64().expect("draft id");
        for x in [20.0, 30.0] {
            let scan: serde_json::Value = c
                .get(server.api(&format!("/label-versions/{d}/scans/{ts}")))
                .send()
                .await
                .unwrap()
                .json()
                .await
                .unwrap();
            let add = serde_json::json!({"ops": [{"op": "add", "box": {"class": "Car", "x": x, "y": 12.0, "yaw": 0.3, "l": 4.4, "w": 1.8}}]});
            let r = c
                .patch(server.api(&format!("/label-versions/{d}/scans/{ts}")))
                .header("if-match", scan["etag"].as_str().unwrap())
                .json(&add)
                .send()
                .await
                .unwrap();
            assert_eq!(r.status().as_u16(), 200, "{}", r.text().await.unwrap());
        }
        let h: serde_json::Value = c
            .get(server.api(&format!("/label-versions/{d}/history")))
            .send()
            .await
            .unwrap()
            .json()
            .await
            .unwrap();
        let last = h["items"][0]["edit_id"].as_i64().or(h["items"][0]["id"].as_i64()).expect("an edit");
        let r = c
            .post(server.api(&format!("/label-versions/{d}/edits/{last}/undo")))
            .send()
            .await
            .unwrap();
        assert!(r.status().is_success(), "{}", r.text().await.unwrap());
        let r = c
            .post(server.api(&format!("/label-versions/{d}/publish")))
            .send()
            .await
            .unwrap();
        assert!(r.status().is_success(), "{}", r.text().await.unwrap());
        // And a second draft left unpublished, with one edit.
        let d2: serde_json::Value = c
            .post(server.api(&format!("/label-versions/{d}/drafts")))
            .send()
            .await
            .unwrap()
            .json()
            .await
            .unwrap();
        assert!(d2["id"].as_i64().is_some(), "{d2}");
    });
    drop(server);
    let before = lite.db_counts();
    let want = exports(&lite, &[], sid, &lite.path().join("exports-a"));

    let pg = Env::with_postgres(true);
    let out = lite.run(&["migrate-db", "--from", &lite.db_url(), "--to", &pg.db_url()]);
    assert!(out.status.success(), "{}", stderr_of(&out));
    let m = stdout_json(&out);
    assert_eq!(m["rows"].as_i64().unwrap(), before.values().sum::<i64>());
    assert_eq!(
        db_counts_url(&pg.db_url()),
        before,
        "row counts on Postgres"
    );
    // The Postgres deployment reads the same blobs (same data dir).
    let data = lite.path().join("radlab-data");
    let on_pg = [("RADLAB_DATA_DIR", data.to_str().unwrap())];
    let got = exports(&pg, &on_pg, sid, &pg.path().join("exports-b"));
    assert_eq!(want, got, "exports after the move to Postgres");

    // Writing goes on after the move: new ids follow the copied ones.
    let versions = pg.scalar("SELECT COUNT(*) FROM label_versions");
    let max_id = pg.scalar("SELECT MAX(id) FROM label_versions");
    run(
        &pg,
        &on_pg,
        &[
            "label",
            &sid.to_string(),
            "--stages",
            "fuse",
            "--set",
            "fuse.kbf.radius_m=0.9",
            "--wait",
        ],
    );
    assert_eq!(
        pg.scalar("SELECT COUNT(*) FROM label_versions"),
        versions + 1
    );
    assert!(pg.scalar("SELECT MAX(id) FROM label_versions") > max_id);

    // And back to a new SQLite file.
    let back = Env::with_postgres(false);
    let out = lite.run(&["migrate-db", "--from", &pg.db_url(), "--to", &back.db_url()]);
    assert!(out.status.success(), "{}", stderr_of(&out));
    assert_eq!(
        back.db_counts(),
        pg.db_counts(),
        "row counts back on SQLite"
    );
    // Refused: a destination that holds rows.
    let out = lite.run(&[
        "migrate-db",
        "--from",
        &lite.db_url(),
        "--to",
        &back.db_url(),
    ]);
    assert!(!out.status.success());
    assert!(stderr_of(&out).contains("not empty"), "{}", stderr_of(&out));
}
