//! `GET /api/v1/openapi.json`, generated from the handlers' annotations.

use axum::Json;
use utoipa::OpenApi;

use super::{detections, doppler, evaluations, jobs, labels, points, runs, sensors, sequences};

#[derive(OpenApi)]
#[openapi(
    info(
        title = "radlab",
        description = "Spinning-radar dataset preparation and label management. Conventions: times in us since the epoch, metres, radians, m/s; errors are {\"error\": {\"code\", \"message\"}}."
    ),
    paths(
        super::health,
        sequences::create,
        sequences::list,
        sequences::get_one,
        sequences::detection_sets,
        sensors::list_radar_scans,
        sensors::get_radar_scan,
        sensors::polar_png,
        sensors::cartesian_png,
        doppler::ego_velocities,
        sensors::list_lidar_frames,
        sensors::get_lidar_frame,
        points::lidar_points,
        detections::create,
        labels::list,
        labels::get_one,
        labels::export,
        labels::import,
        labels::scan_boxes,
        jobs::create,
        jobs::list,
        jobs::get_one,
        jobs::cancel,
        jobs::events,
        runs::create_run,
        runs::get_run,
        runs::create_schedule,
        runs::list_schedules,
        runs::get_schedule,
        runs::delete_schedule,
        runs::diff,
        crate::auth::me,
    ),
    components(schemas(
        sequences::CreateSequence,
        jobs::CreateJob,
        evaluations::CreateEvaluation,
        runs::CreateRun,
        runs::CreateSchedule,
        crate::auth::Me
    ))
)]
pub struct ApiDoc;

pub async fn openapi_json() -> Json<utoipa::openapi::OpenApi> {
    Json(ApiDoc::openapi())
}
