//! OMG CDR (XCDR1, "plain CDR") as ROS 2 serialises messages with
//! rmw_fastrtps / rmw_cyclonedds: a 4-byte encapsulation header (`00 01 00 00`
//! little-endian, `00 00 00 00` big-endian), then every primitive aligned to
//! its own size (at most 8) counted from the end of that header; strings as a
//! `u32` length that includes the terminating NUL, then the bytes and the NUL;
//! sequences as a `u32` element count then the elements; fixed arrays as the
//! bare elements. Source: OMG DDS-XTypes 1.3 §7.4.1 (XCDR1 encoding) and the
//! ROS 2 design article "ROS 2 middleware interface" (type mapping).

use crate::{Error, Result};

/// The encapsulation header of little-endian plain CDR.
pub const CDR_LE_HEADER: [u8; 4] = [0x00, 0x01, 0x00, 0x00];

/// Reads one CDR message. Every read names the field it reads, so an error
/// says which field of which message ran out of bytes or was malformed.
#[derive(Debug)]
pub struct CdrReader<'a> {
    buf: &'a [u8],
    pos: usize,
    little: bool,
    source: String,
}

impl<'a> CdrReader<'a> {
    /// Starts reading `buf` (the whole serialised message, header included).
    /// `source` names the message in errors (for example
    /// `drive.mcap: topic /lidar/points, message 12`).
    pub fn new(buf: &'a [u8], source: &str) -> Result<Self> {
        if buf.len() < 4 {
            return Err(Error::format(
                source,
                Some("encapsulation header".into()),
                format!("message has {} bytes, CDR needs a 4-byte header", buf.len()),
            ));
        }
        let little = match (buf[0], buf[1]) {
            (0x00, 0x01) => true,
            (0x00, 0x00) => false,
            (a, b) => {
                return Err(Error::format(
                    source,
                    Some("encapsulation header".into()),
                    format!(
                        "representation {a:#04x}{b:02x} is not plain CDR (0x0001 little-endian or 0x0000 big-endian)"
                    ),
                ));
            }
        };
        Ok(CdrReader {
            buf,
            pos: 4,
            little,
            source: source.to_string(),
        })
    }

    /// The name of the message in errors.
    pub fn source(&self) -> &str {
        &self.source
    }

    /// A format error at `field`.
    pub fn error(&self, field: &str, message: impl Into<String>) -> Error {
        Error::format(&self.source, Some(format!("field {field}")), message)
    }

    fn align(&mut self, n: usize) {
        let rel = self.pos - 4;
        self.pos += (n - rel % n) % n;
    }

    fn take(&mut self, n: usize, field: &str) -> Result<&'a [u8]> {
        if self.pos + n > self.buf.len() {
            return Err(self.error(
                field,
                format!(
                    "needs {n} bytes at byte {}, the message has {} bytes",
                    self.pos,
                    self.buf.len()
                ),
            ));
        }
        let s = &self.buf[self.pos..self.pos + n];
        self.pos += n;
        Ok(s)
    }

    fn fixed<const N: usize>(&mut self, field: &str) -> Result<[u8; N]> {
        self.align(N);
        let s = self.take(N, field)?;
        let mut a = [0u8; N];
        a.copy_from_slice(s);
        if !self.little {
            a.reverse();
        }
        Ok(a)
    }

    pub fn u8(&mut self, field: &str) -> Result<u8> {
        Ok(self.take(1, field)?[0])
    }
    pub fn bool(&mut self, field: &str) -> Result<bool> {
        match self.u8(field)? {
            0 => Ok(false),
            1 => Ok(true),
            v => Err(self.error(field, format!("boolean byte is {v}, expected 0 or 1"))),
        }
    }
    pub fn u16(&mut self, field: &str) -> Result<u16> {
        Ok(u16::from_le_bytes(self.fixed(field)?))
    }
    pub fn u32(&mut self, field: &str) -> Result<u32> {
        Ok(u32::from_le_bytes(self.fixed(field)?))
    }
    pub fn i32(&mut self, field: &str) -> Result<i32> {
        Ok(i32::from_le_bytes(self.fixed(field)?))
    }
    pub fn f32(&mut self, field: &str) -> Result<f32> {
        Ok(f32::from_le_bytes(self.fixed(field)?))
    }
    pub fn f64(&mut self, field: &str) -> Result<f64> {
        Ok(f64::from_le_bytes(self.fixed(field)?))
    }

    /// A sequence length (`u32`), checked against the bytes left assuming
    /// each element takes at least `min_elem_bytes`.
    pub fn seq_len(&mut self, field: &str, min_elem_bytes: usize) -> Result<usize> {
        let n = self.u32(field)? as usize;
        let left = self.buf.len() - self.pos;
        if n.saturating_mul(min_elem_bytes) > left {
            return Err(self.error(
                field,
                format!("sequence of {n} elements does not fit in the {left} bytes left"),
            ));
        }
        Ok(n)
    }

    /// A `string` (UTF-8, NUL-terminated in the stream).
    pub fn string(&mut self, field: &str) -> Result<String> {
        let n = self.seq_len(field, 1)?;
        if n == 0 {
            // Some writers emit a zero length for the empty string.
            return Ok(String::new());
        }
        let s = self.take(n, field)?;
        let (body, nul) = s.split_at(n - 1);
        if nul != [0] {
            return Err(self.error(field, "string is not NUL-terminated"));
        }
        String::from_utf8(body.to_vec()).map_err(|e| self.error(field, format!("not UTF-8: {e}")))
    }

    /// A `uint8[]` sequence, borrowed.
    pub fn bytes(&mut self, field: &str) -> Result<&'a [u8]> {
        let n = self.seq_len(field, 1)?;
        self.take(n, field)
    }

    /// `N` `float64` values (a fixed array).
    pub fn f64_array<const N: usize>(&mut self, field: &str) -> Result<[f64; N]> {
        let mut out = [0.0; N];
        for v in &mut out {
            *v = self.f64(field)?;
        }
        Ok(out)
    }
}

/// Writes one little-endian CDR message.
#[derive(Debug, Clone)]
pub struct CdrWriter {
    buf: Vec<u8>,
}

impl Default for CdrWriter {
    fn default() -> Self {
        Self::new()
    }
}

impl CdrWriter {
    pub fn new() -> Self {
        CdrWriter {
            buf: CDR_LE_HEADER.to_vec(),
        }
    }
    /// Reserves room for about `n` more bytes.
    pub fn with_capacity(n: usize) -> Self {
        let mut buf = Vec::with_capacity(n + 4);
        buf.extend_from_slice(&CDR_LE_HEADER);
        CdrWriter { buf }
    }
    fn align(&mut self, n: usize) {
        let rel = self.buf.len() - 4;
        let pad = (n - rel % n) % n;
        self.buf.resize(self.buf.len() + pad, 0);
    }
    pub fn u8(&mut self, v: u8) {
        self.buf.push(v);
    }
    pub fn bool(&mut self, v: bool) {
        self.buf.push(v as u8);
    }
    pub fn u16(&mut self, v: u16) {
        self.align(2);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }
    pub fn u32(&mut self, v: u32) {
        self.align(4);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }
    pub fn i32(&mut self, v: i32) {
        self.align(4);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }
    pub fn f64(&mut self, v: f64) {
        self.align(8);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }
    pub fn string(&mut self, s: &str) {
        self.u32(s.len() as u32 + 1);
        self.buf.extend_from_slice(s.as_bytes());
        self.buf.push(0);
    }
    pub fn bytes(&mut self, b: &[u8]) {
        self.u32(b.len() as u32);
        self.buf.extend_from_slice(b);
    }
    pub fn f32(&mut self, v: f32) {
        self.align(4);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }
    pub fn f64s(&mut self, v: &[f64]) {
        for x in v {
            self.f64(*x);
        }
    }
    pub fn finish(self) -> Vec<u8> {
        self.buf
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn alignment_counts_from_after_the_header() {
        let mut w = CdrWriter::new();
        w.u8(7);
        w.f64(1.5);
        w.string("ab");
        w.u16(3);
        let b = w.finish();
        // 4 header + 1 + 7 pad + 8 + 4 len + 3 "ab\0" + 1 pad + 2.
        assert_eq!(b.len(), 4 + 1 + 7 + 8 + 4 + 3 + 1 + 2);
        let mut r = CdrReader::new(&b, "m").unwrap();
        assert_eq!(r.u8("a").unwrap(), 7);
        assert_eq!(r.f64("b").unwrap(), 1.5);
        assert_eq!(r.string("c").unwrap(), "ab");
        assert_eq!(r.u16("d").unwrap(), 3);
        let e = r.u32("e").unwrap_err().to_string();
        assert!(e.contains("field e") && e.contains("needs 4 bytes"), "{e}");
    }

    #[test]
    fn big_endian_is_read() {
        let b = [0u8, 0, 0, 0, 0, 0, 1, 2];
        let mut r = CdrReader::new(&b, "m").unwrap();
        assert_eq!(r.u32("x").unwrap(), 258);
        let e = CdrReader::new(&[0, 7, 0, 0], "m").unwrap_err().to_string();
        assert!(e.contains("not plain CDR"), "{e}");
    }
}
