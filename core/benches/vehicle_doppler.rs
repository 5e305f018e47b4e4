//! Per-vehicle Doppler velocity, the paper's sector against radlab's
//! re-centred sector (issue 18), on simulated drives: share estimated,
//! share within 2 m/s of the true longitudinal speed, median signed error,
//! by scenario, speed bin and aspect; then estimates per second, of the
//! whole-scan reference path and of the raw-scan fast path (asserted equal).
//!
//! `cargo bench -p radlab-core --bench vehicle_doppler` (release) or, for the
//! accuracy tables only, `cargo bench --profile dev ...`. Environment:
//! `VEHICLE_SECONDS` (drive length, default 20), `VEHICLE_SEEDS` (comma
//! list, default `201,202,203`: seeds never used while developing the
//! method; `core/tests/doppler.rs` uses 3, 4, 5 and the aims test 11, 12,
//! 13). Scans are corrected with the estimated ego velocity (averaged
//! pairs, chained prior), as the doppler job does; the boxes are the truth
//! boxes at t*.

use std::time::Instant;

use radlab_core::boreas::radar::{self, RadarDecodeOptions};
use radlab_core::doppler::{
    self, BETA_DEFAULT_S, EgoParams, EgoVelocityEstimator, SectorMethod, UndistortOptions,
    VehicleDopplerEstimator, VehicleParams, ego::solve_ego,
};
use radlab_core::labels::LabelDocument;
use radlab_core::sim::{MemorySink, Scenario, SimConfig, simulate};

#[derive(Default, Clone)]
struct Acc {
    boxes: usize,
    est: usize,
    within: usize,
    signed: Vec<f64>,
}

impl Acc {
    fn add(&mut self, v: Option<f64>, v_true: f64) {
        self.boxes += 1;
        if let Some(v) = v {
            self.est += 1;
            self.within += usize::from((v - v_true).abs() <= 2.0);
            self.signed.push(v - v_true);
        }
    }
    fn row(&self) -> String {
        let mut s = self.signed.clone();
        s.sort_by(f64::total_cmp);
        let med = if s.is_empty() {
            f64::NAN
        } else {
            s[s.len() / 2]
        };
        format!(
            "{:>5} boxes  est {:>5.1}%  within2 {:>5.1}%  median err {:>+6.2} m/s",
            self.boxes,
            100.0 * self.est as f64 / self.boxes.max(1) as f64,
            100.0 * self.within as f64 / self.est.max(1) as f64,
            med
        )
    }
}

const SPEED_EDGES: [f64; 6] = [0.0, 5.0, 10.0, 18.0, 25.0, f64::INFINITY];
const ASPECTS: [&str; 3] = ["end-on (<30 deg)", "oblique (30-60)", "side (>60 deg)"];

fn main() {
    let seconds: f64 = std::env::var("VEHICLE_SECONDS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(20.0);
    let seeds: Vec<u64> = std::env::var("VEHICLE_SEEDS")
        .ok()
        .map(|s| s.split(',').filter_map(|x| x.trim().parse().ok()).collect())
        .unwrap_or_else(|| vec![201, 202, 203]);
    let methods = SectorMethod::ALL;
    let mut timing = vec![(0usize, 0f64); methods.len()];
    let mut timing_fast = vec![0f64; methods.len()];
    let mut all_total = vec![Acc::default(); methods.len()];
    for scenario in [Scenario::Highway, Scenario::Urban, Scenario::Mixed] {
        // [method] -> (total, per speed bin, per aspect)
        let mut total = vec![Acc::default(); methods.len()];
        let mut by_speed = vec![vec![Acc::default(); 5]; methods.len()];
        let mut by_aspect = vec![vec![Acc::default(); 3]; methods.len()];
        for &seed in &seeds {
            let cfg = SimConfig {
                scenario,
                seconds,
                seed,
                tiny_lidar: true,
                ..SimConfig::default()
            };
            let mut sink = MemorySink::default();
            simulate(&cfg, &mut sink).unwrap();
            let truth = LabelDocument::from_json_slice(
                &sink.files["groundtruth/radar_boxes.json"],
                "radar_boxes.json",
            )
            .unwrap();
            let mut keys: Vec<&String> = sink
                .files
                .keys()
                .filter(|k| k.starts_with("radar/"))
                .collect();
            keys.sort();
            let mut ego: Option<EgoVelocityEstimator> = None;
            let mut ests: Vec<Option<VehicleDopplerEstimator>> =
                methods.iter().map(|_| None).collect();
            let mut fast: Vec<Option<VehicleDopplerEstimator>> =
                methods.iter().map(|_| None).collect();
            let mut prior = None;
            let mut ep = EgoParams::published(BETA_DEFAULT_S);
            ep.average_adjacent_pairs = true;
            for (k, t) in keys.iter().zip(&truth.scans) {
                let scan =
                    radar::decode_radar_png(&sink.files[*k], k, &RadarDecodeOptions::default())
                        .unwrap();
                let e = ego.get_or_insert_with(|| {
                    EgoVelocityEstimator::new(ep, scan.num_bins, scan.resolution_m).unwrap()
                });
                let m = e.measure(&scan).unwrap().to_vec();
                let est = solve_ego(&ep, &m, prior);
                if est.accepted {
                    prior = est.velocity_mps();
                }
                let t_und = Instant::now();
                let corr = doppler::undistort(
                    &scan,
                    est.vx_mps,
                    est.vy_mps,
                    &UndistortOptions::doppler_only(BETA_DEFAULT_S),
                )
                .unwrap();
                let und_s = t_und.elapsed().as_secs_f64();
                for (mi, &method) in methods.iter().enumerate() {
                    let v = ests[mi].get_or_insert_with(|| {
                        VehicleDopplerEstimator::new(
                            VehicleParams::of_method(method, BETA_DEFAULT_S),
                            corr.num_bins,
                            corr.resolution_m,
                        )
                        .unwrap()
                    });
                    let t0 = Instant::now();
                    let res = v.estimate_scan(&corr, &t.boxes).unwrap();
                    timing[mi].1 += und_s + t0.elapsed().as_secs_f64();
                    timing[mi].0 += t.boxes.len();
                    // The fast path: raw scan, sector rows only.
                    let f = fast[mi].get_or_insert_with(|| {
                        VehicleDopplerEstimator::new(
                            VehicleParams::of_method(method, BETA_DEFAULT_S),
                            scan.num_bins,
                            scan.resolution_m,
                        )
                        .unwrap()
                    });
                    let t1 = Instant::now();
                    f.prepare_raw(&scan, est.vx_mps, est.vy_mps).unwrap();
                    let res_fast: Vec<_> = t
                        .boxes
                        .iter()
                        .map(|b| f.estimate_box(&scan, b).unwrap())
                        .collect();
                    timing_fast[mi] += t1.elapsed().as_secs_f64();
                    assert_eq!(res_fast, res, "fast path differs from the reference");
                    for (b, r) in t.boxes.iter().zip(&res) {
                        let v_true = b.vx.unwrap() * b.yaw.cos() + b.vy.unwrap() * b.yaw.sin();
                        let sb = (0..5)
                            .find(|&i| v_true.abs() < SPEED_EDGES[i + 1])
                            .unwrap_or(4);
                        let beam = b.y.atan2(b.x);
                        let ang = (beam - b.yaw).cos().abs().acos().to_degrees();
                        let ab = if ang < 30.0 {
                            0
                        } else if ang < 60.0 {
                            1
                        } else {
                            2
                        };
                        total[mi].add(r.v_long_mps, v_true);
                        all_total[mi].add(r.v_long_mps, v_true);
                        by_speed[mi][sb].add(r.v_long_mps, v_true);
                        by_aspect[mi][ab].add(r.v_long_mps, v_true);
                    }
                }
            }
        }
        for (mi, m) in methods.iter().enumerate() {
            println!(
                "{scenario:<8} {:<10} all             {}",
                m.as_str(),
                total[mi].row()
            );
            for i in 0..5 {
                let hi = SPEED_EDGES[i + 1];
                let name = if hi.is_finite() {
                    format!("{:.0}-{:.0} m/s", SPEED_EDGES[i], hi)
                } else {
                    format!(">={:.0} m/s", SPEED_EDGES[i])
                };
                println!(
                    "{scenario:<8} {:<10} |v| {name:<11} {}",
                    m.as_str(),
                    by_speed[mi][i].row()
                );
            }
            for (i, a) in ASPECTS.iter().enumerate() {
                println!(
                    "{scenario:<8} {:<10} {a:<15} {}",
                    m.as_str(),
                    by_aspect[mi][i].row()
                );
            }
        }
    }
    for (mi, m) in methods.iter().enumerate() {
        println!(
            "ALL      {:<10} all             {}",
            m.as_str(),
            all_total[mi].row()
        );
    }
    for (mi, m) in methods.iter().enumerate() {
        let (n, s) = timing[mi];
        let f = timing_fast[mi];
        println!(
            "per-vehicle [{}]: {n} boxes; whole-scan path (undistort + filter every row + boxes) {:.3} s = {:.0} estimates/s; \
             raw-scan fast path (sector rows only, identical estimates) {:.3} s = {:.0} estimates/s (one core)",
            m.as_str(),
            s,
            n as f64 / s.max(1e-9),
            f,
            n as f64 / f.max(1e-9)
        );
    }
    println!("drives: {seconds} s, seeds {seeds:?} (not tuned on)");
}
