//! Per-row preprocessing and adjacent-azimuth cross-correlation
//! (docs/design/doppler.md §4.2 steps 1–2; srd `doppler_extractor.cpp`).
//!
//! Both the Gaussian smoothing of the filter and the correlation are done
//! with one cached real FFT plan pair of length `L ≥ N + max(2h, pad + 1)`
//! (N window bins, h the kernel half-width, pad the lag range) with small
//! prime factors; the correlation is linear (no wrap-around) over the lags
//! −pad..=pad because both rows are zero-padded to `L`.

#![allow(clippy::needless_range_loop)] // index-parallel numeric loops

use std::sync::Arc;

use realfft::num_complex::Complex;
use realfft::{ComplexToReal, RealFftPlanner, RealToComplex};

use crate::boreas::radar::RadarScan;
use crate::{Error, Result};

/// The published preprocessing and correlation parameters (srd
/// `config/doppler_config.yaml`, docs/design/doppler.md §4.1).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PreprocessParams {
    /// Window start, m (`min_range`, 4).
    pub min_range_m: f64,
    /// Window end, m (`max_range`, 200).
    pub max_range_m: f64,
    /// Gaussian σ of the filter, bins (`sigma_gauss`, 15).
    pub sigma_gauss_bins: f64,
    /// Detection threshold in noise σ (`z_q`, 2.5).
    pub z_q: f64,
    /// Zero padding of row i+1, bins; the lags searched are −pad..=pad (`pad_num`, 100).
    pub pad_bins: usize,
}

impl Default for PreprocessParams {
    fn default() -> Self {
        PreprocessParams {
            min_range_m: 4.0,
            max_range_m: 200.0,
            sigma_gauss_bins: 15.0,
            z_q: 2.5,
            pad_bins: 100,
        }
    }
}

/// The filtered rows of one scan over the range window.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct FilteredScan {
    /// First bin of the window (`floor(min_range / res)`).
    pub first_bin: usize,
    /// Bins per row in the window.
    pub len: usize,
    /// Row-major, `num_rows * len`; zero where below the threshold.
    pub rows: Vec<f32>,
    /// Whether row i has any non-zero value.
    pub nonzero: Vec<bool>,
}

impl FilteredScan {
    /// Number of rows.
    pub fn num_rows(&self) -> usize {
        self.nonzero.len()
    }
    /// Filtered row `i` (window bins `first_bin..first_bin + len`).
    pub fn row(&self, i: usize) -> &[f32] {
        &self.rows[i * self.len..(i + 1) * self.len]
    }
}

/// Integer-lag result of one adjacent pair.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PairLag {
    /// Row i of the pair (i, i + 1).
    pub row: usize,
    /// Argmax lag d, bins: row i+1 at bin k + d matches row i at bin k.
    pub lag_bins: i32,
    /// Normalised correlation at the argmax (TM_CCORR_NORMED, in [0, 1] for
    /// non-negative rows).
    pub peak: f32,
}

/// Preprocessing and FFT correlation with cached plans and scratch buffers.
///
/// Built for one scan geometry (bins and resolution); reuse it for every
/// scan of a sequence.
pub struct RowCorrelator {
    params: PreprocessParams,
    num_bins: usize,
    first_bin: usize,
    len: usize,
    half: usize,
    fft_len: usize,
    r2c: Arc<dyn RealToComplex<f32>>,
    c2r: Arc<dyn ComplexToReal<f32>>,
    /// FFT of the circularly centred Gaussian kernel.
    gauss_spec: Vec<Complex<f32>>,
    time: Vec<f32>,
    spec: Vec<Complex<f32>>,
    scratch: Vec<Complex<f32>>,
    q: Vec<f32>,
    /// `q` of each byte value for the current row (the row's mean removed).
    q_of_byte: [f32; 256],
    spec_prev: Vec<Complex<f32>>,
    spec_cur: Vec<Complex<f32>>,
    prefix_cur: Vec<f64>,
    energy_prev: RowEnergy,
    energy_cur: RowEnergy,
}

/// Energies of one window row that the normalisation of lags −pad..=pad
/// needs: the total `Σ b²`, the first `pad` partial sums from the start and
/// from the end (f64; squares of f32 values are exact in f64).
#[derive(Debug, Clone, Default)]
struct RowEnergy {
    total: f64,
    /// `head[d] = Σ_{k<d} b_k²`, d in 0..=pad.
    head: Vec<f64>,
    /// `tail[t] = Σ_{k≥n−t} b_k²`, t in 0..=pad.
    tail: Vec<f64>,
}

impl RowEnergy {
    fn compute(&mut self, row: &[f32], pad: usize) {
        let n = row.len();
        let p = pad.min(n);
        self.head.clear();
        self.tail.clear();
        self.head.push(0.0);
        self.tail.push(0.0);
        let (mut h, mut t) = (0f64, 0f64);
        for k in 0..p {
            h += f64::from(row[k]) * f64::from(row[k]);
            self.head.push(h);
            let x = f64::from(row[n - 1 - k]);
            t += x * x;
            self.tail.push(t);
        }
        // Four independent accumulators: the sum is not latency-bound.
        let mut acc = [0f64; 4];
        let chunks = row.chunks_exact(4);
        let rest = chunks.remainder();
        for c in chunks {
            for j in 0..4 {
                acc[j] += f64::from(c[j]) * f64::from(c[j]);
            }
        }
        let mut total = (acc[0] + acc[1]) + (acc[2] + acc[3]);
        for &x in rest {
            total += f64::from(x) * f64::from(x);
        }
        self.total = total;
    }

    /// `Σ_{k≥d} b_k²` (lag d ≥ 0).
    fn without_head(&self, d: usize) -> f64 {
        match self.head.get(d) {
            Some(h) => (self.total - h).max(0.0),
            None => 0.0,
        }
    }

    /// `Σ_{k<n−t} b_k²` (lag −t).
    fn without_tail(&self, t: usize) -> f64 {
        match self.tail.get(t) {
            Some(x) => (self.total - x).max(0.0),
            None => 0.0,
        }
    }
}

impl std::fmt::Debug for RowCorrelator {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RowCorrelator")
            .field("params", &self.params)
            .field("num_bins", &self.num_bins)
            .field("first_bin", &self.first_bin)
            .field("len", &self.len)
            .field("fft_len", &self.fft_len)
            .finish()
    }
}

/// Smallest 2^a·3^b·5^c ≥ n.
fn fast_len(n: usize) -> usize {
    let mut best = usize::MAX;
    let mut p2 = 1usize;
    while p2 < 2 * n.max(1) {
        let mut p3 = p2;
        while p3 < 2 * n.max(1) {
            let mut p5 = p3;
            while p5 < 2 * n.max(1) {
                if p5 >= n && p5 < best {
                    best = p5;
                }
                p5 *= 5;
            }
            p3 *= 3;
        }
        p2 *= 2;
    }
    best
}

/// `e^{−x}` for `x ≥ 0` in f32, 0 for `x > 40` (where `e^{−x} < 5e-18`, below
/// f32 resolution of the filter's terms), branch-free so loops over it
/// vectorise: `e^{−x} = 2^n e^r` with `n = round(−x / ln 2)`, `|r| ≤ ln 2 / 2`
/// (Cody–Waite split of ln 2), and Cephes' degree-7 minimax polynomial
/// for `e^r` (≤ 2 ulp against libm over [0, 40], tested below).
#[inline(always)]
pub fn exp_neg(x: f32) -> f32 {
    const MAGIC: f32 = 12_582_912.0; // 1.5 · 2^23: adding it rounds to an integer
    const LN2_HI: f32 = 0.693_359_4;
    const LN2_LO: f32 = -2.121_944_4e-4;
    let y = -x.clamp(0.0, 40.0);
    let t = y * std::f32::consts::LOG2_E + MAGIC;
    let n = (t.to_bits() as i32).wrapping_sub(MAGIC.to_bits() as i32);
    let nf = t - MAGIC;
    let r = y - nf * LN2_HI - nf * LN2_LO;
    let p = ((((1.987_569_2e-4 * r + 1.398_199_9e-3) * r + 8.333_452e-3) * r + 4.166_579_6e-2) * r
        + 1.666_666_5e-1)
        * r
        + 0.5;
    let e = (p * r * r + r + 1.0) * f32::from_bits(((n + 127) as u32) << 23);
    if x > 40.0 { 0.0 } else { e }
}

/// Reflect-101 index into `0..n` (OpenCV BORDER_REFLECT_101).
fn reflect101(i: isize, n: usize) -> usize {
    let n = n as isize;
    if n == 1 {
        return 0;
    }
    let period = 2 * (n - 1);
    let mut j = i.rem_euclid(period);
    if j >= n {
        j = period - j;
    }
    j as usize
}

/// Normalised Gaussian kernel of σ `sigma` bins, size `ceil(6σ)` (+1 if even).
pub fn gaussian_kernel(sigma: f64) -> Vec<f64> {
    let mut size = (6.0 * sigma).ceil().max(1.0) as usize;
    if size.is_multiple_of(2) {
        size += 1;
    }
    let h = (size / 2) as f64;
    let g: Vec<f64> = (0..size)
        .map(|j| (-(j as f64 - h).powi(2) / (2.0 * sigma * sigma)).exp())
        .collect();
    let s: f64 = g.iter().sum();
    g.into_iter().map(|x| x / s).collect()
}

impl RowCorrelator {
    /// Plans the FFTs for rows of `num_bins` bins spaced `resolution_m`.
    pub fn new(params: PreprocessParams, num_bins: usize, resolution_m: f64) -> Result<Self> {
        let bad = |m: String| Error::invalid("doppler preprocessing", m);
        if !(resolution_m.is_finite() && resolution_m > 0.0) {
            return Err(bad(format!("resolution must be > 0 m, got {resolution_m}")));
        }
        if !(params.min_range_m >= 0.0 && params.max_range_m > params.min_range_m) {
            return Err(bad(format!(
                "range window [{}, {}) m is empty",
                params.min_range_m, params.max_range_m
            )));
        }
        if !(params.sigma_gauss_bins.is_finite() && params.sigma_gauss_bins > 0.0) {
            return Err(bad(format!(
                "sigma_gauss must be > 0 bins, got {}",
                params.sigma_gauss_bins
            )));
        }
        let first_bin = (params.min_range_m / resolution_m).floor() as usize;
        let end_bin = ((params.max_range_m / resolution_m).floor() as usize).min(num_bins);
        if end_bin <= first_bin + 1 {
            return Err(bad(format!(
                "range window [{}, {}) m covers no bins of a {num_bins}-bin row at {resolution_m} m/bin",
                params.min_range_m, params.max_range_m
            )));
        }
        let len = end_bin - first_bin;
        let kernel = gaussian_kernel(params.sigma_gauss_bins);
        let half = kernel.len() / 2;
        let fft_len = fast_len(len + (2 * half).max(params.pad_bins + 1));
        let mut planner = RealFftPlanner::<f32>::new();
        let r2c = planner.plan_fft_forward(fft_len);
        let c2r = planner.plan_fft_inverse(fft_len);
        let scratch_len = r2c.get_scratch_len().max(c2r.get_scratch_len());
        let mut time = r2c.make_input_vec();
        for (j, g) in kernel.iter().enumerate() {
            let idx = (j as isize - half as isize).rem_euclid(fft_len as isize) as usize;
            // The inverse FFT is unnormalised: fold 1/L into the kernel.
            time[idx] = (*g / fft_len as f64) as f32;
        }
        let mut gauss_spec = r2c.make_output_vec();
        let mut scratch = vec![Complex::new(0.0, 0.0); scratch_len];
        r2c.process_with_scratch(&mut time, &mut gauss_spec, &mut scratch)
            .map_err(|e| bad(format!("FFT of the Gaussian kernel: {e}")))?;
        let spec = r2c.make_output_vec();
        Ok(RowCorrelator {
            params,
            num_bins,
            first_bin,
            len,
            half,
            fft_len,
            spec_prev: spec.clone(),
            spec_cur: spec.clone(),
            spec,
            r2c,
            c2r,
            gauss_spec,
            time,
            scratch,
            q: vec![0.0; len],
            q_of_byte: [0.0; 256],
            prefix_cur: vec![0.0; len + 1],
            energy_prev: RowEnergy::default(),
            energy_cur: RowEnergy::default(),
        })
    }

    /// The parameters.
    pub fn params(&self) -> &PreprocessParams {
        &self.params
    }
    /// First window bin.
    pub fn first_bin(&self) -> usize {
        self.first_bin
    }
    /// Window length, bins.
    pub fn window_len(&self) -> usize {
        self.len
    }
    /// The FFT length used.
    pub fn fft_len(&self) -> usize {
        self.fft_len
    }
    /// Row length this correlator was built for.
    pub fn num_bins(&self) -> usize {
        self.num_bins
    }

    fn forward(&mut self) {
        // Lengths are fixed at construction: the call cannot fail.
        self.r2c
            .process_with_scratch(&mut self.time, &mut self.spec, &mut self.scratch)
            .expect("forward FFT lengths fixed at construction");
    }

    fn inverse(&mut self) {
        let n = self.spec.len();
        self.spec[0].im = 0.0;
        self.spec[n - 1].im = 0.0;
        self.c2r
            .process_with_scratch(&mut self.spec, &mut self.time, &mut self.scratch)
            .expect("inverse FFT lengths fixed at construction");
    }

    /// Filters one full row of power bytes (`num_bins`) into `out` (window
    /// length): docs/design/doppler.md §4.2 step 1 with the C++ noise estimate.
    ///
    /// The fast form of [`Self::filter_row_reference`] (same arithmetic up
    /// to f32 rounding): the row mean and the negative-part noise level come
    /// from a byte histogram, `q` from a 256-entry table, and the two
    /// exponentials from a branch-free polynomial `exp` ([`exp_neg`], ≤ 2 ulp)
    /// so the final loop vectorises.
    pub fn filter_row(&mut self, power: &[u8], out: &mut [f32]) {
        let n = self.len;
        let h = self.half;
        let src = &power[self.first_bin..self.first_bin + n];
        // Four interleaved histograms: repeated bytes do not serialise the
        // increments.
        let mut hists = [[0u32; 256]; 4];
        let chunks = src.chunks_exact(4);
        for &b in chunks.remainder() {
            hists[0][usize::from(b)] += 1;
        }
        for c in chunks {
            for j in 0..4 {
                hists[j][usize::from(c[j])] += 1;
            }
        }
        let mut hist = [0u32; 256];
        for (b, h) in hist.iter_mut().enumerate() {
            *h = hists[0][b] + hists[1][b] + hists[2][b] + hists[3][b];
        }
        let sum: u64 = hist
            .iter()
            .enumerate()
            .map(|(b, &c)| b as u64 * u64::from(c))
            .sum();
        // The byte sum is exact; the mean is the reference's f64 value.
        let mean = sum as f64 / (255.0 * n as f64);
        let (mut sum2, mut cnt) = (0f64, 0usize);
        for (b, qv) in self.q_of_byte.iter_mut().enumerate() {
            *qv = (b as f64 / 255.0 - mean) as f32;
            if *qv < 0.0 && hist[b] > 0 {
                sum2 += hist[b] as f64 * 2.0 * f64::from(*qv) * f64::from(*qv);
                cnt += hist[b] as usize;
            }
        }
        for (q, &b) in self.q.iter_mut().zip(src) {
            *q = self.q_of_byte[usize::from(b)];
        }
        self.smooth_q();
        let sigma_q = if cnt > 0 {
            0.1 * (sum2 / cnt as f64).sqrt()
        } else {
            0.034
        } as f32;
        let inv2s2 = 1.0 / (2.0 * sigma_q * sigma_q);
        let thr = self.params.z_q as f32 * sigma_q;
        for ((o, &q), &p) in out[..n].iter_mut().zip(&self.q).zip(&self.time[h..h + n]) {
            let x_qp = (q - p) * (q - p) * inv2s2;
            let x_p = p * p * inv2s2;
            let e_qp = exp_neg(x_qp);
            let e_p = exp_neg(x_p);
            let y = q * (1.0 - e_qp) + p * (e_qp - e_p);
            *o = if y > thr { y } else { 0.0 };
        }
    }

    /// `p = q ⊛ g` with reflect-101 borders, by FFT, into `time[h..h + n]`.
    fn smooth_q(&mut self) {
        let n = self.len;
        let h = self.half;
        self.time[h..h + n].copy_from_slice(&self.q);
        if n > h {
            // Reflect-101 borders: time[h − 1 − t] = q[1 + t] and
            // time[n + h + t] = q[n − 2 − t] for t < h (reflect101 without
            // the modulo; n > h keeps every index inside the row).
            for t in 0..h {
                self.time[h - 1 - t] = self.q[1 + t];
                self.time[n + h + t] = self.q[n - 2 - t];
            }
        } else {
            for j in (0..h).chain(n + h..n + 2 * h) {
                self.time[j] = self.q[reflect101(j as isize - h as isize, n)];
            }
        }
        self.time[n + 2 * h..].iter_mut().for_each(|x| *x = 0.0);
        self.forward();
        for (s, g) in self.spec.iter_mut().zip(&self.gauss_spec) {
            *s *= *g;
        }
        self.inverse();
    }

    /// The straightforward filter (f64 mean and noise sums over the row,
    /// libm `exp`): the reference [`Self::filter_row`] is tested against.
    pub fn filter_row_reference(&mut self, power: &[u8], out: &mut [f32]) {
        let n = self.len;
        let h = self.half;
        let src = &power[self.first_bin..self.first_bin + n];
        let mean = src.iter().map(|&b| f64::from(b)).sum::<f64>() / (255.0 * n as f64);
        for (q, &b) in self.q.iter_mut().zip(src) {
            *q = (f64::from(b) / 255.0 - mean) as f32;
        }
        self.smooth_q();
        // Noise level from the negative part of q.
        let (mut sum2, mut cnt) = (0f64, 0usize);
        for &q in &self.q {
            if q < 0.0 {
                sum2 += 2.0 * f64::from(q) * f64::from(q);
                cnt += 1;
            }
        }
        let sigma_q = if cnt > 0 {
            0.1 * (sum2 / cnt as f64).sqrt()
        } else {
            0.034
        } as f32;
        let inv2s2 = 1.0 / (2.0 * sigma_q * sigma_q);
        let thr = self.params.z_q as f32 * sigma_q;
        for k in 0..n {
            let q = self.q[k];
            let p = self.time[k + h];
            // exp(−x) for x > 40 is below 5e-18: skipping it changes y by
            // less than f32 resolution (most bins, since σ_q is small).
            let x_qp = (q - p) * (q - p) * inv2s2;
            let x_p = p * p * inv2s2;
            let e_qp = if x_qp > 40.0 { 0.0 } else { (-x_qp).exp() };
            let e_p = if x_p > 40.0 { 0.0 } else { (-x_p).exp() };
            let y = q * (1.0 - e_qp) + p * (e_qp - e_p);
            out[k] = if y > thr { y } else { 0.0 };
        }
    }

    /// Filters every row of `scan` into `out`.
    pub fn filter_scan(&mut self, scan: &RadarScan, out: &mut FilteredScan) -> Result<()> {
        self.filter_scan_with(scan, out, false)
    }

    /// [`Self::filter_scan`] with [`Self::filter_row_reference`].
    pub fn filter_scan_reference(
        &mut self,
        scan: &RadarScan,
        out: &mut FilteredScan,
    ) -> Result<()> {
        self.filter_scan_with(scan, out, true)
    }

    fn filter_scan_with(
        &mut self,
        scan: &RadarScan,
        out: &mut FilteredScan,
        reference: bool,
    ) -> Result<()> {
        if scan.num_bins != self.num_bins {
            return Err(Error::invalid(
                "radar scan",
                format!(
                    "scan has {} bins per row, the Doppler correlator was built for {}",
                    scan.num_bins, self.num_bins
                ),
            ));
        }
        let m = scan.num_azimuths();
        let n = self.len;
        out.first_bin = self.first_bin;
        out.len = n;
        out.rows.resize(m * n, 0.0);
        out.nonzero.clear();
        for i in 0..m {
            let row = &mut out.rows[i * n..(i + 1) * n];
            if reference {
                self.filter_row_reference(scan.row_power(i), row);
            } else {
                self.filter_row(scan.row_power(i), row);
            }
            out.nonzero.push(row.iter().any(|&x| x != 0.0));
        }
        Ok(())
    }

    /// Spectrum of a window-length row into `spec_cur` and its windowed
    /// energies into `energy_cur`.
    fn load_row(&mut self, row: &[f32]) {
        let n = self.len;
        self.time[..n].copy_from_slice(row);
        self.time[n..].iter_mut().for_each(|x| *x = 0.0);
        self.energy_cur.compute(row, self.params.pad_bins);
        self.forward();
        std::mem::swap(&mut self.spec, &mut self.spec_cur);
    }

    /// Normalised cross-correlation of every adjacent pair (i, i+1) of
    /// `filtered` whose rows are both non-zero, argmax lag over
    /// −pad..=pad (first maximum wins, as OpenCV's `minMaxLoc`).
    ///
    /// Each row's forward FFT serves both of its pairs; the normalisation
    /// needs only the energies of the first and last `pad` bins and the
    /// total (`RowEnergy`), not a prefix sum over the row.
    pub fn correlate_adjacent(&mut self, filtered: &FilteredScan, out: &mut Vec<PairLag>) {
        out.clear();
        let m = filtered.num_rows();
        if m < 2 || filtered.len != self.len {
            return;
        }
        let pad = self.params.pad_bins;
        let l = self.fft_len;
        let inv_l = l as f64;
        let mut prev_loaded = false;
        for i in 0..m - 1 {
            if !(filtered.nonzero[i] && filtered.nonzero[i + 1]) {
                prev_loaded = false;
                continue;
            }
            if !prev_loaded {
                self.load_row(filtered.row(i));
                std::mem::swap(&mut self.spec_prev, &mut self.spec_cur);
                std::mem::swap(&mut self.energy_prev, &mut self.energy_cur);
            }
            self.load_row(filtered.row(i + 1));
            let e_a = self.energy_prev.total;
            for ((s, a), b) in self
                .spec
                .iter_mut()
                .zip(&self.spec_prev)
                .zip(&self.spec_cur)
            {
                *s = a.conj() * *b;
            }
            self.inverse();
            let eb = &self.energy_cur;
            let mut best = (i32::MIN, f32::NEG_INFINITY);
            // d < 0: row i+1 loses its last |d| bins; circular index L + d.
            for d in -(pad as i64)..0 {
                let e_b = eb.without_tail((-d) as usize);
                let denom = (e_a * e_b).sqrt();
                let c = f64::from(self.time[(l as i64 + d) as usize]) / inv_l;
                let v = if denom > 0.0 { (c / denom) as f32 } else { 0.0 };
                if v > best.1 {
                    best = (d as i32, v);
                }
            }
            for d in 0..=pad {
                let e_b = eb.without_head(d);
                let denom = (e_a * e_b).sqrt();
                let c = f64::from(self.time[d]) / inv_l;
                let v = if denom > 0.0 { (c / denom) as f32 } else { 0.0 };
                if v > best.1 {
                    best = (d as i32, v);
                }
            }
            out.push(PairLag {
                row: i,
                lag_bins: best.0,
                peak: best.1,
            });
            // Row i+1 becomes the next pair's row i.
            std::mem::swap(&mut self.spec_prev, &mut self.spec_cur);
            std::mem::swap(&mut self.energy_prev, &mut self.energy_cur);
            prev_loaded = true;
        }
    }

    /// Spectrum of a window-length row into `spec_cur` and its energy prefix sums.
    fn load_row_reference(&mut self, row: &[f32]) {
        let n = self.len;
        self.time[..n].copy_from_slice(row);
        self.time[n..].iter_mut().for_each(|x| *x = 0.0);
        self.prefix_cur[0] = 0.0;
        for k in 0..n {
            self.prefix_cur[k + 1] = self.prefix_cur[k] + f64::from(row[k]) * f64::from(row[k]);
        }
        self.forward();
        std::mem::swap(&mut self.spec, &mut self.spec_cur);
    }

    /// The straightforward form of [`Self::correlate_adjacent`] (full f64
    /// prefix sums of the row energies, one modulo per lag): the reference
    /// the fast path is tested against.
    pub fn correlate_adjacent_reference(
        &mut self,
        filtered: &FilteredScan,
        out: &mut Vec<PairLag>,
    ) {
        out.clear();
        let m = filtered.num_rows();
        if m < 2 || filtered.len != self.len {
            return;
        }
        let pad = self.params.pad_bins as i64;
        let n = self.len;
        let l = self.fft_len as i64;
        let mut prev_loaded = false;
        let mut prefix_prev = vec![0f64; n + 1];
        for i in 0..m - 1 {
            if !(filtered.nonzero[i] && filtered.nonzero[i + 1]) {
                prev_loaded = false;
                continue;
            }
            if !prev_loaded {
                self.load_row_reference(filtered.row(i));
                std::mem::swap(&mut self.spec_prev, &mut self.spec_cur);
                prefix_prev.copy_from_slice(&self.prefix_cur);
            }
            self.load_row_reference(filtered.row(i + 1));
            let e_a = prefix_prev[n];
            for ((s, a), b) in self
                .spec
                .iter_mut()
                .zip(&self.spec_prev)
                .zip(&self.spec_cur)
            {
                *s = a.conj() * *b;
            }
            self.inverse();
            let mut best = (i32::MIN, f32::NEG_INFINITY);
            for d in -pad..=pad {
                let e_b = if d >= 0 {
                    let d = (d as usize).min(n);
                    self.prefix_cur[n] - self.prefix_cur[d]
                } else {
                    let e = (n as i64 + d).max(0) as usize;
                    self.prefix_cur[e]
                };
                let denom = (e_a * e_b).sqrt();
                let c = self.time[d.rem_euclid(l) as usize] as f64 / self.fft_len as f64;
                let v = if denom > 0.0 { (c / denom) as f32 } else { 0.0 };
                if v > best.1 {
                    best = (d as i32, v);
                }
            }
            out.push(PairLag {
                row: i,
                lag_bins: best.0,
                peak: best.1,
            });
            // Row i+1 becomes the next pair's row i.
            std::mem::swap(&mut self.spec_prev, &mut self.spec_cur);
            prefix_prev.copy_from_slice(&self.prefix_cur);
            prev_loaded = true;
        }
    }
}

/// `c / sqrt(e_a · e_b(d))`, the correlation sum `c` at lag `d` normalised
/// by the template energy `e_a` and the energy of the overlapping part of
/// `b` (from its prefix sums of squares over `n` samples); 0 where the
/// denominator vanishes. Shared by the direct and the sparse forms.
fn normalise(c: f64, e_a: f64, prefix: &[f64], n: usize, d: i64) -> f32 {
    let e_b = if d >= 0 {
        prefix[n] - prefix[(d as usize).min(n)]
    } else {
        prefix[(n as i64 + d).max(0) as usize]
    };
    let denom = (e_a * e_b).sqrt();
    if denom > 0.0 { (c / denom) as f32 } else { 0.0 }
}

/// Direct (O(N·pad)) normalised cross-correlation of template `a` against
/// `b` zero-padded by `pad` on both sides: `out[d + pad]` for d in
/// −pad..=pad is `Σ_k a[k] b[k+d] / sqrt(Σ a² · Σ_k b[k+d]²)` (OpenCV
/// `TM_CCORR_NORMED`), 0 where a denominator vanishes. `a` and `b` have the
/// same length.
pub fn normalized_xcorr_direct(a: &[f32], b: &[f32], pad: usize, out: &mut Vec<f32>) {
    let n = a.len().min(b.len());
    out.clear();
    let e_a: f64 = a[..n].iter().map(|&x| f64::from(x) * f64::from(x)).sum();
    let mut prefix = vec![0f64; n + 1];
    for k in 0..n {
        prefix[k + 1] = prefix[k] + f64::from(b[k]) * f64::from(b[k]);
    }
    for d in -(pad as i64)..=(pad as i64) {
        let (k0, k1) = if d >= 0 {
            (0usize, (n as i64 - d).max(0) as usize)
        } else {
            ((-d) as usize, n)
        };
        let mut c = 0f64;
        for k in k0..k1.max(k0) {
            c += f64::from(a[k]) * f64::from(b[(k as i64 + d) as usize]);
        }
        out.push(normalise(c, e_a, &prefix, n, d));
    }
}

/// Scratch of [`normalized_xcorr_sparse`] (reused across calls).
#[derive(Debug, Clone, Default)]
pub struct SparseXcorr {
    /// `b` as f64, `pad` zeros on both sides plus one block of slack.
    b_pad: Vec<f64>,
    /// Non-zero samples of `a`: (index, value).
    nz: Vec<(usize, f64)>,
    prefix: Vec<f64>,
}

/// Lags computed together by [`normalized_xcorr_sparse`]: independent
/// accumulators (the sums of different lags do not wait on each other).
const XCORR_BLOCK: usize = 8;

/// [`normalized_xcorr_direct`], fast: the same sums over the non-zero
/// samples of `a` only (the filtered rows are mostly zero), for
/// [`XCORR_BLOCK`] lags at a time, with `b` zero-padded instead of a
/// bounds check per lag.
///
/// Equal to the direct form bit for bit up to the sign of a zero: every
/// lag's correlation sum adds the same products in the same order (k
/// increasing, f64, no fused multiply-add); the skipped and the padded
/// terms are products with a zero, and adding ±0 leaves a sum unchanged
/// (`tests/doppler.rs` compares the two on random inputs).
pub fn normalized_xcorr_sparse(
    a: &[f32],
    b: &[f32],
    pad: usize,
    scratch: &mut SparseXcorr,
    out: &mut Vec<f32>,
) {
    let n = a.len().min(b.len());
    out.clear();
    let e_a: f64 = a[..n].iter().map(|&x| f64::from(x) * f64::from(x)).sum();
    let prefix = &mut scratch.prefix;
    prefix.clear();
    prefix.push(0.0);
    for k in 0..n {
        let last = prefix[k];
        prefix.push(last + f64::from(b[k]) * f64::from(b[k]));
    }
    scratch.nz.clear();
    scratch.nz.extend(
        a[..n]
            .iter()
            .enumerate()
            .filter(|(_, x)| **x != 0.0)
            .map(|(k, &x)| (k, f64::from(x))),
    );
    let b_pad = &mut scratch.b_pad;
    b_pad.clear();
    b_pad.resize(n + 2 * pad + XCORR_BLOCK, 0.0);
    for k in 0..n {
        b_pad[pad + k] = f64::from(b[k]);
    }
    let lags = 2 * pad + 1;
    let mut first = 0usize;
    while first < lags {
        // Lags d = first - pad + j; b[k + d] is b_pad[k + first + j].
        let mut acc = [0f64; XCORR_BLOCK];
        for &(k, x) in &scratch.nz {
            let w = &b_pad[k + first..k + first + XCORR_BLOCK];
            for j in 0..XCORR_BLOCK {
                acc[j] += x * w[j];
            }
        }
        for (j, &c) in acc.iter().enumerate().take(lags - first) {
            let d = (first + j) as i64 - pad as i64;
            out.push(normalise(c, e_a, prefix, n, d));
        }
        first += XCORR_BLOCK;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fast_len_and_reflect() {
        assert_eq!(fast_len(4575), 4608);
        assert_eq!(fast_len(1), 1);
        assert_eq!(fast_len(7), 8);
        // reflect-101 of 0..5: -2 -> 2, -1 -> 1, 5 -> 3, 6 -> 2.
        // The closed-form borders of smooth_q agree with reflect101.
        for n in [5usize, 50] {
            for t in 0..4usize {
                let h = 4isize;
                assert_eq!(reflect101(h - 1 - t as isize - h, n), 1 + t);
                assert_eq!(reflect101(n as isize + t as isize, n), n - 2 - t);
            }
        }
        let r: Vec<usize> = [-2, -1, 0, 4, 5, 6]
            .iter()
            .map(|&i| reflect101(i, 5))
            .collect();
        assert_eq!(r, vec![2, 1, 0, 4, 3, 2]);
        // exp_neg against libm over [0, 40]: relative error within 2 ulp.
        let mut worst = 0f64;
        for i in 0..=400_000 {
            let x = i as f32 * 1e-4;
            let want = f64::from((-x).exp());
            let got = f64::from(exp_neg(x));
            worst = worst.max((got - want).abs() / want);
        }
        assert!(worst < 2.5e-7, "exp_neg worst relative error {worst}");
        assert_eq!(exp_neg(40.5), 0.0);
        assert_eq!(exp_neg(1e30), 0.0);
        assert_eq!(exp_neg(0.0), 1.0);
        let g = gaussian_kernel(15.0);
        assert_eq!(g.len(), 91);
        assert!((g.iter().sum::<f64>() - 1.0).abs() < 1e-12);
    }
}
