//! Evaluation: VOC all-point average precision per class, precision/recall curves, score
//! reliability (calibration) bins, PR plots as PNG bytes, and cross-validation splits
//! ([`splits`]).
//!
//! Pure: no I/O. `eval` and `bench` in the CLI feed it the detections of the one `Detector`.
//!
//! # Matching (per frame, per class)
//! Detections are taken in descending score order (ties keep input order). Each one looks at the
//! ground-truth boxes of its class that are not yet matched and takes the one with the highest
//! IoU ≥ the threshold (ties: the first). If that box is `suspect` the detection is *ignored*
//! (neither TP nor FP, like VOC's "difficult"; suspect boxes are never used up). If it is a
//! normal box the detection is a TP and the box is used up. With no such box (nothing overlaps
//! enough, or only already-matched boxes do) it is an FP.
//!
//! # Average precision
//! The PR curve has one point per *distinct* score (tied detections enter together, so the
//! result does not depend on the order of ties). AP is the area under the interpolated
//! precision `p(r) = max{precision at recall ≥ r}` over recall `[0, 1]` (VOC 2010+ "all point").

pub mod plot;
pub mod proposals;
mod reliability;
pub mod splits;

pub use plot::plot_pr;
pub use reliability::{expected_calibration_error, reliability, Bin};

use std::collections::BTreeMap;

use crate::geometry::BBox;

/// The IoU threshold of VOC.
pub const DEFAULT_IOU: f32 = 0.5;

/// One ground-truth box.
#[derive(Clone, Debug, PartialEq)]
pub struct GtBox {
    /// Class name.
    pub class: String,
    /// Box, pixels.
    pub bbox: BBox,
    /// Doubtful box: detections matching it are ignored.
    pub suspect: bool,
}

/// One detection.
#[derive(Clone, Debug, PartialEq)]
pub struct DetBox {
    /// Class name.
    pub class: String,
    /// Box, pixels.
    pub bbox: BBox,
    /// Confidence; higher is more confident. Must be finite.
    pub score: f32,
}

impl From<&crate::detect::Detection> for DetBox {
    fn from(d: &crate::detect::Detection) -> Self {
        DetBox {
            class: d.class.clone(),
            bbox: d.bbox,
            score: d.score,
        }
    }
}

/// The ground truth and the detections of one frame.
#[derive(Clone, Debug, PartialEq, Default)]
pub struct FrameEval {
    /// Ground-truth boxes.
    pub gt: Vec<GtBox>,
    /// Detections.
    pub dets: Vec<DetBox>,
}

/// What one detection counted as.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Outcome {
    /// Matched a normal ground-truth box.
    TruePositive,
    /// Matched nothing usable.
    FalsePositive,
    /// Matched a suspect box: not counted.
    Ignored,
}

/// Results for one class.
#[derive(Clone, Debug, PartialEq, Default)]
pub struct ClassEval {
    /// VOC all-point average precision in `[0, 1]` (0 when the class has no normal GT box).
    pub ap: f32,
    /// Number of non-suspect ground-truth boxes.
    pub gt: usize,
    /// Number of detections of this class (all outcomes).
    pub detections: usize,
    /// True positives.
    pub tp: usize,
    /// False positives.
    pub fp: usize,
    /// Detections ignored because they matched a suspect box.
    pub ignored: usize,
    /// `(recall, precision)` at each distinct score, from the highest score down. Empty when
    /// `gt == 0`.
    pub curve: Vec<(f32, f32)>,
    /// Every counted (non-ignored) detection as `(score, is_tp)`, for [`reliability`].
    pub scored: Vec<(f32, bool)>,
}

/// The evaluation of a set of frames.
#[derive(Clone, Debug, PartialEq, Default)]
pub struct EvalReport {
    /// The IoU threshold used.
    pub iou: f32,
    /// Per class: every class named by a GT box, a detection or the modelled list.
    pub classes: BTreeMap<String, ClassEval>,
    /// Mean AP over [`EvalReport::evaluated`] (0 when that is empty).
    pub mean_ap: f32,
    /// The classes in the mean: modelled and with at least one non-suspect GT box.
    pub evaluated: Vec<String>,
}

/// Why an evaluation was refused.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum EvalError {
    /// The IoU threshold is not in `(0, 1]`.
    #[error("iou threshold must be in (0, 1] (got {0})")]
    BadIou(f32),
    /// A detection with a NaN or infinite score.
    #[error("frames[{frame}].dets[{det}].score = {score} must be finite")]
    NonFiniteScore {
        /// Frame index.
        frame: usize,
        /// Detection index in that frame.
        det: usize,
        /// The score.
        score: f32,
    },
}

/// Indices of `dets` in descending score order, ties in input order.
fn score_order(dets: &[DetBox]) -> Vec<usize> {
    let mut ix: Vec<usize> = (0..dets.len()).collect();
    ix.sort_by(|&a, &b| dets[b].score.total_cmp(&dets[a].score).then(a.cmp(&b)));
    ix
}

/// The outcome of every detection of one frame (indexed like `frame.dets`), by the rule in
/// the module docs.
pub fn match_frame(frame: &FrameEval, iou: f32) -> Vec<Outcome> {
    let mut used = vec![false; frame.gt.len()];
    let mut out = vec![Outcome::FalsePositive; frame.dets.len()];
    for i in score_order(&frame.dets) {
        let d = &frame.dets[i];
        let mut best: Option<(usize, f32)> = None;
        for (j, g) in frame.gt.iter().enumerate() {
            if used[j] || g.class != d.class {
                continue;
            }
            let o = d.bbox.iou(&g.bbox);
            if o >= iou && best.is_none_or(|(_, b)| o > b) {
                best = Some((j, o));
            }
        }
        out[i] = match best {
            None => Outcome::FalsePositive,
            Some((j, _)) if frame.gt[j].suspect => Outcome::Ignored,
            Some((j, _)) => {
                used[j] = true;
                Outcome::TruePositive
            }
        };
    }
    out
}

/// PR curve and all-point AP from `(score, is_tp)` pairs and the number of positives.
/// Returns `(ap, curve)`; with `npos == 0` it is `(0, [])`.
pub fn ap_from_scored(scored: &[(f32, bool)], npos: usize) -> (f32, Vec<(f32, f32)>) {
    if npos == 0 {
        return (0.0, Vec::new());
    }
    let mut s: Vec<(f32, bool)> = scored.to_vec();
    s.sort_by(|a, b| b.0.total_cmp(&a.0));
    let mut curve = Vec::new();
    let (mut tp, mut fp) = (0usize, 0usize);
    let mut i = 0;
    while i < s.len() {
        let score = s[i].0;
        while i < s.len() && s[i].0 == score {
            if s[i].1 {
                tp += 1;
            } else {
                fp += 1;
            }
            i += 1;
        }
        curve.push((tp as f32 / npos as f32, tp as f32 / (tp + fp) as f32));
    }
    // Precision envelope from the right, then the area of the step function.
    let mut env: Vec<f32> = curve.iter().map(|c| c.1).collect();
    for k in (0..env.len().saturating_sub(1)).rev() {
        env[k] = env[k].max(env[k + 1]);
    }
    let mut ap = 0.0f64;
    let mut prev_r = 0.0f64;
    for (k, &(r, _)) in curve.iter().enumerate() {
        ap += (r as f64 - prev_r) * env[k] as f64;
        prev_r = r as f64;
    }
    (ap as f32, curve)
}

/// Evaluate detections against ground truth at IoU threshold `iou` (use [`DEFAULT_IOU`]).
/// `modelled` lists the classes the detector claims to model; the mean AP runs over those
/// that have at least one non-suspect GT box.
pub fn evaluate(
    frames: &[FrameEval],
    iou: f32,
    modelled: &[String],
) -> Result<EvalReport, EvalError> {
    if !(iou > 0.0 && iou <= 1.0) {
        return Err(EvalError::BadIou(iou));
    }
    for (fi, f) in frames.iter().enumerate() {
        for (di, d) in f.dets.iter().enumerate() {
            if !d.score.is_finite() {
                return Err(EvalError::NonFiniteScore {
                    frame: fi,
                    det: di,
                    score: d.score,
                });
            }
        }
    }
    let mut classes: BTreeMap<String, ClassEval> = BTreeMap::new();
    for m in modelled {
        classes.entry(m.clone()).or_default();
    }
    for f in frames {
        for g in &f.gt {
            let c = classes.entry(g.class.clone()).or_default();
            if !g.suspect {
                c.gt += 1;
            }
        }
        for (d, o) in f.dets.iter().zip(match_frame(f, iou)) {
            let c = classes.entry(d.class.clone()).or_default();
            c.detections += 1;
            match o {
                Outcome::TruePositive => {
                    c.tp += 1;
                    c.scored.push((d.score, true));
                }
                Outcome::FalsePositive => {
                    c.fp += 1;
                    c.scored.push((d.score, false));
                }
                Outcome::Ignored => c.ignored += 1,
            }
        }
    }
    for c in classes.values_mut() {
        let (ap, curve) = ap_from_scored(&c.scored, c.gt);
        c.ap = ap;
        c.curve = curve;
    }
    let evaluated: Vec<String> = classes
        .iter()
        .filter(|(k, c)| c.gt > 0 && modelled.contains(k))
        .map(|(k, _)| k.clone())
        .collect();
    let mean_ap = if evaluated.is_empty() {
        0.0
    } else {
        evaluated.iter().map(|k| classes[k].ap).sum::<f32>() / evaluated.len() as f32
    };
    Ok(EvalReport {
        iou,
        classes,
        mean_ap,
        evaluated,
    })
}

/// Where a detector's unknown objects (class `unknown_class`) fall against the ground truth:
/// each frame's ground truth and its answer (classed detections and unknown objects).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct UnknownReport {
    /// Frames measured.
    pub frames: usize,
    /// Unknown objects answered.
    pub objects: usize,
    /// Of those, overlapping a ground-truth box (any class, suspect ones too) by IoU ≥ `iou`.
    pub on_truth: usize,
    /// Of those, on a ground-truth box that no classed detection of the answer overlaps by
    /// IoU ≥ `iou` (an object the classes missed, now found).
    pub on_missed_truth: usize,
    /// Non-suspect ground-truth boxes that no classed detection overlaps by IoU ≥ `iou`.
    pub missed_truth: usize,
}

/// [`UnknownReport`] of `frames` at IoU `iou`, the unknown objects being those of class
/// `unknown_class`.
pub fn unknown_report(frames: &[FrameEval], iou: f32, unknown_class: &str) -> UnknownReport {
    let mut r = UnknownReport {
        frames: frames.len(),
        ..UnknownReport::default()
    };
    for f in frames {
        let (unknown, classed): (Vec<&DetBox>, Vec<&DetBox>) =
            f.dets.iter().partition(|d| d.class == unknown_class);
        let missed = |g: &GtBox| !classed.iter().any(|d| d.bbox.iou(&g.bbox) >= iou);
        r.missed_truth += f.gt.iter().filter(|g| !g.suspect && missed(g)).count();
        for d in unknown {
            r.objects += 1;
            let on: Vec<&GtBox> = f.gt.iter().filter(|g| d.bbox.iou(&g.bbox) >= iou).collect();
            r.on_truth += usize::from(!on.is_empty());
            r.on_missed_truth += usize::from(on.iter().any(|g| missed(g)));
        }
    }
    r
}

/// The class confusion at the ground truth: for each non-suspect ground-truth box, the class
/// of the highest-scored detection overlapping it by IoU ≥ `iou` whatever its class, or
/// `None` when none does. Counts keyed by (true class, answered class). Shows what the
/// detector calls a mug when it does not call it a mug (issue 27: mugs and bowls answered as
/// `pot` or `tin`), which a per-class AP hides.
pub fn confusion(frames: &[FrameEval], iou: f32) -> BTreeMap<(String, Option<String>), usize> {
    let mut out = BTreeMap::new();
    for f in frames {
        for g in f.gt.iter().filter(|g| !g.suspect) {
            let best = f.dets.iter().filter(|d| d.bbox.iou(&g.bbox) >= iou).fold(
                None::<&DetBox>,
                |b, d| match b {
                    Some(b) if b.score >= d.score => Some(b),
                    _ => Some(d),
                },
            );
            *out.entry((g.class.clone(), best.map(|d| d.class.clone())))
                .or_default() += 1;
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn confusion_takes_the_best_scored_overlapping_class() {
        let frames = vec![FrameEval {
            gt: vec![
                gt("mug", [0.0, 0.0, 10.0, 10.0], false),
                gt("bowl", [20.0, 0.0, 30.0, 10.0], false),
                gt("mug", [40.0, 0.0, 50.0, 10.0], false),
                gt("mug", [60.0, 0.0, 70.0, 10.0], true),
            ],
            dets: vec![
                det("mug", [0.0, 0.0, 10.0, 10.0], 0.3),
                det("pot", [0.0, 0.0, 10.0, 11.0], 0.6),
                det("bowl", [20.0, 0.0, 30.0, 10.0], 0.9),
                det("tin", [20.0, 0.0, 30.0, 10.0], 0.9),
                // Overlaps the third mug by IoU 0.25 only.
                det("mug", [45.0, 0.0, 55.0, 10.0], 0.99),
                det("mug", [60.0, 0.0, 70.0, 10.0], 0.99),
            ],
        }];
        let c = confusion(&frames, 0.5);
        let key = |t: &str, a: Option<&str>| (t.to_string(), a.map(String::from));
        assert_eq!(c[&key("mug", Some("pot"))], 1);
        // Ties keep the first detection.
        assert_eq!(c[&key("bowl", Some("bowl"))], 1);
        assert_eq!(c[&key("mug", None)], 1);
        // The suspect box is not counted.
        assert_eq!(c.values().sum::<usize>(), 3);
    }

    fn gt(class: &str, b: [f32; 4], suspect: bool) -> GtBox {
        GtBox {
            class: class.into(),
            bbox: BBox::new(b[0], b[1], b[2], b[3]),
            suspect,
        }
    }
    fn det(class: &str, b: [f32; 4], score: f32) -> DetBox {
        DetBox {
            class: class.into(),
            bbox: BBox::new(b[0], b[1], b[2], b[3]),
            score,
        }
    }
    const A: [f32; 4] = [0.0, 0.0, 10.0, 10.0];
    const B: [f32; 4] = [20.0, 0.0, 30.0, 10.0];
    const FAR: [f32; 4] = [50.0, 50.0, 60.0, 60.0];

    #[test]
    fn hand_computed_ap() {
        // 2 GT; ranked TP, FP, TP: points (0.5, 1), (0.5, 0.5), (1, 2/3).
        // Envelope: 1 on (0, 0.5], 2/3 on (0.5, 1] → AP = 0.5 + 1/3.
        let f = FrameEval {
            gt: vec![gt("mug", A, false), gt("mug", B, false)],
            dets: vec![det("mug", A, 0.9), det("mug", FAR, 0.8), det("mug", B, 0.7)],
        };
        let r = evaluate(&[f], 0.5, &["mug".into()]).unwrap();
        let c = &r.classes["mug"];
        assert!((c.ap - (0.5 + 1.0 / 3.0)).abs() < 1e-6, "{}", c.ap);
        assert_eq!((c.tp, c.fp, c.gt, c.detections), (2, 1, 2, 3));
        assert_eq!(r.mean_ap, c.ap);
    }

    #[test]
    fn duplicates_are_fp_and_suspects_ignored() {
        let f = FrameEval {
            gt: vec![gt("box", A, false), gt("box", B, true)],
            dets: vec![
                det("box", A, 0.9),
                det("box", [1.0, 0.0, 11.0, 10.0], 0.8), // duplicate of A
                det("box", B, 0.7),                      // on the suspect box
                det("box", B, 0.6),                      // suspect boxes absorb all
                det("mug", A, 0.95),                     // wrong class
            ],
        };
        let o = match_frame(&f, 0.5);
        use Outcome::*;
        assert_eq!(
            o,
            vec![TruePositive, FalsePositive, Ignored, Ignored, FalsePositive]
        );
        let r = evaluate(&[f], 0.5, &["box".into(), "mug".into(), "tin".into()]).unwrap();
        assert_eq!(r.classes["box"].gt, 1);
        assert_eq!(r.classes["box"].ignored, 2);
        // mug and tin have no GT: not in the mean.
        assert_eq!(r.evaluated, vec!["box".to_string()]);
        // box: TP then FP → AP 1.
        assert!((r.mean_ap - 1.0).abs() < 1e-6);
    }

    #[test]
    fn unmodelled_classes_stay_out_of_the_mean() {
        let f = FrameEval {
            gt: vec![gt("box", A, false), gt("mug", B, false)],
            dets: vec![det("box", A, 0.9)],
        };
        let r = evaluate(&[f], 0.5, &["box".into()]).unwrap();
        assert_eq!(r.mean_ap, 1.0);
        let r = evaluate(&[r_frame()], 0.5, &["box".into(), "mug".into()]).unwrap();
        assert!((r.mean_ap - 0.5).abs() < 1e-6);
    }

    fn r_frame() -> FrameEval {
        FrameEval {
            gt: vec![gt("box", A, false), gt("mug", B, false)],
            dets: vec![det("box", A, 0.9)],
        }
    }

    #[test]
    fn bad_input_is_an_error() {
        let f = FrameEval {
            gt: vec![],
            dets: vec![det("box", A, f32::NAN)],
        };
        assert!(matches!(
            evaluate(&[f], 0.5, &[]),
            Err(EvalError::NonFiniteScore {
                frame: 0,
                det: 0,
                ..
            })
        ));
        assert_eq!(evaluate(&[], 0.0, &[]), Err(EvalError::BadIou(0.0)));
        assert!(evaluate(&[], f32::NAN, &[]).is_err());
        let r = evaluate(&[], 0.5, &[]).unwrap();
        assert_eq!(r.mean_ap, 0.0);
    }

    #[test]
    fn tie_order_does_not_change_ap() {
        // A TP and an FP tied: whichever comes first, the single point is (1, 0.5).
        let mk = |first_tp: bool| {
            let mut dets = vec![det("mug", A, 0.5), det("mug", FAR, 0.5)];
            if !first_tp {
                dets.reverse();
            }
            FrameEval {
                gt: vec![gt("mug", A, false)],
                dets,
            }
        };
        let a = evaluate(&[mk(true)], 0.5, &[]).unwrap().classes["mug"].ap;
        let b = evaluate(&[mk(false)], 0.5, &[]).unwrap().classes["mug"].ap;
        assert_eq!(a, b);
        assert!((a - 0.5).abs() < 1e-6);
    }

    /// Slow, independent matching: the greedy rule written out for the detections scoring at
    /// least `t`.
    fn oracle_counts(frames: &[FrameEval], class: &str, t: f32, iou: f32) -> (usize, usize) {
        let (mut tp, mut fp) = (0, 0);
        for f in frames {
            let mut kept: Vec<(usize, &DetBox)> = f
                .dets
                .iter()
                .enumerate()
                .filter(|(_, d)| d.score >= t && d.class == class)
                .collect();
            // Selection sort by (score desc, index asc): obviously right, slow.
            let mut order = Vec::new();
            while !kept.is_empty() {
                let mut bi = 0;
                for k in 1..kept.len() {
                    if kept[k].1.score > kept[bi].1.score {
                        bi = k;
                    }
                }
                order.push(kept.remove(bi));
            }
            let mut used = vec![false; f.gt.len()];
            for (_, d) in order {
                let cands: Vec<(usize, f32)> =
                    f.gt.iter()
                        .enumerate()
                        .filter(|(j, g)| !used[*j] && g.class == d.class)
                        .map(|(j, g)| (j, d.bbox.iou(&g.bbox)))
                        .filter(|(_, o)| *o >= iou)
                        .collect();
                let best = cands
                    .iter()
                    .fold(None::<(usize, f32)>, |acc, &(j, o)| match acc {
                        Some((_, bo)) if bo >= o => acc,
                        _ => Some((j, o)),
                    });
                match best {
                    None => fp += 1,
                    Some((j, _)) if f.gt[j].suspect => {}
                    Some((j, _)) => {
                        used[j] = true;
                        tp += 1;
                    }
                }
            }
        }
        (tp, fp)
    }

    /// AP by direct counting: threshold at every distinct score, and
    /// AP = (1/npos) · Σ_{k=1..npos} max{precision at thresholds where TP ≥ k}.
    fn oracle_ap(frames: &[FrameEval], class: &str, iou: f32) -> f32 {
        let npos = frames
            .iter()
            .flat_map(|f| &f.gt)
            .filter(|g| g.class == class && !g.suspect)
            .count();
        if npos == 0 {
            return 0.0;
        }
        let mut pts = Vec::new();
        for f in frames {
            for d in f.dets.iter().filter(|d| d.class == class) {
                let (tp, fp) = oracle_counts(frames, class, d.score, iou);
                if tp + fp > 0 {
                    pts.push((tp, tp as f64 / (tp + fp) as f64));
                }
            }
        }
        let mut ap = 0.0;
        for k in 1..=npos {
            ap += pts
                .iter()
                .filter(|(tp, _)| *tp >= k)
                .map(|p| p.1)
                .fold(0.0, f64::max);
        }
        (ap / npos as f64) as f32
    }

    fn arb_box() -> impl Strategy<Value = BBox> {
        (0..4u8, 0..3u8, 2..5u8, 2..5u8).prop_map(|(x, y, w, h)| {
            BBox::from_xywh(
                x as f32 * 2.0,
                y as f32 * 2.0,
                w as f32 * 2.0,
                h as f32 * 2.0,
            )
        })
    }
    fn arb_frame() -> impl Strategy<Value = FrameEval> {
        let cls = prop_oneof![Just("a".to_string()), Just("b".to_string())];
        let g = (cls.clone(), arb_box(), prop::bool::weighted(0.2)).prop_map(
            |(class, bbox, suspect)| GtBox {
                class,
                bbox,
                suspect,
            },
        );
        let d = (cls, arb_box(), 0..6u8).prop_map(|(class, bbox, s)| DetBox {
            class,
            bbox,
            score: s as f32 * 0.1,
        });
        (
            prop::collection::vec(g, 0..5),
            prop::collection::vec(d, 0..7),
        )
            .prop_map(|(gt, dets)| FrameEval { gt, dets })
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(64))]
        #[test]
        fn ap_matches_brute_force(frames in prop::collection::vec(arb_frame(), 1..4),
                                  iou in prop_oneof![Just(0.3f32), Just(0.5f32), Just(0.7f32)]) {
            let r = evaluate(&frames, iou, &["a".into(), "b".into()]).unwrap();
            for class in ["a", "b"] {
                let want = oracle_ap(&frames, class, iou);
                let got = r.classes.get(class).map(|c| c.ap).unwrap_or(0.0);
                prop_assert!((got - want).abs() < 1e-5, "{class}: {got} vs {want}");
                if let Some(c) = r.classes.get(class) {
                    prop_assert!((0.0..=1.0).contains(&c.ap));
                    prop_assert_eq!(c.tp + c.fp + c.ignored, c.detections);
                    prop_assert!(c.tp <= c.gt);
                }
            }
        }
    }

    #[test]
    fn unknown_report_counts_objects_on_truth_and_on_missed_truth() {
        let b = |x: f32| BBox::new(x, 0.0, x + 10.0, 10.0);
        let gt = |x: f32| GtBox {
            class: "mug".into(),
            bbox: b(x),
            suspect: false,
        };
        let det = |c: &str, x: f32| DetBox {
            class: c.into(),
            bbox: b(x),
            score: 0.5,
        };
        let frames = [FrameEval {
            gt: vec![gt(0.0), gt(20.0), gt(40.0)],
            dets: vec![
                det("mug", 0.0),
                det("object", 20.0),
                det("object", 1.0),
                det("object", 100.0),
            ],
        }];
        let r = unknown_report(&frames, 0.5, "object");
        assert_eq!(
            r,
            UnknownReport {
                frames: 1,
                objects: 3,
                on_truth: 2,
                on_missed_truth: 1,
                missed_truth: 2,
            }
        );
    }
}
