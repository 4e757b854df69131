//! Versioned on-disk model formats and the [`Registry`] of loaded models.
//!
//! A model file is JSON with a `format_version` and a `kind` (`chamfer`, `boost` or `shape`). The
//! registry is loaded once (start-up or reload), validated whole, and never mutated: a reload
//! builds a new one and swaps it in.
//!
//! - [`chamfer_file`], [`boost_file`], [`shape_file`]: the three `kind`s' JSON formats;
//! - [`calibration`]: the per-model score calibration a file carries (and its fit).
//!
//! Layering: `model` sits above the families ([`crate::chamfer`], [`crate::boost`]) and the
//! shared [`crate::window`] primitives, and below the facade (`detect`), which it never
//! imports; [`ModelBody::scorer`] is how the facade reaches a family.

pub mod boost_file;
pub mod calibration;
pub mod chamfer_file;
pub mod fusion;
pub mod fusion_file;
pub mod grouping_file;
pub mod onnx_file;
pub mod shape_file;

use std::path::{Path, PathBuf};
use std::sync::Arc;

use calibration::ScoreCalibration;

use sha2::{Digest, Sha256};

use crate::boost::BoostModel;
use crate::chamfer::ChamferModel;
use crate::onnx::OnnxModel;
use crate::prior::SizePrior;
use crate::shape::ShapeModel;
use crate::window::Scorer;

/// The only `format_version` this build reads and writes.
pub const FORMAT_VERSION: u32 = 1;
/// Largest model file accepted, bytes.
pub const MAX_MODEL_BYTES: u64 = 64 * 1024 * 1024;

/// Why a model could not be loaded. Messages name the file and, where possible, the field.
#[derive(Debug, thiserror::Error)]
pub enum ModelError {
    /// The file could not be read.
    #[error("{file}: cannot read: {source}")]
    Io {
        /// Path.
        file: String,
        /// OS error.
        source: std::io::Error,
    },
    /// Not JSON, truncated, or the wrong shape.
    #[error("{file}: invalid model JSON: {message}")]
    Parse {
        /// Path.
        file: String,
        /// serde's message (line and column).
        message: String,
    },
    /// A field that parsed but is out of range.
    #[error("{file}: field `{field}`: {message}")]
    Invalid {
        /// Path.
        file: String,
        /// Dotted field path.
        field: String,
        /// What is wrong, with the limit.
        message: String,
    },
    /// Two files define the same model name.
    #[error("{file}: model name `{name}` is already defined by {other}")]
    Duplicate {
        /// Path.
        file: String,
        /// The name.
        name: String,
        /// The earlier file.
        other: String,
    },
    /// The directory holds no model.
    #[error("{dir}: no model files (*.chamfer.json, *.boost.json, *.shape.json, *.onnx.json)")]
    Empty {
        /// Directory.
        dir: String,
    },
}

/// The detector part of a model.
#[derive(Clone, Debug, PartialEq)]
pub enum ModelBody {
    /// Silhouette templates with a scale prior (paper 000).
    Chamfer(ChamferModel),
    /// Boosted cascade with geometric priors (paper 001).
    Boost(BoostModel),
    /// Object segments scored by their 3D shape and size (a shared JointBoost classifier).
    Shape(ShapeModel),
    /// One class of a user's ONNX image detector (`*.onnx.json`).
    Onnx(OnnxModel),
}

impl ModelBody {
    /// The family's window search, through the trait the facade calls.
    pub fn scorer(&self) -> &dyn Scorer {
        match self {
            ModelBody::Chamfer(m) => m,
            ModelBody::Boost(m) => m,
            ModelBody::Shape(m) => m,
            ModelBody::Onnx(m) => m,
        }
    }

    /// `chamfer`, `boost`, `shape` or `onnx`.
    pub fn kind(&self) -> &'static str {
        match self {
            ModelBody::Chamfer(_) => "chamfer",
            ModelBody::Boost(_) => "boost",
            ModelBody::Shape(_) => "shape",
            ModelBody::Onnx(_) => "onnx",
        }
    }
}

/// One validated model and its provenance.
#[derive(Clone, Debug, PartialEq)]
pub struct LoadedModel {
    /// Unique name (from the file's `name`).
    pub name: String,
    /// Class it detects.
    pub class: String,
    /// Free-form version string from the file.
    pub version: String,
    /// SHA-256 of the file bytes, hex.
    pub sha256: String,
    /// Where it came from (informational; never re-read by a request).
    pub source: String,
    /// The size prior, if the model has one.
    pub size_prior: Option<SizePrior>,
    /// Map from raw to calibrated scores (file field `score_calibration: {a, b[, input]}`), if
    /// any.
    pub score_calibration: Option<ScoreCalibration>,
    /// The map for windows without usable depth, whose depth priors are neutral (file field
    /// `score_calibration_no_depth: {a, b}`), fitted on the same cross-validation with the
    /// frames' depth removed. Such windows use `score_calibration` when this is absent.
    pub score_calibration_no_depth: Option<ScoreCalibration>,
    /// The detector.
    pub body: ModelBody,
}

/// All loaded models, immutable once built.
#[derive(Clone, Debug, Default)]
pub struct Registry {
    /// Models, sorted by name.
    pub models: Vec<LoadedModel>,
    /// Unix time of loading, milliseconds.
    pub loaded_at_unix_ms: u64,
    /// The learned grouping of the scene stage (`grouping.json` in a model directory), if
    /// one was loaded: the detector passes it to the segmentation.
    pub grouping: Option<crate::scene::grouping::GroupingModel>,
    /// What `grouping` was loaded from (its file, digest and provenance), when a model
    /// directory's `grouping.json` was loaded.
    pub grouping_info: Option<grouping_file::GroupingInfo>,
    /// The learned fusion of an image model with the shape family (`fusion.json` in a model
    /// directory, [`fusion`]), if one was loaded: the detector's default fusion then scores
    /// the classes it covers by it when an image model of the class is selected.
    pub fusion: Option<fusion::LearnedFusion>,
}

/// Hex SHA-256 of `bytes`.
pub fn sha256_hex(bytes: &[u8]) -> String {
    let d = Sha256::digest(bytes);
    d.iter().map(|b| format!("{b:02x}")).collect()
}

/// Parse one model file's bytes; `file` names it in errors.
pub fn parse_model(file: &str, bytes: &[u8]) -> Result<LoadedModel, ModelError> {
    let v: serde_json::Value = serde_json::from_slice(bytes).map_err(|e| ModelError::Parse {
        file: file.to_string(),
        message: e.to_string(),
    })?;
    let version = v.get("format_version").and_then(|x| x.as_u64());
    if version != Some(FORMAT_VERSION as u64) {
        return Err(ModelError::Invalid {
            file: file.to_string(),
            field: "format_version".into(),
            message: format!(
                "must be {FORMAT_VERSION} (got {})",
                v.get("format_version")
                    .map(|x| x.to_string())
                    .unwrap_or_else(|| "nothing".into())
            ),
        });
    }
    let kind = v.get("kind").and_then(|x| x.as_str()).unwrap_or("");
    let sha = sha256_hex(bytes);
    let score_calibration = parse_score_calibration(file, &v, "score_calibration")?;
    let score_calibration_no_depth =
        parse_score_calibration(file, &v, "score_calibration_no_depth")?;
    let mut m = match kind {
        "chamfer" => chamfer_file::from_json(file, v, sha),
        "boost" => boost_file::from_json(file, v, sha),
        "shape" => shape_file::from_json(file, v, sha),
        "onnx" => Err(ModelError::Invalid {
            file: file.to_string(),
            field: "kind".into(),
            message: "an onnx model file names an ONNX file beside it and maps several classes: load it from its path (Registry::load_paths)".into(),
        }),
        other => Err(ModelError::Invalid {
            file: file.to_string(),
            field: "kind".into(),
            message: format!(
                "must be \"chamfer\", \"boost\", \"shape\" or \"onnx\" (got {other:?})"
            ),
        }),
    }?;
    m.score_calibration = score_calibration;
    m.score_calibration_no_depth = score_calibration_no_depth;
    Ok(m)
}

/// The optional `field: {"a": .., "b": ..}` of a model file (either kind).
pub(crate) fn parse_score_calibration(
    file: &str,
    v: &serde_json::Value,
    field: &str,
) -> Result<Option<ScoreCalibration>, ModelError> {
    let Some(c) = v.get(field).filter(|c| !c.is_null()) else {
        return Ok(None);
    };
    let num = |k: &str| c.get(k).and_then(|x| x.as_f64()).map(|x| x as f32);
    let input = match c.get("input").filter(|x| !x.is_null()) {
        None => calibration::CalibrationInput::Score,
        Some(x) => x
            .as_str()
            .and_then(calibration::CalibrationInput::parse)
            .ok_or_else(|| ModelError::Invalid {
                file: file.to_string(),
                field: format!("{field}.input"),
                message: format!("must be \"score\" or \"appearance\" (got {x})"),
            })?,
    };
    match (num("a"), num("b")) {
        (Some(a), Some(b)) => ScoreCalibration::new(a, b)
            .map(|c| Some(c.with_input(input)))
            .ok_or_else(|| ModelError::Invalid {
                file: file.to_string(),
                field: field.into(),
                message: format!(
                    "a must be finite and b finite and at least {} (got a {a}, b {b})",
                    calibration::MIN_SLOPE
                ),
            }),
        _ => Err(ModelError::Invalid {
            file: file.to_string(),
            field: field.into(),
            message: "must be an object with numbers a and b".into(),
        }),
    }
}

/// The `score_calibration` field of a model file (`input` only when it is not the raw
/// score, so that files of raw-score maps stay as they were).
pub fn score_calibration_json(c: &ScoreCalibration) -> serde_json::Value {
    match c.input {
        calibration::CalibrationInput::Score => serde_json::json!({ "a": c.a, "b": c.b }),
        i => serde_json::json!({ "a": c.a, "b": c.b, "input": i.name() }),
    }
}

/// Whether a path looks like a model file.
pub fn is_model_file(p: &Path) -> bool {
    let n = p.file_name().and_then(|s| s.to_str()).unwrap_or("");
    n.ends_with(".chamfer.json")
        || n.ends_with(".boost.json")
        || n.ends_with(".shape.json")
        || n.ends_with(onnx_file::SUFFIX)
}

impl Registry {
    /// Build from already-parsed models; fails on duplicate names.
    pub fn from_models(mut models: Vec<LoadedModel>) -> Result<Registry, ModelError> {
        models.sort_by(|a, b| a.name.cmp(&b.name));
        for w in models.windows(2) {
            if w[0].name == w[1].name {
                return Err(ModelError::Duplicate {
                    file: w[1].source.clone(),
                    name: w[1].name.clone(),
                    other: w[0].source.clone(),
                });
            }
        }
        let loaded_at_unix_ms = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_millis() as u64)
            .unwrap_or(0);
        Ok(Registry {
            models,
            loaded_at_unix_ms,
            grouping: None,
            grouping_info: None,
            fusion: None,
        })
    }

    /// Load model files and directories (every `*.chamfer.json` / `*.boost.json` /
    /// `*.shape.json` directly in a
    /// directory). Any bad file fails the whole load.
    pub fn load_paths(paths: &[PathBuf]) -> Result<Registry, ModelError> {
        let mut files = Vec::new();
        let mut grouping = None;
        let mut grouping_info = None;
        let mut fused = None;
        for p in paths {
            if p.is_dir() {
                let g = p.join(grouping_file::GROUPING_FILE);
                if g.is_file() {
                    let (m, info) = load_grouping_with_info(&g)?;
                    grouping = Some(m);
                    grouping_info = Some(info);
                }
                let f = p.join(fusion_file::FUSION_FILE);
                if f.is_file() {
                    fused = Some(load_fusion(&f)?);
                }
                let rd = std::fs::read_dir(p).map_err(|e| ModelError::Io {
                    file: p.display().to_string(),
                    source: e,
                })?;
                let mut found: Vec<PathBuf> = rd
                    .filter_map(|e| e.ok().map(|e| e.path()))
                    .filter(|p| p.is_file() && is_model_file(p))
                    .collect();
                found.sort();
                if found.is_empty() {
                    return Err(ModelError::Empty {
                        dir: p.display().to_string(),
                    });
                }
                files.extend(found);
            } else {
                files.push(p.clone());
            }
        }
        let mut models = Vec::with_capacity(files.len());
        for f in files {
            models.extend(load_models(&f)?);
        }
        let mut r = Registry::from_models(models)?;
        r.grouping = grouping;
        r.grouping_info = grouping_info;
        r.fusion = fused;
        Ok(r)
    }

    /// Index of the model called `name`.
    pub fn index_of(&self, name: &str) -> Option<usize> {
        self.models.iter().position(|m| m.name == name)
    }

    /// The model called `name`.
    pub fn get(&self, name: &str) -> Option<&LoadedModel> {
        self.models.iter().find(|m| m.name == name)
    }
}

/// Read and parse a `grouping.json`, refusing files over [`MAX_MODEL_BYTES`].
pub fn load_grouping(path: &Path) -> Result<crate::scene::grouping::GroupingModel, ModelError> {
    load_grouping_with_info(path).map(|(m, _)| m)
}

/// [`load_grouping`], and what the file is ([`grouping_file::GroupingInfo`]).
pub fn load_grouping_with_info(
    path: &Path,
) -> Result<
    (
        crate::scene::grouping::GroupingModel,
        grouping_file::GroupingInfo,
    ),
    ModelError,
> {
    let file = path.display().to_string();
    let bytes = read_bounded(path)?;
    grouping_file::parse_grouping_with_info(&file, &bytes)
}

/// Read and parse a `fusion.json`, refusing files over [`MAX_MODEL_BYTES`].
pub fn load_fusion(path: &Path) -> Result<fusion::LearnedFusion, ModelError> {
    let file = path.display().to_string();
    let bytes = read_bounded(path)?;
    fusion_file::parse_fusion(&file, &bytes)
}

/// Read and parse one model file, refusing files over [`MAX_MODEL_BYTES`].
pub fn load_file(path: &Path) -> Result<LoadedModel, ModelError> {
    let file = path.display().to_string();
    let bytes = read_bounded(path)?;
    parse_model(&file, &bytes)
}

/// Read and parse one model file, refusing files over [`MAX_MODEL_BYTES`]: its model, or
/// for an `*.onnx.json` file one model per mapped class ([`onnx_file::load`]).
pub fn load_models(path: &Path) -> Result<Vec<LoadedModel>, ModelError> {
    let is_onnx = path
        .file_name()
        .and_then(|s| s.to_str())
        .is_some_and(|n| n.ends_with(onnx_file::SUFFIX));
    if is_onnx {
        let bytes = read_bounded(path)?;
        onnx_file::load(path, &bytes)
    } else {
        load_file(path).map(|m| vec![m])
    }
}

/// A file's bytes, refusing files over [`MAX_MODEL_BYTES`] before reading them.
fn read_bounded(path: &Path) -> Result<Vec<u8>, ModelError> {
    let file = path.display().to_string();
    let meta = std::fs::metadata(path).map_err(|e| ModelError::Io {
        file: file.clone(),
        source: e,
    })?;
    if meta.len() > MAX_MODEL_BYTES {
        return Err(ModelError::Invalid {
            file,
            field: "(file size)".into(),
            message: format!(
                "{} bytes exceeds the limit of {MAX_MODEL_BYTES}",
                meta.len()
            ),
        });
    }
    std::fs::read(path).map_err(|e| ModelError::Io { file, source: e })
}

/// Shared handle to a registry, for the server's atomic swap.
pub type SharedRegistry = Arc<Registry>;

#[cfg(test)]
mod tests {
    use super::*;

    const SQUARE: &str = include_str!("../../tests/data/models/square.chamfer.json");

    fn with_calibration(c: serde_json::Value) -> Vec<u8> {
        let mut v: serde_json::Value = serde_json::from_str(SQUARE).unwrap();
        v["score_calibration"] = c;
        serde_json::to_vec(&v).unwrap()
    }

    #[test]
    fn score_calibration_is_optional_parsed_and_validated() {
        let plain = parse_model("square.chamfer.json", SQUARE.as_bytes()).unwrap();
        assert_eq!(plain.score_calibration, None);
        let ok = parse_model(
            "f.chamfer.json",
            &with_calibration(score_calibration_json(
                &ScoreCalibration::new(-0.5, 1.5).unwrap(),
            )),
        )
        .unwrap();
        assert_eq!(ok.score_calibration, ScoreCalibration::new(-0.5, 1.5));
        // A map of the appearance round-trips; a file without `input` maps the raw score.
        let before = ScoreCalibration::new(-0.5, 1.5)
            .unwrap()
            .with_input(calibration::CalibrationInput::Appearance);
        let back = parse_model(
            "f.chamfer.json",
            &with_calibration(score_calibration_json(&before)),
        )
        .unwrap();
        assert_eq!(back.score_calibration, Some(before));
        match parse_model(
            "f.chamfer.json",
            &with_calibration(serde_json::json!({"a": 0.0, "b": 1.0, "input": "raw"})),
        ) {
            Err(ModelError::Invalid { field, message, .. }) => {
                assert_eq!(field, "score_calibration.input");
                assert!(message.contains("appearance"), "{message}");
            }
            other => panic!("{other:?}"),
        }
        for bad in [
            serde_json::json!({"a": 0.0, "b": 0.0}),
            serde_json::json!({"a": 0.0}),
            serde_json::json!("flat"),
            serde_json::json!({"a": 1e39, "b": 1.0}),
        ] {
            match parse_model("f.chamfer.json", &with_calibration(bad.clone())) {
                Err(ModelError::Invalid { file, field, .. }) => {
                    assert_eq!(
                        (file.as_str(), field.as_str()),
                        ("f.chamfer.json", "score_calibration"),
                        "{bad}"
                    );
                }
                other => panic!("{bad}: {other:?}"),
            }
        }
    }

    use proptest::prelude::*;

    fn chamfer_bytes() -> Vec<u8> {
        let f = serde_json::json!({
            "format_version": 1, "kind": "chamfer", "name": "mug", "class": "mug", "version": "t",
            "size_prior": {"dimension": "height", "mu_m": 0.1, "sigma_m": 0.025},
            "templates": [{"id": "v0", "aspect": 1.0, "model_height_px": 50.0,
                           "edgels": [[0.0, 0.0, 0.0], [0.5, 0.0, 1.57], [1.0, 1.0, 3.0]]}]
        });
        serde_json::to_vec(&f).unwrap()
    }

    fn boost_bytes() -> Vec<u8> {
        let f = serde_json::json!({
            "format_version": 1, "kind": "boost", "name": "cascade", "class": "mug",
            "window": {"width": 16, "height": 16},
            "scales": {"min": 1.0, "max": 2.0, "step": 1.5}, "stride_fraction": 0.25,
            "stumps": [{"feature": 12, "threshold": 0.25, "polarity": 1, "alpha": 0.7}],
            "stages": [{"end": 1, "threshold": -0.7}]
        });
        serde_json::to_vec(&f).unwrap()
    }

    #[test]
    fn the_seeds_load() {
        parse_model("a.chamfer.json", &chamfer_bytes()).unwrap();
        parse_model("a.boost.json", &boost_bytes()).unwrap();
    }

    fn check(bytes: &[u8]) -> Result<(), TestCaseError> {
        if let Err(e) = parse_model("p.model.json", bytes) {
            let msg = e.to_string();
            prop_assert!(msg.starts_with("p.model.json: "), "{}", msg);
            let typed = matches!(e, ModelError::Parse { .. } | ModelError::Invalid { .. });
            prop_assert!(typed, "{:?}", e);
        }
        Ok(())
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(256))]

        /// Arbitrary bytes: a typed error naming the file, never a panic.
        #[test]
        fn arbitrary_bytes_are_a_typed_error(bytes in proptest::collection::vec(any::<u8>(), 0..400)) {
            check(&bytes)?;
        }

        /// A valid chamfer or boost file with bytes changed and cut: a model or a typed error.
        #[test]
        fn corrupted_model_files_are_a_typed_error(
            boost in any::<bool>(),
            edits in proptest::collection::vec((any::<usize>(), any::<u8>()), 1..6),
            cut in any::<usize>(),
        ) {
            let mut b = if boost { boost_bytes() } else { chamfer_bytes() };
            for (pos, v) in edits {
                let i = pos % b.len();
                b[i] = v;
            }
            b.truncate(1 + cut % b.len());
            check(&b)?;
        }
    }

    #[test]
    fn a_model_directory_loads_its_grouping_and_refuses_a_bad_one_by_field() {
        let dir = std::env::temp_dir().join(format!("dp-grouping-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        std::fs::write(dir.join("square.chamfer.json"), SQUARE).unwrap();
        let reg = Registry::load_paths(std::slice::from_ref(&dir)).unwrap();
        assert!(reg.grouping.is_none());
        let m = crate::scene::grouping::GroupingModel {
            weights: [0.5; crate::scene::grouping::N_REL + 1],
            threshold: 0.9,
        };
        let doc = grouping_file::grouping_json(&m, serde_json::Value::Null);
        std::fs::write(dir.join("grouping.json"), doc.to_string()).unwrap();
        let reg = Registry::load_paths(std::slice::from_ref(&dir)).unwrap();
        assert_eq!(reg.grouping, Some(m));
        let info = reg.grouping_info.as_ref().expect("its file is described");
        assert_eq!(info.file, "grouping.json");
        assert_eq!(info.sha256, sha256_hex(doc.to_string().as_bytes()));
        let mut bad = doc.clone();
        bad["threshold"] = serde_json::json!(-1);
        std::fs::write(dir.join("grouping.json"), bad.to_string()).unwrap();
        let e = Registry::load_paths(std::slice::from_ref(&dir))
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("grouping.json") && e.contains("threshold"),
            "{e}"
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
