//! The registries: job kinds (what a worker can run) and labelling stages
//! (what a label run can contain).
//!
//! A **job kind** is a name, a parameter check and an async function over a
//! [`JobContext`]. A **stage** is a step of the labelling pipeline: a name,
//! the job kind that runs it, the stages whose output versions it reads,
//! and the kind of label version it writes. A label run is planned from
//! the stages: each stage's job depends on the jobs of its input stages
//! that are in the same run (a stage whose input stage is not in the run
//! reads the sequence's newest version of that stage's output kind).
//!
//! To plug in a stage: add its job kind to [`JOB_KINDS`] and its entry to
//! [`STAGES`] (in pipeline order). The paper's pipeline is
//! [`PIPELINE`]; a label run with no stages named runs those of them that
//! are registered.

use std::future::Future;
use std::path::PathBuf;
use std::pin::Pin;

use radlab_store::{jobs, labels, runs};
use serde::Deserialize;
use serde_json::{Map, Value, json};

use crate::ingest::{IngestOptions, ingest_sequence};
use crate::runner::JobContext;
use crate::{Error, Result};

/// What a job kind's function returns.
pub type StageFuture<'a> = Pin<Box<dyn Future<Output = Result<Value>> + Send + 'a>>;
/// A job kind's function: run the job, return its result object.
pub type RunFn = for<'a> fn(&'a JobContext, &'a jobs::Job) -> StageFuture<'a>;

/// A kind of job the worker can run.
#[derive(Debug, Clone, Copy)]
pub struct JobKind {
    pub name: &'static str,
    pub description: &'static str,
    /// Check params before enqueueing; the error names the field.
    pub validate: fn(&Value) -> Result<()>,
    pub run: RunFn,
}

/// A labelling stage.
#[derive(Debug, Clone, Copy)]
pub struct Stage {
    pub name: &'static str,
    pub job_kind: &'static str,
    /// Stages whose output versions this stage reads.
    pub inputs: &'static [&'static str],
    /// The label version kind it writes.
    pub output_kind: &'static str,
}

/// The paper's labelling pipeline, in order.
pub const PIPELINE: [&str; 5] = ["fuse", "track", "refine", "transfer", "doppler"];

/// Every job kind this worker runs.
pub static JOB_KINDS: &[JobKind] = &[
    JobKind {
        name: "ingest",
        description: "ingest a Boreas / Boreas-RT directory: params {path, name?, copy?}",
        validate: validate_ingest,
        run: run_ingest,
    },
    JobKind {
        name: "clone-version",
        description: "copy a label version into a new `manual` child version for review / editing, \
                      in chunks of scans: params {version, chunk_scans?}",
        validate: crate::clone::validate,
        run: crate::clone::run,
    },
    JobKind {
        name: "fuse",
        description: "kernel box fusion of the sequence's detector views, then temporal refinement: writes lidar-fused",
        validate: crate::label_stages::validate,
        run: crate::label_stages::run_fuse,
    },
    JobKind {
        name: "track",
        description: "offline tracking of a lidar-fused version: writes lidar-tracks",
        validate: crate::label_stages::validate,
        run: crate::label_stages::run_track,
    },
    JobKind {
        name: "refine",
        description: "continuous-time GP trajectory per track: writes lidar-refined",
        validate: crate::label_stages::validate,
        run: crate::label_stages::run_refine,
    },
    JobKind {
        name: "transfer",
        description: "refined trajectories to every radar scan at the azimuth-crossing time t*: writes radar",
        validate: crate::label_stages::validate,
        run: crate::label_stages::run_transfer,
    },
    JobKind {
        name: "ego-doppler",
        description: "radar ego velocity of every scan of the sequence from its Doppler (RANSAC + IRLS), stored per \
                      scan: params {method?: averaged-pairs (default) | published}",
        validate: crate::doppler_stages::validate_ego,
        run: crate::doppler_stages::run_ego,
    },
    JobKind {
        name: "doppler",
        description: "per-vehicle Doppler longitudinal speed of every box of a radar box version (the input of the \
                      run's transfer stage, or params.version; params.buffer_m: the sector buffer, default the paper's 1 m): \
                      writes a radar child version whose boxes carry doppler",
        validate: crate::doppler_stages::validate_doppler,
        run: crate::doppler_stages::run_doppler,
    },
    JobKind {
        name: "track-radar",
        description: "online radar tracking of a radar box version (params.boxes, else the run's doppler output) with \
                      the birth-velocity prior params.prior: zero | doppler (default) | groundtruth: writes radar-tracks",
        validate: crate::doppler_stages::validate_track_radar,
        run: crate::doppler_stages::run_track_radar,
    },
    JobKind {
        name: "evaluate",
        description: "score a predictions label version against a reference version (AP, HOTA, CLEAR, Identity, \
                      speed bins) and store the metrics object with both: params {reference_version, \
                      predictions_version, kind?}",
        validate: validate_evaluate,
        run: run_evaluate,
    },
    JobKind {
        name: "noop",
        description: "does nothing (queue throughput benchmarks and tests): params {sleep_ms?}",
        validate: validate_noop,
        run: run_noop,
    },
];

/// Every stage a label run may contain, in pipeline order. The pipeline
/// stages (fuse, track, refine, transfer, doppler) plug in here as they are
/// written.
pub static STAGES: &[Stage] = &[
    Stage {
        name: "fuse",
        job_kind: "fuse",
        inputs: &[],
        output_kind: "lidar-fused",
    },
    Stage {
        name: "track",
        job_kind: "track",
        inputs: &["fuse"],
        output_kind: "lidar-tracks",
    },
    Stage {
        name: "refine",
        job_kind: "refine",
        inputs: &["track"],
        output_kind: "lidar-refined",
    },
    Stage {
        name: "transfer",
        job_kind: "transfer",
        inputs: &["refine"],
        output_kind: "radar",
    },
    Stage {
        name: "doppler",
        job_kind: "doppler",
        inputs: &["transfer"],
        output_kind: "radar",
    },
    Stage {
        name: "track-radar",
        job_kind: "track-radar",
        inputs: &["doppler"],
        output_kind: "radar-tracks",
    },
    Stage {
        name: "review-copy",
        job_kind: "clone-version",
        inputs: &[],
        output_kind: "manual",
    },
];

pub fn job_kind(name: &str) -> Option<&'static JobKind> {
    JOB_KINDS.iter().find(|k| k.name == name)
}

pub fn stage(name: &str) -> Option<&'static Stage> {
    STAGES.iter().find(|s| s.name == name)
}

/// The job kind names, comma separated.
pub fn kind_names() -> String {
    JOB_KINDS
        .iter()
        .map(|k| k.name)
        .collect::<Vec<_>>()
        .join(", ")
}

fn stage_names() -> String {
    STAGES.iter().map(|s| s.name).collect::<Vec<_>>().join(", ")
}

/// Check a job's kind and params before it is enqueued; the error names the
/// field at fault (`kind`, `params`, `params.version`, ...).
pub fn validate_job(kind: &str, params: &Value) -> Result<()> {
    let k = job_kind(kind).ok_or_else(|| {
        Error::params(
            "kind",
            format!("unknown job kind {kind:?} (known: {})", kind_names()),
        )
    })?;
    (k.validate)(params)
}

/// `params` as an object whose keys are all in `known`.
pub fn params_object<'a>(params: &'a Value, known: &[&str]) -> Result<&'a Map<String, Value>> {
    let obj = match params {
        Value::Object(m) => m,
        other => {
            return Err(Error::params(
                "params",
                format!("must be a JSON object, got {other}"),
            ));
        }
    };
    for k in obj.keys() {
        if !known.contains(&k.as_str()) {
            return Err(Error::params(
                format!("params.{k}"),
                format!("unknown parameter (known: {})", known.join(", ")),
            ));
        }
    }
    Ok(obj)
}

/// An optional integer parameter within `range`.
pub fn opt_int(
    obj: &Map<String, Value>,
    key: &str,
    range: std::ops::RangeInclusive<i64>,
) -> Result<Option<i64>> {
    match obj.get(key) {
        None | Some(Value::Null) => Ok(None),
        Some(v) => {
            let n = v.as_i64().ok_or_else(|| {
                Error::params(
                    format!("params.{key}"),
                    format!("must be an integer, got {v}"),
                )
            })?;
            if !range.contains(&n) {
                return Err(Error::params(
                    format!("params.{key}"),
                    format!("must be in {}..={}, got {n}", range.start(), range.end()),
                ));
            }
            Ok(Some(n))
        }
    }
}

// --- ingest -----------------------------------------------------------------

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

fn validate_ingest(params: &Value) -> Result<()> {
    let obj = params_object(params, &["path", "name", "copy"])?;
    match obj.get("path") {
        Some(Value::String(_)) => {}
        None => {
            return Err(Error::params(
                "params.path",
                "missing (the directory to ingest)",
            ));
        }
        Some(v) => {
            return Err(Error::params(
                "params.path",
                format!("must be a string, got {v}"),
            ));
        }
    }
    if let Some(v) = obj.get("name").filter(|v| !v.is_null() && !v.is_string()) {
        return Err(Error::params(
            "params.name",
            format!("must be a string, got {v}"),
        ));
    }
    if let Some(v) = obj.get("copy").filter(|v| !v.is_boolean()) {
        return Err(Error::params(
            "params.copy",
            format!("must be true or false, got {v}"),
        ));
    }
    Ok(())
}

fn run_ingest<'a>(ctx: &'a JobContext, job: &'a jobs::Job) -> StageFuture<'a> {
    Box::pin(async move {
        let p: IngestParams = serde_json::from_value(job.params_value())
            .map_err(|e| Error::params("params", e.to_string()))?;
        let opts = IngestOptions {
            name: p.name,
            copy: p.copy,
            map: None,
        };
        let progress = |f: f64, m: &str| ctx.progress(f, m);
        let out = ingest_sequence(&ctx.store, &p.path, &opts, &progress).await?;
        serde_json::to_value(&out).map_err(|e| Error::Internal(e.to_string()))
    })
}

// --- evaluate ---------------------------------------------------------------

fn validate_evaluate(params: &Value) -> Result<()> {
    serde_json::from_value::<crate::evaluate::EvaluateParams>(params.clone())
        .map(|_| ())
        .map_err(|e| Error::params("params", e.to_string()))
}

fn run_evaluate<'a>(ctx: &'a JobContext, job: &'a jobs::Job) -> StageFuture<'a> {
    Box::pin(async move {
        let p: crate::evaluate::EvaluateParams = serde_json::from_value(job.params_value())
            .map_err(|e| Error::params("params", e.to_string()))?;
        crate::evaluate::run(&ctx.store, job.id, &p).await
    })
}

// --- noop -------------------------------------------------------------------

fn validate_noop(params: &Value) -> Result<()> {
    let obj = params_object(params, &["sleep_ms"])?;
    opt_int(obj, "sleep_ms", 0..=600_000)?;
    Ok(())
}

fn run_noop<'a>(ctx: &'a JobContext, job: &'a jobs::Job) -> StageFuture<'a> {
    Box::pin(async move {
        let params = job.params_value();
        let obj = params_object(&params, &["sleep_ms"])?;
        if let Some(ms) = opt_int(obj, "sleep_ms", 0..=600_000)? {
            let end = std::time::Instant::now() + std::time::Duration::from_millis(ms as u64);
            while std::time::Instant::now() < end {
                ctx.step(0.5, "sleeping").await?;
                tokio::time::sleep(std::time::Duration::from_millis(20)).await;
            }
        }
        Ok(json!({"worker": ctx.worker}))
    })
}

// --- label runs -------------------------------------------------------------

/// Plan a label run of `requested` stages (default: the registered
/// pipeline stages) over `sequence_id`. Errors name the field
/// (`stages`, `stages[i]`).
pub fn plan_run(
    sequence_id: i64,
    requested: Option<&[String]>,
    params: &Value,
    idempotency_key: Option<String>,
    schedule_id: Option<i64>,
) -> Result<runs::NewRun> {
    let names: Vec<String> = match requested {
        Some(r) if !r.is_empty() => r.to_vec(),
        _ => {
            let available: Vec<String> = PIPELINE
                .iter()
                .filter(|p| stage(p).is_some())
                .map(|s| s.to_string())
                .collect();
            if available.is_empty() {
                return Err(Error::params(
                    "stages",
                    format!(
                        "none of the pipeline stages ({}) is available in this build; name stages \
                         explicitly (available: {})",
                        PIPELINE.join(", "),
                        stage_names()
                    ),
                ));
            }
            available
        }
    };
    for (i, n) in names.iter().enumerate() {
        if stage(n).is_none() {
            let why = if PIPELINE.contains(&n.as_str()) {
                format!("stage {n:?} is not available in this build yet")
            } else {
                format!("unknown stage {n:?}")
            };
            return Err(Error::params(
                format!("stages[{i}]"),
                format!("{why} (available: {})", stage_names()),
            ));
        }
        if names[..i].contains(n) {
            return Err(Error::params(
                format!("stages[{i}]"),
                format!("stage {n:?} appears twice"),
            ));
        }
    }
    // Pipeline (registry) order, whatever order they were named in.
    let ordered: Vec<&'static Stage> = STAGES
        .iter()
        .filter(|s| names.iter().any(|n| n == s.name))
        .collect();
    let stage_params = match params {
        Value::Null => Map::new(),
        Value::Object(m) => m.clone(),
        other => {
            return Err(Error::params(
                "params",
                format!("must be an object keyed by stage, got {other}"),
            ));
        }
    };
    for k in stage_params.keys() {
        if !ordered.iter().any(|s| s.name == k) {
            return Err(Error::params(
                format!("params.{k}"),
                "not a stage of this run (params are keyed by stage name)",
            ));
        }
    }
    let mut plan = Vec::with_capacity(ordered.len());
    for s in &ordered {
        let depends_on: Vec<usize> = s
            .inputs
            .iter()
            .filter_map(|inp| ordered.iter().position(|o| o.name == *inp))
            .collect();
        let mut p = Map::new();
        p.insert("stage".into(), json!(s.name));
        if let Some(Value::Object(extra)) = stage_params.get(s.name) {
            for (k, v) in extra {
                p.insert(k.clone(), v.clone());
            }
        }
        plan.push(runs::PlannedJob {
            kind: s.job_kind.to_string(),
            params: Value::Object(p),
            depends_on,
            max_attempts: 3,
        });
    }
    Ok(runs::NewRun {
        sequence_id,
        stages: ordered.iter().map(|s| s.name.to_string()).collect(),
        params: Value::Object(stage_params),
        idempotency_key,
        schedule_id,
        plan,
    })
}

/// The label version made by the job of stage `input` that `job` depends
/// on in its run, or else the sequence's newest version of that stage's
/// output kind.
pub async fn input_version(ctx: &JobContext, job: &jobs::Job, input: &str) -> Result<i64> {
    let st = stage(input).ok_or_else(|| Error::Internal(format!("unknown input stage {input}")))?;
    for dep in jobs::dependencies(ctx.pool(), job.id).await? {
        let d = jobs::get_job(ctx.pool(), dep).await?;
        if d.params_value().get("stage").and_then(Value::as_str) == Some(input) {
            return d
                .result_value()
                .and_then(|r| r.get("label_version_id").and_then(Value::as_i64))
                .ok_or_else(|| {
                    Error::Internal(format!(
                        "dependency job {dep} ({input}) has no label_version_id"
                    ))
                });
        }
    }
    let seq = job
        .sequence_id
        .ok_or_else(|| Error::params("sequence_id", "the job has no sequence"))?;
    labels::list_label_versions(ctx.pool(), seq)
        .await?
        .into_iter()
        .rev()
        .find(|v| v.kind == st.output_kind)
        .map(|v| v.id)
        .ok_or_else(|| {
            Error::input(
                format!("sequence {seq}"),
                format!("has no {} version for stage {input}", st.output_kind),
            )
        })
}
