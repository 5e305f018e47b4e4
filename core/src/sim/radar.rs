//! Navtech RAS6 (Boreas-RT) polar scan model.
//!
//! A scan has 400 azimuth rows, 625 µs apart (1600 azimuths/s, 4 Hz),
//! encoder `7 + 14·i` (5600 counts/rev, so row i looks at (i + 0.5)·0.9°),
//! 6848 range bins of 0.04381 m with range(k) = k·res + offset (offset
//! −0.31 m). Every row is rendered at its own time `t_i` from the ego and
//! traffic states at `t_i` (motion distortion comes for free).
//!
//! Doppler (docs/design/doppler.md §2): with `rdot` the range rate of a return (relative
//! radial velocity, negative when approaching; `u = −rdot`), the measured
//! range is
//!
//! - up-chirp rows (byte 10 = 255): `r_meas = r − β·u = r + β·rdot`,
//! - down-chirp rows (byte 10 = 0): `r_meas = r + β·u = r − β·rdot`,
//!
//! so a static target seen while driving forward appears nearer on up
//! rows. Chirps alternate row by row; the parity is random per scan.
//!
//! Power: intensity `I` per bin is speckle noise (complex Gaussian, low-pass
//! along range so it has the smooth lobes and deep nulls of the real frame)
//! over a range-dependent floor calibrated on the real RAS6 frame, plus
//! target returns (Gaussian range spread of ~0.17 m, the RAS6's physical
//! resolution, and an exponentially decaying tail inside vehicles), written
//! as `u8 = 20·log10(I)` (0.5 dB per count, the Navtech scale; the real
//! frame's noise quantiles match this scale).
//!
//! Weather ([`RadarModel::with_weather`]; figures and sources in
//! [`super::weather`]): fog and dust attenuate every return by the two-way
//! path loss `10^(−2γR/10)` (γ = 0.6 dB/km in fog, 0.3 dB/km in dust:
//! 0.12 and 0.06 dB at 100 m), and dust raises the noise floor by 0.5 dB.
//! Clear weather is the model as it was, bit for bit.

use nalgebra::{Vector2, Vector3};

use super::cast::{self, SectorIndex};
use super::frames::Rig;
use super::rng::{self, FastRng, stream};
use super::weather::{self, Weather};
use super::world::World;

pub const NUM_AZIMUTHS: usize = 400;
pub const NUM_BINS: usize = 6848;
pub const RESOLUTION_M: f64 = 0.04381;
pub const RANGE_OFFSET_M: f64 = -0.31;
pub const ROW_PERIOD_US: i64 = 625;
pub const ENCODER_FIRST: u16 = 7;
pub const ENCODER_STEP: u16 = 14;
pub const ENCODER_SIZE: f64 = 5600.0;
/// Row whose timestamp is the scan (file) timestamp.
pub const TIMESTAMP_ROW: usize = 199;
/// Default Doppler β (pyboreas default; written to misc_calibrations.yaml).
pub const DOPPLER_BETA_S: f64 = 0.049;
/// Maximum rendered range, m.
pub const MAX_RANGE_M: f64 = 300.0;
/// Beam sub-rays: azimuth offsets (rad) and two-way power weights, a
/// Gaussian beam of σ = 0.55° (−3 dB full width ≈ 1.3°): a point target
/// shows in about three neighbouring azimuths (0.9° apart), as on Navtech
/// scans, so adjacent up/down rows see the same scatterers.
const SUBRAYS: [(f64, f64); 5] = [
    (-0.020_94, 0.093),
    (-0.010_47, 0.552),
    (0.0, 1.0),
    (0.010_47, 0.552),
    (0.020_94, 0.093),
];
/// Intensity of a unit-reflectivity face at 1 m (dB scale: 20log10 → u8).
const K_RETURN: f64 = 4.0e8;
/// Range spread (Gaussian σ) of a point return, bins (~0.07 m, FWHM 0.17 m).
const PSF_SIGMA_BINS: f64 = 1.6;

/// Azimuth of row i, rad (clockwise from radar x toward y).
pub fn row_azimuth_rad(row: usize) -> f64 {
    (ENCODER_FIRST as f64 + ENCODER_STEP as f64 * row as f64) * std::f64::consts::TAU / ENCODER_SIZE
}

/// Encoder value of row i.
pub fn row_encoder(row: usize) -> u16 {
    ENCODER_FIRST + ENCODER_STEP * row as u16
}

/// Chirp byte of row i for scan parity p: row i is up (255) when
/// `(i + p)` is odd (parity 0 gives the real frame's row 0 = down).
pub fn chirp_byte(row: usize, parity: u8) -> u8 {
    if (row + parity as usize) % 2 == 1 {
        255
    } else {
        0
    }
}

/// Signed Doppler range shift direction: +1 on up-chirp rows, −1 on down.
pub fn chirp_sign(chirp_byte: u8) -> f64 {
    if chirp_byte != 0 { 1.0 } else { -1.0 }
}

/// Measured range of a return with true range `r_m` and range rate
/// `rdot_mps` on a row with `chirp_byte` (see the module docs).
pub fn doppler_range_m(r_m: f64, rdot_mps: f64, chirp_byte: u8, beta_s: f64) -> f64 {
    r_m + chirp_sign(chirp_byte) * beta_s * rdot_mps
}

/// Fractional bin of a measured range.
pub fn range_to_bin(r_m: f64) -> f64 {
    (r_m - RANGE_OFFSET_M) / RESOLUTION_M
}

/// One rendered scan, in the layout of `boreas::radar::RadarScan`.
#[derive(Debug, Clone, Default)]
pub struct RenderedScan {
    pub timestamps_us: Vec<i64>,
    pub encoders: Vec<u16>,
    pub chirp_bytes: Vec<u8>,
    /// rows × bins.
    pub power: Vec<u8>,
    /// Number of (unoccluded) sub-ray hits per vehicle index.
    pub vehicle_hits: Vec<(u32, u32)>,
}

impl RenderedScan {
    /// The scan (file) timestamp: row 199's.
    pub fn timestamp_us(&self) -> i64 {
        self.timestamps_us[TIMESTAMP_ROW]
    }
}

/// `u8 = clamp(floor(20·log10(x)), 0, 255)` by table lookup on the top 16
/// bits of the f32 (sign, exponent, 7 mantissa bits; cell centre value,
/// |error| < 0.024 in u8 units before flooring).
#[inline]
fn quantize_db20(x: f32) -> u8 {
    static TABLE: std::sync::OnceLock<Vec<u8>> = std::sync::OnceLock::new();
    let t = TABLE.get_or_init(|| {
        (0u32..1 << 16)
            .map(|hi| {
                let lo = f32::from_bits(hi << 16) as f64;
                let up = f32::from_bits((hi << 16) | 0xFFFF) as f64;
                let mid = 0.5 * (lo + up);
                if !(mid.is_finite() && mid > 0.0) {
                    0
                } else {
                    (20.0 * mid.log10()).clamp(0.0, 255.0) as u8
                }
            })
            .collect()
    });
    t[(x.to_bits() >> 16) as usize]
}

/// Median u8 noise level per 480-bin (21 m) segment of the real RAS6 frame
/// (`tests/data/real/ras6_polar_stationary.png`).
const REAL_SEGMENT_MEDIAN_U8: [f64; 14] = [
    52.0, 44.0, 40.0, 35.0, 30.0, 27.0, 25.0, 24.0, 23.0, 22.0, 21.0, 20.0, 20.0, 19.0,
];

/// The per-bin constants of the renderer.
#[derive(Debug, Clone)]
pub struct RadarModel {
    /// Mean noise intensity per bin.
    noise_mean: Vec<f32>,
    /// Deterministic near-range leakage intensity per bin.
    leak: Vec<f32>,
    /// Normalisation of the two-pole low-pass output power.
    lowpass_a: f32,
    lowpass_norm: f32,
    pub beta_s: f64,
    /// Two-way power loss of the air, 1/m: returns at range R are scaled
    /// by `exp(−loss·R)` (0 in clear weather).
    air_loss_per_m: f64,
}

impl Default for RadarModel {
    fn default() -> Self {
        Self::new(DOPPLER_BETA_S)
    }
}

impl RadarModel {
    /// Model with Doppler coefficient `beta_s`.
    pub fn new(beta_s: f64) -> Self {
        // Real scenes add clutter to the floor; the simulated world adds its
        // own, so the floor is the real median minus a little.
        let noise_mean = (0..NUM_BINS)
            .map(|k| {
                let seg = (k as f64 - 240.0) / 480.0;
                let i = seg.floor().clamp(0.0, 12.0) as usize;
                let f = (seg - i as f64).clamp(0.0, 1.0);
                let med = REAL_SEGMENT_MEDIAN_U8[i] * (1.0 - f) + REAL_SEGMENT_MEDIAN_U8[i + 1] * f;
                // Exponential intensity: median(20log10 I) = 20log10(mean) + 20log10(ln 2).
                let mean_db20 = med - 20.0 * std::f64::consts::LN_2.log10();
                10f64.powf(mean_db20 / 20.0) as f32
            })
            .collect();
        let leak = (0..NUM_BINS)
            .map(|k| {
                let u8v = if k < 20 {
                    80.0
                } else {
                    80.0 - 0.55 * (k as f64 - 20.0)
                };
                if u8v > 0.0 {
                    10f64.powf(u8v / 20.0) as f32
                } else {
                    0.0
                }
            })
            .collect();
        let a: f32 = 0.80;
        // Two cascaded one-pole filters: Σh² = (1−a)⁴(1+a²)/(1−a²)³.
        let gain = (1.0 - a).powi(4) * (1.0 + a * a) / (1.0 - a * a).powi(3);
        RadarModel {
            noise_mean,
            leak,
            lowpass_a: a,
            lowpass_norm: 1.0 / (2.0 * gain),
            beta_s,
            air_loss_per_m: 0.0,
        }
    }

    /// This model in `weather`: the two-way attenuation of fog or dust and
    /// dust's raised noise floor (module docs); clear weather returns the
    /// model unchanged.
    pub fn with_weather(mut self, weather: Weather) -> Self {
        // γ dB/km one way → power factor exp(−loss·R) over the two ways.
        let gamma_db_per_m = weather::radar_attenuation_db_per_km(weather) * 1e-3;
        self.air_loss_per_m = 2.0 * gamma_db_per_m * std::f64::consts::LN_10 / 10.0;
        let floor_db = weather::radar_floor_rise_db(weather);
        if floor_db > 0.0 {
            let k = 10f64.powf(floor_db / 10.0) as f32;
            self.noise_mean.iter_mut().for_each(|m| *m *= k);
        }
        self
    }
}

/// A return along one sub-ray before occlusion.
#[derive(Debug, Clone, Copy)]
struct Return {
    range_m: f64,
    rdot_mps: f64,
    intensity: f64,
    tail_m: f64,
    opaque: bool,
    vehicle: Option<u32>,
}

/// Renders scan `scan_index` whose row 0 is at `t0_us`; `start_us` is the
/// world's time origin.
#[allow(clippy::too_many_arguments)]
pub fn render_scan(
    model: &RadarModel,
    world: &World,
    rig: &Rig,
    seed: u64,
    scan_index: u64,
    t0_us: i64,
    start_us: i64,
    out: &mut RenderedScan,
) {
    let parity = (rng::key(seed, stream::CHIRP, scan_index) & 1) as u8;
    out.timestamps_us.clear();
    out.encoders.clear();
    out.chirp_bytes.clear();
    out.power.clear();
    out.power.resize(NUM_AZIMUTHS * NUM_BINS, 0);
    let to_s = |t_us: i64| (t_us - start_us) as f64 * 1e-6;
    let t_mid = to_s(t0_us + ROW_PERIOD_US * 200);
    let mid_pose = rig.t_enu_sensor(&world.ego, t_mid, &rig.t_applanix_radar);
    let origin_mid = mid_pose.translation.vector.xy();
    let ego_speed = world.ego.state(t_mid).v_xy_mps.norm();
    // Culling: statics and vehicles within range, indexed by bearing.
    let mut statics = SectorIndex::new(720);
    for (i, o) in world.obstacles.iter().enumerate() {
        if (o.center_xy_m - origin_mid).norm() - o.length_m > MAX_RANGE_M + 10.0 {
            continue;
        }
        let c = cast::corners(o.center_xy_m, o.yaw_rad, o.length_m, o.width_m);
        statics.insert(i as u32, origin_mid, &c, ego_speed * 0.13 + 0.5);
    }
    let mut movers = SectorIndex::new(720);
    for (i, v) in world.vehicles.iter().enumerate() {
        let st = v.state(t_mid);
        if (st.xy_m - origin_mid).norm() - v.length_m > MAX_RANGE_M + 20.0 {
            continue;
        }
        let c = cast::corners(st.xy_m, st.yaw_rad, v.length_m, v.width_m);
        movers.insert(
            i as u32,
            origin_mid,
            &c,
            (ego_speed + st.v_xy_mps.norm()) * 0.13 + 1.0,
        );
    }
    let mut tgt = vec![0f32; NUM_BINS];
    let mut hits: Vec<(u32, u32)> = Vec::new();
    let mut returns: Vec<Return> = Vec::with_capacity(64);
    let mut vstate_cache: Vec<(u32, super::traj::PlanarState)> = Vec::new();
    for row in 0..NUM_AZIMUTHS {
        let t_us = t0_us + ROW_PERIOD_US * row as i64;
        let chirp = chirp_byte(row, parity);
        out.timestamps_us.push(t_us);
        out.encoders.push(row_encoder(row));
        out.chirp_bytes.push(chirp);
        let t = to_s(t_us);
        let radar = rig.sensor_state(&world.ego, t, &rig.t_applanix_radar);
        let o3 = radar.t_enu_sensor.translation.vector;
        let o = o3.xy();
        let v_radar = radar.v_enu_mps.xy();
        let az = row_azimuth_rad(row);
        let sign = chirp_sign(chirp);
        let mut fading = FastRng::new(seed, stream::RADAR_FADING, scan_index * 1000 + row as u64);
        tgt.iter_mut().for_each(|x| *x = 0.0);
        vstate_cache.clear();
        for &(daz, weight) in &SUBRAYS {
            let a = az + daz;
            let dir3 = radar.t_enu_sensor.rotation * Vector3::new(a.cos(), a.sin(), 0.0);
            let d = Vector2::new(dir3.x, dir3.y).normalize();
            let bearing = d.y.atan2(d.x);
            returns.clear();
            for &i in statics.query(bearing) {
                let ob = &world.obstacles[i as usize];
                if let Some(h) = cast::ray_box_2d(
                    o,
                    d,
                    ob.center_xy_m,
                    ob.yaw_rad,
                    ob.length_m / 2.0,
                    ob.width_m / 2.0,
                ) {
                    if h.t_in_m > MAX_RANGE_M {
                        continue;
                    }
                    let pole = ob.kind == super::world::ObstacleKind::Pole;
                    let cos_f = if pole {
                        1.0
                    } else {
                        0.15 + 0.85 * h.cos_incidence
                    };
                    returns.push(Return {
                        range_m: h.t_in_m,
                        rdot_mps: -v_radar.dot(&d),
                        intensity: K_RETURN * ob.radar_reflectivity() * cos_f,
                        tail_m: if ob.radar_opaque() { 0.4 } else { 0.15 },
                        opaque: ob.radar_opaque(),
                        vehicle: None,
                    });
                }
            }
            for &i in movers.query(bearing) {
                let st = match vstate_cache.iter().find(|(j, _)| *j == i) {
                    Some((_, s)) => *s,
                    None => {
                        let s = world.vehicles[i as usize].state(t);
                        vstate_cache.push((i, s));
                        s
                    }
                };
                let v = &world.vehicles[i as usize];
                if let Some(h) =
                    cast::ray_box_2d(o, d, st.xy_m, st.yaw_rad, v.length_m / 2.0, v.width_m / 2.0)
                {
                    if h.t_in_m > MAX_RANGE_M {
                        continue;
                    }
                    let p = o + d * h.t_in_m;
                    let r = p - st.xy_m;
                    let v_point = st.v_xy_mps + st.yaw_rate_radps * Vector2::new(-r.y, r.x);
                    returns.push(Return {
                        range_m: h.t_in_m,
                        rdot_mps: (v_point - v_radar).dot(&d),
                        intensity: K_RETURN * v.radar_gain * (0.3 + 0.7 * h.cos_incidence),
                        tail_m: (h.t_out_m - h.t_in_m).min(3.0),
                        opaque: true,
                        vehicle: Some(i),
                    });
                }
            }
            returns.sort_by(|a, b| a.range_m.total_cmp(&b.range_m));
            let mut trans = 1.0;
            for ret in &returns {
                if trans < 1e-3 {
                    break;
                }
                let r = ret.range_m.max(2.0);
                // Speckle fading: chi-square with 4 degrees of freedom / 4.
                let (n1, n2) = fading.normal_pair_f32();
                let (n3, n4) = fading.normal_pair_f32();
                let fade = ((n1 * n1 + n2 * n2 + n3 * n3 + n4 * n4) * 0.25) as f64;
                let mut amp = ret.intensity * weight * trans * fade / (r * r);
                if model.air_loss_per_m > 0.0 {
                    amp *= (-model.air_loss_per_m * ret.range_m).exp();
                }
                let r_meas = ret.range_m + sign * model.beta_s * ret.rdot_mps;
                splat(&mut tgt, range_to_bin(r_meas), amp, ret.tail_m);
                if let Some(vi) = ret.vehicle
                    && trans > 0.5
                {
                    match hits.iter_mut().find(|(j, _)| *j == vi) {
                        Some(h) => h.1 += 1,
                        None => hits.push((vi, 1)),
                    }
                }
                trans *= if ret.opaque { 0.03 } else { 0.7 };
            }
        }
        // Noise + quantisation.
        let mut noise = FastRng::new(seed, stream::RADAR_ROW, scan_index * 1000 + row as u64);
        let a = model.lowpass_a;
        let b = 1.0 - a;
        let (mut z1r, mut z1i, mut z2r, mut z2i) = (0f32, 0f32, 0f32, 0f32);
        // Warm the filter up so bin 0 is already stationary.
        for _ in 0..12 {
            let w = noise.normal_quad_f32();
            for (wr, wi) in [(w[0], w[1]), (w[2], w[3])] {
                z1r = a * z1r + b * wr;
                z1i = a * z1i + b * wi;
                z2r = a * z2r + b * z1r;
                z2i = a * z2i + b * z1i;
            }
        }
        let out_row = &mut out.power[row * NUM_BINS..(row + 1) * NUM_BINS];
        // Two bins per draw of four normals (NUM_BINS is even).
        for k in (0..NUM_BINS).step_by(2) {
            let w = noise.normal_quad_f32();
            for (j, (wr, wi)) in [(w[0], w[1]), (w[2], w[3])].into_iter().enumerate() {
                z1r = a * z1r + b * wr;
                z1i = a * z1i + b * wi;
                z2r = a * z2r + b * z1r;
                z2i = a * z2i + b * z1i;
                let speckle = (z2r * z2r + z2i * z2i) * model.lowpass_norm;
                let kk = k + j;
                let i_total = model.noise_mean[kk] * speckle + model.leak[kk] + tgt[kk] + 1e-3;
                out_row[kk] = quantize_db20(i_total);
            }
        }
    }
    hits.sort_unstable();
    out.vehicle_hits = hits;
}

/// Adds a return at fractional bin `k0` with peak intensity `amp`: a
/// Gaussian range spread plus an exponential tail over `tail_m` behind it.
fn splat(tgt: &mut [f32], k0: f64, amp: f64, tail_m: f64) {
    let n = tgt.len() as i64;
    let kc = k0.round() as i64;
    for k in (kc - 5)..=(kc + 5) {
        if k < 0 || k >= n {
            continue;
        }
        let x = (k as f64 - k0) / PSF_SIGMA_BINS;
        tgt[k as usize] += (amp * (-0.5 * x * x).exp()) as f32;
    }
    let tail_bins = (tail_m / RESOLUTION_M) as i64;
    if tail_bins > 2 {
        let decay = (-RESOLUTION_M / 0.8f64).exp();
        let mut level = amp * 0.2;
        for k in (kc + 2)..(kc + tail_bins) {
            if k >= n {
                break;
            }
            if k >= 0 {
                tgt[k as usize] += level as f32;
            }
            level *= decay;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quantisation_table_matches_floor_of_db20() {
        let mut off = 0;
        for i in 0..20_000 {
            let x = 10f32.powf(i as f32 * 0.0007 - 1.0);
            let exact = (20.0 * (x as f64).log10()).clamp(0.0, 255.0) as u8;
            let q = quantize_db20(x);
            assert!((q as i32 - exact as i32).abs() <= 1);
            off += usize::from(q != exact);
        }
        assert!(off < 400, "{off} of 20000 differ by one count");
    }

    #[test]
    fn doppler_sign_follows_doppler_md() {
        // Static target ahead while driving forward at 10 m/s: u = +10, rdot = −10.
        let r_up = doppler_range_m(50.0, -10.0, 255, 0.049);
        let r_down = doppler_range_m(50.0, -10.0, 0, 0.049);
        // Up-chirp: r_meas = r − βu; down-chirp: r_meas = r + βu.
        assert!((r_up - (50.0 - 0.49)).abs() < 1e-12);
        assert!((r_down - (50.0 + 0.49)).abs() < 1e-12);
        assert_eq!(chirp_byte(0, 0), 0);
        assert_eq!(chirp_byte(1, 0), 255);
        assert_eq!(chirp_byte(0, 1), 255);
        assert_eq!(row_encoder(399), 5593);
    }
}
