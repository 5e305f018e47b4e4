//! Simulated radar detector outputs: two views, `rafd` and `sira` (stand-ins
//! for the paper's RaFD and SIRA detectors on ego-Doppler-corrected
//! images, Section IV-B / Table III), each a noisy, incomplete, partly
//! wrong copy of one radar scan's truth boxes at t*, in the radar frame.
//!
//! Written by [`super::simulate`] as `radar_detections/<view>/<us>.json`,
//! one radlab-json document per radar scan (`frame: "radar"`, `kind:
//! "radar-detections"`, one scan with the scan's `timestamp_us`), so a
//! view's folder imports as one prediction version (`radlab import-labels
//! SEQ --file radar_detections/<view> --kind predictions`) and the radar
//! tracker and the
//! evaluation run on them as on the truth boxes. Detection boxes carry
//! `class`, `x`, `y`, `yaw`, `l`, `w`, `score` and `t_us` (the truth box's
//! t* for a detected vehicle; the time of the azimuth row nearest a false
//! positive), no `track_id`, no velocity, no `z`/`h` (a BEV detector).
//!
//! # Error model (per view, [`RadarDetectorView`])
//!
//! - **Misses** rise with range and occlusion: a truth box is detected with
//!   probability `p = (1 − miss) · f(r) · (1 − occlusion_weight · occ)`,
//!   `f(r) = 1` up to `range_full_m`, then falling linearly to `range_floor`
//!   at 100 m; `occ` is the share of the box's azimuth extent hidden behind
//!   nearer truth boxes ([`occluded_share`]; the simulator's rays stop at
//!   the first vehicle).
//! - **Position noise** in polar terms: range σ `range_sigma_m`, cross-range
//!   σ `range_sigma_m + r · azimuth_sigma_rad` (a spinning radar's azimuth
//!   beam widens with range).
//! - **Heading noise** σ `yaw_sigma_rad`, and a 180° flip with probability
//!   `flip` (a BEV box's front is ambiguous).
//! - **Size noise**: relative σ `size_sigma` on length and width.
//! - **False positives on clutter**: Poisson(`false_positives_per_scan`)
//!   boxes anchored on static structures (the world's obstacles) within
//!   80 m, car-sized, random heading, low scores (0.1-0.6, overlapping the
//!   true positives' low end, so a score threshold trades misses for false
//!   positives).
//! - **Scores** fall with range, position error, occlusion and a flip:
//!   `0.6 + 0.35 (1 − r/100) − 0.4 e − 0.3 occ − 0.1 flip + 0.05 n`,
//!   clamped to [0.05, 0.99].
//!
//! `rafd` is the better view (fewer misses and false positives, smaller
//! noise), as RaFD is the stronger detector in the paper (mAP@0.5 81.45 vs
//! 73.15). The figures are assumptions chosen to give the two views
//! distinct, plausible quality, not fits to the paper's detectors.
//!
//! Every draw comes from a ChaCha8 stream keyed by `(seed, scan, view)`,
//! with a fixed number of draws per truth box, so the output is a pure
//! function of the config.

use rand::Rng;
use rand_distr::{Distribution, Normal, Poisson};

use super::rng;
use crate::doppler::vehicle::sector_of_box;
use crate::labels::{LabelBox, LabelDocument, LabelFrame, LabelScan};

/// RNG stream of the radar detections (after the ids of [`rng::stream`]).
pub const RADAR_DETECTIONS_STREAM: u64 = 101;

/// One radar detector view (model in the module docs).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RadarDetectorView {
    /// Folder name below `radar_detections/`.
    pub name: &'static str,
    pub miss: f64,
    pub range_full_m: f64,
    pub range_floor: f64,
    pub occlusion_weight: f64,
    pub range_sigma_m: f64,
    pub azimuth_sigma_rad: f64,
    pub yaw_sigma_rad: f64,
    pub flip: f64,
    pub size_sigma: f64,
    pub false_positives_per_scan: f64,
}

/// The two views, `rafd` then `sira`.
pub fn radar_views() -> [RadarDetectorView; 2] {
    [
        RadarDetectorView {
            name: "rafd",
            miss: 0.04,
            range_full_m: 40.0,
            range_floor: 0.45,
            occlusion_weight: 0.7,
            range_sigma_m: 0.2,
            azimuth_sigma_rad: 0.004,
            yaw_sigma_rad: 0.05,
            flip: 0.03,
            size_sigma: 0.05,
            false_positives_per_scan: 0.8,
        },
        RadarDetectorView {
            name: "sira",
            miss: 0.08,
            range_full_m: 30.0,
            range_floor: 0.3,
            occlusion_weight: 0.85,
            range_sigma_m: 0.3,
            azimuth_sigma_rad: 0.006,
            yaw_sigma_rad: 0.08,
            flip: 0.06,
            size_sigma: 0.08,
            false_positives_per_scan: 1.6,
        },
    ]
}

/// Share of the azimuth extent of `all[i]` hidden behind the union of the
/// other boxes lying entirely nearer to the radar (0 when the radar is
/// inside the box).
pub fn occluded_share(i: usize, all: &[LabelBox]) -> f64 {
    let Some(s) = sector_of_box(&all[i], 0.0) else {
        return 0.0;
    };
    let mut iv: Vec<(f64, f64)> = all
        .iter()
        .enumerate()
        .filter(|(j, _)| *j != i)
        .filter_map(|(_, o)| sector_of_box(o, 0.0))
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
    (covered / (s.az_hi_rad - s.az_lo_rad).max(1e-12)).clamp(0.0, 1.0)
}

fn wrap_pi(a: f64) -> f64 {
    super::traj::wrap_pi(a)
}

/// Detections of `view` (index `view_index`) on radar scan `scan_index`:
/// `truth` the scan's truth boxes at t*, `clutter_xy` radar-frame positions
/// of static structures, `row_azimuth_t` (azimuth rad, time us) of the
/// scan's rows (for a false positive's `t_us`).
pub fn detect_radar(
    seed: u64,
    scan_index: u64,
    view_index: usize,
    view: &RadarDetectorView,
    truth: &[LabelBox],
    clutter_xy: &[(f64, f64)],
    row_azimuth_t: &[(f64, i64)],
) -> Vec<LabelBox> {
    let mut rng = rng::chacha(
        seed,
        RADAR_DETECTIONS_STREAM,
        scan_index * 16 + view_index as u64,
    );
    let std_normal = Normal::new(0.0, 1.0).expect("unit normal");
    let mut out = Vec::new();
    let mut draws = [0f64; 8];
    for (k, b) in truth.iter().enumerate() {
        for d in draws.iter_mut() {
            *d = std_normal.sample(&mut rng);
        }
        let u_det: f64 = rng.random();
        let u_flip: f64 = rng.random();
        let r = b.x.hypot(b.y);
        let occ = occluded_share(k, truth);
        let f_r = if r <= view.range_full_m {
            1.0
        } else {
            let t = ((r - view.range_full_m) / (100.0 - view.range_full_m)).clamp(0.0, 1.0);
            1.0 - (1.0 - view.range_floor) * t
        };
        let p = (1.0 - view.miss) * f_r * (1.0 - view.occlusion_weight * occ);
        if u_det > p {
            continue;
        }
        let (ax, ay) = if r > 1e-6 {
            (b.x / r, b.y / r)
        } else {
            (1.0, 0.0)
        };
        let sr = view.range_sigma_m * draws[0];
        let sc = (view.range_sigma_m + r * view.azimuth_sigma_rad) * draws[1];
        let (x, y) = (b.x + sr * ax - sc * ay, b.y + sr * ay + sc * ax);
        let flipped = u_flip < view.flip;
        let yaw = b.yaw
            + view.yaw_sigma_rad * draws[2]
            + if flipped { std::f64::consts::PI } else { 0.0 };
        let e = (x - b.x).hypot(y - b.y);
        let score = (0.6 + 0.35 * (1.0 - r / 100.0)
            - 0.4 * e
            - 0.3 * occ
            - if flipped { 0.1 } else { 0.0 }
            + 0.05 * draws[3])
            .clamp(0.05, 0.99);
        out.push(LabelBox {
            track_id: None,
            class: b.class.clone(),
            x,
            y,
            z: None,
            yaw: wrap_pi(yaw),
            l: (b.l * (1.0 + view.size_sigma * draws[4])).max(1.0),
            w: (b.w * (1.0 + view.size_sigma * draws[5])).max(0.8),
            h: None,
            vx: None,
            vy: None,
            score: Some(score),
            t_us: b.t_us,
            doppler: None,
            source: None,
            box_id: None,
            keyframe: None,
        });
    }
    let near: Vec<(f64, f64)> = clutter_xy
        .iter()
        .copied()
        .filter(|(x, y)| x.hypot(*y) < 80.0 && x.hypot(*y) > 3.0)
        .collect();
    let count = Poisson::new(view.false_positives_per_scan)
        .map(|p| p.sample(&mut rng) as usize)
        .unwrap_or(0);
    for _ in 0..count {
        if near.is_empty() {
            break;
        }
        let (cx, cy) = near[rng.random_range(0..near.len())];
        let (x, y) = (
            cx + rng.random_range(-2.0..2.0),
            cy + rng.random_range(-2.0..2.0),
        );
        let az = y.atan2(x);
        let t_us = row_azimuth_t
            .iter()
            .min_by(|a, b| wrap_pi(a.0 - az).abs().total_cmp(&wrap_pi(b.0 - az).abs()))
            .map(|a| a.1);
        out.push(LabelBox {
            track_id: None,
            class: "Car".to_string(),
            x,
            y,
            z: None,
            yaw: rng.random_range(-std::f64::consts::PI..std::f64::consts::PI),
            l: rng.random_range(3.5..5.0),
            w: rng.random_range(1.6..2.0),
            h: None,
            vx: None,
            vy: None,
            score: Some(rng.random_range(0.1..0.6)),
            t_us,
            doppler: None,
            source: None,
            box_id: None,
            keyframe: None,
        });
    }
    out
}

/// The radlab-json document of one view's detections on one scan.
pub fn detection_document(
    sequence: &str,
    timestamp_us: i64,
    boxes: Vec<LabelBox>,
) -> LabelDocument {
    let mut doc = LabelDocument::new(LabelFrame::Radar);
    doc.sequence = Some(sequence.to_string());
    doc.kind = Some("radar-detections".to_string());
    doc.scans.push(LabelScan {
        timestamp_us,
        ego: None,
        boxes,
    });
    doc
}

#[cfg(test)]
mod tests {
    use super::*;

    fn car(x: f64, y: f64) -> LabelBox {
        LabelBox {
            track_id: Some("t".into()),
            class: "Car".into(),
            x,
            y,
            z: None,
            yaw: 0.0,
            l: 4.5,
            w: 1.9,
            h: None,
            vx: None,
            vy: None,
            score: None,
            t_us: Some(5),
            doppler: None,
            source: None,
            box_id: None,
            keyframe: None,
        }
    }

    #[test]
    fn occlusion_share_of_a_box_behind_another() {
        let all = vec![car(10.0, 0.0), car(30.0, 0.0), car(30.0, 20.0)];
        assert_eq!(occluded_share(0, &all), 0.0);
        assert!(
            occluded_share(1, &all) > 0.99,
            "{}",
            occluded_share(1, &all)
        );
        assert_eq!(occluded_share(2, &all), 0.0);
    }

    /// Misses rise with range and occlusion; noise and false positives
    /// follow the view parameters; same inputs, same output.
    #[test]
    fn miss_rates_follow_range_and_occlusion() {
        let views = radar_views();
        for (vi, v) in views.iter().enumerate() {
            let near = vec![car(15.0, 0.0)];
            let far = vec![car(95.0, 0.0)];
            let hidden = vec![car(10.0, 0.0), car(30.0, 0.0)];
            let (mut n_near, mut n_far, mut n_hidden, mut fp) = (0, 0, 0, 0usize);
            let mut err2 = 0.0;
            let n = 2000u64;
            let clutter = [(20.0, 20.0)];
            for s in 0..n {
                let d = detect_radar(1, s, vi, v, &near, &clutter, &[(0.0, 9)]);
                let tp: Vec<_> = d.iter().filter(|b| b.t_us == Some(5)).collect();
                n_near += tp.len();
                fp += d.len() - tp.len();
                for b in &tp {
                    err2 += (b.x - 15.0).powi(2);
                }
                n_far += detect_radar(1, s, vi, v, &far, &[], &[])
                    .iter()
                    .filter(|b| b.t_us == Some(5))
                    .count();
                n_hidden += detect_radar(1, s, vi, v, &hidden, &[], &[])
                    .iter()
                    .filter(|b| (b.x - 30.0).abs() < 3.0)
                    .count();
            }
            let (pn, pf, ph) = (
                n_near as f64 / n as f64,
                n_far as f64 / n as f64,
                n_hidden as f64 / n as f64,
            );
            assert!((pn - (1.0 - v.miss)).abs() < 0.03, "{}: near {pn}", v.name);
            let expect_far = (1.0 - v.miss)
                * (1.0
                    - (1.0 - v.range_floor) * (95.0 - v.range_full_m) / (100.0 - v.range_full_m));
            assert!(
                (pf - expect_far).abs() < 0.04,
                "{}: far {pf} vs {expect_far}",
                v.name
            );
            // The box at 30 m behind the one at 10 m is fully hidden.
            let expect_hidden = (1.0 - v.miss) * (1.0 - v.occlusion_weight);
            assert!((ph - expect_hidden).abs() < 0.04, "{}: hidden {ph}", v.name);
            let rms = (err2 / n_near as f64).sqrt();
            assert!(
                (rms - v.range_sigma_m).abs() < 0.1 * v.range_sigma_m + 0.01,
                "{}: range rms {rms}",
                v.name
            );
            let fp_rate = fp as f64 / n as f64;
            assert!(
                (fp_rate - v.false_positives_per_scan).abs() < 0.1,
                "{}: fp {fp_rate}",
                v.name
            );
        }
        let a = detect_radar(
            3,
            7,
            0,
            &views[0],
            &[car(20.0, 3.0)],
            &[(5.0, 5.0)],
            &[(0.0, 1)],
        );
        let b = detect_radar(
            3,
            7,
            0,
            &views[0],
            &[car(20.0, 3.0)],
            &[(5.0, 5.0)],
            &[(0.0, 1)],
        );
        assert_eq!(a, b);
    }
}
