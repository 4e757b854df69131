//! Boosted cascade detector with geometric priors (paper 001).
//!
//! - [`channels`]: per-frame channel images (grey, 64 Gabor magnitudes by FFT, 66 HOG bins)
//!   and their summed-area tables;
//! - [`features`]: the 4116-feature pool (21 patches × 196) evaluated in O(1) per window;
//! - [`adaboost`]: discrete AdaBoost over decision stumps with presorted features;
//! - [`train`]: samples, cascade stages, hard-negative mining and prior fitting.
//!
//! The `kind: "boost"` JSON format is `model::boost_file`; the support plane the height prior
//! needs is estimated once per frame by the facade ([`crate::scene::plane`]). Like every
//! family, this module imports only the layers below it ([`crate::window`], [`crate::prior`],
//! [`crate::raster`], [`crate::geometry`]) and implements [`Scorer`] for [`BoostModel`].
//!
//! # Score
//! A window's appearance score is equation 11's `H2 = (Σ α_t h_t + Σ α_t) / (2 Σ α_t)` in
//! `[0, 1]`, and its final score is `H2 × p(s) × p(h) × p(d)` with peak-normalised priors
//! (see [`crate::prior::geometric`]), so scores are in `[0, 1]` and comparable across windows
//! and scales.
//!
//! # Cascade and early rejection
//! The stumps form one chain cut into stages; after stage `s` (ending at stump `e_s`) a window
//! whose partial sum is below the stage threshold is rejected (*stage* rejection). The priors
//! act first and at every stage: before any feature a window with `1 × prior < min_score`
//! is dropped (*prior* rejection), and after each stage one whose best reachable
//! `H2 = (S + Σ_{t ≥ e_s} α_t + A) / 2A` times its prior is below `min_score` is dropped
//! (*bound* rejection). Counts per mechanism and per stage are in [`BoostStats`].

pub mod adaboost;
pub mod channels;
pub mod depth_channels;
pub mod features;
pub mod train;

use std::time::Instant;

use rayon::prelude::*;

use crate::geometry::{BBox, Camera, Plane};
use crate::prior::geometric::{measure, GeometricPriors, MeasureParams, PriorSwitches};
use crate::prior::{SizeDimension, SizePrior};
use crate::raster::integral::DepthIntegrals;
use crate::raster::Gray;
use crate::window::{
    check_deadline, Candidate, DetectError, FrameFeatures, Regions, Scorer, SearchParams,
    SearchStats,
};

pub use adaboost::Stump;
use channels::{ChannelSet, Rect};
use depth_channels::DepthSource;
use features::{BoundFeature, PoolLayout};

/// Where a stage ends and the partial sum it requires.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Stage {
    /// Number of stumps evaluated when the stage is checked (exclusive end index).
    pub end: usize,
    /// A window continues only if `Σ_{t < end} α_t h_t ≥ threshold`.
    pub threshold: f32,
}

/// Scales scanned, relative to the base window.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ScaleRange {
    /// Smallest scale (> 0).
    pub min: f32,
    /// Largest scale (≥ min).
    pub max: f32,
    /// Ratio between consecutive scales (> 1).
    pub step: f32,
}

/// A trained cascade and its priors.
#[derive(Clone, Debug, PartialEq)]
pub struct BoostModel {
    /// Class name.
    pub class: String,
    /// Base window (width, height), pixels; its aspect is the model's.
    pub window: (usize, usize),
    /// Scales scanned.
    pub scales: ScaleRange,
    /// Stride between windows as a fraction of the window's smaller side (stride grows with
    /// scale), at least one pixel.
    pub stride_fraction: f32,
    /// The weak classifiers, in order.
    pub stumps: Vec<Stump>,
    /// Cascade stages; the last ends at `stumps.len()`.
    pub stages: Vec<Stage>,
    /// Geometric priors fitted on the class's boxes.
    pub priors: GeometricPriors,
    /// How window geometry is measured.
    pub measure: MeasureParams,
    /// Which priors are applied (ablation switch; not stored in the file, default all).
    pub switches: PriorSwitches,
    /// The feature pool the stumps' indices refer to.
    pub layout: PoolLayout,
}

impl BoostModel {
    /// Σ α.
    pub fn alpha_sum(&self) -> f32 {
        self.stumps.iter().map(|s| s.alpha).sum()
    }

    /// Distinct features used, sorted.
    pub fn distinct_features(&self) -> Vec<usize> {
        let mut v: Vec<usize> = self.stumps.iter().map(|s| s.feature).collect();
        v.sort();
        v.dedup();
        v
    }

    /// Windows scanned on a `w × h` frame: per scale, the window size and stride.
    pub fn scan_sizes(&self, w: usize, h: usize) -> Vec<(usize, usize, usize)> {
        let mut v = Vec::new();
        let (bw, bh) = (self.window.0 as f32, self.window.1 as f32);
        let mut s = self.scales.min;
        let step = self.scales.step.max(1.01);
        while s <= self.scales.max * 1.0001 {
            let ww = (bw * s).round() as usize;
            let wh = (bh * s).round() as usize;
            if ww > w || wh > h {
                break;
            }
            if ww >= 8 && wh >= 8 {
                let stride = ((self.stride_fraction * ww.min(wh) as f32).round() as usize).max(1);
                v.push((ww, wh, stride));
            }
            s *= step;
        }
        v
    }
}

/// Detailed counters and timings of one boosted search.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct BoostStats {
    /// Windows enumerated.
    pub windows: u64,
    /// Rejected by the priors alone, before any feature.
    pub rejected_prior: u64,
    /// Per stage: windows that entered it.
    pub reached: Vec<u64>,
    /// Per stage: rejected by the stage threshold.
    pub rejected_stage: Vec<u64>,
    /// Per stage: rejected because best reachable H2 × prior < min_score.
    pub rejected_bound: Vec<u64>,
    /// Passed every stage but final score < min_score.
    pub below_min_score: u64,
    /// Candidates returned.
    pub candidates: u64,
    /// Windows outside every region (region search only).
    pub outside_regions: u64,
    /// Channel images (FFT, gradients), ms.
    pub channels_ms: f64,
    /// Summed-area tables, ms (part of `channels_ms`).
    pub integrals_ms: f64,
    /// Window loop (priors + cascade), ms.
    pub cascade_ms: f64,
}

impl BoostStats {
    /// The generic counters: prior and bound rejections count as `pruned_by_prior`, stage
    /// rejections as `early_exits`, windows entering stage 0 as `evaluated`.
    pub fn to_search_stats(&self) -> SearchStats {
        SearchStats {
            windows: self.windows,
            pruned_by_prior: self.rejected_prior + self.rejected_bound.iter().sum::<u64>(),
            evaluated: self.reached.first().copied().unwrap_or(0),
            early_exits: self.rejected_stage.iter().sum(),
            candidates: self.candidates,
            outside_regions: self.outside_regions,
            ..SearchStats::default()
        }
    }
}

/// Everything a window loop needs about the frame.
pub struct SearchInput<'a> {
    /// Grey image.
    pub gray: &'a Gray,
    /// Depth integrals, if any.
    pub depth: Option<&'a DepthIntegrals>,
    /// Intrinsics.
    pub camera: Camera,
    /// Support plane for the height prior.
    pub plane: Option<Plane>,
}

/// Outcome of one window.
enum Outcome {
    Prior,
    Stage(usize),
    Bound(usize),
    Below,
    Hit(Candidate),
}

struct Bound<'a> {
    model: &'a BoostModel,
    feats: Vec<BoundFeature>,
    remaining: Vec<f32>,
    alpha_sum: f32,
}

fn eval_window(
    b: &Bound,
    set: &ChannelSet,
    input: &SearchInput,
    r: Rect,
    min_score: f32,
    switches: PriorSwitches,
) -> Outcome {
    let m = b.model;
    let geo = measure(
        input.depth,
        &input.camera,
        input.plane.as_ref(),
        (r.x0, r.y0, r.x1, r.y1),
        &m.measure,
    );
    let prior = m.priors.evaluate(&geo, switches).product();
    if prior < min_score {
        return Outcome::Prior;
    }
    let a2 = 2.0 * b.alpha_sum;
    let mut s = 0.0f32;
    let mut t = 0;
    for (si, st) in m.stages.iter().enumerate() {
        while t < st.end {
            let stump = &m.stumps[t];
            s += stump.alpha * stump.vote(b.feats[t].eval(set, r));
            t += 1;
        }
        if s < st.threshold {
            return Outcome::Stage(si);
        }
        let best = (s + b.remaining[t] + b.alpha_sum) / a2;
        if best * prior < min_score {
            return Outcome::Bound(si);
        }
    }
    let h2 = ((s + b.alpha_sum) / a2).clamp(0.0, 1.0);
    let score = h2 * prior;
    if score < min_score {
        return Outcome::Below;
    }
    Outcome::Hit(Candidate {
        template: "cascade".into(),
        bbox: BBox::new(r.x0 as f32, r.y0 as f32, r.x1 as f32, r.y1 as f32),
        score,
        appearance: h2,
        distance: 1.0 - h2,
        prior,
        depth_m: geo.depth_m,
        size_m: geo.height_m,
        depth_valid_fraction: geo.valid_fraction,
    })
}

/// The window loop over precomputed channels. `min_score` drives rejection; `switches` = which
/// priors (all off for appearance only). Deterministic: rows run in parallel but results are
/// gathered in scan order.
pub fn search_windows(
    model: &BoostModel,
    set: &ChannelSet,
    input: &SearchInput,
    min_score: f32,
    switches: PriorSwitches,
    params: &SearchParams,
    start: Instant,
) -> Result<(Vec<Candidate>, BoostStats), DetectError> {
    let feats: Vec<BoundFeature> = model
        .stumps
        .iter()
        .map(|s| BoundFeature::bind(s.feature, set).expect("channels computed for the model"))
        .collect();
    let mut remaining = vec![0.0f32; model.stumps.len() + 1];
    for t in (0..model.stumps.len()).rev() {
        remaining[t] = remaining[t + 1] + model.stumps[t].alpha;
    }
    let b = Bound {
        model,
        feats,
        remaining,
        alpha_sum: model.alpha_sum().max(f32::MIN_POSITIVE),
    };
    let (w, h) = (input.gray.width, input.gray.height);
    let mut rows = Vec::new();
    let regions = params.regions.as_deref();
    for (ww, wh, stride) in model.scan_sizes(w, h) {
        if regions.is_some_and(|r| !r.allows_size(ww as f32, wh as f32)) {
            continue;
        }
        for y in (0..=h - wh).step_by(stride) {
            if regions.is_some_and(|r| !r.allows_rows(y as f32, wh as f32)) {
                continue;
            }
            rows.push((ww, wh, stride, y));
        }
    }
    let ns = model.stages.len();
    let results: Vec<Result<(Vec<Candidate>, BoostStats), DetectError>> = rows
        .par_iter()
        .map(|&(ww, wh, stride, y)| {
            check_deadline(params, start)?;
            let mut st = BoostStats {
                reached: vec![0; ns],
                rejected_stage: vec![0; ns],
                rejected_bound: vec![0; ns],
                ..Default::default()
            };
            let mut c = Vec::new();
            for x in (0..=w - ww).step_by(stride) {
                st.windows += 1;
                let r = Rect {
                    x0: x,
                    y0: y,
                    x1: x + ww,
                    y1: y + wh,
                };
                if let Some(reg) = regions {
                    let b = BBox::new(x as f32, y as f32, (x + ww) as f32, (y + wh) as f32);
                    // A window outside the part the channels cover is outside every region
                    // by construction (`region_hull`); tested first, it keeps the tables'
                    // crop offsets in range.
                    let c = set.covers;
                    let inside = r.x0 >= c.x0 && r.y0 >= c.y0 && r.x1 <= c.x1 && r.y1 <= c.y1;
                    if !inside || !reg.allows(&b) {
                        st.outside_regions += 1;
                        continue;
                    }
                }
                let o = eval_window(&b, set, input, r, min_score, switches);
                let last = match &o {
                    Outcome::Prior => {
                        st.rejected_prior += 1;
                        None
                    }
                    Outcome::Stage(s) => {
                        st.rejected_stage[*s] += 1;
                        Some(*s)
                    }
                    Outcome::Bound(s) => {
                        st.rejected_bound[*s] += 1;
                        Some(*s)
                    }
                    Outcome::Below => {
                        st.below_min_score += 1;
                        Some(ns - 1)
                    }
                    Outcome::Hit(_) => Some(ns - 1),
                };
                if let Some(l) = last {
                    for v in &mut st.reached[..=l] {
                        *v += 1;
                    }
                }
                if let Outcome::Hit(cand) = o {
                    st.candidates += 1;
                    c.push(cand);
                }
            }
            Ok((c, st))
        })
        .collect();
    let mut all = Vec::new();
    let mut stats = BoostStats {
        reached: vec![0; ns],
        rejected_stage: vec![0; ns],
        rejected_bound: vec![0; ns],
        ..Default::default()
    };
    for r in results {
        let (c, s) = r?;
        all.extend(c);
        stats.windows += s.windows;
        stats.rejected_prior += s.rejected_prior;
        stats.below_min_score += s.below_min_score;
        stats.candidates += s.candidates;
        stats.outside_regions += s.outside_regions;
        for i in 0..ns {
            stats.reached[i] += s.reached[i];
            stats.rejected_stage[i] += s.rejected_stage[i];
            stats.rejected_bound[i] += s.rejected_bound[i];
        }
    }
    Ok((all, stats))
}

/// `model` with its real-size prior set from a caller's size prior: the measured dimension
/// (width or height of the window, metres) takes the caller's mean and σ, and the other
/// dimension's Gaussian is scaled by the same ratio of means, so the model's aspect stays.
pub fn with_size_prior(model: &BoostModel, sp: SizePrior) -> BoostModel {
    let mut m = model.clone();
    if let Some(mut g) = m.priors.size {
        let (k, other) = match sp.dimension {
            SizeDimension::Width => (0, 1),
            SizeDimension::Height => (1, 0),
        };
        let ratio = sp.mu_m / g[k].mu.max(f32::MIN_POSITIVE);
        g[k].mu = sp.mu_m;
        g[k].sigma = sp.sigma_m;
        g[other].mu *= ratio;
        g[other].sigma *= ratio;
        m.priors.size = Some(g);
    }
    m
}

/// The smallest rectangle of a `w × h` frame that holds every window of `model` that
/// `regions` can allow (from [`Regions::origin_bounds`]); `None` when none can be.
pub fn region_hull(model: &BoostModel, regions: &Regions, w: usize, h: usize) -> Option<Rect> {
    let mut hull: Option<[f32; 4]> = None;
    for (ww, wh, _) in model.scan_sizes(w, h) {
        let (wf, hf) = (ww as f32, wh as f32);
        for [x_lo, x_hi, y_lo, y_hi] in regions.origin_bounds(wf, hf) {
            let (x0, y0) = (x_lo.max(0.0), y_lo.max(0.0));
            let (x1, y1) = (
                x_hi.min((w - ww) as f32) + wf,
                y_hi.min((h - wh) as f32) + hf,
            );
            if x0 + wf > x1 || y0 + hf > y1 {
                continue;
            }
            hull = Some(match hull {
                None => [x0, y0, x1, y1],
                Some(u) => [u[0].min(x0), u[1].min(y0), u[2].max(x1), u[3].max(y1)],
            });
        }
    }
    let [x0, y0, x1, y1] = hull?;
    Some(Rect {
        x0: x0.floor() as usize,
        y0: y0.floor() as usize,
        x1: (x1.ceil() as usize).min(w),
        y1: (y1.ceil() as usize).min(h),
    })
}

/// Run the cascade over the frame's windows, with detailed statistics. The height prior uses
/// `params.floor_plane` (neutral when `None`); estimating one is the caller's job, done once
/// per frame by the facade ([`crate::scene::plane::estimate_support_plane`]).
pub fn search_detailed(
    model: &BoostModel,
    feats: &FrameFeatures,
    params: &SearchParams,
) -> Result<(Vec<Candidate>, BoostStats), DetectError> {
    let start = Instant::now();
    let frame = feats.frame;
    // The caller's size prior for this call, if any, replaces the model's (see
    // [`with_size_prior`]).
    let overridden;
    let model = match params.size_prior {
        Some(sp) if model.priors.size.is_some() => {
            overridden = with_size_prior(model, sp);
            &overridden
        }
        _ => model,
    };
    let t0 = Instant::now();
    let ids = features::channels_for(&model.distinct_features());
    let (w, h) = (frame.gray.width, frame.gray.height);
    // A region search computes the channels only on the part of the frame that its windows
    // can reach (plus a margin), not on the whole frame: the Gabor filters by FFT are most
    // of a boosted model's time.
    // The depth-shape channels (`pool-v2`) read the frame's depth and the support plane.
    let depth = frame.depth.as_ref().map(|d| DepthSource {
        depth: d,
        camera: frame.camera,
        plane: params.floor_plane,
    });
    let within = match params.regions.as_deref() {
        None => None,
        Some(r) => match region_hull(model, r, w, h) {
            Some(hull) => Some(hull),
            None => return Ok((Vec::new(), BoostStats::default())),
        },
    };
    let set = ChannelSet::compute_full(&frame.gray, depth.as_ref(), &ids, within);
    let channels_ms = t0.elapsed().as_secs_f64() * 1e3;
    check_deadline(params, start)?;
    let switches = if params.use_prior {
        model.switches
    } else {
        PriorSwitches::NONE
    };
    let input = SearchInput {
        gray: &frame.gray,
        depth: if params.use_prior {
            feats.depth.as_ref()
        } else {
            None
        },
        camera: frame.camera,
        plane: params.floor_plane,
    };
    let t2 = Instant::now();
    let (c, mut stats) = search_windows(
        model,
        &set,
        &input,
        params.min_score,
        switches,
        params,
        start,
    )?;
    stats.channels_ms = channels_ms;
    stats.integrals_ms = set.integrals_ms;
    stats.cascade_ms = t2.elapsed().as_secs_f64() * 1e3;
    Ok((c, stats))
}

/// Run the cascade over the frame's windows.
pub fn search(
    model: &BoostModel,
    feats: &FrameFeatures,
    params: &SearchParams,
) -> Result<(Vec<Candidate>, SearchStats), DetectError> {
    let (c, s) = search_detailed(model, feats, params)?;
    Ok((c, s.to_search_stats()))
}

impl Scorer for BoostModel {
    fn search(
        &self,
        feats: &FrameFeatures,
        params: &SearchParams,
    ) -> Result<(Vec<Candidate>, SearchStats), DetectError> {
        search(self, feats, params)
    }

    /// A height prior (switched on and fitted) is measured above the support plane, and so
    /// are the height features of `pool-v2`.
    fn needs_support_plane(&self) -> bool {
        (self.switches.height && self.priors.height.is_some()) || self.reads_support_plane()
    }

    /// The height features of `pool-v2` read the plane whether or not the priors are on.
    fn reads_support_plane(&self) -> bool {
        features::channels_for(&self.distinct_features()).contains(&channels::ChannelId::Height)
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    pub(crate) fn toy_model(stumps: Vec<Stump>, stages: Vec<Stage>) -> BoostModel {
        BoostModel {
            class: "toy".into(),
            window: (16, 16),
            scales: ScaleRange {
                min: 1.0,
                max: 2.0,
                step: 1.5,
            },
            stride_fraction: 0.25,
            stumps,
            stages,
            priors: GeometricPriors::default(),
            measure: MeasureParams::default(),
            switches: PriorSwitches::ALL,
            layout: PoolLayout::V1,
        }
    }

    fn bright_square_frame() -> Gray {
        let mut g = Gray::filled(64, 48, 40.0);
        for y in 16..32 {
            for x in 24..40 {
                g.data[y * 64 + x] = 220.0;
            }
        }
        g
    }

    #[test]
    fn cascade_finds_bright_square_and_counts_every_window_once() {
        // Stump on feature 0 (whole-window grey mean) > 150 and on the centre 2×2 patches.
        let stumps = vec![
            Stump {
                feature: 0,
                threshold: 150.0,
                polarity: 1,
                alpha: 1.0,
            },
            Stump {
                feature: 196,
                threshold: 150.0,
                polarity: 1,
                alpha: 0.5,
            },
        ];
        let model = toy_model(
            stumps,
            vec![
                Stage {
                    end: 1,
                    threshold: 0.0,
                },
                Stage {
                    end: 2,
                    threshold: 0.0,
                },
            ],
        );
        let g = bright_square_frame();
        let set = ChannelSet::compute(&g, &features::channels_for(&model.distinct_features()));
        let input = SearchInput {
            gray: &g,
            depth: None,
            camera: Camera::kinect_default(64, 48),
            plane: None,
        };
        let (c, st) = search_windows(
            &model,
            &set,
            &input,
            0.1,
            PriorSwitches::ALL,
            &SearchParams::default(),
            Instant::now(),
        )
        .unwrap();
        let n_expected: u64 = model
            .scan_sizes(64, 48)
            .iter()
            .map(|&(ww, wh, s)| (((64 - ww) / s + 1) * ((48 - wh) / s + 1)) as u64)
            .sum();
        assert_eq!(st.windows, n_expected);
        let total = st.rejected_prior
            + st.rejected_stage.iter().sum::<u64>()
            + st.rejected_bound.iter().sum::<u64>()
            + st.below_min_score
            + st.candidates;
        assert_eq!(total, st.windows);
        assert!(!c.is_empty());
        let best = c.iter().max_by(|a, b| a.score.total_cmp(&b.score)).unwrap();
        assert_eq!(best.score, 1.0);
        assert!(best.bbox.iou(&BBox::new(24.0, 16.0, 40.0, 32.0)) > 0.5);
        for cand in &c {
            assert!(cand.score >= 0.1 && cand.score <= 1.0);
            assert!(cand.bbox.center().0 > 16.0 && cand.bbox.center().0 < 48.0);
        }
        // Determinism.
        let (c2, st2) = search_windows(
            &model,
            &set,
            &input,
            0.1,
            PriorSwitches::ALL,
            &SearchParams::default(),
            Instant::now(),
        )
        .unwrap();
        assert_eq!((c, st), (c2, st2));
    }

    #[test]
    fn region_search_on_channels_within_the_regions_matches_the_whole_frame() {
        // Grey and HOG features are exact on the part of the frame the regions reach, so a
        // region search must give exactly what the same regions give on whole-frame channels.
        let stumps: Vec<Stump> = [(0usize, 150.0f32), (196 + 1, 20.0), (5 * 196 + 140, 0.05)]
            .iter()
            .map(|&(feature, threshold)| Stump {
                feature,
                threshold,
                polarity: 1,
                alpha: 0.5,
            })
            .collect();
        let model = toy_model(
            stumps,
            vec![Stage {
                end: 3,
                threshold: f32::NEG_INFINITY,
            }],
        );
        let mut g = Gray::filled(160, 120, 40.0);
        for (i, v) in g.data.iter_mut().enumerate() {
            let (x, y) = (i % 160, i / 160);
            if (70..100).contains(&x) && (40..80).contains(&y) {
                *v = 200.0 + ((x * 7 + y * 3) % 23) as f32;
            }
        }
        let frame = crate::raster::Frame::new(g, None, Camera::kinect_default(160, 120)).unwrap();
        let feats = FrameFeatures::new(&frame);
        let regions = std::sync::Arc::new(Regions::around(vec![BBox::new(72.0, 42.0, 98.0, 78.0)]));
        let params = SearchParams {
            min_score: 0.2,
            regions: Some(std::sync::Arc::clone(&regions)),
            ..SearchParams::default()
        };
        let (c, st) = search_detailed(&model, &feats, &params).unwrap();
        let ids = features::channels_for(&model.distinct_features());
        let whole = ChannelSet::compute(&frame.gray, &ids);
        let input = SearchInput {
            gray: &frame.gray,
            depth: None,
            camera: frame.camera,
            plane: None,
        };
        let (c2, st2) = search_windows(
            &model,
            &whole,
            &input,
            0.2,
            PriorSwitches::ALL,
            &params,
            Instant::now(),
        )
        .unwrap();
        assert!(!c.is_empty(), "the object's windows score");
        assert_eq!(c, c2);
        assert_eq!(
            (st.windows, st.outside_regions, st.candidates),
            (st2.windows, st2.outside_regions, st2.candidates)
        );
        // The channels covered only the part of the frame the regions reach.
        let hull = region_hull(&model, &regions, 160, 120).unwrap();
        assert!(hull.area() < 160 * 120 / 2, "{hull:?}");
    }

    #[test]
    fn bound_rejection_matches_exhaustive_scoring() {
        // Early rejection must never drop a window whose full score reaches min_score:
        // compare against scoring every window with all stumps and no cascade.
        let stumps: Vec<Stump> = (0..6)
            .map(|i| Stump {
                feature: [0, 1, 196, 392, 5 * 196, 20 * 196 + 1][i],
                threshold: [100.0, 20.0, 150.0, 50.0, 60.0, 1.0][i],
                polarity: if i % 2 == 0 { 1 } else { -1 },
                alpha: 0.3 + 0.1 * i as f32,
            })
            .collect();
        let open = |ends: &[usize]| {
            ends.iter()
                .map(|&e| Stage {
                    end: e,
                    threshold: f32::NEG_INFINITY,
                })
                .collect::<Vec<_>>()
        };
        let g = bright_square_frame();
        let cascade = toy_model(stumps.clone(), open(&[1, 3, 6]));
        let flat = toy_model(stumps, open(&[6]));
        let set = ChannelSet::compute(&g, &features::channels_for(&cascade.distinct_features()));
        let input = SearchInput {
            gray: &g,
            depth: None,
            camera: Camera::kinect_default(64, 48),
            plane: None,
        };
        for min in [0.3f32, 0.6, 0.9] {
            let run = |m: &BoostModel| {
                search_windows(
                    m,
                    &set,
                    &input,
                    min,
                    PriorSwitches::ALL,
                    &SearchParams::default(),
                    Instant::now(),
                )
                .unwrap()
            };
            let (a, sa) = run(&cascade);
            let (b, _) = run(&flat);
            assert_eq!(a, b, "min_score {min}");
            if min >= 0.6 {
                assert!(sa.rejected_bound.iter().sum::<u64>() > 0);
            }
        }
    }
}
