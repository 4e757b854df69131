//! `fusion.json`: the learned fusion of an image model with the shape family
//! ([`super::fusion`]), loaded from a model directory beside the models. Format:
//!
//! ```json
//! {"format": "depthprior-fusion", "format_version": 1,
//!  "terms": ["image_logit", ...], "shape": "shared", "l2": 1.0,
//!  "classes": {"mug": {"bias": -1.2, "weights": [...]}, ...},
//!  "training": {...}}
//! ```
//! The term names must be [`TERMS`], in order: a file written for another term vector is
//! refused, never read with the wrong meaning. Every bad field is refused with the file and
//! the field named.

use std::collections::BTreeMap;

use serde_json::{json, Value};

use super::fusion::{ClassFusion, FusionShape, LearnedFusion, N_TERMS, TERMS};
use super::ModelError;

/// The file name a model directory holds it under.
pub const FUSION_FILE: &str = "fusion.json";

/// The `format` value.
pub const FUSION_FORMAT: &str = "depthprior-fusion";

/// A weight or bias larger than this in magnitude is refused.
pub const MAX_WEIGHT: f64 = 1e3;

fn invalid(file: &str, field: &str, message: impl Into<String>) -> ModelError {
    ModelError::Invalid {
        file: file.to_string(),
        field: field.to_string(),
        message: message.into(),
    }
}

fn finite(v: Option<&Value>) -> Option<f64> {
    v.and_then(Value::as_f64)
        .filter(|x| x.is_finite() && x.abs() <= MAX_WEIGHT)
}

/// Parse a fusion file's bytes; `file` names it in errors.
pub fn parse_fusion(file: &str, bytes: &[u8]) -> Result<LearnedFusion, ModelError> {
    let v: Value = serde_json::from_slice(bytes).map_err(|e| ModelError::Parse {
        file: file.to_string(),
        message: e.to_string(),
    })?;
    if v.get("format").and_then(Value::as_str) != Some(FUSION_FORMAT) {
        return Err(invalid(
            file,
            "format",
            format!("must be \"{FUSION_FORMAT}\""),
        ));
    }
    if v.get("format_version").and_then(Value::as_u64) != Some(1) {
        return Err(invalid(file, "format_version", "must be 1"));
    }
    let names: Vec<&str> = v
        .get("terms")
        .and_then(Value::as_array)
        .map(|a| a.iter().filter_map(Value::as_str).collect())
        .unwrap_or_default();
    if names != TERMS {
        return Err(invalid(
            file,
            "terms",
            format!("must be the {N_TERMS} names {TERMS:?}, in order (got {names:?})"),
        ));
    }
    let shape = v
        .get("shape")
        .and_then(Value::as_str)
        .and_then(FusionShape::parse)
        .ok_or_else(|| {
            invalid(
                file,
                "shape",
                "must be \"shared\", \"per-class\" or \"bayes\"",
            )
        })?;
    let l2 = v
        .get("l2")
        .and_then(Value::as_f64)
        .filter(|x| *x > 0.0 && x.is_finite())
        .ok_or_else(|| invalid(file, "l2", "must be a positive number"))?;
    let Some(cm) = v.get("classes").and_then(Value::as_object) else {
        return Err(invalid(file, "classes", "must be an object by class name"));
    };
    if cm.is_empty() {
        return Err(invalid(file, "classes", "must name at least one class"));
    }
    let mut classes = BTreeMap::new();
    for (name, c) in cm {
        let field = |f: &str| format!("classes.{name}.{f}");
        let bias = finite(c.get("bias")).ok_or_else(|| {
            invalid(
                file,
                &field("bias"),
                format!("must be a finite number of magnitude at most {MAX_WEIGHT}"),
            )
        })?;
        let w: Vec<Option<f64>> = c
            .get("weights")
            .and_then(Value::as_array)
            .map(|a| a.iter().map(|x| finite(Some(x))).collect())
            .unwrap_or_default();
        if w.len() != N_TERMS || w.iter().any(Option::is_none) {
            return Err(invalid(
                file,
                &field("weights"),
                format!(
                    "must be {N_TERMS} finite numbers of magnitude at most {MAX_WEIGHT}, one per term"
                ),
            ));
        }
        let mut weights = [0.0f32; N_TERMS];
        for (o, x) in weights.iter_mut().zip(w.into_iter().flatten()) {
            *o = x as f32;
        }
        classes.insert(
            name.clone(),
            ClassFusion {
                bias: bias as f32,
                weights,
            },
        );
    }
    Ok(LearnedFusion {
        classes,
        shape,
        l2: l2 as f32,
    })
}

/// The file's JSON, with `training` (its provenance) as given.
pub fn fusion_json(f: &LearnedFusion, training: Value) -> Value {
    json!({
        "format": FUSION_FORMAT,
        "format_version": 1,
        "terms": TERMS,
        "shape": f.shape.name(),
        "l2": f.l2,
        "classes": f.classes.iter().map(|(c, w)| (c.clone(), json!({"bias": w.bias, "weights": w.weights}))).collect::<serde_json::Map<_, _>>(),
        "training": training,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample() -> LearnedFusion {
        let mut classes = BTreeMap::new();
        classes.insert(
            "mug".to_string(),
            ClassFusion {
                bias: -1.0,
                weights: [1.0, 0.5, 0.25, -0.5, 0.1, 0.0],
            },
        );
        LearnedFusion {
            classes,
            shape: FusionShape::Shared,
            l2: 1.0,
        }
    }

    #[test]
    fn round_trips() {
        let f = sample();
        let doc = fusion_json(&f, json!({"folds": 5}));
        assert_eq!(parse_fusion("f", doc.to_string().as_bytes()).unwrap(), f);
    }

    #[test]
    fn every_bad_field_is_named_with_the_file() {
        let good = fusion_json(&sample(), Value::Null);
        let cases: Vec<(&str, Value)> = vec![
            ("format", json!("other")),
            ("format_version", json!(2)),
            ("terms", json!(["image_logit"])),
            ("shape", json!("diagonal")),
            ("l2", json!(-1.0)),
            ("classes", json!({})),
            (
                "classes.mug.bias",
                json!({"mug": {"bias": "x", "weights": [0, 0, 0, 0, 0, 0]}}),
            ),
            (
                "classes.mug.weights",
                json!({"mug": {"bias": 0, "weights": [0, 0, 0]}}),
            ),
            (
                "classes.mug.weights",
                json!({"mug": {"bias": 0, "weights": [0, 0, 0, 0, 0, 1e9]}}),
            ),
        ];
        for (field, value) in cases {
            let mut doc = good.clone();
            let key = field.split('.').next().unwrap();
            doc[key] = value;
            match parse_fusion("dir/fusion.json", doc.to_string().as_bytes()) {
                Err(ModelError::Invalid { file, field: f, .. }) => {
                    assert_eq!(file, "dir/fusion.json");
                    assert_eq!(f, field);
                }
                other => panic!("{field}: {other:?}"),
            }
        }
        assert!(matches!(
            parse_fusion("f", b"{truncated"),
            Err(ModelError::Parse { .. })
        ));
    }
}
