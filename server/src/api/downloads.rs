//! Large downloads: exports written to a temporary folder and streamed
//! (a file as it is, a folder as a deterministic tar with its length known
//! up front), the folder removed when the response body is dropped; and
//! materialised files served with range requests.

use std::path::{Path, PathBuf};

use axum::body::{Body, Bytes};
use axum::http::{HeaderMap, HeaderValue, Request, header};
use axum::response::{IntoResponse, Response};
use tower::ServiceExt as _;

use crate::error::{ApiError, ApiResult};

/// A folder removed when dropped.
#[derive(Debug)]
pub struct TempDir(pub PathBuf);

impl TempDir {
    /// A new empty folder below `<data_dir>/tmp`.
    pub fn new(data_dir: &Path, what: &str) -> ApiResult<TempDir> {
        static N: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
        let n = N.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        let dir = data_dir.join("tmp").join(format!(
            "{what}-{}-{}-{n}",
            std::process::id(),
            radlab_store::now_us()
        ));
        std::fs::create_dir_all(&dir)
            .map_err(|e| ApiError::internal(format!("cannot create {}: {e}", dir.display())))?;
        Ok(TempDir(dir))
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

fn attachment(r: &mut Response, content_type: &str, file_name: &str, len: Option<u64>) {
    let h = r.headers_mut();
    if let Ok(v) = HeaderValue::from_str(content_type) {
        h.insert(header::CONTENT_TYPE, v);
    }
    if let Ok(v) = HeaderValue::from_str(&format!("attachment; filename=\"{file_name}\"")) {
        h.insert(header::CONTENT_DISPOSITION, v);
    }
    if let Some(n) = len
        && let Ok(v) = HeaderValue::from_str(&n.to_string())
    {
        h.insert(header::CONTENT_LENGTH, v);
    }
}

/// How long a download handler waits for its export before it answers
/// (an export that fails early, on a bad input, is answered as an error;
/// one that takes longer streams its bytes when they are ready, so the
/// request timeout does not cut a long export).
pub const EARLY_WAIT: std::time::Duration = std::time::Duration::from_secs(5);

/// A file or folder being written by a task: done (with its result) or
/// still running.
pub enum Pending<T> {
    Done(T),
    Running(tokio::task::JoinHandle<ApiResult<T>>),
}

/// Run `fut` as a task; wait for it up to [`EARLY_WAIT`].
pub async fn start<T, F>(fut: F) -> ApiResult<Pending<T>>
where
    T: Send + 'static,
    F: std::future::Future<Output = ApiResult<T>> + Send + 'static,
{
    let mut handle = tokio::spawn(fut);
    match tokio::time::timeout(EARLY_WAIT, &mut handle).await {
        Ok(r) => Ok(Pending::Done(r??)),
        Err(_) => Ok(Pending::Running(handle)),
    }
}

/// A body that waits for `handle`, then streams what `then` makes of its
/// result (an error ends the body with an error: the client sees a cut
/// download).
pub fn deferred<T, S>(
    handle: tokio::task::JoinHandle<ApiResult<T>>,
    then: impl FnOnce(T) -> S + Send + 'static,
) -> Body
where
    T: Send + 'static,
    S: futures::Stream<Item = std::io::Result<Bytes>> + Send + 'static,
{
    use futures::StreamExt as _;
    let s = futures::stream::once(async move {
        match handle.await {
            Ok(Ok(t)) => then(t).left_stream(),
            Ok(Err(e)) => {
                tracing::error!("export failed after its response started: {e:?}");
                futures::stream::iter([Err(std::io::Error::other("export failed"))]).right_stream()
            }
            Err(e) => {
                tracing::error!("export task failed: {e}");
                futures::stream::iter([Err(std::io::Error::other("export failed"))]).right_stream()
            }
        }
    })
    .flatten();
    Body::from_stream(s)
}

/// The bytes of the file `path`, opened when first polled and read in
/// 256 KiB pieces; `keep` (a [`TempDir`]) lives until the end.
///
/// Fused: the compression layer polls a body again after it ended, and a
/// bare `unfold` panics then (found by schemathesis, which asks for gzip:
/// every file export, ndjson and mcap, was cut off by the panic).
pub fn file_stream<K: Send + 'static>(
    path: PathBuf,
    keep: K,
) -> impl futures::Stream<Item = std::io::Result<Bytes>> + Send + 'static {
    use futures::StreamExt as _;
    use tokio::io::AsyncReadExt as _;
    enum St<K> {
        Closed(PathBuf, K),
        Open(tokio::fs::File, K),
    }
    futures::stream::unfold(Some(St::Closed(path, keep)), |st| async move {
        let (mut file, keep) = match st? {
            St::Open(f, k) => (f, k),
            St::Closed(p, k) => match tokio::fs::File::open(&p).await {
                Ok(f) => (f, k),
                Err(e) => return Some((Err(e), None)),
            },
        };
        let mut buf = vec![0u8; 1 << 18];
        match file.read(&mut buf).await {
            Ok(0) => None,
            Ok(n) => {
                buf.truncate(n);
                Some((Ok(Bytes::from(buf)), Some(St::Open(file, keep))))
            }
            Err(e) => Some((Err(e), None)),
        }
    })
    .fuse()
}

/// Content type and download name headers (and the length when known).
pub fn set_attachment(r: &mut Response, content_type: &str, file_name: &str, len: Option<u64>) {
    attachment(r, content_type, file_name, len)
}

/// Stream the file `path` (inside `tmp`, which is removed afterwards).
pub async fn stream_file(
    tmp: TempDir,
    path: PathBuf,
    content_type: &str,
    file_name: &str,
) -> ApiResult<Response> {
    let len = tokio::fs::metadata(&path)
        .await
        .map_err(|e| ApiError::internal(format!("cannot open {}: {e}", path.display())))?
        .len();
    let mut r = Body::from_stream(file_stream(path, tmp)).into_response();
    attachment(&mut r, content_type, file_name, Some(len));
    Ok(r)
}

/// Stream the folder `dir` (inside `tmp`) as a tar.
pub async fn stream_tar(tmp: TempDir, dir: PathBuf, file_name: &str) -> ApiResult<Response> {
    let files = radlab_workers::export::tar::list_files(&dir)?;
    let sizes: Vec<u64> = files
        .iter()
        .map(|(_, p)| std::fs::metadata(p).map(|m| m.len()).unwrap_or(0))
        .collect();
    let len = radlab_workers::export::tar::tar_size(sizes);
    let mut r = Body::from_stream(tar_stream(tmp, dir)).into_response();
    attachment(&mut r, "application/x-tar", file_name, Some(len));
    Ok(r)
}

/// The tar of `dir`, written on a blocking thread as the client reads it;
/// `tmp` lives until the end.
pub fn tar_stream(
    tmp: TempDir,
    dir: PathBuf,
) -> impl futures::Stream<Item = std::io::Result<Bytes>> + Send + 'static {
    let (tx, rx) = tokio::sync::mpsc::channel::<std::io::Result<Bytes>>(8);
    tokio::task::spawn_blocking(move || {
        struct ChannelWriter(tokio::sync::mpsc::Sender<std::io::Result<Bytes>>);
        impl std::io::Write for ChannelWriter {
            fn write(&mut self, b: &[u8]) -> std::io::Result<usize> {
                self.0
                    .blocking_send(Ok(Bytes::copy_from_slice(b)))
                    .map_err(|_| std::io::Error::other("client went away"))?;
                Ok(b.len())
            }
            fn flush(&mut self) -> std::io::Result<()> {
                Ok(())
            }
        }
        let w = std::io::BufWriter::with_capacity(1 << 18, ChannelWriter(tx.clone()));
        if let Err(e) = radlab_workers::export::tar::write_folder(&dir, w) {
            tracing::error!("tar stream of {} failed: {e}", dir.display());
            let _ = tx.blocking_send(Err(std::io::Error::other(e.to_string())));
        }
        drop(tmp);
    });
    tokio_stream::wrappers::ReceiverStream::new(rx)
}

/// Serve a materialised file with range requests (`Range`, `If-Range`),
/// a strong ETag and a download name.
pub async fn serve_file(
    path: &Path,
    headers: &HeaderMap,
    etag: &str,
    content_type: &str,
    file_name: &str,
) -> ApiResult<Response> {
    let quoted = format!("\"{etag}\"");
    // `If-Range` with our ETag: the range applies; with anything else the
    // client's part is stale and the whole file is sent (RFC 9110 §13.1.5).
    let range_applies = match headers.get(header::IF_RANGE) {
        None => true,
        Some(v) => v.to_str().is_ok_and(|v| v.trim() == quoted),
    };
    let mut req = Request::builder().uri("/");
    if range_applies && let Some(v) = headers.get(header::RANGE) {
        req = req.header(header::RANGE, v);
    }
    let req = req
        .body(Body::empty())
        .map_err(|e| ApiError::internal(e.to_string()))?;
    // If-None-Match: the client holds this very file.
    if headers
        .get(header::IF_NONE_MATCH)
        .and_then(|v| v.to_str().ok())
        .is_some_and(|v| v.split(',').any(|t| t.trim() == quoted || t.trim() == "*"))
    {
        let mut r = axum::http::StatusCode::NOT_MODIFIED.into_response();
        if let Ok(v) = HeaderValue::from_str(&quoted) {
            r.headers_mut().insert(header::ETAG, v);
        }
        return Ok(r);
    }
    let res = tower_http::services::ServeFile::new(path)
        .oneshot(req)
        .await
        .map_err(|e| ApiError::internal(format!("cannot serve {}: {e}", path.display())))?;
    let mut r = res.map(Body::new).into_response();
    attachment(&mut r, content_type, file_name, None);
    if let Ok(v) = HeaderValue::from_str(&quoted) {
        r.headers_mut().insert(header::ETAG, v);
    }
    r.headers_mut()
        .insert(header::ACCEPT_RANGES, HeaderValue::from_static("bytes"));
    Ok(r)
}
