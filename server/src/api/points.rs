//! `GET /lidar-frames/{id}/points`: a lidar frame's points as stored, or
//! prepared for a detector as in the paper: deskewed to the frame's mid
//! timestamp with the constant body-rate model, and with the previous
//! sweeps accumulated into the frame through the lidar poses.

use axum::Json;
use axum::extract::State;
use axum::http::{HeaderValue, header};
use axum::response::{IntoResponse, Response};
use nalgebra::Isometry3;
use radlab_core::boreas::lidar::LidarPoint;
use radlab_core::boreas::{decode_lidar_bin, encode_lidar_bin};
use radlab_core::lidar_ops::{Sweep, accumulate_sweeps, deskew_with_pose};
use radlab_store::sequences as seqs;

use super::AppState;
use super::extract::{ApiPath, ApiQuery};
use super::types::{PointSource, PointsFormat, PointsJson, PointsQuery};
use crate::error::{ApiError, ApiResult, ErrorBody};

/// Most sweeps one request may accumulate.
pub const MAX_SWEEPS: usize = 10;

fn parse_query(q: &PointsQuery) -> ApiResult<(PointsFormat, bool, usize)> {
    let format = q.format.unwrap_or(PointsFormat::Binary);
    let deskew = q.deskew.unwrap_or(false);
    let sweeps = q.sweeps.unwrap_or(1);
    if !(1..=MAX_SWEEPS).contains(&sweeps) {
        return Err(ApiError::bad_field(
            "sweeps",
            format!("query parameter sweeps must be an integer in 1..={MAX_SWEEPS}, got {sweeps}"),
        ));
    }
    Ok((format, deskew, sweeps))
}

fn header_num(r: &mut Response, name: &'static str, v: usize) {
    r.headers_mut().insert(name, HeaderValue::from(v as u64));
}

#[utoipa::path(get, path = "/api/v1/lidar-frames/{id}/points",
    params(("id" = i64, Path, description = "lidar frame id"), PointsQuery),
    responses((status = 200, description = "binary: little-endian float32 x, y, z, intensity, laser_id, t_s, 24 bytes a point, lidar frame of this frame (the Boreas .bin layout); this frame's points first, then the previous frames newest first; t_s is the point's time in s relative to THIS frame's timestamp (so accumulated points have t_s near -0.1 (sweeps-1)). Headers x-radlab-num-points, x-radlab-sweeps (sweeps actually used), x-radlab-sweeps-requested, x-radlab-deskewed. json: {frame_id, timestamp_us, deskewed, sweeps, sweeps_requested, num_points, sources: [{frame_id, timestamp_us, num_points}], fields, points: [[...]]}", content((Vec<u8> = "application/octet-stream"), (PointsJson = "application/json"))),
               (status = 400, description = "a bad query value, the parameter named", body = ErrorBody),
               (status = 404, description = "no such lidar frame", body = ErrorBody),
               (status = 422, description = "a frame time outside the sequence's lidar poses", body = ErrorBody)))]
pub async fn lidar_points(
    State(state): State<AppState>,
    ApiPath(id): ApiPath<i64>,
    ApiQuery(q): ApiQuery<PointsQuery>,
) -> ApiResult<Response> {
    let (format, deskew, sweeps) = parse_query(&q)?;
    let frame = seqs::get_lidar_frame(&state.store.pool, id).await?;
    let file = seqs::get_file(&state.store.pool, frame.file_id).await?;
    let bytes = state.store.read_file(&file).await?;
    if !deskew && sweeps == 1 && format == PointsFormat::Binary {
        // As stored, byte for byte.
        let n = bytes.len() / radlab_core::boreas::lidar::LIDAR_POINT_BYTES;
        let mut r = bytes.into_response();
        set_binary_headers(&mut r, n, 1, 1, false);
        return Ok(r);
    }
    // The previous frames, newest first (idx is dense from 0 per sequence).
    let first_idx = (frame.idx - (sweeps as i64 - 1)).max(0);
    let mut previous = Vec::new();
    if first_idx < frame.idx {
        let (rows, _) = seqs::list_lidar_frames(
            &state.store.pool,
            frame.sequence_id,
            first_idx,
            frame.idx - first_idx,
        )
        .await?;
        for row in rows.into_iter().rev().filter(|r| r.idx < frame.idx) {
            let f = seqs::get_file(&state.store.pool, row.file_id).await?;
            let b = state.store.read_file(&f).await?;
            previous.push((row, f.rel_path, b));
        }
    }
    let needs_poses = deskew || !previous.is_empty();
    let track = if needs_poses {
        Some(state.pose_track(frame.sequence_id, "lidar").await?)
    } else {
        None
    };
    let sweeps_used = 1 + previous.len();
    let cur_t_us = frame.timestamp_us;
    let mut sources = vec![PointSource {
        frame_id: frame.id,
        timestamp_us: cur_t_us,
        num_points: 0,
    }];
    for (row, _, _) in &previous {
        sources.push(PointSource {
            frame_id: row.id,
            timestamp_us: row.timestamp_us,
            num_points: 0,
        });
    }
    let rel_path = file.rel_path.clone();
    let (points, counts) =
        tokio::task::spawn_blocking(move || -> ApiResult<(Vec<LidarPoint>, Vec<usize>)> {
            let prepare = |bytes: &[u8],
                           name: &str,
                           t_us: i64|
             -> ApiResult<(Vec<LidarPoint>, Option<Isometry3<f64>>)> {
                let pts = decode_lidar_bin(bytes, name)?;
                let Some(track) = &track else {
                    return Ok((pts, None));
                };
                let pose = track.interpolate(t_us).map_err(|e| {
                    ApiError::unprocessable(format!("{name}: frame timestamp {t_us} us: {e}"))
                })?;
                let pts = if deskew {
                    deskew_with_pose(&pts, &pose)
                } else {
                    pts
                };
                Ok((pts, Some(pose.T_enu_sensor)))
            };
            let (cur, cur_pose) = prepare(&bytes, &rel_path, cur_t_us)?;
            if previous.is_empty() {
                let n = cur.len();
                return Ok((cur, vec![n]));
            }
            let mut prev = Vec::with_capacity(previous.len());
            for (row, name, b) in &previous {
                let (pts, pose) = prepare(b, name, row.timestamp_us)?;
                prev.push((row.timestamp_us, pose.expect("poses loaded"), pts));
            }
            let cur_pose = cur_pose.expect("poses loaded");
            let sweeps: Vec<Sweep<'_>> = prev
                .iter()
                .map(|(t_us, pose, pts)| Sweep {
                    t_us: *t_us,
                    T_enu_lidar: pose,
                    points: pts,
                })
                .collect();
            let counts = std::iter::once(cur.len())
                .chain(prev.iter().map(|(_, _, p)| p.len()))
                .collect();
            let all = accumulate_sweeps(
                Sweep {
                    t_us: cur_t_us,
                    T_enu_lidar: &cur_pose,
                    points: &cur,
                },
                &sweeps,
            );
            Ok((all, counts))
        })
        .await??;
    for (s, n) in sources.iter_mut().zip(&counts) {
        s.num_points = *n;
    }
    match format {
        PointsFormat::Binary => {
            let mut out = Vec::new();
            encode_lidar_bin(&points, &mut out);
            let mut r = out.into_response();
            set_binary_headers(&mut r, points.len(), sweeps_used, sweeps, deskew);
            Ok(r)
        }
        PointsFormat::Json => {
            let rows: Vec<[f32; 6]> = points
                .iter()
                .map(|p| [p.x, p.y, p.z, p.intensity, p.laser_id, p.t_s])
                .collect();
            Ok(Json(PointsJson {
                frame_id: id,
                timestamp_us: cur_t_us,
                deskewed: deskew,
                sweeps: sweeps_used,
                sweeps_requested: sweeps,
                num_points: rows.len(),
                sources,
                fields: ["x", "y", "z", "intensity", "laser_id", "t_s"]
                    .map(String::from)
                    .to_vec(),
                points: rows,
            })
            .into_response())
        }
    }
}

fn set_binary_headers(r: &mut Response, n: usize, used: usize, requested: usize, deskew: bool) {
    r.headers_mut().insert(
        header::CONTENT_TYPE,
        HeaderValue::from_static("application/octet-stream"),
    );
    r.headers_mut().insert(
        "x-radlab-point-layout",
        HeaderValue::from_static("f32le:x,y,z,intensity,laser_id,t_s"),
    );
    header_num(r, "x-radlab-num-points", n);
    header_num(r, "x-radlab-sweeps", used);
    header_num(r, "x-radlab-sweeps-requested", requested);
    r.headers_mut().insert(
        "x-radlab-deskewed",
        HeaderValue::from_static(if deskew { "true" } else { "false" }),
    );
}
