//! Sequences: ingest (as a job), list, detail.

use std::path::PathBuf;

use axum::Json;
use axum::extract::{Path, Query, State};
use axum::http::StatusCode;
use radlab_store::jobs::{self, NewJob};
use radlab_store::sequences as seqs;
use serde::Deserialize;
use serde_json::{Value, json};

use super::{AppState, Page};
use crate::error::{ApiError, ApiResult};

/// Body of `POST /sequences`.
#[derive(Debug, Deserialize, utoipa::ToSchema)]
#[serde(deny_unknown_fields)]
pub struct CreateSequence {
    /// The sequence directory, below one of the allowed ingest roots.
    pub path: String,
    pub name: Option<String>,
    #[serde(default)]
    pub copy: bool,
    pub idempotency_key: Option<String>,
}

#[utoipa::path(post, path = "/api/v1/sequences", request_body = CreateSequence,
    responses((status = 202, description = "ingest job queued: {job_id, sequence_id: null, job}"),
              (status = 403, description = "path outside the allowed ingest roots")))]
pub async fn create(
    State(state): State<AppState>,
    caller: crate::auth::Caller,
    body: Result<Json<CreateSequence>, axum::extract::rejection::JsonRejection>,
) -> ApiResult<(StatusCode, Json<Value>)> {
    let Json(body) = body.map_err(|e| ApiError::bad_request(format!("request body: {e}")))?;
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
    let sequence_id = job
        .result_value()
        .and_then(|r| r.get("sequence_id").cloned())
        .unwrap_or(Value::Null);
    Ok((
        StatusCode::ACCEPTED,
        Json(json!({"job_id": job.id, "sequence_id": sequence_id, "job": job})),
    ))
}

async fn sequence_json(state: &AppState, row: seqs::SequenceRow) -> ApiResult<Value> {
    let counts = seqs::sequence_counts(&state.store.pool, row.id).await?;
    let calibration = row.calibration()?;
    Ok(json!({
        "id": row.id,
        "name": row.name,
        "path": row.root_path,
        "copied": row.copied != 0,
        "start_us": row.start_us,
        "end_us": row.end_us,
        "duration_s": match (row.start_us, row.end_us) { (Some(a), Some(b)) => Some((b - a) as f64 * 1e-6), _ => None },
        "created_us": row.created_us,
        "counts": counts,
        "calibration": calibration,
    }))
}

#[utoipa::path(get, path = "/api/v1/sequences", params(("offset" = Option<i64>, Query), ("limit" = Option<i64>, Query)),
    responses((status = 200, description = "{items: [sequence], total}")))]
pub async fn list(
    State(state): State<AppState>,
    Query(page): Query<Page>,
) -> ApiResult<Json<Value>> {
    let (offset, limit) = page.resolve()?;
    let (rows, total) = seqs::list_sequences(&state.store.pool, offset, limit).await?;
    let mut items = Vec::with_capacity(rows.len());
    for r in rows {
        items.push(sequence_json(&state, r).await?);
    }
    Ok(Json(json!({"items": items, "total": total})))
}

#[utoipa::path(get, path = "/api/v1/sequences/{id}", params(("id" = i64, Path)),
    responses((status = 200, description = "counts, time span, calibration"), (status = 404, description = "no such sequence")))]
pub async fn get_one(State(state): State<AppState>, Path(id): Path<i64>) -> ApiResult<Json<Value>> {
    let row = seqs::get_sequence(&state.store.pool, id).await?;
    Ok(Json(sequence_json(&state, row).await?))
}

#[utoipa::path(get, path = "/api/v1/sequences/{id}/detection-sets", params(("id" = i64, Path)),
    responses((status = 200, description = "{items: [detection set], total}")))]
pub async fn detection_sets(
    State(state): State<AppState>,
    Path(id): Path<i64>,
) -> ApiResult<Json<Value>> {
    seqs::get_sequence(&state.store.pool, id).await?;
    let items = seqs::list_detection_sets(&state.store.pool, id).await?;
    let total = items.len();
    Ok(Json(json!({"items": items, "total": total})))
}
