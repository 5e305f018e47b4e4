//! Simulator benchmark: wall-clock seconds to simulate a highway drive and
//! the sizes of the files it writes (one core, release build).
//!
//! `cargo bench -p radlab-core --bench sim` (60 s of highway, full lidar);
//! `RADLAB_SIM_BENCH_SECONDS=10` for a shorter run, `RADLAB_SIM_BENCH_TINY=1`
//! for tiny lidar files.

use std::collections::BTreeMap;
use std::time::Instant;

use radlab_core::sim::{Scenario, SimConfig, SimSink, simulate};

/// Keeps only sizes per top-level folder (no bytes held).
#[derive(Default)]
struct SizeSink {
    by_kind: BTreeMap<String, (usize, u64)>,
}

impl SimSink for SizeSink {
    fn write_file(&mut self, relative_path: &str, bytes: &[u8]) -> radlab_core::Result<()> {
        let kind = match relative_path.split('/').next() {
            Some("detections") => "detections".to_string(),
            Some("applanix") | Some("calib") | Some("groundtruth") => relative_path.to_string(),
            Some(k) => k.to_string(),
            None => String::new(),
        };
        let e = self.by_kind.entry(kind).or_default();
        e.0 += 1;
        e.1 += bytes.len() as u64;
        std::hint::black_box(bytes);
        Ok(())
    }
}

fn main() {
    // `cargo bench` passes `--bench`; `cargo test --benches` passes nothing
    // useful either; run a short drive unless asked for more.
    let seconds: f64 = std::env::var("RADLAB_SIM_BENCH_SECONDS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(60.0);
    let tiny = std::env::var("RADLAB_SIM_BENCH_TINY")
        .map(|v| v == "1")
        .unwrap_or(false);
    let cfg = SimConfig {
        scenario: Scenario::Highway,
        seconds,
        seed: 1,
        tiny_lidar: tiny,
        ..SimConfig::default()
    };
    let mut sink = SizeSink::default();
    let t = Instant::now();
    let summary = simulate(&cfg, &mut sink).expect("simulation");
    let wall = t.elapsed().as_secs_f64();
    println!(
        "simulated {seconds} s of highway (tiny_lidar = {tiny}) in {wall:.2} s wall clock ({:.2}x real time)",
        seconds / wall
    );
    if let Some(cpu) = process_cpu_seconds() {
        println!(
            "process CPU time {cpu:.2} s (user + system; the simulator is single-threaded, so this is the one-core cost even on a loaded machine)"
        );
    }
    println!(
        "radar scans {}, lidar frames {}, lidar points {}, vehicles {}, radar boxes {}, lidar labels {}, detections {}",
        summary.radar_scans,
        summary.lidar_frames,
        summary.lidar_points,
        summary.vehicles,
        summary.radar_boxes,
        summary.lidar_labels,
        summary.detections
    );
    println!(
        "{:<46} {:>7} {:>14} {:>12}",
        "files", "count", "bytes", "bytes/file"
    );
    for (k, (n, b)) in &sink.by_kind {
        println!("{k:<46} {n:>7} {b:>14} {:>12}", b / *n as u64);
    }
    println!(
        "total {} files, {} bytes ({:.1} MB)",
        summary.files,
        summary.bytes_written,
        summary.bytes_written as f64 / 1e6
    );
}

/// User + system CPU seconds of this process (Linux `/proc/self/stat`).
fn process_cpu_seconds() -> Option<f64> {
    let stat = std::fs::read_to_string("/proc/self/stat").ok()?;
    // Fields after the parenthesised command name; utime and stime are fields 14 and 15.
    let rest = &stat[stat.rfind(')')? + 2..];
    let f: Vec<&str> = rest.split_whitespace().collect();
    let ticks: f64 = f.get(11)?.parse::<f64>().ok()? + f.get(12)?.parse::<f64>().ok()?;
    Some(ticks / 100.0)
}
