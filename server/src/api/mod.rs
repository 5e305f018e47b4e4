//! The HTTP API (`/api/v1`) and the static review UI.

mod datasets;
mod detections;
mod doppler;
mod downloads;
mod evaluations;
pub mod extract;
pub mod images;
mod jobs;
pub(crate) mod labels;
pub mod middleware;
mod openapi;
mod overlays;
mod points;
mod queue;
mod review;
pub mod review_types;
mod runs;
mod sensors;
mod sequences;
pub mod types;

pub use types::Page;

use std::collections::HashMap;
use std::path::PathBuf;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use axum::extract::{DefaultBodyLimit, State};
use axum::http::{HeaderValue, StatusCode, header};
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post, put};
use axum::{Json, Router};
use radlab_core::boreas::{CartesianGrid, CartesianParams, PoseTrack};
use radlab_store::Store;
use tower_http::catch_panic::CatchPanicLayer;
use tower_http::compression::CompressionLayer;
use tower_http::limit::RequestBodyLimitLayer;
use tower_http::timeout::TimeoutLayer;
use tower_http::trace::TraceLayer;

use crate::error::{ApiError, ApiResult, ErrorBody};

/// What every handler shares.
#[derive(Clone, Debug)]
pub struct AppState {
    pub store: Store,
    /// `POST /sequences` ingests only below these (canonicalised) roots.
    pub ingest_roots: Vec<PathBuf>,
    caches: Arc<Caches>,
}

#[derive(Debug, Default)]
struct Caches {
    /// Cartesian grids by (resolution bits, width): each costs a few ms to build.
    grids: Mutex<HashMap<(u64, usize), Arc<CartesianGrid>>>,
    /// Pose tracks by (sequence, sensor): sequences never change once stored.
    poses: Mutex<HashMap<(i64, String), Arc<PoseTrack>>>,
    /// Radar scan row timing (timestamps, azimuths) by scan id: scans are immutable.
    timings: Mutex<HashMap<i64, Arc<RowTiming>>>,
    /// Rendered radar images (see [`images`]).
    images: images::ImageCache,
}

/// A radar scan's per-row timestamps (µs) and azimuths (rad).
pub(crate) type RowTiming = (Vec<i64>, Vec<f64>);

/// Scans whose row timing is kept (about 10 KB each).
/// The most bytes the Cartesian pixel grids of one server hold together.
const GRID_CACHE_BYTES: usize = 512 << 20;

const TIMING_CACHE_SCANS: usize = 4096;

impl AppState {
    /// A connection of the store's pool (store functions take one, so a
    /// handler composes several on it).
    pub async fn conn(&self) -> ApiResult<radlab_store::PoolConn> {
        Ok(self
            .store
            .pool
            .acquire()
            .await
            .map_err(radlab_store::Error::from)?)
    }

    /// A transaction of the store's pool.
    pub async fn begin(&self) -> ApiResult<radlab_store::Tx> {
        Ok(self
            .store
            .pool
            .begin()
            .await
            .map_err(radlab_store::Error::from)?)
    }

    pub fn new(store: Store, ingest_roots: Vec<PathBuf>) -> Self {
        AppState {
            store,
            ingest_roots,
            caches: Arc::new(Caches::default()),
        }
    }

    fn images(&self) -> &images::ImageCache {
        &self.caches.images
    }

    /// The pixel grid of `params`, built once and kept (see
    /// [`GRID_CACHE_BYTES`]).
    fn grid(&self, params: CartesianParams) -> Arc<CartesianGrid> {
        let key = (params.resolution_m.to_bits(), params.width_px);
        let lock = || self.caches.grids.lock().unwrap_or_else(|p| p.into_inner());
        if let Some(g) = lock().get(&key) {
            return g.clone();
        }
        // Built outside the lock (a 4096 px grid takes seconds). Bounded in
        // count and in bytes (that grid holds about 200 MB): past either
        // bound the grids are built again as asked for.
        let grid = Arc::new(CartesianGrid::new(&params));
        let mut grids = lock();
        let held: usize = grids.values().map(|g| g.heap_bytes()).sum();
        if grids.len() >= 16 || held + grid.heap_bytes() > GRID_CACHE_BYTES {
            grids.clear();
        }
        grids.insert(key, grid.clone());
        grid
    }

    fn cached_timing(&self, scan_id: i64) -> Option<Arc<RowTiming>> {
        self.caches
            .timings
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .get(&scan_id)
            .cloned()
    }

    fn cache_timing(&self, scan_id: i64, t: Arc<RowTiming>) {
        let mut m = self
            .caches
            .timings
            .lock()
            .unwrap_or_else(|p| p.into_inner());
        if m.len() >= TIMING_CACHE_SCANS {
            m.clear();
        }
        m.insert(scan_id, t);
    }

    async fn pose_track(&self, sequence_id: i64, sensor: &str) -> ApiResult<Arc<PoseTrack>> {
        let key = (sequence_id, sensor.to_string());
        if let Some(t) = self
            .caches
            .poses
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .get(&key)
        {
            return Ok(t.clone());
        }
        let samples =
            radlab_store::sequences::load_poses(&self.store.pool, sequence_id, sensor).await?;
        if samples.is_empty() {
            return Err(ApiError::unprocessable(format!(
                "sequence {sequence_id} has no {sensor} poses"
            )));
        }
        let track = Arc::new(PoseTrack::new(
            samples,
            &format!("sequence {sequence_id} {sensor} poses"),
        )?);
        self.caches
            .poses
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .insert(key, track.clone());
        Ok(track)
    }
}

impl types::Page {
    pub fn resolve(&self) -> ApiResult<(i64, i64)> {
        let offset = self.offset.unwrap_or(0);
        let limit = self.limit.unwrap_or(100);
        if offset < 0 {
            return Err(ApiError::bad_field(
                "offset",
                format!("query parameter offset must be >= 0, got {offset}"),
            ));
        }
        if !(1..=10_000).contains(&limit) {
            return Err(ApiError::bad_field(
                "limit",
                format!("query parameter limit must be in 1..=10000, got {limit}"),
            ));
        }
        Ok((offset, limit))
    }
}

/// Body limit of every route but the two below, bytes (the largest small
/// body, a label run or a schedule, is well under 1 KiB).
pub const SMALL_BODY_BYTES: usize = 64 * 1024;

/// Body limit of label imports and detections, bytes (a radlab-json import
/// or a detection view of a long drive is tens of MB).
pub const LARGE_BODY_BYTES: usize = 512 * 1024 * 1024;

/// Longest a request may take before it is answered 408.
pub const REQUEST_TIMEOUT: Duration = Duration::from_secs(120);

/// The message of a 413 for `what` (`METHOD path`).
pub fn too_large_message(what: &str) -> String {
    format!(
        "request body of {what} is too large: the limit is {} KiB ({} MiB for label imports \
         POST /sequences/{{id}}/label-versions and POST /sequences/{{id}}/detections)",
        SMALL_BODY_BYTES / 1024,
        LARGE_BODY_BYTES / (1024 * 1024)
    )
}

/// The whole application: API, UI and middleware.
pub fn router(state: AppState) -> Router {
    use crate::auth;
    use axum::middleware::from_fn_with_state;
    // Routes that take large bodies: their own limit, the extractor's
    // default disabled; every other route gets the small limit. Both
    // limits answer 413 as soon as the body passes them, with or without
    // content-length.
    let large = Router::new()
        .route("/sequences/{id}/detections", post(detections::create))
        .route(
            "/sequences/{id}/label-versions",
            get(labels::list).post(labels::import),
        )
        .layer(DefaultBodyLimit::disable())
        .layer(RequestBodyLimitLayer::new(LARGE_BODY_BYTES));
    let small = Router::new()
        .route("/health", get(health))
        .route("/openapi.json", get(openapi::openapi_json))
        .route("/sequences", post(sequences::create).get(sequences::list))
        .route("/datasets", post(datasets::create).get(datasets::list))
        .route("/datasets/{id}", get(datasets::get_one))
        .route("/datasets/{id}/samples", get(datasets::samples))
        .route("/datasets/{id}/export", get(datasets::export))
        .route(
            "/sequences/{id}",
            get(sequences::get_one).patch(sequences::patch),
        )
        .route(
            "/sequences/{id}/radar-scans",
            get(sensors::list_radar_scans),
        )
        .route(
            "/sequences/{id}/lidar-frames",
            get(sensors::list_lidar_frames),
        )
        .route(
            "/sequences/{id}/detection-sets",
            get(sequences::detection_sets),
        )
        .route(
            "/sequences/{id}/ego-velocities",
            get(doppler::ego_velocities),
        )
        .route("/radar-scans/{id}", get(sensors::get_radar_scan))
        .route("/radar-scans/{id}/polar.png", get(sensors::polar_png))
        .route(
            "/radar-scans/{id}/cartesian.png",
            get(sensors::cartesian_png),
        )
        .route("/radar-scans/{id}/boxes", get(labels::scan_boxes))
        .route(
            "/radar-scans/{id}/lidar-points",
            get(overlays::scan_lidar_points),
        )
        .route("/radar-scans/{id}/motion.png", get(overlays::motion_png))
        .route("/lidar-frames/{id}", get(sensors::get_lidar_frame))
        .route("/lidar-frames/{id}/points", get(points::lidar_points))
        .route("/label-versions/{id}", get(labels::get_one))
        .route("/label-versions/{id}/drafts", post(review::create_draft))
        .route("/label-versions/{id}/publish", post(review::publish))
        .route("/label-versions/{id}/scans", get(review::list_scans))
        .route(
            "/label-versions/{id}/scans/{timestamp_us}",
            get(review::get_scan).patch(review::patch_scan),
        )
        .route(
            "/label-versions/{id}/scans/{timestamp_us}/doppler-hint",
            post(review::doppler_hint),
        )
        .route("/label-versions/{id}/history", get(review::history))
        .route(
            "/label-versions/{id}/edits/{edit_id}/undo",
            post(review::undo),
        )
        .route(
            "/label-versions/{id}/tracks/{track_id}",
            get(review::get_track),
        )
        .route(
            "/label-versions/{id}/tracks/{track_id}/interpolate",
            post(review::interpolate),
        )
        .route(
            "/label-versions/{id}/tracks/{track_id}/split",
            post(review::split),
        )
        .route(
            "/label-versions/{id}/tracks/{track_id}/merge",
            post(review::merge),
        )
        .route("/label-versions/{id}/reviews", get(review::list_reviews))
        .route(
            "/label-versions/{id}/review-queue",
            get(queue::review_queue),
        )
        .route(
            "/label-versions/{id}/reviews/{timestamp_us}",
            put(review::put_review),
        )
        .route(
            "/label-versions/{id}/track-reviews",
            get(review::list_track_reviews),
        )
        .route(
            "/label-versions/{id}/track-reviews/{track_id}",
            put(review::put_track_review),
        )
        .route(
            "/label-versions/{id}/comments",
            get(review::list_comments).post(review::add_comment),
        )
        .route("/label-versions/{id}/export", get(labels::export))
        .route(
            "/label-versions/{id}/evaluations",
            get(evaluations::of_version),
        )
        .route("/evaluations", post(evaluations::create))
        .route("/evaluations/{id}", get(evaluations::get_one))
        .route("/label-versions/{a}/diff/{b}", get(runs::diff))
        .route("/sequences/{id}/label-runs", post(runs::create_run))
        .route("/label-runs/{id}", get(runs::get_run))
        .route(
            "/schedules",
            post(runs::create_schedule).get(runs::list_schedules),
        )
        .route(
            "/schedules/{id}",
            get(runs::get_schedule).delete(runs::delete_schedule),
        )
        .route("/jobs", post(jobs::create).get(jobs::list))
        .route("/jobs/{id}", get(jobs::get_one))
        .route("/jobs/{id}/cancel", post(jobs::cancel))
        .route("/jobs/{id}/events", get(jobs::events))
        .layer(RequestBodyLimitLayer::new(SMALL_BODY_BYTES));
    let api = small
        .merge(large)
        .route("/me", get(auth::me))
        // Every route above: a token and a role (see auth::ROUTE_ROLES).
        .route_layer(from_fn_with_state(
            auth::AuthState::from_env(state.store.clone()),
            auth::require_auth,
        ))
        .fallback(api_not_found);
    let app = Router::new()
        .nest("/api/v1", api)
        .route("/", get(ui_index))
        .route("/evaluation.js", get(ui_eval_js))
        .route("/app.js", get(ui_js))
        .route("/style.css", get(ui_css))
        // A service route: not an API path (tests/api_contract.rs reads
        // the paths of the route calls in this file as the API's).
        .route_service("/ui/{name}", ui_files())
        .fallback(api_not_found)
        .with_state(state)
        .layer(tower::util::option_layer(auth::cors_layer()))
        .layer(from_fn_with_state(
            auth::AllowedHosts::from_env(),
            auth::check_host,
        ));
    layers(app)
}

/// The middleware stack around the routes, innermost first: compression,
/// catch-panic (a 500 in the error shape), the timeout (408), the error
/// shape for non-JSON error responses, the request id, tracing.
pub fn layers(app: Router) -> Router {
    app.layer(CompressionLayer::new())
        .layer(CatchPanicLayer::custom(middleware::panic_response))
        .layer(TimeoutLayer::with_status_code(
            StatusCode::REQUEST_TIMEOUT,
            REQUEST_TIMEOUT,
        ))
        .layer(axum::middleware::from_fn(middleware::error_shape))
        .layer(axum::middleware::from_fn(middleware::request_id))
        .layer(TraceLayer::new_for_http())
}

#[utoipa::path(get, path = "/api/v1/health",
    responses((status = 200, description = "the server answers: status ok, or degraded when the database answers reads but takes no write (read-only, or locked by another writer for over a second); database.writable says which", body = types::Health),
              (status = 500, description = "the database does not answer", body = ErrorBody)))]
async fn health(State(state): State<AppState>) -> ApiResult<Json<types::Health>> {
    state.store.ping().await?;
    let writable = state.store.writable(Duration::from_secs(1)).await?;
    Ok(Json(types::Health {
        status: if writable {
            types::HealthStatus::Ok
        } else {
            types::HealthStatus::Degraded
        },
        version: radlab_store::CODE_VERSION.to_string(),
        database: types::HealthDatabase { writable },
    }))
}

async fn api_not_found(method: axum::http::Method, uri: axum::http::Uri) -> ApiError {
    ApiError::not_found(format!("no route {method} {}", uri.path()))
}

fn static_file(body: &'static str, content_type: &'static str) -> Response {
    let mut r = body.into_response();
    r.headers_mut()
        .insert(header::CONTENT_TYPE, HeaderValue::from_static(content_type));
    r
}

async fn ui_index() -> Response {
    static_file(
        include_str!("../../../web-static/index.html"),
        "text/html; charset=utf-8",
    )
}
async fn ui_js() -> Response {
    static_file(
        include_str!("../../../web-static/app.js"),
        "text/javascript; charset=utf-8",
    )
}
async fn ui_eval_js() -> Response {
    static_file(
        include_str!("../../../web-static/evaluation.js"),
        "text/javascript; charset=utf-8",
    )
}
async fn ui_css() -> Response {
    static_file(
        include_str!("../../../web-static/style.css"),
        "text/css; charset=utf-8",
    )
}

/// The scan UI's ES modules, styles and icon, served at `/ui/{name}` (no
/// build step: the files as written, embedded in the binary).
const UI_FILES: &[(&str, &str, &str)] = &[
    (
        "editor.js",
        include_str!("../../../web-static/editor.js"),
        "text/javascript; charset=utf-8",
    ),
    (
        "geometry.js",
        include_str!("../../../web-static/geometry.js"),
        "text/javascript; charset=utf-8",
    ),
    (
        "editor.css",
        include_str!("../../../web-static/editor.css"),
        "text/css; charset=utf-8",
    ),
    (
        "favicon.svg",
        include_str!("../../../web-static/favicon.svg"),
        "image/svg+xml",
    ),
];

fn ui_files() -> axum::routing::MethodRouter {
    get(ui_file)
}

async fn ui_file(axum::extract::Path(name): axum::extract::Path<String>) -> Response {
    match UI_FILES.iter().find(|(n, _, _)| *n == name) {
        Some((_, body, content_type)) => static_file(body, content_type),
        None => ApiError::not_found(format!("no UI file {name}")).into_response(),
    }
}

#[cfg(test)]
mod tests {
    use axum::body::Body;
    use axum::http::Request;
    use tower::ServiceExt as _;

    use super::*;

    async fn boom() -> &'static str {
        panic!("no such table: secret_table at /srv/radlab/radlab.db")
    }

    /// A handler that panics answers 500 in the error shape, with the
    /// request id and without the panic text.
    #[tokio::test]
    async fn a_panic_is_a_500_in_the_error_shape() {
        let app = layers(Router::new().route("/boom", get(boom)));
        let r = app
            .oneshot(Request::get("/boom").body(Body::empty()).unwrap())
            .await
            .unwrap();
        assert_eq!(r.status(), StatusCode::INTERNAL_SERVER_ERROR);
        let id = r.headers()["x-request-id"].to_str().unwrap().to_string();
        let body = axum::body::to_bytes(r.into_body(), 1 << 20).await.unwrap();
        let v: serde_json::Value = serde_json::from_slice(&body).unwrap();
        assert_eq!(v["error"]["code"], "internal", "{v}");
        let msg = v["error"]["message"].as_str().unwrap();
        assert!(msg.contains(&id), "{msg}");
        assert!(
            !msg.contains("secret_table") && !msg.contains("/srv"),
            "{msg}"
        );
    }

    /// Errors from the router and layers (404, 405) get the shape too.
    #[tokio::test]
    async fn router_errors_get_the_error_shape() {
        let app = layers(Router::new().route("/only-get", get(|| async { "ok" })));
        for (req, status) in [
            (Request::get("/nope").body(Body::empty()).unwrap(), 404),
            (Request::post("/only-get").body(Body::empty()).unwrap(), 405),
        ] {
            let r = app.clone().oneshot(req).await.unwrap();
            assert_eq!(r.status().as_u16(), status);
            let body = axum::body::to_bytes(r.into_body(), 1 << 20).await.unwrap();
            let v: serde_json::Value = serde_json::from_slice(&body).unwrap();
            assert!(v["error"]["code"].is_string(), "{v}");
        }
    }
}
