//! The Python client (`clients/python`, `radlab-client`) against the real
//! server: two simulated drives with their truth radar boxes become a
//! dataset (train and val), a read-only token signs the client in, and the
//! client's own tests (`clients/python/tests`) run against it: datasets,
//! paged and filtered samples with their boxes, images (Pillow and the
//! built-in PNG decoder), the PyTorch-style dataset with previous frames,
//! and resumable, BLAKE3-checked export downloads. The harness then checks
//! the client's download against the server's bytes and ETag.
//!
//! Needs the Python of `scripts/requirements-test.txt` (`RADLAB_TEST_PYTHON`,
//! set by `scripts/test.sh`); without that variable the test runs with
//! `python3` when it has numpy and pytest, and otherwise says loudly that it
//! skipped.

use crate::common;

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

use common::{Env, Server, sim_copy, stderr_of};
use serde_json::{Value, json};

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("..")
        .canonicalize()
        .expect("repository root")
}

fn test_python() -> Option<String> {
    if std::env::var_os("RADLAB_TEST_PYTHON").is_some() {
        return Some(common::python());
    }
    let ok = Command::new("python3")
        .args(["-c", "import numpy, pytest"])
        .output()
        .map(|o| o.status.success())
        .unwrap_or(false);
    if ok {
        return Some("python3".into());
    }
    common::paths::skipped(
        "tests/python_client.rs: RADLAB_TEST_PYTHON is unset and python3 has no \
         numpy/pytest. Run scripts/test.sh, or set RADLAB_TEST_PYTHON to a Python with \
         `pip install -r scripts/requirements-test.txt`.",
    );
    None
}

/// BLAKE3 of `i % 251` inputs of the official test-vector lengths, by the
/// Rust crate, for the client's pure-Python BLAKE3.
fn blake3_vectors() -> Value {
    let lens = [
        0usize, 1, 2, 3, 4, 5, 6, 7, 8, 63, 64, 65, 127, 128, 129, 1023, 1024, 1025, 2048, 2049,
        3072, 3073, 4096, 4097, 5120, 5121, 6144, 6145, 7168, 7169, 8192, 8193, 16384, 31744,
    ];
    let mut m = serde_json::Map::new();
    for n in lens {
        let data: Vec<u8> = (0..n).map(|i| (i % 251) as u8).collect();
        m.insert(
            n.to_string(),
            json!(blake3::hash(&data).to_hex().to_string()),
        );
    }
    Value::Object(m)
}

async fn wait_ready(server: &Server, id: i64) -> Value {
    let client = server.client();
    let start = Instant::now();
    loop {
        let d: Value = client
            .get(server.api(&format!("/datasets/{id}")))
            .send()
            .await
            .unwrap()
            .json()
            .await
            .unwrap();
        match d["status"].as_str() {
            Some("ready") => return d,
            Some("failed") => panic!("dataset {id} failed to build: {d}"),
            _ if start.elapsed() > Duration::from_secs(300) => {
                panic!("dataset {id} not ready after 300 s: {d}")
            }
            _ => tokio::time::sleep(Duration::from_millis(200)).await,
        }
    }
}

/// `pip install` of a copy of `clients/python` (setuptools writes `build/`
/// and `*.egg-info` beside the sources: not into the repository).
fn pip_install_client(python: &str, scratch: &Path) {
    let src = scratch.join("radlab-client-src");
    common::copy_dir(&repo().join("clients/python"), &src);
    let o = Command::new(python)
        .args([
            "-m",
            "pip",
            "install",
            "--quiet",
            "--disable-pip-version-check",
            "--force-reinstall",
            "--no-deps",
        ])
        .arg(&src)
        .output()
        .expect("run pip");
    assert!(
        o.status.success(),
        "pip install ./clients/python failed:\n{}\n{}",
        String::from_utf8_lossy(&o.stdout),
        stderr_of(&o)
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn python_client_reads_a_dataset_from_a_real_server() {
    let Some(python) = test_python() else {
        return;
    };
    let env = Env::new();

    // Two drives (copies of one simulation), each with its truth radar
    // boxes as a version, and their radlab-json exports (what the client
    // must see).
    let (d1, s1) = env.ingest_sim();
    let d2 = sim_copy(env.path(), "drive2");
    let s2 = env.run_json(&["ingest", d2.to_str().unwrap()])["sequence_id"]
        .as_i64()
        .unwrap();
    let v1 = env.import_truth(&d1, s1);
    let v2 = env.import_truth(&d2, s2);
    let expect_dir = env.path().join("expected");
    std::fs::create_dir_all(&expect_dir).unwrap();
    let mut versions = serde_json::Map::new();
    for (sid, v) in [(s1, v1), (s2, v2)] {
        let out = expect_dir.join(format!("version-{v}.json"));
        env.run_json(&[
            "export",
            &v.to_string(),
            "--format",
            "radlab-json",
            "--out",
            out.to_str().unwrap(),
        ]);
        versions.insert(sid.to_string(), json!(out));
    }

    // The dataset, built by the server's worker.
    let server = env.serve(&[]);
    let admin = server.client();
    let r = admin
        .post(server.api("/datasets"))
        .json(&json!({
            "name": "python-client-test",
            "items": [{"sequence_id": s1, "label_version_id": v1},
                      {"sequence_id": s2, "label_version_id": v2}],
            "split": {"train": [s1], "val": [s2], "test": []},
        }))
        .send()
        .await
        .unwrap();
    let status = r.status().as_u16();
    let accepted: Value = r.json().await.unwrap_or(Value::Null);
    assert_eq!(status, 202, "POST /datasets: {accepted}");
    let dataset_id = accepted["dataset_id"]
        .as_i64()
        .unwrap_or_else(|| panic!("no dataset_id in {accepted}"));
    assert!(accepted["job_id"].is_i64(), "{accepted}");
    let ds = wait_ready(&server, dataset_id).await;
    let width_px = ds["options"]["width_px"].as_i64().unwrap_or(1152);

    // A read-only token for the client.
    let ro = env.run_json(&["token", "create", "--user", "admin", "--read-only"]);
    let token = ro["token"].as_str().expect("token").to_string();

    // Install the client into the test Python and run its tests from a
    // folder outside the repository (so the installed package is imported).
    pip_install_client(&python, env.path());
    let work = env.path().join("py-work");
    let downloads = env.path().join("downloads");
    std::fs::create_dir_all(&work).unwrap();
    let o = Command::new(&python)
        .current_dir(&work)
        .args(["-c", "import radlab_client; print(radlab_client.__file__)"])
        .output()
        .unwrap();
    let file = String::from_utf8_lossy(&o.stdout).trim().to_string();
    assert!(
        o.status.success() && file.contains("site-packages"),
        "radlab_client is not the installed package: {file} {}",
        stderr_of(&o)
    );
    let expect = json!({
        "dataset_id": dataset_id, "train_sequence_id": s1, "val_sequence_id": s2,
        "width_px": width_px, "versions": versions,
    });
    let has_pytest = Command::new(&python)
        .args(["-c", "import pytest"])
        .output()
        .map(|o| o.status.success())
        .unwrap_or(false);
    let tests = repo().join("clients/python/tests");
    let mut cmd = Command::new(&python);
    cmd.current_dir(&work)
        .env("RADLAB_URL", &server.url)
        .env("RADLAB_TOKEN", &token)
        .env("RADLAB_EXPECT", expect.to_string())
        .env("RADLAB_DOWNLOAD_DIR", &downloads)
        .env("RADLAB_TEST_BLAKE3_VECTORS", blake3_vectors().to_string())
        .env("PYTHONDONTWRITEBYTECODE", "1");
    if has_pytest {
        cmd.args(["-m", "pytest", "-v", "-rs", "-p", "no:cacheprovider"])
            .arg(&tests);
    } else {
        cmd.args(["-m", "unittest", "discover", "-v", "-s"])
            .arg(&tests);
    }
    let o = cmd.output().expect("run the Python client's tests");
    let out = format!("{}\n{}", String::from_utf8_lossy(&o.stdout), stderr_of(&o));
    eprintln!("{out}");
    assert!(
        o.status.success(),
        "the Python client's tests failed:\n{out}"
    );
    // Every server test ran (only a missing Pillow may skip one).
    for line in out
        .lines()
        .filter(|l| l.contains("SKIPPED") || l.contains("skipped '"))
    {
        assert!(line.contains("Pillow"), "a client test skipped: {line}");
    }
    assert!(
        out.contains("test_download_and_resume") && out.contains("test_radar_dataset"),
        "{out}"
    );

    // The client's download is the server's file, under its ETag.
    let got = std::fs::read(downloads.join("dataset-radlab-json.tar")).expect("downloaded tar");
    let r = admin
        .get(server.api(&format!("/datasets/{dataset_id}/export?format=radlab-json")))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status().as_u16(), 200);
    let etag = r.headers()["etag"].to_str().unwrap().to_string();
    let body = r.bytes().await.unwrap();
    assert_eq!(got.len(), body.len());
    assert!(got == body.as_ref(), "the client's download differs");
    assert_eq!(
        etag,
        format!("\"{}\"", blake3::hash(&got).to_hex()),
        "ETag is the BLAKE3"
    );
}
