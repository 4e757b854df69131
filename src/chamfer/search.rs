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
//!
//! This is the chamfer family's [`Scorer`]: it reads the frame's edges and distance transform
//! from [`crate::window::features`] and returns [`Candidate`]s to the facade.

use rayon::prelude::*;

use super::{ChamferModel, Template};
use crate::geometry::BBox;
use crate::prior::ScalePrior;
use crate::window::features::{
    orient_cost_q, quantize_theta, ChamferFeatures, DIST_FAR, DIST_UNIT_PX,
};
use crate::window::{
    check_deadline, Candidate, DetectError, FrameFeatures, Scorer, SearchParams, SearchStats,
};

/// The γ of eq. 7: the depth mean is taken over the inner `γ`-scaled box.
pub const INNER_GAMMA: f32 = 0.8;

/// The smallest coarse position stride, pixels (the refinement then steps by half of it).
pub const MIN_STRIDE_PX: usize = 2;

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
    /// The same, quantised as in [`crate::window::features::quantize_theta`].
    pub thetas_q: Vec<u8>,
}

/// The window `(width, height)` in pixels of template `t` scaled to height `h`, as
/// [`scale_template`] makes it.
pub fn scaled_size(t: &Template, h: f32) -> (usize, usize) {
    let hp = h.round().max(1.0) as usize;
    let wp = (t.aspect * h).round().max(1.0) as usize;
    (wp, hp)
}

/// Scale `t` to a window of height `h` pixels, keeping at most `max_edgels` distinct pixels.
pub fn scale_template(t: &Template, h: f32, max_edgels: usize) -> ScaledTemplate {
    let (wp, hp) = scaled_size(t, h);
    // Which window pixels already hold an edgel: a bitset over the window (a few KB) in
    // place of a hashed set, since this runs for every (template, scale) of every frame.
    let mut seen = vec![0u64; (wp * hp).div_ceil(64)];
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
        let bit = dy as usize * wp + dx as usize;
        let (word, mask) = (bit / 64, 1u64 << (bit % 64));
        if seen[word] & mask == 0 {
            seen[word] |= mask;
            offsets.push((dx, dy));
            thetas.push(e.theta);
        }
        k += step;
    }
    let thetas_q = thetas.iter().map(|&t| quantize_theta(t)).collect();
    ScaledTemplate {
        w: wp,
        h: hp,
        offsets,
        thetas,
        thetas_q,
    }
}

/// The oriented chamfer distance of a scaled template at top-left `(x0, y0)`, with an early
/// exit: returns `None` as soon as the partial sum proves the distance exceeds `bound`.
/// `depth_ref` is `Some((f_θ, real-size scale))` to add the depth-deviation term with weight
/// `w_dev`.
///
/// Exact: costs are non-negative, so `partial / |T|` is a lower bound on the chamfer term
/// `d`. With the depth-deviation term the final distance is `(1 − w)·d + w·dev` with
/// `dev ∈ [0, 1]`, which can be as low as `(1 − w)·d`: the sum stops only once
/// `(1 − w) · partial / |T|` exceeds `bound` (never, for `w = 1`).
#[allow(clippy::too_many_arguments)]
#[inline]
pub fn chamfer_at(
    st: &ScaledTemplate,
    packed: &[[u8; 2]],
    nearest_depth: &[f32],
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
    // Quantised distance → fraction of τ·h.
    let k_dist = DIST_UNIT_PX / (st.h as f32 * tau);
    let miss = (1.0 - lambda) + lambda * std::f32::consts::FRAC_2_PI;
    // The lowest final distance a partial chamfer sum still allows: (1 − w)·d (dev = 0).
    let keep = match dev {
        Some((_, _, w)) => 1.0 - w.clamp(0.0, 1.0),
        None => 1.0,
    };
    let limit = if keep > 0.0 {
        bound * n as f32 / keep
    } else {
        f32::INFINITY
    };
    let mut acc = 0.0f32;
    let mut dev_acc = 0.0f32;
    let mut matched = 0u32;
    let base = y0 * width + x0;
    for (i, (&(dx, dy), &th)) in st.offsets.iter().zip(&st.thetas_q).enumerate() {
        let idx = base + dy as usize * width + dx as usize;
        let p = packed[idx];
        let r = p[0] as f32 * k_dist; // distance / (h·τ)
        if p[0] != DIST_FAR && r < 1.0 {
            acc += (1.0 - lambda) * r + lambda * orient_cost_q(th, p[1]);
            if let Some((f_theta, size_m, _)) = dev {
                matched += 1;
                let z = nearest_depth[idx];
                if z > 0.0 {
                    dev_acc += ((z - f_theta).abs() / size_m).min(1.0);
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
    params: &SearchParams,
) -> Result<(Vec<Candidate>, SearchStats), DetectError> {
    let cf = if params.silhouette {
        match feats.silhouette() {
            Some(cf) => cf,
            None => return Ok((Vec::new(), SearchStats::default())),
        }
    } else {
        feats.chamfer(&model.params.edges)
    };
    let cf = &*cf;
    let frame = feats.frame;
    let (width, height) = (frame.gray.width, frame.gray.height);
    let jobs: Vec<(usize, f32)> = model
        .templates
        .iter()
        .enumerate()
        .flat_map(|(ti, t)| {
            window_heights(model, t, width, height)
                .into_iter()
                .filter(move |&h| {
                    params
                        .regions
                        .as_ref()
                        .is_none_or(|r| r.allows_size(t.aspect * h, h))
                })
                .map(move |h| (ti, h))
        })
        .collect();
    // The caller's size prior for this call, if any, replaces the model's.
    let prior = ScalePrior::new(
        params.size_prior.unwrap_or(model.size_prior),
        params.prior_form,
    );
    // The distance bounds depend on the model and the settings only: one table per call.
    let bounds = BoundTable::new(model, params);
    let results: Vec<(Vec<Candidate>, SearchStats)> = jobs
        .par_iter()
        .map(|&(ti, h)| {
            if check_deadline(params, std::time::Instant::now()).is_err() {
                return (Vec::new(), SearchStats::default());
            }
            let t = &model.templates[ti];
            scan_scale(model, t, h, feats, cf, &prior, &bounds, params)
        })
        .collect();
    // Jobs started after the deadline were skipped; the facade reports the deadline with the
    // call's true elapsed time right after this returns.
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

/// The distance bound of a window as a function of its prior value: exact for the density
/// form, and for the peak-normalised form read from a table indexed by the prior rounded *up*
/// to 1/256 (a larger prior allows a larger distance, so the table never drops a window that
/// could reach `min_score`; it saves a logarithm per window).
struct BoundTable {
    table: Option<Vec<Option<f32>>>,
}

const BOUND_STEPS: usize = 256;

impl BoundTable {
    fn new(model: &ChamferModel, params: &SearchParams) -> BoundTable {
        let table = (params.prior_form == crate::prior::PriorForm::PeakNormalized).then(|| {
            (0..=BOUND_STEPS)
                .map(|k| {
                    let v = k as f32 / BOUND_STEPS as f32;
                    if v <= 0.0 {
                        None
                    } else {
                        model.logistic.max_distance_for(params.min_score / v)
                    }
                })
                .collect()
        });
        BoundTable { table }
    }

    #[inline]
    fn bound(&self, model: &ChamferModel, min_score: f32, v: f32) -> Option<f32> {
        match &self.table {
            Some(t) if (0.0..=1.0).contains(&v) => t[(v * BOUND_STEPS as f32).ceil() as usize],
            _ if v > 0.0 => model.logistic.max_distance_for(min_score / v),
            _ => None,
        }
    }
}

/// Everything the scan keeps of a window that scored above `min_score`.
struct Hit {
    x0: usize,
    y0: usize,
    score: f32,
    appearance: f32,
    distance: f32,
    prior: WindowPrior,
}

/// The per-scale constants of the window evaluation.
struct ScaleCtx<'a> {
    model: &'a ChamferModel,
    st: ScaledTemplate,
    cf: &'a ChamferFeatures,
    depth: Option<&'a crate::raster::integral::DepthIntegrals>,
    prior: &'a ScalePrior,
    params: &'a SearchParams,
    bounds: &'a BoundTable,
    width: usize,
    s_theta: f32,
    focal: f32,
    inner: (usize, usize, usize, usize),
    constant: Option<f32>,
    constant_bound: Option<Option<f32>>,
}

impl ScaleCtx<'_> {
    /// Score the window with top-left `(x0, y0)`: prior first, then the chamfer sum (which
    /// stops early once it cannot beat `floor`, the better of `min_score` and the caller's).
    fn eval(&self, x0: usize, y0: usize, floor: f32, stats: &mut SearchStats) -> Option<Hit> {
        let (mp, params, prior) = (&self.model.params, self.params, self.prior);
        let (ix0, iy0, ix1, iy1) = self.inner;
        let (wx0, wy0, wx1, wy1) = (x0 + ix0, y0 + iy0, x0 + ix1, y0 + iy1);
        stats.windows += 1;
        if let Some(r) = &params.regions {
            let (w, h) = (self.st.w as f32, self.st.h as f32);
            if !r.allows(&BBox::new(
                x0 as f32,
                y0 as f32,
                x0 as f32 + w,
                y0 as f32 + h,
            )) {
                stats.outside_regions += 1;
                return None;
            }
        }
        let mut dev = None;
        let wp = match (self.depth, params.use_prior) {
            (Some(di), true) => {
                let ds = di.count_mean(wx0, wy0, wx1, wy1);
                let pe = prior.eval(&ds, self.s_theta, self.focal);
                if let Some(z) = pe.z {
                    if z.abs() > params.prune_sigma {
                        stats.pruned_by_prior += 1;
                        return None;
                    }
                    let size = pe.size_m.unwrap_or(prior.size.mu_m);
                    if mp.spread_prior
                        && di.stats(wx0, wy0, wx1, wy1).std as f32 > mp.spread_factor * size
                    {
                        stats.pruned_by_prior += 1;
                        return None;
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
            // Priors off, or no depth: the depth facts (if any) are filled in for the few
            // windows that become candidates.
            _ => WindowPrior {
                value: self.constant.unwrap_or(1.0),
                depth_m: None,
                size_m: None,
                valid_fraction: 0.0,
            },
        };
        // The appearance this window needs to beat the floor, as a distance bound.
        let bound = if floor <= params.min_score {
            match self.constant_bound {
                Some(b) => b,
                None => self.bounds.bound(self.model, params.min_score, wp.value),
            }
        } else if wp.value > 0.0 {
            self.model.logistic.max_distance_for(floor / wp.value)
        } else {
            None
        };
        let Some(bound) = bound else {
            stats.unreachable += 1;
            return None;
        };
        stats.evaluated += 1;
        let d = chamfer_at(
            &self.st,
            &self.cf.packed,
            &self.cf.nearest_depth,
            self.width,
            x0,
            y0,
            mp.lambda,
            mp.tau,
            bound,
            dev,
        );
        let Some(d) = d else {
            stats.early_exits += 1;
            return None;
        };
        let appearance = self.model.logistic.prob(d);
        let score = appearance * wp.value;
        (score >= params.min_score && score >= floor).then_some(Hit {
            x0,
            y0,
            score,
            appearance,
            distance: d,
            prior: wp,
        })
    }
}

/// Scan one (template, scale): a coarse grid at stride `stride_frac · h`, then each coarse
/// local maximum is refined by hill-climbing on the half-stride grid around it, as paper 000
/// suggests ("sampling at a greater frequency in regions where the chamfer distance is
/// small"). This evaluates about a third of the windows of the fine grid.
#[allow(clippy::too_many_arguments)]
fn scan_scale(
    model: &ChamferModel,
    t: &Template,
    h: f32,
    feats: &FrameFeatures,
    cf: &ChamferFeatures,
    prior: &ScalePrior,
    bounds: &BoundTable,
    params: &SearchParams,
) -> (Vec<Candidate>, SearchStats) {
    let frame = feats.frame;
    let (width, height) = (frame.gray.width, frame.gray.height);
    let mp = &model.params;
    let mut stats = SearchStats::default();
    let (sw, sh) = scaled_size(t, h);
    if sw > width || sh > height {
        return (Vec::new(), stats);
    }
    let fine = ((0.5 * mp.stride_frac * h).round() as usize)
        .max(MIN_STRIDE_PX / 2)
        .max(1);
    let step = 2 * fine;
    let nx = (width - sw) / step + 1;
    let ny = (height - sh) / step + 1;
    // In a region search, only the coarse corners that some region can allow are visited
    // (`eval` still asks `allows`), in raster order as in the full scan; the others count as
    // windows outside the regions, as if each had been tested. A scale no region allows
    // stops here, before the template is scaled.
    let cells = params
        .regions
        .as_ref()
        .map(|r| r.grid_cells(sw as f32, sh as f32, step, nx, ny));
    if let Some(cells) = &cells {
        let skipped = (nx * ny - cells.len()) as u64;
        stats.windows += skipped;
        stats.outside_regions += skipped;
        if cells.is_empty() {
            return (Vec::new(), stats);
        }
    }
    let st = scale_template(t, h, mp.max_edgels);
    let (s_theta, focal) =
        prior.scale_and_focal(st.w as f32, st.h as f32, frame.camera.fx, frame.camera.fy);
    // The inner γ box as offsets from the window's corner (the same rounding as
    // `BBox::shrink(INNER_GAMMA).clamp_to_pixels`).
    let inner = BBox::new(0.0, 0.0, st.w as f32, st.h as f32).shrink(INNER_GAMMA);
    let inner = inner.clamp_to_pixels(st.w, st.h);
    let depth = feats.depth.as_ref();
    // Without per-window depth the prior, and so the bound, is the same for every window.
    let constant = match (depth, params.use_prior) {
        (Some(_), true) => None,
        (None, true) => Some(prior.neutral(s_theta, focal)),
        (_, false) => Some(1.0),
    };
    let constant_bound = constant.map(|v| bounds.bound(model, params.min_score, v));
    let ctx = ScaleCtx {
        model,
        st,
        cf,
        depth,
        prior,
        params,
        bounds,
        width,
        s_theta,
        focal,
        inner,
        constant,
        constant_bound,
    };
    let mut grid: Vec<f32> = vec![-1.0; nx * ny];
    let mut hits: Vec<(usize, Hit)> = Vec::new();
    let mut visit = |cell: usize, stats: &mut SearchStats| {
        let (gx, gy) = (cell % nx, cell / nx);
        if let Some(hit) = ctx.eval(gx * step, gy * step, 0.0, stats) {
            grid[cell] = hit.score;
            hits.push((cell, hit));
        }
    };
    match cells {
        Some(cells) => {
            for cell in cells {
                visit(cell, &mut stats);
            }
        }
        None => {
            for cell in 0..nx * ny {
                visit(cell, &mut stats);
            }
        }
    }
    let (max_x, max_y) = (width - sw, height - sh);
    let mut out = Vec::new();
    for (cell, hit) in hits {
        // Coarse local maxima over the 3×3 neighbourhood (ties: the first in raster order).
        let (gx, gy) = (cell % nx, cell / nx);
        let s = grid[cell];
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
        // Hill-climb on the fine grid, at most two moves; neighbours are tried in a fixed
        // order and must beat the current best strictly.
        let mut best = hit;
        for _ in 0..2 {
            let (cx, cy) = (best.x0, best.y0);
            let mut moved = None;
            for (ddx, ddy) in [
                (-1i64, -1i64),
                (0, -1),
                (1, -1),
                (-1, 0),
                (1, 0),
                (-1, 1),
                (0, 1),
                (1, 1),
            ] {
                let x = cx as i64 + ddx * fine as i64;
                let y = cy as i64 + ddy * fine as i64;
                if x < 0 || y < 0 || x as usize > max_x || y as usize > max_y {
                    continue;
                }
                let floor = moved.as_ref().map_or(best.score, |m: &Hit| m.score);
                if let Some(c) = ctx.eval(x as usize, y as usize, floor, &mut stats) {
                    if c.score > floor {
                        moved = Some(c);
                    }
                }
            }
            match moved {
                Some(m) => best = m,
                None => break,
            }
        }
        let (x0, y0) = (best.x0, best.y0);
        let mut wp = best.prior;
        if let (Some(di), false) = (depth, params.use_prior) {
            // Priors off: still report the window's depth facts.
            let (ix0, iy0, ix1, iy1) = ctx.inner;
            let pe = prior.eval(
                &di.stats(x0 + ix0, y0 + iy0, x0 + ix1, y0 + iy1),
                s_theta,
                focal,
            );
            wp = WindowPrior {
                value: 1.0,
                depth_m: pe.depth_m,
                size_m: pe.size_m,
                valid_fraction: pe.valid_fraction,
            };
        }
        out.push(Candidate {
            template: t.id.clone(),
            bbox: BBox::new(x0 as f32, y0 as f32, (x0 + sw) as f32, (y0 + sh) as f32),
            score: best.score,
            appearance: best.appearance,
            distance: best.distance,
            prior: wp.value,
            depth_m: wp.depth_m,
            size_m: wp.size_m,
            depth_valid_fraction: wp.valid_fraction,
        });
    }
    stats.candidates += out.len() as u64;
    (out, stats)
}

impl Scorer for ChamferModel {
    fn search(
        &self,
        feats: &FrameFeatures,
        params: &SearchParams,
    ) -> Result<(Vec<Candidate>, SearchStats), DetectError> {
        chamfer_search(self, feats, params)
    }

    /// The scale prior reads depth only, never a support plane.
    fn needs_support_plane(&self) -> bool {
        false
    }

    fn scores_edges(&self) -> bool {
        true
    }

    /// Edges and their distance transform for this model's edge settings, once per frame.
    fn prepare(&self, feats: &FrameFeatures) {
        feats.chamfer(&self.params.edges);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::chamfer::score::score_reference;
    use crate::chamfer::Edgel;
    use proptest::prelude::*;

    /// Brute-force nearest-edgel lookup table, quantised like the real one: the oracle for
    /// the packed DT table.
    fn brute_packed(
        w: usize,
        h: usize,
        edgels: &[(usize, usize, f32)],
    ) -> (Vec<[u8; 2]>, Vec<f32>) {
        let mut best = vec![(f32::INFINITY, 0.0f32); w * h];
        for y in 0..h {
            for x in 0..w {
                for &(ex, ey, et) in edgels {
                    let d = (((x as f32 - ex as f32).powi(2)) + ((y as f32 - ey as f32).powi(2)))
                        .sqrt();
                    if d < best[y * w + x].0 {
                        best[y * w + x] = (d, et);
                    }
                }
            }
        }
        let q = best
            .iter()
            .map(|&(d, t)| [crate::window::features::quantize_dist(d), quantize_theta(t)])
            .collect();
        (q, vec![0.0; w * h])
    }

    /// A 20×20 scaled template of the given edgels (duplicates dropped).
    fn scaled_20(tpl: &[(u32, u32, f32)]) -> ScaledTemplate {
        let mut st = ScaledTemplate {
            w: 20,
            h: 20,
            offsets: vec![],
            thetas: vec![],
            thetas_q: vec![],
        };
        let mut seen = std::collections::HashSet::new();
        for &(dx, dy, t) in tpl {
            if seen.insert((dx, dy)) {
                st.offsets.push((dx, dy));
                st.thetas.push(t);
                st.thetas_q.push(quantize_theta(t));
            }
        }
        st
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(48))]
        #[test]
        fn fast_chamfer_equals_reference(
            tpl in prop::collection::vec((0u32..20, 0u32..20, 0f32..std::f32::consts::PI), 1..40),
            edg in prop::collection::vec((0usize..32, 0usize..32, 0f32..std::f32::consts::PI), 1..40),
            x0 in 0usize..12, y0 in 0usize..12,
        ) {
            let (w, h) = (32usize, 32usize);
            let st = scaled_20(&tpl);
            let (packed, nd) = brute_packed(w, h, &edg);
            let fast = chamfer_at(&st, &packed, &nd, w, x0, y0, 0.25, 0.15, f32::INFINITY, None).unwrap();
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
                // Quantisation: ≤ 0.125 px of distance over τ·h = 3 px, and ≤ 0.35° of
                // orientation, per edgel; edgels right at the τ boundary may flip side.
                let tol = 0.75 * 0.125 / 3.0 + 0.25 * (1.0 / 256.0) + 1e-4;
                let near_boundary = pts.iter().any(|&(px, py, _)| {
                    let d = e.iter().map(|&(ex, ey, _)| ((px-ex).powi(2)+(py-ey).powi(2)).sqrt()).fold(f32::INFINITY, f32::min);
                    (d - 3.0).abs() < 0.2
                });
                if !near_boundary {
                    prop_assert!((fast - r.total).abs() < tol, "{} vs {}", fast, r.total);
                }
            }
            // Early exit is exact: with bound = the true distance the window survives,
            // with a bound below it the window is dropped.
            prop_assert!(chamfer_at(&st, &packed, &nd, w, x0, y0, 0.25, 0.15, fast + 1e-5, None).is_some());
            if fast > 1e-3 {
                prop_assert!(chamfer_at(&st, &packed, &nd, w, x0, y0, 0.25, 0.15, fast * 0.99 - 1e-4, None).is_none());
            }
        }
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(64))]
        /// The early exit stays exact with the depth-deviation term: a window survives any
        /// bound at or above its final distance `(1 − w)·d + w·dev`, and is dropped below it.
        #[test]
        fn early_exit_is_exact_with_depth_deviation(
            tpl in prop::collection::vec((0u32..20, 0u32..20, 0f32..std::f32::consts::PI), 1..40),
            edg in prop::collection::vec((0usize..32, 0usize..32, 0f32..std::f32::consts::PI), 1..40),
            depths in prop::collection::vec(0.0f32..2.0, 32 * 32),
            x0 in 0usize..12, y0 in 0usize..12,
            w in 0.0f32..=1.0, f_theta in 0.3f32..2.0, size_m in 0.02f32..0.5,
        ) {
            let (wd, ht) = (32usize, 32usize);
            let st = scaled_20(&tpl);
            let (packed, _) = brute_packed(wd, ht, &edg);
            // Some pixels without depth (0), as in real frames.
            let nd: Vec<f32> = depths.iter().map(|&z| if z < 0.2 { 0.0 } else { z }).collect();
            let dev = Some((f_theta, size_m, w));
            let full = chamfer_at(&st, &packed, &nd, wd, x0, y0, 0.25, 0.15, f32::INFINITY, dev).unwrap();
            prop_assert!(chamfer_at(&st, &packed, &nd, wd, x0, y0, 0.25, 0.15, full + 1e-5, dev).is_some(),
                "dropped at bound {} with final distance {full} (w {w})", full + 1e-5);
            if full > 1e-3 {
                prop_assert!(chamfer_at(&st, &packed, &nd, wd, x0, y0, 0.25, 0.15, full * 0.99 - 1e-4, dev).is_none());
            }
        }
    }

    /// A window whose final distance is below the bound must survive even when its chamfer
    /// term alone is above it (w = 0.5: chamfer term 0.91, deviation 0, final 0.45).
    #[test]
    fn depth_deviation_window_below_the_bound_is_kept() {
        // Eight template edgels, no edgel anywhere: each costs `miss` = 0.75 + 0.25·2/π.
        let st = ScaledTemplate {
            w: 20,
            h: 20,
            offsets: (0..8).map(|i| (i, 0)).collect(),
            thetas: vec![0.0; 8],
            thetas_q: vec![0; 8],
        };
        let packed = vec![[DIST_FAR, 0]; 32 * 32];
        let nd = vec![1.0f32; 32 * 32];
        let miss = 0.75 + 0.25 * std::f32::consts::FRAC_2_PI;
        let w = 0.5;
        let final_d = (1.0 - w) * miss;
        let dev = Some((1.0, 0.1, w));
        let got = chamfer_at(&st, &packed, &nd, 32, 0, 0, 0.25, 0.15, final_d + 0.01, dev)
            .expect("a window below its bound is kept");
        assert!((got - final_d).abs() < 1e-5, "{got} vs {final_d}");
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

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(64))]
        /// The bitset deduplication keeps the same edgels, in the same order, as a hashed
        /// set of the pixels seen (the oracle: the first edgel of every pixel, stored order).
        #[test]
        fn scaling_keeps_the_first_edgel_of_every_pixel(
            edgels in prop::collection::vec((0f32..=1.0, 0f32..=1.0, 0f32..3.1), 1..120),
            aspect in 0.2f32..3.0,
            h in 1f32..90.0,
            max_edgels in 1usize..150,
        ) {
            let t = Template {
                id: "t".into(),
                aspect,
                model_height_px: 50.0,
                edgels: edgels.iter().map(|&(u, v, theta)| Edgel { u: u * aspect, v, theta }).collect(),
                mirrored: false,
            };
            let st = scale_template(&t, h, max_edgels);
            let (wp, hp) = scaled_size(&t, h);
            prop_assert_eq!((st.w, st.h), (wp, hp));
            let n = t.edgels.len();
            let step = if n > max_edgels { n as f32 / max_edgels as f32 } else { 1.0 };
            let mut seen = std::collections::HashSet::new();
            let (mut offsets, mut thetas) = (Vec::new(), Vec::new());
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
            prop_assert_eq!(&st.offsets, &offsets);
            prop_assert_eq!(&st.thetas, &thetas);
        }
    }
}
