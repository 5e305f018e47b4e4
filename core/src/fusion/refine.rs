//! MS3D++-style temporal refinement of fused boxes over a sequence
//! (docs/design/fusion-tracking.md §2.9), with the paper's final
//! threshold (keep boxes with score > 0.3).
//!
//! 1. Track the fused boxes in the world frame with the radlab tracker
//!    (every box may start a track, so every box belongs to one).
//! 2. Remove poor detections: tracks with fewer than
//!    `min_confident_boxes` boxes of score > `confident_score`.
//! 3. Motion state per track: static iff the first and last detections are
//!    less than `static_max_travel_m` apart and the mean of the x and y
//!    variances of the detections is below `static_max_var_m2` (MS3D's
//!    `get_motion_state`).
//! 4. Static tracks: every frame from the first to the last hit gets the
//!    kernel-density fusion of the track's detections in a window of
//!    `rolling_window` hits centred on the frame (MS3D uses the previous
//!    frames only; offline the centred window is the better estimate), with
//!    the score raised to at least `min_static_score`; gaps (occlusions)
//!    are filled. Confident static tracks (at least `propagate_min_boxes`
//!    confident boxes) are propagated `propagate_frames` frames before and
//!    after, score `s · degrade^|Δ|` floored at `propagate_min_score`.
//! 5. Dynamic tracks keep their fused boxes; gaps get the tracker's
//!    interpolated box with the lower score of the two neighbours.
//! 6. Per frame: back to the lidar frame, NMS (BEV IoU > `nms_iou`, higher
//!    score wins), keep score > `keep_score`.

use nalgebra::Isometry3;

use super::kbf::{heading_peak, peak_1d, peak_2d};
use super::{BoxClass, DetBox};
use crate::Result;
use crate::geometry::bev_iou;
use crate::tracking::{TrackBox, Tracker, TrackerConfig, WorldBox};

/// Refinement parameters.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RefineConfig {
    /// Tracker used to link fused boxes (births from every box).
    pub tracker: TrackerConfig,
    pub confident_score: f64,
    pub min_confident_boxes: usize,
    pub static_max_travel_m: f64,
    pub static_max_var_m2: f64,
    pub rolling_window: usize,
    pub min_static_score: f64,
    pub propagate_min_boxes: usize,
    pub propagate_frames: usize,
    pub propagate_degrade: f64,
    pub propagate_min_score: f64,
    pub nms_iou: f64,
    /// Final filter: keep boxes with score strictly above (paper: 0.3).
    pub keep_score: f64,
}

impl Default for RefineConfig {
    fn default() -> Self {
        RefineConfig {
            tracker: TrackerConfig {
                high_score: 0.0,
                low_score: 0.0,
                min_hits: 1,
                max_unmatched_s: 1.0,
                ..TrackerConfig::default()
            },
            confident_score: 0.6,
            min_confident_boxes: 3,
            static_max_travel_m: 1.0,
            static_max_var_m2: 0.1,
            rolling_window: 10,
            min_static_score: 0.8,
            propagate_min_boxes: 10,
            propagate_frames: 5,
            propagate_degrade: 0.95,
            propagate_min_score: 0.3,
            nms_iou: 0.1,
            keep_score: 0.3,
        }
    }
}

/// One frame of fused boxes with its lidar pose.
#[allow(non_snake_case)]
#[derive(Debug, Clone)]
pub struct RefineFrame {
    pub t_us: i64,
    pub T_enu_lidar: Isometry3<f64>,
    pub boxes: Vec<DetBox>,
}

/// What refinement did, for reports.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct RefineStats {
    pub tracks: usize,
    pub tracks_removed: usize,
    pub static_tracks: usize,
    pub boxes_in: usize,
    pub boxes_out: usize,
    pub boxes_filled: usize,
    pub boxes_propagated: usize,
}

/// Refines a sequence of fused frames; returns the refined boxes per frame
/// (lidar frame of each frame) and statistics.
pub fn refine(
    frames: &[RefineFrame],
    cfg: &RefineConfig,
) -> Result<(Vec<Vec<DetBox>>, RefineStats)> {
    let mut stats = RefineStats::default();
    let world: Vec<Vec<WorldBox>> = frames
        .iter()
        .map(|f| {
            f.boxes
                .iter()
                .map(|b| WorldBox::from_lidar(b, &f.T_enu_lidar))
                .collect()
        })
        .collect();
    stats.boxes_in = world.iter().map(Vec::len).sum();
    let mut tracker = Tracker::new(cfg.tracker.clone());
    for (f, w) in frames.iter().zip(&world) {
        tracker.step(f.t_us, w)?;
    }
    let tracks = tracker.finish();
    stats.tracks = tracks.len();
    // Candidate world boxes per frame: (box, class, score).
    let mut cand: Vec<Vec<(TrackBox, BoxClass, f64)>> = vec![Vec::new(); frames.len()];
    for t in &tracks {
        let hits: Vec<&TrackBox> = t.boxes.iter().filter(|b| b.det_index.is_some()).collect();
        let confident = hits
            .iter()
            .filter(|b| b.det_score.unwrap_or(0.0) > cfg.confident_score)
            .count();
        if confident < cfg.min_confident_boxes {
            stats.tracks_removed += 1;
            continue;
        }
        let det = |b: &TrackBox| world[b.frame_index][b.det_index.unwrap_or(0)];
        let dets: Vec<WorldBox> = hits.iter().map(|b| det(b)).collect();
        let first = dets[0];
        let last = dets[dets.len() - 1];
        let n = dets.len() as f64;
        let (mx, my) = (
            dets.iter().map(|d| d.x).sum::<f64>() / n,
            dets.iter().map(|d| d.y).sum::<f64>() / n,
        );
        let var = 0.5
            * (dets.iter().map(|d| (d.x - mx).powi(2)).sum::<f64>() / n
                + dets.iter().map(|d| (d.y - my).powi(2)).sum::<f64>() / n);
        let is_static = (first.x - last.x).hypot(first.y - last.y) < cfg.static_max_travel_m
            && var < cfg.static_max_var_m2;
        if !is_static {
            for (k, b) in t.boxes.iter().enumerate() {
                match b.det_index {
                    Some(i) => {
                        let d = world[b.frame_index][i];
                        let tb = TrackBox {
                            x: d.x,
                            y: d.y,
                            z: d.z,
                            l: d.l,
                            w: d.w,
                            h: d.h,
                            yaw: d.yaw,
                            ..*b
                        };
                        cand[b.frame_index].push((tb, t.class, d.score));
                    }
                    None => {
                        let prev = t.boxes[..k].iter().rev().find_map(|b| b.det_score);
                        let next = t.boxes[k + 1..].iter().find_map(|b| b.det_score);
                        let s = prev.unwrap_or(0.0).min(next.unwrap_or(0.0));
                        stats.boxes_filled += 1;
                        cand[b.frame_index].push((*b, t.class, s));
                    }
                }
            }
            continue;
        }
        stats.static_tracks += 1;
        let half = cfg.rolling_window.max(1) / 2;
        let mut xy = Vec::new();
        let mut wts = Vec::new();
        let mut vals = Vec::new();
        let mut fused_boxes = Vec::with_capacity(t.boxes.len());
        for b in &t.boxes {
            // Hits nearest this frame: a window of rolling_window hits.
            let pos = hits.partition_point(|h| h.frame_index < b.frame_index);
            let lo = pos.saturating_sub(half);
            let hi = (lo + cfg.rolling_window.max(1)).min(dets.len());
            let lo = hi.saturating_sub(cfg.rolling_window.max(1));
            let win = &dets[lo..hi];
            let total: f64 = win.iter().map(|d| d.score.max(1e-6)).sum();
            wts.clear();
            wts.extend(win.iter().map(|d| d.score.max(1e-6) / total));
            xy.clear();
            xy.extend(win.iter().map(|d| [d.x, d.y]));
            let [x, y] = peak_2d(&xy, &wts, 1.0, 0.02);
            let mut p1 = |f: &dyn Fn(&WorldBox) -> f64, bw: f64, floor: f64| {
                vals.clear();
                vals.extend(win.iter().map(f));
                peak_1d(&vals, &wts, bw, floor)
            };
            let z = p1(&|d| d.z, 1.0, 0.02);
            let l = p1(&|d| d.l, 2.0, 0.02);
            let w = p1(&|d| d.w, 2.0, 0.02);
            let h = p1(&|d| d.h, 2.0, 0.02);
            let mut score = p1(&|d| d.score, 1.0, 0.01);
            let yaws: Vec<f64> = win.iter().map(|d| d.yaw).collect();
            let yaw = heading_peak(&yaws, &wts, 0.1);
            if score > cfg.keep_score {
                score = score.max(cfg.min_static_score);
            }
            if b.det_index.is_none() {
                stats.boxes_filled += 1;
            }
            let tb = TrackBox {
                x,
                y,
                z,
                l,
                w,
                h,
                yaw,
                vx: 0.0,
                vy: 0.0,
                ..*b
            };
            fused_boxes.push((tb, score.clamp(0.0, 1.0)));
        }
        for &(tb, s) in &fused_boxes {
            cand[tb.frame_index].push((tb, t.class, s));
        }
        if confident >= cfg.propagate_min_boxes {
            let (f0, s0) = fused_boxes[0];
            let (f1, s1) = fused_boxes[fused_boxes.len() - 1];
            for k in 1..=cfg.propagate_frames {
                let decay = cfg.propagate_degrade.powi(k as i32);
                if f0.frame_index >= k {
                    let fi = f0.frame_index - k;
                    let s = (s0 * decay).clamp(cfg.propagate_min_score, 1.0);
                    cand[fi].push((
                        TrackBox {
                            frame_index: fi,
                            t_us: frames[fi].t_us,
                            det_index: None,
                            det_score: None,
                            ..f0
                        },
                        t.class,
                        s,
                    ));
                    stats.boxes_propagated += 1;
                }
                let fi = f1.frame_index + k;
                if fi < frames.len() {
                    let s = (s1 * decay).clamp(cfg.propagate_min_score, 1.0);
                    cand[fi].push((
                        TrackBox {
                            frame_index: fi,
                            t_us: frames[fi].t_us,
                            det_index: None,
                            det_score: None,
                            ..f1
                        },
                        t.class,
                        s,
                    ));
                    stats.boxes_propagated += 1;
                }
            }
        }
    }
    // Back to lidar frames, NMS, threshold.
    let mut out = Vec::with_capacity(frames.len());
    for (f, c) in frames.iter().zip(cand) {
        let mut boxes: Vec<DetBox> = c
            .iter()
            .map(|(tb, class, s)| tb.to_lidar(*class, *s, &f.T_enu_lidar).0)
            .collect();
        boxes.sort_by(|a, b| b.score.total_cmp(&a.score));
        let mut kept: Vec<DetBox> = Vec::with_capacity(boxes.len());
        for b in boxes {
            if b.score <= cfg.keep_score {
                continue;
            }
            let bev = b.bev();
            if kept
                .iter()
                .any(|k| k.class == b.class && bev_iou(&k.bev(), &bev) > cfg.nms_iou)
            {
                continue;
            }
            kept.push(b);
        }
        stats.boxes_out += kept.len();
        out.push(kept);
    }
    Ok((out, stats))
}
