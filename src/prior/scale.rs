//! Scale prior.
/// Which form.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PriorForm {
    /// The Gaussian density, as paper 000.
    Density,
    /// exp(-z²/2).
    PeakNormalized,
}
/// placeholder
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ScalePrior;
