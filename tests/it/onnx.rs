//! The `onnx` family end to end: the project's tiny detector (`onnx::tiny`, committed as
//! `tests/data/onnx/tiny-yolov8.onnx`), its decoded boxes pinned, its model file loaded
//! from a model directory, the bad inputs of issue 29 each refused with the file or field,
//! and the `onnx-model` command. YOLOX-Nano (`../shared/models-extern/yolox_nano.onnx`) is
//! used when present, skipped with a message when not.

use std::path::{Path, PathBuf};

use depthprior::detect::{detect, DetectError, DetectParams};
use depthprior::geometry::Camera;
use depthprior::model::onnx_file::{self, OnnxFileSpec};
use depthprior::model::{sha256_hex, ModelError, Registry};
use depthprior::onnx::decode::{InputSize, Layout};
use depthprior::onnx::{tiny, NetSettings, Network};
use depthprior::raster::{Frame, Gray};

const TINY: &str = "tests/data/onnx/tiny-yolov8.onnx";

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn temp_dir(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("dp-onnx-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// A `w × h` RGB frame, dark grey, with a `colour` rectangle `[x0, x1) × [y0, y1)`.
fn frame(w: usize, h: usize, rect: [usize; 4], colour: [u8; 3]) -> Frame {
    let mut img = image::RgbImage::from_pixel(w as u32, h as u32, image::Rgb([30, 30, 30]));
    for y in rect[1]..rect[3] {
        for x in rect[0]..rect[2] {
            img.put_pixel(x as u32, y as u32, image::Rgb(colour));
        }
    }
    Frame::new(Gray::from_rgb(&img), None, Camera::kinect_default(w, h))
        .unwrap()
        .with_color(img)
}

fn tiny_net(wanted: Vec<usize>) -> Network {
    let s = NetSettings {
        min_score: 0.05,
        nms_iou: 0.65,
        wanted,
    };
    Network::from_bytes(
        &tiny::model_bytes(),
        Layout::Yolov8,
        InputSize::square(tiny::INPUT),
        s,
    )
    .expect("tiny loads")
}

/// Write the tiny detector and its model file (`class_map`) into `dir`.
fn write_tiny_model(dir: &Path, class_map: &[(&str, &str)]) -> PathBuf {
    let onnx = dir.join("tiny.onnx");
    let bytes = tiny::model_bytes();
    std::fs::write(&onnx, &bytes).unwrap();
    let spec = OnnxFileSpec {
        name: "tiny".into(),
        version: "test".into(),
        onnx: "tiny.onnx".into(),
        sha256: sha256_hex(&bytes),
        layout: Layout::Yolov8,
        input: InputSize::square(tiny::INPUT),
        class_map: class_map
            .iter()
            .map(|(a, b)| (a.to_string(), b.to_string()))
            .collect(),
        min_score: 0.05,
        nms_iou: 0.65,
    };
    let f = dir.join("tiny.onnx.json");
    std::fs::write(&f, spec.to_json().to_string()).unwrap();
    f
}

/// A 64 × 64 PNG with a white square at (16, 16)–(32, 32), which the tiny detector finds.
fn white_square_png() -> Vec<u8> {
    let img = frame(64, 64, [16, 16, 32, 32], [255, 255, 255]);
    let mut png = Vec::new();
    img.color
        .as_ref()
        .unwrap()
        .write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png)
        .unwrap();
    png
}

fn invalid_field(e: ModelError) -> (String, String, String) {
    match e {
        ModelError::Invalid {
            file,
            field,
            message,
        } => (file, field, message),
        other => panic!("not an Invalid error: {other:?}"),
    }
}

#[test]
fn the_committed_tiny_detector_is_the_generators_output() {
    let path = root().join(TINY);
    let bytes = tiny::model_bytes();
    if std::env::var_os("DEPTHPRIOR_UPDATE_GOLDEN").is_some() {
        std::fs::create_dir_all(path.parent().unwrap()).unwrap();
        std::fs::write(&path, &bytes).unwrap();
    }
    let committed = std::fs::read(&path).expect("tests/data/onnx/tiny-yolov8.onnx");
    assert!(
        committed == bytes,
        "{TINY} differs from onnx::tiny::model_bytes(): regenerate with DEPTHPRIOR_UPDATE_GOLDEN=1"
    );
    let net = tiny_net(vec![0, 1]);
    assert_eq!(
        (net.classes, net.names.clone()),
        (2, vec!["bright".to_string(), "red".to_string()])
    );
}

/// Golden: a white square on a 128×96 frame (letterboxed by ½ with 8 rows of padding above
/// and below) exactly covers one stride-16 cell and four stride-8 cells of the input; a red
/// square elsewhere is `red`, not `bright`. The boxes come back in frame pixels.
#[test]
fn the_tiny_detector_finds_bright_and_red_squares_golden() {
    let net = tiny_net(vec![0, 1]);
    let mut img = image::RgbImage::from_pixel(128, 96, image::Rgb([30, 30, 30]));
    for y in 16..48 {
        for x in 32..64 {
            img.put_pixel(x, y, image::Rgb([255, 255, 255]));
        }
    }
    for y in 48..80 {
        for x in 96..128 {
            img.put_pixel(x, y, image::Rgb([255, 0, 0]));
        }
    }
    let boxes = net.detect_rgb(img.as_raw(), 128, 96).unwrap();
    let got: Vec<(usize, [i32; 4], i32)> = boxes
        .iter()
        .map(|b| {
            (
                b.class,
                [b.bbox.x0, b.bbox.y0, b.bbox.x1, b.bbox.y1].map(|v| v.round() as i32),
                (b.score * 1e4).round() as i32,
            )
        })
        .collect();
    // σ(12·½) = 0.9975 where a cell is all white (bright) or all red (red); the red square
    // is bright at σ(12·(⅓ − ½)) = 0.1192; the stride-32 cell a quarter white, 0.2783; the
    // padding rows (114/255) 0.0684; the dark ground (30/255) below the 0.05 floor.
    let want: Vec<(usize, [i32; 4], i32)> = vec![
        (0, [0, 0, 32, 16], 684),
        (0, [0, 0, 64, 48], 2783),
        (0, [0, 80, 32, 96], 684),
        (0, [32, 0, 64, 16], 684),
        (0, [32, 16, 48, 32], 9975),
        (0, [32, 16, 64, 48], 9975),
        (0, [32, 32, 48, 48], 9975),
        (0, [32, 80, 64, 96], 684),
        (0, [48, 16, 64, 32], 9975),
        (0, [48, 32, 64, 48], 9975),
        (0, [64, 0, 96, 16], 684),
        (0, [64, 80, 96, 96], 684),
        (0, [96, 0, 128, 16], 684),
        (0, [96, 48, 112, 64], 1192),
        (0, [96, 48, 128, 80], 1192),
        (0, [96, 64, 112, 80], 1192),
        (0, [96, 80, 128, 96], 684),
        (0, [112, 48, 128, 64], 1192),
        (0, [112, 64, 128, 80], 1192),
        (1, [96, 48, 112, 64], 9975),
        (1, [96, 48, 128, 80], 9975),
        (1, [96, 64, 112, 80], 9975),
        (1, [112, 48, 128, 64], 9975),
        (1, [112, 64, 128, 80], 9975),
    ];
    let mut got_sorted = got.clone();
    got_sorted.sort();
    let mut want_sorted = want.clone();
    want_sorted.sort();
    assert_eq!(got_sorted, want_sorted, "{got:?}");
}

#[test]
fn a_model_directory_loads_one_model_per_mapped_class_and_detects() {
    let dir = temp_dir("dir");
    write_tiny_model(&dir, &[("bright", "mug"), ("1", "can")]);
    let reg = Registry::load_paths(std::slice::from_ref(&dir)).expect("loads");
    let names: Vec<&str> = reg.models.iter().map(|m| m.name.as_str()).collect();
    assert_eq!(names, vec!["tiny-can", "tiny-mug"]);
    assert!(reg.models.iter().all(|m| m.body.kind() == "onnx"));
    let f = frame(64, 64, [16, 16, 32, 32], [255, 255, 255]);
    let out = detect(&reg, &[], &f, &DetectParams::default()).expect("detects");
    assert!(!out.detections.is_empty());
    assert!(out
        .detections
        .iter()
        .all(|d| d.class == "mug" && d.model == "tiny-mug"));
    let best = &out.detections[0];
    assert!(
        best.score > 0.99 && best.template == "onnx:bright",
        "{best:?}"
    );
    assert!(out.timing.image_ms > 0.0);
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn bad_onnx_inputs_are_refused_with_the_file_and_field() {
    let dir = temp_dir("bad");
    let model_file = write_tiny_model(&dir, &[("bright", "mug")]);
    let load = || Registry::load_paths(std::slice::from_ref(&model_file));
    let text = std::fs::read_to_string(&model_file).unwrap();
    let with = |k: &str, v: serde_json::Value| {
        let mut j: serde_json::Value = serde_json::from_str(&text).unwrap();
        j[k] = v;
        std::fs::write(&model_file, j.to_string()).unwrap();
    };
    let file = model_file.display().to_string();

    // Wrong layout: the tiny YOLOv8 export read as YOLOX.
    with("layout", "yolox".into());
    let (f, field, msg) = invalid_field(load().unwrap_err());
    assert_eq!((f.as_str(), field.as_str()), (file.as_str(), "onnx"));
    assert!(
        msg.contains("yolox layout needs an output of shape") && msg.contains("tiny.onnx"),
        "{msg}"
    );
    with("layout", "yolov8".into());

    // Not a detector: a network whose output is its two score rows only.
    let mut proto = tiny::model();
    let g = proto.graph.as_mut().unwrap();
    g.output[0].name = "scores".into();
    g.output[0].r#type = None;
    let scores = prost::Message::encode_to_vec(&proto);
    std::fs::write(dir.join("tiny.onnx"), &scores).unwrap();
    with("sha256", sha256_hex(&scores).into());
    let (_, field, msg) = invalid_field(load().unwrap_err());
    assert_eq!(field, "onnx");
    assert!(
        msg.contains("[1, 4 + classes, 84]") && msg.contains("[1, 2, 84]"),
        "{msg}"
    );

    // Truncated, with the sha256 of the truncated bytes: the parse fails.
    let full = tiny::model_bytes();
    let cut = &full[..full.len() / 2];
    std::fs::write(dir.join("tiny.onnx"), cut).unwrap();
    with("sha256", sha256_hex(cut).into());
    let (_, field, msg) = invalid_field(load().unwrap_err());
    assert_eq!(field, "onnx");
    assert!(msg.contains("tiny.onnx"), "{msg}");

    // Truncated (or changed) under the original sha256: the checksum fails first.
    with("sha256", sha256_hex(&full).into());
    let (_, field, msg) = invalid_field(load().unwrap_err());
    assert_eq!(field, "sha256");
    assert!(
        msg.contains("tiny.onnx") && msg.contains(&sha256_hex(cut)),
        "{msg}"
    );

    // A class map naming an image class the model does not have.
    std::fs::write(dir.join("tiny.onnx"), &full).unwrap();
    with("class_map", serde_json::json!({"cup": "mug"}));
    let (_, field, msg) = invalid_field(load().unwrap_err());
    assert_eq!(field, "class_map.cup");
    assert!(msg.contains("bright, red"), "{msg}");
    with("class_map", serde_json::json!({"7": "mug"}));
    let (_, field, msg) = invalid_field(load().unwrap_err());
    assert_eq!(field, "class_map.7");
    assert!(msg.contains("2 classes"), "{msg}");

    // An input height that is not a number of pixels, or not a multiple of 32.
    with("class_map", serde_json::json!({"bright": "mug"}));
    with("input_height", "tall".into());
    let (_, field, msg) = invalid_field(load().unwrap_err());
    assert_eq!(field, "input_height");
    assert!(msg.contains("positive integer"), "{msg}");
    with("input_height", 40.into());
    let (_, field, msg) = invalid_field(load().unwrap_err());
    assert_eq!(field, "onnx");
    assert!(
        msg.contains("multiple of 32") && msg.contains("64x40"),
        "{msg}"
    );
    with("input_height", 64.into());
    assert!(
        load().is_ok(),
        "an input_height equal to input is the square"
    );

    // A missing ONNX file.
    std::fs::remove_file(dir.join("tiny.onnx")).unwrap();
    let (_, field, msg) = invalid_field(load().unwrap_err());
    assert_eq!(field, "onnx");
    assert!(msg.contains("cannot read"), "{msg}");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_one_pixel_image_is_a_clear_error_not_a_panic() {
    let dir = temp_dir("1px");
    let model_file = write_tiny_model(&dir, &[("bright", "mug")]);
    let reg = Registry::load_paths(&[model_file]).unwrap();
    let f = frame(1, 1, [0, 0, 1, 1], [255, 255, 255]);
    let e = detect(&reg, &[], &f, &DetectParams::default()).unwrap_err();
    assert!(
        matches!(
            e,
            DetectError::ImageTooSmall {
                width: 1,
                height: 1,
                ..
            }
        ),
        "{e:?}"
    );
    assert!(e.to_string().starts_with("image: 1x1"), "{e}");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn the_onnx_model_command_writes_a_file_that_loads() {
    let dir = temp_dir("cli");
    let onnx = dir.join("nets/tiny.onnx");
    std::fs::create_dir_all(onnx.parent().unwrap()).unwrap();
    std::fs::write(&onnx, tiny::model_bytes()).unwrap();
    let out = dir.join("models/tiny.onnx.json");
    let run = |class_map: &str, layout: &str| {
        std::process::Command::new(env!("CARGO_BIN_EXE_depthprior"))
            .args(["onnx-model", "--onnx"])
            .arg(&onnx)
            .args([
                "--layout",
                layout,
                "--input",
                "64",
                "--class-map",
                class_map,
                "--out",
            ])
            .arg(&out)
            .output()
            .unwrap()
    };
    let ok = run("bright=mug,red=can", "yolov8");
    assert!(
        ok.status.success(),
        "{}",
        String::from_utf8_lossy(&ok.stderr)
    );
    let doc: serde_json::Value = serde_json::from_slice(&std::fs::read(&out).unwrap()).unwrap();
    assert_eq!(doc["onnx"], "../nets/tiny.onnx");
    assert_eq!(doc["sha256"], sha256_hex(&tiny::model_bytes()));
    assert_eq!(doc["class_map"]["bright"], "mug");
    let reg = Registry::load_paths(&[dir.join("models")]).unwrap();
    assert_eq!(reg.models.len(), 2);
    // A wrong class map or layout fails and writes nothing new.
    std::fs::remove_file(&out).unwrap();
    for (map, layout, needle) in [
        ("cup=mug", "yolov8", "class_map.cup"),
        ("bright=mug", "yolox", "yolox layout"),
    ] {
        let bad = run(map, layout);
        assert_eq!(bad.status.code(), Some(2));
        let err = String::from_utf8_lossy(&bad.stderr);
        assert!(
            err.contains(needle) && err.contains("tiny.onnx.json"),
            "{err}"
        );
        assert!(!out.exists());
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

/// YOLOX-Nano from `../shared/models-extern` (measuring only; skipped when absent): it loads
/// with the COCO names, and finds a cup or bowl on a mosd-learn frame of the cylindric subset,
/// both at its export's 416 square and at the 416 × 320 rectangle of a 4:3 frame (whose
/// shapes tract re-derives from the input), and the two find the same objects.
#[test]
fn yolox_nano_loads_and_sees_a_table_top_when_present() {
    let onnx = root().join("../shared/models-extern/yolox_nano.onnx");
    if !onnx.is_file() {
        eprintln!("skipped: {} is absent", onnx.display());
        return;
    }
    let dir = temp_dir("yolox");
    let bytes = std::fs::read(&onnx).unwrap();
    let registry = |input: InputSize| {
        let spec = OnnxFileSpec {
            name: "yolox".into(),
            version: String::new(),
            onnx: onnx.display().to_string(),
            sha256: sha256_hex(&bytes),
            layout: Layout::Yolox,
            input,
            class_map: vec![("cup".into(), "mug".into()), ("bowl".into(), "bowl".into())],
            min_score: 0.05,
            nms_iou: 0.65,
        };
        let f = dir.join("yolox.onnx.json");
        std::fs::write(&f, spec.to_json().to_string()).unwrap();
        let models = onnx_file::load(&f, &std::fs::read(&f).unwrap()).expect("yolox loads");
        assert_eq!(models.len(), 2);
        Registry::from_models(models).unwrap()
    };
    let square = registry(InputSize::square(416));
    let rect = registry(InputSize::parse("416x320").unwrap());
    let data = root().join("../shared/data/mosd-learn");
    if !data.is_dir() {
        eprintln!("skipped the frame: {} is absent", data.display());
        return;
    }
    let ds = depthprior::dataset::Dataset::load(&data).unwrap();
    // learn33 holds a bowl and two mugs.
    let rec = ds
        .images
        .iter()
        .find(|r| r.file_name.ends_with("learn33.png"))
        .expect("learn33");
    let fr = ds.load_frame(rec).unwrap();
    let params = DetectParams {
        search: depthprior::detect::SearchMode::Windows,
        ..DetectParams::default()
    };
    let sure = |reg: &Registry| {
        let out = detect(reg, &[], &fr, &params).unwrap();
        out.detections
            .into_iter()
            .filter(|d| d.score >= 0.3)
            .collect::<Vec<_>>()
    };
    let (a, b) = (sure(&square), sure(&rect));
    let classes: Vec<&str> = a.iter().map(|d| d.class.as_str()).collect();
    assert!(
        classes.contains(&"bowl") && classes.contains(&"mug"),
        "YOLOX-Nano on learn33: {classes:?}"
    );
    // Each confident box of the square input has a box of its class at the rectangle.
    for d in &a {
        let best = b
            .iter()
            .filter(|e| e.class == d.class)
            .map(|e| e.bbox.iou(&d.bbox))
            .fold(0.0f32, f32::max);
        assert!(
            best >= 0.7,
            "{} at {:?}: best IoU {best} at 416x320",
            d.class,
            d.bbox
        );
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

/// A network whose shapes are fixed (the tiny detector's box constants are for 64 × 64) is
/// refused at another input size with the size it was asked for, not run wrongly.
#[test]
fn a_fixed_shape_network_is_refused_at_another_input_size() {
    let s = NetSettings {
        min_score: 0.05,
        nms_iou: 0.65,
        wanted: vec![0],
    };
    let rect = InputSize {
        width: 64,
        height: 32,
    };
    let e = Network::from_bytes(&tiny::model_bytes(), Layout::Yolov8, rect, s).unwrap_err();
    assert!(e.contains("1x3x32x64"), "{e}");
}

/// Per request: a 1×1 upload to a server with an image model is a 400 `invalid_image`
/// naming the image, not a 500 or a panic.
#[tokio::test]
async fn the_server_answers_a_one_pixel_image_with_invalid_image() {
    use crate::server::{call, gray_png, mp_request, multipart, test_config};
    let dir = temp_dir("srv");
    let f = write_tiny_model(&dir, &[("bright", "mug")]);
    let reg = Registry::load_paths(&[f]).unwrap();
    let s = depthprior::server::StateBuilder::new(test_config())
        .registry(reg)
        .build()
        .unwrap();
    let body = multipart(&[("image", Some("a.png"), &gray_png(1, 1))]);
    let r = call(&s, mp_request("/v1/detect", body)).await;
    let text = String::from_utf8_lossy(&r.body).to_string();
    assert_eq!(r.status, axum::http::StatusCode::BAD_REQUEST, "{text}");
    assert!(
        text.contains("invalid_image") && text.contains("1x1"),
        "{text}"
    );
    // A frame of the right size is answered.
    let body = multipart(&[("image", Some("a.png"), &gray_png(64, 48))]);
    let r = call(&s, mp_request("/v1/detect", body)).await;
    assert_eq!(
        r.status,
        axum::http::StatusCode::OK,
        "{}",
        String::from_utf8_lossy(&r.body)
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

/// Issue 29 item 5: `families` per request. `image` runs the image model alone (every
/// answer is the tiny detector's, even with the shipped classical models loaded beside it),
/// `shape,chamfer` runs none of it, and an unknown family is a 400 naming `families`
/// and the allowed values.
#[tokio::test]
async fn families_per_request_pick_the_image_model_or_the_classical_ones() {
    use crate::server::{call, mp_request, multipart, test_config};
    let dir = temp_dir("families");
    let f = write_tiny_model(&dir, &[("bright", "mug")]);
    let reg = Registry::load_paths(&[f, root().join("models")]).unwrap();
    assert!(reg.models.iter().any(|m| m.body.kind() != "onnx"));
    let s = depthprior::server::StateBuilder::new(test_config())
        .registry(reg)
        .build()
        .unwrap();
    let png = white_square_png();
    let ask = |families: &'static str| {
        let png = png.clone();
        let s = &s;
        async move {
            let body = multipart(&[
                ("image", Some("a.png"), &png),
                ("families", None, families.as_bytes()),
            ]);
            let r = call(s, mp_request("/v1/detect", body)).await;
            let text = String::from_utf8_lossy(&r.body).to_string();
            (r.status, text)
        }
    };
    let (status, text) = ask("image").await;
    assert_eq!(status, axum::http::StatusCode::OK, "{text}");
    let v: serde_json::Value = serde_json::from_str(&text).unwrap();
    let dets = v["detections"].as_array().unwrap();
    assert!(!dets.is_empty(), "{text}");
    assert!(dets.iter().all(|d| d["model"] == "tiny-mug"), "{text}");
    let (status, text) = ask("shape,chamfer").await;
    assert_eq!(status, axum::http::StatusCode::OK, "{text}");
    let v: serde_json::Value = serde_json::from_str(&text).unwrap();
    assert!(
        v["detections"]
            .as_array()
            .unwrap()
            .iter()
            .all(|d| d["model"] != "tiny-mug"),
        "{text}"
    );
    // A family no loaded model is of (no boosted model ships) is refused too.
    let (status, text) = ask("boost").await;
    assert_eq!(status, axum::http::StatusCode::BAD_REQUEST, "{text}");
    assert!(
        text.contains("families") && text.contains("boost"),
        "{text}"
    );
    let (status, text) = ask("image,lidar").await;
    assert_eq!(status, axum::http::StatusCode::BAD_REQUEST, "{text}");
    assert!(
        text.contains("families")
            && text.contains("lidar")
            && text.contains("image, shape, chamfer, boost"),
        "{text}"
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

/// Issue 29: `fusion` per request. Without a `fusion.json`, `learned` is a 400 naming
/// `fusion` and saying no fusion model is loaded, as a form field and in the `params` JSON
/// part; an unknown value is a 400 naming `fusion` and the allowed values; `noisy-or` and
/// `none` are answered. With a learned fusion loaded, `learned` is answered.
#[tokio::test]
async fn fusion_per_request_is_checked_against_the_loaded_fusion() {
    use crate::server::{call, mp_request, multipart, test_config};
    use depthprior::model::fusion::{ClassFusion, FusionShape, LearnedFusion};
    let dir = temp_dir("fusion");
    let f = write_tiny_model(&dir, &[("bright", "mug")]);
    let png = white_square_png();
    let server = |fused: bool| {
        let mut reg = Registry::load_paths(std::slice::from_ref(&f)).unwrap();
        if fused {
            let mut classes = std::collections::BTreeMap::new();
            classes.insert(
                "mug".to_string(),
                ClassFusion {
                    bias: -1.0,
                    weights: [1.0; 6],
                },
            );
            reg.fusion = Some(LearnedFusion {
                classes,
                shape: FusionShape::Shared,
                l2: 1.0,
            });
        }
        depthprior::server::StateBuilder::new(test_config())
            .registry(reg)
            .build()
            .unwrap()
    };
    async fn ask(
        s: &depthprior::server::AppState,
        png: &[u8],
        name: &str,
        value: &str,
    ) -> (axum::http::StatusCode, String) {
        let body = multipart(&[
            ("image", Some("a.png"), png),
            (name, None, value.as_bytes()),
        ]);
        let r = call(s, mp_request("/v1/detect", body)).await;
        (r.status, String::from_utf8_lossy(&r.body).to_string())
    }
    let plain = server(false);
    for (name, value) in [
        ("fusion", "learned"),
        ("params", r#"{"fusion": "learned"}"#),
    ] {
        let (status, text) = ask(&plain, &png, name, value).await;
        assert_eq!(status, axum::http::StatusCode::BAD_REQUEST, "{text}");
        assert!(
            text.contains("invalid_parameter")
                && text.contains("fusion:")
                && text.contains("no fusion model is loaded"),
            "{text}"
        );
    }
    let (status, text) = ask(&plain, &png, "fusion", "noisy_or").await;
    assert_eq!(status, axum::http::StatusCode::BAD_REQUEST, "{text}");
    assert!(
        text.contains("fusion:")
            && text.contains("noisy_or")
            && text.contains("auto, noisy-or, learned, none"),
        "{text}"
    );
    let (status, text) = ask(&plain, &png, "params", r#"{"fusion": 3}"#).await;
    assert_eq!(status, axum::http::StatusCode::BAD_REQUEST, "{text}");
    assert!(text.contains("fusion"), "{text}");
    for v in ["auto", "noisy-or", "none"] {
        let (status, text) = ask(&plain, &png, "fusion", v).await;
        assert_eq!(status, axum::http::StatusCode::OK, "{v}: {text}");
    }
    let fused = server(true);
    let (status, text) = ask(&fused, &png, "fusion", "learned").await;
    assert_eq!(status, axum::http::StatusCode::OK, "{text}");
    std::fs::remove_dir_all(&dir).unwrap();
}
