//! `depthprior onnx-model`: write the model file (`NAME.onnx.json`) of a user's ONNX image
//! detector, checked by loading it exactly as `serve` will.

use std::path::PathBuf;

use depthprior::model::onnx_file::{self, OnnxFileSpec};
use depthprior::model::sha256_hex;
use depthprior::onnx::decode::{InputSize, Layout};

use super::common::read;

/// Write `NAME.onnx.json` for an ONNX image detector: its path (relative to the model
/// file) and sha256, layout, input size and class map. The file is then loaded as `serve`
/// loads it, so a wrong layout, input or class map fails here.
#[derive(clap::Args, Debug)]
pub struct OnnxModelArgs {
    /// The ONNX file (YOLOX raw head, or a YOLOv8/11 export).
    #[arg(long)]
    pub onnx: PathBuf,
    /// Output layout: `yolox` (1×A×(5+C), BGR 0–255, top-left letterbox) or `yolov8`
    /// (1×(4+C)×A, RGB/255, centred letterbox; also YOLO11).
    #[arg(long, value_parser = ["yolox", "yolov8", "yolo11"])]
    pub layout: String,
    /// Input size, pixels: the export's square side (`416`), or `WxH` where the export
    /// accepts other shapes (YOLOX and Ultralytics exports with dynamic axes, or a graph
    /// whose reshapes follow the input): `416x320` holds a 4:3 frame at the scale of the
    /// 416 square with 77 % of its pixels. Each side a multiple of 32.
    #[arg(long, default_value = "416", value_parser = InputSize::parse)]
    pub input: InputSize,
    /// Image classes to depthprior classes, `IMAGE=CLASS,...`: an image class is a name
    /// the model embeds, a COCO-80 name for an 80-class model without names, or a 0-based
    /// index. Unmapped image classes are ignored.
    #[arg(long, value_name = "IMAGE=CLASS,...")]
    pub class_map: String,
    /// Drop image boxes scoring below this before the network's NMS.
    #[arg(long, default_value_t = 0.05)]
    pub min_score: f32,
    /// The network's own per-class NMS overlap.
    #[arg(long, default_value_t = 0.65)]
    pub nms_iou: f32,
    /// Model name (default: the file name before `.onnx.json`).
    #[arg(long)]
    pub name: Option<String>,
    /// Free-form version string.
    #[arg(long, default_value = "")]
    pub version: String,
    /// Output model file, `DIR/NAME.onnx.json`.
    #[arg(long)]
    pub out: PathBuf,
}

/// Write and check the model file.
pub fn run(a: OnnxModelArgs) -> Result<(), String> {
    let out_name = a
        .out
        .file_name()
        .and_then(|s| s.to_str())
        .unwrap_or("")
        .to_string();
    let Some(stem) = out_name.strip_suffix(onnx_file::SUFFIX) else {
        return Err(format!(
            "--out {}: the model file's name must end in {}",
            a.out.display(),
            onnx_file::SUFFIX
        ));
    };
    let bytes = read(&a.onnx)?;
    let dir = a
        .out
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from("."));
    std::fs::create_dir_all(&dir).map_err(|e| format!("{}: {e}", dir.display()))?;
    let spec = OnnxFileSpec {
        name: a.name.clone().unwrap_or_else(|| stem.to_string()),
        version: a.version.clone(),
        onnx: onnx_file::relative_path(&dir, &a.onnx)
            .to_string_lossy()
            .into_owned(),
        sha256: sha256_hex(&bytes),
        layout: Layout::parse(&a.layout).ok_or("--layout: yolox or yolov8")?,
        input: a.input,
        class_map: onnx_file::parse_class_map(&a.class_map)
            .map_err(|e| format!("--class-map: {e}"))?,
        min_score: a.min_score,
        nms_iou: a.nms_iou,
    };
    let text = serde_json::to_string_pretty(&spec.to_json()).map_err(|e| e.to_string())? + "\n";
    // Check before writing: load from the bytes as if the file were at --out.
    let models = onnx_file::load(&a.out, text.as_bytes()).map_err(|e| e.to_string())?;
    std::fs::write(&a.out, &text).map_err(|e| format!("{}: {e}", a.out.display()))?;
    for m in &models {
        eprintln!("{}: model {} (class {})", a.out.display(), m.name, m.class);
    }
    Ok(())
}
