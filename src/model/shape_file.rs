//! On-disk format of shape models (`kind: "shape"`, `format_version: 1`): one class's view
//! of a classifier shared by every class (JointBoost), over the segment descriptor of
//! [`crate::scene::shape`].
//!
//! ```json
//! {
//!   "format_version": 1, "kind": "shape", "name": "mug-shape", "class": "mug", "version": "…",
//!   "layout": "shape-v4", "features": ["extent_major_m", …],
//!   "sized": false,
//!   "bias": -0.8,
//!   "stumps": [{"feature": 9, "threshold": 0.6, "above": -0.3, "below": 0.2}],
//!   "priors": {"size": {"mu": 0.1, "sigma": 0.03}, "size_floor": 0.25},
//!   "stage": {"bias": 0.1, "stumps": [{"feature": 3, …}], "threshold": -0.2},
//!   "training": {…free-form provenance…}
//! }
//! ```
//! `layout` and `features` name the descriptor the model was trained on: `shape-v4` (39
//! values) or an earlier layout, `shape-v3` (its first 38), `shape-v2` (its first 30) or
//! `shape-v1` (its first 22),
//! which still load: their stumps may read only those. A file of any other layout, or whose names differ, is refused naming both, so
//! a model never reads values in the wrong order.
//! `priors.size` is the Gaussian on the segment's largest dimension in metres, or `null` (no
//! size prior); `priors.size_floor` the least that prior can be, in [0, 1) (absent: 0, as in
//! the files written before it). `stage`, when present, is the shared object-vs-background
//! stage ([`ObjectStage`]): its stumps read the same layout, and a segment whose objectness
//! is below `threshold` is rejected; absent or `null`, there is none. Every field is validated; errors name the
//! file and the dotted field path (`stumps[3].feature`).

use serde_json::{json, Map, Value};

use super::boost_file::{gauss_json, join, Ctx};
use super::{LoadedModel, ModelBody, ModelError, FORMAT_VERSION};
use crate::prior::{SizeDimension, SizePrior};
use crate::scene::shape::{SHAPE_FEATURES, SHAPE_LAYOUT, SHAPE_LAYOUTS};
use crate::shape::joint::{ClassStumps, RegressionStump};
use crate::shape::{ObjectStage, ShapeModel};

/// Most stumps accepted.
pub const MAX_STUMPS: usize = 10_000;

/// Parse a shape model document.
pub fn from_json(file: &str, v: Value, sha256: String) -> Result<LoadedModel, ModelError> {
    let (name, version) = Ctx { file }.name_and_version(&v)?;
    let model = model_from_json(file, &v)?;
    let size_prior = size_prior_of(&model);
    Ok(LoadedModel {
        name,
        class: model.class.clone(),
        version,
        sha256,
        source: file.to_string(),
        size_prior,
        score_calibration: None,
        score_calibration_no_depth: None,
        body: ModelBody::Shape(model),
    })
}

/// The registry's size prior of a shape model: its Gaussian on the segment's
/// largest dimension, if it has one. The facade reads it to set the split
/// limit (`detect::scene_params`), so a model built in memory must carry it too.
pub fn size_prior_of(model: &ShapeModel) -> Option<SizePrior> {
    model.size.map(|g| SizePrior {
        dimension: SizeDimension::Width,
        mu_m: g.mu,
        sigma_m: g.sigma,
    })
}

/// Parse the body of a shape model document.
pub fn model_from_json(file: &str, v: &Value) -> Result<ShapeModel, ModelError> {
    let c = Ctx { file };
    let class = c.string(v, "class")?;
    let layout = c.string(v, "layout")?;
    let Some(&(_, n_values)) = SHAPE_LAYOUTS.iter().find(|(name, _)| *name == layout) else {
        let known: Vec<&str> = SHAPE_LAYOUTS.iter().map(|l| l.0).collect();
        return Err(c.err(
            "layout",
            format!(
                "this build reads descriptor layouts {} (got {layout:?})",
                known.join(", ")
            ),
        ));
    };
    let names = c
        .get(v, "", "features")?
        .as_array()
        .ok_or_else(|| c.err("features", "must be an array of names"))?;
    let names: Vec<&str> = names.iter().map(|n| n.as_str().unwrap_or("")).collect();
    // Every layout is a prefix of the current one: a file of an earlier layout names the
    // first values, and its stumps read only those.
    if names != SHAPE_FEATURES[..n_values] {
        return Err(c.err(
            "features",
            format!(
                "must be the {n_values} names of layout {layout} in order ({})",
                SHAPE_FEATURES[..n_values].join(", ")
            ),
        ));
    }
    let sized = match v.get("sized") {
        None | Some(Value::Null) => false,
        Some(b) => b
            .as_bool()
            .ok_or_else(|| c.err("sized", "must be true or false"))?,
    };
    let stumps = stumps_from_json(&c, v, "", n_values)?;
    let stage = match v.get("stage") {
        None | Some(Value::Null) => None,
        Some(st) => Some(ObjectStage {
            stumps: stumps_from_json(&c, st, "stage", n_values)?,
            threshold: c.num(st, "stage", "threshold")?,
        }),
    };
    let priors = c.get(v, "", "priors")?;
    let size = match priors.get("size") {
        None | Some(Value::Null) => None,
        Some(sz) => Some(c.gaussian(sz, "priors.size")?),
    };
    let size_floor = match priors.get("size_floor") {
        None | Some(Value::Null) => 0.0,
        Some(_) => {
            let e = c.num(priors, "priors", "size_floor")?;
            if !(0.0..1.0).contains(&e) {
                return Err(c.err("priors.size_floor", format!("must be in [0, 1) (got {e})")));
            }
            e
        }
    };
    Ok(ShapeModel {
        class,
        stumps,
        size,
        sized,
        size_floor,
        stage,
    })
}

/// `bias` and `stumps` of the object `v` at `path` ("" for the top level), each stump's
/// feature one of the layout's `n_values`.
fn stumps_from_json(
    c: &Ctx,
    v: &Value,
    path: &str,
    n_values: usize,
) -> Result<ClassStumps, ModelError> {
    let at = |k: &str| join(path, k);
    let bias = c.num(v, path, "bias")?;
    let arr = c
        .get(v, path, "stumps")?
        .as_array()
        .ok_or_else(|| c.err(&at("stumps"), "must be an array"))?;
    if arr.len() > MAX_STUMPS {
        return Err(c.err(
            &at("stumps"),
            format!("at most {MAX_STUMPS} (got {})", arr.len()),
        ));
    }
    let mut stumps = Vec::with_capacity(arr.len());
    for (i, s) in arr.iter().enumerate() {
        let path = at(&format!("stumps[{i}]"));
        stumps.push(RegressionStump {
            feature: c.uint(s, &path, "feature", 0, n_values as u64 - 1)? as usize,
            threshold: c.num(s, &path, "threshold")?,
            above: c.num(s, &path, "above")?,
            below: c.num(s, &path, "below")?,
        });
    }
    Ok(ClassStumps { bias, stumps })
}

/// The `stumps` array of `s`.
fn stumps_json(s: &ClassStumps) -> Value {
    Value::Array(
        s.stumps
            .iter()
            .map(|s| json!({"feature": s.feature, "threshold": s.threshold, "above": s.above, "below": s.below}))
            .collect(),
    )
}

/// The JSON document of a shape model.
pub fn to_json(model: &ShapeModel, name: &str, version: &str, training: Value) -> Value {
    let mut m = Map::new();
    m.insert("format_version".into(), json!(FORMAT_VERSION));
    m.insert("kind".into(), json!("shape"));
    m.insert("name".into(), json!(name));
    m.insert("class".into(), json!(model.class));
    m.insert("version".into(), json!(version));
    m.insert("layout".into(), json!(SHAPE_LAYOUT));
    m.insert("features".into(), json!(SHAPE_FEATURES[..]));
    m.insert("sized".into(), json!(model.sized));
    m.insert("bias".into(), json!(model.stumps.bias));
    m.insert("stumps".into(), stumps_json(&model.stumps));
    if let Some(st) = &model.stage {
        m.insert(
            "stage".into(),
            json!({"bias": st.stumps.bias, "stumps": stumps_json(&st.stumps), "threshold": st.threshold}),
        );
    }
    m.insert(
        "priors".into(),
        json!({"size": model.size.as_ref().map(gauss_json), "size_floor": model.size_floor}),
    );
    m.insert("training".into(), training);
    Value::Object(m)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::prior::geometric::Gaussian;
    use crate::scene::shape::{N_SHAPE, N_SHAPE_V1};

    fn model() -> ShapeModel {
        ShapeModel {
            class: "mug".into(),
            stumps: ClassStumps {
                bias: -0.5,
                stumps: vec![RegressionStump {
                    feature: 9,
                    threshold: 0.5,
                    above: -0.4,
                    below: 0.3,
                }],
            },
            size: Some(Gaussian {
                mu: 0.1,
                sigma: 0.03,
            }),
            sized: false,
            size_floor: 0.25,
            stage: None,
        }
    }

    #[test]
    fn round_trip_and_field_errors() {
        let v = to_json(&model(), "mug-shape", "t", json!({}));
        let m = from_json("f", v.clone(), String::new()).unwrap();
        assert_eq!(m.body, ModelBody::Shape(model()));
        assert_eq!(m.class, "mug");
        // `base` changed by `f` is refused, naming `field`.
        let refused = |base: &Value, f: &dyn Fn(&mut Value), field: &str| {
            let mut w = base.clone();
            f(&mut w);
            match from_json("f", w, String::new()) {
                Err(ModelError::Invalid { field: got, .. }) => assert_eq!(got, field),
                other => panic!("{field}: {other:?}"),
            }
        };
        let bad = |f: &dyn Fn(&mut Value), field: &str| refused(&v, f, field);
        bad(&|w| w["layout"] = json!("shape-v0"), "layout");
        bad(&|w| w["features"][0] = json!("other"), "features");
        bad(
            &|w| w["stumps"][0]["feature"] = json!(N_SHAPE),
            "stumps[0].feature",
        );
        // A file of layout shape-v1 (the first 22 names) loads, and reads only those values.
        let mut v1 = v.clone();
        v1["layout"] = json!("shape-v1");
        v1["features"] = json!(SHAPE_FEATURES[..N_SHAPE_V1]);
        let m = from_json("f", v1.clone(), String::new()).unwrap();
        assert_eq!(m.body, ModelBody::Shape(model()));
        let mut w = v1.clone();
        w["features"] = json!(SHAPE_FEATURES[..]);
        assert!(from_json("f", w, String::new()).is_err());
        let mut w = v1;
        w["stumps"][0]["feature"] = json!(N_SHAPE_V1);
        match from_json("f", w, String::new()) {
            Err(ModelError::Invalid { field, .. }) => assert_eq!(field, "stumps[0].feature"),
            other => panic!("{other:?}"),
        }
        bad(&|w| w["stumps"][0]["above"] = json!("x"), "stumps[0].above");
        bad(
            &|w| w["priors"]["size"]["sigma"] = json!(0.0),
            "priors.size.sigma",
        );
        bad(&|w| w["sized"] = json!(3), "sized");
        for e in [json!(1.0), json!(-0.1), json!("x")] {
            bad(
                &|w| w["priors"]["size_floor"] = e.clone(),
                "priors.size_floor",
            );
        }
        // A file from before the floor scores as it did: no floor.
        let mut old = v.clone();
        old["priors"].as_object_mut().unwrap().remove("size_floor");
        match from_json("f", old, String::new()).unwrap().body {
            ModelBody::Shape(m) => assert_eq!(m.size_floor, 0.0),
            other => panic!("{other:?}"),
        }
        // The shared stage reads back equal, and its fields are checked like the others.
        let staged = ShapeModel {
            stage: Some(ObjectStage {
                stumps: ClassStumps {
                    bias: 0.2,
                    stumps: vec![RegressionStump {
                        feature: 4,
                        threshold: 1.5,
                        above: 0.7,
                        below: -0.6,
                    }],
                },
                threshold: -0.1,
            }),
            ..model()
        };
        let vs = to_json(&staged, "mug-shape", "t", json!({}));
        assert_eq!(
            from_json("f", vs.clone(), String::new()).unwrap().body,
            ModelBody::Shape(staged)
        );
        let bad_staged = |f: &dyn Fn(&mut Value), field: &str| refused(&vs, f, field);
        bad_staged(&|w| w["stage"]["threshold"] = json!("x"), "stage.threshold");
        bad_staged(
            &|w| w["stage"]["stumps"][0]["feature"] = json!(N_SHAPE),
            "stage.stumps[0].feature",
        );
        bad_staged(&|w| w["stage"]["bias"] = Value::Null, "stage.bias");
        let mut none = v.clone();
        none["priors"]["size"] = Value::Null;
        let m = from_json("f", none, String::new()).unwrap();
        assert!(matches!(
            m.body,
            ModelBody::Shape(ShapeModel { size: None, .. })
        ));
    }
}
