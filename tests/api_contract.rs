//! The HTTP contract over a real `radlab serve`, driven by its own
//! `openapi.json`: every documented operation answers bad path values, bad
//! query values and bad bodies in the documented error shape; unknown
//! routes, wrong methods and too-large bodies (with content-length and
//! chunked) too; every route of the router is documented; and every JSON
//! response of every route validates against its component schema.

use crate::common;

use std::cell::RefCell;
use std::collections::{BTreeMap, BTreeSet};
use std::io::{Read, Write};
use std::net::TcpStream;
use std::time::Duration;

use common::{Env, Server};
use serde_json::{Value, json};

const METHODS: [&str; 5] = ["get", "post", "put", "patch", "delete"];

/// A blocking client signed in as the server's admin (every route but
/// health and the OpenAPI document needs a token).
fn client(server: &Server) -> reqwest::blocking::Client {
    let mut h = reqwest::header::HeaderMap::new();
    let mut v =
        reqwest::header::HeaderValue::from_str(&format!("Bearer {}", server.token)).unwrap();
    v.set_sensitive(true);
    h.insert(reqwest::header::AUTHORIZATION, v);
    reqwest::blocking::Client::builder()
        .default_headers(h)
        .timeout(Duration::from_secs(60))
        .build()
        .unwrap()
}

fn assert_error_shape(what: &str, status: u16, headers: &reqwest::header::HeaderMap, body: &[u8]) {
    let ct = headers
        .get("content-type")
        .and_then(|v| v.to_str().ok())
        .unwrap_or("");
    assert!(
        ct.starts_with("application/json"),
        "{what}: {status} with content-type {ct:?}: {}",
        String::from_utf8_lossy(body)
    );
    let v: Value = serde_json::from_slice(body)
        .unwrap_or_else(|e| panic!("{what}: {status} body is not JSON ({e})"));
    assert!(
        v["error"]["code"].is_string() && v["error"]["message"].is_string(),
        "{what}: {status} is not the error shape: {v}"
    );
    assert!(
        headers.contains_key("x-request-id"),
        "{what}: no x-request-id"
    );
}

/// The operation documents `status` (schemathesis' status_code_conformance:
/// it found 400 and 415 answers of 47 operations that did not).
fn assert_documented(op: &Value, status: u16, what: &str) {
    let documented: Vec<&String> = op["responses"]
        .as_object()
        .map(|r| r.keys().collect())
        .unwrap_or_default();
    assert!(
        op["responses"].get(status.to_string()).is_some(),
        "{what}: answered {status}, documented only {documented:?}"
    );
}

/// Every documented `(method, path, operation)`.
fn operations(doc: &Value) -> Vec<(String, String, Value)> {
    let mut out = Vec::new();
    for (path, item) in doc["paths"].as_object().expect("paths") {
        for m in METHODS {
            if let Some(op) = item.get(m) {
                out.push((m.to_string(), path.clone(), op.clone()));
            }
        }
    }
    out
}

fn params<'a>(op: &'a Value, location: &str) -> Vec<&'a Value> {
    op["parameters"]
        .as_array()
        .map(|a| a.iter().filter(|p| p["in"] == location).collect())
        .unwrap_or_default()
}

/// The schema of a parameter, `$ref`s to components resolved.
fn resolve<'a>(doc: &'a Value, schema: &'a Value) -> &'a Value {
    match schema["$ref"].as_str() {
        Some(r) => {
            let name = r.rsplit('/').next().unwrap();
            resolve(doc, &doc["components"]["schemas"][name])
        }
        None => match schema.get("oneOf").or(schema.get("anyOf")) {
            // Option<T> as oneOf [null, T]: the non-null one.
            Some(Value::Array(a)) => a
                .iter()
                .find(|s| s["type"] != "null")
                .map(|s| resolve(doc, s))
                .unwrap_or(schema),
            _ => schema,
        },
    }
}

fn type_of(schema: &Value) -> String {
    match &schema["type"] {
        Value::String(s) => s.clone(),
        Value::Array(a) => a
            .iter()
            .filter_map(Value::as_str)
            .find(|t| *t != "null")
            .unwrap_or("string")
            .to_string(),
        _ if schema["enum"].is_array() => "string".into(),
        _ => "string".into(),
    }
}

/// Values no parameter of this schema accepts.
/// Query parameters that filter by free text.
const FREE_TEXT_QUERY: [&str; 2] = ["route", "weather"];

fn bad_values(schema: &Value) -> Vec<&'static str> {
    match type_of(schema).as_str() {
        "integer" => vec!["abc", "1e3", "1.5"],
        "number" => vec!["abc"],
        "boolean" => vec!["maybe"],
        _ => vec!["bogus-value"],
    }
}

/// The documented path with each `{param}` replaced by `value(param)`.
fn fill(path: &str, value: impl Fn(&str) -> String) -> String {
    let mut out = String::new();
    let mut rest = path;
    while let Some(i) = rest.find('{') {
        out.push_str(&rest[..i]);
        let j = rest[i..].find('}').unwrap() + i;
        out.push_str(&value(&rest[i + 1..j]));
        rest = &rest[j + 1..];
    }
    out.push_str(rest);
    out
}

fn send(
    c: &reqwest::blocking::Client,
    method: &str,
    url: &str,
    body: Option<(&str, Vec<u8>)>,
) -> (u16, reqwest::header::HeaderMap, Vec<u8>) {
    let m = reqwest::Method::from_bytes(method.to_uppercase().as_bytes()).unwrap();
    let mut r = c.request(m, url);
    if let Some((ct, b)) = body {
        r = r.header("content-type", ct).body(b);
    }
    let resp = r.send().unwrap();
    let status = resp.status().as_u16();
    let headers = resp.headers().clone();
    (status, headers, resp.bytes().unwrap().to_vec())
}

/// One raw HTTP/1.1 request: `head` then `body_chunks` as a chunked body
/// (without the final chunk, so the server must answer before the body
/// ends); returns the status line and the rest of the answer.
fn raw_chunked(server: &Server, head: &str, chunk: &[u8], chunks: usize) -> (u16, String) {
    let addr = server.url.trim_start_matches("http://");
    let mut s = TcpStream::connect(addr).unwrap();
    s.set_read_timeout(Some(Duration::from_secs(30))).unwrap();
    // A server that stopped reading makes a write block: give up after a while.
    s.set_write_timeout(Some(Duration::from_secs(5))).unwrap();
    s.write_all(head.as_bytes()).unwrap();
    for _ in 0..chunks {
        let hdr = format!("{:x}\r\n", chunk.len());
        // The server may close the connection once it answered 413.
        if s.write_all(hdr.as_bytes()).is_err()
            || s.write_all(chunk).is_err()
            || s.write_all(b"\r\n").is_err()
        {
            break;
        }
    }
    let mut buf = Vec::new();
    let mut tmp = [0u8; 8192];
    // Read until the answer's JSON body is complete or the server closes.
    loop {
        match s.read(&mut tmp) {
            Ok(0) | Err(_) => break,
            Ok(n) => buf.extend_from_slice(&tmp[..n]),
        }
        let text = String::from_utf8_lossy(&buf);
        if let Some(i) = text.find("\r\n\r\n")
            && text[i..].contains("}}")
        {
            break;
        }
    }
    let text = String::from_utf8_lossy(&buf).into_owned();
    let status = text
        .split_whitespace()
        .nth(1)
        .and_then(|s| s.parse().ok())
        .unwrap_or_else(|| panic!("no HTTP answer: {text:?}"));
    (status, text)
}

/// The routes the router registers, read from its source (so a route
/// added without an OpenAPI entry fails here).
fn router_routes() -> BTreeSet<String> {
    let src = include_str!("../server/src/api/mod.rs");
    // The unit tests at the end build routers of their own.
    let src = src.split("#[cfg(test)]").next().unwrap();
    let mut out = BTreeSet::new();
    for part in src.split(".route(").skip(1) {
        let start = part.find('"').unwrap() + 1;
        let end = part[start..].find('"').unwrap() + start;
        let path = &part[start..end];
        if path == "/" || path.ends_with(".js") || path.ends_with(".css") {
            continue; // the review UI, outside /api/v1
        }
        out.insert(format!("/api/v1{path}"));
    }
    out
}

#[test]
fn every_route_is_documented_and_answers_bad_input_in_the_error_shape() {
    let env = Env::new();
    let (_, sid) = env.ingest_sim();
    let server = env.serve_workers(0, &[]);
    let c = client(&server);
    let doc: Value = c
        .get(server.api("/openapi.json"))
        .send()
        .unwrap()
        .json()
        .unwrap();
    let ops = operations(&doc);

    // The router and the document list the same paths, and each path
    // answers exactly the documented methods (the 405's Allow header).
    let documented: BTreeSet<String> = ops.iter().map(|(_, p, _)| p.clone()).collect();
    assert_eq!(router_routes(), documented, "router paths vs openapi.json");
    let mut by_path: BTreeMap<&str, BTreeSet<String>> = BTreeMap::new();
    for (m, p, _) in &ops {
        by_path.entry(p).or_default().insert(m.to_uppercase());
    }
    for (path, methods) in &by_path {
        let url = format!("{}{}", server.url, fill(path, |_| sid.to_string()));
        // A method the path does not have.
        let probe = ["PATCH", "DELETE", "PUT"]
            .into_iter()
            .find(|m| !methods.contains(*m))
            .expect("a path without every method");
        let (status, headers, body) = send(&c, &probe.to_lowercase(), &url, None);
        assert_eq!(status, 405, "{probe} {path}");
        assert_error_shape(&format!("{probe} {path}"), status, &headers, &body);
        let allow: BTreeSet<String> = headers["allow"]
            .to_str()
            .unwrap()
            .split(',')
            .map(|m| m.trim().to_string())
            .filter(|m| m != "HEAD")
            .collect();
        assert_eq!(&allow, methods, "{path}: router methods vs openapi.json");
    }

    let mut checked = (0, 0, 0);
    for (method, path, op) in &ops {
        let what = format!("{} {path}", method.to_uppercase());
        // A bad value in each numeric path parameter: 400 naming it (a
        // string parameter such as `track_id` has no malformed value;
        // every string is a possible track id).
        for p in params(op, "path") {
            let name = p["name"].as_str().unwrap();
            if resolve(&doc, &p["schema"])["type"] == "string" {
                continue;
            }
            let url = format!(
                "{}{}",
                server.url,
                fill(path, |k| if k == name {
                    "abc".into()
                } else {
                    sid.to_string()
                })
            );
            let (status, headers, body) = send(&c, method, &url, None);
            assert_eq!(status, 400, "{what} with {name}=abc");
            assert_error_shape(&what, status, &headers, &body);
            assert_documented(op, status, &format!("{what} with {name}=abc"));
            let v: Value = serde_json::from_slice(&body).unwrap();
            assert_eq!(v["error"]["field"], name, "{what}: {v}");
            checked.0 += 1;
        }
        // A bad value in each query parameter: 400 naming it.
        let base = format!("{}{}", server.url, fill(path, |_| sid.to_string()));
        for p in params(op, "query") {
            let name = p["name"].as_str().unwrap();
            // Free-text filters (a dataset's samples by route or weather)
            // have no malformed value: any string is a possible route.
            if FREE_TEXT_QUERY.contains(&name) {
                continue;
            }
            let schema = resolve(&doc, &p["schema"]);
            for bad in bad_values(schema) {
                let url = format!("{base}?{name}={bad}");
                let (status, headers, body) = send(&c, method, &url, None);
                assert_eq!(
                    status,
                    400,
                    "{what}?{name}={bad}: {}",
                    String::from_utf8_lossy(&body)
                );
                assert_error_shape(&what, status, &headers, &body);
                assert_documented(op, status, &format!("{what}?{name}={bad}"));
                let v: Value = serde_json::from_slice(&body).unwrap();
                assert_eq!(v["error"]["field"], name, "{what}?{name}={bad}: {v}");
                checked.1 += 1;
            }
        }
        // An unknown query parameter is refused where the route has any.
        if !params(op, "query").is_empty() {
            let (status, headers, body) = send(&c, method, &format!("{base}?bogus_param=1"), None);
            assert_eq!(status, 400, "{what}?bogus_param=1");
            assert_error_shape(&what, status, &headers, &body);
            assert!(
                String::from_utf8_lossy(&body).contains("bogus_param"),
                "{what}"
            );
        }
        // A bad body: not JSON, the wrong shape, the wrong content type.
        if op.get("requestBody").is_some() {
            for (ct, body) in [
                ("application/json", b"{not json".to_vec()),
                ("application/json", br#"{"bogus_field": [1]}"#.to_vec()),
                ("application/json", b"[]".to_vec()),
                ("text/plain", br#"{"x": 1}"#.to_vec()),
            ] {
                let (status, headers, resp) = send(&c, method, &base, Some((ct, body.clone())));
                assert!(
                    (400..500).contains(&status),
                    "{what} with {ct} {:?}: {status}",
                    String::from_utf8_lossy(&body)
                );
                assert_error_shape(&what, status, &headers, &resp);
                assert_documented(op, status, &format!("{what} with a {ct} body"));
                checked.2 += 1;
            }
        }
    }
    eprintln!(
        "{} operations: {} bad path values, {} bad query values, {} bad bodies",
        ops.len(),
        checked.0,
        checked.1,
        checked.2
    );
    assert!(
        checked.0 > 20 && checked.1 > 20 && checked.2 > 20,
        "{checked:?}"
    );

    // Unknown routes, inside and outside /api/v1.
    for url in [
        server.api("/no-such-route"),
        format!("{}/no-such-page", server.url),
    ] {
        let (status, headers, body) = send(&c, "get", &url, None);
        assert_eq!(status, 404, "{url}");
        assert_error_shape(&url, status, &headers, &body);
    }
    // A client's request id is answered back.
    let r = c
        .get(server.api("/sequences/999"))
        .header("x-request-id", "test-123")
        .send()
        .unwrap();
    assert_eq!(r.headers()["x-request-id"], "test-123");
}

#[test]
fn bodies_over_the_route_limit_are_413_at_once_with_or_without_content_length() {
    let env = Env::new();
    let server = env.serve_workers(0, &[]);
    let c = client(&server);
    // With content-length: a 100 KiB body on a small route is refused from
    // the head alone, before any of the body is sent. (Sending the body
    // too made the test flaky: the server answers and closes with the
    // body unread, and the TCP reset can destroy the answer in flight.)
    let head = format!(
        "POST /api/v1/sequences HTTP/1.1\r\nhost: 127.0.0.1\r\nauthorization: Bearer {}\r\ncontent-type: application/json\r\ncontent-length: {}\r\n\r\n",
        server.token,
        100 * 1024
    );
    let (status, text) = raw_chunked(&server, &head, &[], 0);
    assert_eq!(status, 413, "{text}");
    let (head_text, body) = text.split_once("\r\n\r\n").expect("head and body");
    assert!(
        head_text
            .to_ascii_lowercase()
            .contains("content-type: application/json"),
        "{head_text}"
    );
    let json_start = body.find('{').expect("a JSON body");
    let json_end = body.rfind('}').expect("a JSON body") + 1;
    let v: Value = serde_json::from_str(&body[json_start..json_end]).unwrap();
    assert_eq!(v["error"]["code"], "payload_too_large");
    assert!(v["error"]["message"].is_string(), "{v}");
    // Under the small limit the same route parses the body (400, not 413).
    let (status, _, _) = send(
        &c,
        "post",
        &server.api("/sequences"),
        Some(("application/json", vec![b' '; 1024])),
    );
    assert_eq!(status, 400);

    // Chunked, no content-length: 413 after the limit, long before the
    // body ends (4 MiB are offered, the final chunk never sent).
    let chunk = vec![b' '; 16 * 1024];
    for path in ["/api/v1/sequences", "/api/v1/jobs", "/api/v1/schedules"] {
        let head = format!(
            "POST {path} HTTP/1.1\r\nhost: 127.0.0.1\r\nauthorization: Bearer {}\r\ncontent-type: application/json\r\ntransfer-encoding: chunked\r\n\r\n",
            server.token
        );
        let (status, text) = raw_chunked(&server, &head, &chunk, 256);
        assert_eq!(status, 413, "{path}: {text}");
        let json_start = text.find('{').expect("a JSON body");
        let v: Value = serde_json::from_str(text[json_start..].trim_end_matches(['\r', '\n', '0']))
            .unwrap_or_else(|e| panic!("{path}: {e}: {text}"));
        assert_eq!(v["error"]["code"], "payload_too_large", "{v}");
    }

    // The large routes take more than the small limit (chunked, 1 MiB,
    // then the body ends: 4xx from the body's content, not 413)...
    let addr = server.url.trim_start_matches("http://").to_string();
    for path in [
        "/api/v1/sequences/1/label-versions",
        "/api/v1/sequences/1/detections",
    ] {
        let mut s = TcpStream::connect(&addr).unwrap();
        s.set_read_timeout(Some(Duration::from_secs(30))).unwrap();
        let body = vec![b' '; 1024 * 1024];
        write!(
            s,
            "POST {path} HTTP/1.1\r\nhost: 127.0.0.1\r\nauthorization: Bearer {}\r\ncontent-type: application/json\r\ncontent-length: {}\r\nconnection: close\r\n\r\n",
            server.token,
            body.len()
        )
        .unwrap();
        s.write_all(&body).unwrap();
        let mut text = String::new();
        s.read_to_string(&mut text).ok();
        let status: u16 = text.split_whitespace().nth(1).unwrap().parse().unwrap();
        assert!(
            status != 413 && (400..500).contains(&status),
            "{path}: {text}"
        );
    }
    // ... and refuse a declared length over 512 MiB before reading it.
    for path in [
        "/api/v1/sequences/1/label-versions",
        "/api/v1/sequences/1/detections",
    ] {
        let mut s = TcpStream::connect(&addr).unwrap();
        s.set_read_timeout(Some(Duration::from_secs(30))).unwrap();
        write!(
            s,
            "POST {path} HTTP/1.1\r\nhost: 127.0.0.1\r\nauthorization: Bearer {}\r\ncontent-type: application/json\r\ncontent-length: {}\r\nconnection: close\r\n\r\n",
            server.token,
            600u64 * 1024 * 1024
        )
        .unwrap();
        let mut text = String::new();
        s.read_to_string(&mut text).ok();
        assert!(text.starts_with("HTTP/1.1 413"), "{path}: {text}");
        assert!(text.contains("payload_too_large"), "{path}: {text}");
    }
}

/// Validates `instance` against `schema` (a schema object of the OpenAPI
/// document; `$ref`s resolve to its components).
fn validate(doc: &Value, schema: &Value, instance: &Value, what: &str) {
    let root = json!({
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "allOf": [schema],
        "components": doc["components"],
    });
    let v = jsonschema::validator_for(&root).unwrap_or_else(|e| panic!("{what}: schema: {e}"));
    let errors: Vec<String> = v
        .iter_errors(instance)
        .map(|e| format!("{} at {}", e, e.instance_path()))
        .collect();
    assert!(
        errors.is_empty(),
        "{what}: the response does not match its schema:\n{}\n{}",
        errors.join("\n"),
        serde_json::to_string(instance)
            .unwrap()
            .chars()
            .take(2000)
            .collect::<String>()
    );
}

fn json_schema_of(op: &Value, status: u16) -> Option<Value> {
    op["responses"][status.to_string()]["content"]["application/json"]["schema"]
        .as_object()
        .map(|o| Value::Object(o.clone()))
}

#[test]
fn every_json_response_matches_its_schema() {
    let env = Env::new();
    let (seq_dir, sid) = env.ingest_sim();
    let vid = env.import_truth(&seq_dir, sid);
    let server = env.serve_workers(0, &[]);
    let c = client(&server);
    let doc: Value = c
        .get(server.api("/openapi.json"))
        .send()
        .unwrap()
        .json()
        .unwrap();
    let ops = operations(&doc);
    let op = |m: &str, p: &str| -> Value {
        ops.iter()
            .find(|(mm, pp, _)| mm == m && pp == p)
            .unwrap_or_else(|| panic!("{m} {p} is not documented"))
            .2
            .clone()
    };
    let validated: RefCell<BTreeSet<(String, String)>> = RefCell::new(BTreeSet::new());
    let call = |m: &str, p: &str, url: &str, body: Option<Value>, want: u16| -> Value {
        let (status, headers, bytes) = send(
            &c,
            m,
            &server.api(url),
            body.map(|b| ("application/json", serde_json::to_vec(&b).unwrap())),
        );
        assert_eq!(
            status,
            want,
            "{m} {url}: {}",
            String::from_utf8_lossy(&bytes)
        );
        let ct = headers["content-type"].to_str().unwrap().to_string();
        assert!(ct.starts_with("application/json"), "{m} {url}: {ct}");
        let v: Value = serde_json::from_slice(&bytes).unwrap();
        let schema = json_schema_of(&op(m, &format!("/api/v1{p}")), want)
            .unwrap_or_else(|| panic!("{m} {p}: no JSON schema for {want}"));
        validate(&doc, &schema, &v, &format!("{m} {url}"));
        validated
            .borrow_mut()
            .insert((m.to_string(), format!("/api/v1{p}")));
        v
    };

    // POSTs that make the ids the GETs need.
    let seq_path = seq_dir.to_str().unwrap();
    call(
        "post",
        "/sequences",
        "/sequences",
        Some(json!({"path": seq_path, "name": "again"})),
        202,
    );
    // A path inside the ingest root that does not exist: 422, documented
    // (schemathesis found it answered without being listed).
    let missing = env.path().join("no-such-drive");
    let refused = call(
        "post",
        "/sequences",
        "/sequences",
        Some(json!({"path": missing.to_str().unwrap()})),
        422,
    );
    assert_eq!(refused["error"]["code"], "unprocessable", "{refused}");
    let job = call("post", "/jobs", "/jobs", Some(json!({"kind": "noop"})), 202);
    let job_id = job["id"].as_i64().unwrap();
    call(
        "post",
        "/jobs/{id}/cancel",
        &format!("/jobs/{job_id}/cancel"),
        None,
        200,
    );
    let doc_export = {
        let r = c
            .get(server.api(&format!("/label-versions/{vid}/export")))
            .send()
            .unwrap();
        let v: Value = r.json().unwrap();
        let schema = json_schema_of(&op("get", "/api/v1/label-versions/{id}/export"), 200).unwrap();
        validate(&doc, &schema, &v, "export");
        validated
            .borrow_mut()
            .insert(("get".into(), "/api/v1/label-versions/{id}/export".into()));
        v
    };
    // A file export asked for gzip (as schemathesis' client does): the
    // whole file arrives. The file's body stream was not fused, the
    // compression layer polled it after its end and the panic cut the
    // download.
    {
        let r = c
            .get(server.api(&format!("/label-versions/{vid}/export?format=ndjson")))
            .header("accept-encoding", "gzip")
            .send()
            .unwrap();
        assert_eq!(r.status().as_u16(), 200);
        assert_eq!(r.headers()["content-encoding"], "gzip");
        let gz = r.bytes().expect("the whole gzip ndjson export");
        let mut text = String::new();
        flate2::read::GzDecoder::new(&gz[..])
            .read_to_string(&mut text)
            .expect("a complete gzip stream");
        let lines: Vec<Value> = text
            .lines()
            .map(|l| serde_json::from_str(l).unwrap())
            .collect();
        assert_eq!(
            lines.len(),
            doc_export["scans"].as_array().unwrap().len(),
            "ndjson export over gzip"
        );
    }
    let imported = call(
        "post",
        "/sequences/{id}/label-versions",
        &format!("/sequences/{sid}/label-versions?kind=predictions"),
        Some(doc_export),
        201,
    );
    let vid2 = imported["id"].as_i64().unwrap();
    let frames = call(
        "get",
        "/sequences/{id}/lidar-frames",
        &format!("/sequences/{sid}/lidar-frames?limit=3"),
        None,
        200,
    );
    let frame_id = frames["items"][0]["id"].as_i64().unwrap();
    let frame_t = frames["items"][0]["timestamp_us"].as_i64().unwrap();
    call(
        "post",
        "/sequences/{id}/detections",
        &format!("/sequences/{sid}/detections"),
        Some(
            json!({"view": "contract", "frames": [{"timestamp_us": frame_t, "boxes": [
            {"class": "Car", "x": 5.0, "y": 1.0, "z": 0.5, "l": 4.0, "w": 2.0, "h": 1.5, "yaw": 0.1, "score": 0.8}]}]}),
        ),
        201,
    );
    let eval = call(
        "post",
        "/evaluations",
        "/evaluations",
        Some(json!({"reference_version": vid, "predictions_version": vid2, "kind": "detection"})),
        202,
    );
    let eval_id = eval["id"].as_i64().unwrap();
    let run = call(
        "post",
        "/sequences/{id}/label-runs",
        &format!("/sequences/{sid}/label-runs"),
        Some(json!({"stages": ["fuse"]})),
        202,
    );
    let run_id = run["run_id"].as_i64().unwrap();
    let sched = call(
        "post",
        "/schedules",
        "/schedules",
        Some(json!({"on_new_detections": true, "stages": ["fuse"]})),
        201,
    );
    let sched_id = sched["id"].as_i64().unwrap();
    let scans = call(
        "get",
        "/sequences/{id}/radar-scans",
        &format!("/sequences/{sid}/radar-scans?limit=2"),
        None,
        200,
    );
    let scan_id = scans["items"][0]["id"].as_i64().unwrap();

    // Review and annotation: a draft of the imported truth, edited.
    let scan_ts = scans["items"][1]["timestamp_us"].as_i64().unwrap();
    let draft = call(
        "post",
        "/label-versions/{id}/drafts",
        &format!("/label-versions/{vid}/drafts"),
        None,
        201,
    );
    let did = draft["id"].as_i64().unwrap();
    let st = call(
        "get",
        "/label-versions/{id}/scans/{timestamp_us}",
        &format!("/label-versions/{did}/scans/{scan_ts}"),
        None,
        200,
    );
    let track = st["boxes"][0]["track_id"].as_str().unwrap().to_string();
    let first_box = st["boxes"][0]["box_id"].as_str().unwrap().to_string();
    let patched = {
        let r = c
            .patch(server.api(&format!("/label-versions/{did}/scans/{scan_ts}")))
            .header("if-match", st["etag"].as_str().unwrap())
            .json(&json!({"ops": [
                {"op": "add", "box": {"box_id": "contract-1", "class": "Car", "x": 12.0, "y": 3.0, "yaw": 0.1, "l": 4.0, "w": 1.8}},
                {"op": "update", "box_id": first_box, "set": {"keyframe": true}}]}))
            .send()
            .unwrap();
        assert_eq!(r.status().as_u16(), 200);
        let v: Value = r.json().unwrap();
        let p = "/api/v1/label-versions/{id}/scans/{timestamp_us}";
        validate(
            &doc,
            &json_schema_of(&op("patch", p), 200).unwrap(),
            &v,
            "PATCH scan",
        );
        // A stale etag: the conflict body with the current state.
        let r = c
            .patch(server.api(&format!("/label-versions/{did}/scans/{scan_ts}")))
            .header("if-match", st["etag"].as_str().unwrap())
            .json(&json!({"ops": [{"op": "delete", "box_id": "contract-1"}]}))
            .send()
            .unwrap();
        assert_eq!(r.status().as_u16(), 409);
        let conflict: Value = r.json().unwrap();
        validate(
            &doc,
            &json_schema_of(&op("patch", p), 409).unwrap(),
            &conflict,
            "PATCH conflict",
        );
        validated.borrow_mut().insert(("patch".into(), p.into()));
        v
    };
    let edit_id = patched["edit_id"].as_i64().unwrap();
    call(
        "post",
        "/label-versions/{id}/edits/{edit_id}/undo",
        &format!("/label-versions/{did}/edits/{edit_id}/undo"),
        None,
        200,
    );
    call(
        "post",
        "/label-versions/{id}/tracks/{track_id}/interpolate",
        &format!("/label-versions/{did}/tracks/{track}/interpolate"),
        Some(json!({})),
        422,
    );
    call(
        "post",
        "/label-versions/{id}/tracks/{track_id}/split",
        &format!("/label-versions/{did}/tracks/{track}/split"),
        Some(json!({"from_timestamp_us": scan_ts, "new_track_id": "contract-split"})),
        200,
    );
    call(
        "post",
        "/label-versions/{id}/tracks/{track_id}/merge",
        &format!("/label-versions/{did}/tracks/contract-split/merge"),
        Some(json!({"into": track})),
        200,
    );
    call(
        "put",
        "/label-versions/{id}/reviews/{timestamp_us}",
        &format!("/label-versions/{did}/reviews/{scan_ts}"),
        Some(json!({"state": "needs_fix", "comment": "check the truck"})),
        200,
    );
    call(
        "put",
        "/label-versions/{id}/track-reviews/{track_id}",
        &format!("/label-versions/{did}/track-reviews/{track}"),
        Some(json!({"state": "accepted"})),
        200,
    );
    call(
        "post",
        "/label-versions/{id}/comments",
        &format!("/label-versions/{did}/comments"),
        Some(json!({"timestamp_us": scan_ts, "x": 12.0, "y": 3.0, "text": "here"})),
        201,
    );
    call(
        "post",
        "/label-versions/{id}/scans/{timestamp_us}/doppler-hint",
        &format!("/label-versions/{did}/scans/{scan_ts}/doppler-hint"),
        Some(json!({"x": 12.0, "y": 3.0, "yaw": 0.1, "l": 4.0, "w": 1.8})),
        200,
    );
    for (p, url) in [
        (
            "/label-versions/{id}/scans",
            format!("/label-versions/{did}/scans"),
        ),
        (
            "/label-versions/{id}/history",
            format!("/label-versions/{did}/history"),
        ),
        (
            "/label-versions/{id}/tracks/{track_id}",
            format!("/label-versions/{did}/tracks/{track}"),
        ),
        (
            "/label-versions/{id}/reviews",
            format!("/label-versions/{did}/reviews"),
        ),
        (
            "/label-versions/{id}/track-reviews",
            format!("/label-versions/{did}/track-reviews"),
        ),
        (
            "/label-versions/{id}/comments",
            format!("/label-versions/{did}/comments?timestamp_us={scan_ts}"),
        ),
    ] {
        call("get", p, &url, None, 200);
    }
    // The review queue: 409 before it is computed, then the ranked items.
    call(
        "get",
        "/label-versions/{id}/review-queue",
        &format!("/label-versions/{vid}/review-queue"),
        None,
        409,
    );
    let out = env.run(&["review-queue", &vid.to_string(), "--limit", "1"]);
    assert!(out.status.success(), "{}", common::stderr_of(&out));
    call(
        "get",
        "/label-versions/{id}/review-queue",
        &format!("/label-versions/{vid}/review-queue"),
        None,
        200,
    );
    call(
        "post",
        "/label-versions/{id}/publish",
        &format!("/label-versions/{did}/publish"),
        None,
        200,
    );
    // An edit of the published version: the 409 version_published body
    // (no `current`) matches the documented 409 schema too.
    {
        let p = "/api/v1/label-versions/{id}/scans/{timestamp_us}";
        let now = call(
            "get",
            "/label-versions/{id}/scans/{timestamp_us}",
            &format!("/label-versions/{did}/scans/{scan_ts}"),
            None,
            200,
        );
        let r = c
            .patch(server.api(&format!("/label-versions/{did}/scans/{scan_ts}")))
            .header("if-match", now["etag"].as_str().unwrap())
            .json(&json!({"ops": []}))
            .send()
            .unwrap();
        assert_eq!(r.status().as_u16(), 409);
        let v: Value = r.json().unwrap();
        assert_eq!(v["error"]["code"], "version_published", "{v}");
        validate(
            &doc,
            &json_schema_of(&op("patch", p), 409).unwrap(),
            &v,
            "PATCH of a published version",
        );
    }

    // Datasets: a route and weather, a dataset built on the command line,
    // and one posted (no worker runs here: it stays building).
    call(
        "patch",
        "/sequences/{id}",
        &format!("/sequences/{sid}"),
        Some(json!({"route": "urban", "weather": "clear"})),
        200,
    );
    let out = env.run(&[
        "dataset",
        "create",
        "contract",
        "--version",
        &vid.to_string(),
        "--train",
        &sid.to_string(),
        "--wait",
    ]);
    assert!(out.status.success(), "{}", common::stderr_of(&out));
    let ds_id = common::stdout_json(&out)["dataset_id"].as_i64().unwrap();
    call(
        "post",
        "/datasets",
        "/datasets",
        Some(
            json!({"name": "posted", "items": [{"sequence_id": sid, "label_version_id": vid}],
                    "split": {"train": [sid]}}),
        ),
        202,
    );
    call("get", "/datasets", "/datasets", None, 200);
    call(
        "get",
        "/datasets/{id}",
        &format!("/datasets/{ds_id}"),
        None,
        200,
    );
    call(
        "get",
        "/datasets/{id}/samples",
        &format!("/datasets/{ds_id}/samples?split=train&frames=2&limit=3"),
        None,
        200,
    );

    // Every GET with a JSON answer.
    for (p, url) in [
        ("/health", "/health".to_string()),
        ("/me", "/me".to_string()),
        ("/openapi.json", "/openapi.json".to_string()),
        ("/sequences", "/sequences".to_string()),
        ("/sequences/{id}", format!("/sequences/{sid}")),
        (
            "/sequences/{id}/detection-sets",
            format!("/sequences/{sid}/detection-sets"),
        ),
        (
            "/sequences/{id}/label-versions",
            format!("/sequences/{sid}/label-versions"),
        ),
        (
            "/sequences/{id}/ego-velocities",
            format!("/sequences/{sid}/ego-velocities"),
        ),
        ("/radar-scans/{id}", format!("/radar-scans/{scan_id}")),
        (
            "/radar-scans/{id}/boxes",
            format!("/radar-scans/{scan_id}/boxes?version={vid}"),
        ),
        ("/lidar-frames/{id}", format!("/lidar-frames/{frame_id}")),
        (
            "/lidar-frames/{id}/points",
            format!("/lidar-frames/{frame_id}/points?format=json&sweeps=2"),
        ),
        ("/label-versions/{id}", format!("/label-versions/{vid}")),
        (
            "/label-versions/{id}/evaluations",
            format!("/label-versions/{vid}/evaluations"),
        ),
        (
            "/label-versions/{a}/diff/{b}",
            format!("/label-versions/{vid}/diff/{vid2}"),
        ),
        ("/evaluations/{id}", format!("/evaluations/{eval_id}")),
        ("/label-runs/{id}", format!("/label-runs/{run_id}")),
        ("/schedules", "/schedules".to_string()),
        ("/schedules/{id}", format!("/schedules/{sched_id}")),
        ("/jobs", "/jobs".to_string()),
        ("/jobs/{id}", format!("/jobs/{job_id}")),
    ] {
        call("get", p, &url, None, 200);
    }
    // The non-JSON answers: their documented content type.
    for (p, url, ct) in [
        (
            "/datasets/{id}/export",
            format!("/datasets/{ds_id}/export?format=ndjson"),
            "application/x-tar",
        ),
        (
            "/radar-scans/{id}/polar.png",
            format!("/radar-scans/{scan_id}/polar.png"),
            "image/png",
        ),
        (
            "/radar-scans/{id}/cartesian.png",
            format!("/radar-scans/{scan_id}/cartesian.png"),
            "image/png",
        ),
        (
            "/lidar-frames/{id}/points",
            format!("/lidar-frames/{frame_id}/points"),
            "application/octet-stream",
        ),
        (
            "/jobs/{id}/events",
            format!("/jobs/{job_id}/events"),
            "text/event-stream",
        ),
        (
            "/radar-scans/{id}/lidar-points",
            format!("/radar-scans/{scan_id}/lidar-points"),
            "application/octet-stream",
        ),
        (
            "/radar-scans/{id}/motion.png",
            format!("/radar-scans/{scan_id}/motion.png"),
            "image/png",
        ),
    ] {
        let r = c.get(server.api(&url)).send().unwrap();
        assert_eq!(r.status().as_u16(), 200, "{url}");
        let got = r.headers()["content-type"].to_str().unwrap().to_string();
        assert!(got.starts_with(ct), "{url}: {got}");
        let o = op("get", &format!("/api/v1{p}"));
        assert!(
            o["responses"]["200"]["content"][ct].is_object(),
            "{p}: {ct} not documented"
        );
        validated
            .borrow_mut()
            .insert(("get".into(), format!("/api/v1{p}")));
    }
    // The events of the (cancelled, so ended) job: each event, as an SSE
    // reader parses it, matches the documented schema (it was `string`).
    {
        let text = c
            .get(server.api(&format!("/jobs/{job_id}/events")))
            .send()
            .unwrap()
            .text()
            .unwrap();
        let schema = op("get", "/api/v1/jobs/{id}/events")["responses"]["200"]["content"]
            ["text/event-stream"]["schema"]
            .clone();
        let mut events = 0;
        for block in text.split("\n\n") {
            let mut ev = serde_json::Map::new();
            let mut data = Vec::new();
            for line in block.lines() {
                if let Some(v) = line.strip_prefix("event:") {
                    ev.insert("event".into(), json!(v.trim()));
                } else if let Some(v) = line.strip_prefix("data:") {
                    data.push(v.strip_prefix(' ').unwrap_or(v).to_string());
                }
            }
            if data.is_empty() {
                continue; // a keep-alive comment
            }
            ev.insert("data".into(), json!(data.join("\n")));
            let ev = Value::Object(ev);
            validate(&doc, &schema, &ev, "job event");
            let job: Value = serde_json::from_str(ev["data"].as_str().unwrap()).unwrap();
            validate(
                &doc,
                &json!({"$ref": "#/components/schemas/JobDto"}),
                &job,
                "job event data",
            );
            events += 1;
        }
        assert!(events >= 1, "no event in {text:?}");
    }
    let (status, _, _) = send(
        &c,
        "delete",
        &server.api(&format!("/schedules/{sched_id}")),
        None,
    );
    assert_eq!(status, 204);
    validated
        .borrow_mut()
        .insert(("delete".into(), "/api/v1/schedules/{id}".into()));

    // Nothing documented was left out.
    let all: BTreeSet<(String, String)> =
        ops.iter().map(|(m, p, _)| (m.clone(), p.clone())).collect();
    let validated = validated.into_inner();
    let missing: Vec<_> = all.difference(&validated).collect();
    assert!(missing.is_empty(), "operations not checked: {missing:?}");
    let schemas = doc["components"]["schemas"].as_object().unwrap().len();
    eprintln!(
        "{} operations validated, {schemas} component schemas",
        all.len()
    );
}
