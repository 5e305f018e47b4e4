//! Tracker throughput over a 6,000-frame (10 min at 10 Hz) synthetic drive:
//! about 20 vehicles in view (constant-velocity and turning, births and
//! deaths), noisy boxes with 10 % misses, 3 % heading flips and one low-score
//! false positive per frame; offline mode (online pass + gap interpolation +
//! track scores).
//!
//! `cargo bench -p radlab-core --bench tracking`

use radlab_core::fusion::BoxClass;
use radlab_core::tracking::{TrackerConfig, WorldBox, track_offline};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

fn main() {
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    let n = Normal::new(0.0, 1.0).unwrap();
    let frames_n = 6000usize;
    // Vehicles: (birth frame, life frames, x0, y0, speed, heading, yaw rate).
    let mut vehicles = Vec::new();
    for k in 0..400 {
        let birth = (k * frames_n / 400).saturating_sub(rng.random_range(0..200));
        vehicles.push((
            birth,
            rng.random_range(100..400usize),
            rng.random_range(-50.0..50.0f64),
            rng.random_range(-50.0..50.0f64),
            rng.random_range(0.0..25.0f64),
            rng.random_range(-3.1..3.1f64),
            rng.random_range(-0.1..0.1f64),
        ));
    }
    let mut frames: Vec<(i64, Vec<WorldBox>)> = Vec::with_capacity(frames_n);
    for f in 0..frames_n {
        let t_us = 1_700_000_000_000_000 + f as i64 * 100_000;
        let mut boxes = Vec::new();
        for &(b, life, x0, y0, v, h0, w) in &vehicles {
            if f < b || f >= b + life || rng.random::<f64>() < 0.1 {
                continue;
            }
            let t = (f - b) as f64 * 0.1;
            let h = h0 + w * t;
            let (x, y) = if w.abs() > 1e-9 {
                (
                    x0 + v / w * (h.sin() - h0.sin()),
                    y0 - v / w * (h.cos() - h0.cos()),
                )
            } else {
                (x0 + v * t * h0.cos(), y0 + v * t * h0.sin())
            };
            let flip = if rng.random::<f64>() < 0.03 {
                std::f64::consts::PI
            } else {
                0.0
            };
            boxes.push(WorldBox {
                class: BoxClass::Car,
                x: x + 0.15 * n.sample(&mut rng),
                y: y + 0.15 * n.sample(&mut rng),
                z: 0.8,
                l: 4.5 + 0.1 * n.sample(&mut rng),
                w: 1.9,
                h: 1.6,
                yaw: h + 0.03 * n.sample(&mut rng) + flip,
                score: rng.random_range(0.5..0.95),
                init_velocity: None,
            });
        }
        boxes.push(WorldBox {
            class: BoxClass::Car,
            x: rng.random_range(-80.0..80.0),
            y: rng.random_range(-80.0..80.0),
            z: 0.8,
            l: 4.0,
            w: 1.8,
            h: 1.5,
            yaw: 0.0,
            score: 0.2,
            init_velocity: None,
        });
        frames.push((t_us, boxes));
    }
    let per_frame = frames.iter().map(|f| f.1.len()).sum::<usize>() as f64 / frames_n as f64;
    let cfg = TrackerConfig::default();
    let tracks = track_offline(&frames, &cfg).unwrap(); // warm-up
    let reps = 10;
    let c0 = cpu_time_s();
    let t = std::time::Instant::now();
    let mut out = 0;
    for _ in 0..reps {
        out += std::hint::black_box(track_offline(&frames, &cfg).unwrap()).len();
    }
    let s = t.elapsed().as_secs_f64() / reps as f64;
    println!(
        "tracking: {:.0} frames/s ({:.1} us/frame) over {frames_n} frames, {per_frame:.1} boxes/frame, {} tracks ({} per run)",
        frames_n as f64 / s,
        1e6 * s / frames_n as f64,
        tracks.len(),
        out / reps
    );
    if let (Some(a), Some(b)) = (c0, cpu_time_s()) {
        let cpu = (b - a) / reps as f64;
        println!(
            "tracking: {:.0} frames/s per CPU-second ({:.3} CPU-s per 6000-frame run; wall {s:.3} s)",
            frames_n as f64 / cpu,
            cpu
        );
    }
}

/// CPU time of this process (user + system), s, from /proc/self/stat
/// (10 ms ticks; Linux only). The machine is shared, so wall time alone
/// understates single-core throughput.
fn cpu_time_s() -> Option<f64> {
    let s = std::fs::read_to_string("/proc/self/stat").ok()?;
    let rest = &s[s.rfind(')')? + 2..];
    let f: Vec<&str> = rest.split_whitespace().collect();
    let ticks: f64 = f.get(11)?.parse::<f64>().ok()? + f.get(12)?.parse::<f64>().ok()?;
    Some(ticks / 100.0)
}
