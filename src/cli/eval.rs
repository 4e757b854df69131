//! `depthprior eval`: VOC average precision on a COCO-with-depth dataset, either of given
//! models on every frame, or cross-validated (`--folds K`): models are built on k−1 folds of
//! frames and measured on the held-out fold, so no figure is a training-set figure; or
//! leave-one-group-out (`--group-by FIELD`): each value of an image field in turn is the
//! test set, the frames of the other values build the models. Both are a list of
//! [`Split`]s, whose models are built the same way.

use std::path::PathBuf;
use std::time::Instant;

use depthprior::dataset::Dataset;
use depthprior::detect::calibration::{self, CalibrationInput, ScoreCalibration};
use depthprior::detect::fusion::combine;
use depthprior::detect::Fusion;
use depthprior::detect::{detect, DetectParams, PieceRule, RegionModels, SearchMode};
use depthprior::eval::plot::{plot_pr_panels, plot_reliability};
use depthprior::eval::splits::{self, Split, SplitError};
use depthprior::eval::{
    confusion, evaluate, expected_calibration_error, match_frame, reliability, DetBox, EvalReport,
    FrameEval, GtBox, Outcome, DEFAULT_IOU,
};
use depthprior::model::fusion::{FusionShape, LearnedFusion, SegmentEvidence, TERMS};
use depthprior::model::score_calibration_json;
use depthprior::model::{LoadedModel, ModelBody, Registry};

use super::fusion_eval::{self, DetInfo};
use depthprior::prior::PriorForm;
use depthprior::scene::grouping::GroupingModel;
use serde_json::json;
use std::collections::BTreeMap;

use depthprior::boost::features::PoolLayout;
use depthprior::boost::train::{train, NoProgress, TrainParams};
use depthprior::boost::BoostModel;
use depthprior::chamfer::build::{build_models, BuildOptions, TrainingSet};
use depthprior::geometry::{BBox, Plane};
use depthprior::prior::geometric::PriorSwitches;
use depthprior::shape::train::{
    category_size_priors, samples_per_frame, train_shape, ShapeSample, ShapeTrainFrame,
    ShapeTrainParams,
};
use depthprior::shape::ShapeModel;
use std::collections::HashMap;

use super::common::{boost_images, support_planes, training_set};

/// Measure average precision per class (VOC all-point, IoU 0.5 by default).
#[derive(clap::Args, Debug)]
pub struct EvalArgs {
    /// Model files or directories (omit with --folds or --group-by to build models per
    /// split).
    #[arg(long, num_args = 1..)]
    pub models: Vec<PathBuf>,
    /// Image-model files (`*.onnx.json`, the `onnx` family) added to every split's models
    /// as they are: their weights stay fixed, only the per-fold calibration and the fusion
    /// are fitted (with --folds or --group-by).
    #[arg(long, num_args = 1..)]
    pub image_models: Vec<PathBuf>,
    /// Dataset directory (COCO with depth).
    #[arg(long)]
    pub dataset: PathBuf,
    /// Frame-level k-fold cross-validation: build models on k−1 folds, test on the rest.
    #[arg(long, conflicts_with = "group_by")]
    pub folds: Option<usize>,
    /// Leave-one-group-out cross-validation by an image field of the dataset (mosd-learn:
    /// `subset`): each group in turn is the test set, models are built on the others. Every
    /// frame must have the field. Reports the per-group breakdown too.
    #[arg(long)]
    pub group_by: Option<String>,
    /// Write the splits used (--folds or --group-by) as JSON: a list of {name, train:
    /// [file_name], test: [file_name]}.
    #[arg(long)]
    pub splits_out: Option<PathBuf>,
    /// Write every run's final detections per test frame (the ones its AP table scores) as
    /// JSON, with that run's per-class AP.
    #[arg(long)]
    pub detections_out: Option<PathBuf>,
    /// Seed of the fold split.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Appearance only (no depth priors).
    #[arg(long)]
    pub no_prior: bool,
    /// Evaluate with and without the prior in one run (same models).
    #[arg(long)]
    pub compare: bool,
    /// The paper's Gaussian density instead of the peak-normalised prior.
    #[arg(long)]
    pub density_prior: bool,
    /// Depth-deviation term weight in the chamfer score (overrides the models).
    #[arg(long)]
    pub depth_dev: Option<f32>,
    /// Uniform prior on internal depth spread (overrides the models).
    #[arg(long)]
    pub spread_prior: bool,
    /// Intensity edges only (overrides the models).
    #[arg(long)]
    pub no_depth_edges: bool,
    /// Depth-pruning threshold, standard deviations.
    #[arg(long, default_value_t = 3.0)]
    pub prune_sigma: f32,
    /// IoU threshold for a true positive.
    #[arg(long, default_value_t = 0.5)]
    pub iou: f32,
    /// Views per class when building models (--folds, --group-by).
    #[arg(long, default_value_t = 8)]
    pub views: usize,
    /// Floor of σ_s as a fraction of μ_s when building models (--folds, --group-by).
    #[arg(long, default_value_t = 0.25)]
    pub sigma_floor: f32,
    /// With --folds or --group-by: also train a boosted cascade per split for every class
    /// with at least --boost-min-boxes boxes in the training frames (paper 001; default
    /// training settings).
    #[arg(long)]
    pub boost: bool,
    /// With --folds or --group-by: boosted cascades only, no chamfer models.
    #[arg(long)]
    pub boost_only: bool,
    /// With --folds or --group-by: also train the shape family per split (one classifier
    /// shared by every class over the object segments' 3D shape, JointBoost, plus size
    /// priors on their measured extent), and measure every run twice: without the shape
    /// models, and with them (`+ shape`).
    #[arg(long)]
    pub shape: bool,
    /// With --folds or --group-by: shape models only.
    #[arg(long)]
    pub shape_only: bool,
    /// Give the shape classifier the segments' sizes too (scale-jittered ±15 %), not only
    /// their scale-free shape.
    #[arg(long)]
    pub shape_sized: bool,
    /// Boosting rounds of the shape classifier.
    #[arg(long, default_value_t = depthprior::shape::joint::JointParams::default().rounds)]
    pub shape_rounds: usize,
    /// Bags of the shape classifier (subagging: the mean of K classifiers, each trained on
    /// all samples but a different K-th; 1 = one classifier).
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u16).range(1..=32))]
    pub shape_bags: u16,
    /// Noisy copies of each training frame's depth for the shape family (augmentation).
    #[arg(long, default_value_t = ShapeTrainParams::default().depth_noise_copies)]
    pub shape_noise_copies: usize,
    /// Noise of those copies: σ = K·z² metres, K in m⁻¹.
    #[arg(long, default_value_t = ShapeTrainParams::default().depth_noise_k)]
    pub shape_noise_k: f32,
    /// Copies of each training frame's depth with a stereo camera's holes for the shape
    /// family, one per gradient threshold G (comma-separated; see --test-depth-textureless).
    #[arg(long, value_delimiter = ',')]
    pub shape_textureless_copies: Option<Vec<f32>>,
    /// The shape models' category spread: each size prior's σ is the examples' spread widened
    /// in quadrature by this fraction of the mean (`shape::train::CATEGORY_SPREAD`).
    #[arg(long, default_value_t = ShapeTrainParams::default().category_spread)]
    pub shape_category_spread: f32,
    /// The shape models' prior floor: each size prior is `ε + (1 − ε)·N`, so that an
    /// instance of another size keeps at least ε of its probability
    /// (`shape::train::PRIOR_FLOOR`).
    #[arg(long, default_value_t = ShapeTrainParams::default().prior_floor)]
    pub shape_prior_floor: f32,
    /// Also train the shape classifier of every split on all the frames of this dataset
    /// (procedural table tops written by `synth --tabletop dense`, say), beside the split's
    /// own training frames. The test frames are the evaluated dataset's only.
    #[arg(long)]
    pub shape_train_extra: Option<PathBuf>,
    /// With --shape-train-extra: train on that dataset alone, none of the evaluated
    /// dataset's frames (the "procedural only" protocol of issue 27).
    #[arg(long, requires = "shape_train_extra")]
    pub shape_train_extra_only: bool,
    /// With --shape-train-extra: keep at most this many of its samples per split, drawn
    /// evenly over them (the real frames' samples all kept), so the real frames still count.
    #[arg(long, requires = "shape_train_extra")]
    pub shape_train_extra_max: Option<usize>,
    /// With --shape-train-extra: keep every one of its samples, each weighted N / (their
    /// number) when there are more than N, so that together they count as N real samples.
    /// Unlike --shape-train-extra-max, no subset is drawn, so a change that moves a few
    /// samples leaves the others as they were.
    #[arg(
        long,
        requires = "shape_train_extra",
        conflicts_with = "shape_train_extra_max"
    )]
    pub shape_train_extra_weigh_as: Option<usize>,
    /// With --shape-train-extra: fit each class's size prior on that dataset's segments
    /// alone (the procedural table tops: the category's range of sizes), not on the real
    /// instances; a class it has no example of keeps the prior of its own examples
    /// (issue 27, item 3).
    #[arg(long, requires = "shape_train_extra")]
    pub shape_priors_from_extra: bool,
    /// The scene stage's learned grouping (a `grouping.json`), for the shape family's
    /// training segments, for detection and for --proposals; a --models directory's own
    /// `grouping.json` is used without it.
    #[arg(long)]
    pub grouping: Option<PathBuf>,
    /// With --proposals: also offer the groups that the ground truth's masks would join
    /// (the grouping's ceiling on these patches).
    #[arg(long, requires = "proposals")]
    pub grouping_oracle: bool,
    /// Add Gaussian noise of σ = K·z² metres to every test frame's depth (K in m⁻¹; a
    /// Kinect's axial noise is about 0.003), with `--test-depth-holes` of it dropped: how the
    /// models carry over to a noisier sensor. Training frames are left as they are.
    #[arg(long, default_value_t = 0.0)]
    pub test_depth_noise: f32,
    /// Drop every test frame's depth where its image has no texture, as a stereo camera does:
    /// no grey gradient of at least G grey levels per pixel within 3 pixels (a 7×7 block;
    /// 0 = off). With `--test-depth-noise` for a stereo camera's noise too. Training frames
    /// are left as they are.
    #[arg(long, default_value_t = 0.0)]
    pub test_depth_textureless: f32,
    /// Add Gaussian noise of σ = this many grey levels to every test frame's image: a
    /// noisier camera (how the image-texture values carry over). 0 = off; at most 64.
    #[arg(long, default_value_t = 0.0)]
    pub test_image_noise: f32,
    /// With `--test-depth-noise`: the fraction of valid depth values dropped.
    #[arg(long, default_value_t = 0.05)]
    pub test_depth_holes: f32,
    /// Fill runs of missing depth up to this many pixels long (at the scene stage's analysis
    /// resolution, about 320 pixels across) whose two ends agree within 5 %, before
    /// segmenting and in the shape descriptors, in training and test frames alike
    /// (`scene::gaps`); 0 = off, at most 64.
    #[arg(long, default_value_t = depthprior::scene::gaps::GapFill::DEFAULT.max_px)]
    pub depth_gaps: usize,
    /// With `--depth-gaps`: how far apart, as a fraction of the nearer, a gap's two ends may
    /// be in depth and still be filled across; in (0, 1].
    #[arg(long, default_value_t = depthprior::scene::gaps::GapFill::DEFAULT.max_step)]
    pub depth_gap_step: f32,
    /// Multiply every test frame's depth by this factor, image and intrinsics unchanged: the
    /// same picture of a scene S times as large and as far away, so every object is an
    /// instance S times the size of the one annotated (how the size priors carry over to
    /// instances of another size). 1 = off; 0.5 to 2.
    #[arg(long, default_value_t = 1.0)]
    pub test_depth_scale: f32,
    /// Resample every test frame (image, depth by nearest neighbour, intrinsics) to this
    /// factor of its resolution before detection, as a camera of another resolution would see
    /// it; the detections are mapped back to the frame's own pixels to be scored. Training
    /// frames are left as they are. 1 = off; 0.25 to 4.
    #[arg(long, default_value_t = 1.0)]
    pub test_resize: f32,
    /// Centre every test frame in a canvas this many times as wide and high, the focal
    /// length unchanged (no depth and the mean grey outside): a wider lens with the same
    /// pixels per object ([`depthprior::raster::Frame::padded`]); the detections are shifted
    /// back to the frame's own pixels to be scored. Training frames are left as they are.
    /// 1 = off; 1 to 4. Applied after `--test-resize`.
    #[arg(long, default_value_t = 1.0)]
    pub test_canvas: f32,
    /// One shape classifier per class (that class against everything else) instead of one
    /// shared by all classes (JointBoost), to compare the two.
    #[arg(long)]
    pub shape_per_class: bool,
    /// Photometric jitter of the shape family's noise ladder: its copy i also gets grey noise
    /// of σ = i·S grey levels (`ShapeTrainParams::image_noise`; 0 = off, at most 16).
    #[arg(long, default_value_t = ShapeTrainParams::default().image_noise)]
    pub shape_image_noise: f32,
    /// The shape classifier reads the grey texture inside the mask too
    /// (`scene::shape::TEXTURE_FEATURES`); by default only what depth and the mask say.
    #[arg(long)]
    pub shape_texture: bool,
    /// The shape classifier reads the segment's valid-depth fraction too
    /// (`scene::shape::VALID_FRACTION`), what one sensor returns on one surface.
    #[arg(long)]
    pub shape_valid_fraction: bool,
    /// The shape classifier reads the segment's image box aspect too
    /// (`scene::shape::BOX_ASPECT`), which depends on the camera's height and pitch.
    #[arg(long)]
    pub shape_box_aspect: bool,
    /// Rounds of the shape models' shared object-vs-background stage (0 = none): segments it
    /// rejects never reach a class's stumps (`shape::ObjectStage`).
    #[arg(long, default_value_t = ShapeTrainParams::default().stage_rounds)]
    pub shape_stage_rounds: usize,
    /// The fraction of the training examples the shared stage's threshold keeps, in (0, 1].
    #[arg(long, default_value_t = ShapeTrainParams::default().stage_keep)]
    pub shape_stage_keep: f32,
    /// Descriptor layout the shape classifier may read: `shape-v4` (all 39 values),
    /// `shape-v3` (its first 38), `shape-v2` (its first 30) or `shape-v1` (its first 22), to
    /// compare them on the same segments.
    #[arg(long, default_value = depthprior::scene::shape::SHAPE_LAYOUT)]
    pub shape_layout: String,
    /// Fewest training boxes of a class for it to get a boosted cascade.
    #[arg(long, default_value_t = 40)]
    pub boost_min_boxes: usize,
    /// Feature pool of the boosted cascades: `pool-v1` (paper 001's 4116 image features) or
    /// `pool-v2` (those and 462 depth-shape features: normal orientation, depth HOG, height
    /// above the support, relative depth).
    #[arg(long, default_value = "pool-v1")]
    pub boost_layout: PoolLayout,
    /// The paper-001 table: boosted models only, AP with the image alone, + height, + size,
    /// + disparity (internal depth spread), and all priors.
    #[arg(long)]
    pub ablate_priors: bool,
    /// Estimate each frame's support plane by RANSAC, as for a request without one, instead
    /// of the plane fitted on the dataset's table mask.
    #[arg(long)]
    pub ransac_plane: bool,
    /// Mask value of the support surface (mosd-learn: 1 = table).
    #[arg(long, default_value_t = 1)]
    pub plane_mask_value: u8,
    /// With --folds or --group-by: fit each model's score calibration on the cross-validated detections
    /// (prior on) and write them here, for `build-models --score-calibration`.
    #[arg(long)]
    pub fit_score_calibration: Option<PathBuf>,
    /// Fit every cross-fitted and written score calibration on the classifier's probability
    /// alone and multiply the prior after it, `cal(p) × prior`, instead of on the raw score
    /// `p × prior` (issue 27, item 5; `docs/accuracy.md`).
    #[arg(long)]
    pub calibrate_before_prior: bool,
    /// With --folds or --group-by and --image-models: fit the learned fusion of the image
    /// models with the shape family on every fold's cross-validated detections and write it
    /// here (`fusion.json`, put beside the models to serve it). The AP table's learned-fusion
    /// rows are fitted per fold on the other folds only, whether or not this is given.
    #[arg(long)]
    pub fit_fusion: Option<PathBuf>,
    /// The learned fusion's L2 penalty on its weights (0.1 measured better than 1 on
    /// mosd-learn, `docs/accuracy.md`).
    #[arg(long, default_value_t = 0.1)]
    pub fusion_l2: f64,
    /// The learned fusion written by --fit-fusion: `bayes` (the logits and the log size
    /// prior added with weight 1; a bias and the image's presence fitted per class: the one
    /// form that held up leaving a subset out, `docs/accuracy.md`, session 22), `per-class`
    /// (a weight vector and a bias per class) or `shared` (one weight vector, a bias per
    /// class).
    #[arg(long, default_value = "bayes", value_parser = parse_fusion_shape)]
    pub fusion_shape: FusionShape,
    /// With --folds or --group-by: draw the reliability diagram (x: mean score of a bin, y: observed
    /// precision) of raw and cross-fitted calibrated scores to this PNG.
    #[arg(long)]
    pub reliability_plot: Option<PathBuf>,
    /// Also evaluate the prior run with every test frame's depth removed (as a request
    /// without depth): its own AP table, and with --fit-score-calibration the calibrations
    /// for windows without depth (`models_no_depth`).
    #[arg(long)]
    pub depthless: bool,
    /// Report the recall of the depth-first stage's segments (best segment box IoU ≥ 0.5 and
    /// ≥ 0.7 per ground-truth box, per class), segments per frame and the stage's time, with
    /// support planes from RANSAC (never from the dataset's masks), and the same by clutter
    /// level (frames grouped by their number of ground-truth objects: 1-5, 6-10, 11-15,
    /// 16-25, >25). Alone (without --models or --folds) it runs only this.
    #[arg(long)]
    pub proposals: bool,
    /// With --proposals: write each frame's segments drawn over its image, and its ground
    /// truth in white, as `DIR/<frame>.png`.
    #[arg(long)]
    pub proposals_png: Option<PathBuf>,
    /// With --proposals: offer a component larger than this (metres, on its support) also as
    /// its two halves, as the detector does with the limit of its models' size priors
    /// (0.448 m with the shipped models). Default: no splits.
    #[arg(long)]
    pub split_above: Option<f32>,
    /// Where the detector looks: `auto` (regions when depth finds objects on a support
    /// surface, else windows), `regions` or `windows`. Several (comma-separated) evaluate the
    /// same models once per mode, side by side.
    #[arg(long, value_delimiter = ',', value_parser = parse_search, default_value = "auto")]
    pub search: Vec<SearchMode>,
    /// Which models score a region search's segments: `segment-first` (the default, as
    /// served: a class with a shape model is scored on segments by it alone, its chamfer and
    /// boosted models search only in the window fallback) or `all` (every model scores the
    /// segments, and a class's detections are fused).
    #[arg(long, value_parser = parse_region_models, default_value = "segment-first")]
    pub region_models: RegionModels,
    /// Keep the window's own box in a region search, rather than its segment's box.
    #[arg(long)]
    pub no_snap: bool,
    /// In a region search, also answer with windows not tied to a segment.
    #[arg(long)]
    pub keep_untied: bool,
    /// What becomes of a detection whose segment is a piece of a better one's (the detector's
    /// pieces stage, `depthprior::detect::pieces`), applied after the cross-fitted
    /// calibration: `soft-across` (its score times 1 − the whole's, a whole of any class; as
    /// served), `soft-same-class`, `across` or `same-class` (dropped), or `off`.
    #[arg(long, value_parser = super::common::parse_pieces, default_value = "soft-across")]
    pub pieces: super::common::Pieces,
    /// The share of a piece's pixels that must lie in the whole's segment, in (0, 1] (as
    /// served: 0.9).
    #[arg(long, default_value_t = 0.9, value_parser = super::common::parse_piece_share)]
    pub piece_share: f32,
    /// Also detect every test frame as `detect` and `/v1/detect` answer it (the default
    /// `min_score`, `max_detections` and NMS, unknown objects on) and report its unknown
    /// objects (class `object`): per frame, and how many lie on a ground-truth box (IoU ≥
    /// `--iou`). The AP tables never see them: their runs keep unknown objects off.
    #[arg(long)]
    pub unknown_objects: bool,
    /// Beside every run, a twin whose chamfer models are also scored against the object
    /// segments' own contours (in region searches), on the same models.
    #[arg(long)]
    pub silhouette: bool,
    /// Write the JSON report here.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Draw the PR curves to this PNG.
    #[arg(long)]
    pub plot: Option<PathBuf>,
}

/// `--search` values.
/// A `--fusion-shape` value.
fn parse_fusion_shape(s: &str) -> Result<FusionShape, String> {
    FusionShape::parse(s).ok_or_else(|| format!("{s:?} is not one of shared, per-class, bayes"))
}

pub fn parse_search(s: &str) -> Result<SearchMode, String> {
    SearchMode::parse(s)
        .ok_or_else(|| format!("--search must be auto, regions or windows (got {s:?})"))
}

/// `--region-models` values.
pub fn parse_region_models(s: &str) -> Result<RegionModels, String> {
    RegionModels::parse(s)
        .ok_or_else(|| format!("--region-models must be segment-first or all (got {s:?})"))
}

/// One evaluated configuration.
struct Run {
    label: String,
    /// Where the detector looks.
    search: SearchMode,
    prior: bool,
    /// Test frames are run without their depth.
    no_depth: bool,
    /// Which geometric priors boosted models apply (with `prior`).
    switches: PriorSwitches,
    /// Chamfer models are also scored against the segments' contours.
    silhouette: bool,
    /// Leave the shape models out of this run.
    without_shape: bool,
    /// With `--unknown-objects`: per test frame, its ground truth and the answer at the
    /// serving defaults, unknown objects on.
    unknown: Vec<FrameEval>,
    /// Per test frame: its fold, its ground truth, and every model's own detections (raw
    /// scores, each model's NMS only) tagged with the model's name and whether the window
    /// had usable depth.
    frames: Vec<TaggedFrame>,
    ms: Vec<f64>,
}

struct TaggedFrame {
    /// Index of the split that tested it.
    fold: usize,
    id: u64,
    gt: Vec<GtBox>,
    dets: Vec<ModelDet>,
    /// Per detection of `dets`: its segment and family, for the learned fusion.
    info: Vec<DetInfo>,
    /// The shape family's evidence at each segment (with image and shape models selected).
    evidence: Option<SegmentEvidence>,
    /// Which of the frame's segments are pieces of which (`--pieces`; empty when off).
    nesting: depthprior::detect::pieces::Nesting,
}

/// One model's own detection in a test frame.
struct ModelDet {
    /// The model's name.
    model: String,
    /// Its class, box and raw score.
    det: DetBox,
    /// Whether its window had usable depth.
    has_depth: bool,
    /// The classifier's probability (the raw score is it times `prior`).
    appearance: f32,
    /// The product of its priors.
    prior: f32,
}

/// A score calibration's key: the model's name, and whether it is for windows with depth.
type CalKey = (String, bool);

impl Run {
    fn new(label: &str, prior: bool, switches: PriorSwitches) -> Run {
        Run {
            label: label.to_string(),
            search: SearchMode::Auto,
            prior,
            no_depth: false,
            switches,
            silhouette: false,
            without_shape: false,
            unknown: Vec::new(),
            frames: Vec::new(),
            ms: Vec::new(),
        }
    }
}

/// Penalty pulling each model's score calibration toward the pooled one.
const CALIBRATION_SHRINK: f64 = 20.0;

/// `(raw score, is true positive)` of each model's own detections on the frames whose fold is
/// not `exclude` (detections matching suspect boxes left out), keyed by model and by whether
/// the window had depth.
fn calibration_samples(
    run: &Run,
    exclude: Option<usize>,
    input: CalibrationInput,
) -> BTreeMap<CalKey, Vec<(f32, bool)>> {
    let mut out: BTreeMap<CalKey, Vec<(f32, bool)>> = BTreeMap::new();
    for f in run.frames.iter().filter(|f| Some(f.fold) != exclude) {
        let mut names: Vec<&String> = f.dets.iter().map(|d| &d.model).collect();
        names.sort();
        names.dedup();
        for name in names {
            let mine: Vec<&ModelDet> = f.dets.iter().filter(|d| &d.model == name).collect();
            let fe = FrameEval {
                gt: f.gt.clone(),
                dets: mine.iter().map(|d| d.det.clone()).collect(),
            };
            for (d, o) in mine.iter().zip(match_frame(&fe, DEFAULT_IOU)) {
                let v = out.entry((name.clone(), d.has_depth)).or_default();
                let x = match input {
                    CalibrationInput::Score => d.det.score,
                    CalibrationInput::Appearance => d.appearance,
                };
                match o {
                    Outcome::TruePositive => v.push((x, true)),
                    Outcome::FalsePositive => v.push((x, false)),
                    Outcome::Ignored => {}
                }
            }
        }
    }
    out
}

/// Per-model score calibrations fitted on the frames outside fold `exclude` (all frames with
/// `None`), separately for windows with and without depth, each pulled toward the fit pooled
/// over all models of its kind; models whose fit fails get the pooled one.
fn fit_calibrations(
    run: &Run,
    exclude: Option<usize>,
    input: CalibrationInput,
) -> BTreeMap<CalKey, ScoreCalibration> {
    let samples = calibration_samples(run, exclude, input);
    let mut out = BTreeMap::new();
    for kind in [true, false] {
        let pooled: Vec<(f32, bool)> = samples
            .iter()
            .filter(|((_, k), _)| *k == kind)
            .flat_map(|(_, v)| v.iter().copied())
            .collect();
        let Ok(pooled) = calibration::fit(&pooled, None) else {
            continue;
        };
        for ((m, k), v) in samples.iter().filter(|((_, k), _)| *k == kind) {
            let c = calibration::fit(v, Some((CALIBRATION_SHRINK, pooled))).unwrap_or(pooled);
            out.insert((m.clone(), *k), c.with_input(input));
        }
    }
    out
}

/// The calibration of a model's window: the one of its kind (with or without depth), else
/// the other one.
fn calibration_for<'c>(
    cals: &'c BTreeMap<CalKey, ScoreCalibration>,
    model: &str,
    has_depth: bool,
) -> Option<&'c ScoreCalibration> {
    cals.get(&(model.to_string(), has_depth))
        .or_else(|| cals.get(&(model.to_string(), !has_depth)))
}

/// How a run's per-model detections are turned into final ones.
#[derive(Clone, Copy, PartialEq)]
enum Post {
    /// Scores as the detector gave them (raw for models built per fold, the models' own
    /// calibration for given model files), combined by `fusion`.
    AsIs(Fusion),
    /// Cross-fitted calibration (fitted on the other folds), then `fusion`.
    Calibrated(Fusion),
}

/// The final detections of every frame under `post`.
/// `cross_fitted[f]` is the calibration for fold `f`, fitted on the other folds.
fn finish(
    run: &Run,
    post: Post,
    nms_iou: f32,
    cross_fitted: &[BTreeMap<CalKey, ScoreCalibration>],
    pieces: Option<PieceRule>,
) -> Vec<FrameEval> {
    let (cals, fusion) = match post {
        Post::AsIs(f) => (&[][..], f),
        Post::Calibrated(f) => (cross_fitted, f),
    };
    run.frames
        .iter()
        .map(|f| {
            // Each item with its segment (the detector's `best_segment`), through the fusion.
            let items = calibrated_items(f, cals.get(f.fold))
                .into_iter()
                .zip(&f.info)
                .map(|((mi, d), info)| (mi, info.segment, d))
                .collect();
            let fused = fuse_items(items, fusion, nms_iou);
            let kept = match pieces {
                Some(rule) => depthprior::detect::pieces::apply(
                    fused,
                    &f.nesting,
                    rule,
                    |(seg, d)| (d.class.clone(), *seg, d.score),
                    |(_, d), s| d.score = s,
                ),
                None => fused,
            };
            FrameEval {
                gt: f.gt.clone(),
                dets: kept.into_iter().map(|(_, d)| d).collect(),
            }
        })
        .collect()
}

/// Items (model index, a tag carried through, box) combined by `fusion`, uncapped.
fn fuse_items<T>(items: Vec<(usize, T, DetBox)>, fusion: Fusion, nms_iou: f32) -> Vec<(T, DetBox)> {
    combine(
        items,
        |(mi, _, d)| (*mi, d.class.clone(), d.bbox, d.score),
        |(_, _, d), s| d.score = s,
        fusion,
        nms_iou,
        usize::MAX,
    )
    .into_iter()
    .map(|(_, t, d)| (t, d))
    .collect()
}

/// A frame's detections as (model index among the frame's model names, box), each score
/// mapped by the calibration of `cals` for its model and kind, if any.
fn calibrated_items(
    f: &TaggedFrame,
    cals: Option<&BTreeMap<CalKey, ScoreCalibration>>,
) -> Vec<(usize, DetBox)> {
    let mut names: Vec<&String> = f.dets.iter().map(|d| &d.model).collect();
    names.sort();
    names.dedup();
    f.dets
        .iter()
        .map(|md| {
            let mi = names.binary_search(&&md.model).unwrap_or(0);
            let mut d = md.det.clone();
            if let Some(c) = cals.and_then(|c| calibration_for(c, &md.model, md.has_depth)) {
                d.score = c.calibrate(d.score, md.appearance, md.prior);
            }
            (mi, d)
        })
        .collect()
}

/// Every frame split for the learned fusion of `classes`, scores cross-fitted
/// (`cross_fitted[f]` for fold `f`; all folds' with `cals_all`).
fn fusion_splits(
    run: &Run,
    cals: &[BTreeMap<CalKey, ScoreCalibration>],
    classes: &[String],
) -> Vec<fusion_eval::Split> {
    run.frames
        .iter()
        .map(|f| {
            fusion_eval::split(
                calibrated_items(f, cals.get(f.fold)),
                &f.info,
                f.evidence.as_ref(),
                classes,
            )
        })
        .collect()
}

/// The final detections of every frame with the learned fusion of `classes`: for each fold,
/// fitted on the frames of the other folds (never the test fold), applied to its own; the
/// rest calibrated and fused by noisy-or as the default. Also the fits, per fold.
fn finish_learned(
    run: &Run,
    cross_fitted: &[BTreeMap<CalKey, ScoreCalibration>],
    classes: &[String],
    shape: FusionShape,
    l2: f64,
    nfolds: usize,
) -> Result<(Vec<FrameEval>, Vec<LearnedFusion>), String> {
    let splits = fusion_splits(run, cross_fitted, classes);
    let mut fits = Vec::new();
    for fold in 0..nfolds {
        let train: Vec<(&fusion_eval::Split, &[GtBox])> = run
            .frames
            .iter()
            .zip(&splits)
            .filter(|(f, _)| f.fold != fold)
            .map(|(f, s)| (s, &f.gt[..]))
            .collect();
        fits.push(fusion_eval::fit_on(
            &train,
            classes,
            shape,
            l2,
            DEFAULT_IOU,
        )?);
    }
    let frames = run
        .frames
        .iter()
        .zip(splits)
        .map(|(f, s)| {
            let fit = &fits[f.fold];
            let mut items = s.rest;
            for (mut d, terms) in s.groups {
                d.score = fit.score(&d.class, &terms).unwrap_or(d.score);
                items.push((usize::MAX, d));
            }
            let items = items.into_iter().map(|(mi, d)| (mi, (), d)).collect();
            FrameEval {
                gt: f.gt.clone(),
                dets: fuse_items(items, Fusion::NoisyOr, 0.5)
                    .into_iter()
                    .map(|(_, d)| d)
                    .collect(),
            }
        })
        .collect();
    Ok((frames, fits))
}

/// A fit's weights as JSON, by class and term.
fn fusion_weights_json(f: &LearnedFusion) -> serde_json::Value {
    json!(f
        .classes
        .iter()
        .map(|(c, w)| {
            let mut m = serde_json::Map::new();
            m.insert("bias".into(), json!(w.bias));
            for (t, x) in TERMS.iter().zip(w.weights) {
                m.insert(t.to_string(), json!(x));
            }
            (c.clone(), serde_json::Value::Object(m))
        })
        .collect::<serde_json::Map<_, _>>())
}

/// The configurations a run of `eval` measures on the same models.
fn runs_of(a: &EvalArgs) -> Vec<Run> {
    let only = |size, height, spread| PriorSwitches {
        size,
        height,
        spread,
    };
    if a.ablate_priors {
        return vec![
            Run::new("image only", false, PriorSwitches::NONE),
            Run::new("+ height", true, only(false, true, false)),
            Run::new("+ size", true, only(true, false, false)),
            Run::new("+ disparity", true, only(false, false, true)),
            Run::new("all priors", true, PriorSwitches::ALL),
        ];
    }
    let mut runs = if a.compare {
        vec![
            Run::new("no prior", false, PriorSwitches::ALL),
            Run::new("prior", true, PriorSwitches::ALL),
        ]
    } else if a.no_prior {
        vec![Run::new("no prior", false, PriorSwitches::ALL)]
    } else {
        vec![Run::new("prior", true, PriorSwitches::ALL)]
    };
    if a.depthless {
        let mut r = Run::new("prior, no depth", true, PriorSwitches::ALL);
        r.no_depth = true;
        runs.push(r);
    }
    // One copy of every run per search mode asked for, labelled with it when there are
    // several.
    let modes = &a.search;
    let runs: Vec<Run> = if modes.len() <= 1 {
        let m = modes.first().copied().unwrap_or_default();
        runs.iter_mut().for_each(|r| r.search = m);
        runs
    } else {
        per_mode(runs, modes)
    };
    let runs = if a.shape {
        runs.into_iter()
            .flat_map(|r| {
                let twin = Run {
                    label: format!("{}, + shape", r.label),
                    search: r.search,
                    no_depth: r.no_depth,
                    silhouette: r.silhouette,
                    ..Run::new(&r.label, r.prior, r.switches)
                };
                let r = Run {
                    without_shape: true,
                    ..r
                };
                [r, twin]
            })
            .collect()
    } else {
        runs
    };
    if !a.silhouette {
        return runs;
    }
    runs.into_iter()
        .flat_map(|r| {
            let twin = Run {
                label: format!("{}, + silhouettes", r.label),
                silhouette: true,
                ..Run::new(&r.label, r.prior, r.switches)
            };
            let twin = Run {
                search: r.search,
                no_depth: r.no_depth,
                without_shape: r.without_shape,
                ..twin
            };
            [r, twin]
        })
        .collect()
}

/// One copy of every run per search mode, labelled with it.
fn per_mode(runs: Vec<Run>, modes: &[SearchMode]) -> Vec<Run> {
    runs.into_iter()
        .flat_map(|r| {
            modes.iter().map(move |&m| Run {
                label: format!("{}, {}", r.label, m.name()),
                search: m,
                prior: r.prior,
                no_depth: r.no_depth,
                switches: r.switches,
                silhouette: r.silhouette,
                without_shape: r.without_shape,
                unknown: Vec::new(),
                frames: Vec::new(),
                ms: Vec::new(),
            })
        })
        .collect()
}

fn override_models(reg: &mut Registry, a: &EvalArgs) {
    for m in &mut reg.models {
        if let ModelBody::Chamfer(c) = &mut m.body {
            if let Some(w) = a.depth_dev {
                c.params.depth_dev_weight = w;
            }
            if a.spread_prior {
                c.params.spread_prior = true;
            }
            if a.no_depth_edges {
                c.params.edges.depth_edges = false;
            }
        }
    }
}

fn registry_of(
    models: Vec<depthprior::chamfer::ChamferModel>,
    boosted: Vec<BoostModel>,
    shapes: Vec<ShapeModel>,
) -> Result<Registry, String> {
    // A model built in memory for one split: no file, no calibration yet.
    let in_memory = |name: String, class: &str, size_prior, body| LoadedModel {
        name,
        class: class.to_string(),
        version: "cv".into(),
        sha256: String::new(),
        source: "built in memory".into(),
        size_prior,
        score_calibration: None,
        score_calibration_no_depth: None,
        body,
    };
    let mut loaded: Vec<LoadedModel> = Vec::new();
    for m in models {
        let (class, size) = (m.class.clone(), Some(m.size_prior));
        loaded.push(in_memory(
            class.clone(),
            &class,
            size,
            ModelBody::Chamfer(m),
        ));
    }
    for m in boosted {
        let class = m.class.clone();
        loaded.push(in_memory(
            format!("{class}-boost"),
            &class,
            None,
            ModelBody::Boost(m),
        ));
    }
    for m in shapes {
        let class = m.class.clone();
        // As a served shape model: its size Gaussian is the registry's prior.
        let size = depthprior::model::shape_file::size_prior_of(&m);
        loaded.push(in_memory(
            format!("{class}-shape"),
            &class,
            size,
            ModelBody::Shape(m),
        ));
    }
    Registry::from_models(loaded).map_err(|e| e.to_string())
}

/// The shape family's settings from the command line.
pub fn shape_params(sized: bool, rounds: usize, noise_copies: usize) -> ShapeTrainParams {
    let mut p = ShapeTrainParams {
        sized,
        depth_noise_copies: noise_copies,
        ..ShapeTrainParams::default()
    };
    p.joint.rounds = rounds;
    p
}

/// Number of descriptor values of a layout named on the command line.
fn layout_values(name: &str) -> Result<usize, String> {
    use depthprior::scene::shape::SHAPE_LAYOUTS;
    SHAPE_LAYOUTS
        .iter()
        .find(|l| l.0 == name)
        .map(|l| l.1)
        .ok_or_else(|| {
            let known: Vec<&str> = SHAPE_LAYOUTS.iter().map(|l| l.0).collect();
            format!("--shape-layout: one of {} (got {name:?})", known.join(", "))
        })
}

/// Shape models from the frames `train_ids` (every class with a segment matching one of its
/// boxes), with the planes the detector will be given.
/// The shape models of one split. `extra` keeps the `--shape-train-extra` samples between
/// splits: every split's settings are the same, so they are computed for the first only.
fn train_shapes(
    data: &TrainingSet,
    planes: &HashMap<u64, Plane>,
    train_ids: &[u64],
    a: &EvalArgs,
    grouping: Option<GroupingModel>,
    extra: &mut Option<Vec<ShapeSample>>,
) -> Result<Vec<ShapeModel>, String> {
    let t = Instant::now();
    let mut p = shape_params(a.shape_sized, a.shape_rounds, a.shape_noise_copies);
    p.features = layout_values(&a.shape_layout)?;
    p.scene.gaps = gap_fill(a)?;
    p.scene.segments.grouping = grouping;
    p.depth_noise_k = a.shape_noise_k;
    p.per_class = a.shape_per_class;
    p.bags = a.shape_bags as usize;
    if let Some(g) = &a.shape_textureless_copies {
        if let Some(bad) = g.iter().find(|g| !(g.is_finite() && **g > 0.0)) {
            return Err(format!(
                "--shape-textureless-copies: gradients > 0 grey levels per pixel (got {bad})"
            ));
        }
        p.textureless_copies = g.clone();
    }
    if !(a.shape_category_spread.is_finite() && a.shape_category_spread >= 0.0) {
        return Err(format!(
            "--shape-category-spread: a fraction ≥ 0 (got {})",
            a.shape_category_spread
        ));
    }
    p.category_spread = a.shape_category_spread;
    if !(0.0..1.0).contains(&a.shape_prior_floor) {
        return Err(format!(
            "--shape-prior-floor: a fraction in [0, 1) (got {})",
            a.shape_prior_floor
        ));
    }
    p.prior_floor = a.shape_prior_floor;
    if !(a.shape_stage_keep > 0.0 && a.shape_stage_keep <= 1.0) {
        return Err(format!(
            "--shape-stage-keep: a fraction in (0, 1] (got {})",
            a.shape_stage_keep
        ));
    }
    if !(0.0..=16.0).contains(&a.shape_image_noise) {
        return Err(format!(
            "--shape-image-noise: grey levels in [0, 16] (got {})",
            a.shape_image_noise
        ));
    }
    p.image_noise = a.shape_image_noise;
    p.texture = a.shape_texture;
    p.valid_fraction = a.shape_valid_fraction;
    p.box_aspect = a.shape_box_aspect;
    p.stage_rounds = a.shape_stage_rounds;
    p.stage_keep = a.shape_stage_keep;
    let mut samples = if a.shape_train_extra_only {
        Vec::new()
    } else {
        shape_samples(data, planes, train_ids, &p)
    };
    if let Some(dir) = &a.shape_train_extra {
        if extra.is_none() {
            *extra = Some(extra_shape_samples(
                dir,
                a.shape_train_extra_max,
                a.shape_train_extra_weigh_as,
                &p,
            )?);
        }
        samples.extend(extra.iter().flatten().cloned());
        if a.shape_priors_from_extra {
            p.given_size_priors = category_size_priors(extra.as_deref().unwrap_or_default());
        }
    }
    let (models, rep) = train_shape(&samples, &p).map_err(|e| format!("training shapes: {e}"))?;
    eprintln!(
        "  shape: {} segments, examples {:?}, {} stumps on {} features, \
         the shared stage rejected {} background samples and {} examples, {:.1} s",
        rep.samples,
        rep.examples,
        rep.stumps,
        rep.features,
        rep.stage_rejected,
        rep.stage_lost,
        t.elapsed().as_secs_f64()
    );
    Ok(models)
}

/// The weight of each of `count` samples that together count as `n` (1 when they are no
/// more than `n`; `--shape-train-extra-weigh-as`).
pub fn weigh_as_weight(n: usize, count: usize) -> f32 {
    if count > n {
        n as f32 / count as f32
    } else {
        1.0
    }
}

/// The shape samples of every frame of the dataset in `dir` (`--shape-train-extra`: the
/// procedural table tops of `synth --tabletop dense`), at most `max` of them drawn evenly
/// over the list when given, or all of them weighing as `weigh_as` samples together
/// ([`weigh_as_weight`]), so that the real frames' samples still count.
pub fn extra_shape_samples(
    dir: &std::path::Path,
    max: Option<usize>,
    weigh_as: Option<usize>,
    p: &ShapeTrainParams,
) -> Result<Vec<ShapeSample>, String> {
    if weigh_as == Some(0) {
        return Err("--shape-train-extra-weigh-as: at least 1 sample (got 0)".into());
    }
    let ds = Dataset::load(dir).map_err(|e| format!("--shape-train-extra: {e}"))?;
    let extra = training_set(&ds).map_err(|e| format!("--shape-train-extra: {e}"))?;
    let ids: Vec<u64> = extra.frames.iter().map(|f| f.id).collect();
    let mut more = shape_samples(&extra, &HashMap::new(), &ids, p);
    if let Some(max) = max {
        if more.len() > max {
            let step = more.len() as f64 / max as f64;
            more = (0..max)
                .map(|k| more[(k as f64 * step) as usize].clone())
                .collect();
        }
    }
    let weight = weigh_as.map_or(1.0, |n| weigh_as_weight(n, more.len()));
    for s in &mut more {
        s.weight = weight;
    }
    eprintln!(
        "  shape: {} samples from {}, each of weight {weight:.4}",
        more.len(),
        dir.display()
    );
    Ok(more)
}

/// Every training frame's segments, labelled by the frame's non-suspect boxes (segments on
/// suspect boxes are left out), segmented as serving segments them
/// ([`samples_per_frame`]).
pub fn shape_samples(
    data: &TrainingSet,
    planes: &HashMap<u64, Plane>,
    train_ids: &[u64],
    p: &ShapeTrainParams,
) -> Vec<ShapeSample> {
    let chosen: Vec<_> = data
        .frames
        .iter()
        .filter(|f| train_ids.contains(&f.id))
        .collect();
    // Each frame's (objects, ignored boxes).
    type Boxes = (Vec<(String, BBox)>, Vec<BBox>);
    let boxes: Vec<Boxes> = chosen
        .iter()
        .map(|f| {
            let objects = f
                .objects
                .iter()
                .filter(|o| !o.suspect)
                .map(|o| (o.class.clone(), o.bbox))
                .collect();
            let ignore = f
                .objects
                .iter()
                .filter(|o| o.suspect)
                .map(|o| o.bbox)
                .collect();
            (objects, ignore)
        })
        .collect();
    let frames: Vec<ShapeTrainFrame> = chosen
        .iter()
        .zip(&boxes)
        .map(|(f, (objects, ignore))| ShapeTrainFrame {
            frame: &f.frame,
            floor: planes.get(&f.id).copied(),
            objects,
            ignore,
        })
        .collect();
    samples_per_frame(&frames, p).concat()
}

/// Boosted cascades, default training settings, for every class with at least `min_boxes`
/// boxes among the frames `train_ids`.
fn train_boosted(
    data: &TrainingSet,
    planes: &HashMap<u64, Plane>,
    train_ids: &[u64],
    classes: &[String],
    min_boxes: usize,
    layout: PoolLayout,
) -> Result<Vec<BoostModel>, String> {
    let params = TrainParams {
        layout,
        ..TrainParams::default()
    };
    let mut out = Vec::new();
    for class in classes {
        let images = boost_images(data, planes, class, train_ids);
        let n: usize = images.iter().map(|i| i.boxes.len()).sum();
        if n < min_boxes {
            continue;
        }
        let t = Instant::now();
        let (model, rep) = train(&images, class, &params, &NoProgress)
            .map_err(|e| format!("training {class}: {e}"))?;
        eprintln!(
            "  boosted {class}: {n} boxes, {} stumps in {} stages, {:.0} s",
            rep.stumps,
            model.stages.len(),
            t.elapsed().as_secs_f64()
        );
        out.push(model);
    }
    Ok(out)
}

fn gt_of(ds: &Dataset, id: u64) -> Vec<GtBox> {
    ds.annotations_of(id)
        .into_iter()
        .filter_map(|a| {
            ds.class_name(a.category_id).map(|c| GtBox {
                class: c.to_string(),
                bbox: a.bbox(),
                suspect: a.suspect,
            })
        })
        .collect()
}

/// The gap filling `--depth-gaps` asks for.
fn gap_fill(a: &EvalArgs) -> Result<depthprior::scene::gaps::GapFill, String> {
    use depthprior::scene::gaps::GapFill;
    if !(a.depth_gap_step > 0.0 && a.depth_gap_step <= 1.0) {
        return Err(format!(
            "--depth-gap-step: a fraction in (0, 1] (got {})",
            a.depth_gap_step
        ));
    }
    match a.depth_gaps {
        0 => Ok(GapFill::OFF),
        px if px <= 64 => Ok(GapFill {
            max_px: px,
            max_step: a.depth_gap_step,
            jump: GapFill::DEFAULT.jump,
        }),
        px => Err(format!("--depth-gaps: at most 64 pixels (got {px})")),
    }
}

/// `--grouping FILE`, loaded; or, without it, a `grouping.json` in a `--models` directory.
fn grouping_of(a: &EvalArgs) -> Result<Option<GroupingModel>, String> {
    if let Some(f) = &a.grouping {
        return depthprior::model::load_grouping(f)
            .map(Some)
            .map_err(|e| format!("--grouping: {e}"));
    }
    for m in &a.models {
        let g = m.join(depthprior::model::grouping_file::GROUPING_FILE);
        if m.is_dir() && g.is_file() {
            return depthprior::model::load_grouping(&g)
                .map(Some)
                .map_err(|e| e.to_string());
        }
    }
    Ok(None)
}

/// `--proposals`: segment recall of every frame, printed.
fn proposal_report(
    ds: &Dataset,
    data: &TrainingSet,
    png: Option<&std::path::Path>,
    split_above_m: f32,
    gaps: depthprior::scene::gaps::GapFill,
    grouping: Option<GroupingModel>,
    oracle: bool,
) -> Result<(), String> {
    use depthprior::eval::proposals::ProposalReport;
    use depthprior::scene::grouping::{group_boxes, pair_truth, partition, patch_truth};
    use depthprior::scene::{SceneGeometry, SceneParams};
    let mut rep = ProposalReport::default();
    let mut params = SceneParams::default();
    params.segments.split_above_m = split_above_m;
    params.segments.grouping = grouping;
    params.gaps = gaps;
    let mut splits = 0usize;
    let mut ms = Vec::new();
    let mut planes = 0usize;
    for tf in &data.frames {
        let f = &tf.frame;
        let g = SceneGeometry::analyse_rgbd(
            f.depth.as_ref(),
            Some(&f.gray),
            f.color.as_deref(),
            &f.camera,
            None,
            &params,
        );
        ms.push(g.ms);
        splits += g
            .segments
            .iter()
            .filter(|s| s.kind == depthprior::scene::SegmentKind::Split)
            .count();
        planes += g.planes.len();
        let mut boxes: Vec<_> = g.segments.iter().map(|s| s.bbox).collect();
        if oracle {
            let inst = super::grouping::instance_map(tf)
                .ok_or_else(|| format!("--grouping-oracle: frame {} has no masks", tf.id))?;
            let truth = patch_truth(&g.patches, &inst, f.gray.width);
            let same: Vec<f32> = pair_truth(&g.patches, &truth, 0.5)
                .into_iter()
                .map(|t| if t == Some(true) { 1.0 } else { 0.0 })
                .collect();
            let w: Vec<f32> = g.patches.pairs.iter().map(|q| q.boundary).collect();
            let group = partition(g.patches.pixels.len(), &g.patches.pairs, &same, &w, 0.5);
            let min_px = params
                .segments
                .min_component_pixels(g.patches.width * g.patches.height);
            boxes.extend(group_boxes(
                &g.patches,
                &group,
                min_px,
                f.gray.width,
                f.gray.height,
            ));
        }
        let gt = gt_of(ds, tf.id);
        rep.add_frame(tf.id, &gt, &boxes, g.ms);
        if let Some(dir) = png {
            let rec = ds
                .images
                .iter()
                .find(|r| r.id == tf.id)
                .ok_or("frame record")?;
            let rgb = ds.load_rgb(rec).map_err(|e| e.to_string())?;
            let mut img = rgb.clone();
            depthprior::draw::draw_segments(&mut img, &g.segments);
            for b in &gt {
                depthprior::draw::draw_bbox(&mut img, &b.bbox, 1, image::Rgb([255, 255, 255]));
            }
            std::fs::create_dir_all(dir).map_err(|e| format!("{}: {e}", dir.display()))?;
            let stem = std::path::Path::new(&rec.file_name)
                .file_stem()
                .map_or("frame".into(), |s| s.to_string_lossy().into_owned());
            let out = dir.join(format!("{stem}.png"));
            img.save(&out)
                .map_err(|e| format!("{}: {e}", out.display()))?;
        }
    }
    println!(
        "proposals: {} frames, {:.2} segments/frame ({} split halves), {:.2} planes/frame, scene geometry {:.1} ms/frame (median {:.1})",
        rep.frames,
        rep.per_frame(),
        splits,
        planes as f64 / rep.frames.max(1) as f64,
        ms.iter().sum::<f64>() / ms.len().max(1) as f64,
        median(&mut ms)
    );
    println!(
        "{:<8} {:>6} {:>9} {:>9} {:>9}",
        "class", "boxes", "R@0.5", "R@0.7", "mean IoU"
    );
    let total = rep.total();
    for (name, c) in rep
        .classes
        .iter()
        .chain(std::iter::once((&"all".to_string(), &total)))
    {
        println!(
            "{:<8} {:>6} {:>9.3} {:>9.3} {:>9.3}",
            name,
            c.boxes,
            c.recall_50(),
            c.recall_70(),
            c.iou_sum / c.boxes.max(1) as f64
        );
    }
    print_clutter_levels(&rep);
    let kinds: Vec<String> = rep
        .misses_by_kind()
        .iter()
        .map(|(k, n)| format!("{} {n}", k.name()))
        .collect();
    println!("misses by kind: {}", kinds.join(", "));
    for m in &rep.misses {
        let name = ds
            .images
            .iter()
            .find(|r| r.id == m.frame)
            .map_or("?", |r| r.file_name.as_str());
        println!(
            "  missed {} {} [{:.0},{:.0},{:.0},{:.0}] best IoU {:.2} ({})",
            name,
            m.class,
            m.bbox.x0,
            m.bbox.y0,
            m.bbox.x1,
            m.bbox.y1,
            m.best_iou,
            m.kind.name()
        );
    }
    Ok(())
}

/// The recall by clutter level: frames grouped by their number of ground-truth objects.
fn print_clutter_levels(rep: &depthprior::eval::proposals::ProposalReport) {
    let groups = depthprior::eval::proposals::by_clutter(&rep.per_frame_counts);
    println!("by clutter (ground-truth objects per frame):");
    println!(
        "{:<8} {:>6} {:>9} {:>7} {:>7} {:>10} {:>9} {:>9}",
        "objects", "frames", "obj/frame", "R@0.5", "R@0.7", "seg/frame", "cand/obj", "ms/frame"
    );
    for g in &groups {
        println!(
            "{:<8} {:>6} {:>9.1} {:>7.3} {:>7.3} {:>10.1} {:>9.2} {:>9.1}",
            g.label(),
            g.frames,
            g.objects_per_frame(),
            g.recall_50(),
            g.recall_70(),
            g.proposals_per_frame(),
            g.proposals_per_object(),
            g.ms_per_frame()
        );
    }
}

fn median(v: &mut [f64]) -> f64 {
    if v.is_empty() {
        return 0.0;
    }
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// Run the subcommand.
pub fn run(a: EvalArgs) -> Result<(), String> {
    // Checked before any loading or training, so a bad flag fails at once.
    let gaps = gap_fill(&a)?;
    // Read once: every split trains and detects with the same grouping.
    let grouping = grouping_of(&a)?;
    let ds = Dataset::load(&a.dataset).map_err(|e| e.to_string())?;
    let data = training_set(&ds)?;
    let ids: Vec<u64> = ds.images.iter().map(|r| r.id).collect();
    let planes = if a.ransac_plane {
        HashMap::new()
    } else {
        support_planes(&ds, &data, a.plane_mask_value)?
    };
    if a.proposals {
        let split = a.split_above.unwrap_or(f32::INFINITY);
        if split.is_nan() || split <= 0.0 {
            return Err(format!(
                "--split-above: {split} must be a positive length in metres"
            ));
        }
        proposal_report(
            &ds,
            &data,
            a.proposals_png.as_deref(),
            split,
            gaps,
            grouping,
            a.grouping_oracle,
        )?;
        if a.models.is_empty() && a.folds.is_none() && a.group_by.is_none() {
            return Ok(());
        }
    }
    if !(a.test_depth_noise >= 0.0 && a.test_depth_noise <= 1.0) {
        return Err(format!(
            "--test-depth-noise: a coefficient in [0, 1] m⁻¹ (got {})",
            a.test_depth_noise
        ));
    }
    if !(0.0..1.0).contains(&a.test_depth_holes) {
        return Err(format!(
            "--test-depth-holes: a fraction in [0, 1) (got {})",
            a.test_depth_holes
        ));
    }
    if !(a.test_depth_textureless >= 0.0 && a.test_depth_textureless <= 255.0) {
        return Err(format!(
            "--test-depth-textureless: a gradient in [0, 255] grey levels per pixel (got {})",
            a.test_depth_textureless
        ));
    }
    if !(0.0..=64.0).contains(&a.test_image_noise) {
        return Err(format!(
            "--test-image-noise: grey levels in [0, 64] (got {})",
            a.test_image_noise
        ));
    }
    if !(0.5..=2.0).contains(&a.test_depth_scale) {
        return Err(format!(
            "--test-depth-scale: a factor in [0.5, 2] (got {})",
            a.test_depth_scale
        ));
    }
    if !(0.25..=4.0).contains(&a.test_resize) {
        return Err(format!(
            "--test-resize: a factor in [0.25, 4] (got {})",
            a.test_resize
        ));
    }
    if !(1.0..=4.0).contains(&a.test_canvas) {
        return Err(format!(
            "--test-canvas: a factor in [1, 4] (got {})",
            a.test_canvas
        ));
    }
    if a.test_depth_textureless > 0.0 {
        // How much valid depth the stand-in removes, over every frame.
        let (mut valid, mut kept) = (0usize, 0usize);
        for tf in &data.frames {
            if let Some(d) = &tf.frame.depth {
                let t = depthprior::shape::train::textureless_holes(
                    d,
                    &tf.frame.gray,
                    a.test_depth_textureless,
                    3,
                );
                valid += d.data.iter().filter(|&&z| z > 0.0).count();
                kept += t.data.iter().filter(|&&z| z > 0.0).count();
            }
        }
        println!(
            "--test-depth-textureless {}: {:.1} % of the valid depth dropped",
            a.test_depth_textureless,
            100.0 * (valid - kept) as f64 / valid.max(1) as f64
        );
    }
    if a.fit_fusion.is_some()
        && (a.image_models.is_empty() || a.folds.is_none() && a.group_by.is_none())
    {
        return Err("--fit-fusion needs --image-models and --folds or --group-by".into());
    }
    let mut runs = runs_of(&a);
    let with_boost = a.boost || a.boost_only || a.ablate_priors;
    let mut modelled: Vec<String> = Vec::new();
    let mut fusion_classes: Vec<String> = Vec::new();
    let cv = cv_splits(&ds, &a)?;
    if let Some(p) = &a.splits_out {
        let Some(cv) = &cv else {
            return Err("--splits-out needs --folds or --group-by".into());
        };
        write_splits(p, &ds, cv)?;
    }
    let split_names: Vec<String> = match &cv {
        Some(cv) => cv.iter().map(|s| s.name.clone()).collect(),
        None => vec!["all".into()],
    };
    let splits: Vec<(Vec<u64>, Registry)> = match &cv {
        Some(cv) => {
            if !a.models.is_empty() {
                return Err("give --models or --folds / --group-by, not both".into());
            }
            let opts = BuildOptions {
                views: a.views,
                sigma_floor_frac: a.sigma_floor,
                ..BuildOptions::default()
            };
            let image_models = if a.image_models.is_empty() {
                Vec::new()
            } else {
                Registry::load_paths(&a.image_models)
                    .map_err(|e| e.to_string())?
                    .models
            };
            let mut out = Vec::new();
            let mut extra_shapes = None;
            let bar = super::common::progress_bar("train", cv.len() as u64);
            for (si, split) in cv.iter().enumerate() {
                let train = &split.train;
                // A class without a box in the training frames gets no model in this split,
                // so no detection.
                let classes = data.classes_in(train);
                bar.suspend(|| {
                    eprintln!(
                        "split {}/{} ({}): {} train frames, {} test frames",
                        si + 1,
                        cv.len(),
                        split.name,
                        train.len(),
                        split.test.len()
                    )
                });
                let models = if a.boost_only || a.ablate_priors || a.shape_only {
                    Vec::new()
                } else {
                    build_models(&data, train, &classes, &opts).models
                };
                let boosted = if with_boost {
                    train_boosted(
                        &data,
                        &planes,
                        train,
                        &classes,
                        a.boost_min_boxes,
                        a.boost_layout,
                    )?
                } else {
                    Vec::new()
                };
                let shapes = if a.shape || a.shape_only {
                    train_shapes(&data, &planes, train, &a, grouping, &mut extra_shapes)?
                } else {
                    Vec::new()
                };
                let mut reg = registry_of(models, boosted, shapes)?;
                if !image_models.is_empty() {
                    let mut all = std::mem::take(&mut reg.models);
                    all.extend(image_models.iter().cloned());
                    reg = Registry::from_models(all).map_err(|e| e.to_string())?;
                }
                out.push((split.test.clone(), reg));
                bar.inc(1);
            }
            bar.finish_and_clear();
            out
        }
        None => {
            if a.models.is_empty() {
                return Err("give --models PATH..., --folds K or --group-by FIELD".into());
            }
            vec![(
                ids.clone(),
                Registry::load_paths(&a.models).map_err(|e| e.to_string())?,
            )]
        }
    };
    // One step per (run, test frame) detection.
    let steps: usize = splits.iter().map(|(t, _)| t.len() * runs.len()).sum();
    let bar = super::common::progress_bar("detect", steps as u64);
    for (fold_no, (test, mut reg)) in splits.into_iter().enumerate() {
        override_models(&mut reg, &a);
        if a.ablate_priors {
            reg = Registry::from_models(
                reg.models
                    .into_iter()
                    .filter(|m| matches!(m.body, ModelBody::Boost(_)))
                    .collect(),
            )
            .map_err(|e| e.to_string())?;
            if reg.models.is_empty() {
                return Err("--ablate-priors needs boosted models (none loaded or trained)".into());
            }
        }
        // Models built per split come without the grouping: detect with the one they were
        // trained with. A `--models` directory's own `grouping.json` is already loaded.
        if reg.grouping.is_none() {
            reg.grouping = grouping;
        }
        for m in &reg.models {
            if !modelled.contains(&m.class) {
                modelled.push(m.class.clone());
            }
        }
        // The classes the learned fusion can score: an image model's with a shape model.
        for m in &reg.models {
            let has = |f: fn(&dyn depthprior::window::Scorer) -> bool| {
                reg.models
                    .iter()
                    .any(|n| n.class == m.class && f(n.body.scorer()))
            };
            if has(|s| s.sees_image())
                && has(|s| s.scores_segments())
                && !fusion_classes.contains(&m.class)
            {
                fusion_classes.push(m.class.clone());
            }
        }
        for run in runs.iter_mut() {
            let fold = fold_no;
            for m in &mut reg.models {
                if let ModelBody::Boost(b) = &mut m.body {
                    b.switches = run.switches;
                }
            }
            // At most 100 detections per model and frame on average (the cap applies to the
            // frame's whole answer since issue 14: each model's NMS is uncapped), so that no
            // class's PR curve is cut short by a cap sized for one model.
            let params = DetectParams {
                min_score: 0.001,
                max_detections: 100 * reg.models.len().max(1),
                use_prior: run.prior,
                prior_form: if a.density_prior {
                    PriorForm::Density
                } else {
                    PriorForm::PeakNormalized
                },
                prune_sigma: a.prune_sigma,
                fusion: Fusion::Separate,
                search: run.search,
                snap_to_segment: !a.no_snap,
                silhouette_chamfer: run.silhouette,
                require_segment: !a.keep_untied,
                region_models: a.region_models,
                depth_gaps: gaps,
                // Pieces are lowered (or dropped) in `finish`, after the cross-fitted
                // calibration, as the detector does after its own calibration.
                pieces: None,
                // Unknown objects are no class of the dataset's: they never enter the AP
                // (`--unknown-objects` measures them apart).
                unknown_objects: false,
                ..DetectParams::default()
            };
            // Every model, or every model but the shape ones; never an empty selection
            // (which `detect` reads as "all").
            let selected: Vec<usize> = (0..reg.models.len())
                .filter(|&i| {
                    !(run.without_shape && matches!(reg.models[i].body, ModelBody::Shape(_)))
                })
                .collect();
            if selected.is_empty() {
                return Err("--shape: this run leaves no model (use --shape-only instead)".into());
            }
            for tf in data.frames.iter().filter(|f| test.contains(&f.id)) {
                let altered;
                let frame = if run.no_depth {
                    altered = depthprior::raster::Frame {
                        depth: None,
                        ..tf.frame.clone()
                    };
                    &altered
                } else if a.test_depth_noise > 0.0
                    || a.test_depth_textureless > 0.0
                    || a.test_depth_scale != 1.0
                    || a.test_image_noise > 0.0
                {
                    use depthprior::shape::train::{noisy_depth, noisy_gray, textureless_holes};
                    altered = depthprior::raster::Frame {
                        gray: if a.test_image_noise > 0.0 {
                            noisy_gray(&tf.frame.gray, tf.id ^ 0x6EA7, a.test_image_noise)
                        } else {
                            tf.frame.gray.clone()
                        },
                        depth: tf.frame.depth.as_ref().map(|d| {
                            let mut d = if a.test_depth_textureless > 0.0 {
                                textureless_holes(d, &tf.frame.gray, a.test_depth_textureless, 3)
                            } else {
                                d.clone()
                            };
                            if a.test_depth_scale != 1.0 {
                                // Missing (0) stays missing; a value scaled past the valid
                                // range becomes missing, as a sensor's would.
                                d = depthprior::raster::Depth::from_metres(
                                    d.width,
                                    d.height,
                                    d.data.iter().map(|&z| z * a.test_depth_scale).collect(),
                                );
                            }
                            if a.test_depth_noise > 0.0 {
                                noisy_depth(
                                    &d,
                                    tf.id ^ 0xD1CE,
                                    a.test_depth_noise,
                                    a.test_depth_holes,
                                )
                            } else {
                                d
                            }
                        }),
                        camera: tf.frame.camera,
                        // Image noise is added to the grey image: image models see that one.
                        color: (a.test_image_noise <= 0.0)
                            .then(|| tf.frame.color.clone())
                            .flatten(),
                    };
                    &altered
                } else {
                    &tf.frame
                };
                let params = DetectParams {
                    // A scene scaled by S about the camera: its planes' offsets scale by S.
                    floor_plane: planes.get(&tf.id).map(|p| {
                        let [a0, b0, c0, d0] = p.coeffs;
                        Plane {
                            coeffs: [a0, b0, c0, d0 * a.test_depth_scale],
                        }
                    }),
                    ..params.clone()
                };
                let resized;
                let (frame, back) = if a.test_resize != 1.0 {
                    resized = frame
                        .resampled(a.test_resize)
                        .ok_or_else(|| format!("--test-resize {}: no pixel left", a.test_resize))?;
                    // Back to the frame's own pixels, per axis (the sizes are rounded).
                    let sx = frame.gray.width as f32 / resized.gray.width as f32;
                    let sy = frame.gray.height as f32 / resized.gray.height as f32;
                    (&resized, Some((sx, sy)))
                } else {
                    (frame, None)
                };
                let padded;
                let (frame, shift) = if a.test_canvas != 1.0 {
                    let (p, (dx, dy)) = frame.padded(a.test_canvas).ok_or_else(|| {
                        format!("--test-canvas {}: canvas too large", a.test_canvas)
                    })?;
                    padded = p;
                    (&padded, (dx as f32, dy as f32))
                } else {
                    (frame, (0.0, 0.0))
                };
                let t = Instant::now();
                let mut out = detect(&reg, &selected, frame, &params).map_err(|e| e.to_string())?;
                for d in &mut out.detections {
                    d.bbox = BBox::new(
                        d.bbox.x0 - shift.0,
                        d.bbox.y0 - shift.1,
                        d.bbox.x1 - shift.0,
                        d.bbox.y1 - shift.1,
                    );
                }
                bar.inc(1);
                run.ms.push(t.elapsed().as_secs_f64() * 1e3);
                if a.unknown_objects {
                    let serving = DetectParams {
                        unknown_objects: true,
                        min_score: DetectParams::default().min_score,
                        max_detections: DetectParams::default().max_detections,
                        fusion: DetectParams::default().fusion,
                        pieces: DetectParams::default().pieces,
                        floor_plane: None,
                        ..params.clone()
                    };
                    let out =
                        detect(&reg, &selected, frame, &serving).map_err(|e| e.to_string())?;
                    run.unknown.push(FrameEval {
                        gt: gt_of(&ds, tf.id),
                        dets: out.detections.iter().map(DetBox::from).collect(),
                    });
                }
                let info = out
                    .detections
                    .iter()
                    .map(|d| {
                        let s = reg.get(&d.model).map(|m| m.body.scorer());
                        DetInfo {
                            segment: d.segment,
                            image: s.is_some_and(|s| s.sees_image()),
                            shape: s.is_some_and(|s| s.scores_segments()),
                        }
                    })
                    .collect();
                run.frames.push(TaggedFrame {
                    fold,
                    id: tf.id,
                    gt: gt_of(&ds, tf.id),
                    info,
                    nesting: match (a.pieces.rule(a.piece_share), out.scene.as_deref()) {
                        (Some(rule), Some(scene)) => {
                            depthprior::detect::pieces::Nesting::new(&scene.segments, rule.share)
                        }
                        _ => Default::default(),
                    },
                    evidence: out.evidence.take(),
                    dets: out
                        .detections
                        .iter()
                        .map(|d| ModelDet {
                            model: d.model.clone(),
                            det: DetBox {
                                class: d.class.clone(),
                                bbox: match back {
                                    Some((sx, sy)) => BBox::new(
                                        d.bbox.x0 * sx,
                                        d.bbox.y0 * sy,
                                        d.bbox.x1 * sx,
                                        d.bbox.y1 * sy,
                                    ),
                                    None => d.bbox,
                                },
                                score: d.score,
                            },
                            has_depth: d.depth_m.is_some(),
                            appearance: d.appearance,
                            prior: d.prior,
                        })
                        .collect(),
                });
            }
        }
    }
    bar.finish_and_clear();
    modelled.sort();
    let mut docs = Vec::new();
    let mut reports = Vec::new();
    let mut curves = Vec::new();
    // Cross-fitted calibration needs splits; with given models their own calibration (if
    // any) was applied by the detector already.
    let nfolds = cv.as_ref().map_or(0, Vec::len);
    // With one model per class (the ablation) a calibration cannot change a class's ranking,
    // and cross-fitting it per fold only adds noise between folds: scores as they are.
    let primary = if nfolds > 0 && !a.ablate_priors {
        Post::Calibrated(Fusion::default())
    } else {
        // As the server would answer: the files' calibrations, the default fusion.
        Post::AsIs(Fusion::default())
    };
    let input = calibration_input(&a);
    let mut reliability_doc = Vec::new();
    let mut depth_run: Option<&Run> = None;
    let mut no_depth_reliability = Vec::new();
    let mut rel_curves = Vec::new();
    let mut det_docs = Vec::new();
    for run in &runs {
        let cross_fitted: Vec<BTreeMap<CalKey, ScoreCalibration>> = (0..nfolds)
            .map(|f| fit_calibrations(run, Some(f), input))
            .collect();
        let pieces = a.pieces.rule(a.piece_share);
        let frames = finish(run, primary, 0.5, &cross_fitted, pieces);
        let rep = evaluate(&frames, a.iou, &modelled).map_err(|e| e.to_string())?;
        let mut ms = run.ms.clone();
        ms.sort_by(f64::total_cmp);
        let med = ms.get(ms.len() / 2).copied().unwrap_or(0.0);
        print_table(&rep, &run.label, med, run.frames.len());
        let conf = confusion(&frames, a.iou);
        print_confusion(&conf, &run.label);
        if a.unknown_objects {
            print_unknown(&run.unknown, a.iou);
        }
        for c in &rep.evaluated {
            let e = &rep.classes[c];
            curves.push((
                format!("{c} ({} boxes)", e.gt),
                format!("{} AP {:.3}", run.label, e.ap),
                e.curve.clone(),
            ));
        }
        let mut doc = report_json(&rep, &a, run, med);
        doc["confusion"] = json!(conf
            .iter()
            .map(|((t, ans), n)| json!({"truth": t, "answer": ans, "count": n}))
            .collect::<Vec<_>>());
        if nfolds > 0 {
            let per = per_split(run, &frames, &split_names, a.iou, &modelled)?;
            print_splits(&per, &run.label, a.group_by.is_some());
            doc["splits"] = json!(per
                .iter()
                .map(
                    |(name, n, r)| json!({"name": name, "frames": n, "mean_ap": r.mean_ap,
                    "classes": classes_json(r)})
                )
                .collect::<Vec<_>>());
        }
        if a.detections_out.is_some() {
            det_docs.push(detections_json(
                &ds,
                run,
                &frames,
                &split_names,
                &rep,
                &modelled,
            ));
        }
        if nfolds > 0 && run.no_depth {
            // The reliability of the cross-fitted no-depth scores: what a score means for a
            // request without depth (kept in the calibration file, checked by a test).
            let scored: Vec<(f32, bool)> = rep
                .classes
                .values()
                .flat_map(|c| c.scored.clone())
                .collect();
            no_depth_reliability = reliability(&scored, 10);
        }
        if nfolds > 0 && run.prior && !run.no_depth && run.switches == PriorSwitches::ALL {
            // Fusion and calibration, measured on the same detections.
            let variants = [
                ("raw scores, NMS across models", Post::AsIs(Fusion::Nms)),
                (
                    "calibrated, NMS across models",
                    Post::Calibrated(Fusion::Nms),
                ),
                (
                    "calibrated, noisy-or fusion",
                    Post::Calibrated(Fusion::NoisyOr),
                ),
            ];
            println!("\nscores and fusion ({}):", run.label);
            let mut fusion_doc = Vec::new();
            for (name, post) in variants {
                let r = evaluate(
                    &finish(run, post, 0.5, &cross_fitted, pieces),
                    a.iou,
                    &modelled,
                )
                .map_err(|e| e.to_string())?;
                let per: Vec<String> = r
                    .evaluated
                    .iter()
                    .map(|c| format!("{c} {:.3}", r.classes[c].ap))
                    .collect();
                let scored: Vec<(f32, bool)> =
                    r.classes.values().flat_map(|c| c.scored.clone()).collect();
                let bins = reliability(&scored, 10);
                let ece = expected_calibration_error(&bins);
                println!(
                    "  {name:<32} mAP {:.3}  ECE {ece:.3}  ({})",
                    r.mean_ap,
                    per.join(", ")
                );
                rel_curves.push((name.to_string(), bins.clone()));
                fusion_doc.push(json!({
                    "variant": name, "mean_ap": r.mean_ap, "ece": ece,
                    "classes": r.evaluated.iter().map(|c| (c.clone(), json!(r.classes[c].ap))).collect::<serde_json::Map<_, _>>(),
                    "reliability": bins.iter().map(|b| json!({"lo": b.lo, "hi": b.hi, "mean_score": b.mean_score, "precision": b.precision, "count": b.count})).collect::<Vec<_>>(),
                }));
            }
            if !fusion_classes.is_empty() {
                fusion_classes.sort();
                for shape in [
                    FusionShape::Shared,
                    FusionShape::PerClass,
                    FusionShape::Bayes,
                ] {
                    let (frames, fits) = finish_learned(
                        run,
                        &cross_fitted,
                        &fusion_classes,
                        shape,
                        a.fusion_l2,
                        nfolds,
                    )?;
                    let r = evaluate(&frames, a.iou, &modelled).map_err(|e| e.to_string())?;
                    let per: Vec<String> = r
                        .evaluated
                        .iter()
                        .map(|c| format!("{c} {:.3}", r.classes[c].ap))
                        .collect();
                    let name = format!(
                        "calibrated, learned fusion ({}, l2 {})",
                        shape.name(),
                        a.fusion_l2
                    );
                    println!("  {name:<32} mAP {:.3}  ({})", r.mean_ap, per.join(", "));
                    for (k, f) in fits.iter().enumerate() {
                        println!("    fold {} weights: {}", k + 1, fusion_weights_json(f));
                    }
                    fusion_doc.push(json!({
                        "variant": name, "mean_ap": r.mean_ap,
                        "classes": r.evaluated.iter().map(|c| (c.clone(), json!(r.classes[c].ap))).collect::<serde_json::Map<_, _>>(),
                        "fold_weights": fits.iter().map(fusion_weights_json).collect::<Vec<_>>(),
                    }));
                }
                if let Some(p) = &a.fit_fusion {
                    let all = fit_calibrations(run, None, input);
                    let cals = vec![all; nfolds.max(1)];
                    let splits = fusion_splits(run, &cals, &fusion_classes);
                    let train: Vec<(&fusion_eval::Split, &[GtBox])> = splits
                        .iter()
                        .zip(&run.frames)
                        .map(|(s, f)| (s, &f.gt[..]))
                        .collect();
                    let fit = fusion_eval::fit_on(
                        &train,
                        &fusion_classes,
                        a.fusion_shape,
                        a.fusion_l2,
                        DEFAULT_IOU,
                    )?;
                    println!("  fitted on every fold: {}", fusion_weights_json(&fit));
                    let doc = depthprior::model::fusion_file::fusion_json(
                        &fit,
                        json!({
                            "dataset": a.dataset.display().to_string(),
                            "folds": nfolds,
                            "image_models": a.image_models.iter().map(|p| p.display().to_string()).collect::<Vec<_>>(),
                            "what": "fitted on the cross-validated detections of every fold (image scores cross-fitted calibrated)",
                        }),
                    );
                    std::fs::write(p, serde_json::to_string_pretty(&doc).expect("json"))
                        .map_err(|e| format!("{}: {e}", p.display()))?;
                    eprintln!("fusion → {}", p.display());
                }
            }
            doc["scores_and_fusion"] = json!(fusion_doc);
            reliability_doc.push(run.label.clone());
            depth_run = Some(run);
        }
        docs.push(doc);
        reports.push(rep);
    }
    if runs.len() > 1 {
        print_summary(&runs, &reports);
    }
    if let Some(p) = &a.detections_out {
        let doc = json!({
            "what": "each run's final detections per test frame (the ones its AP table scores); bbox is [x0, y0, x1, y1] in pixels; classes holds the run's own VOC all-point AP at `iou`",
            "dataset": a.dataset.display().to_string(),
            "iou": a.iou,
            "runs": det_docs,
        });
        std::fs::write(p, serde_json::to_string_pretty(&doc).expect("json"))
            .map_err(|e| format!("{}: {e}", p.display()))?;
        eprintln!("detections → {}", p.display());
    }
    if let Some(p) = &a.fit_score_calibration {
        write_calibrations(p, &a, nfolds, depth_run, &runs, &no_depth_reliability)?;
    }
    if let Some(p) = &a.reliability_plot {
        let png = plot_reliability(&rel_curves, 400);
        std::fs::write(p, png).map_err(|e| format!("{}: {e}", p.display()))?;
    }
    if let Some(p) = &a.out {
        let doc = if docs.len() == 1 {
            docs.pop().expect("one")
        } else {
            json!({ "runs": docs })
        };
        std::fs::write(p, serde_json::to_string_pretty(&doc).expect("json"))
            .map_err(|e| format!("{}: {e}", p.display()))?;
    }
    if let Some(p) = &a.plot {
        let png = plot_pr_panels(&curves, 300);
        std::fs::write(p, png).map_err(|e| format!("{}: {e}", p.display()))?;
    }
    Ok(())
}

/// The class confusion at the ground truth ([`confusion`]), one line per true class: what
/// the best-scored detection on its boxes said, most often first.
fn print_confusion(conf: &BTreeMap<(String, Option<String>), usize>, label: &str) {
    println!("\nconfusion ({label}): the best-scored class at each box (IoU ≥ the threshold)");
    let mut truths: Vec<&String> = conf.keys().map(|(t, _)| t).collect();
    truths.dedup();
    for t in truths {
        let mut row: Vec<(&Option<String>, usize)> = conf
            .iter()
            .filter(|((c, _), _)| c == t)
            .map(|((_, a), &n)| (a, n))
            .collect();
        row.sort_by_key(|r| std::cmp::Reverse(r.1));
        let n: usize = row.iter().map(|r| r.1).sum();
        let cells: Vec<String> = row
            .iter()
            .map(|(a, k)| format!("{} {k}", a.as_deref().unwrap_or("nothing")))
            .collect();
        println!("  {t:<10} {n:>4} boxes: {}", cells.join(", "));
    }
}

/// What the calibrations of this run read (`--calibrate-before-prior`).
fn calibration_input(a: &EvalArgs) -> CalibrationInput {
    if a.calibrate_before_prior {
        CalibrationInput::Appearance
    } else {
        CalibrationInput::Score
    }
}

/// Write the calibrations fitted on every fold: `models` from the prior run's windows with
/// depth, `models_no_depth` from the depthless run's windows (with `--depthless`), and that
/// run's cross-fitted reliability.
fn write_calibrations(
    p: &std::path::Path,
    a: &EvalArgs,
    nfolds: usize,
    depth_run: Option<&Run>,
    runs: &[Run],
    no_depth_reliability: &[depthprior::eval::Bin],
) -> Result<(), String> {
    let Some(depth_run) = depth_run else {
        return Err(
            "--fit-score-calibration needs --folds or --group-by and a run with all priors".into(),
        );
    };
    let input = calibration_input(a);
    let of_kind = |run: &Run, kind: bool| -> serde_json::Map<String, serde_json::Value> {
        let cals = fit_calibrations(run, None, input);
        let mut names: Vec<&String> = cals.keys().map(|(m, _)| m).collect();
        names.dedup();
        names
            .into_iter()
            .filter_map(|m| {
                calibration_for(&cals, m, kind).map(|c| (m.clone(), score_calibration_json(c)))
            })
            .collect()
    };
    let mut file = json!({
        "what": "per-model score calibration p = sigmoid(a + b logit(raw)), fitted on the cross-validated detections of every fold: `models` on windows with depth, `models_no_depth` on the same cross-validation with every test frame's depth removed",
        "dataset": a.dataset.display().to_string(),
        "splits": nfolds,
        "folds": a.folds,
        "group_by": a.group_by,
        "seed": a.seed,
        "models": of_kind(depth_run, true),
    });
    if let Some(nd) = runs.iter().find(|r| r.no_depth) {
        file["models_no_depth"] = json!(of_kind(nd, false));
        file["no_depth_reliability"] = json!(no_depth_reliability
            .iter()
            .map(|b| json!({"lo": b.lo, "hi": b.hi, "mean_score": b.mean_score, "precision": b.precision, "count": b.count}))
            .collect::<Vec<_>>());
    }
    std::fs::write(p, serde_json::to_string_pretty(&file).expect("json"))
        .map_err(|e| format!("{}: {e}", p.display()))?;
    eprintln!("score calibrations → {}", p.display());
    Ok(())
}

/// The unknown objects of `--unknown-objects`, against the ground truth at IoU `iou`.
fn print_unknown(frames: &[FrameEval], iou: f32) {
    use depthprior::detect::unknown::UNKNOWN_CLASS;
    let r = depthprior::eval::unknown_report(frames, iou, UNKNOWN_CLASS);
    let per = |n: usize, of: usize| n as f64 / of.max(1) as f64;
    println!(
        "unknown objects (class {UNKNOWN_CLASS}, serving defaults): {} in {} frames ({:.2}/frame); on a ground-truth box (IoU >= {iou}): {} ({:.1} %), on background: {} ({:.1} %); on a box no classed detection found: {} of the {} such boxes",
        r.objects,
        r.frames,
        per(r.objects, r.frames),
        r.on_truth,
        100.0 * per(r.on_truth, r.objects),
        r.objects - r.on_truth,
        100.0 * per(r.objects - r.on_truth, r.objects),
        r.on_missed_truth,
        r.missed_truth,
    );
}

fn print_table(rep: &EvalReport, label: &str, ms: f64, frames: usize) {
    println!("run: {label}   frames: {frames}   median ms/frame: {ms:.1}");
    println!("{:<10} {:>6} {:>6} {:>8}", "class", "gt", "dets", "AP");
    for (name, c) in &rep.classes {
        if rep.evaluated.contains(name) {
            println!("{:<10} {:>6} {:>6} {:>8.3}", name, c.gt, c.detections, c.ap);
        }
    }
    println!(
        "{:<10} {:>6} {:>6} {:>8.3}   (mean over classes with a model and ≥ 1 non-suspect box)",
        "mean_ap", "", "", rep.mean_ap
    );
}

/// One row per class, one AP column per run (markdown, ready for the README).
fn print_summary(runs: &[Run], reports: &[EvalReport]) {
    let head: Vec<&str> = runs.iter().map(|r| r.label.as_str()).collect();
    println!("\n| class | boxes | {} |", head.join(" | "));
    println!("|---|---|{}", "---|".repeat(runs.len()));
    let first = &reports[0];
    for name in &first.evaluated {
        let aps: Vec<String> = reports
            .iter()
            .map(|r| {
                r.classes
                    .get(name)
                    .map_or("–".into(), |c| format!("{:.3}", c.ap))
            })
            .collect();
        println!(
            "| {name} | {} | {} |",
            first.classes[name].gt,
            aps.join(" | ")
        );
    }
    let means: Vec<String> = reports
        .iter()
        .map(|r| format!("**{:.3}**", r.mean_ap))
        .collect();
    println!("| **mean** | | {} |", means.join(" | "));
}

/// The splits of a cross-validation run: `--folds K` (frame-level k-fold) or `--group-by
/// FIELD` (leave one group out); `None` for neither.
fn cv_splits(ds: &Dataset, a: &EvalArgs) -> Result<Option<Vec<Split>>, String> {
    let ids: Vec<u64> = ds.images.iter().map(|r| r.id).collect();
    if let Some(k) = a.folds {
        if k < 2 || k > ids.len() {
            return Err(format!("--folds must be in [2, {}] (got {k})", ids.len()));
        }
        return Ok(Some(splits::kfold(&ids, &ds.folds(k, a.seed))));
    }
    let Some(field) = &a.group_by else {
        return Ok(None);
    };
    // The record as JSON, so that a known field (`split`) groups as well as one kept in
    // `extra` (`subset`).
    let frames: Vec<(u64, Option<String>)> = ds
        .images
        .iter()
        .map(|r| {
            let v = serde_json::to_value(r).ok();
            let g = match v.as_ref().and_then(|v| v.get(field)) {
                Some(serde_json::Value::String(s)) => Some(s.clone()),
                Some(serde_json::Value::Number(n)) => Some(n.to_string()),
                Some(serde_json::Value::Bool(b)) => Some(b.to_string()),
                _ => None,
            };
            (r.id, g)
        })
        .collect();
    splits::leave_one_group_out(field, &frames)
        .map(Some)
        .map_err(|e| match e {
            SplitError::MissingField { frame, .. } => {
                let file = ds
                    .images
                    .iter()
                    .find(|r| r.id == frame)
                    .map_or("?", |r| r.file_name.as_str());
                format!("--group-by {field}: image {frame} ({file}) has no `{field}` field (a string or a number)")
            }
            e => format!("--group-by {field}: {e}"),
        })
}

fn file_name_of(ds: &Dataset, id: u64) -> String {
    ds.images
        .iter()
        .find(|r| r.id == id)
        .map_or_else(|| id.to_string(), |r| r.file_name.clone())
}

/// `--splits-out`: the splits as JSON, frames by `file_name`.
fn write_splits(p: &std::path::Path, ds: &Dataset, cv: &[Split]) -> Result<(), String> {
    let names = |ids: &[u64]| -> Vec<String> { ids.iter().map(|&i| file_name_of(ds, i)).collect() };
    let doc: Vec<serde_json::Value> = cv
        .iter()
        .map(|s| json!({"name": s.name, "train": names(&s.train), "test": names(&s.test)}))
        .collect();
    std::fs::write(p, serde_json::to_string_pretty(&doc).expect("json") + "\n")
        .map_err(|e| format!("{}: {e}", p.display()))?;
    eprintln!("splits → {}", p.display());
    Ok(())
}

/// Each split's test frames evaluated on their own: `(name, frames, report)`.
fn per_split(
    run: &Run,
    frames: &[FrameEval],
    names: &[String],
    iou: f32,
    modelled: &[String],
) -> Result<Vec<(String, usize, EvalReport)>, String> {
    names
        .iter()
        .enumerate()
        .map(|(si, name)| {
            let mine: Vec<FrameEval> = run
                .frames
                .iter()
                .zip(frames)
                .filter(|(t, _)| t.fold == si)
                .map(|(_, f)| f.clone())
                .collect();
            let r = evaluate(&mine, iou, modelled).map_err(|e| e.to_string())?;
            Ok((name.clone(), mine.len(), r))
        })
        .collect()
}

fn print_splits(per: &[(String, usize, EvalReport)], label: &str, groups: bool) {
    println!(
        "\nper {} ({label}): AP per class (its non-suspect boxes in the test frames)",
        if groups { "group" } else { "fold" }
    );
    for (name, n, r) in per {
        let cls: Vec<String> = r
            .evaluated
            .iter()
            .map(|c| format!("{c} {:.3} ({})", r.classes[c].ap, r.classes[c].gt))
            .collect();
        println!(
            "  {name:<14} {n:>3} frames  mAP {:.3}  {}",
            r.mean_ap,
            cls.join(", ")
        );
    }
}

fn classes_json(rep: &EvalReport) -> serde_json::Map<String, serde_json::Value> {
    rep.classes
        .iter()
        .filter(|(n, _)| rep.evaluated.contains(n))
        .map(|(n, c)| {
            (
                n.clone(),
                json!({"ap": c.ap, "gt": c.gt, "detections": c.detections}),
            )
        })
        .collect()
}

/// One run's final detections per frame, for `--detections-out`.
fn detections_json(
    ds: &Dataset,
    run: &Run,
    frames: &[FrameEval],
    names: &[String],
    rep: &EvalReport,
    modelled: &[String],
) -> serde_json::Value {
    let per: Vec<serde_json::Value> = run
        .frames
        .iter()
        .zip(frames)
        .map(|(t, f)| {
            json!({
                "file_name": file_name_of(ds, t.id),
                "image_id": t.id,
                "split": names.get(t.fold),
                "detections": f.dets.iter().map(|d| json!({
                    "class": d.class,
                    "bbox": [d.bbox.x0, d.bbox.y0, d.bbox.x1, d.bbox.y1],
                    "score": d.score,
                })).collect::<Vec<_>>(),
            })
        })
        .collect();
    json!({
        "run": run.label,
        "mean_ap": rep.mean_ap,
        "modelled": modelled,
        "classes": classes_json(rep),
        "frames": per,
    })
}

fn report_json(rep: &EvalReport, a: &EvalArgs, run: &Run, ms: f64) -> serde_json::Value {
    let (prior, frames) = (run.prior, run.frames.len());
    let classes = classes_json(rep);
    json!({
        "run": run.label,
        "iou": a.iou,
        "prior": prior,
        "boost_priors": {"size": run.switches.size, "height": run.switches.height, "spread": run.switches.spread},
        "support_plane": if a.ransac_plane { "ransac" } else { "dataset mask, else ransac" },
        "prior_form": if a.density_prior { "density" } else { "peak" },
        "folds": a.folds,
        "group_by": a.group_by,
        "frames": frames,
        "ms_per_frame": ms,
        "mean_ap": rep.mean_ap,
        "mean_ap_definition": "mean over classes that have at least one model and at least one non-suspect ground-truth box",
        "classes": classes,
    })
}
