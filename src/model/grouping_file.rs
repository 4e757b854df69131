//! `grouping.json`: the learned grouping's logistic model ([`crate::scene::grouping`]),
//! loaded from a model directory beside the detector models. Format:
//!
//! ```json
//! {"format": "depthprior-grouping", "format_version": 1,
//!  "relations": ["concave_fraction", ...], "weights": [..., bias], "threshold": 0.5,
//!  "training": {...}}
//! ```
//! The relation names must be [`RELATIONS`], in order: a file written for another relation
//! vector is refused, never read with the wrong meaning.

use serde_json::{json, Value};

use super::ModelError;
use crate::scene::grouping::{GroupingModel, N_REL, RELATIONS};

/// The file name a model directory holds it under.
pub const GROUPING_FILE: &str = "grouping.json";

/// The `format` value.
pub const GROUPING_FORMAT: &str = "depthprior-grouping";

fn invalid(file: &str, field: &str, message: impl Into<String>) -> ModelError {
    ModelError::Invalid {
        file: file.to_string(),
        field: field.to_string(),
        message: message.into(),
    }
}

/// What a loaded `grouping.json` is, for listings (`GET /v1/models`): the file, its digest
/// and the provenance it holds.
#[derive(Clone, Debug, PartialEq)]
pub struct GroupingInfo {
    /// The file's name, without its directory (the server does not show its paths).
    pub file: String,
    /// SHA-256 of the file's bytes, hex.
    pub sha256: String,
    /// The file's `format_version`.
    pub format_version: u64,
    /// The probability at or above which two patches are one object.
    pub threshold: f32,
    /// The file's `training` object as written (its provenance: the command, the data sets,
    /// the fit); `null` when the file has none.
    pub training: Value,
}

/// Parse a grouping file's bytes; `file` names it in errors.
pub fn parse_grouping(file: &str, bytes: &[u8]) -> Result<GroupingModel, ModelError> {
    parse_grouping_with_info(file, bytes).map(|(m, _)| m)
}

/// Parse a grouping file's bytes, and describe it ([`GroupingInfo`]; its `file` is the last
/// component of `file`).
pub fn parse_grouping_with_info(
    file: &str,
    bytes: &[u8],
) -> Result<(GroupingModel, GroupingInfo), ModelError> {
    let v: Value = serde_json::from_slice(bytes).map_err(|e| ModelError::Parse {
        file: file.to_string(),
        message: e.to_string(),
    })?;
    let m = grouping_of(file, &v)?;
    let info = GroupingInfo {
        file: std::path::Path::new(file)
            .file_name()
            .map_or_else(|| file.to_string(), |n| n.to_string_lossy().into_owned()),
        sha256: super::sha256_hex(bytes),
        // Checked to be 1 above; read, so a later version's listing says its own.
        format_version: v.get("format_version").and_then(Value::as_u64).unwrap_or(0),
        threshold: m.threshold,
        training: v.get("training").cloned().unwrap_or(Value::Null),
    };
    Ok((m, info))
}

/// The model of a parsed grouping file.
fn grouping_of(file: &str, v: &Value) -> Result<GroupingModel, ModelError> {
    if v.get("format").and_then(Value::as_str) != Some(GROUPING_FORMAT) {
        return Err(invalid(
            file,
            "format",
            format!("must be \"{GROUPING_FORMAT}\""),
        ));
    }
    if v.get("format_version").and_then(Value::as_u64) != Some(1) {
        return Err(invalid(file, "format_version", "must be 1"));
    }
    let names: Vec<&str> = v
        .get("relations")
        .and_then(Value::as_array)
        .map(|a| a.iter().filter_map(Value::as_str).collect())
        .unwrap_or_default();
    if names != RELATIONS {
        return Err(invalid(
            file,
            "relations",
            format!("must be the {N_REL} names {RELATIONS:?}, in order (got {names:?})"),
        ));
    }
    let w: Vec<f64> = v
        .get("weights")
        .and_then(Value::as_array)
        .map(|a| a.iter().filter_map(Value::as_f64).collect())
        .unwrap_or_default();
    if w.len() != N_REL + 1 || w.iter().any(|x| !x.is_finite() || x.abs() > 1e4) {
        return Err(invalid(
            file,
            "weights",
            format!(
                "must be {} finite numbers of magnitude at most 1e4, the bias last",
                N_REL + 1
            ),
        ));
    }
    let t = v
        .get("threshold")
        .and_then(Value::as_f64)
        .unwrap_or(f64::NAN);
    if !(t > 0.0 && t < 1.0) {
        return Err(invalid(
            file,
            "threshold",
            "must be a probability in (0, 1)",
        ));
    }
    let mut weights = [0.0f32; N_REL + 1];
    for (o, x) in weights.iter_mut().zip(&w) {
        *o = *x as f32;
    }
    Ok(GroupingModel {
        weights,
        threshold: t as f32,
    })
}

/// The file's JSON, with `training` (its provenance) as given.
pub fn grouping_json(m: &GroupingModel, training: Value) -> Value {
    json!({
        "format": GROUPING_FORMAT,
        "format_version": 1,
        "relations": RELATIONS,
        "weights": m.weights,
        "threshold": m.threshold,
        "training": training,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trips_and_refuses_bad_fields_by_name() {
        let mut weights = [0.0f32; N_REL + 1];
        weights[0] = -3.5;
        weights[N_REL] = 1.25;
        let m = GroupingModel {
            weights,
            threshold: 0.5,
        };
        let v = grouping_json(&m, json!({"frames": 3}));
        let back = parse_grouping("g.json", v.to_string().as_bytes()).unwrap();
        assert_eq!(back, m);
        let bytes = v.to_string();
        let (again, info) = parse_grouping_with_info("dir/g.json", bytes.as_bytes()).unwrap();
        assert_eq!(again, m);
        assert_eq!(info.file, "g.json", "the directory is not shown");
        assert_eq!(info.sha256, crate::model::sha256_hex(bytes.as_bytes()));
        assert_eq!(info.training, json!({"frames": 3}));
        assert_eq!((info.format_version, info.threshold), (1, 0.5));
        let field = |v: Value| match parse_grouping("g.json", v.to_string().as_bytes()) {
            Err(ModelError::Invalid { field, .. }) => field,
            other => panic!("{other:?}"),
        };
        let mut bad = v.clone();
        bad["relations"][0] = json!("something_else");
        assert_eq!(field(bad), "relations");
        let mut bad = v.clone();
        bad["weights"] = json!([1.0, 2.0]);
        assert_eq!(field(bad), "weights");
        let mut bad = v.clone();
        bad["threshold"] = json!(1.0);
        assert_eq!(field(bad), "threshold");
        let mut bad = v.clone();
        bad["format_version"] = json!(2);
        assert_eq!(field(bad), "format_version");
        assert!(matches!(
            parse_grouping("g.json", b"{\"format\": "),
            Err(ModelError::Parse { .. })
        ));
    }
}
