//! Geometric priors of paper 001, section IV: Gaussians on a window's real size (width and
//! height, metres), the height of its centre above the support plane, and the internal spread
//! (standard deviation) of its valid depth.
//!
//! # Normalisation
//! Each prior is a *peak-normalised* Gaussian, `exp(-½ Σ z²)` over its dimensions, so it lies
//! in `(0, 1]` and the score `H2 × p(s) × p(h) × p(d)` stays in `[0, 1]` and comparable across
//! windows whatever their scale (a density would grow as σ shrinks and differ per class).
//!
//! # Missing data
//! When the data for a prior is missing (no valid depth in the window, no plane) the prior is
//! *neutral*: it takes the value a true object gets on average, `E[exp(-½ Σ z²)] = 2^(-k/2)`
//! for `k` dimensions with `z ~ N(0, 1)`: `1/√2` for height and spread, `1/2` for the 2-D
//! size. A window without depth thus neither beats nor trails a typical true object with depth
//! (the lesson in DESIGN.md: a neutral value of 1 ranked depthless windows first).

use crate::geometry::{Camera, Plane};
use crate::raster::integral::DepthIntegrals;

/// A 1-D Gaussian prior, metres.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Gaussian {
    /// Mean.
    pub mu: f32,
    /// Standard deviation (> 0).
    pub sigma: f32,
}

impl Gaussian {
    /// Standardised squared distance `z²`.
    #[inline]
    pub fn z2(&self, x: f32) -> f32 {
        let z = (x - self.mu) / self.sigma;
        z * z
    }
}

/// Neutral value of a `k`-dimensional peak-normalised Gaussian prior: the expected prior of a
/// true object, `2^(-k/2)`.
pub fn neutral(k: u32) -> f32 {
    0.5f32.powf(k as f32 / 2.0)
}

/// The class's three priors; `None` = not fitted (the prior is then always 1 and has no
/// effect — different from *neutral*, which is per-window missing data).
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct GeometricPriors {
    /// Real (width, height) of the window, metres.
    pub size: Option<[Gaussian; 2]>,
    /// Height of the window centre above the support plane, metres.
    pub height: Option<Gaussian>,
    /// Std of valid depth inside the window, metres.
    pub spread: Option<Gaussian>,
}

/// Which priors to apply (for ablations).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct PriorSwitches {
    /// Size prior.
    pub size: bool,
    /// Height-above-plane prior.
    pub height: bool,
    /// Internal-spread prior.
    pub spread: bool,
}

impl Default for PriorSwitches {
    fn default() -> Self {
        PriorSwitches::ALL
    }
}

impl PriorSwitches {
    /// All on.
    pub const ALL: PriorSwitches = PriorSwitches {
        size: true,
        height: true,
        spread: true,
    };
    /// All off.
    pub const NONE: PriorSwitches = PriorSwitches {
        size: false,
        height: false,
        spread: false,
    };
}

/// What depth says about a window; `None` where the data is missing.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct WindowGeometry {
    /// Depth used (mean valid depth of the inner box), metres.
    pub depth_m: Option<f32>,
    /// Real width, metres.
    pub width_m: Option<f32>,
    /// Real height, metres.
    pub height_m: Option<f32>,
    /// Height of the centre above the plane, metres.
    pub above_plane_m: Option<f32>,
    /// Std of valid depth in the whole window, metres.
    pub spread_m: Option<f32>,
    /// Valid fraction of the inner box.
    pub valid_fraction: f32,
}

/// How a window's geometry is measured.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MeasureParams {
    /// The depth of a window is the mean valid depth of its central box scaled by this (the
    /// centre is more likely on the object than the corners).
    pub inner_gamma: f32,
    /// Minimum valid fraction of a box for its depth statistics to count as present.
    pub min_valid_fraction: f32,
}

impl Default for MeasureParams {
    fn default() -> Self {
        MeasureParams {
            inner_gamma: 0.5,
            min_valid_fraction: 0.25,
        }
    }
}

/// Measure window `[x0, x1) × [y0, y1)` (pixels).
pub fn measure(
    depth: Option<&DepthIntegrals>,
    camera: &Camera,
    plane: Option<&Plane>,
    (x0, y0, x1, y1): (usize, usize, usize, usize),
    p: &MeasureParams,
) -> WindowGeometry {
    let Some(di) = depth else {
        return WindowGeometry::default();
    };
    let (w, h) = ((x1 - x0) as f32, (y1 - y0) as f32);
    let (cx, cy) = (0.5 * (x0 + x1) as f32, 0.5 * (y0 + y1) as f32);
    let (iw, ih) = (0.5 * w * p.inner_gamma, 0.5 * h * p.inner_gamma);
    let ix0 = (cx - iw).round().max(x0 as f32) as usize;
    let iy0 = (cy - ih).round().max(y0 as f32) as usize;
    let ix1 = ((cx + iw).round() as usize).clamp(ix0 + 1, x1.max(ix0 + 1));
    let iy1 = ((cy + ih).round() as usize).clamp(iy0 + 1, y1.max(iy0 + 1));
    let inner = di.stats(ix0, iy0, ix1, iy1);
    let valid_fraction = if inner.area > 0.0 {
        (inner.count / inner.area) as f32
    } else {
        0.0
    };
    let mut g = WindowGeometry {
        valid_fraction,
        ..Default::default()
    };
    if valid_fraction >= p.min_valid_fraction && inner.count > 0.0 {
        let z = inner.mean as f32;
        g.depth_m = Some(z);
        g.width_m = Some(w * z / camera.fx);
        g.height_m = Some(h * z / camera.fy);
        if let Some(pl) = plane {
            g.above_plane_m = Some(pl.height(camera.backproject(cx, cy, z)));
        }
    }
    let whole = di.stats(x0, y0, x1, y1);
    if whole.area > 0.0
        && whole.count / whole.area >= p.min_valid_fraction as f64
        && whole.count >= 2.0
    {
        g.spread_m = Some(whole.std as f32);
    }
    g
}

/// The value of each prior for one window, and their product.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PriorValues {
    /// p(s).
    pub size: f32,
    /// p(h).
    pub height: f32,
    /// p(d).
    pub spread: f32,
}

impl PriorValues {
    /// p(s) · p(h) · p(d), in `(0, 1]`.
    pub fn product(&self) -> f32 {
        self.size * self.height * self.spread
    }
}

impl GeometricPriors {
    /// Evaluate the switched-on, fitted priors on `g`; the others are 1.
    pub fn evaluate(&self, g: &WindowGeometry, on: PriorSwitches) -> PriorValues {
        let size = match (on.size, &self.size) {
            (true, Some([gw, gh])) => match (g.width_m, g.height_m) {
                (Some(w), Some(h)) => (-0.5 * (gw.z2(w) + gh.z2(h))).exp(),
                _ => neutral(2),
            },
            _ => 1.0,
        };
        let one = |sw: bool, prior: &Option<Gaussian>, x: Option<f32>| match (sw, prior) {
            (true, Some(gs)) => match x {
                Some(x) => (-0.5 * gs.z2(x)).exp(),
                None => neutral(1),
            },
            _ => 1.0,
        };
        PriorValues {
            size,
            height: one(on.height, &self.height, g.above_plane_m),
            spread: one(on.spread, &self.spread, g.spread_m),
        }
    }
}

/// Floors on the fitted σ, as fractions of μ and in metres: the prior must cover the class,
/// not the few instances in a training set (mosd-learn has essentially one object per class;
/// its fitted σ of mug height is 2 mm).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FitParams {
    /// σ_size ≥ this × μ_size. 0.2: household objects of one class (mugs 8–12 cm, cereal
    /// cartons 20–30 cm) vary by roughly ±20 % around their mean.
    pub size_rel_floor: f32,
    /// σ_height ≥ this × |μ_height| …
    pub height_rel_floor: f32,
    /// … and ≥ this many metres (plane noise and table clutter: 2 cm).
    pub height_abs_floor_m: f32,
    /// σ_spread ≥ this × μ_spread …
    pub spread_rel_floor: f32,
    /// … and ≥ this many metres (Kinect depth noise at 1 m is about 3 mm; 5 mm).
    pub spread_abs_floor_m: f32,
}

impl Default for FitParams {
    fn default() -> Self {
        FitParams {
            size_rel_floor: 0.2,
            height_rel_floor: 0.25,
            height_abs_floor_m: 0.02,
            spread_rel_floor: 0.3,
            spread_abs_floor_m: 0.005,
        }
    }
}

fn fit1(xs: &[f32], rel: f32, abs: f32) -> Option<Gaussian> {
    let xs: Vec<f64> = xs
        .iter()
        .filter(|v| v.is_finite())
        .map(|&v| v as f64)
        .collect();
    if xs.is_empty() {
        return None;
    }
    let n = xs.len() as f64;
    let mu = xs.iter().sum::<f64>() / n;
    let sd = if xs.len() > 1 {
        (xs.iter().map(|v| (v - mu) * (v - mu)).sum::<f64>() / (n - 1.0)).sqrt()
    } else {
        0.0
    };
    let sigma = sd.max(rel as f64 * mu.abs()).max(abs as f64).max(1e-4);
    Some(Gaussian {
        mu: mu as f32,
        sigma: sigma as f32,
    })
}

/// Fit the priors from the class's training boxes' geometries. A prior with no measured box is
/// left unfitted (`None`).
pub fn fit(samples: &[WindowGeometry], p: &FitParams) -> GeometricPriors {
    let ws: Vec<f32> = samples.iter().filter_map(|g| g.width_m).collect();
    let hs: Vec<f32> = samples.iter().filter_map(|g| g.height_m).collect();
    let size = match (
        fit1(&ws, p.size_rel_floor, 0.0),
        fit1(&hs, p.size_rel_floor, 0.0),
    ) {
        (Some(a), Some(b)) => Some([a, b]),
        _ => None,
    };
    let ah: Vec<f32> = samples.iter().filter_map(|g| g.above_plane_m).collect();
    let sp: Vec<f32> = samples.iter().filter_map(|g| g.spread_m).collect();
    GeometricPriors {
        size,
        height: fit1(&ah, p.height_rel_floor, p.height_abs_floor_m),
        spread: fit1(&sp, p.spread_rel_floor, p.spread_abs_floor_m),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scene::plane::SplitMix;

    fn normal(r: &mut SplitMix) -> f32 {
        // Box–Muller.
        let u1 = r.unit().max(1e-12);
        let u2 = r.unit();
        ((-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()) as f32
    }

    fn priors() -> GeometricPriors {
        GeometricPriors {
            size: Some([
                Gaussian {
                    mu: 0.1,
                    sigma: 0.02,
                },
                Gaussian {
                    mu: 0.12,
                    sigma: 0.03,
                },
            ]),
            height: Some(Gaussian {
                mu: 0.06,
                sigma: 0.02,
            }),
            spread: Some(Gaussian {
                mu: 0.02,
                sigma: 0.006,
            }),
        }
    }

    #[test]
    fn neutral_equals_the_expected_prior_of_a_true_object() {
        // Draw true objects from the fitted Gaussians: the mean prior of windows *with* data
        // must match the neutral value given to windows *without* it, per prior.
        let pr = priors();
        let mut r = SplitMix(42);
        let n = 40_000;
        let (mut s, mut h, mut d) = (0.0f64, 0.0f64, 0.0f64);
        for _ in 0..n {
            let [gw, gh] = pr.size.unwrap();
            let g = WindowGeometry {
                width_m: Some(gw.mu + gw.sigma * normal(&mut r)),
                height_m: Some(gh.mu + gh.sigma * normal(&mut r)),
                above_plane_m: Some(
                    pr.height.unwrap().mu + pr.height.unwrap().sigma * normal(&mut r),
                ),
                spread_m: Some(pr.spread.unwrap().mu + pr.spread.unwrap().sigma * normal(&mut r)),
                ..Default::default()
            };
            let v = pr.evaluate(&g, PriorSwitches::ALL);
            s += v.size as f64;
            h += v.height as f64;
            d += v.spread as f64;
        }
        let missing = pr.evaluate(&WindowGeometry::default(), PriorSwitches::ALL);
        for (mean, neutral) in [
            (s / n as f64, missing.size),
            (h / n as f64, missing.height),
            (d / n as f64, missing.spread),
        ] {
            assert!((mean - neutral as f64).abs() < 0.01, "{mean} vs {neutral}");
        }
        // And the neutral value never beats a well-matching window.
        let perfect = WindowGeometry {
            width_m: Some(0.1),
            height_m: Some(0.12),
            above_plane_m: Some(0.06),
            spread_m: Some(0.02),
            ..Default::default()
        };
        assert!(missing.product() < pr.evaluate(&perfect, PriorSwitches::ALL).product());
    }

    #[test]
    fn switches_and_unfitted_priors_are_one() {
        let pr = priors();
        let far = WindowGeometry {
            width_m: Some(1.0),
            height_m: Some(1.0),
            above_plane_m: Some(1.0),
            spread_m: Some(1.0),
            ..Default::default()
        };
        assert!(pr.evaluate(&far, PriorSwitches::ALL).product() < 1e-6);
        assert_eq!(pr.evaluate(&far, PriorSwitches::NONE).product(), 1.0);
        let only_h = PriorSwitches {
            size: false,
            height: true,
            spread: false,
        };
        let v = pr.evaluate(&far, only_h);
        assert_eq!((v.size, v.spread), (1.0, 1.0));
        assert!(v.height < 1e-6);
        assert_eq!(
            GeometricPriors::default()
                .evaluate(&far, PriorSwitches::ALL)
                .product(),
            1.0
        );
    }

    #[test]
    fn fit_floors_sigma_at_the_class_spread() {
        let g = |w: f32| WindowGeometry {
            width_m: Some(w),
            height_m: Some(2.0 * w),
            above_plane_m: Some(0.05),
            spread_m: Some(0.01),
            ..Default::default()
        };
        let f = fit(&[g(0.1), g(0.1001), g(0.0999)], &FitParams::default());
        let [w, h] = f.size.unwrap();
        assert!((w.mu - 0.1).abs() < 1e-4 && (w.sigma - 0.02).abs() < 1e-5);
        assert!((h.sigma - 0.04).abs() < 1e-5);
        assert!((f.height.unwrap().sigma - 0.02).abs() < 1e-6);
        assert!((f.spread.unwrap().sigma - 0.005).abs() < 1e-6);
        assert_eq!(
            fit(&[WindowGeometry::default()], &FitParams::default()),
            GeometricPriors::default()
        );
    }
}
