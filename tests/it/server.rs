//! The HTTP server: every endpoint and error code through `router().oneshot(..)`, plus real
//! sockets for overload, shutdown and a plain round trip.

use std::collections::HashSet;
use std::path::PathBuf;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use axum::body::Body;
use axum::http::{header, Request, StatusCode};
use depthprior::chamfer::{ChamferModel, ChamferParams, Edgel, Logistic, Template};
use depthprior::detect::{DetectError, DetectOutput, Detection, SearchMode};
use depthprior::geometry::BBox;
use depthprior::model::{LoadedModel, ModelBody, Registry};
use depthprior::prior::{SizeDimension, SizePrior};
use depthprior::server::state::{ApiKeys, DetectFn};
use depthprior::server::{self, AppState, ErrorCode, ServerConfig, StateBuilder};
use futures_util::StreamExt;
use http_body_util::BodyExt;
use serde_json::Value;
use tower::ServiceExt;

// ---------------------------------------------------------------- fixtures

pub(crate) fn square_model() -> ChamferModel {
    // The outline of a unit square, 8 edgels a side, with gradient orientations.
    let mut edgels = Vec::new();
    for i in 0..8 {
        let t = i as f32 / 8.0;
        edgels.push(Edgel {
            u: t,
            v: 0.0,
            theta: std::f32::consts::FRAC_PI_2,
        });
        edgels.push(Edgel {
            u: t,
            v: 1.0,
            theta: std::f32::consts::FRAC_PI_2,
        });
        edgels.push(Edgel {
            u: 0.0,
            v: t,
            theta: 0.0,
        });
        edgels.push(Edgel {
            u: 1.0,
            v: t,
            theta: 0.0,
        });
    }
    ChamferModel {
        class: "box".into(),
        templates: vec![Template {
            id: "view0".into(),
            aspect: 1.0,
            model_height_px: 24.0,
            edgels,
            mirrored: false,
        }],
        size_prior: SizePrior {
            dimension: SizeDimension::Height,
            mu_m: 0.2,
            sigma_m: 0.05,
        },
        logistic: Logistic::default(),
        params: ChamferParams::default(),
    }
}

pub(crate) fn loaded(name: &str, version: &str) -> LoadedModel {
    let m = square_model();
    LoadedModel {
        name: name.into(),
        class: m.class.clone(),
        version: version.into(),
        sha256: "0".repeat(64),
        source: format!("{name}.chamfer.json"),
        size_prior: Some(m.size_prior),
        score_calibration: None,
        score_calibration_no_depth: None,
        body: ModelBody::Chamfer(m),
    }
}

pub(crate) fn registry() -> Registry {
    Registry::from_models(vec![loaded("box", "1"), loaded("box2", "7")]).unwrap()
}

pub(crate) fn model_file_bytes(name: &str, version: &str) -> Vec<u8> {
    let f = depthprior::model::chamfer_file::to_file(name, version, &square_model(), Value::Null);
    serde_json::to_vec_pretty(&f).unwrap()
}

pub(crate) fn test_config() -> ServerConfig {
    ServerConfig {
        workers: 2,
        max_inflight: 4,
        max_uploads: 8,
        max_body_bytes: 1 << 20,
        max_pixels: 200_000,
        queue_wait: Duration::from_millis(50),
        body_timeout: Duration::from_millis(2_000),
        request_timeout: Duration::from_millis(5_000),
        max_request_timeout: Duration::from_millis(60_000),
        ..ServerConfig::default()
    }
}

pub(crate) fn empty_output() -> DetectOutput {
    DetectOutput {
        detections: Vec::new(),
        timing: Default::default(),
        stats: Default::default(),
        estimated_floor: None,
        warnings: Vec::new(),
        search: SearchMode::Windows,
        scene: None,
        evidence: None,
    }
}

/// A detection of the registry's first model at box `x .. x + 10` (clipped to the width
/// `w`), rows 2 .. 12, scoring `s`, without depth.
pub(crate) fn box_at(m: &LoadedModel, s: f32, x: f32, w: f32) -> Detection {
    Detection {
        class: m.class.clone(),
        model: m.name.clone(),
        template: "view0".into(),
        bbox: BBox::new(x, 2.0, (x + 10.0).min(w), 12.0),
        score: s,
        appearance: s,
        prior: 1.0,
        depth_m: None,
        size_m: None,
        depth_valid_fraction: 0.0,
        segment: None,
        position_m: None,
        height_above_support_m: None,
        extent_m: None,
        box3d: None,
        fusion: None,
    }
}

/// A detector returning fixed boxes in *ascending* score order (the server must sort them).
pub(crate) fn fixed_detector() -> DetectFn {
    Arc::new(|reg: &Registry, _: &[usize], frame, _| {
        let w = frame.gray.width as f32;
        let mk = |s: f32, x: f32| box_at(&reg.models[0], s, x, w);
        Ok(DetectOutput {
            detections: vec![mk(0.3, 1.0), mk(0.9, 5.0), mk(0.6, 9.0)],
            ..empty_output()
        })
    })
}

pub(crate) fn slow_detector(ms: u64, calls: Arc<AtomicUsize>) -> DetectFn {
    Arc::new(move |_: &Registry, _: &[usize], _, params| {
        calls.fetch_add(1, Ordering::SeqCst);
        let end = Instant::now() + Duration::from_millis(ms);
        while Instant::now() < end {
            if params.deadline.is_some_and(|d| Instant::now() >= d) {
                return Err(DetectError::DeadlineExceeded { elapsed_ms: 0 });
            }
            std::thread::sleep(Duration::from_millis(5));
        }
        Ok(empty_output())
    })
}

pub(crate) async fn state_with(cfg: ServerConfig, det: Option<DetectFn>) -> AppState {
    let mut b = StateBuilder::new(cfg).registry(registry());
    if let Some(d) = det {
        b = b.detector(d);
    }
    let s = b.build().unwrap();
    s.warm_up().await.unwrap();
    s
}

pub(crate) fn gray_png(w: u32, h: u32) -> Vec<u8> {
    let img = image::GrayImage::from_fn(w, h, |x, y| {
        image::Luma([if (8..24).contains(&x) && (8..24).contains(&y) {
            220
        } else {
            30
        }])
    });
    let mut out = Vec::new();
    image::DynamicImage::ImageLuma8(img)
        .write_to(&mut std::io::Cursor::new(&mut out), image::ImageFormat::Png)
        .unwrap();
    out
}

pub(crate) fn depth_png(w: u32, h: u32, mm: u16) -> Vec<u8> {
    let img = image::ImageBuffer::<image::Luma<u16>, Vec<u16>>::from_pixel(w, h, image::Luma([mm]));
    let mut out = Vec::new();
    image::DynamicImage::ImageLuma16(img)
        .write_to(&mut std::io::Cursor::new(&mut out), image::ImageFormat::Png)
        .unwrap();
    out
}

pub(crate) const BOUNDARY: &str = "XdepthpriorX";

/// (name, filename, bytes)
pub(crate) fn multipart(parts: &[(&str, Option<&str>, &[u8])]) -> Vec<u8> {
    let mut b = Vec::new();
    for (name, file, data) in parts {
        b.extend_from_slice(format!("--{BOUNDARY}\r\n").as_bytes());
        match file {
            Some(f) => b.extend_from_slice(
                format!("Content-Disposition: form-data; name=\"{name}\"; filename=\"{f}\"\r\nContent-Type: application/octet-stream\r\n\r\n").as_bytes(),
            ),
            None => b.extend_from_slice(
                format!("Content-Disposition: form-data; name=\"{name}\"\r\n\r\n").as_bytes(),
            ),
        }
        b.extend_from_slice(data);
        b.extend_from_slice(b"\r\n");
    }
    b.extend_from_slice(format!("--{BOUNDARY}--\r\n").as_bytes());
    b
}

pub(crate) fn mp_request(path: &str, body: Vec<u8>) -> Request<Body> {
    mp_request_body(path, Body::from(body))
}

/// A multipart request with any body (e.g. a stream).
pub(crate) fn mp_request_body(path: &str, body: Body) -> Request<Body> {
    Request::post(path)
        .header(
            header::CONTENT_TYPE,
            format!("multipart/form-data; boundary={BOUNDARY}"),
        )
        .body(body)
        .unwrap()
}

/// A multipart request to `path`: an `image` part (`a.png`), then `extra`.
pub(crate) fn image_request(
    path: &str,
    img: &[u8],
    extra: &[(&str, Option<&str>, &[u8])],
) -> Request<Body> {
    let mut p: Vec<(&str, Option<&str>, &[u8])> = vec![("image", Some("a.png"), img)];
    p.extend_from_slice(extra);
    mp_request(path, multipart(&p))
}

/// Check that an answer is 200 (showing the body if not) and return its JSON.
pub(crate) fn ok_json(r: &Resp, what: &str) -> Value {
    assert_eq!(
        r.status,
        StatusCode::OK,
        "{what}: {}",
        String::from_utf8_lossy(&r.body)
    );
    r.json()
}

/// Check the DeepStack answer's top-level keys.
pub(crate) fn assert_deepstack_keys(v: &Value) {
    let keys: HashSet<&str> = v.as_object().unwrap().keys().map(|k| k.as_str()).collect();
    let want: HashSet<&str> = [
        "success",
        "predictions",
        "count",
        "inference_ms",
        "request_id",
    ]
    .into_iter()
    .collect();
    assert_eq!(keys, want);
}

pub(crate) struct Resp {
    pub(crate) status: StatusCode,
    pub(crate) headers: axum::http::HeaderMap,
    pub(crate) body: Vec<u8>,
}

impl Resp {
    pub(crate) fn json(&self) -> Value {
        serde_json::from_slice(&self.body)
            .unwrap_or_else(|e| panic!("not JSON ({e}): {}", String::from_utf8_lossy(&self.body)))
    }
}

pub(crate) async fn call(state: &AppState, req: Request<Body>) -> Resp {
    let resp = server::router(state.clone()).oneshot(req).await.unwrap();
    let status = resp.status();
    let headers = resp.headers().clone();
    let body = resp
        .into_body()
        .collect()
        .await
        .unwrap()
        .to_bytes()
        .to_vec();
    Resp {
        status,
        headers,
        body,
    }
}

pub(crate) fn get(path: &str) -> Request<Body> {
    Request::get(path).body(Body::empty()).unwrap()
}

/// A `POST` with an empty body.
pub(crate) fn post_empty(path: &str) -> Request<Body> {
    Request::post(path).body(Body::empty()).unwrap()
}

/// Check an error answer's shape and return its code.
pub(crate) fn error_code(r: &Resp, status: StatusCode) -> String {
    assert_eq!(
        r.status,
        status,
        "body: {}",
        String::from_utf8_lossy(&r.body)
    );
    assert_eq!(r.headers[header::CONTENT_TYPE], "application/json");
    let v = r.json();
    assert_eq!(v["success"], false);
    assert!(v["error"].as_str().is_some_and(|s| !s.is_empty()));
    let id = v["request_id"].as_str().unwrap();
    assert!(!id.is_empty());
    assert_eq!(r.headers["x-request-id"], id);
    v["code"].as_str().unwrap().to_string()
}

/// Wait (at most 5 s) until a job holds a compute slot.
pub(crate) async fn wait_busy(s: &AppState) {
    let t = Instant::now();
    while s.metrics().compute.get() == 0 {
        assert!(t.elapsed() < Duration::from_secs(5), "no job became busy");
        tokio::time::sleep(Duration::from_millis(2)).await;
    }
}

// ---------------------------------------------------------------- endpoints

#[tokio::test]
async fn health_probes_and_aliases() {
    let s = StateBuilder::new(test_config())
        .registry(registry())
        .build()
        .unwrap();
    for p in ["/health/ready", "/v2/health/ready"] {
        let r = call(&s, get(p)).await;
        assert_eq!(
            r.status,
            StatusCode::SERVICE_UNAVAILABLE,
            "{p} before warm-up"
        );
        assert_eq!(r.json()["ready"], false);
    }
    s.warm_up().await.unwrap();
    for p in [
        "/health/live",
        "/v2/health/live",
        "/health/ready",
        "/v2/health/ready",
    ] {
        let r = call(&s, get(p)).await;
        assert_eq!(r.status, StatusCode::OK, "{p}");
        assert_eq!(r.json()["ready"], true);
        assert_eq!(r.json()["models"], 2);
        assert_eq!(r.headers["x-content-type-options"], "nosniff");
    }
    s.begin_shutdown();
    assert_eq!(
        call(&s, get("/health/ready")).await.status,
        StatusCode::SERVICE_UNAVAILABLE
    );
    assert_eq!(call(&s, get("/health/live")).await.status, StatusCode::OK);
}

#[tokio::test]
async fn detect_multipart_json_and_png() {
    let s = state_with(test_config(), Some(fixed_detector())).await;
    let img = gray_png(40, 30);
    let body = multipart(&[
        ("image", Some("a.png"), &img),
        ("depth", Some("d.png"), &depth_png(40, 30, 1500)),
        ("params", None, br#"{"min_score": 0.1, "models": ["box"]}"#),
        ("fx", None, b"500"),
    ]);
    let r = call(&s, mp_request("/v1/detect", body)).await;
    assert_eq!(
        r.status,
        StatusCode::OK,
        "{}",
        String::from_utf8_lossy(&r.body)
    );
    let v = r.json();
    assert_eq!(v["success"], true);
    assert_eq!(v["request_id"], r.headers["x-request-id"].to_str().unwrap());
    assert_eq!(v["image"], serde_json::json!({"width": 40, "height": 30}));
    assert_eq!(
        v["models"],
        serde_json::json!([{"name": "box", "version": "1"}])
    );
    for k in ["queue", "decode", "features", "search", "nms", "total"] {
        assert!(
            v["timing_ms"][k].as_f64().is_some_and(|t| t >= 0.0),
            "timing_ms.{k}"
        );
    }
    let scores: Vec<f64> = v["detections"]
        .as_array()
        .unwrap()
        .iter()
        .map(|d| d["score"].as_f64().unwrap())
        .collect();
    assert_eq!(scores.len(), 3);
    assert!(scores.windows(2).all(|w| w[0] >= w[1]), "{scores:?}");
    let d0 = &v["detections"][0];
    for k in [
        "class",
        "model",
        "template",
        "bbox",
        "appearance",
        "prior",
        "depth_valid_fraction",
    ] {
        assert!(!d0[k].is_null(), "detection.{k}");
    }

    // JSON body with base64.
    use base64::Engine;
    let b64 = base64::engine::general_purpose::STANDARD.encode(&img);
    let req = Request::post("/v1/detect")
        .header(header::CONTENT_TYPE, "application/json")
        .body(Body::from(
            serde_json::json!({"image": b64, "params": {"max_detections": 2}}).to_string(),
        ))
        .unwrap();
    let r = call(&s, req).await;
    assert_eq!(
        r.status,
        StatusCode::OK,
        "{}",
        String::from_utf8_lossy(&r.body)
    );
    assert_eq!(r.json()["models"].as_array().unwrap().len(), 2);

    // Overlay PNG, by query and by Accept.
    for (path, accept) in [
        ("/v1/detect?annotate=true", "*/*"),
        ("/v1/detect", "image/png"),
    ] {
        let mut req = mp_request(path, multipart(&[("image", Some("a.png"), &img)]));
        req.headers_mut()
            .insert(header::ACCEPT, accept.parse().unwrap());
        let r = call(&s, req).await;
        assert_eq!(r.status, StatusCode::OK);
        assert_eq!(r.headers[header::CONTENT_TYPE], "image/png");
        let png = image::load_from_memory(&r.body).unwrap();
        assert_eq!((png.width(), png.height()), (40, 30));
    }
}

#[tokio::test]
async fn deepstack_shape_sorted_with_content_length() {
    let s = state_with(test_config(), Some(fixed_detector())).await;
    let body = multipart(&[
        ("image", Some("a.png"), &gray_png(40, 30)),
        ("min_confidence", None, b"0.2"),
        ("some_client_field", None, b"ignored"),
    ]);
    let r = call(&s, mp_request("/v1/vision/detection", body)).await;
    assert_eq!(
        r.status,
        StatusCode::OK,
        "{}",
        String::from_utf8_lossy(&r.body)
    );
    assert!(r.headers.get(header::TRANSFER_ENCODING).is_none());
    let len: usize = r.headers[header::CONTENT_LENGTH]
        .to_str()
        .unwrap()
        .parse()
        .unwrap();
    assert_eq!(len, r.body.len());
    let v = r.json();
    assert_deepstack_keys(&v);
    let preds = v["predictions"].as_array().unwrap();
    assert_eq!(v["count"], preds.len());
    assert!(!preds.is_empty());
    let conf: Vec<f64> = preds
        .iter()
        .map(|p| p["confidence"].as_f64().unwrap())
        .collect();
    assert!(conf.windows(2).all(|w| w[0] >= w[1]), "{conf:?}");
    for p in preds {
        let keys: HashSet<&str> = p.as_object().unwrap().keys().map(|k| k.as_str()).collect();
        assert_eq!(
            keys,
            ["label", "confidence", "x_min", "y_min", "x_max", "y_max"]
                .into_iter()
                .collect()
        );
        assert!(p["x_min"].is_i64() && p["y_max"].is_i64());
    }
}

// ---------------------------------------------------------------- camera, warnings, DeepStack

/// What one detection call was asked for.
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct Call {
    models: Vec<usize>,
    min_score: f32,
    fy: f32,
    depth0: Option<f32>,
    region_models: depthprior::detect::RegionModels,
}

/// A detector that records each call and returns one box per model it ran.
pub(crate) fn recording_detector(calls: Arc<std::sync::Mutex<Vec<Call>>>) -> DetectFn {
    Arc::new(move |reg: &Registry, models: &[usize], frame, params| {
        calls.lock().unwrap().push(Call {
            models: models.to_vec(),
            min_score: params.min_score,
            fy: frame.camera.fy,
            depth0: frame.depth.as_ref().map(|d| d.at(0, 0)),
            region_models: params.region_models,
        });
        let ran: Vec<usize> = if models.is_empty() {
            (0..reg.models.len()).collect()
        } else {
            models.to_vec()
        };
        let detections = ran
            .iter()
            .map(|&i| box_at(&reg.models[i], 0.9, 1.0, f32::INFINITY))
            .collect();
        Ok(DetectOutput {
            detections,
            ..empty_output()
        })
    })
}

type Calls = Arc<std::sync::Mutex<Vec<Call>>>;

async fn recording_state(reg: Registry, keys: Option<&str>) -> (AppState, Calls) {
    let calls: Calls = Default::default();
    let mut b = StateBuilder::new(test_config())
        .registry(reg)
        .detector(recording_detector(calls.clone()));
    if let Some(k) = keys {
        b = b.api_keys(ApiKeys::new([k]));
    }
    let s = b.build().unwrap();
    s.warm_up().await.unwrap();
    calls.lock().unwrap().clear();
    (s, calls)
}

fn last_call(calls: &Calls) -> Call {
    calls
        .lock()
        .unwrap()
        .last()
        .cloned()
        .expect("the detector ran")
}

#[tokio::test]
async fn detect_answer_echoes_the_camera_and_the_warnings() {
    // The real detector: its warnings reach the answer.
    let s = state_with(test_config(), None).await;
    let img = gray_png(40, 30);
    let r = call(
        &s,
        mp_request(
            "/v1/detect",
            multipart(&[("image", Some("a.png"), &img), ("fx", None, b"615")]),
        ),
    )
    .await;
    let v = ok_json(&r, "fx only");
    assert_eq!(
        v["camera"],
        serde_json::json!({"fx": 615.0, "fy": 615.0, "cx": 19.5, "cy": 14.5,
                           "defaulted": ["fy", "cx", "cy"]})
    );
    let missing = depthprior::detect::DetectWarning::DepthMissing;
    assert_eq!(
        v["warnings"],
        serde_json::json!([{"code": missing.code(), "message": missing.message()}])
    );
    let wall = depth_png(40, 30, 1500);
    let on_wall = |extra: (&'static str, &'static [u8])| {
        mp_request(
            "/v1/detect",
            multipart(&[
                ("image", Some("a.png"), &img),
                ("depth", Some("d.png"), &wall),
                (extra.0, None, extra.1),
            ]),
        )
    };
    let r = call(
        &s,
        on_wall(("params", br#"{"fx": 500, "fy": 510, "cx": 20, "cy": 15}"#)),
    )
    .await;
    let v = r.json();
    assert_eq!(
        v["camera"],
        serde_json::json!({"fx": 500.0, "fy": 510.0, "cx": 20.0, "cy": 15.0, "defaulted": []})
    );
    // A flat wall has no support surface: `auto` says so, and ran the window search.
    let none = depthprior::detect::DetectWarning::NoSupportSurface;
    assert_eq!(
        v["warnings"],
        serde_json::json!([{"code": none.code(), "message": none.message()}])
    );
    assert_eq!(v["search"], "windows");
    let r = call(&s, on_wall(("search", b"windows"))).await;
    let v = ok_json(&r, "search=windows");
    assert_eq!(v["warnings"], serde_json::json!([]), "present and empty");
}

/// `region_models` reaches the detector as given, as a form field or in `params`, and its
/// default is the detector's.
#[tokio::test]
async fn region_models_reaches_the_detector() {
    use depthprior::detect::RegionModels;
    let (s, calls) = recording_state(registry(), None).await;
    let img = gray_png(40, 30);
    for (parts, want) in [
        (vec![], RegionModels::default()),
        (
            vec![("region_models", None, &b"all"[..])],
            RegionModels::All,
        ),
        (
            vec![(
                "params",
                None,
                &br#"{"region_models": "segment-first"}"#[..],
            )],
            RegionModels::SegmentFirst,
        ),
    ] {
        let r = call(&s, image_request("/v1/detect", &img, &parts)).await;
        assert_eq!(r.status, StatusCode::OK, "{parts:?}");
        assert_eq!(last_call(&calls).region_models, want);
    }
    assert_eq!(RegionModels::default(), RegionModels::SegmentFirst);
}

#[tokio::test]
async fn fy_follows_fx_and_disparity_needs_fx_and_baseline() {
    let (s, calls) = recording_state(registry(), None).await;
    let img = gray_png(40, 30);
    let detect = |parts: &[(&str, Option<&str>, &[u8])]| image_request("/v1/detect", &img, parts);
    let r = call(&s, detect(&[("fx", None, b"615")])).await;
    assert_eq!(r.status, StatusCode::OK);
    assert_eq!(last_call(&calls).fy, 615.0, "the size prior sees fy = fx");

    let mut pfm = b"Pf\n40 30\n-1.0\n".to_vec();
    for _ in 0..40 * 30 {
        pfm.extend_from_slice(&20f32.to_le_bytes());
    }
    let disparity16 = depth_png(40, 30, 20);
    for (depth, params) in [
        (&pfm, &br#"{"baseline_m": 0.1}"#[..]),
        (&pfm, br#"{"fx": 500}"#),
        (&pfm, br#"{}"#),
        (&disparity16, br#"{"baseline_m": 0.1}"#),
    ] {
        let r = call(
            &s,
            detect(&[("depth", Some("d"), depth), ("params", None, params)]),
        )
        .await;
        assert_eq!(error_code(&r, StatusCode::BAD_REQUEST), "invalid_parameter");
        let msg = r.json()["error"].as_str().unwrap().to_string();
        assert!(
            msg.contains("fx (pixels)") && msg.contains("baseline_m (metres)"),
            "{msg}"
        );
    }
    // Both given: 16-bit disparity in pixels, no depth_scale: 500 · 0.1 / 20 = 2.5 m.
    for depth in [&pfm, &disparity16] {
        let r = call(
            &s,
            detect(&[
                ("depth", Some("d"), depth),
                ("params", None, br#"{"baseline_m": 0.1, "fx": 500}"#),
            ]),
        )
        .await;
        ok_json(&r, "disparity with fx and baseline_m");
        assert_eq!(last_call(&calls).depth0, Some(2.5));
    }
    let r = call(
        &s,
        detect(&[
            ("depth", Some("d"), &disparity16),
            (
                "params",
                None,
                br#"{"baseline_m": 0.1, "fx": 500, "depth_scale": 0.001}"#,
            ),
        ]),
    )
    .await;
    assert_eq!(error_code(&r, StatusCode::BAD_REQUEST), "invalid_parameter");
    assert!(r.json()["error"].as_str().unwrap().contains("depth_scale"));
}

#[tokio::test]
async fn deepstack_takes_min_confidence_or_min_score_not_both() {
    let (s, calls) = recording_state(registry(), None).await;
    let img = gray_png(40, 30);
    let ds =
        |parts: &[(&str, Option<&str>, &[u8])]| image_request("/v1/vision/detection", &img, parts);
    for (parts, want) in [
        (&[][..], 0.45f32),
        (&[("min_confidence", None, &b"0.6"[..])][..], 0.6),
        (&[("min_score", None, &b"0.2"[..])][..], 0.2),
        (
            &[("params", None, &br#"{"min_score": 0.25}"#[..])][..],
            0.25,
        ),
    ] {
        let r = call(&s, ds(parts)).await;
        ok_json(&r, "DeepStack threshold");
        assert_eq!(last_call(&calls).min_score, want, "{parts:?}");
    }
    let n = calls.lock().unwrap().len();
    for both in [
        &[
            ("min_confidence", None, &b"0.6"[..]),
            ("min_score", None, b"0.2"),
        ][..],
        &[
            ("min_confidence", None, &b"0.6"[..]),
            ("params", None, br#"{"min_score": 0.2}"#),
        ][..],
    ] {
        let r = call(&s, ds(both)).await;
        assert_eq!(error_code(&r, StatusCode::BAD_REQUEST), "duplicate_part");
        let msg = r.json()["error"].as_str().unwrap().to_string();
        assert!(
            msg.contains("min_confidence") && msg.contains("min_score"),
            "{msg}"
        );
    }
    assert_eq!(calls.lock().unwrap().len(), n, "refused before detection");
}

/// `box` and `box2` of class `box`, and `cup` of class `mug`.
fn two_class_registry() -> Registry {
    let mut cup = loaded("cup", "3");
    cup.class = "mug".into();
    Registry::from_models(vec![loaded("box", "1"), loaded("box2", "7"), cup]).unwrap()
}

#[tokio::test]
async fn deepstack_custom_runs_the_named_model_or_its_class() {
    let (s, calls) = recording_state(two_class_registry(), None).await;
    let img = gray_png(40, 30);
    let custom = |name: &str, extra: &[(&str, Option<&str>, &[u8])]| {
        image_request(&format!("/v1/vision/custom/{name}"), &img, extra)
    };
    for (name, want, labels) in [
        ("box2", vec![1], vec!["box"]),
        ("box", vec![0], vec!["box"]),
        ("mug", vec![2], vec!["mug"]),
        ("cup", vec![2], vec!["mug"]),
    ] {
        let r = call(&s, custom(name, &[("min_confidence", None, b"0.5")])).await;
        let v = ok_json(&r, name);
        let c = last_call(&calls);
        assert_eq!((c.models, c.min_score), (want, 0.5), "{name}");
        assert_deepstack_keys(&v);
        let got: Vec<&str> = v["predictions"]
            .as_array()
            .unwrap()
            .iter()
            .map(|p| p["label"].as_str().unwrap())
            .collect();
        assert_eq!(got, labels, "{name}");
    }
    let r = call(&s, custom("ghost", &[])).await;
    assert_eq!(error_code(&r, StatusCode::NOT_FOUND), "model_not_found");
    let msg = r.json()["error"].as_str().unwrap().to_string();
    assert!(
        msg.contains("\"ghost\"") && msg.contains("box, box2, cup"),
        "{msg}"
    );
    let r = call(&s, custom("box", &[("models", None, b"cup")])).await;
    assert_eq!(error_code(&r, StatusCode::BAD_REQUEST), "duplicate_part");
    // Same part policy as /v1/vision/detection: unknown client fields are ignored.
    let r = call(&s, custom("box", &[("some_client_field", None, b"x")])).await;
    assert_eq!(r.status, StatusCode::OK);
}

/// A request the real client sent, recorded by `docker/deepstack-clients.sh --capture`:
/// (path, content type, body).
fn captured(name: &str) -> (String, String, Vec<u8>) {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("tests/data/deepstack")
        .join(name);
    let raw = std::fs::read(&path).unwrap();
    let split = raw.windows(4).position(|w| w == b"\r\n\r\n").unwrap();
    let head = String::from_utf8(raw[..split].to_vec()).unwrap();
    let mut lines = head.split("\r\n");
    let target = lines.next().unwrap().split(' ').nth(1).unwrap().to_string();
    let ct = lines
        .find_map(|l| l.strip_prefix("Content-Type: "))
        .unwrap()
        .to_string();
    (target, ct, raw[split + 4..].to_vec())
}

fn replay(name: &str, bearer: Option<&str>) -> Request<Body> {
    let (target, ct, body) = captured(name);
    let mut b = Request::post(target).header(header::CONTENT_TYPE, ct);
    if let Some(k) = bearer {
        b = b.header(header::AUTHORIZATION, format!("Bearer {k}"));
    }
    b.body(Body::from(body)).unwrap()
}

/// The recordings of deepstack-python 0.9 and codeproject-ai-api 0.1: `image` as a file part,
/// `min_confidence` 0.55 as a form field, deepstack-python's `api_key` s3cret; to
/// `/v1/vision/detection` and `/v1/vision/custom/box`.
const CLIENTS: [(&str, bool); 2] = [
    ("deepstack-python-0.9", true),
    ("codeproject-ai-api-0.1", false),
];

#[tokio::test]
async fn deepstack_clients_requests_replay_on_both_routes() {
    let (open, calls) = recording_state(registry(), None).await;
    let (keyed, keyed_calls) = recording_state(registry(), Some("s3cret")).await;
    for (client, sends_key) in CLIENTS {
        for (route, models) in [("detection", vec![]), ("custom", vec![0])] {
            let name = format!("{client}-{route}.http");
            let r = call(&open, replay(&name, None)).await;
            let v = ok_json(&r, &name);
            assert_eq!(v["success"], true);
            assert_eq!(v["count"], v["predictions"].as_array().unwrap().len());
            let c = last_call(&calls);
            assert_eq!((c.models, c.min_score), (models.clone(), 0.55), "{name}");

            // With keys configured: deepstack-python's api_key field passes; codeproject-ai-api
            // sends none (401) unless a header carries it.
            let r = call(&keyed, replay(&name, None)).await;
            if sends_key {
                assert_eq!(r.status, StatusCode::OK, "{name}");
                assert_eq!(last_call(&keyed_calls).models, models, "{name}");
            } else {
                assert_eq!(error_code(&r, StatusCode::UNAUTHORIZED), "unauthorized");
                let r = call(&keyed, replay(&name, Some("s3cret"))).await;
                assert_eq!(r.status, StatusCode::OK, "{name}");
            }
        }
    }
}

#[tokio::test]
async fn models_list_and_get() {
    let s = state_with(test_config(), None).await;
    let r = call(&s, get("/v1/models")).await;
    assert_eq!(r.status, StatusCode::OK);
    let v = r.json();
    let ms = v["models"].as_array().unwrap();
    assert_eq!(ms.len(), 2);
    for k in [
        "name",
        "class",
        "kind",
        "version",
        "sha256",
        "loaded_at",
        "size_prior",
    ] {
        assert!(!ms[0][k].is_null(), "models[0].{k}");
    }
    assert_eq!(ms[0]["kind"], "chamfer");
    assert_eq!(ms[0]["size_prior"]["dimension"], "height");
    let r = call(&s, get("/v1/models/box2")).await;
    assert_eq!(r.status, StatusCode::OK);
    assert_eq!(r.json()["version"], "7");
    assert!(r.json()["loaded_at"].as_str().unwrap().ends_with('Z'));
}

#[tokio::test]
async fn metrics_have_histograms_counters_and_model_info() {
    let s = state_with(test_config(), Some(fixed_detector())).await;
    let body = multipart(&[("image", Some("a.png"), &gray_png(40, 30))]);
    assert_eq!(
        call(&s, mp_request("/v1/detect", body)).await.status,
        StatusCode::OK
    );
    assert_eq!(call(&s, get("/nope")).await.status, StatusCode::NOT_FOUND);
    let r = call(&s, get("/metrics")).await;
    assert_eq!(r.status, StatusCode::OK);
    assert!(r.headers[header::CONTENT_TYPE]
        .to_str()
        .unwrap()
        .starts_with("text/plain"));
    let t = String::from_utf8(r.body).unwrap();
    for needle in [
        "# TYPE depthprior_queue_wait_seconds histogram",
        "depthprior_decode_seconds_bucket{le=\"0.01\"}",
        "depthprior_detect_seconds_count 1",
        "depthprior_request_duration_seconds_bucket{le=\"+Inf\"} 1",
        "depthprior_requests_total{route=\"/v1/detect\",method=\"POST\",status=\"200\"} 1",
        "depthprior_rejections_total{reason=\"not_found\"} 1",
        "depthprior_in_flight_requests 1",
        "depthprior_model_info{name=\"box\",class=\"box\",kind=\"chamfer\",version=\"1\"",
        "depthprior_ready 1",
    ] {
        assert!(t.contains(needle), "missing {needle:?} in\n{t}");
    }
}

#[tokio::test]
async fn openapi_matches_the_checked_in_file_and_docs_serve() {
    let doc = server::openapi_string();
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("openapi/openapi.json");
    if std::env::var_os("UPDATE_OPENAPI").is_some() {
        std::fs::create_dir_all(path.parent().unwrap()).unwrap();
        std::fs::write(&path, &doc).unwrap();
    }
    let on_disk = std::fs::read_to_string(&path).unwrap_or_default();
    assert!(
        on_disk == doc,
        "openapi/openapi.json is stale: regenerate with `UPDATE_OPENAPI=1 cargo test --test it openapi` \
         or `cargo run -- serve --print-openapi > openapi/openapi.json`"
    );
    let v: Value = serde_json::from_str(&doc).unwrap();
    assert!(v["openapi"].as_str().unwrap().starts_with("3.1"));
    for p in [
        "/v1/detect",
        "/v1/vision/detection",
        "/v1/vision/custom/{name}",
        "/v1/models",
        "/v1/models/{name}",
        "/v1/models/reload",
        "/health/live",
        "/health/ready",
        "/v2/health/live",
        "/v2/health/ready",
        "/metrics",
        "/openapi.json",
    ] {
        assert!(v["paths"][p].is_object(), "{p} missing from the document");
    }
    assert!(doc.contains("\"format\": \"binary\""));
    assert!(
        v["paths"]["/v1/detect"]["post"]["requestBody"]["content"]["multipart/form-data"]
            .is_object()
    );

    let s = state_with(test_config(), None).await;
    let r = call(&s, get("/openapi.json")).await;
    assert_eq!(r.status, StatusCode::OK);
    assert_eq!(String::from_utf8(r.body).unwrap(), doc);
    let r = call(&s, get("/docs/")).await;
    assert_eq!(r.status, StatusCode::OK);
    assert!(String::from_utf8_lossy(&r.body).contains("swagger"));
}

fn api_doc() -> String {
    std::fs::read_to_string(PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("docs/api.md")).unwrap()
}

#[test]
fn api_doc_error_table_is_current() {
    assert!(
        api_doc().contains(&depthprior::server::error::markdown_table()),
        "docs/api.md error table differs from server::error::markdown_table()"
    );
}

#[test]
fn documented_defaults_are_the_detector_defaults() {
    let d = depthprior::detect::DetectParams::default();
    let doc: Value = serde_json::from_str(&server::openapi_string()).unwrap();
    let p = &doc["components"]["schemas"]["ParamsDto"]["properties"];
    let num = |k: &str| {
        p[k]["default"]
            .as_f64()
            .unwrap_or_else(|| panic!("{k}: no default"))
    };
    assert_eq!(num("min_score") as f32, d.min_score);
    assert_eq!(num("max_detections") as usize, d.max_detections);
    assert_eq!(num("nms_iou") as f32, d.nms_iou);
    assert_eq!(p["use_prior"]["default"], d.use_prior);
    let md = api_doc();
    for needle in [
        format!("| `min_score` | [0,1] | {} |", d.min_score),
        format!("| `max_detections` | 1..=1000 | {} |", d.max_detections),
        format!("| `nms_iou` | [0,1] | {} |", d.nms_iou),
        format!("| `use_prior` | bool | {} |", d.use_prior),
    ] {
        assert!(
            md.contains(&needle),
            "docs/api.md parameters: {needle:?} missing"
        );
    }
    let readme =
        std::fs::read_to_string(PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("README.md"))
            .unwrap()
            .split_whitespace()
            .collect::<Vec<_>>()
            .join(" ");
    for needle in [
        format!(
            "`min_score`: the lowest score to keep (default {})",
            d.min_score
        ),
        format!(
            "caps the number of detections (default {})",
            d.max_detections
        ),
    ] {
        assert!(
            readme.contains(&needle),
            "README.md parameters: {needle:?} missing"
        );
    }
}

// ---------------------------------------------------------------- every error code

#[tokio::test]
async fn every_error_code_is_answered() {
    let mut seen: HashSet<String> = HashSet::new();
    let img = gray_png(40, 30);
    let s = state_with(test_config(), Some(fixed_detector())).await;
    let mut expect = |r: Resp, status: StatusCode, code: &str| {
        let got = error_code(&r, status);
        assert_eq!(got, code, "{}", String::from_utf8_lossy(&r.body));
        seen.insert(got);
    };
    let mp = |parts: &[(&str, Option<&str>, &[u8])]| mp_request("/v1/detect", multipart(parts));
    let with_img = |extra: &[(&str, Option<&str>, &[u8])]| image_request("/v1/detect", &img, extra);

    expect(
        call(&s, mp_request("/v1/detect?annotate=maybe", vec![])).await,
        StatusCode::BAD_REQUEST,
        "bad_request",
    );
    // Multipart without a boundary; and a truncated multipart body.
    let req = Request::post("/v1/detect")
        .header(header::CONTENT_TYPE, "multipart/form-data")
        .body(Body::from("x"))
        .unwrap();
    expect(
        call(&s, req).await,
        StatusCode::BAD_REQUEST,
        "invalid_multipart",
    );
    let mut trunc = multipart(&[("image", Some("a.png"), &img)]);
    trunc.truncate(trunc.len() / 2);
    expect(
        call(&s, mp_request("/v1/detect", trunc)).await,
        StatusCode::BAD_REQUEST,
        "invalid_multipart",
    );
    expect(
        call(&s, with_img(&[("params", None, b"\xff\xfe")])).await,
        StatusCode::BAD_REQUEST,
        "invalid_multipart",
    );
    // JSON problems: not JSON, enormous number, deep nesting, NaN, wrong shape.
    expect(
        call(&s, with_img(&[("params", None, b"{nope")])).await,
        StatusCode::BAD_REQUEST,
        "invalid_json",
    );
    expect(
        call(&s, with_img(&[("params", None, br#"{"fx": 1e400}"#)])).await,
        StatusCode::BAD_REQUEST,
        "invalid_json",
    );
    expect(
        call(&s, with_img(&[("params", None, br#"{"fx": NaN}"#)])).await,
        StatusCode::BAD_REQUEST,
        "invalid_json",
    );
    let deep = format!("{}{}", "[".repeat(10_000), "]".repeat(10_000));
    expect(
        call(&s, with_img(&[("params", None, deep.as_bytes())])).await,
        StatusCode::BAD_REQUEST,
        "invalid_json",
    );
    expect(
        call(&s, with_img(&[("params", None, br#"{"typo": 1}"#)])).await,
        StatusCode::BAD_REQUEST,
        "invalid_json",
    );
    let req = Request::post("/v1/detect")
        .header(header::CONTENT_TYPE, "application/json")
        .body(Body::from(r#"{"image": "@@@not base64"}"#))
        .unwrap();
    expect(call(&s, req).await, StatusCode::BAD_REQUEST, "invalid_json");
    expect(
        call(&s, mp(&[("fx", None, b"500")])).await,
        StatusCode::BAD_REQUEST,
        "missing_image",
    );
    expect(
        call(&s, with_img(&[("image", Some("b.png"), &img)])).await,
        StatusCode::BAD_REQUEST,
        "duplicate_part",
    );
    expect(
        call(
            &s,
            with_img(&[("params", None, br#"{"fx": 500}"#), ("fx", None, b"500")]),
        )
        .await,
        StatusCode::BAD_REQUEST,
        "duplicate_part",
    );
    expect(
        call(&s, with_img(&[("colour", None, b"red")])).await,
        StatusCode::BAD_REQUEST,
        "unknown_part",
    );
    for (k, v) in [
        ("fx", &b"0"[..]),
        ("fy", b"-3"),
        ("cx", b"inf"),
        ("min_score", b"1.5"),
        ("max_detections", b"0"),
        ("max_detections", b"1000000000"),
        ("nms_iou", b"-1"),
        ("baseline_m", b"0"),
        ("timeout_ms", b"0"),
        ("use_prior", b"perhaps"),
        ("floor_plane", b"0,0,0,1"),
        ("camera_pitch_deg", b"10"),
    ] {
        expect(
            call(&s, with_img(&[(k, None, v)])).await,
            StatusCode::BAD_REQUEST,
            "invalid_parameter",
        );
    }
    expect(
        call(&s, with_img(&[("models", None, b"box,ghost")])).await,
        StatusCode::BAD_REQUEST,
        "unknown_model",
    );
    expect(
        call(&s, mp(&[("image", Some("a.png"), b"")])).await,
        StatusCode::BAD_REQUEST,
        "invalid_image",
    );
    expect(
        call(&s, mp(&[("image", Some("a.png"), &img[..img.len() / 2])])).await,
        StatusCode::BAD_REQUEST,
        "invalid_image",
    );
    expect(
        call(&s, mp(&[("image", Some("a.txt"), b"hello, not an image")])).await,
        StatusCode::BAD_REQUEST,
        "invalid_image",
    );
    expect(
        call(&s, get("/no/such/route")).await,
        StatusCode::NOT_FOUND,
        "not_found",
    );
    expect(
        call(&s, get("/v1/models/ghost")).await,
        StatusCode::NOT_FOUND,
        "model_not_found",
    );
    expect(
        call(&s, get("/v1/detect")).await,
        StatusCode::METHOD_NOT_ALLOWED,
        "method_not_allowed",
    );
    // Body limit: Content-Length over the limit, and a streamed body over it.
    let big = vec![0u8; (1 << 20) + 1];
    expect(
        call(&s, mp_request("/v1/detect", big.clone())).await,
        StatusCode::PAYLOAD_TOO_LARGE,
        "body_too_large",
    );
    let stream = futures_util::stream::iter(
        big.chunks(4096)
            .map(|c| Ok::<_, std::io::Error>(bytes::Bytes::copy_from_slice(c)))
            .collect::<Vec<_>>(),
    );
    let req = mp_request_body("/v1/detect", Body::from_stream(stream));
    expect(
        call(&s, req).await,
        StatusCode::PAYLOAD_TOO_LARGE,
        "body_too_large",
    );
    // Pixel limit (200 000): 500 × 500.
    expect(
        call(&s, mp(&[("image", Some("big.png"), &gray_png(500, 500))])).await,
        StatusCode::PAYLOAD_TOO_LARGE,
        "image_too_large",
    );
    let req = Request::post("/v1/detect")
        .header(header::CONTENT_TYPE, "text/plain")
        .body(Body::from("hi"))
        .unwrap();
    expect(
        call(&s, req).await,
        StatusCode::UNSUPPORTED_MEDIA_TYPE,
        "unsupported_media_type",
    );
    let req = Request::post("/v1/vision/detection")
        .header(header::CONTENT_TYPE, "application/json")
        .body(Body::from("{}"))
        .unwrap();
    expect(
        call(&s, req).await,
        StatusCode::UNSUPPORTED_MEDIA_TYPE,
        "unsupported_media_type",
    );
    // Depth: size mismatch, 8-bit PNG as depth, all-invalid depth, empty depth.
    expect(
        call(
            &s,
            with_img(&[("depth", Some("d.png"), &depth_png(20, 30, 1000))]),
        )
        .await,
        StatusCode::UNPROCESSABLE_ENTITY,
        "invalid_depth",
    );
    expect(
        call(
            &s,
            with_img(&[("depth", Some("d.png"), &depth_png(40, 30, 0))]),
        )
        .await,
        StatusCode::UNPROCESSABLE_ENTITY,
        "invalid_depth",
    );
    expect(
        call(&s, with_img(&[("depth", Some("d.png"), b"")])).await,
        StatusCode::UNPROCESSABLE_ENTITY,
        "invalid_depth",
    );
    drop(s);

    // Slow body: 408, holding no compute slot.
    let cfg = ServerConfig {
        body_timeout: Duration::from_millis(100),
        ..test_config()
    };
    let s = state_with(cfg, Some(fixed_detector())).await;
    let stream = futures_util::stream::once(async {
        Ok::<_, std::io::Error>(bytes::Bytes::from_static(b"--X"))
    })
    .chain(futures_util::stream::pending::<
        Result<bytes::Bytes, std::io::Error>,
    >());
    let req = mp_request_body("/v1/detect", Body::from_stream(stream));
    expect(
        call(&s, req).await,
        StatusCode::REQUEST_TIMEOUT,
        "body_timeout",
    );
    assert_eq!(s.metrics().compute.get(), 0);

    // Auth.
    let s = StateBuilder::new(test_config())
        .registry(registry())
        .detector(fixed_detector())
        .api_keys(ApiKeys::new(["s3cret"]))
        .build()
        .unwrap();
    s.warm_up().await.unwrap();
    expect(
        call(&s, get("/v1/models")).await,
        StatusCode::UNAUTHORIZED,
        "unauthorized",
    );
    let req = Request::get("/v1/models")
        .header(header::AUTHORIZATION, "Bearer wrong")
        .body(Body::empty())
        .unwrap();
    expect(
        call(&s, req).await,
        StatusCode::UNAUTHORIZED,
        "unauthorized",
    );
    let req = Request::get("/v1/models")
        .header(header::AUTHORIZATION, "Bearer s3cret")
        .body(Body::empty())
        .unwrap();
    assert_eq!(call(&s, req).await.status, StatusCode::OK);
    assert_eq!(
        call(&s, get("/v1/models?api_key=s3cret")).await.status,
        StatusCode::OK
    );
    assert_eq!(
        call(&s, get("/health/ready")).await.status,
        StatusCode::OK,
        "probes need no key"
    );
    let ds = |key: &[u8]| {
        mp_request(
            "/v1/vision/detection",
            multipart(&[("image", Some("a.png"), &img), ("api_key", None, key)]),
        )
    };
    expect(
        call(&s, ds(b"nope")).await,
        StatusCode::UNAUTHORIZED,
        "unauthorized",
    );
    assert_eq!(call(&s, ds(b"s3cret")).await.status, StatusCode::OK);

    // Reload failure keeps the old models.
    let s = StateBuilder::new(test_config())
        .registry(registry())
        .loader(Arc::new(|| {
            depthprior::model::parse_model(
                "bad.chamfer.json",
                b"{\"format_version\": 1, \"kind\": \"chamfer\"",
            )
            .map(|m| Registry::from_models(vec![m]).unwrap())
        }))
        .build()
        .unwrap();
    s.warm_up().await.unwrap();
    let r = call(
        &s,
        Request::post("/v1/models/reload")
            .body(Body::empty())
            .unwrap(),
    )
    .await;
    assert!(r.json()["error"]
        .as_str()
        .unwrap()
        .contains("bad.chamfer.json"));
    expect(r, StatusCode::UNPROCESSABLE_ENTITY, "reload_failed");
    assert_eq!(s.registry().models.len(), 2);

    // Overload: one compute slot held by a slow job.
    let calls = Arc::new(AtomicUsize::new(0));
    let cfg = ServerConfig {
        max_inflight: 1,
        workers: 1,
        queue_wait: Duration::from_millis(20),
        ..test_config()
    };
    let s = state_with(cfg, Some(slow_detector(400, calls.clone()))).await;
    let s2 = s.clone();
    let img2 = img.clone();
    let slow = tokio::spawn(async move {
        call(
            &s2,
            mp_request("/v1/detect", multipart(&[("image", Some("a.png"), &img2)])),
        )
        .await
    });
    wait_busy(&s).await;
    let r = call(&s, with_img(&[])).await;
    assert_eq!(r.headers[header::RETRY_AFTER], "1");
    expect(r, StatusCode::SERVICE_UNAVAILABLE, "overloaded");
    assert_eq!(slow.await.unwrap().status, StatusCode::OK);

    // Deadline: a request asking for 50 ms on a 400 ms detection.
    expect(
        call(&s, with_img(&[("timeout_ms", None, b"50")])).await,
        StatusCode::GATEWAY_TIMEOUT,
        "deadline_exceeded",
    );

    // Panic: 500 with no internals, and the next request succeeds.
    let panicky: DetectFn = Arc::new(|_: &Registry, _: &[usize], frame, _| {
        if frame.gray.width == 41 {
            panic!("secret internal detail");
        }
        Ok(empty_output())
    });
    let s = state_with(test_config(), Some(panicky)).await;
    let r = call(&s, mp(&[("image", Some("a.png"), &gray_png(41, 30))])).await;
    assert!(!String::from_utf8_lossy(&r.body).contains("secret"));
    expect(r, StatusCode::INTERNAL_SERVER_ERROR, "internal");
    assert_eq!(
        call(&s, mp(&[("image", Some("a.png"), &img)])).await.status,
        StatusCode::OK
    );
    assert_eq!(s.pool().escaped_panics(), 0);

    let all: HashSet<String> = ErrorCode::ALL
        .iter()
        .map(|c| c.as_str().to_string())
        .collect();
    let missing: Vec<_> = all.difference(&seen).collect();
    assert!(
        missing.is_empty(),
        "error codes never produced: {missing:?}"
    );
}

// ---------------------------------------------------------------- reload from files

#[tokio::test]
async fn reload_good_then_corrupt_keeps_old_models() {
    let dir = tempfile::tempdir().unwrap();
    let f = dir.path().join("cube.chamfer.json");
    std::fs::write(&f, model_file_bytes("cube", "1")).unwrap();
    let cfg = ServerConfig {
        models: vec![dir.path().to_path_buf()],
        ..test_config()
    };
    let s = StateBuilder::new(cfg).build().unwrap();
    s.warm_up().await.unwrap();
    assert_eq!(s.registry().models[0].version, "1");

    std::fs::write(&f, model_file_bytes("cube", "2")).unwrap();
    std::fs::write(
        dir.path().join("cube2.chamfer.json"),
        model_file_bytes("cube2", "1"),
    )
    .unwrap();
    let r = call(
        &s,
        Request::post("/v1/models/reload")
            .body(Body::empty())
            .unwrap(),
    )
    .await;
    assert_eq!(
        r.status,
        StatusCode::OK,
        "{}",
        String::from_utf8_lossy(&r.body)
    );
    assert_eq!(r.json()["models"].as_array().unwrap().len(), 2);
    assert_eq!(
        call(&s, get("/v1/models/cube")).await.json()["version"],
        "2"
    );

    let good = s.registry();
    let mut bytes = model_file_bytes("cube", "3");
    bytes.truncate(bytes.len() / 2);
    std::fs::write(&f, bytes).unwrap();
    let r = call(
        &s,
        Request::post("/v1/models/reload")
            .body(Body::empty())
            .unwrap(),
    )
    .await;
    assert_eq!(
        error_code(&r, StatusCode::UNPROCESSABLE_ENTITY),
        "reload_failed"
    );
    assert!(r.json()["error"]
        .as_str()
        .unwrap()
        .contains("cube.chamfer.json"));
    assert!(Arc::ptr_eq(&good, &s.registry()), "old registry must stay");
    assert_eq!(
        call(&s, get("/v1/models/cube")).await.json()["version"],
        "2"
    );
    let metrics = String::from_utf8(call(&s, get("/metrics")).await.body).unwrap();
    assert!(
        metrics.contains("depthprior_reloads_total{result=\"ok\"} 1"),
        "{metrics}"
    );
    assert!(
        metrics.contains("depthprior_reloads_total{result=\"failed\"} 1"),
        "{metrics}"
    );
}

#[test]
fn startup_names_the_corrupt_file() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(
        dir.path().join("bad.chamfer.json"),
        b"{\"format_version\": 99}",
    )
    .unwrap();
    let cfg = ServerConfig {
        models: vec![dir.path().to_path_buf()],
        ..test_config()
    };
    let e = StateBuilder::new(cfg)
        .build()
        .err()
        .expect("must fail")
        .to_string();
    assert!(
        e.contains("bad.chamfer.json") && e.contains("format_version"),
        "{e}"
    );
}

// ---------------------------------------------------------------- client gone

#[tokio::test]
async fn dropped_client_leaks_no_permit() {
    let calls = Arc::new(AtomicUsize::new(0));
    let cfg = ServerConfig {
        max_inflight: 1,
        workers: 1,
        ..test_config()
    };
    let s = state_with(cfg, Some(slow_detector(200, calls.clone()))).await;
    let img = gray_png(40, 30);
    // Occupy the only worker, then submit a second job and drop it while it waits.
    let s2 = s.clone();
    let img2 = img.clone();
    let first = tokio::spawn(async move {
        call(
            &s2,
            mp_request("/v1/detect", multipart(&[("image", Some("a.png"), &img2)])),
        )
        .await
    });
    wait_busy(&s).await;
    let dropped = tokio::time::timeout(
        Duration::from_millis(30),
        call(
            &s,
            mp_request("/v1/detect", multipart(&[("image", Some("a.png"), &img)])),
        ),
    )
    .await;
    assert!(dropped.is_err(), "should still be waiting");
    assert_eq!(first.await.unwrap().status, StatusCode::OK);
    let t = Instant::now();
    while s.metrics().in_flight.get() != 0 || s.metrics().compute.get() != 0 {
        assert!(
            t.elapsed() < Duration::from_secs(5),
            "gauges did not return to 0"
        );
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    assert_eq!(s.compute_slots_free(), 1);
    // Warm-up and the first request only: the dropped request's detection never ran.
    assert_eq!(calls.load(Ordering::SeqCst), 2);
}

// ---------------------------------------------------------------- real sockets

/// A minimal HTTP/1.1 client over a raw socket (Connection: close). Any I/O error or a
/// truncated response is a transport error.
pub(crate) async fn http(
    addr: std::net::SocketAddr,
    method: &str,
    path: &str,
    ct: Option<&str>,
    body: &[u8],
) -> std::io::Result<(u16, String, Vec<u8>)> {
    let mut head = format!(
        "{method} {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\nContent-Length: {}\r\n",
        body.len()
    );
    if let Some(ct) = ct {
        head.push_str(&format!("Content-Type: {ct}\r\n"));
    }
    head.push_str("\r\n");
    let body = body.to_vec();
    tokio::task::spawn_blocking(move || {
        use std::io::{Read, Write};
        let mut s = std::net::TcpStream::connect(addr)?;
        s.set_read_timeout(Some(Duration::from_secs(20)))?;
        s.write_all(head.as_bytes())?;
        s.write_all(&body)?;
        let mut buf = Vec::new();
        s.read_to_end(&mut buf)?;
        parse_response(&buf)
    })
    .await
    .map_err(std::io::Error::other)?
}

pub(crate) fn parse_response(buf: &[u8]) -> std::io::Result<(u16, String, Vec<u8>)> {
    let split = buf
        .windows(4)
        .position(|w| w == b"\r\n\r\n")
        .ok_or_else(|| std::io::Error::other("no header end"))?;
    let headers = String::from_utf8_lossy(&buf[..split]).to_string();
    let status: u16 = headers
        .split(' ')
        .nth(1)
        .and_then(|s| s.parse().ok())
        .ok_or_else(|| std::io::Error::other("bad status line"))?;
    let body = buf[split + 4..].to_vec();
    if let Some(len) = headers.lines().find_map(|l| {
        l.to_ascii_lowercase()
            .strip_prefix("content-length: ")
            .and_then(|v| v.trim().parse::<usize>().ok())
    }) {
        if len != body.len() {
            return Err(std::io::Error::other(format!(
                "truncated body: {} of {len}",
                body.len()
            )));
        }
    }
    Ok((status, headers, body))
}

pub(crate) async fn spawn_server(
    s: AppState,
) -> (
    std::net::SocketAddr,
    tokio::sync::oneshot::Sender<()>,
    tokio::task::JoinHandle<std::io::Result<()>>,
) {
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let addr = listener.local_addr().unwrap();
    let (tx, rx) = tokio::sync::oneshot::channel::<()>();
    let h = tokio::spawn(server::run(listener, s, async move {
        let _ = rx.await;
    }));
    (addr, tx, h)
}

/// Stop a server from [`spawn_server`] and wait (at most 10 s) for a clean exit.
pub(crate) async fn stop_server(
    stop: tokio::sync::oneshot::Sender<()>,
    h: tokio::task::JoinHandle<std::io::Result<()>>,
) {
    stop.send(()).unwrap();
    tokio::time::timeout(Duration::from_secs(10), h)
        .await
        .expect("hang: the server did not stop")
        .unwrap()
        .unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn real_socket_round_trip() {
    let s = state_with(test_config(), Some(fixed_detector())).await;
    let (addr, stop, h) = spawn_server(s).await;
    let (st, _, body) = http(addr, "GET", "/health/ready", None, b"").await.unwrap();
    assert_eq!(st, 200, "{}", String::from_utf8_lossy(&body));
    let ct = format!("multipart/form-data; boundary={BOUNDARY}");
    let (st, headers, body) = http(
        addr,
        "POST",
        "/v1/vision/detection",
        Some(&ct),
        &multipart(&[("image", Some("a.png"), &gray_png(40, 30))]),
    )
    .await
    .unwrap();
    assert_eq!(st, 200, "{}", String::from_utf8_lossy(&body));
    assert!(headers.to_ascii_lowercase().contains("content-length:"));
    assert!(!headers.to_ascii_lowercase().contains("transfer-encoding"));
    stop_server(stop, h).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn overload_sheds_with_503_and_no_transport_errors() {
    let calls = Arc::new(AtomicUsize::new(0));
    let cfg = ServerConfig {
        workers: 1,
        max_inflight: 1,
        queue_wait: Duration::from_millis(20),
        ..test_config()
    };
    let s = state_with(cfg, Some(slow_detector(150, calls.clone()))).await;
    let (addr, stop, h) = spawn_server(s).await;
    let ct = format!("multipart/form-data; boundary={BOUNDARY}");
    let body = Arc::new(multipart(&[("image", Some("a.png"), &gray_png(40, 30))]));
    let mut tasks = Vec::new();
    for _ in 0..12 {
        let (ct, body) = (ct.clone(), body.clone());
        tasks.push(tokio::spawn(async move {
            http(addr, "POST", "/v1/detect", Some(&ct), &body).await
        }));
    }
    let (mut ok, mut shed, mut transport) = (0, 0, 0);
    for t in tasks {
        match tokio::time::timeout(Duration::from_secs(20), t)
            .await
            .unwrap()
            .unwrap()
        {
            Ok((200, _, _)) => ok += 1,
            Ok((503, headers, body)) => {
                assert!(
                    headers.to_ascii_lowercase().contains("retry-after: 1"),
                    "{headers}"
                );
                assert_eq!(
                    serde_json::from_slice::<Value>(&body).unwrap()["code"],
                    "overloaded"
                );
                shed += 1
            }
            Ok((other, _, body)) => {
                panic!("unexpected {other}: {}", String::from_utf8_lossy(&body))
            }
            Err(e) => {
                eprintln!("transport error: {e}");
                transport += 1
            }
        }
    }
    assert_eq!(transport, 0);
    assert!(ok >= 1, "ok={ok} shed={shed}");
    assert!(shed >= 1, "ok={ok} shed={shed}");
    assert_eq!(
        ok,
        calls.load(Ordering::SeqCst) - 1,
        "one detection per 200 (plus the warm-up)"
    );
    stop_server(stop, h).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn shutdown_lets_the_in_flight_request_finish() {
    let calls = Arc::new(AtomicUsize::new(0));
    let cfg = ServerConfig {
        drain_delay: Duration::from_millis(150),
        ..test_config()
    };
    let s = state_with(cfg, Some(slow_detector(500, calls.clone()))).await;
    let (addr, stop, h) = spawn_server(s.clone()).await;
    let ct = format!("multipart/form-data; boundary={BOUNDARY}");
    let body = multipart(&[("image", Some("a.png"), &gray_png(40, 30))]);
    let inflight =
        tokio::spawn(async move { http(addr, "POST", "/v1/detect", Some(&ct), &body).await });
    wait_busy(&s).await;
    stop.send(()).unwrap();
    tokio::time::sleep(Duration::from_millis(50)).await;
    // During the drain delay: not ready, but still accepting.
    let (st, _, _) = http(addr, "GET", "/health/ready", None, b"").await.unwrap();
    assert_eq!(st, 503);
    let (st, _, body) = inflight.await.unwrap().unwrap();
    assert_eq!(st, 200, "{}", String::from_utf8_lossy(&body));
    tokio::time::timeout(Duration::from_secs(10), h)
        .await
        .unwrap()
        .unwrap()
        .unwrap();
    assert!(
        std::net::TcpStream::connect(addr).is_err(),
        "listener must be closed"
    );
}

/// Read from `s` until the server closes the connection (EOF or reset), for at most `bound`.
/// `Ok(bytes)` when it closed, `Err` when it was still open at the bound.
fn read_until_closed(s: &mut std::net::TcpStream, bound: Duration) -> Result<Vec<u8>, String> {
    use std::io::Read;
    let t = Instant::now();
    let mut got = Vec::new();
    let mut buf = [0u8; 4096];
    s.set_read_timeout(Some(Duration::from_millis(100)))
        .unwrap();
    while t.elapsed() < bound {
        match s.read(&mut buf) {
            Ok(0) => return Ok(got),
            Ok(n) => got.extend_from_slice(&buf[..n]),
            Err(e)
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                ) => {}
            Err(_) => return Ok(got),
        }
    }
    Err(format!(
        "still open after {bound:?} ({} bytes received)",
        got.len()
    ))
}

/// One keep-alive request on an open connection; returns the status once the whole answer
/// (headers + Content-Length body) is in.
fn keep_alive_get(s: &mut std::net::TcpStream, path: &str) -> std::io::Result<u16> {
    use std::io::{Read, Write};
    s.write_all(format!("GET {path} HTTP/1.1\r\nHost: t\r\n\r\n").as_bytes())?;
    s.set_read_timeout(Some(Duration::from_secs(20)))?;
    let mut buf = Vec::new();
    let mut chunk = [0u8; 4096];
    loop {
        let n = s.read(&mut chunk)?;
        if n == 0 {
            return Err(std::io::Error::other("closed before the answer"));
        }
        buf.extend_from_slice(&chunk[..n]);
        if let Ok((status, _, _)) = parse_response(&buf) {
            return Ok(status);
        }
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_slow_request_head_is_disconnected_after_the_header_timeout() {
    let cfg = ServerConfig {
        header_timeout: Duration::from_millis(300),
        ..test_config()
    };
    let s = state_with(cfg, Some(fixed_detector())).await;
    let (addr, stop, h) = spawn_server(s.clone()).await;
    let (half, idle) = tokio::task::spawn_blocking(move || {
        use std::io::Write;
        // Half a request line, then nothing.
        let mut slow = std::net::TcpStream::connect(addr).unwrap();
        slow.write_all(b"GET /health/li").unwrap();
        let half = read_until_closed(&mut slow, Duration::from_secs(15));
        // A keep-alive connection that answered one request, then idles.
        let mut ka = std::net::TcpStream::connect(addr).unwrap();
        assert_eq!(keep_alive_get(&mut ka, "/health/live").unwrap(), 200);
        let idle = read_until_closed(&mut ka, Duration::from_secs(15));
        (half, idle)
    })
    .await
    .unwrap();
    let half = half.expect("the half-sent request line holds its connection");
    assert!(
        half.is_empty() || String::from_utf8_lossy(&half).starts_with("HTTP/1.1 4"),
        "{}",
        String::from_utf8_lossy(&half)
    );
    idle.expect("an idle keep-alive connection is closed after the header timeout");
    assert!(s.metrics().header_timeouts.load(Ordering::Relaxed) >= 1);
    // The server still serves, and says so in its metrics.
    let (st, _, body) = http(addr, "GET", "/metrics", None, b"").await.unwrap();
    assert_eq!(st, 200);
    let text = String::from_utf8(body).unwrap();
    let timeouts = text
        .lines()
        .find_map(|l| l.strip_prefix("depthprior_header_timeouts_total "))
        .expect("header timeouts counted in /metrics");
    assert!(timeouts.parse::<u64>().unwrap() >= 1, "{timeouts}");
    stop_server(stop, h).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn connections_over_the_limit_wait_until_one_closes() {
    const N: usize = 2;
    let cfg = ServerConfig {
        max_connections: N,
        // Long enough that no idle connection is closed by it during the test.
        header_timeout: Duration::from_secs(120),
        ..test_config()
    };
    let s = state_with(cfg, Some(fixed_detector())).await;
    let (addr, stop, h) = spawn_server(s.clone()).await;
    let s2 = s.clone();
    tokio::task::spawn_blocking(move || {
        use std::io::{Read, Write};
        // N keep-alive connections, each served once and left open.
        let mut open: Vec<std::net::TcpStream> = (0..N)
            .map(|_| {
                let mut c = std::net::TcpStream::connect(addr).unwrap();
                assert_eq!(keep_alive_get(&mut c, "/health/live").unwrap(), 200);
                c
            })
            .collect();
        let t = Instant::now();
        while s2.metrics().connections.get() != N as i64 {
            assert!(
                t.elapsed() < Duration::from_secs(10),
                "gauge never reached {N}"
            );
            std::thread::sleep(Duration::from_millis(10));
        }
        // The N+1-th: the kernel completes its handshake, but the server does not take it.
        let mut extra = std::net::TcpStream::connect(addr).unwrap();
        extra
            .write_all(b"GET /health/live HTTP/1.1\r\nHost: t\r\nConnection: close\r\n\r\n")
            .unwrap();
        extra
            .set_read_timeout(Some(Duration::from_millis(500)))
            .unwrap();
        let mut buf = [0u8; 64];
        match extra.read(&mut buf) {
            Err(e)
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                ) => {}
            other => panic!("served while {N} connections are open: {other:?}"),
        }
        assert!(s2.metrics().connection_limit_waits.load(Ordering::Relaxed) >= 1);
        // One closes: the waiting connection is taken and answered.
        drop(open.pop());
        extra
            .set_read_timeout(Some(Duration::from_secs(15)))
            .unwrap();
        let mut all = Vec::new();
        extra
            .read_to_end(&mut all)
            .expect("answered after a slot freed");
        let (st, _, _) = parse_response(&all).unwrap();
        assert_eq!(st, 200);
        // The connections still open are still served.
        assert_eq!(keep_alive_get(&mut open[0], "/health/live").unwrap(), 200);
    })
    .await
    .unwrap();
    stop_server(stop, h).await;
}

/// `tests/data/models/` is the model directory `.ci/schemathesis.sh` serves when `models/`
/// holds none. Regenerate with `UPDATE_FIXTURES=1 cargo test --test it fixture`.
#[test]
fn served_test_models_fixture_loads() {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/data/models");
    let f = dir.join("square.chamfer.json");
    if std::env::var_os("UPDATE_FIXTURES").is_some() {
        std::fs::create_dir_all(&dir).unwrap();
        std::fs::write(&f, model_file_bytes("square", "test-1")).unwrap();
    }
    let reg = Registry::load_paths(&[dir]).unwrap();
    assert_eq!(reg.models.len(), 1);
    assert_eq!(reg.models[0].name, "square");
}

#[tokio::test]
async fn cors_only_when_configured() {
    let preflight = || {
        Request::options("/v1/models")
            .header(header::ORIGIN, "http://robot.local")
            .header(header::ACCESS_CONTROL_REQUEST_METHOD, "GET")
            .body(Body::empty())
            .unwrap()
    };
    let s = state_with(test_config(), None).await;
    let r = call(&s, preflight()).await;
    assert!(r.headers.get(header::ACCESS_CONTROL_ALLOW_ORIGIN).is_none());
    let cfg = ServerConfig {
        cors_origins: vec!["http://robot.local".into()],
        ..test_config()
    };
    let s = state_with(cfg, None).await;
    let r = call(&s, preflight()).await;
    assert_eq!(
        r.headers[header::ACCESS_CONTROL_ALLOW_ORIGIN],
        "http://robot.local"
    );
    let r = call(
        &s,
        Request::get("/v1/models")
            .header(header::ORIGIN, "http://evil.example")
            .body(Body::empty())
            .unwrap(),
    )
    .await;
    assert!(r.headers.get(header::ACCESS_CONTROL_ALLOW_ORIGIN).is_none());
}

// ---------------------------------------------------------------- scene fields (search, masks)

/// A small synthetic table-top frame as the upload parts: the RGB image as PNG, the depth as a
/// 16-bit PNG in millimetres, and the intrinsics as form fields.
pub(crate) struct TabletopUpload {
    pub(crate) rgb: Vec<u8>,
    pub(crate) depth: Vec<u8>,
    pub(crate) camera: depthprior::geometry::Camera,
    pub(crate) width: usize,
    pub(crate) height: usize,
}

fn png_of(img: image::DynamicImage) -> Vec<u8> {
    let mut out = Vec::new();
    img.write_to(&mut std::io::Cursor::new(&mut out), image::ImageFormat::Png)
        .unwrap();
    out
}

fn tabletop_upload(i: usize) -> TabletopUpload {
    use depthprior::synth::tabletop::{generate_tabletop, TabletopConfig};
    let cfg = TabletopConfig {
        width: 320,
        height: 240,
        ..TabletopConfig::default()
    };
    upload_of(&generate_tabletop(&cfg, i))
}

/// A generated table-top frame as the upload parts.
pub(crate) fn upload_of(f: &depthprior::synth::tabletop::TabletopFrame) -> TabletopUpload {
    let (w, h) = (f.depth.width, f.depth.height);
    let mm = image::ImageBuffer::from_fn(w as u32, h as u32, |x, y| {
        let z = f.depth.data[y as usize * w + x as usize];
        image::Luma([(z * 1000.0).round().clamp(0.0, 65535.0) as u16])
    });
    let rgb = png_of(image::DynamicImage::ImageRgb8(f.rgb.clone()));
    let depth = png_of(image::DynamicImage::ImageLuma16(mm));
    TabletopUpload {
        rgb,
        depth,
        camera: f.camera,
        width: w,
        height: h,
    }
}

impl TabletopUpload {
    /// A `/v1/detect` (or DeepStack) request: image, depth, intrinsics, then `extra` fields.
    pub(crate) fn request(&self, path: &str, extra: &[(&str, &str)]) -> Request<Body> {
        let c = self.camera;
        let cam: Vec<(&str, String)> = vec![
            ("fx", c.fx.to_string()),
            ("fy", c.fy.to_string()),
            ("cx", c.cx.to_string()),
            ("cy", c.cy.to_string()),
        ];
        let mut parts: Vec<(&str, Option<&str>, &[u8])> = vec![
            ("image", Some("rgb.png"), &self.rgb),
            ("depth", Some("depth.png"), &self.depth),
        ];
        parts.extend(cam.iter().map(|(k, v)| (*k, None, v.as_bytes())));
        parts.extend(extra.iter().map(|(k, v)| (*k, None, v.as_bytes())));
        mp_request(path, multipart(&parts))
    }

    /// The scene the server computes from these bytes (the same decoding, the same analysis).
    fn scene(&self) -> depthprior::scene::SceneGeometry {
        use depthprior::raster::decode::{decode_depth, DepthSpec, Limits};
        let spec = DepthSpec {
            depth_scale: None,
            baseline_m: None,
            fx: Some(self.camera.fx),
        };
        let d = decode_depth(&self.depth, &spec, &Limits::default()).unwrap();
        // The scene the detector computes with the test server's models (`state_with`'s).
        let reg = registry();
        let all: Vec<usize> = (0..reg.models.len()).collect();
        depthprior::scene::SceneGeometry::analyse(
            Some(&d),
            &self.camera,
            None,
            &depthprior::detect::scene_params(
                &reg,
                &all,
                &depthprior::detect::DetectParams::default(),
            ),
        )
    }
}

/// Large enough for the table-top uploads.
fn scene_config() -> ServerConfig {
    ServerConfig {
        max_body_bytes: 4 << 20,
        request_timeout: Duration::from_secs(30),
        ..test_config()
    }
}

/// The real detector with the fixture square models: the scene it found, and the detections
/// the models found (possibly none on a table-top frame), plus one detection per segment so that
/// the masks of segment detections are always exercised on the real scene.
fn real_detector_plus_segments() -> DetectFn {
    Arc::new(|reg: &Registry, models: &[usize], frame, params| {
        let mut out = depthprior::detect::detect(reg, models, frame, params)?;
        let segs = out
            .scene
            .as_ref()
            .map_or(Vec::new(), |g| g.segments.clone());
        let planes = out.scene.as_ref().map_or(Vec::new(), |g| g.planes.clone());
        let step = depthprior::scene::grid_step(&frame.camera);
        for s in segs.iter().take(3) {
            let box3d = frame.depth.as_ref().and_then(|d| {
                let plane = &planes[s.support].plane;
                depthprior::scene::box3d::of_segment(s, d, &frame.camera, step, plane).ok()
            });
            out.detections.push(Detection {
                class: reg.models[0].class.clone(),
                model: reg.models[0].name.clone(),
                template: "segment".into(),
                bbox: s.bbox,
                score: 0.5,
                appearance: 0.5,
                prior: 1.0,
                depth_m: Some(s.mean_depth_m),
                size_m: None,
                depth_valid_fraction: s.valid_fraction,
                segment: Some(s.id),
                position_m: Some(s.centroid_m),
                height_above_support_m: Some(s.height_above_support_m),
                extent_m: Some(s.extent_m),
                box3d,
                fusion: None,
            });
        }
        Ok(out)
    })
}

/// Check every detection's scene fields; return how many masks were checked against the
/// segment's pixels.
fn check_detection_scene_fields(
    v: &Value,
    up: &TabletopUpload,
    scene: &depthprior::scene::SceneGeometry,
    masks: bool,
) -> usize {
    use depthprior::raster::rle::Rle;
    let mut checked = 0;
    for d in v["detections"].as_array().unwrap() {
        for k in [
            "position_m",
            "height_above_support_m",
            "extent_m",
            "box3d",
            "segment",
        ] {
            assert!(d.get(k).is_some(), "detection.{k} missing: {d}");
        }
        if let Some(b) = d["box3d"].as_object() {
            let floats = |k: &str| -> Vec<f64> {
                b[k].as_array()
                    .unwrap()
                    .iter()
                    .map(|v| v.as_f64().unwrap())
                    .collect()
            };
            assert_eq!(
                (floats("center_m").len(), floats("size_m").len()),
                (3, 3),
                "{d}"
            );
            let q = floats("orientation_xyzw");
            let norm = q.iter().map(|v| v * v).sum::<f64>().sqrt();
            assert!(q.len() == 4 && (norm - 1.0).abs() < 1e-4, "{d}");
            assert!(
                ["circle", "rectangle"].contains(&b["footprint"].as_str().unwrap()),
                "{d}"
            );
        }
        let Some(id) = d["segment"].as_u64() else {
            assert!(d.get("mask").is_none(), "a mask without a segment: {d}");
            continue;
        };
        assert_eq!(d["position_m"].as_array().map(Vec::len), Some(3), "{d}");
        assert_eq!(d["extent_m"].as_array().map(Vec::len), Some(3), "{d}");
        assert!(d["height_above_support_m"].as_f64().is_some(), "{d}");
        if !masks {
            assert!(d.get("mask").is_none(), "a mask not asked for: {d}");
            continue;
        }
        let m = &d["mask"];
        assert_eq!(
            m["size"],
            serde_json::json!([up.height, up.width]),
            "mask size is [h, w]"
        );
        let rle = Rle::from_coco_string(m["counts"].as_str().unwrap(), up.height, up.width)
            .expect("the counts string decodes");
        assert!(rle.area() > 0, "empty mask for segment {id}");
        let seg = scene
            .segments
            .iter()
            .find(|s| s.id as u64 == id)
            .expect("the segment exists");
        let bits = rle.decode();
        for y in 0..up.height {
            for x in 0..up.width {
                assert_eq!(
                    bits[y * up.width + x],
                    seg.contains_pixel(x, y),
                    "segment {id} pixel ({x}, {y})"
                );
            }
        }
        assert_eq!(rle.area() as usize, seg.pixels);
        checked += 1;
    }
    checked
}

#[tokio::test]
async fn region_search_answers_planes_segments_and_masks() {
    let up = tabletop_upload(0);
    let scene = up.scene();
    assert!(
        !scene.segments.is_empty(),
        "the table-top frame has segments"
    );

    // The real detector and models: the answer's scene fields.
    let s = state_with(scene_config(), None).await;
    let r = call(
        &s,
        up.request("/v1/detect", &[("search", "regions"), ("masks", "true")]),
    )
    .await;
    let v = ok_json(&r, "search=regions");
    assert_eq!(v["search"], "regions");
    let planes = v["support_planes"].as_array().unwrap();
    assert!(!planes.is_empty(), "no support plane: {v}");
    for p in planes {
        assert_eq!(p["coeffs"].as_array().map(Vec::len), Some(4), "{p}");
        assert_eq!(p["given"], false);
        assert!(p["inliers"].as_u64().is_some_and(|n| n > 0), "{p}");
        for k in ["x0", "y0", "x1", "y1"] {
            assert!(p["footprint"][k].as_f64().is_some(), "footprint.{k}: {p}");
        }
    }
    assert_eq!(
        v["segments_found"].as_u64(),
        Some(scene.segments.len() as u64)
    );
    assert!(v["timing_ms"]["scene"].as_f64().is_some_and(|t| t >= 0.0));
    // On this frame the square models find the box that segment 2 is: its mask is real.
    let real = check_detection_scene_fields(&v, &up, &scene, true);
    assert!(real >= 1, "no model detection with a segment: {v}");

    // Detections that have segments carry their masks, which decode to the segment's pixels.
    let s = state_with(scene_config(), Some(real_detector_plus_segments())).await;
    let r = call(
        &s,
        up.request("/v1/detect", &[("search", "regions"), ("masks", "true")]),
    )
    .await;
    let v = ok_json(&r, "masks=true");
    let checked = check_detection_scene_fields(&v, &up, &scene, true);
    assert!(checked >= 1, "no mask was checked: {v}");
    // Without `masks`, the same detections have no mask.
    let r = call(&s, up.request("/v1/detect", &[("search", "regions")])).await;
    let v = ok_json(&r, "masks default");
    check_detection_scene_fields(&v, &up, &scene, false);
}

#[tokio::test]
async fn window_search_answers_no_planes_and_bad_values_name_the_field() {
    let up = tabletop_upload(0);
    let s = state_with(scene_config(), Some(real_detector_plus_segments())).await;
    let r = call(
        &s,
        up.request("/v1/detect", &[("search", "windows"), ("masks", "true")]),
    )
    .await;
    let v = ok_json(&r, "search=windows");
    assert_eq!(v["search"], "windows");
    assert_eq!(v["support_planes"], serde_json::json!([]));
    assert_eq!(v["segments_found"], 0);
    for d in v["detections"].as_array().unwrap() {
        assert!(d["segment"].is_null() && d.get("mask").is_none(), "{d}");
    }
    // `auto` on a table top resolves to regions; `snap=false` is accepted.
    let r = call(
        &s,
        up.request("/v1/detect", &[("search", "auto"), ("snap", "false")]),
    )
    .await;
    assert_eq!(ok_json(&r, "search=auto")["search"], "regions");

    for (key, value, needle) in [
        ("search", "bogus", "auto, regions, windows"),
        ("region_models", "chamfer", "segment-first, all"),
        ("masks", "maybe", "true or false"),
        ("snap", "2", "true or false"),
    ] {
        let r = call(&s, up.request("/v1/detect", &[(key, value)])).await;
        assert_eq!(error_code(&r, StatusCode::BAD_REQUEST), "invalid_parameter");
        let msg = r.json()["error"].as_str().unwrap().to_string();
        assert!(msg.starts_with(&format!("{key}:")), "{msg}");
        assert!(msg.contains(needle), "{msg}");
    }
    // The same in the `params` JSON part.
    let img = gray_png(40, 30);
    let r = call(
        &s,
        image_request(
            "/v1/detect",
            &img,
            &[("params", None, br#"{"search": "bogus"}"#)],
        ),
    )
    .await;
    assert_eq!(error_code(&r, StatusCode::BAD_REQUEST), "invalid_parameter");
    assert!(r.json()["error"].as_str().unwrap().contains("search"));
}

#[tokio::test]
async fn deepstack_answers_keep_their_shape_with_a_region_search() {
    let up = tabletop_upload(0);
    let s = state_with(scene_config(), Some(real_detector_plus_segments())).await;
    for path in ["/v1/vision/detection", "/v1/vision/custom/box"] {
        let r = call(
            &s,
            up.request(
                path,
                &[
                    ("search", "regions"),
                    ("masks", "true"),
                    ("min_confidence", "0.1"),
                ],
            ),
        )
        .await;
        let v = ok_json(&r, path);
        assert_deepstack_keys(&v);
        let preds = v["predictions"].as_array().unwrap();
        assert!(!preds.is_empty(), "{path}: {v}");
        for p in preds {
            let keys: HashSet<&str> = p.as_object().unwrap().keys().map(|k| k.as_str()).collect();
            let want: HashSet<&str> = ["label", "confidence", "x_min", "y_min", "x_max", "y_max"]
                .into_iter()
                .collect();
            assert_eq!(keys, want, "{path}");
        }
    }
}

#[tokio::test]
async fn annotated_overlay_tints_the_segments() {
    let up = tabletop_upload(0);
    let s = state_with(scene_config(), Some(real_detector_plus_segments())).await;
    let png = |r: Resp| {
        assert_eq!(
            r.status,
            StatusCode::OK,
            "{}",
            String::from_utf8_lossy(&r.body)
        );
        assert_eq!(r.headers[header::CONTENT_TYPE], "image/png");
        image::load_from_memory(&r.body).unwrap().to_rgb8()
    };
    let regions = png(call(
        &s,
        up.request("/v1/detect?annotate=true", &[("search", "regions")]),
    )
    .await);
    let windows = png(call(
        &s,
        up.request("/v1/detect?annotate=true", &[("search", "windows")]),
    )
    .await);
    assert_eq!(regions.dimensions(), (up.width as u32, up.height as u32));
    assert_eq!(windows.dimensions(), regions.dimensions());
    // The segments are tinted (and only in the region search's overlay).
    let scene = up.scene();
    let seg = &scene.segments[0];
    let (ox, oy) = seg.mask_origin;
    let k = seg.mask.iter().position(|&m| m).unwrap();
    let (x, y) = (
        (ox + k % seg.mask_width) as u32,
        (oy + k / seg.mask_width) as u32,
    );
    let original = image::load_from_memory(&up.rgb).unwrap().to_rgb8();
    assert_ne!(regions.get_pixel(x, y), original.get_pixel(x, y));
    assert_ne!(regions, windows);
}

/// A query parameter `POST /v1/detect` does not have is refused, naming it, not ignored.
#[tokio::test]
async fn an_unknown_query_parameter_is_refused_by_name() {
    let up = tabletop_upload(0);
    let s = state_with(scene_config(), None).await;
    let r = call(&s, up.request("/v1/detect?anotate=true", &[])).await;
    assert_eq!(r.status, StatusCode::BAD_REQUEST);
    let body = String::from_utf8_lossy(&r.body);
    assert!(body.contains("anotate"), "{body}");
}

/// A real mosd-learn frame (image, 16-bit depth) through `POST /v1/detect` with the shipped
/// models: the answer lists the support planes and detections with 3D position, extent and
/// height above the support, and the overlay (`?annotate=true`) tints each detection's
/// segment. Skips when `../shared/data` is absent.
#[tokio::test]
async fn a_real_frame_answers_in_3d_and_its_overlay_draws_the_segments() {
    use depthprior::raster::rle::Rle;
    let Some(ds) = crate::detector::mosd_learn() else {
        return;
    };
    let rec = ds
        .images
        .iter()
        .find(|r| r.file_name.ends_with("learn13.png"))
        .expect("learn13 in mosd-learn");
    let dir = ds.root.clone();
    let rgb = std::fs::read(dir.join(&rec.file_name)).expect("rgb");
    let depth_name = rec.depth_file.as_ref().expect("a depth file");
    let depth = std::fs::read(dir.join(depth_name)).expect("depth");
    let models = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("models");
    let reg = Registry::load_paths(&[models]).expect("shipped models load");
    let cfg = ServerConfig {
        max_pixels: ServerConfig::default().max_pixels,
        ..scene_config()
    };
    let s = StateBuilder::new(cfg).registry(reg).build().unwrap();
    s.warm_up().await.unwrap();
    let req = |path: &str, extra: &[(&str, Option<&str>, &[u8])]| {
        let mut parts: Vec<(&str, Option<&str>, &[u8])> = vec![
            ("image", Some("rgb.png"), &rgb),
            ("depth", Some("depth.png"), &depth),
        ];
        parts.extend_from_slice(extra);
        mp_request(path, multipart(&parts))
    };
    let r = call(&s, req("/v1/detect", &[("masks", None, b"true")])).await;
    let v = ok_json(&r, "a real frame");
    assert_eq!(v["search"], "regions", "{v}");
    assert!(
        !v["support_planes"].as_array().expect("planes").is_empty(),
        "{v}"
    );
    let dets = v["detections"].as_array().expect("detections");
    assert!(!dets.is_empty(), "nothing found on {}", rec.file_name);
    let (w, h) = (rec.width as usize, rec.height as usize);
    for d in dets {
        let p = d["position_m"].as_array().expect("position_m");
        assert_eq!(p.len(), 3, "{d}");
        let z = p[2].as_f64().unwrap();
        assert!((0.3..5.0).contains(&z), "depth {z} m: {d}");
        let e = d["extent_m"].as_array().expect("extent_m");
        assert!(
            e.iter()
                .all(|x| x.as_f64().is_some_and(|x| x > 0.0 && x < 2.0)),
            "{d}"
        );
        assert!(d["height_above_support_m"].as_f64().is_some(), "{d}");
        assert!(d["segment"].as_u64().is_some(), "{d}");
    }
    let r = call(&s, req("/v1/detect?annotate=true", &[])).await;
    assert_eq!(r.status, StatusCode::OK);
    assert_eq!(r.headers[header::CONTENT_TYPE], "image/png");
    let overlay = image::load_from_memory(&r.body).unwrap().to_rgb8();
    let original = image::load_from_memory(&rgb).unwrap().to_rgb8();
    assert_eq!(overlay.dimensions(), original.dimensions());
    // Inside the best detection's segment mask, most pixels are tinted.
    let m = &dets[0]["mask"];
    let mask = Rle::from_coco_string(m["counts"].as_str().unwrap(), h, w)
        .expect("mask decodes")
        .decode();
    let inside: Vec<usize> = (0..w * h).filter(|&k| mask[k]).collect();
    assert!(!inside.is_empty());
    let changed = inside
        .iter()
        .filter(|&&k| {
            let (x, y) = ((k % w) as u32, (k / w) as u32);
            overlay.get_pixel(x, y) != original.get_pixel(x, y)
        })
        .count();
    assert!(
        changed * 2 > inside.len(),
        "{changed} of {} mask pixels tinted",
        inside.len()
    );
}

// ---------------------------------------------------------------- streams (issue 28)

fn track_ids(v: &Value) -> Vec<Option<u64>> {
    v["detections"]
        .as_array()
        .unwrap()
        .iter()
        .map(|d| {
            d.get("track_id")
                .map(|t| t.as_u64().expect("track_id is a number"))
        })
        .collect()
}

fn json_detect(params: Value) -> Request<Body> {
    use base64::Engine;
    let b64 = base64::engine::general_purpose::STANDARD.encode(gray_png(40, 30));
    Request::post("/v1/detect")
        .header(header::CONTENT_TYPE, "application/json")
        .body(Body::from(
            serde_json::json!({"image": b64, "params": params}).to_string(),
        ))
        .unwrap()
}

/// The same frame sent twice on one stream keeps its `track_id`s, whether the stream comes as
/// a form field, in the `params` part or in a JSON body; without a stream there is no
/// `track_id` at all.
#[tokio::test]
async fn a_stream_keeps_its_track_ids_and_no_stream_has_none() {
    let s = state_with(test_config(), Some(fixed_detector())).await;
    let img = gray_png(40, 30);
    let r = call(
        &s,
        image_request("/v1/detect", &img, &[("stream", None, b"cam-1")]),
    )
    .await;
    let first = track_ids(&ok_json(&r, "first frame of cam-1"));
    assert_eq!(first.len(), 3);
    let mut ids: Vec<u64> = first
        .iter()
        .map(|t| t.expect("every detection has one"))
        .collect();
    ids.sort_unstable();
    ids.dedup();
    assert_eq!(ids.len(), 3, "distinct within a frame: {first:?}");
    let r = call(
        &s,
        image_request(
            "/v1/detect",
            &img,
            &[("params", None, br#"{"stream": "cam-1"}"#)],
        ),
    )
    .await;
    assert_eq!(track_ids(&ok_json(&r, "second frame of cam-1")), first);
    let r = call(&s, json_detect(serde_json::json!({"stream": "cam-1"}))).await;
    assert_eq!(track_ids(&ok_json(&r, "third frame, a JSON body")), first);
    assert!(s.streams().contains("cam-1"));

    for r in [
        call(&s, image_request("/v1/detect", &img, &[])).await,
        call(&s, json_detect(serde_json::json!({}))).await,
    ] {
        let ids = track_ids(&ok_json(&r, "no stream"));
        assert_eq!(ids, vec![None; 3], "no stream, no track_id");
    }
    assert_eq!(s.streams().len(), 1);
}

/// One detection whose box sits 20 px from the image's right edge: frames of other widths put
/// the object elsewhere.
fn edge_detector() -> DetectFn {
    Arc::new(|reg: &Registry, _: &[usize], frame, _| {
        let w = frame.gray.width as f32;
        Ok(DetectOutput {
            detections: vec![box_at(&reg.models[0], 0.9, w - 20.0, w)],
            ..empty_output()
        })
    })
}

/// Each stream has its own tracker: an object that moved gets a new id on its stream, while
/// another stream seeing that frame starts its own ids; the first stream still knows its old
/// object.
#[tokio::test]
async fn streams_keep_their_own_ids() {
    let s = state_with(test_config(), Some(edge_detector())).await;
    let on = |stream: &'static str, w: u32| {
        let img = gray_png(w, 30);
        let s = s.clone();
        async move {
            let r = call(
                &s,
                image_request("/v1/detect", &img, &[("stream", None, stream.as_bytes())]),
            )
            .await;
            track_ids(&ok_json(&r, stream))
        }
    };
    assert_eq!(on("left", 40).await, vec![Some(1)]);
    // 160 px further right: no overlap, so a new object for `left`.
    assert_eq!(on("left", 200).await, vec![Some(2)]);
    // `right` never saw object 1 or 2: its own ids start at 1.
    assert_eq!(on("right", 200).await, vec![Some(1)]);
    assert_eq!(on("right", 200).await, vec![Some(1)]);
    // `left`'s first object was unseen for one frame only: it keeps its id.
    assert_eq!(on("left", 40).await, vec![Some(1)]);
    assert_eq!(s.streams().len(), 2);
}

/// A bad stream name is 400 `invalid_parameter`, naming `stream` and the limit, in every form.
#[tokio::test]
async fn a_bad_stream_name_is_refused_by_name() {
    let s = state_with(test_config(), Some(fixed_detector())).await;
    let img = gray_png(40, 30);
    let long = "x".repeat(65);
    let requests = vec![
        image_request("/v1/detect", &img, &[("stream", None, b"front door")]),
        image_request("/v1/detect", &img, &[("stream", None, long.as_bytes())]),
        image_request(
            "/v1/detect",
            &img,
            &[("params", None, br#"{"stream": ""}"#)],
        ),
        image_request("/v1/detect", &img, &[("stream", None, "caméra".as_bytes())]),
        json_detect(serde_json::json!({"stream": "a/b"})),
    ];
    for req in requests {
        let r = call(&s, req).await;
        assert_eq!(error_code(&r, StatusCode::BAD_REQUEST), "invalid_parameter");
        let msg = r.json()["error"].as_str().unwrap().to_string();
        assert!(msg.starts_with("stream:") && msg.contains("64"), "{msg}");
    }
    assert!(
        s.streams().is_empty(),
        "a refused request leaves no stream behind"
    );
}

/// The OpenAPI document states the limits the server keeps to.
#[test]
fn the_stream_limits_are_documented() {
    use depthprior::server::streams::{MAX_STREAMS, MAX_STREAM_NAME, STREAM_IDLE};
    let doc = server::openapi_string();
    let v: Value = serde_json::from_str(&doc).unwrap();
    let p = &v["components"]["schemas"]["ParamsDto"]["properties"]["stream"];
    let text = p["description"].as_str().unwrap();
    for needle in [
        format!("at most {MAX_STREAMS} streams"),
        format!("{} minutes", STREAM_IDLE.as_secs() / 60),
        format!("1 to {MAX_STREAM_NAME}"),
    ] {
        assert!(text.contains(&needle), "{needle:?} not in {text:?}");
    }
    let d = &v["components"]["schemas"]["DetectionDto"]["properties"]["track_id"];
    assert!(d.is_object(), "track_id is in the schema");
}

// ---------------------------------------------------------------- the grouping in the listing

/// `GET /v1/models` lists the loaded `grouping.json` (file, digest, threshold, provenance),
/// and `null` before a model directory holds one.
#[tokio::test]
async fn models_list_shows_the_grouping_file() {
    use depthprior::model::grouping_file::grouping_json;
    use depthprior::scene::grouping::{GroupingModel, N_REL};
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(
        dir.path().join("cube.chamfer.json"),
        model_file_bytes("cube", "1"),
    )
    .unwrap();
    let cfg = ServerConfig {
        models: vec![dir.path().to_path_buf()],
        ..test_config()
    };
    let s = StateBuilder::new(cfg).build().unwrap();
    s.warm_up().await.unwrap();
    let v = ok_json(&call(&s, get("/v1/models")).await, "no grouping");
    assert!(v.as_object().unwrap().contains_key("grouping"));
    assert_eq!(v["grouping"], Value::Null);

    let mut weights = [0.25f32; N_REL + 1];
    weights[N_REL] = -1.0;
    let model = GroupingModel {
        weights,
        threshold: 0.75,
    };
    let training =
        serde_json::json!({"command": "depthprior train-grouping --dataset d", "pairs": 12});
    let bytes = grouping_json(&model, training.clone()).to_string();
    std::fs::write(dir.path().join("grouping.json"), &bytes).unwrap();
    ok_json(&call(&s, post_empty("/v1/models/reload")).await, "reload");
    let v = ok_json(&call(&s, get("/v1/models")).await, "with grouping");
    let g = &v["grouping"];
    assert_eq!(g["file"], "grouping.json");
    assert_eq!(
        g["sha256"],
        depthprior::model::sha256_hex(bytes.as_bytes()).as_str()
    );
    assert_eq!(g["format_version"], 1);
    assert_eq!(g["threshold"], 0.75);
    assert_eq!(g["training"], training);
    assert_eq!(v["models"].as_array().unwrap().len(), 1);
}
