//! Ego-Doppler range correction and motion-distortion removal of a polar
//! scan (Burnett et al. 2021; doppler.md §2 and §5), polar in, polar out.
//!
//! Model: the radar moves at a constant velocity `v = (vx, vy)` (radar
//! frame, forward positive) over the scan, without rotation (the ego
//! velocity estimate and the ground-truth `ego` are both 2-D velocities).
//!
//! - Doppler: row j (azimuth θ_j, chirp sign s_j = +1 up, −1 down)
//!   measured a static return at `r − s_j β u_j`, `u_j = v · a(θ_j)`; the
//!   corrected row holds at bin k what the raw row holds at range
//!   `range(k) − s_j β u_j` (linear interpolation along range).
//! - Motion: a static point at `p` in the radar frame at the reference time
//!   t_ref was seen from the row at time t as `p − v (t − t_ref)`. For
//!   every output pixel (row i, bin k) the source azimuth, its row time and
//!   the source point are found by a fixed-point iteration (three steps),
//!   and the source is sampled bilinearly (fractional row × range), each of
//!   the two source rows with its own Doppler term. The exact mapping is
//!   evaluated every [`MOTION_GRID_BINS`] bins beyond 20 m and linearly
//!   interpolated in between (the mapping is smooth there).
//!
//! The output keeps the input's `timestamps_us`, encoders and chirp bytes
//! (rows keep their azimuth and chirp; with `motion`, their content refers to
//! the reference time). Pixels outside the source are 0.

use crate::boreas::radar::{Chirp, RadarScan};
use crate::{Error, Result};

/// Spacing of exact motion-mapping evaluations beyond 20 m, bins.
pub const MOTION_GRID_BINS: usize = 8;

/// What [`undistort`] corrects.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct UndistortOptions {
    /// Doppler β, s.
    pub beta_s: f64,
    /// Remove the ego-Doppler range shift.
    pub doppler: bool,
    /// Move every azimuth to the reference time.
    pub motion: bool,
    /// Reference time, µs; `None` = the scan timestamp (row floor(M/2) − 1).
    pub reference_time_us: Option<i64>,
}

impl UndistortOptions {
    /// Doppler and motion correction to the scan time.
    pub fn full(beta_s: f64) -> Self {
        UndistortOptions {
            beta_s,
            doppler: true,
            motion: true,
            reference_time_us: None,
        }
    }
    /// Doppler correction only (row-local: keeps the up/down row structure,
    /// the input of the per-vehicle estimator).
    pub fn doppler_only(beta_s: f64) -> Self {
        UndistortOptions {
            motion: false,
            ..Self::full(beta_s)
        }
    }
}

#[inline]
fn sample_row(row: &[u8], fbin: f64) -> f64 {
    if !(fbin >= 0.0) {
        return 0.0;
    }
    let k0 = fbin.floor() as usize;
    if k0 + 1 >= row.len() {
        return if k0 + 1 == row.len() && fbin == k0 as f64 {
            f64::from(row[k0])
        } else {
            0.0
        };
    }
    let w = fbin - k0 as f64;
    f64::from(row[k0]) * (1.0 - w) + f64::from(row[k0 + 1]) * w
}

/// Returns the corrected copy of `scan` for radar ego velocity
/// `(vx_mps, vy_mps)` (estimated or ground truth).
pub fn undistort(
    scan: &RadarScan,
    vx_mps: f64,
    vy_mps: f64,
    opts: &UndistortOptions,
) -> Result<RadarScan> {
    if !(vx_mps.is_finite() && vy_mps.is_finite()) {
        return Err(Error::invalid(
            "ego velocity",
            format!("must be finite, got ({vx_mps}, {vy_mps}) m/s"),
        ));
    }
    if !(opts.beta_s.is_finite() && opts.beta_s >= 0.0) {
        return Err(Error::invalid(
            "doppler beta",
            format!("must be >= 0 s, got {}", opts.beta_s),
        ));
    }
    let m = scan.num_azimuths();
    let nb = scan.num_bins;
    if m < 2 || scan.power.len() != m * nb {
        return Err(Error::invalid(
            "radar scan",
            format!(
                "{m} rows x {nb} bins does not match {} power bytes",
                scan.power.len()
            ),
        ));
    }
    let res = scan.resolution_m;
    let beta = if opts.doppler { opts.beta_s } else { 0.0 };
    // Doppler range shift of each row, m: r_meas = r − shift.
    let shift_m: Vec<f64> = (0..m)
        .map(|j| {
            let a = scan.azimuth_rad(j);
            let u = vx_mps * a.cos() + vy_mps * a.sin();
            let s = if scan.chirp(j) == Chirp::Up {
                1.0
            } else {
                -1.0
            };
            s * beta * u
        })
        .collect();
    let mut out = scan.clone();
    if !opts.motion {
        for j in 0..m {
            let src = scan.row_power(j);
            let dst = &mut out.power[j * nb..(j + 1) * nb];
            let db = -shift_m[j] / res;
            for (k, d) in dst.iter_mut().enumerate() {
                *d = sample_row(src, k as f64 + db).round() as u8;
            }
        }
        return Ok(out);
    }
    let t_ref = opts
        .reference_time_us
        .unwrap_or_else(|| scan.timestamp_us());
    // Uniform azimuth grid of the scan.
    let az0 = scan.azimuth_rad(0);
    let span = (scan.azimuth_rad(m - 1) - az0).rem_euclid(std::f64::consts::TAU);
    let step = span / (m - 1) as f64;
    if step <= 0.0 {
        return Err(Error::invalid(
            "radar scan",
            "row azimuths do not increase".to_string(),
        ));
    }
    let t_s: Vec<f64> = scan
        .timestamps_us
        .iter()
        .map(|&t| (t - t_ref) as f64 * 1e-6)
        .collect();
    let frac_row = |theta: f64| -> f64 { (theta - az0).rem_euclid(std::f64::consts::TAU) / step };
    let time_at = |f: f64| -> f64 {
        if f >= (m - 1) as f64 {
            // Between the last and the first row: the nearer row's time.
            let gap_rows = std::f64::consts::TAU / step - (m - 1) as f64;
            if f - ((m - 1) as f64) < 0.5 * gap_rows {
                t_s[m - 1]
            } else {
                t_s[0]
            }
        } else {
            let j = f.floor() as usize;
            let w = f - j as f64;
            t_s[j] * (1.0 - w) + t_s[j + 1] * w
        }
    };
    // Exact source (fractional row, range) of output (row i, range r).
    let map = |ci: f64, si: f64, t_i: f64, r: f64| -> (f64, f64) {
        let (px, py) = (r * ci, r * si);
        let mut dt = t_i;
        let (mut qx, mut qy) = (px, py);
        for _ in 0..3 {
            qx = px - vx_mps * dt;
            qy = py - vy_mps * dt;
            dt = time_at(frac_row(qy.atan2(qx)));
        }
        (frac_row(qy.atan2(qx)), (qx * qx + qy * qy).sqrt())
    };
    let near_bins = ((20.0 - scan.range_offset_m) / res).ceil().max(0.0) as usize;
    let mut fr = vec![(0f64, 0f64); nb];
    for i in 0..m {
        let a = scan.azimuth_rad(i);
        let (si, ci) = a.sin_cos();
        let t_i = t_s[i];
        let mut k = 0usize;
        while k < nb {
            if k < near_bins {
                fr[k] = map(ci, si, t_i, scan.range_m(k));
                k += 1;
                continue;
            }
            let k1 = (k + MOTION_GRID_BINS).min(nb - 1);
            let a0 = map(ci, si, t_i, scan.range_m(k));
            let a1 = map(ci, si, t_i, scan.range_m(k1));
            fr[k] = a0;
            fr[k1] = a1;
            let seam = (a1.0 - a0.0).abs() > 1.0;
            for kk in k + 1..k1 {
                fr[kk] = if seam {
                    map(ci, si, t_i, scan.range_m(kk))
                } else {
                    let w = (kk - k) as f64 / (k1 - k) as f64;
                    (a0.0 + (a1.0 - a0.0) * w, a0.1 + (a1.1 - a0.1) * w)
                };
            }
            if k1 == k {
                break;
            }
            k = k1;
            if k == nb - 1 {
                break;
            }
        }
        let dst = &mut out.power[i * nb..(i + 1) * nb];
        for (k, d) in dst.iter_mut().enumerate() {
            let (f, r) = fr[k];
            let j0 = (f.floor() as usize).min(m - 1);
            let j1 = (j0 + 1) % m;
            let w = f - f.floor();
            let b0 = (r - shift_m[j0] - scan.range_offset_m) / res;
            let b1 = (r - shift_m[j1] - scan.range_offset_m) / res;
            let v = sample_row(scan.row_power(j0), b0) * (1.0 - w)
                + sample_row(scan.row_power(j1), b1) * w;
            *d = v.round().clamp(0.0, 255.0) as u8;
        }
    }
    Ok(out)
}
