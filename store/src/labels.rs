//! Immutable label versions and their boxes.
//!
//! A version and all its boxes are written in the caller's transaction;
//! nothing here updates or deletes the boxes of an existing version.

use std::collections::{BTreeMap, BTreeSet};

use radlab_core::labels::{
    DopplerEstimate, EgoVelocity, LabelBox, LabelDocument, LabelFrame, LabelScan,
};
use serde::Serialize;
use sqlx::{FromRow, SqliteConnection, SqlitePool};

use crate::{CODE_VERSION, Error, Result};

/// The kinds of label version the schema allows.
pub const KINDS: [&str; 8] = [
    "lidar-reference",
    "lidar-fused",
    "lidar-tracks",
    "lidar-refined",
    "radar",
    "radar-tracks",
    "manual",
    "predictions",
];

/// What a new version is, where it came from and who made it.
#[derive(Debug, Clone)]
pub struct NewLabelVersion<'a> {
    pub sequence_id: i64,
    pub kind: &'a str,
    pub frame: LabelFrame,
    pub parents: &'a [i64],
    pub job_id: Option<i64>,
    pub params: serde_json::Value,
    pub creator: &'a str,
    pub created_us: i64,
}

/// A stored label version (the contract's label version shape, plus more).
#[derive(Debug, Clone, Serialize)]
pub struct LabelVersion {
    pub id: i64,
    pub kind: String,
    pub sequence_id: i64,
    pub frame: LabelFrame,
    pub parents: Vec<i64>,
    pub job_id: Option<i64>,
    pub params: serde_json::Value,
    pub code_version: String,
    pub creator: String,
    pub created_us: i64,
    pub stats: serde_json::Value,
}

#[derive(FromRow)]
struct VersionDbRow {
    id: i64,
    kind: String,
    sequence_id: i64,
    frame: String,
    parents_json: String,
    job_id: Option<i64>,
    params_json: String,
    code_version: String,
    creator: String,
    created_us: i64,
    stats_json: String,
}

impl TryFrom<VersionDbRow> for LabelVersion {
    type Error = Error;
    fn try_from(r: VersionDbRow) -> Result<Self> {
        let corrupt = |column: &'static str, e: serde_json::Error| Error::Corrupt {
            table: "label_versions",
            column,
            message: e.to_string(),
        };
        Ok(LabelVersion {
            id: r.id,
            kind: r.kind,
            sequence_id: r.sequence_id,
            frame: if r.frame == "radar" {
                LabelFrame::Radar
            } else {
                LabelFrame::Lidar
            },
            parents: serde_json::from_str(&r.parents_json)
                .map_err(|e| corrupt("parents_json", e))?,
            job_id: r.job_id,
            params: serde_json::from_str(&r.params_json).map_err(|e| corrupt("params_json", e))?,
            code_version: r.code_version,
            creator: r.creator,
            created_us: r.created_us,
            stats: serde_json::from_str(&r.stats_json).map_err(|e| corrupt("stats_json", e))?,
        })
    }
}

fn frame_str(f: LabelFrame) -> &'static str {
    match f {
        LabelFrame::Radar => "radar",
        LabelFrame::Lidar => "lidar",
    }
}

/// Summary statistics stored with a version.
pub fn summarise(scans: &[LabelScan]) -> serde_json::Value {
    let mut classes: BTreeMap<&str, u64> = BTreeMap::new();
    let mut tracks: BTreeSet<&str> = BTreeSet::new();
    let mut boxes = 0u64;
    for s in scans {
        for b in &s.boxes {
            boxes += 1;
            *classes.entry(b.class.as_str()).or_default() += 1;
            if let Some(t) = &b.track_id {
                tracks.insert(t.as_str());
            }
        }
    }
    serde_json::json!({
        "num_scans": scans.len(),
        "num_boxes": boxes,
        "num_tracks": tracks.len(),
        "classes": classes,
    })
}

/// Write a new version with all its boxes. Call inside a transaction so the
/// version appears whole or not at all.
pub async fn insert_label_version(
    conn: &mut SqliteConnection,
    v: &NewLabelVersion<'_>,
    scans: &[LabelScan],
) -> Result<i64> {
    if !KINDS.contains(&v.kind) {
        return Err(Error::Conflict(format!(
            "unknown label version kind {:?} (known: {})",
            v.kind,
            KINDS.join(", ")
        )));
    }
    let stats = summarise(scans);
    let id: i64 = sqlx::query_scalar(
        "INSERT INTO label_versions (sequence_id, kind, frame, parents_json, job_id, params_json, code_version, \
         creator, created_us, stats_json) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?) RETURNING id",
    )
    .bind(v.sequence_id)
    .bind(v.kind)
    .bind(frame_str(v.frame))
    .bind(serde_json::to_string(v.parents).expect("ids serialise"))
    .bind(v.job_id)
    .bind(v.params.to_string())
    .bind(CODE_VERSION)
    .bind(v.creator)
    .bind(v.created_us)
    .bind(stats.to_string())
    .fetch_one(&mut *conn)
    .await?;
    for scan in scans {
        sqlx::query(
            "INSERT INTO label_scans (label_version_id, frame_timestamp_us, ego_vx_mps, ego_vy_mps) VALUES (?, ?, ?, ?)",
        )
        .bind(id)
        .bind(scan.timestamp_us)
        .bind(scan.ego.map(|e| e.vx))
        .bind(scan.ego.map(|e| e.vy))
        .execute(&mut *conn)
        .await
        .map_err(|e| match &e {
            sqlx::Error::Database(d) if d.is_unique_violation() => {
                Error::Conflict(format!("scan timestamp_us {} appears twice in the document", scan.timestamp_us))
            }
            _ => Error::Db(e),
        })?;
        for (ordinal, b) in scan.boxes.iter().enumerate() {
            insert_box(conn, id, scan.timestamp_us, ordinal as i64, b).await?;
        }
    }
    Ok(id)
}

async fn insert_box(
    conn: &mut SqliteConnection,
    version: i64,
    frame_ts: i64,
    ordinal: i64,
    b: &LabelBox,
) -> Result<()> {
    sqlx::query(
        "INSERT INTO label_boxes (label_version_id, frame_timestamp_us, ordinal, track_id, class, x, y, z, yaw, l, w, h, \
         vx, vy, score, t_us, doppler_v_long, doppler_pairs_used, doppler_pairs_total, source) \
         VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
    )
    .bind(version)
    .bind(frame_ts)
    .bind(ordinal)
    .bind(&b.track_id)
    .bind(&b.class)
    .bind(b.x)
    .bind(b.y)
    .bind(b.z)
    .bind(b.yaw)
    .bind(b.l)
    .bind(b.w)
    .bind(b.h)
    .bind(b.vx)
    .bind(b.vy)
    .bind(b.score)
    .bind(b.t_us)
    .bind(b.doppler.and_then(|d| d.v_long))
    .bind(b.doppler.map(|d| d.pairs_used as i64))
    .bind(b.doppler.map(|d| d.pairs_total as i64))
    .bind(&b.source)
    .execute(&mut *conn)
    .await?;
    Ok(())
}

const VERSION_COLS: &str = "SELECT id, kind, sequence_id, frame, parents_json, job_id, params_json, code_version, creator, \
                            created_us, stats_json FROM label_versions";

pub async fn get_label_version(pool: &SqlitePool, id: i64) -> Result<LabelVersion> {
    let row: VersionDbRow =
        sqlx::query_as(sqlx::AssertSqlSafe(format!("{VERSION_COLS} WHERE id = ?")))
            .bind(id)
            .fetch_optional(pool)
            .await?
            .ok_or(Error::NotFound {
                what: "label version",
                id: id.to_string(),
            })?;
    row.try_into()
}

pub async fn list_label_versions(pool: &SqlitePool, sequence_id: i64) -> Result<Vec<LabelVersion>> {
    let rows: Vec<VersionDbRow> = sqlx::query_as(sqlx::AssertSqlSafe(format!(
        "{VERSION_COLS} WHERE sequence_id = ? ORDER BY id"
    )))
    .bind(sequence_id)
    .fetch_all(pool)
    .await?;
    rows.into_iter().map(LabelVersion::try_from).collect()
}

#[derive(FromRow)]
struct BoxDbRow {
    frame_timestamp_us: i64,
    track_id: Option<String>,
    class: String,
    x: f64,
    y: f64,
    z: Option<f64>,
    yaw: f64,
    l: f64,
    w: f64,
    h: Option<f64>,
    vx: Option<f64>,
    vy: Option<f64>,
    score: Option<f64>,
    t_us: Option<i64>,
    doppler_v_long: Option<f64>,
    doppler_pairs_used: Option<i64>,
    doppler_pairs_total: Option<i64>,
    source: Option<String>,
}

impl BoxDbRow {
    fn into_box(self) -> (i64, LabelBox) {
        let doppler = match (self.doppler_pairs_used, self.doppler_pairs_total) {
            (Some(u), Some(t)) => Some(DopplerEstimate {
                v_long: self.doppler_v_long,
                pairs_used: u as u32,
                pairs_total: t as u32,
            }),
            _ => None,
        };
        (
            self.frame_timestamp_us,
            LabelBox {
                track_id: self.track_id,
                class: self.class,
                x: self.x,
                y: self.y,
                z: self.z,
                yaw: self.yaw,
                l: self.l,
                w: self.w,
                h: self.h,
                vx: self.vx,
                vy: self.vy,
                score: self.score,
                t_us: self.t_us,
                doppler,
                source: self.source,
            },
        )
    }
}

const BOX_COLS: &str = "SELECT frame_timestamp_us, track_id, class, x, y, z, yaw, l, w, h, vx, vy, score, t_us, \
                        doppler_v_long, doppler_pairs_used, doppler_pairs_total, source FROM label_boxes";

/// The boxes of one scan / frame of a version, in their stored order.
pub async fn boxes_for_frame(
    pool: &SqlitePool,
    version: i64,
    frame_timestamp_us: i64,
) -> Result<Vec<LabelBox>> {
    let rows: Vec<BoxDbRow> = sqlx::query_as(sqlx::AssertSqlSafe(format!(
        "{BOX_COLS} WHERE label_version_id = ? AND frame_timestamp_us = ? ORDER BY ordinal"
    )))
    .bind(version)
    .bind(frame_timestamp_us)
    .fetch_all(pool)
    .await?;
    Ok(rows.into_iter().map(|r| r.into_box().1).collect())
}

/// A whole version as a radlab-json document.
pub async fn load_document(
    pool: &SqlitePool,
    version: i64,
    sequence_name: Option<&str>,
) -> Result<LabelDocument> {
    let info = get_label_version(pool, version).await?;
    let rows: Vec<BoxDbRow> = sqlx::query_as(sqlx::AssertSqlSafe(format!(
        "{BOX_COLS} WHERE label_version_id = ? ORDER BY frame_timestamp_us, ordinal"
    )))
    .bind(version)
    .fetch_all(pool)
    .await?;
    let scan_rows: Vec<(i64, Option<f64>, Option<f64>)> = sqlx::query_as(
        "SELECT frame_timestamp_us, ego_vx_mps, ego_vy_mps FROM label_scans WHERE label_version_id = ? \
         ORDER BY frame_timestamp_us",
    )
    .bind(version)
    .fetch_all(pool)
    .await?;
    let mut doc = LabelDocument::new(info.frame);
    doc.sequence = sequence_name.map(str::to_string);
    doc.label_version_id = Some(version);
    doc.kind = Some(info.kind.clone());
    doc.scans = scan_rows
        .into_iter()
        .map(|(ts, vx, vy)| LabelScan {
            timestamp_us: ts,
            ego: match (vx, vy) {
                (Some(vx), Some(vy)) => Some(EgoVelocity { vx, vy }),
                _ => None,
            },
            boxes: Vec::new(),
        })
        .collect();
    // Both lists are sorted by timestamp: merge in one pass.
    let mut si = 0;
    for r in rows {
        let (ts, b) = r.into_box();
        while si < doc.scans.len() && doc.scans[si].timestamp_us < ts {
            si += 1;
        }
        match doc.scans.get_mut(si) {
            Some(s) if s.timestamp_us == ts => s.boxes.push(b),
            _ => {
                return Err(Error::Corrupt {
                    table: "label_boxes",
                    column: "frame_timestamp_us",
                    message: format!("box at {ts} of version {version} has no label_scans row"),
                });
            }
        }
    }
    Ok(doc)
}

/// The scan / frame timestamp of `version` nearest to `t_us`, if any.
pub async fn nearest_label_frame(
    pool: &SqlitePool,
    version: i64,
    t_us: i64,
) -> Result<Option<i64>> {
    let before: Option<i64> = sqlx::query_scalar(
        "SELECT MAX(frame_timestamp_us) FROM label_scans WHERE label_version_id = ? AND frame_timestamp_us <= ?",
    )
    .bind(version)
    .bind(t_us)
    .fetch_one(pool)
    .await?;
    let after: Option<i64> = sqlx::query_scalar(
        "SELECT MIN(frame_timestamp_us) FROM label_scans WHERE label_version_id = ? AND frame_timestamp_us >= ?",
    )
    .bind(version)
    .bind(t_us)
    .fetch_one(pool)
    .await?;
    Ok(match (before, after) {
        (Some(b), Some(a)) => Some(if t_us - b <= a - t_us { b } else { a }),
        (b, a) => b.or(a),
    })
}
