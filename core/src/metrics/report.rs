//! The contract's metrics object (`radlab eval`, `/evaluations`).

use serde::{Deserialize, Serialize};

/// The metrics object of the interface contract:
/// `{"detection": {...}, "tracking": {...}, "speed_bins": [...]}`.
///
/// `detection` is absent for [`EvalKind::Tracking`](super::EvalKind), `tracking`
/// absent and `speed_bins` empty for [`EvalKind::Detection`](super::EvalKind).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MetricsReport {
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub detection: Option<DetectionReport>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub tracking: Option<TrackingReport>,
    #[serde(default)]
    pub speed_bins: Vec<SpeedBinReport>,
}

/// `detection`: AP at IoU 0.3 / 0.5 / 0.7 (null without reference boxes).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DetectionReport {
    pub ap: ApByThreshold,
    /// Reference boxes.
    pub num_reference: u64,
    /// Predictions scored for AP (score >= 0.05).
    pub num_predictions: u64,
}

/// `{"0.3": .., "0.5": .., "0.7": ..}`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ApByThreshold {
    #[serde(rename = "0.3")]
    pub iou_0_3: Option<f64>,
    #[serde(rename = "0.5")]
    pub iou_0_5: Option<f64>,
    #[serde(rename = "0.7")]
    pub iou_0_7: Option<f64>,
}

/// `tracking`: TrackEval HOTA (alpha means), CLEAR and Identity at IoU 0.5,
/// plus the mean planar velocity error over CLEAR matches.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[allow(non_snake_case)]
pub struct TrackingReport {
    pub HOTA: f64,
    pub DetA: f64,
    pub AssA: f64,
    pub LocA: f64,
    pub MOTA: f64,
    pub MOTP: f64,
    pub IDF1: f64,
    pub IDP: f64,
    pub IDR: f64,
    pub IDSW: u64,
    pub Frag: u64,
    pub FP: u64,
    pub FN: u64,
    pub TP: u64,
    pub MT: u64,
    pub PT: u64,
    pub ML: u64,
    /// m/s; null when no CLEAR match has velocities on both sides.
    pub MAE_V: Option<f64>,
}

/// One speed bin: frames whose mean reference speed is in
/// `[min_mps, max_mps)` (`max_mps` null = infinity). Metrics are null for a
/// bin without frames.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[allow(non_snake_case)]
pub struct SpeedBinReport {
    pub min_mps: f64,
    pub max_mps: Option<f64>,
    pub frames: u64,
    /// TrackEval HOTA (alpha mean) of the bin's frames alone (a sequence
    /// of only those frames: association is scored within the bin), the
    /// paper's Fig. 5 per-bin HOTA; null for a bin without frames.
    #[serde(default)]
    pub HOTA: Option<f64>,
    pub MOTA: Option<f64>,
    pub IDF1: Option<f64>,
    pub IDSW_per_1000: Option<f64>,
    pub MAE_V: Option<f64>,
}
