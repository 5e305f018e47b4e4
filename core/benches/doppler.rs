//! Throughput of the Doppler stages (plain `main`, std::time::Instant).
//!
//! `cargo bench -p radlab-core --bench doppler`. Per scan on the real RAS6
//! frame (shared/data/real) and on a simulated highway scan: PNG decode vs
//! ego velocity, undistortion (Doppler only, Doppler + motion); per-vehicle
//! estimates per second on simulated truth boxes.

use std::hint::black_box;
use std::path::PathBuf;
use std::time::{Duration, Instant};

use radlab_core::boreas::radar::{RadarDecodeOptions, RadarScan, decode_radar_png};
use radlab_core::doppler::{
    BETA_DEFAULT_S, BETA_SRD_S, EgoParams, EgoVelocityEstimator, UndistortOptions,
    VehicleDopplerEstimator, VehicleParams, undistort,
};
use radlab_core::labels::LabelDocument;
use radlab_core::sim::{MemorySink, Scenario, SimConfig, simulate};

fn shared_dir() -> PathBuf {
    if let Ok(dir) = std::env::var("RADLAB_SHARED_DIR") {
        return PathBuf::from(dir);
    }
    let beside = PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../../shared"));
    if beside.is_dir() {
        return beside;
    }
    PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../../../shared"))
}

/// Best-of-batches mean time per call over at least `min_time`.
fn time_it(min_time: Duration, mut f: impl FnMut()) -> Duration {
    f();
    let mut best = Duration::MAX;
    let start = Instant::now();
    while start.elapsed() < min_time {
        let t = Instant::now();
        let n = 3;
        for _ in 0..n {
            f();
        }
        best = best.min(t.elapsed() / n);
    }
    best
}

fn ms(d: Duration) -> f64 {
    d.as_secs_f64() * 1e3
}

fn per_scan(label: &str, bytes: &[u8], beta_s: f64, average: bool) -> RadarScan {
    let budget = Duration::from_secs(2);
    let opts = RadarDecodeOptions::default();
    let scan = decode_radar_png(bytes, label, &opts).unwrap();
    let decode = time_it(budget, || {
        black_box(decode_radar_png(black_box(bytes), label, &opts).unwrap());
    });
    let mut p = EgoParams::published(beta_s);
    p.average_adjacent_pairs = average;
    let mut est = EgoVelocityEstimator::new(p, scan.num_bins, scan.resolution_m).unwrap();
    let mut v = (0.0, 0.0);
    let ego = time_it(budget, || {
        let e = est.estimate(black_box(&scan), None).unwrap();
        v = (e.vx_mps, e.vy_mps);
    });
    let dop = time_it(budget, || {
        black_box(undistort(&scan, v.0, v.1, &UndistortOptions::doppler_only(beta_s)).unwrap());
    });
    let full = time_it(budget, || {
        black_box(undistort(&scan, v.0, v.1, &UndistortOptions::full(beta_s)).unwrap());
    });
    println!(
        "{label}: PNG decode {:.2} ms | ego velocity {:.2} ms (v = ({:.2}, {:.2}) m/s) | undistort doppler {:.2} ms, doppler+motion {:.2} ms | ego + full undistort {:.2} ms = {:.2}x decode",
        ms(decode),
        ms(ego),
        v.0,
        v.1,
        ms(dop),
        ms(full),
        ms(ego + full),
        (ego + full).as_secs_f64() / decode.as_secs_f64()
    );
    scan
}

fn main() {
    let path = shared_dir().join("data/real/ras6_polar_stationary.png");
    let bytes = std::fs::read(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    per_scan("real ras6_polar_stationary", &bytes, BETA_SRD_S, false);

    let cfg = SimConfig {
        scenario: Scenario::Highway,
        seconds: 2.0,
        seed: 3,
        tiny_lidar: true,
        ..SimConfig::default()
    };
    let mut sink = MemorySink::default();
    simulate(&cfg, &mut sink).unwrap();
    let (name, png) = sink
        .files
        .iter()
        .filter(|(k, _)| k.starts_with("radar/"))
        .nth(2)
        .unwrap();
    let scan = per_scan("sim highway (published)", png, BETA_DEFAULT_S, false);
    per_scan("sim highway (averaged pairs)", png, BETA_DEFAULT_S, true);

    // Per-vehicle estimates on that scan's truth boxes (truth ego).
    let doc = LabelDocument::from_json_slice(
        &sink.files["groundtruth/radar_boxes.json"],
        "radar_boxes.json",
    )
    .unwrap();
    let ts: i64 = name
        .trim_start_matches("radar/")
        .trim_end_matches(".png")
        .parse()
        .unwrap();
    let truth = doc.scans.iter().find(|s| s.timestamp_us == ts).unwrap();
    let g = truth.ego.unwrap();
    let corr = undistort(
        &scan,
        g.vx,
        g.vy,
        &UndistortOptions::doppler_only(BETA_DEFAULT_S),
    )
    .unwrap();
    let mut veh = VehicleDopplerEstimator::new(
        VehicleParams::paper(BETA_DEFAULT_S),
        scan.num_bins,
        scan.resolution_m,
    )
    .unwrap();
    let budget = Duration::from_secs(2);
    let prep = time_it(budget, || veh.prepare(black_box(&corr)).unwrap());
    veh.prepare(&corr).unwrap();
    let n = truth.boxes.len();
    let boxes = time_it(budget, || {
        for b in &truth.boxes {
            black_box(veh.estimate_box(&corr, b).unwrap());
        }
    });
    println!(
        "per-vehicle: {n} boxes; prepare (filter the corrected scan) {:.2} ms/scan; estimate {:.1} us/box = {:.0} boxes/s; with the scan's prepare amortised over its {n} boxes: {:.0} boxes/s",
        ms(prep),
        boxes.as_secs_f64() * 1e6 / n as f64,
        n as f64 / boxes.as_secs_f64(),
        n as f64 / (boxes + prep).as_secs_f64()
    );
}
