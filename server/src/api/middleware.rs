//! The middleware every response passes: a request id, the documented error
//! shape for errors that come from layers and the router (404, 405, 408,
//! 413, ...) rather than from handlers, and a catch-panic handler.

use std::any::Any;

use axum::extract::Request;
use axum::http::header::{ALLOW, CONTENT_TYPE};
use axum::http::{HeaderValue, StatusCode};
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};

use crate::error::{ApiError, REQUEST_ID, new_request_id};

/// Response header carrying the request id (also accepted on requests:
/// up to 64 characters of `[A-Za-z0-9._-]`).
pub const REQUEST_ID_HEADER: &str = "x-request-id";

fn accepted_id(v: &HeaderValue) -> Option<String> {
    let s = v.to_str().ok()?;
    (!s.is_empty()
        && s.len() <= 64
        && s.chars()
            .all(|c| c.is_ascii_alphanumeric() || matches!(c, '.' | '_' | '-')))
    .then(|| s.to_string())
}

/// Gives every request an id (the client's `x-request-id` when it is
/// sane, else a fresh one), visible to handlers and error responses through
/// [`REQUEST_ID`], and answers it in `x-request-id`.
pub async fn request_id(req: Request, next: Next) -> Response {
    let id = req
        .headers()
        .get(REQUEST_ID_HEADER)
        .and_then(accepted_id)
        .unwrap_or_else(new_request_id);
    let mut r = REQUEST_ID.scope(id.clone(), next.run(req)).await;
    if let Ok(h) = HeaderValue::from_str(&id) {
        r.headers_mut().insert(REQUEST_ID_HEADER, h);
    }
    r
}

fn is_json(r: &Response) -> bool {
    r.headers()
        .get(CONTENT_TYPE)
        .and_then(|v| v.to_str().ok())
        .is_some_and(|ct| ct.starts_with("application/json"))
}

/// Rewrites every error response that is not JSON yet (the router's 404
/// and 405, the timeout's 408, the body limit's 413, ...) to the documented
/// shape, keeping its status.
pub async fn error_shape(req: Request, next: Next) -> Response {
    let method = req.method().clone();
    let path = req.uri().path().to_string();
    let r = next.run(req).await;
    let status = r.status();
    if !(status.is_client_error() || status.is_server_error()) || is_json(&r) {
        return r;
    }
    let what = format!("{method} {path}");
    let allow = r.headers().get(ALLOW).cloned();
    let e = match status {
        StatusCode::NOT_FOUND => ApiError::not_found(format!("no route {what}")),
        StatusCode::METHOD_NOT_ALLOWED => ApiError::MethodNotAllowed(format!(
            "{method} is not allowed on {path} (allowed: {})",
            allow
                .as_ref()
                .and_then(|a| a.to_str().ok())
                .unwrap_or("none")
        )),
        StatusCode::REQUEST_TIMEOUT => ApiError::Timeout(format!(
            "{what} took longer than the server's {} s timeout",
            super::REQUEST_TIMEOUT.as_secs()
        )),
        StatusCode::PAYLOAD_TOO_LARGE => ApiError::PayloadTooLarge(super::too_large_message(&what)),
        StatusCode::UNSUPPORTED_MEDIA_TYPE => {
            ApiError::UnsupportedMediaType(format!("{what}: unsupported content type"))
        }
        s if s.is_server_error() => {
            ApiError::internal(format!("{what} answered {s} without a body"))
        }
        s => ApiError::bad_request(format!(
            "{what}: {}",
            s.canonical_reason().unwrap_or("client error")
        )),
    };
    let mut out = e.into_response();
    // Keep the status of a 4xx the error enum has no variant for (406, ...).
    *out.status_mut() = status;
    if let Some(a) = allow {
        out.headers_mut().insert(ALLOW, a);
    }
    out
}

/// The answer to a handler that panicked: a 500 in the documented shape,
/// the panic message logged with the request id.
pub fn panic_response(err: Box<dyn Any + Send + 'static>) -> Response {
    let msg = err
        .downcast_ref::<String>()
        .cloned()
        .or_else(|| err.downcast_ref::<&str>().map(|s| s.to_string()))
        .unwrap_or_else(|| "a panic without a message".into());
    ApiError::internal(format!("handler panicked: {msg}")).into_response()
}
