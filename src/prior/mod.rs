//! Priors from depth: the scale prior of paper 000 and the size / height / spread priors of
//! paper 001. Pure arithmetic on statistics that `raster::integral` provides in O(1).

pub mod geometric;
pub mod scale;

pub use scale::{PriorForm, ScalePrior};

/// Which image dimension a size prior measures.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SizeDimension {
    /// The box height.
    Height,
    /// The box width.
    Width,
}

/// A Gaussian prior on a class's real size, metres.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SizePrior {
    /// Which box dimension it measures.
    pub dimension: SizeDimension,
    /// Mean real size μ_s, metres.
    pub mu_m: f32,
    /// Standard deviation σ_s, metres (the class's spread, not one instance's).
    pub sigma_m: f32,
}
