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

use std::collections::BTreeMap;
use std::sync::Arc;
use std::time::Instant;

use crate::geometry::{BBox, Plane};
use crate::model::Registry;
use crate::prior::{PriorForm, SizePrior};
use crate::raster::Frame;
use crate::scene::gaps::GapFill;
use crate::scene::{SceneGeometry, SceneParams};
use crate::window::Regions;

pub use crate::model::calibration;
pub use crate::window::{features, nms};

pub use crate::window::{
    Cancel, Candidate, DetectError, FrameFeatures, Scorer, SearchParams, SearchStats,
};
pub use calibration::ScoreCalibration;
pub use fusion::Fusion;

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
    pub floor_plane: Option<Plane>,
    /// Give up (with [`DetectError::DeadlineExceeded`]) once this instant has passed.
    pub deadline: Option<Instant>,
    /// How the detections of several models of one class are combined.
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
    let segment_classes: Vec<&str> = selected
        .iter()
        .filter(|&&i| scores_segments(i))
        .map(|&i| registry.models[i].class.as_str())
        .collect();
    selected
        .iter()
        .copied()
        .filter(|&i| {
            scores_segments(i) || !segment_classes.contains(&registry.models[i].class.as_str())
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
    /// when it has one (then: the precision observed at this score in cross-validation).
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
    /// 3D position, camera frame (x right, y down, z forward), metres: the segment's centroid,
    /// else the box centre back-projected at `depth_m`; `None` without depth.
    pub position_m: Option<[f32; 3]>,
    /// Height of its top above its support surface, metres (from its segment).
    pub height_above_support_m: Option<f32>,
    /// Width, length and height on its support surface, metres (from its segment; the
    /// length is a lower bound, as the camera sees the near side only).
    pub extent_m: Option<[f32; 3]>,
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
    /// Non-maximum suppression.
    pub nms_ms: f64,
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
}

impl DetectWarning {
    /// The stable wire code (`depth_missing`, `depth_unusable`).
    pub fn code(self) -> &'static str {
        match self {
            DetectWarning::DepthMissing => "depth_missing",
            DetectWarning::DepthUnusable => "depth_unusable",
            DetectWarning::NoSupportSurface => "no_support_surface",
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
pub fn detect(
    registry: &Registry,
    models: &[usize],
    frame: &Frame,
    params: &DetectParams,
) -> Result<DetectOutput, DetectError> {
    let start = Instant::now();
    let selected: Vec<usize> = if models.is_empty() {
        (0..registry.models.len()).collect()
    } else {
        models.to_vec()
    };
    for &i in &selected {
        if i >= registry.models.len() {
            return Err(DetectError::NoSuchModel(i));
        }
    }
    check_deadline(params, start)?;
    let t0 = Instant::now();
    let feats = FrameFeatures::new(frame);
    let mut features_ms = ms_since(t0);
    check_deadline(params, start)?;
    // Scene geometry: support planes and the object segments on them, unless the caller asked
    // for the window search. `auto` falls back to windows without segments.
    let ts = Instant::now();
    let mut warnings = depth_warnings(frame);
    let scene = (params.search != SearchMode::Windows).then(|| {
        Arc::new(SceneGeometry::analyse(
            frame.depth.as_ref(),
            &frame.camera,
            params.floor_plane,
            &scene_params(registry, &selected, params),
        ))
    });
    let has_segments = scene.as_ref().is_some_and(|g| !g.segments.is_empty());
    let mode = match params.search {
        SearchMode::Auto if has_segments => SearchMode::Regions,
        SearchMode::Auto => {
            if frame.depth.is_some() && warnings.is_empty() {
                warnings.push(DetectWarning::NoSupportSurface);
            }
            SearchMode::Windows
        }
        m => m,
    };
    let regions = (mode == SearchMode::Regions).then(|| {
        let boxes = scene
            .as_ref()
            .map_or(Vec::new(), |g| g.segments.iter().map(|s| s.bbox).collect());
        let mut r = Regions::around(boxes);
        if params.require_segment {
            // Only candidates that snap to a segment (IoU ≥ SNAP_IOU) are kept, so the windows
            // that only the inside rule admits (an object within a merged segment) would be
            // scored and then dropped: don't score them.
            r.min_inside = f32::INFINITY;
        }
        Arc::new(r)
    });
    let scene_ms = ms_since(ts);
    // The models that search in this mode; then their per-frame features (edges once per
    // distinct edge setting of the active chamfer models), timed with the features.
    let selected = active_models(registry, &selected, mode, params.region_models);
    let t0 = Instant::now();
    for &i in &selected {
        registry.models[i].body.scorer().prepare(&feats);
    }
    features_ms += ms_since(t0);
    check_deadline(params, start)?;
    // The support plane, once per frame for every model that needs one: the caller's, else
    // the scene's largest, else (window search) a RANSAC estimate from depth; reported.
    let needs_plane = params.floor_plane.is_none()
        && selected.iter().any(|&i| {
            let s = registry.models[i].body.scorer();
            (params.use_prior && s.needs_support_plane()) || s.reads_support_plane()
        });
    let estimated_floor = if !needs_plane {
        None
    } else if let Some(g) = scene.as_ref().filter(|g| !g.planes.is_empty()) {
        Some(g.planes[0].plane)
    } else {
        crate::prior::plane::estimate_support_plane(frame.depth.as_ref(), &frame.camera)
    };
    let search_params = DetectParams {
        floor_plane: params.floor_plane.or(estimated_floor),
        ..params.clone()
    };
    let params = &search_params;
    check_deadline(params, start)?;

    let t1 = Instant::now();
    let segments = scene.as_ref().map_or(&[][..], |g| &g.segments[..]);
    let silhouettes = params.silhouette_chamfer && mode == SearchMode::Regions;
    if silhouettes {
        feats.set_silhouettes(segments);
    }
    let mut all = Vec::new();
    let mut stats = SearchStats::default();
    // With noisy-or, a class with several models fuses every model's evidence down to
    // [`FUSION_FLOOR`], so a detection's score does not depend on the `min_score` that then
    // filters it. Other models search down to [`SEARCH_FLOOR`] (or `min_score` if lower).
    let fused_classes: Vec<&str> = if params.fusion == Fusion::NoisyOr {
        let mut classes: Vec<&str> = selected
            .iter()
            .map(|&i| registry.models[i].class.as_str())
            .collect();
        classes.sort_unstable();
        let dup: Vec<&str> = classes
            .windows(2)
            .filter(|w| w[0] == w[1])
            .map(|w| w[0])
            .collect();
        dup
    } else {
        Vec::new()
    };
    for &i in &selected {
        let m = &registry.models[i];
        let floor = if fused_classes.contains(&m.class.as_str()) {
            params.min_score.min(FUSION_FLOOR)
        } else {
            params.min_score.min(SEARCH_FLOOR)
        };
        // A calibrated model searches with the raw threshold that its maps send to `floor`
        // (the lower of the two maps', windows with and without depth), so pruning stays
        // exact; its scores are then mapped by the map that matches each window.
        let (cal, cal_nd) = (m.score_calibration, m.score_calibration_no_depth);
        let raw_floor = match (cal, cal_nd) {
            (None, None) => floor,
            _ => {
                let t = |c: Option<ScoreCalibration>| c.map_or(floor, |c| c.raw_threshold(floor));
                let with_depth = t(cal);
                let without = t(cal_nd.or(cal));
                with_depth.min(without)
            }
        };
        let model_params = SearchParams {
            min_score: raw_floor,
            regions: regions.clone(),
            scene: regions.as_ref().and(scene.clone()),
            size_prior: params.size_priors.get(&m.class).copied(),
            ..params.search()
        };
        let (mut cands, s) = if model_params.min_score > 1.0 {
            (Vec::new(), SearchStats::default())
        } else {
            m.body.scorer().search(&feats, &model_params)?
        };
        stats.add(&s);
        if silhouettes && model_params.min_score <= 1.0 && m.body.scorer().scores_edges() {
            let sil = SearchParams {
                silhouette: true,
                ..model_params.clone()
            };
            let (c, s) = m.body.scorer().search(&feats, &sil)?;
            stats.add(&s);
            cands.extend(c);
        }
        let cands: Vec<Candidate> = cands
            .into_iter()
            .filter_map(|mut c| {
                let map = if c.depth_m.is_some() {
                    cal
                } else {
                    cal_nd.or(cal)
                };
                if let Some(map) = map {
                    c.score = map.apply(c.score);
                }
                let seg = best_segment(segments, &c.bbox);
                if let (true, Some(seg)) = (params.snap_to_segment, seg) {
                    c.bbox = seg.bbox;
                }
                let tied =
                    seg.is_some() || !(params.require_segment && mode == SearchMode::Regions);
                (c.score >= floor && tied).then_some(c)
            })
            .collect();
        all.push((i, cands));
        check_deadline(params, start)?;
    }
    let search_ms = ms_since(t1);

    // Each model's own NMS (uncapped: the cap applies to the final answer), then the models
    // of a class are combined (see `fusion`), then `min_score` and the cap. Greedy NMS visits
    // boxes in score order, so boxes below `min_score` never suppress boxes above it.
    let t2 = Instant::now();
    let per_model: Vec<(usize, Candidate)> = all
        .into_iter()
        .flat_map(|(i, cands)| {
            nms::per_class_nms(
                cands,
                |_| (),
                |c| (c.bbox, c.score),
                params.nms_iou,
                usize::MAX,
            )
            .into_iter()
            .map(move |c| (i, c))
        })
        .collect();
    let mut kept = fusion::combine(
        per_model,
        |(i, c)| (*i, registry.models[*i].class.as_str(), c.bbox, c.score),
        |(_, c), s| c.score = s,
        params.fusion,
        params.nms_iou,
        usize::MAX,
    );
    kept.retain(|(_, c)| c.score >= params.min_score);
    kept.truncate(params.max_detections);
    let detections = kept
        .into_iter()
        .map(|(i, c)| {
            let m = &registry.models[i];
            // The segment this detection is, if any: the best box overlap above SNAP_IOU.
            let seg = best_segment(segments, &c.bbox);
            let position_m = seg.map(|s| s.centroid_m).or_else(|| {
                let (u, v) = c.bbox.center();
                c.depth_m.map(|z| frame.camera.backproject(u, v, z))
            });
            Detection {
                class: m.class.clone(),
                model: m.name.clone(),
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
            }
        })
        .collect();
    let nms_ms = ms_since(t2);
    Ok(DetectOutput {
        detections,
        timing: StageTiming {
            features_ms,
            scene_ms,
            search_ms,
            nms_ms,
        },
        stats,
        estimated_floor,
        warnings,
        search: mode,
        scene,
    })
}

/// The segment whose box overlaps `b` most, if by at least [`SNAP_IOU`] (ties: the first).
fn best_segment<'s>(
    segments: &'s [crate::scene::Segment],
    b: &BBox,
) -> Option<&'s crate::scene::Segment> {
    let mut best: Option<(&crate::scene::Segment, f32)> = None;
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

    /// The facade estimates the support plane once, only when a boosted model's height prior
    /// needs one and the caller gave none, and reports it.
    #[test]
    fn facade_reports_the_estimated_floor_only_when_it_estimated_one() {
        use crate::boost::tests::toy_model;
        use crate::boost::{Stage, Stump};
        use crate::model::{LoadedModel, ModelBody, Registry};
        use crate::prior::geometric::Gaussian;
        use crate::raster::Gray;
        let (depth, cam, truth) = crate::prior::plane::tests::table_scene(30.0, 0.8, true);
        let frame = Frame::new(Gray::filled(160, 120, 90.0), Some(depth), cam).unwrap();
        // `feature`: the stump's feature; 4116 + 18 is the whole window's mean height above
        // the support (`pool-v2`).
        let registry_of = |height: bool, feature: usize| {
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
            if feature >= crate::boost::features::N_FEATURES {
                m.layout = crate::boost::features::PoolLayout::V2;
            }
            if height {
                m.priors.height = Some(Gaussian {
                    mu: 0.1,
                    sigma: 0.05,
                });
            }
            Registry::from_models(vec![LoadedModel {
                name: "toy".into(),
                class: "toy".into(),
                version: "1".into(),
                sha256: String::new(),
                source: "test".into(),
                size_prior: None,
                score_calibration: None,
                score_calibration_no_depth: None,
                body: ModelBody::Boost(m),
            }])
            .unwrap()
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
}
