//! Chamfer model file format.
use crate::model::{LoadedModel, ModelError};
/// Parse.
pub fn from_json(
    file: &str,
    _v: serde_json::Value,
    _sha256: String,
) -> Result<LoadedModel, ModelError> {
    Err(ModelError::Invalid {
        file: file.to_string(),
        field: "kind".into(),
        message: "todo".into(),
    })
}
