//! Depth-shape channels of the feature pool's `pool-v2` layout (issue 12, item 1).
//!
//! Paper 001's pool reads the image alone (grey, Gabor, HOG); depth enters only through the
//! priors. These channels let the boosted stumps read the shape of the surface too, per
//! pixel, so that a patch statistic of them costs O(1) like the paper's:
//!
//! - **normal orientation**: the surface normal quantised as LINEMOD's depth modality does,
//!   into 8 sectors of its direction in the image plane, plus one bin for normals that face
//!   the camera (within [`FRONTAL_DEG`] of the optical axis);
//! - **depth HOG**: the depth gradient as a dimensionless slope (`|∇z| · f / z`, metres of
//!   depth per metre across), clamped at [`MAX_SLOPE`] so that depth jumps count by their
//!   orientation, hard-binned by unsigned orientation into [`DEPTH_HOG_BINS`] bins;
//! - **height** above the support plane, metres (zero everywhere without a plane);
//! - **depth** itself, metres, for the relative depth of a patch within its window (a
//!   cylinder's middle is nearer than its sides, a box face is flat);
//! - **validity**: the pixels that have a normal, which every other depth channel is zero
//!   off and which normalises them.
//!
//! All are computed once per frame on the whole frame (a few milliseconds at 640 × 480), so a
//! region search's cropped tables are exactly the whole frame's.
//!
//! # Normals
//! The depth is first averaged over the valid pixels of a 5 × 5 box around each valid pixel
//! (Kinect depth is quantised in steps of millimetres, and raw central differences of it
//! are mostly quantisation), then back-projected; the normal is the cross product of the
//! central-difference tangents along x and y. A pixel has a normal only when it and its four
//! neighbours have depth and no pixel of its averaging box (widened by one) is at a depth
//! jump or a hole's edge: a raw 4-neighbour missing or more than [`JUMP_FRACTION`] of the
//! depth away (the average would blur a jump into a steep surface). The depth HOG keeps the
//! jumps: they are the silhouette. Hand-written rather than taken from `scene`, which
//! estimates normals at half resolution for the segments: the pool's patches are read at
//! full resolution.

use crate::geometry::{Camera, Plane};
use crate::raster::integral::Integral;
use crate::raster::Depth;

/// Normal-orientation bins: 8 sectors of the image-plane direction, then "facing the camera".
pub const NORMAL_BINS: usize = 9;
/// Depth-HOG bins (unsigned orientation, 20° each, as Dalal–Triggs' nine).
pub const DEPTH_HOG_BINS: usize = 9;
/// A normal within this angle of the optical axis is in the frontal bin (LINEMOD's
/// quantisation leaves such normals without a reliable direction too).
pub const FRONTAL_DEG: f32 = 22.5;
/// Largest slope a depth-HOG pixel contributes (a 76° surface); steeper ones and depth jumps
/// count with this weight.
pub const MAX_SLOPE: f32 = 4.0;
/// A neighbour farther than this fraction of the pixel's depth is across a jump.
pub const JUMP_FRACTION: f32 = 0.05;
/// Half-side of the depth-averaging box.
pub const SMOOTH_RADIUS: usize = 2;

/// What the depth channels are computed from.
#[derive(Clone, Copy, Debug)]
pub struct DepthSource<'a> {
    /// The aligned depth map.
    pub depth: &'a Depth,
    /// Intrinsics.
    pub camera: Camera,
    /// The support plane, for the height channel.
    pub plane: Option<Plane>,
}

/// The per-pixel depth maps, whole frame, row-major.
#[derive(Clone, Debug, PartialEq)]
pub struct DepthMaps {
    /// Columns.
    pub width: usize,
    /// Rows.
    pub height: usize,
    /// 1 where the pixel has a normal, else 0.
    pub valid: Vec<f32>,
    /// The normal's bin (0..[`NORMAL_BINS`]), or `u8::MAX` without a normal.
    pub normal_bin: Vec<u8>,
    /// Depth slope, clamped at [`MAX_SLOPE`], jumps included; 0 where the averaged depth of
    /// the pixel or of a 4-neighbour is missing.
    pub slope: Vec<f32>,
    /// Depth-HOG bin of the slope's orientation (0..[`DEPTH_HOG_BINS`]).
    pub slope_bin: Vec<u8>,
    /// Height above the support plane, metres; 0 without a normal or a plane.
    pub height_m: Vec<f32>,
    /// Depth, metres; 0 without a normal.
    pub z: Vec<f32>,
}

impl DepthMaps {
    /// The maps of a frame without depth: no pixel has a normal or a slope.
    pub fn empty(width: usize, height: usize) -> DepthMaps {
        let n = width * height;
        DepthMaps {
            width,
            height,
            valid: vec![0.0; n],
            normal_bin: vec![u8::MAX; n],
            slope: vec![0.0; n],
            slope_bin: vec![0; n],
            height_m: vec![0.0; n],
            z: vec![0.0; n],
        }
    }
}

/// Normal bin of a unit normal `n` that faces the camera (`n.z < 0`).
pub fn normal_bin(n: [f32; 3]) -> u8 {
    if -n[2] >= FRONTAL_DEG.to_radians().cos() {
        return (NORMAL_BINS - 1) as u8;
    }
    let a = n[1].atan2(n[0]) + std::f32::consts::PI; // [0, 2π]
    ((a / (2.0 * std::f32::consts::PI) * 8.0) as usize).min(7) as u8
}

/// Depth-HOG bin of an unsigned orientation in `[0, π)`.
pub fn slope_bin(a: f32) -> u8 {
    ((a / std::f32::consts::PI * DEPTH_HOG_BINS as f32) as usize).min(DEPTH_HOG_BINS - 1) as u8
}

/// The depth averaged over the valid pixels of the `(2r+1)²` box around each valid pixel
/// (0 where the pixel itself has none).
fn smoothed(depth: &Depth) -> Vec<f32> {
    let (w, h) = (depth.width, depth.height);
    let valid = |z: f32| z > 0.0 && z.is_finite();
    let sum = Integral::from_fn(w, h, |i| {
        let z = depth.data[i];
        if valid(z) {
            z as f64
        } else {
            0.0
        }
    });
    let count = Integral::from_fn(w, h, |i| valid(depth.data[i]) as u8 as f64);
    let r = SMOOTH_RADIUS;
    let mut out = vec![0.0f32; w * h];
    for y in 0..h {
        let (y0, y1) = (y.saturating_sub(r), (y + r + 1).min(h));
        for x in 0..w {
            if !valid(depth.data[y * w + x]) {
                continue;
            }
            let (x0, x1) = (x.saturating_sub(r), (x + r + 1).min(w));
            let n = count.sum(x0, y0, x1, y1);
            out[y * w + x] = (sum.sum(x0, y0, x1, y1) / n) as f32;
        }
    }
    out
}

/// Compute the depth maps of a frame.
pub fn depth_maps(src: &DepthSource) -> DepthMaps {
    let d = src.depth;
    let (w, h) = (d.width, d.height);
    let zs = smoothed(d);
    let cam = src.camera;
    let p = |x: usize, y: usize| cam.backproject(x as f32, y as f32, zs[y * w + x]);
    let mut m = DepthMaps::empty(w, h);
    if w < 3 || h < 3 {
        return m;
    }
    // Pixels at a depth jump or a hole's edge: a raw 4-neighbour missing or more than
    // JUMP_FRACTION of the depth away. The averaging box would blur such a jump into a
    // steep surface, so no pixel whose box (plus the tangents' one pixel) reaches one gets
    // a normal.
    let ok = |z: f32| z > 0.0 && z.is_finite();
    let jump = Integral::from_fn(w, h, |i| {
        let (x, y) = (i % w, i / w);
        let z = d.data[i];
        if !ok(z) {
            return 0.0;
        }
        let far = |j: usize| !ok(d.data[j]) || (d.data[j] - z).abs() > JUMP_FRACTION * z;
        let edge = (x > 0 && far(i - 1))
            || (x + 1 < w && far(i + 1))
            || (y > 0 && far(i - w))
            || (y + 1 < h && far(i + w));
        edge as u8 as f64
    });
    let r = SMOOTH_RADIUS + 1;
    for y in 1..h - 1 {
        for x in 1..w - 1 {
            let i = y * w + x;
            let z = zs[i];
            let nb = [zs[i - 1], zs[i + 1], zs[i - w], zs[i + w]];
            if z <= 0.0 || nb.iter().any(|&v| v <= 0.0) {
                continue;
            }
            // Depth HOG: the slope of the averaged depth, jumps included.
            let gx = (nb[1] - nb[0]) * 0.5 * cam.fx / z;
            let gy = (nb[3] - nb[2]) * 0.5 * cam.fy / z;
            m.slope[i] = (gx * gx + gy * gy).sqrt().min(MAX_SLOPE);
            let mut a = gy.atan2(gx);
            if a < 0.0 {
                a += std::f32::consts::PI;
            }
            if a >= std::f32::consts::PI {
                a -= std::f32::consts::PI;
            }
            m.slope_bin[i] = slope_bin(a);
            let (x0, y0) = (x.saturating_sub(r), y.saturating_sub(r));
            let (x1, y1) = ((x + r + 1).min(w), (y + r + 1).min(h));
            if jump.sum(x0, y0, x1, y1) > 0.0 {
                continue;
            }
            let (pl, pr, pu, pd) = (p(x - 1, y), p(x + 1, y), p(x, y - 1), p(x, y + 1));
            let tu = [pr[0] - pl[0], pr[1] - pl[1], pr[2] - pl[2]];
            let tv = [pd[0] - pu[0], pd[1] - pu[1], pd[2] - pu[2]];
            let mut n = [
                tu[1] * tv[2] - tu[2] * tv[1],
                tu[2] * tv[0] - tu[0] * tv[2],
                tu[0] * tv[1] - tu[1] * tv[0],
            ];
            let len = (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt();
            if !(len > 0.0 && len.is_finite()) {
                continue;
            }
            // Face the camera: the normal points back along the viewing ray.
            let c = cam.backproject(x as f32, y as f32, z);
            let s = if n[0] * c[0] + n[1] * c[1] + n[2] * c[2] > 0.0 {
                -1.0 / len
            } else {
                1.0 / len
            };
            n = n.map(|v| v * s);
            m.valid[i] = 1.0;
            m.normal_bin[i] = normal_bin(n);
            m.z[i] = d.data[i];
            if let Some(pl) = src.plane {
                m.height_m[i] = pl.height(cam.backproject(x as f32, y as f32, d.data[i]));
            }
        }
    }
    m
}

/// The depth maps of the mirror image (columns reversed), as the training set's mirrored
/// samples see them: the depth mirrored, the principal point mirrored and the plane's x
/// component negated, then computed afresh.
pub fn mirrored_source(
    depth: &Depth,
    camera: Camera,
    plane: Option<Plane>,
) -> (Depth, Camera, Option<Plane>) {
    let (w, h) = (depth.width, depth.height);
    let mut data = Vec::with_capacity(w * h);
    for y in 0..h {
        data.extend(depth.data[y * w..(y + 1) * w].iter().rev());
    }
    let cam = Camera {
        cx: (w as f32 - 1.0) - camera.cx,
        ..camera
    };
    let plane = plane.and_then(|p| {
        let [a, b, c, d] = p.coeffs;
        Plane::new([-a, b, c, d])
    });
    (
        Depth {
            width: w,
            height: h,
            data,
        },
        cam,
        plane,
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn cam() -> Camera {
        Camera {
            fx: 500.0,
            fy: 500.0,
            cx: 31.5,
            cy: 23.5,
        }
    }

    /// Depth of the plane `n·X + d = 0` seen through each pixel.
    fn plane_depth(w: usize, h: usize, n: [f32; 3], d: f32) -> Depth {
        let c = cam();
        let data = (0..w * h)
            .map(|i| {
                let r = [
                    ((i % w) as f32 - c.cx) / c.fx,
                    ((i / w) as f32 - c.cy) / c.fy,
                    1.0,
                ];
                -d / (n[0] * r[0] + n[1] * r[1] + n[2] * r[2])
            })
            .collect();
        Depth {
            width: w,
            height: h,
            data,
        }
    }

    #[test]
    fn a_plane_facing_the_camera_is_frontal_everywhere() {
        let d = plane_depth(64, 48, [0.0, 0.0, -1.0], 1.0);
        let m = depth_maps(&DepthSource {
            depth: &d,
            camera: cam(),
            plane: None,
        });
        for y in 1..47 {
            for x in 1..63 {
                let i = y * 64 + x;
                assert_eq!(m.valid[i], 1.0);
                assert_eq!(m.normal_bin[i], 8, "pixel {x},{y}");
                assert!(m.slope[i] < 1e-3);
                assert!((m.z[i] - 1.0).abs() < 1e-5);
            }
        }
        // The border has no normal.
        assert_eq!(m.valid[0], 0.0);
        assert_eq!(m.normal_bin[5], u8::MAX);
    }

    #[test]
    fn a_tilted_plane_has_its_normal_in_the_sector_of_its_tilt() {
        // Normal tilted 45° towards −x (facing the camera): sector of direction π,
        // atan2(0, −0.707) + π = 2π → sector 7 (the top sector, clamped), and its mirror image
        // tilted towards +x: atan2(0, +0.707) + π = π → sector 4.
        let s = std::f32::consts::FRAC_1_SQRT_2;
        let d = plane_depth(64, 48, [-s, 0.0, -s], 1.0);
        let src = DepthSource {
            depth: &d,
            camera: cam(),
            plane: None,
        };
        let m = depth_maps(&src);
        let i = 24 * 64 + 32;
        assert_eq!(m.normal_bin[i], 7);
        // The slope is |dz/dx| · fx / z = 1 for a 45° plane, along x: orientation 0.
        assert!((m.slope[i] - 1.0).abs() < 0.05, "slope {}", m.slope[i]);
        assert_eq!(m.slope_bin[i], 0);
        let (md, mc, _) = mirrored_source(&d, cam(), None);
        let mm = depth_maps(&DepthSource {
            depth: &md,
            camera: mc,
            plane: None,
        });
        assert_eq!(mm.normal_bin[24 * 64 + 31], 4);
        assert!((mm.slope[24 * 64 + 31] - m.slope[i]).abs() < 1e-3);
    }

    #[test]
    fn height_is_measured_above_the_given_plane_and_depth_jumps_have_no_normal() {
        // A floor 1 m from the camera facing it, with a 0.2 m step (a box face) on the right.
        let mut d = plane_depth(64, 48, [0.0, 0.0, -1.0], 1.0);
        for y in 0..48 {
            for x in 40..64 {
                d.data[y * 64 + x] = 0.8;
            }
        }
        let floor = Plane::new([0.0, 0.0, -1.0, 1.0]).unwrap();
        let m = depth_maps(&DepthSource {
            depth: &d,
            camera: cam(),
            plane: Some(floor),
        });
        assert!((m.height_m[24 * 64 + 50] - 0.2).abs() < 1e-4);
        assert!(m.height_m[24 * 64 + 20].abs() < 1e-4);
        // No normal within the averaging box (plus one pixel) of the jump at columns 39|40,
        // but the depth HOG sees the jump, steep and along x.
        for x in 36..44 {
            assert_eq!(m.valid[24 * 64 + x], 0.0, "column {x}");
        }
        assert_eq!(m.valid[24 * 64 + 44], 1.0);
        assert_eq!(m.valid[24 * 64 + 35], 1.0);
        assert_eq!(m.slope[24 * 64 + 39], MAX_SLOPE);
        assert_eq!(m.slope_bin[24 * 64 + 39], 0);
        // Missing depth gives no normal around it.
        let mut holes = d.clone();
        holes.data[10 * 64 + 10] = 0.0;
        let mh = depth_maps(&DepthSource {
            depth: &holes,
            camera: cam(),
            plane: Some(floor),
        });
        for i in [10 * 64 + 10, 10 * 64 + 11, 9 * 64 + 10] {
            assert_eq!(mh.valid[i], 0.0);
            assert_eq!(mh.z[i], 0.0);
        }
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(64))]
        /// The bins are a partition: every unit normal facing the camera gets exactly the
        /// sector its direction lies in, checked against the angles directly.
        #[test]
        fn normal_bins_match_the_angle_definition(az in 0.0f32..std::f32::consts::TAU, tilt in 0.0f32..1.5) {
            let n = [tilt.sin() * az.cos(), tilt.sin() * az.sin(), -tilt.cos()];
            let b = normal_bin(n) as usize;
            if tilt.to_degrees() <= FRONTAL_DEG - 1e-3 {
                prop_assert_eq!(b, 8);
            } else if tilt.to_degrees() > FRONTAL_DEG + 1e-3 {
                // Direction in [0, 2π) measured from −x (atan2 + π).
                let a = (az + std::f32::consts::PI).rem_euclid(2.0 * std::f32::consts::PI);
                let lo = b as f32 * std::f32::consts::PI / 4.0;
                let hi = lo + std::f32::consts::PI / 4.0;
                let near_edge = (a - lo).abs() < 1e-3 || (a - hi).abs() < 1e-3
                    || !(1e-3..=std::f32::consts::TAU - 1e-3).contains(&a);
                prop_assert!(near_edge || (a >= lo && a < hi), "a {} bin {}", a, b);
            }
        }
    }
}
