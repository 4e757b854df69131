//! Helpers shared by subcommands: reading frames from files, JSON of detections.

use std::path::{Path, PathBuf};

use depthprior::detect::DetectOutput;
use depthprior::geometry::{Camera, PartialCamera};
use depthprior::raster::decode::{decode_depth, decode_image, DepthSpec, Limits};
use depthprior::raster::{Depth, Frame, Gray};
use depthprior::server::dto::{CameraDto, DetectionDto, SceneSummary, WarningDto};
use serde_json::{json, Value};

/// Read a file, naming it in the error.
pub fn read(path: &Path) -> Result<Vec<u8>, String> {
    std::fs::read(path).map_err(|e| format!("{}: {e}", path.display()))
}

/// Camera flags of `detect`.
#[derive(clap::Args, Debug, Clone)]
pub struct CameraArgs {
    /// Focal length x, pixels (default: --fy if given, else 525 scaled to the image width, the
    /// Kinect / OpenNI value). Required with --disparity.
    #[arg(long)]
    pub fx: Option<f32>,
    /// Focal length y, pixels (default: --fx if given, else as --fx).
    #[arg(long)]
    pub fy: Option<f32>,
    /// Principal point x, pixels (default: image centre).
    #[arg(long)]
    pub cx: Option<f32>,
    /// Principal point y, pixels (default: image centre).
    #[arg(long)]
    pub cy: Option<f32>,
}

impl CameraArgs {
    /// The camera for an image of this size (defaults: [`Camera::with_defaults`]) and the
    /// names of the defaulted values.
    pub fn camera(
        &self,
        width: usize,
        height: usize,
    ) -> Result<(Camera, Vec<&'static str>), String> {
        let given = PartialCamera {
            fx: self.fx,
            fy: self.fy,
            cx: self.cx,
            cy: self.cy,
        };
        let (c, defaulted) =
            Camera::with_defaults(given, width, height).map_err(|e| format!("--{e}"))?;
        if defaulted.iter().any(|n| n.starts_with('f')) {
            eprintln!(
                "note: {} not given; using fx = {:.1}, fy = {:.1} px",
                defaulted
                    .iter()
                    .filter(|n| n.starts_with('f'))
                    .map(|n| format!("--{n}"))
                    .collect::<Vec<_>>()
                    .join(", "),
                c.fx,
                c.fy
            );
        }
        Ok((c, defaulted))
    }
}

/// A frame loaded from files, with what the command line defaulted.
pub struct LoadedFrame {
    /// The frame.
    pub frame: Frame,
    /// The decoded image (for overlays).
    pub rgb: image::RgbImage,
    /// Intrinsics not given on the command line: any of `fx`, `fy`, `cx`, `cy`.
    pub defaulted: Vec<&'static str>,
}

/// Check the depth flags before reading any file: `--disparity` needs `--baseline-m` and
/// `--fx` (never a default focal length) and takes no `--depth-scale`; `--baseline-m` goes
/// with `--disparity` only.
pub fn check_depth_flags(
    depth: Option<&PathBuf>,
    depth_scale: Option<f32>,
    disparity: Option<&PathBuf>,
    baseline_m: Option<f32>,
    fx: Option<f32>,
) -> Result<(), String> {
    match (depth, disparity) {
        (Some(_), Some(_)) => Err("give --depth or --disparity, not both".into()),
        (None, Some(_)) if baseline_m.is_none() || fx.is_none() => Err(
            "--disparity needs both --fx (pixels) and --baseline-m (metres): z = fx · baseline / disparity"
                .into(),
        ),
        (None, Some(_)) if depth_scale.is_some() => Err(
            "--depth-scale applies to --depth, not to --disparity (disparity is read in pixels as stored)"
                .into(),
        ),
        (_, None) if baseline_m.is_some() => {
            Err("--baseline-m goes with --disparity (a disparity map), not with --depth".into())
        }
        _ => Ok(()),
    }
}

/// Load an image (+ optional depth or disparity) into a frame.
pub fn load_frame(
    image: &Path,
    depth: Option<&PathBuf>,
    depth_scale: Option<f32>,
    disparity: Option<&PathBuf>,
    baseline_m: Option<f32>,
    cam: &CameraArgs,
) -> Result<LoadedFrame, String> {
    check_depth_flags(depth, depth_scale, disparity, baseline_m, cam.fx)?;
    let limits = Limits::default();
    let rgb =
        decode_image(&read(image)?, &limits).map_err(|e| format!("{}: {e}", image.display()))?;
    let gray = Gray::from_rgb(&rgb);
    let (camera, defaulted) = cam.camera(gray.width, gray.height)?;
    // Only the focal length given on the command line: disparity must not use a default.
    let spec = DepthSpec {
        depth_scale,
        baseline_m,
        fx: cam.fx,
    };
    let depth: Option<Depth> = match depth.or(disparity) {
        Some(p) => Some(
            decode_depth(&read(p)?, &spec, &limits).map_err(|e| format!("{}: {e}", p.display()))?,
        ),
        None => None,
    };
    let frame = Frame::new(gray, depth, camera)
        .map_err(|e| e.to_string())?
        .with_color(rgb.clone());
    Ok(LoadedFrame {
        frame,
        rgb,
        defaulted,
    })
}

/// The `detect` command's output document: the detections (with their segment masks, COCO
/// RLE, when `masks` is set) and the scene fields of the server's answer.
pub fn output_json(
    frame: &Frame,
    defaulted: &[&str],
    out: &DetectOutput,
    decode_ms: f64,
    masks: bool,
) -> Value {
    let (w, h) = (frame.gray.width, frame.gray.height);
    let scene = SceneSummary::from(out);
    let detections: Vec<DetectionDto> = out
        .detections
        .iter()
        .map(|d| DetectionDto::with_mask(d, out.scene.as_deref(), masks, w, h))
        .collect();
    json!({
        "image": {"width": w, "height": h},
        "camera": CameraDto::new(&frame.camera, defaulted),
        "warnings": out.warnings.iter().map(WarningDto::from).collect::<Vec<_>>(),
        "search": scene.search,
        "support_planes": scene.support_planes,
        "segments_found": scene.segments_found,
        "detections": detections,
        "timing_ms": {
            "decode": decode_ms,
            "features": out.timing.features_ms,
            "scene": out.timing.scene_ms,
            "search": out.timing.search_ms,
            "nms": out.timing.nms_ms,
        },
        "windows": {
            "enumerated": out.stats.windows,
            "pruned_by_prior": out.stats.pruned_by_prior,
            "unreachable": out.stats.unreachable,
            "evaluated": out.stats.evaluated,
            "early_exits": out.stats.early_exits,
        },
    })
}

/// Decode every frame of a dataset, with its objects and their masks, into memory.
pub fn training_set(
    ds: &depthprior::dataset::Dataset,
) -> Result<depthprior::chamfer::build::TrainingSet, String> {
    use depthprior::chamfer::build::{TrainFrame, TrainObject, TrainingSet};
    let mut frames = Vec::new();
    for rec in &ds.images {
        let frame = ds.load_frame(rec).map_err(|e| e.to_string())?;
        let mask = ds.load_mask(rec).map_err(|e| e.to_string())?;
        let objects = ds
            .annotations_of(rec.id)
            .into_iter()
            .filter_map(|a| {
                let class = ds.class_name(a.category_id)?.to_string();
                let m = match (&mask, a.mask_value) {
                    (Some(m), Some(v)) => {
                        Some(m.pixels().map(|p| u8::from(p[0] as u32 == v)).collect())
                    }
                    _ => None,
                };
                Some(TrainObject {
                    class,
                    bbox: a.bbox(),
                    suspect: a.suspect,
                    n_parts: a.n_parts.unwrap_or(1),
                    mask: m,
                })
            })
            .collect();
        let name = std::path::Path::new(&rec.file_name)
            .file_stem()
            .and_then(|s| s.to_str())
            .unwrap_or("frame")
            .to_string();
        frames.push(TrainFrame {
            id: rec.id,
            name,
            frame,
            objects,
        });
    }
    Ok(TrainingSet { frames })
}

/// Each frame's support plane, fitted (least squares) on the dataset mask's pixels of value
/// `mask_value` (mosd-learn: 1 = the table), keyed by image id. Frames without a mask, without
/// depth or with too few valid pixels there are absent (the detector then estimates the plane
/// with RANSAC).
pub fn support_planes(
    ds: &depthprior::dataset::Dataset,
    data: &depthprior::chamfer::build::TrainingSet,
    mask_value: u8,
) -> Result<std::collections::HashMap<u64, depthprior::geometry::Plane>, String> {
    let mut out = std::collections::HashMap::new();
    for tf in &data.frames {
        let (Some(rec), Some(depth)) = (ds.images.iter().find(|r| r.id == tf.id), &tf.frame.depth)
        else {
            continue;
        };
        if let Some(mask) = ds.load_mask(rec).map_err(|e| e.to_string())? {
            let px = mask
                .enumerate_pixels()
                .filter(|(_, _, p)| p[0] == mask_value)
                .map(|(x, y, _)| (x as usize, y as usize));
            if let Ok(f) = depthprior::scene::plane::fit_pixels(depth, &tf.frame.camera, px) {
                out.insert(tf.id, f.plane);
            }
        }
    }
    Ok(out)
}

/// Training frames for a boosted cascade of `class`: the frames with ids in `ids`, each with
/// every box of the class (suspect ones too: they are the class, only hard to see) and its
/// support plane if known.
pub fn boost_images(
    data: &depthprior::chamfer::build::TrainingSet,
    planes: &std::collections::HashMap<u64, depthprior::geometry::Plane>,
    class: &str,
    ids: &[u64],
) -> Vec<depthprior::boost::train::TrainImage> {
    data.frames
        .iter()
        .filter(|f| ids.contains(&f.id))
        .map(|f| depthprior::boost::train::TrainImage {
            frame: f.frame.clone(),
            boxes: f
                .objects
                .iter()
                .filter(|o| o.class == class)
                .map(|o| o.bbox)
                .collect(),
            plane: planes.get(&f.id).copied(),
        })
        .collect()
}

/// A progress bar on stderr for `total` steps of `phase` (drawn only on a terminal, so logs
/// and CI output stay plain), in the style of `train`'s bars.
pub fn progress_bar(phase: &str, total: u64) -> indicatif::ProgressBar {
    let b = indicatif::ProgressBar::new(total);
    b.set_style(
        indicatif::ProgressStyle::with_template(
            "{prefix:>10} [{bar:40}] {pos}/{len} {elapsed_precise}",
        )
        .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar())
        .progress_chars("=> "),
    );
    b.set_prefix(phase.to_string());
    b
}

/// Which pieces `--pieces` lowers or drops (see [`depthprior::detect::PieceRule`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Pieces {
    /// A piece of a better detection of any class, its score lowered (the default).
    SoftAcross,
    /// A piece of a better detection of its own class, its score lowered.
    SoftSameClass,
    /// A piece of a better detection of any class, dropped.
    Across,
    /// A piece of a better detection of its own class, dropped.
    SameClass,
    /// None: every piece is kept as scored.
    Off,
}

impl Pieces {
    /// The detector's rule, with the share `share`.
    pub fn rule(self, share: f32) -> Option<depthprior::detect::PieceRule> {
        let (across_classes, soft) = match self {
            Pieces::SoftAcross => (true, true),
            Pieces::SoftSameClass => (false, true),
            Pieces::Across => (true, false),
            Pieces::SameClass => (false, false),
            Pieces::Off => return None,
        };
        Some(depthprior::detect::PieceRule {
            share,
            across_classes,
            soft,
        })
    }
}

/// `--pieces`: `soft-across`, `soft-same-class`, `across`, `same-class` or `off`.
pub fn parse_pieces(s: &str) -> Result<Pieces, String> {
    match s {
        "soft-across" => Ok(Pieces::SoftAcross),
        "soft-same-class" => Ok(Pieces::SoftSameClass),
        "across" => Ok(Pieces::Across),
        "same-class" => Ok(Pieces::SameClass),
        "off" => Ok(Pieces::Off),
        _ => Err(format!(
            "--pieces must be soft-across, soft-same-class, across, same-class or off (got {s:?})"
        )),
    }
}

/// `--piece-share`: a share in (0, 1].
pub fn parse_piece_share(s: &str) -> Result<f32, String> {
    let v: f32 = s
        .parse()
        .map_err(|_| format!("--piece-share must be a number in (0, 1] (got {s:?})"))?;
    if v > 0.0 && v <= 1.0 {
        Ok(v)
    } else {
        Err(format!("--piece-share must be in (0, 1] (got {s})"))
    }
}
