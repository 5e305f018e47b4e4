//! The `radlab` command line (see the interface contract's table).

use std::net::SocketAddr;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use clap::{Parser, Subcommand};
use indicatif::{ProgressBar, ProgressStyle};
use radlab_core::labels::LabelDocument;
use radlab_store::{Store, labels, now_us, sequences};
use radlab_workers::ingest::{IngestOptions, ingest_sequence};
use radlab_workers::runner::{WorkerConfig, run_worker};
use tokio::sync::watch;

use crate::api::{AppState, router};

/// radlab: spinning-radar dataset preparation and label management.
#[derive(Debug, Parser)]
#[command(name = "radlab", version, about)]
pub struct Cli {
    /// Database URL.
    #[arg(long, env = "RADLAB_DB", default_value = "sqlite://radlab-data/radlab.db", global = true)]
    pub db: String,
    /// Data directory (blob store, demo drives).
    #[arg(long, env = "RADLAB_DATA_DIR", default_value = "radlab-data", global = true)]
    pub data_dir: PathBuf,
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
    },
    /// Ingest a Boreas / Boreas-RT sequence directory.
    Ingest {
        path: PathBuf,
        #[arg(long)]
        name: Option<String>,
        /// Copy files into the blob store instead of referencing them in place.
        #[arg(long)]
        copy: bool,
    },
    /// Print a sequence's label versions as JSON lines.
    Versions { seq: String },
    /// Write an export of a label version.
    Export {
        version: i64,
        #[arg(long, default_value = "radlab-json")]
        format: String,
        #[arg(long)]
        out: PathBuf,
    },
    /// Create a label version from a radlab-json file.
    ImportLabels {
        seq: String,
        #[arg(long)]
        file: PathBuf,
        #[arg(long)]
        kind: Option<String>,
    },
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
    match std::env::var("RADLAB_INGEST_ROOTS") {
        Ok(v) if !v.trim().is_empty() => v.split(':').filter(|s| !s.is_empty()).map(PathBuf::from).collect(),
        _ => vec![std::env::current_dir().unwrap_or_else(|_| PathBuf::from("."))],
    }
}

async fn shutdown_signal() {
    let ctrl_c = tokio::signal::ctrl_c();
    #[cfg(unix)]
    {
        let mut term = match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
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

fn worker_id(prefix: &str) -> String {
    format!("{prefix}-{}-{}", std::process::id(), now_us() % 1_000_000)
}

/// Serve the API and UI with `workers` embedded workers until SIGINT/SIGTERM.
pub async fn serve(store: Store, addr: SocketAddr, workers: usize, banner: Option<&str>) -> Result<()> {
    let (stop_tx, stop_rx) = watch::channel(false);
    let mut worker_tasks = Vec::new();
    if workers > 0 {
        let cfg = WorkerConfig::new(worker_id("serve"), workers);
        worker_tasks.push(tokio::spawn(run_worker(store.clone(), cfg, stop_rx.clone())));
    }
    let app = router(AppState::new(store, ingest_roots()));
    let listener = tokio::net::TcpListener::bind(addr).await.with_context(|| format!("cannot listen on {addr}"))?;
    let local = listener.local_addr()?;
    let url = format!("http://{local}/");
    eprintln!("radlab serving on {url}{}", banner.map(|b| format!(" ({b})")).unwrap_or_default());
    stdout_json(&serde_json::json!({"url": url}));
    axum::serve(listener, app).with_graceful_shutdown(shutdown_signal()).await?;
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
            let store = Store::open(&cli.db, &cli.data_dir).await?;
            serve(store, addr, workers, None).await
        }
        Command::Worker { concurrency } => {
            let store = Store::open(&cli.db, &cli.data_dir).await?;
            let (stop_tx, stop_rx) = watch::channel(false);
            let id = worker_id("worker");
            eprintln!("radlab worker {id} running {concurrency} job(s) at a time; SIGINT/SIGTERM to stop");
            let task = tokio::spawn(run_worker(store, WorkerConfig::new(id, concurrency), stop_rx));
            shutdown_signal().await;
            eprintln!("stopping: finishing the jobs in hand");
            stop_tx.send(true).ok();
            task.await??;
            Ok(())
        }
        Command::Ingest { path, name, copy } => {
            let store = Store::open(&cli.db, &cli.data_dir).await?;
            let out = ingest_cli(&store, &path, name, copy).await?;
            stdout_json(&serde_json::to_value(&out)?);
            Ok(())
        }
        Command::Versions { seq } => {
            let store = Store::open(&cli.db, &cli.data_dir).await?;
            let s = sequences::resolve_sequence(&store.pool, &seq).await?;
            for v in labels::list_label_versions(&store.pool, s.id).await? {
                println!("{}", serde_json::to_string(&v)?);
            }
            Ok(())
        }
        Command::Export { version, format, out } => {
            if format != "radlab-json" {
                bail!("--format {format}: unsupported export format (supported: radlab-json)");
            }
            let store = Store::open(&cli.db, &cli.data_dir).await?;
            let v = labels::get_label_version(&store.pool, version).await?;
            let s = sequences::get_sequence(&store.pool, v.sequence_id).await?;
            let doc = labels::load_document(&store.pool, version, Some(&s.name)).await?;
            let tmp = out.with_extension("partial");
            std::fs::write(&tmp, serde_json::to_vec(&doc)?).with_context(|| format!("cannot write {}", tmp.display()))?;
            std::fs::rename(&tmp, &out).with_context(|| format!("cannot write {}", out.display()))?;
            stdout_json(&serde_json::json!({"path": out}));
            Ok(())
        }
        Command::ImportLabels { seq, file, kind } => {
            let store = Store::open(&cli.db, &cli.data_dir).await?;
            let s = sequences::resolve_sequence(&store.pool, &seq).await?;
            let bytes = std::fs::read(&file).with_context(|| format!("cannot read {}", file.display()))?;
            let doc = LabelDocument::from_json_slice(&bytes, &file.display().to_string())?;
            let kind = kind.or(doc.kind.clone()).unwrap_or_else(|| "predictions".into());
            let mut tx = store.pool.begin().await?;
            let new = labels::NewLabelVersion {
                sequence_id: s.id,
                kind: &kind,
                frame: doc.frame,
                parents: &[],
                job_id: None,
                params: serde_json::json!({"source": file.display().to_string()}),
                creator: "cli",
                created_us: now_us(),
            };
            let id = labels::insert_label_version(&mut tx, &new, &doc.scans).await?;
            tx.commit().await?;
            stdout_json(&serde_json::json!({"label_version_id": id}));
            Ok(())
        }
    }
}

/// Ingest with a progress bar on stderr.
pub async fn ingest_cli(store: &Store, path: &Path, name: Option<String>, copy: bool) -> Result<radlab_workers::ingest::IngestOutcome> {
    let bar = progress_bar("ingest");
    let progress = {
        let bar = bar.clone();
        move |f: f64, m: &str| {
            bar.set_position((f * 1000.0) as u64);
            bar.set_message(m.to_string());
            true
        }
    };
    let out = ingest_sequence(store, path, &IngestOptions { name, copy }, &progress).await;
    bar.finish_and_clear();
    let out = out?;
    eprintln!(
        "{} sequence {} ({:?}): {} radar scans, {} lidar frames, {} label versions, {} detection sets",
        if out.created { "ingested" } else { "already ingested:" },
        out.sequence_id,
        out.name,
        out.radar_scans,
        out.lidar_frames,
        out.label_versions.len(),
        out.detection_sets
    );
    Ok(out)
}
