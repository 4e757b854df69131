//! Scene geometry of one frame, the depth-first stage: the organised point cloud, surface
//! normals from integral images, the support surfaces ([`support`]) and the object segments
//! above them ([`segments`]). [`SceneGeometry::analyse`] runs them in order. No I/O.
//!
//! Normals follow the AVERAGE_3D_GRADIENT mode of PCL's integral-image normal estimation
//! (Holzer et al., "Adaptive neighborhood selection for real-time surface normal estimation
//! from organized point cloud data using integral images", IROS 2012): the horizontal and
//! vertical 3D gradients are differences of mean points over boxes either side of the pixel,
//! each mean an O(1) lookup in integral images, and the normal is their cross product. The
//! tests check it against a brute-force PCA of the neighbourhood. On strongly curved surfaces
//! near a silhouette (within the 11-pixel support) the means lean toward the steep side: the
//! tests compare the inner half of a small sphere only.

pub mod box3d;
pub mod footprint;
pub mod gaps;
pub mod grouping;
pub mod plane;
pub mod segments;
pub mod shape;
pub mod support;

use std::time::Instant;

pub use segments::{Segment, SegmentKind, SegmentParams};
pub use support::{SupportParams, SupportPlane};

use crate::geometry::Camera;
use crate::geometry::Plane;
use crate::raster::{Depth, Gray};

/// Settings of the whole stage.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SceneParams {
    /// Support surfaces.
    pub support: SupportParams,
    /// Object segments (pixel sizes in them are at the analysis resolution).
    pub segments: SegmentParams,
    /// Analyse every `downsample`-th pixel in x and y (1 = full resolution); masks and boxes
    /// are mapped back to full resolution, each analysed pixel covering a `downsample²` block
    /// (sampled at its top-left pixel, [`subsample`]).
    /// 0 (the default) chooses it from the focal length, [`grid_step`]: so that a metre at a
    /// metre covers about the same number of analysed pixels whatever camera took the frame.
    pub downsample: usize,
    /// Short gaps in the depth filled before segmenting ([`gaps::fill_gaps`], pixels at the
    /// analysis resolution), and in the shape descriptor's grid
    /// ([`shape::describe`], through [`SceneGeometry::gaps`]).
    pub gaps: gaps::GapFill,
}

/// Focal length, pixels, at which the scene stage and the shape descriptor look at a frame:
/// half that of the Kinect frames the shipped models were built on (525 px at 640×480), so
/// that a metre at a metre spans about 262 analysed pixels whatever the lens and resolution.
pub const ANALYSIS_FX: f32 = 262.5;

/// The pixel step that brings a camera's focal length nearest to [`ANALYSIS_FX`]
/// (`round(f / 262.5)`, at least 1, with `f` the mean of fx and fy): 2 for a Kinect at
/// 640×480 (fx 525, what the shipped models were built on), 1 at 320×240 or for a wide lens
/// of fx 260–390, 4 for fx 1050 (a 1280-pixel Kinect frame, or a narrow lens).
///
/// Every pixel setting of the stage (normals' boxes, the crease test's offset, RANSAC's
/// sampling, the gap length) is stated at the analysis resolution, so with a step that
/// follows the focal length it covers about the same metres at any sensor resolution *and*
/// with any lens. Until session 14 the step followed the frame's width (⌊width / 320⌋): a
/// wider lens with the same pixels per object was then analysed at a coarser step, and an
/// object's descriptor changed with the lens (issue 26; `eval --test-canvas 2`,
/// `docs/accuracy.md`). Resampling a frame together with its intrinsics gives the same step
/// either way (320, 640, 1280 pixels: 1, 2, 4).
pub fn grid_step(camera: &Camera) -> usize {
    let f = 0.5 * (camera.fx + camera.fy);
    if !f.is_finite() || f <= 0.0 {
        return 1;
    }
    // At most 64: a 5000-pixel focal length is analysed at about 262 px, not finer.
    ((f / ANALYSIS_FX).round() as usize).clamp(1, 64)
}

impl Default for SceneParams {
    /// About [`ANALYSIS_FX`] ([`grid_step`]): half resolution for a VGA Kinect frame, four
    /// times less work, boxes to 2 pixels.
    /// The normals' boxes (3 × 3) and the crease test's offset (2) are set for it, covering
    /// about what 5 × 5 boxes and ±3 pixels cover at full resolution.
    fn default() -> Self {
        let mut segments = SegmentParams::default();
        segments.normals.radius_px = 1;
        segments.normals.min_valid = 3;
        segments.crease_step_px = 2;
        SceneParams {
            support: SupportParams {
                step: 2,
                ransac: plane::RansacParams {
                    step: 2,
                    ..Default::default()
                },
                ..Default::default()
            },
            segments,
            downsample: 0,
            gaps: gaps::GapFill::DEFAULT,
        }
    }
}

/// Every `k`-th depth pixel in x and y (the even ones for `k = 2`), and the camera that
/// sees them: pixel `(u, v)` of the result is pixel `(k u, k v)` of the input, the top-left
/// pixel of its `k × k` block, so boxes mapped back ([`upscale`]) lean `(k − 1) / 2` pixels
/// toward the bottom right of it (half a pixel for a Kinect frame). Sampling each block's
/// centre pixel instead was measured in session 14 and not kept: shape models 5-fold 0.730
/// against 0.756, leaving a subset out 0.164 against 0.202 (`docs/accuracy.md`).
fn subsample(depth: &Depth, camera: &Camera, k: usize) -> (Depth, Camera) {
    let (w, h) = (depth.width.div_ceil(k), depth.height.div_ceil(k));
    let mut data = Vec::with_capacity(w * h);
    for y in 0..h {
        for x in 0..w {
            data.push(depth.at(x * k, y * k));
        }
    }
    let kf = k as f32;
    let cam = Camera {
        fx: camera.fx / kf,
        fy: camera.fy / kf,
        cx: camera.cx / kf,
        cy: camera.cy / kf,
    };
    (
        Depth {
            width: w,
            height: h,
            data,
        },
        cam,
    )
}

/// A segment found at `1/k` resolution, in full-resolution pixels (each pixel a `k × k`
/// block, clipped to the `width × height` image).
fn upscale(s: &mut Segment, k: usize, width: usize, height: usize) {
    let (ox, oy) = (s.mask_origin.0 * k, s.mask_origin.1 * k);
    let mh = s.mask.len() / s.mask_width.max(1);
    let (fw, fh) = (
        (s.mask_width * k).min(width - ox),
        (mh * k).min(height - oy),
    );
    let mut mask = vec![false; fw * fh];
    widen(&s.mask, s.mask_width, k, &mut mask, fw);
    s.pixels = mask.iter().filter(|&&m| m).count();
    s.mask = mask;
    s.mask_origin = (ox, oy);
    s.mask_width = fw;
    s.bbox = crate::geometry::BBox::new(ox as f32, oy as f32, (ox + fw) as f32, (oy + fh) as f32);
}

/// Fill `out` (`width` columns) with `small` (`sw` columns) scaled up `k` times, each value
/// covering a `k × k` block (clipped at the right and bottom edges). Row by row, each small row
/// widened once and copied to the rows below: a per-pixel index with a division and a modulo
/// was a sixth of the stage's time for the label image.
fn widen<T: Copy>(small: &[T], sw: usize, k: usize, out: &mut [T], width: usize) {
    if width == 0 {
        return;
    }
    for (band, src) in out.chunks_mut(k * width).zip(small.chunks(sw.max(1))) {
        let (first, below) = band.split_at_mut(width);
        for (dst, &v) in first.chunks_mut(k).zip(src) {
            dst.fill(v);
        }
        for row in below.chunks_mut(width) {
            row.copy_from_slice(first);
        }
    }
}

/// What depth says about a frame: its support surfaces and the object hypotheses on them.
#[derive(Clone, Debug, PartialEq, Default)]
pub struct SceneGeometry {
    /// Support surfaces, the caller's plane or the largest first.
    pub planes: Vec<SupportPlane>,
    /// Object hypotheses (see [`segments::segment`]), ids = indices.
    pub segments: Vec<Segment>,
    /// Per pixel, row-major: the id of the component segment it belongs to, if any.
    pub labels: Vec<Option<u32>>,
    /// Time spent, milliseconds.
    pub ms: f64,
    /// The gap filling the segments were found with ([`SceneParams::gaps`]): their shape
    /// descriptors fill their own grid the same way.
    pub gaps: gaps::GapFill,
    /// The components' patches and their relations, at the analysis resolution
    /// ([`grouping`]): what the learned grouping reads, and what `train-grouping` learns from.
    pub patches: grouping::PatchGraph,
}

impl SceneGeometry {
    /// Analyse one frame's depth: points, support planes (`given` used as given), segments.
    /// Without depth, or with no support surface, the result has no segments.
    pub fn analyse(
        depth: Option<&Depth>,
        camera: &Camera,
        given: Option<Plane>,
        p: &SceneParams,
    ) -> SceneGeometry {
        Self::analyse_rgbd(depth, None, None, camera, given, p)
    }

    /// [`SceneGeometry::analyse`] with the frame's grey image too, which the patches' grey
    /// cut and the learned grouping's grey relations read (without it they are 0), and its
    /// colour image if it has one, for the chroma cut and relations (without it they are 0).
    /// `gray` and `color` must be the depth's size; one of another size is ignored.
    pub fn analyse_rgbd(
        depth: Option<&Depth>,
        gray: Option<&Gray>,
        color: Option<&image::RgbImage>,
        camera: &Camera,
        given: Option<Plane>,
        p: &SceneParams,
    ) -> SceneGeometry {
        let t = Instant::now();
        let Some(depth) = depth else {
            return SceneGeometry {
                gaps: p.gaps.within(p.segments.depth_jump),
                ..SceneGeometry::default()
            };
        };
        let k = match p.downsample {
            0 => grid_step(camera),
            k => k,
        };
        let small;
        let (d, cam) = if k > 1 {
            small = subsample(depth, camera, k);
            (&small.0, &small.1)
        } else {
            (depth, camera)
        };
        let filled;
        let d = if p.gaps.max_px > 0 {
            filled = gaps::fill_gaps(d, &p.gaps.within(p.segments.depth_jump));
            &filled
        } else {
            d
        };
        let cloud = PointCloud::new(d, cam);
        let mut planes = support::find_support_planes(d, cam, &cloud, given, &p.support);
        let grey = gray
            .filter(|g| g.width == depth.width && g.height == depth.height)
            .map(|g| block_means(g, k));
        let chroma = color
            .filter(|c| c.width() as usize == depth.width && c.height() as usize == depth.height)
            .map(|c| block_chroma(c, k));
        let (mut segments, small_labels, mut patches) = segments::segment(
            &cloud,
            segments::Appearance {
                grey: grey.as_deref(),
                chroma: chroma.as_deref(),
            },
            &planes,
            &p.segments,
        );
        patches.step = k;
        let labels = if k > 1 {
            for s in &mut segments {
                upscale(s, k, depth.width, depth.height);
            }
            let kf = k as f32;
            for pl in &mut planes {
                let f = pl.footprint;
                pl.footprint = crate::geometry::BBox::new(
                    f.x0 * kf,
                    f.y0 * kf,
                    (f.x1 * kf).min(depth.width as f32),
                    (f.y1 * kf).min(depth.height as f32),
                );
            }
            let mut labels = vec![None; depth.width * depth.height];
            widen(&small_labels, d.width, k, &mut labels, depth.width);
            labels
        } else {
            small_labels
        };
        SceneGeometry {
            planes,
            segments,
            labels,
            ms: t.elapsed().as_secs_f64() * 1e3,
            gaps: p.gaps.within(p.segments.depth_jump),
            patches,
        }
    }
}

/// The mean grey of each `k × k` block (clipped at the border), row-major at `1/k`
/// resolution: the analysis grid's grey, averaged so that texture finer than a block does
/// not alias.
fn block_means(g: &Gray, k: usize) -> Vec<f32> {
    let k = k.max(1);
    let (w, h) = (g.width.div_ceil(k), g.height.div_ceil(k));
    let mut out = Vec::with_capacity(w * h);
    if g.width == 0 {
        return out;
    }
    // Band by band of `k` rows, each row added into its blocks' sums: the same additions in
    // the same order as block by block, without an index computation per pixel (the
    // colour's twin below took a fifth of the scene stage on mosd-learn that way).
    let mut acc = vec![0.0f32; w];
    for band in g.data.chunks(k * g.width) {
        acc.fill(0.0);
        for row in band.chunks_exact(g.width) {
            for (a, px) in acc.iter_mut().zip(row.chunks(k)) {
                for &v in px {
                    *a += v;
                }
            }
        }
        let rows = band.len() / g.width;
        for (x, a) in acc.iter().enumerate() {
            let c = rows * (g.width - x * k).min(k);
            out.push(a / c.max(1) as f32);
        }
    }
    out
}

/// Added to `R + G + B` before dividing by it in [`chromaticity`]: a pixel darker than about
/// 10 grey levels per channel has its chroma pulled toward 0, where its hue is mostly noise.
const CHROMA_DARK: f32 = 30.0;

/// The chroma of a colour `(R, G, B)` (0–255): the opponent differences `R − G` and
/// `(R + G)/2 − B` over the brightness `R + G + B` (plus [`CHROMA_DARK`]), each in −1…1. A
/// surface lit more or less (a box's faces) keeps its chroma; two objects of one grey but
/// different hues differ in it.
pub fn chromaticity(c: [f32; 3]) -> [f32; 2] {
    let s = c[0] + c[1] + c[2] + CHROMA_DARK;
    [(c[0] - c[1]) / s, ((c[0] + c[1]) * 0.5 - c[2]) / s]
}

/// The chroma ([`chromaticity`]) of each `k × k` block's mean colour (clipped at the border),
/// row-major at `1/k` resolution, as [`block_means`] for the grey.
fn block_chroma(rgb: &image::RgbImage, k: usize) -> Vec<[f32; 2]> {
    let k = k.max(1);
    let (iw, ih) = (rgb.width() as usize, rgb.height() as usize);
    let (w, h) = (iw.div_ceil(k), ih.div_ceil(k));
    let mut out = Vec::with_capacity(w * h);
    if iw == 0 {
        return out;
    }
    // Band by band, as `block_means`; integer sums, so exact in any order.
    let mut acc = vec![[0u32; 3]; w];
    for band in rgb.as_raw().chunks(3 * k * iw) {
        acc.fill([0; 3]);
        for row in band.chunks_exact(3 * iw) {
            for (a, px) in acc.iter_mut().zip(row.chunks(3 * k)) {
                for p in px.chunks_exact(3) {
                    a[0] += u32::from(p[0]);
                    a[1] += u32::from(p[1]);
                    a[2] += u32::from(p[2]);
                }
            }
        }
        let rows = band.len() / (3 * iw);
        for (x, a) in acc.iter().enumerate() {
            let c = (rows * (iw - x * k).min(k)).max(1) as f32;
            out.push(chromaticity(a.map(|v| v as f32 / c)));
        }
    }
    out
}

/// The organised point cloud: one camera-frame point per pixel, metres.
#[derive(Clone, Debug, PartialEq)]
pub struct PointCloud {
    /// Columns.
    pub width: usize,
    /// Rows.
    pub height: usize,
    /// `width × height` points `[x, y, z]` (z forward, y down); `None` where depth is missing.
    pub points: Vec<Option<[f32; 3]>>,
    /// The intrinsics they were back-projected with.
    pub camera: Camera,
}

impl PointCloud {
    /// Back-project every valid depth pixel through `camera`.
    pub fn new(depth: &Depth, camera: &Camera) -> PointCloud {
        let mut points = Vec::with_capacity(depth.data.len());
        // Row by row rather than `i % width`, `i / width` per pixel.
        for (y, row) in depth.data.chunks_exact(depth.width.max(1)).enumerate() {
            points.extend(
                row.iter()
                    .enumerate()
                    .map(|(x, &z)| (z > 0.0).then(|| camera.backproject(x as f32, y as f32, z))),
            );
        }
        PointCloud {
            width: depth.width,
            height: depth.height,
            points,
            camera: *camera,
        }
    }
}

/// Settings of [`normals`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct NormalParams {
    /// Half-size of the smoothing box, pixels: each gradient compares the mean points of two
    /// `(2r + 1) × (2r + 1)` boxes whose centres are `r + 1` pixels either side.
    pub radius_px: usize,
    /// A pixel whose left/right or upper/lower box means differ in depth by more than this
    /// fraction of its depth lies on a depth discontinuity: no normal there.
    pub max_depth_change: f32,
    /// Fewest valid pixels in each box.
    pub min_valid: u32,
}

impl Default for NormalParams {
    /// 5 × 5 boxes; a jump above 4 % of depth (about 3 cm at 0.8 m) is a discontinuity.
    fn default() -> Self {
        NormalParams {
            radius_px: 2,
            max_depth_change: 0.04,
            min_valid: 6,
        }
    }
}

/// Summed-area tables of x, y, z and the valid count. Hand-written rather than imageproc's:
/// four channels of `f64` sums over optional points, with the count of valid ones.
struct PointIntegrals {
    w1: usize,
    sums: Vec<[f64; 4]>,
}

impl PointIntegrals {
    fn new(c: &PointCloud) -> PointIntegrals {
        let w1 = c.width + 1;
        let mut sums = vec![[0.0f64; 4]; w1 * (c.height + 1)];
        if c.width == 0 {
            return PointIntegrals { w1, sums };
        }
        // Each row is its running sum plus the row above: slices of the two rows, no index
        // arithmetic or bounds checks per pixel.
        for (y, pts) in c.points.chunks_exact(c.width).enumerate() {
            let (done, rest) = sums.split_at_mut((y + 1) * w1);
            let above = &done[y * w1 + 1..];
            let out = &mut rest[1..w1];
            let mut row = [0.0f64; 4];
            for ((s, a), pt) in out.iter_mut().zip(above).zip(pts) {
                if let Some(p) = pt {
                    row[0] += p[0] as f64;
                    row[1] += p[1] as f64;
                    row[2] += p[2] as f64;
                    row[3] += 1.0;
                }
                for k in 0..4 {
                    s[k] = a[k] + row[k];
                }
            }
        }
        PointIntegrals { w1, sums }
    }

    /// Sums of x, y, z and the valid count over the box `[x0, x1) × [y0, y1)`.
    fn box_sum(&self, x0: usize, y0: usize, x1: usize, y1: usize) -> [f64; 4] {
        let at = |x: usize, y: usize| self.sums[y * self.w1 + x];
        let (a, b, c, d) = (at(x0, y0), at(x1, y0), at(x0, y1), at(x1, y1));
        [0, 1, 2, 3].map(|k| d[k] - b[k] - c[k] + a[k])
    }

    /// The normal at `(x, y)` (see [`normals`]), `None` where [`normals`] gives none.
    fn normal_at(&self, c: &PointCloud, p: &NormalParams, x: usize, y: usize) -> Option<[f32; 3]> {
        let r = p.radius_px;
        let off = r + 1;
        let reach = off + r;
        if x < reach || y < reach || x + reach >= c.width || y + reach >= c.height {
            return None;
        }
        let pt = c.points[y * c.width + x]?;
        let bx = |cx: usize, cy: usize| self.box_sum(cx - r, cy - r, cx + r + 1, cy + r + 1);
        let sums = [
            bx(x - off, y),
            bx(x + off, y),
            bx(x, y - off),
            bx(x, y + off),
        ];
        // The counts first: a box short of valid pixels needs no means (no divisions).
        let count = |s: &[f64; 4]| if s[3] <= 0.0 { 0 } else { s[3].round() as u32 };
        if sums.iter().map(count).min().unwrap_or(0) < p.min_valid {
            return None;
        }
        let mean = |s: [f64; 4]| {
            let n = s[3];
            if n <= 0.0 {
                [0.0; 3]
            } else {
                [s[0] / n, s[1] / n, s[2] / n]
            }
        };
        let [left, right, up, down] = sums.map(mean);
        let z = pt[2] as f64;
        let jump = p.max_depth_change as f64 * z;
        if (right[2] - left[2]).abs() > jump || (down[2] - up[2]).abs() > jump {
            return None;
        }
        let gh = [right[0] - left[0], right[1] - left[1], right[2] - left[2]];
        let gv = [down[0] - up[0], down[1] - up[1], down[2] - up[2]];
        let n = cross(gh, gv);
        let len = (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt();
        if len.is_nan() || len <= 1e-12 {
            return None;
        }
        // Toward the camera: n · p < 0.
        let s = if n[0] * pt[0] as f64 + n[1] * pt[1] as f64 + n[2] * z > 0.0 {
            -1.0
        } else {
            1.0
        };
        Some([
            (s * n[0] / len) as f32,
            (s * n[1] / len) as f32,
            (s * n[2] / len) as f32,
        ])
    }
}

fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

/// Unit surface normals, pointing toward the camera; `None` where the pixel has no depth, is
/// too near the border, lacks valid neighbours, or sits on a depth discontinuity.
pub fn normals(c: &PointCloud, p: &NormalParams) -> Vec<Option<[f32; 3]>> {
    let ii = PointIntegrals::new(c);
    (0..c.width * c.height)
        .map(|i| ii.normal_at(c, p, i % c.width, i / c.width))
        .collect()
}

/// Normals at the pixels where `want` is true only (the rest `None`): the same values as
/// [`normals`] there, at the cost of the integral images plus the pixels asked for.
pub fn normals_where(c: &PointCloud, p: &NormalParams, want: &[bool]) -> Vec<Option<[f32; 3]>> {
    let ii = PointIntegrals::new(c);
    let mut out = vec![None; c.width * c.height];
    if c.width == 0 {
        return out;
    }
    // Row by row, so that no pixel needs a division to find its coordinates.
    for (y, (row, want)) in out
        .chunks_exact_mut(c.width)
        .zip(want.chunks(c.width))
        .enumerate()
    {
        for (x, (o, &w)) in row.iter_mut().zip(want).enumerate() {
            if w {
                *o = ii.normal_at(c, p, x, y);
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        /// Each block's mean equals the mean of the pixels `x / k = bx`, `y / k = by`,
        /// summed directly, with the border blocks clipped.
        #[test]
        fn block_means_average_each_clipped_block(w in 1usize..13, h in 1usize..11, k in 1usize..5, seed in 0u32..1000) {
            let data: Vec<f32> = (0..w * h).map(|i| ((i as u32).wrapping_mul(2654435761u32) ^ seed) as f32 % 256.0).collect();
            let g = Gray { width: w, height: h, data };
            let m = block_means(&g, k);
            let (bw, bh) = (w.div_ceil(k), h.div_ceil(k));
            prop_assert_eq!(m.len(), bw * bh);
            for by in 0..bh {
                for bx in 0..bw {
                    let px: Vec<f32> = (0..w * h)
                        .filter(|i| i % w / k == bx && i / w / k == by)
                        .map(|i| g.data[i])
                        .collect();
                    let mean = px.iter().sum::<f32>() / px.len() as f32;
                    prop_assert!((m[by * bw + bx] - mean).abs() < 1e-3);
                }
            }
        }
    }

    proptest! {
        /// Each block's chroma is the chroma of the mean colour of the pixels `x / k = bx`,
        /// `y / k = by`, summed directly, with the border blocks clipped.
        #[test]
        fn block_chroma_is_the_chroma_of_each_clipped_blocks_mean(w in 1usize..13, h in 1usize..11, k in 1usize..5, seed in 0u32..1000) {
            let v = |i: usize, c: u32| (((i as u32).wrapping_mul(2654435761u32) ^ seed).rotate_left(c * 8) % 256) as u8;
            let rgb = image::RgbImage::from_fn(w as u32, h as u32, |x, y| {
                let i = y as usize * w + x as usize;
                image::Rgb([v(i, 0), v(i, 1), v(i, 2)])
            });
            let m = block_chroma(&rgb, k);
            let (bw, bh) = (w.div_ceil(k), h.div_ceil(k));
            prop_assert_eq!(m.len(), bw * bh);
            for by in 0..bh {
                for bx in 0..bw {
                    let px: Vec<[f32; 3]> = rgb
                        .enumerate_pixels()
                        .filter(|(x, y, _)| *x as usize / k == bx && *y as usize / k == by)
                        .map(|(_, _, p)| p.0.map(f32::from))
                        .collect();
                    let n = px.len() as f32;
                    let mean = [0, 1, 2].map(|c| px.iter().map(|p| p[c]).sum::<f32>() / n);
                    let want = chromaticity(mean);
                    let got = m[by * bw + bx];
                    prop_assert!((got[0] - want[0]).abs() < 1e-5 && (got[1] - want[1]).abs() < 1e-5);
                }
            }
        }

        /// Chroma is 0 on grey, within −1…1, and keeps its direction and at least 90 % of its
        /// size when a colour of brightness `R + G + B ≥ 300` is lit half as much (a box's
        /// face in shadow).
        #[test]
        fn chroma_ignores_grey_and_most_of_the_lighting(r in 0.0f32..255.0, g in 0.0f32..255.0, b in 0.0f32..255.0) {
            prop_assert_eq!(chromaticity([g, g, g]), [0.0, 0.0]);
            let c = chromaticity([r, g, b]);
            prop_assert!(c.iter().all(|v| v.abs() <= 1.0));
            if r + g + b >= 300.0 {
                let d = chromaticity([r / 2.0, g / 2.0, b / 2.0]);
                for k in 0..2 {
                    prop_assert!(d[k] * c[k] >= 0.0);
                    prop_assert!(d[k].abs() >= 0.9 * c[k].abs() - 1e-6);
                    prop_assert!(d[k].abs() <= c[k].abs() + 1e-6);
                }
            }
        }
    }

    proptest! {
        /// `normals_where` gives exactly `normals`' value at every wanted pixel and `None`
        /// elsewhere (the shape descriptor relies on it for the same values at lower cost).
        #[test]
        fn normals_where_is_normals_at_the_wanted_pixels(
            w in 1usize..24, h in 1usize..20, seed in 0u32..1000, keep in 0u32..4,
        ) {
            let hash = |i: usize| (i as u32).wrapping_mul(2654435761u32) ^ seed.wrapping_mul(40503);
            let data: Vec<f32> = (0..w * h)
                .map(|i| if hash(i) % 7 == 0 { 0.0 } else { 0.8 + (hash(i) % 97) as f32 * 1e-3 })
                .collect();
            let cloud = PointCloud::new(&Depth { width: w, height: h, data }, &Camera {
                fx: 50.0, fy: 50.0, cx: w as f32 / 2.0, cy: h as f32 / 2.0,
            });
            let want: Vec<bool> = (0..w * h).map(|i| (hash(i) >> 8) % 4 >= keep).collect();
            let p = NormalParams { radius_px: 1, min_valid: 3, ..NormalParams::default() };
            let all = normals(&cloud, &p);
            let some = normals_where(&cloud, &p, &want);
            prop_assert_eq!(some.len(), all.len());
            for i in 0..w * h {
                prop_assert_eq!(some[i], if want[i] { all[i] } else { None }, "pixel {}", i);
            }
        }
    }

    /// Brute-force oracle: the normal of the least-squares plane through every valid point of
    /// the `(2k + 1)²` neighbourhood, i.e. the eigenvector of their covariance with the
    /// smallest eigenvalue, found by inverse iteration (Cramer's rule), toward the camera.
    fn pca_normal(c: &PointCloud, x: usize, y: usize, k: usize) -> Option<[f64; 3]> {
        let mut pts = Vec::new();
        for yy in y.saturating_sub(k)..=(y + k).min(c.height - 1) {
            for xx in x.saturating_sub(k)..=(x + k).min(c.width - 1) {
                if let Some(p) = c.points[yy * c.width + xx] {
                    pts.push([p[0] as f64, p[1] as f64, p[2] as f64]);
                }
            }
        }
        if pts.len() < 3 {
            return None;
        }
        let n = pts.len() as f64;
        let m: Vec<f64> = (0..3)
            .map(|i| pts.iter().map(|p| p[i]).sum::<f64>() / n)
            .collect();
        let mut cov = [[0.0f64; 3]; 3];
        for p in &pts {
            for i in 0..3 {
                for j in 0..3 {
                    cov[i][j] += (p[i] - m[i]) * (p[j] - m[j]) / n;
                }
            }
        }
        let tr = cov[0][0] + cov[1][1] + cov[2][2];
        for (i, row) in cov.iter_mut().enumerate() {
            row[i] += 1e-9 * tr + 1e-15;
        }
        let det3 = |a: [[f64; 3]; 3]| {
            a[0][0] * (a[1][1] * a[2][2] - a[1][2] * a[2][1])
                - a[0][1] * (a[1][0] * a[2][2] - a[1][2] * a[2][0])
                + a[0][2] * (a[1][0] * a[2][1] - a[1][1] * a[2][0])
        };
        let d = det3(cov);
        let mut v = [0.3f64, 0.5, 0.8];
        for _ in 0..60 {
            // Solve cov · x = v by Cramer's rule.
            let mut x = [0.0f64; 3];
            for (col, xc) in x.iter_mut().enumerate() {
                let mut a = cov;
                for row in 0..3 {
                    a[row][col] = v[row];
                }
                *xc = det3(a) / d;
            }
            let len = (x[0] * x[0] + x[1] * x[1] + x[2] * x[2]).sqrt();
            v = [x[0] / len, x[1] / len, x[2] / len];
        }
        let c0 = c.points[y * c.width + x]?;
        let dot = v[0] * c0[0] as f64 + v[1] * c0[1] as f64 + v[2] * c0[2] as f64;
        Some(if dot > 0.0 { [-v[0], -v[1], -v[2]] } else { v })
    }

    fn cam() -> Camera {
        Camera::new(525.0, 525.0, 31.5, 23.5).unwrap()
    }

    /// Depth of the plane `n · p = d` along each pixel's ray (0 where it is behind).
    fn plane_depth(w: usize, h: usize, c: &Camera, n: [f32; 3], d: f32) -> Depth {
        let data = (0..w * h)
            .map(|i| {
                let ray = c.backproject((i % w) as f32, (i / w) as f32, 1.0);
                let den = n[0] * ray[0] + n[1] * ray[1] + n[2] * ray[2];
                let z = d / den;
                if z.is_finite() && (0.2..5.0).contains(&z) {
                    z
                } else {
                    0.0
                }
            })
            .collect();
        Depth {
            width: w,
            height: h,
            data,
        }
    }

    fn angle_deg(a: [f64; 3], b: [f64; 3]) -> f64 {
        let d = (a[0] * b[0] + a[1] * b[1] + a[2] * b[2]).clamp(-1.0, 1.0);
        d.acos().to_degrees()
    }

    fn f64s(a: [f32; 3]) -> [f64; 3] {
        [a[0] as f64, a[1] as f64, a[2] as f64]
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(24))]
        /// On any plane seen from the front, every normal found is the plane's normal, and
        /// agrees with the PCA oracle.
        #[test]
        fn plane_normals_are_the_plane_normal(
            tx in -0.5f32..0.5, ty in -0.5f32..0.5, d in 0.6f32..2.0,
        ) {
            let len = (tx * tx + ty * ty + 1.0).sqrt();
            // Normal toward the camera (−z).
            let n = [tx / len, ty / len, -1.0 / len];
            let c = cam();
            let cloud = PointCloud::new(&plane_depth(64, 48, &c, n, -d / len), &c);
            let ns = normals(&cloud, &NormalParams::default());
            let mut found = 0;
            for y in 0..48 {
                for x in 0..64 {
                    if let Some(got) = ns[y * 64 + x] {
                        found += 1;
                        prop_assert!(angle_deg(f64s(got), f64s(n)) < 0.5, "({x},{y}): {got:?} vs {n:?}");
                        let o = pca_normal(&cloud, x, y, 2).unwrap();
                        prop_assert!(angle_deg(f64s(got), o) < 0.5, "oracle {o:?}");
                    }
                }
            }
            prop_assert!(found > 500, "only {found} normals");
        }
    }

    /// On a sphere the normals agree with the PCA oracle and with the true radial normal, and
    /// none are given across its silhouette (a depth discontinuity) or where depth is missing.
    #[test]
    fn sphere_normals_match_the_oracle_and_stop_at_its_rim() {
        let (w, h) = (64usize, 48usize);
        let c = cam();
        let (centre, rad) = ([0.0f32, 0.0, 1.0], 0.03f32);
        let mut data = vec![1.5f32; w * h];
        for (i, z) in data.iter_mut().enumerate() {
            let r = c.backproject((i % w) as f32, (i / w) as f32, 1.0);
            // Ray-sphere intersection: |t r − c|² = rad².
            let (a, b) = (
                r[0] * r[0] + r[1] * r[1] + r[2] * r[2],
                -2.0 * (r[0] * centre[0] + r[1] * centre[1] + r[2] * centre[2]),
            );
            let cc = centre.iter().map(|v| v * v).sum::<f32>() - rad * rad;
            let disc = b * b - 4.0 * a * cc;
            if disc >= 0.0 {
                *z = (-b - disc.sqrt()) / (2.0 * a);
            }
        }
        data[5 * w + 5] = 0.0; // a hole in the background
        let cloud = PointCloud::new(
            &Depth {
                width: w,
                height: h,
                data,
            },
            &c,
        );
        let ns = normals(&cloud, &NormalParams::default());
        assert_eq!(ns[5 * w + 5], None, "no depth, no normal");
        let mut on_sphere = 0;
        for y in 0..h {
            for x in 0..w {
                let (Some(got), Some(p)) = (ns[y * w + x], cloud.points[y * w + x]) else {
                    continue;
                };
                if p[2] > 1.2 {
                    continue; // the background plane
                }
                // Toward the rim the surface turns within the gradient's 11-pixel support, and
                // the box means lean toward the steep side (measured: 16° off the radial
                // normal at 0.67 of the radius, for a 16-pixel sphere); compare the inner
                // half of the disc.
                let (dx, dy) = (x as f32 - c.cx, y as f32 - c.cy);
                if (dx * dx + dy * dy).sqrt() > 0.5 * rad * c.fx / centre[2] {
                    continue;
                }
                on_sphere += 1;
                let radial = {
                    let v = [p[0] - centre[0], p[1] - centre[1], p[2] - centre[2]];
                    let l = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
                    [v[0] / l, v[1] / l, v[2] / l]
                };
                let o = pca_normal(&cloud, x, y, 2).unwrap();
                assert!(
                    angle_deg(f64s(got), o) < 8.0,
                    "({x},{y}) {got:?} vs oracle {o:?}"
                );
                assert!(
                    angle_deg(f64s(got), f64s(radial)) < 10.0,
                    "({x},{y}) {got:?} vs {radial:?}"
                );
            }
        }
        assert!(on_sphere > 10, "only {on_sphere} normals on the sphere");
        // The rim: a pixel whose 5-pixel neighbourhood holds both sphere and background.
        let rim = (0..w * h).filter(|&i| {
            let (x, y) = (i % w, i / w);
            x >= 5 && y >= 5 && x + 5 < w && y + 5 < h && {
                let zs = [(x - 3, y), (x + 3, y), (x, y - 3), (x, y + 3)]
                    .map(|(a, b)| cloud.points[b * w + a].map_or(0.0, |p| p[2]));
                zs.iter().any(|&z| z > 1.2) && zs.iter().any(|&z| z < 1.2 && z > 0.0)
            }
        });
        for i in rim {
            assert_eq!(ns[i], None, "a normal across the silhouette at {i}");
        }
    }
}
