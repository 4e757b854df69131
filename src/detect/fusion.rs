//! Combining the detections of several models of the same class (a chamfer model and a
//! boosted cascade, say) into one detection per object.
//!
//! Each model's detections have already been through that model's own NMS and, when it has
//! one, its score calibration, so scores from different models are comparable.
//!
//! - [`Fusion::Nms`]: one NMS over all models of a class; the most confident model's box wins
//!   and the others' overlapping boxes are dropped.
//! - [`Fusion::NoisyOr`] (and [`Fusion::Auto`], [`Fusion::Learned`] for the classes the
//!   learned fusion does not score): before that NMS, each detection's score becomes
//!   `1 − (1 − s) · Π_m (1 − s_m)`, where `s_m` is the best score of another model `m` of the
//!   same class among its boxes overlapping this one by IoU ≥ [`AGREE_IOU`]: independent
//!   pieces of evidence for the same object. A box that only one model sees keeps its score.
//!   Evidence below [`super::FUSION_FLOOR`] is ignored, and the facade always searches down
//!   to it, so a fused score does not depend on the `min_score` that filters it.
//! - [`Fusion::Separate`]: no cross-model step (each model's detections stand alone; used by
//!   `eval` to see each model's own output).

use crate::geometry::BBox;

use super::nms::per_class_nms;

/// Boxes of two models overlapping at least this much are taken to be the same object.
pub const AGREE_IOU: f32 = 0.5;

/// How detections of several models of one class are combined.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum Fusion {
    /// The learned fusion ([`super::learned`]) for each class the registry's `fusion.json`
    /// covers (in a region search, with an image model and a segment-scoring model of the
    /// class selected); noisy-or for every other class.
    #[default]
    Auto,
    /// Noisy-or of agreeing models' scores, then NMS, even for the classes a loaded
    /// `fusion.json` covers.
    NoisyOr,
    /// As [`Fusion::Auto`], but the doors refuse it when no `fusion.json` is loaded
    /// ([`check_fusion`]).
    Learned,
    /// No fusion: one NMS over all models of the class (request name `none`).
    Nms,
    /// Keep every model's detections (per-model NMS only; `eval`'s own, no request name).
    Separate,
}

/// The values a request may give for its fusion, as the doors list them.
pub const FUSION_VALUES: &str = "auto, noisy-or, learned, none";

impl Fusion {
    /// Stable name: `auto`, `noisy-or`, `learned`, `none` ([`Fusion::Nms`]), `separate`.
    pub fn name(self) -> &'static str {
        match self {
            Fusion::Auto => "auto",
            Fusion::NoisyOr => "noisy-or",
            Fusion::Learned => "learned",
            Fusion::Nms => "none",
            Fusion::Separate => "separate",
        }
    }

    /// Parse a request's name (one of [`FUSION_VALUES`]; `separate` is not one).
    pub fn parse(s: &str) -> Option<Fusion> {
        match s {
            "auto" => Some(Fusion::Auto),
            "noisy-or" => Some(Fusion::NoisyOr),
            "learned" => Some(Fusion::Learned),
            "none" => Some(Fusion::Nms),
            _ => None,
        }
    }

    /// Whether agreeing models' scores are combined by noisy-or (every class under
    /// `noisy-or`; the classes the learned fusion leaves under `auto` and `learned`).
    pub fn noisy_or(self) -> bool {
        matches!(self, Fusion::Auto | Fusion::NoisyOr | Fusion::Learned)
    }

    /// Whether the learned fusion scores the classes it covers.
    pub fn learned(self) -> bool {
        matches!(self, Fusion::Auto | Fusion::Learned)
    }
}

/// `Ok` unless `fusion` is [`Fusion::Learned`] and `registry` holds no learned fusion
/// (`fusion.json`); the message then says so (the doors put their field's name before it).
pub fn check_fusion(registry: &crate::model::Registry, fusion: Fusion) -> Result<(), String> {
    if fusion == Fusion::Learned && registry.fusion.is_none() {
        return Err(
            "`learned` needs the learned fusion, and no fusion model is loaded (no fusion.json in the model directories); use auto, noisy-or or none".into(),
        );
    }
    Ok(())
}

/// Noisy-or scores of `items` (model, class, box, score), in input order.
pub fn noisy_or_scores<K: PartialEq>(items: &[(usize, K, BBox, f32)]) -> Vec<f32> {
    items
        .iter()
        .map(|(m, k, b, s)| {
            // Best agreeing score per other model.
            let mut best: Vec<(usize, f32)> = Vec::new();
            for (m2, k2, b2, s2) in items {
                if m2 == m || k2 != k || *s2 < super::FUSION_FLOOR || b.iou(b2) < AGREE_IOU {
                    continue;
                }
                match best.iter_mut().find(|(bm, _)| bm == m2) {
                    Some(e) => e.1 = e.1.max(*s2),
                    None => best.push((*m2, *s2)),
                }
            }
            let miss: f32 = best
                .iter()
                .map(|(_, s2)| 1.0 - s2.clamp(0.0, 1.0))
                .product();
            1.0 - (1.0 - s.clamp(0.0, 1.0)) * miss
        })
        .collect()
}

/// Combine per-model detections by `fusion`, then keep at most `max`, score descending.
/// `key` gives an item's (model, class, box, score); `set_score` writes a fused score.
pub fn combine<T, K: PartialEq>(
    mut items: Vec<T>,
    key: impl Fn(&T) -> (usize, K, BBox, f32),
    set_score: impl Fn(&mut T, f32),
    fusion: Fusion,
    nms_iou: f32,
    max: usize,
) -> Vec<T> {
    match fusion {
        Fusion::Separate => {
            // Each model's NMS has run already: only order (stable) and cap here.
            items.sort_by(|a, b| key(b).3.total_cmp(&key(a).3));
            items.truncate(max);
            items
        }
        Fusion::Nms | Fusion::Auto | Fusion::NoisyOr | Fusion::Learned => {
            if fusion.noisy_or() {
                let keys: Vec<_> = items.iter().map(&key).collect();
                for (t, s) in items.iter_mut().zip(noisy_or_scores(&keys)) {
                    set_score(t, s);
                }
            }
            per_class_nms(
                items,
                |t| key(t).1,
                |t| {
                    let (_, _, b, s) = key(t);
                    (b, s)
                },
                nms_iou,
                max,
            )
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn b(x: f32) -> BBox {
        BBox::new(x, 0.0, x + 10.0, 10.0)
    }

    #[test]
    fn noisy_or_rewards_agreement_only_across_models_of_one_class() {
        let items = vec![
            (0, "box", b(0.0), 0.5),
            (1, "box", b(1.0), 0.6),  // agrees with the first (IoU 0.82)
            (1, "box", b(0.5), 0.2),  // also agrees, weaker: the best one counts
            (0, "box", b(40.0), 0.7), // alone
            (2, "mug", b(0.0), 0.9),  // other class: no effect
        ];
        let s = noisy_or_scores(&items);
        assert!((s[0] - (1.0 - 0.5 * 0.4)).abs() < 1e-6);
        assert!((s[1] - (1.0 - 0.4 * 0.5)).abs() < 1e-6);
        assert!((s[2] - (1.0 - 0.8 * 0.5)).abs() < 1e-6);
        assert_eq!(s[3], 0.7);
        assert_eq!(s[4], 0.9);
    }

    #[test]
    fn request_names_round_trip_and_separate_has_none() {
        for f in [Fusion::Auto, Fusion::NoisyOr, Fusion::Learned, Fusion::Nms] {
            assert_eq!(Fusion::parse(f.name()), Some(f));
            assert!(FUSION_VALUES.split(", ").any(|v| v == f.name()));
        }
        assert_eq!(Fusion::parse("separate"), None);
        assert_eq!(Fusion::parse("noisy_or"), None);
        assert_eq!(Fusion::default(), Fusion::Auto);
        assert!(Fusion::Auto.learned() && Fusion::Auto.noisy_or());
        assert!(!Fusion::NoisyOr.learned() && !Fusion::Nms.noisy_or());
    }

    #[test]
    fn combine_modes() {
        let items = vec![
            (0usize, "box", b(0.0), 0.5f32),
            (1, "box", b(1.0), 0.6),
            (0, "box", b(40.0), 0.7),
        ];
        let key = |t: &(usize, &'static str, BBox, f32)| *t;
        let set = |t: &mut (usize, &'static str, BBox, f32), s: f32| t.3 = s;
        let nms = combine(items.clone(), key, set, Fusion::Nms, 0.5, 10);
        assert_eq!(nms.iter().map(|t| t.3).collect::<Vec<_>>(), vec![0.7, 0.6]);
        let or = combine(items.clone(), key, set, Fusion::NoisyOr, 0.5, 10);
        assert_eq!(or.len(), 2);
        assert!((or[0].3 - 0.8).abs() < 1e-6, "{or:?}");
        assert_eq!(or[1].3, 0.7);
        let sep = combine(items, key, set, Fusion::Separate, 0.5, 2);
        assert_eq!(sep.iter().map(|t| t.3).collect::<Vec<_>>(), vec![0.7, 0.6]);
    }
}
