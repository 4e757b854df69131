//! From an HTTP body to a validated [`Upload`] and [`Resolved`] parameters, and then (on the
//! pool) to a [`Frame`]. Every problem becomes an [`ApiError`] naming the part or field.
//!
//! Part policy: `POST /v1/detect` rejects unknown parts (`unknown_part`) so typos are caught;
//! the DeepStack route ignores them, as DeepStack clients send extra fields. A part sent twice
//! is `duplicate_part` on both.

use std::time::{Duration, Instant};

use axum::body::Body;
use base64::Engine;
use bytes::{Bytes, BytesMut};
use futures_util::StreamExt;

use super::dto::{DetectJsonRequest, ParamsDto};
use super::error::{ApiError, ErrorCode};
use crate::detect::{DetectParams, RegionModels, SearchMode};
use crate::geometry::{Camera, PartialCamera, Plane};
use crate::model::Registry;
use crate::raster::decode::{decode_depth, decode_image, DecodeError, DepthSpec, Limits};
use crate::raster::{Depth, Frame, Gray};

/// Which route the body came to.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum RouteKind {
    /// `POST /v1/detect`.
    Detect,
    /// `POST /v1/vision/detection` and `POST /v1/vision/custom/{name}`.
    DeepStack,
}

/// The parts of a detection request, still encoded.
#[derive(Clone, Debug, Default)]
pub struct Upload {
    /// Encoded image.
    pub image: Bytes,
    /// Encoded depth.
    pub depth: Option<Bytes>,
    /// Parameters.
    pub params: ParamsDto,
    /// DeepStack `api_key` form field.
    pub api_key: Option<String>,
    /// DeepStack `min_confidence`.
    pub min_confidence: Option<f64>,
}

/// A received body before parsing.
#[derive(Debug)]
pub enum RawBody {
    /// A parsed multipart body.
    Multipart(Box<Upload>),
    /// An `application/json` body, parsed on the pool (it can be large: base64 images).
    Json(Bytes),
}

/// Read a whole body, refusing more than `limit` bytes (413) and bodies that take longer
/// than `timeout` to arrive (408: slow clients). A `Content-Length` over the limit is refused
/// before reading.
pub async fn read_body(
    body: Body,
    content_length: Option<u64>,
    limit: usize,
    timeout: Duration,
) -> Result<Bytes, ApiError> {
    let too_large = || {
        ApiError::new(
            ErrorCode::BodyTooLarge,
            format!("request body exceeds --max-body-bytes = {limit} bytes"),
        )
    };
    if content_length.is_some_and(|n| n > limit as u64) {
        return Err(too_large());
    }
    let read = async {
        let mut buf = BytesMut::new();
        let mut stream = body.into_data_stream();
        while let Some(chunk) = stream.next().await {
            let data = chunk.map_err(|e| {
                ApiError::new(
                    ErrorCode::BadRequest,
                    format!("error reading the body: {e}"),
                )
            })?;
            if buf.len() + data.len() > limit {
                return Err(too_large());
            }
            buf.extend_from_slice(&data);
        }
        Ok(buf.freeze())
    };
    match tokio::time::timeout(timeout, read).await {
        Ok(r) => r,
        Err(_) => Err(ApiError::new(
            ErrorCode::BodyTimeout,
            format!(
                "request body not received within {} ms",
                timeout.as_millis()
            ),
        )),
    }
}

const NUMBER_KEYS: &[&str] = &[
    "fx",
    "fy",
    "cx",
    "cy",
    "depth_scale",
    "baseline_m",
    "min_score",
    "nms_iou",
    "camera_height_m",
    "camera_pitch_deg",
];
const INT_KEYS: &[&str] = &["max_detections", "timeout_ms"];
const BOOL_KEYS: &[&str] = &[
    "use_prior",
    "masks",
    "snap",
    "unknown_objects",
    "require_segment",
];
const SEARCH_VALUES: &str = "auto, regions, windows";
const REGION_MODELS_VALUES: &str = "segment-first, all";

/// A parameter that takes one of a few names (`values`, listed in the error): `None` when
/// absent, else the parsed value or `invalid_parameter` naming the field.
fn named_choice<T>(
    field: &str,
    given: Option<&str>,
    values: &str,
    parse: fn(&str) -> Option<T>,
) -> Result<Option<T>, ApiError> {
    given
        .map(|s| {
            parse(s.trim())
                .ok_or_else(|| bad_param(field, format!("must be one of {values} (got {s:?})")))
        })
        .transpose()
}

fn bad_param(field: &str, msg: impl std::fmt::Display) -> ApiError {
    ApiError::new(ErrorCode::InvalidParameter, format!("{field}: {msg}"))
}

/// Turn one plain form field into a JSON value of the [`ParamsDto`] key.
fn form_value(key: &str, text: &str) -> Result<Option<serde_json::Value>, ApiError> {
    use serde_json::Value;
    let t = text.trim();
    if NUMBER_KEYS.contains(&key) {
        let v: f64 = t
            .parse()
            .map_err(|_| bad_param(key, format!("must be a number (got {t:?})")))?;
        let n = serde_json::Number::from_f64(v)
            .ok_or_else(|| bad_param(key, format!("must be a finite number (got {t:?})")))?;
        return Ok(Some(Value::Number(n)));
    }
    if INT_KEYS.contains(&key) {
        let v: u64 = t
            .parse()
            .map_err(|_| bad_param(key, format!("must be a non-negative integer (got {t:?})")))?;
        return Ok(Some(Value::from(v)));
    }
    if BOOL_KEYS.contains(&key) {
        return match t.to_ascii_lowercase().as_str() {
            "true" | "1" | "yes" | "on" => Ok(Some(Value::Bool(true))),
            "false" | "0" | "no" | "off" => Ok(Some(Value::Bool(false))),
            _ => Err(bad_param(key, format!("must be true or false (got {t:?})"))),
        };
    }
    match key {
        "search" | "region_models" | "fusion" | "stream" => {
            Ok(Some(Value::String(t.to_string())))
        }
        "size_prior" => serde_json::from_str::<Value>(t).map(Some).map_err(|e| {
            bad_param(
                key,
                format!("must be a JSON object by class, e.g. {{\"mug\": {{\"mean_m\": 0.1, \"sd_m\": 0.02}}}} ({e})"),
            )
        }),
        "models" | "classes" | "families" => Ok(Some(Value::Array(
            t.split(',')
                .map(str::trim)
                .filter(|s| !s.is_empty())
                .map(|s| Value::String(s.to_string()))
                .collect(),
        ))),
        "floor_plane" => {
            let inner = t.trim_start_matches('[').trim_end_matches(']');
            let mut vals = Vec::new();
            for p in inner.split(',') {
                let v: f64 = p.trim().parse().map_err(|_| {
                    bad_param(key, format!("must be four numbers a,b,c,d (got {t:?})"))
                })?;
                vals.push(
                    serde_json::Number::from_f64(v)
                        .map(Value::Number)
                        .ok_or_else(|| bad_param(key, "values must be finite"))?,
                );
            }
            Ok(Some(Value::Array(vals)))
        }
        _ => Ok(None),
    }
}

fn invalid_json(what: &str, e: impl std::fmt::Display) -> ApiError {
    ApiError::new(ErrorCode::InvalidJson, format!("{what}: {e}"))
}

/// Parse a `multipart/form-data` body that has already been read whole.
pub async fn parse_multipart(
    content_type: &str,
    body: Bytes,
    kind: RouteKind,
) -> Result<Upload, ApiError> {
    let boundary = multer::parse_boundary(content_type)
        .map_err(|e| e.to_string())
        .and_then(|b| {
            if b.is_empty() {
                Err("the boundary is empty".to_string())
            } else {
                Ok(b)
            }
        })
        .map_err(|e| {
            ApiError::new(
                ErrorCode::InvalidMultipart,
                format!("content type {content_type:?}: {e}"),
            )
        })?;
    let stream = futures_util::stream::once(async move { Ok::<Bytes, std::io::Error>(body) });
    let mut mp = multer::Multipart::new(stream, boundary);
    let mut up = Upload::default();
    let mut image: Option<Bytes> = None;
    let mut params_json: Option<serde_json::Map<String, serde_json::Value>> = None;
    let mut fields = serde_json::Map::new();
    let mut seen = std::collections::HashSet::new();
    loop {
        let field = match mp.next_field().await {
            Ok(Some(f)) => f,
            Ok(None) => break,
            Err(e) => {
                return Err(ApiError::new(
                    ErrorCode::InvalidMultipart,
                    format!("multipart body: {e}"),
                ))
            }
        };
        let name = field.name().unwrap_or("").to_string();
        let data = field.bytes().await.map_err(|e| {
            ApiError::new(ErrorCode::InvalidMultipart, format!("part `{name}`: {e}"))
        })?;
        let known = matches!(name.as_str(), "image" | "depth" | "params")
            || NUMBER_KEYS.contains(&name.as_str())
            || INT_KEYS.contains(&name.as_str())
            || BOOL_KEYS.contains(&name.as_str())
            || matches!(
                name.as_str(),
                "models"
                    | "classes"
                    | "families"
                    | "floor_plane"
                    | "search"
                    | "region_models"
                    | "fusion"
                    | "size_prior"
                    | "stream"
            )
            || (kind == RouteKind::DeepStack
                && matches!(name.as_str(), "min_confidence" | "api_key"));
        if !known {
            if kind == RouteKind::DeepStack {
                continue;
            }
            return Err(ApiError::new(
                ErrorCode::UnknownPart,
                format!(
                    "unknown part `{name}` (parts: image, depth, params, or a params key as a form field)"
                ),
            ));
        }
        if !seen.insert(name.clone()) {
            return Err(ApiError::new(
                ErrorCode::DuplicatePart,
                format!("part `{name}` was sent more than once"),
            ));
        }
        let text = || {
            std::str::from_utf8(&data).map(str::to_string).map_err(|_| {
                ApiError::new(
                    ErrorCode::InvalidMultipart,
                    format!("part `{name}` is not valid UTF-8 text"),
                )
            })
        };
        match name.as_str() {
            "image" => image = Some(data.clone()),
            "depth" => up.depth = Some(data.clone()),
            "params" => {
                let t = text()?;
                let v: serde_json::Value =
                    serde_json::from_str(&t).map_err(|e| invalid_json("part `params`", e))?;
                match v {
                    serde_json::Value::Object(m) => params_json = Some(m),
                    _ => {
                        return Err(invalid_json(
                            "part `params`",
                            "must be a JSON object of parameters",
                        ))
                    }
                }
            }
            "api_key" => up.api_key = Some(text()?.trim().to_string()),
            "min_confidence" => {
                let t = text()?;
                let v: f64 = t.trim().parse().map_err(|_| {
                    bad_param("min_confidence", format!("must be a number (got {t:?})"))
                })?;
                if !(0.0..=1.0).contains(&v) {
                    return Err(bad_param(
                        "min_confidence",
                        format!("must be in [0, 1] (got {v})"),
                    ));
                }
                up.min_confidence = Some(v);
            }
            key => {
                let t = text()?;
                if let Some(v) = form_value(key, &t)? {
                    fields.insert(key.to_string(), v);
                }
            }
        }
    }
    let mut merged = params_json.unwrap_or_default();
    for (k, v) in fields {
        if merged.contains_key(&k) {
            return Err(ApiError::new(
                ErrorCode::DuplicatePart,
                format!("`{k}` is both a form field and a key of the `params` part"),
            ));
        }
        merged.insert(k, v);
    }
    up.params = params_from_map(merged)?;
    up.image = image.ok_or_else(|| {
        ApiError::new(
            ErrorCode::MissingImage,
            "the multipart body has no `image` part",
        )
    })?;
    Ok(up)
}

/// The parameters of a JSON object; an error names the key that does not fit (serde alone
/// does not say which field had the wrong type).
fn params_from_map(m: serde_json::Map<String, serde_json::Value>) -> Result<ParamsDto, ApiError> {
    serde_json::from_value(serde_json::Value::Object(m.clone())).map_err(|e| {
        let key = m.iter().find(|(k, v)| {
            let one = serde_json::Map::from_iter([((*k).clone(), (*v).clone())]);
            serde_json::from_value::<ParamsDto>(serde_json::Value::Object(one)).is_err()
        });
        match key {
            Some((k, _)) => invalid_json(&format!("params: `{k}`"), e),
            None => invalid_json("params", e),
        }
    })
}

/// Parse an `application/json` detection body (on the pool).
pub fn parse_json_body(body: &[u8]) -> Result<Upload, ApiError> {
    let req: DetectJsonRequest =
        serde_json::from_slice(body).map_err(|e| invalid_json("body", e))?;
    let b64 = base64::engine::general_purpose::STANDARD;
    let image = b64.decode(req.image.trim()).map_err(|e| {
        ApiError::new(
            ErrorCode::InvalidJson,
            format!("image: not valid base64: {e}"),
        )
    })?;
    let depth = match req.depth {
        Some(d) => Some(Bytes::from(b64.decode(d.trim()).map_err(|e| {
            ApiError::new(
                ErrorCode::InvalidJson,
                format!("depth: not valid base64: {e}"),
            )
        })?)),
        None => None,
    };
    Ok(Upload {
        image: Bytes::from(image),
        depth,
        params: req.params.unwrap_or_default(),
        api_key: None,
        min_confidence: None,
    })
}

/// Parameters checked against their ranges and the registry.
#[derive(Clone, Debug)]
pub struct Resolved {
    /// Detection settings (deadline set by the caller).
    pub detect: DetectParams,
    /// Model indices (empty = all).
    pub models: Vec<usize>,
    /// Intrinsics given by the request (defaults fill the rest once the size is known).
    pub fx: Option<f32>,
    /// See `fx`.
    pub fy: Option<f32>,
    /// See `fx`.
    pub cx: Option<f32>,
    /// See `fx`.
    pub cy: Option<f32>,
    /// Depth decoding.
    pub depth_scale: Option<f32>,
    /// Disparity baseline.
    pub baseline_m: Option<f32>,
    /// The request's deadline budget.
    pub timeout: Option<Duration>,
    /// Attach each detection's segment mask to the answer.
    pub masks: bool,
    /// The client's stream, checked by [`super::streams::check_stream_name`].
    pub stream: Option<String>,
}

/// Largest size a request's size prior may give, metres.
pub const SIZE_PRIOR_MAX_M: f64 = 10.0;

/// The request's size priors, checked: every class is one a loaded model detects, and each
/// gives a mean and sd, or a range, in `(0, SIZE_PRIOR_MAX_M]` metres.
fn size_priors(
    m: &std::collections::BTreeMap<String, super::dto::SizePriorRequestDto>,
    registry: &Registry,
) -> Result<std::collections::BTreeMap<String, crate::prior::SizePrior>, ApiError> {
    use crate::prior::{SizeDimension, SizePrior};
    let mut out = std::collections::BTreeMap::new();
    for (class, d) in m {
        let field = |k: &str| format!("size_prior.{class}.{k}");
        if !registry.models.iter().any(|x| &x.class == class) {
            let mut classes: Vec<&str> = registry.models.iter().map(|x| x.class.as_str()).collect();
            classes.sort_unstable();
            classes.dedup();
            return Err(bad_param(
                &format!("size_prior.{class}"),
                format!(
                    "no loaded model detects class {class:?} (classes: {})",
                    classes.join(", ")
                ),
            ));
        }
        let metres = |k: &str, v: f64| -> Result<f32, ApiError> {
            if v.is_finite() && v > 0.0 && v <= SIZE_PRIOR_MAX_M {
                Ok(v as f32)
            } else {
                Err(bad_param(
                    &field(k),
                    format!("must be in (0, {SIZE_PRIOR_MAX_M}] metres (got {v})"),
                ))
            }
        };
        let (mu, sigma) = match (d.mean_m, d.sd_m, d.min_m, d.max_m) {
            (Some(mean), Some(sd), None, None) => (metres("mean_m", mean)?, metres("sd_m", sd)?),
            (None, None, Some(lo), Some(hi)) => {
                let (lo, hi) = (metres("min_m", lo)?, metres("max_m", hi)?);
                if lo >= hi {
                    return Err(bad_param(
                        &field("max_m"),
                        format!("must be above min_m ({lo} m)"),
                    ));
                }
                (0.5 * (lo + hi), 0.25 * (hi - lo))
            }
            _ => {
                return Err(bad_param(
                    &format!("size_prior.{class}"),
                    "give mean_m and sd_m, or min_m and max_m",
                ))
            }
        };
        out.insert(
            class.clone(),
            SizePrior {
                dimension: SizeDimension::Height,
                mu_m: mu,
                sigma_m: sigma,
            },
        );
    }
    Ok(out)
}

fn finite_f32(field: &str, v: f64) -> Result<f32, ApiError> {
    let f = v as f32;
    if !f.is_finite() {
        return Err(bad_param(
            field,
            format!("must be a finite number (got {v})"),
        ));
    }
    Ok(f)
}

fn positive(field: &str, v: Option<f64>) -> Result<Option<f32>, ApiError> {
    match v {
        None => Ok(None),
        Some(v) => {
            let f = finite_f32(field, v)?;
            if f <= 0.0 {
                return Err(bad_param(field, format!("must be > 0 (got {v})")));
            }
            Ok(Some(f))
        }
    }
}

fn unit(field: &str, v: Option<f64>, default: f32) -> Result<f32, ApiError> {
    match v {
        None => Ok(default),
        Some(v) if (0.0..=1.0).contains(&v) => Ok(v as f32),
        Some(v) => Err(bad_param(field, format!("must be in [0, 1] (got {v})"))),
    }
}

/// Largest `max_detections` a request may ask for.
pub const MAX_DETECTIONS_LIMIT: u64 = 1000;

/// The DeepStack routes' default `min_confidence`: DeepStack's own default, which its clients
/// also send. The other defaults are [`DetectParams::default`]'s.
pub const DEEPSTACK_MIN_CONFIDENCE: f64 = 0.45;

/// The models `POST /v1/vision/custom/{name}` runs: the model called `name`, else every model
/// of the class `name`; neither is 404 `model_not_found`.
pub fn custom_models(registry: &Registry, name: &str) -> Result<Vec<usize>, ApiError> {
    if let Some(i) = registry.index_of(name) {
        return Ok(vec![i]);
    }
    let of_class: Vec<usize> = (0..registry.models.len())
        .filter(|&i| registry.models[i].class == name)
        .collect();
    if of_class.is_empty() {
        let models: Vec<&str> = registry.models.iter().map(|m| m.name.as_str()).collect();
        let mut classes: Vec<&str> = registry.models.iter().map(|m| m.class.as_str()).collect();
        classes.sort_unstable();
        classes.dedup();
        return Err(ApiError::new(
            ErrorCode::ModelNotFound,
            format!(
                "custom model {name:?}: no loaded model or class has this name (models: {}; classes: {})",
                models.join(", "),
                classes.join(", ")
            ),
        ));
    }
    Ok(of_class)
}

impl Resolved {
    /// Check every parameter; `max_timeout` caps `timeout_ms`.
    pub fn new(
        p: &ParamsDto,
        registry: &Registry,
        max_timeout: Duration,
    ) -> Result<Resolved, ApiError> {
        let defaults = DetectParams::default();
        let fx = positive("fx", p.fx)?;
        let fy = positive("fy", p.fy)?;
        let cx = p.cx.map(|v| finite_f32("cx", v)).transpose()?;
        let cy = p.cy.map(|v| finite_f32("cy", v)).transpose()?;
        let depth_scale = positive("depth_scale", p.depth_scale)?;
        let baseline_m = positive("baseline_m", p.baseline_m)?;
        let min_score = unit("min_score", p.min_score, defaults.min_score)?;
        let nms_iou = unit("nms_iou", p.nms_iou, defaults.nms_iou)?;
        let max_detections = match p.max_detections {
            None => defaults.max_detections,
            Some(n) if (1..=MAX_DETECTIONS_LIMIT).contains(&n) => n as usize,
            Some(n) => {
                return Err(bad_param(
                    "max_detections",
                    format!("must be in 1 ..= {MAX_DETECTIONS_LIMIT} (got {n})"),
                ))
            }
        };
        let floor_plane = match (&p.floor_plane, p.camera_height_m, p.camera_pitch_deg) {
            (Some(_), Some(_), _) | (Some(_), _, Some(_)) => {
                return Err(bad_param(
                    "floor_plane",
                    "give floor_plane or camera_height_m + camera_pitch_deg, not both",
                ))
            }
            (Some(c), None, None) => {
                if c.len() != 4 {
                    return Err(bad_param(
                        "floor_plane",
                        format!("must have 4 numbers [a, b, c, d] (got {})", c.len()),
                    ));
                }
                let mut a = [0f32; 4];
                for (i, v) in c.iter().enumerate() {
                    a[i] = finite_f32("floor_plane", *v)?;
                }
                Some(Plane::new(a).ok_or_else(|| {
                    bad_param("floor_plane", "the normal (a, b, c) must not be zero")
                })?)
            }
            (None, Some(h), pitch) => {
                let h = positive("camera_height_m", Some(h))?.unwrap_or(1.0);
                let pitch = pitch.unwrap_or(0.0);
                if !(-90.0..=90.0).contains(&pitch) {
                    return Err(bad_param(
                        "camera_pitch_deg",
                        format!("must be in [-90, 90] (got {pitch})"),
                    ));
                }
                Plane::from_camera_height(h, pitch as f32)
            }
            (None, None, Some(_)) => {
                return Err(bad_param(
                    "camera_pitch_deg",
                    "needs camera_height_m as well",
                ))
            }
            (None, None, None) => None,
        };
        let timeout = match p.timeout_ms {
            None => None,
            Some(t) if t >= 1 && u128::from(t) <= max_timeout.as_millis() => {
                Some(Duration::from_millis(t))
            }
            Some(t) => {
                return Err(bad_param(
                    "timeout_ms",
                    format!("must be in 1 ..= {} (got {t})", max_timeout.as_millis()),
                ))
            }
        };
        let search = named_choice(
            "search",
            p.search.as_deref(),
            SEARCH_VALUES,
            SearchMode::parse,
        )?
        .unwrap_or(defaults.search);
        let region_models = named_choice(
            "region_models",
            p.region_models.as_deref(),
            REGION_MODELS_VALUES,
            RegionModels::parse,
        )?
        .unwrap_or(defaults.region_models);
        let fusion = named_choice(
            "fusion",
            p.fusion.as_deref(),
            crate::detect::FUSION_VALUES,
            crate::detect::Fusion::parse,
        )?
        .unwrap_or(defaults.fusion);
        crate::detect::check_fusion(registry, fusion).map_err(|e| bad_param("fusion", e))?;
        let size_priors = match &p.size_prior {
            None => std::collections::BTreeMap::new(),
            Some(m) => size_priors(m, registry)?,
        };
        let classes = match &p.classes {
            None => None,
            Some(c) if c.is_empty() => None,
            Some(c) => {
                crate::detect::unknown::check_classes(registry, c)
                    .map_err(|e| bad_param("classes", e))?;
                Some(c.clone())
            }
        };
        let families = match &p.families {
            None => None,
            Some(f) if f.is_empty() => None,
            Some(f) => {
                crate::detect::check_families(registry, f).map_err(|e| bad_param("families", e))?;
                Some(f.clone())
            }
        };
        if let Some(s) = &p.stream {
            super::streams::check_stream_name(s).map_err(|e| bad_param("stream", e))?;
        }
        let mut models = Vec::new();
        if let Some(names) = &p.models {
            if !(names.is_empty() || (names.len() == 1 && names[0] == "all")) {
                for n in names {
                    let i = registry.index_of(n).ok_or_else(|| {
                        let known: Vec<&str> =
                            registry.models.iter().map(|m| m.name.as_str()).collect();
                        ApiError::new(
                            ErrorCode::UnknownModel,
                            format!(
                                "models: no loaded model is called {n:?} (loaded: {})",
                                known.join(", ")
                            ),
                        )
                    })?;
                    if !models.contains(&i) {
                        models.push(i);
                    }
                }
            }
        }
        Ok(Resolved {
            detect: DetectParams {
                min_score,
                max_detections,
                nms_iou,
                use_prior: p.use_prior.unwrap_or(defaults.use_prior),
                floor_plane,
                search,
                region_models,
                fusion,
                snap_to_segment: p.snap.unwrap_or(defaults.snap_to_segment),
                size_priors,
                unknown_objects: p.unknown_objects.unwrap_or(defaults.unknown_objects),
                classes,
                families,
                require_segment: p.require_segment.unwrap_or(defaults.require_segment),
                ..defaults
            },
            models,
            fx,
            fy,
            cx,
            cy,
            depth_scale,
            baseline_m,
            timeout,
            masks: p.masks.unwrap_or(false),
            stream: p.stream.clone(),
        })
    }

    /// The parameters of a DeepStack request. The minimum score is `min_confidence` (default
    /// [`DEEPSTACK_MIN_CONFIDENCE`]) or `min_score`; both is `duplicate_part`. `custom` is the
    /// `{name}` of `/v1/vision/custom/{name}` (see [`custom_models`]); with it, a `models` field
    /// is `duplicate_part`.
    pub fn deepstack(
        up: &Upload,
        custom: Option<&str>,
        registry: &Registry,
        max_timeout: Duration,
    ) -> Result<Resolved, ApiError> {
        if up.min_confidence.is_some() && up.params.min_score.is_some() {
            return Err(ApiError::new(
                ErrorCode::DuplicatePart,
                "min_confidence and min_score are both given: they are the same threshold, send one",
            ));
        }
        if let (Some(name), Some(_)) = (custom, &up.params.models) {
            return Err(ApiError::new(
                ErrorCode::DuplicatePart,
                format!(
                    "models: the path /v1/vision/custom/{name} already names the model; do not send a models field as well"
                ),
            ));
        }
        let mut r = Resolved::new(&up.params, registry, max_timeout)?;
        if up.params.min_score.is_none() {
            r.detect.min_score = up.min_confidence.unwrap_or(DEEPSTACK_MIN_CONFIDENCE) as f32;
        }
        // DeepStack clients expect the classes they know: no unknown objects unless asked.
        r.detect.unknown_objects = up.params.unknown_objects.unwrap_or(false);
        if let Some(name) = custom {
            r.models = custom_models(registry, name)?;
        }
        Ok(r)
    }

    /// The deadline of a request that arrived at `received`.
    pub fn deadline(&self, received: Instant, default: Duration) -> Instant {
        received + self.timeout.unwrap_or(default)
    }
}

fn decode_err(e: DecodeError) -> ApiError {
    let code = match &e {
        DecodeError::BodyTooLarge { .. } => ErrorCode::BodyTooLarge,
        _ if e.is_limit() => ErrorCode::ImageTooLarge,
        DecodeError::BadParameter { .. } => ErrorCode::InvalidParameter,
        _ if e.field() == "depth" => ErrorCode::InvalidDepth,
        _ => ErrorCode::InvalidImage,
    };
    ApiError::new(code, e.to_string())
}

/// The decoded frame of a request, and its decode time.
#[derive(Debug)]
pub struct Decoded {
    /// The frame.
    pub frame: Frame,
    /// The decoded RGB image (for overlays).
    pub rgb: image::RgbImage,
    /// The intrinsics the request did not give (defaulted): any of `fx`, `fy`, `cx`, `cy`.
    pub defaulted: Vec<&'static str>,
}

/// Decode the image and depth and assemble the frame (CPU-heavy: call on the pool).
pub fn decode_frame(up: &Upload, r: &Resolved, limits: &Limits) -> Result<Decoded, ApiError> {
    if up.image.is_empty() {
        return Err(ApiError::new(
            ErrorCode::InvalidImage,
            "image: the part is empty (0 bytes)",
        ));
    }
    let rgb = decode_image(&up.image, limits).map_err(decode_err)?;
    let (w, h) = (rgb.width() as usize, rgb.height() as usize);
    let px = (w as u64) * (h as u64);
    if px > limits.max_pixels {
        return Err(ApiError::new(
            ErrorCode::ImageTooLarge,
            format!(
                "image: {w}x{h} = {px} pixels exceeds --max-pixels = {}",
                limits.max_pixels
            ),
        ));
    }
    let given = PartialCamera {
        fx: r.fx,
        fy: r.fy,
        cx: r.cx,
        cy: r.cy,
    };
    let (camera, defaulted) = Camera::with_defaults(given, w, h)
        .map_err(|e| ApiError::new(ErrorCode::InvalidParameter, e.to_string()))?;
    let depth: Option<Depth> = match &up.depth {
        None => None,
        Some(b) if b.is_empty() => {
            return Err(ApiError::new(
                ErrorCode::InvalidDepth,
                "depth: the part is empty (0 bytes)",
            ))
        }
        Some(b) => {
            // Only the request's own fx: disparity must not fall back on a default.
            let spec = DepthSpec {
                depth_scale: r.depth_scale,
                baseline_m: r.baseline_m,
                fx: r.fx,
            };
            let d = decode_depth(b, &spec, limits).map_err(decode_err)?;
            if d.valid_fraction() == 0.0 {
                return Err(ApiError::new(
                    ErrorCode::InvalidDepth,
                    format!(
                        "depth: no pixel has a valid depth in [{}, {}] m (all zero, NaN, negative or out of range)",
                        crate::raster::MIN_DEPTH_M,
                        crate::raster::MAX_DEPTH_M
                    ),
                ));
            }
            Some(d)
        }
    };
    let gray = Gray::from_rgb(&rgb);
    let frame = Frame::new(gray, depth, camera)
        .map_err(|e| ApiError::new(ErrorCode::InvalidDepth, e.to_string()))?
        .with_color(rgb.clone());
    Ok(Decoded {
        frame,
        rgb,
        defaulted,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn form_values_parse_and_fail_with_the_field() {
        assert_eq!(
            form_value("fx", " 525 ").unwrap(),
            Some(serde_json::json!(525.0))
        );
        assert!(form_value("fx", "abc")
            .unwrap_err()
            .message
            .starts_with("fx:"));
        assert!(form_value("fx", "NaN").is_err());
        assert_eq!(
            form_value("models", "a, b").unwrap(),
            Some(serde_json::json!(["a", "b"]))
        );
        assert_eq!(
            form_value("floor_plane", "[0,-1,0,1.5]").unwrap(),
            Some(serde_json::json!([0.0, -1.0, 0.0, 1.5]))
        );
        assert!(form_value("use_prior", "maybe").is_err());
        assert_eq!(form_value("unknown", "x").unwrap(), None);
    }

    fn resolve(p: ParamsDto) -> Result<Resolved, ApiError> {
        Resolved::new(&p, &Registry::default(), Duration::from_secs(60))
    }

    #[test]
    fn ranges_are_checked() {
        assert!(resolve(ParamsDto::default()).is_ok());
        for p in [
            ParamsDto {
                fx: Some(0.0),
                ..Default::default()
            },
            ParamsDto {
                fy: Some(-1.0),
                ..Default::default()
            },
            ParamsDto {
                fx: Some(1e39),
                ..Default::default()
            },
            ParamsDto {
                min_score: Some(1.5),
                ..Default::default()
            },
            ParamsDto {
                nms_iou: Some(-0.1),
                ..Default::default()
            },
            ParamsDto {
                max_detections: Some(0),
                ..Default::default()
            },
            ParamsDto {
                max_detections: Some(1_000_000_000),
                ..Default::default()
            },
            ParamsDto {
                baseline_m: Some(0.0),
                ..Default::default()
            },
            ParamsDto {
                floor_plane: Some(vec![0.0, 0.0, 0.0, 1.0]),
                ..Default::default()
            },
            ParamsDto {
                floor_plane: Some(vec![0.0, 1.0]),
                ..Default::default()
            },
            ParamsDto {
                camera_pitch_deg: Some(10.0),
                ..Default::default()
            },
            ParamsDto {
                timeout_ms: Some(0),
                ..Default::default()
            },
            ParamsDto {
                timeout_ms: Some(61_000),
                ..Default::default()
            },
            ParamsDto {
                models: Some(vec!["nope".into()]),
                ..Default::default()
            },
        ] {
            assert!(resolve(p.clone()).is_err(), "{p:?} accepted");
        }
        let r = resolve(ParamsDto {
            camera_height_m: Some(1.2),
            camera_pitch_deg: Some(20.0),
            ..Default::default()
        })
        .unwrap();
        assert!(r.detect.floor_plane.is_some());
    }

    #[test]
    fn empty_params_resolve_to_the_detector_defaults() {
        assert_eq!(
            resolve(ParamsDto::default()).unwrap().detect,
            DetectParams::default()
        );
    }

    fn png_bytes(img: image::DynamicImage) -> Bytes {
        let mut out = Vec::new();
        img.write_to(&mut std::io::Cursor::new(&mut out), image::ImageFormat::Png)
            .unwrap();
        Bytes::from(out)
    }

    fn upload(depth: Option<Bytes>, params: ParamsDto) -> (Upload, Resolved) {
        let up = Upload {
            image: png_bytes(image::DynamicImage::ImageLuma8(image::GrayImage::new(
                64, 48,
            ))),
            depth,
            params,
            ..Default::default()
        };
        let r = resolve(up.params.clone()).unwrap();
        (up, r)
    }

    #[test]
    fn fy_defaults_to_the_given_fx_and_the_defaults_are_named() {
        let (up, r) = upload(
            None,
            ParamsDto {
                fx: Some(615.0),
                ..Default::default()
            },
        );
        let d = decode_frame(&up, &r, &Limits::default()).unwrap();
        assert_eq!((d.frame.camera.fx, d.frame.camera.fy), (615.0, 615.0));
        assert_eq!((d.frame.camera.cx, d.frame.camera.cy), (31.5, 23.5));
        assert_eq!(d.defaulted, ["fy", "cx", "cy"]);
        let (up, r) = upload(None, ParamsDto::default());
        let d = decode_frame(&up, &r, &Limits::default()).unwrap();
        assert_eq!(d.frame.camera, Camera::kinect_default(64, 48));
        assert_eq!(d.defaulted, ["fx", "fy", "cx", "cy"]);
    }

    fn disparity_png(d: u16) -> Bytes {
        let img =
            image::ImageBuffer::<image::Luma<u16>, Vec<u16>>::from_pixel(64, 48, image::Luma([d]));
        png_bytes(image::DynamicImage::ImageLuma16(img))
    }

    fn pfm_bytes(d: f32) -> Bytes {
        let mut b = b"Pf\n64 48\n-1.0\n".to_vec();
        for _ in 0..64 * 48 {
            b.extend_from_slice(&d.to_le_bytes());
        }
        Bytes::from(b)
    }

    #[test]
    fn disparity_needs_an_explicit_fx_and_baseline() {
        let cases = [
            (pfm_bytes(20.0), None, None),
            (pfm_bytes(20.0), Some(0.1), None),
            (pfm_bytes(20.0), None, Some(500.0)),
            (disparity_png(20), Some(0.1), None),
        ];
        for (depth, baseline_m, fx) in cases {
            let (up, r) = upload(
                Some(depth),
                ParamsDto {
                    baseline_m,
                    fx,
                    ..Default::default()
                },
            );
            let e = decode_frame(&up, &r, &Limits::default()).unwrap_err();
            assert_eq!(e.code, ErrorCode::InvalidParameter, "{e}");
            assert!(
                e.message.contains("fx (pixels)") && e.message.contains("baseline_m (metres)"),
                "{e}"
            );
        }
        // Both given: 16-bit disparity is pixels (no depth_scale): 500 · 0.1 / 20 = 2.5 m.
        for depth in [disparity_png(20), pfm_bytes(20.0)] {
            let (up, r) = upload(
                Some(depth),
                ParamsDto {
                    baseline_m: Some(0.1),
                    fx: Some(500.0),
                    ..Default::default()
                },
            );
            let d = decode_frame(&up, &r, &Limits::default()).unwrap();
            let z = d.frame.depth.unwrap();
            assert!(
                z.data.iter().all(|&v| (v - 2.5).abs() < 1e-6),
                "{}",
                z.data[0]
            );
        }
        // depth_scale with disparity is refused, naming it.
        let (up, r) = upload(
            Some(disparity_png(20)),
            ParamsDto {
                baseline_m: Some(0.1),
                fx: Some(500.0),
                depth_scale: Some(0.001),
                ..Default::default()
            },
        );
        let e = decode_frame(&up, &r, &Limits::default()).unwrap_err();
        assert_eq!(e.code, ErrorCode::InvalidParameter);
        assert!(e.message.contains("depth_scale"), "{e}");
    }

    fn two_classes() -> Registry {
        let base = crate::model::parse_model(
            "square.chamfer.json",
            include_bytes!("../../tests/data/models/square.chamfer.json"),
        )
        .unwrap();
        let named = |name: &str, class: &str| crate::model::LoadedModel {
            name: name.into(),
            class: class.into(),
            ..base.clone()
        };
        Registry::from_models(vec![
            named("box-a", "box"),
            named("box-b", "box"),
            named("cup", "mug"),
        ])
        .unwrap()
    }

    fn deepstack(up: &Upload, custom: Option<&str>) -> Result<Resolved, ApiError> {
        Resolved::deepstack(up, custom, &two_classes(), Duration::from_secs(60))
    }

    /// Issue 28 item 2: `unknown_objects` on for `/v1/detect`, off for DeepStack unless
    /// asked; `classes` names loaded classes or `object`, else a 400 naming the field.
    #[test]
    fn unknown_objects_and_classes_resolve_and_fail_with_the_field() {
        let reg = two_classes();
        let new = |p: ParamsDto| Resolved::new(&p, &reg, Duration::from_secs(60));
        let r = new(ParamsDto::default()).unwrap();
        assert!(r.detect.unknown_objects && r.detect.classes.is_none());
        let p = ParamsDto {
            unknown_objects: Some(false),
            classes: Some(vec!["mug".into(), "object".into()]),
            ..Default::default()
        };
        let r = new(p).unwrap();
        assert!(!r.detect.unknown_objects);
        assert_eq!(r.detect.classes, Some(vec!["mug".into(), "object".into()]));
        let empty = ParamsDto {
            classes: Some(Vec::new()),
            ..Default::default()
        };
        assert_eq!(new(empty).unwrap().detect.classes, None);
        let ghost = ParamsDto {
            classes: Some(vec!["mug".into(), "ghost".into()]),
            ..Default::default()
        };
        let e = new(ghost).unwrap_err();
        assert_eq!(e.code, ErrorCode::InvalidParameter);
        assert!(
            e.message.starts_with("classes:")
                && e.message.contains("\"ghost\"")
                && e.message.contains("box, mug, object"),
            "{e}"
        );
        assert_eq!(
            form_value("classes", "mug, object").unwrap(),
            Some(serde_json::json!(["mug", "object"]))
        );
        assert_eq!(
            form_value("unknown_objects", "off").unwrap(),
            Some(serde_json::json!(false))
        );
        let up = Upload::default();
        assert!(!deepstack(&up, None).unwrap().detect.unknown_objects);
        let asked = Upload {
            params: ParamsDto {
                unknown_objects: Some(true),
                ..Default::default()
            },
            ..Default::default()
        };
        assert!(deepstack(&asked, None).unwrap().detect.unknown_objects);
    }

    #[test]
    fn deepstack_min_confidence_or_min_score_never_both() {
        let with = |min_confidence: Option<f64>, min_score: Option<f64>| Upload {
            min_confidence,
            params: ParamsDto {
                min_score,
                ..Default::default()
            },
            ..Default::default()
        };
        let r = deepstack(&with(None, None), None).unwrap();
        assert_eq!(r.detect.min_score, DEEPSTACK_MIN_CONFIDENCE as f32);
        assert_eq!(
            deepstack(&with(Some(0.6), None), None)
                .unwrap()
                .detect
                .min_score,
            0.6
        );
        assert_eq!(
            deepstack(&with(None, Some(0.2)), None)
                .unwrap()
                .detect
                .min_score,
            0.2
        );
        let e = deepstack(&with(Some(0.6), Some(0.2)), None).unwrap_err();
        assert_eq!(e.code, ErrorCode::DuplicatePart);
        assert!(
            e.message.contains("min_confidence") && e.message.contains("min_score"),
            "{e}"
        );
    }

    #[test]
    fn custom_route_picks_a_model_or_a_class() {
        let up = Upload::default();
        assert_eq!(deepstack(&up, Some("box-b")).unwrap().models, [1]);
        assert_eq!(deepstack(&up, Some("box")).unwrap().models, [0, 1]);
        assert_eq!(deepstack(&up, Some("mug")).unwrap().models, [2]);
        let e = deepstack(&up, Some("ghost")).unwrap_err();
        assert_eq!(e.code, ErrorCode::ModelNotFound);
        assert!(
            e.message.contains("\"ghost\"") && e.message.contains("box-a, box-b, cup"),
            "{e}"
        );
        assert!(e.message.contains("classes: box, mug"), "{e}");
        let both = Upload {
            params: ParamsDto {
                models: Some(vec!["cup".into()]),
                ..Default::default()
            },
            ..Default::default()
        };
        assert_eq!(
            deepstack(&both, Some("box")).unwrap_err().code,
            ErrorCode::DuplicatePart
        );
        assert_eq!(deepstack(&both, None).unwrap().models, [2]);
    }

    fn any_f64() -> impl proptest::strategy::Strategy<Value = Option<f64>> {
        use proptest::prelude::*;
        prop_oneof![
            Just(None),
            any::<f64>().prop_map(Some),
            (-2.0f64..2.0).prop_map(Some),
            prop_oneof![
                Just(f64::NAN),
                Just(f64::INFINITY),
                Just(1e39),
                Just(-0.0),
                Just(0.0)
            ]
            .prop_map(Some),
        ]
    }

    proptest::proptest! {
        #![proptest_config(proptest::prelude::ProptestConfig::with_cases(256))]

        /// Any parameter values: never a panic, and whatever is accepted is in range.
        #[test]
        fn any_parameters_are_refused_or_in_range(
            fx in any_f64(), fy in any_f64(), cx in any_f64(), cy in any_f64(),
            depth_scale in any_f64(), baseline_m in any_f64(), min_score in any_f64(),
            nms_iou in any_f64(), height in any_f64(), pitch in any_f64(),
            plane in proptest::option::of(proptest::collection::vec(proptest::prelude::any::<f64>(), 0..6)),
            max_detections in proptest::option::of(proptest::prelude::any::<u64>()),
            timeout_ms in proptest::option::of(proptest::prelude::any::<u64>()),
        ) {
            let p = ParamsDto {
                fx, fy, cx, cy, depth_scale, baseline_m, min_score, nms_iou,
                camera_height_m: height, camera_pitch_deg: pitch, floor_plane: plane,
                max_detections, timeout_ms, ..Default::default()
            };
            match resolve(p) {
                Ok(r) => {
                    for v in [r.fx, r.fy, r.depth_scale, r.baseline_m].into_iter().flatten() {
                        proptest::prop_assert!(v.is_finite() && v > 0.0);
                    }
                    for v in [r.cx, r.cy].into_iter().flatten() {
                        proptest::prop_assert!(v.is_finite());
                    }
                    proptest::prop_assert!((0.0..=1.0).contains(&r.detect.min_score));
                    proptest::prop_assert!((0.0..=1.0).contains(&r.detect.nms_iou));
                    proptest::prop_assert!((1..=MAX_DETECTIONS_LIMIT as usize).contains(&r.detect.max_detections));
                    proptest::prop_assert!(r.timeout.is_none_or(|t| t >= Duration::from_millis(1) && t <= Duration::from_secs(60)));
                }
                Err(e) => {
                    proptest::prop_assert_eq!(e.code, ErrorCode::InvalidParameter);
                    proptest::prop_assert!(e.message.contains(':'), "{}", e.message);
                }
            }
        }

        /// Arbitrary bytes as the `params` JSON, and arbitrary form-field text: a typed error or
        /// a value, never a panic.
        #[test]
        fn arbitrary_params_text_never_panics(
            bytes in proptest::collection::vec(proptest::prelude::any::<u8>(), 0..200),
            text in ".{0,40}",
            key in proptest::sample::select(vec![
                "fx", "min_score", "max_detections", "timeout_ms", "use_prior", "models",
                "floor_plane", "camera_pitch_deg", "size_prior", "other",
            ]),
        ) {
            if let Ok(p) = serde_json::from_slice::<ParamsDto>(&bytes) {
                let _ = resolve(p);
            }
            match form_value(key, &text) {
                Ok(Some(serde_json::Value::Number(n))) => {
                    proptest::prop_assert!(n.as_f64().is_some_and(f64::is_finite));
                }
                Ok(_) => {}
                Err(e) => {
                    proptest::prop_assert_eq!(e.code, ErrorCode::InvalidParameter);
                    proptest::prop_assert!(e.message.starts_with(key), "{}", e.message);
                }
            }
        }
    }
}
