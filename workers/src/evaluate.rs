//! The `evaluate` job: score a predictions version against a reference
//! version with core's metrics and store the metrics object with both.

use radlab_core::metrics::{EvalKind, MetricsReport, evaluate, frames_from_documents};
use radlab_store::{Store, evaluations, labels, now_us};

use crate::{Error, Result};

pub use crate::params::EvaluateParams;

pub fn kind_str(k: EvalKind) -> &'static str {
    match k {
        EvalKind::Detection => "detection",
        EvalKind::Tracking => "tracking",
        EvalKind::Both => "both",
    }
}

/// Check that both versions exist, are of one sequence and one frame.
pub async fn check_versions(store: &Store, p: &EvaluateParams) -> Result<i64> {
    let r = labels::get_label_version(&store.pool, p.reference_version).await?;
    let q = labels::get_label_version(&store.pool, p.predictions_version).await?;
    if r.sequence_id != q.sequence_id {
        return Err(Error::Params {
            field: "predictions_version".into(),
            message: format!(
                "version {} is of sequence {}, the reference {} of sequence {}",
                q.id, q.sequence_id, r.id, r.sequence_id
            ),
        });
    }
    if r.frame != q.frame {
        return Err(Error::Params {
            field: "predictions_version".into(),
            message: format!(
                "version {} is in the {:?} frame, the reference {} in the {:?} frame",
                q.id, q.frame, r.id, r.frame
            ),
        });
    }
    Ok(r.sequence_id)
}

/// Compute the metrics of `p` (CPU work off the async runtime).
pub async fn compute(store: &Store, p: &EvaluateParams) -> Result<MetricsReport> {
    check_versions(store, p).await?;
    let reference = labels::load_document(&store.pool, p.reference_version, None).await?;
    let predictions = labels::load_document(&store.pool, p.predictions_version, None).await?;
    let kind = p.kind;
    let (rn, pn) = (
        format!("label version {}", p.reference_version),
        format!("label version {}", p.predictions_version),
    );
    crate::context::run_blocking(move || -> Result<MetricsReport> {
        let frames = frames_from_documents(&reference, &predictions, &rn, &pn)?;
        Ok(evaluate(&frames, kind))
    })
    .await
}

/// Run evaluation job `job_id`: compute and store; returns the job result.
pub async fn run(store: &Store, job_id: i64, p: &EvaluateParams) -> Result<serde_json::Value> {
    let report = compute(store, p).await?;
    let metrics = serde_json::to_value(&report).map_err(|e| Error::Internal(e.to_string()))?;
    let mut conn = store
        .pool
        .acquire()
        .await
        .map_err(radlab_store::Error::from)?;
    evaluations::insert_evaluation(
        &mut conn,
        job_id,
        p.reference_version,
        p.predictions_version,
        kind_str(p.kind),
        &metrics,
        now_us(),
    )
    .await?;
    Ok(
        serde_json::json!({"evaluation_id": job_id, "reference_version": p.reference_version, "predictions_version": p.predictions_version, "metrics": metrics}),
    )
}
