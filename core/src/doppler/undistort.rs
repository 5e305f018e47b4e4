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
//!   the source point are found by a fixed-point iteration (two steps),
//!   and the source is sampled bilinearly (fractional row × range), each of
//!   the two source rows with its own Doppler term. The exact mapping is
//!   evaluated every [`MOTION_GRID_NEAR_BINS`] bins within 20 m and every
//!   [`MOTION_GRID_BINS`] beyond, linearly interpolated in between (exactly
//!   where the source azimuth crosses the scan's seam).
//!
//! The output keeps the input's `timestamps_us`, encoders and chirp bytes
//! (rows keep their azimuth and chirp; with `motion`, their content refers to
//! the reference time). Pixels outside the source are 0.

#![allow(clippy::needless_range_loop)] // index-parallel numeric loops

use crate::boreas::radar::{Chirp, RadarScan};
use crate::{Error, Result};

/// Spacing of exact motion-mapping evaluations beyond 20 m, bins.
pub const MOTION_GRID_BINS: usize = 64;
/// Spacing of exact motion-mapping evaluations within 20 m, bins.
pub const MOTION_GRID_NEAR_BINS: usize = 8;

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
#[cfg(test)]
fn sample_row(row: &[u8], fbin: f64) -> f64 {
    if fbin.is_nan() || fbin < 0.0 {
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

/// `dst[k] = src(k + db)` by linear interpolation, 0 outside the row.
fn shift_row(src: &[u8], dst: &mut [u8], db: f64) {
    let n = src.len() as i64;
    let i0 = db.floor() as i64;
    let w = ((db - i0 as f64) * 256.0).round() as u32;
    let (i0, w) = if w == 256 { (i0 + 1, 0) } else { (i0, w) };
    // Output k reads src[k + i0] and src[k + i0 + 1].
    let k_lo = (-i0).clamp(0, n) as usize;
    let k_hi = (n - 1 - i0).clamp(0, n) as usize;
    dst[..k_lo].iter_mut().for_each(|d| *d = 0);
    dst[k_hi..].iter_mut().for_each(|d| *d = 0);
    if k_hi > k_lo {
        let s0 = (k_lo as i64 + i0) as usize;
        let a = &src[s0..s0 + (k_hi - k_lo)];
        let b = &src[s0 + 1..s0 + 1 + (k_hi - k_lo)];
        for ((d, &x), &y) in dst[k_lo..k_hi].iter_mut().zip(a).zip(b) {
            *d = ((u32::from(x) * (256 - w) + u32::from(y) * w + 128) >> 8) as u8;
        }
    }
    // The last source bin itself when the offset is integral.
    if w == 0 && (0..n).contains(&(k_hi as i64 + i0)) && k_hi < dst.len() {
        dst[k_hi] = src[(k_hi as i64 + i0) as usize];
    }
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
        // Row-local shift: one fractional offset per row, 8-bit fixed-point
        // weights.
        for j in 0..m {
            let src = scan.row_power(j);
            let dst = &mut out.power[j * nb..(j + 1) * nb];
            shift_row(src, dst, -shift_m[j] / res);
        }
        return Ok(out);
    }
    // Doppler first (row-local), then the motion remap of the corrected rows.
    let mut dop = out.clone();
    for j in 0..m {
        let src = scan.row_power(j);
        let dst = &mut dop.power[j * nb..(j + 1) * nb];
        shift_row(src, dst, -shift_m[j] / res);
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
        for _ in 0..2 {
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
        let mut a0 = map(ci, si, t_i, scan.range_m(0));
        fr[0] = a0;
        while k + 1 < nb {
            let g = if k < near_bins {
                MOTION_GRID_NEAR_BINS
            } else {
                MOTION_GRID_BINS
            };
            let k1 = (k + g).min(nb - 1);
            let a1 = map(ci, si, t_i, scan.range_m(k1));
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
            a0 = a1;
            k = k1;
        }
        let dst = &mut out.power[i * nb..(i + 1) * nb];
        for (k, d) in dst.iter_mut().enumerate() {
            let (f, r) = fr[k];
            // Bilinear in (source row, range) on the Doppler-corrected rows.
            let b = (r - scan.range_offset_m) / res;
            let v = if b >= 0.0 && b < (nb - 1) as f64 {
                let k0 = b as usize;
                let wb = b - k0 as f64;
                let fl = f.floor();
                let wr = f - fl;
                let j0 = (fl as usize) % m;
                let j1 = (j0 + 1) % m;
                let s0 = &dop.power[j0 * nb + k0..j0 * nb + k0 + 2];
                let s1 = &dop.power[j1 * nb + k0..j1 * nb + k0 + 2];
                let v0 = f64::from(s0[0]) * (1.0 - wb) + f64::from(s0[1]) * wb;
                let v1 = f64::from(s1[0]) * (1.0 - wb) + f64::from(s1[1]) * wb;
                v0 * (1.0 - wr) + v1 * wr
            } else {
                0.0
            };
            *d = (v + 0.5) as u8;
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fixed_point_shift_matches_linear_interpolation() {
        let src: Vec<u8> = (0..200u32).map(|k| ((k * 37 + 11) % 251) as u8).collect();
        let mut dst = vec![0u8; src.len()];
        for &db in &[0.0, 0.25, -0.5, 3.7, -12.3, 150.2, -199.9, 250.0, 1.999] {
            shift_row(&src, &mut dst, db);
            for (k, &d) in dst.iter().enumerate() {
                let want = sample_row(&src, k as f64 + db);
                assert!(
                    (f64::from(d) - want).abs() <= 1.0,
                    "db {db} k {k}: {d} vs {want}"
                );
            }
        }
    }
}
