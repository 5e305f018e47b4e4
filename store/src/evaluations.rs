//! Stored evaluations (the metrics object of two label versions).

use crate::{DbConn, DbPool};
use serde::Serialize;
use sqlx::FromRow;

use crate::{Error, Result};

/// One evaluation row.
#[derive(Debug, Clone, FromRow, Serialize)]
pub struct EvaluationRow {
    pub id: i64,
    pub job_id: i64,
    pub reference_version: i64,
    pub predictions_version: i64,
    pub kind: String,
    #[serde(skip)]
    pub metrics_json: String,
    pub created_us: i64,
}

impl EvaluationRow {
    pub fn metrics(&self) -> Result<serde_json::Value> {
        serde_json::from_str(&self.metrics_json).map_err(|e| Error::Corrupt {
            table: "evaluations",
            column: "metrics_json",
            message: e.to_string(),
        })
    }
}

/// Store the result of evaluation job `job_id` (a second call for the same
/// job keeps the first row).
pub async fn insert_evaluation(
    conn: &mut DbConn,
    job_id: i64,
    reference_version: i64,
    predictions_version: i64,
    kind: &str,
    metrics: &serde_json::Value,
    created_us: i64,
) -> Result<()> {
    sqlx::query(
        "INSERT INTO evaluations (job_id, reference_version, predictions_version, kind, metrics_json, created_us) \
         VALUES ($1, $2, $3, $4, $5, $6) ON CONFLICT DO NOTHING",
    )
    .bind(job_id)
    .bind(reference_version)
    .bind(predictions_version)
    .bind(kind)
    .bind(metrics.to_string())
    .bind(created_us)
    .execute(&mut *conn)
    .await?;
    Ok(())
}

const COLS: &str = "SELECT id, job_id, reference_version, predictions_version, kind, metrics_json, created_us FROM evaluations";

pub async fn evaluation_for_job(pool: &DbPool, job_id: i64) -> Result<Option<EvaluationRow>> {
    Ok(
        sqlx::query_as(sqlx::AssertSqlSafe(format!("{COLS} WHERE job_id = $1")))
            .bind(job_id)
            .fetch_optional(pool)
            .await?,
    )
}

/// Evaluations that involve `version` on either side, newest first.
pub async fn evaluations_of_version(pool: &DbPool, version: i64) -> Result<Vec<EvaluationRow>> {
    Ok(sqlx::query_as(sqlx::AssertSqlSafe(format!(
        "{COLS} WHERE reference_version = $1 OR predictions_version = $1 ORDER BY id DESC"
    )))
    .bind(version)
    .fetch_all(pool)
    .await?)
}
