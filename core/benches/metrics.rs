//! Metrics benchmark (plain main, `harness = false`):
//!
//! 1. rotated BEV IoU pairs per second (overlapping and mixed pairs);
//! 2. the whole metrics object for a synthetic sequence of 10,000 frames x
//!    ~30 reference boxes (seeded ChaCha), per metric family and in total.
//!
//! It also writes the sequence, its sparse IoU matrices and radlab's
//! results to `/tmp/radlab_metrics_bench.json` (override with
//! `RADLAB_BENCH_DUMP`; set it to `-` to skip) for
//! `core/benches/trackeval_compare.py`.
//!
//! Run: `cargo bench -p radlab-core --bench metrics`.

use std::hint::black_box;
use std::io::Write;
use std::time::Instant;

use radlab_core::geometry::{BevBox, bev_iou};
use radlab_core::metrics::{EvalBox, EvalFrame, EvalKind, evaluate, evaluate_detailed};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

const FRAMES: usize = 10_000;
const OBJECTS: usize = 30;
const DT: f64 = 0.25;

struct Object {
    gt_id: u64,
    pred_id: u64,
    x: f64,
    y: f64,
    yaw: f64,
    speed: f64,
    l: f64,
    w: f64,
    life: u32,
}

/// A drive-like synthetic sequence: 30 vehicles at a time with finite
/// lives and speeds 2..35 m/s, detections with noise, misses (10 %),
/// tracker id switches (1 % per frame), clutter (~2 per frame) and
/// velocities on both sides.
fn synthetic(seed: u64) -> Vec<EvalFrame> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let pos_noise = Normal::new(0.0, 0.25).unwrap();
    let yaw_noise = Normal::new(0.0, 0.04).unwrap();
    let vel_noise = Normal::new(0.0, 0.6).unwrap();
    let mut next_gt = 0u64;
    let mut next_pred = 1_000_000u64;
    // Traffic regimes of 2,000 frames each, slow to fast, so every speed
    // bin gets frames.
    let spawn = |rng: &mut ChaCha8Rng, t: usize, next_gt: &mut u64, next_pred: &mut u64| {
        *next_gt += 1;
        *next_pred += 1;
        let regime = [2.5, 7.5, 14.0, 21.5, 29.0][(t / 2000) % 5];
        let speed = regime * rng.random_range(0.8..1.2);
        Object {
            gt_id: *next_gt,
            pred_id: *next_pred,
            x: rng.random_range(-100.0..100.0),
            y: rng.random_range(-100.0..100.0),
            yaw: rng.random_range(-std::f64::consts::PI..std::f64::consts::PI),
            speed: f64::max(speed, 0.0),
            l: rng.random_range(3.8..5.2),
            w: rng.random_range(1.7..2.1),
            life: rng.random_range(20..400),
        }
    };
    let mut objects: Vec<Object> = (0..OBJECTS)
        .map(|_| spawn(&mut rng, 0, &mut next_gt, &mut next_pred))
        .collect();
    let mut frames = Vec::with_capacity(FRAMES);
    for t in 0..FRAMES {
        let mut reference = Vec::with_capacity(OBJECTS);
        let mut predictions = Vec::with_capacity(OBJECTS + 4);
        for o in &mut objects {
            let (s, c) = o.yaw.sin_cos();
            let (vx, vy) = (o.speed * c, o.speed * s);
            let gt = EvalBox::new(
                Some(o.gt_id),
                BevBox {
                    x: o.x,
                    y: o.y,
                    l: o.l,
                    w: o.w,
                    yaw: o.yaw,
                },
                1.0,
            )
            .with_velocity(vx, vy);
            reference.push(gt);
            if rng.random::<f64>() < 0.01 {
                next_pred += 1;
                o.pred_id = next_pred;
            }
            if rng.random::<f64>() < 0.9 {
                let p = EvalBox::new(
                    Some(o.pred_id),
                    BevBox {
                        x: o.x + pos_noise.sample(&mut rng),
                        y: o.y + pos_noise.sample(&mut rng),
                        l: o.l * rng.random_range(0.9..1.1),
                        w: o.w * rng.random_range(0.9..1.1),
                        yaw: o.yaw + yaw_noise.sample(&mut rng),
                    },
                    rng.random_range(0.2..1.0),
                )
                .with_velocity(
                    vx + vel_noise.sample(&mut rng),
                    vy + vel_noise.sample(&mut rng),
                );
                predictions.push(p);
            }
            // Move on.
            o.x += vx * DT;
            o.y += vy * DT;
            o.life = o.life.saturating_sub(1);
        }
        // Clutter near random objects (overlaps) and anywhere.
        for _ in 0..rng.random_range(0..5) {
            next_pred += 1;
            let (x, y) = if rng.random::<bool>() {
                let o = &objects[rng.random_range(0..objects.len())];
                (
                    o.x + rng.random_range(-3.0..3.0),
                    o.y + rng.random_range(-3.0..3.0),
                )
            } else {
                (
                    rng.random_range(-100.0..100.0),
                    rng.random_range(-100.0..100.0),
                )
            };
            predictions.push(EvalBox::new(
                Some(next_pred),
                BevBox {
                    x,
                    y,
                    l: 4.5,
                    w: 1.9,
                    yaw: rng.random_range(-3.0..3.0),
                },
                rng.random_range(0.0..0.6),
            ));
        }
        for o in &mut objects {
            if o.life == 0 || o.x.abs() > 150.0 || o.y.abs() > 150.0 {
                *o = spawn(&mut rng, t + 1, &mut next_gt, &mut next_pred);
            }
        }
        frames.push(EvalFrame {
            time_s: Some(t as f64 * DT),
            reference,
            predictions,
        });
    }
    frames
}

fn time<T>(label: &str, reps: usize, mut f: impl FnMut() -> T) -> f64 {
    // One warm-up run.
    black_box(f());
    let start = Instant::now();
    for _ in 0..reps {
        black_box(f());
    }
    let secs = start.elapsed().as_secs_f64() / reps as f64;
    println!("{label:<44} {:>10.3} ms", secs * 1e3);
    secs
}

fn bench_iou() {
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let mut boxes = |spread: f64, n: usize| -> Vec<(BevBox, BevBox)> {
        (0..n)
            .map(|_| {
                let a = BevBox {
                    x: rng.random_range(-50.0..50.0),
                    y: rng.random_range(-50.0..50.0),
                    l: rng.random_range(3.5..5.5),
                    w: rng.random_range(1.6..2.2),
                    yaw: rng.random_range(-3.2..3.2),
                };
                let b = BevBox {
                    x: a.x + rng.random_range(-spread..spread),
                    y: a.y + rng.random_range(-spread..spread),
                    l: rng.random_range(3.5..5.5),
                    w: rng.random_range(1.6..2.2),
                    yaw: rng.random_range(-3.2..3.2),
                };
                (a, b)
            })
            .collect()
    };
    let n = 1_000_000;
    for (label, spread) in [
        ("overlapping pairs (offset < 1.5 m)", 1.5),
        ("near pairs (offset < 6 m, ~half overlap)", 6.0),
        ("far pairs (offset < 100 m, early-out)", 100.0),
    ] {
        let pairs = boxes(spread, n);
        let overlapping = pairs.iter().filter(|(a, b)| bev_iou(a, b) > 0.0).count();
        let start = Instant::now();
        let mut acc = 0.0;
        for _ in 0..3 {
            for (a, b) in &pairs {
                acc += bev_iou(black_box(a), black_box(b));
            }
        }
        black_box(acc);
        let secs = start.elapsed().as_secs_f64() / 3.0;
        println!(
            "IoU {label:<42} {:>7.1} M pairs/s ({:.0} ns/pair, {:.0} % overlap)",
            n as f64 / secs / 1e6,
            secs / n as f64 * 1e9,
            100.0 * overlapping as f64 / n as f64
        );
    }
}

fn dump(
    path: &str,
    frames: &[EvalFrame],
    report_json: &serde_json::Value,
    t_total: f64,
    t_tracking: f64,
) {
    let mut out = std::io::BufWriter::new(std::fs::File::create(path).expect("create dump"));
    let bx = |b: &EvalBox, pred: bool| {
        let mut v = serde_json::json!({
            "id": b.id, "x": b.bbox.x, "y": b.bbox.y, "l": b.bbox.l, "w": b.bbox.w, "yaw": b.bbox.yaw,
            "vx": b.vx, "vy": b.vy,
        });
        if pred {
            v["score"] = serde_json::json!(b.score);
        }
        v
    };
    write!(out, "{{\"radlab\": {report_json}, \"radlab_seconds\": {{\"both\": {t_total}, \"tracking\": {t_tracking}}}, \"frames\": [").unwrap();
    for (i, f) in frames.iter().enumerate() {
        let mut iou = Vec::new();
        for (r, g) in f.reference.iter().enumerate() {
            for (c, p) in f.predictions.iter().enumerate() {
                let v = bev_iou(&g.bbox, &p.bbox);
                if v > 0.0 {
                    iou.push(serde_json::json!([r, c, v]));
                }
            }
        }
        let frame = serde_json::json!({
            "t": f.time_s,
            "gt": f.reference.iter().map(|b| bx(b, false)).collect::<Vec<_>>(),
            "pred": f.predictions.iter().map(|b| bx(b, true)).collect::<Vec<_>>(),
            "iou": iou,
        });
        if i > 0 {
            write!(out, ",").unwrap();
        }
        write!(out, "{frame}").unwrap();
    }
    writeln!(out, "]}}").unwrap();
}

fn main() {
    println!("== radlab-core metrics benchmark ==");
    bench_iou();

    let t0 = Instant::now();
    let frames = synthetic(42);
    let n_ref: usize = frames.iter().map(|f| f.reference.len()).sum();
    let n_pred: usize = frames.iter().map(|f| f.predictions.len()).sum();
    println!(
        "synthetic sequence: {} frames, {n_ref} reference boxes, {n_pred} predictions (built in {:.0} ms)",
        frames.len(),
        t0.elapsed().as_secs_f64() * 1e3
    );

    let reps = 3;
    let _t_det = time("evaluate(Detection)   [IoU + AP x3]", reps, || {
        evaluate(&frames, EvalKind::Detection)
    });
    let _t_trk = time(
        "evaluate(Tracking)    [IoU + HOTA/CLEAR/ID/MAE_V]",
        reps,
        || evaluate(&frames, EvalKind::Tracking),
    );
    let t_both = time("evaluate(Both)        [whole metrics object]", reps, || {
        evaluate(&frames, EvalKind::Both)
    });

    let ev = evaluate_detailed(&frames, EvalKind::Both);
    let report = ev.report();
    let report_json = serde_json::to_value(&report).unwrap();
    println!("metrics object: {report_json}");
    if let Some(t) = &ev.tracking {
        println!(
            "detail: HOTA {:.6} DetA {:.6} AssA {:.6} MOTA {:.6} IDF1 {:.6} IDSW {} Frag {} IDTP {} ids gt/pred {}/{}",
            t.hota.HOTA,
            t.hota.DetA,
            t.hota.AssA,
            t.clear.MOTA,
            t.identity.IDF1,
            t.clear.IDSW,
            t.clear.Frag,
            t.identity.IDTP,
            ev.counts.num_gt_ids,
            ev.counts.num_pred_ids
        );
    }
    println!(
        "whole metrics object, 10,000 frames: {:.3} s (target < 2 s) -> {}",
        t_both,
        if t_both < 2.0 { "OK" } else { "TOO SLOW" }
    );

    // TrackEval keeps dense (gt ids x tracker ids) arrays per alpha and a
    // dense (G + K)^2 identity matrix: the full sequence (thousands of ids)
    // needs tens of GB there, so the comparison uses a prefix.
    let path = std::env::var("RADLAB_BENCH_DUMP")
        .unwrap_or_else(|_| "/tmp/radlab_metrics_bench.json".into());
    if path != "-" {
        let n: usize = std::env::var("RADLAB_BENCH_DUMP_FRAMES")
            .ok()
            .and_then(|v| v.parse().ok())
            .unwrap_or(1000);
        let prefix = &frames[..n.min(frames.len())];
        let t_p_trk = time(
            &format!("evaluate(Tracking) on the {}-frame prefix", prefix.len()),
            reps,
            || evaluate(prefix, EvalKind::Tracking),
        );
        let t_p_both = time(
            &format!("evaluate(Both) on the {}-frame prefix", prefix.len()),
            reps,
            || evaluate(prefix, EvalKind::Both),
        );
        let ev = evaluate_detailed(prefix, EvalKind::Both);
        let t_res = ev.tracking.as_ref().expect("tracking evaluated");
        let summary = serde_json::json!({
            "report": ev.report(),
            "counts": ev.counts,
            "HOTA": t_res.hota,
            "CLEAR": t_res.clear,
            "Identity": t_res.identity,
        });
        let t = Instant::now();
        dump(&path, prefix, &summary, t_p_both, t_p_trk);
        println!(
            "wrote {path} ({} frames, {:.1} s) for core/benches/trackeval_compare.py",
            prefix.len(),
            t.elapsed().as_secs_f64()
        );
    }
}
