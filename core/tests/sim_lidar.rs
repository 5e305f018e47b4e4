//! Lidar model checks: rolling shutter, ground height, vehicle points inside
//! their true boxes at the points' own times, and detector-view statistics.

use std::collections::BTreeMap;

use nalgebra::Point3;
use radlab_core::boreas::{labels, lidar};
use radlab_core::sim::frames::Rig;
use radlab_core::sim::world::World;
use radlab_core::sim::{MemorySink, Scenario, SimConfig, simulate};

fn run(scenario: Scenario, seconds: f64, tiny: bool, seed: u64) -> (SimConfig, MemorySink) {
    let cfg = SimConfig {
        scenario,
        seconds,
        seed,
        tiny_lidar: tiny,
        ..SimConfig::default()
    };
    let mut sink = MemorySink::default();
    simulate(&cfg, &mut sink).unwrap();
    (cfg, sink)
}

fn frames(sink: &MemorySink) -> Vec<(i64, Vec<lidar::LidarPoint>)> {
    sink.files
        .iter()
        .filter(|(k, _)| k.starts_with("lidar/"))
        .map(|(k, v)| {
            (
                k[6..k.len() - 4].parse().unwrap(),
                lidar::decode_lidar_bin(v, k).unwrap(),
            )
        })
        .collect()
}

#[test]
fn rolling_shutter_ground_and_vehicle_points_are_consistent() {
    let (cfg, sink) = run(Scenario::Highway, 0.35, false, 8);
    let world = World::build(cfg.scenario, cfg.seconds, cfg.seed);
    let rig = Rig::default();
    let fr = frames(&sink);
    assert_eq!(fr.len(), 2);
    let (t_us, pts) = &fr[0];
    eprintln!("full frame: {} points, {} bytes", pts.len(), pts.len() * 24);
    assert!(pts.len() > 100_000);
    let ids: std::collections::BTreeSet<u32> = pts.iter().map(|p| p.laser_id as u32).collect();
    assert_eq!(ids.len(), 128);
    let (tmin, tmax) = pts.iter().fold((f32::MAX, f32::MIN), |a, p| {
        (a.0.min(p.t_s), a.1.max(p.t_s))
    });
    assert!(
        tmin < -0.049 && tmax > 0.049 && tmin >= -0.05 && tmax <= 0.05,
        "{tmin} {tmax}"
    );
    // Ground: the lidar is 1.60 + 0.316 m above the road.
    let mut ground: Vec<f32> = pts
        .iter()
        .filter(|p| p.laser_id < 20.0 && (p.x * p.x + p.y * p.y).sqrt() < 12.0)
        .map(|p| p.z)
        .collect();
    ground.sort_by(f32::total_cmp);
    let gz = ground[ground.len() / 2];
    eprintln!("median z of near low-beam points {gz:.3} m (lidar 1.916 m above ground)");
    assert!((gz + 1.916).abs() < 0.03);
    // Each point, taken to ENU with the lidar pose at the point's own time,
    // lies on a surface that exists at that time; vehicle points lie in
    // their box at that time. Count per vehicle and compare with the labels.
    let start = cfg.start_time_us;
    let mut counts: BTreeMap<String, u32> = BTreeMap::new();
    for p in pts {
        let t = (t_us - start) as f64 * 1e-6 + p.t_s as f64;
        let pose = rig.t_enu_sensor(&world.ego, t, &rig.t_applanix_lidar);
        let q = pose * Point3::new(p.x as f64, p.y as f64, p.z as f64);
        for v in &world.vehicles {
            let st = v.state(t);
            let d = q.coords.xy() - st.xy_m;
            if d.norm() > v.length_m {
                continue;
            }
            let (s, c) = st.yaw_rad.sin_cos();
            let (u, w) = (c * d.x + s * d.y, -s * d.x + c * d.y);
            if u.abs() < v.length_m / 2.0 + 0.1
                && w.abs() < v.width_m / 2.0 + 0.1
                && q.z > -0.1
                && q.z < v.height_m + 0.1
            {
                *counts.entry(v.uuid.clone()).or_default() += 1;
            }
        }
    }
    let labels = labels::parse_label_file(
        std::str::from_utf8(&sink.files[&format!("labels_detection/{t_us}.txt")]).unwrap(),
        "labels",
    )
    .unwrap();
    assert!(!labels.is_empty());
    // Per vehicle: no extra points, at most the dropouts missing (1.5 %,
    // binomial); over all vehicles the kept fraction is 1 − 1.5 %.
    let (mut sum_in, mut sum_expected) = (0.0, 0.0);
    for l in &labels {
        let n = counts.get(&l.uuid).copied().unwrap_or(0) as f64;
        let expected = l.num_points.unwrap() as f64;
        let sigma = (expected * 0.015 * 0.985).sqrt();
        assert!(
            n <= expected + 2.0 && n >= expected * 0.985 - 5.0 * sigma - 2.0,
            "{}: {n} points in box vs numPoints {expected}",
            l.uuid
        );
        sum_in += n;
        sum_expected += expected;
    }
    assert!(
        (sum_in / sum_expected - 0.985).abs() < 0.01,
        "{sum_in} of {sum_expected}"
    );
    eprintln!(
        "{} labelled vehicles: points in the true boxes at their own times match numPoints",
        labels.len()
    );
}

#[test]
fn tiny_mode_writes_small_files_with_the_same_truth() {
    let (_, tiny) = run(Scenario::Urban, 0.35, true, 9);
    let (_, full) = run(Scenario::Urban, 0.35, false, 9);
    for (k, v) in &tiny.files {
        if k.starts_with("lidar/") {
            let pts = lidar::decode_lidar_bin(v, k).unwrap();
            let ids: std::collections::BTreeSet<u32> =
                pts.iter().map(|p| p.laser_id as u32).collect();
            assert!(
                ids.len() <= 8 && pts.len() <= 8 * 258,
                "{} points",
                pts.len()
            );
            assert!(v.len() < full.files[k].len() / 50);
        } else if k != "groundtruth/simulation.json" {
            assert_eq!(v, &full.files[k], "{k} must not depend on tiny_lidar");
        }
    }
}

#[test]
fn detector_views_are_noisy_incomplete_and_scored_by_quality() {
    let (_, sink) = run(Scenario::Mixed, 3.0, true, 10);
    let mut by_view: BTreeMap<String, Vec<labels::BoreasLabel>> = BTreeMap::new();
    let mut truth: BTreeMap<String, Vec<labels::BoreasLabel>> = BTreeMap::new();
    for (k, v) in &sink.files {
        let parse = || labels::parse_label_file(std::str::from_utf8(v).unwrap(), k).unwrap();
        if let Some(rest) = k.strip_prefix("detections/") {
            let (view, file) = rest.split_once('/').unwrap();
            by_view
                .entry(view.to_string())
                .or_default()
                .extend(parse().into_iter().map(|mut l| {
                    l.uuid = format!("{file}|{}", l.uuid);
                    l
                }));
        } else if let Some(file) = k.strip_prefix("labels_detection/") {
            truth.insert(file.to_string(), parse());
        }
    }
    assert_eq!(by_view.len(), 12);
    let n_truth: usize = truth.values().map(|v| v.len()).sum();
    let (mut flips, mut fps, mut total) = (0, 0, 0);
    let (mut good_scores, mut bad_scores) = (Vec::new(), Vec::new());
    for (view, dets) in &by_view {
        for d in dets {
            let (file, id) = d.uuid.split_once('|').unwrap();
            total += 1;
            if id.starts_with("fp-") {
                fps += 1;
                bad_scores.push(d.score.unwrap());
                continue;
            }
            let Some(t) = truth[file].iter().min_by(|a, b| {
                ((a.x - d.x).hypot(a.y - d.y)).total_cmp(&(b.x - d.x).hypot(b.y - d.y))
            }) else {
                continue;
            };
            let err = (t.x - d.x).hypot(t.y - d.y);
            let dyaw = radlab_core::sim::traj::wrap_pi(t.rotation_z - d.rotation_z).abs();
            if dyaw > 2.5 {
                flips += 1;
            }
            if err < 0.2 {
                good_scores.push(d.score.unwrap())
            } else if err > 0.6 {
                bad_scores.push(d.score.unwrap())
            }
        }
        let _ = view;
    }
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len().max(1) as f64;
    eprintln!(
        "detections: {total} over 12 views vs {n_truth} truth boxes x 12; {fps} false positives, {flips} heading flips; mean score {:.2} (err < 0.2 m) vs {:.2} (err > 0.6 m or false positive)",
        mean(&good_scores),
        mean(&bad_scores)
    );
    assert!(fps > 0 && flips > 0);
    assert!(mean(&good_scores) > mean(&bad_scores) + 0.1);
    let a = &by_view["pvrcnn-anchor_sweeps1_tta0"];
    let b = &by_view["pvrcnn-center_sweeps4_tta1"];
    assert_ne!(a.len(), 0);
    assert!(a.iter().zip(b).any(|(x, y)| x.x != y.x), "views differ");
}

#[test]
fn box_headings_follow_the_label_conventions() {
    let (_, sink) = run(Scenario::Highway, 1.2, true, 12);
    // Lidar boxes: length axis (cos yaw, −sin yaw) (pyboreas), velocity in lidar axes.
    let lidar_doc = radlab_core::labels::LabelDocument::from_json_slice(
        &sink.files["groundtruth/lidar_boxes.json"],
        "lidar_boxes.json",
    )
    .unwrap();
    let radar_doc = radlab_core::labels::LabelDocument::from_json_slice(
        &sink.files["groundtruth/radar_boxes.json"],
        "radar_boxes.json",
    )
    .unwrap();
    let mut checked = 0;
    for (doc, lidar_convention) in [(&lidar_doc, true), (&radar_doc, false)] {
        for scan in &doc.scans {
            for b in &scan.boxes {
                let (vx, vy) = (b.vx.unwrap(), b.vy.unwrap());
                let speed = vx.hypot(vy);
                if speed < 3.0 {
                    continue;
                }
                let axis = if lidar_convention {
                    (b.yaw.cos(), -b.yaw.sin())
                } else {
                    (b.yaw.cos(), b.yaw.sin())
                };
                let c = (axis.0 * vx + axis.1 * vy) / speed;
                assert!(
                    c > 0.95,
                    "heading and velocity disagree ({c}) in {}",
                    if lidar_convention { "lidar" } else { "radar" }
                );
                checked += 1;
            }
        }
    }
    // The same boxes in labels_detection/ use the same yaw as lidar_boxes.json.
    let first = &lidar_doc.scans[0];
    let file = labels::parse_label_file(
        std::str::from_utf8(&sink.files[&format!("labels_detection/{}.txt", first.timestamp_us)])
            .unwrap(),
        "l",
    )
    .unwrap();
    for l in &file {
        let b = first
            .boxes
            .iter()
            .find(|b| b.track_id.as_deref() == Some(l.uuid.as_str()))
            .unwrap();
        assert!((b.yaw - l.rotation_z).abs() < 1e-9 && (b.x - l.x).abs() < 1e-9);
    }
    assert!(checked > 50, "{checked}");
}
