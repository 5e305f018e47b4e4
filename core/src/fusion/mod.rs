//! Stage (b) of the paper: kernel box fusion (KBF) of an ensemble of
//! detector views, then MS3D++-style temporal refinement.
//!
//! - [`DetBox`]: one detection in the lidar frame (Boreas label
//!   convention: length axis `(cos yaw, −sin yaw)`), validated by
//!   [`DetBox::from_label`] / [`validate_view_frame`] with the view, frame and
//!   line or box index in every error.
//! - [`kbf`]: per-frame fusion ([`fuse_frame`], [`KbfConfig`]).
//! - [`refine`]: temporal refinement over a sequence ([`refine::refine`]).

pub mod kbf;
pub mod refine;

pub use kbf::{FusedBox, KbfConfig, KbfScratch, fuse_frame};

use crate::boreas::labels::{BoreasLabel, parse_label_file};
use crate::{Error, Result};

/// Object class of a box (the Boreas classes).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum BoxClass {
    Car,
    Pedestrian,
    Cyclist,
    /// Bus, truck, streetcar, train.
    Misc,
}

impl BoxClass {
    /// All classes, in a fixed order.
    pub const ALL: [BoxClass; 4] = [
        BoxClass::Car,
        BoxClass::Pedestrian,
        BoxClass::Cyclist,
        BoxClass::Misc,
    ];

    /// The Boreas class name.
    pub fn as_str(self) -> &'static str {
        match self {
            BoxClass::Car => "Car",
            BoxClass::Pedestrian => "Pedestrian",
            BoxClass::Cyclist => "Cyclist",
            BoxClass::Misc => "Misc",
        }
    }

    /// Parses a Boreas class name (exact spelling).
    pub fn parse(s: &str) -> Option<BoxClass> {
        BoxClass::ALL.into_iter().find(|c| c.as_str() == s)
    }

    /// Dense index 0..4.
    pub fn index(self) -> usize {
        self as usize
    }
}

/// One detected (or fused) box in the lidar frame of one frame.
///
/// `yaw` follows the Boreas label convention: the length axis in the lidar
/// frame is `(cos yaw, −sin yaw, 0)`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DetBox {
    pub class: BoxClass,
    /// Centre, m, lidar frame.
    pub x: f64,
    pub y: f64,
    pub z: f64,
    /// Length, width, height, m (> 0).
    pub l: f64,
    pub w: f64,
    pub h: f64,
    /// Boreas lidar yaw, rad.
    pub yaw: f64,
    /// Confidence in [0, 1].
    pub score: f64,
}

impl DetBox {
    /// Why this box is unacceptable, if it is: a non-finite number, a
    /// non-positive size or a score outside [0, 1].
    pub fn check(&self) -> std::result::Result<(), String> {
        for (name, v) in [
            ("x", self.x),
            ("y", self.y),
            ("z", self.z),
            ("l", self.l),
            ("w", self.w),
            ("h", self.h),
            ("yaw", self.yaw),
            ("score", self.score),
        ] {
            if !v.is_finite() {
                return Err(format!("{name} is not finite ({v})"));
            }
        }
        for (name, v) in [("l", self.l), ("w", self.w), ("h", self.h)] {
            if v <= 0.0 {
                return Err(format!("size {name} must be positive, got {v}"));
            }
        }
        if !(0.0..=1.0).contains(&self.score) {
            return Err(format!("score must be in [0, 1], got {}", self.score));
        }
        Ok(())
    }

    /// A detection from a parsed label line; the line must carry a score.
    pub fn from_label(label: &BoreasLabel) -> std::result::Result<DetBox, String> {
        let class = BoxClass::parse(&label.class)
            .ok_or_else(|| format!("unknown class `{}`", label.class))?;
        let score = label
            .score
            .ok_or_else(|| "a detection needs a score (11th field)".to_string())?;
        let b = DetBox {
            class,
            x: label.x,
            y: label.y,
            z: label.z,
            l: label.l,
            w: label.w,
            h: label.h,
            yaw: label.rotation_z,
            score,
        };
        b.check()?;
        Ok(b)
    }

    /// The bird's-eye-view rectangle in the lidar x-y plane (BevBox yaw is
    /// measured from +x toward +y, so it is `−yaw`).
    pub fn bev(&self) -> crate::geometry::BevBox {
        crate::geometry::BevBox {
            x: self.x,
            y: self.y,
            l: self.l,
            w: self.w,
            yaw: -self.yaw,
        }
    }
}

/// Parses one detector view file `detections/<view>/<frame_us>.txt` into
/// boxes. Errors name the view, the frame and the line (and field).
pub fn parse_detection_file(text: &str, view: &str, frame_us: i64) -> Result<Vec<DetBox>> {
    let source = format!("detections/{view}/{frame_us}.txt (view `{view}`, frame {frame_us})");
    let labels = parse_label_file(text, &source)?;
    // parse_label_file skips blank lines, so map label k back to its line.
    let line_numbers: Vec<usize> = text
        .lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
        .map(|(i, _)| i + 1)
        .collect();
    labels
        .iter()
        .enumerate()
        .map(|(k, l)| {
            DetBox::from_label(l).map_err(|m| {
                Error::format(
                    source.clone(),
                    Some(format!(
                        "line {}",
                        line_numbers.get(k).copied().unwrap_or(k + 1)
                    )),
                    m,
                )
            })
        })
        .collect()
}

/// Validates the boxes of one view on one frame (for API input), naming the
/// view, the frame and the box index of the first bad box.
pub fn validate_view_frame(view: &str, frame_us: i64, boxes: &[DetBox]) -> Result<()> {
    for (i, b) in boxes.iter().enumerate() {
        b.check().map_err(|m| {
            Error::format(
                format!("detections of view `{view}`"),
                Some(format!("frame {frame_us}, box {i}")),
                m,
            )
        })?;
    }
    Ok(())
}

/// Validates a class name for API input, naming view, frame and box index.
pub fn parse_class(view: &str, frame_us: i64, box_index: usize, class: &str) -> Result<BoxClass> {
    BoxClass::parse(class).ok_or_else(|| {
        Error::format(
            format!("detections of view `{view}`"),
            Some(format!("frame {frame_us}, box {box_index}")),
            format!(
                "unknown class `{class}`; expected one of {:?}",
                BoxClass::ALL.map(|c| c.as_str())
            ),
        )
    })
}
