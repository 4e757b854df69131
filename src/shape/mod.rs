//! The shape family: each object segment of the depth-first stage scored by what its 3D
//! points say (proportions, normals, curvature, openness; [`crate::scene::shape`]), with a
//! classifier shared by every class ([`joint`], JointBoost) and a Gaussian prior
//! on the segment's measured 3D size.
//!
//! A segment is the candidate: the family offers one box per segment and class, the
//! segment's own box, so it scores only in a region search (`SearchParams::scene`); in a
//! window search it offers nothing and the window families answer alone.
//!
//! # Score
//! `score = σ(2 H_c(x)) × p(L)`: the classifier's estimate of `P(c | x)` from the descriptor
//! `x`, times a peak-normalised Gaussian on the segment's largest dimension `L` in metres
//! (the larger of its horizontal extent and its height, 1 with the priors off), raised to a
//! floor ε: `ε + (1 − ε)·p(L)` ([`ShapeModel::size_floor`]). The largest
//! dimension and not width and height apart: on mosd-learn the tins and the tubes are seen
//! both standing and lying, so their heights take two values and their largest dimension one.
//!
//! The classifier reads the scale-free part of the descriptor unless the model was trained
//! with its sizes too ([`ShapeModel::sized`]); otherwise the prior is where size enters. By
//! default it reads neither the grey texture, nor the valid-depth fraction, nor the image
//! box aspect ([`train::ShapeTrainParams::texture`], `valid_fraction`, `box_aspect`): they
//! describe the training instances' surfaces, one sensor and one camera pose, not the class.
//!
//! The prior's σ is the spread of the training segments widened by a category spread
//! ([`train::CATEGORY_SPREAD`]): a class seen through one or two instances must not be
//! described by their sizes alone.
//!
//! # The shared object-vs-background stage
//! A model may carry a first stage ([`ObjectStage`]): a few GentleBoost stumps trained on
//! every class's examples pooled against the background, the same in every class's file. A
//! segment whose objectness is below the stage's threshold is rejected before the class's
//! own stumps (the cascade's early rejection of issue 12, item 2).
//!
//! Like every family it imports only the layers below it and implements [`Scorer`].

pub mod joint;
pub mod teach;
pub mod train;

use crate::prior::geometric::Gaussian;
use crate::scene::shape::{LARGEST, N_SHAPE};
use crate::window::{
    check_deadline, Candidate, DetectError, FrameFeatures, Scorer, SearchParams, SearchStats,
};
use joint::ClassStumps;

/// One class's shape model.
#[derive(Clone, Debug, PartialEq)]
pub struct ShapeModel {
    /// Class it detects.
    pub class: String,
    /// Its view of the shared classifier.
    pub stumps: ClassStumps,
    /// Gaussian prior on the segment's largest dimension, metres.
    pub size: Option<Gaussian>,
    /// Whether the classifier was given the descriptor's sizes (else only the scale-free
    /// values).
    pub sized: bool,
    /// The least the model's own size prior can be, in [0, 1): `ε + (1 − ε)·N`. A prior
    /// fitted on the few instances of the training frames describes them, not the class, and
    /// one of another size (a larger mug, a smaller carton) must not lose its detection to it
    /// ([`train::PRIOR_FLOOR`]). 0 in files written before it existed.
    pub size_floor: f32,
    /// The shared object-vs-background stage, if trained with one.
    pub stage: Option<ObjectStage>,
}

/// The first stage shared by every class: objectness `H_o(x)` (GentleBoost stumps, every
/// class's examples pooled against the background) and the threshold below which a segment
/// is rejected, chosen to keep a given fraction of the training examples
/// ([`train::ShapeTrainParams::stage_keep`]).
#[derive(Clone, Debug, PartialEq)]
pub struct ObjectStage {
    /// `H_o`'s stumps and bias.
    pub stumps: ClassStumps,
    /// Segments with `H_o(x) < threshold` are rejected.
    pub threshold: f32,
}

impl ObjectStage {
    /// Whether a segment with descriptor `x` goes on to the class's stumps.
    pub fn passes(&self, x: &[f32]) -> bool {
        self.stumps.score(x) >= self.threshold
    }
}

impl ShapeModel {
    /// The prior of a segment with descriptor `x`: a peak-normalised Gaussian on its largest
    /// dimension. The caller's `override_prior` (whatever its `dimension`: a shape model has
    /// one size) is used as given: the caller knows their objects. The model's own prior never
    /// falls below [`ShapeModel::size_floor`]. 1 when there is neither.
    pub fn prior(
        &self,
        x: &[f32; N_SHAPE],
        override_prior: Option<crate::prior::SizePrior>,
    ) -> f32 {
        // The Gaussian and its floor: none under the caller's prior.
        let (g, e) = match (override_prior, self.size) {
            (Some(o), _) => (
                Gaussian {
                    mu: o.mu_m,
                    sigma: o.sigma_m,
                },
                0.0,
            ),
            (None, Some(g)) => (g, self.size_floor),
            (None, None) => return 1.0,
        };
        e + (1.0 - e) * (-0.5 * g.z2(x[LARGEST])).exp()
    }
}

impl Scorer for ShapeModel {
    fn search(
        &self,
        feats: &FrameFeatures,
        params: &SearchParams,
    ) -> Result<(Vec<Candidate>, SearchStats), DetectError> {
        let mut stats = SearchStats::default();
        let Some(scene) = params.scene.as_ref() else {
            return Ok((Vec::new(), stats));
        };
        check_deadline(params, std::time::Instant::now())?;
        let descriptors = feats.shape_descriptors(scene);
        let mut out = Vec::new();
        for (seg, d) in scene.segments.iter().zip(descriptors.iter()) {
            stats.windows += 1;
            let Some(x) = d else {
                stats.pruned_by_prior += 1;
                continue;
            };
            let prior = if params.use_prior {
                self.prior(x, params.size_prior)
            } else {
                1.0
            };
            if prior < params.min_score {
                stats.unreachable += 1;
                continue;
            }
            stats.evaluated += 1;
            if self.stage.as_ref().is_some_and(|st| !st.passes(x)) {
                stats.early_exits += 1;
                continue;
            }
            let p = self.stumps.probability(x);
            let score = p * prior;
            if score >= params.min_score {
                out.push(Candidate {
                    template: format!("segment{}", seg.id),
                    bbox: seg.bbox,
                    score,
                    appearance: p,
                    distance: 1.0 - p,
                    prior,
                    depth_m: Some(seg.mean_depth_m),
                    size_m: Some(x[LARGEST]),
                    depth_valid_fraction: seg.valid_fraction,
                });
            }
        }
        stats.candidates = out.len() as u64;
        Ok((out, stats))
    }

    fn needs_support_plane(&self) -> bool {
        false
    }

    fn scores_segments(&self) -> bool {
        true
    }

    /// The prior ([`ShapeModel::prior`]) of each segment's descriptor.
    fn segment_priors(
        &self,
        feats: &FrameFeatures,
        scene: &crate::scene::SceneGeometry,
        size_prior: Option<crate::prior::SizePrior>,
    ) -> Option<Vec<Option<f32>>> {
        let descriptors = feats.shape_descriptors(scene);
        Some(
            descriptors
                .iter()
                .map(|d| d.as_ref().map(|x| self.prior(x, size_prior)))
                .collect(),
        )
    }

    /// `σ(2 H_c(x))` of each segment's descriptor, the size prior left out (an object of no
    /// shipped class has no size of ours); 0 where the shared first stage rejects it.
    fn segment_probabilities(
        &self,
        feats: &FrameFeatures,
        scene: &crate::scene::SceneGeometry,
    ) -> Option<Vec<Option<f32>>> {
        let descriptors = feats.shape_descriptors(scene);
        Some(
            descriptors
                .iter()
                .map(|d| {
                    d.as_ref().map(|x| {
                        if self.stage.as_ref().is_some_and(|st| !st.passes(x)) {
                            0.0
                        } else {
                            self.stumps.probability(x)
                        }
                    })
                })
                .collect(),
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_models_prior_has_a_floor_and_a_callers_prior_none() {
        let m = ShapeModel {
            class: "mug".into(),
            stumps: ClassStumps {
                bias: 0.0,
                stumps: Vec::new(),
            },
            size: Some(Gaussian {
                mu: 0.1,
                sigma: 0.03,
            }),
            sized: false,
            size_floor: 0.25,
            stage: None,
        };
        let at = |l: f32| {
            let mut x = [0.0f32; N_SHAPE];
            x[LARGEST] = l;
            x
        };
        assert!((m.prior(&at(0.1), None) - 1.0).abs() < 1e-6);
        // One σ off: 0.25 + 0.75·e^(−1/2).
        let one = 0.25 + 0.75 * (-0.5f32).exp();
        assert!((m.prior(&at(0.13), None) - one).abs() < 1e-5);
        // Far off: the floor, never below it.
        assert!((m.prior(&at(1.0), None) - 0.25).abs() < 1e-6);
        // The caller's prior is used as given, without the floor.
        let own = crate::prior::SizePrior {
            dimension: crate::prior::SizeDimension::Width,
            mu_m: 0.1,
            sigma_m: 0.03,
        };
        assert!(m.prior(&at(1.0), Some(own)) < 1e-6);
        // Without a floor, the plain Gaussian; without a prior, 1.
        let plain = ShapeModel {
            size_floor: 0.0,
            ..m.clone()
        };
        assert!(plain.prior(&at(1.0), None) < 1e-6);
        let none = ShapeModel { size: None, ..m };
        assert_eq!(none.prior(&at(1.0), None), 1.0);
    }
}
