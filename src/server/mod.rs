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
//! 0. a connection slot (at most `max_connections` open; the accept loop in [`run`] waits for
//!    one before accepting), and the request head within `header_timeout` (else the
//!    connection is closed);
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
pub mod streams;
pub mod worker;

use std::future::Future;
use std::sync::atomic::Ordering::Relaxed;
use std::sync::Arc;
use std::time::Duration;

use axum::http::{header, HeaderName, HeaderValue, Method, Request};
use axum::middleware::{from_fn, from_fn_with_state};
use axum::Router;
use hyper_util::rt::TokioIo;
use hyper_util::service::TowerToHyperService;
use tokio::net::TcpListener;
use tokio::sync::Semaphore;
use tower::ServiceExt as _;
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
`{success: false, error, code, request_id}` with a stable `code` (the table is in docs/api.md). \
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
/// Connections are HTTP/1.1, served by hyper's connection builder with the header-read
/// timeout (`header_timeout`: a client must send a request's whole head, request line and
/// headers, within it, else the connection is closed; an idle keep-alive connection is closed
/// after the same time). At most `max_connections` are open at once: at the limit the accept
/// loop stops accepting, so further connections wait in the kernel's accept queue (they are
/// not refused) and are taken, oldest first, as open ones close.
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
    };
    tokio::pin!(signal);
    let cfg = state.config();
    let mut http = hyper::server::conn::http1::Builder::new();
    http.timer(hyper_util::rt::TokioTimer::new())
        .header_read_timeout(cfg.header_timeout);
    let slots = Arc::new(Semaphore::new(cfg.max_connections));
    let graceful = hyper_util::server::graceful::GracefulShutdown::new();
    loop {
        let slot = match slots.clone().try_acquire_owned() {
            Ok(slot) => slot,
            Err(_) => {
                state.metrics().connection_limit_waits.fetch_add(1, Relaxed);
                tracing::debug!(
                    max_connections = cfg.max_connections,
                    "connection limit reached; waiting for a connection to close"
                );
                tokio::select! {
                    slot = slots.clone().acquire_owned() => slot.expect("the semaphore is never closed"),
                    () = &mut signal => break,
                }
            }
        };
        let (stream, peer) = tokio::select! {
            r = listener.accept() => match r {
                Ok(accepted) => accepted,
                Err(e) => {
                    if !is_connection_error(&e) {
                        // Out of file descriptors, say: wait for some to close.
                        tracing::error!(error = %e, "accept failed");
                        tokio::select! {
                            () = tokio::time::sleep(Duration::from_secs(1)) => {}
                            () = &mut signal => break,
                        }
                    }
                    continue;
                }
            },
            () = &mut signal => break,
        };
        let service = TowerToHyperService::new(
            app.clone()
                .map_request(|req: Request<hyper::body::Incoming>| req.map(axum::body::Body::new)),
        );
        let conn = graceful.watch(http.serve_connection(TokioIo::new(stream), service));
        let st = state.clone();
        tokio::spawn(async move {
            let m = st.metrics();
            m.connections_accepted.fetch_add(1, Relaxed);
            let _open = m.connections.track();
            if let Err(e) = conn.await {
                if e.is_timeout() {
                    m.header_timeouts.fetch_add(1, Relaxed);
                    tracing::debug!(%peer, "request head not received in time; connection closed");
                } else {
                    tracing::debug!(%peer, error = %e, "connection ended with an error");
                }
            }
            drop(slot);
        });
    }
    drop(listener);
    let bound = state.config().shutdown_timeout;
    if tokio::time::timeout(bound, graceful.shutdown())
        .await
        .is_err()
    {
        tracing::warn!(
            bound_ms = bound.as_millis() as u64,
            "in-flight requests did not finish in time; exiting"
        );
    }
    tracing::info!("shutdown complete");
    Ok(())
}

/// Accept errors that concern one connection only (the next accept can succeed at once).
fn is_connection_error(e: &std::io::Error) -> bool {
    matches!(
        e.kind(),
        std::io::ErrorKind::ConnectionRefused
            | std::io::ErrorKind::ConnectionAborted
            | std::io::ErrorKind::ConnectionReset
    )
}
