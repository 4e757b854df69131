//! Discrete AdaBoost over decision stumps, one candidate stump per feature.
//!
//! Written by hand because it is the training hot path: every round scans all 4116 features
//! of all samples. Each feature's samples are sorted once ([`Presorted`]); a round then needs
//! one pass per feature accumulating the signed weight `y·w` in sorted order. With
//! `c(j) = Σ_{k ≤ j} y_k w_k`, the error of "positive above the split after j" is `W₋ + c(j)`
//! and of "positive below" is `W₊ − c(j)`, so the best split of a feature is given by the
//! minimum and maximum of `c` over positions where the value changes.

use rayon::prelude::*;

/// A decision stump on one feature: `h(x) = polarity` if `x > threshold`, else `-polarity`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Stump {
    /// Feature index in the pool.
    pub feature: usize,
    /// Split value.
    pub threshold: f32,
    /// `+1` (positive above) or `-1` (positive below).
    pub polarity: i8,
    /// Vote weight α > 0.
    pub alpha: f32,
}

impl Stump {
    /// The stump's vote, ±1.
    #[inline]
    pub fn vote(&self, x: f32) -> f32 {
        if x > self.threshold {
            self.polarity as f32
        } else {
            -(self.polarity as f32)
        }
    }
}

/// Samples × features, stored feature-major (`values[f · n + i]`), with labels.
#[derive(Clone, Debug)]
pub struct SampleMatrix {
    /// Number of samples.
    pub n: usize,
    /// Number of features.
    pub n_features: usize,
    /// Feature-major values.
    pub values: Vec<f32>,
    /// `true` for positives.
    pub labels: Vec<bool>,
}

impl SampleMatrix {
    /// From sample-major rows (each `n_features` long).
    pub fn from_rows(rows: &[Vec<f32>], labels: Vec<bool>, n_features: usize) -> SampleMatrix {
        let n = rows.len();
        assert_eq!(labels.len(), n);
        let mut values = vec![0.0f32; n * n_features];
        for (i, r) in rows.iter().enumerate() {
            assert_eq!(r.len(), n_features);
            for (f, &v) in r.iter().enumerate() {
                values[f * n + i] = v;
            }
        }
        SampleMatrix {
            n,
            n_features,
            values,
            labels,
        }
    }

    /// Column of feature `f`.
    pub fn column(&self, f: usize) -> &[f32] {
        &self.values[f * self.n..(f + 1) * self.n]
    }
}

/// High bit of a sorted entry: the next entry has the same value (no split after this one).
const TIE: u32 = 1 << 31;

/// For every feature, the sample indices in increasing order of value, tie-flagged.
#[derive(Clone, Debug)]
pub struct Presorted {
    n: usize,
    order: Vec<u32>,
}

impl Presorted {
    /// Sort each feature column (in parallel across features).
    ///
    /// # Panics
    /// If there are 2³¹ samples or more.
    pub fn new(m: &SampleMatrix) -> Presorted {
        assert!(m.n < TIE as usize, "too many samples");
        let n = m.n;
        let mut order = vec![0u32; n * m.n_features];
        order
            .par_chunks_mut(n.max(1))
            .enumerate()
            .for_each(|(f, out)| {
                if n == 0 {
                    return;
                }
                let col = m.column(f);
                let mut idx: Vec<u32> = (0..n as u32).collect();
                idx.sort_by(|&a, &b| col[a as usize].total_cmp(&col[b as usize]).then(a.cmp(&b)));
                for j in 0..n {
                    let tie = j + 1 < n && col[idx[j] as usize] == col[idx[j + 1] as usize];
                    out[j] = idx[j] | if tie { TIE } else { 0 };
                }
            });
        Presorted { n, order }
    }
}

/// The best stump of one round.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BestStump {
    /// Feature.
    pub feature: usize,
    /// Split value.
    pub threshold: f32,
    /// ±1.
    pub polarity: i8,
    /// Weighted error (weights summing to 1).
    pub error: f64,
}

/// Features scanned together: independent running sums hide the latency of the add chain
/// (one chain per feature is latency bound). Measured with `benches/boost.rs`, thread CPU per
/// 2000 × 4116 search: one lane 23.3 ms, four 19.4 ms, eight 16.2 ms.
const LANES: usize = 8;

/// Minimum and maximum of the running signed-weight sum over valid split positions, for
/// `LANES` features at once (`orders[k]` sorted entries of feature k).
#[inline]
fn min_max_lanes(orders: [&[u32]; LANES], sw: &[f64]) -> [(f64, f64); LANES] {
    let n = orders[0].len();
    let mut c = [0.0f64; LANES];
    let mut lo = [f64::INFINITY; LANES];
    let mut hi = [f64::NEG_INFINITY; LANES];
    #[allow(clippy::needless_range_loop)] // j walks LANES slices in lockstep
    for j in 0..n {
        for k in 0..LANES {
            let e = orders[k][j];
            c[k] += sw[(e & !TIE) as usize];
            // Branch-free: a tied position keeps the previous extreme.
            let valid = e & TIE == 0;
            lo[k] = if valid && c[k] < lo[k] { c[k] } else { lo[k] };
            hi[k] = if valid && c[k] > hi[k] { c[k] } else { hi[k] };
        }
    }
    std::array::from_fn(|k| (lo[k], hi[k]))
}

/// Best (error, polarity) of a feature from its extremes; `None` position = "all above".
#[inline]
fn best_from_extremes(lo: f64, hi: f64, wpos: f64, wneg: f64) -> (f64, i8, bool) {
    // Split "before everything" (c = 0): every sample is above the threshold.
    let (mut e, mut p, mut split) = if wneg <= wpos {
        (wneg, 1i8, false)
    } else {
        (wpos, -1i8, false)
    };
    if lo.is_finite() && wneg + lo < e {
        (e, p, split) = (wneg + lo, 1, true);
    }
    if hi.is_finite() && wpos - hi < e {
        (e, p, split) = (wpos - hi, -1, true);
    }
    (e, p, split)
}

/// Position of the first valid split whose running sum equals `target` (recomputed in the
/// same order, so equality is exact).
fn position_of(order: &[u32], sw: &[f64], target: f64) -> usize {
    let mut c = 0.0f64;
    for (j, &e) in order.iter().enumerate() {
        c += sw[(e & !TIE) as usize];
        if e & TIE == 0 && c == target {
            return j;
        }
    }
    unreachable!("extreme was reached in the scan")
}

fn threshold_at(m: &SampleMatrix, ps: &Presorted, f: usize, j: usize) -> f32 {
    let col = m.column(f);
    let order = &ps.order[f * ps.n..(f + 1) * ps.n];
    if j == usize::MAX {
        return col[(order[0] & !TIE) as usize] - 1.0;
    }
    let a = col[(order[j] & !TIE) as usize];
    if j + 1 < ps.n {
        let b = col[(order[j + 1] & !TIE) as usize];
        let mid = 0.5 * (a + b);
        // Keep a < mid ≤ b exactly despite rounding.
        if mid > a {
            mid
        } else {
            b
        }
    } else {
        a + 1.0
    }
}

/// The stump of least weighted error over all features. `weights` sum to 1. `parallel` splits
/// features across rayon threads (the result is identical: ties go to the lowest feature).
///
/// # Panics
/// If there are no samples or no features (the trainer always has both).
pub fn best_stump(m: &SampleMatrix, ps: &Presorted, weights: &[f64], parallel: bool) -> BestStump {
    assert_eq!(weights.len(), m.n);
    assert!(
        m.n > 0 && m.n_features > 0,
        "best_stump needs samples and features"
    );
    let sw: Vec<f64> = weights
        .iter()
        .zip(&m.labels)
        .map(|(&w, &y)| if y { w } else { -w })
        .collect();
    let wpos: f64 = sw.iter().filter(|v| **v > 0.0).sum();
    let wneg: f64 = -sw.iter().filter(|v| **v < 0.0).sum::<f64>();
    let n = ps.n;
    let nf = m.n_features;
    let order = |f: usize| &ps.order[f * n..(f + 1) * n];
    // Scan a block of LANES features (the tail block repeats its last feature).
    let scan_block = |b: usize| -> [(f64, usize, i8, bool, f64, f64); LANES] {
        let fs: [usize; LANES] = std::array::from_fn(|k| (b * LANES + k).min(nf - 1));
        let ext = min_max_lanes(std::array::from_fn(|k| order(fs[k])), &sw);
        std::array::from_fn(|k| {
            let (lo, hi) = ext[k];
            let (e, p, split) = best_from_extremes(lo, hi, wpos, wneg);
            (e, fs[k], p, split, lo, hi)
        })
    };
    type Cand = (f64, usize, i8, bool, f64, f64);
    let pick = |a: Cand, b: Cand| {
        if b.0 < a.0 || (b.0 == a.0 && b.1 < a.1) {
            b
        } else {
            a
        }
    };
    let init: Cand = (f64::INFINITY, usize::MAX, 1i8, false, 0.0, 0.0);
    let blocks = nf.div_ceil(LANES);
    let best = if parallel {
        (0..blocks)
            .into_par_iter()
            .map(|b| scan_block(b).into_iter().fold(init, pick))
            .reduce(|| init, pick)
    } else {
        (0..blocks)
            .map(|b| scan_block(b).into_iter().fold(init, pick))
            .fold(init, pick)
    };
    let j = if !best.3 {
        usize::MAX
    } else if best.2 == 1 {
        position_of(order(best.1), &sw, best.4)
    } else {
        position_of(order(best.1), &sw, best.5)
    };
    let best = (best.0, best.1, best.2, j);
    BestStump {
        feature: best.1,
        threshold: threshold_at(m, ps, best.1, best.3),
        polarity: best.2,
        error: best.0,
    }
}

/// Brute-force stump search: every feature, every distinct-value threshold, both polarities,
/// error summed directly. O(F·N²): the oracle for [`best_stump`].
pub fn best_stump_oracle(m: &SampleMatrix, weights: &[f64]) -> BestStump {
    let mut best = BestStump {
        feature: usize::MAX,
        threshold: 0.0,
        polarity: 1,
        error: f64::INFINITY,
    };
    for f in 0..m.n_features {
        let col = m.column(f);
        let mut cands: Vec<f32> = col.to_vec();
        cands.sort_by(|a, b| a.total_cmp(b));
        cands.dedup();
        let mut thr: Vec<f32> = vec![cands[0] - 1.0];
        thr.extend(cands.iter().copied());
        for &t in &thr {
            for pol in [1i8, -1] {
                let s = Stump {
                    feature: f,
                    threshold: t,
                    polarity: pol,
                    alpha: 1.0,
                };
                let err: f64 = (0..m.n)
                    .filter(|&i| (s.vote(col[i]) > 0.0) != m.labels[i])
                    .map(|i| weights[i])
                    .sum();
                if err < best.error - 1e-12 {
                    best = BestStump {
                        feature: f,
                        threshold: t,
                        polarity: pol,
                        error: err,
                    };
                }
            }
        }
    }
    best
}

/// Largest α allowed (error clamped to `1e-10`).
const MIN_ERR: f64 = 1e-10;

/// One boosting round: pick the best stump, compute α, reweight (`weights` renormalised to 1).
/// Returns the stump with its α.
pub fn boost_round(
    m: &SampleMatrix,
    ps: &Presorted,
    weights: &mut [f64],
    parallel: bool,
) -> (Stump, f64) {
    let b = best_stump(m, ps, weights, parallel);
    let e = b.error.clamp(MIN_ERR, 1.0 - MIN_ERR);
    let alpha = 0.5 * ((1.0 - e) / e).ln();
    let s = Stump {
        feature: b.feature,
        threshold: b.threshold,
        polarity: b.polarity,
        alpha: alpha as f32,
    };
    let col = m.column(b.feature);
    let mut z = 0.0;
    for i in 0..m.n {
        let y = if m.labels[i] { 1.0 } else { -1.0 };
        weights[i] *= (-alpha * y * s.vote(col[i]) as f64).exp();
        z += weights[i];
    }
    for w in weights.iter_mut() {
        *w /= z;
    }
    (s, b.error)
}

/// Initial weights: half the mass on positives, half on negatives.
pub fn balanced_weights(labels: &[bool]) -> Vec<f64> {
    let np = labels.iter().filter(|&&y| y).count().max(1) as f64;
    let nn = labels.iter().filter(|&&y| !y).count().max(1) as f64;
    labels
        .iter()
        .map(|&y| if y { 0.5 / np } else { 0.5 / nn })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn matrix(seed: u64, n: usize, nf: usize, levels: u64) -> (SampleMatrix, Vec<f64>) {
        let mut s = seed | 1;
        let mut next = || {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            s
        };
        let rows: Vec<Vec<f32>> = (0..n)
            .map(|_| (0..nf).map(|_| (next() % levels) as f32 * 0.5).collect())
            .collect();
        let labels: Vec<bool> = (0..n).map(|_| next() % 3 == 0).collect();
        let mut w: Vec<f64> = (0..n).map(|_| 1.0 + (next() % 100) as f64).collect();
        let z: f64 = w.iter().sum();
        w.iter_mut().for_each(|v| *v /= z);
        (SampleMatrix::from_rows(&rows, labels, nf), w)
    }

    fn error_of(m: &SampleMatrix, w: &[f64], b: &BestStump) -> f64 {
        let s = Stump {
            feature: b.feature,
            threshold: b.threshold,
            polarity: b.polarity,
            alpha: 1.0,
        };
        let col = m.column(b.feature);
        (0..m.n)
            .filter(|&i| (s.vote(col[i]) > 0.0) != m.labels[i])
            .map(|i| w[i])
            .sum()
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(64))]
        #[test]
        fn scan_matches_brute_force(seed in 1u64..100_000, n in 2usize..40, nf in 1usize..8,
                                    levels in 2u64..12) {
            let (m, w) = matrix(seed, n, nf, levels);
            let ps = Presorted::new(&m);
            let fast = best_stump(&m, &ps, &w, false);
            let slow = best_stump_oracle(&m, &w);
            prop_assert!((fast.error - slow.error).abs() < 1e-9,
                "fast {fast:?} vs oracle {slow:?}");
            // The reported error is the true error of the returned stump.
            prop_assert!((error_of(&m, &w, &fast) - fast.error).abs() < 1e-9);
            let par = best_stump(&m, &ps, &w, true);
            prop_assert_eq!(par, fast);
        }
    }

    #[test]
    fn boosting_separates_a_learnable_problem() {
        // Label = x0 > 0.5 XOR-free conjunction of two features; boosting must fit it.
        let n = 200;
        let mut s = 7u64;
        let rows: Vec<Vec<f32>> = (0..n)
            .map(|_| {
                (0..5)
                    .map(|_| {
                        s ^= s << 13;
                        s ^= s >> 7;
                        s ^= s << 17;
                        (s % 1000) as f32 / 1000.0
                    })
                    .collect()
            })
            .collect();
        let labels: Vec<bool> = rows.iter().map(|r| r[1] > 0.4 && r[3] < 0.7).collect();
        let m = SampleMatrix::from_rows(&rows, labels.clone(), 5);
        let ps = Presorted::new(&m);
        let mut w = balanced_weights(&labels);
        let mut stumps = Vec::new();
        for _ in 0..20 {
            stumps.push(boost_round(&m, &ps, &mut w, false).0);
        }
        let wrong = (0..n)
            .filter(|&i| {
                let f: f32 = stumps
                    .iter()
                    .map(|s| s.alpha * s.vote(m.column(s.feature)[i]))
                    .sum();
                (f > 0.0) != labels[i]
            })
            .count();
        assert!(wrong <= n / 50, "{wrong} training errors");
        assert!(stumps[0].feature == 1 || stumps[0].feature == 3);
    }
}
