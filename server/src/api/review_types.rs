//! Request and response bodies of review and annotation (drafts, scan
//! edits, tracks, reviews, comments, Doppler hints), each with a schema.

use radlab_core::annotate::InterpolationMethod;
use radlab_core::labels::{DopplerEstimate, LabelBox};
use radlab_store::review::{BoxChanges, EditAction, EditOp, ReviewState};
use serde::{Deserialize, Deserializer, Serialize};
use utoipa::ToSchema;

use super::types::{DopplerEstimateDto, LabelBoxDto};

impl DopplerEstimateDto {
    fn into_core(self) -> DopplerEstimate {
        DopplerEstimate {
            v_long: self.v_long,
            pairs_used: self.pairs_used,
            pairs_total: self.pairs_total,
            v_long_std: None,
        }
    }
}

impl LabelBoxDto {
    /// The core box.
    pub fn into_core(self) -> LabelBox {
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
            doppler: self.doppler.map(DopplerEstimateDto::into_core),
            source: self.source,
            box_id: self.box_id,
            keyframe: self.keyframe,
        }
    }
}

/// A scan of a label version as an editor sees it: every box carries its
/// `box_id`; `etag` (also the `ETag` header) goes into `If-Match` of the
/// next edit.
#[derive(Debug, Serialize, ToSchema)]
pub struct ScanStateDto {
    pub timestamp_us: i64,
    pub boxes: Vec<LabelBoxDto>,
    pub etag: String,
}

impl From<radlab_store::review::ScanState> for ScanStateDto {
    fn from(s: radlab_store::review::ScanState) -> Self {
        ScanStateDto {
            timestamp_us: s.timestamp_us,
            boxes: s.boxes.into_iter().map(Into::into).collect(),
            etag: s.etag,
        }
    }
}

/// A scan after an edit, with the edit's id (for undo).
#[derive(Debug, Serialize, ToSchema)]
pub struct EditedScanDto {
    pub timestamp_us: i64,
    pub boxes: Vec<LabelBoxDto>,
    pub etag: String,
    pub edit_id: i64,
}

/// 409 `edit_conflict`: the error and the scan as it is now.
#[derive(Debug, Serialize, ToSchema)]
pub struct EditConflictBody {
    pub error: crate::error::ErrorDetail,
    pub current: ScanStateDto,
}

/// A 409 of `PATCH /label-versions/{id}/scans/{timestamp_us}`: an
/// `edit_conflict` carries the current scan state; the other 409s
/// (`version_published`) are the plain error body. (Documented as one of
/// the two: schemathesis found a `version_published` answer that the
/// edit-conflict schema alone, requiring `current`, refused.)
#[derive(Debug, Serialize, ToSchema)]
#[serde(untagged)]
pub enum PatchConflictBody {
    EditConflict(EditConflictBody),
    Other(crate::error::ErrorBody),
}

/// `None` when absent, `Some(None)` for an explicit null.
fn double_option<'de, D: Deserializer<'de>, T: Deserialize<'de>>(
    d: D,
) -> Result<Option<Option<T>>, D::Error> {
    Option::<T>::deserialize(d).map(Some)
}

/// The fields an `update` op changes (all optional; `track_id: null`
/// removes the box from its track).
#[derive(Debug, Default, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct BoxChangesDto {
    pub class: Option<String>,
    pub x: Option<f64>,
    pub y: Option<f64>,
    pub z: Option<f64>,
    pub yaw: Option<f64>,
    pub l: Option<f64>,
    pub w: Option<f64>,
    pub h: Option<f64>,
    pub vx: Option<f64>,
    pub vy: Option<f64>,
    pub score: Option<f64>,
    pub t_us: Option<i64>,
    #[serde(default, deserialize_with = "double_option")]
    #[schema(value_type = Option<String>, nullable)]
    pub track_id: Option<Option<String>>,
    pub keyframe: Option<bool>,
    /// auto, manual, interpolated or proposal.
    pub source: Option<String>,
}

impl From<BoxChangesDto> for BoxChanges {
    fn from(d: BoxChangesDto) -> Self {
        BoxChanges {
            class: d.class,
            x: d.x,
            y: d.y,
            z: d.z,
            yaw: d.yaw,
            l: d.l,
            w: d.w,
            h: d.h,
            vx: d.vx,
            vy: d.vy,
            score: d.score,
            t_us: d.t_us,
            track_id: d.track_id,
            keyframe: d.keyframe,
            source: d.source,
        }
    }
}

/// One operation of a scan edit.
#[derive(Debug, Deserialize, ToSchema)]
#[serde(tag = "op", rename_all = "lowercase", deny_unknown_fields)]
pub enum EditOpDto {
    /// Adds a box (in the version's frame). `box_id` may be given (a client
    /// id, kept); without `t_us` a radar-frame box gets its azimuth-crossing
    /// time from the scan's row timestamps.
    Add {
        #[serde(rename = "box")]
        b: LabelBoxDto,
    },
    /// Changes fields of a box.
    Update { box_id: String, set: BoxChangesDto },
    /// Deletes a box.
    Delete { box_id: String },
}

impl From<EditOpDto> for EditOp {
    fn from(d: EditOpDto) -> Self {
        match d {
            EditOpDto::Add { b } => EditOp::Add {
                r#box: b.into_core(),
            },
            EditOpDto::Update { box_id, set } => EditOp::Update {
                box_id,
                set: set.into(),
            },
            EditOpDto::Delete { box_id } => EditOp::Delete { box_id },
        }
    }
}

/// `PATCH /label-versions/{id}/scans/{timestamp_us}`.
#[derive(Debug, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct PatchBody {
    pub ops: Vec<EditOpDto>,
}

/// One recorded edit. `ops` are the operations as applied (`put` sets a
/// box to a state, used by undo and the track operations).
#[derive(Debug, Serialize, ToSchema)]
pub struct EditRecordDto {
    pub edit_id: i64,
    pub timestamp_us: i64,
    pub user: String,
    pub created_us: i64,
    pub action: EditAction,
    #[schema(value_type = Vec<Object>)]
    pub ops: Vec<EditOp>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub undoes: Option<i64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub undone_by: Option<i64>,
}

impl From<radlab_store::review::EditRecord> for EditRecordDto {
    fn from(r: radlab_store::review::EditRecord) -> Self {
        EditRecordDto {
            edit_id: r.edit_id,
            timestamp_us: r.timestamp_us,
            user: r.user,
            created_us: r.created_us,
            action: r.action,
            ops: r.ops,
            undoes: r.undoes,
            undone_by: r.undone_by,
        }
    }
}

/// `GET /label-versions/{id}/history`: newest first.
#[derive(Debug, Serialize, ToSchema)]
pub struct HistoryList {
    pub items: Vec<EditRecordDto>,
    pub total: i64,
}

/// A box of a track with the timestamp of its scan.
#[derive(Debug, Serialize, ToSchema)]
pub struct TrackBoxDto {
    /// The scan (radar frame) or frame (lidar frame) the box belongs to.
    pub timestamp_us: i64,
    #[serde(flatten)]
    pub b: LabelBoxDto,
}

/// A track's boxes in time order.
#[derive(Debug, Serialize, ToSchema)]
pub struct TrackDto {
    pub track_id: String,
    pub boxes: Vec<TrackBoxDto>,
}

/// How interpolated boxes are computed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, ToSchema)]
#[serde(rename_all = "kebab-case")]
pub enum InterpolationMethodDto {
    /// `gp` with three or more keyframes, else `constant-velocity`.
    Auto,
    /// World-frame straight segments between keyframes, each box at its own t*.
    ConstantVelocity,
    /// The refine stage's WNOA GP through the keyframes, each box at its own t*.
    Gp,
    /// Radar-frame box parameters linear between keyframes at scan
    /// timestamps (the image tools' way; for comparison).
    Linear,
}

impl From<InterpolationMethodDto> for InterpolationMethod {
    fn from(m: InterpolationMethodDto) -> Self {
        match m {
            InterpolationMethodDto::Auto => InterpolationMethod::Auto,
            InterpolationMethodDto::ConstantVelocity => InterpolationMethod::ConstantVelocity,
            InterpolationMethodDto::Gp => InterpolationMethod::Gp,
            InterpolationMethodDto::Linear => InterpolationMethod::Linear,
        }
    }
}

/// `POST .../tracks/{track_id}/interpolate`.
#[derive(Debug, Default, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct InterpolateBody {
    /// Default `auto`.
    pub method: Option<InterpolationMethodDto>,
}

/// `POST .../tracks/{track_id}/split`: boxes at scans >= `from_timestamp_us`
/// move to a new track.
#[derive(Debug, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct SplitBody {
    pub from_timestamp_us: i64,
    /// The new track's id (default: generated).
    pub new_track_id: Option<String>,
}

/// `POST .../tracks/{track_id}/merge`: every box of the track joins `into`.
#[derive(Debug, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct MergeBody {
    pub into: String,
}

/// `PUT .../reviews/{timestamp_us}` and `PUT .../track-reviews/{track_id}`.
#[derive(Debug, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct ReviewBody {
    /// `unreviewed` clears the review.
    pub state: ReviewState,
    pub comment: Option<String>,
}

/// A scan's review.
#[derive(Debug, Serialize, ToSchema)]
pub struct ScanReviewDto {
    pub timestamp_us: i64,
    pub state: ReviewState,
    pub user: String,
    pub updated_us: i64,
    pub comment: Option<String>,
}

/// A track's review.
#[derive(Debug, Serialize, ToSchema)]
pub struct TrackReviewDto {
    pub track_id: String,
    pub state: ReviewState,
    pub user: String,
    pub updated_us: i64,
    pub comment: Option<String>,
}

impl From<radlab_store::review::Review> for ScanReviewDto {
    fn from(r: radlab_store::review::Review) -> Self {
        ScanReviewDto {
            timestamp_us: r.timestamp_us.unwrap_or_default(),
            state: r.state,
            user: r.user,
            updated_us: r.updated_us,
            comment: r.comment,
        }
    }
}

impl From<radlab_store::review::Review> for TrackReviewDto {
    fn from(r: radlab_store::review::Review) -> Self {
        TrackReviewDto {
            track_id: r.track_id.unwrap_or_default(),
            state: r.state,
            user: r.user,
            updated_us: r.updated_us,
            comment: r.comment,
        }
    }
}

/// Counts of a version's scans by review state.
#[derive(Debug, Serialize, ToSchema)]
pub struct ReviewSummaryDto {
    pub accepted: i64,
    pub rejected: i64,
    pub needs_fix: i64,
    pub unreviewed: i64,
}

impl From<radlab_store::review::ReviewSummary> for ReviewSummaryDto {
    fn from(s: radlab_store::review::ReviewSummary) -> Self {
        ReviewSummaryDto {
            accepted: s.accepted,
            rejected: s.rejected,
            needs_fix: s.needs_fix,
            unreviewed: s.unreviewed,
        }
    }
}

/// `GET /label-versions/{id}/reviews`.
#[derive(Debug, Serialize, ToSchema)]
pub struct ScanReviewList {
    pub items: Vec<ScanReviewDto>,
    pub total: i64,
    pub summary: ReviewSummaryDto,
}

/// `GET /label-versions/{id}/track-reviews` (summary: of the scans).
#[derive(Debug, Serialize, ToSchema)]
pub struct TrackReviewList {
    pub items: Vec<TrackReviewDto>,
    pub total: i64,
    pub summary: ReviewSummaryDto,
}

/// `POST /label-versions/{id}/comments`: a comment at point `(x, y)` of a
/// scan (radar frame of that scan; lidar frame for lidar versions),
/// optionally on a box.
#[derive(Debug, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct CommentBody {
    pub timestamp_us: i64,
    pub x: f64,
    pub y: f64,
    pub box_id: Option<String>,
    /// 1 to 4000 characters.
    pub text: String,
}

/// A stored comment.
#[derive(Debug, Serialize, ToSchema)]
pub struct CommentDto {
    pub comment_id: i64,
    pub timestamp_us: i64,
    pub x: f64,
    pub y: f64,
    pub box_id: Option<String>,
    pub text: String,
    pub user: String,
    pub created_us: i64,
}

impl From<radlab_store::review::Comment> for CommentDto {
    fn from(c: radlab_store::review::Comment) -> Self {
        CommentDto {
            comment_id: c.comment_id,
            timestamp_us: c.timestamp_us,
            x: c.x,
            y: c.y,
            box_id: c.box_id,
            text: c.text,
            user: c.user,
            created_us: c.created_us,
        }
    }
}

/// `GET /label-versions/{id}/comments`.
#[derive(Debug, Serialize, ToSchema)]
pub struct CommentList {
    pub items: Vec<CommentDto>,
    pub total: i64,
}

/// Query of `GET /label-versions/{id}/comments`.
#[derive(Debug, Deserialize, utoipa::IntoParams)]
#[serde(deny_unknown_fields)]
#[into_params(parameter_in = Query)]
pub struct CommentsQuery {
    /// Only the comments of this scan.
    pub timestamp_us: Option<i64>,
}

/// A scan of a version in the editor's list.
#[derive(Debug, Serialize, ToSchema)]
pub struct ScanSummaryDto {
    pub timestamp_us: i64,
    pub num_boxes: i64,
    pub review_state: ReviewState,
}

/// `GET /label-versions/{id}/scans`.
#[derive(Debug, Serialize, ToSchema)]
pub struct ScanSummaryList {
    pub items: Vec<ScanSummaryDto>,
    pub total: i64,
}

/// `POST /label-versions/{id}/scans/{timestamp_us}/doppler-hint`: a box
/// being drawn, radar frame.
#[derive(Debug, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct DopplerHintBody {
    pub x: f64,
    pub y: f64,
    pub yaw: f64,
    pub l: f64,
    pub w: f64,
}

/// The per-vehicle Doppler estimate for a drawn box: the signed
/// longitudinal speed over ground along the box's length axis (null when
/// the estimator rejected the box), the pairs used, and the box's t*.
#[derive(Debug, Serialize, ToSchema)]
pub struct DopplerHintDto {
    pub v_long: Option<f64>,
    pub v_long_std: Option<f64>,
    pub pairs_used: u32,
    pub pairs_total: u32,
    pub t_us: i64,
    /// Where the ego velocity came from: `estimated` (the stored Doppler
    /// estimate) or `groundtruth` (the GNSS-INS radar pose).
    pub ego_source: String,
}
