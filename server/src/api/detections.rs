//! `POST /sequences/{id}/detections`: one detector view of a sequence
//! (lidar frame, Boreas label convention), validated as a whole before
//! anything is written, then stored in one transaction.

//!
//! The body's parser and validator is `radlab_core::detection_upload`
//! (fuzzed by `fuzz/fuzz_targets/detections_body.rs`).

use axum::Json;
use axum::extract::State;
use axum::http::StatusCode;
use radlab_core::detection_upload::{UploadError, parse_upload};
use radlab_store::{now_us, sequences as seqs};

use radlab_store::users::Authored;

use super::AppState;
use super::extract::{ApiBody, ApiPath};
use super::types::{DetectionSetDto, DetectionUploadIn};
use crate::error::{ApiError, ApiResult, ErrorBody, UnprocessableKind};

fn invalid(message: String) -> ApiError {
    ApiError::Unprocessable(UnprocessableKind::InvalidDetections, message)
}

impl From<UploadError> for ApiError {
    fn from(e: UploadError) -> Self {
        match e {
            UploadError::Shape(m) => ApiError::bad_request(m),
            UploadError::Value(m) => invalid(m),
        }
    }
}

#[utoipa::path(post, path = "/api/v1/sequences/{id}/detections", params(("id" = i64, Path, description = "sequence id")),
    request_body(content = DetectionUploadIn, content_type = "application/json",
        description = "one detector view, lidar frame, Boreas label convention (length axis (cos yaw, -sin yaw)): {view, frames: [{timestamp_us, boxes: [{class, x, y, z, l, w, h, yaw, score, num_points?, ...}]}]}; view matches [A-Za-z0-9._-]+; every timestamp_us is a lidar frame of the sequence, each given once; class one of Car, Pedestrian, Cyclist, Misc; l, w, h > 0 m; score in [0, 1]; other radlab-json box keys accepted and ignored. Bodies up to 512 MiB."),
    responses((status = 201, description = "the detection set; it is listed by /sequences/{id}/detection-sets, used by the fuse stage and fires on_new_detections schedules", body = DetectionSetDto),
              (status = 400, description = "not JSON or a wrong shape or type; the message names the view, frames[i] (timestamp_us) and boxes[j] field", body = ErrorBody),
              (status = 404, description = "no such sequence", body = ErrorBody),
              (status = 409, description = "the view exists for this sequence already", body = ErrorBody),
              (status = 413, description = "a body over 512 MiB", body = ErrorBody),
              (status = 422, description = "a value out of range, an unknown class or a timestamp that is no lidar frame of the sequence; named as for 400. Nothing is stored on any error", body = ErrorBody)))]
pub async fn create(
    State(state): State<AppState>,
    caller: crate::auth::Caller,
    ApiPath(id): ApiPath<i64>,
    ApiBody(body): ApiBody,
) -> ApiResult<(StatusCode, Json<DetectionSetDto>)> {
    seqs::get_sequence(&state.store.pool, id).await?;
    let frame_us = {
        let mut conn = state.conn().await?;
        seqs::lidar_frame_timestamps(&mut conn, id).await?
    };
    if frame_us.is_empty() {
        return Err(invalid(format!(
            "sequence {id} has no lidar frames, so it cannot hold lidar detections"
        )));
    }
    // Parsing a large body is CPU work: off the async runtime.
    let upload = tokio::task::spawn_blocking(move || parse_upload(&body, &frame_us)).await??;
    let mut tx = state.begin().await?;
    let set_id =
        seqs::insert_detection_set(&mut tx, id, &upload.view, &upload.frames, now_us()).await?;
    radlab_store::users::set_author(&mut *tx, Authored::DetectionSet(set_id), caller.user_id)
        .await?;
    tx.commit().await.map_err(radlab_store::Error::from)?;
    let row = seqs::get_detection_set(&state.store.pool, set_id).await?;
    Ok((StatusCode::CREATED, Json(row.into())))
}
