//! Radar tracking of the simulator's truth radar boxes with the three birth
//! priors (the project paper's Table III / Fig. 5 experiment on GT boxes):
//! zero init., the single-scan Doppler prior (`doppler.v_long` from
//! [`VehicleDopplerEstimator`] on the ego-Doppler-corrected scans, ego
//! velocity estimated by [`EgoVelocityEstimator`]) and the privileged
//! ground-truth velocity prior; evaluated against the same truth boxes with
//! [`radlab_core::metrics`].
//!
//! Figures are printed: `cargo test -p radlab-core --test integration --
//! radar_tracking:: --nocapture`. The 60 s table and throughput:
//! `cargo bench -p radlab-core --bench radar_tracking` (which includes this
//! file as a module for its helpers).

#![allow(dead_code)]

use std::collections::BTreeMap;

use radlab_core::Result;
use radlab_core::boreas::calib::parse_misc_calibrations;
use radlab_core::boreas::poses::PoseTrack;
use radlab_core::boreas::radar::{RadarDecodeOptions, decode_radar_png};
use radlab_core::doppler::{
    EgoParams, EgoVelocityEstimator, UndistortOptions, VehicleDopplerEstimator, VehicleParams,
    undistort,
};
use radlab_core::labels::{LabelDocument, LabelFrame, LabelScan};
use radlab_core::metrics::{
    EvalKind, MetricsReport, SpeedBinReport, TrackingReport, evaluate, frames_from_documents,
};
use radlab_core::sim::{Scenario, SimConfig, SimSink, simulate};
use radlab_core::tracking::radar::{
    BirthPrior, RadarTrackOptions, radar_tracker_config, track_radar, track_radar_with,
};

/// Keeps only what radar tracking needs: radar PNGs, the radar poses, the
/// truth radar boxes and the calibration (β).
#[derive(Debug, Default)]
pub struct RadarSink {
    pub radar_png: BTreeMap<String, Vec<u8>>,
    pub other: BTreeMap<String, Vec<u8>>,
}

impl SimSink for RadarSink {
    fn write_file(&mut self, path: &str, bytes: &[u8]) -> Result<()> {
        if path.starts_with("radar/") {
            self.radar_png.insert(path.to_string(), bytes.to_vec());
        } else if path == "groundtruth/radar_boxes.json"
            || path.starts_with("radar_detections/")
            || path == "applanix/radar_poses.csv"
            || path == "calib/misc_calibrations.yaml"
        {
            self.other.insert(path.to_string(), bytes.to_vec());
        }
        Ok(())
    }
}

/// A simulated drive's radar side.
#[derive(Debug)]
pub struct Drive {
    pub cfg: SimConfig,
    pub sink: RadarSink,
    pub truth: LabelDocument,
    pub poses: PoseTrack,
    pub beta_s: f64,
}

pub fn drive(scenario: Scenario, seconds: f64, seed: u64) -> Drive {
    let cfg = SimConfig {
        scenario,
        seconds,
        seed,
        tiny_lidar: true,
        ..SimConfig::default()
    };
    let mut sink = RadarSink::default();
    simulate(&cfg, &mut sink).unwrap();
    let truth = LabelDocument::from_json_slice(
        &sink.other["groundtruth/radar_boxes.json"],
        "radar_boxes.json",
    )
    .unwrap();
    let poses = PoseTrack::parse(
        std::str::from_utf8(&sink.other["applanix/radar_poses.csv"]).unwrap(),
        "radar_poses.csv",
    )
    .unwrap();
    let beta_s = parse_misc_calibrations(
        std::str::from_utf8(&sink.other["calib/misc_calibrations.yaml"]).unwrap(),
        "misc_calibrations.yaml",
    )
    .unwrap()
    .radar_doppler_beta_s;
    assert_eq!(sink.radar_png.len(), truth.scans.len());
    Drive {
        cfg,
        sink,
        truth,
        poses,
        beta_s,
    }
}

/// Which ego velocity corrects the scans before the per-vehicle estimate.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EgoSource {
    /// The simulator's truth (per scan `ego` of radar_boxes.json).
    Truth,
    /// [`EgoVelocityEstimator`] (published parameters), each scan gated by
    /// the previous scan's accepted estimate (srd's prior, docs/design/doppler.md §4.2).
    Estimated,
    /// As `Estimated` with `average_adjacent_pairs` (the doppler module's
    /// option against the grazing-incidence lag bias).
    EstimatedAveraged,
}

/// Statistics of the Doppler annotation.
#[derive(Debug, Clone, Default)]
pub struct DopplerStats {
    pub boxes: usize,
    pub estimated: usize,
    /// Estimated and |v_long − v_true| <= 2 m/s (v_true: truth velocity on
    /// the box heading).
    pub within_2mps: usize,
    pub moving_boxes: usize,
    pub moving_estimated: usize,
    pub ego_error_median_mps: f64,
    pub ego_error_max_mps: f64,
    /// Median of v_long − v_true over the estimated boxes, m/s (the bias).
    pub v_long_error_median_mps: f64,
    /// Median of |v_long − v_true|, m/s.
    pub v_long_abs_error_median_mps: f64,
    /// v_long − v_true of the estimated boxes with their range (m) and
    /// aspect |cos(azimuth − yaw)| (1: seen end-on, 0: broadside).
    pub errors: Vec<(f64, f64, f64)>,
}

fn quantile(v: &[f64], q: f64) -> f64 {
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    if s.is_empty() {
        return f64::NAN;
    }
    s[((s.len() - 1) as f64 * q).round() as usize]
}

/// The truth scans with `doppler` set on every box from the drive's radar
/// scans.
pub fn annotate_doppler(d: &Drive, ego: EgoSource) -> (Vec<LabelScan>, DopplerStats) {
    annotate_doppler_with(d, ego, VehicleParams::paper(d.beta_s))
}

/// [`annotate_doppler`] with other per-vehicle parameters (diagnosis).
pub fn annotate_doppler_with(
    d: &Drive,
    ego: EgoSource,
    params: VehicleParams,
) -> (Vec<LabelScan>, DopplerStats) {
    let opts = RadarDecodeOptions::default();
    let mut st = DopplerStats::default();
    let mut ego_est: Option<EgoVelocityEstimator> = None;
    let mut veh: Option<VehicleDopplerEstimator> = None;
    let mut prior = None;
    let mut ego_err = Vec::new();
    let mut v_err = Vec::new();
    let mut out = Vec::with_capacity(d.truth.scans.len());
    for ((name, png), t) in d.sink.radar_png.iter().zip(&d.truth.scans) {
        let scan = decode_radar_png(png, name, &opts).unwrap();
        assert_eq!(scan.timestamp_us(), t.timestamp_us);
        let g = t.ego.unwrap();
        let (vx, vy) = match ego {
            EgoSource::Truth => (g.vx, g.vy),
            EgoSource::Estimated | EgoSource::EstimatedAveraged => {
                let est = ego_est.get_or_insert_with(|| {
                    let mut p = EgoParams::published(d.beta_s);
                    p.average_adjacent_pairs = ego == EgoSource::EstimatedAveraged;
                    EgoVelocityEstimator::new(p, scan.num_bins, scan.resolution_m).unwrap()
                });
                let e = est.estimate(&scan, prior).unwrap();
                if e.accepted {
                    prior = e.velocity_mps();
                }
                (e.vx_mps, e.vy_mps)
            }
        };
        ego_err.push((vx - g.vx).hypot(vy - g.vy));
        let corr = undistort(&scan, vx, vy, &UndistortOptions::doppler_only(d.beta_s)).unwrap();
        let v = veh.get_or_insert_with(|| {
            VehicleDopplerEstimator::new(params, scan.num_bins, scan.resolution_m).unwrap()
        });
        let res = v.estimate_scan(&corr, &t.boxes).unwrap();
        let mut s = t.clone();
        for (b, r) in s.boxes.iter_mut().zip(&res) {
            b.doppler = Some(r.to_label());
            let v_true = b.vx.unwrap() * b.yaw.cos() + b.vy.unwrap() * b.yaw.sin();
            st.boxes += 1;
            let moving = v_true.abs() > 2.0;
            st.moving_boxes += moving as usize;
            if let Some(v) = r.v_long_mps {
                st.estimated += 1;
                st.moving_estimated += moving as usize;
                st.within_2mps += ((v - v_true).abs() <= 2.0) as usize;
                v_err.push(v - v_true);
                let aspect = (b.y.atan2(b.x) - b.yaw).cos().abs();
                st.errors.push((v - v_true, b.x.hypot(b.y), aspect));
            }
        }
        out.push(s);
    }
    st.ego_error_median_mps = quantile(&ego_err, 0.5);
    st.ego_error_max_mps = quantile(&ego_err, 1.0);
    st.v_long_error_median_mps = quantile(&v_err, 0.5);
    let abs: Vec<f64> = v_err.iter().map(|e| e.abs()).collect();
    st.v_long_abs_error_median_mps = quantile(&abs, 0.5);
    (out, st)
}

/// The detections of radar detector view `view` (`rafd`, `sira`), one
/// scan per truth scan (same timestamps).
pub fn detection_scans(d: &Drive, view: &str) -> Vec<LabelScan> {
    d.truth
        .scans
        .iter()
        .map(|t| {
            let name = format!("radar_detections/{view}/{}.json", t.timestamp_us);
            let doc = LabelDocument::from_json_slice(&d.sink.other[&name], &name).unwrap();
            assert_eq!(doc.scans.len(), 1, "{name}");
            assert_eq!(doc.scans[0].timestamp_us, t.timestamp_us, "{name}");
            doc.scans.into_iter().next().unwrap()
        })
        .collect()
}

/// `doppler` set on every box of `scans` (any boxes: truth or detections),
/// scans corrected with the estimated ego velocity (averaged pairs, chained
/// prior, as the doppler job does).
pub fn annotate_scans(d: &Drive, scans: &[LabelScan], params: VehicleParams) -> Vec<LabelScan> {
    let opts = RadarDecodeOptions::default();
    let mut ego_est: Option<EgoVelocityEstimator> = None;
    let mut veh: Option<VehicleDopplerEstimator> = None;
    let mut prior = None;
    let mut out = Vec::with_capacity(scans.len());
    for ((name, png), t) in d.sink.radar_png.iter().zip(scans) {
        let scan = decode_radar_png(png, name, &opts).unwrap();
        assert_eq!(scan.timestamp_us(), t.timestamp_us);
        let est = ego_est.get_or_insert_with(|| {
            let mut p = EgoParams::published(d.beta_s);
            p.average_adjacent_pairs = true;
            EgoVelocityEstimator::new(p, scan.num_bins, scan.resolution_m).unwrap()
        });
        let e = est.estimate(&scan, prior).unwrap();
        if e.accepted {
            prior = e.velocity_mps();
        }
        let corr = undistort(
            &scan,
            e.vx_mps,
            e.vy_mps,
            &UndistortOptions::doppler_only(d.beta_s),
        )
        .unwrap();
        let v = veh.get_or_insert_with(|| {
            VehicleDopplerEstimator::new(params, scan.num_bins, scan.resolution_m).unwrap()
        });
        let res = v.estimate_scan(&corr, &t.boxes).unwrap();
        let mut s = t.clone();
        for (b, r) in s.boxes.iter_mut().zip(&res) {
            b.doppler = Some(r.to_label());
        }
        out.push(s);
    }
    out
}

/// [`track_and_evaluate`] with explicit tracker options.
pub fn track_and_evaluate_with(
    d: &Drive,
    scans: &[LabelScan],
    prior: BirthPrior,
    opts: &RadarTrackOptions,
) -> MetricsReport {
    let out = track_radar_with(scans, &d.poses, prior, &radar_tracker_config(), opts).unwrap();
    let mut pred = LabelDocument::new(LabelFrame::Radar);
    pred.scans = out;
    let frames =
        frames_from_documents(&d.truth, &pred, "radar_boxes.json", prior.as_str()).unwrap();
    evaluate(&frames, EvalKind::Tracking)
}

/// One Table III line: HOTA, MOTA, IDF1, IDSW, MAE_V overall, then per
/// speed bin HOTA / MOTA / MAE_V.
pub fn print_table3_row(input: &str, prior: BirthPrior, r: &MetricsReport) {
    let t = r.tracking.as_ref().unwrap();
    let mut line = format!(
        "{input:<6} {:<20} HOTA {:>6.2} MOTA {:>7.2} IDF1 {:>6.2} IDSW {:>5} MAE_V {:>6.2} |",
        prior.as_str(),
        100.0 * t.HOTA,
        100.0 * t.MOTA,
        100.0 * t.IDF1,
        t.IDSW,
        t.MAE_V.unwrap_or(f64::NAN)
    );
    for b in &r.speed_bins {
        if b.frames == 0 {
            continue;
        }
        let f = |v: Option<f64>, k: f64| v.map_or("-".to_string(), |v| format!("{:.1}", k * v));
        line += &format!(
            " [{}-{}) HOTA {} MOTA {} MAE_V {} |",
            b.min_mps,
            b.max_mps.map_or("inf".to_string(), |m| m.to_string()),
            f(b.HOTA, 100.0),
            f(b.MOTA, 100.0),
            f(b.MAE_V, 1.0)
        );
    }
    println!("{line}");
}

/// Tracks `scans` with `prior` and evaluates the tracks against the truth.
pub fn track_and_evaluate(
    d: &Drive,
    scans: &[LabelScan],
    prior: BirthPrior,
) -> (Vec<LabelScan>, MetricsReport) {
    let out = track_radar(scans, &d.poses, prior, &radar_tracker_config()).unwrap();
    let mut pred = LabelDocument::new(LabelFrame::Radar);
    pred.scans = out.clone();
    let frames =
        frames_from_documents(&d.truth, &pred, "radar_boxes.json", prior.as_str()).unwrap();
    (out, evaluate(&frames, EvalKind::Tracking))
}

pub fn print_header() {
    eprintln!(
        "{:<12} {:>7} {:>7} {:>7} {:>7} {:>7} {:>6} {:>6} {:>6} {:>6} {:>7}",
        "prior", "HOTA", "DetA", "AssA", "MOTA", "IDF1", "IDSW", "Frag", "FP", "FN", "MAE_V"
    );
}

pub fn print_row(prior: BirthPrior, t: &TrackingReport) {
    eprintln!(
        "{:<12} {:>7.2} {:>7.2} {:>7.2} {:>7.2} {:>7.2} {:>6} {:>6} {:>6} {:>6} {:>7.3}",
        prior.as_str(),
        100.0 * t.HOTA,
        100.0 * t.DetA,
        100.0 * t.AssA,
        100.0 * t.MOTA,
        100.0 * t.IDF1,
        t.IDSW,
        t.Frag,
        t.FP,
        t.FN,
        t.MAE_V.unwrap_or(f64::NAN)
    );
}

pub fn print_bins(prior: BirthPrior, bins: &[SpeedBinReport]) {
    for b in bins {
        let f = |v: Option<f64>, k: f64| v.map_or("-".to_string(), |v| format!("{:.2}", k * v));
        eprintln!(
            "  {:<12} speed [{:>2}, {:>3}) m/s: frames {:>4}  MOTA {:>8}  IDF1 {:>7}  IDSW/1000 {:>7}  MAE_V {:>6}",
            prior.as_str(),
            b.min_mps,
            b.max_mps.map_or("inf".to_string(), |m| m.to_string()),
            b.frames,
            f(b.MOTA, 100.0),
            f(b.IDF1, 100.0),
            f(b.IDSW_per_1000, 1.0),
            f(b.MAE_V, 1.0)
        );
    }
}

pub fn print_doppler_stats(tag: &str, st: &DopplerStats) {
    eprintln!(
        "doppler [{tag}]: boxes {}, estimated {} ({:.1} %), within 2 m/s {} ({:.1} % of estimated); moving (> 2 m/s) boxes {}, estimated {} ({:.1} %); v_long error median {:+.2} m/s, |error| median {:.2} m/s; ego error median {:.3} m/s, max {:.3} m/s",
        st.boxes,
        st.estimated,
        100.0 * st.estimated as f64 / st.boxes.max(1) as f64,
        st.within_2mps,
        100.0 * st.within_2mps as f64 / st.estimated.max(1) as f64,
        st.moving_boxes,
        st.moving_estimated,
        100.0 * st.moving_estimated as f64 / st.moving_boxes.max(1) as f64,
        st.v_long_error_median_mps,
        st.v_long_abs_error_median_mps,
        st.ego_error_median_mps,
        st.ego_error_max_mps
    );
}

/// Median v_long error by range and by aspect (where the Doppler speed
/// errs).
pub fn print_doppler_error_breakdown(tag: &str, st: &DopplerStats) {
    let med = |f: &dyn Fn(&(f64, f64, f64)) -> bool| {
        let e: Vec<f64> = st.errors.iter().filter(|x| f(x)).map(|x| x.0).collect();
        (e.len(), quantile(&e, 0.5))
    };
    let mut line = format!("doppler error [{tag}] median (n) by range:");
    for (lo, hi) in [(0.0, 25.0), (25.0, 50.0), (50.0, 75.0), (75.0, 110.0)] {
        let (n, m) = med(&|x| x.1 >= lo && x.1 < hi);
        line += &format!(" [{lo}, {hi}) m {m:+.2} ({n});");
    }
    line += " by aspect |cos(az - yaw)|:";
    for (lo, hi) in [(0.0, 0.5), (0.5, 0.9), (0.9, 0.99), (0.99, 1.01)] {
        let (n, m) = med(&|x| x.2 >= lo && x.2 < hi);
        line += &format!(" [{lo}, {hi}) {m:+.2} ({n});");
    }
    eprintln!("{line}");
}

/// Diagnosis: the same scans with every *available* Doppler speed replaced
/// by the truth speed along the box heading (the estimator's availability,
/// none of its error).
pub fn with_exact_doppler_values(scans: &[LabelScan]) -> Vec<LabelScan> {
    let mut out = scans.to_vec();
    for s in &mut out {
        for b in &mut s.boxes {
            let v_true = b.vx.unwrap() * b.yaw.cos() + b.vy.unwrap() * b.yaw.sin();
            if let Some(d) = b.doppler.as_mut()
                && d.v_long.is_some()
            {
                d.v_long = Some(v_true);
            }
        }
    }
    out
}

/// Tracks in an output and how many of them were born from a box with a
/// Doppler speed (`doppler.v_long` not null on the track's first box).
pub fn births(out: &[LabelScan]) -> (usize, usize) {
    let mut seen = std::collections::HashSet::new();
    let (mut n, mut with) = (0, 0);
    for s in out {
        for b in &s.boxes {
            if seen.insert(b.track_id.clone().unwrap()) {
                n += 1;
                with += b.doppler.and_then(|d| d.v_long).is_some() as usize;
            }
        }
    }
    (n, with)
}

/// Runs the three priors and prints the table; returns the reports in
/// [`BirthPrior::ALL`] order.
pub fn table(d: &Drive, scans: &[LabelScan]) -> Vec<MetricsReport> {
    eprintln!(
        "{} {} s seed {}: {} scans, {} truth boxes",
        d.cfg.scenario,
        d.cfg.seconds,
        d.cfg.seed,
        d.truth.scans.len(),
        d.truth.scans.iter().map(|s| s.boxes.len()).sum::<usize>()
    );
    let reports: Vec<MetricsReport> = BirthPrior::ALL
        .iter()
        .map(|&p| {
            let (out, r) = track_and_evaluate(d, scans, p);
            let (n, with) = births(&out);
            eprintln!(
                "{:<12} tracks {n}, born from a box with a Doppler speed {with}, without {}",
                p.as_str(),
                n - with
            );
            r
        })
        .collect();
    print_header();
    for (p, r) in BirthPrior::ALL.iter().zip(&reports) {
        print_row(*p, r.tracking.as_ref().unwrap());
    }
    for (p, r) in BirthPrior::ALL.iter().zip(&reports) {
        print_bins(*p, &r.speed_bins);
    }
    reports
}

#[test]
fn highway_truth_boxes_with_three_priors() {
    let d = drive(Scenario::Highway, 30.0, 21);
    let (scans, st) = annotate_doppler(&d, EgoSource::Estimated);
    print_doppler_stats("estimated ego", &st);
    let reports = table(&d, &scans);
    let t: Vec<&TrackingReport> = reports
        .iter()
        .map(|r| r.tracking.as_ref().unwrap())
        .collect();
    let (zero, dop, gt) = (t[0], t[1], t[2]);
    assert!(st.boxes >= 500, "{} truth boxes", st.boxes);

    // The ground-truth prior on exact boxes: every box is there, so only
    // association can lose MOTA.
    assert!(gt.MOTA > 0.95, "GT prior MOTA {}", gt.MOTA);
    // The aims.
    assert!(
        dop.MOTA >= zero.MOTA + 0.10,
        "Doppler MOTA {} vs zero {}",
        dop.MOTA,
        zero.MOTA
    );
    assert!(
        dop.MOTA >= 0.97 * gt.MOTA,
        "Doppler MOTA {} vs 97 % of GT {}",
        dop.MOTA,
        gt.MOTA
    );
    assert!(dop.IDSW < zero.IDSW, "IDSW {} vs {}", dop.IDSW, zero.IDSW);
    assert!(dop.MAE_V.unwrap() < zero.MAE_V.unwrap());
}

/// The Doppler prior reads only `doppler`: removing the truth velocities
/// changes nothing; and the output keeps the scans' order and timestamps
/// with unique track ids per scan and no more boxes than the input.
#[test]
fn doppler_prior_does_not_see_truth_velocity() {
    let d = drive(Scenario::Highway, 6.0, 5);
    let (scans, _) = annotate_doppler(&d, EgoSource::Truth);
    let (with_v, _) = track_and_evaluate(&d, &scans, BirthPrior::Doppler);
    let mut stripped = scans.clone();
    for s in &mut stripped {
        for b in &mut s.boxes {
            b.vx = None;
            b.vy = None;
        }
    }
    let without = track_radar(
        &stripped,
        &d.poses,
        BirthPrior::Doppler,
        &radar_tracker_config(),
    )
    .unwrap();
    assert_eq!(with_v, without);
    assert_eq!(with_v.len(), scans.len());
    let mut n_out = 0;
    for (o, i) in with_v.iter().zip(&scans) {
        assert_eq!(o.timestamp_us, i.timestamp_us);
        assert!(o.boxes.len() <= i.boxes.len());
        let mut ids: Vec<&str> = o
            .boxes
            .iter()
            .map(|b| b.track_id.as_deref().unwrap())
            .collect();
        ids.sort_unstable();
        ids.dedup();
        assert_eq!(ids.len(), o.boxes.len());
        n_out += o.boxes.len();
    }
    assert!(n_out > 0);
    // The ground-truth prior without velocities is zero init.
    let gt_stripped = track_radar(
        &stripped,
        &d.poses,
        BirthPrior::GroundTruth,
        &radar_tracker_config(),
    )
    .unwrap();
    let zero = track_radar(&scans, &d.poses, BirthPrior::Zero, &radar_tracker_config()).unwrap();
    assert_eq!(gt_stripped, zero);
}

/// The radar detector views are written per scan, parse, and track: on a
/// short highway drive the Doppler prior (re-centred estimator, estimated
/// ego) and Doppler as a measurement beat zero init. on MOTA and MAE_V for
/// truth boxes and for both detector views, and `rafd` (the better view)
/// tracks better than `sira`. Figures printed with `--nocapture`; the long
/// tables: `cargo bench -p radlab-core --bench radar_table3`.
#[test]
fn detector_views_track_with_doppler() {
    let d = drive(Scenario::Highway, 12.0, 31);
    let params = VehicleParams::recentred(d.beta_s);
    let opts = RadarTrackOptions::default();
    let mut mota_by_view = Vec::new();
    for input in ["truth", "rafd", "sira"] {
        let scans = if input == "truth" {
            d.truth.scans.clone()
        } else {
            detection_scans(&d, input)
        };
        if input != "truth" {
            // Detections: no ids, no velocities, scores in (0, 1), a t_us.
            let n: usize = scans.iter().map(|s| s.boxes.len()).sum();
            assert!(n > 100, "{input}: {n} detections");
            for b in scans.iter().flat_map(|s| &s.boxes) {
                assert!(b.track_id.is_none() && b.vx.is_none());
                assert!(b.score.is_some_and(|s| s > 0.0 && s < 1.0));
                assert!(b.t_us.is_some());
            }
        }
        let ann = annotate_scans(&d, &scans, params);
        let r: Vec<MetricsReport> = [
            BirthPrior::Zero,
            BirthPrior::Doppler,
            BirthPrior::DopplerMeasurement,
        ]
        .iter()
        .map(|&p| {
            let r = track_and_evaluate_with(&d, &ann, p, &opts);
            print_table3_row(input, p, &r);
            r
        })
        .collect();
        let t: Vec<&TrackingReport> = r.iter().map(|r| r.tracking.as_ref().unwrap()).collect();
        let (zero, dop, meas) = (t[0], t[1], t[2]);
        assert!(
            dop.MOTA > zero.MOTA + 0.05,
            "{input}: {} vs {}",
            dop.MOTA,
            zero.MOTA
        );
        assert!(
            meas.MOTA > zero.MOTA + 0.05,
            "{input}: {} vs {}",
            meas.MOTA,
            zero.MOTA
        );
        assert!(dop.MAE_V.unwrap() < 0.5 * zero.MAE_V.unwrap(), "{input}");
        assert!(meas.MAE_V.unwrap() < 0.5 * zero.MAE_V.unwrap(), "{input}");
        // Every bin with frames has a HOTA.
        for b in &r[1].speed_bins {
            assert_eq!(b.HOTA.is_some(), b.frames > 0);
        }
        mota_by_view.push(dop.MOTA);
    }
    assert!(
        mota_by_view[1] > mota_by_view[2],
        "rafd vs sira {mota_by_view:?}"
    );
    assert!(
        mota_by_view[0] > mota_by_view[1],
        "truth vs rafd {mota_by_view:?}"
    );
}
