//! KBF throughput: frames/s with 12 views of about 20 boxes each (20
//! vehicles seen by every view with noise, 10 % misses, 3 % heading flips,
//! one false positive per view), one core.
//!
//! `cargo bench -p radlab-core --bench fusion`

use radlab_core::fusion::{BoxClass, DetBox, KbfConfig, KbfScratch, fuse_frame};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

fn frame(rng: &mut ChaCha8Rng) -> Vec<Vec<DetBox>> {
    let n = Normal::new(0.0, 1.0).unwrap();
    let objs: Vec<(f64, f64, f64)> = (0..20)
        .map(|_| {
            (
                rng.random_range(-60.0..60.0),
                rng.random_range(-60.0..60.0),
                rng.random_range(-3.1..3.1),
            )
        })
        .collect();
    (0..12)
        .map(|_| {
            let mut v = Vec::new();
            for &(x, y, yaw) in &objs {
                if rng.random::<f64>() < 0.1 {
                    continue;
                }
                let flip = if rng.random::<f64>() < 0.03 {
                    std::f64::consts::PI
                } else {
                    0.0
                };
                v.push(DetBox {
                    class: BoxClass::Car,
                    x: x + 0.15 * n.sample(rng),
                    y: y + 0.15 * n.sample(rng),
                    z: -1.0 + 0.05 * n.sample(rng),
                    l: 4.5 + 0.2 * n.sample(rng),
                    w: 1.9 + 0.08 * n.sample(rng),
                    h: 1.6 + 0.08 * n.sample(rng),
                    yaw: yaw + 0.04 * n.sample(rng) + flip,
                    score: rng.random_range(0.4..0.95),
                });
            }
            v.push(DetBox {
                class: BoxClass::Car,
                x: rng.random_range(-60.0..60.0),
                y: rng.random_range(-60.0..60.0),
                z: -1.0,
                l: 4.0,
                w: 1.8,
                h: 1.5,
                yaw: rng.random_range(-3.1..3.1),
                score: rng.random_range(0.1..0.45),
            });
            v
        })
        .collect()
}

fn main() {
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let frames: Vec<Vec<Vec<DetBox>>> = (0..200).map(|_| frame(&mut rng)).collect();
    let boxes: usize = frames
        .iter()
        .map(|f| f.iter().map(Vec::len).sum::<usize>())
        .sum();
    let cfg = KbfConfig::default();
    let mut scratch = KbfScratch::default();
    let mut fused = 0usize;
    // Warm-up.
    for f in &frames {
        let v: Vec<&[DetBox]> = f.iter().map(|x| x.as_slice()).collect();
        fused += fuse_frame(&v, &cfg, &mut scratch).len();
    }
    let reps = 50;
    let c0 = cpu_time_s();
    let t = std::time::Instant::now();
    for _ in 0..reps {
        for f in &frames {
            let v: Vec<&[DetBox]> = f.iter().map(|x| x.as_slice()).collect();
            fused += std::hint::black_box(fuse_frame(&v, &cfg, &mut scratch)).len();
        }
    }
    let s = t.elapsed().as_secs_f64();
    let n = (reps * frames.len()) as f64;
    println!(
        "fusion: {:.0} frames/s ({:.1} us/frame), 12 views, {:.1} boxes/view/frame, {:.1} fused boxes/frame",
        n / s,
        1e6 * s / n,
        boxes as f64 / (frames.len() * 12) as f64,
        fused as f64 / (n + frames.len() as f64)
    );
    if let (Some(a), Some(b)) = (c0, cpu_time_s()) {
        println!(
            "fusion: {:.0} frames/s per CPU-second ({:.2} CPU-s for {n} frames; wall {s:.2} s)",
            n / (b - a),
            b - a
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
