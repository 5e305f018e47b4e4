//! The review queue of a label version (tables `review_queues` and
//! `review_queue_items`, written by the `review-queue` job): its items in
//! rank order (highest score first), replaced whole on each computation.

use crate::DbConn;
use radlab_core::labels::LabelBox;
use radlab_core::queue::{QueueItem, QueueKind};
use sqlx::FromRow;

use crate::{Error, Result};

fn corrupt(column: &'static str, message: String) -> Error {
    Error::Corrupt {
        table: "review_queue_items",
        column,
        message,
    }
}

/// When and from what a version's queue was computed.
#[derive(Debug, Clone, PartialEq, FromRow)]
pub struct QueueInfo {
    pub label_version_id: i64,
    pub job_id: Option<i64>,
    pub computed_us: i64,
    pub scans: i64,
    pub items: i64,
}

/// Replace the queue of `version` by `items` (ranked by the caller), in the
/// caller's transaction.
pub async fn replace_queue(
    conn: &mut DbConn,
    version: i64,
    job_id: Option<i64>,
    scans: usize,
    items: &[QueueItem],
    computed_us: i64,
) -> Result<()> {
    sqlx::query("DELETE FROM review_queues WHERE label_version_id = $1")
        .bind(version)
        .execute(&mut *conn)
        .await?;
    sqlx::query(
        "INSERT INTO review_queues (label_version_id, job_id, computed_us, scans, items) VALUES ($1, $2, $3, $4, $5)",
    )
    .bind(version)
    .bind(job_id)
    .bind(computed_us)
    .bind(scans as i64)
    .bind(items.len() as i64)
    .execute(&mut *conn)
    .await?;
    for (rank, it) in items.iter().enumerate() {
        let box_json = match &it.label_box {
            Some(b) => {
                Some(serde_json::to_string(b).map_err(|e| corrupt("box_json", e.to_string()))?)
            }
            None => None,
        };
        sqlx::query(
            "INSERT INTO review_queue_items (label_version_id, rank, kind, timestamp_us, x, y, score, reason, box_id, box_json) \
             VALUES ($1, $2, $3, $4, $5, $6, $7, $8, $9, $10)",
        )
        .bind(version)
        .bind(rank as i64)
        .bind(it.kind.as_str())
        .bind(it.timestamp_us)
        .bind(it.x)
        .bind(it.y)
        .bind(it.score)
        .bind(&it.reason)
        .bind(&it.box_id)
        .bind(box_json)
        .execute(&mut *conn)
        .await?;
    }
    Ok(())
}

/// The queue's header, `None` before it was computed.
pub async fn queue_info(conn: &mut DbConn, version: i64) -> Result<Option<QueueInfo>> {
    Ok(sqlx::query_as::<_, QueueInfo>(
        "SELECT label_version_id, job_id, computed_us, scans, items FROM review_queues WHERE label_version_id = $1",
    )
    .bind(version)
    .fetch_optional(&mut *conn)
    .await?)
}

#[derive(FromRow)]
struct ItemRow {
    kind: String,
    timestamp_us: i64,
    x: f64,
    y: f64,
    score: f64,
    reason: String,
    box_id: Option<String>,
    box_json: Option<String>,
}

/// A page of the queue in rank order (only `kind` when given) and the
/// number of items of that selection.
pub async fn list_queue(
    conn: &mut DbConn,
    version: i64,
    kind: Option<QueueKind>,
    offset: i64,
    limit: i64,
) -> Result<(Vec<QueueItem>, i64)> {
    let kind_s = kind.map(QueueKind::as_str);
    let total: i64 = sqlx::query_scalar(
        "SELECT COUNT(*) FROM review_queue_items WHERE label_version_id = $1 AND ($2 IS NULL OR kind = $2)",
    )
    .bind(version)
    .bind(kind_s)
    .fetch_one(&mut *conn)
    .await?;
    let rows: Vec<ItemRow> = sqlx::query_as(
        "SELECT kind, timestamp_us, x, y, score, reason, box_id, box_json FROM review_queue_items \
         WHERE label_version_id = $1 AND ($2 IS NULL OR kind = $2) ORDER BY rank LIMIT $3 OFFSET $4",
    )
    .bind(version)
    .bind(kind_s)
    .bind(limit)
    .bind(offset)
    .fetch_all(&mut *conn)
    .await?;
    let items = rows
        .into_iter()
        .map(|r| -> Result<QueueItem> {
            let kind = QueueKind::parse(&r.kind)
                .ok_or_else(|| corrupt("kind", format!("unknown kind {:?}", r.kind)))?;
            let label_box: Option<LabelBox> = match r.box_json {
                Some(j) => {
                    Some(serde_json::from_str(&j).map_err(|e| corrupt("box_json", e.to_string()))?)
                }
                None => None,
            };
            Ok(QueueItem {
                kind,
                timestamp_us: r.timestamp_us,
                x: r.x,
                y: r.y,
                score: r.score,
                reason: r.reason,
                box_id: r.box_id,
                label_box,
            })
        })
        .collect::<Result<Vec<_>>>()?;
    Ok((items, total))
}
