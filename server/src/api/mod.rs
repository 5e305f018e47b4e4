//! The HTTP API (`/api/v1`) and the static review UI.

mod detections;
mod doppler;
mod evaluations;
mod jobs;
mod labels;
mod openapi;
mod points;
mod runs;
mod sensors;
mod sequences;

use std::collections::HashMap;
use std::path::PathBuf;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use axum::Router;
use axum::extract::DefaultBodyLimit;
use axum::http::{HeaderValue, StatusCode, header};
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use radlab_core::boreas::{CartesianGrid, CartesianParams, PoseTrack};
use radlab_store::Store;
use serde::Deserialize;
use tower_http::compression::CompressionLayer;
use tower_http::limit::RequestBodyLimitLayer;
use tower_http::timeout::TimeoutLayer;
use tower_http::trace::TraceLayer;

use crate::error::{ApiError, ApiResult};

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
}

impl AppState {
    pub fn new(store: Store, ingest_roots: Vec<PathBuf>) -> Self {
        AppState {
            store,
            ingest_roots,
            caches: Arc::new(Caches::default()),
        }
    }

    fn grid(&self, params: CartesianParams) -> Arc<CartesianGrid> {
        let key = (params.resolution_m.to_bits(), params.width_px);
        let mut grids = self.caches.grids.lock().unwrap_or_else(|p| p.into_inner());
        if grids.len() > 16 {
            grids.clear();
        }
        grids
            .entry(key)
            .or_insert_with(|| Arc::new(CartesianGrid::new(&params)))
            .clone()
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

/// `offset` / `limit` of list endpoints.
#[derive(Debug, Deserialize, Clone, Copy)]
pub struct Page {
    pub offset: Option<i64>,
    pub limit: Option<i64>,
}

impl Page {
    pub fn resolve(&self) -> ApiResult<(i64, i64)> {
        let offset = self.offset.unwrap_or(0);
        let limit = self.limit.unwrap_or(100);
        if offset < 0 {
            return Err(ApiError::bad_request(format!(
                "query parameter offset must be >= 0, got {offset}"
            )));
        }
        if !(1..=10_000).contains(&limit) {
            return Err(ApiError::bad_request(format!(
                "query parameter limit must be in 1..=10000, got {limit}"
            )));
        }
        Ok((offset, limit))
    }
}

/// The whole application: API, UI and middleware.
/// Largest request body, bytes (a radlab-json import or a detection view of
/// a long drive is tens of MB).
pub const MAX_BODY_BYTES: usize = 512 * 1024 * 1024;

pub fn router(state: AppState) -> Router {
    use crate::auth;
    use axum::middleware::from_fn_with_state;
    let api = Router::new()
        .route("/health", get(health))
        .route("/openapi.json", get(openapi::openapi_json))
        .route("/sequences", post(sequences::create).get(sequences::list))
        .route("/sequences/{id}", get(sequences::get_one))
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
            "/sequences/{id}/detections",
            post(detections::create).layer(DefaultBodyLimit::max(detections::MAX_BODY_BYTES)),
        )
        .route(
            "/sequences/{id}/label-versions",
            get(labels::list).post(labels::import),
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
        .route("/lidar-frames/{id}", get(sensors::get_lidar_frame))
        .route("/lidar-frames/{id}/points", get(points::lidar_points))
        .route("/label-versions/{id}", get(labels::get_one))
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
        .route("/me", get(auth::me))
        // Every route above: a token and a role (see auth::ROUTE_ROLES).
        .route_layer(from_fn_with_state(
            auth::AuthState::from_env(state.store.clone()),
            auth::require_auth,
        ))
        .fallback(api_not_found);
    Router::new()
        .nest("/api/v1", api)
        .route("/", get(ui_index))
        .route("/evaluation.js", get(ui_eval_js))
        .route("/app.js", get(ui_js))
        .route("/style.css", get(ui_css))
        .with_state(state)
        .layer(tower::util::option_layer(auth::cors_layer()))
        .layer(from_fn_with_state(
            auth::AllowedHosts::from_env(),
            auth::check_host,
        ))
        // One body limit for every route: axum's extractors default to 2 MiB.
        .layer(DefaultBodyLimit::max(MAX_BODY_BYTES))
        .layer(RequestBodyLimitLayer::new(MAX_BODY_BYTES))
        .layer(CompressionLayer::new())
        .layer(TimeoutLayer::with_status_code(
            StatusCode::REQUEST_TIMEOUT,
            Duration::from_secs(120),
        ))
        .layer(TraceLayer::new_for_http())
}

#[utoipa::path(get, path = "/api/v1/health", responses((status = 200, description = "the server and its database answer")))]
async fn health(
    axum::extract::State(state): axum::extract::State<AppState>,
) -> ApiResult<axum::Json<serde_json::Value>> {
    state.store.ping().await?;
    Ok(axum::Json(
        serde_json::json!({"status": "ok", "version": radlab_store::CODE_VERSION}),
    ))
}

async fn api_not_found(uri: axum::http::Uri) -> ApiError {
    ApiError::not_found(format!("no API route {uri}"))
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
