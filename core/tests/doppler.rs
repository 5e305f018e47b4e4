//! Doppler: ego velocity on the real stationary RAS6 frame and on simulated
//! drives against the simulator's ground truth, undistortion against the
//! true positions of static poles, and the per-vehicle velocity prior
//! against the truth radar boxes at t*.
//!
//! Figures are printed (`cargo test -p radlab-core --test integration
//! --release -- doppler:: --nocapture`).

#![allow(clippy::needless_range_loop)]

use nalgebra::{Point3, Vector2};
use radlab_core::boreas::radar::{self, RadarDecodeOptions, RadarScan};
use radlab_core::doppler::correlate::{FilteredScan, normalized_xcorr_direct};
use radlab_core::doppler::{
    self, BETA_DEFAULT_S, BETA_SRD_S, EgoParams, EgoVelocityEstimator, PreprocessParams,
    RowCorrelator, UndistortOptions, VehicleDopplerEstimator, VehicleParams,
};
use radlab_core::labels::LabelDocument;
use radlab_core::sim::{MemorySink, Scenario, SimConfig, cast, frames::Rig, simulate, world};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::paths;

fn quantile(v: &[f64], q: f64) -> f64 {
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    if s.is_empty() {
        return f64::NAN;
    }
    let i = ((s.len() - 1) as f64 * q).round() as usize;
    s[i]
}

struct Drive {
    cfg: SimConfig,
    scans: Vec<RadarScan>,
    truth: LabelDocument,
}

fn drive(scenario: Scenario, seconds: f64, seed: u64) -> Drive {
    let cfg = SimConfig {
        scenario,
        seconds,
        seed,
        tiny_lidar: true,
        ..SimConfig::default()
    };
    let mut sink = MemorySink::default();
    simulate(&cfg, &mut sink).unwrap();
    let scans = sink
        .files
        .iter()
        .filter(|(k, _)| k.starts_with("radar/"))
        .map(|(k, v)| radar::decode_radar_png(v, k, &RadarDecodeOptions::default()).unwrap())
        .collect();
    let truth = LabelDocument::from_json_slice(
        &sink.files["groundtruth/radar_boxes.json"],
        "radar_boxes.json",
    )
    .unwrap();
    // The simulator writes β = 0.049 s into misc_calibrations.yaml.
    let misc = String::from_utf8(sink.files["calib/misc_calibrations.yaml"].clone()).unwrap();
    assert!(misc.contains("0.049"), "misc_calibrations: {misc}");
    Drive { cfg, scans, truth }
}

#[test]
fn fft_correlation_matches_direct_correlation() {
    // Random sparse non-negative rows: the FFT path's argmax equals the
    // direct TM_CCORR_NORMED argmax and the peak values agree.
    let params = PreprocessParams::default();
    let mut c = RowCorrelator::new(params, radar::RAS6_BINS, radar::RES_AFTER_M).unwrap();
    let n = c.window_len();
    assert_eq!(
        (c.first_bin(), n),
        (91, 4565 - 91),
        "docs/design/doppler.md §4.1 window"
    );
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let mut f = FilteredScan {
        first_bin: c.first_bin(),
        len: n,
        rows: vec![0.0; 8 * n],
        nonzero: vec![true; 8],
    };
    for r in 0..8 {
        for _ in 0..60 {
            let k = rng.random_range(0..n);
            f.rows[r * n + k] = rng.random_range(0.05f32..1.0);
        }
    }
    // Row 3 = row 2 shifted by +17 bins (plus its own clutter).
    for k in 0..n - 17 {
        let v = f.rows[2 * n + k];
        if v > 0.0 {
            f.rows[3 * n + k + 17] = v;
        }
    }
    let mut lags = Vec::new();
    c.correlate_adjacent(&f, &mut lags);
    assert_eq!(lags.len(), 7);
    let mut direct = Vec::new();
    for l in &lags {
        normalized_xcorr_direct(f.row(l.row), f.row(l.row + 1), 100, &mut direct);
        let (mut bi, mut bv) = (0usize, f32::NEG_INFINITY);
        for (i, &v) in direct.iter().enumerate() {
            if v > bv {
                bi = i;
                bv = v;
            }
        }
        assert_eq!(l.lag_bins, bi as i32 - 100, "pair {}", l.row);
        assert!(
            (l.peak - bv).abs() < 1e-4,
            "pair {}: {} vs {bv}",
            l.row,
            l.peak
        );
    }
    assert_eq!(lags[2].lag_bins, 17);
    assert!(lags[2].peak > 0.6);
}

#[test]
fn real_stationary_scan_gives_near_zero_velocity() {
    let bytes =
        std::fs::read(paths::fixtures().join("data/real/ras6_polar_stationary.png")).unwrap();
    let scan =
        radar::decode_radar_png(&bytes, "ras6_polar_stationary.png", &Default::default()).unwrap();
    for (name, beta, bias) in [
        ("srd beta, no bias", BETA_SRD_S, None),
        (
            "srd beta, srd bias",
            BETA_SRD_S,
            Some(doppler::ego::BiasCorrection::SRD_BOREAS_RT),
        ),
        ("beta 0.049, no bias", BETA_DEFAULT_S, None),
    ] {
        let mut p = EgoParams::published(beta);
        p.bias = bias;
        let mut est = EgoVelocityEstimator::new(p, scan.num_bins, scan.resolution_m).unwrap();
        let e = est.estimate(&scan, None).unwrap();
        let mut hist = std::collections::BTreeMap::new();
        for m in est.measurements() {
            *hist.entry(m.lag_bins).or_insert(0) += 1;
        }
        let top: Vec<_> = hist.iter().filter(|(_, n)| **n >= 10).collect();
        let speed = e.vx_mps.hypot(e.vy_mps);
        eprintln!(
            "real stationary [{name}]: v = ({:.3}, {:.3}) m/s, |v| = {speed:.3}, {} measurements, {} inliers, lags with >= 10 pairs: {top:?}",
            e.vx_mps, e.vy_mps, e.num_measurements, e.num_inliers
        );
        assert!(e.accepted);
        assert!(speed < 0.3, "|v| = {speed} m/s on a stationary scan");
        // Reference re-implementation: ~398 measurements, 384 inliers.
        assert!(e.num_measurements >= 350, "{}", e.num_measurements);
        assert!(e.num_inliers >= 300, "{}", e.num_inliers);
    }
}

#[test]
fn too_few_measurements_are_rejected() {
    // A scan of pure zeros has no pair measurement: rejected, prior returned.
    let bytes =
        std::fs::read(paths::fixtures().join("data/real/ras6_polar_stationary.png")).unwrap();
    let mut scan =
        radar::decode_radar_png(&bytes, "ras6_polar_stationary.png", &Default::default()).unwrap();
    scan.power.iter_mut().for_each(|b| *b = 0);
    let mut est = EgoVelocityEstimator::new(
        EgoParams::published(BETA_SRD_S),
        scan.num_bins,
        scan.resolution_m,
    )
    .unwrap();
    let e = est.estimate(&scan, Some((3.0, -1.0))).unwrap();
    assert!(!e.accepted);
    assert_eq!(e.velocity_mps(), None);
    assert_eq!((e.vx_mps, e.vy_mps), (3.0, -1.0));
    assert!(e.num_inliers < 10);
}

/// Ego-velocity errors of one configuration over simulated drives
/// (0–30 m/s): (all errors, rejected scans, scans with error > 5 m/s).
///
/// `chain_prior`: pass the previous scan's accepted estimate as the prior,
/// which enables srd's `prior_threshold` gate on the RANSAC hypotheses
/// (docs/design/doppler.md §4.2 step 3, 6 m/s); the first scan of a drive has none.
fn ego_errors(average_adjacent_pairs: bool, chain_prior: bool) -> (Vec<f64>, usize, usize) {
    let tag = format!(
        "{}, {}",
        if average_adjacent_pairs {
            "averaged pairs"
        } else {
            "published"
        },
        if chain_prior {
            "prior = previous scan"
        } else {
            "no prior"
        }
    );
    let mut all = Vec::new();
    let mut by_bin: [Vec<f64>; 3] = Default::default();
    let (mut rejected, mut gross) = (0usize, 0usize);
    for (scenario, seed) in [
        (Scenario::Highway, 3u64),
        (Scenario::Urban, 4),
        (Scenario::Mixed, 5),
        (Scenario::Urban, 6),
        (Scenario::Highway, 7),
    ] {
        let d = drive(scenario, 4.0, seed);
        let s0 = &d.scans[0];
        let mut p = EgoParams::published(BETA_DEFAULT_S);
        p.average_adjacent_pairs = average_adjacent_pairs;
        let mut est = EgoVelocityEstimator::new(p, s0.num_bins, s0.resolution_m).unwrap();
        let mut errs = Vec::new();
        let mut prior = None;
        let mut gross_scans = Vec::new();
        for (k, (scan, t)) in d.scans.iter().zip(&d.truth.scans).enumerate() {
            assert_eq!(scan.timestamp_us(), t.timestamp_us);
            let g = t.ego.unwrap();
            let e = est.estimate(scan, prior).unwrap();
            if !e.accepted {
                rejected += 1;
                continue;
            }
            if chain_prior {
                prior = e.velocity_mps();
            }
            let err = (e.vx_mps - g.vx).hypot(e.vy_mps - g.vy);
            if err > 5.0 {
                gross += 1;
                gross_scans.push(format!(
                    "scan {k}: est ({:.1}, {:.1}) truth ({:.1}, {:.1}), {} inliers of {}",
                    e.vx_mps, e.vy_mps, g.vx, g.vy, e.num_inliers, e.num_measurements
                ));
            }
            let speed = g.vx.hypot(g.vy);
            by_bin[((speed / 10.0) as usize).min(2)].push(err);
            errs.push(err);
            all.push(err);
        }
        eprintln!(
            "ego [{tag}] {scenario} seed {seed} ({} s): {} scans, error median {:.3} m/s, p95 {:.3} m/s, max {:.3}; {} scans > 5 m/s {gross_scans:?}",
            d.cfg.seconds,
            errs.len(),
            quantile(&errs, 0.5),
            quantile(&errs, 0.95),
            quantile(&errs, 1.0),
            gross_scans.len()
        );
    }
    for (i, b) in by_bin.iter().enumerate() {
        eprintln!(
            "ego [{tag}] speed {}-{} m/s: n = {}, median {:.3}, p95 {:.3}",
            i * 10,
            i * 10 + 10,
            b.len(),
            quantile(b, 0.5),
            quantile(b, 0.95)
        );
    }
    eprintln!(
        "ego [{tag}] all: n = {}, rejected {rejected}, > 5 m/s {gross}, median {:.3} m/s, p95 {:.3} m/s",
        all.len(),
        quantile(&all, 0.5),
        quantile(&all, 0.95)
    );
    (all, rejected, gross)
}

/// Ego-velocity error over simulated drives (0–30 m/s), the published
/// estimator and the averaged-pairs variant, each single-scan (no prior)
/// and chained (previous scan's estimate as the srd prior gate).
///
/// Known failure mode of the single-scan estimator (kept visible, not
/// asserted away), diagnosed on highway seed 7 scan 3 (pairs binned by
/// azimuth, residual to the truth model < 3 m/s = "static"): a truck
/// (9.3 m, gain 9.6) in the adjacent lane 2.5–10 m to the right rear at
/// 24 m/s (ego 26 m/s) fills rows 90°–210° with |u| < 3 m/s pairs, the
/// ego-lane follower (same speed profile as the ego, ~43 m behind) gives
/// u ≈ 0 at 175°–179°, and vehicles at 28–83 m dominate the forward rows.
/// Only the side sectors 30°–90° and 240°–330° stay static-consistent
/// (~120–150 of ~360 pairs, and shrinking from scan 3 on as the 210°–240°
/// sector loses its static support), so with the 6 m/s RANSAC threshold the
/// zero-velocity hypothesis (the ~124 u ≈ 0 pairs plus near-broadside static
/// pairs) out-votes the true one: v ≈ (−0.3, −0.3) m/s for scans 3–14. The
/// scene is physical (the simulator gives every static and vehicle return
/// its relative radial velocity, r ± β·rdot per chirp); srd's prior gate
/// (docs/design/doppler.md §4.2 step 3) fixes it once the drive has had a good scan.
#[test]
fn simulated_ego_velocity_error() {
    let (published, rej_p, _) = ego_errors(false, false);
    let (averaged, rej_a, gross_a) = ego_errors(true, false);
    let (published_c, rej_pc, gross_pc) = ego_errors(false, true);
    let (averaged_c, rej_ac, gross_ac) = ego_errors(true, true);
    assert_eq!(rej_p + rej_a + rej_pc + rej_ac, 0);
    // One lag bin is 0.44 m/s per pair; RANSAC + IRLS over ~390 pairs
    // should be well below that at the median.
    let med = quantile(&published, 0.5);
    assert!(med < 0.5, "published median error {med} m/s");
    let med = quantile(&averaged, 0.5);
    assert!(med < 0.3, "averaged median error {med} m/s");
    // Single-scan: the gross failures are the scene above (highway seed 7);
    // they must stay a minority of the 75 scans.
    assert!(gross_a <= 15, "{gross_a} single-scan gross failures");
    // Chained: no gross failure, and the tails are back below one lag bin.
    assert_eq!(gross_pc + gross_ac, 0);
    let med = quantile(&published_c, 0.5);
    assert!(med < 0.5, "published chained median error {med} m/s");
    let (med, p95) = (quantile(&averaged_c, 0.5), quantile(&averaged_c, 0.95));
    assert!(med < 0.3, "averaged chained median error {med} m/s");
    assert!(p95 < 1.0, "averaged chained p95 error {p95} m/s");
}

/// Brightest pixel near a truth point: searches rows within ±6 of the
/// expected azimuth and ±4 m of the expected range; returns its radar-frame
/// position.
fn peak_near(scan: &RadarScan, x: f64, y: f64) -> Option<Vector2<f64>> {
    let m = scan.num_azimuths();
    let step = std::f64::consts::TAU / m as f64;
    let az = y.atan2(x).rem_euclid(std::f64::consts::TAU);
    let r = x.hypot(y);
    let row_c = (az / step - 0.5).round() as i64;
    let (mut best, mut at) = (0u8, None);
    for dr in -6..=6i64 {
        let row = (row_c + dr).rem_euclid(m as i64) as usize;
        let k0 = scan.fractional_bin(r - 4.0).max(0.0) as usize;
        let k1 = (scan.fractional_bin(r + 4.0) as usize).min(scan.num_bins - 1);
        let p = scan.row_power(row);
        for k in k0..=k1 {
            if p[k] > best {
                best = p[k];
                let a = scan.azimuth_rad(row);
                let rr = scan.range_m(k);
                at = Some(Vector2::new(rr * a.cos(), rr * a.sin()));
            }
        }
    }
    at
}

/// Undistortion against truth: the brightest return of every isolated pole
/// (8–60 m) compared with the pole's true front face at the scan time,
/// raw vs Doppler-corrected vs Doppler + motion corrected (truth ego).
#[test]
fn undistortion_moves_pole_returns_to_their_true_positions() {
    for (scenario, seed, min_speed) in [
        (Scenario::Highway, 3u64, 20.0),
        (Scenario::Highway, 7, 20.0),
    ] {
        let d = drive(scenario, 2.5, seed);
        let w = world::World::build(scenario, d.cfg.seconds, seed);
        let rig = Rig::default();
        let poles: Vec<&world::Obstacle> = w
            .obstacles
            .iter()
            .filter(|o| o.kind == world::ObstacleKind::Pole)
            .collect();
        let mut errs: [Vec<f64>; 3] = Default::default();
        let mut radial: [Vec<f64>; 3] = Default::default();
        for (scan, t) in d.scans.iter().zip(&d.truth.scans) {
            let g = t.ego.unwrap();
            if g.vx.hypot(g.vy) < min_speed {
                continue;
            }
            let dop = doppler::undistort(
                scan,
                g.vx,
                g.vy,
                &UndistortOptions::doppler_only(BETA_DEFAULT_S),
            )
            .unwrap();
            let full =
                doppler::undistort(scan, g.vx, g.vy, &UndistortOptions::full(BETA_DEFAULT_S))
                    .unwrap();
            let t_s = (scan.timestamp_us() - d.cfg.start_time_us) as f64 * 1e-6;
            let pose = rig.t_enu_sensor(&w.ego, t_s, &rig.t_applanix_radar);
            let o = pose.translation.vector.xy();
            let inv = pose.inverse();
            for pole in &poles {
                let c = inv * Point3::new(pole.center_xy_m.x, pole.center_xy_m.y, 0.0);
                let r = c.x.hypot(c.y);
                if !(8.0..60.0).contains(&r) {
                    continue;
                }
                // Isolated: no other obstacle centre within 6 m.
                // (Rails and barriers run along the road next to every pole.)
                if w.obstacles.iter().any(|q| {
                    !std::ptr::eq(q, *pole)
                        && !matches!(
                            q.kind,
                            world::ObstacleKind::GuardRail | world::ObstacleKind::Barrier
                        )
                        && (q.center_xy_m - pole.center_xy_m).norm() < 6.0
                }) {
                    continue;
                }
                let dir = (pole.center_xy_m - o).normalize();
                let Some(hit) = cast::ray_box_2d(
                    o,
                    dir,
                    pole.center_xy_m,
                    pole.yaw_rad,
                    pole.length_m / 2.0,
                    pole.width_m / 2.0,
                ) else {
                    continue;
                };
                let truth = Vector2::new(c.x, c.y) * (hit.t_in_m / r);
                for (j, img) in [scan, &dop, &full].into_iter().enumerate() {
                    if let Some(p) = peak_near(img, truth.x, truth.y) {
                        errs[j].push((p - truth).norm());
                        radial[j].push((p.norm() - truth.norm()).abs());
                    }
                }
            }
        }
        let names = ["raw", "doppler", "doppler+motion"];
        for j in 0..3 {
            eprintln!(
                "undistort {scenario}: {:>15}: n = {}, 2-D error median {:.3} m, p90 {:.3} m; range error median {:.3} m",
                names[j],
                errs[j].len(),
                quantile(&errs[j], 0.5),
                quantile(&errs[j], 0.9),
                quantile(&radial[j], 0.5)
            );
        }
        assert!(
            errs[0].len() >= 20,
            "{scenario}: only {} pole looks",
            errs[0].len()
        );
        let (raw, full) = (quantile(&errs[0], 0.5), quantile(&errs[2], 0.5));
        assert!(full < raw, "{scenario}: full {full} m vs raw {raw} m");
        assert!(
            full < 0.8 * raw,
            "{scenario}: full-correction median error {full} m vs raw {raw} m"
        );
    }
}

/// Share of the azimuth extent of box `b` (unbuffered) hidden behind the
/// union of the other truth boxes lying entirely nearer to the radar: the
/// simulator labels every vehicle within 100 m, visible or not, and its
/// radar rays stop at the first vehicle.
fn occluded_share(b: &radlab_core::labels::LabelBox, all: &[radlab_core::labels::LabelBox]) -> f64 {
    use radlab_core::doppler::vehicle::sector_of_box;
    let Some(s) = sector_of_box(b, 0.0) else {
        return 0.0;
    };
    let mut iv: Vec<(f64, f64)> = all
        .iter()
        .filter(|o| !std::ptr::eq(*o, b))
        .filter_map(|o| sector_of_box(o, 0.0))
        .filter(|so| so.r_max_m < s.r_min_m + 0.5)
        .map(|so| {
            let d = (so.az_center_rad - s.az_center_rad).sin().asin();
            (
                (d + so.az_lo_rad).max(s.az_lo_rad),
                (d + so.az_hi_rad).min(s.az_hi_rad),
            )
        })
        .filter(|(lo, hi)| hi > lo)
        .collect();
    iv.sort_by(|x, y| x.0.total_cmp(&y.0));
    let (mut covered, mut end) = (0.0, f64::NEG_INFINITY);
    for (lo, hi) in iv {
        let lo = lo.max(end);
        if hi > lo {
            covered += hi - lo;
            end = hi;
        }
    }
    covered / (s.az_hi_rad - s.az_lo_rad).max(1e-12)
}

/// Outcome category of one per-vehicle estimate against the truth speed.
fn outcome(
    b: &radlab_core::labels::LabelBox,
    r: &doppler::VehicleDopplerResult,
    v_true: f64,
    all: &[radlab_core::labels::LabelBox],
) -> String {
    let range = b.x.hypot(b.y);
    let band = if range < 20.0 {
        "<20m"
    } else if range < 50.0 {
        "20-50m"
    } else {
        "50-100m"
    };
    let occluded = occluded_share(b, all) >= 0.5;
    let occ = if occluded { "occluded" } else { "visible" };
    let moving = if v_true.abs() > 2.0 { "moving" } else { "slow" };
    let what = match (r.v_long_raw_mps, r.rejection) {
        (None, Some(why)) => {
            let pairs = match r.pairs_total {
                0 => "0 pairs".to_string(),
                1..=3 => "1-3 pairs".to_string(),
                4..=9 => "4-9 pairs".to_string(),
                _ => ">=10 pairs".to_string(),
            };
            format!("rejected {why:?} ({pairs})")
        }
        (Some(raw), _) => {
            let v = r.v_long_mps.unwrap();
            if (v - v_true).abs() <= 2.0 {
                "ok".to_string()
            } else if v == 0.0 {
                format!("deadband (raw {:.0} m/s bin)", raw.abs().floor())
            } else if raw.abs() < 0.25 * v_true.abs() {
                "wrong: near zero (static clutter)".to_string()
            } else if raw * v_true < 0.0 {
                "wrong: sign".to_string()
            } else {
                "wrong: magnitude".to_string()
            }
        }
        _ => "?".to_string(),
    };
    format!("{what} | {moving} | {occ} | {band}")
}

/// The paper's per-vehicle velocity on the truth radar boxes at t*.
#[test]
fn per_vehicle_velocity_on_truth_boxes() {
    let (mut n_box, mut n_est, mut n_within) = (0usize, 0usize, 0usize);
    let (mut n_est_e, mut n_within_e) = (0usize, 0usize);
    let mut errors = Vec::new();
    let mut moving = (0usize, 0usize, 0usize);
    // Outcome categories of the truth-ego run (why a box has no estimate or
    // a wrong one), with the box range and whether another truth box nearer
    // to the radar overlaps its azimuth extent (occlusion proxy).
    let mut cats: std::collections::BTreeMap<String, usize> = Default::default();
    // (boxes, estimated, within 2 m/s) of visible and mostly occluded boxes.
    let mut vis = [(0usize, 0usize, 0usize); 2];
    // Visible boxes by true speed (< 2, 2-20, >= 20 m/s): (boxes, estimated,
    // within 2 m/s, ratios raw estimate / truth).
    let mut by_speed: [(usize, usize, usize, Vec<f64>); 3] = Default::default();
    for (scenario, seed) in [
        (Scenario::Highway, 3u64),
        (Scenario::Urban, 4),
        (Scenario::Mixed, 5),
    ] {
        let d = drive(scenario, 4.0, seed);
        let s0 = &d.scans[0];
        let mut veh = VehicleDopplerEstimator::new(
            VehicleParams::paper(BETA_DEFAULT_S),
            s0.num_bins,
            s0.resolution_m,
        )
        .unwrap();
        let mut ego = EgoVelocityEstimator::new(
            EgoParams::published(BETA_DEFAULT_S),
            s0.num_bins,
            s0.resolution_m,
        )
        .unwrap();
        let (mut sb, mut se, mut sw) = (0, 0, 0);
        for (scan, t) in d.scans.iter().zip(&d.truth.scans) {
            let g = t.ego.unwrap();
            let est_v = ego.estimate(scan, None).unwrap();
            for (which, (vx, vy)) in [(g.vx, g.vy), (est_v.vx_mps, est_v.vy_mps)]
                .into_iter()
                .enumerate()
            {
                let corr = doppler::undistort(
                    scan,
                    vx,
                    vy,
                    &UndistortOptions::doppler_only(BETA_DEFAULT_S),
                )
                .unwrap();
                let res = veh.estimate_scan(&corr, &t.boxes).unwrap();
                for (b, r) in t.boxes.iter().zip(&res) {
                    let v_true = b.vx.unwrap() * b.yaw.cos() + b.vy.unwrap() * b.yaw.sin();
                    if which == 0 {
                        let c = outcome(b, r, v_true, &t.boxes);
                        let hidden = occluded_share(b, &t.boxes) >= 0.5;
                        if !hidden {
                            let sb = &mut by_speed[if v_true.abs() < 2.0 {
                                0
                            } else if v_true.abs() < 20.0 {
                                1
                            } else {
                                2
                            }];
                            sb.0 += 1;
                            if let (Some(v), Some(raw)) = (r.v_long_mps, r.v_long_raw_mps) {
                                sb.1 += 1;
                                sb.2 += usize::from((v - v_true).abs() <= 2.0);
                                if v_true.abs() >= 2.0 {
                                    sb.3.push(raw / v_true);
                                }
                            }
                        }
                        let o = &mut vis[usize::from(hidden)];
                        o.0 += 1;
                        if let Some(v) = r.v_long_mps {
                            o.1 += 1;
                            o.2 += usize::from((v - v_true).abs() <= 2.0);
                        }
                        *cats.entry(c).or_default() += 1;
                    }
                    let Some(v) = r.v_long_mps else {
                        if which == 0 {
                            n_box += 1;
                            sb += 1;
                            if v_true.abs() > 2.0 {
                                moving.0 += 1;
                            }
                        }
                        continue;
                    };
                    let ok = (v - v_true).abs() <= 2.0;
                    if which == 0 {
                        n_box += 1;
                        n_est += 1;
                        sb += 1;
                        se += 1;
                        errors.push(v - v_true);
                        if ok {
                            n_within += 1;
                            sw += 1;
                        }
                        if v_true.abs() > 2.0 {
                            moving.0 += 1;
                            moving.1 += 1;
                            if ok {
                                moving.2 += 1;
                            }
                        }
                    } else {
                        n_est_e += 1;
                        if ok {
                            n_within_e += 1;
                        }
                    }
                }
            }
        }
        eprintln!(
            "vehicle {scenario} seed {seed}: boxes {sb}, estimated {se} ({:.1}%), within 2 m/s {sw} ({:.1}% of estimated)",
            100.0 * se as f64 / sb.max(1) as f64,
            100.0 * sw as f64 / se.max(1) as f64
        );
    }
    for (c, n) in &cats {
        eprintln!("vehicle outcome (truth ego): {c}: {n}");
    }
    for (name, (nb, ne, nw)) in ["visible (< 50% occluded)", "mostly occluded (>= 50%)"]
        .iter()
        .zip(vis)
    {
        eprintln!(
            "vehicle {name} (truth ego): boxes {nb}, estimated {ne} ({:.1}%), within 2 m/s {nw} ({:.1}% of estimated)",
            100.0 * ne as f64 / nb.max(1) as f64,
            100.0 * nw as f64 / ne.max(1) as f64
        );
    }
    for (name, (nb, ne, nw, ratios)) in ["< 2 m/s", "2-20 m/s", ">= 20 m/s"].iter().zip(&by_speed) {
        eprintln!(
            "vehicle visible, |v_true| {name} (truth ego): boxes {nb}, estimated {ne} ({:.1}%), within 2 m/s {nw} ({:.1}%); median raw/true {:.3}",
            100.0 * *ne as f64 / (*nb).max(1) as f64,
            100.0 * *nw as f64 / (*ne).max(1) as f64,
            quantile(ratios, 0.5)
        );
    }
    let abs: Vec<f64> = errors.iter().map(|e| e.abs()).collect();
    eprintln!(
        "vehicle all (truth ego): boxes {n_box}, estimated {n_est} ({:.1}%), within 2 m/s {n_within} ({:.1}% of estimated); |error| median {:.2} m/s, p90 {:.2}",
        100.0 * n_est as f64 / n_box as f64,
        100.0 * n_within as f64 / n_est.max(1) as f64,
        quantile(&abs, 0.5),
        quantile(&abs, 0.9)
    );
    eprintln!(
        "vehicle all (estimated ego): estimated {n_est_e} ({:.1}%), within 2 m/s {n_within_e} ({:.1}% of estimated)",
        100.0 * n_est_e as f64 / n_box as f64,
        100.0 * n_within_e as f64 / n_est_e.max(1) as f64
    );
    eprintln!(
        "vehicle moving (|v_true| > 2 m/s, truth ego): boxes {}, estimated {} ({:.1}%), within 2 m/s {} ({:.1}%)",
        moving.0,
        moving.1,
        100.0 * moving.1 as f64 / moving.0.max(1) as f64,
        moving.2,
        100.0 * moving.2 as f64 / moving.1.max(1) as f64
    );
    assert!(n_box >= 50, "{n_box} boxes");
    let share_est = n_est as f64 / n_box as f64;
    let share_ok = n_within as f64 / n_est.max(1) as f64;
    assert!(share_est > 0.5, "estimated share {share_est}");
    assert!(share_ok > 0.6, "within-2 m/s share {share_ok}");
}

#[test]
fn sector_covers_the_box_with_a_one_metre_buffer() {
    use radlab_core::doppler::vehicle::sector_of_box;
    let b = radlab_core::labels::LabelBox {
        track_id: None,
        class: "Car".into(),
        x: 20.0,
        y: 5.0,
        z: None,
        yaw: 0.3,
        l: 4.5,
        w: 1.9,
        h: None,
        vx: None,
        vy: None,
        score: None,
        t_us: None,
        doppler: None,
        source: None,
        box_id: None,
        keyframe: None,
    };
    let s = sector_of_box(&b, 1.0).unwrap();
    // Every box point moved by up to 0.99 m in range and in cross-range
    // lies inside the sector.
    let (sn, cs) = b.yaw.sin_cos();
    for i in 0..=10 {
        for j in 0..=10 {
            let u = -b.l / 2.0 + b.l * i as f64 / 10.0;
            let v = -b.w / 2.0 + b.w * j as f64 / 10.0;
            let px = b.x + cs * u - sn * v;
            let py = b.y + sn * u + cs * v;
            let pr = px.hypot(py);
            let (ax, ay) = (px / pr, py / pr);
            for (dr, dc) in [
                (0.99, 0.0),
                (-0.99, 0.0),
                (0.0, 0.99),
                (0.0, -0.99),
                (0.0, 0.0),
            ] {
                let x = px + dr * ax - dc * ay;
                let y = py + dr * ay + dc * ax;
                let r = x.hypot(y);
                let rel = (y.atan2(x) - s.az_center_rad).sin().asin();
                assert!(
                    r >= s.r_min_m - 1e-9 && r <= s.r_max_m + 1e-9,
                    "r {r} {s:?}"
                );
                assert!(
                    rel >= s.az_lo_rad - 1e-9 && rel <= s.az_hi_rad + 1e-9,
                    "az {rel} {s:?}"
                );
            }
        }
    }
    // The radar inside a box: no sector.
    let mut inside = b.clone();
    inside.x = 0.5;
    inside.y = 0.0;
    assert!(sector_of_box(&inside, 1.0).is_none());
}

/// The srd prior gate on synthetic pairs: 150 static pairs on the sides
/// (true v = (26, −1) m/s) against 200 pairs at u ≈ 0 (traffic moving with
/// the ego) spread over the front and rear. Without a prior RANSAC picks the
/// zero hypothesis; with a prior within 6 m/s of the truth it recovers the
/// truth; with the gate disabled the prior changes nothing.
#[test]
fn prior_gate_rejects_the_moving_with_ego_population() {
    let truth = (26.0, -1.0);
    let mut meas = Vec::new();
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let mut push = |az_deg: f64, u: f64| {
        meas.push(doppler::PairMeasurement {
            row: meas.len(),
            azimuth_rad: az_deg.to_radians(),
            t_us: 0,
            lag_bins: 0,
            u_mps: u,
        })
    };
    for k in 0..150 {
        // 30°–90° and 270°–330°.
        let az = if k % 2 == 0 { 30.0 } else { 270.0 } + rng.random_range(0.0..60.0);
        let a = f64::to_radians(az);
        let u = truth.0 * a.cos() + truth.1 * a.sin() + rng.random_range(-0.4..0.4);
        push(az, u);
    }
    for k in 0..200 {
        // 90°–210° and 330°–30°.
        let az = if k % 3 == 0 {
            330.0 + rng.random_range(0.0..60.0)
        } else {
            90.0 + rng.random_range(0.0..120.0)
        };
        push(az, rng.random_range(-2.0..2.0));
    }
    let p = EgoParams::published(BETA_DEFAULT_S);
    let err = |e: &doppler::EgoEstimate| (e.vx_mps - truth.0).hypot(e.vy_mps - truth.1);
    let free = doppler::ego::solve_ego(&p, &meas, None);
    assert!(free.accepted);
    assert!(free.vx_mps.hypot(free.vy_mps) < 3.0, "{free:?}");
    let gated = doppler::ego::solve_ego(&p, &meas, Some((24.0, 0.0)));
    assert!(gated.accepted);
    assert!(err(&gated) < 0.3, "{gated:?}");
    let mut off = p;
    off.prior_threshold_mps = None;
    let ungated = doppler::ego::solve_ego(&off, &meas, Some((24.0, 0.0)));
    assert_eq!(ungated, free);
}

/// The fast paths against the straightforward computations they replaced
/// (`filter_scan_reference`, `correlate_adjacent_reference`,
/// `undistort_reference`) on the real RAS6 scan and a simulated highway scan
/// at ~28 m/s: identical pair lags, velocities within 1e-6 m/s, the
/// Doppler-only shift byte-identical and the full undistortion within one
/// grey level (f32 vs f64 bilinear rounding) on a tiny share of pixels.
#[test]
fn fast_paths_equal_the_reference_computations() {
    use radlab_core::doppler::ego::{PairMeasurement, solve_ego};
    use radlab_core::doppler::undistort::undistort_reference;
    let real =
        std::fs::read(paths::fixtures().join("data/real/ras6_polar_stationary.png")).unwrap();
    let real =
        radar::decode_radar_png(&real, "ras6_polar_stationary.png", &Default::default()).unwrap();
    let d = drive(Scenario::Highway, 1.5, 3);
    let sim = d.scans[2].clone();
    let g = d.truth.scans[2].ego.unwrap();
    for (name, scan, beta, (vx, vy)) in [
        ("real stationary", &real, BETA_SRD_S, (0.5, -0.3)),
        ("sim highway", &sim, BETA_DEFAULT_S, (g.vx, g.vy)),
    ] {
        let p = EgoParams::published(beta);
        let mut c = RowCorrelator::new(p.preprocess, scan.num_bins, scan.resolution_m).unwrap();
        let (mut fast, mut slow) = (FilteredScan::default(), FilteredScan::default());
        c.filter_scan(scan, &mut fast).unwrap();
        c.filter_scan_reference(scan, &mut slow).unwrap();
        let max_diff = fast
            .rows
            .iter()
            .zip(&slow.rows)
            .map(|(a, b)| (a - b).abs())
            .fold(0f32, f32::max);
        let flips = fast
            .rows
            .iter()
            .zip(&slow.rows)
            .filter(|(a, b)| (**a == 0.0) != (**b == 0.0))
            .count();
        let (mut lf, mut ls) = (Vec::new(), Vec::new());
        c.correlate_adjacent(&fast, &mut lf);
        c.correlate_adjacent_reference(&slow, &mut ls);
        eprintln!(
            "{name}: filter max |fast - reference| {max_diff:.3e} ({flips} of {} bins change zero/non-zero); {} pairs",
            fast.rows.len(),
            lf.len()
        );
        assert!(max_diff < 1e-5, "{name}: filter differs by {max_diff}");
        assert!(flips * 100_000 < fast.rows.len(), "{name}: {flips} flips");
        assert_eq!(lf.len(), ls.len());
        for (a, b) in lf.iter().zip(&ls) {
            assert_eq!((a.row, a.lag_bins), (b.row, b.lag_bins), "{name}");
            assert!((a.peak - b.peak).abs() < 1e-5, "{name}: {a:?} vs {b:?}");
        }
        // Velocities: the estimator vs the reference lags through the pair
        // formula and the same solver.
        let mut est = EgoVelocityEstimator::new(p, scan.num_bins, scan.resolution_m).unwrap();
        let e = est.estimate(scan, None).unwrap();
        let meas: Vec<PairMeasurement> = ls
            .iter()
            .filter(|l| scan.chirp(l.row) != scan.chirp(l.row + 1))
            .map(|l| {
                let up = scan.chirp(l.row) == radar::Chirp::Up;
                let a0 = scan.azimuth_rad(l.row);
                let mut a1 = scan.azimuth_rad(l.row + 1);
                if a1 < a0 - std::f64::consts::PI {
                    a1 += std::f64::consts::TAU;
                }
                PairMeasurement {
                    row: l.row,
                    azimuth_rad: 0.5 * (a0 + a1),
                    t_us: (scan.timestamps_us[l.row] + scan.timestamps_us[l.row + 1]) / 2,
                    lag_bins: l.lag_bins,
                    u_mps: doppler::pair_velocity_mps(
                        f64::from(l.lag_bins),
                        scan.resolution_m,
                        beta,
                        up,
                    ),
                }
            })
            .filter(|m| m.u_mps.abs() <= p.max_vel_mps)
            .collect();
        let r = solve_ego(&p, &meas, None);
        eprintln!(
            "{name}: v fast ({:.6}, {:.6}) reference ({:.6}, {:.6}) m/s",
            e.vx_mps, e.vy_mps, r.vx_mps, r.vy_mps
        );
        assert_eq!(e.num_measurements, r.num_measurements);
        assert!((e.vx_mps - r.vx_mps).abs() < 1e-6 && (e.vy_mps - r.vy_mps).abs() < 1e-6);

        // Undistortion.
        let opts = UndistortOptions::doppler_only(beta);
        let a = doppler::undistort(scan, vx, vy, &opts).unwrap();
        let b = undistort_reference(scan, vx, vy, &opts).unwrap();
        assert_eq!(a, b, "{name}: doppler-only");
        let opts = UndistortOptions::full(beta);
        let a = doppler::undistort(scan, vx, vy, &opts).unwrap();
        let b = undistort_reference(scan, vx, vy, &opts).unwrap();
        // The last bin of a row is valid only while its source bin is
        // below nb − 1, which rounding decides when the source is that bin
        // itself (the scan-time row): report it apart.
        let nb = a.num_bins;
        let (mut diffs, mut edge) = (Vec::new(), 0usize);
        for (k, (x, y)) in a.power.iter().zip(&b.power).enumerate() {
            let dv = i32::from(*x) - i32::from(*y);
            if dv != 0 {
                if k % nb == nb - 1 {
                    edge += 1;
                } else {
                    diffs.push(dv);
                }
            }
        }
        let worst = diffs.iter().map(|d| d.abs()).max().unwrap_or(0);
        assert!(edge <= 2, "{name}: {edge} last-bin differences");
        eprintln!(
            "{name}: full undistort v = ({vx:.2}, {vy:.2}): {} of {} bytes differ from the reference, max |diff| {worst} (and {edge} at a row's last bin)",
            diffs.len(),
            a.power.len()
        );
        assert_eq!(
            (&a.timestamps_us, &a.encoders, &a.chirp_bytes),
            (&b.timestamps_us, &b.encoders, &b.chirp_bytes)
        );
        assert!(worst <= 1, "{name}: max diff {worst}");
        assert!(
            diffs.len() * 10_000 < a.power.len(),
            "{name}: {} bytes differ",
            diffs.len()
        );
    }
}

/// Issue 18's aims on short drives the method was not developed on (seeds
/// 11, 12, 13; the long tables: `cargo bench -p radlab-core --bench
/// vehicle_doppler`, seeds 201-203): on the highway the paper's fixed
/// sector cuts the Doppler-shifted returns and biases the speed low; the
/// re-centred sector removes the bias and reaches the paper's within-2 m/s
/// share without estimating fewer boxes; on urban and mixed drives it is
/// no worse than the paper's. Truth boxes at t*, scans corrected with the
/// estimated ego velocity (averaged pairs, chained prior).
#[test]
fn recentred_sector_removes_the_highway_bias() {
    use radlab_core::doppler::SectorMethod;
    for (scenario, seed) in [
        (Scenario::Highway, 11u64),
        (Scenario::Urban, 12),
        (Scenario::Mixed, 13),
    ] {
        let d = drive(scenario, 6.0, seed);
        let s0 = &d.scans[0];
        let mut ep = EgoParams::published(BETA_DEFAULT_S);
        ep.average_adjacent_pairs = true;
        let mut ego = EgoVelocityEstimator::new(ep, s0.num_bins, s0.resolution_m).unwrap();
        let mut est: Vec<VehicleDopplerEstimator> = SectorMethod::ALL
            .iter()
            .map(|&m| {
                VehicleDopplerEstimator::new(
                    VehicleParams::of_method(m, BETA_DEFAULT_S),
                    s0.num_bins,
                    s0.resolution_m,
                )
                .unwrap()
            })
            .collect();
        // Per method: boxes, estimated, within 2 m/s, signed errors of
        // moving (> 2 m/s) boxes, std of the estimate of each within box.
        let mut acc = vec![(0usize, 0usize, 0usize, Vec::new()); 2];
        let mut prior = None;
        for (scan, t) in d.scans.iter().zip(&d.truth.scans) {
            let e = ego.estimate(scan, prior).unwrap();
            if e.accepted {
                prior = e.velocity_mps();
            }
            let corr = doppler::undistort(
                scan,
                e.vx_mps,
                e.vy_mps,
                &UndistortOptions::doppler_only(BETA_DEFAULT_S),
            )
            .unwrap();
            for (mi, v) in est.iter_mut().enumerate() {
                let res = v.estimate_scan(&corr, &t.boxes).unwrap();
                for (b, r) in t.boxes.iter().zip(&res) {
                    let v_true = b.vx.unwrap() * b.yaw.cos() + b.vy.unwrap() * b.yaw.sin();
                    let a = &mut acc[mi];
                    a.0 += 1;
                    if let Some(v) = r.v_long_mps {
                        a.1 += 1;
                        a.2 += usize::from((v - v_true).abs() <= 2.0);
                        if v_true.abs() > 2.0 {
                            a.3.push(v - v_true);
                        }
                        let sd = r.v_long_std_mps.unwrap();
                        assert!(sd.is_finite() && sd > 0.0, "std {sd}");
                        assert_eq!(r.to_label().v_long_std, Some(sd));
                    } else {
                        assert_eq!(r.v_long_std_mps, None);
                    }
                }
            }
        }
        let share = |a: &(usize, usize, usize, Vec<f64>)| {
            (
                a.1 as f64 / a.0.max(1) as f64,
                a.2 as f64 / a.1.max(1) as f64,
                quantile(&a.3, 0.5),
            )
        };
        let (pe, pw, pm) = share(&acc[0]);
        let (re, rw, rm) = share(&acc[1]);
        eprintln!(
            "{scenario} seed {seed}: {} boxes; paper est {:.1}% within2 {:.1}% median moving err {pm:+.2}; recentred est {:.1}% within2 {:.1}% median moving err {rm:+.2}",
            acc[0].0,
            100.0 * pe,
            100.0 * pw,
            100.0 * re,
            100.0 * rw
        );
        assert!(acc[0].0 >= 50, "{scenario}: {} boxes", acc[0].0);
        assert!(re >= pe - 1e-9, "{scenario}: recentred estimates fewer");
        assert!(rw >= pw - 0.03, "{scenario}: within {rw} vs paper {pw}");
        if scenario == Scenario::Highway {
            // The paper's sector: biased low by more than a metre per
            // second, barely half within 2 m/s; re-centred: unbiased.
            assert!(pm < -1.0, "paper median moving error {pm}");
            assert!(pw < 0.6, "paper within {pw}");
            assert!(rm.abs() < 0.5, "recentred median moving error {rm}");
            assert!(rw >= 0.80, "recentred within {rw}");
            assert!(re >= 0.6, "recentred estimated {re}");
        }
    }
}

/// The per-vehicle fast path ([`VehicleDopplerEstimator::prepare_raw`]:
/// the raw scan, rows corrected and filtered only inside the boxes'
/// sectors; the sparse correlation) gives exactly the estimates of the
/// reference path ([`VehicleDopplerEstimator::prepare`] on the whole
/// ego-Doppler-corrected scan, the direct correlation), for both sector
/// methods, on a highway and an urban drive, with
/// the estimated ego velocity and with zero (where rows need no shift).
#[test]
fn lazy_raw_rows_equal_the_corrected_scan_path() {
    use radlab_core::doppler::SectorMethod;
    let mut compared = 0usize;
    let mut estimated = 0usize;
    for (scenario, seed) in [(Scenario::Highway, 21u64), (Scenario::Urban, 22)] {
        let d = drive(scenario, 3.0, seed);
        let s0 = &d.scans[0];
        let mut ep = EgoParams::published(BETA_DEFAULT_S);
        ep.average_adjacent_pairs = true;
        let mut ego = EgoVelocityEstimator::new(ep, s0.num_bins, s0.resolution_m).unwrap();
        for method in SectorMethod::ALL {
            let vp = VehicleParams::of_method(method, BETA_DEFAULT_S);
            let mut reference =
                VehicleDopplerEstimator::new(vp, s0.num_bins, s0.resolution_m).unwrap();
            reference.set_direct_xcorr(true);
            let mut fast = VehicleDopplerEstimator::new(vp, s0.num_bins, s0.resolution_m).unwrap();
            let mut prior = None;
            for (scan, t) in d.scans.iter().zip(&d.truth.scans) {
                let e = ego.estimate(scan, prior).unwrap();
                if e.accepted {
                    prior = e.velocity_mps();
                }
                for (vx, vy) in [(e.vx_mps, e.vy_mps), (0.0, 0.0)] {
                    let corr = doppler::undistort(
                        scan,
                        vx,
                        vy,
                        &UndistortOptions::doppler_only(BETA_DEFAULT_S),
                    )
                    .unwrap();
                    let want = reference.estimate_scan(&corr, &t.boxes).unwrap();
                    fast.prepare_raw(scan, vx, vy).unwrap();
                    for (b, w) in t.boxes.iter().zip(&want) {
                        let got = fast.estimate_box(scan, b).unwrap();
                        assert_eq!(&got, w, "{scenario} {method} scan {}", scan.timestamp_us());
                        compared += 1;
                        estimated += usize::from(got.v_long_mps.is_some());
                    }
                }
            }
        }
    }
    eprintln!("{compared} box estimates compared, {estimated} with a speed");
    assert!(
        compared > 200 && estimated > compared / 3,
        "{compared} / {estimated}"
    );
    // An unprepared scan and a non-finite velocity are errors.
    let d = drive(Scenario::Highway, 0.5, 23);
    let s = &d.scans[0];
    let mut est = VehicleDopplerEstimator::new(
        VehicleParams::recentred(BETA_DEFAULT_S),
        s.num_bins,
        s.resolution_m,
    )
    .unwrap();
    assert!(est.prepare_raw(s, f64::NAN, 0.0).is_err());
    if let Some(b) = d.truth.scans[0].boxes.first() {
        assert!(est.estimate_box(s, b).is_err());
    }
}

/// The sparse blocked correlation equals the direct one bit for bit (up to
/// the sign of a zero) on random rows: every length from 1 to 300 around
/// the pads used (5, 100), densities from empty to full, non-negative
/// (filtered rows) and signed values.
#[test]
fn sparse_correlation_equals_the_direct_one() {
    use radlab_core::doppler::correlate::{SparseXcorr, normalized_xcorr_sparse};
    let mut rng = ChaCha8Rng::seed_from_u64(18);
    let mut scratch = SparseXcorr::default();
    let (mut want, mut got) = (Vec::new(), Vec::new());
    let mut cases = 0;
    for n in (1..300).step_by(7).chain([100, 101, 201, 202]) {
        for pad in [5usize, 100] {
            for density in [0.0, 0.05, 0.3, 1.0] {
                for signed in [false, true] {
                    let mut row = |_: usize| -> Vec<f32> {
                        (0..n)
                            .map(|_| {
                                if rng.random::<f64>() < density {
                                    let v: f32 = rng.random_range(0.01..50.0);
                                    if signed && rng.random::<bool>() {
                                        -v
                                    } else {
                                        v
                                    }
                                } else {
                                    0.0
                                }
                            })
                            .collect()
                    };
                    let (a, b) = (row(0), row(1));
                    normalized_xcorr_direct(&a, &b, pad, &mut want);
                    normalized_xcorr_sparse(&a, &b, pad, &mut scratch, &mut got);
                    assert_eq!(want.len(), 2 * pad + 1);
                    assert_eq!(got.len(), want.len(), "n {n} pad {pad}");
                    for (i, (w, g)) in want.iter().zip(&got).enumerate() {
                        assert!(
                            w == g && (*w == 0.0 || w.to_bits() == g.to_bits()),
                            "n {n} pad {pad} density {density} signed {signed} lag {}: {w} vs {g}",
                            i as i64 - pad as i64
                        );
                    }
                    cases += 1;
                }
            }
        }
    }
    assert!(cases > 300, "{cases}");
}
