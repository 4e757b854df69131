//! `depthprior detect`: one frame in, JSON detections out.

use std::path::PathBuf;
use std::time::Instant;

use depthprior::detect::{detect, DetectParams};
use depthprior::model::Registry;
use depthprior::prior::PriorForm;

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
    /// Metres per unit of integer depth (default 0.001, millimetres).
    #[arg(long)]
    pub depth_scale: Option<f32>,
    /// PFM disparity instead of depth (needs --baseline-m).
    #[arg(long)]
    pub disparity: Option<PathBuf>,
    /// Stereo baseline, metres: z = fx · baseline / disparity.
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
    #[arg(long, default_value_t = 0.3)]
    pub min_score: f32,
    /// Keep at most this many detections.
    #[arg(long, default_value_t = 20)]
    pub max_detections: usize,
    /// NMS IoU.
    #[arg(long, default_value_t = 0.5)]
    pub nms_iou: f32,
    /// Also write the image with boxes, labels and scores drawn on it.
    #[arg(long)]
    pub annotate: Option<PathBuf>,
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

/// Run the subcommand.
pub fn run(a: DetectArgs) -> Result<(), String> {
    check_params(a.min_score, a.max_detections, a.nms_iou)?;
    let registry = Registry::load_paths(&a.models).map_err(|e| e.to_string())?;
    let t0 = Instant::now();
    let (frame, rgb) = load_frame(
        &a.image,
        a.depth.as_ref(),
        a.depth_scale,
        a.disparity.as_ref(),
        a.baseline_m,
        &a.camera,
    )?;
    let decode_ms = t0.elapsed().as_secs_f64() * 1e3;
    let params = DetectParams {
        min_score: a.min_score,
        max_detections: a.max_detections,
        nms_iou: a.nms_iou,
        use_prior: !a.no_prior,
        prior_form: if a.density_prior {
            PriorForm::Density
        } else {
            PriorForm::PeakNormalized
        },
        ..DetectParams::default()
    };
    let out = detect(&registry, &[], &frame, &params).map_err(|e| e.to_string())?;
    if let Some(path) = &a.annotate {
        let img = depthprior::draw::overlay_detections(&rgb, &out.detections);
        img.save(path)
            .map_err(|e| format!("{}: {e}", path.display()))?;
    }
    let doc = output_json(&frame, &out, decode_ms);
    println!(
        "{}",
        serde_json::to_string_pretty(&doc).expect("JSON of plain values")
    );
    Ok(())
}
