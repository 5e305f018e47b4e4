//! The `radlab` command line (see the interface contract's table).

use std::net::SocketAddr;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use clap::{Parser, Subcommand};
use indicatif::{ProgressBar, ProgressStyle};
use radlab_core::labels::{LabelDocument, LabelFrame};
use radlab_core::metrics::{EvalKind, evaluate, frames_from_documents};
use radlab_core::sim::{Scenario, SimConfig, SimSink, Weather, simulate};
use radlab_store::{Store, jobs, labels, now_us, sequences};
use radlab_workers::ingest::{IngestOptions, ingest_sequence};
use radlab_workers::runner::{WorkerConfig, run_worker};
use tokio::sync::watch;

use crate::api::{AppState, router};

/// radlab: spinning-radar dataset preparation and label management.
#[derive(Debug, Parser)]
#[command(name = "radlab", version, about)]
pub struct Cli {
    /// Database URL.
    #[arg(
        long,
        env = "RADLAB_DB",
        default_value = "sqlite://radlab-data/radlab.db",
        global = true
    )]
    pub db: String,
    /// Data directory (blob store, demo drives).
    #[arg(
        long,
        env = "RADLAB_DATA_DIR",
        default_value = "radlab-data",
        global = true
    )]
    pub data_dir: PathBuf,
    /// Keep blobs (`--copy` ingests) in an S3-compatible object store,
    /// `s3://bucket/prefix`, configured by the usual `AWS_*` variables;
    /// default: `<data-dir>/blobs`.
    #[arg(long, env = "RADLAB_BLOBS", global = true)]
    pub blobs: Option<String>,
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// HTTP API + review UI + N embedded workers.
    Serve {
        #[arg(long, default_value = "127.0.0.1:8080")]
        addr: SocketAddr,
        #[arg(long, default_value_t = 1)]
        workers: usize,
    },
    /// A worker process only, against the same database.
    Worker {
        #[arg(long, default_value_t = 1)]
        concurrency: usize,
        /// Claim only jobs of these kinds (comma-separated job kinds, e.g.
        /// `ego-doppler,doppler`); default: every kind.
        #[arg(long, value_delimiter = ',')]
        kinds: Vec<String>,
    },
    /// Ingest a Boreas / Boreas-RT sequence directory.
    Ingest {
        path: PathBuf,
        #[arg(long)]
        name: Option<String>,
        /// Copy files into the blob store instead of referencing them in place.
        #[arg(long)]
        copy: bool,
        /// MCAP bags only: the topics map (TOML; default topics otherwise).
        #[arg(long)]
        map: Option<PathBuf>,
    },
    /// Copy every row of one database into another, empty one: move a
    /// deployment from SQLite to Postgres (or back) without losing a version
    /// or an edit. Both are migrated to this radlab's schema first; blobs
    /// stay where `RADLAB_DATA_DIR` / `RADLAB_BLOBS` keep them.
    MigrateDb {
        /// The source database URL (`sqlite://...` or `postgres://...`).
        #[arg(long)]
        from: String,
        /// The destination database URL; it must hold no rows.
        #[arg(long)]
        to: String,
    },
    /// Print a sequence's label versions as JSON lines.
    Versions { seq: String },
    /// Run the labelling pipeline (or the named stages) as queued jobs.
    Label {
        seq: String,
        /// Comma-separated stage names (default: the pipeline stages available).
        #[arg(long, value_delimiter = ',')]
        stages: Option<Vec<String>>,
        /// Follow the run with a progress bar and print the versions it made.
        #[arg(long)]
        wait: bool,
        #[arg(long)]
        idempotency_key: Option<String>,
        /// A stage parameter, `STAGE.KEY=VALUE` (repeatable): e.g.
        /// `--set transfer.method=nearest-frame`, `--set refine.config.max_iterations=20`,
        /// `--set fuse.kbf.radius_m=0.7`. VALUE is JSON when it parses as JSON, else a string.
        #[arg(long = "set", value_name = "STAGE.KEY=VALUE")]
        set: Vec<String>,
    },
    /// Write an export of a label version: a file (radlab-json, ndjson,
    /// mcap) or a folder holding `<sequence>/...` (boreas, radiate, kitti, coco).
    Export {
        version: i64,
        /// radlab-json, ndjson, boreas, radiate, kitti, coco or mcap.
        #[arg(long, default_value = "radlab-json")]
        format: String,
        #[arg(long)]
        out: PathBuf,
        /// Radar image condition of image-carrying formats: raw, estimated
        /// (Doppler ego velocity) or groundtruth (pose ego velocity).
        #[arg(long, default_value = "raw")]
        image: String,
        /// Scans per sample (each names its frames-1 previous scans).
        #[arg(long, default_value_t = 1)]
        frames: usize,
        /// Cartesian pixel size, m.
        #[arg(long = "resolution-m", default_value_t = radlab_workers::export::DEFAULT_RESOLUTION_M)]
        resolution_m: f64,
        /// Cartesian image width and height, px.
        #[arg(long = "width-px", default_value_t = radlab_workers::export::DEFAULT_WIDTH_PX)]
        width_px: usize,
    },
    /// Simulate a Boreas-RT drive with ground truth.
    Simulate {
        #[arg(long)]
        out: PathBuf,
        #[arg(long, default_value = "mixed")]
        scenario: String,
        #[arg(long, default_value_t = 20.0)]
        seconds: f64,
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Small lidar point files (8 beams).
        #[arg(long)]
        tiny_lidar: bool,
        /// `clear`, `fog` or `dust`: fog and dust thin and shorten the lidar
        /// far more than the radar; the truth stays complete.
        #[arg(long, default_value = "clear")]
        weather: String,
        /// `folder` (the Boreas layout) or `mcap` (a ROS 2 bag `<out>/<name>.mcap`
        /// beside `<out>/<name>/` holding `groundtruth/`, `detections/` and
        /// `calib/`).
        #[arg(long, default_value = "folder")]
        format: SimFormat,
        /// Chunk compression of an `mcap` bag.
        #[arg(long, default_value = "zstd")]
        compression: SimCompression,
        /// `mcap` only: write the drive this many times in a row (shifted in
        /// time), for a large bag from a short simulation (benchmarks).
        #[arg(long, default_value_t = 1)]
        mcap_repeat: usize,
    },
    /// Simulate a short drive, ingest it, run the stages that exist, serve it.
    Demo {
        #[arg(long, default_value = "127.0.0.1:8080")]
        addr: SocketAddr,
        #[arg(long, default_value_t = 20.0)]
        seconds: f64,
        #[arg(long, default_value_t = 7)]
        seed: u64,
        /// Stop after preparing the data instead of serving it.
        #[arg(long)]
        no_serve: bool,
        /// `clear`, `fog` or `dust` (the lidar misses far vehicles in fog and
        /// dust; the review queue's radar-only items find them).
        #[arg(long, default_value = "clear")]
        weather: String,
    },
    /// Evaluate predictions against a reference (radlab-json files).
    Eval {
        #[arg(long)]
        reference: PathBuf,
        #[arg(long)]
        predictions: PathBuf,
        #[arg(long, default_value = "both")]
        kind: String,
    },
    /// Radar tracking of a box label version with a birth-velocity prior.
    TrackRadar {
        seq: String,
        /// The radar box label version to track.
        #[arg(long)]
        boxes: i64,
        /// Birth-velocity prior: zero, doppler, groundtruth, or
        /// doppler-measurement (Doppler speed and its std as a gated
        /// velocity measurement of every box, not only at birth).
        #[arg(long, default_value = "doppler")]
        prior: String,
        /// Run the job (an embedded worker helps) and print the version it made.
        #[arg(long)]
        wait: bool,
    },
    /// Per-vehicle Doppler velocity for every box of a radar box version.
    Doppler {
        version: i64,
        #[arg(long)]
        wait: bool,
        /// Sector buffer in range and cross-range, m (default: the paper's 1 m).
        #[arg(long)]
        buffer_m: Option<f64>,
        /// Per-vehicle sector: recentred (default; follows each chirp's
        /// Doppler shift) or paper (the paper's fixed sector).
        #[arg(long)]
        vehicle_method: Option<String>,
    },
    /// Per-scan radar ego velocity from Doppler (computed if not yet stored), as JSON lines.
    EgoVelocity {
        seq: String,
        /// Recompute even when estimates are stored.
        #[arg(long)]
        recompute: bool,
        /// averaged-pairs (the default) or published (srd as published).
        #[arg(long, default_value = "averaged-pairs")]
        method: String,
    },
    /// The review queue of a label version, highest score first, as JSON
    /// lines (computed and stored first when it is not stored).
    ReviewQueue {
        /// Label version id.
        version: i64,
        /// Print at most this many items (default: all).
        #[arg(long)]
        limit: Option<i64>,
        /// Only this kind (radar_only, track_jump, doppler_conflict, lint, ...).
        #[arg(long)]
        kind: Option<String>,
        /// Recompute even when a queue is stored.
        #[arg(long)]
        recompute: bool,
        /// A version of detector predictions in the same frame: adds
        /// `prediction_conflict` items (implies a recompute).
        #[arg(long)]
        predictions: Option<i64>,
    },
    /// Users and their roles (on the database directly: whoever runs this
    /// on the host is an admin).
    User {
        #[command(subcommand)]
        action: UserCommand,
    },
    /// API tokens (on the database directly).
    Token {
        #[command(subcommand)]
        action: TokenCommand,
    },
    /// Datasets: named, immutable (sequence, label version) snapshots with a split.
    Dataset {
        #[command(subcommand)]
        action: DatasetCommand,
    },
    /// Set a sequence's route and weather (datasets split and filter by them).
    Sequence {
        #[command(subcommand)]
        action: SequenceCommand,
    },
    /// Create a label version from a radlab-json file, or from a folder of
    /// them (one document per scan, such as the simulator's
    /// `radar_detections/<view>/`), checked as strictly as an API import.
    ImportLabels {
        seq: String,
        /// A radlab-json file, or a folder whose `*.json` files are merged.
        #[arg(long)]
        file: PathBuf,
        #[arg(long)]
        kind: Option<String>,
        /// Skip the checks against the sequence (scan timestamps, box
        /// values): for synthetic documents such as benchmark fixtures.
        #[arg(long)]
        unchecked: bool,
    },
}

#[derive(Debug, Subcommand)]
pub enum DatasetCommand {
    /// Create a dataset and queue its build; prints `{"dataset_id", "job_id"}`.
    Create {
        name: String,
        /// A label version (repeatable); its sequence is the item's.
        #[arg(long = "version", required = true)]
        versions: Vec<i64>,
        /// The paper's split: per route, the latest sequence test, the one before val.
        #[arg(long, conflicts_with_all = ["train", "val", "test"])]
        split_paper: bool,
        /// Sequences (ids or names) of the train split.
        #[arg(long, value_delimiter = ',')]
        train: Vec<String>,
        #[arg(long, value_delimiter = ',')]
        val: Vec<String>,
        #[arg(long, value_delimiter = ',')]
        test: Vec<String>,
        /// Default image condition of the dataset's exports: raw, estimated, groundtruth.
        #[arg(long, default_value = "raw")]
        image: String,
        /// Scans per sample.
        #[arg(long, default_value_t = 1)]
        frames: usize,
        /// Build it now with an embedded worker and print the build's result too.
        #[arg(long)]
        wait: bool,
    },
    /// Print the datasets as JSON lines.
    List,
    /// Write a dataset's export (a tar) to a file; prints `{"path", "blake3", "size_bytes"}`.
    Export {
        id: i64,
        #[arg(long, default_value = "radlab-json")]
        format: String,
        #[arg(long)]
        image: Option<String>,
        #[arg(long)]
        frames: Option<usize>,
        #[arg(long)]
        out: PathBuf,
    },
}

#[derive(Debug, Subcommand)]
pub enum SequenceCommand {
    /// Set the route and / or weather of a sequence (id or name).
    Set {
        seq: String,
        #[arg(long)]
        route: Option<String>,
        #[arg(long)]
        weather: Option<String>,
    },
}

fn parse_image(s: &str) -> Result<radlab_workers::export::ImageCondition> {
    serde_json::from_value(serde_json::json!(s))
        .map_err(|_| anyhow::anyhow!("--image {s}: unknown (known: raw, estimated, groundtruth)"))
}

async fn dataset_cli(store: &Store, action: DatasetCommand) -> Result<()> {
    use radlab_workers::export::dataset::{self as ds, DatasetRequest, SplitSpec};
    use radlab_workers::export::{ExportFormat, ExportOptions};
    match action {
        DatasetCommand::Create {
            name,
            versions,
            split_paper,
            train,
            val,
            test,
            image,
            frames,
            wait,
        } => {
            let mut items = Vec::new();
            for v in &versions {
                let lv = labels::get_label_version(&store.pool, *v).await?;
                items.push((lv.sequence_id, lv.id));
            }
            let resolve = async |list: &[String]| -> Result<Vec<i64>> {
                let mut out = Vec::new();
                for s in list {
                    out.push(sequences::resolve_sequence(&store.pool, s).await?.id);
                }
                Ok(out)
            };
            let split = if split_paper {
                SplitSpec::Paper
            } else {
                SplitSpec::Explicit {
                    train: resolve(&train).await?,
                    val: resolve(&val).await?,
                    test: resolve(&test).await?,
                }
            };
            let mut options = ExportOptions::new(ExportFormat::RadlabJson);
            options.image = parse_image(&image)?;
            options.frames = frames;
            let req = DatasetRequest {
                name,
                items,
                split,
                options,
            };
            let (id, job) = ds::create_dataset(store, &req, None)
                .await
                .map_err(|e| anyhow::anyhow!("{e}"))?;
            eprintln!("dataset {id}: build job {} queued", job.id);
            if !wait {
                stdout_json(&serde_json::json!({"dataset_id": id, "job_id": job.id}));
                return Ok(());
            }
            let done = with_embedded_worker(store, "cli", wait_for_job(store, job.id)).await?;
            if done.status != jobs::JobStatus::Succeeded {
                bail!(
                    "dataset-build job {} {}: {}",
                    done.id,
                    done.status,
                    done.error.unwrap_or_default()
                );
            }
            stdout_json(&serde_json::json!({"dataset_id": id, "job_id": job.id,
                "result": done.result_value().unwrap_or_default()}));
            Ok(())
        }
        DatasetCommand::List => {
            let (rows, _) = radlab_store::datasets::list_datasets(&store.pool, 0, i64::MAX).await?;
            for d in rows {
                println!(
                    "{}",
                    serde_json::json!({"id": d.id, "name": d.name, "status": d.status, "job_id": d.job_id,
                        "manifest_blake3": d.manifest_blake3, "created_us": d.created_us})
                );
            }
            Ok(())
        }
        DatasetCommand::Export {
            id,
            format,
            image,
            frames,
            out,
        } => {
            let format = ExportFormat::parse(&format).ok_or_else(|| {
                anyhow::anyhow!(
                    "--format {format}: unknown export format (known: {})",
                    ExportFormat::names()
                )
            })?;
            let image = image.as_deref().map(parse_image).transpose()?;
            let (e, path) = ds::dataset_export(store, id, format, image, frames)
                .await
                .map_err(|e| anyhow::anyhow!("{e}"))?;
            std::fs::copy(&path, &out)
                .with_context(|| format!("cannot write {}", out.display()))?;
            stdout_json(
                &serde_json::json!({"path": out, "blake3": e.blake3, "size_bytes": e.size_bytes}),
            );
            Ok(())
        }
    }
}

#[derive(Debug, Subcommand)]
pub enum UserCommand {
    /// Create a user and its first token; prints `{"user_id", "name", "role", "token"}`.
    Add {
        name: String,
        /// viewer, annotator, reviewer or admin.
        #[arg(long)]
        role: String,
    },
    /// Print the users as JSON lines.
    List,
}

#[derive(Debug, Subcommand)]
pub enum TokenCommand {
    /// Issue a token for a user; prints `{"token_id", "token"}` (shown once).
    Create {
        #[arg(long)]
        user: String,
        /// The token acts as a viewer whatever the user's role (for training jobs).
        #[arg(long)]
        read_only: bool,
        #[arg(long)]
        expires_in_days: Option<u32>,
    },
    /// Revoke a token by its id (the `token_id` printed when it was made).
    Revoke { token_id: String },
}

async fn users_cli(store: &Store, action: UserCommand) -> Result<()> {
    use radlab_store::users;
    match action {
        UserCommand::Add { name, role } => {
            let role: users::Role = role.parse().map_err(|e| anyhow::anyhow!("--role: {e}"))?;
            let mut tx = store.pool.begin().await?;
            let user = users::add_user(&mut tx, &name, role, now_us()).await?;
            let token = users::create_token(&mut tx, user.user_id, false, None, now_us()).await?;
            tx.commit().await?;
            eprintln!(
                "created {role} {name:?} (user {}) with token {}; the token is shown once",
                user.user_id, token.token_id
            );
            stdout_json(&serde_json::json!({
                "user_id": user.user_id, "name": user.name, "role": user.role,
                "token": token.token, "token_id": token.token_id,
            }));
        }
        UserCommand::List => {
            for u in users::list_users(&store.pool, now_us()).await? {
                println!("{}", serde_json::to_string(&u)?);
            }
        }
    }
    Ok(())
}

async fn tokens_cli(store: &Store, action: TokenCommand) -> Result<()> {
    use radlab_store::users;
    match action {
        TokenCommand::Create {
            user,
            read_only,
            expires_in_days,
        } => {
            let expires_us = match expires_in_days {
                Some(0) => bail!("--expires-in-days 0: give at least 1 day"),
                Some(d) => Some(now_us() + i64::from(d) * 86_400_000_000),
                None => None,
            };
            let mut conn = store.pool.acquire().await?;
            let u = users::find_user(&mut *conn, &user)
                .await
                .with_context(|| format!("--user {user:?}"))?;
            let t =
                users::create_token(&mut conn, u.user_id, read_only, expires_us, now_us()).await?;
            eprintln!(
                "issued {}token {} for {} ({}); the token is shown once",
                if read_only { "read-only " } else { "" },
                t.token_id,
                u.name,
                u.role
            );
            stdout_json(&serde_json::json!({
                "token_id": t.token_id, "token": t.token, "user": u.name,
                "read_only": read_only, "expires_us": expires_us,
            }));
        }
        TokenCommand::Revoke { token_id } => {
            users::revoke_token(&store.pool, &token_id, now_us()).await?;
            stdout_json(&serde_json::json!({"token_id": token_id, "revoked": true}));
        }
    }
    Ok(())
}

/// A fresh token for the demo admin `demo` (created on first use).
async fn demo_admin_token(store: &Store) -> Result<String> {
    use radlab_store::users;
    let mut tx = store.pool.begin().await?;
    let user = match users::find_user(&mut *tx, "demo").await {
        Ok(u) => u,
        Err(radlab_store::Error::NotFound { .. }) => {
            users::add_user(&mut tx, "demo", users::Role::Admin, now_us()).await?
        }
        Err(e) => return Err(e.into()),
    };
    let t = users::create_token(&mut tx, user.user_id, false, None, now_us()).await?;
    tx.commit().await?;
    Ok(t.token)
}

fn stdout_json(v: &serde_json::Value) {
    println!("{v}");
}

/// A progress bar on stderr (hidden when stderr is not a terminal).
pub fn progress_bar(what: &str) -> ProgressBar {
    let bar = ProgressBar::new(1000);
    bar.set_style(
        ProgressStyle::with_template("{prefix} [{bar:40}] {percent:>3}% {msg}")
            .unwrap_or_else(|_| ProgressStyle::default_bar())
            .progress_chars("=> "),
    );
    bar.set_prefix(what.to_string());
    bar
}

fn ingest_roots() -> Vec<PathBuf> {
    radlab_workers::ingest::ingest_roots_from_env()
}

async fn shutdown_signal() {
    let ctrl_c = tokio::signal::ctrl_c();
    #[cfg(unix)]
    {
        let mut term =
            match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
                Ok(s) => s,
                Err(_) => {
                    ctrl_c.await.ok();
                    return;
                }
            };
        tokio::select! {
            _ = ctrl_c => {}
            _ = term.recv() => {}
        }
    }
    #[cfg(not(unix))]
    ctrl_c.await.ok();
}

fn env_ms(name: &str) -> Result<Option<std::time::Duration>> {
    match std::env::var(name) {
        Ok(v) if !v.trim().is_empty() => {
            let ms: u64 = v
                .trim()
                .parse()
                .with_context(|| format!("{name}={v:?}: expected milliseconds"))?;
            Ok(Some(std::time::Duration::from_millis(ms)))
        }
        _ => Ok(None),
    }
}

/// A worker configuration; `RADLAB_LEASE_MS`, `RADLAB_POLL_MS` (the wait
/// between claims), `RADLAB_MAX_POLL_MS` (the longest wait an empty queue
/// backs off to; default 1000, at least the poll interval),
/// `RADLAB_SCHEDULER_TICK_MS` (0 = no scheduler in this process) and
/// `RADLAB_SHUTDOWN_GRACE_MS` override the defaults.
pub fn worker_config(id: String, concurrency: usize) -> Result<WorkerConfig> {
    let mut cfg = WorkerConfig::new(id, concurrency);
    if let Some(d) = env_ms("RADLAB_LEASE_MS")? {
        cfg.lease = d.max(std::time::Duration::from_millis(30));
    }
    if let Some(d) = env_ms("RADLAB_POLL_MS")? {
        cfg.poll_interval = d.max(std::time::Duration::from_millis(1));
    }
    if let Some(d) = env_ms("RADLAB_MAX_POLL_MS")? {
        cfg.max_poll_interval = d;
    }
    if let Some(d) = env_ms("RADLAB_SCHEDULER_TICK_MS")? {
        cfg.scheduler_tick = (!d.is_zero()).then_some(d);
    }
    if let Some(d) = env_ms("RADLAB_SHUTDOWN_GRACE_MS")? {
        cfg.shutdown_grace = d;
    }
    Ok(cfg)
}

fn worker_id(prefix: &str) -> String {
    format!("{prefix}-{}-{}", std::process::id(), now_us() % 1_000_000)
}

/// Serve the API and UI with `workers` embedded workers until SIGINT/SIGTERM.
pub async fn serve(
    store: Store,
    addr: SocketAddr,
    workers: usize,
    banner: Option<&str>,
) -> Result<()> {
    let (stop_tx, stop_rx) = watch::channel(false);
    let mut worker_tasks = Vec::new();
    if workers > 0 {
        let cfg = worker_config(worker_id("serve"), workers)?;
        worker_tasks.push(tokio::spawn(run_worker(
            store.clone(),
            cfg,
            stop_rx.clone(),
        )));
    }
    if radlab_store::users::count_users(&store.pool).await? == 0 {
        eprintln!(
            "no users yet: every API route but /health and /openapi.json answers 401 until an admin exists; create the first one (it prints its token) with:\n  radlab user add admin --role admin"
        );
    }
    let app = router(AppState::new(store, ingest_roots()));
    let listener = tokio::net::TcpListener::bind(addr)
        .await
        .with_context(|| format!("cannot listen on {addr}"))?;
    let local = listener.local_addr()?;
    let url = format!("http://{local}/");
    eprintln!(
        "radlab serving on {url}{}",
        banner.map(|b| format!(" ({b})")).unwrap_or_default()
    );
    stdout_json(&serde_json::json!({"url": url}));
    axum::serve(
        listener,
        app.into_make_service_with_connect_info::<SocketAddr>(),
    )
    .with_graceful_shutdown(shutdown_signal())
    .await?;
    stop_tx.send(true).ok();
    for t in worker_tasks {
        t.await??;
    }
    Ok(())
}

/// Run the command line.
pub async fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Command::Serve { addr, workers } => {
            let store = Store::open_with(&cli.db, &cli.data_dir, cli.blobs.as_deref()).await?;
            serve(store, addr, workers, None).await
        }
        Command::Worker { concurrency, kinds } => {
            let mut kinds_parsed = Vec::with_capacity(kinds.len());
            for k in &kinds {
                let Some(kind) = radlab_workers::stages::JobKind::ALL
                    .into_iter()
                    .find(|j| j.name() == k.as_str())
                else {
                    let names: Vec<&str> = radlab_workers::stages::JobKind::ALL
                        .iter()
                        .map(|j| j.name())
                        .collect();
                    bail!(
                        "--kinds: unknown job kind {k:?}; the kinds are {}",
                        names.join(", ")
                    );
                };
                kinds_parsed.push(kind);
            }
            let store = Store::open_with(&cli.db, &cli.data_dir, cli.blobs.as_deref()).await?;
            let (stop_tx, stop_rx) = watch::channel(false);
            let id = worker_id("worker");
            let which = if kinds.is_empty() {
                "every kind".to_string()
            } else {
                kinds.join(", ")
            };
            eprintln!(
                "radlab worker {id} running {concurrency} job(s) at a time ({which}); SIGINT/SIGTERM to stop"
            );
            let mut cfg = worker_config(id, concurrency)?;
            cfg.kinds = kinds_parsed;
            let task = tokio::spawn(run_worker(store, cfg, stop_rx));
            shutdown_signal().await;
            eprintln!(
                "stopping: finishing the jobs in hand (or releasing them after the grace period)"
            );
            stop_tx.send(true).ok();
            task.await??;
            Ok(())
        }
        Command::Ingest {
            path,
            name,
            copy,
            map,
        } => {
            let store = Store::open_with(&cli.db, &cli.data_dir, cli.blobs.as_deref()).await?;
            if map.is_some() && !radlab_workers::ingest::is_mcap_path(&path) {
                bail!(
                    "--map applies to .mcap bags only; {} is not one",
                    path.display()
                );
            }
            let opts = IngestOptions {
                name,
                copy,
                map,
                ..IngestOptions::default()
            };
            let out = ingest_cli_opts(&store, &path, &opts).await?;
            stdout_json(&serde_json::to_value(&out)?);
            Ok(())
        }
        Command::MigrateDb { from, to } => {
            let src = radlab_store::connect(&from, 2).await?;
            radlab_store::Backend::of_pool(&src)
                .migrator()
                .run(&src)
                .await?;
            let dst = radlab_store::connect(&to, 2).await?;
            radlab_store::Backend::of_pool(&dst)
                .migrator()
                .run(&dst)
                .await?;
            let m = radlab_store::migrate_db::migrate(&src, &dst).await?;
            println!("{}", serde_json::to_string(&m)?);
            Ok(())
        }
        Command::Versions { seq } => {
            let store = Store::open_with(&cli.db, &cli.data_dir, cli.blobs.as_deref()).await?;
            let s = sequences::resolve_sequence(&store.pool, &seq).await?;
            for v in labels::list_label_versions(&store.pool, s.id).await? {
                println!("{}", serde_json::to_string(&v)?);
            }
            Ok(())
        }
        Command::Export {
            version,
            format,
            out,
            image,
            frames,
            resolution_m,
            width_px,
        } => {
            use radlab_workers::export::{ExportFormat, ExportOptions};
            let format = ExportFormat::parse(&format).ok_or_else(|| {
                anyhow::anyhow!(
                    "--format {format}: unknown export format (known: {})",
                    ExportFormat::names()
                )
            })?;
            let image = parse_image(&image)?;
            let opts = ExportOptions {
                format,
                image,
                frames,
                resolution_m,
                width_px,
            };
            let store = Store::open_with(&cli.db, &cli.data_dir, cli.blobs.as_deref()).await?;
            let bar = progress_bar("export");
            let summary = radlab_workers::export::export_version(
                &store,
                version,
                &opts,
                &out,
                &|done, total| bar.set_position((done * 1000 / total.max(1)) as u64),
            )
            .await?;
            bar.finish();
            stdout_json(
                &serde_json::json!({"path": out, "scans": summary.scans, "boxes": summary.boxes,
                "files": summary.files, "bytes": summary.bytes}),
            );
            Ok(())
        }
        Command::Label {
            seq,
            stages,
            wait,
            idempotency_key,
            set,
        } => {
            let stage_params = stage_params_from_sets(&set)?;
            let store = Store::open_with(&cli.db, &cli.data_dir, cli.blobs.as_deref()).await?;
            let s = sequences::resolve_sequence(&store.pool, &seq).await?;
            let plan = radlab_workers::stages::plan_run(
                s.id,
                stages.as_deref(),
                &stage_params,
                idempotency_key,
                None,
            )
            .map_err(|e| anyhow::anyhow!("label run (--stages, --set): {e}"))?;
            let (run, created) = radlab_store::runs::create_run(&store.pool, &plan).await?;
            eprintln!(
                "{} label run {} on sequence {} ({}): stages {}",
                if created { "queued" } else { "already queued:" },
                run.run_id,
                s.id,
                s.name,
                run.stages.join(" -> ")
            );
            if !wait {
                stdout_json(&serde_json::to_value(&run)?);
                return Ok(());
            }
            let out = with_embedded_worker(&store, "cli", wait_for_run(&store, run.run_id)).await?;
            stdout_json(&out);
            if out["failed"].as_array().is_some_and(|f| !f.is_empty()) {
                bail!(
                    "label run {} did not succeed: {}",
                    run.run_id,
                    out["failed"]
                );
            }
            Ok(())
        }
        Command::Simulate {
            out,
            scenario,
            seconds,
            seed,
            tiny_lidar,
            weather,
            format,
            compression,
            mcap_repeat,
        } => {
            let path = simulate_cli(&out, &scenario, seconds, seed, tiny_lidar, &weather)?;
            match format {
                SimFormat::Folder => stdout_json(&serde_json::json!({"path": path})),
                SimFormat::Mcap => {
                    let bag = simulate_to_mcap(&path, compression, mcap_repeat)?;
                    stdout_json(&serde_json::json!({
                        "path": bag.path, "truth": path.join("groundtruth"),
                        "bytes": bag.bytes, "messages": bag.messages,
                    }));
                }
            }
            Ok(())
        }
        Command::Demo {
            addr,
            seconds,
            seed,
            no_serve,
            weather,
        } => {
            demo(
                &cli.db,
                &cli.data_dir,
                addr,
                seconds,
                seed,
                no_serve,
                &weather,
            )
            .await
        }
        Command::Eval {
            reference,
            predictions,
            kind,
        } => {
            let kind = match kind.as_str() {
                "detection" => EvalKind::Detection,
                "tracking" => EvalKind::Tracking,
                "both" => EvalKind::Both,
                other => bail!("--kind {other:?}: expected detection, tracking or both"),
            };
            let read = |p: &Path| -> Result<LabelDocument> {
                let bytes =
                    std::fs::read(p).with_context(|| format!("cannot read {}", p.display()))?;
                Ok(LabelDocument::from_json_slice(
                    &bytes,
                    &p.display().to_string(),
                )?)
            };
            let (r, p) = (read(&reference)?, read(&predictions)?);
            let frames = frames_from_documents(
                &r,
                &p,
                &reference.display().to_string(),
                &predictions.display().to_string(),
            )?;
            let report = evaluate(&frames, kind);
            stdout_json(&serde_json::to_value(&report)?);
            Ok(())
        }
        Command::TrackRadar {
            seq,
            boxes,
            prior,
            wait,
        } => {
            let store = Store::open_with(&cli.db, &cli.data_dir, cli.blobs.as_deref()).await?;
            let s = sequences::resolve_sequence(&store.pool, &seq).await?;
            let job = radlab_store::jobs::NewJob::new(
                "track-radar",
                serde_json::json!({"boxes": boxes, "prior": prior}),
            );
            let job = radlab_store::jobs::NewJob {
                sequence_id: Some(s.id),
                ..job
            };
            job_cli(&store, job, wait).await
        }
        Command::Doppler {
            version,
            wait,
            buffer_m,
            vehicle_method,
        } => {
            let store = Store::open_with(&cli.db, &cli.data_dir, cli.blobs.as_deref()).await?;
            let v = labels::get_label_version(&store.pool, version).await?;
            let job = radlab_store::jobs::NewJob {
                sequence_id: Some(v.sequence_id),
                ..radlab_store::jobs::NewJob::new(
                    "doppler",
                    serde_json::json!({"version": version, "buffer_m": buffer_m, "vehicle_method": vehicle_method}),
                )
            };
            job_cli(&store, job, wait).await
        }
        Command::EgoVelocity {
            seq,
            recompute,
            method,
        } => {
            let store = Store::open_with(&cli.db, &cli.data_dir, cli.blobs.as_deref()).await?;
            let s = sequences::resolve_sequence(&store.pool, &seq).await?;
            let m =
                radlab_workers::doppler_stages::EgoMethod::parse(&method).with_context(|| {
                    format!("--method {method:?}: must be published or averaged-pairs")
                })?;
            let (mut rows, _) =
                radlab_store::ego::list_ego_velocities(&store.pool, s.id, 0, i64::MAX).await?;
            if rows.is_empty() || recompute {
                let bar = progress_bar("ego velocity");
                let b = bar.clone();
                rows = radlab_workers::doppler_stages::compute_and_store_ego(
                    &store,
                    None,
                    s.id,
                    m,
                    &move |done, total| {
                        b.set_position((done as f64 / total.max(1) as f64 * 1000.0) as u64)
                    },
                )
                .await?;
                bar.finish_and_clear();
                let accepted = rows.iter().filter(|r| r.vx_mps.is_some()).count();
                eprintln!(
                    "estimated the ego velocity of {} scans of sequence {} ({}): {accepted} accepted",
                    rows.len(),
                    s.id,
                    s.name
                );
            }
            use std::io::Write as _;
            let mut out = std::io::BufWriter::new(std::io::stdout().lock());
            for r in &rows {
                writeln!(
                    out,
                    "{}",
                    serde_json::json!({"timestamp_us": r.timestamp_us, "vx": r.vx_mps, "vy": r.vy_mps, "inliers": r.inliers})
                )?;
            }
            out.flush()?;
            Ok(())
        }
        Command::ReviewQueue {
            version,
            limit,
            kind,
            recompute,
            predictions,
        } => {
            let kind = match kind.as_deref() {
                None => None,
                Some(k) => Some(radlab_core::queue::QueueKind::parse(k).with_context(|| {
                    let names: Vec<&str> = radlab_core::queue::QueueKind::ALL
                        .iter()
                        .map(|k| k.as_str())
                        .collect();
                    format!("--kind {k:?}: must be one of {}", names.join(", "))
                })?),
            };
            if let Some(l) = limit
                && l < 1
            {
                anyhow::bail!("--limit {l}: must be >= 1");
            }
            let store = Store::open_with(&cli.db, &cli.data_dir, cli.blobs.as_deref()).await?;
            radlab_store::labels::get_label_version(&store.pool, version).await?;
            let mut conn = store.pool.acquire().await?;
            let stored = radlab_store::queue::queue_info(&mut conn, version).await?;
            drop(conn);
            if stored.is_none() || recompute || predictions.is_some() {
                let bar = progress_bar("review queue");
                let b = bar.clone();
                let p = radlab_workers::params::ReviewQueueParams {
                    predictions,
                    ..radlab_workers::params::ReviewQueueParams::of_version(version)
                };
                let s = radlab_workers::review_queue::compute_and_store(
                    &store,
                    None,
                    version,
                    &p,
                    &move |done, total| {
                        b.set_position((done as f64 / total.max(1) as f64 * 1000.0) as u64)
                    },
                )
                .await?;
                bar.finish_and_clear();
                eprintln!(
                    "computed the review queue of label version {version}: {}",
                    s.to_json()
                );
            }
            let mut conn = store.pool.acquire().await?;
            let (items, _) = radlab_store::queue::list_queue(
                &mut conn,
                version,
                kind,
                0,
                limit.unwrap_or(i64::MAX),
            )
            .await?;
            use std::io::Write as _;
            let mut out = std::io::BufWriter::new(std::io::stdout().lock());
            for it in &items {
                writeln!(out, "{}", serde_json::to_string(it)?)?;
            }
            out.flush()?;
            Ok(())
        }
        Command::User { action } => {
            let store = Store::open_with(&cli.db, &cli.data_dir, cli.blobs.as_deref()).await?;
            users_cli(&store, action).await
        }
        Command::Token { action } => {
            let store = Store::open_with(&cli.db, &cli.data_dir, cli.blobs.as_deref()).await?;
            tokens_cli(&store, action).await
        }
        Command::Dataset { action } => {
            let store = Store::open_with(&cli.db, &cli.data_dir, cli.blobs.as_deref()).await?;
            dataset_cli(&store, action).await
        }
        Command::Sequence {
            action:
                SequenceCommand::Set {
                    seq,
                    route,
                    weather,
                },
        } => {
            let store = Store::open_with(&cli.db, &cli.data_dir, cli.blobs.as_deref()).await?;
            let s = sequences::resolve_sequence(&store.pool, &seq).await?;
            let mut conn = store.pool.acquire().await?;
            sequences::set_sequence_meta(&mut conn, s.id, route.as_deref(), weather.as_deref())
                .await?;
            let s = sequences::get_sequence(&store.pool, s.id).await?;
            stdout_json(
                &serde_json::json!({"sequence_id": s.id, "name": s.name, "route": s.route, "weather": s.weather}),
            );
            Ok(())
        }
        Command::ImportLabels {
            seq,
            file,
            kind,
            unchecked,
        } => {
            let store = Store::open_with(&cli.db, &cli.data_dir, cli.blobs.as_deref()).await?;
            let s = sequences::resolve_sequence(&store.pool, &seq).await?;
            let id = import_file(&store, s.id, &file, kind, "cli", !unchecked).await?;
            stdout_json(&serde_json::json!({"label_version_id": id}));
            Ok(())
        }
    }
}

/// Create a label version of `sequence_id` from the radlab-json file `file`
/// (kind: the given one, else the document's, else `predictions`).
async fn import_file(
    store: &Store,
    sequence_id: i64,
    file: &Path,
    kind: Option<String>,
    creator: &str,
    checked: bool,
) -> Result<i64> {
    let (radar_us, lidar_us) = {
        let mut conn = store.pool.acquire().await?;
        (
            sequences::radar_scan_timestamps(&mut conn, sequence_id).await?,
            sequences::lidar_frame_timestamps(&mut conn, sequence_id).await?,
        )
    };
    let read = |path: &Path| -> Result<LabelDocument> {
        let name = path.display().to_string();
        let bytes = std::fs::read(path).with_context(|| format!("cannot read {name}"))?;
        let doc = LabelDocument::from_json_slice(&bytes, &name)?;
        let stamps = match doc.frame {
            LabelFrame::Radar => &radar_us,
            LabelFrame::Lidar => &lidar_us,
        };
        if checked {
            crate::api::labels::validate_import(&doc, stamps, sequence_id, &name)
                .map_err(|e| anyhow::anyhow!(e.message()))?;
        }
        Ok(doc)
    };
    let doc = if file.is_dir() {
        let mut paths: Vec<PathBuf> = std::fs::read_dir(file)
            .with_context(|| format!("cannot list {}", file.display()))?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.extension().is_some_and(|x| x == "json") && p.is_file())
            .collect();
        paths.sort();
        let mut merged: Option<LabelDocument> = None;
        let mut seen: std::collections::HashMap<i64, PathBuf> = std::collections::HashMap::new();
        for p in &paths {
            let d = read(p)?;
            for s in &d.scans {
                if let Some(first) = seen.insert(s.timestamp_us, p.clone()) {
                    anyhow::bail!(
                        "{}: scan timestamp_us {} is also in {}; give each scan once",
                        p.display(),
                        s.timestamp_us,
                        first.display()
                    );
                }
            }
            match &mut merged {
                None => merged = Some(d),
                Some(m) => {
                    if m.frame != d.frame {
                        anyhow::bail!(
                            "{}: a {:?}-frame document among {:?}-frame ones",
                            p.display(),
                            d.frame,
                            m.frame
                        );
                    }
                    m.scans.extend(d.scans);
                }
            }
        }
        let mut m =
            merged.ok_or_else(|| anyhow::anyhow!("{}: no *.json documents", file.display()))?;
        m.scans.sort_by_key(|s| s.timestamp_us);
        m
    } else {
        read(file)?
    };
    let kind_name = kind
        .or(doc.kind.clone())
        .unwrap_or_else(|| "predictions".into());
    let kind: labels::VersionKind = kind_name
        .parse()
        .map_err(|e: String| anyhow::anyhow!("--kind: {e}"))?;
    let mut tx = store.pool.begin().await?;
    let new = labels::NewLabelVersion {
        sequence_id,
        kind,
        frame: doc.frame,
        parents: &[],
        job_id: None,
        params: serde_json::json!({"source": file.display().to_string()}),
        creator,
        created_us: now_us(),
    };
    let id = labels::insert_label_version(&mut tx, &new, &doc.scans).await?;
    tx.commit().await?;
    Ok(id)
}

/// Writes simulator output into a directory; each file lands atomically
/// (written to a temporary name, then renamed).
#[derive(Debug)]
struct DirSink {
    root: PathBuf,
}

impl SimSink for DirSink {
    fn write_file(&mut self, relative_path: &str, bytes: &[u8]) -> radlab_core::Result<()> {
        let path = self.root.join(relative_path);
        let fail = |e: std::io::Error| {
            radlab_core::Error::format(
                path.display().to_string(),
                None,
                format!("cannot write: {e}"),
            )
        };
        if let Some(parent) = path.parent() {
            std::fs::create_dir_all(parent).map_err(fail)?;
        }
        let tmp = path.with_extension("partial");
        std::fs::write(&tmp, bytes).map_err(fail)?;
        std::fs::rename(&tmp, &path).map_err(fail)?;
        Ok(())
    }
}

/// Run the simulator into `out/<name>`; returns the sequence directory.
pub fn simulate_cli(
    out: &Path,
    scenario: &str,
    seconds: f64,
    seed: u64,
    tiny_lidar: bool,
    weather: &str,
) -> Result<PathBuf> {
    let scenario: Scenario = scenario
        .parse()
        .map_err(|e| anyhow::anyhow!("--scenario: {e}"))?;
    let config = SimConfig {
        scenario,
        seconds,
        seed,
        tiny_lidar,
        weather: parse_weather(weather)?,
        ..SimConfig::default()
    };
    let root = out.join(&config.name);
    if root.exists() {
        bail!(
            "{} already exists: simulate into a new --out directory or remove it",
            root.display()
        );
    }
    eprintln!(
        "simulating {seconds} s of {scenario:?} (seed {seed}, {} weather) into {}",
        config.weather,
        root.display()
    );
    let started = std::time::Instant::now();
    let summary = simulate(&config, &mut DirSink { root: root.clone() })?;
    eprintln!(
        "wrote {} radar scans, {} lidar frames, {} vehicles, {} files in {:.1} s",
        summary.radar_scans,
        summary.lidar_frames,
        summary.vehicles,
        summary.files,
        started.elapsed().as_secs_f64()
    );
    Ok(root)
}

/// `--weather` of `simulate` and `demo`.
fn parse_weather(weather: &str) -> Result<Weather> {
    weather
        .parse()
        .map_err(|e| anyhow::anyhow!("--weather: {e}"))
}

/// `radlab demo`: a simulated drive, ingested and served.
async fn demo(
    db: &str,
    data_dir: &Path,
    addr: SocketAddr,
    seconds: f64,
    seed: u64,
    no_serve: bool,
    weather: &str,
) -> Result<()> {
    let weather = parse_weather(weather)?;
    let store = Store::open(db, data_dir).await?;
    let drives = data_dir.join("demo");
    let name = SimConfig::default().name;
    // Clear drives keep the folder and sequence names they always had.
    let tag = match weather {
        Weather::Clear => String::new(),
        w => format!("-{w}"),
    };
    let root = drives
        .join(format!("seed{seed}-{seconds}s{tag}"))
        .join(&name);
    if !root.join("calib").is_dir() {
        let tmp = drives.join(format!("seed{seed}-{seconds}s{tag}.partial"));
        if tmp.exists() {
            std::fs::remove_dir_all(&tmp)
                .with_context(|| format!("cannot clear {}", tmp.display()))?;
        }
        simulate_cli(&tmp, "mixed", seconds, seed, true, weather.as_str())?;
        std::fs::rename(&tmp, root.parent().unwrap_or(&drives))
            .with_context(|| format!("cannot move the drive into {}", root.display()))?;
    } else {
        eprintln!("reusing the simulated drive in {}", root.display());
    }
    let out = ingest_cli(
        &store,
        &root,
        Some(format!("demo-{name}-seed{seed}{tag}")),
        false,
    )
    .await?;
    // Label the drive with every pipeline stage this build has (an embedded
    // worker runs them now), then score the result and the nearest-lidar-frame
    // baseline against the simulator's truth at the azimuth-crossing time.
    let mut evaluation = None;
    if out.created {
        let (stop_tx, stop_rx) = watch::channel(false);
        let worker = tokio::spawn(run_worker(
            store.clone(),
            WorkerConfig::new(worker_id("demo"), 1),
            stop_rx,
        ));
        let plan = radlab_workers::stages::plan_run(
            out.sequence_id,
            None,
            &serde_json::Value::Null,
            None,
            None,
        )?;
        let (run, _) = radlab_store::runs::create_run(&store.pool, &plan).await?;
        eprintln!("labelling: {}", run.stages.join(" -> "));
        let result = wait_for_run(&store, run.run_id).await?;
        if result["failed"].as_array().is_some_and(|f| !f.is_empty()) {
            bail!(
                "demo label run {} did not succeed: {}",
                run.run_id,
                result["failed"]
            );
        }
        let gt = root.join("groundtruth");
        let truth = import_file(
            &store,
            out.sequence_id,
            &gt.join("radar_boxes.json"),
            Some("radar".into()),
            "simulator",
            true,
        )
        .await?;
        let baseline = import_file(
            &store,
            out.sequence_id,
            &gt.join("radar_boxes_nearest_lidar.json"),
            Some("predictions".into()),
            "simulator",
            true,
        )
        .await?;
        let mut ids = Vec::new();
        for (name, predictions) in [
            ("pipeline", result["versions"]["radar"].as_i64()),
            ("baseline", Some(baseline)),
        ] {
            let Some(predictions) = predictions else {
                continue;
            };
            let (job, _) = radlab_store::jobs::enqueue(
                &store.pool,
                &radlab_store::jobs::NewJob {
                    kind: "evaluate".into(),
                    sequence_id: Some(out.sequence_id),
                    params: serde_json::json!({"reference_version": truth, "predictions_version": predictions, "kind": "both"}),
                    priority: 5,
                    max_attempts: 3,
                    idempotency_key: Some(format!("demo-evaluation-{name}-{}", out.sequence_id)),
                    depends_on: Vec::new(),
                    run_id: None,
                },
            )
            .await?;
            ids.push(job.id);
        }
        // Let the evaluations finish before the worker stops.
        for id in &ids {
            loop {
                let j = radlab_store::jobs::get_job(&store.pool, *id).await?;
                if j.status.is_final() {
                    if let Some(m) = j.result_value().and_then(|r| r.get("metrics").cloned()) {
                        eprintln!(
                            "evaluation {id}: MOTA {} HOTA {} against the truth at t*",
                            m["tracking"]["MOTA"], m["tracking"]["HOTA"]
                        );
                    }
                    break;
                }
                tokio::time::sleep(std::time::Duration::from_millis(100)).await;
            }
        }
        stop_tx.send(true).ok();
        worker.await??;
        // The review queue of the pipeline's radar labels (the label run's
        // last stage): its radar_only items are vehicles the radar sees and
        // no label covers (with --weather fog or dust, the far vehicles the
        // lidar missed).
        if let Some(version) = result["versions"]["radar"].as_i64() {
            let mut conn = store.pool.acquire().await?;
            let mut by_kind = serde_json::Map::new();
            for k in radlab_core::queue::QueueKind::ALL {
                let (_, n) =
                    radlab_store::queue::list_queue(&mut conn, version, Some(k), 0, 1).await?;
                if n > 0 {
                    by_kind.insert(k.as_str().to_string(), n.into());
                }
            }
            eprintln!(
                "review queue of label version {version}: {}",
                serde_json::Value::Object(by_kind)
            );
        }
        evaluation = ids.first().copied();
    }
    let url = format!("http://{addr}/#/sequences/{}/scans/0", out.sequence_id);
    let eval_url = evaluation.map(|id| format!("http://{addr}/#/evaluations/{id}"));
    // The token rides in the URL fragment: browsers never send a fragment,
    // so it reaches no server log; the page moves it to sessionStorage.
    let sign_in_url = format!("http://{addr}/#token={}", demo_admin_token(&store).await?);
    if no_serve {
        stdout_json(
            &serde_json::json!({"sequence_id": out.sequence_id, "url": url, "evaluation_url": eval_url, "sign_in_url": sign_in_url}),
        );
        return Ok(());
    }
    eprintln!("sign in as the demo admin (one click): {sign_in_url}");
    eprintln!("review the demo drive at {url}");
    if let Some(u) = &eval_url {
        eprintln!("the pipeline's radar labels scored against the truth at t*: {u}");
    }
    serve(store, addr, 1, Some("demo")).await
}

/// Ingest with a progress bar on stderr.
pub async fn ingest_cli(
    store: &Store,
    path: &Path,
    name: Option<String>,
    copy: bool,
) -> Result<radlab_workers::ingest::IngestOutcome> {
    let opts = IngestOptions {
        name,
        copy,
        ..IngestOptions::default()
    };
    ingest_cli_opts(store, path, &opts).await
}

/// `radlab simulate --format mcap`: the simulated folder `root` written as
/// `<root>.mcap`; the sensor folders it came from are removed (the bag holds
/// them), `groundtruth/`, `detections/` and `calib/` stay beside it.
pub fn simulate_to_mcap(
    root: &Path,
    compression: SimCompression,
    repeats: usize,
) -> Result<radlab_workers::mcap_write::BagSummary> {
    use radlab_workers::mcap_write::{BagCompression, write_folder_as_mcap_repeated};
    let bag = root.with_extension("mcap");
    let c = match compression {
        SimCompression::Zstd => BagCompression::Zstd,
        SimCompression::Lz4 => BagCompression::Lz4,
        SimCompression::None => BagCompression::None,
    };
    let started = std::time::Instant::now();
    let summary = write_folder_as_mcap_repeated(root, &bag, c, repeats)?;
    for d in ["radar", "lidar", "applanix"] {
        let p = root.join(d);
        if p.is_dir() {
            std::fs::remove_dir_all(&p)
                .map_err(|e| anyhow::anyhow!("cannot remove {}: {e}", p.display()))?;
        }
    }
    eprintln!(
        "wrote {} ({} messages, {} bytes) in {:.1} s",
        bag.display(),
        summary.messages,
        summary.bytes,
        started.elapsed().as_secs_f64()
    );
    Ok(summary)
}

/// Output layout of `radlab simulate`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum SimFormat {
    Folder,
    Mcap,
}

/// Chunk compression of `radlab simulate --format mcap`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum SimCompression {
    Zstd,
    Lz4,
    None,
}

/// Ingest (a folder or an MCAP bag) with a progress bar on stderr.
pub async fn ingest_cli_opts(
    store: &Store,
    path: &Path,
    opts: &IngestOptions,
) -> Result<radlab_workers::ingest::IngestOutcome> {
    let bar = progress_bar("ingest");
    let progress = {
        let bar = bar.clone();
        move |f: f64, m: &str| {
            bar.set_position((f * 1000.0) as u64);
            bar.set_message(m.to_string());
            true
        }
    };
    let out = ingest_sequence(store, path, opts, &progress).await;
    bar.finish_and_clear();
    let out = out?;
    eprintln!(
        "{} sequence {} ({:?}): {} radar scans, {} lidar frames, {} label versions, {} detection sets",
        if out.created {
            "ingested"
        } else {
            "already ingested:"
        },
        out.sequence_id,
        out.name,
        out.radar_scans,
        out.lidar_frames,
        out.label_versions.len(),
        out.detection_sets
    );
    Ok(out)
}

/// Enqueue `job`; with `wait`, run an embedded worker until it ended and
/// print `{"label_version_id", "job_id", "result"}` (else `{"job_id",
/// "label_version_id": null}`).
async fn job_cli(store: &Store, job: radlab_store::jobs::NewJob, wait: bool) -> Result<()> {
    radlab_workers::stages::validate_job(&job.kind, &job.params)
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let (j, _) = radlab_store::jobs::enqueue(&store.pool, &job).await?;
    eprintln!("queued {} job {}", j.kind, j.id);
    if !wait {
        stdout_json(&serde_json::json!({"job_id": j.id, "label_version_id": null}));
        return Ok(());
    }
    let done = with_embedded_worker(store, "cli", wait_for_job(store, j.id)).await?;
    if done.status != jobs::JobStatus::Succeeded {
        bail!(
            "{} job {} {}: {}",
            done.kind,
            done.id,
            done.status,
            done.error.unwrap_or_default()
        );
    }
    let result = done.result_value().unwrap_or_default();
    stdout_json(&serde_json::json!({
        "label_version_id": result.get("label_version_id").cloned().unwrap_or_default(),
        "job_id": done.id,
        "result": result,
    }));
    Ok(())
}

/// Run `fut` with a worker working the queue in this process (so `--wait`
/// needs no server; with one running, both work the queue).
pub async fn with_embedded_worker<T>(
    store: &Store,
    prefix: &str,
    fut: impl std::future::Future<Output = Result<T>>,
) -> Result<T> {
    let (stop_tx, stop_rx) = watch::channel(false);
    let mut cfg = WorkerConfig::new(worker_id(prefix), 1);
    cfg.scheduler_tick = None;
    let worker = tokio::spawn(run_worker(store.clone(), cfg, stop_rx));
    let out = fut.await;
    stop_tx.send(true).ok();
    worker.await??;
    out
}

/// Follow one job until it ended, with a progress bar.
pub async fn wait_for_job(store: &Store, id: i64) -> Result<radlab_store::jobs::Job> {
    let bar = progress_bar("job");
    loop {
        let j = radlab_store::jobs::get_job(&store.pool, id).await?;
        bar.set_position((j.progress * 1000.0) as u64);
        bar.set_message(format!("{}: {}", j.kind, j.message));
        if j.status.is_final() {
            bar.finish_and_clear();
            return Ok(j);
        }
        tokio::time::sleep(std::time::Duration::from_millis(200)).await;
    }
}

/// Follow a label run until every job ended; a progress bar on stderr.
/// Returns `{"run_id", "versions": {kind: id}, "jobs": {stage: status}, "failed": [...]}`.
pub async fn wait_for_run(store: &Store, run_id: i64) -> Result<serde_json::Value> {
    let bar = progress_bar("label");
    loop {
        let run = radlab_store::runs::get_run(&store.pool, run_id).await?;
        let n = run.jobs.len().max(1) as f64;
        let total: f64 = run
            .jobs
            .iter()
            .map(|j| {
                if j.status == jobs::JobStatus::Succeeded {
                    1.0
                } else {
                    j.progress
                }
            })
            .sum();
        bar.set_position((total / n * 1000.0) as u64);
        if let Some(j) = run
            .jobs
            .iter()
            .find(|j| j.status == jobs::JobStatus::Running)
        {
            bar.set_message(format!("{}: {}", j.kind, j.message));
        }
        let finished = run.jobs.iter().all(|j| j.status.is_final());
        if finished {
            bar.finish_and_clear();
            let mut versions = serde_json::Map::new();
            let mut statuses = serde_json::Map::new();
            let mut failed = Vec::new();
            for j in &run.jobs {
                let stage = j.params_value()["stage"]
                    .as_str()
                    .unwrap_or(&j.kind)
                    .to_string();
                statuses.insert(stage.clone(), serde_json::json!(j.status));
                if j.status != jobs::JobStatus::Succeeded {
                    failed.push(serde_json::json!({"job_id": j.id, "stage": stage, "status": j.status, "error": j.error}));
                }
                if let Some(vid) = j
                    .result_value()
                    .and_then(|r| r["label_version_id"].as_i64())
                    && let Ok(v) = labels::get_label_version(&store.pool, vid).await
                {
                    versions.insert(v.kind.as_str().to_string(), serde_json::json!(vid));
                }
            }
            return Ok(
                serde_json::json!({"run_id": run_id, "versions": versions, "jobs": statuses, "failed": failed}),
            );
        }
        tokio::time::sleep(std::time::Duration::from_millis(200)).await;
    }
}

/// The label run's params object of `--set STAGE.KEY=VALUE` options: keys
/// are dotted paths below the stage (`refine.config.max_iterations=20`);
/// a VALUE that parses as JSON is taken as JSON, else as a string.
fn stage_params_from_sets(sets: &[String]) -> anyhow::Result<serde_json::Value> {
    let mut root = serde_json::Map::new();
    for (i, s) in sets.iter().enumerate() {
        let (path, value) = s
            .split_once('=')
            .ok_or_else(|| anyhow::anyhow!("--set #{} {s:?}: expected STAGE.KEY=VALUE", i + 1))?;
        let keys: Vec<&str> = path.split('.').collect();
        if keys.len() < 2 || keys.iter().any(|k| k.is_empty()) {
            anyhow::bail!(
                "--set #{} {s:?}: the key must be STAGE.KEY (e.g. transfer.method), got {path:?}",
                i + 1
            );
        }
        let v: serde_json::Value = serde_json::from_str(value)
            .unwrap_or_else(|_| serde_json::Value::String(value.to_string()));
        let mut node = &mut root;
        for k in &keys[..keys.len() - 1] {
            let entry = node
                .entry(k.to_string())
                .or_insert_with(|| serde_json::Value::Object(Default::default()));
            node = entry.as_object_mut().ok_or_else(|| {
                anyhow::anyhow!("--set #{} {s:?}: {k} is already set to a value", i + 1)
            })?;
        }
        node.insert(keys[keys.len() - 1].to_string(), v);
    }
    Ok(serde_json::Value::Object(root))
}

/// The storage fault behind `e`, if one of its causes is a store error
/// that means the database or disk cannot take the write now.
fn unavailable_in(e: &anyhow::Error) -> Option<radlab_store::Unavailable> {
    e.chain().find_map(|cause| {
        if let Some(s) = cause.downcast_ref::<radlab_store::Error>() {
            return s.unavailable();
        }
        match cause.downcast_ref::<radlab_workers::Error>() {
            Some(radlab_workers::Error::Store(s)) => s.unavailable(),
            _ => None,
        }
    })
}

/// What `radlab` prints for a failed command: the error and each cause
/// that adds something (a cause whose text the message already holds is
/// not repeated), led by the API's code for a storage fault
/// (`storage_full: the server's storage is full; ...`).
pub fn error_text(e: &anyhow::Error) -> String {
    let mut text = e.to_string();
    for cause in e.chain().skip(1) {
        let c = cause.to_string();
        if !text.contains(&c) {
            text.push_str(": ");
            text.push_str(&c);
        }
    }
    match unavailable_in(e) {
        Some(kind) => format!("{}: {}: {text}", kind.code(), kind.message()),
        None => text,
    }
}

#[cfg(test)]
mod error_text_tests {
    use super::*;

    #[test]
    fn a_full_disk_under_a_blob_write_is_named_once_with_its_code() {
        let io = std::io::Error::from(std::io::ErrorKind::StorageFull);
        let blob = object_store::Error::Generic {
            store: "LocalFileSystem",
            source: Box::new(io),
        };
        let e = anyhow::Error::from(radlab_workers::Error::Store(radlab_store::Error::Blob(
            blob,
        )));
        let text = error_text(&e);
        assert!(
            text.starts_with("storage_full: the server's storage is full"),
            "{text}"
        );
        let cause = std::io::Error::from(std::io::ErrorKind::StorageFull).to_string();
        assert_eq!(text.matches(&cause).count(), 1, "{text}");
    }

    #[test]
    fn other_errors_keep_their_causes() {
        let e = anyhow::anyhow!("inner cause").context("outer message");
        assert_eq!(error_text(&e), "outer message: inner cause");
    }
}
