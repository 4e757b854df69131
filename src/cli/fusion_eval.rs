//! `eval`'s learned fusion (issue 29, item 2): the groups of a frame's image and shape
//! detections ([`depthprior::model::fusion::groups`], as the facade forms them), their
//! training samples, and the fit per fold on the *other* folds' frames only.

use depthprior::eval::{DetBox, GtBox};
use depthprior::model::fusion::{
    fit, groups, FusionInput, FusionSample, FusionShape, LearnedFusion, SegmentEvidence, N_TERMS,
};

/// What `eval` keeps of each detection beside its box, for the learned fusion.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DetInfo {
    /// Its segment's index, if tied to one.
    pub segment: Option<usize>,
    /// From an image model.
    pub image: bool,
    /// From a segment-scoring (shape) model.
    pub shape: bool,
}

/// A frame's detections split for the learned fusion: the items it leaves alone (model
/// index, box), and its groups (the representative's box, the terms).
pub struct Split {
    pub rest: Vec<(usize, DetBox)>,
    pub groups: Vec<(DetBox, [f32; N_TERMS])>,
}

/// Split `items` (model index, box with its calibrated score) with their `info` for the
/// fusion of `classes`; without `evidence` (no region search with both families) every
/// item is left alone.
pub fn split(
    items: Vec<(usize, DetBox)>,
    info: &[DetInfo],
    evidence: Option<&SegmentEvidence>,
    classes: &[String],
) -> Split {
    let Some(ev) = evidence else {
        return Split {
            rest: items,
            groups: Vec::new(),
        };
    };
    let joins = |d: &DetBox, i: &DetInfo| classes.contains(&d.class) && (i.image || i.shape);
    let mut inputs = Vec::new();
    let mut boxes = Vec::new();
    let mut rest = Vec::new();
    for (it, inf) in items.into_iter().zip(info) {
        if joins(&it.1, inf) {
            inputs.push(FusionInput {
                class: it.1.class.clone(),
                image: inf.image.then_some(it.1.score),
                segment: inf.segment,
            });
            boxes.push(it.1);
        } else {
            rest.push(it);
        }
    }
    let groups = groups(&inputs, ev)
        .into_iter()
        .map(|g| (boxes[g.rep].clone(), g.terms))
        .collect();
    Split { rest, groups }
}

/// Whether `d` is a true object: a ground-truth box of its class, not suspect, overlapping
/// it by IoU ≥ `iou` (no one-to-one matching: a fit's label, not an AP).
pub fn is_true(d: &DetBox, gt: &[GtBox], iou: f32) -> bool {
    gt.iter()
        .any(|g| !g.suspect && g.class == d.class && g.bbox.iou(&d.bbox) >= iou)
}

/// The fusion of `classes` fitted on `frames` (each a split and its ground truth).
pub fn fit_on(
    frames: &[(&Split, &[GtBox])],
    classes: &[String],
    shape: FusionShape,
    l2: f64,
    iou: f32,
) -> Result<LearnedFusion, String> {
    let mut samples = Vec::new();
    for (s, gt) in frames {
        for (d, terms) in &s.groups {
            if let Some(class) = classes.iter().position(|c| *c == d.class) {
                samples.push(FusionSample {
                    class,
                    terms: *terms,
                    positive: is_true(d, gt, iou),
                });
            }
        }
    }
    fit(&samples, classes, shape, l2)
}

#[cfg(test)]
mod tests {
    use super::*;
    use depthprior::geometry::BBox;

    #[test]
    fn split_groups_only_the_fused_classes_image_and_shape_detections() {
        let b = BBox::new(0.0, 0.0, 10.0, 10.0);
        let d = |c: &str, s: f32| DetBox {
            class: c.into(),
            bbox: b,
            score: s,
        };
        let ev = SegmentEvidence {
            classes: vec!["mug".into()],
            per_segment: vec![vec![Some((0.5, 1.0))]],
        };
        let info = |image, shape| DetInfo {
            segment: Some(0),
            image,
            shape,
        };
        let items = vec![
            (0, d("mug", 0.9)),
            (1, d("mug", 0.4)),
            (2, d("box", 0.7)),
            (3, d("mug", 0.2)),
        ];
        let infos = [
            info(true, false),
            info(false, true),
            info(false, true),
            info(false, false),
        ];
        let s = split(items.clone(), &infos, Some(&ev), &["mug".into()]);
        assert_eq!(s.groups.len(), 1);
        assert_eq!(s.groups[0].0.score, 0.9);
        assert_eq!(
            s.rest.iter().map(|(m, _)| *m).collect::<Vec<_>>(),
            vec![2, 3]
        );
        assert_eq!(split(items, &infos, None, &["mug".into()]).rest.len(), 4);
        let gt = [GtBox {
            class: "mug".into(),
            bbox: b,
            suspect: false,
        }];
        assert!(is_true(&d("mug", 0.1), &gt, 0.5));
        assert!(!is_true(&d("bowl", 0.1), &gt, 0.5));
    }
}
