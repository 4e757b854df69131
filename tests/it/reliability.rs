//! Issue 7: bad input (each case its status, code and a message naming the field and the
//! limit), bad model files, bombs refused before allocation, client disconnects, slow-loris,
//! SIGTERM under load on the real binary, and the security notes (keys never logged, no file
//! outside `--models`, `nosniff` everywhere).

use std::io::{Read, Write};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use axum::body::Body;
use axum::http::{header, Request, StatusCode};
use depthprior::detect::{check_deadline, DetectError};
use depthprior::model::Registry;
use depthprior::raster::decode::{decode_depth, decode_image, DepthSpec, Limits};
use depthprior::server::state::DetectFn;
use depthprior::server::{ServerConfig, StateBuilder};
use futures_util::StreamExt;
use serde_json::Value;

use crate::alloc::peak_bytes;
use crate::server::{
    call, depth_png, empty_output, error_code, get, gray_png, model_file_bytes, mp_request,
    mp_request_body, multipart, registry, spawn_server, state_with, stop_server, test_config,
    wait_busy, BOUNDARY,
};

// ---------------------------------------------------------------- encoders

pub(crate) fn rgb_png(w: u32, h: u32) -> Vec<u8> {
    let img = image::RgbImage::from_fn(w, h, |x, y| image::Rgb([x as u8 * 5, y as u8 * 7, 90]));
    let mut out = Vec::new();
    image::DynamicImage::ImageRgb8(img)
        .write_to(&mut std::io::Cursor::new(&mut out), image::ImageFormat::Png)
        .unwrap();
    out
}

pub(crate) fn jpeg(w: u32, h: u32) -> Vec<u8> {
    let img = image::RgbImage::from_fn(w, h, |x, y| image::Rgb([x as u8 * 5, y as u8 * 7, 90]));
    let mut out = Vec::new();
    image::DynamicImage::ImageRgb8(img)
        .write_to(
            &mut std::io::Cursor::new(&mut out),
            image::ImageFormat::Jpeg,
        )
        .unwrap();
    out
}

/// Single-channel float32 TIFF (metres, ROS 32FC1).
pub(crate) fn tiff_f32(w: u32, h: u32, data: &[f32]) -> Vec<u8> {
    let mut out = std::io::Cursor::new(Vec::new());
    tiff::encoder::TiffEncoder::new(&mut out)
        .unwrap()
        .write_image::<tiff::encoder::colortype::Gray32Float>(w, h, data)
        .unwrap();
    out.into_inner()
}

/// A v1 `.npy` of `<f4` values, C order, shape (h, w); `data` may be shorter (truncated).
pub(crate) fn npy_f32(w: usize, h: usize, data: &[f32]) -> Vec<u8> {
    let mut dict = format!("{{'descr': '<f4', 'fortran_order': False, 'shape': ({h}, {w}), }}");
    while (10 + dict.len() + 1) % 64 != 0 {
        dict.push(' ');
    }
    dict.push('\n');
    let mut b = b"\x93NUMPY\x01\x00".to_vec();
    b.extend_from_slice(&(dict.len() as u16).to_le_bytes());
    b.extend_from_slice(dict.as_bytes());
    for v in data {
        b.extend_from_slice(&v.to_le_bytes());
    }
    b
}

/// Grey PFM (disparity), little endian, rows bottom-up.
pub(crate) fn pfm(w: usize, h: usize, value: f32) -> Vec<u8> {
    let mut b = format!("Pf\n{w} {h}\n-1.0\n").into_bytes();
    for _ in 0..w * h {
        b.extend_from_slice(&value.to_le_bytes());
    }
    b
}

fn crc32(bytes: &[u8]) -> u32 {
    let mut c = 0xffff_ffffu32;
    for &b in bytes {
        c ^= b as u32;
        for _ in 0..8 {
            c = if c & 1 != 0 {
                0xedb8_8320 ^ (c >> 1)
            } else {
                c >> 1
            };
        }
    }
    !c
}

fn png_chunk(kind: &[u8; 4], data: &[u8]) -> Vec<u8> {
    let mut c = (data.len() as u32).to_be_bytes().to_vec();
    let mut body = kind.to_vec();
    body.extend_from_slice(data);
    c.extend_from_slice(&body);
    c.extend_from_slice(&crc32(&body).to_be_bytes());
    c
}

/// A PNG that is only a valid header claiming `w × h` pixels (a decompression bomb's
/// header): signature, IHDR, an empty IDAT, IEND.
pub(crate) fn png_bomb(w: u32, h: u32, bit_depth: u8, colour: u8) -> Vec<u8> {
    let mut ihdr = w.to_be_bytes().to_vec();
    ihdr.extend_from_slice(&h.to_be_bytes());
    ihdr.extend_from_slice(&[bit_depth, colour, 0, 0, 0]);
    let mut b = b"\x89PNG\r\n\x1a\n".to_vec();
    b.extend(png_chunk(b"IHDR", &ihdr));
    b.extend(png_chunk(b"IDAT", &[]));
    b.extend(png_chunk(b"IEND", &[]));
    b
}

/// A small real JPEG whose frame header (SOF0) is patched to claim `w × h` pixels.
fn jpeg_bomb(w: u16, h: u16) -> Vec<u8> {
    let mut b = jpeg(16, 16);
    let sof = b
        .windows(2)
        .position(|m| m == [0xff, 0xc0])
        .expect("baseline JPEG has SOF0");
    b[sof + 5..sof + 7].copy_from_slice(&h.to_be_bytes());
    b[sof + 7..sof + 9].copy_from_slice(&w.to_be_bytes());
    b
}

/// A little-endian TIFF with one IFD claiming `w × h` float32 samples and no pixel data.
fn tiff_bomb(w: u32, h: u32) -> Vec<u8> {
    // (tag, type, value): type 3 = SHORT, 4 = LONG.
    let entries: [(u16, u16, u32); 10] = [
        (256, 4, w),
        (257, 4, h),
        (258, 3, 32),
        (259, 3, 1),
        (262, 3, 1),
        (273, 4, 8),
        (277, 3, 1),
        (278, 4, h),
        (279, 4, w.saturating_mul(h).saturating_mul(4)),
        (339, 3, 3),
    ];
    let mut b = b"II*\0".to_vec();
    b.extend_from_slice(&8u32.to_le_bytes());
    b.extend_from_slice(&(entries.len() as u16).to_le_bytes());
    for (tag, ty, v) in entries {
        b.extend_from_slice(&tag.to_le_bytes());
        b.extend_from_slice(&ty.to_le_bytes());
        b.extend_from_slice(&1u32.to_le_bytes());
        b.extend_from_slice(&v.to_le_bytes());
    }
    b.extend_from_slice(&0u32.to_le_bytes());
    b
}

// ---------------------------------------------------------------- bombs

/// Each format's header claiming 100000 × 100000 pixels (10^10; 40 GB as float32) is refused
/// while the decoding thread holds less than 1 MiB: the check runs on the header, before any
/// pixel buffer exists.
#[test]
fn bomb_headers_are_refused_before_allocation() {
    let l = Limits::default();
    let big = 100_000u32;
    let mut dict = format!("{{'descr': '<f4', 'fortran_order': False, 'shape': ({big}, {big}), }}");
    dict.push('\n');
    let mut npy = b"\x93NUMPY\x01\x00".to_vec();
    npy.extend_from_slice(&(dict.len() as u16).to_le_bytes());
    npy.extend_from_slice(dict.as_bytes());
    // TIFF: the strip it declares (40 GB) is not in the file, so the pre-check refuses it as
    // truncated before the tiff crate would allocate it.
    let cases: Vec<(&str, Vec<u8>, bool, &str)> = vec![
        (
            "PNG RGB image",
            png_bomb(big, big, 8, 2),
            false,
            "too_many_pixels",
        ),
        (
            "PNG 16-bit depth",
            png_bomb(big, big, 16, 0),
            true,
            "too_many_pixels",
        ),
        (
            "PGM image",
            format!("P5\n{big} {big}\n255\n").into_bytes(),
            false,
            "too_many_pixels",
        ),
        (
            "JPEG 65500x65500 image",
            jpeg_bomb(65_500, 65_500),
            false,
            "too_many_pixels",
        ),
        ("npy depth", npy, true, "too_many_pixels"),
        (
            "PFM disparity",
            format!("Pf\n{big} {big}\n-1.0\n").into_bytes(),
            true,
            "too_many_pixels",
        ),
        ("TIFF float depth", tiff_bomb(big, big), true, "truncated"),
    ];
    let spec = DepthSpec {
        baseline_m: Some(0.1),
        fx: Some(500.0),
        ..Default::default()
    };
    for (what, bytes, is_depth, code) in cases {
        let (r, peak) = peak_bytes(|| {
            if is_depth {
                decode_depth(&bytes, &spec, &l).map(|_| ())
            } else {
                decode_image(&bytes, &l).map(|_| ())
            }
        });
        let e = r.expect_err(what);
        assert!(
            peak < 1 << 20,
            "{what}: {peak} bytes allocated before the refusal"
        );
        assert_eq!(e.code(), code, "{what}: {e}");
        let msg = e.to_string();
        assert!(
            msg.starts_with(if is_depth { "depth:" } else { "image:" })
                && (msg.contains("exceeds the limit") || msg.contains("outside the")),
            "{what}: {msg}"
        );
    }
}

// ---------------------------------------------------------------- bad input over HTTP

fn json_request(body: impl Into<Body>) -> Request<Body> {
    Request::post("/v1/detect")
        .header(header::CONTENT_TYPE, "application/json")
        .body(body.into())
        .unwrap()
}

/// (what, request, status, code, what the message must contain)
type Case<'a> = (&'a str, Request<Body>, StatusCode, &'a str, &'a [&'a str]);

/// The cases of issue 7 that `every_error_code_is_answered` does not already send: each gets
/// its status, its code, and a message naming the field (and the limit where there is one).
#[tokio::test]
async fn bad_inputs_name_the_field_and_the_limit() {
    let s = state_with(test_config(), Some(crate::server::fixed_detector())).await;
    let img = gray_png(40, 30);
    let with_img = |extra: &[(&str, Option<&str>, &[u8])]| {
        let mut p: Vec<(&str, Option<&str>, &[u8])> = vec![("image", Some("a.png"), &img[..])];
        p.extend_from_slice(extra);
        mp_request("/v1/detect", multipart(&p))
    };
    let only = |part: &[u8]| mp_request("/v1/detect", multipart(&[("image", Some("a"), part)]));
    let jpg = jpeg(40, 30);
    let nan = vec![f32::NAN; 1200];
    let deep_body = format!(
        "{{\"image\": \"\", \"params\": {}{}}}",
        "[".repeat(5_000),
        "]".repeat(5_000)
    );
    use base64::Engine;
    let b64 = base64::engine::general_purpose::STANDARD.encode(&img);
    let cases: Vec<Case> =
        vec![
        (
            "truncated JPEG",
            only(&jpg[..jpg.len() / 2]),
            StatusCode::BAD_REQUEST,
            "invalid_image",
            &["image:", "JPEG"],
        ),
        (
            "100000x100000 PNG header (bomb)",
            only(&png_bomb(100_000, 100_000, 8, 2)),
            StatusCode::PAYLOAD_TOO_LARGE,
            "image_too_large",
            &["image:", "100000x100000", "limit of 200000"],
        ),
        (
            "100000x100000 16-bit PNG as depth (bomb)",
            with_img(&[("depth", Some("d.png"), &png_bomb(100_000, 100_000, 16, 0))]),
            StatusCode::PAYLOAD_TOO_LARGE,
            "image_too_large",
            &["depth:", "100000x100000", "limit of 200000"],
        ),
        (
            "8-bit PNG as depth",
            with_img(&[("depth", Some("d.png"), &gray_png(40, 30))]),
            StatusCode::UNPROCESSABLE_ENTITY,
            "invalid_depth",
            &["depth", "16-bit single channel", "grey with 8 bit"],
        ),
        (
            "RGB PNG as depth",
            with_img(&[("depth", Some("d.png"), &rgb_png(40, 30))]),
            StatusCode::UNPROCESSABLE_ENTITY,
            "invalid_depth",
            &["depth", "16-bit single channel", "RGB"],
        ),
        (
            "all-NaN float32 TIFF depth",
            with_img(&[("depth", Some("d.tiff"), &tiff_f32(40, 30, &nan))]),
            StatusCode::UNPROCESSABLE_ENTITY,
            "invalid_depth",
            &["depth: no pixel has a valid depth in [", "NaN"],
        ),
        (
            "all-NaN .npy depth",
            with_img(&[("depth", Some("d.npy"), &npy_f32(40, 30, &nan))]),
            StatusCode::UNPROCESSABLE_ENTITY,
            "invalid_depth",
            &["depth: no pixel has a valid depth"],
        ),
        (
            "negative depth",
            with_img(&[("depth", Some("d.npy"), &npy_f32(40, 30, &[-1.5; 1200]))]),
            StatusCode::UNPROCESSABLE_ENTITY,
            "invalid_depth",
            &["depth: no pixel has a valid depth", "negative"],
        ),
        (
            "depth of 1e30 m",
            with_img(&[("depth", Some("d.tiff"), &tiff_f32(40, 30, &[1e30; 1200]))]),
            StatusCode::UNPROCESSABLE_ENTITY,
            "invalid_depth",
            &["depth: no pixel has a valid depth", "out of range"],
        ),
        (
            "float depth of the wrong size",
            with_img(&[("depth", Some("d.npy"), &npy_f32(30, 40, &[1.0; 1200]))]),
            StatusCode::UNPROCESSABLE_ENTITY,
            "invalid_depth",
            &["depth", "30x40", "40x30"],
        ),
        (
            "truncated .npy depth",
            with_img(&[("depth", Some("d.npy"), &npy_f32(40, 30, &[1.0; 600]))]),
            StatusCode::UNPROCESSABLE_ENTITY,
            "invalid_depth",
            &["depth: truncated .npy", "2400 data bytes for 1200 values"],
        ),
        (
            "PFM disparity without baseline_m",
            with_img(&[("depth", Some("d.pfm"), &pfm(40, 30, 20.0))]),
            StatusCode::BAD_REQUEST,
            "invalid_parameter",
            &["depth: parameter baseline_m = missing"],
        ),
        (
            "disparity with a zero baseline",
            with_img(&[
                ("depth", Some("d.pfm"), &pfm(40, 30, 20.0)),
                ("baseline_m", None, b"0"),
            ]),
            StatusCode::BAD_REQUEST,
            "invalid_parameter",
            &["baseline_m: must be > 0 (got 0)"],
        ),
        (
            "NaN fx",
            with_img(&[("fx", None, b"NaN")]),
            StatusCode::BAD_REQUEST,
            "invalid_parameter",
            &["fx: must be a finite number"],
        ),
        (
            "NaN cy as a string (JSON has no NaN)",
            with_img(&[("params", None, br#"{"cy": "NaN"}"#)]),
            StatusCode::BAD_REQUEST,
            "invalid_json",
            &["params: `cy`: invalid type: string \"NaN\", expected f64"],
        ),
        (
            "fx of 1e39 (finite f64, infinite f32)",
            with_img(&[("params", None, br#"{"fx": 1e39}"#)]),
            StatusCode::BAD_REQUEST,
            "invalid_parameter",
            &["fx: must be a finite number"],
        ),
        (
            "zero fy",
            with_img(&[("params", None, br#"{"fy": 0}"#)]),
            StatusCode::BAD_REQUEST,
            "invalid_parameter",
            &["fy: must be > 0"],
        ),
        (
            "min_score below 0",
            with_img(&[("min_score", None, b"-0.1")]),
            StatusCode::BAD_REQUEST,
            "invalid_parameter",
            &["min_score: must be in [0, 1] (got -0.1)"],
        ),
        (
            "min_score above 1 in params",
            with_img(&[("params", None, br#"{"min_score": 7}"#)]),
            StatusCode::BAD_REQUEST,
            "invalid_parameter",
            &["min_score: must be in [0, 1] (got 7)"],
        ),
        (
            "max_detections 0",
            with_img(&[("params", None, br#"{"max_detections": 0}"#)]),
            StatusCode::BAD_REQUEST,
            "invalid_parameter",
            &["max_detections: must be in 1 ..= 1000 (got 0)"],
        ),
        (
            "max_detections 10^9",
            with_img(&[("max_detections", None, b"1000000000")]),
            StatusCode::BAD_REQUEST,
            "invalid_parameter",
            &["max_detections: must be in 1 ..= 1000 (got 1000000000)"],
        ),
        (
            "max_detections of 10^30 in params (does not fit u64)",
            with_img(&[("params", None, br#"{"max_detections": 1e30}"#)]),
            StatusCode::BAD_REQUEST,
            "invalid_json",
            &["params: `max_detections`: invalid type: floating point"],
        ),
        (
            "a path as a model name",
            with_img(&[("models", None, b"../../etc/passwd")]),
            StatusCode::BAD_REQUEST,
            "unknown_model",
            &["models: no loaded model is called \"../../etc/passwd\"", "loaded: box, box2"],
        ),
        (
            "zero-byte image part",
            only(b""),
            StatusCode::BAD_REQUEST,
            "invalid_image",
            &["image: the part is empty (0 bytes)"],
        ),
        (
            "duplicated depth part",
            with_img(&[
                ("depth", Some("d.png"), &depth_png(40, 30, 1000)),
                ("depth", Some("d.png"), &depth_png(40, 30, 1000)),
            ]),
            StatusCode::BAD_REQUEST,
            "duplicate_part",
            &["part `depth` was sent more than once"],
        ),
        (
            "unknown part on /v1/detect (rejected; DeepStack ignores them)",
            with_img(&[("thresh", None, b"0.5")]),
            StatusCode::BAD_REQUEST,
            "unknown_part",
            &["unknown part `thresh`"],
        ),
        (
            "empty boundary",
            Request::post("/v1/detect")
                .header(header::CONTENT_TYPE, "multipart/form-data; boundary=")
                .body(Body::from("--\r\n"))
                .unwrap(),
            StatusCode::BAD_REQUEST,
            "invalid_multipart",
            &["content type \"multipart/form-data; boundary=\": the boundary is empty"],
        ),
        (
            "JSON body nested 5000 deep",
            json_request(deep_body),
            StatusCode::BAD_REQUEST,
            "invalid_json",
            &["body:"],
        ),
        (
            "JSON body with NaN",
            json_request(format!("{{\"image\": \"{b64}\", \"params\": {{\"fx\": NaN}}}}")),
            StatusCode::BAD_REQUEST,
            "invalid_json",
            &["body:"],
        ),
        (
            "JSON body with an enormous number",
            json_request(format!("{{\"image\": \"{b64}\", \"params\": {{\"fx\": 1e999}}}}")),
            StatusCode::BAD_REQUEST,
            "invalid_json",
            &["body:", "number out of range"],
        ),
        (
            "JSON body without image",
            json_request(r#"{"params": {}}"#),
            StatusCode::BAD_REQUEST,
            "invalid_json",
            &["body:", "missing field `image`"],
        ),
        (
            "JSON body of a truncated JPEG",
            json_request(
                serde_json::json!({
                    "image": base64::engine::general_purpose::STANDARD.encode(&jpg[..jpg.len() / 2])
                })
                .to_string(),
            ),
            StatusCode::BAD_REQUEST,
            "invalid_image",
            &["image:", "JPEG"],
        ),
    ];
    let mut failures = Vec::new();
    for (what, req, status, code, needles) in cases {
        let r = call(&s, req).await;
        let body = String::from_utf8_lossy(&r.body).to_string();
        if r.status != status {
            failures.push(format!(
                "{what}: status {} (want {status}): {body}",
                r.status
            ));
            continue;
        }
        let got = error_code(&r, status);
        let msg = r.json()["error"].as_str().unwrap_or("").to_string();
        if got != code {
            failures.push(format!("{what}: code {got} (want {code}): {msg}"));
        }
        for n in needles {
            if !msg.contains(n) {
                failures.push(format!("{what}: message lacks {n:?}: {msg}"));
            }
        }
    }
    assert!(failures.is_empty(), "\n{}", failures.join("\n"));
    // Nothing above reached the detector, and the server still answers.
    let r = call(&s, with_img(&[])).await;
    assert_eq!(r.status, StatusCode::OK);
    assert_eq!(s.pool().escaped_panics(), 0);
}

/// A body over `--max-body-bytes` sent without a Content-Length: 413 once the limit is
/// crossed, and the server held at most about the limit (it stops reading there).
#[tokio::test]
async fn a_streamed_body_over_the_limit_is_cut_at_the_limit() {
    let s = state_with(test_config(), None).await;
    let limit = test_config().max_body_bytes;
    let sent = Arc::new(AtomicUsize::new(0));
    let sent2 = sent.clone();
    // 64 MiB offered in 64 KiB chunks, counted as the server pulls them.
    let stream = futures_util::stream::iter(0..1024).map(move |_| {
        sent2.fetch_add(64 << 10, Ordering::SeqCst);
        Ok::<_, std::io::Error>(bytes::Bytes::from(vec![b'x'; 64 << 10]))
    });
    let req = mp_request_body("/v1/detect", Body::from_stream(stream));
    let r = call(&s, req).await;
    assert_eq!(
        error_code(&r, StatusCode::PAYLOAD_TOO_LARGE),
        "body_too_large"
    );
    assert!(r.json()["error"]
        .as_str()
        .unwrap()
        .contains(&format!("--max-body-bytes = {limit} bytes")));
    let pulled = sent.load(Ordering::SeqCst);
    assert!(
        pulled <= limit + (64 << 10),
        "pulled {pulled} bytes for a limit of {limit}"
    );
}

// ---------------------------------------------------------------- bad model files

/// A valid boost cascade file (two stumps, two stages).
pub(crate) fn boost_file_bytes(name: &str) -> Vec<u8> {
    serde_json::to_vec_pretty(&serde_json::json!({
        "format_version": 1, "kind": "boost", "name": name, "class": "mug", "version": "t1",
        "window": {"width": 16, "height": 16},
        "scales": {"min": 1.0, "max": 2.0, "step": 1.5},
        "stride_fraction": 0.25,
        "stumps": [
            {"feature": 12, "threshold": 0.25, "polarity": 1, "alpha": 0.7},
            {"feature": 40, "threshold": -3.5, "polarity": -1, "alpha": 0.3}
        ],
        "stages": [{"end": 1, "threshold": -0.7}, {"end": 2, "threshold": 0.1}],
        "priors": {"size": null, "height": {"mu": 0.05, "sigma": 0.02}, "spread": null},
        "measure": {"inner_gamma": 0.8, "min_valid_fraction": 0.3}
    }))
    .unwrap()
}

fn edit(bytes: &[u8], f: impl FnOnce(&mut Value)) -> Vec<u8> {
    let mut v: Value = serde_json::from_slice(bytes).unwrap();
    f(&mut v);
    serde_json::to_vec_pretty(&v).unwrap()
}

/// Issue 7's bad model files: (file name, bytes, what the error must say besides the name).
fn bad_model_files() -> Vec<(&'static str, Vec<u8>, &'static str)> {
    let good = model_file_bytes("cube", "1");
    let boost = boost_file_bytes("cascade");
    let text = String::from_utf8(good.clone()).unwrap();
    assert!(text.contains("\"lambda\": 0.25"));
    vec![
        (
            "truncated.chamfer.json",
            good[..good.len() / 2].to_vec(),
            "invalid model JSON",
        ),
        (
            "version.chamfer.json",
            edit(&good, |v| v["format_version"] = 2.into()),
            "field `format_version`: must be 1 (got 2)",
        ),
        (
            "nan.chamfer.json",
            text.replace("\"lambda\": 0.25", "\"lambda\": NaN")
                .into_bytes(),
            "invalid model JSON",
        ),
        (
            "huge.chamfer.json",
            text.replace("\"lambda\": 0.25", "\"lambda\": 1e300")
                .into_bytes(),
            "field `params.lambda`: must be a finite number in [0, 1] (got inf)",
        ),
        (
            "noedgels.chamfer.json",
            edit(&good, |v| {
                v["templates"][0]["edgels"] = serde_json::json!([])
            }),
            "field `templates[0].edgels`: needs at least 3 edgels (got 0)",
        ),
        (
            "traversal.chamfer.json",
            edit(&good, |v| v["name"] = "../../etc/passwd".into()),
            "field `name`: must be 1-64 characters of [A-Za-z0-9_.-]",
        ),
        (
            "stage.boost.json",
            edit(&boost, |v| v["stages"][1]["end"] = 99.into()),
            "field `stages[1].end`: must be in 1..=2 (got 99)",
        ),
        (
            "feature.boost.json",
            edit(&boost, |v| v["stumps"][0]["feature"] = 999_999.into()),
            "field `stumps[0].feature`: must be in 0..=",
        ),
        (
            "nan.boost.json",
            edit(&boost, |v| v["stumps"][1]["threshold"] = "NaN".into()),
            "field `stumps[1].threshold`: must be a number",
        ),
        (
            "traversal.boost.json",
            edit(&boost, |v| v["name"] = "../cascade".into()),
            "field `name`: must be 1-64 characters of [A-Za-z0-9_.-]",
        ),
    ]
}

/// Each bad model file fails start-up with a message naming the file and the field; put in
/// place of a good file and reloaded, it is a 422 and the old registry stays.
#[tokio::test]
async fn bad_model_files_fail_startup_and_reload_keeps_the_old_models() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(
        dir.path().join("cube.chamfer.json"),
        model_file_bytes("cube", "1"),
    )
    .unwrap();
    std::fs::write(
        dir.path().join("cascade.boost.json"),
        boost_file_bytes("cascade"),
    )
    .unwrap();
    let cfg = ServerConfig {
        models: vec![dir.path().to_path_buf()],
        ..test_config()
    };
    let s = StateBuilder::new(cfg.clone()).build().unwrap();
    s.warm_up().await.unwrap();
    let good = s.registry();
    assert_eq!(good.models.len(), 2);
    let reload = || {
        Request::post("/v1/models/reload")
            .body(Body::empty())
            .unwrap()
    };
    for (file, bytes, needle) in bad_model_files() {
        let path = dir.path().join(file);
        std::fs::write(&path, &bytes).unwrap();
        // Start-up.
        let e = StateBuilder::new(cfg.clone())
            .build()
            .err()
            .unwrap_or_else(|| panic!("{file}: start-up must fail"))
            .to_string();
        assert!(e.contains(file) && e.contains(needle), "{file}: {e}");
        // Reload.
        let r = call(&s, reload()).await;
        assert_eq!(
            error_code(&r, StatusCode::UNPROCESSABLE_ENTITY),
            "reload_failed"
        );
        let msg = r.json()["error"].as_str().unwrap().to_string();
        assert!(msg.contains(file) && msg.contains(needle), "{file}: {msg}");
        assert!(
            Arc::ptr_eq(&good, &s.registry()),
            "{file}: old registry must stay"
        );
        std::fs::remove_file(&path).unwrap();
    }
    // The good files still reload.
    assert_eq!(call(&s, reload()).await.status, StatusCode::OK);
}

/// The real binary refuses to start on a bad model file, naming it, with a non-zero exit.
#[test]
fn the_binary_names_the_bad_model_file_and_exits_non_zero() {
    let dir = tempfile::tempdir().unwrap();
    let (file, bytes, needle) = bad_model_files().swap_remove(6);
    std::fs::write(dir.path().join(file), bytes).unwrap();
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_depthprior"))
        .args(["serve", "--addr", "127.0.0.1:0", "--models"])
        .arg(dir.path())
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(
        err.contains("start-up failed") && err.contains(file) && err.contains(needle),
        "{err}"
    );
}

// ---------------------------------------------------------------- no file outside --models

/// Model names come only from loaded files and are looked up in the registry, never used as
/// paths: traversal attempts in the path or the params are plain "no such model" answers.
#[tokio::test]
async fn model_names_cannot_reach_the_file_system() {
    let s = state_with(test_config(), None).await;
    for path in [
        "/v1/models/..%2F..%2Fetc%2Fpasswd",
        "/v1/models/%2Fetc%2Fpasswd",
        "/v1/models/..",
    ] {
        let r = call(&s, get(path)).await;
        assert_eq!(
            error_code(&r, StatusCode::NOT_FOUND),
            "model_not_found",
            "{path}"
        );
        assert!(!String::from_utf8_lossy(&r.body).contains("root:"));
    }
    // Not a single segment: no route at all.
    let r = call(&s, get("/v1/models/../../etc/passwd")).await;
    assert_eq!(error_code(&r, StatusCode::NOT_FOUND), "not_found");
}

// ---------------------------------------------------------------- headers

/// `X-Content-Type-Options: nosniff` on every kind of answer: JSON, PNG, text, HTML, and
/// errors made by us, by axum (405) and by the auth layer (401).
#[tokio::test]
async fn every_response_says_nosniff() {
    let s = state_with(test_config(), Some(crate::server::fixed_detector())).await;
    let img = gray_png(40, 30);
    let detect = || mp_request("/v1/detect", multipart(&[("image", Some("a.png"), &img)]));
    let mut png = mp_request(
        "/v1/detect?annotate=true",
        multipart(&[("image", Some("a.png"), &img)]),
    );
    png.headers_mut()
        .insert(header::ACCEPT, "image/png".parse().unwrap());
    let reqs: Vec<(&str, Request<Body>)> = vec![
        ("detect", detect()),
        ("overlay png", png),
        ("models", get("/v1/models")),
        ("metrics", get("/metrics")),
        ("openapi", get("/openapi.json")),
        ("swagger", get("/docs/")),
        ("live", get("/health/live")),
        ("404", get("/nope")),
        (
            "405",
            Request::delete("/v1/models").body(Body::empty()).unwrap(),
        ),
        (
            "400",
            mp_request("/v1/detect", multipart(&[("fx", None, b"1")])),
        ),
        (
            "415",
            Request::post("/v1/detect")
                .header(header::CONTENT_TYPE, "text/plain")
                .body(Body::from("x"))
                .unwrap(),
        ),
    ];
    for (what, req) in reqs {
        let r = call(&s, req).await;
        assert_eq!(
            r.headers
                .get("x-content-type-options")
                .map(|v| v.to_str().unwrap()),
            Some("nosniff"),
            "{what} ({})",
            r.status
        );
    }
    let s = StateBuilder::new(test_config())
        .registry(registry())
        .api_keys(depthprior::server::state::ApiKeys::new(["k"]))
        .build()
        .unwrap();
    s.warm_up().await.unwrap();
    let r = call(&s, get("/v1/models")).await;
    assert_eq!(r.status, StatusCode::UNAUTHORIZED);
    assert_eq!(r.headers["x-content-type-options"], "nosniff");
}

// ---------------------------------------------------------------- clients that go away

/// A detector that runs up to 20 s, checking the deadline / cancellation every 5 ms like the
/// real search does between jobs, and records whether it was stopped by a cancellation. The
/// warm-up frame (64 × 48) returns at once.
fn cancellable_detector(started: Arc<AtomicUsize>, cancelled: Arc<AtomicBool>) -> DetectFn {
    Arc::new(move |_: &Registry, _: &[usize], frame, params| {
        if frame.gray.width == 64 {
            return Ok(empty_output());
        }
        started.fetch_add(1, Ordering::SeqCst);
        let start = Instant::now();
        while start.elapsed() < Duration::from_secs(20) {
            if let Err(e) = check_deadline(params, start) {
                if matches!(e, DetectError::Cancelled { .. }) {
                    cancelled.store(true, Ordering::SeqCst);
                }
                return Err(e);
            }
            std::thread::sleep(Duration::from_millis(5));
        }
        Ok(empty_output())
    })
}

fn head(len: usize) -> String {
    format!(
        "POST /v1/detect HTTP/1.1\r\nHost: x\r\nConnection: close\r\nContent-Type: multipart/form-data; boundary={BOUNDARY}\r\nContent-Length: {len}\r\n\r\n"
    )
}

async fn until(what: &str, mut f: impl FnMut() -> bool) {
    let t = Instant::now();
    while !f() {
        assert!(t.elapsed() < Duration::from_secs(10), "hang: {what}");
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
}

/// A client that closes its socket while its detection runs: the detection stops at its
/// next check (cooperative cancellation, not the 30 s deadline), every gauge returns to 0
/// and every slot is free.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn client_gone_mid_detection_stops_the_work() {
    let (started, cancelled) = (
        Arc::new(AtomicUsize::new(0)),
        Arc::new(AtomicBool::new(false)),
    );
    let cfg = ServerConfig {
        request_timeout: Duration::from_secs(30),
        ..test_config()
    };
    let max_inflight = cfg.max_inflight;
    let s = state_with(
        cfg,
        Some(cancellable_detector(started.clone(), cancelled.clone())),
    )
    .await;
    let (addr, stop, h) = spawn_server(s.clone()).await;
    let body = multipart(&[("image", Some("a.png"), &gray_png(40, 30))]);
    let mut sock = std::net::TcpStream::connect(addr).unwrap();
    sock.write_all(head(body.len()).as_bytes()).unwrap();
    sock.write_all(&body).unwrap();
    wait_busy(&s).await;
    // The compute gauge rises just before the worker calls the detector: wait for the call.
    until("the detection did not start", || {
        started.load(Ordering::SeqCst) == 1
    })
    .await;
    drop(sock);
    until("the detection was not cancelled", || {
        cancelled.load(Ordering::SeqCst)
    })
    .await;
    let m = s.metrics();
    until("gauges did not return to 0", || {
        m.in_flight.get() == 0 && m.compute.get() == 0 && m.uploads.get() == 0
    })
    .await;
    assert_eq!(s.compute_slots_free(), max_inflight);
    assert_eq!(m.cancelled.load(Ordering::SeqCst), 1);
    stop_server(stop, h).await;
}

/// A client that closes its socket half-way through its upload: nothing is decoded or
/// detected for it, and the gauges return to 0.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn client_gone_mid_upload_does_no_work_and_frees_its_slot() {
    let (started, cancelled) = (
        Arc::new(AtomicUsize::new(0)),
        Arc::new(AtomicBool::new(false)),
    );
    let s = state_with(
        test_config(),
        Some(cancellable_detector(started.clone(), cancelled)),
    )
    .await;
    let (addr, stop, h) = spawn_server(s.clone()).await;
    let body = multipart(&[("image", Some("a.png"), &gray_png(40, 30))]);
    let mut sock = std::net::TcpStream::connect(addr).unwrap();
    sock.write_all(head(body.len() + 50_000).as_bytes())
        .unwrap();
    sock.write_all(&body).unwrap();
    let m = s.metrics();
    until("the upload did not start", || m.uploads.get() == 1).await;
    drop(sock);
    until("gauges did not return to 0", || {
        m.in_flight.get() == 0 && m.uploads.get() == 0 && m.compute.get() == 0
    })
    .await;
    assert_eq!(
        started.load(Ordering::SeqCst),
        0,
        "no detection for a gone client"
    );
    assert_eq!(m.decode.count(), 0, "nothing decoded for a gone client");
    assert_eq!(s.compute_slots_free(), test_config().max_inflight);
    stop_server(stop, h).await;
}

/// Slow-loris over a real socket: a body sent one byte every 10 ms is cut off by the body
/// deadline (408) and never holds a compute slot while it trickles in.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn slow_loris_is_cut_off_without_a_compute_slot() {
    let cfg = ServerConfig {
        body_timeout: Duration::from_millis(300),
        ..test_config()
    };
    let max_inflight = cfg.max_inflight;
    let s = state_with(cfg, Some(crate::server::fixed_detector())).await;
    let (addr, stop, h) = spawn_server(s.clone()).await;
    let body = multipart(&[("image", Some("a.png"), &gray_png(40, 30))]);
    let mut sock = std::net::TcpStream::connect(addr).unwrap();
    sock.set_read_timeout(Some(Duration::from_secs(10)))
        .unwrap();
    sock.write_all(head(body.len()).as_bytes()).unwrap();
    let mut writer = sock.try_clone().unwrap();
    let done = Arc::new(AtomicBool::new(false));
    let done2 = done.clone();
    let trickle = std::thread::spawn(move || {
        let mut sent = 0;
        for b in body {
            if done2.load(Ordering::SeqCst) || writer.write_all(&[b]).is_err() {
                break;
            }
            sent += 1;
            std::thread::sleep(Duration::from_millis(10));
        }
        sent
    });
    let reader = tokio::task::spawn_blocking(move || {
        let mut buf = Vec::new();
        let _ = sock.read_to_end(&mut buf);
        buf
    });
    let m = s.metrics();
    until("the upload did not start", || m.uploads.get() == 1).await;
    let mut samples = 0;
    while !reader.is_finished() {
        assert_eq!(m.compute.get(), 0, "a trickling body holds a compute slot");
        assert_eq!(s.compute_slots_free(), max_inflight);
        samples += 1;
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
    let buf = tokio::time::timeout(Duration::from_secs(15), reader)
        .await
        .expect("hang: no answer to the slow client")
        .unwrap();
    done.store(true, Ordering::SeqCst);
    let sent = trickle.join().unwrap();
    let (status, _, body) = crate::server::parse_response(&buf).unwrap();
    assert_eq!(status, 408, "{}", String::from_utf8_lossy(&body));
    let v: Value = serde_json::from_slice(&body).unwrap();
    assert_eq!(v["code"], "body_timeout");
    assert!(v["error"].as_str().unwrap().contains("within 300 ms"));
    assert!(
        samples > 0 && sent > 0,
        "samples {samples}, bytes sent {sent}"
    );
    until("gauges did not return to 0", || {
        m.in_flight.get() == 0 && m.uploads.get() == 0
    })
    .await;
    stop_server(stop, h).await;
}

// ---------------------------------------------------------------- the real binary

/// `depthprior serve` on 127.0.0.1:0 with JSON logs (on stdout); collected line by line.
struct Served {
    child: std::process::Child,
    addr: std::net::SocketAddr,
    log: Arc<std::sync::Mutex<String>>,
    reader: std::thread::JoinHandle<()>,
}

fn fixture_models() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/data/models")
}

fn serve_binary(args: &[&str], envs: &[(&str, &str)]) -> Served {
    use std::io::BufRead;
    let mut cmd = std::process::Command::new(env!("CARGO_BIN_EXE_depthprior"));
    cmd.args([
        "serve",
        "--addr",
        "127.0.0.1:0",
        "--log-format",
        "json",
        "--models",
    ])
    .arg(fixture_models())
    .args(args)
    .env_remove("DEPTHPRIOR_LOG")
    .stdout(std::process::Stdio::piped())
    .stderr(std::process::Stdio::null());
    for (k, v) in envs {
        cmd.env(k, v);
    }
    let mut child = cmd.spawn().unwrap();
    let stdout = child.stdout.take().unwrap();
    let log = Arc::new(std::sync::Mutex::new(String::new()));
    let (tx, rx) = std::sync::mpsc::channel::<std::net::SocketAddr>();
    let log2 = log.clone();
    let reader = std::thread::spawn(move || {
        for line in std::io::BufReader::new(stdout).lines() {
            let Ok(line) = line else { break };
            if let Ok(v) = serde_json::from_str::<Value>(&line) {
                if v["fields"]["message"] == "listening" {
                    if let Some(a) = v["fields"]["addr"].as_str().and_then(|a| a.parse().ok()) {
                        let _ = tx.send(a);
                    }
                }
            }
            let mut l = log2.lock().unwrap();
            l.push_str(&line);
            l.push('\n');
        }
    });
    let addr = rx
        .recv_timeout(Duration::from_secs(30))
        .unwrap_or_else(|_| panic!("hang: no `listening` line: {}", log.lock().unwrap()));
    Served {
        child,
        addr,
        log,
        reader,
    }
}

impl Served {
    fn sigterm(&self) {
        let st = std::process::Command::new("kill")
            .args(["-TERM", &self.child.id().to_string()])
            .status()
            .unwrap();
        assert!(st.success());
    }

    /// Wait for the exit (hang guard 30 s); return the exit status and the whole log.
    fn wait(mut self) -> (std::process::ExitStatus, String) {
        let t = Instant::now();
        let status = loop {
            if let Some(s) = self.child.try_wait().unwrap() {
                break s;
            }
            if t.elapsed() > Duration::from_secs(30) {
                let _ = self.child.kill();
                panic!("hang: the server did not exit after SIGTERM");
            }
            std::thread::sleep(Duration::from_millis(20));
        };
        self.reader.join().unwrap();
        let log = self.log.lock().unwrap().clone();
        (status, log)
    }
}

/// One request over a fresh connection. `Err(true)`: connection refused; `Err(false)`: the
/// connection was taken but closed before any byte of an answer.
#[derive(Debug, Clone, PartialEq)]
enum Outcome {
    Complete(u16),
    Refused,
    ClosedBeforeAnswer,
    Partial(String),
}

fn raw_request(addr: std::net::SocketAddr, req: &[u8]) -> Outcome {
    let mut s = match std::net::TcpStream::connect(addr) {
        Ok(s) => s,
        Err(_) => return Outcome::Refused,
    };
    s.set_read_timeout(Some(Duration::from_secs(20))).unwrap();
    let wrote = s.write_all(req);
    let mut buf = Vec::new();
    let read = s.read_to_end(&mut buf);
    if buf.is_empty() {
        return Outcome::ClosedBeforeAnswer;
    }
    match crate::server::parse_response(&buf) {
        Ok((st, _, _)) => Outcome::Complete(st),
        Err(e) => Outcome::Partial(format!("{e} (write {wrote:?}, read {read:?})")),
    }
}

fn request_bytes(method: &str, path: &str, headers: &[(&str, &str)], body: &[u8]) -> Vec<u8> {
    let mut r = format!(
        "{method} {path} HTTP/1.1\r\nHost: x\r\nConnection: close\r\nContent-Length: {}\r\n",
        body.len()
    );
    for (k, v) in headers {
        r.push_str(&format!("{k}: {v}\r\n"));
    }
    r.push_str("\r\n");
    let mut b = r.into_bytes();
    b.extend_from_slice(body);
    b
}

/// SIGTERM while 4 clients send real detections back to back, and a probe polls readiness:
/// every request gets a complete answer unless its connection is refused (or closed unanswered
/// before its request was read), and that happens only after readiness was seen false.
/// Requests in flight at the signal finish with 200, and the process exits 0.
#[test]
fn sigterm_under_load_answers_every_accepted_request() {
    let srv = serve_binary(
        &[
            "--workers",
            "2",
            "--drain-delay-ms",
            "400",
            "--queue-wait-ms",
            "5000",
        ],
        &[],
    );
    let addr = srv.addr;
    let mp = format!("multipart/form-data; boundary={BOUNDARY}");
    let detect = Arc::new(request_bytes(
        "POST",
        "/v1/detect",
        &[("Content-Type", &mp)],
        &multipart(&[("image", Some("a.png"), &gray_png(160, 120))]),
    ));
    let t0 = Instant::now();
    let stop = Arc::new(AtomicBool::new(false));
    type Log = Vec<(Duration, Duration, Outcome)>;
    let mut clients = Vec::new();
    for _ in 0..4 {
        let (detect, stop) = (detect.clone(), stop.clone());
        clients.push(std::thread::spawn(move || {
            let mut log: Log = Vec::new();
            while !stop.load(Ordering::SeqCst) && t0.elapsed() < Duration::from_secs(40) {
                let a = t0.elapsed();
                let o = raw_request(addr, &detect);
                let refused = o == Outcome::Refused;
                log.push((a, t0.elapsed(), o));
                if refused {
                    break;
                }
            }
            log
        }));
    }
    let probe = {
        let stop = stop.clone();
        std::thread::spawn(move || {
            let ready = request_bytes("GET", "/health/ready", &[], b"");
            let mut log: Log = Vec::new();
            while !stop.load(Ordering::SeqCst) && t0.elapsed() < Duration::from_secs(40) {
                let a = t0.elapsed();
                let o = raw_request(addr, &ready);
                let end = matches!(o, Outcome::Refused);
                log.push((a, t0.elapsed(), o));
                if end {
                    break;
                }
                std::thread::sleep(Duration::from_millis(5));
            }
            log
        })
    };
    // Let some detections complete, then signal.
    std::thread::sleep(Duration::from_millis(1500));
    let kill_at = t0.elapsed();
    srv.sigterm();
    let (status, log) = srv.wait();
    stop.store(true, Ordering::SeqCst);
    let probe = probe.join().unwrap();
    let reqs: Log = clients
        .into_iter()
        .flat_map(|c| c.join().unwrap())
        .collect();
    assert!(status.success(), "exit {status:?}\n{log}");

    // When the probe had seen readiness false: the end of its first 503.
    let not_ready_at = probe
        .iter()
        .find(|(_, _, o)| *o == Outcome::Complete(503))
        .map(|(_, e, _)| *e)
        .expect("readiness never seen false");
    assert!(not_ready_at >= kill_at);
    let mut counts = std::collections::BTreeMap::<String, usize>::new();
    for (start, end, o) in reqs.iter().chain(&probe) {
        *counts.entry(format!("{o:?}")).or_default() += 1;
        match o {
            Outcome::Complete(200) => {}
            Outcome::Complete(503) if *end >= kill_at => {}
            Outcome::Refused | Outcome::ClosedBeforeAnswer => assert!(
                *start >= not_ready_at,
                "{o:?} at {start:?}, before readiness turned false at {not_ready_at:?}"
            ),
            other => panic!("{other:?} at {start:?}..{end:?} (SIGTERM at {kill_at:?})"),
        }
    }
    let across = reqs
        .iter()
        .filter(|(a, e, o)| *a < kill_at && *e > kill_at && *o == Outcome::Complete(200))
        .count();
    let during_drain = reqs
        .iter()
        .filter(|(a, _, o)| *a >= not_ready_at && *o == Outcome::Complete(200))
        .count();
    eprintln!(
        "sigterm: {counts:?}; {across} in flight at SIGTERM; {during_drain} served while draining"
    );
    assert!(
        across >= 1,
        "no request was in flight at SIGTERM: {counts:?}"
    );
    assert!(
        during_drain >= 1,
        "nothing served after readiness turned false: {counts:?}"
    );
}

/// With a key file, a missing or wrong key is a 401 and a right one passes, by every carrier
/// (Bearer, X-API-Key, ?api_key=, DeepStack form field); at trace level the log never holds
/// either key.
#[test]
fn api_keys_are_checked_and_never_logged() {
    let dir = tempfile::tempdir().unwrap();
    let key = "k3y-SECRET-a1b2c3d4";
    let wrong = "wr0ng-GUESS-z9y8x7";
    let keys = dir.path().join("keys");
    std::fs::write(&keys, format!("# test key\n{key}\n")).unwrap();
    let srv = serve_binary(
        &["--api-keys", keys.to_str().unwrap()],
        &[("DEPTHPRIOR_LOG", "trace")],
    );
    let mp = format!("multipart/form-data; boundary={BOUNDARY}");
    let img = gray_png(40, 30);
    let mut expected = Vec::new();
    for (k, want) in [(key, 200u16), (wrong, 401)] {
        let bearer = format!("Bearer {k}");
        expected.push((
            request_bytes("GET", "/v1/models", &[("Authorization", &bearer)], b""),
            want,
        ));
        expected.push((
            request_bytes("GET", "/v1/models", &[("X-API-Key", k)], b""),
            want,
        ));
        expected.push((
            request_bytes("GET", &format!("/v1/models?api_key={k}"), &[], b""),
            want,
        ));
        let form = multipart(&[
            ("image", Some("a.png"), &img),
            ("api_key", None, k.as_bytes()),
        ]);
        expected.push((
            request_bytes(
                "POST",
                "/v1/vision/detection",
                &[("Content-Type", &mp)],
                &form,
            ),
            want,
        ));
    }
    expected.push((request_bytes("GET", "/v1/models", &[], b""), 401));
    for (req, want) in &expected {
        assert_eq!(
            raw_request(srv.addr, req),
            Outcome::Complete(*want),
            "{}",
            String::from_utf8_lossy(&req[..80.min(req.len())])
        );
    }
    srv.sigterm();
    let (status, log) = srv.wait();
    assert!(status.success());
    assert!(
        log.matches("request done").count() >= expected.len(),
        "the log was not captured:\n{log}"
    );
    assert!(!log.contains(key), "the API key is in the log");
    assert!(
        !log.contains(wrong),
        "a presented (wrong) key is in the log"
    );
    assert!(
        !log.contains(&key[4..12]),
        "part of the API key is in the log"
    );
}
