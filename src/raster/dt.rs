//! Exact Euclidean distance transform with the nearest edgel's index.
//!
//! Felzenszwalb & Huttenlocher, "Distance Transforms of Sampled Functions", Theory of Computing
//! 8 (2012): the squared EDT is separable, so a 1-D transform along every column followed by a
//! 1-D transform of the result along every row is exact. Each 1-D pass is the lower envelope of
//! parabolas `(q − p)² + f(p)`, linear time. We also carry the argmin through both passes, which
//! gives the nearest edgel's index (imageproc 0.27 has no labels, and the oriented chamfer term
//! needs the orientation *at the nearest edgel*; that is why this is hand-written).
//!
//! The column pass works on a binary function (0 at edgels, ∞ elsewhere), where the lower
//! envelope reduces to "nearest edgel above or below": we compute it with two sweeps over the
//! rows, which walks memory row by row instead of down strided columns. The row pass is the
//! general lower-envelope algorithm.

/// Distance to, and index of, the nearest edgel at every pixel.
#[derive(Clone, Debug, PartialEq)]
pub struct DistanceMap {
    /// Columns.
    pub width: usize,
    /// Rows.
    pub height: usize,
    /// Euclidean distance in pixels to the nearest edgel (`f32::INFINITY` if there is none).
    pub dist: Vec<f32>,
    /// Row-major index `y · width + x` of that edgel (`u32::MAX` if there is none).
    pub nearest: Vec<u32>,
}

impl DistanceMap {
    /// Distance at column `x`, row `y`.
    ///
    /// # Panics
    /// If `(x, y)` is outside the map.
    #[inline]
    pub fn dist_at(&self, x: usize, y: usize) -> f32 {
        self.dist[y * self.width + x]
    }

    /// Nearest edgel `(x, y)` from column `x`, row `y`, or `None` if the mask had no edgel.
    ///
    /// # Panics
    /// If `(x, y)` is outside the map.
    #[inline]
    pub fn nearest_at(&self, x: usize, y: usize) -> Option<(usize, usize)> {
        let n = self.nearest[y * self.width + x];
        (n != u32::MAX).then(|| (n as usize % self.width, n as usize / self.width))
    }
}

const NONE: u32 = u32::MAX;

/// The transform of a binary map (`mask[i] != 0` marks an edgel).
///
/// # Panics
/// If `mask.len() != width * height`, or if `width * height` does not fit in `u32` indices.
pub fn distance_transform(width: usize, height: usize, mask: &[u8]) -> DistanceMap {
    let n = width * height;
    assert_eq!(mask.len(), n, "distance transform mask size");
    assert!(n < u32::MAX as usize, "image too large for u32 labels");
    let mut dist = vec![f32::INFINITY; n];
    let mut nearest = vec![NONE; n];
    if n == 0 {
        return DistanceMap {
            width,
            height,
            dist,
            nearest,
        };
    }

    // Column pass: `col_row[i]` = row of the nearest edgel in pixel i's column (NONE if none).
    // Forward sweep records the last edgel at or above; backward sweep compares with the next
    // edgel at or below. Stored in `nearest` to avoid another allocation.
    let col_row = &mut nearest;
    let mut last = vec![NONE; width];
    for y in 0..height {
        let m = &mask[y * width..(y + 1) * width];
        let out = &mut col_row[y * width..(y + 1) * width];
        for x in 0..width {
            if m[x] != 0 {
                last[x] = y as u32;
            }
            out[x] = last[x];
        }
    }
    last.fill(NONE);
    for y in (0..height).rev() {
        let m = &mask[y * width..(y + 1) * width];
        let out = &mut col_row[y * width..(y + 1) * width];
        for x in 0..width {
            if m[x] != 0 {
                last[x] = y as u32;
            }
            let below = last[x];
            if below != NONE {
                let above = out[x];
                // Distance below is below − y; above is y − above. Prefer the strictly nearer.
                if above == NONE || (below as usize - y) < (y - above as usize) {
                    out[x] = below;
                }
            }
        }
    }

    // Row pass: lower envelope of parabolas (x − p)² + f(p), f(p) = squared column distance.
    // All quantities are integers, so the envelope is built with exact integer arithmetic:
    // intersections are kept as fractions and compared by cross-multiplication (no division,
    // no rounding; ≈ 2× faster than f64 here).
    let mut f = vec![0i64; width];
    let mut rows = vec![NONE; width];
    let mut env = Envelope::new(width);
    for y in 0..height {
        let span = y * width..(y + 1) * width;
        rows.copy_from_slice(&col_row[span.clone()]);
        for (fx, &r) in f.iter_mut().zip(&rows) {
            *fx = if r == NONE {
                INF
            } else {
                let d = r as i64 - y as i64;
                d * d
            };
        }
        let out_d = &mut dist[span.clone()];
        let out_n = &mut col_row[span];
        let Some(k_max) = env.build(&f) else {
            // No column has an edgel: the whole mask is empty.
            out_n.fill(NONE);
            continue;
        };
        let mut k = 0usize;
        for x in 0..width {
            // Advance while the next boundary z[k+1] = num/den lies strictly left of x.
            while k < k_max && env.num[k + 1] < x as i64 * env.den[k + 1] {
                k += 1;
            }
            let p = env.v[k];
            let dx = x as i64 - p as i64;
            out_d[x] = ((dx * dx + f[p]) as f64).sqrt() as f32;
            out_n[x] = rows[p] * width as u32 + p as u32;
        }
    }
    DistanceMap {
        width,
        height,
        dist,
        nearest,
    }
}

/// Marks a column with no edgel in the row pass.
const INF: i64 = i64::MAX;

/// Scratch for the 1-D lower envelope: parabola apexes `v` and boundaries `num/den`
/// (`boundary k` separates parabola `k − 1` from `k`; boundary 0 is −∞ and never read).
struct Envelope {
    v: Vec<usize>,
    num: Vec<i64>,
    den: Vec<i64>,
}

impl Envelope {
    fn new(n: usize) -> Envelope {
        Envelope {
            v: vec![0; n.max(1)],
            num: vec![0; n.max(1)],
            den: vec![1; n.max(1)],
        }
    }

    /// Build the lower envelope of the parabolas `(x − q)² + f[q]` over the finite entries of
    /// `f`; returns the index of the last parabola, or `None` if every entry is infinite.
    fn build(&mut self, f: &[i64]) -> Option<usize> {
        let mut k: Option<usize> = None;
        for (q, &fq) in f.iter().enumerate() {
            if fq == INF {
                continue;
            }
            let Some(mut kk) = k else {
                self.v[0] = q;
                k = Some(0);
                continue;
            };
            let (qi, hq) = (q as i64, fq + (q * q) as i64);
            let (mut num, mut den);
            loop {
                let p = self.v[kk];
                let pi = p as i64;
                // Intersection of parabolas p < q: s = (f_q + q² − f_p − p²) / (2(q − p)).
                num = hq - (f[p] + pi * pi);
                den = 2 * (qi - pi);
                // Pop p while s ≤ boundary(kk) (boundary 0 is −∞: never pop the first).
                if kk > 0 && num * self.den[kk] <= self.num[kk] * den {
                    kk -= 1;
                } else {
                    break;
                }
            }
            kk += 1;
            self.v[kk] = q;
            self.num[kk] = num;
            self.den[kk] = den;
            k = Some(kk);
        }
        k
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// Obviously-correct reference: for every pixel, scan every edgel.
    fn brute(width: usize, height: usize, mask: &[u8]) -> Vec<f32> {
        let edgels: Vec<(usize, usize)> = (0..width * height)
            .filter(|&i| mask[i] != 0)
            .map(|i| (i % width, i / width))
            .collect();
        (0..width * height)
            .map(|i| {
                let (x, y) = ((i % width) as f64, (i / width) as f64);
                edgels
                    .iter()
                    .map(|&(ex, ey)| ((ex as f64 - x).powi(2) + (ey as f64 - y).powi(2)).sqrt())
                    .fold(f64::INFINITY, f64::min) as f32
            })
            .collect()
    }

    fn check(width: usize, height: usize, mask: &[u8]) -> Result<(), TestCaseError> {
        let dm = distance_transform(width, height, mask);
        let want = brute(width, height, mask);
        prop_assert_eq!(dm.dist.len(), width * height);
        for (i, &exp) in want.iter().enumerate() {
            let (x, y) = (i % width, i / width);
            let got = dm.dist[i];
            if exp.is_infinite() {
                prop_assert!(got.is_infinite(), "pixel {i}: {got} vs inf");
                prop_assert_eq!(dm.nearest[i], u32::MAX);
                continue;
            }
            prop_assert!((got - exp).abs() < 1e-4, "pixel ({x},{y}): {got} vs {exp}");
            let n = dm.nearest[i] as usize;
            prop_assert!(n < width * height, "label {n} out of range");
            prop_assert!(mask[n] != 0, "label {n} is not an edgel");
            let (nx, ny) = ((n % width) as f64, (n / width) as f64);
            let d = ((nx - x as f64).powi(2) + (ny - y as f64).powi(2)).sqrt() as f32;
            prop_assert!((d - got).abs() < 1e-4, "label distance {d} vs dist {got}");
        }
        Ok(())
    }

    fn masks() -> impl Strategy<Value = (usize, usize, Vec<u8>)> {
        (1usize..24, 1usize..24, 0.0f64..0.5).prop_flat_map(|(w, h, p)| {
            (
                Just(w),
                Just(h),
                proptest::collection::vec(proptest::bool::weighted(p.max(1e-3)), w * h)
                    .prop_map(|v| v.into_iter().map(u8::from).collect()),
            )
        })
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(64))]

        #[test]
        fn matches_brute_force((w, h, mask) in masks()) {
            check(w, h, &mask)?;
        }

        #[test]
        fn single_edgel_anywhere(w in 1usize..30, h in 1usize..30, seed in any::<usize>()) {
            let mut mask = vec![0u8; w * h];
            mask[seed % (w * h)] = 1;
            check(w, h, &mask)?;
        }
    }

    #[test]
    fn empty_mask_is_infinite() {
        let dm = distance_transform(7, 5, &[0; 35]);
        assert!(dm.dist.iter().all(|d| d.is_infinite()));
        assert!(dm.nearest.iter().all(|&n| n == u32::MAX));
        assert_eq!(dm.nearest_at(3, 3), None);
    }

    #[test]
    fn full_mask_is_zero_and_self_labelled() {
        let dm = distance_transform(6, 4, &[1; 24]);
        assert!(dm.dist.iter().all(|&d| d == 0.0));
        assert!(dm.nearest.iter().enumerate().all(|(i, &n)| n as usize == i));
    }

    #[test]
    fn zero_sized() {
        let dm = distance_transform(0, 5, &[]);
        assert!(dm.dist.is_empty() && dm.nearest.is_empty());
    }

    #[test]
    fn known_geometry() {
        // One edgel at (2, 1) in a 5×4 map: the far corner (4, 3) is √8 away.
        let mut mask = vec![0u8; 20];
        mask[5 + 2] = 1;
        let dm = distance_transform(5, 4, &mask);
        assert!((dm.dist_at(4, 3) - 8f32.sqrt()).abs() < 1e-6);
        assert_eq!(dm.nearest_at(0, 0), Some((2, 1)));
    }
}
