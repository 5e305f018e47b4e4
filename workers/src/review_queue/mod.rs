//! The `review-queue` job: the ranked places where a label version is most
//! likely wrong or missing ([`radlab_core::queue`]), stored per version.
//!
//! On a radar version the sequence's radar scans are streamed in chunks of
//! [`CHUNK_SCANS`] (decoded on [`THREADS`] blocking threads, then pushed
//! through the radar-only proposal finder in scan order, which keeps only
//! the returns of the scans its background window needs), so memory stays
//! bounded on any drive. A second pass over the scans with proposals
//! gives each proposed box its per-vehicle Doppler speed. Label risks are computed on every version from
//! its boxes and the version frame's poses; the support kinds
//! ([`support`]) read the nearest lidar sweep of every box, the
//! sequence's detector views and, when given, a version of predictions.
//! The queue replaces the version's previous one in one transaction.

pub mod support;

use std::collections::{BTreeMap, HashMap};
use std::sync::Arc;
use std::time::Instant;

use radlab_core::annotate::POSE_EXTRAPOLATION_US;
use radlab_core::boreas::RadarScan;
use radlab_core::doppler::{VehicleDopplerEstimator, VehicleParams};
use radlab_core::labels::DopplerEstimate;
use radlab_core::labels::{LabelBox, LabelFrame};
use radlab_core::queue::proposals::{Candidate, Proposal, ProposalFinder, ScanInput, persist};
use radlab_core::queue::risks::label_risks;
use radlab_core::queue::{self, QueueItem};
use radlab_core::transfer::sensor_pose_at;
use radlab_store::sequences::RadarScanRow;
use radlab_store::{Store, jobs, labels, now_us};
use serde_json::{Value, json};

use crate::context::{JobContext, run_blocking};
use crate::inputs::{pose_track, process_chunk, read_chunk, seq_radar};
use crate::params::{ReviewQueueParams, StageName};
use crate::{Error, Result};

/// Scans read and decoded per chunk.
pub const CHUNK_SCANS: usize = 16;
/// Decoding threads per chunk.
pub const THREADS: usize = 2;

/// What one computation found.
#[derive(Debug, Clone)]
pub struct QueueSummary {
    pub label_version_id: i64,
    pub scans: usize,
    pub items: Vec<QueueItem>,
    /// Seconds spent on the radar scans (read, decode, proposals).
    pub radar_seconds: f64,
    /// Seconds spent on the support kinds (sweeps, detections).
    pub support_seconds: f64,
    pub support: support::SupportStats,
}

impl QueueSummary {
    pub fn to_json(&self) -> Value {
        let mut by_kind: BTreeMap<&str, usize> = BTreeMap::new();
        for it in &self.items {
            *by_kind.entry(it.kind.as_str()).or_default() += 1;
        }
        json!({
            "label_version_id": self.label_version_id,
            "scans": self.scans,
            "items": self.items.len(),
            "by_kind": by_kind,
            "radar_scans_per_s": if self.radar_seconds > 0.0 { self.scans as f64 / self.radar_seconds } else { 0.0 },
            "support": {
                "boxes": self.support.boxes,
                "sweeps": self.support.sweeps,
                "views": self.support.views,
                "seconds": self.support_seconds,
            },
        })
    }
}

async fn step(ctx: Option<&JobContext>, fraction: f64, message: &str) -> Result<()> {
    match ctx {
        Some(c) => c.step(fraction, message).await,
        None => Ok(()),
    }
}

/// Compute the queue of `version` and store it (replacing any earlier
/// queue); `p.version` is not read. `on_progress(done, total)` sees every
/// chunk of radar scans.
pub async fn compute_and_store(
    store: &Store,
    ctx: Option<&JobContext>,
    version: i64,
    p: &ReviewQueueParams,
    on_progress: &(dyn Fn(usize, usize) + Send + Sync),
) -> Result<QueueSummary> {
    let info = labels::get_label_version(&store.pool, version)
        .await
        .map_err(|e| match e {
            radlab_store::Error::NotFound { .. } => {
                Error::params("params.version", format!("no label version {version}"))
            }
            other => other.into(),
        })?;
    let seq = info.sequence_id;
    step(ctx, 0.0, &format!("loading label version {version}")).await?;
    let doc = labels::load_document(&store.pool, version, None).await?;
    let mut items: Vec<QueueItem> = Vec::new();
    let mut scans_seen = 0usize;
    let mut radar_seconds = 0.0;
    let sensor = match info.frame {
        LabelFrame::Radar => "radar",
        LabelFrame::Lidar => "lidar",
    };
    let poses = Arc::new(pose_track(&store.pool, seq, sensor).await?);
    if info.frame == LabelFrame::Radar {
        let t0 = Instant::now();
        let radar = seq_radar(store, seq).await?;
        let mut params = p.proposals;
        params.beta_s = radar.beta_s;
        let mut finder = Some(ProposalFinder::new(params, poses.clone())?);
        // Index of each scan of the version: a chunk copies only its own
        // scans' boxes (the version is kept whole for the label risks).
        let scan_of: HashMap<i64, usize> = doc
            .scans
            .iter()
            .enumerate()
            .map(|(i, s)| (s.timestamp_us, i))
            .collect();
        let total = radar.scans.len();
        let mut candidates: Vec<Candidate> = Vec::new();
        let mut states: Vec<()> = vec![(); THREADS];
        for (c, chunk) in radar.scans.chunks(CHUNK_SCANS).enumerate() {
            let done = c * CHUNK_SCANS;
            step(
                ctx,
                0.9 * done as f64 / total.max(1) as f64,
                &format!("review queue: scan {done} of {total}"),
            )
            .await?;
            on_progress(done, total);
            let work: Vec<(RadarScanRow, Vec<LabelBox>)> = chunk
                .iter()
                .map(|r| {
                    (
                        r.clone(),
                        scan_of
                            .get(&r.timestamp_us)
                            .map(|&i| doc.scans[i].boxes.clone())
                            .unwrap_or_default(),
                    )
                })
                .collect();
            let items_in = read_chunk(store, work).await?;
            let offset_m = radar.offset_m;
            let mut f = finder.take().expect("finder is put back after every chunk");
            let (st, fin, found) = run_blocking(move || {
                let mut st = states;
                let decoded: Vec<(RadarScan, Vec<LabelBox>)> = process_chunk(
                    items_in,
                    offset_m,
                    &mut st,
                    &|_: &mut (), _row: &RadarScanRow, scan: RadarScan, boxes: Vec<LabelBox>| {
                        Ok((scan, boxes))
                    },
                )?;
                let mut found = Vec::new();
                for (scan, boxes) in &decoded {
                    found.extend(f.push(ScanInput { scan, boxes })?);
                }
                Ok((st, f, found))
            })
            .await?;
            states = st;
            finder = Some(fin);
            candidates.extend(found);
            scans_seen += chunk.len();
        }
        on_progress(total, total);
        step(ctx, 0.9, "review queue: persistence of the proposals").await?;
        let f = finder.take().expect("finder");
        let poses_p = poses.clone();
        let proposals = run_blocking(move || {
            candidates.extend(f.finish());
            Ok(persist(&candidates, &poses_p, &params)?)
        })
        .await?;
        step(ctx, 0.92, "review queue: Doppler speed of the proposals").await?;
        let proposals = with_doppler(store, &radar, &poses, proposals).await?;
        items.extend(queue::proposal_items(&proposals));
        radar_seconds = t0.elapsed().as_secs_f64();
    } else {
        scans_seen = doc.scans.len();
    }
    step(ctx, 0.93, "review queue: lidar and detector support").await?;
    let t_support = Instant::now();
    let scans = Arc::new(doc.scans);
    let (found, support_stats) =
        support::support(store, seq, scans.clone(), poses.clone(), &p.support).await?;
    items.extend(found);
    if let Some(pv) = p.predictions {
        items.extend(
            support::predictions(store, version, seq, info.frame, &scans, pv, &p.support).await?,
        );
    }
    let support_seconds = t_support.elapsed().as_secs_f64();
    step(ctx, 0.95, "review queue: label risks").await?;
    let risk_params = p.risks;
    let poses_r = poses.clone();
    let risks = run_blocking(move || Ok(label_risks(&scans, &poses_r, &risk_params)?)).await?;
    items.extend(risks);
    queue::rank(&mut items);
    step(ctx, 0.97, "storing the review queue").await?;
    let mut tx = store
        .pool
        .begin()
        .await
        .map_err(radlab_store::Error::from)?;
    radlab_store::queue::replace_queue(
        &mut tx,
        version,
        ctx.map(|c| c.job_id),
        scans_seen,
        &items,
        now_us(),
    )
    .await?;
    tx.commit().await.map_err(radlab_store::Error::from)?;
    Ok(QueueSummary {
        label_version_id: version,
        scans: scans_seen,
        items,
        radar_seconds,
        support_seconds,
        support: support_stats,
    })
}

/// A scan of the Doppler pass: its proposals' indices and boxes, and the
/// ego velocity (radar frame, m/s) to correct it with.
type DopplerWork = (Vec<usize>, Vec<LabelBox>, (f64, f64));

/// The per-vehicle Doppler speed (`doppler`, the recentred estimator) of
/// every proposal: a second pass over the scans that have proposals, each
/// corrected for the ego's Doppler shift with the scan's stored estimate
/// (ego-doppler job) or, without one, the radar pose's velocity.
async fn with_doppler(
    store: &Store,
    radar: &crate::inputs::SeqRadar,
    poses: &Arc<radlab_core::boreas::PoseTrack>,
    mut proposals: Vec<Proposal>,
) -> Result<Vec<Proposal>> {
    let mut by_ts: BTreeMap<i64, Vec<usize>> = BTreeMap::new();
    for (i, p) in proposals.iter().enumerate() {
        by_ts.entry(p.scan_timestamp_us).or_default().push(i);
    }
    // The stored ego estimates, read once.
    let (rows, _) = radlab_store::ego::list_ego_velocities(
        &store.pool,
        radar.scans[0].sequence_id,
        0,
        i64::MAX,
    )
    .await?;
    let stored: HashMap<i64, (f64, f64)> = rows
        .into_iter()
        .filter_map(|r| Some((r.radar_scan_id, r.vx_mps.zip(r.vy_mps)?)))
        .collect();
    let mut work: Vec<(RadarScanRow, DopplerWork)> = Vec::new();
    for row in radar
        .scans
        .iter()
        .filter(|r| by_ts.contains_key(&r.timestamp_us))
    {
        let idx = by_ts[&row.timestamp_us].clone();
        let boxes = idx.iter().map(|&i| proposals[i].label.clone()).collect();
        let ego = match stored.get(&row.id) {
            Some(&v) => v,
            None => {
                let s = sensor_pose_at(poses, row.timestamp_us, POSE_EXTRAPOLATION_US)?;
                let v = s.T_enu_sensor.rotation.inverse() * s.v_enu_mps;
                (v.x, v.y)
            }
        };
        work.push((row.clone(), (idx, boxes, ego)));
    }
    let beta_s = radar.beta_s;
    let vparams = VehicleParams::recentred(beta_s);
    let mut states: Vec<Option<VehicleDopplerEstimator>> = (0..THREADS).map(|_| None).collect();
    let mut work = work.into_iter().peekable();
    while work.peek().is_some() {
        let chunk: Vec<_> = work.by_ref().take(CHUNK_SCANS).collect();
        let items_in = read_chunk(store, chunk).await?;
        let offset_m = radar.offset_m;
        let (st, res) = run_blocking(move || {
            let mut st = states;
            let r = process_chunk(items_in, offset_m, &mut st, &|est: &mut Option<
                VehicleDopplerEstimator,
            >,
                                                                 _row: &RadarScanRow,
                                                                 scan: RadarScan,
                                                                 (idx, boxes, (vx, vy)): (
                Vec<usize>,
                Vec<LabelBox>,
                (f64, f64),
            )|
             -> Result<
                Vec<(usize, DopplerEstimate)>,
            > {
                // The raw scan with the ego velocity: only the proposals'
                // sector rows are corrected and filtered (the same
                // estimates as on the whole corrected scan).
                if est.is_none() {
                    *est = Some(VehicleDopplerEstimator::new(
                        vparams,
                        scan.num_bins,
                        scan.resolution_m,
                    )?);
                }
                let e = est.as_mut().expect("set above");
                e.prepare_raw(&scan, vx, vy)?;
                let mut out = Vec::with_capacity(idx.len());
                for (i, b) in idx.into_iter().zip(&boxes) {
                    out.push((i, e.estimate_box(&scan, b)?.to_label()));
                }
                Ok(out)
            })?;
            Ok((st, r))
        })
        .await?;
        states = st;
        for (i, d) in res.into_iter().flatten() {
            proposals[i].label.doppler = Some(d);
        }
    }
    Ok(proposals)
}

/// The job.
pub async fn run(ctx: &JobContext, job: &jobs::Job, p: ReviewQueueParams) -> Result<Value> {
    let version = match p.version {
        Some(v) => v,
        None => ctx.input_version(job, StageName::Doppler).await?,
    };
    let s = compute_and_store(&ctx.store, Some(ctx), version, &p, &|_, _| {}).await?;
    Ok(s.to_json())
}
