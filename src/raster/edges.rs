//! Edge maps with orientation modulo π: Canny-style intensity edges and depth discontinuities.
//!
//! # Units and conventions
//! - **Gradient magnitude** is in *grey levels per pixel*: the 3×3 Sobel response divided by 8,
//!   i.e. a linear ramp `I(x) = a·x` has magnitude `a`. Magnitude is the L2 norm of `(gx, gy)`.
//!   After blurring with σ, an ideal step of height `H` peaks at about `H / (σ·√(2π) + 1)`
//!   (≈ 0.3·H at σ = 1), so the default thresholds (2 / 5) accept steps of roughly 15 grey levels.
//! - **Orientation** is the direction of the *gradient* (normal to the edge line), modulo π, in
//!   `[0, π)`, with x to the right and y *down* (image rows). A vertical edge line (left/right side
//!   of a rectangle) has orientation ≈ 0; a horizontal edge line (top/bottom) has ≈ π/2.
//!
//! # Algorithm (intensity)
//! Separable Gaussian blur (radius ⌈3σ⌉, replicated borders), Sobel gradient, non-maximum
//! suppression along the gradient quantised to 4 directions, then hysteresis with an explicit
//! stack (8-connected). Pixels on the 1-pixel image border are never edgels. Ties along the
//! gradient are broken towards the lower-index neighbour, so a step between two pixels yields
//! exactly one edgel. Hand-written because imageproc's Canny is ≈ 20× slower than needed
//! (see DESIGN "Known traps") and gives no orientation.
//!
//! # Algorithm (depth)
//! Between two valid 4-neighbours with depths `z_a < z_b`, a jump `z_b − z_a > depth_jump_m +
//! depth_jump_rel · z_a` marks the nearer pixel `a` (the occluding contour belongs to the
//! foreground). Its orientation is the direction of the depth gradient (3×3 Sobel on depth, with
//! missing neighbours replaced by the centre depth) modulo π. Depth edges are unioned with
//! intensity edges; where both mark a pixel, the intensity orientation is kept.

use super::{Depth, Gray};
use std::f32::consts::PI;

/// Edge detector settings.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EdgeParams {
    /// Gaussian smoothing σ in pixels before the gradient (≤ 0.1 disables smoothing).
    pub sigma: f32,
    /// Hysteresis low threshold on gradient magnitude (grey levels per pixel, see module docs).
    pub low: f32,
    /// Hysteresis high threshold on gradient magnitude (grey levels per pixel).
    pub high: f32,
    /// Also mark depth discontinuities as edges.
    pub depth_edges: bool,
    /// A depth jump between 4-neighbours larger than `depth_jump_m + depth_jump_rel · z` is a
    /// discontinuity (metres, and a fraction of depth).
    pub depth_jump_m: f32,
    /// See `depth_jump_m`.
    pub depth_jump_rel: f32,
}

impl Default for EdgeParams {
    /// Tuned on mosd-learn Kinect frames (white mugs and bowls on a light table): σ = 1.0,
    /// low = 2, high = 5 grey levels per pixel, depth jumps > 2 cm + 3 % of z.
    fn default() -> Self {
        EdgeParams {
            sigma: 1.0,
            low: 2.0,
            high: 5.0,
            depth_edges: true,
            depth_jump_m: 0.02,
            depth_jump_rel: 0.03,
        }
    }
}

impl EdgeParams {
    /// Intensity edges only (no depth discontinuities), otherwise the defaults.
    pub fn intensity_only() -> Self {
        EdgeParams {
            depth_edges: false,
            ..EdgeParams::default()
        }
    }
}

/// A binary edge map with an orientation at each edgel.
#[derive(Clone, Debug, PartialEq)]
pub struct EdgeMap {
    /// Columns.
    pub width: usize,
    /// Rows.
    pub height: usize,
    /// 1 at an edgel, 0 elsewhere.
    pub edges: Vec<u8>,
    /// Orientation of the gradient modulo π, radians in `[0, π)`; meaningful only at edgels
    /// (0 elsewhere).
    pub orientation: Vec<f32>,
}

impl EdgeMap {
    /// Number of edgels.
    pub fn count(&self) -> usize {
        self.edges.iter().filter(|&&e| e != 0).count()
    }
}

/// `atan2(y, x)` folded into `[0, π)`.
#[inline]
pub fn orientation_mod_pi(gy: f32, gx: f32) -> f32 {
    let mut t = gy.atan2(gx);
    if t < 0.0 {
        t += PI;
    }
    if t >= PI {
        t -= PI;
    }
    t + 0.0
}

/// Intensity edges (and, if enabled and given, depth edges) of a frame.
///
/// # Panics
/// If `gray.data` does not hold `width × height` values, or if a depth map of a different size
/// is given (a [`super::Frame`] guarantees equal sizes).
pub fn detect_edges(gray: &Gray, depth: Option<&Depth>, params: &EdgeParams) -> EdgeMap {
    let (w, h) = (gray.width, gray.height);
    let n = w * h;
    assert_eq!(gray.data.len(), n, "gray buffer size");
    let mut edges = vec![0u8; n];
    let mut orientation = vec![0f32; n];
    if w >= 3 && h >= 3 {
        let mut buf_a = vec![0f32; n];
        let mut buf_b = vec![0f32; n];
        let blurred: &[f32] = if params.sigma > 0.1 && params.sigma.is_finite() {
            gaussian_blur(w, h, &gray.data, params.sigma, &mut buf_a, &mut buf_b);
            &buf_b
        } else {
            &gray.data
        };
        // buf_a is free again after the blur; it holds the magnitude from here on.
        let mut gx = vec![0f32; n];
        let mut gy = vec![0f32; n];
        sobel(w, h, blurred, &mut gx, &mut gy, &mut buf_a);
        nms_classify(w, h, &gx, &gy, &buf_a, params.low, params.high, &mut edges);
        hysteresis(w, h, &mut edges);
        for i in 0..n {
            if edges[i] != 0 {
                orientation[i] = orientation_mod_pi(gy[i], gx[i]);
            }
        }
    }
    if params.depth_edges {
        if let Some(d) = depth {
            assert!(
                d.width == w && d.height == h,
                "depth {}x{} vs gray {w}x{h}",
                d.width,
                d.height
            );
            add_depth_edges(d, params, &mut edges, &mut orientation);
        }
    }
    EdgeMap {
        width: w,
        height: h,
        edges,
        orientation,
    }
}

/// Normalised 1-D Gaussian of radius ⌈3σ⌉ (at least 1).
pub(crate) fn gaussian_kernel(sigma: f32) -> Vec<f32> {
    let r = (3.0 * sigma).ceil().max(1.0) as usize;
    let mut k: Vec<f32> = (0..=2 * r)
        .map(|i| {
            let d = i as f32 - r as f32;
            (-(d * d) / (2.0 * sigma * sigma)).exp()
        })
        .collect();
    let s: f32 = k.iter().sum();
    k.iter_mut().for_each(|v| *v /= s);
    k
}

/// Separable blur with replicated borders: `src` → `tmp` (rows) → `out` (columns).
fn gaussian_blur(w: usize, h: usize, src: &[f32], sigma: f32, tmp: &mut [f32], out: &mut [f32]) {
    let k = gaussian_kernel(sigma);
    let r = k.len() / 2;
    // Horizontal: pad each row with replicated ends, then accumulate tap by tap so the inner
    // loop is a straight multiply-add over contiguous slices (auto-vectorised).
    let mut pad = vec![0f32; w + 2 * r];
    for y in 0..h {
        let row = &src[y * w..(y + 1) * w];
        pad[..r].fill(row[0]);
        pad[r..r + w].copy_from_slice(row);
        pad[r + w..].fill(row[w - 1]);
        let o = &mut tmp[y * w..(y + 1) * w];
        o.fill(0.0);
        for (j, &kj) in k.iter().enumerate() {
            for (ov, pv) in o.iter_mut().zip(&pad[j..j + w]) {
                *ov += kj * pv;
            }
        }
    }
    // Vertical: each output row is a weighted sum of (clamped) input rows.
    for y in 0..h {
        let o = &mut out[y * w..(y + 1) * w];
        o.fill(0.0);
        for (j, &kj) in k.iter().enumerate() {
            let sy = (y + j).saturating_sub(r).min(h - 1);
            for (ov, iv) in o.iter_mut().zip(&tmp[sy * w..(sy + 1) * w]) {
                *ov += kj * iv;
            }
        }
    }
}

/// Sobel / 8 on the interior, writing `gx`, `gy` and the *squared* magnitude (thresholds are
/// squared instead of taking 307k square roots). Border pixels get zero gradient.
fn sobel(w: usize, h: usize, p: &[f32], gx: &mut [f32], gy: &mut [f32], mag2: &mut [f32]) {
    // gx, gy are freshly zeroed; mag2 is a reused buffer: clear its border only.
    mag2[..w].fill(0.0);
    mag2[(h - 1) * w..].fill(0.0);
    for y in 1..h - 1 {
        mag2[y * w] = 0.0;
        mag2[y * w + w - 1] = 0.0;
        let up = &p[(y - 1) * w..y * w];
        let mid = &p[y * w..(y + 1) * w];
        let dn = &p[(y + 1) * w..(y + 2) * w];
        let ox = &mut gx[y * w..(y + 1) * w];
        let oy = &mut gy[y * w..(y + 1) * w];
        let om = &mut mag2[y * w..(y + 1) * w];
        for x in 1..w - 1 {
            let dx =
                (up[x + 1] - up[x - 1]) + 2.0 * (mid[x + 1] - mid[x - 1]) + (dn[x + 1] - dn[x - 1]);
            let dy = (dn[x - 1] - up[x - 1]) + 2.0 * (dn[x] - up[x]) + (dn[x + 1] - up[x + 1]);
            let (dx, dy) = (dx * 0.125, dy * 0.125);
            ox[x] = dx;
            oy[x] = dy;
            om[x] = dx * dx + dy * dy;
        }
    }
}

/// tan(22.5°): the boundary between the axis-aligned and diagonal NMS bins.
const TAN_22_5: f32 = 0.414_213_57;

/// Non-maximum suppression and double threshold on the squared magnitude `mag2` (thresholds in
/// grey levels per pixel, squared here): writes 0 (none), 1 (weak), 2 (strong).
#[allow(clippy::too_many_arguments)]
fn nms_classify(
    w: usize,
    h: usize,
    gx: &[f32],
    gy: &[f32],
    mag: &[f32],
    low: f32,
    high: f32,
    class: &mut [u8],
) {
    let sq = |t: f32| if t > 0.0 { t * t } else { 0.0 };
    let (low, high) = (sq(low), sq(high));
    class.fill(0);
    for y in 1..h - 1 {
        for x in 1..w - 1 {
            let i = y * w + x;
            let m = mag[i];
            if m.is_nan() || m < low || m <= 0.0 {
                continue;
            }
            let (ax, ay) = (gx[i].abs(), gy[i].abs());
            // Neighbour offsets along the gradient: `neg` is the lower-index side.
            let off = if ay <= TAN_22_5 * ax {
                1
            } else if ax <= TAN_22_5 * ay {
                w
            } else if (gx[i] > 0.0) == (gy[i] > 0.0) {
                w + 1
            } else {
                w - 1
            };
            if m > mag[i - off] && m >= mag[i + off] {
                class[i] = if m >= high { 2 } else { 1 };
            }
        }
    }
}

/// Keep weak pixels 8-connected to a strong one; the result is 0/1. Explicit stack, no recursion.
fn hysteresis(w: usize, h: usize, class: &mut [u8]) {
    const DONE: u8 = 3;
    let mut stack: Vec<usize> = Vec::new();
    for start in 0..w * h {
        if class[start] != 2 {
            continue;
        }
        class[start] = DONE;
        stack.push(start);
        while let Some(i) = stack.pop() {
            let (x, y) = (i % w, i / w);
            for ny in y.saturating_sub(1)..=(y + 1).min(h - 1) {
                for nx in x.saturating_sub(1)..=(x + 1).min(w - 1) {
                    let j = ny * w + nx;
                    if class[j] == 1 || class[j] == 2 {
                        class[j] = DONE;
                        stack.push(j);
                    }
                }
            }
        }
    }
    for c in class.iter_mut() {
        *c = u8::from(*c == DONE);
    }
}

/// Mark the nearer pixel of every depth discontinuity between valid 4-neighbours.
fn add_depth_edges(d: &Depth, p: &EdgeParams, edges: &mut [u8], orientation: &mut [f32]) {
    let (w, h, z) = (d.width, d.height, &d.data);
    const DEPTH_EDGE: u8 = 2; // temporary tag for depth-only edgels, orientation filled below
    let jump = |a: f32, b: f32| -> Option<bool> {
        // Some(true) = a is the nearer side of a discontinuity, Some(false) = b is.
        if !(a > 0.0 && b > 0.0) {
            return None;
        }
        let (near, far) = if a < b { (a, b) } else { (b, a) };
        (far - near > p.depth_jump_m + p.depth_jump_rel * near).then_some(a < b)
    };
    let mark = |i: usize, edges: &mut [u8]| {
        if edges[i] == 0 {
            edges[i] = DEPTH_EDGE;
        }
    };
    for y in 0..h {
        for x in 0..w {
            let i = y * w + x;
            if x + 1 < w {
                if let Some(a_near) = jump(z[i], z[i + 1]) {
                    mark(if a_near { i } else { i + 1 }, edges);
                }
            }
            if y + 1 < h {
                if let Some(a_near) = jump(z[i], z[i + w]) {
                    mark(if a_near { i } else { i + w }, edges);
                }
            }
        }
    }
    for y in 0..h {
        for x in 0..w {
            let i = y * w + x;
            if edges[i] != DEPTH_EDGE {
                continue;
            }
            edges[i] = 1;
            let c = z[i];
            let at = |dx: isize, dy: isize| -> f32 {
                let xx = (x as isize + dx).clamp(0, w as isize - 1) as usize;
                let yy = (y as isize + dy).clamp(0, h as isize - 1) as usize;
                let v = z[yy * w + xx];
                if v > 0.0 {
                    v
                } else {
                    c
                }
            };
            let gx =
                (at(1, -1) - at(-1, -1)) + 2.0 * (at(1, 0) - at(-1, 0)) + (at(1, 1) - at(-1, 1));
            let gy =
                (at(-1, 1) - at(-1, -1)) + 2.0 * (at(0, 1) - at(0, -1)) + (at(1, 1) - at(1, -1));
            orientation[i] = orientation_mod_pi(gy, gx);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;
    use std::collections::VecDeque;

    /// Slow reference: direct 2-D convolution, per-pixel NMS by atan2 binning, BFS flood fill.
    /// Returns the edge map and whether any decision was within `EPS` of flipping (then the
    /// comparison with the fast path is not meaningful for that input).
    fn reference(g: &Gray, p: &EdgeParams) -> (Vec<u8>, Vec<f32>, bool) {
        const EPS: f32 = 1e-3;
        let (w, h) = (g.width, g.height);
        let clamp = |v: isize, n: usize| v.clamp(0, n as isize - 1) as usize;
        let blurred: Vec<f32> = if p.sigma > 0.1 {
            let k = gaussian_kernel(p.sigma);
            let r = (k.len() / 2) as isize;
            (0..w * h)
                .map(|i| {
                    let (x, y) = ((i % w) as isize, (i / w) as isize);
                    let mut s = 0f64;
                    for dy in -r..=r {
                        for dx in -r..=r {
                            let wgt = k[(dy + r) as usize] as f64 * k[(dx + r) as usize] as f64;
                            s += wgt * g.at(clamp(x + dx, w), clamp(y + dy, h)) as f64;
                        }
                    }
                    s as f32
                })
                .collect()
        } else {
            g.data.clone()
        };
        let b = |x: usize, y: usize| blurred[y * w + x];
        let mut gx = vec![0f32; w * h];
        let mut gy = vec![0f32; w * h];
        let mut mag = vec![0f32; w * h];
        for y in 1..h - 1 {
            for x in 1..w - 1 {
                let mut sx = 0.0;
                let mut sy = 0.0;
                let kd = [-1.0, 0.0, 1.0];
                let ks = [1.0, 2.0, 1.0];
                for j in 0..3 {
                    for i in 0..3 {
                        let v = b(x + i - 1, y + j - 1);
                        sx += kd[i] * ks[j] * v;
                        sy += ks[i] * kd[j] * v;
                    }
                }
                gx[y * w + x] = sx / 8.0;
                gy[y * w + x] = sy / 8.0;
                mag[y * w + x] = (sx * sx + sy * sy).sqrt() / 8.0;
            }
        }
        let mut ambiguous = false;
        let mut class = vec![0u8; w * h];
        for y in 1..h - 1 {
            for x in 1..w - 1 {
                let i = y * w + x;
                let m = mag[i];
                if (m - p.low).abs() < EPS || (m - p.high).abs() < EPS {
                    ambiguous = true;
                }
                if m < p.low || m <= 0.0 {
                    continue;
                }
                let deg = gy[i].atan2(gx[i]).to_degrees().rem_euclid(180.0);
                for edge in [22.5f32, 67.5, 112.5, 157.5] {
                    if (deg - edge).abs() < 0.05 {
                        ambiguous = true;
                    }
                }
                let (ox, oy): (isize, isize) = if !(22.5..157.5).contains(&deg) {
                    (1, 0)
                } else if deg < 67.5 {
                    (1, 1)
                } else if deg <= 112.5 {
                    (0, 1)
                } else {
                    (-1, 1)
                };
                let at = |sx: isize, sy: isize| {
                    mag[(y as isize + sy) as usize * w + (x as isize + sx) as usize]
                };
                // Lower-index neighbour is the "negative" one; ties go to the lower index.
                let (lo, hi) = if oy * w as isize + ox > 0 {
                    (at(-ox, -oy), at(ox, oy))
                } else {
                    (at(ox, oy), at(-ox, -oy))
                };
                if (m - lo).abs() < EPS || (m - hi).abs() < EPS {
                    ambiguous = true;
                }
                if m > lo && m >= hi {
                    class[i] = if m >= p.high { 2 } else { 1 };
                }
            }
        }
        // Flood fill each connected component of candidates; keep it if it holds a strong one.
        let mut out = vec![0u8; w * h];
        let mut seen = vec![false; w * h];
        for s in 0..w * h {
            if class[s] == 0 || seen[s] {
                continue;
            }
            let mut comp = vec![];
            let mut q = VecDeque::from([s]);
            seen[s] = true;
            while let Some(i) = q.pop_front() {
                comp.push(i);
                let (x, y) = ((i % w) as isize, (i / w) as isize);
                for dy in -1..=1 {
                    for dx in -1..=1 {
                        let (nx, ny) = (x + dx, y + dy);
                        if nx < 0 || ny < 0 || nx >= w as isize || ny >= h as isize {
                            continue;
                        }
                        let j = ny as usize * w + nx as usize;
                        if class[j] != 0 && !seen[j] {
                            seen[j] = true;
                            q.push_back(j);
                        }
                    }
                }
            }
            if comp.iter().any(|&i| class[i] == 2) {
                for i in comp {
                    out[i] = 1;
                }
            }
        }
        let orient = (0..w * h)
            .map(|i| {
                if out[i] != 0 {
                    orientation_mod_pi(gy[i], gx[i])
                } else {
                    0.0
                }
            })
            .collect();
        (out, orient, ambiguous)
    }

    fn angle_diff(a: f32, b: f32) -> f32 {
        let d = (a - b).rem_euclid(PI);
        d.min(PI - d)
    }

    fn images() -> impl Strategy<Value = (Gray, EdgeParams)> {
        (
            3usize..18,
            3usize..18,
            0.0f32..2.0,
            1.0f32..30.0,
            1.0f32..3.0,
        )
            .prop_flat_map(|(w, h, sigma, low, ratio)| {
                proptest::collection::vec(0.0f32..255.0, w * h).prop_map(move |data| {
                    (
                        Gray {
                            width: w,
                            height: h,
                            data,
                        },
                        EdgeParams {
                            sigma,
                            low,
                            high: low * ratio,
                            depth_edges: false,
                            ..EdgeParams::default()
                        },
                    )
                })
            })
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(64))]

        #[test]
        fn matches_slow_reference((g, p) in images()) {
            let (want, want_o, ambiguous) = reference(&g, &p);
            prop_assume!(!ambiguous);
            let got = detect_edges(&g, None, &p);
            prop_assert_eq!(&got.edges, &want);
            for i in 0..want.len() {
                if want[i] != 0 {
                    prop_assert!(angle_diff(got.orientation[i], want_o[i]) < 1e-3);
                    prop_assert!((0.0..PI).contains(&got.orientation[i]));
                }
            }
        }

        #[test]
        fn never_panics_on_odd_input(w in 0usize..6, h in 0usize..6, sigma in -1.0f32..4.0, v in 0.0f32..255.0) {
            let g = Gray { width: w, height: h, data: (0..w * h).map(|i| (i as f32 * v) % 255.0).collect() };
            let d = Depth::from_metres(w, h, (0..w * h).map(|i| (i % 3) as f32).collect());
            let p = EdgeParams { sigma, ..EdgeParams::default() };
            let e = detect_edges(&g, Some(&d), &p);
            prop_assert_eq!(e.edges.len(), w * h);
        }
    }

    /// The proptest above skips ambiguous inputs; make sure most inputs are really compared.
    #[test]
    fn reference_comparison_is_rarely_skipped() {
        let mut seed = 0x2545_f491_4f6c_dd1du64;
        let mut next = move || {
            seed ^= seed << 13;
            seed ^= seed >> 7;
            seed ^= seed << 17;
            (seed >> 11) as f32 / (1u64 << 53) as f32
        };
        let mut compared = 0;
        for _ in 0..60 {
            let (w, h) = (3 + (next() * 14.0) as usize, 3 + (next() * 14.0) as usize);
            let g = Gray {
                width: w,
                height: h,
                data: (0..w * h).map(|_| next() * 255.0).collect(),
            };
            let low = 1.0 + next() * 29.0;
            let p = EdgeParams {
                sigma: next() * 2.0,
                low,
                high: low * (1.0 + next() * 2.0),
                depth_edges: false,
                ..EdgeParams::default()
            };
            let (want, _, ambiguous) = reference(&g, &p);
            if !ambiguous {
                compared += 1;
                assert_eq!(detect_edges(&g, None, &p).edges, want);
            }
        }
        assert!(compared >= 30, "only {compared} of 60 inputs compared");
    }

    #[test]
    fn rectangle_border_and_orientations() {
        let (w, h) = (60, 40);
        let (x0, y0, x1, y1) = (15, 10, 45, 30); // [x0, x1) × [y0, y1) is bright
        let mut g = Gray::filled(w, h, 60.0);
        for y in y0..y1 {
            for x in x0..x1 {
                g.data[y * w + x] = 200.0;
            }
        }
        let e = detect_edges(&g, None, &EdgeParams::intensity_only());
        let near = |v: usize, target: usize| v + 1 >= target && v <= target;
        for y in 0..h {
            for x in 0..w {
                if e.edges[y * w + x] == 0 {
                    continue;
                }
                let on_vertical = (near(x, x0) || near(x, x1)) && (y0..y1).contains(&y);
                let on_horizontal = (near(y, y0) || near(y, y1)) && (x0..x1).contains(&x);
                assert!(on_vertical || on_horizontal, "stray edgel at ({x},{y})");
                let o = e.orientation[y * w + x];
                let corner = (x as isize - x0 as isize)
                    .abs()
                    .min((x as isize - x1 as isize).abs())
                    <= 4
                    && (y as isize - y0 as isize)
                        .abs()
                        .min((y as isize - y1 as isize).abs())
                        <= 4;
                if corner {
                    continue;
                }
                if on_vertical {
                    assert!(angle_diff(o, 0.0) < 0.05, "vertical side ({x},{y}) has {o}");
                } else {
                    assert!(
                        angle_diff(o, PI / 2.0) < 0.05,
                        "horizontal side ({x},{y}) has {o}"
                    );
                }
            }
        }
        // Every side is covered away from the corners.
        for y in y0 + 2..y1 - 2 {
            for xs in [x0, x1] {
                assert!(
                    e.edges[y * w + xs - 1] + e.edges[y * w + xs] > 0,
                    "gap at ({xs},{y})"
                );
            }
        }
        for x in x0 + 2..x1 - 2 {
            for ys in [y0, y1] {
                assert!(
                    e.edges[(ys - 1) * w + x] + e.edges[ys * w + x] > 0,
                    "gap at ({x},{ys})"
                );
            }
        }
    }

    #[test]
    fn depth_step_marks_near_side_only() {
        let (w, h) = (20, 12);
        let g = Gray::filled(w, h, 128.0);
        // Left half at 0.8 m (near), right half at 1.5 m (far); a missing hole far away.
        let mut z: Vec<f32> = (0..w * h)
            .map(|i| if i % w < 9 { 0.8 } else { 1.5 })
            .collect();
        z[w + 15] = 0.0;
        let d = Depth::from_metres(w, h, z);
        let e = detect_edges(&g, Some(&d), &EdgeParams::default());
        for y in 0..h {
            for x in 0..w {
                let want = u8::from(x == 8);
                assert_eq!(e.edges[y * w + x], want, "pixel ({x},{y})");
                if want == 1 {
                    assert!(angle_diff(e.orientation[y * w + x], 0.0) < 1e-3);
                }
            }
        }
        // A small jump below threshold is not an edge, and depth edges can be switched off.
        let d2 = Depth::from_metres(
            w,
            h,
            (0..w * h)
                .map(|i| if i % w < 9 { 1.0 } else { 1.03 })
                .collect(),
        );
        assert_eq!(
            detect_edges(&g, Some(&d2), &EdgeParams::default()).count(),
            0
        );
        assert_eq!(
            detect_edges(&g, Some(&d), &EdgeParams::intensity_only()).count(),
            0
        );
    }

    #[test]
    fn horizontal_depth_step_is_half_pi() {
        let (w, h) = (10, 10);
        let g = Gray::filled(w, h, 10.0);
        let d = Depth::from_metres(
            w,
            h,
            (0..w * h)
                .map(|i| if i / w >= 5 { 0.7 } else { 2.0 })
                .collect(),
        );
        let e = detect_edges(&g, Some(&d), &EdgeParams::default());
        for x in 0..w {
            assert_eq!(e.edges[5 * w + x], 1);
            assert!(angle_diff(e.orientation[5 * w + x], PI / 2.0) < 1e-3);
        }
        assert_eq!(e.count(), w);
    }
}
