//! Radar ego velocity from adjacent-azimuth Doppler (Lisus et al. 2024;
//! srd `doppler_extractor.cpp`; docs/design/doppler.md §4.2 steps 2–6).

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::correlate::{FilteredScan, PairLag, PreprocessParams, RowCorrelator};
use super::pair_velocity_mps;
use crate::boreas::radar::{Chirp, RadarScan};
use crate::{Error, Result};

/// srd's linear bias correction (docs/design/doppler.md §4.2 step 5).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BiasCorrection {
    pub x_slope: f64,
    pub x_intercept: f64,
    pub y_slope: f64,
    pub y_intercept: f64,
}

impl BiasCorrection {
    /// The published Boreas-RT values (srd `config/doppler_config.yaml`).
    pub const SRD_BOREAS_RT: BiasCorrection = BiasCorrection {
        x_slope: -0.009,
        x_intercept: 0.10,
        y_slope: 0.046,
        y_intercept: -0.11,
    };

    /// Applies it: v_x only when |v_x| > 0.2 m/s, v_y always.
    pub fn apply(&self, vx: f64, vy: f64) -> (f64, f64) {
        let vx = if vx.abs() > 0.2 {
            vx + vx * self.x_slope + self.x_intercept
        } else {
            vx
        };
        (vx, vy + vy * self.y_slope + self.y_intercept)
    }
}

/// Parameters of [`EgoVelocityEstimator`] (docs/design/doppler.md §4.1).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EgoParams {
    /// Doppler β, s (from `misc_calibrations.yaml`; [`super::BETA_DEFAULT_S`] otherwise).
    pub beta_s: f64,
    pub preprocess: PreprocessParams,
    /// Pair measurements with |u| above this are dropped, m/s (30).
    pub max_vel_mps: f64,
    /// RANSAC iterations (100).
    pub ransac_iters: usize,
    /// RANSAC inlier threshold, m/s (6).
    pub ransac_threshold_mps: f64,
    /// srd `prior_threshold` (6 m/s in `config/doppler_config.yaml`): when a
    /// prior velocity is passed to [`solve_ego`], RANSAC hypotheses farther
    /// than this from it (Euclidean, m/s) are discarded. `None` disables the
    /// gate. Without a prior nothing is gated.
    pub prior_threshold_mps: Option<f64>,
    /// Fewest RANSAC inliers for an accepted estimate (10).
    pub min_inliers: usize,
    /// RANSAC seed (srd seeds its mt19937 with 99; here a ChaCha8 stream).
    pub ransac_seed: u64,
    /// IRLS iterations (100) and step tolerance, m/s (1e-6).
    pub irls_max_iter: usize,
    pub irls_tol_mps: f64,
    /// Cauchy scale ρ of the IRLS weights, m/s (0.8).
    pub cauchy_rho_mps: f64,
    /// Optional bias correction; `None` for simulated data (it has no bias).
    pub bias: Option<BiasCorrection>,
    /// **Not in srd** (off in [`EgoParams::published`]): replace the pair
    /// measurements of consecutive pairs (i, i+1) and (i+1, i+2) by their
    /// mean. A purely geometric range change between neighbouring azimuths
    /// (an extended target seen at grazing incidence, e.g. a guard rail)
    /// adds a lag of the same sign to both pairs, which the chirp-dependent
    /// sign of the pair formula turns into ±b on alternating pairs; the mean
    /// cancels it to first order while keeping the Doppler term.
    pub average_adjacent_pairs: bool,
}

impl EgoParams {
    /// The published srd configuration with β = `beta_s`, no bias correction.
    pub fn published(beta_s: f64) -> Self {
        EgoParams {
            beta_s,
            preprocess: PreprocessParams::default(),
            max_vel_mps: 30.0,
            ransac_iters: 100,
            ransac_threshold_mps: 6.0,
            prior_threshold_mps: Some(6.0),
            min_inliers: 10,
            ransac_seed: 99,
            irls_max_iter: 100,
            irls_tol_mps: 1e-6,
            cauchy_rho_mps: 0.8,
            bias: None,
            average_adjacent_pairs: false,
        }
    }
}

/// One adjacent-pair radial velocity.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PairMeasurement {
    /// Row i of the pair (i, i+1).
    pub row: usize,
    /// Mean azimuth of the two rows, rad.
    pub azimuth_rad: f64,
    /// Mean time of the two rows, µs.
    pub t_us: i64,
    /// Integer argmax lag, bins.
    pub lag_bins: i32,
    /// u = v · a(θ) of this pair, m/s.
    pub u_mps: f64,
}

/// Result of one scan.
#[derive(Debug, Clone, PartialEq)]
pub struct EgoEstimate {
    /// Radar velocity in the radar frame, m/s (forward positive). When
    /// rejected: the prior passed in, or zero.
    pub vx_mps: f64,
    pub vy_mps: f64,
    /// Pair measurements that passed the |u| gate.
    pub num_measurements: usize,
    /// RANSAC inliers of the best hypothesis.
    pub num_inliers: usize,
    /// False when fewer than `min_inliers` inliers were found.
    pub accepted: bool,
    /// IRLS iterations run.
    pub irls_iterations: usize,
}

impl EgoEstimate {
    /// The velocity when accepted.
    pub fn velocity_mps(&self) -> Option<(f64, f64)> {
        self.accepted.then_some((self.vx_mps, self.vy_mps))
    }
}

/// Ego-velocity estimator holding the FFT plans and scratch; reuse it for
/// every scan of one geometry.
#[derive(Debug)]
pub struct EgoVelocityEstimator {
    params: EgoParams,
    correlator: RowCorrelator,
    filtered: FilteredScan,
    lags: Vec<PairLag>,
    measurements: Vec<PairMeasurement>,
}

impl EgoVelocityEstimator {
    /// Plans for scans of `num_bins` bins at `resolution_m`.
    pub fn new(params: EgoParams, num_bins: usize, resolution_m: f64) -> Result<Self> {
        if !(params.beta_s.is_finite() && params.beta_s > 0.0) {
            return Err(Error::invalid(
                "doppler beta",
                format!("β must be > 0 s, got {}", params.beta_s),
            ));
        }
        Ok(EgoVelocityEstimator {
            params,
            correlator: RowCorrelator::new(params.preprocess, num_bins, resolution_m)?,
            filtered: FilteredScan::default(),
            lags: Vec::new(),
            measurements: Vec::new(),
        })
    }

    /// The parameters.
    pub fn params(&self) -> &EgoParams {
        &self.params
    }

    /// The pair measurements of the last [`Self::estimate`] call.
    pub fn measurements(&self) -> &[PairMeasurement] {
        &self.measurements
    }

    /// The filtered rows of the last [`Self::estimate`] call.
    pub fn filtered(&self) -> &FilteredScan {
        &self.filtered
    }

    /// Per-pair radial velocities of `scan` (steps 1–2), kept in
    /// [`Self::measurements`].
    pub fn measure(&mut self, scan: &RadarScan) -> Result<&[PairMeasurement]> {
        self.correlator.filter_scan(scan, &mut self.filtered)?;
        self.correlator
            .correlate_adjacent(&self.filtered, &mut self.lags);
        self.measurements.clear();
        for l in &self.lags {
            let i = l.row;
            let up = scan.chirp(i) == Chirp::Up;
            if scan.chirp(i + 1) == scan.chirp(i) {
                // Same chirp on both rows: no Doppler difference to measure.
                continue;
            }
            let u = pair_velocity_mps(
                f64::from(l.lag_bins),
                scan.resolution_m,
                self.params.beta_s,
                up,
            );
            let a0 = scan.azimuth_rad(i);
            let mut a1 = scan.azimuth_rad(i + 1);
            if a1 < a0 - std::f64::consts::PI {
                a1 += std::f64::consts::TAU;
            }
            self.measurements.push(PairMeasurement {
                row: i,
                azimuth_rad: 0.5 * (a0 + a1),
                t_us: (scan.timestamps_us[i] + scan.timestamps_us[i + 1]) / 2,
                lag_bins: l.lag_bins,
                u_mps: u,
            });
        }
        if self.params.average_adjacent_pairs {
            let raw = std::mem::take(&mut self.measurements);
            for w in raw.windows(2) {
                if w[1].row == w[0].row + 1 {
                    let mut a1 = w[1].azimuth_rad;
                    if a1 < w[0].azimuth_rad - std::f64::consts::PI {
                        a1 += std::f64::consts::TAU;
                    }
                    self.measurements.push(PairMeasurement {
                        row: w[0].row,
                        azimuth_rad: 0.5 * (w[0].azimuth_rad + a1),
                        t_us: (w[0].t_us + w[1].t_us) / 2,
                        lag_bins: w[0].lag_bins,
                        u_mps: 0.5 * (w[0].u_mps + w[1].u_mps),
                    });
                }
            }
        }
        let max_vel = self.params.max_vel_mps;
        self.measurements.retain(|m| m.u_mps.abs() <= max_vel);
        Ok(&self.measurements)
    }

    /// Estimates the radar ego velocity of `scan`. `prior` (m/s) is
    /// returned when the estimate is rejected.
    pub fn estimate(&mut self, scan: &RadarScan, prior: Option<(f64, f64)>) -> Result<EgoEstimate> {
        self.measure(scan)?;
        Ok(solve_ego(&self.params, &self.measurements, prior))
    }
}

/// Steps 3–5: RANSAC, IRLS with Cauchy weights, bias correction.
pub fn solve_ego(
    params: &EgoParams,
    meas: &[PairMeasurement],
    prior: Option<(f64, f64)>,
) -> EgoEstimate {
    let rows: Vec<(f64, f64, f64)> = meas
        .iter()
        .map(|m| (m.azimuth_rad.cos(), m.azimuth_rad.sin(), m.u_mps))
        .collect();
    let n = rows.len();
    let fallback = prior.unwrap_or((0.0, 0.0));
    let reject = |inliers: usize| EgoEstimate {
        vx_mps: fallback.0,
        vy_mps: fallback.1,
        num_measurements: n,
        num_inliers: inliers,
        accepted: false,
        irls_iterations: 0,
    };
    if n < 2 {
        return reject(0);
    }
    let count = |v: (f64, f64)| {
        rows.iter()
            .filter(|(c, s, u)| (c * v.0 + s * v.1 - u).abs() < params.ransac_threshold_mps)
            .count()
    };
    let mut rng = ChaCha8Rng::seed_from_u64(params.ransac_seed);
    let mut best: Option<((f64, f64), usize)> = None;
    for _ in 0..params.ransac_iters {
        let i = rng.random_range(0..n);
        let mut j = rng.random_range(0..n - 1);
        if j >= i {
            j += 1;
        }
        let (c1, s1, u1) = rows[i];
        let (c2, s2, u2) = rows[j];
        let det = c1 * s2 - s1 * c2;
        if det.abs() < 1e-6 {
            continue;
        }
        let v = ((u1 * s2 - s1 * u2) / det, (c1 * u2 - u1 * c2) / det);
        if let (Some(p), Some(gate)) = (prior, params.prior_threshold_mps)
            && (v.0 - p.0).hypot(v.1 - p.1) > gate
        {
            continue;
        }
        let k = count(v);
        if best.is_none_or(|(_, b)| k > b) {
            best = Some((v, k));
        }
    }
    let Some((v0, n_in)) = best else {
        return reject(0);
    };
    if n_in < params.min_inliers {
        return reject(n_in);
    }
    let inliers: Vec<(f64, f64, f64)> = rows
        .iter()
        .copied()
        .filter(|(c, s, u)| (c * v0.0 + s * v0.1 - u).abs() < params.ransac_threshold_mps)
        .collect();
    let (mut v, mut iters) = (v0, 0);
    for _ in 0..params.irls_max_iter {
        iters += 1;
        let (mut a11, mut a12, mut a22, mut b1, mut b2) = (0.0, 0.0, 0.0, 0.0, 0.0);
        for &(c, s, u) in &inliers {
            let r = c * v.0 + s * v.1 - u;
            let w = 1.0 / (1.0 + (r / params.cauchy_rho_mps).powi(2));
            a11 += w * c * c;
            a12 += w * c * s;
            a22 += w * s * s;
            b1 += w * c * u;
            b2 += w * s * u;
        }
        let det = a11 * a22 - a12 * a12;
        if det.abs() < 1e-12 {
            break;
        }
        let vn = ((a22 * b1 - a12 * b2) / det, (a11 * b2 - a12 * b1) / det);
        let step = ((vn.0 - v.0).powi(2) + (vn.1 - v.1).powi(2)).sqrt();
        v = vn;
        if step < params.irls_tol_mps {
            break;
        }
    }
    if let Some(b) = params.bias {
        v = b.apply(v.0, v.1);
    }
    EgoEstimate {
        vx_mps: v.0,
        vy_mps: v.1,
        num_measurements: n,
        num_inliers: n_in,
        accepted: true,
        irls_iterations: iters,
    }
}
