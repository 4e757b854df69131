//! Training the shape family from annotated frames: the segments of every frame are the
//! samples (a segment overlapping an annotated box by IoU ≥ [`ShapeTrainParams::pos_iou`] is
//! an example of its class, every other segment is background), one JointBoost classifier is
//! trained over all classes at once, and each class gets its view of it and its size prior.
//! Pure: the caller decodes the frames.

use std::collections::BTreeMap;

use super::joint::{train_joint, ClassStumps, JointError, JointParams, RegressionStump};
use super::{ObjectStage, ShapeModel};
use crate::geometry::{BBox, Plane};
use crate::prior::geometric::Gaussian;
use crate::raster::{Depth, Frame, Gray};
use crate::scene::plane::SplitMix;
use crate::scene::shape::{
    describe, BOX_ASPECT, LARGEST, N_SHAPE, SIZE_FEATURES, TEXTURE_FEATURES, VALID_FRACTION,
};
use crate::scene::{SceneGeometry, SceneParams};

/// The spread of sizes across the instances of a category, as a fraction of its mean size,
/// added in quadrature to the spread of the training segments: a prior fitted on the one or
/// two instances a class has in the data would otherwise describe those instances, not the
/// class. 0.3: household objects of one kind (mugs, bowls, cans, cartons) differ by about a
/// third in size around their mean (a 250 ml and a 400 ml mug: 8 and 11 cm tall).
pub const CATEGORY_SPREAD: f32 = 0.3;

/// Smallest σ of a size prior, metres.
pub const MIN_SIGMA_M: f32 = 0.01;

/// The floor of the shape models' size priors ([`ShapeModel::size_floor`]): a segment of any
/// size keeps at least 0.4 of its classifier's probability. Chosen on the shape models alone,
/// 5-fold, with the test frames as they are and with their depth scaled by 0.77 and 1.3
/// (`eval --test-depth-scale`: every object an instance of another size), and leaving one
/// subset out: 0.789, 0.714, 0.694, 0.169 against 0.787, 0.701, 0.670, 0.174 with 0.25 and
/// 0.789, 0.709, 0.704, 0.159 with 0.5; 0.722, 0.704, 0.730, 0.116 without the priors
/// (`docs/accuracy.md`). The instances of other sizes decided it: they are what the models
/// meet in other rooms. 0.4 also beat 0.25 in all six rescaled runs with fold seeds 1–3.
pub const PRIOR_FLOOR: f32 = 0.4;

/// Training settings.
#[derive(Clone, Debug, PartialEq)]
pub struct ShapeTrainParams {
    /// The shared classifier's settings.
    pub joint: JointParams,
    /// A segment is an example of a box's class at this IoU or more.
    pub pos_iou: f32,
    /// Give the classifier the descriptor's sizes too (else the scale-free values only, and
    /// size enters through the priors).
    pub sized: bool,
    /// Scale factors of the extra copies of every example (scale jitter of the sizes), each
    /// with weight [`ShapeTrainParams::jitter_weight`]; only read when `sized`.
    pub scale_jitter: Vec<f32>,
    /// Weight of a jittered copy.
    pub jitter_weight: f32,
    /// Category spread of the size priors (see [`CATEGORY_SPREAD`]).
    pub category_spread: f32,
    /// Floor of the size priors (see [`PRIOR_FLOOR`]).
    pub prior_floor: f32,
    /// The scene stage's settings (as the detector runs it).
    pub scene: SceneParams,
    /// Noisy copies of every training frame's depth whose segments are samples too: in copy
    /// `i` (from 1) each valid depth gets Gaussian noise of σ = `i · depth_noise_k · z²`
    /// metres (axial noise grows with the square of the distance: about 0.003 z² for a
    /// Kinect, several times that for a stereo camera) and is dropped with probability
    /// `hole_fraction`. The scene stage then segments each copy afresh, so the samples also
    /// cover the segmentations that noise gives.
    ///
    /// Default 4 copies from k = 0.003 (σ from 0.003 z² to 0.012 z²), chosen on 5-fold mAP
    /// of the shape models alone (`eval --shape-only --ransac-plane --shape-noise-k K
    /// --shape-noise-copies N --test-depth-noise T`) on the frames as they are and with test
    /// noise T = 0.006 and 0.012 added: 0.733, 0.738, 0.687, against 0.738, 0.695, 0.637 for
    /// 2 copies at k = 0.003 each (the previous default) and 0.624 on clean frames with none.
    pub depth_noise_copies: usize,
    /// See `depth_noise_copies`, metres⁻¹.
    pub depth_noise_k: f32,
    /// See `depth_noise_copies`.
    pub hole_fraction: f32,
    /// Copies of every training frame's depth with a stereo camera's holes, one per
    /// gradient threshold G here: no depth where the image has no texture
    /// ([`textureless_holes`], a 7 × 7 block). Their segments are samples too, so the
    /// classifier also learns the shapes a stereo sensor's depth gives.
    pub textureless_copies: Vec<f32>,
    /// The classifier reads only the first this many descriptor values: [`N_SHAPE`] (layout
    /// `shape-v4`, the default), [`crate::scene::shape::N_SHAPE_V3`] (`shape-v3`),
    /// [`crate::scene::shape::N_SHAPE_V2`] (`shape-v2`) or
    /// [`crate::scene::shape::N_SHAPE_V1`] (`shape-v1`), to compare them.
    pub features: usize,
    /// Train one classifier per class (GentleBoost, that class against everything else, the
    /// same rounds each) instead of one shared by all classes: the comparison issue 12 asks
    /// for. Off by default: see `docs/accuracy.md` for the measurement.
    pub per_class: bool,
    /// Bags of the shared classifier: with `K > 1`, `K` classifiers are trained, bag `b` on
    /// every sample but the `1/K` whose index hashes to `b`, and the model is their mean
    /// score `H_c = (1/K) Σ_b H_c^b` (their stumps together, each value over `K`: the same
    /// model file). Subagging, to make the classifier less sensitive to which samples it is
    /// given (session 21 measured leaving a subset out at 0.543, 0.710 and 0.583 for 990,
    /// 1000 and 1010 procedural samples). 1 (default): one classifier on all samples.
    /// Ignored with `per_class`.
    pub bags: usize,
    /// Photometric jitter of the noise ladder: copy `i` (from 1) of `depth_noise_copies` also
    /// gets Gaussian noise of σ = `i · image_noise` grey levels on its image
    /// ([`noisy_gray`]), so that the texture values are learnt as a noisier camera gives
    /// them too. 0 = off.
    pub image_noise: f32,
    /// Let the classifier read the grey texture inside the mask ([`TEXTURE_FEATURES`]) too.
    ///
    /// Off by default: texture says what the print and colour of the training instances
    /// are, and a noisier camera changes it. Means over fold seeds 0–3 (`eval --folds 5
    /// --shape-only --ransac-plane --compare --seed S --shape-valid-fraction --shape-box-aspect
    /// [--shape-texture] [--test-image-noise N]`, 2026-12-18): with texture 0.812 on the
    /// frames as they are, 0.766 with image noise of σ = 4 grey levels and 0.750 with σ = 8;
    /// without it 0.779 in all three, and leaving a subset out 0.172 against 0.169
    /// (`docs/accuracy.md`).
    pub texture: bool,
    /// Let the classifier read the segment's valid-depth fraction ([`VALID_FRACTION`]) too.
    ///
    /// Off by default: it says how much depth one sensor returns on one surface. Without
    /// texture, with the box aspect (`--shape-box-aspect [--shape-valid-fraction]`), means
    /// over fold seeds 0–3: 0.795 without it against 0.779 with it; stereo stand-in G = 2 /
    /// G = 4 (seed 0) 0.729 / 0.503 against 0.712 / 0.493; leaving a subset out 0.162
    /// against 0.172 (`docs/accuracy.md`).
    pub valid_fraction: bool,
    /// Let the classifier read the segment's image box aspect ([`BOX_ASPECT`]) too.
    ///
    /// Off by default: it depends on the camera's height and pitch, and the 3D proportions
    /// say the same without them. Without texture and valid fraction (`[--shape-box-aspect]`),
    /// means over fold seeds 0–3: 0.803 without it against 0.795 with it; leaving a subset
    /// out 0.180 against 0.162 (`docs/accuracy.md`).
    pub box_aspect: bool,
    /// Rounds of the shared object-vs-background stage ([`super::ObjectStage`]); 0 trains
    /// none. The class classifier is then trained on the samples the stage passes (a cascade).
    pub stage_rounds: usize,
    /// The fraction of the training examples (every class pooled) the stage's threshold
    /// keeps.
    pub stage_keep: f32,
    /// Size priors given per class, used in place of the one fitted on the class's examples
    /// ([`size_prior`]): the priors fitted on the procedural segments alone
    /// ([`category_size_priors`]), which span each category's range rather than the
    /// training instances (issue 27, item 3). A class absent from it (a taught class, which
    /// has no procedural model) gets the prior of its own examples. Empty by default.
    pub given_size_priors: BTreeMap<String, Gaussian>,
}

impl Default for ShapeTrainParams {
    fn default() -> Self {
        ShapeTrainParams {
            joint: JointParams::default(),
            pos_iou: 0.5,
            sized: false,
            scale_jitter: vec![0.85, 1.15],
            jitter_weight: 0.5,
            category_spread: CATEGORY_SPREAD,
            prior_floor: PRIOR_FLOOR,
            scene: SceneParams::default(),
            depth_noise_copies: 4,
            depth_noise_k: 0.003,
            hole_fraction: 0.03,
            textureless_copies: Vec::new(),
            features: N_SHAPE,
            per_class: false,
            bags: 1,
            image_noise: 0.0,
            texture: false,
            valid_fraction: false,
            box_aspect: false,
            stage_rounds: 0,
            stage_keep: 0.99,
            given_size_priors: BTreeMap::new(),
        }
    }
}

/// One training frame.
#[derive(Clone, Copy, Debug)]
pub struct ShapeTrainFrame<'a> {
    /// The observation.
    pub frame: &'a Frame,
    /// The support plane to use as given (as the detector is given it), if any.
    pub floor: Option<Plane>,
    /// Its annotated objects: class and box (doubtful boxes left out by the caller).
    pub objects: &'a [(String, BBox)],
    /// Its doubtful (`suspect`) boxes: a segment that matches one (IoU ≥
    /// [`ShapeTrainParams::pos_iou`]) and no object is no sample at all, neither an example
    /// nor background, as evaluation ignores detections on them. Until session 14 such a
    /// segment was background.
    pub ignore: &'a [BBox],
}

/// One sample: a segment's descriptor and what it is.
#[derive(Clone, Debug, PartialEq)]
pub struct ShapeSample {
    /// Descriptor.
    pub x: [f32; N_SHAPE],
    /// Class name, `None` for background.
    pub class: Option<String>,
    /// How much the sample counts in training, relative to a real frame's segment (1): the
    /// boosting's initial weight and the size prior's. Procedural samples that stand in for
    /// fewer real ones weigh less (`eval --shape-train-extra-weigh-as`).
    pub weight: f32,
}

/// The samples of one frame: every segment with a descriptor, labelled; then those of its
/// noisy copies (`depth_noise_copies`).
pub fn frame_samples(f: &ShapeTrainFrame, p: &ShapeTrainParams) -> Vec<ShapeSample> {
    let Some(depth) = f.frame.depth.as_ref() else {
        return Vec::new();
    };
    let mut out = depth_samples(f, depth, &f.frame.gray, p);
    for copy in 0..p.depth_noise_copies {
        let seed = (copy as u64 + 1).wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ depth.data.len() as u64;
        let k = p.depth_noise_k * (copy as f32 + 1.0);
        let noisy = noisy_depth(depth, seed, k, p.hole_fraction);
        let gray = if p.image_noise > 0.0 {
            let sigma = p.image_noise * (copy as f32 + 1.0);
            std::borrow::Cow::Owned(noisy_gray(&f.frame.gray, seed ^ 0x6EA7, sigma))
        } else {
            std::borrow::Cow::Borrowed(&f.frame.gray)
        };
        out.extend(depth_samples(f, &noisy, &gray, p));
    }
    for &g in &p.textureless_copies {
        let holed = textureless_holes(depth, &f.frame.gray, g, 3);
        out.extend(depth_samples(f, &holed, &f.frame.gray, p));
    }
    out
}

/// The samples of each frame ([`frame_samples`]), segmented as serving segments them: with
/// the split limit that the models trained on them will give the scene stage
/// ([`split_limit`], a second pass when the first finds examples; `p`'s own limit when it is
/// finite). One list per frame, in order.
pub fn samples_per_frame(
    frames: &[ShapeTrainFrame],
    p: &ShapeTrainParams,
) -> Vec<Vec<ShapeSample>> {
    let pass = |p: &ShapeTrainParams| -> Vec<Vec<ShapeSample>> {
        frames.iter().map(|f| frame_samples(f, p)).collect()
    };
    let first = pass(p);
    if p.scene.segments.split_above_m.is_finite() {
        return first;
    }
    let limit = split_limit(&first.concat(), p);
    if !limit.is_finite() {
        return first;
    }
    let mut q = p.clone();
    q.scene.segments.split_above_m = limit;
    pass(&q)
}

/// A standard normal draw (Box–Muller).
fn gaussian(rng: &mut SplitMix) -> f32 {
    let (u1, u2) = (rng.unit().max(1e-12), rng.unit());
    ((-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()) as f32
}

/// `gray` with Gaussian noise of σ = `sigma` grey levels on every pixel, clamped to
/// [0, 255], deterministic for a seed: a noisier camera's image (for `eval
/// --test-image-noise`).
pub fn noisy_gray(gray: &Gray, seed: u64, sigma: f32) -> Gray {
    let mut rng = SplitMix(seed);
    Gray {
        width: gray.width,
        height: gray.height,
        data: gray
            .data
            .iter()
            .map(|&g| (g + sigma * gaussian(&mut rng)).clamp(0.0, 255.0))
            .collect(),
    }
}

/// `depth` with Gaussian noise of σ = `k z²` on every valid value and holes with probability
/// `holes`, deterministic for a seed.
pub fn noisy_depth(depth: &Depth, seed: u64, k: f32, holes: f32) -> Depth {
    let mut rng = SplitMix(seed);
    let data = depth
        .data
        .iter()
        .map(|&z| {
            if z <= 0.0 {
                return z;
            }
            if (rng.unit() as f32) < holes {
                return 0.0;
            }
            (z + gaussian(&mut rng) * k * z * z).max(1e-3)
        })
        .collect();
    Depth {
        width: depth.width,
        height: depth.height,
        data,
    }
}

/// `depth` with the holes a stereo camera leaves where the image has no texture: every
/// pixel whose grey gradient (|∂x| + |∂y|, central differences, grey levels per pixel) stays
/// below `min_gradient` over the whole `(2·radius + 1)²` window around it gets no depth, as
/// block matching finds nothing to match there. A stand-in for a stereo sensor in
/// evaluation; `gray` must have `depth`'s size (else `depth` is returned unchanged).
pub fn textureless_holes(depth: &Depth, gray: &Gray, min_gradient: f32, radius: usize) -> Depth {
    let (w, h) = (depth.width, depth.height);
    if gray.width != w || gray.height != h || w == 0 || h == 0 {
        return depth.clone();
    }
    let g = |x: usize, y: usize| gray.data[y * w + x];
    let grad: Vec<f32> = (0..w * h)
        .map(|k| {
            let (x, y) = (k % w, k / w);
            let gx = g((x + 1).min(w - 1), y) - g(x.saturating_sub(1), y);
            let gy = g(x, (y + 1).min(h - 1)) - g(x, y.saturating_sub(1));
            0.5 * (gx.abs() + gy.abs())
        })
        .collect();
    // The window maximum, separably: along rows, then along columns.
    let rows: Vec<f32> = (0..w * h)
        .map(|k| {
            let (x, y) = (k % w, k / w);
            let (x0, x1) = (x.saturating_sub(radius), (x + radius).min(w - 1));
            grad[y * w + x0..=y * w + x1]
                .iter()
                .fold(0.0f32, |m, &v| m.max(v))
        })
        .collect();
    let data = (0..w * h)
        .map(|k| {
            let (x, y) = (k % w, k / w);
            let (y0, y1) = (y.saturating_sub(radius), (y + radius).min(h - 1));
            let m = (y0..=y1).fold(0.0f32, |m, yy| m.max(rows[yy * w + x]));
            if m < min_gradient {
                0.0
            } else {
                depth.data[k]
            }
        })
        .collect();
    Depth {
        width: w,
        height: h,
        data,
    }
}

fn depth_samples(
    f: &ShapeTrainFrame,
    depth: &Depth,
    gray: &Gray,
    p: &ShapeTrainParams,
) -> Vec<ShapeSample> {
    let scene = SceneGeometry::analyse_rgbd(
        Some(depth),
        Some(gray),
        f.frame.color.as_deref(),
        &f.frame.camera,
        f.floor,
        &p.scene,
    );
    scene
        .segments
        .iter()
        .filter_map(|s| {
            let plane = scene.planes.get(s.support)?.plane;
            let x = describe(depth, gray, &f.frame.camera, &plane, s, &scene.gaps)?;
            let best = f
                .objects
                .iter()
                .map(|(c, b)| (c, b.iou(&s.bbox)))
                .max_by(|a, b| a.1.total_cmp(&b.1));
            let class = best.filter(|b| b.1 >= p.pos_iou).map(|b| b.0.clone());
            if class.is_none() && f.ignore.iter().any(|b| b.iou(&s.bbox) >= p.pos_iou) {
                return None;
            }
            Some(ShapeSample {
                x,
                class,
                weight: 1.0,
            })
        })
        .collect()
}

/// What training saw.
#[derive(Clone, Debug, PartialEq, Default)]
pub struct ShapeReport {
    /// Samples (segments with a descriptor), before jitter.
    pub samples: usize,
    /// Examples per class.
    pub examples: BTreeMap<String, usize>,
    /// Stumps: shared ones, or with `per_class` the sum over the classes' classifiers.
    pub stumps: usize,
    /// Distinct features the stumps read.
    pub features: usize,
    /// Background samples (jittered copies included) the shared stage rejected.
    pub stage_rejected: usize,
    /// Examples (jittered copies included) the shared stage rejected.
    pub stage_lost: usize,
}

/// The bag sample `i` is left out of, of `bags` ([`ShapeTrainParams::bags`]): a fixed hash
/// of the index, so the bags are the same on every run.
fn bag_of(i: usize, bags: usize) -> usize {
    let h = (i as u64 ^ 0x5DEE_CE66_D1CE_4E5B).wrapping_mul(0x9E37_79B9_7F4A_7C15);
    ((h >> 32) % bags as u64) as usize
}

/// Train one model per class that has at least one example among `samples`, sorted by
/// class. Fails only when no class has an example or no sample is background.
pub fn train_shape(
    samples: &[ShapeSample],
    p: &ShapeTrainParams,
) -> Result<(Vec<ShapeModel>, ShapeReport), JointError> {
    let mut examples: BTreeMap<String, usize> = BTreeMap::new();
    for s in samples {
        if let Some(c) = &s.class {
            *examples.entry(c.clone()).or_default() += 1;
        }
    }
    let classes: Vec<String> = examples.keys().cloned().collect();
    if classes.is_empty() {
        return Err(JointError::NoPositive(0));
    }
    if samples.iter().all(|s| s.class.is_some()) {
        return Err(JointError::NoNegative);
    }
    let index = |c: &Option<String>| c.as_ref().and_then(|c| classes.iter().position(|k| k == c));
    let mut xs = Vec::new();
    let mut labels = Vec::new();
    let mut weights = Vec::new();
    for s in samples {
        xs.push(s.x.to_vec());
        labels.push(index(&s.class));
        weights.push(s.weight);
        if p.sized && s.class.is_some() {
            for &k in &p.scale_jitter {
                let mut x = s.x;
                for &f in &SIZE_FEATURES {
                    x[f] *= k;
                }
                xs.push(x.to_vec());
                labels.push(index(&s.class));
                weights.push(p.jitter_weight * s.weight);
            }
        }
    }
    let allowed: Vec<bool> = (0..N_SHAPE)
        .map(|f| {
            f < p.features
                && (p.sized || !SIZE_FEATURES.contains(&f))
                && (p.texture || !TEXTURE_FEATURES.contains(&f))
                && (p.valid_fraction || f != VALID_FRACTION)
                && (p.box_aspect || f != BOX_ASPECT)
        })
        .collect();
    // The shared first stage, then the class classifier on what it passes.
    let stage = train_stage(&xs, &labels, &weights, &allowed, p)?;
    let (mut stage_rejected, mut stage_lost) = (0, 0);
    if let Some(st) = &stage {
        let pass: Vec<bool> = xs.iter().map(|x| st.passes(x)).collect();
        for (l, &ok) in labels.iter().zip(&pass) {
            match (l, ok) {
                (None, false) => stage_rejected += 1,
                (Some(_), false) => stage_lost += 1,
                _ => {}
            }
        }
        // The classes' stumps learn from what the stage passes, as long as some background
        // is left to learn from (a stage that rejects all of it leaves the classes only each
        // other).
        if labels.iter().zip(&pass).any(|(l, &ok)| l.is_none() && ok) {
            let idx: Vec<usize> = (0..xs.len()).filter(|&i| pass[i]).collect();
            xs = idx.iter().map(|&i| std::mem::take(&mut xs[i])).collect();
            labels = idx.iter().map(|&i| labels[i]).collect();
            weights = idx.iter().map(|&i| weights[i]).collect();
        }
    }
    // The shared classifier, or one per class (each its class against all other samples);
    // `views[c]` is class c's view.
    let (views, stumps, mut features) = if p.per_class {
        let mut views = Vec::new();
        let (mut stumps, mut features) = (0, Vec::new());
        for ci in 0..classes.len() {
            let own: Vec<Option<usize>> = labels
                .iter()
                .map(|l| (*l == Some(ci)).then_some(0))
                .collect();
            let m = train_joint(&xs, &own, &weights, 1, &allowed, &p.joint)?;
            stumps += m.stumps.len();
            features.extend(m.stumps.iter().map(|s| s.feature));
            views.push(m.class_stumps(0));
        }
        (views, stumps, features)
    } else {
        let bags = p.bags.max(1);
        let mut views = vec![
            ClassStumps {
                bias: 0.0,
                stumps: Vec::new()
            };
            classes.len()
        ];
        let (mut stumps, mut features) = (0, Vec::new());
        let k = 1.0 / bags as f32;
        for b in 0..bags {
            let joint = if bags == 1 {
                train_joint(&xs, &labels, &weights, classes.len(), &allowed, &p.joint)?
            } else {
                let idx: Vec<usize> = (0..xs.len()).filter(|&i| bag_of(i, bags) != b).collect();
                let bx: Vec<Vec<f32>> = idx.iter().map(|&i| xs[i].clone()).collect();
                let bl: Vec<Option<usize>> = idx.iter().map(|&i| labels[i]).collect();
                let bw: Vec<f32> = idx.iter().map(|&i| weights[i]).collect();
                match train_joint(&bx, &bl, &bw, classes.len(), &allowed, &p.joint) {
                    // A bag that lost every example of a class learns from all samples.
                    Err(JointError::NoPositive(_)) => {
                        train_joint(&xs, &labels, &weights, classes.len(), &allowed, &p.joint)?
                    }
                    r => r?,
                }
            };
            for (ci, view) in views.iter_mut().enumerate() {
                let v = joint.class_stumps(ci);
                view.bias += k * v.bias;
                view.stumps.extend(v.stumps.iter().map(|s| RegressionStump {
                    above: k * s.above,
                    below: k * s.below,
                    ..*s
                }));
            }
            stumps += joint.stumps.len();
            features.extend(joint.stumps.iter().map(|s| s.feature));
        }
        (views, stumps, features)
    };
    features.sort_unstable();
    features.dedup();
    let models = classes
        .iter()
        .enumerate()
        .map(|(ci, class)| {
            let pos = samples
                .iter()
                .filter(|s| s.class.as_deref() == Some(class))
                .map(|s| (s.x[LARGEST], s.weight));
            ShapeModel {
                class: class.clone(),
                stumps: views[ci].clone(),
                size: Some(
                    p.given_size_priors
                        .get(class)
                        .copied()
                        .unwrap_or_else(|| weighted_size_prior(pos, p.category_spread)),
                ),
                sized: p.sized,
                size_floor: p.prior_floor,
                stage: stage.clone(),
            }
        })
        .collect();
    Ok((
        models,
        ShapeReport {
            samples: samples.len(),
            examples,
            stumps,
            features: features.len(),
            stage_rejected,
            stage_lost,
        },
    ))
}

/// The shared object-vs-background stage of `p` (none when `p.stage_rounds` is 0): GentleBoost
/// on every class's examples pooled against the background, with the threshold that keeps
/// `p.stage_keep` of the examples ([`keep_threshold`]).
fn train_stage(
    xs: &[Vec<f32>],
    labels: &[Option<usize>],
    weights: &[f32],
    allowed: &[bool],
    p: &ShapeTrainParams,
) -> Result<Option<ObjectStage>, JointError> {
    if p.stage_rounds == 0 {
        return Ok(None);
    }
    let any: Vec<Option<usize>> = labels.iter().map(|l| l.map(|_| 0)).collect();
    let params = JointParams {
        rounds: p.stage_rounds,
        ..p.joint
    };
    let stumps = train_joint(xs, &any, weights, 1, allowed, &params)?.class_stumps(0);
    let pos: Vec<f32> = xs
        .iter()
        .zip(labels)
        .filter(|(_, l)| l.is_some())
        .map(|(x, _)| stumps.score(x))
        .collect();
    let threshold = keep_threshold(pos, p.stage_keep);
    Ok(Some(ObjectStage { stumps, threshold }))
}

/// The largest threshold `t` among `scores` such that at least `keep` of them are `≥ t`
/// (−∞ when there are none).
pub fn keep_threshold(mut scores: Vec<f32>, keep: f32) -> f32 {
    if scores.is_empty() {
        return f32::NEG_INFINITY;
    }
    scores.sort_by(|a, b| b.total_cmp(a));
    let n = scores.len();
    // The k highest scores are ≥ scores[k − 1]; the fewest k with k ≥ keep·n.
    let k = ((keep.clamp(0.0, 1.0) as f64 * n as f64).ceil() as usize).clamp(1, n);
    scores[k - 1]
}

/// The split limit that serving derives from a set of shape models
/// (`detect::scene_params`: the largest μ + 3σ of their size priors, metres), for the models
/// that `samples` would train: the same [`size_prior`] of every class's examples. Infinite
/// without examples. Training segments its frames again with this limit, so that the split
/// halves serving offers are samples too.
pub fn split_limit(samples: &[ShapeSample], p: &ShapeTrainParams) -> f32 {
    let mut by_class: BTreeMap<&str, Vec<f32>> = BTreeMap::new();
    for s in samples {
        if let Some(c) = s.class.as_deref() {
            by_class.entry(c).or_default().push(s.x[LARGEST]);
        }
    }
    if by_class.is_empty() {
        return f32::INFINITY;
    }
    by_class
        .values()
        .map(|v| {
            let g = size_prior(v.iter().copied(), p.category_spread);
            g.mu + 3.0 * g.sigma
        })
        .fold(0.0f32, f32::max)
}

/// The size prior of every class among `samples` from its examples' largest dimension, not
/// widened ([`size_prior`] with a category spread of 0): for procedural segments, whose sizes
/// are drawn from each category's range, the spread is the category's own.
pub fn category_size_priors(samples: &[ShapeSample]) -> BTreeMap<String, Gaussian> {
    let mut by_class: BTreeMap<String, Vec<f32>> = BTreeMap::new();
    for s in samples {
        if let Some(c) = &s.class {
            by_class.entry(c.clone()).or_default().push(s.x[LARGEST]);
        }
    }
    by_class
        .into_iter()
        .map(|(c, v)| (c, size_prior(v.into_iter(), 0.0)))
        .collect()
}

/// A Gaussian on sizes `v`: their mean, and their spread widened in quadrature by
/// `spread × mean`, at least [`MIN_SIGMA_M`].
pub fn size_prior(v: impl Iterator<Item = f32>, spread: f32) -> Gaussian {
    weighted_size_prior(v.map(|x| (x, 1.0)), spread)
}

/// [`size_prior`] on sizes with weights `(size, weight)`: their weighted mean and spread.
pub fn weighted_size_prior(v: impl Iterator<Item = (f32, f32)>, spread: f32) -> Gaussian {
    let v: Vec<(f32, f32)> = v.filter(|&(_, w)| w > 0.0).collect();
    let n = v.iter().map(|&(_, w)| w).sum::<f32>();
    let n = if n > 0.0 { n } else { 1.0 };
    let mu = v.iter().map(|&(x, w)| w * x).sum::<f32>() / n;
    let var = v.iter().map(|&(x, w)| w * (x - mu) * (x - mu)).sum::<f32>() / n;
    Gaussian {
        mu,
        sigma: (var + (spread * mu).powi(2)).sqrt().max(MIN_SIGMA_M),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(48))]
        /// Against the definition, pixel by pixel: a pixel keeps its depth iff some pixel of
        /// its clipped window has a gradient of at least the threshold.
        #[test]
        fn textureless_holes_match_the_windowed_definition(
            w in 1usize..14,
            h in 1usize..11,
            seed in any::<u64>(),
            t in 0.0f32..40.0,
            radius in 0usize..4,
        ) {
            let mut rng = SplitMix(seed);
            // Flat patches with a few steps, so that both outcomes occur.
            let gray = Gray {
                width: w,
                height: h,
                data: (0..w * h)
                    .map(|_| if rng.unit() < 0.15 { 100.0 * rng.unit() as f32 } else { 50.0 })
                    .collect(),
            };
            let depth = Depth {
                width: w,
                height: h,
                data: (0..w * h).map(|k| 1.0 + k as f32 * 0.01).collect(),
            };
            let out = textureless_holes(&depth, &gray, t, radius);
            let g = |x: i64, y: i64| {
                let (x, y) = (x.clamp(0, w as i64 - 1), y.clamp(0, h as i64 - 1));
                gray.data[y as usize * w + x as usize]
            };
            for y in 0..h as i64 {
                for x in 0..w as i64 {
                    let mut textured = false;
                    for yy in (y - radius as i64).max(0)..=(y + radius as i64).min(h as i64 - 1) {
                        for xx in (x - radius as i64).max(0)..=(x + radius as i64).min(w as i64 - 1) {
                            let gx = g(xx + 1, yy) - g(xx - 1, yy);
                            let gy = g(xx, yy + 1) - g(xx, yy - 1);
                            textured |= 0.5 * (gx.abs() + gy.abs()) >= t;
                        }
                    }
                    let k = y as usize * w + x as usize;
                    let want = if textured { depth.data[k] } else { 0.0 };
                    prop_assert_eq!(out.data[k], want, "pixel ({}, {})", x, y);
                }
            }
        }
    }

    #[test]
    fn noisy_depth_is_deterministic_with_the_asked_noise_and_holes() {
        let depth = Depth {
            width: 200,
            height: 100,
            data: (0..20_000)
                .map(|i| if i % 10 == 0 { 0.0 } else { 1.0 })
                .collect(),
        };
        let a = noisy_depth(&depth, 7, 0.003, 0.05);
        assert_eq!(a, noisy_depth(&depth, 7, 0.003, 0.05));
        assert_ne!(a, noisy_depth(&depth, 8, 0.003, 0.05));
        // Missing stays missing; about 5 % of the valid values become holes.
        let valid: Vec<(f32, f32)> = depth
            .data
            .iter()
            .zip(&a.data)
            .filter(|p| *p.0 > 0.0)
            .map(|(&z, &n)| (z, n))
            .collect();
        assert!(depth
            .data
            .iter()
            .zip(&a.data)
            .all(|(&z, &n)| z > 0.0 || n == 0.0));
        let holes = valid.iter().filter(|p| p.1 == 0.0).count() as f32 / valid.len() as f32;
        assert!((holes - 0.05).abs() < 0.01, "{holes}");
        // The rest has σ ≈ k z² = 3 mm at 1 m.
        let d: Vec<f32> = valid
            .iter()
            .filter(|p| p.1 > 0.0)
            .map(|p| p.1 - p.0)
            .collect();
        let mean = d.iter().sum::<f32>() / d.len() as f32;
        let sd = (d.iter().map(|x| (x - mean) * (x - mean)).sum::<f32>() / d.len() as f32).sqrt();
        assert!(
            mean.abs() < 2e-4 && (sd - 0.003).abs() < 2e-4,
            "mean {mean} sd {sd}"
        );
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(64))]
        /// Against counting: at least `keep` of the scores are ≥ the threshold, and no larger
        /// score would do.
        #[test]
        fn keep_threshold_keeps_the_asked_fraction(
            scores in proptest::collection::vec(-5.0f32..5.0, 1..40),
            keep in 0.01f32..1.0,
        ) {
            let t = keep_threshold(scores.clone(), keep);
            let kept = |t: f32| scores.iter().filter(|&&s| s >= t).count() as f64;
            let need = keep as f64 * scores.len() as f64;
            prop_assert!(kept(t) >= need - 1e-9, "{} of {} kept at {}", kept(t), scores.len(), t);
            for &s in scores.iter().filter(|&&s| s > t) {
                prop_assert!(kept(s) < need - 1e-9, "{} would keep enough too", s);
            }
        }
    }

    /// `n` samples of random values in [0, 1), every third a mug, a box or background, with
    /// value 6 raised by `shift` for an object and value 7 for a mug.
    fn mugs_and_boxes(seed: u64, n: usize, shift: f32) -> Vec<ShapeSample> {
        let mut rng = SplitMix(seed);
        (0..n)
            .map(|i| {
                let mut x = [0f32; N_SHAPE];
                for v in x.iter_mut() {
                    *v = rng.unit() as f32;
                }
                let class = match i % 3 {
                    0 => Some("mug"),
                    1 => Some("box"),
                    _ => None,
                };
                x[6] += if class.is_some() { shift } else { 0.0 };
                x[7] += if class == Some("mug") { shift } else { 0.0 };
                ShapeSample {
                    x,
                    class: class.map(String::from),
                    weight: 1.0,
                }
            })
            .collect()
    }

    /// With `bags = 3` each class's score is the mean of three classifiers, each trained by
    /// [`train_joint`] on the samples whose index a plain modulo-free oracle assigns to the
    /// other bags; `bags = 1` is the single classifier on everything.
    #[test]
    fn bagged_scores_are_the_mean_of_the_bags_classifiers() {
        let samples = mugs_and_boxes(11, 150, 0.6);
        let base = ShapeTrainParams {
            joint: JointParams {
                rounds: 12,
                ..JointParams::default()
            },
            ..ShapeTrainParams::default()
        };
        let (single, rep1) = train_shape(&samples, &base).unwrap();
        assert_eq!(rep1.stumps, 12);
        let (bagged, rep) = train_shape(
            &samples,
            &ShapeTrainParams {
                bags: 3,
                ..base.clone()
            },
        )
        .unwrap();
        assert_eq!(rep.stumps, 36);
        // The oracle: classes sorted (box, mug); labels and weights as train_shape makes them.
        let classes = ["box", "mug"];
        let label = |s: &ShapeSample| {
            s.class
                .as_deref()
                .and_then(|c| classes.iter().position(|k| *k == c))
        };
        let allowed: Vec<bool> = (0..N_SHAPE)
            .map(|f| {
                !SIZE_FEATURES.contains(&f)
                    && !TEXTURE_FEATURES.contains(&f)
                    && f != VALID_FRACTION
                    && f != BOX_ASPECT
            })
            .collect();
        let mut bag_models = Vec::new();
        for b in 0..3 {
            let mut xs = Vec::new();
            let mut ls = Vec::new();
            for (i, s) in samples.iter().enumerate() {
                let h =
                    (i as u64 ^ 0x5DEE_CE66_D1CE_4E5B).wrapping_mul(0x9E37_79B9_7F4A_7C15) >> 32;
                if h - (h / 3) * 3 != b {
                    xs.push(s.x.to_vec());
                    ls.push(label(s));
                }
            }
            let w = vec![1.0; xs.len()];
            bag_models.push(train_joint(&xs, &ls, &w, 2, &allowed, &base.joint).unwrap());
        }
        for s in &samples {
            for (ci, class) in classes.iter().enumerate() {
                let m = bagged.iter().find(|m| m.class == *class).unwrap();
                let mean = bag_models
                    .iter()
                    .map(|j| j.class_stumps(ci).score(&s.x))
                    .sum::<f32>()
                    / 3.0;
                let got = m.stumps.score(&s.x);
                assert!((got - mean).abs() < 1e-4, "{class}: {got} against {mean}");
            }
        }
        // The bags differ: the bagged model is not the single one scaled.
        assert_ne!(bagged[0].stumps, single[0].stumps);
    }

    /// Samples where one value separates objects of two classes from the background: the
    /// shared stage learns it, rejects the background and keeps the examples, and the class
    /// stumps are trained on what it passes.
    #[test]
    fn the_shared_stage_rejects_the_background_and_keeps_the_examples() {
        let mut rng = SplitMix(3);
        let mut samples = Vec::new();
        for i in 0..200 {
            let mut x = [0f32; N_SHAPE];
            for v in x.iter_mut() {
                *v = rng.unit() as f32;
            }
            let class = match i % 4 {
                0 => Some("mug"),
                1 => Some("box"),
                _ => None,
            };
            // Feature 6 (scale-free) says object or not; feature 7 which class.
            x[6] = if class.is_some() { 1.0 } else { 0.0 } + 0.3 * rng.unit() as f32;
            x[7] = if class == Some("mug") { 1.0 } else { 0.0 } + 0.3 * rng.unit() as f32;
            samples.push(ShapeSample {
                x,
                class: class.map(String::from),
                weight: 1.0,
            });
        }
        let p = ShapeTrainParams {
            stage_rounds: 4,
            stage_keep: 0.99,
            ..ShapeTrainParams::default()
        };
        let (models, rep) = train_shape(&samples, &p).unwrap();
        let stage = models[0].stage.clone().unwrap();
        assert!(models.iter().all(|m| m.stage.as_ref() == Some(&stage)));
        let (objects, background): (Vec<&ShapeSample>, Vec<&ShapeSample>) =
            samples.iter().partition(|s| s.class.is_some());
        let passed = |v: &[&ShapeSample]| v.iter().filter(|s| stage.passes(&s.x)).count();
        assert!(passed(&objects) as f32 >= 0.99 * objects.len() as f32);
        // (Thresholds are quantile midpoints, so a few background values near the gap pass.)
        assert!(passed(&background) <= background.len() / 10, "{stage:?}");
        assert_eq!(rep.stage_rejected, background.len() - passed(&background));
        assert_eq!(rep.stage_lost, objects.len() - passed(&objects));
        // Without the stage: none, and nothing rejected.
        let (plain, rep) = train_shape(&samples, &ShapeTrainParams::default()).unwrap();
        assert!(plain[0].stage.is_none());
        assert_eq!((rep.stage_rejected, rep.stage_lost), (0, 0));
    }

    /// Samples that only the grey texture, the valid-depth fraction or the box aspect tells
    /// apart: each read when allowed, never when not.
    #[test]
    fn without_texture_valid_fraction_or_box_aspect_no_stump_reads_them() {
        let mut rng = SplitMix(9);
        let samples: Vec<ShapeSample> = (0..120)
            .map(|i| {
                let mut x = [0f32; N_SHAPE];
                for v in x.iter_mut() {
                    *v = rng.unit() as f32;
                }
                let class = (i % 2 == 0).then(|| "tin".to_string());
                let v = if class.is_some() { 2.0 } else { 0.0 };
                x[TEXTURE_FEATURES[0]] = v;
                x[VALID_FRACTION] = v;
                x[BOX_ASPECT] = v;
                ShapeSample {
                    x,
                    class,
                    weight: 1.0,
                }
            })
            .collect();
        let reads = |texture: bool, valid_fraction: bool, box_aspect: bool| {
            let p = ShapeTrainParams {
                texture,
                valid_fraction,
                box_aspect,
                ..ShapeTrainParams::default()
            };
            let (models, _) = train_shape(&samples, &p).unwrap();
            let f = models[0].stumps.features();
            (
                f.iter().any(|f| TEXTURE_FEATURES.contains(f)),
                f.contains(&VALID_FRACTION),
                f.contains(&BOX_ASPECT),
            )
        };
        assert_eq!(reads(true, false, false), (true, false, false));
        assert_eq!(reads(false, true, false), (false, true, false));
        assert_eq!(reads(false, false, true), (false, false, true));
        assert_eq!(reads(false, false, false), (false, false, false));
    }

    #[test]
    fn noisy_gray_has_the_asked_noise_within_the_grey_range() {
        let gray = Gray {
            width: 100,
            height: 100,
            data: (0..10_000)
                .map(|i| if i < 100 { 0.0 } else { 128.0 })
                .collect(),
        };
        let a = noisy_gray(&gray, 5, 4.0);
        assert_eq!(a, noisy_gray(&gray, 5, 4.0));
        assert!(a.data.iter().all(|g| (0.0..=255.0).contains(g)));
        let d: Vec<f32> = a.data[100..].iter().map(|g| g - 128.0).collect();
        let mean = d.iter().sum::<f32>() / d.len() as f32;
        let sd = (d.iter().map(|x| (x - mean) * (x - mean)).sum::<f32>() / d.len() as f32).sqrt();
        assert!(
            mean.abs() < 0.15 && (sd - 4.0).abs() < 0.15,
            "mean {mean} sd {sd}"
        );
        // Black pixels only get brighter.
        assert!(a.data[..100].iter().all(|&g| g >= 0.0) && a.data[..100].iter().any(|&g| g > 0.0));
    }

    /// A sample of weight 2 trains the same classifier, and the same size prior, as the
    /// sample twice (the oracle), and not the classifier of the samples unweighted.
    #[test]
    fn a_sample_of_weight_two_counts_as_two_samples() {
        let mut samples = mugs_and_boxes(5, 90, 0.5);
        let mut rng = SplitMix(6);
        for s in &mut samples {
            s.x[LARGEST] = 0.05 + 0.1 * rng.unit() as f32;
        }
        let p = ShapeTrainParams {
            joint: JointParams {
                rounds: 10,
                ..JointParams::default()
            },
            ..ShapeTrainParams::default()
        };
        // Every fourth sample doubled, against weighted 2.
        let mut doubled = samples.clone();
        let mut weighted = samples.clone();
        for i in (0..samples.len()).step_by(4) {
            doubled.push(samples[i].clone());
            weighted[i].weight = 2.0;
        }
        let (a, _) = train_shape(&doubled, &p).unwrap();
        let (b, _) = train_shape(&weighted, &p).unwrap();
        let (c, _) = train_shape(&samples, &p).unwrap();
        for ((ma, mb), mc) in a.iter().zip(&b).zip(&c) {
            assert_eq!(ma.class, mb.class);
            let (ga, gb) = (ma.size.unwrap(), mb.size.unwrap());
            assert!((ga.mu - gb.mu).abs() < 1e-6 && (ga.sigma - gb.sigma).abs() < 1e-6);
            let mut differs = false;
            for s in &samples {
                let (sa, sb) = (ma.stumps.score(&s.x), mb.stumps.score(&s.x));
                assert!((sa - sb).abs() < 1e-4, "{}: {sa} against {sb}", ma.class);
                differs |= (sa - mc.stumps.score(&s.x)).abs() > 1e-4;
            }
            assert!(differs, "{}: the weights changed nothing", ma.class);
        }
    }

    #[test]
    fn one_instance_gets_the_category_spread() {
        let g = size_prior([0.10f32, 0.10, 0.10].into_iter(), 0.3);
        assert!((g.mu - 0.10).abs() < 1e-6);
        assert!((g.sigma - 0.03).abs() < 1e-6);
        let g = size_prior([0.08f32, 0.12].into_iter(), 0.0);
        assert!((g.sigma - 0.02).abs() < 1e-6);
        assert_eq!(size_prior([0.01f32].into_iter(), 0.3).sigma, MIN_SIGMA_M);
    }

    /// Weighted sizes against the same sizes repeated; weight 0 leaves a size out.
    #[test]
    fn weighted_size_prior_counts_weights_as_repeats() {
        let g = weighted_size_prior([(0.08f32, 3.0), (0.12, 1.0), (0.5, 0.0)].into_iter(), 0.1);
        let h = size_prior([0.08f32, 0.08, 0.08, 0.12].into_iter(), 0.1);
        assert!((g.mu - h.mu).abs() < 1e-6 && (g.sigma - h.sigma).abs() < 1e-6);
        assert!((g.mu - 0.09).abs() < 1e-6);
    }

    /// A class whose prior is given gets it; a class without one (a taught class: no
    /// procedural model) gets the prior of its own examples, widened as usual.
    #[test]
    fn given_priors_replace_the_instances_and_the_rest_keep_theirs() {
        let sample = |class: Option<&str>, largest: f32, v: f32| {
            let mut x = [0.0f32; N_SHAPE];
            x[LARGEST] = largest;
            x[6] = v;
            ShapeSample {
                x,
                class: class.map(String::from),
                weight: 1.0,
            }
        };
        // The procedural mugs span 8–12 cm; the real one is 14 cm.
        let procedural: Vec<ShapeSample> = [0.08f32, 0.10, 0.12]
            .iter()
            .map(|&l| sample(Some("mug"), l, 1.0))
            .collect();
        let cat = category_size_priors(&procedural);
        assert_eq!(cat.len(), 1);
        let g = cat["mug"];
        assert!((g.mu - 0.10).abs() < 1e-6, "{g:?}");
        // Not widened: the population σ of 8, 10 and 12 cm.
        assert!((g.sigma - (0.0008f32 / 3.0).sqrt()).abs() < 1e-5, "{g:?}");
        let mut samples = vec![
            sample(Some("mug"), 0.14, 1.0),
            sample(Some("cap"), 0.05, 2.0),
        ];
        samples.extend((0..6).map(|i| sample(None, 0.1, -1.0 - i as f32)));
        let p = ShapeTrainParams {
            given_size_priors: cat.clone(),
            ..ShapeTrainParams::default()
        };
        let (models, _) = train_shape(&samples, &p).unwrap();
        let of = |c: &str| models.iter().find(|m| m.class == c).unwrap().size.unwrap();
        assert_eq!(of("mug"), g);
        assert_eq!(
            of("cap"),
            size_prior([0.05f32].into_iter(), p.category_spread)
        );
        // Without given priors, the mug's prior is its one instance's.
        let (plain, _) = train_shape(&samples, &ShapeTrainParams::default()).unwrap();
        let mug = plain
            .iter()
            .find(|m| m.class == "mug")
            .unwrap()
            .size
            .unwrap();
        assert!((mug.mu - 0.14).abs() < 1e-6);
    }
}
