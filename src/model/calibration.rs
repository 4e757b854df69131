//! Score calibration: one monotone map per model from its raw score (appearance × prior) to
//! the precision observed at that score on held-out frames, so that one `min_score` means the
//! same for every class and both detector families.
//!
//! Platt scaling on the logit: `p = σ(a + b · logit(s))`, `b > 0`, with `s` clamped to
//! `[EPS, 1 − EPS]`. `a = 0, b = 1` is the identity. The map is strictly increasing, so
//! a model's own ranking (and its per-class AP) is unchanged; what changes is how its scores
//! compare with other models' scores and what a threshold means.
//!
//! Fitted by `depthprior eval --folds K --fit-score-calibration FILE` on the cross-validated
//! detections (never on the frames the models were built from), each model's fit pulled
//! toward the fit pooled over all models.
//!
//! # What the map reads ([`CalibrationInput`])
//! By default the raw score, appearance × prior. A map fitted with `eval
//! --calibrate-before-prior` reads the classifier's probability alone, and the prior
//! multiplies the calibrated probability after it: `cal(p) × prior` (issue 27, item 5). A map
//! fitted on the raw score absorbs the size prior of the training instances, so an instance
//! of another size is punished twice, by the prior and by the map fitted where the prior was
//! high; a map fitted before the prior learns only what the classifier's probability means.

use crate::chamfer::calibrate::{fit_logistic, CalibrateError};
use crate::chamfer::Logistic;

/// Scores are clamped into `[EPS, 1 − EPS]` before the logit.
pub const EPS: f32 = 1e-4;

/// Smallest slope accepted: a flatter map would make every score look alike.
pub const MIN_SLOPE: f32 = 0.05;

/// `p = σ(a + b · logit(s))`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ScoreCalibration {
    /// Offset.
    pub a: f32,
    /// Slope on the logit of the raw score (≥ [`MIN_SLOPE`]).
    pub b: f32,
    /// What `s` is: the raw score, or the classifier's probability before the prior.
    pub input: CalibrationInput,
}

/// What a [`ScoreCalibration`] maps (file field `score_calibration.input`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum CalibrationInput {
    /// The raw score, appearance × prior: `cal(p × prior)`. Every file before session 18.
    #[default]
    Score,
    /// The classifier's probability; the prior multiplies the result: `cal(p) × prior`.
    Appearance,
}

impl CalibrationInput {
    /// Its name in a file: `score` or `appearance`.
    pub fn name(self) -> &'static str {
        match self {
            CalibrationInput::Score => "score",
            CalibrationInput::Appearance => "appearance",
        }
    }

    /// The input named `s`, if any.
    pub fn parse(s: &str) -> Option<CalibrationInput> {
        match s {
            "score" => Some(CalibrationInput::Score),
            "appearance" => Some(CalibrationInput::Appearance),
            _ => None,
        }
    }
}

fn logit(s: f32) -> f32 {
    let s = s.clamp(EPS, 1.0 - EPS);
    (s / (1.0 - s)).ln()
}

fn sigmoid(z: f32) -> f32 {
    1.0 / (1.0 + (-z).exp())
}

impl ScoreCalibration {
    /// The identity map.
    pub const IDENTITY: ScoreCalibration = ScoreCalibration {
        a: 0.0,
        b: 1.0,
        input: CalibrationInput::Score,
    };

    /// A map of the raw score, if both numbers are finite and the slope is at least
    /// [`MIN_SLOPE`].
    pub fn new(a: f32, b: f32) -> Option<ScoreCalibration> {
        (a.is_finite() && b.is_finite() && b >= MIN_SLOPE).then_some(ScoreCalibration {
            a,
            b,
            input: CalibrationInput::Score,
        })
    }

    /// The same map, reading `input`.
    pub fn with_input(self, input: CalibrationInput) -> ScoreCalibration {
        ScoreCalibration { input, ..self }
    }

    /// The calibrated score of a candidate whose raw score is `score`, its classifier's
    /// probability `appearance` and its prior `prior` (`score = appearance × prior`):
    /// `cal(score)`, or `cal(appearance) × prior` for a map of the appearance.
    #[inline]
    pub fn calibrate(&self, score: f32, appearance: f32, prior: f32) -> f32 {
        match self.input {
            CalibrationInput::Score => self.apply(score),
            CalibrationInput::Appearance => self.apply(appearance) * prior,
        }
    }

    /// A raw score below which no candidate's [`ScoreCalibration::calibrate`] reaches `p`, for
    /// pruning: [`ScoreCalibration::raw_threshold`] for a map of the raw score. For a map of
    /// the appearance, `cal(a) × prior ≥ p` with both factors at most 1 needs `prior ≥ p` and
    /// `a ≥ cal⁻¹(p)`, so `a × prior ≥ cal⁻¹(p) × p`: a looser bound, never a lost candidate.
    pub fn raw_bound(&self, p: f32) -> f32 {
        match self.input {
            CalibrationInput::Score => self.raw_threshold(p),
            CalibrationInput::Appearance => {
                let t = self.raw_threshold(p);
                if t.is_finite() {
                    t * p.clamp(0.0, 1.0)
                } else {
                    t
                }
            }
        }
    }

    /// Calibrated score of a raw score in `[0, 1]`.
    #[inline]
    pub fn apply(&self, s: f32) -> f32 {
        sigmoid(self.a + self.b * logit(s))
    }

    /// The smallest raw score whose calibrated score reaches `p` (0 when every score does,
    /// above 1 when none does). The search prunes with it, so that calibrated thresholds
    /// prune exactly as raw ones do.
    pub fn raw_threshold(&self, p: f32) -> f32 {
        if p <= self.apply(0.0) {
            return 0.0;
        }
        if p > self.apply(1.0) {
            return f32::INFINITY;
        }
        let p = p.clamp(1e-7, 1.0 - 1e-7);
        let z = ((p / (1.0 - p)).ln() - self.a) / self.b;
        // Round down a hair: the caller re-checks the calibrated score, so a threshold that is
        // slightly low costs a few scored windows, never a lost detection.
        (sigmoid(z) - 1e-6).max(0.0)
    }
}

/// Fit `a, b` to `(raw score, is true positive)` samples by maximum likelihood (IRLS),
/// optionally pulled toward `prior` with Gaussian penalty `strength`. The slope is floored at
/// [`MIN_SLOPE`].
pub fn fit(
    samples: &[(f32, bool)],
    penalty: Option<(f64, ScoreCalibration)>,
) -> Result<ScoreCalibration, CalibrateError> {
    // The logistic of the chamfer module is p = 1 / (1 + exp(α0 − α1 x)) = σ(α1 x − α0).
    let xs: Vec<(f32, bool)> = samples.iter().map(|&(s, y)| (logit(s), y)).collect();
    let pen = penalty.map(|(k, c)| {
        (
            k,
            Logistic {
                alpha0: -c.a,
                alpha1: c.b,
            },
        )
    });
    let l = fit_logistic(&xs, pen)?;
    Ok(ScoreCalibration {
        a: -l.alpha0,
        b: l.alpha1.max(MIN_SLOPE),
        input: CalibrationInput::Score,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn identity_is_the_identity() {
        for s in [0.001f32, 0.1, 0.5, 0.9, 0.999] {
            assert!((ScoreCalibration::IDENTITY.apply(s) - s).abs() < 1e-5);
        }
    }

    #[test]
    fn fit_recovers_a_known_map() {
        // Samples drawn on a grid with the exact expected fraction of positives.
        let truth = ScoreCalibration::new(-1.0, 2.0).unwrap();
        let mut samples = Vec::new();
        for i in 1..100 {
            let s = i as f32 / 100.0;
            let p = truth.apply(s);
            let n = 200;
            let pos = (p * n as f32).round() as usize;
            samples.extend((0..n).map(|k| (s, k < pos)));
        }
        let c = fit(&samples, None).unwrap();
        assert!((c.a - truth.a).abs() < 0.05, "{c:?}");
        assert!((c.b - truth.b).abs() < 0.05, "{c:?}");
    }

    #[test]
    fn a_map_of_the_appearance_applies_the_prior_after_it() {
        let c = ScoreCalibration::new(-1.0, 2.0).unwrap();
        let before = c.with_input(CalibrationInput::Appearance);
        // cal(p × prior) against cal(p) × prior.
        assert!((c.calibrate(0.8 * 0.5, 0.8, 0.5) - c.apply(0.4)).abs() < 1e-7);
        assert!((before.calibrate(0.4, 0.8, 0.5) - c.apply(0.8) * 0.5).abs() < 1e-7);
        // A prior of 1 gives the same score either way; names round-trip.
        assert!((before.calibrate(0.8, 0.8, 1.0) - c.calibrate(0.8, 0.8, 1.0)).abs() < 1e-7);
        for i in [CalibrationInput::Score, CalibrationInput::Appearance] {
            assert_eq!(CalibrationInput::parse(i.name()), Some(i));
        }
        assert_eq!(CalibrationInput::parse("raw"), None);
    }

    #[test]
    fn slope_is_floored_and_new_validates() {
        // Scores that say nothing: positives and negatives at the same scores.
        let samples: Vec<(f32, bool)> = (0..100)
            .map(|i| ((i % 10) as f32 / 10.0 + 0.05, i % 2 == 0))
            .collect();
        assert!(fit(&samples, None).unwrap().b >= MIN_SLOPE);
        assert!(ScoreCalibration::new(0.0, 0.0).is_none());
        assert!(ScoreCalibration::new(f32::NAN, 1.0).is_none());
        assert!(ScoreCalibration::new(0.3, 1.0).is_some());
    }

    proptest! {
        #[test]
        fn raw_threshold_is_the_inverse(a in -4.0f32..4.0, b in 0.05f32..5.0, p in 0.0f32..1.0, s in 0.0f32..1.0) {
            let c = ScoreCalibration::new(a, b).unwrap();
            let t = c.raw_threshold(p);
            // Every raw score at or above the threshold reaches p; anything clearly below
            // does not (except where every score reaches it).
            if s >= t {
                prop_assert!(c.apply(s) >= p - 1e-5, "s {s} t {t} apply {}", c.apply(s));
            }
            if t > 0.0 && t.is_finite() && s < t - 1e-3 {
                prop_assert!(c.apply(s) < p + 1e-5);
            }
            if t.is_infinite() {
                prop_assert!(c.apply(1.0) < p);
            }
            // Monotone.
            prop_assert!(c.apply(s) <= c.apply((s + 0.01).min(1.0)) + 1e-7);
        }

        #[test]
        fn raw_bound_never_prunes_a_candidate_that_reaches_p(
            a in -4.0f32..4.0, b in 0.05f32..5.0, p in 0.0f32..1.0,
            app in 0.0f32..1.0, prior in 0.0f32..1.0,
        ) {
            for input in [CalibrationInput::Score, CalibrationInput::Appearance] {
                let c = ScoreCalibration::new(a, b).unwrap().with_input(input);
                let raw = app * prior;
                // The oracle: the calibrated score itself. Whatever reaches p is not pruned.
                if c.calibrate(raw, app, prior) >= p {
                    prop_assert!(raw >= c.raw_bound(p), "{input:?} raw {raw} bound {}", c.raw_bound(p));
                }
            }
        }
    }
}
