//! Doppler outputs: the per-scan radar ego velocities of a sequence, and the
//! ego velocity an undistorted radar image is rendered with.

use axum::Json;
use axum::extract::State;
use radlab_core::boreas::PoseTrack;
use radlab_store::ego;
use radlab_store::sequences::{self as seqs, RadarScanRow};

use super::AppState;
use super::extract::{ApiPath, ApiQuery};
use super::types::{EgoVelocityList, Page, UndistortSource};
use crate::error::{ApiError, ApiResult, ConflictKind, ErrorBody};

#[utoipa::path(get, path = "/api/v1/sequences/{id}/ego-velocities",
    params(("id" = i64, Path, description = "sequence id"), Page),
    responses((status = 200, description = "radar-frame ego velocity (x forward, y right, m/s) estimated from each scan's Doppler by the ego-doppler job; \
        vx/vy null when the estimator rejected the scan; total 0 until the job ran", body = EgoVelocityList),
              (status = 400, description = "a bad query value, the parameter named", body = ErrorBody),
              (status = 404, description = "no such sequence", body = ErrorBody)))]
pub async fn ego_velocities(
    State(state): State<AppState>,
    ApiPath(id): ApiPath<i64>,
    ApiQuery(page): ApiQuery<Page>,
) -> ApiResult<Json<EgoVelocityList>> {
    let (offset, limit) = page.resolve()?;
    seqs::get_sequence(&state.store.pool, id).await?;
    let (rows, total) = ego::list_ego_velocities(&state.store.pool, id, offset, limit).await?;
    Ok(Json(EgoVelocityList {
        items: rows.into_iter().map(Into::into).collect(),
        total,
    }))
}

/// The radar-frame ego velocity (m/s) of `scan` for `source`: the stored
/// Doppler estimate (409 when the ego-doppler job has not run or rejected
/// the scan), or the GNSS-INS radar pose's body velocity at the scan time.
pub async fn ego_for_scan(
    state: &AppState,
    scan: &RadarScanRow,
    source: UndistortSource,
) -> ApiResult<Option<(f64, f64)>> {
    match source {
        UndistortSource::None => Ok(None),
        UndistortSource::Estimated => {
            let row = ego::ego_velocity_of_scan(&state.store.pool, scan.id).await?;
            match row {
                Some(r) => match (r.vx_mps, r.vy_mps) {
                    (Some(vx), Some(vy)) => Ok(Some((vx, vy))),
                    _ => Err(ApiError::conflict(
                        ConflictKind::EgoRejected,
                        format!(
                            "the Doppler ego-velocity estimator rejected radar scan {} ({} inliers of {} pair measurements); \
                             use undistort=groundtruth or none",
                            scan.id, r.inliers, r.measurements
                        ),
                    )),
                },
                None => Err(ApiError::conflict(
                    ConflictKind::EgoNotEstimated,
                    format!(
                        "no Doppler ego velocity for radar scan {} of sequence {}: run the ego-doppler job \
                         (POST /api/v1/jobs {{\"kind\": \"ego-doppler\", \"sequence_id\": {}}}) or `radlab ego-velocity {}`",
                        scan.id, scan.sequence_id, scan.sequence_id, scan.sequence_id
                    ),
                )),
            }
        }
        UndistortSource::Groundtruth => {
            let samples = seqs::load_poses(&state.store.pool, scan.sequence_id, "radar").await?;
            if samples.is_empty() {
                return Err(ApiError::conflict(
                    ConflictKind::NoRadarPoses,
                    format!("sequence {} has no radar poses", scan.sequence_id),
                ));
            }
            let track = PoseTrack::new(
                samples,
                &format!("sequence {} radar poses", scan.sequence_id),
            )?;
            let v = track.interpolate(scan.timestamp_us)?.body_velocity_mps();
            Ok(Some((v.x, v.y)))
        }
    }
}
