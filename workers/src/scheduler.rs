//! The schedule ticker every worker runs: fires due cron schedules and
//! "relabel on new detections" schedules by enqueueing label runs.
//!
//! Each tick reads the schedules; for a cron schedule the occurrence due is
//! the latest one after its cursor and not after now (missed occurrences
//! while no worker ran collapse into one fire). Firing inserts the
//! (schedule, fire key) row and the runs in one transaction: the primary
//! key makes a second worker's attempt a no-op, so an occurrence fires once
//! whatever the number of workers.

use std::str::FromStr as _;
use std::time::Duration;

use chrono::{DateTime, Utc};
use croner::Cron;
use radlab_store::{Store, now_us, runs, schedules};
use tokio::sync::watch;

use crate::stages::plan_run;
use crate::{Error, Result};

/// Parse a cron expression (croner: 5 fields, or 6 with seconds first; UTC).
pub fn parse_cron(expr: &str) -> Result<Cron> {
    Cron::from_str(expr).map_err(|e| Error::params("cron", format!("{expr:?}: {e}")))
}

/// The latest occurrence of `cron` in `(after_us, now_us]`, if any.
pub fn due_occurrence(cron: &Cron, after_us: i64, now_us: i64) -> Result<Option<i64>> {
    let to_dt = |us: i64| {
        DateTime::<Utc>::from_timestamp_micros(us)
            .ok_or_else(|| Error::Internal(format!("time {us} us out of range")))
    };
    let mut t = to_dt(after_us)?;
    let mut due = None;
    // Bounded: at most this many missed occurrences are skipped per tick.
    for _ in 0..100_000 {
        let next = match cron.find_next_occurrence(&t, false) {
            Ok(n) => n,
            Err(_) => break,
        };
        let next_us = next.timestamp_micros();
        if next_us > now_us {
            break;
        }
        due = Some(next_us);
        t = next;
    }
    Ok(due)
}

/// Tick until `shutdown` turns true.
pub async fn run_scheduler(
    store: Store,
    worker: String,
    tick: Duration,
    mut shutdown: watch::Receiver<bool>,
) {
    loop {
        if *shutdown.borrow() {
            return;
        }
        if let Err(e) = tick_once(&store, &worker).await {
            tracing::warn!("scheduler tick failed: {e}");
        }
        tokio::select! {
            _ = tokio::time::sleep(tick) => {}
            _ = shutdown.changed() => {}
        }
    }
}

/// One pass over the schedules; returns the number of fires this worker made.
pub async fn tick_once(store: &Store, worker: &str) -> Result<usize> {
    let mut fired = 0;
    let now = now_us();
    for s in schedules::list_schedules(&store.pool).await? {
        if let Some(expr) = &s.cron {
            let cron = match parse_cron(expr) {
                Ok(c) => c,
                Err(e) => {
                    tracing::warn!("schedule {}: {e}", s.id);
                    continue;
                }
            };
            if let Some(fire_us) = due_occurrence(&cron, s.cursor_us, now)? {
                let key = format!("cron:{fire_us}");
                if fire(
                    store,
                    worker,
                    &s,
                    &key,
                    fire_us,
                    &s.sequences,
                    Some(fire_us),
                    None,
                )
                .await?
                {
                    fired += 1;
                }
            }
        }
        if s.on_new_detections {
            for (event, seq, _set) in
                schedules::detection_events_after(&store.pool, s.detections_cursor).await?
            {
                if !s.sequences.is_empty() && !s.sequences.contains(&seq) {
                    schedules::advance_detections_cursor(&store.pool, s.id, event).await?;
                    continue;
                }
                let key = format!("detections:{event}");
                if fire(store, worker, &s, &key, now, &[seq], None, Some(event)).await? {
                    fired += 1;
                }
            }
        }
    }
    Ok(fired)
}

#[allow(clippy::too_many_arguments)]
async fn fire(
    store: &Store,
    worker: &str,
    s: &schedules::Schedule,
    key: &str,
    fire_us: i64,
    sequences: &[i64],
    cursor_us: Option<i64>,
    detections_cursor: Option<i64>,
) -> Result<bool> {
    let mut tx = store
        .pool
        .begin()
        .await
        .map_err(radlab_store::Error::from)?;
    if !schedules::claim_fire(&mut tx, s.id, key, fire_us, worker).await? {
        return Ok(false);
    }
    let mut run_ids = Vec::new();
    for &seq in sequences {
        let plan = plan_run(
            seq,
            Some(s.stages.as_slice()),
            &s.params,
            Some(format!("schedule:{}:{key}:seq:{seq}", s.id)),
            Some(s.id),
        )?;
        match runs::create_run_in(&mut tx, &plan).await {
            Ok(id) => run_ids.push(id),
            // A sequence deleted since: skip it, fire the others.
            Err(e) => tracing::warn!("schedule {} fire {key}: sequence {seq}: {e}", s.id),
        }
    }
    schedules::finish_fire(&mut tx, s.id, key, &run_ids, cursor_us, detections_cursor).await?;
    tx.commit().await.map_err(radlab_store::Error::from)?;
    tracing::info!("schedule {} fired {key}: runs {run_ids:?}", s.id);
    Ok(true)
}
