//! The HTTP API over a real `radlab serve` process: ingest as a job, the
//! allowed-roots rule, sensor data endpoints, errors and the OpenAPI document.

use crate::common;

use std::time::{Duration, Instant};

use common::{Env, Server, sim_copy, stderr_of};
use serde_json::{Value, json};

async fn get_json(client: &reqwest::Client, url: &str) -> (u16, Value) {
    let r = client.get(url).send().await.unwrap();
    let status = r.status().as_u16();
    (status, r.json().await.unwrap_or(Value::Null))
}

async fn wait_job(client: &reqwest::Client, server: &Server, id: i64) -> Value {
    let start = Instant::now();
    loop {
        let (_, job) = get_json(client, &server.api(&format!("/jobs/{id}"))).await;
        match job["status"].as_str() {
            Some("succeeded" | "failed" | "cancelled") => return job,
            _ if start.elapsed() > Duration::from_secs(60) => {
                panic!("job {id} did not finish: {job}")
            }
            _ => tokio::time::sleep(Duration::from_millis(100)).await,
        }
    }
}

fn assert_error_shape(v: &Value) {
    assert!(
        v["error"]["code"].is_string() && v["error"]["message"].is_string(),
        "not an error object: {v}"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn ingest_job_and_sensor_endpoints() {
    let env = Env::new();
    let allowed = env.path().join("allowed");
    std::fs::create_dir_all(&allowed).unwrap();
    let seq = sim_copy(&allowed, "drive");
    let outside = sim_copy(env.path(), "outside");
    std::os::unix::fs::symlink(&outside, allowed.join("escape")).unwrap();
    let server = env.serve(&[("RADLAB_INGEST_ROOTS", allowed.to_str().unwrap())]);
    let client = server.client();

    // Outside the roots: directly, through `..`, and through a symlink.
    for path in [
        outside.clone(),
        allowed.join("../outside"),
        allowed.join("escape"),
    ] {
        let r = client
            .post(server.api("/sequences"))
            .json(&json!({"path": path}))
            .send()
            .await
            .unwrap();
        assert_eq!(r.status().as_u16(), 403, "{}", path.display());
        let v: Value = r.json().await.unwrap();
        assert_error_shape(&v);
        let msg = v["error"]["message"].as_str().unwrap();
        assert!(
            msg.contains(allowed.to_str().unwrap())
                && msg.contains("outside the allowed ingest roots"),
            "{msg}"
        );
    }
    let (_, list) = get_json(&client, &server.api("/sequences")).await;
    assert_eq!(list["total"], 0, "a refused ingest created a sequence");

    // Inside: 202 with the job, sequence_id null until it succeeds.
    let r = client
        .post(server.api("/sequences"))
        .json(&json!({"path": seq, "name": "drive-1"}))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status().as_u16(), 202);
    let v: Value = r.json().await.unwrap();
    assert!(v["sequence_id"].is_null());
    let job = wait_job(&client, &server, v["job_id"].as_i64().unwrap()).await;
    assert_eq!(job["status"], "succeeded", "{job}");
    assert_eq!(job["kind"], "ingest");
    assert_eq!(job["progress"], 1.0);
    let sid = job["result"]["sequence_id"].as_i64().unwrap();

    let (status, s) = get_json(&client, &server.api(&format!("/sequences/{sid}"))).await;
    assert_eq!(status, 200);
    assert_eq!(s["name"], "drive-1");
    let n_radar = std::fs::read_dir(seq.join("radar")).unwrap().count() as i64;
    let n_lidar = std::fs::read_dir(seq.join("lidar")).unwrap().count() as i64;
    assert_eq!(s["counts"]["radar_scans"], n_radar);
    assert_eq!(s["counts"]["lidar_frames"], n_lidar);
    assert_eq!(
        s["calibration"]["T_radar_lidar"].as_array().unwrap().len(),
        16
    );
    assert!(s["end_us"].as_i64().unwrap() > s["start_us"].as_i64().unwrap());

    // Radar scans: list, one, polar bytes as on disk, Cartesian image.
    let (_, scans) = get_json(
        &client,
        &server.api(&format!("/sequences/{sid}/radar-scans?limit=2&offset=1")),
    )
    .await;
    assert_eq!(scans["total"], n_radar);
    let items = scans["items"].as_array().unwrap();
    assert_eq!(items.len(), 2);
    assert_eq!(items[0]["idx"], 1);
    let scan = &items[0];
    let scan_id = scan["id"].as_i64().unwrap();
    let (_, one) = get_json(&client, &server.api(&format!("/radar-scans/{scan_id}"))).await;
    assert_eq!(one["next_id"], items[1]["id"]);
    assert_eq!(one["num_azimuths"], 400);
    assert_eq!(one["num_bins"], 6848);
    let ts = one["timestamp_us"].as_i64().unwrap();
    let polar = client
        .get(server.api(&format!("/radar-scans/{scan_id}/polar.png")))
        .send()
        .await
        .unwrap();
    assert_eq!(polar.headers()["content-type"], "image/png");
    assert_eq!(
        polar.bytes().await.unwrap().to_vec(),
        std::fs::read(seq.join(format!("radar/{ts}.png"))).unwrap()
    );
    for (q, w) in [("", 640u32), ("?width_px=320&resolution_m=0.5", 320)] {
        let bytes = client
            .get(server.api(&format!("/radar-scans/{scan_id}/cartesian.png{q}")))
            .send()
            .await
            .unwrap()
            .bytes()
            .await
            .unwrap();
        let dec = png::Decoder::new(std::io::Cursor::new(bytes.to_vec()));
        let reader = dec.read_info().unwrap();
        assert_eq!((reader.info().width, reader.info().height), (w, w));
        assert_eq!(reader.info().color_type, png::ColorType::Grayscale);
    }
    let (status, err) = get_json(
        &client,
        &server.api(&format!(
            "/radar-scans/{scan_id}/cartesian.png?resolution_m=-1"
        )),
    )
    .await;
    assert_eq!(status, 400);
    assert!(
        err["error"]["message"]
            .as_str()
            .unwrap()
            .contains("resolution_m")
    );

    // Lidar points: binary as on disk, JSON with the same count.
    let (_, frames) = get_json(
        &client,
        &server.api(&format!("/sequences/{sid}/lidar-frames?limit=1")),
    )
    .await;
    let frame = &frames["items"][0];
    let fid = frame["id"].as_i64().unwrap();
    let bin = client
        .get(server.api(&format!("/lidar-frames/{fid}/points")))
        .send()
        .await
        .unwrap()
        .bytes()
        .await
        .unwrap();
    assert_eq!(bin.len() as i64, 24 * frame["num_points"].as_i64().unwrap());
    assert_eq!(
        bin.to_vec(),
        std::fs::read(seq.join(format!("lidar/{}.bin", frame["timestamp_us"]))).unwrap()
    );
    let (_, pts) = get_json(
        &client,
        &server.api(&format!("/lidar-frames/{fid}/points?format=json")),
    )
    .await;
    assert_eq!(
        pts["points"].as_array().unwrap().len() as i64,
        frame["num_points"].as_i64().unwrap()
    );

    // Boxes of the reference version drawn on a scan.
    let (_, versions) = get_json(
        &client,
        &server.api(&format!("/sequences/{sid}/label-versions")),
    )
    .await;
    let v0 = &versions["items"][0];
    assert_eq!(v0["kind"], "lidar-reference");
    let (_, boxes) = get_json(
        &client,
        &server.api(&format!(
            "/radar-scans/{scan_id}/boxes?version={}",
            v0["id"]
        )),
    )
    .await;
    assert!(!boxes["boxes"].as_array().unwrap().is_empty(), "{boxes}");

    // Errors: unknown ids and routes answer the JSON error shape.
    for (url, code) in [
        ("/sequences/999", 404),
        ("/radar-scans/999999", 404),
        ("/no-such-route", 404),
        ("/jobs/424242", 404),
    ] {
        let (status, v) = get_json(&client, &server.api(url)).await;
        assert_eq!(status, code, "{url}");
        assert_error_shape(&v);
    }
    let r = client
        .post(server.api("/sequences"))
        .body("{not json")
        .header("content-type", "application/json")
        .send()
        .await
        .unwrap();
    assert_eq!(r.status().as_u16(), 400);
    let r = client
        .post(server.api("/jobs"))
        .json(&json!({"kind": "no-such-kind"}))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status().as_u16(), 400);
    let v: Value = r.json().await.unwrap();
    assert!(
        v["error"]["message"].as_str().unwrap().contains("kind"),
        "{v}"
    );

    // A file that changed since ingest is refused, with its path.
    let path = seq.join(format!("radar/{ts}.png"));
    let mut bytes = std::fs::read(&path).unwrap();
    let last = bytes.len() - 20;
    bytes[last] ^= 0xff;
    std::fs::write(&path, &bytes).unwrap();
    let r = client
        .get(server.api(&format!("/radar-scans/{scan_id}/polar.png")))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status().as_u16(), 409);
    let v: Value = r.json().await.unwrap();
    assert_eq!(v["error"]["code"], "file_changed");
    assert!(
        v["error"]["message"]
            .as_str()
            .unwrap()
            .contains(&format!("{ts}.png"))
    );

    // The OpenAPI document describes the routes.
    let (_, doc) = get_json(&client, &server.api("/openapi.json")).await;
    for p in [
        "/api/v1/sequences",
        "/api/v1/radar-scans/{id}/cartesian.png",
        "/api/v1/lidar-frames/{id}/points",
        "/api/v1/jobs/{id}/events",
    ] {
        assert!(doc["paths"][p].is_object(), "openapi.json lacks {p}");
    }
    let (status, health) = get_json(&client, &server.api("/health")).await;
    assert_eq!((status, health["status"].as_str()), (200, Some("ok")));
}

#[test]
fn cli_ingest_of_a_missing_directory_names_it() {
    let env = Env::new();
    let out = env.run(&["ingest", "/no/such/sequence"]);
    assert!(!out.status.success());
    assert!(
        stderr_of(&out).contains("/no/such/sequence"),
        "{}",
        stderr_of(&out)
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn copied_sequences_are_served_from_the_blob_store() {
    let env = Env::new();
    let seq = sim_copy(env.path(), "drive");
    let out = env.run(&["ingest", seq.to_str().unwrap(), "--copy"]);
    assert!(out.status.success(), "{}", stderr_of(&out));
    let sid = common::stdout_json(&out)["sequence_id"].as_i64().unwrap();
    let first = {
        let mut v: Vec<_> = std::fs::read_dir(seq.join("radar"))
            .unwrap()
            .map(|e| e.unwrap().path())
            .collect();
        v.sort();
        v[0].clone()
    };
    let original = std::fs::read(&first).unwrap();
    // The original may now go away: radlab serves its own copy.
    std::fs::remove_dir_all(&seq).unwrap();
    let server = env.serve(&[]);
    let client = server.client();
    let (_, scans) = get_json(
        &client,
        &server.api(&format!("/sequences/{sid}/radar-scans?limit=1")),
    )
    .await;
    let id = scans["items"][0]["id"].as_i64().unwrap();
    let bytes = client
        .get(server.api(&format!("/radar-scans/{id}/polar.png")))
        .send()
        .await
        .unwrap()
        .bytes()
        .await
        .unwrap();
    assert_eq!(bytes.to_vec(), original);
    let (_, s) = get_json(&client, &server.api(&format!("/sequences/{sid}"))).await;
    assert_eq!(s["copied"], true);
}

/// A radlab-json import larger than axum's 2 MiB extractor default (the
/// predictions of a long drive) is accepted whole.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn large_label_import_is_accepted() {
    let env = Env::new();
    let (_, sid) = env.ingest_sim();
    let server = env.serve(&[]);
    // The scans must be the sequence's radar scans (issue 20).
    let (_, listed) = get_json(
        &server.client(),
        &server.api(&format!("/sequences/{sid}/radar-scans?limit=10000")),
    )
    .await;
    let stamps: Vec<i64> = listed["items"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| s["timestamp_us"].as_i64().unwrap())
        .collect();
    let per_scan = 40_000 / stamps.len();
    let boxes: Vec<Value> = (0..per_scan)
        .map(|k| serde_json::json!({"class": "Car", "x": (k % 200) as f64, "y": 1.0, "yaw": 0.0, "l": 4.5, "w": 1.9, "score": 0.9, "track_id": format!("t{k}")}))
        .collect();
    let scans: Vec<Value> = stamps
        .iter()
        .map(|t| serde_json::json!({"timestamp_us": t, "boxes": boxes}))
        .collect();
    let doc = serde_json::json!({"format": "radlab-json", "version": 1, "frame": "radar", "scans": scans});
    let body = serde_json::to_vec(&doc).unwrap();
    assert!(body.len() > 3 * 1024 * 1024, "{} bytes", body.len());
    let r = server
        .client()
        .post(server.api(&format!("/sequences/{sid}/label-versions")))
        .header("content-type", "application/json")
        .body(body)
        .send()
        .await
        .unwrap();
    let status = r.status().as_u16();
    let v: Value = r.json().await.unwrap();
    assert_eq!(status, 201, "{v}");
    assert_eq!(v["stats"]["num_boxes"], per_scan * stamps.len(), "{v}");
}
