//! The learned fusion of an image detector (the `onnx` family) with the shape family
//! (issue 29, item 2): pure computation, no I/O.
//!
//! For a class that both an image model and the shape family detect, each object segment
//! that either of them puts forward becomes one *group*: the image boxes tied to it (box IoU
//! ≥ the facade's `SNAP_IOU`) and the shape family's detection of it. An image box that no
//! segment backs is a group of its own. Each group is scored by a logistic model over
//! [`TERMS`]:
//!
//! | term | value |
//! |---|---|
//! | `image_logit` | `logit p` of the best image box of the group (its calibrated score); 0 without one |
//! | `image_present` | 1 when an image box is in the group |
//! | `shape_logit` | `logit P_c(x) = 2 H_c(x)`, the shape classifier's evidence for the class at the segment; 0 without a segment or a descriptor |
//! | `competitor_logit` | the largest `logit P_c'(x)` of another class `c'` at the same segment (a can called "cup" is a can to the shape classifier); 0 without |
//! | `size_log_prior` | `ln` of the class's size prior at the segment's largest dimension; 0 without |
//! | `segment_present` | 1 when the group has a segment |
//!
//! `score = σ(bias_c + Σ_k w_{c,k} · term_k)`. The weights are fitted by [`fit`]: penalised
//! (L2) logistic regression by Newton's method, either one weight vector shared by every class
//! with a bias per class ([`FusionShape::Shared`]), a weight vector per class
//! ([`FusionShape::PerClass`]), or the naive-Bayes form ([`FusionShape::Bayes`]): the two
//! families' logits and the log size prior added with weight 1, as the papers multiply an
//! appearance probability by a prior (two independent pieces of evidence add in log-odds),
//! with only a bias and the image's presence fitted per class, 2 numbers where the other
//! forms fit 7 from the handful of objects a class has.

use std::collections::BTreeMap;

/// Number of terms.
pub const N_TERMS: usize = 6;

/// The terms' names, in order (a fusion file names them so, and is refused otherwise).
pub const TERMS: [&str; N_TERMS] = [
    "image_logit",
    "image_present",
    "shape_logit",
    "competitor_logit",
    "size_log_prior",
    "segment_present",
];

/// Probabilities are clamped to `[LOGIT_EPS, 1 − LOGIT_EPS]` before their logit (±6.9).
pub const LOGIT_EPS: f32 = 1e-3;

/// A size prior is floored here before its logarithm.
pub const PRIOR_EPS: f32 = 1e-3;

fn logit(p: f32) -> f32 {
    let p = p.clamp(LOGIT_EPS, 1.0 - LOGIT_EPS);
    (p / (1.0 - p)).ln()
}

fn sigmoid(z: f64) -> f64 {
    1.0 / (1.0 + (-z).exp())
}

/// The shape family's evidence at each segment of a frame: `per_segment[s][k]` is the
/// classifier's probability `P_{classes[k]}(x)` (size prior left out) and the class's size
/// prior at segment `s`, `None` where no model of that class could describe the segment.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct SegmentEvidence {
    /// The classes of the segment-scoring models, sorted, each once.
    pub classes: Vec<String>,
    /// Per segment (in scene order), per class of `classes`: (probability, size prior).
    pub per_segment: Vec<Vec<Option<(f32, f32)>>>,
}

/// One detection that enters the learned fusion of its class.
#[derive(Clone, Debug, PartialEq)]
pub struct FusionInput {
    /// Its class.
    pub class: String,
    /// For an image box: its (calibrated) probability; `None` for a shape detection.
    pub image: Option<f32>,
    /// The segment it is tied to, if any.
    pub segment: Option<usize>,
}

/// A group of detections of one class at one segment (or one untied image box).
#[derive(Clone, Debug, PartialEq)]
pub struct FusionGroup {
    /// The member that stands for the group (its best image box, else its shape detection):
    /// an index into the inputs.
    pub rep: usize,
    /// Every member, indices into the inputs, in input order.
    pub members: Vec<usize>,
    /// The terms, in [`TERMS`] order.
    pub terms: [f32; N_TERMS],
}

/// The groups of `items` (see the module docs) and their terms, in order of first member.
pub fn groups(items: &[FusionInput], evidence: &SegmentEvidence) -> Vec<FusionGroup> {
    // (class, segment) → group index.
    let mut key: Vec<(&str, usize)> = Vec::new();
    let mut out: Vec<FusionGroup> = Vec::new();
    let mut best_image: Vec<Option<f32>> = Vec::new();
    for (i, it) in items.iter().enumerate() {
        let found = it.segment.and_then(|s| {
            key.iter()
                .position(|&(c, ks)| c == it.class && ks == s)
                .map(|g| (g, s))
        });
        let g = match (found, it.segment) {
            (Some((g, _)), _) => {
                out[g].members.push(i);
                g
            }
            (None, seg) => {
                // Untied image boxes get a key no segment has.
                key.push((it.class.as_str(), seg.unwrap_or(usize::MAX - i)));
                out.push(FusionGroup {
                    rep: i,
                    members: vec![i],
                    terms: [0.0; N_TERMS],
                });
                best_image.push(None);
                out.len() - 1
            }
        };
        if let Some(p) = it.image {
            if best_image[g].is_none_or(|b| p > b) {
                best_image[g] = Some(p);
                out[g].rep = i;
            }
        }
    }
    for (g, grp) in out.iter_mut().enumerate() {
        let it = &items[grp.rep];
        let ev = it
            .segment
            .and_then(|s| evidence.per_segment.get(s))
            .map(Vec::as_slice);
        grp.terms = terms(best_image[g], ev, &evidence.classes, &it.class);
    }
    out
}

/// The terms of a group of `class`: its best image probability, and the evidence at its
/// segment (`None`: no segment), whose columns are `classes`.
pub fn terms(
    image: Option<f32>,
    evidence: Option<&[Option<(f32, f32)>]>,
    classes: &[String],
    class: &str,
) -> [f32; N_TERMS] {
    let mut t = [0.0f32; N_TERMS];
    if let Some(p) = image {
        t[0] = logit(p);
        t[1] = 1.0;
    }
    if let Some(ev) = evidence {
        t[5] = 1.0;
        let mut competitor: Option<f32> = None;
        for (c, e) in classes.iter().zip(ev) {
            let Some((p, prior)) = *e else { continue };
            if c == class {
                t[2] = logit(p);
                t[4] = prior.max(PRIOR_EPS).ln();
            } else {
                let l = logit(p);
                competitor = Some(competitor.map_or(l, |b| b.max(l)));
            }
        }
        t[3] = competitor.unwrap_or(0.0);
    }
    t
}

/// One class's fitted fusion.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ClassFusion {
    /// The bias.
    pub bias: f32,
    /// One weight per term, in [`TERMS`] order.
    pub weights: [f32; N_TERMS],
}

impl ClassFusion {
    /// `σ(bias + w · terms)`.
    pub fn score(&self, terms: &[f32; N_TERMS]) -> f32 {
        let z: f64 = f64::from(self.bias)
            + self
                .weights
                .iter()
                .zip(terms)
                .map(|(w, t)| f64::from(*w) * f64::from(*t))
                .sum::<f64>();
        sigmoid(z) as f32
    }
}

/// Whether the classes share their weights.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FusionShape {
    /// One weight vector for every class, a bias per class.
    Shared,
    /// A weight vector and a bias per class.
    PerClass,
    /// Per class, the weights of [`BAYES_WEIGHTS`] held fixed and only the bias and the
    /// weight of `image_present` fitted.
    Bayes,
}

/// The weights [`FusionShape::Bayes`] holds (`None`: fitted): the image's logit, the shape
/// classifier's logit for the class and the log size prior with weight 1 (independent
/// evidence multiplies), the competitor and `segment_present` (constant under
/// `require_segment`) with 0.
pub const BAYES_WEIGHTS: [Option<f32>; N_TERMS] =
    [Some(1.0), None, Some(1.0), Some(0.0), Some(1.0), Some(0.0)];

impl FusionShape {
    /// Stable name: `shared`, `per-class`, `bayes`.
    pub fn name(self) -> &'static str {
        match self {
            FusionShape::Shared => "shared",
            FusionShape::PerClass => "per-class",
            FusionShape::Bayes => "bayes",
        }
    }

    /// Parse a stable name.
    pub fn parse(s: &str) -> Option<FusionShape> {
        match s {
            "shared" => Some(FusionShape::Shared),
            "per-class" => Some(FusionShape::PerClass),
            "bayes" => Some(FusionShape::Bayes),
            _ => None,
        }
    }
}

/// The learned fusion: a [`ClassFusion`] per class it covers.
#[derive(Clone, Debug, PartialEq)]
pub struct LearnedFusion {
    /// Per class.
    pub classes: BTreeMap<String, ClassFusion>,
    /// How it was fitted.
    pub shape: FusionShape,
    /// The L2 penalty it was fitted with (on the weights; the biases get a thousandth).
    pub l2: f32,
}

impl LearnedFusion {
    /// The fused score of a group of `class`, `None` for a class it does not cover.
    pub fn score(&self, class: &str, terms: &[f32; N_TERMS]) -> Option<f32> {
        self.classes.get(class).map(|c| c.score(terms))
    }
}

/// One training example: a group's class (an index into the classes fitted), its terms and
/// whether its box is a true object of that class.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FusionSample {
    /// Index of its class.
    pub class: usize,
    /// Its terms.
    pub terms: [f32; N_TERMS],
    /// A true object of its class.
    pub positive: bool,
}

/// Number of parameters of a fit of `k` classes.
fn n_params(shape: FusionShape, k: usize) -> usize {
    match shape {
        FusionShape::Shared => k + N_TERMS,
        FusionShape::PerClass | FusionShape::Bayes => k * (N_TERMS + 1),
    }
}

/// The value parameter `j` of a fit of `k` classes is held at, if it is held
/// ([`FusionShape::Bayes`]'s fixed weights).
fn held(shape: FusionShape, k: usize, j: usize) -> Option<f64> {
    if shape != FusionShape::Bayes || j >= n_params(shape, k) {
        return None;
    }
    match j % (N_TERMS + 1) {
        0 => None,
        t => BAYES_WEIGHTS[t - 1].map(f64::from),
    }
}

/// Where class `c`'s bias and first weight sit among the parameters of a fit of `k` classes.
fn at(shape: FusionShape, k: usize, c: usize) -> (usize, usize) {
    match shape {
        FusionShape::Shared => (c, k),
        FusionShape::PerClass | FusionShape::Bayes => (c * (N_TERMS + 1), c * (N_TERMS + 1) + 1),
    }
}

/// The penalised negative log-likelihood of parameters `theta` (the objective [`fit`]
/// minimises), with its gradient.
pub fn objective(
    samples: &[FusionSample],
    n_classes: usize,
    shape: FusionShape,
    l2: f64,
    theta: &[f64],
) -> (f64, Vec<f64>) {
    let p = n_params(shape, n_classes);
    let at = |c| at(shape, n_classes, c);
    let bias_l2 = l2 * 1e-3;
    let mut f = 0.0;
    let mut g = vec![0.0; p];
    for s in samples {
        let (bi, wi) = at(s.class);
        let z = theta[bi]
            + (0..N_TERMS)
                .map(|k| theta[wi + k] * f64::from(s.terms[k]))
                .sum::<f64>();
        let y = if s.positive { 1.0 } else { 0.0 };
        // log(1 + e^z) − y z, stably.
        f += z.max(0.0) + (-z.abs()).exp().ln_1p() - y * z;
        let r = sigmoid(z) - y;
        g[bi] += r;
        for k in 0..N_TERMS {
            g[wi + k] += r * f64::from(s.terms[k]);
        }
    }
    for c in 0..n_classes {
        let (bi, _) = at(c);
        f += 0.5 * bias_l2 * theta[bi] * theta[bi];
        g[bi] += bias_l2 * theta[bi];
    }
    let wis: Vec<usize> = match shape {
        FusionShape::Shared => vec![n_classes],
        FusionShape::PerClass | FusionShape::Bayes => (0..n_classes).map(|c| at(c).1).collect(),
    };
    for wi in wis {
        for k in 0..N_TERMS {
            if held(shape, n_classes, wi + k).is_some() {
                // A held weight is no parameter: no penalty, no gradient.
                g[wi + k] = 0.0;
                continue;
            }
            f += 0.5 * l2 * theta[wi + k] * theta[wi + k];
            g[wi + k] += l2 * theta[wi + k];
        }
    }
    (f, g)
}

/// Solve `a x = b` (symmetric positive definite, dense) by Gaussian elimination with
/// partial pivoting; `None` when singular.
fn solve(mut a: Vec<Vec<f64>>, mut b: Vec<f64>) -> Option<Vec<f64>> {
    let n = b.len();
    for col in 0..n {
        let piv = (col..n).max_by(|&i, &j| a[i][col].abs().total_cmp(&a[j][col].abs()))?;
        if a[piv][col].abs() < 1e-12 {
            return None;
        }
        a.swap(col, piv);
        b.swap(col, piv);
        let (top, below) = a.split_at_mut(col + 1);
        let pivot_row = &top[col];
        for (k, row) in below.iter_mut().enumerate() {
            let f = row[col] / pivot_row[col];
            for (x, p) in row[col..].iter_mut().zip(&pivot_row[col..]) {
                *x -= f * p;
            }
            b[col + 1 + k] -= f * b[col];
        }
    }
    let mut x = vec![0.0; n];
    for r in (0..n).rev() {
        let s: f64 = (r + 1..n).map(|c| a[r][c] * x[c]).sum();
        x[r] = (b[r] - s) / a[r][r];
    }
    Some(x)
}

/// Fit the fusion of `classes` on `samples` (each naming its class by index) by Newton's
/// method on [`objective`] with a step-halving line search. Errors: no classes, a sample's
/// class out of range, a penalty that is not positive and finite, a term that is not
/// finite.
pub fn fit(
    samples: &[FusionSample],
    classes: &[String],
    shape: FusionShape,
    l2: f64,
) -> Result<LearnedFusion, String> {
    let k = classes.len();
    if k == 0 {
        return Err("no class to fit".into());
    }
    if !(l2 > 0.0 && l2.is_finite()) {
        return Err(format!("l2: must be positive and finite (got {l2})"));
    }
    if let Some(s) = samples.iter().find(|s| s.class >= k) {
        return Err(format!("sample of class {} of {k}", s.class));
    }
    if samples
        .iter()
        .any(|s| s.terms.iter().any(|t| !t.is_finite()))
    {
        return Err("a term is not finite".into());
    }
    let p = n_params(shape, k);
    let at = |c| at(shape, k, c);
    let mut theta: Vec<f64> = (0..p).map(|j| held(shape, k, j).unwrap_or(0.0)).collect();
    let bias_l2 = l2 * 1e-3;
    for _ in 0..100 {
        let (f, g) = objective(samples, k, shape, l2, &theta);
        if g.iter().map(|x| x.abs()).fold(0.0, f64::max) < 1e-9 {
            break;
        }
        // Hessian.
        let mut h = vec![vec![0.0; p]; p];
        for s in samples {
            let (bi, wi) = at(s.class);
            let z = theta[bi]
                + (0..N_TERMS)
                    .map(|j| theta[wi + j] * f64::from(s.terms[j]))
                    .sum::<f64>();
            let q = sigmoid(z);
            let w = q * (1.0 - q);
            let mut idx = vec![(bi, 1.0)];
            idx.extend((0..N_TERMS).map(|j| (wi + j, f64::from(s.terms[j]))));
            for &(a, xa) in &idx {
                for &(b, xb) in &idx {
                    h[a][b] += w * xa * xb;
                }
            }
        }
        for c in 0..k {
            let (bi, wi) = at(c);
            h[bi][bi] += bias_l2;
            if shape != FusionShape::Shared || c == 0 {
                for j in 0..N_TERMS {
                    h[wi + j][wi + j] += l2;
                }
            }
        }
        // Held parameters: a unit row and column, so that their step is 0.
        for j in (0..p).filter(|&j| held(shape, k, j).is_some()) {
            for (r, row) in h.iter_mut().enumerate() {
                row[j] = if r == j { 1.0 } else { 0.0 };
            }
            h[j].iter_mut()
                .enumerate()
                .for_each(|(c, x)| *x = if c == j { 1.0 } else { 0.0 });
        }
        let Some(step) = solve(h, g.clone()) else {
            return Err("singular Hessian".into());
        };
        let mut t = 1.0;
        loop {
            let cand: Vec<f64> = theta.iter().zip(&step).map(|(a, d)| a - t * d).collect();
            if objective(samples, k, shape, l2, &cand).0 <= f || t < 1e-6 {
                theta = cand;
                break;
            }
            t *= 0.5;
        }
    }
    let mut out = BTreeMap::new();
    for (c, name) in classes.iter().enumerate() {
        let (bi, wi) = at(c);
        let mut weights = [0.0f32; N_TERMS];
        for (j, w) in weights.iter_mut().enumerate() {
            *w = theta[wi + j] as f32;
        }
        out.insert(
            name.clone(),
            ClassFusion {
                bias: theta[bi] as f32,
                weights,
            },
        );
    }
    Ok(LearnedFusion {
        classes: out,
        shape,
        l2: l2 as f32,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn ev(classes: &[&str], rows: Vec<Vec<Option<(f32, f32)>>>) -> SegmentEvidence {
        SegmentEvidence {
            classes: classes.iter().map(|s| s.to_string()).collect(),
            per_segment: rows,
        }
    }

    #[test]
    fn terms_read_the_image_the_class_its_competitor_and_the_prior() {
        let classes = ["can".to_string(), "mug".to_string(), "tin".to_string()];
        let e = [Some((0.9, 0.5)), Some((0.2, 0.25)), Some((0.6, 1.0))];
        let t = terms(Some(0.8), Some(&e), &classes, "mug");
        assert!((t[0] - (0.8f32 / 0.2).ln()).abs() < 1e-5);
        assert_eq!(t[1], 1.0);
        assert!((t[2] - (0.2f32 / 0.8).ln()).abs() < 1e-5);
        assert!(
            (t[3] - (0.9f32 / 0.1).ln()).abs() < 1e-5,
            "the best other class"
        );
        assert!((t[4] - 0.25f32.ln()).abs() < 1e-6);
        assert_eq!(t[5], 1.0);
        // No segment: only the image's terms; no image: only the segment's.
        assert_eq!(
            terms(Some(0.5), None, &classes, "mug"),
            [0.0, 1.0, 0.0, 0.0, 0.0, 0.0]
        );
        let t = terms(None, Some(&e), &classes, "mug");
        assert_eq!((t[0], t[1], t[5]), (0.0, 0.0, 1.0));
    }

    #[test]
    fn groups_join_a_class_at_a_segment_and_keep_untied_boxes_apart() {
        let e = ev(
            &["bowl", "mug"],
            vec![vec![Some((0.1, 1.0)), Some((0.7, 0.9))]; 3],
        );
        let it = |class: &str, image: Option<f32>, segment: Option<usize>| FusionInput {
            class: class.into(),
            image,
            segment,
        };
        let items = vec![
            it("mug", None, Some(1)),      // shape
            it("mug", Some(0.4), Some(1)), // image, same segment
            it("mug", Some(0.6), Some(1)), // a better image box there: the rep
            it("bowl", None, Some(1)),     // other class: its own group
            it("mug", Some(0.9), None),    // untied
            it("mug", Some(0.8), None),    // untied, apart
        ];
        let g = groups(&items, &e);
        assert_eq!(g.len(), 4);
        assert_eq!(g[0].members, vec![0, 1, 2]);
        assert_eq!(g[0].rep, 2);
        assert!((g[0].terms[0] - (0.6f32 / 0.4).ln()).abs() < 1e-5);
        assert_eq!(g[1].members, vec![3]);
        assert_eq!(g[1].terms[1], 0.0);
        assert_eq!((g[2].rep, g[3].rep), (4, 5));
        assert_eq!(g[2].terms[5], 0.0);
    }

    fn samples_of(seed: &[(u8, [i8; N_TERMS], bool)]) -> Vec<FusionSample> {
        seed.iter()
            .map(|(c, t, y)| FusionSample {
                class: usize::from(*c % 2),
                terms: t.map(|v| f32::from(v) / 20.0),
                positive: *y,
            })
            .collect()
    }

    /// The slow oracle: the objective's gradient by central differences.
    fn numeric_gradient(
        s: &[FusionSample],
        shape: FusionShape,
        l2: f64,
        theta: &[f64],
    ) -> Vec<f64> {
        (0..theta.len())
            .map(|i| {
                let h = 1e-5;
                let mut a = theta.to_vec();
                let mut b = theta.to_vec();
                a[i] += h;
                b[i] -= h;
                (objective(s, 2, shape, l2, &a).0 - objective(s, 2, shape, l2, &b).0) / (2.0 * h)
            })
            .collect()
    }

    fn theta_of(f: &LearnedFusion, classes: &[String]) -> Vec<f64> {
        let mut t = Vec::new();
        match f.shape {
            FusionShape::Shared => {
                for c in classes {
                    t.push(f64::from(f.classes[c].bias));
                }
                t.extend(f.classes[&classes[0]].weights.iter().map(|&w| f64::from(w)));
            }
            FusionShape::PerClass | FusionShape::Bayes => {
                for c in classes {
                    t.push(f64::from(f.classes[c].bias));
                    t.extend(f.classes[c].weights.iter().map(|&w| f64::from(w)));
                }
            }
        }
        t
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(48))]
        /// At the fit, the penalised likelihood's gradient is ~0 (checked against the
        /// numeric gradient, which is ~0 too), whatever the samples.
        #[test]
        fn the_fit_is_a_stationary_point(
            seed in proptest::collection::vec((0u8..2, proptest::array::uniform6(-60i8..60), any::<bool>()), 1..40),
            which in 0u8..3,
            l2 in 0.05f64..5.0,
        ) {
            let s = samples_of(&seed);
            let classes = vec!["bowl".to_string(), "mug".to_string()];
            let shape = [FusionShape::Shared, FusionShape::PerClass, FusionShape::Bayes][which as usize];
            let f = fit(&s, &classes, shape, l2).unwrap();
            let theta = theta_of(&f, &classes);
            // f32 storage rounds the parameters: allow for that.
            let (_, g) = objective(&s, 2, shape, l2, &theta);
            let num = numeric_gradient(&s, shape, l2, &theta);
            for (j, (a, b)) in g.iter().zip(&num).enumerate() {
                if let Some(v) = held(shape, 2, j) {
                    // A held weight stays where it was put and is no parameter.
                    prop_assert_eq!(theta[j], v);
                    prop_assert_eq!(*a, 0.0);
                    continue;
                }
                prop_assert!((a - b).abs() < 1e-2, "analytic {a} numeric {b}");
                prop_assert!(a.abs() < 1e-3 * (1.0 + s.len() as f64), "gradient {g:?}");
            }
            if shape == FusionShape::Bayes {
                for c in ["bowl", "mug"] {
                    for (w, h) in f.classes[c].weights.iter().zip(BAYES_WEIGHTS) {
                        if let Some(h) = h {
                            prop_assert_eq!(*w, h);
                        }
                    }
                }
            }
            if shape == FusionShape::Shared {
                prop_assert_eq!(f.classes["bowl"].weights, f.classes["mug"].weights);
            }
        }
    }

    #[test]
    fn the_fit_learns_that_a_competing_class_contradicts_the_image() {
        // Image boxes on true mugs (competitor low) and on cans (competitor high), equally
        // confident: only the competitor term separates them.
        let mut s = Vec::new();
        for i in 0..40 {
            let can = i % 2 == 0;
            s.push(FusionSample {
                class: 0,
                terms: [1.5, 1.0, 0.0, if can { 3.0 } else { -3.0 }, 0.0, 1.0],
                positive: !can,
            });
        }
        let f = fit(&s, &["mug".into()], FusionShape::Shared, 1.0).unwrap();
        let w = f.classes["mug"].weights;
        assert!(w[3] < -0.5, "{w:?}");
        let mug = f.score("mug", &[1.5, 1.0, 0.0, -3.0, 0.0, 1.0]).unwrap();
        let can = f.score("mug", &[1.5, 1.0, 0.0, 3.0, 0.0, 1.0]).unwrap();
        assert!(mug > 0.8 && can < 0.2, "{mug} {can}");
        assert_eq!(f.score("bowl", &[0.0; N_TERMS]), None);
    }

    #[test]
    fn bad_fits_are_errors() {
        let s = [FusionSample {
            class: 3,
            terms: [0.0; N_TERMS],
            positive: true,
        }];
        assert!(fit(&s, &["mug".into()], FusionShape::Shared, 1.0).is_err());
        assert!(fit(&[], &[], FusionShape::Shared, 1.0).is_err());
        assert!(fit(&[], &["mug".into()], FusionShape::Shared, 0.0).is_err());
        let nan = [FusionSample {
            class: 0,
            terms: [f32::NAN; N_TERMS],
            positive: true,
        }];
        assert!(fit(&nan, &["mug".into()], FusionShape::Shared, 1.0).is_err());
    }
}
