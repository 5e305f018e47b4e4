//! `clone-version`: copy a label version into a new `manual` child version
//! that a reviewer can then edit (params `{version, chunk_scans?}`).
//!
//! The copy is written in chunks of `chunk_scans` scans, one short
//! transaction each, with a progress step (cancel / lease check) before
//! every chunk; the new version stays `building` (invisible) until the
//! runner publishes it with the job's success. As the `review-copy` stage
//! of a label run (no `version` given) it copies the sequence's newest
//! non-manual version.

use radlab_store::labels::{self, VersionKind};
use radlab_store::now_us;
use serde_json::{Value, json};

use crate::context::JobContext;
use crate::params::{CloneParams, JobSpec as _};
use crate::{Error, Result};

pub async fn run(ctx: &JobContext, job: &radlab_store::jobs::Job, p: CloneParams) -> Result<Value> {
    {
        let chunk = p.chunk_scans as usize;
        let source_id = match p.version {
            Some(v) => v,
            None => {
                let seq = job.sequence_id.ok_or_else(|| {
                    Error::params("sequence_id", "review-copy needs the run's sequence")
                })?;
                let versions = labels::list_label_versions(ctx.pool(), seq).await?;
                versions
                    .iter()
                    .rev()
                    .find(|v| v.kind != VersionKind::Manual)
                    .or(versions.last())
                    .map(|v| v.id)
                    .ok_or_else(|| {
                        Error::input(format!("sequence {seq}"), "has no label version to copy")
                    })?
            }
        };
        let source = labels::get_label_version(ctx.pool(), source_id)
            .await
            .map_err(|e| match e {
                radlab_store::Error::NotFound { .. } => Error::params(
                    "params.version",
                    format!("label version {source_id} does not exist"),
                ),
                other => other.into(),
            })?;
        if let Some(seq) = job.sequence_id
            && seq != source.sequence_id
        {
            return Err(Error::params(
                "params.version",
                format!(
                    "label version {source_id} belongs to sequence {}, the job to sequence {seq}",
                    source.sequence_id
                ),
            ));
        }
        let scans = {
            let mut conn = ctx
                .pool()
                .acquire()
                .await
                .map_err(radlab_store::Error::from)?;
            labels::scan_timestamps(&mut conn, source_id).await?
        };
        let creator = format!("job {}", job.id);
        let new_id = ctx
            .begin_version(&labels::NewLabelVersion {
                sequence_id: source.sequence_id,
                kind: VersionKind::Manual,
                frame: source.frame,
                parents: &[source_id],
                job_id: Some(job.id),
                params: json!({"cloned_from": source_id, "job_kind": CloneParams::KIND, "config": {"chunk_scans": p.chunk_scans}}),
                creator: &creator,
                created_us: now_us(),
            })
            .await?;
        let n_chunks = scans.len().div_ceil(chunk);
        let mut boxes = 0u64;
        for (i, c) in scans.chunks(chunk).enumerate() {
            ctx.step(
                i as f64 / n_chunks.max(1) as f64,
                &format!("copying chunk {} of {n_chunks}", i + 1),
            )
            .await?;
            let (first, last) = (c[0], c[c.len() - 1]);
            let mut tx = ctx
                .pool()
                .begin_with(radlab_store::Backend::of_pool(ctx.pool()).begin_write_sql())
                .await
                .map_err(radlab_store::Error::from)?;
            boxes += labels::copy_scans(&mut tx, source_id, new_id, first, last).await?;
            tx.commit().await.map_err(radlab_store::Error::from)?;
        }
        ctx.step(1.0, &format!("copied {n_chunks} chunks")).await?;
        Ok(json!({
            "label_version_id": new_id,
            "source_version": source_id,
            "num_scans": scans.len(),
            "num_boxes": boxes,
        }))
    }
}
