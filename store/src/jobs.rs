//! The durable job queue.
//!
//! A job is claimed with one atomic `UPDATE ... WHERE id = (SELECT ... LIMIT 1)
//! RETURNING` (on Postgres the inner select gains `FOR UPDATE SKIP LOCKED`).
//! The claimer holds a lease it renews with heartbeats; a job whose lease
//! expired is claimable again, so a killed worker never loses a job. Success
//! is recorded only by the lease holder, in the same transaction as the
//! job's output, so a job's output is committed at most once.

use serde::Serialize;
use sqlx::{FromRow, SqliteConnection, SqlitePool};

use crate::{Error, Result, now_us};

/// The statuses of a job.
pub const STATUSES: [&str; 5] = ["queued", "running", "succeeded", "failed", "cancelled"];

/// A job as the API shows it.
#[derive(Debug, Clone, Serialize, FromRow)]
pub struct Job {
    pub id: i64,
    pub kind: String,
    pub sequence_id: Option<i64>,
    #[sqlx(rename = "params_json")]
    #[serde(serialize_with = "as_json")]
    pub params: String,
    pub status: String,
    pub priority: i64,
    pub progress: f64,
    pub message: String,
    pub attempts: i64,
    pub max_attempts: i64,
    #[sqlx(rename = "result_json")]
    #[serde(serialize_with = "as_opt_json")]
    pub result: Option<String>,
    pub error: Option<String>,
    pub idempotency_key: Option<String>,
    pub lease_owner: Option<String>,
    pub created_us: i64,
    pub started_us: Option<i64>,
    pub finished_us: Option<i64>,
}

fn as_json<S: serde::Serializer>(s: &str, ser: S) -> std::result::Result<S::Ok, S::Error> {
    let v: serde_json::Value = serde_json::from_str(s).unwrap_or(serde_json::Value::Null);
    serde::Serialize::serialize(&v, ser)
}

fn as_opt_json<S: serde::Serializer>(
    s: &Option<String>,
    ser: S,
) -> std::result::Result<S::Ok, S::Error> {
    match s {
        Some(s) => as_json(s, ser),
        None => ser.serialize_none(),
    }
}

impl Job {
    pub fn params_value(&self) -> serde_json::Value {
        serde_json::from_str(&self.params).unwrap_or(serde_json::Value::Null)
    }
    pub fn result_value(&self) -> Option<serde_json::Value> {
        self.result
            .as_deref()
            .and_then(|r| serde_json::from_str(r).ok())
    }
}

const JOB_COLS: &str = "id, kind, sequence_id, params_json, status, priority, progress, message, attempts, max_attempts, \
                        result_json, error, idempotency_key, lease_owner, created_us, started_us, finished_us";

/// What to enqueue.
#[derive(Debug, Clone)]
pub struct NewJob {
    pub kind: String,
    pub sequence_id: Option<i64>,
    pub params: serde_json::Value,
    pub priority: i64,
    pub max_attempts: i64,
    pub idempotency_key: Option<String>,
}

/// Enqueue a job; with an idempotency key already used, the first job is
/// returned instead (`false` = not newly created).
pub async fn enqueue(pool: &SqlitePool, job: &NewJob) -> Result<(Job, bool)> {
    if let Some(key) = &job.idempotency_key
        && let Some(existing) = find_by_idempotency_key(pool, key).await?
    {
        return Ok((existing, false));
    }
    let now = now_us();
    let res = sqlx::query_as::<_, Job>(sqlx::AssertSqlSafe(format!(
        "INSERT INTO jobs (kind, sequence_id, params_json, status, priority, max_attempts, run_after_us, \
         idempotency_key, created_us) VALUES (?, ?, ?, 'queued', ?, ?, ?, ?, ?) RETURNING {JOB_COLS}"
    )))
    .bind(&job.kind)
    .bind(job.sequence_id)
    .bind(job.params.to_string())
    .bind(job.priority)
    .bind(job.max_attempts)
    .bind(now)
    .bind(&job.idempotency_key)
    .bind(now)
    .fetch_one(pool)
    .await;
    match res {
        Ok(j) => Ok((j, true)),
        // Two requests raced on one key: the loser returns the winner's job.
        Err(sqlx::Error::Database(d))
            if d.is_unique_violation() && job.idempotency_key.is_some() =>
        {
            let key = job.idempotency_key.as_deref().unwrap_or_default();
            let existing = find_by_idempotency_key(pool, key)
                .await?
                .ok_or_else(|| Error::Conflict(d.to_string()))?;
            Ok((existing, false))
        }
        Err(e) => Err(e.into()),
    }
}

pub async fn find_by_idempotency_key(pool: &SqlitePool, key: &str) -> Result<Option<Job>> {
    Ok(sqlx::query_as(sqlx::AssertSqlSafe(format!(
        "SELECT {JOB_COLS} FROM jobs WHERE idempotency_key = ?"
    )))
    .bind(key)
    .fetch_optional(pool)
    .await?)
}

pub async fn get_job(pool: &SqlitePool, id: i64) -> Result<Job> {
    sqlx::query_as(sqlx::AssertSqlSafe(format!(
        "SELECT {JOB_COLS} FROM jobs WHERE id = ?"
    )))
    .bind(id)
    .fetch_optional(pool)
    .await?
    .ok_or(Error::NotFound {
        what: "job",
        id: id.to_string(),
    })
}

pub async fn list_jobs(
    pool: &SqlitePool,
    status: Option<&str>,
    offset: i64,
    limit: i64,
) -> Result<(Vec<Job>, i64)> {
    let rows = sqlx::query_as(sqlx::AssertSqlSafe(format!(
        "SELECT {JOB_COLS} FROM jobs WHERE (?1 IS NULL OR status = ?1) ORDER BY id DESC LIMIT ?2 OFFSET ?3"
    )))
    .bind(status)
    .bind(limit)
    .bind(offset)
    .fetch_all(pool)
    .await?;
    let total: i64 =
        sqlx::query_scalar("SELECT COUNT(*) FROM jobs WHERE (?1 IS NULL OR status = ?1)")
            .bind(status)
            .fetch_one(pool)
            .await?;
    Ok((rows, total))
}

/// Claim the most urgent runnable job (queued and due, or running with an
/// expired lease and attempts left) for `worker`, leasing it for `lease_us`.
pub async fn claim(pool: &SqlitePool, worker: &str, lease_us: i64) -> Result<Option<Job>> {
    let now = now_us();
    Ok(sqlx::query_as(sqlx::AssertSqlSafe(format!(
        "UPDATE jobs SET status = 'running', lease_owner = ?1, lease_expires_us = ?2 + ?3, heartbeat_us = ?2, \
                attempts = attempts + 1, started_us = COALESCE(started_us, ?2), message = 'claimed by ' || ?1 \
         WHERE id = (SELECT id FROM jobs \
                     WHERE (status = 'queued' AND run_after_us <= ?2) \
                        OR (status = 'running' AND lease_expires_us < ?2 AND attempts < max_attempts) \
                     ORDER BY priority DESC, id LIMIT 1) \
         RETURNING {JOB_COLS}"
    )))
    .bind(worker)
    .bind(now)
    .bind(lease_us)
    .fetch_optional(pool)
    .await?)
}

/// Renew the lease; `false` when the job is no longer this worker's (lease
/// lost) or a cancel was requested.
pub async fn heartbeat(
    pool: &SqlitePool,
    id: i64,
    worker: &str,
    lease_us: i64,
    progress: Option<(f64, &str)>,
) -> Result<bool> {
    let now = now_us();
    let (p, msg) = progress
        .map(|(p, m)| (Some(p.clamp(0.0, 1.0)), Some(m)))
        .unwrap_or((None, None));
    let n = sqlx::query(
        "UPDATE jobs SET lease_expires_us = ?1 + ?2, heartbeat_us = ?1, progress = COALESCE(?3, progress), \
                message = COALESCE(?4, message) \
         WHERE id = ?5 AND status = 'running' AND lease_owner = ?6 AND cancel_requested = 0",
    )
    .bind(now)
    .bind(lease_us)
    .bind(p)
    .bind(msg)
    .bind(id)
    .bind(worker)
    .execute(pool)
    .await?
    .rows_affected();
    Ok(n == 1)
}

/// Record success, inside the transaction that wrote the job's output.
/// Returns `false` (and the caller must roll back) when the lease was lost.
pub async fn succeed(
    conn: &mut SqliteConnection,
    id: i64,
    worker: &str,
    result: &serde_json::Value,
) -> Result<bool> {
    let n = sqlx::query(
        "UPDATE jobs SET status = 'succeeded', progress = 1, message = 'done', result_json = ?1, finished_us = ?2, \
                lease_owner = NULL, lease_expires_us = NULL \
         WHERE id = ?3 AND status = 'running' AND lease_owner = ?4",
    )
    .bind(result.to_string())
    .bind(now_us())
    .bind(id)
    .bind(worker)
    .execute(&mut *conn)
    .await?
    .rows_affected();
    Ok(n == 1)
}

/// Record a failure: retried later with exponential backoff while attempts
/// remain and `retryable`, else failed for good.
pub async fn fail(
    pool: &SqlitePool,
    id: i64,
    worker: &str,
    error: &str,
    retryable: bool,
) -> Result<()> {
    let now = now_us();
    sqlx::query(
        "UPDATE jobs SET \
            status = CASE WHEN ?1 AND attempts < max_attempts THEN 'queued' ELSE 'failed' END, \
            run_after_us = ?2 + (1000000 << MIN(attempts, 10)), \
            finished_us = CASE WHEN ?1 AND attempts < max_attempts THEN NULL ELSE ?2 END, \
            error = ?3, message = 'failed: ' || ?3, lease_owner = NULL, lease_expires_us = NULL \
         WHERE id = ?4 AND status = 'running' AND lease_owner = ?5",
    )
    .bind(retryable)
    .bind(now)
    .bind(error)
    .bind(id)
    .bind(worker)
    .execute(pool)
    .await?;
    Ok(())
}

/// Mark a job cancelled by its worker after it saw the cancel request.
pub async fn mark_cancelled(pool: &SqlitePool, id: i64) -> Result<()> {
    sqlx::query(
        "UPDATE jobs SET status = 'cancelled', finished_us = ?1, message = 'cancelled', lease_owner = NULL, \
         lease_expires_us = NULL WHERE id = ?2 AND status IN ('queued', 'running')",
    )
    .bind(now_us())
    .bind(id)
    .execute(pool)
    .await?;
    Ok(())
}

/// Ask for cancellation: a queued job is cancelled at once, a running one
/// at its next progress step.
pub async fn request_cancel(pool: &SqlitePool, id: i64) -> Result<Job> {
    sqlx::query(
        "UPDATE jobs SET cancel_requested = 1 WHERE id = ? AND status IN ('queued', 'running')",
    )
    .bind(id)
    .execute(pool)
    .await?;
    sqlx::query("UPDATE jobs SET status = 'cancelled', finished_us = ?1, message = 'cancelled' WHERE id = ?2 AND status = 'queued'")
        .bind(now_us())
        .bind(id)
        .execute(pool)
        .await?;
    get_job(pool, id).await
}
