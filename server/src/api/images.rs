//! Rendered radar images under load: a cache bounded in bytes, strong
//! ETags, and rendering off the async runtime with bounded concurrency.
//!
//! A scan's file is immutable once ingested (every read checks its size and
//! hash), so a rendered image is a pure function of the scan's file, the
//! image parameters and the ego velocity it was undistorted with. That
//! velocity is part of the key: `undistort=estimated` uses the stored
//! Doppler estimate, which a rerun of the ego-doppler job can replace, and a
//! replaced estimate is a different key (and a different ETag), never a
//! stale image.

use std::collections::{BTreeMap, HashMap};
use std::sync::Mutex;

use axum::body::Bytes;
use axum::http::{HeaderMap, HeaderValue, StatusCode, header};
use axum::response::{IntoResponse, Response};
use tokio::sync::Semaphore;

/// Default byte budget of the cache (`RADLAB_IMAGE_CACHE_MB` overrides).
pub const DEFAULT_CACHE_BYTES: usize = 256 * 1024 * 1024;

/// What a rendered image depends on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct ImageKey {
    pub scan_id: i64,
    pub kind: ImageKind,
    /// Bits of the radar-frame ego velocity (vx, vy) the scan was
    /// undistorted with; `None`: as recorded.
    pub ego_bits: Option<(u64, u64)>,
}

/// Which image of the scan.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum ImageKind {
    Polar,
    /// Pixel size (f64 bits) and width of the Cartesian image.
    Cartesian {
        resolution_bits: u64,
        width_px: usize,
    },
}

impl ImageKey {
    pub fn new(scan_id: i64, kind: ImageKind, ego: Option<(f64, f64)>) -> Self {
        ImageKey {
            scan_id,
            kind,
            ego_bits: ego.map(|(vx, vy)| (vx.to_bits(), vy.to_bits())),
        }
    }

    /// A strong ETag: the scan file's BLAKE3 (its content) and a digest of
    /// the rest of the key.
    pub fn etag(&self, file_blake3: &str) -> String {
        let params = radlab_store::files::hash_hex(format!("{self:?}").as_bytes());
        let content = file_blake3.get(..32).unwrap_or(file_blake3);
        format!("\"{content}-{}\"", &params[..16])
    }
}

/// What a file looked like when its image was rendered: a cached image is
/// served only while its source file still has this size and modification
/// time (one `stat`), so a file changed or deleted after it was viewed
/// still answers 409 / 410 (through the full, hash-checked read).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FileStamp {
    pub len: u64,
    pub modified: Option<std::time::SystemTime>,
}

impl FileStamp {
    pub fn of(m: &std::fs::Metadata) -> Self {
        FileStamp {
            len: m.len(),
            modified: m.modified().ok(),
        }
    }
}

struct Entry {
    png: Bytes,
    stamp: Option<FileStamp>,
    tick: u64,
}

#[derive(Default)]
struct Lru {
    entries: HashMap<ImageKey, Entry>,
    by_tick: BTreeMap<u64, ImageKey>,
    bytes: usize,
    tick: u64,
}

/// The cache and the render gate of one server.
pub struct ImageCache {
    budget_bytes: usize,
    lru: Mutex<Lru>,
    /// At most this many cold requests hold a scan's file at once (four
    /// per core): the others wait here, before reading it, so a burst of
    /// cold requests cannot take all memory.
    pub fetches: Semaphore,
    /// At most this many renders at once (the number of cores), each on a
    /// blocking thread. A request reads its file and rows under `fetches`
    /// and waits here only for the CPU work, so the cores render while
    /// other requests wait on the disk and the database.
    pub renders: Semaphore,
}

impl std::fmt::Debug for ImageCache {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ImageCache")
            .field("budget_bytes", &self.budget_bytes)
            .finish_non_exhaustive()
    }
}

impl Default for ImageCache {
    fn default() -> Self {
        let budget = std::env::var("RADLAB_IMAGE_CACHE_MB")
            .ok()
            .and_then(|v| v.trim().parse::<usize>().ok())
            .map(|mb| mb * 1024 * 1024)
            .unwrap_or(DEFAULT_CACHE_BYTES);
        let renders = std::thread::available_parallelism()
            .map(|n| n.get())
            .unwrap_or(2);
        ImageCache::new(budget, renders)
    }
}

impl ImageCache {
    pub fn new(budget_bytes: usize, max_renders: usize) -> Self {
        ImageCache {
            budget_bytes,
            lru: Mutex::new(Lru::default()),
            fetches: Semaphore::new(4 * max_renders.max(1)),
            renders: Semaphore::new(max_renders.max(1)),
        }
    }

    /// The cached image of `key` if its source file still has `stamp`,
    /// marked as just used.
    pub fn get(&self, key: &ImageKey, stamp: Option<FileStamp>) -> Option<Bytes> {
        let mut lru = self.lru.lock().unwrap_or_else(|p| p.into_inner());
        lru.tick += 1;
        let tick = lru.tick;
        let e = lru.entries.get_mut(key)?;
        if e.stamp != stamp {
            return None;
        }
        let old = std::mem::replace(&mut e.tick, tick);
        let png = e.png.clone();
        lru.by_tick.remove(&old);
        lru.by_tick.insert(tick, *key);
        Some(png)
    }

    /// Keep `png` for `key`, evicting the least recently used images past
    /// the byte budget (an image larger than the budget is not kept).
    pub fn insert(&self, key: ImageKey, png: Bytes, stamp: Option<FileStamp>) {
        if png.len() > self.budget_bytes {
            return;
        }
        let mut lru = self.lru.lock().unwrap_or_else(|p| p.into_inner());
        lru.tick += 1;
        let tick = lru.tick;
        let size = png.len();
        if let Some(old) = lru.entries.insert(key, Entry { png, stamp, tick }) {
            lru.by_tick.remove(&old.tick);
            lru.bytes -= old.png.len();
        }
        lru.by_tick.insert(tick, key);
        lru.bytes += size;
        while lru.bytes > self.budget_bytes {
            let Some((_, victim)) = lru.by_tick.pop_first() else {
                break;
            };
            if let Some(e) = lru.entries.remove(&victim) {
                lru.bytes -= e.png.len();
            }
        }
    }

    /// Bytes held now.
    pub fn bytes(&self) -> usize {
        self.lru.lock().unwrap_or_else(|p| p.into_inner()).bytes
    }
}

/// Whether the request's `If-None-Match` names `etag` (or `*`).
pub fn not_modified(headers: &HeaderMap, etag: &str) -> bool {
    headers
        .get_all(header::IF_NONE_MATCH)
        .iter()
        .filter_map(|v| v.to_str().ok())
        .flat_map(|v| v.split(','))
        .map(str::trim)
        .any(|t| t == "*" || t == etag || t.strip_prefix("W/") == Some(etag))
}

/// `Cache-Control` of a rendered image: an image as recorded or undistorted
/// with the GNSS-INS velocity never changes; one undistorted with the
/// Doppler estimate is revalidated (its ETag changes when the estimate is
/// replaced).
pub fn cache_control(revalidate: bool) -> HeaderValue {
    if revalidate {
        HeaderValue::from_static("private, no-cache")
    } else {
        HeaderValue::from_static("private, max-age=86400, immutable")
    }
}

/// The headers every answer of an image route carries.
fn set_validators(r: &mut Response, etag: &str, revalidate: bool) {
    if let Ok(v) = HeaderValue::from_str(etag) {
        r.headers_mut().insert(header::ETAG, v);
    }
    r.headers_mut()
        .insert(header::CACHE_CONTROL, cache_control(revalidate));
}

/// 304 Not Modified for `etag`.
pub fn not_modified_response(etag: &str, revalidate: bool) -> Response {
    let mut r = StatusCode::NOT_MODIFIED.into_response();
    set_validators(&mut r, etag, revalidate);
    r
}

/// 200 with the PNG `png`.
pub fn png_response(png: Bytes, etag: &str, revalidate: bool) -> Response {
    let mut r = png.into_response();
    r.headers_mut()
        .insert(header::CONTENT_TYPE, HeaderValue::from_static("image/png"));
    set_validators(&mut r, etag, revalidate);
    r
}

#[cfg(test)]
mod tests {
    use super::*;

    fn key(id: i64) -> ImageKey {
        ImageKey::new(id, ImageKind::Polar, None)
    }

    #[test]
    fn the_cache_stays_within_its_budget_and_evicts_the_least_recent() {
        let c = ImageCache::new(300, 1);
        c.insert(key(1), Bytes::from(vec![0u8; 100]), None);
        c.insert(key(2), Bytes::from(vec![0u8; 100]), None);
        c.insert(key(3), Bytes::from(vec![0u8; 100]), None);
        assert!(c.get(&key(1), None).is_some()); // 1 is now the most recent
        c.insert(key(4), Bytes::from(vec![0u8; 100]), None);
        assert_eq!(c.bytes(), 300);
        assert!(
            c.get(&key(2), None).is_none(),
            "2 was the least recently used"
        );
        assert!(c.get(&key(1), None).is_some() && c.get(&key(3), None).is_some());
        c.insert(key(5), Bytes::from(vec![0u8; 301]), None);
        assert!(c.get(&key(5), None).is_none(), "larger than the budget");
        assert!(c.bytes() <= 300);
        // A source file that changed since the render: not served.
        let st = FileStamp {
            len: 1,
            modified: None,
        };
        c.insert(key(6), Bytes::from(vec![0u8; 10]), Some(st));
        assert!(c.get(&key(6), Some(st)).is_some());
        assert!(c.get(&key(6), Some(FileStamp { len: 2, ..st })).is_none());
        assert!(c.get(&key(6), None).is_none());
    }

    #[test]
    fn the_ego_velocity_is_part_of_the_key_and_the_etag() {
        let a = ImageKey::new(7, ImageKind::Polar, Some((1.0, 0.5)));
        let b = ImageKey::new(7, ImageKind::Polar, Some((1.0, 0.25)));
        assert_ne!(a, b);
        assert_ne!(a.etag("ab"), b.etag("ab"));
        assert_eq!(a.etag("ab"), a.etag("ab"));
        assert_ne!(a.etag("ab"), a.etag("cd"));
        let mut h = HeaderMap::new();
        h.insert(
            header::IF_NONE_MATCH,
            HeaderValue::from_str(&format!("\"x\", {}", a.etag("ab"))).unwrap(),
        );
        assert!(not_modified(&h, &a.etag("ab")));
        assert!(!not_modified(&h, &b.etag("ab")));
    }
}
