//! Polar-to-Cartesian rendering of radar scans (docs/design/boreas-format.md §4).
//!
//! Pixel geometry (pyboreas `radar_polar_to_cartesian`), with `W` =
//! `width_px`, `cr` = `resolution_m` and
//! `cart_min_range = (W/2 − 0.5)·cr` for even `W`, `floor(W/2)·cr` for odd `W`:
//!
//! - pixel (row `i`, column `j`) has its centre at radar-frame
//!   `x = cart_min_range − i·cr` (forward = up the image) and
//!   `y = −cart_min_range + j·cr` (right = right in the image);
//! - the radar sits at the image centre; azimuth `atan2(y, x)` in [0, 2π)
//!   runs clockwise on screen, as in the z-down radar frame.
//!
//! Sampling: bilinear in range and azimuth. **Range uses the contract's
//! convention**, bin `k` at `k · resolution_m + range_offset_m`, so a pixel at
//! range `r` samples fractional bin `(r − range_offset_m) / resolution_m`.
//! pyboreas instead samples bin `(r − res/2) / res` (bin centres at
//! `(k + 0.5)·res`, no offset); images differ from pyboreas' by that shift
//! (about 7.6 bins = 0.33 m at 0.04381 m/bin with the −0.31 m offset).
//! Azimuth uses the true per-row azimuths (like pyboreas' `fix_wobble`),
//! sorted, interpolating between neighbours and wrapping from the last row
//! to the first across 2π. Pixels beyond the last bin (or before bin 0) are 0.

use std::f64::consts::TAU;

use super::radar::RadarScan;
use crate::{Error, Result};

/// Cartesian image parameters.
#[derive(Debug, Clone, Copy)]
pub struct CartesianParams {
    /// Pixel size, m (default 0.2384, pyboreas' visualisation).
    pub resolution_m: f64,
    /// Image width and height, px (default 640).
    pub width_px: usize,
}

impl Default for CartesianParams {
    fn default() -> Self {
        CartesianParams {
            resolution_m: 0.2384,
            width_px: 640,
        }
    }
}

impl CartesianParams {
    /// Metric x of the top row centre (= −y of the left column centre), m.
    pub fn cart_min_range_m(&self) -> f64 {
        let w = self.width_px;
        if w.is_multiple_of(2) {
            (w as f64 / 2.0 - 0.5) * self.resolution_m
        } else {
            (w / 2) as f64 * self.resolution_m
        }
    }
}

/// Radar-frame `(x, y)` (m) to fractional pixel `(column, row)`; integer
/// values are pixel centres. The viewer draws boxes with this.
pub fn metric_to_pixel(x_m: f64, y_m: f64, params: &CartesianParams) -> (f64, f64) {
    let c = params.cart_min_range_m();
    (
        (y_m + c) / params.resolution_m,
        (c - x_m) / params.resolution_m,
    )
}

/// Inverse of [`metric_to_pixel`]: fractional `(column, row)` to radar-frame `(x, y)`, m.
pub fn pixel_to_metric(col: f64, row: f64, params: &CartesianParams) -> (f64, f64) {
    let c = params.cart_min_range_m();
    (
        c - row * params.resolution_m,
        -c + col * params.resolution_m,
    )
}

/// Per-pixel range and azimuth of a Cartesian grid, computed once and reused
/// for every scan rendered with the same parameters.
///
/// The pixels are kept in square tiles of [`TILE_PX`], each tile's sorted by
/// azimuth (then range), so a render walks each tile wedge by wedge: the
/// two rows a pixel samples change once per wedge instead of every few
/// pixels, each pixel's neighbour rows follow from the previous pixel's by
/// a forward step, and both the polar bytes read and the image bytes
/// written stay within a few kilobytes per tile. The arithmetic per pixel is that of
/// [`CartesianGrid::render_reference`] (kept for the tests), so the images
/// are bit-identical; only the order of the writes differs.
#[derive(Debug, Clone)]
pub struct CartesianGrid {
    params: CartesianParams,
    /// Pixels tile by tile, each tile's sorted by (azimuth, range):
    /// (range m, azimuth rad in [0, 2π)).
    polar: Vec<(f32, f32)>,
    /// Row-major pixel index of each entry of `polar`.
    pixel: Vec<u32>,
    /// Where each tile's pixels start in `polar`, and the end.
    tile_starts: Vec<u32>,
}

/// Side of the square tiles a render walks, px: a tile's pixels read a
/// few kilobytes of the polar image and write 32 rows of 32 bytes.
const TILE_PX: usize = 32;

/// Azimuth cells of the per-scan row lookup table of the reference render.
const AZ_CELLS: usize = 4096;

/// Range and azimuth (in [0, 2π)) of the centre of pixel (`row`, `col`),
/// as the grid stores them.
fn pixel_polar(row: usize, col: usize, params: &CartesianParams) -> (f32, f32) {
    let (x, y) = pixel_to_metric(col as f64, row as f64, params);
    let mut az = y.atan2(x);
    if az < 0.0 {
        az += TAU;
    }
    (x.hypot(y) as f32, az as f32)
}

/// The scan's rows sorted by azimuth, with their azimuths (rad).
fn rows_by_azimuth(scan: &RadarScan) -> (Vec<usize>, Vec<f64>) {
    let mut order: Vec<usize> = (0..scan.num_azimuths()).collect();
    order.sort_by_key(|&r| scan.encoders[r]);
    let az = order.iter().map(|&r| scan.azimuth_rad(r)).collect();
    (order, az)
}

/// The two rows around an azimuth: `j` is the number of sorted row
/// azimuths at or below it (`order`: rows by azimuth, `az`: their
/// azimuths), wrapping from the last row to the first across 2π.
#[derive(Debug, Clone, Copy)]
struct Wedge<'a> {
    row_lo: &'a [u8],
    row_hi: &'a [u8],
    a_lo: f64,
    span: f64,
}

impl<'a> Wedge<'a> {
    fn new(scan: &'a RadarScan, order: &[usize], az: &[f64], j: usize) -> Self {
        let rows = az.len();
        let bins = scan.num_bins;
        // Neighbours: sorted index j-1 (at or below) and j (above), wrapping.
        let (lo, a_lo) = if j == 0 {
            (rows - 1, az[rows - 1] - TAU)
        } else {
            (j - 1, az[j - 1])
        };
        let (hi, a_hi) = if j == rows {
            (0, az[0] + TAU)
        } else {
            (j, az[j])
        };
        Wedge {
            row_lo: &scan.power[order[lo] * bins..][..bins],
            row_hi: &scan.power[order[hi] * bins..][..bins],
            a_lo,
            span: a_hi - a_lo,
        }
    }

    /// The bilinear sample at azimuth `a` (inside the wedge) and
    /// fractional bin `u` (within `0..=bins-1`).
    #[inline(always)]
    fn sample(&self, a: f64, u: f64) -> u8 {
        let fv = if self.span > 0.0 {
            (a - self.a_lo) / self.span
        } else {
            0.0
        };
        let u0 = u as usize;
        let fu = u - u0 as f64;
        let u1 = (u0 + 1).min(self.row_lo.len() - 1);
        let (lo, hi) = (self.row_lo, self.row_hi);
        let p_lo = f64::from(lo[u0]) * (1.0 - fu) + f64::from(lo[u1]) * fu;
        let p_hi = f64::from(hi[u0]) * (1.0 - fu) + f64::from(hi[u1]) * fu;
        let v = p_lo * (1.0 - fv) + p_hi * fv;
        (v + 0.5) as u8
    }
}

impl CartesianGrid {
    /// Precomputes range and azimuth of every pixel centre, sorted by
    /// azimuth.
    pub fn new(params: &CartesianParams) -> Self {
        let w = params.width_px;
        let tiles_per_row = w.div_ceil(TILE_PX);
        let mut entries: Vec<(u32, f32, f32, u32)> = Vec::with_capacity(w * w);
        for i in 0..w {
            for j in 0..w {
                let (r, a) = pixel_polar(i, j, params);
                let tile = (i / TILE_PX) * tiles_per_row + j / TILE_PX;
                entries.push((tile as u32, r, a, (i * w + j) as u32));
            }
        }
        // Both values are finite and non-negative, so their bit patterns
        // order as the numbers do.
        entries.sort_unstable_by_key(|&(t, r, a, _)| (t, a.to_bits(), r.to_bits()));
        let mut tile_starts = Vec::with_capacity(tiles_per_row * tiles_per_row + 1);
        for (k, e) in entries.iter().enumerate() {
            if k == 0 || entries[k - 1].0 != e.0 {
                tile_starts.push(k as u32);
            }
        }
        tile_starts.push(entries.len() as u32);
        CartesianGrid {
            params: *params,
            polar: entries.iter().map(|&(_, r, a, _)| (r, a)).collect(),
            pixel: entries.iter().map(|&(_, _, _, p)| p).collect(),
            tile_starts,
        }
    }

    /// The parameters of this grid.
    pub fn params(&self) -> &CartesianParams {
        &self.params
    }

    /// Bytes this grid holds (its cache's budget counts them).
    pub fn heap_bytes(&self) -> usize {
        self.polar.len() * (std::mem::size_of::<(f32, f32)>() + std::mem::size_of::<u32>())
            + self.tile_starts.len() * std::mem::size_of::<u32>()
    }

    /// Renders `scan` into a new `width_px²` grey image, row-major.
    pub fn render(&self, scan: &RadarScan) -> Vec<u8> {
        let mut out = Vec::new();
        self.render_into(scan, &mut out);
        out
    }

    /// Renders `scan` into `out` (resized to `width_px²`), walking the
    /// pixels in azimuth order (see the type's docs).
    pub fn render_into(&self, scan: &RadarScan, out: &mut Vec<u8>) {
        out.clear();
        out.resize(self.pixel.len(), 0);
        let rows = scan.num_azimuths();
        let bins = scan.num_bins;
        if rows == 0 || bins == 0 || scan.power.len() < rows * bins {
            return;
        }
        let (order, az) = rows_by_azimuth(scan);
        for t in self.tile_starts.windows(2) {
            let (start, end) = (t[0] as usize, t[1] as usize);
            self.render_tile(scan, &order, &az, start..end, out);
        }
    }

    /// The pixels `range` of one tile. Their azimuths never decrease, so
    /// neither does j, the number of row azimuths at or below the pixel's:
    /// the pixels come in wedges of one j, and each wedge's [`Wedge`] is
    /// worked out once (the reference does it per pixel).
    fn render_tile(
        &self,
        scan: &RadarScan,
        order: &[usize],
        az: &[f64],
        range: std::ops::Range<usize>,
        out: &mut [u8],
    ) {
        let rows = az.len();
        let bins = scan.num_bins;
        let inv_res = 1.0 / scan.resolution_m;
        let offset = scan.range_offset_m;
        let max_u = (bins - 1) as f64;
        let polar = &self.polar[range.clone()];
        let pixel = &self.pixel[range];
        let n = polar.len();
        let Some(&(_, a0)) = polar.first() else {
            return;
        };
        let mut j = az.partition_point(|&x| x <= f64::from(a0));
        let mut k = 0usize;
        while k < n {
            let a_first = f64::from(polar[k].1);
            while j < rows && az[j] <= a_first {
                j += 1;
            }
            let wedge = Wedge::new(scan, order, az, j);
            // This wedge's pixels: up to the first whose azimuth reaches
            // the next row's.
            let end = if j == rows {
                n
            } else {
                let next = az[j];
                k + polar[k..].partition_point(|&(_, a)| f64::from(a) < next)
            };
            for (&(r, a), &px) in polar[k..end].iter().zip(&pixel[k..end]) {
                let u = (f64::from(r) - offset) * inv_res;
                if (0.0..=max_u).contains(&u) {
                    out[px as usize] = wedge.sample(f64::from(a), u);
                }
            }
            k = end;
        }
    }

    /// The reference render: pixel by pixel in row-major order, each
    /// pixel's neighbour rows found through a lookup table of azimuth
    /// cells. [`CartesianGrid::render_into`] must produce the same bytes.
    pub fn render_reference(&self, scan: &RadarScan) -> Vec<u8> {
        let params = &self.params;
        let w = params.width_px;
        let mut out = vec![0u8; w * w];
        let rows = scan.num_azimuths();
        let bins = scan.num_bins;
        if rows == 0 || bins == 0 || scan.power.len() < rows * bins {
            return out;
        }
        let (order, az) = rows_by_azimuth(scan);
        // lut[c] = number of sorted azimuths <= start of cell c.
        let cell = TAU / AZ_CELLS as f64;
        let mut lut = Vec::with_capacity(AZ_CELLS + 1);
        let mut k = 0usize;
        for c in 0..=AZ_CELLS {
            let a = c as f64 * cell;
            while k < rows && az[k] <= a {
                k += 1;
            }
            lut.push(k as u32);
        }
        let inv_res = 1.0 / scan.resolution_m;
        let offset = scan.range_offset_m;
        let max_u = (bins - 1) as f64;
        for (i, px) in out.iter_mut().enumerate() {
            let (r, a) = pixel_polar(i / w, i % w, params);
            let u = (f64::from(r) - offset) * inv_res;
            if !(0.0..=max_u).contains(&u) {
                continue;
            }
            let a = f64::from(a);
            let c = ((a / cell) as usize).min(AZ_CELLS - 1);
            let mut j = lut[c] as usize;
            while j < rows && az[j] <= a {
                j += 1;
            }
            *px = Wedge::new(scan, &order, &az, j).sample(a, u);
        }
        out
    }
}

/// Renders `scan` as a `width_px × width_px` grey image, row-major (see the
/// module docs for the geometry). For many scans with the same parameters,
/// build one [`CartesianGrid`] and call [`CartesianGrid::render`].
pub fn render_cartesian(scan: &RadarScan, params: &CartesianParams) -> Vec<u8> {
    CartesianGrid::new(params).render(scan)
}

/// Encodes a row-major 8-bit grey image as PNG (fast compression).
/// `data.len()` must be `width * height`.
pub fn encode_grey_png(width: usize, height: usize, data: &[u8]) -> Result<Vec<u8>> {
    if data.len() != width * height {
        return Err(Error::invalid(
            "data",
            format!(
                "{} bytes for a {width} x {height} grey image (expected {})",
                data.len(),
                width * height
            ),
        ));
    }
    super::radar::encode_grey8(width, height, data)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::boreas::radar::{RAS6_BINS, RES_AFTER_M};

    pub(super) fn blank_scan() -> RadarScan {
        let rows = 400;
        RadarScan {
            timestamps_us: (0..rows as i64).map(|i| 625 * i).collect(),
            encoders: (0..rows as u16).map(|i| 7 + 14 * i).collect(),
            chirp_bytes: vec![0; rows],
            num_bins: RAS6_BINS,
            power: vec![0; rows * RAS6_BINS],
            resolution_m: RES_AFTER_M,
            range_offset_m: -0.31,
        }
    }

    #[test]
    fn geometry_matches_pyboreas() {
        let p = CartesianParams::default();
        assert!((p.cart_min_range_m() - 319.5 * 0.2384).abs() < 1e-12);
        let (c, r) = metric_to_pixel(0.0, 0.0, &p);
        assert!((c - 319.5).abs() < 1e-9 && (r - 319.5).abs() < 1e-9);
        // Forward is up, right is right.
        let (c, r) = metric_to_pixel(10.0, 5.0, &p);
        assert!(r < 319.5 && c > 319.5);
        let (x, y) = pixel_to_metric(c, r, &p);
        assert!((x - 10.0).abs() < 1e-9 && (y - 5.0).abs() < 1e-9);
        let odd = CartesianParams {
            resolution_m: 1.0,
            width_px: 5,
        };
        assert_eq!(metric_to_pixel(0.0, 0.0, &odd), (2.0, 2.0));
    }

    /// Brightness-weighted centroid (column, row) of an image.
    fn centroid(img: &[u8], w: usize) -> (f64, f64, f64) {
        let (mut sw, mut sc, mut sr) = (0.0, 0.0, 0.0);
        for (i, &v) in img.iter().enumerate() {
            let v = f64::from(v);
            sw += v;
            sc += v * (i % w) as f64;
            sr += v * (i / w) as f64;
        }
        (sc / sw, sr / sw, sw)
    }

    #[test]
    fn bright_bin_lights_predicted_pixel() {
        // 0.03 m pixels (finer than the 0.04381 m bins), +-24 m.
        let params = CartesianParams {
            resolution_m: 0.03,
            width_px: 1601,
        };
        let grid = CartesianGrid::new(&params);
        for (row, bin) in [
            (37usize, 300usize),
            (250, 480),
            (399, 450),
            (0, 200),
            (120, 16),
        ] {
            let mut scan = blank_scan();
            scan.power[row * RAS6_BINS + bin] = 255;
            let img = grid.render(&scan);
            let r = scan.range_m(bin);
            let a = scan.azimuth_rad(row);
            let (pc, pr) = metric_to_pixel(r * a.cos(), r * a.sin(), &params);
            let lit = img[pr.round() as usize * params.width_px + pc.round() as usize];
            assert!(lit > 60, "row {row} bin {bin}: predicted pixel has {lit}");
            let (cc, cr, total) = centroid(&img, params.width_px);
            assert!(total > 0.0);
            assert!(
                (cc - pc).abs() <= 1.0 && (cr - pr).abs() <= 1.0,
                "row {row} bin {bin}: centroid ({cc},{cr}), predicted ({pc},{pr})"
            );
        }
    }

    #[test]
    fn bright_patch_default_params() {
        // A 3-row x 15-bin patch around row 100 (azimuth 90.45 deg, i.e. to the right), 20 m.
        let params = CartesianParams::default();
        let mut scan = blank_scan();
        let bin = ((20.0 + 0.31) / RES_AFTER_M) as usize;
        for row in 99..=101 {
            for b in bin - 7..=bin + 7 {
                scan.power[row * RAS6_BINS + b] = 200;
            }
        }
        let img = render_cartesian(&scan, &params);
        let r = scan.range_m(bin);
        let a = scan.azimuth_rad(100);
        let (pc, pr) = metric_to_pixel(r * a.cos(), r * a.sin(), &params);
        assert!(pc > 319.5 + 80.0, "target is to the right of the radar");
        let (cc, cr, _) = centroid(&img, params.width_px);
        assert!(
            (cc - pc).abs() <= 1.0 && (cr - pr).abs() <= 1.0,
            "({cc},{cr}) vs ({pc},{pr})"
        );
        assert!(img[pr.round() as usize * 640 + pc.round() as usize] > 150);
    }

    #[test]
    fn wraps_between_last_and_first_row() {
        // Light rows 399 and 0 only: a pixel straight ahead (azimuth 0, between them) is lit.
        let params = CartesianParams::default();
        let mut scan = blank_scan();
        let bin = 500;
        for row in [0usize, 399] {
            for b in bin - 8..=bin + 8 {
                scan.power[row * RAS6_BINS + b] = 200;
            }
        }
        let r = scan.range_m(bin);
        let img = render_cartesian(&scan, &params);
        let (pc, pr) = metric_to_pixel(r, 0.0, &params);
        // The pixel column left of centre sits at a tiny negative angle; use the nearest pixel.
        let v = img[pr.round() as usize * 640 + pc.round() as usize];
        assert!(v > 150, "{v}");
    }

    /// A scan with random power, jittered encoders (some rows out of
    /// order, some repeated) and the given geometry.
    fn random_scan(seed: u64, rows: usize, bins: usize, resolution_m: f64) -> RadarScan {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let step = 5600 / rows as u16;
        let mut encoders: Vec<u16> = (0..rows as u16)
            .map(|i| (i * step + rng.random_range(0..step.max(1))).min(5599))
            .collect();
        if rows > 3 {
            encoders.swap(1, 2);
            encoders[rows - 1] = encoders[rows - 2];
        }
        RadarScan {
            timestamps_us: (0..rows as i64).map(|i| 625 * i).collect(),
            encoders,
            chirp_bytes: vec![0; rows],
            num_bins: bins,
            power: (0..rows * bins).map(|_| rng.random()).collect(),
            resolution_m,
            range_offset_m: rng.random_range(-0.5..0.5),
        }
    }

    #[test]
    fn the_azimuth_ordered_render_equals_the_reference() {
        // The default geometry on a full RAS6 scan, then odd and even
        // widths, pixels finer and coarser than the bins, images larger
        // than the scan's range.
        let cases = [
            (CartesianParams::default(), 400, RAS6_BINS, RES_AFTER_M),
            (
                CartesianParams {
                    resolution_m: 0.05,
                    width_px: 257,
                },
                400,
                600,
                RES_AFTER_M,
            ),
            (
                CartesianParams {
                    resolution_m: 1.3,
                    width_px: 96,
                },
                37,
                50,
                0.9,
            ),
            (
                CartesianParams {
                    resolution_m: 0.011,
                    width_px: 300,
                },
                3,
                2000,
                0.01,
            ),
        ];
        for (seed, (params, rows, bins, res)) in cases.into_iter().enumerate() {
            let grid = CartesianGrid::new(&params);
            let scan = random_scan(seed as u64, rows, bins, res);
            let fast = grid.render(&scan);
            let reference = grid.render_reference(&scan);
            let differing = fast.iter().zip(&reference).filter(|(a, b)| a != b).count();
            assert_eq!(differing, 0, "case {seed}: {differing} pixels differ");
            assert!(fast.iter().any(|&v| v > 0), "case {seed}: a blank image");
        }
        // A scan with no rows is black in both.
        let grid = CartesianGrid::new(&CartesianParams {
            resolution_m: 1.0,
            width_px: 16,
        });
        let mut empty = random_scan(9, 4, 10, 0.5);
        empty.timestamps_us.clear();
        empty.encoders.clear();
        empty.chirp_bytes.clear();
        empty.power.clear();
        assert_eq!(grid.render(&empty), grid.render_reference(&empty));
        assert!(grid.render(&empty).iter().all(|&v| v == 0));
    }

    proptest::proptest! {
        #[test]
        fn the_azimuth_ordered_render_equals_the_reference_for_any_scan(
            seed in 0u64..1_000_000,
            rows in 1usize..64,
            bins in 1usize..200,
            res_cm in 1u32..200,
            width_px in 16usize..80,
            cell_cm in 5u32..300,
        ) {
            let params = CartesianParams { resolution_m: f64::from(cell_cm) / 100.0, width_px };
            let grid = CartesianGrid::new(&params);
            let scan = random_scan(seed, rows, bins, f64::from(res_cm) / 100.0);
            proptest::prop_assert_eq!(grid.render(&scan), grid.render_reference(&scan));
        }
    }

    #[test]
    fn grey_png_checks_length() {
        assert!(encode_grey_png(4, 4, &[0; 15]).is_err());
        assert!(encode_grey_png(4, 4, &[0; 16]).is_ok());
    }
}
