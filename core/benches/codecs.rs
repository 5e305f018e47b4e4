//! Throughput of the Boreas codecs (plain `main`, std::time::Instant).
//!
//! `cargo bench -p radlab-core --bench codecs`. Reads the real RAS6 scan from
//! tests/data/real (see `tests/support/paths.rs`).

use std::hint::black_box;
use std::time::{Duration, Instant};

use radlab_core::boreas::{
    CartesianGrid, CartesianParams, LidarPoint, RadarDecodeOptions, decode_lidar_bin,
    decode_radar_png, encode_lidar_bin, encode_radar_png, render_cartesian,
};

#[path = "../../tests/support/paths.rs"]
mod paths;

/// Runs `f` repeatedly for at least `min_time` (after one warm-up call) and
/// returns the best-of-batches mean time per call.
fn time_it(min_time: Duration, mut f: impl FnMut()) -> Duration {
    f();
    let mut best = Duration::MAX;
    let start = Instant::now();
    while start.elapsed() < min_time {
        let t = Instant::now();
        let n = 5;
        for _ in 0..n {
            f();
        }
        best = best.min(t.elapsed() / n);
    }
    best
}

fn bare_png_decode(bytes: &[u8]) -> Vec<u8> {
    let mut reader = png::Decoder::new(std::io::Cursor::new(bytes))
        .read_info()
        .unwrap();
    let mut buf = vec![0; reader.output_buffer_size().unwrap()];
    reader.next_frame(&mut buf).unwrap();
    buf
}

fn main() {
    let path = paths::fixtures().join("data/real/ras6_polar_stationary.png");
    let bytes = std::fs::read(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let opts = RadarDecodeOptions::default();
    let budget = Duration::from_secs(3);

    let bare = time_it(budget, || {
        black_box(bare_png_decode(black_box(&bytes)));
    });
    let ours = time_it(budget, || {
        black_box(decode_radar_png(black_box(&bytes), "bench", &opts).unwrap());
    });
    println!(
        "radar decode+parse (RAS6 400x6859, {} bytes): {:.2} ms/scan = {:.1} scans/s",
        bytes.len(),
        ours.as_secs_f64() * 1e3,
        1.0 / ours.as_secs_f64()
    );
    println!(
        "bare png decode of the same file:              {:.2} ms/scan = {:.1} scans/s",
        bare.as_secs_f64() * 1e3,
        1.0 / bare.as_secs_f64()
    );
    println!(
        "ratio decode_radar_png / bare png:             {:.3}",
        ours.as_secs_f64() / bare.as_secs_f64()
    );

    let scan = decode_radar_png(&bytes, "bench", &opts).unwrap();
    let mut encoded_len = 0;
    let enc = time_it(budget, || {
        let png = encode_radar_png(black_box(&scan)).unwrap();
        encoded_len = png.len();
        black_box(png);
    });
    println!(
        "radar encode (fast compression, {} bytes out): {:.2} ms/scan = {:.1} scans/s",
        encoded_len,
        enc.as_secs_f64() * 1e3,
        1.0 / enc.as_secs_f64()
    );

    let n_points = 1_000_000;
    let points: Vec<LidarPoint> = (0..n_points)
        .map(|i| {
            let f = i as f32;
            LidarPoint {
                x: (f * 0.001).sin() * 50.0,
                y: (f * 0.001).cos() * 50.0,
                z: (f * 1e-4) % 3.0,
                intensity: f % 255.0,
                laser_id: (i % 128) as f32,
                t_s: (f / n_points as f32) * 0.1 - 0.05,
            }
        })
        .collect();
    let mut lidar_bytes = Vec::new();
    encode_lidar_bin(&points, &mut lidar_bytes);
    let dec = time_it(budget, || {
        black_box(decode_lidar_bin(black_box(&lidar_bytes), "bench").unwrap());
    });
    println!(
        "lidar decode (1M points, 24 MB):               {:.2} ms = {:.1} M points/s",
        dec.as_secs_f64() * 1e3,
        n_points as f64 / dec.as_secs_f64() / 1e6
    );
    let mut out = Vec::new();
    let lenc = time_it(budget, || {
        out.clear();
        encode_lidar_bin(black_box(&points), &mut out);
        black_box(&out);
    });
    println!(
        "lidar encode (1M points):                      {:.2} ms = {:.1} M points/s",
        lenc.as_secs_f64() * 1e3,
        n_points as f64 / lenc.as_secs_f64() / 1e6
    );

    let params = CartesianParams::default();
    let fresh = time_it(budget, || {
        black_box(render_cartesian(black_box(&scan), &params));
    });
    let grid = CartesianGrid::new(&params);
    let mut img = Vec::new();
    let reused = time_it(budget, || {
        grid.render_into(black_box(&scan), &mut img);
        black_box(&img);
    });
    let big = CartesianParams {
        resolution_m: 0.05,
        width_px: 3000,
    };
    let big_grid = CartesianGrid::new(&big);
    let big_time = time_it(budget, || {
        big_grid.render_into(black_box(&scan), &mut img);
        black_box(&img);
    });
    let big_reference = time_it(budget, || {
        black_box(big_grid.render_reference(black_box(&scan)));
    });
    println!(
        "cartesian 3000x3000 @0.05 m: CartesianGrid reused {:.2} ms/scan (the reference {:.2} ms/scan)",
        big_time.as_secs_f64() * 1e3,
        big_reference.as_secs_f64() * 1e3
    );
    let reference = time_it(budget, || {
        black_box(grid.render_reference(black_box(&scan)));
    });
    println!(
        "cartesian 640x640 @0.2384 m: render_cartesian {:.2} ms/scan, CartesianGrid reused {:.2} ms/scan \
         (the row-major reference render {:.2} ms/scan)",
        fresh.as_secs_f64() * 1e3,
        reused.as_secs_f64() * 1e3,
        reference.as_secs_f64() * 1e3
    );
}
