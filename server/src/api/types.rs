//! Request and response bodies of every route, with their OpenAPI schemas.
//!
//! Store and core types carry no schema (those crates know nothing of HTTP);
//! each is mirrored here by a DTO with a `From` (or, where a stored string
//! must parse, `TryFrom`) conversion, so a field added below shows up in
//! `openapi.json` and a field renamed below breaks the build here rather
//! than a client.

use radlab_core::labels::{
    DopplerEstimate, EgoVelocity, LabelBox, LabelDocument, LabelFrame, LabelScan,
};
use radlab_store::evaluations::EvaluationRow;
use radlab_store::jobs::Job;
use radlab_store::labels::LabelVersion;
use radlab_store::runs::Run;
use radlab_store::schedules::{Fire, Schedule};
use radlab_store::sequences::{
    CalibrationRecord, DetectionSetRow, LidarFrameRow, RadarScanRow, SequenceCounts,
};
use radlab_workers::diff::{Moved, OneSided, VersionDiff};
use serde::{Deserialize, Serialize};
use serde_json::Value;
use utoipa::ToSchema;

use crate::error::{ApiError, ApiResult};

/// `{"items": [...], "total": N}` lists, one named type per item type.
macro_rules! list_type {
    ($name:ident, $item:ty, $doc:literal) => {
        #[doc = $doc]
        #[derive(Debug, Serialize, ToSchema)]
        pub struct $name {
            pub items: Vec<$item>,
            /// All items of the list (the page is `items`).
            pub total: i64,
        }
    };
}
pub(crate) use list_type;

// ---------------------------------------------------------------- health

/// `GET /health`.
#[derive(Debug, Serialize, ToSchema)]
pub struct Health {
    /// `ok` when the database answers and takes writes; `degraded` when it
    /// answers reads but refuses writes (read-only or locked): still 200.
    pub status: HealthStatus,
    /// The code version of this build.
    pub version: String,
    pub database: HealthDatabase,
}

/// The server's state as `/health` reports it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum HealthStatus {
    Ok,
    Degraded,
}

/// What `/health` found of the database.
#[derive(Debug, Serialize, Deserialize, ToSchema)]
pub struct HealthDatabase {
    /// The write lock could be taken within a second (nothing is written).
    pub writable: bool,
}

// ---------------------------------------------------------------- jobs

/// A job's status (the store's one list of statuses).
pub use radlab_store::jobs::JobStatus as JobStatusDto;

/// A job (the contract's job shape plus more).
#[derive(Debug, Serialize, ToSchema)]
pub struct JobDto {
    pub id: i64,
    /// The job kind (`ingest`, `fuse`, `track`, ...).
    pub kind: String,
    pub sequence_id: Option<i64>,
    /// The job's parameters as validated when it was queued.
    #[schema(value_type = Object)]
    pub params: Value,
    pub status: JobStatusDto,
    pub priority: i64,
    /// 0..=1.
    pub progress: f64,
    pub message: String,
    pub attempts: i64,
    pub max_attempts: i64,
    /// What the job produced, once it succeeded.
    #[schema(value_type = Option<Object>)]
    pub result: Option<Value>,
    pub error: Option<String>,
    pub idempotency_key: Option<String>,
    pub lease_owner: Option<String>,
    /// The label run this job belongs to, if any.
    pub run_id: Option<i64>,
    pub created_us: i64,
    pub started_us: Option<i64>,
    pub finished_us: Option<i64>,
}

impl TryFrom<Job> for JobDto {
    type Error = ApiError;
    fn try_from(j: Job) -> ApiResult<Self> {
        let params = serde_json::from_str(&j.params).map_err(|e| {
            ApiError::internal(format!("job {}: stored params are not JSON: {e}", j.id))
        })?;
        let result = match &j.result {
            None => None,
            Some(r) => Some(serde_json::from_str(r).map_err(|e| {
                ApiError::internal(format!("job {}: stored result is not JSON: {e}", j.id))
            })?),
        };
        let status = j.status;
        Ok(JobDto {
            id: j.id,
            kind: j.kind,
            sequence_id: j.sequence_id,
            params,
            status,
            priority: j.priority,
            progress: j.progress,
            message: j.message,
            attempts: j.attempts,
            max_attempts: j.max_attempts,
            result,
            error: j.error,
            idempotency_key: j.idempotency_key,
            lease_owner: j.lease_owner,
            run_id: j.run_id,
            created_us: j.created_us,
            started_us: j.started_us,
            finished_us: j.finished_us,
        })
    }
}

/// Converts a list of store values.
pub fn try_all<A, B: TryFrom<A, Error = ApiError>>(v: Vec<A>) -> ApiResult<Vec<B>> {
    v.into_iter().map(B::try_from).collect()
}

list_type!(JobList, JobDto, "`GET /jobs`: newest first.");

/// One server-sent event of `GET /jobs/{id}/events`, as an SSE reader
/// parses it (the stream is made of these; comment lines keep it alive).
#[derive(Debug, Serialize, ToSchema)]
pub struct JobEventDto {
    pub event: JobEventKind,
    /// `job`: the job (schema JobDto) as JSON text; `error`: why the job
    /// could not be read.
    pub data: String,
}

/// `job`: the job changed (sent first, then on each change, until it
/// ends); `error`: the job could not be read (the stream ends).
#[derive(Debug, Clone, Copy, Serialize, ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum JobEventKind {
    Job,
    Error,
}

/// Body of `POST /jobs`.
#[derive(Debug, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct CreateJob {
    /// A job kind of the registry (`ingest`, `fuse`, `track`, `refine`,
    /// `transfer`, `doppler`, `ego-doppler`, `evaluate`, ...).
    pub kind: String,
    pub sequence_id: Option<i64>,
    /// The kind's parameters (checked against the kind; an unknown key is a 400).
    #[serde(default)]
    #[schema(value_type = Option<Object>)]
    pub params: Value,
    pub idempotency_key: Option<String>,
    pub priority: Option<i64>,
    /// Job ids that must succeed first; one that fails fails this job.
    #[serde(default)]
    pub depends_on: Vec<i64>,
    /// Attempts before the job fails for good (1..=100, default 3).
    pub max_attempts: Option<i64>,
}

/// Query of `GET /jobs`.
#[derive(Debug, Deserialize, utoipa::IntoParams)]
#[serde(deny_unknown_fields)]
#[into_params(parameter_in = Query)]
pub struct JobsQuery {
    /// Only jobs of this status.
    pub status: Option<JobStatusDto>,
    /// Items skipped (default 0).
    pub offset: Option<i64>,
    /// Items answered, 1..=10000 (default 100).
    pub limit: Option<i64>,
}

// ---------------------------------------------------------------- sequences

/// Body of `POST /sequences`.
#[derive(Debug, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct CreateSequence {
    /// The sequence directory, below one of the allowed ingest roots.
    pub path: String,
    pub name: Option<String>,
    /// Copy the files into radlab's blob store (default: serve in place).
    #[serde(default)]
    pub copy: bool,
    pub idempotency_key: Option<String>,
}

/// `POST /sequences`: 202, the ingest job.
#[derive(Debug, Serialize, ToSchema)]
pub struct IngestAccepted {
    pub job_id: i64,
    /// Null until the ingest succeeded (then also in the job's result).
    pub sequence_id: Option<i64>,
    pub job: JobDto,
}

/// What a sequence holds.
#[derive(Debug, Serialize, ToSchema)]
pub struct SequenceCountsDto {
    pub radar_scans: i64,
    pub lidar_frames: i64,
    pub detection_sets: i64,
    pub label_versions: i64,
}

impl From<SequenceCounts> for SequenceCountsDto {
    fn from(c: SequenceCounts) -> Self {
        SequenceCountsDto {
            radar_scans: c.radar_scans,
            lidar_frames: c.lidar_frames,
            detection_sets: c.detection_sets,
            label_versions: c.label_versions,
        }
    }
}

/// A sequence's calibration.
#[allow(non_snake_case)]
#[derive(Debug, Serialize, ToSchema)]
pub struct CalibrationDto {
    /// 4x4 row-major, maps lidar-frame points into the Applanix frame.
    pub T_applanix_lidar: Vec<f64>,
    /// 4x4 row-major, maps lidar-frame points into the radar frame.
    pub T_radar_lidar: Vec<f64>,
    /// Range offset added to every radar bin, m.
    pub radar_offset_m: f64,
    /// Doppler range-shift coefficient beta, s.
    pub radar_doppler_beta_s: f64,
    pub wheel_radius_m: f64,
}

impl From<CalibrationRecord> for CalibrationDto {
    fn from(c: CalibrationRecord) -> Self {
        CalibrationDto {
            T_applanix_lidar: c.T_applanix_lidar.to_vec(),
            T_radar_lidar: c.T_radar_lidar.to_vec(),
            radar_offset_m: c.radar_offset_m,
            radar_doppler_beta_s: c.radar_doppler_beta_s,
            wheel_radius_m: c.wheel_radius_m,
        }
    }
}

/// A sequence: counts, time span, calibration.
#[derive(Debug, Serialize, ToSchema)]
pub struct SequenceDto {
    pub id: i64,
    pub name: String,
    /// The directory it was ingested from (relative names of its files are
    /// below it).
    pub path: String,
    /// Whether radlab holds its own copy of the files.
    pub copied: bool,
    pub start_us: Option<i64>,
    pub end_us: Option<i64>,
    pub duration_s: Option<f64>,
    pub created_us: i64,
    /// The drive's route (datasets split per route); null: unknown.
    pub route: Option<String>,
    /// The drive's weather; null: unknown.
    pub weather: Option<String>,
    pub counts: SequenceCountsDto,
    pub calibration: CalibrationDto,
}

list_type!(SequenceList, SequenceDto, "`GET /sequences`.");

/// Body of `PATCH /sequences/{id}`: the fields to set (absent: unchanged).
#[derive(Debug, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct SequencePatch {
    /// 1..=128 characters.
    pub route: Option<String>,
    /// 1..=64 characters (clear, fog, dust, rain, snow, ...).
    pub weather: Option<String>,
}

/// `offset` / `limit` of list routes.
#[derive(Debug, Deserialize, Clone, Copy, utoipa::IntoParams)]
#[serde(deny_unknown_fields)]
#[into_params(parameter_in = Query)]
pub struct Page {
    /// Items skipped (default 0).
    pub offset: Option<i64>,
    /// Items answered, 1..=10000 (default 100).
    pub limit: Option<i64>,
}

/// A stored detector view.
#[derive(Debug, Serialize, ToSchema)]
pub struct DetectionSetDto {
    pub id: i64,
    pub sequence_id: i64,
    pub view: String,
    pub num_boxes: i64,
    pub created_us: i64,
}

impl From<DetectionSetRow> for DetectionSetDto {
    fn from(r: DetectionSetRow) -> Self {
        DetectionSetDto {
            id: r.id,
            sequence_id: r.sequence_id,
            view: r.view,
            num_boxes: r.num_boxes,
            created_us: r.created_us,
        }
    }
}

list_type!(
    DetectionSetList,
    DetectionSetDto,
    "`GET /sequences/{id}/detection-sets`."
);

/// One box of a detections body (lidar frame, Boreas label convention:
/// length axis (cos yaw, -sin yaw)). Other radlab-json box keys are
/// accepted and ignored.
#[derive(Debug, Serialize, Deserialize, ToSchema)]
pub struct DetectionBoxIn {
    /// Car, Pedestrian, Cyclist or Misc.
    pub class: String,
    pub x: f64,
    pub y: f64,
    pub z: f64,
    /// > 0, m.
    pub l: f64,
    /// > 0, m.
    pub w: f64,
    /// > 0, m.
    pub h: f64,
    pub yaw: f64,
    /// In [0, 1].
    pub score: f64,
    pub num_points: Option<u32>,
    pub track_id: Option<String>,
    pub vx: Option<f64>,
    pub vy: Option<f64>,
    pub t_us: Option<i64>,
}

/// One lidar frame of a detections body.
#[derive(Debug, Serialize, Deserialize, ToSchema)]
pub struct DetectionFrameIn {
    /// A lidar frame timestamp of the sequence, each given once.
    pub timestamp_us: i64,
    pub boxes: Vec<DetectionBoxIn>,
}

/// Body of `POST /sequences/{id}/detections`: one detector view.
#[derive(Debug, Serialize, Deserialize, ToSchema)]
pub struct DetectionUploadIn {
    /// `[A-Za-z0-9._-]+`, not only dots.
    pub view: String,
    pub frames: Vec<DetectionFrameIn>,
}

// ---------------------------------------------------------------- sensors

/// A radar scan.
#[derive(Debug, Serialize, ToSchema)]
pub struct RadarScanDto {
    pub id: i64,
    pub sequence_id: i64,
    /// Index in the sequence, from 0.
    pub idx: i64,
    pub timestamp_us: i64,
    pub file_id: i64,
    pub num_azimuths: i64,
    pub num_bins: i64,
    pub resolution_m: f64,
    pub first_row_us: i64,
    pub last_row_us: i64,
}

impl From<RadarScanRow> for RadarScanDto {
    fn from(r: RadarScanRow) -> Self {
        RadarScanDto {
            id: r.id,
            sequence_id: r.sequence_id,
            idx: r.idx,
            timestamp_us: r.timestamp_us,
            file_id: r.file_id,
            num_azimuths: r.num_azimuths,
            num_bins: r.num_bins,
            resolution_m: r.resolution_m,
            first_row_us: r.first_row_us,
            last_row_us: r.last_row_us,
        }
    }
}

list_type!(
    RadarScanList,
    RadarScanDto,
    "`GET /sequences/{id}/radar-scans`: offset is the scan index."
);

/// `GET /radar-scans/{id}`: the scan with its neighbours.
#[derive(Debug, Serialize, ToSchema)]
pub struct RadarScanDetail {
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
    pub prev_id: Option<i64>,
    pub next_id: Option<i64>,
    /// Scans of the sequence.
    pub total: i64,
}

/// A lidar frame.
#[derive(Debug, Serialize, ToSchema)]
pub struct LidarFrameDto {
    pub id: i64,
    pub sequence_id: i64,
    pub idx: i64,
    pub timestamp_us: i64,
    pub file_id: i64,
    pub num_points: i64,
}

impl From<LidarFrameRow> for LidarFrameDto {
    fn from(r: LidarFrameRow) -> Self {
        LidarFrameDto {
            id: r.id,
            sequence_id: r.sequence_id,
            idx: r.idx,
            timestamp_us: r.timestamp_us,
            file_id: r.file_id,
            num_points: r.num_points,
        }
    }
}

list_type!(
    LidarFrameList,
    LidarFrameDto,
    "`GET /sequences/{id}/lidar-frames`: offset is the frame index."
);

/// Which ego velocity an undistorted image uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum UndistortSource {
    /// The scan as recorded (`raw` is an alias).
    #[serde(alias = "raw")]
    None,
    /// The scan's Doppler ego-velocity estimate (ego-doppler job).
    Estimated,
    /// The GNSS-INS radar pose's body velocity.
    Groundtruth,
}

/// Query of `polar.png`.
#[derive(Debug, Deserialize, utoipa::IntoParams)]
#[serde(deny_unknown_fields)]
#[into_params(parameter_in = Query)]
pub struct PolarQuery {
    /// none (default): the file exactly as ingested; estimated|groundtruth:
    /// the undistorted polar scan (Doppler range correction and motion
    /// distortion, every azimuth at the scan time) re-encoded in the same
    /// RAS6 layout with its metadata columns.
    pub undistort: Option<UndistortSource>,
}

/// Query of `cartesian.png`.
#[derive(Debug, Deserialize, utoipa::IntoParams)]
#[serde(deny_unknown_fields)]
#[into_params(parameter_in = Query)]
pub struct CartesianQuery {
    /// none (default): the raw scan; estimated: Doppler range correction and
    /// motion distortion removed with the scan's Doppler ego-velocity
    /// estimate (409 before the ego-doppler job ran); groundtruth: the same
    /// with the GNSS-INS radar velocity.
    pub undistort: Option<UndistortSource>,
    /// Metres per pixel in [0.01, 5], default 0.2384.
    pub resolution_m: Option<f64>,
    /// 16..=4096, default 640.
    pub width_px: Option<usize>,
}

/// `points` output format.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum PointsFormat {
    Binary,
    Json,
}

/// Query of `GET /lidar-frames/{id}/points`.
#[derive(Debug, Deserialize, utoipa::IntoParams)]
#[serde(deny_unknown_fields)]
#[into_params(parameter_in = Query)]
pub struct PointsQuery {
    /// binary (default) or json.
    pub format: Option<PointsFormat>,
    /// false (default): points as recorded, each in the lidar frame of its
    /// own firing time; true: deskewed to the frame's mid timestamp with the
    /// constant body-rate model.
    pub deskew: Option<bool>,
    /// 1..=10, default 1: also accumulate the previous sweeps-1 frames into
    /// this frame's lidar frame through the lidar poses.
    pub sweeps: Option<usize>,
}

/// One frame that contributed points.
#[derive(Debug, Serialize, ToSchema)]
pub struct PointSource {
    pub frame_id: i64,
    pub timestamp_us: i64,
    pub num_points: usize,
}

/// `GET /lidar-frames/{id}/points?format=json`.
#[derive(Debug, Serialize, ToSchema)]
pub struct PointsJson {
    pub frame_id: i64,
    pub timestamp_us: i64,
    pub deskewed: bool,
    /// Sweeps actually used (fewer at the start of a sequence).
    pub sweeps: usize,
    pub sweeps_requested: usize,
    pub num_points: usize,
    /// This frame first, then the previous frames newest first.
    pub sources: Vec<PointSource>,
    /// The names of each point's values: x, y, z, intensity, laser_id, t_s.
    pub fields: Vec<String>,
    /// Points in this frame's lidar frame, m; t_s relative to this frame's
    /// timestamp, s.
    #[schema(value_type = Vec<Vec<f32>>)]
    pub points: Vec<[f32; 6]>,
}

/// One scan's Doppler ego velocity (radar frame: x forward, y right, m/s).
#[derive(Debug, Serialize, ToSchema)]
pub struct EgoVelocityDto {
    pub radar_scan_id: i64,
    pub timestamp_us: i64,
    /// Null when the estimator rejected the scan.
    pub vx: Option<f64>,
    pub vy: Option<f64>,
    pub inliers: i64,
    pub measurements: i64,
    pub method: String,
    pub job_id: Option<i64>,
}

impl From<radlab_store::ego::EgoVelocityRow> for EgoVelocityDto {
    fn from(r: radlab_store::ego::EgoVelocityRow) -> Self {
        EgoVelocityDto {
            radar_scan_id: r.radar_scan_id,
            timestamp_us: r.timestamp_us,
            vx: r.vx_mps,
            vy: r.vy_mps,
            inliers: r.inliers,
            measurements: r.measurements,
            method: r.method,
            job_id: r.job_id,
        }
    }
}

list_type!(
    EgoVelocityList,
    EgoVelocityDto,
    "`GET /sequences/{id}/ego-velocities`: total 0 until the ego-doppler job ran."
);

// ---------------------------------------------------------------- labels

/// Which sensor frame boxes are expressed in.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum LabelFrameDto {
    /// x forward, y right, z down; yaw from +x toward +y.
    Radar,
    /// Boreas label convention: length axis (cos yaw, -sin yaw).
    Lidar,
}

impl From<LabelFrame> for LabelFrameDto {
    fn from(f: LabelFrame) -> Self {
        match f {
            LabelFrame::Radar => LabelFrameDto::Radar,
            LabelFrame::Lidar => LabelFrameDto::Lidar,
        }
    }
}

/// The per-box result of the Doppler velocity stage.
#[derive(Debug, Serialize, Deserialize, ToSchema)]
pub struct DopplerEstimateDto {
    /// Signed longitudinal speed, m/s; null when the estimator rejected the box.
    pub v_long: Option<f64>,
    pub pairs_used: u32,
    pub pairs_total: u32,
}

impl From<DopplerEstimate> for DopplerEstimateDto {
    fn from(d: DopplerEstimate) -> Self {
        DopplerEstimateDto {
            v_long: d.v_long,
            pairs_used: d.pairs_used,
            pairs_total: d.pairs_total,
        }
    }
}

/// One radlab-json box. Velocities are absolute (over ground), in the axes
/// of the document's frame at the box's own time `t_us`. (Parsed only as
/// the box of an edit, where an unknown key is refused; imports read the
/// document with the core parser, which keeps and ignores unknown keys.)
#[derive(Debug, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct LabelBoxDto {
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub track_id: Option<String>,
    pub class: String,
    pub x: f64,
    pub y: f64,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub z: Option<f64>,
    pub yaw: f64,
    pub l: f64,
    pub w: f64,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub h: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub vx: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub vy: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub score: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub t_us: Option<i64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub doppler: Option<DopplerEstimateDto>,
    /// auto, manual, interpolated or proposal.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub source: Option<String>,
    /// Stable id within a version lineage.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub box_id: Option<String>,
    /// An annotator's keyframe.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub keyframe: Option<bool>,
}

impl From<LabelBox> for LabelBoxDto {
    fn from(b: LabelBox) -> Self {
        LabelBoxDto {
            track_id: b.track_id,
            class: b.class,
            x: b.x,
            y: b.y,
            z: b.z,
            yaw: b.yaw,
            l: b.l,
            w: b.w,
            h: b.h,
            vx: b.vx,
            vy: b.vy,
            score: b.score,
            t_us: b.t_us,
            doppler: b.doppler.map(Into::into),
            source: b.source,
            box_id: b.box_id,
            keyframe: b.keyframe,
        }
    }
}

/// Radar ego velocity of a scan, radar frame, m/s.
#[derive(Debug, Serialize, Deserialize, ToSchema)]
pub struct ScanEgoDto {
    pub vx: f64,
    pub vy: f64,
}

impl From<EgoVelocity> for ScanEgoDto {
    fn from(e: EgoVelocity) -> Self {
        ScanEgoDto { vx: e.vx, vy: e.vy }
    }
}

/// The boxes of one radar scan or lidar frame.
#[derive(Debug, Serialize, Deserialize, ToSchema)]
pub struct LabelScanDto {
    /// The scan's (or lidar frame's) file timestamp, us.
    pub timestamp_us: i64,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ego: Option<ScanEgoDto>,
    pub boxes: Vec<LabelBoxDto>,
}

impl From<LabelScan> for LabelScanDto {
    fn from(s: LabelScan) -> Self {
        LabelScanDto {
            timestamp_us: s.timestamp_us,
            ego: s.ego.map(Into::into),
            boxes: s.boxes.into_iter().map(Into::into).collect(),
        }
    }
}

/// A radlab-json v1 document (the body of label imports and exports;
/// mirrors `radlab_core::labels::LabelDocument`). Unknown keys are kept
/// and ignored on import.
#[derive(Debug, Serialize, Deserialize, ToSchema)]
pub struct LabelDocumentDto {
    /// `radlab-json`.
    pub format: String,
    /// 1.
    pub version: u32,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sequence: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub label_version_id: Option<i64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub kind: Option<String>,
    pub frame: LabelFrameDto,
    pub scans: Vec<LabelScanDto>,
}

impl From<LabelDocument> for LabelDocumentDto {
    fn from(d: LabelDocument) -> Self {
        LabelDocumentDto {
            format: d.format,
            version: d.version,
            sequence: d.sequence,
            label_version_id: d.label_version_id,
            kind: d.kind,
            frame: d.frame.into(),
            scans: d.scans.into_iter().map(Into::into).collect(),
        }
    }
}

/// A label version (the contract's shape plus more).
#[derive(Debug, Serialize, ToSchema)]
pub struct LabelVersionDto {
    pub id: i64,
    /// The version kind (`lidar-reference`, `radar`, `predictions`, ...).
    pub kind: radlab_store::labels::VersionKind,
    pub sequence_id: i64,
    pub frame: LabelFrameDto,
    pub parents: Vec<i64>,
    pub job_id: Option<i64>,
    /// Provenance: how the version was made.
    #[schema(value_type = Object)]
    pub params: Value,
    pub code_version: String,
    pub creator: String,
    pub created_us: i64,
    /// Summary counts (scans, boxes, per class).
    #[schema(value_type = Object)]
    pub stats: Value,
    /// `draft` (editable: PATCH its scans) or `published` (immutable).
    pub state: radlab_store::labels::EditState,
    pub published_us: Option<i64>,
}

impl From<LabelVersion> for LabelVersionDto {
    fn from(v: LabelVersion) -> Self {
        LabelVersionDto {
            id: v.id,
            kind: v.kind,
            sequence_id: v.sequence_id,
            frame: v.frame.into(),
            parents: v.parents,
            job_id: v.job_id,
            params: v.params,
            code_version: v.code_version,
            creator: v.creator,
            created_us: v.created_us,
            stats: v.stats,
            state: v.edit_state,
            published_us: v.published_us,
        }
    }
}

list_type!(
    LabelVersionList,
    LabelVersionDto,
    "`GET /sequences/{id}/label-versions`."
);

/// An export format and a radar image condition (the workers' types).
pub use radlab_workers::export::{ExportFormat, ImageCondition};

/// Query of `GET /label-versions/{id}/export`.
#[derive(Debug, Deserialize, utoipa::IntoParams)]
#[serde(deny_unknown_fields)]
#[into_params(parameter_in = Query)]
pub struct ExportQuery {
    /// radlab-json (default), ndjson, boreas, radiate, kitti, coco or mcap.
    /// Folder formats (boreas, radiate, kitti, coco) are answered as a tar.
    pub format: Option<ExportFormat>,
    /// Radar image condition of image-carrying formats (default raw).
    pub image: Option<ImageCondition>,
    /// Scans per sample, 1..=16 (default 1).
    pub frames: Option<usize>,
    /// Cartesian pixel size, m (default 0.173611).
    pub resolution_m: Option<f64>,
    /// Cartesian image width, px (default 1152).
    pub width_px: Option<usize>,
}

/// Query of `POST /sequences/{id}/label-versions`.
#[derive(Debug, Deserialize, utoipa::IntoParams)]
#[serde(deny_unknown_fields)]
#[into_params(parameter_in = Query)]
pub struct ImportQuery {
    /// A label version kind; default: the document's kind, else predictions.
    pub kind: Option<String>,
}

/// Query of `GET /radar-scans/{id}/boxes`.
#[derive(Debug, Deserialize, utoipa::IntoParams)]
#[serde(deny_unknown_fields)]
#[into_params(parameter_in = Query)]
pub struct ScanBoxesQuery {
    /// The label version (of this scan's sequence).
    pub version: i64,
    /// Largest time gap to a lidar frame for lidar-frame versions, ms
    /// (finite, >= 0; default 100).
    pub max_gap_ms: Option<f64>,
}

/// `GET /radar-scans/{id}/boxes`: a version's boxes in this scan's radar frame.
#[derive(Debug, Serialize, ToSchema)]
pub struct ScanBoxes {
    pub scan_id: i64,
    pub timestamp_us: i64,
    pub version: i64,
    /// Always radar.
    pub frame: LabelFrameDto,
    /// The labelled frame the boxes come from (the scan itself for radar
    /// versions, the nearest lidar frame for lidar versions); null when no
    /// lidar frame is within max_gap_ms.
    pub source_timestamp_us: Option<i64>,
    pub boxes: Vec<LabelBoxDto>,
}

// ---------------------------------------------------------------- diffs

/// Query of the diff.
#[derive(Debug, Deserialize, utoipa::IntoParams)]
#[serde(deny_unknown_fields)]
#[into_params(parameter_in = Query)]
pub struct DiffQuery {
    /// A matched box whose centre moved more than this is `moved` (default 0.1 m).
    pub move_threshold_m: Option<f64>,
    /// Minimum IoU for boxes matched without a common track id, (0, 1] (default 0.1).
    pub min_iou: Option<f64>,
    /// Entries listed per category (default 1000, at most 100000; counts are complete).
    pub max_listed: Option<usize>,
}

/// A box present in only one version.
#[derive(Debug, Serialize, ToSchema)]
pub struct OneSidedDto {
    pub timestamp_us: i64,
    #[serde(rename = "box")]
    pub b: LabelBoxDto,
}

impl From<OneSided> for OneSidedDto {
    fn from(o: OneSided) -> Self {
        OneSidedDto {
            timestamp_us: o.timestamp_us,
            b: o.b.into(),
        }
    }
}

/// A matched pair that moved.
#[derive(Debug, Serialize, ToSchema)]
pub struct MovedDto {
    pub timestamp_us: i64,
    /// `track_id` or `iou`.
    pub matched_by: String,
    pub distance_m: f64,
    pub iou: f64,
    pub from: LabelBoxDto,
    pub to: LabelBoxDto,
}

impl From<Moved> for MovedDto {
    fn from(m: Moved) -> Self {
        MovedDto {
            timestamp_us: m.timestamp_us,
            matched_by: m.matched_by.to_string(),
            distance_m: m.distance_m,
            iou: m.iou,
            from: m.from.into(),
            to: m.to.into(),
        }
    }
}

/// `GET /label-versions/{a}/diff/{b}`.
#[derive(Debug, Serialize, ToSchema)]
pub struct VersionDiffDto {
    pub a: i64,
    pub b: i64,
    pub move_threshold_m: f64,
    pub min_iou: f64,
    pub scans_compared: u64,
    pub num_added: u64,
    pub num_removed: u64,
    pub num_moved: u64,
    pub num_unchanged: u64,
    pub matched_by_track_id: u64,
    pub matched_by_iou: u64,
    pub added: Vec<OneSidedDto>,
    pub removed: Vec<OneSidedDto>,
    pub moved: Vec<MovedDto>,
}

impl VersionDiffDto {
    pub fn new(a: i64, b: i64, move_threshold_m: f64, min_iou: f64, d: VersionDiff) -> Self {
        VersionDiffDto {
            a,
            b,
            move_threshold_m,
            min_iou,
            scans_compared: d.scans_compared,
            num_added: d.num_added,
            num_removed: d.num_removed,
            num_moved: d.num_moved,
            num_unchanged: d.num_unchanged,
            matched_by_track_id: d.matched_by_track_id,
            matched_by_iou: d.matched_by_iou,
            added: d.added.into_iter().map(Into::into).collect(),
            removed: d.removed.into_iter().map(Into::into).collect(),
            moved: d.moved.into_iter().map(Into::into).collect(),
        }
    }
}

// ---------------------------------------------------------------- runs, schedules

/// Body of `POST /sequences/{id}/label-runs` (the body may be empty).
#[derive(Debug, Default, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct CreateRun {
    /// Stage names; default: the pipeline stages available in this build.
    pub stages: Option<Vec<String>>,
    /// Per-stage parameters, keyed by stage name.
    #[serde(default)]
    #[schema(value_type = Option<Object>)]
    pub params: Value,
    pub idempotency_key: Option<String>,
}

/// A label run and its jobs.
#[derive(Debug, Serialize, ToSchema)]
pub struct RunDto {
    pub run_id: i64,
    pub sequence_id: i64,
    pub stages: Vec<String>,
    pub idempotency_key: Option<String>,
    pub schedule_id: Option<i64>,
    pub created_us: i64,
    pub jobs: Vec<JobDto>,
}

impl TryFrom<Run> for RunDto {
    type Error = ApiError;
    fn try_from(r: Run) -> ApiResult<Self> {
        Ok(RunDto {
            run_id: r.run_id,
            sequence_id: r.sequence_id,
            stages: r.stages,
            idempotency_key: r.idempotency_key,
            schedule_id: r.schedule_id,
            created_us: r.created_us,
            jobs: try_all(r.jobs)?,
        })
    }
}

/// A sequence id, or its name.
#[derive(Debug, Deserialize, ToSchema)]
#[serde(untagged)]
pub enum SequenceRef {
    Id(i64),
    Name(String),
}

/// Body of `POST /schedules`.
#[derive(Debug, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct CreateSchedule {
    /// croner syntax, UTC: 5 fields, or 6 with seconds first.
    pub cron: Option<String>,
    /// Sequence ids or names.
    #[serde(default)]
    pub sequences: Vec<SequenceRef>,
    pub stages: Vec<String>,
    /// Per-stage parameters, keyed by stage name.
    #[serde(default)]
    #[schema(value_type = Option<Object>)]
    pub params: Value,
    /// Also relabel a sequence (of `sequences`, or any when empty) when a
    /// new detection set arrives for it.
    #[serde(default)]
    pub on_new_detections: bool,
}

/// A schedule.
#[derive(Debug, Serialize, ToSchema)]
pub struct ScheduleDto {
    pub id: i64,
    pub cron: Option<String>,
    pub on_new_detections: bool,
    pub sequences: Vec<i64>,
    pub stages: Vec<String>,
    #[schema(value_type = Object)]
    pub params: Value,
    /// Fires strictly after this instant are still to come.
    pub cursor_us: i64,
    pub detections_cursor: i64,
    pub created_us: i64,
    /// How many times it fired.
    pub fires: i64,
    pub last_fire_us: Option<i64>,
}

impl From<Schedule> for ScheduleDto {
    fn from(s: Schedule) -> Self {
        ScheduleDto {
            id: s.id,
            cron: s.cron,
            on_new_detections: s.on_new_detections,
            sequences: s.sequences,
            stages: s.stages,
            params: s.params,
            cursor_us: s.cursor_us,
            detections_cursor: s.detections_cursor,
            created_us: s.created_us,
            fires: s.fires,
            last_fire_us: s.last_fire_us,
        }
    }
}

list_type!(ScheduleList, ScheduleDto, "`GET /schedules`.");

/// One fire of a schedule.
#[derive(Debug, Serialize, ToSchema)]
pub struct FireDto {
    pub schedule_id: i64,
    pub fire_key: String,
    pub fire_us: i64,
    pub worker: String,
    /// The run ids it enqueued, as a JSON text.
    pub runs_json: String,
    pub created_us: i64,
}

impl From<Fire> for FireDto {
    fn from(f: Fire) -> Self {
        FireDto {
            schedule_id: f.schedule_id,
            fire_key: f.fire_key,
            fire_us: f.fire_us,
            worker: f.worker,
            runs_json: f.runs_json,
            created_us: f.created_us,
        }
    }
}

/// `GET /schedules/{id}`: the schedule with its fires.
#[derive(Debug, Serialize, ToSchema)]
pub struct ScheduleDetail {
    #[serde(flatten)]
    pub schedule: ScheduleDto,
    pub fire_list: Vec<FireDto>,
}

// ---------------------------------------------------------------- evaluations

/// Which metrics an evaluation computes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum EvaluationKind {
    Detection,
    Tracking,
    Both,
}

impl From<radlab_core::metrics::EvalKind> for EvaluationKind {
    fn from(k: radlab_core::metrics::EvalKind) -> Self {
        use radlab_core::metrics::EvalKind as K;
        match k {
            K::Detection => EvaluationKind::Detection,
            K::Tracking => EvaluationKind::Tracking,
            K::Both => EvaluationKind::Both,
        }
    }
}

/// Body of `POST /evaluations`.
#[derive(Debug, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct CreateEvaluation {
    pub reference_version: i64,
    pub predictions_version: i64,
    /// detection, tracking or both (default).
    pub kind: Option<EvaluationKind>,
    pub idempotency_key: Option<String>,
}

/// An evaluation (its id is its job's id).
#[derive(Debug, Serialize, ToSchema)]
pub struct EvaluationDto {
    pub id: i64,
    pub status: JobStatusDto,
    pub reference_version: i64,
    pub predictions_version: i64,
    pub kind: EvaluationKind,
    /// The metrics object once the job succeeded, else null.
    #[schema(value_type = Option<Object>)]
    pub metrics: Option<Value>,
    pub created_us: i64,
    pub job: JobDto,
}

/// One stored evaluation of a version.
#[derive(Debug, Serialize, ToSchema)]
pub struct EvaluationSummary {
    /// The evaluation's (job's) id.
    pub id: i64,
    pub reference_version: i64,
    pub predictions_version: i64,
    pub kind: String,
    pub created_us: i64,
    #[schema(value_type = Object)]
    pub metrics: Value,
}

impl TryFrom<EvaluationRow> for EvaluationSummary {
    type Error = ApiError;
    fn try_from(r: EvaluationRow) -> ApiResult<Self> {
        let metrics = r.metrics()?;
        Ok(EvaluationSummary {
            id: r.job_id,
            reference_version: r.reference_version,
            predictions_version: r.predictions_version,
            kind: r.kind,
            created_us: r.created_us,
            metrics,
        })
    }
}

list_type!(
    EvaluationList,
    EvaluationSummary,
    "`GET /label-versions/{id}/evaluations`: evaluations with this version on either side."
);
