//! On-disk format of chamfer models (`kind: "chamfer"`, `format_version: 1`).
//!
//! ```json
//! {"format_version": 1, "kind": "chamfer", "name": "mug", "class": "mug", "version": "1",
//!  "size_prior": {"dimension": "height", "mu_m": 0.1, "sigma_m": 0.025},
//!  "logistic": {"alpha0": -3.5, "alpha1": -10.0},
//!  "params": {"lambda": 0.25, "tau": 0.15, ...},
//!  "mirror": true,
//!  "templates": [{"id": "view0", "aspect": 0.9, "model_height_px": 80,
//!                 "edgels": [[u, v, theta], ...]}],
//!  "provenance": {...}}
//! ```
//! Mirrored copies are added at load time when `mirror` is true (the default), so files hold
//! each view once.

use serde::{Deserialize, Serialize};

use super::{LoadedModel, ModelBody, ModelError};
use crate::chamfer::{ChamferModel, ChamferParams, Edgel, Logistic, Template};
use crate::prior::{SizeDimension, SizePrior};
use crate::raster::edges::EdgeParams;

/// Largest number of templates in one model.
pub const MAX_TEMPLATES: usize = 256;
/// Largest number of edgels in one template.
pub const MAX_EDGELS: usize = 4096;

/// The file's size prior.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct SizePriorFile {
    /// `height` or `width`.
    pub dimension: String,
    /// μ_s, metres.
    pub mu_m: f32,
    /// σ_s, metres.
    pub sigma_m: f32,
}

/// The file's logistic calibration.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct LogisticFile {
    /// α0.
    pub alpha0: f32,
    /// α1.
    pub alpha1: f32,
}

/// Edge settings in the file.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct EdgesFile {
    /// Gaussian σ, pixels.
    pub sigma: f32,
    /// Hysteresis low threshold.
    pub low: f32,
    /// Hysteresis high threshold.
    pub high: f32,
    /// Depth discontinuities as edges.
    pub depth_edges: bool,
    /// Absolute depth jump, metres.
    pub depth_jump_m: f32,
    /// Relative depth jump.
    pub depth_jump_rel: f32,
}

impl Default for EdgesFile {
    fn default() -> Self {
        EdgesFile::from(&EdgeParams::default())
    }
}

impl From<&EdgeParams> for EdgesFile {
    fn from(e: &EdgeParams) -> Self {
        EdgesFile {
            sigma: e.sigma,
            low: e.low,
            high: e.high,
            depth_edges: e.depth_edges,
            depth_jump_m: e.depth_jump_m,
            depth_jump_rel: e.depth_jump_rel,
        }
    }
}

/// Score and search settings in the file; every field defaults to [`ChamferParams::default`].
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct ParamsFile {
    /// λ.
    pub lambda: f32,
    /// τ.
    pub tau: f32,
    /// Depth-deviation weight.
    pub depth_dev_weight: f32,
    /// Uniform spread prior on.
    pub spread_prior: bool,
    /// Spread limit as a multiple of the implied size.
    pub spread_factor: f32,
    /// Edge settings.
    pub edges: EdgesFile,
    /// Scales per octave.
    pub scales_per_octave: u32,
    /// Scale steps each side.
    pub scale_steps: u32,
    /// Stride / window height.
    pub stride_frac: f32,
    /// Smallest window height, pixels.
    pub min_window_px: f32,
    /// Edgels per window.
    pub max_edgels: usize,
}

impl Default for ParamsFile {
    fn default() -> Self {
        ParamsFile::from(&ChamferParams::default())
    }
}

impl From<&ChamferParams> for ParamsFile {
    fn from(p: &ChamferParams) -> Self {
        ParamsFile {
            lambda: p.lambda,
            tau: p.tau,
            depth_dev_weight: p.depth_dev_weight,
            spread_prior: p.spread_prior,
            spread_factor: p.spread_factor,
            edges: EdgesFile::from(&p.edges),
            scales_per_octave: p.scales_per_octave,
            scale_steps: p.scale_steps,
            stride_frac: p.stride_frac,
            min_window_px: p.min_window_px,
            max_edgels: p.max_edgels,
        }
    }
}

/// One template in the file.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct TemplateFile {
    /// Identifier.
    pub id: String,
    /// Width / height.
    pub aspect: f32,
    /// Prototype box height, pixels.
    pub model_height_px: f32,
    /// `[u, v, theta]` triples.
    pub edgels: Vec<[f32; 3]>,
}

/// A whole chamfer model file.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct ChamferFile {
    /// Must be 1.
    pub format_version: u32,
    /// Must be `chamfer`.
    pub kind: String,
    /// Unique model name: `[A-Za-z0-9_.-]`, 1–64 characters.
    pub name: String,
    /// Class name.
    pub class: String,
    /// Free-form version.
    #[serde(default)]
    pub version: String,
    /// Real-size prior.
    pub size_prior: SizePriorFile,
    /// Calibration.
    #[serde(default = "default_logistic")]
    pub logistic: LogisticFile,
    /// Settings.
    #[serde(default)]
    pub params: ParamsFile,
    /// Add mirrored copies at load.
    #[serde(default = "yes")]
    pub mirror: bool,
    /// Views.
    pub templates: Vec<TemplateFile>,
    /// Where it came from: data, command, date, figures.
    #[serde(default)]
    pub provenance: serde_json::Value,
    /// Raw-to-calibrated score map `{a, b}` (parsed and validated by `model::parse_model`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub score_calibration: Option<serde_json::Value>,
    /// The map for windows without usable depth `{a, b}` (same validation).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub score_calibration_no_depth: Option<serde_json::Value>,
}

fn yes() -> bool {
    true
}

fn default_logistic() -> LogisticFile {
    let l = Logistic::default();
    LogisticFile {
        alpha0: l.alpha0,
        alpha1: l.alpha1,
    }
}

/// Whether `name` is a safe model name (no path separators, no traversal).
pub fn valid_name(name: &str) -> bool {
    !name.is_empty()
        && name.len() <= 64
        && name != "."
        && name != ".."
        && name
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || matches!(c, '_' | '-' | '.'))
}

struct V<'a> {
    file: &'a str,
}

impl V<'_> {
    fn err(&self, field: impl Into<String>, message: impl Into<String>) -> ModelError {
        ModelError::Invalid {
            file: self.file.to_string(),
            field: field.into(),
            message: message.into(),
        }
    }
    fn range(&self, field: &str, v: f32, lo: f32, hi: f32) -> Result<(), ModelError> {
        if !(v.is_finite() && v >= lo && v <= hi) {
            return Err(self.err(
                field,
                format!("must be a finite number in [{lo}, {hi}] (got {v})"),
            ));
        }
        Ok(())
    }
    fn positive(&self, field: &str, v: f32) -> Result<(), ModelError> {
        if !(v.is_finite() && v > 0.0) {
            return Err(self.err(field, format!("must be a finite number > 0 (got {v})")));
        }
        Ok(())
    }
}

/// Parse a `kind: "chamfer"` model document.
pub fn from_json(
    file: &str,
    v: serde_json::Value,
    sha256: String,
) -> Result<LoadedModel, ModelError> {
    let f: ChamferFile = serde_json::from_value(v).map_err(|e| ModelError::Parse {
        file: file.to_string(),
        message: e.to_string(),
    })?;
    let model = validate(file, &f)?;
    Ok(LoadedModel {
        name: f.name.clone(),
        class: f.class.clone(),
        version: f.version.clone(),
        sha256,
        source: file.to_string(),
        size_prior: Some(model.size_prior),
        score_calibration: None,
        score_calibration_no_depth: None,
        body: ModelBody::Chamfer(model),
    })
}

/// Check every field and build the in-memory model (mirrors included).
pub fn validate(file: &str, f: &ChamferFile) -> Result<ChamferModel, ModelError> {
    let v = V { file };
    if !valid_name(&f.name) {
        return Err(v.err(
            "name",
            format!(
                "must be 1-64 characters of [A-Za-z0-9_.-] (got {:?})",
                f.name
            ),
        ));
    }
    if f.class.is_empty() || f.class.len() > 64 {
        return Err(v.err("class", "must be 1-64 characters"));
    }
    let dimension = match f.size_prior.dimension.as_str() {
        "height" => SizeDimension::Height,
        "width" => SizeDimension::Width,
        other => {
            return Err(v.err(
                "size_prior.dimension",
                format!("must be \"height\" or \"width\" (got {other:?})"),
            ))
        }
    };
    v.positive("size_prior.mu_m", f.size_prior.mu_m)?;
    v.positive("size_prior.sigma_m", f.size_prior.sigma_m)?;
    v.range("logistic.alpha0", f.logistic.alpha0, -1e3, 1e3)?;
    v.range("logistic.alpha1", f.logistic.alpha1, -1e3, 1e3)?;
    let p = &f.params;
    v.range("params.lambda", p.lambda, 0.0, 1.0)?;
    v.range("params.tau", p.tau, 1e-3, 1.0)?;
    v.range("params.depth_dev_weight", p.depth_dev_weight, 0.0, 1.0)?;
    v.positive("params.spread_factor", p.spread_factor)?;
    v.range("params.edges.sigma", p.edges.sigma, 0.0, 10.0)?;
    v.range("params.edges.low", p.edges.low, 0.0, 1e4)?;
    v.range("params.edges.high", p.edges.high, p.edges.low, 1e4)?;
    v.range("params.edges.depth_jump_m", p.edges.depth_jump_m, 0.0, 10.0)?;
    v.range(
        "params.edges.depth_jump_rel",
        p.edges.depth_jump_rel,
        0.0,
        10.0,
    )?;
    if !(1..=32).contains(&p.scales_per_octave) {
        return Err(v.err(
            "params.scales_per_octave",
            format!("must be in [1, 32] (got {})", p.scales_per_octave),
        ));
    }
    if p.scale_steps > 64 {
        return Err(v.err(
            "params.scale_steps",
            format!("must be ≤ 64 (got {})", p.scale_steps),
        ));
    }
    v.range("params.stride_frac", p.stride_frac, 1e-3, 1.0)?;
    v.range("params.min_window_px", p.min_window_px, 4.0, 1e5)?;
    if !(3..=MAX_EDGELS).contains(&p.max_edgels) {
        return Err(v.err(
            "params.max_edgels",
            format!("must be in [3, {MAX_EDGELS}] (got {})", p.max_edgels),
        ));
    }
    if f.templates.is_empty() {
        return Err(v.err("templates", "must hold at least one template"));
    }
    if f.templates.len() > MAX_TEMPLATES {
        return Err(v.err(
            "templates",
            format!(
                "at most {MAX_TEMPLATES} templates (got {})",
                f.templates.len()
            ),
        ));
    }
    let mut templates = Vec::new();
    for (i, t) in f.templates.iter().enumerate() {
        let fld = |s: &str| format!("templates[{i}].{s}");
        if t.id.is_empty() || t.id.len() > 64 {
            return Err(v.err(fld("id"), "must be 1-64 characters"));
        }
        v.range(&fld("aspect"), t.aspect, 0.01, 100.0)?;
        v.range(&fld("model_height_px"), t.model_height_px, 4.0, 1e5)?;
        if t.edgels.len() < 3 {
            return Err(v.err(
                fld("edgels"),
                format!("needs at least 3 edgels (got {})", t.edgels.len()),
            ));
        }
        if t.edgels.len() > MAX_EDGELS {
            return Err(v.err(
                fld("edgels"),
                format!("at most {MAX_EDGELS} edgels (got {})", t.edgels.len()),
            ));
        }
        let mut edgels = Vec::with_capacity(t.edgels.len());
        for (k, e) in t.edgels.iter().enumerate() {
            let ef = format!("templates[{i}].edgels[{k}]");
            if !e.iter().all(|x| x.is_finite()) {
                return Err(v.err(ef, "must be three finite numbers [u, v, theta]"));
            }
            let tol = 1e-3;
            if e[0] < -tol || e[0] > t.aspect + tol || e[1] < -tol || e[1] > 1.0 + tol {
                return Err(v.err(
                    ef,
                    format!(
                        "(u, v) must lie in [0, {}] x [0, 1] (got {}, {})",
                        t.aspect, e[0], e[1]
                    ),
                ));
            }
            if e[2] < 0.0 || e[2] > std::f32::consts::PI + tol {
                return Err(v.err(ef, format!("theta must be in [0, pi] (got {})", e[2])));
            }
            edgels.push(Edgel {
                u: e[0].clamp(0.0, t.aspect),
                v: e[1].clamp(0.0, 1.0),
                theta: e[2] % std::f32::consts::PI,
            });
        }
        let tpl = Template {
            id: t.id.clone(),
            aspect: t.aspect,
            model_height_px: t.model_height_px,
            edgels,
            mirrored: false,
        };
        let mirror = f.mirror.then(|| tpl.mirror());
        templates.push(tpl);
        templates.extend(mirror);
    }
    let mut ids: Vec<&str> = templates.iter().map(|t| t.id.as_str()).collect();
    ids.sort();
    if let Some(w) = ids.windows(2).find(|w| w[0] == w[1]) {
        return Err(v.err("templates", format!("duplicate template id {:?}", w[0])));
    }
    Ok(ChamferModel {
        class: f.class.clone(),
        templates,
        size_prior: SizePrior {
            dimension,
            mu_m: f.size_prior.mu_m,
            sigma_m: f.size_prior.sigma_m,
        },
        logistic: Logistic {
            alpha0: f.logistic.alpha0,
            alpha1: f.logistic.alpha1,
        },
        params: ChamferParams {
            lambda: p.lambda,
            tau: p.tau,
            depth_dev_weight: p.depth_dev_weight,
            spread_prior: p.spread_prior,
            spread_factor: p.spread_factor,
            edges: EdgeParams {
                sigma: p.edges.sigma,
                low: p.edges.low,
                high: p.edges.high,
                depth_edges: p.edges.depth_edges,
                depth_jump_m: p.edges.depth_jump_m,
                depth_jump_rel: p.edges.depth_jump_rel,
            },
            scales_per_octave: p.scales_per_octave,
            scale_steps: p.scale_steps,
            stride_frac: p.stride_frac,
            min_window_px: p.min_window_px,
            max_edgels: p.max_edgels,
        },
    })
}

/// The file for a model. Only the non-mirrored templates are written; `mirror` records
/// whether mirrors are to be re-added at load.
pub fn to_file(
    name: &str,
    version: &str,
    m: &ChamferModel,
    provenance: serde_json::Value,
) -> ChamferFile {
    let has_mirrors = m.templates.iter().any(|t| t.mirrored);
    ChamferFile {
        format_version: super::FORMAT_VERSION,
        kind: "chamfer".into(),
        name: name.into(),
        class: m.class.clone(),
        version: version.into(),
        size_prior: SizePriorFile {
            dimension: match m.size_prior.dimension {
                SizeDimension::Height => "height".into(),
                SizeDimension::Width => "width".into(),
            },
            mu_m: m.size_prior.mu_m,
            sigma_m: m.size_prior.sigma_m,
        },
        logistic: LogisticFile {
            alpha0: m.logistic.alpha0,
            alpha1: m.logistic.alpha1,
        },
        params: ParamsFile::from(&m.params),
        mirror: has_mirrors,
        templates: m
            .templates
            .iter()
            .filter(|t| !t.mirrored)
            .map(|t| TemplateFile {
                id: t.id.clone(),
                aspect: t.aspect,
                model_height_px: t.model_height_px,
                edgels: t.edgels.iter().map(|e| [e.u, e.v, e.theta]).collect(),
            })
            .collect(),
        provenance,
        score_calibration: None,
        score_calibration_no_depth: None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::parse_model;

    fn sample() -> serde_json::Value {
        serde_json::json!({
            "format_version": 1, "kind": "chamfer", "name": "mug", "class": "mug", "version": "t",
            "size_prior": {"dimension": "height", "mu_m": 0.1, "sigma_m": 0.025},
            "templates": [{"id": "v0", "aspect": 1.0, "model_height_px": 50.0,
                           "edgels": [[0.0, 0.0, 0.0], [0.5, 0.0, 1.57], [1.0, 1.0, 3.0]]}]
        })
    }

    #[test]
    fn parses_and_adds_mirrors() {
        let bytes = serde_json::to_vec(&sample()).unwrap();
        let m = parse_model("m.chamfer.json", &bytes).unwrap();
        let ModelBody::Chamfer(c) = &m.body else {
            panic!("kind")
        };
        assert_eq!(c.templates.len(), 2);
        assert!(c.templates[1].mirrored);
        assert_eq!(m.sha256.len(), 64);
        // Round trip through to_file keeps the model.
        let f = to_file("mug", "t", c, serde_json::Value::Null);
        assert_eq!(f.templates.len(), 1);
        assert_eq!(&validate("x", &f).unwrap(), c);
    }

    fn expect_field(v: serde_json::Value, field: &str) {
        let bytes = serde_json::to_vec(&v).unwrap();
        match parse_model("bad.chamfer.json", &bytes) {
            Err(ModelError::Invalid { field: f, file, .. }) => {
                assert_eq!(f, field);
                assert_eq!(file, "bad.chamfer.json");
            }
            other => panic!("expected an error on {field}, got {other:?}"),
        }
    }

    #[test]
    fn names_the_bad_field() {
        let mut v = sample();
        v["format_version"] = 2.into();
        expect_field(v, "format_version");
        let mut v = sample();
        v["name"] = "../etc/passwd".into();
        expect_field(v, "name");
        let mut v = sample();
        v["templates"][0]["edgels"] = serde_json::json!([]);
        expect_field(v, "templates[0].edgels");
        let mut v = sample();
        v["size_prior"]["sigma_m"] = (-1.0).into();
        expect_field(v, "size_prior.sigma_m");
        let mut v = sample();
        v["templates"] = serde_json::json!([]);
        expect_field(v, "templates");
        let mut v = sample();
        v["kind"] = "nope".into();
        expect_field(v, "kind");
    }

    #[test]
    fn truncated_json_is_a_parse_error() {
        let bytes = serde_json::to_vec(&sample()).unwrap();
        assert!(matches!(
            parse_model("t.json", &bytes[..bytes.len() / 2]),
            Err(ModelError::Parse { .. })
        ));
    }
}
