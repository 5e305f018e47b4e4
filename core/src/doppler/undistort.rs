//! Ego-Doppler range correction and motion-distortion removal of a polar
//! scan (Burnett et al. 2021; docs/design/doppler.md §2 and §5), polar in, polar out.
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
        // u16 arithmetic: x (256 − w) + y w + 128 ≤ 255 · 256 + 128 < 2^16.
        let w16 = w as u16;
        for ((d, &x), &y) in dst[k_lo..k_hi].iter_mut().zip(a).zip(b) {
            *d = ((u16::from(x) * (256 - w16) + u16::from(y) * w16 + 128) >> 8) as u8;
        }
    }
    // The last source bin itself when the offset is integral.
    if w == 0 && (0..n).contains(&(k_hi as i64 + i0)) && k_hi < dst.len() {
        dst[k_hi] = src[(k_hi as i64 + i0) as usize];
    }
}

/// The ego-Doppler range shift of row `j` of `scan`, m: the row measures
/// a static return at range `r − shift` (`s_j β u_j`, module docs).
#[inline]
fn doppler_shift_m(scan: &RadarScan, j: usize, vx_mps: f64, vy_mps: f64, beta_s: f64) -> f64 {
    let a = scan.azimuth_rad(j);
    let u = vx_mps * a.cos() + vy_mps * a.sin();
    let s = if scan.chirp(j) == Chirp::Up {
        1.0
    } else {
        -1.0
    };
    s * beta_s * u
}

/// The ego-Doppler range shift of row `j` of `scan`, bins: the row measured
/// a static return at range `r − shift · res` (`s_j β u_j / res`, module
/// docs).
#[inline]
fn doppler_shift_bins(scan: &RadarScan, j: usize, vx_mps: f64, vy_mps: f64, beta_s: f64) -> f64 {
    doppler_shift_m(scan, j, vx_mps, vy_mps, beta_s) / scan.resolution_m
}

/// Row `j` of the ego-Doppler-corrected scan ([`UndistortOptions::doppler_only`])
/// into `dst` (`scan.num_bins` bytes): the same bytes as row `j` of
/// [`undistort`]'s output, computed for one row (the per-vehicle estimator
/// corrects only the rows of its boxes' sectors). The caller checks the
/// velocity and β (as [`Undistorter::undistort_into`] does).
pub fn doppler_correct_row(
    scan: &RadarScan,
    j: usize,
    vx_mps: f64,
    vy_mps: f64,
    beta_s: f64,
    dst: &mut [u8],
) {
    shift_row(
        scan.row_power(j),
        dst,
        -doppler_shift_bins(scan, j, vx_mps, vy_mps, beta_s),
    );
}

/// Returns the corrected copy of `scan` for radar ego velocity
/// `(vx_mps, vy_mps)` (estimated or ground truth).
pub fn undistort(
    scan: &RadarScan,
    vx_mps: f64,
    vy_mps: f64,
    opts: &UndistortOptions,
) -> Result<RadarScan> {
    let mut out = RadarScan {
        timestamps_us: Vec::new(),
        encoders: Vec::new(),
        chirp_bytes: Vec::new(),
        num_bins: 0,
        power: Vec::new(),
        resolution_m: scan.resolution_m,
        range_offset_m: scan.range_offset_m,
    };
    Undistorter::default().undistort_into(scan, vx_mps, vy_mps, opts, &mut out)?;
    Ok(out)
}

/// [`undistort`] with reusable buffers: keep one per worker and call
/// [`Self::undistort_into`] for every scan.
#[derive(Debug, Default, Clone)]
pub struct Undistorter {
    /// Doppler-corrected rows (input of the motion remap).
    dop: Vec<u8>,
    shift_bins: Vec<f64>,
    t_s: Vec<f64>,
    nodes: Vec<(usize, f64, f64)>,
}

/// Wraps an angle into [0, 2π) by adding or subtracting 2π (the angles here
/// are within a few turns).
#[inline]
fn wrap_tau(mut x: f64) -> f64 {
    const TAU: f64 = std::f64::consts::TAU;
    while x < 0.0 {
        x += TAU;
    }
    while x >= TAU {
        x -= TAU;
    }
    x
}

/// `atan2(y, x)`; for `|y| ≤ 0.1 x` its odd Taylor series to `z^15`
/// (truncation error below `0.1^17 / 17`, i.e. f64 rounding), libm otherwise.
#[inline]
fn atan2_small(y: f64, x: f64) -> f64 {
    if x > 0.0 && y.abs() <= 0.1 * x {
        let z = y / x;
        let z2 = z * z;
        let mut p = -1.0 / 15.0;
        for k in [13.0, -11.0, 9.0, -7.0, 5.0, -3.0, 1.0] {
            p = p * z2 + 1.0 / k;
        }
        z * p
    } else {
        y.atan2(x)
    }
}

/// Bilinear resampling of one run of output pixels from two source rows
/// starting at the same bin: output t reads `a[t], a[t+1]` (row j0) and
/// `b[t], b[t+1]` (row j0 + 1) with range weight `wb0 + gb t` and row
/// weight `wr0 + gr t` (f32; `a`, `b` hold `out.len() + 1` bins).
#[inline]
fn resample_run(out: &mut [u8], a: &[u8], b: &[u8], w: [f32; 4]) {
    let [wb0, gb, wr0, gr] = w;
    let n = out.len();
    let (a0, a1) = (&a[..n], &a[1..=n]);
    let (b0, b1) = (&b[..n], &b[1..=n]);
    for (t, ((((o, &x0), &x1), &y0), &y1)) in
        out.iter_mut().zip(a0).zip(a1).zip(b0).zip(b1).enumerate()
    {
        let tf = t as i32 as f32;
        let wb = wb0 + gb * tf;
        let wr = wr0 + gr * tf;
        let (x0, x1, y0, y1) = (f32::from(x0), f32::from(x1), f32::from(y0), f32::from(y1));
        let v0 = x0 + (x1 - x0) * wb;
        let v1 = y0 + (y1 - y0) * wb;
        let v = v0 + (v1 - v0) * wr;
        // Round to nearest through the f32 mantissa (v in [0, 255] up to
        // rounding): adding 1.5 · 2^23 leaves round(v) in the low bits. A
        // saturating `as` cast would not vectorise.
        *o = ((v + 12_582_912.0).to_bits() & 0xff) as u8;
    }
}

/// Number of steps `t ≥ 0` from fractional part `e0` in [0, 1) with slope
/// `g` per step before the value leaves [0, 1) (at least 1, capped at
/// `cap`).
#[inline]
fn steps_in_cell(e0: f64, g: f64, cap: usize) -> usize {
    // Casts instead of libm floor/ceil (the arguments are ≥ 0 here).
    let x = if g > 0.0 {
        (1.0 - e0) / g
    } else if g < 0.0 {
        e0 / -g
    } else {
        f64::INFINITY
    };
    if x.is_nan() || x >= cap as f64 {
        return cap;
    }
    let fl = x as usize;
    let n = if g > 0.0 {
        // ceil(x)
        fl + usize::from((fl as f64) < x)
    } else {
        // floor(x) + 1
        fl + 1
    };
    n.clamp(1, cap)
}

impl Undistorter {
    /// Writes the corrected copy of `scan` into `out`, reusing its buffers
    /// and this value's scratch. Same result as [`undistort`].
    ///
    /// The motion remap evaluates the exact mapping at the same nodes as
    /// [`undistort_reference`] (every [`MOTION_GRID_NEAR_BINS`] bins within
    /// 20 m, [`MOTION_GRID_BINS`] beyond, every pixel of a segment crossing
    /// the seam) and splits each segment into runs with one source row
    /// pair and one source bin offset, resampled by a vectorisable f32
    /// loop; the result equals the reference up to f32 rounding of the
    /// bilinear sample (an output byte differs by 1 where the exact value
    /// is within ~1e-5 of a half-integer).
    pub fn undistort_into(
        &mut self,
        scan: &RadarScan,
        vx_mps: f64,
        vy_mps: f64,
        opts: &UndistortOptions,
        out: &mut RadarScan,
    ) -> Result<()> {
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
        out.timestamps_us.clone_from(&scan.timestamps_us);
        out.encoders.clone_from(&scan.encoders);
        out.chirp_bytes.clone_from(&scan.chirp_bytes);
        out.num_bins = nb;
        out.resolution_m = res;
        out.range_offset_m = scan.range_offset_m;
        out.power.resize(m * nb, 0);
        // Doppler range shift of each row in bins: r_meas = r − shift.
        self.shift_bins.clear();
        self.shift_bins
            .extend((0..m).map(|j| doppler_shift_bins(scan, j, vx_mps, vy_mps, beta)));
        if !opts.motion {
            for j in 0..m {
                let dst = &mut out.power[j * nb..(j + 1) * nb];
                shift_row(scan.row_power(j), dst, -self.shift_bins[j]);
            }
            return Ok(());
        }
        self.dop.resize(m * nb, 0);
        for j in 0..m {
            let dst = &mut self.dop[j * nb..(j + 1) * nb];
            shift_row(scan.row_power(j), dst, -self.shift_bins[j]);
        }
        let t_ref = opts
            .reference_time_us
            .unwrap_or_else(|| scan.timestamp_us());
        let az0 = scan.azimuth_rad(0);
        let span = wrap_tau(scan.azimuth_rad(m - 1) - az0);
        let step = span / (m - 1) as f64;
        if step <= 0.0 {
            return Err(Error::invalid(
                "radar scan",
                "row azimuths do not increase".to_string(),
            ));
        }
        self.t_s.clear();
        self.t_s.extend(
            scan.timestamps_us
                .iter()
                .map(|&t| (t - t_ref) as f64 * 1e-6),
        );
        let t_s = &self.t_s;
        let gap_rows = std::f64::consts::TAU / step - (m - 1) as f64;
        let frac_row = |theta: f64| -> f64 { wrap_tau(theta - az0) / step };
        let time_at = |f: f64| -> f64 {
            if f >= (m - 1) as f64 {
                if f - ((m - 1) as f64) < 0.5 * gap_rows {
                    t_s[m - 1]
                } else {
                    t_s[0]
                }
            } else {
                let j = f as usize;
                let w = f - j as f64;
                t_s[j] * (1.0 - w) + t_s[j + 1] * w
            }
        };
        // Exact source (fractional row, range) of output row i at range r,
        // as in the reference: q0 = p − v t_i gives the source row time
        // dt1, q1 = p − v dt1 is the source. Computed in the beam frame of
        // row i (along: u = v · a_i, across: w = v · a_i⊥), where the
        // source azimuth is θ_i + a small angle.
        let map = |theta_i: f64, u: f64, w: f64, t_i: f64, r: f64| -> (f64, f64) {
            let dt1 = time_at(frac_row(theta_i + atan2_small(-w * t_i, r - u * t_i)));
            let (qa, qc) = (r - u * dt1, -w * dt1);
            (
                frac_row(theta_i + atan2_small(qc, qa)),
                (qa * qa + qc * qc).sqrt(),
            )
        };
        let off = scan.range_offset_m;
        let near_bins = ((20.0 - off) / res).ceil().max(0.0) as usize;
        let last_valid = (nb - 1) as f64;
        let dop = &self.dop;
        let row_of = |j: usize| &dop[j * nb..(j + 1) * nb];
        for i in 0..m {
            let theta = scan.azimuth_rad(i);
            let (si, ci) = theta.sin_cos();
            let u = vx_mps * ci + vy_mps * si;
            let w = -vx_mps * si + vy_mps * ci;
            let t_i = t_s[i];
            // Nodes (bin, fractional row, fractional source bin).
            self.nodes.clear();
            let mut k = 0usize;
            let node = |k: usize| {
                let (f, r) = map(theta, u, w, t_i, scan.range_m(k));
                (k, f, (r - off) / res)
            };
            self.nodes.push(node(0));
            while k + 1 < nb {
                let g = if k < near_bins {
                    MOTION_GRID_NEAR_BINS
                } else {
                    MOTION_GRID_BINS
                };
                k = (k + g).min(nb - 1);
                self.nodes.push(node(k));
            }
            let dst = &mut out.power[i * nb..(i + 1) * nb];
            let sample = |f: f64, b: f64| -> u8 {
                if b >= 0.0 && b < last_valid {
                    let k0 = b as usize;
                    let wb = b - k0 as f64;
                    let fl = f as usize;
                    let wr = f - fl as f64;
                    let j0 = fl % m;
                    let j1 = (j0 + 1) % m;
                    let (s0, s1) = (row_of(j0), row_of(j1));
                    let v0 = f64::from(s0[k0]) * (1.0 - wb) + f64::from(s0[k0 + 1]) * wb;
                    let v1 = f64::from(s1[k0]) * (1.0 - wb) + f64::from(s1[k0 + 1]) * wb;
                    (v0 * (1.0 - wr) + v1 * wr + 0.5) as u8
                } else {
                    0
                }
            };
            for s in 0..self.nodes.len() - 1 {
                let (ka, fa, ba) = self.nodes[s];
                let (kb, fb, bb) = self.nodes[s + 1];
                // Pixels ka..kend; the last segment includes its end node.
                let kend = if s + 2 == self.nodes.len() {
                    kb + 1
                } else {
                    kb
                };
                if (fb - fa).abs() > 1.0 {
                    // Crosses the seam: the exact mapping at every pixel.
                    dst[ka] = sample(fa, ba);
                    for kk in ka + 1..kend {
                        let (f, r) = map(theta, u, w, t_i, scan.range_m(kk));
                        dst[kk] = sample(f, (r - off) / res);
                    }
                    continue;
                }
                let len = (kb - ka) as f64;
                let (sf, sb) = ((fb - fa) / len, (bb - ba) / len);
                let mut kk = ka;
                while kk < kend {
                    let t = (kk - ka) as f64;
                    let (f, b) = if kk == kb {
                        (fb, bb)
                    } else {
                        (fa + sf * t, ba + sb * t)
                    };
                    if !(b >= 0.0 && b < last_valid) {
                        dst[kk] = 0;
                        kk += 1;
                        continue;
                    }
                    // One run: constant source row pair and bin offset.
                    let fl = f as usize;
                    let bl = b as usize;
                    let (ef, eb) = (f - fl as f64, b - bl as f64);
                    let cap = (kend - kk).min(nb - 1 - bl);
                    let n = steps_in_cell(ef, sf, cap).min(steps_in_cell(eb, sb - 1.0, cap));
                    let j0 = fl % m;
                    let j1 = (j0 + 1) % m;
                    resample_run(
                        &mut dst[kk..kk + n],
                        &row_of(j0)[bl..=bl + n],
                        &row_of(j1)[bl..=bl + n],
                        [eb as f32, (sb - 1.0) as f32, ef as f32, sf as f32],
                    );
                    kk += n;
                }
            }
        }
        Ok(())
    }
}

/// The straightforward form of [`undistort`] (f64 bilinear sample per
/// pixel, libm `fmod`/`floor`): the reference the fast path is tested
/// against.
pub fn undistort_reference(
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
        .map(|j| doppler_shift_m(scan, j, vx_mps, vy_mps, beta))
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
