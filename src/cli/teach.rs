//! `depthprior teach`: a new object's models from a few RGB-D frames, with no mask drawn by
//! hand (the object's mask is the depth segment inside each rough box; see
//! `depthprior::chamfer::teach`): a chamfer model always, and a shape model
//! (`depthprior::shape::teach`) when its leave-one-frame-out AP is at least the chamfer
//! model's.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use depthprior::chamfer::build::{build_models, TrainingSet};
use depthprior::chamfer::teach::{teach, view_warnings, TeachFrame, TeachOptions};
use depthprior::chamfer::ChamferModel;
use depthprior::dataset::{Category, Dataset, DatasetWriter, NewAnnotation, NewFrame};
use depthprior::detect::{detect, DetectParams};
use depthprior::eval::{evaluate, DetBox, FrameEval, GtBox, DEFAULT_IOU};
use depthprior::geometry::BBox;
use depthprior::model::chamfer_file::{to_file, valid_name, validate};
use depthprior::model::{shape_file, LoadedModel, ModelBody, Registry};
use depthprior::raster::Frame;
use depthprior::scene::grouping::GroupingModel;
use depthprior::shape::teach::{as_rest, teach_shape};
use depthprior::shape::train::{samples_per_frame, ShapeSample, ShapeTrainFrame, ShapeTrainParams};
use depthprior::shape::ShapeModel;
use depthprior::synth::tabletop::sensor::Sensor;
use depthprior::synth::tabletop::{generate_tabletop, Layout, TabletopConfig, TabletopFrame};
use serde_json::json;

use super::common::{load_frame, read, CameraArgs};

/// Teach a new object from a few RGB-D frames: one rough box per frame, or none when the
/// object stands alone on the table.
#[derive(clap::Args, Debug)]
pub struct TeachArgs {
    /// The object's class name; also the model's name (letters, digits, `-`, `_`, `.`).
    #[arg(long)]
    pub class: String,
    /// A directory of frames: `rgb/NAME.png` (or .jpg) with the aligned depth
    /// `depth/NAME.png` (16-bit, `--depth-scale`) beside it.
    #[arg(long, conflicts_with = "dataset", required_unless_present = "dataset")]
    pub frames: Option<PathBuf>,
    /// Rough boxes, JSON lines `{"file": "rgb/NAME.png", "bbox": [x, y, w, h]}`, at most one
    /// per frame; frames not listed have no box (the object must stand alone there).
    #[arg(long, requires = "frames")]
    pub boxes: Option<PathBuf>,
    /// A COCO-with-depth dataset instead: its frames with a box of `--class`, using only the
    /// boxes, never the dataset's masks.
    #[arg(long)]
    pub dataset: Option<PathBuf>,
    /// Output directory; writes `CLASS.chamfer.json` there.
    #[arg(long, default_value = "models")]
    pub out: PathBuf,
    /// Replace an existing model file.
    #[arg(long)]
    pub force: bool,
    /// Metres per unit of 16-bit depth (default 0.001, millimetres).
    #[arg(long)]
    pub depth_scale: Option<f32>,
    #[command(flatten)]
    pub camera: CameraArgs,
    /// Template views kept (each also mirrored).
    #[arg(long, default_value_t = 8)]
    pub views: usize,
    /// Also write the frames, with the masks found and their boxes, as a COCO-with-depth
    /// dataset here (for `eval` and `build-models` later).
    #[arg(long)]
    pub save_dataset: Option<PathBuf>,
    /// Also teach the shape family (`CLASS.shape.json`, a classifier of the object against
    /// every other object on its 3D shape): `auto` writes it when its leave-one-frame-out AP
    /// is at least the chamfer model's, or when there are too few views to measure (the
    /// shape family is the stronger one on mosd-learn); `always`; or `never` (the chamfer
    /// model alone). A class with a shape model is answered by it in a region search, and by
    /// its chamfer model in a window search.
    #[arg(long, value_enum, default_value = "auto")]
    pub shape: ShapeChoice,
    /// Procedural table tops of every shipped class (`synth --tabletop dense --seed 28`)
    /// whose segments are the shape model's "rest": the other objects it must not claim.
    #[arg(long, default_value_t = 12)]
    pub rest_frames: usize,
    /// The learned grouping of the scene stage, as the server will use it: by default
    /// `grouping.json` in `--out` when it exists.
    #[arg(long)]
    pub grouping: Option<PathBuf>,
    /// With --dataset: teach from every other frame that shows the class (in file-name order,
    /// the first, third, ...), and report the AP of the models against the dataset's own
    /// boxes on the other frames that show it, and on every other frame of the dataset
    /// (where a detection on another object is a false positive).
    #[arg(long, requires = "dataset")]
    pub test_half: bool,
}

/// Whether `teach` writes a shape model.
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum ShapeChoice {
    /// When its leave-one-frame-out AP is at least the chamfer model's.
    Auto,
    /// Always.
    Always,
    /// Never: the chamfer model alone.
    Never,
}

/// Seed of the procedural rest frames (fixed: the same rest for every object taught).
pub const REST_SEED: u64 = 28;

/// The procedural rest frames' options, as `models/rebuild.sh` renders the shipped shape
/// models' procedural frames.
const REST_SOLIDS: &str = "all,-upside-down";

/// Frames with this many views or more get a leave-one-out AP.
const MIN_VIEWS_FOR_CV: usize = 4;

/// One line of `--boxes`.
#[derive(serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct BoxLine {
    file: String,
    bbox: [f32; 4],
}

fn read_boxes(p: &Path) -> Result<BTreeMap<String, BBox>, String> {
    let text = String::from_utf8(read(p)?).map_err(|_| format!("{}: not UTF-8", p.display()))?;
    let mut out = BTreeMap::new();
    for (i, line) in text.lines().enumerate() {
        if line.trim().is_empty() {
            continue;
        }
        let at = || format!("{}:{}", p.display(), i + 1);
        let b: BoxLine = serde_json::from_str(line).map_err(|e| format!("{}: {e}", at()))?;
        let [x, y, w, h] = b.bbox;
        if !(b.bbox.iter().all(|v| v.is_finite()) && w > 0.0 && h > 0.0 && x >= 0.0 && y >= 0.0) {
            return Err(format!(
                "{}: bbox must be [x, y, w, h] with x, y ≥ 0 and w, h > 0 (got {:?})",
                at(),
                b.bbox
            ));
        }
        if out
            .insert(b.file.clone(), BBox::new(x, y, x + w, y + h))
            .is_some()
        {
            return Err(format!("{}: a second box for {}", at(), b.file));
        }
    }
    Ok(out)
}

/// The frames of a `--frames` directory, with their boxes, and their colour images.
fn frames_dir(a: &TeachArgs, dir: &Path) -> Result<Vec<(TeachFrame, image::RgbImage)>, String> {
    let mut boxes = match &a.boxes {
        Some(p) => read_boxes(p)?,
        None => BTreeMap::new(),
    };
    let rgb_dir = dir.join("rgb");
    let mut files: Vec<PathBuf> = std::fs::read_dir(&rgb_dir)
        .map_err(|e| format!("{}: {e}", rgb_dir.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            matches!(
                p.extension().and_then(|e| e.to_str()),
                Some("png" | "jpg" | "jpeg")
            )
        })
        .collect();
    files.sort();
    if files.is_empty() {
        return Err(format!("{}: no .png or .jpg frames", rgb_dir.display()));
    }
    let mut out = Vec::new();
    for f in files {
        let stem = f.file_stem().and_then(|s| s.to_str()).unwrap_or_default();
        let depth = dir.join("depth").join(format!("{stem}.png"));
        if !depth.exists() {
            return Err(format!(
                "{}: no depth beside it ({} is missing)",
                f.display(),
                depth.display()
            ));
        }
        let rel = format!(
            "rgb/{}",
            f.file_name().and_then(|s| s.to_str()).unwrap_or(stem)
        );
        let lf = load_frame(&f, Some(&depth), a.depth_scale, None, None, &a.camera)?;
        let rough_box = boxes.remove(&rel);
        out.push((
            TeachFrame {
                name: rel,
                frame: lf.frame,
                rough_box,
            },
            lf.rgb,
        ));
    }
    if let Some(f) = boxes.keys().next() {
        return Err(format!(
            "--boxes names {f}, which is not a frame in {}",
            rgb_dir.display()
        ));
    }
    Ok(out)
}

/// The frames of a dataset with a box of the class: one per box, boxes only.
fn frames_dataset(class: &str, dir: &Path) -> Result<Vec<(TeachFrame, image::RgbImage)>, String> {
    let ds = Dataset::load(dir).map_err(|e| e.to_string())?;
    let mut out = Vec::new();
    for rec in &ds.images {
        let boxes: Vec<BBox> = ds
            .annotations_of(rec.id)
            .into_iter()
            .filter(|a| !a.suspect && ds.class_name(a.category_id) == Some(class))
            .map(|a| a.bbox())
            .collect();
        if boxes.is_empty() {
            continue;
        }
        let frame = ds.load_frame(rec).map_err(|e| e.to_string())?;
        let rgb = image::open(ds.root.join(&rec.file_name))
            .map_err(|e| format!("{}: {e}", rec.file_name))?
            .to_rgb8();
        for b in boxes {
            out.push((
                TeachFrame {
                    name: rec.file_name.clone(),
                    frame: frame.clone(),
                    rough_box: Some(b),
                },
                rgb.clone(),
            ));
        }
    }
    if out.is_empty() {
        return Err(format!("{}: no box of class {class:?}", dir.display()));
    }
    Ok(out)
}

/// A model built in memory as a registry entry.
fn loaded(m: ChamferModel) -> LoadedModel {
    LoadedModel {
        name: m.class.clone(),
        class: m.class.clone(),
        version: "teach".into(),
        sha256: String::new(),
        source: "taught in memory".into(),
        size_prior: Some(m.size_prior),
        score_calibration: None,
        score_calibration_no_depth: None,
        body: depthprior::model::ModelBody::Chamfer(m),
    }
}

/// A shape model built in memory as a registry entry.
fn shape_loaded(m: ShapeModel) -> LoadedModel {
    LoadedModel {
        name: format!("{}-shape", m.class),
        class: m.class.clone(),
        version: "teach".into(),
        sha256: String::new(),
        source: "taught in memory".into(),
        size_prior: shape_file::size_prior_of(&m),
        score_calibration: None,
        score_calibration_no_depth: None,
        body: ModelBody::Shape(m),
    }
}

/// The detections of `class` in `frame` by `models` alone, with the detector's defaults
/// (no unknown objects: the taught class alone is measured).
fn detect_class(
    models: Vec<LoadedModel>,
    grouping: Option<GroupingModel>,
    frame: &Frame,
) -> Result<Vec<DetBox>, String> {
    let mut reg = Registry::from_models(models).map_err(|e| e.to_string())?;
    reg.grouping = grouping;
    let params = DetectParams {
        unknown_objects: false,
        ..DetectParams::default()
    };
    Ok(detect(&reg, &[], frame, &params)
        .map_err(|e| e.to_string())?
        .detections
        .into_iter()
        .map(|d| DetBox {
            class: d.class,
            bbox: d.bbox,
            score: d.score,
        })
        .collect())
}

/// The models built from the views of the given ids (see [`leave_one_out_ap`]).
type BuildFn<'a> = dyn Fn(&[u64]) -> Result<Vec<LoadedModel>, String> + 'a;

/// Leave-one-frame-out AP of the class over the taught frames: each frame is detected by the
/// models `build` makes from the views of the other frames (given their ids; a frame with two
/// views of the object is held out whole, with both as its ground truth), with the
/// detector's defaults.
pub fn leave_one_out_ap(
    data: &TrainingSet,
    class: &str,
    grouping: Option<GroupingModel>,
    build: &BuildFn,
) -> Result<f32, String> {
    let mut frames = Vec::new();
    let mut names: Vec<&str> = data.frames.iter().map(|f| f.name.as_str()).collect();
    names.sort_unstable();
    names.dedup();
    for name in names {
        let views: Vec<&depthprior::chamfer::build::TrainFrame> =
            data.frames.iter().filter(|f| f.name == name).collect();
        let train: Vec<u64> = data
            .frames
            .iter()
            .filter(|f| f.name != name)
            .map(|f| f.id)
            .collect();
        let models = build(&train)?;
        let dets = if models.is_empty() {
            Vec::new()
        } else {
            detect_class(models, grouping, &views[0].frame)?
        };
        frames.push(FrameEval {
            gt: views
                .iter()
                .flat_map(|v| &v.objects)
                .map(|g| GtBox {
                    class: g.class.clone(),
                    bbox: g.bbox,
                    suspect: false,
                })
                .collect(),
            dets,
        });
    }
    let rep = evaluate(&frames, DEFAULT_IOU, &[class.to_string()]).map_err(|e| e.to_string())?;
    Ok(rep.mean_ap)
}

/// The chamfer model of `class` from the views `ids` of `data`, as a registry entry (none
/// when it cannot be built).
fn chamfer_from(
    data: &TrainingSet,
    ids: &[u64],
    class: &str,
    o: &TeachOptions,
) -> Vec<LoadedModel> {
    build_models(data, ids, &[class.to_string()], &o.build)
        .models
        .into_iter()
        .map(loaded)
        .collect()
}

/// The procedural rest: `n` dense table tops of every shipped class, rendered at VGA with
/// the mixed sensor models, and their segments' samples as background ([`as_rest`]).
fn rest_samples(n: usize, class: &str, p: &ShapeTrainParams) -> Result<Vec<ShapeSample>, String> {
    let cfg = TabletopConfig {
        seed: REST_SEED,
        layout: Layout::Dense,
        features: super::synth::parse_features(REST_SOLIDS)?,
        sensor: Sensor::Mixed,
        ..TabletopConfig::default()
    };
    let tops: Vec<TabletopFrame> = (0..n).map(|i| generate_tabletop(&cfg, i)).collect();
    let frames: Vec<Frame> = tops.iter().map(TabletopFrame::to_frame).collect();
    let objects: Vec<Vec<(String, BBox)>> = tops
        .iter()
        .map(|t| {
            t.objects
                .iter()
                .map(|o| (o.class.name().to_string(), o.bbox))
                .collect()
        })
        .collect();
    let train: Vec<ShapeTrainFrame> = frames
        .iter()
        .zip(&objects)
        .map(|(frame, objects)| ShapeTrainFrame {
            frame,
            floor: None,
            objects,
            ignore: &[],
        })
        .collect();
    // The sensor models already give each frame its noise and holes.
    let q = ShapeTrainParams {
        depth_noise_copies: 0,
        ..p.clone()
    };
    Ok(as_rest(samples_per_frame(&train, &q).concat(), class))
}

/// The shape family's side of teaching: each view's samples, and the procedural rest.
struct ShapeTeaching {
    params: ShapeTrainParams,
    /// Samples per view, by the view's id in the training set.
    per_view: BTreeMap<u64, Vec<ShapeSample>>,
    rest: Vec<ShapeSample>,
}

impl ShapeTeaching {
    fn new(
        data: &TrainingSet,
        class: &str,
        rest_frames: usize,
        grouping: Option<GroupingModel>,
    ) -> Result<ShapeTeaching, String> {
        let mut params = ShapeTrainParams::default();
        params.scene.segments.grouping = grouping;
        let objects: Vec<Vec<(String, BBox)>> = data
            .frames
            .iter()
            .map(|f| {
                f.objects
                    .iter()
                    .map(|o| (o.class.clone(), o.bbox))
                    .collect()
            })
            .collect();
        let views: Vec<ShapeTrainFrame> = data
            .frames
            .iter()
            .zip(&objects)
            .map(|(f, objects)| ShapeTrainFrame {
                frame: &f.frame,
                floor: None,
                objects,
                ignore: &[],
            })
            .collect();
        let per_view = data
            .frames
            .iter()
            .map(|f| f.id)
            .zip(samples_per_frame(&views, &params))
            .collect();
        let rest = rest_samples(rest_frames, class, &params)?;
        Ok(ShapeTeaching {
            params,
            per_view,
            rest,
        })
    }

    /// The shape model from the views `ids`.
    fn model(&self, ids: &[u64], class: &str) -> Result<ShapeModel, String> {
        let views: Vec<ShapeSample> = ids
            .iter()
            .flat_map(|id| self.per_view.get(id).into_iter().flatten().cloned())
            .collect();
        teach_shape(&views, &self.rest, class, &self.params)
            .map(|(m, _)| m)
            .map_err(|e| e.to_string())
    }
}

/// Write the taught frames, with the masks found, as a COCO-with-depth dataset.
fn save_dataset(
    out: &Path,
    class: &str,
    data: &TrainingSet,
    rgbs: &[&image::RgbImage],
) -> Result<(), String> {
    let info = json!({
        "description": format!("frames of {class:?} given to depthprior teach; masks are the depth segments it found"),
        "generator": "depthprior teach",
        "generator_version": env!("CARGO_PKG_VERSION"),
        "bbox_convention": "COCO [x, y, width, height] in pixels; the tight box of the mask found",
    });
    let mut w = DatasetWriter::create(out, info, vec![Category::new(1, class)])
        .map_err(|e| e.to_string())?;
    for (i, (tf, rgb)) in data.frames.iter().zip(rgbs).enumerate() {
        let (fw, fh) = (tf.frame.gray.width as u32, tf.frame.gray.height as u32);
        let obj = &tf.objects[0];
        let mask = obj.mask.as_ref().ok_or("a taught view has a mask")?;
        let img = image::GrayImage::from_fn(fw, fh, |x, y| {
            image::Luma([if mask[(y * fw + x) as usize] != 0 {
                2
            } else {
                0
            }])
        });
        let mut extra = serde_json::Map::new();
        extra.insert("subset".into(), json!("teach"));
        extra.insert("source_file".into(), json!(tf.name));
        w.add_frame(NewFrame {
            name: &format!("teach{i:04}"),
            rgb,
            depth: tf.frame.depth.as_ref(),
            depth_scale: 0.001,
            camera: Some(tf.frame.camera),
            mask: Some(&img),
            annotations: vec![NewAnnotation {
                category_id: 1,
                bbox: obj.bbox,
                suspect: false,
                mask_value: Some(2),
                n_parts: Some(1),
                area: None,
                extra: serde_json::Map::new(),
            }],
            extra,
        })
        .map_err(|e| e.to_string())?;
    }
    w.finish().map(|_| ()).map_err(|e| e.to_string())
}

/// The grouping the scene stage uses: `--grouping`, else `grouping.json` in `--out` when it
/// exists.
fn grouping_of(a: &TeachArgs) -> Result<Option<GroupingModel>, String> {
    let file = match &a.grouping {
        Some(f) => f.clone(),
        None => {
            let g = a.out.join(depthprior::model::grouping_file::GROUPING_FILE);
            if !g.exists() {
                return Ok(None);
            }
            g
        }
    };
    depthprior::model::load_grouping(&file)
        .map(Some)
        .map_err(|e| format!("--grouping: {e}"))
}

/// The taught half of `--test-half`: the distinct frames in file-name order, the
/// even-numbered ones (the first, third, ...).
fn taught_half(frames: Vec<(TeachFrame, image::RgbImage)>) -> Vec<(TeachFrame, image::RgbImage)> {
    let mut names: Vec<String> = frames.iter().map(|(f, _)| f.name.clone()).collect();
    names.sort_unstable();
    names.dedup();
    let taught = |n: &str| {
        names
            .binary_search_by(|k| k.as_str().cmp(n))
            .is_ok_and(|i| i % 2 == 0)
    };
    frames
        .into_iter()
        .filter(|(f, _)| taught(&f.name))
        .collect()
}

/// A held-out frame of `--test-half`: the frame, its boxes of the class, and whether it
/// shows the class.
struct Held {
    frame: Frame,
    gt: Vec<GtBox>,
    shows: bool,
}

/// Every frame of the dataset in `dir` not named in `taught`, with its boxes of `class`
/// (doubtful ones as doubtful).
fn held_frames(dir: &Path, class: &str, taught: &[&str]) -> Result<Vec<Held>, String> {
    let ds = Dataset::load(dir).map_err(|e| e.to_string())?;
    let mut out = Vec::new();
    for rec in &ds.images {
        if taught.contains(&rec.file_name.as_str()) {
            continue;
        }
        let gt: Vec<GtBox> = ds
            .annotations_of(rec.id)
            .into_iter()
            .filter(|a| ds.class_name(a.category_id) == Some(class))
            .map(|a| GtBox {
                class: class.to_string(),
                bbox: a.bbox(),
                suspect: a.suspect,
            })
            .collect();
        out.push(Held {
            frame: ds.load_frame(rec).map_err(|e| e.to_string())?,
            shows: gt.iter().any(|g| !g.suspect),
            gt,
        });
    }
    Ok(out)
}

/// AP of `class` on held-out frames with their true boxes, detected by `models` alone.
fn held_out_ap(
    held: &[&Held],
    models: &[LoadedModel],
    grouping: Option<GroupingModel>,
    class: &str,
) -> Result<f32, String> {
    let mut frames = Vec::new();
    for h in held {
        frames.push(FrameEval {
            gt: h.gt.clone(),
            dets: detect_class(models.to_vec(), grouping, &h.frame)?,
        });
    }
    let rep = evaluate(&frames, DEFAULT_IOU, &[class.to_string()]).map_err(|e| e.to_string())?;
    Ok(rep.mean_ap)
}

/// Run the subcommand.
pub fn run(a: TeachArgs) -> Result<(), String> {
    if !valid_name(&a.class) {
        return Err(format!(
            "--class {:?}: use letters, digits, '-', '_' and '.', at most 64 characters",
            a.class
        ));
    }
    if a.rest_frames > 200 {
        return Err(format!(
            "--rest-frames: at most 200 procedural frames (got {})",
            a.rest_frames
        ));
    }
    let path = a.out.join(format!("{}.chamfer.json", a.class));
    let shape_path = a.out.join(format!("{}.shape.json", a.class));
    for p in [&path, &shape_path] {
        if p.exists() && !a.force && (p == &path || a.shape != ShapeChoice::Never) {
            return Err(format!(
                "{} exists; pass --force to replace it",
                p.display()
            ));
        }
    }
    let grouping = grouping_of(&a)?;
    let given = match (&a.frames, &a.dataset) {
        (Some(d), _) => frames_dir(&a, d)?,
        (None, Some(d)) => frames_dataset(&a.class, d)?,
        (None, None) => return Err("give --frames DIR or --dataset DIR".into()),
    };
    let (given, held) = match (&a.dataset, a.test_half) {
        (Some(dir), true) => {
            let t = taught_half(given);
            let names: Vec<&str> = t.iter().map(|(f, _)| f.name.as_str()).collect();
            let h = held_frames(dir, &a.class, &names)?;
            if !h.iter().any(|h| h.shows) {
                return Err(format!(
                    "--test-half: fewer than 2 frames show {:?}; nothing is left to test on",
                    a.class
                ));
            }
            (t, h)
        }
        _ => (given, Vec::new()),
    };
    let (frames, rgbs): (Vec<TeachFrame>, Vec<image::RgbImage>) = given.into_iter().unzip();
    let mut o = TeachOptions::default();
    o.build.views = a.views;
    o.scene.segments.grouping = grouping;
    let taught = teach(&frames, &a.class, &o)?;
    for e in &taught.skipped {
        eprintln!("skipped: {e}");
    }
    // A dataset frame with several boxes of the class gives several views.
    let mut distinct: Vec<&str> = frames.iter().map(|f| f.name.as_str()).collect();
    distinct.sort_unstable();
    distinct.dedup();
    println!(
        "{} views of {:?} from {} frames:",
        taught.views.len(),
        a.class,
        distinct.len()
    );
    for v in &taught.views {
        println!(
            "  {}: box [{:.0}, {:.0}, {:.0}, {:.0}], {} px{}, {:.3} m tall, footprint {:.3} × {:.3} m",
            v.name,
            v.bbox.x0,
            v.bbox.y0,
            v.bbox.width(),
            v.bbox.height(),
            v.pixels,
            v.rough_iou
                .map_or(String::new(), |i| format!(" (IoU {i:.2} with the rough box)")),
            v.height_above_support_m,
            v.extent_m[0],
            v.extent_m[1]
        );
    }
    for w in view_warnings(&taught.views, MIN_VIEWS_FOR_CV) {
        eprintln!("warning: {w}");
    }
    let m = taught.build.models[0].clone();
    println!(
        "chamfer model: {} templates (mirrors included), size prior {:.3} ± {:.3} m, calibration alpha0 {:.3} alpha1 {:.3}",
        m.templates.len(),
        m.size_prior.mu_m,
        m.size_prior.sigma_m,
        m.logistic.alpha0,
        m.logistic.alpha1
    );
    let all_ids: Vec<u64> = taught.training.frames.iter().map(|f| f.id).collect();
    // The shape family: the model from every view, or why there is none.
    let shape = if a.shape == ShapeChoice::Never {
        None
    } else {
        let st = ShapeTeaching::new(&taught.training, &a.class, a.rest_frames, grouping)?;
        match st.model(&all_ids, &a.class) {
            Ok(sm) => {
                println!(
                    "shape model: {} stumps, size prior {:.3} ± {:.3} m, against {} segments of the views and {} of {} procedural table tops",
                    sm.stumps.stumps.len(),
                    sm.size.map_or(0.0, |g| g.mu),
                    sm.size.map_or(0.0, |g| g.sigma),
                    st.per_view.values().map(Vec::len).sum::<usize>(),
                    st.rest.len(),
                    a.rest_frames
                );
                Some((st, sm))
            }
            Err(e) if a.shape == ShapeChoice::Always => return Err(format!("shape model: {e}")),
            Err(e) => {
                println!("no shape model: {e}");
                None
            }
        }
    };
    // Leave one frame out, each family, then the choice.
    let mut loo = json!({});
    let write_shape = if taught.views.len() >= MIN_VIEWS_FOR_CV {
        let cap = leave_one_out_ap(&taught.training, &a.class, grouping, &|ids| {
            Ok(chamfer_from(&taught.training, ids, &a.class, &o))
        })?;
        loo["chamfer"] = json!(cap);
        println!(
            "leave-one-out AP, frame by frame, over the {} views (IoU 0.5): chamfer {cap:.3}",
            taught.views.len()
        );
        match &shape {
            Some((st, _)) => {
                let sap = leave_one_out_ap(&taught.training, &a.class, grouping, &|ids| {
                    Ok(st
                        .model(ids, &a.class)
                        .ok()
                        .map(shape_loaded)
                        .into_iter()
                        .collect())
                })?;
                loo["shape"] = json!(sap);
                println!("leave-one-out AP, shape {sap:.3}");
                a.shape == ShapeChoice::Always || sap >= cap
            }
            None => false,
        }
    } else {
        println!(
            "({} views: at least {MIN_VIEWS_FOR_CV} give a leave-one-out AP)",
            taught.views.len()
        );
        shape.is_some()
    };
    let frames_used: Vec<String> = taught.views.iter().map(|v| v.name.clone()).collect();
    let prov = json!({
        "built_by": "depthprior teach",
        "frames": frames_used,
        "masks": "depth segments inside the rough boxes (or the frame's one object), never drawn by hand",
        "leave_one_frame_out_ap": loo,
    });
    let f = to_file(&a.class, "1", &m, prov.clone());
    validate(&path.display().to_string(), &f).map_err(|e| e.to_string())?;
    std::fs::create_dir_all(&a.out).map_err(|e| format!("{}: {e}", a.out.display()))?;
    std::fs::write(&path, serde_json::to_string(&f).expect("json"))
        .map_err(|e| format!("{}: {e}", path.display()))?;
    println!("wrote {}", path.display());
    match (&shape, write_shape) {
        (Some((st, sm)), true) => {
            let mut training = prov;
            training["one_against_the_rest"] = json!({
                "examples": "the views' segments that match the object's box (IoU ≥ 0.5); their other segments are background",
                "rest": format!(
                    "{} procedural table tops of every shipped class (synth --tabletop dense --seed {REST_SEED} --solids {REST_SOLIDS} --sensor mixed), as background",
                    a.rest_frames
                ),
                "rest_samples": st.rest.len(),
                "grouping": grouping.is_some(),
            });
            let doc = shape_file::to_json(sm, &format!("{}-shape", a.class), "1", training);
            shape_file::from_json(
                &shape_path.display().to_string(),
                doc.clone(),
                String::new(),
            )
            .map_err(|e| e.to_string())?;
            std::fs::write(&shape_path, serde_json::to_string(&doc).expect("json"))
                .map_err(|e| format!("{}: {e}", shape_path.display()))?;
            println!(
                "wrote {} (it answers region searches; the chamfer model answers window searches)",
                shape_path.display()
            );
        }
        (Some(_), false) => {
            println!(
                "no shape model written: the chamfer model scored better leaving one frame out"
            );
            if shape_path.exists() {
                std::fs::remove_file(&shape_path)
                    .map_err(|e| format!("{}: {e}", shape_path.display()))?;
                println!("removed the earlier {}", shape_path.display());
            }
        }
        (None, _) => {}
    }
    println!("(a running server picks the models up on SIGHUP or POST /v1/models/reload)");
    if !held.is_empty() {
        let chamfer = vec![loaded(m.clone())];
        let showing: Vec<&Held> = held.iter().filter(|h| h.shows).collect();
        let every: Vec<&Held> = held.iter().collect();
        for (what, set) in [("that show it", showing), ("of the dataset", every)] {
            let cap = held_out_ap(&set, &chamfer, grouping, &a.class)?;
            let mut line = format!(
                "held-out AP on the other {} frames {what} (IoU 0.5): chamfer {cap:.3}",
                set.len()
            );
            if let Some((_, sm)) = &shape {
                let sap = held_out_ap(&set, &[shape_loaded(sm.clone())], grouping, &a.class)?;
                let mut both = chamfer.clone();
                both.push(shape_loaded(sm.clone()));
                let bap = held_out_ap(&set, &both, grouping, &a.class)?;
                line += &format!(", shape {sap:.3}, both (shape in regions) {bap:.3}");
            }
            println!(
                "{line}; as written: {}",
                if write_shape { "both" } else { "chamfer" }
            );
        }
    }
    if let Some(dir) = &a.save_dataset {
        // A taught frame's id is its index among the frames given.
        let kept: Vec<&image::RgbImage> = taught
            .training
            .frames
            .iter()
            .map(|t| &rgbs[t.id as usize])
            .collect();
        save_dataset(dir, &a.class, &taught.training, &kept)?;
        println!("wrote the taught frames as a dataset to {}", dir.display());
    }
    Ok(())
}
