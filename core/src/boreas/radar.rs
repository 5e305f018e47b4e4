//! Boreas / Boreas-RT radar polar PNG (docs/design/boreas-format.md §3).
//!
//! A scan is an 8-bit greyscale PNG with one row per azimuth (400 rows for
//! the Navtech sensors). Each row starts with 11 metadata bytes:
//!
//! | bytes | type | meaning |
//! |---|---|---|
//! | 0..8 | `i64` LE | UTC timestamp of this azimuth, µs |
//! | 8..10 | `u16` LE | encoder count, 5600 counts per revolution |
//! | 10 | `u8` | Boreas-RT: chirp type (255 up, 0 down); older Boreas: "valid" flag |
//!
//! followed by one power byte per range bin: 3360 bins for the CIR204 (Boreas)
//! and 6848 for the RAS6 (Boreas-RT).
//!
//! Range convention (the interface contract's): bin `k` (0-based, counted
//! after the metadata columns) lies at `k * resolution_m + range_offset_m`.
//! pyboreas' Cartesian helper instead uses `(k + 0.5) * resolution_m` with no
//! offset; radlab never mixes the two.

use std::f64::consts::PI;
use std::io::Cursor;

use crate::{Error, Result};

/// Metadata bytes at the start of every azimuth row.
pub const METADATA_BYTES: usize = 11;
/// Encoder counts per revolution.
pub const ENCODER_SIZE: u32 = 5600;
/// The radar range resolution changed at this instant (2021-09-21 00:00 UTC),
/// in µs since the Unix epoch.
pub const RESOLUTION_UPGRADE_TIME_US: i64 = 1_632_182_400_000_000;
/// Range bin spacing before [`RESOLUTION_UPGRADE_TIME_US`], m.
pub const RES_BEFORE_M: f64 = 0.0596;
/// Range bin spacing after [`RESOLUTION_UPGRADE_TIME_US`] (includes all of Boreas-RT), m.
pub const RES_AFTER_M: f64 = 0.04381;
/// Additive range offset of Boreas radars when `misc_calibrations.yaml` gives none, m.
pub const DEFAULT_RANGE_OFFSET_M: f64 = -0.31;
/// Range bins of the Navtech CIR204-H (Boreas).
pub const CIR204_BINS: usize = 3360;
/// Range bins of the Navtech RAS6 (Boreas-RT).
pub const RAS6_BINS: usize = 6848;
/// The bin counts a radar PNG may carry.
pub const ALLOWED_BINS: [usize; 2] = [CIR204_BINS, RAS6_BINS];
/// Fewest azimuth rows a scan may have (the scan timestamp is row `floor(M/2) - 1`,
/// and a Boreas scan has 400 rows; fewer than 200 means a broken file).
pub const MIN_AZIMUTHS: usize = 200;
/// Most azimuth rows a scan may have: one per encoder count. Guards against
/// corrupt headers that would make the decoder allocate gigabytes.
pub const MAX_AZIMUTHS: usize = ENCODER_SIZE as usize;
/// The most deflate (PNG's compression) can expand its input: a 258-byte
/// match coded in 2 bits, 1032:1 (zlib's technical notes). A PNG of `n`
/// bytes holds at most `1032 n` bytes of filtered rows, so a shorter file
/// than that cannot be the scan its header claims.
pub const MAX_DEFLATE_RATIO: usize = 1032;

/// Chirp direction of one azimuth (Boreas-RT triangular modulation).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Chirp {
    /// Up-chirp: metadata byte 10 non-zero (255 in Boreas-RT).
    Up,
    /// Down-chirp: metadata byte 10 == 0.
    Down,
}

/// One decoded polar radar scan.
///
/// Row `i` of every per-row vector is azimuth row `i` of the PNG. `power` is
/// row-major, `num_azimuths() x num_bins`.
#[derive(Debug, Clone, PartialEq)]
pub struct RadarScan {
    /// UTC timestamp of each azimuth row, µs (metadata bytes 0..8, i64 LE).
    pub timestamps_us: Vec<i64>,
    /// Encoder count of each row (bytes 8..10, u16 LE); azimuth = encoder · 2π / 5600.
    pub encoders: Vec<u16>,
    /// Raw metadata byte 10 of each row: 255 up-chirp, 0 down-chirp in Boreas-RT
    /// (any non-zero value counts as up, as in srd); "valid" flag in old Boreas.
    pub chirp_bytes: Vec<u8>,
    /// Range bins per row: 3360 (CIR204) or 6848 (RAS6).
    pub num_bins: usize,
    /// Power bytes, row-major, `num_azimuths() * num_bins`.
    pub power: Vec<u8>,
    /// Range bin spacing, m.
    pub resolution_m: f64,
    /// Additive range offset, m: range of bin k = k · resolution_m + range_offset_m.
    pub range_offset_m: f64,
}

impl RadarScan {
    /// Number of azimuth rows.
    pub fn num_azimuths(&self) -> usize {
        self.timestamps_us.len()
    }

    /// Azimuth of `row`, rad: encoder · 2π / 5600, measured clockwise from
    /// radar +x (forward) toward +y (right).
    pub fn azimuth_rad(&self, row: usize) -> f64 {
        f64::from(self.encoders[row]) * (2.0 * PI / f64::from(ENCODER_SIZE))
    }

    /// Chirp of `row`: [`Chirp::Up`] when byte 10 is non-zero.
    pub fn chirp(&self, row: usize) -> Chirp {
        if self.chirp_bytes[row] != 0 {
            Chirp::Up
        } else {
            Chirp::Down
        }
    }

    /// The scan's timestamp, µs: the timestamp of row `floor(M/2) - 1`
    /// (row 199 for M = 400), which is also the Boreas file name.
    pub fn timestamp_us(&self) -> i64 {
        self.timestamps_us[scan_time_row(self.num_azimuths())]
    }

    /// Power bytes of `row` (`num_bins` of them).
    pub fn row_power(&self, row: usize) -> &[u8] {
        &self.power[row * self.num_bins..(row + 1) * self.num_bins]
    }

    /// Range of `bin`, m: `bin * resolution_m + range_offset_m` (contract convention).
    pub fn range_m(&self, bin: usize) -> f64 {
        bin as f64 * self.resolution_m + self.range_offset_m
    }

    /// Inverse of [`Self::range_m`]: the fractional bin at `range_m`,
    /// `(range_m − range_offset_m) / resolution_m` (may be out of `0..num_bins`).
    pub fn fractional_bin(&self, range_m: f64) -> f64 {
        (range_m - self.range_offset_m) / self.resolution_m
    }
}

/// Row whose timestamp is the scan's timestamp: `floor(M/2) - 1`.
fn scan_time_row(num_rows: usize) -> usize {
    (num_rows / 2).saturating_sub(1)
}

/// Range bin spacing for a scan taken at `t_us`: [`RES_BEFORE_M`] up to and
/// including [`RESOLUTION_UPGRADE_TIME_US`], [`RES_AFTER_M`] strictly after
/// (pyboreas: `t > radar_resolution_upgrade_time`).
pub fn resolution_for_timestamp(t_us: i64) -> f64 {
    if t_us > RESOLUTION_UPGRADE_TIME_US {
        RES_AFTER_M
    } else {
        RES_BEFORE_M
    }
}

/// Options of [`decode_radar_png`].
#[derive(Debug, Clone, Copy)]
pub struct RadarDecodeOptions {
    /// Range bin spacing, m; `None` picks it from the scan timestamp with
    /// [`resolution_for_timestamp`].
    pub resolution_m: Option<f64>,
    /// Additive range offset, m (the sequence's `misc_calibrations.yaml: radar_offset`).
    pub range_offset_m: f64,
}

impl Default for RadarDecodeOptions {
    fn default() -> Self {
        RadarDecodeOptions {
            resolution_m: None,
            range_offset_m: DEFAULT_RANGE_OFFSET_M,
        }
    }
}

fn allowed_widths_text() -> String {
    format!(
        "{} (11 + {} bins, CIR204) or {} (11 + {} bins, RAS6)",
        METADATA_BYTES + CIR204_BINS,
        CIR204_BINS,
        METADATA_BYTES + RAS6_BINS,
        RAS6_BINS
    )
}

/// Decodes a Boreas radar polar PNG.
///
/// Validates: a PNG at all, 8-bit greyscale, width 11 + 3360 or 11 + 6848,
/// 200 to 5600 rows, row timestamps strictly increasing. Every error names
/// `source_name` and where the problem is.
///
/// The image is decoded once into a single buffer; metadata is parsed in one
/// pass and the power bytes are compacted in place (no per-row allocation).
pub fn decode_radar_png(
    png_bytes: &[u8],
    source_name: &str,
    opts: &RadarDecodeOptions,
) -> Result<RadarScan> {
    let png_err = |at: &str, e: png::DecodingError| {
        Error::format(
            source_name,
            Some(at.to_string()),
            format!("not a readable PNG ({} bytes): {e}", png_bytes.len()),
        )
    };
    let mut decoder = png::Decoder::new(Cursor::new(png_bytes));
    let (width, height, color, depth) = {
        // Only IHDR: the dimensions are checked before anything is allocated.
        let info = decoder
            .read_header_info()
            .map_err(|e| png_err("PNG header", e))?;
        (
            info.width as usize,
            info.height as usize,
            info.color_type,
            info.bit_depth,
        )
    };
    if color != png::ColorType::Grayscale || depth != png::BitDepth::Eight {
        return Err(Error::format(
            source_name,
            Some("PNG header".into()),
            format!("radar PNG must be 8-bit greyscale, found {color:?} with {depth:?} bit depth"),
        ));
    }
    if width < METADATA_BYTES || !ALLOWED_BINS.contains(&(width - METADATA_BYTES)) {
        return Err(Error::format(
            source_name,
            Some("PNG header".into()),
            format!(
                "PNG width {width} px is not a Boreas radar width; expected {}",
                allowed_widths_text()
            ),
        ));
    }
    if !(MIN_AZIMUTHS..=MAX_AZIMUTHS).contains(&height) {
        return Err(Error::format(
            source_name,
            Some("PNG header".into()),
            format!(
                "radar PNG has {height} azimuth rows; expected {MIN_AZIMUTHS} to {MAX_AZIMUTHS}"
            ),
        ));
    }
    // Rows are stored filtered: one filter byte, then the pixels. Refuse a
    // file too short to hold them before allocating the image (a 60-byte
    // header would otherwise cost up to 38 MB).
    let filtered_bytes = height * (width + 1);
    if png_bytes.len().saturating_mul(MAX_DEFLATE_RATIO) < filtered_bytes {
        return Err(Error::format(
            source_name,
            Some("PNG image data".into()),
            format!(
                "{} bytes cannot hold {width} x {height} px ({filtered_bytes} filtered bytes at most {MAX_DEFLATE_RATIO}:1 deflate); the file is truncated or its header is wrong",
                png_bytes.len()
            ),
        ));
    }
    let mut reader = decoder.read_info().map_err(|e| png_err("PNG header", e))?;
    let mut buf = vec![0u8; width * height];
    reader
        .next_frame(&mut buf)
        .map_err(|e| png_err("PNG image data", e))?;

    let num_bins = width - METADATA_BYTES;
    let mut timestamps_us = Vec::with_capacity(height);
    let mut encoders = Vec::with_capacity(height);
    let mut chirp_bytes = Vec::with_capacity(height);
    for (row, line) in buf.chunks_exact(width).enumerate() {
        let t = i64::from_le_bytes(line[0..8].try_into().expect("8 bytes"));
        if let Some(&prev) = timestamps_us.last()
            && t <= prev
        {
            return Err(Error::format(
                source_name,
                Some(format!("row {row}")),
                format!(
                    "azimuth timestamps must increase strictly: row {row} has {t} us, row {} has {prev} us",
                    row - 1
                ),
            ));
        }
        timestamps_us.push(t);
        encoders.push(u16::from_le_bytes([line[8], line[9]]));
        chirp_bytes.push(line[10]);
    }
    // Compact the power bytes in place: row r moves from r*width+11 to r*num_bins.
    for row in 0..height {
        let src = row * width + METADATA_BYTES;
        buf.copy_within(src..src + num_bins, row * num_bins);
    }
    buf.truncate(height * num_bins);

    let t_scan = timestamps_us[scan_time_row(height)];
    let resolution_m = opts
        .resolution_m
        .unwrap_or_else(|| resolution_for_timestamp(t_scan));
    if !(resolution_m.is_finite() && resolution_m > 0.0) {
        return Err(Error::invalid(
            "resolution_m",
            format!(
                "range resolution must be positive and finite, got {resolution_m} (decoding {source_name})"
            ),
        ));
    }
    if !opts.range_offset_m.is_finite() {
        return Err(Error::invalid(
            "range_offset_m",
            format!(
                "range offset must be finite, got {} (decoding {source_name})",
                opts.range_offset_m
            ),
        ));
    }
    Ok(RadarScan {
        timestamps_us,
        encoders,
        chirp_bytes,
        num_bins,
        power: buf,
        resolution_m,
        range_offset_m: opts.range_offset_m,
    })
}

/// Checks that `scan` is something [`decode_radar_png`] would produce.
fn validate_scan(scan: &RadarScan) -> Result<()> {
    let rows = scan.timestamps_us.len();
    if scan.encoders.len() != rows || scan.chirp_bytes.len() != rows {
        return Err(Error::invalid(
            "RadarScan",
            format!(
                "per-row vectors differ in length: {} timestamps, {} encoders, {} chirp bytes",
                rows,
                scan.encoders.len(),
                scan.chirp_bytes.len()
            ),
        ));
    }
    if !ALLOWED_BINS.contains(&scan.num_bins) {
        return Err(Error::invalid(
            "num_bins",
            format!(
                "{} bins is not a Boreas radar bin count; expected {CIR204_BINS} or {RAS6_BINS}",
                scan.num_bins
            ),
        ));
    }
    if scan.power.len() != rows * scan.num_bins {
        return Err(Error::invalid(
            "power",
            format!(
                "{} power bytes for {rows} rows x {} bins (expected {})",
                scan.power.len(),
                scan.num_bins,
                rows * scan.num_bins
            ),
        ));
    }
    if !(MIN_AZIMUTHS..=MAX_AZIMUTHS).contains(&rows) {
        return Err(Error::invalid(
            "timestamps_us",
            format!("{rows} azimuth rows; expected {MIN_AZIMUTHS} to {MAX_AZIMUTHS}"),
        ));
    }
    if let Some(row) = (1..rows).find(|&r| scan.timestamps_us[r] <= scan.timestamps_us[r - 1]) {
        return Err(Error::invalid(
            "timestamps_us",
            format!(
                "azimuth timestamps must increase strictly: row {row} has {} us, row {} has {} us",
                scan.timestamps_us[row],
                row - 1,
                scan.timestamps_us[row - 1]
            ),
        ));
    }
    Ok(())
}

/// Encodes a scan as a Boreas radar polar PNG (8-bit grey, fast compression).
///
/// The PNG carries only the rows' metadata and power; `resolution_m` and
/// `range_offset_m` are not stored, so `decode(encode(s)) == s` holds when
/// `s` uses the resolution [`resolution_for_timestamp`] picks and the offset
/// of the decode options. Scans that [`decode_radar_png`] would reject (wrong
/// bin count, fewer than 200 rows, non-increasing timestamps, inconsistent
/// lengths) are rejected here too.
pub fn encode_radar_png(scan: &RadarScan) -> Result<Vec<u8>> {
    validate_scan(scan)?;
    let rows = scan.num_azimuths();
    let width = METADATA_BYTES + scan.num_bins;
    let mut image = Vec::with_capacity(rows * width);
    for row in 0..rows {
        image.extend_from_slice(&scan.timestamps_us[row].to_le_bytes());
        image.extend_from_slice(&scan.encoders[row].to_le_bytes());
        image.push(scan.chirp_bytes[row]);
        image.extend_from_slice(scan.row_power(row));
    }
    encode_grey8(width, rows, &image)
}

/// 8-bit greyscale PNG with fast compression; `data.len() == width * height` is checked by callers.
pub(crate) fn encode_grey8(width: usize, height: usize, data: &[u8]) -> Result<Vec<u8>> {
    let enc_err =
        |e: png::EncodingError| Error::invalid("png", format!("PNG encoding failed: {e}"));
    let w = u32::try_from(width)
        .map_err(|_| Error::invalid("width_px", format!("{width} px does not fit a PNG")))?;
    let h = u32::try_from(height)
        .map_err(|_| Error::invalid("height_px", format!("{height} px does not fit a PNG")))?;
    let mut out = Vec::with_capacity(data.len() / 2 + 1024);
    {
        let mut encoder = png::Encoder::new(&mut out, w, h);
        encoder.set_color(png::ColorType::Grayscale);
        encoder.set_depth(png::BitDepth::Eight);
        encoder.set_compression(png::Compression::Fast);
        let mut writer = encoder.write_header().map_err(enc_err)?;
        writer.write_image_data(data).map_err(enc_err)?;
        writer.finish().map_err(enc_err)?;
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A synthetic RAS6-shaped scan: 400 rows, encoder 7 + 14 i, alternating chirp.
    pub(crate) fn synthetic_scan(t0_us: i64) -> RadarScan {
        let rows = 400;
        let num_bins = RAS6_BINS;
        let power = (0..rows * num_bins).map(|i| (i * 7 % 251) as u8).collect();
        RadarScan {
            timestamps_us: (0..rows as i64).map(|i| t0_us + 625 * i).collect(),
            encoders: (0..rows as u16).map(|i| 7 + 14 * i).collect(),
            chirp_bytes: (0..rows)
                .map(|i| if i % 2 == 0 { 0 } else { 255 })
                .collect(),
            num_bins,
            power,
            resolution_m: resolution_for_timestamp(t0_us + 625 * 199),
            range_offset_m: DEFAULT_RANGE_OFFSET_M,
        }
    }

    #[test]
    fn round_trip_synthetic() {
        let scan = synthetic_scan(1_733_239_501_859_565);
        let png = encode_radar_png(&scan).unwrap();
        let back = decode_radar_png(&png, "synthetic.png", &RadarDecodeOptions::default()).unwrap();
        assert_eq!(back, scan);
        assert_eq!(back.timestamp_us(), 1_733_239_501_859_565 + 625 * 199);
        assert_eq!(back.chirp(0), Chirp::Down);
        assert_eq!(back.chirp(1), Chirp::Up);
        assert!((back.azimuth_rad(0) - 7.0 * 2.0 * PI / 5600.0).abs() < 1e-15);
        assert!((back.range_m(10) - (10.0 * RES_AFTER_M - 0.31)).abs() < 1e-12);
        assert!((back.fractional_bin(back.range_m(123)) - 123.0).abs() < 1e-9);
    }

    #[test]
    fn resolution_switches_after_upgrade() {
        assert_eq!(
            resolution_for_timestamp(RESOLUTION_UPGRADE_TIME_US),
            RES_BEFORE_M
        );
        assert_eq!(
            resolution_for_timestamp(RESOLUTION_UPGRADE_TIME_US + 1),
            RES_AFTER_M
        );
        assert_eq!(
            resolution_for_timestamp(1_630_597_331_060_160),
            RES_BEFORE_M
        );
    }

    #[test]
    fn rejects_colour_and_16_bit() {
        for (color, depth, bpp) in [
            (png::ColorType::Rgb, png::BitDepth::Eight, 3),
            (png::ColorType::Grayscale, png::BitDepth::Sixteen, 2),
        ] {
            let (w, h) = (6859u32, 400u32);
            let mut out = Vec::new();
            let mut enc = png::Encoder::new(&mut out, w, h);
            enc.set_color(color);
            enc.set_depth(depth);
            let mut wr = enc.write_header().unwrap();
            wr.write_image_data(&vec![0; (w * h) as usize * bpp])
                .unwrap();
            wr.finish().unwrap();
            let e = decode_radar_png(&out, "colour.png", &RadarDecodeOptions::default())
                .unwrap_err()
                .to_string();
            assert!(
                e.contains("colour.png") && e.contains("8-bit greyscale"),
                "{e}"
            );
        }
    }

    fn crc32(bytes: &[u8]) -> u32 {
        let mut c = 0xFFFF_FFFFu32;
        for &b in bytes {
            c ^= u32::from(b);
            for _ in 0..8 {
                c = if c & 1 != 0 {
                    0xEDB8_8320 ^ (c >> 1)
                } else {
                    c >> 1
                };
            }
        }
        !c
    }

    #[test]
    fn huge_height_is_rejected_before_allocating() {
        // PNG signature + IHDR claiming 6859 x 10_000_000 8-bit grey, no image data.
        let mut png = vec![0x89, b'P', b'N', b'G', 0x0D, 0x0A, 0x1A, 0x0A];
        let mut ihdr = b"IHDR".to_vec();
        ihdr.extend_from_slice(&6859u32.to_be_bytes());
        ihdr.extend_from_slice(&10_000_000u32.to_be_bytes());
        ihdr.extend_from_slice(&[8, 0, 0, 0, 0]);
        png.extend_from_slice(&13u32.to_be_bytes());
        png.extend_from_slice(&ihdr);
        png.extend_from_slice(&crc32(&ihdr).to_be_bytes());
        let e = decode_radar_png(&png, "huge.png", &RadarDecodeOptions::default())
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("huge.png") && e.contains("10000000 azimuth rows"),
            "{e}"
        );
    }

    /// Found with the `radar_png` fuzz target's allocation bound, from an
    /// input written for it (random mutation rarely keeps the chunk CRCs
    /// right): a 65-byte file whose header claims 6859 x 5600 px (allowed
    /// dimensions) made the decoder allocate the 38 MB image before reading
    /// any image data.
    #[test]
    fn short_file_claiming_a_full_scan_is_refused_before_allocating() {
        let png = include_bytes!("../../../fuzz/regressions/radar_png/header_claims_38mb.png");
        assert_eq!(png.len(), 65);
        let e = decode_radar_png(png, "short.png", &RadarDecodeOptions::default())
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("short.png") && e.contains("65 bytes cannot hold 6859 x 5600 px"),
            "{e}"
        );
    }

    #[test]
    fn encode_rejects_bad_scans() {
        let mut scan = synthetic_scan(0);
        scan.timestamps_us[10] = scan.timestamps_us[9];
        let e = encode_radar_png(&scan).unwrap_err().to_string();
        assert!(e.contains("row 10"), "{e}");
        let mut scan = synthetic_scan(0);
        scan.power.pop();
        assert!(encode_radar_png(&scan).is_err());
    }
}
