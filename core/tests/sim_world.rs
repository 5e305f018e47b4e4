//! The simulated worlds: speeds in the scenario ranges, realistic vehicle
//! sizes, smooth (jerk-bounded) trajectories, no overlapping vehicles.

use radlab_core::sim::Scenario;
use radlab_core::sim::traj::Trajectory;
use radlab_core::sim::world::{VehicleClass, World};

/// Max |jerk| (longitudinal and lateral, m/s³) and max |acceleration| over
/// [t0, t1], from the analytic states sampled every 10 ms.
fn jerk_and_accel(tr: &Trajectory, t0: f64, t1: f64) -> (f64, f64) {
    let dt = 0.01;
    let n = ((t1 - t0) / dt) as usize;
    let v: Vec<nalgebra::Vector2<f64>> = (0..=n)
        .map(|i| tr.state(t0 + i as f64 * dt).v_xy_mps)
        .collect();
    let a: Vec<nalgebra::Vector2<f64>> = v.windows(2).map(|w| (w[1] - w[0]) / dt).collect();
    let j = a
        .windows(2)
        .map(|w| ((w[1] - w[0]) / dt).norm())
        .fold(0.0, f64::max);
    let amax = a.iter().map(|x| x.norm()).fold(0.0, f64::max);
    (j, amax)
}

#[test]
fn scenarios_have_the_requested_speeds_and_sizes() {
    for (scenario, ego_range, traffic_max) in [
        (Scenario::Highway, (25.0, 30.0), 35.5),
        (Scenario::Urban, (0.0, 12.0), 15.5),
        (Scenario::Mixed, (0.0, 27.0), 25.5),
    ] {
        let w = World::build(scenario, 60.0, 3);
        let ego_speeds: Vec<f64> = (0..600)
            .map(|i| w.ego.speed.value(i as f64 * 0.1))
            .collect();
        let (lo, hi) = ego_speeds
            .iter()
            .fold((f64::MAX, f64::MIN), |a, &v| (a.0.min(v), a.1.max(v)));
        eprintln!(
            "{scenario}: ego speed {lo:.1}..{hi:.1} m/s, {} vehicles, {} static obstacles",
            w.vehicles.len(),
            w.obstacles.len()
        );
        assert!(
            lo >= ego_range.0 - 1e-9 && hi <= ego_range.1 + 1e-9,
            "{scenario} ego {lo}..{hi}"
        );
        if scenario != Scenario::Highway {
            assert!(lo < 0.05, "{scenario}: the ego stops");
        }
        let mut both_directions = (false, false);
        let mut trucks = 0;
        for v in &w.vehicles {
            match v.class {
                VehicleClass::Car => assert!(
                    (3.5..=6.5).contains(&v.length_m)
                        && (1.6..=2.3).contains(&v.width_m)
                        && (1.3..=2.7).contains(&v.height_m)
                ),
                VehicleClass::Truck => {
                    trucks += 1;
                    assert!(
                        (7.0..=17.0).contains(&v.length_m)
                            && (2.3..=2.7).contains(&v.width_m)
                            && (2.9..=4.2).contains(&v.height_m)
                    )
                }
            }
            for i in 0..60 {
                let st = v.state(i as f64);
                let speed = st.v_xy_mps.norm();
                assert!(speed <= traffic_max, "{scenario}: vehicle at {speed} m/s");
                if speed > 1.0 {
                    let dir = nalgebra::Vector2::new(st.yaw_rad.cos(), st.yaw_rad.sin());
                    // Vehicles drive forwards.
                    assert!(st.v_xy_mps.dot(&dir) > 0.9 * speed);
                    let e = w.ego.state(i as f64);
                    if e.v_xy_mps.norm() > 1.0 {
                        let c = st.v_xy_mps.dot(&e.v_xy_mps) / (speed * e.v_xy_mps.norm());
                        if c > 0.9 {
                            both_directions.0 = true;
                        }
                        if c < -0.9 {
                            both_directions.1 = true;
                        }
                    }
                }
            }
        }
        assert!(
            both_directions.0 && both_directions.1,
            "{scenario}: traffic in both directions"
        );
        if scenario == Scenario::Highway {
            assert!(trucks >= 3, "trucks on the highway: {trucks}");
            assert!(
                w.vehicles.iter().any(|v| {
                    (0..60).any(|i| {
                        (v.trajectory.lateral.value(i as f64)
                            - v.trajectory.lateral.value(i as f64 + 1.0))
                        .abs()
                            > 0.3
                    })
                }),
                "lane changes"
            );
        }
    }
}

#[test]
fn trajectories_are_smooth_in_acceleration() {
    for scenario in [Scenario::Highway, Scenario::Urban, Scenario::Mixed] {
        let w = World::build(scenario, 30.0, 4);
        let (j, a) = jerk_and_accel(&w.ego, 0.0, 30.0);
        eprintln!("{scenario}: ego max jerk {j:.2} m/s^3, max accel {a:.2} m/s^2");
        assert!(j < 4.0 && a < 4.0, "{scenario} ego jerk {j} accel {a}");
        let mut worst = (0.0f64, 0.0f64);
        for v in &w.vehicles {
            let (j, a) = jerk_and_accel(&v.trajectory, 0.0, 30.0);
            worst = (worst.0.max(j), worst.1.max(a));
        }
        eprintln!(
            "{scenario}: traffic max jerk {:.2} m/s^3, max accel {:.2} m/s^2",
            worst.0, worst.1
        );
        assert!(
            worst.0 < 8.0 && worst.1 < 5.0,
            "{scenario} traffic {worst:?}"
        );
    }
}

#[test]
fn vehicles_never_overlap() {
    for scenario in [Scenario::Highway, Scenario::Urban] {
        let w = World::build(scenario, 20.0, 5);
        for t in (0..80).map(|i| i as f64 * 0.25) {
            let states: Vec<_> = w
                .vehicles
                .iter()
                .map(|v| (v.state(t), v.length_m, v.width_m))
                .collect();
            for (i, a) in states.iter().enumerate() {
                for b in &states[i + 1..] {
                    let d = (a.0.xy_m - b.0.xy_m).norm();
                    // Discs inscribed in the footprints must not overlap.
                    assert!(
                        d > (a.2 + b.2) / 2.0,
                        "{scenario}: vehicles {d} m apart at t = {t}"
                    );
                }
            }
        }
    }
}
