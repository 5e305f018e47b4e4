//! The one place where errors become HTTP responses.
//!
//! Every error of the API is an [`ApiError`] variant; [`ApiError::meta`] is
//! the only mapping to a status and a `code` (the codes are the fixed
//! strings of [`CODES`]). Every error response has the documented shape
//! `{"error": {"code", "message"}}` (plus `field` when one request field or
//! parameter is at fault). A 500 answers a generic message with the request
//! id and logs its cause under that id; no database text or server path
//! reaches the client.

use std::sync::atomic::{AtomicU64, Ordering};

use axum::Json;
use axum::http::{HeaderValue, StatusCode};
use axum::response::{IntoResponse, Response};
use serde::Serialize;

/// Which 409 it is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ConflictKind {
    /// A unique name or key exists already.
    Exists,
    /// A job's lease was released or lost.
    Released,
    /// A job was cancelled.
    Cancelled,
    /// The Doppler estimator rejected the scan.
    EgoRejected,
    /// The ego-doppler job has not run for the scan.
    EgoNotEstimated,
    /// The sequence has no radar poses.
    NoRadarPoses,
    /// An edit based on a stale scan state (the body carries the current one).
    EditConflict,
    /// An edit of a published (immutable) version.
    VersionPublished,
    /// An undo whose boxes changed since the edit, or an edit undone already.
    UndoConflict,
    /// A merge of two tracks with a box on the same scan.
    TrackOverlap,
    /// The review-queue job has not run for the version.
    QueueNotComputed,
}

/// Which 422 it is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum UnprocessableKind {
    /// Well-formed but not acceptable in this state (generic).
    Unprocessable,
    /// A file or document that does not follow its format.
    InvalidFormat,
    /// A value of the right type out of its range.
    InvalidValue,
    /// A detections body with a bad value (scan, box and field named).
    InvalidDetections,
}

/// An error answered as `{"error": {"code", "message"}}` with a status.
#[derive(Debug)]
pub enum ApiError {
    /// 400: a malformed request; `field` names the parameter or body field.
    BadRequest {
        field: Option<String>,
        message: String,
    },
    /// 401: no token or a bad one.
    Unauthenticated(String),
    /// 403: a role too low.
    Forbidden(String),
    /// 403: an ingest path outside the allowed roots.
    PathNotAllowed(String),
    /// 404: no such resource or route.
    NotFound(String),
    /// 405: the route exists, the method does not.
    MethodNotAllowed(String),
    /// 408: the request took longer than the server's timeout.
    Timeout(String),
    /// 409 with its kind.
    Conflict(ConflictKind, String),
    /// 409: a sequence file changed since ingest.
    FileChanged(String),
    /// 410: a sequence file is gone since ingest (named relative to the
    /// sequence root).
    FileMissing(String),
    /// 413: the request body passed the route's limit.
    PayloadTooLarge(String),
    /// 415: a JSON route got another content type.
    UnsupportedMediaType(String),
    /// 428: a conditional request (an edit) without `If-Match`.
    PreconditionRequired(String),
    /// 422 with its kind.
    Unprocessable(UnprocessableKind, String),
    /// 500: `cause` is logged with the request id, never answered.
    Internal { cause: String },
    /// 503 with `Retry-After`: the database or disk cannot take the write
    /// now (locked past the busy timeout, read-only, full); nothing was
    /// written, and the same request can succeed later.
    Unavailable(radlab_store::Unavailable, String),
}

/// Every `(status, code)` an error response can carry.
pub const CODES: [(u16, &str); 31] = [
    (400, "bad_request"),
    (401, "unauthenticated"),
    (403, "forbidden"),
    (403, "path_not_allowed"),
    (404, "not_found"),
    (405, "method_not_allowed"),
    (408, "timeout"),
    (409, "conflict"),
    (409, "released"),
    (409, "cancelled"),
    (409, "ego_rejected"),
    (409, "ego_not_estimated"),
    (409, "no_radar_poses"),
    (409, "file_changed"),
    (409, "edit_conflict"),
    (409, "version_published"),
    (409, "undo_conflict"),
    (409, "track_overlap"),
    (409, "queue_not_computed"),
    (410, "file_missing"),
    (413, "payload_too_large"),
    (415, "unsupported_media_type"),
    (422, "unprocessable"),
    (422, "invalid_format"),
    (422, "invalid_value"),
    (422, "invalid_detections"),
    (428, "precondition_required"),
    (500, "internal"),
    (503, "database_busy"),
    (503, "database_read_only"),
    (503, "storage_full"),
];

tokio::task_local! {
    /// The id of the request being answered (set by the request-id middleware).
    pub static REQUEST_ID: String;
}

/// The current request's id, or a fresh one outside a request.
pub fn current_request_id() -> String {
    REQUEST_ID
        .try_with(Clone::clone)
        .unwrap_or_else(|_| new_request_id())
}

/// A process-unique request id: the server's start time and a counter, hex.
pub fn new_request_id() -> String {
    static NEXT: AtomicU64 = AtomicU64::new(0);
    static START: std::sync::OnceLock<u64> = std::sync::OnceLock::new();
    let start = *START.get_or_init(|| radlab_store::now_us() as u64);
    let n = NEXT.fetch_add(1, Ordering::Relaxed);
    format!("{:x}-{n:x}", start & 0xffff_ffff_ffff)
}

/// The body of every error response (closed: nothing beside `error`, so
/// that a body with more, such as an edit conflict's `current`, is told
/// apart from it).
#[derive(Debug, Serialize, utoipa::ToSchema)]
#[serde(deny_unknown_fields)]
pub struct ErrorBody {
    pub error: ErrorDetail,
}

/// `code`: one of the fixed codes; `message`: what was wrong, naming the
/// field, parameter, file or id; `field`: the parameter or body field at
/// fault, when there is one.
#[derive(Debug, Serialize, utoipa::ToSchema)]
pub struct ErrorDetail {
    pub code: String,
    pub message: String,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub field: Option<String>,
}

impl ApiError {
    /// The one mapping to status and code.
    pub fn meta(&self) -> (StatusCode, &'static str) {
        use ConflictKind as C;
        use UnprocessableKind as U;
        match self {
            ApiError::BadRequest { .. } => (StatusCode::BAD_REQUEST, "bad_request"),
            ApiError::Unauthenticated(_) => (StatusCode::UNAUTHORIZED, "unauthenticated"),
            ApiError::Forbidden(_) => (StatusCode::FORBIDDEN, "forbidden"),
            ApiError::PathNotAllowed(_) => (StatusCode::FORBIDDEN, "path_not_allowed"),
            ApiError::NotFound(_) => (StatusCode::NOT_FOUND, "not_found"),
            ApiError::MethodNotAllowed(_) => (StatusCode::METHOD_NOT_ALLOWED, "method_not_allowed"),
            ApiError::Timeout(_) => (StatusCode::REQUEST_TIMEOUT, "timeout"),
            ApiError::Conflict(kind, _) => (
                StatusCode::CONFLICT,
                match kind {
                    C::Exists => "conflict",
                    C::Released => "released",
                    C::Cancelled => "cancelled",
                    C::EgoRejected => "ego_rejected",
                    C::EgoNotEstimated => "ego_not_estimated",
                    C::NoRadarPoses => "no_radar_poses",
                    C::EditConflict => "edit_conflict",
                    C::VersionPublished => "version_published",
                    C::UndoConflict => "undo_conflict",
                    C::TrackOverlap => "track_overlap",
                    C::QueueNotComputed => "queue_not_computed",
                },
            ),
            ApiError::FileChanged(_) => (StatusCode::CONFLICT, "file_changed"),
            ApiError::FileMissing(_) => (StatusCode::GONE, "file_missing"),
            ApiError::PayloadTooLarge(_) => (StatusCode::PAYLOAD_TOO_LARGE, "payload_too_large"),
            ApiError::UnsupportedMediaType(_) => {
                (StatusCode::UNSUPPORTED_MEDIA_TYPE, "unsupported_media_type")
            }
            ApiError::PreconditionRequired(_) => {
                (StatusCode::PRECONDITION_REQUIRED, "precondition_required")
            }
            ApiError::Unprocessable(kind, _) => (
                StatusCode::UNPROCESSABLE_ENTITY,
                match kind {
                    U::Unprocessable => "unprocessable",
                    U::InvalidFormat => "invalid_format",
                    U::InvalidValue => "invalid_value",
                    U::InvalidDetections => "invalid_detections",
                },
            ),
            ApiError::Internal { .. } => (StatusCode::INTERNAL_SERVER_ERROR, "internal"),
            ApiError::Unavailable(kind, _) => (StatusCode::SERVICE_UNAVAILABLE, kind.code()),
        }
    }

    pub fn status(&self) -> StatusCode {
        self.meta().0
    }

    pub fn code(&self) -> &'static str {
        self.meta().1
    }

    /// The message the client sees (for a 500: generic, without the cause).
    pub fn message(&self) -> String {
        match self {
            ApiError::BadRequest { message, .. }
            | ApiError::Unauthenticated(message)
            | ApiError::Forbidden(message)
            | ApiError::PathNotAllowed(message)
            | ApiError::NotFound(message)
            | ApiError::MethodNotAllowed(message)
            | ApiError::Timeout(message)
            | ApiError::Conflict(_, message)
            | ApiError::FileChanged(message)
            | ApiError::FileMissing(message)
            | ApiError::PayloadTooLarge(message)
            | ApiError::UnsupportedMediaType(message)
            | ApiError::PreconditionRequired(message)
            | ApiError::Unprocessable(_, message)
            | ApiError::Unavailable(_, message) => message.clone(),
            ApiError::Internal { .. } => "internal server error; the cause is in the server log \
                                          under this request id"
                .to_string(),
        }
    }

    /// Seconds a client should wait before retrying (503 only).
    pub fn retry_after_s(&self) -> Option<u64> {
        match self {
            ApiError::Unavailable(radlab_store::Unavailable::Busy, _) => Some(1),
            ApiError::Unavailable(_, _) => Some(30),
            _ => None,
        }
    }

    /// A 400 without a named field.
    pub fn bad_request(message: impl Into<String>) -> Self {
        ApiError::BadRequest {
            field: None,
            message: message.into(),
        }
    }

    /// A 400 naming `field` (a parameter or a body field path).
    pub fn bad_field(field: impl Into<String>, message: impl Into<String>) -> Self {
        ApiError::BadRequest {
            field: Some(field.into()),
            message: message.into(),
        }
    }

    pub fn not_found(message: impl Into<String>) -> Self {
        ApiError::NotFound(message.into())
    }

    pub fn conflict(kind: ConflictKind, message: impl Into<String>) -> Self {
        ApiError::Conflict(kind, message.into())
    }

    pub fn unprocessable(message: impl Into<String>) -> Self {
        ApiError::Unprocessable(UnprocessableKind::Unprocessable, message.into())
    }

    /// A 500; `cause` goes to the log only.
    pub fn internal(cause: impl std::fmt::Display) -> Self {
        ApiError::Internal {
            cause: cause.to_string(),
        }
    }

    /// The documented body of this error, for the request `request_id`.
    pub fn body(&self, request_id: &str) -> ErrorBody {
        let (_, code) = self.meta();
        let message = match self {
            ApiError::Internal { .. } => format!("{} (request id {request_id})", self.message()),
            _ => self.message(),
        };
        let field = match self {
            ApiError::BadRequest { field, .. } => field.clone(),
            _ => None,
        };
        ErrorBody {
            error: ErrorDetail {
                code: code.to_string(),
                message,
                field,
            },
        }
    }
}

impl std::fmt::Display for ApiError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}: {}", self.code(), self.message())
    }
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        let request_id = current_request_id();
        if let ApiError::Internal { cause } = &self {
            tracing::error!(request_id = %request_id, cause = %cause, "internal error");
        }
        if let ApiError::Unavailable(kind, message) = &self {
            tracing::warn!(request_id = %request_id, ?kind, %message, "write refused: storage unavailable");
        }
        let body = self.body(&request_id);
        let mut r = (self.status(), Json(body)).into_response();
        if let Some(s) = self.retry_after_s() {
            r.headers_mut()
                .insert(axum::http::header::RETRY_AFTER, HeaderValue::from(s));
        }
        if let Ok(h) = HeaderValue::from_str(&request_id) {
            r.headers_mut().insert("x-request-id", h);
        }
        r
    }
}

impl From<radlab_core::Error> for ApiError {
    fn from(e: radlab_core::Error) -> Self {
        use radlab_core::Error as E;
        let kind = match &e {
            E::Format { .. } => UnprocessableKind::InvalidFormat,
            E::Invalid { .. } => UnprocessableKind::InvalidValue,
        };
        ApiError::Unprocessable(kind, e.to_string())
    }
}

impl From<radlab_store::Error> for ApiError {
    fn from(e: radlab_store::Error) -> Self {
        use radlab_store::Error as E;
        if let Some(kind) = e.unavailable() {
            tracing::warn!(cause = %e, "storage unavailable");
            return ApiError::Unavailable(kind, kind.message().to_string());
        }
        match &e {
            E::NotFound { .. } => ApiError::NotFound(e.to_string()),
            E::Conflict(_) => ApiError::Conflict(ConflictKind::Exists, e.to_string()),
            E::FileChanged { .. } => ApiError::FileChanged(e.to_string()),
            E::FileMissing { .. } => ApiError::FileMissing(e.to_string()),
            E::Core(_) => ApiError::unprocessable(e.to_string()),
            E::Io { .. }
            | E::Db(_)
            | E::Migrate(_)
            | E::Blob(_)
            | E::Corrupt { .. }
            | E::Config(_) => ApiError::internal(e),
        }
    }
}

impl From<radlab_workers::Error> for ApiError {
    fn from(e: radlab_workers::Error) -> Self {
        use radlab_workers::Error as E;
        match e {
            E::Store(s) => s.into(),
            E::Core(c) => c.into(),
            E::Input { .. } => ApiError::unprocessable(e.to_string()),
            E::PathNotAllowed { .. } => ApiError::PathNotAllowed(e.to_string()),
            E::Params { ref field, .. } => ApiError::bad_field(field.clone(), e.to_string()),
            E::Released | E::LeaseLost => ApiError::Conflict(ConflictKind::Released, e.to_string()),
            E::Cancelled => ApiError::Conflict(ConflictKind::Cancelled, e.to_string()),
            E::Internal(_) => ApiError::internal(e),
        }
    }
}

impl From<tokio::task::JoinError> for ApiError {
    /// A blocking task that panicked or was cancelled.
    fn from(e: tokio::task::JoinError) -> Self {
        ApiError::internal(format!("blocking task failed: {e}"))
    }
}

/// Result alias of handlers.
pub type ApiResult<T> = Result<T, ApiError>;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_internal_error_answers_no_cause_text() {
        let cause =
            "error returned from database: no such table: label_boxes at /srv/radlab/radlab.db";
        let e = ApiError::internal(cause);
        assert_eq!(e.status(), StatusCode::INTERNAL_SERVER_ERROR);
        let body = serde_json::to_string(&e.body("abc-1")).unwrap();
        assert!(!body.contains("no such table"), "{body}");
        assert!(!body.contains("/srv"), "{body}");
        assert!(body.contains("abc-1"), "{body}");
        let v: serde_json::Value = serde_json::from_str(&body).unwrap();
        assert_eq!(v["error"]["code"], "internal");
        // Through the store error, too.
        let store = radlab_store::Error::Corrupt {
            table: "sequences",
            column: "calibration_json",
            message: cause.into(),
        };
        let e = ApiError::from(store);
        let body = serde_json::to_string(&e.body("x")).unwrap();
        assert!(
            !body.contains("calibration_json") && !body.contains("/srv"),
            "{body}"
        );
    }

    #[test]
    fn every_variant_maps_to_a_listed_code() {
        use ConflictKind as C;
        use UnprocessableKind as U;
        let all = [
            ApiError::bad_request("m"),
            ApiError::Unauthenticated("m".into()),
            ApiError::Forbidden("m".into()),
            ApiError::PathNotAllowed("m".into()),
            ApiError::not_found("m"),
            ApiError::MethodNotAllowed("m".into()),
            ApiError::Timeout("m".into()),
            ApiError::conflict(C::Exists, "m"),
            ApiError::conflict(C::Released, "m"),
            ApiError::conflict(C::Cancelled, "m"),
            ApiError::conflict(C::EgoRejected, "m"),
            ApiError::conflict(C::EgoNotEstimated, "m"),
            ApiError::conflict(C::NoRadarPoses, "m"),
            ApiError::FileChanged("m".into()),
            ApiError::conflict(C::EditConflict, "m"),
            ApiError::conflict(C::VersionPublished, "m"),
            ApiError::conflict(C::UndoConflict, "m"),
            ApiError::conflict(C::TrackOverlap, "m"),
            ApiError::conflict(C::QueueNotComputed, "m"),
            ApiError::FileMissing("m".into()),
            ApiError::PayloadTooLarge("m".into()),
            ApiError::UnsupportedMediaType("m".into()),
            ApiError::Unprocessable(U::Unprocessable, "m".into()),
            ApiError::Unprocessable(U::InvalidFormat, "m".into()),
            ApiError::Unprocessable(U::InvalidValue, "m".into()),
            ApiError::Unprocessable(U::InvalidDetections, "m".into()),
            ApiError::PreconditionRequired("m".into()),
            ApiError::internal("m"),
            ApiError::Unavailable(radlab_store::Unavailable::Busy, "m".into()),
            ApiError::Unavailable(radlab_store::Unavailable::ReadOnly, "m".into()),
            ApiError::Unavailable(radlab_store::Unavailable::Full, "m".into()),
        ];
        let got: Vec<(u16, &str)> = all
            .iter()
            .map(|e| (e.status().as_u16(), e.code()))
            .collect();
        assert_eq!(got, CODES.to_vec());
    }
}
