//! Spinning-radar Doppler: ego velocity, undistortion and the per-vehicle
//! velocity prior (docs/design/doppler.md; the project paper,
//! Sections III-B and III-C).
//!
//! - [`correlate`]: the published per-row preprocessing (Cen-2018 style
//!   filter) and the adjacent-azimuth normalised cross-correlation, FFT-based
//!   with cached realfft plans and scratch ([`RowCorrelator`]).
//! - [`ego`]: radar ego velocity from the per-pair radial velocities,
//!   RANSAC then Cauchy IRLS on `u = vx cos θ + vy sin θ`
//!   ([`EgoVelocityEstimator`]).
//! - [`undistort`](mod@undistort): ego-Doppler range correction and motion distortion
//!   (every azimuth to the scan time) of a polar scan ([`undistort()`];
//!   [`Undistorter::undistort_into`] reuses the output and scratch buffers).
//!
//! Speed: the filter, the correlation and the motion remap are fast forms of
//! straightforward computations kept as `*_reference` functions
//! ([`RowCorrelator::filter_row_reference`],
//! [`RowCorrelator::correlate_adjacent_reference`],
//! [`undistort::undistort_reference`]); `tests/doppler.rs` checks that they
//! agree (identical lags, velocities within 1e-6 m/s).
//! - [`vehicle`]: the paper's single-scan longitudinal speed of a vehicle
//!   box (annular sector, up to three peaks per pair, consensus, equation 3)
//!   ([`VehicleDopplerEstimator`]).
//!
//! Conventions (docs/design/doppler.md §2): `u = v · a(θ)` is the radar's own velocity
//! `v = (vx, vy)` (radar frame, x forward, y right, forward positive)
//! projected on the beam `a(θ) = (cos θ, sin θ)`, θ clockwise from forward.
//! Up-chirp rows (byte 10 ≠ 0) measure `r − β u`, down-chirp rows `r + β u`.
//! β is in seconds.

pub mod correlate;
pub mod ego;
pub mod undistort;
pub mod vehicle;

pub use correlate::{FilteredScan, PreprocessParams, RowCorrelator};
pub use ego::{EgoEstimate, EgoParams, EgoVelocityEstimator, PairMeasurement};
pub use undistort::{UndistortOptions, Undistorter, undistort};
pub use vehicle::{SectorMethod, VehicleDopplerEstimator, VehicleDopplerResult, VehicleParams};

/// β of srd for the Boreas-RT RAS6: 0.944 · f_t / (Δf · f_meas), s
/// (docs/design/doppler.md §1.1; f_t = 76.04 GHz, Δf = 893 MHz, 1600 azimuths/s).
pub const BETA_SRD_S: f64 = 0.944 * 76.04e9 / (893.0e6 * 1600.0);
/// β default of pyboreas when `misc_calibrations.yaml` gives none, s (docs/design/doppler.md §1.1).
pub const BETA_DEFAULT_S: f64 = 0.049;

/// Radial velocity (m/s) of one pair from its integer lag `lag_bins`
/// (row i+1 sits `lag_bins` farther than row i): `(lag/2) · res / (±β)`,
/// `+β` when row i is an up-chirp (docs/design/doppler.md §4.2 step 2).
pub fn pair_velocity_mps(lag_bins: f64, resolution_m: f64, beta_s: f64, row_i_up: bool) -> f64 {
    let b = if row_i_up { beta_s } else { -beta_s };
    0.5 * lag_bins * resolution_m / b
}
