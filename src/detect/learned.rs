//! The facade's side of the learned fusion ([`crate::model::fusion`]): which classes it
//! scores in a frame, the shape family's evidence at each segment, and the grouping of a
//! class's image boxes and shape detections into one scored detection per segment.
//!
//! It applies, under the default fusion ([`super::Fusion::NoisyOr`]), in a region search,
//! to each class that the registry's fitted fusion (`fusion.json`) covers and for which both
//! an image model (`Scorer::sees_image`) and a segment-scoring model are selected. Every
//! other class, and every other model of such a class, is fused as before.

use std::collections::BTreeMap;

use crate::model::fusion::{groups, ClassFusion, FusionInput, SegmentEvidence, N_TERMS};
use crate::model::Registry;
use crate::prior::SizePrior;
use crate::scene::{SceneGeometry, Segment};
use crate::window::{Candidate, FrameFeatures};

/// The terms and weights behind one fused detection's score, `σ(bias + w · terms)`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FusionTrace {
    /// The terms, in [`crate::model::fusion::TERMS`] order.
    pub terms: [f32; N_TERMS],
    /// The class's fitted bias and weights.
    pub weights: ClassFusion,
}

/// Whether the selection holds both an image model and a segment-scoring model (so the
/// shape family's evidence is worth computing: [`segment_evidence`]).
pub fn has_image_and_shape(registry: &Registry, selected: &[usize]) -> bool {
    let any = |f: fn(&dyn crate::window::Scorer) -> bool| {
        selected
            .iter()
            .any(|&i| f(registry.models[i].body.scorer()))
    };
    any(|s| s.sees_image()) && any(|s| s.scores_segments())
}

/// The classes the learned fusion scores for this selection (sorted): covered by the
/// registry's fusion, with an image model and a segment-scoring model selected.
pub fn learned_classes(registry: &Registry, selected: &[usize]) -> Vec<String> {
    let Some(f) = &registry.fusion else {
        return Vec::new();
    };
    let has = |class: &str, pick: fn(&dyn crate::window::Scorer) -> bool| {
        selected.iter().any(|&i| {
            let m = &registry.models[i];
            m.class == class && pick(m.body.scorer())
        })
    };
    f.classes
        .keys()
        .filter(|c| has(c, |s| s.sees_image()) && has(c, |s| s.scores_segments()))
        .cloned()
        .collect()
}

/// The shape family's evidence at each of `scene`'s segments, per class of the selected
/// segment-scoring models (a class with several counts its highest probability, with that
/// model's prior); `size_priors` are the caller's, by class.
pub fn segment_evidence(
    registry: &Registry,
    selected: &[usize],
    feats: &FrameFeatures,
    scene: &SceneGeometry,
    size_priors: &BTreeMap<String, SizePrior>,
) -> SegmentEvidence {
    let mut by_class: BTreeMap<&str, Vec<Option<(f32, f32)>>> = BTreeMap::new();
    for &i in selected {
        let m = &registry.models[i];
        let s = m.body.scorer();
        let Some(p) = s.segment_probabilities(feats, scene) else {
            continue;
        };
        let prior = s
            .segment_priors(feats, scene, size_priors.get(&m.class).copied())
            .unwrap_or_else(|| vec![Some(1.0); p.len()]);
        let col: Vec<Option<(f32, f32)>> = p
            .iter()
            .zip(&prior)
            .map(|(p, q)| p.map(|p| (p, q.unwrap_or(1.0))))
            .collect();
        let e = by_class
            .entry(m.class.as_str())
            .or_insert_with(|| vec![None; col.len()]);
        for (b, c) in e.iter_mut().zip(col) {
            if c.is_some_and(|c| b.is_none_or(|b| c.0 > b.0)) {
                *b = c;
            }
        }
    }
    let classes: Vec<String> = by_class.keys().map(|c| c.to_string()).collect();
    let per_segment = (0..scene.segments.len())
        .map(|s| by_class.values().map(|col| col[s]).collect())
        .collect();
    SegmentEvidence {
        classes,
        per_segment,
    }
}

/// A candidate of a model (its index into `registry.models`), with the trace of its learned
/// score when it has one.
pub type Traced = (usize, Candidate, Option<FusionTrace>);

/// The candidates with the learned fusion applied to the classes of `classes`: each such
/// class's image and segment-scoring candidates replaced by one candidate per group
/// ([`crate::model::fusion::groups`]; the group's representative, scored by the fusion),
/// every other candidate kept as it is, in order (the groups where their first member was).
pub fn apply(
    registry: &Registry,
    per_model: Vec<(usize, Candidate)>,
    classes: &[String],
    segments: &[Segment],
    evidence: &SegmentEvidence,
) -> Vec<Traced> {
    let Some(fusion) = registry.fusion.as_ref().filter(|_| !classes.is_empty()) else {
        return per_model.into_iter().map(|(i, c)| (i, c, None)).collect();
    };
    let joins = |i: usize| {
        let m = &registry.models[i];
        let s = m.body.scorer();
        classes.contains(&m.class) && (s.sees_image() || s.scores_segments())
    };
    let mut inputs = Vec::new();
    let mut at = Vec::new();
    for (k, (i, c)) in per_model.iter().enumerate() {
        if joins(*i) {
            let m = &registry.models[*i];
            inputs.push(FusionInput {
                class: m.class.clone(),
                image: m.body.scorer().sees_image().then_some(c.score),
                segment: super::best_segment(segments, &c.bbox).map(|s| s.id),
            });
            at.push(k);
        }
    }
    let mut fused: BTreeMap<usize, Traced> = BTreeMap::new();
    for g in groups(&inputs, evidence) {
        let k = at[g.rep];
        let (i, c) = &per_model[k];
        let class = &registry.models[*i].class;
        let w = fusion.classes[class];
        let mut c = c.clone();
        c.score = w.score(&g.terms);
        let first = at[g.members[0]];
        fused.insert(
            first,
            (
                *i,
                c,
                Some(FusionTrace {
                    terms: g.terms,
                    weights: w,
                }),
            ),
        );
    }
    let mut out = Vec::with_capacity(per_model.len());
    for (k, (i, c)) in per_model.into_iter().enumerate() {
        if let Some(t) = fused.remove(&k) {
            out.push(t);
        } else if !joins(i) {
            out.push((i, c, None));
        }
    }
    out
}
