//! Plane geometry of boxes and the pinhole camera.
//!
//! Units: image coordinates are pixels (`f32`, x to the right, y down, pixel centres at
//! integer + 0.5 is *not* assumed: a box `[x0, x1)` covers pixel columns `x0 ..= x1 - 1`).
//! Camera coordinates are metres, x right, y down, z forward (the ROS optical frame).

/// An axis-aligned box in pixels, `xyxy`, half-open: `[x0, x1) × [y0, y1)`.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct BBox {
    /// Left edge, pixels.
    pub x0: f32,
    /// Top edge, pixels.
    pub y0: f32,
    /// Right edge (exclusive), pixels.
    pub x1: f32,
    /// Bottom edge (exclusive), pixels.
    pub y1: f32,
}

impl BBox {
    /// A box from its corners.
    pub fn new(x0: f32, y0: f32, x1: f32, y1: f32) -> Self {
        BBox { x0, y0, x1, y1 }
    }

    /// A box from COCO's `[x, y, width, height]`.
    pub fn from_xywh(x: f32, y: f32, w: f32, h: f32) -> Self {
        BBox {
            x0: x,
            y0: y,
            x1: x + w,
            y1: y + h,
        }
    }

    /// Width in pixels (0 for an empty or inverted box).
    pub fn width(&self) -> f32 {
        (self.x1 - self.x0).max(0.0)
    }

    /// Height in pixels (0 for an empty or inverted box).
    pub fn height(&self) -> f32 {
        (self.y1 - self.y0).max(0.0)
    }

    /// Area in square pixels.
    pub fn area(&self) -> f32 {
        self.width() * self.height()
    }

    /// Centre `(x, y)` in pixels.
    pub fn center(&self) -> (f32, f32) {
        (0.5 * (self.x0 + self.x1), 0.5 * (self.y0 + self.y1))
    }

    /// The box scaled by `gamma` about its centre (paper 000 uses γ = 0.8 for the depth mean).
    pub fn shrink(&self, gamma: f32) -> BBox {
        let (cx, cy) = self.center();
        let hw = 0.5 * self.width() * gamma;
        let hh = 0.5 * self.height() * gamma;
        BBox::new(cx - hw, cy - hh, cx + hw, cy + hh)
    }

    /// Intersection area with `other`, square pixels.
    pub fn intersection(&self, other: &BBox) -> f32 {
        let w = (self.x1.min(other.x1) - self.x0.max(other.x0)).max(0.0);
        let h = (self.y1.min(other.y1) - self.y0.max(other.y0)).max(0.0);
        w * h
    }

    /// Intersection over union, in `[0, 1]`; 0 when both boxes are empty.
    pub fn iou(&self, other: &BBox) -> f32 {
        let inter = self.intersection(other);
        let union = self.area() + other.area() - inter;
        if union <= 0.0 {
            0.0
        } else {
            inter / union
        }
    }

    /// Integer pixel range `[x0, x1) × [y0, y1)` clamped to a `width × height` raster.
    /// Edges are rounded to the nearest pixel boundary.
    pub fn clamp_to_pixels(&self, width: usize, height: usize) -> (usize, usize, usize, usize) {
        let c = |v: f32, hi: usize| -> usize {
            if v.is_nan() || v <= 0.0 {
                0
            } else {
                (v.round() as usize).min(hi)
            }
        };
        let x0 = c(self.x0, width);
        let x1 = c(self.x1, width).max(x0);
        let y0 = c(self.y0, height);
        let y1 = c(self.y1, height).max(y0);
        (x0, y0, x1, y1)
    }
}

/// Pinhole intrinsics in pixels.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Camera {
    /// Focal length along x, pixels.
    pub fx: f32,
    /// Focal length along y, pixels.
    pub fy: f32,
    /// Principal point x, pixels.
    pub cx: f32,
    /// Principal point y, pixels.
    pub cy: f32,
}

/// Why a camera was refused.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum CameraError {
    /// A focal length that is not a finite positive number.
    #[error("{field} must be a finite number > 0 (got {value})")]
    BadFocal {
        /// `fx` or `fy`.
        field: &'static str,
        /// The value given.
        value: f32,
    },
    /// A principal point that is not finite.
    #[error("{field} must be a finite number (got {value})")]
    BadCenter {
        /// `cx` or `cy`.
        field: &'static str,
        /// The value given.
        value: f32,
    },
}

impl Camera {
    /// A camera after checking that focal lengths are finite and positive and the principal
    /// point is finite.
    pub fn new(fx: f32, fy: f32, cx: f32, cy: f32) -> Result<Camera, CameraError> {
        for (field, value) in [("fx", fx), ("fy", fy)] {
            if !(value.is_finite() && value > 0.0) {
                return Err(CameraError::BadFocal { field, value });
            }
        }
        for (field, value) in [("cx", cx), ("cy", cy)] {
            if !value.is_finite() {
                return Err(CameraError::BadCenter { field, value });
            }
        }
        Ok(Camera { fx, fy, cx, cy })
    }

    /// The OpenNI / Kinect default intrinsics for a `width × height` image scaled from 640×480
    /// (fx = fy = 525 at 640 wide).
    pub fn kinect_default(width: usize, height: usize) -> Camera {
        let s = width as f32 / 640.0;
        Camera {
            fx: 525.0 * s,
            fy: 525.0 * s,
            cx: (width as f32 - 1.0) / 2.0,
            cy: (height as f32 - 1.0) / 2.0,
        }
    }

    /// A camera from the intrinsics a caller gave, the rest defaulted for a `width × height`
    /// image, and the names of the defaulted values (in the order `fx`, `fy`, `cx`, `cy`).
    ///
    /// Defaults: a missing focal length is the other one when that was given (square pixels),
    /// else the [`Camera::kinect_default`] focal length; a missing principal point coordinate
    /// is the image centre. The result is checked as by [`Camera::new`].
    pub fn with_defaults(
        given: PartialCamera,
        width: usize,
        height: usize,
    ) -> Result<(Camera, Vec<&'static str>), CameraError> {
        // Check what was given first, so that an error names the value the caller sent.
        for (field, value) in [("fx", given.fx), ("fy", given.fy)] {
            if let Some(value) = value.filter(|v| !(v.is_finite() && *v > 0.0)) {
                return Err(CameraError::BadFocal { field, value });
            }
        }
        let d = Camera::kinect_default(width, height);
        let fx = given.fx.or(given.fy).unwrap_or(d.fx);
        let fy = given.fy.or(given.fx).unwrap_or(d.fy);
        let cx = given.cx.unwrap_or(d.cx);
        let cy = given.cy.unwrap_or(d.cy);
        let defaulted = [
            ("fx", given.fx),
            ("fy", given.fy),
            ("cx", given.cx),
            ("cy", given.cy),
        ]
        .into_iter()
        .filter(|(_, v)| v.is_none())
        .map(|(name, _)| name)
        .collect();
        Ok((Camera::new(fx, fy, cx, cy)?, defaulted))
    }

    /// Back-project pixel `(u, v)` at depth `z` metres to camera coordinates, metres.
    pub fn backproject(&self, u: f32, v: f32, z: f32) -> [f32; 3] {
        [(u - self.cx) * z / self.fx, (v - self.cy) * z / self.fy, z]
    }
}

/// The intrinsics a caller gave; `None` = not given (see [`Camera::with_defaults`]).
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct PartialCamera {
    /// Focal length along x, pixels.
    pub fx: Option<f32>,
    /// Focal length along y, pixels.
    pub fy: Option<f32>,
    /// Principal point x, pixels.
    pub cx: Option<f32>,
    /// Principal point y, pixels.
    pub cy: Option<f32>,
}

/// A plane `a·x + b·y + c·z + d = 0` in camera coordinates, with `(a, b, c)` a unit normal
/// pointing *up*, away from the support surface, so that [`Plane::height`] is positive above it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Plane {
    /// Unit normal and offset `[a, b, c, d]`.
    pub coeffs: [f32; 4],
}

impl Plane {
    /// A plane from raw coefficients; normalises the normal. `None` if the normal is zero or
    /// any coefficient is not finite.
    pub fn new(coeffs: [f32; 4]) -> Option<Plane> {
        if coeffs.iter().any(|c| !c.is_finite()) {
            return None;
        }
        let n = (coeffs[0] * coeffs[0] + coeffs[1] * coeffs[1] + coeffs[2] * coeffs[2]).sqrt();
        if n < 1e-9 {
            return None;
        }
        Some(Plane {
            coeffs: coeffs.map(|c| c / n),
        })
    }

    /// The floor seen by a camera `height_m` above it, pitched down by `pitch_deg`
    /// (0 = looking horizontally). Camera y points down, so "up" is −y at zero pitch.
    pub fn from_camera_height(height_m: f32, pitch_deg: f32) -> Option<Plane> {
        if !(height_m.is_finite() && pitch_deg.is_finite()) {
            return None;
        }
        let p = pitch_deg.to_radians();
        // Up vector in camera coordinates for a camera pitched down by p: at p = 0 it is −y;
        // looking straight down (p = 90°) it points back at the camera, −z.
        let up = [0.0, -p.cos(), -p.sin()];
        // The camera centre (origin) is height_m above the plane: n·0 + d = height_m.
        Plane::new([up[0], up[1], up[2], height_m])
    }

    /// The same plane oriented as estimated planes are: the camera centre above it (`d > 0`),
    /// or, for a plane through the camera, the normal toward camera −y. A plane given with its
    /// normal pointing down (every height negative) comes back pointing up.
    pub fn facing_camera(self) -> Plane {
        let c = self.coeffs;
        let flip = if c[3].abs() > 1e-6 {
            c[3] < 0.0
        } else {
            c[1] > 0.0
        };
        if flip {
            Plane {
                coeffs: c.map(|v| -v),
            }
        } else {
            self
        }
    }

    /// Signed distance of a camera-frame point from the plane, metres (positive above).
    pub fn height(&self, p: [f32; 3]) -> f32 {
        let [a, b, c, d] = self.coeffs;
        a * p[0] + b * p[1] + c * p[2] + d
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn facing_camera_turns_a_plane_pointing_down_up() {
        let up = Plane::from_camera_height(0.8, 40.0).unwrap();
        assert_eq!(up.facing_camera(), up);
        let down = Plane {
            coeffs: up.coeffs.map(|c| -c),
        };
        assert_eq!(down.facing_camera(), up);
        assert!(down.height([0.0; 3]) < 0.0 && up.height([0.0; 3]) > 0.0);
        // Through the camera: the normal toward camera −y.
        let through = Plane::new([0.0, 1.0, 0.0, 0.0]).unwrap().facing_camera();
        assert_eq!(through.coeffs, [0.0, -1.0, 0.0, 0.0]);
    }

    #[test]
    fn iou_of_identical_and_disjoint() {
        let a = BBox::new(0.0, 0.0, 10.0, 10.0);
        assert_eq!(a.iou(&a), 1.0);
        assert_eq!(a.iou(&BBox::new(20.0, 20.0, 30.0, 30.0)), 0.0);
        let b = BBox::new(5.0, 0.0, 15.0, 10.0);
        assert!((a.iou(&b) - 50.0 / 150.0).abs() < 1e-6);
    }

    #[test]
    fn camera_rejects_bad_focal() {
        assert!(Camera::new(0.0, 1.0, 0.0, 0.0).is_err());
        assert!(Camera::new(1.0, -1.0, 0.0, 0.0).is_err());
        assert!(Camera::new(f32::NAN, 1.0, 0.0, 0.0).is_err());
        assert!(Camera::new(1.0, 1.0, f32::INFINITY, 0.0).is_err());
        assert!(Camera::new(525.0, 525.0, 319.5, 239.5).is_ok());
    }

    #[test]
    fn a_missing_focal_length_is_the_given_one() {
        let only_fx = PartialCamera {
            fx: Some(615.0),
            ..Default::default()
        };
        let (c, defaulted) = Camera::with_defaults(only_fx, 640, 480).unwrap();
        assert_eq!((c.fx, c.fy), (615.0, 615.0));
        assert_eq!(defaulted, ["fy", "cx", "cy"]);
        let only_fy = PartialCamera {
            fy: Some(600.0),
            ..Default::default()
        };
        let (c, defaulted) = Camera::with_defaults(only_fy, 640, 480).unwrap();
        assert_eq!((c.fx, c.fy), (600.0, 600.0));
        assert_eq!(defaulted, ["fx", "cx", "cy"]);
        // Nothing given: the Kinect default for the width, the image centre.
        let (c, defaulted) = Camera::with_defaults(PartialCamera::default(), 320, 240).unwrap();
        assert_eq!(c, Camera::kinect_default(320, 240));
        assert_eq!(defaulted, ["fx", "fy", "cx", "cy"]);
        // Everything given: nothing defaulted, and the values are checked.
        let all = PartialCamera {
            fx: Some(500.0),
            fy: Some(510.0),
            cx: Some(300.0),
            cy: Some(200.0),
        };
        let (c, defaulted) = Camera::with_defaults(all, 640, 480).unwrap();
        assert_eq!(c, Camera::new(500.0, 510.0, 300.0, 200.0).unwrap());
        assert!(defaulted.is_empty());
        let bad = PartialCamera {
            fx: Some(-1.0),
            ..Default::default()
        };
        assert!(Camera::with_defaults(bad, 640, 480).is_err());
        let bad_fy = PartialCamera {
            fy: Some(0.0),
            ..Default::default()
        };
        assert_eq!(
            Camera::with_defaults(bad_fy, 640, 480),
            Err(CameraError::BadFocal {
                field: "fy",
                value: 0.0
            })
        );
    }

    #[test]
    fn floor_from_camera_height() {
        let pl = Plane::from_camera_height(1.0, 0.0).unwrap();
        // The camera origin is 1 m above the floor; a point 1 m below the camera is on it.
        assert!((pl.height([0.0, 0.0, 0.0]) - 1.0).abs() < 1e-6);
        assert!(pl.height([0.0, 1.0, 3.0]).abs() < 1e-6);
        // Looking straight down from 1 m: the point 1 m ahead on the optical axis is the floor.
        let down = Plane::from_camera_height(1.0, 90.0).unwrap();
        assert!(down.height([0.0, 0.0, 1.0]).abs() < 1e-6);
        // Pitched down 30°: the optical axis meets the floor at range h / sin(30°) = 2 m.
        let tilt = Plane::from_camera_height(1.0, 30.0).unwrap();
        assert!(tilt.height([0.0, 0.0, 2.0]).abs() < 1e-5);
        assert!(
            tilt.height([0.0, 0.0, 1.0]) > 0.0,
            "nearer points on the axis are above the floor"
        );
    }
}
