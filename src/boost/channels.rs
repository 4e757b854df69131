//! Per-frame channel images and their integral images (paper 001, section III).
//!
//! Every feature of the pool is a patch statistic of one *channel*:
//! - **grey**: the intensity image (mean and standard deviation per patch);
//! - **Gabor**: the magnitude of one of 8 × 8 complex Gabor responses (mean and std);
//! - **HOG**: gradient magnitude hard-binned by unsigned orientation, at 9, 12, 18 and 27 bins
//!   (66 bins), normalised per patch by the patch's total gradient magnitude.
//!
//! Channels are computed once per frame (or per pyramid level for the low Gabor frequencies),
//! never per window, and each is turned into a summed-area table (and a table of squares where
//! a std is needed) so any patch statistic costs O(1). [`ChannelSet::compute`] builds only the
//! channels a model's selected features need.
//!
//! # Gabor bank
//! The filters are defined in the frequency domain: a complex Gabor function (Gaussian envelope
//! times a complex carrier) has as Fourier transform a Gaussian centred on its carrier
//! frequency, so `G(u, v) = exp(-(u'-f)²/(2σ_r²) - v'²/(2σ_t²))` with `(u', v')` the frequency
//! rotated by the orientation. Filtering is one pointwise product with the frame's spectrum
//! and one inverse FFT (rustfft); the magnitude of the complex (one-sided, hence analytic)
//! response is the channel. Scales are dyadic in half-octaves, `f_k = 0.25 · 2^(-k/2)`
//! cycles/pixel for `k = 0..8` (wavelengths 4 to 45 px), orientations `o·π/8`. Bandwidths make
//! neighbouring filters cross at half peak: `σ_r = 0.1497 f` (half-octave radial spacing) and
//! `σ_t = 0.169 f` (π/8 angular spacing), as in the Manjunath–Ma bank design.
//!
//! Scale `k` is computed on pyramid level `l = k / 2` (the frame 2×2-box-averaged `l` times),
//! where its frequency is `f_k · 2^l ≤ 0.25` cycles/pixel: the FFT work drops from 64 full-size
//! transforms to about 21 full-size equivalents, with the response band-limited well below the
//! level's Nyquist rate. Boundaries are circular (the FFT's); the oracle test uses the same
//! definition.
//!
//! # HOG bin counts: 9 + 12 + 18 + 27 = 66
//! Nine unsigned bins (20°) is the Dalal–Triggs optimum; 18 (10°) and 27 (6.7°) refine it by 2
//! and 3 so the finer histograms split the standard bins exactly, which lets boosting pick the
//! resolution per patch: cartons and cylinders have long straight edges whose orientation is
//! sharp. Twelve (15°) fills the step between 9 and 18 and is the only count with the others
//! that makes the paper's total of 66.

use rustfft::num_complex::Complex;
use rustfft::FftPlanner;

use super::depth_channels::{depth_maps, DepthMaps, DepthSource, DEPTH_HOG_BINS, NORMAL_BINS};
use crate::raster::Gray;

/// Number of Gabor scales.
pub const GABOR_SCALES: usize = 8;
/// Number of Gabor orientations.
pub const GABOR_ORIENTATIONS: usize = 8;
/// HOG bin counts; they sum to [`HOG_TOTAL_BINS`].
pub const HOG_BIN_COUNTS: [usize; 4] = [9, 12, 18, 27];
/// Total HOG bins per patch.
pub const HOG_TOTAL_BINS: usize = 66;
/// Regulariser of the HOG normalisation, in grey levels per pixel: a patch's bin value is
/// `S_b / (S_mag + HOG_EPS · n)`, so flat, noise-only patches do not get full-scale histograms.
pub const HOG_EPS: f64 = 1.0;

/// Highest Gabor frequency, cycles per pixel (wavelength 4 px).
pub const GABOR_F0: f32 = 0.25;

/// One channel image of the pool.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum ChannelId {
    /// Intensity.
    Grey,
    /// Gabor magnitude at `scale` (0 = finest) and `orientation`.
    Gabor {
        /// 0..8.
        scale: u8,
        /// 0..8.
        orientation: u8,
    },
    /// Gradient magnitude falling into bin `bin` of the `set`-th bin count of
    /// [`HOG_BIN_COUNTS`].
    Hog {
        /// 0..4.
        set: u8,
        /// 0..HOG_BIN_COUNTS[set].
        bin: u8,
    },
    /// Total gradient magnitude (the HOG normaliser).
    GradMag,
    /// Pixels with a surface normal (`pool-v2`; [`super::depth_channels`]): the normaliser
    /// of the normal, height and depth channels.
    DepthValid,
    /// Surface normals falling into bin `bin` (0..[`NORMAL_BINS`]).
    Normal {
        /// 0..9.
        bin: u8,
    },
    /// Depth slope falling into orientation bin `bin` (0..[`DEPTH_HOG_BINS`]).
    DepthHog {
        /// 0..9.
        bin: u8,
    },
    /// Total depth slope (the depth HOG's normaliser).
    DepthSlope,
    /// Height above the support plane, metres.
    Height,
    /// Depth, metres.
    DepthZ,
}

impl ChannelId {
    /// Pyramid level the channel lives on (`0` = full resolution).
    pub fn level(&self) -> u32 {
        match self {
            ChannelId::Gabor { scale, .. } => *scale as u32 / 2,
            _ => 0,
        }
    }

    /// Whether features of this channel need the table of squares (for a std).
    pub fn needs_squares(&self) -> bool {
        matches!(
            self,
            ChannelId::Grey | ChannelId::Gabor { .. } | ChannelId::Height
        )
    }

    /// Whether the channel is computed from depth (`pool-v2`).
    pub fn is_depth(&self) -> bool {
        matches!(
            self,
            ChannelId::DepthValid
                | ChannelId::Normal { .. }
                | ChannelId::DepthHog { .. }
                | ChannelId::DepthSlope
                | ChannelId::Height
                | ChannelId::DepthZ
        )
    }

    /// Every depth channel of `pool-v2`, in a fixed order.
    pub fn all_depth() -> Vec<ChannelId> {
        let mut v = vec![ChannelId::DepthValid];
        v.extend((0..NORMAL_BINS as u8).map(|bin| ChannelId::Normal { bin }));
        v.extend((0..DEPTH_HOG_BINS as u8).map(|bin| ChannelId::DepthHog { bin }));
        v.extend([ChannelId::DepthSlope, ChannelId::Height, ChannelId::DepthZ]);
        v
    }

    /// Every channel of the pool, in a fixed order.
    pub fn all() -> Vec<ChannelId> {
        let mut v = vec![ChannelId::Grey];
        for s in 0..GABOR_SCALES as u8 {
            for o in 0..GABOR_ORIENTATIONS as u8 {
                v.push(ChannelId::Gabor {
                    scale: s,
                    orientation: o,
                });
            }
        }
        for (set, &n) in HOG_BIN_COUNTS.iter().enumerate() {
            for b in 0..n as u8 {
                v.push(ChannelId::Hog {
                    set: set as u8,
                    bin: b,
                });
            }
        }
        v.push(ChannelId::GradMag);
        v
    }
}

/// A summed-area table of `(w + 1) × (h + 1)` f64 entries, row 0 and column 0 zero.
///
/// Written here rather than using `raster::integral` because the feature hot path reads the
/// sum and the square sum of the same corner together; keeping our own table lets the two be
/// built in one pass and keeps this module independent of the raster helper's layout.
#[derive(Clone, Debug)]
pub struct SumTable {
    /// Columns of the source.
    pub width: usize,
    /// Rows of the source.
    pub height: usize,
    data: Vec<f64>,
}

impl SumTable {
    /// The table of `values` (`width × height`, row-major), optionally squared first.
    pub fn new(width: usize, height: usize, values: &[f32], square: bool) -> SumTable {
        assert_eq!(values.len(), width * height, "SumTable source size");
        let w1 = width + 1;
        let mut data = vec![0.0f64; w1 * (height + 1)];
        for y in 0..height {
            let mut row = 0.0f64;
            let src = &values[y * width..(y + 1) * width];
            let (prev, cur) = data.split_at_mut((y + 1) * w1);
            let prev = &prev[y * w1..];
            for x in 0..width {
                let v = src[x] as f64;
                row += if square { v * v } else { v };
                cur[x + 1] = prev[x + 1] + row;
            }
        }
        SumTable {
            width,
            height,
            data,
        }
    }

    /// Sum over `[x0, x1) × [y0, y1)`.
    ///
    /// # Panics
    /// If `x1 > width` or `y1 > height` (debug builds check `x0 ≤ x1`, `y0 ≤ y1`).
    #[inline]
    pub fn sum(&self, x0: usize, y0: usize, x1: usize, y1: usize) -> f64 {
        debug_assert!(x0 <= x1 && y0 <= y1 && x1 <= self.width && y1 <= self.height);
        let w1 = self.width + 1;
        self.data[y1 * w1 + x1] - self.data[y0 * w1 + x1] - self.data[y1 * w1 + x0]
            + self.data[y0 * w1 + x0]
    }
}

/// A channel image with its tables.
#[derive(Clone, Debug)]
pub struct ChannelTables {
    /// Which channel.
    pub id: ChannelId,
    /// Σ v.
    pub sum: SumTable,
    /// Σ v², when the channel's features need a std.
    pub sq: Option<SumTable>,
    /// Where the tables' pixel (0, 0) lies on the channel's pyramid level: `(0, 0)` for a
    /// whole frame, the crop's corner for [`ChannelSet::compute_within`]. Rectangles are
    /// given in the level's pixels and shifted here.
    pub origin: (usize, usize),
}

/// A pixel rectangle `[x0, x1) × [y0, y1)` at full resolution.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Rect {
    /// Left, inclusive.
    pub x0: usize,
    /// Top, inclusive.
    pub y0: usize,
    /// Right, exclusive.
    pub x1: usize,
    /// Bottom, exclusive.
    pub y1: usize,
}

impl Rect {
    /// Pixels in the rectangle.
    pub fn area(&self) -> usize {
        (self.x1 - self.x0) * (self.y1 - self.y0)
    }

    /// The rectangle on pyramid level `l` of a level whose size is `lw × lh`: corners divided
    /// by `2^l` (outward), at least one pixel, inside the level.
    pub fn at_level(&self, l: u32, lw: usize, lh: usize) -> Rect {
        if l == 0 {
            return *self;
        }
        let s = 1usize << l;
        let map = |a: usize, b: usize, n: usize| {
            let a0 = (a / s).min(n.saturating_sub(1));
            let b0 = b.div_ceil(s).min(n).max(a0 + 1);
            (a0, b0)
        };
        let (x0, x1) = map(self.x0, self.x1, lw);
        let (y0, y1) = map(self.y0, self.y1, lh);
        Rect { x0, y0, x1, y1 }
    }
}

impl ChannelTables {
    /// Rectangle `r` (level pixels) in the tables' own pixels; `r` must lie in the part the
    /// tables cover.
    #[inline]
    pub fn local(&self, r: Rect) -> Rect {
        let (ox, oy) = self.origin;
        Rect {
            x0: r.x0 - ox,
            y0: r.y0 - oy,
            x1: r.x1 - ox,
            y1: r.y1 - oy,
        }
    }

    /// Σ v over `r` (level pixels).
    #[inline]
    pub fn sum_over(&self, r: Rect) -> f64 {
        let r = self.local(r);
        self.sum.sum(r.x0, r.y0, r.x1, r.y1)
    }

    /// Mean and standard deviation (population) of the channel over `r` (level coordinates).
    #[inline]
    pub fn mean_std(&self, r: Rect) -> (f64, f64) {
        let r = self.local(r);
        let n = r.area() as f64;
        let s = self.sum.sum(r.x0, r.y0, r.x1, r.y1);
        let mean = s / n;
        let std = match &self.sq {
            Some(q) => {
                let q = q.sum(r.x0, r.y0, r.x1, r.y1);
                (q / n - mean * mean).max(0.0).sqrt()
            }
            None => 0.0,
        };
        (mean, std)
    }
}

/// The frame's channels needed by a model, with their tables.
#[derive(Clone, Debug)]
pub struct ChannelSet {
    /// Full-resolution width.
    pub width: usize,
    /// Full-resolution height.
    pub height: usize,
    /// Tables, sorted by id.
    pub tables: Vec<ChannelTables>,
    /// Sizes of pyramid levels `0..`.
    pub level_sizes: Vec<(usize, usize)>,
    /// Time spent building the summed-area tables, ms (part of the compute time).
    pub integrals_ms: f64,
    /// The full-resolution windows the tables can score: the whole frame, or the part given
    /// to [`ChannelSet::compute_within`].
    pub covers: Rect,
    /// Focal length along x of the depth channels' camera, pixels (0 without depth): the
    /// relative-depth features measure a window's width in metres with it.
    pub fx: f32,
}

/// A float raster used internally (one pyramid level or one channel).
#[derive(Clone, Debug, PartialEq)]
pub struct Plane2 {
    /// Columns.
    pub width: usize,
    /// Rows.
    pub height: usize,
    /// Row-major values.
    pub data: Vec<f32>,
}

/// 2×2 box average (floor of the size, at least 1×1).
pub fn downsample(p: &Plane2) -> Plane2 {
    let w = (p.width / 2).max(1);
    let h = (p.height / 2).max(1);
    let mut data = vec![0.0f32; w * h];
    for y in 0..h {
        for x in 0..w {
            let xs = [(2 * x).min(p.width - 1), (2 * x + 1).min(p.width - 1)];
            let ys = [(2 * y).min(p.height - 1), (2 * y + 1).min(p.height - 1)];
            let mut s = 0.0;
            for &yy in &ys {
                for &xx in &xs {
                    s += p.data[yy * p.width + xx];
                }
            }
            data[y * w + x] = 0.25 * s;
        }
    }
    Plane2 {
        width: w,
        height: h,
        data,
    }
}

/// Signed frequency of DFT index `i` of an `n`-point transform, cycles per sample.
#[inline]
fn freq(i: usize, n: usize) -> f32 {
    if i <= n / 2 {
        i as f32 / n as f32
    } else {
        (i as f32 - n as f32) / n as f32
    }
}

/// Gabor frequency response of scale `k`, orientation `o` at frequency `(u, v)` in cycles per
/// pixel of the level the scale is computed on.
pub fn gabor_response(k: usize, o: usize, u: f32, v: f32) -> f32 {
    let f = GABOR_F0 * 2f32.powf(-((k % 2) as f32) / 2.0);
    let th = o as f32 * std::f32::consts::PI / GABOR_ORIENTATIONS as f32;
    let (s, c) = th.sin_cos();
    let ur = u * c + v * s;
    let vr = -u * s + v * c;
    let sr = 0.1497 * f;
    let st = 0.169 * f;
    let e = -(ur - f) * (ur - f) / (2.0 * sr * sr) - vr * vr / (2.0 * st * st);
    // Most of the frequency plane lies far out on the Gaussian's tails: below e^-40 (4e-18,
    // under f32's resolution of any sum it joins) the response is 0, and the `exp` (most of
    // this function's time) is skipped.
    if e < -40.0 {
        0.0
    } else {
        e.exp()
    }
}

/// In-place 2-D FFT of a `w × h` row-major complex buffer (rows, then columns via transpose).
fn fft2(
    planner: &mut FftPlanner<f32>,
    buf: &mut [Complex<f32>],
    w: usize,
    h: usize,
    inverse: bool,
) {
    let (fr, fc) = if inverse {
        (planner.plan_fft_inverse(w), planner.plan_fft_inverse(h))
    } else {
        (planner.plan_fft_forward(w), planner.plan_fft_forward(h))
    };
    fr.process(buf);
    let mut t = vec![Complex::new(0.0f32, 0.0); w * h];
    for y in 0..h {
        for x in 0..w {
            t[x * h + y] = buf[y * w + x];
        }
    }
    fc.process(&mut t);
    for x in 0..w {
        for y in 0..h {
            buf[y * w + x] = t[x * h + y];
        }
    }
}

/// Spectrum of a level image.
fn spectrum(planner: &mut FftPlanner<f32>, p: &Plane2) -> Vec<Complex<f32>> {
    let mut buf: Vec<Complex<f32>> = p.data.iter().map(|&v| Complex::new(v, 0.0)).collect();
    fft2(planner, &mut buf, p.width, p.height, false);
    buf
}

/// Gabor magnitude of one filter given the level's spectrum.
fn gabor_from_spectrum(
    planner: &mut FftPlanner<f32>,
    spec: &[Complex<f32>],
    w: usize,
    h: usize,
    k: usize,
    o: usize,
) -> Vec<f32> {
    let mut buf = vec![Complex::new(0.0f32, 0.0); w * h];
    for y in 0..h {
        let v = freq(y, h);
        for x in 0..w {
            let g = gabor_response(k, o, freq(x, w), v);
            buf[y * w + x] = spec[y * w + x] * g;
        }
    }
    fft2(planner, &mut buf, w, h, true);
    let norm = 1.0 / (w * h) as f32;
    buf.iter().map(|c| c.norm() * norm).collect()
}

/// Pyramid levels `0..=max_level` of the grey image.
pub fn pyramid(gray: &Gray, max_level: u32) -> Vec<Plane2> {
    let mut v = vec![Plane2 {
        width: gray.width,
        height: gray.height,
        data: gray.data.clone(),
    }];
    for _ in 0..max_level {
        let next = downsample(v.last().expect("non-empty"));
        v.push(next);
    }
    v
}

/// Gradient magnitude and unsigned orientation in `[0, π)` by central differences (one-sided
/// at the border).
pub fn gradients(gray: &Gray) -> (Vec<f32>, Vec<f32>) {
    let (w, h) = (gray.width, gray.height);
    let mut mag = vec![0.0f32; w * h];
    let mut ang = vec![0.0f32; w * h];
    for y in 0..h {
        let ym = y.saturating_sub(1);
        let yp = (y + 1).min(h - 1);
        for x in 0..w {
            let xm = x.saturating_sub(1);
            let xp = (x + 1).min(w - 1);
            let gx = gray.data[y * w + xp] - gray.data[y * w + xm];
            let gy = gray.data[yp * w + x] - gray.data[ym * w + x];
            let m = (gx * gx + gy * gy).sqrt();
            let mut a = gy.atan2(gx);
            if a < 0.0 {
                a += std::f32::consts::PI;
            }
            if a >= std::f32::consts::PI {
                a -= std::f32::consts::PI;
            }
            mag[y * w + x] = m;
            ang[y * w + x] = a;
        }
    }
    (mag, ang)
}

/// Bin of an unsigned angle in `[0, π)` among `n` bins.
#[inline]
pub fn hog_bin(a: f32, n: usize) -> usize {
    ((a / std::f32::consts::PI * n as f32) as usize).min(n - 1)
}

/// Margin, in a level's pixels, around the part of a pyramid level that a Gabor channel is
/// computed on for [`ChannelSet::compute_within`]: three times the widest spatial σ of the
/// filter bank, where its envelope has fallen to about 1 %. The widest is the lower
/// frequency f = [`GABOR_F0`]/√2, with σ = 1/(2π · 0.1497 · f) ≈ 6 px (see [`gabor_response`]).
pub const GABOR_MARGIN_PX: usize = 18;

/// Margin for grey and gradient channels: central differences read one pixel either side.
pub const LOCAL_MARGIN_PX: usize = 2;

/// The part of pyramid level `l` (size `lw × lh`) that holds the full-resolution rectangle
/// `r`, widened by `margin` level pixels, clipped to the level; with `fft`, widened further
/// to a length an FFT does fast.
fn level_crop(r: Rect, l: u32, (lw, lh): (usize, usize), margin: usize, fft: bool) -> Rect {
    let s = 1usize << l;
    let x0 = (r.x0 / s).min(lw.saturating_sub(1)).saturating_sub(margin);
    let y0 = (r.y0 / s).min(lh.saturating_sub(1)).saturating_sub(margin);
    let x1 = (r.x1.div_ceil(s) + margin).min(lw);
    let y1 = (r.y1.div_ceil(s) + margin).min(lh);
    let (x0, x1) = if fft {
        fft_friendly(x0, x1, lw)
    } else {
        (x0, x1)
    };
    let (y0, y1) = if fft {
        fft_friendly(y0, y1, lh)
    } else {
        (y0, y1)
    };
    Rect { x0, y0, x1, y1 }
}

/// Widen `[lo, hi)` inside `[0, n)` to a length whose prime factors are 2, 3 and 5 (an FFT
/// of a length with a large prime factor is many times slower). Unchanged when none fits.
pub fn fft_friendly(lo: usize, hi: usize, n: usize) -> (usize, usize) {
    let smooth = |mut k: usize| {
        for p in [2, 3, 5] {
            while k > 0 && k.is_multiple_of(p) {
                k /= p;
            }
        }
        k == 1
    };
    let Some(len) = (hi - lo..=n).find(|&k| smooth(k)) else {
        return (lo, hi);
    };
    let lo = lo.min(n - len);
    (lo, lo + len)
}

/// A pyramid level's part (level pixels), its pixels and their spectrum.
type LevelSpectrum = (Rect, Plane2, Vec<Complex<f32>>);

/// The part `r` of a plane.
fn crop_plane(p: &Plane2, r: Rect) -> Plane2 {
    let mut data = Vec::with_capacity((r.x1 - r.x0) * (r.y1 - r.y0));
    for y in r.y0..r.y1 {
        data.extend_from_slice(&p.data[y * p.width + r.x0..y * p.width + r.x1]);
    }
    Plane2 {
        width: r.x1 - r.x0,
        height: r.y1 - r.y0,
        data,
    }
}

impl ChannelSet {
    /// Compute the channels `ids` of `gray` and their tables. Duplicates are ignored; the
    /// gradient-magnitude normaliser is added when any HOG channel is requested.
    pub fn compute(gray: &Gray, ids: &[ChannelId]) -> ChannelSet {
        ChannelSet::compute_within(gray, ids, None)
    }

    /// As [`ChannelSet::compute`], but when `within` is given, for windows inside it only
    /// (full-resolution pixels): each channel is computed on that part of its pyramid level,
    /// widened by the filter's support ([`crop_margin`]). The pyramid itself is the whole
    /// frame's, so levels line up exactly. Inside the part, grey and gradient channels are
    /// exact; a Gabor response differs from the whole frame's only by what its filter's tail
    /// reaches beyond the margin (the FFT convolution wraps around the crop, as it wraps
    /// around the frame), and the region search uses this to skip most of the frame.
    pub fn compute_within(gray: &Gray, ids: &[ChannelId], within: Option<Rect>) -> ChannelSet {
        ChannelSet::compute_full(gray, None, ids, within)
    }

    /// As [`ChannelSet::compute_within`], with the depth channels of `pool-v2` computed from
    /// `depth` (on the whole frame, then cropped like the others: exact in a region search).
    /// Without depth, every depth channel is zero: no pixel has a normal, so the depth
    /// features of every window take their no-depth values.
    pub fn compute_full(
        gray: &Gray,
        depth: Option<&DepthSource>,
        ids: &[ChannelId],
        within: Option<Rect>,
    ) -> ChannelSet {
        let mut ids: Vec<ChannelId> = ids.to_vec();
        if ids.iter().any(|c| matches!(c, ChannelId::Hog { .. })) {
            ids.push(ChannelId::GradMag);
        }
        if ids.iter().any(|c| matches!(c, ChannelId::DepthHog { .. })) {
            ids.push(ChannelId::DepthSlope);
        }
        if ids.iter().any(|c| {
            matches!(
                c,
                ChannelId::Normal { .. } | ChannelId::Height | ChannelId::DepthZ
            )
        }) {
            ids.push(ChannelId::DepthValid);
        }
        let maps: Option<DepthMaps> = ids.iter().any(|c| c.is_depth()).then(|| match depth {
            Some(src) if src.depth.width == gray.width && src.depth.height == gray.height => {
                depth_maps(src)
            }
            _ => DepthMaps::empty(gray.width, gray.height),
        });
        let fx = depth.map_or(0.0, |d| d.camera.fx);
        ids.sort();
        ids.dedup();
        let (w, h) = (gray.width, gray.height);
        let covers = within.unwrap_or(Rect {
            x0: 0,
            y0: 0,
            x1: w,
            y1: h,
        });
        let max_level = ids.iter().map(|c| c.level()).max().unwrap_or(0);
        let pyr = pyramid(gray, max_level);
        let level_sizes: Vec<(usize, usize)> = pyr.iter().map(|p| (p.width, p.height)).collect();
        // The part of each level a channel is computed on (level pixels): Gabor channels with
        // their filter's margin, FFT-friendly; grey and gradients with one pixel to spare.
        let crop = |l: usize, margin: usize, fft: bool| match within {
            None => Rect {
                x0: 0,
                y0: 0,
                x1: level_sizes[l].0,
                y1: level_sizes[l].1,
            },
            Some(r) => level_crop(r, l as u32, level_sizes[l], margin, fft),
        };
        let local = crop(0, LOCAL_MARGIN_PX, false);
        let local_plane = crop_plane(&pyr[0], local);
        let mut planner = FftPlanner::<f32>::new();
        let mut spectra: Vec<Option<LevelSpectrum>> = vec![None; pyr.len()];
        let needs_grad = ids
            .iter()
            .any(|c| matches!(c, ChannelId::Hog { .. } | ChannelId::GradMag));
        let grads = needs_grad.then(|| {
            gradients(&Gray {
                width: local_plane.width,
                height: local_plane.height,
                data: local_plane.data.clone(),
            })
        });
        let mut tables = Vec::with_capacity(ids.len());
        let mut integrals_ms = 0.0;
        for id in ids {
            let (part, vals): (Rect, Vec<f32>) = match id {
                ChannelId::Grey => (local, local_plane.data.clone()),
                ChannelId::Gabor { scale, orientation } => {
                    let l = id.level() as usize;
                    if spectra[l].is_none() {
                        let c = crop(l, GABOR_MARGIN_PX, true);
                        let p = crop_plane(&pyr[l], c);
                        let spec = spectrum(&mut planner, &p);
                        spectra[l] = Some((c, p, spec));
                    }
                    let (c, p, spec) = spectra[l].as_ref().expect("just set");
                    let v = gabor_from_spectrum(
                        &mut planner,
                        spec,
                        p.width,
                        p.height,
                        scale as usize,
                        orientation as usize,
                    );
                    (*c, v)
                }
                ChannelId::Hog { set, bin } => {
                    let (mag, ang) = grads.as_ref().expect("computed when HOG requested");
                    let n = HOG_BIN_COUNTS[set as usize];
                    let v = mag
                        .iter()
                        .zip(ang)
                        .map(|(&m, &a)| {
                            if hog_bin(a, n) == bin as usize {
                                m
                            } else {
                                0.0
                            }
                        })
                        .collect();
                    (local, v)
                }
                ChannelId::GradMag => {
                    let (mag, _) = grads.as_ref().expect("computed when HOG requested");
                    (local, mag.clone())
                }
                depth_id => {
                    let m = maps
                        .as_ref()
                        .expect("computed when a depth channel is requested");
                    (local, depth_channel(m, depth_id, local))
                }
            };
            let (cw, ch) = (part.x1 - part.x0, part.y1 - part.y0);
            let ti = std::time::Instant::now();
            let sum = SumTable::new(cw, ch, &vals, false);
            let sq = id
                .needs_squares()
                .then(|| SumTable::new(cw, ch, &vals, true));
            integrals_ms += ti.elapsed().as_secs_f64() * 1e3;
            tables.push(ChannelTables {
                id,
                sum,
                sq,
                origin: (part.x0, part.y0),
            });
        }
        ChannelSet {
            width: w,
            height: h,
            tables,
            level_sizes,
            integrals_ms,
            covers,
            fx,
        }
    }

    /// The tables of channel `id`, if computed.
    pub fn get(&self, id: ChannelId) -> Option<&ChannelTables> {
        self.tables
            .binary_search_by(|t| t.id.cmp(&id))
            .ok()
            .map(|i| &self.tables[i])
    }

    /// Index of channel `id` in [`ChannelSet::tables`], if computed.
    pub fn index_of(&self, id: ChannelId) -> Option<usize> {
        self.tables.binary_search_by(|t| t.id.cmp(&id)).ok()
    }
}

/// The values of depth channel `id` on the part `r` of the frame (full resolution).
fn depth_channel(m: &DepthMaps, id: ChannelId, r: Rect) -> Vec<f32> {
    let mut v = Vec::with_capacity(r.area());
    for y in r.y0..r.y1 {
        for i in y * m.width + r.x0..y * m.width + r.x1 {
            v.push(match id {
                ChannelId::DepthValid => m.valid[i],
                ChannelId::Normal { bin } => (m.normal_bin[i] == bin) as u8 as f32,
                ChannelId::DepthHog { bin } => {
                    if m.slope_bin[i] == bin {
                        m.slope[i]
                    } else {
                        0.0
                    }
                }
                ChannelId::DepthSlope => m.slope[i],
                ChannelId::Height => m.height_m[i],
                ChannelId::DepthZ => m.z[i],
                _ => unreachable!("not a depth channel: {id:?}"),
            });
        }
    }
    v
}

/// The Gabor magnitude image of `(k, o)` on pyramid level `k / 2` of `gray`, computed as a
/// direct circular convolution with the spatial kernel obtained from the frequency response by
/// a naive inverse DFT. O(N²): an oracle for tests on tiny images only.
pub fn gabor_oracle(gray: &Gray, k: usize, o: usize) -> Plane2 {
    let pyr = pyramid(gray, (k / 2) as u32);
    let p = &pyr[k / 2];
    let (w, h) = (p.width, p.height);
    // Spatial kernel g[y][x] = (1/N) Σ_uv G(u,v) e^{+2πi(ux/w + vy/h)}.
    let n = (w * h) as f64;
    let mut kern = vec![(0.0f64, 0.0f64); w * h];
    for ky in 0..h {
        for kx in 0..w {
            let (mut re, mut im) = (0.0, 0.0);
            for vy in 0..h {
                for ux in 0..w {
                    let g = gabor_response(k, o, freq(ux, w), freq(vy, h)) as f64;
                    let ph = 2.0
                        * std::f64::consts::PI
                        * (ux as f64 * kx as f64 / w as f64 + vy as f64 * ky as f64 / h as f64);
                    re += g * ph.cos();
                    im += g * ph.sin();
                }
            }
            kern[ky * w + kx] = (re / n, im / n);
        }
    }
    let mut out = vec![0.0f32; w * h];
    for y in 0..h {
        for x in 0..w {
            let (mut re, mut im) = (0.0, 0.0);
            for sy in 0..h {
                for sx in 0..w {
                    let v = p.data[sy * w + sx] as f64;
                    let kk = kern[((y + h - sy) % h) * w + (x + w - sx) % w];
                    re += v * kk.0;
                    im += v * kk.1;
                }
            }
            out[y * w + x] = (re * re + im * im).sqrt() as f32;
        }
    }
    Plane2 {
        width: w,
        height: h,
        data: out,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn noise_gray(w: usize, h: usize, seed: u64) -> Gray {
        let mut s = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
        let data = (0..w * h)
            .map(|_| {
                s ^= s << 13;
                s ^= s >> 7;
                s ^= s << 17;
                (s % 256) as f32
            })
            .collect();
        Gray {
            width: w,
            height: h,
            data,
        }
    }

    /// A smooth scene with edges (blobs and a ramp) plus mild noise: Gabor responses with
    /// structure at every scale, unlike pure noise.
    fn scene_gray(w: usize, h: usize) -> Gray {
        let n = noise_gray(w, h, 5);
        let data = (0..w * h)
            .map(|i| {
                let (x, y) = ((i % w) as f32, (i / w) as f32);
                let blob = if ((x - 90.0).powi(2) + (y - 70.0).powi(2)).sqrt() < 25.0 {
                    120.0
                } else {
                    0.0
                };
                let bar = if (150.0..170.0).contains(&x) {
                    80.0
                } else {
                    0.0
                };
                0.3 * x + blob + bar + 0.1 * n.data[i]
            })
            .collect();
        Gray {
            width: w,
            height: h,
            data,
        }
    }

    #[test]
    fn channels_within_a_part_match_the_whole_frame_inside_it() {
        let g = scene_gray(240, 180);
        let ids = ChannelId::all();
        let full = ChannelSet::compute(&g, &ids);
        let within = Rect {
            x0: 50,
            y0: 40,
            x1: 150,
            y1: 120,
        };
        let part = ChannelSet::compute_within(&g, &ids, Some(within));
        assert_eq!(part.covers, within);
        let mut worst_gabor = 0.0f64;
        for (tf, tp) in full.tables.iter().zip(&part.tables) {
            assert_eq!(tf.id, tp.id);
            let l = tf.id.level();
            let (lw, lh) = full.level_sizes[l as usize];
            // At full resolution the part is smaller than the frame (deeper levels of this
            // small frame are all margin).
            if l == 0 {
                assert!(
                    tp.sum.width < lw && tp.sum.height < lh,
                    "{:?} not cropped",
                    tf.id
                );
            }
            let scale = tf.sum_over(Rect {
                x0: 0,
                y0: 0,
                x1: lw,
                y1: lh,
            }) / (lw * lh) as f64;
            for (x0, y0, x1, y1) in [(50, 40, 150, 120), (60, 50, 90, 80), (120, 90, 150, 120)] {
                let r = Rect { x0, y0, x1, y1 }.at_level(l, lw, lh);
                let (mf, sf) = tf.mean_std(r);
                let (mp, sp) = tp.mean_std(r);
                match tf.id {
                    ChannelId::Gabor { .. } => {
                        let d = ((mf - mp).abs()).max((sf - sp).abs()) / scale.max(1e-9);
                        worst_gabor = worst_gabor.max(d);
                    }
                    _ => {
                        let tol = 1e-9 * (1.0 + mf.abs());
                        assert!((mf - mp).abs() < tol, "{:?} mean {mf} vs {mp}", tf.id);
                        assert!((sf - sp).abs() < 1e-6 * (1.0 + sf), "{:?} std", tf.id);
                    }
                }
            }
        }
        // What remains is the filters' tails beyond the margin, and the crop's wrap-around
        // instead of the frame's.
        eprintln!("largest Gabor difference: {worst_gabor:.5} of the channel's mean");
        assert!(
            worst_gabor < 0.02,
            "Gabor part differs by {worst_gabor} of its mean"
        );
    }

    #[test]
    fn fft_friendly_lengths_hold_the_interval_and_have_small_factors() {
        for n in [1usize, 7, 97, 160, 480, 641] {
            for lo in (0..n).step_by(7) {
                for hi in (lo + 1..=n).step_by(5) {
                    let (a, b) = fft_friendly(lo, hi, n);
                    assert!(
                        a <= lo && hi <= b && b <= n,
                        "{lo}..{hi} in {n} -> {a}..{b}"
                    );
                    let mut k = b - a;
                    for p in [2, 3, 5] {
                        while k.is_multiple_of(p) {
                            k /= p;
                        }
                    }
                    // A 2-3-5 length unless none fits between hi - lo and n.
                    let fits = (hi - lo..=n).any(|m| {
                        let mut m = m;
                        for p in [2, 3, 5] {
                            while m.is_multiple_of(p) {
                                m /= p;
                            }
                        }
                        m == 1
                    });
                    assert!(k == 1 || !fits, "{lo}..{hi} in {n} -> {a}..{b}");
                }
            }
        }
    }

    #[test]
    fn pool_has_196_channelled_features_per_patch() {
        let all = ChannelId::all();
        let gabor = all
            .iter()
            .filter(|c| matches!(c, ChannelId::Gabor { .. }))
            .count();
        let hog = all
            .iter()
            .filter(|c| matches!(c, ChannelId::Hog { .. }))
            .count();
        assert_eq!(gabor, 64);
        assert_eq!(hog, HOG_TOTAL_BINS);
        assert_eq!(HOG_BIN_COUNTS.iter().sum::<usize>(), HOG_TOTAL_BINS);
        // grey (mean, std) + Gabor (mean, std) + HOG bins.
        assert_eq!(2 + 2 * gabor + hog, 196);
    }

    #[test]
    fn sum_table_matches_direct_sums() {
        let g = noise_gray(13, 9, 3);
        let t = SumTable::new(13, 9, &g.data, false);
        let q = SumTable::new(13, 9, &g.data, true);
        for (x0, y0, x1, y1) in [(0, 0, 13, 9), (2, 3, 7, 8), (5, 5, 6, 6), (4, 2, 4, 7)] {
            let mut s = 0.0f64;
            let mut s2 = 0.0f64;
            for y in y0..y1 {
                for x in x0..x1 {
                    let v = g.at(x, y) as f64;
                    s += v;
                    s2 += v * v;
                }
            }
            assert!((t.sum(x0, y0, x1, y1) - s).abs() < 1e-6);
            assert!((q.sum(x0, y0, x1, y1) - s2).abs() < 1e-3);
        }
    }

    #[test]
    fn gabor_fft_matches_direct_convolution_oracle() {
        // Sizes that are not powers of two, every scale's level, two orientations each.
        let g = noise_gray(48, 40, 7);
        let ids: Vec<ChannelId> = (0..GABOR_SCALES as u8)
            .flat_map(|s| {
                [s % 8, (s * 3 + 1) % 8].map(|o| ChannelId::Gabor {
                    scale: s,
                    orientation: o,
                })
            })
            .collect();
        let set = ChannelSet::compute(&g, &ids);
        for id in ids {
            let ChannelId::Gabor { scale, orientation } = id else {
                unreachable!()
            };
            let oracle = gabor_oracle(&g, scale as usize, orientation as usize);
            let t = set.get(id).unwrap();
            assert_eq!((t.sum.width, t.sum.height), (oracle.width, oracle.height));
            let peak = oracle.data.iter().cloned().fold(0.0f32, f32::max);
            assert!(peak > 0.01, "filter {id:?} responds to noise");
            for y in 0..oracle.height {
                for x in 0..oracle.width {
                    let fast = t.sum.sum(x, y, x + 1, y + 1) as f32;
                    let o = oracle.data[y * oracle.width + x];
                    assert!(
                        (fast - o).abs() <= 1e-3 * peak + 1e-3,
                        "{id:?} at ({x},{y}): fft {fast} vs direct {o}"
                    );
                }
            }
        }
    }

    #[test]
    fn gabor_selects_orientation_of_a_grating() {
        // A vertical grating (intensity varies along x) at the finest filter's frequency.
        let (w, h) = (64, 64);
        let data = (0..w * h)
            .map(|i| {
                let x = (i % w) as f32;
                128.0 + 100.0 * (2.0 * std::f32::consts::PI * GABOR_F0 * x).cos()
            })
            .collect();
        let g = Gray {
            width: w,
            height: h,
            data,
        };
        let ids: Vec<ChannelId> = (0..8)
            .map(|o| ChannelId::Gabor {
                scale: 0,
                orientation: o,
            })
            .collect();
        let set = ChannelSet::compute(&g, &ids);
        let means: Vec<f64> = ids
            .iter()
            .map(|&id| set.get(id).unwrap().sum.sum(0, 0, w, h))
            .collect();
        let best = (0..8)
            .max_by(|&a, &b| means[a].total_cmp(&means[b]))
            .unwrap();
        assert_eq!(
            best, 0,
            "orientation 0 tunes to frequencies along x: {means:?}"
        );
        assert!(means[0] > 20.0 * means[4]);
    }

    #[test]
    fn hog_channels_partition_gradient_magnitude() {
        let g = noise_gray(17, 11, 5);
        let ids: Vec<ChannelId> = ChannelId::all()
            .into_iter()
            .filter(|c| matches!(c, ChannelId::Hog { .. }))
            .collect();
        let set = ChannelSet::compute(&g, &ids);
        let total = set.get(ChannelId::GradMag).unwrap().sum.sum(0, 0, 17, 11);
        assert!(total > 0.0);
        for (s, &n) in HOG_BIN_COUNTS.iter().enumerate() {
            let sum: f64 = (0..n)
                .map(|b| {
                    set.get(ChannelId::Hog {
                        set: s as u8,
                        bin: b as u8,
                    })
                    .unwrap()
                    .sum
                    .sum(0, 0, 17, 11)
                })
                .sum();
            assert!((sum - total).abs() < 1e-6 * total, "set {s}");
        }
    }

    #[test]
    fn rect_at_level_is_inside_and_nonempty() {
        let r = Rect {
            x0: 13,
            y0: 7,
            x1: 15,
            y1: 8,
        };
        let l = r.at_level(3, 5, 4);
        assert!(l.x0 < l.x1 && l.x1 <= 5 && l.y0 < l.y1 && l.y1 <= 4);
        assert_eq!(r.at_level(0, 100, 100), r);
    }
}
