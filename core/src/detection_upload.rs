//! The body of `POST /sequences/{id}/detections` (docs/design/interfaces.md,
//! "Detections"): one detector view of a sequence in the lidar frame and
//! the Boreas label convention, `{view, frames: [{timestamp_us, boxes}]}`.
//!
//! Parsed and validated as a whole here, in the pure core, so that the
//! route, the fuzz target (`fuzzing::detections_body`) and the tests share
//! one implementation. Every message names the view, `frames[i]` with its
//! `timestamp_us`, `boxes[j]` and the field.

use std::collections::HashMap;

use serde_json::{Map, Value};

use crate::boreas::labels::BoreasLabel;
use crate::fusion::BoxClass;

/// Why a body was refused: syntax, shape or JSON type (HTTP 400), or a
/// value of the right type that is not acceptable (HTTP 422).
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum UploadError {
    /// Not JSON, a wrong shape or a wrong JSON type.
    Shape(String),
    /// Well-formed but not acceptable: out of range, an unknown class, a
    /// timestamp that is no lidar frame of the sequence.
    Value(String),
}

impl UploadError {
    /// The message, naming what was refused.
    pub fn message(&self) -> &str {
        match self {
            UploadError::Shape(m) | UploadError::Value(m) => m,
        }
    }
}

impl std::fmt::Display for UploadError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.message())
    }
}

impl std::error::Error for UploadError {}

/// Longest accepted view name.
const MAX_VIEW_LEN: usize = 200;

/// A validated request: the view and its frames (lidar timestamp, boxes).
#[derive(Debug, Clone, PartialEq)]
pub struct DetectionUpload {
    pub view: String,
    pub frames: Vec<(i64, Vec<BoreasLabel>)>,
}

fn invalid(message: String) -> UploadError {
    UploadError::Value(message)
}

fn shape(message: impl Into<String>) -> UploadError {
    UploadError::Shape(message.into())
}

/// The view name must be non-empty, `[A-Za-z0-9._-]+`, not only dots
/// (it names a folder in the Boreas layout).
pub fn check_view_name(view: &str) -> Result<(), String> {
    if view.is_empty() {
        return Err("field view is empty".into());
    }
    if view.len() > MAX_VIEW_LEN {
        return Err(format!(
            "field view is {} characters long (at most {MAX_VIEW_LEN})",
            view.len()
        ));
    }
    if let Some(c) = view
        .chars()
        .find(|c| !(c.is_ascii_alphanumeric() || matches!(c, '.' | '_' | '-')))
    {
        return Err(format!(
            "field view {view:?} contains {c:?}; allowed are A-Z a-z 0-9 . _ -"
        ));
    }
    if view.chars().all(|c| c == '.') {
        return Err(format!("field view {view:?} is not a folder name"));
    }
    Ok(())
}

fn number(obj: &Map<String, Value>, key: &str) -> Result<Option<f64>, UploadError> {
    match obj.get(key) {
        None | Some(Value::Null) => Ok(None),
        Some(Value::Number(n)) => match n.as_f64() {
            Some(v) if v.is_finite() => Ok(Some(v)),
            _ => Err(UploadError::Value(format!(
                "field {key} is not a finite number ({n})"
            ))),
        },
        Some(other) => Err(UploadError::Shape(format!(
            "field {key} must be a number, found {}",
            kind_of(other)
        ))),
    }
}

fn required(obj: &Map<String, Value>, key: &str) -> Result<f64, UploadError> {
    number(obj, key)?.ok_or_else(|| UploadError::Shape(format!("field {key} is missing")))
}

fn kind_of(v: &Value) -> String {
    match v {
        Value::Null => "null".into(),
        Value::Bool(b) => format!("boolean {b}"),
        Value::Number(n) => format!("number {n}"),
        Value::String(s) => format!("string {s:?}"),
        Value::Array(_) => "an array".into(),
        Value::Object(_) => "an object".into(),
    }
}

/// One box of the body: the radlab-json box keys (`class`, `x`, `y`, `z`,
/// `l`, `w`, `h`, `yaw`, `score` required here; `track_id`, `vx`, `vy`,
/// `t_us`, `source`, `doppler` accepted; `num_points` optional), unknown
/// keys ignored.
fn parse_box(v: &Value) -> Result<BoreasLabel, UploadError> {
    let Value::Object(obj) = v else {
        return Err(UploadError::Shape(format!(
            "must be an object, found {}",
            kind_of(v)
        )));
    };
    let class = match obj.get("class") {
        None => return Err(UploadError::Shape("field class is missing".into())),
        Some(Value::String(s)) => s.clone(),
        Some(other) => {
            return Err(UploadError::Shape(format!(
                "field class must be a string, found {}",
                kind_of(other)
            )));
        }
    };
    if BoxClass::parse(&class).is_none() {
        return Err(UploadError::Value(format!(
            "field class: unknown class {class:?}; expected one of {:?}",
            BoxClass::ALL.map(|c| c.as_str())
        )));
    }
    let x = required(obj, "x")?;
    let y = required(obj, "y")?;
    let z = required(obj, "z")?;
    let yaw = required(obj, "yaw")?;
    let mut size = [0.0; 3];
    for (k, key) in ["l", "w", "h"].into_iter().enumerate() {
        let s = required(obj, key)?;
        if s <= 0.0 {
            return Err(UploadError::Value(format!(
                "field {key} must be a positive size in metres, found {s}"
            )));
        }
        size[k] = s;
    }
    let score = required(obj, "score")?;
    if !(0.0..=1.0).contains(&score) {
        return Err(UploadError::Value(format!(
            "field score must be in [0, 1], found {score}"
        )));
    }
    for key in ["vx", "vy"] {
        number(obj, key)?;
    }
    let num_points = match obj.get("num_points") {
        None | Some(Value::Null) => None,
        Some(Value::Number(n)) => Some(n.as_u64().and_then(|n| u32::try_from(n).ok()).ok_or_else(
            || {
                UploadError::Value(format!(
                    "field num_points must be a non-negative integer, found {n}"
                ))
            },
        )?),
        Some(other) => {
            return Err(UploadError::Shape(format!(
                "field num_points must be a non-negative integer, found {}",
                kind_of(other)
            )));
        }
    };
    if let Some(t) = obj.get("t_us")
        && !(t.is_null() || t.is_i64())
    {
        return Err(UploadError::Shape(format!(
            "field t_us must be an integer (us), found {}",
            kind_of(t)
        )));
    }
    let uuid = match obj.get("track_id") {
        None | Some(Value::Null) => "-".to_string(),
        Some(Value::String(s)) => s.clone(),
        Some(other) => {
            return Err(UploadError::Shape(format!(
                "field track_id must be a string, found {}",
                kind_of(other)
            )));
        }
    };
    Ok(BoreasLabel {
        uuid,
        class,
        l: size[0],
        w: size[1],
        h: size[2],
        x,
        y,
        z,
        rotation_z: yaw,
        num_points,
        score: Some(score),
    })
}

/// Parses and validates a request body against the sequence's lidar frame
/// timestamps (`frame_us`, sorted). Syntax and shape errors are 400,
/// values that are well-formed but not acceptable 422; every message names
/// the view, `frames[i]` with its `timestamp_us`, `boxes[j]` and the field.
pub fn parse_upload(body: &[u8], frame_us: &[i64]) -> Result<DetectionUpload, UploadError> {
    let v: Value = serde_json::from_slice(body).map_err(|e| {
        shape(format!(
            "request body (line {}, column {}): not JSON: {e}",
            e.line(),
            e.column()
        ))
    })?;
    let top = match &v {
        Value::Object(top) => top,
        other => {
            return Err(shape(format!(
                "request body must be an object {{view, frames}}, found {}",
                kind_of(other)
            )));
        }
    };
    let view = match top.get("view") {
        Some(Value::String(s)) => s.clone(),
        None => return Err(shape("request body: field view is missing")),
        Some(other) => {
            return Err(shape(format!(
                "request body: field view must be a string, found {}",
                kind_of(other)
            )));
        }
    };
    check_view_name(&view).map_err(|m| shape(format!("request body: {m}")))?;
    let frames = match top.get("frames") {
        Some(Value::Array(a)) => a,
        None => {
            return Err(shape(format!("view {view:?}: field frames is missing")));
        }
        Some(other) => {
            return Err(shape(format!(
                "view {view:?}: field frames must be an array, found {}",
                kind_of(other)
            )));
        }
    };
    if frames.is_empty() {
        return Err(invalid(format!(
            "view {view:?}: frames is empty (give at least one lidar frame; a frame may have no boxes)"
        )));
    }
    let mut seen: HashMap<i64, usize> = HashMap::with_capacity(frames.len());
    let mut out = Vec::with_capacity(frames.len());
    for (i, f) in frames.iter().enumerate() {
        let Value::Object(f) = f else {
            return Err(shape(format!(
                "view {view:?}: frames[{i}] must be an object {{timestamp_us, boxes}}, found {}",
                kind_of(f)
            )));
        };
        let t_us = match f.get("timestamp_us") {
            Some(t) if t.is_i64() => t.as_i64().expect("checked"),
            None => {
                return Err(shape(format!(
                    "view {view:?}: frames[{i}]: field timestamp_us is missing"
                )));
            }
            Some(other) => {
                return Err(shape(format!(
                    "view {view:?}: frames[{i}]: field timestamp_us must be an integer (us), found {}",
                    kind_of(other)
                )));
            }
        };
        let at = format!("view {view:?}: frames[{i}] (timestamp_us {t_us})");
        if frame_us.binary_search(&t_us).is_err() {
            return Err(invalid(format!(
                "{at}: no lidar frame of the sequence has this timestamp"
            )));
        }
        if let Some(first) = seen.insert(t_us, i) {
            return Err(invalid(format!(
                "{at}: the same lidar frame as frames[{first}]; give each frame once"
            )));
        }
        let boxes = match f.get("boxes") {
            Some(Value::Array(a)) => a,
            None => {
                return Err(shape(format!("{at}: field boxes is missing")));
            }
            Some(other) => {
                return Err(shape(format!(
                    "{at}: field boxes must be an array, found {}",
                    kind_of(other)
                )));
            }
        };
        let mut labels = Vec::with_capacity(boxes.len());
        for (j, b) in boxes.iter().enumerate() {
            let label = parse_box(b).map_err(|e| match e {
                UploadError::Shape(m) => shape(format!("{at}, boxes[{j}]: {m}")),
                UploadError::Value(m) => invalid(format!("{at}, boxes[{j}]: {m}")),
            })?;
            labels.push(label);
        }
        out.push((t_us, labels));
    }
    Ok(DetectionUpload { view, frames: out })
}

#[cfg(test)]
mod tests {
    use super::*;

    const FRAMES: [i64; 3] = [100, 200, 300];

    fn status_of(e: &UploadError) -> u16 {
        match e {
            UploadError::Shape(_) => 400,
            UploadError::Value(_) => 422,
        }
    }

    fn body(boxes: Value) -> Vec<u8> {
        serde_json::to_vec(&serde_json::json!({"view": "v1", "frames": [
            {"timestamp_us": 100, "boxes": []},
            {"timestamp_us": 200, "boxes": boxes}]}))
        .unwrap()
    }

    fn good() -> Value {
        serde_json::json!({"class": "Car", "x": 1.0, "y": 2.0, "z": 0.5, "l": 4.0, "w": 2.0,
            "h": 1.5, "yaw": 0.1, "score": 0.9, "track_id": "a", "vx": 1.0, "extra": [1]})
    }

    #[test]
    fn a_good_body_parses_in_the_boreas_convention() {
        let u = parse_upload(&body(serde_json::json!([good()])), &FRAMES).unwrap();
        assert_eq!(u.view, "v1");
        assert_eq!(u.frames.len(), 2);
        let b = &u.frames[1].1[0];
        assert_eq!((b.x, b.y, b.z, b.rotation_z), (1.0, 2.0, 0.5, 0.1));
        assert_eq!((b.l, b.w, b.h, b.score), (4.0, 2.0, 1.5, Some(0.9)));
    }

    #[test]
    fn each_bad_value_is_named() {
        let cases: [(&str, Value, u16, &str); 9] = [
            (
                "score",
                serde_json::json!(1.5),
                422,
                "field score must be in [0, 1]",
            ),
            ("score", serde_json::json!(-0.1), 422, "field score"),
            (
                "l",
                serde_json::json!(0.0),
                422,
                "field l must be a positive size",
            ),
            (
                "h",
                serde_json::json!(-1.0),
                422,
                "field h must be a positive size",
            ),
            (
                "class",
                serde_json::json!("Truck"),
                422,
                "unknown class \"Truck\"",
            ),
            (
                "x",
                serde_json::json!("1.0"),
                400,
                "field x must be a number",
            ),
            ("yaw", Value::Null, 400, "field yaw is missing"),
            ("num_points", serde_json::json!(-3), 422, "field num_points"),
            (
                "t_us",
                serde_json::json!(1.5),
                400,
                "field t_us must be an integer",
            ),
        ];
        for (key, val, status, want) in cases {
            let mut b = good();
            b[key] = val;
            let e = parse_upload(&body(serde_json::json!([good(), b])), &FRAMES).unwrap_err();
            assert_eq!(status_of(&e), status, "{key}: {}", e.message());
            assert!(
                e.message()
                    .contains("view \"v1\": frames[1] (timestamp_us 200), boxes[1]: ")
                    && e.message().contains(want),
                "{key}: {}",
                e.message()
            );
        }
    }

    #[test]
    fn frames_must_exist_once_and_views_must_be_safe() {
        let b = serde_json::to_vec(&serde_json::json!({"view": "v", "frames": [
            {"timestamp_us": 300, "boxes": []}, {"timestamp_us": 250, "boxes": []}]}))
        .unwrap();
        let e = parse_upload(&b, &FRAMES).unwrap_err();
        assert_eq!(status_of(&e), 422);
        assert!(
            e.message()
                .contains("frames[1] (timestamp_us 250): no lidar frame"),
            "{}",
            e.message()
        );
        let b = serde_json::to_vec(&serde_json::json!({"view": "v", "frames": [
            {"timestamp_us": 300, "boxes": []}, {"timestamp_us": 300, "boxes": []}]}))
        .unwrap();
        let e = parse_upload(&b, &FRAMES).unwrap_err();
        assert!(
            e.message().contains("same lidar frame as frames[0]"),
            "{}",
            e.message()
        );
        for view in ["", "a/b", "..", "a b", "é"] {
            let b = serde_json::to_vec(&serde_json::json!({"view": view, "frames": []})).unwrap();
            let e = parse_upload(&b, &FRAMES).unwrap_err();
            assert_eq!(status_of(&e), 400, "{view:?}");
            assert!(
                e.message().contains("field view"),
                "{view:?}: {}",
                e.message()
            );
        }
        assert!(check_view_name("pvrcnn-anchor_sweeps2_tta1").is_ok());
    }
}
