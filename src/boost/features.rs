//! The feature pool. Layout `pool-v1` is paper 001's 4116 features: 21 patches (1×1, 2×2
//! and 4×4 grids of the window) × 196 features (grey mean and std; mean and std of 64 Gabor
//! magnitudes; 66 HOG bins). Layout `pool-v2` appends 21 × 22 depth-shape features
//! ([`super::depth_channels`]), so a `pool-v1` index means the same feature in both.
//!
//! Feature index layout: `f = patch · 196 + slot` for `f < 4116`; patch 0 is the whole
//! window, 1..5 the 2×2 grid, 5..21 the 4×4 grid, each grid row-major. Slots: 0 grey mean,
//! 1 grey std, `2 + 2·(8·scale + orientation) + {0 mean, 1 std}` Gabor, `130 + b` HOG bin `b`
//! in the concatenation of the 9-, 12-, 18- and 27-bin histograms.
//!
//! `pool-v2`: `f = 4116 + patch · 22 + slot`. Slots: `0..9` the fraction of the patch's
//! normals in normal bin `slot` (8 directions, then facing the camera); `9..18` depth-HOG bin
//! `slot − 9` over the patch's total depth slope; 18 and 19 the mean and std of the height
//! above the support plane over the pixels with a normal; 20 the patch's mean depth minus the
//! window's, in units of the window's width in metres (negative: nearer than the window); 21
//! the fraction of the patch's pixels with a normal. A patch without any normal reads 0 for
//! every depth feature.

use super::channels::{ChannelId, ChannelSet, Rect, HOG_BIN_COUNTS, HOG_EPS};
use super::depth_channels::{DEPTH_HOG_BINS, NORMAL_BINS};

/// Patches per window.
pub const N_PATCHES: usize = 21;
/// Features per patch.
pub const PER_PATCH: usize = 196;
/// Size of the pool of layout `pool-v1` (paper 001's).
pub const N_FEATURES: usize = N_PATCHES * PER_PATCH;
/// Depth-shape features per patch in `pool-v2`.
pub const DEPTH_PER_PATCH: usize = NORMAL_BINS + DEPTH_HOG_BINS + 4;
/// Size of the pool of layout `pool-v2`.
pub const N_FEATURES_V2: usize = N_FEATURES + N_PATCHES * DEPTH_PER_PATCH;
/// Regulariser of the depth fractions, per pixel: a patch's normal-bin value is
/// `S_b / (S_valid + DEPTH_EPS · n)`, its depth-HOG value `S_b / (S_slope + DEPTH_EPS · n)`.
pub const DEPTH_EPS: f64 = 0.01;

/// Which features a boosted model's indices refer to (its file's `feature_layout`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum PoolLayout {
    /// Paper 001's 4116 image features. Files without a `feature_layout` are this.
    #[default]
    V1,
    /// `pool-v1` followed by the 462 depth-shape features.
    V2,
}

impl PoolLayout {
    /// Every layout, oldest first.
    pub const ALL: [PoolLayout; 2] = [PoolLayout::V1, PoolLayout::V2];

    /// The name a model file gives.
    pub fn name(self) -> &'static str {
        match self {
            PoolLayout::V1 => "pool-v1",
            PoolLayout::V2 => "pool-v2",
        }
    }

    /// The layout of a name, if known.
    pub fn parse(s: &str) -> Option<PoolLayout> {
        PoolLayout::ALL.into_iter().find(|l| l.name() == s)
    }

    /// The names of every layout, for error messages.
    pub fn names() -> String {
        PoolLayout::ALL.map(|l| l.name()).join(", ")
    }

    /// Features in the pool.
    pub fn n_features(self) -> usize {
        match self {
            PoolLayout::V1 => N_FEATURES,
            PoolLayout::V2 => N_FEATURES_V2,
        }
    }

    /// Every channel the pool reads.
    pub fn channels(self) -> Vec<ChannelId> {
        let mut v = ChannelId::all();
        if self == PoolLayout::V2 {
            v.extend(ChannelId::all_depth());
        }
        v
    }
}

/// Which statistic of which channel a feature is.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Stat {
    /// Patch mean of the channel.
    Mean,
    /// Patch standard deviation of the channel.
    Std,
    /// HOG bin: patch sum of the bin channel over the patch sum of gradient magnitude.
    HogFraction,
    /// Normal bin: patch sum of the bin over the patch's pixels with a normal.
    NormalFraction,
    /// Depth-HOG bin: patch sum of the bin over the patch's total depth slope.
    DepthHogFraction,
    /// Mean of the channel over the patch's pixels with a normal.
    ValidMean,
    /// Standard deviation of the channel over the patch's pixels with a normal.
    ValidStd,
    /// Patch mean depth minus the window's, over the window's width in metres.
    RelDepth,
    /// Fraction of the patch's pixels with a normal.
    ValidFraction,
}

impl std::str::FromStr for PoolLayout {
    type Err = String;

    fn from_str(s: &str) -> Result<PoolLayout, String> {
        PoolLayout::parse(s).ok_or_else(|| format!("one of {} (got {s:?})", PoolLayout::names()))
    }
}

/// A decoded feature index.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct FeatureSpec {
    /// 0..21.
    pub patch: usize,
    /// Channel.
    pub channel: ChannelId,
    /// Statistic.
    pub stat: Stat,
}

impl FeatureSpec {
    /// Decode feature `f`.
    ///
    /// # Panics
    /// If `f >= N_FEATURES_V2` (programmer error: model files are validated on load).
    pub fn decode(f: usize) -> FeatureSpec {
        assert!(f < N_FEATURES_V2, "feature index {f} out of range");
        if f >= N_FEATURES {
            let g = f - N_FEATURES;
            let slot = g % DEPTH_PER_PATCH;
            let (channel, stat) = match slot {
                s if s < NORMAL_BINS => (ChannelId::Normal { bin: s as u8 }, Stat::NormalFraction),
                s if s < NORMAL_BINS + DEPTH_HOG_BINS => (
                    ChannelId::DepthHog {
                        bin: (s - NORMAL_BINS) as u8,
                    },
                    Stat::DepthHogFraction,
                ),
                18 => (ChannelId::Height, Stat::ValidMean),
                19 => (ChannelId::Height, Stat::ValidStd),
                20 => (ChannelId::DepthZ, Stat::RelDepth),
                _ => (ChannelId::DepthValid, Stat::ValidFraction),
            };
            return FeatureSpec {
                patch: g / DEPTH_PER_PATCH,
                channel,
                stat,
            };
        }
        let patch = f / PER_PATCH;
        let slot = f % PER_PATCH;
        let (channel, stat) = match slot {
            0 => (ChannelId::Grey, Stat::Mean),
            1 => (ChannelId::Grey, Stat::Std),
            2..=129 => {
                let g = (slot - 2) / 2;
                let stat = if (slot - 2).is_multiple_of(2) {
                    Stat::Mean
                } else {
                    Stat::Std
                };
                (
                    ChannelId::Gabor {
                        scale: (g / 8) as u8,
                        orientation: (g % 8) as u8,
                    },
                    stat,
                )
            }
            _ => {
                let mut b = slot - 130;
                let mut set = 0;
                while b >= HOG_BIN_COUNTS[set] {
                    b -= HOG_BIN_COUNTS[set];
                    set += 1;
                }
                (
                    ChannelId::Hog {
                        set: set as u8,
                        bin: b as u8,
                    },
                    Stat::HogFraction,
                )
            }
        };
        FeatureSpec {
            patch,
            channel,
            stat,
        }
    }
}

/// Patch `p` (0..21) of the window `w` (full-resolution pixels). Grid cell edges are
/// `x0 + ⌊i·width/n⌋`; windows must be at least 4 px on each side so every cell is non-empty.
///
/// # Panics
/// If `p >= 21`.
pub fn patch_rect(w: Rect, p: usize) -> Rect {
    let (n, i) = match p {
        0 => (1, 0),
        1..=4 => (2, p - 1),
        5..=20 => (4, p - 5),
        _ => panic!("patch {p} out of range"),
    };
    let (cx, cy) = (i % n, i / n);
    let ww = w.x1 - w.x0;
    let hh = w.y1 - w.y0;
    Rect {
        x0: w.x0 + cx * ww / n,
        x1: w.x0 + (cx + 1) * ww / n,
        y0: w.y0 + cy * hh / n,
        y1: w.y0 + (cy + 1) * hh / n,
    }
}

/// A feature resolved against one [`ChannelSet`]: table indices, ready for O(1) evaluation.
#[derive(Clone, Copy, Debug)]
pub struct BoundFeature {
    /// Patch.
    pub patch: usize,
    /// Statistic.
    pub stat: Stat,
    /// Index of the channel's tables.
    pub table: usize,
    /// Index of the gradient-magnitude tables (HOG only).
    pub norm: usize,
    /// Pyramid level of the channel.
    pub level: u32,
}

impl BoundFeature {
    /// Bind feature `f` to `set`; `None` if a needed channel is absent.
    pub fn bind(f: usize, set: &ChannelSet) -> Option<BoundFeature> {
        let spec = FeatureSpec::decode(f);
        let table = set.index_of(spec.channel)?;
        let norm = match spec.stat {
            Stat::HogFraction => set.index_of(ChannelId::GradMag)?,
            Stat::DepthHogFraction => set.index_of(ChannelId::DepthSlope)?,
            Stat::NormalFraction | Stat::ValidMean | Stat::ValidStd | Stat::RelDepth => {
                set.index_of(ChannelId::DepthValid)?
            }
            Stat::Mean | Stat::Std | Stat::ValidFraction => 0,
        };
        Some(BoundFeature {
            patch: spec.patch,
            stat: spec.stat,
            table,
            norm,
            level: spec.channel.level(),
        })
    }

    /// Value of the feature on window `w`.
    #[inline]
    pub fn eval(&self, set: &ChannelSet, w: Rect) -> f32 {
        let r = patch_rect(w, self.patch);
        let t = &set.tables[self.table];
        match self.stat {
            Stat::Mean | Stat::Std => {
                let (lw, lh) = set.level_sizes[self.level as usize];
                let (m, s) = t.mean_std(r.at_level(self.level, lw, lh));
                if self.stat == Stat::Mean {
                    m as f32
                } else {
                    s as f32
                }
            }
            Stat::HogFraction => {
                let b = t.sum_over(r);
                let m = set.tables[self.norm].sum_over(r);
                (b / (m + HOG_EPS * r.area() as f64)) as f32
            }
            Stat::NormalFraction | Stat::DepthHogFraction => {
                let b = t.sum_over(r);
                let m = set.tables[self.norm].sum_over(r);
                (b / (m + DEPTH_EPS * r.area() as f64)) as f32
            }
            Stat::ValidMean | Stat::ValidStd => {
                let n = set.tables[self.norm].sum_over(r);
                if n < 0.5 {
                    return 0.0;
                }
                let m = t.sum_over(r) / n;
                if self.stat == Stat::ValidMean {
                    return m as f32;
                }
                let q = t.sq.as_ref().map_or(0.0, |q| {
                    let l = t.local(r);
                    q.sum(l.x0, l.y0, l.x1, l.y1)
                });
                (q / n - m * m).max(0.0).sqrt() as f32
            }
            Stat::RelDepth => {
                let v = &set.tables[self.norm];
                let (np, nw) = (v.sum_over(r), v.sum_over(w));
                if np < 0.5 || nw < 0.5 || set.fx <= 0.0 {
                    return 0.0;
                }
                let (zp, zw) = (t.sum_over(r) / np, t.sum_over(w) / nw);
                let width_m = (w.x1 - w.x0) as f64 * zw / set.fx as f64;
                ((zp - zw) / width_m) as f32
            }
            Stat::ValidFraction => (t.sum_over(r) / r.area() as f64) as f32,
        }
    }
}

/// The channels needed by a list of features.
pub fn channels_for(features: &[usize]) -> Vec<ChannelId> {
    let mut v: Vec<ChannelId> = features
        .iter()
        .map(|&f| FeatureSpec::decode(f).channel)
        .collect();
    v.sort();
    v.dedup();
    v
}

/// Every feature of window `w` from a set holding every channel of the layout: the first
/// `out.len()` of the pool (4116 for `pool-v1`, 4578 for `pool-v2`).
///
/// # Panics
/// If a channel is missing from `set`, or `out` is neither layout's size.
pub fn all_features(set: &ChannelSet, w: Rect, out: &mut [f32]) {
    assert!(
        out.len() == N_FEATURES || out.len() == N_FEATURES_V2,
        "all_features: {} is no layout's size",
        out.len()
    );
    for (f, o) in out.iter_mut().enumerate() {
        let b = BoundFeature::bind(f, set).expect("all channels computed");
        *o = b.eval(set, w);
    }
}

#[cfg(test)]
mod tests {
    use super::super::channels::{gradients, hog_bin, pyramid, ChannelSet, Plane2};
    use super::*;
    use crate::raster::Gray;
    use proptest::prelude::*;

    /// Direct per-patch computation of feature `f` from the channel *images*, no tables.
    fn oracle(gray: &Gray, gabor: &dyn Fn(u8, u8) -> Plane2, w: Rect, f: usize) -> f64 {
        let spec = FeatureSpec::decode(f);
        let r = patch_rect(w, spec.patch);
        let mean_std = |p: &Plane2, r: Rect| {
            let mut vals = Vec::new();
            for y in r.y0..r.y1 {
                for x in r.x0..r.x1 {
                    vals.push(p.data[y * p.width + x] as f64);
                }
            }
            let n = vals.len() as f64;
            let m = vals.iter().sum::<f64>() / n;
            let v = vals.iter().map(|v| (v - m) * (v - m)).sum::<f64>() / n;
            (m, v.sqrt())
        };
        match spec.channel {
            ChannelId::Grey => {
                let p = &pyramid(gray, 0)[0];
                let (m, s) = mean_std(p, r);
                if spec.stat == Stat::Mean {
                    m
                } else {
                    s
                }
            }
            ChannelId::Gabor { scale, orientation } => {
                let p = gabor(scale, orientation);
                let (m, s) = mean_std(&p, r.at_level(spec.channel.level(), p.width, p.height));
                if spec.stat == Stat::Mean {
                    m
                } else {
                    s
                }
            }
            ChannelId::Hog { set, bin } => {
                let (mag, ang) = gradients(gray);
                let n = HOG_BIN_COUNTS[set as usize];
                let (mut b, mut t) = (0.0f64, 0.0f64);
                for y in r.y0..r.y1 {
                    for x in r.x0..r.x1 {
                        let i = y * gray.width + x;
                        t += mag[i] as f64;
                        if hog_bin(ang[i], n) == bin as usize {
                            b += mag[i] as f64;
                        }
                    }
                }
                b / (t + HOG_EPS * r.area() as f64)
            }
            ChannelId::GradMag => unreachable!("not a feature channel"),
            _ => unreachable!("depth channels have their own oracle"),
        }
    }

    fn gray_from(seed: u64, w: usize, h: usize) -> Gray {
        let mut s = seed | 1;
        let data = (0..w * h)
            .map(|i| {
                s ^= s << 13;
                s ^= s >> 7;
                s ^= s << 17;
                // Smooth-ish structure plus noise so gradients have a range of orientations.
                let x = (i % w) as f32;
                let y = (i / w) as f32;
                120.0 + 60.0 * ((x * 0.7 + y * 0.3).sin()) + (s % 40) as f32
            })
            .collect();
        Gray {
            width: w,
            height: h,
            data,
        }
    }

    #[test]
    fn decode_covers_every_channel_statistic_once() {
        let mut seen = std::collections::HashSet::new();
        for f in 0..N_FEATURES {
            let s = FeatureSpec::decode(f);
            assert!(
                seen.insert((s.patch, s.channel, s.stat as u8)),
                "duplicate at {f}"
            );
        }
        assert_eq!(seen.len(), 4116);
        for f in N_FEATURES..N_FEATURES_V2 {
            let s = FeatureSpec::decode(f);
            assert!(s.channel.is_depth(), "{f}");
            assert!(
                seen.insert((s.patch, s.channel, s.stat as u8)),
                "duplicate at {f}"
            );
        }
        assert_eq!(seen.len(), N_FEATURES_V2);
        assert_eq!(N_FEATURES_V2, 4578);
        assert_eq!(PoolLayout::V2.n_features(), N_FEATURES_V2);
        for l in PoolLayout::ALL {
            assert_eq!(PoolLayout::parse(l.name()), Some(l));
        }
    }

    /// A frame with a tilted table and a half-cylinder and a box standing on it, some depth
    /// missing.
    fn depth_scene(seed: u64) -> (Gray, crate::raster::Depth, crate::geometry::Camera) {
        use crate::geometry::Camera;
        let (w, h) = (56, 44);
        let cam = Camera {
            fx: 60.0,
            fy: 60.0,
            cx: 27.5,
            cy: 21.5,
        };
        let mut s = seed | 1;
        let mut data = vec![0.0f32; w * h];
        for y in 0..h {
            for x in 0..w {
                s ^= s << 13;
                s ^= s >> 7;
                s ^= s << 17;
                let mut z = 1.2 - 0.004 * y as f32 + 0.0005 * (s % 7) as f32;
                if (10..24).contains(&x) && (8..30).contains(&y) {
                    let u = (x as f32 - 17.0) / 7.0;
                    z -= 0.1 * (1.0 - u * u).max(0.0).sqrt();
                }
                if (30..46).contains(&x) && (14..34).contains(&y) {
                    z -= 0.15;
                }
                if s.is_multiple_of(23) {
                    z = 0.0;
                }
                data[y * w + x] = z;
            }
        }
        let depth = crate::raster::Depth {
            width: w,
            height: h,
            data,
        };
        (gray_from(seed, w, h), depth, cam)
    }

    /// Direct computation of depth feature `f` on window `w` from the per-pixel maps.
    fn depth_oracle(
        m: &super::super::depth_channels::DepthMaps,
        fx: f32,
        w: Rect,
        f: usize,
    ) -> f64 {
        let spec = FeatureSpec::decode(f);
        let r = patch_rect(w, spec.patch);
        let px =
            |r: Rect| (r.y0..r.y1).flat_map(move |y| (r.x0..r.x1).map(move |x| y * m.width + x));
        let valid: Vec<usize> = px(r).filter(|&i| m.valid[i] > 0.0).collect();
        let n = r.area() as f64;
        let nv = valid.len() as f64;
        match (spec.channel, spec.stat) {
            (ChannelId::Normal { bin }, _) => {
                let c = px(r).filter(|&i| m.normal_bin[i] == bin).count() as f64;
                c / (nv + DEPTH_EPS * n)
            }
            (ChannelId::DepthHog { bin }, _) => {
                let b: f64 = px(r)
                    .filter(|&i| m.slope_bin[i] == bin)
                    .map(|i| m.slope[i] as f64)
                    .sum();
                let t: f64 = px(r).map(|i| m.slope[i] as f64).sum();
                b / (t + DEPTH_EPS * n)
            }
            (ChannelId::Height, st) => {
                if valid.is_empty() {
                    return 0.0;
                }
                let mean = valid.iter().map(|&i| m.height_m[i] as f64).sum::<f64>() / nv;
                if st == Stat::ValidMean {
                    return mean;
                }
                let var = valid
                    .iter()
                    .map(|&i| (m.height_m[i] as f64 - mean).powi(2))
                    .sum::<f64>()
                    / nv;
                var.sqrt()
            }
            (ChannelId::DepthZ, _) => {
                let mean_z = |r: Rect| {
                    let v: Vec<f64> = px(r)
                        .filter(|&i| m.valid[i] > 0.0)
                        .map(|i| m.z[i] as f64)
                        .collect();
                    (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64)
                };
                match (mean_z(r), mean_z(w)) {
                    (Some(zp), Some(zw)) => (zp - zw) / ((w.x1 - w.x0) as f64 * zw / fx as f64),
                    _ => 0.0,
                }
            }
            (ChannelId::DepthValid, _) => nv / n,
            other => unreachable!("{other:?}"),
        }
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(40))]
        /// Every depth feature of `pool-v2`, from the tables, against the direct computation
        /// from the per-pixel maps; with and without a support plane, and the tables computed
        /// on a crop that holds the window (as a region search does) give the same values.
        #[test]
        fn depth_features_match_the_direct_oracle(
            seed in 1u64..500, x0 in 0usize..30, y0 in 0usize..24,
            ww in 4usize..40, hh in 4usize..30, with_plane in any::<bool>(),
        ) {
            use super::super::depth_channels::{depth_maps, DepthSource};
            let (g, d, cam) = depth_scene(seed);
            let w = Rect { x0, y0, x1: (x0 + ww).min(g.width), y1: (y0 + hh).min(g.height) };
            prop_assume!(w.x1 - w.x0 >= 4 && w.y1 - w.y0 >= 4);
            let plane = with_plane
                .then(|| crate::geometry::Plane::new([0.0, -0.96, -0.28, 1.1]).unwrap());
            let src = DepthSource { depth: &d, camera: cam, plane };
            let maps = depth_maps(&src);
            let ids = ChannelId::all_depth();
            let whole = ChannelSet::compute_full(&g, Some(&src), &ids, None);
            let crop = ChannelSet::compute_full(&g, Some(&src), &ids, Some(w));
            for f in N_FEATURES..N_FEATURES_V2 {
                let o = depth_oracle(&maps, cam.fx, w, f);
                for set in [&whole, &crop] {
                    let v = BoundFeature::bind(f, set).unwrap().eval(set, w) as f64;
                    prop_assert!(
                        (v - o).abs() <= 1e-4 * o.abs().max(1.0),
                        "{f} ({:?}) on {w:?}: {v} vs oracle {o}", FeatureSpec::decode(f)
                    );
                }
            }
        }
    }

    #[test]
    fn without_depth_every_depth_feature_reads_zero() {
        let g = gray_from(3, 40, 30);
        let set = ChannelSet::compute_full(&g, None, &PoolLayout::V2.channels(), None);
        let w = Rect {
            x0: 2,
            y0: 3,
            x1: 30,
            y1: 25,
        };
        let mut out = vec![1.0; N_FEATURES_V2];
        all_features(&set, w, &mut out);
        assert!(out[N_FEATURES..].iter().all(|&v| v == 0.0));
        let mut v1 = vec![0.0; N_FEATURES];
        all_features(&set, w, &mut v1);
        assert_eq!(
            &out[..N_FEATURES],
            &v1[..],
            "pool-v1 indices mean the same features"
        );
    }

    #[test]
    fn patches_tile_each_level() {
        let w = Rect {
            x0: 3,
            y0: 5,
            x1: 40,
            y1: 31,
        };
        for (range, n) in [(0..1, 1usize), (1..5, 2), (5..21, 4)] {
            let area: usize = range.clone().map(|p| patch_rect(w, p).area()).sum();
            assert_eq!(area, w.area(), "level with {n}×{n} cells");
            for p in range {
                assert!(patch_rect(w, p).area() > 0);
            }
        }
    }

    #[test]
    fn every_feature_matches_direct_oracle() {
        // All 4116 features on two windows of a small frame. The Gabor channel images come
        // from the fast path (their own oracle test is in `channels`); here the patch
        // statistics are recomputed directly from the images.
        let (fw, fh) = (48, 40);
        let g = gray_from(11, fw, fh);
        let set = ChannelSet::compute(&g, &ChannelId::all());
        let gabor = |s: u8, o: u8| {
            let t = set
                .get(ChannelId::Gabor {
                    scale: s,
                    orientation: o,
                })
                .unwrap();
            let (w, h) = (t.sum.width, t.sum.height);
            let data = (0..w * h)
                .map(|i| t.sum.sum(i % w, i / w, i % w + 1, i / w + 1) as f32)
                .collect();
            Plane2 {
                width: w,
                height: h,
                data,
            }
        };
        let mut out = vec![0.0; N_FEATURES];
        for w in [
            Rect {
                x0: 0,
                y0: 0,
                x1: 48,
                y1: 40,
            },
            Rect {
                x0: 5,
                y0: 7,
                x1: 34,
                y1: 30,
            },
        ] {
            all_features(&set, w, &mut out);
            for (f, &v) in out.iter().enumerate() {
                let o = oracle(&g, &gabor, w, f);
                assert!(
                    (v as f64 - o).abs() <= 1e-3 * o.abs().max(1.0),
                    "feature {f} ({:?}) on {w:?}: {v} vs oracle {o}",
                    FeatureSpec::decode(f)
                );
            }
        }
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(48))]
        #[test]
        fn grey_and_hog_features_match_oracle_on_random_windows(
            seed in 1u64..1000, x0 in 0usize..20, y0 in 0usize..16,
            ww in 4usize..30, hh in 4usize..24, fsel in 0usize..1000,
        ) {
            let (fw, fh) = (50, 40);
            let g = gray_from(seed, fw, fh);
            let w = Rect { x0, y0, x1: (x0 + ww).min(fw), y1: (y0 + hh).min(fh) };
            prop_assume!(w.x1 - w.x0 >= 4 && w.y1 - w.y0 >= 4);
            // Pick grey or HOG slots (Gabor images are checked in the exhaustive test).
            let patch = fsel % N_PATCHES;
            let slots: Vec<usize> = (0..2).chain(130..196).collect();
            let f = patch * PER_PATCH + slots[fsel % slots.len()];
            let spec = FeatureSpec::decode(f);
            let set = ChannelSet::compute(&g, &[spec.channel]);
            let b = BoundFeature::bind(f, &set).unwrap();
            let v = b.eval(&set, w) as f64;
            let none = |_: u8, _: u8| -> Plane2 { unreachable!() };
            let o = oracle(&g, &none, w, f);
            prop_assert!((v - o).abs() <= 1e-3 * o.abs().max(1.0), "{f}: {v} vs {o}");
        }
    }

    #[test]
    fn channels_for_lists_only_needed_channels() {
        let ch = channels_for(&[0, 1, 2, 196 + 130]);
        assert_eq!(
            ch,
            vec![
                ChannelId::Grey,
                ChannelId::Gabor {
                    scale: 0,
                    orientation: 0
                },
                ChannelId::Hog { set: 0, bin: 0 }
            ]
        );
    }
}
