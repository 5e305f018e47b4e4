//! Label versions: list, detail, export, import, and boxes per radar scan
//! for the viewer.

use axum::Json;
use axum::body::Bytes;
use axum::extract::State;
use axum::http::{HeaderValue, StatusCode, header};
use axum::response::{IntoResponse, Response};
use futures::StreamExt as _;
use nalgebra::Point3;
use radlab_core::geometry::frames::boreas_lidar_box_to;
use radlab_core::labels::{LabelBox, LabelDocument, LabelFrame};
use radlab_store::{labels, now_us, sequences as seqs};
use serde_json::json;

use super::AppState;
use super::extract::{ApiBody, ApiPath, ApiQuery};
use super::types::{
    ExportQuery, ImportQuery, LabelDocumentDto, LabelFrameDto, LabelVersionDto, LabelVersionList,
    ScanBoxes, ScanBoxesQuery,
};
use crate::error::{ApiError, ApiResult, ErrorBody};

#[utoipa::path(get, path = "/api/v1/sequences/{id}/label-versions", params(("id" = i64, Path, description = "sequence id")),
    responses((status = 200, description = "the sequence's label versions", body = LabelVersionList),
              (status = 404, description = "no such sequence", body = ErrorBody)))]
pub async fn list(
    State(state): State<AppState>,
    ApiPath(id): ApiPath<i64>,
) -> ApiResult<Json<LabelVersionList>> {
    seqs::get_sequence(&state.store.pool, id).await?;
    let items: Vec<LabelVersionDto> = labels::list_label_versions(&state.store.pool, id)
        .await?
        .into_iter()
        .map(Into::into)
        .collect();
    let total = items.len() as i64;
    Ok(Json(LabelVersionList { items, total }))
}

#[utoipa::path(get, path = "/api/v1/label-versions/{id}", params(("id" = i64, Path, description = "label version id")),
    responses((status = 200, description = "the label version", body = LabelVersionDto),
              (status = 404, description = "no such label version", body = ErrorBody)))]
pub async fn get_one(
    State(state): State<AppState>,
    ApiPath(id): ApiPath<i64>,
) -> ApiResult<Json<LabelVersionDto>> {
    let v = labels::get_label_version(&state.store.pool, id).await?;
    Ok(Json(v.into()))
}

#[utoipa::path(get, path = "/api/v1/label-versions/{id}/export", params(("id" = i64, Path, description = "label version id"), ExportQuery),
    responses((status = 200, description = "the version as a radlab-json v1 document, streamed scan by scan", body = LabelDocumentDto),
              (status = 400, description = "a bad query value, the parameter named", body = ErrorBody),
              (status = 404, description = "no such label version", body = ErrorBody)))]
pub async fn export(
    State(state): State<AppState>,
    ApiPath(id): ApiPath<i64>,
    ApiQuery(q): ApiQuery<ExportQuery>,
) -> ApiResult<Response> {
    // radlab-json is the only format (and the default).
    let _ = q.format;
    let v = labels::get_label_version(&state.store.pool, id).await?;
    let seq = seqs::get_sequence(&state.store.pool, v.sequence_id).await?;
    // Scan by scan: only one page of scans is in memory at a time.
    let export = labels::ExportStream::open(&state.store.pool, id, Some(&seq.name), 256).await?;
    // `fuse`: a body may be polled again after it ended (the compression
    // layer does), and a bare `unfold` panics when polled after `None`.
    let stream = futures::stream::unfold(Some(export), |st| async move {
        let mut st = st?;
        match st.next_chunk().await {
            Ok(Some(chunk)) => Some((Ok::<_, std::io::Error>(Bytes::from(chunk)), Some(st))),
            Ok(None) => None,
            Err(e) => {
                tracing::error!("export of label version failed mid-stream: {e}");
                Some((Err(std::io::Error::other(e.to_string())), None))
            }
        }
    })
    .fuse();
    let mut r = axum::body::Body::from_stream(stream).into_response();
    r.headers_mut().insert(
        header::CONTENT_TYPE,
        HeaderValue::from_static("application/json"),
    );
    Ok(r)
}

#[utoipa::path(post, path = "/api/v1/sequences/{id}/label-versions", params(("id" = i64, Path, description = "sequence id"), ImportQuery),
    request_body(content = LabelDocumentDto, description = "a radlab-json v1 document (bodies up to 512 MiB)", content_type = "application/json"),
    responses((status = 201, description = "the new label version", body = LabelVersionDto),
              (status = 400, description = "an unknown kind", body = ErrorBody),
              (status = 404, description = "no such sequence", body = ErrorBody),
              (status = 413, description = "a body over 512 MiB", body = ErrorBody),
              (status = 422, description = "not radlab-json, or a bad box (scan and box index named)", body = ErrorBody)))]
pub async fn import(
    State(state): State<AppState>,
    caller: crate::auth::Caller,
    ApiPath(id): ApiPath<i64>,
    ApiQuery(q): ApiQuery<ImportQuery>,
    ApiBody(body): ApiBody,
) -> ApiResult<(StatusCode, Json<LabelVersionDto>)> {
    if let Some(kind) = &q.kind {
        check_kind(kind, "query parameter kind")?;
    }
    seqs::get_sequence(&state.store.pool, id).await?;
    let doc = LabelDocument::from_json_slice(&body, "request body")?;
    let kind_name = q
        .kind
        .or(doc.kind.clone())
        .unwrap_or_else(|| "predictions".into());
    let kind = check_kind(&kind_name, "the document's kind")?;
    let mut tx = state
        .store
        .pool
        .begin()
        .await
        .map_err(radlab_store::Error::from)?;
    let new = labels::NewLabelVersion {
        sequence_id: id,
        kind,
        frame: doc.frame,
        parents: &[],
        job_id: None,
        params: json!({"source": "import"}),
        creator: "api",
        created_us: now_us(),
    };
    let vid = labels::insert_label_version(&mut tx, &new, &doc.scans).await?;
    radlab_store::users::set_author(
        &mut *tx,
        radlab_store::users::Authored::LabelVersion(vid),
        caller.user_id,
    )
    .await?;
    tx.commit().await.map_err(radlab_store::Error::from)?;
    let v = labels::get_label_version(&state.store.pool, vid).await?;
    Ok((StatusCode::CREATED, Json(v.into())))
}

fn check_kind(kind: &str, what: &str) -> ApiResult<labels::VersionKind> {
    labels::VersionKind::parse(kind).ok_or_else(|| {
        ApiError::bad_field(
            "kind",
            format!(
                "{what}: {kind:?} is not a label version kind (known: {})",
                labels::VersionKind::names()
            ),
        )
    })
}

#[utoipa::path(get, path = "/api/v1/radar-scans/{id}/boxes", params(("id" = i64, Path, description = "radar scan id"), ScanBoxesQuery),
    responses((status = 200, description = "the version's boxes in this scan's radar frame: radar versions as stored; lidar versions from the nearest labelled lidar frame through the two sensors' poses (nearest-frame transfer)", body = ScanBoxes),
              (status = 400, description = "a bad query value, the parameter named, or a version of another sequence", body = ErrorBody),
              (status = 404, description = "no such scan or version", body = ErrorBody)))]
pub async fn scan_boxes(
    State(state): State<AppState>,
    ApiPath(id): ApiPath<i64>,
    ApiQuery(q): ApiQuery<ScanBoxesQuery>,
) -> ApiResult<Json<ScanBoxes>> {
    let max_gap_ms = q.max_gap_ms.unwrap_or(100.0);
    if !(max_gap_ms.is_finite() && max_gap_ms >= 0.0) {
        return Err(ApiError::bad_field(
            "max_gap_ms",
            format!("query parameter max_gap_ms must be a finite number >= 0, got {max_gap_ms}"),
        ));
    }
    let scan = seqs::get_radar_scan(&state.store.pool, id).await?;
    let v = labels::get_label_version(&state.store.pool, q.version).await?;
    if v.sequence_id != scan.sequence_id {
        return Err(ApiError::bad_field(
            "version",
            format!(
                "label version {} belongs to sequence {}, scan {id} to sequence {}",
                v.id, v.sequence_id, scan.sequence_id
            ),
        ));
    }
    let answer = |source_timestamp_us: Option<i64>, boxes: Vec<LabelBox>| ScanBoxes {
        scan_id: id,
        timestamp_us: scan.timestamp_us,
        version: v.id,
        frame: LabelFrameDto::Radar,
        source_timestamp_us,
        boxes: boxes.into_iter().map(Into::into).collect(),
    };
    match v.frame {
        LabelFrame::Radar => {
            let boxes = labels::boxes_for_frame(&state.store.pool, v.id, scan.timestamp_us).await?;
            Ok(Json(answer(Some(scan.timestamp_us), boxes)))
        }
        LabelFrame::Lidar => {
            let max_gap_us = (max_gap_ms * 1000.0) as i64;
            let nearest =
                labels::nearest_label_frame(&state.store.pool, v.id, scan.timestamp_us).await?;
            let Some(t_lidar) = nearest.filter(|t| (t - scan.timestamp_us).abs() <= max_gap_us)
            else {
                return Ok(Json(answer(None, Vec::new())));
            };
            let radar = state.pose_track(scan.sequence_id, "radar").await?;
            let lidar = state.pose_track(scan.sequence_id, "lidar").await?;
            #[allow(non_snake_case)]
            let T_radar_lidar = radar.interpolate(scan.timestamp_us)?.T_enu_sensor.inverse()
                * lidar.interpolate(t_lidar)?.T_enu_sensor;
            let boxes = labels::boxes_for_frame(&state.store.pool, v.id, t_lidar).await?;
            let out: Vec<LabelBox> = boxes
                .into_iter()
                .map(|b| {
                    let fb = boreas_lidar_box_to(
                        &T_radar_lidar,
                        Point3::new(b.x, b.y, b.z.unwrap_or(0.0)),
                        b.yaw,
                    );
                    LabelBox {
                        x: fb.centre.x,
                        y: fb.centre.y,
                        z: Some(fb.centre.z),
                        yaw: fb.yaw,
                        // Velocities and Doppler are in the lidar frame's axes:
                        // not answered here.
                        vx: None,
                        vy: None,
                        doppler: None,
                        ..b
                    }
                })
                .collect();
            Ok(Json(answer(Some(t_lidar), out)))
        }
    }
}
