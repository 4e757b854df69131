//! The project's own tiny ONNX detector, for tests and for trying the `onnx` family without
//! third-party weights: a fixed-weight network in the YOLOv8 layout, generated here (no
//! Python, no download). `tests/data/onnx/tiny-yolov8.onnx` is its committed output, which
//! a test regenerates and compares byte for byte.
//!
//! Input `images` 1×3×64×64 (RGB / 255, YOLOv8's letterbox); output `output0` 1×6×84 =
//! 4 box rows + 2 class rows over the 8×8 + 4×4 + 2×2 cells of strides 8, 16 and 32. Two
//! classes, named in the file's `names` metadata as Ultralytics writes it:
//! - `bright`: σ(12 · (mean of the cell's three channels − ½));
//! - `red`: σ(12 · (mean R − (mean G + mean B)/2 − ½)).
//!
//! Each cell's box is the cell itself (centre at the cell centre, side = stride). So a white
//! square exactly covering a stride-16 cell gives `bright` ≈ 0.9975 for that cell and its
//! four stride-8 cells, and a low score everywhere else: a detector of bright squares whose
//! decoded boxes a golden test can pin.

use prost::Message;
use tract_onnx::pb;

/// The input side, pixels.
pub const INPUT: usize = 64;
/// The two class names, in order.
pub const NAMES: [&str; 2] = ["bright", "red"];
/// The logit gain of both classes.
const GAIN: f32 = 12.0;

fn tensor_f32(name: &str, dims: &[i64], data: Vec<f32>) -> pb::TensorProto {
    pb::TensorProto {
        name: name.into(),
        dims: dims.to_vec(),
        data_type: pb::tensor_proto::DataType::Float as i32,
        float_data: data,
        ..Default::default()
    }
}

fn tensor_i64(name: &str, data: Vec<i64>) -> pb::TensorProto {
    pb::TensorProto {
        name: name.into(),
        dims: vec![data.len() as i64],
        data_type: pb::tensor_proto::DataType::Int64 as i32,
        int64_data: data,
        ..Default::default()
    }
}

fn node(op: &str, inputs: &[&str], output: &str, attrs: Vec<pb::AttributeProto>) -> pb::NodeProto {
    pb::NodeProto {
        op_type: op.into(),
        name: output.into(),
        input: inputs.iter().map(|s| s.to_string()).collect(),
        output: vec![output.into()],
        attribute: attrs,
        ..Default::default()
    }
}

fn ints(name: &str, v: &[i64]) -> pb::AttributeProto {
    pb::AttributeProto {
        name: name.into(),
        r#type: pb::attribute_proto::AttributeType::Ints as i32,
        ints: v.to_vec(),
        ..Default::default()
    }
}

fn int(name: &str, v: i64) -> pb::AttributeProto {
    pb::AttributeProto {
        name: name.into(),
        r#type: pb::attribute_proto::AttributeType::Int as i32,
        i: v,
        ..Default::default()
    }
}

fn value_info(name: &str, dims: &[i64]) -> pb::ValueInfoProto {
    use pb::tensor_shape_proto::{dimension::Value, Dimension};
    pb::ValueInfoProto {
        name: name.into(),
        r#type: Some(pb::TypeProto {
            value: Some(pb::type_proto::Value::TensorType(pb::type_proto::Tensor {
                elem_type: pb::tensor_proto::DataType::Float as i32,
                shape: Some(pb::TensorShapeProto {
                    dim: dims
                        .iter()
                        .map(|&d| Dimension {
                            value: Some(Value::DimValue(d)),
                            ..Default::default()
                        })
                        .collect(),
                }),
            })),
            ..Default::default()
        }),
        ..Default::default()
    }
}

/// The tiny detector as an ONNX `ModelProto`.
pub fn model() -> pb::ModelProto {
    let mut nodes = Vec::new();
    let mut inits = vec![tensor_i64("flat", vec![1, 2, -1])];
    let mut boxes: [Vec<f32>; 4] = Default::default();
    let mut flats = Vec::new();
    for s in crate::onnx::decode::STRIDES {
        let area = (s * s) as f32;
        // [2 classes, 3 channels, s, s]: class 0 averages all channels, class 1 is R − (G+B)/2.
        let mut w = Vec::with_capacity(2 * 3 * s * s);
        for (class, per_channel) in [[1.0 / 3.0; 3], [1.0, -0.5, -0.5]].iter().enumerate() {
            let _ = class;
            for &c in per_channel {
                w.extend(std::iter::repeat_n(GAIN * c / area, s * s));
            }
        }
        let (wn, bn, cn, fl) = (
            format!("w{s}"),
            format!("b{s}"),
            format!("conv{s}"),
            format!("flat{s}"),
        );
        inits.push(tensor_f32(&wn, &[2, 3, s as i64, s as i64], w));
        inits.push(tensor_f32(&bn, &[2], vec![-GAIN / 2.0; 2]));
        nodes.push(node(
            "Conv",
            &["images", &wn, &bn],
            &cn,
            vec![
                ints("kernel_shape", &[s as i64, s as i64]),
                ints("strides", &[s as i64, s as i64]),
            ],
        ));
        nodes.push(node("Reshape", &[&cn, "flat"], &fl, vec![]));
        flats.push(fl);
        let g = INPUT / s;
        for gy in 0..g {
            for gx in 0..g {
                boxes[0].push((gx as f32 + 0.5) * s as f32);
                boxes[1].push((gy as f32 + 0.5) * s as f32);
                boxes[2].push(s as f32);
                boxes[3].push(s as f32);
            }
        }
    }
    let n = boxes[0].len() as i64;
    inits.push(tensor_f32("boxes", &[1, 4, n], boxes.concat()));
    let flat_refs: Vec<&str> = flats.iter().map(String::as_str).collect();
    nodes.push(node("Concat", &flat_refs, "logits", vec![int("axis", 2)]));
    nodes.push(node("Sigmoid", &["logits"], "scores", vec![]));
    nodes.push(node(
        "Concat",
        &["boxes", "scores"],
        "output0",
        vec![int("axis", 1)],
    ));
    let names = NAMES
        .iter()
        .enumerate()
        .map(|(i, n)| format!("{i}: '{n}'"))
        .collect::<Vec<_>>()
        .join(", ");
    pb::ModelProto {
        ir_version: 8,
        opset_import: vec![pb::OperatorSetIdProto {
            domain: String::new(),
            version: 13,
        }],
        producer_name: "depthprior onnx::tiny".into(),
        graph: Some(pb::GraphProto {
            name: "tiny-yolov8".into(),
            node: nodes,
            initializer: inits,
            input: vec![value_info("images", &[1, 3, INPUT as i64, INPUT as i64])],
            output: vec![value_info("output0", &[1, 6, n])],
            ..Default::default()
        }),
        metadata_props: vec![pb::StringStringEntryProto {
            key: "names".into(),
            value: format!("{{{names}}}"),
        }],
        ..Default::default()
    }
}

/// The tiny detector's ONNX bytes (deterministic).
pub fn model_bytes() -> Vec<u8> {
    model().encode_to_vec()
}
