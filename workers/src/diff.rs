//! The difference between two label versions, scan by scan: boxes added,
//! removed, and moved beyond a threshold. Boxes of a scan are matched first
//! by track id (a track id present once in both), then the rest by rotated
//! bird's-eye-view IoU with a minimum-cost assignment (cost 1 - IoU, pairs
//! below `min_iou` dropped).

use radlab_core::geometry::{BevBox, bev_iou};
use radlab_core::labels::{LabelBox, LabelScan};
use radlab_core::metrics::assignment::AssignmentSolver;
use serde::Serialize;

use crate::{Error, Result};

/// Thresholds of a diff.
#[derive(Debug, Clone, Copy)]
pub struct DiffOptions {
    /// A matched box whose centre moved more than this is `moved`, m.
    pub move_threshold_m: f64,
    /// Boxes without a common track id match only with at least this IoU.
    pub min_iou: f64,
    /// At most this many entries are listed per category (counts are full).
    pub max_listed: usize,
}

impl Default for DiffOptions {
    fn default() -> Self {
        DiffOptions {
            move_threshold_m: 0.1,
            min_iou: 0.1,
            max_listed: 1000,
        }
    }
}

/// One box present in only one version.
#[derive(Debug, Clone, Serialize)]
pub struct OneSided {
    pub timestamp_us: i64,
    #[serde(rename = "box")]
    pub b: LabelBox,
}

/// A matched pair that moved.
#[derive(Debug, Clone, Serialize)]
pub struct Moved {
    pub timestamp_us: i64,
    /// `track_id` or `iou`.
    pub matched_by: &'static str,
    pub distance_m: f64,
    pub iou: f64,
    pub from: LabelBox,
    pub to: LabelBox,
}

/// The whole diff (`a` -> `b`).
#[derive(Debug, Default, Clone, Serialize)]
pub struct VersionDiff {
    pub scans_compared: u64,
    pub num_added: u64,
    pub num_removed: u64,
    pub num_moved: u64,
    pub num_unchanged: u64,
    pub matched_by_track_id: u64,
    pub matched_by_iou: u64,
    pub added: Vec<OneSided>,
    pub removed: Vec<OneSided>,
    pub moved: Vec<Moved>,
}

fn bev(b: &LabelBox) -> BevBox {
    BevBox {
        x: b.x,
        y: b.y,
        l: b.l,
        w: b.w,
        yaw: b.yaw,
    }
}

impl VersionDiff {
    fn add(&mut self, ts: i64, b: &LabelBox, max: usize) {
        self.num_added += 1;
        if self.added.len() < max {
            self.added.push(OneSided {
                timestamp_us: ts,
                b: b.clone(),
            });
        }
    }
    fn remove(&mut self, ts: i64, b: &LabelBox, max: usize) {
        self.num_removed += 1;
        if self.removed.len() < max {
            self.removed.push(OneSided {
                timestamp_us: ts,
                b: b.clone(),
            });
        }
    }

    /// Compare one scan present in `a` (`None`: absent) and / or `b`.
    pub fn compare_scan(
        &mut self,
        ts: i64,
        a: &[LabelBox],
        b: &[LabelBox],
        opt: &DiffOptions,
        solver: &mut AssignmentSolver,
    ) -> Result<()> {
        self.scans_compared += 1;
        let mut a_used = vec![false; a.len()];
        let mut b_used = vec![false; b.len()];
        let mut pairs: Vec<(usize, usize, &'static str)> = Vec::new();
        // 1. track ids present exactly once on each side.
        for (i, ba) in a.iter().enumerate() {
            let Some(t) = &ba.track_id else { continue };
            if a.iter().filter(|x| x.track_id.as_ref() == Some(t)).count() != 1 {
                continue;
            }
            let js: Vec<usize> = (0..b.len())
                .filter(|&j| b[j].track_id.as_ref() == Some(t))
                .collect();
            if let [j] = js[..] {
                a_used[i] = true;
                b_used[j] = true;
                pairs.push((i, j, "track_id"));
            }
        }
        // 2. the rest by IoU.
        let ra: Vec<usize> = (0..a.len()).filter(|&i| !a_used[i]).collect();
        let rb: Vec<usize> = (0..b.len()).filter(|&j| !b_used[j]).collect();
        if !ra.is_empty() && !rb.is_empty() {
            let mut cost = Vec::with_capacity(ra.len() * rb.len());
            for &i in &ra {
                for &j in &rb {
                    let iou = bev_iou(&bev(&a[i]), &bev(&b[j]));
                    cost.push(if iou.is_finite() { 1.0 - iou } else { 1.0 });
                }
            }
            let assigned = solver
                .solve(&cost, ra.len(), rb.len())
                .map_err(|e| Error::Internal(format!("diff assignment at scan {ts}: {e}")))?;
            for &(r, c) in assigned {
                if 1.0 - cost[r * rb.len() + c] >= opt.min_iou {
                    a_used[ra[r]] = true;
                    b_used[rb[c]] = true;
                    pairs.push((ra[r], rb[c], "iou"));
                }
            }
        }
        for (i, j, by) in pairs {
            if by == "track_id" {
                self.matched_by_track_id += 1;
            } else {
                self.matched_by_iou += 1;
            }
            let d = (a[i].x - b[j].x).hypot(a[i].y - b[j].y);
            if d > opt.move_threshold_m {
                self.num_moved += 1;
                if self.moved.len() < opt.max_listed {
                    self.moved.push(Moved {
                        timestamp_us: ts,
                        matched_by: by,
                        distance_m: d,
                        iou: bev_iou(&bev(&a[i]), &bev(&b[j])),
                        from: a[i].clone(),
                        to: b[j].clone(),
                    });
                }
            } else {
                self.num_unchanged += 1;
            }
        }
        for (i, used) in a_used.iter().enumerate() {
            if !used {
                self.remove(ts, &a[i], opt.max_listed);
            }
        }
        for (j, used) in b_used.iter().enumerate() {
            if !used {
                self.add(ts, &b[j], opt.max_listed);
            }
        }
        Ok(())
    }
}

/// Diff two sets of scans (both sorted by timestamp).
pub fn diff_scans(a: &[LabelScan], b: &[LabelScan], opt: &DiffOptions) -> Result<VersionDiff> {
    let mut d = VersionDiff::default();
    let mut solver = AssignmentSolver::new();
    let (mut i, mut j) = (0, 0);
    while i < a.len() || j < b.len() {
        let ta = a.get(i).map(|s| s.timestamp_us);
        let tb = b.get(j).map(|s| s.timestamp_us);
        match (ta, tb) {
            (Some(x), Some(y)) if x == y => {
                d.compare_scan(x, &a[i].boxes, &b[j].boxes, opt, &mut solver)?;
                i += 1;
                j += 1;
            }
            (Some(x), Some(y)) if x < y => {
                d.compare_scan(x, &a[i].boxes, &[], opt, &mut solver)?;
                i += 1;
            }
            (Some(x), None) => {
                d.compare_scan(x, &a[i].boxes, &[], opt, &mut solver)?;
                i += 1;
            }
            (_, Some(y)) => {
                d.compare_scan(y, &[], &b[j].boxes, opt, &mut solver)?;
                j += 1;
            }
            (None, None) => break,
        }
    }
    Ok(d)
}

/// Diff two stored versions, reading both a page of scans at a time; the
/// matching runs on the blocking pool.
pub async fn diff_versions(
    pool: &radlab_store::DbPool,
    a: i64,
    b: i64,
    opt: DiffOptions,
) -> Result<VersionDiff> {
    use radlab_store::labels::ScanPager;
    use std::collections::VecDeque;
    const PAGE: usize = 512;
    let mut pa = ScanPager::new(pool.clone(), a, PAGE);
    let mut pb = ScanPager::new(pool.clone(), b, PAGE);
    let (mut qa, mut qb): (VecDeque<LabelScan>, VecDeque<LabelScan>) = Default::default();
    let (mut a_done, mut b_done) = (false, false);
    let mut total = VersionDiff::default();
    loop {
        if qa.is_empty() && !a_done {
            let p = pa.next_page().await?;
            a_done = p.is_empty();
            qa.extend(p);
        }
        if qb.is_empty() && !b_done {
            let p = pb.next_page().await?;
            b_done = p.is_empty();
            qb.extend(p);
        }
        if qa.is_empty() && qb.is_empty() {
            break;
        }
        // Everything up to the smaller of the two buffered horizons is
        // complete on both sides.
        let horizon = match (qa.back(), qb.back()) {
            (Some(x), Some(y)) => x.timestamp_us.min(y.timestamp_us),
            (Some(x), None) => x.timestamp_us,
            (None, Some(y)) => y.timestamp_us,
            (None, None) => break,
        };
        let take = |q: &mut VecDeque<LabelScan>| {
            let n = q.iter().take_while(|s| s.timestamp_us <= horizon).count();
            q.drain(..n).collect::<Vec<_>>()
        };
        let (ca, cb) = (take(&mut qa), take(&mut qb));
        let part = tokio::task::spawn_blocking(move || diff_scans(&ca, &cb, &opt))
            .await
            .map_err(|e| Error::Internal(format!("diff task: {e}")))??;
        total.merge(part, opt.max_listed);
    }
    Ok(total)
}

impl VersionDiff {
    fn merge(&mut self, o: VersionDiff, max: usize) {
        self.scans_compared += o.scans_compared;
        self.num_added += o.num_added;
        self.num_removed += o.num_removed;
        self.num_moved += o.num_moved;
        self.num_unchanged += o.num_unchanged;
        self.matched_by_track_id += o.matched_by_track_id;
        self.matched_by_iou += o.matched_by_iou;
        let n = max.saturating_sub(self.added.len());
        self.added.extend(o.added.into_iter().take(n));
        let n = max.saturating_sub(self.removed.len());
        self.removed.extend(o.removed.into_iter().take(n));
        let n = max.saturating_sub(self.moved.len());
        self.moved.extend(o.moved.into_iter().take(n));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn bx(track: Option<&str>, x: f64, y: f64) -> LabelBox {
        LabelBox {
            track_id: track.map(str::to_string),
            class: "Car".into(),
            x,
            y,
            z: None,
            yaw: 0.0,
            l: 4.0,
            w: 2.0,
            h: None,
            vx: None,
            vy: None,
            score: None,
            t_us: None,
            doppler: None,
            source: None,
            box_id: None,
            keyframe: None,
        }
    }

    fn scan(ts: i64, boxes: Vec<LabelBox>) -> LabelScan {
        LabelScan {
            timestamp_us: ts,
            ego: None,
            boxes,
        }
    }

    #[test]
    fn identical_versions_have_no_differences() {
        let a = vec![scan(1, vec![bx(Some("a"), 0.0, 0.0), bx(None, 10.0, 0.0)])];
        let d = diff_scans(&a, &a, &DiffOptions::default()).unwrap();
        assert_eq!(
            (d.num_added, d.num_removed, d.num_moved, d.num_unchanged),
            (0, 0, 0, 2)
        );
        assert_eq!((d.matched_by_track_id, d.matched_by_iou), (1, 1));
    }

    #[test]
    fn track_id_wins_over_iou_and_far_moves_are_reported() {
        // Track "a" moved 3 m: same track id, so matched and reported moved
        // (IoU of a 4 m box moved 3 m along x is 1/7, not zero).
        let a = vec![scan(1, vec![bx(Some("a"), 0.0, 0.0)])];
        let b = vec![scan(1, vec![bx(Some("a"), 3.0, 0.0)])];
        let d = diff_scans(&a, &b, &DiffOptions::default()).unwrap();
        assert_eq!((d.num_moved, d.num_added, d.num_removed), (1, 0, 0));
        assert!((d.moved[0].distance_m - 3.0).abs() < 1e-12);
        assert!(
            (d.moved[0].iou - 1.0 / 7.0).abs() < 1e-9,
            "{}",
            d.moved[0].iou
        );
        // Without track ids and with IoU below the minimum: removed + added.
        let a = vec![scan(1, vec![bx(None, 0.0, 0.0)])];
        let b = vec![scan(1, vec![bx(None, 30.0, 0.0)])];
        let d = diff_scans(&a, &b, &DiffOptions::default()).unwrap();
        assert_eq!((d.num_moved, d.num_added, d.num_removed), (0, 1, 1));
    }

    #[test]
    fn scans_on_one_side_only_are_all_added_or_removed() {
        let a = vec![scan(1, vec![bx(None, 0.0, 0.0)])];
        let b = vec![scan(2, vec![bx(None, 0.0, 0.0), bx(None, 9.0, 0.0)])];
        let d = diff_scans(&a, &b, &DiffOptions::default()).unwrap();
        assert_eq!((d.scans_compared, d.num_removed, d.num_added), (2, 1, 2));
    }
}
