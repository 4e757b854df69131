//! Silhouette templates, the oriented chamfer score (paper 000, eqs. 8–10) and its logistic
//! calibration (eq. 11).
//!
//! - [`template`]: exterior-contour extraction from a mask, mirroring;
//! - [`score`]: eqs. 8–10 and the reference implementation used as the test oracle;
//! - [`calibrate`]: IRLS fit of α0, α1;
//! - [`search`]: the window search (the family's [`crate::window::Scorer`]);
//! - [`build`]: templates, size prior and calibration from annotated frames.
//!
//! Like every family, this module imports only the layers below it ([`crate::window`],
//! [`crate::prior`], [`crate::raster`], [`crate::geometry`]), never the facade or the model
//! files.

pub mod build;
pub mod calibrate;
pub mod score;
pub mod search;
pub mod teach;
pub mod template;

pub use score::{ChamferParams, ChamferScore};
pub use template::{Edgel, Template};

use crate::prior::SizePrior;

/// The logistic map of eq. 11: p(o | I) = 1 / (1 + exp(α0 − α1 · d)).
///
/// With the distance `d` in `[0, 1]` (0 = perfect match), a useful fit has α1 < 0, so that
/// the probability falls as the distance grows.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Logistic {
    /// Offset α0.
    pub alpha0: f32,
    /// Slope α1 on the chamfer distance.
    pub alpha1: f32,
}

impl Logistic {
    /// p(o | I) for oriented chamfer distance `d`.
    #[inline]
    pub fn prob(&self, d: f32) -> f32 {
        1.0 / (1.0 + (self.alpha0 - self.alpha1 * d).exp())
    }

    /// The largest distance whose probability is still ≥ `p`, or `None` if no distance in
    /// `[0, 1]` reaches it. Used to stop a chamfer sum early.
    pub fn max_distance_for(&self, p: f32) -> Option<f32> {
        if p <= 0.0 {
            return Some(f32::INFINITY);
        }
        if p >= 1.0 {
            return None;
        }
        // p = 1/(1+e^(a0 - a1 d))  <=>  a0 - a1 d = ln(1/p - 1)  <=>  d = (a0 - ln(1/p - 1)) / a1
        if self.alpha1 >= 0.0 {
            // Probability does not fall with distance: no useful bound.
            return Some(f32::INFINITY);
        }
        let d = (self.alpha0 - (1.0 / p - 1.0).ln()) / self.alpha1;
        if d < 0.0 {
            None
        } else {
            Some(d)
        }
    }
}

impl Default for Logistic {
    /// An uncalibrated but sensible map: p = 0.5 at d = 0.35, falling with distance.
    fn default() -> Self {
        Logistic {
            alpha0: -3.5,
            alpha1: -10.0,
        }
    }
}

/// Everything needed to score windows for one class with silhouettes.
#[derive(Clone, Debug, PartialEq)]
pub struct ChamferModel {
    /// Class name, e.g. `mug`.
    pub class: String,
    /// Templates, mirrored copies included.
    pub templates: Vec<Template>,
    /// The real-size prior of the class.
    pub size_prior: SizePrior,
    /// Calibration of the distance to a probability.
    pub logistic: Logistic,
    /// Score settings.
    pub params: ChamferParams,
}
