//! The Doppler stages as jobs: `ego-doppler` (radar ego velocity of every
//! scan of a sequence, stored per scan) and `doppler` (the paper's
//! per-vehicle longitudinal speed for every box of a radar box version,
//! written as a child version whose boxes carry `doppler`), and
//! `track-radar` (online radar tracking of a radar box version with the
//! zero, Doppler or ground-truth birth-velocity prior).
//!
//! Both stream the sequence's radar scans in chunks of [`CHUNK_SCANS`]: the
//! chunk's files are read (size and hash checked) on the async side, then
//! decoded and measured on [`THREADS`] blocking threads, each with its own
//! estimator (FFT plans and scratch). The ego velocity's prior gate chains
//! the previous accepted scan (srd's `prior_threshold`), so the cheap solve
//! runs in scan order after the parallel per-pair measurements.

use std::collections::HashMap;
use std::sync::Arc;
use std::time::Instant;

use radlab_core::boreas::RadarScan;
use radlab_core::doppler::{
    EgoEstimate, EgoParams, EgoVelocityEstimator, PairMeasurement, VehicleDopplerEstimator,
    VehicleParams, ego::solve_ego,
};
use radlab_core::labels::{DopplerEstimate, EgoVelocity, LabelFrame, LabelScan};
use radlab_core::tracking::radar::{BirthPrior, radar_tracker_config, track_radar};
use radlab_store::ego::{self, EgoVelocityRow};
use radlab_store::sequences::RadarScanRow;
use radlab_store::{Store, jobs, labels, now_us};
use serde_json::{Value, json};

use crate::context::{JobContext, Output, Provenance, run_blocking, sequence_of};
use crate::inputs::{self, process_chunk, read_chunk, seq_radar};
pub use crate::params::EgoMethod;
use crate::params::{DopplerParams, EgoDopplerParams, StageName, TrackRadarParams};
use crate::{Error, Result};

/// Scans read and processed per chunk (bounded memory: one chunk of PNGs).
pub const CHUNK_SCANS: usize = 16;
/// Blocking threads per chunk.
pub const THREADS: usize = 2;

/// The ego-velocity parameters of `method` for Doppler coefficient `beta_s`.
fn ego_params(method: EgoMethod, beta_s: f64) -> EgoParams {
    let mut p = EgoParams::published(beta_s);
    p.average_adjacent_pairs = method == EgoMethod::AveragedPairs;
    p
}

/// A per-thread estimator with the scan geometry (bins, resolution) its
/// FFT plans were made for.
type Planned<E> = Option<((usize, f64), E)>;

/// The estimator in `slot`, (re)made by `make` when the scan's geometry
/// differs from the one it was planned for.
fn planned<'a, E>(
    slot: &'a mut Planned<E>,
    scan: &RadarScan,
    make: impl FnOnce(usize, f64) -> radlab_core::Result<E>,
) -> Result<&'a mut E> {
    let geometry = (scan.num_bins, scan.resolution_m);
    if slot.as_ref().is_none_or(|(g, _)| *g != geometry) {
        *slot = Some((geometry, make(scan.num_bins, scan.resolution_m)?));
    }
    Ok(&mut slot.as_mut().expect("set above").1)
}

async fn step(ctx: Option<&JobContext>, fraction: f64, message: &str) -> Result<()> {
    match ctx {
        Some(c) => c.step(fraction, message).await,
        None => Ok(()),
    }
}

/// Estimate the radar ego velocity of every scan of sequence `seq` (radar
/// frame, m/s), streaming the scans in chunks. `ctx` (a job) gets progress
/// steps and can cancel; `on_progress` also sees every chunk (the command
/// line's progress bar).
pub async fn estimate_sequence_ego(
    store: &Store,
    ctx: Option<&JobContext>,
    seq: i64,
    method: EgoMethod,
    on_progress: &(dyn Fn(usize, usize) + Send + Sync),
) -> Result<Vec<EgoVelocityRow>> {
    let radar = seq_radar(store, seq).await?;
    let params = ego_params(method, radar.beta_s);
    let total = radar.scans.len();
    let job_id = ctx.map(|c| c.job_id);
    let created_us = now_us();
    let mut states: Vec<Planned<EgoVelocityEstimator>> = (0..THREADS).map(|_| None).collect();
    let mut prior: Option<(f64, f64)> = None;
    let mut out = Vec::with_capacity(total);
    let measure = Arc::new(
        move |st: &mut Planned<EgoVelocityEstimator>,
              _row: &RadarScanRow,
              scan: RadarScan,
              _x: ()|
              -> Result<Vec<PairMeasurement>> {
            let est = planned(st, &scan, |bins, res| {
                EgoVelocityEstimator::new(params, bins, res)
            })?;
            Ok(est.measure(&scan)?.to_vec())
        },
    );
    for (c, chunk) in radar.scans.chunks(CHUNK_SCANS).enumerate() {
        let done = c * CHUNK_SCANS;
        step(
            ctx,
            0.9 * done as f64 / total as f64,
            &format!("ego velocity: scan {done} of {total}"),
        )
        .await?;
        on_progress(done, total);
        let items = read_chunk(store, chunk.iter().map(|r| (r.clone(), ())).collect()).await?;
        let offset_m = radar.offset_m;
        let f = measure.clone();
        let (st, meas) = run_blocking(move || {
            let mut st = states;
            let m = process_chunk(items, offset_m, &mut st, &*f)?;
            Ok((st, m))
        })
        .await?;
        states = st;
        for (row, m) in chunk.iter().zip(meas) {
            let e = solve_ego(&params, &m, prior);
            if e.accepted {
                prior = e.velocity_mps();
            }
            out.push(ego_row(row, seq, &e, method, job_id, created_us));
        }
    }
    on_progress(total, total);
    Ok(out)
}

/// The stored row of scan `row`'s ego estimate `e`.
fn ego_row(
    row: &RadarScanRow,
    seq: i64,
    e: &EgoEstimate,
    method: EgoMethod,
    job_id: Option<i64>,
    created_us: i64,
) -> EgoVelocityRow {
    EgoVelocityRow {
        radar_scan_id: row.id,
        sequence_id: seq,
        timestamp_us: row.timestamp_us,
        vx_mps: e.accepted.then_some(e.vx_mps),
        vy_mps: e.accepted.then_some(e.vy_mps),
        inliers: e.num_inliers as i64,
        measurements: e.num_measurements as i64,
        method: method.as_str().to_string(),
        job_id,
        created_us,
    }
}

/// Estimate and store (replacing any earlier estimates in one transaction).
pub async fn compute_and_store_ego(
    store: &Store,
    ctx: Option<&JobContext>,
    seq: i64,
    method: EgoMethod,
    on_progress: &(dyn Fn(usize, usize) + Send + Sync),
) -> Result<Vec<EgoVelocityRow>> {
    let rows = estimate_sequence_ego(store, ctx, seq, method, on_progress).await?;
    step(ctx, 0.95, "storing ego velocities").await?;
    let mut tx = store
        .pool
        .begin()
        .await
        .map_err(radlab_store::Error::from)?;
    ego::replace_ego_velocities(&mut tx, seq, &rows).await?;
    tx.commit().await.map_err(radlab_store::Error::from)?;
    Ok(rows)
}

fn ego_summary(rows: &[EgoVelocityRow]) -> Value {
    let accepted = rows.iter().filter(|r| r.vx_mps.is_some()).count();
    json!({"scans": rows.len(), "accepted": accepted, "rejected": rows.len() - accepted})
}

pub async fn run_ego(ctx: &JobContext, job: &jobs::Job, p: EgoDopplerParams) -> Result<Value> {
    let seq = sequence_of(job)?;
    let method = p.method;
    let rows = compute_and_store_ego(&ctx.store, Some(ctx), seq, method, &|_, _| {}).await?;
    let mut out = ego_summary(&rows);
    out["method"] = json!(method.as_str());
    out["sequence_id"] = json!(seq);
    Ok(out)
}

/// The ego velocity to use for each scan (by timestamp): its own accepted
/// estimate, else the previous accepted scan's, else the next one's.
fn ego_by_scan(rows: &[EgoVelocityRow]) -> HashMap<i64, (f64, f64)> {
    let mut out = HashMap::with_capacity(rows.len());
    let mut last = None;
    let mut pending = Vec::new();
    for r in rows {
        if let (Some(vx), Some(vy)) = (r.vx_mps, r.vy_mps) {
            last = Some((vx, vy));
            for t in pending.drain(..) {
                out.insert(t, (vx, vy));
            }
        }
        match last {
            Some(v) => {
                out.insert(r.timestamp_us, v);
            }
            None => pending.push(r.timestamp_us),
        }
    }
    out
}

/// The radar box version a stage reads: `params.<key>`, else the output of
/// the run's `input_stage`; it must be radar-frame and of the job's
/// sequence. Returns (version, sequence).
async fn radar_input(
    ctx: &JobContext,
    job: &jobs::Job,
    given: Option<i64>,
    key: &str,
    input_stage: StageName,
    what: &str,
) -> Result<(i64, i64)> {
    let field = format!("params.{key}");
    let version = match given {
        Some(v) => v,
        None => ctx.input_version(job, input_stage).await?,
    };
    let info = labels::get_label_version(ctx.pool(), version).await?;
    if info.frame != LabelFrame::Radar {
        return Err(Error::params(
            field,
            format!(
                "label version {version} is a {} version in the lidar frame; {what} needs radar-frame boxes",
                info.kind
            ),
        ));
    }
    let seq = info.sequence_id;
    if let Some(js) = job.sequence_id
        && js != seq
    {
        return Err(Error::params(
            field,
            format!("label version {version} belongs to sequence {seq}, not {js}"),
        ));
    }
    Ok((version, seq))
}

/// A scan of the doppler stage with boxes: its index in the version and
/// the scan.
type ScanBoxes = (usize, LabelScan);

/// Per-thread estimators of the doppler stage.
struct DopplerThread {
    ego: Planned<EgoVelocityEstimator>,
    vehicle: Planned<VehicleDopplerEstimator>,
}

/// Every box of `s` gets `doppler` from the raw `scan` corrected with
/// `ego` (null estimates without an ego velocity).
fn estimate_boxes(
    st: &mut Planned<VehicleDopplerEstimator>,
    vparams: VehicleParams,
    scan: &RadarScan,
    ego: Option<(f64, f64)>,
    (i, mut s): ScanBoxes,
) -> Result<(usize, LabelScan)> {
    let Some((vx, vy)) = ego else {
        for b in &mut s.boxes {
            b.doppler = Some(DopplerEstimate {
                v_long: None,
                pairs_used: 0,
                pairs_total: 0,
                v_long_std: None,
            });
        }
        return Ok((i, s));
    };
    let est = planned(st, scan, |bins, res| {
        VehicleDopplerEstimator::new(vparams, bins, res)
    })?;
    est.prepare_raw(scan, vx, vy)?;
    for b in &mut s.boxes {
        b.doppler = Some(est.estimate_box(scan, b)?.to_label());
    }
    Ok((i, s))
}

/// The per-vehicle Doppler stage over radar box version `version`: every
/// box gets `doppler` (v_long or null with the pair counts), every scan its
/// `ego`. Ego velocities come from the store; when the sequence has none
/// they are estimated and stored in the same pass over the scans (each
/// scan decoded once for both: its pair measurements on the blocking
/// threads, the chained solve in scan order, then its boxes on the
/// blocking threads; the same estimates as an `ego-doppler` job followed by
/// this stage).
pub async fn run_doppler(ctx: &JobContext, job: &jobs::Job, p: DopplerParams) -> Result<Value> {
    let t_stage = Instant::now();
    let (version, seq) = radar_input(
        ctx,
        job,
        p.version,
        "version",
        StageName::Transfer,
        "the doppler stage",
    )
    .await?;
    let method = p.method;
    let (stored, _) = ego::list_ego_velocities(ctx.pool(), seq, 0, i64::MAX).await?;
    let one_pass = stored.is_empty();
    // The stored ego estimates are an input too: a recomputation makes the
    // stage run again. (With none stored, the check follows the pass.)
    let provenance_of = |rows: &[EgoVelocityRow]| -> Result<Provenance> {
        let ego_digest = blake3::hash(
            serde_json::to_string(rows)
                .map_err(|e| Error::Internal(e.to_string()))?
                .as_bytes(),
        )
        .to_hex()
        .to_string();
        Ok(Provenance::of(&p, vec![version]).with_other_inputs(json!({"ego": ego_digest})))
    };
    if !one_pass && let Some(done) = ctx.reusable(seq, &provenance_of(&stored)?).await? {
        return Ok(done);
    }
    ctx.step(0.0, &format!("loading label version {version}"))
        .await?;
    let doc = labels::load_document(ctx.pool(), version, None).await?;
    let radar = seq_radar(&ctx.store, seq).await?;
    let by_ts: HashMap<i64, usize> = radar
        .scans
        .iter()
        .enumerate()
        .map(|(k, r)| (r.timestamp_us, k))
        .collect();
    let beta_s = radar.beta_s;
    let offset_m = radar.offset_m;
    let vparams = VehicleParams {
        buffer_m: p.buffer_m,
        ..VehicleParams::of_method(p.vehicle_method.0, beta_s)
    };
    let eparams = ego_params(method, beta_s);
    // The boxes of each radar scan (by its index in the sequence).
    let mut boxes_of: Vec<Option<ScanBoxes>> = (0..radar.scans.len()).map(|_| None).collect();
    let mut out: Vec<Option<LabelScan>> = Vec::with_capacity(doc.scans.len());
    for (i, s) in doc.scans.into_iter().enumerate() {
        if s.boxes.is_empty() {
            out.push(Some(s));
            continue;
        }
        let k = *by_ts.get(&s.timestamp_us).ok_or_else(|| {
            Error::input(
                format!("label version {version}"),
                format!(
                    "scan timestamp_us {} is not a radar scan of sequence {seq}",
                    s.timestamp_us
                ),
            )
        })?;
        out.push(None);
        boxes_of[k] = Some((i, s));
    }
    // One pass visits every scan (each needs its ego velocity); otherwise
    // only the scans with boxes.
    let visit: Vec<(RadarScanRow, Option<ScanBoxes>)> = radar
        .scans
        .iter()
        .zip(boxes_of)
        .filter(|(_, b)| one_pass || b.is_some())
        .map(|(r, b)| (r.clone(), b))
        .collect();
    let total = visit.len();
    let job_id = Some(ctx.job_id);
    let created_us = now_us();
    let stored_ego = Arc::new(ego_by_scan(&stored));
    let mut ego_rows: Vec<EgoVelocityRow> = Vec::with_capacity(if one_pass { total } else { 0 });
    // Scans with boxes before the first accepted ego estimate: they take
    // the next accepted one, so they are done after the pass.
    let mut deferred: Vec<(RadarScanRow, ScanBoxes)> = Vec::new();
    let mut prior: Option<(f64, f64)> = None;
    let mut states: Vec<DopplerThread> = (0..THREADS)
        .map(|_| DopplerThread {
            ego: None,
            vehicle: None,
        })
        .collect();
    let mut done = 0usize;
    let (mut read_s, mut compute_s) = (0f64, 0f64);
    let mut visit = visit.into_iter().peekable();
    while visit.peek().is_some() {
        let chunk: Vec<_> = visit.by_ref().take(CHUNK_SCANS).collect();
        let what = if one_pass {
            "ego velocity and per-vehicle Doppler"
        } else {
            "per-vehicle Doppler"
        };
        ctx.step(
            0.05 + 0.75 * done as f64 / total.max(1) as f64,
            &format!("{what}: scan {done} of {total}"),
        )
        .await?;
        done += chunk.len();
        let t = Instant::now();
        let items = read_chunk(&ctx.store, chunk).await?;
        read_s += t.elapsed().as_secs_f64();
        let t = Instant::now();
        let stored_ego = stored_ego.clone();
        let (st, pr, rows, res, def) = run_blocking(move || {
            let mut st = states;
            let mut prior = prior;
            let mut rows = Vec::new();
            let mut deferred = Vec::new();
            if !one_pass {
                let res = process_chunk(
                    items,
                    offset_m,
                    &mut st,
                    &|t: &mut DopplerThread, row, scan, sb: Option<ScanBoxes>| {
                        let sb = sb.expect("only scans with boxes are visited");
                        let ego = stored_ego.get(&row.timestamp_us).copied();
                        estimate_boxes(&mut t.vehicle, vparams, &scan, ego, sb)
                    },
                )?;
                return Ok((st, prior, rows, res, deferred));
            }
            // Decode and measure the pairs on the threads ...
            let measured = process_chunk(
                items,
                offset_m,
                &mut st,
                &|t: &mut DopplerThread, row: &RadarScanRow, scan, sb| {
                    let est = planned(&mut t.ego, &scan, |bins, res| {
                        EgoVelocityEstimator::new(eparams, bins, res)
                    })?;
                    let m = est.measure(&scan)?.to_vec();
                    Ok((row.clone(), scan, sb, m))
                },
            )?;
            // ... solve in scan order (the prior chains) ...
            let mut work = Vec::new();
            for (row, scan, sb, m) in measured {
                let e = solve_ego(&eparams, &m, prior);
                if e.accepted {
                    prior = e.velocity_mps();
                }
                rows.push(ego_row(&row, seq, &e, method, job_id, created_us));
                match (sb, prior) {
                    (Some(sb), Some(v)) => work.push((scan, v, sb)),
                    (Some(sb), None) => deferred.push((row, sb)),
                    (None, _) => {}
                }
            }
            // ... then the boxes on the threads.
            let res = inputs::parallel_map(work, &mut st, &|t: &mut DopplerThread,
                                                            (scan, v, sb): (
                RadarScan,
                (f64, f64),
                ScanBoxes,
            )| {
                estimate_boxes(&mut t.vehicle, vparams, &scan, Some(v), sb)
            })?;
            Ok((st, prior, rows, res, deferred))
        })
        .await?;
        compute_s += t.elapsed().as_secs_f64();
        states = st;
        prior = pr;
        ego_rows.extend(rows);
        deferred.extend(def);
        for (i, s) in res {
            out[i] = Some(s);
        }
    }
    let ego_rows = if one_pass {
        ctx.step(0.8, "storing ego velocities").await?;
        let mut tx = ctx
            .store
            .pool
            .begin()
            .await
            .map_err(radlab_store::Error::from)?;
        ego::replace_ego_velocities(&mut tx, seq, &ego_rows).await?;
        tx.commit().await.map_err(radlab_store::Error::from)?;
        ego_rows
    } else {
        stored
    };
    let ego_of = ego_by_scan(&ego_rows);
    if !deferred.is_empty() {
        let items = read_chunk(&ctx.store, deferred).await?;
        let ego_of = Arc::new(ego_of.clone());
        let (st, res) = run_blocking(move || {
            let mut st = states;
            let r = process_chunk(
                items,
                offset_m,
                &mut st,
                &|t: &mut DopplerThread, row, scan, sb| {
                    let ego = ego_of.get(&row.timestamp_us).copied();
                    estimate_boxes(&mut t.vehicle, vparams, &scan, ego, sb)
                },
            )?;
            Ok((st, r))
        })
        .await?;
        drop(st);
        for (i, s) in res {
            out[i] = Some(s);
        }
    }
    let provenance = provenance_of(&ego_rows)?;
    if one_pass && let Some(done) = ctx.reusable(seq, &provenance).await? {
        return Ok(done);
    }
    let scans: Vec<LabelScan> = out
        .into_iter()
        .map(|s| {
            let mut s = s.expect("every scan filled");
            s.ego = ego_of
                .get(&s.timestamp_us)
                .map(|&(vx, vy)| EgoVelocity { vx, vy });
            s
        })
        .collect();
    let (mut estimated, mut boxes) = (0usize, 0usize);
    for b in scans.iter().flat_map(|s| &s.boxes) {
        boxes += 1;
        if b.doppler.as_ref().is_some_and(|d| d.v_long.is_some()) {
            estimated += 1;
        }
    }
    let out = Output {
        sequence_id: seq,
        frame: LabelFrame::Radar,
        provenance: &provenance,
    };
    let t = Instant::now();
    let mut result = ctx.write_version(job, out, &scans, 0.85).await?;
    let write_s = t.elapsed().as_secs_f64();
    result["doppler_estimated"] = json!(estimated);
    result["doppler_rejected"] = json!(boxes - estimated);
    result["input_version"] = json!(version);
    result["buffer_m"] = json!(vparams.buffer_m);
    result["vehicle_method"] = json!(vparams.method.as_str());
    result["ego_estimated_in_pass"] = json!(one_pass);
    // Where the stage's wall time went (s): reading and checking the scan
    // files, decoding and estimating on the blocking threads, writing the
    // version.
    result["timing_s"] = json!({
        "total": t_stage.elapsed().as_secs_f64(),
        "read": read_s,
        "compute": compute_s,
        "write": write_s,
    });
    Ok(result)
}

/// Radar tracking of a radar box version (params.boxes, else the run's
/// doppler output) with the birth-velocity prior params.prior (default
/// `doppler`): writes a `radar-tracks` version.
pub async fn run_track_radar(
    ctx: &JobContext,
    job: &jobs::Job,
    p: TrackRadarParams,
) -> Result<Value> {
    {
        let prior = p.prior.0;
        let (version, seq) = radar_input(
            ctx,
            job,
            p.boxes,
            "boxes",
            StageName::Doppler,
            "radar tracking",
        )
        .await?;
        let provenance = Provenance::of(&p, vec![version]);
        if let Some(done) = ctx.reusable(seq, &provenance).await? {
            return Ok(done);
        }
        ctx.step(0.0, &format!("loading label version {version}"))
            .await?;
        let doc = labels::load_document(ctx.pool(), version, None).await?;
        let boxes = || doc.scans.iter().flat_map(|s| &s.boxes);
        match prior {
            BirthPrior::Doppler | BirthPrior::DopplerMeasurement
                if !boxes().any(|b| b.doppler.is_some()) =>
            {
                return Err(Error::params(
                    "params.prior",
                    format!(
                        "prior {prior} needs Doppler estimates, and no box of label version {version} has one: \
                         run `radlab doppler {version}` (the doppler job) first, or use prior zero"
                    ),
                ));
            }
            BirthPrior::GroundTruth if !boxes().any(|b| b.vx.is_some() && b.vy.is_some()) => {
                return Err(Error::params(
                    "params.prior",
                    format!(
                        "prior groundtruth uses the boxes' own vx/vy, and no box of label version {version} has them"
                    ),
                ));
            }
            _ => {}
        }
        let poses = inputs::pose_track(ctx.pool(), seq, "radar").await?;
        ctx.step(
            0.1,
            &format!("tracking {} scans, prior {}", doc.scans.len(), prior),
        )
        .await?;
        let scans = ctx
            .blocking(move || {
                Ok(track_radar(
                    &doc.scans,
                    &poses,
                    prior,
                    &radar_tracker_config(),
                )?)
            })
            .await?;
        let tracks: std::collections::BTreeSet<&str> = scans
            .iter()
            .flat_map(|s| &s.boxes)
            .filter_map(|b| b.track_id.as_deref())
            .collect();
        let num_tracks = tracks.len();
        let out = Output {
            sequence_id: seq,
            frame: LabelFrame::Radar,
            provenance: &provenance,
        };
        let mut result = ctx.write_version(job, out, &scans, 0.8).await?;
        result["prior"] = json!(prior.as_str());
        result["tracks"] = json!(num_tracks);
        result["input_version"] = json!(version);
        Ok(result)
    }
}
