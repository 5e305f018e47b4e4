//! The text formats: `radlab-json`, `ndjson` and `boreas`.
//!
//! - `radlab-json`: the canonical document, byte-equal to the HTTP export
//!   ([`radlab_store::labels::ExportStream`]).
//! - `ndjson`: one radlab-json scan object per line (the document's
//!   `scans[i]`), for streaming data loaders.
//! - `boreas`: one file per frame, `<sequence>/labels_detection/<us>.txt`
//!   for lidar-frame versions, `<sequence>/labels_detection_radar/<us>.txt`
//!   for radar-frame ones, each line
//!   `uuid class l w h x y z rotation_z numPoints [score]` as pyboreas'
//!   `BoundingBoxes.load_from_file` reads it (docs/design/boreas-format.md §8). pyboreas
//!   builds the box rotation as `Cz_passive(rotation_z)`, so the length axis
//!   is `(cos r, -sin r, 0)` in the file's frame: lidar boxes keep their
//!   stored yaw (radlab stores lidar boxes in that convention); radar boxes,
//!   whose yaw runs from +x toward +y in the z-down radar frame (length axis
//!   `(cos yaw, sin yaw, 0)`), are written with `rotation_z = -yaw`. Frames
//!   without boxes get an empty file, so the frame list is complete.

use std::fmt::Write as _;
use std::io::Write as _;
use std::path::Path;

use radlab_core::labels::{LabelBox, LabelFrame};
use radlab_store::Store;
use radlab_store::labels::{ExportStream, ScanPager};

use super::{ExportSummary, Progress, VersionCtx, folder_name, write_file};
use crate::{Error, Result};

/// Scans per page.
const PAGE_SCANS: usize = 256;
/// Height written for a box without one, m (pyboreas needs a number).
pub const DEFAULT_HEIGHT_M: f64 = 1.5;

fn create(out: &Path) -> Result<std::io::BufWriter<std::fs::File>> {
    let f = std::fs::File::create(out)
        .map_err(|e| Error::input(out.display().to_string(), format!("cannot create: {e}")))?;
    Ok(std::io::BufWriter::with_capacity(1 << 20, f))
}

fn write_err(out: &Path) -> impl Fn(std::io::Error) -> Error + '_ {
    move |e| Error::input(out.display().to_string(), format!("cannot write: {e}"))
}

pub async fn write_radlab_json(
    store: &Store,
    ctx: &VersionCtx,
    out: &Path,
    progress: Progress<'_>,
) -> Result<ExportSummary> {
    let mut w = create(out)?;
    let mut stream = ExportStream::open(
        &store.pool,
        ctx.version.id,
        Some(&ctx.sequence.name),
        PAGE_SCANS,
    )
    .await?;
    let mut bytes = 0u64;
    while let Some(chunk) = stream.next_chunk().await? {
        w.write_all(&chunk).map_err(write_err(out))?;
        bytes += chunk.len() as u64;
    }
    w.flush().map_err(write_err(out))?;
    let (scans, boxes) = counts(&ctx.version.stats);
    progress(scans, scans);
    Ok(ExportSummary {
        scans,
        boxes,
        files: 1,
        bytes,
        ..Default::default()
    })
}

/// Scan and box counts from a version's stats.
fn counts(stats: &serde_json::Value) -> (usize, usize) {
    let get = |k: &str| stats.get(k).and_then(|v| v.as_u64()).unwrap_or(0) as usize;
    (get("num_scans"), get("num_boxes"))
}

pub async fn write_ndjson(
    store: &Store,
    ctx: &VersionCtx,
    out: &Path,
    progress: Progress<'_>,
) -> Result<ExportSummary> {
    let mut w = create(out)?;
    let mut pager = ScanPager::new(store.pool.clone(), ctx.version.id, PAGE_SCANS);
    let (total, _) = counts(&ctx.version.stats);
    let mut s = ExportSummary {
        files: 1,
        ..Default::default()
    };
    let mut line = Vec::with_capacity(1 << 16);
    loop {
        let page = pager.next_page().await?;
        if page.is_empty() {
            break;
        }
        for scan in &page {
            line.clear();
            serde_json::to_writer(&mut line, scan)
                .map_err(|e| Error::Internal(format!("ndjson: {e}")))?;
            line.push(b'\n');
            w.write_all(&line).map_err(write_err(out))?;
            s.bytes += line.len() as u64;
            s.scans += 1;
            s.boxes += scan.boxes.len();
        }
        progress(s.scans, total.max(s.scans));
    }
    w.flush().map_err(write_err(out))?;
    Ok(s)
}

/// The folder of a Boreas label export for a version frame.
pub fn boreas_folder(frame: LabelFrame) -> &'static str {
    match frame {
        LabelFrame::Lidar => "labels_detection",
        LabelFrame::Radar => "labels_detection_radar",
    }
}

/// One Boreas label line of `b` (no newline). `id` stands in for a box
/// without a track id.
pub fn boreas_line(b: &LabelBox, frame: LabelFrame, id: &str, out: &mut String) {
    let rotation_z = match frame {
        LabelFrame::Lidar => b.yaw,
        LabelFrame::Radar => radlab_core::geometry::frames::wrap_angle(-b.yaw),
    };
    let uuid = b.track_id.as_deref().unwrap_or(id);
    let _ = write!(
        out,
        "{uuid} {} {} {} {} {} {} {} {rotation_z} None",
        b.class,
        b.l,
        b.w,
        b.h.unwrap_or(DEFAULT_HEIGHT_M),
        b.x,
        b.y,
        b.z.unwrap_or(0.0),
    );
    if let Some(score) = b.score {
        let _ = write!(out, " {score}");
    }
}

pub async fn write_boreas(
    store: &Store,
    ctx: &VersionCtx,
    out: &Path,
    progress: Progress<'_>,
) -> Result<ExportSummary> {
    let frame = ctx.version.frame;
    let dir = out
        .join(folder_name(&ctx.sequence.name))
        .join(boreas_folder(frame));
    std::fs::create_dir_all(&dir)
        .map_err(|e| Error::input(dir.display().to_string(), format!("cannot create: {e}")))?;
    let mut pager = ScanPager::new(store.pool.clone(), ctx.version.id, PAGE_SCANS);
    let (total, _) = counts(&ctx.version.stats);
    let mut s = ExportSummary::default();
    let mut text = String::new();
    loop {
        let page = pager.next_page().await?;
        if page.is_empty() {
            break;
        }
        for scan in &page {
            text.clear();
            for (k, b) in scan.boxes.iter().enumerate() {
                let id = b
                    .box_id
                    .clone()
                    .unwrap_or_else(|| format!("{}.{k}", scan.timestamp_us));
                boreas_line(b, frame, &id, &mut text);
                text.push('\n');
            }
            write_file(
                &dir.join(format!("{}.txt", scan.timestamp_us)),
                text.as_bytes(),
            )?;
            s.bytes += text.len() as u64;
            s.files += 1;
            s.scans += 1;
            s.boxes += scan.boxes.len();
        }
        progress(s.scans, total.max(s.scans));
    }
    Ok(s)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn bx(yaw: f64) -> LabelBox {
        serde_json::from_value(serde_json::json!({
            "track_id": "t1", "class": "Car", "x": 1.5, "y": -2.25, "yaw": yaw,
            "l": 4.5, "w": 1.9, "score": 0.5
        }))
        .unwrap()
    }

    #[test]
    fn boreas_lines_as_pyboreas_reads_them() {
        let mut s = String::new();
        boreas_line(&bx(0.25), LabelFrame::Lidar, "x", &mut s);
        assert_eq!(s, "t1 Car 4.5 1.9 1.5 1.5 -2.25 0 0.25 None 0.5");
        s.clear();
        boreas_line(&bx(0.25), LabelFrame::Radar, "x", &mut s);
        assert_eq!(s, "t1 Car 4.5 1.9 1.5 1.5 -2.25 0 -0.25 None 0.5");
    }

    #[test]
    fn radar_rotation_keeps_the_length_axis() {
        // pyboreas' length axis (cos r, -sin r) equals the radar box's
        // (cos yaw, sin yaw) for every yaw, wrapped.
        for k in -20..=20 {
            let yaw = k as f64 * 0.157;
            let yaw = radlab_core::geometry::frames::wrap_angle(yaw);
            let mut s = String::new();
            boreas_line(&bx(yaw), LabelFrame::Radar, "x", &mut s);
            let r: f64 = s.split(' ').nth(8).unwrap().parse().unwrap();
            assert!((r.cos() - yaw.cos()).abs() < 1e-12);
            assert!((-r.sin() - yaw.sin()).abs() < 1e-12);
            assert!(r > -std::f64::consts::PI - 1e-12 && r <= std::f64::consts::PI + 1e-12);
        }
    }
}
