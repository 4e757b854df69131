//! On-disk format of boosted models (`kind: "boost"`, `format_version: 1`).
//!
//! ```json
//! {
//!   "format_version": 1, "kind": "boost", "name": "mug-boost", "class": "mug", "version": "…",
//!   "window": {"width": 40, "height": 48},
//!   "scales": {"min": 1.0, "max": 4.0, "step": 1.2},
//!   "stride_fraction": 0.1,
//!   "stumps": [{"feature": 1234, "threshold": 0.5, "polarity": 1, "alpha": 0.7}],
//!   "stages": [{"end": 3, "threshold": -0.2}],
//!   "priors": {"size": {"width": {"mu": 0.1, "sigma": 0.02}, "height": {"mu": …, "sigma": …}},
//!              "height": {"mu": 0.05, "sigma": 0.02}, "spread": null},
//!   "measure": {"inner_gamma": 0.5, "min_valid_fraction": 0.25},
//!   "training": {…free-form provenance…}
//! }
//! ```
//! Every field is validated; errors name the file and the dotted field path
//! (`stumps[3].feature`).

use serde_json::{json, Map, Value};

use super::{LoadedModel, ModelBody, ModelError, FORMAT_VERSION};
use crate::boost::features::{PoolLayout, N_FEATURES_V2};
use crate::boost::{BoostModel, ScaleRange, Stage, Stump};
use crate::prior::geometric::{Gaussian, GeometricPriors, MeasureParams, PriorSwitches};

pub(crate) struct Ctx<'a> {
    pub(crate) file: &'a str,
}

impl Ctx<'_> {
    pub(crate) fn err(&self, field: &str, message: impl Into<String>) -> ModelError {
        ModelError::Invalid {
            file: self.file.to_string(),
            field: field.to_string(),
            message: message.into(),
        }
    }

    pub(crate) fn get<'v>(
        &self,
        v: &'v Value,
        path: &str,
        key: &str,
    ) -> Result<&'v Value, ModelError> {
        v.get(key)
            .ok_or_else(|| self.err(&join(path, key), "missing"))
    }

    pub(crate) fn num(&self, v: &Value, path: &str, key: &str) -> Result<f32, ModelError> {
        let p = join(path, key);
        let x = self
            .get(v, path, key)?
            .as_f64()
            .ok_or_else(|| self.err(&p, "must be a number"))?;
        let f = x as f32;
        if !f.is_finite() {
            return Err(self.err(&p, format!("must be finite (got {x})")));
        }
        Ok(f)
    }

    pub(crate) fn positive(&self, v: &Value, path: &str, key: &str) -> Result<f32, ModelError> {
        let f = self.num(v, path, key)?;
        if f <= 0.0 {
            return Err(self.err(&join(path, key), format!("must be > 0 (got {f})")));
        }
        Ok(f)
    }

    pub(crate) fn uint(
        &self,
        v: &Value,
        path: &str,
        key: &str,
        lo: u64,
        hi: u64,
    ) -> Result<u64, ModelError> {
        let p = join(path, key);
        let x = self
            .get(v, path, key)?
            .as_u64()
            .ok_or_else(|| self.err(&p, "must be a non-negative integer"))?;
        if x < lo || x > hi {
            return Err(self.err(&p, format!("must be in {lo}..={hi} (got {x})")));
        }
        Ok(x)
    }

    pub(crate) fn string(&self, v: &Value, key: &str) -> Result<String, ModelError> {
        let s = self
            .get(v, "", key)?
            .as_str()
            .ok_or_else(|| self.err(key, "must be a string"))?;
        if s.is_empty() {
            return Err(self.err(key, "must not be empty"));
        }
        Ok(s.to_string())
    }

    /// The file's `name` (1–64 characters of `[A-Za-z0-9_.-]`) and optional `version`.
    pub(crate) fn name_and_version(&self, v: &Value) -> Result<(String, String), ModelError> {
        let name = self.string(v, "name")?;
        if !super::chamfer_file::valid_name(&name) {
            return Err(self.err(
                "name",
                format!("must be 1-64 characters of [A-Za-z0-9_.-] (got {name:?})"),
            ));
        }
        let version = match v.get("version") {
            None | Some(Value::Null) => String::new(),
            Some(s) => s
                .as_str()
                .ok_or_else(|| self.err("version", "must be a string"))?
                .to_string(),
        };
        Ok((name, version))
    }

    pub(crate) fn gaussian(&self, v: &Value, path: &str) -> Result<Gaussian, ModelError> {
        Ok(Gaussian {
            mu: self.num(v, path, "mu")?,
            sigma: self.positive(v, path, "sigma")?,
        })
    }

    pub(crate) fn opt_gaussian(
        &self,
        v: &Value,
        path: &str,
        key: &str,
    ) -> Result<Option<Gaussian>, ModelError> {
        match v.get(key) {
            None | Some(Value::Null) => Ok(None),
            Some(g) => self.gaussian(g, &join(path, key)).map(Some),
        }
    }
}

pub(crate) fn join(path: &str, key: &str) -> String {
    if path.is_empty() {
        key.to_string()
    } else {
        format!("{path}.{key}")
    }
}

/// Largest window side accepted, pixels.
pub const MAX_WINDOW: u64 = 4096;
/// Most stumps accepted.
pub const MAX_STUMPS: usize = 100_000;

/// Parse the body of a boost model document.
pub fn model_from_json(file: &str, v: &Value) -> Result<BoostModel, ModelError> {
    let c = Ctx { file };
    let class = c.string(v, "class")?;
    let win = c.get(v, "", "window")?;
    let window = (
        c.uint(win, "window", "width", 8, MAX_WINDOW)? as usize,
        c.uint(win, "window", "height", 8, MAX_WINDOW)? as usize,
    );
    let sc = c.get(v, "", "scales")?;
    let scales = ScaleRange {
        min: c.positive(sc, "scales", "min")?,
        max: c.positive(sc, "scales", "max")?,
        step: c.num(sc, "scales", "step")?,
    };
    if scales.max < scales.min {
        return Err(c.err(
            "scales.max",
            format!("must be ≥ scales.min = {} (got {})", scales.min, scales.max),
        ));
    }
    if !(scales.step > 1.0 && scales.step <= 4.0) {
        return Err(c.err(
            "scales.step",
            format!("must be in (1, 4] (got {})", scales.step),
        ));
    }
    let stride_fraction = c.positive(v, "", "stride_fraction")?;
    if stride_fraction > 1.0 {
        return Err(c.err(
            "stride_fraction",
            format!("must be in (0, 1] (got {stride_fraction})"),
        ));
    }
    let arr = |key: &str| -> Result<&Vec<Value>, ModelError> {
        c.get(v, "", key)?
            .as_array()
            .ok_or_else(|| c.err(key, "must be an array"))
    };
    let sv = arr("stumps")?;
    if sv.is_empty() {
        return Err(c.err(
            "stumps",
            "must not be empty (a cascade needs weak classifiers)",
        ));
    }
    if sv.len() > MAX_STUMPS {
        return Err(c.err(
            "stumps",
            format!("{} exceeds the limit of {MAX_STUMPS}", sv.len()),
        ));
    }
    // The pool layout the stumps' indices refer to; files from before `pool-v2` have none
    // and are paper 001's pool.
    let layout = match v.get("feature_layout") {
        None => PoolLayout::V1,
        Some(l) => l.as_str().and_then(PoolLayout::parse).ok_or_else(|| {
            c.err(
                "feature_layout",
                format!("must be one of {} (got {l})", PoolLayout::names()),
            )
        })?,
    };
    let mut stumps = Vec::with_capacity(sv.len());
    for (i, s) in sv.iter().enumerate() {
        let p = format!("stumps[{i}]");
        let feature = c.uint(s, &p, "feature", 0, N_FEATURES_V2 as u64 - 1)? as usize;
        if feature >= layout.n_features() {
            return Err(c.err(
                &join(&p, "feature"),
                format!(
                    "{feature} is not a feature of layout \"{}\" ({} features; the depth-shape \
                     features need \"feature_layout\": \"pool-v2\")",
                    layout.name(),
                    layout.n_features()
                ),
            ));
        }
        let threshold = c.num(s, &p, "threshold")?;
        let pol = c
            .get(s, &p, "polarity")?
            .as_i64()
            .filter(|x| *x == 1 || *x == -1)
            .ok_or_else(|| c.err(&join(&p, "polarity"), "must be 1 or -1"))?;
        let alpha = c.positive(s, &p, "alpha")?;
        stumps.push(Stump {
            feature,
            threshold,
            polarity: pol as i8,
            alpha,
        });
    }
    let stv = arr("stages")?;
    if stv.is_empty() {
        return Err(c.err("stages", "must not be empty"));
    }
    let mut stages = Vec::with_capacity(stv.len());
    let mut prev = 0usize;
    for (i, s) in stv.iter().enumerate() {
        let p = format!("stages[{i}]");
        let end = c.uint(s, &p, "end", 1, stumps.len() as u64)? as usize;
        if end <= prev {
            return Err(c.err(
                &join(&p, "end"),
                format!("must be greater than the previous stage's end {prev} (got {end})"),
            ));
        }
        prev = end;
        stages.push(Stage {
            end,
            threshold: c.num(s, &p, "threshold")?,
        });
    }
    if prev != stumps.len() {
        return Err(c.err(
            &format!("stages[{}].end", stv.len() - 1),
            format!(
                "the last stage must end at the number of stumps {} (got {prev})",
                stumps.len()
            ),
        ));
    }
    let priors = match v.get("priors") {
        None | Some(Value::Null) => GeometricPriors::default(),
        Some(pv) => {
            let size = match pv.get("size") {
                None | Some(Value::Null) => None,
                Some(sz) => Some([
                    c.gaussian(c.get(sz, "priors.size", "width")?, "priors.size.width")?,
                    c.gaussian(c.get(sz, "priors.size", "height")?, "priors.size.height")?,
                ]),
            };
            GeometricPriors {
                size,
                height: c.opt_gaussian(pv, "priors", "height")?,
                spread: c.opt_gaussian(pv, "priors", "spread")?,
            }
        }
    };
    let measure = match v.get("measure") {
        None | Some(Value::Null) => MeasureParams::default(),
        Some(mv) => {
            let inner_gamma = c.positive(mv, "measure", "inner_gamma")?;
            let min_valid_fraction = c.num(mv, "measure", "min_valid_fraction")?;
            if inner_gamma > 1.0 {
                return Err(c.err(
                    "measure.inner_gamma",
                    format!("must be in (0, 1] (got {inner_gamma})"),
                ));
            }
            if !(0.0..=1.0).contains(&min_valid_fraction) {
                return Err(c.err(
                    "measure.min_valid_fraction",
                    format!("must be in [0, 1] (got {min_valid_fraction})"),
                ));
            }
            MeasureParams {
                inner_gamma,
                min_valid_fraction,
            }
        }
    };
    Ok(BoostModel {
        layout,
        class,
        window,
        scales,
        stride_fraction,
        stumps,
        stages,
        priors,
        measure,
        switches: PriorSwitches::ALL,
    })
}

/// Parse a `kind: "boost"` model document.
pub fn from_json(
    file: &str,
    v: serde_json::Value,
    sha256: String,
) -> Result<LoadedModel, ModelError> {
    let (name, version) = Ctx { file }.name_and_version(&v)?;
    let model = model_from_json(file, &v)?;
    Ok(LoadedModel {
        name,
        class: model.class.clone(),
        version,
        sha256,
        source: file.to_string(),
        size_prior: None,
        score_calibration: None,
        score_calibration_no_depth: None,
        body: ModelBody::Boost(model),
    })
}

pub(crate) fn gauss_json(g: &Gaussian) -> Value {
    json!({"mu": g.mu, "sigma": g.sigma})
}

/// The JSON document of `model` under `name`/`version`, with free-form `training`
/// provenance. [`from_json`] reads it back to an equal model.
pub fn to_json(model: &BoostModel, name: &str, version: &str, training: Value) -> Value {
    let priors = json!({
        "size": model.priors.size.as_ref().map(|[w, h]| json!({"width": gauss_json(w), "height": gauss_json(h)})),
        "height": model.priors.height.as_ref().map(gauss_json),
        "spread": model.priors.spread.as_ref().map(gauss_json),
    });
    let mut m = Map::new();
    m.insert("format_version".into(), json!(FORMAT_VERSION));
    m.insert("kind".into(), json!("boost"));
    m.insert("name".into(), json!(name));
    m.insert("class".into(), json!(model.class));
    m.insert("version".into(), json!(version));
    m.insert(
        "window".into(),
        json!({"width": model.window.0, "height": model.window.1}),
    );
    m.insert(
        "scales".into(),
        json!({"min": model.scales.min, "max": model.scales.max, "step": model.scales.step}),
    );
    m.insert("stride_fraction".into(), json!(model.stride_fraction));
    m.insert("feature_layout".into(), json!(model.layout.name()));
    m.insert(
        "stumps".into(),
        Value::Array(
            model
                .stumps
                .iter()
                .map(|s| json!({"feature": s.feature, "threshold": s.threshold, "polarity": s.polarity, "alpha": s.alpha}))
                .collect(),
        ),
    );
    m.insert(
        "stages".into(),
        Value::Array(
            model
                .stages
                .iter()
                .map(|s| json!({"end": s.end, "threshold": s.threshold}))
                .collect(),
        ),
    );
    m.insert("priors".into(), priors);
    m.insert(
        "measure".into(),
        json!({"inner_gamma": model.measure.inner_gamma, "min_valid_fraction": model.measure.min_valid_fraction}),
    );
    m.insert("training".into(), training);
    Value::Object(m)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::parse_model;

    fn sample() -> BoostModel {
        BoostModel {
            class: "mug".into(),
            window: (40, 48),
            scales: ScaleRange {
                min: 1.0,
                max: 3.5,
                step: 1.2,
            },
            stride_fraction: 0.1,
            stumps: vec![
                Stump {
                    feature: 12,
                    threshold: 0.25,
                    polarity: 1,
                    alpha: 0.7,
                },
                Stump {
                    feature: 4115,
                    threshold: -3.5,
                    polarity: -1,
                    alpha: 0.3,
                },
            ],
            stages: vec![
                Stage {
                    end: 1,
                    threshold: -0.7,
                },
                Stage {
                    end: 2,
                    threshold: 0.1,
                },
            ],
            priors: GeometricPriors {
                size: Some([
                    Gaussian {
                        mu: 0.1,
                        sigma: 0.02,
                    },
                    Gaussian {
                        mu: 0.12,
                        sigma: 0.025,
                    },
                ]),
                height: Some(Gaussian {
                    mu: 0.05,
                    sigma: 0.02,
                }),
                spread: None,
            },
            measure: MeasureParams::default(),
            switches: PriorSwitches::ALL,
            layout: PoolLayout::V1,
        }
    }

    #[test]
    fn round_trip_through_the_registry_parser() {
        let m = sample();
        let v = to_json(&m, "mug-boost", "t1", json!({"frames": 3}));
        let bytes = serde_json::to_vec(&v).unwrap();
        let lm = parse_model("x.boost.json", &bytes).unwrap();
        assert_eq!(lm.name, "mug-boost");
        assert_eq!(lm.class, "mug");
        assert_eq!(lm.body, ModelBody::Boost(m));
    }

    fn expect_err(mutate: impl Fn(&mut Value), field: &str) {
        let mut v = to_json(&sample(), "n", "v", Value::Null);
        mutate(&mut v);
        let bytes = serde_json::to_vec(&v).unwrap();
        match parse_model("bad.boost.json", &bytes) {
            Err(ModelError::Invalid {
                file,
                field: f,
                message,
            }) => {
                assert_eq!(file, "bad.boost.json");
                assert_eq!(f, field, "{message}");
            }
            other => panic!("expected Invalid at {field}, got {other:?}"),
        }
    }

    #[test]
    fn invalid_fields_are_named() {
        expect_err(
            |v| v["stumps"][1]["feature"] = json!(4116),
            "stumps[1].feature",
        );
        expect_err(|v| v["stumps"][0]["alpha"] = json!(-1.0), "stumps[0].alpha");
        expect_err(
            |v| v["stumps"][0]["threshold"] = json!("NaN"),
            "stumps[0].threshold",
        );
        expect_err(
            |v| v["stumps"][0]["polarity"] = json!(0),
            "stumps[0].polarity",
        );
        expect_err(|v| v["stumps"] = json!([]), "stumps");
        expect_err(|v| v["stages"] = json!([]), "stages");
        expect_err(|v| v["stages"][0]["end"] = json!(3), "stages[0].end");
        expect_err(|v| v["stages"][1]["end"] = json!(1), "stages[1].end");
        expect_err(
            |v| v["stages"][1] = json!({"end": 1, "threshold": 0}),
            "stages[1].end",
        );
        expect_err(
            |v| {
                v["stages"] = json!([{"end": 1, "threshold": 0.0}]);
            },
            "stages[0].end",
        );
        expect_err(
            |v| v["priors"]["height"]["sigma"] = json!(0.0),
            "priors.height.sigma",
        );
        expect_err(
            |v| v["priors"]["size"]["width"]["mu"] = json!(null),
            "priors.size.width.mu",
        );
        expect_err(|v| v["window"]["width"] = json!(2), "window.width");
        expect_err(|v| v["scales"]["step"] = json!(1.0), "scales.step");
        expect_err(|v| v["scales"]["max"] = json!(0.5), "scales.max");
        expect_err(|v| v["class"] = json!(""), "class");
        expect_err(|v| v["name"] = json!("../../etc/passwd"), "name");
        expect_err(|v| v["name"] = json!(".."), "name");
        expect_err(|v| v["stride_fraction"] = json!(2.0), "stride_fraction");
    }

    #[test]
    fn feature_layouts_round_trip_and_old_files_load_as_pool_v1() {
        // A `pool-v2` model with a depth-shape stump reads back equal.
        let mut m = sample();
        m.layout = PoolLayout::V2;
        m.stumps[1].feature = 4577;
        let v = to_json(&m, "mug-boost", "t1", Value::Null);
        assert_eq!(v["feature_layout"], json!("pool-v2"));
        let lm = parse_model("x.boost.json", &serde_json::to_vec(&v).unwrap()).unwrap();
        assert_eq!(lm.body, ModelBody::Boost(m.clone()));
        // A file written before layouts existed has no `feature_layout`: paper 001's pool.
        let mut old = to_json(&sample(), "mug-boost", "t1", Value::Null);
        old.as_object_mut().unwrap().remove("feature_layout");
        let lm = parse_model("old.boost.json", &serde_json::to_vec(&old).unwrap()).unwrap();
        assert_eq!(lm.body, ModelBody::Boost(sample()));
        // A pool-v1 file may not name a depth-shape feature, and no layout goes past 4578.
        expect_err(
            |v| v["stumps"][0]["feature"] = json!(4116),
            "stumps[0].feature",
        );
        expect_err(
            |v| {
                v["feature_layout"] = json!("pool-v2");
                v["stumps"][0]["feature"] = json!(4578);
            },
            "stumps[0].feature",
        );
        expect_err(|v| v["feature_layout"] = json!("pool-v9"), "feature_layout");
        expect_err(|v| v["feature_layout"] = json!(2), "feature_layout");
    }

    #[test]
    fn huge_numbers_are_not_finite_f32() {
        expect_err(
            |v| v["stumps"][0]["threshold"] = json!(1e300),
            "stumps[0].threshold",
        );
    }
}
