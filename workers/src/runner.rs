//! The job runner: claim, heartbeat, run, record.
//!
//! Each claimed job runs in its own task; a heartbeat task renews its lease
//! and writes its latest progress (at most once per heartbeat, so progress
//! writes are throttled). A heartbeat that fails (lease lost, or a cancel
//! was requested) raises the job's stop flag, which stages check between
//! chunks of work. A panicking stage becomes a failed job with the panic's
//! message; the worker lives on.

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use futures_lite::FutureExt as _;
use radlab_store::{Store, jobs};
use serde::Deserialize;
use tokio::sync::{Semaphore, watch};

use crate::evaluate::EvaluateParams;
use crate::ingest::{IngestOptions, ingest_sequence};
use crate::{Error, Result};

/// The job kinds this worker runs.
pub const JOB_KINDS: [&str; 2] = ["ingest", "evaluate"];

/// How a worker runs.
#[derive(Debug, Clone)]
pub struct WorkerConfig {
    pub worker_id: String,
    /// Jobs run at once.
    pub concurrency: usize,
    pub lease: Duration,
    pub poll_interval: Duration,
}

impl WorkerConfig {
    pub fn new(worker_id: impl Into<String>, concurrency: usize) -> Self {
        WorkerConfig {
            worker_id: worker_id.into(),
            concurrency: concurrency.max(1),
            lease: Duration::from_secs(30),
            poll_interval: Duration::from_millis(200),
        }
    }
}

/// Parameters of an `ingest` job.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct IngestParams {
    pub path: PathBuf,
    #[serde(default)]
    pub name: Option<String>,
    #[serde(default)]
    pub copy: bool,
}

/// Check a job's kind and params before it is enqueued; the error names the
/// field at fault.
pub fn validate_job(kind: &str, params: &serde_json::Value) -> Result<()> {
    match kind {
        "ingest" => serde_json::from_value::<IngestParams>(params.clone())
            .map(|_| ())
            .map_err(|e| Error::Params {
                field: "params".into(),
                message: e.to_string(),
            }),
        other => Err(Error::Params {
            field: "kind".into(),
            message: format!(
                "unknown job kind {other:?} (known: {})",
                JOB_KINDS.join(", ")
            ),
        }),
    }
}

/// The running job's view of the queue: progress and the stop flag.
#[derive(Debug, Clone)]
pub struct JobContext {
    stop: Arc<AtomicBool>,
    progress: Arc<Mutex<(f64, String)>>,
}

impl JobContext {
    /// Record progress; `false` when the job must stop (cancelled, or its
    /// lease was lost to another worker).
    pub fn progress(&self, fraction: f64, message: &str) -> bool {
        if let Ok(mut p) = self.progress.lock() {
            *p = (fraction, message.to_string());
        }
        !self.stop.load(Ordering::SeqCst)
    }
}

/// Run jobs until `shutdown` turns true; then finish the jobs in hand (their
/// leases keep being renewed) and return.
pub async fn run_worker(
    store: Store,
    cfg: WorkerConfig,
    mut shutdown: watch::Receiver<bool>,
) -> Result<()> {
    let permits = Arc::new(Semaphore::new(cfg.concurrency));
    let lease_us = cfg.lease.as_micros() as i64;
    loop {
        if *shutdown.borrow() {
            break;
        }
        let permit = tokio::select! {
            p = permits.clone().acquire_owned() => p.map_err(|e| Error::Internal(e.to_string()))?,
            _ = shutdown.changed() => break,
        };
        let claimed = match jobs::claim(&store.pool, &cfg.worker_id, lease_us).await {
            Ok(j) => j,
            Err(e) => {
                tracing::warn!("claim failed: {e}");
                None
            }
        };
        let Some(job) = claimed else {
            drop(permit);
            tokio::select! {
                _ = tokio::time::sleep(cfg.poll_interval) => {}
                _ = shutdown.changed() => {}
            }
            continue;
        };
        let store = store.clone();
        let cfg = cfg.clone();
        tokio::spawn(async move {
            run_one(&store, &cfg, job).await;
            drop(permit);
        });
    }
    // Wait for the jobs in hand.
    let _all = permits.acquire_many(cfg.concurrency as u32).await;
    Ok(())
}

async fn run_one(store: &Store, cfg: &WorkerConfig, job: jobs::Job) {
    let lease_us = cfg.lease.as_micros() as i64;
    let ctx = JobContext {
        stop: Arc::new(AtomicBool::new(false)),
        progress: Arc::new(Mutex::new((0.0, String::new()))),
    };
    let beat = {
        let (pool, ctx, worker, id) = (
            store.pool.clone(),
            ctx.clone(),
            cfg.worker_id.clone(),
            job.id,
        );
        let every = cfg.lease / 3;
        tokio::spawn(async move {
            loop {
                tokio::time::sleep(every).await;
                let (p, m) = ctx.progress.lock().map(|g| g.clone()).unwrap_or_default();
                match jobs::heartbeat(&pool, id, &worker, lease_us, Some((p, &m))).await {
                    Ok(true) => {}
                    Ok(false) => {
                        ctx.stop.store(true, Ordering::SeqCst);
                        break;
                    }
                    Err(e) => tracing::warn!("heartbeat of job {id} failed: {e}"),
                }
            }
        })
    };
    let outcome = std::panic::AssertUnwindSafe(execute(store, &job, &ctx))
        .catch_unwind()
        .await;
    beat.abort();
    let worker = cfg.worker_id.as_str();
    let record = async {
        match outcome {
            Ok(Ok(result)) => {
                let mut tx = store.pool.begin().await?;
                if jobs::succeed(&mut tx, job.id, worker, &result).await? {
                    tx.commit().await?;
                } else {
                    tracing::warn!(
                        "job {} finished but its lease was lost; result discarded",
                        job.id
                    );
                }
            }
            Ok(Err(Error::Cancelled)) => jobs::mark_cancelled(&store.pool, job.id).await?,
            Ok(Err(e)) => {
                let retryable = matches!(
                    &e,
                    Error::Store(radlab_store::Error::Db(_)) | Error::Internal(_)
                );
                jobs::fail(&store.pool, job.id, worker, &e.to_string(), retryable).await?;
            }
            Err(panic) => {
                let msg = panic
                    .downcast_ref::<String>()
                    .cloned()
                    .or_else(|| panic.downcast_ref::<&str>().map(|s| s.to_string()))
                    .unwrap_or_else(|| "unknown panic".into());
                jobs::fail(
                    &store.pool,
                    job.id,
                    worker,
                    &format!("stage panicked: {msg}"),
                    false,
                )
                .await?;
            }
        }
        Ok::<(), radlab_store::Error>(())
    };
    if let Err(e) = record.await {
        tracing::error!("could not record the outcome of job {}: {e}", job.id);
    }
}

/// Run one job's stage and return its result object.
pub async fn execute(
    store: &Store,
    job: &jobs::Job,
    ctx: &JobContext,
) -> Result<serde_json::Value> {
    if ctx.stop.load(Ordering::SeqCst) {
        return Err(Error::Cancelled);
    }
    match job.kind.as_str() {
        "ingest" => {
            let p: IngestParams =
                serde_json::from_value(job.params_value()).map_err(|e| Error::Params {
                    field: "params".into(),
                    message: e.to_string(),
                })?;
            let opts = IngestOptions {
                name: p.name,
                copy: p.copy,
            };
            let progress = |f: f64, m: &str| ctx.progress(f, m);
            let out = ingest_sequence(store, &p.path, &opts, &progress).await?;
            Ok(serde_json::to_value(&out).map_err(|e| Error::Internal(e.to_string()))?)
        }
        "evaluate" => {
            let p: EvaluateParams =
                serde_json::from_value(job.params_value()).map_err(|e| Error::Params {
                    field: "params".into(),
                    message: e.to_string(),
                })?;
            crate::evaluate::run(store, job.id, &p).await
        }
        other => Err(Error::Params {
            field: "kind".into(),
            message: format!("unknown job kind {other:?}"),
        }),
    }
}
