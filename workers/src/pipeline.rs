//! The labelling stages over plain data: detector views -> fused boxes ->
//! lidar tracks -> refined trajectories -> radar boxes at t*.
//!
//! Each function converts between radlab-json scans (what label versions
//! store) and the core stage types, and calls the pure core stage. The job
//! adapters load their inputs from the store and write the returned scans
//! as a new label version; tests run the whole chain on a simulated drive
//! without a database.

use std::collections::BTreeMap;

use nalgebra::{Isometry3, Point3, Vector3};
use radlab_core::boreas::{BoreasLabel, PoseTrack};
use radlab_core::fusion::refine::{
    RefineConfig as TemporalConfig, RefineFrame, refine as temporal_refine,
};
use radlab_core::fusion::{BoxClass, DetBox, KbfConfig, KbfScratch, fuse_frame};
use radlab_core::labels::{LabelBox, LabelScan};
use radlab_core::tracking::{TrackerConfig, WorldBox, track_offline};
use radlab_core::trajectory::{RefineConfig, RefinedTrack, TrackBox, TrackInput, refine_tracks};
use radlab_core::transfer::{ScanTiming, TransferConfig, transfer_scan};

use crate::{Error, Result};

/// Lidar frame times with their sensor poses `T_enu_lidar`.
pub type FramePoses = BTreeMap<i64, Isometry3<f64>>;

/// Poses of the lidar at each frame time, from the lidar pose track.
pub fn frame_poses(
    track: &PoseTrack,
    frame_times_us: impl IntoIterator<Item = i64>,
) -> Result<FramePoses> {
    frame_times_us
        .into_iter()
        .map(|t| Ok((t, track.interpolate(t)?.T_enu_sensor)))
        .collect()
}

fn det_to_label(d: &DetBox, track_id: Option<String>, velocity: Option<[f64; 2]>) -> LabelBox {
    LabelBox {
        track_id,
        class: d.class.as_str().to_string(),
        x: d.x,
        y: d.y,
        z: Some(d.z),
        yaw: d.yaw,
        l: d.l,
        w: d.w,
        h: Some(d.h),
        vx: velocity.map(|v| v[0]),
        vy: velocity.map(|v| v[1]),
        score: Some(d.score),
        t_us: None,
        doppler: None,
        source: Some("auto".into()),
        box_id: None,
        keyframe: None,
    }
}

fn label_to_det(b: &LabelBox, at: &str) -> Result<DetBox> {
    let class = BoxClass::parse(&b.class)
        .ok_or_else(|| Error::input(at, format!("unknown class {:?}", b.class)))?;
    Ok(DetBox {
        class,
        x: b.x,
        y: b.y,
        z: b.z.unwrap_or(0.0),
        l: b.l,
        w: b.w,
        h: b.h.unwrap_or(1.5),
        yaw: b.yaw,
        score: b.score.unwrap_or(1.0),
    })
}

/// Stage `fuse`: kernel box fusion of every view's boxes per lidar frame,
/// then MS3D++-style temporal refinement. `views` maps view -> frame time ->
/// boxes (lidar frame, Boreas convention).
pub fn fuse(
    views: &BTreeMap<String, BTreeMap<i64, Vec<DetBox>>>,
    poses: &FramePoses,
    kbf: &KbfConfig,
    temporal: &TemporalConfig,
) -> Result<Vec<LabelScan>> {
    let mut scratch = KbfScratch::default();
    let mut frames = Vec::with_capacity(poses.len());
    let empty: Vec<DetBox> = Vec::new();
    for (t_us, pose) in poses {
        let per_view: Vec<&[DetBox]> = views
            .values()
            .map(|v| v.get(t_us).unwrap_or(&empty).as_slice())
            .collect();
        let fused = fuse_frame(&per_view, kbf, &mut scratch);
        frames.push(RefineFrame {
            t_us: *t_us,
            T_enu_lidar: *pose,
            boxes: fused.into_iter().map(|f| f.det).collect(),
        });
    }
    let (refined, _stats) = temporal_refine(&frames, temporal)?;
    Ok(frames
        .iter()
        .zip(refined)
        .map(|(f, boxes)| LabelScan {
            timestamp_us: f.t_us,
            ego: None,
            boxes: boxes.iter().map(|d| det_to_label(d, None, None)).collect(),
        })
        .collect())
}

/// Stage `track`: the offline tracker in the world frame; boxes come back in
/// each frame's lidar frame with track ids and velocities (lidar axes).
pub fn track(
    fused: &[LabelScan],
    poses: &FramePoses,
    cfg: &TrackerConfig,
) -> Result<Vec<LabelScan>> {
    let mut frames = Vec::with_capacity(fused.len());
    for s in fused {
        let pose = poses
            .get(&s.timestamp_us)
            .ok_or_else(|| Error::input(format!("frame {}", s.timestamp_us), "no lidar pose"))?;
        let mut boxes = Vec::with_capacity(s.boxes.len());
        for (i, b) in s.boxes.iter().enumerate() {
            boxes.push(WorldBox::from_lidar(
                &label_to_det(b, &format!("frame {}, box {i}", s.timestamp_us))?,
                pose,
            ));
        }
        frames.push((s.timestamp_us, boxes));
    }
    let tracks = track_offline(&frames, cfg)?;
    let mut out: BTreeMap<i64, Vec<LabelBox>> =
        fused.iter().map(|s| (s.timestamp_us, Vec::new())).collect();
    for t in &tracks {
        for b in &t.boxes {
            let Some(pose) = poses.get(&b.t_us) else {
                continue;
            };
            let (det, v) = b.to_lidar(t.class, t.score, pose);
            out.entry(b.t_us).or_default().push(det_to_label(
                &det,
                Some(format!("t{}", t.id)),
                Some(v),
            ));
        }
    }
    Ok(out
        .into_iter()
        .map(|(timestamp_us, boxes)| LabelScan {
            timestamp_us,
            ego: None,
            boxes,
        })
        .collect())
}

/// Group tracked lidar boxes by track id as trajectory inputs (ENU).
pub fn track_inputs(tracks: &[LabelScan], poses: &FramePoses) -> Vec<TrackInput> {
    let mut by_id: BTreeMap<String, TrackInput> = BTreeMap::new();
    for s in tracks {
        let Some(pose) = poses.get(&s.timestamp_us) else {
            continue;
        };
        for b in &s.boxes {
            let Some(id) = &b.track_id else { continue };
            let label = BoreasLabel {
                uuid: id.clone(),
                class: b.class.clone(),
                l: b.l,
                w: b.w,
                h: b.h.unwrap_or(1.5),
                x: b.x,
                y: b.y,
                z: b.z.unwrap_or(0.0),
                rotation_z: b.yaw,
                num_points: None,
                score: b.score,
            };
            let mut tb = TrackBox::from_boreas_lidar_label(&label, pose, s.timestamp_us);
            if let (Some(vx), Some(vy)) = (b.vx, b.vy) {
                let v = pose.rotation * Vector3::new(vx, vy, 0.0);
                tb.velocity_enu_mps = Some([v.x, v.y]);
            }
            by_id
                .entry(id.clone())
                .or_insert_with(|| TrackInput {
                    track_id: id.clone(),
                    class: b.class.clone(),
                    boxes: Vec::new(),
                })
                .boxes
                .push(tb);
        }
    }
    by_id.into_values().collect()
}

/// Stage `refine`: a continuous-time trajectory per track. Returns the
/// refined tracks and their boxes sampled at every lidar frame they span
/// (lidar frame, Boreas convention, velocities in lidar axes); only tracks
/// whose refined score passes the threshold are kept.
pub fn refine(
    tracks: &[LabelScan],
    poses: &FramePoses,
    cfg: &RefineConfig,
) -> (Vec<RefinedTrack>, Vec<LabelScan>) {
    let inputs = track_inputs(tracks, poses);
    let (refined, _errors) = refine_tracks(&inputs, cfg);
    let kept: Vec<RefinedTrack> = refined.into_iter().filter(|t| t.keep).collect();
    let mut out: BTreeMap<i64, Vec<LabelBox>> = poses.keys().map(|t| (*t, Vec::new())).collect();
    for t in &kept {
        let (a, b) = t.trajectory.span_us();
        for (t_us, pose) in poses.range(a..=b) {
            let Ok(state) = t.box_at(*t_us) else { continue };
            let inv = pose.inverse();
            let c = inv * Point3::from(state.centre_enu());
            let axis = inv.rotation * (state.T_enu_box.rotation * Vector3::x());
            let v = inv.rotation * state.velocity_enu_mps;
            out.entry(*t_us).or_default().push(LabelBox {
                track_id: Some(t.track_id.clone()),
                class: t.class.clone(),
                x: c.x,
                y: c.y,
                z: Some(c.z),
                // Boreas convention: the axis is (cos r, -sin r).
                yaw: (-axis.y).atan2(axis.x),
                l: t.l,
                w: t.w,
                h: Some(t.h),
                vx: Some(v.x),
                vy: Some(v.y),
                score: Some(t.score),
                t_us: None,
                doppler: None,
                source: Some("auto".into()),
                box_id: None,
                keyframe: None,
            });
        }
    }
    (
        kept,
        out.into_iter()
            .map(|(timestamp_us, boxes)| LabelScan {
                timestamp_us,
                ego: None,
                boxes,
            })
            .collect(),
    )
}

/// Stage `transfer` for one radar scan: boxes at the azimuth-crossing time
/// t* in the radar frame (`t_us` = t*).
pub fn transfer(
    refined: &[RefinedTrack],
    radar_poses: &PoseTrack,
    scan_timestamp_us: i64,
    row_times_us: &[i64],
    row_azimuths_rad: &[f64],
    cfg: &TransferConfig,
) -> Result<LabelScan> {
    let timing = ScanTiming::new(row_times_us, row_azimuths_rad)?;
    let out = transfer_scan(&timing, radar_poses, refined, cfg);
    Ok(LabelScan {
        timestamp_us: scan_timestamp_us,
        ego: None,
        boxes: out.boxes,
    })
}
