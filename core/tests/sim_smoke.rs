//! Smoke test of the simulator: a short drive of each scenario writes the
//! Boreas-RT layout and readable files.

use radlab_core::boreas::{calib, labels, lidar, poses, radar};
use radlab_core::labels::LabelDocument;
use radlab_core::sim::{MemorySink, Scenario, SimConfig, simulate};

fn run(scenario: Scenario, seconds: f64, tiny: bool) -> (radlab_core::sim::SimSummary, MemorySink) {
    let cfg = SimConfig {
        scenario,
        seconds,
        seed: 7,
        tiny_lidar: tiny,
        ..SimConfig::default()
    };
    let mut sink = MemorySink::default();
    let t = std::time::Instant::now();
    let summary = simulate(&cfg, &mut sink).unwrap();
    eprintln!(
        "{scenario}: {seconds} s simulated in {:.2} s: {summary:?}",
        t.elapsed().as_secs_f64()
    );
    (summary, sink)
}

#[test]
fn every_scenario_writes_a_readable_sequence() {
    for scenario in [Scenario::Highway, Scenario::Urban, Scenario::Mixed] {
        let (summary, sink) = run(scenario, 1.2, true);
        assert_eq!(summary.radar_scans, 4);
        assert!(summary.lidar_frames >= 10);
        assert!(summary.vehicles > 5, "{summary:?}");
        let f = &sink.files;
        for p in [
            "calib/T_applanix_lidar.txt",
            "calib/T_radar_lidar.txt",
            "calib/misc_calibrations.yaml",
            "applanix/lidar_poses.csv",
            "applanix/radar_poses.csv",
            "applanix/gps_post_process.csv",
            "groundtruth/radar_boxes.json",
            "groundtruth/radar_boxes_nearest_lidar.json",
        ] {
            assert!(f.contains_key(p), "{p} missing");
        }
        calib::parse_transform_txt(
            std::str::from_utf8(&f["calib/T_applanix_lidar.txt"]).unwrap(),
            "T_applanix_lidar",
        )
        .unwrap();
        calib::parse_transform_txt(
            std::str::from_utf8(&f["calib/T_radar_lidar.txt"]).unwrap(),
            "T_radar_lidar",
        )
        .unwrap();
        let misc = calib::parse_misc_calibrations(
            std::str::from_utf8(&f["calib/misc_calibrations.yaml"]).unwrap(),
            "misc",
        )
        .unwrap();
        assert_eq!(misc.radar_doppler_beta_s, 0.049);
        let radar_poses = poses::parse_pose_csv(
            std::str::from_utf8(&f["applanix/radar_poses.csv"]).unwrap(),
            "radar_poses",
        )
        .unwrap();
        assert_eq!(radar_poses.len(), 4);
        let gps = poses::parse_pose_csv(
            std::str::from_utf8(&f["applanix/gps_post_process.csv"]).unwrap(),
            "gps",
        )
        .unwrap();
        assert!(gps.len() >= 200, "200 Hz");
        assert_eq!(gps[1].t_us - gps[0].t_us, 5000);
        for p in &radar_poses {
            let name = format!("radar/{}.png", p.t_us);
            let scan =
                radar::decode_radar_png(&f[&name], &name, &radar::RadarDecodeOptions::default())
                    .unwrap();
            assert_eq!(scan.timestamp_us(), p.t_us);
            // Radar x is forward: body velocity along +x when driving.
            let vb = p.body_velocity_mps();
            if vb.norm() > 1.0 {
                assert!(vb.x > 0.9 * vb.norm(), "radar x must be forward: {vb}");
            }
        }
        let lidar_poses = poses::parse_pose_csv(
            std::str::from_utf8(&f["applanix/lidar_poses.csv"]).unwrap(),
            "lidar_poses",
        )
        .unwrap();
        for p in &lidar_poses {
            let pts = lidar::decode_lidar_bin(&f[&format!("lidar/{}.bin", p.t_us)], "bin").unwrap();
            assert!(!pts.is_empty());
            assert!(pts.iter().all(|q| q.t_s.abs() <= 0.0501));
            labels::parse_label_file(
                std::str::from_utf8(&f[&format!("labels_detection/{}.txt", p.t_us)]).unwrap(),
                "labels",
            )
            .unwrap();
            for det in ["pvrcnn-anchor_sweeps1_tta0", "pvrcnn-center_sweeps4_tta1"] {
                let l = labels::parse_label_file(
                    std::str::from_utf8(&f[&format!("detections/{det}/{}.txt", p.t_us)]).unwrap(),
                    "det",
                )
                .unwrap();
                assert!(l.iter().all(|b| b.score.is_some()));
            }
        }
        let doc =
            LabelDocument::from_json_slice(&f["groundtruth/radar_boxes.json"], "radar_boxes.json")
                .unwrap();
        assert_eq!(doc.scans.len(), 4);
        assert!(doc.scans.iter().all(|s| s.ego.is_some()));
    }
}

#[test]
fn very_short_and_invalid_drives() {
    let (summary, sink) = run(Scenario::Urban, 0.3, true);
    assert_eq!(summary.radar_scans, 0);
    assert_eq!(summary.lidar_frames, 2);
    assert!(sink.files.contains_key("groundtruth/radar_boxes.json"));
    for bad in [0.0, -1.0, f64::NAN] {
        let cfg = SimConfig {
            seconds: bad,
            ..SimConfig::default()
        };
        let err = simulate(&cfg, &mut MemorySink::default())
            .unwrap_err()
            .to_string();
        assert!(err.contains("seconds"), "{err}");
    }
    assert_eq!("Highway".parse::<Scenario>().unwrap(), Scenario::Highway);
    assert!(
        "motorway"
            .parse::<Scenario>()
            .unwrap_err()
            .to_string()
            .contains("motorway")
    );
}
