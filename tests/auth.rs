//! Users, tokens and roles over the real binary and HTTP: every route of
//! the OpenAPI document is walked with no token, a revoked one, too low a
//! role and the right one; read-only tokens; authorship; the Host check,
//! JSON-only bodies and closed CORS; the failed-authentication limiter;
//! and no token in any log line.

use crate::common;

use std::io::{BufRead, BufReader};
use std::process::Stdio;

use common::{Env, Server, client_with_token, stderr_of, stdout_json};
use reqwest::Method;
use serde_json::{Value, json};

fn rt() -> tokio::runtime::Runtime {
    tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .unwrap()
}

fn scalar(env: &Env, sql: &str) -> i64 {
    env.scalar(sql)
}

/// The contract's roles (docs/design/interfaces.md, "Authentication and roles"):
/// reads need viewer; drafts/edits annotator; reviews/publishing reviewer;
/// every other write admin.
fn expected_role(method: &str, path: &str) -> Option<&'static str> {
    let p = path.trim_start_matches("/api/v1");
    if method == "GET" {
        return (!matches!(p, "/health" | "/openapi.json")).then_some("viewer");
    }
    let seg: Vec<&str> = p.split('/').collect();
    let last = seg.last().copied().unwrap_or("");
    Some(match (method, seg.get(1).copied(), last) {
        (
            "POST",
            Some("label-versions"),
            "drafts" | "interpolate" | "comments" | "undo" | "split" | "merge" | "doppler-hint",
        ) => "annotator",
        ("PATCH", Some("label-versions"), _) if p.contains("/scans/") => "annotator",
        ("POST", Some("label-versions"), "publish") => "reviewer",
        ("PUT", Some("label-versions"), _)
            if p.contains("/reviews/") || p.contains("/track-reviews/") =>
        {
            "reviewer"
        }
        _ => "admin",
    })
}

const ROLES: [&str; 4] = ["viewer", "annotator", "reviewer", "admin"];

struct Tokens {
    by_role: Vec<(&'static str, String)>,
    revoked: String,
    read_only_admin: String,
    malformed: String,
}

/// One user per role, a revoked admin token and a read-only admin token.
fn tokens(env: &Env) -> Tokens {
    let mut by_role = Vec::new();
    for r in ROLES {
        let t = if r == "admin" {
            env.admin_token()
        } else {
            env.add_user(&format!("{r}-user"), r)
        };
        by_role.push((r, t));
    }
    let v = env.run_json(&["token", "create", "--user", "admin"]);
    let revoked = v["token"].as_str().unwrap().to_string();
    let id = v["token_id"].as_str().unwrap();
    let out = env.run(&["token", "revoke", id]);
    assert!(out.status.success(), "{}", stderr_of(&out));
    let ro = env.run_json(&["token", "create", "--user", "admin", "--read-only"]);
    Tokens {
        by_role,
        revoked,
        read_only_admin: ro["token"].as_str().unwrap().to_string(),
        malformed: "rl_nothex_x".into(),
    }
}

async fn call(server: &Server, token: Option<&str>, method: &str, path: &str) -> (u16, Value) {
    let client = match token {
        Some(t) => client_with_token(t),
        None => reqwest::Client::new(),
    };
    let m = Method::from_bytes(method.as_bytes()).unwrap();
    let mut req = client.request(m.clone(), format!("{}{path}", server.url));
    if !matches!(m, Method::GET | Method::HEAD | Method::DELETE) {
        req = req.json(&json!({}));
    }
    let r = req
        .timeout(std::time::Duration::from_secs(30))
        .send()
        .await
        .unwrap();
    let status = r.status().as_u16();
    // An event stream answers its headers at once; its body is not needed.
    if r.headers()
        .get("content-type")
        .is_some_and(|c| c.to_str().unwrap_or("").starts_with("text/event-stream"))
    {
        return (status, Value::Null);
    }
    let body = r.bytes().await.unwrap_or_default();
    (status, serde_json::from_slice(&body).unwrap_or(Value::Null))
}

#[test]
fn every_openapi_route_needs_a_valid_token_and_the_right_role() {
    let env = Env::new();
    let tokens = tokens(&env);
    let server = env.serve_workers(0, &[("RADLAB_AUTH_FAILURES_PER_MINUTE", "100000")]);
    rt().block_on(async {
        let (s, doc) = call(&server, None, "GET", "/api/v1/openapi.json").await;
        assert_eq!(s, 200, "openapi.json is open");
        let paths = doc["paths"].as_object().expect("paths");
        let mut checked = 0;
        let mut mutating = 0;
        for (path, item) in paths {
            for method in item.as_object().unwrap().keys() {
                let method = method.to_ascii_uppercase();
                if !["GET", "POST", "PUT", "PATCH", "DELETE"].contains(&method.as_str()) {
                    continue;
                }
                // Path parameters: an id no row has.
                let concrete: String = path
                    .split('/')
                    .map(|s| if s.starts_with('{') { "999999" } else { s })
                    .collect::<Vec<_>>()
                    .join("/");
                let what = format!("{method} {path}");
                let Some(needed) = expected_role(&method, path) else {
                    let (s, _) = call(&server, None, &method, &concrete).await;
                    assert_eq!(s, 200, "{what} is open");
                    continue;
                };
                checked += 1;
                for (label, token) in [
                    ("no token", None),
                    ("a revoked token", Some(tokens.revoked.as_str())),
                    ("a malformed token", Some(tokens.malformed.as_str())),
                ] {
                    let (s, b) = call(&server, token, &method, &concrete).await;
                    assert_eq!(s, 401, "{what} with {label}: {b}");
                    assert_eq!(b["error"]["code"], "unauthenticated", "{what}: {b}");
                }
                let rank = ROLES.iter().position(|r| *r == needed).unwrap();
                for (role, token) in &tokens.by_role {
                    let (s, b) = call(&server, Some(token), &method, &concrete).await;
                    let r = ROLES.iter().position(|x| x == role).unwrap();
                    if r < rank {
                        assert_eq!(s, 403, "{what} as {role}: {b}");
                        assert_eq!(b["error"]["code"], "forbidden", "{what}: {b}");
                        let msg = b["error"]["message"].as_str().unwrap();
                        assert!(
                            msg.contains(&format!("needs role {needed}")),
                            "{what}: {msg}"
                        );
                    } else {
                        assert!(s != 401 && s != 403, "{what} as {role}: {s} {b}");
                        // The route exists (the document and the router agree).
                        let msg = b["error"]["message"].as_str().unwrap_or("");
                        assert!(!msg.starts_with("no API route"), "{what}: {msg}");
                    }
                }
                let (s, b) = call(&server, Some(&tokens.read_only_admin), &method, &concrete).await;
                if needed == "viewer" {
                    assert!(s != 401 && s != 403, "{what} read-only: {s} {b}");
                } else {
                    mutating += 1;
                    assert_eq!(s, 403, "{what} with a read-only admin token: {b}");
                    let msg = b["error"]["message"].as_str().unwrap();
                    assert!(msg.contains("read-only"), "{msg}");
                }
            }
        }
        assert!(checked >= 30, "only {checked} routes in openapi.json");
        assert!(mutating >= 8, "only {mutating} mutating routes");
    });
}

#[test]
fn read_only_tokens_list_and_export_but_create_nothing_and_writes_have_authors() {
    let env = Env::new();
    let (seq_dir, sid) = env.ingest_sim();
    let truth = env.import_truth(&seq_dir, sid);
    let admin_id = {
        env.admin_token();
        scalar(&env, "SELECT id FROM users WHERE name = 'admin'")
    };
    let ro = env.run_json(&[
        "token",
        "create",
        "--user",
        "admin",
        "--read-only",
        "--expires-in-days",
        "2",
    ]);
    // A fresh connection per request: the server refuses a read-only write
    // before reading its body and then closes the connection, so a pooled
    // connection would fail the next request with a broken pipe (a known
    // defect, listed under issue 20).
    let ro = {
        let mut h = reqwest::header::HeaderMap::new();
        h.insert(
            reqwest::header::AUTHORIZATION,
            reqwest::header::HeaderValue::from_str(&format!(
                "Bearer {}",
                ro["token"].as_str().unwrap()
            ))
            .unwrap(),
        );
        reqwest::Client::builder()
            .default_headers(h)
            .pool_max_idle_per_host(0)
            .build()
            .unwrap()
    };
    let server = env.serve_workers(0, &[]);
    let admin = server.client();
    let doc = std::fs::read(seq_dir.join("groundtruth/radar_boxes.json")).unwrap();
    rt().block_on(async {
        let list: Value = ro
            .get(server.api("/sequences"))
            .send()
            .await
            .unwrap()
            .json()
            .await
            .unwrap();
        assert_eq!(list["total"], 1, "{list}");
        let export = ro
            .get(server.api(&format!("/label-versions/{truth}/export")))
            .send()
            .await
            .unwrap();
        assert_eq!(export.status(), 200);
        let bytes = export.bytes().await.unwrap();
        let exported: Value = serde_json::from_slice(&bytes).unwrap();
        assert_eq!(exported["label_version_id"], truth);
        let me: Value = ro
            .get(server.api("/me"))
            .send()
            .await
            .unwrap()
            .json()
            .await
            .unwrap();
        assert_eq!(
            me,
            json!({"user_id": admin_id, "name": "admin", "role": "admin", "read_only": true})
        );

        let versions_before = scalar(&env, "SELECT COUNT(*) FROM label_versions");
        let r = ro
            .post(server.api(&format!("/sequences/{sid}/label-versions?kind=manual")))
            .header("content-type", "application/json")
            .body(doc.clone())
            .send()
            .await
            .unwrap();
        assert_eq!(r.status(), 403);
        let b: Value = r.json().await.unwrap();
        assert!(
            b["error"]["message"]
                .as_str()
                .unwrap()
                .contains("needs role admin"),
            "{b}"
        );
        assert_eq!(
            scalar(&env, "SELECT COUNT(*) FROM label_versions"),
            versions_before
        );
        // No body: the server refuses before reading one, and a client still
        // writing a body may see the connection close first.
        let r = ro
            .post(server.api("/jobs"))
            .header("content-type", "application/json")
            .send()
            .await
            .unwrap();
        assert_eq!(r.status(), 403);
        assert_eq!(scalar(&env, "SELECT COUNT(*) FROM jobs"), 0);

        // The admin's writes carry the admin as author.
        let r = admin
            .post(server.api(&format!("/sequences/{sid}/label-versions?kind=manual")))
            .header("content-type", "application/json")
            .body(doc)
            .send()
            .await
            .unwrap();
        assert_eq!(r.status(), 201);
        let v: Value = r.json().await.unwrap();
        let vid = v["id"].as_i64().unwrap();
        let r = admin
            .post(server.api("/jobs"))
            .json(&json!({"kind": "noop", "params": {}, "idempotency_key": "k1"}))
            .send()
            .await
            .unwrap();
        assert_eq!(r.status(), 202);
        let job: Value = r.json().await.unwrap();
        let r = admin
            .post(server.api("/schedules"))
            .json(&json!({"cron": "0 0 * * *", "sequences": [sid], "stages": ["fuse"]}))
            .send()
            .await
            .unwrap();
        let status = r.status();
        let schedule: Value = r.json().await.unwrap();
        assert_eq!(status, 201, "{schedule}");
        let r = admin
            .post(server.api(&format!("/sequences/{sid}/label-runs")))
            .json(&json!({"stages": ["fuse", "track"]}))
            .send()
            .await
            .unwrap();
        let status = r.status();
        let run: Value = r.json().await.unwrap();
        assert_eq!(status, 202, "{run}");
        for sql in [
            format!("SELECT created_by FROM label_versions WHERE id = {vid}"),
            format!("SELECT created_by FROM jobs WHERE id = {}", job["id"]),
            format!(
                "SELECT created_by FROM schedules WHERE id = {}",
                schedule["id"]
            ),
            format!(
                "SELECT created_by FROM label_runs WHERE id = {}",
                run["run_id"]
            ),
            format!(
                "SELECT MIN(created_by) FROM jobs WHERE run_id = {}",
                run["run_id"]
            ),
            format!(
                "SELECT MAX(created_by) FROM jobs WHERE run_id = {}",
                run["run_id"]
            ),
        ] {
            assert_eq!(scalar(&env, &sql), admin_id, "{sql}");
        }
        // Versions imported on the host by the command line have no user.
        assert_eq!(
            scalar(
                &env,
                &format!("SELECT COALESCE(created_by, -7) FROM label_versions WHERE id = {truth}")
            ),
            -7
        );
    });
}

#[test]
fn browser_defences_host_json_bodies_and_closed_cors() {
    let env = Env::new();
    let server = env.serve_workers(0, &[("RADLAB_ALLOWED_HOSTS", "labels.example")]);
    let admin = server.client();
    rt().block_on(async {
        // DNS rebinding: a foreign Host is refused, on the API and the UI.
        for path in ["/api/v1/health", "/", "/api/v1/sequences"] {
            let r = admin
                .get(format!("{}{path}", server.url))
                .header("host", "evil.example")
                .send()
                .await
                .unwrap();
            assert_eq!(r.status(), 421, "{path}");
            let b: Value = r.json().await.unwrap();
            assert_eq!(b["error"]["code"], "host_not_allowed", "{b}");
        }
        for host in ["labels.example:8080", "localhost", "[::1]:1"] {
            let r = admin
                .get(server.api("/health"))
                .header("host", host)
                .send()
                .await
                .unwrap();
            assert_eq!(r.status(), 200, "{host}");
        }
        // A page elsewhere can send text/plain or an empty POST without a
        // preflight, but not an Authorization header: 401.
        let anon = reqwest::Client::new();
        let r = anon
            .post(server.api("/jobs"))
            .header("content-type", "text/plain")
            .body(r#"{"kind": "noop"}"#)
            .send()
            .await
            .unwrap();
        assert_eq!(r.status(), 401);
        let r = anon
            .post(server.api("/jobs/1/cancel"))
            .send()
            .await
            .unwrap();
        assert_eq!(r.status(), 401);
        // Even with a token, a JSON route takes JSON only.
        let r = admin
            .post(server.api("/jobs"))
            .header("content-type", "text/plain")
            .body(r#"{"kind": "noop", "params": {}}"#)
            .send()
            .await
            .unwrap();
        assert_eq!(r.status(), 415);
        let b: Value = r.json().await.unwrap();
        assert_eq!(b["error"]["code"], "unsupported_media_type", "{b}");
        assert_eq!(scalar(&env, "SELECT COUNT(*) FROM jobs"), 0);
        // CORS stays closed: no Access-Control-Allow-Origin on a preflight
        // or on a response.
        let r = anon
            .request(Method::OPTIONS, server.api("/jobs"))
            .header("origin", "https://evil.example")
            .header("access-control-request-method", "POST")
            .header(
                "access-control-request-headers",
                "authorization,content-type",
            )
            .send()
            .await
            .unwrap();
        assert!(r.headers().get("access-control-allow-origin").is_none());
        let r = admin
            .get(server.api("/sequences"))
            .header("origin", "https://evil.example")
            .send()
            .await
            .unwrap();
        assert_eq!(r.status(), 200);
        assert!(r.headers().get("access-control-allow-origin").is_none());
    });
    drop(server);
    // Configured, CORS answers the listed origin only.
    let server = env.serve_workers(0, &[("RADLAB_CORS_ORIGINS", "https://labels.example")]);
    rt().block_on(async {
        let anon = reqwest::Client::new();
        for (origin, allowed) in [
            ("https://labels.example", true),
            ("https://evil.example", false),
        ] {
            let r = anon
                .request(Method::OPTIONS, server.api("/jobs"))
                .header("origin", origin)
                .header("access-control-request-method", "POST")
                .header(
                    "access-control-request-headers",
                    "authorization,content-type",
                )
                .send()
                .await
                .unwrap();
            let acao = r
                .headers()
                .get("access-control-allow-origin")
                .map(|v| v.to_str().unwrap().to_string());
            assert_eq!(
                acao.as_deref() == Some(origin),
                allowed,
                "{origin}: {acao:?}"
            );
        }
    });
}

#[test]
fn failed_authentications_are_rate_limited_per_client() {
    let env = Env::new();
    let server = env.serve_workers(0, &[("RADLAB_AUTH_FAILURES_PER_MINUTE", "3")]);
    rt().block_on(async {
        let bad = client_with_token(&format!("rl_0123456789ab_{}", "a".repeat(64)));
        for _ in 0..3 {
            let r = bad.get(server.api("/sequences")).send().await.unwrap();
            assert_eq!(r.status(), 401);
        }
        // Over the limit: refused before the token is looked at, even a good one.
        for c in [bad, server.client()] {
            let r = c.get(server.api("/sequences")).send().await.unwrap();
            assert_eq!(r.status(), 429);
            assert!(r.headers().get("retry-after").is_some());
            let b: Value = r.json().await.unwrap();
            assert_eq!(b["error"]["code"], "too_many_requests", "{b}");
        }
        // Open routes stay open.
        let r = reqwest::get(server.api("/health")).await.unwrap();
        assert_eq!(r.status(), 200);
    });
}

#[test]
fn no_token_reaches_the_server_log() {
    let env = Env::new();
    let admin = env.admin_token();
    let v = env.run_json(&["token", "create", "--user", "admin"]);
    let revoked = v["token"].as_str().unwrap().to_string();
    let out = env.run(&["token", "revoke", v["token_id"].as_str().unwrap()]);
    assert!(out.status.success(), "{}", stderr_of(&out));
    let log_path = env.path().join("serve.log");
    let log = std::fs::File::create(&log_path).unwrap();
    let mut child = env
        .command()
        .args(["serve", "--addr", "127.0.0.1:0", "--workers", "0"])
        .env("RADLAB_LOG", "debug")
        .stdout(Stdio::piped())
        .stderr(Stdio::from(log))
        .spawn()
        .unwrap();
    let mut line = String::new();
    BufReader::new(child.stdout.take().unwrap())
        .read_line(&mut line)
        .unwrap();
    let url = serde_json::from_str::<Value>(&line).unwrap()["url"]
        .as_str()
        .unwrap()
        .trim_end_matches('/')
        .to_string();
    rt().block_on(async {
        for t in [admin.as_str(), revoked.as_str()] {
            let c = client_with_token(t);
            c.get(format!("{url}/api/v1/me")).send().await.unwrap();
            c.post(format!("{url}/api/v1/jobs"))
                .json(&json!({"kind": "noop", "params": {}}))
                .send()
                .await
                .unwrap();
        }
    });
    child.kill().ok();
    child.wait().ok();
    let text = std::fs::read_to_string(&log_path).unwrap();
    // The log was on: it holds the requests.
    assert!(text.contains("/api/v1/me"), "{text}");
    for (name, t) in [("admin", &admin), ("revoked", &revoked)] {
        let secret = t.rsplit('_').next().unwrap();
        assert!(!text.contains(t.as_str()), "the {name} token is in the log");
        assert!(
            !text.contains(secret),
            "the {name} token's secret is in the log"
        );
    }
}

#[test]
fn cli_users_and_tokens() {
    let env = Env::new();
    // `serve` on a database with no users says how to make the first admin.
    let mut child = env
        .command()
        .args(["serve", "--addr", "127.0.0.1:0", "--workers", "0"])
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut hint = false;
    for line in BufReader::new(child.stderr.take().unwrap()).lines() {
        let line = line.unwrap();
        if line.contains("radlab user add admin --role admin") {
            hint = true;
            break;
        }
        if line.contains("serving on") {
            break;
        }
    }
    child.kill().ok();
    child.wait().ok();
    assert!(hint, "serve printed no first-admin command");

    let v = env.run_json(&["user", "add", "ana", "--role", "reviewer"]);
    assert_eq!(v["name"], "ana");
    assert_eq!(v["role"], "reviewer");
    assert!(v["user_id"].as_i64().is_some());
    let token = v["token"].as_str().unwrap();
    assert!(
        token.starts_with("rl_") && token.len() == 3 + 12 + 1 + 64,
        "{token}"
    );
    // Only the hash is stored.
    assert_eq!(
        scalar(
            &env,
            "SELECT COUNT(*) FROM api_tokens WHERE length(sha256) = 32"
        ),
        1
    );
    let dup = env.run(&["user", "add", "ana", "--role", "admin"]);
    assert!(!dup.status.success());
    assert!(
        stderr_of(&dup).contains("exists already"),
        "{}",
        stderr_of(&dup)
    );
    let bad = env.run(&["user", "add", "bo", "--role", "root"]);
    assert!(!bad.status.success());
    assert!(stderr_of(&bad).contains("--role"), "{}", stderr_of(&bad));
    let bad = env.run(&["user", "add", "no spaces", "--role", "viewer"]);
    assert!(!bad.status.success());
    assert!(stderr_of(&bad).contains("user name"), "{}", stderr_of(&bad));
    let bad = env.run(&["token", "create", "--user", "nobody"]);
    assert!(!bad.status.success());
    assert!(stderr_of(&bad).contains("nobody"), "{}", stderr_of(&bad));
    let bad = env.run(&["token", "revoke", "000000000000"]);
    assert!(!bad.status.success());
    assert!(stderr_of(&bad).contains("not found"), "{}", stderr_of(&bad));

    let t = env.run_json(&[
        "token",
        "create",
        "--user",
        "ana",
        "--read-only",
        "--expires-in-days",
        "7",
    ]);
    assert!(t["token_id"].as_str().is_some() && t["token"].as_str().is_some());
    let out = env.run(&["user", "list"]);
    assert!(out.status.success());
    let users: Vec<Value> = String::from_utf8_lossy(&out.stdout)
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(users.len(), 1);
    assert_eq!(users[0]["name"], "ana");
    assert_eq!(users[0]["active_tokens"], 2);
    let out = env.run(&["token", "revoke", t["token_id"].as_str().unwrap()]);
    assert!(out.status.success(), "{}", stderr_of(&out));
    assert_eq!(stdout_json(&out)["revoked"], true);
    let out = env.run(&["user", "list"]);
    let u: Value = serde_json::from_str(String::from_utf8_lossy(&out.stdout).trim()).unwrap();
    assert_eq!(u["active_tokens"], 1);
}
