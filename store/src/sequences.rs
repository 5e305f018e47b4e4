//! Sequences and their sensor data: files, poses, radar scans, lidar frames
//! and detection sets.

use crate::{DbConn, DbPool};
use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion, Vector3};
use radlab_core::boreas::labels::BoreasLabel;
use radlab_core::boreas::poses::PoseSample;
use serde::{Deserialize, Serialize};
use sqlx::FromRow;

use crate::{Error, Result};

/// Calibration of a sequence as stored (and served by `GET /sequences/{id}`).
#[allow(non_snake_case)]
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CalibrationRecord {
    /// 4x4 row-major, maps lidar-frame points into the Applanix frame.
    pub T_applanix_lidar: [f64; 16],
    /// 4x4 row-major, maps lidar-frame points into the radar frame.
    pub T_radar_lidar: [f64; 16],
    pub radar_offset_m: f64,
    pub radar_doppler_beta_s: f64,
    pub wheel_radius_m: f64,
}

impl CalibrationRecord {
    /// `T_radar_lidar` as a rigid transform (rotation from the 3x3 block).
    #[allow(non_snake_case)]
    pub fn T_radar_lidar_isometry(&self) -> Isometry3<f64> {
        rows_to_isometry(&self.T_radar_lidar)
    }
}

/// The rigid transform of a row-major 4x4 (rotation from its 3x3 block).
pub fn rows_to_isometry(rows: &[f64; 16]) -> Isometry3<f64> {
    let m = nalgebra::Matrix4::from_row_slice(rows);
    let rot = nalgebra::Rotation3::from_matrix(&m.fixed_view::<3, 3>(0, 0).into_owned());
    Isometry3::from_parts(
        nalgebra::Translation3::new(m[(0, 3)], m[(1, 3)], m[(2, 3)]),
        nalgebra::UnitQuaternion::from_rotation_matrix(&rot),
    )
}

/// Row-major 4x4 of a rigid transform.
pub fn isometry_to_rows(t: &Isometry3<f64>) -> [f64; 16] {
    let m = t.to_homogeneous();
    let mut out = [0.0; 16];
    for r in 0..4 {
        for c in 0..4 {
            out[r * 4 + c] = m[(r, c)];
        }
    }
    out
}

/// Set a sequence's route and weather (`None` leaves a field unchanged).
pub async fn set_sequence_meta(
    conn: &mut DbConn,
    id: i64,
    route: Option<&str>,
    weather: Option<&str>,
) -> Result<()> {
    let n = sqlx::query(
        "UPDATE sequences SET route = COALESCE($2, route), weather = COALESCE($3, weather) WHERE id = $1",
    )
    .bind(id)
    .bind(route)
    .bind(weather)
    .execute(&mut *conn)
    .await?
    .rows_affected();
    if n == 0 {
        return Err(Error::NotFound {
            what: "sequence",
            id: id.to_string(),
        });
    }
    Ok(())
}

/// A stored sequence.
#[derive(Debug, Clone, FromRow, Serialize)]
pub struct SequenceRow {
    pub id: i64,
    pub name: String,
    pub root_path: String,
    pub copied: i64,
    pub start_us: Option<i64>,
    pub end_us: Option<i64>,
    pub calibration_json: String,
    pub created_us: i64,
    /// The drive's route (the paper's split holds out sequences per route).
    pub route: Option<String>,
    /// The drive's weather (clear, fog, dust, snow, ...).
    pub weather: Option<String>,
}

impl SequenceRow {
    pub fn calibration(&self) -> Result<CalibrationRecord> {
        serde_json::from_str(&self.calibration_json).map_err(|e| Error::Corrupt {
            table: "sequences",
            column: "calibration_json",
            message: e.to_string(),
        })
    }
}

/// Counts of what a sequence holds.
#[derive(Debug, Clone, Default, Serialize)]
pub struct SequenceCounts {
    pub radar_scans: i64,
    pub lidar_frames: i64,
    pub detection_sets: i64,
    pub label_versions: i64,
}

pub async fn insert_sequence(
    conn: &mut DbConn,
    name: &str,
    root_path: &str,
    copied: bool,
    calibration: &CalibrationRecord,
    created_us: i64,
) -> Result<i64> {
    let calib = serde_json::to_string(calibration).expect("calibration serialises");
    let id: i64 = sqlx::query_scalar(
        "INSERT INTO sequences (name, root_path, copied, calibration_json, created_us) \
         VALUES ($1, $2, $3, $4, $5) RETURNING id",
    )
    .bind(name)
    .bind(root_path)
    .bind(copied as i64)
    .bind(calib)
    .bind(created_us)
    .fetch_one(&mut *conn)
    .await
    .map_err(|e| match &e {
        sqlx::Error::Database(d) if d.is_unique_violation() => Error::Conflict(format!(
            "a sequence named {name:?} already exists (from another directory)"
        )),
        _ => Error::Db(e),
    })?;
    Ok(id)
}

pub async fn set_sequence_span(
    conn: &mut DbConn,
    id: i64,
    start_us: i64,
    end_us: i64,
) -> Result<()> {
    sqlx::query("UPDATE sequences SET start_us = $1, end_us = $2 WHERE id = $3")
        .bind(start_us)
        .bind(end_us)
        .bind(id)
        .execute(&mut *conn)
        .await?;
    Ok(())
}

/// Replace a sequence's calibration (an MCAP ingest learns it from
/// `/tf_static`, which may come anywhere in the bag).
pub async fn set_sequence_calibration(
    conn: &mut DbConn,
    id: i64,
    calibration: &CalibrationRecord,
) -> Result<()> {
    let calib = serde_json::to_string(calibration).expect("calibration serialises");
    sqlx::query("UPDATE sequences SET calibration_json = $1 WHERE id = $2")
        .bind(calib)
        .bind(id)
        .execute(&mut *conn)
        .await?;
    Ok(())
}

/// Record a file's hash once it is known (an MCAP bag is hashed while its
/// messages are ingested, in one pass).
pub async fn set_file_hash(conn: &mut DbConn, file_id: i64, blake3_hex: &str) -> Result<()> {
    sqlx::query("UPDATE files SET blake3 = $1 WHERE id = $2")
        .bind(blake3_hex)
        .bind(file_id)
        .execute(&mut *conn)
        .await?;
    Ok(())
}

const SEQ_COLS: &str = "SELECT id, name, root_path, copied, start_us, end_us, calibration_json, created_us, route, weather FROM sequences";

pub async fn find_sequence_by_root(pool: &DbPool, root_path: &str) -> Result<Option<SequenceRow>> {
    Ok(sqlx::query_as(sqlx::AssertSqlSafe(format!(
        "{SEQ_COLS} WHERE root_path = $1"
    )))
    .bind(root_path)
    .fetch_optional(pool)
    .await?)
}

pub async fn get_sequence(pool: &DbPool, id: i64) -> Result<SequenceRow> {
    sqlx::query_as(sqlx::AssertSqlSafe(format!("{SEQ_COLS} WHERE id = $1")))
        .bind(id)
        .fetch_optional(pool)
        .await?
        .ok_or(Error::NotFound {
            what: "sequence",
            id: id.to_string(),
        })
}

/// The sequence named exactly `name` (a name that looks like a number is
/// still a name).
pub async fn find_sequence_by_name(pool: &DbPool, name: &str) -> Result<SequenceRow> {
    sqlx::query_as(sqlx::AssertSqlSafe(format!("{SEQ_COLS} WHERE name = $1")))
        .bind(name)
        .fetch_optional(pool)
        .await?
        .ok_or(Error::NotFound {
            what: "sequence named",
            id: format!("{name:?}"),
        })
}

/// Resolve a sequence given as an id or a name.
pub async fn resolve_sequence(pool: &DbPool, id_or_name: &str) -> Result<SequenceRow> {
    if let Ok(id) = id_or_name.parse::<i64>()
        && let Ok(row) = get_sequence(pool, id).await
    {
        return Ok(row);
    }
    sqlx::query_as(sqlx::AssertSqlSafe(format!("{SEQ_COLS} WHERE name = $1")))
        .bind(id_or_name)
        .fetch_optional(pool)
        .await?
        .ok_or(Error::NotFound {
            what: "sequence",
            id: id_or_name.to_string(),
        })
}

pub async fn list_sequences(
    pool: &DbPool,
    offset: i64,
    limit: i64,
) -> Result<(Vec<SequenceRow>, i64)> {
    let rows = sqlx::query_as(sqlx::AssertSqlSafe(format!(
        "{SEQ_COLS} ORDER BY id LIMIT $1 OFFSET $2"
    )))
    .bind(limit)
    .bind(offset)
    .fetch_all(pool)
    .await?;
    let total: i64 = sqlx::query_scalar("SELECT COUNT(*) FROM sequences")
        .fetch_one(pool)
        .await?;
    Ok((rows, total))
}

pub async fn sequence_counts(pool: &DbPool, id: i64) -> Result<SequenceCounts> {
    let (radar_scans, lidar_frames, detection_sets, label_versions): (i64, i64, i64, i64) =
        sqlx::query_as(
            "SELECT (SELECT COUNT(*) FROM radar_scans WHERE sequence_id = $1), \
                (SELECT COUNT(*) FROM lidar_frames WHERE sequence_id = $1), \
                (SELECT COUNT(*) FROM detection_sets WHERE sequence_id = $1), \
                (SELECT COUNT(*) FROM label_versions WHERE sequence_id = $1 AND state = 'ready')",
        )
        .bind(id)
        .fetch_one(pool)
        .await?;
    Ok(SequenceCounts {
        radar_scans,
        lidar_frames,
        detection_sets,
        label_versions,
    })
}

/// A file of a sequence, as recorded at ingest.
#[derive(Debug, Clone, FromRow, Serialize)]
pub struct FileRow {
    pub id: i64,
    pub sequence_id: i64,
    pub rel_path: String,
    pub storage: String,
    pub location: String,
    pub size_bytes: i64,
    pub blake3: String,
}

pub async fn insert_file(
    conn: &mut DbConn,
    sequence_id: i64,
    rel_path: &str,
    storage: &str,
    location: &str,
    size_bytes: i64,
    blake3_hex: &str,
) -> Result<i64> {
    Ok(sqlx::query_scalar(
        "INSERT INTO files (sequence_id, rel_path, storage, location, size_bytes, blake3) \
         VALUES ($1, $2, $3, $4, $5, $6) RETURNING id",
    )
    .bind(sequence_id)
    .bind(rel_path)
    .bind(storage)
    .bind(location)
    .bind(size_bytes)
    .bind(blake3_hex)
    .fetch_one(&mut *conn)
    .await?)
}

pub async fn get_file(pool: &DbPool, id: i64) -> Result<FileRow> {
    sqlx::query_as("SELECT id, sequence_id, rel_path, storage, location, size_bytes, blake3 FROM files WHERE id = $1")
        .bind(id)
        .fetch_optional(pool)
        .await?
        .ok_or(Error::NotFound {
            what: "file",
            id: id.to_string(),
        })
}

/// The files of a sequence as (rel_path, size_bytes, blake3), by path.
pub async fn list_file_hashes(
    pool: &DbPool,
    sequence_id: i64,
) -> Result<Vec<(String, i64, String)>> {
    Ok(sqlx::query_as(
        "SELECT rel_path, size_bytes, blake3 FROM files WHERE sequence_id = $1 ORDER BY rel_path",
    )
    .bind(sequence_id)
    .fetch_all(pool)
    .await?)
}

/// Store the pose samples of one sensor.
pub async fn insert_poses(
    conn: &mut DbConn,
    sequence_id: i64,
    sensor: &str,
    poses: &[PoseSample],
) -> Result<()> {
    for p in poses {
        let t = &p.T_enu_sensor.translation.vector;
        let q = p.T_enu_sensor.rotation.quaternion();
        sqlx::query(
            "INSERT INTO poses (sequence_id, sensor, t_us, x_m, y_m, z_m, qw, qx, qy, qz, \
             vx_enu_mps, vy_enu_mps, vz_enu_mps, wx_radps, wy_radps, wz_radps) \
             VALUES ($1, $2, $3, $4, $5, $6, $7, $8, $9, $10, $11, $12, $13, $14, $15, $16)",
        )
        .bind(sequence_id)
        .bind(sensor)
        .bind(p.t_us)
        .bind(t.x)
        .bind(t.y)
        .bind(t.z)
        .bind(q.w)
        .bind(q.i)
        .bind(q.j)
        .bind(q.k)
        .bind(p.v_enu_mps.x)
        .bind(p.v_enu_mps.y)
        .bind(p.v_enu_mps.z)
        .bind(p.w_sensor_radps.x)
        .bind(p.w_sensor_radps.y)
        .bind(p.w_sensor_radps.z)
        .execute(&mut *conn)
        .await?;
    }
    Ok(())
}

#[derive(FromRow)]
struct PoseDbRow {
    t_us: i64,
    x_m: f64,
    y_m: f64,
    z_m: f64,
    qw: f64,
    qx: f64,
    qy: f64,
    qz: f64,
    vx_enu_mps: f64,
    vy_enu_mps: f64,
    vz_enu_mps: f64,
    wx_radps: f64,
    wy_radps: f64,
    wz_radps: f64,
}

/// All pose samples of one sensor, in time order.
pub async fn load_poses(pool: &DbPool, sequence_id: i64, sensor: &str) -> Result<Vec<PoseSample>> {
    let rows: Vec<PoseDbRow> = sqlx::query_as(
        "SELECT t_us, x_m, y_m, z_m, qw, qx, qy, qz, vx_enu_mps, vy_enu_mps, vz_enu_mps, wx_radps, wy_radps, wz_radps \
         FROM poses WHERE sequence_id = $1 AND sensor = $2 ORDER BY t_us",
    )
    .bind(sequence_id)
    .bind(sensor)
    .fetch_all(pool)
    .await?;
    Ok(rows
        .into_iter()
        .map(|r| PoseSample {
            t_us: r.t_us,
            T_enu_sensor: Isometry3::from_parts(
                Translation3::new(r.x_m, r.y_m, r.z_m),
                UnitQuaternion::from_quaternion(Quaternion::new(r.qw, r.qx, r.qy, r.qz)),
            ),
            v_enu_mps: Vector3::new(r.vx_enu_mps, r.vy_enu_mps, r.vz_enu_mps),
            w_sensor_radps: Vector3::new(r.wx_radps, r.wy_radps, r.wz_radps),
        })
        .collect())
}

/// One radar scan as listed by the API.
#[derive(Debug, Clone, FromRow, Serialize)]
pub struct RadarScanRow {
    pub id: i64,
    pub sequence_id: i64,
    pub idx: i64,
    pub timestamp_us: i64,
    pub file_id: i64,
    pub num_azimuths: i64,
    pub num_bins: i64,
    pub resolution_m: f64,
    pub first_row_us: i64,
    pub last_row_us: i64,
}

#[derive(Debug, Clone)]
pub struct NewRadarScan {
    pub idx: i64,
    pub timestamp_us: i64,
    pub file_id: i64,
    pub num_azimuths: i64,
    pub num_bins: i64,
    pub resolution_m: f64,
    pub first_row_us: i64,
    pub last_row_us: i64,
}

pub async fn insert_radar_scan(
    conn: &mut DbConn,
    sequence_id: i64,
    s: &NewRadarScan,
) -> Result<i64> {
    Ok(sqlx::query_scalar(
        "INSERT INTO radar_scans (sequence_id, idx, timestamp_us, file_id, num_azimuths, num_bins, resolution_m, \
         first_row_us, last_row_us) VALUES ($1, $2, $3, $4, $5, $6, $7, $8, $9) RETURNING id",
    )
    .bind(sequence_id)
    .bind(s.idx)
    .bind(s.timestamp_us)
    .bind(s.file_id)
    .bind(s.num_azimuths)
    .bind(s.num_bins)
    .bind(s.resolution_m)
    .bind(s.first_row_us)
    .bind(s.last_row_us)
    .fetch_one(&mut *conn)
    .await?)
}

const SCAN_COLS: &str = "SELECT id, sequence_id, idx, timestamp_us, file_id, num_azimuths, num_bins, resolution_m, \
                         first_row_us, last_row_us FROM radar_scans";

/// A page of a sequence's rows of `table` (selected by `cols`, a
/// `SELECT ... FROM table`) from index `offset` on, and the table's total
/// for the sequence.
async fn page_by_idx<T>(
    pool: &DbPool,
    cols: &str,
    table: &str,
    sequence_id: i64,
    offset: i64,
    limit: i64,
) -> Result<(Vec<T>, i64)>
where
    T: for<'r> FromRow<'r, sqlx::any::AnyRow> + Send + Unpin,
{
    let rows = sqlx::query_as(sqlx::AssertSqlSafe(format!(
        "{cols} WHERE sequence_id = $1 AND idx >= $2 ORDER BY idx LIMIT $3"
    )))
    .bind(sequence_id)
    .bind(offset)
    .bind(limit)
    .fetch_all(pool)
    .await?;
    let total: i64 = sqlx::query_scalar(sqlx::AssertSqlSafe(format!(
        "SELECT COUNT(*) FROM {table} WHERE sequence_id = $1"
    )))
    .bind(sequence_id)
    .fetch_one(pool)
    .await?;
    Ok((rows, total))
}

pub async fn list_radar_scans(
    pool: &DbPool,
    sequence_id: i64,
    offset: i64,
    limit: i64,
) -> Result<(Vec<RadarScanRow>, i64)> {
    page_by_idx(pool, SCAN_COLS, "radar_scans", sequence_id, offset, limit).await
}

pub async fn get_radar_scan(pool: &DbPool, id: i64) -> Result<RadarScanRow> {
    sqlx::query_as(sqlx::AssertSqlSafe(format!("{SCAN_COLS} WHERE id = $1")))
        .bind(id)
        .fetch_optional(pool)
        .await?
        .ok_or(Error::NotFound {
            what: "radar scan",
            id: id.to_string(),
        })
}

/// One lidar frame as listed by the API.
#[derive(Debug, Clone, FromRow, Serialize)]
pub struct LidarFrameRow {
    pub id: i64,
    pub sequence_id: i64,
    pub idx: i64,
    pub timestamp_us: i64,
    pub file_id: i64,
    pub num_points: i64,
}

pub async fn insert_lidar_frame(
    conn: &mut DbConn,
    sequence_id: i64,
    idx: i64,
    timestamp_us: i64,
    file_id: i64,
    num_points: i64,
) -> Result<i64> {
    Ok(sqlx::query_scalar(
        "INSERT INTO lidar_frames (sequence_id, idx, timestamp_us, file_id, num_points) VALUES ($1, $2, $3, $4, $5) RETURNING id",
    )
    .bind(sequence_id)
    .bind(idx)
    .bind(timestamp_us)
    .bind(file_id)
    .bind(num_points)
    .fetch_one(&mut *conn)
    .await?)
}

const FRAME_COLS: &str =
    "SELECT id, sequence_id, idx, timestamp_us, file_id, num_points FROM lidar_frames";

pub async fn list_lidar_frames(
    pool: &DbPool,
    sequence_id: i64,
    offset: i64,
    limit: i64,
) -> Result<(Vec<LidarFrameRow>, i64)> {
    page_by_idx(pool, FRAME_COLS, "lidar_frames", sequence_id, offset, limit).await
}

pub async fn get_lidar_frame(pool: &DbPool, id: i64) -> Result<LidarFrameRow> {
    sqlx::query_as(sqlx::AssertSqlSafe(format!("{FRAME_COLS} WHERE id = $1")))
        .bind(id)
        .fetch_optional(pool)
        .await?
        .ok_or(Error::NotFound {
            what: "lidar frame",
            id: id.to_string(),
        })
}

/// Timestamps of all lidar frames of a sequence (for validating detections).
pub async fn lidar_frame_timestamps(conn: &mut DbConn, sequence_id: i64) -> Result<Vec<i64>> {
    Ok(sqlx::query_scalar(
        "SELECT timestamp_us FROM lidar_frames WHERE sequence_id = $1 ORDER BY timestamp_us",
    )
    .bind(sequence_id)
    .fetch_all(&mut *conn)
    .await?)
}

/// Timestamps of all radar scans of a sequence (for validating imports).
pub async fn radar_scan_timestamps(conn: &mut DbConn, sequence_id: i64) -> Result<Vec<i64>> {
    Ok(sqlx::query_scalar(
        "SELECT timestamp_us FROM radar_scans WHERE sequence_id = $1 ORDER BY timestamp_us",
    )
    .bind(sequence_id)
    .fetch_all(&mut *conn)
    .await?)
}

/// A detection set as listed.
#[derive(Debug, Clone, FromRow, Serialize)]
pub struct DetectionSetRow {
    pub id: i64,
    pub sequence_id: i64,
    pub view: String,
    pub num_boxes: i64,
    pub created_us: i64,
}

/// Rows per multi-row `INSERT` of detections: 12 bound values a row, far
/// below SQLite's 32,766 variables a statement.
const DETECTION_INSERT_CHUNK: usize = 256;

/// Store one detector view: `frames` are (lidar frame timestamp, boxes).
/// Runs on the caller's connection (normally inside its transaction); a
/// view that exists for the sequence already is [`Error::Conflict`]. The
/// caller validates the boxes (ingest through the label-file parser, the
/// API in `POST /sequences/{id}/detections`).
pub async fn insert_detection_set(
    conn: &mut DbConn,
    sequence_id: i64,
    view: &str,
    frames: &[(i64, Vec<BoreasLabel>)],
    created_us: i64,
) -> Result<i64> {
    let num_boxes: usize = frames.iter().map(|(_, b)| b.len()).sum();
    let id: i64 = sqlx::query_scalar(
        "INSERT INTO detection_sets (sequence_id, view, num_boxes, created_us) VALUES ($1, $2, $3, $4) RETURNING id",
    )
    .bind(sequence_id)
    .bind(view)
    .bind(num_boxes as i64)
    .bind(created_us)
    .fetch_one(&mut *conn)
    .await
    .map_err(|e| match &e {
        sqlx::Error::Database(d) if d.is_unique_violation() => {
            Error::Conflict(format!("detection view {view:?} already exists for sequence {sequence_id}"))
        }
        _ => Error::Db(e),
    })?;
    // Multi-row inserts: one statement per chunk instead of one per box
    // (the statement text of a full chunk is the same each time, so it is
    // prepared once).
    let rows: Vec<(i64, &BoreasLabel)> = frames
        .iter()
        .flat_map(|(t_us, boxes)| boxes.iter().map(move |b| (*t_us, b)))
        .collect();
    let backend = crate::Backend::of_conn(conn);
    for chunk in rows.chunks(DETECTION_INSERT_CHUNK) {
        let sql = format!(
            "INSERT INTO detections (detection_set_id, frame_timestamp_us, class, x, y, z, l, w, h, yaw, score, num_points) {}",
            crate::values_placeholders(backend, chunk.len(), 12)
        );
        let mut q = sqlx::query(sqlx::AssertSqlSafe(sql));
        for (t_us, b) in chunk {
            q = q
                .bind(id)
                .bind(*t_us)
                .bind(b.class.as_str())
                .bind(b.x)
                .bind(b.y)
                .bind(b.z)
                .bind(b.l)
                .bind(b.w)
                .bind(b.h)
                .bind(b.rotation_z)
                .bind(b.score.unwrap_or(1.0))
                .bind(b.num_points.map(|n| n as i64));
        }
        q.execute(&mut *conn).await?;
    }
    Ok(id)
}

/// One detection set by id.
pub async fn get_detection_set(pool: &DbPool, id: i64) -> Result<DetectionSetRow> {
    sqlx::query_as(
        "SELECT id, sequence_id, view, num_boxes, created_us FROM detection_sets WHERE id = $1",
    )
    .bind(id)
    .fetch_optional(pool)
    .await?
    .ok_or(Error::NotFound {
        what: "detection set",
        id: id.to_string(),
    })
}

pub async fn list_detection_sets(pool: &DbPool, sequence_id: i64) -> Result<Vec<DetectionSetRow>> {
    Ok(sqlx::query_as(
        "SELECT id, sequence_id, view, num_boxes, created_us FROM detection_sets WHERE sequence_id = $1 ORDER BY view",
    )
    .bind(sequence_id)
    .fetch_all(pool)
    .await?)
}

/// One stored detection (lidar frame, Boreas convention) with its view.
#[derive(Debug, Clone, FromRow)]
pub struct DetectionRow {
    pub view: String,
    pub frame_timestamp_us: i64,
    pub class: String,
    pub x: f64,
    pub y: f64,
    pub z: f64,
    pub l: f64,
    pub w: f64,
    pub h: f64,
    pub yaw: f64,
    pub score: f64,
}

/// Every detection of every view of a sequence, by view then frame.
pub async fn load_detections(pool: &DbPool, sequence_id: i64) -> Result<Vec<DetectionRow>> {
    Ok(sqlx::query_as(
        "SELECT s.view, d.frame_timestamp_us, d.class, d.x, d.y, d.z, d.l, d.w, d.h, d.yaw, d.score \
         FROM detections d JOIN detection_sets s ON s.id = d.detection_set_id \
         WHERE s.sequence_id = $1 ORDER BY s.view, d.frame_timestamp_us",
    )
    .bind(sequence_id)
    .fetch_all(pool)
    .await?)
}

/// The radar scan of `sequence_id` with file timestamp `timestamp_us`, if any.
pub async fn radar_scan_at(
    pool: &DbPool,
    sequence_id: i64,
    timestamp_us: i64,
) -> Result<Option<RadarScanRow>> {
    Ok(sqlx::query_as(sqlx::AssertSqlSafe(format!(
        "{SCAN_COLS} WHERE sequence_id = $1 AND timestamp_us = $2"
    )))
    .bind(sequence_id)
    .bind(timestamp_us)
    .fetch_optional(pool)
    .await?)
}

/// The radar scans of `sequence_id` with timestamps in `[first_us, last_us]`, in time order.
pub async fn radar_scans_between(
    pool: &DbPool,
    sequence_id: i64,
    first_us: i64,
    last_us: i64,
) -> Result<Vec<RadarScanRow>> {
    Ok(sqlx::query_as(sqlx::AssertSqlSafe(format!(
        "{SCAN_COLS} WHERE sequence_id = $1 AND timestamp_us BETWEEN $2 AND $3 ORDER BY timestamp_us"
    )))
    .bind(sequence_id)
    .bind(first_us)
    .bind(last_us)
    .fetch_all(pool)
    .await?)
}

/// Whether `sequence_id` has a lidar frame at `timestamp_us`.
pub async fn has_lidar_frame_at(
    pool: &DbPool,
    sequence_id: i64,
    timestamp_us: i64,
) -> Result<bool> {
    Ok(sqlx::query_scalar::<_, i64>(
        "SELECT COUNT(*) FROM lidar_frames WHERE sequence_id = $1 AND timestamp_us = $2",
    )
    .bind(sequence_id)
    .bind(timestamp_us)
    .fetch_one(pool)
    .await?
        > 0)
}
