//! Rasters: grey images and depth maps, their decoding with hard limits, integral images,
//! edges with orientation, and the distance transform with nearest-edgel labels.
//!
//! Nothing here does I/O: decoders take bytes.

pub mod decode;
pub mod dt;
pub mod edges;
pub mod integral;
/// COCO run-length encoding of binary masks, as pycocotools' `mask.encode` writes it.
pub mod rle;
pub mod silhouette;

use crate::geometry::Camera;

/// A single-channel grey image, intensities in `[0, 255]`, row-major.
#[derive(Clone, Debug, PartialEq)]
pub struct Gray {
    /// Columns.
    pub width: usize,
    /// Rows.
    pub height: usize,
    /// `width × height` intensities, row-major.
    pub data: Vec<f32>,
}

impl Gray {
    /// A constant image.
    pub fn filled(width: usize, height: usize, value: f32) -> Gray {
        Gray {
            width,
            height,
            data: vec![value; width * height],
        }
    }

    /// Intensity at column `x`, row `y`.
    ///
    /// # Panics
    /// If `(x, y)` is outside the image.
    #[inline]
    pub fn at(&self, x: usize, y: usize) -> f32 {
        self.data[y * self.width + x]
    }

    /// From an 8-bit RGB image, by ITU-R BT.601 luma.
    pub fn from_rgb(rgb: &image::RgbImage) -> Gray {
        let (w, h) = rgb.dimensions();
        let data = rgb
            .pixels()
            .map(|p| 0.299 * p[0] as f32 + 0.587 * p[1] as f32 + 0.114 * p[2] as f32)
            .collect();
        Gray {
            width: w as usize,
            height: h as usize,
            data,
        }
    }
}

/// A depth map in metres, row-major, aligned pixel for pixel with its image.
///
/// Every invalid input value (0, NaN, ±inf, negative, out of the sensor range) is stored as
/// `0.0`, so "missing" is exactly `!(z > 0.0)`; see [`Depth::is_valid`].
#[derive(Clone, Debug, PartialEq)]
pub struct Depth {
    /// Columns.
    pub width: usize,
    /// Rows.
    pub height: usize,
    /// `width × height` depths in metres; `0.0` = missing.
    pub data: Vec<f32>,
}

/// Depths outside `[MIN_DEPTH_M, MAX_DEPTH_M]` are treated as missing.
pub const MIN_DEPTH_M: f32 = 0.05;
/// See [`MIN_DEPTH_M`].
pub const MAX_DEPTH_M: f32 = 100.0;

impl Depth {
    /// A depth map from raw metres; every invalid value becomes missing (`0.0`).
    pub fn from_metres(width: usize, height: usize, mut data: Vec<f32>) -> Depth {
        assert_eq!(data.len(), width * height, "depth buffer size");
        for z in &mut data {
            if !Depth::is_valid(*z) {
                *z = 0.0;
            }
        }
        Depth {
            width,
            height,
            data,
        }
    }

    /// A map with no valid depth at all.
    pub fn missing(width: usize, height: usize) -> Depth {
        Depth {
            width,
            height,
            data: vec![0.0; width * height],
        }
    }

    /// Whether a raw value is a usable depth in metres.
    #[inline]
    pub fn is_valid(z: f32) -> bool {
        z.is_finite() && (MIN_DEPTH_M..=MAX_DEPTH_M).contains(&z)
    }

    /// Depth at column `x`, row `y` (`0.0` = missing).
    ///
    /// # Panics
    /// If `(x, y)` is outside the map.
    #[inline]
    pub fn at(&self, x: usize, y: usize) -> f32 {
        self.data[y * self.width + x]
    }

    /// Fraction of pixels with valid depth.
    pub fn valid_fraction(&self) -> f32 {
        if self.data.is_empty() {
            return 0.0;
        }
        self.data.iter().filter(|z| **z > 0.0).count() as f32 / self.data.len() as f32
    }
}

/// One RGB-D observation: what a request or a dataset frame carries into the detector.
#[derive(Clone, Debug)]
pub struct Frame {
    /// The intensity image.
    pub gray: Gray,
    /// The aligned depth map, if any. Its size equals the image's.
    pub depth: Option<Depth>,
    /// Pinhole intrinsics.
    pub camera: Camera,
}

/// Why a frame could not be assembled.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum FrameError {
    /// Depth and image sizes differ.
    #[error("depth is {depth_w}x{depth_h} but image is {image_w}x{image_h}: depth must be aligned pixel for pixel with the image")]
    SizeMismatch {
        /// Image columns.
        image_w: usize,
        /// Image rows.
        image_h: usize,
        /// Depth columns.
        depth_w: usize,
        /// Depth rows.
        depth_h: usize,
    },
}

impl Frame {
    /// A frame after checking that the depth map (if any) matches the image size.
    pub fn new(gray: Gray, depth: Option<Depth>, camera: Camera) -> Result<Frame, FrameError> {
        if let Some(d) = &depth {
            if d.width != gray.width || d.height != gray.height {
                return Err(FrameError::SizeMismatch {
                    image_w: gray.width,
                    image_h: gray.height,
                    depth_w: d.width,
                    depth_h: d.height,
                });
            }
        }
        Ok(Frame {
            gray,
            depth,
            camera,
        })
    }
}
