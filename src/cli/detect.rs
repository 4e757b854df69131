//! `depthprior detect`: one frame in, JSON detections out.

use std::path::PathBuf;
use std::time::Instant;

use depthprior::detect::{detect, DetectParams, Fusion, RegionModels, SearchMode, FUSION_VALUES};
use depthprior::model::Registry;
use depthprior::prior::{PriorForm, SizeDimension, SizePrior};

use super::common::{load_frame, output_json, CameraArgs};

/// Detect objects in one image (+ aligned depth) and print JSON to stdout.
#[derive(clap::Args, Debug)]
pub struct DetectArgs {
    /// Model files or directories of them.
    #[arg(long, num_args = 1.., default_value = "models")]
    pub models: Vec<PathBuf>,
    /// The image: PNG, JPEG, PGM/PPM or TIFF.
    #[arg(long)]
    pub image: PathBuf,
    /// Aligned depth: 16-bit PNG, 32-bit float TIFF (metres) or .npy.
    #[arg(long)]
    pub depth: Option<PathBuf>,
    /// Metres per unit of integer depth (default 0.001, millimetres); not with --disparity.
    #[arg(long)]
    pub depth_scale: Option<f32>,
    /// Disparity in pixels instead of depth (PFM, or any depth format); needs --baseline-m and
    /// --fx.
    #[arg(long)]
    pub disparity: Option<PathBuf>,
    /// Stereo baseline, metres: z = fx · baseline / disparity (with --disparity).
    #[arg(long)]
    pub baseline_m: Option<f32>,
    #[command(flatten)]
    pub camera: CameraArgs,
    /// Appearance only: no depth priors, no depth-guided pruning.
    #[arg(long)]
    pub no_prior: bool,
    /// Use the paper's Gaussian density instead of the peak-normalised prior.
    #[arg(long)]
    pub density_prior: bool,
    /// Drop detections scoring below this, in [0, 1].
    #[arg(long, default_value_t = DetectParams::default().min_score)]
    pub min_score: f32,
    /// Keep at most this many detections.
    #[arg(long, default_value_t = DetectParams::default().max_detections)]
    pub max_detections: usize,
    /// NMS IoU.
    #[arg(long, default_value_t = DetectParams::default().nms_iou)]
    pub nms_iou: f32,
    /// Where to look: auto (the object segments depth finds on a support surface, else
    /// everywhere), regions (only around those segments) or windows (the full sliding-window
    /// search).
    #[arg(long, default_value = DetectParams::default().search.name(), value_parser = parse_search)]
    pub search: SearchMode,
    /// Which models score the segments of a region search: segment-first (a class with a
    /// shape model is scored by it alone; its chamfer models search only in the window
    /// fallback) or all (every model; a class's detections are fused).
    #[arg(long, default_value = DetectParams::default().region_models.name(), value_parser = crate::cli::eval::parse_region_models)]
    pub region_models: RegionModels,
    /// How a class's models are combined: auto (the learned fusion of a loaded fusion.json
    /// for the classes it covers, noisy-or for the others), noisy-or (even where a
    /// fusion.json covers the class), learned (as auto, refused without a loaded
    /// fusion.json) or none (one NMS across the class's models).
    #[arg(long, default_value = DetectParams::default().fusion.name(), value_parser = parse_fusion)]
    pub fusion: Fusion,
    /// Keep each detection's own window box instead of snapping it to its segment's box.
    #[arg(long)]
    pub no_snap: bool,
    /// Add each detection's segment mask (COCO RLE over the whole image) to the output.
    #[arg(long)]
    pub masks: bool,
    /// A size prior of your own for a class, replacing its models' prior on the real height
    /// of the object's box: `CLASS=MEAN,SD` or `CLASS=MIN..MAX` in metres (a range is read as
    /// mean = its middle, sd = a quarter of its width). Repeatable.
    #[arg(long, value_parser = parse_size_prior)]
    pub size_prior: Vec<(String, SizePrior)>,
    /// Do not answer the object segments that no classed detection claims as class
    /// `object` (unknown objects are on by default).
    #[arg(long)]
    pub no_unknown_objects: bool,
    /// Keep only these classes (comma-separated; `object` for the unknown objects). A name
    /// that no loaded model detects, other than `object`, is refused.
    #[arg(long, value_delimiter = ',')]
    pub classes: Vec<String>,
    /// Run only the models of these families (comma-separated: image, shape, chamfer,
    /// boost; `image` is the onnx image models). A name that is not one of those, or a
    /// family no loaded model is of, is refused.
    #[arg(long, value_delimiter = ',')]
    pub families: Vec<String>,
    /// In a region search, keep an image model's box that no object segment backs (scored
    /// by the image alone), rather than dropping it.
    #[arg(long)]
    pub keep_untied: bool,
    /// What becomes of a detection whose segment is a piece of a better one's:
    /// `soft-across` (its score times 1 − the whole's; the default), `soft-same-class`,
    /// `across` or `same-class` (dropped), or `off` (kept as scored).
    #[arg(long, value_parser = super::common::parse_pieces, default_value = "soft-across")]
    pub pieces: super::common::Pieces,
    /// The share of a piece's pixels that must lie in the whole's segment, in (0, 1].
    #[arg(long, default_value_t = 0.9, value_parser = super::common::parse_piece_share)]
    pub piece_share: f32,
    /// Also write the image with the object segments tinted and the boxes, labels and scores
    /// drawn on it.
    #[arg(long)]
    pub annotate: Option<PathBuf>,
}

/// A `--fusion` value.
pub fn parse_fusion(s: &str) -> Result<Fusion, String> {
    Fusion::parse(s).ok_or_else(|| format!("--fusion must be one of {FUSION_VALUES} (got {s:?})"))
}

/// A `--size-prior` value: `CLASS=MEAN,SD` or `CLASS=MIN..MAX`, metres in (0, 10].
pub fn parse_size_prior(s: &str) -> Result<(String, SizePrior), String> {
    let (class, v) = s
        .split_once('=')
        .ok_or_else(|| format!("{s:?}: write CLASS=MEAN,SD or CLASS=MIN..MAX (metres)"))?;
    let num = |t: &str| -> Result<f32, String> {
        let x: f32 = t
            .trim()
            .parse()
            .map_err(|_| format!("{s:?}: {t:?} is not a number"))?;
        if x.is_finite() && x > 0.0 && x <= 10.0 {
            Ok(x)
        } else {
            Err(format!("{s:?}: sizes must be in (0, 10] metres (got {t})"))
        }
    };
    let (mu, sigma) = if let Some((lo, hi)) = v.split_once("..") {
        let (lo, hi) = (num(lo)?, num(hi)?);
        if lo >= hi {
            return Err(format!("{s:?}: MIN must be below MAX"));
        }
        (0.5 * (lo + hi), 0.25 * (hi - lo))
    } else if let Some((m, sd)) = v.split_once(',') {
        (num(m)?, num(sd)?)
    } else {
        return Err(format!(
            "{s:?}: write CLASS=MEAN,SD or CLASS=MIN..MAX (metres)"
        ));
    };
    Ok((
        class.trim().to_string(),
        SizePrior {
            dimension: SizeDimension::Height,
            mu_m: mu,
            sigma_m: sigma,
        },
    ))
}

/// A `--search` value: `auto`, `regions` or `windows`.
fn parse_search(s: &str) -> Result<SearchMode, String> {
    SearchMode::parse(s).ok_or_else(|| format!("{s:?} is not one of auto, regions, windows"))
}

/// Check user-facing parameter ranges, naming the flag and the limit.
pub fn check_params(min_score: f32, max_detections: usize, nms_iou: f32) -> Result<(), String> {
    if !(0.0..=1.0).contains(&min_score) {
        return Err(format!("--min-score must be in [0, 1] (got {min_score})"));
    }
    if !(1..=10_000).contains(&max_detections) {
        return Err(format!(
            "--max-detections must be in [1, 10000] (got {max_detections})"
        ));
    }
    if !(0.0..=1.0).contains(&nms_iou) {
        return Err(format!("--nms-iou must be in [0, 1] (got {nms_iou})"));
    }
    Ok(())
}

impl DetectArgs {
    /// The detector settings these flags ask for (the defaults are `DetectParams::default()`).
    pub fn params(&self) -> DetectParams {
        DetectParams {
            min_score: self.min_score,
            max_detections: self.max_detections,
            nms_iou: self.nms_iou,
            use_prior: !self.no_prior,
            prior_form: if self.density_prior {
                PriorForm::Density
            } else {
                PriorForm::PeakNormalized
            },
            search: self.search,
            region_models: self.region_models,
            fusion: self.fusion,
            snap_to_segment: !self.no_snap,
            size_priors: self.size_prior.iter().cloned().collect(),
            unknown_objects: !self.no_unknown_objects,
            classes: (!self.classes.is_empty()).then(|| self.classes.clone()),
            families: (!self.families.is_empty()).then(|| self.families.clone()),
            require_segment: !self.keep_untied,
            pieces: self.pieces.rule(self.piece_share),
            ..DetectParams::default()
        }
    }
}

/// Run the subcommand.
pub fn run(a: DetectArgs) -> Result<(), String> {
    check_params(a.min_score, a.max_detections, a.nms_iou)?;
    let registry = Registry::load_paths(&a.models).map_err(|e| e.to_string())?;
    for (class, _) in &a.size_prior {
        if !registry.models.iter().any(|m| &m.class == class) {
            return Err(format!(
                "--size-prior {class}=...: no loaded model detects class {class:?}"
            ));
        }
    }
    depthprior::detect::unknown::check_classes(&registry, &a.classes)
        .map_err(|e| format!("--classes: {e}"))?;
    depthprior::detect::check_families(&registry, &a.families)
        .map_err(|e| format!("--families: {e}"))?;
    depthprior::detect::check_fusion(&registry, a.fusion).map_err(|e| format!("--fusion: {e}"))?;
    let t0 = Instant::now();
    let loaded = load_frame(
        &a.image,
        a.depth.as_ref(),
        a.depth_scale,
        a.disparity.as_ref(),
        a.baseline_m,
        &a.camera,
    )?;
    let decode_ms = t0.elapsed().as_secs_f64() * 1e3;
    let out = detect(&registry, &[], &loaded.frame, &a.params()).map_err(|e| e.to_string())?;
    if let Some(path) = &a.annotate {
        let segments = out.scene.as_ref().map_or(&[][..], |g| &g.segments[..]);
        let img = depthprior::draw::overlay_scene(
            &loaded.rgb,
            segments,
            &out.detections,
            &loaded.frame.camera,
        );
        img.save(path)
            .map_err(|e| format!("{}: {e}", path.display()))?;
    }
    let doc = output_json(&loaded.frame, &loaded.defaulted, &out, decode_ms, a.masks);
    println!(
        "{}",
        serde_json::to_string_pretty(&doc).expect("JSON of plain values")
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::super::common::check_depth_flags;
    use super::*;
    use clap::Parser;

    fn parse(args: &[&str]) -> Result<DetectArgs, clap::Error> {
        let argv = ["depthprior", "detect"].iter().chain(args);
        match super::super::Cli::try_parse_from(argv)?.command {
            super::super::Command::Detect(a) => Ok(a),
            other => panic!("parsed as {other:?}"),
        }
    }

    /// Issue 27's bad input on the command line: a size prior of 0 or of 100 m, an inverted
    /// range; each message names the argument and the limit.
    #[test]
    fn size_priors_of_zero_or_a_hundred_metres_are_refused() {
        let (class, p) = parse_size_prior("mug=0.08..0.14").unwrap();
        assert_eq!(class, "mug");
        assert!((p.mu_m - 0.11).abs() < 1e-6 && (p.sigma_m - 0.015).abs() < 1e-6);
        for bad in ["mug=0,0.02", "mug=100,1", "mug=0.1..100", "mug=0.2..0.1"] {
            let e = parse_size_prior(bad).unwrap_err();
            assert!(e.contains(bad), "{bad}: {e}");
            assert!(
                e.contains("(0, 10] metres") || e.contains("MIN must be below MAX"),
                "{e}"
            );
        }
    }

    #[test]
    fn no_options_are_the_detector_defaults() {
        let a = parse(&["--image", "frame.png"]).unwrap();
        assert_eq!(a.params(), DetectParams::default());
        let a = parse(&[
            "--image",
            "f.png",
            "--max-detections",
            "7",
            "--min-score",
            "0.5",
        ])
        .unwrap();
        assert_eq!((a.params().max_detections, a.params().min_score), (7, 0.5));
        let a = parse(&["--image", "f.png", "--search", "windows", "--no-snap"]).unwrap();
        assert_eq!(a.params().search, SearchMode::Windows);
        assert!(!a.params().snap_to_segment);
        let e = parse(&["--image", "f.png", "--search", "bogus"]).unwrap_err();
        assert!(e.to_string().contains("auto, regions, windows"), "{e}");
        assert_eq!(a.params().region_models, RegionModels::SegmentFirst);
        let a = parse(&["--image", "f.png", "--region-models", "all"]).unwrap();
        assert_eq!(a.params().region_models, RegionModels::All);
        let e = parse(&["--image", "f.png", "--region-models", "bogus"]).unwrap_err();
        assert!(e.to_string().contains("segment-first or all"), "{e}");
        assert_eq!(a.params().fusion, Fusion::Auto);
        let a = parse(&["--image", "f.png", "--fusion", "noisy-or"]).unwrap();
        assert_eq!(a.params().fusion, Fusion::NoisyOr);
        let a = parse(&["--image", "f.png", "--fusion", "none"]).unwrap();
        assert_eq!(a.params().fusion, Fusion::Nms);
        let e = parse(&["--image", "f.png", "--fusion", "bogus"]).unwrap_err();
        assert!(
            e.to_string().contains("auto, noisy-or, learned, none"),
            "{e}"
        );
        assert!(a.params().unknown_objects && a.params().classes.is_none());
        let a = parse(&[
            "--image",
            "f.png",
            "--no-unknown-objects",
            "--classes",
            "mug,object",
        ])
        .unwrap();
        assert!(!a.params().unknown_objects);
        assert_eq!(
            a.params().classes,
            Some(vec!["mug".to_string(), "object".to_string()])
        );
    }

    #[test]
    fn disparity_needs_fx_and_baseline_and_no_depth_scale() {
        let p = PathBuf::from("d.pfm");
        for (baseline, fx) in [(None, None), (Some(0.1), None), (None, Some(525.0))] {
            let e = check_depth_flags(None, None, Some(&p), baseline, fx).unwrap_err();
            assert!(e.contains("--fx") && e.contains("--baseline-m"), "{e}");
        }
        assert!(check_depth_flags(None, None, Some(&p), Some(0.1), Some(525.0)).is_ok());
        let e = check_depth_flags(None, Some(0.001), Some(&p), Some(0.1), Some(525.0)).unwrap_err();
        assert!(e.contains("--depth-scale"), "{e}");
        let e = check_depth_flags(Some(&p), None, None, Some(0.1), None).unwrap_err();
        assert!(e.contains("--baseline-m goes with --disparity"), "{e}");
        assert!(check_depth_flags(Some(&p), Some(0.001), None, None, None).is_ok());
    }

    #[test]
    fn fy_defaults_to_the_given_fx() {
        let a = parse(&["--image", "f.png", "--fx", "615"]).unwrap();
        let (c, defaulted) = a.camera.camera(640, 480).unwrap();
        assert_eq!((c.fx, c.fy), (615.0, 615.0));
        assert_eq!(defaulted, ["fy", "cx", "cy"]);
        let a = parse(&["--image", "f.png", "--fx", "0"]).unwrap();
        assert!(a.camera.camera(640, 480).unwrap_err().starts_with("--fx"));
    }
}
