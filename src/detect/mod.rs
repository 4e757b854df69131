//! The detector facade: one entry point, [`detect`], that the server, `detect`, `eval` and
//! `bench` all call. It computes the frame's features once, runs every selected model's
//! window search through the [`Scorer`] trait its family implements (depth-guided scales,
//! prior first, classifier second), then score calibration, per-model NMS, fusion and the cap.
//!
//! The facade sits above the families: it imports [`crate::model`] (the registry) and the
//! shared window primitives of [`crate::window`], never a family's internals, and no family
//! imports it. The names that moved to [`crate::window`] and [`crate::model::calibration`]
//! are re-exported here for the doors (`cli`, `server`) and the tests.

pub mod fusion;
pub mod learned;
pub mod pieces;
pub mod track;
pub mod unknown;

use std::collections::BTreeMap;
use std::sync::Arc;
use std::time::Instant;

use crate::geometry::{BBox, Plane};
use crate::model::Registry;
use crate::prior::{PriorForm, SizePrior};
use crate::raster::Frame;
use crate::scene::box3d;
pub use crate::scene::box3d::Box3d;
use crate::scene::gaps::GapFill;
use crate::scene::{SceneGeometry, SceneParams, Segment};
use crate::window::Regions;

pub use crate::model::calibration;
pub use crate::window::{features, nms};

pub use crate::model::fusion::SegmentEvidence;
pub use crate::window::{
    Cancel, Candidate, DetectError, FrameFeatures, Scorer, SearchParams, SearchStats,
};
pub use calibration::ScoreCalibration;
pub use fusion::{check_fusion, Fusion, FUSION_VALUES};
pub use learned::FusionTrace;

/// Every model searches down to this calibrated score at least, whatever `min_score` is, and
/// `min_score` then filters: so a higher `min_score` only removes detections, never moves or
/// loses one above it (the coarse-to-fine search refines only windows above its threshold, so
/// searching at a higher one could miss a peak whose coarse neighbours score below it).
pub const SEARCH_FLOOR: f32 = 0.3;

/// With noisy-or fusion, every model of a class that has several contributes its detections
/// down to this calibrated score, whatever `min_score` is: evidence below it is ignored, so
/// the fused score of a detection never depends on the threshold that filters it.
pub const FUSION_FLOOR: f32 = 0.05;

/// Search and output settings for one detection call.
#[derive(Clone, Debug, PartialEq)]
pub struct DetectParams {
    /// Drop detections whose final score is below this, in `[0, 1]`.
    pub min_score: f32,
    /// Keep at most this many detections (after NMS), highest score first.
    pub max_detections: usize,
    /// Greedy NMS overlap, IoU in `[0, 1]`; a box overlapping a better one of the same class
    /// by more than this is dropped.
    pub nms_iou: f32,
    /// Multiply by the depth priors and prune windows by them. Off = appearance only.
    pub use_prior: bool,
    /// Density (paper) or peak-normalised Gaussian for the scale prior.
    pub prior_form: PriorForm,
    /// Windows whose depth puts them beyond this many σ of the scale prior are not scored.
    pub prune_sigma: f32,
    /// Support plane for the height prior, camera coordinates; estimated from depth if `None`.
    /// Oriented as estimated planes are ([`Plane::facing_camera`]: a normal given pointing
    /// down is turned up). In a region search it is a hint beside the estimated planes
    /// ([`crate::scene::support::find_support_planes`]: the estimated planes parallel to it
    /// and above it are supports too); one that no depth point lies on is ignored, with
    /// [`DetectWarning::FloorPlaneUnsupported`].
    pub floor_plane: Option<Plane>,
    /// Give up (with [`DetectError::DeadlineExceeded`]) once this instant has passed.
    pub deadline: Option<Instant>,
    /// How the detections of several models of one class are combined: by default
    /// ([`Fusion::Auto`]) the learned fusion for the classes a loaded `fusion.json` covers,
    /// noisy-or for the others. The doors refuse [`Fusion::Learned`] without a loaded
    /// `fusion.json` ([`check_fusion`]).
    pub fusion: Fusion,
    /// Give up (with [`DetectError::Cancelled`]) once this is cancelled (the server's client
    /// has gone). Checked where the deadline is: between (template, scale) jobs and rows.
    pub cancel: Option<Cancel>,
    /// Where to look: around the object segments that depth finds, or everywhere.
    pub search: SearchMode,
    /// In a region search, report a detection that overlaps a segment's box by at least
    /// [`SNAP_IOU`] with that segment's box (the segment's mask bounds), and give it the
    /// segment's 3D measurements. Off = the window's own box (the 3D facts still come).
    pub snap_to_segment: bool,
    /// In a region search, answer only with detections tied to a segment (box IoU ≥
    /// [`SNAP_IOU`]): one hypothesis per (model, segment) after NMS, rather than every
    /// window scored inside the regions.
    pub require_segment: bool,
    /// The caller's size priors by class name, replacing the models' own for this call (for
    /// objects of their own whose size they know). Classes without an entry keep the model's.
    pub size_priors: BTreeMap<String, SizePrior>,
    /// In a region search, also score each edge-based (chamfer) model against the object
    /// segments' own contours, beside the image's edges, and keep the better window of the
    /// two (their union goes through the model's NMS).
    pub silhouette_chamfer: bool,
    /// Which of the selected models score a region search's segments.
    pub region_models: RegionModels,
    /// Short gaps in the depth filled before the scene stage segments it, and in each
    /// segment's shape descriptor ([`crate::scene::gaps`]; [`GapFill::OFF`] turns it off).
    pub depth_gaps: GapFill,
    /// In a region search, also answer each object segment that no classed detection claims
    /// as class [`unknown::UNKNOWN_CLASS`] (`object`), scored by its objectness
    /// ([`unknown`]), filtered by `min_score` like every detection. On by default (the HTTP
    /// API's `/v1/detect`, the CLI and ROS 2 get it from here; the DeepStack routes and
    /// `eval` turn it off).
    pub unknown_objects: bool,
    /// Keep only the detections of these classes (`object` among them for the unknown
    /// objects); `None` keeps every class. It filters the answer only: every selected model
    /// still runs, and a segment claimed by a class left out is not answered as `object`. A
    /// name no model detects simply matches nothing here (the doors refuse it).
    pub classes: Option<Vec<String>>,
    /// Run only the models of these families ([`FAMILIES`]: `image` for the `onnx` image
    /// models, `shape`, `chamfer`, `boost`); `None` runs every selected model. The doors
    /// check the names ([`check_families`]).
    pub families: Option<Vec<String>>,
    /// In a region search, lower (by default; or drop) a detection whose segment is a piece
    /// of a better one's: at least [`PieceRule::share`] of its pixels lie in the larger
    /// segment of a detection scored higher ([`pieces_stage`], [`pieces::apply`]). `None`
    /// keeps every piece as scored.
    pub pieces: Option<PieceRule>,
}

pub use pieces::PieceRule;

/// The family names a request may list in `families`, in order.
pub const FAMILIES: [&str; 4] = ["image", "shape", "chamfer", "boost"];

/// A model's family name: its kind, with `onnx` called `image`.
pub fn family_of(m: &crate::model::LoadedModel) -> &'static str {
    match m.body.kind() {
        "onnx" => "image",
        k => k,
    }
}

/// `Ok` when every name of `families` is one of [`FAMILIES`] and some loaded model is of that
/// family; else a message naming the first that is not (the doors put their field's name
/// before it).
pub fn check_families(registry: &Registry, families: &[String]) -> Result<(), String> {
    for f in families {
        if !FAMILIES.contains(&f.as_str()) {
            return Err(format!(
                "unknown family {f:?} (families: {})",
                FAMILIES.join(", ")
            ));
        }
        if !registry.models.iter().any(|m| family_of(m) == f) {
            let mut loaded: Vec<&str> = registry.models.iter().map(family_of).collect();
            loaded.sort_unstable();
            loaded.dedup();
            return Err(format!(
                "no loaded model is of family {f:?} (loaded: {})",
                loaded.join(", ")
            ));
        }
    }
    Ok(())
}

/// Which models score the segments of a region search.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum RegionModels {
    /// A class that has a model scoring the segments themselves (the shape family,
    /// [`crate::window::Scorer::scores_segments`]) is scored on segments by those models
    /// alone; its window models (chamfer, boosted) search only when the frame falls back to
    /// the window search. A class without such a model (a taught chamfer model, say) uses
    /// all of its models. Measured better than fusing both families on segments, in
    /// 5-fold and leave-one-subset-out cross-validation (`docs/accuracy.md`), and several
    /// times faster.
    #[default]
    SegmentFirst,
    /// Every selected model scores in and around the segments; a class's detections are
    /// fused.
    All,
}

impl RegionModels {
    /// Stable name: `segment-first`, `all`.
    pub fn name(self) -> &'static str {
        match self {
            RegionModels::SegmentFirst => "segment-first",
            RegionModels::All => "all",
        }
    }

    /// Parse a stable name.
    pub fn parse(s: &str) -> Option<RegionModels> {
        match s {
            "segment-first" => Some(RegionModels::SegmentFirst),
            "all" => Some(RegionModels::All),
            _ => None,
        }
    }
}

/// The models of `selected` (indices into `registry.models`) that search a frame in `mode`
/// under `rule`: all of them, except in a region search under
/// [`RegionModels::SegmentFirst`], where a class with a segment-scoring model keeps only
/// those.
pub fn active_models(
    registry: &Registry,
    selected: &[usize],
    mode: SearchMode,
    rule: RegionModels,
) -> Vec<usize> {
    if mode != SearchMode::Regions || rule == RegionModels::All {
        return selected.to_vec();
    }
    let scores_segments = |i: usize| registry.models[i].body.scorer().scores_segments();
    let sees_image = |i: usize| registry.models[i].body.scorer().sees_image();
    let segment_classes: Vec<&str> = selected
        .iter()
        .filter(|&&i| scores_segments(i))
        .map(|&i| registry.models[i].class.as_str())
        .collect();
    selected
        .iter()
        .copied()
        .filter(|&i| {
            scores_segments(i)
                || sees_image(i)
                || !segment_classes.contains(&registry.models[i].class.as_str())
        })
        .collect()
}

/// A detection is tied to the segment whose box it overlaps most, if by at least this IoU.
pub const SNAP_IOU: f32 = 0.5;

/// Where the detector looks.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum SearchMode {
    /// Regions when depth finds a support surface with objects on it, else windows.
    #[default]
    Auto,
    /// Only windows in and around the object segments; no detection without a segment.
    Regions,
    /// The full multi-scale sliding-window search of the papers.
    Windows,
}

impl SearchMode {
    /// Stable name: `auto`, `regions`, `windows`.
    pub fn name(self) -> &'static str {
        match self {
            SearchMode::Auto => "auto",
            SearchMode::Regions => "regions",
            SearchMode::Windows => "windows",
        }
    }

    /// Parse a stable name.
    pub fn parse(s: &str) -> Option<SearchMode> {
        match s {
            "auto" => Some(SearchMode::Auto),
            "regions" => Some(SearchMode::Regions),
            "windows" => Some(SearchMode::Windows),
            _ => None,
        }
    }
}

impl Default for DetectParams {
    /// The search settings' defaults come from [`SearchParams::default`].
    fn default() -> Self {
        let SearchParams {
            min_score,
            use_prior,
            prior_form,
            prune_sigma,
            floor_plane,
            deadline,
            cancel,
            regions: _,
            size_prior: _,
            silhouette: _,
            scene: _,
        } = SearchParams::default();
        DetectParams {
            min_score,
            max_detections: 100,
            nms_iou: 0.5,
            use_prior,
            prior_form,
            prune_sigma,
            floor_plane,
            deadline,
            fusion: Fusion::default(),
            cancel,
            search: SearchMode::default(),
            snap_to_segment: true,
            require_segment: true,
            size_priors: BTreeMap::new(),
            silhouette_chamfer: false,
            region_models: RegionModels::default(),
            depth_gaps: GapFill::DEFAULT,
            unknown_objects: true,
            classes: None,
            families: None,
            pieces: Some(PieceRule::default()),
        }
    }
}

impl DetectParams {
    /// The settings a family's window search reads, as given here.
    pub fn search(&self) -> SearchParams {
        SearchParams {
            min_score: self.min_score,
            use_prior: self.use_prior,
            prior_form: self.prior_form,
            prune_sigma: self.prune_sigma,
            floor_plane: self.floor_plane,
            deadline: self.deadline,
            cancel: self.cancel.clone(),
            regions: None,
            size_prior: None,
            silhouette: false,
            scene: None,
        }
    }
}

/// One detected object.
#[derive(Clone, Debug, PartialEq)]
pub struct Detection {
    /// Class name.
    pub class: String,
    /// Name of the model that produced it.
    pub model: String,
    /// Template id (chamfer) or `cascade` (boosted).
    pub template: String,
    /// Box in pixels, xyxy.
    pub bbox: BBox,
    /// Final score in `[0, 1]`: appearance × prior, mapped by the model's score calibration
    /// when it has one (then: the precision observed at this score in cross-validation); a
    /// calibration of the appearance (`input: appearance`, the shipped shape models) maps the
    /// appearance and multiplies the prior after it.
    pub score: f32,
    /// The classifier's probability p(o | I).
    pub appearance: f32,
    /// The product of the depth priors used (1 when priors are off).
    pub prior: f32,
    /// Mean valid depth of the inner box, metres (`f_θ`), if any.
    pub depth_m: Option<f32>,
    /// Implied real size of the measured dimension, metres, if depth is known.
    pub size_m: Option<f32>,
    /// Fraction of the inner box with valid depth.
    pub depth_valid_fraction: f32,
    /// Index of its segment in [`DetectOutput::scene`], if it overlaps one by [`SNAP_IOU`].
    pub segment: Option<usize>,
    /// 3D position, camera frame (x right, y down, z forward), metres: the centroid of the
    /// segment's *visible* points (nearer the camera than the object's centre by up to half
    /// its depth: see `box3d` for the centre), else the box centre back-projected at
    /// `depth_m`; `None` without depth.
    pub position_m: Option<[f32; 3]>,
    /// Height of its top above its support surface, metres (from its segment).
    pub height_above_support_m: Option<f32>,
    /// Width, length and height on its support surface, metres (from its segment; the
    /// length is a lower bound, as the camera sees the near side only).
    pub extent_m: Option<[f32; 3]>,
    /// The object's oriented 3D box on its support, completed beyond the visible surface
    /// ([`crate::scene::box3d`]): from its segment's points and support plane; `None` without
    /// a segment, or when the fit failed (fewer than [`crate::scene::box3d::MIN_POINTS`]
    /// points with depth, or no footprint).
    pub box3d: Option<Box3d>,
    /// The terms and weights of its score when the learned fusion made it ([`learned`]);
    /// `None` otherwise.
    pub fusion: Option<FusionTrace>,
}

/// Wall-clock time per stage, milliseconds.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct StageTiming {
    /// Edges, distance transform, integral images, channels.
    pub features_ms: f64,
    /// Scene geometry: points, support planes, segments (0 for a window search).
    pub scene_ms: f64,
    /// Window search and scoring.
    pub search_ms: f64,
    /// Non-maximum suppression, fusion and the 3D facts (`facts_ms` included).
    pub nms_ms: f64,
    /// The detections' 3D facts, their 3D boxes ([`crate::scene::box3d`]) nearly all of it:
    /// part of `nms_ms`.
    pub facts_ms: f64,
    /// The image models' own time (the `onnx` family: letterbox, inference, decode): part
    /// of `search_ms`; 0 without one.
    pub image_ms: f64,
}

/// The result of one call.
#[derive(Clone, Debug, PartialEq)]
pub struct DetectOutput {
    /// Detections, score descending, at most `max_detections`.
    pub detections: Vec<Detection>,
    /// Time per stage.
    pub timing: StageTiming,
    /// Search counters.
    pub stats: SearchStats,
    /// The support plane used by the height prior when the caller gave none and it was
    /// estimated from depth (RANSAC); `None` when a plane was given, no model needed one, or
    /// the estimate failed (the height prior is then neutral).
    pub estimated_floor: Option<Plane>,
    /// What the caller should know about this answer (missing or unusable depth), in a fixed
    /// order, no duplicates.
    pub warnings: Vec<DetectWarning>,
    /// The search that ran: [`SearchMode::Regions`] or [`SearchMode::Windows`].
    pub search: SearchMode,
    /// The support planes and object segments, when the scene was analysed (every mode but
    /// `windows`).
    pub scene: Option<Arc<SceneGeometry>>,
    /// The shape family's evidence at each segment, when a region search ran with both an
    /// image model and a segment-scoring model selected (what the learned fusion reads:
    /// `eval` fits it on these).
    pub evidence: Option<SegmentEvidence>,
}

/// Below this fraction of valid depth pixels a frame's depth is reported as unusable.
pub const MIN_USABLE_DEPTH_FRACTION: f32 = 0.05;

/// Something about the input that changed how the answer was made.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DetectWarning {
    /// The frame carried no depth: every depth prior is neutral, and each window is scored
    /// with its model's calibration for windows without depth.
    DepthMissing,
    /// The frame's depth has fewer than [`MIN_USABLE_DEPTH_FRACTION`] valid pixels: as for
    /// missing depth, almost every window falls back to the neutral prior.
    DepthUnusable,
    /// `auto` found no support surface with objects on it, and ran the full window search.
    NoSupportSurface,
    /// The caller's `floor_plane` has (almost) no depth point on it
    /// ([`crate::scene::support::SupportParams::min_given_fraction`]): it was ignored, and the
    /// support planes were estimated from depth.
    FloorPlaneUnsupported,
}

impl DetectWarning {
    /// The stable wire code (`depth_missing`, `depth_unusable`).
    pub fn code(self) -> &'static str {
        match self {
            DetectWarning::DepthMissing => "depth_missing",
            DetectWarning::DepthUnusable => "depth_unusable",
            DetectWarning::NoSupportSurface => "no_support_surface",
            DetectWarning::FloorPlaneUnsupported => "floor_plane_unsupported",
        }
    }

    /// One sentence for people.
    pub fn message(self) -> &'static str {
        match self {
            DetectWarning::DepthMissing => {
                "no depth was given: depth priors are neutral and scores use the no-depth calibration"
            }
            DetectWarning::DepthUnusable => {
                "fewer than 5% of depth pixels are valid: depth priors are mostly neutral"
            }
            DetectWarning::NoSupportSurface => {
                "depth shows no support surface with objects on it: the full window search ran"
            }
            DetectWarning::FloorPlaneUnsupported => {
                "no depth point lies on the given floor_plane (fewer than 1% of the points within 1.5 cm): it was ignored and the support planes were estimated"
            }
        }
    }
}

/// The warnings a frame's depth calls for.
pub fn depth_warnings(frame: &Frame) -> Vec<DetectWarning> {
    match &frame.depth {
        None => vec![DetectWarning::DepthMissing],
        Some(d) => {
            let n = d.data.len().max(1);
            let valid = d.data.iter().filter(|&&z| z > 0.0).count();
            if (valid as f32) < MIN_USABLE_DEPTH_FRACTION * n as f32 {
                vec![DetectWarning::DepthUnusable]
            } else {
                Vec::new()
            }
        }
    }
}

fn ms_since(t: Instant) -> f64 {
    t.elapsed().as_secs_f64() * 1e3
}

/// Run the selected models (indices into `registry.models`; all if empty) on one frame.
///
/// The stages, in order, each a function of its own with its own test:
///
/// 1. `resolve_models`: the selection, checked;
/// 2. features ([`FrameFeatures::new`]) and `scene_stage`: the scene geometry, the search
///    mode it allows and the regions a region search may score (a `SearchStage`);
/// 3. [`active_models`] in that mode, and their per-frame features (`prepare_stage`);
/// 4. `support_plane_stage`: the support plane, once per frame, for the models that need it;
/// 5. `candidates`: per model, its floor (`search_floor`, `Calibrations::raw_threshold`),
///    its scorer (`score_stage`), `calibrate_stage` and `snap_stage`;
/// 6. `nms_stage` (per model), `learned_stage` (the learned fusion's classes, [`learned`])
///    and `fuse_stage` (the models of a class, [`fusion`]);
/// 7. `filter_stage` (`min_score`), `with_unknown_objects` (the segments no classed
///    detection claims, as `object`: [`unknown`]), `classes_stage` (the `classes` kept, and
///    the cap), then `facts_stage` (the 3D facts).
///
/// A new detector family joins at step 5 through its [`Scorer`]; a new way of combining a
/// class's models joins at step 6.
pub fn detect(
    registry: &Registry,
    models: &[usize],
    frame: &Frame,
    params: &DetectParams,
) -> Result<DetectOutput, DetectError> {
    let start = Instant::now();
    let params = &DetectParams {
        floor_plane: params.floor_plane.map(Plane::facing_camera),
        ..params.clone()
    };
    let mut selected = resolve_models(registry, models)?;
    if let Some(f) = &params.families {
        selected.retain(|&i| f.iter().any(|f| f == family_of(&registry.models[i])));
    }
    check_deadline(params, start)?;
    let t0 = Instant::now();
    let feats = FrameFeatures::new(frame);
    let mut features_ms = ms_since(t0);
    check_deadline(params, start)?;
    let ts = Instant::now();
    let search = scene_stage(registry, &selected, frame, params);
    let scene_ms = ms_since(ts);
    let selected = active_models(registry, &selected, search.mode, params.region_models);
    let t0 = Instant::now();
    prepare_stage(registry, &selected, &feats);
    features_ms += ms_since(t0);
    check_deadline(params, start)?;
    let geometry = search.geometry.as_deref();
    // A given plane that no point lies on is ignored by the priors too.
    let given = params.floor_plane.filter(|_| {
        !search
            .warnings
            .contains(&DetectWarning::FloorPlaneUnsupported)
    });
    let params = &DetectParams {
        floor_plane: given,
        ..params.clone()
    };
    let estimated_floor = support_plane_stage(registry, &selected, frame, geometry, params);
    let params = &DetectParams {
        floor_plane: params.floor_plane.or(estimated_floor),
        ..params.clone()
    };
    check_deadline(params, start)?;
    let t1 = Instant::now();
    let (per_model, stats) = candidates(registry, &selected, &feats, &search, params, start)?;
    let search_ms = ms_since(t1);
    let t2 = Instant::now();
    let evidence = match search.geometry.as_deref() {
        Some(g)
            if search.mode == SearchMode::Regions
                && learned::has_image_and_shape(registry, &selected) =>
        {
            Some(learned::segment_evidence(
                registry,
                &selected,
                &feats,
                g,
                &params.size_priors,
            ))
        }
        _ => None,
    };
    let traced = learned_stage(
        registry,
        &selected,
        nms_stage(per_model, params.nms_iou),
        search.segments(),
        evidence.as_ref(),
        params.fusion,
    );
    let fused = fuse_stage(registry, traced, params);
    let fused = match params.pieces {
        Some(rule) => pieces_stage(registry, fused, search.segments(), rule),
        None => fused,
    };
    let kept = filter_stage(fused, params.min_score, usize::MAX);
    let mut answers = named(registry, kept);
    if params.unknown_objects {
        answers = with_unknown_objects(registry, &selected, &feats, &search, answers, params);
    }
    let answers = classes_stage(answers, params.classes.as_deref(), params.max_detections);
    let t3 = Instant::now();
    let detections = facts_stage(answers, search.geometry.as_deref(), frame);
    let facts_ms = ms_since(t3);
    let nms_ms = ms_since(t2);
    Ok(DetectOutput {
        detections,
        timing: StageTiming {
            features_ms,
            scene_ms,
            search_ms,
            nms_ms,
            facts_ms,
            image_ms: feats.image_ms(),
        },
        stats,
        estimated_floor,
        warnings: search.warnings,
        search: search.mode,
        scene: search.geometry,
        evidence,
    })
}

/// A candidate with the index (into `registry.models`) of the model that found it.
type ModelCandidate = (usize, Candidate);

/// A model's candidates with its index (into `registry.models`).
type ModelCandidates = (usize, Vec<Candidate>);

/// The selected models: `models` (indices into `registry.models`), or all of them if empty;
/// [`DetectError::NoSuchModel`] for an index out of range.
fn resolve_models(registry: &Registry, models: &[usize]) -> Result<Vec<usize>, DetectError> {
    let selected: Vec<usize> = if models.is_empty() {
        (0..registry.models.len()).collect()
    } else {
        models.to_vec()
    };
    match selected.iter().find(|&&i| i >= registry.models.len()) {
        Some(&i) => Err(DetectError::NoSuchModel(i)),
        None => Ok(selected),
    }
}

/// What the scene stage hands on to the search.
#[derive(Clone, Debug)]
struct SearchStage {
    /// Support planes and object segments, unless the caller asked for the window search.
    geometry: Option<Arc<SceneGeometry>>,
    /// The search that runs: [`SearchMode::Regions`] or [`SearchMode::Windows`].
    mode: SearchMode,
    /// In a region search, the windows it may score (around the segments' boxes).
    regions: Option<Arc<Regions>>,
    /// The warnings so far (the depth's, and `auto`'s fallback to windows).
    warnings: Vec<DetectWarning>,
}

impl SearchStage {
    /// The object segments (none without a scene).
    fn segments(&self) -> &[Segment] {
        self.geometry.as_ref().map_or(&[][..], |g| &g.segments[..])
    }
}

/// Scene geometry (support planes and the object segments on them) unless the caller asked
/// for the window search; the search mode (`auto` falls back to windows without segments,
/// with a [`DetectWarning::NoSupportSurface`] when the depth was otherwise fine); and the
/// regions of a region search.
fn scene_stage(
    registry: &Registry,
    selected: &[usize],
    frame: &Frame,
    params: &DetectParams,
) -> SearchStage {
    let mut warnings = depth_warnings(frame);
    let geometry = (params.search != SearchMode::Windows).then(|| {
        Arc::new(SceneGeometry::analyse_rgbd(
            frame.depth.as_ref(),
            Some(&frame.gray),
            frame.color.as_deref(),
            &frame.camera,
            params.floor_plane,
            &scene_params(registry, selected, params),
        ))
    });
    let depth_fine = frame.depth.is_some() && warnings.is_empty();
    let given_ignored = geometry
        .as_ref()
        .is_some_and(|g| params.floor_plane.is_some() && !g.planes.iter().any(|p| p.given));
    if frame.depth.is_some() && given_ignored {
        warnings.push(DetectWarning::FloorPlaneUnsupported);
    }
    let has_segments = geometry.as_ref().is_some_and(|g| !g.segments.is_empty());
    let mode = match params.search {
        SearchMode::Auto if has_segments => SearchMode::Regions,
        SearchMode::Auto => {
            if depth_fine {
                warnings.push(DetectWarning::NoSupportSurface);
            }
            SearchMode::Windows
        }
        m => m,
    };
    let mut stage = SearchStage {
        geometry,
        mode,
        regions: None,
        warnings,
    };
    if mode == SearchMode::Regions {
        let regions = search_regions(stage.segments(), params.require_segment);
        stage.regions = Some(Arc::new(regions));
    }
    stage
}

/// The windows a region search may score: around the segments' boxes, and (unless every
/// detection must snap to a segment) inside them.
fn search_regions(segments: &[Segment], require_segment: bool) -> Regions {
    let mut r = Regions::around(segments.iter().map(|s| s.bbox).collect());
    if require_segment {
        // Only candidates that snap to a segment (IoU ≥ SNAP_IOU) are kept, so the windows
        // that only the inside rule admits (an object within a merged segment) would be
        // scored and then dropped: don't score them.
        r.min_inside = f32::INFINITY;
    }
    r
}

/// The per-frame features of the models that search (edges once per distinct edge setting
/// of the active chamfer models).
fn prepare_stage(registry: &Registry, selected: &[usize], feats: &FrameFeatures) {
    for &i in selected {
        registry.models[i].body.scorer().prepare(feats);
    }
}

/// The support plane, once per frame, when a selected model needs one (for its height prior
/// or its classifier) and the caller gave none: the scene's largest, else (window search) a
/// RANSAC estimate from depth. `None` when none was needed or the estimate failed.
fn support_plane_stage(
    registry: &Registry,
    selected: &[usize],
    frame: &Frame,
    scene: Option<&SceneGeometry>,
    params: &DetectParams,
) -> Option<Plane> {
    let needs_plane = params.floor_plane.is_none()
        && selected.iter().any(|&i| {
            let s = registry.models[i].body.scorer();
            (params.use_prior && s.needs_support_plane()) || s.reads_support_plane()
        });
    if !needs_plane {
        None
    } else if let Some(g) = scene.filter(|g| !g.planes.is_empty()) {
        Some(g.planes[0].plane)
    } else {
        crate::scene::plane::estimate_support_plane(frame.depth.as_ref(), &frame.camera)
    }
}

/// Every selected model's candidates (in `selected` order): each searched by its scorer
/// ([`score_stage`]) down to its floor ([`search_floor`]), calibrated ([`calibrate_stage`])
/// and snapped to its segment ([`snap_stage`]); and the search counters, summed.
fn candidates(
    registry: &Registry,
    selected: &[usize],
    feats: &FrameFeatures,
    search: &SearchStage,
    params: &DetectParams,
    start: Instant,
) -> Result<(Vec<ModelCandidates>, SearchStats), DetectError> {
    let segments = search.segments();
    let regions = search.mode == SearchMode::Regions;
    let silhouettes = params.silhouette_chamfer && regions;
    if silhouettes {
        feats.set_silhouettes(segments);
    }
    let fused = fused_classes(registry, selected, params.fusion);
    let mut all = Vec::new();
    let mut stats = SearchStats::default();
    for &i in selected {
        let m = &registry.models[i];
        let floor = search_floor(&m.class, &fused, params.min_score);
        let cal = Calibrations::of(m);
        let model_params = SearchParams {
            min_score: cal.raw_threshold(
                floor,
                !params.use_prior || params.prior_form == PriorForm::PeakNormalized,
            ),
            regions: search.regions.clone(),
            scene: search.regions.as_ref().and(search.geometry.clone()),
            size_prior: params.size_priors.get(&m.class).copied(),
            ..params.search()
        };
        let (cands, s) = score_stage(m.body.scorer(), feats, &model_params, silhouettes)?;
        stats.add(&s);
        let cands = calibrate_stage(cands, cal, floor);
        let require = params.require_segment && regions;
        all.push((
            i,
            snap_stage(cands, segments, params.snap_to_segment, require),
        ));
        check_deadline(params, start)?;
    }
    Ok((all, stats))
}

/// The classes of which several selected models are fused by noisy-or (none under another
/// fusion): each of their models contributes down to [`FUSION_FLOOR`].
fn fused_classes<'r>(registry: &'r Registry, selected: &[usize], fusion: Fusion) -> Vec<&'r str> {
    if !fusion.noisy_or() {
        return Vec::new();
    }
    let mut classes: Vec<&str> = selected
        .iter()
        .map(|&i| registry.models[i].class.as_str())
        .collect();
    classes.sort_unstable();
    classes
        .windows(2)
        .filter(|w| w[0] == w[1])
        .map(|w| w[0])
        .collect()
}

/// The calibrated score a model of `class` searches down to: [`FUSION_FLOOR`] for a class in
/// `fused` ([`fused_classes`]), else [`SEARCH_FLOOR`]; `min_score` if lower. So a detection's
/// score does not depend on the `min_score` that then filters it.
fn search_floor(class: &str, fused: &[&str], min_score: f32) -> f32 {
    if fused.contains(&class) {
        min_score.min(FUSION_FLOOR)
    } else {
        min_score.min(SEARCH_FLOOR)
    }
}

/// A model's score calibrations: for windows with depth, and for windows without.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Calibrations {
    with_depth: Option<ScoreCalibration>,
    no_depth: Option<ScoreCalibration>,
}

impl Calibrations {
    fn of(m: &crate::model::LoadedModel) -> Calibrations {
        Calibrations {
            with_depth: m.score_calibration,
            no_depth: m.score_calibration_no_depth,
        }
    }

    /// The map of a window with or without depth (without: the no-depth map, else the other).
    fn map(self, has_depth: bool) -> Option<ScoreCalibration> {
        if has_depth {
            self.with_depth
        } else {
            self.no_depth.or(self.with_depth)
        }
    }

    /// The raw threshold below which neither map reaches `floor` (the lower of the two
    /// maps', windows with and without depth: [`ScoreCalibration::raw_bound`]), so that
    /// pruning at it loses nothing; `floor` uncalibrated. A map of the appearance bounds the
    /// raw score only when every prior is at most 1 (`priors_bounded`: the paper's density
    /// form of the scale prior is not), else nothing is pruned before it.
    fn raw_threshold(self, floor: f32, priors_bounded: bool) -> f32 {
        if self.with_depth.is_none() && self.no_depth.is_none() {
            return floor;
        }
        let t = |c: Option<ScoreCalibration>| {
            c.map_or(floor, |c| match c.input {
                calibration::CalibrationInput::Appearance if !priors_bounded => 0.0,
                _ => c.raw_bound(floor),
            })
        };
        t(self.map(true)).min(t(self.map(false)))
    }
}

/// One model's scorer on the frame: its search with `params` and, with `silhouettes` (a
/// region search's option) for an edge-based model, the search on the segments' own contours
/// too (their union goes through the model's NMS). Nothing when no raw score can reach
/// `params.min_score` (above 1: a calibration that never reaches the floor).
fn score_stage(
    scorer: &dyn Scorer,
    feats: &FrameFeatures,
    params: &SearchParams,
    silhouettes: bool,
) -> Result<(Vec<Candidate>, SearchStats), DetectError> {
    if params.min_score > 1.0 {
        return Ok((Vec::new(), SearchStats::default()));
    }
    let (mut cands, mut stats) = scorer.search(feats, params)?;
    if silhouettes && scorer.scores_edges() {
        let sil = SearchParams {
            silhouette: true,
            ..params.clone()
        };
        let (c, s) = scorer.search(feats, &sil)?;
        stats.add(&s);
        cands.extend(c);
    }
    Ok((cands, stats))
}

/// Each candidate's score mapped by the calibration matching its window (with or without
/// depth); those that reach `floor` kept, in order.
fn calibrate_stage(cands: Vec<Candidate>, cal: Calibrations, floor: f32) -> Vec<Candidate> {
    cands
        .into_iter()
        .filter_map(|mut c| {
            if let Some(map) = cal.map(c.depth_m.is_some()) {
                c.score = map.calibrate(c.score, c.appearance, c.prior);
            }
            (c.score >= floor).then_some(c)
        })
        .collect()
}

/// Each candidate given the box of its segment ([`best_segment`]) when `snap`; with
/// `require_segment`, those without a segment dropped.
fn snap_stage(
    cands: Vec<Candidate>,
    segments: &[Segment],
    snap: bool,
    require_segment: bool,
) -> Vec<Candidate> {
    cands
        .into_iter()
        .filter_map(|mut c| {
            let seg = best_segment(segments, &c.bbox);
            if let (true, Some(seg)) = (snap, seg) {
                c.bbox = seg.bbox;
            }
            (seg.is_some() || !require_segment).then_some(c)
        })
        .collect()
}

/// Each model's own NMS, uncapped (the cap applies to the final answer). Greedy NMS visits
/// boxes in score order, so boxes below `min_score` never suppress boxes above it.
fn nms_stage(per_model: Vec<ModelCandidates>, iou: f32) -> Vec<ModelCandidate> {
    per_model
        .into_iter()
        .flat_map(|(i, cands)| {
            nms::per_class_nms(cands, |_| (), |c| (c.bbox, c.score), iou, usize::MAX)
                .into_iter()
                .map(move |c| (i, c))
        })
        .collect()
}

/// The candidates with the learned fusion applied ([`learned::apply`]) to the classes it
/// scores ([`learned::learned_classes`]) when `fusion` lets it ([`Fusion::learned`]: `auto`,
/// `learned`) and the frame has the shape family's `evidence` (a region search with an image
/// model and a segment-scoring model); else every candidate as it is, untraced.
fn learned_stage(
    registry: &Registry,
    selected: &[usize],
    per_model: Vec<ModelCandidate>,
    segments: &[Segment],
    evidence: Option<&SegmentEvidence>,
    fusion: Fusion,
) -> Vec<learned::Traced> {
    let classes = match evidence {
        Some(_) if fusion.learned() => learned::learned_classes(registry, selected),
        _ => Vec::new(),
    };
    learned::apply(
        registry,
        per_model,
        &classes,
        segments,
        evidence.unwrap_or(&SegmentEvidence::default()),
    )
}

/// The models of a class combined by `params.fusion` (see [`fusion`]), uncapped, score
/// descending. The learned fusion's detections ([`learned::apply`], with a trace) count as
/// one model's: they are never combined with each other, only with the class's other models.
fn fuse_stage(
    registry: &Registry,
    per_model: Vec<learned::Traced>,
    params: &DetectParams,
) -> Vec<learned::Traced> {
    fusion::combine(
        per_model,
        |(i, c, t)| {
            let m = if t.is_some() { usize::MAX } else { *i };
            (m, registry.models[*i].class.as_str(), c.bbox, c.score)
        },
        |(_, c, _), s| c.score = s,
        params.fusion,
        params.nms_iou,
        usize::MAX,
    )
}

/// The detections `fused` (score descending) less the pieces of better ones
/// ([`pieces::apply`]: each detection's segment is [`best_segment`]'s).
fn pieces_stage(
    registry: &Registry,
    fused: Vec<learned::Traced>,
    segments: &[Segment],
    rule: PieceRule,
) -> Vec<learned::Traced> {
    if segments.is_empty() {
        return fused;
    }
    let nesting = pieces::Nesting::new(segments, rule.share);
    // Segment ids are their indices in the frame's list.
    let seg = |c: &Candidate| best_segment(segments, &c.bbox).map(|s| s.id);
    pieces::apply(
        fused,
        &nesting,
        rule,
        |(i, c, _)| (registry.models[*i].class.clone(), seg(c), c.score),
        |(_, c, _), s| c.score = s,
    )
}

/// The answer's detections: those reaching `min_score`, at most `max_detections`, in order.
fn filter_stage(
    mut kept: Vec<learned::Traced>,
    min_score: f32,
    max_detections: usize,
) -> Vec<learned::Traced> {
    kept.retain(|(_, c, _)| c.score >= min_score);
    kept.truncate(max_detections);
    kept
}

/// The detections, with the 3D facts of each one's segment ([`best_segment`]): its centroid,
/// height and extent, and its 3D box ([`box3d::of_segment`], on the frame's depth at the scene
/// stage's grid step, on the segment's support plane); without a segment, the box centre
/// back-projected at the window's depth.
fn facts_stage(
    kept: Vec<Answer>,
    geometry: Option<&SceneGeometry>,
    frame: &Frame,
) -> Vec<Detection> {
    let camera = &frame.camera;
    let (segments, planes) =
        geometry.map_or((&[][..], &[][..]), |g| (&g.segments[..], &g.planes[..]));
    let step = crate::scene::grid_step(camera);
    // One fit per segment, however many detections (classes) share it.
    let mut boxes: BTreeMap<usize, Option<Box3d>> = BTreeMap::new();
    kept.into_iter()
        .map(
            |Answer {
                 class,
                 model,
                 cand: c,
                 fusion,
             }| {
                let seg = best_segment(segments, &c.bbox);
                let position_m = seg.map(|s| s.centroid_m).or_else(|| {
                    let (u, v) = c.bbox.center();
                    c.depth_m.map(|z| camera.backproject(u, v, z))
                });
                let box3d = seg.and_then(|s| {
                    *boxes.entry(s.id).or_insert_with(|| {
                        let plane = &planes.get(s.support)?.plane;
                        box3d::of_segment(s, frame.depth.as_ref()?, camera, step, plane).ok()
                    })
                });
                Detection {
                    class,
                    model,
                    template: c.template,
                    bbox: c.bbox,
                    score: c.score,
                    appearance: c.appearance,
                    prior: c.prior,
                    depth_m: c.depth_m,
                    size_m: c.size_m,
                    depth_valid_fraction: c.depth_valid_fraction,
                    segment: seg.map(|s| s.id),
                    position_m,
                    height_above_support_m: seg.map(|s| s.height_above_support_m),
                    extent_m: seg.map(|s| s.extent_m),
                    box3d,
                    fusion,
                }
            },
        )
        .collect()
}

/// A detection before its 3D facts: its class, the model that found it, its candidate.
#[derive(Clone, Debug, PartialEq)]
struct Answer {
    class: String,
    model: String,
    cand: Candidate,
    fusion: Option<FusionTrace>,
}

/// The candidates with their models' class and name.
fn named(registry: &Registry, kept: Vec<learned::Traced>) -> Vec<Answer> {
    kept.into_iter()
        .map(|(i, cand, fusion)| {
            let m = &registry.models[i];
            Answer {
                class: m.class.clone(),
                model: m.name.clone(),
                cand,
                fusion,
            }
        })
        .collect()
}

/// The answers with, in a region search, the object segments no answer claims
/// ([`unknown::unknown_candidates`], by the selected models' objectness) as class
/// [`unknown::UNKNOWN_CLASS`], merged by score, descending (ties: the classed first).
fn with_unknown_objects(
    registry: &Registry,
    selected: &[usize],
    feats: &FrameFeatures,
    search: &SearchStage,
    mut answers: Vec<Answer>,
    params: &DetectParams,
) -> Vec<Answer> {
    let Some(scene) = search.geometry.as_deref() else {
        return answers;
    };
    if search.mode != SearchMode::Regions || scene.segments.is_empty() {
        return answers;
    }
    let Some(objectness) = unknown::objectness(registry, selected, feats, scene) else {
        return answers;
    };
    let claimed: Vec<(BBox, Option<usize>)> = answers
        .iter()
        .map(|a| {
            let b = a.cand.bbox;
            (b, best_segment(&scene.segments, &b).map(|s| s.id))
        })
        .collect();
    let found =
        unknown::unknown_candidates(&scene.segments, &objectness, &claimed, params.min_score);
    answers.extend(found.into_iter().map(|cand| Answer {
        class: unknown::UNKNOWN_CLASS.to_string(),
        model: unknown::OBJECTNESS_MODEL.to_string(),
        cand,
        fusion: None,
    }));
    answers.sort_by(|a, b| b.cand.score.total_cmp(&a.cand.score));
    answers
}

/// The answers of the classes in `classes` (all when `None`), at most `max_detections`.
fn classes_stage(
    mut answers: Vec<Answer>,
    classes: Option<&[String]>,
    max_detections: usize,
) -> Vec<Answer> {
    if let Some(keep) = classes {
        answers.retain(|a| keep.contains(&a.class));
    }
    answers.truncate(max_detections);
    answers
}

/// The segment whose box overlaps `b` most, if by at least [`SNAP_IOU`] (ties: the first).
pub(crate) fn best_segment<'s>(segments: &'s [Segment], b: &BBox) -> Option<&'s Segment> {
    let mut best: Option<(&Segment, f32)> = None;
    for s in segments {
        let iou = s.bbox.iou(b);
        if iou >= SNAP_IOU && best.is_none_or(|(_, v)| iou > v) {
            best = Some((s, iou));
        }
    }
    best.map(|(s, _)| s)
}

/// Fail with [`DetectError::DeadlineExceeded`] if the call's deadline has passed, or with
/// [`DetectError::Cancelled`] if the call was cancelled (as [`crate::window::check_deadline`]
/// does for a family's search).
pub fn check_deadline(params: &DetectParams, start: Instant) -> Result<(), DetectError> {
    crate::window::deadline_or_cancel(params.deadline, params.cancel.as_ref(), start)
}

/// The scene stage's settings for the selected models (indices into `registry.models`,
/// resolved): the defaults, with the split limit [`split_above_m`] of these models and the
/// call's gap filling.
pub fn scene_params(registry: &Registry, selected: &[usize], params: &DetectParams) -> SceneParams {
    let mut sp = SceneParams::default();
    sp.segments.split_above_m = split_above_m(registry, selected);
    sp.segments.grouping = registry.grouping;
    sp.gaps = params.depth_gaps;
    sp
}

/// How large a segment may be before it is also offered as two halves: larger than every
/// selected model's size prior allows (μ + 3σ, metres), infinite when one has no prior
/// (then no size is too large for it).
fn split_above_m(registry: &Registry, selected: &[usize]) -> f32 {
    if selected.is_empty() {
        return f32::INFINITY;
    }
    selected
        .iter()
        .map(|&i| {
            registry.models[i]
                .size_prior
                .map_or(f32::INFINITY, |p| p.mu_m + 3.0 * p.sigma_m)
        })
        .fold(0.0f32, f32::max)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::boost::tests::toy_model;
    use crate::boost::{BoostModel, Stage, Stump};
    use crate::geometry::Camera;
    use crate::model::{LoadedModel, ModelBody};
    use crate::prior::geometric::Gaussian;
    use crate::raster::{Depth, Gray};
    use crate::scene::SegmentKind;

    /// A toy boosted model of `class`: one stump on `feature` (0: the window's grey mean;
    /// 4116 + 18: its mean height above the support, `pool-v2`), a cascade that passes every
    /// window, and a height prior if `height`.
    fn toy(class: &str, height: bool, feature: usize) -> BoostModel {
        let mut m = toy_model(
            vec![Stump {
                feature,
                threshold: 150.0,
                polarity: 1,
                alpha: 1.0,
            }],
            vec![Stage {
                end: 1,
                threshold: f32::NEG_INFINITY,
            }],
        );
        m.class = class.into();
        if feature >= crate::boost::features::N_FEATURES {
            m.layout = crate::boost::features::PoolLayout::V2;
        }
        if height {
            m.priors.height = Some(Gaussian {
                mu: 0.1,
                sigma: 0.05,
            });
        }
        m
    }

    /// A loaded model named `name` of `class` around `body`, without calibration (also for
    /// the tests of [`super::learned`]).
    pub(super) fn loaded(name: &str, class: &str, body: ModelBody) -> LoadedModel {
        LoadedModel {
            name: name.into(),
            class: class.into(),
            version: "1".into(),
            sha256: String::new(),
            source: "test".into(),
            size_prior: None,
            score_calibration: None,
            score_calibration_no_depth: None,
            body,
        }
    }

    /// A registry of toy boosted models, one per class name (`toy0`, `toy1`, …).
    fn toys(classes: &[&str]) -> Registry {
        let models = classes
            .iter()
            .enumerate()
            .map(|(k, c)| loaded(&format!("toy{k}"), c, ModelBody::Boost(toy(c, false, 0))))
            .collect();
        Registry::from_models(models).unwrap()
    }

    /// A candidate with box `b`, score `score` and depth `depth_m`.
    fn cand(b: BBox, score: f32, depth_m: Option<f32>) -> Candidate {
        Candidate {
            template: "t".into(),
            bbox: b,
            score,
            appearance: score,
            distance: 0.0,
            prior: 1.0,
            depth_m,
            size_m: None,
            depth_valid_fraction: depth_m.map_or(0.0, |_| 1.0),
        }
    }

    /// A segment `id` with box `b` and made-up 3D facts.
    pub(super) fn segment(id: usize, b: BBox) -> Segment {
        Segment {
            id,
            kind: SegmentKind::Component,
            support: 0,
            bbox: b,
            mask_origin: (b.x0 as usize, b.y0 as usize),
            mask_width: b.width() as usize,
            mask: vec![true; (b.width() * b.height()) as usize],
            pixels: (b.width() * b.height()) as usize,
            centroid_m: [0.1, -0.05, 0.9 + id as f32],
            height_above_support_m: 0.12,
            extent_m: [0.08, 0.06, 0.12],
            mean_depth_m: 0.9,
            valid_fraction: 1.0,
        }
    }

    /// A table seen from 0.8 m above it, with something standing on it (`synth` is above
    /// the facade, so the plane fit's own test scene).
    fn tabletop() -> Frame {
        let (depth, cam, _) = crate::scene::plane::tests::table_scene(30.0, 0.8, true);
        Frame::new(Gray::filled(160, 120, 90.0), Some(depth), cam).unwrap()
    }

    /// A bright square on a dark background, no depth: the toy model's windows.
    fn bright_square() -> Frame {
        let mut g = Gray::filled(64, 48, 40.0);
        for y in 16..32 {
            for x in 24..40 {
                g.data[y * 64 + x] = 220.0;
            }
        }
        Frame::new(g, None, Camera::kinect_default(64, 48)).unwrap()
    }

    #[test]
    fn resolve_models_takes_all_or_the_given_ones_and_checks_them() {
        let reg = toys(&["a", "b"]);
        assert_eq!(resolve_models(&reg, &[]).unwrap(), vec![0, 1]);
        assert_eq!(resolve_models(&reg, &[1]).unwrap(), vec![1]);
        assert!(matches!(
            resolve_models(&reg, &[0, 2, 3]),
            Err(DetectError::NoSuchModel(2))
        ));
    }

    #[test]
    fn scene_stage_chooses_regions_on_segments_and_windows_without() {
        let reg = toys(&["a"]);
        let frame = tabletop();
        let auto = DetectParams::default();
        let s = scene_stage(&reg, &[0], &frame, &auto);
        assert_eq!(s.mode, SearchMode::Regions);
        assert!(s.warnings.is_empty(), "{:?}", s.warnings);
        assert!(!s.segments().is_empty());
        let r = s.regions.as_ref().expect("a region search has regions");
        let boxes: Vec<BBox> = s.segments().iter().map(|g| g.bbox).collect();
        assert_eq!(r.boxes, boxes);
        assert_eq!(
            r.min_inside,
            f32::INFINITY,
            "require_segment: no inside rule"
        );
        let loose = DetectParams {
            require_segment: false,
            ..auto.clone()
        };
        let r = scene_stage(&reg, &[0], &frame, &loose).regions.unwrap();
        assert_eq!(r.min_inside, Regions::around(Vec::new()).min_inside);
        // Asked for windows: no scene at all.
        let windows = DetectParams {
            search: SearchMode::Windows,
            ..auto.clone()
        };
        let s = scene_stage(&reg, &[0], &frame, &windows);
        assert_eq!(s.mode, SearchMode::Windows);
        assert!(s.geometry.is_none() && s.regions.is_none() && s.segments().is_empty());
        // A wall facing the camera: no support surface, windows, and a warning.
        let wall = Frame::new(
            Gray::filled(80, 60, 90.0),
            Some(Depth::from_metres(80, 60, vec![1.5; 80 * 60])),
            Camera::kinect_default(80, 60),
        )
        .unwrap();
        let s = scene_stage(&reg, &[0], &wall, &auto);
        assert_eq!(s.mode, SearchMode::Windows);
        assert_eq!(s.warnings, vec![DetectWarning::NoSupportSurface]);
        assert!(s.geometry.is_some() && s.regions.is_none());
        // No depth: the depth warning only.
        let s = scene_stage(&reg, &[0], &bright_square(), &auto);
        assert_eq!(s.mode, SearchMode::Windows);
        assert_eq!(s.warnings, vec![DetectWarning::DepthMissing]);
    }

    #[test]
    fn prepare_stage_computes_the_edges_of_the_edge_models_only() {
        let chamfer = crate::chamfer::ChamferModel {
            class: "c".into(),
            templates: Vec::new(),
            size_prior: SizePrior {
                dimension: crate::prior::SizeDimension::Height,
                mu_m: 0.2,
                sigma_m: 0.05,
            },
            logistic: crate::chamfer::Logistic::default(),
            params: crate::chamfer::ChamferParams::default(),
        };
        let reg = Registry::from_models(vec![
            loaded("b", "b", ModelBody::Boost(toy("b", false, 0))),
            loaded("c", "c", ModelBody::Chamfer(chamfer)),
        ])
        .unwrap();
        let frame = bright_square();
        let feats = FrameFeatures::new(&frame);
        prepare_stage(&reg, &[0], &feats);
        assert_eq!(feats.edge_settings_computed(), 0);
        prepare_stage(&reg, &[0, 1], &feats);
        assert_eq!(feats.edge_settings_computed(), 1);
    }

    #[test]
    fn support_plane_stage_uses_the_given_then_the_scene_then_ransac() {
        let (depth, cam, truth) = crate::scene::plane::tests::table_scene(30.0, 0.8, true);
        let frame = Frame::new(Gray::filled(160, 120, 90.0), Some(depth), cam).unwrap();
        let reg = Registry::from_models(vec![
            loaded("h", "h", ModelBody::Boost(toy("h", true, 0))),
            loaded("n", "n", ModelBody::Boost(toy("n", false, 0))),
        ])
        .unwrap();
        let p = DetectParams::default();
        let stage = |sel: &[usize], scene: Option<&SceneGeometry>, p: &DetectParams| {
            support_plane_stage(&reg, sel, &frame, scene, p)
        };
        // No model needs one, or the caller gave one, or the priors are off: none.
        assert_eq!(stage(&[1], None, &p), None);
        let given = DetectParams {
            floor_plane: Some(truth),
            ..p.clone()
        };
        assert_eq!(stage(&[0, 1], None, &given), None);
        let off = DetectParams {
            use_prior: false,
            ..p.clone()
        };
        assert_eq!(stage(&[0], None, &off), None);
        // The scene's largest plane when it has one.
        let scene = SceneGeometry::analyse(
            frame.depth.as_ref(),
            &frame.camera,
            None,
            &SceneParams::default(),
        );
        let first = scene.planes.first().expect("the table").plane;
        assert_eq!(stage(&[0], Some(&scene), &p), Some(first));
        // Else RANSAC on the depth.
        let est = stage(&[0], Some(&SceneGeometry::default()), &p).unwrap();
        assert_eq!(
            Some(est),
            crate::scene::plane::estimate_support_plane(frame.depth.as_ref(), &frame.camera)
        );
        let dot: f32 = (0..3).map(|i| est.coeffs[i] * truth.coeffs[i]).sum();
        assert!(dot > 0.99, "normal {:?} vs {:?}", est.coeffs, truth.coeffs);
    }

    #[test]
    fn fused_classes_and_search_floors() {
        let reg = toys(&["a", "b", "a"]);
        assert_eq!(fused_classes(&reg, &[0, 1, 2], Fusion::NoisyOr), vec!["a"]);
        assert!(fused_classes(&reg, &[0, 1], Fusion::NoisyOr).is_empty());
        assert!(fused_classes(&reg, &[0, 1, 2], Fusion::Nms).is_empty());
        // The learned fusion's choices fuse the classes it leaves by noisy-or too.
        assert_eq!(fused_classes(&reg, &[0, 1, 2], Fusion::Auto), vec!["a"]);
        assert_eq!(fused_classes(&reg, &[0, 1, 2], Fusion::Learned), vec!["a"]);
        let fused = ["a"];
        assert_eq!(search_floor("a", &fused, 0.5), FUSION_FLOOR);
        assert_eq!(search_floor("b", &fused, 0.5), SEARCH_FLOOR);
        assert_eq!(search_floor("b", &fused, 0.01), 0.01);
    }

    #[test]
    fn calibrations_pick_the_window_s_map_and_prune_exactly() {
        let depth = ScoreCalibration::new(-1.0, 2.0).unwrap();
        let no_depth = ScoreCalibration::new(-2.0, 1.0).unwrap();
        let none = Calibrations {
            with_depth: None,
            no_depth: None,
        };
        assert_eq!(none.raw_threshold(0.3, true), 0.3);
        assert_eq!(none.map(true), None);
        let one = Calibrations {
            with_depth: Some(depth),
            no_depth: None,
        };
        assert_eq!((one.map(true), one.map(false)), (Some(depth), Some(depth)));
        assert_eq!(one.raw_threshold(0.3, true), depth.raw_threshold(0.3));
        // A map of the appearance: the looser bound, or none under unbounded priors.
        let app = Calibrations {
            with_depth: Some(depth.with_input(calibration::CalibrationInput::Appearance)),
            no_depth: None,
        };
        assert_eq!(app.raw_threshold(0.3, true), depth.raw_threshold(0.3) * 0.3);
        assert_eq!(app.raw_threshold(0.3, false), 0.0);
        assert_eq!(one.raw_threshold(0.3, false), depth.raw_threshold(0.3));
        let both = Calibrations {
            with_depth: Some(depth),
            no_depth: Some(no_depth),
        };
        assert_eq!(both.map(false), Some(no_depth));
        let t = both.raw_threshold(0.3, true);
        assert_eq!(t, depth.raw_threshold(0.3).min(no_depth.raw_threshold(0.3)));
        // Every window at the threshold reaches the floor under one of the maps.
        assert!(depth.apply(t).max(no_depth.apply(t)) >= 0.3 - 1e-5);
        // Calibrated scores, then the floor.
        let b = BBox::new(0.0, 0.0, 10.0, 10.0);
        let cands = vec![
            cand(b, 0.6, Some(1.0)),
            cand(b, 0.6, None),
            cand(b, 0.1, None),
        ];
        let out = calibrate_stage(cands, both, 0.05);
        let scores: Vec<f32> = out.iter().map(|c| c.score).collect();
        assert_eq!(scores, vec![depth.apply(0.6), no_depth.apply(0.6)]);
        assert_eq!(calibrate_stage(vec![cand(b, 0.2, None)], none, 0.3), vec![]);
    }

    #[test]
    fn score_stage_searches_down_to_the_raw_floor_and_skips_unreachable_ones() {
        let reg = toys(&["toy"]);
        let frame = bright_square();
        let feats = FrameFeatures::new(&frame);
        let scorer = reg.models[0].body.scorer();
        let p = SearchParams {
            min_score: 0.3,
            ..SearchParams::default()
        };
        let (cands, stats) = score_stage(scorer, &feats, &p, false).unwrap();
        assert!(!cands.is_empty() && stats.windows > 0);
        assert!(cands.iter().all(|c| c.score >= 0.3));
        // Silhouettes are for edge models: the same for a boosted one.
        assert_eq!(
            score_stage(scorer, &feats, &p, true).unwrap(),
            (cands, stats)
        );
        let never = SearchParams {
            min_score: f32::INFINITY,
            ..p
        };
        let (none, stats) = score_stage(scorer, &feats, &never, false).unwrap();
        assert!(none.is_empty());
        assert_eq!(stats, SearchStats::default());
    }

    #[test]
    fn snap_stage_takes_the_segment_s_box_and_drops_the_untied() {
        let segs = [segment(0, BBox::new(10.0, 10.0, 30.0, 30.0))];
        let near = cand(BBox::new(11.0, 11.0, 31.0, 31.0), 0.9, Some(1.0));
        let far = cand(BBox::new(50.0, 50.0, 60.0, 60.0), 0.8, Some(1.0));
        let both = || vec![near.clone(), far.clone()];
        let out = snap_stage(both(), &segs, true, true);
        assert_eq!(out.len(), 1);
        assert_eq!(out[0].bbox, segs[0].bbox);
        let out = snap_stage(both(), &segs, false, false);
        assert_eq!(out, both(), "no snapping, nothing required: as they were");
        let out = snap_stage(both(), &segs, true, false);
        assert_eq!(
            out.iter().map(|c| c.bbox).collect::<Vec<_>>(),
            vec![segs[0].bbox, far.bbox]
        );
    }

    #[test]
    fn nms_stage_suppresses_within_a_model_only() {
        let b = BBox::new(0.0, 0.0, 10.0, 10.0);
        let b2 = BBox::new(1.0, 0.0, 11.0, 10.0);
        let per_model = vec![
            (0, vec![cand(b, 0.5, None), cand(b2, 0.9, None)]),
            (1, vec![cand(b, 0.4, None)]),
        ];
        let out = nms_stage(per_model, 0.5);
        let got: Vec<(usize, f32)> = out.iter().map(|(i, c)| (*i, c.score)).collect();
        assert_eq!(got, vec![(0, 0.9), (1, 0.4)]);
    }

    #[test]
    fn fuse_stage_combines_a_class_s_models() {
        let reg = toys(&["a", "a", "b"]);
        let b = BBox::new(0.0, 0.0, 10.0, 10.0);
        let items = || {
            vec![
                (0, cand(b, 0.5, None), None),
                (1, cand(b, 0.5, None), None),
                (2, cand(b, 0.5, None), None),
            ]
        };
        let noisy_or = fuse_stage(&reg, items(), &DetectParams::default());
        let got: Vec<(usize, f32)> = noisy_or.iter().map(|(i, c, _)| (*i, c.score)).collect();
        assert_eq!(got, vec![(0, 0.75), (2, 0.5)]);
        let separate = DetectParams {
            fusion: Fusion::Separate,
            ..DetectParams::default()
        };
        assert_eq!(fuse_stage(&reg, items(), &separate).len(), 3);
    }

    #[test]
    fn filter_stage_applies_min_score_then_the_cap() {
        let b = BBox::new(0.0, 0.0, 10.0, 10.0);
        let kept: Vec<learned::Traced> = [0.9, 0.8, 0.2, 0.7]
            .iter()
            .map(|&s| (0, cand(b, s, None), None))
            .collect();
        let scores =
            |v: Vec<learned::Traced>| v.iter().map(|(_, c, _)| c.score).collect::<Vec<_>>();
        assert_eq!(
            scores(filter_stage(kept.clone(), 0.5, 10)),
            vec![0.9, 0.8, 0.7]
        );
        assert_eq!(scores(filter_stage(kept, 0.5, 2)), vec![0.9, 0.8]);
    }

    #[test]
    fn facts_stage_gives_a_segment_s_3d_facts_else_the_back_projected_centre() {
        let reg = toys(&["a"]);
        let cam = Camera::kinect_default(64, 48);
        let segs = [segment(0, BBox::new(10.0, 10.0, 30.0, 30.0))];
        // A table seen from 0.6 m at 45°, and a slab 5 cm above it where the segment is.
        let table = Plane::from_camera_height(0.6, 45.0).unwrap();
        let [a, b, c, d] = table.coeffs;
        let depth = crate::raster::Depth {
            width: 64,
            height: 48,
            data: (0..64 * 48)
                .map(|i| {
                    let r = cam.backproject((i % 64) as f32, (i / 64) as f32, 1.0);
                    let lift = if segs[0].contains_pixel(i % 64, i / 64) {
                        0.05
                    } else {
                        0.0
                    };
                    -(d - lift) / (a * r[0] + b * r[1] + c * r[2])
                })
                .collect(),
        };
        let frame = Frame::new(Gray::filled(64, 48, 90.0), Some(depth), cam).unwrap();
        let geometry = SceneGeometry {
            planes: vec![crate::scene::SupportPlane {
                plane: table,
                given: true,
                inliers: 0,
                footprint: BBox::new(0.0, 0.0, 0.0, 0.0),
                hull: Vec::new(),
                axes: [[1.0, 0.0, 0.0], [0.0, 0.0, 1.0]],
                margin_m: 0.0,
            }],
            segments: segs.to_vec(),
            ..SceneGeometry::default()
        };
        let on = cand(segs[0].bbox, 0.9, Some(2.0));
        let off = cand(BBox::new(40.0, 20.0, 50.0, 30.0), 0.8, Some(2.0));
        let blind = cand(BBox::new(40.0, 20.0, 50.0, 30.0), 0.7, None);
        let d = facts_stage(
            named(&reg, vec![(0, on, None), (0, off, None), (0, blind, None)]),
            Some(&geometry),
            &frame,
        );
        assert_eq!((d[0].class.as_str(), d[0].model.as_str()), ("a", "toy0"));
        assert_eq!(d[0].segment, Some(0));
        assert_eq!(d[0].position_m, Some(segs[0].centroid_m));
        assert_eq!(d[0].extent_m, Some(segs[0].extent_m));
        assert_eq!(d[0].height_above_support_m, Some(0.12));
        // The box from the frame's depth: 5 cm high, standing on the table.
        let b3 = d[0].box3d.expect("a box on the segment");
        assert!((b3.size_m[2] - 0.05).abs() < 1e-3, "{b3:?}");
        assert!((table.height(b3.center_m) - 0.025).abs() < 1e-3, "{b3:?}");
        assert_eq!(d[1].segment, None);
        assert_eq!(d[1].position_m, Some(cam.backproject(45.0, 25.0, 2.0)));
        assert_eq!((d[1].extent_m, d[1].height_above_support_m), (None, None));
        assert_eq!(d[1].box3d, None);
        assert_eq!(d[2].position_m, None);
        assert_eq!(d[2].score, 0.7);
        // No depth under the segment: no box, and no panic.
        let blank = Frame::new(Gray::filled(64, 48, 90.0), None, cam).unwrap();
        let on = cand(segs[0].bbox, 0.9, Some(2.0));
        let d = facts_stage(named(&reg, vec![(0, on, None)]), Some(&geometry), &blank);
        assert_eq!((d[0].segment, d[0].box3d), (Some(0), None));
    }

    #[test]
    fn candidates_run_every_model_to_its_floor_and_tie_them_in_a_region_search() {
        let reg = toys(&["toy", "toy"]);
        let frame = bright_square();
        let feats = FrameFeatures::new(&frame);
        let p = DetectParams::default();
        let windows = SearchStage {
            geometry: None,
            mode: SearchMode::Windows,
            regions: None,
            warnings: Vec::new(),
        };
        let start = Instant::now();
        let (all, stats) = candidates(&reg, &[1, 0], &feats, &windows, &p, start).unwrap();
        assert_eq!(all.iter().map(|(i, _)| *i).collect::<Vec<_>>(), vec![1, 0]);
        assert!(stats.windows > 0);
        // Two models of one class under noisy-or: both down to the fusion floor.
        for (_, cands) in &all {
            assert!(!cands.is_empty());
            assert!(cands.iter().all(|c| c.score >= FUSION_FLOOR));
        }
        // A region search around a segment far from the square, every detection tied to it:
        // only windows snapped to the segment's box survive.
        let seg = segment(0, BBox::new(0.0, 0.0, 16.0, 16.0));
        let geometry = SceneGeometry {
            segments: vec![seg.clone()],
            ..SceneGeometry::default()
        };
        let regions = SearchStage {
            regions: Some(Arc::new(search_regions(&geometry.segments, true))),
            geometry: Some(Arc::new(geometry)),
            mode: SearchMode::Regions,
            warnings: Vec::new(),
        };
        let (all, _) = candidates(&reg, &[0], &feats, &regions, &p, start).unwrap();
        assert!(all[0].1.iter().all(|c| c.bbox == seg.bbox));
        // A deadline that has passed stops the search.
        let late = DetectParams {
            deadline: Some(start),
            ..p
        };
        assert!(matches!(
            candidates(&reg, &[0], &feats, &windows, &late, start),
            Err(DetectError::DeadlineExceeded { .. })
        ));
    }

    /// The facade estimates the support plane once, only when a boosted model's height prior
    /// needs one and the caller gave none, and reports it.
    #[test]
    fn facade_reports_the_estimated_floor_only_when_it_estimated_one() {
        let (depth, cam, truth) = crate::scene::plane::tests::table_scene(30.0, 0.8, true);
        let frame = Frame::new(Gray::filled(160, 120, 90.0), Some(depth), cam).unwrap();
        // `feature`: the stump's feature; 4116 + 18 is the whole window's mean height above
        // the support (`pool-v2`).
        let registry_of = |height: bool, feature: usize| {
            let body = ModelBody::Boost(toy("toy", height, feature));
            Registry::from_models(vec![loaded("toy", "toy", body)]).unwrap()
        };
        let registry_with = |height: bool| registry_of(height, 0);
        let run = |reg: &Registry, p: DetectParams| detect(reg, &[], &frame, &p);
        let est = run(&registry_with(true), DetectParams::default())
            .unwrap()
            .estimated_floor
            .expect("estimated from the table's depth");
        let dot: f32 = (0..3).map(|i| est.coeffs[i] * truth.coeffs[i]).sum();
        assert!(dot > 0.99, "normal {:?} vs {:?}", est.coeffs, truth.coeffs);
        assert!((est.coeffs[3] - truth.coeffs[3]).abs() < 0.03);
        // Given a plane, no prior, or no height prior: nothing estimated.
        let given = DetectParams {
            floor_plane: Some(truth),
            ..DetectParams::default()
        };
        assert_eq!(
            run(&registry_with(true), given).unwrap().estimated_floor,
            None
        );
        let off = DetectParams {
            use_prior: false,
            ..DetectParams::default()
        };
        assert_eq!(
            run(&registry_with(true), off.clone())
                .unwrap()
                .estimated_floor,
            None
        );
        let no_height = run(&registry_with(false), DetectParams::default()).unwrap();
        assert_eq!(no_height.estimated_floor, None);
        // A classifier that reads the height itself gets the plane with the priors off too.
        let height_feature = registry_of(false, crate::boost::features::N_FEATURES + 18);
        for p in [DetectParams::default(), off] {
            assert!(run(&height_feature, p).unwrap().estimated_floor.is_some());
        }
    }

    /// A shape model of `class` whose classifier gives every segment probability `p` (no
    /// stumps: `σ(2·bias)`), without size prior or calibration.
    fn flat_shape(class: &str, p: f32) -> LoadedModel {
        let bias = 0.5 * (p / (1.0 - p)).ln();
        let body = ModelBody::Shape(crate::shape::ShapeModel {
            class: class.into(),
            stumps: crate::shape::joint::ClassStumps {
                bias,
                stumps: Vec::new(),
            },
            size: None,
            sized: false,
            size_floor: 0.0,
            stage: None,
        });
        loaded(&format!("{class}-shape"), class, body)
    }

    /// Issue 28 item 2: segments no class claims come back as `object`, scored by the
    /// noisy-or of the classes' probabilities, never twice, and `classes` filters them.
    #[test]
    fn unclaimed_segments_are_unknown_objects() {
        let frame = tabletop();
        let weak = Registry::from_models(vec![flat_shape("a", 0.2), flat_shape("b", 0.2)]).unwrap();
        let p = DetectParams::default();
        let out = detect(&weak, &[], &frame, &p).unwrap();
        assert_eq!(out.search, SearchMode::Regions);
        assert!(!out.detections.is_empty());
        let objectness = unknown::noisy_or(&[0.2, 0.2]);
        for (k, d) in out.detections.iter().enumerate() {
            assert_eq!(
                (d.class.as_str(), d.model.as_str()),
                ("object", "objectness")
            );
            assert!((d.score - objectness).abs() < 1e-5, "{}", d.score);
            assert!(d.segment.is_some());
            for e in &out.detections[..k] {
                assert!(d.bbox.iou(&e.bbox) < unknown::CLAIM_IOU, "{d:?} {e:?}");
            }
        }
        // Off, or below min_score: none.
        let off = DetectParams {
            unknown_objects: false,
            ..p.clone()
        };
        assert!(detect(&weak, &[], &frame, &off)
            .unwrap()
            .detections
            .is_empty());
        let strict = DetectParams {
            min_score: 0.5,
            ..p.clone()
        };
        assert!(detect(&weak, &[], &frame, &strict)
            .unwrap()
            .detections
            .is_empty());
        // `classes`: the objects alone, or a class that has none.
        let only = |c: &str| DetectParams {
            classes: Some(vec![c.to_string()]),
            ..p.clone()
        };
        assert_eq!(
            detect(&weak, &[], &frame, &only("object"))
                .unwrap()
                .detections,
            out.detections
        );
        assert!(detect(&weak, &[], &frame, &only("a"))
            .unwrap()
            .detections
            .is_empty());
        // A class that reaches min_score claims its segments: no object duplicates it, even
        // when `classes` leaves the class out.
        let strong =
            Registry::from_models(vec![flat_shape("a", 0.6), flat_shape("b", 0.2)]).unwrap();
        let out = detect(&strong, &[], &frame, &p).unwrap();
        assert!(
            out.detections.iter().all(|d| d.class == "a"),
            "{:?}",
            out.detections
        );
        assert!(detect(&strong, &[], &frame, &only("object"))
            .unwrap()
            .detections
            .is_empty());
        // No segment-scoring model: no objectness, no object.
        assert!(detect(&toys(&["t"]), &[], &frame, &p)
            .unwrap()
            .detections
            .iter()
            .all(|d| d.class != "object"));
    }

    #[test]
    fn classes_stage_filters_then_caps() {
        let b = BBox::new(0.0, 0.0, 10.0, 10.0);
        let answers: Vec<Answer> = ["a", "object", "b", "a"]
            .iter()
            .map(|c| Answer {
                class: c.to_string(),
                model: "m".into(),
                cand: cand(b, 0.5, None),
                fusion: None,
            })
            .collect();
        let classes = |v: &[Answer]| v.iter().map(|a| a.class.clone()).collect::<Vec<_>>();
        assert_eq!(
            classes(&classes_stage(answers.clone(), None, 3)),
            ["a", "object", "b"]
        );
        let keep = ["a".to_string(), "object".to_string()];
        assert_eq!(
            classes(&classes_stage(answers, Some(&keep), 10)),
            ["a", "object", "a"]
        );
    }

    /// Issue 28 item 4: a given plane is oriented up; one that no point lies on is ignored
    /// with a warning.
    #[test]
    fn a_given_plane_is_turned_up_and_one_without_points_is_ignored() {
        let (depth, cam, truth) = crate::scene::plane::tests::table_scene(30.0, 0.8, true);
        let frame = Frame::new(Gray::filled(160, 120, 90.0), Some(depth), cam).unwrap();
        let reg = Registry::from_models(vec![flat_shape("a", 0.6)]).unwrap();
        let with = |plane: Option<Plane>| {
            let p = DetectParams {
                floor_plane: plane,
                ..DetectParams::default()
            };
            detect(&reg, &[], &frame, &p).unwrap()
        };
        let up = with(Some(truth));
        assert!(
            !up.detections.is_empty() && up.warnings.is_empty(),
            "{:?}",
            up.warnings
        );
        let down = with(Plane::new(truth.coeffs.map(|c| -c)));
        assert_eq!(down.detections, up.detections);
        assert_eq!(down.warnings, up.warnings);
        let g = down.scene.as_ref().unwrap();
        assert!(g.planes[0].given);
        assert_eq!(g.planes[0].plane.coeffs, truth.coeffs);
        // 20 m below the camera: no point on it.
        let nowhere = with(Plane::new([0.0, -1.0, 0.0, 20.0]));
        assert_eq!(nowhere.warnings, vec![DetectWarning::FloorPlaneUnsupported]);
        assert!(nowhere
            .scene
            .as_ref()
            .unwrap()
            .planes
            .iter()
            .all(|p| !p.given));
        let estimated = with(None);
        assert_eq!(nowhere.detections, estimated.detections);
    }

    #[test]
    fn pieces_stage_lowers_a_face_scored_inside_its_box() {
        let reg = toys(&["box", "tube"]);
        let whole = segment(0, BBox::new(0.0, 0.0, 40.0, 20.0));
        let face = segment(1, BBox::new(34.0, 0.0, 40.0, 20.0));
        let apart = segment(2, BBox::new(60.0, 0.0, 70.0, 20.0));
        let segments = vec![whole, face, apart];
        let fused: Vec<learned::Traced> = vec![
            (0, cand(segments[0].bbox, 0.8, None), None),
            (1, cand(segments[1].bbox, 0.6, None), None),
            (1, cand(segments[2].bbox, 0.3, None), None),
            (1, cand(BBox::new(100.0, 0.0, 110.0, 9.0), 0.2, None), None), // no segment
        ];
        let out = pieces_stage(&reg, fused.clone(), &segments, PieceRule::default());
        let scores: Vec<f32> = out.iter().map(|(_, c, _)| c.score).collect();
        // The face: 0.6 × (1 − 0.8) = 0.12, now below the tube apart and the untied box.
        assert_eq!(scores.len(), 4);
        assert!((scores[3] - 0.12).abs() < 1e-6, "{scores:?}");
        assert_eq!(&scores[..3], &[0.8, 0.3, 0.2]);
        // Without segments (a window search) nothing changes.
        assert_eq!(
            pieces_stage(&reg, fused.clone(), &[], PieceRule::default()),
            fused
        );
    }
}
