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
}

impl GapFill {
    /// No filling.
    pub const OFF: GapFill = GapFill {
        max_px: 0,
        max_step: 0.0,
    };

    /// What the scene stage and the shape descriptor use: runs of up to 8 pixels at the
    /// analysis resolution (about 16 in a 640-pixel frame, 2–3 cm at a metre), ends within
    /// 5 % of each other. Chosen by shape-only cross-validation on mosd-learn with stereo-like
    /// test depth (`docs/accuracy.md`, "Short depth gaps filled").
    pub const DEFAULT: GapFill = GapFill {
        max_px: 8,
        max_step: 0.05,
    };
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

/// Fill one line (`n` samples, `stride` apart, from `start`) of `src` into `out` (only its
/// missing samples; `out` holds 0 where this line fills nothing).
fn fill_line(src: &[f32], out: &mut [f32], start: usize, stride: usize, n: usize, p: &GapFill) {
    let mut last: Option<(usize, f32)> = None;
    for i in 0..n {
        let z = src[start + i * stride];
        if !valid(z) {
            continue;
        }
        if let Some((l, zl)) = last {
            let gap = i - l - 1;
            if gap >= 1 && gap <= p.max_px && (z - zl).abs() <= p.max_step * z.min(zl) {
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

    proptest! {
        /// The two-pass scan equals the per-pixel oracle, never changes a measured pixel, and
        /// fills only missing ones.
        #[test]
        fn the_scan_matches_the_oracle(
            w in 1usize..14,
            h in 1usize..10,
            max_px in 0usize..6,
            max_step in 0.0f32..0.2,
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
            let p = GapFill { max_px, max_step };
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
