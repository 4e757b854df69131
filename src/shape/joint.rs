//! Shared multi-class boosting: JointBoost (Torralba, Murphy and Freeman, "Sharing visual
//! features for multiclass and multiview object detection", PAMI 2007).
//!
//! GentleBoost with regression stumps shared between classes. Each round picks one feature,
//! one threshold θ and one subset `S` of the classes, and adds to every class `c`
//!
//! ```text
//! h(x, c) = a·[x_f > θ] + b·[x_f ≤ θ]   if c ∈ S        (the shared stump)
//!           k_c                          otherwise       (a constant per class)
//! ```
//!
//! fitted by weighted least squares to the labels `z_i^c ∈ {−1, +1}` (background samples are
//! −1 for every class) under the weights `w_i^c = exp(−z_i^c H_c(x_i))`. Given the per-class
//! sums above and below θ, every fit and its error are closed forms (see [`gain`]), so a
//! round costs one pass over the samples per feature plus `O(C²)` per threshold for the
//! greedy subset search of the paper (add the class that lowers the error most, keep the best
//! subset seen). Classes with few examples borrow the stumps that classes with many select:
//! that is the point of sharing.
//!
//! Thresholds are at most [`JointParams::max_thresholds`] per feature, at midpoints between
//! quantiles of the training values. A class's score `H_c` is a sum of its own stumps plus a
//! constant ([`JointModel::class_stumps`]), and `σ(2 H_c)` estimates `P(c | x)` (GentleBoost
//! fits the half log-odds).

/// Training settings.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct JointParams {
    /// Boosting rounds (shared stumps).
    pub rounds: usize,
    /// Most thresholds tried per feature.
    pub max_thresholds: usize,
    /// Each stump's values are multiplied by this (shrinkage, in `(0, 1]`).
    pub shrinkage: f32,
    /// Ridge added to every weight sum in the least-squares fits (keeps `a` and `b` finite
    /// where a side holds almost no weight), as a fraction of a class's starting weight (1).
    pub ridge: f64,
}

impl Default for JointParams {
    fn default() -> Self {
        JointParams {
            rounds: 120,
            max_thresholds: 32,
            shrinkage: 0.5,
            ridge: 0.02,
        }
    }
}

/// One shared regression stump.
#[derive(Clone, Debug, PartialEq)]
pub struct SharedStump {
    /// Feature index.
    pub feature: usize,
    /// Threshold θ.
    pub threshold: f32,
    /// Value for `x > θ`, for the sharing classes.
    pub above: f32,
    /// Value for `x ≤ θ`, for the sharing classes.
    pub below: f32,
    /// Per class: whether it shares the stump.
    pub shares: Vec<bool>,
    /// Per class: the constant added when it does not share it (0 when it does).
    pub constants: Vec<f32>,
}

/// A class's view of a shared model: the stumps it shares, and the sum of its constants.
#[derive(Clone, Debug, PartialEq)]
pub struct ClassStumps {
    /// Sum of the constants of the stumps the class does not share.
    pub bias: f32,
    /// `(feature, threshold, above, below)` of the stumps it shares, in training order.
    pub stumps: Vec<RegressionStump>,
}

/// A regression stump of one class.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RegressionStump {
    /// Feature index.
    pub feature: usize,
    /// Threshold θ.
    pub threshold: f32,
    /// Value for `x > θ`.
    pub above: f32,
    /// Value for `x ≤ θ`.
    pub below: f32,
}

impl ClassStumps {
    /// `H_c(x)`.
    pub fn score(&self, x: &[f32]) -> f32 {
        self.bias
            + self
                .stumps
                .iter()
                .map(|s| {
                    if x[s.feature] > s.threshold {
                        s.above
                    } else {
                        s.below
                    }
                })
                .sum::<f32>()
    }

    /// `σ(2 H_c(x))`, the estimate of `P(c | x)`.
    pub fn probability(&self, x: &[f32]) -> f32 {
        1.0 / (1.0 + (-2.0 * self.score(x)).exp())
    }

    /// Distinct features the class reads.
    pub fn features(&self) -> Vec<usize> {
        let mut f: Vec<usize> = self.stumps.iter().map(|s| s.feature).collect();
        f.sort_unstable();
        f.dedup();
        f
    }
}

/// A trained shared model.
#[derive(Clone, Debug, PartialEq)]
pub struct JointModel {
    /// Number of classes.
    pub n_classes: usize,
    /// The rounds' stumps.
    pub stumps: Vec<SharedStump>,
}

impl JointModel {
    /// `H_c(x)` for every class.
    pub fn scores(&self, x: &[f32]) -> Vec<f32> {
        let mut h = vec![0f32; self.n_classes];
        for s in &self.stumps {
            let v = if x[s.feature] > s.threshold {
                s.above
            } else {
                s.below
            };
            for (c, hc) in h.iter_mut().enumerate() {
                *hc += if s.shares[c] { v } else { s.constants[c] };
            }
        }
        h
    }

    /// Class `c`'s own stumps and bias: `class_stumps(c).score(x) == scores(x)[c]`.
    pub fn class_stumps(&self, c: usize) -> ClassStumps {
        let mut bias = 0f32;
        let mut stumps = Vec::new();
        for s in &self.stumps {
            if s.shares[c] {
                stumps.push(RegressionStump {
                    feature: s.feature,
                    threshold: s.threshold,
                    above: s.above,
                    below: s.below,
                });
            } else {
                bias += s.constants[c];
            }
        }
        ClassStumps { bias, stumps }
    }
}

/// Why training failed.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum JointError {
    /// Inputs of different lengths, or rows of different widths.
    #[error("{0}")]
    Shape(String),
    /// A class without a positive sample.
    #[error("class {0} has no positive sample")]
    NoPositive(usize),
    /// No negative at all.
    #[error("no negative sample")]
    NoNegative,
}

/// Per-class sums on one side of a threshold: total weight and weighted label.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
struct Sums {
    w: f64,
    wz: f64,
}

/// The least-squares gain of sharing a stump among `set` at one threshold: the drop in
/// `Σ_c Σ_i w (z − h)²` from the all-constant fit, given each class's sums above and below
/// (`total` = above + below). With `z² = 1` the error of a constant `v = Σwz / (Σw + λ)` over a
/// group is `Σw − (Σwz)² / (Σw + λ)` (ridge-regularised least squares), so the gain is
/// `A_S² / (W_S^a + λ_S) + B_S² / (W_S^b + λ_S) − Σ_{c∈S} K_c² / (W_c + λ)`.
fn gain(above: &[Sums], below: &[Sums], set: &[bool], ridge: f64) -> f64 {
    let (mut wa, mut za, mut wb, mut zb, mut lam, mut own) = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0);
    for c in 0..set.len() {
        if set[c] {
            wa += above[c].w;
            za += above[c].wz;
            wb += below[c].w;
            zb += below[c].wz;
            lam += ridge;
            let k = above[c].wz + below[c].wz;
            own += k * k / (above[c].w + below[c].w + ridge);
        }
    }
    za * za / (wa + lam) + zb * zb / (wb + lam) - own
}

/// The greedy subset search at one threshold: the best subset seen and its gain.
fn best_subset(above: &[Sums], below: &[Sums], ridge: f64) -> (Vec<bool>, f64) {
    let nc = above.len();
    let mut set = vec![false; nc];
    let mut best = (set.clone(), f64::NEG_INFINITY);
    for _ in 0..nc {
        let mut pick: Option<(usize, f64)> = None;
        for c in 0..nc {
            if set[c] {
                continue;
            }
            set[c] = true;
            let g = gain(above, below, &set, ridge);
            set[c] = false;
            if pick.is_none_or(|(_, pg)| g > pg) {
                pick = Some((c, g));
            }
        }
        let Some((c, g)) = pick else { break };
        set[c] = true;
        if g > best.1 {
            best = (set.clone(), g);
        }
    }
    best
}

/// Up to `max` thresholds for one feature's values: midpoints between distinct values at
/// evenly spaced quantiles.
fn thresholds(values: &mut Vec<f32>, max: usize) -> Vec<f32> {
    values.sort_by(f32::total_cmp);
    values.dedup();
    if values.len() < 2 {
        return Vec::new();
    }
    let gaps = values.len() - 1;
    let n = max.min(gaps).max(1);
    let mut out: Vec<f32> = (0..n)
        .map(|k| {
            let i = ((k as f64 + 0.5) * gaps as f64 / n as f64) as usize;
            0.5 * (values[i] + values[i + 1])
        })
        .collect();
    out.dedup();
    out
}

/// Train on rows `xs` (all the same width) labelled `labels[i]` (`Some(c)` for class `c`,
/// `None` for background), each with a sample weight (an augmented copy can count less).
/// Only features with `allowed[f]` are used. Deterministic.
pub fn train_joint(
    xs: &[Vec<f32>],
    labels: &[Option<usize>],
    sample_weight: &[f32],
    n_classes: usize,
    allowed: &[bool],
    p: &JointParams,
) -> Result<JointModel, JointError> {
    let n = xs.len();
    if labels.len() != n || sample_weight.len() != n {
        return Err(JointError::Shape(format!(
            "{n} rows, {} labels, {} weights",
            labels.len(),
            sample_weight.len()
        )));
    }
    let d = allowed.len();
    if let Some(r) = xs.iter().position(|x| x.len() != d) {
        return Err(JointError::Shape(format!(
            "row {r} has {} values, expected {d}",
            xs[r].len()
        )));
    }
    if let Some(&Some(c)) = labels.iter().find(|l| l.is_some_and(|c| c >= n_classes)) {
        return Err(JointError::Shape(format!(
            "label {c} ≥ {n_classes} classes"
        )));
    }
    for c in 0..n_classes {
        if !labels.contains(&Some(c)) {
            return Err(JointError::NoPositive(c));
        }
    }
    if !labels.contains(&None) && n_classes < 2 {
        return Err(JointError::NoNegative);
    }
    // z[i][c] and the per-class starting weights: positives and negatives of each class
    // carry half of its weight each (the classes have 3 to 71 positives).
    let z: Vec<Vec<f64>> = labels
        .iter()
        .map(|l| {
            (0..n_classes)
                .map(|c| if *l == Some(c) { 1.0 } else { -1.0 })
                .collect()
        })
        .collect();
    let mut w = vec![vec![0f64; n_classes]; n];
    for c in 0..n_classes {
        let pos: f64 = (0..n)
            .filter(|&i| z[i][c] > 0.0)
            .map(|i| sample_weight[i] as f64)
            .sum();
        let neg: f64 = (0..n)
            .filter(|&i| z[i][c] < 0.0)
            .map(|i| sample_weight[i] as f64)
            .sum();
        for i in 0..n {
            let s = sample_weight[i] as f64;
            w[i][c] = if z[i][c] > 0.0 {
                0.5 * s / pos
            } else {
                0.5 * s / neg.max(1e-12)
            };
        }
    }
    // Thresholds and each sample's bin per feature: bin t = number of thresholds below x, so
    // x > θ_t ⇔ bin > t.
    let mut ths: Vec<Vec<f32>> = Vec::with_capacity(d);
    let mut bins: Vec<Vec<u16>> = Vec::with_capacity(d);
    for f in 0..d {
        let th = if allowed[f] {
            thresholds(&mut xs.iter().map(|x| x[f]).collect(), p.max_thresholds)
        } else {
            Vec::new()
        };
        bins.push(
            xs.iter()
                .map(|x| th.partition_point(|&t| t < x[f]) as u16)
                .collect(),
        );
        ths.push(th);
    }
    let mut h = vec![vec![0f64; n_classes]; n];
    let mut stumps = Vec::with_capacity(p.rounds);
    for _ in 0..p.rounds {
        let mut totals = vec![Sums::default(); n_classes];
        for i in 0..n {
            for c in 0..n_classes {
                totals[c].w += w[i][c];
                totals[c].wz += w[i][c] * z[i][c];
            }
        }
        // (gain, feature, threshold index, subset)
        let mut best: Option<(f64, usize, usize, Vec<bool>)> = None;
        for f in 0..d {
            let nt = ths[f].len();
            if nt == 0 {
                continue;
            }
            let mut hist = vec![Sums::default(); (nt + 1) * n_classes];
            for i in 0..n {
                let b = bins[f][i] as usize;
                for c in 0..n_classes {
                    let s = &mut hist[b * n_classes + c];
                    s.w += w[i][c];
                    s.wz += w[i][c] * z[i][c];
                }
            }
            // Sweep from the top: above(t) = bins t+1..=nt.
            let mut above = vec![Sums::default(); n_classes];
            for t in (0..nt).rev() {
                for c in 0..n_classes {
                    above[c].w += hist[(t + 1) * n_classes + c].w;
                    above[c].wz += hist[(t + 1) * n_classes + c].wz;
                }
                let below: Vec<Sums> = (0..n_classes)
                    .map(|c| Sums {
                        w: totals[c].w - above[c].w,
                        wz: totals[c].wz - above[c].wz,
                    })
                    .collect();
                let (set, g) = best_subset(&above, &below, p.ridge);
                if best.as_ref().is_none_or(|b| g > b.0) {
                    best = Some((g, f, t, set));
                }
            }
        }
        let Some((_, f, t, set)) = best else {
            break;
        };
        let theta = ths[f][t];
        let stump = fit_stump(xs, &w, &z, f, theta, &set, p.ridge, p.shrinkage);
        for i in 0..n {
            let v = if xs[i][f] > theta {
                stump.above
            } else {
                stump.below
            };
            for c in 0..n_classes {
                let hc = if set[c] { v } else { stump.constants[c] } as f64;
                h[i][c] += hc;
                w[i][c] *= (-z[i][c] * hc).exp();
            }
        }
        // No renormalisation: a class that its stumps already separate loses weight, and
        // with it its pull on the next rounds' choice (GentleBoost's weights, as in the paper).
        stumps.push(stump);
    }
    Ok(JointModel { n_classes, stumps })
}

/// The least-squares values of the stump on feature `f` at `theta` shared by `set`, times
/// `shrinkage`.
#[allow(clippy::too_many_arguments)]
fn fit_stump(
    xs: &[Vec<f32>],
    w: &[Vec<f64>],
    z: &[Vec<f64>],
    f: usize,
    theta: f32,
    set: &[bool],
    ridge: f64,
    shrinkage: f32,
) -> SharedStump {
    let nc = set.len();
    let (mut wa, mut za, mut wb, mut zb) = (0.0, 0.0, 0.0, 0.0);
    let mut k = vec![(0f64, 0f64); nc];
    for i in 0..xs.len() {
        for c in 0..nc {
            if set[c] {
                if xs[i][f] > theta {
                    wa += w[i][c];
                    za += w[i][c] * z[i][c];
                } else {
                    wb += w[i][c];
                    zb += w[i][c] * z[i][c];
                }
            } else {
                k[c].0 += w[i][c];
                k[c].1 += w[i][c] * z[i][c];
            }
        }
    }
    let lam = ridge * set.iter().filter(|&&s| s).count() as f64;
    SharedStump {
        feature: f,
        threshold: theta,
        above: (za / (wa + lam)) as f32 * shrinkage,
        below: (zb / (wb + lam)) as f32 * shrinkage,
        shares: set.to_vec(),
        constants: (0..nc)
            .map(|c| {
                if set[c] {
                    0.0
                } else {
                    (k[c].1 / (k[c].0 + ridge)) as f32 * shrinkage
                }
            })
            .collect(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// The ridge-regularised squared error of a stump, summed directly over the samples: the
    /// oracle for [`gain`].
    fn direct_error(
        xs: &[Vec<f32>],
        w: &[Vec<f64>],
        z: &[Vec<f64>],
        f: usize,
        theta: f32,
        set: &[bool],
        ridge: f64,
    ) -> f64 {
        let s = fit_stump(xs, w, z, f, theta, set, ridge, 1.0);
        let mut err = 0.0;
        for i in 0..xs.len() {
            for c in 0..set.len() {
                let v = if set[c] {
                    if xs[i][f] > theta {
                        s.above
                    } else {
                        s.below
                    }
                } else {
                    s.constants[c]
                } as f64;
                err += w[i][c] * (z[i][c] - v) * (z[i][c] - v);
            }
        }
        // The ridge terms: λ v² for each fitted value and each class it serves.
        let m = set.iter().filter(|&&x| x).count() as f64;
        if m > 0.0 {
            err += ridge * m * ((s.above as f64).powi(2) + (s.below as f64).powi(2));
        }
        for (c, &shared) in set.iter().enumerate() {
            if !shared {
                err += ridge * (s.constants[c] as f64).powi(2);
            }
        }
        err
    }

    fn sums(
        xs: &[Vec<f32>],
        w: &[Vec<f64>],
        z: &[Vec<f64>],
        f: usize,
        theta: f32,
    ) -> (Vec<Sums>, Vec<Sums>) {
        let nc = z[0].len();
        let mut a = vec![Sums::default(); nc];
        let mut b = vec![Sums::default(); nc];
        for i in 0..xs.len() {
            for c in 0..nc {
                let s = if xs[i][f] > theta {
                    &mut a[c]
                } else {
                    &mut b[c]
                };
                s.w += w[i][c];
                s.wz += w[i][c] * z[i][c];
            }
        }
        (a, b)
    }

    fn all_subsets(nc: usize) -> Vec<Vec<bool>> {
        (1..(1u32 << nc))
            .map(|m| (0..nc).map(|c| m & (1 << c) != 0).collect())
            .collect()
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(40))]

        /// The closed-form gain equals the drop in the directly summed error from the
        /// all-constant fit, for every subset; and the greedy search's subset is no worse than
        /// the best single class and no better than the exhaustive best.
        #[test]
        fn closed_form_gain_matches_the_direct_error(
            rows in proptest::collection::vec((proptest::collection::vec(-3.0f32..3.0, 2), 0usize..4, 0.1f64..2.0), 6..30),
            ridge in 0.0f64..0.1,
        ) {
            let nc = 3;
            let xs: Vec<Vec<f32>> = rows.iter().map(|r| r.0.clone()).collect();
            let z: Vec<Vec<f64>> = rows.iter().map(|r| (0..nc).map(|c| if r.1 == c { 1.0 } else { -1.0 }).collect()).collect();
            let w: Vec<Vec<f64>> = rows.iter().map(|r| (0..nc).map(|c| r.2 * (1.0 + c as f64 * 0.3)).collect()).collect();
            let theta = xs[0][0];
            let (a, b) = sums(&xs, &w, &z, 0, theta);
            let none = vec![false; nc];
            let base = direct_error(&xs, &w, &z, 0, theta, &none, ridge);
            for set in all_subsets(nc) {
                let e = direct_error(&xs, &w, &z, 0, theta, &set, ridge);
                let g = gain(&a, &b, &set, ridge);
                prop_assert!((base - e - g).abs() < 1e-6 * (1.0 + base.abs()), "set {set:?}: base {base} err {e} gain {g}");
            }
            let (set, g) = best_subset(&a, &b, ridge);
            prop_assert!((gain(&a, &b, &set, ridge) - g).abs() < 1e-12);
            let exhaustive = all_subsets(nc).iter().map(|s| gain(&a, &b, s, ridge)).fold(f64::NEG_INFINITY, f64::max);
            let single = (0..nc).map(|c| { let mut s = vec![false; nc]; s[c] = true; gain(&a, &b, &s, ridge) }).fold(f64::NEG_INFINITY, f64::max);
            prop_assert!(g <= exhaustive + 1e-12);
            prop_assert!(g >= single - 1e-12);
        }
    }

    #[test]
    fn a_class_view_scores_as_the_shared_model() {
        let xs: Vec<Vec<f32>> = (0..60)
            .map(|i| vec![(i % 10) as f32, (i / 10) as f32])
            .collect();
        let labels: Vec<Option<usize>> = xs
            .iter()
            .map(|x| {
                if x[0] > 6.0 {
                    Some(0)
                } else if x[1] > 3.0 {
                    Some(1)
                } else {
                    None
                }
            })
            .collect();
        let m = train_joint(
            &xs,
            &labels,
            &vec![1.0; 60],
            2,
            &[true, true],
            &JointParams::default(),
        )
        .unwrap();
        for x in &xs {
            let h = m.scores(x);
            for (c, hc) in h.iter().enumerate() {
                assert!((m.class_stumps(c).score(x) - hc).abs() < 1e-4);
            }
        }
    }

    #[test]
    fn separable_classes_are_learnt_and_share_what_they_have_in_common() {
        // Feature 0 tells objects (classes 0 and 1) from background; feature 1 tells the two
        // classes apart; feature 2 is noise and masked out.
        let mut xs = Vec::new();
        let mut labels = Vec::new();
        for i in 0..90 {
            let obj = i % 3 != 0;
            let class = i % 3 == 2;
            let noise = ((i * 37) % 11) as f32;
            xs.push(vec![
                if obj { 1.0 } else { 0.0 } + (i % 5) as f32 * 0.01,
                if class { 1.0 } else { 0.0 },
                noise,
            ]);
            labels.push(obj.then_some(class as usize));
        }
        let m = train_joint(
            &xs,
            &labels,
            &vec![1.0; 90],
            2,
            &[true, true, false],
            &JointParams::default(),
        )
        .unwrap();
        for (x, l) in xs.iter().zip(&labels) {
            let h = m.scores(x);
            for c in 0..2 {
                assert_eq!(
                    h[c] > 0.0,
                    *l == Some(c),
                    "x {x:?} label {l:?} scores {h:?}"
                );
            }
        }
        assert!(m.stumps.iter().all(|s| s.feature != 2));
        // The object-vs-background stump on feature 0 is shared by both classes.
        assert!(m
            .stumps
            .iter()
            .any(|s| s.feature == 0 && s.shares.iter().all(|&x| x)));
    }

    #[test]
    fn bad_inputs_are_errors() {
        let xs = vec![vec![0.0], vec![1.0]];
        let p = JointParams::default();
        assert!(matches!(
            train_joint(&xs, &[Some(0)], &[1.0, 1.0], 1, &[true], &p),
            Err(JointError::Shape(_))
        ));
        assert_eq!(
            train_joint(&xs, &[None, None], &[1.0, 1.0], 1, &[true], &p),
            Err(JointError::NoPositive(0))
        );
        assert!(matches!(
            train_joint(&xs, &[Some(3), None], &[1.0, 1.0], 1, &[true], &p),
            Err(JointError::Shape(_))
        ));
        assert!(matches!(
            train_joint(&[vec![0.0, 1.0]], &[Some(0)], &[1.0], 1, &[true], &p),
            Err(JointError::Shape(_))
        ));
    }
}
