//! `POST /sequences/{id}/detections`: one detector view of a sequence
//! (lidar frame, Boreas label convention), validated as a whole before
//! anything is written, then stored in one transaction.

use std::collections::HashMap;

use axum::Json;
use axum::extract::State;
use axum::http::StatusCode;
use radlab_core::boreas::labels::BoreasLabel;
use radlab_core::fusion::BoxClass;
use radlab_store::{now_us, sequences as seqs};
use serde_json::{Map, Value};

use radlab_store::users::Authored;

use super::AppState;
use super::extract::{ApiBody, ApiPath};
use super::types::{DetectionSetDto, DetectionUploadIn};
use crate::error::{ApiError, ApiResult, ErrorBody, UnprocessableKind};

/// Longest accepted view name.
const MAX_VIEW_LEN: usize = 200;

/// A validated request: the view and its frames (lidar timestamp, boxes).
#[derive(Debug)]
pub struct DetectionUpload {
    pub view: String,
    pub frames: Vec<(i64, Vec<BoreasLabel>)>,
}

fn invalid(message: String) -> ApiError {
    ApiError::Unprocessable(UnprocessableKind::InvalidDetections, message)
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

/// Why a box was refused: a wrong shape or JSON type (400) or a value of
/// the right type that is not acceptable (422).
#[derive(Debug)]
enum Bad {
    Shape(String),
    Value(String),
}

fn number(obj: &Map<String, Value>, key: &str) -> Result<Option<f64>, Bad> {
    match obj.get(key) {
        None | Some(Value::Null) => Ok(None),
        Some(Value::Number(n)) => match n.as_f64() {
            Some(v) if v.is_finite() => Ok(Some(v)),
            _ => Err(Bad::Value(format!(
                "field {key} is not a finite number ({n})"
            ))),
        },
        Some(other) => Err(Bad::Shape(format!(
            "field {key} must be a number, found {}",
            kind_of(other)
        ))),
    }
}

fn required(obj: &Map<String, Value>, key: &str) -> Result<f64, Bad> {
    number(obj, key)?.ok_or_else(|| Bad::Shape(format!("field {key} is missing")))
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
fn parse_box(v: &Value) -> Result<BoreasLabel, Bad> {
    let Value::Object(obj) = v else {
        return Err(Bad::Shape(format!(
            "must be an object, found {}",
            kind_of(v)
        )));
    };
    let class = match obj.get("class") {
        None => return Err(Bad::Shape("field class is missing".into())),
        Some(Value::String(s)) => s.clone(),
        Some(other) => {
            return Err(Bad::Shape(format!(
                "field class must be a string, found {}",
                kind_of(other)
            )));
        }
    };
    if BoxClass::parse(&class).is_none() {
        return Err(Bad::Value(format!(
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
            return Err(Bad::Value(format!(
                "field {key} must be a positive size in metres, found {s}"
            )));
        }
        size[k] = s;
    }
    let score = required(obj, "score")?;
    if !(0.0..=1.0).contains(&score) {
        return Err(Bad::Value(format!(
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
                Bad::Value(format!(
                    "field num_points must be a non-negative integer, found {n}"
                ))
            },
        )?),
        Some(other) => {
            return Err(Bad::Shape(format!(
                "field num_points must be a non-negative integer, found {}",
                kind_of(other)
            )));
        }
    };
    if let Some(t) = obj.get("t_us")
        && !(t.is_null() || t.is_i64())
    {
        return Err(Bad::Shape(format!(
            "field t_us must be an integer (us), found {}",
            kind_of(t)
        )));
    }
    let uuid = match obj.get("track_id") {
        None | Some(Value::Null) => "-".to_string(),
        Some(Value::String(s)) => s.clone(),
        Some(other) => {
            return Err(Bad::Shape(format!(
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
pub fn parse_upload(body: &[u8], frame_us: &[i64]) -> ApiResult<DetectionUpload> {
    let v: Value = serde_json::from_slice(body).map_err(|e| {
        ApiError::bad_request(format!(
            "request body (line {}, column {}): not JSON: {e}",
            e.line(),
            e.column()
        ))
    })?;
    let top = match &v {
        Value::Object(top) => top,
        other => {
            return Err(ApiError::bad_request(format!(
                "request body must be an object {{view, frames}}, found {}",
                kind_of(other)
            )));
        }
    };
    let view = match top.get("view") {
        Some(Value::String(s)) => s.clone(),
        None => return Err(ApiError::bad_request("request body: field view is missing")),
        Some(other) => {
            return Err(ApiError::bad_request(format!(
                "request body: field view must be a string, found {}",
                kind_of(other)
            )));
        }
    };
    check_view_name(&view).map_err(|m| ApiError::bad_request(format!("request body: {m}")))?;
    let frames = match top.get("frames") {
        Some(Value::Array(a)) => a,
        None => {
            return Err(ApiError::bad_request(format!(
                "view {view:?}: field frames is missing"
            )));
        }
        Some(other) => {
            return Err(ApiError::bad_request(format!(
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
            return Err(ApiError::bad_request(format!(
                "view {view:?}: frames[{i}] must be an object {{timestamp_us, boxes}}, found {}",
                kind_of(f)
            )));
        };
        let t_us = match f.get("timestamp_us") {
            Some(t) if t.is_i64() => t.as_i64().expect("checked"),
            None => {
                return Err(ApiError::bad_request(format!(
                    "view {view:?}: frames[{i}]: field timestamp_us is missing"
                )));
            }
            Some(other) => {
                return Err(ApiError::bad_request(format!(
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
                return Err(ApiError::bad_request(format!(
                    "{at}: field boxes is missing"
                )));
            }
            Some(other) => {
                return Err(ApiError::bad_request(format!(
                    "{at}: field boxes must be an array, found {}",
                    kind_of(other)
                )));
            }
        };
        let mut labels = Vec::with_capacity(boxes.len());
        for (j, b) in boxes.iter().enumerate() {
            let label = parse_box(b).map_err(|e| match e {
                Bad::Shape(m) => ApiError::bad_request(format!("{at}, boxes[{j}]: {m}")),
                Bad::Value(m) => invalid(format!("{at}, boxes[{j}]: {m}")),
            })?;
            labels.push(label);
        }
        out.push((t_us, labels));
    }
    Ok(DetectionUpload { view, frames: out })
}

#[utoipa::path(post, path = "/api/v1/sequences/{id}/detections", params(("id" = i64, Path, description = "sequence id")),
    request_body(content = DetectionUploadIn, content_type = "application/json",
        description = "one detector view, lidar frame, Boreas label convention (length axis (cos yaw, -sin yaw)): {view, frames: [{timestamp_us, boxes: [{class, x, y, z, l, w, h, yaw, score, num_points?, ...}]}]}; view matches [A-Za-z0-9._-]+; every timestamp_us is a lidar frame of the sequence, each given once; class one of Car, Pedestrian, Cyclist, Misc; l, w, h > 0 m; score in [0, 1]; other radlab-json box keys accepted and ignored. Bodies up to 512 MiB."),
    responses((status = 201, description = "the detection set; it is listed by /sequences/{id}/detection-sets, used by the fuse stage and fires on_new_detections schedules", body = DetectionSetDto),
              (status = 400, description = "not JSON or a wrong shape or type; the message names the view, frames[i] (timestamp_us) and boxes[j] field", body = ErrorBody),
              (status = 404, description = "no such sequence", body = ErrorBody),
              (status = 409, description = "the view exists for this sequence already", body = ErrorBody),
              (status = 413, description = "a body over 512 MiB", body = ErrorBody),
              (status = 422, description = "a value out of range, an unknown class or a timestamp that is no lidar frame of the sequence; named as for 400. Nothing is stored on any error", body = ErrorBody)))]
pub async fn create(
    State(state): State<AppState>,
    caller: crate::auth::Caller,
    ApiPath(id): ApiPath<i64>,
    ApiBody(body): ApiBody,
) -> ApiResult<(StatusCode, Json<DetectionSetDto>)> {
    seqs::get_sequence(&state.store.pool, id).await?;
    let frame_us = {
        let mut conn = state.conn().await?;
        seqs::lidar_frame_timestamps(&mut conn, id).await?
    };
    if frame_us.is_empty() {
        return Err(invalid(format!(
            "sequence {id} has no lidar frames, so it cannot hold lidar detections"
        )));
    }
    // Parsing a large body is CPU work: off the async runtime.
    let upload = tokio::task::spawn_blocking(move || parse_upload(&body, &frame_us)).await??;
    let mut tx = state.begin().await?;
    let set_id =
        seqs::insert_detection_set(&mut tx, id, &upload.view, &upload.frames, now_us()).await?;
    radlab_store::users::set_author(&mut *tx, Authored::DetectionSet(set_id), caller.user_id)
        .await?;
    tx.commit().await.map_err(radlab_store::Error::from)?;
    let row = seqs::get_detection_set(&state.store.pool, set_id).await?;
    Ok((StatusCode::CREATED, Json(row.into())))
}

#[cfg(test)]
mod tests {
    use super::*;

    const FRAMES: [i64; 3] = [100, 200, 300];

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
            assert_eq!(e.status().as_u16(), status, "{key}: {}", e.message());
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
        assert_eq!(e.status().as_u16(), 422);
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
            assert_eq!(e.status().as_u16(), 400, "{view:?}");
            assert!(
                e.message().contains("field view"),
                "{view:?}: {}",
                e.message()
            );
        }
        assert!(check_view_name("pvrcnn-anchor_sweeps2_tta1").is_ok());
    }
}
