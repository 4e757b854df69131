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
