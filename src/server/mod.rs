//! The HTTP door: `depthprior serve`.
//!
//! # Layout
//! - [`config`]: the resolved [`ServerConfig`] (the CLI turns flags into it).
//! - [`state`]: [`AppState`] — the registry behind an `RwLock<Arc<Registry>>` (a reload swaps
//!   a whole new one, the old one stays on failure), admission semaphores, pool, metrics,
//!   readiness, API keys.
//! - [`routes`]: the handlers, each annotated for OpenAPI; [`openapi`] collects them.
//! - [`extract`]: multipart / JSON bodies → [`extract::Upload`] → validated parameters →
//!   (on the pool) a [`crate::raster::Frame`].
//! - [`dto`]: the only serde wire types. [`error`]: the one error table.
//! - [`worker`]: the tokio → rayon bridge (oneshot + `catch_unwind`).
//! - [`context`]: request ids, spans, counters, JSON errors, API keys. [`metrics`]: Prometheus.
//!
//! # Request path of a detection
//! 1. upload slot (bounded: `max_uploads × max_body_bytes` is the memory bound);
//! 2. body read whole, with a size limit (413) and a body deadline (408);
//! 3. multipart parsed (cheap) and API key checked;
//! 4. compute slot, waited for at most `queue_wait`, else 503 + `Retry-After` — decided only
//!    after the body is read, so clients are never cut off mid-upload;
//! 5. on the pool: skipped if the deadline passed or the client is gone (504 / nothing);
//!    else params validated, image + depth decoded, detection run with the deadline.

pub mod config;
pub mod context;
pub mod dto;
pub mod error;
pub mod extract;
pub mod metrics;
pub mod routes;
pub mod state;
pub mod worker;

use std::future::{Future, IntoFuture};
use std::sync::Arc;

use axum::http::{header, HeaderName, HeaderValue, Method};
use axum::middleware::{from_fn, from_fn_with_state};
use axum::Router;
use tokio::net::TcpListener;
use tokio::sync::Notify;
use tower_http::cors::{AllowOrigin, CorsLayer};
use utoipa::OpenApi as _;
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

pub use config::{LogFormat, ServerConfig};
pub use error::{ApiError, ErrorCode};
pub use state::{AppState, StateBuilder};

#[derive(utoipa::OpenApi)]
#[openapi(
    info(
        title = "depthprior",
        description = "RGB-D object detection with depth priors. Errors are always JSON \
`{success: false, error, code, request_id}` with a stable `code` (see the README table). \
When the server runs with `--api-keys`, every `/v1` route needs a key: `Authorization: Bearer <key>`, \
`X-API-Key`, `?api_key=`, or (DeepStack route) the `api_key` form field. Swagger UI: `/docs`.",
        license(name = "MIT OR Apache-2.0")
    ),
    tags(
        (name = "detect", description = "Detection"),
        (name = "models", description = "Loaded models"),
        (name = "health", description = "Probes"),
        (name = "ops", description = "Metrics and the contract"),
    )
)]
struct ApiDoc;

fn v1_routes() -> OpenApiRouter<AppState> {
    OpenApiRouter::new()
        .routes(routes!(routes::detect))
        .routes(routes!(routes::deepstack))
        .routes(routes!(routes::deepstack_custom))
        .routes(routes!(routes::list_models))
        .routes(routes!(routes::reload))
        .routes(routes!(routes::get_model))
}

fn open_routes() -> OpenApiRouter<AppState> {
    OpenApiRouter::new()
        .routes(routes!(routes::live))
        .routes(routes!(routes::ready))
        .routes(routes!(routes::live_v2))
        .routes(routes!(routes::ready_v2))
        .routes(routes!(routes::metrics))
        .routes(routes!(routes::openapi_json))
}

/// The OpenAPI 3.1 document generated from the handlers.
pub fn openapi() -> utoipa::openapi::OpenApi {
    OpenApiRouter::<AppState>::with_openapi(ApiDoc::openapi())
        .merge(v1_routes())
        .merge(open_routes())
        .into_openapi()
}

/// The OpenAPI document as pretty JSON with a final newline (what `openapi/openapi.json`
/// holds).
pub fn openapi_string() -> String {
    use std::sync::OnceLock;
    static DOC: OnceLock<String> = OnceLock::new();
    DOC.get_or_init(|| {
        let mut s = openapi()
            .to_pretty_json()
            .expect("the generated OpenAPI document serialises");
        s.push('\n');
        s
    })
    .clone()
}

/// The whole application: routes, Swagger UI at `/docs`, middleware.
pub fn router(state: AppState) -> Router {
    let (v1, _) = v1_routes()
        .route_layer(from_fn_with_state(state.clone(), context::require_key))
        .route_layer(from_fn(context::tag_route))
        .split_for_parts();
    let (open, _) = open_routes()
        .route_layer(from_fn(context::tag_route))
        .split_for_parts();
    let swagger: Router<AppState> = utoipa_swagger_ui::SwaggerUi::new("/docs")
        .config(utoipa_swagger_ui::Config::new(["/openapi.json"]))
        .into();
    let mut app = v1
        .merge(open)
        .merge(swagger)
        .fallback(routes::not_found)
        .with_state(state.clone());
    let origins = &state.config().cors_origins;
    if !origins.is_empty() {
        let list: Vec<HeaderValue> = origins
            .iter()
            .filter_map(|o| HeaderValue::from_str(o).ok())
            .collect();
        app = app.layer(
            CorsLayer::new()
                .allow_origin(AllowOrigin::list(list))
                .allow_methods([Method::GET, Method::POST])
                .allow_headers([
                    header::AUTHORIZATION,
                    header::CONTENT_TYPE,
                    HeaderName::from_static("x-api-key"),
                    context::X_REQUEST_ID.clone(),
                ])
                .expose_headers([context::X_REQUEST_ID.clone()]),
        );
    }
    app.layer(from_fn_with_state(state, context::context))
}

/// Serve `state` on `listener` until `shutdown` resolves, then shut down gracefully:
///
/// 1. readiness turns false;
/// 2. `drain_delay` passes (load balancers notice);
/// 3. the listener stops accepting;
/// 4. in-flight requests get `shutdown_timeout` to finish;
/// 5. return `Ok`.
///
/// Runs the warm-up detection first if it has not run.
pub async fn run<F>(listener: TcpListener, state: AppState, shutdown: F) -> std::io::Result<()>
where
    F: Future<Output = ()> + Send + 'static,
{
    if !state
        .inner
        .warmed
        .load(std::sync::atomic::Ordering::Acquire)
    {
        state
            .warm_up()
            .await
            .map_err(|e| std::io::Error::other(format!("warm-up detection failed: {e}")))?;
    }
    let app = router(state.clone());
    let fired = Arc::new(Notify::new());
    let f2 = fired.clone();
    let st = state.clone();
    let drain = state.config().drain_delay;
    let signal = async move {
        shutdown.await;
        st.begin_shutdown();
        tracing::info!(
            drain_ms = drain.as_millis() as u64,
            "shutdown: readiness false, draining"
        );
        tokio::time::sleep(drain).await;
        tracing::info!("shutdown: no longer accepting; finishing in-flight requests");
        f2.notify_one();
    };
    let bound = state.config().shutdown_timeout;
    let serve = axum::serve(listener, app).with_graceful_shutdown(signal);
    tokio::select! {
        r = serve.into_future() => r?,
        _ = async { fired.notified().await; tokio::time::sleep(bound).await } => {
            tracing::warn!(bound_ms = bound.as_millis() as u64, "in-flight requests did not finish in time; exiting");
        }
    }
    tracing::info!("shutdown complete");
    Ok(())
}
