//! Decoding of uploaded images and depth maps, with hard limits checked before allocation.
//! STUB: the raster helper replaces the bodies; the signatures are the contract.

use super::Depth;

/// Hard limits applied to every decode.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Limits {
    /// Largest accepted `width × height`.
    pub max_pixels: u64,
    /// Largest accepted encoded size in bytes.
    pub max_bytes: usize,
}

impl Default for Limits {
    fn default() -> Self {
        Limits {
            max_pixels: 16 * 1024 * 1024,
            max_bytes: 64 * 1024 * 1024,
        }
    }
}

/// How to turn a depth file into metres.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct DepthSpec {
    /// Metres per unit for integer depth (16-bit PNG, uint16 `.npy`). `None` = 0.001 (ROS 16UC1 mm).
    pub depth_scale: Option<f32>,
    /// Stereo baseline in metres: when set, the file holds *disparity* in pixels and
    /// z = fx · baseline / d.
    pub baseline_m: Option<f32>,
    /// Focal length in pixels, needed for disparity.
    pub fx: Option<f32>,
}

/// Why an upload could not be decoded. Every message names the field and the limit.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum DecodeError {
    /// Placeholder.
    #[error("{field}: {message}")]
    Invalid {
        /// `image` or `depth`.
        field: &'static str,
        /// What is wrong.
        message: String,
    },
}

/// Decode an 8-bit image (PNG, JPEG, PGM/PPM, TIFF; grey or colour) to RGB.
pub fn decode_image(_bytes: &[u8], _limits: &Limits) -> Result<image::RgbImage, DecodeError> {
    unimplemented!("raster helper")
}

/// Decode a depth map (16-bit PNG, 32-bit float TIFF, `.npy`, PFM disparity) to metres.
pub fn decode_depth(
    _bytes: &[u8],
    _spec: &DepthSpec,
    _limits: &Limits,
) -> Result<Depth, DecodeError> {
    unimplemented!("raster helper")
}
