//! The one integration-test binary: the detector on generated scenes, the server, its
//! faults, the bounded fuzz runs, the layering rule on the source tree, and the README's curl
//! examples against live servers.

mod alloc;
mod box3d;
mod detector;
mod eval_cli;
mod fuzz;
mod given_plane;
mod layering;
mod lens;
mod onnx;
mod readme;
mod regions;
mod reliability;
#[cfg(feature = "ros2")]
mod ros2;
mod scene;
mod server;
mod shape;
mod size_prior;
mod synth_dense;
mod teach;

#[global_allocator]
static ALLOC: alloc::Counting = alloc::Counting;
