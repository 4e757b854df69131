//! Unknown objects: the object segments of a region search that no classed detection claims,
//! answered as class [`UNKNOWN_CLASS`] with an objectness score (issue 28, item 2).
//!
//! # Objectness
//! The shape family's classifier gives each segment a probability per class,
//! `P_c(x) = σ(2 H_c(x))` ([`crate::window::Scorer::segment_probabilities`], the size prior
//! left out: an object of no shipped class has no size of ours). A segment's objectness is
//! their noisy-or over the selected classes, `1 − Π_c (1 − P_c(x))` (a class with several
//! segment-scoring models counts once, with its highest): in `[0, 1]`, and monotone in every
//! class's evidence. It is not calibrated: it ranks, and `min_score` filters it as it filters
//! every detection. Without a selected segment-scoring (shape) model there is no objectness,
//! and no unknown object.
//!
//! # Claims
//! A segment is claimed by an answer (a classed detection, or an unknown object already
//! kept) when their boxes overlap by IoU ≥ [`CLAIM_IOU`], or when the two segments share at
//! least [`CLAIM_SHARE`] of the smaller one's pixels (a piece of a claimed object, or a
//! segment holding one: the scene offers components, their parts and their merges side by
//! side). Unclaimed segments are visited by objectness, highest first, so the kept unknown
//! objects never claim one another either: an `object` answer never duplicates a classed
//! detection nor another `object`.

use crate::geometry::BBox;
use crate::model::Registry;
use crate::scene::{SceneGeometry, Segment};
use crate::window::{Candidate, FrameFeatures};

/// The class name of an unknown object.
pub const UNKNOWN_CLASS: &str = "object";

/// The model name an unknown object carries (no model detected it: the objectness did).
pub const OBJECTNESS_MODEL: &str = "objectness";

/// An answer claims a segment whose box it overlaps by at least this IoU.
pub const CLAIM_IOU: f32 = 0.5;

/// Two segments sharing at least this fraction of the smaller one's pixels claim each other.
pub const CLAIM_SHARE: f32 = 0.5;

/// The class names `classes` may list: every loaded model's class, and [`UNKNOWN_CLASS`];
/// sorted, each once.
pub fn class_names(registry: &Registry) -> Vec<&str> {
    let mut names: Vec<&str> = registry.models.iter().map(|m| m.class.as_str()).collect();
    names.push(UNKNOWN_CLASS);
    names.sort_unstable();
    names.dedup();
    names
}

/// `Ok` when every name of `classes` is one of [`class_names`]; else a message naming the
/// first that is not, and the names there are (the doors put their field's name before it).
pub fn check_classes(registry: &Registry, classes: &[String]) -> Result<(), String> {
    let known = class_names(registry);
    match classes.iter().find(|c| !known.contains(&c.as_str())) {
        None => Ok(()),
        Some(c) => Err(format!(
            "no loaded model detects class {c:?} (classes: {})",
            known.join(", ")
        )),
    }
}

/// Each segment's objectness (see the module docs), `None` where no selected model could
/// describe it; `None` altogether when no selected model scores segments.
pub fn objectness(
    registry: &Registry,
    selected: &[usize],
    feats: &FrameFeatures,
    scene: &SceneGeometry,
) -> Option<Vec<Option<f32>>> {
    // The highest probability per class and segment.
    let mut by_class: Vec<(&str, Vec<Option<f32>>)> = Vec::new();
    for &i in selected {
        let m = &registry.models[i];
        let Some(p) = m.body.scorer().segment_probabilities(feats, scene) else {
            continue;
        };
        match by_class.iter_mut().find(|(c, _)| *c == m.class) {
            Some((_, best)) => {
                for (b, q) in best.iter_mut().zip(p) {
                    *b = match (*b, q) {
                        (Some(a), Some(q)) => Some(a.max(q)),
                        (a, q) => a.or(q),
                    };
                }
            }
            None => by_class.push((m.class.as_str(), p)),
        }
    }
    if by_class.is_empty() {
        return None;
    }
    Some(
        (0..scene.segments.len())
            .map(|s| {
                let ps: Vec<f32> = by_class.iter().filter_map(|(_, p)| p[s]).collect();
                (!ps.is_empty()).then(|| noisy_or(&ps))
            })
            .collect(),
    )
}

/// `1 − Π (1 − p)`, each `p` clamped to `[0, 1]`.
pub fn noisy_or(ps: &[f32]) -> f32 {
    1.0 - ps.iter().map(|p| 1.0 - p.clamp(0.0, 1.0)).product::<f32>()
}

/// Whether an answer with box `b` (and segment `of`, if it has one) claims `seg`.
pub fn claims(b: &BBox, of: Option<&Segment>, seg: &Segment) -> bool {
    if b.iou(&seg.bbox) >= CLAIM_IOU {
        return true;
    }
    of.is_some_and(|o| {
        let smaller = o.pixels.min(seg.pixels).max(1);
        o.shared_pixels(seg) as f32 >= CLAIM_SHARE * smaller as f32
    })
}

/// The unknown objects of a region search: each segment with an objectness of at least
/// `min_score` that neither an answer of `claimed` (a box and its segment's id) nor a kept
/// unknown object claims, highest objectness first (ties: the lower id), as candidates on
/// the segment's box.
pub fn unknown_candidates(
    segments: &[Segment],
    objectness: &[Option<f32>],
    claimed: &[(BBox, Option<usize>)],
    min_score: f32,
) -> Vec<Candidate> {
    let mut order: Vec<(usize, f32)> = objectness
        .iter()
        .enumerate()
        .filter_map(|(i, o)| o.filter(|&o| o >= min_score).map(|o| (i, o)))
        .collect();
    order.sort_by(|a, b| b.1.total_cmp(&a.1).then(a.0.cmp(&b.0)));
    let mut answers: Vec<(BBox, Option<usize>)> = claimed.to_vec();
    let mut out = Vec::new();
    for (i, o) in order {
        let seg = &segments[i];
        let taken = answers
            .iter()
            .any(|(b, s)| claims(b, s.and_then(|s| segments.get(s)), seg));
        if taken {
            continue;
        }
        answers.push((seg.bbox, Some(i)));
        out.push(Candidate {
            template: format!("segment{}", seg.id),
            bbox: seg.bbox,
            score: o,
            appearance: o,
            distance: 1.0 - o,
            prior: 1.0,
            depth_m: Some(seg.mean_depth_m),
            size_m: Some(seg.extent_m[0].max(seg.extent_m[2])),
            depth_valid_fraction: seg.valid_fraction,
        });
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A segment `id` over box `b` whose mask is the box minus its columns before `skip`.
    fn seg(id: usize, b: BBox, skip: usize) -> Segment {
        let mut s = crate::detect::tests::segment(id, b);
        for (k, m) in s.mask.iter_mut().enumerate() {
            *m = k % s.mask_width >= skip;
        }
        s.pixels = s.mask.iter().filter(|&&m| m).count();
        s
    }

    #[test]
    fn noisy_or_is_in_the_unit_interval_and_monotone() {
        assert_eq!(noisy_or(&[]), 0.0);
        assert!((noisy_or(&[0.5, 0.5]) - 0.75).abs() < 1e-6);
        assert_eq!(noisy_or(&[1.0, 0.2]), 1.0);
        assert_eq!(noisy_or(&[-1.0, 2.0]), 1.0);
        assert!(noisy_or(&[0.3, 0.2]) > noisy_or(&[0.3, 0.1]));
    }

    #[test]
    fn shared_pixels_counts_the_masks_overlap() {
        let a = seg(0, BBox::new(0.0, 0.0, 10.0, 10.0), 0);
        let b = seg(1, BBox::new(5.0, 5.0, 15.0, 15.0), 0);
        assert_eq!(a.shared_pixels(&b), 25);
        assert_eq!(b.shared_pixels(&a), 25);
        // b's mask misses its first 3 columns: x 5..8 are a's only.
        let c = seg(2, BBox::new(5.0, 5.0, 15.0, 15.0), 3);
        assert_eq!(a.shared_pixels(&c), 10);
        let far = seg(3, BBox::new(50.0, 50.0, 60.0, 60.0), 0);
        assert_eq!(a.shared_pixels(&far), 0);
    }

    #[test]
    fn claims_by_box_iou_or_by_shared_pixels() {
        let whole = seg(0, BBox::new(0.0, 0.0, 40.0, 20.0), 0);
        let part = seg(1, BBox::new(0.0, 0.0, 15.0, 20.0), 0);
        let beside = seg(2, BBox::new(41.0, 0.0, 60.0, 20.0), 0);
        // The part's box overlaps the whole's by IoU 0.375: its pixels all lie in it.
        assert!(whole.bbox.iou(&part.bbox) < CLAIM_IOU);
        assert!(claims(&whole.bbox, Some(&whole), &part));
        assert!(
            claims(&part.bbox, Some(&part), &whole),
            "holds a claimed piece"
        );
        // Without a segment, the box alone.
        assert!(!claims(&whole.bbox, None, &part));
        assert!(claims(&whole.bbox, None, &whole));
        assert!(!claims(&whole.bbox, Some(&whole), &beside));
    }

    #[test]
    fn unknown_candidates_skip_the_claimed_and_each_other() {
        let segs = vec![
            seg(0, BBox::new(0.0, 0.0, 40.0, 20.0), 0),
            seg(1, BBox::new(0.0, 0.0, 15.0, 20.0), 0),
            seg(2, BBox::new(50.0, 0.0, 70.0, 20.0), 0),
            seg(3, BBox::new(80.0, 0.0, 100.0, 20.0), 0),
            seg(4, BBox::new(110.0, 0.0, 130.0, 20.0), 0),
        ];
        let obj = [Some(0.6), Some(0.9), Some(0.8), Some(0.7), None];
        // Segment 3 is a mug's: claimed.
        let claimed = [(segs[3].bbox, Some(3))];
        let out = unknown_candidates(&segs, &obj, &claimed, 0.3);
        // 1 (0.9) first, then 2; 0 holds 1's pixels; 3 claimed; 4 has no objectness.
        let boxes: Vec<BBox> = out.iter().map(|c| c.bbox).collect();
        assert_eq!(boxes, vec![segs[1].bbox, segs[2].bbox]);
        assert_eq!(out[0].score, 0.9);
        assert_eq!(out[0].template, "segment1");
        // min_score filters objectness.
        assert_eq!(unknown_candidates(&segs, &obj, &claimed, 0.85).len(), 1);
        // Nothing to answer: no panic.
        assert!(unknown_candidates(&[], &[], &[], 0.0).is_empty());
    }
}
