//! Wire types: the only serde types of the server. Core types ([`crate::detect::Detection`],
//! [`crate::geometry::BBox`]) are converted here and never serialised directly.

use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

use crate::detect::{
    DetectOutput, DetectParams, DetectWarning, Detection, Fusion, RegionModels, SearchMode,
};
use crate::geometry::BBox;
use crate::model::LoadedModel;
use crate::prior::SizeDimension;
use crate::raster::rle;
use crate::scene::box3d::Box3d;
use crate::scene::{SceneGeometry, Segment, SupportPlane};
use crate::server::extract::DEEPSTACK_MIN_CONFIDENCE;

/// Every error body.
#[derive(Clone, Debug, Serialize, Deserialize, ToSchema, PartialEq)]
pub struct ErrorBody {
    /// Always `false`.
    pub success: bool,
    /// Human message naming the field and the limit (fixed text for 5xx).
    pub error: String,
    /// Stable `snake_case` code from the error table.
    pub code: String,
    /// The request's id (also in the `x-request-id` header).
    pub request_id: String,
}

/// An `f32` default as the JSON number people write (0.3, not 0.30000001192092896).
fn wire_f32(v: f32) -> f64 {
    v.to_string().parse().unwrap_or(f64::from(v))
}

fn default_min_score() -> f64 {
    wire_f32(DetectParams::default().min_score)
}

fn default_max_detections() -> u64 {
    DetectParams::default().max_detections as u64
}

fn default_nms_iou() -> f64 {
    wire_f32(DetectParams::default().nms_iou)
}

fn default_use_prior() -> bool {
    DetectParams::default().use_prior
}

fn default_search() -> SearchDto {
    DetectParams::default().search.into()
}

fn default_region_models() -> RegionModelsDto {
    DetectParams::default().region_models.into()
}

fn default_fusion() -> FusionChoiceDto {
    DetectParams::default().fusion.into()
}

fn default_snap() -> bool {
    DetectParams::default().snap_to_segment
}

fn default_unknown_objects() -> bool {
    DetectParams::default().unknown_objects
}

fn default_masks() -> bool {
    false
}

/// Where the detector looks: `auto` (the object segments that depth finds on a support
/// surface, else everywhere), `regions` (only in and around those segments) or `windows` (the
/// full multi-scale sliding-window search).
#[derive(Clone, Copy, Debug, Serialize, Deserialize, ToSchema, PartialEq, Eq)]
#[serde(rename_all = "lowercase")]
pub enum SearchDto {
    /// Regions when depth finds a support surface with objects on it, else windows.
    Auto,
    /// Only windows in and around the object segments.
    Regions,
    /// The full sliding-window search.
    Windows,
}

impl From<SearchMode> for SearchDto {
    fn from(m: SearchMode) -> Self {
        match m {
            SearchMode::Auto => SearchDto::Auto,
            SearchMode::Regions => SearchDto::Regions,
            SearchMode::Windows => SearchDto::Windows,
        }
    }
}

/// Which models score the object segments of a region search: `segment-first` (a class
/// with a shape model is scored on segments by it alone; its chamfer and boosted models
/// search only when the frame falls back to the window search) or `all` (every model scores
/// the segments, and a class's detections are fused).
#[derive(Clone, Copy, Debug, Serialize, Deserialize, ToSchema, PartialEq, Eq)]
#[serde(rename_all = "kebab-case")]
pub enum RegionModelsDto {
    /// A class's segment-scoring (shape) models alone, where it has one.
    SegmentFirst,
    /// Every model.
    All,
}

impl From<RegionModels> for RegionModelsDto {
    fn from(m: RegionModels) -> Self {
        match m {
            RegionModels::SegmentFirst => RegionModelsDto::SegmentFirst,
            RegionModels::All => RegionModelsDto::All,
        }
    }
}

/// How a class's models are combined: `auto` (the learned fusion of a loaded `fusion.json`
/// for the classes it covers, noisy-or for the others), `noisy-or` (noisy-or even where a
/// `fusion.json` covers the class), `learned` (as `auto`, refused when no `fusion.json` is
/// loaded) or `none` (no fusion: one NMS across the class's models).
#[derive(Clone, Copy, Debug, Serialize, Deserialize, ToSchema, PartialEq, Eq)]
#[serde(rename_all = "kebab-case")]
pub enum FusionChoiceDto {
    /// The learned fusion where a loaded `fusion.json` covers the class, else noisy-or.
    Auto,
    /// Noisy-or of agreeing models' scores, then NMS.
    NoisyOr,
    /// The learned fusion; `invalid_parameter` when no `fusion.json` is loaded.
    Learned,
    /// No fusion: one NMS across the class's models.
    None,
}

impl From<Fusion> for FusionChoiceDto {
    fn from(f: Fusion) -> Self {
        match f {
            Fusion::Auto => FusionChoiceDto::Auto,
            Fusion::NoisyOr => FusionChoiceDto::NoisyOr,
            Fusion::Learned => FusionChoiceDto::Learned,
            Fusion::Nms | Fusion::Separate => FusionChoiceDto::None,
        }
    }
}

/// Detection parameters: the `params` JSON part, the same keys as plain form fields, or the
/// `params` object of a JSON body. Every key is optional; the defaults of `min_score`,
/// `max_detections`, `nms_iou` and `use_prior` are `DetectParams::default()`'s, the same as
/// the command line's.
#[derive(Clone, Debug, Default, Serialize, Deserialize, ToSchema, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct ParamsDto {
    /// Focal length x, pixels (> 0). Default: `fy` when given, else Kinect 525 scaled to the
    /// image width. Required with disparity depth.
    pub fx: Option<f64>,
    /// Focal length y, pixels (> 0). Default: `fx` (given or defaulted).
    pub fy: Option<f64>,
    /// Principal point x, pixels. Default: image centre.
    pub cx: Option<f64>,
    /// Principal point y, pixels. Default: image centre.
    pub cy: Option<f64>,
    /// Metres per unit of integer depth (default 0.001: millimetres). Not with disparity.
    pub depth_scale: Option<f64>,
    /// Stereo baseline, metres: the depth part then holds disparity in pixels (any format; a
    /// PFM depth is always disparity). Disparity needs `fx` and `baseline_m`, both given.
    pub baseline_m: Option<f64>,
    /// Model names to run; empty, absent or `["all"]` = every model. As a form field: a
    /// comma-separated list or `all`.
    pub models: Option<Vec<String>>,
    /// Minimum final score in `[0, 1]`. Scores of calibrated models estimate precision, so the
    /// threshold means the same for every class and model. On the DeepStack routes: instead of
    /// `min_confidence` (both is `duplicate_part`).
    #[schema(default = default_min_score)]
    pub min_score: Option<f64>,
    /// At most this many detections, 1 ..= 1000.
    #[schema(default = default_max_detections)]
    pub max_detections: Option<u64>,
    /// NMS overlap in `[0, 1]`.
    #[schema(default = default_nms_iou)]
    pub nms_iou: Option<f64>,
    /// Use the depth priors.
    #[schema(default = default_use_prior)]
    pub use_prior: Option<bool>,
    /// Support plane `[a, b, c, d]`, camera coordinates, metres. Oriented as the estimated
    /// planes are (a normal given pointing down is turned up), and a hint beside them: the
    /// estimated planes parallel to it (within 10°) and above it are supports too (a table
    /// above a given floor). One that no depth point lies on (fewer than 1 % of the sampled
    /// points within 1.5 cm) is ignored, with the warning `floor_plane_unsupported`.
    pub floor_plane: Option<Vec<f64>>,
    /// Camera height above the floor, metres (with `camera_pitch_deg`, instead of `floor_plane`).
    pub camera_height_m: Option<f64>,
    /// Camera pitch down from horizontal, degrees.
    pub camera_pitch_deg: Option<f64>,
    /// Deadline for queue wait plus detection, milliseconds, 1 ..= 600000.
    pub timeout_ms: Option<u64>,
    /// Where to look: `auto`, `regions` or `windows` (see [`SearchDto`]); any other value is
    /// `invalid_parameter`.
    #[schema(value_type = Option<SearchDto>, default = default_search)]
    pub search: Option<String>,
    /// Which models score the segments of a region search: `segment-first` or `all` (see
    /// [`RegionModelsDto`]); any other value is `invalid_parameter`.
    #[schema(value_type = Option<RegionModelsDto>, default = default_region_models)]
    pub region_models: Option<String>,
    /// How a class's models are combined: `auto`, `noisy-or`, `learned` or `none` (see
    /// [`FusionChoiceDto`]); any other value, or `learned` with no `fusion.json` loaded, is
    /// `invalid_parameter` naming `fusion`. No effect on a class with one model.
    #[schema(value_type = Option<FusionChoiceDto>, default = default_fusion)]
    pub fusion: Option<String>,
    /// Attach each detection's segment mask (COCO RLE) to `/v1/detect` answers. No effect on
    /// the DeepStack routes.
    #[schema(default = default_masks)]
    pub masks: Option<bool>,
    /// In a region search, report a detection that overlaps an object segment's box by at
    /// least IoU 0.5 with that segment's box; `false` keeps the window's own box (the 3D
    /// measurements come either way).
    #[schema(default = default_snap)]
    pub snap: Option<bool>,
    /// Size priors of your own objects, by class name, for this request: each replaces the
    /// class's models' prior on the real height of the object's box (box height × depth /
    /// fy, metres; for the shape models, the object's largest dimension, the larger of its
    /// extent on the table and its height). Either `{"mean_m": 0.10, "sd_m": 0.02}` or a range
    /// `{"min_m": 0.08, "max_m": 0.12}` (read as mean = its middle, sd = a quarter of its
    /// width, so the range holds 95 %). As a form field: the same JSON object as text.
    pub size_prior: Option<std::collections::BTreeMap<String, SizePriorRequestDto>>,
    /// In a region search, also answer each object segment that no classed detection claims
    /// (box IoU ≥ 0.5 with it, or half the smaller segment's pixels shared) as class
    /// `object`, scored by its objectness (the noisy-or of the shape classifier's class
    /// probabilities, filtered by `min_score`), with its `box3d` and mask. Default `true` on
    /// `/v1/detect`, `false` on the DeepStack routes.
    #[schema(default = default_unknown_objects)]
    pub unknown_objects: Option<bool>,
    /// Keep only the detections of these classes (`object` for the unknown objects); absent
    /// or empty = every class. A name that is neither a loaded model's class nor `object` is
    /// `invalid_parameter`. Every model still runs: a segment claimed by a class left out is
    /// not answered as `object`. As a form field: a comma-separated list.
    pub classes: Option<Vec<String>>,
    /// Run only the models of these families: `image` (the `onnx` image models), `shape`,
    /// `chamfer`, `boost`; absent or empty = every family. A name that is not one of those,
    /// or a family no loaded model is of, is `invalid_parameter` naming `families`. As a
    /// form field: a comma-separated list.
    #[schema(example = json!(["image", "shape"]))]
    pub families: Option<Vec<String>>,
    /// In a region search, answer only detections tied to an object segment (box IoU ≥
    /// 0.5): `false` keeps an image model's box that no segment backs, scored by the image
    /// alone (and by the learned fusion's image-only terms), with its window's depth.
    #[schema(default = default_require_segment)]
    pub require_segment: Option<bool>,
    /// A name for the client's stream of frames, e.g. its camera's: 1 to 64 ASCII letters,
    /// digits, `-`, `_` or `.` (anything else is `invalid_parameter` naming `stream`). With it,
    /// `/v1/detect` tracks the stream's objects across its requests, in the order the
    /// requests start detection, and each detection carries a `track_id`. The server
    /// remembers at most 256 streams (a new one beyond them forgets the least recently used)
    /// and forgets a stream no request has named for 10 minutes; a forgotten stream starts
    /// again at id 1. No effect on the DeepStack routes.
    #[schema(pattern = "^[A-Za-z0-9._-]{1,64}$", example = "kitchen-cam")]
    pub stream: Option<String>,
}

fn default_require_segment() -> bool {
    true
}

/// One class's size prior in a request: mean and sd, or a range, in metres (0 < v ≤ 10).
#[derive(Clone, Debug, Default, Serialize, Deserialize, ToSchema, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct SizePriorRequestDto {
    /// Mean real height, metres (with `sd_m`).
    pub mean_m: Option<f64>,
    /// Standard deviation, metres (with `mean_m`).
    pub sd_m: Option<f64>,
    /// Smallest real height, metres (with `max_m`).
    pub min_m: Option<f64>,
    /// Largest real height, metres (with `min_m`).
    pub max_m: Option<f64>,
}

/// Multipart body of `POST /v1/detect` (documentation of the parts).
#[derive(Clone, Debug, ToSchema)]
#[allow(dead_code)]
pub struct DetectMultipart {
    /// PNG, JPEG, PGM or TIFF.
    #[schema(value_type = String, format = Binary)]
    pub image: Vec<u8>,
    /// Optional depth: 16-bit PNG, float TIFF, `.npy`, or PFM disparity.
    #[schema(value_type = Option<String>, format = Binary)]
    pub depth: Option<Vec<u8>>,
    /// Optional JSON [`ParamsDto`]; its keys may also be sent as plain form fields.
    #[schema(value_type = Option<String>)]
    pub params: Option<String>,
}

/// JSON body of `POST /v1/detect`, for clients that cannot send multipart.
#[derive(Clone, Debug, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct DetectJsonRequest {
    /// The image file, base64 (standard alphabet).
    #[schema(content_encoding = "base64", min_length = 1)]
    pub image: String,
    /// The depth file, base64.
    #[schema(content_encoding = "base64")]
    pub depth: Option<String>,
    /// Parameters.
    pub params: Option<ParamsDto>,
}

fn default_min_confidence() -> f64 {
    DEEPSTACK_MIN_CONFIDENCE
}

/// Multipart body of `POST /v1/vision/detection` and `POST /v1/vision/custom/{name}`
/// (DeepStack).
#[derive(Clone, Debug, ToSchema)]
#[allow(dead_code)]
pub struct DeepStackMultipart {
    /// The image.
    #[schema(value_type = String, format = Binary)]
    pub image: Vec<u8>,
    /// Minimum confidence in `[0, 1]` (DeepStack's default). `min_score` may be sent instead;
    /// both is `duplicate_part`.
    #[schema(value_type = f64, minimum = 0.0, maximum = 1.0, required = false, default = default_min_confidence)]
    pub min_confidence: Option<String>,
    /// API key, when keys are configured (or send `Authorization: Bearer`).
    #[schema(value_type = Option<String>)]
    pub api_key: Option<String>,
    /// Optional depth.
    #[schema(value_type = Option<String>, format = Binary)]
    pub depth: Option<Vec<u8>>,
    /// Also answer the object segments no class claims, as `object` (a `/v1/detect`
    /// parameter, off here by default: DeepStack clients expect the classes they know).
    #[schema(value_type = Option<bool>, default = false)]
    pub unknown_objects: Option<String>,
}

/// A box in pixels, `xyxy`.
#[derive(Clone, Copy, Debug, Serialize, Deserialize, ToSchema, PartialEq)]
pub struct BBoxDto {
    /// Left, pixels.
    pub x0: f32,
    /// Top, pixels.
    pub y0: f32,
    /// Right (exclusive), pixels.
    pub x1: f32,
    /// Bottom (exclusive), pixels.
    pub y1: f32,
}

impl From<&BBox> for BBoxDto {
    fn from(b: &BBox) -> Self {
        BBoxDto {
            x0: b.x0,
            y0: b.y0,
            x1: b.x1,
            y1: b.y1,
        }
    }
}

/// A binary mask over the whole image, COCO run-length encoded (compressed `counts` string,
/// as pycocotools' `maskUtils.encode` writes it; column-major runs, zeros first).
#[derive(Clone, Debug, Serialize, Deserialize, ToSchema, PartialEq)]
pub struct RleDto {
    /// `[height, width]` of the image, pixels.
    #[schema(example = json!([480, 640]))]
    pub size: [usize; 2],
    /// The compressed COCO RLE counts string.
    pub counts: String,
}

impl RleDto {
    /// The mask of `segment` in an image of `width × height` pixels.
    pub fn of_segment(segment: &Segment, width: usize, height: usize) -> RleDto {
        let crop_w = segment.mask_width;
        let crop_h = segment.mask.len().checked_div(crop_w).unwrap_or(0);
        let (x0, y0) = segment.mask_origin;
        let crop = &segment.mask[..crop_w * crop_h];
        let r = rle::encode_crop(crop, x0, y0, crop_w, crop_h, width, height);
        RleDto {
            size: [r.height, r.width],
            counts: r.to_coco_string(),
        }
    }
}

fn finite3(v: Option<[f32; 3]>) -> Option<[f32; 3]> {
    v.filter(|a| a.iter().all(|x| x.is_finite()))
}

/// One detection (the same record the CLI prints).
#[derive(Clone, Debug, Serialize, Deserialize, ToSchema, PartialEq)]
pub struct DetectionDto {
    /// Class name.
    pub class: String,
    /// Model that produced it.
    pub model: String,
    /// Template id or `cascade`.
    pub template: String,
    /// Box, pixels.
    pub bbox: BBoxDto,
    /// Final score in `[0, 1]`: appearance × prior, mapped by the model's score calibration
    /// (the precision such detections had in cross-validation), fused across a class's models.
    pub score: f32,
    /// p(object | appearance).
    pub appearance: f32,
    /// Product of the depth priors.
    pub prior: f32,
    /// Mean depth of the inner box, metres.
    pub depth_m: Option<f32>,
    /// Implied real size, metres.
    pub size_m: Option<f32>,
    /// Fraction of the inner box with valid depth.
    pub depth_valid_fraction: f32,
    /// 3D position `[x, y, z]`, metres, camera frame (x right, y down, z forward): its
    /// segment's centroid, else the box centre back-projected at `depth_m`; `null` without
    /// depth.
    #[schema(example = json!([0.05, 0.12, 0.91]))]
    pub position_m: Option<[f32; 3]>,
    /// Height of its top above its support surface, metres (from its segment); `null`
    /// without a segment.
    pub height_above_support_m: Option<f32>,
    /// `[width, length, height]` on its support surface, metres (from its segment; the
    /// length is a lower bound, as the camera sees the near side only); `null` without a
    /// segment.
    #[schema(example = json!([0.08, 0.06, 0.11]))]
    pub extent_m: Option<[f32; 3]>,
    /// The object's oriented 3D box on its support surface, camera frame, completed beyond the
    /// visible surface (a circle fitted to a round object's visible arc, a minimum-area
    /// rectangle for the rest); `null` without a segment or when too few of its points have
    /// depth.
    pub box3d: Option<Box3dDto>,
    /// Id of its object segment (an index into the frame's segments: `segments_found`), when
    /// its box overlaps that segment's box by IoU ≥ 0.5; `null` otherwise.
    pub segment: Option<usize>,
    /// Its segment's pixels over the whole image, COCO RLE: present only when the request
    /// asked for `masks` and the detection has a segment.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mask: Option<RleDto>,
    /// How the learned fusion of an image model with the shape family made its score
    /// (`score = σ(bias + Σ weights[t] · terms[t])`): present only on such detections.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub fusion: Option<FusionDto>,
    /// The object's id across the frames of the request's `stream` (the same object keeps
    /// it; a new one, or one unseen for too long, gets a new id): present only when the
    /// request named a `stream`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schema(minimum = 1)]
    pub track_id: Option<u64>,
}

/// The terms and weights of a learned-fusion score, by term name (`image_logit`,
/// `image_present`, `shape_logit`, `competitor_logit`, `size_log_prior`, `segment_present`).
#[derive(Clone, Debug, Serialize, Deserialize, ToSchema, PartialEq)]
pub struct FusionDto {
    /// The terms' values at this detection.
    #[schema(example = json!({"image_logit": 2.1, "image_present": 1.0, "shape_logit": 0.4, "competitor_logit": -1.3, "size_log_prior": -0.2, "segment_present": 1.0}))]
    pub terms: std::collections::BTreeMap<String, f32>,
    /// The class's fitted weight of each term.
    pub weights: std::collections::BTreeMap<String, f32>,
    /// The class's fitted bias.
    pub bias: f32,
}

impl FusionDto {
    /// The trace's terms and weights by name.
    pub fn of(t: &crate::detect::FusionTrace) -> FusionDto {
        use crate::model::fusion::TERMS;
        let named = |v: &[f32]| {
            TERMS
                .iter()
                .map(|n| n.to_string())
                .zip(v.iter().copied())
                .collect()
        };
        FusionDto {
            terms: named(&t.terms),
            weights: named(&t.weights.weights),
            bias: t.weights.bias,
        }
    }
}

impl From<&Detection> for DetectionDto {
    fn from(d: &Detection) -> Self {
        DetectionDto {
            class: d.class.clone(),
            model: d.model.clone(),
            template: d.template.clone(),
            bbox: BBoxDto::from(&d.bbox),
            score: d.score,
            appearance: d.appearance,
            prior: d.prior,
            depth_m: d.depth_m.filter(|v| v.is_finite()),
            size_m: d.size_m.filter(|v| v.is_finite()),
            depth_valid_fraction: d.depth_valid_fraction,
            position_m: finite3(d.position_m),
            height_above_support_m: d.height_above_support_m.filter(|v| v.is_finite()),
            extent_m: finite3(d.extent_m),
            box3d: d.box3d.as_ref().and_then(Box3dDto::of),
            segment: d.segment,
            mask: None,
            fusion: d.fusion.as_ref().map(FusionDto::of),
            track_id: None,
        }
    }
}

/// An oriented 3D box, camera frame (x right, y down, z forward), metres.
#[derive(Clone, Debug, Serialize, Deserialize, ToSchema, PartialEq)]
pub struct Box3dDto {
    /// Centre: the footprint's centre, half the height above the support.
    #[schema(example = json!([0.04, 0.09, 0.93]))]
    pub center_m: [f32; 3],
    /// `[length, width, height]` along the box's x (the footprint's major axis), y and z (the
    /// support's normal, up).
    #[schema(example = json!([0.16, 0.06, 0.22]))]
    pub size_m: [f32; 3],
    /// Rotation from the box's axes to the camera's, unit quaternion `[x, y, z, w]`.
    #[schema(example = json!([0.35, 0.61, -0.61, 0.35]))]
    pub orientation_xyzw: [f32; 4],
    /// The footprint fitted: `circle` (round object: length = width = diameter) or
    /// `rectangle`.
    #[schema(example = "rectangle")]
    pub footprint: String,
    /// Why the box may be less than the object: `flat` (top within 3 mm of the support) or
    /// `cut_by_border` (its segment touches the image border, the footprint may be a lower
    /// bound); absent otherwise.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub caveat: Option<String>,
}

impl Box3dDto {
    /// The wire form of `b`; `None` if any value is not finite.
    pub fn of(b: &Box3d) -> Option<Box3dDto> {
        let finite = b
            .center_m
            .iter()
            .chain(&b.size_m)
            .chain(&b.orientation_xyzw)
            .all(|v| v.is_finite());
        finite.then(|| Box3dDto {
            center_m: b.center_m,
            size_m: b.size_m,
            orientation_xyzw: b.orientation_xyzw,
            footprint: b.footprint.name().to_string(),
            caveat: b.caveat.map(|c| c.name().to_string()),
        })
    }
}

impl DetectionDto {
    /// The wire form of `d`, with its segment's mask (an image of `width × height` pixels)
    /// when `masks` is set and the detection has a segment in `scene`.
    pub fn with_mask(
        d: &Detection,
        scene: Option<&SceneGeometry>,
        masks: bool,
        width: usize,
        height: usize,
    ) -> DetectionDto {
        let mask = d
            .segment
            .filter(|_| masks)
            .and_then(|id| scene?.segments.iter().find(|s| s.id == id))
            .map(|s| RleDto::of_segment(s, width, height));
        DetectionDto {
            mask,
            ..DetectionDto::from(d)
        }
    }
}

/// A support surface (table, floor, shelf) that depth found, or the one the request gave.
#[derive(Clone, Debug, Serialize, Deserialize, ToSchema, PartialEq)]
pub struct SupportPlaneDto {
    /// The plane `[a, b, c, d]`, camera frame, metres: `a·x + b·y + c·z + d = 0`, unit normal
    /// pointing up (away from the surface, toward the camera side).
    pub coeffs: [f32; 4],
    /// Given by the request (`floor_plane` or `camera_height_m`) rather than estimated.
    pub given: bool,
    /// Sampled depth pixels within the inlier distance of the plane.
    pub inliers: usize,
    /// Image box of those inliers, pixels (all zero when there are none).
    pub footprint: BBoxDto,
}

impl From<&SupportPlane> for SupportPlaneDto {
    fn from(p: &SupportPlane) -> Self {
        SupportPlaneDto {
            coeffs: p.plane.coeffs,
            given: p.given,
            inliers: p.inliers,
            footprint: BBoxDto::from(&p.footprint),
        }
    }
}

/// The scene fields of a detection answer: the search that ran, the support planes, the
/// number of object segments.
#[derive(Clone, Debug, PartialEq)]
pub struct SceneSummary {
    /// The search that ran.
    pub search: SearchDto,
    /// The support planes (none for a window search).
    pub support_planes: Vec<SupportPlaneDto>,
    /// Object segments found (0 for a window search).
    pub segments_found: usize,
}

impl From<&DetectOutput> for SceneSummary {
    fn from(out: &DetectOutput) -> Self {
        let scene = out.scene.as_deref();
        SceneSummary {
            search: out.search.into(),
            support_planes: scene.map_or(Vec::new(), |g| {
                g.planes.iter().map(SupportPlaneDto::from).collect()
            }),
            segments_found: scene.map_or(0, |g| g.segments.len()),
        }
    }
}

/// A model name and version.
#[derive(Clone, Debug, Serialize, Deserialize, ToSchema, PartialEq)]
pub struct ModelRef {
    /// Name.
    pub name: String,
    /// Version string.
    pub version: String,
}

/// Image size, pixels.
#[derive(Clone, Copy, Debug, Serialize, Deserialize, ToSchema, PartialEq)]
pub struct ImageSize {
    /// Columns.
    pub width: u32,
    /// Rows.
    pub height: u32,
}

/// Time per stage, milliseconds.
#[derive(Clone, Copy, Debug, Default, Serialize, Deserialize, ToSchema, PartialEq)]
pub struct TimingMs {
    /// Waiting for a compute slot and a pool thread.
    pub queue: f64,
    /// Decoding the image and depth.
    pub decode: f64,
    /// Edges, distance transform, integral images.
    pub features: f64,
    /// Scene geometry: 3D points, support planes, object segments (0 for a window search).
    pub scene: f64,
    /// Window search.
    pub search: f64,
    /// Non-maximum suppression.
    pub nms: f64,
    /// From the request's arrival to the response.
    pub total: f64,
}

/// The intrinsics the detection used.
#[derive(Clone, Debug, Serialize, Deserialize, ToSchema, PartialEq)]
pub struct CameraDto {
    /// Focal length x, pixels.
    pub fx: f32,
    /// Focal length y, pixels.
    pub fy: f32,
    /// Principal point x, pixels.
    pub cx: f32,
    /// Principal point y, pixels.
    pub cy: f32,
    /// The values the request did not give, which were defaulted (any of `fx`, `fy`, `cx`,
    /// `cy`, in that order): a missing focal length is the other one if given, else Kinect 525
    /// scaled to the width; a missing principal point coordinate is the image centre.
    #[schema(example = json!(["fy", "cx", "cy"]))]
    pub defaulted: Vec<String>,
}

impl CameraDto {
    /// From the camera used and the names of its defaulted values.
    pub fn new(c: &crate::geometry::Camera, defaulted: &[&str]) -> CameraDto {
        CameraDto {
            fx: c.fx,
            fy: c.fy,
            cx: c.cx,
            cy: c.cy,
            defaulted: defaulted.iter().map(|s| s.to_string()).collect(),
        }
    }
}

/// Something about the input that changed how the answer was made.
#[derive(Clone, Debug, Serialize, Deserialize, ToSchema, PartialEq)]
pub struct WarningDto {
    /// Stable `snake_case` code: `depth_missing` (no depth was sent), `depth_unusable`
    /// (fewer than 5 % of the depth pixels are valid), `no_support_surface` (`auto` search:
    /// depth shows no support surface with objects on it, so the full window search ran) or
    /// `floor_plane_unsupported` (no depth point lies on the given `floor_plane`: it was
    /// ignored and the support planes were estimated).
    #[schema(example = "depth_missing")]
    pub code: String,
    /// One sentence for people.
    pub message: String,
}

impl From<&DetectWarning> for WarningDto {
    fn from(w: &DetectWarning) -> Self {
        WarningDto {
            code: w.code().to_string(),
            message: w.message().to_string(),
        }
    }
}

/// Response of `POST /v1/detect`.
#[derive(Clone, Debug, Serialize, Deserialize, ToSchema, PartialEq)]
pub struct DetectResponse {
    /// Always `true`.
    pub success: bool,
    /// The request's id.
    pub request_id: String,
    /// Models that ran.
    pub models: Vec<ModelRef>,
    /// Image size.
    pub image: ImageSize,
    /// Detections, score descending.
    pub detections: Vec<DetectionDto>,
    /// Time per stage.
    pub timing_ms: TimingMs,
    /// The support plane `[a, b, c, d]` (camera frame, unit normal pointing up, metres) that
    /// the height prior used, when the request gave none and it was estimated from the depth
    /// map; `null` otherwise.
    pub estimated_floor: Option<[f32; 4]>,
    /// The intrinsics used, and which of them were defaulted.
    pub camera: CameraDto,
    /// What the caller should know about this answer (missing or unusable depth); always
    /// present, often empty.
    pub warnings: Vec<WarningDto>,
    /// The search that ran: `regions` (around the object segments) or `windows` (the full
    /// sliding-window search); `auto` resolves to one of them.
    #[schema(example = "regions")]
    pub search: SearchDto,
    /// The support planes the scene analysis found (and the one the request gave), largest
    /// first; empty for a window search.
    pub support_planes: Vec<SupportPlaneDto>,
    /// Number of object segments found on the support planes (0 for a window search).
    pub segments_found: usize,
}

/// One DeepStack prediction.
#[derive(Clone, Debug, Serialize, Deserialize, ToSchema, PartialEq)]
pub struct DeepStackPrediction {
    /// Class name.
    pub label: String,
    /// Score in `[0, 1]`.
    pub confidence: f32,
    /// Left, pixels.
    pub x_min: i64,
    /// Top, pixels.
    pub y_min: i64,
    /// Right, pixels.
    pub x_max: i64,
    /// Bottom, pixels.
    pub y_max: i64,
}

/// Response of `POST /v1/vision/detection` and `POST /v1/vision/custom/{name}` (DeepStack
/// shape).
#[derive(Clone, Debug, Serialize, Deserialize, ToSchema, PartialEq)]
pub struct DeepStackResponse {
    /// Always `true`.
    pub success: bool,
    /// Predictions, confidence descending.
    pub predictions: Vec<DeepStackPrediction>,
    /// `predictions.len()`.
    pub count: usize,
    /// Time from arrival to response, milliseconds.
    pub inference_ms: u64,
    /// The request's id.
    pub request_id: String,
}

/// A size prior on the wire.
#[derive(Clone, Debug, Serialize, Deserialize, ToSchema, PartialEq)]
pub struct SizePriorDto {
    /// `height` or `width`.
    pub dimension: String,
    /// Mean real size, metres.
    pub mu_m: f32,
    /// Standard deviation, metres.
    pub sigma_m: f32,
}

/// A loaded model.
#[derive(Clone, Debug, Serialize, Deserialize, ToSchema, PartialEq)]
pub struct ModelInfo {
    /// Unique name.
    pub name: String,
    /// Class detected.
    pub class: String,
    /// `chamfer`, `boost` or `shape`.
    pub kind: String,
    /// Version string from the file.
    pub version: String,
    /// SHA-256 of the file, hex.
    pub sha256: String,
    /// Load time, RFC 3339 UTC.
    pub loaded_at: String,
    /// The size prior, if any.
    pub size_prior: Option<SizePriorDto>,
}

impl ModelInfo {
    /// From a loaded model and the registry's load time.
    pub fn from_model(m: &LoadedModel, loaded_at_unix_ms: u64) -> ModelInfo {
        ModelInfo {
            name: m.name.clone(),
            class: m.class.clone(),
            kind: m.body.kind().to_string(),
            version: m.version.clone(),
            sha256: m.sha256.clone(),
            loaded_at: rfc3339_utc(loaded_at_unix_ms),
            size_prior: m.size_prior.map(|p| SizePriorDto {
                dimension: match p.dimension {
                    SizeDimension::Height => "height".into(),
                    SizeDimension::Width => "width".into(),
                },
                mu_m: p.mu_m,
                sigma_m: p.sigma_m,
            }),
        }
    }
}

/// `GET /v1/models`.
#[derive(Clone, Debug, Serialize, Deserialize, ToSchema, PartialEq)]
pub struct ModelList {
    /// Always `true`.
    pub success: bool,
    /// Models, by name.
    pub models: Vec<ModelInfo>,
    /// The scene stage's learned grouping (a model directory's `grouping.json`), which the
    /// segmentation uses to join the patches of one object; `null` when none is loaded.
    pub grouping: Option<GroupingInfoDto>,
}

/// The loaded `grouping.json`: which file, and where it came from.
#[derive(Clone, Debug, Serialize, Deserialize, ToSchema, PartialEq)]
pub struct GroupingInfoDto {
    /// The file's name (without its directory).
    #[schema(example = "grouping.json")]
    pub file: String,
    /// SHA-256 of the file, hex.
    pub sha256: String,
    /// The file's `format_version`.
    pub format_version: u64,
    /// The probability at or above which two patches are taken for one object.
    pub threshold: f32,
    /// The file's `training` object as written: its provenance (the command that made it, the
    /// data sets and their pair counts, the fit's settings and accuracy); `null` when absent.
    #[schema(value_type = Option<Object>)]
    pub training: serde_json::Value,
}

impl From<&crate::model::grouping_file::GroupingInfo> for GroupingInfoDto {
    fn from(g: &crate::model::grouping_file::GroupingInfo) -> Self {
        GroupingInfoDto {
            file: g.file.clone(),
            sha256: g.sha256.clone(),
            format_version: g.format_version,
            threshold: g.threshold,
            training: g.training.clone(),
        }
    }
}

/// `POST /v1/models/reload` on success.
#[derive(Clone, Debug, Serialize, Deserialize, ToSchema, PartialEq)]
pub struct ReloadResponse {
    /// Always `true`.
    pub success: bool,
    /// The models now loaded.
    pub models: Vec<ModelInfo>,
    /// Whether the API key file was re-read.
    pub api_keys_reloaded: bool,
}

/// Health answer.
#[derive(Clone, Debug, Serialize, Deserialize, ToSchema, PartialEq)]
pub struct HealthResponse {
    /// `live`, `ready` or `not_ready`.
    pub status: String,
    /// Whether models are loaded and warmed up (readiness) — always true for liveness.
    pub ready: bool,
    /// Number of loaded models.
    pub models: usize,
}

/// Unix milliseconds to RFC 3339 UTC (`2024-01-02T03:04:05.678Z`). Hand-written because no
/// date crate is a dependency; days-to-civil after H. Hinnant's `civil_from_days`.
pub fn rfc3339_utc(unix_ms: u64) -> String {
    let secs = unix_ms / 1000;
    let ms = unix_ms % 1000;
    let days = (secs / 86_400) as i64;
    let sod = secs % 86_400;
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let y = yoe + era * 400;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = if m <= 2 { y + 1 } else { y };
    format!(
        "{y:04}-{m:02}-{d:02}T{:02}:{:02}:{:02}.{ms:03}Z",
        sod / 3600,
        (sod / 60) % 60,
        sod % 60
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rfc3339_known_instants() {
        assert_eq!(rfc3339_utc(0), "1970-01-01T00:00:00.000Z");
        // 2000-02-29T12:34:56.789Z
        assert_eq!(rfc3339_utc(951_827_696_789), "2000-02-29T12:34:56.789Z");
        // 2024-12-31T23:59:59.000Z
        assert_eq!(rfc3339_utc(1_735_689_599_000), "2024-12-31T23:59:59.000Z");
    }
}
