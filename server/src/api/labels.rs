//! Label versions: list, detail, export, import, and boxes per radar scan
//! for the viewer.

use axum::Json;
use axum::body::Bytes;
use axum::extract::State;
use axum::http::{HeaderValue, StatusCode, header};
use axum::response::{IntoResponse, Response};
use futures::StreamExt as _;
use nalgebra::Point3;
use radlab_core::fusion::BoxClass;
use radlab_core::geometry::frames::boreas_lidar_box_to;
use radlab_core::labels::{LabelBox, LabelDocument, LabelFrame};
use radlab_store::{labels, now_us, sequences as seqs};
use serde_json::json;

use super::AppState;
use super::extract::{ApiBody, ApiPath, ApiQuery};
use super::types::{
    ExportFormat, ExportQuery, ImportQuery, LabelDocumentDto, LabelFrameDto, LabelVersionDto,
    LabelVersionList, ScanBoxes, ScanBoxesQuery,
};
use crate::error::{ApiError, ApiResult, ErrorBody, UnprocessableKind};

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
    responses((status = 200, description = "the version in the format asked for: radlab-json (the document, streamed scan by scan), ndjson (one scan per line), mcap (a Foxglove MCAP); boreas, radiate, kitti and coco as a tar of the folder <sequence>/... (Content-Length known)", 
                 content((LabelDocumentDto = "application/json"), (String = "application/x-ndjson"), (Vec<u8> = "application/x-tar"), (Vec<u8> = "application/octet-stream"))),
              (status = 400, description = "a bad query value, the parameter named; an image format of a lidar-frame version; a draft", body = ErrorBody),
              (status = 404, description = "no such label version", body = ErrorBody),
              (status = 409, description = "image=estimated without stored Doppler ego velocities", body = ErrorBody)))]
pub async fn export(
    State(state): State<AppState>,
    ApiPath(id): ApiPath<i64>,
    ApiQuery(q): ApiQuery<ExportQuery>,
) -> ApiResult<Response> {
    use radlab_workers::export::{ExportOptions, VersionCtx, export_version, folder_name};
    let format = q.format.unwrap_or(ExportFormat::RadlabJson);
    let mut opts = ExportOptions::new(format);
    opts.image = q.image.unwrap_or_default();
    opts.frames = q.frames.unwrap_or(1);
    opts.resolution_m = q.resolution_m.unwrap_or(opts.resolution_m);
    opts.width_px = q.width_px.unwrap_or(opts.width_px);
    opts.check()?;
    if format != ExportFormat::RadlabJson {
        let ctx = VersionCtx::load(&state.store.pool, id).await?;
        if format.carries_images() {
            ctx.require_radar(format)?;
        }
        let tmp = super::downloads::TempDir::new(&state.store.data_dir, "export")?;
        let folder = folder_name(&ctx.sequence.name);
        let base = format!("{folder}-v{id}-{}", format.as_str());
        let out = tmp.0.join(match format.extension() {
            Some(ext) => format!("{base}.{ext}"),
            None => base.clone(),
        });
        let store = state.store.clone();
        let target = out.clone();
        let pending = super::downloads::start(async move {
            export_version(&store, id, &opts, &target, &|_, _| {}).await?;
            Ok(())
        })
        .await?;
        let name = match format.extension() {
            Some(ext) => format!("{base}.{ext}"),
            None => format!("{base}.tar"),
        };
        let content_type = format.content_type();
        return match pending {
            super::downloads::Pending::Done(()) => match format.extension() {
                Some(_) => super::downloads::stream_file(tmp, out, content_type, &name).await,
                None => super::downloads::stream_tar(tmp, out, &name).await,
            },
            // Still writing: stream it once written (no length known up front).
            super::downloads::Pending::Running(handle) => {
                let is_file = format.extension().is_some();
                let body = super::downloads::deferred(handle, move |()| {
                    use futures::StreamExt as _;
                    if is_file {
                        super::downloads::file_stream(out, tmp).left_stream()
                    } else {
                        super::downloads::tar_stream(tmp, out).right_stream()
                    }
                });
                let mut r = body.into_response();
                super::downloads::set_attachment(&mut r, content_type, &name, None);
                Ok(r)
            }
        };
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

#[utoipa::path(post, path = "/api/v1/sequences/{id}/label-versions", params(("id" = i64, Path, description = "sequence id"), ImportQuery),
    request_body(content = LabelDocumentDto, description = "a radlab-json v1 document (bodies up to 512 MiB)", content_type = "application/json"),
    responses((status = 201, description = "the new label version", body = LabelVersionDto),
              (status = 400, description = "an unknown kind", body = ErrorBody),
              (status = 404, description = "no such sequence", body = ErrorBody),
              (status = 413, description = "a body over 512 MiB", body = ErrorBody),
              (status = 422, description = "not radlab-json; a scan timestamp that is not one of the sequence's radar scans (radar frame) or lidar frames (lidar frame), or given twice; an unknown class; a size outside (0, 100] m, |x|,|y|,|z| over 10 km, a speed over 200 m/s, a score outside [0, 1], doppler pairs_used > pairs_total: the message names scans[i].boxes[j].field. Unknown keys are ignored. Nothing is stored on any error", body = ErrorBody)))]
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
    let (radar_us, lidar_us) = {
        let mut conn = state.conn().await?;
        (
            seqs::radar_scan_timestamps(&mut conn, id).await?,
            seqs::lidar_frame_timestamps(&mut conn, id).await?,
        )
    };
    // Parsing (typed, straight into the document's structs) and checking a
    // large body is CPU work: off the async runtime.
    let doc = tokio::task::spawn_blocking(move || -> ApiResult<LabelDocument> {
        let doc = LabelDocument::from_json_slice(&body, "request body")?;
        let stamps = match doc.frame {
            LabelFrame::Radar => &radar_us,
            LabelFrame::Lidar => &lidar_us,
        };
        validate_import(&doc, stamps, id, "request body")?;
        Ok(doc)
    })
    .await??;
    let kind_name = q
        .kind
        .or(doc.kind.clone())
        .unwrap_or_else(|| "predictions".into());
    let kind = check_kind(&kind_name, "the document's kind")?;
    let mut tx = state.begin().await?;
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
    let vid = labels::insert_imported_label_version(&mut tx, &new, doc.scans).await?;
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

/// Largest box length, width or height an import accepts, m (the longest
/// road vehicles are under 30 m; this refuses nonsense such as 1e300).
pub const MAX_IMPORT_BOX_SIZE_M: f64 = 100.0;

/// Largest |x|, |y|, |z| of a box centre an import accepts, m (a spinning
/// radar sees a few hundred metres).
pub const MAX_IMPORT_POSITION_M: f64 = 10_000.0;

/// Largest |speed| (box velocity, ego velocity, Doppler speed) an import
/// accepts, m/s.
pub const MAX_IMPORT_SPEED_MPS: f64 = 200.0;

fn invalid_import(message: String) -> ApiError {
    ApiError::Unprocessable(UnprocessableKind::InvalidValue, message)
}

/// Check an imported document against its sequence as strictly as
/// `POST /sequences/{id}/detections`: every scan timestamp is one of
/// `stamps_us` (sorted: the sequence's radar scan timestamps for a
/// radar-frame document, its lidar frame timestamps for a lidar-frame one),
/// each scan appears once, every box has a known class, a plausible size and
/// position, and a Doppler estimate has `pairs_used <= pairs_total`. The
/// first problem is a 422 naming `source` and `scans[i].boxes[j].field`.
pub fn validate_import(
    doc: &LabelDocument,
    stamps_us: &[i64],
    sequence_id: i64,
    source: &str,
) -> ApiResult<()> {
    let what = match doc.frame {
        LabelFrame::Radar => "radar scan",
        LabelFrame::Lidar => "lidar frame",
    };
    let mut seen: std::collections::HashMap<i64, usize> =
        std::collections::HashMap::with_capacity(doc.scans.len());
    let bounded = |at: &str, v: f64, max: f64, unit: &str| -> ApiResult<()> {
        if v.is_finite() && v.abs() <= max {
            Ok(())
        } else {
            Err(invalid_import(format!(
                "{source}: {at} = {v} {unit} is out of range (|value| <= {max})"
            )))
        }
    };
    for (i, scan) in doc.scans.iter().enumerate() {
        let t_us = scan.timestamp_us;
        if stamps_us.binary_search(&t_us).is_err() {
            return Err(invalid_import(format!(
                "{source}: scans[{i}].timestamp_us = {t_us}: no {what} of sequence {sequence_id} has this timestamp (a {} document labels the sequence's {what}s)",
                match doc.frame {
                    LabelFrame::Radar => "radar-frame",
                    LabelFrame::Lidar => "lidar-frame",
                }
            )));
        }
        if let Some(first) = seen.insert(t_us, i) {
            return Err(invalid_import(format!(
                "{source}: scans[{i}].timestamp_us = {t_us}: the same {what} as scans[{first}]; give each scan once"
            )));
        }
        if let Some(e) = scan.ego {
            bounded(
                &format!("scans[{i}].ego.vx"),
                e.vx,
                MAX_IMPORT_SPEED_MPS,
                "m/s",
            )?;
            bounded(
                &format!("scans[{i}].ego.vy"),
                e.vy,
                MAX_IMPORT_SPEED_MPS,
                "m/s",
            )?;
        }
        for (j, b) in scan.boxes.iter().enumerate() {
            let at = |field: &str| format!("scans[{i}].boxes[{j}].{field}");
            if BoxClass::parse(&b.class).is_none() {
                return Err(invalid_import(format!(
                    "{source}: {}: unknown class {:?}; expected one of {:?}",
                    at("class"),
                    b.class,
                    BoxClass::ALL.map(|c| c.as_str())
                )));
            }
            for (field, v) in [("l", Some(b.l)), ("w", Some(b.w)), ("h", b.h)] {
                if let Some(v) = v
                    && !(v.is_finite() && v > 0.0 && v <= MAX_IMPORT_BOX_SIZE_M)
                {
                    return Err(invalid_import(format!(
                        "{source}: {} = {v} m: a size must be in (0, {MAX_IMPORT_BOX_SIZE_M}] m",
                        at(field)
                    )));
                }
            }
            for (field, v) in [("x", Some(b.x)), ("y", Some(b.y)), ("z", b.z)] {
                if let Some(v) = v {
                    bounded(&at(field), v, MAX_IMPORT_POSITION_M, "m")?;
                }
            }
            if !b.yaw.is_finite() {
                return Err(invalid_import(format!(
                    "{source}: {} = {} is not a finite angle",
                    at("yaw"),
                    b.yaw
                )));
            }
            for (field, v) in [("vx", b.vx), ("vy", b.vy)] {
                if let Some(v) = v {
                    bounded(&at(field), v, MAX_IMPORT_SPEED_MPS, "m/s")?;
                }
            }
            if let Some(s) = b.score
                && !(0.0..=1.0).contains(&s)
            {
                return Err(invalid_import(format!(
                    "{source}: {} = {s}: a score must be in [0, 1]",
                    at("score")
                )));
            }
            if let Some(d) = &b.doppler {
                if d.pairs_used > d.pairs_total {
                    return Err(invalid_import(format!(
                        "{source}: {}: pairs_used {} > pairs_total {}",
                        at("doppler.pairs_used"),
                        d.pairs_used,
                        d.pairs_total
                    )));
                }
                if let Some(v) = d.v_long {
                    bounded(&at("doppler.v_long"), v, MAX_IMPORT_SPEED_MPS, "m/s")?;
                }
                if let Some(v) = d.v_long_std
                    && !(v.is_finite() && v >= 0.0)
                {
                    return Err(invalid_import(format!(
                        "{source}: {} = {v}: must be a finite number >= 0",
                        at("doppler.v_long_std")
                    )));
                }
            }
        }
    }
    Ok(())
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
