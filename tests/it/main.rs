//! The one integration-test binary: the detector on generated scenes, the server, its
//! faults, and the bounded fuzz runs.

mod alloc;
mod detector;
mod fuzz;
mod reliability;
mod server;

#[global_allocator]
static ALLOC: alloc::Counting = alloc::Counting;
