//! Throughput of the review queue's radar-only proposals against the ego
//! velocity estimator on the same scans (the aim: the queue must
//! be faster than the ego-velocity job, so it never dominates a label
//! run). One thread each; decoding excluded from both (it is shared).
//!
//! `cargo bench -p radlab-core --bench review_queue`
//! (`RADLAB_BENCH_SECONDS`, default 20: simulated highway seconds).

use std::sync::Arc;
use std::time::Instant;

use radlab_core::boreas::poses::PoseTrack;
use radlab_core::boreas::radar::{RadarDecodeOptions, RadarScan, decode_radar_png};
use radlab_core::doppler::{
    BETA_DEFAULT_S, EgoParams, EgoVelocityEstimator, UndistortOptions, VehicleDopplerEstimator,
    VehicleParams, undistort,
};
use radlab_core::labels::LabelDocument;
use radlab_core::queue::proposals::{ProposalFinder, ProposalParams, ScanInput, persist};
use radlab_core::queue::risks::{RiskParams, label_risks};
use radlab_core::sim::{MemorySink, Scenario, SimConfig, simulate};

fn main() {
    let seconds: f64 = std::env::var("RADLAB_BENCH_SECONDS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(20.0);
    let cfg = SimConfig {
        scenario: Scenario::Highway,
        seconds,
        seed: 7,
        tiny_lidar: true,
        ..SimConfig::default()
    };
    let mut sink = MemorySink::default();
    simulate(&cfg, &mut sink).expect("simulate");
    let truth = LabelDocument::from_json_slice(
        &sink.files["groundtruth/radar_boxes.json"],
        "radar_boxes.json",
    )
    .expect("truth");
    let poses = Arc::new(
        PoseTrack::parse(
            std::str::from_utf8(&sink.files["applanix/radar_poses.csv"]).expect("utf-8"),
            "radar_poses.csv",
        )
        .expect("poses"),
    );
    let scans: Vec<RadarScan> = sink
        .files
        .iter()
        .filter(|(k, _)| k.starts_with("radar/"))
        .map(|(k, v)| decode_radar_png(v, k, &RadarDecodeOptions::default()).expect("decode"))
        .collect();
    let n = scans.len();

    let params = ProposalParams::default();
    let t = Instant::now();
    let mut finder = ProposalFinder::new(params, poses.clone()).expect("finder");
    let mut cands = Vec::new();
    for (scan, ts) in scans.iter().zip(&truth.scans) {
        cands.extend(
            finder
                .push(ScanInput {
                    scan,
                    boxes: &ts.boxes,
                })
                .expect("push"),
        );
    }
    cands.extend(finder.finish());
    let found = persist(&cands, &poses, &params).expect("persist");
    let dt_q = t.elapsed().as_secs_f64();

    // The job's second pass: the per-vehicle Doppler speed of every
    // proposal, on the scans that have one (ego from the truth here, the
    // stored estimate or the pose in the job).
    let t = Instant::now();
    let mut veh = VehicleDopplerEstimator::new(
        VehicleParams::recentred(BETA_DEFAULT_S),
        scans[0].num_bins,
        scans[0].resolution_m,
    )
    .expect("vehicle doppler");
    let (mut with_v, mut passes) = (0usize, 0usize);
    for (scan, ts) in scans.iter().zip(&truth.scans) {
        let boxes: Vec<_> = found
            .iter()
            .filter(|p| p.scan_timestamp_us == ts.timestamp_us)
            .map(|p| p.label.clone())
            .collect();
        if boxes.is_empty() {
            continue;
        }
        let g = ts.ego.expect("truth ego");
        let corr = undistort(
            scan,
            g.vx,
            g.vy,
            &UndistortOptions::doppler_only(BETA_DEFAULT_S),
        )
        .expect("undistort");
        passes += 1;
        with_v += veh
            .estimate_scan(&corr, &boxes)
            .expect("estimate")
            .iter()
            .filter(|r| r.v_long_mps.is_some())
            .count();
    }
    let dt_d = t.elapsed().as_secs_f64();

    let t = Instant::now();
    let risks = label_risks(&truth.scans, &poses, &RiskParams::default()).expect("risks");
    let dt_r = t.elapsed().as_secs_f64();

    let s0 = &scans[0];
    let mut ego = EgoVelocityEstimator::new(
        EgoParams::published(BETA_DEFAULT_S),
        s0.num_bins,
        s0.resolution_m,
    )
    .expect("ego");
    let t = Instant::now();
    let mut accepted = 0;
    for s in &scans {
        accepted += usize::from(ego.estimate(s, None).expect("ego").accepted);
    }
    let dt_e = t.elapsed().as_secs_f64();

    println!("{n} simulated highway radar scans (6848 bins x 400 rows), one thread:");
    println!(
        "  radar-only proposals: {:.1} scans/s ({} candidates, {} proposals on a fully labelled drive)",
        n as f64 / dt_q,
        cands.len(),
        found.len()
    );
    println!(
        "  label risks: {:.0} scans/s ({} items on the truth)",
        n as f64 / dt_r,
        risks.len()
    );
    println!(
        "  ego velocity (for comparison): {:.1} scans/s ({accepted} accepted)",
        n as f64 / dt_e
    );
    println!(
        "  Doppler speed of the proposals: {passes} scans with proposals in {dt_d:.2} s, {with_v} of {} estimated",
        found.len()
    );
    println!(
        "  queue / ego time ratio: {:.2} proposals only, {:.2} with their Doppler (< 1: the queue is faster)",
        dt_q / dt_e,
        (dt_q + dt_d) / dt_e
    );
}
