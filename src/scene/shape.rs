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
//! The proportions, normals, curvature, openness and spread do not change when an object is
//! scaled: they describe the kind of object rather than one instance. The sizes are what a
//! size prior measures. The points are taken every second pixel inside the segment's box
//! (normals from [`super::normals`] on that grid, boxes of 3 × 3), like the scene stage.

use super::{normals, NormalParams, PointCloud, Segment};
use crate::geometry::{Camera, Plane};
use crate::raster::{Depth, Gray};

/// Layout version of the descriptor; model files name it, and a model built on another
/// layout is refused at load.
pub const SHAPE_LAYOUT: &str = "shape-v1";

/// Number of descriptor values.
pub const N_SHAPE: usize = 22;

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
];

/// Indices of the values measured in metres (what scaling an object changes).
pub const SIZE_FEATURES: [usize; 5] = [0, 1, 2, 3, 4];

/// Index of the largest dimension, `max(larger horizontal extent, height)`: what a size
/// prior measures, the same whether the object stands or lies.
pub const LARGEST: usize = 4;

/// Fewest points (on the half-resolution grid) a segment needs for a descriptor.
pub const MIN_POINTS: usize = 12;

/// Grid step inside the segment's box, pixels.
const STEP: usize = 2;

/// The descriptor of `seg`, a segment of this frame standing on `support`; `None` when it has
/// fewer than [`MIN_POINTS`] points with depth.
pub fn describe(
    depth: &Depth,
    gray: &Gray,
    camera: &Camera,
    support: &Plane,
    seg: &Segment,
) -> Option<[f32; N_SHAPE]> {
    let (w, h) = (depth.width, depth.height);
    if w == 0 || h == 0 || seg.mask_width == 0 {
        return None;
    }
    let (ox, oy) = seg.mask_origin;
    let mh = seg.mask.len() / seg.mask_width;
    // The box plus a margin of two grid cells, so the normals' boxes see past the border.
    let m = 2 * STEP;
    let x0 = ox.saturating_sub(m);
    let y0 = oy.saturating_sub(m);
    let x1 = (ox + seg.mask_width + m).min(w);
    let y1 = (oy + mh + m).min(h);
    if x1 <= x0 || y1 <= y0 {
        return None;
    }
    let (gw, gh) = ((x1 - x0).div_ceil(STEP), (y1 - y0).div_ceil(STEP));
    let mut data = Vec::with_capacity(gw * gh);
    let mut inside = Vec::with_capacity(gw * gh);
    for j in 0..gh {
        for i in 0..gw {
            let (x, y) = (x0 + i * STEP, y0 + j * STEP);
            data.push(depth.at(x, y));
            inside.push(seg.contains_pixel(x, y));
        }
    }
    let k = STEP as f32;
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
    let cloud = PointCloud::new(&grid, &cam);
    let ns = normals(
        &cloud,
        &NormalParams {
            radius_px: 1,
            min_valid: 3,
            ..NormalParams::default()
        },
    );
    let up = [support.coeffs[0], support.coeffs[1], support.coeffs[2]];
    let (e1, e2) = plane_axes(up);

    let mut pts: Vec<[f32; 3]> = Vec::new();
    let mut heights: Vec<f32> = Vec::new();
    let (mut n_normals, mut n_up, mut n_side) = (0usize, 0usize, 0usize);
    let (mut c4, mut s4) = (0f64, 0f64);
    let mut up_heights: Vec<f32> = Vec::new();
    for idx in 0..gw * gh {
        if !inside[idx] {
            continue;
        }
        let Some(p) = cloud.points[idx] else {
            continue;
        };
        pts.push(p);
        heights.push(support.height(p));
        if let Some(n) = ns[idx] {
            n_normals += 1;
            let c = dot(n, up);
            if c > 0.9 {
                n_up += 1;
                up_heights.push(support.height(p));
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
    let spacing = STEP as f32 * seg.mean_depth_m.max(0.1) / camera.fx;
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
    let (l1, l2, l3) = covariance_eigenvalues(&pts);
    let r4 = if n_side > 0 {
        ((c4 * c4 + s4 * s4).sqrt() / n_side as f64) as f32
    } else {
        0.0
    };
    let (grad, contrast) = grey_texture(gray, seg);
    let bw = seg.bbox.width().max(1.0);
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
        seg.pixels as f32 / seg.bbox.area().max(1.0),
        seg.bbox.height() / bw,
        seg.valid_fraction,
        grad,
        contrast,
    ];
    Some(v.map(|x| if x.is_finite() { x } else { 0.0 }))
}

/// Mean grey gradient magnitude and grey standard deviation inside the mask, each over the
/// mask's mean grey (central differences on every second pixel).
fn grey_texture(gray: &Gray, seg: &Segment) -> (f32, f32) {
    let (ox, oy) = seg.mask_origin;
    let mh = seg.mask.len() / seg.mask_width.max(1);
    let (mut n, mut sum, mut sum2, mut grad) = (0usize, 0f64, 0f64, 0f64);
    for y in (oy..oy + mh).step_by(STEP) {
        for x in (ox..ox + seg.mask_width).step_by(STEP) {
            if x == 0 || y == 0 || x + 1 >= gray.width || y + 1 >= gray.height {
                continue;
            }
            if !seg.contains_pixel(x, y) {
                continue;
            }
            let g = gray.at(x, y) as f64;
            let gx = (gray.at(x + 1, y) - gray.at(x - 1, y)) as f64 * 0.5;
            let gy = (gray.at(x, y + 1) - gray.at(x, y - 1)) as f64 * 0.5;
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

fn dot(a: [f32; 3], b: [f32; 3]) -> f32 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

fn cross(a: [f32; 3], b: [f32; 3]) -> [f32; 3] {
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

fn percentile(v: &mut [f32], q: f32) -> Option<f32> {
    if v.is_empty() {
        return None;
    }
    let k = ((v.len() - 1) as f32 * q).round() as usize;
    let (_, x, _) = v.select_nth_unstable_by(k, f32::total_cmp);
    Some(*x)
}

/// Eigenvalues of the points' 3 × 3 covariance, largest first (the plane fit's Jacobi
/// solver, [`crate::prior::plane::jacobi3`]).
fn covariance_eigenvalues(pts: &[[f32; 3]]) -> (f32, f32, f32) {
    let n = pts.len() as f64;
    let mut mean = [0f64; 3];
    for p in pts {
        for k in 0..3 {
            mean[k] += p[k] as f64 / n;
        }
    }
    let mut a = [[0f64; 3]; 3];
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
    let (mut ev, _) = crate::prior::plane::jacobi3(a);
    ev.sort_by(|x, y| y.total_cmp(x));
    (ev[0] as f32, ev[1] as f32, ev[2].max(0.0) as f32)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn covariance_eigenvalues_of_points_on_a_segment_and_a_plane() {
        // Points on a line: one non-zero eigenvalue, the variance along it.
        let line: Vec<[f32; 3]> = (0..11).map(|i| [i as f32 * 0.1, 0.0, 1.0]).collect();
        let (l1, l2, l3) = covariance_eigenvalues(&line);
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
        let (l1, l2, l3) = covariance_eigenvalues(&grid);
        assert!(
            (l1 - 0.1).abs() < 1e-4 && (l2 - 0.1).abs() < 1e-4 && l3 < 1e-6,
            "{l1} {l2} {l3}"
        );
    }
}
