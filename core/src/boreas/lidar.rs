//! Boreas Velodyne lidar `.bin` files (docs/design/boreas-format.md §5).
//!
//! Raw little-endian `f32`, six per point: `x, y, z` (m, lidar frame),
//! `intensity`, `laser_id` (ring), `t` (s, offset from the file's mid-scan
//! timestamp). 24 bytes per point, no header.

use crate::{Error, Result};

/// One Velodyne point as stored on disk.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct LidarPoint {
    /// Lidar-frame x, m.
    pub x: f32,
    /// Lidar-frame y, m.
    pub y: f32,
    /// Lidar-frame z, m.
    pub z: f32,
    /// Return intensity (sensor units).
    pub intensity: f32,
    /// Laser (ring) number, stored as a float.
    pub laser_id: f32,
    /// Time of the point, s, relative to the file's (mid-scan) timestamp.
    pub t_s: f32,
}

/// Bytes per point on disk.
pub const LIDAR_POINT_BYTES: usize = 24;

#[inline]
fn f32_at(b: &[u8], i: usize) -> f32 {
    f32::from_le_bytes([b[i], b[i + 1], b[i + 2], b[i + 3]])
}

/// Decodes a Velodyne `.bin` file. A length that is not a multiple of 24
/// bytes, or a point with a non-finite x, y or z, is an error naming
/// `source_name` and the point index.
pub fn decode_lidar_bin(bytes: &[u8], source_name: &str) -> Result<Vec<LidarPoint>> {
    if !bytes.len().is_multiple_of(LIDAR_POINT_BYTES) {
        return Err(Error::format(
            source_name,
            Some(format!(
                "byte {}",
                bytes.len() - bytes.len() % LIDAR_POINT_BYTES
            )),
            format!(
                "file length {} bytes is not a multiple of {LIDAR_POINT_BYTES} bytes per point ({} trailing bytes)",
                bytes.len(),
                bytes.len() % LIDAR_POINT_BYTES
            ),
        ));
    }
    let mut points = Vec::with_capacity(bytes.len() / LIDAR_POINT_BYTES);
    let mut all_finite = true;
    for c in bytes.chunks_exact(LIDAR_POINT_BYTES) {
        let p = LidarPoint {
            x: f32_at(c, 0),
            y: f32_at(c, 4),
            z: f32_at(c, 8),
            intensity: f32_at(c, 12),
            laser_id: f32_at(c, 16),
            t_s: f32_at(c, 20),
        };
        all_finite &= p.x.is_finite() & p.y.is_finite() & p.z.is_finite();
        points.push(p);
    }
    if !all_finite {
        let (i, p) = points
            .iter()
            .enumerate()
            .find(|(_, p)| !(p.x.is_finite() && p.y.is_finite() && p.z.is_finite()))
            .expect("a non-finite point exists");
        return Err(Error::format(
            source_name,
            Some(format!("point {i}")),
            format!("non-finite coordinates x={}, y={}, z={}", p.x, p.y, p.z),
        ));
    }
    Ok(points)
}

/// Appends `points` to `out` in the Velodyne `.bin` layout.
pub fn encode_lidar_bin(points: &[LidarPoint], out: &mut Vec<u8>) {
    let start = out.len();
    out.resize(start + points.len() * LIDAR_POINT_BYTES, 0);
    for (c, p) in out[start..].chunks_exact_mut(LIDAR_POINT_BYTES).zip(points) {
        for (k, v) in [p.x, p.y, p.z, p.intensity, p.laser_id, p.t_s]
            .into_iter()
            .enumerate()
        {
            c[4 * k..4 * k + 4].copy_from_slice(&v.to_le_bytes());
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip() {
        let pts: Vec<LidarPoint> = (0..100)
            .map(|i| LidarPoint {
                x: i as f32 * 0.5,
                y: -(i as f32),
                z: 1.25,
                intensity: 7.0,
                laser_id: (i % 128) as f32,
                t_s: -0.05 + i as f32 * 1e-3,
            })
            .collect();
        let mut bytes = Vec::new();
        encode_lidar_bin(&pts, &mut bytes);
        assert_eq!(bytes.len(), 100 * LIDAR_POINT_BYTES);
        assert_eq!(decode_lidar_bin(&bytes, "a.bin").unwrap(), pts);
    }

    #[test]
    fn bad_length_and_nan() {
        let e = decode_lidar_bin(&[0u8; 25], "b.bin")
            .unwrap_err()
            .to_string();
        assert!(e.contains("b.bin") && e.contains("multiple of 24"), "{e}");
        let mut pts = vec![LidarPoint::default(); 5];
        pts[3].y = f32::NAN;
        let mut bytes = Vec::new();
        encode_lidar_bin(&pts, &mut bytes);
        let e = decode_lidar_bin(&bytes, "c.bin").unwrap_err().to_string();
        assert!(e.contains("c.bin") && e.contains("point 3"), "{e}");
    }
}

#[cfg(test)]
mod proptests {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        // No regression files: this crate keeps its property tests stateless.
        #![proptest_config(ProptestConfig::default())]
        /// Decoding then encoding reproduces the bytes exactly (finite x, y, z).
        #[test]
        fn bytes_round_trip(raw in prop::collection::vec(any::<[f32; 6]>(), 0..200)) {
            let mut bytes = Vec::new();
            for p in &raw {
                for (k, v) in p.iter().enumerate() {
                    let v = if k < 3 && !v.is_finite() { 1.0 } else { *v };
                    bytes.extend_from_slice(&v.to_le_bytes());
                }
            }
            let points = decode_lidar_bin(&bytes, "p.bin").unwrap();
            prop_assert_eq!(points.len(), raw.len());
            let mut out = Vec::new();
            encode_lidar_bin(&points, &mut out);
            prop_assert_eq!(out, bytes);
        }
    }
}
