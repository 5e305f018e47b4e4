//! Datasets: the `dataset-build` job (samples and manifest), the paper's
//! per-route split, and a dataset's exports.
//!
//! **Build.** Items are taken split by split (train, val, test), sequences
//! by name within a split; every label scan of an item's version is one
//! sample, with the radar ego speed at the scan (from the radar poses; the
//! speed bins of the metrics, `SPEED_BIN_EDGES`), the sequence's route and
//! weather. The manifest lists, per item, the label version's provenance
//! (kind, frame, parents, job, recorded params, code version, stats), the
//! BLAKE3 of its radlab-json export, and the size and BLAKE3 of every file
//! of its sequence. It holds no clock time and no dataset name, so the same
//! items always give the same manifest bytes.
//!
//! **Exports.** `<data_dir>/datasets/<id>/<format>-<image>-f<frames>.tar`,
//! built once (then served with range requests): `manifest.json`,
//! `splits/<split>.txt` (one sequence folder per line) and, under
//! `<split>/`, each item's export (`<sequence>.json` / `.ndjson` / `.mcap`
//! for single-file formats, the `<sequence>/` folder otherwise). Every part
//! is deterministic and the tar has fixed metadata, so rebuilding gives
//! byte-identical output.
//!
//! **Paper split** (Xie et al., §IV: 28 sequences, 20 / 4 / 4, one complete
//! validation and one test sequence held out per route): per route,
//! sequences by name (Boreas names are start times), the last is test, the
//! one before val, the rest train; a route with fewer than 3 sequences is
//! all train.

use std::collections::{BTreeMap, HashMap};
use std::io::Write as _;
use std::path::{Path, PathBuf};

use radlab_core::metrics::SPEED_BIN_EDGES;
use radlab_store::datasets::{self, Dataset, DatasetExport, DatasetItem, Sample, Split};
use radlab_store::labels::ExportStream;
use radlab_store::{Store, now_us, sequences};
use serde::{Deserialize, Serialize};
use serde_json::{Value, json};

use super::scans::ScanStream;
use super::{ExportFormat, ExportOptions, VersionCtx, export_version, folder_name};
use crate::context::JobContext;
use crate::inputs::pose_track;
use crate::params::DatasetBuildParams;
use crate::{Error, Result};

/// The label of the speed bin of `speed_mps` ("0-5", ..., "25+").
pub fn speed_bin(speed_mps: f64) -> String {
    let e = SPEED_BIN_EDGES;
    for k in 0..e.len() - 1 {
        if speed_mps < e[k + 1] {
            return if e[k + 1].is_finite() {
                format!("{}-{}", e[k], e[k + 1])
            } else {
                format!("{}+", e[k])
            };
        }
    }
    format!("{}+", e[e.len() - 2])
}

/// The paper's split of `(sequence_id, name, route)`: per route, the last
/// sequence by name is test, the one before val, the rest train (routes
/// with fewer than 3 sequences: all train). Every sequence needs a route.
pub fn paper_split(seqs: &[(i64, String, Option<String>)]) -> Result<BTreeMap<i64, Split>> {
    let missing: Vec<&str> = seqs
        .iter()
        .filter(|s| s.2.is_none())
        .map(|s| s.1.as_str())
        .collect();
    if !missing.is_empty() {
        return Err(Error::params(
            "split",
            format!(
                "the paper's split is per route, and these sequences have none: {} \
                 (set it with `radlab sequence set SEQ --route R` or PATCH /sequences/{{id}})",
                missing.join(", ")
            ),
        ));
    }
    let mut by_route: BTreeMap<&str, Vec<(&str, i64)>> = BTreeMap::new();
    for (id, name, route) in seqs {
        by_route
            .entry(route.as_deref().unwrap_or_default())
            .or_default()
            .push((name.as_str(), *id));
    }
    let mut out = BTreeMap::new();
    for list in by_route.values_mut() {
        list.sort();
        let n = list.len();
        for (k, (_, id)) in list.iter().enumerate() {
            let split = if n >= 3 && k == n - 1 {
                Split::Test
            } else if n >= 3 && k == n - 2 {
                Split::Val
            } else {
                Split::Train
            };
            out.insert(*id, split);
        }
    }
    Ok(out)
}

/// How a new dataset is split.
#[derive(Debug, Clone, PartialEq)]
pub enum SplitSpec {
    /// Sequence ids per split; every item's sequence in exactly one.
    Explicit {
        train: Vec<i64>,
        val: Vec<i64>,
        test: Vec<i64>,
    },
    /// [`paper_split`] of the items' sequences.
    Paper,
}

/// A dataset to create.
#[derive(Debug, Clone)]
pub struct DatasetRequest {
    pub name: String,
    /// (sequence id, label version id).
    pub items: Vec<(i64, i64)>,
    pub split: SplitSpec,
    /// Default export options (`format` is ignored).
    pub options: ExportOptions,
}

/// Check `req` (every error names its field: `name`, `items[i].label_version_id`,
/// `split.val[j]`, `options.frames`, ...), then insert the dataset and queue
/// its `dataset-build` job in one transaction.
pub async fn create_dataset(
    store: &Store,
    req: &DatasetRequest,
    created_by: Option<i64>,
) -> Result<(i64, radlab_store::jobs::Job)> {
    let pool = &store.pool;
    let name = req.name.trim();
    if name.is_empty() || name.chars().count() > 128 {
        return Err(Error::params(
            "name",
            format!("must be 1..=128 characters, got {:?}", req.name),
        ));
    }
    if req.items.is_empty() || req.items.len() > 10_000 {
        return Err(Error::params(
            "items",
            format!("a dataset holds 1..=10000 items, got {}", req.items.len()),
        ));
    }
    let mut seen = std::collections::HashSet::new();
    let mut meta = Vec::new();
    for (i, &(seq_id, version_id)) in req.items.iter().enumerate() {
        let seq = sequences::get_sequence(pool, seq_id).await.map_err(|_| {
            Error::params(
                format!("items[{i}].sequence_id"),
                format!("no sequence {seq_id}"),
            )
        })?;
        let v = radlab_store::labels::get_label_version(pool, version_id)
            .await
            .map_err(|_| {
                Error::params(
                    format!("items[{i}].label_version_id"),
                    format!("no label version {version_id}"),
                )
            })?;
        if v.sequence_id != seq_id {
            return Err(Error::params(
                format!("items[{i}].label_version_id"),
                format!(
                    "label version {version_id} belongs to sequence {}, not {seq_id}",
                    v.sequence_id
                ),
            ));
        }
        if v.edit_state == radlab_store::labels::EditState::Draft {
            return Err(Error::params(
                format!("items[{i}].label_version_id"),
                format!("label version {version_id} is a draft: publish it first"),
            ));
        }
        if !seen.insert(seq_id) {
            return Err(Error::params(
                format!("items[{i}].sequence_id"),
                format!(
                    "sequence {seq_id} is in the dataset twice (one label version per sequence)"
                ),
            ));
        }
        meta.push((seq.id, seq.name, seq.route));
    }
    let split: BTreeMap<i64, Split> = match &req.split {
        SplitSpec::Paper => paper_split(&meta)?,
        SplitSpec::Explicit { train, val, test } => {
            let mut m = BTreeMap::new();
            for (which, list) in [
                (Split::Train, train),
                (Split::Val, val),
                (Split::Test, test),
            ] {
                for (j, id) in list.iter().enumerate() {
                    let field = format!("split.{}[{j}]", which.as_str());
                    if !seen.contains(id) {
                        return Err(Error::params(
                            field,
                            format!("sequence {id} is not in the items"),
                        ));
                    }
                    if m.insert(*id, which).is_some() {
                        return Err(Error::params(
                            field,
                            format!("sequence {id} is in two splits"),
                        ));
                    }
                }
            }
            if let Some((i, it)) = req
                .items
                .iter()
                .enumerate()
                .find(|(_, it)| !m.contains_key(&it.0))
            {
                return Err(Error::params(
                    format!("items[{i}].sequence_id"),
                    format!("sequence {} is in no split", it.0),
                ));
            }
            m
        }
    };
    let mut options = req.options;
    options.format = ExportFormat::RadlabJson;
    options.check().map_err(|e| match e {
        Error::Params { field, message } => Error::params(format!("options.{field}"), message),
        other => other,
    })?;
    let options_json =
        serde_json::to_string(&options).map_err(|e| Error::Internal(e.to_string()))?;
    let items: Vec<DatasetItem> = req
        .items
        .iter()
        .map(|&(s, v)| DatasetItem {
            sequence_id: s,
            label_version_id: v,
            split: split[&s],
        })
        .collect();
    let mut tx = pool.begin().await.map_err(radlab_store::Error::from)?;
    let id = datasets::insert_dataset(&mut tx, name, &options_json, created_by, &items, now_us())
        .await?;
    let job = radlab_store::jobs::enqueue_in(
        &mut tx,
        &radlab_store::jobs::NewJob::new(
            <DatasetBuildParams as crate::params::JobSpec>::KIND,
            json!({ "dataset": id }),
        ),
    )
    .await?;
    datasets::set_dataset_job(&mut tx, id, job.id).await?;
    tx.commit().await.map_err(radlab_store::Error::from)?;
    Ok((id, job))
}

/// The dataset options stored with a dataset: how its exports render.
pub fn options_of(d: &Dataset) -> Result<ExportOptions> {
    serde_json::from_str(&d.options_json).map_err(|e| {
        Error::Store(radlab_store::Error::Corrupt {
            table: "datasets",
            column: "options_json",
            message: e.to_string(),
        })
    })
}

/// The job: build the dataset; on failure mark it failed (and keep no
/// samples).
pub async fn run(ctx: &JobContext, p: DatasetBuildParams) -> Result<Value> {
    match build(&ctx.store, Some(ctx), p.dataset).await {
        Ok(v) => Ok(v),
        Err(e) => {
            if let Ok(mut conn) = ctx.store.pool.acquire().await {
                let _ =
                    datasets::fail_dataset(&mut conn, p.dataset, &e.to_string(), now_us()).await;
            }
            Err(e)
        }
    }
}

/// A dataset's manifest: what it holds, reproducibly (no clock time, no
/// dataset name).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct Manifest {
    /// `radlab-dataset`.
    pub format: String,
    /// 1.
    pub version: u32,
    /// How the dataset's exports render by default.
    pub options: ExportOptions,
    /// Sequence names per split.
    pub splits: BTreeMap<String, Vec<String>>,
    /// Samples per split.
    pub samples: BTreeMap<String, i64>,
    pub items: Vec<ManifestItem>,
}

/// One (sequence, label version) pair of a manifest.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct ManifestItem {
    pub split: Split,
    pub sequence_id: i64,
    pub sequence: String,
    /// The sequence's folder in exports.
    pub folder: String,
    pub route: Option<String>,
    pub weather: Option<String>,
    pub samples: i64,
    pub boxes: i64,
    pub label_version: ManifestVersion,
    /// Every file of the sequence as ingested.
    pub files: Vec<ManifestFile>,
}

/// A label version's provenance.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct ManifestVersion {
    pub id: i64,
    pub kind: String,
    /// `radar` or `lidar`.
    pub frame: String,
    pub parents: Vec<i64>,
    pub job_id: Option<i64>,
    /// The stage's resolved configuration, as recorded.
    #[schema(value_type = Object)]
    pub params: Value,
    pub code_version: String,
    #[schema(value_type = Object)]
    pub stats: Value,
    /// BLAKE3 of the version's radlab-json export.
    pub radlab_json_blake3: String,
}

/// A file of a sequence: its path below the sequence, size and BLAKE3.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct ManifestFile {
    pub rel_path: String,
    pub size_bytes: i64,
    pub blake3: String,
}

/// Build dataset `id`'s samples and manifest and mark it ready.
pub async fn build(store: &Store, ctx: Option<&JobContext>, id: i64) -> Result<Value> {
    let pool = &store.pool;
    let dataset = datasets::get_dataset(pool, id).await?;
    let items = datasets::dataset_items(pool, id).await?;
    let options = options_of(&dataset)?;
    let mut ordered: Vec<(Split, String, DatasetItem, VersionCtx)> = Vec::new();
    for it in &items {
        let vctx = VersionCtx::load(pool, it.label_version_id).await?;
        ordered.push((it.split, vctx.sequence.name.clone(), *it, vctx));
    }
    ordered.sort_by(|a, b| (a.0, &a.1).cmp(&(b.0, &b.1)));
    {
        let mut conn = pool.acquire().await.map_err(radlab_store::Error::from)?;
        datasets::clear_samples(&mut conn, id).await?;
    }
    let total_scans: usize = ordered
        .iter()
        .map(|o| {
            o.3.version
                .stats
                .get("num_scans")
                .and_then(|v| v.as_u64())
                .unwrap_or(0) as usize
        })
        .sum();
    let mut ordinal = 0i64;
    let mut manifest_items = Vec::new();
    let mut counts: BTreeMap<String, i64> = BTreeMap::new();
    let mut splits: BTreeMap<String, Vec<String>> = BTreeMap::new();
    for (split, name, item, vctx) in &ordered {
        let seq = &vctx.sequence;
        let poses = pose_track(pool, seq.id, "radar").await.ok();
        let mut stream = ScanStream::open(
            store,
            vctx,
            &ExportOptions::new(ExportFormat::Ndjson),
            false,
        )
        .await?;
        let mut boxes = 0usize;
        let mut n = 0i64;
        loop {
            let chunk = stream.next_chunk().await?;
            if chunk.is_empty() {
                break;
            }
            let mut rows = Vec::with_capacity(chunk.len());
            for s in &chunk {
                let speed = poses
                    .as_ref()
                    .and_then(|p| p.interpolate(s.scan.timestamp_us).ok())
                    .map(|p| p.v_enu_mps.norm());
                boxes += s.scan.boxes.len();
                rows.push(Sample {
                    ordinal,
                    split: split.as_str().to_string(),
                    sequence_id: seq.id,
                    label_version_id: item.label_version_id,
                    frame_timestamp_us: s.scan.timestamp_us,
                    frame_index: s.index as i64,
                    radar_scan_id: s.radar.as_ref().map(|r| r.id),
                    num_boxes: s.scan.boxes.len() as i64,
                    ego_speed_mps: speed,
                    speed_bin: speed.map(speed_bin),
                    route: seq.route.clone(),
                    weather: seq.weather.clone(),
                });
                ordinal += 1;
                n += 1;
            }
            let mut tx = pool.begin().await.map_err(radlab_store::Error::from)?;
            datasets::insert_samples(&mut tx, id, &rows).await?;
            tx.commit().await.map_err(radlab_store::Error::from)?;
            if let Some(c) = ctx {
                c.step(
                    ordinal as f64 / total_scans.max(1) as f64 * 0.9,
                    &format!("{ordinal} of {total_scans} samples"),
                )
                .await?;
            }
        }
        // The BLAKE3 of the version's radlab-json export, streamed.
        let mut hasher = blake3::Hasher::new();
        let mut export = ExportStream::open(pool, vctx.version.id, Some(&seq.name), 256).await?;
        while let Some(chunk) = export.next_chunk().await? {
            hasher.update(&chunk);
        }
        let files: Vec<ManifestFile> = sequences::list_file_hashes(pool, seq.id)
            .await?
            .into_iter()
            .map(|(rel_path, size_bytes, blake3)| ManifestFile {
                rel_path,
                size_bytes,
                blake3,
            })
            .collect();
        let v = &vctx.version;
        manifest_items.push(ManifestItem {
            split: *split,
            sequence_id: seq.id,
            sequence: name.clone(),
            folder: folder_name(name),
            route: seq.route.clone(),
            weather: seq.weather.clone(),
            samples: n,
            boxes: boxes as i64,
            label_version: ManifestVersion {
                id: v.id,
                kind: v.kind.as_str().to_string(),
                frame: match v.frame {
                    radlab_core::labels::LabelFrame::Radar => "radar".into(),
                    radlab_core::labels::LabelFrame::Lidar => "lidar".into(),
                },
                parents: v.parents.clone(),
                job_id: v.job_id,
                params: v.params.clone(),
                code_version: v.code_version.clone(),
                stats: v.stats.clone(),
                radlab_json_blake3: hasher.finalize().to_hex().to_string(),
            },
            files,
        });
        *counts.entry(split.as_str().to_string()).or_default() += n;
        splits
            .entry(split.as_str().to_string())
            .or_default()
            .push(name.clone());
    }
    let manifest = Manifest {
        format: "radlab-dataset".into(),
        version: 1,
        options,
        splits,
        samples: counts.clone(),
        items: manifest_items,
    };
    // Struct fields in declaration order, maps sorted: canonical bytes.
    let text =
        serde_json::to_string_pretty(&manifest).map_err(|e| Error::Internal(e.to_string()))?;
    let hash = blake3::hash(text.as_bytes()).to_hex().to_string();
    let mut conn = pool.acquire().await.map_err(radlab_store::Error::from)?;
    datasets::finish_dataset(&mut conn, id, &text, &hash, now_us()).await?;
    Ok(json!({"dataset_id": id, "samples": ordinal, "manifest_blake3": hash, "by_split": counts}))
}

/// Serialises export builds (each is CPU- and disk-heavy; two requests for
/// the same export must not build it twice).
static EXPORT_GATE: tokio::sync::Mutex<()> = tokio::sync::Mutex::const_new(());

/// The export of a ready dataset in `format` with the dataset's options
/// and the given image condition and frames: built on first use, then
/// reused. Returns the row and the tar's absolute path.
pub async fn dataset_export(
    store: &Store,
    dataset_id: i64,
    format: ExportFormat,
    image: Option<super::ImageCondition>,
    frames: Option<usize>,
) -> Result<(DatasetExport, PathBuf)> {
    let pool = &store.pool;
    let d = datasets::get_dataset(pool, dataset_id).await?;
    if d.status != datasets::DatasetStatus::Ready {
        return Err(Error::Store(radlab_store::Error::Conflict(format!(
            "dataset {dataset_id} is {}: exports are available once it is ready",
            d.status.as_str()
        ))));
    }
    let mut opts = options_of(&d)?;
    opts.format = format;
    if let Some(i) = image {
        opts.image = i;
    }
    if let Some(f) = frames {
        opts.frames = f;
    }
    opts.check()?;
    let (img, fr) = if format.carries_images() {
        (opts.image.as_str(), opts.frames as i64)
    } else {
        ("none", 1)
    };
    let _gate = EXPORT_GATE.lock().await;
    if let Some(e) = datasets::get_export(pool, dataset_id, format.as_str(), img, fr).await? {
        let path = store.data_dir.join(&e.rel_path);
        if path.is_file() {
            return Ok((e, path));
        }
        // Built on another host: fetch it from the shared blob store.
        if store.blobs_shared && store.get_file(&e.rel_path, &path).await? {
            return Ok((e, path));
        }
    }
    let rel = format!("datasets/{dataset_id}/{}-{img}-f{fr}.tar", format.as_str());
    let path = store.data_dir.join(&rel);
    let work = store.data_dir.join(format!(
        "datasets/{dataset_id}/.work-{}-{img}-f{fr}",
        format.as_str()
    ));
    if work.exists() {
        std::fs::remove_dir_all(&work)
            .map_err(|e| Error::input(work.display().to_string(), format!("cannot remove: {e}")))?;
    }
    let r = assemble(store, &d, &opts, &work).await;
    let result = match r {
        Ok(()) => write_tar(&work, &path).await,
        Err(e) => Err(e),
    };
    let _ = std::fs::remove_dir_all(&work);
    let (size, hash) = result?;
    if store.blobs_shared {
        store.put_file(&rel, &path).await?;
    }
    let e = DatasetExport {
        dataset_id,
        format: format.as_str().to_string(),
        image: img.to_string(),
        frames: fr,
        rel_path: rel,
        size_bytes: size as i64,
        blake3: hash,
        created_us: now_us(),
    };
    let mut conn = pool.acquire().await.map_err(radlab_store::Error::from)?;
    datasets::insert_export(&mut conn, &e).await?;
    Ok((e, path))
}

/// Write the dataset's export folder at `work`.
async fn assemble(store: &Store, d: &Dataset, opts: &ExportOptions, work: &Path) -> Result<()> {
    let manifest = d
        .manifest_json
        .as_deref()
        .ok_or_else(|| Error::Internal(format!("dataset {} is ready without a manifest", d.id)))?;
    super::write_file(&work.join("manifest.json"), manifest.as_bytes())?;
    let items = datasets::dataset_items(&store.pool, d.id).await?;
    let mut by_split: BTreeMap<Split, Vec<(String, DatasetItem)>> = BTreeMap::new();
    let mut names: HashMap<i64, String> = HashMap::new();
    for it in items {
        let seq = sequences::get_sequence(&store.pool, it.sequence_id).await?;
        names.insert(it.sequence_id, seq.name.clone());
        by_split.entry(it.split).or_default().push((seq.name, it));
    }
    for split in Split::ALL {
        let mut list = by_split.remove(&split).unwrap_or_default();
        list.sort_by(|a, b| a.0.cmp(&b.0));
        let mut index = String::new();
        for (name, it) in &list {
            let folder = folder_name(name);
            index.push_str(&folder);
            index.push('\n');
            let split_dir = work.join(split.as_str());
            std::fs::create_dir_all(&split_dir).map_err(|e| {
                Error::input(
                    split_dir.display().to_string(),
                    format!("cannot create: {e}"),
                )
            })?;
            match opts.format.extension() {
                Some(ext) => {
                    let out = split_dir.join(format!("{folder}.{ext}"));
                    export_version(store, it.label_version_id, opts, &out, &|_, _| {}).await?;
                }
                None => {
                    // The version's export holds `<folder>/...`: move it up.
                    let tmp = split_dir.join(format!(".x-{folder}"));
                    export_version(store, it.label_version_id, opts, &tmp, &|_, _| {}).await?;
                    std::fs::rename(tmp.join(&folder), split_dir.join(&folder)).map_err(|e| {
                        Error::input(split_dir.display().to_string(), format!("cannot move: {e}"))
                    })?;
                    let _ = std::fs::remove_dir_all(&tmp);
                }
            }
        }
        super::write_file(
            &work.join("splits").join(format!("{}.txt", split.as_str())),
            index.as_bytes(),
        )?;
    }
    Ok(())
}

/// Tar `work` into `path` (through `<path>.partial`), returning size and
/// BLAKE3.
async fn write_tar(work: &Path, path: &Path) -> Result<(u64, String)> {
    let work = work.to_path_buf();
    let path = path.to_path_buf();
    crate::context::run_blocking(move || {
        let partial = super::partial_path(&path);
        let f = std::fs::File::create(&partial).map_err(|e| {
            Error::input(partial.display().to_string(), format!("cannot create: {e}"))
        })?;
        struct Hashing<W> {
            inner: W,
            hasher: blake3::Hasher,
        }
        impl<W: std::io::Write> std::io::Write for Hashing<W> {
            fn write(&mut self, b: &[u8]) -> std::io::Result<usize> {
                let n = self.inner.write(b)?;
                self.hasher.update(&b[..n]);
                Ok(n)
            }
            fn flush(&mut self) -> std::io::Result<()> {
                self.inner.flush()
            }
        }
        let mut w = Hashing {
            inner: std::io::BufWriter::with_capacity(1 << 20, f),
            hasher: blake3::Hasher::new(),
        };
        let n = super::tar::write_folder(&work, &mut w)?;
        w.flush().map_err(|e| {
            Error::input(partial.display().to_string(), format!("cannot write: {e}"))
        })?;
        let hash = w.hasher.finalize().to_hex().to_string();
        drop(w);
        std::fs::rename(&partial, &path).map_err(|e| {
            Error::input(
                path.display().to_string(),
                format!("cannot move into place: {e}"),
            )
        })?;
        Ok((n, hash))
    })
    .await
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn speed_bins_follow_the_metric_edges() {
        // Every bin's label, in order (the API's SpeedBin names these).
        let labels: Vec<String> = SPEED_BIN_EDGES[..SPEED_BIN_EDGES.len() - 1]
            .iter()
            .map(|&lo| speed_bin(lo))
            .collect();
        assert_eq!(labels, ["0-5", "5-10", "10-18", "18-25", "25+"]);
        assert_eq!(speed_bin(0.0), "0-5");
        assert_eq!(speed_bin(4.99), "0-5");
        assert_eq!(speed_bin(5.0), "5-10");
        assert_eq!(speed_bin(17.0), "10-18");
        assert_eq!(speed_bin(24.0), "18-25");
        assert_eq!(speed_bin(31.0), "25+");
    }

    #[test]
    fn the_paper_split_is_20_4_4_on_28_sequences_of_4_routes() {
        let seqs: Vec<(i64, String, Option<String>)> = (0..28)
            .map(|i| {
                (
                    i as i64,
                    format!("boreas-2024-{:02}", i),
                    Some(format!("route{}", i % 4)),
                )
            })
            .collect();
        let s = paper_split(&seqs).unwrap();
        let count = |x: Split| s.values().filter(|v| **v == x).count();
        assert_eq!(
            (count(Split::Train), count(Split::Val), count(Split::Test)),
            (20, 4, 4)
        );
        // Per route: the latest is test, the one before val.
        for r in 0..4 {
            let ids: Vec<i64> = (0..28).filter(|i| i % 4 == r).map(|i| i as i64).collect();
            assert_eq!(s[ids.last().unwrap()], Split::Test);
            assert_eq!(s[&ids[ids.len() - 2]], Split::Val);
        }
        // A route with two sequences is all train; no route is an error naming it.
        let two = vec![
            (1, "a".to_string(), Some("r".into())),
            (2, "b".to_string(), Some("r".into())),
        ];
        assert!(
            paper_split(&two)
                .unwrap()
                .values()
                .all(|v| *v == Split::Train)
        );
        let err = paper_split(&[(1, "nameless".to_string(), None)]).unwrap_err();
        assert!(err.to_string().contains("nameless"));
    }
}
