//! Training a boosted cascade: samples, AdaBoost stages, hard-negative mining, prior fitting.
//!
//! - **Positives**: each box of the class, as the model-aspect window of the same centre and
//!   area, plus its mirror image and `jitter` copies of each (centre shifted by up to 5 % of
//!   the size, scale changed by up to 5 %).
//! - **Negatives**: random windows at the model's scales with IoU < 0.3 to every box of the
//!   class, spread evenly over the frames.
//! - **Stages**: one AdaBoost chain. Stumps are added to a stage until, at the threshold that
//!   keeps `target_tpr` of the positives reaching the stage, at most `target_fpr` of the live
//!   negatives pass (or a cap). Negatives the stage rejects leave the training set; when few
//!   are left, a mining round runs the current cascade over the training frames and adds its
//!   false positives. Sample weights at each stage start are AdaBoost's `exp(−y F(x))` for the
//!   chain so far, renormalised to half the mass per class.
//! - **Priors**: fitted on the class's boxes (see [`crate::prior::geometric::fit`]).

use std::time::Instant;

use rayon::prelude::*;

use super::adaboost::{boost_round, Presorted, SampleMatrix, Stump};
use super::channels::{ChannelSet, Rect};
use super::depth_channels::{mirrored_source, DepthSource};
use super::features::{all_features, PoolLayout, N_FEATURES};
use super::{search_windows, BoostModel, ScaleRange, SearchInput, Stage};
use crate::geometry::{BBox, Plane};
use crate::prior::geometric::{
    fit, measure, FitParams, GeometricPriors, MeasureParams, PriorSwitches,
};
use crate::raster::integral::DepthIntegrals;
use crate::raster::{Frame, Gray};
use crate::scene::plane::{fit_ransac, RansacParams, SplitMix};
use crate::window::SearchParams;

/// One training frame.
#[derive(Clone, Debug)]
pub struct TrainImage {
    /// The frame.
    pub frame: Frame,
    /// Boxes of the class being trained.
    pub boxes: Vec<BBox>,
    /// The support plane, if known (for example fitted on a table mask); RANSAC otherwise.
    pub plane: Option<Plane>,
}

/// Training settings.
#[derive(Clone, Debug, PartialEq)]
pub struct TrainParams {
    /// Base window (width, height), pixels; default from the class's boxes.
    pub window: Option<(usize, usize)>,
    /// Cap on the total number of stumps.
    pub max_stumps: usize,
    /// Cap on stumps per stage.
    pub max_stage_stumps: usize,
    /// Fraction of positives each stage keeps.
    pub target_tpr: f32,
    /// Fraction of live negatives each stage may pass.
    pub target_fpr: f32,
    /// Random negatives at the start, and the most added per mining round.
    pub negatives: usize,
    /// Hard-negative mining rounds.
    pub mining_rounds: usize,
    /// Jittered copies per positive (and per mirrored positive).
    pub jitter: usize,
    /// Seed of every random choice.
    pub seed: u64,
    /// Scale ratio between scanned window sizes.
    pub scale_step: f32,
    /// Stride as a fraction of the window's smaller side.
    pub stride_fraction: f32,
    /// σ floors of the priors.
    pub fit: FitParams,
    /// Split the stump search across rayon threads.
    pub parallel: bool,
    /// The feature pool: paper 001's (`pool-v1`), or with the depth-shape channels.
    pub layout: PoolLayout,
    /// With `pool-v2`: every sample of a frame with depth also enters once more as that
    /// frame without depth would give it (the depth features 0, the image features the
    /// same), so that the cascade still finds the class in a frame without depth.
    pub depthless_copies: bool,
}

impl Default for TrainParams {
    fn default() -> Self {
        TrainParams {
            window: None,
            max_stumps: 100,
            max_stage_stumps: 20,
            target_tpr: 0.99,
            target_fpr: 0.5,
            negatives: 2000,
            mining_rounds: 3,
            jitter: 2,
            seed: 1,
            scale_step: 1.2,
            stride_fraction: 0.1,
            fit: FitParams::default(),
            parallel: true,
            layout: PoolLayout::V1,
            depthless_copies: true,
        }
    }
}

/// Progress feedback (the CLI draws bars; tests pass [`NoProgress`]).
pub trait Progress: Sync {
    /// A phase of `total` steps starts.
    fn begin(&self, phase: &str, total: u64);
    /// `n` steps done.
    fn inc(&self, n: u64);
    /// The phase ends with a one-line summary.
    fn end(&self, summary: &str);
}

/// Silent progress.
pub struct NoProgress;

impl Progress for NoProgress {
    fn begin(&self, _: &str, _: u64) {}
    fn inc(&self, _: u64) {}
    fn end(&self, _: &str) {}
}

/// Why training failed.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum TrainError {
    /// No usable box of the class.
    #[error("no usable positive box for the class (need boxes ≥ 8 px inside their frames; got {boxes} boxes)")]
    NoPositives {
        /// Boxes given.
        boxes: usize,
    },
    /// No negative window could be drawn.
    #[error(
        "no negative window with IoU < 0.3 to every class box could be drawn from {frames} frames"
    )]
    NoNegatives {
        /// Frames given.
        frames: usize,
    },
    /// A parameter out of range.
    #[error("{field} {message}")]
    Param {
        /// Name.
        field: &'static str,
        /// What is wrong.
        message: String,
    },
}

/// One stage's training outcome.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StageReport {
    /// Stumps in the stage.
    pub stumps: usize,
    /// Stage threshold on the partial sum.
    pub threshold: f32,
    /// Fraction of the positives reaching it that pass.
    pub tpr: f32,
    /// Fraction of the live negatives that pass.
    pub fpr: f32,
    /// Live negatives it was trained on.
    pub negatives: usize,
}

/// What training did.
#[derive(Clone, Debug, PartialEq)]
pub struct TrainReport {
    /// Positive samples (with mirrors and jitter).
    pub positives: usize,
    /// Random negatives drawn at the start.
    pub initial_negatives: usize,
    /// Hard negatives added per mining round.
    pub mined: Vec<usize>,
    /// Per stage.
    pub stages: Vec<StageReport>,
    /// Total stumps.
    pub stumps: usize,
    /// Distinct features selected.
    pub distinct_features: usize,
    /// Mean wall time of a stump search, ms.
    pub ms_per_stump: f64,
    /// Samples in the stump searches, mean.
    pub mean_samples: f64,
    /// Fraction of all positives passing the whole cascade.
    pub final_tpr: f32,
    /// Feature extraction time, s.
    pub features_s: f64,
    /// Boosting time, s.
    pub boosting_s: f64,
    /// Mining time, s.
    pub mining_s: f64,
}

fn mirror(g: &Gray) -> Gray {
    let mut data = Vec::with_capacity(g.data.len());
    for y in 0..g.height {
        data.extend(g.data[y * g.width..(y + 1) * g.width].iter().rev());
    }
    Gray {
        width: g.width,
        height: g.height,
        data,
    }
}

fn mirror_box(b: &BBox, w: usize) -> BBox {
    BBox::new(w as f32 - b.x1, b.y0, w as f32 - b.x0, b.y1)
}

/// The model-aspect window of `aspect = w / h` with the centre and area of `b`, shifted inside
/// the frame; `None` if it does not fit or is under 8 px.
pub fn window_for(b: &BBox, aspect: f32, fw: usize, fh: usize) -> Option<Rect> {
    let area = b.area().max(1.0);
    let ww = (area * aspect).sqrt().round() as usize;
    let wh = (area / aspect).sqrt().round() as usize;
    if ww < 8 || wh < 8 || ww > fw || wh > fh {
        return None;
    }
    let (cx, cy) = b.center();
    let x0 = ((cx - ww as f32 / 2.0).round().max(0.0) as usize).min(fw - ww);
    let y0 = ((cy - wh as f32 / 2.0).round().max(0.0) as usize).min(fh - wh);
    Some(Rect {
        x0,
        y0,
        x1: x0 + ww,
        y1: y0 + wh,
    })
}

fn rect_box(r: &Rect) -> BBox {
    BBox::new(r.x0 as f32, r.y0 as f32, r.x1 as f32, r.y1 as f32)
}

/// Sample requests of one frame: (mirrored?, rect, label).
type Requests = Vec<(bool, Rect, bool)>;

fn extract(
    images: &[TrainImage],
    planes: &[Option<Plane>],
    reqs: &[Requests],
    layout: PoolLayout,
    progress: &dyn Progress,
) -> Vec<(Vec<f32>, bool)> {
    let all = layout.channels();
    let n = layout.n_features();
    let out: Vec<Vec<(Vec<f32>, bool)>> = images
        .par_iter()
        .zip(planes.par_iter())
        .zip(reqs.par_iter())
        .map(|((im, plane), rq)| {
            let mut v = Vec::with_capacity(rq.len());
            for mirrored in [false, true] {
                if !rq.iter().any(|r| r.0 == mirrored) {
                    continue;
                }
                let set = if mirrored {
                    let g = mirror(&im.frame.gray);
                    let md = im
                        .frame
                        .depth
                        .as_ref()
                        .map(|d| mirrored_source(d, im.frame.camera, *plane));
                    let src = md.as_ref().map(|(d, c, p)| DepthSource {
                        depth: d,
                        camera: *c,
                        plane: *p,
                    });
                    ChannelSet::compute_full(&g, src.as_ref(), &all, None)
                } else {
                    frame_channels(im, *plane, &all)
                };
                for (m, r, y) in rq {
                    if *m == mirrored {
                        let mut f = vec![0.0f32; n];
                        all_features(&set, *r, &mut f);
                        v.push((f, *y));
                    }
                }
            }
            progress.inc(1);
            v
        })
        .collect();
    out.into_iter().flatten().collect()
}

/// The channels `ids` of a training frame, its depth channels read with `plane`.
fn frame_channels(
    im: &TrainImage,
    plane: Option<Plane>,
    ids: &[super::channels::ChannelId],
) -> ChannelSet {
    let src = im.frame.depth.as_ref().map(|d| DepthSource {
        depth: d,
        camera: im.frame.camera,
        plane,
    });
    ChannelSet::compute_full(&im.frame.gray, src.as_ref(), ids, None)
}

/// Each training frame's support plane: the given one, or RANSAC on its depth.
fn support_planes(images: &[TrainImage]) -> Vec<Option<Plane>> {
    images
        .par_iter()
        .map(|im| {
            im.plane.or_else(|| {
                let depth = im.frame.depth.as_ref()?;
                fit_ransac(depth, &im.frame.camera, &RansacParams::default())
                    .ok()
                    .map(|f| f.plane)
            })
        })
        .collect()
}

fn score(stumps: &[Stump], f: &[f32]) -> f32 {
    stumps.iter().map(|s| s.alpha * s.vote(f[s.feature])).sum()
}

/// Train a cascade for `class` on `images`.
pub fn train(
    images: &[TrainImage],
    class: &str,
    p: &TrainParams,
    progress: &dyn Progress,
) -> Result<(BoostModel, TrainReport), TrainError> {
    if !(p.target_tpr > 0.0 && p.target_tpr <= 1.0) {
        return Err(TrainError::Param {
            field: "target_tpr",
            message: format!("must be in (0, 1] (got {})", p.target_tpr),
        });
    }
    if !(p.target_fpr > 0.0 && p.target_fpr < 1.0) {
        return Err(TrainError::Param {
            field: "target_fpr",
            message: format!("must be in (0, 1) (got {})", p.target_fpr),
        });
    }
    if p.max_stumps == 0 || p.negatives == 0 {
        return Err(TrainError::Param {
            field: "max_stumps/negatives",
            message: "must be > 0".into(),
        });
    }
    let mut rng = SplitMix(p.seed);
    let n_boxes: usize = images.iter().map(|i| i.boxes.len()).sum();
    // Window aspect: median box aspect, or the given window's.
    let mut aspects: Vec<f32> = images
        .iter()
        .flat_map(|i| i.boxes.iter())
        .filter(|b| b.width() >= 1.0 && b.height() >= 1.0)
        .map(|b| b.width() / b.height())
        .collect();
    if aspects.is_empty() {
        return Err(TrainError::NoPositives { boxes: n_boxes });
    }
    aspects.sort_by(|a, b| a.total_cmp(b));
    let aspect = match p.window {
        Some((w, h)) => w as f32 / h as f32,
        None => aspects[aspects.len() / 2],
    };
    let mut reqs: Vec<Requests> = vec![Vec::new(); images.len()];
    let mut sides = Vec::new();
    let mut pos_windows: Vec<(usize, Rect)> = Vec::new();
    for (i, im) in images.iter().enumerate() {
        let (fw, fh) = (im.frame.gray.width, im.frame.gray.height);
        for b in &im.boxes {
            for mirrored in [false, true] {
                let bb = if mirrored { mirror_box(b, fw) } else { *b };
                let Some(r) = window_for(&bb, aspect, fw, fh) else {
                    continue;
                };
                if !mirrored {
                    pos_windows.push((i, r));
                }
                sides.push(((r.x1 - r.x0) as f32 * (r.y1 - r.y0) as f32).sqrt());
                reqs[i].push((mirrored, r, true));
                for _ in 0..p.jitter {
                    let s = 1.0 + 0.1 * (rng.unit() as f32 - 0.5);
                    let dx = 0.1 * (rng.unit() as f32 - 0.5) * bb.width();
                    let dy = 0.1 * (rng.unit() as f32 - 0.5) * bb.height();
                    let (cx, cy) = bb.center();
                    let (hw, hh) = (0.5 * bb.width() * s, 0.5 * bb.height() * s);
                    let jb = BBox::new(cx + dx - hw, cy + dy - hh, cx + dx + hw, cy + dy + hh);
                    if let Some(jr) = window_for(&jb, aspect, fw, fh) {
                        reqs[i].push((mirrored, jr, true));
                    }
                }
            }
        }
    }
    if sides.is_empty() {
        return Err(TrainError::NoPositives { boxes: n_boxes });
    }
    let min_side = sides.iter().cloned().fold(f32::INFINITY, f32::min);
    let max_side = sides.iter().cloned().fold(0.0f32, f32::max);
    let window = match p.window {
        Some(w) => w,
        None => {
            let base = (0.9 * min_side).max(8.0 * aspect.max(1.0 / aspect));
            (
                (base * aspect.sqrt()).round() as usize,
                (base / aspect.sqrt()).round() as usize,
            )
        }
    };
    let base_side = ((window.0 * window.1) as f32).sqrt();
    let scales = ScaleRange {
        min: (min_side / base_side / 1.1).max(0.05),
        max: (max_side / base_side * 1.1).max(min_side / base_side / 1.1),
        step: p.scale_step,
    };
    // Random negatives.
    let per_frame = p.negatives.div_ceil(images.len().max(1));
    let mut n_neg = 0;
    for (i, im) in images.iter().enumerate() {
        let (fw, fh) = (im.frame.gray.width, im.frame.gray.height);
        let mut got = 0;
        for _ in 0..per_frame * 20 {
            if got == per_frame || n_neg == p.negatives {
                break;
            }
            let s = scales.min * (scales.max / scales.min).powf(rng.unit() as f32);
            let ww = (window.0 as f32 * s).round() as usize;
            let wh = (window.1 as f32 * s).round() as usize;
            if ww < 8 || wh < 8 || ww > fw || wh > fh {
                continue;
            }
            let x0 = rng.below(fw - ww + 1);
            let y0 = rng.below(fh - wh + 1);
            let r = Rect {
                x0,
                y0,
                x1: x0 + ww,
                y1: y0 + wh,
            };
            if im.boxes.iter().all(|b| rect_box(&r).iou(b) < 0.3) {
                reqs[i].push((false, r, false));
                got += 1;
                n_neg += 1;
            }
        }
    }
    if n_neg == 0 {
        return Err(TrainError::NoNegatives {
            frames: images.len(),
        });
    }
    let t_feat = Instant::now();
    progress.begin("features", images.len() as u64);
    let planes = support_planes(images);
    let mut samples = extract(images, &planes, &reqs, p.layout, progress);
    if p.layout == PoolLayout::V2 && p.depthless_copies {
        // Exactly what `ChannelSet::compute_full` without depth gives: the image features
        // unchanged, every depth feature 0 (tested in `features`). The frames without depth
        // already gave such samples. `extract` returns each frame's samples together, as
        // many as its requests, so the flags line up with the samples.
        let with_depth: Vec<bool> = images
            .iter()
            .zip(&reqs)
            .flat_map(|(im, rq)| std::iter::repeat_n(im.frame.depth.is_some(), rq.len()))
            .collect();
        let copies: Vec<(Vec<f32>, bool)> = samples
            .iter()
            .zip(&with_depth)
            .filter(|(_, &d)| d)
            .map(|((f, y), _)| {
                let mut c = f.clone();
                c[N_FEATURES..].iter_mut().for_each(|v| *v = 0.0);
                (c, *y)
            })
            .collect();
        samples.extend(copies);
    }
    let mut features_s = t_feat.elapsed().as_secs_f64();
    let n_pos = samples.iter().filter(|s| s.1).count();
    progress.end(&format!(
        "{} positives, {} negatives × {} features in {features_s:.1} s",
        n_pos,
        samples.len() - n_pos,
        p.layout.n_features()
    ));

    let mut rows: Vec<Vec<f32>> = Vec::new();
    let mut labels: Vec<bool> = Vec::new();
    for (f, y) in samples {
        rows.push(f);
        labels.push(y);
    }
    let mut fsum = vec![0.0f32; rows.len()];
    let mut alive = vec![true; rows.len()];
    let mut stumps: Vec<Stump> = Vec::new();
    let mut stages: Vec<Stage> = Vec::new();
    let mut reports = Vec::new();
    let mut mined = Vec::new();
    let (mut stump_ms, mut stump_n, mut sample_sum) = (0.0f64, 0usize, 0usize);
    let t_boost = Instant::now();
    let mut mining_s = 0.0;
    let mut model = BoostModel {
        class: class.to_string(),
        window,
        scales,
        stride_fraction: p.stride_fraction,
        stumps: Vec::new(),
        stages: Vec::new(),
        priors: GeometricPriors::default(),
        measure: MeasureParams::default(),
        switches: PriorSwitches::ALL,
        layout: p.layout,
    };
    let mut mining_left = p.mining_rounds;
    while stumps.len() < p.max_stumps && stages.len() < 64 {
        let live_neg = (0..rows.len()).filter(|&i| alive[i] && !labels[i]).count();
        if live_neg < (p.negatives / 4).max(1) && mining_left > 0 && !stages.is_empty() {
            mining_left -= 1;
            let t_m = Instant::now();
            model.stumps = stumps.clone();
            model.stages = stages.clone();
            let added = mine(images, &planes, &model, p, &mut rng, progress);
            mining_s += t_m.elapsed().as_secs_f64();
            mined.push(added.len());
            // Drop dead negatives, add the mined ones.
            let keep: Vec<usize> = (0..rows.len()).filter(|&i| alive[i] || labels[i]).collect();
            let mut nr = Vec::with_capacity(keep.len() + added.len());
            let (mut nl, mut nf, mut na) = (Vec::new(), Vec::new(), Vec::new());
            for &i in &keep {
                nr.push(std::mem::take(&mut rows[i]));
                nl.push(labels[i]);
                nf.push(fsum[i]);
                na.push(alive[i]);
            }
            for f in added {
                nf.push(score(&stumps, &f));
                na.push(
                    stages
                        .iter()
                        .all(|s| score(&stumps[..s.end], &f) >= s.threshold),
                );
                nr.push(f);
                nl.push(false);
            }
            rows = nr;
            labels = nl;
            fsum = nf;
            alive = na;
            continue;
        }
        let active: Vec<usize> = (0..rows.len()).filter(|&i| alive[i]).collect();
        let a_pos = active.iter().filter(|&&i| labels[i]).count();
        let a_neg = active.len() - a_pos;
        // Too few negatives left to learn from and none to mine: the cascade is done.
        if a_pos == 0 || a_neg < (p.negatives / 100).clamp(1, 20) {
            break;
        }
        let act_rows: Vec<Vec<f32>> = active.iter().map(|&i| rows[i].clone()).collect();
        let act_labels: Vec<bool> = active.iter().map(|&i| labels[i]).collect();
        let m = SampleMatrix::from_rows(&act_rows, act_labels.clone(), p.layout.n_features());
        drop(act_rows);
        let ps = Presorted::new(&m);
        let mut w: Vec<f64> = active
            .iter()
            .map(|&i| {
                let y = if labels[i] { 1.0 } else { -1.0 };
                (-(y * fsum[i]) as f64).clamp(-50.0, 50.0).exp()
            })
            .collect();
        let zp: f64 = w
            .iter()
            .zip(&act_labels)
            .filter(|x| *x.1)
            .map(|x| *x.0)
            .sum();
        let zn: f64 = w
            .iter()
            .zip(&act_labels)
            .filter(|x| !*x.1)
            .map(|x| *x.0)
            .sum();
        for (wi, &y) in w.iter_mut().zip(&act_labels) {
            *wi *= if y { 0.5 / zp } else { 0.5 / zn };
        }
        let stage_no = stages.len();
        let cap = p.max_stage_stumps.min(p.max_stumps - stumps.len());
        progress.begin(&format!("stage {stage_no}"), cap as u64);
        let mut k = 0;
        let (thr, tpr, fpr) = loop {
            let t = Instant::now();
            let (s, _) = boost_round(&m, &ps, &mut w, p.parallel);
            stump_ms += t.elapsed().as_secs_f64() * 1e3;
            stump_n += 1;
            sample_sum += m.n;
            for &i in &active {
                fsum[i] += s.alpha * s.vote(rows[i][s.feature]);
            }
            stumps.push(s);
            k += 1;
            progress.inc(1);
            let mut fp: Vec<f32> = active
                .iter()
                .filter(|&&i| labels[i])
                .map(|&i| fsum[i])
                .collect();
            fp.sort_by(|a, b| a.total_cmp(b));
            let kk = (((1.0 - p.target_tpr) * fp.len() as f32).floor() as usize).min(fp.len() - 1);
            let thr = fp[kk] - 1e-5 * fp[kk].abs().max(1.0);
            let tpr = fp.iter().filter(|&&v| v >= thr).count() as f32 / fp.len() as f32;
            let fpr = active
                .iter()
                .filter(|&&i| !labels[i] && fsum[i] >= thr)
                .count() as f32
                / a_neg as f32;
            if fpr <= p.target_fpr || k >= cap {
                break (thr, tpr, fpr);
            }
        };
        stages.push(Stage {
            end: stumps.len(),
            threshold: thr,
        });
        for &i in &active {
            if fsum[i] < thr {
                alive[i] = false;
            }
        }
        progress.end(&format!(
            "stage {stage_no}: {k} stumps, threshold {thr:.3}, TPR {tpr:.3}, FPR {fpr:.3} on {a_neg} negatives"
        ));
        reports.push(StageReport {
            stumps: k,
            threshold: thr,
            tpr,
            fpr,
            negatives: a_neg,
        });
    }
    let boosting_s = t_boost.elapsed().as_secs_f64() - mining_s;
    if stumps.is_empty() {
        return Err(TrainError::NoNegatives {
            frames: images.len(),
        });
    }
    model.stumps = stumps;
    model.stages = stages;
    let final_tpr = (0..rows.len()).filter(|&i| labels[i] && alive[i]).count() as f32
        / labels.iter().filter(|&&y| y).count().max(1) as f32;

    // Priors from the class's (unjittered, unmirrored) windows.
    let t_pr = Instant::now();
    let geos: Vec<_> = pos_windows
        .iter()
        .filter_map(|&(i, r)| {
            let im = &images[i];
            let depth = im.frame.depth.as_ref()?;
            let di = DepthIntegrals::new(depth);
            let plane = planes[i];
            Some(measure(
                Some(&di),
                &im.frame.camera,
                plane.as_ref(),
                (r.x0, r.y0, r.x1, r.y1),
                &model.measure,
            ))
        })
        .collect();
    model.priors = fit(&geos, &p.fit);
    features_s += t_pr.elapsed().as_secs_f64();
    let report = TrainReport {
        positives: n_pos,
        initial_negatives: n_neg,
        mined,
        stages: reports,
        stumps: model.stumps.len(),
        distinct_features: model.distinct_features().len(),
        ms_per_stump: stump_ms / stump_n.max(1) as f64,
        mean_samples: sample_sum as f64 / stump_n.max(1) as f64,
        final_tpr,
        features_s,
        boosting_s,
        mining_s,
    };
    Ok((model, report))
}

/// One mining round: false positives of the current cascade (appearance only) on every
/// training frame, up to `p.negatives` in all, spread over the frames; returns their features.
fn mine(
    images: &[TrainImage],
    planes: &[Option<Plane>],
    model: &BoostModel,
    p: &TrainParams,
    rng: &mut SplitMix,
    progress: &dyn Progress,
) -> Vec<Vec<f32>> {
    progress.begin("mining", images.len() as u64);
    let quota = p.negatives.div_ceil(images.len().max(1));
    let seeds: Vec<u64> = images.iter().map(|_| rng.next_u64()).collect();
    let all = p.layout.channels();
    let n = p.layout.n_features();
    let out: Vec<Vec<Vec<f32>>> = images
        .par_iter()
        .zip(planes.par_iter())
        .zip(seeds.par_iter())
        .map(|((im, plane), &seed)| {
            let set = frame_channels(im, *plane, &all);
            let input = SearchInput {
                gray: &im.frame.gray,
                depth: None,
                camera: im.frame.camera,
                plane: None,
            };
            let (cands, _) = search_windows(
                model,
                &set,
                &input,
                0.0,
                PriorSwitches::NONE,
                &SearchParams::default(),
                Instant::now(),
            )
            .unwrap_or_default();
            let mut fps: Vec<Rect> = cands
                .iter()
                .filter(|c| im.boxes.iter().all(|b| c.bbox.iou(b) < 0.3))
                .map(|c| Rect {
                    x0: c.bbox.x0 as usize,
                    y0: c.bbox.y0 as usize,
                    x1: c.bbox.x1 as usize,
                    y1: c.bbox.y1 as usize,
                })
                .collect();
            // Deterministic partial shuffle, keep `quota`.
            let mut r = SplitMix(seed);
            let k = quota.min(fps.len());
            for i in 0..k {
                let j = i + r.below(fps.len() - i);
                fps.swap(i, j);
            }
            fps.truncate(k);
            let v = fps
                .iter()
                .map(|&rc| {
                    let mut f = vec![0.0f32; n];
                    all_features(&set, rc, &mut f);
                    f
                })
                .collect();
            progress.inc(1);
            v
        })
        .collect();
    let v: Vec<Vec<f32>> = out.into_iter().flatten().take(p.negatives).collect();
    progress.end(&format!("mined {} hard negatives", v.len()));
    v
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::Camera;
    use crate::raster::Depth;

    /// Frames of a flat grey table with bright textured "objects" (the class) and dark blobs
    /// (clutter); the objects stand 0.1 m nearer than the table.
    fn scene(seed: u64) -> TrainImage {
        let (w, h) = (96, 72);
        let mut r = SplitMix(seed);
        let mut g = Gray::filled(w, h, 90.0);
        let mut z = vec![1.0f32; w * h];
        for v in g.data.iter_mut() {
            *v += (r.below(10)) as f32;
        }
        let mut boxes = Vec::new();
        for _ in 0..2 {
            let s = 16 + r.below(6);
            let x0 = r.below(w - s);
            let y0 = r.below(h - s);
            let bb = BBox::new(x0 as f32, y0 as f32, (x0 + s) as f32, (y0 + s) as f32);
            if boxes.iter().any(|b: &BBox| b.iou(&bb) > 0.0) {
                continue;
            }
            for y in y0..y0 + s {
                for x in x0..x0 + s {
                    g.data[y * w + x] = if (x / 3 + y / 3) % 2 == 0 {
                        230.0
                    } else {
                        150.0
                    };
                    z[y * w + x] = 0.9;
                }
            }
            boxes.push(bb);
        }
        let x0 = r.below(w - 12);
        let y0 = r.below(h - 12);
        for y in y0..y0 + 12 {
            for x in x0..x0 + 12 {
                if boxes.iter().all(|b| {
                    !b.iou(&BBox::new(
                        x as f32,
                        y as f32,
                        x as f32 + 1.0,
                        y as f32 + 1.0,
                    ))
                    .gt(&0.0)
                }) {
                    g.data[y * w + x] = 20.0;
                }
            }
        }
        let frame = Frame::new(
            g,
            Some(Depth::from_metres(w, h, z)),
            Camera::kinect_default(w, h),
        )
        .unwrap();
        TrainImage {
            frame,
            boxes,
            plane: None,
        }
    }

    /// Every window of `model` on a test frame (its channels with the frame's depth), scored
    /// by appearance alone.
    fn appearance_candidates(
        model: &BoostModel,
        test: &TrainImage,
    ) -> Vec<crate::window::Candidate> {
        let ids = super::super::features::channels_for(&model.distinct_features());
        let set = frame_channels(test, None, &ids);
        let input = SearchInput {
            gray: &test.frame.gray,
            depth: None,
            camera: test.frame.camera,
            plane: None,
        };
        search_windows(
            model,
            &set,
            &input,
            0.0,
            PriorSwitches::NONE,
            &SearchParams::default(),
            Instant::now(),
        )
        .unwrap()
        .0
    }

    /// A small, quick cascade on the pool `layout`.
    fn small_params(layout: PoolLayout) -> TrainParams {
        TrainParams {
            max_stumps: 12,
            max_stage_stumps: 4,
            negatives: 150,
            mining_rounds: 1,
            jitter: 1,
            layout,
            ..Default::default()
        }
    }

    #[test]
    fn trains_a_cascade_that_finds_the_objects() {
        let images: Vec<TrainImage> = (0..6).map(|s| scene(s + 10)).collect();
        let p = small_params(PoolLayout::V1);
        let (model, rep) = train(&images, "obj", &p, &NoProgress).unwrap();
        assert!(rep.stumps <= 12 && rep.stumps == model.stumps.len());
        assert_eq!(model.stages.last().unwrap().end, model.stumps.len());
        assert!(rep.final_tpr >= 0.8, "{rep:?}");
        assert!(rep.distinct_features >= 1);
        assert!(model.priors.spread.is_some());
        // Detection on a held-out frame: the best window hits an object.
        let test = scene(99);
        let c = appearance_candidates(&model, &test);
        let best = c.iter().max_by(|a, b| a.score.total_cmp(&b.score)).unwrap();
        assert!(
            test.boxes.iter().any(|b| b.iou(&best.bbox) > 0.3),
            "best {:?} vs {:?}",
            best.bbox,
            test.boxes
        );
        // Deterministic.
        let (m2, _) = train(&images, "obj", &p, &NoProgress).unwrap();
        assert_eq!(model, m2);
    }

    /// A frame with one object standing 0.1 m above the table and one "printed" copy of it
    /// lying flat on the table: the two look the same, only depth tells them apart.
    fn printed_scene(seed: u64) -> (TrainImage, BBox) {
        let (w, h) = (96, 72);
        let mut r = SplitMix(seed);
        let mut g = Gray::filled(w, h, 90.0);
        for v in g.data.iter_mut() {
            *v += (r.below(10)) as f32;
        }
        let mut z = vec![1.0f32; w * h];
        let s = 16 + r.below(4);
        let (ox, oy) = (4 + r.below(24), 4 + r.below(h - s - 8));
        let (px, py) = (52 + r.below(w - s - 56), 4 + r.below(h - s - 8));
        let mut paint = |x0: usize, y0: usize, depth: Option<f32>| {
            for y in y0..y0 + s {
                for x in x0..x0 + s {
                    g.data[y * w + x] = if (x / 3 + y / 3) % 2 == 0 {
                        230.0
                    } else {
                        150.0
                    };
                    if let Some(d) = depth {
                        z[y * w + x] = d;
                    }
                }
            }
        };
        let flip = r.below(2) == 1;
        let ((ax, ay), (bx, by)) = if flip {
            ((px, py), (ox, oy))
        } else {
            ((ox, oy), (px, py))
        };
        paint(ax, ay, Some(0.9));
        paint(bx, by, None);
        let bb = |x: usize, y: usize| BBox::new(x as f32, y as f32, (x + s) as f32, (y + s) as f32);
        let frame = Frame::new(
            g,
            Some(Depth::from_metres(w, h, z)),
            Camera::kinect_default(w, h),
        )
        .unwrap();
        let img = TrainImage {
            frame,
            boxes: vec![bb(ax, ay)],
            plane: None,
        };
        (img, bb(bx, by))
    }

    #[test]
    fn a_pool_v2_cascade_tells_an_object_from_its_flat_print_by_depth() {
        let images: Vec<TrainImage> = (0..8).map(|s| printed_scene(s + 20).0).collect();
        let p = TrainParams {
            max_stumps: 12,
            max_stage_stumps: 4,
            negatives: 200,
            mining_rounds: 2,
            jitter: 1,
            layout: PoolLayout::V2,
            ..Default::default()
        };
        let (model, _) = train(&images, "obj", &p, &NoProgress).unwrap();
        assert_eq!(model.layout, PoolLayout::V2);
        assert!(
            model
                .stumps
                .iter()
                .any(|s| s.feature >= super::super::features::N_FEATURES),
            "no depth-shape feature selected: {:?}",
            model.stumps
        );
        for seed in [101, 102, 103, 104] {
            let (test, print) = printed_scene(seed);
            let c = appearance_candidates(&model, &test);
            let best_on = |b: &BBox| {
                c.iter()
                    .filter(|k| k.bbox.iou(b) > 0.5)
                    .map(|k| k.score)
                    .fold(0.0f32, f32::max)
            };
            let (obj, flat) = (best_on(&test.boxes[0]), best_on(&print));
            assert!(obj > flat, "seed {seed}: object {obj} vs its print {flat}");
        }
    }

    /// A `pool-v2` cascade trains on every sample twice, as given and as the frame without
    /// depth gives it, and finds the objects in a frame without depth from the image alone.
    #[test]
    fn a_pool_v2_cascade_with_depthless_copies_finds_objects_without_depth() {
        let images: Vec<TrainImage> = (0..6).map(|s| scene(s + 10)).collect();
        let p = small_params(PoolLayout::V2);
        assert!(p.depthless_copies, "on by default");
        let (model, rep) = train(&images, "obj", &p, &NoProgress).unwrap();
        let (v1, rep1) = train(
            &images,
            "obj",
            &TrainParams {
                layout: PoolLayout::V1,
                ..p.clone()
            },
            &NoProgress,
        )
        .unwrap();
        // Every sample of these frames (all have depth) entered twice.
        assert_eq!(rep.positives, 2 * rep1.positives);
        assert_eq!(v1.layout, PoolLayout::V1);
        let mut test = scene(99);
        test.frame.depth = None;
        let c = appearance_candidates(&model, &test);
        let best = c
            .iter()
            .max_by(|a, b| a.score.total_cmp(&b.score))
            .expect("windows pass without depth");
        assert!(
            test.boxes.iter().any(|b| b.iou(&best.bbox) > 0.3),
            "best {:?} vs {:?}",
            best.bbox,
            test.boxes
        );
    }

    #[test]
    fn refuses_bad_parameters_and_empty_data() {
        let images = vec![scene(1)];
        let bad = TrainParams {
            target_fpr: 1.5,
            ..Default::default()
        };
        assert!(matches!(
            train(&images, "o", &bad, &NoProgress),
            Err(TrainError::Param { .. })
        ));
        let mut none = scene(2);
        none.boxes.clear();
        assert!(matches!(
            train(&[none], "o", &TrainParams::default(), &NoProgress),
            Err(TrainError::NoPositives { .. })
        ));
    }
}
