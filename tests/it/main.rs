//! The one integration-test binary: the detector on generated scenes, the server, its
//! faults, the bounded fuzz runs, the layering rule on the source tree, and the README's curl
//! examples against live servers.

mod alloc;
mod detector;
mod fuzz;
mod layering;
mod readme;
mod regions;
mod reliability;
mod scene;
mod server;

#[global_allocator]
static ALLOC: alloc::Counting = alloc::Counting;
