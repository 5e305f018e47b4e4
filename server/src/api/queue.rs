//! The review queue of a label version (`GET /label-versions/{id}/review-queue`):
//! the items the `review-queue` job stored, in rank order (score
//! descending).

use axum::Json;
use axum::extract::State;
use radlab_core::queue::{QueueItem, QueueKind};
use radlab_store::labels;
use serde::{Deserialize, Serialize};
use utoipa::{IntoParams, OpenApi, ToSchema};

use super::AppState;
use super::extract::{ApiPath, ApiQuery};
use super::types::LabelBoxDto;
use crate::error::{ApiError, ApiResult, ConflictKind, ErrorBody};

/// What a queue item says is wrong (contract "Review queue").
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum QueueKindDto {
    /// A vehicle in the radar data with no box; `box` is the proposed box.
    RadarOnly,
    LowLidarSupport,
    ViewDisagreement,
    /// A large constant-velocity residual or a heading flip along a track.
    TrackJump,
    /// The box's Doppler speed and its track velocity disagree.
    DopplerConflict,
    PredictionConflict,
    /// Class changes along a track, size outliers, overlapping duplicates.
    Lint,
}

impl From<QueueKind> for QueueKindDto {
    fn from(k: QueueKind) -> Self {
        match k {
            QueueKind::RadarOnly => QueueKindDto::RadarOnly,
            QueueKind::LowLidarSupport => QueueKindDto::LowLidarSupport,
            QueueKind::ViewDisagreement => QueueKindDto::ViewDisagreement,
            QueueKind::TrackJump => QueueKindDto::TrackJump,
            QueueKind::DopplerConflict => QueueKindDto::DopplerConflict,
            QueueKind::PredictionConflict => QueueKindDto::PredictionConflict,
            QueueKind::Lint => QueueKindDto::Lint,
        }
    }
}

impl From<QueueKindDto> for QueueKind {
    fn from(k: QueueKindDto) -> Self {
        match k {
            QueueKindDto::RadarOnly => QueueKind::RadarOnly,
            QueueKindDto::LowLidarSupport => QueueKind::LowLidarSupport,
            QueueKindDto::ViewDisagreement => QueueKind::ViewDisagreement,
            QueueKindDto::TrackJump => QueueKind::TrackJump,
            QueueKindDto::DopplerConflict => QueueKind::DopplerConflict,
            QueueKindDto::PredictionConflict => QueueKind::PredictionConflict,
            QueueKindDto::Lint => QueueKind::Lint,
        }
    }
}

/// One place to look at. `x`, `y`: in the frame of that scan (radar
/// versions: the radar frame; lidar versions: the lidar frame).
#[derive(Debug, Serialize, ToSchema)]
pub struct QueueItemDto {
    pub kind: QueueKindDto,
    pub timestamp_us: i64,
    pub x: f64,
    pub y: f64,
    /// In [0, 1], higher = more likely wrong.
    pub score: f64,
    /// Why, for a person.
    pub reason: String,
    /// The box it concerns.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub box_id: Option<String>,
    /// A radar-only item's proposed box (`source: "proposal"`, its own
    /// `t_us`).
    #[serde(rename = "box", skip_serializing_if = "Option::is_none")]
    pub proposed_box: Option<LabelBoxDto>,
}

impl From<QueueItem> for QueueItemDto {
    fn from(i: QueueItem) -> Self {
        QueueItemDto {
            kind: i.kind.into(),
            timestamp_us: i.timestamp_us,
            x: i.x,
            y: i.y,
            score: i.score,
            reason: i.reason,
            box_id: i.box_id,
            proposed_box: i.label_box.map(Into::into),
        }
    }
}

/// `GET /label-versions/{id}/review-queue`.
#[derive(Debug, Serialize, ToSchema)]
pub struct QueueList {
    pub items: Vec<QueueItemDto>,
    /// Items of the selection (all kinds, or `kind`).
    pub total: i64,
    /// When the queue was computed, µs.
    pub computed_us: i64,
    /// The job that computed it (absent when the command line did).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub job_id: Option<i64>,
}

/// Query of the review queue.
#[derive(Debug, Deserialize, IntoParams)]
#[serde(deny_unknown_fields)]
#[into_params(parameter_in = Query)]
pub struct QueueQuery {
    /// Only this kind.
    pub kind: Option<QueueKindDto>,
    /// Items skipped (default 0).
    pub offset: Option<i64>,
    /// Items answered, 1..=10000 (default 100).
    pub limit: Option<i64>,
}

#[utoipa::path(get, path = "/api/v1/label-versions/{id}/review-queue",
    params(("id" = i64, Path, description = "label version id"), QueueQuery),
    responses((status = 200, description = "the version's review queue, highest score first", body = QueueList),
              (status = 400, description = "a bad query value, the parameter named", body = ErrorBody),
              (status = 404, description = "no such label version", body = ErrorBody),
              (status = 409, description = "queue_not_computed: the review-queue job has not run for this version (the message names the job and the command)", body = ErrorBody)))]
pub async fn review_queue(
    State(state): State<AppState>,
    ApiPath(id): ApiPath<i64>,
    ApiQuery(q): ApiQuery<QueueQuery>,
) -> ApiResult<Json<QueueList>> {
    let (offset, limit) = super::types::Page {
        offset: q.offset,
        limit: q.limit,
    }
    .resolve()?;
    labels::get_label_version(&state.store.pool, id).await?;
    let mut conn = state.conn().await?;
    let Some(info) = radlab_store::queue::queue_info(&mut conn, id).await? else {
        return Err(ApiError::conflict(
            ConflictKind::QueueNotComputed,
            format!(
                "label version {id} has no review queue yet: run the review-queue job \
                 (POST /api/v1/jobs {{\"kind\": \"review-queue\", \"params\": {{\"version\": {id}}}}}) \
                 or `radlab review-queue {id}`"
            ),
        ));
    };
    let (items, total) =
        radlab_store::queue::list_queue(&mut conn, id, q.kind.map(Into::into), offset, limit)
            .await?;
    Ok(Json(QueueList {
        items: items.into_iter().map(Into::into).collect(),
        total,
        computed_us: info.computed_us,
        job_id: info.job_id,
    }))
}

/// The OpenAPI paths and schemas of the review queue.
#[derive(OpenApi)]
#[openapi(
    paths(review_queue),
    components(schemas(QueueKindDto, QueueItemDto, QueueList))
)]
pub struct QueueDoc;
