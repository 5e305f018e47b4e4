//! Datasets: named, immutable snapshots of (sequence, label version) pairs
//! with a split by sequence, their samples (one per label scan) and their
//! materialised exports. Functions that write take a connection, so a
//! caller composes them in one transaction.

use crate::{DbConn, DbPool};
use serde::{Deserialize, Serialize};
use sqlx::FromRow;

use crate::{Error, Result};

/// The split a sequence belongs to.
#[derive(
    Debug,
    Clone,
    Copy,
    PartialEq,
    Eq,
    Hash,
    PartialOrd,
    Ord,
    Serialize,
    Deserialize,
    utoipa::ToSchema,
)]
#[serde(rename_all = "lowercase")]
pub enum Split {
    Train,
    Val,
    Test,
}

impl Split {
    pub const ALL: [Split; 3] = [Split::Train, Split::Val, Split::Test];

    pub fn as_str(self) -> &'static str {
        match self {
            Split::Train => "train",
            Split::Val => "val",
            Split::Test => "test",
        }
    }

    pub fn parse(s: &str) -> Option<Split> {
        Split::ALL.into_iter().find(|x| x.as_str() == s)
    }
}

/// Where a dataset's build stands.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum DatasetStatus {
    Building,
    Ready,
    Failed,
}

impl DatasetStatus {
    pub fn as_str(self) -> &'static str {
        match self {
            DatasetStatus::Building => "building",
            DatasetStatus::Ready => "ready",
            DatasetStatus::Failed => "failed",
        }
    }

    fn parse(s: &str) -> Result<DatasetStatus> {
        match s {
            "building" => Ok(DatasetStatus::Building),
            "ready" => Ok(DatasetStatus::Ready),
            "failed" => Ok(DatasetStatus::Failed),
            _ => Err(Error::Corrupt {
                table: "datasets",
                column: "status",
                message: format!("unknown status {s:?}"),
            }),
        }
    }
}

/// A stored dataset.
#[derive(Debug, Clone, PartialEq)]
pub struct Dataset {
    pub id: i64,
    pub name: String,
    pub status: DatasetStatus,
    pub job_id: Option<i64>,
    pub options_json: String,
    pub manifest_json: Option<String>,
    pub manifest_blake3: Option<String>,
    pub error: Option<String>,
    pub created_by: Option<i64>,
    pub created_us: i64,
    pub finished_us: Option<i64>,
}

#[derive(FromRow)]
struct DatasetDbRow {
    id: i64,
    name: String,
    status: String,
    job_id: Option<i64>,
    options_json: String,
    manifest_json: Option<String>,
    manifest_blake3: Option<String>,
    error: Option<String>,
    created_by: Option<i64>,
    created_us: i64,
    finished_us: Option<i64>,
}

impl DatasetDbRow {
    fn into_dataset(self) -> Result<Dataset> {
        Ok(Dataset {
            id: self.id,
            name: self.name,
            status: DatasetStatus::parse(&self.status)?,
            job_id: self.job_id,
            options_json: self.options_json,
            manifest_json: self.manifest_json,
            manifest_blake3: self.manifest_blake3,
            error: self.error,
            created_by: self.created_by,
            created_us: self.created_us,
            finished_us: self.finished_us,
        })
    }
}

const DATASET_COLS: &str = "SELECT id, name, status, job_id, options_json, manifest_json, manifest_blake3, \
     error, created_by, created_us, finished_us FROM datasets";

/// One (sequence, label version) pair of a dataset.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct DatasetItem {
    pub sequence_id: i64,
    pub label_version_id: i64,
    pub split: Split,
}

/// Insert a dataset (status `building`) with its items; the name must be
/// new (409-worthy [`Error::Conflict`] otherwise).
pub async fn insert_dataset(
    conn: &mut DbConn,
    name: &str,
    options_json: &str,
    created_by: Option<i64>,
    items: &[DatasetItem],
    now_us: i64,
) -> Result<i64> {
    let taken: Option<i64> = sqlx::query_scalar("SELECT id FROM datasets WHERE name = $1")
        .bind(name)
        .fetch_optional(&mut *conn)
        .await?;
    if let Some(id) = taken {
        return Err(Error::Conflict(format!(
            "a dataset named {name:?} exists already (id {id}); datasets are immutable: choose a new name"
        )));
    }
    let id: i64 = sqlx::query_scalar(
        "INSERT INTO datasets (name, status, options_json, created_by, created_us) \
         VALUES ($1, 'building', $2, $3, $4) RETURNING id",
    )
    .bind(name)
    .bind(options_json)
    .bind(created_by)
    .bind(now_us)
    .fetch_one(&mut *conn)
    .await?;
    for it in items {
        sqlx::query(
            "INSERT INTO dataset_items (dataset_id, sequence_id, label_version_id, split) VALUES ($1, $2, $3, $4)",
        )
        .bind(id)
        .bind(it.sequence_id)
        .bind(it.label_version_id)
        .bind(it.split.as_str())
        .execute(&mut *conn)
        .await?;
    }
    Ok(id)
}

pub async fn set_dataset_job(conn: &mut DbConn, id: i64, job_id: i64) -> Result<()> {
    sqlx::query("UPDATE datasets SET job_id = $1 WHERE id = $2")
        .bind(job_id)
        .bind(id)
        .execute(&mut *conn)
        .await?;
    Ok(())
}

pub async fn get_dataset(pool: &DbPool, id: i64) -> Result<Dataset> {
    let row: Option<DatasetDbRow> =
        sqlx::query_as(sqlx::AssertSqlSafe(format!("{DATASET_COLS} WHERE id = $1")))
            .bind(id)
            .fetch_optional(pool)
            .await?;
    row.ok_or_else(|| Error::NotFound {
        what: "dataset",
        id: id.to_string(),
    })?
    .into_dataset()
}

/// A page of datasets, newest first, and the total.
pub async fn list_datasets(pool: &DbPool, offset: i64, limit: i64) -> Result<(Vec<Dataset>, i64)> {
    let rows: Vec<DatasetDbRow> = sqlx::query_as(sqlx::AssertSqlSafe(format!(
        "{DATASET_COLS} ORDER BY id DESC LIMIT $1 OFFSET $2"
    )))
    .bind(limit)
    .bind(offset)
    .fetch_all(pool)
    .await?;
    let total: i64 = sqlx::query_scalar("SELECT COUNT(*) FROM datasets")
        .fetch_one(pool)
        .await?;
    Ok((
        rows.into_iter()
            .map(DatasetDbRow::into_dataset)
            .collect::<Result<_>>()?,
        total,
    ))
}

/// The items of a dataset, by sequence id.
pub async fn dataset_items(pool: &DbPool, id: i64) -> Result<Vec<DatasetItem>> {
    let rows: Vec<(i64, i64, String)> = sqlx::query_as(
        "SELECT sequence_id, label_version_id, split FROM dataset_items WHERE dataset_id = $1 ORDER BY sequence_id",
    )
    .bind(id)
    .fetch_all(pool)
    .await?;
    rows.into_iter()
        .map(|(s, v, split)| {
            Ok(DatasetItem {
                sequence_id: s,
                label_version_id: v,
                split: Split::parse(&split).ok_or_else(|| Error::Corrupt {
                    table: "dataset_items",
                    column: "split",
                    message: format!("unknown split {split:?}"),
                })?,
            })
        })
        .collect()
}

/// One sample: a label scan of a dataset item.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, FromRow, utoipa::ToSchema)]
pub struct Sample {
    pub ordinal: i64,
    pub split: String,
    pub sequence_id: i64,
    pub label_version_id: i64,
    pub frame_timestamp_us: i64,
    pub frame_index: i64,
    pub radar_scan_id: Option<i64>,
    pub num_boxes: i64,
    pub ego_speed_mps: Option<f64>,
    pub speed_bin: Option<String>,
    pub route: Option<String>,
    pub weather: Option<String>,
}

/// Remove a dataset's samples (a build that starts again).
pub async fn clear_samples(conn: &mut DbConn, id: i64) -> Result<()> {
    sqlx::query("DELETE FROM dataset_samples WHERE dataset_id = $1")
        .bind(id)
        .execute(&mut *conn)
        .await?;
    Ok(())
}

pub async fn insert_samples(conn: &mut DbConn, id: i64, samples: &[Sample]) -> Result<()> {
    for s in samples {
        sqlx::query(
            "INSERT INTO dataset_samples (dataset_id, ordinal, split, sequence_id, label_version_id, \
             frame_timestamp_us, frame_index, radar_scan_id, num_boxes, ego_speed_mps, speed_bin, route, weather) \
             VALUES ($1, $2, $3, $4, $5, $6, $7, $8, $9, $10, $11, $12, $13)",
        )
        .bind(id)
        .bind(s.ordinal)
        .bind(&s.split)
        .bind(s.sequence_id)
        .bind(s.label_version_id)
        .bind(s.frame_timestamp_us)
        .bind(s.frame_index)
        .bind(s.radar_scan_id)
        .bind(s.num_boxes)
        .bind(s.ego_speed_mps)
        .bind(&s.speed_bin)
        .bind(&s.route)
        .bind(&s.weather)
        .execute(&mut *conn)
        .await?;
    }
    Ok(())
}

/// Which samples to list.
#[derive(Debug, Clone, Default)]
pub struct SampleFilter {
    pub split: Option<Split>,
    pub route: Option<String>,
    pub speed_bin: Option<String>,
    pub weather: Option<String>,
    pub sequence_id: Option<i64>,
}

/// A page of a dataset's samples in ordinal order, and the total matching.
pub async fn list_samples(
    pool: &DbPool,
    id: i64,
    f: &SampleFilter,
    offset: i64,
    limit: i64,
) -> Result<(Vec<Sample>, i64)> {
    const WHERE: &str = "WHERE dataset_id = $1 AND ($2 IS NULL OR split = $2) AND ($3 IS NULL OR route = $3) \
         AND ($4 IS NULL OR speed_bin = $4) AND ($5 IS NULL OR weather = $5) AND ($6 IS NULL OR sequence_id = $6)";
    let split = f.split.map(|s| s.as_str());
    let rows: Vec<Sample> = sqlx::query_as(sqlx::AssertSqlSafe(format!(
        "SELECT ordinal, split, sequence_id, label_version_id, frame_timestamp_us, frame_index, radar_scan_id, \
         num_boxes, ego_speed_mps, speed_bin, route, weather FROM dataset_samples {WHERE} \
         ORDER BY ordinal LIMIT $7 OFFSET $8"
    )))
    .bind(id)
    .bind(split)
    .bind(&f.route)
    .bind(&f.speed_bin)
    .bind(&f.weather)
    .bind(f.sequence_id)
    .bind(limit)
    .bind(offset)
    .fetch_all(pool)
    .await?;
    let total: i64 = sqlx::query_scalar(sqlx::AssertSqlSafe(format!(
        "SELECT COUNT(*) FROM dataset_samples {WHERE}"
    )))
    .bind(id)
    .bind(split)
    .bind(&f.route)
    .bind(&f.speed_bin)
    .bind(&f.weather)
    .bind(f.sequence_id)
    .fetch_one(pool)
    .await?;
    Ok((rows, total))
}

/// The samples with ordinals in `from..to`, in order (a primary-key range).
pub async fn samples_in_range(pool: &DbPool, id: i64, from: i64, to: i64) -> Result<Vec<Sample>> {
    Ok(sqlx::query_as(
        "SELECT ordinal, split, sequence_id, label_version_id, frame_timestamp_us, frame_index, radar_scan_id, \
         num_boxes, ego_speed_mps, speed_bin, route, weather FROM dataset_samples \
         WHERE dataset_id = $1 AND ordinal >= $2 AND ordinal < $3 ORDER BY ordinal",
    )
    .bind(id)
    .bind(from)
    .bind(to)
    .fetch_all(pool)
    .await?)
}

/// The sample counts of a dataset per split.
pub async fn sample_counts(pool: &DbPool, id: i64) -> Result<Vec<(String, i64)>> {
    Ok(sqlx::query_as(
        "SELECT split, COUNT(*) FROM dataset_samples WHERE dataset_id = $1 GROUP BY split ORDER BY split",
    )
    .bind(id)
    .fetch_all(pool)
    .await?)
}

/// Mark a dataset ready with its manifest (only while building).
pub async fn finish_dataset(
    conn: &mut DbConn,
    id: i64,
    manifest_json: &str,
    manifest_blake3: &str,
    now_us: i64,
) -> Result<()> {
    let n = sqlx::query(
        "UPDATE datasets SET status = 'ready', manifest_json = $1, manifest_blake3 = $2, error = NULL, finished_us = $3 \
         WHERE id = $4 AND status = 'building'",
    )
    .bind(manifest_json)
    .bind(manifest_blake3)
    .bind(now_us)
    .bind(id)
    .execute(&mut *conn)
    .await?
    .rows_affected();
    if n == 0 {
        return Err(Error::Conflict(format!("dataset {id} is not building")));
    }
    Ok(())
}

/// Mark a dataset failed (its samples are removed).
pub async fn fail_dataset(conn: &mut DbConn, id: i64, error: &str, now_us: i64) -> Result<()> {
    clear_samples(conn, id).await?;
    sqlx::query(
        "UPDATE datasets SET status = 'failed', error = $1, finished_us = $2 WHERE id = $3 AND status = 'building'",
    )
    .bind(error)
    .bind(now_us)
    .bind(id)
    .execute(&mut *conn)
    .await?;
    Ok(())
}

/// A materialised export of a dataset.
#[derive(Debug, Clone, PartialEq, FromRow)]
pub struct DatasetExport {
    pub dataset_id: i64,
    pub format: String,
    pub image: String,
    pub frames: i64,
    pub rel_path: String,
    pub size_bytes: i64,
    pub blake3: String,
    pub created_us: i64,
}

pub async fn get_export(
    pool: &DbPool,
    id: i64,
    format: &str,
    image: &str,
    frames: i64,
) -> Result<Option<DatasetExport>> {
    Ok(sqlx::query_as(
        "SELECT dataset_id, format, image, frames, rel_path, size_bytes, blake3, created_us FROM dataset_exports \
         WHERE dataset_id = $1 AND format = $2 AND image = $3 AND frames = $4",
    )
    .bind(id)
    .bind(format)
    .bind(image)
    .bind(frames)
    .fetch_optional(pool)
    .await?)
}

pub async fn list_exports(pool: &DbPool, id: i64) -> Result<Vec<DatasetExport>> {
    Ok(sqlx::query_as(
        "SELECT dataset_id, format, image, frames, rel_path, size_bytes, blake3, created_us FROM dataset_exports \
         WHERE dataset_id = $1 ORDER BY format, image, frames",
    )
    .bind(id)
    .fetch_all(pool)
    .await?)
}

pub async fn insert_export(conn: &mut DbConn, e: &DatasetExport) -> Result<()> {
    sqlx::query(
        "INSERT INTO dataset_exports (dataset_id, format, image, frames, rel_path, size_bytes, blake3, created_us) \
         VALUES ($1, $2, $3, $4, $5, $6, $7, $8) ON CONFLICT (dataset_id, format, image, frames) DO UPDATE SET \
         rel_path = excluded.rel_path, size_bytes = excluded.size_bytes, blake3 = excluded.blake3, created_us = excluded.created_us",
    )
    .bind(e.dataset_id)
    .bind(&e.format)
    .bind(&e.image)
    .bind(e.frames)
    .bind(&e.rel_path)
    .bind(e.size_bytes)
    .bind(&e.blake3)
    .bind(e.created_us)
    .execute(&mut *conn)
    .await?;
    Ok(())
}
