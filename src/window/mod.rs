//! Window search primitives shared by the detector families.
//!
//! This is the layer between the per-frame inputs ([`crate::raster`], [`crate::prior`]) and
//! the families (`chamfer`, `boost`): what a family's window search reads
//! (the frame's [`FrameFeatures`] and the [`SearchParams`]), what it returns (scored
//! [`Candidate`]s, [`SearchStats`], or a [`DetectError`] when the deadline passed or the call
//! was cancelled), greedy [`nms`], and the [`Scorer`] trait every family implements so that
//! the facade (`detect::detect`) runs any model without knowing its family.
//!
//! It imports nothing above it: no family, no model file, no facade.

pub mod features;
pub mod nms;

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Instant;

use crate::geometry::{BBox, Plane};
use crate::prior::PriorForm;

pub use features::FrameFeatures;

/// The settings a family's window search reads: the facade derives them from its
/// `DetectParams` for each model (its `min_score` is then the model's raw search floor).
#[derive(Clone, Debug, PartialEq)]
pub struct SearchParams {
    /// Keep only windows whose raw score (appearance × prior) reaches this; the search prunes
    /// with it exactly (a window is dropped only if it could not reach it).
    pub min_score: f32,
    /// Multiply by the depth priors and prune windows by them. Off = appearance only.
    pub use_prior: bool,
    /// Density (paper) or peak-normalised Gaussian for the scale prior.
    pub prior_form: PriorForm,
    /// Windows whose depth puts them beyond this many σ of the scale prior are not scored.
    pub prune_sigma: f32,
    /// Support plane for the height prior, camera coordinates; the height prior is neutral
    /// when `None` (estimating one is the facade's job, once per frame).
    pub floor_plane: Option<Plane>,
    /// Give up (with [`DetectError::DeadlineExceeded`]) once this instant has passed.
    pub deadline: Option<Instant>,
    /// Give up (with [`DetectError::Cancelled`]) once this is cancelled. Checked where the
    /// deadline is: between (template, scale) jobs and rows.
    pub cancel: Option<Cancel>,
    /// Score only the windows these regions allow (the depth-first search); every window
    /// when `None` (the full sliding-window search).
    pub regions: Option<Arc<Regions>>,
}

/// The zones a region search scores: windows that overlap one of the boxes (object segments)
/// by at least `min_iou`, or lie mostly inside one (`min_inside` of the window's area: the
/// windows of an object inside a segment that merged it with others).
#[derive(Clone, Debug, PartialEq)]
pub struct Regions {
    /// The segments' boxes, pixels.
    pub boxes: Vec<BBox>,
    /// Lowest IoU with a box, in `(0, 1]`.
    pub min_iou: f32,
    /// Lowest fraction of the window inside a box, in `(0, 1]`.
    pub min_inside: f32,
    /// A window inside a box must have at least this fraction of the box's area.
    pub min_inside_area: f32,
}

impl Regions {
    /// Regions around `boxes` with the defaults: IoU ≥ 0.4, or ≥ 85 % inside a box while
    /// covering ≥ 5 % of it.
    pub fn around(boxes: Vec<BBox>) -> Regions {
        Regions {
            boxes,
            min_iou: 0.4,
            min_inside: 0.85,
            min_inside_area: 0.05,
        }
    }

    /// Whether the window `w` may be scored.
    #[inline]
    pub fn allows(&self, w: &BBox) -> bool {
        let wa = w.area();
        self.boxes.iter().any(|b| {
            let i = w.intersection(b);
            if i <= 0.0 {
                return false;
            }
            let ba = b.area();
            let iou = i / (wa + ba - i);
            iou >= self.min_iou || (i >= self.min_inside * wa && wa >= self.min_inside_area * ba)
        })
    }

    /// Whether any `w × h` window may be scored: false when the size alone rules out every
    /// box (IoU ≤ the ratio of the smaller area to the larger, and an inside window has at
    /// most the box's area and at least `min_inside_area` of it).
    pub fn allows_size(&self, w: f32, h: f32) -> bool {
        let wa = w * h;
        self.boxes.iter().any(|b| {
            let ba = b.area();
            wa.min(ba) >= self.min_iou * wa.max(ba) || (wa <= ba && wa >= self.min_inside_area * ba)
        })
    }

    /// Whether any window of height `h` whose top row is `y0` may be scored: its rows must
    /// overlap some box's rows.
    pub fn allows_rows(&self, y0: f32, h: f32) -> bool {
        self.boxes.iter().any(|b| y0 < b.y1 && y0 + h > b.y0)
    }
}

impl Default for SearchParams {
    /// The detection defaults for these fields (`DetectParams::default()` takes them from
    /// here, so there is one source).
    fn default() -> Self {
        SearchParams {
            min_score: 0.3,
            use_prior: true,
            prior_form: PriorForm::PeakNormalized,
            prune_sigma: 3.0,
            floor_plane: None,
            deadline: None,
            cancel: None,
            regions: None,
        }
    }
}

/// A cancellation flag shared between a caller and a running detection. Cheap to clone;
/// clones share the flag. Two handles are equal when they share the flag.
#[derive(Clone, Debug, Default)]
pub struct Cancel(Arc<AtomicBool>);

impl Cancel {
    /// A fresh, not cancelled, flag.
    pub fn new() -> Cancel {
        Cancel::default()
    }

    /// Ask every holder to stop.
    pub fn cancel(&self) {
        self.0.store(true, Ordering::Release);
    }

    /// Whether [`Cancel::cancel`] was called on any clone.
    pub fn is_cancelled(&self) -> bool {
        self.0.load(Ordering::Acquire)
    }
}

impl PartialEq for Cancel {
    fn eq(&self, other: &Cancel) -> bool {
        Arc::ptr_eq(&self.0, &other.0)
    }
}

/// Why a detection call failed. Bad *input* is refused before this point (decode, frame
/// assembly); these are run-time outcomes.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum DetectError {
    /// The deadline passed before the search finished.
    #[error("deadline exceeded after {elapsed_ms} ms")]
    DeadlineExceeded {
        /// Time spent before giving up.
        elapsed_ms: u64,
    },
    /// The caller cancelled the call ([`SearchParams::cancel`]).
    #[error("cancelled after {elapsed_ms} ms")]
    Cancelled {
        /// Time spent before giving up.
        elapsed_ms: u64,
    },
    /// A model index out of the registry's range (programmer error at the caller).
    #[error("no model at index {0}")]
    NoSuchModel(usize),
}

/// Fail with [`DetectError::DeadlineExceeded`] if the search's deadline has passed, or with
/// [`DetectError::Cancelled`] if the call was cancelled.
pub fn check_deadline(params: &SearchParams, start: Instant) -> Result<(), DetectError> {
    deadline_or_cancel(params.deadline, params.cancel.as_ref(), start)
}

/// [`check_deadline`] on the two fields it reads, for callers holding other parameters.
pub fn deadline_or_cancel(
    deadline: Option<Instant>,
    cancel: Option<&Cancel>,
    start: Instant,
) -> Result<(), DetectError> {
    if cancel.is_some_and(Cancel::is_cancelled) {
        return Err(DetectError::Cancelled {
            elapsed_ms: start.elapsed().as_millis() as u64,
        });
    }
    match deadline {
        Some(d) if Instant::now() >= d => Err(DetectError::DeadlineExceeded {
            elapsed_ms: start.elapsed().as_millis() as u64,
        }),
        _ => Ok(()),
    }
}

/// Counters of the window search.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct SearchStats {
    /// (window, template) pairs enumerated.
    pub windows: u64,
    /// Pairs dropped by the depth prior before scoring.
    pub pruned_by_prior: u64,
    /// Pairs skipped because even a perfect appearance could not reach `min_score` with
    /// their prior.
    pub unreachable: u64,
    /// Pairs whose classifier was evaluated (chamfer sums started / cascades entered).
    pub evaluated: u64,
    /// Chamfer sums stopped early by the bound.
    pub early_exits: u64,
    /// Candidates above `min_score` before NMS.
    pub candidates: u64,
    /// Pairs not scored because they lie outside every region (region search only).
    pub outside_regions: u64,
}

impl SearchStats {
    /// Add another search's counters.
    pub fn add(&mut self, o: &SearchStats) {
        self.windows += o.windows;
        self.pruned_by_prior += o.pruned_by_prior;
        self.unreachable += o.unreachable;
        self.evaluated += o.evaluated;
        self.early_exits += o.early_exits;
        self.candidates += o.candidates;
        self.outside_regions += o.outside_regions;
    }
}

/// A scored window before NMS, produced by a model family's search.
#[derive(Clone, Debug, PartialEq)]
pub struct Candidate {
    /// Template id or `cascade`.
    pub template: String,
    /// Box in pixels.
    pub bbox: BBox,
    /// appearance × prior.
    pub score: f32,
    /// p(o | I).
    pub appearance: f32,
    /// The classifier's raw distance before calibration (chamfer: eq. 10's `d`, lower is
    /// better; boosted: `1 − H2`). Used to fit the calibration.
    pub distance: f32,
    /// Prior product.
    pub prior: f32,
    /// f_θ, metres.
    pub depth_m: Option<f32>,
    /// Implied real size, metres.
    pub size_m: Option<f32>,
    /// Valid fraction of the inner box.
    pub depth_valid_fraction: f32,
}

/// What the facade needs of a detector family: one model's window search over a frame.
///
/// Implemented by the families (`chamfer::ChamferModel`, `boost::BoostModel`); the facade
/// reaches a loaded model's implementation through `ModelBody::scorer`, so adding a
/// family means implementing this trait and adding a `ModelBody` variant, not editing the
/// facade's search loop.
pub trait Scorer: Sync {
    /// Every window of this model above `params.min_score` (raw score, before any score
    /// calibration and NMS), with the search's counters. Deterministic for a given frame and
    /// parameters, whatever the thread count. Fails only on deadline or cancellation.
    fn search(
        &self,
        feats: &FrameFeatures,
        params: &SearchParams,
    ) -> Result<(Vec<Candidate>, SearchStats), DetectError>;

    /// Whether the search reads `params.floor_plane` (a height prior above the support
    /// plane): the facade then estimates one per frame when the caller gave none.
    fn needs_support_plane(&self) -> bool;

    /// Compute, now, the per-frame features the search will read (the facade calls this in
    /// its feature stage, so the time is reported there). Default: nothing; the search
    /// computes what it needs lazily either way.
    fn prepare(&self, _feats: &FrameFeatures) {}
}
