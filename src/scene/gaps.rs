//! Short gaps in a depth map filled across, before the scene stage segments it. No I/O.
//!
//! A stereo camera finds nothing to match where the image has no texture (a white bowl's
//! wall, a plain carton face), and a Kinect loses the odd pixel on dark or shiny spots, so an
//! object's depth can come with holes that cut its segment apart or shrink it below the
//! smallest segment. A run of missing pixels along a row or a column, no longer than
//! [`GapFill::max_px`], whose two valid ends agree within [`GapFill::max_step`] of their
//! depth, is filled by interpolating *inverse* depth between the ends (exact on any plane,
//! whose inverse depth is affine in the pixel coordinates). A run that ends on a depth jump
//! (an object's silhouette against the background) or at the border is left missing, so no
//! depth is invented across a silhouette. Where both a row and a column fill a pixel, it gets
//! their mean.
//!
//! Hand-written: a two-pass scan over the analysis-resolution map, O(pixels), on the scene
//! stage's path; no crate in the tree does this (imageproc's morphology closes masks, not
//! depth values).

use crate::raster::Depth;

/// Settings of [`fill_gaps`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GapFill {
    /// Longest run of missing pixels that is filled, along a row or a column, in pixels of
    /// the map it is given (the scene stage's analysis resolution); 0 turns filling off.
    pub max_px: usize,
    /// The run's two valid ends must differ in depth by at most this fraction of the nearer.
    pub max_step: f32,
    /// Ends that differ by more than this fraction of the nearer (the segmentation's depth
    /// jump, [`GapFill::within`]) are bridged only where the surface's slope on both sides,
    /// carried across the run, lands within half of it of the other end: a steep surface
    /// (a bowl's wall seen obliquely), never a step between two surfaces (a mug 4 cm in front
    /// of a box). Infinite: no such test.
    pub jump: f32,
}

impl GapFill {
    /// No filling.
    pub const OFF: GapFill = GapFill {
        max_px: 0,
        max_step: 0.0,
        jump: f32::INFINITY,
    };

    /// What the scene stage and the shape descriptor use: runs of up to 8 pixels at the
    /// analysis resolution (about 16 in a 640-pixel frame, 2–3 cm at a metre), ends within
    /// 5 % of each other, and beyond the segmentation's 3 % depth jump only where the slope
    /// carries across ([`GapFill::jump`]). Chosen by shape-only cross-validation on
    /// mosd-learn with stereo-like test depth (`docs/accuracy.md`, "Short depth gaps
    /// filled"); the slope test since session 14, so that filling never joins two surfaces
    /// that segmenting would cut apart.
    pub const DEFAULT: GapFill = GapFill {
        max_px: 8,
        max_step: 0.05,
        jump: 0.03,
    };

    /// These settings with the slope test at the segmentation's `depth_jump` (at most the
    /// settings' own): what the scene stage fills with, so that a gap is never bridged across
    /// a step its segmentation cuts at.
    pub fn within(self, depth_jump: f32) -> GapFill {
        GapFill {
            jump: if depth_jump.is_finite() && depth_jump >= 0.0 {
                self.jump.min(depth_jump)
            } else {
                self.jump
            },
            ..self
        }
    }
}

impl Default for GapFill {
    /// [`GapFill::DEFAULT`].
    fn default() -> Self {
        GapFill::DEFAULT
    }
}

/// Whether depth `z` is a measurement (missing depth is 0; NaN and negative values count as
/// missing too).
fn valid(z: f32) -> bool {
    z > 0.0 && z.is_finite()
}

/// The depth slope, per sample, at valid sample `at` of a line, looking away from the run:
/// `dir` = −1 toward lower indices, +1 toward higher. Over two samples where both are
/// valid (halving quantisation noise), else over one; `None` without a valid neighbour.
fn slope(get: &dyn Fn(usize) -> f32, n: usize, at: usize, dir: isize) -> Option<f32> {
    let step = |k: usize| -> Option<usize> {
        let j = at as isize + dir * k as isize;
        (j >= 0 && (j as usize) < n).then_some(j as usize)
    };
    let z = get(at);
    for k in [2usize, 1] {
        if let Some(j) = step(k) {
            let zj = get(j);
            if valid(zj) {
                // Change of depth per sample going *toward* the run.
                return Some((z - zj) / k as f32);
            }
        }
    }
    None
}

/// Whether a run between valid samples `l` and `r` (ends `zl`, `zr`) of a line may be
/// filled: at most `max_px` long, ends within `max_step`, and beyond `jump` only where each
/// side's slope carried across the run lands within `jump / 2` of the other end.
fn bridges(get: &dyn Fn(usize) -> f32, n: usize, l: usize, r: usize, p: &GapFill) -> bool {
    let (zl, zr) = (get(l), get(r));
    let gap = r - l - 1;
    let near = zl.min(zr);
    if gap < 1 || gap > p.max_px || (zr - zl).abs() > p.max_step * near {
        return false;
    }
    if (zr - zl).abs() <= p.jump * near {
        return true;
    }
    let tol = 0.5 * p.jump * near;
    let span = (r - l) as f32;
    match (slope(get, n, l, -1), slope(get, n, r, 1)) {
        (Some(sl), Some(sr)) => {
            (zl + sl * span - zr).abs() <= tol && (zr + sr * span - zl).abs() <= tol
        }
        _ => false,
    }
}

/// Fill one line (`n` samples, `stride` apart, from `start`) of `src` into `out` (only its
/// missing samples; `out` holds 0 where this line fills nothing).
fn fill_line(src: &[f32], out: &mut [f32], start: usize, stride: usize, n: usize, p: &GapFill) {
    let get = |k: usize| src[start + k * stride];
    let mut last: Option<(usize, f32)> = None;
    for i in 0..n {
        let z = get(i);
        if !valid(z) {
            continue;
        }
        if let Some((l, zl)) = last {
            if i > l + 1 && bridges(&get, n, l, i, p) {
                let (il, ir) = (1.0 / zl, 1.0 / z);
                let span = (i - l) as f32;
                for k in l + 1..i {
                    let t = (k - l) as f32 / span;
                    out[start + k * stride] = 1.0 / (il + t * (ir - il));
                }
            }
        }
        last = Some((i, z));
    }
}

/// `depth` with its short gaps filled (see the module doc); the same map when `p.max_px` is 0.
pub fn fill_gaps(depth: &Depth, p: &GapFill) -> Depth {
    let (w, h) = (depth.width, depth.height);
    if p.max_px == 0 || w == 0 || h == 0 || depth.data.len() != w * h {
        return depth.clone();
    }
    let src = &depth.data;
    let mut rows = vec![0.0f32; w * h];
    let mut cols = vec![0.0f32; w * h];
    for y in 0..h {
        fill_line(src, &mut rows, y * w, 1, w, p);
    }
    for x in 0..w {
        fill_line(src, &mut cols, x, w, h, p);
    }
    let data = src
        .iter()
        .zip(rows.iter().zip(&cols))
        .map(|(&z, (&r, &c))| {
            if valid(z) {
                z
            } else {
                match (r > 0.0, c > 0.0) {
                    (true, true) => 0.5 * (r + c),
                    (true, false) => r,
                    (false, true) => c,
                    (false, false) => z,
                }
            }
        })
        .collect();
    Depth {
        width: w,
        height: h,
        data,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// The oracle, pixel by pixel: for each missing pixel, the nearest valid sample on each
    /// side along its row (and, separately, its column); filled when both exist, the run
    /// between them is at most `max_px` long and their depths agree.
    fn reference(depth: &Depth, p: &GapFill) -> Depth {
        let (w, h) = (depth.width, depth.height);
        let at = |x: usize, y: usize| depth.data[y * w + x];
        let along = |len: usize, i: usize, get: &dyn Fn(usize) -> f32| -> Option<f32> {
            let l = (0..i).rev().find(|&k| valid(get(k)))?;
            let r = (i + 1..len).find(|&k| valid(get(k)))?;
            let (zl, zr) = (get(l), get(r));
            if r - l - 1 > p.max_px || (zl - zr).abs() > p.max_step * zl.min(zr) {
                return None;
            }
            if (zl - zr).abs() > p.jump * zl.min(zr) {
                // A step beyond the jump: only where the straight line through the two
                // samples beyond each end (two apart if the farther is valid, else one)
                // reaches the other end within half the jump.
                let beyond = |end: usize, toward_lower: bool| -> Option<f32> {
                    for k in [2usize, 1] {
                        let j = if toward_lower {
                            end.checked_sub(k)?
                        } else {
                            end + k
                        };
                        if j < len && valid(get(j)) {
                            let per = (get(end) - get(j)) / k as f32;
                            return Some(get(end) + per * (r - l) as f32);
                        }
                    }
                    None
                };
                let tol = 0.5 * p.jump * zl.min(zr);
                let ok = matches!(
                    (beyond(l, true), beyond(r, false)),
                    (Some(a), Some(b)) if (a - zr).abs() <= tol && (b - zl).abs() <= tol
                );
                if !ok {
                    return None;
                }
            }
            let t = (i - l) as f32 / (r - l) as f32;
            Some(1.0 / (1.0 / zl + t * (1.0 / zr - 1.0 / zl)))
        };
        let mut data = depth.data.clone();
        if p.max_px == 0 {
            return depth.clone();
        }
        for y in 0..h {
            for x in 0..w {
                if valid(at(x, y)) {
                    continue;
                }
                let r = along(w, x, &|k| at(k, y));
                let c = along(h, y, &|k| at(x, k));
                data[y * w + x] = match (r, c) {
                    (Some(a), Some(b)) => 0.5 * (a + b),
                    (Some(a), None) | (None, Some(a)) => a,
                    (None, None) => at(x, y),
                };
            }
        }
        Depth {
            width: w,
            height: h,
            data,
        }
    }

    const P: GapFill = GapFill {
        max_px: 4,
        max_step: 0.03,
        jump: f32::INFINITY,
    };

    /// A tilted plane's depth on a `w × h` grid: inverse depth affine in the pixel.
    fn plane(w: usize, h: usize) -> Depth {
        let data = (0..w * h)
            .map(|k| {
                let (x, y) = ((k % w) as f32, (k / w) as f32);
                1.0 / (1.0 + 0.004 * x + 0.006 * y)
            })
            .collect();
        Depth {
            width: w,
            height: h,
            data,
        }
    }

    #[test]
    fn a_short_hole_in_a_plane_is_filled_with_the_plane() {
        let truth = plane(20, 12);
        let mut d = truth.clone();
        for y in 4..7 {
            for x in 8..11 {
                d.data[y * 20 + x] = 0.0;
            }
        }
        let f = fill_gaps(&d, &P);
        for (a, b) in f.data.iter().zip(&truth.data) {
            assert!((a - b).abs() < 1e-5, "{a} vs {b}");
        }
    }

    #[test]
    fn no_depth_is_invented_across_a_jump_a_long_gap_or_the_border() {
        // One row each (so no column fills): 1 m, a 2-pixel gap, 1.5 m (a silhouette); a
        // 6-pixel gap, too long; a gap that reaches the border; and a 2-pixel gap between
        // ends 4 % apart, which is filled.
        let row = |data: Vec<f32>| Depth {
            width: data.len(),
            height: 1,
            data,
        };
        let jump = row(vec![1.0, 1.0, 1.0, 0.0, 0.0, 1.5, 1.5]);
        assert_eq!(
            fill_gaps(&jump, &P),
            jump,
            "a gap across a jump stays missing"
        );
        let long = row(vec![1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0]);
        assert_eq!(
            fill_gaps(&long, &P),
            long,
            "a gap longer than max_px stays missing"
        );
        let border = row(vec![1.0, 1.0, 0.0, 0.0]);
        assert_eq!(
            fill_gaps(&border, &P),
            border,
            "a gap at the border stays missing"
        );
        let close = row(vec![1.0, 0.0, 0.0, 1.04]);
        let wide = GapFill {
            max_step: 0.05,
            ..P
        };
        assert_eq!(fill_gaps(&close, &P), close, "4 % apart is a jump at 3 %");
        let f = fill_gaps(&close, &wide);
        assert!(
            f.data[1] > 1.0 && f.data[1] < f.data[2] && f.data[2] < 1.04,
            "{f:?}"
        );
        assert_eq!(fill_gaps(&close, &GapFill::OFF), close);
    }

    /// Beyond the segmentation's jump, a gap is bridged on a steep surface whose slope
    /// carries across, never on a step between two flat surfaces: a mug 4 cm in front of a
    /// box at a metre, one pixel missing between them, stays apart.
    #[test]
    fn a_step_is_never_bridged_but_a_steep_slope_is() {
        let row = |data: Vec<f32>| Depth {
            width: data.len(),
            height: 1,
            data,
        };
        let p = GapFill::DEFAULT.within(0.03);
        let step = row(vec![0.96, 0.96, 0.96, 0.0, 1.0, 1.0, 1.0]);
        assert_eq!(fill_gaps(&step, &p), step, "a 4 % step stays missing");
        // Without the slope test (the settings until session 14) it was bridged.
        let old = GapFill {
            jump: f32::INFINITY,
            ..GapFill::DEFAULT
        };
        assert!(fill_gaps(&step, &old).data[3] > 0.0);
        // A wall receding 1.5 % a pixel: 4.5 % across the gap, bridged.
        let slope: Vec<f32> = (0..8).map(|k| 1.0 + 0.015 * k as f32).collect();
        let mut holed = slope.clone();
        holed[4] = 0.0;
        holed[5] = 0.0;
        let f = fill_gaps(&row(holed), &p);
        assert!((f.data[4] - slope[4]).abs() < 2e-3, "{f:?}");
        assert!((f.data[5] - slope[5]).abs() < 2e-3, "{f:?}");
        // And the same ends with no slope beyond them (flat either side): a step, not filled.
        let flat = row(vec![1.0, 1.0, 1.0, 0.0, 0.0, 1.045, 1.045, 1.045]);
        assert_eq!(fill_gaps(&flat, &p), flat);
    }

    proptest! {
        /// The two-pass scan equals the per-pixel oracle, never changes a measured pixel, and
        /// fills only missing ones.
        #[test]
        fn the_scan_matches_the_oracle(
            w in 1usize..14,
            h in 1usize..10,
            max_px in 0usize..6,
            max_step in 0.0f32..0.2,
            jump in prop_oneof![Just(f32::INFINITY), 0.0f32..0.1],
            seed in any::<u64>(),
        ) {
            let mut s = seed | 1;
            let mut next = || {
                s ^= s << 13;
                s ^= s >> 7;
                s ^= s << 17;
                s
            };
            let data = (0..w * h)
                .map(|_| match next() % 5 {
                    0 | 1 => 0.0,
                    2 => f32::NAN,
                    _ => 0.5 + (next() % 1000) as f32 / 1000.0,
                })
                .collect();
            let d = Depth { width: w, height: h, data };
            let p = GapFill { max_px, max_step, jump };
            let got = fill_gaps(&d, &p);
            let want = reference(&d, &p);
            for ((g, r), z) in got.data.iter().zip(&want.data).zip(&d.data) {
                if valid(*z) {
                    prop_assert_eq!(g.to_bits(), z.to_bits());
                } else if valid(*r) {
                    prop_assert!((g - r).abs() <= 1e-5 * r, "{} vs {}", g, r);
                } else {
                    prop_assert_eq!(g.to_bits(), z.to_bits());
                }
            }
        }
    }
}
