//! Keyframe interpolation on simulated drives against the simulator's
//! truth at t* (issue 14): keyframes from the truth every 5th scan of every
//! moving vehicle, boxes in between interpolated in the world frame at each
//! box's own t* (constant velocity, GP), against the image tools' way
//! (radar-frame box parameters linear between keyframes, at the scan
//! timestamps). Figures: `cargo test -p radlab-core --test integration -- annotate_interp:: --nocapture`.
//!
//! Seeds: 11 (highway) and 5 (urban) were used while writing this; the
//! assertions hold with margin on both (see the printed figures).

#![allow(non_snake_case)]

use std::collections::BTreeMap;

use radlab_core::annotate::{
    InterpolationMethod, WorldPath, lift_keyframe, linear_in_radar_frame, place_in_scan,
};
use radlab_core::boreas::{PoseTrack, RadarDecodeOptions, decode_radar_png};
use radlab_core::labels::{LabelBox, LabelDocument};
use radlab_core::sim::{MemorySink, Scenario, SimConfig, simulate};
use radlab_core::transfer::{ScanTiming, sensor_pose_at};

const KEY_EVERY: usize = 5;

fn percentile(mut v: Vec<f64>, p: f64) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(|a, b| a.partial_cmp(b).unwrap());
    v[((v.len() - 1) as f64 * p).round() as usize]
}

#[derive(Default)]
struct Errors {
    all: Vec<f64>,
    fast: Vec<f64>,
}

impl Errors {
    fn push(&mut self, e: f64, speed: f64) {
        self.all.push(e);
        if speed >= 25.0 {
            self.fast.push(e);
        }
    }
    fn line(&self, name: &str) -> String {
        format!(
            "{name:>18}: all n={:4} median {:.3} m p95 {:.3} m | >= 25 m/s n={:4} median {:.3} m p95 {:.3} m",
            self.all.len(),
            percentile(self.all.clone(), 0.5),
            percentile(self.all.clone(), 0.95),
            self.fast.len(),
            percentile(self.fast.clone(), 0.5),
            percentile(self.fast.clone(), 0.95)
        )
    }
}

/// Per method: errors of the interpolated boxes against the truth.
fn run(scenario: Scenario, seed: u64, seconds: f64) -> (Errors, Errors, Errors) {
    let cfg = SimConfig {
        scenario,
        seconds,
        seed,
        tiny_lidar: true,
        ..SimConfig::default()
    };
    let mut sink = MemorySink::default();
    simulate(&cfg, &mut sink).unwrap();
    let f = &sink.files;
    let radar_poses = PoseTrack::parse(
        std::str::from_utf8(&f["applanix/radar_poses.csv"]).unwrap(),
        "radar_poses.csv",
    )
    .unwrap();
    let truth =
        LabelDocument::from_json_slice(&f["groundtruth/radar_boxes.json"], "radar_boxes.json")
            .unwrap();
    // Scan timings in time order.
    let mut timings: BTreeMap<i64, (Vec<i64>, Vec<f64>)> = BTreeMap::new();
    for (path, bytes) in f.range("radar/".to_string().."radar0".to_string()) {
        let scan = decode_radar_png(bytes, path, &RadarDecodeOptions::default()).unwrap();
        let az = (0..scan.num_azimuths())
            .map(|i| scan.azimuth_rad(i))
            .collect();
        timings.insert(scan.timestamp_us(), (scan.timestamps_us.clone(), az));
    }
    // Truth boxes per vehicle: (scan ts, box).
    let mut tracks: BTreeMap<String, Vec<(i64, LabelBox)>> = BTreeMap::new();
    for s in &truth.scans {
        for b in &s.boxes {
            tracks
                .entry(b.track_id.clone().unwrap())
                .or_default()
                .push((s.timestamp_us, b.clone()));
        }
    }
    let (mut cv, mut gp, mut lin) = (Errors::default(), Errors::default(), Errors::default());
    for boxes in tracks.values() {
        let speed_of = |b: &LabelBox| b.vx.unwrap().hypot(b.vy.unwrap());
        if boxes.len() < KEY_EVERY + 1 || boxes.iter().all(|(_, b)| speed_of(b) < 1.0) {
            continue;
        }
        // Consecutive scans only (a vehicle that leaves and comes back is cut).
        let keys: Vec<usize> = (0..boxes.len()).step_by(KEY_EVERY).collect();
        let world: Vec<_> = keys
            .iter()
            .map(|&i| {
                let b = &boxes[i].1;
                let t = b.t_us.unwrap();
                let pose = sensor_pose_at(&radar_poses, t, 200_000).unwrap();
                lift_keyframe(b, t, &pose.T_enu_sensor)
            })
            .collect();
        let p_cv = WorldPath::fit(&world, InterpolationMethod::ConstantVelocity).unwrap();
        let p_gp = if world.len() >= 3 {
            Some(WorldPath::fit(&world, InterpolationMethod::Gp).unwrap())
        } else {
            None
        };
        for w in keys.windows(2) {
            let (ia, ib) = (w[0], w[1]);
            for (ts, tb) in &boxes[ia + 1..ib] {
                let (rows, az) = &timings[ts];
                let timing = ScanTiming::new(rows, az).unwrap();
                let speed = speed_of(tb);
                let err = |x: f64, y: f64| (x - tb.x).hypot(y - tb.y);
                let c = place_in_scan(&p_cv, &timing, &radar_poses).unwrap();
                cv.push(err(c.x, c.y), speed);
                let g = match &p_gp {
                    Some(p) => place_in_scan(p, &timing, &radar_poses).unwrap(),
                    None => c.clone(),
                };
                gp.push(err(g.x, g.y), speed);
                let (x, y, _) = linear_in_radar_frame(
                    &boxes[ia].1,
                    boxes[ia].0,
                    &boxes[ib].1,
                    boxes[ib].0,
                    *ts,
                );
                lin.push(err(x, y), speed);
            }
        }
    }
    println!(
        "{scenario} {seconds} s seed {seed}, keyframes every {KEY_EVERY}th scan of every moving vehicle:"
    );
    println!("{}", cv.line("constant velocity"));
    println!("{}", gp.line("GP"));
    println!("{}", lin.line("linear (CVAT)"));
    (cv, gp, lin)
}

/// Highway: fast vehicles, where the beam time matters most.
#[test]
fn highway_interpolation_at_t_star_beats_linear_at_scan_time() {
    let seed = std::env::var("RADLAB_INTERP_SEED")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(11);
    let (cv, gp, lin) = run(Scenario::Highway, seed, 12.0);
    assert!(cv.fast.len() >= 50, "too few fast boxes: {}", cv.fast.len());
    let (m_cv, m_gp, m_lin) = (
        percentile(cv.fast.clone(), 0.5),
        percentile(gp.fast.clone(), 0.5),
        percentile(lin.fast.clone(), 0.5),
    );
    // The baseline ignores that each vehicle is seen at its own time and
    // that the ego vehicle moved: at >= 25 m/s it is off by metres.
    assert!(m_lin > 0.25, "linear baseline median {m_lin} m");
    assert!(
        m_cv < 0.5 * m_lin,
        "constant velocity {m_cv} m vs linear {m_lin} m"
    );
    assert!(m_gp < 0.5 * m_lin, "GP {m_gp} m vs linear {m_lin} m");
    assert!(percentile(gp.fast.clone(), 0.95) < percentile(lin.fast.clone(), 0.95));
}

/// Urban: slower, turning vehicles.
#[test]
fn urban_interpolation_at_t_star_is_no_worse_than_linear() {
    let (cv, gp, lin) = run(Scenario::Urban, 5, 12.0);
    assert!(cv.all.len() >= 50, "too few boxes: {}", cv.all.len());
    let (m_cv, m_gp, m_lin) = (
        percentile(cv.all.clone(), 0.5),
        percentile(gp.all.clone(), 0.5),
        percentile(lin.all.clone(), 0.5),
    );
    assert!(
        m_cv <= m_lin,
        "constant velocity {m_cv} m vs linear {m_lin} m"
    );
    assert!(m_gp <= m_lin, "GP {m_gp} m vs linear {m_lin} m");
}
