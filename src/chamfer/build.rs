//! Building chamfer models from annotated frames (a [`TrainingSet`]): template views from the instance
//! masks, the class's size prior from the boxes' metric sizes, and the logistic calibration
//! from the detector's own windows. Used by `build-models`, `calibrate` and `eval --folds`.

use super::calibrate::fit_logistic_balanced;
use super::search::{chamfer_search, INNER_GAMMA};
use super::template::extract_template;
use super::{ChamferModel, ChamferParams, Logistic, Template};
use crate::geometry::BBox;
use crate::prior::{SizeDimension, SizePrior};
use crate::raster::integral::DepthIntegrals;
use crate::raster::Frame;
use crate::window::{nms, FrameFeatures, SearchParams};

/// Settings of the model build.
#[derive(Clone, Debug)]
pub struct BuildOptions {
    /// Views per class (each also mirrored).
    pub views: usize,
    /// σ_s is at least this fraction of μ_s: the spread of the *class*, not of the one
    /// instance a small dataset holds (DESIGN.md: a 2 mm σ for mugs removes every other mug).
    pub sigma_floor_frac: f32,
    /// Edgels kept per stored template.
    pub max_edgels: usize,
    /// Score / search settings written into every model.
    pub params: ChamferParams,
    /// Hard negative windows per training frame for calibration.
    pub negatives_per_frame: usize,
    /// Strength of the pull of each class's calibration toward the pooled fit.
    pub calib_penalty: f64,
}

impl Default for BuildOptions {
    fn default() -> Self {
        BuildOptions {
            views: 4,
            sigma_floor_frac: 0.25,
            max_edgels: 240,
            params: ChamferParams::default(),
            negatives_per_frame: 20,
            calib_penalty: 20.0,
        }
    }
}

/// One annotated object of a training frame.
#[derive(Clone, Debug)]
pub struct TrainObject {
    /// Class name.
    pub class: String,
    /// Box, pixels.
    pub bbox: BBox,
    /// Doubtful box: not used for templates, priors or calibration.
    pub suspect: bool,
    /// Pieces the object is split into by occlusion (1 = whole).
    pub n_parts: u32,
    /// The object's pixels (full-frame binary mask, row-major), if known.
    pub mask: Option<Vec<u8>>,
}

/// One training frame: the observation and its objects.
#[derive(Clone, Debug)]
pub struct TrainFrame {
    /// Identifier (dataset image id).
    pub id: u64,
    /// Name, for template ids.
    pub name: String,
    /// The frame.
    pub frame: Frame,
    /// Its annotated objects.
    pub objects: Vec<TrainObject>,
}

/// Frames to build models from, decoded and in memory (the CLI reads them from a dataset).
#[derive(Clone, Debug, Default)]
pub struct TrainingSet {
    /// Frames.
    pub frames: Vec<TrainFrame>,
}

impl TrainingSet {
    /// Classes with at least one non-suspect box among the frames with ids in `ids`, sorted.
    pub fn classes_in(&self, ids: &[u64]) -> Vec<String> {
        let mut out: Vec<String> = self
            .frames
            .iter()
            .filter(|f| ids.contains(&f.id))
            .flat_map(|f| f.objects.iter())
            .filter(|o| !o.suspect)
            .map(|o| o.class.clone())
            .collect();
        out.sort();
        out.dedup();
        out
    }

    fn select<'a>(&'a self, ids: &'a [u64]) -> impl Iterator<Item = &'a TrainFrame> + 'a {
        self.frames.iter().filter(move |f| ids.contains(&f.id))
    }
}

/// Metric size (height, width) in metres of a box from the mean valid depth of its inner box,
/// the same `f_θ` the detector computes; `None` without enough depth.
pub fn metric_size(frame: &Frame, di: &DepthIntegrals, b: &BBox) -> Option<(f32, f32)> {
    let (x0, y0, x1, y1) = b
        .shrink(INNER_GAMMA)
        .clamp_to_pixels(frame.gray.width, frame.gray.height);
    let s = di.stats(x0, y0, x1, y1);
    if s.count < 16.0 || s.count < 0.1 * s.area {
        return None;
    }
    let z = s.mean as f32;
    Some((
        z * b.height() / frame.camera.fy,
        z * b.width() / frame.camera.fx,
    ))
}

/// Templates and size prior for `class` from the frames `train` (no calibration yet).
pub fn templates_and_prior(
    data: &TrainingSet,
    train: &[u64],
    class: &str,
    o: &BuildOptions,
) -> Result<(Vec<Template>, SizePrior), BuildError> {
    let mut cands: Vec<(bool, Template)> = Vec::new();
    let mut heights = Vec::new();
    for tf in data.select(train) {
        let frame = &tf.frame;
        let objs: Vec<&TrainObject> = tf
            .objects
            .iter()
            .filter(|a| a.class == class && !a.suspect)
            .collect();
        if objs.is_empty() {
            continue;
        }
        if let Some(d) = &frame.depth {
            let di = DepthIntegrals::new(d);
            for a in &objs {
                if let Some((h, _)) = metric_size(frame, &di, &a.bbox) {
                    heights.push(h);
                }
            }
        }
        for (k, a) in objs.iter().enumerate() {
            let Some(m) = &a.mask else { continue };
            let id = format!("{}_{k}", tf.name);
            if let Ok(t) =
                extract_template(&id, frame.gray.width, frame.gray.height, m, o.max_edgels)
            {
                cands.push((a.n_parts <= 1, t));
            }
        }
    }
    if cands.is_empty() {
        return Err(BuildError::NoMask {
            class: class.to_string(),
        });
    }
    // Prefer unoccluded (single-part) instances; then pick views spread over aspect ratio.
    let whole: Vec<Template> = cands.iter().filter(|c| c.0).map(|c| c.1.clone()).collect();
    let mut pool = if whole.is_empty() {
        cands.into_iter().map(|c| c.1).collect()
    } else {
        whole
    };
    pool.sort_by(|a, b| a.aspect.total_cmp(&b.aspect).then(a.id.cmp(&b.id)));
    let k = o.views.min(pool.len()).max(1);
    let mut views = Vec::new();
    for i in 0..k {
        let idx = ((i as f32 + 0.5) * pool.len() as f32 / k as f32) as usize;
        let mut t = pool[idx.min(pool.len() - 1)].clone();
        t.id = format!("view{i}_{}", t.id);
        views.push(t);
    }
    let mut templates = Vec::new();
    for t in views {
        templates.push(t.mirror());
        templates.push(t);
    }
    let prior =
        fit_size_prior(&heights, o.sigma_floor_frac).ok_or_else(|| BuildError::NoDepth {
            class: class.to_string(),
        })?;
    Ok((templates, prior))
}

/// Gaussian on real height from measured heights, with σ floored at `floor_frac · μ`.
pub fn fit_size_prior(heights: &[f32], floor_frac: f32) -> Option<SizePrior> {
    if heights.is_empty() {
        return None;
    }
    let n = heights.len() as f32;
    let mu = heights.iter().sum::<f32>() / n;
    let var = heights.iter().map(|h| (h - mu).powi(2)).sum::<f32>() / (n - 1.0).max(1.0);
    Some(SizePrior {
        dimension: SizeDimension::Height,
        mu_m: mu,
        sigma_m: var.sqrt().max(floor_frac * mu),
    })
}

/// Calibration windows are collected only up to this oriented chamfer distance (in `[0, 1]`;
/// a window this far from every template is background whatever the calibration).
pub const CALIBRATION_MAX_DISTANCE: f32 = 0.5;

/// Calibration samples `(distance, is_object)` for one model on the frames `train`: the
/// detector's own windows (appearance only), after NMS. Each ground-truth box contributes its
/// best window with IoU ≥ 0.5; the `negatives_per_frame` best windows overlapping no box of
/// the class (IoU < 0.3) are negatives.
pub fn calibration_samples(
    data: &TrainingSet,
    train: &[u64],
    model: &ChamferModel,
    negatives_per_frame: usize,
) -> Vec<(f32, bool)> {
    let mut m = model.clone();
    m.logistic = Logistic::default();
    // Windows farther than this distance are never among a frame's best: skip them early.
    let params = SearchParams {
        min_score: m.logistic.prob(CALIBRATION_MAX_DISTANCE),
        use_prior: false,
        ..SearchParams::default()
    };
    let mut out = Vec::new();
    for tf in data.select(train) {
        let feats = FrameFeatures::new(&tf.frame);
        let Ok((cands, _)) = chamfer_search(&m, &feats, &params) else {
            continue;
        };
        let kept = nms::per_class_nms(cands, |_| 0u8, |c| (c.bbox, -c.distance), 0.5, 2000);
        let gts: Vec<BBox> = tf
            .objects
            .iter()
            .filter(|g| g.class == m.class && !g.suspect)
            .map(|g| g.bbox)
            .collect();
        let mut matched = vec![false; gts.len()];
        let mut negs = 0;
        for c in &kept {
            let (best, iou) = gts
                .iter()
                .enumerate()
                .map(|(i, g)| (i, g.iou(&c.bbox)))
                .fold((usize::MAX, 0.0f32), |a, b| if b.1 > a.1 { b } else { a });
            if iou >= 0.5 {
                if !matched[best] {
                    matched[best] = true;
                    out.push((c.distance, true));
                }
            } else if iou < 0.3 && negs < negatives_per_frame {
                negs += 1;
                out.push((c.distance, false));
            }
        }
    }
    out
}

/// Balanced logistic fits for several classes' samples: the pooled fit, and each class's fit
/// pulled toward it with strength `penalty`. A class whose fit fails, or comes out with a
/// slope of the wrong sign (probability rising with distance), gets the pooled fit.
pub fn fit_calibrations(per_class: &[Vec<(f32, bool)>], penalty: f64) -> (Logistic, Vec<Logistic>) {
    let all: Vec<(f32, bool)> = per_class.iter().flatten().copied().collect();
    let pooled = fit_logistic_balanced(&all, Some((1.0, Logistic::default()))).unwrap_or_default();
    let fits = per_class
        .iter()
        .map(
            |s| match fit_logistic_balanced(s, Some((penalty, pooled))) {
                Ok(l) if l.alpha1 < 0.0 => l,
                _ => pooled,
            },
        )
        .collect();
    (pooled, fits)
}

/// Build calibrated chamfer models for `classes` from the frames `train`. Per-class fits are
/// pulled toward the fit pooled over all classes (few positives per class otherwise give flat
/// or wrongly signed slopes).
pub fn build_models(
    data: &TrainingSet,
    train: &[u64],
    classes: &[String],
    o: &BuildOptions,
) -> BuildOutput {
    let mut models = Vec::new();
    let mut samples = Vec::new();
    let mut notes = Vec::new();
    for class in classes {
        let (templates, size_prior) = match templates_and_prior(data, train, class, o) {
            Ok(x) => x,
            Err(e) => {
                notes.push(format!("skip: {e}"));
                continue;
            }
        };
        let m = ChamferModel {
            class: class.clone(),
            templates,
            size_prior,
            logistic: Logistic::default(),
            params: o.params,
        };
        let s = calibration_samples(data, train, &m, o.negatives_per_frame);
        let pos = s.iter().filter(|x| x.1).count();
        notes.push(format!(
            "{class}: {} templates, size prior {:.3} ± {:.3} m, calibration {} pos / {} neg",
            m.templates.len(),
            m.size_prior.mu_m,
            m.size_prior.sigma_m,
            pos,
            s.len() - pos
        ));
        samples.push(s);
        models.push(m);
    }
    let (pooled, fits) = fit_calibrations(&samples, o.calib_penalty);
    notes.push(format!(
        "pooled calibration: alpha0 {:.3} alpha1 {:.3}",
        pooled.alpha0, pooled.alpha1
    ));
    for (m, l) in models.iter_mut().zip(fits) {
        m.logistic = l;
        notes.push(format!(
            "{}: alpha0 {:.3} alpha1 {:.3}",
            m.class, l.alpha0, l.alpha1
        ));
    }
    BuildOutput { models, notes }
}

/// What [`build_models`] made, and what it has to say about it (classes skipped, priors,
/// calibration counts and fits), for the caller to show.
#[derive(Clone, Debug)]
pub struct BuildOutput {
    /// One model per class that could be built.
    pub models: Vec<ChamferModel>,
    /// One line per fact worth showing.
    pub notes: Vec<String>,
}

/// Why a class's model could not be built.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum BuildError {
    /// No instance of the class has a mask to extract a template from.
    #[error("class {class:?}: no usable instance mask in the training frames")]
    NoMask {
        /// The class.
        class: String,
    },
    /// No box of the class has enough valid depth to measure its real size.
    #[error("class {class:?}: no box with enough valid depth (16 pixels and 10 % of the inner box) to fit the size prior")]
    NoDepth {
        /// The class.
        class: String,
    },
}
