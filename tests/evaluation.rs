//! Evaluation end to end: `radlab eval` on files and `POST /evaluations` as a
//! job over two stored label versions give the same metrics object; a version
//! scored against itself is perfect; bad input is named.

use crate::common;

use std::time::{Duration, Instant};

use common::{Env, sim_copy, stderr_of, stdout_json};
use serde_json::{Value, json};

/// Predictions made from the truth: every 7th box dropped, x shifted
/// 0.25 m, and one track's id changed half way (an identity switch).
fn perturb(truth: &Value) -> Value {
    let mut doc = truth.clone();
    doc["kind"] = json!("predictions");
    let scans = doc["scans"].as_array_mut().unwrap();
    let n_scans = scans.len();
    let victim = scans[0]["boxes"][0]["track_id"].clone();
    let mut k = 0usize;
    for (si, s) in scans.iter_mut().enumerate() {
        let boxes = s["boxes"].as_array_mut().unwrap();
        boxes.retain(|_| {
            k += 1;
            !k.is_multiple_of(7)
        });
        for b in boxes.iter_mut() {
            b["x"] = json!(b["x"].as_f64().unwrap() + 0.25);
            b["score"] = json!(0.9);
            if si >= n_scans / 2 && b["track_id"] == victim {
                b["track_id"] = json!("switched-id");
            }
        }
    }
    doc
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn cli_and_api_evaluations_agree() {
    let env = Env::new();
    let seq = sim_copy(env.path(), "drive");
    let out = env.run(&["ingest", seq.to_str().unwrap()]);
    assert!(out.status.success(), "{}", stderr_of(&out));
    let sid = stdout_json(&out)["sequence_id"]
        .as_i64()
        .unwrap()
        .to_string();

    let truth_path = seq.join("groundtruth/radar_boxes.json");
    let truth: Value = serde_json::from_slice(&std::fs::read(&truth_path).unwrap()).unwrap();
    let pred_path = env.path().join("pred.json");
    std::fs::write(&pred_path, serde_json::to_vec(&perturb(&truth)).unwrap()).unwrap();

    // Files: the CLI.
    let cli = env.run(&[
        "eval",
        "--reference",
        truth_path.to_str().unwrap(),
        "--predictions",
        pred_path.to_str().unwrap(),
    ]);
    assert!(cli.status.success(), "{}", stderr_of(&cli));
    let cli_metrics = stdout_json(&cli);
    let mota = cli_metrics["tracking"]["MOTA"].as_f64().unwrap();
    assert!(mota > 0.5 && mota < 1.0, "MOTA {mota}");
    assert!(
        cli_metrics["tracking"]["IDSW"].as_i64().unwrap() >= 1,
        "{cli_metrics}"
    );
    assert!(cli_metrics["tracking"]["FN"].as_i64().unwrap() > 0);
    assert_eq!(cli_metrics["speed_bins"].as_array().unwrap().len(), 5);

    // Stored versions: the job.
    let imp = |file: &std::path::Path, kind: &str| {
        let o = env.run(&[
            "import-labels",
            &sid,
            "--file",
            file.to_str().unwrap(),
            "--kind",
            kind,
        ]);
        assert!(o.status.success(), "{}", stderr_of(&o));
        stdout_json(&o)["label_version_id"].as_i64().unwrap()
    };
    let v_ref = imp(&truth_path, "radar");
    let v_pred = imp(&pred_path, "predictions");
    let server = env.serve(&[]);
    let client = server.client();
    let post = |body: Value| {
        let c = client.clone();
        let url = server.api("/evaluations");
        async move { c.post(url).json(&body).send().await.unwrap() }
    };
    let wait = |id: i64| {
        let c = client.clone();
        let url = server.api(&format!("/evaluations/{id}"));
        async move {
            let start = Instant::now();
            loop {
                let v: Value = c.get(&url).send().await.unwrap().json().await.unwrap();
                if v["status"] == "succeeded" || v["status"] == "failed" {
                    return v;
                }
                assert!(
                    start.elapsed() < Duration::from_secs(60),
                    "evaluation {id} did not finish: {v}"
                );
                tokio::time::sleep(Duration::from_millis(100)).await;
            }
        }
    };
    let r = post(json!({"reference_version": v_ref, "predictions_version": v_pred})).await;
    assert_eq!(r.status().as_u16(), 202);
    let id = r.json::<Value>().await.unwrap()["id"].as_i64().unwrap();
    let ev = wait(id).await;
    assert_eq!(ev["status"], "succeeded", "{ev}");
    assert_eq!(ev["metrics"], cli_metrics, "the job and the CLI disagree");
    let listed: Value = client
        .get(server.api(&format!("/label-versions/{v_pred}/evaluations")))
        .send()
        .await
        .unwrap()
        .json()
        .await
        .unwrap();
    assert_eq!(listed["items"][0]["id"], id);

    // The truth against itself is perfect.
    let r = post(json!({"reference_version": v_ref, "predictions_version": v_ref, "kind": "both"}))
        .await;
    let self_id = r.json::<Value>().await.unwrap()["id"].as_i64().unwrap();
    let m = wait(self_id).await["metrics"].clone();
    for k in ["MOTA", "IDF1", "HOTA", "DetA", "AssA"] {
        assert!(
            (m["tracking"][k].as_f64().unwrap() - 1.0).abs() < 1e-9,
            "{k} = {}",
            m["tracking"][k]
        );
    }
    assert_eq!(m["tracking"]["IDSW"], 0);
    assert!((m["detection"]["ap"]["0.7"].as_f64().unwrap() - 1.0).abs() < 1e-9);

    // Bad requests name what is wrong.
    let r = post(json!({"reference_version": v_ref, "predictions_version": 99999})).await;
    assert_eq!(r.status().as_u16(), 404);
    let lidar_ref = 1; // the lidar-reference version made by ingest
    let r = post(json!({"reference_version": lidar_ref, "predictions_version": v_pred})).await;
    assert_eq!(r.status().as_u16(), 400);
    let msg = r.json::<Value>().await.unwrap()["error"]["message"]
        .as_str()
        .unwrap()
        .to_string();
    assert!(
        msg.contains("predictions_version") && msg.contains("frame"),
        "{msg}"
    );
    let r = post(
        json!({"reference_version": v_ref, "predictions_version": v_pred, "kind": "nonsense"}),
    )
    .await;
    assert_eq!(r.status().as_u16(), 400);
}

#[test]
fn cli_eval_names_bad_files_and_boxes() {
    let env = Env::new();
    let good = env.path().join("good.json");
    std::fs::write(&good, r#"{"format":"radlab-json","version":1,"frame":"radar","scans":[{"timestamp_us":1,"boxes":[{"class":"Car","x":1,"y":2,"yaw":0,"l":4,"w":2}]}]}"#).unwrap();
    let not_json = env.path().join("other.json");
    std::fs::write(&not_json, r#"{"frames": []}"#).unwrap();
    let out = env.run(&[
        "eval",
        "--reference",
        good.to_str().unwrap(),
        "--predictions",
        not_json.to_str().unwrap(),
    ]);
    assert!(!out.status.success());
    assert!(
        stderr_of(&out).contains("other.json"),
        "{}",
        stderr_of(&out)
    );
    let bad = env.path().join("bad.json");
    std::fs::write(&bad, r#"{"format":"radlab-json","version":1,"frame":"radar","scans":[{"timestamp_us":1,"boxes":[{"class":"Car","x":1,"y":2,"yaw":0,"l":4,"w":2},{"class":"Car","x":1,"y":2,"yaw":0,"l":-4,"w":2,"score":0.5}]}]}"#).unwrap();
    let out = env.run(&[
        "eval",
        "--reference",
        good.to_str().unwrap(),
        "--predictions",
        bad.to_str().unwrap(),
    ]);
    let err = stderr_of(&out);
    assert!(!out.status.success());
    assert!(
        err.contains("bad.json") && err.contains("scans[0]") && err.contains("boxes[1]"),
        "{err}"
    );
}
