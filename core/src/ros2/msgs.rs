//! The ROS 2 message types radlab reads, with CDR decode and encode, the
//! schema names and the `ros2msg` schema texts a bag carries.

use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion, Vector3};

use super::cdr::{CdrReader, CdrWriter};
use crate::boreas::PoseSample;
use crate::{Error, Result};

/// `builtin_interfaces/msg/Time`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Time {
    pub sec: i32,
    pub nanosec: u32,
}

impl Time {
    /// The instant `t_us` µs after the Unix epoch.
    pub fn from_us(t_us: i64) -> Time {
        Time {
            sec: t_us.div_euclid(1_000_000) as i32,
            nanosec: (t_us.rem_euclid(1_000_000) * 1000) as u32,
        }
    }
    /// Microseconds since the epoch, rounded down to the microsecond.
    pub fn to_us(&self) -> i64 {
        self.sec as i64 * 1_000_000 + (self.nanosec / 1000) as i64
    }
    fn read(r: &mut CdrReader<'_>, field: &str) -> Result<Time> {
        let sec = r.i32(&format!("{field}.sec"))?;
        let nanosec = r.u32(&format!("{field}.nanosec"))?;
        if nanosec >= 1_000_000_000 {
            return Err(r.error(
                &format!("{field}.nanosec"),
                format!("{nanosec} is not below 1e9"),
            ));
        }
        Ok(Time { sec, nanosec })
    }
    fn write(&self, w: &mut CdrWriter) {
        w.i32(self.sec);
        w.u32(self.nanosec);
    }
}

/// `std_msgs/msg/Header`.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Header {
    pub stamp: Time,
    pub frame_id: String,
}

impl Header {
    pub(crate) fn read(r: &mut CdrReader<'_>, field: &str) -> Result<Header> {
        Ok(Header {
            stamp: Time::read(r, &format!("{field}.stamp"))?,
            frame_id: r.string(&format!("{field}.frame_id"))?,
        })
    }
    pub(crate) fn write(&self, w: &mut CdrWriter) {
        self.stamp.write(w);
        w.string(&self.frame_id);
    }
}

/// `sensor_msgs/msg/PointField`.
#[derive(Debug, Clone, PartialEq)]
pub struct PointField {
    pub name: String,
    pub offset: u32,
    /// `INT8 = 1, UINT8 = 2, INT16 = 3, UINT16 = 4, INT32 = 5, UINT32 = 6,
    /// FLOAT32 = 7, FLOAT64 = 8`.
    pub datatype: u8,
    pub count: u32,
}

/// PointField datatypes.
pub mod datatype {
    pub const INT8: u8 = 1;
    pub const UINT8: u8 = 2;
    pub const INT16: u8 = 3;
    pub const UINT16: u8 = 4;
    pub const INT32: u8 = 5;
    pub const UINT32: u8 = 6;
    pub const FLOAT32: u8 = 7;
    pub const FLOAT64: u8 = 8;

    /// Bytes of one value, `None` for an unknown datatype.
    pub fn size(d: u8) -> Option<usize> {
        match d {
            INT8 | UINT8 => Some(1),
            INT16 | UINT16 => Some(2),
            INT32 | UINT32 | FLOAT32 => Some(4),
            FLOAT64 => Some(8),
            _ => None,
        }
    }
}

/// `sensor_msgs/msg/PointCloud2` (the point data borrowed from the message).
#[derive(Debug, Clone, PartialEq)]
pub struct PointCloud2<'a> {
    pub header: Header,
    pub height: u32,
    pub width: u32,
    pub fields: Vec<PointField>,
    pub is_bigendian: bool,
    pub point_step: u32,
    pub row_step: u32,
    pub data: &'a [u8],
    pub is_dense: bool,
}

impl<'a> PointCloud2<'a> {
    pub const SCHEMA: &'static str = "sensor_msgs/msg/PointCloud2";

    pub fn decode(r: &mut CdrReader<'a>) -> Result<Self> {
        let header = Header::read(r, "header")?;
        let height = r.u32("height")?;
        let width = r.u32("width")?;
        let n = r.seq_len("fields", 13)?;
        let mut fields = Vec::with_capacity(n);
        for i in 0..n {
            fields.push(PointField {
                name: r.string(&format!("fields[{i}].name"))?,
                offset: r.u32(&format!("fields[{i}].offset"))?,
                datatype: r.u8(&format!("fields[{i}].datatype"))?,
                count: r.u32(&format!("fields[{i}].count"))?,
            });
        }
        Ok(PointCloud2 {
            header,
            height,
            width,
            fields,
            is_bigendian: r.bool("is_bigendian")?,
            point_step: r.u32("point_step")?,
            row_step: r.u32("row_step")?,
            data: r.bytes("data")?,
            is_dense: r.bool("is_dense")?,
        })
    }

    pub fn encode(&self) -> Vec<u8> {
        let mut w = CdrWriter::with_capacity(self.data.len() + 256);
        self.header.write(&mut w);
        w.u32(self.height);
        w.u32(self.width);
        w.u32(self.fields.len() as u32);
        for f in &self.fields {
            w.string(&f.name);
            w.u32(f.offset);
            w.u8(f.datatype);
            w.u32(f.count);
        }
        w.bool(self.is_bigendian);
        w.u32(self.point_step);
        w.u32(self.row_step);
        w.bytes(self.data);
        w.bool(self.is_dense);
        w.finish()
    }
}

/// `sensor_msgs/msg/CompressedImage` (the image bytes borrowed).
#[derive(Debug, Clone, PartialEq)]
pub struct CompressedImage<'a> {
    pub header: Header,
    pub format: String,
    pub data: &'a [u8],
}

impl<'a> CompressedImage<'a> {
    pub const SCHEMA: &'static str = "sensor_msgs/msg/CompressedImage";

    pub fn decode(r: &mut CdrReader<'a>) -> Result<Self> {
        Ok(CompressedImage {
            header: Header::read(r, "header")?,
            format: r.string("format")?,
            data: r.bytes("data")?,
        })
    }
    pub fn encode(&self) -> Vec<u8> {
        let mut w = CdrWriter::with_capacity(self.data.len() + 64);
        self.header.write(&mut w);
        w.string(&self.format);
        w.bytes(self.data);
        w.finish()
    }
}

/// `nav_msgs/msg/Odometry`: the pose of `child_frame_id` in
/// `header.frame_id`, the twist in `child_frame_id` axes.
#[derive(Debug, Clone, PartialEq)]
pub struct Odometry {
    pub header: Header,
    pub child_frame_id: String,
    pub position: [f64; 3],
    /// `x, y, z, w` as in `geometry_msgs/msg/Quaternion`.
    pub orientation_xyzw: [f64; 4],
    pub pose_covariance: [f64; 36],
    pub linear_mps: [f64; 3],
    pub angular_radps: [f64; 3],
    pub twist_covariance: [f64; 36],
}

impl Odometry {
    pub const SCHEMA: &'static str = "nav_msgs/msg/Odometry";

    pub fn decode(r: &mut CdrReader<'_>) -> Result<Self> {
        Ok(Odometry {
            header: Header::read(r, "header")?,
            child_frame_id: r.string("child_frame_id")?,
            position: r.f64_array("pose.pose.position")?,
            orientation_xyzw: r.f64_array("pose.pose.orientation")?,
            pose_covariance: r.f64_array("pose.covariance")?,
            linear_mps: r.f64_array("twist.twist.linear")?,
            angular_radps: r.f64_array("twist.twist.angular")?,
            twist_covariance: r.f64_array("twist.covariance")?,
        })
    }
    pub fn encode(&self) -> Vec<u8> {
        let mut w = CdrWriter::with_capacity(800);
        self.header.write(&mut w);
        w.string(&self.child_frame_id);
        w.f64s(&self.position);
        w.f64s(&self.orientation_xyzw);
        w.f64s(&self.pose_covariance);
        w.f64s(&self.linear_mps);
        w.f64s(&self.angular_radps);
        w.f64s(&self.twist_covariance);
        w.finish()
    }

    /// The Boreas pose sample this message carries: `T_enu_sensor` from the
    /// pose, `v_enu = C_enu_sensor · v_body` and the body angular velocity.
    /// A quaternion whose norm is not 1 within 1e-6 or a non-finite value is
    /// an error naming the field.
    pub fn to_pose_sample(&self, source: &str) -> Result<PoseSample> {
        let field_err =
            |field: &str, m: String| Error::format(source, Some(format!("field {field}")), m);
        for (name, v) in [
            ("pose.pose.position", &self.position[..]),
            ("pose.pose.orientation", &self.orientation_xyzw[..]),
            ("twist.twist.linear", &self.linear_mps[..]),
            ("twist.twist.angular", &self.angular_radps[..]),
        ] {
            if v.iter().any(|x| !x.is_finite()) {
                return Err(field_err(name, format!("non-finite value in {v:?}")));
            }
        }
        let rotation = unit_quaternion(&self.orientation_xyzw)
            .map_err(|m| field_err("pose.pose.orientation", m))?;
        let [x, y, z] = self.position;
        let t_enu_sensor = Isometry3::from_parts(Translation3::new(x, y, z), rotation);
        let [vx, vy, vz] = self.linear_mps;
        let [wx, wy, wz] = self.angular_radps;
        Ok(PoseSample {
            t_us: self.header.stamp.to_us(),
            v_enu_mps: rotation * Vector3::new(vx, vy, vz),
            w_sensor_radps: Vector3::new(wx, wy, wz),
            T_enu_sensor: t_enu_sensor,
        })
    }

    /// The message for a Boreas pose sample (inverse of
    /// [`Self::to_pose_sample`]), zero covariances.
    pub fn from_pose_sample(p: &PoseSample, world_frame: &str, sensor_frame: &str) -> Odometry {
        let q = p.T_enu_sensor.rotation.quaternion();
        let t = p.T_enu_sensor.translation.vector;
        let v = p.body_velocity_mps();
        let w = p.w_sensor_radps;
        Odometry {
            header: Header {
                stamp: Time::from_us(p.t_us),
                frame_id: world_frame.into(),
            },
            child_frame_id: sensor_frame.into(),
            position: [t.x, t.y, t.z],
            orientation_xyzw: [q.i, q.j, q.k, q.w],
            pose_covariance: [0.0; 36],
            linear_mps: [v.x, v.y, v.z],
            angular_radps: [w.x, w.y, w.z],
            twist_covariance: [0.0; 36],
        }
    }
}

fn unit_quaternion(xyzw: &[f64; 4]) -> std::result::Result<UnitQuaternion<f64>, String> {
    let [x, y, z, w] = *xyzw;
    let q = Quaternion::new(w, x, y, z);
    let n = q.norm();
    if (n - 1.0).abs() > 1e-6 {
        return Err(format!(
            "quaternion (x {x}, y {y}, z {z}, w {w}) has norm {n}, expected 1"
        ));
    }
    Ok(UnitQuaternion::from_quaternion(q))
}

/// `geometry_msgs/msg/TransformStamped`: maps `child_frame_id`
/// coordinates into `header.frame_id` (so `T_parent_child`).
#[derive(Debug, Clone, PartialEq)]
pub struct TransformStamped {
    pub header: Header,
    pub child_frame_id: String,
    pub translation: [f64; 3],
    pub rotation_xyzw: [f64; 4],
}

impl TransformStamped {
    /// `T_parent_child`; a non-unit quaternion is an error naming the field.
    pub fn isometry(&self, source: &str, field: &str) -> Result<Isometry3<f64>> {
        if self
            .translation
            .iter()
            .chain(&self.rotation_xyzw)
            .any(|v| !v.is_finite())
        {
            return Err(Error::format(
                source,
                Some(format!("field {field}")),
                "non-finite translation or rotation",
            ));
        }
        let r = unit_quaternion(&self.rotation_xyzw).map_err(|m| {
            Error::format(source, Some(format!("field {field}.transform.rotation")), m)
        })?;
        let [x, y, z] = self.translation;
        Ok(Isometry3::from_parts(Translation3::new(x, y, z), r))
    }

    pub fn from_isometry(parent: &str, child: &str, t: &Isometry3<f64>, stamp: Time) -> Self {
        let q = t.rotation.quaternion();
        let v = t.translation.vector;
        TransformStamped {
            header: Header {
                stamp,
                frame_id: parent.into(),
            },
            child_frame_id: child.into(),
            translation: [v.x, v.y, v.z],
            rotation_xyzw: [q.i, q.j, q.k, q.w],
        }
    }
}

/// `tf2_msgs/msg/TFMessage`.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct TfMessage {
    pub transforms: Vec<TransformStamped>,
}

impl TfMessage {
    pub const SCHEMA: &'static str = "tf2_msgs/msg/TFMessage";

    pub fn decode(r: &mut CdrReader<'_>) -> Result<Self> {
        let n = r.seq_len("transforms", 64)?;
        let mut transforms = Vec::with_capacity(n);
        for i in 0..n {
            let f = |s: &str| format!("transforms[{i}].{s}");
            transforms.push(TransformStamped {
                header: Header::read(r, &f("header"))?,
                child_frame_id: r.string(&f("child_frame_id"))?,
                translation: r.f64_array(&f("transform.translation"))?,
                rotation_xyzw: r.f64_array(&f("transform.rotation"))?,
            });
        }
        Ok(TfMessage { transforms })
    }
    pub fn encode(&self) -> Vec<u8> {
        let mut w = CdrWriter::new();
        w.u32(self.transforms.len() as u32);
        for t in &self.transforms {
            t.header.write(&mut w);
            w.string(&t.child_frame_id);
            w.f64s(&t.translation);
            w.f64s(&t.rotation_xyzw);
        }
        w.finish()
    }
}

/// `ros2msg` schema texts (the concatenated `.msg` definitions, dependencies
/// after `=====` separator lines, as `ros2 bag record` writes them).
pub mod schema_text {
    const SEP: &str =
        "================================================================================\n";

    pub(crate) fn join(main: &str, deps: &[(&str, &str)]) -> String {
        let mut s = main.to_string();
        for (name, text) in deps {
            s.push_str(SEP);
            s.push_str("MSG: ");
            s.push_str(name);
            s.push('\n');
            s.push_str(text);
        }
        s
    }

    pub(crate) const TIME: (&str, &str) =
        ("builtin_interfaces/Time", "int32 sec\nuint32 nanosec\n");
    pub(crate) const HEADER: (&str, &str) = (
        "std_msgs/Header",
        "builtin_interfaces/Time stamp\nstring frame_id\n",
    );
    const VECTOR3: (&str, &str) = ("geometry_msgs/Vector3", "float64 x\nfloat64 y\nfloat64 z\n");
    const POINT: (&str, &str) = ("geometry_msgs/Point", "float64 x\nfloat64 y\nfloat64 z\n");
    const QUATERNION: (&str, &str) = (
        "geometry_msgs/Quaternion",
        "float64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1\n",
    );

    pub fn point_cloud2() -> String {
        join(
            "std_msgs/Header header\nuint32 height\nuint32 width\nPointField[] fields\nbool is_bigendian\nuint32 point_step\nuint32 row_step\nuint8[] data\nbool is_dense\n",
            &[
                HEADER,
                TIME,
                (
                    "sensor_msgs/PointField",
                    "uint8 INT8=1\nuint8 UINT8=2\nuint8 INT16=3\nuint8 UINT16=4\nuint8 INT32=5\nuint8 UINT32=6\nuint8 FLOAT32=7\nuint8 FLOAT64=8\nstring name\nuint32 offset\nuint8 datatype\nuint32 count\n",
                ),
            ],
        )
    }
    pub fn compressed_image() -> String {
        join(
            "std_msgs/Header header\nstring format\nuint8[] data\n",
            &[HEADER, TIME],
        )
    }
    pub fn odometry() -> String {
        join(
            "std_msgs/Header header\nstring child_frame_id\ngeometry_msgs/PoseWithCovariance pose\ngeometry_msgs/TwistWithCovariance twist\n",
            &[
                HEADER,
                TIME,
                (
                    "geometry_msgs/PoseWithCovariance",
                    "Pose pose\nfloat64[36] covariance\n",
                ),
                (
                    "geometry_msgs/Pose",
                    "Point position\nQuaternion orientation\n",
                ),
                POINT,
                QUATERNION,
                (
                    "geometry_msgs/TwistWithCovariance",
                    "Twist twist\nfloat64[36] covariance\n",
                ),
                ("geometry_msgs/Twist", "Vector3 linear\nVector3 angular\n"),
                VECTOR3,
            ],
        )
    }
    pub fn tf_message() -> String {
        join(
            "geometry_msgs/TransformStamped[] transforms\n",
            &[
                (
                    "geometry_msgs/TransformStamped",
                    "std_msgs/Header header\nstring child_frame_id\nTransform transform\n",
                ),
                HEADER,
                TIME,
                (
                    "geometry_msgs/Transform",
                    "Vector3 translation\nQuaternion rotation\n",
                ),
                VECTOR3,
                QUATERNION,
            ],
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn time_round_trip() {
        for t in [0i64, 1_733_239_501_984_565, 17, -5] {
            assert_eq!(Time::from_us(t).to_us(), t);
        }
    }

    #[test]
    fn odometry_round_trip_and_pose() {
        let p = PoseSample {
            t_us: 1_733_239_501_984_565,
            T_enu_sensor: Isometry3::from_parts(
                Translation3::new(10.0, -2.0, 0.5),
                UnitQuaternion::from_euler_angles(0.01, -0.02, 1.3),
            ),
            v_enu_mps: Vector3::new(3.0, 4.0, 0.1),
            w_sensor_radps: Vector3::new(0.0, 0.01, 0.2),
        };
        let m = Odometry::from_pose_sample(&p, "world", "radar");
        let bytes = m.encode();
        let back = Odometry::decode(&mut CdrReader::new(&bytes, "o").unwrap()).unwrap();
        assert_eq!(back, m);
        let q = back.to_pose_sample("o").unwrap();
        assert_eq!(q.t_us, p.t_us);
        assert!((q.v_enu_mps - p.v_enu_mps).norm() < 1e-12);
        assert!(
            (q.T_enu_sensor.translation.vector - p.T_enu_sensor.translation.vector).norm() < 1e-15
        );
        // A truncated message names the field it was reading.
        let e = Odometry::decode(&mut CdrReader::new(&bytes[..300], "o").unwrap())
            .unwrap_err()
            .to_string();
        assert!(e.contains("field pose.covariance"), "{e}");
    }

    #[test]
    fn tf_and_image_round_trip() {
        let t = Isometry3::from_parts(
            Translation3::new(0.1, 0.2, 0.3),
            UnitQuaternion::from_euler_angles(0.0, 0.0, 0.5),
        );
        let m = TfMessage {
            transforms: vec![TransformStamped::from_isometry(
                "applanix",
                "lidar",
                &t,
                Time::default(),
            )],
        };
        let b = m.encode();
        let back = TfMessage::decode(&mut CdrReader::new(&b, "tf").unwrap()).unwrap();
        assert_eq!(back, m);
        let got = back.transforms[0].isometry("tf", "transforms[0]").unwrap();
        assert!((got.to_homogeneous() - t.to_homogeneous()).abs().max() < 1e-15);
        let img = CompressedImage {
            header: Header {
                stamp: Time::from_us(5),
                frame_id: "radar".into(),
            },
            format: "png".into(),
            data: &[1, 2, 3],
        };
        let b = img.encode();
        assert_eq!(
            CompressedImage::decode(&mut CdrReader::new(&b, "i").unwrap()).unwrap(),
            img
        );
    }
}
