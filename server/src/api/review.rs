//! Review and annotation: drafts, scan edits with optimistic concurrency
//! (ETag / If-Match), edit history and undo, tracks (keyframe
//! interpolation at each box's own t*, split, merge), review states,
//! comments, publishing, and the per-vehicle Doppler estimate of a box
//! being drawn.
//!
//! The storage rules are in `radlab_store::review`; the geometry in
//! `radlab_core::annotate`. Handlers validate every value before a
//! transaction starts; each edit is one transaction.

use std::collections::{BTreeMap, HashMap};
use std::sync::Arc;

use axum::Json;
use axum::extract::State;
use axum::http::{HeaderMap, HeaderValue, StatusCode, header};
use axum::response::{IntoResponse, Response};
use radlab_core::annotate::{
    InterpolationMethod, WorldKeyframe, WorldPath, drawn_box_time_us, lift_keyframe,
    linear_in_radar_frame, place_in_scan,
};
use radlab_core::boreas::{RadarDecodeOptions, decode_radar_png};
use radlab_core::doppler::undistort::{UndistortOptions, undistort};
use radlab_core::doppler::vehicle::{VehicleDopplerEstimator, VehicleParams};
use radlab_core::labels::{LabelBox, LabelFrame};
use radlab_core::transfer::{ScanTiming, sensor_pose_at};
use radlab_store::labels::{self, EditState, LabelVersion};
use radlab_store::review::{self, Author, EditAction, EditError, EditOp, ReviewTarget};
use radlab_store::{now_us, sequences as seqs};

use super::AppState;
use super::extract::{ApiJson, ApiJsonOrEmpty, ApiPath, ApiQuery};
use super::review_types::*;
use super::types::{LabelVersionDto, Page, UndistortSource};
use crate::auth::Caller;
use crate::error::{ApiError, ApiResult, ConflictKind, ErrorBody};

fn author(c: &Caller) -> Author<'_> {
    Author {
        user_id: Some(c.user_id),
        name: &c.name,
    }
}

fn published(id: i64) -> ApiError {
    ApiError::conflict(
        ConflictKind::VersionPublished,
        format!(
            "label version {id} is published and immutable: create a draft of it (POST /api/v1/label-versions/{id}/drafts) and edit that"
        ),
    )
}

async fn editable(state: &AppState, id: i64) -> ApiResult<LabelVersion> {
    let v = labels::get_label_version(&state.store.pool, id).await?;
    if v.edit_state == EditState::Published {
        return Err(published(id));
    }
    Ok(v)
}

/// `ts` must be a scan of the version (or of its parent), or a sensor
/// timestamp of the sequence in the version's frame.
async fn check_scan(state: &AppState, v: &LabelVersion, ts: i64) -> ApiResult<()> {
    let pool = &state.store.pool;
    let known = match v.frame {
        LabelFrame::Radar => seqs::radar_scan_at(pool, v.sequence_id, ts)
            .await?
            .is_some(),
        LabelFrame::Lidar => seqs::has_lidar_frame_at(pool, v.sequence_id, ts).await?,
    };
    if known {
        return Ok(());
    }
    let mut conn = pool.acquire().await.map_err(radlab_store::Error::from)?;
    let (scans, _) = review::version_scans(&mut conn, v.id, 0, i64::MAX).await?;
    if scans.iter().any(|s| s.timestamp_us == ts) {
        return Ok(());
    }
    Err(ApiError::not_found(format!(
        "timestamp_us {ts} is not a {} of sequence {} (label version {})",
        match v.frame {
            LabelFrame::Radar => "radar scan",
            LabelFrame::Lidar => "lidar frame",
        },
        v.sequence_id,
        v.id
    )))
}

fn with_etag<T: serde::Serialize>(status: StatusCode, etag: &str, body: T) -> Response {
    let mut r = (status, Json(body)).into_response();
    if let Ok(h) = HeaderValue::from_str(etag) {
        r.headers_mut().insert(header::ETAG, h);
    }
    r
}

fn conflict_response(current: review::ScanState, message: String) -> Response {
    let (status, code) = (StatusCode::CONFLICT, "edit_conflict");
    let etag = current.etag.clone();
    with_etag(
        status,
        &etag,
        EditConflictBody {
            error: crate::error::ErrorDetail {
                code: code.to_string(),
                message,
                field: None,
            },
            current: current.into(),
        },
    )
}

// ------------------------------------------------------------------ drafts

#[utoipa::path(post, path = "/api/v1/label-versions/{id}/drafts",
    params(("id" = i64, Path, description = "the published label version to draft from")),
    responses((status = 201, description = "the new draft: same kind and frame, parents [id], state draft", body = LabelVersionDto),
              (status = 404, description = "no such label version", body = ErrorBody),
              (status = 409, description = "the parent is itself a draft (publish it first)", body = ErrorBody)))]
pub async fn create_draft(
    State(state): State<AppState>,
    caller: Caller,
    ApiPath(id): ApiPath<i64>,
) -> ApiResult<(StatusCode, Json<LabelVersionDto>)> {
    let parent = labels::get_label_version(&state.store.pool, id).await?;
    let mut tx = state.begin().await?;
    let draft = review::create_draft(&mut tx, &parent, &author(&caller), now_us()).await?;
    tx.commit().await.map_err(radlab_store::Error::from)?;
    let v = labels::get_label_version(&state.store.pool, draft).await?;
    Ok((StatusCode::CREATED, Json(v.into())))
}

#[utoipa::path(post, path = "/api/v1/label-versions/{id}/publish",
    params(("id" = i64, Path, description = "a draft")),
    responses((status = 200, description = "the version, now published and immutable", body = LabelVersionDto),
              (status = 404, description = "no such label version", body = ErrorBody),
              (status = 409, description = "already published", body = ErrorBody)))]
pub async fn publish(
    State(state): State<AppState>,
    caller: Caller,
    ApiPath(id): ApiPath<i64>,
) -> ApiResult<Json<LabelVersionDto>> {
    editable(&state, id).await?;
    let mut tx = state.begin().await?;
    review::publish(&mut tx, id, &author(&caller), now_us()).await?;
    tx.commit().await.map_err(radlab_store::Error::from)?;
    Ok(Json(
        labels::get_label_version(&state.store.pool, id)
            .await?
            .into(),
    ))
}

// ------------------------------------------------------------------- scans

#[utoipa::path(get, path = "/api/v1/label-versions/{id}/scans",
    params(("id" = i64, Path, description = "label version id"), Page),
    responses((status = 200, description = "the version's scans in time order with box counts and review states", body = ScanSummaryList),
              (status = 404, description = "no such label version", body = ErrorBody)))]
pub async fn list_scans(
    State(state): State<AppState>,
    ApiPath(id): ApiPath<i64>,
    ApiQuery(page): ApiQuery<Page>,
) -> ApiResult<Json<ScanSummaryList>> {
    let (offset, limit) = page.resolve()?;
    labels::get_label_version(&state.store.pool, id).await?;
    let mut conn = state.conn().await?;
    let (items, total) = review::version_scans(&mut conn, id, offset, limit).await?;
    Ok(Json(ScanSummaryList {
        items: items
            .into_iter()
            .map(|s| ScanSummaryDto {
                timestamp_us: s.timestamp_us,
                num_boxes: s.num_boxes,
                review_state: s.review_state,
            })
            .collect(),
        total,
    }))
}

#[utoipa::path(get, path = "/api/v1/label-versions/{id}/scans/{timestamp_us}",
    params(("id" = i64, Path, description = "label version id"), ("timestamp_us" = i64, Path, description = "scan (radar) or frame (lidar) timestamp")),
    responses((status = 200, description = "the scan's boxes (each with box_id) and its etag (also the ETag header)", body = ScanStateDto),
              (status = 404, description = "no such label version or scan", body = ErrorBody)))]
pub async fn get_scan(
    State(state): State<AppState>,
    ApiPath((id, ts)): ApiPath<(i64, i64)>,
) -> ApiResult<Response> {
    let v = labels::get_label_version(&state.store.pool, id).await?;
    check_scan(&state, &v, ts).await?;
    let mut conn = state.conn().await?;
    let s = review::scan_state(&mut conn, id, ts).await?;
    let etag = s.etag.clone();
    Ok(with_etag(StatusCode::OK, &etag, ScanStateDto::from(s)))
}

/// The revision an `If-Match` value names for scan `ts` of `id`, or `None`
/// when it names another scan or is not one of ours (then it is stale).
fn revision_of_etag(value: &str, id: i64, ts: i64) -> Option<i64> {
    let v = value.trim().trim_start_matches("W/").trim_matches('"');
    let mut parts = v.rsplitn(2, '-');
    let rev: i64 = parts.next()?.parse().ok()?;
    let rest = parts.next()?;
    (rest == format!("{id}-{ts}")).then_some(rev)
}

const MAX_SIZE_M: f64 = 50.0;
const MAX_COORD_M: f64 = 2000.0;
const SOURCES: [&str; 4] = ["auto", "manual", "interpolated", "proposal"];

fn check_text(at: &str, field: &str, v: &str) -> ApiResult<()> {
    if v.is_empty() || v.chars().count() > 64 {
        return Err(ApiError::Unprocessable(
            crate::error::UnprocessableKind::InvalidValue,
            format!("{at}.{field}: must be 1 to 64 characters, got {:?}", v),
        ));
    }
    Ok(())
}

fn invalid(message: String) -> ApiError {
    ApiError::Unprocessable(crate::error::UnprocessableKind::InvalidValue, message)
}

fn check_number(at: &str, field: &str, v: f64) -> ApiResult<()> {
    let ok = v.is_finite()
        && match field {
            "l" | "w" | "h" => v > 0.0 && v <= MAX_SIZE_M,
            "score" => (0.0..=1.0).contains(&v),
            "x" | "y" | "z" => v.abs() <= MAX_COORD_M,
            "vx" | "vy" => v.abs() <= 150.0,
            _ => v.abs() <= 1e3,
        };
    if ok {
        return Ok(());
    }
    let range = match field {
        "l" | "w" | "h" => format!("a size in (0, {MAX_SIZE_M}] m"),
        "score" => "in [0, 1]".into(),
        "x" | "y" | "z" => format!("within {MAX_COORD_M} m of the sensor"),
        "vx" | "vy" => "a speed within 150 m/s".into(),
        _ => "a finite angle".into(),
    };
    Err(invalid(format!("{at}.{field}: must be {range}, got {v}")))
}

fn check_box(at: &str, b: &LabelBox) -> ApiResult<()> {
    for (f, v) in [
        ("x", Some(b.x)),
        ("y", Some(b.y)),
        ("z", b.z),
        ("yaw", Some(b.yaw)),
        ("l", Some(b.l)),
        ("w", Some(b.w)),
        ("h", b.h),
        ("vx", b.vx),
        ("vy", b.vy),
        ("score", b.score),
    ] {
        if let Some(v) = v {
            check_number(at, f, v)?;
        }
    }
    check_text(at, "class", &b.class)?;
    if let Some(t) = &b.track_id {
        check_text(at, "track_id", t)?;
    }
    if let Some(id) = &b.box_id {
        check_text(at, "box_id", id)?;
    }
    if let Some(s) = &b.source
        && !SOURCES.contains(&s.as_str())
    {
        return Err(invalid(format!(
            "{at}.source: must be one of {SOURCES:?}, got {s:?}"
        )));
    }
    if let Some(d) = &b.doppler
        && d.pairs_used > d.pairs_total
    {
        return Err(invalid(format!(
            "{at}.doppler: pairs_used {} > pairs_total {}",
            d.pairs_used, d.pairs_total
        )));
    }
    Ok(())
}

fn check_op(i: usize, op: &EditOp) -> ApiResult<()> {
    let at = format!("ops[{i}]");
    match op {
        EditOp::Add { r#box } => check_box(&format!("{at}.box"), r#box),
        EditOp::Update { box_id, set } => {
            check_text(&at, "box_id", box_id)?;
            let set_at = format!("{at}.set");
            for (f, v) in [
                ("x", set.x),
                ("y", set.y),
                ("z", set.z),
                ("yaw", set.yaw),
                ("l", set.l),
                ("w", set.w),
                ("h", set.h),
                ("vx", set.vx),
                ("vy", set.vy),
                ("score", set.score),
            ] {
                if let Some(v) = v {
                    check_number(&set_at, f, v)?;
                }
            }
            if let Some(c) = &set.class {
                check_text(&set_at, "class", c)?;
            }
            if let Some(Some(t)) = &set.track_id {
                check_text(&set_at, "track_id", t)?;
            }
            if let Some(s) = &set.source
                && !SOURCES.contains(&s.as_str())
            {
                return Err(invalid(format!(
                    "{set_at}.source: must be one of {SOURCES:?}, got {s:?}"
                )));
            }
            Ok(())
        }
        EditOp::Delete { box_id } => check_text(&at, "box_id", box_id),
        EditOp::Put { .. } => Err(invalid(format!("{at}.op: put is internal"))),
    }
}

/// Row timing of a radar scan, from the cache or the file.
pub(crate) async fn scan_timing(
    state: &AppState,
    scan: &seqs::RadarScanRow,
) -> ApiResult<Arc<(Vec<i64>, Vec<f64>)>> {
    if let Some(t) = state.cached_timing(scan.id) {
        return Ok(t);
    }
    let file = seqs::get_file(&state.store.pool, scan.file_id).await?;
    let bytes = state.store.read_file(&file).await?;
    let seq = seqs::get_sequence(&state.store.pool, scan.sequence_id).await?;
    let calib = seq.calibration()?;
    let res = scan.resolution_m;
    let name = file.rel_path.clone();
    let timing = tokio::task::spawn_blocking(move || -> ApiResult<(Vec<i64>, Vec<f64>)> {
        let opts = RadarDecodeOptions {
            resolution_m: Some(res),
            range_offset_m: calib.radar_offset_m,
        };
        let s = decode_radar_png(&bytes, &name, &opts)?;
        let az = (0..s.num_azimuths()).map(|i| s.azimuth_rad(i)).collect();
        Ok((s.timestamps_us.clone(), az))
    })
    .await??;
    let t = Arc::new(timing);
    state.cache_timing(scan.id, t.clone());
    Ok(t)
}

/// Gives added radar boxes without `t_us` their azimuth-crossing time.
async fn stamp_added_boxes(
    state: &AppState,
    v: &LabelVersion,
    ts: i64,
    ops: &mut [EditOp],
) -> ApiResult<()> {
    if v.frame != LabelFrame::Radar
        || !ops
            .iter()
            .any(|o| matches!(o, EditOp::Add { r#box } if r#box.t_us.is_none()))
    {
        return Ok(());
    }
    let Some(scan) = seqs::radar_scan_at(&state.store.pool, v.sequence_id, ts).await? else {
        return Ok(());
    };
    let timing = scan_timing(state, &scan).await?;
    let st = ScanTiming::new(&timing.0, &timing.1)?;
    for op in ops {
        if let EditOp::Add { r#box } = op
            && r#box.t_us.is_none()
        {
            r#box.t_us = Some(drawn_box_time_us(&st, r#box.x, r#box.y));
        }
    }
    Ok(())
}

fn edit_error(e: EditError) -> ApiError {
    match e {
        EditError::Published(id) => published(id),
        EditError::BadOp { .. } => invalid(e.to_string()),
        EditError::UndoConflict(m) => ApiError::conflict(ConflictKind::UndoConflict, m),
        EditError::Stale { .. } => ApiError::conflict(ConflictKind::EditConflict, e.to_string()),
        EditError::Store(s) => s.into(),
    }
}

#[utoipa::path(patch, path = "/api/v1/label-versions/{id}/scans/{timestamp_us}",
    params(("id" = i64, Path, description = "a draft"), ("timestamp_us" = i64, Path, description = "scan (radar) or frame (lidar) timestamp"),
           ("If-Match" = String, Header, description = "the etag of the scan state the edit is based on")),
    request_body = PatchBody,
    responses((status = 200, description = "the new scan state, its etag and the edit id", body = EditedScanDto),
              (status = 404, description = "no such label version or scan", body = ErrorBody),
              (status = 409, description = "edit_conflict (stale etag; the body carries the current state) or version_published (the error alone)", body = PatchConflictBody),
              (status = 422, description = "a bad op: ops[i] and the field named", body = ErrorBody),
              (status = 428, description = "no If-Match header", body = ErrorBody)))]
pub async fn patch_scan(
    State(state): State<AppState>,
    caller: Caller,
    ApiPath((id, ts)): ApiPath<(i64, i64)>,
    headers: HeaderMap,
    ApiJson(body): ApiJson<PatchBody>,
) -> ApiResult<Response> {
    let if_match = headers
        .get(header::IF_MATCH)
        .and_then(|h| h.to_str().ok())
        .map(str::to_string)
        .ok_or_else(|| {
            ApiError::PreconditionRequired(format!(
                "PATCH of scan {ts} of label version {id} needs an If-Match header with the scan's etag \
                 (GET /api/v1/label-versions/{id}/scans/{ts})"
            ))
        })?;
    let v = editable(&state, id).await?;
    check_scan(&state, &v, ts).await?;
    if body.ops.is_empty() {
        return Err(ApiError::bad_field("ops", "ops must not be empty"));
    }
    let mut ops: Vec<EditOp> = body.ops.into_iter().map(Into::into).collect();
    for (i, op) in ops.iter().enumerate() {
        check_op(i, op)?;
    }
    stamp_added_boxes(&state, &v, ts, &mut ops).await?;
    let expected = revision_of_etag(&if_match, id, ts);
    let mut tx = state.begin().await?;
    let applied = review::apply_edit(
        &mut tx,
        id,
        ts,
        Some(expected.unwrap_or(-1)),
        &ops,
        EditAction::Patch,
        None,
        &author(&caller),
        now_us(),
    )
    .await;
    match applied {
        Ok(a) => {
            // Keyframes this edit set or moved re-interpolate their track's
            // neighbouring segments (those already interpolated).
            let keyed: Vec<String> = a
                .state
                .boxes
                .iter()
                .filter(|b| b.keyframe == Some(true) && touched(&ops, b.box_id.as_deref()))
                .filter_map(|b| b.track_id.clone())
                .collect();
            tx.commit().await.map_err(radlab_store::Error::from)?;
            for track in keyed {
                reinterpolate_around(&state, &v, &track, ts, &caller).await?;
            }
            let etag = a.state.etag.clone();
            // Re-read: a re-interpolation does not touch keyframe scans, so
            // the state answered is the edit's.
            Ok(with_etag(
                StatusCode::OK,
                &etag,
                EditedScanDto {
                    timestamp_us: a.state.timestamp_us,
                    boxes: a.state.boxes.into_iter().map(Into::into).collect(),
                    etag: a.state.etag,
                    edit_id: a.edit_id,
                },
            ))
        }
        Err(EditError::Stale { .. }) => {
            drop(tx);
            let mut conn = state.conn().await?;
            let current = review::scan_state(&mut conn, id, ts).await?;
            let msg = format!(
                "scan {ts} of label version {id} changed since etag {if_match} (now {}): nothing was written; \
                 the current state is in `current`, re-apply your edit to it with If-Match {}",
                current.etag, current.etag
            );
            Ok(conflict_response(current, msg))
        }
        Err(e) => Err(edit_error(e)),
    }
}

fn touched(ops: &[EditOp], id: Option<&str>) -> bool {
    let Some(id) = id else { return false };
    ops.iter().any(|o| match o {
        EditOp::Add { r#box } => r#box.box_id.as_deref() == Some(id) || r#box.box_id.is_none(),
        EditOp::Update { box_id, .. } | EditOp::Delete { box_id } | EditOp::Put { box_id, .. } => {
            box_id == id
        }
    })
}

#[utoipa::path(get, path = "/api/v1/label-versions/{id}/history",
    params(("id" = i64, Path, description = "label version id"), Page),
    responses((status = 200, description = "the draft's edits, newest first", body = HistoryList),
              (status = 404, description = "no such label version", body = ErrorBody)))]
pub async fn history(
    State(state): State<AppState>,
    ApiPath(id): ApiPath<i64>,
    ApiQuery(page): ApiQuery<Page>,
) -> ApiResult<Json<HistoryList>> {
    let (offset, limit) = page.resolve()?;
    labels::get_label_version(&state.store.pool, id).await?;
    let mut conn = state.conn().await?;
    let (items, total) = review::history(&mut conn, id, offset, limit).await?;
    Ok(Json(HistoryList {
        items: items.into_iter().map(Into::into).collect(),
        total,
    }))
}

#[utoipa::path(post, path = "/api/v1/label-versions/{id}/edits/{edit_id}/undo",
    params(("id" = i64, Path, description = "a draft"), ("edit_id" = i64, Path, description = "the edit to undo (an undo edit: redo)")),
    responses((status = 200, description = "the scan after the undo, and the undo's own edit id", body = EditedScanDto),
              (status = 404, description = "no such label version or edit", body = ErrorBody),
              (status = 409, description = "undo_conflict: a box the edit touched changed since, or the edit was undone already; version_published", body = ErrorBody)))]
pub async fn undo(
    State(state): State<AppState>,
    caller: Caller,
    ApiPath((id, edit_id)): ApiPath<(i64, i64)>,
) -> ApiResult<Response> {
    editable(&state, id).await?;
    let mut tx = state.begin().await?;
    let a = review::undo(&mut tx, id, edit_id, &author(&caller), now_us())
        .await
        .map_err(edit_error)?;
    tx.commit().await.map_err(radlab_store::Error::from)?;
    let etag = a.state.etag.clone();
    Ok(with_etag(
        StatusCode::OK,
        &etag,
        EditedScanDto {
            timestamp_us: a.state.timestamp_us,
            boxes: a.state.boxes.into_iter().map(Into::into).collect(),
            etag: a.state.etag,
            edit_id: a.edit_id,
        },
    ))
}

// ------------------------------------------------------------------ tracks

async fn track_dto(state: &AppState, id: i64, track_id: &str) -> ApiResult<TrackDto> {
    let mut conn = state.conn().await?;
    let boxes = review::track_boxes(&mut conn, id, track_id).await?;
    Ok(TrackDto {
        track_id: track_id.to_string(),
        boxes: boxes
            .into_iter()
            .map(|(ts, b)| TrackBoxDto {
                timestamp_us: ts,
                b: b.into(),
            })
            .collect(),
    })
}

#[utoipa::path(get, path = "/api/v1/label-versions/{id}/tracks/{track_id}",
    params(("id" = i64, Path, description = "label version id"), ("track_id" = String, Path, description = "track id")),
    responses((status = 200, description = "the track's boxes in time order", body = TrackDto),
              (status = 404, description = "no such label version", body = ErrorBody)))]
pub async fn get_track(
    State(state): State<AppState>,
    ApiPath((id, track_id)): ApiPath<(i64, String)>,
) -> ApiResult<Json<TrackDto>> {
    labels::get_label_version(&state.store.pool, id).await?;
    Ok(Json(track_dto(&state, id, &track_id).await?))
}

/// One scan's interpolated box to write: `(scan ts, box id, box)`.
type Planned = (i64, String, LabelBox);

/// Plans the interpolated boxes of `track_id` between its keyframes
/// (only segments overlapping `window_us`, when given).
async fn plan_interpolation(
    state: &AppState,
    v: &LabelVersion,
    track_id: &str,
    method: InterpolationMethod,
    window_us: Option<(i64, i64)>,
) -> ApiResult<Vec<Planned>> {
    if v.frame != LabelFrame::Radar {
        return Err(ApiError::unprocessable(format!(
            "label version {} is in the lidar frame: interpolation at each box's own t* runs on radar-frame versions",
            v.id
        )));
    }
    let boxes = {
        let mut conn = state.conn().await?;
        review::track_boxes(&mut conn, v.id, track_id).await?
    };
    let keys: Vec<&(i64, LabelBox)> = boxes
        .iter()
        .filter(|(_, b)| b.keyframe == Some(true))
        .collect();
    if keys.len() < 2 {
        return Err(invalid(format!(
            "track {track_id:?} of label version {} has {} keyframe(s): mark at least 2 (keyframe: true) to interpolate",
            v.id,
            keys.len()
        )));
    }
    if let Some(w) = keys.windows(2).find(|w| w[0].0 == w[1].0) {
        return Err(invalid(format!(
            "track {track_id:?} has two keyframes on scan {}",
            w[0].0
        )));
    }
    let poses = state.pose_track(v.sequence_id, "radar").await?;
    let (first, last) = (keys[0].0, keys[keys.len() - 1].0);
    let scans = seqs::radar_scans_between(&state.store.pool, v.sequence_id, first, last).await?;
    let existing: HashMap<i64, &LabelBox> = boxes
        .iter()
        .filter(|(_, b)| b.keyframe != Some(true))
        .map(|(ts, b)| (*ts, b))
        .collect();
    // World keyframes (the keyframe box at its own time through the radar pose then).
    let mut world: Vec<WorldKeyframe> = Vec::with_capacity(keys.len());
    for (ts, b) in &keys {
        let t = b.t_us.unwrap_or(*ts);
        let pose = sensor_pose_at(&poses, t, radlab_core::annotate::POSE_EXTRAPOLATION_US)?;
        world.push(lift_keyframe(b, t, &pose.T_enu_sensor));
    }
    let path = match method {
        InterpolationMethod::Linear => None,
        m => Some(WorldPath::fit(&world, m)?),
    };
    let mut out = Vec::new();
    let mut k = 0usize;
    for scan in &scans {
        while k + 1 < keys.len() && keys[k + 1].0 <= scan.timestamp_us {
            k += 1;
        }
        if k + 1 >= keys.len() || scan.timestamp_us == keys[k].0 {
            continue;
        }
        let (ta, a) = keys[k];
        let (tb, b) = keys[k + 1];
        if let Some((lo, hi)) = window_us
            && (*tb < lo || *ta > hi)
        {
            continue;
        }
        let ts = scan.timestamp_us;
        let prev = existing.get(&ts);
        if let Some(p) = prev
            && p.source.as_deref() != Some("interpolated")
        {
            continue; // an auto or manual box stays
        }
        let mut nb = LabelBox {
            track_id: Some(track_id.to_string()),
            class: a.class.clone(),
            l: a.l,
            w: a.w,
            h: a.h,
            z: a.z,
            score: None,
            doppler: None,
            source: Some("interpolated".into()),
            box_id: None,
            keyframe: None,
            ..a.clone()
        };
        match &path {
            Some(path) => {
                let timing = scan_timing(state, scan).await?;
                let st = ScanTiming::new(&timing.0, &timing.1)?;
                let p = place_in_scan(path, &st, &poses)?;
                nb.x = p.x;
                nb.y = p.y;
                nb.yaw = p.yaw;
                nb.vx = Some(p.vx);
                nb.vy = Some(p.vy);
                nb.t_us = Some(p.t_us);
            }
            None => {
                let (x, y, yaw) = linear_in_radar_frame(a, *ta, b, *tb, ts);
                nb.x = x;
                nb.y = y;
                nb.yaw = yaw;
                nb.vx = None;
                nb.vy = None;
                nb.t_us = Some(ts);
            }
        }
        let id = prev
            .and_then(|p| p.box_id.clone())
            .unwrap_or_else(|| format!("{track_id}@{ts}"));
        out.push((ts, id, nb));
    }
    Ok(out)
}

async fn write_planned(
    state: &AppState,
    id: i64,
    planned: Vec<Planned>,
    action: EditAction,
    caller: &Caller,
) -> ApiResult<()> {
    let mut by_scan: BTreeMap<i64, Vec<EditOp>> = BTreeMap::new();
    for (ts, box_id, b) in planned {
        by_scan.entry(ts).or_default().push(EditOp::Put {
            box_id,
            r#box: Some(b),
        });
    }
    let mut tx = state.begin().await?;
    let now = now_us();
    for (ts, ops) in by_scan {
        review::apply_edit(
            &mut tx,
            id,
            ts,
            None,
            &ops,
            action,
            None,
            &author(caller),
            now,
        )
        .await
        .map_err(edit_error)?;
    }
    tx.commit().await.map_err(radlab_store::Error::from)?;
    Ok(())
}

async fn reinterpolate_around(
    state: &AppState,
    v: &LabelVersion,
    track: &str,
    ts: i64,
    caller: &Caller,
) -> ApiResult<()> {
    let has_interpolated = {
        let mut conn = state.conn().await?;
        review::track_boxes(&mut conn, v.id, track)
            .await?
            .iter()
            .any(|(_, b)| b.source.as_deref() == Some("interpolated"))
    };
    if !has_interpolated {
        return Ok(());
    }
    match plan_interpolation(state, v, track, InterpolationMethod::Auto, Some((ts, ts))).await {
        Ok(planned) => write_planned(state, v.id, planned, EditAction::Interpolate, caller).await,
        // Fewer than two keyframes now: nothing to re-interpolate.
        Err(ApiError::Unprocessable(..)) => Ok(()),
        Err(e) => Err(e),
    }
}

#[utoipa::path(post, path = "/api/v1/label-versions/{id}/tracks/{track_id}/interpolate",
    params(("id" = i64, Path, description = "a radar-frame draft"), ("track_id" = String, Path, description = "track id")),
    request_body(content = InterpolateBody, description = "optional; default method auto"),
    responses((status = 200, description = "the track's boxes after filling every scan between consecutive keyframes with source interpolated boxes, each at its own t* (existing auto or manual boxes stay)", body = TrackDto),
              (status = 404, description = "no such label version", body = ErrorBody),
              (status = 409, description = "version_published", body = ErrorBody),
              (status = 422, description = "fewer than 2 keyframes, a lidar-frame version, or no radar poses", body = ErrorBody)))]
pub async fn interpolate(
    State(state): State<AppState>,
    caller: Caller,
    ApiPath((id, track_id)): ApiPath<(i64, String)>,
    ApiJsonOrEmpty(body): ApiJsonOrEmpty<InterpolateBody>,
) -> ApiResult<Json<TrackDto>> {
    let v = editable(&state, id).await?;
    let method: InterpolationMethod = body.method.map(Into::into).unwrap_or_default();
    let planned = plan_interpolation(&state, &v, &track_id, method, None).await?;
    write_planned(&state, id, planned, EditAction::Interpolate, &caller).await?;
    Ok(Json(track_dto(&state, id, &track_id).await?))
}

#[utoipa::path(post, path = "/api/v1/label-versions/{id}/tracks/{track_id}/split",
    params(("id" = i64, Path, description = "a draft"), ("track_id" = String, Path, description = "track id")),
    request_body = SplitBody,
    responses((status = 200, description = "the new track (boxes at scans >= from_timestamp_us)", body = TrackDto),
              (status = 404, description = "no such label version", body = ErrorBody),
              (status = 409, description = "the new track id is in use, or version_published", body = ErrorBody),
              (status = 422, description = "nothing to split off", body = ErrorBody)))]
pub async fn split(
    State(state): State<AppState>,
    caller: Caller,
    ApiPath((id, track_id)): ApiPath<(i64, String)>,
    ApiJson(body): ApiJson<SplitBody>,
) -> ApiResult<Json<TrackDto>> {
    editable(&state, id).await?;
    let new_id = body
        .new_track_id
        .unwrap_or_else(|| format!("{track_id}-{}", body.from_timestamp_us));
    check_text("body", "new_track_id", &new_id)?;
    let mut conn = state.conn().await?;
    if !review::track_boxes(&mut conn, id, &new_id)
        .await?
        .is_empty()
    {
        return Err(ApiError::conflict(
            ConflictKind::Exists,
            format!("track {new_id:?} exists in label version {id}"),
        ));
    }
    let moved: Vec<Planned> = review::track_boxes(&mut conn, id, &track_id)
        .await?
        .into_iter()
        .filter(|(ts, _)| *ts >= body.from_timestamp_us)
        .map(|(ts, mut b)| {
            b.track_id = Some(new_id.clone());
            (ts, b.box_id.clone().unwrap_or_default(), b)
        })
        .collect();
    drop(conn);
    if moved.is_empty() {
        return Err(invalid(format!(
            "track {track_id:?} has no box at or after scan {}",
            body.from_timestamp_us
        )));
    }
    write_planned(&state, id, moved, EditAction::Split, &caller).await?;
    Ok(Json(track_dto(&state, id, &new_id).await?))
}

#[utoipa::path(post, path = "/api/v1/label-versions/{id}/tracks/{track_id}/merge",
    params(("id" = i64, Path, description = "a draft"), ("track_id" = String, Path, description = "the track to merge away")),
    request_body = MergeBody,
    responses((status = 200, description = "the merged track `into`", body = TrackDto),
              (status = 404, description = "no such label version", body = ErrorBody),
              (status = 409, description = "track_overlap: both tracks have a box on one scan; version_published", body = ErrorBody),
              (status = 422, description = "an empty track", body = ErrorBody)))]
pub async fn merge(
    State(state): State<AppState>,
    caller: Caller,
    ApiPath((id, track_id)): ApiPath<(i64, String)>,
    ApiJson(body): ApiJson<MergeBody>,
) -> ApiResult<Json<TrackDto>> {
    editable(&state, id).await?;
    check_text("body", "into", &body.into)?;
    if body.into == track_id {
        return Err(invalid(
            "body.into: a track cannot merge into itself".into(),
        ));
    }
    let mut conn = state.conn().await?;
    let from = review::track_boxes(&mut conn, id, &track_id).await?;
    let into = review::track_boxes(&mut conn, id, &body.into).await?;
    drop(conn);
    if from.is_empty() {
        return Err(invalid(format!(
            "track {track_id:?} has no boxes in label version {id}"
        )));
    }
    let into_scans: std::collections::HashSet<i64> = into.iter().map(|(ts, _)| *ts).collect();
    if let Some((ts, _)) = from.iter().find(|(ts, _)| into_scans.contains(ts)) {
        return Err(ApiError::conflict(
            ConflictKind::TrackOverlap,
            format!(
                "tracks {track_id:?} and {:?} both have a box on scan {ts}: delete one first",
                body.into
            ),
        ));
    }
    let moved: Vec<Planned> = from
        .into_iter()
        .map(|(ts, mut b)| {
            b.track_id = Some(body.into.clone());
            (ts, b.box_id.clone().unwrap_or_default(), b)
        })
        .collect();
    write_planned(&state, id, moved, EditAction::Merge, &caller).await?;
    Ok(Json(track_dto(&state, id, &body.into).await?))
}

// ----------------------------------------------------------------- reviews

fn check_comment(c: &Option<String>) -> ApiResult<()> {
    if let Some(c) = c
        && c.chars().count() > 4000
    {
        return Err(invalid("comment: at most 4000 characters".into()));
    }
    Ok(())
}

#[utoipa::path(put, path = "/api/v1/label-versions/{id}/reviews/{timestamp_us}",
    params(("id" = i64, Path, description = "label version id"), ("timestamp_us" = i64, Path, description = "scan timestamp")),
    request_body = ReviewBody,
    responses((status = 200, description = "the scan's review (unreviewed clears it)", body = ScanReviewDto),
              (status = 404, description = "no such label version or scan", body = ErrorBody)))]
pub async fn put_review(
    State(state): State<AppState>,
    caller: Caller,
    ApiPath((id, ts)): ApiPath<(i64, i64)>,
    ApiJson(body): ApiJson<ReviewBody>,
) -> ApiResult<Json<ScanReviewDto>> {
    let v = labels::get_label_version(&state.store.pool, id).await?;
    check_scan(&state, &v, ts).await?;
    check_comment(&body.comment)?;
    let mut conn = state.conn().await?;
    let r = review::set_review(
        &mut conn,
        id,
        ReviewTarget::Scan(ts),
        body.state,
        body.comment.as_deref(),
        &author(&caller),
        now_us(),
    )
    .await?;
    Ok(Json(r.into()))
}

#[utoipa::path(get, path = "/api/v1/label-versions/{id}/reviews",
    params(("id" = i64, Path, description = "label version id")),
    responses((status = 200, description = "scan reviews in time order and the version's summary", body = ScanReviewList),
              (status = 404, description = "no such label version", body = ErrorBody)))]
pub async fn list_reviews(
    State(state): State<AppState>,
    ApiPath(id): ApiPath<i64>,
) -> ApiResult<Json<ScanReviewList>> {
    labels::get_label_version(&state.store.pool, id).await?;
    let mut conn = state.conn().await?;
    let (items, summary) = review::list_reviews(&mut conn, id, false).await?;
    Ok(Json(ScanReviewList {
        total: items.len() as i64,
        items: items.into_iter().map(Into::into).collect(),
        summary: summary.into(),
    }))
}

#[utoipa::path(put, path = "/api/v1/label-versions/{id}/track-reviews/{track_id}",
    params(("id" = i64, Path, description = "label version id"), ("track_id" = String, Path, description = "track id")),
    request_body = ReviewBody,
    responses((status = 200, description = "the track's review", body = TrackReviewDto),
              (status = 404, description = "no such label version or track", body = ErrorBody)))]
pub async fn put_track_review(
    State(state): State<AppState>,
    caller: Caller,
    ApiPath((id, track_id)): ApiPath<(i64, String)>,
    ApiJson(body): ApiJson<ReviewBody>,
) -> ApiResult<Json<TrackReviewDto>> {
    labels::get_label_version(&state.store.pool, id).await?;
    check_comment(&body.comment)?;
    let mut conn = state.conn().await?;
    if review::track_boxes(&mut conn, id, &track_id)
        .await?
        .is_empty()
    {
        return Err(ApiError::not_found(format!(
            "track {track_id:?} has no boxes in label version {id}"
        )));
    }
    let r = review::set_review(
        &mut conn,
        id,
        ReviewTarget::Track(&track_id),
        body.state,
        body.comment.as_deref(),
        &author(&caller),
        now_us(),
    )
    .await?;
    Ok(Json(r.into()))
}

#[utoipa::path(get, path = "/api/v1/label-versions/{id}/track-reviews",
    params(("id" = i64, Path, description = "label version id")),
    responses((status = 200, description = "track reviews by track id, and the scan summary", body = TrackReviewList),
              (status = 404, description = "no such label version", body = ErrorBody)))]
pub async fn list_track_reviews(
    State(state): State<AppState>,
    ApiPath(id): ApiPath<i64>,
) -> ApiResult<Json<TrackReviewList>> {
    labels::get_label_version(&state.store.pool, id).await?;
    let mut conn = state.conn().await?;
    let (items, summary) = review::list_reviews(&mut conn, id, true).await?;
    Ok(Json(TrackReviewList {
        total: items.len() as i64,
        items: items.into_iter().map(Into::into).collect(),
        summary: summary.into(),
    }))
}

#[utoipa::path(post, path = "/api/v1/label-versions/{id}/comments",
    params(("id" = i64, Path, description = "label version id")),
    request_body = CommentBody,
    responses((status = 201, description = "the comment", body = CommentDto),
              (status = 404, description = "no such label version or scan", body = ErrorBody),
              (status = 422, description = "an empty or too long text, a point not finite", body = ErrorBody)))]
pub async fn add_comment(
    State(state): State<AppState>,
    caller: Caller,
    ApiPath(id): ApiPath<i64>,
    ApiJson(body): ApiJson<CommentBody>,
) -> ApiResult<(StatusCode, Json<CommentDto>)> {
    let v = labels::get_label_version(&state.store.pool, id).await?;
    check_scan(&state, &v, body.timestamp_us).await?;
    check_number("body", "x", body.x)?;
    check_number("body", "y", body.y)?;
    let n = body.text.chars().count();
    if n == 0 || n > 4000 {
        return Err(invalid(format!(
            "body.text: must be 1 to 4000 characters, got {n}"
        )));
    }
    let mut conn = state.conn().await?;
    let c = review::add_comment(
        &mut conn,
        id,
        body.timestamp_us,
        (body.x, body.y),
        body.box_id.as_deref(),
        &body.text,
        &author(&caller),
        now_us(),
    )
    .await?;
    Ok((StatusCode::CREATED, Json(c.into())))
}

#[utoipa::path(get, path = "/api/v1/label-versions/{id}/comments",
    params(("id" = i64, Path, description = "label version id"), CommentsQuery),
    responses((status = 200, description = "comments, oldest first", body = CommentList),
              (status = 404, description = "no such label version", body = ErrorBody)))]
pub async fn list_comments(
    State(state): State<AppState>,
    ApiPath(id): ApiPath<i64>,
    ApiQuery(q): ApiQuery<CommentsQuery>,
) -> ApiResult<Json<CommentList>> {
    labels::get_label_version(&state.store.pool, id).await?;
    let mut conn = state.conn().await?;
    let items: Vec<CommentDto> = review::list_comments(&mut conn, id, q.timestamp_us)
        .await?
        .into_iter()
        .map(Into::into)
        .collect();
    Ok(Json(CommentList {
        total: items.len() as i64,
        items,
    }))
}

// ------------------------------------------------------------ doppler hint

#[utoipa::path(post, path = "/api/v1/label-versions/{id}/scans/{timestamp_us}/doppler-hint",
    params(("id" = i64, Path, description = "a radar-frame label version"), ("timestamp_us" = i64, Path, description = "radar scan timestamp")),
    request_body = DopplerHintBody,
    responses((status = 200, description = "the per-vehicle Doppler estimate for the box (the stored ego estimate, else the GNSS-INS one, removes the ego Doppler first)", body = DopplerHintDto),
              (status = 404, description = "no such label version or radar scan", body = ErrorBody),
              (status = 422, description = "a bad box, or a lidar-frame version", body = ErrorBody)))]
pub async fn doppler_hint(
    State(state): State<AppState>,
    ApiPath((id, ts)): ApiPath<(i64, i64)>,
    ApiJson(body): ApiJson<DopplerHintBody>,
) -> ApiResult<Json<DopplerHintDto>> {
    let v = labels::get_label_version(&state.store.pool, id).await?;
    if v.frame != LabelFrame::Radar {
        return Err(ApiError::unprocessable(format!(
            "label version {id} is in the lidar frame: Doppler hints are for radar scans"
        )));
    }
    for (f, x) in [
        ("x", body.x),
        ("y", body.y),
        ("yaw", body.yaw),
        ("l", body.l),
        ("w", body.w),
    ] {
        check_number("body", f, x)?;
    }
    let scan = seqs::radar_scan_at(&state.store.pool, v.sequence_id, ts)
        .await?
        .ok_or_else(|| {
            ApiError::not_found(format!(
                "no radar scan at timestamp_us {ts} in sequence {}",
                v.sequence_id
            ))
        })?;
    let (ego, ego_source) =
        match super::doppler::ego_for_scan(&state, &scan, UndistortSource::Estimated).await {
            Ok(Some(e)) => (e, "estimated"),
            _ => (
                super::doppler::ego_for_scan(&state, &scan, UndistortSource::Groundtruth)
                    .await?
                    .expect("groundtruth gives a velocity"),
                "groundtruth",
            ),
        };
    let file = seqs::get_file(&state.store.pool, scan.file_id).await?;
    let bytes = state.store.read_file(&file).await?;
    let seq = seqs::get_sequence(&state.store.pool, v.sequence_id).await?;
    let calib = seq.calibration()?;
    let res = scan.resolution_m;
    let name = file.rel_path.clone();
    let b = LabelBox {
        track_id: None,
        class: "Car".into(),
        x: body.x,
        y: body.y,
        z: None,
        yaw: body.yaw,
        l: body.l,
        w: body.w,
        h: None,
        vx: None,
        vy: None,
        score: None,
        t_us: None,
        doppler: None,
        source: None,
        box_id: None,
        keyframe: None,
    };
    let (est, t_us) = tokio::task::spawn_blocking(move || -> ApiResult<_> {
        let opts = RadarDecodeOptions {
            resolution_m: Some(res),
            range_offset_m: calib.radar_offset_m,
        };
        let s = decode_radar_png(&bytes, &name, &opts)?;
        let az: Vec<f64> = (0..s.num_azimuths()).map(|i| s.azimuth_rad(i)).collect();
        let t_us = drawn_box_time_us(&ScanTiming::new(&s.timestamps_us, &az)?, b.x, b.y);
        let beta_s = calib.radar_doppler_beta_s;
        let corrected = undistort(&s, ego.0, ego.1, &UndistortOptions::doppler_only(beta_s))?;
        let mut e = VehicleDopplerEstimator::new(
            VehicleParams::recentred(beta_s),
            corrected.num_bins,
            res,
        )?;
        e.prepare(&corrected)?;
        Ok((e.estimate_box(&corrected, &b)?.to_label(), t_us))
    })
    .await??;
    Ok(Json(DopplerHintDto {
        v_long: est.v_long,
        v_long_std: est.v_long_std,
        pairs_used: est.pairs_used,
        pairs_total: est.pairs_total,
        t_us,
        ego_source: ego_source.into(),
    }))
}

/// The OpenAPI paths and schemas of review and annotation (merged into
/// the document by `openapi::document`).
#[derive(utoipa::OpenApi)]
#[openapi(
    paths(
        create_draft,
        publish,
        list_scans,
        get_scan,
        patch_scan,
        history,
        undo,
        get_track,
        interpolate,
        split,
        merge,
        put_review,
        list_reviews,
        put_track_review,
        list_track_reviews,
        add_comment,
        list_comments,
        doppler_hint,
    ),
    components(schemas(
        ScanStateDto,
        EditedScanDto,
        EditConflictBody,
        PatchConflictBody,
        BoxChangesDto,
        EditOpDto,
        PatchBody,
        EditRecordDto,
        HistoryList,
        TrackBoxDto,
        TrackDto,
        InterpolationMethodDto,
        InterpolateBody,
        SplitBody,
        MergeBody,
        ReviewBody,
        ScanReviewDto,
        TrackReviewDto,
        ReviewSummaryDto,
        ScanReviewList,
        TrackReviewList,
        CommentBody,
        CommentDto,
        CommentList,
        ScanSummaryDto,
        ScanSummaryList,
        DopplerHintBody,
        DopplerHintDto,
        radlab_store::review::ReviewState,
        radlab_store::review::EditAction,
        radlab_store::labels::EditState,
    ))
)]
pub struct ReviewDoc;
