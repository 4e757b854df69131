//! Boosted cascade detector with geometric priors (paper 001).
//! PLACEHOLDER: the boost helper owns this module; `BoostModel`, `search` and
//! `model_file::from_json` are the contract with `model` and `detect`.

pub mod model_file;

use crate::detect::{Candidate, DetectError, DetectParams, FrameFeatures, SearchStats};

/// A trained cascade and its priors.
#[derive(Clone, Debug, PartialEq)]
pub struct BoostModel {
    /// Class name.
    pub class: String,
}

/// Run the cascade over the frame's windows.
pub fn search(
    _model: &BoostModel,
    _feats: &FrameFeatures,
    _params: &DetectParams,
) -> Result<(Vec<Candidate>, SearchStats), DetectError> {
    Ok((Vec::new(), SearchStats::default()))
}
