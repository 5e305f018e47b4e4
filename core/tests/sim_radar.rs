//! Faithfulness checks of the simulated radar: layout against the real RAS6
//! frame, vehicle returns inside the truth boxes at t*, the Doppler range
//! shift between up/down rows, and determinism of every written byte.

use std::collections::BTreeMap;
use std::hash::{Hash, Hasher};

use radlab_core::boreas::radar::{self, RadarDecodeOptions, RadarScan};
use radlab_core::labels::{LabelBox, LabelDocument};
use radlab_core::sim::{MemorySink, Scenario, SimConfig, simulate};

use crate::paths;

fn sim(scenario: Scenario, seconds: f64, seed: u64) -> MemorySink {
    let cfg = SimConfig {
        scenario,
        seconds,
        seed,
        tiny_lidar: true,
        ..SimConfig::default()
    };
    let mut sink = MemorySink::default();
    simulate(&cfg, &mut sink).unwrap();
    sink
}

fn scans(sink: &MemorySink) -> Vec<RadarScan> {
    sink.files
        .iter()
        .filter(|(k, _)| k.starts_with("radar/"))
        .map(|(k, v)| radar::decode_radar_png(v, k, &RadarDecodeOptions::default()).unwrap())
        .collect()
}

/// Median of the power bytes per 480-bin segment.
fn segment_medians(scan: &RadarScan) -> Vec<u8> {
    (0..14)
        .map(|seg| {
            let mut v: Vec<u8> = (0..scan.num_azimuths())
                .flat_map(|r| scan.row_power(r)[seg * 480..(seg + 1) * 480].to_vec())
                .collect();
            v.sort_unstable();
            v[v.len() / 2]
        })
        .collect()
}

#[test]
fn simulated_png_follows_the_real_ras6_layout() {
    let real_bytes =
        std::fs::read(paths::fixtures().join("data/real/ras6_polar_stationary.png")).unwrap();
    let real = radar::decode_radar_png(
        &real_bytes,
        "ras6_polar_stationary.png",
        &RadarDecodeOptions::default(),
    )
    .unwrap();
    let sink = sim(Scenario::Highway, 1.2, 11);
    let (name, bytes) = sink
        .files
        .iter()
        .find(|(k, _)| k.starts_with("radar/"))
        .unwrap();
    // Raw PNG header: 8-bit grey, 6859 x 400, like the real file.
    let header = |b: &[u8]| {
        let d = png::Decoder::new(std::io::Cursor::new(b.to_vec()));
        let r = d.read_info().unwrap();
        let i = r.info();
        (i.width, i.height, i.color_type, i.bit_depth)
    };
    assert_eq!(header(bytes), header(&real_bytes));
    assert_eq!(header(bytes).0, 6859);
    let s = radar::decode_radar_png(bytes, name, &RadarDecodeOptions::default()).unwrap();
    assert_eq!(s.num_azimuths(), real.num_azimuths());
    assert_eq!(s.num_bins, real.num_bins);
    assert_eq!(s.resolution_m, real.resolution_m);
    assert_eq!(s.encoders, real.encoders, "encoder 7 + 14 i");
    // File name = row 199's timestamp.
    assert_eq!(name, &format!("radar/{}.png", s.timestamps_us[199]));
    // Chirp bytes alternate strictly between 0 and 255 (like the real frame).
    for sc in [&s, &real] {
        assert!(sc.chirp_bytes.iter().all(|&c| c == 0 || c == 255));
        assert!(sc.chirp_bytes.windows(2).all(|w| w[0] != w[1]));
    }
    // Row spacing: real median 625 us; simulated exactly 625 us.
    let mut real_dt: Vec<i64> = real.timestamps_us.windows(2).map(|w| w[1] - w[0]).collect();
    real_dt.sort_unstable();
    assert_eq!(real_dt[real_dt.len() / 2], 625);
    assert!(s.timestamps_us.windows(2).all(|w| w[1] - w[0] == 625));
    let span_real = real.timestamps_us[399] - real.timestamps_us[0];
    let span_sim = s.timestamps_us[399] - s.timestamps_us[0];
    assert!(
        (span_real - span_sim).abs() < 1000,
        "scan spans {span_real} vs {span_sim} us"
    );
    // Both parities occur over a drive (random per scan).
    let all = scans(&sink);
    let parities: std::collections::BTreeSet<u8> = all.iter().map(|x| x.chirp_bytes[0]).collect();
    eprintln!(
        "first-row chirp bytes over {} scans: {parities:?}",
        all.len()
    );
    // Power: noise floor per 21 m segment close to the real frame's.
    let m_real = segment_medians(&real);
    let m_sim = segment_medians(&s);
    let max_sim = *s.power.iter().max().unwrap();
    eprintln!(
        "segment medians real {m_real:?}\nsegment medians sim  {m_sim:?}\nmax power real {} sim {max_sim}",
        real.power.iter().max().unwrap()
    );
    for (a, b) in m_real.iter().zip(&m_sim).skip(2) {
        assert!(
            (*a as i32 - *b as i32).abs() <= 6,
            "noise floor {b} vs real {a}"
        );
    }
    assert!(
        (100..=200).contains(&max_sim),
        "max power {max_sim} (real 160)"
    );
}

/// Whether radar-frame point (x, y) lies in box b (yaw from +x toward +y).
fn inside(b: &LabelBox, x: f64, y: f64, margin: f64) -> bool {
    let (s, c) = b.yaw.sin_cos();
    let dx = x - b.x;
    let dy = y - b.y;
    let u = c * dx + s * dy;
    let v = -s * dx + c * dy;
    u.abs() <= b.l / 2.0 + margin && v.abs() <= b.w / 2.0 + margin
}

/// Mean power (u8 and linear) inside the boxes of `doc` and in the
/// background (5..100 m, ≥ 4 m from any box). With `doppler`, each row's
/// pixel at measured range r_k is tested at its true range
/// r_k − s·β·rdot (s = +1 up, −1 down; rdot from the box's absolute velocity
/// minus the scan's ego velocity, both in radar axes): the returns of a
/// moving vehicle are displaced by its own Doppler shift, alternately
/// nearer and farther.
fn box_power(sink: &MemorySink, doc_path: &str, doppler: bool) -> (f64, f64, f64, f64, usize) {
    let doc = LabelDocument::from_json_slice(&sink.files[doc_path], doc_path).unwrap();
    let by_ts: BTreeMap<i64, &radlab_core::labels::LabelScan> =
        doc.scans.iter().map(|s| (s.timestamp_us, s)).collect();
    let beta = 0.049;
    let (mut in_sum, mut in_n, mut in_lin) = (0f64, 0usize, 0f64);
    let (mut bg_sum, mut bg_n, mut bg_lin) = (0f64, 0usize, 0f64);
    for scan in scans(sink) {
        let truth = by_ts[&scan.timestamp_us()];
        let ego = truth.ego.unwrap();
        for row in 0..scan.num_azimuths() {
            let az = scan.azimuth_rad(row);
            let (sa, ca) = az.sin_cos();
            let sign = if scan.chirp_bytes[row] == 255 {
                1.0
            } else {
                -1.0
            };
            let shifts: Vec<f64> = truth
                .boxes
                .iter()
                .map(|b| {
                    if doppler {
                        sign * beta
                            * ((b.vx.unwrap() - ego.vx) * ca + (b.vy.unwrap() - ego.vy) * sa)
                    } else {
                        0.0
                    }
                })
                .collect();
            let p = scan.row_power(row);
            for (k, &v) in p.iter().enumerate().take(2300).skip(115) {
                let r = scan.range_m(k);
                let lin = 10f64.powf(v as f64 / 20.0);
                let hit = |margin: f64| {
                    truth
                        .boxes
                        .iter()
                        .zip(&shifts)
                        .any(|(b, dr)| inside(b, (r - dr) * ca, (r - dr) * sa, margin))
                };
                if hit(0.0) {
                    in_sum += v as f64;
                    in_lin += lin;
                    in_n += 1;
                } else if !hit(4.0) {
                    bg_sum += v as f64;
                    bg_lin += lin;
                    bg_n += 1;
                }
            }
        }
    }
    (
        in_sum / in_n as f64,
        bg_sum / bg_n as f64,
        in_lin / in_n as f64,
        bg_lin / bg_n as f64,
        in_n,
    )
}

#[test]
fn vehicle_power_inside_truth_boxes_is_far_above_background() {
    for scenario in [Scenario::Highway, Scenario::Urban] {
        let sink = sim(scenario, 2.0, 5);
        let mut report = Vec::new();
        for (doc, doppler) in [
            ("groundtruth/radar_boxes.json", false),
            ("groundtruth/radar_boxes.json", true),
            ("groundtruth/radar_boxes_nearest_lidar.json", true),
        ] {
            let (inside_u8, bg_u8, inside_lin, bg_lin, n) = box_power(&sink, doc, doppler);
            let ratio_u8 = inside_u8 / bg_u8;
            let ratio_lin = inside_lin / bg_lin;
            eprintln!(
                "{scenario}: {doc} (target Doppler applied: {doppler}): mean power inside boxes {inside_u8:.1} vs background {bg_u8:.1} (u8 ratio {ratio_u8:.2}, linear-power ratio {ratio_lin:.1}, {n} box pixels)"
            );
            report.push((ratio_u8, ratio_lin));
        }
        let (raw, at_t_star, nearest) = (report[0], report[1], report[2]);
        assert!(raw.0 > 1.4 && raw.1 > 5.0, "{scenario}: raw {raw:?}");
        assert!(
            at_t_star.0 > 1.5 && at_t_star.1 > 10.0,
            "{scenario}: t* {at_t_star:?}"
        );
        assert!(
            at_t_star.0 >= raw.0,
            "applying each target's Doppler shift must not lower the in-box power"
        );
        assert!(
            at_t_star.0 > nearest.0,
            "{scenario}: boxes at t* must fit the returns better than nearest-lidar boxes"
        );
    }
}

/// Zero-mean, thresholded profile between bins lo..hi.
fn features(p: &[u8], lo: usize, hi: usize) -> Vec<f64> {
    let mut sorted: Vec<u8> = p[lo..hi].to_vec();
    sorted.sort_unstable();
    let med = sorted[sorted.len() / 2] as f64;
    p[lo..hi]
        .iter()
        .map(|&v| (v as f64 - med - 25.0).max(0.0))
        .collect()
}

/// Lag d (sub-bin, parabolic) maximising Σ a[k]·b[k + d] for |d| ≤ pad.
fn best_lag(a: &[f64], b: &[f64], pad: i64) -> Option<f64> {
    let n = a.len() as i64;
    let corr = |d: i64| -> f64 {
        (0..n)
            .filter(|&k| k + d >= 0 && k + d < n)
            .map(|k| a[k as usize] * b[(k + d) as usize])
            .sum()
    };
    let cs: Vec<f64> = (-pad..=pad).map(corr).collect();
    let (imax, &cmax) = cs.iter().enumerate().max_by(|x, y| x.1.total_cmp(y.1))?;
    if cmax <= 0.0 || imax == 0 || imax + 1 == cs.len() {
        return None;
    }
    let (l, c, r) = (cs[imax - 1], cs[imax], cs[imax + 1]);
    let den = l - 2.0 * c + r;
    let frac = if den.abs() > 1e-12 {
        0.5 * (l - r) / den
    } else {
        0.0
    };
    Some(imax as f64 - pad as f64 + frac)
}

#[test]
fn up_down_range_shift_matches_beta_times_ego_radial_velocity() {
    let sink = sim(Scenario::Highway, 1.5, 21);
    let beta = 0.049;
    let ego: serde_json::Value =
        serde_json::from_slice(&sink.files["groundtruth/ego_velocity.json"]).unwrap();
    let ego_by_ts: BTreeMap<i64, (f64, f64)> = ego["scans"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| {
            (
                s["timestamp_us"].as_i64().unwrap(),
                (s["vx"].as_f64().unwrap(), s["vy"].as_f64().unwrap()),
            )
        })
        .collect();
    // For three consecutive rows i-1, i, i+1 the adjacent-pair lags are
    // g + s·δ and g − s·δ, with g the geometric shift between neighbouring
    // azimuths (a guard rail's range changes with azimuth) and δ = 2βu/res
    // the Doppler shift between an up row and the following down row; so
    // (lag(i,i+1) − lag(i−1,i))/2 = ∓δ isolates the Doppler term.
    let mut errors = Vec::new();
    let (mut ata, mut atb) = (
        nalgebra::Matrix2::<f64>::zeros(),
        nalgebra::Vector2::<f64>::zeros(),
    );
    let mut truth_v = Vec::new();
    for scan in scans(&sink) {
        let (vx, vy) = ego_by_ts[&scan.timestamp_us()];
        truth_v.push((vx, vy));
        // Clutter window 4 .. 60 m.
        let (lo, hi) = (98, 1376);
        let feats: Vec<Vec<f64>> = (0..scan.num_azimuths())
            .map(|i| features(scan.row_power(i), lo, hi))
            .collect();
        let lags: Vec<Option<f64>> = (0..scan.num_azimuths() - 1)
            .map(|i| best_lag(&feats[i], &feats[i + 1], 100))
            .collect();
        for i in 1..scan.num_azimuths() - 1 {
            let (Some(l0), Some(l1)) = (lags[i - 1], lags[i]) else {
                continue;
            };
            let th = scan.azimuth_rad(i);
            // Row i up: features in row i+1 (down) sit δ farther: lag(i,i+1) = g + δ, lag(i−1,i) = g − δ.
            let sign = if scan.chirp_bytes[i] == 255 {
                1.0
            } else {
                -1.0
            };
            let delta_bins = sign * 0.5 * (l1 - l0);
            let u_meas = delta_bins * scan.resolution_m / (2.0 * beta);
            let u_true = vx * th.cos() + vy * th.sin();
            errors.push(delta_bins - 2.0 * beta * u_true / scan.resolution_m);
            if (u_meas - u_true).abs() < 6.0 {
                let a = nalgebra::Vector2::new(th.cos(), th.sin());
                ata += a * a.transpose();
                atb += a * u_meas;
            }
        }
    }
    let v_fit = ata.try_inverse().unwrap() * atb;
    let v_true = truth_v
        .iter()
        .fold((0.0, 0.0), |a, b| (a.0 + b.0, a.1 + b.1));
    let v_true = (
        v_true.0 / truth_v.len() as f64,
        v_true.1 / truth_v.len() as f64,
    );
    let mut abs: Vec<f64> = errors.iter().map(|e| e.abs()).collect();
    abs.sort_by(f64::total_cmp);
    let median = abs[abs.len() / 2];
    let within = abs.iter().filter(|&&e| e <= 1.5).count() as f64 / abs.len() as f64;
    let mut signed = errors.clone();
    signed.sort_by(f64::total_cmp);
    eprintln!(
        "Doppler check: {} row triples; |measured - 2*beta*u/res| median {median:.2} bins, {:.0}% within 1.5 bins, signed median {:.2} bins; \
         least-squares ego velocity from the shifts ({:.2}, {:.2}) m/s vs truth ({:.2}, {:.2}) m/s",
        errors.len(),
        within * 100.0,
        signed[signed.len() / 2],
        v_fit.x,
        v_fit.y,
        v_true.0,
        v_true.1
    );
    assert!(errors.len() > 300);
    assert!(median < 1.0, "median Doppler shift error {median} bins");
    assert!(within > 0.6, "{within}");
    assert!(
        (v_fit.x - v_true.0).abs() < 0.5 && (v_fit.y - v_true.1).abs() < 0.5,
        "fit {v_fit} vs {v_true:?}"
    );
}

fn digest(sink: &MemorySink) -> u64 {
    let mut h = std::collections::hash_map::DefaultHasher::new();
    for (k, v) in &sink.files {
        k.hash(&mut h);
        v.hash(&mut h);
    }
    h.finish()
}

#[test]
fn same_seed_gives_the_same_bytes() {
    for tiny in [true, false] {
        let cfg = SimConfig {
            scenario: Scenario::Mixed,
            seconds: if tiny { 1.3 } else { 0.4 },
            seed: 99,
            tiny_lidar: tiny,
            ..SimConfig::default()
        };
        let mut a = MemorySink::default();
        let mut b = MemorySink::default();
        simulate(&cfg, &mut a).unwrap();
        simulate(&cfg, &mut b).unwrap();
        assert_eq!(a.files.len(), b.files.len());
        assert_eq!(digest(&a), digest(&b), "tiny={tiny}");
        let mut c = MemorySink::default();
        simulate(
            &SimConfig {
                seed: 100,
                ..cfg.clone()
            },
            &mut c,
        )
        .unwrap();
        assert_ne!(digest(&a), digest(&c));
        eprintln!(
            "tiny={tiny}: {} files, digest {:016x}",
            a.files.len(),
            digest(&a)
        );
    }
}

#[test]
fn vehicle_returns_carry_their_own_relative_doppler_shift() {
    // Same double-difference as for clutter, restricted to each truth box's
    // rows and a ±5 m range window: the shift must follow the *relative*
    // radial velocity (ego and target), u_rel = (v_ego − v_target)·a.
    let sink = sim(Scenario::Highway, 2.0, 31);
    let beta = 0.049;
    let doc = LabelDocument::from_json_slice(
        &sink.files["groundtruth/radar_boxes.json"],
        "radar_boxes.json",
    )
    .unwrap();
    let by_ts: BTreeMap<i64, &radlab_core::labels::LabelScan> =
        doc.scans.iter().map(|s| (s.timestamp_us, s)).collect();
    let (mut err_rel, mut err_ego_only) = (Vec::new(), Vec::new());
    for scan in scans(&sink) {
        let truth = by_ts[&scan.timestamp_us()];
        let ego = truth.ego.unwrap();
        for b in &truth.boxes {
            let r = b.x.hypot(b.y);
            // Isolated boxes only: no other vehicle within 10 m.
            let isolated = truth
                .boxes
                .iter()
                .all(|o| std::ptr::eq(o, b) || (o.x - b.x).hypot(o.y - b.y) > 10.0);
            if !(8.0..60.0).contains(&r) || !isolated {
                continue;
            }
            let az = b.y.atan2(b.x).rem_euclid(std::f64::consts::TAU);
            let half = (b.l.max(b.w) / 2.0 / r).asin();
            let step = std::f64::consts::TAU / 400.0;
            let lo_row = ((az - half) / step - 0.5).ceil().max(1.0) as usize;
            let hi_row = (((az + half) / step - 0.5).floor() as usize).min(398);
            if hi_row < lo_row + 2 {
                continue;
            }
            // The returns sit β·|u_rel| nearer / farther on alternate rows.
            let u_box = (ego.vx - b.vx.unwrap()) * az.cos() + (ego.vy - b.vy.unwrap()) * az.sin();
            let shift_m = beta * u_box.abs();
            let k_lo = ((r - 4.0 - shift_m + 0.31) / scan.resolution_m) as usize;
            let k_hi = ((r + 4.0 + shift_m + 0.31) / scan.resolution_m) as usize;
            let pad = (2.0 * shift_m / scan.resolution_m) as i64 + 40;
            let feats: Vec<Vec<f64>> = (lo_row - 1..=hi_row + 1)
                .map(|i| features(scan.row_power(i), k_lo, k_hi))
                .collect();
            for j in 1..feats.len() - 1 {
                let (Some(l0), Some(l1)) = (
                    best_lag(&feats[j - 1], &feats[j], pad),
                    best_lag(&feats[j], &feats[j + 1], pad),
                ) else {
                    continue;
                };
                let i = lo_row - 1 + j;
                let th = scan.azimuth_rad(i);
                let sign = if scan.chirp_bytes[i] == 255 {
                    1.0
                } else {
                    -1.0
                };
                let delta = sign * 0.5 * (l1 - l0);
                let u_rel =
                    (ego.vx - b.vx.unwrap()) * th.cos() + (ego.vy - b.vy.unwrap()) * th.sin();
                let u_ego = ego.vx * th.cos() + ego.vy * th.sin();
                err_rel.push(delta - 2.0 * beta * u_rel / scan.resolution_m);
                err_ego_only.push(delta - 2.0 * beta * u_ego / scan.resolution_m);
            }
        }
    }
    let median_abs = |v: &[f64]| {
        let mut a: Vec<f64> = v.iter().map(|x| x.abs()).collect();
        a.sort_by(f64::total_cmp);
        a[a.len() / 2]
    };
    let (m_rel, m_ego) = (median_abs(&err_rel), median_abs(&err_ego_only));
    eprintln!(
        "vehicle Doppler: {} row triples on truth boxes; median |shift − 2β·u_rel/res| {m_rel:.2} bins vs {m_ego:.2} bins if the target's own velocity were ignored",
        err_rel.len()
    );
    assert!(err_rel.len() > 100);
    assert!(m_rel < 3.0 && m_rel < 0.2 * m_ego, "{m_rel} vs {m_ego}");
}
