//! Jobs: enqueue, list, inspect, cancel, follow (server-sent events).

use std::convert::Infallible;
use std::time::Duration;

use axum::Json;
use axum::extract::{Path, Query, State};
use axum::http::StatusCode;
use axum::response::sse::{Event, KeepAlive, Sse};
use futures::{Stream, StreamExt as _};
use radlab_store::jobs::{self, NewJob};
use serde::Deserialize;
use serde_json::{Value, json};

use super::AppState;
use crate::error::{ApiError, ApiResult};

/// Body of `POST /jobs`.
#[derive(Debug, Deserialize, utoipa::ToSchema)]
#[serde(deny_unknown_fields)]
pub struct CreateJob {
    pub kind: String,
    pub sequence_id: Option<i64>,
    #[serde(default)]
    pub params: Value,
    pub idempotency_key: Option<String>,
    pub priority: Option<i64>,
    /// Job ids that must succeed first; one that fails fails this job.
    #[serde(default)]
    pub depends_on: Vec<i64>,
    /// Attempts before the job fails for good (1..=100, default 3).
    pub max_attempts: Option<i64>,
}

#[utoipa::path(post, path = "/api/v1/jobs", request_body = CreateJob,
    responses((status = 202, description = "the job (the first one when the idempotency key was used before)"), (status = 400, description = "unknown kind or malformed params, field named")))]
pub async fn create(
    State(state): State<AppState>,
    caller: crate::auth::Caller,
    body: Result<Json<CreateJob>, axum::extract::rejection::JsonRejection>,
) -> ApiResult<(StatusCode, Json<Value>)> {
    let Json(body) = body.map_err(|e| ApiError::bad_request(format!("request body: {e}")))?;
    let params = if body.params.is_null() {
        json!({})
    } else {
        body.params
    };
    radlab_workers::runner::validate_job(&body.kind, &params)?;
    if body.kind == "ingest" {
        let path = params
            .get("path")
            .and_then(Value::as_str)
            .unwrap_or_default();
        radlab_workers::ingest::check_allowed_root(
            std::path::Path::new(path),
            &state.ingest_roots,
        )?;
    }
    let max_attempts = body.max_attempts.unwrap_or(3);
    if !(1..=100).contains(&max_attempts) {
        return Err(ApiError::bad_request(format!(
            "invalid max_attempts: must be in 1..=100, got {max_attempts}"
        )));
    }
    for (i, d) in body.depends_on.iter().enumerate() {
        if jobs::get_job(&state.store.pool, *d).await.is_err() {
            return Err(ApiError::bad_request(format!(
                "invalid depends_on[{i}]: job {d} does not exist"
            )));
        }
    }
    if let Some(seq) = body.sequence_id {
        radlab_store::sequences::get_sequence(&state.store.pool, seq).await?;
    }
    let (job, created) = jobs::enqueue(
        &state.store.pool,
        &NewJob {
            kind: body.kind,
            sequence_id: body.sequence_id,
            params,
            priority: body.priority.unwrap_or(0),
            max_attempts,
            idempotency_key: body.idempotency_key,
            depends_on: body.depends_on,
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
        Json(serde_json::to_value(job).map_err(|e| ApiError::bad_request(e.to_string()))?),
    ))
}

/// Query of `GET /jobs`.
#[derive(Debug, Deserialize)]
pub struct JobsQuery {
    pub status: Option<String>,
    pub offset: Option<i64>,
    pub limit: Option<i64>,
}

#[utoipa::path(get, path = "/api/v1/jobs", params(("status" = Option<String>, Query), ("offset" = Option<i64>, Query), ("limit" = Option<i64>, Query)),
    responses((status = 200, description = "{items: [job], total}, newest first")))]
pub async fn list(
    State(state): State<AppState>,
    Query(q): Query<JobsQuery>,
) -> ApiResult<Json<Value>> {
    let (offset, limit) = super::Page {
        offset: q.offset,
        limit: q.limit,
    }
    .resolve()?;
    if let Some(s) = &q.status
        && !jobs::STATUSES.contains(&s.as_str())
    {
        return Err(ApiError::bad_request(format!(
            "query parameter status must be one of {}, got {s:?}",
            jobs::STATUSES.join(", ")
        )));
    }
    let (items, total) =
        jobs::list_jobs(&state.store.pool, q.status.as_deref(), offset, limit).await?;
    Ok(Json(json!({"items": items, "total": total})))
}

#[utoipa::path(get, path = "/api/v1/jobs/{id}", params(("id" = i64, Path)), responses((status = 200, description = "the job")))]
pub async fn get_one(State(state): State<AppState>, Path(id): Path<i64>) -> ApiResult<Json<Value>> {
    let job = jobs::get_job(&state.store.pool, id).await?;
    Ok(Json(
        serde_json::to_value(job).map_err(|e| ApiError::bad_request(e.to_string()))?,
    ))
}

#[utoipa::path(post, path = "/api/v1/jobs/{id}/cancel", params(("id" = i64, Path)),
    responses((status = 200, description = "the job: cancelled if it was queued; a running job stops at its next progress step")))]
pub async fn cancel(State(state): State<AppState>, Path(id): Path<i64>) -> ApiResult<Json<Value>> {
    let job = jobs::request_cancel(&state.store.pool, id).await?;
    Ok(Json(
        serde_json::to_value(job).map_err(|e| ApiError::bad_request(e.to_string()))?,
    ))
}

#[utoipa::path(get, path = "/api/v1/jobs/{id}/events", params(("id" = i64, Path)),
    responses((status = 200, description = "server-sent events: a `job` event with the job each time it changes, until it ends")))]
pub async fn events(
    State(state): State<AppState>,
    Path(id): Path<i64>,
) -> ApiResult<Sse<impl Stream<Item = Result<Event, Infallible>>>> {
    jobs::get_job(&state.store.pool, id).await?;
    let pool = state.store.pool.clone();
    let stream = futures::stream::unfold(
        (pool, None::<String>, false),
        move |(pool, last, done)| async move {
            if done {
                return None;
            }
            loop {
                let job = match jobs::get_job(&pool, id).await {
                    Ok(j) => j,
                    Err(e) => {
                        let ev = Event::default().event("error").data(e.to_string());
                        return Some((Ok(ev), (pool, last, true)));
                    }
                };
                let text = serde_json::to_string(&job).unwrap_or_default();
                let finished = matches!(job.status.as_str(), "succeeded" | "failed" | "cancelled");
                if last.as_deref() != Some(text.as_str()) {
                    let ev = Event::default().event("job").data(text.clone());
                    return Some((Ok(ev), (pool, Some(text), finished)));
                }
                if finished {
                    return None;
                }
                tokio::time::sleep(Duration::from_millis(250)).await;
            }
        },
    )
    .fuse();
    Ok(Sse::new(stream).keep_alive(KeepAlive::default()))
}
