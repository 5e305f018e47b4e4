//! The labelling chain fuse -> track -> refine -> transfer on a simulated
//! highway drive, scored against the simulator's truth at t* with core's
//! metrics (no database: the stage functions over plain data).

use std::collections::BTreeMap;

use radlab_core::boreas::{
    PoseTrack, RadarDecodeOptions, decode_radar_png, parse_label_file, parse_pose_csv,
};
use radlab_core::fusion::{
    KbfConfig, parse_detection_file, refine::RefineConfig as TemporalConfig,
};
use radlab_core::labels::{LabelBox, LabelDocument, LabelFrame, LabelScan};
use radlab_core::metrics::{EvalKind, evaluate, frames_from_documents};
use radlab_core::sim::{MemorySink, Scenario, SimConfig, simulate};
use radlab_core::tracking::TrackerConfig;
use radlab_core::trajectory::RefineConfig;
use radlab_core::transfer::TransferConfig;
use radlab_workers::pipeline;

fn stamp(path: &str) -> i64 {
    path.rsplit('/')
        .next()
        .unwrap()
        .split('.')
        .next()
        .unwrap()
        .parse()
        .unwrap()
}

#[test]
fn pipeline_labels_a_simulated_highway_drive() {
    let cfg = SimConfig {
        scenario: Scenario::Highway,
        seconds: 8.0,
        seed: 21,
        tiny_lidar: true,
        ..SimConfig::default()
    };
    let mut sink = MemorySink::default();
    simulate(&cfg, &mut sink).unwrap();
    let text = |p: &str| String::from_utf8(sink.files[p].clone()).unwrap();
    let lidar = PoseTrack::new(
        parse_pose_csv(&text("applanix/lidar_poses.csv"), "lidar_poses.csv").unwrap(),
        "lidar_poses.csv",
    )
    .unwrap();
    let radar = PoseTrack::new(
        parse_pose_csv(&text("applanix/radar_poses.csv"), "radar_poses.csv").unwrap(),
        "radar_poses.csv",
    )
    .unwrap();
    let frame_times: Vec<i64> = sink
        .files
        .keys()
        .filter(|k| k.starts_with("lidar/"))
        .map(|k| stamp(k))
        .collect();
    let poses = pipeline::frame_poses(&lidar, frame_times).unwrap();

    let mut views: BTreeMap<String, BTreeMap<i64, Vec<_>>> = BTreeMap::new();
    for (path, bytes) in &sink.files {
        if let Some(rest) = path.strip_prefix("detections/") {
            let view = rest.split('/').next().unwrap().to_string();
            let t = stamp(path);
            let boxes =
                parse_detection_file(std::str::from_utf8(bytes).unwrap(), &view, t).unwrap();
            views.entry(view).or_default().insert(t, boxes);
        }
    }
    assert_eq!(views.len(), 12);

    // The highway's multi-sweep views lag fast cars; the fusion helper's
    // evaluation found 1.5 m grouping right there (the paper's 0.5 m is the default).
    let kbf = KbfConfig {
        radius_m: 1.5,
        ..KbfConfig::default()
    };
    let fused = pipeline::fuse(&views, &poses, &kbf, &TemporalConfig::default()).unwrap();
    let tracks = pipeline::track(&fused, &poses, &TrackerConfig::default()).unwrap();
    let (refined, refined_scans) = pipeline::refine(&tracks, &poses, &RefineConfig::default());
    assert!(!refined.is_empty());
    assert_eq!(refined_scans.len(), poses.len());

    // Raw against refined lidar tracks, both scored against labels_detection
    // (lidar frame, the simulator's visible boxes) inside the 75 m label square.
    let mut lidar_truth = LabelDocument::new(LabelFrame::Lidar);
    for t in poses.keys() {
        let boxes = match sink.files.get(&format!("labels_detection/{t}.txt")) {
            Some(b) => {
                parse_label_file(std::str::from_utf8(b).unwrap(), "labels_detection").unwrap()
            }
            None => Vec::new(),
        };
        lidar_truth.scans.push(LabelScan {
            timestamp_us: *t,
            ego: None,
            boxes: boxes
                .into_iter()
                .map(|l| LabelBox {
                    track_id: Some(l.uuid),
                    class: l.class,
                    x: l.x,
                    y: l.y,
                    z: Some(l.z),
                    yaw: l.rotation_z,
                    l: l.l,
                    w: l.w,
                    h: Some(l.h),
                    vx: None,
                    vy: None,
                    score: None,
                    t_us: None,
                    doppler: None,
                    source: None,
                    box_id: None,
                    keyframe: None,
                })
                .collect(),
        });
    }
    let in_square = |scans: &[LabelScan]| {
        let mut d = LabelDocument::new(LabelFrame::Lidar);
        d.scans = scans.to_vec();
        for s in &mut d.scans {
            s.boxes.retain(|b| b.x.abs() < 75.0 && b.y.abs() < 75.0);
        }
        d
    };
    let score = |doc: &LabelDocument| {
        evaluate(
            &frames_from_documents(&lidar_truth, doc, "labels_detection", "tracks").unwrap(),
            EvalKind::Tracking,
        )
    };
    let raw = score(&in_square(&tracks));
    let smooth = score(&in_square(&refined_scans));
    let (r, f) = (
        raw.tracking.as_ref().unwrap(),
        smooth.tracking.as_ref().unwrap(),
    );
    println!(
        "lidar tracks vs labels_detection: raw MOTA {:.3} HOTA {:.3} Frag {} IDSW {}; refined MOTA {:.3} HOTA {:.3} Frag {} IDSW {}",
        r.MOTA, r.HOTA, r.Frag, r.IDSW, f.MOTA, f.HOTA, f.Frag, f.IDSW
    );
    assert!(
        f.MOTA > 0.5 && r.MOTA > 0.5,
        "raw {} refined {}",
        r.MOTA,
        f.MOTA
    );
    // Measured: HOTA 0.725 -> 0.764 (better localisation), MOTA and Frag unchanged.
    assert!(
        f.HOTA >= r.HOTA,
        "refinement made HOTA worse: {} -> {}",
        r.HOTA,
        f.HOTA
    );

    let mut radar_doc = LabelDocument::new(LabelFrame::Radar);
    for (path, bytes) in &sink.files {
        if path.starts_with("radar/") {
            let scan = decode_radar_png(bytes, path, &RadarDecodeOptions::default()).unwrap();
            let az: Vec<f64> = (0..scan.num_azimuths())
                .map(|r| scan.azimuth_rad(r))
                .collect();
            let out = pipeline::transfer(
                &refined,
                &radar,
                stamp(path),
                &scan.timestamps_us,
                &az,
                &TransferConfig::default(),
            )
            .unwrap();
            radar_doc.scans.push(out);
        }
    }
    let truth = LabelDocument::from_json_slice(
        &sink.files["groundtruth/radar_boxes.json"],
        "radar_boxes.json",
    )
    .unwrap();
    // Score only what lidar could see: truth within the 75 m label square.
    let mut truth_near = truth.clone();
    for s in &mut truth_near.scans {
        s.boxes.retain(|b| b.x.abs() < 70.0 && b.y.abs() < 70.0);
    }
    for s in &mut radar_doc.scans {
        s.boxes.retain(|b| b.x.abs() < 70.0 && b.y.abs() < 70.0);
    }
    let frames = frames_from_documents(&truth_near, &radar_doc, "truth", "pipeline").unwrap();
    let m = evaluate(&frames, EvalKind::Both);
    let t = m.tracking.as_ref().unwrap();
    println!(
        "pipeline on 8 s highway: {} refined tracks; radar boxes vs truth at t*: MOTA {:.3} HOTA {:.3} IDF1 {:.3} IDSW {} FP {} FN {} TP {} MAE_V {:?}",
        refined.len(),
        t.MOTA,
        t.HOTA,
        t.IDF1,
        t.IDSW,
        t.FP,
        t.FN,
        t.TP,
        t.MAE_V
    );
    // Measured 0.930 / 0.885 / 0 ID switches / MAE_V 0.18 m/s on this seed.
    assert!(t.MOTA > 0.85, "MOTA {}", t.MOTA);
    assert!(t.HOTA > 0.80, "HOTA {}", t.HOTA);
    assert!(t.IDSW <= 2, "IDSW {}", t.IDSW);
    assert!(t.MAE_V.unwrap() < 0.5, "MAE_V {:?}", t.MAE_V);
}
