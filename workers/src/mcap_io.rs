//! MCAP files through the `mcap` crate (foxglove/mcap, 0.26): the writer
//! radlab's bags are made with ([`open_writer`], `mcap::Writer`: chunked,
//! zstd / lz4 / none, with the crate's indexes and summary), and the
//! streaming reader the ingest uses ([`stream_records`]: the crate's sans-io
//! `LinearReader` fed by us, so the file is read once, front to back, one
//! chunk in memory at a time, and every byte passes our BLAKE3 hasher).
//!
//! What the crate does not hand out and [`stream_records`] adds: *where*
//! each record lies, so that a scan can be read again later by seeking
//! ([`radlab_store::bag`]). Top-level records follow each other from byte 8
//! (after the magic), each `opcode u8, length u64, body` (MCAP
//! specification, "Records"), so their offsets are a running sum; a Chunk
//! body is `message_start_time u64, message_end_time u64,
//! uncompressed_size u64, uncompressed_crc u32, compression (u32 length +
//! bytes), records (u64 length + bytes)`, so its records start
//! `40 + len(compression)` bytes into the body; inside the decompressed
//! records, each record's offset is again a running sum of the serialised
//! lengths ([`serialized_len`]) of the records the crate's `ChunkReader`
//! yields, in order. The tests check every computed offset against the
//! message bytes the crate returns.
//!
//! radlab has no MCAP parser or writer of its own any more: the crate does
//! the record parsing, decompression and CRC checks.

use std::collections::BTreeMap;
use std::io::{Read, Seek, Write};

pub use mcap;
use mcap::records::{self as rec, Record, op};
use mcap::sans_io::linear_reader::{LinearReadEvent, LinearReader, LinearReaderOptions};
use radlab_store::bag::Compression;

/// The MCAP magic.
pub const MAGIC: &[u8; 8] = b"\x89MCAP0\r\n";

/// Refuse records larger than this (a corrupt length field would otherwise
/// ask for an absurd allocation).
pub const MAX_RECORD_BYTES: usize = 1 << 31;

/// Uncompressed bytes per chunk of the bags radlab writes.
pub const CHUNK_SIZE: u64 = 4 << 20;

/// A `mcap::Writer` with radlab's options: profile `ros2`, chunks of
/// [`CHUNK_SIZE`] uncompressed bytes compressed with `compression`.
pub fn open_writer<W: Write + Seek>(
    w: W,
    compression: Compression,
    library: &str,
) -> mcap::McapResult<mcap::Writer<W>> {
    let c = match compression {
        Compression::None => None,
        Compression::Zstd => Some(mcap::Compression::Zstd),
        Compression::Lz4 => Some(mcap::Compression::Lz4),
    };
    mcap::WriteOptions::new()
        .profile("ros2")
        .library(library)
        .compression(c)
        .chunk_size(Some(CHUNK_SIZE))
        .create(w)
}

/// Bytes a record yielded by the crate occupies inside a chunk's
/// decompressed records (opcode and length included). Chunks hold only
/// Schema, Channel and Message records (MCAP specification, "Chunk"); any
/// other known record there is refused, an unknown opcode is skipped by its
/// length.
pub fn serialized_len(r: &Record<'_>) -> Result<u64, String> {
    let s = |x: &str| 4 + x.len() as u64;
    let body = match r {
        Record::Message { data, .. } => 2 + 4 + 8 + 8 + data.len() as u64,
        Record::Schema { header, data } => {
            2 + s(&header.name) + s(&header.encoding) + 4 + data.len() as u64
        }
        Record::Channel(c) => {
            2 + 2
                + s(&c.topic)
                + s(&c.message_encoding)
                + 4
                + c.metadata.iter().map(|(k, v)| s(k) + s(v)).sum::<u64>()
        }
        Record::Unknown { data, .. } => data.len() as u64,
        other => {
            return Err(format!(
                "record opcode {:#04x} inside a chunk (chunks hold Schema, Channel and Message records only)",
                other.opcode()
            ));
        }
    };
    Ok(1 + 8 + body)
}

/// A field of a record body, as far as [`check_string_lengths`] walks it.
#[derive(Clone, Copy)]
enum Field {
    /// Fixed-size fields: skipped.
    Fixed(usize),
    /// `u32` length, then that many bytes (the crate's `McapString`).
    Str,
    /// `u32` byte length, then `Str` key and value pairs.
    StrMap,
    /// `u32` byte length, then fixed-size entries: skipped.
    IntMap,
}

/// The leading fields of each record type up to its last string (MCAP
/// specification, "Records"); the rest of a body holds no string.
fn string_layout(opcode: u8) -> &'static [Field] {
    use Field::*;
    match opcode {
        op::HEADER => &[Str, Str],
        op::SCHEMA => &[Fixed(2), Str, Str],
        op::CHANNEL => &[Fixed(4), Str, Str, StrMap],
        op::CHUNK => &[Fixed(28), Str],
        op::CHUNK_INDEX => &[Fixed(32), IntMap, Fixed(8), Str],
        op::ATTACHMENT => &[Fixed(16), Str, Str],
        op::ATTACHMENT_INDEX => &[Fixed(40), Str, Str],
        op::METADATA => &[Str, StrMap],
        op::METADATA_INDEX => &[Fixed(16), Str],
        _ => &[],
    }
}

/// Checks every string (and map) length of a record body against the bytes
/// the body has left, before the crate parses it: the crate (mcap 0.26)
/// reserves a string's claimed length, up to 4 GiB, before it reads it,
/// so a corrupt length in a small file would be a huge allocation. A body
/// too short for its fixed fields is left to the crate to report.
pub fn check_string_lengths(opcode: u8, body: &[u8]) -> Result<(), String> {
    fn u32_at(b: &[u8], at: usize) -> Option<usize> {
        let b = b.get(at..at.checked_add(4)?)?;
        Some(u32::from_le_bytes([b[0], b[1], b[2], b[3]]) as usize)
    }
    // The end of the `u32`-prefixed run at `at`, if it fits in `end`.
    let run = |at: usize, end: usize, what: &str| -> Result<Option<usize>, String> {
        let Some(len) = u32_at(&body[..end], at) else {
            return Ok(None);
        };
        let left = end - at - 4;
        if len > left {
            return Err(format!(
                "record {opcode:#04x}: a {what} of {len} bytes at body byte {at}, where {left} bytes are left"
            ));
        }
        Ok(Some(at + 4 + len))
    };
    let mut at = 0usize;
    for field in string_layout(opcode) {
        let next = match *field {
            Field::Fixed(n) => Some(at + n).filter(|&e| e <= body.len()),
            Field::Str => run(at, body.len(), "string")?,
            Field::IntMap => run(at, body.len(), "map")?,
            Field::StrMap => {
                let Some(end) = run(at, body.len(), "map")? else {
                    return Ok(());
                };
                // Every key and value lies inside the map: the crate reads
                // strings while it is short of the map's end, each to its
                // stated length, and allocates that length first (a length
                // prefix across the map's end once read 1.7 GB of claimed
                // string: `fuzz/regressions/mcap/channel_map_string_length_crosses_the_map_end.mcap`).
                let mut p = at + 4;
                while p < end {
                    p = match run(p, end, "map string")? {
                        Some(e) => e,
                        None => {
                            return Err(format!(
                                "record {opcode:#04x}: a map string's length at body byte {p} crosses the map's end at byte {end}"
                            ));
                        }
                    };
                }
                Some(end)
            }
        };
        let Some(next) = next else {
            return Ok(());
        };
        at = next;
    }
    Ok(())
}

/// Checks the records of a chunk's (decompressed) `records` field before
/// the crate's `ChunkReader` reads them: each record must end inside the
/// chunk, and its strings must fit it ([`check_string_lengths`]). The
/// crate has no record length limit inside a chunk: a record claiming
/// close to 2^64 bytes overflowed its `9 + len` (a panic in a debug build;
/// found by the `mcap` fuzz target,
/// `fuzz/regressions/mcap/stored_chunk_record_length_overflows.mcap`).
fn check_stored_chunk(records: &[u8]) -> Result<(), String> {
    let mut at = 0usize;
    while let Some(head) = records.get(at..at + 9) {
        let opcode = head[0];
        let mut len = [0u8; 8];
        len.copy_from_slice(&head[1..9]);
        let len = u64::from_le_bytes(len);
        let start = at + 9;
        let Some(body) = usize::try_from(len)
            .ok()
            .and_then(|l| records.get(start..start.checked_add(l)?))
        else {
            return Err(format!(
                "record {opcode:#04x} at byte {at} of the chunk's records claims {len} bytes, \
                 past their end ({} bytes)",
                records.len()
            ));
        };
        check_string_lengths(opcode, body)?;
        at = start + body.len();
    }
    Ok(())
}

/// The largest uncompressed chunk radlab reads, bytes (writers use chunks
/// of a few MiB; the default of the `mcap` crate's writer is 768 KiB).
pub const MAX_CHUNK_BYTES: u64 = 512 << 20;

/// A compressed (or stored) chunk, as found while streaming.
#[derive(Debug, Clone, PartialEq)]
pub struct ChunkPlace {
    /// Byte offset of the Chunk record (its opcode) in the file.
    pub record_offset: u64,
    /// Byte offset and length of its `records` field in the file.
    pub records_offset: u64,
    pub records_len: u64,
    pub compression: Compression,
    pub header: rec::ChunkHeader,
}

/// Where one record lies.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Place<'a> {
    /// A top-level record starting at this file offset.
    File(u64),
    /// A record starting `offset` bytes into the decompressed records of
    /// `chunk`.
    Chunk { chunk: &'a ChunkPlace, offset: u64 },
}

/// Why streaming stopped.
#[derive(Debug)]
pub enum StreamError<E> {
    /// The visitor refused a record.
    Visit(E),
    /// The file (`chunk: None`, near byte `at`) or one chunk is not valid
    /// MCAP; `message` is the crate's (or the reader's) description.
    Mcap {
        at: u64,
        chunk: Option<ChunkPlace>,
        message: String,
    },
    /// Reading the file failed.
    Io(std::io::Error),
}

/// What streaming saw.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct StreamEnd {
    /// Bytes read from the source (all of it, trailing bytes included).
    pub bytes_read: u64,
}

/// Stream the MCAP file `r` from its start: every record, top-level and
/// inside chunks (decompressed, CRC-checked by the crate), in file order,
/// with its [`Place`]; Chunk records themselves are not passed to `visit`.
/// `on_bytes` sees every byte read (for hashing). Memory: the crate's
/// buffer of one chunk plus `read_size` bytes.
// The error carries the caller's error or the crate's (large) one; it is
// built once per stream, at its end.
#[allow(clippy::result_large_err)]
pub fn stream_records<R: Read, E>(
    mut r: R,
    mut on_bytes: impl FnMut(&[u8]),
    mut visit: impl FnMut(Place<'_>, Record<'_>) -> Result<(), E>,
) -> Result<StreamEnd, StreamError<E>> {
    const READ_SIZE: usize = 1 << 20;
    let mut reader = LinearReader::new_with_options(
        LinearReaderOptions::default()
            .with_emit_chunks(true)
            .with_record_length_limit(MAX_RECORD_BYTES),
    );
    let mut bytes_read = 0u64;
    // File offset of the next top-level record.
    let mut pos = MAGIC.len() as u64;
    let mut saw_footer = false;
    let file_err = |at: u64, message: String| StreamError::Mcap {
        at,
        chunk: None,
        message,
    };
    while let Some(event) = reader.next_event() {
        let event = match event {
            Ok(e) => e,
            Err(mcap::McapError::BadMagic) if pos == MAGIC.len() as u64 && !saw_footer => {
                return Err(file_err(
                    0,
                    "not an MCAP file (the first 8 bytes are not the MCAP magic)".into(),
                ));
            }
            Err(mcap::McapError::UnexpectedEof) => {
                return Err(file_err(
                    bytes_read,
                    if saw_footer {
                        "the file ends before the closing magic (truncated bag?)".into()
                    } else {
                        "the file ends without a footer (truncated bag?)".into()
                    },
                ));
            }
            Err(e) => return Err(file_err(pos, e.to_string())),
        };
        match event {
            LinearReadEvent::ReadRequest(need) => {
                // At most READ_SIZE at a time, however much the reader
                // asks for: it asks for a whole record (a Chunk is read
                // whole), and a corrupt length field would otherwise size
                // this buffer (up to MAX_RECORD_BYTES) before a byte of it
                // exists. The reader asks again for the rest.
                let buf = reader.insert(need.clamp(1, READ_SIZE));
                let n = loop {
                    match r.read(buf) {
                        Ok(n) => break n,
                        Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
                        Err(e) => return Err(StreamError::Io(e)),
                    }
                };
                on_bytes(&buf[..n]);
                bytes_read += n as u64;
                reader.notify_read(n);
            }
            LinearReadEvent::Record { opcode, data } => {
                let offset = pos;
                pos += 9 + data.len() as u64;
                match opcode {
                    op::CHUNK => {
                        check_string_lengths(op::CHUNK, data).map_err(|m| file_err(offset, m))?;
                        let (header, compressed) = match mcap::parse_record(op::CHUNK, data) {
                            Ok(Record::Chunk { header, data }) => (header, data),
                            Ok(_) => unreachable!("a chunk opcode parses to a chunk"),
                            Err(e) => {
                                return Err(file_err(offset, format!("corrupt chunk header: {e}")));
                            }
                        };
                        let records_offset = offset + 9 + 40 + header.compression.len() as u64;
                        let place = ChunkPlace {
                            record_offset: offset,
                            records_offset,
                            records_len: compressed.len() as u64,
                            compression: Compression::from_mcap(&header.compression)
                                .unwrap_or(Compression::None),
                            header: header.clone(),
                        };
                        let chunk_err = |message: String| StreamError::Mcap {
                            at: offset,
                            chunk: Some(place.clone()),
                            message,
                        };
                        if Compression::from_mcap(&header.compression).is_none() {
                            return Err(chunk_err(format!(
                                "unknown compression `{}` (radlab reads zstd, lz4 and none)",
                                header.compression
                            )));
                        }
                        // A compressed chunk is decompressed here (bounded by
                        // its header's size, itself bounded), and its records
                        // checked like a stored chunk's before the crate
                        // parses them as stored: the crate's own decompressing
                        // reader reserves whatever length a record claims.
                        let decompressed: Vec<u8>;
                        let (header, records): (rec::ChunkHeader, &[u8]) = match place.compression {
                            Compression::None => (header, &compressed[..]),
                            c => {
                                if header.uncompressed_size > MAX_CHUNK_BYTES {
                                    return Err(chunk_err(format!(
                                        "the chunk header claims {} uncompressed bytes, more than \
                                             radlab reads in one chunk ({MAX_CHUNK_BYTES})",
                                        header.uncompressed_size
                                    )));
                                }
                                let mut out = Vec::new();
                                radlab_store::bag::decompress_chunk(
                                    c,
                                    &compressed,
                                    header.uncompressed_size as usize,
                                    &mut out,
                                )
                                .map_err(&chunk_err)?;
                                decompressed = out;
                                let stored = rec::ChunkHeader {
                                    compression: String::new(),
                                    compressed_size: decompressed.len() as u64,
                                    ..header
                                };
                                (stored, &decompressed[..])
                            }
                        };
                        check_stored_chunk(records).map_err(&chunk_err)?;
                        // The whole chunk is read (and its CRC checked by the
                        // crate, which it does after the last record) before
                        // any of its records is visited: a corrupt chunk is
                        // reported as such, not as a garbled message.
                        let records = mcap::read::ChunkReader::new(header, records)
                            .map_err(|e| chunk_err(e.to_string()))?;
                        let mut placed = Vec::new();
                        let mut at = 0u64;
                        for record in records {
                            let record = record.map_err(|e| chunk_err(e.to_string()))?;
                            let len = serialized_len(&record).map_err(&chunk_err)?;
                            placed.push((at, record));
                            at += len;
                        }
                        if at != place.header.uncompressed_size {
                            return Err(chunk_err(format!(
                                "its records add up to {at} bytes, the chunk header says {}",
                                place.header.uncompressed_size
                            )));
                        }
                        for (offset, record) in placed {
                            visit(
                                Place::Chunk {
                                    chunk: &place,
                                    offset,
                                },
                                record,
                            )
                            .map_err(StreamError::Visit)?;
                        }
                    }
                    _ => {
                        if opcode == op::FOOTER {
                            saw_footer = true;
                        }
                        check_string_lengths(opcode, data).map_err(|m| file_err(offset, m))?;
                        let record = mcap::parse_record(opcode, data)
                            .map_err(|e| file_err(offset, format!("record {opcode:#04x}: {e}")))?;
                        visit(Place::File(offset), record).map_err(StreamError::Visit)?;
                    }
                }
            }
        }
    }
    if !saw_footer {
        return Err(file_err(
            bytes_read,
            "the file ends without a footer (truncated bag?)".into(),
        ));
    }
    // Whatever follows the closing magic is hashed too.
    let mut buf = vec![0u8; 1 << 16];
    loop {
        match r.read(&mut buf) {
            Ok(0) => break,
            Ok(n) => {
                on_bytes(&buf[..n]);
                bytes_read += n as u64;
            }
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(e) => return Err(StreamError::Io(e)),
        }
    }
    Ok(StreamEnd { bytes_read })
}

/// Fuzz harness of [`stream_records`] (target `mcap` of `fuzz/`, replayed
/// by `tests/fuzz_corpus.rs`): streams `data` as a bag and visits every
/// record. Bad input must end in a [`StreamError`], never a panic, and the
/// live allocation must stay within [`fuzz_alloc_bound`].
#[cfg(feature = "fuzzing")]
pub fn fuzz_stream(data: &[u8]) {
    let mut hashed = 0usize;
    let end = stream_records::<_, ()>(data, |b| hashed += b.len(), |_, _| Ok(()));
    if let Ok(end) = end {
        assert_eq!(end.bytes_read as usize, data.len(), "every byte is read");
        assert_eq!(hashed, data.len(), "every byte is hashed");
    }
}

/// The most live bytes [`fuzz_stream`] may allocate for `input_len` bytes:
/// the reader's buffer (the input plus one read of 1 MiB), and the
/// decompressed records of one chunk, which the chunk's own compressed
/// bytes bound by the codec's largest ratio (LZ4 255:1; zstd more, so the
/// bound is stated for the bags the fuzzer can build: 1024:1), plus 8 MiB
/// of fixed buffers (zstd's window and tables).
#[cfg(feature = "fuzzing")]
pub fn fuzz_alloc_bound(input_len: usize) -> usize {
    input_len.saturating_mul(2 + 1024).saturating_add(10 << 20)
}

/// One message of a bag: `(topic, schema name, schema data, header, data)`.
pub type OwnedMessage = (String, String, Vec<u8>, rec::MessageHeader, Vec<u8>);

/// Every message of an in-memory bag, in file order, read by the crate's
/// `MessageStream` (tests and small bags).
pub fn read_all_messages(bytes: &[u8]) -> Result<Vec<OwnedMessage>, String> {
    let mut out = Vec::new();
    for m in mcap::MessageStream::new(bytes).map_err(|e| e.to_string())? {
        let m = m.map_err(|e| e.to_string())?;
        let (name, data) = m
            .channel
            .schema
            .as_ref()
            .map(|s| (s.name.clone(), s.data.to_vec()))
            .unwrap_or_default();
        out.push((
            m.channel.topic.clone(),
            name,
            data,
            rec::MessageHeader {
                channel_id: m.channel.id,
                sequence: m.sequence,
                log_time: m.log_time,
                publish_time: m.publish_time,
            },
            m.data.into_owned(),
        ));
    }
    Ok(out)
}

/// An empty metadata map (channels without metadata).
pub fn no_metadata() -> BTreeMap<String, String> {
    BTreeMap::new()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn bag_bytes(comp: Compression, n: u32) -> Vec<u8> {
        let mut w = open_writer(std::io::Cursor::new(Vec::new()), comp, "test").unwrap();
        let s = w.add_schema("pkg/msg/A", "ros2msg", b"int32 a\n").unwrap();
        let mut meta = BTreeMap::new();
        meta.insert("k".to_string(), "v".to_string());
        let c = w.add_channel(s, "/a", "cdr", &meta).unwrap();
        for i in 0..n {
            let h = rec::MessageHeader {
                channel_id: c,
                sequence: i,
                log_time: i as u64,
                publish_time: 0,
            };
            let data: Vec<u8> = (0..(30 + (i * 7919) % 5000))
                .map(|k| (k ^ i) as u8)
                .collect();
            w.write_to_known_channel(&h, &data).unwrap();
        }
        w.finish().unwrap();
        w.into_inner().into_inner()
    }

    /// Streaming yields the crate's messages, and every computed place holds
    /// exactly that message's bytes (the slices the store records).
    #[test]
    fn streamed_places_hold_the_crates_messages() {
        for comp in [Compression::None, Compression::Zstd, Compression::Lz4] {
            // 4000 messages of 30 B to 5 KB (~10 MB): several 4 MiB chunks.
            let bytes = bag_bytes(comp, 4000);
            let want = read_all_messages(&bytes).unwrap();
            assert_eq!(want.len(), 4000, "{comp:?}");
            let mut got = Vec::new();
            let mut hashed = 0usize;
            let mut decompressed = std::collections::BTreeMap::new();
            let end = stream_records::<_, String>(
                &bytes[..],
                |b| hashed += b.len(),
                |place, r| {
                    if let Record::Message { header, data } = r {
                        let at = match place {
                            Place::File(o) => o as usize,
                            Place::Chunk { chunk, offset } => {
                                let a = chunk.records_offset as usize;
                                let out =
                                    decompressed.entry(chunk.record_offset).or_insert_with(|| {
                                        let compressed = &bytes[a..a + chunk.records_len as usize];
                                        let mut out = Vec::new();
                                        radlab_store::bag::decompress_chunk(
                                            chunk.compression,
                                            compressed,
                                            chunk.header.uncompressed_size as usize,
                                            &mut out,
                                        )
                                        .unwrap();
                                        out
                                    });
                                let s = offset as usize + radlab_store::bag::MESSAGE_DATA_START;
                                assert_eq!(&out[s..s + data.len()], &data[..], "{comp:?}");
                                a
                            }
                        };
                        assert!(at > 0);
                        got.push((header.sequence, data.into_owned()));
                    }
                    Ok(())
                },
            )
            .unwrap();
            assert_eq!(end.bytes_read as usize, bytes.len());
            assert_eq!(hashed, bytes.len());
            assert!(
                decompressed.len() >= 2,
                "{comp:?}: {} chunks",
                decompressed.len()
            );
            assert_eq!(got.len(), want.len());
            for ((seq, d), w) in got.iter().zip(&want) {
                assert_eq!(*seq, w.3.sequence);
                assert_eq!(d, &w.4);
            }
        }
    }

    /// Found reading the read loop for the `mcap` fuzz target (and checked
    /// with it): a 21-byte file
    /// whose first record claims 2^31 - 256 bytes made the reader's buffer
    /// that large (zero-filled) before a byte of the record was read.
    #[test]
    fn a_huge_record_length_is_not_allocated_before_its_bytes_exist() {
        struct Probe<'a> {
            data: &'a [u8],
            largest_buffer: usize,
        }
        impl Read for Probe<'_> {
            fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
                self.largest_buffer = self.largest_buffer.max(buf.len());
                let n = buf.len().min(self.data.len());
                buf[..n].copy_from_slice(&self.data[..n]);
                self.data = &self.data[n..];
                Ok(n)
            }
        }
        let bytes = include_bytes!("../../fuzz/regressions/mcap/record_claims_2gib.mcap");
        let mut probe = Probe {
            data: bytes,
            largest_buffer: 0,
        };
        let e = stream_records::<_, ()>(&mut probe, |_| {}, |_, _| Ok(())).unwrap_err();
        match e {
            StreamError::Mcap { message, .. } => {
                assert!(message.contains("truncated"), "{message}")
            }
            e => panic!("{e:?}"),
        }
        assert!(
            probe.largest_buffer <= 1 << 20,
            "read into a buffer of {} bytes",
            probe.largest_buffer
        );
    }

    /// Found by the `mcap` fuzz target (allocation bound): a Chunk whose
    /// `compression` string claims 15 MB in a 344-byte record made the
    /// crate reserve the 15 MB before reading the string.
    #[test]
    fn a_string_longer_than_its_record_is_refused_before_parsing() {
        let bytes =
            include_bytes!("../../fuzz/regressions/mcap/chunk_compression_string_claims_15mb.mcap");
        let e = stream_records::<_, ()>(&bytes[..], |_| {}, |_, _| Ok(())).unwrap_err();
        match e {
            StreamError::Mcap { message, at, .. } => {
                assert!(
                    message.contains("record 0x06: a string of 15138819 bytes"),
                    "{message}"
                );
                assert_eq!(at, 8 + 9 + 22, "the Chunk record follows the Header");
            }
            e => panic!("{e:?}"),
        }
        // Every record kind with strings: a Header whose profile claims 4 GiB.
        let e = check_string_lengths(op::HEADER, &[0xFF, 0xFF, 0xFF, 0xFF, b'r']).unwrap_err();
        assert!(e.contains("4294967295 bytes"), "{e}");
        let mut channel = vec![1, 0, 1, 0];
        for s in ["/t", "cdr"] {
            channel.extend_from_slice(&(s.len() as u32).to_le_bytes());
            channel.extend_from_slice(s.as_bytes());
        }
        channel.extend_from_slice(&9u32.to_le_bytes()); // map of 9 bytes
        channel.extend_from_slice(&1000u32.to_le_bytes()); // key claims 1000
        channel.extend_from_slice(b"abcde");
        let e = check_string_lengths(op::CHANNEL, &channel).unwrap_err();
        assert!(e.contains("map string of 1000 bytes"), "{e}");
    }

    /// Found by the `mcap` fuzz target: a zstd chunk whose records hold
    /// one claiming 1.4e17 bytes made the crate's decompressing chunk reader
    /// reserve that length, and the process aborted. Chunks are now
    /// decompressed here and checked like stored ones.
    #[test]
    fn a_record_claiming_1e17_bytes_in_a_compressed_chunk_is_an_error() {
        let bytes =
            include_bytes!("../../fuzz/regressions/mcap/zstd_chunk_record_claims_1e17_bytes.mcap");
        let e = stream_records::<_, ()>(&bytes[..], |_| {}, |_, _| Ok(())).unwrap_err();
        assert!(
            matches!(e, StreamError::Mcap { chunk: Some(_), .. }),
            "{e:?}"
        );
        // A chunk header claiming more than radlab reads in one chunk.
        let mut bag = bag_bytes(Compression::Zstd, 5);
        let chunk = bag
            .windows(9)
            .position(|w| w[0] == op::CHUNK && w[1..9] != [0; 8])
            .expect("a chunk record");
        // uncompressed_size follows the two u64 times of the chunk body.
        let at = chunk + 9 + 16;
        bag[at..at + 8].copy_from_slice(&(MAX_CHUNK_BYTES + 1).to_le_bytes());
        let message = mcap_error(&bag);
        assert!(message.contains("more than radlab reads"), "{message}");
    }

    /// The message of the MCAP error that streaming `bytes` must end in.
    fn mcap_error(bytes: &[u8]) -> String {
        match stream_records::<_, ()>(bytes, |_| {}, |_, _| Ok(())).unwrap_err() {
            StreamError::Mcap { message, .. } => message,
            e => panic!("{e:?}"),
        }
    }

    #[test]
    fn a_chunk_record_running_past_the_chunk_is_an_error_naming_it() {
        // Found by the fuzz target: a stored chunk whose record claims
        // nearly 2^64 bytes (the crate's `9 + len` overflowed).
        let bytes =
            include_bytes!("../../fuzz/regressions/mcap/stored_chunk_record_length_overflows.mcap");
        let e = stream_records::<_, ()>(&bytes[..], |_| {}, |_, _| Ok(())).unwrap_err();
        match e {
            StreamError::Mcap {
                chunk: Some(_),
                message,
                ..
            } => assert!(message.contains("past their end"), "{message}"),
            e => panic!("{e:?}"),
        }
        // The same in a bag radlab wrote: its first chunk's first record
        // made to claim as many bytes as all the chunk's records.
        let mut bag = bag_bytes(Compression::None, 5);
        let chunk = bag
            .windows(9)
            .position(|w| w[0] == op::CHUNK && w[1..9] != [0; 8])
            .expect("a chunk record");
        // After the opcode and length: two u64 times, the uncompressed size
        // and CRC, the compression string (u32 length, empty), then the
        // records' u64 length and the records.
        let records = chunk + 9 + 8 + 8 + 8 + 4 + 4 + 8;
        let records_len = u64::from_le_bytes(bag[records - 8..records].try_into().unwrap());
        bag[records + 1..records + 9].copy_from_slice(&records_len.to_le_bytes());
        let message = mcap_error(&bag);
        assert!(message.contains("past their end"), "{message}");
    }

    #[test]
    fn a_map_string_across_the_map_end_is_an_error_naming_it() {
        // Found by the fuzz target: a channel's metadata map whose last
        // string's length prefix begins 2 bytes before the map's end; the
        // crate read the length from past the map and allocated 1.7 GB.
        let bytes = include_bytes!(
            "../../fuzz/regressions/mcap/channel_map_string_length_crosses_the_map_end.mcap"
        );
        let message = mcap_error(bytes);
        assert!(message.contains("crosses the map's end"), "{message}");
        // A map of one key and a value whose length prefix is cut by the
        // map's end, directly.
        let mut body = Vec::new();
        body.extend_from_slice(&1u16.to_le_bytes()); // channel id
        body.extend_from_slice(&1u16.to_le_bytes()); // schema id
        for s in ["/a", "cdr"] {
            body.extend_from_slice(&(s.len() as u32).to_le_bytes());
            body.extend_from_slice(s.as_bytes());
        }
        body.extend_from_slice(&(4u32 + 1 + 2).to_le_bytes()); // map bytes
        body.extend_from_slice(&1u32.to_le_bytes());
        body.push(b'k');
        body.extend_from_slice(&[0xff, 0xff]); // half a length prefix
        body.extend_from_slice(&[0xff, 0x7f]); // the rest, past the map
        let e = check_string_lengths(op::CHANNEL, &body).unwrap_err();
        assert!(e.contains("crosses the map's end"), "{e}");
    }

    #[test]
    fn truncated_and_foreign_files_are_refused() {
        let bytes = bag_bytes(Compression::Zstd, 50);
        let cut = &bytes[..bytes.len() - 40];
        let e = stream_records::<_, String>(cut, |_| {}, |_, _| Ok(())).unwrap_err();
        assert!(matches!(e, StreamError::Mcap { .. }), "{e:?}");
        let e = stream_records::<_, String>(&b"PK\x03\x04 not a bag"[..], |_| {}, |_, _| Ok(()))
            .unwrap_err();
        match e {
            StreamError::Mcap { message, .. } => {
                assert!(message.contains("not an MCAP"), "{message}")
            }
            e => panic!("{e:?}"),
        }
    }
}
