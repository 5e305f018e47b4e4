//! The shared, precomputed view of an evaluation: dense ids per side and the
//! sparse per-frame IoU matrices every metric family reads.

use std::collections::HashMap;

use super::EvalFrame;
use crate::geometry::{BevBox, bev_iou};

/// One non-zero IoU between reference box `row` and prediction `col` of a
/// frame (indices within the frame).
#[derive(Debug, Clone, Copy)]
pub(crate) struct Entry {
    pub row: u32,
    pub col: u32,
    pub iou: f64,
}

/// Ranges of one frame in the flattened arrays of [`Prepared`].
#[derive(Debug, Clone, Copy)]
pub(crate) struct FrameSpan {
    pub gt_start: usize,
    pub n_gt: usize,
    pub tr_start: usize,
    pub n_tr: usize,
    pub e_start: usize,
    pub e_end: usize,
}

/// Dense ids, sparse IoUs and (gt id, tracker id) pair indices.
#[derive(Debug)]
pub(crate) struct Prepared {
    pub frames: Vec<FrameSpan>,
    /// Dense reference id of every reference box, frames concatenated.
    pub gt_ids: Vec<u32>,
    /// Dense prediction id of every prediction, frames concatenated.
    pub tr_ids: Vec<u32>,
    pub num_gt_ids: usize,
    pub num_tr_ids: usize,
    /// Non-zero IoUs, frames concatenated, sorted by (row, col) in a frame.
    pub entries: Vec<Entry>,
    /// For each entry, the index of its (gt id, tracker id) pair.
    pub entry_pair: Vec<u32>,
    /// The (gt id, tracker id) of each pair.
    pub pairs: Vec<(u32, u32)>,
}

/// Relabel optional ids of one side to 0..N-1 in order of first
/// appearance. A box without id, or repeating an id already used in the same
/// frame, gets a fresh id of its own.
fn dense_ids<'a>(sides: impl Iterator<Item = &'a [super::EvalBox]>, out: &mut Vec<u32>) -> usize {
    let mut map: HashMap<u64, u32> = HashMap::new();
    let mut last_frame: Vec<usize> = Vec::new();
    let mut next = 0u32;
    for (f, boxes) in sides.enumerate() {
        for b in boxes {
            let fresh = |next: &mut u32, last_frame: &mut Vec<usize>| {
                let id = *next;
                *next += 1;
                last_frame.push(f);
                id
            };
            let id = match b.id {
                None => fresh(&mut next, &mut last_frame),
                Some(raw) => match map.get(&raw) {
                    Some(&id) if last_frame[id as usize] != f => {
                        last_frame[id as usize] = f;
                        id
                    }
                    Some(_) => fresh(&mut next, &mut last_frame),
                    None => {
                        let id = fresh(&mut next, &mut last_frame);
                        map.insert(raw, id);
                        id
                    }
                },
            };
            out.push(id);
        }
    }
    next as usize
}

impl Prepared {
    pub fn new(frames: &[EvalFrame]) -> Self {
        let mut gt_ids = Vec::new();
        let mut tr_ids = Vec::new();
        let num_gt_ids = dense_ids(frames.iter().map(|f| f.reference.as_slice()), &mut gt_ids);
        let num_tr_ids = dense_ids(frames.iter().map(|f| f.predictions.as_slice()), &mut tr_ids);

        let mut spans = Vec::with_capacity(frames.len());
        let mut entries = Vec::new();
        let mut entry_pair = Vec::new();
        let mut pair_index: HashMap<(u32, u32), u32> = HashMap::new();
        let mut pairs = Vec::new();
        let (mut gt_start, mut tr_start) = (0usize, 0usize);
        // Circumradius of each prediction of a frame (negative = invalid
        // box) for a cheap rejection before the exact IoU.
        let radius = |b: &BevBox| {
            let r = 0.5 * b.l.hypot(b.w);
            if r.is_finite() && b.x.is_finite() && b.y.is_finite() {
                r
            } else {
                -1.0
            }
        };
        let mut pred_r: Vec<f64> = Vec::new();
        for f in frames {
            let e_start = entries.len();
            pred_r.clear();
            pred_r.extend(f.predictions.iter().map(|p| radius(&p.bbox)));
            for (r, g) in f.reference.iter().enumerate() {
                let gid = gt_ids[gt_start + r];
                let gr = radius(&g.bbox);
                if gr < 0.0 {
                    continue;
                }
                for (c, p) in f.predictions.iter().enumerate() {
                    let reach = gr + pred_r[c];
                    let (dx, dy) = (p.bbox.x - g.bbox.x, p.bbox.y - g.bbox.y);
                    if pred_r[c] < 0.0 || dx * dx + dy * dy > reach * reach {
                        continue;
                    }
                    let iou = bev_iou(&g.bbox, &p.bbox);
                    if iou > 0.0 {
                        let tid = tr_ids[tr_start + c];
                        let next = pairs.len() as u32;
                        let idx = *pair_index.entry((gid, tid)).or_insert(next);
                        if idx == next {
                            pairs.push((gid, tid));
                        }
                        entries.push(Entry {
                            row: r as u32,
                            col: c as u32,
                            iou,
                        });
                        entry_pair.push(idx);
                    }
                }
            }
            spans.push(FrameSpan {
                gt_start,
                n_gt: f.reference.len(),
                tr_start,
                n_tr: f.predictions.len(),
                e_start,
                e_end: entries.len(),
            });
            gt_start += f.reference.len();
            tr_start += f.predictions.len();
        }
        Prepared {
            frames: spans,
            gt_ids,
            tr_ids,
            num_gt_ids,
            num_tr_ids,
            entries,
            entry_pair,
            pairs,
        }
    }

    pub fn num_gt_dets(&self) -> usize {
        self.gt_ids.len()
    }

    pub fn num_tr_dets(&self) -> usize {
        self.tr_ids.len()
    }
}

/// Whether the given (row, col) cells touch each row and column at most
/// once; `seen_r` / `seen_c` are scratch of at least the frame's size and
/// are left all-false.
pub(crate) fn is_matching(
    cells: impl Iterator<Item = (u32, u32)> + Clone,
    seen_r: &mut [bool],
    seen_c: &mut [bool],
) -> bool {
    let mut ok = true;
    for (r, c) in cells.clone() {
        let (r, c) = (r as usize, c as usize);
        if seen_r[r] || seen_c[c] {
            ok = false;
            break;
        }
        seen_r[r] = true;
        seen_c[c] = true;
    }
    for (r, c) in cells {
        seen_r[r as usize] = false;
        seen_c[c as usize] = false;
    }
    ok
}
