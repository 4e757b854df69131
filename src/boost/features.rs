//! The 4116-feature pool: 21 patches (1×1, 2×2 and 4×4 grids of the window) × 196 features
//! (grey mean and std; mean and std of 64 Gabor magnitudes; 66 HOG bins).
//!
//! Feature index layout: `f = patch · 196 + slot`; patch 0 is the whole window, 1..5 the 2×2
//! grid, 5..21 the 4×4 grid, each grid row-major. Slots: 0 grey mean, 1 grey std,
//! `2 + 2·(8·scale + orientation) + {0 mean, 1 std}` Gabor, `130 + b` HOG bin `b` in the
//! concatenation of the 9-, 12-, 18- and 27-bin histograms.

use super::channels::{ChannelId, ChannelSet, Rect, HOG_BIN_COUNTS, HOG_EPS};

/// Patches per window.
pub const N_PATCHES: usize = 21;
/// Features per patch.
pub const PER_PATCH: usize = 196;
/// Size of the pool.
pub const N_FEATURES: usize = N_PATCHES * PER_PATCH;

/// Which statistic of which channel a feature is.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Stat {
    /// Patch mean of the channel.
    Mean,
    /// Patch standard deviation of the channel.
    Std,
    /// HOG bin: patch sum of the bin channel over the patch sum of gradient magnitude.
    HogFraction,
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
    /// If `f >= N_FEATURES` (programmer error: model files are validated on load).
    pub fn decode(f: usize) -> FeatureSpec {
        assert!(f < N_FEATURES, "feature index {f} out of range");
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
        let norm = if spec.stat == Stat::HogFraction {
            set.index_of(ChannelId::GradMag)?
        } else {
            0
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

/// All 4116 features of window `w` from a set holding every channel.
///
/// # Panics
/// If a channel is missing from `set`.
pub fn all_features(set: &ChannelSet, w: Rect, out: &mut [f32]) {
    assert_eq!(out.len(), N_FEATURES);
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
