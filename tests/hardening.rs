//! Hardening (issue 20): each defect found with hostile input, faults and
//! load has a check here, over the real binary on a fresh database.
//!
//! - ingest stays inside the allowed roots, checked again when the worker
//!   runs the job (a symlink in the sequence, a directory swapped for a
//!   symlink after queueing);
//! - a deleted or changed source file answers 410 / 409 naming the file
//!   relative to its sequence, never a server path (also via `sweeps=`);
//! - a label import is validated as strictly as detections;
//! - `/health` reports the database's writability;
//! - a schedule's sequence given as the string "1" is the sequence named
//!   "1", not sequence id 1; `max_gap_ms` refuses NaN and infinities;
//! - a `--copy` ingest that fails on a write leaves no blob behind;
//! - radar images carry a strong ETag (304 on If-None-Match);
//! - an auth refusal leaves the client's keep-alive connection usable.

use crate::common;

use std::io::{BufRead, BufReader, Read, Write};
use std::net::TcpStream;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use common::{Env, Server, sim_copy, stderr_of, stdout_json};
use reqwest::StatusCode;
use serde_json::{Value, json};

async fn get_json(client: &reqwest::Client, url: &str) -> (u16, Value) {
    let r = client.get(url).send().await.expect("GET");
    let status = r.status().as_u16();
    let text = r.text().await.expect("body");
    (
        status,
        serde_json::from_str(&text).unwrap_or_else(|e| panic!("{url}: {e}: {text}")),
    )
}

async fn post_json(client: &reqwest::Client, url: &str, body: &Value) -> (u16, Value) {
    let r = client.post(url).json(body).send().await.expect("POST");
    let status = r.status().as_u16();
    let text = r.text().await.expect("body");
    (
        status,
        serde_json::from_str(&text).unwrap_or_else(|e| panic!("{url}: {e}: {text}")),
    )
}

/// Wait for job `id` to end; returns the job.
async fn wait_job(server: &Server, id: i64) -> Value {
    let client = server.client();
    let t0 = Instant::now();
    loop {
        let (_, j) = get_json(&client, &server.api(&format!("/jobs/{id}"))).await;
        if matches!(
            j["status"].as_str(),
            Some("succeeded" | "failed" | "cancelled")
        ) {
            return j;
        }
        assert!(t0.elapsed() < Duration::from_secs(120), "job {id}: {j}");
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
}

fn sorted_files(dir: &Path, ext: &str) -> Vec<PathBuf> {
    let mut v: Vec<PathBuf> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().and_then(|e| e.to_str()) == Some(ext))
        .collect();
    v.sort();
    v
}

/// Defect 3: a symlink leaving the allowed roots is refused, naming the
/// file relative to the sequence; and a directory swapped for a symlink
/// after its job was queued is refused when the worker runs the job.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn ingest_stays_inside_the_allowed_roots_when_the_worker_reads() {
    let env = Env::new();
    let allowed = env.path().join("allowed");
    let outside = env.path().join("outside");
    std::fs::create_dir_all(&allowed).unwrap();
    std::fs::create_dir_all(&outside).unwrap();
    let roots = [("RADLAB_INGEST_ROOTS", allowed.to_str().unwrap())];

    // A sequence whose radar scan is a symlink to a file outside the roots.
    let a = sim_copy(&allowed, "a");
    let scan = sorted_files(&a.join("radar"), "png")[1].clone();
    let moved = outside.join("scan.png");
    std::fs::rename(&scan, &moved).unwrap();
    std::os::unix::fs::symlink(&moved, &scan).unwrap();
    let rel_scan = format!("radar/{}", scan.file_name().unwrap().to_str().unwrap());

    // B is queued by a server without workers, then swapped for a symlink
    // to a copy outside the roots before any worker runs it.
    let b = sim_copy(&allowed, "b");
    {
        let server = env.serve_workers(0, &roots);
        let (st, v) = post_json(
            &server.client(),
            &server.api("/sequences"),
            &json!({"path": b.to_str().unwrap()}),
        )
        .await;
        assert_eq!(st, 202, "{v}");
    }
    let b_out = outside.join("b");
    std::fs::rename(&b, &b_out).unwrap();
    std::os::unix::fs::symlink(&b_out, &b).unwrap();

    let server = env.serve_workers(1, &roots);
    let client = server.client();
    let (st, v) = post_json(
        &client,
        &server.api("/sequences"),
        &json!({"path": a.to_str().unwrap()}),
    )
    .await;
    assert_eq!(st, 202, "{v}");
    let job_a = wait_job(&server, v["job_id"].as_i64().unwrap()).await;
    assert_eq!(job_a["status"], "failed", "{job_a}");
    let err = job_a["error"].to_string();
    assert!(
        err.contains(&rel_scan) && err.contains("allowed ingest roots"),
        "{err}"
    );
    let (_, jobs) = get_json(&client, &server.api("/jobs")).await;
    let job_b = jobs["items"]
        .as_array()
        .unwrap()
        .iter()
        .find(|j| j["id"] != job_a["id"])
        .unwrap_or_else(|| panic!("{jobs}"))["id"]
        .as_i64()
        .unwrap();
    let job_b = wait_job(&server, job_b).await;
    assert_eq!(job_b["status"], "failed", "{job_b}");
    assert!(
        job_b["error"]
            .to_string()
            .contains("outside the allowed ingest roots"),
        "{job_b}"
    );
    // Nothing was ingested.
    let (_, seqs) = get_json(&client, &server.api("/sequences")).await;
    assert_eq!(seqs["total"], 0, "{seqs}");

    // A symlink that stays inside the roots is fine, and the canonical
    // path is what is stored.
    std::fs::remove_file(&scan).unwrap();
    let inside = allowed.join("scan.png");
    std::fs::rename(&moved, &inside).unwrap();
    std::os::unix::fs::symlink(&inside, &scan).unwrap();
    let (st, v) = post_json(
        &client,
        &server.api("/sequences"),
        &json!({"path": a.to_str().unwrap(), "idempotency_key": "again"}),
    )
    .await;
    assert_eq!(st, 202, "{v}");
    let job = wait_job(&server, v["job_id"].as_i64().unwrap()).await;
    assert_eq!(job["status"], "succeeded", "{job}");
    let db = env.db_path();
    let locations = {
        let pool = sqlx::SqlitePool::connect(&format!("sqlite://{}", db.display()))
            .await
            .unwrap();
        let v: Vec<String> = sqlx::query_scalar("SELECT location FROM files WHERE rel_path = ?")
            .bind(&rel_scan)
            .fetch_all(&pool)
            .await
            .unwrap();
        pool.close().await;
        v
    };
    assert_eq!(
        locations,
        vec![inside.canonicalize().unwrap().display().to_string()]
    );
}

/// Defect 6: a `--copy` ingest whose blob write fails removes the blobs
/// it wrote before failing. The write failure is real: the blob store's
/// directory for one file's hash prefix is a regular file.
#[test]
fn a_copy_ingest_that_fails_to_write_leaves_no_blob() {
    let env = Env::new();
    let seq = sim_copy(env.path(), "drive");
    let mut files: Vec<PathBuf> = sorted_files(&seq.join("radar"), "png");
    files.extend(sorted_files(&seq.join("lidar"), "bin"));
    let prefixes: Vec<String> = files
        .iter()
        .map(|p| radlab_store::files::hash_hex(&std::fs::read(p).unwrap())[..2].to_string())
        .collect();
    // The last file whose prefix no other file shares: its write fails
    // after the others were written.
    let last = (0..prefixes.len())
        .rev()
        .find(|&i| prefixes.iter().filter(|p| **p == prefixes[i]).count() == 1)
        .expect("a unique hash prefix");
    assert!(last > 0);
    let blobs = env.path().join("radlab-data/blobs");
    std::fs::create_dir_all(blobs.join("sha")).unwrap();
    let blocker = blobs.join("sha").join(&prefixes[last]);
    std::fs::write(&blocker, b"not a directory").unwrap();

    let out = env.run(&["ingest", "--copy", seq.to_str().unwrap()]);
    assert!(!out.status.success(), "the ingest should fail");
    let mut left = Vec::new();
    let mut stack = vec![blobs.clone()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else if p != blocker {
                left.push(p);
            }
        }
    }
    assert!(
        left.is_empty(),
        "{} orphan blobs, e.g. {:?}; stderr: {}",
        left.len(),
        left.first(),
        stderr_of(&out)
    );
    // And nothing in the database.
    let counts = env.db_counts();
    assert_eq!(counts.get("files").copied().unwrap_or(0), 0, "{counts:?}");
}

/// Read one HTTP/1.1 response from `r`: (status, headers lower-cased, body).
fn read_response(r: &mut BufReader<TcpStream>) -> (u16, Vec<(String, String)>, Vec<u8>) {
    let mut line = String::new();
    r.read_line(&mut line).expect("status line");
    let status: u16 = line
        .split_whitespace()
        .nth(1)
        .unwrap_or_else(|| panic!("status line {line:?}"))
        .parse()
        .unwrap();
    let mut headers = Vec::new();
    loop {
        let mut h = String::new();
        r.read_line(&mut h).expect("header");
        let h = h.trim_end();
        if h.is_empty() {
            break;
        }
        let (k, v) = h.split_once(':').expect("header line");
        headers.push((k.trim().to_ascii_lowercase(), v.trim().to_string()));
    }
    let len: usize = headers
        .iter()
        .find(|(k, _)| k == "content-length")
        .map(|(_, v)| v.parse().unwrap())
        .expect("content-length");
    let mut body = vec![0u8; len];
    r.read_exact(&mut body).expect("body");
    (status, headers, body)
}

/// A fresh database with the simulated drive ingested in place, served:
/// (env, drive directory, sequence id, server, radar scans, lidar frames).
async fn setup() -> (Env, PathBuf, i64, Server, Vec<Value>, Vec<Value>) {
    let env = Env::new();
    let (seq_dir, sid) = env.ingest_sim();
    let server = env.serve(&[]);
    let client = server.client();
    let (_, scans) = get_json(
        &client,
        &server.api(&format!("/sequences/{sid}/radar-scans?limit=1000")),
    )
    .await;
    let scans = scans["items"].as_array().unwrap().clone();
    assert!(scans.len() >= 4);
    let (_, frames) = get_json(
        &client,
        &server.api(&format!("/sequences/{sid}/lidar-frames?limit=1000")),
    )
    .await;
    let frames = frames["items"].as_array().unwrap().clone();
    assert!(frames.len() >= 3);
    (env, seq_dir, sid, server, scans, frames)
}

/// Defect 4: a deleted source file is 410 `file_missing`, a changed one 409
/// `file_changed`, both naming the file relative to its sequence and no
/// server path; also for a file read only to accumulate sweeps.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_deleted_or_changed_file_is_named_relative_to_its_sequence() {
    let (env, seq_dir, sid, server, scans, frames) = setup().await;
    let client = server.client();
    let server_path = env.path().display().to_string();
    // ---- defect 4: deleted / changed files (scans not viewed before).
    let t0 = scans[0]["timestamp_us"].as_i64().unwrap();
    std::fs::remove_file(seq_dir.join(format!("radar/{t0}.png"))).unwrap();
    for route in [
        "cartesian.png",
        "polar.png",
        "cartesian.png?undistort=groundtruth",
    ] {
        let url = server.api(&format!("/radar-scans/{}/{route}", scans[0]["id"]));
        let (st, e) = get_json(&client, &url).await;
        assert_eq!(
            (st, e["error"]["code"].as_str()),
            (410, Some("file_missing")),
            "{route}: {e}"
        );
        let m = e["error"]["message"].as_str().unwrap();
        assert!(
            m.contains(&format!("radar/{t0}.png of sequence {sid}")) && !m.contains(&server_path),
            "{m}"
        );
    }
    let t1 = scans[1]["timestamp_us"].as_i64().unwrap();
    let changed = seq_dir.join(format!("radar/{t1}.png"));
    let mut bytes = std::fs::read(&changed).unwrap();
    bytes.push(0);
    std::fs::write(&changed, bytes).unwrap();
    let (st, e) = get_json(
        &client,
        &server.api(&format!("/radar-scans/{}/cartesian.png", scans[1]["id"])),
    )
    .await;
    assert_eq!(
        (st, e["error"]["code"].as_str()),
        (409, Some("file_changed")),
        "{e}"
    );
    let m = e["error"]["message"].as_str().unwrap();
    assert!(
        m.contains(&format!("radar/{t1}.png")) && !m.contains(&server_path),
        "{m}"
    );
    // A lidar file read only for the accumulation of sweeps.
    let lt1 = frames[1]["timestamp_us"].as_i64().unwrap();
    std::fs::remove_file(seq_dir.join(format!("lidar/{lt1}.bin"))).unwrap();
    let (st, e) = get_json(
        &client,
        &server.api(&format!(
            "/lidar-frames/{}/points?sweeps=3&format=json",
            frames[2]["id"]
        )),
    )
    .await;
    assert_eq!(
        (st, e["error"]["code"].as_str()),
        (410, Some("file_missing")),
        "{e}"
    );
    let m = e["error"]["message"].as_str().unwrap();
    assert!(
        m.contains(&format!("lidar/{lt1}.bin")) && !m.contains(&server_path),
        "{m}"
    );
}

/// Defect 7: a radar image has a strong ETag, `Cache-Control`, the same
/// bytes from the cache, 304 for `If-None-Match`, another ETag for other
/// parameters.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn radar_images_have_strong_etags() {
    let (_env, _, _, server, scans, _) = setup().await;
    let client = server.client();
    // ---- defect 7: ETag, 304, Cache-Control on a scan image.
    let url = server.api(&format!(
        "/radar-scans/{}/cartesian.png?width_px=128",
        scans[2]["id"]
    ));
    let r = client.get(&url).send().await.unwrap();
    assert_eq!(r.status(), StatusCode::OK);
    let etag = r.headers()["etag"].to_str().unwrap().to_string();
    assert!(etag.starts_with('"') && etag.ends_with('"'), "{etag}");
    assert!(
        r.headers()["cache-control"]
            .to_str()
            .unwrap()
            .contains("max-age")
    );
    let first = r.bytes().await.unwrap();
    let r = client.get(&url).send().await.unwrap();
    assert_eq!(r.headers()["etag"].to_str().unwrap(), etag);
    assert_eq!(
        r.bytes().await.unwrap(),
        first,
        "the cached image is the same"
    );
    let r = client
        .get(&url)
        .header("if-none-match", &etag)
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), StatusCode::NOT_MODIFIED);
    assert!(r.bytes().await.unwrap().is_empty());
    // Other parameters: another ETag.
    let r = client
        .get(server.api(&format!(
            "/radar-scans/{}/cartesian.png?width_px=64",
            scans[2]["id"]
        )))
        .header("if-none-match", &etag)
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), StatusCode::OK);
    assert_ne!(r.headers()["etag"].to_str().unwrap(), etag);
}

/// Defect 5 and the small ones of defect 6 on one server.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn imports_are_checked_and_small_defects_hold() {
    let (env, _, sid, server, scans, frames) = setup().await;
    let client = server.client();
    // A second sequence named "1" (its id is 2).
    let named_one = sim_copy(env.path(), "other");
    let v = env.run_json(&["ingest", named_one.to_str().unwrap(), "--name", "1"]);
    let sid_named_one = v["sequence_id"].as_i64().unwrap();
    assert_ne!(sid_named_one, 1);
    // ---- defect 5: label import as strict as detections.
    let radar_t: Vec<i64> = scans
        .iter()
        .map(|s| s["timestamp_us"].as_i64().unwrap())
        .collect();
    let lidar_t = frames[0]["timestamp_us"].as_i64().unwrap();
    let good_box = json!({"class": "Car", "x": 10.0, "y": 2.0, "yaw": 0.3, "l": 4.5, "w": 1.9,
        "score": 0.8, "doppler": {"v_long": 3.0, "pairs_used": 4, "pairs_total": 6},
        "an_unknown_key": {"kept": false}});
    let doc = |t: i64, b: Value| {
        json!({"format": "radlab-json", "version": 1, "frame": "radar", "future_key": 1,
            "scans": [{"timestamp_us": radar_t[3], "boxes": [good_box.clone()]},
                      {"timestamp_us": t, "boxes": [good_box.clone(), b]}]})
    };
    let import_url = server.api(&format!("/sequences/{sid}/label-versions"));
    let with = |f: &dyn Fn(&mut Value)| {
        let mut b = good_box.clone();
        f(&mut b);
        b
    };
    let cases: Vec<(Value, &str)> = vec![
        (doc(123, good_box.clone()), "scans[1].timestamp_us = 123"),
        (doc(-5, good_box.clone()), "scans[1].timestamp_us = -5"),
        (doc(lidar_t, good_box.clone()), "no radar scan of sequence"),
        (
            doc(radar_t[3], good_box.clone()),
            "the same radar scan as scans[0]",
        ),
        (
            doc(radar_t[2], with(&|b| b["class"] = json!("Truck"))),
            "scans[1].boxes[1].class",
        ),
        (
            doc(radar_t[2], with(&|b| b["l"] = json!(1e300))),
            "scans[1].boxes[1].l",
        ),
        (
            doc(radar_t[2], with(&|b| b["x"] = json!(-1e12))),
            "scans[1].boxes[1].x",
        ),
        (
            doc(radar_t[2], with(&|b| b["doppler"]["pairs_used"] = json!(7))),
            "scans[1].boxes[1].doppler.pairs_used",
        ),
    ];
    let before = get_json(&client, &import_url).await.1["total"].clone();
    for (body, want) in &cases {
        let (st, e) = post_json(&client, &import_url, body).await;
        assert_eq!(st, 422, "{want}: {e}");
        assert!(
            e["error"]["message"].as_str().unwrap().contains(want),
            "{want}: {e}"
        );
    }
    assert_eq!(
        get_json(&client, &import_url).await.1["total"],
        before,
        "nothing stored"
    );
    // A lidar-frame document takes lidar frame timestamps, not scans'.
    let lidar_doc = |t: i64| {
        json!({"format": "radlab-json", "version": 1, "frame": "lidar",
            "scans": [{"timestamp_us": t, "boxes": [good_box.clone()]}]})
    };
    let (st, e) = post_json(&client, &import_url, &lidar_doc(radar_t[2])).await;
    assert_eq!(st, 422, "{e}");
    let (st, v) = post_json(&client, &import_url, &lidar_doc(lidar_t)).await;
    assert_eq!(st, 201, "{v}");
    let (st, v) = post_json(&client, &import_url, &doc(radar_t[2], good_box.clone())).await;
    assert_eq!(st, 201, "unknown keys are accepted and ignored: {v}");
    assert_eq!(v["stats"]["num_boxes"], 3, "{v}");
    let radar_version = v["id"].as_i64().unwrap();

    // ---- defect 6: max_gap_ms refuses NaN and infinities.
    for bad in ["NaN", "inf", "-inf", "-1"] {
        let (st, e) = get_json(
            &client,
            &server.api(&format!(
                "/radar-scans/{}/boxes?version={radar_version}&max_gap_ms={bad}",
                scans[2]["id"]
            )),
        )
        .await;
        assert_eq!(
            (st, e["error"]["field"].as_str()),
            (400, Some("max_gap_ms")),
            "{bad}: {e}"
        );
    }

    // ---- defect 6: a schedule's "1" is the sequence named "1".
    let (st, s) = post_json(
        &client,
        &server.api("/schedules"),
        &json!({"cron": "0 0 1 1 *", "sequences": ["1", sid], "stages": ["review-copy"]}),
    )
    .await;
    assert_eq!(st, 201, "{s}");
    assert_eq!(s["sequences"], json!([sid_named_one, sid]), "{s}");
    let (st, e) = post_json(
        &client,
        &server.api("/schedules"),
        &json!({"cron": "0 0 1 1 *", "sequences": ["2"], "stages": ["review-copy"]}),
    )
    .await;
    assert_eq!(
        (st, e["error"]["field"].as_str()),
        (400, Some("sequences[0]")),
        "{e}"
    );

    // ---- defect 6: /health reports whether the database takes writes.
    let (st, h) = get_json(&client, &server.api("/health")).await;
    assert_eq!(st, 200);
    assert_eq!(
        (h["status"].as_str(), &h["database"]["writable"]),
        (Some("ok"), &json!(true)),
        "{h}"
    );
    {
        use sqlx::Connection;
        let mut other =
            sqlx::SqliteConnection::connect(&format!("sqlite://{}", env.db_path().display()))
                .await
                .unwrap();
        // Another writer holds the write lock.
        sqlx::query("BEGIN IMMEDIATE")
            .execute(&mut other)
            .await
            .unwrap();
        let (st, h) = get_json(&client, &server.api("/health")).await;
        assert_eq!(st, 200, "{h}");
        assert_eq!(
            (h["status"].as_str(), &h["database"]["writable"]),
            (Some("degraded"), &json!(false)),
            "{h}"
        );
        sqlx::query("ROLLBACK").execute(&mut other).await.unwrap();
        other.close().await.unwrap();
    }
    let (_, h) = get_json(&client, &server.api("/health")).await;
    assert_eq!(h["status"], "ok", "{h}");
}

/// The extra defect: an auth refusal keeps the client's connection usable.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_auth_refusal_keeps_the_connection_alive() {
    let (env, _, _, server, _, _) = setup().await;
    // ---- the extra defect: a refusal keeps the connection usable.
    // On one raw connection: an unauthenticated POST with a 50 kB body
    // (401), a viewer's POST with one (403), then an allowed GET. (Before
    // the fix the server closed the connection after a refusal whose body
    // it had not read whole: bodies over about 20 kB.)
    let addr = server.url.trim_start_matches("http://").to_string();
    let stream = TcpStream::connect(&addr).unwrap();
    stream
        .set_read_timeout(Some(Duration::from_secs(30)))
        .unwrap();
    let mut w = stream.try_clone().unwrap();
    let mut r = BufReader::new(stream);
    let body =
        serde_json::to_vec(&json!({"path": "/nowhere", "name": "x".repeat(50_000)})).unwrap();
    let viewer_token = env.add_user("viewer", "viewer");
    for auth in [
        String::new(),
        format!("authorization: Bearer {viewer_token}\r\n"),
    ] {
        write!(
            w,
            "POST /api/v1/sequences HTTP/1.1\r\nhost: 127.0.0.1\r\n{auth}content-type: application/json\r\ncontent-length: {}\r\n\r\n",
            body.len()
        )
        .unwrap();
        w.write_all(&body).unwrap();
        let (st, headers, _) = read_response(&mut r);
        assert!(st == 401 || st == 403, "{st}");
        assert!(
            !headers
                .iter()
                .any(|(k, v)| k == "connection" && v == "close"),
            "{headers:?}"
        );
    }
    write!(
        w,
        "GET /api/v1/sequences HTTP/1.1\r\nhost: 127.0.0.1\r\nauthorization: Bearer {}\r\n\r\n",
        server.token
    )
    .unwrap();
    let (st, _, body) = read_response(&mut r);
    assert_eq!(st, 200, "{}", String::from_utf8_lossy(&body));
    // The same with a pooled client (one idle connection reused).
    let pooled = reqwest::Client::builder()
        .pool_max_idle_per_host(1)
        .build()
        .unwrap();
    for _ in 0..3 {
        let r = pooled
            .post(server.api("/sequences"))
            .header("content-type", "application/json")
            .body(vec![b' '; 50_000])
            .send()
            .await
            .expect("refused POST");
        assert_eq!(r.status(), StatusCode::UNAUTHORIZED);
        r.bytes().await.unwrap();
        let r = pooled
            .get(server.api("/health"))
            .send()
            .await
            .expect("GET on the same client after a refusal");
        assert_eq!(r.status(), StatusCode::OK);
    }
}

/// The mutations a fault test tries: a job and a label import (each would
/// add rows). Returns (status, body, Retry-After) of each.
async fn try_writes(server: &Server, sid: i64) -> Vec<(u16, Value, Option<String>)> {
    let client = server.client();
    let doc = json!({"format": "radlab-json", "version": 1, "frame": "radar", "scans": []});
    let mut out = Vec::new();
    for (url, body) in [
        (server.api("/jobs"), json!({"kind": "noop", "params": {}})),
        (server.api(&format!("/sequences/{sid}/label-versions")), doc),
    ] {
        let r = client.post(&url).json(&body).send().await.expect("POST");
        let status = r.status().as_u16();
        let retry = r
            .headers()
            .get("retry-after")
            .map(|h| h.to_str().unwrap().to_string());
        let text = r.text().await.expect("body");
        let v: Value = serde_json::from_str(&text).unwrap_or_else(|e| panic!("{url}: {e}: {text}"));
        out.push((status, v, retry));
    }
    out
}

/// `/health`'s status, polled until it is `want` (at most 30 s).
async fn health_becomes(server: &Server, want: &str) -> Value {
    let client = server.client();
    let t0 = Instant::now();
    loop {
        let r = client.get(server.api("/health")).send().await;
        if let Ok(r) = r
            && r.status() == StatusCode::OK
        {
            let v: Value = r.json().await.expect("health json");
            if v["status"] == want {
                return v;
            }
        }
        assert!(
            t0.elapsed() < Duration::from_secs(30),
            "health never {want}"
        );
        tokio::time::sleep(Duration::from_millis(200)).await;
    }
}

/// Every refused write of a fault: 503 with the code, a Retry-After and a
/// message saying nothing was written.
fn assert_refused(got: &[(u16, Value, Option<String>)], code: &str) {
    for (status, body, retry) in got {
        assert_eq!(*status, 503, "{body}");
        assert_eq!(body["error"]["code"], code, "{body}");
        let msg = body["error"]["message"].as_str().unwrap();
        assert!(msg.contains("nothing was written"), "{msg}");
        assert!(!msg.contains('/'), "a path in {msg}");
        assert!(
            retry.as_deref().is_some_and(|s| s.parse::<u64>().is_ok()),
            "{retry:?}"
        );
    }
}

/// Fault (issue 20): the SQLite file locked by another writer past the
/// busy timeout. Every write answers 503 `database_busy` with Retry-After
/// (not 500), reads still answer, `/health` says degraded, no row is
/// added; once the lock is released the same writes succeed.
#[tokio::test(flavor = "multi_thread")]
async fn a_locked_database_answers_503_and_writes_nothing() {
    let env = Env::with_postgres(false);
    let (_, sid) = env.ingest_sim();
    let server = env.serve_workers(0, &[("RADLAB_BUSY_TIMEOUT_MS", "300")]);
    let client = server.client();
    // Another process-like writer: its own connection holding the lock.
    let url = env.db_url();
    let locker = radlab_store::connect(&url, 1).await.expect("open");
    let mut conn = locker.acquire().await.expect("conn");
    sqlx::query("BEGIN IMMEDIATE")
        .execute(&mut *conn)
        .await
        .expect("lock");
    let before = env.db_counts();
    let got = try_writes(&server, sid).await;
    assert_refused(&got, "database_busy");
    let (st, seqs) = get_json(&client, &server.api("/sequences")).await;
    assert_eq!(st, 200, "{seqs}");
    let h = health_becomes(&server, "degraded").await;
    assert_eq!(h["database"]["writable"], false, "{h}");
    assert_eq!(env.db_counts(), before, "a refused write left rows");
    sqlx::query("ROLLBACK")
        .execute(&mut *conn)
        .await
        .expect("unlock");
    drop(conn);
    locker.close().await;
    health_becomes(&server, "ok").await;
    let got = try_writes(&server, sid).await;
    assert!(
        got.iter().all(|(s, _, _)| (200..300).contains(s)),
        "{got:?}"
    );
    assert_ne!(env.db_counts(), before);
}

/// Fault (issue 20): a Postgres database that turns read-only under a
/// running server (`default_transaction_read_only`, the server's sessions
/// ended so its pool reconnects, as after a failover to a standby). Writes
/// answer 503 `database_read_only`, `/health` says degraded, no row is
/// added; writable again, the same writes succeed.
#[tokio::test(flavor = "multi_thread")]
async fn a_read_only_postgres_answers_503_and_writes_nothing() {
    let env = Env::with_postgres(true);
    let (_, sid) = env.ingest_sim();
    let server = env.serve_workers(0, &[]);
    let url = env.db_url();
    let db = url
        .rsplit('/')
        .next()
        .and_then(|s| s.split('?').next())
        .unwrap()
        .to_string();
    let admin = radlab_store::testdb::postgres_admin_url();
    let set_read_only = |on: bool| {
        let (admin, db) = (admin.clone(), db.clone());
        async move {
            let pool = radlab_store::connect(&admin, 1).await.expect("admin");
            sqlx::query(sqlx::AssertSqlSafe(format!(
                "ALTER DATABASE \"{db}\" SET default_transaction_read_only = {on}"
            )))
            .execute(&pool)
            .await
            .expect("alter database");
            sqlx::query(sqlx::AssertSqlSafe(format!(
                "SELECT CAST(COUNT(pg_terminate_backend(pid)) AS BIGINT) FROM pg_stat_activity \
                 WHERE datname = '{db}' AND pid <> pg_backend_pid()"
            )))
            .execute(&pool)
            .await
            .expect("end the server's sessions");
            pool.close().await;
        }
    };
    set_read_only(true).await;
    let h = health_becomes(&server, "degraded").await;
    assert_eq!(h["database"]["writable"], false, "{h}");
    let before = env.db_counts();
    let got = try_writes(&server, sid).await;
    assert_refused(&got, "database_read_only");
    assert_eq!(env.db_counts(), before, "a refused write left rows");
    set_read_only(false).await;
    health_becomes(&server, "ok").await;
    let got = try_writes(&server, sid).await;
    assert!(
        got.iter().all(|(s, _, _)| (200..300).contains(s)),
        "{got:?}"
    );
    assert_ne!(env.db_counts(), before);
}

/// A small tmpfs mounted at `dir` (unmounted on drop), or `None` where
/// this process may not mount (then the caller says so and skips).
struct SmallDisk(PathBuf);

impl SmallDisk {
    fn mount(dir: &Path, size: &str) -> Option<SmallDisk> {
        std::fs::create_dir_all(dir).unwrap();
        let st = std::process::Command::new("mount")
            .args(["-t", "tmpfs", "-o", &format!("size={size}"), "tmpfs"])
            .arg(dir)
            .status()
            .ok()?;
        st.success().then(|| SmallDisk(dir.to_path_buf()))
    }
    /// Fill the disk: a file written until the disk refuses more.
    fn fill(&self) -> PathBuf {
        let p = self.0.join("filler");
        let mut f = std::fs::File::create(&p).unwrap();
        let chunk = vec![0u8; 64 * 1024];
        while f.write_all(&chunk).is_ok() {}
        while f.write_all(&chunk[..512]).is_ok() {}
        p
    }
}

impl Drop for SmallDisk {
    fn drop(&mut self) {
        let _ = std::process::Command::new("umount")
            .arg("-l")
            .arg(&self.0)
            .status();
    }
}

/// Fault (issue 20): the disk holding the database and the data directory
/// fills up. A label import answers 503 `storage_full` (not 500) and
/// stores nothing; an export to that disk fails naming its file and leaves
/// no partial file; a label run's stage fails without a half-written
/// version; a `--copy` ingest is refused as `storage_full` with no rows and
/// no orphan blobs; with space again the same import, ingest and run
/// succeed.
#[tokio::test(flavor = "multi_thread")]
async fn a_full_disk_answers_503_and_leaves_nothing_half_written() {
    let env = Env::with_postgres(false);
    let Some(disk) = SmallDisk::mount(&env.path().join("radlab-data"), "24m") else {
        common::paths::skipped("this process may not mount a tmpfs (needs root)");
        return;
    };
    let (seq, sid) = env.ingest_sim();
    let truth_v = env.import_truth(&seq, sid);
    let server = env.serve_workers(0, &[]);
    let client = server.client();
    let doc = std::fs::read(seq.join("groundtruth/radar_boxes.json")).unwrap();
    let filler = disk.fill();
    let before = env.db_counts();

    let r = client
        .post(server.api(&format!("/sequences/{sid}/label-versions?kind=radar")))
        .header("content-type", "application/json")
        .body(doc.clone())
        .send()
        .await
        .unwrap();
    let status = r.status().as_u16();
    let retry = r.headers().get("retry-after").cloned();
    let body: Value = r.json().await.unwrap();
    assert_eq!(status, 503, "{body}");
    assert_eq!(body["error"]["code"], "storage_full", "{body}");
    assert!(retry.is_some());
    assert_eq!(env.db_counts(), before, "a refused import left rows");

    // An export onto the full disk: an error naming the file, no partial file.
    let out_file = env.path().join("radlab-data/export.ndjson");
    let o = env.run(&[
        "export",
        &truth_v.to_string(),
        "--format",
        "ndjson",
        "--out",
        out_file.to_str().unwrap(),
    ]);
    assert!(!o.status.success(), "an export onto a full disk succeeded");
    let err = stderr_of(&o);
    assert!(err.contains("export.ndjson"), "{err}");
    assert!(!out_file.exists(), "a partial export was left: {err}");

    // A label run: its first stage cannot write; no half-written version.
    let o = env.run(&["label", &sid.to_string(), "--wait"]);
    let run = String::from_utf8_lossy(&o.stdout).to_string();
    assert!(
        !o.status.success() || run.contains("failed\":[{"),
        "a label run on a full disk succeeded: {run}"
    );
    assert_eq!(
        env.scalar("SELECT COUNT(*) FROM label_versions WHERE state = 'building'"),
        0
    );
    assert_eq!(env.db_counts()["label_boxes"], before["label_boxes"]);

    // A `--copy` ingest whose blobs go to the full disk: refused as
    // storage_full, no new rows and no orphan blob.
    let blobs = env.path().join("radlab-data/blobs");
    let blob_files = || -> Vec<PathBuf> {
        let mut out = Vec::new();
        let mut stack = vec![blobs.clone()];
        while let Some(d) = stack.pop() {
            let Ok(rd) = std::fs::read_dir(&d) else {
                continue;
            };
            for e in rd {
                let p = e.unwrap().path();
                if p.is_dir() {
                    stack.push(p);
                } else {
                    out.push(p);
                }
            }
        }
        out.sort();
        out
    };
    let blobs_before = blob_files();
    let rows_before = env.db_counts();
    let seq2 = sim_copy(env.path(), "drive2");
    let o = env.run(&[
        "ingest",
        "--copy",
        "--name",
        "drive2",
        seq2.to_str().unwrap(),
    ]);
    let err = stderr_of(&o);
    assert!(
        !o.status.success(),
        "a --copy ingest onto a full disk succeeded"
    );
    assert!(err.contains("storage_full"), "{err}");
    assert_eq!(
        env.db_counts(),
        rows_before,
        "a refused ingest left rows: {err}"
    );
    assert_eq!(
        blob_files(),
        blobs_before,
        "a refused ingest left blobs: {err}"
    );

    // Space again: the same import, ingest and a run succeed.
    std::fs::remove_file(&filler).unwrap();
    let v = env.run_json(&[
        "ingest",
        "--copy",
        "--name",
        "drive2",
        seq2.to_str().unwrap(),
    ]);
    assert!(v["sequence_id"].as_i64().is_some(), "{v}");
    let r = client
        .post(server.api(&format!("/sequences/{sid}/label-versions?kind=radar")))
        .header("content-type", "application/json")
        .body(doc)
        .send()
        .await
        .unwrap();
    assert_eq!(r.status().as_u16(), 201, "{}", r.text().await.unwrap());
    let o = env.run(&["label", &sid.to_string(), "--wait"]);
    assert!(o.status.success(), "{}", stderr_of(&o));
    let v = stdout_json(&o);
    assert_eq!(v["failed"], json!([]), "{v}");
    drop(server);
    drop(disk);
}
