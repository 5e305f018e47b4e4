//! Ground truth: lidar-frame boxes at lidar frame times (Boreas labels),
//! radar-frame boxes at the azimuth-crossing time t* (the paper's transfer,
//! computed from the true trajectories), and the nearest-lidar-frame
//! transfer for comparison.

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};

use super::cast;
use super::frames::Rig;
use super::radar::{self, NUM_AZIMUTHS};
use super::traj::wrap_pi;
use super::world::{Vehicle, World};
use crate::boreas::labels::BoreasLabel;
use crate::labels::LabelBox;

/// Boxes farther than this from the radar (centre, m) are not labelled.
pub const RADAR_LABEL_RANGE_M: f64 = 100.0;
/// Lidar labels cover a ±75 m square around the lidar (Boreas convention).
pub const LIDAR_LABEL_HALF_SQUARE_M: f64 = 75.0;
/// `labels_detection` keeps boxes with at least this many lidar points.
pub const MIN_LABEL_POINTS: u32 = 25;

/// Pose (centre of the box, z up) and velocity of a vehicle in ENU.
pub fn vehicle_pose_enu(v: &Vehicle, t_s: f64) -> (Isometry3<f64>, Vector3<f64>) {
    let st = v.state(t_s);
    let pose = Isometry3::from_parts(
        Translation3::new(st.xy_m.x, st.xy_m.y, v.height_m / 2.0),
        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), st.yaw_rad),
    );
    (pose, Vector3::new(st.v_xy_mps.x, st.v_xy_mps.y, 0.0))
}

/// A vehicle box expressed in a sensor frame.
#[derive(Debug, Clone, Copy)]
pub struct SensorBox {
    pub center: Vector3<f64>,
    /// Length axis in the sensor frame.
    pub axis: Vector3<f64>,
    /// Absolute velocity in the sensor axes.
    pub velocity: Vector3<f64>,
}

/// Box of `v` at `t_s` in the frame whose ENU pose is `t_enu_sensor`.
pub fn box_in_sensor(v: &Vehicle, t_s: f64, t_enu_sensor: &Isometry3<f64>) -> SensorBox {
    let (pose, vel) = vehicle_pose_enu(v, t_s);
    let rel = t_enu_sensor.inverse() * pose;
    SensorBox {
        center: rel.translation.vector,
        axis: rel.rotation * Vector3::x(),
        velocity: t_enu_sensor.rotation.inverse() * vel,
    }
}

/// Boreas label of a lidar-frame box (yaw: length axis = (cos, −sin)).
pub fn to_boreas_label(
    v: &Vehicle,
    b: &SensorBox,
    num_points: Option<u32>,
    score: Option<f64>,
) -> BoreasLabel {
    BoreasLabel {
        uuid: v.uuid.clone(),
        class: v.class.boreas_name().to_string(),
        l: v.length_m,
        w: v.width_m,
        h: v.height_m,
        x: b.center.x,
        y: b.center.y,
        z: b.center.z,
        rotation_z: wrap_pi(-b.axis.y.atan2(b.axis.x)),
        num_points,
        score,
    }
}

/// radlab-json radar box (yaw from +x toward +y of the radar frame).
pub fn to_radar_box(v: &Vehicle, b: &SensorBox, t_us: i64) -> LabelBox {
    LabelBox {
        track_id: Some(v.uuid.clone()),
        class: v.class.boreas_name().to_string(),
        x: b.center.x,
        y: b.center.y,
        z: Some(b.center.z),
        yaw: wrap_pi(b.axis.y.atan2(b.axis.x)),
        l: v.length_m,
        w: v.width_m,
        h: Some(v.height_m),
        vx: Some(b.velocity.x),
        vy: Some(b.velocity.y),
        score: Some(1.0),
        t_us: Some(t_us),
        doppler: None,
        source: None,
        box_id: None,
        keyframe: None,
    }
}

/// Azimuth-crossing time t* of `v` in a scan with row times `row_t_s`
/// (seconds, 400 rows): the mean of the beam times of the rows whose
/// azimuth lies within the box's azimuth extent, with the extent taken at
/// t* itself (fixed-point iteration, starting from the paper's estimate:
/// the mean beam time at the box centre's azimuths at the scan's ends).
/// A box straddling azimuth 0 is seen at the start and at the end of the
/// scan; the part containing the box centre is used.
pub fn crossing_time_s(world: &World, rig: &Rig, v: &Vehicle, row_t_s: &[f64]) -> f64 {
    let step = std::f64::consts::TAU / NUM_AZIMUTHS as f64;
    let azimuth_at = |t: f64| -> (f64, [f64; 4]) {
        let t_enu_radar = rig.t_enu_sensor(&world.ego, t, &rig.t_applanix_radar);
        let b = box_in_sensor(v, t, &t_enu_radar);
        let yaw = b.axis.y.atan2(b.axis.x);
        let c = cast::corners(b.center.xy(), yaw, v.length_m, v.width_m);
        let az_c = b.center.y.atan2(b.center.x);
        let mut rel = [0.0; 4];
        for (k, p) in c.iter().enumerate() {
            rel[k] = wrap_pi(p.y.atan2(p.x) - az_c);
        }
        (az_c.rem_euclid(std::f64::consts::TAU), rel)
    };
    let row_time = |az: f64| -> f64 {
        let k = ((az.rem_euclid(std::f64::consts::TAU) / step) - 0.5)
            .round()
            .clamp(0.0, (NUM_AZIMUTHS - 1) as f64) as usize;
        row_t_s[k]
    };
    let (a0, _) = azimuth_at(row_t_s[0]);
    let (a1, _) = azimuth_at(row_t_s[NUM_AZIMUTHS - 1]);
    let mut t = 0.5 * (row_time(a0) + row_time(a1));
    for _ in 0..4 {
        let (az_c, rel) = azimuth_at(t);
        let lo = rel.iter().cloned().fold(f64::INFINITY, f64::min);
        let hi = rel.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
        let (lo, hi) = if hi - lo > 3.0 {
            (-0.5 * step, 0.5 * step)
        } else {
            (lo, hi)
        };
        // Row k looks at (k + 0.5)·step; rows within [az_c+lo, az_c+hi].
        let k_lo = ((az_c + lo) / step - 0.5).ceil() as i64;
        let k_hi = ((az_c + hi) / step - 0.5).floor() as i64;
        let mut sum = 0.0;
        let mut n = 0usize;
        for k in k_lo..=k_hi {
            if (0..NUM_AZIMUTHS as i64).contains(&k) {
                sum += row_t_s[k as usize];
                n += 1;
            }
        }
        let t_new = if n > 0 {
            sum / n as f64
        } else {
            row_time(az_c)
        };
        if (t_new - t).abs() < 1e-7 {
            t = t_new;
            break;
        }
        t = t_new;
    }
    t
}

/// Vehicles (indices) to label in a radar scan: centre within
/// [`RADAR_LABEL_RANGE_M`] of the radar at the scan timestamp.
pub fn radar_label_candidates(world: &World, rig: &Rig, t_scan_s: f64) -> Vec<usize> {
    let p = rig
        .t_enu_sensor(&world.ego, t_scan_s, &rig.t_applanix_radar)
        .translation
        .vector;
    world
        .vehicles
        .iter()
        .enumerate()
        .filter(|(_, v)| (v.state(t_scan_s).xy_m - p.xy()).norm() < RADAR_LABEL_RANGE_M)
        .map(|(i, _)| i)
        .collect()
}

/// The radar frame's truth boxes of one scan at t* (and the t* used).
pub fn radar_boxes_at_crossing(
    world: &World,
    rig: &Rig,
    row_t_us: &[i64],
    start_us: i64,
) -> Vec<LabelBox> {
    let row_t_s: Vec<f64> = row_t_us
        .iter()
        .map(|&t| (t - start_us) as f64 * 1e-6)
        .collect();
    let t_scan = row_t_s[radar::TIMESTAMP_ROW];
    let mut out = Vec::new();
    for i in radar_label_candidates(world, rig, t_scan) {
        let v = &world.vehicles[i];
        let t_star = crossing_time_s(world, rig, v, &row_t_s);
        let t_enu_radar = rig.t_enu_sensor(&world.ego, t_star, &rig.t_applanix_radar);
        let b = box_in_sensor(v, t_star, &t_enu_radar);
        let t_star_us = start_us + (t_star * 1e6).round() as i64;
        out.push(to_radar_box(v, &b, t_star_us));
    }
    out
}

/// Nearest-lidar-frame transfer: the boxes of lidar frame `t_lidar_us`
/// carried into the radar frame with the static `T_radar_lidar`, ignoring
/// target and ego motion between the two instants (the paper's baseline).
pub fn radar_boxes_nearest_lidar(
    world: &World,
    rig: &Rig,
    t_scan_us: i64,
    t_lidar_us: i64,
    start_us: i64,
) -> Vec<LabelBox> {
    let t_scan = (t_scan_us - start_us) as f64 * 1e-6;
    let t_l = (t_lidar_us - start_us) as f64 * 1e-6;
    let t_enu_lidar = rig.t_enu_sensor(&world.ego, t_l, &rig.t_applanix_lidar);
    let t_radar_lidar = rig.t_applanix_radar.inverse() * rig.t_applanix_lidar;
    let mut out = Vec::new();
    for i in radar_label_candidates(world, rig, t_scan) {
        let v = &world.vehicles[i];
        let bl = box_in_sensor(v, t_l, &t_enu_lidar);
        let b = SensorBox {
            center: (t_radar_lidar * nalgebra::Point3::from(bl.center)).coords,
            axis: t_radar_lidar.rotation * bl.axis,
            velocity: t_radar_lidar.rotation * bl.velocity,
        };
        out.push(to_radar_box(v, &b, t_lidar_us));
    }
    out
}

/// Radar ego velocity (radar frame, forward positive) at `t_s`.
pub fn radar_ego_velocity(world: &World, rig: &Rig, t_s: f64) -> (f64, f64) {
    let s = rig.sensor_state(&world.ego, t_s, &rig.t_applanix_radar);
    let v = s.t_enu_sensor.rotation.inverse() * s.v_enu_mps;
    (v.x, v.y)
}

/// Truth lidar boxes of the frame at `t_mid_s` with their point counts:
/// every vehicle whose centre lies in the ±75 m square (all, even with few
/// points); `labels_detection` applies [`MIN_LABEL_POINTS`] on top.
pub fn lidar_boxes(
    world: &World,
    rig: &Rig,
    t_mid_s: f64,
    counts: &[(u32, u32)],
) -> Vec<(usize, BoreasLabel)> {
    let t_enu_lidar = rig.t_enu_sensor(&world.ego, t_mid_s, &rig.t_applanix_lidar);
    let origin = t_enu_lidar.translation.vector.xy();
    let mut out = Vec::new();
    for (i, v) in world.vehicles.iter().enumerate() {
        if (v.state(t_mid_s).xy_m - origin).norm() > LIDAR_LABEL_HALF_SQUARE_M * 1.5 {
            continue;
        }
        let b = box_in_sensor(v, t_mid_s, &t_enu_lidar);
        if b.center.x.abs() > LIDAR_LABEL_HALF_SQUARE_M
            || b.center.y.abs() > LIDAR_LABEL_HALF_SQUARE_M
        {
            continue;
        }
        let n = counts
            .iter()
            .find(|(j, _)| *j as usize == i)
            .map(|c| c.1)
            .unwrap_or(0);
        out.push((i, to_boreas_label(v, &b, Some(n), None)));
    }
    out
}

#[cfg(test)]
mod tests {
    use std::sync::Arc;

    use nalgebra::Vector2;

    use super::*;
    use crate::sim::Scenario;
    use crate::sim::traj::{Path, SmoothProfile, Trajectory};
    use crate::sim::world::VehicleClass;

    fn world_with(lateral_m: f64, ahead_m: f64, speed: f64) -> World {
        let path = Arc::new(Path::straight(Vector2::zeros(), 0.3, 2000.0));
        let tr = |s0: f64, d: f64, v: f64| Trajectory {
            path: path.clone(),
            s0_m: s0,
            speed: SmoothProfile::constant(v, 0.0),
            lateral: SmoothProfile::constant(d, 0.0),
            reverse: false,
        };
        let v = Vehicle {
            uuid: "v".into(),
            class: VehicleClass::Car,
            length_m: 4.5,
            width_m: 1.9,
            height_m: 1.5,
            trajectory: tr(500.0 + ahead_m, lateral_m, speed),
            radar_gain: 1.0,
            lidar_intensity: 50.0,
        };
        World {
            scenario: Scenario::Highway,
            obstacles: Vec::new(),
            vehicles: vec![v],
            ego: tr(500.0, 0.0, 20.0),
        }
    }

    fn rows(t0: f64) -> Vec<f64> {
        (0..NUM_AZIMUTHS).map(|i| t0 + i as f64 * 625e-6).collect()
    }

    #[test]
    fn crossing_time_is_the_beam_time_at_the_vehicle() {
        let rig = Rig::default();
        // Alongside on the right (radar azimuth ~90°, rows ~100), same speed.
        let w = world_with(-10.0, 0.0, 20.0);
        let t_star = crossing_time_s(&w, &rig, &w.vehicles[0], &rows(1.0));
        let t_radar = rig.t_enu_sensor(&w.ego, t_star, &rig.t_applanix_radar);
        let b = box_in_sensor(&w.vehicles[0], t_star, &t_radar);
        let az = b.center.y.atan2(b.center.x);
        let row = az / (std::f64::consts::TAU / 400.0) - 0.5;
        assert!(b.center.y > 9.0, "vehicle on the right: y = {}", b.center.y);
        assert!(
            ((t_star - 1.0) / 625e-6 - row).abs() < 1.0,
            "t* row {} vs azimuth row {row}",
            (t_star - 1.0) / 625e-6
        );
        // On the left (azimuth ~270°, rows ~300).
        let w = world_with(10.0, 0.0, 20.0);
        let t_star = crossing_time_s(&w, &rig, &w.vehicles[0], &rows(1.0));
        assert!(
            ((t_star - 1.0) / 625e-6 - 299.5).abs() < 3.0,
            "{}",
            (t_star - 1.0) / 625e-6
        );
        // Directly ahead: the box straddles azimuth 0 and is seen at the
        // start or the end of the scan, never at its middle.
        let w = world_with(0.0, 30.0, 20.0);
        let t_star = crossing_time_s(&w, &rig, &w.vehicles[0], &rows(1.0));
        let r = (t_star - 1.0) / 625e-6;
        assert!(!(20.0..380.0).contains(&r), "row {r}");
    }

    #[test]
    fn radar_box_velocity_is_absolute_in_radar_axes() {
        let rig = Rig::default();
        let w = world_with(-10.0, 0.0, 30.0);
        let ts: Vec<i64> = (0..NUM_AZIMUTHS as i64)
            .map(|i| 1_000_000 + i * 625)
            .collect();
        let boxes = radar_boxes_at_crossing(&w, &rig, &ts, 0);
        let b = &boxes[0];
        let (vx, vy) = (b.vx.unwrap(), b.vy.unwrap());
        // 30 m/s forward: radar x forward (misaligned by 0.0393 rad), y right.
        assert!((vx.hypot(vy) - 30.0).abs() < 1e-3 && vx > 29.9, "{vx} {vy}");
        assert!(b.yaw.abs() < 0.05);
        let (ex, _) = radar_ego_velocity(&w, &rig, 1.0);
        assert!((ex - 20.0).abs() < 0.05);
    }
}
