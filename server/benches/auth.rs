//! Token check cost (plain main, release): p50/p99 of
//! `users::authenticate` (one indexed lookup by public id on a real SQLite
//! file holding 1,000 users' tokens + SHA-256 + constant-time compare), of
//! SHA-256 + compare alone, and of whole in-process requests through the
//! router: `GET /api/v1/me` with a token (Host check + token check + role
//! check + handler) and without one (refused with 401 before any lookup).
//!
//! `cargo bench -p radlab-server --bench auth`

use std::time::Instant;

use axum::body::Body;
use axum::http::{Request, StatusCode};
use radlab_server::api::{AppState, router};
use radlab_store::users::{self, Role};
use radlab_store::{Store, now_us};
use tower::ServiceExt as _;

fn percentiles(mut us: Vec<f64>) -> (f64, f64) {
    us.sort_by(f64::total_cmp);
    let at = |q: f64| us[((us.len() - 1) as f64 * q).round() as usize];
    (at(0.5), at(0.99))
}

fn main() {
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap();
    rt.block_on(run());
}

async fn run() {
    let tmp = tempfile::tempdir().unwrap();
    let url = format!("sqlite://{}", tmp.path().join("bench.db").display());
    let store = Store::open(&url, &tmp.path().join("data")).await.unwrap();
    let n_users = 1000;
    let mut tokens = Vec::with_capacity(n_users);
    {
        let mut tx = store.pool.begin().await.unwrap();
        for i in 0..n_users {
            let u = users::add_user(&mut tx, &format!("user{i}"), Role::Admin, now_us())
                .await
                .unwrap();
            let t = users::create_token(&mut tx, u.user_id, false, None, now_us())
                .await
                .unwrap();
            tokens.push(t.token);
        }
        tx.commit().await.unwrap();
    }
    let rounds = 20_000;

    // SHA-256 + constant-time compare alone.
    let stored = users::hash_token(&tokens[0]);
    let mut samples = Vec::with_capacity(rounds);
    for i in 0..rounds {
        let t0 = Instant::now();
        let h = users::hash_token(&tokens[i % n_users]);
        let same = subtle_eq(&h, &stored);
        std::hint::black_box(same);
        samples.push(t0.elapsed().as_secs_f64() * 1e6);
    }
    let (p50, p99) = percentiles(samples);
    println!("sha256+compare:          p50 {p50:7.2} us  p99 {p99:7.2} us  ({rounds} tokens)");

    // Store lookup + check, the layer's per-request work.
    let mut samples = Vec::with_capacity(rounds);
    for i in 0..rounds {
        let t = &tokens[(i * 7919) % n_users];
        let t0 = Instant::now();
        let ok = users::authenticate(&store.pool, t, now_us())
            .await
            .unwrap()
            .is_ok();
        samples.push(t0.elapsed().as_secs_f64() * 1e6);
        assert!(ok);
    }
    let (p50, p99) = percentiles(samples);
    println!(
        "lookup+check (SQLite):   p50 {p50:7.2} us  p99 {p99:7.2} us  ({rounds} checks, {n_users} tokens)"
    );

    // Whole requests through the router, in process (no socket).
    let app = router(AppState::new(store.clone(), vec![tmp.path().to_path_buf()]));
    for (what, token, expect) in [
        ("GET /me with a token:   ", Some(&tokens[1]), StatusCode::OK),
        ("GET /me without (401):  ", None, StatusCode::UNAUTHORIZED),
    ] {
        let rounds = 5_000;
        let mut samples = Vec::with_capacity(rounds);
        for _ in 0..rounds {
            let mut req = Request::get("/api/v1/me").header("host", "127.0.0.1:8080");
            if let Some(t) = token {
                req = req.header("authorization", format!("Bearer {t}"));
            }
            let req = req.body(Body::empty()).unwrap();
            let t0 = Instant::now();
            let r = app.clone().oneshot(req).await.unwrap();
            samples.push(t0.elapsed().as_secs_f64() * 1e6);
            assert_eq!(r.status(), expect);
        }
        let (p50, p99) = percentiles(samples);
        println!("{what}p50 {p50:7.2} us  p99 {p99:7.2} us  ({rounds} requests)");
    }
}

fn subtle_eq(a: &[u8; 32], b: &[u8; 32]) -> bool {
    a.iter().zip(b).fold(0u8, |acc, (x, y)| acc | (x ^ y)) == 0
}
