//! The tokio → rayon bridge, shared with the other doors: see [`crate::engine::worker`].

pub use crate::engine::worker::{JobError, JobStart, WorkerPool};
