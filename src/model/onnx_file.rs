//! The `onnx` kind: `NAME.onnx.json`, a user's image detector beside the other models.
//!
//! ```json
//! { "format_version": 1, "kind": "onnx", "name": "yolox-nano", "version": "2026-12-23",
//!   "onnx": "../shared/models-extern/yolox_nano.onnx",
//!   "sha256": "e8af0749…", "layout": "yolox", "input": 416,
//!   "class_map": { "cup": "mug", "bowl": "bowl", "bottle": "bottle" },
//!   "min_score": 0.05, "nms_iou": 0.65,
//!   "score_calibration": { "a": 0.0, "b": 1.0 } }
//! ```
//!
//! - `onnx`: the ONNX file, relative to the model file's directory (or absolute); read once
//!   at load and checked against `sha256` (hex), so a swapped or truncated file is refused.
//! - `layout`: `yolox` or `yolov8` (`yolo11` is the same output); `input`: the input width,
//!   pixels, and `input_height` (optional, the width when absent): the network runs on a
//!   `1 × 3 × input_height × input` tensor. An export's square side, or a rectangle that
//!   fits the camera's aspect with less padding (`416` × `320` for a 4:3 camera where the
//!   export is 416 square). The network's output shape must be the layout's at that input.
//! - `class_map`: image class → depthprior class. An image class is a name the model
//!   embeds (Ultralytics' `names` metadata), a COCO-80 name when an 80-class model embeds
//!   none, or a 0-based index; unmapped image classes are ignored. Each depthprior class
//!   becomes one model, named `NAME-CLASS`, all sharing one network and one run per frame.
//! - `min_score` (default 0.05), `nms_iou` (default 0.65): the network's own decode.
//! - `score_calibration`: optional, as for every kind; applied to each class's image score.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use super::{parse_score_calibration, sha256_hex, LoadedModel, ModelBody, ModelError};
use crate::onnx::decode::{InputSize, Layout};
use crate::onnx::{NetSettings, Network, OnnxModel};

/// Largest ONNX file accepted, bytes.
pub const MAX_ONNX_BYTES: u64 = 1 << 30;

/// The suffix of an `onnx` model file.
pub const SUFFIX: &str = ".onnx.json";

fn invalid(file: &str, field: &str, message: impl Into<String>) -> ModelError {
    ModelError::Invalid {
        file: file.to_string(),
        field: field.to_string(),
        message: message.into(),
    }
}

/// The fields of an `onnx` model file, as `depthprior onnx-model` writes them.
#[derive(Clone, Debug, PartialEq)]
pub struct OnnxFileSpec {
    /// Model name (each class's model is `NAME-CLASS`).
    pub name: String,
    /// Free-form version.
    pub version: String,
    /// The ONNX file as written in the model file (relative to it, or absolute).
    pub onnx: String,
    /// Hex sha256 of the ONNX file.
    pub sha256: String,
    /// Output layout.
    pub layout: Layout,
    /// Input size, pixels.
    pub input: InputSize,
    /// Image class → depthprior class, in file order.
    pub class_map: Vec<(String, String)>,
    /// Decode score floor.
    pub min_score: f32,
    /// Decode NMS overlap.
    pub nms_iou: f32,
}

impl OnnxFileSpec {
    /// The model file's JSON.
    pub fn to_json(&self) -> serde_json::Value {
        let map: serde_json::Map<String, serde_json::Value> = self
            .class_map
            .iter()
            .map(|(k, v)| (k.clone(), serde_json::Value::String(v.clone())))
            .collect();
        let mut v = serde_json::json!({
            "format_version": super::FORMAT_VERSION,
            "kind": "onnx",
            "name": self.name,
            "version": self.version,
            "onnx": self.onnx,
            "sha256": self.sha256,
            "layout": self.layout.name(),
            "input": self.input.width,
            "class_map": map,
            "min_score": round6(self.min_score),
            "nms_iou": round6(self.nms_iou),
        });
        if !self.input.is_square() {
            v["input_height"] = self.input.height.into();
        }
        v
    }
}

/// An `f32` as the decimal it was written as (`0.05`, not `0.0500000007`).
fn round6(x: f32) -> f64 {
    (x as f64 * 1e6).round() / 1e6
}

/// Parse a `--class-map` value, `image=class,image=class`; image classes may hold spaces
/// (`wine glass=mug`).
pub fn parse_class_map(s: &str) -> Result<Vec<(String, String)>, String> {
    let mut out: Vec<(String, String)> = Vec::new();
    for part in s.split(',').map(str::trim).filter(|p| !p.is_empty()) {
        let (k, v) = part
            .split_once('=')
            .ok_or_else(|| format!("class map entry {part:?} is not IMAGE_CLASS=CLASS"))?;
        let (k, v) = (k.trim(), v.trim());
        if k.is_empty() || v.is_empty() {
            return Err(format!("class map entry {part:?} has an empty side"));
        }
        out.push((k.to_string(), v.to_string()));
    }
    if out.is_empty() {
        return Err("the class map is empty".into());
    }
    Ok(out)
}

/// The fields of a parsed model file; errors name the file and the field.
fn spec_of(file: &str, v: &serde_json::Value) -> Result<OnnxFileSpec, ModelError> {
    let s = |k: &str| -> Result<String, ModelError> {
        v.get(k)
            .and_then(|x| x.as_str())
            .map(str::to_string)
            .ok_or_else(|| invalid(file, k, "must be a string"))
    };
    let name = s("name")?;
    if name.is_empty() || name.contains(['/', '\\']) {
        return Err(invalid(file, "name", "must be non-empty, without slashes"));
    }
    let layout_s = s("layout")?;
    let layout = Layout::parse(&layout_s).ok_or_else(|| {
        invalid(
            file,
            "layout",
            format!("must be \"yolox\" or \"yolov8\" (got {layout_s:?})"),
        )
    })?;
    let width = v
        .get("input")
        .and_then(|x| x.as_u64())
        .ok_or_else(|| invalid(file, "input", "must be a positive integer (pixels)"))?
        as usize;
    let height = match v.get("input_height") {
        None => width,
        Some(x) => x.as_u64().ok_or_else(|| {
            invalid(
                file,
                "input_height",
                "must be a positive integer (pixels), or absent for a square input",
            )
        })? as usize,
    };
    let input = InputSize { width, height };
    let sha256 = s("sha256")?.to_ascii_lowercase();
    if sha256.len() != 64 || !sha256.bytes().all(|b| b.is_ascii_hexdigit()) {
        return Err(invalid(file, "sha256", "must be 64 hex digits"));
    }
    let map = v
        .get("class_map")
        .and_then(|x| x.as_object())
        .filter(|m| !m.is_empty())
        .ok_or_else(|| {
            invalid(
                file,
                "class_map",
                "must be a non-empty object IMAGE_CLASS: CLASS",
            )
        })?;
    let mut class_map = Vec::new();
    for (k, c) in map {
        let c = c
            .as_str()
            .filter(|c| !c.is_empty())
            .ok_or_else(|| invalid(file, &format!("class_map.{k}"), "must be a class name"))?;
        if class_map.iter().any(|(_, d): &(String, String)| d == c) {
            return Err(invalid(
                file,
                &format!("class_map.{k}"),
                format!(
                    "class {c:?} is mapped from two image classes (give each its own model file)"
                ),
            ));
        }
        class_map.push((k.clone(), c.to_string()));
    }
    let num = |k: &str, default: f32, ok: fn(f32) -> bool| -> Result<f32, ModelError> {
        match v.get(k) {
            None | Some(serde_json::Value::Null) => Ok(default),
            Some(x) => x
                .as_f64()
                .map(|x| x as f32)
                .filter(|&x| ok(x))
                .ok_or_else(|| invalid(file, k, "must be a number in [0, 1)")),
        }
    };
    Ok(OnnxFileSpec {
        name,
        version: v
            .get("version")
            .and_then(|x| x.as_str())
            .unwrap_or("")
            .to_string(),
        onnx: s("onnx")?,
        sha256,
        layout,
        input,
        class_map,
        min_score: num("min_score", 0.05, |x| (0.0..1.0).contains(&x))?,
        nms_iou: num("nms_iou", 0.65, |x| x > 0.0 && x <= 1.0)?,
    })
}

/// The ONNX file a model file at `model_file` names: relative to its directory.
pub fn onnx_path(model_file: &Path, onnx: &str) -> PathBuf {
    let p = Path::new(onnx);
    if p.is_absolute() {
        p.to_path_buf()
    } else {
        model_file.parent().unwrap_or(Path::new(".")).join(p)
    }
}

/// Load an `onnx` model file: one model per mapped class, sharing one network. `bytes` are
/// the model file's, read from `path`; the ONNX file is read from beside it.
pub fn load(path: &Path, bytes: &[u8]) -> Result<Vec<LoadedModel>, ModelError> {
    let file = path.display().to_string();
    let v: serde_json::Value = serde_json::from_slice(bytes).map_err(|e| ModelError::Parse {
        file: file.clone(),
        message: e.to_string(),
    })?;
    let spec = spec_of(&file, &v)?;
    let calibration = parse_score_calibration(&file, &v, "score_calibration")?;
    let onnx = onnx_path(path, &spec.onnx);
    let onnx_name = onnx.display().to_string();
    let meta = std::fs::metadata(&onnx)
        .map_err(|e| invalid(&file, "onnx", format!("cannot read {onnx_name}: {e}")))?;
    if meta.len() > MAX_ONNX_BYTES {
        return Err(invalid(
            &file,
            "onnx",
            format!(
                "{onnx_name}: {} bytes exceeds the limit of {MAX_ONNX_BYTES}",
                meta.len()
            ),
        ));
    }
    let onnx_bytes = std::fs::read(&onnx)
        .map_err(|e| invalid(&file, "onnx", format!("cannot read {onnx_name}: {e}")))?;
    let got = sha256_hex(&onnx_bytes);
    if got != spec.sha256 {
        return Err(invalid(
            &file,
            "sha256",
            format!(
                "{onnx_name} has sha256 {got} ({} bytes), not the {} this file names: the ONNX file changed or is truncated",
                onnx_bytes.len(),
                spec.sha256
            ),
        ));
    }
    let settings = NetSettings {
        min_score: spec.min_score,
        nms_iou: spec.nms_iou,
        wanted: Vec::new(),
    };
    let mut net = Network::from_bytes(&onnx_bytes, spec.layout, spec.input, settings)
        .map_err(|m| invalid(&file, "onnx", format!("{onnx_name}: {m}")))?;
    let mut classes = Vec::new();
    for (image, class) in &spec.class_map {
        let i = net
            .class_index(image)
            .map_err(|m| invalid(&file, &format!("class_map.{image}"), m))?;
        classes.push((i, image.clone(), class.clone()));
    }
    net.settings.wanted = classes.iter().map(|c| c.0).collect();
    let net = Arc::new(net);
    let sha = sha256_hex(bytes);
    Ok(classes
        .into_iter()
        .map(|(i, image, class)| LoadedModel {
            name: format!("{}-{class}", spec.name),
            class,
            version: spec.version.clone(),
            sha256: sha.clone(),
            source: file.clone(),
            size_prior: None,
            score_calibration: calibration,
            score_calibration_no_depth: None,
            body: ModelBody::Onnx(OnnxModel {
                net: Arc::clone(&net),
                image_class: i,
                image_class_name: image,
            }),
        })
        .collect())
}

/// The relative path from directory `from` to `to` (both made absolute against the current
/// directory), for the model file's `onnx` field; `to` as given when no relative path
/// exists (another drive).
pub fn relative_path(from_dir: &Path, to: &Path) -> PathBuf {
    let abs = |p: &Path| {
        std::fs::canonicalize(p).unwrap_or_else(|_| {
            std::env::current_dir()
                .map(|d| d.join(p))
                .unwrap_or_else(|_| p.to_path_buf())
        })
    };
    let (a, b) = (abs(from_dir), abs(to));
    let (ac, bc): (Vec<_>, Vec<_>) = (a.components().collect(), b.components().collect());
    if ac.first() != bc.first() {
        return to.to_path_buf();
    }
    let common = ac.iter().zip(&bc).take_while(|(x, y)| x == y).count();
    let mut out = PathBuf::new();
    for _ in common..ac.len() {
        out.push("..");
    }
    for c in &bc[common..] {
        out.push(c.as_os_str());
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn class_maps_parse_and_fail_clearly() {
        assert_eq!(
            parse_class_map("cup=mug, wine glass = mug2,41=bowl").unwrap(),
            vec![
                ("cup".to_string(), "mug".to_string()),
                ("wine glass".to_string(), "mug2".to_string()),
                ("41".to_string(), "bowl".to_string())
            ]
        );
        assert!(parse_class_map("cup")
            .unwrap_err()
            .contains("IMAGE_CLASS=CLASS"));
        assert!(parse_class_map("").is_err());
        assert!(parse_class_map("=mug").is_err());
    }

    #[test]
    fn relative_paths_walk_up_and_down() {
        let d = std::env::temp_dir().join(format!("dp-rel-{}", std::process::id()));
        std::fs::create_dir_all(d.join("a/b")).unwrap();
        std::fs::create_dir_all(d.join("c")).unwrap();
        std::fs::write(d.join("c/m.onnx"), b"x").unwrap();
        assert_eq!(
            relative_path(&d.join("a/b"), &d.join("c/m.onnx")),
            PathBuf::from("../../c/m.onnx")
        );
        assert_eq!(
            onnx_path(&d.join("a/b/x.onnx.json"), "../../c/m.onnx"),
            d.join("a/b/../../c/m.onnx")
        );
        std::fs::remove_dir_all(&d).unwrap();
    }

    #[test]
    fn fields_are_checked_by_name() {
        let good = serde_json::json!({
            "format_version": 1, "kind": "onnx", "name": "n", "onnx": "x.onnx",
            "sha256": "00".repeat(32), "layout": "yolox", "input": 416,
            "class_map": {"cup": "mug"}
        });
        assert!(spec_of("f", &good).is_ok());
        for (field, val) in [
            ("layout", serde_json::json!("ssd")),
            ("sha256", serde_json::json!("abc")),
            ("class_map", serde_json::json!({})),
            ("input", serde_json::json!(-1)),
            ("min_score", serde_json::json!(2.0)),
            ("name", serde_json::json!("a/b")),
        ] {
            let mut v = good.clone();
            v[field] = val;
            match spec_of("f.onnx.json", &v) {
                Err(ModelError::Invalid { field: f, file, .. }) => {
                    assert_eq!((file.as_str(), f.as_str()), ("f.onnx.json", field));
                }
                other => panic!("{field}: {other:?}"),
            }
        }
        let mut two = good.clone();
        two["class_map"] = serde_json::json!({"cup": "mug", "wine glass": "mug"});
        let e = spec_of("f", &two).unwrap_err().to_string();
        assert!(e.contains("mapped from two"), "{e}");
    }
}
