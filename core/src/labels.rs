//! radlab-json v1: the canonical label file (see the interface contract).
//!
//! A document holds boxes per scan (radar frame) or per lidar frame (Boreas
//! label convention). Parsing validates every number and names the scan and
//! box index of the first bad value.

use serde::{Deserialize, Serialize};

use crate::{Error, Result};

/// The format tag every radlab-json document carries.
pub const FORMAT_TAG: &str = "radlab-json";
/// The only format version so far.
pub const FORMAT_VERSION: u32 = 1;

/// Which sensor frame the boxes of a document are expressed in.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum LabelFrame {
    /// Radar frame: x forward, y right, z down; yaw from +x toward +y.
    Radar,
    /// Lidar frame, Boreas label convention: length axis (cos yaw, -sin yaw).
    Lidar,
}

/// A radlab-json v1 document.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LabelDocument {
    pub format: String,
    pub version: u32,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sequence: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub label_version_id: Option<i64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub kind: Option<String>,
    pub frame: LabelFrame,
    pub scans: Vec<LabelScan>,
}

/// Radar ego velocity of a scan, radar frame, m/s.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct EgoVelocity {
    pub vx: f64,
    pub vy: f64,
}

/// The boxes of one radar scan or lidar frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LabelScan {
    /// The scan's (or lidar frame's) file timestamp, us.
    pub timestamp_us: i64,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ego: Option<EgoVelocity>,
    pub boxes: Vec<LabelBox>,
}

/// The per-box result of the Doppler velocity stage.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct DopplerEstimate {
    /// Signed longitudinal speed, m/s; `None` when the estimator rejected the box.
    pub v_long: Option<f64>,
    pub pairs_used: u32,
    pub pairs_total: u32,
    /// 1-σ uncertainty of `v_long`, m/s, from the spread of the pair
    /// solutions (the per-vehicle estimator's default method); absent in
    /// documents written before it existed and for rejected boxes.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub v_long_std: Option<f64>,
}

/// One box. Velocities are absolute (over ground), in the axes of the
/// document's frame at the box's own time `t_us`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LabelBox {
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub track_id: Option<String>,
    pub class: String,
    pub x: f64,
    pub y: f64,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub z: Option<f64>,
    pub yaw: f64,
    pub l: f64,
    pub w: f64,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub h: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub vx: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub vy: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub score: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub t_us: Option<i64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub doppler: Option<DopplerEstimate>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub source: Option<String>,
    /// Stable id of the box within a version lineage (a draft keeps its
    /// parent's ids); absent for pipeline output, whose boxes get derived ids.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub box_id: Option<String>,
    /// An annotator's keyframe: interpolation runs between keyframes.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub keyframe: Option<bool>,
}

impl LabelDocument {
    /// An empty document of the given frame.
    pub fn new(frame: LabelFrame) -> Self {
        LabelDocument {
            format: FORMAT_TAG.to_string(),
            version: FORMAT_VERSION,
            sequence: None,
            label_version_id: None,
            kind: None,
            frame,
            scans: Vec::new(),
        }
    }

    /// Parse and validate a document. `source_name` names the file or
    /// request in errors.
    pub fn from_json_slice(bytes: &[u8], source_name: &str) -> Result<Self> {
        let doc: LabelDocument = serde_json::from_slice(bytes).map_err(|e| {
            Error::format(
                source_name,
                Some(format!("line {}, column {}", e.line(), e.column())),
                format!("not a radlab-json v1 document: {e}"),
            )
        })?;
        doc.validate(source_name)?;
        Ok(doc)
    }

    /// Check the tag, the version and every box; the first problem is
    /// reported with its scan and box index.
    pub fn validate(&self, source_name: &str) -> Result<()> {
        if self.format != FORMAT_TAG {
            return Err(Error::format(
                source_name,
                Some("field format".into()),
                format!("expected \"{FORMAT_TAG}\", found {:?}", self.format),
            ));
        }
        if self.version != FORMAT_VERSION {
            return Err(Error::format(
                source_name,
                Some("field version".into()),
                format!(
                    "unsupported version {} (this radlab reads {FORMAT_VERSION})",
                    self.version
                ),
            ));
        }
        for (si, scan) in self.scans.iter().enumerate() {
            for (bi, b) in scan.boxes.iter().enumerate() {
                let at = || {
                    Some(format!(
                        "scans[{si}] (timestamp_us {}), boxes[{bi}]",
                        scan.timestamp_us
                    ))
                };
                if let Err(msg) = b.check() {
                    return Err(Error::format(source_name, at(), msg));
                }
            }
        }
        Ok(())
    }
}

impl LabelBox {
    /// Finite pose, positive size, score in [0, 1].
    pub fn check(&self) -> std::result::Result<(), String> {
        let finite = [
            ("x", Some(self.x)),
            ("y", Some(self.y)),
            ("z", self.z),
            ("yaw", Some(self.yaw)),
            ("vx", self.vx),
            ("vy", self.vy),
        ];
        for (name, v) in finite {
            if let Some(v) = v
                && !v.is_finite()
            {
                return Err(format!("field {name} is not a finite number ({v})"));
            }
        }
        for (name, v) in [("l", Some(self.l)), ("w", Some(self.w)), ("h", self.h)] {
            if let Some(v) = v
                && !(v.is_finite() && v > 0.0)
            {
                return Err(format!(
                    "field {name} must be a positive size in metres, found {v}"
                ));
            }
        }
        if let Some(s) = self.score
            && !(0.0..=1.0).contains(&s)
        {
            return Err(format!("field score must be in [0, 1], found {s}"));
        }
        if self.class.is_empty() {
            return Err("field class is empty".into());
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const EXAMPLE: &str = r#"{
      "format": "radlab-json", "version": 1,
      "sequence": "boreas-2024-12-03-15-25", "label_version_id": 42,
      "kind": "radar", "frame": "radar",
      "scans": [
        {"timestamp_us": 1733239501984565,
         "ego": {"vx": 12.1, "vy": -0.2},
         "boxes": [
           {"track_id": "7f3a", "class": "Car",
            "x": 21.4, "y": -3.2, "yaw": 0.03, "l": 4.6, "w": 1.9, "h": 1.6,
            "vx": 27.5, "vy": 0.4, "score": 0.93, "t_us": 1733239502051123,
            "doppler": {"v_long": 26.9, "pairs_used": 9, "pairs_total": 12}}
         ]}
      ]
    }"#;

    /// `doppler.v_long_std` is optional: an old document (without it)
    /// round-trips byte-identically, a new one keeps it.
    #[test]
    fn doppler_std_is_optional_and_round_trips() {
        let doc = LabelDocument::from_json_slice(EXAMPLE.as_bytes(), "example.json").unwrap();
        let d = doc.scans[0].boxes[0].doppler.unwrap();
        assert_eq!(d.v_long_std, None);
        let text = serde_json::to_string(&doc).unwrap();
        assert!(!text.contains("v_long_std"), "{text}");
        let mut doc2 = doc.clone();
        doc2.scans[0].boxes[0].doppler.as_mut().unwrap().v_long_std = Some(0.42);
        let text2 = serde_json::to_string(&doc2).unwrap();
        assert!(text2.contains("\"v_long_std\":0.42"), "{text2}");
        let back = LabelDocument::from_json_slice(text2.as_bytes(), "again").unwrap();
        assert_eq!(back, doc2);
    }

    #[test]
    fn contract_example_parses_and_round_trips() {
        let doc = LabelDocument::from_json_slice(EXAMPLE.as_bytes(), "example.json").unwrap();
        assert_eq!(doc.frame, LabelFrame::Radar);
        let b = &doc.scans[0].boxes[0];
        assert_eq!(b.t_us, Some(1733239502051123));
        assert_eq!(b.doppler.unwrap().pairs_used, 9);
        let again = serde_json::to_vec(&doc).unwrap();
        let doc2 = LabelDocument::from_json_slice(&again, "again").unwrap();
        assert_eq!(doc, doc2);
    }

    #[test]
    fn bad_box_names_scan_and_box() {
        let bad = EXAMPLE.replace("\"l\": 4.6", "\"l\": -4.6");
        let err = LabelDocument::from_json_slice(bad.as_bytes(), "bad.json")
            .unwrap_err()
            .to_string();
        assert!(err.contains("bad.json"), "{err}");
        assert!(
            err.contains("scans[0]") && err.contains("boxes[0]") && err.contains("field l"),
            "{err}"
        );
    }

    #[test]
    fn not_radlab_json_is_rejected() {
        let err = LabelDocument::from_json_slice(b"{\"frames\": []}", "other.json")
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("other.json") && err.contains("radlab-json"),
            "{err}"
        );
        let err = LabelDocument::from_json_slice(
            EXAMPLE.replace("radlab-json", "kitti").as_bytes(),
            "k.json",
        )
        .unwrap_err()
        .to_string();
        assert!(err.contains("field format"), "{err}");
    }
}
