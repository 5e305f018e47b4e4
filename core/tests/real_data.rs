//! The Boreas codecs on real Boreas / Boreas-RT files (tests/data/real) and
//! on broken copies of them.

#![allow(non_snake_case)]

use std::path::PathBuf;

use nalgebra::Vector3;
use proptest::prelude::*;
use radlab_core::boreas::radar::RAS6_BINS;
use radlab_core::boreas::{
    CartesianParams, Chirp, PoseSample, PoseTrack, RES_AFTER_M, RadarDecodeOptions,
    decode_radar_png, encode_grey_png, encode_radar_png, metric_to_pixel, parse_label_file,
    parse_pose_csv, parse_transform_txt, render_cartesian, so3, write_label_file, write_pose_csv,
};

use crate::paths;

fn real(rel: &str) -> PathBuf {
    paths::fixtures().join("data/real").join(rel)
}

fn read_bytes(rel: &str) -> Vec<u8> {
    let p = real(rel);
    std::fs::read(&p).unwrap_or_else(|e| panic!("reading {}: {e}", p.display()))
}

fn read_text(rel: &str) -> String {
    String::from_utf8(read_bytes(rel)).unwrap()
}

const RAS6: &str = "ras6_polar_stationary.png";
const LIDAR_0902: &str = "boreas-2021-09-02-11-42/applanix/lidar_poses.csv";
const RADAR_0902: &str = "boreas-2021-09-02-11-42/applanix/radar_poses.csv";
const CAMERA_0902: &str = "boreas-2021-09-02-11-42/applanix/camera_poses.csv";
const LIDAR_OBJ: &str = "boreas-objects-v1/applanix/lidar_poses.csv";

/// Decodes with the png crate alone: (width, height, bytes).
fn bare_png(bytes: &[u8]) -> (usize, usize, Vec<u8>) {
    let mut reader = png::Decoder::new(std::io::Cursor::new(bytes))
        .read_info()
        .unwrap();
    let mut buf = vec![0; reader.output_buffer_size().unwrap()];
    let info = reader.next_frame(&mut buf).unwrap();
    buf.truncate(info.buffer_size());
    (info.width as usize, info.height as usize, buf)
}

// ---------------------------------------------------------------- radar

#[test]
fn ras6_scan_decodes() {
    let bytes = read_bytes(RAS6);
    let scan = decode_radar_png(&bytes, RAS6, &RadarDecodeOptions::default()).unwrap();
    assert_eq!(scan.num_azimuths(), 400);
    assert_eq!(scan.num_bins, 6848);
    assert_eq!(scan.resolution_m, RES_AFTER_M);
    assert_eq!(scan.range_offset_m, -0.31);
    for row in 0..400 {
        let want = if row % 2 == 0 { Chirp::Down } else { Chirp::Up };
        assert_eq!(scan.chirp(row), want, "row {row}");
        assert_eq!(scan.encoders[row] as usize, 7 + 14 * row, "row {row}");
    }
    assert_eq!(scan.chirp_bytes[0], 0);
    assert_eq!(scan.chirp_bytes[1], 255);
    let dts: Vec<i64> = scan.timestamps_us.windows(2).map(|w| w[1] - w[0]).collect();
    let (min, max) = (*dts.iter().min().unwrap(), *dts.iter().max().unwrap());
    let mean = dts.iter().sum::<i64>() as f64 / dts.len() as f64;
    assert!(min > 0);
    assert!((500..=520).contains(&min), "min dt {min}");
    assert!((690..=710).contains(&max), "max dt {max}");
    assert!((mean - 625.0).abs() < 5.0, "mean dt {mean}");
    assert_eq!(scan.timestamps_us[0], 1_733_239_501_859_565);
    assert_eq!(scan.timestamps_us[399], 1_733_239_502_108_668);
    assert_eq!(scan.timestamp_us(), 1_733_239_501_983_835);
    assert_eq!(scan.timestamp_us(), scan.timestamps_us[199]);
    assert_eq!(*scan.power.iter().max().unwrap(), 160);
    assert!((scan.azimuth_rad(0) - 0.45f64.to_radians()).abs() < 1e-12);

    // Rows match a bare png decode byte for byte.
    let (w, h, raw) = bare_png(&bytes);
    assert_eq!((w, h), (6859, 400));
    for row in 0..h {
        assert_eq!(
            scan.row_power(row),
            &raw[row * w + 11..(row + 1) * w],
            "row {row}"
        );
    }
}

#[test]
fn ras6_scan_round_trips() {
    let bytes = read_bytes(RAS6);
    let scan = decode_radar_png(&bytes, RAS6, &RadarDecodeOptions::default()).unwrap();
    let png = encode_radar_png(&scan).unwrap();
    let back = decode_radar_png(&png, "re-encoded.png", &RadarDecodeOptions::default()).unwrap();
    assert_eq!(back.timestamps_us, scan.timestamps_us);
    assert_eq!(back.encoders, scan.encoders);
    assert_eq!(back.chirp_bytes, scan.chirp_bytes);
    for row in 0..400 {
        assert_eq!(back.row_power(row), scan.row_power(row), "row {row}");
    }
    assert_eq!(back, scan);
    // And the re-encoded image is the original image, metadata included.
    assert_eq!(bare_png(&png), bare_png(&bytes));
}

#[test]
fn truncated_png_names_the_file() {
    let bytes = read_bytes(RAS6);
    for len in [bytes.len() / 2, 40, 0] {
        let e = decode_radar_png(
            &bytes[..len],
            "radar/1733239501983835.png",
            &Default::default(),
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("radar/1733239501983835.png"), "{e}");
        assert!(e.contains("PNG"), "{e}");
    }
}

#[test]
fn wrong_png_width_is_reported() {
    let png = encode_grey_png(100, 400, &vec![0u8; 100 * 400]).unwrap();
    let e = decode_radar_png(&png, "radar/narrow.png", &Default::default())
        .unwrap_err()
        .to_string();
    assert!(e.contains("radar/narrow.png"), "{e}");
    assert!(e.contains("width 100"), "{e}");
    assert!(e.contains("3371") && e.contains("6859"), "{e}");
}

#[test]
fn non_monotonic_azimuth_timestamps_are_reported() {
    let (w, h, mut raw) = bare_png(&read_bytes(RAS6));
    // Row 57 gets row 56's timestamp.
    let prev: [u8; 8] = raw[56 * w..56 * w + 8].try_into().unwrap();
    raw[57 * w..57 * w + 8].copy_from_slice(&prev);
    let png = encode_grey_png(w, h, &raw).unwrap();
    let e = decode_radar_png(&png, "radar/bad_time.png", &Default::default())
        .unwrap_err()
        .to_string();
    assert!(e.contains("radar/bad_time.png"), "{e}");
    assert!(e.contains("row 57") && e.contains("row 56"), "{e}");
    let t = i64::from_le_bytes(prev).to_string();
    assert!(e.contains(&t), "{e}");
}

#[test]
fn too_few_rows_and_colour_are_rejected() {
    let (w, _, raw) = bare_png(&read_bytes(RAS6));
    let png = encode_grey_png(w, 150, &raw[..w * 150]).unwrap();
    let e = decode_radar_png(&png, "short.png", &Default::default())
        .unwrap_err()
        .to_string();
    assert!(e.contains("short.png") && e.contains("150"), "{e}");
}

#[test]
fn ras6_cartesian_renders() {
    let scan = decode_radar_png(&read_bytes(RAS6), RAS6, &Default::default()).unwrap();
    let params = CartesianParams::default();
    let img = render_cartesian(&scan, &params);
    assert_eq!(img.len(), 640 * 640);
    assert!(img.iter().any(|&v| v > 50));
    // The image centre is the radar.
    let (c, r) = metric_to_pixel(0.0, 0.0, &params);
    assert!((c - 319.5).abs() < 1e-9 && (r - 319.5).abs() < 1e-9);
    assert_eq!(scan.num_bins, RAS6_BINS);
}

// ---------------------------------------------------------------- poses

fn track(rel: &str) -> PoseTrack {
    let samples = parse_pose_csv(&read_text(rel), rel).unwrap();
    PoseTrack::new(samples, rel).unwrap()
}

#[test]
fn real_pose_files_parse() {
    for (rel, rows, first_us) in [
        (LIDAR_0902, 9967, 1_630_597_330_954_834i64),
        (RADAR_0902, 4134, 1_630_597_331_060_160),
        (CAMERA_0902, 10293, 1_630_597_331_027_681),
        (LIDAR_OBJ, 200, 1_598_986_289_111_738),
    ] {
        let samples = parse_pose_csv(&read_text(rel), rel).unwrap();
        assert_eq!(samples.len(), rows, "{rel}");
        assert_eq!(samples[0].t_us, first_us, "{rel}");
    }
    let obj = parse_pose_csv(&read_text(LIDAR_OBJ), LIDAR_OBJ).unwrap();
    let p = obj[0].T_enu_sensor.translation.vector;
    assert!((p.x - 623163.270159).abs() < 1e-9 && (p.y - 4848510.61336).abs() < 1e-9);
    assert_eq!(
        obj[0].v_enu_mps,
        Vector3::new(2.84225463867, -15.7293996811, -0.121469452977)
    );
    // (wz, wy, wx) columns land reversed in w_sensor_radps.
    assert_eq!(
        obj[0].w_sensor_radps,
        Vector3::new(-0.0287873732242, 0.0304187133559, -0.00562316685376)
    );
}

#[test]
fn real_pose_files_round_trip_through_writer() {
    let samples = parse_pose_csv(&read_text(RADAR_0902), RADAR_0902).unwrap();
    let mut text = String::new();
    write_pose_csv(&samples, &mut text);
    let back = parse_pose_csv(&text, "written.csv").unwrap();
    assert_eq!(back.len(), samples.len());
    for (a, b) in samples.iter().zip(&back) {
        assert_eq!(a.t_us, b.t_us);
        let dp = a.T_enu_sensor.translation.vector - b.T_enu_sensor.translation.vector;
        assert!(dp.norm() < 1e-9);
        assert!(a.T_enu_sensor.rotation.angle_to(&b.T_enu_sensor.rotation) < 1e-9);
        assert!((a.v_enu_mps - b.v_enu_mps).norm() < 1e-9);
        assert!((a.w_sensor_radps - b.w_sensor_radps).norm() < 1e-9);
    }
}

/// Forward speed along sensor x of all samples moving faster than 2 m/s.
fn moving_body_velocities(samples: &[PoseSample]) -> Vec<Vector3<f64>> {
    samples
        .iter()
        .filter(|s| s.v_enu_mps.norm() > 2.0)
        .map(PoseSample::body_velocity_mps)
        .collect()
}

#[test]
fn body_forward_velocity_is_positive_on_driving_sequences() {
    // objects-v1 lidar: lidar x is forward on that platform.
    let obj = parse_pose_csv(&read_text(LIDAR_OBJ), LIDAR_OBJ).unwrap();
    let v = obj[0].body_velocity_mps();
    assert!((v.x - 15.98).abs() < 0.05 && v.y.abs() < 0.5, "{v}");
    let moving = moving_body_velocities(&obj);
    assert!(moving.len() > 150);
    assert!(
        moving.iter().all(|v| v.x > 0.95 * v.norm()),
        "objects-v1 lidar"
    );

    // 2021-09-02 radar: radar x is forward (z down, roll ~ pi).
    let radar = parse_pose_csv(&read_text(RADAR_0902), RADAR_0902).unwrap();
    let moving = moving_body_velocities(&radar);
    assert!(moving.len() > 1000);
    let forward = moving.iter().filter(|v| v.x > 0.9 * v.norm()).count();
    assert!(
        forward as f64 > 0.99 * moving.len() as f64,
        "{forward} / {}",
        moving.len()
    );

    // 2021-09-02 lidar is yawed ~47 deg: through T_applanix_lidar its velocity
    // points along applanix +y (forward).
    let T_applanix_lidar = parse_transform_txt(
        &read_text("boreas-2021-09-02-11-42/calib/T_applanix_lidar.txt"),
        "T_applanix_lidar.txt",
    )
    .unwrap();
    let lidar = parse_pose_csv(&read_text(LIDAR_0902), LIDAR_0902).unwrap();
    let moving = moving_body_velocities(&lidar);
    let forward = moving
        .iter()
        .filter(|v| {
            let va = T_applanix_lidar.rotation * **v;
            va.y > 0.9 * va.norm()
        })
        .count();
    assert!(
        forward as f64 > 0.99 * moving.len() as f64,
        "{forward} / {}",
        moving.len()
    );
}

#[test]
fn angular_velocity_columns_are_sensor_frame_rates() {
    // While turning, the finite-differenced yaw rate of C_k^T C_{k+1} (body
    // frame, d/dt C_enu_sensor = C_enu_sensor w^) agrees with the recorded
    // rate about the sensor's vertical axis. For the z-down radar an ENU-frame
    // reading would flip the sign. (Roll and pitch rates are vibration noise
    // at these sample rates and are not compared.)
    for rel in [RADAR_0902, LIDAR_0902] {
        let s = parse_pose_csv(&read_text(rel), rel).unwrap();
        let (mut err, mut mag, mut n) = (0.0, 0.0, 0usize);
        for w in s.windows(2) {
            let dt = (w[1].t_us - w[0].t_us) as f64 * 1e-6;
            let dq = w[0].T_enu_sensor.rotation.inverse() * w[1].T_enu_sensor.rotation;
            let w_fd = so3::log_q(&dq) / dt;
            let w_mean = (w[0].w_sensor_radps + w[1].w_sensor_radps) * 0.5;
            if w_mean.z.abs() > 0.05 {
                err += (w_fd.z - w_mean.z).abs();
                mag += w_mean.z.abs();
                n += 1;
            }
        }
        assert!(n > 100, "{rel}: {n}");
        assert!(
            err / mag < 0.1,
            "{rel}: relative yaw-rate error {}",
            err / mag
        );
    }
}

#[test]
fn interpolation_is_exact_at_real_samples() {
    let tr = track(RADAR_0902);
    for s in tr.samples().iter().step_by(97) {
        let got = tr.interpolate(s.t_us).unwrap();
        let dp = got.T_enu_sensor.translation.vector - s.T_enu_sensor.translation.vector;
        assert!(dp.norm() < 1e-9);
        assert!(got.T_enu_sensor.rotation.angle_to(&s.T_enu_sensor.rotation) < 1e-9);
        assert!((got.v_enu_mps - s.v_enu_mps).norm() < 1e-9);
    }
    let (a, b) = tr.span_us();
    let e = tr.interpolate(b + 1).unwrap_err().to_string();
    assert!(e.contains("timestamp_us") && e.contains(RADAR_0902), "{e}");
    assert!(
        e.contains(&a.to_string()) && e.contains(&b.to_string()),
        "{e}"
    );
    assert!(tr.interpolate(a - 1).is_err());
}

#[test]
fn interpolation_between_real_samples_is_plausible() {
    // Mid-way between two radar samples the interpolated pose lies close to
    // the average of the two, and its speed is that of the vehicle. (The
    // Hermite velocity at mid-segment is 1.5 (p1 - p0)/h - (v0 + v1)/4, so it
    // inherits 1.5x any disagreement between a file's positions and its
    // velocity columns: up to 0.3 m/s here, 1.3 m/s in objects-v1.)
    let tr = track(RADAR_0902);
    let s = tr.samples();
    for k in (0..s.len() - 1).step_by(7) {
        let (s0, s1) = (&s[k], &s[k + 1]);
        if s1.t_us - s0.t_us > 300_000 {
            continue;
        }
        let m = tr.interpolate((s0.t_us + s1.t_us) / 2).unwrap();
        let mid = (s0.T_enu_sensor.translation.vector + s1.T_enu_sensor.translation.vector) * 0.5;
        assert!((m.T_enu_sensor.translation.vector - mid).norm() < 0.05);
        // Within 30 mrad of the geodesic midpoint: the Hermite rotation follows
        // the recorded roll/pitch rates, which swing by 0.2 rad/s in 0.25 s (on
        // held-out samples both are equally accurate, rms ~6 mrad at 2 Hz).
        let geodesic = s0
            .T_enu_sensor
            .rotation
            .slerp(&s1.T_enu_sensor.rotation, 0.5);
        let off = m.T_enu_sensor.rotation.angle_to(&geodesic);
        assert!(
            off < 3e-2,
            "k {k}: {off} rad from the geodesic, w0 {} w1 {}",
            s0.w_sensor_radps,
            s1.w_sensor_radps
        );
        let speed = (s0.v_enu_mps.norm() + s1.v_enu_mps.norm()) * 0.5;
        assert!((m.v_enu_mps.norm() - speed).abs() < 0.6, "k {k}");
    }
}

/// Hold-out check of the interpolation: drop every other sample, interpolate
/// at the dropped times, compare with the dropped samples; also against plain
/// linear position / geodesic rotation / linear velocity blending.
fn hold_out_errors(rel: &str) -> ([f64; 3], [f64; 3], [f64; 3]) {
    let s = parse_pose_csv(&read_text(rel), rel).unwrap();
    let tr = PoseTrack::new(s.iter().step_by(2).cloned().collect(), rel).unwrap();
    let (mut herm, mut lin, mut blend, mut n) = ([0.0; 3], [0.0; 3], [0.0; 3], 0.0);
    for k in (1..s.len() - 1).step_by(2) {
        let (a, m, b) = (&s[k - 1], &s[k], &s[k + 1]);
        let tau = (m.t_us - a.t_us) as f64 / (b.t_us - a.t_us) as f64;
        let p_true = m.T_enu_sensor.translation.vector;
        let h = tr.interpolate(m.t_us).unwrap();
        let pl = a
            .T_enu_sensor
            .translation
            .vector
            .lerp(&b.T_enu_sensor.translation.vector, tau);
        let ql = a.T_enu_sensor.rotation.slerp(&b.T_enu_sensor.rotation, tau);
        let (v_blend, _) = tr.velocity_blend(m.t_us).unwrap();
        herm[0] += (h.T_enu_sensor.translation.vector - p_true).norm();
        herm[1] += h.T_enu_sensor.rotation.angle_to(&m.T_enu_sensor.rotation);
        herm[2] += (h.v_enu_mps - m.v_enu_mps).norm();
        lin[0] += (pl - p_true).norm();
        lin[1] += ql.angle_to(&m.T_enu_sensor.rotation);
        lin[2] += (a.v_enu_mps.lerp(&b.v_enu_mps, tau) - m.v_enu_mps).norm();
        blend[2] += (v_blend - m.v_enu_mps).norm();
        n += 1.0;
    }
    let avg = |x: [f64; 3]| x.map(|v| v / n);
    (avg(herm), avg(lin), avg(blend))
}

#[test]
fn interpolation_beats_linear_on_held_out_samples() {
    for rel in [RADAR_0902, LIDAR_0902] {
        let (herm, lin, blend) = hold_out_errors(rel);
        eprintln!("{rel}: hermite {herm:?}, linear/geodesic {lin:?}, velocity blend {blend:?}");
        assert!(herm[0] < lin[0], "{rel}: position {herm:?} vs {lin:?}");
        assert!(herm[0] < 0.01, "{rel}: position error {} m", herm[0]);
        assert!(
            herm[1] < 1.1 * lin[1] && herm[1] < 5e-3,
            "{rel}: rotation {herm:?} vs {lin:?}"
        );
        assert!(
            herm[2] < 0.1 && blend[2] < 0.1,
            "{rel}: velocity {herm:?} {blend:?}"
        );
    }
    // objects-v1's velocity columns disagree with its positions by up to
    // 1.3 m/s: the spline's derivative suffers, the measured-velocity blend does not.
    let (herm, _, blend) = hold_out_errors(LIDAR_OBJ);
    assert!(herm[0] < 0.01 && blend[2] < 0.05, "{herm:?} {blend:?}");
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 256, ..ProptestConfig::default() })]

    /// Continuity: a tiny dt on either side of a sample time gives a pose next
    /// to the sample's (displacement bounded by speed · dt, rotation by rate · dt).
    #[test]
    fn interpolation_is_continuous(k in 1usize..199, dt_us in 1i64..=50, before in any::<bool>()) {
        let tr = track(LIDAR_OBJ);
        let s = &tr.samples()[k];
        let t = if before { s.t_us - dt_us } else { s.t_us + dt_us };
        let p = tr.interpolate(t).unwrap();
        let dt = dt_us as f64 * 1e-6;
        let dp = (p.T_enu_sensor.translation.vector - s.T_enu_sensor.translation.vector).norm();
        prop_assert!(dp <= 1.1 * s.v_enu_mps.norm() * dt + 1e-6, "moved {dp} m in {dt_us} us");
        let da = p.T_enu_sensor.rotation.angle_to(&s.T_enu_sensor.rotation);
        prop_assert!(da <= 1.1 * s.w_sensor_radps.norm() * dt + 1e-7, "turned {da} rad");
        prop_assert!((p.v_enu_mps - s.v_enu_mps).norm() < 0.05);
    }

    /// Continuity everywhere: poses dt apart are close, at any time in the span.
    #[test]
    fn interpolation_is_continuous_anywhere(frac in 0.0f64..1.0, dt_us in 1i64..=20) {
        let tr = track(RADAR_0902);
        let (a, b) = tr.span_us();
        let t = a + ((b - a - dt_us) as f64 * frac) as i64;
        let p = tr.interpolate(t).unwrap();
        let q = tr.interpolate(t + dt_us).unwrap();
        let dp = (p.T_enu_sensor.translation.vector - q.T_enu_sensor.translation.vector).norm();
        // 30 m/s and 2 rad/s are far beyond this drive.
        prop_assert!(dp <= 30.0 * dt_us as f64 * 1e-6 + 1e-7, "{dp}");
        prop_assert!(p.T_enu_sensor.rotation.angle_to(&q.T_enu_sensor.rotation) <= 2.0 * dt_us as f64 * 1e-6 + 1e-7);
    }
}

#[test]
fn twelve_column_pose_row_is_reported() {
    let text = read_text(RADAR_0902);
    let mut lines: Vec<String> = text.lines().map(str::to_string).collect();
    let cut = lines[5].rfind(',').unwrap();
    lines[5].truncate(cut); // line 6 loses its last column
    let e = parse_pose_csv(&lines.join("\n"), RADAR_0902)
        .unwrap_err()
        .to_string();
    assert!(e.contains(RADAR_0902), "{e}");
    assert!(e.contains("line 6") && e.contains("found 12"), "{e}");
}

// ---------------------------------------------------------------- labels

#[test]
fn real_label_files_parse_with_expected_class_totals() {
    let dir = real("boreas-objects-v1/labels_detection");
    let mut files: Vec<PathBuf> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|x| x == "txt"))
        .collect();
    files.sort();
    assert_eq!(files.len(), 100);
    let (mut car, mut misc, mut ped, mut other) = (0, 0, 0, 0);
    for f in &files {
        let name = f.display().to_string();
        let text = std::fs::read_to_string(f).unwrap();
        let labels = parse_label_file(&text, &name).unwrap();
        for l in &labels {
            match l.class.as_str() {
                "Car" => car += 1,
                "Misc" => misc += 1,
                "Pedestrian" => ped += 1,
                _ => other += 1,
            }
            assert!(l.num_points.is_some() && l.score.is_none());
        }
        // Round trip: the file's own numbers are shortest representations, so
        // writing reproduces the values exactly.
        let mut out = String::new();
        write_label_file(&labels, &mut out);
        assert_eq!(
            parse_label_file(&out, "rewritten").unwrap(),
            labels,
            "{name}"
        );
    }
    assert_eq!((car, misc, ped, other), (2125, 23, 11, 0));
}

#[test]
fn nan_in_a_label_line_is_reported() {
    let rel = "boreas-objects-v1/labels_detection/1598986289111738.txt";
    let text = read_text(rel);
    let mut lines: Vec<String> = text.lines().map(str::to_string).collect();
    let mut f: Vec<String> = lines[2].split(' ').map(str::to_string).collect();
    f[6] = "NaN".into(); // y
    lines[2] = f.join(" ");
    let e = parse_label_file(&lines.join("\n"), rel)
        .unwrap_err()
        .to_string();
    assert!(e.contains(rel), "{e}");
    assert!(e.contains("line 3") && e.contains("field 7 (y)"), "{e}");
}

// ---------------------------------------------------------------- calibration

#[test]
fn real_calibrations_parse() {
    for rel in [
        "boreas-2021-09-02-11-42/calib/T_applanix_lidar.txt",
        "boreas-objects-v1/calib/T_applanix_lidar.txt",
        "boreas-objects-v1/calib/T_camera_lidar.txt",
        "boreas-objects-v1/calib/T_radar_lidar.txt",
    ] {
        let T = parse_transform_txt(&read_text(rel), rel).unwrap();
        let m = T.to_homogeneous();
        let r = m.fixed_view::<3, 3>(0, 0);
        assert!(
            (r.transpose() * r - nalgebra::Matrix3::identity())
                .abs()
                .max()
                < 1e-12,
            "{rel}"
        );
    }
    let T = parse_transform_txt(
        &read_text("boreas-objects-v1/calib/T_applanix_lidar.txt"),
        "T_applanix_lidar.txt",
    )
    .unwrap();
    // lidar x (forward) maps to applanix y (forward), lidar origin 0.45 m above.
    let x = T.rotation * Vector3::x();
    assert!((x - Vector3::y()).norm() < 1e-12);
    assert!((T.translation.vector.z - 0.45).abs() < 1e-15);
}

#[test]
fn projection_matrix_is_not_rigid() {
    let rel = "boreas-objects-v1/calib/P_camera.txt";
    let e = parse_transform_txt(&read_text(rel), rel)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains(rel) && e.contains("not a rigid transform"),
        "{e}"
    );
}

#[test]
fn non_rigid_calibration_is_reported() {
    let rel = "boreas-objects-v1/calib/T_radar_lidar.txt";
    // Shear the rotation block: entry (1, 2) of the first row.
    let text = read_text(rel).replacen("3.928988437170594095e-02", "2.0e-01", 1);
    let e = parse_transform_txt(&text, rel).unwrap_err().to_string();
    assert!(
        e.contains(rel) && e.contains("not a rigid transform"),
        "{e}"
    );
    assert!(e.contains("rows 1-3"), "{e}");
}

#[test]
fn non_4x4_calibration_is_reported() {
    let rel = "boreas-2021-09-02-11-42/calib/T_applanix_lidar.txt";
    let text = read_text(rel);
    // Line 3 loses its translation column.
    let mut lines: Vec<String> = text.lines().map(str::to_string).collect();
    let cut = lines[2].rfind(' ').unwrap();
    lines[2].truncate(cut);
    let e = parse_transform_txt(&lines.join("\n"), rel)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains(rel) && e.contains("line 3") && e.contains("found 3"),
        "{e}"
    );
    // Only three rows.
    let three: Vec<&str> = text.lines().take(3).collect();
    let e = parse_transform_txt(&three.join("\n"), rel)
        .unwrap_err()
        .to_string();
    assert!(e.contains(rel) && e.contains("found 3"), "{e}");
}
