//! Label runs: one sequence's stage DAG, enqueued as jobs with
//! dependencies in one transaction, deduplicated by an idempotency key.

use crate::{DbConn, DbPool};
use serde::Serialize;

use crate::jobs::{self, Job, NewJob};
use crate::{Error, Result, now_us};

/// One job of a run's plan: `depends_on` indexes earlier entries.
#[derive(Debug, Clone)]
pub struct PlannedJob {
    pub kind: String,
    pub params: serde_json::Value,
    pub depends_on: Vec<usize>,
    pub max_attempts: i64,
}

/// What to enqueue.
#[derive(Debug, Clone)]
pub struct NewRun {
    pub sequence_id: i64,
    /// The stage names, in plan order.
    pub stages: Vec<String>,
    pub params: serde_json::Value,
    pub idempotency_key: Option<String>,
    pub schedule_id: Option<i64>,
    pub plan: Vec<PlannedJob>,
}

/// A run and its jobs (the contract's `{"run_id", "jobs": [...]}` plus more).
#[derive(Debug, Clone, Serialize)]
pub struct Run {
    pub run_id: i64,
    pub sequence_id: i64,
    pub stages: Vec<String>,
    pub idempotency_key: Option<String>,
    pub schedule_id: Option<i64>,
    pub created_us: i64,
    pub jobs: Vec<Job>,
}

/// Enqueue a run; an idempotency key used before returns the first run
/// (`false` = not newly created).
pub async fn create_run(pool: &DbPool, run: &NewRun) -> Result<(Run, bool)> {
    if let Some(key) = &run.idempotency_key
        && let Some(id) = find_by_key(pool, key).await?
    {
        return Ok((get_run(pool, id).await?, false));
    }
    let mut tx = pool.begin().await?;
    match create_run_in(&mut tx, run).await {
        Ok(id) => {
            tx.commit().await?;
            Ok((get_run(pool, id).await?, true))
        }
        Err(Error::Db(sqlx::Error::Database(d)))
            if d.is_unique_violation() && run.idempotency_key.is_some() =>
        {
            drop(tx);
            let key = run.idempotency_key.as_deref().unwrap_or_default();
            let id = find_by_key(pool, key)
                .await?
                .ok_or_else(|| Error::Conflict(d.to_string()))?;
            Ok((get_run(pool, id).await?, false))
        }
        Err(e) => Err(e),
    }
}

/// Insert a run and its jobs on `conn`, inside the caller's transaction.
pub async fn create_run_in(conn: &mut DbConn, run: &NewRun) -> Result<i64> {
    let run_id: i64 = sqlx::query_scalar(
        "INSERT INTO label_runs (sequence_id, stages_json, params_json, idempotency_key, schedule_id, created_us) \
         VALUES ($1, $2, $3, $4, $5, $6) RETURNING id",
    )
    .bind(run.sequence_id)
    .bind(serde_json::to_string(&run.stages).expect("strings serialise"))
    .bind(run.params.to_string())
    .bind(&run.idempotency_key)
    .bind(run.schedule_id)
    .bind(now_us())
    .fetch_one(&mut *conn)
    .await?;
    let mut ids: Vec<i64> = Vec::with_capacity(run.plan.len());
    for (i, p) in run.plan.iter().enumerate() {
        let mut depends_on = Vec::with_capacity(p.depends_on.len());
        for &d in &p.depends_on {
            let id = ids.get(d).copied().ok_or_else(|| {
                Error::Conflict(format!(
                    "plan entry {i} ({}) depends on entry {d}, which does not come before it",
                    p.kind
                ))
            })?;
            depends_on.push(id);
        }
        let job = jobs::enqueue_in(
            conn,
            &NewJob {
                kind: p.kind.clone(),
                sequence_id: Some(run.sequence_id),
                params: p.params.clone(),
                priority: 0,
                max_attempts: p.max_attempts,
                idempotency_key: None,
                depends_on,
                run_id: Some(run_id),
            },
        )
        .await?;
        ids.push(job.id);
    }
    Ok(run_id)
}

async fn find_by_key(pool: &DbPool, key: &str) -> Result<Option<i64>> {
    Ok(
        sqlx::query_scalar("SELECT id FROM label_runs WHERE idempotency_key = $1")
            .bind(key)
            .fetch_optional(pool)
            .await?,
    )
}

/// (sequence_id, stages_json, idempotency_key, schedule_id, created_us)
type RunRow = (i64, String, Option<String>, Option<i64>, i64);

/// A run with its jobs in plan order.
pub async fn get_run(pool: &DbPool, id: i64) -> Result<Run> {
    let row: Option<RunRow> = sqlx::query_as(
        "SELECT sequence_id, stages_json, idempotency_key, schedule_id, created_us FROM label_runs WHERE id = $1",
    )
    .bind(id)
    .fetch_optional(pool)
    .await?;
    let Some((sequence_id, stages_json, idempotency_key, schedule_id, created_us)) = row else {
        return Err(Error::NotFound {
            what: "label run",
            id: id.to_string(),
        });
    };
    let stages = serde_json::from_str(&stages_json).map_err(|e| Error::Corrupt {
        table: "label_runs",
        column: "stages_json",
        message: e.to_string(),
    })?;
    let job_ids: Vec<i64> = sqlx::query_scalar("SELECT id FROM jobs WHERE run_id = $1 ORDER BY id")
        .bind(id)
        .fetch_all(pool)
        .await?;
    let mut jobs_out = Vec::with_capacity(job_ids.len());
    for j in job_ids {
        jobs_out.push(jobs::get_job(pool, j).await?);
    }
    Ok(Run {
        run_id: id,
        sequence_id,
        stages,
        idempotency_key,
        schedule_id,
        created_us,
        jobs: jobs_out,
    })
}
