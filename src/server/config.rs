//! The server's resolved configuration (the CLI's raw flags are turned into this once).

use std::net::SocketAddr;
use std::path::PathBuf;
use std::time::Duration;

/// Log line format.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum LogFormat {
    /// Human-readable.
    #[default]
    Text,
    /// One JSON object per line.
    Json,
}

/// Everything the server needs to know, with units in the names.
#[derive(Clone, Debug, PartialEq)]
pub struct ServerConfig {
    /// Model files or directories, loaded at start-up and on reload.
    pub models: Vec<PathBuf>,
    /// Listen address.
    pub addr: SocketAddr,
    /// Threads of the detection pool.
    pub workers: usize,
    /// Detection jobs admitted at once (running or queued on the pool): the compute bound.
    pub max_inflight: usize,
    /// Request bodies received at once: with `max_body_bytes`, the memory bound.
    pub max_uploads: usize,
    /// Largest accepted request body, bytes.
    pub max_body_bytes: usize,
    /// Largest accepted image or depth, pixels.
    pub max_pixels: u64,
    /// Default deadline of a request (queue wait + detection), when it sets no `timeout_ms`.
    pub request_timeout: Duration,
    /// Largest `timeout_ms` a request may ask for.
    pub max_request_timeout: Duration,
    /// How long a request may wait for a compute slot before a 503.
    pub queue_wait: Duration,
    /// How long a body may take to arrive before a 408 (slow clients).
    pub body_timeout: Duration,
    /// How long a client may take to send a request's head (request line and headers) before
    /// its connection is closed; also how long an idle keep-alive connection stays open.
    pub header_timeout: Duration,
    /// Connections open at once. At the limit the server stops accepting: further
    /// connections wait in the kernel's accept queue until one closes.
    pub max_connections: usize,
    /// Seconds sent in `Retry-After` with a 503.
    pub retry_after_s: u32,
    /// File of API keys, one a line; `None` = no authentication.
    pub api_keys_file: Option<PathBuf>,
    /// CORS allow-list; empty = no CORS headers.
    pub cors_origins: Vec<String>,
    /// Log format.
    pub log_format: LogFormat,
    /// After a shutdown signal: readiness is false for this long before the listener closes.
    pub drain_delay: Duration,
    /// After the listener closes: in-flight requests get this long to finish.
    pub shutdown_timeout: Duration,
}

impl Default for ServerConfig {
    /// Defaults sized for 2 cores.
    fn default() -> Self {
        let workers = std::thread::available_parallelism()
            .map(|n| n.get())
            .unwrap_or(2)
            .clamp(1, 64);
        ServerConfig {
            models: vec![PathBuf::from("models")],
            addr: SocketAddr::from(([127, 0, 0, 1], 8080)),
            workers,
            max_inflight: workers,
            max_uploads: 4 * workers,
            max_body_bytes: 16 * 1024 * 1024,
            max_pixels: 4 * 1024 * 1024,
            request_timeout: Duration::from_millis(10_000),
            max_request_timeout: Duration::from_millis(600_000),
            queue_wait: Duration::from_millis(100),
            body_timeout: Duration::from_millis(30_000),
            header_timeout: Duration::from_millis(10_000),
            max_connections: 512,
            retry_after_s: 1,
            api_keys_file: None,
            cors_origins: Vec::new(),
            log_format: LogFormat::Text,
            drain_delay: Duration::from_millis(0),
            shutdown_timeout: Duration::from_millis(30_000),
        }
    }
}

/// Why a configuration was refused.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum ConfigError {
    /// A count that must be at least 1.
    #[error("{field} must be at least 1 (got {value})")]
    Zero {
        /// Flag name.
        field: &'static str,
        /// Value.
        value: u64,
    },
    /// A CORS origin that is not a valid header value.
    #[error("--cors-origin {0:?} is not a valid origin")]
    BadOrigin(String),
}

impl ServerConfig {
    /// Check the counts and limits.
    pub fn validate(&self) -> Result<(), ConfigError> {
        for (field, value) in [
            ("--workers", self.workers as u64),
            ("--max-inflight", self.max_inflight as u64),
            ("--max-uploads", self.max_uploads as u64),
            ("--max-body-bytes", self.max_body_bytes as u64),
            ("--max-pixels", self.max_pixels),
            (
                "--request-timeout-ms",
                self.request_timeout.as_millis() as u64,
            ),
            (
                "--header-timeout-ms",
                self.header_timeout.as_millis() as u64,
            ),
            ("--max-connections", self.max_connections as u64),
        ] {
            if value == 0 {
                return Err(ConfigError::Zero { field, value });
            }
        }
        for o in &self.cors_origins {
            if axum::http::HeaderValue::from_str(o).is_err() || o.is_empty() {
                return Err(ConfigError::BadOrigin(o.clone()));
            }
        }
        Ok(())
    }
}
