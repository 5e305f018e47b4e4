//! Immutable label versions and their boxes.
//!
//! A version and all its boxes are written in the caller's transaction;
//! nothing here updates or deletes the boxes of an existing version.

use std::collections::{BTreeMap, BTreeSet};

use crate::{DbConn, DbPool};
use radlab_core::labels::{
    DopplerEstimate, EgoVelocity, LabelBox, LabelDocument, LabelFrame, LabelScan,
};
use serde::Serialize;
use sqlx::FromRow;

use crate::{CODE_VERSION, Error, Result};

/// The kind of a label version: the one list of kinds. The schema's CHECK
/// on `label_versions.kind` is tested equal to [`VersionKind::ALL`]
/// (`store/tests/schema.rs`).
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
    serde::Deserialize,
    utoipa::ToSchema,
)]
#[serde(rename_all = "kebab-case")]
pub enum VersionKind {
    /// Reference lidar boxes imported with a sequence (`labels_detection/`).
    LidarReference,
    /// Fused detector views (stage `fuse`).
    LidarFused,
    /// Offline lidar tracks (stage `track`).
    LidarTracks,
    /// GP-refined lidar tracks (stage `refine`).
    LidarRefined,
    /// Radar-frame boxes (stages `transfer` and `doppler`, imports).
    Radar,
    /// Online radar tracks (stage `track-radar`).
    RadarTracks,
    /// A person's copy or edit of a version.
    Manual,
    /// A detector's or tracker's output, imported for evaluation.
    Predictions,
}

impl VersionKind {
    pub const ALL: [VersionKind; 8] = [
        VersionKind::LidarReference,
        VersionKind::LidarFused,
        VersionKind::LidarTracks,
        VersionKind::LidarRefined,
        VersionKind::Radar,
        VersionKind::RadarTracks,
        VersionKind::Manual,
        VersionKind::Predictions,
    ];

    pub fn as_str(self) -> &'static str {
        match self {
            VersionKind::LidarReference => "lidar-reference",
            VersionKind::LidarFused => "lidar-fused",
            VersionKind::LidarTracks => "lidar-tracks",
            VersionKind::LidarRefined => "lidar-refined",
            VersionKind::Radar => "radar",
            VersionKind::RadarTracks => "radar-tracks",
            VersionKind::Manual => "manual",
            VersionKind::Predictions => "predictions",
        }
    }

    pub fn parse(s: &str) -> Option<VersionKind> {
        VersionKind::ALL.into_iter().find(|k| k.as_str() == s)
    }

    /// The kinds, comma separated (for error messages).
    pub fn names() -> String {
        VersionKind::ALL.map(VersionKind::as_str).join(", ")
    }
}

impl std::fmt::Display for VersionKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

impl std::str::FromStr for VersionKind {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Self, String> {
        VersionKind::parse(s).ok_or_else(|| {
            format!(
                "{s:?} is not a label version kind (known: {})",
                VersionKind::names()
            )
        })
    }
}

/// What a new version is, where it came from and who made it.
#[derive(Debug, Clone)]
pub struct NewLabelVersion<'a> {
    pub sequence_id: i64,
    pub kind: VersionKind,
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
    pub kind: VersionKind,
    pub sequence_id: i64,
    pub frame: LabelFrame,
    pub parents: Vec<i64>,
    pub job_id: Option<i64>,
    pub params: serde_json::Value,
    pub code_version: String,
    pub creator: String,
    pub created_us: i64,
    pub stats: serde_json::Value,
    /// `draft` (editable, stores only its edits) or `published` (immutable).
    pub edit_state: EditState,
    pub published_us: Option<i64>,
}

/// Whether a version can still be edited.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, serde::Deserialize, utoipa::ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum EditState {
    Draft,
    Published,
}

impl EditState {
    pub fn as_str(self) -> &'static str {
        match self {
            EditState::Draft => "draft",
            EditState::Published => "published",
        }
    }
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
    edit_state: String,
    published_us: Option<i64>,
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
            kind: VersionKind::parse(&r.kind).ok_or_else(|| Error::Corrupt {
                table: "label_versions",
                column: "kind",
                message: format!("unknown kind {:?}", r.kind),
            })?,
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
            edit_state: if r.edit_state == "draft" {
                EditState::Draft
            } else {
                EditState::Published
            },
            published_us: r.published_us,
        })
    }
}

pub(crate) fn frame_str(f: LabelFrame) -> &'static str {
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
    conn: &mut DbConn,
    v: &NewLabelVersion<'_>,
    scans: &[LabelScan],
) -> Result<i64> {
    let stats = summarise(scans);
    let id: i64 = sqlx::query_scalar(
        "INSERT INTO label_versions (sequence_id, kind, frame, parents_json, job_id, params_json, code_version, \
         creator, created_us, stats_json) VALUES ($1, $2, $3, $4, $5, $6, $7, $8, $9, $10) RETURNING id",
    )
    .bind(v.sequence_id)
    .bind(v.kind.as_str())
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
            "INSERT INTO label_scans (label_version_id, frame_timestamp_us, ego_vx_mps, ego_vy_mps) VALUES ($1, $2, $3, $4)",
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

/// Rows per multi-row `INSERT` of an import's boxes: 23 bound values a row,
/// far below SQLite's 32,766 variables a statement.
const IMPORT_BOX_CHUNK: usize = 512;

/// [`insert_label_version`] for a large import: the version row and its
/// scans as there, the boxes in multi-row inserts of [`IMPORT_BOX_CHUNK`]
/// rows (the same statement text for every full chunk, so it is prepared
/// once), the same columns and ordinals as [`insert_label_version`]. Call
/// inside a transaction.
pub async fn insert_imported_label_version(
    conn: &mut DbConn,
    v: &NewLabelVersion<'_>,
    mut scans: Vec<LabelScan>,
) -> Result<i64> {
    let stats = summarise(&scans);
    // The scans without their boxes go through the one version insert.
    let boxes: Vec<(i64, Vec<LabelBox>)> = scans
        .iter_mut()
        .map(|s| (s.timestamp_us, std::mem::take(&mut s.boxes)))
        .collect();
    let id = insert_label_version(conn, v, &scans).await?;
    sqlx::query("UPDATE label_versions SET stats_json = $1 WHERE id = $2")
        .bind(stats.to_string())
        .bind(id)
        .execute(&mut *conn)
        .await?;
    let rows: Vec<(i64, i64, &LabelBox)> = boxes
        .iter()
        .flat_map(|(t_us, bs)| {
            bs.iter()
                .enumerate()
                .map(move |(ordinal, b)| (*t_us, ordinal as i64, b))
        })
        .collect();
    let backend = crate::Backend::of_conn(conn);
    for chunk in rows.chunks(IMPORT_BOX_CHUNK) {
        let sql = format!(
            "INSERT INTO label_boxes (label_version_id, frame_timestamp_us, ordinal, track_id, class, x, y, z, yaw, l, w, h, \
             vx, vy, score, t_us, doppler_v_long, doppler_pairs_used, doppler_pairs_total, source, doppler_v_long_std, \
             box_id, keyframe) {}",
            crate::values_placeholders(backend, chunk.len(), 23)
        );
        let mut q = sqlx::query(sqlx::AssertSqlSafe(sql));
        for (frame_ts, ordinal, b) in chunk {
            q = q
                .bind(id)
                .bind(*frame_ts)
                .bind(*ordinal)
                .bind(b.track_id.as_deref())
                .bind(b.class.as_str())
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
                .bind(b.source.as_deref())
                .bind(b.doppler.and_then(|d| d.v_long_std))
                .bind(b.box_id.as_deref())
                .bind(b.keyframe.map(i64::from));
        }
        q.execute(&mut *conn).await?;
    }
    Ok(id)
}

pub(crate) async fn insert_box(
    conn: &mut DbConn,
    version: i64,
    frame_ts: i64,
    ordinal: i64,
    b: &LabelBox,
) -> Result<()> {
    sqlx::query(
        "INSERT INTO label_boxes (label_version_id, frame_timestamp_us, ordinal, track_id, class, x, y, z, yaw, l, w, h, \
         vx, vy, score, t_us, doppler_v_long, doppler_pairs_used, doppler_pairs_total, source, doppler_v_long_std, \
         box_id, keyframe) VALUES ($1, $2, $3, $4, $5, $6, $7, $8, $9, $10, $11, $12, $13, $14, $15, $16, $17, $18, $19, $20, $21, $22, $23)",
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
    .bind(b.doppler.and_then(|d| d.v_long_std))
    .bind(&b.box_id)
    .bind(b.keyframe.map(i64::from))
    .execute(&mut *conn)
    .await?;
    Ok(())
}

/// Every read sees only `ready` versions: a `building` one is invisible.
const VERSION_COLS: &str = "SELECT id, kind, sequence_id, frame, parents_json, job_id, params_json, code_version, creator, \
                            created_us, stats_json, edit_state, published_us FROM label_versions WHERE state = 'ready'";

pub async fn get_label_version(pool: &DbPool, id: i64) -> Result<LabelVersion> {
    let row: VersionDbRow =
        sqlx::query_as(sqlx::AssertSqlSafe(format!("{VERSION_COLS} AND id = $1")))
            .bind(id)
            .fetch_optional(pool)
            .await?
            .ok_or(Error::NotFound {
                what: "label version",
                id: id.to_string(),
            })?;
    row.try_into()
}

pub async fn list_label_versions(pool: &DbPool, sequence_id: i64) -> Result<Vec<LabelVersion>> {
    let rows: Vec<VersionDbRow> = sqlx::query_as(sqlx::AssertSqlSafe(format!(
        "{VERSION_COLS} AND sequence_id = $1 ORDER BY id"
    )))
    .bind(sequence_id)
    .fetch_all(pool)
    .await?;
    rows.into_iter().map(LabelVersion::try_from).collect()
}

#[derive(FromRow)]
pub(crate) struct BoxDbRow {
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
    doppler_v_long_std: Option<f64>,
    box_id: Option<String>,
    keyframe: Option<i64>,
}

impl BoxDbRow {
    pub(crate) fn into_box(self) -> (i64, LabelBox) {
        let doppler = match (self.doppler_pairs_used, self.doppler_pairs_total) {
            (Some(u), Some(t)) => Some(DopplerEstimate {
                v_long: self.doppler_v_long,
                pairs_used: u as u32,
                pairs_total: t as u32,
                v_long_std: self.doppler_v_long_std,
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
                box_id: self.box_id,
                keyframe: self.keyframe.map(|k| k != 0),
            },
        )
    }
}

pub(crate) const BOX_COLS: &str = "SELECT frame_timestamp_us, track_id, class, x, y, z, yaw, l, w, h, vx, vy, score, t_us, \
                        doppler_v_long, doppler_pairs_used, doppler_pairs_total, source, doppler_v_long_std, box_id, keyframe \
                        FROM label_boxes";

/// The boxes of one scan / frame of a version, in their stored order.
pub async fn boxes_for_frame(
    pool: &DbPool,
    version: i64,
    frame_timestamp_us: i64,
) -> Result<Vec<LabelBox>> {
    let rows: Vec<BoxDbRow> = sqlx::query_as(sqlx::AssertSqlSafe(format!(
        "{BOX_COLS} WHERE label_version_id = $1 AND frame_timestamp_us = $2 ORDER BY ordinal"
    )))
    .bind(version)
    .bind(frame_timestamp_us)
    .fetch_all(pool)
    .await?;
    Ok(rows.into_iter().map(|r| r.into_box().1).collect())
}

/// A whole version as a radlab-json document.
pub async fn load_document(
    pool: &DbPool,
    version: i64,
    sequence_name: Option<&str>,
) -> Result<LabelDocument> {
    let info = get_label_version(pool, version).await?;
    let rows: Vec<BoxDbRow> = sqlx::query_as(sqlx::AssertSqlSafe(format!(
        "{BOX_COLS} WHERE label_version_id = $1 ORDER BY frame_timestamp_us, ordinal"
    )))
    .bind(version)
    .fetch_all(pool)
    .await?;
    let scan_rows: Vec<(i64, Option<f64>, Option<f64>)> = sqlx::query_as(
        "SELECT frame_timestamp_us, ego_vx_mps, ego_vy_mps FROM label_scans WHERE label_version_id = $1 \
         ORDER BY frame_timestamp_us",
    )
    .bind(version)
    .fetch_all(pool)
    .await?;
    let mut doc = LabelDocument::new(info.frame);
    doc.sequence = sequence_name.map(str::to_string);
    doc.label_version_id = Some(version);
    doc.kind = Some(info.kind.as_str().to_string());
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
pub async fn nearest_label_frame(pool: &DbPool, version: i64, t_us: i64) -> Result<Option<i64>> {
    let before: Option<i64> = sqlx::query_scalar(
        "SELECT MAX(frame_timestamp_us) FROM label_scans WHERE label_version_id = $1 AND frame_timestamp_us <= $2",
    )
    .bind(version)
    .bind(t_us)
    .fetch_one(pool)
    .await?;
    let after: Option<i64> = sqlx::query_scalar(
        "SELECT MIN(frame_timestamp_us) FROM label_scans WHERE label_version_id = $1 AND frame_timestamp_us >= $2",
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

// ---------------------------------------------------------------------------
// Versions written in chunks.
//
// A long stage writes its version as `building` in several short
// transactions (so it never holds the database's write lock for long), and
// flips it to `ready` in the transaction that records its job's success.
// Every read filters on `state = 'ready'`, so a half-written version is
// never visible; a killed or cancelled job's leftovers are deleted by
// [`discard_building_versions`] before the job runs again.

/// Start a `building` version; add scans with [`append_scans`] or
/// [`copy_scans`], then publish it with [`publish_version`].
pub async fn begin_version(conn: &mut DbConn, v: &NewLabelVersion<'_>) -> Result<i64> {
    Ok(sqlx::query_scalar(
        "INSERT INTO label_versions (sequence_id, kind, frame, parents_json, job_id, params_json, code_version, \
         creator, created_us, stats_json, state) VALUES ($1, $2, $3, $4, $5, $6, $7, $8, $9, '{}', 'building') RETURNING id",
    )
    .bind(v.sequence_id)
    .bind(v.kind.as_str())
    .bind(frame_str(v.frame))
    .bind(serde_json::to_string(v.parents).expect("ids serialise"))
    .bind(v.job_id)
    .bind(v.params.to_string())
    .bind(CODE_VERSION)
    .bind(v.creator)
    .bind(v.created_us)
    .fetch_one(&mut *conn)
    .await?)
}

async fn ensure_building(conn: &mut DbConn, version: i64) -> Result<()> {
    let state: Option<String> =
        sqlx::query_scalar("SELECT state FROM label_versions WHERE id = $1")
            .bind(version)
            .fetch_optional(&mut *conn)
            .await?;
    match state.as_deref() {
        Some("building") => Ok(()),
        Some(_) => Err(Error::Conflict(format!(
            "label version {version} is published and immutable"
        ))),
        None => Err(Error::NotFound {
            what: "building label version",
            id: version.to_string(),
        }),
    }
}

/// Add scans (with their boxes) to a `building` version.
pub async fn append_scans(conn: &mut DbConn, version: i64, scans: &[LabelScan]) -> Result<()> {
    ensure_building(conn, version).await?;
    for scan in scans {
        sqlx::query(
            "INSERT INTO label_scans (label_version_id, frame_timestamp_us, ego_vx_mps, ego_vy_mps) VALUES ($1, $2, $3, $4)",
        )
        .bind(version)
        .bind(scan.timestamp_us)
        .bind(scan.ego.map(|e| e.vx))
        .bind(scan.ego.map(|e| e.vy))
        .execute(&mut *conn)
        .await?;
        for (ordinal, b) in scan.boxes.iter().enumerate() {
            insert_box(conn, version, scan.timestamp_us, ordinal as i64, b).await?;
        }
    }
    Ok(())
}

/// Copy the scans of `from` with `first_us <= timestamp <= last_us` (and
/// their boxes, as they are) into the `building` version `to`. Returns the
/// number of boxes copied.
pub async fn copy_scans(
    conn: &mut DbConn,
    from: i64,
    to: i64,
    first_us: i64,
    last_us: i64,
) -> Result<u64> {
    ensure_building(conn, to).await?;
    sqlx::query(
        "INSERT INTO label_scans (label_version_id, frame_timestamp_us, ego_vx_mps, ego_vy_mps) \
         SELECT $1, frame_timestamp_us, ego_vx_mps, ego_vy_mps FROM label_scans \
         WHERE label_version_id = $2 AND frame_timestamp_us BETWEEN $3 AND $4",
    )
    .bind(to)
    .bind(from)
    .bind(first_us)
    .bind(last_us)
    .execute(&mut *conn)
    .await?;
    Ok(sqlx::query(
        "INSERT INTO label_boxes (label_version_id, frame_timestamp_us, ordinal, track_id, class, x, y, z, yaw, l, w, h, \
         vx, vy, score, t_us, doppler_v_long, doppler_pairs_used, doppler_pairs_total, source, num_points, \
         doppler_v_long_std, box_id, keyframe) \
         SELECT $1, frame_timestamp_us, ordinal, track_id, class, x, y, z, yaw, l, w, h, \
         vx, vy, score, t_us, doppler_v_long, doppler_pairs_used, doppler_pairs_total, source, num_points, \
         doppler_v_long_std, box_id, keyframe \
         FROM label_boxes WHERE label_version_id = $2 AND frame_timestamp_us BETWEEN $3 AND $4",
    )
    .bind(to)
    .bind(from)
    .bind(first_us)
    .bind(last_us)
    .execute(&mut *conn)
    .await?
    .rows_affected())
}

/// Summary statistics of a stored version, computed in the database.
pub async fn stats_in_db(conn: &mut DbConn, version: i64) -> Result<serde_json::Value> {
    let num_scans: i64 =
        sqlx::query_scalar("SELECT COUNT(*) FROM label_scans WHERE label_version_id = $1")
            .bind(version)
            .fetch_one(&mut *conn)
            .await?;
    let (num_boxes, num_tracks): (i64, i64) = sqlx::query_as(
        "SELECT COUNT(*), COUNT(DISTINCT track_id) FROM label_boxes WHERE label_version_id = $1",
    )
    .bind(version)
    .fetch_one(&mut *conn)
    .await?;
    let classes: Vec<(String, i64)> = sqlx::query_as(
        "SELECT class, COUNT(*) FROM label_boxes WHERE label_version_id = $1 GROUP BY class ORDER BY class",
    )
    .bind(version)
    .fetch_all(&mut *conn)
    .await?;
    let classes: BTreeMap<String, i64> = classes.into_iter().collect();
    Ok(serde_json::json!({
        "num_scans": num_scans,
        "num_boxes": num_boxes,
        "num_tracks": num_tracks,
        "classes": classes,
    }))
}

/// Make a `building` version `ready` (with its statistics); call in the
/// transaction that records the job's success.
pub async fn publish_version(conn: &mut DbConn, version: i64) -> Result<()> {
    ensure_building(conn, version).await?;
    let stats = stats_in_db(conn, version).await?;
    sqlx::query("UPDATE label_versions SET state = 'ready', stats_json = $1 WHERE id = $2 AND state = 'building'")
        .bind(stats.to_string())
        .bind(version)
        .execute(&mut *conn)
        .await?;
    Ok(())
}

/// Delete the `building` versions of a job (a previous attempt's or a
/// cancelled run's leftovers). Returns how many.
pub async fn discard_building_versions(pool: &DbPool, job_id: i64) -> Result<u64> {
    Ok(
        sqlx::query("DELETE FROM label_versions WHERE job_id = $1 AND state = 'building'")
            .bind(job_id)
            .execute(pool)
            .await?
            .rows_affected(),
    )
}

/// The number of versions in the `building` state (all jobs).
pub async fn count_building(pool: &DbPool) -> Result<i64> {
    Ok(
        sqlx::query_scalar("SELECT COUNT(*) FROM label_versions WHERE state = 'building'")
            .fetch_one(pool)
            .await?,
    )
}

// ---------------------------------------------------------------------------
// Reading a version scan by scan.

/// Reads a version's scans in pages, in timestamp order, without loading
/// the whole version.
#[derive(Debug)]
pub struct ScanPager {
    pool: DbPool,
    version: i64,
    page_scans: i64,
    after_us: Option<i64>,
    done: bool,
}

impl ScanPager {
    pub fn new(pool: DbPool, version: i64, page_scans: usize) -> Self {
        ScanPager {
            pool,
            version,
            page_scans: page_scans.max(1) as i64,
            after_us: None,
            done: false,
        }
    }

    /// The next page of scans (empty at the end).
    pub async fn next_page(&mut self) -> Result<Vec<LabelScan>> {
        if self.done {
            return Ok(Vec::new());
        }
        let scan_rows: Vec<(i64, Option<f64>, Option<f64>)> = sqlx::query_as(
            "SELECT frame_timestamp_us, ego_vx_mps, ego_vy_mps FROM label_scans WHERE label_version_id = $1 \
             AND ($2 IS NULL OR frame_timestamp_us > $2) ORDER BY frame_timestamp_us LIMIT $3",
        )
        .bind(self.version)
        .bind(self.after_us)
        .bind(self.page_scans)
        .fetch_all(&self.pool)
        .await?;
        if (scan_rows.len() as i64) < self.page_scans {
            self.done = true;
        }
        let (Some(first), Some(last)) = (scan_rows.first(), scan_rows.last()) else {
            return Ok(Vec::new());
        };
        let (first_us, last_us) = (first.0, last.0);
        self.after_us = Some(last_us);
        let rows: Vec<BoxDbRow> = sqlx::query_as(sqlx::AssertSqlSafe(format!(
            "{BOX_COLS} WHERE label_version_id = $1 AND frame_timestamp_us BETWEEN $2 AND $3 \
             ORDER BY frame_timestamp_us, ordinal"
        )))
        .bind(self.version)
        .bind(first_us)
        .bind(last_us)
        .fetch_all(&self.pool)
        .await?;
        let mut scans: Vec<LabelScan> = scan_rows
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
        let mut si = 0;
        for r in rows {
            let (ts, b) = r.into_box();
            while si < scans.len() && scans[si].timestamp_us < ts {
                si += 1;
            }
            match scans.get_mut(si) {
                Some(s) if s.timestamp_us == ts => s.boxes.push(b),
                _ => {
                    return Err(Error::Corrupt {
                        table: "label_boxes",
                        column: "frame_timestamp_us",
                        message: format!(
                            "box at {ts} of version {} has no label_scans row",
                            self.version
                        ),
                    });
                }
            }
        }
        Ok(scans)
    }
}

/// Streams a version as radlab-json, scan by scan: the bytes equal
/// `serde_json::to_vec` of [`load_document`]'s document, but only one page
/// of scans is in memory at a time.
#[derive(Debug)]
pub struct ExportStream {
    pager: ScanPager,
    header: Option<Vec<u8>>,
    first_scan: bool,
    finished: bool,
}

impl ExportStream {
    /// Scans are read `page_scans` at a time.
    pub async fn open(
        pool: &DbPool,
        version: i64,
        sequence_name: Option<&str>,
        page_scans: usize,
    ) -> Result<ExportStream> {
        let info = get_label_version(pool, version).await?;
        let mut doc = LabelDocument::new(info.frame);
        doc.sequence = sequence_name.map(str::to_string);
        doc.label_version_id = Some(version);
        doc.kind = Some(info.kind.as_str().to_string());
        let mut header = serde_json::to_vec(&doc).map_err(|e| Error::Corrupt {
            table: "label_versions",
            column: "kind",
            message: e.to_string(),
        })?;
        // `...,"scans":[]}` -> `...,"scans":[`
        if !header.ends_with(b"[]}") {
            return Err(Error::Corrupt {
                table: "label_versions",
                column: "frame",
                message: "radlab-json header does not end with the scans list".into(),
            });
        }
        header.truncate(header.len() - 2);
        Ok(ExportStream {
            pager: ScanPager::new(pool.clone(), version, page_scans),
            header: Some(header),
            first_scan: true,
            finished: false,
        })
    }

    /// The next chunk of the document (`None` at the end).
    pub async fn next_chunk(&mut self) -> Result<Option<Vec<u8>>> {
        if self.finished {
            return Ok(None);
        }
        let mut buf = self.header.take().unwrap_or_default();
        let page = self.pager.next_page().await?;
        if page.is_empty() {
            buf.extend_from_slice(b"]}");
            self.finished = true;
            return Ok(Some(buf));
        }
        for scan in &page {
            if !self.first_scan {
                buf.push(b',');
            }
            self.first_scan = false;
            serde_json::to_writer(&mut buf, scan).map_err(|e| Error::Corrupt {
                table: "label_boxes",
                column: "*",
                message: e.to_string(),
            })?;
        }
        Ok(Some(buf))
    }
}

/// [`begin_version`] for a job's output, in one statement that checks the
/// job is still running under `worker`'s lease (`None` when it is not, so a
/// worker that lost its lease cannot start a version for the job).
pub async fn begin_version_for_job(
    conn: &mut DbConn,
    v: &NewLabelVersion<'_>,
    worker: &str,
) -> Result<Option<i64>> {
    Ok(sqlx::query_scalar(
        "INSERT INTO label_versions (sequence_id, kind, frame, parents_json, job_id, params_json, code_version, \
         creator, created_us, stats_json, state) \
         SELECT $1, $2, $3, $4, $5, $6, $7, $8, $9, '{}', 'building' \
         WHERE EXISTS (SELECT 1 FROM jobs WHERE id = $5 AND status = 'running' AND lease_owner = $10) RETURNING id",
    )
    .bind(v.sequence_id)
    .bind(v.kind.as_str())
    .bind(frame_str(v.frame))
    .bind(serde_json::to_string(v.parents).expect("ids serialise"))
    .bind(v.job_id)
    .bind(v.params.to_string())
    .bind(CODE_VERSION)
    .bind(v.creator)
    .bind(v.created_us)
    .bind(worker)
    .fetch_optional(&mut *conn)
    .await?)
}

/// Publish every `building` version of a job; call in the transaction that
/// records the job's success. Returns their ids.
pub async fn publish_job_versions(conn: &mut DbConn, job_id: i64) -> Result<Vec<i64>> {
    let ids: Vec<i64> = sqlx::query_scalar(
        "SELECT id FROM label_versions WHERE job_id = $1 AND state = 'building' ORDER BY id",
    )
    .bind(job_id)
    .fetch_all(&mut *conn)
    .await?;
    for id in &ids {
        publish_version(conn, *id).await?;
    }
    Ok(ids)
}

/// Record the fingerprint of a stage's output version (see
/// `migrations/sqlite/0030_fingerprints.sql`).
pub async fn set_fingerprint(conn: &mut DbConn, id: i64, fingerprint: &str) -> Result<()> {
    sqlx::query("UPDATE label_versions SET fingerprint = $1 WHERE id = $2")
        .bind(fingerprint)
        .bind(id)
        .execute(&mut *conn)
        .await?;
    Ok(())
}

/// The oldest ready version of `sequence_id` with `fingerprint`, if any.
pub async fn find_by_fingerprint(
    conn: &mut DbConn,
    sequence_id: i64,
    fingerprint: &str,
) -> Result<Option<i64>> {
    Ok(sqlx::query_scalar(
        "SELECT id FROM label_versions WHERE sequence_id = $1 AND fingerprint = $2 AND state = 'ready' \
         ORDER BY id LIMIT 1",
    )
    .bind(sequence_id)
    .bind(fingerprint)
    .fetch_optional(&mut *conn)
    .await?)
}

/// The scan (frame) timestamps of a version, in time order.
pub async fn scan_timestamps(conn: &mut DbConn, version_id: i64) -> Result<Vec<i64>> {
    Ok(sqlx::query_scalar(
        "SELECT frame_timestamp_us FROM label_scans WHERE label_version_id = $1 ORDER BY frame_timestamp_us",
    )
    .bind(version_id)
    .fetch_all(&mut *conn)
    .await?)
}
