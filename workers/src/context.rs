//! What every stage depends on: the running job's view of the queue
//! ([`JobContext`]: progress steps that check cancel and lease, the
//! blocking pool, the job's output versions) and the one [`run_blocking`]
//! of server and workers.
//!
//! This module sits at the bottom of the crate (with [`crate::params`] and
//! [`crate::inputs`]): stages import it, it imports no stage.

use std::future::Future;
use std::pin::Pin;
use std::sync::atomic::{AtomicU8, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Instant;

use radlab_core::labels::{LabelFrame, LabelScan};
use radlab_store::labels::VersionKind;
use radlab_store::{DbPool, Store, jobs, labels, now_us};
use serde_json::{Value, json};

use crate::params::{JobSpec, StageName};
use crate::{Error, Result};

/// What a job kind's function returns: its result object.
pub type StageFuture<'a> = Pin<Box<dyn Future<Output = Result<Value>> + Send + 'a>>;

/// Progress is written to the database at most this often per job.
pub const PROGRESS_WRITE_EVERY: std::time::Duration = std::time::Duration::from_millis(250);

pub(crate) const GO: u8 = 0;
pub(crate) const CANCEL: u8 = 1;
pub(crate) const LEASE_LOST: u8 = 2;
pub(crate) const RELEASE: u8 = 3;

/// The running job's view of the queue: progress, the stop reason and the
/// database.
#[derive(Debug, Clone)]
pub struct JobContext {
    pub store: Store,
    pub job_id: i64,
    pub worker: String,
    pub(crate) stop: Arc<AtomicU8>,
    pub(crate) progress: Arc<Mutex<(f64, String)>>,
    last_write: Arc<Mutex<Option<Instant>>>,
    pub(crate) lease_us: i64,
}

impl JobContext {
    pub(crate) fn new(store: Store, job_id: i64, worker: String, lease_us: i64) -> Self {
        JobContext {
            store,
            job_id,
            worker,
            stop: Arc::new(AtomicU8::new(GO)),
            progress: Arc::new(Mutex::new((0.0, String::new()))),
            last_write: Arc::new(Mutex::new(None)),
            lease_us,
        }
    }

    pub fn pool(&self) -> &DbPool {
        &self.store.pool
    }

    pub(crate) fn stop_error(&self) -> Option<Error> {
        match self.stop.load(Ordering::SeqCst) {
            CANCEL => Some(Error::Cancelled),
            LEASE_LOST => Some(Error::LeaseLost),
            RELEASE => Some(Error::Released),
            _ => None,
        }
    }

    /// Record progress without touching the database (the heartbeat writes
    /// it); `false` when the job must stop.
    pub fn progress(&self, fraction: f64, message: &str) -> bool {
        if let Ok(mut p) = self.progress.lock() {
            *p = (fraction, message.to_string());
        }
        self.stop.load(Ordering::SeqCst) == GO
    }

    /// A progress step between chunks of work: records progress (written
    /// at most every [`PROGRESS_WRITE_EVERY`]) and checks the job's row, so
    /// a cancel request or a lost lease stops the stage here.
    pub async fn step(&self, fraction: f64, message: &str) -> Result<()> {
        self.progress(fraction, message);
        if let Some(e) = self.stop_error() {
            return Err(e);
        }
        let due = {
            let mut last = self.last_write.lock().unwrap_or_else(|p| p.into_inner());
            let due = last.is_none_or(|t| t.elapsed() >= PROGRESS_WRITE_EVERY);
            if due {
                *last = Some(Instant::now());
            }
            due
        };
        if due
            && jobs::heartbeat(
                self.pool(),
                self.job_id,
                &self.worker,
                self.lease_us,
                Some((fraction, message)),
            )
            .await?
        {
            return Ok(());
        }
        match jobs::step_state(self.pool(), self.job_id, &self.worker).await? {
            jobs::StepState::Continue => Ok(()),
            jobs::StepState::Cancel => {
                self.stop.store(CANCEL, Ordering::SeqCst);
                Err(Error::Cancelled)
            }
            jobs::StepState::LeaseLost => {
                self.stop.store(LEASE_LOST, Ordering::SeqCst);
                Err(Error::LeaseLost)
            }
        }
    }

    /// Run CPU-heavy stage code on the blocking pool, off the async runtime.
    pub async fn blocking<T, F>(&self, f: F) -> Result<T>
    where
        F: FnOnce() -> Result<T> + Send + 'static,
        T: Send + 'static,
    {
        run_blocking(f).await
    }

    /// Start this job's output version (`building`, invisible until the job
    /// succeeds). Fails with [`Error::LeaseLost`] when the job is no longer
    /// this worker's.
    pub async fn begin_version(&self, v: &labels::NewLabelVersion<'_>) -> Result<i64> {
        let mut conn = self
            .pool()
            .acquire()
            .await
            .map_err(radlab_store::Error::from)?;
        let v = labels::NewLabelVersion {
            job_id: Some(self.job_id),
            ..v.clone()
        };
        labels::begin_version_for_job(&mut conn, &v, &self.worker)
            .await?
            .ok_or(Error::LeaseLost)
    }
}

/// Run CPU-heavy code on the blocking pool, off the async runtime; a panic
/// in `f` propagates (the runner turns it into a failed job).
pub async fn run_blocking<T, F>(f: F) -> Result<T>
where
    F: FnOnce() -> Result<T> + Send + 'static,
    T: Send + 'static,
{
    match tokio::task::spawn_blocking(f).await {
        Ok(r) => r,
        Err(e) if e.is_panic() => std::panic::resume_unwind(e.into_panic()),
        Err(e) => Err(Error::Internal(format!("blocking task: {e}"))),
    }
}

/// The job's sequence (every stage job has one: checked when posted).
pub fn sequence_of(job: &jobs::Job) -> Result<i64> {
    job.sequence_id
        .ok_or_else(|| Error::params("sequence_id", "a stage job needs its sequence"))
}

/// Where a stage's output came from: recorded as the version's `params`
/// (provenance) and hashed into its fingerprint.
#[derive(Debug, Clone)]
pub struct Provenance {
    /// The job kind that made it.
    pub job_kind: &'static str,
    /// The kind of version that job kind writes.
    pub output: Option<VersionKind>,
    /// The job's resolved parameters (the stage config with its defaults
    /// filled in), without the run's `stage` tag.
    pub config: Value,
    /// The label versions it read.
    pub inputs: Vec<i64>,
    /// Other inputs that are not label versions (detection set ids, ...).
    pub other_inputs: Value,
}

impl Provenance {
    /// The provenance of a job of `P`'s kind run with `params` over the
    /// label versions `inputs`.
    pub fn of<P: JobSpec>(params: &P, inputs: Vec<i64>) -> Self {
        let mut config = serde_json::to_value(params).unwrap_or(Value::Null);
        if let Value::Object(m) = &mut config {
            m.remove("stage");
        }
        Provenance {
            job_kind: P::KIND,
            output: P::OUTPUT,
            config,
            inputs,
            other_inputs: Value::Null,
        }
    }

    pub fn with_other_inputs(mut self, other: Value) -> Self {
        self.other_inputs = other;
        self
    }

    /// BLAKE3 over the canonical JSON (sorted keys) of the kind, config,
    /// inputs, sequence and code version.
    pub fn fingerprint(&self, sequence_id: i64) -> String {
        let canonical = json!({
            "job_kind": self.job_kind,
            "config": self.config,
            "inputs": self.inputs,
            "other_inputs": self.other_inputs,
            "sequence_id": sequence_id,
            "code_version": radlab_store::CODE_VERSION,
        });
        blake3::hash(canonical.to_string().as_bytes())
            .to_hex()
            .to_string()
    }

    fn record(&self, job_id: i64, fingerprint: &str) -> Value {
        json!({
            "job_id": job_id,
            "job_kind": self.job_kind,
            "config": self.config,
            "inputs": self.inputs,
            "other_inputs": self.other_inputs,
            "code_version": radlab_store::CODE_VERSION,
            "fingerprint": fingerprint,
        })
    }
}

/// What a stage writes: a version of its job kind's output kind.
#[derive(Debug, Clone, Copy)]
pub struct Output<'a> {
    pub sequence_id: i64,
    pub frame: LabelFrame,
    pub provenance: &'a Provenance,
}

impl JobContext {
    /// The ready version a stage with this provenance made before, if any:
    /// the stage answers it instead of computing a copy.
    pub async fn reusable(
        &self,
        sequence_id: i64,
        provenance: &Provenance,
    ) -> Result<Option<Value>> {
        let fp = provenance.fingerprint(sequence_id);
        let mut conn = self
            .pool()
            .acquire()
            .await
            .map_err(radlab_store::Error::from)?;
        let Some(id) = labels::find_by_fingerprint(&mut conn, sequence_id, &fp).await? else {
            return Ok(None);
        };
        drop(conn);
        let v = labels::get_label_version(self.pool(), id).await?;
        Ok(Some(json!({
            "label_version_id": id,
            "kind": v.kind,
            "reused": true,
            "scans": v.stats.get("num_scans"),
            "boxes": v.stats.get("num_boxes"),
        })))
    }

    /// Write `scans` as the job's output version in chunks (a progress step,
    /// cancel and lease check before each), recording the provenance and
    /// fingerprint. Progress runs from `from` to 1.
    pub async fn write_version(
        &self,
        job: &jobs::Job,
        out: Output<'_>,
        scans: &[LabelScan],
        from: f64,
    ) -> Result<Value> {
        let creator = format!("job {}", job.id);
        let kind = out.provenance.output.ok_or_else(|| {
            Error::Internal(format!(
                "job kind {} writes no label version",
                out.provenance.job_kind
            ))
        })?;
        let fp = out.provenance.fingerprint(out.sequence_id);
        let id = self
            .begin_version(&labels::NewLabelVersion {
                sequence_id: out.sequence_id,
                kind,
                frame: out.frame,
                parents: &out.provenance.inputs,
                job_id: Some(job.id),
                params: out.provenance.record(job.id, &fp),
                creator: &creator,
                created_us: now_us(),
            })
            .await?;
        {
            let mut conn = self
                .pool()
                .acquire()
                .await
                .map_err(radlab_store::Error::from)?;
            labels::set_fingerprint(&mut conn, id, &fp).await?;
        }
        let chunks = scans.chunks(256).collect::<Vec<_>>();
        for (i, c) in chunks.iter().enumerate() {
            self.step(
                from + (1.0 - from) * i as f64 / chunks.len().max(1) as f64,
                &format!("writing {kind} chunk {} of {}", i + 1, chunks.len()),
            )
            .await?;
            let mut conn = self
                .pool()
                .acquire()
                .await
                .map_err(radlab_store::Error::from)?;
            labels::append_scans(&mut conn, id, c).await?;
        }
        // A last step once every chunk is in: a cancel, a lost lease or a
        // SIGTERM that came during the last chunk stops the job here, before
        // the runner makes the version ready.
        self.step(1.0, &format!("wrote {kind}")).await?;
        let boxes: usize = scans.iter().map(|s| s.boxes.len()).sum();
        Ok(json!({"label_version_id": id, "kind": kind, "scans": scans.len(), "boxes": boxes}))
    }
}

impl JobContext {
    /// The label version made by the job of stage `input` that `job`
    /// depends on in its run, or else the sequence's newest version of that
    /// stage's output kind.
    pub async fn input_version(&self, job: &jobs::Job, input: StageName) -> Result<i64> {
        for dep in jobs::dependencies(self.pool(), job.id).await? {
            let d = jobs::get_job(self.pool(), dep).await?;
            if d.params_value().get("stage").and_then(Value::as_str) == Some(input.as_str()) {
                return d
                    .result_value()
                    .and_then(|r| r.get("label_version_id").and_then(Value::as_i64))
                    .ok_or_else(|| {
                        Error::Internal(format!(
                            "dependency job {dep} ({}) has no label_version_id",
                            input.as_str()
                        ))
                    });
            }
        }
        let seq = sequence_of(job)?;
        let kind = input.output_kind().ok_or_else(|| {
            Error::Internal(format!("stage {} writes no label version", input.as_str()))
        })?;
        labels::list_label_versions(self.pool(), seq)
            .await?
            .into_iter()
            .rev()
            .find(|v| v.kind == kind)
            .map(|v| v.id)
            .ok_or_else(|| {
                Error::input(
                    format!("sequence {seq}"),
                    format!("has no {kind} version for stage {}", input.as_str()),
                )
            })
    }
}
