//! Evaluations: `POST /evaluations` queues an `evaluate` job over two label
//! versions; `GET /evaluations/{id}` (id = the job's id) answers its status
//! and, once done, the metrics object.

use axum::Json;
use axum::extract::{Path, State};
use axum::http::StatusCode;
use radlab_store::jobs::{self, NewJob};
use radlab_store::{evaluations, labels};
use radlab_workers::evaluate::{EvaluateParams, check_versions};
use serde::Deserialize;
use serde_json::{Value, json};

use super::AppState;
use crate::error::{ApiError, ApiResult};

/// Body of `POST /evaluations`.
#[derive(Debug, Deserialize, utoipa::ToSchema)]
#[serde(deny_unknown_fields)]
pub struct CreateEvaluation {
    pub reference_version: i64,
    pub predictions_version: i64,
    /// detection, tracking or both (default).
    pub kind: Option<String>,
    pub idempotency_key: Option<String>,
}

#[utoipa::path(post, path = "/api/v1/evaluations", request_body = CreateEvaluation,
    responses((status = 202, description = "the evaluation (its id is the job's id) with its job"), (status = 400, description = "bad kind, or versions of different sequences or frames")))]
pub async fn create(
    State(state): State<AppState>,
    caller: crate::auth::Caller,
    body: Result<Json<CreateEvaluation>, axum::extract::rejection::JsonRejection>,
) -> ApiResult<(StatusCode, Json<Value>)> {
    let Json(body) = body.map_err(|e| ApiError::bad_request(format!("request body: {e}")))?;
    let kind = body.kind.unwrap_or_else(|| "both".into());
    let params = json!({"reference_version": body.reference_version, "predictions_version": body.predictions_version, "kind": kind});
    let p: EvaluateParams = serde_json::from_value(params.clone()).map_err(|e| {
        ApiError::bad_request(format!("kind must be detection, tracking or both: {e}"))
    })?;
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
        Json(evaluation_json(&state, job).await?),
    ))
}

async fn evaluation_json(state: &AppState, job: jobs::Job) -> ApiResult<Value> {
    let params = job.params_value();
    let row = evaluations::evaluation_for_job(&state.store.pool, job.id).await?;
    let metrics = match &row {
        Some(r) => r.metrics()?,
        None => Value::Null,
    };
    Ok(json!({
        "id": job.id,
        "status": job.status,
        "reference_version": params["reference_version"],
        "predictions_version": params["predictions_version"],
        "kind": params["kind"],
        "metrics": metrics,
        "created_us": job.created_us,
        "job": job,
    }))
}

#[utoipa::path(get, path = "/api/v1/evaluations/{id}", params(("id" = i64, Path)),
    responses((status = 200, description = "status and, when succeeded, the metrics object"), (status = 404, description = "no such evaluation")))]
pub async fn get_one(State(state): State<AppState>, Path(id): Path<i64>) -> ApiResult<Json<Value>> {
    let job = jobs::get_job(&state.store.pool, id).await?;
    if job.kind != "evaluate" {
        return Err(ApiError::not_found(format!(
            "evaluation {id} not found (job {id} is a {} job)",
            job.kind
        )));
    }
    Ok(Json(evaluation_json(&state, job).await?))
}

#[utoipa::path(get, path = "/api/v1/label-versions/{id}/evaluations", params(("id" = i64, Path)),
    responses((status = 200, description = "{items: [evaluation], total}: evaluations with this version on either side")))]
pub async fn of_version(
    State(state): State<AppState>,
    Path(id): Path<i64>,
) -> ApiResult<Json<Value>> {
    labels::get_label_version(&state.store.pool, id).await?;
    let rows = evaluations::evaluations_of_version(&state.store.pool, id).await?;
    let mut items = Vec::new();
    for r in rows {
        items.push(json!({"id": r.job_id, "reference_version": r.reference_version, "predictions_version": r.predictions_version, "kind": r.kind, "created_us": r.created_us, "metrics": r.metrics()?}));
    }
    let total = items.len();
    Ok(Json(json!({"items": items, "total": total})))
}
