//! Replays every committed fuzz input through the harnesses the `cargo
//! fuzz` targets run (`radlab_core::fuzzing`), on stable Rust and in every
//! ordinary `cargo test`: the seeds `fuzz/seeds/<target>/`, the inputs that
//! once failed `fuzz/regressions/<target>/`, and the whole real Boreas files
//! of `tests/data/real` (the seeds hold only cuts of them). A harness
//! panics when its decoder panics or breaks a check, which fails the test
//! with the file's name.
//!
//! The allocation bound of each harness is checked only under the fuzzer
//! (`fuzz/src/lib.rs` counts allocations; this crate forbids the `unsafe`
//! a counting allocator needs).

use std::path::{Path, PathBuf};

use radlab_core::fuzzing::{HARNESSES, Harness, harness};

use crate::paths;

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// Files of `dir`, sorted; none when it does not exist.
fn files(dir: &Path) -> Vec<PathBuf> {
    let Ok(rd) = std::fs::read_dir(dir) else {
        return Vec::new();
    };
    let mut v: Vec<PathBuf> = rd
        .map(|e| e.unwrap().path())
        .filter(|p| p.is_file())
        .collect();
    v.sort();
    v
}

fn replay(h: &Harness, path: &Path) {
    let bytes = std::fs::read(path).unwrap();
    let run = h.run;
    if std::panic::catch_unwind(|| run(&bytes)).is_err() {
        panic!(
            "harness {} panicked on {} ({} bytes)",
            h.name,
            path.display(),
            bytes.len()
        );
    }
}

#[test]
fn every_target_has_seeds_and_they_replay() {
    for h in HARNESSES {
        let seeds = files(&repo().join("fuzz/seeds").join(h.name));
        assert!(!seeds.is_empty(), "no seeds for fuzz target {}", h.name);
        for p in &seeds {
            replay(h, p);
        }
    }
}

/// Targets whose harness lives in another crate (and is replayed there).
const OTHER_CRATES: [&str; 1] = ["mcap"];

#[test]
fn regressions_replay() {
    let dir = repo().join("fuzz/regressions");
    let stray = files(&dir);
    assert!(
        stray.is_empty(),
        "not in a target folder of fuzz/regressions: {stray:?}"
    );
    for sub in std::fs::read_dir(&dir).into_iter().flatten() {
        let name = sub.unwrap().file_name().into_string().unwrap();
        assert!(
            harness(&name).is_some() || OTHER_CRATES.contains(&name.as_str()),
            "fuzz/regressions/{name} names no fuzz target"
        );
    }
    for h in HARNESSES {
        for p in files(&dir.join(h.name)) {
            replay(h, &p);
        }
    }
}

#[test]
fn whole_real_files_replay() {
    let real = |rel: &str| paths::data_file(&format!("real/{rel}"));
    let cases: [(&str, Vec<PathBuf>); 4] = [
        ("radar_png", vec![real("ras6_polar_stationary.png")]),
        (
            "pose_csv",
            [
                "boreas-objects-v1/applanix/lidar_poses.csv",
                "boreas-2021-09-02-11-42/applanix/radar_poses.csv",
                "boreas-2021-09-02-11-42/applanix/lidar_poses.csv",
                "boreas-2021-09-02-11-42/applanix/camera_poses.csv",
            ]
            .map(real)
            .to_vec(),
        ),
        (
            "calib",
            [
                files(&real("boreas-objects-v1/calib")),
                files(&real("boreas-2021-09-02-11-42/calib")),
            ]
            .concat(),
        ),
        (
            "boreas_labels",
            files(&real("boreas-objects-v1/labels_detection")),
        ),
    ];
    for (name, paths) in cases {
        assert!(!paths.is_empty(), "{name}: no real files");
        let h = harness(name).unwrap();
        for p in paths {
            replay(h, &p);
        }
    }
}

/// The accept path of the `detections_body` harness is reached: its main
/// seed is a body the route accepts, with every box kept.
#[test]
fn the_detections_seed_is_a_body_the_route_accepts() {
    let bytes = std::fs::read(repo().join("fuzz/seeds/detections_body/three_frames.json")).unwrap();
    let upload = radlab_core::detection_upload::parse_upload(
        &bytes,
        &radlab_core::fuzzing::DETECTION_FRAMES_US,
    )
    .unwrap();
    assert_eq!(upload.view, "pvrcnn-anchor_sweeps2");
    let boxes: Vec<usize> = upload.frames.iter().map(|(_, b)| b.len()).collect();
    assert_eq!(boxes, [0, 3, 1]);
    assert_eq!(upload.frames[1].1[0].num_points, Some(412));
}
