//! The RADIATE layout (docs/design/boreas-format.md §9, read from marcelsheeny/radiate_sdk):
//!
//! - `<sequence>/Navtech_Cartesian/NNNNNN.png`, frames numbered from 1 in the
//!   version's scan order;
//! - `<sequence>/annotations/annotations.json`: a list of objects
//!   `{"id", "class_name", "bboxes"}`, one per track (an untracked box is an
//!   object of its own), where `bboxes[i]` belongs to frame `i + 1` and is
//!   `{}` where the object is absent, else
//!   `{"position": [x, y, width, height], "rotation": degrees}`: `(x, y)` the
//!   top-left corner of the unrotated box in edge-based pixels, the box
//!   rotated about its centre counter-clockwise as seen on the image. The
//!   long axis is `height` (as in RADIATE's own labels), so a radar box of
//!   yaw ψ has `width = w / res`, `height = l / res`, `rotation = -ψ`;
//! - `<sequence>/radlab_frames.json`: frame number -> radar `timestamp_us`;
//! - the side files of [`super::images`].
//!
//! Each object also carries `radlab_class` and `track_id` (the SDK ignores
//! extra keys). Classes map Car -> car, Pedestrian -> pedestrian,
//! Cyclist -> bicycle, Misc -> truck (RADIATE has no class for buses,
//! streetcars and trains together; `radlab_class` keeps the original).
//!
//! Memory: the boxes of the whole version as compact pixel boxes (RADIATE
//! lists every frame of an object in one array, so the file can only be
//! written once every frame is seen); images one chunk at a time.

use std::collections::HashMap;
use std::io::Write as _;
use std::path::Path;

use radlab_store::Store;
use serde_json::json;

use super::images::{PixelBox, write_scans};
use super::{ExportOptions, ExportSummary, Progress, VersionCtx, folder_name, write_file};
use crate::{Error, Result};

/// Image folder of a RADIATE sequence.
pub const IMAGE_DIR: &str = "Navtech_Cartesian";

/// The RADIATE class of a radlab class.
pub fn class_name(radlab_class: &str) -> &'static str {
    match radlab_class {
        "Car" => "car",
        "Pedestrian" => "pedestrian",
        "Cyclist" => "bicycle",
        _ => "truck",
    }
}

struct Object {
    id: usize,
    class: String,
    track_id: Option<String>,
    /// (frame index from 0, box), in frame order.
    boxes: Vec<(u32, PixelBox)>,
}

pub async fn write(
    store: &Store,
    ctx: &VersionCtx,
    opts: &ExportOptions,
    out: &Path,
    progress: Progress<'_>,
) -> Result<ExportSummary> {
    let params = opts.cartesian();
    let mut objects: Vec<Object> = Vec::new();
    let mut by_track: HashMap<String, usize> = HashMap::new();
    let mut frames: Vec<i64> = Vec::new();
    let mut summary = write_scans(store, ctx, opts, out, IMAGE_DIR, progress, |scan, _| {
        frames.push(scan.scan.timestamp_us);
        for b in &scan.scan.boxes {
            let pb = PixelBox::of(b, &params);
            let slot = match &b.track_id {
                Some(t) => *by_track.entry(t.clone()).or_insert_with(|| {
                    objects.push(Object {
                        id: objects.len(),
                        class: b.class.clone(),
                        track_id: Some(t.clone()),
                        boxes: Vec::new(),
                    });
                    objects.len() - 1
                }),
                None => {
                    objects.push(Object {
                        id: objects.len(),
                        class: b.class.clone(),
                        track_id: None,
                        boxes: Vec::new(),
                    });
                    objects.len() - 1
                }
            };
            let o = &mut objects[slot];
            if o.boxes.last().is_some_and(|(f, _)| *f == scan.index as u32) {
                return Err(Error::input(
                    format!("scan {} of label version {}", scan.scan.timestamp_us, ctx.version.id),
                    format!(
                        "track {} has two boxes in one scan: RADIATE holds one box per object and frame",
                        b.track_id.as_deref().unwrap_or("?")
                    ),
                ));
            }
            o.boxes.push((scan.index as u32, pb));
        }
        Ok(())
    })
    .await?;
    let seq_dir = out.join(folder_name(&ctx.sequence.name));
    let n_frames = frames.len();
    // annotations.json, streamed object by object.
    let path = seq_dir.join("annotations").join("annotations.json");
    std::fs::create_dir_all(seq_dir.join("annotations"))
        .map_err(|e| Error::input(path.display().to_string(), format!("cannot create: {e}")))?;
    let io =
        |e: std::io::Error| Error::input(path.display().to_string(), format!("cannot write: {e}"));
    let file = std::fs::File::create(&path).map_err(io)?;
    let mut w = std::io::BufWriter::with_capacity(1 << 20, file);
    w.write_all(b"[").map_err(io)?;
    for (k, o) in objects.iter().enumerate() {
        if k > 0 {
            w.write_all(b",\n").map_err(io)?;
        }
        let head = json!({
            "id": o.id,
            "class_name": class_name(&o.class),
            "radlab_class": o.class,
            "track_id": o.track_id,
        });
        let head = serde_json::to_string(&head).map_err(|e| Error::Internal(e.to_string()))?;
        // `{...}` -> `{..., "bboxes": [`
        w.write_all(&head.as_bytes()[..head.len() - 1])
            .map_err(io)?;
        w.write_all(b",\"bboxes\":[").map_err(io)?;
        let mut next = o.boxes.iter().peekable();
        for f in 0..n_frames {
            if f > 0 {
                w.write_all(b",").map_err(io)?;
            }
            match next.peek() {
                Some((bf, pb)) if *bf as usize == f => {
                    let x = pb.cu - pb.width_px / 2.0;
                    let y = pb.cv - pb.height_px / 2.0;
                    write!(
                        w,
                        "{{\"position\":[{x},{y},{},{}],\"rotation\":{}}}",
                        pb.width_px, pb.height_px, pb.rotation_deg
                    )
                    .map_err(io)?;
                    next.next();
                }
                _ => w.write_all(b"{}").map_err(io)?,
            }
        }
        w.write_all(b"]}").map_err(io)?;
    }
    w.write_all(b"]\n").map_err(io)?;
    w.flush().map_err(io)?;
    let frame_map: serde_json::Map<String, serde_json::Value> = frames
        .iter()
        .enumerate()
        .map(|(i, t)| ((i + 1).to_string(), json!(t)))
        .collect();
    write_file(
        &seq_dir.join("radlab_frames.json"),
        &serde_json::to_vec(&frame_map).map_err(|e| Error::Internal(e.to_string()))?,
    )?;
    summary.files += 2;
    Ok(summary)
}
