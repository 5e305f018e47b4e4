//! Single-scan longitudinal speed of a vehicle box from its residual
//! Doppler (the project paper, Section III-C, equation 3; docs/design/doppler.md §6).
//!
//! Input: the **ego-Doppler-corrected** scan ([`super::undistort()`] with
//! [`super::UndistortOptions::doppler_only`]) and a radar-frame box
//! (`yaw` from +x toward +y, the azimuth direction).
//!
//! 1. Annular sector: ranges `[r_near − 1 m, r_far + 1 m]` (r_near the
//!    distance from the radar to the box rectangle, r_far to its farthest
//!    corner) and the box's azimuth extent widened on each side by
//!    `atan(1 m / max(r_near, 1 m))`, i.e. at least 1 m of cross-range at
//!    every range of the sector (the paper leaves the conversion open).
//! 2. Adjacent pairs (i, i+1) of rows inside the sector with opposite chirps
//!    and non-zero filtered content in the sector ("valid pairs",
//!    `pairs_total`): normalised cross-correlation of the two rows'
//!    filtered range crops (same preprocessing as the ego estimator; the
//!    whole row is filtered, then cropped), lags −pad..=pad; up to three
//!    local maxima (positive, strongest first) give candidate radial
//!    velocities with the ego estimator's pair formula.
//! 3. Consensus: every pair's strongest candidate is a hypothesis; the one
//!    with the most strongest-candidate votes within 3 m/s wins (ties: the
//!    smaller summed deviation); fewer than half of the valid pairs → no
//!    estimate. Then every pair contributes its candidate closest to the
//!    winner within 3 m/s.
//! 4. Equation 3 over the measurements with |cos(θ_i − ψ)| ≥ cos 75°:
//!    `v̂ = −Σ c_i d_i / Σ c_i²` (`pairs_used` = their number); the
//!    2 m/s deadband sets |v̂| < 2 m/s to 0.
//!
//! # Doppler-aware sector ([`SectorMethod::Recentred`], the default)
//!
//! Deviation from the paper (issue 18). After the ego correction a target's
//! own radial velocity `d_i` still moves its returns along each beam: an
//! up-chirp row shows them at `r − β d_i`, a down-chirp row at `r + β d_i`
//! (docs/design/doppler.md §2 with the residual `u = d_i`, §6.5). At 30 m/s and
//! β = 0.049 s that is ±1.5 m, beyond the paper's 1 m buffer, so a fixed
//! sector cuts part of one chirp's return and the correlation lag is biased
//! toward zero (the estimate comes out low). Widening the buffer lets more
//! clutter in (fewer pairs agree: fewer estimates). Instead the sector
//! follows the motion it measures:
//!
//! 1. pass 0 is the paper's method on the paper's sector;
//! 2. with the previous raw estimate `v̂` every row's crop is shifted by the
//!    displacement `v̂` implies for that row, `+β v̂ c_i` on up-chirps and
//!    `−β v̂ c_i` on down-chirps (`c_i = cos(θ_i − ψ)`, `d_i = −v̂ c_i`),
//!    rounded to bins; each pair's lag is measured between the shifted
//!    crops and the shift difference added back, so candidates are absolute
//!    lags as in pass 0; consensus and equation 3 are re-run;
//! 3. repeat while the estimate moves by more than `recentre_tol_mps`, at
//!    most `recentre_passes` times. A refinement pass that is rejected keeps
//!    the last accepted estimate.
//! 4. When pass 0 finds no consensus (or no pairs), the cut returns may be
//!    why: a seed pass runs on the range window widened on both sides by
//!    the largest plausible shift `β · max_speed_mps` (40 m/s: 1.96 m at
//!    β = 0.049 s), and its estimate, if any, seeds the re-centred
//!    paper-size passes of step 2. Only an estimate of a re-centred
//!    paper-size pass is returned, so the wide window's extra clutter can
//!    seed but never decide an estimate.
//!
//! The crops keep the paper's 1 m buffer and size; only their position
//! follows the target, so no extra clutter is let in and no parameter is
//! tuned to a speed: at the true velocity both chirps' returns sit centred
//! in their crops whatever the speed. When the crop is centred the lag is
//! unbiased, so the true velocity is the fixed point the passes move toward.
//!
//! # Fast path
//!
//! [`VehicleDopplerEstimator::prepare_raw`] takes the raw scan and the ego
//! velocity and corrects and filters a row only when a box's sector first
//! needs it (about a tenth of the rows of a scan with ten vehicles); the
//! whole-scan form, [`VehicleDopplerEstimator::prepare`] on the output of
//! [`super::undistort()`], is kept as its reference and gives identical
//! estimates (`tests/doppler.rs`). Each pair is correlated by
//! [`normalized_xcorr_sparse`] (the direct sums over the non-zero samples
//! only, eight lags at a time); [`normalized_xcorr_direct`] stays as its
//! reference ([`VehicleDopplerEstimator::set_direct_xcorr`]).
//!
//! # Uncertainty (`v_long_std`)
//!
//! From the spread of the pair solutions around equation 3: with residuals
//! `e_i = d_i + v̂ c_i` of the `n` used measurements,
//! `σ_v² = max(Σ e_i² / (n − 1), q²/12) / Σ c_i²`, `q` the velocity quantum
//! of one lag bin, `res / (2β)` (docs/design/doppler.md §1.1); for `n = 1` only the
//! quantum term. That is the least-squares standard error of `v̂` with the
//! pair noise estimated from the pairs themselves, floored by the lag
//! quantisation (a perfect fit of integer lags is not a zero error).

use super::correlate::{
    FilteredScan, PreprocessParams, RowCorrelator, SparseXcorr, normalized_xcorr_direct,
    normalized_xcorr_sparse,
};
use super::pair_velocity_mps;
use crate::boreas::radar::{Chirp, RadarScan};
use crate::labels::{DopplerEstimate, LabelBox};
use crate::{Error, Result};

/// How the sector's crop is placed (module docs).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SectorMethod {
    /// The paper's fixed buffered sector (Section III-C).
    Paper,
    /// The paper's sector re-centred per chirp by the shift the estimate
    /// implies, re-estimated (radlab's default; module docs).
    Recentred,
}

impl SectorMethod {
    pub const ALL: [SectorMethod; 2] = [SectorMethod::Paper, SectorMethod::Recentred];

    /// `"paper"` or `"recentred"` (exact spelling).
    pub fn parse(s: &str) -> Option<SectorMethod> {
        SectorMethod::ALL.into_iter().find(|m| m.as_str() == s)
    }

    pub fn as_str(self) -> &'static str {
        match self {
            SectorMethod::Paper => "paper",
            SectorMethod::Recentred => "recentred",
        }
    }
}

impl std::fmt::Display for SectorMethod {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// Parameters of the per-vehicle estimator.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VehicleParams {
    /// Sector placement: [`SectorMethod::Paper`] or the re-centred default.
    pub method: SectorMethod,
    /// Re-centring passes after pass 0 at most (3).
    pub recentre_passes: u32,
    /// Stop re-centring when the estimate moves less than this, m/s (0.25).
    pub recentre_tol_mps: f64,
    /// Largest plausible target speed, m/s (40): the range widening of the
    /// seed pass when the paper-size pass 0 finds no consensus.
    pub max_speed_mps: f64,
    /// Doppler β, s.
    pub beta_s: f64,
    /// Row preprocessing (the ego estimator's); `pad_bins` is the lag range.
    pub preprocess: PreprocessParams,
    /// Sector buffer in range and cross-range, m (1).
    pub buffer_m: f64,
    /// Correlation maxima kept per pair (3).
    pub max_peaks: usize,
    /// Consensus tolerance, m/s (3).
    pub consensus_tol_mps: f64,
    /// Fraction of the valid pairs the winning cluster needs (0.5).
    pub min_consensus_fraction: f64,
    /// Measurements need |cos(θ_i − ψ)| ≥ this (cos 75°).
    pub min_abs_cos: f64,
    /// |v̂| below this is set to 0, m/s (2).
    pub deadband_mps: f64,
}

impl VehicleParams {
    /// The paper's method with β = `beta_s`.
    pub fn paper(beta_s: f64) -> Self {
        VehicleParams {
            method: SectorMethod::Paper,
            recentre_passes: 3,
            recentre_tol_mps: 0.25,
            max_speed_mps: 40.0,
            beta_s,
            preprocess: PreprocessParams::default(),
            buffer_m: 1.0,
            max_peaks: 3,
            consensus_tol_mps: 3.0,
            min_consensus_fraction: 0.5,
            min_abs_cos: 75f64.to_radians().cos(),
            deadband_mps: 2.0,
        }
    }

    /// radlab's default: the paper's parameters with the re-centred sector.
    pub fn recentred(beta_s: f64) -> Self {
        VehicleParams {
            method: SectorMethod::Recentred,
            ..VehicleParams::paper(beta_s)
        }
    }

    /// The parameters of `method` with β = `beta_s`.
    pub fn of_method(method: SectorMethod, beta_s: f64) -> Self {
        match method {
            SectorMethod::Paper => VehicleParams::paper(beta_s),
            SectorMethod::Recentred => VehicleParams::recentred(beta_s),
        }
    }
}

/// Why a box got no estimate.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Rejection {
    /// The radar lies inside the box, or the sector has no window bins.
    Geometry,
    /// No valid adjacent pair in the sector.
    NoPairs,
    /// The winning cluster holds fewer than half of the valid pairs.
    NoConsensus,
    /// Every consensus measurement is near-broadside.
    Broadside,
}

/// Result for one box.
#[derive(Debug, Clone, PartialEq)]
pub struct VehicleDopplerResult {
    /// Signed longitudinal speed along the box heading before the deadband, m/s.
    pub v_long_raw_mps: Option<f64>,
    /// After the deadband (the tracker prior), m/s.
    pub v_long_mps: Option<f64>,
    /// 1-σ of the raw estimate from the pair spread (module docs), m/s.
    pub v_long_std_mps: Option<f64>,
    /// Re-centring passes run after pass 0 (0 for the paper's method).
    pub recentre_passes: u32,
    /// Measurements used in equation 3.
    pub pairs_used: u32,
    /// Valid pairs in the sector.
    pub pairs_total: u32,
    /// Consensus measurements (pair mid-azimuth rad, radial velocity d_i m/s,
    /// positive approaching), before the broadside filter.
    pub measurements: Vec<(f64, f64)>,
    pub rejection: Option<Rejection>,
}

impl VehicleDopplerResult {
    /// The radlab-json form.
    pub fn to_label(&self) -> DopplerEstimate {
        DopplerEstimate {
            v_long: self.v_long_mps,
            pairs_used: self.pairs_used,
            pairs_total: self.pairs_total,
            v_long_std: self.v_long_std_mps,
        }
    }

    fn rejected(why: Rejection, pairs_total: u32, measurements: Vec<(f64, f64)>) -> Self {
        VehicleDopplerResult {
            v_long_raw_mps: None,
            v_long_mps: None,
            v_long_std_mps: None,
            recentre_passes: 0,
            pairs_used: 0,
            pairs_total,
            measurements,
            rejection: Some(why),
        }
    }
}

/// Radar-frame annular sector of a box.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sector {
    pub r_min_m: f64,
    pub r_max_m: f64,
    /// Centre azimuth, rad, and the extent relative to it.
    pub az_center_rad: f64,
    pub az_lo_rad: f64,
    pub az_hi_rad: f64,
}

fn wrap_pi(a: f64) -> f64 {
    let t = std::f64::consts::TAU;
    let mut x = a.rem_euclid(t);
    if x > std::f64::consts::PI {
        x -= t;
    }
    x
}

/// The buffered annular sector of box `b` (`None` when the radar is inside it).
pub fn sector_of_box(b: &LabelBox, buffer_m: f64) -> Option<Sector> {
    let (s, c) = b.yaw.sin_cos();
    let (hl, hw) = (b.l / 2.0, b.w / 2.0);
    // Distance from the origin to the rectangle, in box coordinates.
    let ox = -(c * b.x + s * b.y);
    let oy = s * b.x - c * b.y;
    let dx = (ox.abs() - hl).max(0.0);
    let dy = (oy.abs() - hw).max(0.0);
    let r_near = dx.hypot(dy);
    if r_near <= 0.0 {
        return None;
    }
    let az_c = b.y.atan2(b.x);
    let (mut lo, mut hi, mut r_far) = (f64::INFINITY, f64::NEG_INFINITY, 0f64);
    for (u, v) in [(hl, hw), (hl, -hw), (-hl, hw), (-hl, -hw)] {
        let x = b.x + c * u - s * v;
        let y = b.y + s * u + c * v;
        let rel = wrap_pi(y.atan2(x) - az_c);
        lo = lo.min(rel);
        hi = hi.max(rel);
        r_far = r_far.max(x.hypot(y));
    }
    let margin = (buffer_m / r_near.max(1.0)).atan();
    Some(Sector {
        r_min_m: (r_near - buffer_m).max(0.0),
        r_max_m: r_far + buffer_m,
        az_center_rad: az_c,
        az_lo_rad: lo - margin,
        az_hi_rad: hi + margin,
    })
}

/// Local maxima (positive) of `corr` (index = lag + pad), strongest first,
/// at most `k`: `(lag_bins, value)`.
///
/// A maximum needs a neighbour on both sides: the first and last lags of
/// the searched window are not maxima of the correlation (it may still rise
/// beyond the window), only of its truncation. Counting them let noise in
/// short sector crops produce candidates at exactly ±pad bins (±44.7 m/s at
/// pad 100, β 0.049 s), which won the consensus of far boxes with one or two
/// pairs.
pub fn top_peaks(corr: &[f32], pad: usize, k: usize, out: &mut Vec<(i32, f32)>) {
    out.clear();
    let n = corr.len();
    for i in 1..n.saturating_sub(1) {
        let v = corr[i];
        if v > 0.0 && v > corr[i - 1] && v >= corr[i + 1] {
            out.push((i as i32 - pad as i32, v));
        }
    }
    out.sort_by(|a, b| b.1.total_cmp(&a.1).then(a.0.abs().cmp(&b.0.abs())));
    out.truncate(k);
}

/// Where the filtered rows come from.
#[derive(Debug, Clone, Copy, PartialEq)]
enum RowSource {
    /// Every row filtered from an ego-Doppler-corrected scan
    /// ([`VehicleDopplerEstimator::prepare`]).
    Corrected,
    /// Rows corrected and filtered on first use from the raw scan and
    /// this ego velocity (m/s) ([`VehicleDopplerEstimator::prepare_raw`]).
    Raw { vx_mps: f64, vy_mps: f64 },
}

/// Per-vehicle Doppler estimator: prepares a scan once ([`Self::prepare`]
/// or [`Self::prepare_raw`]) and then estimates any number of boxes.
#[derive(Debug)]
pub struct VehicleDopplerEstimator {
    params: VehicleParams,
    correlator: RowCorrelator,
    filtered: FilteredScan,
    /// Whether row i of `filtered` holds its filtered row.
    ready: Vec<bool>,
    source: RowSource,
    /// One corrected row (the raw source).
    row_buf: Vec<u8>,
    prepared_timestamp_us: Option<i64>,
    corr: Vec<f32>,
    xcorr: SparseXcorr,
    /// Use [`normalized_xcorr_direct`] (the reference) instead of
    /// [`normalized_xcorr_sparse`].
    direct_xcorr: bool,
    peaks: Vec<(i32, f32)>,
}

/// Whether row `row` of `scan` lies in the azimuth extent of `sec`.
fn row_in_sector(scan: &RadarScan, sec: &Sector, row: usize) -> bool {
    let rel = wrap_pi(scan.azimuth_rad(row) - sec.az_center_rad);
    rel >= sec.az_lo_rad && rel <= sec.az_hi_rad
}

impl VehicleDopplerEstimator {
    /// Plans for scans of `num_bins` bins at `resolution_m`.
    pub fn new(params: VehicleParams, num_bins: usize, resolution_m: f64) -> Result<Self> {
        if !(params.beta_s.is_finite() && params.beta_s > 0.0) {
            return Err(Error::invalid(
                "doppler beta",
                format!("β must be > 0 s, got {}", params.beta_s),
            ));
        }
        Ok(VehicleDopplerEstimator {
            params,
            correlator: RowCorrelator::new(params.preprocess, num_bins, resolution_m)?,
            filtered: FilteredScan::default(),
            ready: Vec::new(),
            source: RowSource::Corrected,
            row_buf: Vec::new(),
            prepared_timestamp_us: None,
            corr: Vec::new(),
            xcorr: SparseXcorr::default(),
            direct_xcorr: false,
            peaks: Vec::new(),
        })
    }

    /// Correlate every pair with [`normalized_xcorr_direct`] (`true`, the
    /// reference) or [`normalized_xcorr_sparse`] (`false`, the default; the
    /// same values up to the sign of a zero).
    pub fn set_direct_xcorr(&mut self, direct: bool) {
        self.direct_xcorr = direct;
    }

    /// Filters every row of the ego-Doppler-corrected `scan` (the
    /// reference form of [`Self::prepare_raw`]).
    pub fn prepare(&mut self, scan: &RadarScan) -> Result<()> {
        self.correlator.filter_scan(scan, &mut self.filtered)?;
        self.ready.clear();
        self.ready.resize(scan.num_azimuths(), true);
        self.source = RowSource::Corrected;
        self.prepared_timestamp_us = Some(scan.timestamp_us());
        Ok(())
    }

    /// Prepares the **raw** `scan` with radar ego velocity `(vx_mps,
    /// vy_mps)`: a row is ego-Doppler corrected
    /// ([`super::undistort::doppler_correct_row`]) and filtered only when a
    /// box's sector first needs it, so a scan costs its boxes' rows, not
    /// the whole scan's undistortion and filter. Then pass the raw scan to
    /// [`Self::estimate_box`]: the estimates equal those of
    /// [`Self::prepare`] on `undistort(scan, vx, vy, doppler_only(β))`
    /// (the same row arithmetic; tested in `tests/doppler.rs`).
    pub fn prepare_raw(&mut self, scan: &RadarScan, vx_mps: f64, vy_mps: f64) -> Result<()> {
        if !(vx_mps.is_finite() && vy_mps.is_finite()) {
            return Err(Error::invalid(
                "ego velocity",
                format!("must be finite, got ({vx_mps}, {vy_mps}) m/s"),
            ));
        }
        let (m, nb) = (scan.num_azimuths(), scan.num_bins);
        if nb != self.correlator.num_bins() || scan.power.len() != m * nb {
            return Err(Error::invalid(
                "radar scan",
                format!(
                    "{m} rows x {nb} bins ({} power bytes); the Doppler correlator was built for {} bins",
                    scan.power.len(),
                    self.correlator.num_bins()
                ),
            ));
        }
        let n = self.correlator.window_len();
        self.filtered.first_bin = self.correlator.first_bin();
        self.filtered.len = n;
        self.filtered.rows.resize(m * n, 0.0);
        self.filtered.nonzero.clear();
        self.filtered.nonzero.resize(m, false);
        self.ready.clear();
        self.ready.resize(m, false);
        self.row_buf.resize(nb, 0);
        self.source = RowSource::Raw { vx_mps, vy_mps };
        self.prepared_timestamp_us = Some(scan.timestamp_us());
        Ok(())
    }

    /// Makes every row of sector `sec` ready (raw source: corrects and
    /// filters the ones not yet done).
    fn ensure_sector_rows(&mut self, scan: &RadarScan, sec: &Sector) {
        let RowSource::Raw { vx_mps, vy_mps } = self.source else {
            return;
        };
        let n = self.filtered.len;
        for i in 0..scan.num_azimuths() {
            if self.ready[i] || !row_in_sector(scan, sec, i) {
                continue;
            }
            super::undistort::doppler_correct_row(
                scan,
                i,
                vx_mps,
                vy_mps,
                self.params.beta_s,
                &mut self.row_buf,
            );
            let row = &mut self.filtered.rows[i * n..(i + 1) * n];
            self.correlator.filter_row(&self.row_buf, row);
            self.filtered.nonzero[i] = row.iter().any(|&x| x != 0.0);
            self.ready[i] = true;
        }
    }

    /// [`Self::prepare`] then [`Self::estimate_box`] for every box.
    pub fn estimate_scan(
        &mut self,
        scan: &RadarScan,
        boxes: &[LabelBox],
    ) -> Result<Vec<VehicleDopplerResult>> {
        self.prepare(scan)?;
        boxes.iter().map(|b| self.estimate_box(scan, b)).collect()
    }

    /// Estimates box `b` in the prepared scan `scan` (the scan given to
    /// [`Self::prepare`] or [`Self::prepare_raw`]).
    pub fn estimate_box(&mut self, scan: &RadarScan, b: &LabelBox) -> Result<VehicleDopplerResult> {
        if self.prepared_timestamp_us != Some(scan.timestamp_us())
            || self.filtered.num_rows() != scan.num_azimuths()
        {
            return Err(Error::invalid(
                "vehicle doppler",
                format!(
                    "scan {} was not prepared (call prepare first)",
                    scan.timestamp_us()
                ),
            ));
        }
        if ![b.x, b.y, b.yaw, b.l, b.w].iter().all(|v| v.is_finite()) || b.l <= 0.0 || b.w <= 0.0 {
            return Err(Error::invalid(
                "box",
                format!(
                    "box at ({}, {}) yaw {} size {} x {} is not a finite positive box",
                    b.x, b.y, b.yaw, b.l, b.w
                ),
            ));
        }
        let p = self.params;
        let Some(sec) = sector_of_box(b, p.buffer_m) else {
            return Ok(VehicleDopplerResult::rejected(
                Rejection::Geometry,
                0,
                vec![],
            ));
        };
        // Bins of the sector inside the filtered window.
        let w0 = self.filtered.first_bin as i64;
        let w1 = w0 + self.filtered.len as i64;
        let k0 = (scan.fractional_bin(sec.r_min_m).ceil() as i64).max(w0);
        let k1 = (scan.fractional_bin(sec.r_max_m).floor() as i64 + 1).min(w1);
        if k1 - k0 < 2 {
            return Ok(VehicleDopplerResult::rejected(
                Rejection::Geometry,
                0,
                vec![],
            ));
        }
        let (c0, c1) = (k0 - w0, k1 - w0);
        self.ensure_sector_rows(scan, &sec);
        let first = self.pass(scan, b, &sec, c0, c1, None);
        if p.method == SectorMethod::Paper {
            return Ok(first);
        }
        let mut best = first;
        let mut passes = 0u32;
        if best.v_long_raw_mps.is_none() && best.rejection != Some(Rejection::Broadside) {
            // Seed pass: the range window widened on both sides by the
            // largest plausible shift β · max_speed (the azimuth extent
            // unchanged: the shift is along the beam), then re-centred
            // paper-size passes; only an estimate of a re-centred pass is
            // kept.
            let extra = (p.beta_s * p.max_speed_mps / scan.resolution_m).ceil() as i64;
            let len = self.filtered.len as i64;
            let (w0c, w1c) = ((c0 - extra).max(0), (c1 + extra).min(len));
            let seed = self.pass(scan, b, &sec, w0c, w1c, None);
            if let Some(v_seed) = seed.v_long_raw_mps {
                passes += 1;
                let next = self.pass(scan, b, &sec, c0, c1, Some(v_seed));
                if next.v_long_raw_mps.is_some() {
                    best = next;
                }
            }
        }
        while passes < p.recentre_passes {
            let Some(v_prev) = best.v_long_raw_mps else {
                break;
            };
            passes += 1;
            let next = self.pass(scan, b, &sec, c0, c1, Some(v_prev));
            let Some(v) = next.v_long_raw_mps else {
                break;
            };
            best = next;
            if (v - v_prev).abs() < p.recentre_tol_mps {
                break;
            }
        }
        best.recentre_passes = passes;
        Ok(best)
    }

    /// One estimate with the sector crop `[c0, c1)` (filtered-window bins),
    /// every row's crop shifted by the displacement `shift_by` (a raw
    /// longitudinal speed, m/s) implies for it (module docs), or unshifted.
    fn pass(
        &mut self,
        scan: &RadarScan,
        b: &LabelBox,
        sec: &Sector,
        c0: i64,
        c1: i64,
        shift_by: Option<f64>,
    ) -> VehicleDopplerResult {
        let p = self.params;
        let len = self.filtered.len as i64;
        let in_sector = |row: usize| row_in_sector(scan, sec, row);
        // Crop offset of a row, bins: +β v̂ c on up-chirps, −β v̂ c on
        // down-chirps, kept inside the filtered window.
        let offset = |row: usize| -> i64 {
            let Some(v) = shift_by else {
                return 0;
            };
            let c = (scan.azimuth_rad(row) - b.yaw).cos();
            let sgn = if scan.chirp(row) == Chirp::Up {
                1.0
            } else {
                -1.0
            };
            let o = (sgn * p.beta_s * v * c / scan.resolution_m).round() as i64;
            o.clamp(-c0, len - c1)
        };
        let pad = p.preprocess.pad_bins;
        // (mid azimuth, candidates strongest first)
        let mut pairs: Vec<(f64, Vec<f64>)> = Vec::new();
        for i in 0..scan.num_azimuths() - 1 {
            if !(in_sector(i) && in_sector(i + 1)) || scan.chirp(i) == scan.chirp(i + 1) {
                continue;
            }
            let (oa, ob) = (offset(i), offset(i + 1));
            let a = &self.filtered.row(i)[(c0 + oa) as usize..(c1 + oa) as usize];
            let bb = &self.filtered.row(i + 1)[(c0 + ob) as usize..(c1 + ob) as usize];
            if a.iter().all(|&x| x == 0.0) || bb.iter().all(|&x| x == 0.0) {
                continue;
            }
            if self.direct_xcorr {
                normalized_xcorr_direct(a, bb, pad, &mut self.corr);
            } else {
                normalized_xcorr_sparse(a, bb, pad, &mut self.xcorr, &mut self.corr);
            }
            top_peaks(&self.corr, pad, p.max_peaks, &mut self.peaks);
            if self.peaks.is_empty() {
                continue;
            }
            let up = scan.chirp(i) == Chirp::Up;
            // Lag between the crops plus the crops' own offset difference:
            // the absolute lag of row i+1 against row i.
            let dl = (ob - oa) as f64;
            let cands = self
                .peaks
                .iter()
                .map(|&(d, _)| {
                    pair_velocity_mps(f64::from(d) + dl, scan.resolution_m, p.beta_s, up)
                })
                .collect();
            let a0 = scan.azimuth_rad(i);
            let a1 = a0 + wrap_pi(scan.azimuth_rad(i + 1) - a0);
            pairs.push((0.5 * (a0 + a1), cands));
        }
        let total = pairs.len() as u32;
        if pairs.is_empty() {
            return VehicleDopplerResult::rejected(Rejection::NoPairs, 0, vec![]);
        }
        // Consensus over the strongest candidates.
        let tol = p.consensus_tol_mps;
        let mut best: Option<(f64, usize, f64)> = None;
        for (_, c) in &pairs {
            let h = c[0];
            let (mut votes, mut dev) = (0usize, 0f64);
            for (_, o) in &pairs {
                let e = (o[0] - h).abs();
                if e <= tol {
                    votes += 1;
                    dev += e;
                }
            }
            let better = match best {
                None => true,
                Some((_, bv, bd)) => votes > bv || (votes == bv && dev < bd),
            };
            if better {
                best = Some((h, votes, dev));
            }
        }
        let (h, votes, _) = best.expect("pairs is non-empty");
        if (votes as f64) < p.min_consensus_fraction * total as f64 {
            return VehicleDopplerResult::rejected(Rejection::NoConsensus, total, vec![]);
        }
        let mut meas = Vec::new();
        for (az, c) in &pairs {
            let closest = c
                .iter()
                .copied()
                .filter(|v| (v - h).abs() <= tol)
                .min_by(|x, y| (x - h).abs().total_cmp(&(y - h).abs()));
            if let Some(d) = closest {
                meas.push((*az, d));
            }
        }
        // Equation 3.
        let (mut num, mut den, mut used) = (0f64, 0f64, 0u32);
        for &(az, d) in &meas {
            let ci = (az - b.yaw).cos();
            if ci.abs() >= p.min_abs_cos {
                num += ci * d;
                den += ci * ci;
                used += 1;
            }
        }
        if used == 0 || den <= 0.0 {
            return VehicleDopplerResult::rejected(Rejection::Broadside, total, meas);
        }
        let v_raw = -num / den;
        // Standard error from the pair spread, floored by the lag quantum.
        let q = scan.resolution_m / (2.0 * p.beta_s);
        let mut sse = 0f64;
        for &(az, d) in &meas {
            let ci = (az - b.yaw).cos();
            if ci.abs() >= p.min_abs_cos {
                sse += (d + v_raw * ci).powi(2);
            }
        }
        let pair_var = if used > 1 {
            sse / f64::from(used - 1)
        } else {
            0.0
        };
        let v_std = (pair_var.max(q * q / 12.0) / den).sqrt();
        let v = if v_raw.abs() < p.deadband_mps {
            0.0
        } else {
            v_raw
        };
        VehicleDopplerResult {
            v_long_raw_mps: Some(v_raw),
            v_long_mps: Some(v),
            v_long_std_mps: Some(v_std),
            recentre_passes: 0,
            pairs_used: used,
            pairs_total: total,
            measurements: meas,
            rejection: None,
        }
    }
}
