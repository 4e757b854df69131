//! Window enumeration and scoring for chamfer models.

use super::{Candidate, DetectError, DetectParams, FrameFeatures, SearchStats};
use crate::chamfer::ChamferModel;

/// Search all windows of all templates of one chamfer model.
pub fn chamfer_search(
    _model: &ChamferModel,
    _feats: &FrameFeatures,
    _params: &DetectParams,
) -> Result<(Vec<Candidate>, SearchStats), DetectError> {
    Ok((Vec::new(), SearchStats::default()))
}
