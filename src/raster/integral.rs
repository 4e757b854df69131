//! Integral images (summed-area tables) for O(1) box sums.
//!
//! Accumulation is in `f64`: a 640×480 table of squared depths (≤ 100² m² each) stays exact to
//! far below a micrometre², so variances from `E[z²] − E[z]²` do not cancel catastrophically at
//! the box sizes the detector uses.

use super::Depth;

/// A summed-area table of `(width + 1) × (height + 1)` f64 entries.
#[derive(Clone, Debug)]
pub struct Integral {
    /// Columns of the source raster.
    pub width: usize,
    /// Rows of the source raster.
    pub height: usize,
    /// `(width + 1) × (height + 1)` prefix sums, row-major; row 0 and column 0 are zero.
    pub data: Vec<f64>,
}

impl Integral {
    /// The table of `values` (`width × height`, row-major).
    ///
    /// # Panics
    /// If `values.len() != width * height`.
    pub fn new(width: usize, height: usize, values: &[f32]) -> Integral {
        assert_eq!(values.len(), width * height, "integral source size");
        Integral::from_fn(width, height, |i| values[i] as f64)
    }

    /// The table of `f(i)` for every row-major index `i` in `0..width * height`.
    pub fn from_fn(width: usize, height: usize, mut f: impl FnMut(usize) -> f64) -> Integral {
        let stride = width + 1;
        let mut data = vec![0.0f64; stride * (height + 1)];
        for y in 0..height {
            let (prev, cur) = data.split_at_mut((y + 1) * stride);
            let prev = &prev[y * stride..];
            let cur = &mut cur[..stride];
            let mut row = 0.0f64;
            for x in 0..width {
                row += f(y * width + x);
                cur[x + 1] = prev[x + 1] + row;
            }
        }
        Integral {
            width,
            height,
            data,
        }
    }

    /// Sum over `[x0, x1) × [y0, y1)`; coordinates must be within the raster (`x1 ≤ width`).
    /// An empty box (`x1 ≤ x0` or `y1 ≤ y0`) sums to 0.
    ///
    /// # Panics
    /// If `x1 > width` or `y1 > height` (programmer error: callers clamp boxes).
    #[inline]
    pub fn sum(&self, x0: usize, y0: usize, x1: usize, y1: usize) -> f64 {
        assert!(
            x1 <= self.width && y1 <= self.height,
            "box [{x0},{x1})x[{y0},{y1}) outside {}x{}",
            self.width,
            self.height
        );
        if x1 <= x0 || y1 <= y0 {
            return 0.0;
        }
        let s = self.width + 1;
        let d = &self.data;
        d[y1 * s + x1] - d[y0 * s + x1] - d[y1 * s + x0] + d[y0 * s + x0]
    }
}

/// Mean and spread of the valid depth in a box.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DepthStats {
    /// Number of valid pixels.
    pub count: f64,
    /// Pixels in the box.
    pub area: f64,
    /// Mean valid depth, metres (0 if `count == 0`).
    pub mean: f64,
    /// Standard deviation of valid depth, metres (0 if `count < 2`).
    pub std: f64,
}

/// Integral images of the sum, square sum and count of *valid* depth.
#[derive(Clone, Debug)]
pub struct DepthIntegrals {
    /// Σ z over valid pixels.
    pub sum: Integral,
    /// Σ z² over valid pixels.
    pub sum_sq: Integral,
    /// Number of valid pixels.
    pub count: Integral,
}

impl DepthIntegrals {
    /// Build the three tables in one pass (valid pixels are those with `z > 0`, see [`Depth`]).
    pub fn new(depth: &Depth) -> DepthIntegrals {
        let (w, h) = (depth.width, depth.height);
        assert_eq!(depth.data.len(), w * h, "depth buffer size");
        let stride = w + 1;
        let len = stride * (h + 1);
        let (mut s1, mut s2, mut c) = (vec![0f64; len], vec![0f64; len], vec![0f64; len]);
        for y in 0..h {
            let src = &depth.data[y * w..(y + 1) * w];
            let (a, b) = (y * stride, (y + 1) * stride);
            let (mut r1, mut r2, mut rc) = (0f64, 0f64, 0f64);
            for (x, &z) in src.iter().enumerate() {
                if z > 0.0 && z.is_finite() {
                    let z = z as f64;
                    r1 += z;
                    r2 += z * z;
                    rc += 1.0;
                }
                s1[b + x + 1] = s1[a + x + 1] + r1;
                s2[b + x + 1] = s2[a + x + 1] + r2;
                c[b + x + 1] = c[a + x + 1] + rc;
            }
        }
        let table = |data| Integral {
            width: w,
            height: h,
            data,
        };
        DepthIntegrals {
            sum: table(s1),
            sum_sq: table(s2),
            count: table(c),
        }
    }

    /// Statistics of the valid depth in `[x0, x1) × [y0, y1)` (clamped by the caller).
    /// `std` is the population standard deviation (divides by `count`).
    ///
    /// # Panics
    /// If the box exceeds the map (see [`Integral::sum`]).
    pub fn stats(&self, x0: usize, y0: usize, x1: usize, y1: usize) -> DepthStats {
        let area = (x1.saturating_sub(x0) * y1.saturating_sub(y0)) as f64;
        // Counts are integers summed exactly in f64; round away any representation noise.
        let count = self.count.sum(x0, y0, x1, y1).round();
        if count < 1.0 {
            return DepthStats {
                count: 0.0,
                area,
                mean: 0.0,
                std: 0.0,
            };
        }
        let s = self.sum.sum(x0, y0, x1, y1);
        let mean = s / count;
        let std = if count < 2.0 {
            0.0
        } else {
            let var = self.sum_sq.sum(x0, y0, x1, y1) / count - mean * mean;
            var.max(0.0).sqrt()
        };
        DepthStats {
            count,
            area,
            mean,
            std,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn brute_sum(w: usize, v: &[f32], x0: usize, y0: usize, x1: usize, y1: usize) -> f64 {
        let mut s = 0.0;
        for y in y0..y1 {
            for x in x0..x1 {
                s += v[y * w + x] as f64;
            }
        }
        s
    }

    fn brute_stats(d: &Depth, x0: usize, y0: usize, x1: usize, y1: usize) -> DepthStats {
        let mut zs = Vec::new();
        for y in y0..y1 {
            for x in x0..x1 {
                let z = d.at(x, y);
                if z > 0.0 {
                    zs.push(z as f64);
                }
            }
        }
        let n = zs.len() as f64;
        let mean = if zs.is_empty() {
            0.0
        } else {
            zs.iter().sum::<f64>() / n
        };
        let std = if zs.len() < 2 {
            0.0
        } else {
            (zs.iter().map(|z| (z - mean) * (z - mean)).sum::<f64>() / n).sqrt()
        };
        DepthStats {
            count: n,
            area: ((x1 - x0) * (y1 - y0)) as f64,
            mean,
            std,
        }
    }

    fn raster() -> impl Strategy<Value = (usize, usize, Vec<f32>)> {
        (1usize..20, 1usize..20).prop_flat_map(|(w, h)| {
            (
                Just(w),
                Just(h),
                proptest::collection::vec(
                    prop_oneof![Just(0.0f32), 0.3f32..8.0, Just(f32::NAN), -1.0f32..0.0],
                    w * h,
                ),
            )
        })
    }

    fn boxed() -> impl Strategy<Value = (usize, usize, Vec<f32>, [usize; 4])> {
        raster().prop_flat_map(|(w, h, v)| {
            (
                Just(w),
                Just(h),
                Just(v),
                (0..=w, 0..=w, 0..=h, 0..=h)
                    .prop_map(|(a, b, c, d)| [a.min(b), c.min(d), a.max(b), c.max(d)]),
            )
        })
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(64))]

        #[test]
        fn sums_match_brute_force((w, h, v, b) in boxed()) {
            let v: Vec<f32> = v.iter().map(|z| if z.is_finite() { *z } else { 1.5 }).collect();
            let ii = Integral::new(w, h, &v);
            let got = ii.sum(b[0], b[1], b[2], b[3]);
            let want = brute_sum(w, &v, b[0], b[1], b[2], b[3]);
            prop_assert!((got - want).abs() < 1e-6 * (1.0 + want.abs()), "{got} vs {want}");
        }

        #[test]
        fn depth_stats_match_brute_force((w, h, v, b) in boxed()) {
            let d = Depth::from_metres(w, h, v);
            let di = DepthIntegrals::new(&d);
            let got = di.stats(b[0], b[1], b[2], b[3]);
            let want = brute_stats(&d, b[0], b[1], b[2], b[3]);
            prop_assert_eq!(got.count, want.count);
            prop_assert_eq!(got.area, want.area);
            prop_assert!((got.mean - want.mean).abs() < 1e-9, "{got:?} vs {want:?}");
            prop_assert!((got.std - want.std).abs() < 1e-6, "{got:?} vs {want:?}");
        }
    }

    #[test]
    fn empty_box_and_missing_depth() {
        let d = Depth::missing(4, 3);
        let di = DepthIntegrals::new(&d);
        let s = di.stats(0, 0, 4, 3);
        assert_eq!((s.count, s.area, s.mean, s.std), (0.0, 12.0, 0.0, 0.0));
        assert_eq!(di.sum.sum(2, 1, 2, 3), 0.0);
    }

    #[test]
    fn constant_depth_has_zero_std() {
        let d = Depth::from_metres(5, 5, vec![1.234; 25]);
        let s = DepthIntegrals::new(&d).stats(1, 1, 5, 4);
        assert_eq!(s.count, 12.0);
        assert!((s.mean - 1.234f32 as f64).abs() < 1e-12);
        assert!(s.std < 1e-6);
    }
}
