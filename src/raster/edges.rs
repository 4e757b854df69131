//! Edge maps with orientation modulo π: Canny-style intensity edges and depth discontinuities.
//! STUB: the raster helper replaces the bodies; the signatures are the contract.

use super::{Depth, Gray};

/// Edge detector settings.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EdgeParams {
    /// Gaussian smoothing σ in pixels before the gradient.
    pub sigma: f32,
    /// Hysteresis low threshold on gradient magnitude (grey levels per pixel).
    pub low: f32,
    /// Hysteresis high threshold on gradient magnitude.
    pub high: f32,
    /// Also mark depth discontinuities as edges.
    pub depth_edges: bool,
    /// A depth jump between 4-neighbours larger than `depth_jump_m + depth_jump_rel · z` is a
    /// discontinuity (metres, and a fraction of depth).
    pub depth_jump_m: f32,
    /// See `depth_jump_m`.
    pub depth_jump_rel: f32,
}

impl Default for EdgeParams {
    fn default() -> Self {
        EdgeParams {
            sigma: 1.0,
            low: 20.0,
            high: 40.0,
            depth_edges: true,
            depth_jump_m: 0.02,
            depth_jump_rel: 0.03,
        }
    }
}

/// A binary edge map with an orientation at each edgel.
#[derive(Clone, Debug, PartialEq)]
pub struct EdgeMap {
    /// Columns.
    pub width: usize,
    /// Rows.
    pub height: usize,
    /// 1 at an edgel, 0 elsewhere.
    pub edges: Vec<u8>,
    /// Orientation of the gradient modulo π, radians in `[0, π)`; meaningful only at edgels.
    pub orientation: Vec<f32>,
}

/// Intensity edges (and, if enabled and given, depth edges) of a frame.
pub fn detect_edges(_gray: &Gray, _depth: Option<&Depth>, _params: &EdgeParams) -> EdgeMap {
    unimplemented!("raster helper")
}
