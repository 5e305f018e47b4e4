//! The one way stages load a sequence's poses and radar scan list, and the
//! one way they stream radar scans: the files of a chunk of scans are read
//! (size and hash checked) on the async side by [`read_chunk`], then
//! decoded and processed on a few blocking threads by [`process_chunk`].
//!
//! Bottom layer with [`crate::context`] and [`crate::params`]: stages
//! import it; it imports no stage.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use radlab_core::boreas::{PoseTrack, RadarDecodeOptions, RadarScan, decode_radar_png};
use radlab_store::sequences::{self, RadarScanRow};
use radlab_store::{DbPool, Store};

use crate::pipeline::{self, FramePoses};
use crate::{Error, Result};

/// The pose track of `sensor` (`lidar`, `radar`) of sequence `seq`.
pub async fn pose_track(pool: &DbPool, seq: i64, sensor: &str) -> Result<PoseTrack> {
    let samples = sequences::load_poses(pool, seq, sensor).await?;
    if samples.is_empty() {
        return Err(Error::input(
            format!("sequence {seq}"),
            format!("has no {sensor} poses"),
        ));
    }
    Ok(PoseTrack::new(
        samples,
        &format!("sequence {seq} {sensor} poses"),
    )?)
}

/// The lidar pose track and the lidar pose at every lidar frame.
pub async fn lidar_poses(pool: &DbPool, seq: i64) -> Result<(PoseTrack, FramePoses)> {
    let track = pose_track(pool, seq, "lidar").await?;
    let mut conn = pool.acquire().await.map_err(radlab_store::Error::from)?;
    let times = sequences::lidar_frame_timestamps(&mut conn, seq).await?;
    let poses = pipeline::frame_poses(&track, times)?;
    Ok((track, poses))
}

/// A sequence's radar scans (rows, in time order) and the calibration
/// scalars every radar stage needs.
#[derive(Debug, Clone)]
pub struct SeqRadar {
    pub scans: Vec<RadarScanRow>,
    /// Doppler coefficient β, s.
    pub beta_s: f64,
    /// Range offset of bin 0, m (Boreas' `radar_offset`).
    pub offset_m: f64,
}

/// The radar scans of `seq`; an error when it has none.
pub async fn seq_radar(store: &Store, seq: i64) -> Result<SeqRadar> {
    let row = sequences::get_sequence(&store.pool, seq).await?;
    let calib = row.calibration()?;
    let (scans, _) = sequences::list_radar_scans(&store.pool, seq, 0, i64::MAX).await?;
    if scans.is_empty() {
        return Err(Error::input(
            format!("sequence {seq}"),
            "has no radar scans",
        ));
    }
    Ok(SeqRadar {
        scans,
        beta_s: calib.radar_doppler_beta_s,
        offset_m: calib.radar_offset_m,
    })
}

/// The radar pose track of `seq`, shared.
pub async fn radar_poses(pool: &DbPool, seq: i64) -> Result<Arc<PoseTrack>> {
    Ok(Arc::new(pose_track(pool, seq, "radar").await?))
}

/// One scan of a chunk: its row, its file's path and bytes, and the
/// stage's per-scan input.
#[derive(Debug)]
pub struct Item<X> {
    pub row: RadarScanRow,
    pub rel_path: String,
    pub bytes: Vec<u8>,
    pub extra: X,
}

/// Read the files of `rows` (each checked against its ingest hash).
pub async fn read_chunk<X>(store: &Store, rows: Vec<(RadarScanRow, X)>) -> Result<Vec<Item<X>>> {
    let mut out = Vec::with_capacity(rows.len());
    for (row, extra) in rows {
        let file = sequences::get_file(&store.pool, row.file_id).await?;
        let bytes = store.read_file(&file).await?;
        out.push(Item {
            row,
            rel_path: file.rel_path,
            bytes,
            extra,
        });
    }
    Ok(out)
}

/// Run `f` on every item, item k on thread k mod `states.len()`, each
/// thread with its own state; results in item order.
pub fn parallel_map<S, I, T, F>(items: Vec<I>, states: &mut [S], f: &F) -> Result<Vec<T>>
where
    S: Send,
    I: Send,
    T: Send,
    F: Fn(&mut S, I) -> Result<T> + Sync,
{
    let n = items.len();
    let threads = states.len().max(1);
    let mut buckets: Vec<Vec<(usize, I)>> = (0..threads).map(|_| Vec::new()).collect();
    for (k, it) in items.into_iter().enumerate() {
        buckets[k % threads].push((k, it));
    }
    let results: Vec<Result<Vec<(usize, T)>>> = std::thread::scope(|sc| {
        let handles: Vec<_> = states
            .iter_mut()
            .zip(buckets)
            .map(|(st, bucket)| {
                sc.spawn(move || -> Result<Vec<(usize, T)>> {
                    let mut out = Vec::with_capacity(bucket.len());
                    for (k, it) in bucket {
                        out.push((k, f(st, it)?));
                    }
                    Ok(out)
                })
            })
            .collect();
        handles
            .into_iter()
            .map(|h| h.join().unwrap_or_else(|p| std::panic::resume_unwind(p)))
            .collect()
    });
    let mut slots: Vec<Option<T>> = (0..n).map(|_| None).collect();
    for r in results {
        for (k, t) in r? {
            slots[k] = Some(t);
        }
    }
    Ok(slots
        .into_iter()
        .map(|t| t.expect("every item processed"))
        .collect())
}

/// Decode every item and run `f` on it ([`parallel_map`]: item k on
/// thread k mod `states.len()`); results in item order.
pub fn process_chunk<S, X, T, F>(
    items: Vec<Item<X>>,
    offset_m: f64,
    states: &mut [S],
    f: &F,
) -> Result<Vec<T>>
where
    S: Send,
    X: Send,
    T: Send,
    F: Fn(&mut S, &RadarScanRow, RadarScan, X) -> Result<T> + Sync,
{
    parallel_map(items, states, &|st: &mut S, it: Item<X>| {
        let opts = RadarDecodeOptions {
            resolution_m: Some(it.row.resolution_m),
            range_offset_m: offset_m,
        };
        let scan = decode_radar_png(&it.bytes, &it.rel_path, &opts)?;
        drop(it.bytes);
        f(st, &it.row, scan, it.extra)
    })
}

// --- files of a sequence directory -------------------------------------------

/// The text of `path`; the error names the file.
pub fn read_text(path: &Path) -> Result<String> {
    std::fs::read_to_string(path)
        .map_err(|e| Error::input(path.display().to_string(), format!("cannot read: {e}")))
}

/// Sorted `(timestamp_us, path)` of the files in `dir` with extension `ext`;
/// every stem must be an integer microsecond timestamp.
pub fn list_timestamped(dir: &Path, ext: &str) -> Result<Vec<(i64, PathBuf)>> {
    let mut out = Vec::new();
    let entries = std::fs::read_dir(dir)
        .map_err(|e| Error::input(dir.display().to_string(), format!("cannot list: {e}")))?;
    for entry in entries {
        let entry = entry
            .map_err(|e| Error::input(dir.display().to_string(), format!("cannot list: {e}")))?;
        let path = entry.path();
        if path.extension().and_then(|e| e.to_str()) != Some(ext) || !path.is_file() {
            continue;
        }
        let stem = path
            .file_stem()
            .and_then(|s| s.to_str())
            .unwrap_or_default();
        let t_us: i64 = stem.parse().map_err(|_| {
            Error::input(
                path.display().to_string(),
                "file name is not a microsecond timestamp (expected <us>.".to_string() + ext + ")",
            )
        })?;
        out.push((t_us, path));
    }
    out.sort();
    Ok(out)
}
