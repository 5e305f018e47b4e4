//! Files that are slices of an MCAP bag (table `file_slices`): one message,
//! read by seeking into the bag, decompressing only its chunk, and turning
//! the message's CDR data into the payload readers expect (a radar PNG, a
//! Boreas lidar `.bin`). See `migrations/sqlite/0050_file_slices.sql`.
//!
//! MCAP layout facts used (MCAP specification, "Records": Chunk, Message):
//! a record is `opcode u8, length u64 LE, body`; a Message body is
//! `channel_id u16, sequence u32, log_time u64, publish_time u64, data`;
//! a chunk's `records` field is compressed whole with `zstd` or `lz4`
//! (LZ4 frame format) or stored as is (`""`).

use std::io::{Read, Seek, SeekFrom};

use crate::{DbConn, DbPool};
use radlab_core::boreas::encode_lidar_bin;
use radlab_core::ros2::{CdrReader, CompressedImage, PointCloud2, pointcloud_to_lidar_points};
use sqlx::FromRow;

use crate::{Error, Result};

/// Bytes of a Message record's header before its data: opcode, length and
/// the fixed fields.
pub const MESSAGE_DATA_START: usize = 1 + 8 + 2 + 4 + 8 + 8;

/// How a message's data becomes the payload of its slice.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SlicePayload {
    /// `sensor_msgs/msg/CompressedImage`: its `data` bytes (a radar PNG).
    CompressedImageData,
    /// `sensor_msgs/msg/PointCloud2`: its points in the Boreas `.bin` layout.
    PointCloud2BoreasBin,
}

impl SlicePayload {
    pub fn as_str(&self) -> &'static str {
        match self {
            SlicePayload::CompressedImageData => "compressed-image-data",
            SlicePayload::PointCloud2BoreasBin => "pointcloud2-boreas-bin",
        }
    }
    fn parse(s: &str) -> Result<Self> {
        match s {
            "compressed-image-data" => Ok(SlicePayload::CompressedImageData),
            "pointcloud2-boreas-bin" => Ok(SlicePayload::PointCloud2BoreasBin),
            _ => Err(Error::Corrupt {
                table: "file_slices",
                column: "payload",
                message: format!("unknown payload `{s}`"),
            }),
        }
    }

    /// The payload of one message's CDR `data`; `source` names the message
    /// in errors. Returns the payload and, for point clouds, the number of
    /// non-finite points dropped.
    pub fn decode(&self, data: &[u8], source: &str) -> radlab_core::Result<(Vec<u8>, usize)> {
        let mut r = CdrReader::new(data, source)?;
        match self {
            SlicePayload::CompressedImageData => {
                Ok((CompressedImage::decode(&mut r)?.data.to_vec(), 0))
            }
            SlicePayload::PointCloud2BoreasBin => {
                let cloud = PointCloud2::decode(&mut r)?;
                let (points, dropped) = pointcloud_to_lidar_points(&cloud, source)?;
                let mut out = Vec::with_capacity(points.len() * 24);
                encode_lidar_bin(&points, &mut out);
                Ok((out, dropped))
            }
        }
    }
}

/// Chunk compressions radlab reads.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Compression {
    None,
    Zstd,
    Lz4,
}

impl Compression {
    /// From the chunk's `compression` string; `None` for an unknown one.
    pub fn from_mcap(s: &str) -> Option<Self> {
        match s {
            "" => Some(Compression::None),
            "zstd" => Some(Compression::Zstd),
            "lz4" => Some(Compression::Lz4),
            _ => None,
        }
    }
    pub fn as_str(&self) -> &'static str {
        match self {
            Compression::None => "",
            Compression::Zstd => "zstd",
            Compression::Lz4 => "lz4",
        }
    }
}

/// What to reserve before decompressing: the claimed size, but never more
/// than the compressed bytes could plausibly give (64:1 and 1 MiB), so a
/// header claiming gigabytes over a few bytes allocates nothing large; the
/// vector grows past it for real data.
fn reserve_for(compressed_len: usize, uncompressed_size: usize) -> usize {
    uncompressed_size.min(compressed_len.saturating_mul(64).saturating_add(1 << 20))
}

/// Decompress a chunk's records field into `out` (cleared first); exactly
/// `uncompressed_size` bytes must come out.
pub fn decompress_chunk(
    compression: Compression,
    compressed: &[u8],
    uncompressed_size: usize,
    out: &mut Vec<u8>,
) -> std::result::Result<(), String> {
    out.clear();
    match compression {
        Compression::None => out.extend_from_slice(compressed),
        Compression::Zstd => {
            out.reserve(reserve_for(compressed.len(), uncompressed_size));
            let mut d =
                zstd::stream::read::Decoder::new(compressed).map_err(|e| format!("zstd: {e}"))?;
            (&mut d)
                .take(uncompressed_size as u64 + 1)
                .read_to_end(out)
                .map_err(|e| format!("zstd: {e}"))?;
        }
        Compression::Lz4 => {
            out.reserve(reserve_for(compressed.len(), uncompressed_size));
            let mut d = lz4::Decoder::new(compressed).map_err(|e| format!("lz4: {e}"))?;
            (&mut d)
                .take(uncompressed_size as u64 + 1)
                .read_to_end(out)
                .map_err(|e| format!("lz4: {e}"))?;
        }
    }
    if out.len() != uncompressed_size {
        return Err(format!(
            "decompressed to {} bytes, the chunk header says {uncompressed_size}",
            out.len()
        ));
    }
    Ok(())
}

/// A slice as stored, with its container's location and recorded size.
#[derive(Debug, Clone, FromRow)]
pub struct SliceRow {
    pub file_id: i64,
    pub container_id: i64,
    pub container_location: String,
    pub container_size_bytes: i64,
    pub chunk_offset: Option<i64>,
    pub chunk_length: Option<i64>,
    pub chunk_uncompressed: Option<i64>,
    pub compression: String,
    pub data_offset: i64,
    pub data_length: i64,
    pub payload: String,
}

/// A new slice (see the table's comments).
#[derive(Debug, Clone)]
pub struct NewSlice {
    pub file_id: i64,
    pub container_id: i64,
    /// `(offset, length, uncompressed size)` of a compressed chunk's records.
    pub chunk: Option<(i64, i64, i64)>,
    pub compression: Compression,
    pub data_offset: i64,
    pub data_length: i64,
    pub payload: SlicePayload,
}

pub async fn insert_slice(conn: &mut DbConn, s: &NewSlice) -> Result<()> {
    sqlx::query(
        "INSERT INTO file_slices (file_id, container_id, chunk_offset, chunk_length, chunk_uncompressed, \
         compression, data_offset, data_length, payload) VALUES ($1, $2, $3, $4, $5, $6, $7, $8, $9)",
    )
    .bind(s.file_id)
    .bind(s.container_id)
    .bind(s.chunk.map(|c| c.0))
    .bind(s.chunk.map(|c| c.1))
    .bind(s.chunk.map(|c| c.2))
    .bind(s.compression.as_str())
    .bind(s.data_offset)
    .bind(s.data_length)
    .bind(s.payload.as_str())
    .execute(&mut *conn)
    .await?;
    Ok(())
}

/// The slice of file `file_id`, if it is one.
pub async fn get_slice(pool: &DbPool, file_id: i64) -> Result<Option<SliceRow>> {
    Ok(sqlx::query_as(
        "SELECT s.file_id, s.container_id, c.location AS container_location, \
         c.size_bytes AS container_size_bytes, s.chunk_offset, s.chunk_length, s.chunk_uncompressed, \
         s.compression, s.data_offset, s.data_length, s.payload \
         FROM file_slices s JOIN files c ON c.id = s.container_id WHERE s.file_id = $1",
    )
    .bind(file_id)
    .fetch_optional(pool)
    .await?)
}

/// Read a slice's payload (blocking I/O: call from a blocking thread). The
/// bag's size must still be the one recorded at ingest; the caller checks
/// the payload's own size and hash.
pub fn read_slice_blocking(s: &SliceRow) -> Result<Vec<u8>> {
    let path = &s.container_location;
    let mut f = std::fs::File::open(path).map_err(|e| Error::io(path.clone(), e))?;
    let size = f.metadata().map_err(|e| Error::io(path.clone(), e))?.len() as i64;
    if size != s.container_size_bytes {
        return Err(Error::FileChanged {
            path: path.clone(),
            detail: format!(
                "bag size is {size} bytes, was {} at ingest",
                s.container_size_bytes
            ),
        });
    }
    let changed = |detail: String| Error::FileChanged {
        path: path.clone(),
        detail,
    };
    let read_at = |f: &mut std::fs::File, off: i64, len: i64| -> Result<Vec<u8>> {
        if off < 0 || len < 0 || off + len > size {
            return Err(changed(format!(
                "slice [{off}, {}) lies outside the bag's {size} bytes",
                off + len
            )));
        }
        f.seek(SeekFrom::Start(off as u64))
            .map_err(|e| Error::io(path.clone(), e))?;
        let mut buf = vec![0u8; len as usize];
        f.read_exact(&mut buf)
            .map_err(|e| Error::io(path.clone(), e))?;
        Ok(buf)
    };
    let data = match (s.chunk_offset, s.chunk_length, s.chunk_uncompressed) {
        (Some(off), Some(len), Some(unc)) => {
            let compressed = read_at(&mut f, off, len)?;
            let compression = Compression::from_mcap(&s.compression).ok_or(Error::Corrupt {
                table: "file_slices",
                column: "compression",
                message: format!("unknown compression `{}`", s.compression),
            })?;
            let mut records = Vec::new();
            decompress_chunk(compression, &compressed, unc as usize, &mut records)
                .map_err(|e| changed(format!("chunk at byte {off}: {e}")))?;
            let (a, b) = (
                s.data_offset as usize,
                (s.data_offset + s.data_length) as usize,
            );
            if b > records.len() {
                return Err(changed(format!(
                    "message data [{a}, {b}) lies outside the chunk's {} bytes",
                    records.len()
                )));
            }
            records.truncate(b);
            records.drain(..a);
            records
        }
        _ => read_at(&mut f, s.data_offset, s.data_length)?,
    };
    let payload = SlicePayload::parse(&s.payload)?;
    let source = format!("{path} (file {})", s.file_id);
    Ok(payload.decode(&data, &source)?.0)
}
