//! Trajectory refinement and radar transfer throughput on a synthetic
//! 10-minute highway drive: ego at 27 m/s, 1200 vehicle tracks of 20 s
//! (200 boxes at 10 Hz, about 40 at a time, 20–34 m/s, noisy boxes with
//! some heading flips), 2400 radar scans of 400 rows at 4 Hz.
//!
//! `cargo bench -p radlab-core --bench trajectory` (one thread).

use std::time::Instant;

use nalgebra::{Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

use radlab_core::boreas::{PoseSample, PoseTrack};
use radlab_core::trajectory::{RefineConfig, TrackBox, TrackInput, refine_tracks};
use radlab_core::transfer::{
    ScanTiming, TransferConfig, transfer_scan, transfer_scan_nearest_frame,
};

const T0_US: i64 = 1_733_239_500_000_000;
const EGO_MPS: f64 = 27.0;
const DRIVE_S: f64 = 600.0;

fn radar_poses() -> PoseTrack {
    // Radar: x forward (east), y right (south), z down.
    let c = Rotation3::from_matrix_unchecked(Matrix3::new(
        1.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, -1.0,
    ));
    let q = UnitQuaternion::from_rotation_matrix(&c);
    let samples = (0..=((DRIVE_S + 1.0) * 4.0) as i64)
        .map(|k| {
            let t = k as f64 * 0.25;
            PoseSample {
                t_us: T0_US + k * 250_000,
                T_enu_sensor: Isometry3::from_parts(Translation3::new(EGO_MPS * t, 0.0, 1.9), q),
                v_enu_mps: Vector3::new(EGO_MPS, 0.0, 0.0),
                w_sensor_radps: Vector3::zeros(),
            }
        })
        .collect();
    PoseTrack::new(samples, "synthetic radar poses").unwrap()
}

fn lidar_poses() -> PoseTrack {
    let samples = (0..=((DRIVE_S + 1.0) * 10.0) as i64)
        .map(|k| {
            let t = k as f64 * 0.1;
            PoseSample {
                t_us: T0_US + 37_000 + k * 100_000,
                T_enu_sensor: Isometry3::translation(EGO_MPS * t, 0.0, 2.1),
                v_enu_mps: Vector3::new(EGO_MPS, 0.0, 0.0),
                w_sensor_radps: Vector3::zeros(),
            }
        })
        .collect();
    PoseTrack::new(samples, "synthetic lidar poses").unwrap()
}

fn tracks(rng: &mut ChaCha8Rng) -> Vec<TrackInput> {
    let n = Normal::new(0.0, 1.0).unwrap();
    (0..1200)
        .map(|j| {
            let t_start = j as f64 * 0.5;
            let speed: f64 = rng.random_range(20.0..34.0);
            let lane = [-9.0, -5.5, -2.0, 2.0, 5.5, 9.0][j % 6];
            let dir = if lane > 0.0 { 1.0 } else { -1.0 };
            let x0 = EGO_MPS * t_start + rng.random_range(-40.0..40.0);
            let boxes = (0..200)
                .map(|k| {
                    let t = t_start + k as f64 * 0.1;
                    let mut yaw = if dir > 0.0 { 0.0 } else { std::f64::consts::PI };
                    yaw += 0.05 * n.sample(rng);
                    if rng.random::<f64>() < 0.03 {
                        yaw += std::f64::consts::PI;
                    }
                    TrackBox {
                        t_us: T0_US + (t * 1e6).round() as i64,
                        x: x0 + dir * speed * (t - t_start) + 0.2 * n.sample(rng),
                        y: lane + 0.2 * n.sample(rng),
                        z: 0.8,
                        yaw_rad: yaw,
                        l: 4.6,
                        w: 1.9,
                        h: 1.6,
                        score: 0.9,
                        velocity_enu_mps: Some([dir * speed, 0.0]),
                    }
                })
                .collect();
            TrackInput {
                track_id: format!("t{j}"),
                class: "Car".into(),
                boxes,
            }
        })
        .collect()
}

/// CPU time of this (single-threaded) process so far, s, from
/// /proc/self/schedstat (Linux; `None` elsewhere). The machine is shared,
/// so wall time overstates the cost; both are printed.
fn cpu_s() -> Option<f64> {
    let s = std::fs::read_to_string("/proc/self/schedstat").ok()?;
    Some(s.split_whitespace().next()?.parse::<f64>().ok()? * 1e-9)
}

fn main() {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let inputs = tracks(&mut rng);
    let n_boxes: usize = inputs.iter().map(|t| t.boxes.len()).sum();
    let rposes = radar_poses();
    let lposes = lidar_poses();
    let azimuths: Vec<f64> = (0..400)
        .map(|i| (i as f64 + 0.5) * std::f64::consts::TAU / 400.0)
        .collect();
    let scans: Vec<Vec<i64>> = (0..(DRIVE_S * 4.0) as i64)
        .map(|s| {
            (0..400)
                .map(|i| T0_US + 100_000 + s * 250_000 + i * 625)
                .collect()
        })
        .collect();

    let cfg = RefineConfig::default();
    let (t, c) = (Instant::now(), cpu_s());
    let (refined, errs) = refine_tracks(&inputs, &cfg);
    let refine_wall_s = t.elapsed().as_secs_f64();
    let refine_s = cpu_s().zip(c).map_or(refine_wall_s, |(b, a)| b - a);
    assert!(errs.is_empty());
    let iters: usize = refined.iter().map(|r| r.iterations).sum();
    println!(
        "refine: {} tracks, {n_boxes} boxes in {refine_s:.3} s CPU ({refine_wall_s:.3} s wall) = {:.0} boxes/s per CPU-s ({} refined tracks, {} kept, mean GN iterations {:.1})",
        inputs.len(),
        n_boxes as f64 / refine_s,
        refined.len(),
        refined.iter().filter(|r| r.keep).count(),
        iters as f64 / refined.len() as f64
    );

    let tcfg = TransferConfig::default();
    let (t, c) = (Instant::now(), cpu_s());
    let mut n_out = 0usize;
    for ts in &scans {
        let timing = ScanTiming::new(ts, &azimuths).unwrap();
        n_out += transfer_scan(&timing, &rposes, &refined, &tcfg).boxes.len();
    }
    let transfer_wall_s = t.elapsed().as_secs_f64();
    let transfer_s = cpu_s().zip(c).map_or(transfer_wall_s, |(b, a)| b - a);
    println!(
        "transfer at t*: {} scans in {transfer_s:.3} s CPU ({transfer_wall_s:.3} s wall) = {:.0} scans/s per CPU-s ({n_out} radar boxes, {:.1} per scan)",
        scans.len(),
        scans.len() as f64 / transfer_s,
        n_out as f64 / scans.len() as f64
    );
    let (t, c) = (Instant::now(), cpu_s());
    let mut n_near = 0usize;
    for ts in &scans {
        n_near +=
            transfer_scan_nearest_frame(ts[199], &lposes, &Isometry3::identity(), &refined, &tcfg)
                .boxes
                .len();
    }
    let near_wall_s = t.elapsed().as_secs_f64();
    let near_s = cpu_s().zip(c).map_or(near_wall_s, |(b, a)| b - a);
    println!(
        "nearest-frame baseline: {} scans in {near_s:.3} s CPU ({near_wall_s:.3} s wall) = {:.0} scans/s per CPU-s ({n_near} boxes)",
        scans.len(),
        scans.len() as f64 / near_s
    );
    println!(
        "refine + transfer for a {DRIVE_S:.0} s drive: {:.2} s CPU on one core, {:.2} s wall on the shared machine (aim < 10 s)",
        refine_s + transfer_s,
        refine_wall_s + transfer_wall_s
    );
}
