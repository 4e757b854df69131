//! The `onnx` family: a user's image detector (an ONNX export of YOLOX or YOLOv8/11), run in
//! pure Rust with `tract-onnx`, as one more [`Scorer`].
//!
//! - [`Network`]: the parsed, optimised network with its [`decode::Layout`], input size,
//!   class count and class names, built from the ONNX file's bytes ([`Network::from_bytes`]:
//!   the model layer reads the file and checks its sha256; this module does no I/O). Its
//!   output shape is checked against the layout at load.
//! - [`Network::detect`]: letterbox → inference → decode → the network's own per-class NMS,
//!   boxes in frame pixels. Deterministic: tract runs on the calling thread (a rayon worker
//!   in serving).
//! - [`OnnxModel`]: one depthprior class of a network (the model file's class map names
//!   several; each becomes its own model, sharing one [`Network`] and one run per frame
//!   through [`FrameFeatures::image_boxes`]). Its candidates are the image boxes of its image
//!   class; in a region search the facade snaps them to the depth segments and gives them
//!   their 3D facts like any family's.
//!
//! Layering: above [`crate::window`], [`crate::geometry`] and [`crate::raster`]; no other
//! family, no model file, no facade.

pub mod decode;
pub mod tiny;

use std::sync::Arc;
use std::time::Instant;

use tract_onnx::prelude::*;

use crate::window::features::{ImageBox, ImageBoxes};
use crate::window::{
    check_deadline, Candidate, DetectError, FrameFeatures, Scorer, SearchParams, SearchStats,
};
use decode::{InputSize, Layout, RawBox};

/// The smallest frame side an image model accepts, pixels: below it a letterbox has nothing
/// to show the network (a 1×1 image is refused with [`DetectError::ImageTooSmall`]).
pub const MIN_IMAGE_SIDE: usize = 8;

/// Largest accepted network input side, pixels.
pub const MAX_INPUT: usize = decode::MAX_INPUT_SIDE;

/// At most this many boxes per image class survive the network's own NMS.
pub const MAX_BOXES_PER_CLASS: usize = 100;

/// The 80 COCO class names in the order of the standard YOLOX and YOLOv8 exports (0-based),
/// for files that embed no names.
pub const COCO80: [&str; 80] = [
    "person",
    "bicycle",
    "car",
    "motorcycle",
    "airplane",
    "bus",
    "train",
    "truck",
    "boat",
    "traffic light",
    "fire hydrant",
    "stop sign",
    "parking meter",
    "bench",
    "bird",
    "cat",
    "dog",
    "horse",
    "sheep",
    "cow",
    "elephant",
    "bear",
    "zebra",
    "giraffe",
    "backpack",
    "umbrella",
    "handbag",
    "tie",
    "suitcase",
    "frisbee",
    "skis",
    "snowboard",
    "sports ball",
    "kite",
    "baseball bat",
    "baseball glove",
    "skateboard",
    "surfboard",
    "tennis racket",
    "bottle",
    "wine glass",
    "cup",
    "fork",
    "knife",
    "spoon",
    "bowl",
    "banana",
    "apple",
    "sandwich",
    "orange",
    "broccoli",
    "carrot",
    "hot dog",
    "pizza",
    "donut",
    "cake",
    "chair",
    "couch",
    "potted plant",
    "bed",
    "dining table",
    "toilet",
    "tv",
    "laptop",
    "mouse",
    "remote",
    "keyboard",
    "cell phone",
    "microwave",
    "oven",
    "toaster",
    "sink",
    "refrigerator",
    "book",
    "clock",
    "vase",
    "scissors",
    "teddy bear",
    "hair drier",
    "toothbrush",
];

/// How a network's boxes are kept: the settings of its model file.
#[derive(Clone, Debug, PartialEq)]
pub struct NetSettings {
    /// Boxes scoring below this are dropped before NMS, in `[0, 1)`.
    pub min_score: f32,
    /// The network's own per-class NMS overlap (YOLOX's demo: 0.65).
    pub nms_iou: f32,
    /// The image classes any model of this network reads (the class map's), 0-based.
    pub wanted: Vec<usize>,
}

/// A loaded image detector.
pub struct Network {
    plan: Arc<TypedRunnableModel>,
    /// Output layout.
    pub layout: Layout,
    /// Input size, pixels (the export's square, or a rectangle for a camera's aspect).
    pub input: InputSize,
    /// Number of image classes (from the output shape).
    pub classes: usize,
    /// Class names: the file's own (`names` metadata, as Ultralytics writes it), else COCO-80
    /// when the model has 80 classes, else none.
    pub names: Vec<String>,
    /// Hex sha256 of the ONNX bytes: the network's identity (per-frame cache key).
    pub sha256: String,
    /// Which boxes it keeps.
    pub settings: NetSettings,
}

impl std::fmt::Debug for Network {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Network")
            .field("layout", &self.layout)
            .field("input", &self.input)
            .field("classes", &self.classes)
            .field("sha256", &self.sha256)
            .field("settings", &self.settings)
            .finish_non_exhaustive()
    }
}

impl PartialEq for Network {
    fn eq(&self, o: &Network) -> bool {
        self.sha256 == o.sha256
            && self.layout == o.layout
            && self.input == o.input
            && self.settings == o.settings
    }
}

/// Parse Ultralytics' `names` metadata (`{0: 'person', 1: 'bicycle'}`) or a JSON list of
/// strings; `None` if it is neither.
pub fn parse_names(s: &str) -> Option<Vec<String>> {
    if let Ok(v) = serde_json::from_str::<Vec<String>>(s) {
        return Some(v);
    }
    let body = s.trim().strip_prefix('{')?.strip_suffix('}')?;
    let mut out = Vec::new();
    let mut rest = body.trim();
    while !rest.is_empty() {
        let (id, r) = rest.split_once(':')?;
        let id: usize = id.trim().parse().ok()?;
        let r = r.trim_start();
        let q = r.chars().next()?;
        if q != '\'' && q != '"' {
            return None;
        }
        let end = r[1..].find(q)? + 1;
        if id != out.len() {
            return None;
        }
        out.push(r[1..end].to_string());
        rest = r[end + 1..]
            .trim_start()
            .trim_start_matches(',')
            .trim_start();
    }
    Some(out)
}

impl Network {
    /// Parse and optimise an ONNX detector of `layout` with an `input`-pixel input.
    /// Errors are one sentence for people (the model layer adds the file and field): not
    /// ONNX or truncated, not runnable by tract, or an output whose shape is not `layout`'s.
    /// Never panics: a panic inside tract on a malformed graph becomes an error too.
    pub fn from_bytes(
        bytes: &[u8],
        layout: Layout,
        input: InputSize,
        settings: NetSettings,
    ) -> Result<Network, String> {
        for side in [input.width, input.height] {
            if !(32..=MAX_INPUT).contains(&side) || !side.is_multiple_of(32) {
                return Err(format!(
                    "input must be a multiple of 32 in 32..={MAX_INPUT} on each side (got {input})"
                ));
            }
        }
        let sha256 = sha256_hex(bytes);
        let built = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
            Self::build(bytes, layout, input)
        }))
        .map_err(|_| "tract panicked while loading the network".to_string())??;
        let (plan, classes, names) = built;
        if let Some(&bad) = settings.wanted.iter().find(|&&c| c >= classes) {
            return Err(format!(
                "image class {bad} is beyond the model's {classes} classes"
            ));
        }
        Ok(Network {
            plan,
            layout,
            input,
            classes,
            names,
            sha256,
            settings,
        })
    }

    #[allow(clippy::type_complexity)]
    fn build(
        bytes: &[u8],
        layout: Layout,
        input: InputSize,
    ) -> Result<(Arc<TypedRunnableModel>, usize, Vec<String>), String> {
        let onnx = tract_onnx::onnx();
        let proto = onnx
            .proto_model_for_read(&mut &bytes[..])
            .map_err(|e| format!("not a readable ONNX file (truncated or not ONNX): {e}"))?;
        let meta_names = proto
            .metadata_props
            .iter()
            .find(|p| p.key == "names")
            .and_then(|p| parse_names(&p.value));
        let typed = |onnx: &tract_onnx::Onnx| -> Result<TypedModel, String> {
            let model = onnx
                .model_for_proto_model(&proto)
                .map_err(|e| format!("not a network tract can read: {e:#}"))?;
            if model.inputs.len() != 1 || model.outputs.is_empty() {
                return Err(format!(
                    "a detector has one input and an output (got {} inputs, {} outputs)",
                    model.inputs.len(),
                    model.outputs.len()
                ));
            }
            model
                .with_input_fact(0, f32::fact([1, 3, input.height, input.width]).into())
                .and_then(|m| m.into_optimized())
                .map_err(|e| {
                    format!(
                        "not an image network with a 1x3x{}x{} input: {e:#}",
                        input.height, input.width
                    )
                })
        };
        // An export records the shapes of its intermediate tensors (`value_info`) at the
        // size it was exported at; at another input size (a rectangle for the camera's
        // aspect) those records contradict the input. The second try re-derives every shape
        // from the input and the operators alone, which works wherever the graph's reshapes
        // follow the input (YOLOX's and Ultralytics' exports do).
        let model = match typed(&onnx) {
            Ok(m) => m,
            Err(first) if first.starts_with("not an image network") => {
                typed(&tract_onnx::onnx().with_ignore_value_info(true)).map_err(|_| first)?
            }
            Err(e) => return Err(e),
        };
        let fact = model
            .output_fact(0)
            .map_err(|e| format!("no output: {e}"))?;
        let shape: Vec<usize> = fact
            .shape
            .as_concrete()
            .ok_or_else(|| format!("its output shape is not fixed ({:?})", fact.shape))?
            .to_vec();
        if fact.datum_type != f32::datum_type() {
            return Err(format!("its output is {:?}, not f32", fact.datum_type));
        }
        let classes = layout.classes_of_shape(&shape, input)?;
        let names = match meta_names {
            Some(n) if n.len() == classes => n,
            _ if classes == COCO80.len() => COCO80.iter().map(|s| s.to_string()).collect(),
            _ => Vec::new(),
        };
        let plan = model
            .into_runnable()
            .map_err(|e| format!("cannot plan the network: {e:#}"))?;
        Ok((plan, classes, names))
    }

    /// The image class called `key`: a name of [`Network::names`], or a 0-based index.
    pub fn class_index(&self, key: &str) -> Result<usize, String> {
        if let Some(i) = self.names.iter().position(|n| n == key) {
            return Ok(i);
        }
        match key.parse::<usize>() {
            Ok(i) if i < self.classes => Ok(i),
            Ok(i) => Err(format!(
                "image class {i} is beyond the model's {} classes",
                self.classes
            )),
            Err(_) if self.names.is_empty() => Err(format!(
                "image class {key:?}: the model embeds no class names and has {} classes, so name classes by 0-based index",
                self.classes
            )),
            Err(_) => Err(format!(
                "image class {key:?} is not one of the model's {} classes ({}{})",
                self.classes,
                self.names.iter().take(12).cloned().collect::<Vec<_>>().join(", "),
                if self.names.len() > 12 { ", ..." } else { "" }
            )),
        }
    }

    /// The network's boxes of its wanted classes on an RGB frame (`w × h`, interleaved),
    /// in frame pixels, clipped to the frame, after per-class NMS, score descending within a
    /// class. An error is an inference failure (tract's message).
    pub fn detect_rgb(&self, rgb: &[u8], w: usize, h: usize) -> Result<Vec<ImageBox>, String> {
        let (data, lb) = decode::letterbox(self.layout, rgb, w, h, self.input);
        let s = self.input;
        let tensor =
            Tensor::from_shape(&[1, 3, s.height, s.width], &data).map_err(|e| e.to_string())?;
        let out = self
            .plan
            .run(tvec!(tensor.into()))
            .map_err(|e| format!("inference failed: {e:#}"))?;
        // The output is read in place when tract hands it over contiguous (it does for both
        // layouts' exports), else copied once.
        let view = out[0]
            .to_plain_array_view::<f32>()
            .map_err(|e| e.to_string())?;
        let copied: Vec<f32>;
        let flat: &[f32] = match view.as_slice() {
            Some(s) => s,
            None => {
                copied = view.iter().copied().collect();
                &copied
            }
        };
        let st = &self.settings;
        let raw = match self.layout {
            Layout::Yolox => decode::decode_yolox(flat, s, self.classes, &st.wanted, st.min_score),
            Layout::Yolov8 => decode::decode_yolov8(flat, self.classes, &st.wanted, st.min_score),
        };
        let (fw, fh) = (w as f32, h as f32);
        let boxes: Vec<ImageBox> = raw
            .into_iter()
            .filter_map(|RawBox { class, bbox, score }| {
                let b = lb.to_frame(bbox);
                let b = crate::geometry::BBox::new(
                    b.x0.clamp(0.0, fw),
                    b.y0.clamp(0.0, fh),
                    b.x1.clamp(0.0, fw),
                    b.y1.clamp(0.0, fh),
                );
                (b.width() >= 1.0 && b.height() >= 1.0).then_some(ImageBox {
                    class,
                    bbox: b,
                    score,
                })
            })
            .collect();
        Ok(crate::window::nms::per_class_nms(
            boxes,
            |b| b.class,
            |b| (b.bbox, b.score),
            st.nms_iou,
            MAX_BOXES_PER_CLASS * st.wanted.len().max(1),
        ))
    }

    /// [`Network::detect_rgb`] on a frame: its colour image, else its grey image in three
    /// channels; [`DetectError::ImageTooSmall`] for a frame under [`MIN_IMAGE_SIDE`].
    pub fn detect_frame(&self, frame: &crate::raster::Frame) -> Result<ImageBoxes, DetectError> {
        let t = Instant::now();
        let (w, h) = (frame.gray.width, frame.gray.height);
        if w < MIN_IMAGE_SIDE || h < MIN_IMAGE_SIDE {
            return Err(DetectError::ImageTooSmall {
                width: w,
                height: h,
                min: MIN_IMAGE_SIDE,
            });
        }
        let grey_rgb;
        let rgb: &[u8] = match &frame.color {
            Some(c) => c.as_raw(),
            None => {
                grey_rgb = frame
                    .gray
                    .data
                    .iter()
                    .flat_map(|&g| [g.clamp(0.0, 255.0).round() as u8; 3])
                    .collect::<Vec<u8>>();
                &grey_rgb
            }
        };
        let boxes = self.detect_rgb(rgb, w, h).map_err(DetectError::Inference)?;
        Ok(ImageBoxes {
            boxes,
            ms: t.elapsed().as_secs_f64() * 1e3,
        })
    }
}

fn sha256_hex(bytes: &[u8]) -> String {
    use sha2::{Digest, Sha256};
    Sha256::digest(bytes)
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect()
}

/// One depthprior class of an image network.
#[derive(Clone, Debug, PartialEq)]
pub struct OnnxModel {
    /// The shared network.
    pub net: Arc<Network>,
    /// The image class this model reads (0-based).
    pub image_class: usize,
    /// The image class's name (the class map's key), for the detections' `template`.
    pub image_class_name: String,
}

impl Scorer for OnnxModel {
    /// The network's boxes of this model's image class (one run per frame for every model
    /// of the network). The appearance is the image model's probability; the prior is 1
    /// (depth enters when the facade ties the box to a segment, and in fusion).
    fn search(
        &self,
        feats: &FrameFeatures,
        params: &SearchParams,
    ) -> Result<(Vec<Candidate>, SearchStats), DetectError> {
        let start = Instant::now();
        check_deadline(params, start)?;
        let boxes = feats.image_boxes(&self.net.sha256, || self.net.detect_frame(feats.frame))?;
        check_deadline(params, start)?;
        let mut stats = SearchStats::default();
        let mut out = Vec::new();
        for b in boxes.boxes.iter().filter(|b| b.class == self.image_class) {
            stats.windows += 1;
            stats.evaluated += 1;
            if b.score < params.min_score {
                continue;
            }
            let (depth_m, valid) = box_depth(feats, &b.bbox);
            out.push(Candidate {
                template: format!("onnx:{}", self.image_class_name),
                bbox: b.bbox,
                score: b.score,
                appearance: b.score,
                distance: 1.0 - b.score,
                prior: 1.0,
                depth_m,
                size_m: None,
                depth_valid_fraction: valid,
            });
        }
        stats.candidates = out.len() as u64;
        Ok((out, stats))
    }

    fn needs_support_plane(&self) -> bool {
        false
    }

    fn sees_image(&self) -> bool {
        true
    }
}

/// Mean valid depth of a box's inner 0.8 box (as the window families measure it), and the
/// valid fraction there.
fn box_depth(feats: &FrameFeatures, b: &crate::geometry::BBox) -> (Option<f32>, f32) {
    let Some(di) = feats.depth.as_ref() else {
        return (None, 0.0);
    };
    let (w, h) = (feats.frame.gray.width, feats.frame.gray.height);
    let (x0, y0, x1, y1) = b.shrink(0.8).clamp_to_pixels(w, h);
    let st = di.count_mean(x0, y0, x1, y1);
    let valid = if st.area > 0.0 {
        (st.count / st.area) as f32
    } else {
        0.0
    };
    ((st.count > 0.0).then_some(st.mean as f32), valid)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_parse_in_both_forms() {
        assert_eq!(
            parse_names("{0: 'person', 1: \"traffic light\"}"),
            Some(vec!["person".to_string(), "traffic light".to_string()])
        );
        assert_eq!(
            parse_names(r#"["a","b"]"#),
            Some(vec!["a".into(), "b".into()])
        );
        assert_eq!(parse_names("{1: 'x'}"), None);
        assert_eq!(parse_names("nonsense"), None);
        assert_eq!(parse_names("{}"), Some(vec![]));
    }

    #[test]
    fn coco_names_match_the_readme() {
        assert_eq!(COCO80[41], "cup");
        assert_eq!(COCO80[45], "bowl");
        assert_eq!(COCO80[39], "bottle");
    }

    #[test]
    fn garbage_and_truncated_bytes_are_errors_not_panics() {
        let s = NetSettings {
            min_score: 0.1,
            nms_iou: 0.65,
            wanted: vec![0],
        };
        for bytes in [
            &b""[..],
            b"not onnx at all",
            &[0x08, 0x07, 0x12, 0xff, 0xff],
        ] {
            assert!(
                Network::from_bytes(bytes, Layout::Yolox, InputSize::square(416), s.clone())
                    .is_err()
            );
        }
        let e = Network::from_bytes(b"", Layout::Yolox, InputSize::square(100), s).unwrap_err();
        assert!(e.contains("multiple of 32"), "{e}");
    }
}
