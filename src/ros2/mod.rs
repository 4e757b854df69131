//! The ROS 2 door: `depthprior ros2` (cargo feature `ros2`). A pure-Rust ROS 2 node on
//! `ros2-client` / RustDDS: no ROS installation is needed to build or run it, and a ROS 2
//! Jazzy graph sees it as any other node.
//!
//! It subscribes to a colour `sensor_msgs/Image`, the depth image aligned to it and the
//! colour camera's `sensor_msgs/CameraInfo`, matches them by stamp, runs the detector on the
//! same [`crate::engine::Engine`] as the HTTP server (pool, models, SIGHUP reload), and
//! publishes `vision_msgs/Detection2DArray`, `vision_msgs/Detection3DArray` and optionally the
//! overlay as an `Image`. See `docs/ros2.md`.
//!
//! # Layout
//! - [`msg`]: the message structs, field for field as ROS 2 Jazzy defines them, and their
//!   CDR encoding ([`msg::to_cdr`], [`msg::from_cdr`]).
//! - [`convert`]: `Image` + `CameraInfo` → [`crate::raster::Frame`]; detections →
//!   `Detection2DArray` / `Detection3DArray`; overlay → `Image`. Errors are values.
//! - [`matcher`]: [`matcher::FrameMatcher`] (stamps within a slop, latest message of each
//!   stream) and [`matcher::LatestSlot`] (one waiting frame; a newer one replaces it and the
//!   old one counts as dropped).
//! - [`node`]: the DDS side: [`node::NodeConfig`], [`node::run`], and
//!   [`node::process_frame`], the network-free step from a matched frame to the output
//!   messages.
//!
//! Like the HTTP server, this is an outside-world layer (a door): it imports the core and
//! [`crate::engine`]; nothing in the core imports it, and it does not import the server
//! (`tests/it/layering.rs`).

pub mod convert;
pub mod matcher;
pub mod msg;
pub mod node;

pub use node::{run, FrameOptions, NodeConfig, Qos, Reliability, Topics};

/// The node's log filter when `DEPTHPRIOR_LOG` is unset: the node's own lines at `info`, and
/// RustDDS and ros2-client only from `warn` up. At `info` RustDDS logs every discovery and
/// match event, about 115 lines per frame in a graph with a few peers (issue 28), which
/// buried the node's one `frame detected` line. `DEPTHPRIOR_LOG=info` brings them back.
pub const DEFAULT_LOG_FILTER: &str = "info,rustdds=warn,ros2_client=warn";
