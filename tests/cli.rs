//! `radlab simulate` and `radlab demo` over the real binary.

use crate::common;

use common::{Env, stderr_of, stdout_json};

#[test]
fn simulate_writes_a_boreas_rt_sequence_and_refuses_to_overwrite() {
    let env = Env::new();
    let out_dir = env.path().join("drives");
    let args = [
        "simulate",
        "--out",
        out_dir.to_str().unwrap(),
        "--scenario",
        "urban",
        "--seconds",
        "1.5",
        "--seed",
        "4",
        "--tiny-lidar",
    ];
    let out = env.run(&args);
    assert!(out.status.success(), "{}", stderr_of(&out));
    let path = std::path::PathBuf::from(stdout_json(&out)["path"].as_str().unwrap());
    for p in [
        "calib/T_applanix_lidar.txt",
        "calib/T_radar_lidar.txt",
        "calib/misc_calibrations.yaml",
        "applanix/radar_poses.csv",
        "applanix/lidar_poses.csv",
        "applanix/gps_post_process.csv",
        "groundtruth/radar_boxes.json",
        "groundtruth/radar_boxes_nearest_lidar.json",
    ] {
        assert!(path.join(p).is_file(), "missing {p}");
    }
    for d in ["radar", "lidar", "labels_detection"] {
        assert!(
            std::fs::read_dir(path.join(d)).unwrap().count() > 0,
            "{d}/ is empty"
        );
    }
    assert_eq!(
        std::fs::read_dir(path.join("detections")).unwrap().count(),
        12,
        "12 detector views"
    );
    // No stray temporary files.
    let partial = walk(&path)
        .into_iter()
        .filter(|p| p.extension().is_some_and(|e| e == "partial"))
        .count();
    assert_eq!(partial, 0);
    let again = env.run(&args);
    assert!(!again.status.success());
    assert!(
        stderr_of(&again).contains("already exists"),
        "{}",
        stderr_of(&again)
    );
    let bad = env.run(&[
        "simulate",
        "--out",
        out_dir.to_str().unwrap(),
        "--scenario",
        "moon",
    ]);
    assert!(!bad.status.success());
    assert!(
        stderr_of(&bad).contains("--scenario"),
        "{}",
        stderr_of(&bad)
    );
    // An unknown weather names the flag and the known values.
    for cmd in [
        &["simulate", "--out", out_dir.to_str().unwrap()][..],
        &["demo", "--no-serve"],
    ] {
        let bad = env.run(&[cmd, &["--weather", "rain"][..]].concat());
        assert!(!bad.status.success());
        let err = stderr_of(&bad);
        assert!(
            err.contains("--weather") && err.contains("rain") && err.contains("clear, fog or dust"),
            "{err}"
        );
    }
}

fn walk(dir: &std::path::Path) -> Vec<std::path::PathBuf> {
    let mut out = Vec::new();
    for e in std::fs::read_dir(dir).unwrap() {
        let p = e.unwrap().path();
        if p.is_dir() {
            out.extend(walk(&p));
        } else {
            out.push(p);
        }
    }
    out
}

#[test]
fn demo_prepares_a_reviewable_drive_and_is_repeatable() {
    let env = Env::new();
    let out = env.run(&["demo", "--no-serve", "--seconds", "2"]);
    assert!(out.status.success(), "{}", stderr_of(&out));
    let v = stdout_json(&out);
    let sid = v["sequence_id"].as_i64().unwrap();
    assert!(
        v["url"]
            .as_str()
            .unwrap()
            .ends_with(&format!("#/sequences/{sid}/scans/0"))
    );
    assert!(v["evaluation_url"].is_string());
    let versions = env.run(&["versions", &sid.to_string()]);
    let kinds: Vec<String> = String::from_utf8_lossy(&versions.stdout)
        .lines()
        .map(|l| {
            serde_json::from_str::<serde_json::Value>(l).unwrap()["kind"]
                .as_str()
                .unwrap()
                .to_string()
        })
        .collect();
    assert_eq!(
        kinds,
        [
            "lidar-reference",
            "lidar-fused",
            "lidar-tracks",
            "lidar-refined",
            "radar",
            "radar",
            "radar",
            "predictions"
        ],
        "fused, tracked, refined, transferred, with Doppler; then the truth and the baseline"
    );
    // The evaluation of the pipeline's radar labels ran and scored them.
    assert!(stderr_of(&out).contains("MOTA"), "{}", stderr_of(&out));
    // A second demo reuses the drive and the sequence.
    let again = env.run(&["demo", "--no-serve", "--seconds", "2"]);
    assert!(again.status.success(), "{}", stderr_of(&again));
    assert_eq!(stdout_json(&again)["sequence_id"], sid);
    assert!(stderr_of(&again).contains("reusing"));
}

/// Issue 15: in fog the lidar pipeline misses the far vehicles the radar
/// still shows, and the demo's review queue (computed for the pipeline's
/// radar labels) puts radar_only items on most of the moving ones.
#[test]
fn demo_in_fog_queues_the_vehicles_the_lidar_missed() {
    type Json = serde_json::Value;
    let env = Env::new();
    let out = env.run(&["demo", "--no-serve", "--seconds", "12", "--weather", "fog"]);
    assert!(out.status.success(), "{}", stderr_of(&out));
    let err = stderr_of(&out);
    assert!(err.contains("fog weather"), "{err}");
    // "review queue of label version V: {...}"
    let version: i64 = err
        .lines()
        .find_map(|l| l.strip_prefix("review queue of label version "))
        .and_then(|l| l.split(':').next())
        .and_then(|v| v.parse().ok())
        .unwrap_or_else(|| panic!("no review queue line: {err}"));
    let labels = env.path().join("labels.json");
    let out = labels.to_str().unwrap();
    env.run_json(&["export", &version.to_string(), "--out", out]);
    let read = |p: &std::path::Path| -> Json {
        serde_json::from_slice(&std::fs::read(p).unwrap()).unwrap()
    };
    let labels = read(&labels);
    let truth = read(
        &env.path()
            .join("radlab-data/demo/seed7-12s-fog/boreas-sim-2024-12-03-15-25")
            .join("groundtruth/radar_boxes.json"),
    );
    let queue = env.run(&["review-queue", &version.to_string(), "--kind", "radar_only"]);
    assert!(queue.status.success(), "{}", stderr_of(&queue));
    let items: Vec<Json> = String::from_utf8_lossy(&queue.stdout)
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    let f = |v: &Json, k: &str| v[k].as_f64().unwrap();
    let near = |a: &Json, b: &Json| (f(a, "x") - f(b, "x")).hypot(f(a, "y") - f(b, "y")) < 2.5;
    let labelled = |t: &Json| -> Vec<Json> {
        let scans = labels["scans"].as_array().unwrap();
        let scan = scans.iter().find(|s| s["timestamp_us"] == *t);
        scan.map(|s| s["boxes"].as_array().unwrap().clone())
            .unwrap_or_default()
    };
    // Per moving vehicle (>= 2 m/s): its truth boxes within 60 m that no
    // pipeline box covers, and on how many of those a radar_only item is.
    let mut missed: std::collections::BTreeMap<String, (usize, usize)> = Default::default();
    for scan in truth["scans"].as_array().unwrap() {
        let t = &scan["timestamp_us"];
        let ours = labelled(t);
        let queued: Vec<&Json> = items.iter().filter(|i| i["timestamp_us"] == *t).collect();
        for b in scan["boxes"].as_array().unwrap() {
            let moving = f(b, "vx").hypot(f(b, "vy")) >= 2.0;
            if !moving || f(b, "x").hypot(f(b, "y")) >= 60.0 || ours.iter().any(|o| near(o, b)) {
                continue;
            }
            let id = b["track_id"].as_str().unwrap().to_string();
            let m = missed.entry(id).or_default();
            m.0 += 1;
            m.1 += usize::from(queued.iter().any(|i| near(i, b)));
        }
    }
    // Vehicles missed in 3 or more scans (a fleeting miss at the 60 m edge
    // is not what a reviewer has to add; the proposals, too, need a
    // vehicle seen in 3 scans).
    let long: Vec<(usize, usize)> = missed.values().copied().filter(|m| m.0 >= 3).collect();
    let found = long.iter().filter(|m| m.1 > 0).count();
    eprintln!(
        "fog: {} moving vehicles lack pipeline boxes within 60 m, {} of them in >= 3 scans, {found} of those with a radar_only item; {} radar_only items",
        missed.len(),
        long.len(),
        items.len()
    );
    assert!(
        long.len() >= 5,
        "fog should make the pipeline miss vehicles"
    );
    assert!(found * 3 >= long.len() * 2, "{found} of {}", long.len());
}
