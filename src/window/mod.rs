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
use crate::prior::{PriorForm, SizePrior};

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
    /// The caller's size prior for this model's class, replacing the model's own for this
    /// call (the dimension is the model's: see each family's search); `None` = the model's.
    pub size_prior: Option<SizePrior>,
    /// Score chamfer templates against the object segments' contours
    /// ([`FrameFeatures::silhouette`]) instead of the image's edges; no candidates when the
    /// frame has none. Other families ignore it.
    pub silhouette: bool,
    /// The frame's scene geometry (support planes, object segments), given by the facade in
    /// a region search: the families that score segments themselves (`shape`) read it; the
    /// window families read `regions` instead. `None` in a window search.
    pub scene: Option<Arc<crate::scene::SceneGeometry>>,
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

    /// Where the top-left corner of a `w × h` window that [`Regions::allows`] may lie: one
    /// rectangle `[x_lo, x_hi, y_lo, y_hi]` per box that a window of this size can pass. The
    /// conditions are necessary, not sufficient (the caller still asks `allows`), so a search
    /// can enumerate only these corners instead of testing every window of the frame.
    ///
    /// Why it holds: a window passes a box only if their intersection `i` reaches
    /// `need` = the IoU bound `t·(wa + ba)/(1 + t)` (from `i ≥ t·(wa + ba − i)`), or, where the
    /// inside rule can apply at this size, `min_inside · wa`. The intersection's height is at
    /// most `min(h, bh)`, so its width is at least `need / min(h, bh)`, which bounds `x0`
    /// from both sides of the box; the same for `y0`.
    pub fn origin_bounds(&self, w: f32, h: f32) -> Vec<[f32; 4]> {
        let wa = w * h;
        // A relative slack against rounding in `allows`' float arithmetic.
        const SLACK: f32 = 1e-3;
        self.boxes
            .iter()
            .filter_map(|b| {
                let (bw, bh) = (b.width(), b.height());
                let ba = bw * bh;
                if !(ba > 0.0 && wa > 0.0) {
                    return None;
                }
                let t = self.min_iou;
                let mut need = t * (wa + ba) / (1.0 + t);
                // The inside rule needs i ≥ min_inside·wa with i ≤ ba, and wa ≥ min_inside_area·ba.
                if ba >= self.min_inside * wa * (1.0 - SLACK)
                    && wa >= self.min_inside_area * ba * (1.0 - SLACK)
                {
                    need = need.min(self.min_inside * wa);
                }
                let need = need * (1.0 - SLACK);
                let kx = need / h.min(bh);
                let ky = need / w.min(bw);
                (kx <= w.min(bw) * (1.0 + SLACK) && ky <= h.min(bh) * (1.0 + SLACK)).then_some([
                    b.x0 - w + kx,
                    b.x1 - kx,
                    b.y0 - h + ky,
                    b.y1 - ky,
                ])
            })
            .collect()
    }

    /// The grid cells [`Regions::grid_mask`] flags, as row-major indices in increasing order,
    /// computed from the rectangles alone: a search visits these without walking the whole
    /// grid (a 640×480 frame has millions of (template, scale, corner) triples, almost all
    /// outside every region).
    pub fn grid_cells(&self, w: f32, h: f32, step: usize, nx: usize, ny: usize) -> Vec<usize> {
        if nx == 0 || ny == 0 {
            return Vec::new();
        }
        let s = step.max(1) as f32;
        let span = |lo: f32, hi: f32, n: usize| -> Option<(usize, usize)> {
            let a = (lo / s).ceil().max(0.0);
            let b = (hi / s).floor().min((n - 1) as f32);
            (a <= b).then_some((a as usize, b as usize))
        };
        // (row, first column, last column) of every rectangle's row, merged per row.
        let mut runs: Vec<(usize, usize, usize)> = Vec::new();
        for [x_lo, x_hi, y_lo, y_hi] in self.origin_bounds(w, h) {
            let (Some((gx0, gx1)), Some((gy0, gy1))) = (span(x_lo, x_hi, nx), span(y_lo, y_hi, ny))
            else {
                continue;
            };
            runs.extend((gy0..=gy1).map(|gy| (gy, gx0, gx1)));
        }
        runs.sort_unstable();
        let mut cells = Vec::new();
        let mut i = 0;
        while i < runs.len() {
            let (gy, mut a, mut b) = runs[i];
            i += 1;
            loop {
                // Merge the next runs of this row while they overlap or touch.
                while i < runs.len() && runs[i].0 == gy && runs[i].1 <= b + 1 {
                    b = b.max(runs[i].2);
                    i += 1;
                }
                cells.extend((a..=b).map(|gx| gy * nx + gx));
                if i < runs.len() && runs[i].0 == gy {
                    (a, b) = (runs[i].1, runs[i].2);
                    i += 1;
                } else {
                    break;
                }
            }
        }
        cells
    }

    /// Which corners of a window grid may be allowed: `nx × ny` flags, row-major, for
    /// `w × h` windows whose corners lie at `(gx·step, gy·step)` (see [`Regions::origin_bounds`]).
    pub fn grid_mask(&self, w: f32, h: f32, step: usize, nx: usize, ny: usize) -> Vec<bool> {
        let mut mask = vec![false; nx * ny];
        if nx == 0 || ny == 0 {
            return mask;
        }
        let s = step.max(1) as f32;
        let span = |lo: f32, hi: f32, n: usize| -> Option<(usize, usize)> {
            let a = (lo / s).ceil().max(0.0);
            let b = (hi / s).floor().min((n - 1) as f32);
            (a <= b).then_some((a as usize, b as usize))
        };
        for [x_lo, x_hi, y_lo, y_hi] in self.origin_bounds(w, h) {
            let (Some((gx0, gx1)), Some((gy0, gy1))) = (span(x_lo, x_hi, nx), span(y_lo, y_hi, ny))
            else {
                continue;
            };
            for gy in gy0..=gy1 {
                mask[gy * nx + gx0..=gy * nx + gx1].fill(true);
            }
        }
        mask
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn arb_box() -> impl Strategy<Value = BBox> {
        (0.0f32..120.0, 0.0f32..90.0, 2.0f32..80.0, 2.0f32..70.0)
            .prop_map(|(x, y, w, h)| BBox::new(x, y, x + w, y + h))
    }

    proptest! {
        /// Oracle: every integer corner whose window `allows` accepts lies in some rectangle
        /// of `origin_bounds`, and in the grid mask when it is a grid corner.
        #[test]
        fn origin_bounds_contain_every_allowed_corner(
            boxes in prop::collection::vec(arb_box(), 1..4),
            w in 2usize..90,
            h in 2usize..80,
            step in 1usize..7,
        ) {
            let r = Regions::around(boxes);
            let (wf, hf) = (w as f32, h as f32);
            let rects = r.origin_bounds(wf, hf);
            let (fw, fh) = (220usize, 180usize);
            let nx = (fw - w) / step + 1;
            let ny = (fh - h) / step + 1;
            let mask = r.grid_mask(wf, hf, step, nx, ny);
            for y0 in 0..=(fh - h) {
                for x0 in 0..=(fw - w) {
                    let win = BBox::new(x0 as f32, y0 as f32, (x0 + w) as f32, (y0 + h) as f32);
                    if !r.allows(&win) {
                        continue;
                    }
                    let (x, y) = (x0 as f32, y0 as f32);
                    prop_assert!(
                        rects.iter().any(|q| q[0] <= x && x <= q[1] && q[2] <= y && y <= q[3]),
                        "corner ({x0}, {y0}) of a {w}x{h} window is allowed but outside {rects:?}"
                    );
                    if x0 % step == 0 && y0 % step == 0 {
                        prop_assert!(mask[(y0 / step) * nx + x0 / step]);
                    }
                }
            }
            // The cell list is the mask's true cells, in order.
            let cells = r.grid_cells(wf, hf, step, nx, ny);
            let want: Vec<usize> = (0..mask.len()).filter(|&i| mask[i]).collect();
            prop_assert_eq!(cells, want);
        }
    }

    #[test]
    fn origin_bounds_are_tight_enough_to_matter() {
        // One 40×40 box in a 640×480 frame: a 40×40 window can only sit near it.
        let r = Regions::around(vec![BBox::new(300.0, 200.0, 340.0, 240.0)]);
        let mask = r.grid_mask(40.0, 40.0, 4, 151, 111);
        let n = mask.iter().filter(|&&m| m).count();
        assert!(n > 0 && n < 400, "{n} of {} corners kept", mask.len());
        // A window far too large for the box is allowed nowhere.
        assert!(r.origin_bounds(400.0, 400.0).is_empty());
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
            size_prior: None,
            silhouette: false,
            scene: None,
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
    /// The image is too small for an image model (the `onnx` family): bad input, found
    /// only once such a model runs.
    #[error(
        "image: {width}x{height} is too small for the image model (at least {min}x{min} pixels)"
    )]
    ImageTooSmall {
        /// Columns.
        width: usize,
        /// Rows.
        height: usize,
        /// Smallest side accepted.
        min: usize,
    },
    /// An image model's inference failed (tract's message).
    #[error("image model: {0}")]
    Inference(String),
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
    /// Classifiers stopped early: chamfer sums by the bound, shape segments by the shared
    /// object-vs-background stage.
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

    /// Whether the classifier itself reads `params.floor_plane`, priors on or off (the
    /// height features of a `pool-v2` boosted model): the facade then estimates one even
    /// when the priors are off. Default: no.
    fn reads_support_plane(&self) -> bool {
        false
    }

    /// Compute, now, the per-frame features the search will read (the facade calls this in
    /// its feature stage, so the time is reported there). Default: nothing; the search
    /// computes what it needs lazily either way.
    fn prepare(&self, _feats: &FrameFeatures) {}

    /// Whether the model scores edges, and so can also be scored against the segments'
    /// silhouettes (`SearchParams::silhouette`). Default: no.
    fn scores_edges(&self) -> bool {
        false
    }

    /// Whether the model scores the scene's object segments themselves (their measured
    /// shape), rather than windows: such a model answers for its class in a region search
    /// (`detect::RegionModels::SegmentFirst`). Default: no.
    fn scores_segments(&self) -> bool {
        false
    }

    /// For a model that scores segments: the probability its classifier gives each of
    /// `scene`'s segments of being of its class, in `[0, 1]`, without any prior (`None` for a
    /// segment it cannot describe); the facade's objectness of a segment no model claims
    /// (`detect::unknown`) combines them. Default: `None` (the model does not score segments).
    fn segment_probabilities(
        &self,
        _feats: &FrameFeatures,
        _scene: &crate::scene::SceneGeometry,
    ) -> Option<Vec<Option<f32>>> {
        None
    }

    /// For a model that scores segments: its size prior at each of `scene`'s segments, in
    /// `[0, 1]` (`size_prior`, the caller's, replacing the model's own), `None` for a segment
    /// it cannot describe; the learned fusion of an image model with the shape family reads
    /// it (`model::fusion`). Default: `None`.
    fn segment_priors(
        &self,
        _feats: &FrameFeatures,
        _scene: &crate::scene::SceneGeometry,
        _size_prior: Option<crate::prior::SizePrior>,
    ) -> Option<Vec<Option<f32>>> {
        None
    }

    /// Whether the model is an image detector that sees the whole image whatever the search
    /// mode (the `onnx` family): the segment-first rule keeps it beside a class's segment
    /// models, and the facade ties its boxes to segments afterwards. Default: no.
    fn sees_image(&self) -> bool {
        false
    }
}
