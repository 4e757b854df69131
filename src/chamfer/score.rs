//! The oriented chamfer score, paper 000 eqs. 8–10.

use crate::raster::edges::EdgeParams;

/// Settings of the oriented chamfer score.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ChamferParams {
    /// Weight of the orientation term, λ (paper: 0.25).
    pub lambda: f32,
    /// Truncation τ as a fraction of the window height (paper: 0.15).
    pub tau: f32,
    /// Edge detection settings used for frames scored by this model.
    pub edges: EdgeParams,
}

impl Default for ChamferParams {
    fn default() -> Self {
        ChamferParams {
            lambda: 0.25,
            tau: 0.15,
            edges: EdgeParams::default(),
        }
    }
}

/// The parts of one window's oriented chamfer distance.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ChamferScore {
    /// Truncated chamfer term divided by τ, in `[0, 1]`.
    pub cham: f32,
    /// Orientation term, in `[0, 1]`.
    pub orient: f32,
    /// (1 − λ)·cham + λ·orient.
    pub total: f32,
}
