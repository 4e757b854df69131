//! The oriented chamfer score, paper 000 eqs. 8–10.
//!
//! For template `T` placed in a window of height `h` pixels, with `d_t` the distance from the
//! edgel's pixel to the nearest image edgel `x_e` and `φ` orientations modulo π:
//!
//! - eq. 8, truncated chamfer: `cham = (1/|T|) Σ min(τ, d_t / h) / τ`;
//! - eq. 9, orientation: `orient = 2/(π|T|) · (|T̄′| + Σ_{t∈T′} Δφ_t)`, with
//!   `T′ = { t : d_t / h < τ }` and `T̄′` the rest;
//! - eq. 10: `d = (1 − λ)·cham + λ·orient`.
//!
//! Choices the paper leaves open, made here:
//! - **Scale invariance.** Distances are measured relative to the window's height `h`, so τ
//!   (0.15) is a fraction of the object's size and the score of a window does not depend on
//!   how large the object appears. The template is scaled to the window, never the image.
//! - **Normalisation.** The chamfer term is divided by τ so that it lies in `[0, 1]`, like the
//!   orientation term; `d` is then in `[0, 1]` too.
//! - **Orientation difference.** `Δφ` is the angular distance modulo π,
//!   `min(|φ_t − φ_e|, π − |φ_t − φ_e|) ∈ [0, π/2]`, so `2Δφ/π ∈ [0, 1]`. Eq. 9 is kept
//!   exactly as printed otherwise: an edgel without a match within τ contributes `2/π`.
//! - **Depth deviation** (the paper's first surface-variation variant, off by default): the
//!   matched edgels' depth residuals `|z(x_e) − f_θ|`, relative to the implied real size and
//!   truncated at 1, averaged over `T′` (edgels whose match has no depth contribute 0), blend
//!   into the distance as `d' = (1 − w)·d + w·dev`.

use crate::raster::edges::EdgeParams;

/// Settings of the oriented chamfer score and of the window search that uses it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ChamferParams {
    /// Weight of the orientation term, λ (paper: 0.25).
    pub lambda: f32,
    /// Truncation τ as a fraction of the window height (paper: 0.15).
    pub tau: f32,
    /// Weight `w` of the depth-deviation term (0 = off, the paper's base classifier).
    pub depth_dev_weight: f32,
    /// Use the uniform prior on the internal depth spread: windows whose inner-box depth
    /// standard deviation exceeds `spread_factor ×` the implied real size are rejected.
    pub spread_prior: bool,
    /// See `spread_prior`.
    pub spread_factor: f32,
    /// Edge detection settings used for frames scored by this model.
    pub edges: EdgeParams,
    /// Scales tried: `2^(i / scales_per_octave)` for `|i| ≤ scale_steps` (paper: 8 and 15).
    pub scales_per_octave: u32,
    /// See `scales_per_octave`.
    pub scale_steps: u32,
    /// Position stride as a fraction of the window height (the stride grows with scale).
    pub stride_frac: f32,
    /// Smallest window height searched, pixels.
    pub min_window_px: f32,
    /// Largest number of template edgels scored per window (evenly thinned beyond this).
    pub max_edgels: usize,
}

impl Default for ChamferParams {
    fn default() -> Self {
        ChamferParams {
            lambda: 0.25,
            tau: 0.15,
            depth_dev_weight: 0.0,
            spread_prior: false,
            spread_factor: 1.0,
            edges: EdgeParams::default(),
            scales_per_octave: 8,
            scale_steps: 15,
            stride_frac: 0.05,
            min_window_px: 24.0,
            max_edgels: 96,
        }
    }
}

/// The parts of one window's oriented chamfer distance.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ChamferScore {
    /// Truncated chamfer term divided by τ, in `[0, 1]`.
    pub cham: f32,
    /// Orientation term, in `[0, 1]`.
    pub orient: f32,
    /// (1 − λ)·cham + λ·orient.
    pub total: f32,
}

/// Angular distance between two orientations modulo π, in `[0, π/2]`.
#[inline]
pub fn orientation_diff(a: f32, b: f32) -> f32 {
    let d = (a - b).abs() % std::f32::consts::PI;
    d.min(std::f32::consts::PI - d)
}

/// One edgel's contribution to `d` (eq. 10 per edgel, before averaging over `|T|`).
/// `dist_rel` is the distance to the nearest edgel over the window height.
#[inline]
pub fn edgel_cost(dist_rel: f32, theta_t: f32, theta_e: f32, lambda: f32, tau: f32) -> f32 {
    const TWO_OVER_PI: f32 = std::f32::consts::FRAC_2_PI;
    if dist_rel < tau {
        (1.0 - lambda) * (dist_rel / tau)
            + lambda * TWO_OVER_PI * orientation_diff(theta_t, theta_e)
    } else {
        (1.0 - lambda) + lambda * TWO_OVER_PI
    }
}

/// The oriented chamfer score written straight from eqs. 8–10, by brute force: for every
/// template point, scan *all* image edgels for the nearest. `points` are template edgels in
/// pixels `(x, y, θ)`, `edgels` image edgels `(x, y, θ)`, `h` the window height. The oracle for
/// the fast search.
pub fn score_reference(
    points: &[(f32, f32, f32)],
    edgels: &[(f32, f32, f32)],
    h: f32,
    lambda: f32,
    tau: f32,
) -> ChamferScore {
    let n = points.len() as f32;
    let mut cham = 0.0f64;
    let mut unmatched = 0usize;
    let mut orient_sum = 0.0f64;
    for &(px, py, pt) in points {
        let mut best = f32::INFINITY;
        let mut best_theta = 0.0;
        for &(ex, ey, et) in edgels {
            let d = ((px - ex).powi(2) + (py - ey).powi(2)).sqrt();
            if d < best {
                best = d;
                best_theta = et;
            }
        }
        let rel = best / h;
        cham += (rel.min(tau) / tau) as f64;
        if rel < tau {
            orient_sum += orientation_diff(pt, best_theta) as f64;
        } else {
            unmatched += 1;
        }
    }
    let cham = (cham / n as f64) as f32;
    let orient = (2.0 / (std::f64::consts::PI * n as f64) * (unmatched as f64 + orient_sum)) as f32;
    ChamferScore {
        cham,
        orient,
        total: (1.0 - lambda) * cham + lambda * orient,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn orientation_diff_wraps_mod_pi() {
        let pi = std::f32::consts::PI;
        assert!(orientation_diff(0.0, pi - 0.1) - 0.1 < 1e-5);
        assert!((orientation_diff(0.2, 0.5) - 0.3).abs() < 1e-6);
        assert!((orientation_diff(0.0, pi / 2.0) - pi / 2.0).abs() < 1e-6);
    }

    #[test]
    fn perfect_match_scores_zero_and_empty_image_scores_max() {
        let pts = vec![(1.0, 1.0, 0.3), (5.0, 2.0, 1.0)];
        let s = score_reference(&pts, &pts, 10.0, 0.25, 0.15);
        assert!(s.total.abs() < 1e-6);
        let s = score_reference(&pts, &[], 10.0, 0.25, 0.15);
        assert!((s.cham - 1.0).abs() < 1e-6);
        assert!((s.orient - std::f32::consts::FRAC_2_PI).abs() < 1e-6);
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(64))]
        #[test]
        fn averaged_edgel_costs_equal_eq_10(
            pts in prop::collection::vec((0f32..40.0, 0f32..40.0, 0f32..3.14), 1..20),
            edg in prop::collection::vec((0f32..40.0, 0f32..40.0, 0f32..3.14), 1..30),
            h in 10f32..60.0,
        ) {
            let r = score_reference(&pts, &edg, h, 0.25, 0.15);
            let mut acc = 0.0f32;
            for &(px, py, pt) in &pts {
                let (d, t) = edg.iter().map(|&(ex, ey, et)| (((px-ex).powi(2)+(py-ey).powi(2)).sqrt(), et))
                    .fold((f32::INFINITY, 0.0), |a, b| if b.0 < a.0 { b } else { a });
                acc += edgel_cost(d / h, pt, t, 0.25, 0.15);
            }
            let fast = acc / pts.len() as f32;
            prop_assert!((fast - r.total).abs() < 1e-4, "{} vs {}", fast, r.total);
            prop_assert!((0.0..=1.0).contains(&r.total));
        }
    }
}
