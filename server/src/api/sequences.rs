//! Sequences: ingest (as a job), list, detail.

use std::path::PathBuf;

use axum::Json;
use axum::extract::State;
use axum::http::StatusCode;
use radlab_store::jobs::{self, NewJob};
use radlab_store::sequences as seqs;
use serde_json::json;

use super::AppState;
use super::extract::{ApiJson, ApiPath, ApiQuery};
use super::types::{
    CreateSequence, DetectionSetList, IngestAccepted, JobDto, Page, SequenceDto, SequenceList,
    SequencePatch,
};
use crate::error::{ApiError, ApiResult, ErrorBody};

#[utoipa::path(post, path = "/api/v1/sequences", request_body = CreateSequence,
    responses((status = 202, description = "ingest job queued; sequence_id null until it succeeded", body = IngestAccepted),
              (status = 400, description = "a malformed body, the field named", body = ErrorBody),
              (status = 403, description = "path outside the allowed ingest roots", body = ErrorBody),
              (status = 422, description = "the path cannot be opened (no such file or directory) or is not a sequence directory or .mcap file", body = ErrorBody)))]
pub async fn create(
    State(state): State<AppState>,
    caller: crate::auth::Caller,
    ApiJson(body): ApiJson<CreateSequence>,
) -> ApiResult<(StatusCode, Json<IngestAccepted>)> {
    let canonical = radlab_workers::ingest::check_allowed_root(
        &PathBuf::from(&body.path),
        &state.ingest_roots,
    )?;
    let job = NewJob {
        depends_on: Vec::new(),
        run_id: None,
        kind: "ingest".into(),
        sequence_id: None,
        params: json!({"path": canonical, "name": body.name, "copy": body.copy}),
        priority: 10,
        max_attempts: 3,
        idempotency_key: body.idempotency_key,
    };
    let (job, created) = jobs::enqueue(&state.store.pool, &job).await?;
    if created {
        crate::auth::record_author(
            &state.store,
            radlab_store::users::Authored::Job(job.id),
            &caller,
        )
        .await?;
    }
    let job = JobDto::try_from(job)?;
    let sequence_id = job
        .result
        .as_ref()
        .and_then(|r| r.get("sequence_id"))
        .and_then(serde_json::Value::as_i64);
    Ok((
        StatusCode::ACCEPTED,
        Json(IngestAccepted {
            job_id: job.id,
            sequence_id,
            job,
        }),
    ))
}

async fn sequence_dto(state: &AppState, row: seqs::SequenceRow) -> ApiResult<SequenceDto> {
    let counts = seqs::sequence_counts(&state.store.pool, row.id).await?;
    let calibration = row.calibration()?;
    Ok(SequenceDto {
        id: row.id,
        name: row.name,
        path: row.root_path,
        copied: row.copied != 0,
        start_us: row.start_us,
        end_us: row.end_us,
        duration_s: match (row.start_us, row.end_us) {
            (Some(a), Some(b)) => Some((b - a) as f64 * 1e-6),
            _ => None,
        },
        created_us: row.created_us,
        route: row.route,
        weather: row.weather,
        counts: counts.into(),
        calibration: calibration.into(),
    })
}

#[utoipa::path(get, path = "/api/v1/sequences", params(Page),
    responses((status = 200, description = "the sequences", body = SequenceList),
              (status = 400, description = "a bad query value, the parameter named", body = ErrorBody)))]
pub async fn list(
    State(state): State<AppState>,
    ApiQuery(page): ApiQuery<Page>,
) -> ApiResult<Json<SequenceList>> {
    let (offset, limit) = page.resolve()?;
    let (rows, total) = seqs::list_sequences(&state.store.pool, offset, limit).await?;
    let mut items = Vec::with_capacity(rows.len());
    for r in rows {
        items.push(sequence_dto(&state, r).await?);
    }
    Ok(Json(SequenceList { items, total }))
}

#[utoipa::path(get, path = "/api/v1/sequences/{id}", params(("id" = i64, Path, description = "sequence id")),
    responses((status = 200, description = "counts, time span, calibration", body = SequenceDto),
              (status = 404, description = "no such sequence", body = ErrorBody)))]
pub async fn get_one(
    State(state): State<AppState>,
    ApiPath(id): ApiPath<i64>,
) -> ApiResult<Json<SequenceDto>> {
    let row = seqs::get_sequence(&state.store.pool, id).await?;
    Ok(Json(sequence_dto(&state, row).await?))
}

#[utoipa::path(patch, path = "/api/v1/sequences/{id}", params(("id" = i64, Path, description = "sequence id")),
    request_body = SequencePatch,
    responses((status = 200, description = "the sequence with its new route / weather", body = SequenceDto),
              (status = 404, description = "no such sequence", body = ErrorBody),
              (status = 422, description = "an empty or too long value, the field named", body = ErrorBody)))]
pub async fn patch(
    State(state): State<AppState>,
    ApiPath(id): ApiPath<i64>,
    ApiJson(p): ApiJson<SequencePatch>,
) -> ApiResult<Json<SequenceDto>> {
    for (field, v, max) in [("route", &p.route, 128), ("weather", &p.weather, 64)] {
        if let Some(v) = v
            && (v.trim().is_empty() || v.chars().count() > max)
        {
            return Err(ApiError::Unprocessable(
                crate::error::UnprocessableKind::InvalidValue,
                format!("{field}: must be 1..={max} characters and not blank, got {v:?}"),
            ));
        }
    }
    let mut conn = state.conn().await?;
    seqs::set_sequence_meta(&mut conn, id, p.route.as_deref(), p.weather.as_deref()).await?;
    drop(conn);
    let row = seqs::get_sequence(&state.store.pool, id).await?;
    Ok(Json(sequence_dto(&state, row).await?))
}

#[utoipa::path(get, path = "/api/v1/sequences/{id}/detection-sets", params(("id" = i64, Path, description = "sequence id")),
    responses((status = 200, description = "the sequence's detector views", body = DetectionSetList),
              (status = 404, description = "no such sequence", body = ErrorBody)))]
pub async fn detection_sets(
    State(state): State<AppState>,
    ApiPath(id): ApiPath<i64>,
) -> ApiResult<Json<DetectionSetList>> {
    seqs::get_sequence(&state.store.pool, id).await?;
    let items: Vec<_> = seqs::list_detection_sets(&state.store.pool, id)
        .await?
        .into_iter()
        .map(Into::into)
        .collect();
    let total = items.len() as i64;
    Ok(Json(DetectionSetList { items, total }))
}
