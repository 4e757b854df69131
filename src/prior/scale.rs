//! The scale prior of paper 000 (§II-A): how well a window's image scale agrees with its depth.
//!
//! For a window of image scale `s_θ` pixels (its height or width, whichever the class's size
//! prior measures), `f_θ` is the mean of the valid depths in the inner γ = 0.8 box (eq. 7).
//! A class of real size `s ~ N(μ_s, σ_s)` at depth `f_θ` projects to `s_θ = f·s / f_θ`, so
//! `p(f_θ | o, θ) = N(f_θ; f·μ_s / s_θ, f·σ_s / s_θ)`. Its standardised deviation equals that
//! of the implied real size `f_θ · s_θ / f` against `N(μ_s, σ_s)`, which is how it is computed.
//! The non-planar correction (β·μ_s added to the mean) is ignored: it is small for table-top
//! objects, as the paper notes.

use super::{SizeDimension, SizePrior};
use crate::raster::integral::DepthStats;

/// Which value of the Gaussian multiplies the appearance probability.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PriorForm {
    /// The density itself, `N(f_θ; μ_f, σ_f)` in 1/metres, as paper 000 writes it. Scores are
    /// then not bounded by 1 and not comparable across depths (σ_f shrinks with s_θ).
    Density,
    /// The likelihood relative to the mode, `exp(−z²/2)` in `[0, 1]`: the score stays a
    /// probability-like number and one `min_score` means the same at every depth.
    PeakNormalized,
}

impl PriorForm {
    /// `density` or `peak`.
    pub fn name(&self) -> &'static str {
        match self {
            PriorForm::Density => "density",
            PriorForm::PeakNormalized => "peak",
        }
    }
}

/// `E[exp(−z²/2)]` for `z ~ N(0, 1)`, i.e. `1/√2`: the average peak-normalised prior of a true
/// object. Windows without usable depth get this value, so that missing depth neither helps
/// nor hurts a true object on average (a neutral of 1 would rank every depthless window above
/// nearly every window with depth).
pub const NEUTRAL_PEAK: f32 = std::f32::consts::FRAC_1_SQRT_2;

/// The scale prior of one class.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ScalePrior {
    /// The class's real-size prior.
    pub size: SizePrior,
    /// Density or peak-normalised.
    pub form: PriorForm,
    /// Below this fraction of valid pixels in the inner box, the depth is not trusted and the
    /// prior is neutral.
    pub min_valid_fraction: f32,
    /// … and below this many valid pixels.
    pub min_valid_pixels: f64,
}

/// The prior's verdict on one window.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PriorEval {
    /// The multiplier: density, peak-normalised value, or the neutral value.
    pub value: f32,
    /// Standardised deviation `(s_implied − μ_s) / σ_s`, when depth was usable.
    pub z: Option<f32>,
    /// `f_θ`, metres, when depth was usable.
    pub depth_m: Option<f32>,
    /// Implied real size of the measured dimension, metres, when depth was usable.
    pub size_m: Option<f32>,
    /// Fraction of the inner box with valid depth.
    pub valid_fraction: f32,
}

impl ScalePrior {
    /// A prior with the default trust thresholds (10 % and 16 valid pixels).
    pub fn new(size: SizePrior, form: PriorForm) -> ScalePrior {
        ScalePrior {
            size,
            form,
            min_valid_fraction: 0.10,
            min_valid_pixels: 16.0,
        }
    }

    /// The image scale `s_θ` (pixels) and focal length (pixels) for a `w × h` window.
    #[inline]
    pub fn scale_and_focal(&self, w: f32, h: f32, fx: f32, fy: f32) -> (f32, f32) {
        match self.size.dimension {
            SizeDimension::Height => (h, fy),
            SizeDimension::Width => (w, fx),
        }
    }

    /// The neutral multiplier for a window of scale `s_theta` (pixels) and focal length `focal`.
    pub fn neutral(&self, s_theta: f32, focal: f32) -> f32 {
        match self.form {
            PriorForm::PeakNormalized => NEUTRAL_PEAK,
            PriorForm::Density => NEUTRAL_PEAK * self.peak_density(s_theta, focal),
        }
    }

    fn peak_density(&self, s_theta: f32, focal: f32) -> f32 {
        let sigma_f = focal * self.size.sigma_m / s_theta;
        1.0 / ((2.0 * std::f32::consts::PI).sqrt() * sigma_f)
    }

    /// Evaluate the prior for a window of scale `s_theta` pixels whose inner box has depth
    /// statistics `inner`, with focal length `focal` pixels along the measured dimension.
    pub fn eval(&self, inner: &DepthStats, s_theta: f32, focal: f32) -> PriorEval {
        let valid_fraction = if inner.area > 0.0 {
            (inner.count / inner.area) as f32
        } else {
            0.0
        };
        if inner.count < self.min_valid_pixels || valid_fraction < self.min_valid_fraction {
            return PriorEval {
                value: self.neutral(s_theta, focal),
                z: None,
                depth_m: None,
                size_m: None,
                valid_fraction,
            };
        }
        let f = inner.mean as f32;
        let size = f * s_theta / focal;
        let z = (size - self.size.mu_m) / self.size.sigma_m;
        let peak = (-0.5 * z * z).exp();
        let value = match self.form {
            PriorForm::PeakNormalized => peak,
            PriorForm::Density => peak * self.peak_density(s_theta, focal),
        };
        PriorEval {
            value,
            z: Some(z),
            depth_m: Some(f),
            size_m: Some(size),
            valid_fraction,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn stats(mean: f64, count: f64, area: f64) -> DepthStats {
        DepthStats {
            count,
            area,
            mean,
            std: 0.0,
        }
    }

    fn prior(form: PriorForm) -> ScalePrior {
        ScalePrior::new(
            SizePrior {
                dimension: SizeDimension::Height,
                mu_m: 0.1,
                sigma_m: 0.02,
            },
            form,
        )
    }

    /// The paper's form, written out: N(f; f·μ/s, f·σ/s).
    fn paper_density(f_theta: f32, s_theta: f32, focal: f32, mu: f32, sigma: f32) -> f32 {
        let m = focal * mu / s_theta;
        let s = focal * sigma / s_theta;
        (-(f_theta - m).powi(2) / (2.0 * s * s)).exp() / ((2.0 * std::f32::consts::PI).sqrt() * s)
    }

    #[test]
    fn density_matches_the_paper_formula() {
        let p = prior(PriorForm::Density);
        for &(f, s) in &[(1.0f32, 52.5f32), (1.3, 52.5), (0.8, 40.0), (2.0, 30.0)] {
            let e = p.eval(&stats(f as f64, 100.0, 100.0), s, 525.0);
            let want = paper_density(f, s, 525.0, 0.1, 0.02);
            assert!(
                (e.value - want).abs() <= 1e-4 * want.max(1.0),
                "{f} {s}: {} vs {want}",
                e.value
            );
        }
    }

    #[test]
    fn peak_is_one_at_the_mode_and_falls_off() {
        let p = prior(PriorForm::PeakNormalized);
        // 0.1 m at 1 m with f = 525 px is 52.5 px.
        let e = p.eval(&stats(1.0, 100.0, 100.0), 52.5, 525.0);
        assert!((e.value - 1.0).abs() < 1e-5);
        assert!((e.size_m.unwrap() - 0.1).abs() < 1e-6);
        let far = p.eval(&stats(2.0, 100.0, 100.0), 52.5, 525.0);
        assert!(far.value < 1e-5, "implied 0.2 m is 5 σ away");
        assert!((far.z.unwrap() - 5.0).abs() < 1e-4);
    }

    #[test]
    fn missing_depth_is_neutral_not_favoured() {
        let p = prior(PriorForm::PeakNormalized);
        let e = p.eval(&stats(0.0, 0.0, 400.0), 52.5, 525.0);
        assert_eq!(e.value, NEUTRAL_PEAK);
        assert!(e.depth_m.is_none());
        // Too few valid pixels is also neutral.
        let e = p.eval(&stats(1.0, 10.0, 400.0), 52.5, 525.0);
        assert_eq!(e.value, NEUTRAL_PEAK);
        assert!((e.valid_fraction - 0.025).abs() < 1e-6);
    }

    #[test]
    fn neutral_equals_the_mean_prior_of_a_true_object() {
        // Monte Carlo over true objects whose implied size is drawn from the prior itself:
        // the mean multiplier must match the neutral value, so missing depth is neither a
        // reward nor a penalty. Deterministic quasi-random normal draws via the inverse CDF
        // of a stratified grid.
        let p = prior(PriorForm::PeakNormalized);
        let n = 20_000;
        let mut acc = 0.0f64;
        for i in 0..n {
            let u = (i as f64 + 0.5) / n as f64;
            let z = inv_norm_cdf(u) as f32;
            let size = 0.1 + 0.02 * z;
            let f = size * 525.0 / 52.5;
            acc += p.eval(&stats(f as f64, 100.0, 100.0), 52.5, 525.0).value as f64;
        }
        let mean = acc / n as f64;
        assert!(
            (mean - NEUTRAL_PEAK as f64).abs() < 2e-3,
            "mean prior {mean}"
        );
    }

    /// Acklam's rational approximation of the standard normal quantile (|error| < 1.2e-9).
    fn inv_norm_cdf(p: f64) -> f64 {
        let a = [
            -3.969683028665376e1,
            2.209460984245205e2,
            -2.759285104469687e2,
            1.383577518672690e2,
            -3.066479806614716e1,
            2.506628277459239,
        ];
        let b = [
            -5.447609879822406e1,
            1.615858368580409e2,
            -1.556989798598866e2,
            6.680131188771972e1,
            -1.328068155288572e1,
        ];
        let c = [
            -7.784894002430293e-3,
            -3.223964580411365e-1,
            -2.400758277161838,
            -2.549732539343734,
            4.374664141464968,
            2.938163982698783,
        ];
        let d = [
            7.784695709041462e-3,
            3.224671290700398e-1,
            2.445134137142996,
            3.754408661907416,
        ];
        let pl = 0.02425;
        if p < pl {
            let q = (-2.0 * p.ln()).sqrt();
            (((((c[0] * q + c[1]) * q + c[2]) * q + c[3]) * q + c[4]) * q + c[5])
                / ((((d[0] * q + d[1]) * q + d[2]) * q + d[3]) * q + 1.0)
        } else if p <= 1.0 - pl {
            let q = p - 0.5;
            let r = q * q;
            (((((a[0] * r + a[1]) * r + a[2]) * r + a[3]) * r + a[4]) * r + a[5]) * q
                / (((((b[0] * r + b[1]) * r + b[2]) * r + b[3]) * r + b[4]) * r + 1.0)
        } else {
            -inv_norm_cdf(1.0 - p)
        }
    }
}
