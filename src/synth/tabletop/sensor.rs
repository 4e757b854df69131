//! Depth sensor models of the table-top frames ([`super::TabletopConfig::sensor`]), each
//! deterministic by the frame's seed and applied to the exact depth of the ray caster.
//!
//! The constants are our choices, picked to look like the sensor families' published
//! behaviour in kind and order of magnitude, not fitted to any device:
//! - [`Sensor::Basic`]: σ = 0.0015 z² Gaussian noise, 2–5 small elliptical holes and 0.2 %
//!   dropouts: the frames until session 18, draw for draw.
//! - [`Sensor::Kinect`] (structured light): σ = 0.0015 z² noise, then the depth snapped to the
//!   disparity grid of a projector–camera pair with baseline [`KINECT_BASELINE_M`] (7.5 cm)
//!   and focal length [`KINECT_FOCAL_PX`] (580 px), in steps of 1/[`KINECT_SUBPIXEL`] px
//!   (about 2.9 mm at 1 m, 11 mm at 2 m); the same small holes as `Basic`.
//! - [`Sensor::Stereo`] (active stereo, RealSense-like): σ = [`STEREO_NOISE_K`] · z² noise; a
//!   hole wherever the image has no texture to match (the range of the noise-free grey
//!   levels in a 5 × 5 window below [`STEREO_TEXTURE_MIN`]); flying pixels: at a depth edge
//!   (a neighbour more than [`EDGE_STEP_M`] nearer or farther) half of the pixels take a
//!   depth between the near and the far side.
//! - [`Sensor::Tof`] (time of flight): σ = [`TOF_NOISE_K`] · z noise and multipath: light
//!   that bounces off one surface of a concave corner onto the other arrives late, so depth
//!   reads long by up to [`TOF_MULTIPATH_M`] (1.5 cm), falling off as exp(−d / 2 cm) with the
//!   distance `d` to the corner (where an object meets the table or the box it stands on).
//! - [`Sensor::Mixed`]: one of Kinect, stereo and ToF per frame, drawn from the frame seed.

use crate::synth::Rng;

/// Baseline of the Kinect-like structured-light model, metres.
pub const KINECT_BASELINE_M: f32 = 0.075;
/// Focal length of the Kinect-like model's disparity, pixels.
pub const KINECT_FOCAL_PX: f32 = 580.0;
/// Disparity steps per pixel of the Kinect-like model.
pub const KINECT_SUBPIXEL: f32 = 8.0;
/// Stereo depth noise: σ = `STEREO_NOISE_K` · z², metres.
pub const STEREO_NOISE_K: f32 = 0.002;
/// Least grey-level range in a 5 × 5 window that stereo matches (below it: a hole).
pub const STEREO_TEXTURE_MIN: f32 = 6.0;
/// A depth step larger than this between neighbours is a depth edge, metres.
pub const EDGE_STEP_M: f32 = 0.02;
/// Time-of-flight depth noise: σ = `TOF_NOISE_K` · z, metres.
pub const TOF_NOISE_K: f32 = 0.002;
/// Largest multipath bias of the time-of-flight model, at a concave corner, metres.
pub const TOF_MULTIPATH_M: f32 = 0.015;
/// Fall-off distance of the multipath bias from the corner, metres.
pub const TOF_MULTIPATH_FALLOFF_M: f32 = 0.02;

/// Which depth sensor a table-top frame imitates.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Default)]
pub enum Sensor {
    /// σ ∝ z² noise and a few small holes (the frames until session 18).
    #[default]
    Basic,
    /// Structured light: σ ∝ z² and disparity quantisation.
    Kinect,
    /// Active stereo: holes on textureless surfaces, flying pixels at depth edges.
    Stereo,
    /// Time of flight: σ ∝ z and multipath bias near concave corners.
    Tof,
    /// Kinect, stereo or time of flight, drawn per frame.
    Mixed,
}

impl Sensor {
    /// Every model, in the order of [`Sensor::name`]'s list.
    pub const ALL: [Sensor; 5] = [
        Sensor::Basic,
        Sensor::Kinect,
        Sensor::Stereo,
        Sensor::Tof,
        Sensor::Mixed,
    ];

    /// Its name on the command line: `basic`, `kinect`, `stereo`, `tof`, `mixed`.
    pub fn name(self) -> &'static str {
        match self {
            Sensor::Basic => "basic",
            Sensor::Kinect => "kinect",
            Sensor::Stereo => "stereo",
            Sensor::Tof => "tof",
            Sensor::Mixed => "mixed",
        }
    }

    /// The model a frame uses: [`Sensor::Mixed`] draws one of the three.
    pub(super) fn for_frame(self, rng: &mut Rng) -> Sensor {
        match self {
            Sensor::Mixed => [Sensor::Kinect, Sensor::Stereo, Sensor::Tof][rng.int(0, 2) as usize],
            s => s,
        }
    }
}

/// Kinect-like: noise σ ∝ z², then the depth snapped to the disparity grid.
pub(super) fn kinect(depth: &mut [f32], rng: &mut Rng) {
    let fb = KINECT_FOCAL_PX * KINECT_BASELINE_M;
    for z in depth.iter_mut().filter(|z| **z > 0.0) {
        let noisy = *z + super::TABLETOP_DEPTH_NOISE_K * *z * *z * rng.gauss();
        let steps = (KINECT_SUBPIXEL * fb / noisy.max(0.05)).round();
        *z = if steps >= 1.0 {
            KINECT_SUBPIXEL * fb / steps
        } else {
            0.0
        };
    }
}

/// Whether depth `z` lies on the Kinect-like model's disparity grid (within `tol` steps).
pub fn on_kinect_grid(z: f32, tol: f32) -> bool {
    let steps = KINECT_SUBPIXEL * KINECT_FOCAL_PX * KINECT_BASELINE_M / z;
    (steps - steps.round()).abs() <= tol
}

/// The grey-level range in the 5 × 5 window around pixel `i` of the `w × h` image `gray`.
pub fn texture(gray: &[f32], w: usize, h: usize, i: usize) -> f32 {
    let (x, y) = (i % w, i / w);
    let (mut lo, mut hi) = (f32::INFINITY, f32::NEG_INFINITY);
    for yy in y.saturating_sub(2)..(y + 3).min(h) {
        for xx in x.saturating_sub(2)..(x + 3).min(w) {
            let g = gray[yy * w + xx];
            lo = lo.min(g);
            hi = hi.max(g);
        }
    }
    hi - lo
}

/// Whether pixel `i` of the exact depth `z` is at a depth edge: an 8-neighbour with depth
/// more than [`EDGE_STEP_M`] away (a missing neighbour does not count). Returns the nearest
/// and farthest depth of the 3 × 3 window if it is.
pub fn depth_edge(z: &[f32], w: usize, h: usize, i: usize) -> Option<(f32, f32)> {
    let (x, y) = (i % w, i / w);
    if z[i] <= 0.0 {
        return None;
    }
    let (mut lo, mut hi) = (z[i], z[i]);
    for yy in y.saturating_sub(1)..(y + 2).min(h) {
        for xx in x.saturating_sub(1)..(x + 2).min(w) {
            let v = z[yy * w + xx];
            if v > 0.0 {
                lo = lo.min(v);
                hi = hi.max(v);
            }
        }
    }
    (hi - lo > EDGE_STEP_M).then_some((lo, hi))
}

/// RealSense-like stereo on the `w × h` exact depth, with the noise-free grey image `gray`.
pub(super) fn stereo(depth: &mut [f32], gray: &[f32], w: usize, h: usize, rng: &mut Rng) {
    let exact = depth.to_vec();
    for i in 0..depth.len() {
        if exact[i] <= 0.0 {
            continue;
        }
        let mut z = exact[i];
        if let Some((near, far)) = depth_edge(&exact, w, h, i) {
            if rng.chance(0.5) {
                z = near + rng.range(0.2, 0.8) * (far - near);
            }
        }
        z += STEREO_NOISE_K * z * z * rng.gauss();
        depth[i] = if texture(gray, w, h, i) < STEREO_TEXTURE_MIN {
            0.0
        } else {
            z
        };
    }
}

/// Time-of-flight-like: multipath bias from `corner` (each pixel's distance to the nearest
/// concave corner, metres; infinite where there is none) and noise σ ∝ z.
pub(super) fn tof(depth: &mut [f32], corner: &[f32], rng: &mut Rng) {
    for (z, d) in depth.iter_mut().zip(corner) {
        if *z <= 0.0 {
            continue;
        }
        let bias = TOF_MULTIPATH_M * (-d / TOF_MULTIPATH_FALLOFF_M).exp();
        *z += bias + TOF_NOISE_K * *z * rng.gauss();
    }
}
