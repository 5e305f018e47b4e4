//! Stage (c) of the paper: the one multi-object tracker of radlab
//! (MCTrack-style, with MCTrack's bugs fixed; see
//! docs/design/fusion-tracking.md §3–4).
//!
//! - Boxes live in a world frame ([`WorldBox`]; [`WorldBox::from_lidar`]
//!   maps a lidar-frame [`DetBox`] through `T_enu_lidar`).
//! - Per track: a constant-velocity Kalman filter on `[x, y, vx, vy]` with
//!   the **real** time step and a white-noise-acceleration process noise
//!   scaled by it; random-walk filters on length and width; a heading filter
//!   with wrapped innovations whose measurement is first put on the branch
//!   nearest the prediction (axial: a detector's 180° flip cannot turn the
//!   track). z and h are smoothed exponentially.
//! - Cost `1 − Ro_GDIoU` ([`cost::ro_gdiou`]) per pair of the same class
//!   (fixes MCTrack #18), gated by centre distance, minimised by the shared
//!   Hungarian solver on f64 costs ([`crate::metrics::AssignmentSolver`]).
//! - Two stages: boxes with `score >= high_score` first; then unmatched
//!   tracks against boxes with `low_score <= score < high_score` (these
//!   update tracks but never start one).
//! - Birth: every unmatched high-score box starts a track, with velocity
//!   zero (variance `init_velocity_std²`) or the box's `init_velocity`
//!   (variance `birth_velocity_std²`) — the radar tracker's zero / Doppler /
//!   ground-truth priors. Death: no hit for more than `max_unmatched_s`.
//! - Online ([`Tracker::step`]) it reports confirmed tracks; offline
//!   ([`Tracker::finish`]) it keeps tracks with `min_hits` hits, fills every
//!   gap by interpolation (x, y, z, l, w, h, velocity linearly, heading on
//!   the shortest arc), resolves each track's heading direction (velocity
//!   when moving, detection vote otherwise) and gives the track one score:
//!   the sigmoid of the mean logit of its hit scores (p clamped away from 0
//!   and 1).

pub mod cost;
pub mod radar;

use nalgebra::{Isometry3, Matrix2, Matrix4, Point3, Vector3, Vector4};

use crate::fusion::{BoxClass, DetBox};
use crate::geometry::BevBox;
use crate::geometry::frames::{boreas_lidar_box_to, wrap_angle};
use crate::metrics::AssignmentSolver;
use crate::{Error, Result};

/// A box in the world (ENU) frame; `yaw` is the length-axis angle from +x
/// (east) toward +y (north).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WorldBox {
    pub class: BoxClass,
    pub x: f64,
    pub y: f64,
    pub z: f64,
    pub l: f64,
    pub w: f64,
    pub h: f64,
    pub yaw: f64,
    pub score: f64,
    /// Optional initial velocity for a track born from this box (world
    /// axes, m/s): the birth velocity prior.
    pub init_velocity: Option<[f64; 2]>,
}

impl WorldBox {
    /// A lidar-frame detection mapped into the world by `T_enu_lidar`.
    #[allow(non_snake_case)]
    pub fn from_lidar(d: &DetBox, T_enu_lidar: &Isometry3<f64>) -> WorldBox {
        let f = boreas_lidar_box_to(T_enu_lidar, Point3::new(d.x, d.y, d.z), d.yaw);
        WorldBox {
            class: d.class,
            x: f.centre.x,
            y: f.centre.y,
            z: f.centre.z,
            l: d.l,
            w: d.w,
            h: d.h,
            yaw: f.yaw,
            score: d.score,
            init_velocity: None,
        }
    }

    fn bev(&self) -> BevBox {
        BevBox {
            x: self.x,
            y: self.y,
            l: self.l,
            w: self.w,
            yaw: self.yaw,
        }
    }

    fn check(&self) -> std::result::Result<(), String> {
        for (n, v) in [
            ("x", self.x),
            ("y", self.y),
            ("z", self.z),
            ("l", self.l),
            ("w", self.w),
            ("h", self.h),
            ("yaw", self.yaw),
            ("score", self.score),
        ] {
            if !v.is_finite() {
                return Err(format!("{n} is not finite ({v})"));
            }
        }
        if !(self.l > 0.0 && self.w > 0.0 && self.h > 0.0) {
            return Err("sizes must be positive".into());
        }
        if !(0.0..=1.0).contains(&self.score) {
            return Err(format!("score must be in [0, 1], got {}", self.score));
        }
        if let Some(v) = self.init_velocity
            && !(v[0].is_finite() && v[1].is_finite())
        {
            return Err("init_velocity is not finite".into());
        }
        Ok(())
    }
}

/// Tracker parameters. Defaults suit fused lidar boxes at 10 Hz; the radar
/// tracker at 4 Hz uses the same fields (all time constants are in seconds).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TrackerConfig {
    /// Stage-one boxes (and births): score >= this.
    pub high_score: f64,
    /// Stage-two boxes: `low_score <= score < high_score`.
    pub low_score: f64,
    /// Stage one accepts a pair when `1 − RoGDIoU <= cost_threshold`.
    pub cost_threshold: f64,
    /// Stage two's threshold (stricter by default).
    pub low_cost_threshold: f64,
    /// Ro_GDIoU weights of the enclosing-area and centre-distance terms.
    pub w1: f64,
    pub w2: f64,
    /// Pairs whose centres are farther apart are never matched, m.
    pub gate_distance_m: f64,
    /// A track with no hit for longer than this dies, s.
    pub max_unmatched_s: f64,
    /// Offline: tracks with fewer hits are dropped; online: confirmation.
    pub min_hits: usize,
    /// Offline: tracks whose single score is below this are dropped.
    pub min_track_score: f64,
    /// Std of the white-noise acceleration, m/s².
    pub accel_std_mps2: f64,
    /// Position measurement std, m.
    pub position_std_m: f64,
    /// Initial velocity std without a prior, m/s.
    pub init_velocity_std_mps: f64,
    /// Initial velocity std with a prior (`init_velocity`), m/s.
    pub birth_velocity_std_mps: f64,
    /// Random-walk std of length/width, m/√s, and their measurement std, m.
    pub size_walk_std: f64,
    pub size_std_m: f64,
    /// Random-walk std of the heading, rad/√s, and its measurement std, rad.
    pub heading_walk_std: f64,
    pub heading_std_rad: f64,
    /// Offline: above this speed a box's heading direction follows its
    /// velocity, m/s.
    pub heading_from_velocity_mps: f64,
    /// Online: also report confirmed tracks that missed at most this many
    /// consecutive frames (their predictions).
    pub online_max_predicted_frames: usize,
}

impl Default for TrackerConfig {
    fn default() -> Self {
        TrackerConfig {
            high_score: 0.5,
            low_score: 0.1,
            cost_threshold: 1.5,
            low_cost_threshold: 1.2,
            w1: 1.0,
            w2: 1.0,
            gate_distance_m: 10.0,
            max_unmatched_s: 1.5,
            min_hits: 3,
            min_track_score: 0.0,
            accel_std_mps2: 3.0,
            position_std_m: 0.25,
            init_velocity_std_mps: 10.0,
            birth_velocity_std_mps: 1.0,
            size_walk_std: 0.05,
            size_std_m: 0.3,
            heading_walk_std: 0.3,
            heading_std_rad: 0.1,
            heading_from_velocity_mps: 3.0,
            online_max_predicted_frames: 0,
        }
    }
}

/// A 1-D velocity measurement of one box: the speed `v_mps` along the world
/// unit `axis` with variance `var_m2ps2` (the radar tracker's Doppler
/// measurement: `doppler.v_long` along the box heading). Applied with the
/// box's position update only when its normalised innovation squared
/// `ν²/S` is at most `gate_chi2`, so an outlier cannot drag the track; at
/// birth (no velocity information yet) ungated.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AxisVelocity {
    pub axis: [f64; 2],
    pub v_mps: f64,
    pub var_m2ps2: f64,
    pub gate_chi2: f64,
    /// At birth, also a zero-velocity pseudo-measurement across `axis` with
    /// this variance (a vehicle moves along its length axis; the paper's
    /// prior assumption), m²/s²; `None`: none.
    pub birth_across_var_m2ps2: Option<f64>,
}

/// Per-box extras of [`Tracker::step_with`].
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct BoxExtras {
    /// The box's own time, µs (the radar t*); `None`: the frame time. The
    /// track is predicted to this time for association and update.
    pub t_us: Option<i64>,
    /// An optional velocity measurement (see [`AxisVelocity`]).
    pub velocity: Option<AxisVelocity>,
}

/// A track's box in one frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrackBox {
    /// Index of the frame (0-based order of [`Tracker::step`] calls).
    pub frame_index: usize,
    pub t_us: i64,
    pub x: f64,
    pub y: f64,
    pub z: f64,
    pub l: f64,
    pub w: f64,
    pub h: f64,
    /// World yaw (from +x toward +y).
    pub yaw: f64,
    /// World velocity, m/s.
    pub vx: f64,
    pub vy: f64,
    /// The matched detection's score; `None` for an interpolated or
    /// predicted box.
    pub det_score: Option<f64>,
    /// Index of the matched input box in its frame; `None` when
    /// interpolated or predicted.
    pub det_index: Option<usize>,
}

/// A finished (offline) track.
#[derive(Debug, Clone, PartialEq)]
pub struct Track {
    pub id: u64,
    pub class: BoxClass,
    /// One score for the whole track.
    pub score: f64,
    pub hits: usize,
    /// One box per frame from the first to the last hit, no gaps.
    pub boxes: Vec<TrackBox>,
}

/// What [`Tracker::step`] reports for one confirmed track.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrackOutput {
    pub id: u64,
    pub class: BoxClass,
    pub hits: usize,
    pub tbox: TrackBox,
    /// Index of the matched input box in this frame, if any.
    pub det_index: Option<usize>,
}

#[derive(Debug, Clone)]
struct LiveTrack {
    id: u64,
    class: BoxClass,
    s: Vector4<f64>,
    p: Matrix4<f64>,
    l: (f64, f64),
    w: (f64, f64),
    yaw: (f64, f64),
    z: f64,
    h: f64,
    t_us: i64,
    last_hit_us: i64,
    misses: usize,
    hits: usize,
    logit_sum: f64,
    /// Hit boxes (posterior states) and their raw detection yaw.
    history: Vec<(TrackBox, f64)>,
    pred: BevBox,
}

/// The tracker (online use: [`Tracker::step`]; offline: then [`Tracker::finish`]).
#[derive(Debug, Clone)]
pub struct Tracker {
    cfg: TrackerConfig,
    live: Vec<LiveTrack>,
    dead: Vec<LiveTrack>,
    frame_times: Vec<i64>,
    next_id: u64,
    solver: AssignmentSolver,
    cost: Vec<f64>,
    rows: Vec<usize>,
    cols: Vec<usize>,
    det_used: Vec<bool>,
    track_hit: Vec<Option<usize>>,
    out: Vec<TrackOutput>,
    split: ComponentScratch,
}

const FORBIDDEN: f64 = 1e6;

fn logit(p: f64) -> f64 {
    let p = p.clamp(1e-4, 1.0 - 1e-4);
    (p / (1.0 - p)).ln()
}

impl Tracker {
    pub fn new(cfg: TrackerConfig) -> Self {
        Tracker {
            cfg,
            live: Vec::new(),
            dead: Vec::new(),
            frame_times: Vec::new(),
            next_id: 0,
            solver: AssignmentSolver::new(),
            cost: Vec::new(),
            rows: Vec::new(),
            cols: Vec::new(),
            det_used: Vec::new(),
            track_hit: Vec::new(),
            out: Vec::new(),
            split: ComponentScratch::default(),
        }
    }

    pub fn config(&self) -> &TrackerConfig {
        &self.cfg
    }

    /// Processes one frame at `t_us` (strictly increasing) and returns the
    /// confirmed tracks of this frame. A bad box is an error naming the
    /// frame and the box index; nothing is changed then.
    pub fn step(&mut self, t_us: i64, boxes: &[WorldBox]) -> Result<&[TrackOutput]> {
        self.step_with(t_us, boxes, &[])
    }

    /// [`Self::step`] with per-box extras (`extras` empty, or one per box):
    /// each box's own time (a track is associated with and updated by a box
    /// at the box's time, its state then lives at that time; unmatched
    /// tracks are predicted to the frame time) and an optional velocity
    /// measurement. With no extras it is exactly [`Self::step`].
    pub fn step_with(
        &mut self,
        t_us: i64,
        boxes: &[WorldBox],
        extras: &[BoxExtras],
    ) -> Result<&[TrackOutput]> {
        let frame_index = self.frame_times.len();
        if let Some(&last) = self.frame_times.last()
            && t_us <= last
        {
            return Err(Error::invalid(
                "timestamp_us",
                format!("tracker frame {frame_index} at {t_us} us does not come after {last} us"),
            ));
        }
        if !extras.is_empty() && extras.len() != boxes.len() {
            return Err(Error::invalid(
                "extras",
                format!(
                    "tracker frame {frame_index} ({t_us} us): {} extras for {} boxes",
                    extras.len(),
                    boxes.len()
                ),
            ));
        }
        for (i, b) in boxes.iter().enumerate() {
            b.check().map_err(|m| {
                Error::invalid(
                    "box",
                    format!("tracker frame {frame_index} ({t_us} us), box {i}: {m}"),
                )
            })?;
            if let Some(v) = extras.get(i).and_then(|e| e.velocity)
                && !(v.axis.iter().all(|a| a.is_finite())
                    && v.v_mps.is_finite()
                    && v.var_m2ps2.is_finite()
                    && v.var_m2ps2 > 0.0)
            {
                return Err(Error::invalid(
                    "box",
                    format!(
                        "tracker frame {frame_index} ({t_us} us), box {i}: velocity measurement {v:?} is not finite with a positive variance"
                    ),
                ));
            }
        }
        self.frame_times.push(t_us);
        let box_t = |d: usize| extras.get(d).and_then(|e| e.t_us).unwrap_or(t_us);
        // Predicted boxes at the frame time (association extrapolates them
        // to each box's own time).
        for t in &mut self.live {
            t.pred = predicted_bev(&self.cfg, t, t_us);
        }
        self.det_used.clear();
        self.det_used.resize(boxes.len(), false);
        self.track_hit.clear();
        self.track_hit.resize(self.live.len(), None);
        let (hi, lo) = (self.cfg.high_score, self.cfg.low_score);
        self.associate(boxes, extras, t_us, |s| s >= hi, self.cfg.cost_threshold);
        self.associate(
            boxes,
            extras,
            t_us,
            |s| s >= lo && s < hi,
            self.cfg.low_cost_threshold,
        );
        // Update, miss, death.
        let mut k = 0;
        let mut hit_of = std::mem::take(&mut self.track_hit);
        while k < self.live.len() {
            if let Some(d) = hit_of[k] {
                let td = box_t(d);
                predict(&self.cfg, &mut self.live[k], td);
                update(
                    &self.cfg,
                    &mut self.live[k],
                    &boxes[d],
                    extras.get(d).and_then(|e| e.velocity),
                    d,
                    frame_index,
                    td,
                );
                k += 1;
            } else {
                let t = &mut self.live[k];
                predict(&self.cfg, t, t_us);
                t.misses += 1;
                if (t_us - t.last_hit_us) as f64 * 1e-6 > self.cfg.max_unmatched_s {
                    let t = self.live.swap_remove(k);
                    hit_of.swap_remove(k);
                    self.dead.push(t);
                } else {
                    k += 1;
                }
            }
        }
        // Births.
        for (d, b) in boxes.iter().enumerate() {
            if self.det_used[d] || b.score < hi {
                continue;
            }
            let t = birth(
                &self.cfg,
                self.next_id,
                b,
                extras.get(d).and_then(|e| e.velocity),
                d,
                frame_index,
                box_t(d),
            );
            self.next_id += 1;
            self.live.push(t);
            hit_of.push(Some(d));
        }
        // Online output.
        self.out.clear();
        for (t, h) in self.live.iter().zip(&hit_of) {
            if t.hits < self.cfg.min_hits || t.misses > self.cfg.online_max_predicted_frames {
                continue;
            }
            let tbox = match h {
                Some(_) => t
                    .history
                    .last()
                    .map(|x| x.0)
                    .unwrap_or_else(|| current_box(t, frame_index)),
                None => current_box(t, frame_index),
            };
            self.out.push(TrackOutput {
                id: t.id,
                class: t.class,
                hits: t.hits,
                tbox,
                det_index: *h,
            });
        }
        self.track_hit = hit_of;
        Ok(&self.out)
    }

    /// Hungarian association of the live tracks still unmatched with the
    /// unused boxes passing `take`.
    fn associate(
        &mut self,
        boxes: &[WorldBox],
        extras: &[BoxExtras],
        t_us: i64,
        take: impl Fn(f64) -> bool,
        threshold: f64,
    ) {
        self.rows.clear();
        self.rows
            .extend((0..self.live.len()).filter(|&k| self.track_hit[k].is_none()));
        self.cols.clear();
        self.cols
            .extend((0..boxes.len()).filter(|&d| !self.det_used[d] && take(boxes[d].score)));
        if self.rows.is_empty() || self.cols.is_empty() {
            return;
        }
        let (nr, nc) = (self.rows.len(), self.cols.len());
        self.cost.clear();
        self.cost.resize(nr * nc, FORBIDDEN);
        let g2 = self.cfg.gate_distance_m * self.cfg.gate_distance_m;
        let mut any = false;
        for (i, &k) in self.rows.iter().enumerate() {
            let t = &self.live[k];
            for (j, &d) in self.cols.iter().enumerate() {
                let b = &boxes[d];
                if b.class != t.class {
                    continue;
                }
                // The prediction at the box's own time.
                let mut pred = t.pred;
                if let Some(td) = extras.get(d).and_then(|e| e.t_us) {
                    let dt = (td - t_us) as f64 * 1e-6;
                    pred.x += t.s[2] * dt;
                    pred.y += t.s[3] * dt;
                }
                let d2 = (b.x - pred.x).powi(2) + (b.y - pred.y).powi(2);
                if d2 > g2 {
                    continue;
                }
                let c = 1.0 - cost::ro_gdiou(&pred, &b.bev(), self.cfg.w1, self.cfg.w2);
                if c <= threshold {
                    self.cost[i * nc + j] = c;
                    any = true;
                }
            }
        }
        if !any {
            return;
        }
        let pairs = assign_by_components(&self.cost, nr, nc, &mut self.solver, &mut self.split);
        for &(i, j) in pairs {
            self.track_hit[self.rows[i]] = Some(self.cols[j]);
            self.det_used[self.cols[j]] = true;
        }
    }

    /// Ends the sequence: the offline tracks (see the module docs), sorted
    /// by id.
    pub fn finish(mut self) -> Vec<Track> {
        let mut all = std::mem::take(&mut self.dead);
        all.append(&mut self.live);
        all.sort_by_key(|t| t.id);
        let mut out = Vec::new();
        for t in all {
            if t.hits < self.cfg.min_hits.max(1) {
                continue;
            }
            let score = 1.0 / (1.0 + (-(t.logit_sum / t.hits as f64)).exp());
            if score < self.cfg.min_track_score {
                continue;
            }
            let mut hits: Vec<(TrackBox, f64)> = t.history;
            orient_track(&self.cfg, &mut hits);
            let mut boxes = Vec::with_capacity(
                hits.last().map(|h| h.0.frame_index).unwrap_or(0) + 1 - hits[0].0.frame_index,
            );
            for pair in hits.windows(2) {
                let (a, b) = (pair[0].0, pair[1].0);
                boxes.push(a);
                for f in a.frame_index + 1..b.frame_index {
                    let tf = self.frame_times[f];
                    let tau = (tf - a.t_us) as f64 / (b.t_us - a.t_us) as f64;
                    let lerp = |u: f64, v: f64| u + tau * (v - u);
                    boxes.push(TrackBox {
                        frame_index: f,
                        t_us: tf,
                        x: lerp(a.x, b.x),
                        y: lerp(a.y, b.y),
                        z: lerp(a.z, b.z),
                        l: lerp(a.l, b.l),
                        w: lerp(a.w, b.w),
                        h: lerp(a.h, b.h),
                        yaw: wrap_angle(a.yaw + tau * wrap_angle(b.yaw - a.yaw)),
                        vx: lerp(a.vx, b.vx),
                        vy: lerp(a.vy, b.vy),
                        det_score: None,
                        det_index: None,
                    });
                }
            }
            boxes.push(hits[hits.len() - 1].0);
            out.push(Track {
                id: t.id,
                class: t.class,
                score,
                hits: t.hits,
                boxes,
            });
        }
        out
    }
}

/// Buffers of [`assign_by_components`].
#[derive(Debug, Clone, Default)]
struct ComponentScratch {
    /// Union-find parents: rows `0..nr`, then columns `nr..nr + nc`.
    parent: Vec<usize>,
    /// (component root, row or column node) of every node with an edge.
    nodes: Vec<(usize, usize)>,
    sub_rows: Vec<usize>,
    sub_cols: Vec<usize>,
    sub_cost: Vec<f64>,
    pairs: Vec<(usize, usize)>,
}

fn find(parent: &mut [usize], mut a: usize) -> usize {
    while parent[a] != a {
        parent[a] = parent[parent[a]];
        a = parent[a];
    }
    a
}

/// The pairs `(row, col)` with cost below [`FORBIDDEN`] of the minimum-cost
/// assignment of the row-major `nr × nc` matrix `cost`, sorted by row.
///
/// With `FORBIDDEN` far above any sum of allowed costs, the full problem
/// first maximises the number of allowed pairs, then minimises their cost;
/// both separate over the connected components of the bipartite graph of
/// allowed pairs. So each component is solved on its own (a lone pair
/// directly): the same assignment (up to exact cost ties) as one solve of
/// the whole, at a fraction of the cost when tracks are spread out.
fn assign_by_components<'a>(
    cost: &[f64],
    nr: usize,
    nc: usize,
    solver: &mut AssignmentSolver,
    s: &'a mut ComponentScratch,
) -> &'a [(usize, usize)] {
    s.pairs.clear();
    s.parent.clear();
    s.parent.extend(0..nr + nc);
    let mut has_edge = false;
    for i in 0..nr {
        for j in 0..nc {
            if cost[i * nc + j] < FORBIDDEN {
                has_edge = true;
                let (a, b) = (find(&mut s.parent, i), find(&mut s.parent, nr + j));
                if a != b {
                    s.parent[a.max(b)] = a.min(b);
                }
            }
        }
    }
    if !has_edge {
        return &s.pairs;
    }
    // Nodes with at least one allowed pair, grouped by component.
    s.nodes.clear();
    for i in 0..nr {
        if (0..nc).any(|j| cost[i * nc + j] < FORBIDDEN) {
            let r = find(&mut s.parent, i);
            s.nodes.push((r, i));
        }
    }
    for j in 0..nc {
        if (0..nr).any(|i| cost[i * nc + j] < FORBIDDEN) {
            let r = find(&mut s.parent, nr + j);
            s.nodes.push((r, nr + j));
        }
    }
    s.nodes.sort_unstable();
    let mut k = 0;
    while k < s.nodes.len() {
        let root = s.nodes[k].0;
        s.sub_rows.clear();
        s.sub_cols.clear();
        while k < s.nodes.len() && s.nodes[k].0 == root {
            let n = s.nodes[k].1;
            if n < nr {
                s.sub_rows.push(n);
            } else {
                s.sub_cols.push(n - nr);
            }
            k += 1;
        }
        let (r, c) = (s.sub_rows.len(), s.sub_cols.len());
        if r == 1 && c == 1 {
            s.pairs.push((s.sub_rows[0], s.sub_cols[0]));
            continue;
        }
        s.sub_cost.clear();
        for &i in &s.sub_rows {
            s.sub_cost
                .extend(s.sub_cols.iter().map(|&j| cost[i * nc + j]));
        }
        let Ok(sub) = solver.solve(&s.sub_cost, r, c) else {
            continue;
        };
        for &(a, b) in sub {
            let (i, j) = (s.sub_rows[a], s.sub_cols[b]);
            if cost[i * nc + j] < FORBIDDEN {
                s.pairs.push((i, j));
            }
        }
    }
    s.pairs.sort_unstable();
    &s.pairs
}

/// Runs the tracker over a whole sequence and returns the offline tracks.
pub fn track_offline(frames: &[(i64, Vec<WorldBox>)], cfg: &TrackerConfig) -> Result<Vec<Track>> {
    let mut t = Tracker::new(cfg.clone());
    for (t_us, boxes) in frames {
        t.step(*t_us, boxes)?;
    }
    Ok(t.finish())
}

/// The predicted BEV box of `t` at `t_us` (state unchanged).
fn predicted_bev(_cfg: &TrackerConfig, t: &LiveTrack, t_us: i64) -> BevBox {
    let dt = (t_us - t.t_us) as f64 * 1e-6;
    BevBox {
        x: t.s[0] + t.s[2] * dt,
        y: t.s[1] + t.s[3] * dt,
        l: t.l.0,
        w: t.w.0,
        yaw: t.yaw.0,
    }
}

/// Constant-velocity prediction of `t` to `t_us`. A time before the
/// state's (boxes of one radar scan are up to a scan apart, so a track's
/// next box may precede its last) moves the state back with the process
/// noise of `|dt|`.
fn predict(cfg: &TrackerConfig, t: &mut LiveTrack, t_us: i64) {
    let dt = (t_us - t.t_us) as f64 * 1e-6;
    if dt != 0.0 {
        let mut f = Matrix4::identity();
        f[(0, 2)] = dt;
        f[(1, 3)] = dt;
        let q = cfg.accel_std_mps2.powi(2);
        let adt = dt.abs();
        let (a, b, c) = (adt.powi(3) / 3.0 * q, dt * dt / 2.0 * q, adt * q);
        let b = b * dt.signum();
        #[rustfmt::skip]
        let qm = Matrix4::new(
            a, 0.0, b, 0.0,
            0.0, a, 0.0, b,
            b, 0.0, c, 0.0,
            0.0, b, 0.0, c,
        );
        t.s = f * t.s;
        t.p = f * t.p * f.transpose() + qm;
        let sw = cfg.size_walk_std.powi(2) * adt;
        t.l.1 += sw;
        t.w.1 += sw;
        t.yaw.1 += cfg.heading_walk_std.powi(2) * adt;
        t.t_us = t_us;
    }
    t.pred = BevBox {
        x: t.s[0],
        y: t.s[1],
        l: t.l.0,
        w: t.w.0,
        yaw: t.yaw.0,
    };
}

/// Scalar measurement `z = axis · (vx, vy)` with variance `r`, gated by
/// `ν²/S <= gate` (`None`: no gate); returns whether it was applied.
fn velocity_update(t: &mut LiveTrack, axis: [f64; 2], z: f64, r: f64, gate: Option<f64>) -> bool {
    let h = Vector4::new(0.0, 0.0, axis[0], axis[1]);
    let ph = t.p * h;
    let s = h.dot(&ph) + r;
    if s.is_nan() || s <= 0.0 {
        return false;
    }
    let nu = z - h.dot(&t.s);
    if let Some(g) = gate
        && nu * nu / s > g
    {
        return false;
    }
    let k = ph / s;
    t.s += k * nu;
    t.p -= k * ph.transpose();
    t.p = 0.5 * (t.p + t.p.transpose());
    true
}

fn scalar_update(state: (f64, f64), z: f64, r: f64) -> (f64, f64) {
    let k = state.1 / (state.1 + r);
    (state.0 + k * (z - state.0), (1.0 - k) * state.1)
}

fn update(
    cfg: &TrackerConfig,
    t: &mut LiveTrack,
    b: &WorldBox,
    vel: Option<AxisVelocity>,
    det_index: usize,
    frame_index: usize,
    t_us: i64,
) {
    let r = cfg.position_std_m.powi(2);
    let s = Matrix2::new(t.p[(0, 0)] + r, t.p[(0, 1)], t.p[(1, 0)], t.p[(1, 1)] + r);
    if let Some(si) = s.try_inverse() {
        let ph = t.p.fixed_view::<4, 2>(0, 0).into_owned();
        let k = ph * si;
        let innov = nalgebra::Vector2::new(b.x - t.s[0], b.y - t.s[1]);
        t.s += k * innov;
        let kh = k * t.p.fixed_view::<2, 4>(0, 0);
        t.p -= kh;
        t.p = 0.5 * (t.p + t.p.transpose());
    }
    if let Some(m) = vel {
        velocity_update(t, m.axis, m.v_mps, m.var_m2ps2, Some(m.gate_chi2));
    }
    t.l = scalar_update(t.l, b.l, cfg.size_std_m.powi(2));
    t.w = scalar_update(t.w, b.w, cfg.size_std_m.powi(2));
    // Axial heading measurement: the branch of b.yaw nearest the prediction.
    let mut d = wrap_angle(b.yaw - t.yaw.0);
    if d.abs() > std::f64::consts::FRAC_PI_2 {
        d = wrap_angle(d + std::f64::consts::PI);
    }
    let k = t.yaw.1 / (t.yaw.1 + cfg.heading_std_rad.powi(2));
    t.yaw = (wrap_angle(t.yaw.0 + k * d), (1.0 - k) * t.yaw.1);
    t.z = 0.7 * t.z + 0.3 * b.z;
    t.h = 0.7 * t.h + 0.3 * b.h;
    t.hits += 1;
    t.misses = 0;
    t.last_hit_us = t_us;
    t.logit_sum += logit(b.score);
    let mut tb = current_box(t, frame_index);
    tb.det_score = Some(b.score);
    tb.det_index = Some(det_index);
    t.history.push((tb, b.yaw));
}

fn current_box(t: &LiveTrack, frame_index: usize) -> TrackBox {
    TrackBox {
        frame_index,
        t_us: t.t_us,
        x: t.s[0],
        y: t.s[1],
        z: t.z,
        l: t.l.0,
        w: t.w.0,
        h: t.h,
        yaw: t.yaw.0,
        vx: t.s[2],
        vy: t.s[3],
        det_score: None,
        det_index: None,
    }
}

fn birth(
    cfg: &TrackerConfig,
    id: u64,
    b: &WorldBox,
    vel: Option<AxisVelocity>,
    det_index: usize,
    frame_index: usize,
    t_us: i64,
) -> LiveTrack {
    let (v, vstd) = match b.init_velocity {
        Some(v) => (v, cfg.birth_velocity_std_mps),
        None => ([0.0, 0.0], cfg.init_velocity_std_mps),
    };
    let pp = cfg.position_std_m.powi(2);
    let mut t = LiveTrack {
        id,
        class: b.class,
        s: Vector4::new(b.x, b.y, v[0], v[1]),
        p: Matrix4::from_diagonal(&Vector4::new(pp, pp, vstd * vstd, vstd * vstd)),
        l: (b.l, cfg.size_std_m.powi(2)),
        w: (b.w, cfg.size_std_m.powi(2)),
        yaw: (wrap_angle(b.yaw), cfg.heading_std_rad.powi(2)),
        z: b.z,
        h: b.h,
        t_us,
        last_hit_us: t_us,
        misses: 0,
        hits: 1,
        logit_sum: logit(b.score),
        history: Vec::new(),
        pred: b.bev(),
    };
    if let Some(m) = vel {
        // No gate at birth: the state knows nothing of the velocity yet.
        if velocity_update(&mut t, m.axis, m.v_mps, m.var_m2ps2, None)
            && let Some(r) = m.birth_across_var_m2ps2
        {
            let across = [-m.axis[1], m.axis[0]];
            velocity_update(&mut t, across, 0.0, r, None);
        }
    }
    let mut tb = current_box(&t, frame_index);
    tb.det_score = Some(b.score);
    tb.det_index = Some(det_index);
    t.history.push((tb, b.yaw));
    t
}

/// Resolves a track's heading direction: one direction for the whole track
/// (velocity vote when it moves, otherwise the detections' vote), then per
/// box the velocity direction wins above `heading_from_velocity_mps`.
fn orient_track(cfg: &TrackerConfig, hits: &mut [(TrackBox, f64)]) {
    let vmin = cfg.heading_from_velocity_mps;
    let mut vel_vote = 0.0;
    let mut moving = 0usize;
    let mut det_vote = 0.0;
    for (b, det_yaw) in hits.iter() {
        let speed = b.vx.hypot(b.vy);
        if speed > vmin {
            moving += 1;
            vel_vote += (b.yaw - b.vy.atan2(b.vx)).cos();
        }
        det_vote += b.det_score.unwrap_or(0.0) * (det_yaw - b.yaw).cos();
    }
    let flip = if moving * 4 >= hits.len() && moving > 0 {
        vel_vote < 0.0
    } else {
        det_vote < 0.0
    };
    for (b, _) in hits.iter_mut() {
        if flip {
            b.yaw = wrap_angle(b.yaw + std::f64::consts::PI);
        }
        if b.vx.hypot(b.vy) > vmin && (b.yaw - b.vy.atan2(b.vx)).cos() < 0.0 {
            b.yaw = wrap_angle(b.yaw + std::f64::consts::PI);
        }
    }
}

impl TrackBox {
    /// This box as a lidar-frame detection given the frame's `T_enu_lidar`
    /// (Boreas yaw convention) and the lidar-axes velocity
    /// `C_lidar_enu · v` (absolute, over ground).
    #[allow(non_snake_case)]
    pub fn to_lidar(
        &self,
        class: BoxClass,
        score: f64,
        T_enu_lidar: &Isometry3<f64>,
    ) -> (DetBox, [f64; 2]) {
        let inv = T_enu_lidar.inverse();
        let c = inv * Point3::new(self.x, self.y, self.z);
        let axis = inv.rotation * Vector3::new(self.yaw.cos(), self.yaw.sin(), 0.0);
        let v = inv.rotation * Vector3::new(self.vx, self.vy, 0.0);
        (
            DetBox {
                class,
                x: c.x,
                y: c.y,
                z: c.z,
                l: self.l,
                w: self.w,
                h: self.h,
                yaw: wrap_angle((-axis.y).atan2(axis.x)),
                score,
            },
            [v.x, v.y],
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        /// Solving each connected component of allowed pairs on its own
        /// gives the allowed pairs of one solve of the whole matrix.
        #[test]
        fn components_give_the_full_assignment(
            nr in 1usize..12,
            nc in 1usize..12,
            vals in proptest::collection::vec((0.0..1.0f64, 0.0..1.5f64), 144),
            density in 0.05..0.6f64,
        ) {
            let cost: Vec<f64> = (0..nr * nc)
                .map(|k| if vals[k].0 < density { vals[k].1 } else { FORBIDDEN })
                .collect();
            let mut solver = AssignmentSolver::new();
            let want: Vec<(usize, usize)> = solver
                .solve(&cost, nr, nc)
                .unwrap()
                .iter()
                .copied()
                .filter(|&(i, j)| cost[i * nc + j] < FORBIDDEN)
                .collect();
            let mut s = ComponentScratch::default();
            let got = assign_by_components(&cost, nr, nc, &mut solver, &mut s).to_vec();
            prop_assert_eq!(got, want);
        }
    }
}
