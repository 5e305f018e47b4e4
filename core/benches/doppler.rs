//! Throughput of the Doppler stages (plain `main`, std::time::Instant).
//!
//! `cargo bench -p radlab-core --bench doppler`. Per scan on the real RAS6
//! frame (tests/data/real) and on a simulated highway scan: PNG decode vs
//! ego velocity, undistortion (Doppler only, Doppler + motion); per-vehicle
//! estimates per second on simulated truth boxes.

use std::hint::black_box;
use std::time::{Duration, Instant};

use radlab_core::boreas::radar::{RadarDecodeOptions, RadarScan, decode_radar_png};
use radlab_core::doppler::ego::solve_ego;
use radlab_core::doppler::undistort::undistort_reference;
use radlab_core::doppler::{
    BETA_DEFAULT_S, BETA_SRD_S, EgoParams, EgoVelocityEstimator, FilteredScan, RowCorrelator,
    UndistortOptions, Undistorter, VehicleDopplerEstimator, VehicleParams, undistort,
};
use radlab_core::labels::LabelDocument;
use radlab_core::sim::{MemorySink, Scenario, SimConfig, simulate};

#[path = "../../tests/support/paths.rs"]
mod paths;

/// Best wall time of a single call over at least `min_time` (and 5
/// calls): the machine is shared, and the minimum is the figure least
/// inflated by other processes holding the core.
fn time_it(min_time: Duration, mut f: impl FnMut()) -> Duration {
    f();
    let mut best = Duration::MAX;
    let start = Instant::now();
    let mut calls = 0;
    while start.elapsed() < min_time || calls < 5 {
        let t = Instant::now();
        f();
        best = best.min(t.elapsed());
        calls += 1;
    }
    best
}

fn ms(d: Duration) -> String {
    format!("{:.2} ms", d.as_secs_f64() * 1e3)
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
    let mut und = Undistorter::default();
    let mut out = undistort(&scan, v.0, v.1, &UndistortOptions::full(beta_s)).unwrap();
    let dop = time_it(budget, || {
        und.undistort_into(
            black_box(&scan),
            v.0,
            v.1,
            &UndistortOptions::doppler_only(beta_s),
            &mut out,
        )
        .unwrap();
    });
    let full = time_it(budget, || {
        und.undistort_into(
            black_box(&scan),
            v.0,
            v.1,
            &UndistortOptions::full(beta_s),
            &mut out,
        )
        .unwrap();
    });
    let full_ref = time_it(budget, || {
        black_box(undistort_reference(&scan, v.0, v.1, &UndistortOptions::full(beta_s)).unwrap());
    });
    // Breakdown of the ego estimate: filter, correlation, solve.
    let mut corr = RowCorrelator::new(p.preprocess, scan.num_bins, scan.resolution_m).unwrap();
    let mut filtered = FilteredScan::default();
    let filter = time_it(budget, || {
        corr.filter_scan(black_box(&scan), &mut filtered).unwrap();
    });
    let nnz = filtered.rows.iter().filter(|&&x| x != 0.0).count();
    let filter_ref = time_it(budget, || {
        corr.filter_scan_reference(black_box(&scan), &mut filtered)
            .unwrap();
    });
    let mut lags = Vec::new();
    let correlate = time_it(budget, || {
        corr.correlate_adjacent(black_box(&filtered), &mut lags);
    });
    let correlate_ref = time_it(budget, || {
        corr.correlate_adjacent_reference(black_box(&filtered), &mut lags);
    });
    est.estimate(&scan, None).unwrap();
    let meas = est.measurements().to_vec();
    let solve = time_it(budget, || {
        black_box(solve_ego(&p, black_box(&meas), None));
    });
    println!(
        "{label}: ego breakdown: filter {} (reference {}; {:.1}% of window bins non-zero) | correlate {} (reference {}; {} pairs) | solve {} ({} measurements)",
        ms(filter),
        ms(filter_ref),
        100.0 * nnz as f64 / filtered.rows.len().max(1) as f64,
        ms(correlate),
        ms(correlate_ref),
        lags.len(),
        ms(solve),
        meas.len()
    );
    println!(
        "{label}: PNG decode {} | ego velocity {} (v = ({:.2}, {:.2}) m/s) | undistort doppler {}, doppler+motion {} (reference {}) | ego + full undistort {} = {:.2}x decode",
        ms(decode),
        ms(ego),
        v.0,
        v.1,
        ms(dop),
        ms(full),
        ms(full_ref),
        ms(ego + full),
        (ego + full).as_secs_f64() / decode.as_secs_f64()
    );
    scan
}

fn main() {
    let path = paths::fixtures().join("data/real/ras6_polar_stationary.png");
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
        "per-vehicle: {n} boxes; prepare (filter the corrected scan) {}/scan; estimate {:.1} us/box = {:.0} boxes/s; with the scan's prepare amortised over its {n} boxes: {:.0} boxes/s",
        ms(prep),
        boxes.as_secs_f64() * 1e6 / n as f64,
        n as f64 / boxes.as_secs_f64(),
        n as f64 / (boxes + prep).as_secs_f64()
    );
    // The doppler stage per scan, as it was (decode, ego, Doppler-only
    // undistortion of the whole scan, filter of every row, boxes) and as it
    // is (decode, ego, then only the boxes' sector rows corrected and
    // filtered from the raw scan: `prepare_raw`).
    let opts = RadarDecodeOptions::default();
    let decode = time_it(budget, || {
        black_box(decode_radar_png(black_box(png), name, &opts).unwrap());
    });
    let mut p = EgoParams::published(BETA_DEFAULT_S);
    p.average_adjacent_pairs = true;
    let mut ego = EgoVelocityEstimator::new(p, scan.num_bins, scan.resolution_m).unwrap();
    let ego_t = time_it(budget, || {
        black_box(ego.estimate(black_box(&scan), None).unwrap());
    });
    let mut und = Undistorter::default();
    let mut corr2 = corr.clone();
    // The whole-scan path: undistort, filter every row, then the boxes.
    let mut whole_scan = |est: &mut VehicleDopplerEstimator| {
        time_it(budget, || {
            und.undistort_into(
                &scan,
                g.vx,
                g.vy,
                &UndistortOptions::doppler_only(BETA_DEFAULT_S),
                &mut corr2,
            )
            .unwrap();
            est.prepare(&corr2).unwrap();
            for b in &truth.boxes {
                black_box(est.estimate_box(&corr2, b).unwrap());
            }
        })
    };
    let recentred = || {
        VehicleDopplerEstimator::new(
            VehicleParams::recentred(BETA_DEFAULT_S),
            scan.num_bins,
            scan.resolution_m,
        )
        .unwrap()
    };
    let whole = whole_scan(&mut veh);
    let whole_rc = whole_scan(&mut recentred());
    let mut fast = recentred();
    let lazy = time_it(budget, || {
        fast.prepare_raw(&scan, g.vx, g.vy).unwrap();
        for b in &truth.boxes {
            black_box(fast.estimate_box(&scan, b).unwrap());
        }
    });
    println!(
        "per-vehicle per scan ({n} boxes): paper method whole-scan {} | recentred whole-scan {} vs raw-scan sector rows {}",
        ms(whole),
        ms(whole_rc),
        ms(lazy)
    );
    let before = 2 * decode + ego_t + whole_rc;
    let after = decode + ego_t + lazy;
    println!(
        "doppler stage per scan (recentred): two passes (decode, ego | decode, undistort, filter, boxes) {} = {:.2}x decode; one pass (decode, ego, sector rows) {} = {:.2}x decode (decode {})",
        ms(before),
        before.as_secs_f64() / decode.as_secs_f64(),
        ms(after),
        after.as_secs_f64() / decode.as_secs_f64(),
        ms(decode)
    );
}
