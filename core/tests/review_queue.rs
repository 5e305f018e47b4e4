//! Radar-only vehicle proposals on simulated drives (issue 15): the truth
//! boxes at t* are the version under review, 20 % of the moving vehicles'
//! tracks (and 20 % of the parked ones) are removed to mimic lidar misses,
//! and the proposals must find the removed vehicles.
//!
//! Seeds: the parameters were tuned on seeds 3 (highway), 4 (urban) and 5
//! (mixed)
//! (`RADLAB_QUEUE_SEEDS=tune`); the figures reported and asserted are on
//! seeds 201 (highway), 202 (urban) and 203 (mixed), never used for tuning.
//!
//! `cargo test -p radlab-core --test integration -- review_queue:: --nocapture` prints
//! recall by speed bin and range band, visible (occluded share < 0.5) and
//! all, parked separately, and the precision.

use std::collections::{BTreeMap, HashMap, HashSet};
use std::time::Instant;

use radlab_core::boreas::poses::PoseTrack;
use radlab_core::boreas::radar::{self, RadarDecodeOptions};
use radlab_core::labels::{LabelBox, LabelDocument};
use radlab_core::queue::proposals::{
    Candidate, Proposal, ProposalFinder, ProposalParams, ScanInput, persist,
};
use radlab_core::sim::radar_detections::occluded_share;
use radlab_core::sim::{MemorySink, Scenario, SimConfig, simulate};
use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;

const EVAL_RANGE_M: f64 = 60.0;
const MATCH_M: f64 = 2.5;

struct Drive {
    sink: MemorySink,
    truth: LabelDocument,
    poses: PoseTrack,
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
    let truth = LabelDocument::from_json_slice(
        &sink.files["groundtruth/radar_boxes.json"],
        "radar_boxes.json",
    )
    .unwrap();
    let poses = PoseTrack::parse(
        std::str::from_utf8(&sink.files["applanix/radar_poses.csv"]).unwrap(),
        "radar_poses.csv",
    )
    .unwrap();
    Drive { sink, truth, poses }
}

fn speed(b: &LabelBox) -> f64 {
    b.vx.unwrap_or(0.0).hypot(b.vy.unwrap_or(0.0))
}

#[derive(Default, Clone, Copy)]
struct Count {
    n: usize,
    found: usize,
}

impl Count {
    fn add(&mut self, found: bool) {
        self.n += 1;
        self.found += usize::from(found);
    }
    fn rate(&self) -> f64 {
        self.found as f64 / self.n.max(1) as f64
    }
}

impl std::fmt::Display for Count {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{:.3} ({}/{})", self.rate(), self.found, self.n)
    }
}

#[derive(Default)]
struct Tally {
    moving_visible: Count,
    moving_all: Count,
    by_speed: BTreeMap<&'static str, Count>,
    by_range: BTreeMap<&'static str, Count>,
    parked: Count,
    proposals: usize,
    proposals_true: usize,
    proposals_on_labelled: usize,
    scans: usize,
    seconds: f64,
}

/// Runs the finder over one drive with 20 % of the moving (and parked)
/// tracks removed; adds to `tally`.
fn evaluate(d: &Drive, seed: u64, params: &ProposalParams, tally: &mut Tally) {
    // Track ids by kind.
    let mut max_speed: BTreeMap<String, f64> = BTreeMap::new();
    let mut speeds: BTreeMap<String, Vec<f64>> = BTreeMap::new();
    for s in &d.truth.scans {
        for b in &s.boxes {
            let id = b.track_id.clone().unwrap();
            let v = speed(b);
            let m = max_speed.entry(id.clone()).or_insert(0.0);
            *m = m.max(v);
            speeds.entry(id).or_default().push(v);
        }
    }
    let median = |v: &Vec<f64>| {
        let mut s = v.clone();
        s.sort_by(f64::total_cmp);
        s[s.len() / 2]
    };
    let mut moving: Vec<String> = speeds
        .iter()
        .filter(|(_, v)| median(v) >= 2.0)
        .map(|(k, _)| k.clone())
        .collect();
    let mut parked: Vec<String> = max_speed
        .iter()
        .filter(|(_, v)| **v < 0.3)
        .map(|(k, _)| k.clone())
        .collect();
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x5eed_0015);
    moving.shuffle(&mut rng);
    parked.shuffle(&mut rng);
    let take =
        |v: &[String]| -> Vec<String> { v[..((v.len() as f64) * 0.2).round() as usize].to_vec() };
    let removed: HashSet<String> = take(&moving).into_iter().chain(take(&parked)).collect();
    let parked: HashSet<String> = parked.into_iter().collect();

    let t0 = Instant::now();
    let mut finder = ProposalFinder::new(*params, std::sync::Arc::new(d.poses.clone())).unwrap();
    let mut candidates: Vec<Candidate> = Vec::new();
    let radar_files: Vec<_> = d
        .sink
        .files
        .iter()
        .filter(|(k, _)| k.starts_with("radar/"))
        .collect();
    assert_eq!(radar_files.len(), d.truth.scans.len());
    for ((name, png), truth_scan) in radar_files.iter().zip(&d.truth.scans) {
        let scan = radar::decode_radar_png(png, name, &RadarDecodeOptions::default()).unwrap();
        assert_eq!(scan.timestamp_us(), truth_scan.timestamp_us);
        let kept: Vec<LabelBox> = truth_scan
            .boxes
            .iter()
            .filter(|b| !removed.contains(b.track_id.as_ref().unwrap()))
            .cloned()
            .collect();
        candidates.extend(
            finder
                .push(ScanInput {
                    scan: &scan,
                    boxes: &kept,
                })
                .unwrap(),
        );
        tally.scans += 1;
    }
    candidates.extend(finder.finish());
    let found: Vec<Proposal> = persist(&candidates, &d.poses, params).unwrap();
    tally.seconds += t0.elapsed().as_secs_f64();

    // Recall over the removed vehicles' boxes within 60 m.
    for s in &d.truth.scans {
        let props: Vec<&Proposal> = found
            .iter()
            .filter(|p| p.scan_timestamp_us == s.timestamp_us)
            .collect();
        for (i, b) in s.boxes.iter().enumerate() {
            let id = b.track_id.as_ref().unwrap();
            let r = b.x.hypot(b.y);
            if !removed.contains(id) || r > EVAL_RANGE_M {
                continue;
            }
            let hit = props
                .iter()
                .any(|p| (p.label.x - b.x).hypot(p.label.y - b.y) <= MATCH_M);
            if parked.contains(id) {
                tally.parked.add(hit);
                continue;
            }
            let v = speed(b);
            if v < 2.0 {
                continue; // a moving vehicle while stopped
            }
            tally.moving_all.add(hit);
            if !hit && std::env::var("RADLAB_QUEUE_DEBUG").is_ok() {
                // Where was it lost: no candidate near, or not persistent?
                let (dx_, dy_) = (b.x, b.y);
                let cand = candidates
                    .iter()
                    .filter(|c| c.scan_timestamp_us == s.timestamp_us)
                    .count();
                let near_cand = cand_near(&candidates, &d.poses, s.timestamp_us, dx_, dy_);
                println!(
                    "    miss: scan {} r {r:.1} az {:.0}° v {v:.1} yaw-vs-beam {:.0}° l {:.1} occ {:.2} | nearest candidate {near_cand:?} of {cand}",
                    s.timestamp_us,
                    b.y.atan2(b.x).to_degrees(),
                    (b.yaw - b.y.atan2(b.x)).to_degrees().rem_euclid(180.0),
                    b.l,
                    occluded_share(i, &s.boxes)
                );
            }
            if occluded_share(i, &s.boxes) < 0.5 {
                tally.moving_visible.add(hit);
                let sb = if v < 10.0 {
                    "2-10 m/s"
                } else if v < 20.0 {
                    "10-20 m/s"
                } else {
                    ">=20 m/s"
                };
                tally.by_speed.entry(sb).or_default().add(hit);
                let rb = if r < 20.0 {
                    "0-20 m"
                } else if r < 40.0 {
                    "20-40 m"
                } else {
                    "40-60 m"
                };
                tally.by_range.entry(rb).or_default().add(hit);
            }
        }
        // Precision: proposals within 60 m near a vehicle with no box.
        for p in &props {
            if p.label.x.hypot(p.label.y) > EVAL_RANGE_M {
                continue;
            }
            tally.proposals += 1;
            let near = |b: &&LabelBox| (p.label.x - b.x).hypot(p.label.y - b.y) <= MATCH_M;
            if s.boxes
                .iter()
                .filter(|b| removed.contains(b.track_id.as_ref().unwrap()))
                .any(|b| near(&b))
            {
                tally.proposals_true += 1;
                if std::env::var("RADLAB_QUEUE_DEBUG").is_ok() {
                    let b = s
                        .boxes
                        .iter()
                        .filter(|b| near(b))
                        .min_by(|a, b| {
                            let d = |q: &LabelBox| (p.label.x - q.x).hypot(p.label.y - q.y);
                            d(a).total_cmp(&d(b))
                        })
                        .unwrap();
                    let r = b.x.hypot(b.y);
                    let v_r = (b.vx.unwrap() * b.x + b.vy.unwrap() * b.y) / r;
                    println!(
                        "    true: v_radial {:?} truth {v_r:.1} | speed {:.1} truth {:.1} | err {:.2} m points {}",
                        p.v_radial_mps.map(|v| (v * 10.0).round() / 10.0),
                        p.label.vx.unwrap().hypot(p.label.vy.unwrap()),
                        speed(b),
                        (p.label.x - b.x).hypot(p.label.y - b.y),
                        p.points
                    );
                }
            } else if s.boxes.iter().any(|b| near(&b)) {
                tally.proposals_on_labelled += 1;
            } else if std::env::var("RADLAB_QUEUE_DEBUG").is_ok() {
                let nearest = s
                    .boxes
                    .iter()
                    .map(|b| ((p.label.x - b.x).hypot(p.label.y - b.y), speed(b)))
                    .min_by(|a, b| a.0.total_cmp(&b.0));
                println!(
                    "    false: scan {} at ({:.1}, {:.1}) r {:.1} az {:.0}° hits {} points {} v_radial {:?} score {:.2} v {:.1}; nearest truth {:?}",
                    s.timestamp_us,
                    p.label.x,
                    p.label.y,
                    p.label.x.hypot(p.label.y),
                    p.label.y.atan2(p.label.x).to_degrees(),
                    p.hits,
                    p.points,
                    p.v_radial_mps.map(|v| (v * 10.0).round() / 10.0),
                    p.score,
                    p.label.vx.unwrap_or(0.0).hypot(p.label.vy.unwrap_or(0.0)),
                    nearest
                );
            }
        }
    }
}

/// Distance from (x, y) (radar frame of scan `ts`) to the nearest candidate of that scan.
fn cand_near(cands: &[Candidate], poses: &PoseTrack, ts: i64, x: f64, y: f64) -> Option<f64> {
    let t = poses.interpolate(ts).ok()?.T_enu_sensor;
    let w = t * nalgebra::Point3::new(x, y, 0.0);
    cands
        .iter()
        .filter(|c| c.scan_timestamp_us == ts)
        .map(|c| (c.x_enu_m - w.x).hypot(c.y_enu_m - w.y))
        .min_by(f64::total_cmp)
        .map(|d| (d * 10.0).round() / 10.0)
}

fn report(name: &str, seeds: &[(Scenario, u64)], seconds: f64) -> Tally {
    let params = ProposalParams::default();
    let mut tally = Tally::default();
    for &(scenario, seed) in seeds {
        let d = drive(scenario, seconds, seed);
        evaluate(&d, seed, &params, &mut tally);
    }
    println!("radar-only proposals, {name} seeds {seeds:?}, {seconds} s each:");
    println!(
        "  removed moving vehicles within {EVAL_RANGE_M} m: recall visible {} | all (incl. occluded) {}",
        tally.moving_visible, tally.moving_all
    );
    for (k, c) in &tally.by_speed {
        println!("    speed {k:>9}: {c}");
    }
    for (k, c) in &tally.by_range {
        println!("    range {k:>9}: {c}");
    }
    println!("  removed parked vehicles: recall {}", tally.parked);
    println!(
        "  proposals within {EVAL_RANGE_M} m: {} | on a vehicle with no box {} (precision {:.3}) | on a labelled vehicle {} | elsewhere {}",
        tally.proposals,
        tally.proposals_true,
        tally.proposals_true as f64 / tally.proposals.max(1) as f64,
        tally.proposals_on_labelled,
        tally.proposals - tally.proposals_true - tally.proposals_on_labelled
    );
    println!(
        "  speed: {} scans in {:.2} s = {:.1} scans/s (one core, this build)",
        tally.scans,
        tally.seconds,
        tally.scans as f64 / tally.seconds
    );
    tally
}

#[test]
fn radar_only_proposals_find_the_vehicles_the_lidar_missed() {
    let tune = std::env::var("RADLAB_QUEUE_SEEDS").is_ok_and(|v| v == "tune");
    let seeds: &[(Scenario, u64)] = if tune {
        &[
            (Scenario::Highway, 3),
            (Scenario::Urban, 4),
            (Scenario::Mixed, 5),
        ]
    } else {
        &[
            (Scenario::Highway, 201),
            (Scenario::Urban, 202),
            (Scenario::Mixed, 203),
        ]
    };
    if let Ok(spec) = std::env::var("RADLAB_QUEUE_DRIVE") {
        // `scenario:seed:seconds`, for looking at one drive.
        let f: Vec<&str> = spec.split(':').collect();
        let sc = match f[0] {
            "highway" => Scenario::Highway,
            "urban" => Scenario::Urban,
            _ => Scenario::Mixed,
        };
        report("one", &[(sc, f[1].parse().unwrap())], f[2].parse().unwrap());
        return;
    }
    let t = report(if tune { "tuning" } else { "report" }, seeds, 12.0);
    assert!(
        t.moving_visible.n >= 20,
        "too few removed boxes to judge: {}",
        t.moving_visible.n
    );
    let precision = t.proposals_true as f64 / t.proposals.max(1) as f64;
    // Floors below the figures measured on the report seeds (recall 0.710,
    // precision 0.518; the aim of 0.8 / 0.8 is not met yet), so a
    // regression fails here.
    let (min_recall, min_precision) = if tune { (0.75, 0.65) } else { (0.55, 0.45) };
    assert!(
        t.moving_visible.rate() >= min_recall,
        "recall of visible removed moving vehicles {}",
        t.moving_visible
    );
    assert!(precision >= min_precision, "precision {precision:.3}");
    // Parked vehicles are static to the background test by design.
    assert!(t.parked.n > 0);
}

/// Prints the recall of each perturbation in the top 10 % and the
/// precision at 50 and 200 (`[hits at 50, items at 50, hits at 200, items
/// at 200]`); returns the two precisions.
fn print_perturbations(title: &str, tot: &BTreeMap<&str, Count>, p: [usize; 4]) -> (f64, f64) {
    println!("{title}");
    for (k, c) in tot {
        println!("  {k}: recall in the top 10 % of the queue {c}");
    }
    let (prec50, prec200) = (p[0] as f64 / p[1] as f64, p[2] as f64 / p[3] as f64);
    println!(
        "  precision at 50: {prec50:.3} ({}/{}) | at 200: {prec200:.3} ({}/{})",
        p[0], p[1], p[2], p[3]
    );
    (prec50, prec200)
}

/// Label risks on perturbed truth (issue 15, "Must show"): on the report
/// seeds, 5 % of the boxes shifted by 2 m, 2 % flipped by 180°, and 2 %
/// false single-scan boxes added; the recall of each perturbation in the
/// top 10 % of the (risk) queue, and the precision at 50 and 200.
#[test]
fn label_risks_rank_shifted_and_flipped_boxes_first() {
    use radlab_core::queue::risks::{RiskParams, label_risks};
    use radlab_core::queue::{QueueItem, rank};
    use rand::Rng;
    let mut tot: BTreeMap<&str, Count> = BTreeMap::new();
    let (mut p50, mut p200, mut n50, mut n200) = (0usize, 0usize, 0usize, 0usize);
    for (scenario, seed) in [
        (Scenario::Highway, 201u64),
        (Scenario::Urban, 202),
        (Scenario::Mixed, 203),
    ] {
        let d = drive(scenario, 12.0, seed);
        let mut scans = d.truth.scans.clone();
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0xbad_b0c5);
        // (scan ts, box index) -> what was done to it.
        let mut what: BTreeMap<(i64, usize), &'static str> = BTreeMap::new();
        for s in &mut scans {
            let n = s.boxes.len();
            for i in 0..n {
                let u: f64 = rng.random();
                if u < 0.05 {
                    let a: f64 = rng.random::<f64>() * std::f64::consts::TAU;
                    s.boxes[i].x += 2.0 * a.cos();
                    s.boxes[i].y += 2.0 * a.sin();
                    what.insert((s.timestamp_us, i), "shift 2 m");
                } else if u < 0.07 {
                    s.boxes[i].yaw += std::f64::consts::PI;
                    what.insert((s.timestamp_us, i), "flip 180°");
                }
            }
            let extra = (0..n).filter(|_| rng.random::<f64>() < 0.02).count();
            for k in 0..extra {
                let mut b = s.boxes[0].clone();
                b.x = rng.random_range(-60.0..60.0);
                b.y = rng.random_range(-60.0..60.0);
                b.track_id = Some(format!("false-{}-{k}", s.timestamp_us));
                what.insert((s.timestamp_us, s.boxes.len()), "false box");
                s.boxes.push(b);
            }
        }
        let mut items: Vec<QueueItem> =
            label_risks(&scans, &d.poses, &RiskParams::default()).unwrap();
        rank(&mut items);
        let id_of = |ts: i64, i: usize| format!("{ts}.{i}");
        // The top 10 % of a queue that ranks every box: a tenth of the
        // version's boxes (items beyond the flagged ones rank below all).
        let n_boxes: usize = scans.iter().map(|s| s.boxes.len()).sum();
        let top = n_boxes.div_ceil(10).min(items.len());
        let top_ids: HashSet<String> = items[..top]
            .iter()
            .filter_map(|i| i.box_id.clone())
            .collect();
        for (&(ts, i), &k) in &what {
            tot.entry(k)
                .or_default()
                .add(top_ids.contains(&id_of(ts, i)));
        }
        let perturbed: HashSet<String> = what.keys().map(|&(ts, i)| id_of(ts, i)).collect();
        let hit = |it: &QueueItem| it.box_id.as_ref().is_some_and(|b| perturbed.contains(b));
        p50 += items.iter().take(50).filter(|i| hit(i)).count();
        n50 += items.len().min(50);
        p200 += items.iter().take(200).filter(|i| hit(i)).count();
        n200 += items.len().min(200);
    }
    let (prec50, prec200) = print_perturbations(
        "label risks on perturbed truth, report seeds 201-203, 12 s each:",
        &tot,
        [p50, n50, p200, n200],
    );
    // Shifts and flips are what track_jump is for. The false boxes here
    // are single-scan tracks, which the single-box lint finds; a false
    // positive that persists over scans needs radar or lidar support (not
    // built yet).
    // Measured: shifts 0.890, flips 0.956, false boxes 1.000, precision at
    // 50 0.987, at 200 0.912; floors below them.
    assert!(
        tot["false box"].rate() >= 0.8,
        "false boxes {}",
        tot["false box"]
    );
    assert!(
        tot["shift 2 m"].rate() >= 0.75,
        "shifts {}",
        tot["shift 2 m"]
    );
    assert!(tot["flip 180°"].rate() >= 0.8, "flips {}", tot["flip 180°"]);
    assert!(prec50 >= 0.85, "precision at 50 {prec50:.3}");
    assert!(prec200 >= 0.7, "precision at 200 {prec200:.3}");
}

/// The whole queue of a perturbed version, with the support kinds (issue
/// 15, "Must show"): the truth boxes at t* of the report seeds (full
/// 128-beam lidar, 8 s each), 5 % of the boxes shifted by 2 m, 2 % flipped
/// by 180°, and 2 % false boxes on clutter that *persist*: each is a track
/// of 4 consecutive scans at a fixed place in the world (a single-scan false
/// box is the single-box lint's; a persistent one needs the data). Label
/// risks, lidar support (nearest sweep) and detector-view support (the
/// simulator's 12 views) are ranked together; recall of each perturbation
/// in the top 10 % and precision at 50 and 200.
#[test]
fn the_whole_queue_ranks_perturbed_boxes_first() {
    use radlab_core::boreas::labels::parse_label_file;
    use radlab_core::boreas::lidar::decode_lidar_bin;
    use radlab_core::queue::risks::{RiskParams, label_risks};
    use radlab_core::queue::support::{
        BoxSupport, FrameDetection, SupportParams, WorldBox, count_lidar_support,
        count_view_support, nearest, place_boxes, support_items,
    };
    use radlab_core::queue::{QueueItem, rank};
    use radlab_core::transfer::sensor_pose_at;
    use rand::Rng;
    let mut tot: BTreeMap<&str, Count> = BTreeMap::new();
    let (mut p50, mut p200, mut n50, mut n200) = (0usize, 0usize, 0usize, 0usize);
    let mut by_kind: BTreeMap<&'static str, usize> = BTreeMap::new();
    for (scenario, seed) in [
        (Scenario::Highway, 201u64),
        (Scenario::Urban, 202),
        (Scenario::Mixed, 203),
    ] {
        let cfg = SimConfig {
            scenario,
            seconds: 8.0,
            seed,
            tiny_lidar: false,
            ..SimConfig::default()
        };
        let mut sink = MemorySink::default();
        simulate(&cfg, &mut sink).unwrap();
        let truth = LabelDocument::from_json_slice(
            &sink.files["groundtruth/radar_boxes.json"],
            "radar_boxes.json",
        )
        .unwrap();
        let parse_poses = |name: &str| {
            PoseTrack::parse(std::str::from_utf8(&sink.files[name]).unwrap(), name).unwrap()
        };
        let radar_poses = parse_poses("applanix/radar_poses.csv");
        let lidar_poses = parse_poses("applanix/lidar_poses.csv");
        let mut scans = truth.scans.clone();
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0xbad_b0c5);
        let mut what: BTreeMap<(i64, usize), &'static str> = BTreeMap::new();
        let n_scans = scans.len();
        for si in 0..n_scans {
            let n = scans[si].boxes.len();
            for i in 0..n {
                let u: f64 = rng.random();
                let ts = scans[si].timestamp_us;
                let b = &mut scans[si].boxes[i];
                if u < 0.05 {
                    let a: f64 = rng.random::<f64>() * std::f64::consts::TAU;
                    b.x += 2.0 * a.cos();
                    b.y += 2.0 * a.sin();
                    what.insert((ts, i), "shift 2 m");
                } else if u < 0.07 {
                    b.yaw += std::f64::consts::PI;
                    what.insert((ts, i), "flip 180°");
                }
            }
            // False boxes: 2 % of the boxes, each a 4-scan track standing
            // still in the world at a random place within 60 m.
            let extra = (0..n).filter(|_| rng.random::<f64>() < 0.02).count();
            for k in 0..extra {
                if si + 4 > n_scans || scans[si].boxes.is_empty() {
                    break;
                }
                let (x, y) = (rng.random_range(-60.0..60.0), rng.random_range(-60.0..60.0));
                let t0 = scans[si].timestamp_us;
                let p0 = radar_poses.interpolate(t0).unwrap().T_enu_sensor;
                let world = p0 * nalgebra::Point3::new(x, y, 0.0);
                let template = scans[si].boxes[0].clone();
                for sj in scans.iter_mut().skip(si).take(4) {
                    let ts = sj.timestamp_us;
                    let p = radar_poses.interpolate(ts).unwrap().T_enu_sensor;
                    let local = p.inverse() * world;
                    let mut b = template.clone();
                    b.x = local.x;
                    b.y = local.y;
                    b.t_us = None;
                    b.doppler = None;
                    b.track_id = Some(format!("false-{t0}-{k}"));
                    what.insert((ts, sj.boxes.len()), "false box (4 scans)");
                    sj.boxes.push(b);
                }
            }
        }
        let mut items: Vec<QueueItem> =
            label_risks(&scans, &radar_poses, &RiskParams::default()).unwrap();
        // Support: the nearest sweep and detector frame of every box.
        let params = SupportParams::default();
        let placed = place_boxes(&scans, &radar_poses).unwrap();
        let mut sweeps: Vec<i64> = sink
            .files
            .keys()
            .filter_map(|k| k.strip_prefix("lidar/")?.strip_suffix(".bin")?.parse().ok())
            .collect();
        sweeps.sort_unstable();
        let mut views: BTreeMap<String, usize> = BTreeMap::new();
        let mut dets: HashMap<i64, Vec<FrameDetection>> = HashMap::new();
        for (k, bytes) in &sink.files {
            let Some(rest) = k.strip_prefix("detections/") else {
                continue;
            };
            let (view, file) = rest.split_once('/').unwrap();
            let ts: i64 = file.strip_suffix(".txt").unwrap().parse().unwrap();
            let n = views.len();
            let v = *views.entry(view.to_string()).or_insert(n);
            for l in parse_label_file(std::str::from_utf8(bytes).unwrap(), k).unwrap() {
                dets.entry(ts).or_default().push(FrameDetection {
                    view: v,
                    x: l.x,
                    y: l.y,
                });
            }
        }
        let mut by_sweep: BTreeMap<usize, Vec<usize>> = BTreeMap::new();
        for (k, b) in placed.iter().enumerate() {
            by_sweep
                .entry(nearest(&sweeps, b.t_us).unwrap())
                .or_default()
                .push(k);
        }
        let mut support = vec![BoxSupport::default(); placed.len()];
        for (&f, ks) in &by_sweep {
            let ts = sweeps[f];
            let pose = sensor_pose_at(&lidar_poses, ts, 200_000).unwrap();
            let boxes: Vec<&WorldBox> = ks.iter().map(|&k| &placed[k]).collect();
            let points =
                decode_lidar_bin(&sink.files[&format!("lidar/{ts}.bin")], "sweep").unwrap();
            let counts = count_lidar_support(&points, &pose, &boxes, &params);
            let d = dets.get(&ts).map_or(&[][..], |v| &v[..]);
            let nv = count_view_support(d, &pose, &boxes, &params);
            for (j, &k) in ks.iter().enumerate() {
                let c = pose.T_enu_sensor.inverse() * placed[k].centre_at(ts);
                support[k] = BoxSupport {
                    lidar_points: Some(counts[j]),
                    range_m: c.x.hypot(c.y),
                    views: Some(nv[j]),
                };
            }
        }
        items.extend(support_items(
            &scans,
            &placed,
            &support,
            views.len(),
            &params,
        ));
        rank(&mut items);
        for it in &items {
            *by_kind.entry(it.kind.as_str()).or_default() += 1;
        }
        let id_of = |ts: i64, i: usize| format!("{ts}.{i}");
        let n_boxes: usize = scans.iter().map(|s| s.boxes.len()).sum();
        // The top 10 % of the version's boxes, counted in distinct boxes
        // (a box can have items of several kinds).
        let mut top_ids: HashSet<String> = HashSet::new();
        for it in &items {
            if top_ids.len() >= n_boxes.div_ceil(10) {
                break;
            }
            if let Some(b) = &it.box_id {
                top_ids.insert(b.clone());
            }
        }
        for (&(ts, i), &k) in &what {
            tot.entry(k)
                .or_default()
                .add(top_ids.contains(&id_of(ts, i)));
        }
        let perturbed: HashSet<String> = what.keys().map(|&(ts, i)| id_of(ts, i)).collect();
        let hit = |it: &QueueItem| it.box_id.as_ref().is_some_and(|b| perturbed.contains(b));
        p50 += items.iter().take(50).filter(|i| hit(i)).count();
        n50 += items.len().min(50);
        p200 += items.iter().take(200).filter(|i| hit(i)).count();
        n200 += items.len().min(200);
        if std::env::var_os("RADLAB_QUEUE_DEBUG").is_some() {
            for it in items.iter().take(60).filter(|i| !hit(i)) {
                println!(
                    "    miss {:.2} {} {}",
                    it.score,
                    it.kind.as_str(),
                    it.reason
                );
            }
        }
    }
    println!("items by kind: {by_kind:?}");
    let (prec50, prec200) = print_perturbations(
        "the whole queue on perturbed truth, report seeds 201-203, 8 s each, full lidar:",
        &tot,
        [p50, n50, p200, n200],
    );
    // Measured (release): shifts 0.931, flips 0.878, persistent false
    // boxes 0.349, precision at 50 0.947, at 200 0.748. The risks
    // alone have no check that fires on a smooth, still 4-scan track (not
    // measured). Floors below the measured figures.
    assert!(
        tot["false box (4 scans)"].rate() >= 0.25,
        "false boxes {}",
        tot["false box (4 scans)"]
    );
    assert!(
        tot["shift 2 m"].rate() >= 0.85,
        "shifts {}",
        tot["shift 2 m"]
    );
    assert!(tot["flip 180°"].rate() >= 0.8, "flips {}", tot["flip 180°"]);
    assert!(prec50 >= 0.85, "precision at 50 {prec50:.3}");
    assert!(prec200 >= 0.65, "precision at 200 {prec200:.3}");
}
