//! `depthprior teach`: a new object's chamfer model from a few RGB-D frames, with no mask
//! drawn by hand (the object's mask is the depth segment inside each rough box; see
//! `depthprior::chamfer::teach`).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use depthprior::chamfer::build::{build_models, TrainingSet};
use depthprior::chamfer::teach::{teach, TeachFrame, TeachOptions};
use depthprior::chamfer::ChamferModel;
use depthprior::dataset::{Category, Dataset, DatasetWriter, NewAnnotation, NewFrame};
use depthprior::detect::{detect, DetectParams};
use depthprior::eval::{evaluate, DetBox, FrameEval, GtBox, DEFAULT_IOU};
use depthprior::geometry::BBox;
use depthprior::model::chamfer_file::{to_file, valid_name, validate};
use depthprior::model::{LoadedModel, Registry};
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
}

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

/// Leave-one-frame-out AP of the class over the taught frames: each frame is detected by a
/// model built from the views of the other frames (a frame with two views of the object is
/// held out whole, with both as its ground truth), with the detector's defaults.
pub fn leave_one_out_ap(data: &TrainingSet, class: &str, o: &TeachOptions) -> Result<f32, String> {
    let mut frames = Vec::new();
    let mut names: Vec<&str> = data.frames.iter().map(|f| f.name.as_str()).collect();
    names.sort_unstable();
    names.dedup();
    for name in names {
        let views: Vec<&depthprior::chamfer::build::TrainFrame> =
            data.frames.iter().filter(|f| f.name == name).collect();
        let held = views[0];
        let train: Vec<u64> = data
            .frames
            .iter()
            .filter(|f| f.name != name)
            .map(|f| f.id)
            .collect();
        let built = build_models(data, &train, &[class.to_string()], &o.build);
        let dets = match built.models.into_iter().next() {
            Some(m) => {
                let reg = Registry::from_models(vec![loaded(m)]).map_err(|e| e.to_string())?;
                // The taught class alone: no unknown objects in its AP.
                let params = DetectParams {
                    unknown_objects: false,
                    ..DetectParams::default()
                };
                detect(&reg, &[], &held.frame, &params)
                    .map_err(|e| e.to_string())?
                    .detections
                    .into_iter()
                    .map(|d| DetBox {
                        class: d.class,
                        bbox: d.bbox,
                        score: d.score,
                    })
                    .collect()
            }
            None => Vec::new(),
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

/// Run the subcommand.
pub fn run(a: TeachArgs) -> Result<(), String> {
    if !valid_name(&a.class) {
        return Err(format!(
            "--class {:?}: use letters, digits, '-', '_' and '.', at most 64 characters",
            a.class
        ));
    }
    let path = a.out.join(format!("{}.chamfer.json", a.class));
    if path.exists() && !a.force {
        return Err(format!(
            "{} exists; pass --force to replace it",
            path.display()
        ));
    }
    let given = match (&a.frames, &a.dataset) {
        (Some(d), _) => frames_dir(&a, d)?,
        (None, Some(d)) => frames_dataset(&a.class, d)?,
        (None, None) => return Err("give --frames DIR or --dataset DIR".into()),
    };
    let (frames, rgbs): (Vec<TeachFrame>, Vec<image::RgbImage>) = given.into_iter().unzip();
    let mut o = TeachOptions::default();
    o.build.views = a.views;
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
    let m = taught.build.models[0].clone();
    println!(
        "model: {} templates (mirrors included), size prior {:.3} ± {:.3} m, calibration alpha0 {:.3} alpha1 {:.3}",
        m.templates.len(),
        m.size_prior.mu_m,
        m.size_prior.sigma_m,
        m.logistic.alpha0,
        m.logistic.alpha1
    );
    if taught.views.len() >= MIN_VIEWS_FOR_CV {
        let ap = leave_one_out_ap(&taught.training, &a.class, &o)?;
        println!(
            "leave-one-out AP, frame by frame, over the {} views (IoU 0.5): {ap:.3}",
            taught.views.len()
        );
    } else {
        println!(
            "({} views: at least {MIN_VIEWS_FOR_CV} give a leave-one-out AP)",
            taught.views.len()
        );
    }
    let prov = json!({
        "built_by": "depthprior teach",
        "frames": taught.views.iter().map(|v| v.name.clone()).collect::<Vec<_>>(),
        "masks": "depth segments inside the rough boxes (or the frame's one object), never drawn by hand",
    });
    let f = to_file(&a.class, "1", &m, prov);
    validate(&path.display().to_string(), &f).map_err(|e| e.to_string())?;
    std::fs::create_dir_all(&a.out).map_err(|e| format!("{}: {e}", a.out.display()))?;
    std::fs::write(&path, serde_json::to_string(&f).expect("json"))
        .map_err(|e| format!("{}: {e}", path.display()))?;
    println!(
        "wrote {} (a running server picks it up on SIGHUP or POST /v1/models/reload)",
        path.display()
    );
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
