//! The handlers. Each is documented for OpenAPI with `#[utoipa::path]`.

use std::sync::Arc;
use std::time::{Duration, Instant};

use axum::body::Body;
use axum::extract::{Path, Request, State};
use axum::http::{header, HeaderValue, StatusCode};
use axum::response::{IntoResponse, Response};

use super::context::{current_request_id, KeyPending};
use super::dto::*;
use super::error::{ApiError, ErrorCode};
use super::extract::{
    decode_frame, parse_json_body, parse_multipart, read_body, RawBody, Resolved, RouteKind, Upload,
};
use super::state::AppState;
use super::streams::{StreamTicket, Streams};
use super::worker::JobError;
use crate::detect::{Cancel, DetectError, Detection};
use crate::model::Registry;
use crate::raster::decode::Limits;

fn json_response<T: serde::Serialize>(status: StatusCode, v: &T) -> Response {
    // Serialised whole so the answer has a Content-Length and is never chunked.
    match serde_json::to_vec(v) {
        Ok(bytes) => {
            let len = bytes.len();
            let mut r = (status, bytes).into_response();
            let h = r.headers_mut();
            h.insert(
                header::CONTENT_TYPE,
                HeaderValue::from_static("application/json"),
            );
            h.insert(header::CONTENT_LENGTH, HeaderValue::from(len));
            r
        }
        Err(e) => ApiError::internal(format!("serialising the response: {e}")).into_response(),
    }
}

/// What a detection job hands back.
struct JobOutput {
    detections: Vec<Detection>,
    /// The wire form of `detections` (with masks when asked for); `/v1/detect` only.
    wire: Vec<DetectionDto>,
    scene: SceneSummary,
    models: Vec<ModelRef>,
    image: ImageSize,
    decode_ms: f64,
    features_ms: f64,
    scene_ms: f64,
    search_ms: f64,
    nms_ms: f64,
    estimated_floor: Option<[f32; 4]>,
    camera: CameraDto,
    warnings: Vec<WarningDto>,
    png: Option<Vec<u8>>,
    /// The request's place in its `stream` (`/v1/detect` with a stream only).
    ticket: Option<StreamTicket>,
}

fn ms(d: Duration) -> f64 {
    d.as_secs_f64() * 1e3
}

/// The shared overlay (`crate::draw`, the same as `detect --annotate`): the scene's object
/// segments, then the detections' boxes, encoded as PNG.
fn overlay_png(
    rgb: &image::RgbImage,
    segments: &[crate::scene::Segment],
    dets: &[Detection],
    camera: &crate::geometry::Camera,
) -> Result<Vec<u8>, String> {
    let img = crate::draw::overlay_scene(rgb, segments, dets, camera);
    let mut out = Vec::new();
    image::DynamicImage::ImageRgb8(img)
        .write_to(&mut std::io::Cursor::new(&mut out), image::ImageFormat::Png)
        .map_err(|e| e.to_string())?;
    Ok(out)
}

/// Everything the pool job needs.
struct JobInput {
    body: RawBody,
    kind: RouteKind,
    /// The `{name}` of `/v1/vision/custom/{name}`.
    custom: Option<String>,
    annotate: bool,
    registry: Arc<Registry>,
    detector: super::state::DetectFn,
    limits: Limits,
    received: Instant,
    default_timeout: Duration,
    max_timeout: Duration,
    cancel: Cancel,
    streams: Arc<Streams>,
}

/// Cancels its flag when dropped: held by the handler, so a client that goes away (hyper
/// drops the handler's future) stops its detection at the next job boundary.
struct CancelOnDrop(Cancel);

impl Drop for CancelOnDrop {
    fn drop(&mut self) {
        self.0.cancel();
    }
}

/// The error of a detection stopped because its client had gone (never sent: nobody is
/// listening; it exists so the job can return).
fn cancelled_err() -> ApiError {
    ApiError::new(ErrorCode::Internal, "cancelled: the client has gone")
}

/// Parse (JSON bodies), validate, decode and detect. Runs on the pool.
fn run_job(input: JobInput) -> Result<JobOutput, ApiError> {
    let up: Upload = match input.body {
        RawBody::Multipart(u) => *u,
        RawBody::Json(b) => parse_json_body(&b)?,
    };
    let mut r = match input.kind {
        RouteKind::Detect => Resolved::new(&up.params, &input.registry, input.max_timeout)?,
        RouteKind::DeepStack => Resolved::deepstack(
            &up,
            input.custom.as_deref(),
            &input.registry,
            input.max_timeout,
        )?,
    };
    // The stream's turn is taken as the job starts; given up (dropped) on any error below.
    let ticket = match (&r.stream, input.kind) {
        (Some(name), RouteKind::Detect) => Some(input.streams.ticket(name)),
        _ => None,
    };
    let deadline = r.deadline(input.received, input.default_timeout);
    r.detect.deadline = Some(deadline);
    r.detect.cancel = Some(input.cancel.clone());
    let deadline_err = || {
        ApiError::new(
            ErrorCode::DeadlineExceeded,
            format!(
                "deadline of {} ms passed",
                r.timeout.unwrap_or(input.default_timeout).as_millis()
            ),
        )
    };
    if Instant::now() >= deadline {
        return Err(deadline_err());
    }
    let t = Instant::now();
    let dec = decode_frame(&up, &r, &input.limits)?;
    let decode_ms = ms(t.elapsed());
    if input.cancel.is_cancelled() {
        return Err(cancelled_err());
    }
    if Instant::now() >= deadline {
        return Err(deadline_err());
    }
    let mut out = (input.detector)(&input.registry, &r.models, &dec.frame, &r.detect).map_err(
        |e| match e {
            DetectError::DeadlineExceeded { .. } => deadline_err(),
            DetectError::Cancelled { .. } => cancelled_err(),
            e @ DetectError::ImageTooSmall { .. } => {
                ApiError::new(ErrorCode::InvalidImage, e.to_string())
            }
            other => ApiError::internal(other),
        },
    )?;
    let summary = SceneSummary::from(&out);
    let mut detections = std::mem::take(&mut out.detections);
    // The contract is score descending; enforce it here too (DeepStack clients rely on it).
    detections.sort_by(|a, b| b.score.total_cmp(&a.score));
    let idx: Vec<usize> = if r.models.is_empty() {
        (0..input.registry.models.len()).collect()
    } else {
        r.models.clone()
    };
    let models = idx
        .iter()
        .map(|&i| {
            let m = &input.registry.models[i];
            ModelRef {
                name: m.name.clone(),
                version: m.version.clone(),
            }
        })
        .collect();
    let segments = out.scene.as_ref().map_or(&[][..], |g| &g.segments[..]);
    let png = if input.annotate {
        Some(
            overlay_png(&dec.rgb, segments, &detections, &dec.frame.camera)
                .map_err(ApiError::internal)?,
        )
    } else {
        None
    };
    let (w, h) = (dec.frame.gray.width, dec.frame.gray.height);
    let wire = if input.kind == RouteKind::Detect && !input.annotate {
        detections
            .iter()
            .map(|d| DetectionDto::with_mask(d, out.scene.as_deref(), r.masks, w, h))
            .collect()
    } else {
        Vec::new()
    };
    Ok(JobOutput {
        image: ImageSize {
            width: w as u32,
            height: h as u32,
        },
        scene: summary,
        detections,
        wire,
        models,
        decode_ms,
        features_ms: out.timing.features_ms,
        scene_ms: out.timing.scene_ms,
        search_ms: out.timing.search_ms,
        nms_ms: out.timing.nms_ms,
        estimated_floor: out.estimated_floor.map(|p| p.coeffs),
        camera: CameraDto::new(&dec.frame.camera, &dec.defaulted),
        warnings: out.warnings.iter().map(WarningDto::from).collect(),
        png,
        ticket,
    })
}

fn wants_png(req: &Request) -> Result<bool, ApiError> {
    let q: axum::extract::Query<AnnotateQuery> = axum::extract::Query::try_from_uri(req.uri())
        .map_err(|e| ApiError::new(ErrorCode::BadRequest, e.body_text()))?;
    if q.annotate == Some(true) {
        return Ok(true);
    }
    let accept = req
        .headers()
        .get(header::ACCEPT)
        .and_then(|v| v.to_str().ok())
        .unwrap_or("");
    Ok(accept.split(',').any(|a| a.trim().starts_with("image/png"))
        && !accept.contains("application/json"))
}

/// Query of `POST /v1/detect`.
///
/// Any other query parameter is refused (400 `bad_request`, naming it), as the OpenAPI
/// document declares only this one: a misspelt `anotate=true` must not pass silently.
#[derive(Debug, serde::Deserialize, utoipa::IntoParams)]
#[into_params(parameter_in = Query)]
#[serde(deny_unknown_fields)]
pub struct AnnotateQuery {
    /// Return the overlay PNG instead of JSON (also: `Accept: image/png`).
    pub annotate: Option<bool>,
}

/// The shared pipeline of both detection routes.
async fn detect_common(
    state: AppState,
    req: Request,
    kind: RouteKind,
    custom: Option<String>,
) -> Result<(JobOutput, TimingMs, Instant), ApiError> {
    let received = Instant::now();
    let annotate = kind == RouteKind::Detect && wants_png(&req)?;
    let cfg = state.config().clone();
    let ct = req
        .headers()
        .get(header::CONTENT_TYPE)
        .and_then(|v| v.to_str().ok())
        .unwrap_or("")
        .to_string();
    let essence = ct
        .split(';')
        .next()
        .unwrap_or("")
        .trim()
        .to_ascii_lowercase();
    let is_multipart = essence == "multipart/form-data";
    let is_json = essence == "application/json" && kind == RouteKind::Detect;
    if !is_multipart && !is_json {
        return Err(ApiError::new(
            ErrorCode::UnsupportedMediaType,
            format!(
                "content type {ct:?} is not accepted: send multipart/form-data{}",
                if kind == RouteKind::Detect {
                    " or application/json"
                } else {
                    ""
                }
            ),
        ));
    }
    let key_pending = req.extensions().get::<KeyPending>().is_some();
    let content_length = req
        .headers()
        .get(header::CONTENT_LENGTH)
        .and_then(|v| v.to_str().ok())
        .and_then(|v| v.parse::<u64>().ok());
    let m = state.metrics();

    // Admission 1: bounded concurrent uploads (the memory bound), held until the answer.
    let _upload = tokio::time::timeout(
        cfg.body_timeout,
        state.inner.uploads.clone().acquire_owned(),
    )
    .await
    .map_err(|_| {
        ApiError::new(
            ErrorCode::Overloaded,
            format!("all {} upload slots busy", cfg.max_uploads),
        )
        .retry_after(cfg.retry_after_s)
    })?
    .map_err(ApiError::internal)?;
    let body = {
        let _g = m.uploads.track();
        read_body(
            req.into_body(),
            content_length,
            cfg.max_body_bytes,
            cfg.body_timeout,
        )
        .await?
    };
    let raw = if is_multipart {
        let up = parse_multipart(&ct, body, kind).await?;
        if key_pending && !state.key_ok(up.api_key.as_deref()) {
            return Err(ApiError::new(
                ErrorCode::Unauthorized,
                "a valid API key is required (api_key field or Authorization: Bearer <key>)",
            ));
        }
        RawBody::Multipart(Box::new(up))
    } else {
        RawBody::Json(body)
    };
    let pre_deadline = match &raw {
        RawBody::Multipart(up) => up
            .params
            .timeout_ms
            .filter(|t| *t >= 1 && u128::from(*t) <= cfg.max_request_timeout.as_millis())
            .map(Duration::from_millis)
            .unwrap_or(cfg.request_timeout),
        RawBody::Json(_) => cfg.request_timeout,
    };
    let pre_deadline = received + pre_deadline;

    // Admission 2: a compute slot, taken after the body is read, with a short bounded wait.
    let wait_start = Instant::now();
    let permit = {
        let _w = m.waiting.track();
        match tokio::time::timeout(cfg.queue_wait, state.inner.compute.clone().acquire_owned())
            .await
        {
            Ok(Ok(p)) => p,
            Ok(Err(e)) => return Err(ApiError::internal(e)),
            Err(_) => {
                return Err(ApiError::new(
                    ErrorCode::Overloaded,
                    format!(
                        "all {} compute slots busy for {} ms; retry after {} s",
                        cfg.max_inflight,
                        cfg.queue_wait.as_millis(),
                        cfg.retry_after_s
                    ),
                )
                .retry_after(cfg.retry_after_s))
            }
        }
    };
    let permit_wait = wait_start.elapsed();
    let cancel = Cancel::new();
    let _cancel_on_drop = CancelOnDrop(cancel.clone());
    let input = JobInput {
        body: raw,
        kind,
        custom,
        annotate,
        registry: state.registry(),
        detector: state.engine().detector(),
        limits: Limits {
            max_pixels: cfg.max_pixels,
            max_bytes: cfg.max_body_bytes,
        },
        received,
        default_timeout: cfg.request_timeout,
        max_timeout: cfg.max_request_timeout,
        cancel: cancel.clone(),
        streams: state.streams().clone(),
    };
    let st = state.clone();
    let result = state
        .pool()
        .run(Some(pre_deadline), move |start| {
            let _permit = permit;
            let _c = st.metrics().compute.track();
            let queue = start.started.duration_since(start.submitted);
            let out = run_job(input);
            if out.is_err() && cancel.is_cancelled() {
                st.metrics()
                    .cancelled
                    .fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                tracing::info!("client gone: detection stopped");
            }
            (queue, out)
        })
        .await;
    let (pool_queue, out) = match result {
        Ok((q, r)) => (q, r),
        Err(JobError::Panicked(msg)) => {
            state
                .metrics()
                .panics
                .fetch_add(1, std::sync::atomic::Ordering::Relaxed);
            return Err(ApiError::internal(format!("detection job panicked: {msg}")));
        }
        Err(JobError::DeadlineBeforeStart) => {
            return Err(ApiError::new(
                ErrorCode::DeadlineExceeded,
                "deadline passed while waiting for a worker; the job was not started",
            ))
        }
        Err(e) => return Err(ApiError::internal(e)),
    };
    let out = out?;
    let queue = permit_wait + pool_queue;
    m.queue_wait.observe(queue.as_secs_f64());
    m.decode.observe(out.decode_ms / 1e3);
    m.detect
        .observe((out.features_ms + out.scene_ms + out.search_ms + out.nms_ms) / 1e3);
    let timing = TimingMs {
        queue: ms(queue),
        decode: out.decode_ms,
        features: out.features_ms,
        scene: out.scene_ms,
        search: out.search_ms,
        nms: out.nms_ms,
        total: 0.0,
    };
    Ok((out, timing, received))
}

/// Detect objects in one image (and optional depth).
#[utoipa::path(
    post,
    path = "/v1/detect",
    tag = "detect",
    params(AnnotateQuery),
    request_body(
        description = "multipart/form-data with parts `image`, optional `depth`, optional `params` (JSON) or params as form fields; or a JSON body with base64 `image` / `depth`.",
        content(
            (DetectMultipart = "multipart/form-data"),
            (DetectJsonRequest = "application/json"),
        )
    ),
    responses(
        (status = 200, description = "Detections, score descending (or the overlay PNG with `annotate=true` / `Accept: image/png`)",
            content((DetectResponse = "application/json"), (Vec<u8> = "image/png"))),
        (status = 400, description = "Bad parts or parameters", body = ErrorBody),
        (status = 401, description = "API key missing or wrong", body = ErrorBody),
        (status = 408, description = "Body not received in time", body = ErrorBody),
        (status = 413, description = "Body or pixel limit exceeded", body = ErrorBody),
        (status = 415, description = "Not multipart/form-data or application/json", body = ErrorBody),
        (status = 422, description = "Depth unusable with this image", body = ErrorBody),
        (status = 503, description = "Overloaded; see Retry-After", body = ErrorBody,
            headers(("Retry-After" = u32, description = "Seconds to wait"))),
        (status = 504, description = "Deadline exceeded", body = ErrorBody),
        (status = 500, description = "Internal error", body = ErrorBody),
    )
)]
pub async fn detect(State(state): State<AppState>, req: Request) -> Response {
    match detect_common(state.clone(), req, RouteKind::Detect, None).await {
        Ok((mut out, mut timing, received)) => {
            if let Some(ticket) = out.ticket.take() {
                // The answer's order is the wire's: `wire` was made from `detections`.
                let ids = ticket.apply(&out.detections).await;
                for (w, id) in out.wire.iter_mut().zip(ids) {
                    w.track_id = Some(id);
                }
            }
            if let Some(png) = out.png {
                state
                    .metrics()
                    .total
                    .observe(received.elapsed().as_secs_f64());
                let mut r = (StatusCode::OK, png).into_response();
                r.headers_mut()
                    .insert(header::CONTENT_TYPE, HeaderValue::from_static("image/png"));
                return r;
            }
            timing.total = ms(received.elapsed());
            let resp = DetectResponse {
                success: true,
                request_id: current_request_id(),
                models: out.models,
                image: out.image,
                detections: out.wire,
                timing_ms: timing,
                estimated_floor: out.estimated_floor,
                camera: out.camera,
                warnings: out.warnings,
                search: out.scene.search,
                support_planes: out.scene.support_planes,
                segments_found: out.scene.segments_found,
            };
            state
                .metrics()
                .total
                .observe(received.elapsed().as_secs_f64());
            json_response(StatusCode::OK, &resp)
        }
        Err(e) => e.into_response(),
    }
}

/// DeepStack-compatible detection (Frigate, Blue Iris, Home Assistant, Node-RED).
#[utoipa::path(
    post,
    path = "/v1/vision/detection",
    tag = "detect",
    request_body(content = DeepStackMultipart, content_type = "multipart/form-data",
        description = "multipart/form-data: `image`, optional `min_confidence` (default 0.45; or `min_score`, not both), `api_key`, `depth`, and the params of /v1/detect as form fields. Unknown fields are ignored."),
    responses(
        (status = 200, description = "Predictions, confidence descending", body = DeepStackResponse),
        (status = 400, description = "Bad parts or parameters", body = ErrorBody),
        (status = 401, description = "API key missing or wrong", body = ErrorBody),
        (status = 408, description = "Body not received in time", body = ErrorBody),
        (status = 413, description = "Body or pixel limit exceeded", body = ErrorBody),
        (status = 415, description = "Not multipart/form-data", body = ErrorBody),
        (status = 422, description = "Depth unusable with this image", body = ErrorBody),
        (status = 503, description = "Overloaded; see Retry-After", body = ErrorBody,
            headers(("Retry-After" = u32, description = "Seconds to wait"))),
        (status = 504, description = "Deadline exceeded", body = ErrorBody),
        (status = 500, description = "Internal error", body = ErrorBody),
    )
)]
pub async fn deepstack(State(state): State<AppState>, req: Request) -> Response {
    deepstack_answer(state, req, None).await
}

/// DeepStack custom-model detection (`DeepstackObject(custom_model=...)`,
/// `CodeProjectAIObject(custom_model=...)`): only the model called `{name}`, or, when no model
/// has that name, every model of the class `{name}`.
#[utoipa::path(
    post,
    path = "/v1/vision/custom/{name}",
    tag = "detect",
    params(("name" = String, Path, description = "A model name, or a class name (then every model of that class)")),
    request_body(content = DeepStackMultipart, content_type = "multipart/form-data",
        description = "As /v1/vision/detection. A `models` field is refused (`duplicate_part`): the path names the model."),
    responses(
        (status = 200, description = "Predictions, confidence descending", body = DeepStackResponse),
        (status = 400, description = "Bad parts or parameters", body = ErrorBody),
        (status = 401, description = "API key missing or wrong", body = ErrorBody),
        (status = 404, description = "No loaded model or class has this name (`model_not_found`)", body = ErrorBody),
        (status = 408, description = "Body not received in time", body = ErrorBody),
        (status = 413, description = "Body or pixel limit exceeded", body = ErrorBody),
        (status = 415, description = "Not multipart/form-data", body = ErrorBody),
        (status = 422, description = "Depth unusable with this image", body = ErrorBody),
        (status = 503, description = "Overloaded; see Retry-After", body = ErrorBody,
            headers(("Retry-After" = u32, description = "Seconds to wait"))),
        (status = 504, description = "Deadline exceeded", body = ErrorBody),
        (status = 500, description = "Internal error", body = ErrorBody),
    )
)]
pub async fn deepstack_custom(
    State(state): State<AppState>,
    Path(name): Path<String>,
    req: Request,
) -> Response {
    deepstack_answer(state, req, Some(name)).await
}

/// Both DeepStack routes: the shared pipeline, answered in DeepStack's shape.
async fn deepstack_answer(state: AppState, req: Request, custom: Option<String>) -> Response {
    match detect_common(state.clone(), req, RouteKind::DeepStack, custom).await {
        Ok((out, _timing, received)) => {
            let predictions: Vec<DeepStackPrediction> = out
                .detections
                .iter()
                .map(|d| DeepStackPrediction {
                    label: d.class.clone(),
                    confidence: d.score,
                    x_min: d.bbox.x0.round() as i64,
                    y_min: d.bbox.y0.round() as i64,
                    x_max: d.bbox.x1.round() as i64,
                    y_max: d.bbox.y1.round() as i64,
                })
                .collect();
            let resp = DeepStackResponse {
                success: true,
                count: predictions.len(),
                predictions,
                inference_ms: received.elapsed().as_millis() as u64,
                request_id: current_request_id(),
            };
            state
                .metrics()
                .total
                .observe(received.elapsed().as_secs_f64());
            json_response(StatusCode::OK, &resp)
        }
        Err(e) => e.into_response(),
    }
}

fn model_infos(reg: &Registry) -> Vec<ModelInfo> {
    reg.models
        .iter()
        .map(|m| ModelInfo::from_model(m, reg.loaded_at_unix_ms))
        .collect()
}

/// List the loaded models.
#[utoipa::path(get, path = "/v1/models", tag = "models",
    responses(
        (status = 200, description = "Loaded models, and the learned grouping (`null` when none)", body = ModelList),
        (status = 401, description = "API key missing or wrong", body = ErrorBody),
    ))]
pub async fn list_models(State(state): State<AppState>) -> Response {
    let reg = state.registry();
    json_response(
        StatusCode::OK,
        &ModelList {
            success: true,
            models: model_infos(&reg),
            grouping: reg.grouping_info.as_ref().map(GroupingInfoDto::from),
        },
    )
}

/// One loaded model.
#[utoipa::path(get, path = "/v1/models/{name}", tag = "models",
    params(("name" = String, Path, description = "Model name")),
    responses(
        (status = 200, description = "The model", body = ModelInfo),
        (status = 401, description = "API key missing or wrong", body = ErrorBody),
        (status = 404, description = "No such model", body = ErrorBody),
    ))]
pub async fn get_model(State(state): State<AppState>, Path(name): Path<String>) -> Response {
    let reg = state.registry();
    match reg.get(&name) {
        Some(m) => json_response(
            StatusCode::OK,
            &ModelInfo::from_model(m, reg.loaded_at_unix_ms),
        ),
        None => ApiError::new(
            ErrorCode::ModelNotFound,
            format!("no loaded model is called {name:?}"),
        )
        .into_response(),
    }
}

/// Reload every model (and the API key file); the old models stay on failure.
#[utoipa::path(post, path = "/v1/models/reload", tag = "models",
    responses(
        (status = 200, description = "New models swapped in", body = ReloadResponse),
        (status = 401, description = "API key missing or wrong", body = ErrorBody),
        (status = 422, description = "Reload failed; previous models kept. The message names the file and field.", body = ErrorBody),
        (status = 500, description = "Internal error", body = ErrorBody),
    ))]
pub async fn reload(State(state): State<AppState>) -> Response {
    match state.reload().await {
        Ok((reg, keys)) => json_response(
            StatusCode::OK,
            &ReloadResponse {
                success: true,
                models: model_infos(&reg),
                api_keys_reloaded: keys,
            },
        ),
        Err(why) => ApiError::new(
            ErrorCode::ReloadFailed,
            format!("reload failed, previous models kept: {why}"),
        )
        .into_response(),
    }
}

fn health(state: &AppState, readiness: bool) -> Response {
    let models = state.registry().models.len();
    if !readiness {
        return json_response(
            StatusCode::OK,
            &HealthResponse {
                status: "live".into(),
                ready: state.is_ready(),
                models,
            },
        );
    }
    let ready = state.is_ready();
    json_response(
        if ready {
            StatusCode::OK
        } else {
            StatusCode::SERVICE_UNAVAILABLE
        },
        &HealthResponse {
            status: if ready { "ready" } else { "not_ready" }.into(),
            ready,
            models,
        },
    )
}

/// Liveness: 200 whenever the process serves HTTP (never depends on load).
#[utoipa::path(get, path = "/health/live", tag = "health",
    responses((status = 200, description = "Alive", body = HealthResponse)))]
pub async fn live(State(state): State<AppState>) -> Response {
    health(&state, false)
}

/// Readiness: 200 once models are loaded and warmed up, 503 before and while shutting down.
#[utoipa::path(get, path = "/health/ready", tag = "health",
    responses(
        (status = 200, description = "Ready", body = HealthResponse),
        (status = 503, description = "Not ready", body = HealthResponse),
    ))]
pub async fn ready(State(state): State<AppState>) -> Response {
    health(&state, true)
}

/// KServe alias of `/health/live`.
#[utoipa::path(get, path = "/v2/health/live", tag = "health",
    responses((status = 200, description = "Alive", body = HealthResponse)))]
pub async fn live_v2(State(state): State<AppState>) -> Response {
    health(&state, false)
}

/// KServe alias of `/health/ready`.
#[utoipa::path(get, path = "/v2/health/ready", tag = "health",
    responses(
        (status = 200, description = "Ready", body = HealthResponse),
        (status = 503, description = "Not ready", body = HealthResponse),
    ))]
pub async fn ready_v2(State(state): State<AppState>) -> Response {
    health(&state, true)
}

/// Prometheus metrics (text exposition format 0.0.4).
#[utoipa::path(get, path = "/metrics", tag = "ops",
    responses((status = 200, description = "Metrics", body = String, content_type = "text/plain")))]
pub async fn metrics(State(state): State<AppState>) -> Response {
    let reg = state.registry();
    let models: Vec<[&str; 5]> = reg
        .models
        .iter()
        .map(|m| {
            [
                m.name.as_str(),
                m.class.as_str(),
                m.body.kind(),
                m.version.as_str(),
                m.sha256.as_str(),
            ]
        })
        .collect();
    let text = state
        .metrics()
        .render(&models, state.is_ready(), state.pool().threads());
    let mut r = (StatusCode::OK, Body::from(text)).into_response();
    r.headers_mut().insert(
        header::CONTENT_TYPE,
        HeaderValue::from_static("text/plain; version=0.0.4; charset=utf-8"),
    );
    r
}

/// This OpenAPI document.
#[utoipa::path(get, path = "/openapi.json", tag = "ops",
    responses((status = 200, description = "The OpenAPI 3.1 document", body = Object)))]
pub async fn openapi_json() -> Response {
    let doc = super::openapi_string();
    let mut r = (StatusCode::OK, doc).into_response();
    r.headers_mut().insert(
        header::CONTENT_TYPE,
        HeaderValue::from_static("application/json"),
    );
    r
}

/// 404 for every unknown path.
pub async fn not_found(req: Request) -> Response {
    ApiError::new(
        ErrorCode::NotFound,
        format!("no route for {} {}", req.method(), req.uri().path()),
    )
    .into_response()
}
