//! `depthprior teach`, end to end: synthetic frames of a new object on a table → the `teach`
//! command (no boxes, and with rough boxes) → the server reloads its models → the new
//! object is detected in a frame it was not taught on.

use axum::http::StatusCode;
use depthprior::chamfer::teach::{find_object, TeachError, TeachFrame, TeachOptions};
use depthprior::geometry::BBox;
use depthprior::server::{ServerConfig, StateBuilder};
use depthprior::synth::tabletop::{generate_tabletop, Layout, TabletopConfig, TabletopFrame};
use depthprior::synth::SynthClass;

use super::server::{call, test_config, upload_of};

fn config() -> TabletopConfig {
    TabletopConfig {
        width: 320,
        height: 240,
        layout: Layout::Isolated,
        ..TabletopConfig::default()
    }
}

/// The first `n` frames from index `from` on whose objects are exactly one of `class`
/// (with `alone`) or include one of `class` among several (without).
fn frames_with(class: SynthClass, alone: bool, from: usize, n: usize) -> Vec<TabletopFrame> {
    (from..from + 400)
        .map(|i| generate_tabletop(&config(), i))
        .filter(|f| {
            let k = f.objects.iter().filter(|o| o.class == class).count();
            if alone {
                f.objects.len() == 1 && k == 1
            } else {
                f.objects.len() >= 2 && k == 1
            }
        })
        .take(n)
        .collect()
}

fn write_frames(dir: &std::path::Path, frames: &[TabletopFrame]) {
    std::fs::create_dir_all(dir.join("rgb")).unwrap();
    std::fs::create_dir_all(dir.join("depth")).unwrap();
    for f in frames {
        let up = upload_of(f);
        std::fs::write(dir.join("rgb").join(format!("{}.png", f.name)), &up.rgb).unwrap();
        std::fs::write(dir.join("depth").join(format!("{}.png", f.name)), &up.depth).unwrap();
    }
}

fn teach_cmd(args: &[&str]) -> std::process::Output {
    std::process::Command::new(env!("CARGO_BIN_EXE_depthprior"))
        .arg("teach")
        .args(args)
        .output()
        .expect("run depthprior teach")
}

/// Run `teach`, which must succeed; its output and stdout.
fn teach_ok(args: &[&str]) -> (std::process::Output, String) {
    let out = teach_cmd(args);
    let stdout = String::from_utf8_lossy(&out.stdout).into_owned();
    assert!(
        out.status.success(),
        "teach failed: {}\n{stdout}",
        String::from_utf8_lossy(&out.stderr)
    );
    (out, stdout)
}

fn intrinsics(f: &TabletopFrame) -> Vec<String> {
    let c = f.camera;
    vec![
        "--fx".into(),
        c.fx.to_string(),
        "--fy".into(),
        c.fy.to_string(),
        "--cx".into(),
        c.cx.to_string(),
        "--cy".into(),
        c.cy.to_string(),
    ]
}

#[test]
fn a_rough_box_picks_the_object_it_surrounds() {
    let frames = frames_with(SynthClass::Mug, false, 0, 3);
    assert_eq!(
        frames.len(),
        3,
        "the generator makes cluttered frames with a mug"
    );
    for f in &frames {
        let gt = f
            .objects
            .iter()
            .find(|o| o.class == SynthClass::Mug)
            .unwrap()
            .bbox;
        // A loose box, 15 % larger than the object on each side.
        let (dx, dy) = (0.15 * gt.width(), 0.15 * gt.height());
        let rough = BBox::new(gt.x0 - dx, gt.y0 - dy, gt.x1 + dx, gt.y1 + dy);
        let tf = TeachFrame {
            name: f.name.clone(),
            frame: f.to_frame(),
            rough_box: Some(rough),
        };
        let (mask, view) = find_object(&tf, &TeachOptions::default()).unwrap();
        assert!(
            view.bbox.iou(&gt) >= 0.7,
            "{}: found {:?}, the mug is {:?}",
            f.name,
            view.bbox,
            gt
        );
        assert_eq!(mask.iter().filter(|&&m| m != 0).count(), view.pixels);
        // Without the box the frame is ambiguous: several objects stand on the table.
        let alone = TeachFrame {
            rough_box: None,
            ..tf
        };
        if let Err(e) = find_object(&alone, &TeachOptions::default()) {
            assert!(e.to_string().contains("--boxes") || e.to_string().contains("no object"));
        }
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_taught_object_is_detected_after_a_reload() {
    let all = frames_with(SynthClass::Mug, true, 0, 7);
    assert_eq!(all.len(), 7, "the generator makes frames with a mug alone");
    let (taught, held_out) = all.split_at(6);
    let tmp = tempfile::tempdir().unwrap();
    let frames_dir = tmp.path().join("frames");
    let models_dir = tmp.path().join("models");
    write_frames(&frames_dir, taught);
    std::fs::create_dir_all(&models_dir).unwrap();
    // One rough box per frame: the mug's box grown by 15 % on each side.
    let boxes: String = taught
        .iter()
        .map(|f| {
            let b = f.objects[0].bbox;
            let (dx, dy) = (0.15 * b.width(), 0.15 * b.height());
            format!(
                "{{\"file\": \"rgb/{}.png\", \"bbox\": [{}, {}, {}, {}]}}\n",
                f.name,
                (b.x0 - dx).max(0.0),
                (b.y0 - dy).max(0.0),
                b.width() + 2.0 * dx,
                b.height() + 2.0 * dy
            )
        })
        .collect();
    let boxes_file = tmp.path().join("boxes.jsonl");
    std::fs::write(&boxes_file, boxes).unwrap();
    // The server starts on the fixture model alone.
    let fixture = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/data/models/square.chamfer.json");
    std::fs::copy(&fixture, models_dir.join("square.chamfer.json")).unwrap();
    let state = StateBuilder::new(ServerConfig {
        models: vec![models_dir.clone()],
        ..test_config()
    })
    .build()
    .unwrap();
    state.warm_up().await.unwrap();
    assert_eq!(state.registry().models.len(), 1);

    // Teach from rough boxes (the scene may hold other segments beside the mug).
    let mut args: Vec<String> = vec![
        "--class".into(),
        "widget".into(),
        "--frames".into(),
        frames_dir.display().to_string(),
        "--boxes".into(),
        boxes_file.display().to_string(),
        "--out".into(),
        models_dir.display().to_string(),
        "--save-dataset".into(),
        tmp.path().join("saved").display().to_string(),
        // A small procedural rest keeps the test quick; the default is 12 frames.
        "--rest-frames".into(),
        "3".into(),
    ];
    args.extend(intrinsics(&taught[0]));
    let argv: Vec<&str> = args.iter().map(String::as_str).collect();
    let (out, stdout) = teach_ok(&argv);
    let stderr = String::from_utf8_lossy(&out.stderr);
    let views = 6;
    assert!(stdout.contains("6 views of \"widget\""), "{stdout}{stderr}");
    assert!(stdout.contains("leave-one-out AP"), "{stdout}");
    assert!(stdout.contains("leave-one-out AP, shape"), "{stdout}");
    assert!(models_dir.join("widget.chamfer.json").exists());
    // The shape model is written when it scored at least as well leaving one frame out.
    let shape_written = models_dir.join("widget.shape.json").exists();
    assert_eq!(
        shape_written,
        !stdout.contains("no shape model written"),
        "{stdout}"
    );
    // The saved dataset loads, with one box per view.
    let saved = depthprior::dataset::Dataset::load(tmp.path().join("saved")).unwrap();
    assert_eq!(saved.images.len(), views);
    assert_eq!(saved.annotations.len(), views);
    // A second run refuses to overwrite without --force.
    let again = teach_cmd(&argv);
    assert!(!again.status.success());
    assert!(String::from_utf8_lossy(&again.stderr).contains("--force"));

    let r = call(
        &state,
        axum::http::Request::post("/v1/models/reload")
            .body(axum::body::Body::empty())
            .unwrap(),
    )
    .await;
    assert_eq!(
        r.status,
        StatusCode::OK,
        "{}",
        String::from_utf8_lossy(&r.body)
    );
    assert_eq!(
        r.json()["models"].as_array().unwrap().len(),
        2 + usize::from(shape_written)
    );

    // The held-out frame: its mug is found as a widget, by the chamfer model alone and by
    // every taught model.
    let f = &held_out[0];
    let gt = f.objects[0].bbox;
    let up = upload_of(f);
    let all = if shape_written {
        "widget,widget-shape"
    } else {
        "widget"
    };
    for models in ["widget", all] {
        let r = call(&state, up.request("/v1/detect", &[("models", models)])).await;
        assert_eq!(
            r.status,
            StatusCode::OK,
            "{}",
            String::from_utf8_lossy(&r.body)
        );
        let v = r.json();
        let dets = v["detections"].as_array().unwrap();
        let hit = dets.iter().any(|d| {
            let b = &d["bbox"];
            let bb = BBox::new(
                b["x0"].as_f64().unwrap() as f32,
                b["y0"].as_f64().unwrap() as f32,
                b["x1"].as_f64().unwrap() as f32,
                b["y1"].as_f64().unwrap() as f32,
            );
            d["class"] == "widget" && bb.iou(&gt) >= 0.5
        });
        assert!(hit, "models {models}: no widget at {gt:?} in {v}");
    }
}

/// `--shape always` writes a shape model that the registry loads, with its provenance, and
/// that alone finds the object in a frame it was not taught on; `--shape never` writes none
/// and removes nothing.
#[test]
fn teach_writes_a_shape_model_that_finds_the_object_on_its_own() {
    use depthprior::detect::{detect, DetectParams};
    use depthprior::model::Registry;
    let all = frames_with(SynthClass::Mug, true, 0, 6);
    let (taught, held_out) = all.split_at(5);
    let tmp = tempfile::tempdir().unwrap();
    let frames_dir = tmp.path().join("frames");
    let models_dir = tmp.path().join("models");
    write_frames(&frames_dir, taught);
    let mut args: Vec<String> = [
        "--class",
        "gadget",
        "--frames",
        &frames_dir.display().to_string(),
        "--out",
        &models_dir.display().to_string(),
        "--shape",
        "always",
        "--rest-frames",
        "3",
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    args.extend(intrinsics(&taught[0]));
    let argv: Vec<&str> = args.iter().map(String::as_str).collect();
    let (_, stdout) = teach_ok(&argv);
    let shape_file = models_dir.join("gadget.shape.json");
    assert!(shape_file.exists(), "{stdout}");
    let doc: serde_json::Value =
        serde_json::from_slice(&std::fs::read(&shape_file).unwrap()).unwrap();
    assert_eq!(doc["class"], "gadget");
    assert_eq!(doc["name"], "gadget-shape");
    let loo = &doc["training"]["leave_one_frame_out_ap"];
    assert!(
        loo["shape"].is_number() && loo["chamfer"].is_number(),
        "{doc}"
    );
    assert!(
        doc["training"]["one_against_the_rest"]["rest_samples"]
            .as_u64()
            .unwrap()
            > 0
    );
    // The shape model alone, as the server loads it, finds the held-out mug.
    std::fs::remove_file(models_dir.join("gadget.chamfer.json")).unwrap();
    let reg = Registry::load_paths(std::slice::from_ref(&models_dir)).unwrap();
    assert_eq!(reg.models.len(), 1);
    let f = &held_out[0];
    let params = DetectParams {
        unknown_objects: false,
        ..DetectParams::default()
    };
    let dets = detect(&reg, &[], &f.to_frame(), &params)
        .unwrap()
        .detections;
    let gt = f.objects[0].bbox;
    assert!(
        dets.iter()
            .any(|d| d.class == "gadget" && d.bbox.iou(&gt) >= 0.5),
        "no gadget at {gt:?}: {dets:?}"
    );
    // `--shape never` with --force: the chamfer model alone; the shape file stays as it was.
    let mut never = args.clone();
    let k = never.iter().position(|s| s == "always").unwrap();
    never[k] = "never".into();
    never.push("--force".into());
    let argv: Vec<&str> = never.iter().map(String::as_str).collect();
    let out = teach_cmd(&argv);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(models_dir.join("gadget.chamfer.json").exists());
    assert!(shape_file.exists());
    assert!(!String::from_utf8_lossy(&out.stdout).contains("shape model:"));
}

#[test]
fn without_a_box_the_lone_object_on_the_table_is_found() {
    use depthprior::scene::{SceneGeometry, SceneParams};
    // Frames whose scene holds one segment: the lone mug. (Frames where the scene also finds
    // other segments need a box: `a_rough_box_picks_the_object_it_surrounds`.)
    let frames: Vec<TabletopFrame> = frames_with(SynthClass::Mug, true, 0, 40)
        .into_iter()
        .filter(|f| {
            let g =
                SceneGeometry::analyse(Some(&f.depth), &f.camera, None, &SceneParams::default());
            g.segments.len() == 1
        })
        .take(3)
        .collect();
    assert!(
        !frames.is_empty(),
        "some lone-mug frames have a clean scene"
    );
    for f in &frames {
        let tf = TeachFrame {
            name: f.name.clone(),
            frame: f.to_frame(),
            rough_box: None,
        };
        let (_, view) = find_object(&tf, &TeachOptions::default()).unwrap();
        assert!(
            view.bbox.iou(&f.objects[0].bbox) >= 0.7,
            "{}: {:?}",
            f.name,
            view.bbox
        );
        assert!((view.height_above_support_m - f.objects[0].top_height_m).abs() < 0.02);
    }
}

/// A lone box on the table, without a rough box: its faces and crease parts are pieces of
/// it, not other objects (issue 28, item 3: until session 19, 8 of 12 such frames were
/// "ambiguous" and 2 gave one face).
#[test]
fn without_a_box_a_lone_box_is_taught_whole_not_as_its_faces() {
    // The box in full view: one cut by the image border is refused, by design.
    let in_view = |f: &TabletopFrame| {
        let b = f.objects[0].bbox;
        let (w, h) = (f.depth.width as f32, f.depth.height as f32);
        b.x0 > 0.5 && b.y0 > 0.5 && b.x1 < w - 0.5 && b.y1 < h - 0.5
    };
    let lone = frames_with(SynthClass::Box, true, 0, 40);
    // A box cut by the border takes its faces with it: no face is taught in its place.
    for f in lone.iter().filter(|f| !in_view(f)) {
        let tf = TeachFrame {
            name: f.name.clone(),
            frame: f.to_frame(),
            rough_box: None,
        };
        let got = find_object(&tf, &TeachOptions::default());
        assert!(
            matches!(got, Err(TeachError::NoSegment { .. })),
            "{}: a box cut by the border gave {:?}",
            f.name,
            got.map(|(_, v)| v.bbox)
        );
    }
    let frames: Vec<TabletopFrame> = lone.into_iter().filter(in_view).take(12).collect();
    assert_eq!(
        frames.len(),
        12,
        "the generator makes frames with a box alone in view"
    );
    let mut whole = 0;
    let mut report = Vec::new();
    for f in &frames {
        let gt = f.objects[0].bbox;
        let tf = TeachFrame {
            name: f.name.clone(),
            frame: f.to_frame(),
            rough_box: None,
        };
        match find_object(&tf, &TeachOptions::default()) {
            Ok((_, view)) => {
                let iou = view.bbox.iou(&gt);
                if iou >= 0.7 {
                    whole += 1;
                }
                report.push(format!("{}: IoU {iou:.2}", f.name));
            }
            Err(e) => report.push(format!("{}: {e}", f.name)),
        }
    }
    eprintln!("{}", report.join("\n"));
    assert!(whole >= 11, "{whole} of 12 whole:\n{}", report.join("\n"));
}

#[test]
fn teach_refuses_bad_input_with_a_clear_message() {
    let tmp = tempfile::tempdir().unwrap();
    let frames = frames_with(SynthClass::Mug, true, 0, 1);
    let dir = tmp.path().join("frames");
    write_frames(&dir, &frames);
    let out_dir = tmp.path().join("m");
    let d = dir.display().to_string();
    let o = out_dir.display().to_string();
    let cases: Vec<(Vec<&str>, &str, &str)> = vec![
        (
            vec!["--class", "bad name", "--frames", &d, "--out", &o],
            "",
            "--class",
        ),
        (
            vec!["--class", "w", "--frames", "/nonexistent/x", "--out", &o],
            "",
            "rgb",
        ),
        (
            vec!["--class", "w", "--frames", &d, "--out", &o, "--boxes"],
            "{\"file\": \"rgb/nope.png\", \"bbox\": [1, 2, 3, 4]}\n",
            "not a frame",
        ),
        (
            vec!["--class", "w", "--frames", &d, "--out", &o, "--boxes"],
            "{\"file\": \"rgb/x.png\", \"bbox\": [1, 2, -3, 4]}\n",
            "w, h > 0",
        ),
        (
            vec!["--class", "w", "--frames", &d, "--out", &o, "--boxes"],
            "not json\n",
            "boxes.jsonl:1",
        ),
    ];
    for (mut args, boxes, want) in cases {
        let bp = tmp.path().join("boxes.jsonl");
        let bps = bp.display().to_string();
        if args.last() == Some(&"--boxes") {
            std::fs::write(&bp, boxes).unwrap();
            args.push(&bps);
        }
        let out = teach_cmd(&args);
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{args:?} succeeded");
        assert!(err.contains(want), "{args:?}: {err}");
        assert!(!err.contains("panicked"), "{args:?}: {err}");
    }
}
