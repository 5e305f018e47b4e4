//! Annotation overlays of a radar scan for the browser editor:
//!
//! - `GET /radar-scans/{id}/lidar-points`: the points of the lidar sweep
//!   nearest in time, deskewed to the radar scan's timestamp and carried
//!   into the radar frame, as little-endian f32 `x, y` pairs (m).
//! - `GET /radar-scans/{id}/motion.png`: the ego-compensated absolute
//!   difference of the scan's Cartesian image to the previous scan's, so
//!   that moving vehicles stand out from static clutter.

use axum::extract::State;
use axum::http::{HeaderValue, header};
use axum::response::{IntoResponse, Response};
use nalgebra::{Isometry3, Point3};
use radlab_core::boreas::lidar::LidarPoint;
use radlab_core::boreas::{
    CartesianParams, RadarDecodeOptions, decode_lidar_bin, decode_radar_png, encode_grey_png,
    metric_to_pixel, pixel_to_metric,
};
use radlab_core::lidar_ops::deskew_with_pose;
use radlab_store::sequences as seqs;
use serde::Deserialize;

use super::AppState;
use super::extract::{ApiPath, ApiQuery};
use crate::error::{ApiError, ApiResult, ErrorBody};

/// Default and largest `max_points` of `lidar-points`.
pub const DEFAULT_MAX_POINTS: usize = 20_000;
pub const MAX_MAX_POINTS: usize = 200_000;

/// Query of `lidar-points`.
#[derive(Debug, Deserialize, utoipa::IntoParams)]
#[serde(deny_unknown_fields)]
#[into_params(parameter_in = Query)]
pub struct LidarOverlayQuery {
    /// At most this many points (an even subsample of the sweep), 1..=200000,
    /// default 20000.
    pub max_points: Option<usize>,
}

/// Query of `motion.png` (the Cartesian image parameters of `cartesian.png`).
#[derive(Debug, Deserialize, utoipa::IntoParams)]
#[serde(deny_unknown_fields)]
#[into_params(parameter_in = Query)]
pub struct MotionQuery {
    /// Metres per pixel in [0.01, 5], default 0.2384.
    pub resolution_m: Option<f64>,
    /// 16..=4096, default 640.
    pub width_px: Option<usize>,
}

/// Points of a lidar sweep in the radar frame at the radar time `t_radar_us`.
///
/// Each point is measured in the lidar frame at its own time
/// `t_lidar_us + t_s`. Shifting its offset to `τ = t_s + (t_lidar_us −
/// t_radar_us)` and deskewing with the constant body-rate model around the
/// lidar pose at `t_radar_us` (see [`deskew_with_pose`]) gives it in the
/// lidar frame at `t_radar_us`; the rigid mount `T_radar_lidar` then gives
/// the radar frame at that time. Only every `stride`-th point is kept.
#[allow(non_snake_case)]
pub fn lidar_in_radar_frame(
    points: &[LidarPoint],
    t_lidar_us: i64,
    t_radar_us: i64,
    lidar_pose_at_radar_time: &radlab_core::boreas::PoseSample,
    T_radar_lidar: &Isometry3<f64>,
    stride: usize,
) -> Vec<[f32; 2]> {
    let shift_s = ((t_lidar_us - t_radar_us) as f64 * 1e-6) as f32;
    let kept: Vec<LidarPoint> = points
        .iter()
        .step_by(stride.max(1))
        .map(|p| LidarPoint {
            t_s: p.t_s + shift_s,
            ..*p
        })
        .collect();
    deskew_with_pose(&kept, lidar_pose_at_radar_time)
        .iter()
        .map(|p| {
            let q = T_radar_lidar * Point3::new(p.x as f64, p.y as f64, p.z as f64);
            [q.x as f32, q.y as f32]
        })
        .collect()
}

/// The lidar frame of `sequence_id` nearest in time to `t_us`: a binary
/// search over the frame index (frames are dense in `idx` and in time
/// order), one indexed row read a step.
async fn nearest_lidar_frame(
    state: &AppState,
    sequence_id: i64,
    t_us: i64,
) -> ApiResult<seqs::LidarFrameRow> {
    let pool = &state.store.pool;
    let (first, total) = seqs::list_lidar_frames(pool, sequence_id, 0, 1).await?;
    let Some(first) = first.into_iter().next() else {
        return Err(ApiError::not_found(format!(
            "sequence {sequence_id} has no lidar frames"
        )));
    };
    let at = |i: i64| async move {
        let (rows, _) = seqs::list_lidar_frames(pool, sequence_id, i, 1).await?;
        rows.into_iter().next().ok_or_else(|| {
            ApiError::not_found(format!("sequence {sequence_id} has no lidar frame {i}"))
        })
    };
    // Last index whose timestamp is <= t_us (or 0).
    let (mut lo, mut hi) = (0_i64, total - 1);
    let mut lo_row = first;
    if lo_row.timestamp_us < t_us {
        while lo < hi {
            let mid = (lo + hi + 1) / 2;
            let row = at(mid).await?;
            if row.timestamp_us <= t_us {
                lo = mid;
                lo_row = row;
            } else {
                hi = mid - 1;
            }
        }
    }
    if lo + 1 < total {
        let next = at(lo + 1).await?;
        if (next.timestamp_us - t_us).abs() < (lo_row.timestamp_us - t_us).abs() {
            return Ok(next);
        }
    }
    Ok(lo_row)
}

fn header_i64(r: &mut Response, name: &'static str, v: i64) {
    r.headers_mut().insert(name, HeaderValue::from(v));
}

#[utoipa::path(get, path = "/api/v1/radar-scans/{id}/lidar-points",
    params(("id" = i64, Path, description = "radar scan id"), LidarOverlayQuery),
    responses((status = 200, description = "little-endian float32 x, y pairs (8 bytes a point), m, in the radar frame at the scan's timestamp: the points of the lidar frame nearest in time, deskewed to the radar scan's timestamp with the lidar pose's body rates and carried by the calibration T_radar_lidar. Headers x-radlab-num-points, x-radlab-lidar-frame-id, x-radlab-lidar-timestamp-us", content_type = "application/octet-stream", body = Vec<u8>),
               (status = 400, description = "a bad query value, the parameter named", body = ErrorBody),
               (status = 404, description = "no such scan, or a sequence without lidar frames", body = ErrorBody),
               (status = 422, description = "the scan time is outside the sequence's lidar poses", body = ErrorBody)))]
pub async fn scan_lidar_points(
    State(state): State<AppState>,
    ApiPath(id): ApiPath<i64>,
    ApiQuery(q): ApiQuery<LidarOverlayQuery>,
) -> ApiResult<Response> {
    let max_points = q.max_points.unwrap_or(DEFAULT_MAX_POINTS);
    if !(1..=MAX_MAX_POINTS).contains(&max_points) {
        return Err(ApiError::bad_field(
            "max_points",
            format!(
                "query parameter max_points must be an integer in 1..={MAX_MAX_POINTS}, got {max_points}"
            ),
        ));
    }
    let scan = seqs::get_radar_scan(&state.store.pool, id).await?;
    let seq = seqs::get_sequence(&state.store.pool, scan.sequence_id).await?;
    #[allow(non_snake_case)]
    let T_radar_lidar = seq.calibration()?.T_radar_lidar_isometry();
    let frame = nearest_lidar_frame(&state, scan.sequence_id, scan.timestamp_us).await?;
    let file = seqs::get_file(&state.store.pool, frame.file_id).await?;
    let bytes = state.store.read_file(&file).await?;
    let track = state.pose_track(scan.sequence_id, "lidar").await?;
    let pose = track.interpolate(scan.timestamp_us).map_err(|e| {
        ApiError::unprocessable(format!(
            "radar scan {id} at {} us: lidar pose: {e}",
            scan.timestamp_us
        ))
    })?;
    let (t_lidar_us, t_radar_us) = (frame.timestamp_us, scan.timestamp_us);
    let out = tokio::task::spawn_blocking(move || -> ApiResult<Vec<u8>> {
        let pts = decode_lidar_bin(&bytes, &file.rel_path)?;
        let stride = pts.len().div_ceil(max_points).max(1);
        let xy = lidar_in_radar_frame(&pts, t_lidar_us, t_radar_us, &pose, &T_radar_lidar, stride);
        let mut out = Vec::with_capacity(xy.len() * 8);
        for [x, y] in xy {
            out.extend_from_slice(&x.to_le_bytes());
            out.extend_from_slice(&y.to_le_bytes());
        }
        Ok(out)
    })
    .await??;
    let n = out.len() / 8;
    let mut r = out.into_response();
    r.headers_mut().insert(
        header::CONTENT_TYPE,
        HeaderValue::from_static("application/octet-stream"),
    );
    header_i64(&mut r, "x-radlab-num-points", n as i64);
    header_i64(&mut r, "x-radlab-lidar-frame-id", frame.id);
    header_i64(&mut r, "x-radlab-lidar-timestamp-us", frame.timestamp_us);
    Ok(r)
}

/// The motion image: for each pixel of `cur` (radar frame at the current
/// scan), the point is carried into the other scan's radar frame by
/// `T_other_cur = T_enu_radar(other)⁻¹ · T_enu_radar(cur)` (the two scans'
/// radar poses, ground plane z = 0) and compared with the other image
/// there. To forgive the sub-pixel misalignment of speckle and the in-scan
/// motion distortion, a pixel's value is the smallest absolute difference
/// to the 3 × 3 neighbourhood around the carried point: static clutter that
/// lines up within a pixel goes dark, a vehicle that moved by more than a
/// pixel (≈ 1 m/s at 0.24 m/px and 4 Hz) keeps its brightness.
#[allow(non_snake_case)]
pub fn motion_image(
    cur: &[u8],
    other: &[u8],
    params: &CartesianParams,
    T_other_cur: &Isometry3<f64>,
) -> Vec<u8> {
    let w = params.width_px;
    let mut out = vec![0_u8; w * w];
    for row in 0..w {
        for col in 0..w {
            let v = cur[row * w + col];
            if v == 0 {
                continue;
            }
            let (x, y) = pixel_to_metric(col as f64, row as f64, params);
            let p = T_other_cur * Point3::new(x, y, 0.0);
            let (c2, r2) = metric_to_pixel(p.x, p.y, params);
            let (c2, r2) = (c2.round() as i64, r2.round() as i64);
            let mut best = v;
            for dr in -1..=1 {
                for dc in -1..=1 {
                    let (rr, cc) = (r2 + dr, c2 + dc);
                    if rr < 0 || cc < 0 || rr >= w as i64 || cc >= w as i64 {
                        continue;
                    }
                    best = best.min(v.abs_diff(other[rr as usize * w + cc as usize]));
                }
            }
            out[row * w + col] = best;
        }
    }
    out
}

#[utoipa::path(get, path = "/api/v1/radar-scans/{id}/motion.png",
    params(("id" = i64, Path, description = "radar scan id"), MotionQuery),
    responses((status = 200, description = "8-bit grey PNG, the geometry of cartesian.png: the absolute difference of this scan's Cartesian image to the previous scan's (the next scan's for the first), ego-compensated with the two scans' radar poses (the smallest difference over the 3 x 3 pixels around the compensated point). Header x-radlab-motion-reference-scan-id names the other scan", content_type = "image/png", body = Vec<u8>),
               (status = 400, description = "a bad query value, the parameter named", body = ErrorBody),
               (status = 404, description = "no such scan, or a sequence of one scan", body = ErrorBody),
               (status = 422, description = "a scan time outside the sequence's radar poses", body = ErrorBody)))]
pub async fn motion_png(
    State(state): State<AppState>,
    ApiPath(id): ApiPath<i64>,
    ApiQuery(q): ApiQuery<MotionQuery>,
) -> ApiResult<Response> {
    let params = super::sensors::cartesian_params(q.resolution_m, q.width_px)?;
    let pool = &state.store.pool;
    let scan = seqs::get_radar_scan(pool, id).await?;
    let other_idx = if scan.idx > 0 { scan.idx - 1 } else { 1 };
    let (rows, _) = seqs::list_radar_scans(pool, scan.sequence_id, other_idx, 1).await?;
    let Some(other) = rows.into_iter().next() else {
        return Err(ApiError::not_found(format!(
            "radar scan {id} has no neighbouring scan to difference against"
        )));
    };
    let seq = seqs::get_sequence(pool, scan.sequence_id).await?;
    let calib = seq.calibration()?;
    let radar = state.pose_track(scan.sequence_id, "radar").await?;
    let pose_at = |t_us: i64| {
        radar.interpolate(t_us).map_err(|e| {
            ApiError::unprocessable(format!("radar scan at {t_us} us: radar pose: {e}"))
        })
    };
    #[allow(non_snake_case)]
    let T_other_cur = pose_at(other.timestamp_us)?.T_enu_sensor.inverse()
        * pose_at(scan.timestamp_us)?.T_enu_sensor;
    let mut files = Vec::new();
    for s in [&scan, &other] {
        let f = seqs::get_file(pool, s.file_id).await?;
        let b = state.store.read_file(&f).await?;
        files.push((b, f.rel_path, s.resolution_m));
    }
    let grid = state.grid(params);
    let offset_m = calib.radar_offset_m;
    let out = tokio::task::spawn_blocking(move || -> ApiResult<Vec<u8>> {
        let mut imgs = Vec::new();
        for (bytes, name, res) in &files {
            let opts = RadarDecodeOptions {
                resolution_m: Some(*res),
                range_offset_m: offset_m,
            };
            imgs.push(grid.render(&decode_radar_png(bytes, name, &opts)?));
        }
        let m = motion_image(&imgs[0], &imgs[1], &params, &T_other_cur);
        Ok(encode_grey_png(params.width_px, params.width_px, &m)?)
    })
    .await??;
    let mut r = out.into_response();
    r.headers_mut()
        .insert(header::CONTENT_TYPE, HeaderValue::from_static("image/png"));
    header_i64(&mut r, "x-radlab-motion-reference-scan-id", other.id);
    Ok(r)
}

#[cfg(test)]
mod tests {
    use nalgebra::{Translation3, UnitQuaternion, Vector3};
    use radlab_core::boreas::PoseSample;

    use super::*;

    fn pt(x: f32, y: f32, z: f32, t_s: f32) -> LidarPoint {
        LidarPoint {
            x,
            y,
            z,
            intensity: 0.0,
            laser_id: 0.0,
            t_s,
        }
    }

    /// A lidar driving straight along its own +x at 10 m/s without turning:
    /// a point measured τ seconds after the radar time is, in the lidar
    /// frame at the radar time, 10 τ m further along x (the lidar had moved
    /// forward by then). With T_radar_lidar = diag(1, −1, −1) plus a 0.5 m
    /// offset (the Boreas mount, z down), x stays and y flips.
    #[test]
    #[allow(non_snake_case)]
    fn straight_drive_shifts_points_by_speed_times_time_offset() {
        let pose = PoseSample {
            t_us: 1_000_000,
            T_enu_sensor: Isometry3::identity(),
            v_enu_mps: Vector3::new(10.0, 0.0, 0.0),
            w_sensor_radps: Vector3::zeros(),
        };
        let T_radar_lidar = Isometry3::from_parts(
            Translation3::new(0.5, 0.0, 0.0),
            UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI),
        );
        // Lidar frame 40 ms after the radar scan; point offsets within it.
        let t_lidar_us = 1_040_000;
        let pts = [pt(5.0, 2.0, 0.0, -0.05), pt(-3.0, 1.0, 1.0, 0.02)];
        let got = lidar_in_radar_frame(&pts, t_lidar_us, 1_000_000, &pose, &T_radar_lidar, 1);
        for (p, g) in pts.iter().zip(&got) {
            let tau = p.t_s as f64 + 0.04;
            let want_x = p.x as f64 + 10.0 * tau + 0.5;
            let want_y = -(p.y as f64);
            assert!((g[0] as f64 - want_x).abs() < 1e-4, "{g:?} vs {want_x}");
            assert!((g[1] as f64 - want_y).abs() < 1e-4, "{g:?} vs {want_y}");
        }
        // The stride keeps every other point.
        let got = lidar_in_radar_frame(&pts, t_lidar_us, 1_000_000, &pose, &T_radar_lidar, 2);
        assert_eq!(got.len(), 1);
    }

    /// A turning lidar (yaw rate ω): a point straight ahead at range r,
    /// measured τ later, is in the frame at the radar time rotated by ωτ.
    #[test]
    fn turning_lidar_rotates_points_by_yaw_rate_times_offset() {
        let w = 0.5;
        let pose = PoseSample {
            t_us: 0,
            T_enu_sensor: Isometry3::identity(),
            v_enu_mps: Vector3::zeros(),
            w_sensor_radps: Vector3::new(0.0, 0.0, w),
        };
        let got = lidar_in_radar_frame(
            &[pt(20.0, 0.0, 0.0, 0.0)],
            100_000,
            0,
            &pose,
            &Isometry3::identity(),
            1,
        );
        let a = w * 0.1;
        assert!((got[0][0] as f64 - 20.0 * a.cos()).abs() < 1e-4, "{got:?}");
        assert!((got[0][1] as f64 - 20.0 * a.sin()).abs() < 1e-4, "{got:?}");
    }

    /// A static blob seen by a moving radar lines up after compensation
    /// (dark), a blob that moved stays bright.
    #[test]
    #[allow(non_snake_case)]
    fn motion_image_darkens_static_and_keeps_moving_blobs() {
        let params = CartesianParams {
            resolution_m: 0.5,
            width_px: 101,
        };
        let w = params.width_px;
        let paint = |img: &mut Vec<u8>, x: f64, y: f64| {
            let (c, r) = metric_to_pixel(x, y, &params);
            let (c, r) = (c.round() as usize, r.round() as usize);
            for rr in r - 1..=r + 1 {
                for cc in c - 1..=c + 1 {
                    img[rr * w + cc] = 200;
                }
            }
        };
        // The radar moved 2 m forward (+x) between the scans: a static
        // blob at x = 10 in the previous frame is at x = 8 now; a car at
        // (0, 10) previously is at (-2 + 5, 10) now (it drove 5 m).
        let mut prev = vec![0_u8; w * w];
        let mut cur = vec![0_u8; w * w];
        paint(&mut prev, 10.0, 0.0);
        paint(&mut cur, 8.0, 0.0);
        paint(&mut prev, 0.0, 10.0);
        paint(&mut cur, 3.0, 10.0);
        let T_prev_cur = Isometry3::translation(2.0, 0.0, 0.0);
        let m = motion_image(&cur, &prev, &params, &T_prev_cur);
        let at = |x: f64, y: f64| {
            let (c, r) = metric_to_pixel(x, y, &params);
            m[r.round() as usize * w + c.round() as usize]
        };
        assert_eq!(at(8.0, 0.0), 0, "static blob");
        assert_eq!(at(3.0, 10.0), 200, "moving blob");
    }
}
