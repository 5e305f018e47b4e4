//! Streamed routes with and without response compression: every byte of the
//! body arrives, compressed or not, and decodes to the same document.
//!
//! Regression: a label export requested with `Accept-Encoding: gzip` ended
//! early (0 bytes for small versions) and the server logged `Unfold must not
//! be polled after it returned Poll::Ready(None)`: the compression layer
//! polls a body once more after its end, and a bare `stream::unfold` panics
//! then.

use crate::common;

use std::io::Read as _;

use common::Env;
use serde_json::Value;

async fn fetch(
    client: &reqwest::Client,
    url: &str,
    encoding: Option<&str>,
) -> (u16, Option<String>, Vec<u8>) {
    let mut req = client.get(url);
    if let Some(e) = encoding {
        req = req.header("accept-encoding", e);
    }
    let r = req.send().await.unwrap();
    let status = r.status().as_u16();
    let ce = r
        .headers()
        .get("content-encoding")
        .map(|v| v.to_str().unwrap().to_string());
    (status, ce, r.bytes().await.unwrap().to_vec())
}

fn gunzip(bytes: &[u8]) -> Vec<u8> {
    let mut out = Vec::new();
    flate2::read::GzDecoder::new(bytes)
        .read_to_end(&mut out)
        .expect("a complete gzip stream");
    out
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn label_export_is_whole_with_and_without_gzip() {
    let env = Env::new();
    let (seq_dir, sid) = env.ingest_sim();
    let vid = env.import_truth(&seq_dir, sid);
    let server = env.serve_workers(0, &[]);
    let client = server.client();
    let url = server.api(&format!("/label-versions/{vid}/export"));

    let (status, ce, plain) = fetch(&client, &url, None).await;
    assert_eq!(status, 200);
    assert_eq!(ce, None);
    let doc: Value = serde_json::from_slice(&plain).expect("plain export is JSON");
    let truth: Value = serde_json::from_slice(
        &std::fs::read(seq_dir.join("groundtruth/radar_boxes.json")).unwrap(),
    )
    .unwrap();
    let n_scans = truth["scans"].as_array().unwrap().len();
    assert!(n_scans > 4, "the drive has scans");
    assert_eq!(doc["scans"].as_array().unwrap().len(), n_scans);

    for encoding in ["gzip", "gzip, deflate, br", "identity"] {
        let (status, ce, body) = fetch(&client, &url, Some(encoding)).await;
        assert_eq!(status, 200, "{encoding}");
        let decoded = match ce.as_deref() {
            Some("gzip") => gunzip(&body),
            None => body,
            Some(other) => panic!("unexpected content-encoding {other} for {encoding}"),
        };
        assert_eq!(
            decoded, plain,
            "export with Accept-Encoding: {encoding} differs"
        );
    }
    // The server is still healthy after the compressed streams ended.
    let (status, _, _) = fetch(&client, &server.api("/health"), Some("gzip")).await;
    assert_eq!(status, 200);
}
