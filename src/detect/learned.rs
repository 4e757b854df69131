//! The facade's side of the learned fusion ([`crate::model::fusion`]): which classes it
//! scores in a frame, the shape family's evidence at each segment, and the grouping of a
//! class's image boxes and shape detections into one scored detection per segment.
//!
//! It applies, under the default fusion ([`super::Fusion::Auto`]) and under
//! [`super::Fusion::Learned`], in a region search,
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::BBox;
    use crate::model::fusion::{terms, FusionShape, LearnedFusion};
    use crate::model::ModelBody;
    use crate::onnx::{decode::Layout, tiny, NetSettings, Network, OnnxModel};
    use crate::shape::{joint::ClassStumps, ShapeModel};
    use std::sync::Arc;

    use crate::detect::tests::loaded;

    fn shape(class: &str) -> ModelBody {
        ModelBody::Shape(ShapeModel {
            class: class.into(),
            stumps: ClassStumps {
                bias: 0.0,
                stumps: Vec::new(),
            },
            size: None,
            sized: false,
            size_floor: 0.0,
            stage: None,
        })
    }

    fn cand(b: BBox, score: f32) -> Candidate {
        Candidate {
            template: "t".into(),
            bbox: b,
            score,
            appearance: score,
            distance: 0.0,
            prior: 1.0,
            depth_m: None,
            size_m: None,
            depth_valid_fraction: 0.0,
        }
    }

    /// An image model and a shape model of `mug`, a shape model of `can`; a fusion of `mug`.
    fn registry() -> Registry {
        let net = Network::from_bytes(
            &tiny::model_bytes(),
            Layout::Yolov8,
            crate::onnx::decode::InputSize::square(tiny::INPUT),
            NetSettings {
                min_score: 0.05,
                nms_iou: 0.65,
                wanted: vec![0],
            },
        )
        .unwrap();
        let img = ModelBody::Onnx(OnnxModel {
            net: Arc::new(net),
            image_class: 0,
            image_class_name: "bright".into(),
        });
        let mut reg = Registry::from_models(vec![
            loaded("a-img", "mug", img),
            loaded("b-mug", "mug", shape("mug")),
            loaded("c-can", "can", shape("can")),
        ])
        .unwrap();
        let mut classes = BTreeMap::new();
        classes.insert(
            "mug".to_string(),
            ClassFusion {
                bias: -1.0,
                weights: [1.0, 0.5, 0.5, -1.0, 0.0, 0.25],
            },
        );
        reg.fusion = Some(LearnedFusion {
            classes,
            shape: FusionShape::Shared,
            l2: 1.0,
        });
        reg
    }

    #[test]
    fn a_class_s_image_and_shape_candidates_become_one_scored_detection_per_segment() {
        let reg = registry();
        let all = [0, 1, 2];
        assert!(has_image_and_shape(&reg, &all));
        assert_eq!(learned_classes(&reg, &all), vec!["mug".to_string()]);
        // Without the image model (families=shape, say) the fusion does not apply.
        assert!(learned_classes(&reg, &[1, 2]).is_empty());
        let b0 = BBox::new(0.0, 0.0, 10.0, 10.0);
        let b1 = BBox::new(40.0, 0.0, 50.0, 10.0);
        let segs = [
            crate::detect::tests::segment(0, b0),
            crate::detect::tests::segment(1, b1),
        ];
        let ev = SegmentEvidence {
            classes: vec!["can".into(), "mug".into()],
            per_segment: vec![
                vec![Some((0.9, 1.0)), Some((0.3, 0.5))],
                vec![Some((0.1, 1.0)), Some((0.6, 1.0))],
            ],
        };
        let per_model = vec![
            (0, cand(b0, 0.8)), // image mug at segment 0
            (1, cand(b0, 0.3)), // shape mug at segment 0
            (1, cand(b1, 0.6)), // shape mug at segment 1
            (2, cand(b0, 0.9)), // shape can at segment 0: not fused
        ];
        let out = apply(&reg, per_model.clone(), &["mug".into()], &segs, &ev);
        assert_eq!(out.len(), 3, "{out:?}");
        let w = reg.fusion.as_ref().unwrap().classes["mug"];
        let (i, c, t) = &out[0];
        let t = t.unwrap();
        assert_eq!(*i, 0, "the image box stands for its group");
        let want = terms(Some(0.8), Some(&ev.per_segment[0]), &ev.classes, "mug");
        assert_eq!(t.terms, want);
        assert!((c.score - w.score(&want)).abs() < 1e-6);
        // The slow oracle: the logistic written out.
        let z: f32 = -1.0 + want[0] + 0.5 * want[1] + 0.5 * want[2] - want[3] + 0.25 * want[5];
        assert!((c.score - 1.0 / (1.0 + (-z).exp())).abs() < 1e-5);
        let (i, c, t) = &out[1];
        assert_eq!(*i, 1);
        assert_eq!(t.unwrap().terms[1], 0.0, "no image box at segment 1");
        let want = terms(None, Some(&ev.per_segment[1]), &ev.classes, "mug");
        assert!((c.score - w.score(&want)).abs() < 1e-6);
        assert_eq!(out[2], (2, cand(b0, 0.9), None));
        // No class to fuse: every candidate as it was.
        let same = apply(&reg, per_model.clone(), &[], &segs, &ev);
        assert_eq!(
            same,
            per_model
                .into_iter()
                .map(|(i, c)| (i, c, None))
                .collect::<Vec<_>>()
        );
    }

    /// Issue 29's per-request fusion: with a fusion model loaded, `noisy-or` gives a class's
    /// image and shape detections at one segment the noisy-or of their scores, untraced;
    /// `auto` and `learned` give the learned score, traced; `none` keeps the best one.
    #[test]
    fn a_forced_noisy_or_ignores_a_loaded_fusion_model() {
        use crate::detect::{fuse_stage, learned_stage, DetectParams, Fusion};
        let reg = registry();
        assert!(reg.fusion.is_some());
        let all = [0, 1, 2];
        let b0 = BBox::new(0.0, 0.0, 10.0, 10.0);
        let segs = [crate::detect::tests::segment(0, b0)];
        let ev = SegmentEvidence {
            classes: vec!["can".into(), "mug".into()],
            per_segment: vec![vec![Some((0.1, 1.0)), Some((0.3, 0.5))]],
        };
        let per_model = vec![(0, cand(b0, 0.8)), (1, cand(b0, 0.3))];
        let run = |fusion: Fusion| {
            let traced = learned_stage(&reg, &all, per_model.clone(), &segs, Some(&ev), fusion);
            let params = DetectParams {
                fusion,
                ..DetectParams::default()
            };
            fuse_stage(&reg, traced, &params)
        };
        let or = run(Fusion::NoisyOr);
        assert_eq!(or.len(), 1, "{or:?}");
        assert!((or[0].1.score - (1.0 - 0.2 * 0.7)).abs() < 1e-6, "{or:?}");
        assert_eq!(or[0].2, None, "no learned trace under noisy-or");
        let want = terms(Some(0.8), Some(&ev.per_segment[0]), &ev.classes, "mug");
        let learned = reg.fusion.as_ref().unwrap().classes["mug"].score(&want);
        assert!(
            (learned - 0.86).abs() > 0.01,
            "the two scores must differ: {learned}"
        );
        for f in [Fusion::Auto, Fusion::Learned] {
            let out = run(f);
            assert_eq!(out.len(), 1, "{f:?}: {out:?}");
            assert!((out[0].1.score - learned).abs() < 1e-6, "{f:?}: {out:?}");
            assert_eq!(out[0].2.map(|t| t.terms), Some(want), "{f:?}");
        }
        let none = run(Fusion::Nms);
        assert_eq!(none.len(), 1, "{none:?}");
        assert_eq!((none[0].0, none[0].1.score, none[0].2), (0, 0.8, None));
        // Without the shape family's evidence (no region search) nothing is learned.
        let traced = learned_stage(&reg, &all, per_model.clone(), &segs, None, Fusion::Auto);
        assert!(traced.iter().all(|t| t.2.is_none()));
    }
}
