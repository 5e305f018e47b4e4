//! Evaluations: `POST /evaluations` queues an `evaluate` job over two label
//! versions; `GET /evaluations/{id}` (id = the job's id) answers its status
//! and, once done, the metrics object.

use axum::Json;
use axum::extract::State;
use axum::http::StatusCode;
use radlab_store::jobs::{self, NewJob};
use radlab_store::{evaluations, labels};
use radlab_workers::evaluate::{EvaluateParams, check_versions};
use serde_json::json;

use super::AppState;
use super::extract::{ApiJson, ApiPath};
use super::types::{
    CreateEvaluation, EvaluationDto, EvaluationKind, EvaluationList, JobDto, try_all,
};
use crate::error::{ApiError, ApiResult, ErrorBody};

#[utoipa::path(post, path = "/api/v1/evaluations", request_body = CreateEvaluation,
    responses((status = 202, description = "the evaluation (its id is the job's id) with its job", body = EvaluationDto),
              (status = 400, description = "a malformed body (field named), or versions of different sequences or frames", body = ErrorBody),
              (status = 404, description = "no such label version", body = ErrorBody)))]
pub async fn create(
    State(state): State<AppState>,
    caller: crate::auth::Caller,
    ApiJson(body): ApiJson<CreateEvaluation>,
) -> ApiResult<(StatusCode, Json<EvaluationDto>)> {
    let kind = body.kind.unwrap_or(EvaluationKind::Both);
    let params = json!({"reference_version": body.reference_version, "predictions_version": body.predictions_version, "kind": kind});
    let p: EvaluateParams = serde_json::from_value(params.clone()).map_err(ApiError::internal)?;
    let sequence_id = check_versions(&state.store, &p).await?;
    let (job, created) = jobs::enqueue(
        &state.store.pool,
        &NewJob {
            kind: "evaluate".into(),
            sequence_id: Some(sequence_id),
            params,
            priority: 5,
            max_attempts: 3,
            idempotency_key: body.idempotency_key,
            depends_on: Vec::new(),
            run_id: None,
        },
    )
    .await?;
    if created {
        crate::auth::record_author(
            &state.store,
            radlab_store::users::Authored::Job(job.id),
            &caller,
        )
        .await?;
    }
    Ok((
        StatusCode::ACCEPTED,
        Json(evaluation_dto(&state, job).await?),
    ))
}

async fn evaluation_dto(state: &AppState, job: jobs::Job) -> ApiResult<EvaluationDto> {
    let row = evaluations::evaluation_for_job(&state.store.pool, job.id).await?;
    let metrics = match &row {
        Some(r) => Some(r.metrics()?),
        None => None,
    };
    let job = JobDto::try_from(job)?;
    let p: EvaluateParams = serde_json::from_value(job.params.clone())
        .map_err(|e| ApiError::internal(format!("evaluate job {}: stored params: {e}", job.id)))?;
    let kind = EvaluationKind::from(p.kind);
    Ok(EvaluationDto {
        id: job.id,
        status: job.status,
        reference_version: p.reference_version,
        predictions_version: p.predictions_version,
        kind,
        metrics,
        created_us: job.created_us,
        job,
    })
}

#[utoipa::path(get, path = "/api/v1/evaluations/{id}", params(("id" = i64, Path, description = "evaluation (job) id")),
    responses((status = 200, description = "status and, when succeeded, the metrics object", body = EvaluationDto),
              (status = 404, description = "no such evaluation", body = ErrorBody)))]
pub async fn get_one(
    State(state): State<AppState>,
    ApiPath(id): ApiPath<i64>,
) -> ApiResult<Json<EvaluationDto>> {
    let job = jobs::get_job(&state.store.pool, id).await?;
    if job.kind != "evaluate" {
        return Err(ApiError::not_found(format!(
            "evaluation {id} not found (job {id} is a {} job)",
            job.kind
        )));
    }
    Ok(Json(evaluation_dto(&state, job).await?))
}

#[utoipa::path(get, path = "/api/v1/label-versions/{id}/evaluations", params(("id" = i64, Path, description = "label version id")),
    responses((status = 200, description = "evaluations with this version on either side", body = EvaluationList),
              (status = 404, description = "no such label version", body = ErrorBody)))]
pub async fn of_version(
    State(state): State<AppState>,
    ApiPath(id): ApiPath<i64>,
) -> ApiResult<Json<EvaluationList>> {
    labels::get_label_version(&state.store.pool, id).await?;
    let rows = evaluations::evaluations_of_version(&state.store.pool, id).await?;
    let items = try_all(rows)?;
    let total = items.len() as i64;
    Ok(Json(EvaluationList { items, total }))
}
