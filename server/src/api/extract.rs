//! Extractors whose rejections are [`ApiError`]s naming the parameter or
//! field: `ApiPath`, `ApiQuery`, `ApiJson` (and `ApiJsonOrEmpty`) and
//! `ApiBody`. Handlers use these, never axum's own, so that no rejection
//! answers text/plain.

use axum::body::Bytes;
use axum::extract::{FromRequest, FromRequestParts, Path, RawPathParams, Request};
use axum::http::header::CONTENT_TYPE;
use axum::http::request::Parts;
use serde::de::DeserializeOwned;

use crate::error::{ApiError, ApiResult};

/// A path parameter (or a tuple of them).
#[derive(Debug)]
pub struct ApiPath<T>(pub T);

/// A typed query string.
#[derive(Debug)]
pub struct ApiQuery<T>(pub T);

/// A JSON body (content type `application/json` or `*+json`).
#[derive(Debug)]
pub struct ApiJson<T>(pub T);

/// A JSON body that may also be empty (then `T::default()`).
#[derive(Debug)]
pub struct ApiJsonOrEmpty<T>(pub T);

/// The raw body, within the route's limit.
#[derive(Debug)]
pub struct ApiBody(pub Bytes);

fn describe_type(t: &str) -> String {
    match t {
        "i64" | "i32" | "u64" | "u32" | "usize" => format!("an integer ({t})"),
        "f64" | "f32" => "a number".to_string(),
        "bool" => "true or false".to_string(),
        other => other.to_string(),
    }
}

impl<T, S> FromRequestParts<S> for ApiPath<T>
where
    T: DeserializeOwned + Send,
    S: Send + Sync,
{
    type Rejection = ApiError;

    async fn from_request_parts(parts: &mut Parts, state: &S) -> ApiResult<Self> {
        use axum::extract::path::ErrorKind as K;
        use axum::extract::rejection::PathRejection as R;
        let rej = match Path::<T>::from_request_parts(parts, state).await {
            Ok(Path(v)) => return Ok(ApiPath(v)),
            Err(r) => r,
        };
        let raw: Vec<(String, String)> = RawPathParams::from_request_parts(parts, state)
            .await
            .map(|p| {
                p.iter()
                    .map(|(k, v)| (k.to_string(), v.to_string()))
                    .collect()
            })
            .unwrap_or_default();
        let path = parts.uri.path().to_string();
        match rej {
            R::FailedToDeserializePathParams(e) => {
                let (key, value, expected) = match e.kind() {
                    K::ParseErrorAtKey {
                        key,
                        value,
                        expected_type,
                    } => (key.clone(), value.clone(), describe_type(expected_type)),
                    K::ParseErrorAtIndex {
                        index,
                        value,
                        expected_type,
                    } => (
                        raw.get(*index)
                            .map(|(k, _)| k.clone())
                            .unwrap_or_else(|| index.to_string()),
                        value.clone(),
                        describe_type(expected_type),
                    ),
                    K::ParseError {
                        value,
                        expected_type,
                    } => (
                        raw.iter()
                            .find(|(_, v)| v == value)
                            .map(|(k, _)| k.clone())
                            .unwrap_or_else(|| "id".into()),
                        value.clone(),
                        describe_type(expected_type),
                    ),
                    K::InvalidUtf8InPathParam { key } => {
                        return Err(ApiError::bad_field(
                            key.clone(),
                            format!("path parameter {key} of {path} is not valid UTF-8"),
                        ));
                    }
                    other => {
                        return Err(ApiError::bad_request(format!("path {path}: {other}")));
                    }
                };
                Err(ApiError::bad_field(
                    key.clone(),
                    format!("path parameter {key} of {path}: {value:?} is not {expected}"),
                ))
            }
            other => Err(ApiError::internal(format!("path {path}: {other}"))),
        }
    }
}

impl<T, S> FromRequestParts<S> for ApiQuery<T>
where
    T: DeserializeOwned + Send,
    S: Send + Sync,
{
    type Rejection = ApiError;

    async fn from_request_parts(parts: &mut Parts, _state: &S) -> ApiResult<Self> {
        let query = parts.uri.query().unwrap_or_default();
        parse_query(query).map(ApiQuery)
    }
}

/// Deserialises a query string, naming the parameter and its value on error.
pub fn parse_query<T: DeserializeOwned>(query: &str) -> ApiResult<T> {
    let de = serde_urlencoded::Deserializer::new(form_urlencoded::parse(query.as_bytes()));
    serde_path_to_error::deserialize(de).map_err(|e| {
        let key = e.path().to_string();
        let inner = e.into_inner();
        let value = form_urlencoded::parse(query.as_bytes())
            .find(|(k, _)| *k == key)
            .map(|(_, v)| v.into_owned());
        match value {
            Some(v) if key != "." => ApiError::bad_field(
                key.clone(),
                format!("query parameter {key}: {v:?}: {inner}"),
            ),
            _ => ApiError::bad_request(format!("query string: {inner}")),
        }
    })
}

/// The body of `req` within the route's limit; 413 past it.
async fn read_body<S: Send + Sync>(req: Request, state: &S) -> ApiResult<Bytes> {
    let what = format!("{} {}", req.method(), req.uri().path());
    Bytes::from_request(req, state).await.map_err(|rej| {
        if rej.status() == axum::http::StatusCode::PAYLOAD_TOO_LARGE {
            ApiError::PayloadTooLarge(super::too_large_message(&what))
        } else {
            ApiError::bad_request(format!("request body of {what} could not be read: {rej}"))
        }
    })
}

fn check_json_content_type(req: &Request) -> ApiResult<()> {
    let ct = req
        .headers()
        .get(CONTENT_TYPE)
        .and_then(|v| v.to_str().ok())
        .unwrap_or("");
    let mime = ct
        .split(';')
        .next()
        .unwrap_or("")
        .trim()
        .to_ascii_lowercase();
    if mime == "application/json" || (mime.starts_with("application/") && mime.ends_with("+json")) {
        Ok(())
    } else if ct.is_empty() {
        Err(ApiError::UnsupportedMediaType(
            "request body: no content-type; send content-type: application/json".into(),
        ))
    } else {
        Err(ApiError::UnsupportedMediaType(format!(
            "request body: content-type {ct:?} is not application/json"
        )))
    }
}

/// Deserialises a JSON body, naming the field (as a path such as
/// `params.fuse.method`) or the line and column of a syntax error.
pub fn parse_json<T: DeserializeOwned>(bytes: &[u8]) -> ApiResult<T> {
    let mut de = serde_json::Deserializer::from_slice(bytes);
    let v: T = serde_path_to_error::deserialize(&mut de).map_err(|e| {
        let field = e.path().to_string();
        let inner = e.into_inner();
        if inner.is_data() && field != "." {
            ApiError::bad_field(
                field.clone(),
                format!("request body field {field}: {inner}"),
            )
        } else if inner.is_data() {
            ApiError::bad_request(format!("request body: {inner}"))
        } else {
            ApiError::bad_request(format!("request body is not JSON: {inner}"))
        }
    })?;
    de.end()
        .map_err(|e| ApiError::bad_request(format!("request body: trailing characters: {e}")))?;
    Ok(v)
}

impl<T, S> FromRequest<S> for ApiJson<T>
where
    T: DeserializeOwned + Send,
    S: Send + Sync,
{
    type Rejection = ApiError;

    async fn from_request(req: Request, state: &S) -> ApiResult<Self> {
        check_json_content_type(&req)?;
        let bytes = read_body(req, state).await?;
        parse_json(&bytes).map(ApiJson)
    }
}

impl<T, S> FromRequest<S> for ApiJsonOrEmpty<T>
where
    T: DeserializeOwned + Default + Send,
    S: Send + Sync,
{
    type Rejection = ApiError;

    async fn from_request(req: Request, state: &S) -> ApiResult<Self> {
        let has_type = req.headers().contains_key(CONTENT_TYPE);
        if has_type {
            check_json_content_type(&req)?;
        }
        let bytes = read_body(req, state).await?;
        if bytes.iter().all(u8::is_ascii_whitespace) {
            return Ok(ApiJsonOrEmpty(T::default()));
        }
        if !has_type {
            return Err(ApiError::UnsupportedMediaType(
                "request body: no content-type; send content-type: application/json".into(),
            ));
        }
        parse_json(&bytes).map(ApiJsonOrEmpty)
    }
}

impl<S> FromRequest<S> for ApiBody
where
    S: Send + Sync,
{
    type Rejection = ApiError;

    async fn from_request(req: Request, state: &S) -> ApiResult<Self> {
        read_body(req, state).await.map(ApiBody)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde::Deserialize;

    #[derive(Debug, Deserialize)]
    #[serde(deny_unknown_fields)]
    #[allow(dead_code)]
    struct Q {
        offset: Option<i64>,
        limit: Option<i64>,
    }

    #[derive(Debug, Deserialize)]
    #[serde(deny_unknown_fields)]
    #[allow(dead_code)]
    struct Inner {
        method: String,
    }

    #[derive(Debug, Deserialize)]
    #[serde(deny_unknown_fields)]
    #[allow(dead_code)]
    struct B {
        kind: String,
        inner: Option<Inner>,
    }

    #[test]
    fn query_errors_name_the_parameter_and_value() {
        for (q, key) in [("offset=abc", "offset"), ("limit=1e3", "limit")] {
            let e = parse_query::<Q>(q).unwrap_err();
            let msg = e.message();
            assert_eq!(e.status().as_u16(), 400, "{msg}");
            assert!(msg.contains(&format!("query parameter {key}")), "{msg}");
            assert!(matches!(e, ApiError::BadRequest { field: Some(ref f), .. } if f == key));
        }
        let e = parse_query::<Q>("bogus=1").unwrap_err();
        assert!(e.message().contains("bogus"), "{}", e.message());
        assert!(parse_query::<Q>("offset=3&limit=7").is_ok());
    }

    #[test]
    fn json_errors_name_the_field_path() {
        let e = parse_json::<B>(br#"{"kind": "x", "inner": {"method": 3}}"#).unwrap_err();
        assert!(e.message().contains("inner.method"), "{}", e.message());
        let e = parse_json::<B>(br#"{"kind": "x", "inner": {"bogus": 1}}"#).unwrap_err();
        assert!(e.message().contains("bogus"), "{}", e.message());
        let e = parse_json::<B>(b"{not json").unwrap_err();
        assert!(e.message().contains("not JSON"), "{}", e.message());
        let e = parse_json::<B>(br#"{"kind": "x"} {}"#).unwrap_err();
        assert!(e.message().contains("trailing"), "{}", e.message());
    }
}
