//! The messages Navtech's own ROS 2 driver publishes (the `ros2/` part of
//! Navtech's IA SDK, "iasdk"): one message per azimuth with its FFT range
//! bins, and a configuration message with the geometry of a rotation.
//!
//! Definitions read from the `.msg` files of the driver's `messages`
//! package, in the fork `norlab-ulaval/iasdk_navtech_radar` of Navtech's
//! iasdk, commit `0f208fddb75b1fb945d8c162816d1384ca0a2dd0`,
//! `ros2/src/messages/msg/{RadarFftDataMessage,RadarConfigurationMessage}.msg`
//! (topics `radar_data/fft_data` and `radar_data/configuration_data` in
//! `ros2/src/nav_ros/src/publishers/colossus_publisher.cpp`):
//!
//! - `messages/msg/RadarFftDataMessage`: `std_msgs/Header header`, then
//!   `uint8[]` fields each holding one number in network byte order (big
//!   endian): `angle` (declared a double, degrees), `azimuth` (uint16
//!   encoder count), `sweep_counter` (uint16), `ntp_seconds` (uint32),
//!   `ntp_split_seconds` (uint32), `data` (one uint8 power byte per range
//!   bin), `data_length` (uint16).
//! - `messages/msg/RadarConfigurationMessage`: `std_msgs/Header header`,
//!   `uint8[]` network-order `azimuth_samples` (uint16), `encoder_size`
//!   (uint16), `bin_size` (declared a double), `range_in_bins` (uint16),
//!   `expected_rotation_rate` (uint16).
//!
//! Later driver versions publish the same field names with native types
//! (`float64 angle`, `uint16 azimuth`, ..., `float32 bin_size`, plus
//! `azimuth_offset`, `range_gain`, `range_offset`). Rather than assume one
//! version, the decoder reads the field list and types from the schema text
//! the bag itself carries ([`MsgLayout::parse`]) and accepts, for each
//! field it uses, either a native number or a network-order byte array
//! (2, 4 or 8 bytes; for the float fields 8 bytes are a big-endian IEEE
//! double, 4 a float, and 2 a uint16, which is what the driver at that
//! commit actually writes for `angle`). Unknown extra fields are skipped by
//! type.
//!
//! What radlab uses: per azimuth, `header.stamp` (the azimuth's timestamp;
//! the driver stamps each message as it receives it), `azimuth` (encoder
//! count, rescaled to the Boreas 5600 counts per revolution when
//! `encoder_size` differs) and `data` (the range bins); from the
//! configuration, `encoder_size` and `bin_size` (range resolution, metres;
//! a value above 1 is taken as tenths of a millimetre, the Colossus
//! protocol's unit). `angle`, `sweep_counter`, the NTP fields,
//! `azimuth_samples`, `range_in_bins` and `expected_rotation_rate` are read
//! but not needed. The messages carry no chirp direction, so scans built
//! from them have metadata byte 10 = 255 on every row (Boreas' "valid"
//! flag), see [`crate::boreas::radar`].

use super::cdr::{CdrReader, CdrWriter};
use super::msgs::{Header, schema_text};
use crate::{Error, Result};

/// Schema names of the per-azimuth FFT message (the driver's package was
/// called `messages`, `interfaces` and `navtech_msgs` over its history).
pub const FFT_SCHEMAS: [&str; 3] = [
    "messages/msg/RadarFftDataMessage",
    "interfaces/msg/FftDataMessage",
    "navtech_msgs/msg/RadarFftDataMessage",
];
/// Schema names of the configuration message.
pub const CONFIG_SCHEMAS: [&str; 3] = [
    "messages/msg/RadarConfigurationMessage",
    "interfaces/msg/ConfigurationDataMessage",
    "navtech_msgs/msg/RadarConfigurationMessage",
];

/// A field type of a message definition, as far as the decoder needs it.
#[derive(Debug, Clone, PartialEq)]
enum FieldType {
    Header,
    Bytes,
    F64,
    F32,
    U8,
    U16,
    U32,
    I32,
    Bool,
    Str,
}

/// The top-level fields of a message definition (`ros2msg` schema text).
#[derive(Debug, Clone, PartialEq)]
pub struct MsgLayout {
    fields: Vec<(String, FieldType)>,
}

impl MsgLayout {
    /// Parse the top-level field list of `schema` (the part before the
    /// first `===` separator); constants (`TYPE NAME=VALUE`) and comments
    /// are skipped. `source` names the schema in errors.
    pub fn parse(schema: &str, source: &str) -> Result<MsgLayout> {
        let mut fields = Vec::new();
        for (i, line) in schema.lines().enumerate() {
            if line.starts_with("===") {
                break;
            }
            let line = line.split('#').next().unwrap_or("").trim();
            if line.is_empty() {
                continue;
            }
            let mut it = line.split_whitespace();
            let (Some(ty), Some(name)) = (it.next(), it.next()) else {
                return Err(Error::format(
                    source,
                    Some(format!("schema line {}", i + 1)),
                    format!("`{line}` is not `TYPE NAME`"),
                ));
            };
            if name.contains('=') || it.next().is_some_and(|t| t.starts_with('=')) {
                continue; // a constant
            }
            let t = match ty {
                "std_msgs/Header" | "std_msgs/msg/Header" | "Header" => FieldType::Header,
                "uint8[]" | "byte[]" | "char[]" => FieldType::Bytes,
                "float64" => FieldType::F64,
                "float32" => FieldType::F32,
                "uint8" | "byte" | "char" | "int8" => FieldType::U8,
                "uint16" | "int16" => FieldType::U16,
                "uint32" => FieldType::U32,
                "int32" => FieldType::I32,
                "bool" => FieldType::Bool,
                "string" => FieldType::Str,
                other => {
                    return Err(Error::format(
                        source,
                        Some(format!("field {name}")),
                        format!("type `{other}` is not one radlab decodes in a Navtech message"),
                    ));
                }
            };
            fields.push((name.to_string(), t));
        }
        if fields.first().map(|f| &f.1) != Some(&FieldType::Header) {
            return Err(Error::format(
                source,
                Some("field header".into()),
                "the message does not start with a std_msgs/Header",
            ));
        }
        Ok(MsgLayout { fields })
    }

    fn decode<'a>(&self, r: &mut CdrReader<'a>) -> Result<(Header, Vec<(String, Value<'a>)>)> {
        let mut header = Header::default();
        let mut out = Vec::with_capacity(self.fields.len());
        for (name, t) in &self.fields {
            let v = match t {
                FieldType::Header => {
                    header = Header::read(r, name)?;
                    continue;
                }
                FieldType::Bytes => Value::Bytes(r.bytes(name)?),
                FieldType::F64 => Value::Float(r.f64(name)?),
                FieldType::F32 => Value::Float(f64::from(r.f32(name)?)),
                FieldType::U8 => Value::Int(u64::from(r.u8(name)?)),
                FieldType::U16 => Value::Int(u64::from(r.u16(name)?)),
                FieldType::U32 => Value::Int(u64::from(r.u32(name)?)),
                FieldType::I32 => Value::Int(r.i32(name)?.max(0) as u64),
                FieldType::Bool => Value::Int(u64::from(r.bool(name)?)),
                FieldType::Str => {
                    r.string(name)?;
                    continue;
                }
            };
            out.push((name.clone(), v));
        }
        Ok((header, out))
    }
}

#[derive(Debug, Clone, Copy)]
enum Value<'a> {
    Bytes(&'a [u8]),
    Float(f64),
    Int(u64),
}

fn big_endian(b: &[u8]) -> u64 {
    b.iter().fold(0u64, |a, x| (a << 8) | u64::from(*x))
}

struct Fields<'r, 'a> {
    values: Vec<(String, Value<'a>)>,
    r: &'r CdrReader<'a>,
}

impl<'a> Fields<'_, 'a> {
    fn get(&self, name: &str) -> Result<Value<'a>> {
        self.values
            .iter()
            .find(|(n, _)| n == name)
            .map(|(_, v)| *v)
            .ok_or_else(|| self.r.error(name, "missing from the message definition"))
    }
    fn int(&self, name: &str) -> Result<u64> {
        match self.get(name)? {
            Value::Int(v) => Ok(v),
            Value::Float(f) if f >= 0.0 && f.fract() == 0.0 => Ok(f as u64),
            Value::Bytes(b) if (1..=8).contains(&b.len()) => Ok(big_endian(b)),
            Value::Bytes(b) => Err(self.r.error(
                name,
                format!("{} bytes cannot hold a network-order integer", b.len()),
            )),
            Value::Float(f) => Err(self.r.error(name, format!("{f} is not an integer"))),
        }
    }
    fn float(&self, name: &str) -> Result<f64> {
        let v = match self.get(name)? {
            Value::Float(f) => f,
            Value::Int(i) => i as f64,
            Value::Bytes(b) if b.len() == 8 => f64::from_bits(big_endian(b)),
            Value::Bytes(b) if b.len() == 4 => f64::from(f32::from_bits(big_endian(b) as u32)),
            Value::Bytes(b) if b.len() == 2 => big_endian(b) as f64,
            Value::Bytes(b) => {
                return Err(self.r.error(
                    name,
                    format!("{} bytes cannot hold a network-order number", b.len()),
                ));
            }
        };
        if !v.is_finite() {
            return Err(self.r.error(name, format!("{v} is not finite")));
        }
        Ok(v)
    }
}

/// One azimuth of a `RadarFftDataMessage`.
#[derive(Debug, Clone, PartialEq)]
pub struct FftAzimuth<'a> {
    pub header: Header,
    /// Encoder count of this azimuth.
    pub azimuth: u16,
    /// Azimuth in degrees as the driver computed it (not used by radlab).
    pub angle_deg: f64,
    pub sweep_counter: u16,
    pub ntp_seconds: u32,
    pub ntp_split_seconds: u32,
    /// One power byte per range bin.
    pub data: &'a [u8],
}

impl<'a> FftAzimuth<'a> {
    /// Decode with the layout of the bag's schema.
    pub fn decode(layout: &MsgLayout, r: &mut CdrReader<'a>) -> Result<Self> {
        let (header, values) = layout.decode(r)?;
        let f = Fields { values, r };
        let data = match f.get("data")? {
            Value::Bytes(b) => b,
            _ => return Err(r.error("data", "is not a uint8[] of range bins")),
        };
        let narrow = |name: &str, v: u64, max: u64| -> Result<u64> {
            if v > max {
                return Err(r.error(name, format!("{v} does not fit {max}")));
            }
            Ok(v)
        };
        let out = FftAzimuth {
            header,
            azimuth: narrow("azimuth", f.int("azimuth")?, u64::from(u16::MAX))? as u16,
            angle_deg: f.float("angle").unwrap_or(f64::NAN),
            sweep_counter: f.int("sweep_counter").unwrap_or(0) as u16,
            ntp_seconds: f.int("ntp_seconds").unwrap_or(0) as u32,
            ntp_split_seconds: f.int("ntp_split_seconds").unwrap_or(0) as u32,
            data,
        };
        if let Ok(n) = f.int("data_length")
            && n as usize != data.len()
        {
            return Err(r.error(
                "data_length",
                format!("says {n} bins, data has {}", data.len()),
            ));
        }
        Ok(out)
    }

    /// Encode in the network-order byte-array layout of the driver's
    /// `messages` package ([`schema_text_fft`]). The layout ends with the
    /// bin count as a u16: more than 65,535 bins is refused, not wrapped.
    pub fn encode(&self) -> Result<Vec<u8>> {
        let n = u16::try_from(self.data.len()).map_err(|_| crate::Error::Invalid {
            field: "data".into(),
            message: format!(
                "{} range bins do not fit the message's u16 bin count (at most 65535)",
                self.data.len()
            ),
        })?;
        let mut w = CdrWriter::with_capacity(self.data.len() + 96);
        self.header.write(&mut w);
        w.bytes(&self.angle_deg.to_bits().to_be_bytes());
        w.bytes(&self.azimuth.to_be_bytes());
        w.bytes(&self.sweep_counter.to_be_bytes());
        w.bytes(&self.ntp_seconds.to_be_bytes());
        w.bytes(&self.ntp_split_seconds.to_be_bytes());
        w.bytes(self.data);
        w.bytes(&n.to_be_bytes());
        Ok(w.finish())
    }
}

/// A `RadarConfigurationMessage`.
#[derive(Debug, Clone, PartialEq)]
pub struct RadarConfiguration {
    pub header: Header,
    pub azimuth_samples: u16,
    /// Encoder counts per revolution.
    pub encoder_size: u16,
    /// Range bin spacing, m.
    pub bin_size_m: f64,
    pub range_in_bins: u16,
    /// Revolutions per second (not used by radlab).
    pub expected_rotation_rate: u16,
}

impl RadarConfiguration {
    /// Decode with the layout of the bag's schema; `bin_size` above 1 is
    /// read as tenths of a millimetre (Colossus protocol unit).
    pub fn decode(layout: &MsgLayout, r: &mut CdrReader<'_>) -> Result<Self> {
        let (header, values) = layout.decode(r)?;
        let f = Fields { values, r };
        let bin = f.float("bin_size")?;
        let bin_size_m = if bin > 1.0 { bin * 1e-4 } else { bin };
        if bin_size_m <= 0.0 {
            return Err(r.error("bin_size", format!("{bin} is not a positive bin size")));
        }
        let encoder_size = f.int("encoder_size")?;
        if encoder_size == 0 || encoder_size > u64::from(u16::MAX) {
            return Err(r.error(
                "encoder_size",
                format!("{encoder_size} is not an encoder size"),
            ));
        }
        Ok(RadarConfiguration {
            header,
            azimuth_samples: f.int("azimuth_samples").unwrap_or(0) as u16,
            encoder_size: encoder_size as u16,
            bin_size_m,
            range_in_bins: f.int("range_in_bins").unwrap_or(0) as u16,
            expected_rotation_rate: f.int("expected_rotation_rate").unwrap_or(0) as u16,
        })
    }

    /// Encode in the network-order byte-array layout of the driver's
    /// `messages` package ([`schema_text_config`]).
    pub fn encode(&self) -> Vec<u8> {
        let mut w = CdrWriter::new();
        self.header.write(&mut w);
        w.bytes(&self.azimuth_samples.to_be_bytes());
        w.bytes(&self.encoder_size.to_be_bytes());
        w.bytes(&self.bin_size_m.to_bits().to_be_bytes());
        w.bytes(&self.range_in_bins.to_be_bytes());
        w.bytes(&self.expected_rotation_rate.to_be_bytes());
        w.finish()
    }
}

/// Schema text (`ros2msg`) of `messages/msg/RadarFftDataMessage`: the
/// field list of the driver's definition, network-order byte arrays.
pub fn schema_text_fft() -> String {
    schema_text::join(
        "std_msgs/Header header\nuint8[] angle\nuint8[] azimuth\nuint8[] sweep_counter\nuint8[] ntp_seconds\nuint8[] ntp_split_seconds\nuint8[] data\nuint8[] data_length\n",
        &[schema_text::HEADER, schema_text::TIME],
    )
}

/// Schema text (`ros2msg`) of `messages/msg/RadarConfigurationMessage`.
pub fn schema_text_config() -> String {
    schema_text::join(
        "std_msgs/Header header\nuint8[] azimuth_samples\nuint8[] encoder_size\nuint8[] bin_size\nuint8[] range_in_bins\nuint8[] expected_rotation_rate\n",
        &[schema_text::HEADER, schema_text::TIME],
    )
}

#[cfg(test)]
mod tests {
    use super::super::msgs::Time;
    use super::*;

    #[test]
    fn byte_array_layout_round_trips() {
        let layout = MsgLayout::parse(&schema_text_fft(), "s").unwrap();
        let data: Vec<u8> = (0..6848).map(|i| (i % 251) as u8).collect();
        let m = FftAzimuth {
            header: Header {
                stamp: Time::from_us(1_733_239_501_859_565),
                frame_id: "radar".into(),
            },
            azimuth: 2807,
            angle_deg: 180.45,
            sweep_counter: 9,
            ntp_seconds: 1_733_239_501,
            ntp_split_seconds: 859_565_000,
            data: &data,
        };
        let bytes = m.encode().unwrap();
        let got = FftAzimuth::decode(&layout, &mut CdrReader::new(&bytes, "m").unwrap()).unwrap();
        assert_eq!(got, m);
        let cl = MsgLayout::parse(&schema_text_config(), "s").unwrap();
        let c = RadarConfiguration {
            header: Header::default(),
            azimuth_samples: 400,
            encoder_size: 5600,
            bin_size_m: 0.04381,
            range_in_bins: 6848,
            expected_rotation_rate: 4,
        };
        let b = c.encode();
        let got = RadarConfiguration::decode(&cl, &mut CdrReader::new(&b, "m").unwrap()).unwrap();
        assert_eq!(got, c);
    }

    /// The later native-typed definition decodes too (hand-encoded CDR).
    #[test]
    fn native_typed_layout_and_tenths_of_mm() {
        let schema = "std_msgs/Header header\nuint16 azimuth_samples\nuint16 encoder_size\nuint16 azimuth_offset\nfloat32 bin_size\nuint16 range_in_bins\nuint16 expected_rotation_rate\nfloat32 range_gain\nfloat32 range_offset\n";
        let layout = MsgLayout::parse(schema, "s").unwrap();
        let mut w = CdrWriter::new();
        Header::default().write(&mut w);
        w.u16(400);
        w.u16(5600);
        w.u16(0);
        w.f32(438.1);
        w.u16(6848);
        w.u16(4);
        w.f32(1.0);
        w.f32(0.0);
        let b = w.finish();
        let c = RadarConfiguration::decode(&layout, &mut CdrReader::new(&b, "m").unwrap()).unwrap();
        assert_eq!(c.encoder_size, 5600);
        assert!((c.bin_size_m - 0.04381).abs() < 1e-7, "{}", c.bin_size_m);
        assert_eq!(c.range_in_bins, 6848);
    }

    #[test]
    fn errors_name_the_field() {
        let layout = MsgLayout::parse(&schema_text_fft(), "s").unwrap();
        let m = FftAzimuth {
            header: Header::default(),
            azimuth: 1,
            angle_deg: 0.0,
            sweep_counter: 0,
            ntp_seconds: 0,
            ntp_split_seconds: 0,
            data: &[1, 2, 3],
        };
        let mut bytes = m.encode().unwrap();
        // data_length is the last field: claim 4 bins.
        let n = bytes.len();
        bytes[n - 1] = 4;
        let e = FftAzimuth::decode(
            &layout,
            &mut CdrReader::new(&bytes, "bag: topic t, message 3").unwrap(),
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("message 3") && e.contains("data_length"), "{e}");
        let e = MsgLayout::parse("uint16 azimuth\n", "s")
            .unwrap_err()
            .to_string();
        assert!(e.contains("header"), "{e}");
    }

    /// The bin count is a u16 in the driver's layout: 65,535 bins encode,
    /// 65,536 are refused (they used to wrap to a count of 0).
    #[test]
    fn more_bins_than_the_u16_count_holds_are_refused() {
        let layout = MsgLayout::parse(&schema_text_fft(), "s").unwrap();
        let data = vec![7u8; 65_536];
        let mut m = FftAzimuth {
            header: Header::default(),
            azimuth: 1,
            angle_deg: 0.0,
            sweep_counter: 0,
            ntp_seconds: 0,
            ntp_split_seconds: 0,
            data: &data[..65_535],
        };
        let bytes = m.encode().unwrap();
        let got = FftAzimuth::decode(&layout, &mut CdrReader::new(&bytes, "m").unwrap()).unwrap();
        assert_eq!(got.data.len(), 65_535);
        m.data = &data;
        let e = m.encode().unwrap_err().to_string();
        assert!(e.contains("data") && e.contains("65536"), "{e}");
    }
}
