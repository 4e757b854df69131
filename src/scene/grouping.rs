//! Learned grouping of surface patches into objects (issue 26, item 2), after Richtsfeld et
//! al. (2014): a component of the points above a support is cut into *patches* (the pieces
//! that neither a crease nor a concave valley crosses), each pair of adjacent patches is
//! described by the relations along their shared boundary and between their surfaces
//! ([`RELATIONS`]), a logistic model gives the probability that the two belong to one object,
//! and the patches are joined where it says so. The model is fitted on frames with instance
//! masks (`depthprior train-grouping`) and shipped as `models/grouping.json`.
//!
//! Pure: [`segments::segment`](super::segments::segment) builds the [`PatchGraph`]; this
//! module holds the relation vector, the model, its fit and the partition.

/// Number of relation values of a pair of adjacent patches.
pub const N_REL: usize = 13;

/// Names of the relation values, in order (the model file lists them, and a file naming
/// others is refused).
pub const RELATIONS: [&str; N_REL] = [
    // Fraction of the shared boundary's pixel pairs where the surface turns inward (a valley).
    "concave_fraction",
    // Fraction of it on a crease (the normals turn by more than the crease angle).
    "crease_fraction",
    // Angle between the patches' mean normals, in units of 90°.
    "normal_angle",
    // LCCP's convexity of the patches' centroids: the angle between their mean normals,
    // positive where they turn away from each other (convex), negative where toward, / 90°.
    "centroid_convexity",
    // Difference of the patches' mean grey, / 64 (0 without an image).
    "grey_difference",
    // Mean grey step across the shared boundary, / 64 (0 without an image).
    "boundary_grey_step",
    // Mean depth step across the shared boundary, in units of the segmentation's depth jump.
    "boundary_depth_step",
    // Shared boundary length / sqrt(pixels of the smaller patch): how much they touch.
    "contact",
    // Difference of the patches' tops above the support, / 10 cm.
    "top_difference",
    // ln(larger patch's pixels / smaller's).
    "size_ratio",
    // Difference of the patches' grey spread (texture), / 32 (0 without an image).
    "texture_difference",
    // Difference of the patches' mean chroma (`scene::chromaticity`), / 0.1 (0 without a
    // colour image).
    "chroma_difference",
    // Mean chroma step across the shared boundary, / 0.1 (0 without a colour image).
    "boundary_chroma_step",
];

/// A pair of adjacent patches of one component and their relations.
#[derive(Clone, Debug, PartialEq)]
pub struct PatchPair {
    /// The smaller patch index.
    pub a: u32,
    /// The larger patch index.
    pub b: u32,
    /// The relation values, [`RELATIONS`].
    pub rel: [f32; N_REL],
    /// The shared boundary's length, pixel pairs: the pair's weight in [`partition`].
    pub boundary: f32,
}

/// The patches of a frame's components at the analysis resolution, and their adjacency.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct PatchGraph {
    /// Analysis columns.
    pub width: usize,
    /// Analysis rows.
    pub height: usize,
    /// The analysis step ([`super::grid_step`]): analysis pixel `(x, y)` is image pixel
    /// `(x·step, y·step)`'s block.
    pub step: usize,
    /// Per patch, its component's index in the frame's list of components.
    pub component: Vec<u32>,
    /// Per patch, its pixels (analysis-resolution indices).
    pub pixels: Vec<Vec<u32>>,
    /// Adjacent pairs, `a < b`, sorted.
    pub pairs: Vec<PatchPair>,
}

/// The logistic model of "one object": p = σ(w · [rel, 1]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GroupingModel {
    /// Weights of the relation values, then the bias.
    pub weights: [f32; N_REL + 1],
    /// Patches are joined where p ≥ this.
    pub threshold: f32,
}

impl GroupingModel {
    /// The probability that the two patches of `pair` are one object.
    pub fn probability(&self, rel: &[f32; N_REL]) -> f32 {
        sigmoid(linear(&self.weights, rel))
    }
}

fn linear(w: &[f32; N_REL + 1], x: &[f32; N_REL]) -> f32 {
    w[N_REL] + w.iter().zip(x).map(|(a, b)| a * b).sum::<f32>()
}

fn sigmoid(t: f32) -> f32 {
    1.0 / (1.0 + (-t).exp())
}

/// The partition of `n` patches by average linkage: adjacent groups are joined, the most
/// probable first, while the mean probability of the pairs between them, weighted by each
/// pair's `weight` (its shared boundary), is at least `threshold`; one wrong pair between two
/// objects does not join them, as it would under single linkage. Per patch, its group
/// (labels 0.. in order of first patch).
pub fn partition(
    n: usize,
    pairs: &[PatchPair],
    probs: &[f32],
    weights: &[f32],
    threshold: f32,
) -> Vec<u32> {
    use std::collections::BTreeMap;
    // Per group, its neighbours: (Σ w·p, Σ w).
    let mut nb: Vec<BTreeMap<usize, (f64, f64)>> = vec![BTreeMap::new(); n];
    for ((q, &p), &w) in pairs.iter().zip(probs).zip(weights) {
        let (a, b) = (q.a as usize, q.b as usize);
        if a == b || a >= n || b >= n {
            continue;
        }
        let w = (w as f64).max(1e-6);
        for (x, y) in [(a, b), (b, a)] {
            let e = nb[x].entry(y).or_insert((0.0, 0.0));
            e.0 += w * p as f64;
            e.1 += w;
        }
    }
    // A max-heap of candidate joins with lazy invalidation: an entry is stale when either
    // group is gone or its mean is no longer the edge's current mean. O(E log E) over the
    // joins, so a frame of thousands of patches (grey noise) stays fast.
    #[derive(PartialEq)]
    struct Join(f64, std::cmp::Reverse<(usize, usize)>);
    impl Eq for Join {}
    impl PartialOrd for Join {
        fn partial_cmp(&self, o: &Self) -> Option<std::cmp::Ordering> {
            Some(self.cmp(o))
        }
    }
    impl Ord for Join {
        fn cmp(&self, o: &Self) -> std::cmp::Ordering {
            self.0.total_cmp(&o.0).then(self.1.cmp(&o.1))
        }
    }
    let mut heap = std::collections::BinaryHeap::new();
    for (a, m) in nb.iter().enumerate() {
        for (&b, &(s, w)) in m.range(a + 1..) {
            if s / w >= threshold as f64 {
                heap.push(Join(s / w, std::cmp::Reverse((a, b))));
            }
        }
    }
    let mut alive = vec![true; n];
    let mut owner: Vec<usize> = (0..n).collect();
    while let Some(Join(mean, std::cmp::Reverse((a, b)))) = heap.pop() {
        if !alive[a] || !alive[b] {
            continue;
        }
        match nb[a].get(&b) {
            Some(&(s, w)) if s / w == mean => {}
            _ => continue,
        }
        // Join b into a.
        alive[b] = false;
        owner[b] = a;
        let mb = std::mem::take(&mut nb[b]);
        for (c, (s, w)) in mb {
            nb[c].remove(&b);
            if c == a {
                continue;
            }
            let e = nb[a].entry(c).or_insert((0.0, 0.0));
            e.0 += s;
            e.1 += w;
            let joined = *e;
            nb[c].insert(a, joined);
            if joined.0 / joined.1 >= threshold as f64 {
                heap.push(Join(
                    joined.0 / joined.1,
                    std::cmp::Reverse((a.min(c), a.max(c))),
                ));
            }
        }
    }
    // Follow each patch to its group's surviving patch.
    for i in 0..n {
        let mut r = owner[i];
        while owner[r] != r {
            r = owner[r];
        }
        owner[i] = r;
    }
    let mut label = vec![u32::MAX; n];
    let mut first: BTreeMap<usize, u32> = BTreeMap::new();
    for i in 0..n {
        let next = first.len() as u32;
        label[i] = *first.entry(owner[i]).or_insert(next);
    }
    label
}

/// L2-regularised logistic regression by Newton's method (IRLS) on rows `x` with labels `y`;
/// the bias is not regularised. Written by hand: 12 unknowns, solved by Gaussian elimination
/// with partial pivoting, needs no linear-algebra crate. Rows with non-finite values are
/// skipped. Returns the weights, bias last.
pub fn fit_logistic(x: &[[f32; N_REL]], y: &[bool], l2: f64) -> [f32; N_REL + 1] {
    const D: usize = N_REL + 1;
    let rows: Vec<([f64; D], f64)> = x
        .iter()
        .zip(y)
        .filter(|(r, _)| r.iter().all(|v| v.is_finite()))
        .map(|(r, &t)| {
            let mut v = [1.0f64; D];
            for k in 0..N_REL {
                v[k] = r[k] as f64;
            }
            (v, t as u8 as f64)
        })
        .collect();
    let mut w = [0.0f64; D];
    for _ in 0..50 {
        let mut g = [0.0f64; D];
        let mut hm = [[0.0f64; D]; D];
        for (v, t) in &rows {
            let z: f64 = (0..D).map(|k| w[k] * v[k]).sum();
            let p = 1.0 / (1.0 + (-z).exp());
            let s = (p * (1.0 - p)).max(1e-9);
            for a in 0..D {
                g[a] += (p - t) * v[a];
                for b in 0..D {
                    hm[a][b] += s * v[a] * v[b];
                }
            }
        }
        for a in 0..N_REL {
            g[a] += l2 * w[a];
            hm[a][a] += l2;
        }
        hm[N_REL][N_REL] += 1e-9;
        let Some(step) = solve(hm, g) else { break };
        let mut change = 0.0f64;
        for k in 0..D {
            w[k] -= step[k];
            change = change.max(step[k].abs());
        }
        if change < 1e-7 {
            break;
        }
    }
    w.map(|v| v as f32)
}

/// Solve `a x = b` by Gaussian elimination with partial pivoting; `None` if singular.
fn solve<const D: usize>(mut a: [[f64; D]; D], mut b: [f64; D]) -> Option<[f64; D]> {
    for c in 0..D {
        let p = (c..D).max_by(|&i, &j| a[i][c].abs().total_cmp(&a[j][c].abs()))?;
        if a[p][c].abs() < 1e-12 {
            return None;
        }
        a.swap(c, p);
        b.swap(c, p);
        let pivot = a[c];
        for r in c + 1..D {
            let f = a[r][c] / pivot[c];
            for (x, &y) in a[r][c..].iter_mut().zip(&pivot[c..]) {
                *x -= f * y;
            }
            b[r] -= f * b[c];
        }
    }
    let mut x = [0.0f64; D];
    for c in (0..D).rev() {
        let s: f64 = (c + 1..D).map(|k| a[c][k] * x[k]).sum();
        x[c] = (b[c] - s) / a[c][c];
    }
    Some(x)
}

/// The groups of each component that `group` (per patch, from [`partition`]) divides into
/// two or more groups of at least `min_px` analysis pixels, each with its component and its
/// pixels: the hypotheses a partition offers. A component it leaves whole offers none.
pub fn divided_groups(graph: &PatchGraph, group: &[u32], min_px: usize) -> Vec<(u32, Vec<u32>)> {
    let mut members: std::collections::BTreeMap<(u32, u32), Vec<u32>> = Default::default();
    for (k, px) in graph.pixels.iter().enumerate() {
        members
            .entry((graph.component[k], group[k]))
            .or_default()
            .extend_from_slice(px);
    }
    let big = |m: &Vec<u32>| m.len() >= min_px.max(1);
    let mut per_comp: std::collections::BTreeMap<u32, usize> = Default::default();
    for (&(c, _), m) in &members {
        *per_comp.entry(c).or_default() += big(m) as usize;
    }
    members
        .into_iter()
        .filter(|((c, _), m)| per_comp[c] >= 2 && big(m))
        .map(|((c, _), m)| (c, m))
        .collect()
}

/// The image boxes (pixels, xyxy, clipped to `image_w × image_h`) of [`divided_groups`].
pub fn group_boxes(
    graph: &PatchGraph,
    group: &[u32],
    min_px: usize,
    image_w: usize,
    image_h: usize,
) -> Vec<crate::geometry::BBox> {
    let s = graph.step.max(1);
    divided_groups(graph, group, min_px)
        .into_iter()
        .map(|(_, m)| {
            let (mut x0, mut y0, mut x1, mut y1) = (usize::MAX, usize::MAX, 0, 0);
            for &i in &m {
                let (x, y) = (i as usize % graph.width, i as usize / graph.width);
                (x0, y0, x1, y1) = (x0.min(x), y0.min(y), x1.max(x + 1), y1.max(y + 1));
            }
            crate::geometry::BBox::new(
                (x0 * s) as f32,
                (y0 * s) as f32,
                ((x1 * s).min(image_w)) as f32,
                ((y1 * s).min(image_h)) as f32,
            )
        })
        .collect()
}

/// An instance map's value for pixels that belong to no object.
pub const BACKGROUND: u32 = 0;
/// An instance map's value for pixels of a doubtful object: pairs touching them are no
/// training example, neither positive nor negative.
pub const IGNORE: u32 = u32::MAX;

/// Per patch of `graph`, the instance most of its pixels show in `instances` (a full-image
/// map `image_width` wide, [`BACKGROUND`] and [`IGNORE`] allowed; each analysis pixel reads
/// its block's top-left pixel, as the depth is sampled) and the fraction that do.
pub fn patch_truth(graph: &PatchGraph, instances: &[u32], image_width: usize) -> Vec<(u32, f32)> {
    let step = graph.step.max(1);
    graph
        .pixels
        .iter()
        .map(|px| {
            let mut counts: std::collections::BTreeMap<u32, usize> = Default::default();
            for &i in px {
                let (x, y) = (
                    i as usize % graph.width * step,
                    i as usize / graph.width * step,
                );
                let v = instances
                    .get(y * image_width + x)
                    .copied()
                    .unwrap_or(BACKGROUND);
                *counts.entry(v).or_default() += 1;
            }
            counts
                .into_iter()
                .max_by_key(|&(v, c)| (c, std::cmp::Reverse(v)))
                .map_or((BACKGROUND, 0.0), |(v, c)| (v, c as f32 / px.len() as f32))
        })
        .collect()
}

/// Whether the two patches of each pair are one object, from [`patch_truth`]: `None` (no
/// example) where either patch is less than `min_purity` one instance, either is doubtful,
/// or both are background; otherwise whether they show the same object.
pub fn pair_truth(graph: &PatchGraph, truth: &[(u32, f32)], min_purity: f32) -> Vec<Option<bool>> {
    graph
        .pairs
        .iter()
        .map(|q| {
            let (ia, pa) = truth[q.a as usize];
            let (ib, pb) = truth[q.b as usize];
            if pa < min_purity || pb < min_purity || ia == IGNORE || ib == IGNORE {
                return None;
            }
            if ia == BACKGROUND && ib == BACKGROUND {
                return None;
            }
            Some(ia == ib)
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// The penalised negative log-likelihood's gradient, summed directly: zero at the optimum.
    fn gradient(w: &[f32; N_REL + 1], x: &[[f32; N_REL]], y: &[bool], l2: f64) -> Vec<f64> {
        let mut g = vec![0.0f64; N_REL + 1];
        for (r, &t) in x.iter().zip(y) {
            let p = sigmoid(linear(w, r)) as f64;
            for k in 0..N_REL {
                g[k] += (p - t as u8 as f64) * r[k] as f64;
            }
            g[N_REL] += p - t as u8 as f64;
        }
        for k in 0..N_REL {
            g[k] += l2 * w[k] as f64;
        }
        g
    }

    proptest! {
        #[test]
        fn the_fit_zeroes_the_gradient(seed in 0u64..1000, n in 20usize..120) {
            let mut s = seed.wrapping_mul(6364136223846793005).wrapping_add(1);
            let mut rnd = || {
                s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
                ((s >> 33) as f32) / (1u64 << 31) as f32 - 0.5
            };
            let x: Vec<[f32; N_REL]> = (0..n).map(|_| std::array::from_fn(|_| rnd())).collect();
            let y: Vec<bool> = x.iter().map(|r| r[0] - r[1] + 0.3 * rnd() > 0.0).collect();
            let w = fit_logistic(&x, &y, 1.0);
            let g = gradient(&w, &x, &y, 1.0);
            for v in g {
                prop_assert!(v.abs() < 1e-2 * n as f64, "gradient {v}");
            }
        }
    }

    #[test]
    fn the_fit_learns_a_separating_direction() {
        let x: Vec<[f32; N_REL]> = (0..200)
            .map(|i| {
                let mut r = [0.0f32; N_REL];
                r[2] = (i % 20) as f32 / 10.0 - 1.0;
                r[4] = ((i * 7) % 13) as f32 / 13.0;
                r
            })
            .collect();
        let y: Vec<bool> = x.iter().map(|r| r[2] < 0.05).collect();
        let w = fit_logistic(&x, &y, 0.1);
        assert!(w[2] < -5.0, "{w:?}");
        let m = GroupingModel {
            weights: w,
            threshold: 0.5,
        };
        let mut lo = [0.0f32; N_REL];
        lo[2] = -0.8;
        let mut hi = lo;
        hi[2] = 0.8;
        assert!(m.probability(&lo) > 0.9 && m.probability(&hi) < 0.1);
    }

    #[test]
    fn partition_joins_pairs_at_or_above_the_threshold() {
        let pair = |a, b| PatchPair {
            a,
            b,
            rel: [0.0; N_REL],
            boundary: 1.0,
        };
        let pairs = [pair(0, 1), pair(1, 2), pair(3, 4)];
        let w = [1.0; 3];
        assert_eq!(
            partition(5, &pairs, &[0.9, 0.2, 0.5], &w, 0.5),
            vec![0, 0, 1, 2, 2]
        );
        assert_eq!(
            partition(5, &pairs, &[0.9, 0.6, 0.1], &w, 0.5),
            vec![0, 0, 0, 1, 2]
        );
        assert_eq!(partition(0, &[], &[], &[], 0.5), Vec::<u32>::new());
    }

    #[test]
    fn average_linkage_needs_the_mean_of_the_pairs_between_groups() {
        let pair = |a, b| PatchPair {
            a,
            b,
            rel: [0.0; N_REL],
            boundary: 1.0,
        };
        // 0–1 join first (0.9); then {0, 1}–2 has the pairs 0–2 (0.8, weight 1) and 1–2
        // (0.1, weight 3): mean 0.275, below 0.5, though single linkage would join.
        let pairs = [pair(0, 1), pair(0, 2), pair(1, 2)];
        assert_eq!(
            partition(3, &pairs, &[0.9, 0.8, 0.1], &[1.0, 1.0, 3.0], 0.5),
            vec![0, 0, 1]
        );
        // With the weights the other way round the mean is 0.625: joined.
        assert_eq!(
            partition(3, &pairs, &[0.9, 0.8, 0.1], &[1.0, 3.0, 1.0], 0.5),
            vec![0, 0, 0]
        );
    }

    #[test]
    fn truth_is_the_majority_instance_and_pairs_need_pure_known_patches() {
        // A 4 × 1 analysis grid at step 2 over an 8 × 2 image; patches {0, 1}, {2}, {3}.
        let graph = PatchGraph {
            width: 4,
            height: 1,
            step: 2,
            component: vec![0, 0, 0],
            pixels: vec![vec![0, 1], vec![2], vec![3]],
            pairs: vec![
                PatchPair {
                    a: 0,
                    b: 1,
                    rel: [0.0; N_REL],
                    boundary: 1.0,
                },
                PatchPair {
                    a: 1,
                    b: 2,
                    rel: [0.0; N_REL],
                    boundary: 1.0,
                },
            ],
        };
        // Image pixels read: x = 0, 2, 4, 6 of row 0.
        let inst = [5, 9, 5, 9, 5, 9, 3, 9, 0, 0, 0, 0, 0, 0, 0, 0];
        let t = patch_truth(&graph, &inst, 8);
        assert_eq!(t, vec![(5, 1.0), (5, 1.0), (3, 1.0)]);
        assert_eq!(pair_truth(&graph, &t, 0.7), vec![Some(true), Some(false)]);
        let t2 = vec![(5, 0.6), (IGNORE, 1.0), (BACKGROUND, 1.0)];
        assert_eq!(pair_truth(&graph, &t2, 0.7), vec![None, None]);
        let t3 = vec![(BACKGROUND, 1.0), (BACKGROUND, 1.0), (4, 1.0)];
        assert_eq!(pair_truth(&graph, &t3, 0.7), vec![None, Some(false)]);
    }

    #[test]
    fn group_boxes_are_the_groups_of_divided_components_at_full_resolution() {
        // 4 × 2 analysis grid at step 2 over a 7 × 4 image: component 0 = patches 0, 1
        // (columns 0–1 and 2–3 of row 0), component 1 = patch 2 (row 1).
        let graph = PatchGraph {
            width: 4,
            height: 2,
            step: 2,
            component: vec![0, 0, 1],
            pixels: vec![vec![0, 1], vec![2, 3], vec![4, 5, 6, 7]],
            pairs: vec![],
        };
        let boxes = group_boxes(&graph, &[0, 1, 2], 1, 7, 4);
        use crate::geometry::BBox;
        assert_eq!(
            boxes,
            vec![BBox::new(0.0, 0.0, 4.0, 2.0), BBox::new(4.0, 0.0, 7.0, 2.0)]
        );
        // Joined, component 0 is not divided: no group box.
        assert!(group_boxes(&graph, &[0, 0, 1], 1, 7, 4).is_empty());
        // Groups below the size are not offered, and do not count as a division.
        assert!(group_boxes(&graph, &[0, 1, 2], 3, 7, 4).is_empty());
    }

    #[test]
    fn a_degenerate_training_set_gives_finite_weights() {
        let w = fit_logistic(&[[0.0; N_REL]; 3], &[true, true, true], 1.0);
        assert!(w.iter().all(|v| v.is_finite()), "{w:?}");
        let w = fit_logistic(&[], &[], 1.0);
        assert!(w.iter().all(|v| v.is_finite()), "{w:?}");
        let w = fit_logistic(&[[f32::NAN; N_REL]], &[true], 1.0);
        assert!(w.iter().all(|v| v.is_finite()), "{w:?}");
    }
}
