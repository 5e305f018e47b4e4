//! Label versions: list, detail, export, import, and boxes per radar scan
//! for the viewer.

use axum::Json;
use axum::body::Bytes;
use axum::extract::{Path, Query, State};
use axum::http::{HeaderValue, StatusCode, header};
use axum::response::{IntoResponse, Response};
use futures::StreamExt as _;
use nalgebra::Point3;
use radlab_core::geometry::frames::boreas_lidar_box_to;
use radlab_core::labels::{LabelDocument, LabelFrame};
use radlab_store::{labels, now_us, sequences as seqs};
use serde::Deserialize;
use serde_json::{Value, json};

use super::AppState;
use crate::error::{ApiError, ApiResult};

#[utoipa::path(get, path = "/api/v1/sequences/{id}/label-versions", params(("id" = i64, Path)),
    responses((status = 200, description = "{items: [label version], total}")))]
pub async fn list(State(state): State<AppState>, Path(id): Path<i64>) -> ApiResult<Json<Value>> {
    seqs::get_sequence(&state.store.pool, id).await?;
    let items = labels::list_label_versions(&state.store.pool, id).await?;
    let total = items.len();
    Ok(Json(json!({"items": items, "total": total})))
}

#[utoipa::path(get, path = "/api/v1/label-versions/{id}", params(("id" = i64, Path)),
    responses((status = 200, description = "{id, kind, sequence_id, parents, job_id, created_us, stats, ...}")))]
pub async fn get_one(State(state): State<AppState>, Path(id): Path<i64>) -> ApiResult<Json<Value>> {
    let v = labels::get_label_version(&state.store.pool, id).await?;
    Ok(Json(
        serde_json::to_value(v).map_err(|e| ApiError::bad_request(e.to_string()))?,
    ))
}

/// Query of `export`.
#[derive(Debug, Deserialize)]
pub struct ExportQuery {
    pub format: Option<String>,
}

#[utoipa::path(get, path = "/api/v1/label-versions/{id}/export", params(("id" = i64, Path), ("format" = Option<String>, Query, description = "radlab-json (default)")),
    responses((status = 200, description = "the version as a radlab-json v1 document")))]
pub async fn export(
    State(state): State<AppState>,
    Path(id): Path<i64>,
    Query(q): Query<ExportQuery>,
) -> ApiResult<Response> {
    match q.format.as_deref().unwrap_or("radlab-json") {
        "radlab-json" => {}
        other => {
            return Err(ApiError::bad_request(format!(
                "query parameter format: unsupported export format {other:?} (supported: radlab-json)"
            )));
        }
    }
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

/// Query of `POST /sequences/{id}/label-versions`.
#[derive(Debug, Deserialize)]
pub struct ImportQuery {
    pub kind: Option<String>,
}

#[utoipa::path(post, path = "/api/v1/sequences/{id}/label-versions", params(("id" = i64, Path), ("kind" = Option<String>, Query, description = "default: the document's kind, else predictions")),
    request_body(content = String, description = "a radlab-json v1 document", content_type = "application/json"),
    responses((status = 201, description = "the new label version"), (status = 422, description = "not radlab-json, or a bad box (scan and box index named)")))]
pub async fn import(
    State(state): State<AppState>,
    Path(id): Path<i64>,
    Query(q): Query<ImportQuery>,
    body: Bytes,
) -> ApiResult<(StatusCode, Json<Value>)> {
    seqs::get_sequence(&state.store.pool, id).await?;
    let doc = LabelDocument::from_json_slice(&body, "request body")?;
    let kind = q
        .kind
        .or(doc.kind.clone())
        .unwrap_or_else(|| "predictions".into());
    if !labels::KINDS.contains(&kind.as_str()) {
        return Err(ApiError::bad_request(format!(
            "kind {kind:?} is not a label version kind (known: {})",
            labels::KINDS.join(", ")
        )));
    }
    let mut tx = state
        .store
        .pool
        .begin()
        .await
        .map_err(radlab_store::Error::from)?;
    let new = labels::NewLabelVersion {
        sequence_id: id,
        kind: &kind,
        frame: doc.frame,
        parents: &[],
        job_id: None,
        params: json!({"source": "import"}),
        creator: "api",
        created_us: now_us(),
    };
    let vid = labels::insert_label_version(&mut tx, &new, &doc.scans).await?;
    tx.commit().await.map_err(radlab_store::Error::from)?;
    let v = labels::get_label_version(&state.store.pool, vid).await?;
    Ok((
        StatusCode::CREATED,
        Json(serde_json::to_value(v).map_err(|e| ApiError::bad_request(e.to_string()))?),
    ))
}

/// Query of `GET /radar-scans/{id}/boxes`.
#[derive(Debug, Deserialize)]
pub struct ScanBoxesQuery {
    pub version: i64,
    /// Largest time gap to a lidar frame for lidar-frame versions, ms (default 100).
    pub max_gap_ms: Option<f64>,
}

#[utoipa::path(get, path = "/api/v1/radar-scans/{id}/boxes", params(("id" = i64, Path), ("version" = i64, Query), ("max_gap_ms" = Option<f64>, Query)),
    responses((status = 200, description = "the version's boxes in this scan's radar frame: radar versions as stored; lidar versions from the nearest labelled lidar frame through the two sensors' poses (nearest-frame transfer)")))]
pub async fn scan_boxes(
    State(state): State<AppState>,
    Path(id): Path<i64>,
    Query(q): Query<ScanBoxesQuery>,
) -> ApiResult<Json<Value>> {
    let scan = seqs::get_radar_scan(&state.store.pool, id).await?;
    let v = labels::get_label_version(&state.store.pool, q.version).await?;
    if v.sequence_id != scan.sequence_id {
        return Err(ApiError::bad_request(format!(
            "label version {} belongs to sequence {}, scan {id} to sequence {}",
            v.id, v.sequence_id, scan.sequence_id
        )));
    }
    match v.frame {
        LabelFrame::Radar => {
            let boxes = labels::boxes_for_frame(&state.store.pool, v.id, scan.timestamp_us).await?;
            Ok(Json(
                json!({"scan_id": id, "timestamp_us": scan.timestamp_us, "version": v.id, "frame": "radar", "source_timestamp_us": scan.timestamp_us, "boxes": boxes}),
            ))
        }
        LabelFrame::Lidar => {
            let max_gap_us = (q.max_gap_ms.unwrap_or(100.0) * 1000.0) as i64;
            let nearest =
                labels::nearest_label_frame(&state.store.pool, v.id, scan.timestamp_us).await?;
            let Some(t_lidar) = nearest.filter(|t| (t - scan.timestamp_us).abs() <= max_gap_us)
            else {
                return Ok(Json(
                    json!({"scan_id": id, "timestamp_us": scan.timestamp_us, "version": v.id, "frame": "radar", "source_timestamp_us": null, "boxes": []}),
                ));
            };
            let radar = state.pose_track(scan.sequence_id, "radar").await?;
            let lidar = state.pose_track(scan.sequence_id, "lidar").await?;
            #[allow(non_snake_case)]
            let T_radar_lidar = radar.interpolate(scan.timestamp_us)?.T_enu_sensor.inverse()
                * lidar.interpolate(t_lidar)?.T_enu_sensor;
            let boxes = labels::boxes_for_frame(&state.store.pool, v.id, t_lidar).await?;
            let out: Vec<Value> = boxes
                .iter()
                .map(|b| {
                    let fb = boreas_lidar_box_to(&T_radar_lidar, Point3::new(b.x, b.y, b.z.unwrap_or(0.0)), b.yaw);
                    json!({"track_id": b.track_id, "class": b.class, "x": fb.centre.x, "y": fb.centre.y, "z": fb.centre.z,
                           "yaw": fb.yaw, "l": b.l, "w": b.w, "h": b.h, "score": b.score})
                })
                .collect();
            Ok(Json(
                json!({"scan_id": id, "timestamp_us": scan.timestamp_us, "version": v.id, "frame": "radar", "source_timestamp_us": t_lidar, "boxes": out}),
            ))
        }
    }
}
