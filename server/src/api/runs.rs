//! Label runs, schedules and version diffs.

use axum::Json;
use axum::extract::{Path, Query, State};
use axum::http::StatusCode;
use radlab_store::{labels, runs, schedules, sequences as seqs};
use radlab_workers::diff::{DiffOptions, diff_versions};
use radlab_workers::scheduler::parse_cron;
use radlab_workers::stages::plan_run;
use serde::Deserialize;
use serde_json::{Value, json};

use super::AppState;
use crate::error::{ApiError, ApiResult};

fn to_json<T: serde::Serialize>(v: T) -> ApiResult<Json<Value>> {
    Ok(Json(
        serde_json::to_value(v).map_err(|e| ApiError::bad_request(e.to_string()))?,
    ))
}

/// Body of `POST /sequences/{id}/label-runs`.
#[derive(Debug, Default, Deserialize, utoipa::ToSchema)]
#[serde(deny_unknown_fields)]
pub struct CreateRun {
    /// Stage names; default: the pipeline stages available in this build.
    pub stages: Option<Vec<String>>,
    /// Per-stage parameters, keyed by stage name.
    #[serde(default)]
    pub params: Value,
    pub idempotency_key: Option<String>,
}

#[utoipa::path(post, path = "/api/v1/sequences/{id}/label-runs", params(("id" = i64, Path)), request_body = CreateRun,
    responses((status = 202, description = "{run_id, jobs: [job, ...]} (the first run when the idempotency key was used before)"),
              (status = 400, description = "unknown or unavailable stage, field named")))]
pub async fn create_run(
    State(state): State<AppState>,
    caller: crate::auth::Caller,
    Path(id): Path<i64>,
    body: Option<Json<CreateRun>>,
) -> ApiResult<(StatusCode, Json<Value>)> {
    let body = body.map(|Json(b)| b).unwrap_or_default();
    seqs::get_sequence(&state.store.pool, id).await?;
    let plan = plan_run(
        id,
        body.stages.as_deref(),
        &body.params,
        body.idempotency_key,
        None,
    )?;
    let (run, created) = runs::create_run(&state.store.pool, &plan).await?;
    if created {
        // The run's jobs (and the versions they make) inherit it (triggers).
        crate::auth::record_author(
            &state.store,
            radlab_store::users::Authored::LabelRun(run.run_id),
            &caller,
        )
        .await?;
    }
    Ok((StatusCode::ACCEPTED, to_json(run)?))
}

#[utoipa::path(get, path = "/api/v1/label-runs/{id}", params(("id" = i64, Path)),
    responses((status = 200, description = "{run_id, sequence_id, stages, jobs: [job, ...]}")))]
pub async fn get_run(State(state): State<AppState>, Path(id): Path<i64>) -> ApiResult<Json<Value>> {
    to_json(runs::get_run(&state.store.pool, id).await?)
}

/// Body of `POST /schedules`.
#[derive(Debug, Deserialize, utoipa::ToSchema)]
#[serde(deny_unknown_fields)]
pub struct CreateSchedule {
    /// croner syntax, UTC: 5 fields, or 6 with seconds first.
    pub cron: Option<String>,
    /// Sequence ids or names.
    #[serde(default)]
    pub sequences: Vec<Value>,
    pub stages: Vec<String>,
    #[serde(default)]
    pub params: Value,
    /// Also relabel a sequence (of `sequences`, or any when empty) when a
    /// new detection set arrives for it.
    #[serde(default)]
    pub on_new_detections: bool,
}

#[utoipa::path(post, path = "/api/v1/schedules", request_body = CreateSchedule,
    responses((status = 201, description = "the schedule"), (status = 400, description = "bad cron, sequence or stage, field named")))]
pub async fn create_schedule(
    State(state): State<AppState>,
    caller: crate::auth::Caller,
    body: Result<Json<CreateSchedule>, axum::extract::rejection::JsonRejection>,
) -> ApiResult<(StatusCode, Json<Value>)> {
    let Json(body) = body.map_err(|e| ApiError::bad_request(format!("request body: {e}")))?;
    if let Some(c) = &body.cron {
        parse_cron(c)?;
    } else if !body.on_new_detections {
        return Err(ApiError::bad_request(
            "invalid cron: missing (give a cron expression, or on_new_detections: true)",
        ));
    }
    if body.cron.is_some() && body.sequences.is_empty() {
        return Err(ApiError::bad_request(
            "invalid sequences: a cron schedule needs at least one sequence",
        ));
    }
    let mut ids = Vec::with_capacity(body.sequences.len());
    for (i, s) in body.sequences.iter().enumerate() {
        let key = match s {
            Value::String(s) => s.clone(),
            Value::Number(n) => n.to_string(),
            other => {
                return Err(ApiError::bad_request(format!(
                    "invalid sequences[{i}]: expected a sequence id or name, got {other}"
                )));
            }
        };
        let seq = seqs::resolve_sequence(&state.store.pool, &key)
            .await
            .map_err(|e| ApiError::bad_request(format!("invalid sequences[{i}]: {e}")))?;
        ids.push(seq.id);
    }
    // Plan once now so a bad stage list is a 400 here, not a failed fire later.
    plan_run(0, Some(body.stages.as_slice()), &body.params, None, None)?;
    let s = schedules::create_schedule(
        &state.store.pool,
        &schedules::NewSchedule {
            cron: body.cron,
            on_new_detections: body.on_new_detections,
            sequences: ids,
            stages: body.stages,
            params: if body.params.is_null() {
                json!({})
            } else {
                body.params
            },
        },
    )
    .await?;
    crate::auth::record_author(
        &state.store,
        radlab_store::users::Authored::Schedule(s.id),
        &caller,
    )
    .await?;
    Ok((StatusCode::CREATED, to_json(s)?))
}

#[utoipa::path(get, path = "/api/v1/schedules", responses((status = 200, description = "{items: [schedule], total}")))]
pub async fn list_schedules(State(state): State<AppState>) -> ApiResult<Json<Value>> {
    let items = schedules::list_schedules(&state.store.pool).await?;
    let total = items.len();
    Ok(Json(json!({"items": items, "total": total})))
}

#[utoipa::path(get, path = "/api/v1/schedules/{id}", params(("id" = i64, Path)),
    responses((status = 200, description = "the schedule with its fires")))]
pub async fn get_schedule(
    State(state): State<AppState>,
    Path(id): Path<i64>,
) -> ApiResult<Json<Value>> {
    let s = schedules::get_schedule(&state.store.pool, id).await?;
    let fires = schedules::list_fires(&state.store.pool, id).await?;
    let mut v = serde_json::to_value(s).map_err(|e| ApiError::bad_request(e.to_string()))?;
    v["fire_list"] =
        serde_json::to_value(fires).map_err(|e| ApiError::bad_request(e.to_string()))?;
    Ok(Json(v))
}

#[utoipa::path(delete, path = "/api/v1/schedules/{id}", params(("id" = i64, Path)), responses((status = 204, description = "deleted")))]
pub async fn delete_schedule(
    State(state): State<AppState>,
    Path(id): Path<i64>,
) -> ApiResult<StatusCode> {
    schedules::delete_schedule(&state.store.pool, id).await?;
    Ok(StatusCode::NO_CONTENT)
}

/// Query of the diff.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DiffQuery {
    /// A matched box whose centre moved more than this is `moved` (default 0.1 m).
    pub move_threshold_m: Option<f64>,
    /// Minimum IoU for boxes matched without a common track id (default 0.1).
    pub min_iou: Option<f64>,
    /// Entries listed per category (default 1000; counts are complete).
    pub max_listed: Option<usize>,
}

#[utoipa::path(get, path = "/api/v1/label-versions/{a}/diff/{b}", params(("a" = i64, Path), ("b" = i64, Path),
    ("move_threshold_m" = Option<f64>, Query), ("min_iou" = Option<f64>, Query), ("max_listed" = Option<usize>, Query)),
    responses((status = 200, description = "{a, b, scans_compared, num_added, num_removed, num_moved, num_unchanged, added, removed, moved}")))]
pub async fn diff(
    State(state): State<AppState>,
    Path((a, b)): Path<(i64, i64)>,
    q: Result<Query<DiffQuery>, axum::extract::rejection::QueryRejection>,
) -> ApiResult<Json<Value>> {
    let Query(q) = q.map_err(|e| ApiError::bad_request(format!("query: {e}")))?;
    let mut opt = DiffOptions::default();
    if let Some(t) = q.move_threshold_m {
        if !(t.is_finite() && t >= 0.0) {
            return Err(ApiError::bad_request(format!(
                "query parameter move_threshold_m must be a finite number >= 0, got {t}"
            )));
        }
        opt.move_threshold_m = t;
    }
    if let Some(t) = q.min_iou {
        if !(t > 0.0 && t <= 1.0) {
            return Err(ApiError::bad_request(format!(
                "query parameter min_iou must be in (0, 1], got {t}"
            )));
        }
        opt.min_iou = t;
    }
    if let Some(n) = q.max_listed {
        opt.max_listed = n.min(100_000);
    }
    let va = labels::get_label_version(&state.store.pool, a).await?;
    let vb = labels::get_label_version(&state.store.pool, b).await?;
    if va.frame != vb.frame {
        return Err(ApiError::bad_request(format!(
            "label versions {a} and {b} are in different frames ({:?} vs {:?}): transfer one first",
            va.frame, vb.frame
        )));
    }
    let d = diff_versions(&state.store.pool, a, b, opt).await?;
    let mut v = serde_json::to_value(d).map_err(|e| ApiError::bad_request(e.to_string()))?;
    v["a"] = json!(a);
    v["b"] = json!(b);
    v["move_threshold_m"] = json!(opt.move_threshold_m);
    v["min_iou"] = json!(opt.min_iou);
    Ok(Json(v))
}
