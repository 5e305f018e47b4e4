//! Exports of a label version in the formats training code reads
//! (docs/design/interfaces.md "Datasets and exports"), and datasets: named, immutable
//! snapshots of (sequence, label version) pairs with a split.
//!
//! Every format is streamed: a version is read a page of scans at a time
//! ([`radlab_store::labels::ScanPager`]) and the radar images of the
//! image-carrying formats are read, decoded, undistorted and rendered a
//! chunk of [`scans::CHUNK_SCANS`] scans at a time on two threads
//! ([`scans::ScanStream`]), so memory is flat in the drive's length.
//!
//! - single-file formats: `radlab-json` (the canonical document), `ndjson`
//!   (one radlab-json scan object per line), `mcap` (Foxglove schemas);
//! - folder formats, written under `<out>/<sequence>/`: `boreas` (pyboreas'
//!   label lines), `radiate` (the RADIATE SDK's layout and box convention),
//!   `kitti` (per-frame label text in the radar frame and the Cartesian
//!   image), `coco` (rotated boxes on the Cartesian images).
//!
//! An export is written beside its destination under a `.partial` name and
//! renamed into place when complete: a failed export leaves nothing behind.
//! Folders are served over HTTP as a deterministic tar ([`tar`]).

pub mod coco;
pub mod dataset;
pub mod images;
pub mod kitti;
pub mod mcap;
pub mod radiate;
pub mod scans;
pub mod tar;
pub mod text;

use std::path::{Path, PathBuf};

use radlab_core::labels::LabelFrame;
use radlab_store::labels::{self, EditState, LabelVersion};
use radlab_store::sequences::{self, SequenceRow};
use radlab_store::{DbPool, Store};
use serde::{Deserialize, Serialize};

use crate::{Error, Result};

/// An export format.
#[derive(
    Debug,
    Clone,
    Copy,
    PartialEq,
    Eq,
    Hash,
    PartialOrd,
    Ord,
    Serialize,
    Deserialize,
    utoipa::ToSchema,
)]
#[serde(rename_all = "kebab-case")]
pub enum ExportFormat {
    /// The canonical radlab-json v1 document.
    RadlabJson,
    /// One radlab-json scan object per line.
    Ndjson,
    /// pyboreas' label lines, one file per frame.
    Boreas,
    /// The RADIATE SDK's `annotations.json` and Cartesian PNGs.
    Radiate,
    /// KITTI-style per-frame label text (radar frame) and Cartesian PNGs.
    Kitti,
    /// COCO JSON with rotated boxes on the Cartesian PNGs.
    Coco,
    /// A Foxglove-readable MCAP: radar images, boxes as SceneUpdate cubes,
    /// lidar points, transforms.
    Mcap,
}

impl ExportFormat {
    pub const ALL: [ExportFormat; 7] = [
        ExportFormat::RadlabJson,
        ExportFormat::Ndjson,
        ExportFormat::Boreas,
        ExportFormat::Radiate,
        ExportFormat::Kitti,
        ExportFormat::Coco,
        ExportFormat::Mcap,
    ];

    pub fn as_str(self) -> &'static str {
        match self {
            ExportFormat::RadlabJson => "radlab-json",
            ExportFormat::Ndjson => "ndjson",
            ExportFormat::Boreas => "boreas",
            ExportFormat::Radiate => "radiate",
            ExportFormat::Kitti => "kitti",
            ExportFormat::Coco => "coco",
            ExportFormat::Mcap => "mcap",
        }
    }

    pub fn parse(s: &str) -> Option<ExportFormat> {
        ExportFormat::ALL.into_iter().find(|f| f.as_str() == s)
    }

    /// The names, for error messages.
    pub fn names() -> String {
        ExportFormat::ALL.map(|f| f.as_str()).join(", ")
    }

    /// Written as a folder (served over HTTP as a tar).
    pub fn is_folder(self) -> bool {
        matches!(
            self,
            ExportFormat::Boreas | ExportFormat::Radiate | ExportFormat::Kitti | ExportFormat::Coco
        )
    }

    /// Carries rendered radar images (so `image` and `frames` apply).
    pub fn carries_images(self) -> bool {
        matches!(
            self,
            ExportFormat::Radiate | ExportFormat::Kitti | ExportFormat::Coco | ExportFormat::Mcap
        )
    }

    /// The file name extension of a single-file export (`None`: a folder).
    pub fn extension(self) -> Option<&'static str> {
        match self {
            ExportFormat::RadlabJson => Some("json"),
            ExportFormat::Ndjson => Some("ndjson"),
            ExportFormat::Mcap => Some("mcap"),
            _ => None,
        }
    }

    /// The HTTP content type of the export (folders: a tar).
    pub fn content_type(self) -> &'static str {
        match self {
            ExportFormat::RadlabJson => "application/json",
            ExportFormat::Ndjson => "application/x-ndjson",
            ExportFormat::Mcap => "application/octet-stream",
            _ => "application/x-tar",
        }
    }
}

/// Which radar image an image-carrying export renders (the paper's three
/// preprocessing conditions).
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize, utoipa::ToSchema,
)]
#[serde(rename_all = "lowercase")]
pub enum ImageCondition {
    /// As recorded (motion-distorted).
    #[default]
    Raw,
    /// Undistorted with the stored radar-estimated (Doppler) ego velocity.
    Estimated,
    /// Undistorted with the ground-truth ego velocity of the radar poses.
    Groundtruth,
}

impl ImageCondition {
    pub fn as_str(self) -> &'static str {
        match self {
            ImageCondition::Raw => "raw",
            ImageCondition::Estimated => "estimated",
            ImageCondition::Groundtruth => "groundtruth",
        }
    }
}

/// RADIATE's Cartesian pixel size, m (its `config.yaml` `range_res`).
pub const DEFAULT_RESOLUTION_M: f64 = 0.173611;
/// RADIATE's Cartesian image width and height, px.
pub const DEFAULT_WIDTH_PX: usize = 1152;
/// Most scans a multi-frame sample may stack.
pub const MAX_FRAMES: usize = 16;

/// How to export.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(deny_unknown_fields)]
pub struct ExportOptions {
    pub format: ExportFormat,
    /// The radar image condition (image-carrying formats).
    #[serde(default)]
    pub image: ImageCondition,
    /// Scans per sample: each sample names its `frames - 1` previous scans
    /// and their poses relative to it (1..=16).
    #[serde(default = "one")]
    pub frames: usize,
    /// Cartesian pixel size, m.
    #[serde(default = "default_resolution")]
    pub resolution_m: f64,
    /// Cartesian image width and height, px.
    #[serde(default = "default_width")]
    pub width_px: usize,
}

fn one() -> usize {
    1
}
fn default_resolution() -> f64 {
    DEFAULT_RESOLUTION_M
}
fn default_width() -> usize {
    DEFAULT_WIDTH_PX
}

impl ExportOptions {
    pub fn new(format: ExportFormat) -> Self {
        ExportOptions {
            format,
            image: ImageCondition::Raw,
            frames: 1,
            resolution_m: DEFAULT_RESOLUTION_M,
            width_px: DEFAULT_WIDTH_PX,
        }
    }

    /// Range checks; the error names the option.
    pub fn check(&self) -> Result<()> {
        if !(1..=MAX_FRAMES).contains(&self.frames) {
            return Err(Error::params(
                "frames",
                format!("must be in 1..={MAX_FRAMES}, got {}", self.frames),
            ));
        }
        if !(self.resolution_m.is_finite() && self.resolution_m > 0.0 && self.resolution_m <= 10.0)
        {
            return Err(Error::params(
                "resolution_m",
                format!("must be in (0, 10] m, got {}", self.resolution_m),
            ));
        }
        if !(16..=8192).contains(&self.width_px) {
            return Err(Error::params(
                "width_px",
                format!("must be in 16..=8192 px, got {}", self.width_px),
            ));
        }
        Ok(())
    }

    pub fn cartesian(&self) -> radlab_core::boreas::CartesianParams {
        radlab_core::boreas::CartesianParams {
            resolution_m: self.resolution_m,
            width_px: self.width_px,
        }
    }
}

/// What an export wrote.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct ExportSummary {
    pub label_version_id: i64,
    pub scans: usize,
    pub boxes: usize,
    pub files: usize,
    pub bytes: u64,
}

/// The version being exported and its sequence.
#[derive(Debug, Clone)]
pub struct VersionCtx {
    pub version: LabelVersion,
    pub sequence: SequenceRow,
}

impl VersionCtx {
    /// The version, checked exportable: it exists and is not a draft.
    pub async fn load(pool: &DbPool, version_id: i64) -> Result<VersionCtx> {
        let version = labels::get_label_version(pool, version_id).await?;
        if version.edit_state == EditState::Draft {
            return Err(Error::params(
                "version",
                format!("label version {version_id} is a draft: publish it before exporting"),
            ));
        }
        let sequence = sequences::get_sequence(pool, version.sequence_id).await?;
        Ok(VersionCtx { version, sequence })
    }

    /// The version's frame must be the radar frame (image formats draw
    /// boxes on radar images).
    pub fn require_radar(&self, format: ExportFormat) -> Result<()> {
        if self.version.frame != LabelFrame::Radar {
            return Err(Error::params(
                "format",
                format!(
                    "{} draws boxes on radar images and needs a radar-frame version; label version {} is in the lidar frame \
                     (transfer it to the radar first: the `transfer` stage)",
                    format.as_str(),
                    self.version.id
                ),
            ));
        }
        Ok(())
    }
}

/// Progress callback: (scans done, scans in all).
pub type Progress<'a> = &'a (dyn Fn(usize, usize) + Send + Sync);

/// Export `version_id` as `opts` says to `out`: a file for single-file
/// formats, a folder (holding `<sequence>/...`) for folder formats. An
/// existing file at `out` is replaced, an existing folder only when empty;
/// the export appears only once it is complete.
pub async fn export_version(
    store: &Store,
    version_id: i64,
    opts: &ExportOptions,
    out: &Path,
    progress: Progress<'_>,
) -> Result<ExportSummary> {
    opts.check()?;
    let ctx = VersionCtx::load(&store.pool, version_id).await?;
    if opts.format.carries_images() {
        ctx.require_radar(opts.format)?;
    }
    // A file is replaced (atomically, at the end); a folder only when empty.
    if out.is_dir() {
        let empty = std::fs::read_dir(out)
            .map(|mut d| d.next().is_none())
            .unwrap_or(false);
        if !empty {
            return Err(Error::input(
                out.display().to_string(),
                "is a folder that is not empty: choose a new path (an export never writes into existing files)",
            ));
        }
        std::fs::remove_dir(out)
            .map_err(|e| Error::input(out.display().to_string(), format!("cannot replace: {e}")))?;
    } else if out.exists() && opts.format.is_folder() {
        return Err(Error::input(
            out.display().to_string(),
            "exists and is a file: a folder export needs a new path",
        ));
    }
    let partial = partial_path(out);
    remove_any(&partial)?;
    let result = write_to(store, &ctx, opts, &partial, progress).await;
    match result {
        Ok(mut summary) => {
            std::fs::rename(&partial, out).map_err(|e| {
                Error::input(
                    out.display().to_string(),
                    format!("cannot move into place: {e}"),
                )
            })?;
            summary.label_version_id = version_id;
            Ok(summary)
        }
        Err(e) => {
            let _ = remove_any(&partial);
            Err(e)
        }
    }
}

async fn write_to(
    store: &Store,
    ctx: &VersionCtx,
    opts: &ExportOptions,
    out: &Path,
    progress: Progress<'_>,
) -> Result<ExportSummary> {
    match opts.format {
        ExportFormat::RadlabJson => text::write_radlab_json(store, ctx, out, progress).await,
        ExportFormat::Ndjson => text::write_ndjson(store, ctx, out, progress).await,
        ExportFormat::Boreas => text::write_boreas(store, ctx, out, progress).await,
        ExportFormat::Radiate => radiate::write(store, ctx, opts, out, progress).await,
        ExportFormat::Kitti => kitti::write(store, ctx, opts, out, progress).await,
        ExportFormat::Coco => coco::write(store, ctx, opts, out, progress).await,
        ExportFormat::Mcap => mcap::write(store, ctx, opts, out, progress).await,
    }
}

/// `<out>.partial`: where an export is written until it is complete.
pub fn partial_path(out: &Path) -> PathBuf {
    let mut name = out
        .file_name()
        .map(|n| n.to_os_string())
        .unwrap_or_else(|| "export".into());
    name.push(".partial");
    out.with_file_name(name)
}

fn remove_any(p: &Path) -> Result<()> {
    let r = if p.is_dir() {
        std::fs::remove_dir_all(p)
    } else if p.exists() {
        std::fs::remove_file(p)
    } else {
        Ok(())
    };
    r.map_err(|e| Error::input(p.display().to_string(), format!("cannot remove: {e}")))
}

/// Write `bytes` to `path`, creating its folder; the error names the file.
pub fn write_file(path: &Path, bytes: &[u8]) -> Result<()> {
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir)
            .map_err(|e| Error::input(dir.display().to_string(), format!("cannot create: {e}")))?;
    }
    std::fs::write(path, bytes)
        .map_err(|e| Error::input(path.display().to_string(), format!("cannot write: {e}")))
}

/// A folder-safe form of a sequence name (its own name when already safe).
pub fn folder_name(sequence: &str) -> String {
    sequence
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || matches!(c, '-' | '_' | '.') {
                c
            } else {
                '_'
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn format_names_round_trip_through_serde() {
        for f in ExportFormat::ALL {
            let s = serde_json::to_string(&f).unwrap();
            assert_eq!(s, format!("\"{}\"", f.as_str()));
            assert_eq!(ExportFormat::parse(f.as_str()), Some(f));
            // A file format has an extension exactly when it is not a folder.
            assert_eq!(f.extension().is_none(), f.is_folder());
        }
    }

    #[test]
    fn option_checks_name_the_option() {
        let mut o = ExportOptions::new(ExportFormat::Radiate);
        o.check().unwrap();
        o.frames = 0;
        assert!(o.check().unwrap_err().to_string().contains("frames"));
        o.frames = 4;
        o.resolution_m = f64::NAN;
        assert!(o.check().unwrap_err().to_string().contains("resolution_m"));
        o.resolution_m = 0.2;
        o.width_px = 3;
        assert!(o.check().unwrap_err().to_string().contains("width_px"));
    }

    #[test]
    fn folder_names_keep_safe_names() {
        assert_eq!(
            folder_name("boreas-2024-12-03-15-25"),
            "boreas-2024-12-03-15-25"
        );
        assert_eq!(folder_name("a/b c"), "a_b_c");
    }
}
