//! `GET /api/v1/openapi.json`, generated from the handlers' annotations and
//! the DTOs of `types.rs` (every request and response body is a component
//! schema).

use axum::Json;
use utoipa::OpenApi;

use super::types;
use super::{
    detections, doppler, evaluations, jobs, labels, overlays, points, runs, sensors, sequences,
};
use crate::error::{ErrorBody, ErrorDetail};

#[derive(OpenApi)]
#[openapi(
    info(
        title = "radlab",
        description = "Spinning-radar dataset preparation and label management. Conventions: times in us since the epoch, metres, radians, m/s. Every error response is {\"error\": {\"code\", \"message\", \"field\"?}} (schema ErrorBody) with one of the codes: bad_request (400), unauthenticated (401), forbidden and path_not_allowed (403), not_found (404), method_not_allowed (405), timeout (408), conflict, released, cancelled, ego_rejected, ego_not_estimated, no_radar_poses, file_changed, edit_conflict (with the current scan state in `current`), version_published, undo_conflict and track_overlap (409), file_missing (410), payload_too_large (413), unsupported_media_type (415), precondition_required (428), unprocessable, invalid_format, invalid_value and invalid_detections (422), internal (500, with the request id that is also in the x-request-id header). Request bodies are limited to 64 KiB, except label imports and detections (512 MiB)."
    ),
    paths(
        super::health,
        openapi_json,
        sequences::create,
        sequences::list,
        sequences::get_one,
        sequences::patch,
        sequences::detection_sets,
        sensors::list_radar_scans,
        sensors::get_radar_scan,
        sensors::polar_png,
        sensors::cartesian_png,
        doppler::ego_velocities,
        sensors::list_lidar_frames,
        sensors::get_lidar_frame,
        points::lidar_points,
        overlays::scan_lidar_points,
        overlays::motion_png,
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
        evaluations::create,
        evaluations::get_one,
        evaluations::of_version,
        crate::auth::me,
    ),
    components(schemas(
        ErrorBody,
        ErrorDetail,
        types::Health,
        types::HealthStatus,
        types::HealthDatabase,
        types::CreateSequence,
        types::IngestAccepted,
        types::SequenceDto,
        types::SequenceList,
        types::SequencePatch,
        types::SequenceCountsDto,
        types::CalibrationDto,
        types::DetectionSetDto,
        types::DetectionSetList,
        types::DetectionUploadIn,
        types::DetectionFrameIn,
        types::DetectionBoxIn,
        types::RadarScanDto,
        types::RadarScanList,
        types::RadarScanDetail,
        types::LidarFrameDto,
        types::LidarFrameList,
        types::PointsJson,
        types::PointSource,
        types::EgoVelocityDto,
        types::EgoVelocityList,
        types::UndistortSource,
        types::PointsFormat,
        types::ExportFormat,
        types::ImageCondition,
        types::LabelFrameDto,
        types::LabelBoxDto,
        types::LabelScanDto,
        types::LabelDocumentDto,
        types::ScanEgoDto,
        types::DopplerEstimateDto,
        types::LabelVersionDto,
        types::LabelVersionList,
        types::ScanBoxes,
        types::VersionDiffDto,
        types::OneSidedDto,
        types::MovedDto,
        types::JobStatusDto,
        types::JobDto,
        types::JobList,
        types::JobEventDto,
        types::JobEventKind,
        types::CreateJob,
        types::CreateRun,
        types::RunDto,
        types::SequenceRef,
        types::CreateSchedule,
        types::ScheduleDto,
        types::ScheduleList,
        types::ScheduleDetail,
        types::FireDto,
        types::EvaluationKind,
        types::CreateEvaluation,
        types::EvaluationDto,
        types::EvaluationSummary,
        types::EvaluationList,
        crate::auth::Me,
    ))
)]
pub struct ApiDoc;

#[utoipa::path(get, path = "/api/v1/openapi.json",
    responses((status = 200, description = "this document (OpenAPI 3.1)", content_type = "application/json", body = Object)))]
pub async fn openapi_json() -> Json<utoipa::openapi::OpenApi> {
    Json(document())
}

/// The whole document: the core routes and review and annotation.
pub fn document() -> utoipa::openapi::OpenApi {
    let mut doc = ApiDoc::openapi();
    doc.merge(super::review::ReviewDoc::openapi());
    doc.merge(super::queue::QueueDoc::openapi());
    doc.merge(super::datasets::DatasetsDoc::openapi());
    close_flattened(&mut doc);
    shared_errors(&mut doc);
    doc
}

/// The error statuses that come from the extractors and layers every
/// route shares rather than from a handler, added to each operation that
/// can answer them (a handler's own description of the status is kept):
///
/// - 400: a path or query value that does not parse (an id past `i64`, a
///   number that is text) or a body that is not the documented JSON, from
///   `ApiPath`, `ApiQuery` and `ApiJson` (operations with parameters or a
///   body);
/// - 401: no token, or a bad, expired or revoked one (every route but the
///   open ones); 403: a role too low (routes that need more than viewer);
/// - 413 and 415: a body over the route's limit, a body that is not
///   `application/json` (operations with a body).
///
/// Found by schemathesis (scripts/schemathesis.sh): 47 operations answered
/// 400 or 415 without documenting it.
fn shared_errors(doc: &mut utoipa::openapi::OpenApi) {
    use crate::auth::{Access, required_access};
    use axum::http::Method;
    use radlab_store::users::Role;
    use utoipa::openapi::path::Operation;
    use utoipa::openapi::{RefOr, ResponseBuilder};
    let error = |description: &str| {
        RefOr::T(
            ResponseBuilder::new()
                .description(description)
                .content(
                    "application/json",
                    utoipa::openapi::ContentBuilder::new()
                        .schema(Some(utoipa::openapi::Ref::from_schema_name("ErrorBody")))
                        .build(),
                )
                .build(),
        )
    };
    let add = |op: &mut Operation, status: &str, description: &str| {
        op.responses
            .responses
            .entry(status.to_string())
            .or_insert_with(|| error(description));
    };
    for (path, item) in doc.paths.paths.iter_mut() {
        let ops: [(Method, &mut Option<Operation>); 5] = [
            (Method::GET, &mut item.get),
            (Method::POST, &mut item.post),
            (Method::PUT, &mut item.put),
            (Method::PATCH, &mut item.patch),
            (Method::DELETE, &mut item.delete),
        ];
        for (method, op) in ops {
            let Some(op) = op.as_mut() else { continue };
            let has_params = op.parameters.as_ref().is_some_and(|p| !p.is_empty());
            let has_body = op.request_body.is_some();
            if has_params || has_body {
                add(
                    op,
                    "400",
                    "a malformed path or query value or body (one that does not parse as its \
                     documented type, an unknown query parameter or body field), the parameter \
                     or field named",
                );
            }
            match required_access(&method, path) {
                Access::Open => {}
                Access::Role(role) => {
                    add(
                        op,
                        "401",
                        "no bearer token, or a malformed, unknown, expired or revoked one",
                    );
                    if role != Role::Viewer {
                        add(op, "403", &format!("the caller's role is below {role}"));
                    }
                }
            }
            if has_body {
                add(op, "413", "the body is over the route's limit");
                add(op, "415", "the body is not application/json");
            }
        }
    }
}

/// A struct that `#[serde(flatten)]`s a closed (`deny_unknown_fields`)
/// type comes out of utoipa as `allOf: [{$ref closed}, {its own fields}]`,
/// which no value can match (the closed part refuses the struct's own
/// fields). Each such schema becomes one object with the properties and
/// `required` of all parts, closed like its closed part: what serde
/// actually writes.
fn close_flattened(doc: &mut utoipa::openapi::OpenApi) {
    use utoipa::openapi::RefOr;
    use utoipa::openapi::schema::{AdditionalProperties, Object, Schema};
    let Some(components) = doc.components.as_mut() else {
        return;
    };
    let lookup = components.schemas.clone();
    let object_of = |r: &RefOr<Schema>| -> Option<Object> {
        match r {
            RefOr::T(Schema::Object(o)) => Some(o.clone()),
            RefOr::Ref(r) => match lookup.get(r.ref_location.rsplit('/').next()?) {
                Some(RefOr::T(Schema::Object(o))) => Some(o.clone()),
                _ => None,
            },
            _ => None,
        }
    };
    for schema in components.schemas.values_mut() {
        let RefOr::T(Schema::AllOf(all)) = &*schema else {
            continue;
        };
        let Some(parts) = all.items.iter().map(object_of).collect::<Option<Vec<_>>>() else {
            continue;
        };
        let closed = parts.iter().any(|o| {
            matches!(
                o.additional_properties.as_deref(),
                Some(AdditionalProperties::FreeForm(false))
            )
        });
        if !closed {
            continue;
        }
        let mut merged = Object::with_type(utoipa::openapi::schema::Type::Object);
        merged.description = all.description.clone();
        for o in parts {
            for (k, v) in o.properties {
                merged.properties.insert(k, v);
            }
            for r in o.required {
                if !merged.required.contains(&r) {
                    merged.required.push(r);
                }
            }
        }
        merged.additional_properties = Some(Box::new(AdditionalProperties::FreeForm(false)));
        *schema = RefOr::T(Schema::Object(merged));
    }
}
