//! The simulated world: a road (curved multi-lane highway, or an urban grid
//! with a main street and cross streets), static structures as oriented
//! boxes, traffic as oriented boxes on smooth trajectories, and the ego.

use std::sync::Arc;

use nalgebra::Vector2;
use rand::Rng;
use rand_chacha::ChaCha8Rng;

use super::Scenario;
use super::rng::{self, stream};
use super::traj::{Curve, Path, PlanarState, SmoothProfile, Trajectory};

/// What a static obstacle is (sets its radar and lidar reflectivity).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ObstacleKind {
    GuardRail,
    Barrier,
    Pole,
    Sign,
    Wall,
    Building,
    /// A tree (trunk and canopy as one box): weak, partly transparent clutter.
    Tree,
}

/// A static oriented box standing on the ground (ENU).
#[derive(Debug, Clone, Copy)]
pub struct Obstacle {
    pub kind: ObstacleKind,
    pub center_xy_m: Vector2<f64>,
    /// Heading of the length axis, counter-clockwise from east.
    pub yaw_rad: f64,
    pub length_m: f64,
    pub width_m: f64,
    /// Bottom and top heights above ground, m.
    pub z_min_m: f64,
    pub z_max_m: f64,
}

impl Obstacle {
    /// Linear radar reflectivity (relative radar cross-section per face).
    pub fn radar_reflectivity(&self) -> f64 {
        match self.kind {
            ObstacleKind::GuardRail => 0.6,
            ObstacleKind::Barrier => 0.5,
            ObstacleKind::Pole => 1.2,
            ObstacleKind::Sign => 3.0,
            ObstacleKind::Wall => 0.8,
            ObstacleKind::Building => 1.5,
            ObstacleKind::Tree => 0.5,
        }
    }

    /// Whether the radar beam is blocked behind this obstacle.
    /// Low barriers and rails (below the 2.1 m radar) only attenuate.
    pub fn radar_opaque(&self) -> bool {
        matches!(self.kind, ObstacleKind::Wall | ObstacleKind::Building)
    }

    /// Lidar intensity (0..255 scale).
    pub fn lidar_intensity(&self) -> f32 {
        match self.kind {
            ObstacleKind::GuardRail => 60.0,
            ObstacleKind::Barrier => 25.0,
            ObstacleKind::Pole => 40.0,
            ObstacleKind::Sign => 200.0,
            ObstacleKind::Wall => 20.0,
            ObstacleKind::Building => 30.0,
            ObstacleKind::Tree => 35.0,
        }
    }
}

/// Boreas object class of a vehicle.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum VehicleClass {
    /// Cars, SUVs, vans: Boreas `Car`.
    Car,
    /// Trucks and buses: Boreas `Misc`.
    Truck,
}

impl VehicleClass {
    /// The Boreas label class name.
    pub fn boreas_name(self) -> &'static str {
        match self {
            VehicleClass::Car => "Car",
            VehicleClass::Truck => "Misc",
        }
    }
}

/// A vehicle: an oriented box whose centre follows a trajectory.
#[derive(Debug, Clone)]
pub struct Vehicle {
    /// Track id (a UUID, like Boreas label uuids).
    pub uuid: String,
    pub class: VehicleClass,
    pub length_m: f64,
    pub width_m: f64,
    pub height_m: f64,
    pub trajectory: Trajectory,
    /// Radar reflectivity multiplier of this vehicle.
    pub radar_gain: f64,
    /// Lidar intensity of its paint.
    pub lidar_intensity: f32,
}

impl Vehicle {
    /// Whether the vehicle never moves (parked).
    pub fn is_parked(&self) -> bool {
        self.trajectory.speed.is_always_zero()
    }

    /// Planar state of the box centre at `t_s` (seconds since the start).
    pub fn state(&self, t_s: f64) -> PlanarState {
        self.trajectory.state(t_s)
    }
}

/// The whole world. Times are seconds since the start of the drive.
#[derive(Debug, Clone)]
pub struct World {
    pub scenario: Scenario,
    pub obstacles: Vec<Obstacle>,
    pub vehicles: Vec<Vehicle>,
    /// The ego's body-frame origin (Applanix ground projection) trajectory.
    pub ego: Trajectory,
}

/// Road layout parameters of a scenario.
struct RoadParams {
    lanes_per_dir: usize,
    lane_width_m: f64,
    median_half_m: f64,
    curved: bool,
    /// Cross streets every this many metres (None: highway).
    cross_every_m: Option<f64>,
    parked: bool,
    ego_speed_mps: (f64, f64),
    ego_stops: bool,
    traffic_speed_mps: (f64, f64),
    traffic_gap_m: (f64, f64),
    truck_fraction: f64,
    lane_changes: bool,
    cross_speed_mps: (f64, f64),
    /// Mixed drives: the first `urban_fraction` of the drive time is urban
    /// (cross streets, parking, buildings, stops), then the road becomes an
    /// expressway (guard rails, walls) and the ego speeds up to `fast_speed_mps`.
    urban_fraction: f64,
    fast_speed_mps: Option<(f64, f64)>,
}

fn params(s: Scenario) -> RoadParams {
    match s {
        Scenario::Highway => RoadParams {
            lanes_per_dir: 3,
            lane_width_m: 3.7,
            median_half_m: 1.5,
            curved: true,
            cross_every_m: None,
            parked: false,
            ego_speed_mps: (25.0, 30.0),
            ego_stops: false,
            traffic_speed_mps: (20.0, 35.0),
            traffic_gap_m: (30.0, 90.0),
            truck_fraction: 0.2,
            lane_changes: true,
            cross_speed_mps: (0.0, 0.0),
            urban_fraction: 0.0,
            fast_speed_mps: None,
        },
        Scenario::Urban => RoadParams {
            lanes_per_dir: 1,
            lane_width_m: 3.5,
            median_half_m: 0.0,
            curved: false,
            cross_every_m: Some(110.0),
            parked: true,
            ego_speed_mps: (9.0, 12.0),
            ego_stops: true,
            traffic_speed_mps: (8.0, 15.0),
            traffic_gap_m: (25.0, 80.0),
            truck_fraction: 0.08,
            lane_changes: false,
            cross_speed_mps: (7.0, 15.0),
            urban_fraction: 1.0,
            fast_speed_mps: None,
        },
        Scenario::Mixed => RoadParams {
            lanes_per_dir: 2,
            lane_width_m: 3.5,
            median_half_m: 0.5,
            curved: true,
            cross_every_m: Some(140.0),
            parked: true,
            ego_speed_mps: (8.0, 12.0),
            ego_stops: true,
            traffic_speed_mps: (12.0, 25.0),
            traffic_gap_m: (35.0, 110.0),
            truck_fraction: 0.12,
            lane_changes: true,
            cross_speed_mps: (8.0, 15.0),
            urban_fraction: 0.5,
            fast_speed_mps: Some((22.0, 27.0)),
        },
    }
}

fn car_dims(rng: &mut ChaCha8Rng) -> (f64, f64, f64) {
    // Sedan, SUV, van mix (Boreas demo labels: l 4.4-5.0, w 1.8-2.3, h 1.5-1.9).
    match rng.random_range(0..10) {
        0..=5 => (
            rng.random_range(4.3..4.9),
            rng.random_range(1.75..1.90),
            rng.random_range(1.40..1.55),
        ),
        6..=8 => (
            rng.random_range(4.6..5.1),
            rng.random_range(1.85..2.05),
            rng.random_range(1.65..1.85),
        ),
        _ => (
            rng.random_range(5.2..6.0),
            rng.random_range(2.0..2.2),
            rng.random_range(2.0..2.6),
        ),
    }
}

fn truck_dims(rng: &mut ChaCha8Rng) -> (f64, f64, f64) {
    match rng.random_range(0..3) {
        0 => (
            rng.random_range(7.5..10.0),
            rng.random_range(2.4..2.6),
            rng.random_range(3.0..3.6),
        ),
        1 => (
            rng.random_range(15.0..16.5),
            2.6,
            rng.random_range(3.8..4.1),
        ),
        _ => (12.2, 2.55, 3.2),
    }
}

/// A smooth speed profile that wanders in `range` with transitions every
/// `every_s` (± half), accelerations ≤ ~1 m/s².
fn wandering_speed(
    rng: &mut ChaCha8Rng,
    v0: f64,
    range: (f64, f64),
    t_end: f64,
    every_s: f64,
) -> SmoothProfile {
    let mut steps = Vec::new();
    let mut t = rng.random_range(0.0..every_s);
    let mut v = v0;
    while t < t_end {
        let target = (v + rng.random_range(-2.5..2.5)).clamp(range.0, range.1);
        let dur = ((target - v).abs() / 0.6).max(3.0);
        steps.push((t, dur, target));
        v = target;
        t += dur + rng.random_range(every_s * 0.5..every_s * 1.5);
    }
    SmoothProfile::new(v0, 0.0, &steps)
}

/// Ego speed with stops at the given stop positions (urban, mixed).
fn stopping_speed(
    rng: &mut ChaCha8Rng,
    s_start: f64,
    stops_s: &[f64],
    range: (f64, f64),
    t_end: f64,
) -> (f64, Vec<(f64, f64, f64)>, f64) {
    let mut steps = Vec::new();
    let v_c0 = rng.random_range(range.0..range.1);
    let (mut t, mut s, mut v) = (0.0, s_start, v_c0);
    for &stop in stops_s {
        let t_dec = (v / 1.8).max(3.0);
        let dist_dec = v * t_dec * 0.5;
        if stop - dist_dec <= s + 5.0 {
            continue;
        }
        let t_begin = t + (stop - dist_dec - s) / v;
        steps.push((t_begin, t_dec, 0.0));
        let wait = rng.random_range(2.0..5.0);
        let vn = rng.random_range(range.0..range.1);
        let t_acc = (vn / 1.5).max(4.0);
        let t_go = t_begin + t_dec + wait;
        steps.push((t_go, t_acc, vn));
        t = t_go + t_acc;
        s = stop + vn * t_acc * 0.5;
        v = vn;
        if t > t_end {
            break;
        }
    }
    (v_c0, steps, t)
}

/// Oriented-rectangle overlap test (separating axes) with margins.
fn boxes_conflict(a: (&PlanarState, f64, f64), b: (&PlanarState, f64, f64)) -> bool {
    let axes = |yaw: f64| {
        (
            Vector2::new(yaw.cos(), yaw.sin()),
            Vector2::new(-yaw.sin(), yaw.cos()),
        )
    };
    let (a_l, a_w) = axes(a.0.yaw_rad);
    let (b_l, b_w) = axes(b.0.yaw_rad);
    let d = b.0.xy_m - a.0.xy_m;
    let (ha, wa) = (a.1 / 2.0 + 1.5, a.2 / 2.0 + 0.3);
    let (hb, wb) = (b.1 / 2.0 + 1.5, b.2 / 2.0 + 0.3);
    for ax in [a_l, a_w, b_l, b_w] {
        let ra = ha * a_l.dot(&ax).abs() + wa * a_w.dot(&ax).abs();
        let rb = hb * b_l.dot(&ax).abs() + wb * b_w.dot(&ax).abs();
        if d.dot(&ax).abs() > ra + rb {
            return false;
        }
    }
    true
}

impl World {
    /// Builds the world of `scenario` for a drive of `seconds`, all
    /// randomness from `(seed, WORLD)`.
    pub fn build(scenario: Scenario, seconds: f64, seed: u64) -> World {
        let mut rng = rng::chacha(seed, stream::WORLD, 0);
        let mut uuid_rng = rng::chacha(seed, stream::UUID, 0);
        let p = params(scenario);
        let t_end = seconds + 1.0;
        let ego_v_max = p
            .fast_speed_mps
            .map_or(p.ego_speed_mps.1, |f| f.1.max(p.ego_speed_mps.1));
        let s_ego0 = 400.0;
        let length = s_ego0 + ego_v_max * t_end + 700.0;
        let heading0 = rng.random_range(-0.6..0.6);
        let origin = Vector2::new(
            rng.random_range(-2000.0..2000.0),
            rng.random_range(-2000.0..2000.0),
        );
        let mut pieces = Vec::new();
        let mut acc = 0.0;
        while acc < length + 400.0 {
            let straight = rng.random_range(150.0..500.0);
            pieces.push(Curve::straight(straight));
            acc += straight;
            if p.curved {
                let r: f64 = rng.random_range(if scenario == Scenario::Highway {
                    900.0..2500.0
                } else {
                    400.0..900.0
                });
                let arc = rng.random_range(150.0..450.0);
                let sign = if rng.random_bool(0.5) { 1.0 } else { -1.0 };
                // Curvature eases in and out (no lateral-acceleration steps).
                let blend = if scenario == Scenario::Highway {
                    100.0
                } else {
                    60.0
                };
                let k = sign / r;
                pieces.push(Curve::Blend {
                    length_m: blend,
                    from_inv_m: 0.0,
                    to_inv_m: k,
                });
                pieces.push(Curve::Arc {
                    length_m: arc,
                    curvature_inv_m: k,
                });
                pieces.push(Curve::Blend {
                    length_m: blend,
                    from_inv_m: k,
                    to_inv_m: 0.0,
                });
                acc += arc + 2.0 * blend;
            }
        }
        let path = Arc::new(Path::new(origin, heading0, &pieces));
        let w = p.lane_width_m;
        let lane_d = |i: usize| -(p.median_half_m + w * (i as f64 + 0.5));
        let road_edge =
            p.median_half_m + w * p.lanes_per_dir as f64 + if p.parked { 2.6 } else { 1.0 };
        let mut obstacles = Vec::new();
        let cross: Vec<f64> = match p.cross_every_m {
            Some(every) => {
                let mut v = Vec::new();
                let mut s = 80.0 + rng.random_range(0.0..every);
                while s < length + 200.0 {
                    v.push(s);
                    s += every * rng.random_range(0.9..1.1);
                }
                v
            }
            None => Vec::new(),
        };
        // Arc length where the urban part ends (mixed drives).
        let urban_end_s = if p.urban_fraction >= 1.0 {
            f64::INFINITY
        } else {
            s_ego0 + p.ego_speed_mps.1 * 0.75 * t_end * p.urban_fraction
        };
        let cross: Vec<f64> = cross.into_iter().filter(|&c| c < urban_end_s).collect();
        let near_cross = |s: f64, half: f64| cross.iter().any(|&c| (s - c).abs() < half);
        // Straight boxes laid along the road (segments follow the curvature).
        let lay = |kind: ObstacleKind,
                   d: f64,
                   seg: f64,
                   width: f64,
                   z: (f64, f64),
                   gap_half: f64,
                   range: (f64, f64),
                   obstacles: &mut Vec<Obstacle>| {
            let mut s = range.0.max(-200.0);
            while s < range.1.min(length + 200.0) {
                if !near_cross(s + seg / 2.0, gap_half) {
                    let a = path.point(s, d);
                    let b = path.point(s + seg, d);
                    let c = (a + b) / 2.0;
                    let yaw = (b - a).y.atan2((b - a).x);
                    obstacles.push(Obstacle {
                        kind,
                        center_xy_m: c,
                        yaw_rad: yaw,
                        length_m: (b - a).norm(),
                        width_m: width,
                        z_min_m: z.0,
                        z_max_m: z.1,
                    });
                }
                s += seg;
            }
        };
        let street_gap = p.median_half_m + w * p.lanes_per_dir as f64 + 6.0;
        let full = (f64::NEG_INFINITY, f64::INFINITY);
        let (urban_range, fast_range) = match scenario {
            Scenario::Highway => (None, Some(full)),
            Scenario::Urban => (Some(full), None),
            Scenario::Mixed => (
                Some((f64::NEG_INFINITY, urban_end_s)),
                Some((urban_end_s, f64::INFINITY)),
            ),
        };
        if let Some(range) = fast_range {
            let rail = road_edge.min(p.median_half_m + w * p.lanes_per_dir as f64 + 1.0);
            lay(
                ObstacleKind::GuardRail,
                rail,
                8.0,
                0.15,
                (0.3, 0.8),
                0.0,
                range,
                &mut obstacles,
            );
            lay(
                ObstacleKind::GuardRail,
                -rail,
                8.0,
                0.15,
                (0.3, 0.8),
                0.0,
                range,
                &mut obstacles,
            );
            lay(
                ObstacleKind::Barrier,
                0.0,
                10.0,
                0.5,
                (0.0, 0.9),
                0.0,
                range,
                &mut obstacles,
            );
            // Noise walls on some 300 m stretches, further out; elsewhere
            // open land with trees (diffuse static clutter out to 200 m).
            for side in [-1.0, 1.0] {
                let d = side * (road_edge + rng.random_range(8.0..20.0));
                let mut s0 = range.0.max(-300.0);
                while s0 < range.1.min(length + 300.0) {
                    let s1 = (s0 + 300.0).min(range.1);
                    if rng.random_bool(0.4) {
                        lay(
                            ObstacleKind::Wall,
                            d,
                            12.0,
                            0.3,
                            (0.0, 4.0),
                            0.0,
                            (s0, s1),
                            &mut obstacles,
                        );
                    } else {
                        let n_trees = rng.random_range(30..70);
                        for _ in 0..n_trees {
                            let s_t = rng.random_range(s0..s1);
                            let d_t = side * (road_edge + rng.random_range(12.0..200.0));
                            obstacles.push(Obstacle {
                                kind: ObstacleKind::Tree,
                                center_xy_m: path.point(s_t, d_t),
                                yaw_rad: rng.random_range(0.0..std::f64::consts::PI),
                                length_m: rng.random_range(1.5..4.0),
                                width_m: rng.random_range(1.5..4.0),
                                z_min_m: 0.0,
                                z_max_m: rng.random_range(4.0..12.0),
                            });
                        }
                    }
                    s0 = s1;
                }
            }
        }
        if let Some(range) = urban_range {
            // Kerbside building fronts with gaps at cross streets.
            for side in [-1.0, 1.0] {
                let d = side * (road_edge + rng.random_range(4.0..7.0));
                lay(
                    ObstacleKind::Building,
                    d,
                    15.0,
                    8.0,
                    (0.0, 12.0),
                    street_gap,
                    range,
                    &mut obstacles,
                );
            }
            if p.median_half_m > 0.0 {
                lay(
                    ObstacleKind::Barrier,
                    0.0,
                    10.0,
                    0.3,
                    (0.0, 0.2),
                    street_gap,
                    range,
                    &mut obstacles,
                );
            }
        }
        // Poles and signs.
        let pole_every = if scenario == Scenario::Highway {
            50.0
        } else {
            25.0
        };
        let mut s = -150.0;
        while s < length + 150.0 {
            for side in [-1.0, 1.0] {
                if near_cross(s, street_gap) {
                    continue;
                }
                let d = side * (road_edge + 0.8);
                let c = path.point(s + rng.random_range(-2.0..2.0), d);
                obstacles.push(Obstacle {
                    kind: ObstacleKind::Pole,
                    center_xy_m: c,
                    yaw_rad: 0.0,
                    length_m: 0.3,
                    width_m: 0.3,
                    z_min_m: 0.0,
                    z_max_m: rng.random_range(6.0..10.0),
                });
                if rng.random_bool(0.06) {
                    let (_, h, _) = path.frame_at(s);
                    let c = path.point(s, d + side * 1.5);
                    obstacles.push(Obstacle {
                        kind: ObstacleKind::Sign,
                        center_xy_m: c,
                        yaw_rad: h + std::f64::consts::FRAC_PI_2,
                        length_m: 2.5,
                        width_m: 0.15,
                        z_min_m: 1.8,
                        z_max_m: 3.8,
                    });
                }
            }
            s += pole_every;
        }
        // Cross streets: corner poles and further building fronts along them.
        for &c in &cross {
            let (_, h, _) = path.frame_at(c);
            for side in [-1.0, 1.0] {
                for along in [-1.0, 1.0] {
                    let base = path.point(c + along * (street_gap - 1.0), side * (road_edge + 0.5));
                    obstacles.push(Obstacle {
                        kind: ObstacleKind::Pole,
                        center_xy_m: base,
                        yaw_rad: 0.0,
                        length_m: 0.35,
                        width_m: 0.35,
                        z_min_m: 0.0,
                        z_max_m: 7.0,
                    });
                    // A building front along the cross street.
                    let n = Vector2::new(-h.sin(), h.cos()) * side;
                    let t = Vector2::new(h.cos(), h.sin()) * along;
                    let centre =
                        path.point(c, 0.0) + n * (road_edge + 40.0) + t * (street_gap + 4.0);
                    obstacles.push(Obstacle {
                        kind: ObstacleKind::Building,
                        center_xy_m: centre,
                        yaw_rad: h + std::f64::consts::FRAC_PI_2,
                        length_m: 60.0,
                        width_m: 8.0,
                        z_min_m: 0.0,
                        z_max_m: 10.0,
                    });
                }
            }
        }

        // The ego, in the rightmost-but-one lane on a highway, else lane 0.
        let ego_lane = if p.lanes_per_dir >= 3 { 1 } else { 0 };
        let ego_speed = if p.ego_stops {
            let stops: Vec<f64> = cross
                .iter()
                .enumerate()
                .filter(|(i, _)| i % 2 == 0)
                .map(|(_, &c)| c - street_gap - 2.0)
                .collect();
            let (v0, mut steps, t_last) =
                stopping_speed(&mut rng, s_ego0, &stops, p.ego_speed_mps, t_end);
            if let Some(fast) = p.fast_speed_mps {
                // Leave the town: speed up onto the expressway, then wander.
                let t_go = t_last.max(t_end * p.urban_fraction) + 1.0;
                let v1 = rng.random_range(fast.0..fast.1);
                steps.push((t_go, 10.0, v1));
                let v2 = rng.random_range(fast.0..fast.1);
                steps.push((t_go + 10.0 + rng.random_range(3.0..8.0), 8.0, v2));
            }
            SmoothProfile::new(v0, 0.0, &steps)
        } else {
            let v0 = rng.random_range(p.ego_speed_mps.0..p.ego_speed_mps.1);
            wandering_speed(&mut rng, v0, p.ego_speed_mps, t_end, 8.0)
        };
        let ego = Trajectory {
            path: path.clone(),
            s0_m: s_ego0,
            speed: ego_speed,
            lateral: SmoothProfile::constant(lane_d(ego_lane), 0.0),
            reverse: false,
        };

        // Traffic candidates, then conflict removal.
        let mut candidates: Vec<Vehicle> = Vec::new();
        let mut new_vehicle = |rng: &mut ChaCha8Rng, truck: bool, trajectory: Trajectory| {
            let (class, (l, wd, h)) = if truck {
                (VehicleClass::Truck, truck_dims(rng))
            } else {
                (VehicleClass::Car, car_dims(rng))
            };
            Vehicle {
                uuid: rng::uuid_v4(&mut uuid_rng),
                class,
                length_m: l,
                width_m: wd,
                height_m: h,
                trajectory,
                radar_gain: rng.random_range(1.5..4.0) * if truck { 2.5 } else { 1.0 },
                lidar_intensity: rng.random_range(10.0..90.0),
            }
        };
        // Lane speeds: each lane shares a base speed so followers keep gaps.
        let lane_speed: Vec<f64> = (0..p.lanes_per_dir * 2)
            .map(|i| {
                let lane = i % p.lanes_per_dir;
                // Lane 0 is next to the median (fastest), the last lane the kerb lane.
                let frac = 1.0 - (lane as f64 + 0.5) / p.lanes_per_dir as f64;
                let (lo, hi) = p.traffic_speed_mps;
                lo + (hi - lo) * (0.15 + 0.7 * frac) + rng.random_range(-1.5..1.5)
            })
            .collect();
        if scenario == Scenario::Highway {
            // Followers of the ego's own lane at a steady gap (same speed
            // profile, like adaptive cruise): one ahead (seen across the
            // scan's azimuth-0 seam) and one behind.
            for gap in [rng.random_range(35.0..60.0), -rng.random_range(30.0..50.0)] {
                let tr = Trajectory {
                    path: path.clone(),
                    s0_m: s_ego0 + gap,
                    speed: ego.speed.clone(),
                    lateral: SmoothProfile::constant(lane_d(ego_lane), 0.0),
                    reverse: false,
                };
                candidates.push(new_vehicle(&mut rng, false, tr));
            }
        }
        for dir in 0..2 {
            let reverse = dir == 1;
            for lane in 0..p.lanes_per_dir {
                let v_lane = lane_speed[dir * p.lanes_per_dir + lane];
                let d_mag = p.median_half_m + w * (lane as f64 + 0.5);
                let d = if reverse { d_mag } else { -d_mag };
                // Spawn the stream wherever a vehicle could meet the ego
                // during the drive (the path continues straight beyond its
                // ends): ahead for oncoming traffic, behind for faster traffic.
                let (v_lo, v_hi) = p.traffic_speed_mps;
                let (s_lo, s_hi) = if reverse {
                    (
                        s_ego0 - 600.0,
                        s_ego0 + (ego_v_max + v_hi + 2.0) * t_end + 600.0,
                    )
                } else {
                    let e_lo = if p.ego_stops { 0.0 } else { p.ego_speed_mps.0 };
                    (
                        s_ego0 - (v_hi + 2.0 - e_lo).max(0.0) * t_end - 600.0,
                        s_ego0 + (ego_v_max - v_lo + 2.0).max(0.0) * t_end + 600.0,
                    )
                };
                let mut s = s_lo + rng.random_range(0.0..p.traffic_gap_m.1);
                while s < s_hi {
                    let truck = rng.random_bool(
                        p.truck_fraction
                            * if lane + 2 >= p.lanes_per_dir {
                                1.5
                            } else {
                                0.2
                            },
                    );
                    let v0 = (v_lane + rng.random_range(-0.8..0.8)).max(1.0);
                    let speed = wandering_speed(&mut rng, v0, (v0 - 1.0, v0 + 1.0), t_end, 10.0);
                    let mut lateral = SmoothProfile::constant(d, 0.0);
                    if p.lane_changes && !reverse && p.lanes_per_dir > 1 && rng.random_bool(0.35) {
                        let to_lane = if lane == 0 {
                            1
                        } else if lane + 1 == p.lanes_per_dir {
                            lane - 1
                        } else if rng.random_bool(0.5) {
                            lane + 1
                        } else {
                            lane - 1
                        };
                        let t_lc = rng.random_range(2.0..t_end.max(3.0));
                        lateral = SmoothProfile::new(
                            d,
                            0.0,
                            &[(t_lc, rng.random_range(3.5..6.0), lane_d(to_lane))],
                        );
                    }
                    let tr = Trajectory {
                        path: path.clone(),
                        s0_m: s,
                        speed,
                        lateral,
                        reverse,
                    };
                    candidates.push(new_vehicle(&mut rng, truck, tr));
                    s += rng.random_range(p.traffic_gap_m.0..p.traffic_gap_m.1);
                }
            }
        }
        // Parked cars along the curbs.
        if p.parked {
            let d_park = p.median_half_m + w * p.lanes_per_dir as f64 + 1.2;
            for side in [-1.0, 1.0] {
                let mut s = -100.0;
                while s < length + 100.0 {
                    if s < urban_end_s && !near_cross(s, street_gap + 4.0) && rng.random_bool(0.75)
                    {
                        let tr = Trajectory {
                            path: path.clone(),
                            s0_m: s,
                            speed: SmoothProfile::constant(0.0, 0.0),
                            lateral: SmoothProfile::constant(
                                side * d_park + rng.random_range(-0.2..0.2),
                                0.0,
                            ),
                            reverse: side > 0.0,
                        };
                        candidates.push(new_vehicle(&mut rng, false, tr));
                    }
                    s += rng.random_range(6.5..9.0);
                }
            }
        }
        // Crossing and turning traffic on cross streets.
        for &c in &cross {
            let (_, h, _) = path.frame_at(c);
            for k in 0..rng.random_range(1..4) {
                let from_right = rng.random_bool(0.5);
                let v = rng.random_range(p.cross_speed_mps.0..p.cross_speed_mps.1);
                let side = if from_right { -1.0 } else { 1.0 };
                // Cross-street lane: drive on the right of the cross street.
                let s_lane = c + if from_right { 1.75 } else { -1.75 };
                let d_start = side * 120.0;
                let start = path.point(s_lane, d_start);
                let heading = h + if from_right {
                    std::f64::consts::FRAC_PI_2
                } else {
                    -std::f64::consts::FRAC_PI_2
                };
                let turn = rng.random_range(0..3); // 0 straight, 1 right turn, 2 left turn
                let lane0 = -lane_d(0);
                // Arrive at the intersection at a random time.
                let t_arrive = rng.random_range(0.0..t_end) + k as f64 * 3.0;
                let tr = if turn == 0 {
                    Trajectory {
                        path: Arc::new(Path::straight(start, heading, 600.0)),
                        s0_m: 120.0 - v * t_arrive,
                        speed: SmoothProfile::constant(v, 0.0),
                        lateral: SmoothProfile::constant(0.0, 0.0),
                        reverse: false,
                    }
                } else {
                    // Right turns are tight (18 m, apex radius 5.7 m, 4 m/s),
                    // left turns wider (28 m, apex radius 8.9 m, 5 m/s).
                    let right = turn == 1;
                    let (len, v_turn) = if right { (18.0, 4.0) } else { (28.0, 5.0) };
                    let sign = if right { -1.0 } else { 1.0 };
                    // A side's turn is symmetric, so its displacement is D along and D across.
                    let shape = Path::new(
                        Vector2::zeros(),
                        0.0,
                        &[Curve::Turn {
                            length_m: len,
                            angle_rad: sign * std::f64::consts::FRAC_PI_2,
                        }],
                    );
                    let disp = shape.frame_at(len).0.x;
                    let straight = if right {
                        120.0 - lane0 - disp
                    } else {
                        120.0 + lane0 - disp
                    };
                    let path = Path::new(
                        start,
                        heading,
                        &[
                            Curve::straight(straight),
                            Curve::Turn {
                                length_m: len,
                                angle_rad: sign * std::f64::consts::FRAC_PI_2,
                            },
                            Curve::straight(400.0),
                        ],
                    );
                    let v = v.max(v_turn + 2.0);
                    // Mean deceleration ≤ 1.5 m/s², acceleration ≤ 1.2 m/s² (peaks 1.875x).
                    let t_dec = ((v - v_turn) / 1.5).max(3.0);
                    let t_acc = ((v - v_turn) / 1.2).max(4.0);
                    let t_turn = t_arrive.max(t_dec + 0.5);
                    let speed = SmoothProfile::new(
                        v,
                        0.0,
                        &[
                            (t_turn - t_dec, t_dec, v_turn),
                            (t_turn + len / v_turn, t_acc, v),
                        ],
                    );
                    Trajectory {
                        path: Arc::new(path),
                        s0_m: straight - speed.integral(t_turn),
                        speed,
                        lateral: SmoothProfile::constant(0.0, 0.0),
                        reverse: false,
                    }
                };
                let truck = rng.random_bool(p.truck_fraction);
                candidates.push(new_vehicle(&mut rng, truck, tr));
            }
        }
        // Drop every vehicle that would overlap the ego or an already kept
        // vehicle at any time (sampled every 0.25 s).
        let times: Vec<f64> = (0..=((t_end + 1.0) / 0.25) as usize)
            .map(|i| i as f64 * 0.25 - 0.5)
            .collect();
        let ego_states: Vec<PlanarState> = times.iter().map(|&t| ego.state(t)).collect();
        let ego_dims = (4.9, 2.0);
        let mut kept: Vec<(Vehicle, Vec<PlanarState>)> = Vec::new();
        for v in candidates {
            let states: Vec<PlanarState> = times.iter().map(|&t| v.state(t)).collect();
            // Cheap reject: never within 600 m of the ego → irrelevant.
            let relevant = states
                .iter()
                .zip(&ego_states)
                .any(|(a, e)| (a.xy_m - e.xy_m).norm() < 600.0);
            if !relevant {
                continue;
            }
            let conflict_ego = states.iter().zip(&ego_states).any(|(a, e)| {
                boxes_conflict((a, v.length_m, v.width_m), (e, ego_dims.0, ego_dims.1))
            });
            if conflict_ego {
                continue;
            }
            // Parked cars are laid out without overlap (spacing > length).
            let parked = v.is_parked();
            let conflict = kept.iter().any(|(k, ks)| {
                !(parked && k.is_parked())
                    && states.iter().zip(ks).any(|(a, b)| {
                        (a.xy_m - b.xy_m).norm() < 25.0
                            && boxes_conflict(
                                (a, v.length_m, v.width_m),
                                (b, k.length_m, k.width_m),
                            )
                    })
            });
            if !conflict {
                kept.push((v, states));
            }
        }
        let vehicles = kept.into_iter().map(|(v, _)| v).collect();
        World {
            scenario,
            obstacles,
            vehicles,
            ego,
        }
    }
}
