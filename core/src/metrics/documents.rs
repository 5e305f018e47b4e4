//! Pairing two radlab-json documents into evaluation frames.

use std::collections::HashMap;

use super::{EvalBox, EvalFrame};
use crate::geometry::BevBox;
use crate::labels::{LabelBox, LabelDocument, LabelFrame};
use crate::{Error, Result};

fn scan_at(si: usize, ts: i64) -> String {
    format!("scans[{si}] (timestamp_us {ts})")
}

/// Index of each scan by timestamp; duplicate timestamps are an error.
fn index_scans(doc: &LabelDocument, name: &str) -> Result<HashMap<i64, usize>> {
    let mut by_ts = HashMap::with_capacity(doc.scans.len());
    for (si, s) in doc.scans.iter().enumerate() {
        if let Some(first) = by_ts.insert(s.timestamp_us, si) {
            return Err(Error::format(
                name,
                Some(scan_at(si, s.timestamp_us)),
                format!("duplicate timestamp_us, already used by scans[{first}]"),
            ));
        }
    }
    Ok(by_ts)
}

/// Dense integer ids of one side, in order of first appearance.
#[derive(Default)]
struct Ids(HashMap<String, u64>);

impl Ids {
    fn get(&mut self, s: &str) -> u64 {
        let next = self.0.len() as u64;
        *self.0.entry(s.to_string()).or_insert(next)
    }
}

fn convert(
    b: &LabelBox,
    frame: LabelFrame,
    ids: &mut Ids,
    t0: i64,
    is_prediction: bool,
) -> EvalBox {
    // Lidar frame (Boreas): length axis (cos yaw, -sin yaw) -> BEV yaw -yaw.
    let yaw = match frame {
        LabelFrame::Radar => b.yaw,
        LabelFrame::Lidar => -b.yaw,
    };
    EvalBox {
        id: b.track_id.as_deref().map(|s| ids.get(s)),
        bbox: BevBox {
            x: b.x,
            y: b.y,
            l: b.l,
            w: b.w,
            yaw,
        },
        score: if is_prediction {
            b.score.unwrap_or(1.0)
        } else {
            1.0
        },
        vx: b.vx,
        vy: b.vy,
        time_s: b.t_us.map(|t| (t - t0) as f64 * 1e-6),
    }
}

/// Pair the scans of a reference and a prediction document by
/// `timestamp_us` into evaluation frames (ordered by timestamp).
///
/// - Both documents are validated ([`LabelDocument::validate`]): a NaN, a
///   negative size or a bad score is reported with its document, scan and
///   box index; so is a document that is not radlab-json v1.
/// - Both must use the same `frame` (radar or lidar).
/// - A prediction scan without a reference scan of the same timestamp is an
///   error naming it; a reference scan without predictions is a frame with
///   no predictions.
/// - Boxes become [`BevBox`]es: radar frame yaw as is; lidar frame (Boreas
///   convention, length axis `(cos yaw, -sin yaw)`) yaw negated. Positions
///   and velocities stay in the document's axes.
/// - Track ids (strings) become dense integers per side; a repeated track
///   id within one scan is an error. Untracked boxes have no id.
/// - Prediction scores default to 1 when absent. Times are seconds since
///   the first reference scan (box `t_us` when present).
pub fn frames_from_documents(
    reference: &LabelDocument,
    predictions: &LabelDocument,
    ref_name: &str,
    pred_name: &str,
) -> Result<Vec<EvalFrame>> {
    reference.validate(ref_name)?;
    predictions.validate(pred_name)?;
    if reference.frame != predictions.frame {
        return Err(Error::format(
            pred_name,
            Some("field frame".into()),
            format!(
                "boxes are in the {:?} frame but the reference {ref_name} is in the {:?} frame",
                predictions.frame, reference.frame
            ),
        ));
    }
    let ref_by_ts = index_scans(reference, ref_name)?;
    let pred_by_ts = index_scans(predictions, pred_name)?;
    for (si, s) in predictions.scans.iter().enumerate() {
        if !ref_by_ts.contains_key(&s.timestamp_us) {
            return Err(Error::format(
                pred_name,
                Some(scan_at(si, s.timestamp_us)),
                format!("no scan of the reference {ref_name} has this timestamp_us"),
            ));
        }
    }
    let mut order: Vec<usize> = (0..reference.scans.len()).collect();
    order.sort_by_key(|&i| reference.scans[i].timestamp_us);
    let t0 = order
        .first()
        .map_or(0, |&i| reference.scans[i].timestamp_us);

    let check_unique = |doc: &LabelDocument, name: &str, si: usize| -> Result<()> {
        let scan = &doc.scans[si];
        let mut seen: HashMap<&str, usize> = HashMap::new();
        for (bi, b) in scan.boxes.iter().enumerate() {
            if let Some(id) = b.track_id.as_deref()
                && let Some(first) = seen.insert(id, bi)
            {
                return Err(Error::format(
                    name,
                    Some(format!("{}, boxes[{bi}]", scan_at(si, scan.timestamp_us))),
                    format!("track_id {id:?} repeats boxes[{first}] of the same scan"),
                ));
            }
        }
        Ok(())
    };

    let mut ref_ids = Ids::default();
    let mut pred_ids = Ids::default();
    let mut frames = Vec::with_capacity(order.len());
    for &ri in &order {
        check_unique(reference, ref_name, ri)?;
        let rs = &reference.scans[ri];
        let refs = rs
            .boxes
            .iter()
            .map(|b| convert(b, reference.frame, &mut ref_ids, t0, false))
            .collect();
        let preds = match pred_by_ts.get(&rs.timestamp_us) {
            Some(&pi) => {
                check_unique(predictions, pred_name, pi)?;
                predictions.scans[pi]
                    .boxes
                    .iter()
                    .map(|b| convert(b, predictions.frame, &mut pred_ids, t0, true))
                    .collect()
            }
            None => Vec::new(),
        };
        frames.push(EvalFrame {
            time_s: Some((rs.timestamp_us - t0) as f64 * 1e-6),
            reference: refs,
            predictions: preds,
        });
    }
    Ok(frames)
}
