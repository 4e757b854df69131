//! Shared server state: the [`Engine`] (the current registry, swapped whole on reload, and
//! the worker pool, shared with the other doors), admission semaphores, metrics, readiness
//! and API keys.

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, RwLock};

use sha2::{Digest, Sha256};
use subtle::ConstantTimeEq;
use tokio::sync::Semaphore;

use super::config::ServerConfig;
use super::metrics::Metrics;
use super::worker::WorkerPool;
use crate::engine::Engine;
pub use crate::engine::{DetectFn, Loader};
use crate::model::{ModelError, Registry};

/// Why the state could not be built.
#[derive(Debug, thiserror::Error)]
pub enum StateError {
    /// The configuration is invalid.
    #[error(transparent)]
    Config(#[from] super::config::ConfigError),
    /// The models failed to load.
    #[error(transparent)]
    Model(#[from] ModelError),
    /// The API key file could not be read or holds no key.
    #[error("{file}: {message}")]
    ApiKeys {
        /// Path.
        file: String,
        /// What is wrong.
        message: String,
    },
    /// The pool could not start.
    #[error("cannot start the worker pool: {0}")]
    Pool(String),
}

/// SHA-256 digests of the accepted API keys. Comparison hashes the candidate and compares
/// digests in constant time against every key (no early exit), so neither the key's content
/// nor its length leaks through timing.
#[derive(Clone, Default)]
pub struct ApiKeys(Vec<[u8; 32]>);

impl std::fmt::Debug for ApiKeys {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "ApiKeys({} keys)", self.0.len())
    }
}

impl ApiKeys {
    /// From key strings.
    pub fn new<I: IntoIterator<Item = S>, S: AsRef<str>>(keys: I) -> ApiKeys {
        ApiKeys(
            keys.into_iter()
                .map(|k| Sha256::digest(k.as_ref().as_bytes()).into())
                .collect(),
        )
    }

    /// Parse a key file: one key per line; blank lines and `#` comments ignored.
    pub fn parse(text: &str) -> ApiKeys {
        ApiKeys::new(
            text.lines()
                .map(str::trim)
                .filter(|l| !l.is_empty() && !l.starts_with('#')),
        )
    }

    /// Read a key file.
    pub fn load(path: &PathBuf) -> Result<ApiKeys, StateError> {
        let text = std::fs::read_to_string(path).map_err(|e| StateError::ApiKeys {
            file: path.display().to_string(),
            message: format!("cannot read: {e}"),
        })?;
        let k = ApiKeys::parse(&text);
        if k.0.is_empty() {
            return Err(StateError::ApiKeys {
                file: path.display().to_string(),
                message: "holds no key (one key a line; # starts a comment)".into(),
            });
        }
        Ok(k)
    }

    /// Whether any keys are configured.
    pub fn is_empty(&self) -> bool {
        self.0.is_empty()
    }

    /// Whether `candidate` is one of the keys, in constant time.
    pub fn accepts(&self, candidate: &str) -> bool {
        let d: [u8; 32] = Sha256::digest(candidate.as_bytes()).into();
        let mut ok = subtle::Choice::from(0u8);
        for k in &self.0 {
            ok |= k.ct_eq(&d);
        }
        bool::from(ok)
    }
}

/// The shared state behind every handler (cheap to clone).
#[derive(Clone)]
pub struct AppState {
    pub(crate) inner: Arc<Inner>,
}

pub(crate) struct Inner {
    pub config: ServerConfig,
    pub engine: Engine,
    pub uploads: Arc<Semaphore>,
    pub compute: Arc<Semaphore>,
    pub metrics: Metrics,
    pub warmed: AtomicBool,
    pub shutting_down: AtomicBool,
    pub api_keys: RwLock<ApiKeys>,
    pub streams: Arc<super::streams::Streams>,
}

/// Builds an [`AppState`].
pub struct StateBuilder {
    config: ServerConfig,
    loader: Option<Loader>,
    registry: Option<Registry>,
    detector: DetectFn,
    api_keys: Option<ApiKeys>,
}

impl StateBuilder {
    /// Start from a configuration; models come from `config.models` unless set otherwise.
    pub fn new(config: ServerConfig) -> StateBuilder {
        StateBuilder {
            config,
            loader: None,
            registry: None,
            detector: Arc::new(crate::detect::detect),
            api_keys: None,
        }
    }

    /// Use this loader for start-up and reloads instead of reading `config.models`.
    pub fn loader(mut self, loader: Loader) -> StateBuilder {
        self.loader = Some(loader);
        self
    }

    /// Start with this registry instead of calling the loader (reloads still call it).
    pub fn registry(mut self, registry: Registry) -> StateBuilder {
        self.registry = Some(registry);
        self
    }

    /// Test seam: replace the detection function (see [`DetectFn`]).
    pub fn detector(mut self, detector: DetectFn) -> StateBuilder {
        self.detector = detector;
        self
    }

    /// Use these API keys instead of reading `config.api_keys_file`.
    pub fn api_keys(mut self, keys: ApiKeys) -> StateBuilder {
        self.api_keys = Some(keys);
        self
    }

    /// Validate the configuration, load models and API keys, and start the pool.
    /// Not ready until [`AppState::warm_up`] has run.
    pub fn build(self) -> Result<AppState, StateError> {
        self.config.validate()?;
        let loader = self.loader.unwrap_or_else(|| {
            let paths = self.config.models.clone();
            Arc::new(move || Registry::load_paths(&paths))
        });
        let registry = match self.registry {
            Some(r) => r,
            None => loader()?,
        };
        let api_keys = match (self.api_keys, &self.config.api_keys_file) {
            (Some(k), _) => k,
            (None, Some(f)) => ApiKeys::load(f)?,
            (None, None) => ApiKeys::default(),
        };
        let pool =
            WorkerPool::new(self.config.workers).map_err(|e| StateError::Pool(e.to_string()))?;
        let c = &self.config;
        Ok(AppState {
            inner: Arc::new(Inner {
                uploads: Arc::new(Semaphore::new(c.max_uploads)),
                compute: Arc::new(Semaphore::new(c.max_inflight)),
                config: self.config,
                engine: Engine::new(registry, loader, self.detector, pool),
                metrics: Metrics::default(),
                warmed: AtomicBool::new(false),
                shutting_down: AtomicBool::new(false),
                api_keys: RwLock::new(api_keys),
                streams: Arc::default(),
            }),
        })
    }
}

impl AppState {
    /// The configuration.
    pub fn config(&self) -> &ServerConfig {
        &self.inner.config
    }

    /// The current registry (an `Arc` snapshot: a concurrent reload does not affect it).
    pub fn registry(&self) -> Arc<Registry> {
        self.inner.engine.registry()
    }

    /// The engine: registry, detection function and pool (shared machinery of the doors).
    pub fn engine(&self) -> &Engine {
        &self.inner.engine
    }

    /// The named streams of `/v1/detect` and their trackers.
    pub fn streams(&self) -> &Arc<super::streams::Streams> {
        &self.inner.streams
    }

    /// The metrics.
    pub fn metrics(&self) -> &Metrics {
        &self.inner.metrics
    }

    /// The worker pool.
    pub fn pool(&self) -> &WorkerPool {
        self.inner.engine.pool()
    }

    /// Ready: models loaded, one warm-up detection done, not shutting down.
    pub fn is_ready(&self) -> bool {
        self.inner.warmed.load(Ordering::Acquire) && !self.is_shutting_down()
    }

    /// Compute slots free right now (`max_inflight` when idle).
    pub fn compute_slots_free(&self) -> usize {
        self.inner.compute.available_permits()
    }

    /// Whether a shutdown has begun.
    pub fn is_shutting_down(&self) -> bool {
        self.inner.shutting_down.load(Ordering::Acquire)
    }

    /// Begin shutting down: readiness turns false at once.
    pub fn begin_shutdown(&self) {
        self.inner.shutting_down.store(true, Ordering::Release);
    }

    /// Run one detection of a synthetic frame with every model on the pool, then mark ready.
    pub async fn warm_up(&self) -> Result<(), String> {
        let reg = self.registry();
        self.inner.engine.warm_up(reg).await?;
        self.inner.warmed.store(true, Ordering::Release);
        Ok(())
    }

    /// Whether API keys are configured.
    pub fn auth_enabled(&self) -> bool {
        !self
            .inner
            .api_keys
            .read()
            .unwrap_or_else(|e| e.into_inner())
            .is_empty()
    }

    /// Whether `key` is accepted (always true when no keys are configured).
    pub fn key_ok(&self, key: Option<&str>) -> bool {
        let keys = self
            .inner
            .api_keys
            .read()
            .unwrap_or_else(|e| e.into_inner());
        if keys.is_empty() {
            return true;
        }
        key.is_some_and(|k| keys.accepts(k))
    }

    /// Build a new registry with the loader on the pool, warm it up, and swap it in. On any
    /// failure the old registry stays and the error (naming the file and field) is returned.
    /// Also re-reads the API key file, keeping the old keys if it fails.
    pub async fn reload(&self) -> Result<(Arc<Registry>, bool), String> {
        let new = match self.inner.engine.reload().await {
            Ok(r) => r,
            Err(e) => {
                self.inner.metrics.reload("failed");
                return Err(e);
            }
        };
        let keys_reloaded = match &self.inner.config.api_keys_file {
            Some(f) => match ApiKeys::load(f) {
                Ok(k) => {
                    *self
                        .inner
                        .api_keys
                        .write()
                        .unwrap_or_else(|e| e.into_inner()) = k;
                    true
                }
                Err(e) => {
                    tracing::warn!(error = %e, "API key file reload failed; keeping the old keys");
                    false
                }
            },
            None => false,
        };
        self.inner.metrics.reload("ok");
        Ok((new, keys_reloaded))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn api_keys_accept_only_listed() {
        let k = ApiKeys::parse("# comment\n\n alpha \nbeta\n");
        assert!(k.accepts("alpha"));
        assert!(k.accepts("beta"));
        assert!(!k.accepts("alph"));
        assert!(!k.accepts(""));
        assert!(!k.accepts("alpha "));
        assert!(ApiKeys::parse("# only a comment\n").is_empty());
    }
}
