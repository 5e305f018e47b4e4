//! The official Boreas devkit reads what radlab writes: a simulated drive
//! opens in `pyboreas.data.sequence.Sequence` (its `Calib` loads every
//! calibration file), radlab's `--format boreas` label files read back
//! through pyboreas' `BoundingBoxes.load_from_file` equal to radlab's
//! radlab-json export (position, size, the yaw-derived corners, in the lidar
//! and in the radar frame), and radlab's `cartesian.png` agrees with
//! pyboreas' `radar_polar_to_cartesian` in orientation.
//!
//! Needs the Python of `scripts/requirements-test.txt` (`asrl-pyboreas`):
//! `RADLAB_TEST_PYTHON`, set by `scripts/test.sh`. Without that variable the
//! test runs with `python3` when it has pyboreas, and otherwise says loudly
//! that it skipped.

use crate::common;

use std::collections::BTreeMap;
use std::path::Path;
use std::process::Command;

use common::{Env, stderr_of};
use radlab_core::sim::frames;
use serde_json::{Value, json};

/// Tolerance of every box comparison (the label files print shortest
/// round-trip decimals, so the values are in fact equal).
const TOL: f64 = 1e-6;
/// Minimum correlation of radlab's and pyboreas' Cartesian images after a
/// 2-pixel (sigma) Gaussian blur. The rest of the difference is radlab's
/// range offset and interpolation (the issue measured 0.955).
const MIN_CORRELATION: f64 = 0.9;
/// Cartesian geometry of the comparison: pyboreas' visualisation default.
const CART_RESOLUTION_M: f64 = 0.2384;
const CART_WIDTH_PX: usize = 640;

/// The Python that has pyboreas, or `None` (after saying so) when the test
/// cannot run here.
fn python_with_pyboreas() -> Option<String> {
    if std::env::var_os("RADLAB_TEST_PYTHON").is_some() {
        // Set (scripts/test.sh, CI): the test must run; a missing package
        // fails below with Python's own error.
        return Some(common::python());
    }
    let ok = Command::new("python3")
        .args(["-c", "import pyboreas.data.sequence"])
        .output()
        .map(|o| o.status.success())
        .unwrap_or(false);
    if ok {
        return Some("python3".into());
    }
    common::paths::skipped(
        "tests/pyboreas.rs: RADLAB_TEST_PYTHON is unset and python3 has no \
         pyboreas. Run scripts/test.sh, or set RADLAB_TEST_PYTHON to a Python with \
         `pip install -r scripts/requirements-test.txt`.",
    );
    None
}

/// Reads the drive with pyboreas and dumps what it read as JSON (argv[1]:
/// the config, argv[2]: the output).
const PYBOREAS_SCRIPT: &str = r#"
import glob, json, os, sys
import numpy as np
import cv2
from pyboreas.data.sequence import Sequence
from pyboreas.data.bounding_boxes import BoundingBoxes

cfg = json.load(open(sys.argv[1]))

def dump(bbs):
    return [{
        "uuid": bb.uuid, "label": bb.label,
        "extent": bb.extent[:, 0].tolist(), "pos": bb.pos[:, 0].tolist(),
        "rot": bb.rot.tolist(), "corners": bb.pc.points.tolist(),
        "num_points": bb.numPoints, "score": bb.score,
    } for bb in bbs.bbs]

out = {}
seq = Sequence(cfg["root"], [cfg["seq"]], labelFolder="labels_detection")
out["lidar_frames"] = [f.timestamp_micro for f in seq.lidar_frames]
out["radar_frames"] = [f.timestamp_micro for f in seq.radar_frames]
out["camera_frames"] = len(seq.camera_frames)
out["label_files"] = [os.path.basename(p) for p in seq.labelFiles]
c = seq.calib
out["calib"] = {
    "P0": c.P0.tolist(), "T_camera_lidar": c.T_camera_lidar.tolist(),
    "T_radar_lidar": c.T_radar_lidar.tolist(), "T_applanix_lidar": c.T_applanix_lidar.tolist(),
    "radar_offset": c.radar_offset, "radar_doppler_beta": c.radar_doppler_beta,
}
# Lidar-frame labels through the frames' own lookup (labelFolder).
out["lidar"] = {}
for f in seq.lidar_frames:
    if f.has_bbs():
        out["lidar"][str(f.timestamp_micro)] = dump(f.get_bounding_boxes())
# The simulator's own label files, read directly.
out["sim_lidar"] = {}
for p in sorted(glob.glob(os.path.join(cfg["sim_labels"], "*.txt"))):
    b = BoundingBoxes()
    b.load_from_file(p)
    out["sim_lidar"][os.path.basename(p)[:-4]] = dump(b)
# Radar-frame labels: the radar frames' lookup in labels_detection_radar.
rseq = Sequence(cfg["root"], [cfg["seq"]], labelFolder="labels_detection_radar")
out["radar"] = {}
for f in rseq.radar_frames:
    b = f.get_bounding_boxes()
    if b is not None:
        out["radar"][str(f.timestamp_micro)] = dump(b)
# Cartesian images: pyboreas' conversion of the polar scan vs radlab's PNG.
by_ts = {f.timestamp_micro: i for i, f in enumerate(seq.radar_frames)}
out["cart"] = []
def blur(a):
    return cv2.GaussianBlur(a.astype(np.float64), (0, 0), 2.0)
def corr(a, b):
    return float(np.corrcoef(a.ravel(), b.ravel())[0, 1])
for item in cfg["cart"]:
    f = seq.get_radar(by_ts[item["timestamp_us"]])
    ref = f.polar_to_cart(item["resolution_m"], item["width_px"], in_place=False)
    mine = cv2.imread(item["png"], cv2.IMREAD_GRAYSCALE)
    assert mine is not None and mine.shape == ref.shape, (item, None if mine is None else mine.shape, ref.shape)
    a, b = blur(ref), blur(mine)
    out["cart"].append({
        "timestamp_us": item["timestamp_us"], "resolution": f.resolution,
        "corr": corr(a, b),
        "corr_flip_lr": corr(a, np.fliplr(b)), "corr_flip_ud": corr(a, np.flipud(b)),
        "corr_transposed": corr(a, b.T), "corr_rot90": corr(a, np.rot90(b)),
    })
json.dump(out, open(sys.argv[2], "w"))
"#;

fn f(v: &Value) -> f64 {
    v.as_f64().unwrap_or_else(|| panic!("not a number: {v}"))
}

fn vec3(v: &Value) -> [f64; 3] {
    let a = v.as_array().unwrap_or_else(|| panic!("not an array: {v}"));
    assert_eq!(a.len(), 3, "{v}");
    [f(&a[0]), f(&a[1]), f(&a[2])]
}

fn matrix(v: &Value) -> Vec<Vec<f64>> {
    v.as_array()
        .unwrap_or_else(|| panic!("not a matrix: {v}"))
        .iter()
        .map(|r| r.as_array().unwrap().iter().map(f).collect())
        .collect()
}

fn assert_matrix(got: &Value, want: &nalgebra::Matrix4<f64>, what: &str) {
    let m = matrix(got);
    assert_eq!((m.len(), m[0].len()), (4, 4), "{what}: {got}");
    for r in 0..4 {
        for c in 0..4 {
            assert!(
                (m[r][c] - want[(r, c)]).abs() < 1e-9,
                "{what}[{r}][{c}]: pyboreas read {}, radlab wrote {}",
                m[r][c],
                want[(r, c)]
            );
        }
    }
}

fn to_matrix4(v: &Value) -> nalgebra::Matrix4<f64> {
    let m = matrix(v);
    nalgebra::Matrix4::from_fn(|r, c| m[r][c])
}

/// The four BEV corners of a radlab box whose length axis is `axis`.
fn bev_corners(x: f64, y: f64, l: f64, w: f64, axis: [f64; 2]) -> Vec<[f64; 2]> {
    let (hl, hw) = (l / 2.0, w / 2.0);
    let perp = [-axis[1], axis[0]];
    let mut out = Vec::new();
    for sl in [1.0, -1.0] {
        for sw in [1.0, -1.0] {
            out.push([
                x + sl * hl * axis[0] + sw * hw * perp[0],
                y + sl * hl * axis[1] + sw * hw * perp[1],
            ]);
        }
    }
    out
}

/// Compares one radlab-json box with the box pyboreas read for it.
/// `length_axis` is radlab's length axis of the box's yaw in its frame.
fn assert_same_box(rl: &Value, pb: &Value, length_axis: [f64; 2], what: &str) {
    let close = |a: f64, b: f64, field: &str| {
        assert!(
            (a - b).abs() < TOL,
            "{what}: {field}: radlab {a}, pyboreas {b}\nradlab {rl}\npyboreas {pb}"
        );
    };
    if let Some(t) = rl["track_id"].as_str() {
        assert_eq!(pb["uuid"], t, "{what}: uuid");
    }
    assert_eq!(pb["label"], rl["class"], "{what}: class");
    let (x, y) = (f(&rl["x"]), f(&rl["y"]));
    let z = rl["z"].as_f64().unwrap_or(0.0);
    let (l, w) = (f(&rl["l"]), f(&rl["w"]));
    let h = rl["h"].as_f64().unwrap_or(1.5);
    let pos = vec3(&pb["pos"]);
    let ext = vec3(&pb["extent"]);
    for (a, b, n) in [
        (x, pos[0], "x"),
        (y, pos[1], "y"),
        (z, pos[2], "z"),
        (l, ext[0], "l"),
        (w, ext[1], "w"),
        (h, ext[2], "h"),
    ] {
        close(a, b, n);
    }
    // pyboreas' length axis: the first column of its rotation.
    let rot = matrix(&pb["rot"]);
    close(length_axis[0], rot[0][0], "length axis x (rot[0][0])");
    close(length_axis[1], rot[1][0], "length axis y (rot[1][0])");
    close(0.0, rot[2][0], "length axis z (rot[2][0])");
    // Corners: pyboreas' eight, the top four (0..3) and bottom four (4..7)
    // each equal to radlab's BEV rectangle as a set, at z ± h/2.
    let corners = matrix(&pb["corners"]);
    assert_eq!(corners.len(), 8, "{what}: corners");
    let want = bev_corners(x, y, l, w, length_axis);
    for (half, dz) in [(&corners[0..4], h / 2.0), (&corners[4..8], -h / 2.0)] {
        for c in want.iter() {
            let best = half
                .iter()
                .map(|p| (p[0] - c[0]).hypot(p[1] - c[1]))
                .fold(f64::INFINITY, f64::min);
            assert!(
                best < TOL,
                "{what}: radlab corner {c:?} is {best} m from every pyboreas corner {half:?}"
            );
        }
        for p in half {
            close(z + dz, p[2], "corner z");
        }
    }
}

/// radlab-json scans by timestamp.
fn scans_by_ts(doc: &Value) -> BTreeMap<String, Vec<Value>> {
    doc["scans"]
        .as_array()
        .expect("scans")
        .iter()
        .map(|s| {
            (
                s["timestamp_us"].as_i64().unwrap().to_string(),
                s["boxes"].as_array().cloned().unwrap_or_default(),
            )
        })
        .collect()
}

/// Compares every box of the radlab-json document with pyboreas' reading of
/// the same frames; returns the number of boxes compared.
fn compare_version(doc: &Value, pb: &Value, frame: &str) -> usize {
    let scans = scans_by_ts(doc);
    let pb = pb.as_object().expect("frames");
    let got: Vec<&String> = pb.keys().collect();
    let want: Vec<&String> = scans.keys().collect();
    assert_eq!(
        got, want,
        "{frame}: pyboreas found labels for other frames than radlab exported"
    );
    let mut n = 0;
    for (ts, boxes) in &scans {
        let pbs = pb[ts].as_array().unwrap();
        assert_eq!(pbs.len(), boxes.len(), "{frame} {ts}: box count");
        for (k, (rl, p)) in boxes.iter().zip(pbs).enumerate() {
            let yaw = f(&rl["yaw"]);
            let axis = match frame {
                // Boreas convention: Cz_passive(yaw), axis (cos, -sin).
                "lidar" => [yaw.cos(), -yaw.sin()],
                // Radar frame: yaw from +x toward +y, axis (cos, sin).
                _ => [yaw.cos(), yaw.sin()],
            };
            assert_same_box(rl, p, axis, &format!("{frame} frame {ts} box {k}"));
            n += 1;
        }
    }
    n
}

fn stems(dir: &Path, ext: &str) -> Vec<i64> {
    let mut v: Vec<i64> = std::fs::read_dir(dir)
        .unwrap()
        .filter_map(|e| {
            let p = e.unwrap().path();
            (p.extension()? == ext).then(|| p.file_stem()?.to_str()?.parse().ok())?
        })
        .collect();
    v.sort();
    v
}

fn export(env: &Env, version: i64, format: &str, out: &Path) -> Value {
    env.run_json(&[
        "export",
        &version.to_string(),
        "--format",
        format,
        "--out",
        out.to_str().unwrap(),
    ])
}

fn read_json(p: &Path) -> Value {
    serde_json::from_slice(&std::fs::read(p).unwrap_or_else(|e| panic!("{}: {e}", p.display())))
        .unwrap_or_else(|e| panic!("{}: {e}", p.display()))
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn pyboreas_reads_radlab_drives_labels_and_images() {
    let Some(python) = python_with_pyboreas() else {
        return;
    };
    let env = Env::new();
    let (drive, sid) = env.ingest_sim();
    let seq_name = drive.file_name().unwrap().to_str().unwrap().to_string();

    // The two versions: the ingested lidar truth (`labels_detection/`, kind
    // lidar-reference) and the imported radar truth (groundtruth/radar_boxes.json).
    let out = env.run(&["versions", &sid.to_string()]);
    assert!(out.status.success(), "{}", stderr_of(&out));
    let versions: Vec<Value> = String::from_utf8_lossy(&out.stdout)
        .lines()
        .filter(|l| !l.trim().is_empty())
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    let lidar_v = versions
        .iter()
        .find(|v| v["kind"] == "lidar-reference")
        .unwrap_or_else(|| panic!("no lidar-reference version: {versions:?}"))["id"]
        .as_i64()
        .unwrap();
    let radar_v = env.import_truth(&drive, sid);

    // Exports: radlab-json (the reference values) and boreas (the files
    // pyboreas reads).
    let ex = env.path().join("exports");
    std::fs::create_dir_all(&ex).unwrap();
    export(&env, lidar_v, "radlab-json", &ex.join("lidar.json"));
    export(&env, radar_v, "radlab-json", &ex.join("radar.json"));
    let lidar_doc = read_json(&ex.join("lidar.json"));
    let radar_doc = read_json(&ex.join("radar.json"));
    assert_eq!(lidar_doc["frame"], "lidar");
    assert_eq!(radar_doc["frame"], "radar");
    // (An export never overwrites: one folder per version.)
    export(&env, lidar_v, "boreas", &ex.join("boreas-lidar"));
    export(&env, radar_v, "boreas", &ex.join("boreas-radar"));

    // A Boreas root for pyboreas: the drive's sensor folders and calibration
    // (linked) with radlab's exported label folders.
    let root = env.path().join("pyboreas-root");
    let seq_root = root.join(&seq_name);
    std::fs::create_dir_all(&seq_root).unwrap();
    for d in ["applanix", "calib", "radar", "lidar"] {
        std::os::unix::fs::symlink(drive.join(d), seq_root.join(d)).unwrap();
    }
    for (from, d) in [
        ("boreas-lidar", "labels_detection"),
        ("boreas-radar", "labels_detection_radar"),
    ] {
        let exported = ex.join(from).join(&seq_name).join(d);
        assert!(exported.is_dir(), "{} missing", exported.display());
        common::copy_dir(&exported, &seq_root.join(d));
    }

    // Cartesian images of the first and a middle scan, as the API serves them.
    let server = env.serve_workers(0, &[]);
    let client = server.client();
    let scans: Value = client
        .get(server.api(&format!("/sequences/{sid}/radar-scans?limit=1000")))
        .send()
        .await
        .unwrap()
        .json()
        .await
        .unwrap();
    let items = scans["items"].as_array().expect("radar scans");
    assert!(items.len() >= 4, "{scans}");
    let mut cart = Vec::new();
    for s in [&items[0], &items[items.len() / 2]] {
        let id = s["id"].as_i64().unwrap();
        let ts = s["timestamp_us"].as_i64().unwrap();
        let r = client
            .get(server.api(&format!(
                "/radar-scans/{id}/cartesian.png?undistort=none&resolution_m={CART_RESOLUTION_M}&width_px={CART_WIDTH_PX}"
            )))
            .send()
            .await
            .unwrap();
        assert_eq!(r.status().as_u16(), 200);
        let png = ex.join(format!("cart-{ts}.png"));
        std::fs::write(&png, r.bytes().await.unwrap()).unwrap();
        cart.push(
            json!({"timestamp_us": ts, "png": png, "resolution_m": CART_RESOLUTION_M,
            "width_px": CART_WIDTH_PX}),
        );
    }
    drop(server);

    let cfg = json!({
        "root": root, "seq": seq_name, "cart": cart,
        "sim_labels": drive.join("labels_detection"),
    });
    let cfg_path = ex.join("pyboreas-config.json");
    std::fs::write(&cfg_path, cfg.to_string()).unwrap();
    let script = ex.join("read_with_pyboreas.py");
    std::fs::write(&script, PYBOREAS_SCRIPT).unwrap();
    let result_path = ex.join("pyboreas-result.json");
    let o = Command::new(&python)
        .arg(&script)
        .arg(&cfg_path)
        .arg(&result_path)
        .output()
        .unwrap_or_else(|e| panic!("run {python}: {e}"));
    let py_stdout = String::from_utf8_lossy(&o.stdout);
    assert!(
        o.status.success(),
        "pyboreas could not read the drive:\n{}\n{py_stdout}",
        stderr_of(&o)
    );
    assert!(
        !py_stdout.contains("WARNING"),
        "pyboreas warned about the drive: {py_stdout}"
    );
    let pb = read_json(&result_path);

    // The sequence: every sensor frame, the calibration as written.
    let lidar_ts = stems(&drive.join("lidar"), "bin");
    let radar_ts = stems(&drive.join("radar"), "png");
    assert_eq!(pb["lidar_frames"], json!(lidar_ts));
    assert_eq!(pb["radar_frames"], json!(radar_ts));
    assert_eq!(pb["camera_frames"], 0);
    let labelled: Vec<String> = scans_by_ts(&lidar_doc)
        .keys()
        .map(|t| format!("{t}.txt"))
        .collect();
    assert_eq!(pb["label_files"], json!(labelled));
    let c = &pb["calib"];
    assert_matrix(&c["P0"], &frames::p_camera(), "P_camera");
    assert_matrix(
        &c["T_camera_lidar"],
        &frames::t_camera_lidar().to_homogeneous(),
        "T_camera_lidar",
    );
    assert_matrix(
        &c["T_radar_lidar"],
        &frames::t_radar_lidar().to_homogeneous(),
        "T_radar_lidar",
    );
    assert_matrix(
        &c["T_applanix_lidar"],
        &frames::t_applanix_lidar().to_homogeneous(),
        "T_applanix_lidar",
    );
    assert!((f(&c["radar_offset"]) - (-0.31)).abs() < 1e-12, "{c}");
    // The camera calibration agrees with the rest: through the files alone,
    // the camera looks forward (Applanix +y), and a point 20 m ahead of the
    // vehicle projects into the 2448 x 2048 image near its centre column.
    let t_al = to_matrix4(&c["T_applanix_lidar"]);
    let t_cl = to_matrix4(&c["T_camera_lidar"]);
    let t_ac = t_al * t_cl.try_inverse().unwrap();
    assert!(t_ac[(1, 2)] > 0.999, "camera z is not forward: {t_ac}");
    let p_app = nalgebra::Vector4::new(0.0, 20.0, 0.0, 1.0);
    let uvw = to_matrix4(&c["P0"]) * t_cl * t_al.try_inverse().unwrap() * p_app;
    let (u, v) = (uvw[0] / uvw[2], uvw[1] / uvw[2]);
    assert!(
        uvw[2] > 0.0 && (u - 1230.0).abs() < 50.0 && (0.0..2048.0).contains(&v),
        "{u} {v}"
    );

    // Lidar frame: every exported box as pyboreas reads it equals radlab's.
    let n_lidar = compare_version(&lidar_doc, &pb["lidar"], "lidar");
    // ... and equals the simulator's own label files read by pyboreas.
    let sim = pb["sim_lidar"].as_object().unwrap();
    assert_eq!(sim.len(), pb["lidar"].as_object().unwrap().len());
    for (ts, boxes) in sim {
        let ours = pb["lidar"][ts].as_array().unwrap();
        assert_eq!(boxes.as_array().unwrap().len(), ours.len(), "{ts}");
        for (a, b) in boxes.as_array().unwrap().iter().zip(ours) {
            assert_eq!(a["uuid"], b["uuid"]);
            for k in ["pos", "extent", "corners", "rot"] {
                let (ma, mb) = (matrix_or_vec(&a[k]), matrix_or_vec(&b[k]));
                assert_eq!(ma.len(), mb.len());
                for (x, y) in ma.iter().zip(&mb) {
                    assert!((x - y).abs() < TOL, "{ts} {k}: sim {a} vs export {b}");
                }
            }
        }
    }
    // Radar frame.
    let n_radar = compare_version(&radar_doc, &pb["radar"], "radar");
    assert!(n_lidar > 50 && n_radar > 10, "{n_lidar} {n_radar}");

    // Cartesian images: same orientation as pyboreas' conversion.
    for c in pb["cart"].as_array().unwrap() {
        let corr = f(&c["corr"]);
        eprintln!("cartesian {}: {c}", c["timestamp_us"]);
        assert!(
            corr >= MIN_CORRELATION,
            "radlab's cartesian.png and pyboreas' radar_polar_to_cartesian correlate {corr} < {MIN_CORRELATION}: {c}"
        );
        for k in [
            "corr_flip_lr",
            "corr_flip_ud",
            "corr_transposed",
            "corr_rot90",
        ] {
            assert!(
                f(&c[k]) < corr - 0.1,
                "{k}: a mirrored or turned image correlates about as well ({c}): the check cannot tell orientation"
            );
        }
    }
    eprintln!(
        "pyboreas read {} lidar frames, {} radar frames; compared {n_lidar} lidar-frame and {n_radar} radar-frame boxes",
        lidar_ts.len(),
        radar_ts.len()
    );
}

/// A number array, flattened (vectors and matrices alike).
fn matrix_or_vec(v: &Value) -> Vec<f64> {
    match v {
        Value::Array(a) => a.iter().flat_map(matrix_or_vec).collect(),
        other => vec![f(other)],
    }
}
