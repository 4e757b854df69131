//! Subcommands. Each file holds one subcommand's arguments and its `run`.

mod bench;
mod build_models;
mod calibrate;
mod common;
mod detect;
mod eval;
mod fusion_eval;
mod grouping;
mod onnx_model;
#[cfg(feature = "ros2")]
mod ros2;
pub mod serve;
mod teach;
mod template;
mod train;

use clap::{Parser, Subcommand};
use std::process::ExitCode;

pub mod synth;

/// depthprior: classical RGB-D object detection with depth priors.
#[derive(Parser, Debug)]
#[command(name = "depthprior", version, about)]
pub struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Detect objects in one image (+ depth) and print JSON.
    Detect(detect::DetectArgs),
    /// Extract a silhouette template into a chamfer model file.
    Template(template::TemplateArgs),
    /// Refit the logistic calibration of chamfer model files on a dataset.
    Calibrate(calibrate::CalibrateArgs),
    /// Rebuild calibrated chamfer models for every class of a dataset.
    BuildModels(build_models::BuildModelsArgs),
    /// Average precision per class on a dataset, optionally cross-validated.
    // Boxed: its many flags make it several times larger than the other variants.
    Eval(Box<eval::EvalArgs>),
    /// Time the detector on dataset frames, with and without the prior, beside a naive search.
    Bench(bench::BenchArgs),
    /// Write a deterministic synthetic COCO-with-depth dataset.
    Synth(synth::SynthArgs),
    /// Run the HTTP detection service.
    Serve(serve::ServeArgs),
    /// Train a boosted cascade with geometric priors for one class of a dataset.
    Train(train::TrainArgs),
    /// Teach a new object from a few RGB-D frames (rough boxes, or none): writes its model.
    Teach(teach::TeachArgs),
    /// Write the model file of an ONNX image detector (YOLOX or YOLOv8/11), with its sha256.
    OnnxModel(onnx_model::OnnxModelArgs),
    /// Fit the scene stage's learned grouping of patches on datasets with instance masks.
    TrainGrouping(grouping::TrainGroupingArgs),
    /// Run the ROS 2 node: RGB-D images in, vision_msgs detections out (feature `ros2`).
    #[cfg(feature = "ros2")]
    Ros2(ros2::Ros2Args),
}

/// Parse arguments and run the subcommand.
pub fn main() -> ExitCode {
    let cli = Cli::parse();
    let r: Result<(), String> = match cli.command {
        Command::Detect(a) => detect::run(a),
        Command::Template(a) => template::run(a),
        Command::BuildModels(a) => build_models::run(a),
        Command::Calibrate(a) => calibrate::run(a),
        Command::Bench(a) => bench::run(a),
        Command::Eval(a) => eval::run(*a),
        Command::Synth(a) => synth::run(a),
        Command::Serve(a) => serve::run(a),
        Command::Train(a) => train::run(a),
        Command::Teach(a) => teach::run(a),
        Command::TrainGrouping(a) => grouping::run(a),
        Command::OnnxModel(a) => onnx_model::run(a),
        #[cfg(feature = "ros2")]
        Command::Ros2(a) => ros2::run(a),
    };
    match r {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::from(2)
        }
    }
}
