//! Trajectory refinement and radar transfer (issue 7): the paper's four
//! failure modes on synthetic tracks with known truth, score refinement,
//! and the transfer at t* on a simulated highway drive against the
//! simulator's truth boxes at t*, beside the nearest-lidar-frame baseline.
//!
//! Figures are printed (`cargo test -p radlab-core --test integration -- trajectory_transfer:: --nocapture`).

#![allow(non_snake_case)]

use std::collections::{BTreeMap, HashMap};

use nalgebra::Isometry3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

use radlab_core::boreas::{
    PoseTrack, RadarDecodeOptions, calib, decode_radar_png, parse_label_file,
};
use radlab_core::geometry::frames::wrap_angle;
use radlab_core::labels::LabelDocument;
use radlab_core::sim::{MemorySink, Scenario, SimConfig, simulate};
use radlab_core::trajectory::{RefineConfig, TrackBox, TrackInput, refine_track, refine_tracks};
use radlab_core::transfer::{
    ScanTiming, TransferConfig, transfer_scan, transfer_scan_nearest_frame,
};

/// A box on a straight or curved truth path: position, yaw at time t_s.
type Truth = dyn Fn(f64) -> (f64, f64, f64);

fn track_from(truth: &Truth, id: &str, t0_s: f64, t1_s: f64, score: f64) -> TrackInput {
    let mut boxes = Vec::new();
    let mut t = t0_s;
    while t <= t1_s + 1e-9 {
        let (x, y, yaw) = truth(t);
        boxes.push(TrackBox {
            t_us: (t * 1e6).round() as i64,
            x,
            y,
            z: 0.8,
            yaw_rad: yaw,
            l: 4.5,
            w: 1.9,
            h: 1.6,
            score,
            velocity_enu_mps: None,
        });
        t += 0.1;
    }
    TrackInput {
        track_id: id.into(),
        class: "Car".into(),
        boxes,
    }
}

fn add_noise(track: &mut TrackInput, rng: &mut ChaCha8Rng, sigma_xy: f64, sigma_yaw: f64) {
    let n = Normal::new(0.0, 1.0).unwrap();
    for b in &mut track.boxes {
        b.x += sigma_xy * n.sample(rng);
        b.y += sigma_xy * n.sample(rng);
        b.yaw_rad = wrap_angle(b.yaw_rad + sigma_yaw * n.sample(rng));
    }
}

fn straight(x0: f64, y0: f64, yaw: f64, v: f64) -> impl Fn(f64) -> (f64, f64, f64) {
    move |t| (x0 + v * t * yaw.cos(), y0 + v * t * yaw.sin(), yaw)
}

#[test]
fn static_jitter_is_removed() {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let truth = straight(12.0, -5.0, 0.7, 0.0);
    let mut t = track_from(&truth, "static", 0.0, 10.0, 0.9);
    // Planar RMS spread 0.43 m (the paper's before figure): 0.43/√2 per axis.
    add_noise(&mut t, &mut rng, 0.43 / 2f64.sqrt(), 0.1);
    let rms = |pts: &[(f64, f64)]| {
        let n = pts.len() as f64;
        let (mx, my) = pts
            .iter()
            .fold((0.0, 0.0), |a, p| (a.0 + p.0 / n, a.1 + p.1 / n));
        (pts.iter()
            .map(|p| (p.0 - mx).powi(2) + (p.1 - my).powi(2))
            .sum::<f64>()
            / n)
            .sqrt()
    };
    let before: Vec<(f64, f64)> = t.boxes.iter().map(|b| (b.x, b.y)).collect();
    let r = refine_track(&t, &RefineConfig::default()).unwrap();
    let after: Vec<(f64, f64)> = t
        .boxes
        .iter()
        .map(|b| {
            let c = r.box_at(b.t_us).unwrap().centre_enu();
            (c.x, c.y)
        })
        .collect();
    let (rb, ra) = (rms(&before), rms(&after));
    let speed_max = t
        .boxes
        .iter()
        .map(|b| r.box_at(b.t_us).unwrap().velocity_enu_mps.norm())
        .fold(0.0, f64::max);
    println!(
        "static jitter: planar RMS spread about the mean centre {rb:.3} m -> {ra:.3} m (paper 0.43 -> 0.04); max fitted speed {speed_max:.3} m/s; GN iterations {}",
        r.iterations
    );
    assert!((rb - 0.43).abs() < 0.06, "{rb}");
    assert!(r.is_static);
    assert!(ra < 0.08, "{ra}");
    println!(
        "static jitter: refined score {:.2} (keep {})",
        r.score, r.keep
    );
}

#[test]
fn heading_flips_do_not_bend_or_turn_the_fit() {
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    let truth = straight(0.0, 0.0, 0.3, 12.0);
    let mut t = track_from(&truth, "flip", 0.0, 6.0, 0.9);
    add_noise(&mut t, &mut rng, 0.1, 0.02);
    // Boxes 20..26 flipped by π, then 26..28 sideways (a tracker's
    // interpolation of the flip back), and 45 flipped alone.
    for i in (20..26).chain([45]) {
        t.boxes[i].yaw_rad = wrap_angle(t.boxes[i].yaw_rad + std::f64::consts::PI);
    }
    for i in 26..28 {
        t.boxes[i].yaw_rad = wrap_angle(t.boxes[i].yaw_rad + std::f64::consts::FRAC_PI_2);
    }
    let r = refine_track(&t, &RefineConfig::default()).unwrap();
    let mut max_yaw: f64 = 0.0;
    let mut max_lat: f64 = 0.0;
    for b in &t.boxes {
        let s = r.box_at(b.t_us).unwrap();
        let (x, y, yaw) = truth(b.t_us as f64 * 1e-6);
        max_yaw = max_yaw.max(wrap_angle(s.yaw_enu_rad() - yaw).abs());
        let c = s.centre_enu();
        max_lat = max_lat.max((-(c.x - x) * yaw.sin() + (c.y - y) * yaw.cos()).abs());
    }
    println!(
        "heading flips: {} boxes turned by pi, {} outliers down-weighted; fit max heading error {:.2} deg, max lateral error {:.3} m",
        r.flips_resolved,
        r.outliers,
        max_yaw.to_degrees(),
        max_lat
    );
    assert_eq!(r.flips_resolved, 7);
    assert!(max_yaw.to_degrees() < 3.0, "{}", max_yaw.to_degrees());
    assert!(max_lat < 0.15, "{max_lat}");
}

#[test]
fn lateral_jump_is_removed() {
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let truth = straight(5.0, 3.0, -1.2, 20.0);
    let mut t = track_from(&truth, "jump", 0.0, 5.0, 0.9);
    add_noise(&mut t, &mut rng, 0.1, 0.02);
    let yaw = -1.2f64;
    for i in [25usize, 26] {
        t.boxes[i].x += -1.2 * yaw.sin();
        t.boxes[i].y += 1.2 * yaw.cos();
    }
    let r = refine_track(&t, &RefineConfig::default()).unwrap();
    let lat = |i: usize| {
        let b = &t.boxes[i];
        let c = r.box_at(b.t_us).unwrap().centre_enu();
        let (x, y, _) = truth(b.t_us as f64 * 1e-6);
        -(c.x - x) * yaw.sin() + (c.y - y) * yaw.cos()
    };
    let worst = (0..t.boxes.len()).map(|i| lat(i).abs()).fold(0.0, f64::max);
    println!(
        "lateral jump: 1.2 m jump on 2 boxes -> fitted lateral offset there {:.3} / {:.3} m, worst over the track {worst:.3} m, {} outliers",
        lat(25),
        lat(26),
        r.outliers
    );
    assert!(worst < 0.15, "{worst}");
    assert!(r.outliers >= 2);
}

#[test]
fn fragments_are_merged_and_neighbours_are_not() {
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    let truth = straight(-40.0, 10.0, 0.1, 15.0);
    let mut a = track_from(&truth, "frag-a", 0.0, 4.0, 0.9);
    let mut b = track_from(&truth, "frag-b", 6.39, 10.0, 0.9);
    // A car in the next lane (3.5 m over), same speed, its own track.
    let lane = straight(
        -40.0 - 3.5 * 0.1f64.sin(),
        10.0 + 3.5 * 0.1f64.cos(),
        0.1,
        15.0,
    );
    let mut c = track_from(&lane, "neighbour", 0.0, 10.0, 0.9);
    // An oncoming car fragment that must not join.
    let mut d = track_from(
        &straight(100.0, 3.0, 0.1 + std::f64::consts::PI, 20.0),
        "oncoming",
        4.5,
        8.0,
        0.9,
    );
    for t in [&mut a, &mut b, &mut c, &mut d] {
        add_noise(t, &mut rng, 0.1, 0.02);
    }
    let (out, errs) = refine_tracks(&[a, b, c, d], &RefineConfig::default());
    assert!(errs.is_empty());
    let merged = out
        .iter()
        .find(|t| t.merged_from.len() > 1)
        .expect("no merge");
    let mut gap_err: f64 = 0.0;
    let mut t_us = 4_000_000;
    while t_us <= 6_390_000 {
        let s = merged.trajectory.box_at_unbounded(t_us).centre_enu();
        let (x, y, _) = truth(t_us as f64 * 1e-6);
        gap_err = gap_err.max((s.x - x).hypot(s.y - y));
        t_us += 100_000;
    }
    println!(
        "fragments: 4 input tracks -> {} refined; merged {:?} across a 2.39 s gap (max centre error inside the gap {gap_err:.3} m)",
        out.len(),
        merged.merged_from
    );
    assert_eq!(out.len(), 3);
    assert_eq!(
        merged.merged_from,
        vec!["frag-a".to_string(), "frag-b".to_string()]
    );
    assert!(gap_err < 0.5, "{gap_err}");
}

#[test]
fn score_refinement_keeps_feasible_and_drops_misaligned() {
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let truth = straight(0.0, 0.0, 1.0, 10.0);
    let mut low = track_from(&truth, "low", 0.0, 3.0, 0.4);
    add_noise(&mut low, &mut rng, 0.08, 0.02);
    let mut bad = track_from(&truth, "bad", 0.0, 3.0, 0.95);
    add_noise(&mut bad, &mut rng, 0.9, 0.4);
    let cfg = RefineConfig::default();
    let rl = refine_track(&low, &cfg).unwrap();
    let rb = refine_track(&bad, &cfg).unwrap();
    println!(
        "score: consistent track 0.40 -> {:.2} (keep {}), misaligned track 0.95 -> {:.2} (keep {}); threshold {}",
        rl.score, rl.keep, rb.score, rb.keep, cfg.score_threshold
    );
    assert!(rl.keep && !rb.keep);
    let strict = RefineConfig {
        score_threshold: 0.95,
        ..cfg
    };
    assert!(!refine_track(&low, &strict).unwrap().keep);
}

#[test]
fn turning_car_is_followed() {
    let mut rng = ChaCha8Rng::seed_from_u64(6);
    // Circle of radius 25 m at 8 m/s (yaw rate 0.32 rad/s).
    let (r0, v) = (25.0f64, 8.0f64);
    let truth = move |t: f64| {
        let a = v / r0 * t;
        (r0 * a.sin(), r0 * (1.0 - a.cos()), a)
    };
    let mut t = track_from(&truth, "turn", 0.0, 8.0, 0.9);
    add_noise(&mut t, &mut rng, 0.1, 0.03);
    let r = refine_track(&t, &RefineConfig::default()).unwrap();
    let mut max_e: f64 = 0.0;
    let mut max_yaw: f64 = 0.0;
    for k in 0..=160 {
        let t_us = k * 50_000;
        let s = r.box_at(t_us).unwrap();
        let (x, y, yaw) = truth(t_us as f64 * 1e-6);
        max_e = max_e.max((s.centre_enu().x - x).hypot(s.centre_enu().y - y));
        max_yaw = max_yaw.max(wrap_angle(s.yaw_enu_rad() - yaw).abs());
    }
    println!(
        "turn: max centre error {max_e:.3} m, max heading error {:.2} deg, flips {}",
        max_yaw.to_degrees(),
        r.flips_resolved
    );
    assert_eq!(r.flips_resolved, 0);
    assert!(max_e < 0.2 && max_yaw.to_degrees() < 3.0);
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    if v.is_empty() {
        f64::NAN
    } else {
        v[v.len() / 2]
    }
}

fn percentile(mut v: Vec<f64>, p: f64) -> f64 {
    v.sort_by(f64::total_cmp);
    if v.is_empty() {
        f64::NAN
    } else {
        v[((v.len() - 1) as f64 * p).round() as usize]
    }
}

/// Highway drive: the simulator's truth lidar boxes (labels_detection +
/// lidar poses) with noise, refined and transferred, against
/// groundtruth/radar_boxes.json (truth at t*).
#[test]
fn highway_transfer_matches_truth_at_t_star() {
    let cfg = SimConfig {
        scenario: Scenario::Highway,
        seconds: 8.0,
        // RADLAB_HIGHWAY_SEED picks another drive (default 11).
        seed: std::env::var("RADLAB_HIGHWAY_SEED")
            .ok()
            .and_then(|s| s.parse().ok())
            .unwrap_or(11),
        tiny_lidar: true,
        ..SimConfig::default()
    };
    let mut sink = MemorySink::default();
    simulate(&cfg, &mut sink).unwrap();
    let f = &sink.files;
    let text = |p: &str| std::str::from_utf8(&f[p]).unwrap().to_string();
    let lidar_poses =
        PoseTrack::parse(&text("applanix/lidar_poses.csv"), "lidar_poses.csv").unwrap();
    let radar_poses =
        PoseTrack::parse(&text("applanix/radar_poses.csv"), "radar_poses.csv").unwrap();
    let T_radar_lidar: Isometry3<f64> =
        calib::parse_transform_txt(&text("calib/T_radar_lidar.txt"), "T_radar_lidar").unwrap();

    // Tracks from the truth labels with noise: σ 0.2 m per axis, 0.05 rad
    // heading, 3 % of boxes flipped by π, 2 % jumped 1.2 m sideways.
    let mut rng = ChaCha8Rng::seed_from_u64(99);
    let n = Normal::new(0.0, 1.0).unwrap();
    let mut by_id: BTreeMap<String, TrackInput> = BTreeMap::new();
    let (mut n_boxes, mut n_flip, mut n_jump) = (0, 0, 0);
    for (path, bytes) in f.range("labels_detection/".to_string().."labels_detection0".to_string()) {
        let t_us: i64 = path
            .trim_start_matches("labels_detection/")
            .trim_end_matches(".txt")
            .parse()
            .unwrap();
        let pose = lidar_poses.interpolate(t_us).unwrap();
        for l in parse_label_file(std::str::from_utf8(bytes).unwrap(), path).unwrap() {
            let mut b = TrackBox::from_boreas_lidar_label(&l, &pose.T_enu_sensor, t_us);
            b.x += 0.2 * n.sample(&mut rng);
            b.y += 0.2 * n.sample(&mut rng);
            b.yaw_rad += 0.05 * n.sample(&mut rng);
            b.score = 0.9;
            let u: f64 = rng.random();
            if u < 0.03 {
                b.yaw_rad = wrap_angle(b.yaw_rad + std::f64::consts::PI);
                n_flip += 1;
            } else if u < 0.05 {
                b.x += -1.2 * b.yaw_rad.sin();
                b.y += 1.2 * b.yaw_rad.cos();
                n_jump += 1;
            }
            n_boxes += 1;
            by_id
                .entry(l.uuid.clone())
                .or_insert_with(|| TrackInput {
                    track_id: l.uuid.clone(),
                    class: l.class.clone(),
                    boxes: Vec::new(),
                })
                .boxes
                .push(b);
        }
    }
    let inputs: Vec<TrackInput> = by_id.into_values().collect();
    let rcfg = RefineConfig {
        merge_max_gap_us: 0, // truth uuids: nothing to merge
        ..RefineConfig::default()
    };
    let (refined, errs) = refine_tracks(&inputs, &rcfg);
    assert!(errs.is_empty(), "{errs:?}");
    let kept = refined.iter().filter(|t| t.keep).count();
    let flips: usize = refined.iter().map(|t| t.flips_resolved).sum();

    let truth =
        LabelDocument::from_json_slice(&f["groundtruth/radar_boxes.json"], "radar_boxes.json")
            .unwrap();
    let truth_by_scan: HashMap<i64, _> = truth.scans.iter().map(|s| (s.timestamp_us, s)).collect();
    let tcfg = TransferConfig::default();
    let tcfg_fp = TransferConfig {
        fixed_point_iterations: 3,
        ..TransferConfig::default()
    };
    let (mut ours, mut ours_fp, mut near, mut dt_star) =
        (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    let (mut ours_all, mut near_all) = (Vec::new(), Vec::new());
    let mut n_scans = 0;
    let mut speed_max: f64 = 0.0;
    for (path, bytes) in f.range("radar/".to_string().."radar0".to_string()) {
        let scan = decode_radar_png(bytes, path, &RadarDecodeOptions::default()).unwrap();
        let az: Vec<f64> = (0..scan.num_azimuths())
            .map(|i| scan.azimuth_rad(i))
            .collect();
        let timing = ScanTiming::new(&scan.timestamps_us, &az).unwrap();
        let ts = scan.timestamp_us();
        let Some(tr) = truth_by_scan.get(&ts) else {
            continue;
        };
        n_scans += 1;
        let res = transfer_scan(&timing, &radar_poses, &refined, &tcfg);
        let res_fp = transfer_scan(&timing, &radar_poses, &refined, &tcfg_fp);
        let base = transfer_scan_nearest_frame(ts, &lidar_poses, &T_radar_lidar, &refined, &tcfg);
        for tb in &tr.boxes {
            let speed = tb.vx.unwrap().hypot(tb.vy.unwrap());
            let find = |v: &Vec<radlab_core::labels::LabelBox>| {
                v.iter()
                    .find(|b| b.track_id == tb.track_id)
                    .map(|b| ((b.x - tb.x).hypot(b.y - tb.y), b.t_us.unwrap()))
            };
            let (Some((e, t_star)), Some((eb, _)), Some((efp, _))) =
                (find(&res.boxes), find(&base.boxes), find(&res_fp.boxes))
            else {
                continue;
            };
            ours_all.push(e);
            near_all.push(eb);
            if speed >= 25.0 {
                speed_max = speed_max.max(speed);
                ours.push(e);
                ours_fp.push(efp);
                near.push(eb);
                dt_star.push((t_star - tb.t_us.unwrap()).abs() as f64 * 1e-3);
            }
        }
    }
    println!(
        "highway {} s (seed {}): {} boxes in {} tracks ({} flipped, {} jumped 1.2 m, noise 0.2 m / 0.05 rad); {} flips resolved; {} of {} tracks kept (score >= 0.8); {} radar scans",
        cfg.seconds,
        cfg.seed,
        n_boxes,
        inputs.len(),
        n_flip,
        n_jump,
        flips,
        kept,
        refined.len(),
        n_scans
    );
    println!(
        "targets >= 25 m/s (up to {speed_max:.1} m/s), {} matched radar boxes: median centre error ours {:.3} m (p90 {:.3}), with 3 fixed-point iterations {:.3} m, nearest-frame baseline {:.3} m (p90 {:.3}); median |t* - truth t*| {:.2} ms",
        ours.len(),
        median(ours.clone()),
        percentile(ours.clone(), 0.9),
        median(ours_fp.clone()),
        median(near.clone()),
        percentile(near.clone(), 0.9),
        median(dt_star.clone())
    );
    println!(
        "all speeds, {} matched boxes: median ours {:.3} m, nearest-frame {:.3} m",
        ours_all.len(),
        median(ours_all.clone()),
        median(near_all.clone())
    );
    assert!(ours.len() >= 30, "{}", ours.len());
    assert!(median(ours.clone()) <= 0.3, "{}", median(ours));
    assert!(median(near.clone()) > 2.0 * median(ours.clone()));
}
