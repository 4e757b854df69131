//! What every long-running door shares to run detections: the current models (a whole
//! [`Registry`] swapped on reload, the old one kept on failure), the detection function and
//! the rayon pool it runs on. The HTTP server (`server`) and the ROS 2 node (`ros2`, feature
//! `ros2`) each hold one [`Engine`]; the engine imports neither door, and neither door the
//! other (`tests/it/layering.rs`).
//!
//! # Layout
//! - [`Engine`]: registry behind an `RwLock<Arc<_>>`, the loader that builds a fresh one,
//!   the [`DetectFn`], the [`WorkerPool`]; [`Engine::reload`] (load on the pool, warm up,
//!   swap) and [`Engine::warm_up`].
//! - [`worker`]: the tokio → rayon bridge (oneshot + `catch_unwind`).

pub mod worker;

use std::sync::{Arc, RwLock};

use crate::detect::{DetectError, DetectOutput, DetectParams};
use crate::geometry::Camera;
use crate::model::{ModelError, Registry};
use crate::raster::{Frame, Gray};
pub use worker::{JobError, JobStart, WorkerPool};

/// Builds a fresh registry (start-up and every reload).
pub type Loader = Arc<dyn Fn() -> Result<Registry, ModelError> + Send + Sync>;

/// The detection function. Always [`crate::detect::detect`] in the product; a test seam so
/// tests can inject slow or panicking detectors (issue 7: panic isolation is testable only
/// there, never from a request).
pub type DetectFn = Arc<
    dyn Fn(&Registry, &[usize], &Frame, &DetectParams) -> Result<DetectOutput, DetectError>
        + Send
        + Sync,
>;

/// Why an engine could not be built.
#[derive(Debug, thiserror::Error)]
pub enum EngineError {
    /// The models failed to load.
    #[error(transparent)]
    Model(#[from] ModelError),
    /// The pool could not start.
    #[error("cannot start the worker pool: {0}")]
    Pool(String),
}

/// The models, the detection function and the pool of one door (cheap to share in an `Arc`).
pub struct Engine {
    registry: RwLock<Arc<Registry>>,
    loader: Loader,
    detector: DetectFn,
    pool: WorkerPool,
    reload_lock: tokio::sync::Mutex<()>,
}

impl std::fmt::Debug for Engine {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Engine")
            .field("models", &self.registry().models.len())
            .field("threads", &self.pool.threads())
            .finish()
    }
}

/// A small synthetic frame for warm-up detections: a bright square on a dark ground.
fn warm_up_frame() -> Frame {
    let (w, h) = (64usize, 48usize);
    let mut g = Gray::filled(w, h, 40.0);
    for y in 12..36 {
        for x in 20..44 {
            g.data[y * w + x] = 200.0;
        }
    }
    Frame::new(g, None, Camera::kinect_default(w, h)).expect("no depth: sizes cannot mismatch")
}

impl Engine {
    /// From parts: the first registry (already loaded), the loader for reloads, the
    /// detection function and the pool.
    pub fn new(registry: Registry, loader: Loader, detector: DetectFn, pool: WorkerPool) -> Engine {
        Engine {
            registry: RwLock::new(Arc::new(registry)),
            loader,
            detector,
            pool,
            reload_lock: tokio::sync::Mutex::new(()),
        }
    }

    /// The product's engine: models read from `paths` (directories or files, re-read on
    /// reload), [`crate::detect::detect`], a pool of `workers` threads.
    pub fn from_paths(
        paths: Vec<std::path::PathBuf>,
        workers: usize,
    ) -> Result<Engine, EngineError> {
        let loader: Loader = Arc::new(move || Registry::load_paths(&paths));
        let registry = loader()?;
        let pool = WorkerPool::new(workers).map_err(|e| EngineError::Pool(e.to_string()))?;
        Ok(Engine::new(
            registry,
            loader,
            Arc::new(crate::detect::detect),
            pool,
        ))
    }

    /// The current registry (an `Arc` snapshot: a concurrent reload does not affect it).
    pub fn registry(&self) -> Arc<Registry> {
        self.registry
            .read()
            .unwrap_or_else(|e| e.into_inner())
            .clone()
    }

    /// The detection function.
    pub fn detector(&self) -> DetectFn {
        self.detector.clone()
    }

    /// The worker pool.
    pub fn pool(&self) -> &WorkerPool {
        &self.pool
    }

    /// Run one detection of a synthetic frame with every model of `reg` on the pool.
    pub async fn warm_up(&self, reg: Arc<Registry>) -> Result<(), String> {
        let det = self.detector.clone();
        self.pool
            .run(None, move |_| {
                let frame = warm_up_frame();
                det(&reg, &[], &frame, &DetectParams::default()).map(|_| ())
            })
            .await
            .map_err(|e| e.to_string())?
            .map_err(|e| e.to_string())
    }

    /// Build a new registry with the loader on the pool, warm it up, and swap it in. On any
    /// failure the old registry stays and the error (naming the file and field) is returned
    /// and logged. Reloads never overlap.
    pub async fn reload(&self) -> Result<Arc<Registry>, String> {
        let _guard = self.reload_lock.lock().await;
        let loader = self.loader.clone();
        let loaded = self
            .pool
            .run(None, move |_| loader())
            .await
            .map_err(|e| e.to_string())
            .and_then(|r| r.map_err(|e| e.to_string()));
        let new = match loaded {
            Ok(r) => Arc::new(r),
            Err(e) => {
                tracing::warn!(error = %e, "reload failed; keeping the previous models");
                return Err(e);
            }
        };
        if let Err(e) = self.warm_up(new.clone()).await {
            tracing::warn!(error = %e, "warm-up of the new models failed; keeping the previous models");
            return Err(format!("warm-up detection failed: {e}"));
        }
        *self.registry.write().unwrap_or_else(|e| e.into_inner()) = new.clone();
        tracing::info!(models = new.models.len(), "models reloaded");
        Ok(new)
    }
}
