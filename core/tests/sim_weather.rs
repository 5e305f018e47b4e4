//! Weather in the simulator (issue 15).
//!
//! Clear weather is the simulator as it was: a few short clear drives hash
//! to the values recorded before weather existed. Fog and dust, against
//! clear weather with the same seed: the same truth, far vehicles' lidar
//! points and detector-view boxes gone, spurious returns in the air, the
//! radar nearly unchanged, every drive deterministic.
//!
//! The figures of docs/benchmarks.md (20 s mixed drive, three weathers):
//! `cargo test -p radlab-core --test integration -- sim_weather:: --ignored --nocapture`.

use std::collections::{BTreeMap, BTreeSet};

use nalgebra::{Point3, Vector2};
use radlab_core::boreas::{labels as boreas_labels, lidar as boreas_lidar, radar};
use radlab_core::labels::LabelDocument;
use radlab_core::sim::frames::Rig;
use radlab_core::sim::world::World;
use radlab_core::sim::{MemorySink, Scenario, SimConfig, Weather, lidar, simulate, truth};

/// FNV-1a (64 bit) over every file's path and bytes in path order: a
/// fixed, toolchain-independent fingerprint of a whole drive.
fn fingerprint(sink: &MemorySink) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for (path, bytes) in &sink.files {
        for b in path.as_bytes().iter().chain([0u8].iter()).chain(bytes) {
            h ^= u64::from(*b);
            h = h.wrapping_mul(0x0000_0100_0000_01b3);
        }
    }
    h
}

fn drive(cfg: &SimConfig) -> MemorySink {
    let mut sink = MemorySink::default();
    simulate(cfg, &mut sink).unwrap();
    sink
}

/// The clear drives whose bytes must not change, with their fingerprints
/// recorded on commit 2017018 (before `Weather` existed).
fn clear_goldens() -> Vec<(SimConfig, u64)> {
    let cfg = |scenario: Scenario, seconds: f64, seed: u64, tiny_lidar: bool| SimConfig {
        scenario,
        seconds,
        seed,
        tiny_lidar,
        ..SimConfig::default()
    };
    vec![
        (cfg(Scenario::Mixed, 1.6, 5, true), 0x1dc5_2f84_d7b3_97f9),
        (cfg(Scenario::Highway, 1.2, 3, true), 0x252d_19f1_527a_d665),
        (cfg(Scenario::Urban, 0.35, 9, false), 0x72de_b916_405d_7abe),
        (cfg(Scenario::Highway, 0.6, 8, false), 0xb15c_fcfd_7c96_b209),
    ]
}

#[test]
fn clear_drives_are_byte_identical_to_before_weather() {
    let mut wrong = Vec::new();
    for (cfg, expected) in clear_goldens() {
        let got = fingerprint(&drive(&cfg));
        eprintln!(
            "{} {} s seed {} tiny {}: fingerprint {got:#018x}",
            cfg.scenario, cfg.seconds, cfg.seed, cfg.tiny_lidar
        );
        if got != expected {
            wrong.push(format!("{cfg:?}: {got:#018x} != {expected:#018x}"));
        }
    }
    assert!(wrong.is_empty(), "{wrong:#?}");
}

// ---------------------------------------------------------------------
// Fog and dust against clear weather, same seed and scenario.

fn config(
    weather: Weather,
    scenario: Scenario,
    seconds: f64,
    seed: u64,
    tiny_lidar: bool,
) -> SimConfig {
    SimConfig {
        scenario,
        seconds,
        seed,
        tiny_lidar,
        weather,
        ..SimConfig::default()
    }
}

fn lidar_doc(sink: &MemorySink) -> LabelDocument {
    LabelDocument::from_json_slice(
        &sink.files["groundtruth/lidar_boxes.json"],
        "lidar_boxes.json",
    )
    .unwrap()
}

/// Range bands of the figures, m (centre distance from the lidar).
const BANDS: [(f64, f64); 4] = [
    (0.0, 20.0),
    (20.0, 40.0),
    (40.0, 60.0),
    (60.0, f64::INFINITY),
];

fn band_of(range_m: f64) -> usize {
    BANDS
        .iter()
        .position(|&(lo, hi)| range_m >= lo && range_m < hi)
        .unwrap_or(BANDS.len() - 1)
}

/// Per range band: (truth vehicles over all frames, of those with at least
/// one detector-view box, detector-view boxes on them over the 12 views).
/// A view's box is on a truth vehicle when it is not a false positive
/// (`fp-`) and its centre is within 2 m of the vehicle's, nearest first.
fn detector_view_coverage(sink: &MemorySink) -> [(usize, usize, usize); 4] {
    let doc = lidar_doc(sink);
    let mut out = [(0, 0, 0); 4];
    let mut dets: BTreeMap<i64, Vec<boreas_labels::BoreasLabel>> = BTreeMap::new();
    for (k, v) in &sink.files {
        if let Some(rest) = k.strip_prefix("detections/") {
            let (_, file) = rest.split_once('/').unwrap();
            let t: i64 = file.strip_suffix(".txt").unwrap().parse().unwrap();
            let boxes =
                boreas_labels::parse_label_file(std::str::from_utf8(v).unwrap(), k).unwrap();
            dets.entry(t)
                .or_default()
                .extend(boxes.into_iter().filter(|b| !b.uuid.starts_with("fp-")));
        }
    }
    for scan in &doc.scans {
        let frame_dets = dets
            .get(&scan.timestamp_us)
            .map(Vec::as_slice)
            .unwrap_or(&[]);
        let mut hits = vec![0usize; scan.boxes.len()];
        for d in frame_dets {
            let nearest = scan
                .boxes
                .iter()
                .enumerate()
                .map(|(i, b)| (i, (b.x - d.x).hypot(b.y - d.y)))
                .min_by(|a, b| a.1.total_cmp(&b.1));
            if let Some((i, dist)) = nearest
                && dist < 2.0
            {
                hits[i] += 1;
            }
        }
        for (b, n) in scan.boxes.iter().zip(hits) {
            let band = band_of(b.x.hypot(b.y));
            out[band].0 += 1;
            out[band].1 += usize::from(n > 0);
            out[band].2 += n;
        }
    }
    out
}

/// The truth files: every groundtruth/ document but simulation.json (which
/// records the config, weather included) and labels_detection/.
fn truth_files(sink: &MemorySink) -> BTreeMap<&str, &[u8]> {
    sink.files
        .iter()
        .filter(|(k, _)| {
            (k.starts_with("groundtruth/") && *k != "groundtruth/simulation.json")
                || k.starts_with("labels_detection/")
        })
        .map(|(k, v)| (k.as_str(), v.as_slice()))
        .collect()
}

#[test]
fn truth_is_the_same_vehicles_in_every_weather() {
    let clear = drive(&config(Weather::Clear, Scenario::Mixed, 3.0, 21, true));
    let clear_truth = truth_files(&clear);
    let ids = |s: &MemorySink| -> Vec<BTreeSet<String>> {
        lidar_doc(s)
            .scans
            .iter()
            .map(|f| {
                f.boxes
                    .iter()
                    .map(|b| b.track_id.clone().unwrap())
                    .collect()
            })
            .collect()
    };
    let clear_ids = ids(&clear);
    let boxes: usize = clear_ids.iter().map(BTreeSet::len).sum();
    assert!(clear_ids.len() >= 25 && boxes > 200, "{boxes} truth boxes");
    for weather in [Weather::Fog, Weather::Dust] {
        let s = drive(&config(weather, Scenario::Mixed, 3.0, 21, true));
        // The same vehicles in every frame, and the very same truth bytes
        // (boxes, numPoints on the clear pattern, radar boxes at t*).
        assert_eq!(ids(&s), clear_ids, "{weather}");
        let t = truth_files(&s);
        assert_eq!(t.len(), clear_truth.len());
        for (k, v) in &clear_truth {
            assert!(t[k] == *v, "{k} differs in {weather}");
        }
        // The sensor data do differ.
        let lidar_same = clear
            .files
            .iter()
            .filter(|(k, _)| k.starts_with("lidar/"))
            .all(|(k, v)| &s.files[k] == v);
        assert!(!lidar_same, "{weather} must change the lidar");
        // The weather is recorded.
        let meta: serde_json::Value = serde_json::from_slice(&s.files["radlab_meta.json"]).unwrap();
        assert_eq!(meta["weather"], weather.as_str());
        assert_eq!(meta["route"], "sim-mixed");
        let sim: serde_json::Value =
            serde_json::from_slice(&s.files["groundtruth/simulation.json"]).unwrap();
        assert_eq!(sim["weather"], weather.as_str());
    }
    let meta: serde_json::Value = serde_json::from_slice(&clear.files["radlab_meta.json"]).unwrap();
    assert_eq!(meta["weather"], "clear");
}

/// Per frame, per truth vehicle: (range, truth count, observed count) from
/// the lidar renderer itself.
fn vehicle_counts(
    weather: Weather,
    scenario: Scenario,
    seed: u64,
    frames: u64,
) -> Vec<(f64, u32, u32)> {
    let cfg = config(weather, scenario, 0.1 * frames as f64 + 0.2, seed, true);
    let world = World::build(cfg.scenario, cfg.seconds, cfg.seed);
    let rig = Rig::default();
    let mut frame = lidar::RenderedFrame::default();
    let mut out = Vec::new();
    for n in 0..frames {
        let t_mid_us = cfg.start_time_us + 137_000 + n as i64 * lidar::FRAME_PERIOD_US;
        lidar::render_frame(
            &world,
            &rig,
            cfg.seed,
            n,
            t_mid_us,
            cfg.start_time_us,
            true,
            weather,
            &mut frame,
        );
        let t_s = (t_mid_us - cfg.start_time_us) as f64 * 1e-6;
        for (i, l) in truth::lidar_boxes(&world, &rig, t_s, &frame.vehicle_points) {
            let n_truth = l.num_points.unwrap();
            if n_truth > 0 {
                out.push((l.x.hypot(l.y), n_truth, frame.observed_points(i)));
            }
        }
    }
    out
}

#[test]
fn fog_thins_far_vehicles_far_more_than_near_ones() {
    let sum = |v: &[(f64, u32, u32)], lo: f64, hi: f64| {
        v.iter()
            .filter(|c| c.0 >= lo && c.0 < hi)
            .fold((0u64, 0u64, 0usize), |a, c| {
                (a.0 + c.1 as u64, a.1 + c.2 as u64, a.2 + 1)
            })
    };
    let clear = vehicle_counts(Weather::Clear, Scenario::Highway, 31, 6);
    // Clear weather: the sensor reports every ray that hit a vehicle.
    assert!(clear.iter().all(|c| c.1 == c.2));
    // (weather, least share kept < 20 m, most share kept > 40 m, least
    // near/far ratio): the model's figures (weather.rs) with room for the
    // spread of reflectivities and incidence angles.
    for (weather, near_min, far_max, ratio) in [
        (Weather::Fog, 0.9, 0.2, 5.0),
        (Weather::Dust, 0.9, 0.9, 1.0),
    ] {
        let counts = vehicle_counts(weather, Scenario::Highway, 31, 6);
        // Same truth counts as clear weather, vehicle by vehicle.
        assert_eq!(
            counts
                .iter()
                .map(|c| (c.0.to_bits(), c.1))
                .collect::<Vec<_>>(),
            clear
                .iter()
                .map(|c| (c.0.to_bits(), c.1))
                .collect::<Vec<_>>()
        );
        let (near_t, near_o, near_n) = sum(&counts, 0.0, 20.0);
        let (far_t, far_o, far_n) = sum(&counts, 40.0, f64::INFINITY);
        let (near, far) = (near_o as f64 / near_t as f64, far_o as f64 / far_t as f64);
        eprintln!(
            "{weather}: vehicles < 20 m keep {near:.3} of their points ({near_n} boxes, {near_t} truth points), > 40 m keep {far:.4} ({far_n} boxes, {far_t} truth points)"
        );
        assert!(near_n >= 5 && far_n >= 20, "{near_n} near, {far_n} far");
        assert!(near > near_min, "{weather}: near vehicles keep {near}");
        assert!(far < far_max, "{weather}: far vehicles keep {far}");
        assert!(far * ratio < near, "{weather}: far {far} vs near {near}");
    }
}

/// Points of a drive's lidar frames that lie in free air: more than 0.3 m
/// above the road and outside every vehicle and obstacle (0.15 m margin)
/// at their own time, by range (< 10 m, 10–40 m).
fn free_air_points(cfg: &SimConfig, sink: &MemorySink) -> (usize, usize, usize) {
    let world = World::build(cfg.scenario, cfg.seconds, cfg.seed);
    let rig = Rig::default();
    let margin = 0.15;
    let inside = |c: Vector2<f64>, yaw: f64, l: f64, w: f64, q: Vector2<f64>| {
        let d = q - c;
        let (s, co) = yaw.sin_cos();
        (co * d.x + s * d.y).abs() < l / 2.0 + margin
            && (-s * d.x + co * d.y).abs() < w / 2.0 + margin
    };
    let (mut near, mut mid, mut total) = (0, 0, 0);
    for (k, v) in &sink.files {
        let Some(t) = k
            .strip_prefix("lidar/")
            .and_then(|s| s.strip_suffix(".bin"))
        else {
            continue;
        };
        let t_us: i64 = t.parse().unwrap();
        for p in boreas_lidar::decode_lidar_bin(v, k).unwrap() {
            total += 1;
            let r = (p.x as f64).hypot(p.y as f64).hypot(p.z as f64);
            if r >= 40.0 {
                continue;
            }
            let t = (t_us - cfg.start_time_us) as f64 * 1e-6 + p.t_s as f64;
            let pose = rig.t_enu_sensor(&world.ego, t, &rig.t_applanix_lidar);
            let q = pose * Point3::new(p.x as f64, p.y as f64, p.z as f64);
            if q.z < 0.3 {
                continue;
            }
            let on_vehicle = world.vehicles.iter().any(|veh| {
                let st = veh.state(t);
                q.z < veh.height_m + margin
                    && inside(
                        st.xy_m,
                        st.yaw_rad,
                        veh.length_m,
                        veh.width_m,
                        q.coords.xy(),
                    )
            });
            let on_obstacle = world.obstacles.iter().any(|o| {
                q.z > o.z_min_m - margin
                    && q.z < o.z_max_m + margin
                    && inside(
                        o.center_xy_m,
                        o.yaw_rad,
                        o.length_m,
                        o.width_m,
                        q.coords.xy(),
                    )
            });
            if !on_vehicle && !on_obstacle {
                if r < 10.0 {
                    near += 1;
                } else {
                    mid += 1;
                }
            }
        }
    }
    (near, mid, total)
}

#[test]
fn fog_and_dust_add_spurious_returns_that_clear_air_never_has() {
    let mut figures = Vec::new();
    for weather in Weather::ALL {
        let cfg = config(weather, Scenario::Urban, 1.0, 41, true);
        let sink = drive(&cfg);
        let (near, mid, total) = free_air_points(&cfg, &sink);
        eprintln!(
            "{weather}: {total} points, {near} in free air within 10 m, {mid} in free air at 10-40 m"
        );
        figures.push((near, mid, total));
    }
    let [
        (c_near, c_mid, c_total),
        (f_near, f_mid, _),
        (d_near, d_mid, _),
    ] = figures[..]
    else {
        unreachable!()
    };
    // Clear air: every point lies on the road, a vehicle or an obstacle.
    assert_eq!((c_near, c_mid), (0, 0));
    // Fog: backscatter, near the sensor only (a bright target wins over
    // it, so most of it sits on rays that hit nothing or a weak target).
    assert!(f_near >= 100, "{f_near} of {c_total}");
    assert!(f_mid * 20 <= f_near, "fog clutter stays near: {f_mid}");
    // Dust: less backscatter, but plume returns at 10–40 m.
    assert!(d_near > 0 && d_near * 2 < f_near, "{d_near} vs {f_near}");
    assert!(d_mid >= 10, "{d_mid} of {c_total}");
}

/// Rays (beam, column time) of a drive's lidar frames with their ranges.
fn rays(sink: &MemorySink) -> BTreeMap<(String, u32, u32), f64> {
    let mut out = BTreeMap::new();
    for (k, v) in sink.files.iter().filter(|(k, _)| k.starts_with("lidar/")) {
        for p in boreas_lidar::decode_lidar_bin(v, k).unwrap() {
            let r = (p.x as f64).hypot(p.y as f64).hypot(p.z as f64);
            out.insert((k.clone(), p.laser_id as u32, p.t_s.to_bits()), r);
        }
    }
    out
}

#[test]
fn rays_that_hit_nothing_answer_with_backscatter_at_the_modelled_rate() {
    let cfg = |w| config(w, Scenario::Highway, 2.0, 43, true);
    let clear = rays(&drive(&cfg(Weather::Clear)));
    let frames = clear.keys().map(|k| &k.0).collect::<BTreeSet<_>>().len();
    // Tiny pattern: 8 beams × 258 columns per frame; the clear rays
    // without a point hit nothing within 150 m (or dropped out, 1.5 % of
    // the hits, which drop out in every weather alike).
    let emitted = frames * 8 * 258;
    let empty = emitted as f64 - clear.len() as f64 / 0.985;
    assert!(empty > 2000.0, "{empty} empty rays of {emitted}");
    // (weather, expected share of empty rays that answer, range span):
    // fog p_s = 0.10 at 1–10 m; dust p_s = 0.03 at 1–10 m, then plumes on
    // 2 % of the rest at 10–40 m.
    for (weather, share, (lo, hi)) in [
        (Weather::Fog, 0.10, (1.0, 10.0)),
        (Weather::Dust, 0.03 + 0.97 * 0.02, (1.0, 40.0)),
    ] {
        let w = rays(&drive(&cfg(weather)));
        let new: Vec<f64> = w
            .iter()
            .filter(|(k, _)| !clear.contains_key(*k))
            .map(|(_, r)| *r)
            .collect();
        let got = new.len() as f64 / empty;
        eprintln!(
            "{weather}: {} of {empty:.0} empty rays answer ({got:.4}, model {share:.4})",
            new.len()
        );
        // Binomial σ = sqrt(p(1 − p)/n) ≈ 0.005 here; 4σ.
        let sigma = (share * (1.0 - share) / empty).sqrt();
        assert!(
            (got - share).abs() < 4.0 * sigma,
            "{weather}: {got} vs {share}"
        );
        assert!(new.iter().all(|r| (lo - 1e-3..=hi + 1e-3).contains(r)));
    }
}

#[test]
fn detector_views_miss_far_vehicles_in_fog() {
    let clear = detector_view_coverage(&drive(&config(
        Weather::Clear,
        Scenario::Mixed,
        4.0,
        51,
        true,
    )));
    let fog = detector_view_coverage(&drive(&config(
        Weather::Fog,
        Scenario::Mixed,
        4.0,
        51,
        true,
    )));
    for (b, ((lo, hi), (c, f))) in BANDS.iter().zip(clear.iter().zip(&fog)).enumerate() {
        eprintln!(
            "band {b} ({lo}-{hi} m): {} truth boxes; with a view box: clear {:.3} fog {:.3}; view boxes: clear {} fog {}",
            c.0,
            c.1 as f64 / c.0.max(1) as f64,
            f.1 as f64 / f.0.max(1) as f64,
            c.2,
            f.2
        );
        assert_eq!(c.0, f.0, "the same truth in both");
    }
    let share = |x: (usize, usize, usize)| x.1 as f64 / x.0 as f64;
    // Near vehicles: found about as often as in clear weather.
    assert!(clear[0].0 >= 20);
    assert!(share(fog[0]) > 0.9 * share(clear[0]), "{fog:?} {clear:?}");
    // Beyond 40 m the fused-detection input collapses.
    let far = |v: &[(usize, usize, usize); 4]| (v[2].0 + v[3].0, v[2].1 + v[3].1, v[2].2 + v[3].2);
    let (cf, ff) = (far(&clear), far(&fog));
    assert!(cf.0 >= 50 && share(cf) > 0.5, "{cf:?}");
    assert!(share(ff) < 0.2 * share(cf), "far: fog {ff:?} clear {cf:?}");
    assert!(
        ff.2 * 3 < cf.2,
        "far view boxes: fog {} clear {}",
        ff.2,
        cf.2
    );
    assert_eq!(fog[3].1, 0, "nothing beyond 60 m is found in fog");
}

/// Mean and max absolute difference of the radar power bytes of two drives.
fn radar_difference(a: &MemorySink, b: &MemorySink) -> (f64, u8, usize) {
    let (mut sum, mut max, mut n) = (0u64, 0u8, 0usize);
    for (k, v) in a.files.iter().filter(|(k, _)| k.starts_with("radar/")) {
        let opts = radar::RadarDecodeOptions::default();
        let pa = radar::decode_radar_png(v, k, &opts).unwrap().power;
        let pb = radar::decode_radar_png(&b.files[k], k, &opts)
            .unwrap()
            .power;
        for (x, y) in pa.iter().zip(&pb) {
            let d = x.abs_diff(*y);
            sum += d as u64;
            max = max.max(d);
        }
        n += pa.len();
    }
    (sum as f64 / n.max(1) as f64, max, n)
}

#[test]
fn the_radar_barely_changes() {
    let run = |w| drive(&config(w, Scenario::Highway, 0.8, 61, true));
    let clear = run(Weather::Clear);
    let (fog_mean, fog_max, n) = radar_difference(&clear, &run(Weather::Fog));
    let (dust_mean, dust_max, _) = radar_difference(&clear, &run(Weather::Dust));
    eprintln!(
        "radar, {n} bins: mean |Δ| fog {fog_mean:.5} (max {fog_max}), dust {dust_mean:.3} (max {dust_max}) counts of 0.5 dB"
    );
    assert!(n >= 2 * 400 * 6848);
    // Fog: targets lose at most 0.6 dB/km two ways (0.36 dB at 300 m):
    // a few bins move by one count, none by more.
    assert!(fog_mean > 0.0 && fog_mean < 0.01, "{fog_mean}");
    assert!(fog_max <= 1);
    // Dust: the floor rises by 0.5 dB = one count where noise dominates.
    assert!((0.5..1.2).contains(&dust_mean), "{dust_mean}");
    assert!(dust_max <= 3);
}

#[test]
fn weather_drives_are_deterministic_and_tiny_mode_keeps_their_views() {
    let fog = config(Weather::Fog, Scenario::Urban, 0.35, 9, true);
    let a = drive(&fog);
    let b = drive(&fog);
    assert_eq!(fingerprint(&a), fingerprint(&b), "two fog runs");
    assert_ne!(
        fingerprint(&a),
        fingerprint(&drive(&config(
            Weather::Dust,
            Scenario::Urban,
            0.35,
            9,
            true
        )))
    );
    // Full lidar: the detector views and truth are the tiny mode's (counts
    // come from the full pattern in both), only the point files differ.
    let full = drive(&SimConfig {
        tiny_lidar: false,
        ..fog.clone()
    });
    for (k, v) in &a.files {
        if !k.starts_with("lidar/") && k != "groundtruth/simulation.json" {
            assert!(
                v == &full.files[k],
                "{k} must not depend on tiny_lidar in fog"
            );
        }
    }
}

/// Keeps every file but the lidar point files, of which it counts points
/// (all, and those beyond 40 m).
#[derive(Default)]
struct FigureSink {
    kept: MemorySink,
    lidar_frames: usize,
    lidar_points: usize,
    lidar_points_beyond_40_m: usize,
}

impl radlab_core::sim::SimSink for FigureSink {
    fn write_file(&mut self, relative_path: &str, bytes: &[u8]) -> radlab_core::Result<()> {
        if relative_path.starts_with("lidar/") {
            let points = boreas_lidar::decode_lidar_bin(bytes, relative_path)?;
            self.lidar_frames += 1;
            self.lidar_points += points.len();
            self.lidar_points_beyond_40_m += points
                .iter()
                .filter(|p| p.x.hypot(p.y).hypot(p.z) > 40.0)
                .count();
            Ok(())
        } else {
            self.kept.write_file(relative_path, bytes)
        }
    }
}

/// The figures of docs/benchmarks.md: a 20 s mixed drive (seed 15, full lidar) in each
/// weather: lidar points per frame, the share of truth vehicles per range
/// band with at least one detector-view box, and the mean radar change
/// against clear weather.
///
/// `cargo test -p radlab-core --test integration -- sim_weather:: --ignored --nocapture`
/// (`RADLAB_WEATHER_SECONDS` for another length).
#[test]
#[ignore = "three 20 s drives with full lidar (minutes): run for the figures"]
fn weather_figures() {
    let seconds: f64 = std::env::var("RADLAB_WEATHER_SECONDS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(20.0);
    let mut clear_sink: Option<MemorySink> = None;
    println!(
        "mixed drive, {seconds} s, seed 15, full lidar: share of truth vehicles with >= 1 detector-view box (12 views)"
    );
    println!(
        "{:<7} {:>13} {:>9} {:>14} {:>14} {:>14} {:>15} {:>17}",
        "weather",
        "points/frame",
        "> 40 m",
        "0-20 m",
        "20-40 m",
        "40-60 m",
        "60+ m",
        "radar mean |du8|"
    );
    for weather in Weather::ALL {
        let cfg = config(weather, Scenario::Mixed, seconds, 15, false);
        let mut sink = FigureSink::default();
        simulate(&cfg, &mut sink).unwrap();
        let cov = detector_view_coverage(&sink.kept);
        let radar = match &clear_sink {
            None => 0.0,
            Some(c) => radar_difference(c, &sink.kept).0,
        };
        let cell = |c: (usize, usize, usize)| {
            format!("{:.3} ({}/{})", c.1 as f64 / c.0.max(1) as f64, c.1, c.0)
        };
        println!(
            "{:<7} {:>13.0} {:>9.0} {:>14} {:>14} {:>14} {:>15} {:>17.4}",
            weather.as_str(),
            sink.lidar_points as f64 / sink.lidar_frames.max(1) as f64,
            sink.lidar_points_beyond_40_m as f64 / sink.lidar_frames.max(1) as f64,
            cell(cov[0]),
            cell(cov[1]),
            cell(cov[2]),
            cell(cov[3]),
            radar
        );
        if weather == Weather::Clear {
            clear_sink = Some(sink.kept);
        }
    }
}
