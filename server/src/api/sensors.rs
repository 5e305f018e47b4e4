//! Sensor data: radar scans (metadata, polar and Cartesian PNGs) and lidar
//! frames (metadata; points are in `points.rs`).

use axum::Json;
use axum::extract::State;
use axum::http::{HeaderValue, header};
use axum::response::{IntoResponse, Response};
use radlab_core::boreas::{
    CartesianParams, RadarDecodeOptions, decode_radar_png, encode_grey_png, encode_radar_png,
};
use radlab_core::doppler::{UndistortOptions, undistort};
use radlab_store::sequences as seqs;

use super::AppState;
use super::extract::{ApiPath, ApiQuery};
use super::types::{
    CartesianQuery, LidarFrameDto, LidarFrameList, Page, PolarQuery, RadarScanDetail,
    RadarScanList, UndistortSource,
};
use crate::error::{ApiError, ApiResult, ErrorBody};

fn png(bytes: Vec<u8>) -> Response {
    let mut r = bytes.into_response();
    r.headers_mut()
        .insert(header::CONTENT_TYPE, HeaderValue::from_static("image/png"));
    r.headers_mut().insert(
        header::CACHE_CONTROL,
        HeaderValue::from_static("private, max-age=3600"),
    );
    r
}

#[utoipa::path(get, path = "/api/v1/sequences/{id}/radar-scans", params(("id" = i64, Path, description = "sequence id"), Page),
    responses((status = 200, description = "the scans; offset is the scan index", body = RadarScanList),
              (status = 400, description = "a bad query value, the parameter named", body = ErrorBody),
              (status = 404, description = "no such sequence", body = ErrorBody)))]
pub async fn list_radar_scans(
    State(state): State<AppState>,
    ApiPath(id): ApiPath<i64>,
    ApiQuery(page): ApiQuery<Page>,
) -> ApiResult<Json<RadarScanList>> {
    let (offset, limit) = page.resolve()?;
    seqs::get_sequence(&state.store.pool, id).await?;
    let (items, total) = seqs::list_radar_scans(&state.store.pool, id, offset, limit).await?;
    Ok(Json(RadarScanList {
        items: items.into_iter().map(Into::into).collect(),
        total,
    }))
}

#[utoipa::path(get, path = "/api/v1/radar-scans/{id}", params(("id" = i64, Path, description = "radar scan id")),
    responses((status = 200, description = "the scan with prev_id / next_id", body = RadarScanDetail),
              (status = 404, description = "no such scan", body = ErrorBody)))]
pub async fn get_radar_scan(
    State(state): State<AppState>,
    ApiPath(id): ApiPath<i64>,
) -> ApiResult<Json<RadarScanDetail>> {
    let scan = seqs::get_radar_scan(&state.store.pool, id).await?;
    let (around, total) = seqs::list_radar_scans(
        &state.store.pool,
        scan.sequence_id,
        (scan.idx - 1).max(0),
        3,
    )
    .await?;
    let prev_id = around.iter().find(|s| s.idx == scan.idx - 1).map(|s| s.id);
    let next_id = around.iter().find(|s| s.idx == scan.idx + 1).map(|s| s.id);
    Ok(Json(RadarScanDetail {
        id: scan.id,
        sequence_id: scan.sequence_id,
        idx: scan.idx,
        timestamp_us: scan.timestamp_us,
        file_id: scan.file_id,
        num_azimuths: scan.num_azimuths,
        num_bins: scan.num_bins,
        resolution_m: scan.resolution_m,
        first_row_us: scan.first_row_us,
        last_row_us: scan.last_row_us,
        prev_id,
        next_id,
        total,
    }))
}

async fn read_scan_file(
    state: &AppState,
    id: i64,
) -> ApiResult<(seqs::RadarScanRow, Vec<u8>, String)> {
    let scan = seqs::get_radar_scan(&state.store.pool, id).await?;
    let file = seqs::get_file(&state.store.pool, scan.file_id).await?;
    let bytes = state.store.read_file(&file).await?;
    Ok((scan, bytes, file.rel_path))
}

#[utoipa::path(get, path = "/api/v1/radar-scans/{id}/polar.png",
    params(("id" = i64, Path, description = "radar scan id"), PolarQuery),
    responses((status = 200, description = "the polar scan (Boreas RAS6 layout)", content_type = "image/png", body = Vec<u8>),
              (status = 400, description = "a bad query value, the parameter named", body = ErrorBody),
              (status = 404, description = "no such scan", body = ErrorBody),
              (status = 409, description = "the file changed since ingest, or no ego velocity for undistort", body = ErrorBody)))]
pub async fn polar_png(
    State(state): State<AppState>,
    ApiPath(id): ApiPath<i64>,
    ApiQuery(q): ApiQuery<PolarQuery>,
) -> ApiResult<Response> {
    let source = q.undistort.unwrap_or(UndistortSource::None);
    let (scan_row, bytes, rel_path) = read_scan_file(&state, id).await?;
    let Some((vx, vy)) = super::doppler::ego_for_scan(&state, &scan_row, source).await? else {
        return Ok(png(bytes));
    };
    let seq = seqs::get_sequence(&state.store.pool, scan_row.sequence_id).await?;
    let calib = seq.calibration()?;
    let out = tokio::task::spawn_blocking(move || -> ApiResult<Vec<u8>> {
        let opts = RadarDecodeOptions {
            resolution_m: Some(scan_row.resolution_m),
            range_offset_m: calib.radar_offset_m,
        };
        let scan = decode_radar_png(&bytes, &rel_path, &opts)?;
        let fixed = undistort(
            &scan,
            vx,
            vy,
            &UndistortOptions::full(calib.radar_doppler_beta_s),
        )?;
        Ok(encode_radar_png(&fixed)?)
    })
    .await??;
    let mut r = png(out);
    if let Ok(h) = HeaderValue::from_str(&format!("{vx:.4},{vy:.4}")) {
        r.headers_mut().insert("x-radlab-ego-velocity", h);
    }
    Ok(r)
}

#[utoipa::path(get, path = "/api/v1/radar-scans/{id}/cartesian.png",
    params(("id" = i64, Path, description = "radar scan id"), CartesianQuery),
    responses((status = 200, description = "bilinear polar-to-Cartesian grey image, x forward = up, y right", content_type = "image/png", body = Vec<u8>),
              (status = 400, description = "a bad query value, the parameter named", body = ErrorBody),
              (status = 404, description = "no such scan", body = ErrorBody),
              (status = 409, description = "the file changed since ingest, or no ego velocity for undistort", body = ErrorBody)))]
pub async fn cartesian_png(
    State(state): State<AppState>,
    ApiPath(id): ApiPath<i64>,
    ApiQuery(q): ApiQuery<CartesianQuery>,
) -> ApiResult<Response> {
    let defaults = CartesianParams::default();
    let params = CartesianParams {
        resolution_m: q.resolution_m.unwrap_or(defaults.resolution_m),
        width_px: q.width_px.unwrap_or(defaults.width_px),
    };
    if !(params.resolution_m.is_finite() && (0.01..=5.0).contains(&params.resolution_m)) {
        return Err(ApiError::bad_field(
            "resolution_m",
            format!(
                "query parameter resolution_m must be in [0.01, 5] m/px, got {}",
                params.resolution_m
            ),
        ));
    }
    if !(16..=4096).contains(&params.width_px) {
        return Err(ApiError::bad_field(
            "width_px",
            format!(
                "query parameter width_px must be in 16..=4096, got {}",
                params.width_px
            ),
        ));
    }
    let source = q.undistort.unwrap_or(UndistortSource::None);
    let (scan_row, bytes, rel_path) = read_scan_file(&state, id).await?;
    let seq = seqs::get_sequence(&state.store.pool, scan_row.sequence_id).await?;
    let calib = seq.calibration()?;
    let ego = super::doppler::ego_for_scan(&state, &scan_row, source).await?;
    let grid = state.grid(params);
    let out = tokio::task::spawn_blocking(move || -> ApiResult<Vec<u8>> {
        let opts = RadarDecodeOptions {
            resolution_m: Some(scan_row.resolution_m),
            range_offset_m: calib.radar_offset_m,
        };
        let mut scan = decode_radar_png(&bytes, &rel_path, &opts)?;
        if let Some((vx, vy)) = ego {
            scan = undistort(
                &scan,
                vx,
                vy,
                &UndistortOptions::full(calib.radar_doppler_beta_s),
            )?;
        }
        let img = grid.render(&scan);
        Ok(encode_grey_png(params.width_px, params.width_px, &img)?)
    })
    .await??;
    let mut r = png(out);
    if let Some((vx, vy)) = ego
        && let Ok(h) = HeaderValue::from_str(&format!("{vx:.4},{vy:.4}"))
    {
        r.headers_mut().insert("x-radlab-ego-velocity", h);
    }
    Ok(r)
}

#[utoipa::path(get, path = "/api/v1/sequences/{id}/lidar-frames", params(("id" = i64, Path, description = "sequence id"), Page),
    responses((status = 200, description = "the lidar frames; offset is the frame index", body = LidarFrameList),
              (status = 400, description = "a bad query value, the parameter named", body = ErrorBody),
              (status = 404, description = "no such sequence", body = ErrorBody)))]
pub async fn list_lidar_frames(
    State(state): State<AppState>,
    ApiPath(id): ApiPath<i64>,
    ApiQuery(page): ApiQuery<Page>,
) -> ApiResult<Json<LidarFrameList>> {
    let (offset, limit) = page.resolve()?;
    seqs::get_sequence(&state.store.pool, id).await?;
    let (items, total) = seqs::list_lidar_frames(&state.store.pool, id, offset, limit).await?;
    Ok(Json(LidarFrameList {
        items: items.into_iter().map(Into::into).collect(),
        total,
    }))
}

#[utoipa::path(get, path = "/api/v1/lidar-frames/{id}", params(("id" = i64, Path, description = "lidar frame id")),
    responses((status = 200, description = "the lidar frame", body = LidarFrameDto),
              (status = 404, description = "no such lidar frame", body = ErrorBody)))]
pub async fn get_lidar_frame(
    State(state): State<AppState>,
    ApiPath(id): ApiPath<i64>,
) -> ApiResult<Json<LidarFrameDto>> {
    let f = seqs::get_lidar_frame(&state.store.pool, id).await?;
    Ok(Json(f.into()))
}
