//! On-disk format of boosted models (`kind: "boost"`).
//! PLACEHOLDER: the boost helper owns this file.

use crate::model::{LoadedModel, ModelError};

/// Parse a `kind: "boost"` model document.
pub fn from_json(
    file: &str,
    _v: serde_json::Value,
    _sha256: String,
) -> Result<LoadedModel, ModelError> {
    Err(ModelError::Invalid {
        file: file.to_string(),
        field: "kind".into(),
        message: "boosted models are not supported by this build yet".into(),
    })
}
