//! Writes the fuzz seed corpora `fuzz/seeds/<target>/` from the real Boreas
//! files in `tests/data/real` and a short simulated drive.
//!
//! ```text
//! cargo run -p radlab-core --example fuzz_seeds            # writes fuzz/seeds
//! cargo run -p radlab-core --example fuzz_seeds -- OUT_DIR
//! ```
//!
//! Seeds are kept small so the fuzzer mutates quickly and the repository
//! grows little: real files are cut to their first lines or rows, radar
//! scans keep their real metadata but only the first bins of power. The
//! whole real files are replayed by `core/tests/fuzz_corpus.rs` instead.
//! Output is deterministic (the simulator is seeded).

use std::fs;
use std::path::{Path, PathBuf};

use radlab_core::boreas::{
    LidarPoint, RadarDecodeOptions, RadarScan, decode_lidar_bin, decode_radar_png,
    encode_lidar_bin, encode_radar_png, parse_pose_csv, parse_transform_txt,
};
use radlab_core::labels::LabelDocument;
use radlab_core::ros2::navtech::{
    FftAzimuth, RadarConfiguration, schema_text_config, schema_text_fft,
};
use radlab_core::ros2::pointcloud::{boreas_point_fields, lidar_points_to_data};
use radlab_core::ros2::{
    CdrWriter, CompressedImage, Header, Odometry, PointCloud2, PointField, TfMessage, Time,
    TransformStamped,
};
use radlab_core::sim::{MemorySink, SimConfig, simulate};

type Res<T = ()> = Result<T, Box<dyn std::error::Error>>;

fn main() -> Res {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let out = std::env::args()
        .nth(1)
        .map(PathBuf::from)
        .unwrap_or_else(|| root.join("fuzz/seeds"));
    let real = root.join("tests/data/real");
    let mut sink = MemorySink::default();
    simulate(
        &SimConfig {
            scenario: "urban".parse()?,
            seconds: 0.5,
            seed: 1,
            tiny_lidar: true,
            ..SimConfig::default()
        },
        &mut sink,
    )?;
    let sim = |rel: &str| -> Res<&[u8]> {
        Ok(sink
            .files
            .get(rel)
            .ok_or_else(|| format!("the simulator wrote no {rel}"))?)
    };
    let sim_first = |prefix: &str| -> Res<&[u8]> {
        Ok(sink
            .files
            .iter()
            .find(|(k, _)| k.starts_with(prefix))
            .map(|(_, v)| v.as_slice())
            .ok_or_else(|| format!("the simulator wrote nothing under {prefix}"))?)
    };
    let mut w = Writer { out, files: 0 };

    // radar_png: real and simulated metadata, power cut to 64 bins.
    let real_png = fs::read(real.join("ras6_polar_stationary.png"))?;
    let opts = RadarDecodeOptions::default();
    let real_scan = decode_radar_png(&real_png, "real", &opts)?;
    w.put(
        "radar_png",
        "real_ras6_200rows_64bins.png",
        &small_scan(&real_scan, 200, 64)?,
    )?;
    w.put("radar_png", "real_ras6_head_4k.png", &real_png[..4096])?;
    let sim_scan = decode_radar_png(sim_first("radar/")?, "sim", &opts)?;
    w.put(
        "radar_png",
        "sim_ras6_200rows_16bins.png",
        &small_scan(&sim_scan, 200, 16)?,
    )?;
    let mut cir = sim_scan.clone();
    cir.num_bins = 3360;
    cir.power = (0..cir.num_azimuths())
        .flat_map(|r| {
            let row = sim_scan.row_power(r);
            row[..3360].to_vec()
        })
        .collect();
    w.put(
        "radar_png",
        "sim_cir204_200rows_8bins.png",
        &small_scan(&cir, 200, 8)?,
    )?;

    // lidar_bin: simulated points (Boreas has no real .bin in tests/data).
    let points = decode_lidar_bin(sim_first("lidar/")?, "sim")?;
    let mut bin = Vec::new();
    encode_lidar_bin(&points[..40], &mut bin);
    w.put("lidar_bin", "sim_40_points.bin", &bin)?;
    w.put("lidar_bin", "sim_2_points_and_a_half.bin", &bin[..60])?;

    // pose_csv: the first rows of the real files (µs) and the simulator's
    // seconds file.
    let head = |bytes: &[u8], lines: usize| -> Vec<u8> {
        let text = String::from_utf8_lossy(bytes);
        text.lines()
            .take(lines)
            .flat_map(|l| format!("{l}\n").into_bytes())
            .collect()
    };
    for (name, rel) in [
        (
            "real_objects_lidar_poses.csv",
            "boreas-objects-v1/applanix/lidar_poses.csv",
        ),
        (
            "real_2021_radar_poses.csv",
            "boreas-2021-09-02-11-42/applanix/radar_poses.csv",
        ),
    ] {
        w.put("pose_csv", name, &head(&fs::read(real.join(rel))?, 5))?;
    }
    w.put(
        "pose_csv",
        "sim_gps_seconds.csv",
        &head(sim("applanix/gps_post_process.csv")?, 4),
    )?;
    w.put(
        "pose_csv",
        "sim_lidar_poses.csv",
        &head(sim("applanix/lidar_poses.csv")?, 3),
    )?;

    // calib: every real calibration file and the simulator's.
    for name in [
        "P_camera.txt",
        "T_applanix_lidar.txt",
        "T_camera_lidar.txt",
        "T_radar_lidar.txt",
    ] {
        let bytes = fs::read(real.join("boreas-objects-v1/calib").join(name))?;
        w.put("calib", &format!("real_objects_{name}"), &bytes)?;
    }
    w.put(
        "calib",
        "sim_misc_calibrations.yaml",
        sim("calib/misc_calibrations.yaml")?,
    )?;
    w.put(
        "calib",
        "sim_T_radar_lidar.txt",
        sim("calib/T_radar_lidar.txt")?,
    )?;

    // boreas_labels: the three smallest real label files and a detector view.
    let mut labels: Vec<_> = fs::read_dir(real.join("boreas-objects-v1/labels_detection"))?
        .map(|e| e.map(|e| e.path()))
        .collect::<Result<_, _>>()?;
    labels.sort_by_key(|p| (fs::metadata(p).map(|m| m.len()).unwrap_or(0), p.clone()));
    for p in &labels[..3] {
        let name = p
            .file_name()
            .and_then(|n| n.to_str())
            .unwrap_or("label.txt");
        w.put("boreas_labels", &format!("real_{name}"), &fs::read(p)?)?;
    }
    w.put(
        "boreas_labels",
        "sim_detections.txt",
        &head(sim_first("detections/")?, 6),
    )?;

    // radlab_json: the simulator's truth documents cut to two scans.
    for name in ["radar_boxes.json", "lidar_boxes.json"] {
        let mut doc = LabelDocument::from_json_slice(sim(&format!("groundtruth/{name}"))?, name)?;
        doc.scans.truncate(2);
        for s in &mut doc.scans {
            s.boxes.truncate(3);
        }
        w.put(
            "radlab_json",
            &format!("sim_{name}"),
            &serde_json::to_vec_pretty(&doc)?,
        )?;
    }

    // ros2_msgs (first byte: 0 PointCloud2, 1 CompressedImage, 2 Odometry,
    // 3 TFMessage) and ros2_pointcloud (the message alone).
    let header = |t_us: i64, frame: &str| Header {
        stamp: Time::from_us(t_us),
        frame_id: frame.into(),
    };
    let pts = &points[..16];
    let data = lidar_points_to_data(pts);
    let cloud = PointCloud2 {
        header: header(1_733_239_500_137_000, "lidar"),
        height: 1,
        width: pts.len() as u32,
        fields: boreas_point_fields(),
        is_bigendian: false,
        point_step: 32,
        row_step: 32 * pts.len() as u32,
        data: &data,
        is_dense: true,
    };
    let ouster = ouster_like(pts);
    let ouster_cloud = PointCloud2 {
        header: header(1_733_239_500_137_000, "os_lidar"),
        height: 2,
        width: (pts.len() / 2) as u32,
        fields: ouster.0,
        is_bigendian: false,
        point_step: 24,
        row_step: 24 * (pts.len() / 2) as u32,
        data: &ouster.1,
        is_dense: false,
    };
    w.put("ros2_pointcloud", "sim_boreas_layout.cdr", &cloud.encode())?;
    w.put(
        "ros2_pointcloud",
        "sim_ouster_layout.cdr",
        &ouster_cloud.encode(),
    )?;
    let image = CompressedImage {
        header: header(real_scan.timestamp_us(), "radar"),
        format: "png".into(),
        data: &real_png[..256],
    };
    let pose_text = fs::read_to_string(real.join("boreas-objects-v1/applanix/lidar_poses.csv"))?;
    let pose = parse_pose_csv(&pose_text, "lidar_poses.csv")?
        .into_iter()
        .next()
        .ok_or("no pose row")?;
    let odom = Odometry::from_pose_sample(&pose, "enu", "lidar");
    let calib = |rel: &str| -> Res<_> {
        Ok(parse_transform_txt(
            &fs::read_to_string(real.join(rel))?,
            rel,
        )?)
    };
    let tf = TfMessage {
        transforms: vec![
            TransformStamped::from_isometry(
                "applanix",
                "lidar",
                &calib("boreas-objects-v1/calib/T_applanix_lidar.txt")?,
                Time::default(),
            ),
            TransformStamped::from_isometry(
                "radar",
                "lidar",
                &calib("boreas-objects-v1/calib/T_radar_lidar.txt")?,
                Time::default(),
            ),
        ],
    };
    for (kind, name, bytes) in [
        (0u8, "sim_pointcloud2.cdr", cloud.encode()),
        (1, "real_compressed_image.cdr", image.encode()),
        (2, "real_odometry.cdr", odom.encode()),
        (3, "real_tf.cdr", tf.encode()),
    ] {
        w.put("ros2_msgs", name, &[&[kind][..], &bytes].concat())?;
    }

    // navtech (first byte: 0 FFT, 1 configuration, 2 native configuration,
    // else schema text, NUL, message): one real azimuth cut to 64 bins.
    let fft = FftAzimuth {
        header: header(real_scan.timestamps_us[0], "radar"),
        azimuth: real_scan.encoders[0],
        angle_deg: real_scan.azimuth_rad(0).to_degrees(),
        sweep_counter: 1,
        ntp_seconds: (real_scan.timestamps_us[0] / 1_000_000) as u32,
        ntp_split_seconds: 0,
        data: &real_scan.row_power(0)[..64],
    };
    let config = RadarConfiguration {
        header: header(real_scan.timestamps_us[0], "radar"),
        azimuth_samples: 400,
        encoder_size: 5600,
        bin_size_m: real_scan.resolution_m,
        range_in_bins: 6848,
        expected_rotation_rate: 4,
    };
    let mut native = CdrWriter::new();
    // std_msgs/Header: stamp (sec, nanosec), frame_id.
    native.i32(config.header.stamp.sec);
    native.u32(config.header.stamp.nanosec);
    native.string(&config.header.frame_id);
    for v in [400u16, 5600, 0] {
        native.u16(v);
    }
    native.f32(438.1);
    native.u16(6848);
    native.u16(4);
    native.f32(1.0);
    native.f32(0.0);
    w.put(
        "navtech",
        "real_fft.cdr",
        &[&[0u8][..], &fft.encode().unwrap()].concat(),
    )?;
    w.put(
        "navtech",
        "config.cdr",
        &[&[1u8][..], &config.encode()].concat(),
    )?;
    w.put(
        "navtech",
        "native_config.cdr",
        &[&[2u8][..], &native.finish()].concat(),
    )?;
    let custom = [
        &[3u8][..],
        schema_text_fft().as_bytes(),
        &[0],
        &fft.encode().unwrap(),
    ]
    .concat();
    w.put("navtech", "schema_and_real_fft.bin", &custom)?;
    let custom = [
        &[3u8][..],
        schema_text_config().as_bytes(),
        &[0],
        &config.encode(),
    ]
    .concat();
    w.put("navtech", "schema_and_config.bin", &custom)?;

    eprintln!("wrote {} seed files under {}", w.files, w.out.display());
    Ok(())
}

/// `scan` cut to its first `rows` rows, with the power after the first
/// `bins` bins zeroed (so the PNG compresses to a few KB).
fn small_scan(scan: &RadarScan, rows: usize, bins: usize) -> Res<Vec<u8>> {
    let mut s = scan.clone();
    s.timestamps_us.truncate(rows);
    s.encoders.truncate(rows);
    s.chirp_bytes.truncate(rows);
    s.power.truncate(rows * s.num_bins);
    for row in s.power.chunks_exact_mut(s.num_bins) {
        row[bins..].fill(0);
    }
    Ok(encode_radar_png(&s)?)
}

/// An Ouster-like layout: x, y, z, intensity float32, `t` uint32 ns, `ring`
/// uint16, 24 bytes per point.
fn ouster_like(pts: &[LidarPoint]) -> (Vec<PointField>, Vec<u8>) {
    let f = |name: &str, offset, datatype| PointField {
        name: name.into(),
        offset,
        datatype,
        count: 1,
    };
    use radlab_core::ros2::msgs::datatype::{FLOAT32, UINT16, UINT32};
    let fields = vec![
        f("x", 0, FLOAT32),
        f("y", 4, FLOAT32),
        f("z", 8, FLOAT32),
        f("intensity", 12, FLOAT32),
        f("t", 16, UINT32),
        f("ring", 20, UINT16),
    ];
    let mut data = Vec::with_capacity(24 * pts.len());
    for p in pts {
        for v in [p.x, p.y, p.z, p.intensity] {
            data.extend_from_slice(&v.to_le_bytes());
        }
        data.extend_from_slice(&((p.t_s.abs() * 1e9) as u32).to_le_bytes());
        data.extend_from_slice(&(p.laser_id as u16).to_le_bytes());
        data.extend_from_slice(&[0, 0]);
    }
    (fields, data)
}

struct Writer {
    out: PathBuf,
    files: usize,
}

impl Writer {
    fn put(&mut self, target: &str, name: &str, bytes: &[u8]) -> Res {
        let dir = self.out.join(target);
        fs::create_dir_all(&dir)?;
        fs::write(dir.join(name), bytes)?;
        self.files += 1;
        Ok(())
    }
}
