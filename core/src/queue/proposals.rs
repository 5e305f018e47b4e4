//! Radar-only vehicle proposals: returns in a spinning-radar scan that
//! behave like a vehicle and are covered by no box of the version under
//! review (the paper's stated limitation: vehicles the lidar missed).
//!
//! # Method
//!
//! Per scan, streamed ([`ProposalFinder::push`]; a scan's candidates come
//! out once `neighbour_reach` later scans have been seen):
//!
//! 1. **CFAR peaks** per azimuth row: a bin is a return when its power
//!    (u8, 0.5 dB per count, the Navtech scale) exceeds the mean of the
//!    training cells on both sides (cell-averaging CFAR in the dB domain,
//!    guard cells excluded) by `cfar_threshold_db` and it is the maximum
//!    within `peak_separation_m`; at most `max_peaks_per_row` per row, the
//!    strongest.
//! 2. **Ego-Doppler correction and world placement**: the range of each
//!    return is corrected for the Doppler shift a *static* target would
//!    have (`r = r_meas ∓ β·ṙ_static` on up/down-chirp rows, `ṙ_static =
//!    −v_radar·d`, the radar's velocity over ground from its pose at the
//!    scan time; docs/design/doppler.md §2), then placed in the world (ENU) through the
//!    radar pose at the row's own timestamp (the motion distortion of a
//!    spinning radar is removed point by point).
//! 3. **Static background**: a return is static when the world cells
//!    around it (radius `static_tolerance_m`, widened with the beam's
//!    cross-range footprint) hold returns in more than `static_min_share`
//!    of the earlier neighbouring scans `k − j`, or of the later ones `k +
//!    j`, `neighbour_gap <= j <= neighbour_reach`. Either side suffices: a
//!    static point entering or leaving the field of view (range limit,
//!    occlusion) is seen on one side of `k` only; judging both sides
//!    together made such points "moving" (precision 0.39 → 0.65 on the
//!    tuning drives). Scans right next to `k` are skipped on purpose: a
//!    vehicle moving along its own length overlaps itself for `l / v`
//!    seconds (a 4.5 m car at 5 m/s: 0.9 s); at `j >= 2` (0.5 s) and a
//!    majority of 4 scans spanning up to 1.25 s, only vehicles slower than
//!    about 4 m/s count as static. What stays is moving (or new).
//! 4. **Vehicle-sized clusters** of the moving returns: single linkage at
//!    `link_m` (widened to the azimuth spacing at range so the rows of one
//!    far vehicle join); returns of opposite chirps also link across up to
//!    `2·β·max_radial_speed_mps` more range, since a moving vehicle's up-
//!    and down-chirp returns are pushed apart along the beam by its own
//!    Doppler shift (1.5 m each way at 30 m/s; linking them naively split
//!    one vehicle into two clusters 3 m apart). At least `min_points`
//!    returns on at least two rows, principal extent at most
//!    `max_extent_m`.
//! 5. **Doppler cue**: after the static correction a static return lines
//!    up between up- and down-chirp rows, a moving one is offset by
//!    `2·β·v_r` (`v_r` its radial velocity over ground): the mean range of
//!    the cluster's up-row returns minus that of its down-row returns,
//!    divided by `2β`, is the cluster's radial speed over ground
//!    ([`Candidate::v_radial_mps`], when both chirps have returns); each
//!    return is then moved back along its beam by `±β·v_r`, so the centre
//!    is the vehicle's and not its Doppler image's.
//! 6. **Not covered**: a cluster whose centroid (or proposed centre) lies
//!    inside a box of the scan (placed in the world at the box's own t*),
//!    grown by `cover_margin_m`, is labelled already and dropped.
//! 7. **Persistence** ([`persist`]): candidates of nearby scans that lie on
//!    a constant-velocity path (consistent triples) are joined into
//!    proposal tracks; a track is kept when it is seen in at least
//!    `min_hits` scans, moves at `min_track_speed_mps` or more, and at least
//!    `doppler_min_agreement` of its Doppler cues agree with its velocity
//!    along the beam. The path's direction gives the box heading.
//!
//! Each proposal's box is in the radar frame of its scan at its own time
//! `t_us` (the azimuth-crossing time of its centre,
//! [`crate::annotate::drawn_box_time_us`]), with a car's size unless the
//! returns are longer (trucks), `source: "proposal"`, and the track's
//! velocity (over ground, radar axes).
//!
//! # Deviations and limits
//!
//! - The box centre is the returns' centroid pushed away from the radar by
//!   `centre_shift_m`: a radar sees a vehicle's near faces, so its returns
//!   sit on the near side of the centre.
//! - Vehicles slower than ~4 m/s are static to step 3 (parked cars always
//!   are): they are found only where no static return was there before,
//!   which a parked car never satisfies. The evaluation reports them
//!   separately.
//! - A vehicle hidden behind another returns nothing and cannot be
//!   proposed.

use std::collections::{HashMap, HashSet, VecDeque};
use std::sync::Arc;

use nalgebra::{Isometry3, Point3, Vector3};

use crate::annotate::{POSE_EXTRAPOLATION_US, drawn_box_time_us};
use crate::boreas::poses::PoseTrack;
use crate::boreas::radar::{Chirp, RadarScan};
use crate::geometry::frames::wrap_angle;
use crate::labels::LabelBox;
use crate::transfer::{ScanTiming, sensor_pose_at};
use crate::{Error, Result};

/// Parameters of the proposal finder (module docs for the method).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ProposalParams {
    /// Doppler β, s (misc_calibrations.yaml; 0.049 s by default).
    pub beta_s: f64,
    /// Nearest range searched, m: inside it the ego vehicle's own body and
    /// the antenna's near-field leakage dominate.
    pub min_range_m: f64,
    /// Farthest range searched, m: the queue's evaluation radius (60 m)
    /// plus margin for a box centre beyond its returns.
    pub max_range_m: f64,
    /// CFAR guard half-width, m: a vehicle's return spreads over ~0.2 m
    /// (the RAS6's resolution) plus a decaying tail inside the body; the
    /// guard keeps it out of its own noise estimate.
    pub cfar_guard_m: f64,
    /// CFAR training half-width, m: long enough for a stable speckle mean
    /// (~70 bins at 0.0438 m), short enough to follow the range-dependent
    /// noise floor.
    pub cfar_train_m: f64,
    /// Detection threshold above the training mean, dB: speckle in the dB
    /// domain has a spread of ~5.6 dB, so 15 dB gives essentially no noise
    /// detections while a car at 60 m is 25-40 dB above the floor.
    pub cfar_threshold_db: f64,
    /// One peak per this many metres of range: the return of one face.
    pub peak_separation_m: f64,
    /// At most this many peaks per row (the strongest): bounds the work on
    /// rows through dense clutter.
    pub max_peaks_per_row: usize,
    /// Nearest neighbouring scan used for the static background (module
    /// docs, step 3).
    pub neighbour_gap: usize,
    /// Farthest neighbouring scan used for the static background.
    pub neighbour_reach: usize,
    /// A return is static when more than this share of the available
    /// neighbouring scans has a return near it.
    pub static_min_share: f64,
    /// Fewest neighbouring scans needed to judge a scan at all (the drive's
    /// ends have neighbours on one side only).
    pub min_neighbours: usize,
    /// World grid cell of the background, m.
    pub cell_m: f64,
    /// Smallest distance at which a neighbour's return counts as the same
    /// static point, m: range peak jitter (~0.1 m), pose error, and half a
    /// row's cross-range spacing at mid range. Widened at range to 0.8 of
    /// the row spacing.
    pub static_tolerance_m: f64,
    /// Single-linkage distance of a vehicle's returns, m (widened to 1.2
    /// row spacings at range).
    pub link_m: f64,
    /// Largest radial speed over ground of a vehicle, m/s: returns of one
    /// moving vehicle on up- and down-chirp rows sit up to `2·β·v` apart
    /// along the beam (3.9 m at 40 m/s), so opposite-chirp returns link
    /// over that much more range (not cross-range).
    pub max_radial_speed_mps: f64,
    /// Fewest returns of a vehicle cluster.
    pub min_points: usize,
    /// Slowest proposal track kept, m/s (median over its scans): step 3
    /// only lets through what moves faster than ~4 m/s, so a slower track
    /// is static clutter that leaked through the background.
    pub min_track_speed_mps: f64,
    /// Longest cluster, m: a 16.5 m articulated truck plus margin; longer
    /// moving structures are not vehicles.
    pub max_extent_m: f64,
    /// A cluster inside a version box grown by this much is covered, m.
    pub cover_margin_m: f64,
    /// Radial push from the returns' centroid to the box centre, m.
    pub centre_shift_m: f64,
    /// Box size when the returns are shorter, m (a Boreas car).
    pub default_length_m: f64,
    pub default_width_m: f64,
    /// Fewest scans a proposal track must be seen in.
    pub min_hits: usize,
    /// Scans spanned by a consistent triple (step 7): 3 allows one missed
    /// scan between hits.
    pub persist_reach: usize,
    /// Largest distance of a triple's middle candidate from the constant-
    /// velocity path through the outer two, m: centroids of the visible
    /// faces move about the box centre as the aspect changes (~1 m).
    pub persist_tolerance_m: f64,
    /// Fastest plausible vehicle over ground, m/s (160 km/h).
    pub max_speed_mps: f64,
    /// A candidate's chirp-offset radial speed agrees with its track when
    /// within this many m/s of the track velocity along the beam (the cue's
    /// spread on the tuning drives: a few m/s, tails to ~10)...
    pub doppler_tolerance_mps: f64,
    /// ... or within this share of the predicted radial speed ...
    pub doppler_tolerance_share: f64,
    /// ... or within this many standard errors of the cue (a far vehicle
    /// with a few returns has a loose cue).
    pub doppler_sigmas: f64,
    /// Fewest agreeing candidates (share of those with a cue) a proposal
    /// track needs: clutter that leaked through the background has a
    /// chirp offset unrelated to its apparent motion.
    pub doppler_min_agreement: f64,
}

impl Default for ProposalParams {
    fn default() -> Self {
        ProposalParams {
            beta_s: 0.049,
            min_range_m: 4.0,
            max_range_m: 80.0,
            cfar_guard_m: 0.5,
            cfar_train_m: 3.0,
            cfar_threshold_db: 15.0,
            peak_separation_m: 0.3,
            max_peaks_per_row: 48,
            neighbour_gap: 2,
            neighbour_reach: 5,
            static_min_share: 0.5,
            min_neighbours: 3,
            cell_m: 0.5,
            static_tolerance_m: 0.75,
            link_m: 1.6,
            max_radial_speed_mps: 40.0,
            min_points: 4,
            min_track_speed_mps: 3.0,
            max_extent_m: 18.0,
            cover_margin_m: 1.0,
            centre_shift_m: 0.8,
            default_length_m: 4.6,
            default_width_m: 1.9,
            min_hits: 3,
            persist_reach: 3,
            persist_tolerance_m: 2.0,
            max_speed_mps: 45.0,
            doppler_tolerance_mps: 6.0,
            doppler_tolerance_share: 0.35,
            doppler_sigmas: 1.5,
            doppler_min_agreement: 0.5,
        }
    }
}

impl ProposalParams {
    /// Refuses out-of-range values, naming the field.
    pub fn check(&self) -> Result<()> {
        let pos = [
            ("beta_s", self.beta_s),
            ("max_range_m", self.max_range_m),
            ("cfar_train_m", self.cfar_train_m),
            ("cell_m", self.cell_m),
            ("static_tolerance_m", self.static_tolerance_m),
            ("link_m", self.link_m),
            ("max_radial_speed_mps", self.max_radial_speed_mps),
            ("max_extent_m", self.max_extent_m),
            ("default_length_m", self.default_length_m),
            ("default_width_m", self.default_width_m),
        ];
        for (name, v) in pos {
            if !(v.is_finite() && v > 0.0) {
                return Err(Error::invalid(name, format!("must be > 0, got {v}")));
            }
        }
        for (name, v) in [
            ("min_range_m", self.min_range_m),
            ("cfar_guard_m", self.cfar_guard_m),
            ("cfar_threshold_db", self.cfar_threshold_db),
            ("peak_separation_m", self.peak_separation_m),
            ("cover_margin_m", self.cover_margin_m),
            ("centre_shift_m", self.centre_shift_m),
            ("min_track_speed_mps", self.min_track_speed_mps),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(Error::invalid(name, format!("must be >= 0, got {v}")));
            }
        }
        if self.min_range_m >= self.max_range_m {
            return Err(Error::invalid(
                "min_range_m",
                format!(
                    "must be below max_range_m ({} >= {})",
                    self.min_range_m, self.max_range_m
                ),
            ));
        }
        if !(0.0..1.0).contains(&self.static_min_share) {
            return Err(Error::invalid(
                "static_min_share",
                format!("must be in [0, 1), got {}", self.static_min_share),
            ));
        }
        if self.neighbour_gap == 0 || self.neighbour_gap > self.neighbour_reach {
            return Err(Error::invalid(
                "neighbour_gap",
                format!(
                    "need 1 <= neighbour_gap <= neighbour_reach, got {} and {}",
                    self.neighbour_gap, self.neighbour_reach
                ),
            ));
        }
        for (name, v, least) in [
            ("persist_reach", self.persist_reach, 2),
            ("min_points", self.min_points, 2),
            ("max_peaks_per_row", self.max_peaks_per_row, 1),
            ("min_hits", self.min_hits, 1),
        ] {
            if v < least {
                return Err(Error::invalid(name, format!("must be >= {least}, got {v}")));
            }
        }
        for (name, v) in [
            ("persist_tolerance_m", self.persist_tolerance_m),
            ("max_speed_mps", self.max_speed_mps),
            ("doppler_tolerance_mps", self.doppler_tolerance_mps),
            ("doppler_sigmas", self.doppler_sigmas),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(Error::invalid(name, format!("must be > 0, got {v}")));
            }
        }
        for (name, v) in [
            ("doppler_tolerance_share", self.doppler_tolerance_share),
            ("doppler_min_agreement", self.doppler_min_agreement),
        ] {
            if !(0.0..=1.0).contains(&v) {
                return Err(Error::invalid(name, format!("must be in [0, 1], got {v}")));
            }
        }
        Ok(())
    }
}

/// One CFAR return placed in the world.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RadarReturn {
    pub row: u16,
    /// Doppler-corrected (static assumption) range, m.
    pub range_m: f64,
    /// ENU position, m.
    pub x_enu_m: f64,
    pub y_enu_m: f64,
    pub up_chirp: bool,
    /// Power above the CFAR mean, dB.
    pub excess_db: f32,
}

/// A moving, uncovered, vehicle-sized cluster of one scan.
#[derive(Debug, Clone, PartialEq)]
pub struct Candidate {
    pub scan_timestamp_us: i64,
    /// The centre's azimuth-crossing time, µs.
    pub t_us: i64,
    /// Proposed centre, ENU, m.
    pub x_enu_m: f64,
    pub y_enu_m: f64,
    /// Length-axis angle in ENU (from the returns' principal axis; the
    /// radial direction when the returns are too short to tell).
    pub yaw_enu_rad: f64,
    /// Whether `yaw_enu_rad` came from the returns' shape.
    pub yaw_from_shape: bool,
    pub length_m: f64,
    pub width_m: f64,
    pub points: usize,
    pub rows: usize,
    /// Radial speed over ground from the up/down-chirp offset, m/s
    /// (positive: receding); `None` without returns of both chirps.
    pub v_radial_mps: Option<f64>,
    /// Standard error of `v_radial_mps`, m/s (from the range spread of each
    /// chirp's returns).
    pub v_radial_std_mps: Option<f64>,
    pub mean_excess_db: f64,
}

/// A persistent radar-only vehicle: the box (radar frame of its scan, at
/// its own `t_us`) and a score in [0, 1].
#[derive(Debug, Clone, PartialEq)]
pub struct Proposal {
    pub scan_timestamp_us: i64,
    pub label: LabelBox,
    pub score: f64,
    /// Scans the proposal's track was seen in.
    pub hits: usize,
    pub points: usize,
    pub v_radial_mps: Option<f64>,
}

/// What the finder needs of one scan.
#[derive(Debug, Clone, Copy)]
pub struct ScanInput<'a> {
    pub scan: &'a RadarScan,
    /// Boxes of the version under review in this scan (radar frame, each at
    /// its own `t_us`, or the scan time when absent).
    pub boxes: &'a [LabelBox],
}

#[allow(non_snake_case)]
#[derive(Debug)]
struct ScanState {
    timestamp_us: i64,
    returns: Vec<RadarReturn>,
    cells: HashSet<(i32, i32)>,
    boxes: Vec<WorldRect>,
    /// Radar position (ENU) at the scan time.
    origin: [f64; 2],
    row_spacing_rad: f64,
    T_enu_radar: Isometry3<f64>,
    timestamps_us: Vec<i64>,
    azimuths_rad: Vec<f64>,
}

#[derive(Debug, Clone, Copy)]
struct WorldRect {
    x: f64,
    y: f64,
    cos: f64,
    sin: f64,
    half_l: f64,
    half_w: f64,
}

impl WorldRect {
    fn contains(&self, x: f64, y: f64, margin: f64) -> bool {
        let (dx, dy) = (x - self.x, y - self.y);
        let u = dx * self.cos + dy * self.sin;
        let v = -dx * self.sin + dy * self.cos;
        u.abs() <= self.half_l + margin && v.abs() <= self.half_w + margin
    }
}

/// The streaming proposal finder (module docs).
#[derive(Debug)]
pub struct ProposalFinder {
    params: ProposalParams,
    poses: Arc<PoseTrack>,
    window: VecDeque<ScanState>,
    /// Index (in push order) of `window[0]`.
    first_index: usize,
    /// Next scan index whose candidates are due.
    next_due: usize,
    pushed: usize,
    prefix: Vec<u32>,
}

#[allow(non_snake_case)]
impl ProposalFinder {
    /// A finder over scans whose radar poses are `poses`.
    pub fn new(params: ProposalParams, poses: Arc<PoseTrack>) -> Result<Self> {
        params.check()?;
        Ok(ProposalFinder {
            params,
            poses,
            window: VecDeque::new(),
            first_index: 0,
            next_due: 0,
            pushed: 0,
            prefix: Vec::new(),
        })
    }

    /// Adds the next scan (in time order); answers the candidates of every
    /// scan whose neighbourhood is now complete.
    pub fn push(&mut self, input: ScanInput<'_>) -> Result<Vec<Candidate>> {
        if let Some(last) = self.window.back()
            && input.scan.timestamp_us() <= last.timestamp_us
        {
            return Err(Error::invalid(
                "timestamp_us",
                format!(
                    "scan {} does not follow scan {}",
                    input.scan.timestamp_us(),
                    last.timestamp_us
                ),
            ));
        }
        let state = self.prepare(input)?;
        self.window.push_back(state);
        self.pushed += 1;
        let mut out = Vec::new();
        while self.next_due + self.params.neighbour_reach < self.pushed {
            out.extend(self.candidates_of(self.next_due));
            self.next_due += 1;
        }
        self.trim();
        Ok(out)
    }

    /// Candidates of the scans still waiting for later neighbours.
    pub fn finish(mut self) -> Vec<Candidate> {
        let mut out = Vec::new();
        while self.next_due < self.pushed {
            out.extend(self.candidates_of(self.next_due));
            self.next_due += 1;
        }
        out
    }

    fn trim(&mut self) {
        // Keep every scan a due scan may still need as a neighbour.
        let keep_from = self.next_due.saturating_sub(self.params.neighbour_reach);
        while self.first_index < keep_from {
            self.window.pop_front();
            self.first_index += 1;
        }
    }

    #[allow(clippy::needless_range_loop)] // rows index several per-row arrays
    fn prepare(&mut self, input: ScanInput<'_>) -> Result<ScanState> {
        let scan = input.scan;
        let p = self.params;
        let n_rows = scan.num_azimuths();
        if n_rows < 2 || scan.num_bins == 0 {
            return Err(Error::invalid(
                "scan",
                format!("scan {} has no rows or bins", scan.timestamp_us()),
            ));
        }
        let ts = scan.timestamp_us();
        let T_scan = sensor_pose_at(&self.poses, ts, POSE_EXTRAPOLATION_US)?;
        let T_enu_radar = T_scan.T_enu_sensor;
        // Radar velocity over ground in radar axes (step 2).
        let v_radar = T_enu_radar.rotation.inverse() * T_scan.v_enu_mps;
        let azimuths: Vec<f64> = (0..n_rows).map(|i| scan.azimuth_rad(i)).collect();
        let row_spacing = (azimuths[n_rows - 1] - azimuths[0]) / (n_rows - 1) as f64;

        let res = scan.resolution_m;
        let k_lo = scan.fractional_bin(p.min_range_m).ceil().max(0.0) as usize;
        let k_hi = (scan.fractional_bin(p.max_range_m).floor() as usize).min(scan.num_bins - 1);
        let guard = (p.cfar_guard_m / res).round() as usize;
        let train = ((p.cfar_train_m / res).round() as usize).max(1);
        let sep = ((p.peak_separation_m / res).round() as usize).max(1);
        let thr = (p.cfar_threshold_db * 2.0) as f32; // 0.5 dB per count
        let mut returns = Vec::new();
        let mut peaks: Vec<(usize, f32)> = Vec::new();
        let mut cells = HashSet::new();
        for row in 0..n_rows {
            let power = scan.row_power(row);
            // Prefix sums only as far as the last training cell of the
            // searched range (80 m is a quarter of a RAS6 row).
            let end = (k_hi + guard + train + 1).min(scan.num_bins);
            self.prefix.clear();
            self.prefix.push(0);
            let mut acc = 0u32;
            for &v in &power[..end] {
                acc += u32::from(v);
                self.prefix.push(acc);
            }
            let sum = |a: usize, b: usize| (self.prefix[b] - self.prefix[a]) as f32; // [a, b)
            peaks.clear();
            if k_lo <= k_hi {
                let mut k = k_lo;
                while k <= k_hi {
                    let v = f32::from(power[k]);
                    let (l1, l0) = (k.saturating_sub(guard), k.saturating_sub(guard + train));
                    let (r0, r1) = (
                        (k + guard + 1).min(scan.num_bins),
                        (k + guard + 1 + train).min(scan.num_bins),
                    );
                    let n = (l1 - l0) + (r1 - r0);
                    if n == 0 {
                        k += 1;
                        continue;
                    }
                    let mean = (sum(l0, l1) + sum(r0, r1)) / n as f32;
                    let excess = v - mean;
                    if excess >= thr {
                        let a = k.saturating_sub(sep);
                        let b = (k + sep + 1).min(scan.num_bins);
                        let is_max = power[a..k].iter().all(|&u| u < power[k])
                            && power[k + 1..b].iter().all(|&u| u <= power[k]);
                        if is_max {
                            peaks.push((k, excess));
                            k += sep;
                            continue;
                        }
                    }
                    k += 1;
                }
            }
            if peaks.is_empty() {
                continue;
            }
            if peaks.len() > p.max_peaks_per_row {
                peaks.sort_by(|a, b| b.1.total_cmp(&a.1));
                peaks.truncate(p.max_peaks_per_row);
            }
            let az = azimuths[row];
            let (s, c) = az.sin_cos();
            let up = scan.chirp(row) == Chirp::Up;
            // ṙ of a static point along this beam.
            let rdot_static = -(v_radar.x * c + v_radar.y * s);
            let shift = p.beta_s * rdot_static;
            let T_row =
                sensor_pose_at(&self.poses, scan.timestamps_us[row], POSE_EXTRAPOLATION_US)?
                    .T_enu_sensor;
            for &(k, excess) in &peaks {
                let r_meas = scan.range_m(k);
                let r = if up { r_meas - shift } else { r_meas + shift };
                let q = T_row * Point3::new(r * c, r * s, 0.0);
                let ret = RadarReturn {
                    row: row as u16,
                    range_m: r,
                    x_enu_m: q.x,
                    y_enu_m: q.y,
                    up_chirp: up,
                    excess_db: excess * 0.5,
                };
                cells.insert(self.cell_of(q.x, q.y));
                returns.push(ret);
            }
        }
        let boxes = input
            .boxes
            .iter()
            .map(|b| -> Result<WorldRect> {
                let T = match b.t_us {
                    Some(t) if t != ts => {
                        sensor_pose_at(&self.poses, t, POSE_EXTRAPOLATION_US)?.T_enu_sensor
                    }
                    _ => T_enu_radar,
                };
                let c = T * Point3::new(b.x, b.y, 0.0);
                let axis = T.rotation * Vector3::new(b.yaw.cos(), b.yaw.sin(), 0.0);
                let yaw = axis.y.atan2(axis.x);
                Ok(WorldRect {
                    x: c.x,
                    y: c.y,
                    cos: yaw.cos(),
                    sin: yaw.sin(),
                    half_l: b.l / 2.0,
                    half_w: b.w / 2.0,
                })
            })
            .collect::<Result<Vec<_>>>()?;
        let o = T_enu_radar.translation.vector;
        Ok(ScanState {
            timestamp_us: ts,
            returns,
            cells,
            boxes,
            origin: [o.x, o.y],
            row_spacing_rad: row_spacing,
            T_enu_radar,
            timestamps_us: scan.timestamps_us.clone(),
            azimuths_rad: azimuths,
        })
    }

    fn cell_of(&self, x: f64, y: f64) -> (i32, i32) {
        (
            (x / self.params.cell_m).floor() as i32,
            (y / self.params.cell_m).floor() as i32,
        )
    }

    /// The returns of scan `index` that are not static (step 3).
    fn moving_returns(&self, index: usize) -> Option<Vec<RadarReturn>> {
        let p = self.params;
        let me = &self.window[index - self.first_index];
        let side = |later: bool| -> Vec<&ScanState> {
            (p.neighbour_gap..=p.neighbour_reach)
                .filter_map(|j| {
                    if later {
                        Some(index + j)
                    } else {
                        index.checked_sub(j)
                    }
                })
                .filter(|&i| i >= self.first_index && i < self.pushed)
                .map(|i| &self.window[i - self.first_index])
                .collect()
        };
        let sides = [side(false), side(true)];
        if sides[0].len() + sides[1].len() < p.min_neighbours {
            return None;
        }
        // Per side: how many of its scans must see the point (more than
        // the share; a side with fewer than two scans cannot tell).
        let need: Vec<usize> = sides
            .iter()
            .map(|s| {
                if s.len() < 2 {
                    usize::MAX
                } else {
                    (p.static_min_share * s.len() as f64).floor() as usize + 1
                }
            })
            .collect();
        let mut out = Vec::new();
        for r in &me.returns {
            let tol = p
                .static_tolerance_m
                .max(0.8 * r.range_m * me.row_spacing_rad);
            let reach = (tol / p.cell_m).ceil() as i32;
            let (cx, cy) = self.cell_of(r.x_enu_m, r.y_enu_m);
            let seen_by = |nb: &ScanState| {
                (-reach..=reach)
                    .any(|dx| (-reach..=reach).any(|dy| nb.cells.contains(&(cx + dx, cy + dy))))
            };
            let is_static = sides.iter().zip(&need).any(|(s, &need)| {
                need != usize::MAX && s.iter().filter(|nb| seen_by(nb)).count() >= need
            });
            if !is_static {
                out.push(*r);
            }
        }
        Some(out)
    }

    fn candidates_of(&self, index: usize) -> Vec<Candidate> {
        let p = self.params;
        let Some(moving) = self.moving_returns(index) else {
            return Vec::new();
        };
        let me = &self.window[index - self.first_index];
        let doppler_reach_m = 2.0 * p.beta_s * p.max_radial_speed_mps;
        let clusters = cluster(&moving, p.link_m, doppler_reach_m, me.row_spacing_rad);
        let timing = match ScanTiming::new(&me.timestamps_us, &me.azimuths_rad) {
            Ok(t) => t,
            Err(_) => return Vec::new(),
        };
        let mut out = Vec::new();
        for members in clusters {
            if members.len() < p.min_points {
                continue;
            }
            let raw: Vec<&RadarReturn> = members.iter().map(|&i| &moving[i]).collect();
            let rows: HashSet<u16> = raw.iter().map(|r| r.row).collect();
            if rows.len() < 2 {
                continue;
            }
            // Doppler cue (step 5), then each return moved back along its
            // beam by its chirp's share of the vehicle's own shift.
            let mean_of = |up: bool| {
                let v: Vec<f64> = raw
                    .iter()
                    .filter(|r| r.up_chirp == up)
                    .map(|r| r.range_m)
                    .collect();
                (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64)
            };
            let v_radial = match (mean_of(true), mean_of(false)) {
                (Some(u), Some(d)) => Some((u - d) / (2.0 * p.beta_s)),
                _ => None,
            };
            // Its standard error: the spread of each chirp's ranges (a
            // vehicle's faces span metres of range), pooled when a chirp
            // has one return.
            let spread = |up: bool| {
                let v: Vec<f64> = raw
                    .iter()
                    .filter(|r| r.up_chirp == up)
                    .map(|r| r.range_m)
                    .collect();
                let n = v.len() as f64;
                let m = v.iter().sum::<f64>() / n.max(1.0);
                let var = if v.len() >= 2 {
                    Some(v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (n - 1.0))
                } else {
                    None
                };
                (n, var)
            };
            let v_radial_std = v_radial.map(|_| {
                let ((nu, vu), (nd, vd)) = (spread(true), spread(false));
                let pooled = vu.or(vd).unwrap_or(1.0);
                let se = (vu.unwrap_or(pooled) / nu + vd.unwrap_or(pooled) / nd).sqrt();
                se / (2.0 * p.beta_s)
            });
            let shift_m = v_radial.map_or(0.0, |v| p.beta_s * v);
            let corrected: Vec<RadarReturn> = raw
                .iter()
                .map(|r| {
                    let dr = if r.up_chirp { -shift_m } else { shift_m };
                    let (ux, uy) = (r.x_enu_m - me.origin[0], r.y_enu_m - me.origin[1]);
                    let n = ux.hypot(uy).max(1e-6);
                    RadarReturn {
                        range_m: r.range_m + dr,
                        x_enu_m: r.x_enu_m + dr * ux / n,
                        y_enu_m: r.y_enu_m + dr * uy / n,
                        ..**r
                    }
                })
                .collect();
            let pts: Vec<&RadarReturn> = corrected.iter().collect();
            let n = pts.len() as f64;
            let (mx, my) = (
                pts.iter().map(|r| r.x_enu_m).sum::<f64>() / n,
                pts.iter().map(|r| r.y_enu_m).sum::<f64>() / n,
            );
            // Principal axis of the returns.
            let (mut sxx, mut sxy, mut syy) = (0.0, 0.0, 0.0);
            for r in &pts {
                let (dx, dy) = (r.x_enu_m - mx, r.y_enu_m - my);
                sxx += dx * dx;
                sxy += dx * dy;
                syy += dy * dy;
            }
            let theta = 0.5 * (2.0 * sxy).atan2(sxx - syy);
            let (st, ct) = theta.sin_cos();
            let (mut u0, mut u1, mut v0, mut v1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
            for r in &pts {
                let (dx, dy) = (r.x_enu_m - mx, r.y_enu_m - my);
                let (u, v) = (dx * ct + dy * st, -dx * st + dy * ct);
                u0 = u0.min(u);
                u1 = u1.max(u);
                v0 = v0.min(v);
                v1 = v1.max(v);
            }
            let (ext_u, ext_v) = (u1 - u0, v1 - v0);
            if ext_u.max(ext_v) > p.max_extent_m {
                continue;
            }
            // Covered by a box of the version (step 6), judged on the
            // centroid and on the proposed centre.
            let radial = [mx - me.origin[0], my - me.origin[1]];
            let rn = (radial[0] * radial[0] + radial[1] * radial[1])
                .sqrt()
                .max(1e-6);
            let (cx, cy) = (
                mx + p.centre_shift_m * radial[0] / rn,
                my + p.centre_shift_m * radial[1] / rn,
            );
            if me.boxes.iter().any(|b| {
                b.contains(mx, my, p.cover_margin_m) || b.contains(cx, cy, p.cover_margin_m)
            }) {
                continue;
            }
            let shape = ext_u >= 2.0 && ext_u >= 1.5 * ext_v;
            let yaw = if shape {
                theta
            } else {
                radial[1].atan2(radial[0])
            };
            let length = if shape {
                ext_u.max(p.default_length_m)
            } else {
                p.default_length_m
            };
            let c_radar =
                me.T_enu_radar.inverse() * Point3::new(cx, cy, me.T_enu_radar.translation.z);
            let t_us = drawn_box_time_us(&timing, c_radar.x, c_radar.y);
            out.push(Candidate {
                scan_timestamp_us: me.timestamp_us,
                t_us,
                x_enu_m: cx,
                y_enu_m: cy,
                yaw_enu_rad: wrap_angle(yaw),
                yaw_from_shape: shape,
                length_m: length,
                width_m: p.default_width_m.max(if shape { ext_v } else { 0.0 }),
                points: pts.len(),
                rows: rows.len(),
                v_radial_mps: v_radial,
                v_radial_std_mps: v_radial_std,
                mean_excess_db: pts.iter().map(|r| f64::from(r.excess_db)).sum::<f64>() / n,
            });
        }
        out
    }
}

/// Single-linkage clusters of `pts` (indices), linking returns closer than
/// `link_m` or 1.2 row spacings at their range, and returns of opposite
/// chirps whose range differs by up to `doppler_reach_m` more.
fn cluster(
    pts: &[RadarReturn],
    link_m: f64,
    doppler_reach_m: f64,
    row_spacing_rad: f64,
) -> Vec<Vec<usize>> {
    let max_range = pts.iter().map(|r| r.range_m).fold(0.0, f64::max);
    let cell = link_m.max(1.2 * max_range * row_spacing_rad) + doppler_reach_m;
    let mut grid: HashMap<(i32, i32), Vec<usize>> = HashMap::new();
    for (i, r) in pts.iter().enumerate() {
        grid.entry((
            (r.x_enu_m / cell).floor() as i32,
            (r.y_enu_m / cell).floor() as i32,
        ))
        .or_default()
        .push(i);
    }
    let mut parent: Vec<usize> = (0..pts.len()).collect();
    fn root(parent: &mut [usize], mut i: usize) -> usize {
        while parent[i] != i {
            parent[i] = parent[parent[i]];
            i = parent[i];
        }
        i
    }
    for (i, a) in pts.iter().enumerate() {
        let (gx, gy) = (
            (a.x_enu_m / cell).floor() as i32,
            (a.y_enu_m / cell).floor() as i32,
        );
        for dx in -1..=1 {
            for dy in -1..=1 {
                let Some(list) = grid.get(&(gx + dx, gy + dy)) else {
                    continue;
                };
                for &j in list {
                    if j <= i {
                        continue;
                    }
                    let b = &pts[j];
                    let d =
                        ((a.x_enu_m - b.x_enu_m).powi(2) + (a.y_enu_m - b.y_enu_m).powi(2)).sqrt();
                    let link = link_m.max(1.2 * 0.5 * (a.range_m + b.range_m) * row_spacing_rad);
                    // Opposite chirps: the range difference may include
                    // the vehicle's own Doppler shift.
                    let joined = d <= link
                        || (a.up_chirp != b.up_chirp && {
                            let dr = (a.range_m - b.range_m).abs();
                            let cross = (d * d - dr * dr).max(0.0).sqrt();
                            cross <= link && dr <= link + doppler_reach_m
                        });
                    if joined {
                        let (ra, rb) = (root(&mut parent, i), root(&mut parent, j));
                        if ra != rb {
                            parent[ra] = rb;
                        }
                    }
                }
            }
        }
    }
    let mut groups: HashMap<usize, Vec<usize>> = HashMap::new();
    for i in 0..pts.len() {
        let r = root(&mut parent, i);
        groups.entry(r).or_default().push(i);
    }
    let mut out: Vec<Vec<usize>> = groups.into_values().collect();
    out.sort_by_key(|g| g[0]);
    out
}

/// Score of a proposal track: more scans, more returns and a Doppler cue
/// that agrees with the track's motion all make a real vehicle likelier. A
/// ranking heuristic on [0, 1], not a calibrated probability:
/// `0.5·(1 − e^{−(hits−1)/3}) + 0.25·min(points/12, 1) + 0.25·agreement`,
/// `agreement` the share of the track's candidates whose chirp-offset
/// radial speed agrees with the track (0.5 when none has one).
pub fn proposal_score(hits: usize, mean_points: f64, agreement: f64) -> f64 {
    let h = 0.5 * (1.0 - (-((hits.max(1) - 1) as f64) / 3.0).exp());
    let p = 0.25 * (mean_points / 12.0).min(1.0);
    (h + p + 0.25 * agreement.clamp(0.0, 1.0)).clamp(0.0, 1.0)
}

/// Step 7: links candidates of nearby scans that move on a straight line
/// at a plausible speed and keeps the groups seen in at least
/// `params.min_hits` scans, as proposals in the radar frame of their scans.
///
/// Three candidates `a`, `c`, `b` of three different scans within
/// `persist_reach` scans of each other (times `t_a < t_c < t_b`, each its
/// own t*) are *consistent* when `c` lies within `persist_tolerance_m` of
/// the constant-velocity path from `a` to `b` at `t_c` and the speed
/// `|b − a| / (t_b − t_a)` is at most `max_speed_mps`; every consistent
/// triple joins its three candidates into one group (union-find), and a
/// group is one proposal track. The velocity of a candidate is that of its
/// tightest triple (the path's direction gives the box heading).
///
/// Deviation: the issue names the radar tracker for this step. Tried first
/// (radlab's MCTrack-style tracker, radar config, zero birth velocity), it
/// split every fast vehicle: at 4 Hz a 30 m/s car is 7.5 m away from a
/// zero-velocity prediction, too far for the RoGDIoU association, so
/// fast tracks never reached three hits (recall at >= 20 m/s fell from
/// 0.64 to 0.30 on the tuning seeds). A triple is a three-hit
/// constant-velocity track without a prior.
#[allow(non_snake_case, clippy::needless_range_loop)]
pub fn persist(
    candidates: &[Candidate],
    poses: &PoseTrack,
    params: &ProposalParams,
) -> Result<Vec<Proposal>> {
    // Scan index of every candidate.
    let mut scan_of = Vec::with_capacity(candidates.len());
    let mut scans: Vec<(i64, Vec<usize>)> = Vec::new();
    for (i, c) in candidates.iter().enumerate() {
        match scans.last_mut() {
            Some((t, v)) if *t == c.scan_timestamp_us => v.push(i),
            Some((t, _)) if *t > c.scan_timestamp_us => {
                return Err(Error::invalid(
                    "candidates",
                    "candidates must come in scan order",
                ));
            }
            _ => scans.push((c.scan_timestamp_us, vec![i])),
        }
        scan_of.push(scans.len() - 1);
    }
    let n = candidates.len();
    let mut parent: Vec<usize> = (0..n).collect();
    fn root(parent: &mut [usize], mut i: usize) -> usize {
        while parent[i] != i {
            parent[i] = parent[parent[i]];
            i = parent[i];
        }
        i
    }
    // Best (smallest residual) triple velocity of each candidate.
    let mut best: Vec<Option<(f64, [f64; 2])>> = vec![None; n];
    let reach = params.persist_reach;
    for k in 0..scans.len() {
        for &ci in &scans[k].1 {
            let c = &candidates[ci];
            let before = k.saturating_sub(reach - 1)..k;
            for ka in before {
                // `scans` holds only scans with candidates: the span is
                // also bounded in time below.
                for &ai in &scans[ka].1 {
                    let a = &candidates[ai];
                    for kb in k + 1..(ka + reach + 1).min(scans.len()) {
                        for &bi in &scans[kb].1 {
                            let b = &candidates[bi];
                            let span_s = (b.t_us - a.t_us) as f64 * 1e-6;
                            let max_span_s = params.persist_reach as f64 * 0.26;
                            if span_s <= 0.0 || span_s > max_span_s {
                                continue;
                            }
                            let (dx, dy) = (b.x_enu_m - a.x_enu_m, b.y_enu_m - a.y_enu_m);
                            let v = [dx / span_s, dy / span_s];
                            if v[0].hypot(v[1]) > params.max_speed_mps {
                                continue;
                            }
                            let w = (c.t_us - a.t_us) as f64 * 1e-6;
                            let (ex, ey) = (a.x_enu_m + v[0] * w, a.y_enu_m + v[1] * w);
                            let res = (c.x_enu_m - ex).hypot(c.y_enu_m - ey);
                            if res > params.persist_tolerance_m {
                                continue;
                            }
                            for i in [ai, ci, bi] {
                                if best[i].is_none_or(|(r, _)| res < r) {
                                    best[i] = Some((res, v));
                                }
                            }
                            let (ra, rc, rb) = (
                                root(&mut parent, ai),
                                root(&mut parent, ci),
                                root(&mut parent, bi),
                            );
                            parent[ra] = rc;
                            parent[rb] = rc;
                        }
                    }
                }
            }
        }
    }
    let mut groups: std::collections::BTreeMap<usize, Vec<usize>> = Default::default();
    for i in 0..n {
        if best[i].is_some() {
            let r = root(&mut parent, i);
            groups.entry(r).or_default().push(i);
        }
    }
    let mut out = Vec::new();
    for (track_no, (_, members)) in groups.into_iter().enumerate() {
        let hits: HashSet<usize> = members.iter().map(|&i| scan_of[i]).collect();
        if hits.len() < params.min_hits {
            continue;
        }
        let mut speeds: Vec<f64> = members
            .iter()
            .map(|&i| best[i].map_or(0.0, |(_, v)| v[0].hypot(v[1])))
            .collect();
        speeds.sort_by(f64::total_cmp);
        if speeds[speeds.len() / 2] < params.min_track_speed_mps {
            continue;
        }
        // Doppler consistency: the chirp-offset radial speed of each
        // candidate against the track velocity along its beam.
        let (mut judged, mut agree) = (0usize, 0usize);
        for &i in &members {
            let c = &candidates[i];
            let (Some(v_r), Some((_, v))) = (c.v_radial_mps, best[i]) else {
                continue;
            };
            let o = sensor_pose_at(poses, c.t_us, POSE_EXTRAPOLATION_US)?
                .T_enu_sensor
                .translation
                .vector;
            let (ux, uy) = (c.x_enu_m - o.x, c.y_enu_m - o.y);
            let n = ux.hypot(uy).max(1e-6);
            let predicted = (v[0] * ux + v[1] * uy) / n;
            let allowed = params
                .doppler_tolerance_mps
                .max(params.doppler_tolerance_share * predicted.abs())
                .max(params.doppler_sigmas * c.v_radial_std_mps.unwrap_or(0.0));
            judged += 1;
            agree += usize::from((v_r - predicted).abs() <= allowed);
        }
        let agree_share = if judged == 0 {
            0.5
        } else {
            agree as f64 / judged as f64
        };
        if judged > 0 && agree_share < params.doppler_min_agreement {
            continue;
        }
        let mean_points = members
            .iter()
            .map(|&i| candidates[i].points as f64)
            .sum::<f64>()
            / members.len() as f64;
        let score = proposal_score(hits.len(), mean_points, agree_share);
        for &i in &members {
            let c = &candidates[i];
            let v_enu = best[i].map_or([0.0, 0.0], |(_, v)| v);
            let pose = sensor_pose_at(poses, c.t_us, POSE_EXTRAPOLATION_US)?;
            let T: Isometry3<f64> = pose.T_enu_sensor;
            let speed = v_enu[0].hypot(v_enu[1]);
            let yaw_enu = if speed >= params.min_track_speed_mps {
                v_enu[1].atan2(v_enu[0])
            } else {
                c.yaw_enu_rad
            };
            let centre = T.inverse() * Point3::new(c.x_enu_m, c.y_enu_m, T.translation.z);
            let axis = T.rotation.inverse() * Vector3::new(yaw_enu.cos(), yaw_enu.sin(), 0.0);
            let v = T.rotation.inverse() * Vector3::new(v_enu[0], v_enu[1], 0.0);
            out.push(Proposal {
                scan_timestamp_us: c.scan_timestamp_us,
                label: LabelBox {
                    track_id: Some(format!("proposal-{track_no}")),
                    class: if c.length_m > 7.0 { "Misc" } else { "Car" }.to_string(),
                    x: centre.x,
                    y: centre.y,
                    z: None,
                    yaw: wrap_angle(axis.y.atan2(axis.x)),
                    l: c.length_m,
                    w: c.width_m,
                    h: None,
                    vx: Some(v.x),
                    vy: Some(v.y),
                    score: Some(score),
                    t_us: Some(c.t_us),
                    doppler: None,
                    source: Some("proposal".to_string()),
                    box_id: None,
                    keyframe: None,
                },
                score,
                hits: hits.len(),
                points: c.points,
                v_radial_mps: c.v_radial_mps,
            });
        }
    }
    out.sort_by(|a, b| {
        a.scan_timestamp_us
            .cmp(&b.scan_timestamp_us)
            .then(b.score.total_cmp(&a.score))
    });
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ret(x: f64, y: f64, row: u16) -> RadarReturn {
        RadarReturn {
            row,
            range_m: (x * x + y * y).sqrt(),
            x_enu_m: x,
            y_enu_m: y,
            up_chirp: row % 2 == 1,
            excess_db: 20.0,
        }
    }

    #[test]
    fn clusters_join_near_returns_and_split_far_ones() {
        let pts = vec![
            ret(10.0, 0.0, 0),
            ret(11.0, 0.0, 1),
            ret(12.2, 0.3, 2),
            ret(30.0, 5.0, 3),
            ret(30.5, 5.2, 4),
        ];
        let c = cluster(&pts, 1.6, 0.0, 0.0157);
        assert_eq!(c, vec![vec![0, 1, 2], vec![3, 4]]);
    }

    #[test]
    fn far_returns_link_across_the_row_spacing() {
        // Two returns 1.9 m apart at 100 m: 1.2 row spacings (0.9°) is 1.88 m.
        let pts = vec![ret(100.0, 0.0, 0), ret(100.0, 1.85, 1)];
        assert_eq!(cluster(&pts, 1.6, 0.0, 0.9f64.to_radians()).len(), 1);
        assert_eq!(cluster(&pts, 1.6, 0.0, 0.5f64.to_radians()).len(), 2);
    }

    #[test]
    fn rect_containment_respects_yaw_and_margin() {
        let yaw = 0.5f64;
        let r = WorldRect {
            x: 1.0,
            y: 2.0,
            cos: yaw.cos(),
            sin: yaw.sin(),
            half_l: 2.3,
            half_w: 0.95,
        };
        // 2.2 m along the length axis: inside; 2.2 m across: outside.
        assert!(r.contains(1.0 + 2.2 * yaw.cos(), 2.0 + 2.2 * yaw.sin(), 0.0));
        assert!(!r.contains(1.0 - 2.2 * yaw.sin(), 2.0 + 2.2 * yaw.cos(), 0.0));
        assert!(r.contains(1.0 - 2.2 * yaw.sin(), 2.0 + 2.2 * yaw.cos(), 1.3));
    }

    #[test]
    fn score_rises_with_evidence_and_stays_in_unit_interval() {
        let a = proposal_score(3, 5.0, 0.0);
        let b = proposal_score(8, 5.0, 0.0);
        let c = proposal_score(8, 20.0, 1.0);
        assert!(a < b && b < c, "{a} {b} {c}");
        assert!((0.0..=1.0).contains(&c));
        assert!(proposal_score(1, 0.0, 0.0).abs() < 1e-12);
    }

    #[test]
    fn bad_params_are_refused_by_name() {
        let p = ProposalParams {
            neighbour_gap: 6,
            ..ProposalParams::default()
        };
        let e = p.check().unwrap_err().to_string();
        assert!(e.contains("neighbour_gap"), "{e}");
        let p = ProposalParams {
            min_range_m: 90.0,
            ..ProposalParams::default()
        };
        assert!(p.check().unwrap_err().to_string().contains("min_range_m"));
    }
}
