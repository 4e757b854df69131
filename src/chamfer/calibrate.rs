//! Maximum-likelihood fit of eq. 11's α0, α1 by Newton's method (IRLS).
//!
//! `p(o | d) = 1 / (1 + exp(α0 − α1·d)) = σ(β0 + β1·d)` with `β0 = −α0`, `β1 = α1`.
//! With few positive windows per class a plain fit can come out flat or with the wrong sign
//! (DESIGN.md, "Calibration"), so the fit takes an optional Gaussian penalty pulling β toward a
//! prior value (for example the fit pooled over all classes): a MAP estimate that reduces to
//! the maximum-likelihood one as the penalty goes to 0.

use super::Logistic;

/// Why a fit failed.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum CalibrateError {
    /// Positives or negatives are missing.
    #[error(
        "calibration needs both classes: {positives} positive and {negatives} negative samples"
    )]
    OneClass {
        /// Positive samples.
        positives: usize,
        /// Negative samples.
        negatives: usize,
    },
    /// A sample is NaN or infinite.
    #[error("sample {index} has a non-finite distance")]
    NonFinite {
        /// Index.
        index: usize,
    },
}

/// Fit α0, α1 to `(distance, is_object)` samples. `penalty` is `(strength, prior)`: the
/// negative log-posterior adds `strength/2 · ‖β − β_prior‖²`; use `None` for plain maximum
/// likelihood (which diverges on separable data: then a tiny penalty is applied).
pub fn fit_logistic(
    samples: &[(f32, bool)],
    penalty: Option<(f64, Logistic)>,
) -> Result<Logistic, CalibrateError> {
    let positives = samples.iter().filter(|s| s.1).count();
    let negatives = samples.len() - positives;
    if positives == 0 || negatives == 0 {
        return Err(CalibrateError::OneClass {
            positives,
            negatives,
        });
    }
    if let Some(index) = samples.iter().position(|s| !s.0.is_finite()) {
        return Err(CalibrateError::NonFinite { index });
    }
    let (strength, prior) = penalty.unwrap_or((
        1e-6,
        Logistic {
            alpha0: 0.0,
            alpha1: 0.0,
        },
    ));
    let pb = [-(prior.alpha0 as f64), prior.alpha1 as f64];
    let mut b = pb;
    for _ in 0..100 {
        // Gradient and Hessian of the negative log-posterior.
        let (mut g0, mut g1, mut h00, mut h01, mut h11) = (0.0, 0.0, 0.0, 0.0, 0.0);
        for &(d, y) in samples {
            let x = d as f64;
            let p = 1.0 / (1.0 + (-(b[0] + b[1] * x)).exp());
            let r = p - if y { 1.0 } else { 0.0 };
            g0 += r;
            g1 += r * x;
            let w = (p * (1.0 - p)).max(1e-12);
            h00 += w;
            h01 += w * x;
            h11 += w * x * x;
        }
        g0 += strength * (b[0] - pb[0]);
        g1 += strength * (b[1] - pb[1]);
        h00 += strength;
        h11 += strength;
        let det = h00 * h11 - h01 * h01;
        if det.abs() < 1e-300 {
            break;
        }
        let s0 = (h11 * g0 - h01 * g1) / det;
        let s1 = (h00 * g1 - h01 * g0) / det;
        // Damped step for robustness far from the optimum.
        let scale = (10.0 / (s0.abs() + s1.abs()).max(10.0)).min(1.0);
        b[0] -= scale * s0;
        b[1] -= scale * s1;
        if (s0.abs() + s1.abs()) * scale < 1e-10 {
            break;
        }
    }
    Ok(Logistic {
        alpha0: -b[0] as f32,
        alpha1: b[1] as f32,
    })
}

/// Mean log-likelihood of samples under a calibration (higher is better).
pub fn log_likelihood(samples: &[(f32, bool)], l: &Logistic) -> f64 {
    let mut acc = 0.0;
    for &(d, y) in samples {
        let p = (l.prob(d) as f64).clamp(1e-12, 1.0 - 1e-12);
        acc += if y { p.ln() } else { (1.0 - p).ln() };
    }
    acc / samples.len().max(1) as f64
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Oracle: plain gradient ascent on the same objective, many small steps.
    fn gradient_ascent(samples: &[(f32, bool)], strength: f64) -> [f64; 2] {
        let mut b = [0.0f64, 0.0];
        let n = samples.len() as f64;
        for _ in 0..200_000 {
            let (mut g0, mut g1) = (0.0, 0.0);
            for &(d, y) in samples {
                let x = d as f64;
                let p = 1.0 / (1.0 + (-(b[0] + b[1] * x)).exp());
                let r = (if y { 1.0 } else { 0.0 }) - p;
                g0 += r;
                g1 += r * x;
            }
            g0 -= strength * b[0];
            g1 -= strength * b[1];
            b[0] += 0.5 * g0 / n;
            b[1] += 0.5 * g1 / n;
        }
        b
    }

    fn overlapping_samples() -> Vec<(f32, bool)> {
        // Positives near small distances, negatives near large, overlapping.
        let mut s = Vec::new();
        for i in 0..40 {
            let t = i as f32 / 40.0;
            s.push((0.1 + 0.3 * t, i % 5 != 0));
            s.push((0.3 + 0.4 * t, i % 4 == 0));
        }
        s
    }

    #[test]
    fn newton_matches_gradient_ascent() {
        let s = overlapping_samples();
        let fit = fit_logistic(
            &s,
            Some((
                0.5,
                Logistic {
                    alpha0: 0.0,
                    alpha1: 0.0,
                },
            )),
        )
        .unwrap();
        let b = gradient_ascent(&s, 0.5);
        assert!(
            (-(fit.alpha0 as f64) - b[0]).abs() < 1e-3,
            "{fit:?} vs {b:?}"
        );
        assert!((fit.alpha1 as f64 - b[1]).abs() < 1e-3, "{fit:?} vs {b:?}");
        assert!(fit.alpha1 < 0.0, "probability must fall with distance");
    }

    #[test]
    fn fit_beats_default_likelihood() {
        let s = overlapping_samples();
        let fit = fit_logistic(&s, None).unwrap();
        assert!(log_likelihood(&s, &fit) >= log_likelihood(&s, &Logistic::default()));
    }

    #[test]
    fn one_class_is_an_error() {
        assert!(matches!(
            fit_logistic(&[(0.1, true)], None),
            Err(CalibrateError::OneClass { .. })
        ));
        assert!(matches!(
            fit_logistic(&[(f32::NAN, true), (0.2, false)], None),
            Err(CalibrateError::NonFinite { index: 0 })
        ));
    }

    #[test]
    fn strong_penalty_stays_at_the_prior() {
        let prior = Logistic {
            alpha0: -3.0,
            alpha1: -9.0,
        };
        let fit = fit_logistic(&[(0.1, true), (0.9, false)], Some((1e9, prior))).unwrap();
        assert!(
            (fit.alpha0 - prior.alpha0).abs() < 1e-3 && (fit.alpha1 - prior.alpha1).abs() < 1e-3
        );
    }
}
