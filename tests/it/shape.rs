//! The shape family on synthetic table tops: the descriptor tells cuboids from cylinders,
//! and models trained on some frames rank the segments of others.

use depthprior::geometry::BBox;
use depthprior::raster::Depth;
use depthprior::scene::shape::{describe, N_SHAPE, SHAPE_FEATURES, SIZE_FEATURES};
use depthprior::scene::{SceneGeometry, SceneParams};
use depthprior::shape::train::{
    frame_samples, train_shape, ShapeSample, ShapeTrainFrame, ShapeTrainParams,
};
use depthprior::synth::tabletop::{generate_tabletop, Solid, TabletopConfig, TabletopObject};

/// The two-class labelling of the synthetic objects these tests train on.
fn kind(o: &TabletopObject) -> &'static str {
    if matches!(o.solid, Solid::Cuboid { .. }) {
        "cuboid"
    } else {
        "cylinder"
    }
}

/// The labelled segments of synthetic frame `index`.
fn synth_samples(cfg: &TabletopConfig, index: usize, p: &ShapeTrainParams) -> Vec<ShapeSample> {
    let tf = generate_tabletop(cfg, index);
    let objects: Vec<(String, BBox)> = tf
        .objects
        .iter()
        .map(|o| (kind(o).to_string(), o.bbox))
        .collect();
    let frame = tf.to_frame();
    frame_samples(
        &ShapeTrainFrame {
            frame: &frame,
            floor: None,
            objects: &objects,
            ignore: &[],
        },
        p,
    )
}

/// Descriptors of every segment of the synthetic table-top frames, with whether the
/// object it matches (IoU ≥ 0.7) is a cuboid.
fn described() -> Vec<([f32; N_SHAPE], bool)> {
    let cfg = TabletopConfig::default();
    let mut out = Vec::new();
    for index in 0..6 {
        let tf = generate_tabletop(&cfg, index);
        let frame = tf.to_frame();
        let depth = frame.depth.as_ref().unwrap();
        let g = SceneGeometry::analyse(Some(depth), &frame.camera, None, &SceneParams::default());
        for s in &g.segments {
            let Some((obj, iou)) = tf
                .objects
                .iter()
                .map(|o| (o, o.bbox.iou(&s.bbox)))
                .max_by(|a, b| a.1.total_cmp(&b.1))
            else {
                continue;
            };
            if iou < 0.7 {
                continue;
            }
            let plane = g.planes[s.support].plane;
            let d = describe(depth, &frame.gray, &frame.camera, &plane, s, &g.gaps).unwrap();
            out.push((d, kind(obj) == "cuboid"));
        }
    }
    out
}

#[test]
fn cuboids_and_cylinders_differ_where_the_descriptor_says() {
    let d = described();
    let cub: Vec<_> = d.iter().filter(|x| x.1).map(|x| x.0).collect();
    let cyl: Vec<_> = d.iter().filter(|x| !x.1).map(|x| x.0).collect();
    assert!(
        cub.len() >= 3 && cyl.len() >= 3,
        "{} {}",
        cub.len(),
        cyl.len()
    );
    let mean =
        |v: &[[f32; N_SHAPE]], k: usize| v.iter().map(|x| x[k]).sum::<f32>() / v.len() as f32;
    let r4 = SHAPE_FEATURES
        .iter()
        .position(|&n| n == "side_azimuth_r4")
        .unwrap();
    let curv = SHAPE_FEATURES
        .iter()
        .position(|&n| n == "curvature_side_median")
        .unwrap();
    assert!(mean(&cub, r4) > 0.7, "cuboid r4 {}", mean(&cub, r4));
    assert!(mean(&cyl, r4) < 0.5, "cylinder r4 {}", mean(&cyl, r4));
    assert!(
        mean(&cub, curv) < 0.3,
        "cuboid curvature {}",
        mean(&cub, curv)
    );
    assert!(
        mean(&cyl, curv) > 0.5,
        "cylinder curvature {}",
        mean(&cyl, curv)
    );
    for x in d.iter().map(|x| x.0) {
        assert!(x.iter().all(|v| v.is_finite()));
    }
    // Layout shape-v2's silhouette values: the synthetic objects are convex, so their masks
    // fill most of their convex hulls (less where a neighbour occludes one or depth cuts a
    // rim off; the means measured 0.84 and above) and their centroids sit near the middle of
    // their boxes.
    let at = |name: &str| SHAPE_FEATURES.iter().position(|&n| n == name).unwrap();
    let (solidity, asymmetry) = (at("mask_solidity"), at("mask_asymmetry"));
    for (x, cuboid) in &d {
        assert!(
            x[solidity] > 0.0 && x[solidity] <= 1.0,
            "solidity {} (cuboid {cuboid})",
            x[solidity]
        );
        assert!(
            (0.0..=0.5).contains(&x[asymmetry]),
            "asymmetry {} (cuboid {cuboid})",
            x[asymmetry]
        );
    }
    for v in [&cub, &cyl] {
        assert!(
            mean(v, solidity) > 0.75,
            "mean solidity {}",
            mean(v, solidity)
        );
        assert!(
            mean(v, asymmetry) < 0.1,
            "mean asymmetry {}",
            mean(v, asymmetry)
        );
    }
    for name in &SHAPE_FEATURES[depthprior::scene::shape::N_SHAPE_V1..] {
        let k = at(name);
        eprintln!(
            "{name}: cuboids {:.3}, cylinders {:.3}",
            mean(&cub, k),
            mean(&cyl, k)
        );
    }
}

#[test]
fn a_tiny_or_depthless_segment_has_no_descriptor() {
    let tf = generate_tabletop(&TabletopConfig::default(), 0);
    let frame = tf.to_frame();
    let depth = frame.depth.as_ref().unwrap();
    let g = SceneGeometry::analyse(Some(depth), &frame.camera, None, &SceneParams::default());
    let s = &g.segments[0];
    let plane = g.planes[s.support].plane;
    let empty = Depth {
        width: depth.width,
        height: depth.height,
        data: vec![0.0; depth.data.len()],
    };
    assert_eq!(
        describe(&empty, &frame.gray, &frame.camera, &plane, s, &g.gaps),
        None
    );
    let mut tiny = s.clone();
    tiny.mask = vec![true; 4];
    tiny.mask_width = 2;
    tiny.pixels = 4;
    tiny.bbox = BBox::new(
        s.mask_origin.0 as f32,
        s.mask_origin.1 as f32,
        s.mask_origin.0 as f32 + 2.0,
        s.mask_origin.1 as f32 + 2.0,
    );
    assert_eq!(
        describe(depth, &frame.gray, &frame.camera, &plane, &tiny, &g.gaps),
        None
    );
}

/// Cuboids and cylinders of the synthetic table tops, as two classes: the shape models
/// trained on frames 0–7 rank the cuboid segments of frames 8–11 above their other segments
/// for the cuboid class (ROC area ≥ 0.85; the others include the merged segments of touching
/// and stacked objects, which are background at IoU < 0.5 and partly cuboid; measured 0.864
/// for cuboids and 0.998 for cylinders with the default training, layout shape-v2),
/// and likewise for cylinders, on the scale-free descriptor alone.
#[test]
fn shape_models_tell_cuboids_from_cylinders_on_new_frames() {
    let cfg = TabletopConfig::default();
    let p = ShapeTrainParams::default();
    let samples_of = |range: std::ops::Range<usize>| -> Vec<ShapeSample> {
        range.flat_map(|i| synth_samples(&cfg, i, &p)).collect()
    };
    let train = samples_of(0..8);
    let (models, rep) = train_shape(&train, &p).unwrap();
    assert_eq!(models.len(), 2, "{rep:?}");
    assert!(
        rep.examples["cuboid"] >= 3 && rep.examples["cylinder"] >= 3,
        "{rep:?}"
    );
    for m in &models {
        for s in &m.stumps.stumps {
            assert!(
                !SIZE_FEATURES.contains(&s.feature),
                "{} reads a size",
                SHAPE_FEATURES[s.feature]
            );
        }
    }
    let test = samples_of(8..12);
    for m in &models {
        let mut pos: Vec<f32> = Vec::new();
        let mut neg: Vec<f32> = Vec::new();
        for s in &test {
            let v = m.stumps.probability(&s.x);
            if s.class.as_deref() == Some(m.class.as_str()) {
                pos.push(v);
            } else {
                neg.push(v);
            }
        }
        assert!(!pos.is_empty(), "{}: no test example", m.class);
        // Area under the ROC curve: the fraction of (example, other) pairs ranked right.
        let right = pos
            .iter()
            .map(|a| neg.iter().filter(|b| a > b).count())
            .sum::<usize>() as f32;
        let auc = right / (pos.len() * neg.len()).max(1) as f32;
        eprintln!("{}: ROC area {auc:.3}", m.class);
        assert!(auc >= 0.85, "{}: AUC {auc}", m.class);
    }
}

/// Shape models trained on synthetic frames, through the file format and the facade: in a
/// region search each detection is a segment's box with its 3D facts, and on unseen frames
/// the best detection of a class lies on an object of it at least 3 times in 4; a window
/// search gets nothing from them (they score segments only).
#[test]
fn shape_models_detect_segments_through_the_facade() {
    use depthprior::detect::{detect, DetectParams, SearchMode};
    use depthprior::model::shape_file::to_json;
    use depthprior::model::{parse_model, Registry};
    let cfg = TabletopConfig::default();
    let p = ShapeTrainParams::default();
    let samples: Vec<ShapeSample> = (0..8).flat_map(|i| synth_samples(&cfg, i, &p)).collect();
    let (models, _) = train_shape(&samples, &p).unwrap();
    let loaded = models
        .iter()
        .map(|m| {
            let name = format!("{}-shape", m.class);
            let text = to_json(m, &name, "t", serde_json::json!({})).to_string();
            let l = parse_model(&name, text.as_bytes()).expect("written shape models load");
            assert_eq!(l.body, depthprior::model::ModelBody::Shape(m.clone()));
            l
        })
        .collect();
    let reg = Registry::from_models(loaded).unwrap();
    let params = DetectParams {
        min_score: 0.5,
        ..DetectParams::default()
    };
    // Frames 8–11, unseen in training: each detection is a segment's box with its 3D facts,
    // and the best detection of a class lies on an object of that class in most frames.
    let (mut right, mut tried) = (0, 0);
    let mut last = None;
    for index in 8..12 {
        let tf = generate_tabletop(&cfg, index);
        let frame = tf.to_frame();
        let out = detect(&reg, &[], &frame, &params).unwrap();
        assert_eq!(out.search, SearchMode::Regions);
        let scene = out.scene.as_ref().expect("scene");
        for d in &out.detections {
            let seg = &scene.segments[d.segment.expect("a segment")];
            assert_eq!(d.bbox, seg.bbox);
            assert!(d.position_m.is_some() && d.extent_m.is_some());
            assert!(d.template.starts_with("segment"));
        }
        for class in ["cuboid", "cylinder"] {
            let Some(best) = out.detections.iter().find(|d| d.class == class) else {
                continue;
            };
            tried += 1;
            let hit = tf
                .objects
                .iter()
                .any(|o| kind(o) == class && o.bbox.iou(&best.bbox) >= 0.5);
            right += hit as usize;
        }
        last = Some(frame);
    }
    assert!(
        tried >= 6 && right * 4 >= tried * 3,
        "{right} of {tried} best detections right"
    );
    let frame = last.expect("frames");
    let windows = DetectParams {
        search: SearchMode::Windows,
        ..params
    };
    assert!(detect(&reg, &[], &frame, &windows)
        .unwrap()
        .detections
        .is_empty());
}

/// Which models search in each mode (`detect::active_models`): in a region search under the
/// default `segment-first`, a class with a shape model is scored by it alone, and a class
/// with only a chamfer model keeps it; `all`, and every window search, keep every model.
/// Through the facade, no detection of a region search comes from the superseded chamfer
/// model, and that model does search in the window fallback.
#[test]
fn a_class_with_a_shape_model_is_scored_on_segments_by_it_alone() {
    use depthprior::detect::{active_models, detect, DetectParams, RegionModels, SearchMode};
    use depthprior::model::{LoadedModel, ModelBody, Registry};
    let cfg = TabletopConfig::default();
    let p = ShapeTrainParams::default();
    let samples: Vec<ShapeSample> = (0..8).flat_map(|i| synth_samples(&cfg, i, &p)).collect();
    let (models, _) = train_shape(&samples, &p).unwrap();
    let mut loaded: Vec<LoadedModel> = models
        .iter()
        .map(|m| LoadedModel {
            name: format!("{}-shape", m.class),
            class: m.class.clone(),
            version: "t".into(),
            sha256: String::new(),
            source: "test".into(),
            size_prior: depthprior::model::shape_file::size_prior_of(m),
            score_calibration: None,
            score_calibration_no_depth: None,
            body: ModelBody::Shape(m.clone()),
        })
        .collect();
    // A chamfer model for a class that has a shape model, and one for a class without.
    for (name, class) in [("cuboid-chamfer", "cuboid"), ("square", "square")] {
        let mut l = crate::server::loaded(name, "1");
        l.class = class.into();
        if let ModelBody::Chamfer(c) = &mut l.body {
            c.class = class.into();
        }
        loaded.push(l);
    }
    let reg = Registry::from_models(loaded).unwrap();
    let names = |idx: Vec<usize>| -> Vec<String> {
        idx.into_iter()
            .map(|i| reg.models[i].name.clone())
            .collect()
    };
    let all: Vec<usize> = (0..reg.models.len()).collect();
    let sf = RegionModels::SegmentFirst;
    assert_eq!(
        names(active_models(&reg, &all, SearchMode::Regions, sf)),
        ["cuboid-shape", "cylinder-shape", "square"]
    );
    for (mode, rule) in [
        (SearchMode::Regions, RegionModels::All),
        (SearchMode::Windows, sf),
        (SearchMode::Windows, RegionModels::All),
    ] {
        assert_eq!(
            active_models(&reg, &all, mode, rule),
            all,
            "{mode:?} {rule:?}"
        );
    }
    // Only the chamfer model of a shape class selected: it searches segments itself.
    let chamfer_only = vec![reg
        .models
        .iter()
        .position(|m| m.name == "cuboid-chamfer")
        .unwrap()];
    assert_eq!(
        active_models(&reg, &chamfer_only, SearchMode::Regions, sf),
        chamfer_only
    );
    let frame = generate_tabletop(&cfg, 9).to_frame();
    let params = DetectParams {
        min_score: 0.01,
        ..DetectParams::default()
    };
    let first = detect(&reg, &[], &frame, &params).unwrap();
    assert_eq!(first.search, SearchMode::Regions);
    assert!(first.detections.iter().any(|d| d.model.ends_with("-shape")));
    assert!(first.detections.iter().all(|d| d.model != "cuboid-chamfer"));
    // The window fallback runs the chamfer models, and the shape models offer nothing there.
    let windows = DetectParams {
        search: SearchMode::Windows,
        ..params.clone()
    };
    let out = detect(&reg, &chamfer_only, &frame, &windows).unwrap();
    assert!(out.stats.evaluated > 0, "{:?}", out.stats);
    let every = DetectParams {
        region_models: RegionModels::All,
        ..params
    };
    // Under `all` the superseded chamfer model scores the segments too.
    let fused = detect(&reg, &[], &frame, &every).unwrap();
    assert_eq!(fused.search, SearchMode::Regions);
    assert!(
        fused.stats.evaluated > first.stats.evaluated,
        "{:?} against {:?}",
        fused.stats,
        first.stats
    );
}

/// The stereo training copies: each threshold adds the segments of the frame's depth with
/// the untextured pixels' depth removed. At G = 0 no pixel is untextured, so the copy adds the
/// frame's own samples once more; at a threshold no gradient reaches, no depth is left and
/// the copy adds nothing.
#[test]
fn textureless_copies_add_the_segments_of_the_holed_depth() {
    let cfg = TabletopConfig::default();
    let base = ShapeTrainParams {
        depth_noise_copies: 0,
        ..ShapeTrainParams::default()
    };
    let plain = synth_samples(&cfg, 0, &base);
    assert!(!plain.is_empty());
    let copies = |g: Vec<f32>| {
        let p = ShapeTrainParams {
            textureless_copies: g,
            ..base.clone()
        };
        synth_samples(&cfg, 0, &p)
    };
    let doubled = copies(vec![0.0]);
    assert_eq!(doubled.len(), 2 * plain.len());
    assert_eq!(&doubled[..plain.len()], &plain[..]);
    assert_eq!(&doubled[plain.len()..], &plain[..]);
    assert_eq!(copies(vec![1e9]), plain);
}

/// Issue 27 item 4: layout `shape-v3`'s footprint values (and `shape-v4`'s hull), on the
/// category solids of dense table tops (handles, feet, lids; nothing upside down or lying,
/// which would turn an open object's inside away from the camera). Open round objects
/// (mugs, bowls, pots) show the far inside wall, whose normals face the axis, and a deeper
/// cavity; closed ones (cans, tins) neither.
/// Mugs and pots carry handles that stick out of the footprint; cans none. Means over the
/// objects whose segment matches them at IoU ≥ 0.7 on 10 frames at 640×480, with the default
/// sensor noise.
#[test]
fn footprint_values_tell_open_round_objects_from_closed_ones() {
    use depthprior::synth::tabletop::{Features, Layout};
    use depthprior::synth::SynthClass;
    let cfg = TabletopConfig {
        layout: Layout::Dense,
        noise: true,
        features: Features {
            upside_down: false,
            lying: false,
            ..Features::ALL
        },
        seed: 11,
        ..Default::default()
    };
    let at = |name: &str| SHAPE_FEATURES.iter().position(|&n| n == name).unwrap();
    let (inward, cavity, protrusion) = (
        at("inward_fraction"),
        at("cavity_depth"),
        at("protrusion_fraction"),
    );
    let mut by_class: std::collections::BTreeMap<&str, Vec<[f32; N_SHAPE]>> = Default::default();
    for index in 0..10 {
        let tf = generate_tabletop(&cfg, index);
        let frame = tf.to_frame();
        let depth = frame.depth.as_ref().unwrap();
        let g = SceneGeometry::analyse(Some(depth), &frame.camera, None, &SceneParams::default());
        for o in &tf.objects {
            let upright = match o.solid {
                Solid::Posed { axes, .. } => axes[2][2] > 0.99,
                _ => true,
            };
            if !upright || o.area < 400 {
                continue;
            }
            let Some(s) = g
                .segments
                .iter()
                .filter(|s| s.bbox.iou(&o.bbox) >= 0.7)
                .max_by(|a, b| a.bbox.iou(&o.bbox).total_cmp(&b.bbox.iou(&o.bbox)))
            else {
                continue;
            };
            let plane = g.planes[s.support].plane;
            if let Some(d) = describe(depth, &frame.gray, &frame.camera, &plane, s, &g.gaps) {
                assert!(d.iter().all(|v| v.is_finite()));
                by_class.entry(o.class.name()).or_default().push(d);
            }
        }
    }
    let mean = |classes: &[SynthClass], k: usize| {
        let v: Vec<f32> = classes
            .iter()
            .flat_map(|c| by_class.get(c.name()).into_iter().flatten())
            .map(|d| d[k])
            .collect();
        (v.iter().sum::<f32>() / v.len().max(1) as f32, v.len())
    };
    let open = [SynthClass::Mug, SynthClass::Bowl, SynthClass::Pot];
    let closed = [SynthClass::Can, SynthClass::Tin];
    let handled = [SynthClass::Mug, SynthClass::Pot];
    for (name, k) in [
        ("inward", inward),
        ("cavity", cavity),
        ("protrusion", protrusion),
    ] {
        eprintln!(
            "{name}: open {:?}, closed {:?}, with handles {:?}, cans {:?}",
            mean(&open, k),
            mean(&closed, k),
            mean(&handled, k),
            mean(&[SynthClass::Can], k)
        );
    }
    let ((oi, n_open), (ci, n_closed)) = (mean(&open, inward), mean(&closed, inward));
    assert!(
        n_open >= 10 && n_closed >= 10,
        "{n_open} open, {n_closed} closed"
    );
    assert!(oi > ci + 0.1, "inward: open {oi}, closed {ci}");
    let (oc, cc) = (mean(&open, cavity).0, mean(&closed, cavity).0);
    // The cavity is the weaker cue: a mug's bottom is seen only from a steep camera
    // (measured 0.168 against 0.087 on these frames; inward 0.501 against 0.057).
    assert!(oc > cc + 0.04, "cavity: open {oc}, closed {cc}");
    let (hp, cp) = (
        mean(&handled, protrusion).0,
        mean(&[SynthClass::Can], protrusion).0,
    );
    assert!(hp > cp, "protrusion: with handles {hp}, cans {cp}");
    // Layout `shape-v4`: the footprint's hull fills its smallest rectangle on a box (about
    // 1 when its top is seen whole) and about π/4 of it on a round object, lid and wall
    // alike. Measured on these frames: boxes 0.851 (19; occlusion and views without the
    // whole top pull them under 1), round objects 0.777 (63).
    let fill = at("footprint_hull_over_rect");
    let round = [
        SynthClass::Can,
        SynthClass::Tin,
        SynthClass::Mug,
        SynthClass::Bowl,
        SynthClass::Pot,
    ];
    let ((bf, n_box), (rf, n_round)) = (mean(&[SynthClass::Box], fill), mean(&round, fill));
    eprintln!("hull over rectangle: boxes {bf} ({n_box}), round {rf} ({n_round})");
    assert!(
        n_box >= 5 && n_round >= 10,
        "{n_box} boxes, {n_round} round"
    );
    assert!(
        bf > rf + 0.05,
        "hull over rectangle: boxes {bf}, round {rf}"
    );
}
