//! MCAP records: the parsing [`crate::ingest::mcap`] needs and a small
//! chunked, compressed writer ([`McapWriter`], used by
//! [`crate::mcap_write`] and the tests).
//!
//! Facts from the MCAP specification (mcap.dev/spec, "Records"): a file is
//! the magic `\x89MCAP0\r\n`, records `opcode u8, length u64 LE, body`, the
//! magic again. Strings are `u32` byte length + UTF-8; byte arrays in
//! Schema are `u32` length + bytes, in Chunk `u64` length + bytes; maps are
//! a `u32` byte length of `(string, string)` pairs. Header `profile,
//! library`; Schema `id u16, name, encoding, data`; Channel `id u16,
//! schema_id u16, topic, message_encoding, metadata`; Message `channel_id
//! u16, sequence u32, log_time u64, publish_time u64, data` (the rest);
//! Chunk `message_start_time u64, message_end_time u64, uncompressed_size
//! u64, uncompressed_crc u32 (0: none), compression, records (u64 len)`;
//! Metadata `name, metadata`; DataEnd `data_section_crc u32`; Footer
//! `summary_start u64, summary_offset_start u64, summary_crc u32`.
//!
//! Why not the `mcap` crate (0.26, in the workspace dependencies): its
//! `binrw` derive turns on `proc-macro2/span-locations`, which rebuilds
//! every proc-macro and so nearly the whole dependency tree of the
//! workspace; this module is the few hundred lines radlab needs, and the
//! tests and the bench check it against the official Python `mcap`
//! packages in both directions (Python writes, radlab reads; radlab writes,
//! Python reads).

use std::collections::BTreeMap;
use std::io::Write;

use radlab_store::bag::Compression;

/// The MCAP magic.
pub const MAGIC: &[u8; 8] = b"\x89MCAP0\r\n";

/// Record opcodes.
pub mod op {
    pub const HEADER: u8 = 0x01;
    pub const FOOTER: u8 = 0x02;
    pub const SCHEMA: u8 = 0x03;
    pub const CHANNEL: u8 = 0x04;
    pub const MESSAGE: u8 = 0x05;
    pub const CHUNK: u8 = 0x06;
    pub const METADATA: u8 = 0x0C;
    pub const DATA_END: u8 = 0x0F;
}

/// A little-endian cursor over a record body; errors say what was cut short.
#[derive(Debug)]
pub struct Cursor<'a> {
    b: &'a [u8],
    p: usize,
}

type R<T> = std::result::Result<T, String>;

impl<'a> Cursor<'a> {
    pub fn new(b: &'a [u8]) -> Self {
        Cursor { b, p: 0 }
    }
    pub fn pos(&self) -> usize {
        self.p
    }
    fn take(&mut self, n: usize, what: &str) -> R<&'a [u8]> {
        if self.p.checked_add(n).is_none_or(|e| e > self.b.len()) {
            return Err(format!(
                "{what}: needs {n} bytes at offset {} of a {}-byte record",
                self.p,
                self.b.len()
            ));
        }
        let s = &self.b[self.p..self.p + n];
        self.p += n;
        Ok(s)
    }
    pub fn u16(&mut self, what: &str) -> R<u16> {
        Ok(u16::from_le_bytes(
            self.take(2, what)?.try_into().expect("2"),
        ))
    }
    pub fn u32(&mut self, what: &str) -> R<u32> {
        Ok(u32::from_le_bytes(
            self.take(4, what)?.try_into().expect("4"),
        ))
    }
    pub fn u64(&mut self, what: &str) -> R<u64> {
        Ok(u64::from_le_bytes(
            self.take(8, what)?.try_into().expect("8"),
        ))
    }
    pub fn string(&mut self, what: &str) -> R<String> {
        let n = self.u32(what)? as usize;
        let s = self.take(n, what)?;
        String::from_utf8(s.to_vec()).map_err(|e| format!("{what}: not UTF-8: {e}"))
    }
    pub fn bytes32(&mut self, what: &str) -> R<&'a [u8]> {
        let n = self.u32(what)? as usize;
        self.take(n, what)
    }
    pub fn bytes64(&mut self, what: &str) -> R<&'a [u8]> {
        let n = self.u64(what)?;
        self.take(
            usize::try_from(n).map_err(|_| format!("{what}: length {n}"))?,
            what,
        )
    }
    pub fn map(&mut self, what: &str) -> R<BTreeMap<String, String>> {
        let body = self.bytes32(what)?;
        let mut c = Cursor::new(body);
        let mut out = BTreeMap::new();
        while c.p < body.len() {
            let k = c.string(what)?;
            let v = c.string(what)?;
            out.insert(k, v);
        }
        Ok(out)
    }
    pub fn rest(&mut self) -> &'a [u8] {
        let s = &self.b[self.p..];
        self.p = self.b.len();
        s
    }
}

/// A Schema record.
#[derive(Debug, Clone, PartialEq)]
pub struct Schema {
    pub id: u16,
    pub name: String,
    pub encoding: String,
    pub data: Vec<u8>,
}

impl Schema {
    pub fn parse(body: &[u8]) -> R<Self> {
        let mut c = Cursor::new(body);
        Ok(Schema {
            id: c.u16("schema id")?,
            name: c.string("schema name")?,
            encoding: c.string("schema encoding")?,
            data: c.bytes32("schema data")?.to_vec(),
        })
    }
}

/// A Channel record.
#[derive(Debug, Clone, PartialEq)]
pub struct Channel {
    pub id: u16,
    pub schema_id: u16,
    pub topic: String,
    pub message_encoding: String,
    pub metadata: BTreeMap<String, String>,
}

impl Channel {
    pub fn parse(body: &[u8]) -> R<Self> {
        let mut c = Cursor::new(body);
        Ok(Channel {
            id: c.u16("channel id")?,
            schema_id: c.u16("channel schema_id")?,
            topic: c.string("channel topic")?,
            message_encoding: c.string("channel message_encoding")?,
            metadata: c.map("channel metadata")?,
        })
    }
}

/// Bytes of a Message body before its data.
pub const MESSAGE_HEADER_BYTES: usize = 2 + 4 + 8 + 8;

/// A Message record's fixed fields.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MessageHeader {
    pub channel_id: u16,
    pub sequence: u32,
    pub log_time: u64,
    pub publish_time: u64,
}

impl MessageHeader {
    /// The header and the data of a Message body.
    pub fn parse(body: &[u8]) -> R<(Self, &[u8])> {
        let mut c = Cursor::new(body);
        let h = MessageHeader {
            channel_id: c.u16("message channel_id")?,
            sequence: c.u32("message sequence")?,
            log_time: c.u64("message log_time")?,
            publish_time: c.u64("message publish_time")?,
        };
        Ok((h, c.rest()))
    }
}

/// A Chunk record's header; `records_at` is where its records field starts
/// in the body.
#[derive(Debug, Clone, PartialEq)]
pub struct ChunkHeader {
    pub message_start_time: u64,
    pub message_end_time: u64,
    pub uncompressed_size: u64,
    pub uncompressed_crc: u32,
    pub compression: String,
    pub records_at: usize,
    pub records_len: usize,
}

impl ChunkHeader {
    pub fn parse(body: &[u8]) -> R<Self> {
        let mut c = Cursor::new(body);
        let message_start_time = c.u64("chunk message_start_time")?;
        let message_end_time = c.u64("chunk message_end_time")?;
        let uncompressed_size = c.u64("chunk uncompressed_size")?;
        let uncompressed_crc = c.u32("chunk uncompressed_crc")?;
        let compression = c.string("chunk compression")?;
        let records = c.bytes64("chunk records")?;
        Ok(ChunkHeader {
            message_start_time,
            message_end_time,
            uncompressed_size,
            uncompressed_crc,
            compression,
            records_at: c.pos() - records.len(),
            records_len: records.len(),
        })
    }
}

/// A Metadata record.
#[derive(Debug, Clone, PartialEq)]
pub struct Metadata {
    pub name: String,
    pub metadata: BTreeMap<String, String>,
}

impl Metadata {
    pub fn parse(body: &[u8]) -> R<Self> {
        let mut c = Cursor::new(body);
        Ok(Metadata {
            name: c.string("metadata name")?,
            metadata: c.map("metadata map")?,
        })
    }
}

fn put_str(out: &mut Vec<u8>, s: &str) {
    out.extend_from_slice(&(s.len() as u32).to_le_bytes());
    out.extend_from_slice(s.as_bytes());
}

fn put_map(out: &mut Vec<u8>, m: &BTreeMap<String, String>) {
    let mut body = Vec::new();
    for (k, v) in m {
        put_str(&mut body, k);
        put_str(&mut body, v);
    }
    out.extend_from_slice(&(body.len() as u32).to_le_bytes());
    out.extend_from_slice(&body);
}

fn record(out: &mut Vec<u8>, opcode: u8, body: &[u8]) {
    out.push(opcode);
    out.extend_from_slice(&(body.len() as u64).to_le_bytes());
    out.extend_from_slice(body);
}

/// A streaming MCAP writer: schemas, channels and messages go into chunks
/// of about `chunk_size` uncompressed bytes, compressed with zstd, lz4
/// (frame format) or not at all, each with its CRC. No summary section (the
/// footer says so; readers then scan the data section).
#[derive(Debug)]
pub struct McapWriter<W: Write> {
    w: W,
    compression: Compression,
    chunk_size: usize,
    chunk: Vec<u8>,
    chunk_times: Option<(u64, u64)>,
    next_schema: u16,
    next_channel: u16,
    written: u64,
}

impl<W: Write> McapWriter<W> {
    pub fn new(
        mut w: W,
        profile: &str,
        library: &str,
        compression: Compression,
    ) -> std::io::Result<Self> {
        let mut head = MAGIC.to_vec();
        let mut body = Vec::new();
        put_str(&mut body, profile);
        put_str(&mut body, library);
        record(&mut head, op::HEADER, &body);
        w.write_all(&head)?;
        Ok(McapWriter {
            w,
            compression,
            chunk_size: 4 << 20,
            chunk: Vec::new(),
            chunk_times: None,
            next_schema: 1,
            next_channel: 0,
            written: head.len() as u64,
        })
    }

    /// Uncompressed bytes per chunk (default 4 MiB).
    pub fn chunk_size(mut self, n: usize) -> Self {
        self.chunk_size = n.max(1);
        self
    }

    pub fn add_schema(&mut self, name: &str, encoding: &str, data: &[u8]) -> u16 {
        let id = self.next_schema;
        self.next_schema += 1;
        let mut body = id.to_le_bytes().to_vec();
        put_str(&mut body, name);
        put_str(&mut body, encoding);
        body.extend_from_slice(&(data.len() as u32).to_le_bytes());
        body.extend_from_slice(data);
        record(&mut self.chunk, op::SCHEMA, &body);
        id
    }

    pub fn add_channel(&mut self, schema_id: u16, topic: &str, message_encoding: &str) -> u16 {
        let id = self.next_channel;
        self.next_channel += 1;
        let mut body = id.to_le_bytes().to_vec();
        body.extend_from_slice(&schema_id.to_le_bytes());
        put_str(&mut body, topic);
        put_str(&mut body, message_encoding);
        put_map(&mut body, &BTreeMap::new());
        record(&mut self.chunk, op::CHANNEL, &body);
        id
    }

    pub fn write_message(&mut self, h: &MessageHeader, data: &[u8]) -> std::io::Result<()> {
        self.chunk.push(op::MESSAGE);
        self.chunk
            .extend_from_slice(&((MESSAGE_HEADER_BYTES + data.len()) as u64).to_le_bytes());
        self.chunk.extend_from_slice(&h.channel_id.to_le_bytes());
        self.chunk.extend_from_slice(&h.sequence.to_le_bytes());
        self.chunk.extend_from_slice(&h.log_time.to_le_bytes());
        self.chunk.extend_from_slice(&h.publish_time.to_le_bytes());
        self.chunk.extend_from_slice(data);
        self.chunk_times = Some(match self.chunk_times {
            None => (h.log_time, h.log_time),
            Some((a, b)) => (a.min(h.log_time), b.max(h.log_time)),
        });
        if self.chunk.len() >= self.chunk_size {
            self.flush_chunk()?;
        }
        Ok(())
    }

    /// A Metadata record (between chunks).
    pub fn write_metadata(
        &mut self,
        name: &str,
        m: &BTreeMap<String, String>,
    ) -> std::io::Result<()> {
        self.flush_chunk()?;
        let mut body = Vec::new();
        put_str(&mut body, name);
        put_map(&mut body, m);
        let mut out = Vec::new();
        record(&mut out, op::METADATA, &body);
        self.put(&out)
    }

    fn put(&mut self, b: &[u8]) -> std::io::Result<()> {
        self.w.write_all(b)?;
        self.written += b.len() as u64;
        Ok(())
    }

    fn flush_chunk(&mut self) -> std::io::Result<()> {
        if self.chunk.is_empty() {
            return Ok(());
        }
        let crc = crc32fast::hash(&self.chunk);
        let compressed = match self.compression {
            Compression::None => std::mem::take(&mut self.chunk),
            Compression::Zstd => zstd::bulk::compress(&self.chunk, 3)?,
            Compression::Lz4 => {
                let mut e = lz4::EncoderBuilder::new().build(Vec::new())?;
                e.write_all(&self.chunk)?;
                let (v, r) = e.finish();
                r?;
                v
            }
        };
        let uncompressed = if self.compression == Compression::None {
            compressed.len()
        } else {
            self.chunk.len()
        };
        let (t0, t1) = self.chunk_times.take().unwrap_or((0, 0));
        let mut head = Vec::with_capacity(64);
        head.extend_from_slice(&t0.to_le_bytes());
        head.extend_from_slice(&t1.to_le_bytes());
        head.extend_from_slice(&(uncompressed as u64).to_le_bytes());
        head.extend_from_slice(&crc.to_le_bytes());
        put_str(&mut head, self.compression.as_str());
        head.extend_from_slice(&(compressed.len() as u64).to_le_bytes());
        let mut rec = vec![op::CHUNK];
        rec.extend_from_slice(&((head.len() + compressed.len()) as u64).to_le_bytes());
        self.put(&rec)?;
        self.put(&head)?;
        self.put(&compressed)?;
        self.chunk.clear();
        Ok(())
    }

    /// Flush the last chunk, write DataEnd, Footer and the magic; returns
    /// the writer and the bytes written.
    pub fn finish(mut self) -> std::io::Result<(W, u64)> {
        self.flush_chunk()?;
        let mut tail = Vec::new();
        record(&mut tail, op::DATA_END, &0u32.to_le_bytes());
        let mut footer = Vec::new();
        footer.extend_from_slice(&0u64.to_le_bytes());
        footer.extend_from_slice(&0u64.to_le_bytes());
        footer.extend_from_slice(&0u32.to_le_bytes());
        record(&mut tail, op::FOOTER, &footer);
        tail.extend_from_slice(MAGIC);
        self.put(&tail)?;
        self.w.flush()?;
        Ok((self.w, self.written))
    }
}

/// One message of a bag read whole into memory (tests, small bags):
/// `(topic, schema name, schema data, header, data)`.
pub type OwnedMessage = (String, String, Vec<u8>, MessageHeader, Vec<u8>);

/// Every message of an in-memory bag, in file order (chunks decompressed).
pub fn read_all_messages(bytes: &[u8]) -> R<Vec<OwnedMessage>> {
    if bytes.len() < 8 || &bytes[..8] != MAGIC {
        return Err("not an MCAP file".into());
    }
    let mut schemas: BTreeMap<u16, Schema> = BTreeMap::new();
    let mut channels: BTreeMap<u16, Channel> = BTreeMap::new();
    let mut out = Vec::new();
    fn walk(
        b: &[u8],
        schemas: &mut BTreeMap<u16, Schema>,
        channels: &mut BTreeMap<u16, Channel>,
        out: &mut Vec<OwnedMessage>,
        top: bool,
    ) -> R<()> {
        let mut c = Cursor::new(b);
        while c.pos() < b.len() {
            let opcode = c.take(1, "opcode")?[0];
            let body = c.bytes64("record")?;
            match opcode {
                op::SCHEMA => {
                    let s = Schema::parse(body)?;
                    schemas.insert(s.id, s);
                }
                op::CHANNEL => {
                    let ch = Channel::parse(body)?;
                    channels.insert(ch.id, ch);
                }
                op::MESSAGE => {
                    let (h, data) = MessageHeader::parse(body)?;
                    let ch = channels.get(&h.channel_id).ok_or("unknown channel")?;
                    let s = schemas.get(&ch.schema_id).cloned().unwrap_or(Schema {
                        id: 0,
                        name: String::new(),
                        encoding: String::new(),
                        data: Vec::new(),
                    });
                    out.push((ch.topic.clone(), s.name, s.data, h, data.to_vec()));
                }
                op::CHUNK if top => {
                    let h = ChunkHeader::parse(body)?;
                    let comp =
                        Compression::from_mcap(&h.compression).ok_or("unknown compression")?;
                    let mut records = Vec::new();
                    radlab_store::bag::decompress_chunk(
                        comp,
                        &body[h.records_at..h.records_at + h.records_len],
                        h.uncompressed_size as usize,
                        &mut records,
                    )?;
                    walk(&records, schemas, channels, out, false)?;
                }
                op::DATA_END | op::FOOTER if top => return Ok(()),
                _ => {}
            }
        }
        Ok(())
    }
    walk(&bytes[8..], &mut schemas, &mut channels, &mut out, true)?;
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn written_bags_read_back_in_every_compression() {
        for comp in [Compression::None, Compression::Zstd, Compression::Lz4] {
            let mut w = McapWriter::new(Vec::new(), "ros2", "test", comp)
                .unwrap()
                .chunk_size(100);
            let s = w.add_schema("pkg/msg/A", "ros2msg", b"int32 a\n");
            let c = w.add_channel(s, "/a", "cdr");
            for i in 0..20u32 {
                let h = MessageHeader {
                    channel_id: c,
                    sequence: i,
                    log_time: i as u64,
                    publish_time: 0,
                };
                w.write_message(&h, &[i as u8; 30]).unwrap();
            }
            let (bytes, n) = w.finish().unwrap();
            assert_eq!(n as usize, bytes.len());
            let msgs = read_all_messages(&bytes).unwrap();
            assert_eq!(msgs.len(), 20, "{comp:?}");
            assert_eq!(msgs[7].0, "/a");
            assert_eq!(msgs[7].1, "pkg/msg/A");
            assert_eq!(msgs[7].4, vec![7u8; 30]);
            assert_eq!(&bytes[bytes.len() - 8..], MAGIC);
        }
    }
}
