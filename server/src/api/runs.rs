//! Label runs, schedules and version diffs.

use axum::Json;
use axum::extract::State;
use axum::http::StatusCode;
use radlab_store::{labels, runs, schedules, sequences as seqs};
use radlab_workers::diff::{DiffOptions, diff_versions};
use radlab_workers::scheduler::parse_cron;
use radlab_workers::stages::plan_run;
use serde_json::json;

use super::AppState;
use super::extract::{ApiJson, ApiJsonOrEmpty, ApiPath, ApiQuery};
use super::types::{
    CreateRun, CreateSchedule, DiffQuery, FireDto, RunDto, ScheduleDetail, ScheduleDto,
    ScheduleList, SequenceRef, VersionDiffDto,
};
use crate::error::{ApiError, ApiResult, ErrorBody};

#[utoipa::path(post, path = "/api/v1/sequences/{id}/label-runs", params(("id" = i64, Path, description = "sequence id")),
    request_body(content = CreateRun, description = "optional: an empty body runs the default stages", content_type = "application/json"),
    responses((status = 202, description = "the run and its jobs (the first run when the idempotency key was used before)", body = RunDto),
              (status = 400, description = "unknown or unavailable stage, field named", body = ErrorBody),
              (status = 404, description = "no such sequence", body = ErrorBody)))]
pub async fn create_run(
    State(state): State<AppState>,
    caller: crate::auth::Caller,
    ApiPath(id): ApiPath<i64>,
    ApiJsonOrEmpty(body): ApiJsonOrEmpty<CreateRun>,
) -> ApiResult<(StatusCode, Json<RunDto>)> {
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
    Ok((StatusCode::ACCEPTED, Json(run.try_into()?)))
}

#[utoipa::path(get, path = "/api/v1/label-runs/{id}", params(("id" = i64, Path, description = "run id")),
    responses((status = 200, description = "the run and its jobs", body = RunDto),
              (status = 404, description = "no such run", body = ErrorBody)))]
pub async fn get_run(
    State(state): State<AppState>,
    ApiPath(id): ApiPath<i64>,
) -> ApiResult<Json<RunDto>> {
    Ok(Json(
        runs::get_run(&state.store.pool, id).await?.try_into()?,
    ))
}

#[utoipa::path(post, path = "/api/v1/schedules", request_body = CreateSchedule,
    responses((status = 201, description = "the schedule", body = ScheduleDto),
              (status = 400, description = "bad cron, sequence or stage, field named", body = ErrorBody)))]
pub async fn create_schedule(
    State(state): State<AppState>,
    caller: crate::auth::Caller,
    ApiJson(body): ApiJson<CreateSchedule>,
) -> ApiResult<(StatusCode, Json<ScheduleDto>)> {
    if let Some(c) = &body.cron {
        parse_cron(c)?;
    } else if !body.on_new_detections {
        return Err(ApiError::bad_field(
            "cron",
            "invalid cron: missing (give a cron expression, or on_new_detections: true)",
        ));
    }
    if body.cron.is_some() && body.sequences.is_empty() {
        return Err(ApiError::bad_field(
            "sequences",
            "invalid sequences: a cron schedule needs at least one sequence",
        ));
    }
    let mut ids = Vec::with_capacity(body.sequences.len());
    for (i, s) in body.sequences.iter().enumerate() {
        // A JSON number is an id, a JSON string always a name: the name
        // "1" is not sequence 1.
        let seq = match s {
            SequenceRef::Id(n) => seqs::get_sequence(&state.store.pool, *n).await,
            SequenceRef::Name(name) => seqs::find_sequence_by_name(&state.store.pool, name).await,
        };
        let seq = seq.map_err(|e| {
            ApiError::bad_field(
                format!("sequences[{i}]"),
                format!("invalid sequences[{i}]: {}", ApiError::from(e).message()),
            )
        })?;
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
    Ok((StatusCode::CREATED, Json(s.into())))
}

#[utoipa::path(get, path = "/api/v1/schedules",
    responses((status = 200, description = "the schedules", body = ScheduleList)))]
pub async fn list_schedules(State(state): State<AppState>) -> ApiResult<Json<ScheduleList>> {
    let items: Vec<ScheduleDto> = schedules::list_schedules(&state.store.pool)
        .await?
        .into_iter()
        .map(Into::into)
        .collect();
    let total = items.len() as i64;
    Ok(Json(ScheduleList { items, total }))
}

#[utoipa::path(get, path = "/api/v1/schedules/{id}", params(("id" = i64, Path, description = "schedule id")),
    responses((status = 200, description = "the schedule with its fires", body = ScheduleDetail),
              (status = 404, description = "no such schedule", body = ErrorBody)))]
pub async fn get_schedule(
    State(state): State<AppState>,
    ApiPath(id): ApiPath<i64>,
) -> ApiResult<Json<ScheduleDetail>> {
    let s = schedules::get_schedule(&state.store.pool, id).await?;
    let fires = schedules::list_fires(&state.store.pool, id).await?;
    Ok(Json(ScheduleDetail {
        schedule: s.into(),
        fire_list: fires.into_iter().map(FireDto::from).collect(),
    }))
}

#[utoipa::path(delete, path = "/api/v1/schedules/{id}", params(("id" = i64, Path, description = "schedule id")),
    responses((status = 204, description = "deleted"),
              (status = 404, description = "no such schedule", body = ErrorBody)))]
pub async fn delete_schedule(
    State(state): State<AppState>,
    ApiPath(id): ApiPath<i64>,
) -> ApiResult<StatusCode> {
    schedules::delete_schedule(&state.store.pool, id).await?;
    Ok(StatusCode::NO_CONTENT)
}

#[utoipa::path(get, path = "/api/v1/label-versions/{a}/diff/{b}",
    params(("a" = i64, Path, description = "label version id (from)"), ("b" = i64, Path, description = "label version id (to)"), DiffQuery),
    responses((status = 200, description = "boxes added, removed and moved from a to b, scan by scan", body = VersionDiffDto),
              (status = 400, description = "a bad query value, the parameter named, or versions in different frames", body = ErrorBody),
              (status = 404, description = "no such label version", body = ErrorBody)))]
pub async fn diff(
    State(state): State<AppState>,
    ApiPath((a, b)): ApiPath<(i64, i64)>,
    ApiQuery(q): ApiQuery<DiffQuery>,
) -> ApiResult<Json<VersionDiffDto>> {
    let mut opt = DiffOptions::default();
    if let Some(t) = q.move_threshold_m {
        if !(t.is_finite() && t >= 0.0) {
            return Err(ApiError::bad_field(
                "move_threshold_m",
                format!("query parameter move_threshold_m must be a finite number >= 0, got {t}"),
            ));
        }
        opt.move_threshold_m = t;
    }
    if let Some(t) = q.min_iou {
        if !(t > 0.0 && t <= 1.0) {
            return Err(ApiError::bad_field(
                "min_iou",
                format!("query parameter min_iou must be in (0, 1], got {t}"),
            ));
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
    Ok(Json(VersionDiffDto::new(
        a,
        b,
        opt.move_threshold_m,
        opt.min_iou,
        d,
    )))
}
