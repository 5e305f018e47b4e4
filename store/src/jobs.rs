//! The durable job queue.
//!
//! A job is claimed with one atomic `UPDATE ... WHERE id = (SELECT ... LIMIT 1)
//! RETURNING` (on Postgres the inner select gains `FOR UPDATE SKIP LOCKED`).
//! The claimer holds a lease it renews with heartbeats; a job whose lease
//! expired is claimable again, so a killed worker never loses a job. Success
//! is recorded only by the lease holder, in the same transaction as the
//! job's output, so a job's output is committed at most once.

use crate::{DbConn, DbPool};
use serde::Serialize;
use sqlx::FromRow;

use crate::{Backend, Error, Result, now_us};

/// The status of a job: the one list of statuses. The schema's CHECK on
/// `jobs.status` is tested equal to [`JobStatus::ALL`]
/// (`store/tests/schema.rs`).
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, serde::Deserialize, utoipa::ToSchema,
)]
#[serde(rename_all = "lowercase")]
pub enum JobStatus {
    Queued,
    Running,
    Succeeded,
    Failed,
    Cancelled,
}

/// Stored as its name (TEXT on both backends).
impl sqlx::Type<sqlx::Any> for JobStatus {
    fn type_info() -> sqlx::any::AnyTypeInfo {
        <&str as sqlx::Type<sqlx::Any>>::type_info()
    }
    fn compatible(ty: &sqlx::any::AnyTypeInfo) -> bool {
        <&str as sqlx::Type<sqlx::Any>>::compatible(ty)
    }
}

impl<'r> sqlx::Decode<'r, sqlx::Any> for JobStatus {
    fn decode(value: sqlx::any::AnyValueRef<'r>) -> Result<Self, sqlx::error::BoxDynError> {
        let s = <&str as sqlx::Decode<sqlx::Any>>::decode(value)?;
        JobStatus::parse(s).ok_or_else(|| format!("unknown job status {s:?}").into())
    }
}

impl JobStatus {
    pub const ALL: [JobStatus; 5] = [
        JobStatus::Queued,
        JobStatus::Running,
        JobStatus::Succeeded,
        JobStatus::Failed,
        JobStatus::Cancelled,
    ];

    pub fn as_str(self) -> &'static str {
        match self {
            JobStatus::Queued => "queued",
            JobStatus::Running => "running",
            JobStatus::Succeeded => "succeeded",
            JobStatus::Failed => "failed",
            JobStatus::Cancelled => "cancelled",
        }
    }

    pub fn parse(s: &str) -> Option<JobStatus> {
        JobStatus::ALL.into_iter().find(|k| k.as_str() == s)
    }

    /// The statuses, comma separated (for error messages).
    pub fn names() -> String {
        JobStatus::ALL.map(JobStatus::as_str).join(", ")
    }

    /// Succeeded, failed or cancelled: the job will not run again.
    pub fn is_final(self) -> bool {
        matches!(
            self,
            JobStatus::Succeeded | JobStatus::Failed | JobStatus::Cancelled
        )
    }
}

impl std::fmt::Display for JobStatus {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// A job as the API shows it.
#[derive(Debug, Clone, Serialize, FromRow)]
pub struct Job {
    pub id: i64,
    pub kind: String,
    pub sequence_id: Option<i64>,
    #[sqlx(rename = "params_json")]
    #[serde(serialize_with = "as_json")]
    pub params: String,
    pub status: JobStatus,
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
    /// The label run this job belongs to, if any.
    pub run_id: Option<i64>,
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
                        result_json, error, idempotency_key, lease_owner, run_id, created_us, started_us, finished_us";

/// What to enqueue.
#[derive(Debug, Clone, Default)]
pub struct NewJob {
    pub kind: String,
    pub sequence_id: Option<i64>,
    pub params: serde_json::Value,
    pub priority: i64,
    pub max_attempts: i64,
    pub idempotency_key: Option<String>,
    /// Jobs that must succeed before this one starts.
    pub depends_on: Vec<i64>,
    pub run_id: Option<i64>,
}

impl NewJob {
    /// A job of `kind` with `params`, priority 0 and 3 attempts.
    pub fn new(kind: impl Into<String>, params: serde_json::Value) -> Self {
        NewJob {
            kind: kind.into(),
            params,
            max_attempts: 3,
            ..NewJob::default()
        }
    }
}

/// Enqueue a job; with an idempotency key already used, the first job is
/// returned instead (`false` = not newly created).
pub async fn enqueue(pool: &DbPool, job: &NewJob) -> Result<(Job, bool)> {
    if let Some(key) = &job.idempotency_key
        && let Some(existing) = find_by_idempotency_key(pool, key).await?
    {
        return Ok((existing, false));
    }
    let mut tx = pool.begin().await?;
    let res = enqueue_in(&mut tx, job).await;
    match res {
        Ok(j) => {
            tx.commit().await?;
            Ok((j, true))
        }
        // Two requests raced on one key: the loser returns the winner's job.
        Err(Error::Db(sqlx::Error::Database(d)))
            if d.is_unique_violation() && job.idempotency_key.is_some() =>
        {
            drop(tx);
            let key = job.idempotency_key.as_deref().unwrap_or_default();
            let existing = find_by_idempotency_key(pool, key)
                .await?
                .ok_or_else(|| Error::Conflict(d.to_string()))?;
            Ok((existing, false))
        }
        Err(e) => Err(e),
    }
}

/// Insert a job and its dependencies on `conn` (inside the caller's
/// transaction). A dependency that does not exist is a conflict; one that
/// already failed or was cancelled fails the new job at once.
pub async fn enqueue_in(conn: &mut DbConn, job: &NewJob) -> Result<Job> {
    let now = now_us();
    let inserted: Job = sqlx::query_as(sqlx::AssertSqlSafe(format!(
        "INSERT INTO jobs (kind, sequence_id, params_json, status, priority, max_attempts, run_after_us, \
         idempotency_key, run_id, created_us) VALUES ($1, $2, $3, 'queued', $4, $5, $6, $7, $8, $9) RETURNING {JOB_COLS}"
    )))
    .bind(&job.kind)
    .bind(job.sequence_id)
    .bind(job.params.to_string())
    .bind(job.priority)
    .bind(job.max_attempts.max(1))
    .bind(now)
    .bind(&job.idempotency_key)
    .bind(job.run_id)
    .bind(now)
    .fetch_one(&mut *conn)
    .await?;
    for dep in &job.depends_on {
        let status: Option<(String, Option<String>)> =
            sqlx::query_as("SELECT status, error FROM jobs WHERE id = $1")
                .bind(dep)
                .fetch_optional(&mut *conn)
                .await?;
        let Some((status, error)) = status else {
            return Err(Error::Conflict(format!(
                "depends_on: job {dep} does not exist"
            )));
        };
        sqlx::query("INSERT INTO job_dependencies (job_id, depends_on) VALUES ($1, $2) ON CONFLICT DO NOTHING")
            .bind(inserted.id)
            .bind(dep)
            .execute(&mut *conn)
            .await?;
        if status == "failed" || status == "cancelled" {
            let reason = dependency_reason(*dep, &status, error.as_deref());
            sqlx::query(
                "UPDATE jobs SET status = 'failed', error = $1, message = 'failed: ' || $1, finished_us = $2 \
                 WHERE id = $3 AND status = 'queued'",
            )
            .bind(&reason)
            .bind(now)
            .bind(inserted.id)
            .execute(&mut *conn)
            .await?;
        }
    }
    if job.depends_on.is_empty() {
        Ok(inserted)
    } else {
        get_job_in(conn, inserted.id).await
    }
}

fn dependency_reason(dep: i64, status: &str, error: Option<&str>) -> String {
    match error {
        Some(e) => format!("dependency job {dep} {status}: {e}"),
        None => format!("dependency job {dep} {status}"),
    }
}

/// Fail every queued job that (transitively) depends on `id`, naming `id`
/// and its reason.
pub async fn fail_dependants(
    conn: &mut DbConn,
    id: i64,
    status: &str,
    error: Option<&str>,
) -> Result<u64> {
    let reason = dependency_reason(id, status, error);
    Ok(sqlx::query(
        "WITH RECURSIVE dependants(id) AS ( \
             SELECT job_id FROM job_dependencies WHERE depends_on = $1 \
             UNION SELECT d.job_id FROM job_dependencies d JOIN dependants x ON d.depends_on = x.id) \
         UPDATE jobs SET status = 'failed', error = $2, message = 'failed: ' || $2, finished_us = $3 \
         WHERE id IN (SELECT id FROM dependants) AND status = 'queued'",
    )
    .bind(id)
    .bind(reason)
    .bind(now_us())
    .execute(&mut *conn)
    .await?
    .rows_affected())
}

/// The ids of the jobs `id` depends on.
pub async fn dependencies(pool: &DbPool, id: i64) -> Result<Vec<i64>> {
    Ok(sqlx::query_scalar(
        "SELECT depends_on FROM job_dependencies WHERE job_id = $1 ORDER BY depends_on",
    )
    .bind(id)
    .fetch_all(pool)
    .await?)
}

async fn get_job_in(conn: &mut DbConn, id: i64) -> Result<Job> {
    sqlx::query_as(sqlx::AssertSqlSafe(format!(
        "SELECT {JOB_COLS} FROM jobs WHERE id = $1"
    )))
    .bind(id)
    .fetch_optional(&mut *conn)
    .await?
    .ok_or(Error::NotFound {
        what: "job",
        id: id.to_string(),
    })
}

pub async fn find_by_idempotency_key(pool: &DbPool, key: &str) -> Result<Option<Job>> {
    Ok(sqlx::query_as(sqlx::AssertSqlSafe(format!(
        "SELECT {JOB_COLS} FROM jobs WHERE idempotency_key = $1"
    )))
    .bind(key)
    .fetch_optional(pool)
    .await?)
}

pub async fn get_job(pool: &DbPool, id: i64) -> Result<Job> {
    sqlx::query_as(sqlx::AssertSqlSafe(format!(
        "SELECT {JOB_COLS} FROM jobs WHERE id = $1"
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
    pool: &DbPool,
    status: Option<JobStatus>,
    offset: i64,
    limit: i64,
) -> Result<(Vec<Job>, i64)> {
    let status = status.map(JobStatus::as_str);
    let rows = sqlx::query_as(sqlx::AssertSqlSafe(format!(
        "SELECT {JOB_COLS} FROM jobs WHERE ($1 IS NULL OR status = $1) ORDER BY id DESC LIMIT $2 OFFSET $3"
    )))
    .bind(status)
    .bind(limit)
    .bind(offset)
    .fetch_all(pool)
    .await?;
    let total: i64 =
        sqlx::query_scalar("SELECT COUNT(*) FROM jobs WHERE ($1 IS NULL OR status = $1)")
            .bind(status)
            .fetch_one(pool)
            .await?;
    Ok((rows, total))
}

/// Claim the most urgent runnable job (queued, due and with every
/// dependency succeeded; or running with an expired lease and attempts
/// left) for `worker`, leasing it for `lease_us`. `kinds` limits the claim
/// to jobs of those kinds (a worker takes only what it can run); empty
/// claims any kind. One statement: SQLite serialises writers, so the inner
/// select and the update cannot interleave with another claim; on Postgres
/// the inner select locks the row it picks and skips rows locked by other
/// claims (`FOR UPDATE SKIP LOCKED`), so concurrent workers never take one
/// job twice and never wait on each other.
pub async fn claim(
    pool: &DbPool,
    worker: &str,
    lease_us: i64,
    kinds: &[&str],
) -> Result<Option<Job>> {
    let now = now_us();
    let kind_filter = if kinds.is_empty() {
        String::new()
    } else {
        let list: Vec<String> = (0..kinds.len()).map(|i| format!("${}", i + 4)).collect();
        format!("AND j.kind IN ({}) ", list.join(", "))
    };
    let lock = match Backend::of_pool(pool) {
        Backend::Sqlite => "",
        Backend::Postgres => " FOR UPDATE OF j SKIP LOCKED",
    };
    let mut q = sqlx::query_as(sqlx::AssertSqlSafe(format!(
        "UPDATE jobs SET status = 'running', lease_owner = $1, lease_expires_us = $2 + $3, heartbeat_us = $2, \
                attempts = attempts + 1, started_us = COALESCE(started_us, $2), message = 'claimed by ' || $1 \
         WHERE id = (SELECT j.id FROM jobs j \
                     WHERE ((j.status = 'queued' AND j.run_after_us <= $2) \
                            OR (j.status = 'running' AND j.lease_expires_us < $2 AND j.attempts < j.max_attempts)) \
                       {kind_filter}\
                       AND NOT EXISTS (SELECT 1 FROM job_dependencies d JOIN jobs p ON p.id = d.depends_on \
                                       WHERE d.job_id = j.id AND p.status <> 'succeeded') \
                     ORDER BY j.priority DESC, j.id LIMIT 1{lock}) \
         RETURNING {JOB_COLS}"
    )))
    .bind(worker)
    .bind(now)
    .bind(lease_us);
    for k in kinds {
        q = q.bind(*k);
    }
    Ok(q.fetch_optional(pool).await?)
}

/// Renew the lease; `false` when the job is no longer this worker's (lease
/// lost) or a cancel was requested.
pub async fn heartbeat(
    pool: &DbPool,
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
        "UPDATE jobs SET lease_expires_us = $1 + $2, heartbeat_us = $1, progress = COALESCE($3, progress), \
                message = COALESCE($4, message) \
         WHERE id = $5 AND status = 'running' AND lease_owner = $6 AND cancel_requested = 0",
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
    conn: &mut DbConn,
    id: i64,
    worker: &str,
    result: &serde_json::Value,
) -> Result<bool> {
    let n = sqlx::query(
        "UPDATE jobs SET status = 'succeeded', progress = 1, message = 'done', result_json = $1, finished_us = $2, \
                lease_owner = NULL, lease_expires_us = NULL \
         WHERE id = $3 AND status = 'running' AND lease_owner = $4",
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

/// Record a failure: retried later with exponential backoff (1 s << attempts)
/// while attempts remain and `retryable`, else failed for good, failing its
/// dependants with the reason in the same transaction.
pub async fn fail(
    pool: &DbPool,
    id: i64,
    worker: &str,
    error: &str,
    retryable: bool,
) -> Result<()> {
    let now = now_us();
    let mut tx = pool.begin().await?;
    let status: Option<String> = sqlx::query_scalar(
        "UPDATE jobs SET \
            status = CASE WHEN $1 AND attempts < max_attempts THEN 'queued' ELSE 'failed' END, \
            run_after_us = $2 + (1000000 << CAST(CASE WHEN attempts < 10 THEN attempts ELSE 10 END AS INTEGER)), \
            finished_us = CASE WHEN $1 AND attempts < max_attempts THEN NULL ELSE $2 END, \
            error = $3, message = 'failed: ' || $3, lease_owner = NULL, lease_expires_us = NULL \
         WHERE id = $4 AND status = 'running' AND lease_owner = $5 RETURNING status",
    )
    .bind(retryable)
    .bind(now)
    .bind(error)
    .bind(id)
    .bind(worker)
    .fetch_optional(&mut *tx)
    .await?;
    if status.as_deref() == Some("failed") {
        fail_dependants(&mut tx, id, "failed", Some(error)).await?;
    }
    tx.commit().await?;
    Ok(())
}

/// Fail the running jobs whose lease expired with no attempts left (their
/// workers died on every attempt), and their dependants. Returns how many.
pub async fn reap_expired(pool: &DbPool) -> Result<u64> {
    let now = now_us();
    let mut tx = pool.begin().await?;
    let ids: Vec<(i64, i64)> = sqlx::query_as(
        "UPDATE jobs SET status = 'failed', finished_us = $1, lease_owner = NULL, lease_expires_us = NULL, \
                error = 'lease expired on every one of ' || attempts || ' attempts (worker died?)', \
                message = 'failed: lease expired on every attempt' \
         WHERE status = 'running' AND lease_expires_us < $1 AND attempts >= max_attempts RETURNING id, attempts",
    )
    .bind(now)
    .fetch_all(&mut *tx)
    .await?;
    for (id, attempts) in &ids {
        let e = format!("lease expired on every one of {attempts} attempts (worker died?)");
        fail_dependants(&mut tx, *id, "failed", Some(&e)).await?;
    }
    tx.commit().await?;
    Ok(ids.len() as u64)
}

/// Give a running job back to the queue without counting the attempt (the
/// worker is shutting down before it finished).
pub async fn release(pool: &DbPool, id: i64, worker: &str) -> Result<bool> {
    let n = sqlx::query(
        "UPDATE jobs SET status = 'queued', attempts = CASE WHEN attempts > 0 THEN attempts - 1 ELSE 0 END, lease_owner = NULL, \
                lease_expires_us = NULL, run_after_us = $1, message = 'released by ' || $3 || ' (shutdown)' \
         WHERE id = $2 AND status = 'running' AND lease_owner = $3",
    )
    .bind(now_us())
    .bind(id)
    .bind(worker)
    .execute(pool)
    .await?
    .rows_affected();
    Ok(n == 1)
}

/// What a running job learns at a progress step.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StepState {
    /// Go on.
    Continue,
    /// A cancel was requested: stop and record nothing.
    Cancel,
    /// Another worker holds the job now (this one's lease expired).
    LeaseLost,
}

/// One cheap read: should the job held by `worker` go on?
pub async fn step_state(pool: &DbPool, id: i64, worker: &str) -> Result<StepState> {
    let row: Option<(String, Option<String>, i64)> =
        sqlx::query_as("SELECT status, lease_owner, cancel_requested FROM jobs WHERE id = $1")
            .bind(id)
            .fetch_optional(pool)
            .await?;
    Ok(match row {
        Some((status, Some(owner), 0)) if status == "running" && owner == worker => {
            StepState::Continue
        }
        Some((_, _, c)) if c != 0 => StepState::Cancel,
        _ => StepState::LeaseLost,
    })
}

/// Mark a job cancelled by its worker after it saw the cancel request, and
/// fail its dependants.
pub async fn mark_cancelled(pool: &DbPool, id: i64, message: &str) -> Result<()> {
    let mut tx = pool.begin().await?;
    let n = sqlx::query(
        "UPDATE jobs SET status = 'cancelled', finished_us = $1, message = $3, lease_owner = NULL, \
         lease_expires_us = NULL WHERE id = $2 AND status IN ('queued', 'running')",
    )
    .bind(now_us())
    .bind(id)
    .bind(message)
    .execute(&mut *tx)
    .await?
    .rows_affected();
    if n == 1 {
        fail_dependants(&mut tx, id, "cancelled", None).await?;
    }
    tx.commit().await?;
    Ok(())
}

/// Ask for cancellation: a queued job is cancelled at once, a running one
/// at its next progress step. Dependants of a cancelled job fail.
pub async fn request_cancel(pool: &DbPool, id: i64) -> Result<Job> {
    let mut tx = pool.begin().await?;
    let now = now_us();
    sqlx::query(
        "UPDATE jobs SET cancel_requested = 1, cancel_requested_us = COALESCE(cancel_requested_us, $2) \
         WHERE id = $1 AND status IN ('queued', 'running')",
    )
    .bind(id)
    .bind(now)
    .execute(&mut *tx)
    .await?;
    let n = sqlx::query("UPDATE jobs SET status = 'cancelled', finished_us = $1, message = 'cancelled' WHERE id = $2 AND status = 'queued'")
        .bind(now)
        .bind(id)
        .execute(&mut *tx)
        .await?
        .rows_affected();
    if n == 1 {
        fail_dependants(&mut tx, id, "cancelled", None).await?;
    }
    let job = get_job_in(&mut tx, id).await?;
    tx.commit().await?;
    Ok(job)
}

/// Write the job's heartbeat time: the first statement of the transaction
/// that records a job's success, so that transaction takes SQLite's write
/// lock at once and cannot fail later on a stale read snapshot
/// (SQLITE_BUSY).
pub async fn touch_heartbeat(conn: &mut DbConn, id: i64) -> Result<()> {
    sqlx::query("UPDATE jobs SET heartbeat_us = $1 WHERE id = $2")
        .bind(now_us())
        .bind(id)
        .execute(&mut *conn)
        .await?;
    Ok(())
}
