//! Shape descriptor of one object segment: what its 3D points and normals say about the kind
//! of object it is, beside its measured size. No I/O.
//!
//! The descriptor is a fixed vector of [`N_SHAPE`] numbers, named by [`SHAPE_FEATURES`]:
//!
//! - **size** (metres): the segment's extent on its support (larger, smaller horizontal
//!   dimension, height), the height of its top above the support, and its largest dimension
//!   (the larger of the first and the height: the same for a tube standing or lying);
//! - **proportions** (no unit): height over each horizontal dimension, smaller over larger;
//! - **normals**, relative to the support's up vector: the fraction facing up and the fraction
//!   facing sideways; for the sideways ones, the fourfold concentration of their azimuths
//!   (`|mean e^{4iθ}|`: 1 when the visible sides are the faces of one cuboid, whichever way
//!   it is turned; near 0 for a cylinder, whose visible half spans every azimuth);
//! - **curvature**: the angle between the normals of two points a quarter of the larger
//!   extent apart, per metre between them, times half the larger extent: the median over
//!   side-facing pairs along image rows (about 1 on an upright cylinder whatever its radius,
//!   near 0 on a cuboid's faces, whose edges are a minority of the pairs), and the mean over
//!   every pair;
//! - **openness**: the fraction of up-facing points that lie well below the top (the inside of
//!   a bowl or a mug), and the mean height of the points over the top's;
//! - **3D spread**: the smallest and middle eigenvalues of the points' covariance over the
//!   largest (a single face is flat: the smallest is near 0);
//! - **image**: the mask's fill of its box, the box's height over its width, the valid-depth
//!   fraction, and the grey texture inside the mask (mean gradient magnitude over mean grey;
//!   grey standard deviation over mean grey).
//!
//! Layout `shape-v2` appends eight values to the 22 of `shape-v1`, which stay first and
//! unchanged (so a `shape-v1` model reads the same values from a `shape-v2` descriptor):
//!
//! - **more normals**: the fraction facing obliquely (between up and sideways: a bowl's or a
//!   pot's shoulder, the top of a lying tube); for the normals that do not face up, their
//!   dispersion (the trace of their covariance: 0 when they all point one way), the share of
//!   it along the up vector (near 0 when every side faces sideways, as on an upright cylinder
//!   or a cuboid; large on a lying cylinder, whose normals turn from the side to the top),
//!   and their smallest covariance eigenvalue over the largest (near 0 for any surface bent
//!   in one direction only, larger for a bowl's doubly curved wall);
//! - **the long axis**: `|e₁ · up|`, the principal direction of the 3D points against the up
//!   vector (1 for an upright tube, 0 for a lying one);
//! - **the silhouette** (the handle of a mug, the flare of a bowl): the mask's solidity (its
//!   pixels over its convex hull's area), the horizontal offset of its centroid from its box's
//!   centre over the box's width, and its taper (the mean width of its top quarter of rows
//!   over that of its bottom quarter).
//!
//! Layout `shape-v3` appends eight more (issue 27, item 4), read off the points seen from
//! above on the support plane ([`super::footprint`]): how well a circle fits the walls'
//! footprint, the height over that circle's diameter, what sticks out of it (a handle, a
//! lug: the share of wall points beyond 1.25 r and how far the farthest reach), the wall's
//! profile (its radius by thirds of the height: a bowl's flare and bend), the share of wall
//! normals that face the axis (the far inside wall of an open object) and the cavity's depth
//! over the height. Each is a ratio of lengths measured in metres on the support plane, so it
//! does not scale with the object's size, its distance or the lens (only the grid's sampling
//! of the object does).
//!
//! Layout `shape-v4` appends one more, read off all of the segment's points on the support
//! plane, its top's as well as its walls': the area of their convex hull over that of the
//! smallest rectangle holding them (about 1 for a cuboid whose top is seen, π/4 for a round
//! object, also when only its near half is seen). The circle's residual reads only the walls,
//! and a low, lidded round tin seen from above has little wall (session 26: leaving one
//! subset out, 6 of 12 tins came out `box`).
//!
//! The proportions, normals, curvature, openness and spread do not change when an object is
//! scaled: they describe the kind of object rather than one instance. The sizes are what a
//! size prior measures. The points are taken every [`super::grid_step`]-th pixel inside the
//! segment's box, the scene stage's step, from the focal length (every second one for a
//! Kinect at 640×480; normals from [`super::normals`] on that grid, boxes of 3 × 3), so that
//! the grid covers the same part of an object at any sensor resolution and with any lens.
//! A step that also followed the segment's depth (a fixed spacing in metres) was measured in
//! session 14 and not kept: no better on mosd-learn, and a coarser camera then reaches its
//! one-pixel floor where a finer one does not, so resampling a frame changed its
//! descriptors. The mask's fill and silhouette are taken on its outline with its holes
//! closed, so missing depth inside an object does not change its shape.

use super::footprint;
use super::{normals_where, NormalParams, PointCloud, Segment};
use crate::geometry::{Camera, Plane};
use crate::raster::{Depth, Gray};

/// Layout version of the descriptor; model files name it, and a model built on a layout
/// this build does not know is refused at load.
pub const SHAPE_LAYOUT: &str = "shape-v4";

/// Number of descriptor values.
pub const N_SHAPE: usize = 39;

/// The layout before `shape-v4`, the first [`N_SHAPE_V3`] values of this one.
pub const SHAPE_LAYOUT_V3: &str = "shape-v3";

/// Number of values of layout `shape-v3`.
pub const N_SHAPE_V3: usize = 38;

/// The layout before `shape-v3`, the first [`N_SHAPE_V2`] values of this one.
pub const SHAPE_LAYOUT_V2: &str = "shape-v2";

/// Number of values of layout `shape-v2`.
pub const N_SHAPE_V2: usize = 30;

/// The earlier layout, the first [`N_SHAPE_V1`] values of this one; its model files still
/// load, and their stumps read only those values.
pub const SHAPE_LAYOUT_V1: &str = "shape-v1";

/// Number of values of layout `shape-v1`.
pub const N_SHAPE_V1: usize = 22;

/// Name of each descriptor value, in order.
pub const SHAPE_FEATURES: [&str; N_SHAPE] = [
    "extent_major_m",
    "extent_minor_m",
    "extent_height_m",
    "top_above_support_m",
    "extent_largest_m",
    "height_over_major",
    "minor_over_major",
    "height_over_minor",
    "normals_up_fraction",
    "normals_side_fraction",
    "side_azimuth_r4",
    "curvature_side_median",
    "curvature_mean",
    "open_top_fraction",
    "mean_height_over_top",
    "spread_smallest",
    "spread_middle",
    "mask_fill",
    "box_aspect",
    "valid_fraction",
    "grey_gradient",
    "grey_contrast",
    "normals_oblique_fraction",
    "normal_dispersion",
    "normal_vertical_share",
    "normal_spread_flat",
    "principal_axis_up",
    "mask_solidity",
    "mask_asymmetry",
    "mask_taper",
    "footprint_round_residual",
    "height_over_diameter",
    "protrusion_fraction",
    "protrusion_extent",
    "profile_flare",
    "profile_bulge",
    "inward_fraction",
    "cavity_depth",
    "footprint_hull_over_rect",
];

/// The layouts this build reads: name and number of values (each a prefix of the current).
pub const SHAPE_LAYOUTS: [(&str, usize); 4] = [
    (SHAPE_LAYOUT_V1, N_SHAPE_V1),
    (SHAPE_LAYOUT_V2, N_SHAPE_V2),
    (SHAPE_LAYOUT_V3, N_SHAPE_V3),
    (SHAPE_LAYOUT, N_SHAPE),
];

/// Indices of the values measured in metres (what scaling an object changes).
pub const SIZE_FEATURES: [usize; 5] = [0, 1, 2, 3, 4];

/// Indices of the values read from the image's grey texture (`grey_gradient`,
/// `grey_contrast`): what the print and colour of one instance say, not its shape.
pub const TEXTURE_FEATURES: [usize; 2] = [20, 21];

/// Index of `box_aspect`, the segment's box height over width in the image: what the
/// camera's height and pitch make of the object's proportions, which the 3D proportions
/// (`height_over_major`, …) give without the viewpoint.
pub const BOX_ASPECT: usize = 18;

/// Index of `valid_fraction`, the share of the segment's box with depth: what one sensor
/// returns on one surface (a stereo camera has holes where a Kinect has none), not the shape.
pub const VALID_FRACTION: usize = 19;

/// Index of the largest dimension, `max(larger horizontal extent, height)`: what a size
/// prior measures, the same whether the object stands or lies.
pub const LARGEST: usize = 4;

/// Fewest points (on the descriptor's grid) a segment needs for a descriptor.
pub const MIN_POINTS: usize = 12;

/// The descriptor of `seg`, a segment of this frame standing on `support`; `None` when it has
/// fewer than [`MIN_POINTS`] points with depth. The descriptor's grid has its short gaps
/// filled by `gaps` (the scene's [`super::SceneGeometry::gaps`], at the same resolution).
pub fn describe(
    depth: &Depth,
    gray: &Gray,
    camera: &Camera,
    support: &Plane,
    seg: &Segment,
    gaps: &super::gaps::GapFill,
) -> Option<[f32; N_SHAPE]> {
    let (w, h) = (depth.width, depth.height);
    if w == 0 || h == 0 || seg.mask_width == 0 {
        return None;
    }
    let (ox, oy) = seg.mask_origin;
    let mh = seg.mask.len() / seg.mask_width;
    // The grid step inside the segment's box, pixels: the scene stage's, from the focal
    // length ([`super::grid_step`]).
    let step = super::grid_step(camera);
    // The box plus a margin of two grid cells, so the normals' boxes see past the border.
    let m = 2 * step;
    let x0 = ox.saturating_sub(m);
    let y0 = oy.saturating_sub(m);
    let x1 = (ox + seg.mask_width + m).min(w);
    let y1 = (oy + mh + m).min(h);
    if x1 <= x0 || y1 <= y0 {
        return None;
    }
    let (gw, gh) = ((x1 - x0).div_ceil(step), (y1 - y0).div_ceil(step));
    let mut data = Vec::with_capacity(gw * gh);
    let mut inside = Vec::with_capacity(gw * gh);
    for j in 0..gh {
        for i in 0..gw {
            let (x, y) = (x0 + i * step, y0 + j * step);
            data.push(depth.at(x, y));
            inside.push(seg.contains_pixel(x, y));
        }
    }
    let k = step as f32;
    let cam = Camera {
        fx: camera.fx / k,
        fy: camera.fy / k,
        cx: (camera.cx - x0 as f32) / k,
        cy: (camera.cy - y0 as f32) / k,
    };
    let grid = Depth {
        width: gw,
        height: gh,
        data,
    };
    // The segment was found on depth with its short gaps filled; its points are taken so too.
    let grid = super::gaps::fill_gaps(&grid, gaps);
    let cloud = PointCloud::new(&grid, &cam);
    // Normals only where the mask is: nothing below reads one outside it (the same values
    // there, at a third to a half of the cost on a segment's box).
    let ns = normals_where(
        &cloud,
        &NormalParams {
            radius_px: 1,
            min_valid: 3,
            ..NormalParams::default()
        },
        &inside,
    );
    let up = [support.coeffs[0], support.coeffs[1], support.coeffs[2]];
    let (e1, e2) = plane_axes(up);

    let mut pts: Vec<[f32; 3]> = Vec::new();
    let mut heights: Vec<f32> = Vec::new();
    let (mut n_normals, mut n_up, mut n_side, mut n_oblique) = (0usize, 0usize, 0usize, 0usize);
    let mut not_up: Vec<[f32; 3]> = Vec::new();
    let (mut c4, mut s4) = (0f64, 0f64);
    let mut up_heights: Vec<f32> = Vec::new();
    let mut plane_pts: Vec<footprint::PlanePoint> = Vec::new();
    for idx in 0..gw * gh {
        if !inside[idx] {
            continue;
        }
        let Some(p) = cloud.points[idx] else {
            continue;
        };
        pts.push(p);
        heights.push(support.height(p));
        plane_pts.push(footprint::plane_point(
            p,
            support.height(p),
            ns[idx],
            e1,
            e2,
            up,
        ));
        if let Some(n) = ns[idx] {
            n_normals += 1;
            let c = dot(n, up);
            if c > 0.9 {
                n_up += 1;
                up_heights.push(support.height(p));
                continue;
            }
            not_up.push(n);
            if c >= 0.35 {
                n_oblique += 1;
            } else if c.abs() < 0.35 {
                n_side += 1;
                let t = dot(n, e2).atan2(dot(n, e1)) as f64;
                c4 += (4.0 * t).cos();
                s4 += (4.0 * t).sin();
            }
        }
    }
    if pts.len() < MIN_POINTS {
        return None;
    }
    // Curvature: the angle between the normals of two points inside the mask, `b` grid cells
    // apart along a row or a column, per metre between them. The baseline `b` spans about a
    // quarter of the larger extent, so that depth noise (which tilts each normal a little,
    // whatever the baseline) weighs little against a real bend; pairs farther apart than a
    // depth jump allows are skipped.
    let spacing = step as f32 * seg.mean_depth_m.max(0.1) / camera.fx;
    let b = ((0.25 * seg.extent_m[0] / spacing).round() as usize).clamp(1, 8);
    let mut kappa: Vec<f32> = Vec::new();
    let mut kappa_side: Vec<f32> = Vec::new();
    let side = |n: [f32; 3]| dot(n, up).abs() < 0.35;
    for j in 0..gh {
        for i in 0..gw {
            let a = j * gw + i;
            if !inside[a] {
                continue;
            }
            let (Some(pa), Some(na)) = (cloud.points[a], ns[a]) else {
                continue;
            };
            for o in [
                (i + b < gw).then(|| a + b),
                (j + b < gh).then(|| a + b * gw),
            ]
            .into_iter()
            .flatten()
            {
                if !inside[o] {
                    continue;
                }
                let (Some(po), Some(no)) = (cloud.points[o], ns[o]) else {
                    continue;
                };
                let d = dist(pa, po);
                if d <= 0.0 || d > 4.0 * b as f32 * spacing {
                    continue;
                }
                let k = dot(na, no).clamp(-1.0, 1.0).acos() / d;
                kappa.push(k);
                if o == a + b && side(na) && side(no) {
                    kappa_side.push(k);
                }
            }
        }
    }
    let [major, minor, height] = seg.extent_m;
    let top = seg.height_above_support_m;
    let half = 0.5 * major.max(1e-3);
    let ratio = |a: f32, b: f32| if b > 1e-4 { a / b } else { 0.0 };
    let frac = |a: usize, b: usize| if b > 0 { a as f32 / b as f32 } else { 0.0 };
    let curv_median = median(&mut kappa_side).unwrap_or(0.0) * half;
    let curv_mean = if kappa.is_empty() {
        0.0
    } else {
        kappa.iter().sum::<f32>() / kappa.len() as f32 * half
    };
    let top_h = percentile(&mut heights.clone(), 0.98)
        .unwrap_or(0.0)
        .max(1e-3);
    let open = frac(
        up_heights.iter().filter(|&&z| z < 0.75 * top_h).count(),
        up_heights.len(),
    );
    let mean_h = heights.iter().sum::<f32>() / heights.len() as f32;
    let ([l1, l2, l3], axes) = covariance_eigen(&pts);
    let long_axis_up = dot(axes[0], up).abs();
    let ([m1, _, m3], _) = covariance_eigen(&not_up);
    let dispersion = normal_dispersion(&not_up);
    let vertical_share = {
        let n = not_up.len().max(1) as f32;
        let mean = not_up.iter().map(|&v| dot(v, up)).sum::<f32>() / n;
        let var = not_up
            .iter()
            .map(|&v| (dot(v, up) - mean).powi(2))
            .sum::<f32>()
            / n;
        ratio(var, dispersion)
    };
    // The outline with its holes closed: a stereo camera's holes inside an object are not
    // its shape.
    let closed = close_holes(&seg.mask, seg.mask_width);
    let closed_px = closed.iter().filter(|&&b| b).count();
    let sil = silhouette(&closed, seg.mask_width);
    let r4 = if n_side > 0 {
        ((c4 * c4 + s4 * s4).sqrt() / n_side as f64) as f32
    } else {
        0.0
    };
    let (grad, contrast) = grey_texture(gray, seg, step);
    let bw = seg.bbox.width().max(1.0);
    let fp = footprint::footprint(&plane_pts, top_h, major).values();
    let v = [
        major,
        minor,
        height,
        top,
        major.max(height),
        ratio(height, major),
        ratio(minor, major),
        ratio(height, minor),
        frac(n_up, n_normals),
        frac(n_side, n_normals),
        r4,
        curv_median,
        curv_mean,
        open,
        ratio(mean_h, top_h),
        ratio(l3, l1),
        ratio(l2, l1),
        closed_px as f32 / seg.bbox.area().max(1.0),
        seg.bbox.height() / bw,
        seg.valid_fraction,
        grad,
        contrast,
        frac(n_oblique, n_normals),
        dispersion,
        vertical_share,
        ratio(m3, m1),
        long_axis_up,
        sil.solidity,
        sil.asymmetry,
        sil.taper,
        fp[0],
        fp[1],
        fp[2],
        fp[3],
        fp[4],
        fp[5],
        fp[6],
        fp[7],
        fp[8],
    ];
    Some(v.map(|x| if x.is_finite() { x } else { 0.0 }))
}

/// `mask` (`w` columns) with its holes closed: every pixel outside it that no path of
/// outside pixels (4-connected) links to the mask's border is set. What is left out is the
/// background around the outline, and the concavities open to it.
fn close_holes(mask: &[bool], w: usize) -> Vec<bool> {
    // A mask is `w` columns times whole rows; anything else (never made here) is returned
    // as it is rather than read out of bounds.
    if w == 0 || mask.is_empty() || !mask.len().is_multiple_of(w) {
        return mask.to_vec();
    }
    let h = mask.len() / w;
    // Outside pixels reached from the border, by a stack-based flood fill. Coordinates ride
    // on the stack, so no pixel needs a division to find its row (this runs on every
    // hypothesis's full-resolution mask).
    let mut reached = vec![false; mask.len()];
    let mut stack: Vec<(u32, u32)> = Vec::new();
    let seed = |x: usize, y: usize, reached: &mut [bool], stack: &mut Vec<(u32, u32)>| {
        let i = y * w + x;
        if !mask[i] && !reached[i] {
            reached[i] = true;
            stack.push((x as u32, y as u32));
        }
    };
    for x in 0..w {
        seed(x, 0, &mut reached, &mut stack);
        seed(x, h - 1, &mut reached, &mut stack);
    }
    for y in 0..h {
        seed(0, y, &mut reached, &mut stack);
        seed(w - 1, y, &mut reached, &mut stack);
    }
    while let Some((x, y)) = stack.pop() {
        let (x, y) = (x as usize, y as usize);
        let i = y * w + x;
        let mut visit = |j: usize, xj: usize, yj: usize| {
            if !mask[j] && !reached[j] {
                reached[j] = true;
                stack.push((xj as u32, yj as u32));
            }
        };
        if x > 0 {
            visit(i - 1, x - 1, y);
        }
        if x + 1 < w {
            visit(i + 1, x + 1, y);
        }
        if y > 0 {
            visit(i - w, x, y - 1);
        }
        if y + 1 < h {
            visit(i + w, x, y + 1);
        }
    }
    reached.iter().map(|&r| !r).collect()
}

/// Mean grey gradient magnitude and grey standard deviation inside the mask, each over the
/// mask's mean grey, on the descriptor's grid (every `step`-th pixel). The gradient is a
/// central difference over ±max(1, `step / 2`) pixels, expressed per pixel of a 640-pixel-wide
/// frame (the resolution the shipped models were built on; one such pixel spans `step / 2`
/// pixels here), so that a camera of another resolution reads about the same texture.
fn grey_texture(gray: &Gray, seg: &Segment, step: usize) -> (f32, f32) {
    let (ox, oy) = seg.mask_origin;
    let mh = seg.mask.len() / seg.mask_width.max(1);
    let (mut n, mut sum, mut sum2, mut grad) = (0usize, 0f64, 0f64, 0f64);
    let o = (step / 2).max(1);
    // The difference spans 2·o pixels here, which are 4·o / step reference pixels.
    let per = step as f64 / (4 * o) as f64;
    for y in (oy..oy + mh).step_by(step) {
        for x in (ox..ox + seg.mask_width).step_by(step) {
            if x < o || y < o || x + o >= gray.width || y + o >= gray.height {
                continue;
            }
            if !seg.contains_pixel(x, y) {
                continue;
            }
            let g = gray.at(x, y) as f64;
            let gx = (gray.at(x + o, y) - gray.at(x - o, y)) as f64 * per;
            let gy = (gray.at(x, y + o) - gray.at(x, y - o)) as f64 * per;
            n += 1;
            sum += g;
            sum2 += g * g;
            grad += (gx * gx + gy * gy).sqrt();
        }
    }
    if n == 0 {
        return (0.0, 0.0);
    }
    let mean = sum / n as f64;
    let var = (sum2 / n as f64 - mean * mean).max(0.0);
    let scale = mean.max(1e-3);
    (
        (grad / n as f64 / scale) as f32,
        (var.sqrt() / scale) as f32,
    )
}

/// Two unit vectors spanning the plane orthogonal to `up`.
fn plane_axes(up: [f32; 3]) -> ([f32; 3], [f32; 3]) {
    let helper = if up[0].abs() < 0.9 {
        [1.0, 0.0, 0.0]
    } else {
        [0.0, 1.0, 0.0]
    };
    let e1 = normalise(cross(up, helper));
    let e2 = cross(up, e1);
    (e1, e2)
}

pub(super) fn dot(a: [f32; 3], b: [f32; 3]) -> f32 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

pub(super) fn cross(a: [f32; 3], b: [f32; 3]) -> [f32; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

fn normalise(a: [f32; 3]) -> [f32; 3] {
    let n = dot(a, a).sqrt().max(1e-12);
    a.map(|x| x / n)
}

fn dist(a: [f32; 3], b: [f32; 3]) -> f32 {
    let d = [a[0] - b[0], a[1] - b[1], a[2] - b[2]];
    dot(d, d).sqrt()
}

fn median(v: &mut [f32]) -> Option<f32> {
    percentile(v, 0.5)
}

/// The `q`-quantile of `v` (nearest rank); `None` when empty.
pub(super) fn percentile(v: &mut [f32], q: f32) -> Option<f32> {
    if v.is_empty() {
        return None;
    }
    let k = ((v.len() - 1) as f32 * q).round() as usize;
    let (_, x, _) = v.select_nth_unstable_by(k, f32::total_cmp);
    Some(*x)
}

/// Eigenvalues of the vectors' 3 × 3 covariance, largest first, with their unit
/// eigenvectors (the plane fit's Jacobi solver, [`crate::scene::plane::jacobi3`]); zeros for
/// no vectors.
fn covariance_eigen(pts: &[[f32; 3]]) -> ([f32; 3], [[f32; 3]; 3]) {
    let a = covariance(pts);
    let (ev, vecs) = crate::scene::plane::jacobi3(a);
    let mut order = [0usize, 1, 2];
    order.sort_by(|&x, &y| ev[y].total_cmp(&ev[x]));
    let vals = order.map(|k| ev[k].max(0.0) as f32);
    let axes = order.map(|k| [vecs[0][k] as f32, vecs[1][k] as f32, vecs[2][k] as f32]);
    (vals, axes)
}

/// The vectors' 3 × 3 covariance (divided by their number; zeros for none).
fn covariance(pts: &[[f32; 3]]) -> [[f64; 3]; 3] {
    let mut a = [[0f64; 3]; 3];
    if pts.is_empty() {
        return a;
    }
    let n = pts.len() as f64;
    let mut mean = [0f64; 3];
    for p in pts {
        for k in 0..3 {
            mean[k] += p[k] as f64 / n;
        }
    }
    for p in pts {
        let d = [
            p[0] as f64 - mean[0],
            p[1] as f64 - mean[1],
            p[2] as f64 - mean[2],
        ];
        for r in 0..3 {
            for c in 0..3 {
                a[r][c] += d[r] * d[c] / n;
            }
        }
    }
    a
}

/// The trace of the vectors' covariance: for unit normals, `1 − |mean normal|²`, 0 when they
/// all point one way.
fn normal_dispersion(ns: &[[f32; 3]]) -> f32 {
    let a = covariance(ns);
    (a[0][0] + a[1][1] + a[2][2]) as f32
}

/// What a segment's mask says of its outline.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Silhouette {
    /// Mask pixels over the area of their convex hull (pixel squares' corners), in (0, 1].
    solidity: f32,
    /// |centroid column − box centre| over the box's width, in [0, 0.5].
    asymmetry: f32,
    /// Mean width (leftmost to rightmost mask pixel) of the top quarter of the mask's rows
    /// over that of the bottom quarter.
    taper: f32,
}

/// The silhouette values of a row-major mask `w` columns wide (zeros for an empty mask).
fn silhouette(mask: &[bool], w: usize) -> Silhouette {
    let rows: Vec<Option<(usize, usize)>> = mask
        .chunks(w.max(1))
        .map(|r| {
            let first = r.iter().position(|&b| b)?;
            let last = r.iter().rposition(|&b| b)?;
            Some((first, last))
        })
        .collect();
    // The count and the sum of the pixels' centres, in integers: Σ (x + 0.5) = Σ x + n / 2,
    // exact in f64 for any mask this size (the same value as summing each centre in turn).
    let (mut n, mut sum_x) = (0usize, 0u64);
    for r in mask.chunks(w.max(1)) {
        for (x, &b) in r.iter().enumerate() {
            n += b as usize;
            sum_x += if b { x as u64 } else { 0 };
        }
    }
    let sx = sum_x as f64 + 0.5 * n as f64;
    let filled: Vec<(usize, (usize, usize))> = rows
        .iter()
        .enumerate()
        .filter_map(|(y, r)| r.map(|r| (y, r)))
        .collect();
    if n == 0 || filled.is_empty() {
        return Silhouette {
            solidity: 0.0,
            asymmetry: 0.0,
            taper: 0.0,
        };
    }
    // The hull of the pixel squares: each row's extreme pixels' outer corners.
    let mut corners: Vec<(f64, f64)> = Vec::with_capacity(4 * filled.len());
    for &(y, (a, b)) in &filled {
        let (y, a, b) = (y as f64, a as f64, b as f64 + 1.0);
        corners.extend([(a, y), (b, y), (a, y + 1.0), (b, y + 1.0)]);
    }
    let hull = convex_hull_area(&mut corners);
    let q = filled.len().div_ceil(4);
    let width = |s: &[(usize, (usize, usize))]| {
        s.iter().map(|&(_, (a, b))| (b - a + 1) as f64).sum::<f64>() / s.len() as f64
    };
    let top = width(&filled[..q]);
    let bottom = width(&filled[filled.len() - q..]);
    let cx = sx / n as f64;
    Silhouette {
        solidity: (n as f64 / hull.max(1.0)).min(1.0) as f32,
        asymmetry: ((cx - 0.5 * w as f64).abs() / w.max(1) as f64) as f32,
        taper: (top / bottom.max(1.0)) as f32,
    }
}

/// Area of the convex hull of `pts` (Andrew's monotone chain, then the shoelace formula);
/// sorts `pts`. Written by hand: a few hundred corners per segment need no geometry crate.
fn convex_hull_area(pts: &mut [(f64, f64)]) -> f64 {
    pts.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.total_cmp(&b.1)));
    let turn = |o: (f64, f64), a: (f64, f64), b: (f64, f64)| {
        (a.0 - o.0) * (b.1 - o.1) - (a.1 - o.1) * (b.0 - o.0)
    };
    let mut hull: Vec<(f64, f64)> = Vec::with_capacity(pts.len() + 1);
    // Lower chain left to right, then upper chain right to left; each drops its last point,
    // the first of the other.
    for chain in [pts.to_vec(), pts.iter().rev().copied().collect()] {
        let start = hull.len();
        for p in chain {
            while hull.len() >= start + 2
                && turn(hull[hull.len() - 2], hull[hull.len() - 1], p) <= 0.0
            {
                hull.pop();
            }
            hull.push(p);
        }
        hull.pop();
    }
    let m = hull.len();
    if m < 3 {
        return 0.0;
    }
    0.5 * (0..m)
        .map(|i| {
            let (a, b) = (hull[i], hull[(i + 1) % m]);
            a.0 * b.1 - b.0 * a.1
        })
        .sum::<f64>()
        .abs()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_index_sets_name_the_values_they_mean() {
        for i in SIZE_FEATURES {
            assert!(SHAPE_FEATURES[i].ends_with("_m"), "{}", SHAPE_FEATURES[i]);
        }
        let metres = SHAPE_FEATURES.iter().filter(|n| n.ends_with("_m")).count();
        assert_eq!(metres, SIZE_FEATURES.len());
        let texture: Vec<&str> = TEXTURE_FEATURES
            .iter()
            .map(|&i| SHAPE_FEATURES[i])
            .collect();
        assert_eq!(texture, ["grey_gradient", "grey_contrast"]);
        assert_eq!(SHAPE_FEATURES[VALID_FRACTION], "valid_fraction");
        assert_eq!(SHAPE_FEATURES[BOX_ASPECT], "box_aspect");
        assert_eq!(SHAPE_FEATURES[LARGEST], "extent_largest_m");
    }

    #[test]
    fn covariance_eigenvalues_of_points_on_a_segment_and_a_plane() {
        // Points on a line: one non-zero eigenvalue, the variance along it.
        let line: Vec<[f32; 3]> = (0..11).map(|i| [i as f32 * 0.1, 0.0, 1.0]).collect();
        let ([l1, l2, l3], axes) = covariance_eigen(&line);
        assert!((axes[0][0].abs() - 1.0).abs() < 1e-5, "{axes:?}");
        assert!(
            (l1 - 0.1).abs() < 1e-5 && l2.abs() < 1e-6 && l3.abs() < 1e-6,
            "{l1} {l2} {l3}"
        );
        // A square grid in a tilted plane: two equal eigenvalues, the third 0.
        let grid: Vec<[f32; 3]> = (0..121)
            .map(|i| {
                let (u, v) = ((i % 11) as f32 * 0.1, (i / 11) as f32 * 0.1);
                [u, v * 0.6, v * 0.8]
            })
            .collect();
        let ([l1, l2, l3], axes) = covariance_eigen(&grid);
        // The smallest spread is along the plane's normal (0, −0.8, 0.6).
        assert!(
            (axes[2][1] * -0.8 + axes[2][2] * 0.6).abs() > 1.0 - 1e-4,
            "{axes:?}"
        );
        assert!(
            (l1 - 0.1).abs() < 1e-4 && (l2 - 0.1).abs() < 1e-4 && l3 < 1e-6,
            "{l1} {l2} {l3}"
        );
    }

    fn mask_of(rows: &[&str]) -> (Vec<bool>, usize) {
        let w = rows[0].len();
        (
            rows.iter()
                .flat_map(|r| r.chars().map(|c| c == '#'))
                .collect(),
            w,
        )
    }

    /// Slow oracle of [`close_holes`]: a pixel outside the mask is background when some
    /// path of outside pixels joins it to the border, found by growing the set to a fixpoint.
    fn closed_by_fixpoint(mask: &[bool], w: usize) -> Vec<bool> {
        let h = mask.len() / w;
        let mut bg: Vec<bool> = (0..mask.len())
            .map(|i| !mask[i] && (i % w == 0 || i / w == 0 || i % w + 1 == w || i / w + 1 == h))
            .collect();
        loop {
            let mut changed = false;
            for i in 0..mask.len() {
                if mask[i] || bg[i] {
                    continue;
                }
                let (x, y) = (i % w, i / w);
                let touch = (x > 0 && bg[i - 1])
                    || (x + 1 < w && bg[i + 1])
                    || (y > 0 && bg[i - w])
                    || (y + 1 < h && bg[i + w]);
                if touch {
                    bg[i] = true;
                    changed = true;
                }
            }
            if !changed {
                return bg.iter().map(|&b| !b).collect();
            }
        }
    }

    #[test]
    fn a_mask_of_partial_rows_is_returned_as_it_is() {
        let m = vec![true, false, true];
        assert_eq!(close_holes(&m, 5), m);
        assert_eq!(close_holes(&m, 2), m);
    }

    #[test]
    fn holes_close_and_open_concavities_stay() {
        // A ring closes to its disc; a C (open to the border) keeps its opening.
        let (m, w) = mask_of(&["#####", "#...#", "#...#", "#####"]);
        assert!(close_holes(&m, w).iter().all(|&b| b));
        let (m, w) = mask_of(&["#####", "#....", "#...#", "#####"]);
        assert_eq!(close_holes(&m, w), m);
    }

    proptest::proptest! {
        #![proptest_config(proptest::prelude::ProptestConfig::with_cases(64))]
        #[test]
        fn close_holes_matches_the_fixpoint_oracle(
            w in 1usize..12, cells in proptest::collection::vec(proptest::bool::ANY, 1..144),
        ) {
            let h = (cells.len() / w).max(1);
            let mask: Vec<bool> = cells.iter().copied().chain(std::iter::repeat(false)).take(w * h).collect();
            proptest::prop_assert_eq!(close_holes(&mask, w), closed_by_fixpoint(&mask, w));
        }
    }

    #[test]
    fn silhouette_of_a_rectangle_an_l_and_a_flaring_shape() {
        let (m, w) = mask_of(&["####", "####", "####"]);
        let s = silhouette(&m, w);
        assert_eq!(
            s,
            Silhouette {
                solidity: 1.0,
                asymmetry: 0.0,
                taper: 1.0
            }
        );
        // An L of 1 + 4 pixels: the hull of the squares' corners is the 4 × 2 box less the
        // triangle (1, 0)-(4, 0)-(4, 1), of area 1.5: 6.5.
        let (m, w) = mask_of(&["#...", "####"]);
        let s = silhouette(&m, w);
        assert!((s.solidity - 5.0 / 6.5).abs() < 1e-6, "{s:?}");
        // Centroid column (0.5 + 0.5 + 1.5 + 2.5 + 3.5) / 5 = 1.7 against a centre of 2.
        assert!((s.asymmetry - 0.3 / 4.0).abs() < 1e-6, "{s:?}");
        // A bowl-like flare: the top quarter (1 row) is 6 wide, the bottom one 2.
        let (m, w) = mask_of(&["######", ".####.", ".####.", "..##.."]);
        let s = silhouette(&m, w);
        assert!((s.taper - 3.0).abs() < 1e-6, "{s:?}");
        let (m, w) = mask_of(&["...", "..."]);
        assert_eq!(silhouette(&m, w).solidity, 0.0);
    }

    /// Brute-force hull area: the points that lie in no triangle of three others are the
    /// hull's vertices; ordered by angle about their mean, the shoelace formula.
    fn hull_area_oracle(pts: &[(f64, f64)]) -> f64 {
        let area2 = |a: (f64, f64), b: (f64, f64), c: (f64, f64)| {
            (b.0 - a.0) * (c.1 - a.1) - (b.1 - a.1) * (c.0 - a.0)
        };
        let inside = |p: (f64, f64), a, b, c| {
            let (d1, d2, d3) = (area2(a, b, p), area2(b, c, p), area2(c, a, p));
            let neg = d1 < 0.0 || d2 < 0.0 || d3 < 0.0;
            let pos = d1 > 0.0 || d2 > 0.0 || d3 > 0.0;
            !(neg && pos)
        };
        let mut uniq: Vec<(f64, f64)> = Vec::new();
        for &p in pts {
            if !uniq.contains(&p) {
                uniq.push(p);
            }
        }
        let n = uniq.len();
        let mut verts = Vec::new();
        'p: for i in 0..n {
            for a in 0..n {
                for b in 0..n {
                    for c in 0..n {
                        if [a, b, c].contains(&i) || a == b || b == c || a == c {
                            continue;
                        }
                        if area2(uniq[a], uniq[b], uniq[c]).abs() > 0.0
                            && inside(uniq[i], uniq[a], uniq[b], uniq[c])
                        {
                            continue 'p;
                        }
                    }
                }
            }
            verts.push(uniq[i]);
        }
        if verts.len() < 3 {
            return 0.0;
        }
        let m = verts.len() as f64;
        let c = (
            verts.iter().map(|p| p.0).sum::<f64>() / m,
            verts.iter().map(|p| p.1).sum::<f64>() / m,
        );
        verts.sort_by(|a, b| {
            (a.1 - c.1)
                .atan2(a.0 - c.0)
                .total_cmp(&(b.1 - c.1).atan2(b.0 - c.0))
        });
        let k = verts.len();
        0.5 * (0..k)
            .map(|i| {
                let (a, b) = (verts[i], verts[(i + 1) % k]);
                a.0 * b.1 - b.0 * a.1
            })
            .sum::<f64>()
            .abs()
    }

    proptest::proptest! {
        #[test]
        fn hull_area_matches_the_brute_force_oracle(
            raw in proptest::collection::vec((0u8..12, 0u8..12), 1..12)
        ) {
            let mut pts: Vec<(f64, f64)> =
                raw.iter().map(|&(x, y)| (x as f64, y as f64)).collect();
            let want = hull_area_oracle(&pts);
            let got = convex_hull_area(&mut pts);
            proptest::prop_assert!((got - want).abs() < 1e-9, "{got} vs {want}");
        }
    }
}
