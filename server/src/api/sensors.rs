//! Sensor data: radar scans (metadata, polar and Cartesian PNGs) and lidar
//! frames (metadata; points are in `points.rs`).

use axum::Json;
use axum::body::Bytes;
use axum::extract::State;
use axum::http::{HeaderMap, HeaderValue};
use axum::response::Response;
use radlab_core::boreas::{
    CartesianParams, RadarDecodeOptions, RadarScan, decode_radar_png, encode_grey_png,
    encode_radar_png,
};
use radlab_core::doppler::{UndistortOptions, undistort};
use radlab_store::sequences as seqs;

use super::AppState;
use super::extract::{ApiPath, ApiQuery};
use super::images::{self, ImageKey, ImageKind};
use super::types::{
    CartesianQuery, LidarFrameDto, LidarFrameList, Page, PolarQuery, RadarScanDetail,
    RadarScanList, UndistortSource,
};
use crate::error::{ApiError, ApiResult, ErrorBody};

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

/// A scan's checked file bytes and how to decode and undistort them.
struct Prepared {
    bytes: Vec<u8>,
    rel_path: String,
    opts: RadarDecodeOptions,
    beta_s: f64,
    ego: Option<(f64, f64)>,
}

impl Prepared {
    /// The decoded scan, undistorted with the ego velocity if there is one.
    fn scan(&self) -> ApiResult<RadarScan> {
        let scan = decode_radar_png(&self.bytes, &self.rel_path, &self.opts)?;
        Ok(match self.ego {
            Some((vx, vy)) => undistort(&scan, vx, vy, &UndistortOptions::full(self.beta_s))?,
            None => scan,
        })
    }
}

/// Serve the image `kind` of radar scan `id`, undistorted by `source`:
/// from the cache when it was rendered before (304 when the client holds
/// it already), otherwise read under the fetch gate and rendered by
/// `render` (decoded scan -> PNG) on a blocking thread under the render
/// gate, then cached.
async fn scan_image(
    state: &AppState,
    id: i64,
    kind: ImageKind,
    source: UndistortSource,
    headers: &HeaderMap,
    render: impl FnOnce(Prepared) -> ApiResult<Vec<u8>> + Send + 'static,
) -> ApiResult<Response> {
    let scan_row = seqs::get_radar_scan(&state.store.pool, id).await?;
    let file = seqs::get_file(&state.store.pool, scan_row.file_id).await?;
    let ego = super::doppler::ego_for_scan(state, &scan_row, source).await?;
    let key = ImageKey::new(id, kind, ego);
    let etag = key.etag(&file.blake3);
    let revalidate = source == UndistortSource::Estimated;
    let with_ego = |mut r: Response| {
        if let Some((vx, vy)) = ego
            && let Ok(h) = HeaderValue::from_str(&format!("{vx:.4},{vy:.4}"))
        {
            r.headers_mut().insert("x-radlab-ego-velocity", h);
        }
        r
    };
    // In-place files (and bags) are stat'ed: a cached image is served only
    // while its file is as it was at the render.
    let stamp = match file.storage.as_str() {
        "blob" => None,
        _ => tokio::fs::metadata(&file.location)
            .await
            .ok()
            .map(|m| images::FileStamp::of(&m)),
    };
    let cache = state.images();
    let hit = cache.get(&key, stamp);
    if images::not_modified(headers, &etag) {
        if hit.is_none() {
            // Not rendered by this process: check the file before saying
            // the client's copy is current.
            state.store.read_file(&file).await?;
        }
        return Ok(with_ego(images::not_modified_response(&etag, revalidate)));
    }
    if let Some(png) = hit {
        return Ok(with_ego(images::png_response(png, &etag, revalidate)));
    }
    let _fetch = cache
        .fetches
        .acquire()
        .await
        .map_err(|e| ApiError::internal(format!("render gate closed: {e}")))?;
    // Another request may have rendered it while this one waited.
    if let Some(png) = cache.get(&key, stamp) {
        return Ok(with_ego(images::png_response(png, &etag, revalidate)));
    }
    let bytes = state.store.read_file(&file).await?;
    let seq = seqs::get_sequence(&state.store.pool, scan_row.sequence_id).await?;
    let calib = seq.calibration()?;
    let prepared = Prepared {
        opts: RadarDecodeOptions {
            resolution_m: Some(scan_row.resolution_m),
            range_offset_m: calib.radar_offset_m,
        },
        beta_s: calib.radar_doppler_beta_s,
        bytes,
        rel_path: file.rel_path.clone(),
        ego,
    };
    let png = {
        let _render = cache
            .renders
            .acquire()
            .await
            .map_err(|e| ApiError::internal(format!("render gate closed: {e}")))?;
        tokio::task::spawn_blocking(move || render(prepared)).await??
    };
    let png = Bytes::from(png);
    cache.insert(key, png.clone(), stamp);
    Ok(with_ego(images::png_response(png, &etag, revalidate)))
}

#[utoipa::path(get, path = "/api/v1/radar-scans/{id}/polar.png",
    params(("id" = i64, Path, description = "radar scan id"), PolarQuery),
    responses((status = 200, description = "the polar scan (Boreas RAS6 layout); strong ETag, Cache-Control (immutable unless undistort=estimated)", content_type = "image/png", body = Vec<u8>),
              (status = 304, description = "If-None-Match named the current ETag"),
              (status = 400, description = "a bad query value, the parameter named", body = ErrorBody),
              (status = 404, description = "no such scan", body = ErrorBody),
              (status = 409, description = "the file changed since ingest, or no ego velocity for undistort", body = ErrorBody),
              (status = 410, description = "the scan's file was deleted since ingest (named relative to the sequence)", body = ErrorBody)))]
pub async fn polar_png(
    State(state): State<AppState>,
    ApiPath(id): ApiPath<i64>,
    ApiQuery(q): ApiQuery<PolarQuery>,
    headers: HeaderMap,
) -> ApiResult<Response> {
    let source = q.undistort.unwrap_or(UndistortSource::None);
    scan_image(&state, id, ImageKind::Polar, source, &headers, |p| {
        // As recorded: the file itself, byte for byte.
        if p.ego.is_none() {
            return Ok(p.bytes);
        }
        Ok(encode_radar_png(&p.scan()?)?)
    })
    .await
}

/// The Cartesian image geometry of a query (`resolution_m` in [0.01, 5]
/// m/px, `width_px` in 16..=4096, defaults otherwise); shared by
/// `cartesian.png` and the motion view.
pub(crate) fn cartesian_params(
    resolution_m: Option<f64>,
    width_px: Option<usize>,
) -> ApiResult<CartesianParams> {
    let defaults = CartesianParams::default();
    let params = CartesianParams {
        resolution_m: resolution_m.unwrap_or(defaults.resolution_m),
        width_px: width_px.unwrap_or(defaults.width_px),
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
    Ok(params)
}

#[utoipa::path(get, path = "/api/v1/radar-scans/{id}/cartesian.png",
    params(("id" = i64, Path, description = "radar scan id"), CartesianQuery),
    responses((status = 200, description = "bilinear polar-to-Cartesian grey image, x forward = up, y right; strong ETag, Cache-Control (immutable unless undistort=estimated)", content_type = "image/png", body = Vec<u8>),
              (status = 304, description = "If-None-Match named the current ETag"),
              (status = 400, description = "a bad query value, the parameter named", body = ErrorBody),
              (status = 404, description = "no such scan", body = ErrorBody),
              (status = 409, description = "the file changed since ingest, or no ego velocity for undistort", body = ErrorBody),
              (status = 410, description = "the scan's file was deleted since ingest (named relative to the sequence)", body = ErrorBody)))]
pub async fn cartesian_png(
    State(state): State<AppState>,
    ApiPath(id): ApiPath<i64>,
    ApiQuery(q): ApiQuery<CartesianQuery>,
    headers: HeaderMap,
) -> ApiResult<Response> {
    let params = cartesian_params(q.resolution_m, q.width_px)?;
    let source = q.undistort.unwrap_or(UndistortSource::None);
    let grid = state.grid(params);
    let kind = ImageKind::Cartesian {
        resolution_bits: params.resolution_m.to_bits(),
        width_px: params.width_px,
    };
    scan_image(&state, id, kind, source, &headers, move |p| {
        let img = grid.render(&p.scan()?);
        Ok(encode_grey_png(params.width_px, params.width_px, &img)?)
    })
    .await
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
