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

use radlab_core::boreas::{PoseTrack, RadarDecodeOptions, RadarScan, decode_radar_png};
use radlab_core::doppler::{
    BETA_DEFAULT_S, EgoParams, EgoVelocityEstimator, PairMeasurement, SectorMethod,
    UndistortOptions, VehicleDopplerEstimator, VehicleParams, ego::solve_ego, undistort,
};
use radlab_core::labels::{DopplerEstimate, EgoVelocity, LabelFrame, LabelScan};
use radlab_core::tracking::radar::{BirthPrior, radar_tracker_config, track_radar};
use radlab_store::ego::{self, EgoVelocityRow};
use radlab_store::sequences::{self, RadarScanRow};
use radlab_store::{Store, jobs, labels, now_us};
use serde_json::{Value, json};

use crate::label_stages::{sequence_of, write_version};
use crate::runner::{JobContext, run_blocking};
use crate::stages::{StageFuture, input_version, params_object};
use crate::{Error, Result};

/// Scans read and processed per chunk (bounded memory: one chunk of PNGs).
pub const CHUNK_SCANS: usize = 16;
/// Blocking threads per chunk.
pub const THREADS: usize = 2;

/// How the per-pair measurements are formed (see `EgoParams`).
///
/// The default is [`EgoMethod::AveragedPairs`]: srd's preprocessing,
/// correlation, RANSAC and IRLS, with consecutive pair measurements
/// averaged, which cancels the geometric lag of extended targets at grazing
/// incidence. On a simulated 8 s highway drive (seed 3) it gave a median
/// error of 0.095 m/s against 0.98 m/s for srd as published (README,
/// "Doppler").
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EgoMethod {
    /// srd as published.
    Published,
    /// srd with consecutive pairs averaged (not in srd; the default).
    AveragedPairs,
}

impl EgoMethod {
    pub fn parse(s: &str) -> Option<EgoMethod> {
        match s {
            "published" => Some(EgoMethod::Published),
            "averaged-pairs" => Some(EgoMethod::AveragedPairs),
            _ => None,
        }
    }
    pub fn as_str(self) -> &'static str {
        match self {
            EgoMethod::Published => "published",
            EgoMethod::AveragedPairs => "averaged-pairs",
        }
    }
    fn params(self, beta_s: f64) -> EgoParams {
        let mut p = EgoParams::published(beta_s);
        p.average_adjacent_pairs = self == EgoMethod::AveragedPairs;
        p
    }
}

/// An optional string parameter `params.<key>` parsed by `parse` (`None`
/// when absent or null); `choices` is named in the error.
fn choice_param<T>(
    params: &Value,
    key: &str,
    choices: &str,
    parse: impl Fn(&str) -> Option<T>,
) -> Result<Option<T>> {
    match params.get(key) {
        None | Some(Value::Null) => Ok(None),
        Some(Value::String(s)) => parse(s).map(Some).ok_or_else(|| {
            Error::params(
                format!("params.{key}"),
                format!("must be {choices}, got {s:?}"),
            )
        }),
        Some(other) => Err(Error::params(
            format!("params.{key}"),
            format!("must be a string, got {other}"),
        )),
    }
}

fn method_param(params: &Value) -> Result<EgoMethod> {
    Ok(choice_param(
        params,
        "method",
        "\"published\" or \"averaged-pairs\"",
        EgoMethod::parse,
    )?
    .unwrap_or(EgoMethod::AveragedPairs))
}

pub fn validate_ego(params: &Value) -> Result<()> {
    params_object(params, &["stage", "method"])?;
    method_param(params).map(|_| ())
}

/// `params.buffer_m`: the sector buffer of the per-vehicle estimator, m
/// (the paper's 1 m by default; 0..=5).
fn buffer_param(params: &Value) -> Result<f64> {
    match params.get("buffer_m") {
        None | Some(Value::Null) => Ok(VehicleParams::paper(BETA_DEFAULT_S).buffer_m),
        Some(v) => match v.as_f64() {
            Some(b) if b.is_finite() && (0.0..=5.0).contains(&b) => Ok(b),
            _ => Err(Error::params(
                "params.buffer_m",
                format!("must be a number of metres in [0, 5], got {v}"),
            )),
        },
    }
}

/// `params.vehicle_method`: the per-vehicle sector, `"recentred"` (the
/// default, issue 18) or `"paper"` (the paper's fixed sector).
fn vehicle_method_param(params: &Value) -> Result<SectorMethod> {
    Ok(choice_param(
        params,
        "vehicle_method",
        "\"recentred\" or \"paper\"",
        SectorMethod::parse,
    )?
    .unwrap_or(SectorMethod::Recentred))
}

pub fn validate_doppler(params: &Value) -> Result<()> {
    let obj = params_object(
        params,
        &["stage", "version", "method", "buffer_m", "vehicle_method"],
    )?;
    buffer_param(params)?;
    vehicle_method_param(params)?;
    if let Some(v) = obj.get("version").filter(|v| !v.is_null())
        && v.as_i64().is_none()
    {
        return Err(Error::params(
            "params.version",
            format!("must be a label version id, got {v}"),
        ));
    }
    method_param(params).map(|_| ())
}

struct SeqRadar {
    scans: Vec<RadarScanRow>,
    beta_s: f64,
    offset_m: f64,
}

async fn seq_radar(store: &Store, seq: i64) -> Result<SeqRadar> {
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

/// One scan of a chunk: its row, its file's path and bytes, and the
/// stage's per-scan input.
struct Item<X> {
    row: RadarScanRow,
    rel_path: String,
    bytes: Vec<u8>,
    extra: X,
}

/// Read the files of `rows` (each checked against its ingest hash).
async fn read_chunk<X>(store: &Store, rows: Vec<(RadarScanRow, X)>) -> Result<Vec<Item<X>>> {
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

/// Decode every item and run `f` on it, item k on thread k mod
/// `states.len()`, each thread with its own state; results in item order.
fn process_chunk<S, X, T, F>(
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
    let n = items.len();
    let threads = states.len().max(1);
    let mut buckets: Vec<Vec<(usize, Item<X>)>> = (0..threads).map(|_| Vec::new()).collect();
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
                        let opts = RadarDecodeOptions {
                            resolution_m: Some(it.row.resolution_m),
                            range_offset_m: offset_m,
                        };
                        let scan = decode_radar_png(&it.bytes, &it.rel_path, &opts)?;
                        drop(it.bytes);
                        out.push((k, f(st, &it.row, scan, it.extra)?));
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
    let params = method.params(radar.beta_s);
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
            out.push(EgoVelocityRow {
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
            });
        }
    }
    on_progress(total, total);
    Ok(out)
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

pub fn run_ego<'a>(ctx: &'a JobContext, job: &'a jobs::Job) -> StageFuture<'a> {
    Box::pin(async move {
        let seq = sequence_of(job)?;
        let method = method_param(&job.params_value())?;
        let rows = compute_and_store_ego(&ctx.store, Some(ctx), seq, method, &|_, _| {}).await?;
        let mut out = ego_summary(&rows);
        out["method"] = json!(method.as_str());
        out["sequence_id"] = json!(seq);
        Ok(out)
    })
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
    params: &Value,
    key: &str,
    input_stage: &str,
    what: &str,
) -> Result<(i64, i64)> {
    let field = format!("params.{key}");
    let version = match params.get(key).and_then(Value::as_i64) {
        Some(v) => v,
        None => input_version(ctx, job, input_stage).await?,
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

/// A scan of the doppler stage: its index in the version, its boxes, the
/// ego velocity to correct it with.
type ScanWork = (usize, LabelScan, Option<(f64, f64)>);

/// The per-vehicle Doppler stage over radar box version `version`: every
/// box gets `doppler` (v_long or null with the pair counts), every scan its
/// `ego`. Ego velocities come from the store (computed first when the
/// sequence has none).
pub fn run_doppler<'a>(ctx: &'a JobContext, job: &'a jobs::Job) -> StageFuture<'a> {
    Box::pin(async move {
        let params = job.params_value();
        let (version, seq) = radar_input(
            ctx,
            job,
            &params,
            "version",
            "transfer",
            "the doppler stage",
        )
        .await?;
        let method = method_param(&params)?;
        ctx.step(0.0, &format!("loading label version {version}"))
            .await?;
        let doc = labels::load_document(ctx.pool(), version, None).await?;
        let (mut stored, _) = ego::list_ego_velocities(ctx.pool(), seq, 0, i64::MAX).await?;
        if stored.is_empty() {
            stored = compute_and_store_ego(&ctx.store, Some(ctx), seq, method, &|_, _| {}).await?;
        }
        let ego_of = ego_by_scan(&stored);
        let radar = seq_radar(&ctx.store, seq).await?;
        let by_ts: HashMap<i64, &RadarScanRow> =
            radar.scans.iter().map(|r| (r.timestamp_us, r)).collect();
        let beta_s = radar.beta_s;
        let vparams = VehicleParams {
            buffer_m: buffer_param(&params)?,
            ..VehicleParams::of_method(vehicle_method_param(&params)?, beta_s)
        };
        let mut work: Vec<(RadarScanRow, ScanWork)> = Vec::new();
        let mut out: Vec<Option<LabelScan>> = Vec::with_capacity(doc.scans.len());
        for (i, mut s) in doc.scans.into_iter().enumerate() {
            let ego = ego_of.get(&s.timestamp_us).copied();
            s.ego = ego.map(|(vx, vy)| EgoVelocity { vx, vy });
            if s.boxes.is_empty() {
                out.push(Some(s));
                continue;
            }
            let row = by_ts.get(&s.timestamp_us).ok_or_else(|| {
                Error::input(
                    format!("label version {version}"),
                    format!(
                        "scan timestamp_us {} is not a radar scan of sequence {seq}",
                        s.timestamp_us
                    ),
                )
            })?;
            out.push(None);
            work.push(((*row).clone(), (i, s, ego)));
        }
        let total = work.len();
        let estimate = Arc::new(
            move |st: &mut Planned<VehicleDopplerEstimator>,
                  _row: &RadarScanRow,
                  scan: RadarScan,
                  (i, mut s, ego): ScanWork|
                  -> Result<(usize, LabelScan)> {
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
                let corrected = undistort(&scan, vx, vy, &UndistortOptions::doppler_only(beta_s))?;
                let est = planned(st, &corrected, |bins, res| {
                    VehicleDopplerEstimator::new(vparams, bins, res)
                })?;
                est.prepare(&corrected)?;
                for b in &mut s.boxes {
                    b.doppler = Some(est.estimate_box(&corrected, b)?.to_label());
                }
                Ok((i, s))
            },
        );
        let mut states: Vec<Planned<VehicleDopplerEstimator>> =
            (0..THREADS).map(|_| None).collect();
        let mut done = 0usize;
        let mut work = work.into_iter().peekable();
        while work.peek().is_some() {
            let chunk: Vec<_> = work.by_ref().take(CHUNK_SCANS).collect();
            ctx.step(
                0.05 + 0.75 * done as f64 / total.max(1) as f64,
                &format!("per-vehicle Doppler: scan {done} of {total}"),
            )
            .await?;
            done += chunk.len();
            let items = read_chunk(&ctx.store, chunk).await?;
            let f = estimate.clone();
            let offset_m = radar.offset_m;
            let (st, res) = run_blocking(move || {
                let mut st = states;
                let r = process_chunk(items, offset_m, &mut st, &*f)?;
                Ok((st, r))
            })
            .await?;
            states = st;
            for (i, s) in res {
                out[i] = Some(s);
            }
        }
        let scans: Vec<LabelScan> = out
            .into_iter()
            .map(|s| s.expect("every scan filled"))
            .collect();
        let (mut estimated, mut boxes) = (0usize, 0usize);
        for b in scans.iter().flat_map(|s| &s.boxes) {
            boxes += 1;
            if b.doppler.as_ref().is_some_and(|d| d.v_long.is_some()) {
                estimated += 1;
            }
        }
        let mut result = write_version(
            ctx,
            job,
            seq,
            "radar",
            LabelFrame::Radar,
            &[version],
            &scans,
            0.8,
        )
        .await?;
        result["doppler_estimated"] = json!(estimated);
        result["doppler_rejected"] = json!(boxes - estimated);
        result["input_version"] = json!(version);
        result["buffer_m"] = json!(vparams.buffer_m);
        result["vehicle_method"] = json!(vparams.method.as_str());
        Ok(result)
    })
}

fn prior_param(params: &Value) -> Result<BirthPrior> {
    Ok(choice_param(
        params,
        "prior",
        "\"zero\", \"doppler\", \"groundtruth\" or \"doppler-measurement\"",
        BirthPrior::parse,
    )?
    .unwrap_or(BirthPrior::Doppler))
}

pub fn validate_track_radar(params: &Value) -> Result<()> {
    let obj = params_object(params, &["stage", "boxes", "prior"])?;
    if let Some(v) = obj.get("boxes").filter(|v| !v.is_null())
        && v.as_i64().is_none()
    {
        return Err(Error::params(
            "params.boxes",
            format!("must be a label version id, got {v}"),
        ));
    }
    prior_param(params).map(|_| ())
}

/// Radar tracking of a radar box version (params.boxes, else the run's
/// doppler output) with the birth-velocity prior params.prior (default
/// `doppler`): writes a `radar-tracks` version.
pub fn run_track_radar<'a>(ctx: &'a JobContext, job: &'a jobs::Job) -> StageFuture<'a> {
    Box::pin(async move {
        let params = job.params_value();
        let prior = prior_param(&params)?;
        let (version, seq) =
            radar_input(ctx, job, &params, "boxes", "doppler", "radar tracking").await?;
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
        let samples = sequences::load_poses(ctx.pool(), seq, "radar").await?;
        if samples.is_empty() {
            return Err(Error::input(
                format!("sequence {seq}"),
                "has no radar poses",
            ));
        }
        let poses = PoseTrack::new(samples, &format!("sequence {seq} radar poses"))?;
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
        let mut result = write_version(
            ctx,
            job,
            seq,
            "radar-tracks",
            LabelFrame::Radar,
            &[version],
            &scans,
            0.8,
        )
        .await?;
        result["prior"] = json!(prior.as_str());
        result["tracks"] = json!(num_tracks);
        result["input_version"] = json!(version);
        Ok(result)
    })
}
