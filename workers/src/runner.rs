//! The job runner: claim, heartbeat, run, record.
//!
//! Each claimed job runs in its own task; a heartbeat task renews its lease
//! and writes its latest progress. Stages call [`JobContext::step`] between
//! chunks of work: it reads the job's row (a cancel request or a lost lease
//! stops the stage at once, within one step) and writes progress at most
//! every [`PROGRESS_WRITE_EVERY`], so progress writes are throttled.
//!
//! Output: a stage writes its label versions as `building` (see
//! `radlab_store::labels::begin_version`) tagged with its job; the runner
//! publishes them in the transaction that records the job's success, and
//! deletes them on failure, cancel, release and before a retry. A
//! panicking stage becomes a failed job with the panic's message; the
//! worker lives on.
//!
//! Shutdown: when `shutdown` turns true the worker stops claiming, lets
//! the jobs in hand finish for `shutdown_grace`, then asks them to stop at
//! their next step and gives them back to the queue (attempt not counted).

use std::sync::atomic::Ordering;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use futures_lite::FutureExt as _;
use radlab_store::{Store, jobs, labels};
use tokio::sync::{Semaphore, watch};

use crate::stages;
use crate::{Error, Result};

pub use crate::context::PROGRESS_WRITE_EVERY;

/// How a worker runs.
#[derive(Debug, Clone)]
pub struct WorkerConfig {
    pub worker_id: String,
    /// Jobs run at once.
    pub concurrency: usize,
    pub lease: Duration,
    pub poll_interval: Duration,
    /// How long jobs in hand may run on after a shutdown request before
    /// they are released back to the queue.
    pub shutdown_grace: Duration,
    /// Run the schedule ticker in this worker, ticking this often.
    pub scheduler_tick: Option<Duration>,
    /// The kinds this worker claims (a GPU or big-memory host takes its
    /// own); empty: every kind.
    pub kinds: Vec<stages::JobKind>,
    /// While the queue stays empty the wait between claims doubles from
    /// `poll_interval` up to this, and drops back at the next claim: idle
    /// workers on many hosts cost the database little.
    pub max_poll_interval: Duration,
}

impl WorkerConfig {
    pub fn new(worker_id: impl Into<String>, concurrency: usize) -> Self {
        WorkerConfig {
            worker_id: worker_id.into(),
            concurrency: concurrency.max(1),
            lease: Duration::from_secs(30),
            poll_interval: Duration::from_millis(200),
            shutdown_grace: Duration::from_secs(10),
            scheduler_tick: Some(Duration::from_secs(1)),
            kinds: Vec::new(),
            max_poll_interval: Duration::from_secs(1),
        }
    }
}

use crate::context::{CANCEL, GO, LEASE_LOST, RELEASE};
pub use crate::context::{JobContext, run_blocking};
pub use crate::stages::validate_job;

/// Run jobs until `shutdown` turns true; then give the jobs in hand
/// `shutdown_grace` to finish, release the rest, and return.
pub async fn run_worker(
    store: Store,
    cfg: WorkerConfig,
    mut shutdown: watch::Receiver<bool>,
) -> Result<()> {
    let permits = Arc::new(Semaphore::new(cfg.concurrency));
    let lease_us = cfg.lease.as_micros() as i64;
    let in_hand: Arc<Mutex<Vec<JobContext>>> = Arc::default();
    let scheduler = cfg.scheduler_tick.map(|tick| {
        tokio::spawn(crate::scheduler::run_scheduler(
            store.clone(),
            cfg.worker_id.clone(),
            tick,
            shutdown.clone(),
        ))
    });
    let mut last_reap = Instant::now();
    let kinds: Vec<&str> = cfg.kinds.iter().map(|k| k.name()).collect();
    let mut idle_wait = cfg.poll_interval;
    loop {
        if *shutdown.borrow() {
            break;
        }
        let permit = tokio::select! {
            p = permits.clone().acquire_owned() => p.map_err(|e| Error::Internal(e.to_string()))?,
            _ = shutdown.changed() => break,
        };
        if last_reap.elapsed() >= cfg.poll_interval * 5 {
            last_reap = Instant::now();
            if let Err(e) = jobs::reap_expired(&store.pool).await {
                tracing::warn!("reaping expired jobs failed: {e}");
            }
        }
        let claimed = match jobs::claim(&store.pool, &cfg.worker_id, lease_us, &kinds).await {
            Ok(j) => j,
            Err(e) => {
                tracing::warn!("claim failed: {e}");
                None
            }
        };
        let Some(job) = claimed else {
            drop(permit);
            tokio::select! {
                _ = tokio::time::sleep(idle_wait) => {}
                _ = shutdown.changed() => {}
            }
            idle_wait = (idle_wait * 2).min(cfg.max_poll_interval.max(cfg.poll_interval));
            continue;
        };
        idle_wait = cfg.poll_interval;
        let ctx = JobContext::new(store.clone(), job.id, cfg.worker_id.clone(), lease_us);
        in_hand
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .push(ctx.clone());
        let cfg = cfg.clone();
        let in_hand = in_hand.clone();
        tokio::spawn(async move {
            let id = job.id;
            run_one(&cfg, job, ctx).await;
            in_hand
                .lock()
                .unwrap_or_else(|p| p.into_inner())
                .retain(|c| c.job_id != id);
            drop(permit);
        });
    }
    // Finish the jobs in hand, or release them after the grace period.
    let all = permits.clone().acquire_many_owned(cfg.concurrency as u32);
    tokio::pin!(all);
    tokio::select! {
        _ = &mut all => {}
        _ = tokio::time::sleep(cfg.shutdown_grace) => {
            for c in in_hand.lock().unwrap_or_else(|p| p.into_inner()).iter() {
                c.stop.store(RELEASE, Ordering::SeqCst);
            }
            let _ = all.await;
        }
    }
    if let Some(s) = scheduler {
        s.await
            .map_err(|e| Error::Internal(format!("scheduler task: {e}")))?;
    }
    Ok(())
}

async fn run_one(cfg: &WorkerConfig, job: jobs::Job, ctx: JobContext) {
    let store = &ctx.store;
    let lease_us = ctx.lease_us;
    // A previous attempt's half-written output goes first (a first attempt
    // has none: skip the write).
    if job.attempts > 1
        && let Err(e) = labels::discard_building_versions(&store.pool, job.id).await
    {
        tracing::warn!("job {}: cannot discard earlier partial output: {e}", job.id);
    }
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
                        let why = match jobs::step_state(&pool, id, &worker).await {
                            Ok(jobs::StepState::Cancel) => CANCEL,
                            _ => LEASE_LOST,
                        };
                        let _ =
                            ctx.stop
                                .compare_exchange(GO, why, Ordering::SeqCst, Ordering::SeqCst);
                        break;
                    }
                    Err(e) => tracing::warn!("heartbeat of job {id} failed: {e}"),
                }
            }
        })
    };
    let outcome = std::panic::AssertUnwindSafe(stages::execute(&ctx, &job))
        .catch_unwind()
        .await;
    beat.abort();
    let worker = cfg.worker_id.as_str();
    let record = async {
        let outcome = match outcome {
            // A stage that noticed a stop through `progress` returns some
            // error; the stop reason decides what happens.
            Ok(Err(e)) => Ok(Err(ctx.stop_error().unwrap_or(e))),
            other => other,
        };
        match outcome {
            Ok(Ok(result)) => {
                let mut tx = store.pool.begin().await?;
                // Write first: the transaction takes the write lock now, so
                // it cannot fail later on a stale read snapshot (SQLITE_BUSY).
                jobs::touch_heartbeat(&mut tx, job.id).await?;
                let published = labels::publish_job_versions(&mut tx, job.id).await?;
                let mut result = result;
                if let serde_json::Value::Object(m) = &mut result
                    && !published.is_empty()
                {
                    m.entry("label_version_ids")
                        .or_insert_with(|| serde_json::json!(published));
                }
                if jobs::succeed(&mut tx, job.id, worker, &result).await? {
                    tx.commit().await?;
                } else {
                    tracing::warn!(
                        "job {} finished but its lease was lost; result discarded",
                        job.id
                    );
                }
            }
            Ok(Err(Error::LeaseLost)) => {
                tracing::warn!(
                    "job {}: lease lost; this attempt's output is dropped",
                    job.id
                );
            }
            Ok(Err(Error::Released)) => {
                labels::discard_building_versions(&store.pool, job.id).await?;
                jobs::release(&store.pool, job.id, worker).await?;
            }
            Ok(Err(Error::Cancelled)) => {
                labels::discard_building_versions(&store.pool, job.id).await?;
                let (p, m) = ctx.progress.lock().map(|g| g.clone()).unwrap_or_default();
                let msg = if m.is_empty() {
                    "cancelled".to_string()
                } else {
                    format!("cancelled at progress {p:.4} ({m})")
                };
                jobs::mark_cancelled(&store.pool, job.id, &msg).await?
            }
            Ok(Err(e)) => {
                labels::discard_building_versions(&store.pool, job.id).await?;
                let retryable = matches!(
                    &e,
                    Error::Store(radlab_store::Error::Db(_)) | Error::Internal(_)
                );
                jobs::fail(&store.pool, job.id, worker, &e.to_string(), retryable).await?;
            }
            Err(panic) => {
                labels::discard_building_versions(&store.pool, job.id).await?;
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
