//! Integral images (summed-area tables) for O(1) box sums.
//! STUB: the raster helper replaces the bodies; the signatures are the contract.

use super::Depth;

/// A summed-area table of `(width + 1) × (height + 1)` f64 entries.
#[derive(Clone, Debug)]
pub struct Integral {
    /// Columns of the source raster.
    pub width: usize,
    /// Rows of the source raster.
    pub height: usize,
    /// `(width + 1) × (height + 1)` prefix sums, row-major; row 0 and column 0 are zero.
    pub data: Vec<f64>,
}

impl Integral {
    /// The table of `values` (`width × height`, row-major).
    pub fn new(_width: usize, _height: usize, _values: &[f32]) -> Integral {
        unimplemented!("raster helper")
    }

    /// Sum over `[x0, x1) × [y0, y1)`; coordinates must be within the raster (`x1 ≤ width`).
    pub fn sum(&self, _x0: usize, _y0: usize, _x1: usize, _y1: usize) -> f64 {
        unimplemented!("raster helper")
    }
}

/// Mean and spread of the valid depth in a box.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DepthStats {
    /// Number of valid pixels.
    pub count: f64,
    /// Pixels in the box.
    pub area: f64,
    /// Mean valid depth, metres (0 if `count == 0`).
    pub mean: f64,
    /// Standard deviation of valid depth, metres (0 if `count < 2`).
    pub std: f64,
}

/// Integral images of the sum, square sum and count of *valid* depth.
#[derive(Clone, Debug)]
pub struct DepthIntegrals {
    /// Σ z over valid pixels.
    pub sum: Integral,
    /// Σ z² over valid pixels.
    pub sum_sq: Integral,
    /// Number of valid pixels.
    pub count: Integral,
}

impl DepthIntegrals {
    /// Build the three tables in one pass.
    pub fn new(_depth: &Depth) -> DepthIntegrals {
        unimplemented!("raster helper")
    }

    /// Statistics of the valid depth in `[x0, x1) × [y0, y1)` (clamped by the caller).
    pub fn stats(&self, _x0: usize, _y0: usize, _x1: usize, _y1: usize) -> DepthStats {
        unimplemented!("raster helper")
    }
}
