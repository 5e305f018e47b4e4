//! Jobs: enqueue, list, inspect, cancel, follow (server-sent events).

use std::convert::Infallible;
use std::time::Duration;

use axum::Json;
use axum::extract::State;
use axum::http::StatusCode;
use axum::response::sse::{Event, KeepAlive, Sse};
use futures::{Stream, StreamExt as _};
use radlab_store::jobs::{self, NewJob};
use serde_json::{Value, json};

use super::AppState;
use super::extract::{ApiJson, ApiPath, ApiQuery};
use super::types::{CreateJob, JobDto, JobEventDto, JobList, JobsQuery, Page, try_all};
use crate::error::{ApiError, ApiResult, ErrorBody};

#[utoipa::path(post, path = "/api/v1/jobs", request_body = CreateJob,
    responses((status = 202, description = "the job (the first one when the idempotency key was used before)", body = JobDto),
              (status = 400, description = "unknown kind or malformed params, field named", body = ErrorBody),
              (status = 404, description = "no such sequence", body = ErrorBody)))]
pub async fn create(
    State(state): State<AppState>,
    caller: crate::auth::Caller,
    ApiJson(body): ApiJson<CreateJob>,
) -> ApiResult<(StatusCode, Json<JobDto>)> {
    let params = if body.params.is_null() {
        json!({})
    } else {
        body.params
    };
    let kind = radlab_workers::stages::validate_new_job(&body.kind, body.sequence_id, &params)?;
    if kind == radlab_workers::stages::JobKind::Ingest {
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
        return Err(ApiError::bad_field(
            "max_attempts",
            format!("invalid max_attempts: must be in 1..=100, got {max_attempts}"),
        ));
    }
    for (i, d) in body.depends_on.iter().enumerate() {
        if jobs::get_job(&state.store.pool, *d).await.is_err() {
            return Err(ApiError::bad_field(
                format!("depends_on[{i}]"),
                format!("invalid depends_on[{i}]: job {d} does not exist"),
            ));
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
    Ok((StatusCode::ACCEPTED, Json(job.try_into()?)))
}

#[utoipa::path(get, path = "/api/v1/jobs", params(JobsQuery),
    responses((status = 200, description = "the jobs, newest first", body = JobList),
              (status = 400, description = "a bad query value, the parameter named", body = ErrorBody)))]
pub async fn list(
    State(state): State<AppState>,
    ApiQuery(q): ApiQuery<JobsQuery>,
) -> ApiResult<Json<JobList>> {
    let (offset, limit) = Page {
        offset: q.offset,
        limit: q.limit,
    }
    .resolve()?;
    let status = q.status;
    let (items, total) = jobs::list_jobs(&state.store.pool, status, offset, limit).await?;
    Ok(Json(JobList {
        items: try_all(items)?,
        total,
    }))
}

#[utoipa::path(get, path = "/api/v1/jobs/{id}", params(("id" = i64, Path, description = "job id")),
    responses((status = 200, description = "the job", body = JobDto),
              (status = 404, description = "no such job", body = ErrorBody)))]
pub async fn get_one(
    State(state): State<AppState>,
    ApiPath(id): ApiPath<i64>,
) -> ApiResult<Json<JobDto>> {
    let job = jobs::get_job(&state.store.pool, id).await?;
    Ok(Json(job.try_into()?))
}

#[utoipa::path(post, path = "/api/v1/jobs/{id}/cancel", params(("id" = i64, Path, description = "job id")),
    responses((status = 200, description = "the job: cancelled if it was queued; a running job stops at its next progress step", body = JobDto),
              (status = 404, description = "no such job", body = ErrorBody)))]
pub async fn cancel(
    State(state): State<AppState>,
    ApiPath(id): ApiPath<i64>,
) -> ApiResult<Json<JobDto>> {
    let job = jobs::request_cancel(&state.store.pool, id).await?;
    Ok(Json(job.try_into()?))
}

#[utoipa::path(get, path = "/api/v1/jobs/{id}/events", params(("id" = i64, Path, description = "job id")),
    responses((status = 200, description = "server-sent events: a `job` event whose data is the job (schema JobDto) each time it changes, until it ends; an `error` event if it cannot be read; the schema is that of each event", content_type = "text/event-stream", body = JobEventDto),
              (status = 404, description = "no such job", body = ErrorBody)))]
pub async fn events(
    State(state): State<AppState>,
    ApiPath(id): ApiPath<i64>,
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
                let job = jobs::get_job(&pool, id)
                    .await
                    .map_err(ApiError::from)
                    .and_then(JobDto::try_from)
                    .and_then(|j| {
                        let text = serde_json::to_string(&j).map_err(ApiError::internal)?;
                        Ok((j.status, text))
                    });
                let (status, text) = match job {
                    Ok(j) => j,
                    Err(e) => {
                        tracing::error!("events of job {id}: {e:?}");
                        let ev = Event::default().event("error").data(e.message());
                        return Some((Ok(ev), (pool, last, true)));
                    }
                };
                let finished = status.is_final();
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
