//! `sensor_msgs/msg/PointCloud2` to Boreas lidar points, with the field
//! layout read from the message (names, offsets, datatypes, endianness,
//! point and row steps), never assumed.
//!
//! Fields used (first name found wins):
//! - `x`, `y`, `z`: required, `FLOAT32` or `FLOAT64`, lidar frame, m;
//! - intensity: `intensity`, `reflectivity`, `i` (any numeric type; 0 if absent);
//! - ring: `ring`, `laser_id`, `channel` (any numeric type; 0 if absent);
//! - per-point time: `t`, `time`, `time_offset`, `offset_time`, `timestamp`
//!   (0 if absent). Floating-point values are seconds, integers nanoseconds
//!   (Ouster `t`, Livox `offset_time`); relative to `header.stamp`, except
//!   floating-point values above 1e6 s, which are absolute (Hesai
//!   `timestamp`) and have the stamp subtracted. Boreas' `t` is relative to
//!   the file's (mid-scan) timestamp, which is the message's stamp.
//!
//! Points whose x, y or z is not finite (a non-dense cloud's holes) are
//! dropped; the count is returned.

use super::msgs::{PointCloud2, PointField, datatype};
use crate::boreas::LidarPoint;
use crate::{Error, Result};

/// Where each value sits in a point, as read from the message's fields.
#[derive(Debug, Clone, PartialEq)]
pub struct LidarFieldLayout {
    pub x: (usize, u8),
    pub y: (usize, u8),
    pub z: (usize, u8),
    pub intensity: Option<(usize, u8)>,
    pub ring: Option<(usize, u8)>,
    /// Offset, datatype and name of the time field.
    pub time: Option<(usize, u8, String)>,
}

const INTENSITY: [&str; 3] = ["intensity", "reflectivity", "i"];
const RING: [&str; 3] = ["ring", "laser_id", "channel"];
const TIME: [&str; 5] = ["t", "time", "time_offset", "offset_time", "timestamp"];

fn field_names(fields: &[PointField]) -> String {
    fields
        .iter()
        .map(|f| f.name.as_str())
        .collect::<Vec<_>>()
        .join(", ")
}

impl LidarFieldLayout {
    /// Reads the layout of `cloud`; `source` names the message in errors.
    pub fn of(cloud: &PointCloud2<'_>, source: &str) -> Result<Self> {
        let err =
            |field: String, m: String| Error::format(source, Some(format!("field {field}")), m);
        let step = cloud.point_step as usize;
        let find = |names: &[&str], float_only: bool| -> Result<Option<(usize, u8, String)>> {
            for name in names {
                if let Some((i, f)) = cloud
                    .fields
                    .iter()
                    .enumerate()
                    .find(|(_, f)| f.name == *name)
                {
                    let Some(size) = datatype::size(f.datatype) else {
                        return Err(err(
                            format!("fields[{i}].datatype"),
                            format!("`{name}` has unknown datatype {}", f.datatype),
                        ));
                    };
                    if float_only && !matches!(f.datatype, datatype::FLOAT32 | datatype::FLOAT64) {
                        return Err(err(
                            format!("fields[{i}].datatype"),
                            format!(
                                "`{name}` has datatype {}, expected FLOAT32 (7) or FLOAT64 (8)",
                                f.datatype
                            ),
                        ));
                    }
                    if f.offset as usize + size > step {
                        return Err(err(
                            format!("fields[{i}].offset"),
                            format!(
                                "`{name}` at offset {} ({size} bytes) does not fit in point_step {step}",
                                f.offset
                            ),
                        ));
                    }
                    return Ok(Some((f.offset as usize, f.datatype, name.to_string())));
                }
            }
            Ok(None)
        };
        let need = |name: &str| -> Result<(usize, u8)> {
            match find(&[name], true)? {
                Some((o, d, _)) => Ok((o, d)),
                None => Err(err(
                    "fields".into(),
                    format!(
                        "PointCloud2 has no `{name}` field (has: {}); x, y and z are required",
                        field_names(&cloud.fields)
                    ),
                )),
            }
        };
        Ok(LidarFieldLayout {
            x: need("x")?,
            y: need("y")?,
            z: need("z")?,
            intensity: find(&INTENSITY, false)?.map(|(o, d, _)| (o, d)),
            ring: find(&RING, false)?.map(|(o, d, _)| (o, d)),
            time: find(&TIME, false)?,
        })
    }
}

#[inline]
fn value(p: &[u8], (off, dt): (usize, u8), big: bool) -> f64 {
    macro_rules! rd {
        ($t:ty, $n:expr) => {{
            let mut a = [0u8; $n];
            a.copy_from_slice(&p[off..off + $n]);
            if big {
                <$t>::from_be_bytes(a)
            } else {
                <$t>::from_le_bytes(a)
            }
        }};
    }
    match dt {
        datatype::INT8 => p[off] as i8 as f64,
        datatype::UINT8 => p[off] as f64,
        datatype::INT16 => rd!(i16, 2) as f64,
        datatype::UINT16 => rd!(u16, 2) as f64,
        datatype::INT32 => rd!(i32, 4) as f64,
        datatype::UINT32 => rd!(u32, 4) as f64,
        datatype::FLOAT32 => rd!(f32, 4) as f64,
        _ => rd!(f64, 8),
    }
}

/// The cloud's points in the Boreas layout, and how many non-finite points
/// were dropped.
pub fn pointcloud_to_lidar_points(
    cloud: &PointCloud2<'_>,
    source: &str,
) -> Result<(Vec<LidarPoint>, usize)> {
    let err = |field: &str, m: String| Error::format(source, Some(format!("field {field}")), m);
    let layout = LidarFieldLayout::of(cloud, source)?;
    let (w, h, step, row) = (
        cloud.width as usize,
        cloud.height as usize,
        cloud.point_step as usize,
        cloud.row_step as usize,
    );
    if step == 0 && w * h > 0 {
        return Err(err("point_step", "is 0".into()));
    }
    if row < w * step {
        return Err(err(
            "row_step",
            format!("{row} is less than width {w} x point_step {step}"),
        ));
    }
    if cloud.data.len() < row * h {
        return Err(err(
            "data",
            format!(
                "has {} bytes, height {h} x row_step {row} needs {}",
                cloud.data.len(),
                row * h
            ),
        ));
    }
    let big = cloud.is_bigendian;
    let stamp_s = cloud.header.stamp.sec as f64 + cloud.header.stamp.nanosec as f64 * 1e-9;
    let mut out = Vec::with_capacity(w * h);
    let mut dropped = 0;
    for r in 0..h {
        let row_bytes = &cloud.data[r * row..r * row + w * step];
        for p in row_bytes.chunks_exact(step) {
            let (x, y, z) = (
                value(p, layout.x, big) as f32,
                value(p, layout.y, big) as f32,
                value(p, layout.z, big) as f32,
            );
            if !(x.is_finite() && y.is_finite() && z.is_finite()) {
                dropped += 1;
                continue;
            }
            let t_s = match &layout.time {
                None => 0.0,
                Some((o, dt, _)) => {
                    let v = value(p, (*o, *dt), big);
                    if matches!(*dt, datatype::FLOAT32 | datatype::FLOAT64) {
                        if v.abs() > 1e6 { v - stamp_s } else { v }
                    } else {
                        v * 1e-9
                    }
                }
            };
            out.push(LidarPoint {
                x,
                y,
                z,
                intensity: layout.intensity.map_or(0.0, |f| value(p, f, big) as f32),
                laser_id: layout.ring.map_or(0.0, |f| value(p, f, big) as f32),
                t_s: t_s as f32,
            });
        }
    }
    Ok((out, dropped))
}

/// The fields radlab writes: `x, y, z, intensity` float32, `ring` uint16,
/// `t` float64 seconds relative to the stamp; 32 bytes per point.
pub fn boreas_point_fields() -> Vec<PointField> {
    let f = |name: &str, offset, datatype| PointField {
        name: name.into(),
        offset,
        datatype,
        count: 1,
    };
    vec![
        f("x", 0, datatype::FLOAT32),
        f("y", 4, datatype::FLOAT32),
        f("z", 8, datatype::FLOAT32),
        f("intensity", 12, datatype::FLOAT32),
        f("ring", 16, datatype::UINT16),
        f("t", 24, datatype::FLOAT64),
    ]
}

/// Bytes per point of [`boreas_point_fields`].
pub const BOREAS_POINT_STEP: usize = 32;

/// Point data in the [`boreas_point_fields`] layout (little-endian).
pub fn lidar_points_to_data(points: &[LidarPoint]) -> Vec<u8> {
    let mut out = vec![0u8; points.len() * BOREAS_POINT_STEP];
    for (c, p) in out.chunks_exact_mut(BOREAS_POINT_STEP).zip(points) {
        c[0..4].copy_from_slice(&p.x.to_le_bytes());
        c[4..8].copy_from_slice(&p.y.to_le_bytes());
        c[8..12].copy_from_slice(&p.z.to_le_bytes());
        c[12..16].copy_from_slice(&p.intensity.to_le_bytes());
        c[16..18].copy_from_slice(&(p.laser_id as u16).to_le_bytes());
        c[24..32].copy_from_slice(&(p.t_s as f64).to_le_bytes());
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ros2::{CdrReader, Header, Time};

    fn cloud(fields: Vec<PointField>, step: u32, data: &[u8], n: u32) -> PointCloud2<'_> {
        PointCloud2 {
            header: Header {
                stamp: Time::from_us(1_000_000),
                frame_id: "lidar".into(),
            },
            height: 1,
            width: n,
            fields,
            is_bigendian: false,
            point_step: step,
            row_step: step * n,
            data,
            is_dense: true,
        }
    }

    #[test]
    fn boreas_layout_round_trips() {
        let pts: Vec<LidarPoint> = (0..50)
            .map(|i| LidarPoint {
                x: i as f32,
                y: -0.5 * i as f32,
                z: 1.0,
                intensity: 3.0,
                laser_id: (i % 32) as f32,
                t_s: -0.05 + 0.002 * i as f32,
            })
            .collect();
        let data = lidar_points_to_data(&pts);
        let c = cloud(boreas_point_fields(), BOREAS_POINT_STEP as u32, &data, 50);
        let bytes = c.encode();
        let back = PointCloud2::decode(&mut CdrReader::new(&bytes, "m").unwrap()).unwrap();
        assert_eq!(back, c);
        let (got, dropped) = pointcloud_to_lidar_points(&back, "m").unwrap();
        assert_eq!((got, dropped), (pts, 0));
    }

    #[test]
    fn other_layouts_are_read_from_the_fields() {
        // Ouster-like: x y z f32 at 0/4/8, t u32 ns at 12, reflectivity u16 at 16,
        // ring u8 at 18, step 20, big-endian.
        let fields = vec![
            PointField {
                name: "x".into(),
                offset: 0,
                datatype: datatype::FLOAT32,
                count: 1,
            },
            PointField {
                name: "y".into(),
                offset: 4,
                datatype: datatype::FLOAT32,
                count: 1,
            },
            PointField {
                name: "z".into(),
                offset: 8,
                datatype: datatype::FLOAT32,
                count: 1,
            },
            PointField {
                name: "t".into(),
                offset: 12,
                datatype: datatype::UINT32,
                count: 1,
            },
            PointField {
                name: "reflectivity".into(),
                offset: 16,
                datatype: datatype::UINT16,
                count: 1,
            },
            PointField {
                name: "ring".into(),
                offset: 18,
                datatype: datatype::UINT8,
                count: 1,
            },
        ];
        let mut data = vec![0u8; 40];
        for (i, c) in data.chunks_exact_mut(20).enumerate() {
            c[0..4].copy_from_slice(&(1.5f32 + i as f32).to_be_bytes());
            c[4..8].copy_from_slice(&2.0f32.to_be_bytes());
            c[8..12].copy_from_slice(&(if i == 1 { f32::NAN } else { 3.0f32 }).to_be_bytes());
            c[12..16].copy_from_slice(&50_000_000u32.to_be_bytes());
            c[16..18].copy_from_slice(&700u16.to_be_bytes());
            c[18] = 9;
        }
        let mut c = cloud(fields, 20, &data, 2);
        c.is_bigendian = true;
        let (pts, dropped) = pointcloud_to_lidar_points(&c, "m").unwrap();
        assert_eq!(dropped, 1);
        assert_eq!(pts.len(), 1);
        let p = pts[0];
        assert_eq!(
            (p.x, p.y, p.z, p.intensity, p.laser_id),
            (1.5, 2.0, 3.0, 700.0, 9.0)
        );
        assert!((p.t_s - 0.05).abs() < 1e-7);
    }

    #[test]
    fn missing_xyz_and_bad_sizes_name_the_field() {
        let mut fields = boreas_point_fields();
        fields.retain(|f| f.name != "z");
        let data = vec![0u8; 64];
        let e = pointcloud_to_lidar_points(
            &cloud(fields, 32, &data, 2),
            "bag: topic /lidar/points, message 3",
        )
        .unwrap_err()
        .to_string();
        assert!(
            e.contains("message 3") && e.contains("field fields") && e.contains("`z`"),
            "{e}"
        );
        let e = pointcloud_to_lidar_points(&cloud(boreas_point_fields(), 32, &data[..40], 2), "m")
            .unwrap_err()
            .to_string();
        assert!(e.contains("field data"), "{e}");
        let e = pointcloud_to_lidar_points(&cloud(boreas_point_fields(), 16, &data, 2), "m")
            .unwrap_err()
            .to_string();
        assert!(e.contains("does not fit in point_step"), "{e}");
    }
}
