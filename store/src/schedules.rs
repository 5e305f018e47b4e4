//! Schedules: cron expressions (and "relabel on new detections") that
//! enqueue label runs. A fire is a row of `schedule_fires` keyed by
//! (schedule, fire key): the worker that inserts it enqueues the runs in the
//! same transaction, so two workers never fire one occurrence twice.

use crate::{DbConn, DbPool};
use serde::Serialize;
use sqlx::FromRow;

use crate::{Error, Result, now_us};

/// A stored schedule.
#[derive(Debug, Clone, Serialize)]
pub struct Schedule {
    pub id: i64,
    pub cron: Option<String>,
    pub on_new_detections: bool,
    pub sequences: Vec<i64>,
    pub stages: Vec<String>,
    pub params: serde_json::Value,
    /// Fires strictly after this instant are still to come.
    pub cursor_us: i64,
    pub detections_cursor: i64,
    pub created_us: i64,
    /// How many times it fired.
    pub fires: i64,
    pub last_fire_us: Option<i64>,
}

#[derive(FromRow)]
struct Row {
    id: i64,
    cron: Option<String>,
    on_new_detections: i64,
    sequences_json: String,
    stages_json: String,
    params_json: String,
    cursor_us: i64,
    detections_cursor: i64,
    created_us: i64,
    fires: i64,
    last_fire_us: Option<i64>,
}

impl TryFrom<Row> for Schedule {
    type Error = Error;
    fn try_from(r: Row) -> Result<Schedule> {
        let corrupt = |column: &'static str, e: serde_json::Error| Error::Corrupt {
            table: "schedules",
            column,
            message: e.to_string(),
        };
        Ok(Schedule {
            id: r.id,
            cron: r.cron,
            on_new_detections: r.on_new_detections != 0,
            sequences: serde_json::from_str(&r.sequences_json)
                .map_err(|e| corrupt("sequences_json", e))?,
            stages: serde_json::from_str(&r.stages_json).map_err(|e| corrupt("stages_json", e))?,
            params: serde_json::from_str(&r.params_json).map_err(|e| corrupt("params_json", e))?,
            cursor_us: r.cursor_us,
            detections_cursor: r.detections_cursor,
            created_us: r.created_us,
            fires: r.fires,
            last_fire_us: r.last_fire_us,
        })
    }
}

const COLS: &str = "SELECT s.id, s.cron, s.on_new_detections, s.sequences_json, s.stages_json, s.params_json, \
                    s.cursor_us, s.detections_cursor, s.created_us, \
                    (SELECT COUNT(*) FROM schedule_fires f WHERE f.schedule_id = s.id) AS fires, \
                    (SELECT MAX(fire_us) FROM schedule_fires f WHERE f.schedule_id = s.id) AS last_fire_us \
                    FROM schedules s";

/// What to store (validated by the caller: cron parses, stages exist).
#[derive(Debug, Clone)]
pub struct NewSchedule {
    pub cron: Option<String>,
    pub on_new_detections: bool,
    pub sequences: Vec<i64>,
    pub stages: Vec<String>,
    pub params: serde_json::Value,
}

pub async fn create_schedule(pool: &DbPool, s: &NewSchedule) -> Result<Schedule> {
    let now = now_us();
    // New detections that arrived before the schedule existed are not its.
    let last_event: i64 = sqlx::query_scalar("SELECT COALESCE(MAX(id), 0) FROM detection_events")
        .fetch_one(pool)
        .await?;
    let id: i64 = sqlx::query_scalar(
        "INSERT INTO schedules (cron, on_new_detections, sequences_json, stages_json, params_json, cursor_us, \
         detections_cursor, created_us) VALUES ($1, $2, $3, $4, $5, $6, $7, $8) RETURNING id",
    )
    .bind(&s.cron)
    .bind(s.on_new_detections as i64)
    .bind(serde_json::to_string(&s.sequences).expect("ids serialise"))
    .bind(serde_json::to_string(&s.stages).expect("strings serialise"))
    .bind(s.params.to_string())
    .bind(now)
    .bind(last_event)
    .bind(now)
    .fetch_one(pool)
    .await?;
    get_schedule(pool, id).await
}

pub async fn get_schedule(pool: &DbPool, id: i64) -> Result<Schedule> {
    let row: Row = sqlx::query_as(sqlx::AssertSqlSafe(format!("{COLS} WHERE s.id = $1")))
        .bind(id)
        .fetch_optional(pool)
        .await?
        .ok_or(Error::NotFound {
            what: "schedule",
            id: id.to_string(),
        })?;
    row.try_into()
}

pub async fn list_schedules(pool: &DbPool) -> Result<Vec<Schedule>> {
    let rows: Vec<Row> = sqlx::query_as(sqlx::AssertSqlSafe(format!("{COLS} ORDER BY s.id")))
        .fetch_all(pool)
        .await?;
    rows.into_iter().map(Schedule::try_from).collect()
}

/// Delete a schedule (its fires go with it; the runs it enqueued stay).
pub async fn delete_schedule(pool: &DbPool, id: i64) -> Result<()> {
    let n = sqlx::query("DELETE FROM schedules WHERE id = $1")
        .bind(id)
        .execute(pool)
        .await?
        .rows_affected();
    if n == 0 {
        return Err(Error::NotFound {
            what: "schedule",
            id: id.to_string(),
        });
    }
    Ok(())
}

/// Claim one fire of a schedule on `conn` (inside the caller's transaction):
/// `true` when this call inserted it, so the caller enqueues its runs and
/// commits; `false` when another worker fired it already.
pub async fn claim_fire(
    conn: &mut DbConn,
    schedule_id: i64,
    fire_key: &str,
    fire_us: i64,
    worker: &str,
) -> Result<bool> {
    let n = sqlx::query(
        "INSERT INTO schedule_fires (schedule_id, fire_key, fire_us, worker, created_us) \
         SELECT $1, $2, $3, $4, $5 WHERE EXISTS (SELECT 1 FROM schedules WHERE id = $1) ON CONFLICT DO NOTHING",
    )
    .bind(schedule_id)
    .bind(fire_key)
    .bind(fire_us)
    .bind(worker)
    .bind(now_us())
    .execute(&mut *conn)
    .await?
    .rows_affected();
    Ok(n == 1)
}

/// Record the runs a fire enqueued and move the schedule's cursors forward.
pub async fn finish_fire(
    conn: &mut DbConn,
    schedule_id: i64,
    fire_key: &str,
    runs: &[i64],
    cursor_us: Option<i64>,
    detections_cursor: Option<i64>,
) -> Result<()> {
    sqlx::query(
        "UPDATE schedule_fires SET runs_json = $1 WHERE schedule_id = $2 AND fire_key = $3",
    )
    .bind(serde_json::to_string(runs).expect("ids serialise"))
    .bind(schedule_id)
    .bind(fire_key)
    .execute(&mut *conn)
    .await?;
    sqlx::query(
        "UPDATE schedules SET cursor_us = CASE WHEN $1 > cursor_us THEN $1 ELSE cursor_us END, \
         detections_cursor = CASE WHEN $2 > detections_cursor THEN $2 ELSE detections_cursor END WHERE id = $3",
    )
    .bind(cursor_us)
    .bind(detections_cursor)
    .bind(schedule_id)
    .execute(&mut *conn)
    .await?;
    Ok(())
}

/// A fire as stored.
#[derive(Debug, Clone, Serialize, FromRow)]
pub struct Fire {
    pub schedule_id: i64,
    pub fire_key: String,
    pub fire_us: i64,
    pub worker: String,
    pub runs_json: String,
    pub created_us: i64,
}

pub async fn list_fires(pool: &DbPool, schedule_id: i64) -> Result<Vec<Fire>> {
    Ok(sqlx::query_as(
        "SELECT schedule_id, fire_key, fire_us, worker, runs_json, created_us FROM schedule_fires \
         WHERE schedule_id = $1 ORDER BY fire_us, fire_key",
    )
    .bind(schedule_id)
    .fetch_all(pool)
    .await?)
}

/// New detection sets (events after `after_id`), oldest first:
/// `(event id, sequence id, detection set id)`.
pub async fn detection_events_after(pool: &DbPool, after_id: i64) -> Result<Vec<(i64, i64, i64)>> {
    Ok(sqlx::query_as(
        "SELECT id, sequence_id, detection_set_id FROM detection_events WHERE id > $1 ORDER BY id LIMIT 100",
    )
    .bind(after_id)
    .fetch_all(pool)
    .await?)
}

/// Move a schedule's new-detections cursor forward to `event` (never back).
pub async fn advance_detections_cursor(pool: &DbPool, id: i64, event: i64) -> Result<()> {
    sqlx::query("UPDATE schedules SET detections_cursor = CASE WHEN $1 > detections_cursor THEN $1 ELSE detections_cursor END WHERE id = $2")
        .bind(event)
        .bind(id)
        .execute(pool)
        .await?;
    Ok(())
}
