//! Radar ego velocities estimated from Doppler, one row per radar scan
//! (table `radar_ego_velocities`, written by the `ego-doppler` job).

use crate::{DbConn, DbPool};
use serde::Serialize;
use sqlx::FromRow;

use crate::Result;

/// One scan's estimate (radar frame: x forward, y right, m/s). `vx_mps` and
/// `vy_mps` are `None` when the estimator rejected the scan.
#[derive(Debug, Clone, PartialEq, FromRow, Serialize)]
pub struct EgoVelocityRow {
    pub radar_scan_id: i64,
    pub sequence_id: i64,
    pub timestamp_us: i64,
    pub vx_mps: Option<f64>,
    pub vy_mps: Option<f64>,
    pub inliers: i64,
    pub measurements: i64,
    pub method: String,
    pub job_id: Option<i64>,
    pub created_us: i64,
}

const COLS: &str = "SELECT radar_scan_id, sequence_id, timestamp_us, vx_mps, vy_mps, inliers, measurements, \
                    method, job_id, created_us FROM radar_ego_velocities";

/// Replace every estimate of `sequence_id` by `rows` (call inside a
/// transaction: the old rows are deleted first).
pub async fn replace_ego_velocities(
    conn: &mut DbConn,
    sequence_id: i64,
    rows: &[EgoVelocityRow],
) -> Result<()> {
    sqlx::query("DELETE FROM radar_ego_velocities WHERE sequence_id = $1")
        .bind(sequence_id)
        .execute(&mut *conn)
        .await?;
    for r in rows {
        sqlx::query(
            "INSERT INTO radar_ego_velocities (radar_scan_id, sequence_id, timestamp_us, vx_mps, vy_mps, inliers, \
             measurements, method, job_id, created_us) VALUES ($1, $2, $3, $4, $5, $6, $7, $8, $9, $10)",
        )
        .bind(r.radar_scan_id)
        .bind(sequence_id)
        .bind(r.timestamp_us)
        .bind(r.vx_mps)
        .bind(r.vy_mps)
        .bind(r.inliers)
        .bind(r.measurements)
        .bind(&r.method)
        .bind(r.job_id)
        .bind(r.created_us)
        .execute(&mut *conn)
        .await?;
    }
    Ok(())
}

/// A page of a sequence's estimates by time, and the total.
pub async fn list_ego_velocities(
    pool: &DbPool,
    sequence_id: i64,
    offset: i64,
    limit: i64,
) -> Result<(Vec<EgoVelocityRow>, i64)> {
    let rows = sqlx::query_as(sqlx::AssertSqlSafe(format!(
        "{COLS} WHERE sequence_id = $1 ORDER BY timestamp_us LIMIT $2 OFFSET $3"
    )))
    .bind(sequence_id)
    .bind(limit)
    .bind(offset)
    .fetch_all(pool)
    .await?;
    let total: i64 =
        sqlx::query_scalar("SELECT COUNT(*) FROM radar_ego_velocities WHERE sequence_id = $1")
            .bind(sequence_id)
            .fetch_one(pool)
            .await?;
    Ok((rows, total))
}

/// The estimate of one radar scan, if computed.
pub async fn ego_velocity_of_scan(
    pool: &DbPool,
    radar_scan_id: i64,
) -> Result<Option<EgoVelocityRow>> {
    Ok(sqlx::query_as(sqlx::AssertSqlSafe(format!(
        "{COLS} WHERE radar_scan_id = $1"
    )))
    .bind(radar_scan_id)
    .fetch_optional(pool)
    .await?)
}
