//! Queue benchmarks (plain main, release): trivial-job (`noop`) throughput
//! with one and two workers (two separate pools on one SQLite file, as two
//! processes would have), claim latency p50/p99, and radlab-json export
//! throughput in boxes/s.
//!
//! `cargo bench -p radlab-server --bench queue`; with `RADLAB_BENCH_DB=postgres`
//! every figure is taken on a fresh database of the Postgres server
//! `RADLAB_TEST_PG` names (default the local one), and the noop throughput
//! also with 4 workers.

use std::time::{Duration, Instant};

use radlab_core::labels::{LabelBox, LabelFrame, LabelScan};
use radlab_store::jobs::{self, NewJob};
use radlab_store::{Store, labels, now_us};
use radlab_workers::runner::{WorkerConfig, run_worker};
use tokio::sync::watch;

fn on_postgres() -> bool {
    std::env::var("RADLAB_BENCH_DB").is_ok_and(|v| v == "postgres")
}

/// The database of one measurement: a file in `dir`, or a new Postgres
/// database (made once per `dir`, remembered in `dir/pg-url`).
async fn db_url(dir: &std::path::Path) -> String {
    if !on_postgres() {
        return format!("sqlite://{}", dir.join("bench.db").display());
    }
    let marker = dir.join("pg-url");
    if let Ok(url) = std::fs::read_to_string(&marker) {
        return url;
    }
    let admin = radlab_store::testdb::postgres_admin_url();
    let url = radlab_store::testdb::create_postgres_db(&admin)
        .await
        .expect("create a bench database");
    std::fs::write(&marker, &url).unwrap();
    CREATED.lock().unwrap().push(url.clone());
    url
}

/// The Postgres databases this run made, dropped at the end.
static CREATED: std::sync::Mutex<Vec<String>> = std::sync::Mutex::new(Vec::new());

async fn open(dir: &std::path::Path) -> Store {
    Store::open(&db_url(dir).await, &dir.join("data"))
        .await
        .expect("open store")
}

async fn enqueue_noops(store: &Store, n: usize) {
    let mut tx = store.pool.begin().await.unwrap();
    for _ in 0..n {
        jobs::enqueue_in(&mut tx, &NewJob::new("noop", serde_json::json!({})))
            .await
            .unwrap();
    }
    tx.commit().await.unwrap();
}

async fn pending(store: &Store) -> i64 {
    sqlx::query_scalar("SELECT COUNT(*) FROM jobs WHERE status <> 'succeeded'")
        .fetch_one(&store.pool)
        .await
        .unwrap()
}

async fn throughput(workers: usize, n: usize) {
    let tmp = tempfile::tempdir().unwrap();
    let store = open(tmp.path()).await;
    enqueue_noops(&store, n).await;
    let (tx, rx) = watch::channel(false);
    let t0 = Instant::now();
    let mut tasks = Vec::new();
    for w in 0..workers {
        // Each worker its own pool, as separate processes would have.
        let s = open(tmp.path()).await;
        let mut cfg = WorkerConfig::new(format!("bench-{w}"), 4);
        cfg.poll_interval = Duration::from_millis(5);
        cfg.scheduler_tick = None;
        tasks.push(tokio::spawn(run_worker(s, cfg, rx.clone())));
    }
    while pending(&store).await > 0 {
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
    let dt = t0.elapsed().as_secs_f64();
    tx.send(true).unwrap();
    for t in tasks {
        t.await.unwrap().unwrap();
    }
    println!(
        "noop throughput, {workers} worker(s) x 4 concurrent: {n} jobs in {dt:.2} s = {:.0} jobs/s",
        n as f64 / dt
    );
}

async fn claim_latency(n: usize) {
    let tmp = tempfile::tempdir().unwrap();
    let store = open(tmp.path()).await;
    enqueue_noops(&store, n).await;
    let mut lat = Vec::with_capacity(n);
    for _ in 0..n {
        let t = Instant::now();
        let j = jobs::claim(&store.pool, "bench", 30_000_000, &[])
            .await
            .unwrap()
            .expect("a job");
        lat.push(t.elapsed().as_secs_f64() * 1e6);
        let mut tx = store.pool.begin().await.unwrap();
        jobs::succeed(&mut tx, j.id, "bench", &serde_json::json!({}))
            .await
            .unwrap();
        tx.commit().await.unwrap();
    }
    lat.sort_by(f64::total_cmp);
    let q = |p: f64| lat[((lat.len() - 1) as f64 * p).round() as usize];
    println!(
        "claim latency over {n} claims ({n} queued at start): p50 {:.0} us, p99 {:.0} us, max {:.0} us",
        q(0.5),
        q(0.99),
        lat[lat.len() - 1]
    );
}

async fn export_throughput(scans: usize, per_scan: usize) {
    let tmp = tempfile::tempdir().unwrap();
    let store = open(tmp.path()).await;
    sqlx::query(
        "INSERT INTO sequences (id, name, root_path, copied, calibration_json, created_us) VALUES (1, 'bench', '/bench', 0, '{}', 0)",
    )
    .execute(&store.pool)
    .await
    .unwrap();
    let doc_scans: Vec<LabelScan> = (0..scans)
        .map(|i| LabelScan {
            timestamp_us: 1_700_000_000_000_000 + i as i64 * 250_000,
            ego: None,
            boxes: (0..per_scan)
                .map(|k| LabelBox {
                    track_id: Some(format!("t{k}")),
                    class: "Car".into(),
                    x: k as f64 * 1.37,
                    y: i as f64 * 0.11,
                    z: Some(0.5),
                    yaw: 0.25,
                    l: 4.5,
                    w: 1.9,
                    h: Some(1.6),
                    vx: Some(10.0),
                    vy: None,
                    score: Some(0.9),
                    t_us: None,
                    doppler: None,
                    source: None,
                    box_id: None,
                    keyframe: None,
                })
                .collect(),
        })
        .collect();
    let mut tx = store.pool.begin().await.unwrap();
    let v = labels::insert_label_version(
        &mut tx,
        &labels::NewLabelVersion {
            sequence_id: 1,
            kind: radlab_store::labels::VersionKind::Radar,
            frame: LabelFrame::Radar,
            parents: &[],
            job_id: None,
            params: serde_json::json!({}),
            creator: "bench",
            created_us: now_us(),
        },
        &doc_scans,
    )
    .await
    .unwrap();
    tx.commit().await.unwrap();
    drop(doc_scans);
    let boxes = (scans * per_scan) as f64;
    for _ in 0..2 {
        let t = Instant::now();
        let mut export = labels::ExportStream::open(&store.pool, v, Some("bench"), 256)
            .await
            .unwrap();
        let mut bytes = 0usize;
        while let Some(c) = export.next_chunk().await.unwrap() {
            bytes += c.len();
        }
        let dt = t.elapsed().as_secs_f64();
        println!(
            "radlab-json streamed export: {boxes:.0} boxes ({scans} scans, {:.1} MB) in {dt:.2} s = {:.0} boxes/s",
            bytes as f64 / 1e6,
            boxes / dt
        );
    }
}

fn main() {
    let rt = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .unwrap();
    rt.block_on(async {
        println!(
            "backend: {}",
            if on_postgres() {
                "PostgreSQL"
            } else {
                "SQLite"
            }
        );
        throughput(1, 2000).await;
        throughput(2, 2000).await;
        if on_postgres() {
            throughput(4, 2000).await;
        }
        claim_latency(2000).await;
        export_throughput(2000, 100).await;
        let admin = radlab_store::testdb::postgres_admin_url();
        let created = std::mem::take(&mut *CREATED.lock().unwrap());
        for url in created {
            radlab_store::testdb::drop_postgres_db(&admin, &url)
                .await
                .ok();
        }
    });
}
