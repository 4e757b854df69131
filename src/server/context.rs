//! Per-request context: the request id (taken from a sane `x-request-id` header or made
//! here), a tracing span, the in-flight gauge, request counters, security headers, and the
//! guarantee that every error answer is the JSON error body — including the ones axum and
//! tower produce on their own (405, extractor rejections).

use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Instant;

use axum::body::Body;
use axum::extract::{MatchedPath, Request, State};
use axum::http::{header, HeaderMap, HeaderName, HeaderValue, StatusCode};
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};
use tracing::Instrument;

use super::error::{ApiError, ErrorCode, ErrorMarker};
use super::state::AppState;

tokio::task_local! {
    static REQUEST_ID: String;
}

/// The request id header.
pub static X_REQUEST_ID: HeaderName = HeaderName::from_static("x-request-id");

/// The id of the request being handled on this task (empty outside a request).
pub fn current_request_id() -> String {
    REQUEST_ID.try_with(|s| s.clone()).unwrap_or_default()
}

/// Run `f` with `id` as the current request id (for code that answers outside the
/// middleware, e.g. tests of error bodies).
pub async fn with_request_id<F: std::future::Future>(id: String, f: F) -> F::Output {
    REQUEST_ID.scope(id, f).await
}

static COUNTER: AtomicU64 = AtomicU64::new(0);

fn new_request_id() -> String {
    use std::sync::OnceLock;
    static BOOT: OnceLock<u32> = OnceLock::new();
    let boot = *BOOT.get_or_init(|| {
        std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| (d.as_nanos() as u64 ^ (std::process::id() as u64) << 32) as u32)
            .unwrap_or(0)
    });
    format!("{boot:08x}-{:08x}", COUNTER.fetch_add(1, Ordering::Relaxed))
}

fn sane_incoming_id(h: &HeaderMap) -> Option<String> {
    let v = h.get(&X_REQUEST_ID)?.to_str().ok()?;
    let ok = !v.is_empty()
        && v.len() <= 64
        && v.bytes()
            .all(|b| b.is_ascii_alphanumeric() || matches!(b, b'-' | b'_' | b'.' | b':'));
    ok.then(|| v.to_string())
}

/// Route label copied from the matched path into the response (set by [`tag_route`]).
#[derive(Clone, Debug)]
pub struct RouteLabel(pub String);

/// Inner layer (a route layer): records which route matched, for the request counters.
pub async fn tag_route(req: Request, next: Next) -> Response {
    let label = req
        .extensions()
        .get::<MatchedPath>()
        .map(|m| m.as_str().to_string());
    let mut resp = next.run(req).await;
    if let Some(l) = label {
        resp.extensions_mut().insert(RouteLabel(l));
    }
    resp
}

fn code_for_status(s: StatusCode) -> ErrorCode {
    match s {
        StatusCode::NOT_FOUND => ErrorCode::NotFound,
        StatusCode::METHOD_NOT_ALLOWED => ErrorCode::MethodNotAllowed,
        StatusCode::PAYLOAD_TOO_LARGE => ErrorCode::BodyTooLarge,
        StatusCode::UNSUPPORTED_MEDIA_TYPE => ErrorCode::UnsupportedMediaType,
        StatusCode::REQUEST_TIMEOUT => ErrorCode::BodyTimeout,
        StatusCode::UNAUTHORIZED => ErrorCode::Unauthorized,
        StatusCode::SERVICE_UNAVAILABLE => ErrorCode::Overloaded,
        StatusCode::GATEWAY_TIMEOUT => ErrorCode::DeadlineExceeded,
        s if s.is_server_error() => ErrorCode::Internal,
        _ => ErrorCode::BadRequest,
    }
}

/// Outer layer: request id, span, gauges, counters, headers, JSON errors.
pub async fn context(State(state): State<AppState>, req: Request, next: Next) -> Response {
    let id = sane_incoming_id(req.headers()).unwrap_or_else(new_request_id);
    let method = req.method().clone();
    let path = req.uri().path().to_string();
    let span = tracing::info_span!("request", request_id = %id, method = %method, path = %path);
    let start = Instant::now();
    let st = state.clone();
    let id2 = id.clone();
    let fut = async move {
        let _in_flight = st.metrics().in_flight.track();
        let resp = next.run(req).await;
        normalize_error(resp).await
    };
    let mut resp = REQUEST_ID.scope(id2, fut).instrument(span.clone()).await;
    let status = resp.status();
    let route = resp
        .extensions()
        .get::<RouteLabel>()
        .map(|r| r.0.clone())
        .unwrap_or_else(|| "unmatched".into());
    let m = state.metrics();
    m.request(&route, method.as_str(), status.as_u16());
    if let Some(ErrorMarker(code)) = resp.extensions().get::<ErrorMarker>() {
        m.reject(code.as_str());
    }
    let h = resp.headers_mut();
    if let Ok(v) = HeaderValue::from_str(&id) {
        h.insert(X_REQUEST_ID.clone(), v);
    }
    h.insert(
        header::X_CONTENT_TYPE_OPTIONS,
        HeaderValue::from_static("nosniff"),
    );
    let _e = span.enter();
    tracing::info!(
        status = status.as_u16(),
        route = %route,
        ms = start.elapsed().as_secs_f64() * 1e3,
        "request done"
    );
    resp
}

/// Replace an error response that is not our JSON error by the JSON error of its status,
/// keeping its status, its headers (e.g. `Allow`) and, for 4xx, its text as the message.
async fn normalize_error(resp: Response) -> Response {
    let status = resp.status();
    let is_json = resp
        .headers()
        .get(header::CONTENT_TYPE)
        .is_some_and(|v| v.as_bytes().starts_with(b"application/json"));
    if !(status.is_client_error() || status.is_server_error())
        || resp.extensions().get::<ErrorMarker>().is_some()
        || is_json
    {
        return resp;
    }
    let (parts, body) = resp.into_parts();
    let text = axum::body::to_bytes(body, 16 * 1024)
        .await
        .ok()
        .and_then(|b| String::from_utf8(b.to_vec()).ok())
        .unwrap_or_default();
    let code = code_for_status(status);
    let msg = if text.trim().is_empty() {
        code.description().to_string()
    } else {
        text.trim().to_string()
    };
    let err = ApiError::new(code, msg);
    let mut body = err.body();
    if status.is_server_error() {
        body.error = ErrorCode::Internal.description().to_string();
    }
    let bytes = serde_json::to_vec(&body).unwrap_or_default();
    let mut out = Response::from_parts(parts, Body::from(bytes));
    *out.status_mut() = status;
    let h = out.headers_mut();
    h.remove(header::CONTENT_LENGTH);
    h.insert(
        header::CONTENT_TYPE,
        HeaderValue::from_static("application/json"),
    );
    out.extensions_mut().insert(ErrorMarker(code));
    out
}

/// The API key a request carries in a header or the query: `Authorization: Bearer <key>`,
/// `X-API-Key: <key>` or `?api_key=<key>`.
pub fn header_key(req_headers: &HeaderMap, query: Option<&str>) -> Option<String> {
    if let Some(v) = req_headers
        .get(header::AUTHORIZATION)
        .and_then(|v| v.to_str().ok())
    {
        let v = v.trim();
        if v.len() > 7 && v[..7].eq_ignore_ascii_case("bearer ") {
            return Some(v[7..].trim().to_string());
        }
    }
    if let Some(v) = req_headers.get("x-api-key").and_then(|v| v.to_str().ok()) {
        return Some(v.trim().to_string());
    }
    query.and_then(|q| {
        q.split('&').find_map(|kv| {
            let (k, v) = kv.split_once('=')?;
            (k == "api_key").then(|| percent_decode(v))
        })
    })
}

fn percent_decode(s: &str) -> String {
    let b = s.as_bytes();
    let mut out = Vec::with_capacity(b.len());
    let mut i = 0;
    while i < b.len() {
        match b[i] {
            b'+' => out.push(b' '),
            b'%' if i + 2 < b.len() => {
                match u8::from_str_radix(std::str::from_utf8(&b[i + 1..i + 3]).unwrap_or("zz"), 16)
                {
                    Ok(v) => {
                        out.push(v);
                        i += 2;
                    }
                    Err(_) => out.push(b'%'),
                }
            }
            c => out.push(c),
        }
        i += 1;
    }
    String::from_utf8_lossy(&out).into_owned()
}

/// Marker: the route may still accept a key from a form field (DeepStack's `api_key`).
#[derive(Clone, Copy, Debug)]
pub struct KeyPending;

/// The DeepStack routes, whose clients send the key as a form field.
fn is_deepstack_path(path: &str) -> bool {
    path == "/v1/vision/detection" || path.starts_with("/v1/vision/custom/")
}

/// Route layer of the `/v1` routes: with keys configured, a missing or wrong key is a 401.
/// On the DeepStack routes (`/v1/vision/detection`, `/v1/vision/custom/{name}`) a request
/// without a header or query key passes with [`KeyPending`] and the handler checks the
/// `api_key` form field.
pub async fn require_key(State(state): State<AppState>, mut req: Request, next: Next) -> Response {
    if !state.auth_enabled() {
        return next.run(req).await;
    }
    let key = header_key(req.headers(), req.uri().query());
    match key {
        Some(k) if state.key_ok(Some(&k)) => next.run(req).await,
        None if is_deepstack_path(req.uri().path()) => {
            req.extensions_mut().insert(KeyPending);
            next.run(req).await
        }
        _ => ApiError::new(
            ErrorCode::Unauthorized,
            "a valid API key is required (Authorization: Bearer <key>, X-API-Key, or api_key)",
        )
        .into_response(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_from_headers_and_query() {
        let mut h = HeaderMap::new();
        assert_eq!(
            header_key(&h, Some("a=1&api_key=s%20e+c")),
            Some("s e c".into())
        );
        h.insert(
            header::AUTHORIZATION,
            HeaderValue::from_static("Bearer abc"),
        );
        assert_eq!(header_key(&h, None), Some("abc".into()));
        assert_eq!(percent_decode("%zz%4"), "%zz%4");
    }

    #[test]
    fn incoming_ids_are_filtered() {
        let mut h = HeaderMap::new();
        h.insert(&X_REQUEST_ID, HeaderValue::from_static("abc-123"));
        assert_eq!(sane_incoming_id(&h), Some("abc-123".into()));
        h.insert(&X_REQUEST_ID, HeaderValue::from_static("a b"));
        assert_eq!(sane_incoming_id(&h), None);
        assert_ne!(new_request_id(), new_request_id());
    }
}
