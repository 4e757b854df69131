//! `depthprior ros2`: the ROS 2 node (feature `ros2`). See `docs/ros2.md`.

use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;

use clap::{Args, ValueEnum};
use depthprior::detect::track::TrackParams;
use depthprior::detect::{DetectParams, Fusion, RegionModels, SearchMode};
use depthprior::engine::Engine;
use depthprior::ros2::{self, NodeConfig, Qos, Reliability, Topics};

/// Reliability flag values.
#[derive(Clone, Copy, Debug, ValueEnum, PartialEq, Eq)]
pub enum ReliabilityArg {
    /// Samples may be lost (sensor data).
    BestEffort,
    /// Lost samples are resent.
    Reliable,
}

/// Durability flag values.
#[derive(Clone, Copy, Debug, ValueEnum, PartialEq, Eq)]
pub enum DurabilityArg {
    /// Only samples published while a subscription exists.
    Volatile,
    /// Late joiners get the last `depth` samples.
    TransientLocal,
}

/// Flags of `ros2`. Each has a `DEPTHPRIOR_*` environment mirror.
#[derive(Args, Debug, Clone)]
pub struct Ros2Args {
    /// Model directory or file (repeatable); re-read on SIGHUP.
    #[arg(
        long,
        env = "DEPTHPRIOR_MODELS",
        default_value = "models",
        value_delimiter = ','
    )]
    pub models: Vec<PathBuf>,
    /// Detection pool threads (default: the number of cores).
    #[arg(long, env = "DEPTHPRIOR_WORKERS")]
    pub workers: Option<usize>,
    /// Node name.
    #[arg(long, env = "DEPTHPRIOR_NODE_NAME", default_value = "depthprior")]
    pub node_name: String,
    /// Node namespace; relative topic names resolve under it.
    #[arg(long, env = "DEPTHPRIOR_NAMESPACE", default_value = "/")]
    pub namespace: String,
    /// DDS domain id (ROS_DOMAIN_ID).
    #[arg(long, env = "ROS_DOMAIN_ID", default_value_t = 0)]
    pub domain_id: u16,
    /// Colour image topic (sensor_msgs/Image: rgb8, bgr8, mono8, rgba8, bgra8).
    #[arg(long, env = "DEPTHPRIOR_COLOR_TOPIC", default_value_t = Topics::default().color)]
    pub color_topic: String,
    /// Depth image topic, aligned to the colour image (16UC1 in mm or 32FC1 in m).
    #[arg(long, env = "DEPTHPRIOR_DEPTH_TOPIC", default_value_t = Topics::default().depth)]
    pub depth_topic: String,
    /// Camera info topic of the colour image.
    #[arg(long, env = "DEPTHPRIOR_CAMERA_INFO_TOPIC", default_value_t = Topics::default().camera_info)]
    pub camera_info_topic: String,
    /// vision_msgs/Detection2DArray output topic.
    #[arg(long, env = "DEPTHPRIOR_DETECTIONS_2D_TOPIC", default_value_t = Topics::default().detections_2d)]
    pub detections_2d_topic: String,
    /// vision_msgs/Detection3DArray output topic.
    #[arg(long, env = "DEPTHPRIOR_DETECTIONS_3D_TOPIC", default_value_t = Topics::default().detections_3d)]
    pub detections_3d_topic: String,
    /// Publish the overlay (segments, boxes, labels) as an rgb8 Image.
    #[arg(long, env = "DEPTHPRIOR_OVERLAY")]
    pub overlay: bool,
    /// Overlay output topic (with --overlay).
    #[arg(long, env = "DEPTHPRIOR_OVERLAY_TOPIC", default_value_t = Topics::default().overlay)]
    pub overlay_topic: String,
    /// Publish the 3D boxes as a visualization_msgs/MarkerArray (wireframes and labels, for
    /// RViz).
    #[arg(long, env = "DEPTHPRIOR_MARKERS")]
    pub markers: bool,
    /// Marker output topic (with --markers).
    #[arg(long, env = "DEPTHPRIOR_MARKERS_TOPIC", default_value_t = Topics::default().markers)]
    pub markers_topic: String,
    /// Do not answer the object segments that no classed detection claims as class `object`
    /// (unknown objects are on by default).
    #[arg(long, env = "DEPTHPRIOR_NO_UNKNOWN_OBJECTS")]
    pub no_unknown_objects: bool,
    /// Publish only these classes (comma-separated; `object` for the unknown objects). A
    /// name that no loaded model detects, other than `object`, is refused at start-up.
    #[arg(long, env = "DEPTHPRIOR_CLASSES", value_delimiter = ',')]
    pub classes: Vec<String>,
    /// Do not track objects across frames: detection ids are then their index in the array,
    /// not an id that stays with the object.
    #[arg(long, env = "DEPTHPRIOR_NO_TRACKING")]
    pub no_tracking: bool,
    /// Tracking gate's floor: the farthest, metres, an object's 3D centre may move between
    /// frames and keep its id, whatever its size (a larger object may move
    /// `--track-gate-size-fraction` of its size; a track unseen for k frames, k + 1 gates).
    #[arg(long, env = "DEPTHPRIOR_TRACK_GATE_M", default_value_t = TrackParams::default().gate_m)]
    pub track_gate_m: f32,
    /// Tracking gate per frame as a fraction of the object's largest dimension (its 3D box's
    /// largest side), when that is more than `--track-gate-m`; 0 keeps the fixed gate.
    #[arg(long, env = "DEPTHPRIOR_TRACK_GATE_SIZE_FRACTION", default_value_t = TrackParams::default().gate_size_fraction)]
    pub track_gate_size_fraction: f32,
    /// Frames an object may go unseen and still keep its id when it comes back.
    #[arg(long, env = "DEPTHPRIOR_TRACK_MAX_MISSED", default_value_t = TrackParams::default().max_missed)]
    pub track_max_missed: u32,
    /// Colour, depth and camera info match when their stamps lie within this, ms.
    #[arg(long, env = "DEPTHPRIOR_SLOP_MS", default_value_t = 20.0)]
    pub slop_ms: f64,
    /// Input reliability (default: sensor data, best effort: matches any publisher).
    #[arg(
        long,
        env = "DEPTHPRIOR_INPUT_RELIABILITY",
        value_enum,
        default_value = "best-effort"
    )]
    pub input_reliability: ReliabilityArg,
    /// Input history depth (keep last).
    #[arg(long, env = "DEPTHPRIOR_INPUT_DEPTH", default_value_t = Qos::SENSOR_DATA.depth)]
    pub input_depth: usize,
    /// Input durability.
    #[arg(
        long,
        env = "DEPTHPRIOR_INPUT_DURABILITY",
        value_enum,
        default_value = "volatile"
    )]
    pub input_durability: DurabilityArg,
    /// Output reliability (default reliable: matches both reliable and best-effort
    /// subscribers, e.g. RViz's default).
    #[arg(
        long,
        env = "DEPTHPRIOR_OUTPUT_RELIABILITY",
        value_enum,
        default_value = "reliable"
    )]
    pub output_reliability: ReliabilityArg,
    /// Output history depth (keep last).
    #[arg(long, env = "DEPTHPRIOR_OUTPUT_DEPTH", default_value_t = Qos::RELIABLE.depth)]
    pub output_depth: usize,
    /// Output durability.
    #[arg(
        long,
        env = "DEPTHPRIOR_OUTPUT_DURABILITY",
        value_enum,
        default_value = "volatile"
    )]
    pub output_durability: DurabilityArg,
    /// Largest accepted image, pixels.
    #[arg(long, env = "DEPTHPRIOR_MAX_PIXELS", default_value_t = 4 * 1024 * 1024)]
    pub max_pixels: u64,
    /// Metres per step of a 16UC1 depth stream: 0.001 (millimetres, ROS's convention and
    /// every common driver's) unless the sensor says otherwise, e.g. 0.0001 for tenths of a
    /// millimetre. 32FC1 depth is always metres.
    #[arg(long, env = "DEPTHPRIOR_DEPTH_UNIT", default_value_t = ros2::convert::MILLIMETRE)]
    pub depth_unit: f32,
    /// Drop detections scoring below this, in [0, 1].
    #[arg(long, env = "DEPTHPRIOR_MIN_SCORE", default_value_t = DetectParams::default().min_score)]
    pub min_score: f32,
    /// Keep at most this many detections per frame.
    #[arg(long, env = "DEPTHPRIOR_MAX_DETECTIONS", default_value_t = DetectParams::default().max_detections)]
    pub max_detections: usize,
    /// Where to look: auto, regions or windows (as `detect --search`).
    #[arg(long, env = "DEPTHPRIOR_SEARCH", default_value = DetectParams::default().search.name(), value_parser = parse_search)]
    pub search: SearchMode,
    /// Which models score the segments of a region search: segment-first or all (as
    /// `detect --region-models`).
    #[arg(long, env = "DEPTHPRIOR_REGION_MODELS", default_value = DetectParams::default().region_models.name(), value_parser = crate::cli::eval::parse_region_models)]
    pub region_models: RegionModels,
    /// How a class's models are combined: auto, noisy-or, learned or none (as `detect
    /// --fusion`; `learned` is refused at start-up without a fusion.json among the models).
    #[arg(long, env = "DEPTHPRIOR_FUSION", default_value = DetectParams::default().fusion.name(), value_parser = super::detect::parse_fusion)]
    pub fusion: Fusion,
    /// Run only the models of these families (comma-separated: image, shape, chamfer,
    /// boost; as `detect --families`). A family no loaded model is of is refused at start-up.
    #[arg(long, env = "DEPTHPRIOR_FAMILIES", value_delimiter = ',')]
    pub families: Vec<String>,
    /// In a region search, keep an image model's box that no object segment backs (scored
    /// by the image alone), rather than dropping it (as `detect --keep-untied`).
    #[arg(long, env = "DEPTHPRIOR_KEEP_UNTIED")]
    pub keep_untied: bool,
}

fn parse_search(s: &str) -> Result<SearchMode, String> {
    SearchMode::parse(s).ok_or_else(|| format!("{s:?} is not one of auto, regions, windows"))
}

fn qos(r: ReliabilityArg, depth: usize, d: DurabilityArg) -> Qos {
    Qos {
        reliability: match r {
            ReliabilityArg::BestEffort => Reliability::BestEffort,
            ReliabilityArg::Reliable => Reliability::Reliable,
        },
        depth,
        transient_local: d == DurabilityArg::TransientLocal,
    }
}

impl Ros2Args {
    /// Resolve the flags into the node's configuration.
    pub fn config(&self) -> Result<NodeConfig, String> {
        super::detect::check_params(self.min_score, self.max_detections, 0.5)?;
        if !(self.slop_ms.is_finite() && self.slop_ms >= 0.0) {
            return Err(format!(
                "--slop-ms must be a number ≥ 0 (got {})",
                self.slop_ms
            ));
        }
        if !(self.depth_unit.is_finite() && self.depth_unit > 0.0 && self.depth_unit <= 1.0) {
            return Err(format!(
                "--depth-unit must be metres per 16UC1 step, in (0, 1] (got {})",
                self.depth_unit
            ));
        }
        if !(self.track_gate_m.is_finite() && self.track_gate_m > 0.0) {
            return Err(format!(
                "--track-gate-m must be a positive number of metres (got {})",
                self.track_gate_m
            ));
        }
        if !(self.track_gate_size_fraction.is_finite()
            && (0.0..=10.0).contains(&self.track_gate_size_fraction))
        {
            return Err(format!(
                "--track-gate-size-fraction must be a number in [0, 10] (got {})",
                self.track_gate_size_fraction
            ));
        }
        if self.input_depth == 0 || self.output_depth == 0 {
            return Err("--input-depth and --output-depth must be at least 1".into());
        }
        Ok(NodeConfig {
            name: self.node_name.clone(),
            namespace: self.namespace.clone(),
            domain_id: self.domain_id,
            topics: Topics {
                color: self.color_topic.clone(),
                depth: self.depth_topic.clone(),
                camera_info: self.camera_info_topic.clone(),
                detections_2d: self.detections_2d_topic.clone(),
                detections_3d: self.detections_3d_topic.clone(),
                overlay: self.overlay_topic.clone(),
                markers: self.markers_topic.clone(),
            },
            input_qos: qos(
                self.input_reliability,
                self.input_depth,
                self.input_durability,
            ),
            output_qos: qos(
                self.output_reliability,
                self.output_depth,
                self.output_durability,
            ),
            slop: Duration::from_secs_f64(self.slop_ms / 1e3),
            overlay: self.overlay,
            markers: self.markers,
            track: (!self.no_tracking).then_some(TrackParams {
                gate_m: self.track_gate_m,
                gate_size_fraction: self.track_gate_size_fraction,
                max_missed: self.track_max_missed,
                ..TrackParams::default()
            }),
            max_pixels: self.max_pixels,
            depth_unit_m: self.depth_unit,
            params: DetectParams {
                min_score: self.min_score,
                max_detections: self.max_detections,
                search: self.search,
                region_models: self.region_models,
                unknown_objects: !self.no_unknown_objects,
                classes: (!self.classes.is_empty()).then(|| self.classes.clone()),
                fusion: self.fusion,
                families: (!self.families.is_empty()).then(|| self.families.clone()),
                require_segment: !self.keep_untied,
                ..DetectParams::default()
            },
        })
    }
}

/// Run the node until SIGTERM or Ctrl-C; SIGHUP reloads the models.
pub fn run(args: Ros2Args) -> Result<(), String> {
    let cfg = args.config()?;
    super::serve::init_logging_with(
        depthprior::server::LogFormat::Text,
        ros2::DEFAULT_LOG_FILTER,
    );
    let workers = args
        .workers
        .unwrap_or_else(|| depthprior::server::ServerConfig::default().workers);
    let rt = tokio::runtime::Builder::new_multi_thread()
        // The async side only moves messages; detection runs on the rayon pool.
        .worker_threads(2)
        .enable_all()
        .build()
        .map_err(|e| format!("cannot start the runtime: {e}"))?;
    rt.block_on(async move {
        let engine = Arc::new(
            Engine::from_paths(args.models.clone(), workers)
                .map_err(|e| format!("start-up failed: {e}"))?,
        );
        let reg = engine.registry();
        depthprior::detect::unknown::check_classes(&reg, &args.classes)
            .map_err(|e| format!("--classes: {e}"))?;
        depthprior::detect::check_families(&reg, &args.families)
            .map_err(|e| format!("--families: {e}"))?;
        depthprior::detect::check_fusion(&reg, args.fusion)
            .map_err(|e| format!("--fusion: {e}"))?;
        tracing::info!(
            models = reg.models.len(),
            names = ?reg.models.iter().map(|m| m.name.as_str()).collect::<Vec<_>>(),
            workers,
            "models loaded"
        );
        engine
            .warm_up(reg)
            .await
            .map_err(|e| format!("warm-up detection failed: {e}"))?;
        #[cfg(unix)]
        {
            let e = engine.clone();
            let mut hup = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::hangup())
                .map_err(|e| format!("cannot install the SIGHUP handler: {e}"))?;
            tokio::spawn(async move {
                while hup.recv().await.is_some() {
                    tracing::info!("SIGHUP: reloading models");
                    if let Err(err) = e.reload().await {
                        tracing::warn!(error = %err, "SIGHUP reload failed; previous models kept");
                    }
                }
            });
        }
        ros2::run(engine, cfg, super::serve::shutdown_signal(), |_| {}).await
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    #[derive(Parser)]
    struct Cli {
        #[command(flatten)]
        args: Ros2Args,
    }

    fn config(args: &[&str]) -> Result<NodeConfig, String> {
        let cli = Cli::try_parse_from(std::iter::once("ros2").chain(args.iter().copied()))
            .map_err(|e| e.to_string())?;
        cli.args.config()
    }

    #[test]
    fn the_nodes_fusion_and_families_reach_its_detect_params() {
        let c = config(&["--models", "models"]).unwrap();
        assert_eq!(c.params.fusion, Fusion::Auto);
        assert_eq!(c.params.families, None);
        assert!(c.params.require_segment);
        let c = config(&[
            "--models",
            "models",
            "--fusion",
            "noisy-or",
            "--families",
            "image,shape",
            "--keep-untied",
        ])
        .unwrap();
        assert_eq!(c.params.fusion, Fusion::NoisyOr);
        assert_eq!(
            c.params.families,
            Some(vec!["image".to_string(), "shape".to_string()])
        );
        assert!(!c.params.require_segment);
        let e = config(&["--models", "models", "--fusion", "bogus"]).unwrap_err();
        assert!(e.contains("noisy-or"), "{e}");
    }
}
