//! The labelling stages as jobs: `fuse`, `track`, `refine`, `transfer`.
//!
//! Each takes its typed params (the core stage config, defaults = the
//! paper's), loads its inputs from the store (detection sets, poses, the
//! input stage's label version, radar scans), answers an existing version
//! when one with the same fingerprint (kind, config, inputs, code version)
//! is ready, else runs [`crate::pipeline`] off the async runtime and writes
//! its output version in chunks while the version is `building`; the runner
//! publishes it with the job's success. The version records the exact
//! config used.

use std::collections::BTreeMap;
use std::sync::Arc;

use radlab_core::fusion::{BoxClass, DetBox};
use radlab_core::labels::{LabelFrame, LabelScan};
use radlab_core::transfer::transfer_scan_nearest_frame;
use radlab_store::labels::{self, LabelVersion};
use radlab_store::{jobs, sequences};
use serde_json::{Value, json};

use crate::context::{JobContext, Output, Provenance, sequence_of};
use crate::inputs::{self, Item};
use crate::params::{
    FuseParams, JobSpec, RefineParams, StageName, TrackParams, TransferMethod, TransferParams,
    parse_checked,
};
use crate::pipeline::{self, FramePoses};
use crate::{Error, Result};

/// Scans of the transfer stage read and decoded per chunk.
const TRANSFER_CHUNK_SCANS: usize = 16;

pub async fn run_fuse(ctx: &JobContext, job: &jobs::Job, p: FuseParams) -> Result<Value> {
    let seq = sequence_of(job)?;
    let sets: Vec<i64> = sequences::list_detection_sets(ctx.pool(), seq)
        .await?
        .iter()
        .map(|s| s.id)
        .collect();
    let provenance = Provenance::of(&p, vec![]).with_other_inputs(json!({"detection_sets": sets}));
    if let Some(done) = ctx.reusable(seq, &provenance).await? {
        return Ok(done);
    }
    ctx.step(0.0, "loading detections").await?;
    let (_, poses) = inputs::lidar_poses(ctx.pool(), seq).await?;
    let mut views: BTreeMap<String, BTreeMap<i64, Vec<DetBox>>> = BTreeMap::new();
    for r in sequences::load_detections(ctx.pool(), seq).await? {
        let Some(class) = BoxClass::parse(&r.class) else {
            continue;
        };
        let b = DetBox {
            class,
            x: r.x,
            y: r.y,
            z: r.z,
            l: r.l,
            w: r.w,
            h: r.h,
            yaw: r.yaw,
            score: r.score,
        };
        views
            .entry(r.view)
            .or_default()
            .entry(r.frame_timestamp_us)
            .or_default()
            .push(b);
    }
    if views.is_empty() {
        return Err(Error::input(
            format!("sequence {seq}"),
            "has no detection sets to fuse",
        ));
    }
    ctx.step(
        0.1,
        &format!("fusing {} views over {} frames", views.len(), poses.len()),
    )
    .await?;
    let scans = ctx
        .blocking(move || pipeline::fuse(&views, &poses, &p.kbf, &p.temporal))
        .await?;
    let out = Output {
        sequence_id: seq,
        frame: LabelFrame::Lidar,
        provenance: &provenance,
    };
    ctx.write_version(job, out, &scans, 0.8).await
}

/// A lidar-frame stage: read the input stage's version and the lidar poses,
/// run `f` on the blocking pool, write the output version.
async fn lidar_stage<P, F>(
    ctx: &JobContext,
    job: &jobs::Job,
    input_stage: StageName,
    params: &P,
    f: F,
) -> Result<Value>
where
    P: JobSpec,
    F: FnOnce(Vec<LabelScan>, FramePoses) -> Result<Vec<LabelScan>> + Send + 'static,
{
    let seq = sequence_of(job)?;
    let input = ctx.input_version(job, input_stage).await?;
    let provenance = Provenance::of(params, vec![input]);
    if let Some(done) = ctx.reusable(seq, &provenance).await? {
        return Ok(done);
    }
    ctx.step(
        0.0,
        &format!(
            "loading the {} output (version {input})",
            input_stage.as_str()
        ),
    )
    .await?;
    let (_, poses) = inputs::lidar_poses(ctx.pool(), seq).await?;
    let doc = labels::load_document(ctx.pool(), input, None).await?;
    let scans = ctx.blocking(move || f(doc.scans, poses)).await?;
    let out = Output {
        sequence_id: seq,
        frame: LabelFrame::Lidar,
        provenance: &provenance,
    };
    ctx.write_version(job, out, &scans, 0.8).await
}

pub async fn run_track(ctx: &JobContext, job: &jobs::Job, p: TrackParams) -> Result<Value> {
    let cfg = p.config.clone();
    lidar_stage(ctx, job, StageName::Fuse, &p, move |fused, poses| {
        pipeline::track(&fused, &poses, &cfg)
    })
    .await
}

pub async fn run_refine(ctx: &JobContext, job: &jobs::Job, p: RefineParams) -> Result<Value> {
    let cfg = p.config.clone();
    lidar_stage(ctx, job, StageName::Track, &p, move |tracks, poses| {
        Ok(pipeline::refine(&tracks, &poses, &cfg).1)
    })
    .await
}

/// The refine config a `lidar-refined` version was made with, from its
/// provenance. Versions written before configs were recorded say
/// `"defaults": "paper"`: the defaults then.
pub fn recorded_refine_params(v: &LabelVersion) -> Result<RefineParams> {
    if v.params.get("job_kind").and_then(Value::as_str) == Some(RefineParams::KIND) {
        return parse_checked(&v.params["config"]).map_err(|e| {
            Error::input(
                format!("label version {}", v.id),
                format!("its recorded refine config does not parse: {e}"),
            )
        });
    }
    if v.params.get("defaults").and_then(Value::as_str) == Some("paper") {
        return Ok(RefineParams::default());
    }
    Err(Error::input(
        format!("label version {}", v.id),
        format!(
            "a {} version without a recorded refine config: transfer needs a version made by the refine stage",
            v.kind
        ),
    ))
}

pub async fn run_transfer(ctx: &JobContext, job: &jobs::Job, p: TransferParams) -> Result<Value> {
    let seq = sequence_of(job)?;
    let refined_id = ctx.input_version(job, StageName::Refine).await?;
    let provenance = Provenance::of(&p, vec![refined_id]);
    if let Some(done) = ctx.reusable(seq, &provenance).await? {
        return Ok(done);
    }
    // The trajectories are the refine stage's: its GP fitted again from its
    // recorded input tracks with its recorded config (deterministic), so a
    // changed refine parameter changes the transfer's output with it.
    let refined = labels::get_label_version(ctx.pool(), refined_id).await?;
    let refine_params = recorded_refine_params(&refined)?;
    let tracks_id = *refined.parents.first().ok_or_else(|| {
        Error::input(
            format!("label version {refined_id}"),
            "a lidar-refined version without its parent tracks",
        )
    })?;
    ctx.step(0.0, "refitting trajectories").await?;
    let (lidar_track, poses) = inputs::lidar_poses(ctx.pool(), seq).await?;
    let tracks = labels::load_document(ctx.pool(), tracks_id, None).await?;
    let refine_cfg = refine_params.config;
    let trajectories = ctx
        .blocking(move || Ok(pipeline::refine(&tracks.scans, &poses, &refine_cfg).0))
        .await?;
    let radar = inputs::radar_poses(ctx.pool(), seq).await?;
    let trajectories = Arc::new(trajectories);
    let out_meta = Output {
        sequence_id: seq,
        frame: LabelFrame::Radar,
        provenance: &provenance,
    };
    let row = sequences::get_sequence(ctx.pool(), seq).await?;
    let calibration = row.calibration()?;
    if p.method == TransferMethod::NearestFrame {
        // The baseline: each scan gets the trajectories at its timestamp,
        // through the lidar pose then and the calibration (no per-azimuth
        // timing).
        #[allow(non_snake_case)]
        let T_radar_lidar = calibration.T_radar_lidar_isometry();
        let (scan_rows, _) = sequences::list_radar_scans(ctx.pool(), seq, 0, i64::MAX).await?;
        let out: Vec<LabelScan> = scan_rows
            .iter()
            .map(|s| LabelScan {
                timestamp_us: s.timestamp_us,
                ego: None,
                boxes: transfer_scan_nearest_frame(
                    s.timestamp_us,
                    &lidar_track,
                    &T_radar_lidar,
                    &trajectories,
                    &p.config,
                )
                .boxes,
            })
            .collect();
        return ctx.write_version(job, out_meta, &out, 0.8).await;
    }
    let seq_radar = inputs::seq_radar(&ctx.store, seq).await?;
    let total = seq_radar.scans.len();
    let mut out = Vec::with_capacity(total);
    let cfg = Arc::new(p.config.clone());
    for (c, chunk) in seq_radar.scans.chunks(TRANSFER_CHUNK_SCANS).enumerate() {
        ctx.step(
            0.1 + 0.7 * (c * TRANSFER_CHUNK_SCANS) as f64 / total.max(1) as f64,
            &format!("scan {} of {total}", c * TRANSFER_CHUNK_SCANS),
        )
        .await?;
        let items: Vec<Item<()>> =
            inputs::read_chunk(&ctx.store, chunk.iter().map(|r| (r.clone(), ())).collect()).await?;
        let (radar, trajectories, cfg) = (radar.clone(), trajectories.clone(), cfg.clone());
        let offset_m = seq_radar.offset_m;
        let scans = ctx
            .blocking(move || {
                let mut states = [(), ()];
                inputs::process_chunk(items, offset_m, &mut states, &|_, row, scan, ()| {
                    let az: Vec<f64> = (0..scan.num_azimuths())
                        .map(|r| scan.azimuth_rad(r))
                        .collect();
                    pipeline::transfer(
                        &trajectories,
                        &radar,
                        row.timestamp_us,
                        &scan.timestamps_us,
                        &az,
                        &cfg,
                    )
                })
            })
            .await?;
        out.extend(scans);
    }
    ctx.write_version(job, out_meta, &out, 0.8).await
}
