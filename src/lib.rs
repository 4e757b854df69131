//! # depthprior
//!
//! Classical RGB-D object detection: silhouettes scored by an oriented chamfer distance and
//! weighted by a depth-derived scale prior (Helmer & Lowe), and boosted cascades over a
//! 4116-feature pool weighted by size / height / spread priors (paper 001).
//!
//! ```text
//! upload (image, depth, camera) ─► Frame ─► FrameFeatures (edges, distance transform,
//!                                           depth integrals, channel integrals)
//!   models/ ─► Registry ─► detect() ─► windows (scales chosen by depth) ─► prior first
//!                                   ─► classifier ─► score = p(o | I) × prior ─► NMS
//! ```
//!
//! # Layout
//! - Pure computation, no I/O, no HTTP: [`geometry`], [`raster`], [`scene`], [`prior`],
//!   [`window`], [`chamfer`], [`boost`], [`shape`], [`detect`], [`eval`], [`synth`].
//! - Layers (each imports only those before it): [`geometry`], [`raster`] → [`scene`],
//!   [`prior`] → [`window`] (what every family's window search shares) → the families
//!   [`chamfer`], [`boost`], [`shape`] (none imports another) → [`model`] → [`detect`] (the facade,
//!   calling each family through [`window::Scorer`]) → [`eval`], [`engine`] (the registry,
//!   reload and worker pool the long-running doors share) → [`server`], `ros2` → `cli`.
//! - Formats and files: [`model`] (versioned model files, [`model::Registry`]),
//!   [`dataset`] (COCO with depth).
//! - The doors to the outside: [`server`] (HTTP), `ros2` (the ROS 2 node, cargo feature
//!   `ros2`) and `cli` (in the binary).
#![deny(missing_docs)]

pub mod boost;
pub mod chamfer;
pub mod dataset;
pub mod detect;
pub mod draw;
pub mod engine;
pub mod eval;
pub mod geometry;
pub mod model;
pub mod onnx;
pub mod prior;
pub mod raster;
#[cfg(feature = "ros2")]
pub mod ros2;
pub mod scene;
pub mod server;
pub mod shape;
pub mod synth;
pub mod window;
