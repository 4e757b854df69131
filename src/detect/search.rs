//! Window enumeration and scoring for chamfer models (paper 000 §II-C).
//!
//! For every template and every scale `2^(i/8)`, `|i| ≤ 15`, around the template's model
//! scale, windows are laid on a grid whose stride grows with the window. Each window is
//! judged by the depth prior *first*: a window whose depth puts it more than `prune_sigma`
//! standard deviations from the class's size never reaches the chamfer sum (depth-guided
//! scale sampling). The surviving windows get the oriented chamfer distance, summed with an
//! early exit once the partial cost already rules out `min_score`. Per (template, scale) grid,
//! only local maxima of the score become candidates; per-class NMS follows in the facade.
//!
//! Work is split over (template, scale) pairs with rayon; results are merged in a fixed order,
//! so the output does not depend on the thread count.

use rayon::prelude::*;

use super::{Candidate, DetectError, DetectParams, FrameFeatures, SearchStats};
use crate::chamfer::score::orientation_diff;
use crate::chamfer::{ChamferModel, Template};
use crate::geometry::BBox;
use crate::prior::ScalePrior;

/// The γ of eq. 7: the depth mean is taken over the inner `γ`-scaled box.
pub const INNER_GAMMA: f32 = 0.8;

/// A template scaled to one window size, as pixel offsets.
#[derive(Clone, Debug)]
pub struct ScaledTemplate {
    /// Window width, pixels.
    pub w: usize,
    /// Window height, pixels.
    pub h: usize,
    /// Edgel offsets `(dx, dy)` from the window's top-left pixel, deduplicated.
    pub offsets: Vec<(u32, u32)>,
    /// Edgel orientations, parallel to `offsets`.
    pub thetas: Vec<f32>,
}

/// Scale `t` to a window of height `h` pixels, keeping at most `max_edgels` distinct pixels.
pub fn scale_template(t: &Template, h: f32, max_edgels: usize) -> ScaledTemplate {
    let hp = h.round().max(1.0) as usize;
    let wp = (t.aspect * h).round().max(1.0) as usize;
    let mut seen = std::collections::HashSet::new();
    let mut offsets = Vec::new();
    let mut thetas = Vec::new();
    let n = t.edgels.len();
    // Even thinning along the stored order (the extractor stores contour edgels spatially
    // spread, so a uniform stride keeps the outline's coverage).
    let step = if n > max_edgels {
        n as f32 / max_edgels as f32
    } else {
        1.0
    };
    let mut k = 0.0f32;
    while (k as usize) < n {
        let e = &t.edgels[k as usize];
        let dx = ((e.u * h).floor() as i64).clamp(0, wp as i64 - 1) as u32;
        let dy = ((e.v * h).floor() as i64).clamp(0, hp as i64 - 1) as u32;
        if seen.insert((dx, dy)) {
            offsets.push((dx, dy));
            thetas.push(e.theta);
        }
        k += step;
    }
    ScaledTemplate {
        w: wp,
        h: hp,
        offsets,
        thetas,
    }
}

/// The oriented chamfer distance of a scaled template at top-left `(x0, y0)`, with an early
/// exit: returns `None` as soon as the partial sum proves the distance exceeds `bound`.
/// `depth_ref` is `Some((f_θ, real-size scale))` to add the depth-deviation term with weight
/// `w_dev`.
///
/// Exact: costs are non-negative, so `partial / |T|` is a lower bound on the final distance.
#[allow(clippy::too_many_arguments)]
#[inline]
pub fn chamfer_at(
    st: &ScaledTemplate,
    packed: &[[f32; 3]],
    width: usize,
    x0: usize,
    y0: usize,
    lambda: f32,
    tau: f32,
    bound: f32,
    dev: Option<(f32, f32, f32)>,
) -> Option<f32> {
    let n = st.offsets.len();
    if n == 0 {
        return Some(1.0);
    }
    let inv_h_tau = 1.0 / (st.h as f32 * tau);
    let miss = (1.0 - lambda) + lambda * std::f32::consts::FRAC_2_PI;
    let k_or = lambda * std::f32::consts::FRAC_2_PI;
    let limit = bound * n as f32;
    let mut acc = 0.0f32;
    let mut dev_acc = 0.0f32;
    let mut matched = 0u32;
    let base = y0 * width + x0;
    for (i, (&(dx, dy), &th)) in st.offsets.iter().zip(&st.thetas).enumerate() {
        let p = packed[base + dy as usize * width + dx as usize];
        let r = p[0] * inv_h_tau; // distance / (h·τ)
        if r < 1.0 {
            acc += (1.0 - lambda) * r + k_or * orientation_diff(th, p[1]);
            if let Some((f_theta, size_px_m, _)) = dev {
                matched += 1;
                if p[2] > 0.0 {
                    dev_acc += ((p[2] - f_theta).abs() / size_px_m).min(1.0);
                }
            }
        } else {
            acc += miss;
        }
        if i & 7 == 7 && acc > limit {
            return None;
        }
    }
    let mut d = acc / n as f32;
    if let Some((_, _, w)) = dev {
        let dv = if matched > 0 {
            dev_acc / matched as f32
        } else {
            0.0
        };
        d = (1.0 - w) * d + w * dv;
    }
    if d > bound {
        None
    } else {
        Some(d)
    }
}

/// The scales (window heights in pixels) searched for a template in a `width × height` image.
pub fn window_heights(model: &ChamferModel, t: &Template, width: usize, height: usize) -> Vec<f32> {
    let p = &model.params;
    let steps = p.scale_steps as i32;
    (-steps..=steps)
        .map(|i| t.model_height_px * 2f32.powf(i as f32 / p.scales_per_octave as f32))
        .filter(|&h| h >= p.min_window_px && h <= height as f32 && t.aspect * h <= width as f32)
        .collect()
}

/// Search all windows of all templates of one chamfer model.
pub fn chamfer_search(
    model: &ChamferModel,
    feats: &FrameFeatures,
    params: &DetectParams,
) -> Result<(Vec<Candidate>, SearchStats), DetectError> {
    let cf = feats.chamfer();
    let frame = feats.frame;
    let (width, height) = (frame.gray.width, frame.gray.height);
    let jobs: Vec<(usize, f32)> = model
        .templates
        .iter()
        .enumerate()
        .flat_map(|(ti, t)| {
            window_heights(model, t, width, height)
                .into_iter()
                .map(move |h| (ti, h))
        })
        .collect();
    let prior = ScalePrior::new(model.size_prior, params.prior_form);
    let results: Vec<(Vec<Candidate>, SearchStats)> = jobs
        .par_iter()
        .map(|&(ti, h)| {
            if super::check_deadline(params, std::time::Instant::now()).is_err() {
                return (Vec::new(), SearchStats::default());
            }
            scan_scale(
                model,
                &model.templates[ti],
                h,
                feats,
                &cf.packed,
                &prior,
                params,
            )
        })
        .collect();
    super::check_deadline(params, std::time::Instant::now())?;
    let mut all = Vec::new();
    let mut stats = SearchStats::default();
    for (c, s) in results {
        stats.add(&s);
        all.extend(c);
    }
    Ok((all, stats))
}

/// The prior verdict used for one window.
struct WindowPrior {
    value: f32,
    depth_m: Option<f32>,
    size_m: Option<f32>,
    valid_fraction: f32,
}

fn scan_scale(
    model: &ChamferModel,
    t: &Template,
    h: f32,
    feats: &FrameFeatures,
    packed: &[[f32; 3]],
    prior: &ScalePrior,
    params: &DetectParams,
) -> (Vec<Candidate>, SearchStats) {
    let frame = feats.frame;
    let (width, height) = (frame.gray.width, frame.gray.height);
    let mp = &model.params;
    let st = scale_template(t, h, mp.max_edgels);
    let mut stats = SearchStats::default();
    if st.w > width || st.h > height {
        return (Vec::new(), stats);
    }
    let step = ((mp.stride_frac * h).round() as usize).max(1);
    let nx = (width - st.w) / step + 1;
    let ny = (height - st.h) / step + 1;
    let mut grid: Vec<f32> = vec![-1.0; nx * ny];
    let mut info: Vec<Option<(f32, f32, WindowPrior)>> = Vec::new();
    info.resize_with(nx * ny, || None);
    let (s_theta, focal) =
        prior.scale_and_focal(st.w as f32, st.h as f32, frame.camera.fx, frame.camera.fy);
    for gy in 0..ny {
        for gx in 0..nx {
            let (x0, y0) = (gx * step, gy * step);
            stats.windows += 1;
            let bbox = BBox::new(x0 as f32, y0 as f32, (x0 + st.w) as f32, (y0 + st.h) as f32);
            let mut dev = None;
            let wp = match (&feats.depth, params.use_prior) {
                (Some(di), true) => {
                    let (ix0, iy0, ix1, iy1) =
                        bbox.shrink(INNER_GAMMA).clamp_to_pixels(width, height);
                    let ds = di.stats(ix0, iy0, ix1, iy1);
                    let pe = prior.eval(&ds, s_theta, focal);
                    if let Some(z) = pe.z {
                        if z.abs() > params.prune_sigma {
                            stats.pruned_by_prior += 1;
                            continue;
                        }
                        let size = pe.size_m.unwrap_or(prior.size.mu_m);
                        if mp.spread_prior && ds.std as f32 > mp.spread_factor * size {
                            stats.pruned_by_prior += 1;
                            continue;
                        }
                        if mp.depth_dev_weight > 0.0 {
                            dev = Some((pe.depth_m.unwrap_or(0.0), size, mp.depth_dev_weight));
                        }
                    }
                    WindowPrior {
                        value: pe.value,
                        depth_m: pe.depth_m,
                        size_m: pe.size_m,
                        valid_fraction: pe.valid_fraction,
                    }
                }
                (Some(di), false) => {
                    // Priors off: still report the depth facts of the window.
                    let (ix0, iy0, ix1, iy1) =
                        bbox.shrink(INNER_GAMMA).clamp_to_pixels(width, height);
                    let ds = di.stats(ix0, iy0, ix1, iy1);
                    let pe = prior.eval(&ds, s_theta, focal);
                    WindowPrior {
                        value: 1.0,
                        depth_m: pe.depth_m,
                        size_m: pe.size_m,
                        valid_fraction: pe.valid_fraction,
                    }
                }
                (None, use_prior) => WindowPrior {
                    value: if use_prior {
                        prior.neutral(s_theta, focal)
                    } else {
                        1.0
                    },
                    depth_m: None,
                    size_m: None,
                    valid_fraction: 0.0,
                },
            };
            // The appearance this window needs to reach min_score, and the distance bound.
            let need = if wp.value > 0.0 {
                params.min_score / wp.value
            } else {
                f32::INFINITY
            };
            let Some(bound) = model.logistic.max_distance_for(need) else {
                continue;
            };
            stats.evaluated += 1;
            match chamfer_at(&st, packed, width, x0, y0, mp.lambda, mp.tau, bound, dev) {
                Some(d) => {
                    let app = model.logistic.prob(d);
                    let score = app * wp.value;
                    if score >= params.min_score {
                        grid[gy * nx + gx] = score;
                        info[gy * nx + gx] = Some((app, d, wp));
                    }
                }
                None => stats.early_exits += 1,
            }
        }
    }
    // Local maxima over the 3×3 grid neighbourhood (ties: the first in raster order wins).
    let mut out = Vec::new();
    for gy in 0..ny {
        for gx in 0..nx {
            let s = grid[gy * nx + gx];
            if s < 0.0 {
                continue;
            }
            let mut is_max = true;
            'n: for ny_ in gy.saturating_sub(1)..=(gy + 1).min(ny - 1) {
                for nx_ in gx.saturating_sub(1)..=(gx + 1).min(nx - 1) {
                    let o = grid[ny_ * nx + nx_];
                    let earlier = (ny_, nx_) < (gy, gx);
                    if o > s || (o == s && earlier) {
                        is_max = false;
                        break 'n;
                    }
                }
            }
            if !is_max {
                continue;
            }
            let (app, distance, wp) = info[gy * nx + gx].take().expect("scored window has info");
            let (x0, y0) = (gx * step, gy * step);
            out.push(Candidate {
                template: t.id.clone(),
                bbox: BBox::new(x0 as f32, y0 as f32, (x0 + st.w) as f32, (y0 + st.h) as f32),
                score: s,
                appearance: app,
                distance,
                prior: wp.value,
                depth_m: wp.depth_m,
                size_m: wp.size_m,
                depth_valid_fraction: wp.valid_fraction,
            });
        }
    }
    stats.candidates += out.len() as u64;
    (out, stats)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::chamfer::score::score_reference;
    use crate::chamfer::Edgel;
    use proptest::prelude::*;

    /// Brute-force nearest-edgel lookup table: the oracle for the packed DT table.
    fn brute_packed(w: usize, h: usize, edgels: &[(usize, usize, f32)]) -> Vec<[f32; 3]> {
        let mut out = vec![[f32::INFINITY, 0.0, 0.0]; w * h];
        for y in 0..h {
            for x in 0..w {
                for &(ex, ey, et) in edgels {
                    let d = (((x as f32 - ex as f32).powi(2)) + ((y as f32 - ey as f32).powi(2)))
                        .sqrt();
                    if d < out[y * w + x][0] {
                        out[y * w + x] = [d, et, 0.0];
                    }
                }
            }
        }
        out
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(48))]
        #[test]
        fn fast_chamfer_equals_reference(
            tpl in prop::collection::vec((0u32..20, 0u32..20, 0f32..3.14), 1..40),
            edg in prop::collection::vec((0usize..32, 0usize..32, 0f32..3.14), 1..40),
            x0 in 0usize..12, y0 in 0usize..12,
        ) {
            let (w, h) = (32usize, 32usize);
            let mut st = ScaledTemplate { w: 20, h: 20, offsets: vec![], thetas: vec![] };
            let mut seen = std::collections::HashSet::new();
            for &(dx, dy, t) in &tpl {
                if seen.insert((dx, dy)) { st.offsets.push((dx, dy)); st.thetas.push(t); }
            }
            let packed = brute_packed(w, h, &edg);
            let fast = chamfer_at(&st, &packed, w, x0, y0, 0.25, 0.15, f32::INFINITY, None).unwrap();
            let pts: Vec<_> = st.offsets.iter().zip(&st.thetas)
                .map(|(&(dx, dy), &t)| ((x0 + dx as usize) as f32, (y0 + dy as usize) as f32, t)).collect();
            let e: Vec<_> = edg.iter().map(|&(x, y, t)| (x as f32, y as f32, t)).collect();
            let r = score_reference(&pts, &e, 20.0, 0.25, 0.15);
            // Ties between equidistant edgels may pick different orientations; compare only
            // when the nearest edgel is unique for every point.
            let unique = pts.iter().all(|&(px, py, _)| {
                let mut ds: Vec<f32> = e.iter().map(|&(ex, ey, _)| ((px-ex).powi(2)+(py-ey).powi(2)).sqrt()).collect();
                ds.sort_by(f32::total_cmp);
                ds.len() < 2 || ds[1] - ds[0] > 1e-4
            });
            if unique {
                prop_assert!((fast - r.total).abs() < 1e-4, "{} vs {}", fast, r.total);
            }
            // Early exit is exact: with bound = the true distance the window survives,
            // with a bound below it the window is dropped.
            prop_assert!(chamfer_at(&st, &packed, w, x0, y0, 0.25, 0.15, fast + 1e-5, None).is_some());
            if fast > 1e-3 {
                prop_assert!(chamfer_at(&st, &packed, w, x0, y0, 0.25, 0.15, fast * 0.99 - 1e-4, None).is_none());
            }
        }
    }

    #[test]
    fn scaling_keeps_edgels_inside_the_window() {
        let t = Template {
            id: "t".into(),
            aspect: 0.5,
            model_height_px: 100.0,
            edgels: (0..200)
                .map(|i| Edgel {
                    u: 0.5 * (i as f32 / 199.0),
                    v: 1.0,
                    theta: 0.0,
                })
                .collect(),
            mirrored: false,
        };
        let st = scale_template(&t, 40.0, 50);
        assert_eq!((st.w, st.h), (20, 40));
        assert!(st.offsets.len() <= 50);
        assert!(st
            .offsets
            .iter()
            .all(|&(x, y)| (x as usize) < st.w && (y as usize) < st.h));
    }
}
