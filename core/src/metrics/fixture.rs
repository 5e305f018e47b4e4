//! The project's metric fixture format (`tests/data/golden/metrics`):
//! `{"frames": [{"t": s|null, "gt": [{id, x, y, l, w, yaw [, vx, vy]}],
//! "pred": [{id, x, y, l, w, yaw, score [, vx, vy]}]}]}`.

use std::collections::HashMap;

use serde::Deserialize;

use super::{EvalBox, EvalFrame};
use crate::geometry::BevBox;
use crate::{Error, Result};

#[derive(Deserialize)]
struct RawDoc {
    frames: Vec<RawFrame>,
}

#[derive(Deserialize)]
struct RawFrame {
    #[serde(default)]
    t: Option<f64>,
    #[serde(default)]
    gt: Vec<RawBox>,
    #[serde(default)]
    pred: Vec<RawBox>,
}

#[derive(Deserialize)]
struct RawBox {
    #[serde(default)]
    id: Option<serde_json::Value>,
    x: f64,
    y: f64,
    l: f64,
    w: f64,
    yaw: f64,
    #[serde(default)]
    score: Option<f64>,
    #[serde(default)]
    vx: Option<f64>,
    #[serde(default)]
    vy: Option<f64>,
}

/// Parse a metric fixture into evaluation frames. Ids (numbers or strings)
/// become dense integers per side in order of first appearance; scores
/// default to 1. Errors name `source_name` and the frame and box of a bad
/// value (non-positive size, repeated id in a frame, id neither number nor
/// string).
pub fn parse_fixture(bytes: &[u8], source_name: &str) -> Result<Vec<EvalFrame>> {
    let raw: RawDoc = serde_json::from_slice(bytes).map_err(|e| {
        Error::format(
            source_name,
            Some(format!("line {}, column {}", e.line(), e.column())),
            format!(
                "not a metric fixture ({{\"frames\": [{{\"gt\": [..], \"pred\": [..]}}]}}): {e}"
            ),
        )
    })?;
    let mut ids: [HashMap<String, u64>; 2] = [HashMap::new(), HashMap::new()];
    let mut frames = Vec::with_capacity(raw.frames.len());
    for (fi, f) in raw.frames.into_iter().enumerate() {
        let mut sides: [Vec<EvalBox>; 2] = [Vec::new(), Vec::new()];
        for (side, (key, boxes)) in [("gt", f.gt), ("pred", f.pred)].into_iter().enumerate() {
            let mut seen: HashMap<String, usize> = HashMap::new();
            for (bi, b) in boxes.into_iter().enumerate() {
                let at = || Some(format!("frames[{fi}].{key}[{bi}]"));
                for (name, v) in [("l", b.l), ("w", b.w)] {
                    if !(v.is_finite() && v > 0.0) {
                        return Err(Error::format(
                            source_name,
                            at(),
                            format!("field {name} must be a positive size, found {v}"),
                        ));
                    }
                }
                let id = match &b.id {
                    None | Some(serde_json::Value::Null) => None,
                    Some(serde_json::Value::Number(n)) => Some(n.to_string()),
                    Some(serde_json::Value::String(s)) => Some(format!("s:{s}")),
                    Some(other) => {
                        return Err(Error::format(
                            source_name,
                            at(),
                            format!("field id must be a number or a string, found {other}"),
                        ));
                    }
                };
                let id = match id {
                    None => None,
                    Some(key_s) => {
                        if let Some(first) = seen.insert(key_s.clone(), bi) {
                            return Err(Error::format(
                                source_name,
                                at(),
                                format!("id repeats {key}[{first}] of the same frame"),
                            ));
                        }
                        let next = ids[side].len() as u64;
                        Some(*ids[side].entry(key_s).or_insert(next))
                    }
                };
                sides[side].push(EvalBox {
                    id,
                    bbox: BevBox {
                        x: b.x,
                        y: b.y,
                        l: b.l,
                        w: b.w,
                        yaw: b.yaw,
                    },
                    score: b.score.unwrap_or(1.0),
                    vx: b.vx,
                    vy: b.vy,
                    time_s: None,
                });
            }
        }
        let [reference, predictions] = sides;
        frames.push(EvalFrame {
            time_s: f.t,
            reference,
            predictions,
        });
    }
    Ok(frames)
}
