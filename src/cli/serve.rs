//! `depthprior serve`: the detection microservice.

use std::net::SocketAddr;
use std::path::PathBuf;
use std::time::Duration;

use clap::{Args, ValueEnum};
use depthprior::server::{self, LogFormat, ServerConfig, StateBuilder};

/// Log line format.
#[derive(Clone, Copy, Debug, ValueEnum, PartialEq, Eq)]
pub enum LogFormatArg {
    /// Human-readable lines.
    Text,
    /// One JSON object per line.
    Json,
}

/// Flags of `serve`. Every flag has a `DEPTHPRIOR_*` environment mirror.
#[derive(Args, Debug, Clone)]
pub struct ServeArgs {
    /// Model directory or file (repeatable); every *.chamfer.json / *.boost.json is loaded.
    #[arg(
        long,
        env = "DEPTHPRIOR_MODELS",
        default_value = "models",
        value_delimiter = ','
    )]
    pub models: Vec<PathBuf>,
    /// Listen address.
    #[arg(long, env = "DEPTHPRIOR_ADDR", default_value = "127.0.0.1:8080")]
    pub addr: SocketAddr,
    /// Detection pool threads (default: the number of cores).
    #[arg(long, env = "DEPTHPRIOR_WORKERS")]
    pub workers: Option<usize>,
    /// Detection jobs admitted at once, running or queued (default: the worker count).
    #[arg(long, env = "DEPTHPRIOR_MAX_INFLIGHT")]
    pub max_inflight: Option<usize>,
    /// Request bodies received at once (default: 4 × workers); × max-body-bytes = memory bound.
    #[arg(long, env = "DEPTHPRIOR_MAX_UPLOADS")]
    pub max_uploads: Option<usize>,
    /// Largest request body, bytes.
    #[arg(long, env = "DEPTHPRIOR_MAX_BODY_BYTES", default_value_t = 16 * 1024 * 1024)]
    pub max_body_bytes: usize,
    /// Largest image or depth, pixels.
    #[arg(long, env = "DEPTHPRIOR_MAX_PIXELS", default_value_t = 4 * 1024 * 1024)]
    pub max_pixels: u64,
    /// Default request deadline (queue wait + detection), ms.
    #[arg(long, env = "DEPTHPRIOR_REQUEST_TIMEOUT_MS", default_value_t = 10_000)]
    pub request_timeout_ms: u64,
    /// Longest wait for a compute slot before a 503, ms.
    #[arg(long, env = "DEPTHPRIOR_QUEUE_WAIT_MS", default_value_t = 100)]
    pub queue_wait_ms: u64,
    /// Longest time for a request body to arrive before a 408, ms.
    #[arg(long, env = "DEPTHPRIOR_BODY_TIMEOUT_MS", default_value_t = 30_000)]
    pub body_timeout_ms: u64,
    /// Longest time for a request's head (request line and headers) to arrive before the
    /// connection is closed, ms; also how long an idle keep-alive connection stays open.
    #[arg(long, env = "DEPTHPRIOR_HEADER_TIMEOUT_MS", default_value_t = 10_000)]
    pub header_timeout_ms: u64,
    /// Connections open at once; at the limit further connections wait (in the kernel's
    /// accept queue) until one closes.
    #[arg(long, env = "DEPTHPRIOR_MAX_CONNECTIONS", default_value_t = 512)]
    pub max_connections: usize,
    /// File of API keys, one a line (re-read on SIGHUP). Off when absent.
    #[arg(long, env = "DEPTHPRIOR_API_KEYS")]
    pub api_keys: Option<PathBuf>,
    /// Allowed CORS origin (repeatable). No CORS when absent.
    #[arg(long, env = "DEPTHPRIOR_CORS_ORIGIN", value_delimiter = ',')]
    pub cors_origin: Vec<String>,
    /// Log format.
    #[arg(
        long,
        env = "DEPTHPRIOR_LOG_FORMAT",
        value_enum,
        default_value = "text"
    )]
    pub log_format: LogFormatArg,
    /// After SIGTERM / Ctrl-C: readiness is false this long before the listener closes, ms.
    #[arg(long, env = "DEPTHPRIOR_DRAIN_DELAY_MS", default_value_t = 0)]
    pub drain_delay_ms: u64,
    /// After the listener closes: bound on finishing in-flight requests, ms.
    #[arg(long, env = "DEPTHPRIOR_SHUTDOWN_TIMEOUT_MS", default_value_t = 30_000)]
    pub shutdown_timeout_ms: u64,
    /// Print the OpenAPI document and exit (regenerates openapi/openapi.json).
    #[arg(long)]
    pub print_openapi: bool,
}

impl ServeArgs {
    /// Resolve the flags into a configuration.
    pub fn config(&self) -> ServerConfig {
        let d = ServerConfig::default();
        let workers = self.workers.unwrap_or(d.workers);
        ServerConfig {
            models: self.models.clone(),
            addr: self.addr,
            workers,
            max_inflight: self.max_inflight.unwrap_or(workers),
            max_uploads: self.max_uploads.unwrap_or(4 * workers),
            max_body_bytes: self.max_body_bytes,
            max_pixels: self.max_pixels,
            request_timeout: Duration::from_millis(self.request_timeout_ms),
            max_request_timeout: d.max_request_timeout,
            queue_wait: Duration::from_millis(self.queue_wait_ms),
            body_timeout: Duration::from_millis(self.body_timeout_ms),
            header_timeout: Duration::from_millis(self.header_timeout_ms),
            max_connections: self.max_connections,
            retry_after_s: d.retry_after_s,
            api_keys_file: self.api_keys.clone(),
            cors_origins: self.cors_origin.clone(),
            log_format: match self.log_format {
                LogFormatArg::Text => LogFormat::Text,
                LogFormatArg::Json => LogFormat::Json,
            },
            drain_delay: Duration::from_millis(self.drain_delay_ms),
            shutdown_timeout: Duration::from_millis(self.shutdown_timeout_ms),
        }
    }
}

/// Logging for a long-running door: `DEPTHPRIOR_LOG` filter (default `info`), text or JSON.
pub(crate) fn init_logging(format: LogFormat) {
    init_logging_with(format, "info");
}

/// [`init_logging`] with another default filter (used when `DEPTHPRIOR_LOG` is unset).
pub(crate) fn init_logging_with(format: LogFormat, default_filter: &str) {
    let filter = tracing_subscriber::EnvFilter::try_from_env("DEPTHPRIOR_LOG")
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new(default_filter));
    let b = tracing_subscriber::fmt().with_env_filter(filter);
    let _ = match format {
        LogFormat::Json => b.json().try_init(),
        LogFormat::Text => b.try_init(),
    };
}

/// Wait for Ctrl-C or SIGTERM (logged); shared by the long-running doors (`serve`, `ros2`).
pub(crate) async fn shutdown_signal() {
    let ctrl_c = async {
        let _ = tokio::signal::ctrl_c().await;
    };
    #[cfg(unix)]
    let term = async {
        match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
            Ok(mut s) => {
                s.recv().await;
            }
            Err(_) => std::future::pending::<()>().await,
        }
    };
    #[cfg(not(unix))]
    let term = std::future::pending::<()>();
    tokio::select! {
        _ = ctrl_c => tracing::info!("Ctrl-C received"),
        _ = term => tracing::info!("SIGTERM received"),
    }
}

/// Run the server until SIGTERM or Ctrl-C.
pub fn run(args: ServeArgs) -> Result<(), String> {
    if args.print_openapi {
        print!("{}", server::openapi_string());
        return Ok(());
    }
    let cfg = args.config();
    init_logging(cfg.log_format);
    let rt = tokio::runtime::Builder::new_multi_thread()
        // The async side only moves bytes; detection runs on the rayon pool.
        .worker_threads(2)
        .enable_all()
        .build()
        .map_err(|e| format!("cannot start the runtime: {e}"))?;
    rt.block_on(async move {
        tracing::info!(config = ?cfg, "effective configuration");
        let state = StateBuilder::new(cfg.clone())
            .build()
            .map_err(|e| format!("start-up failed: {e}"))?;
        let reg = state.registry();
        tracing::info!(
            models = reg.models.len(),
            names = ?reg.models.iter().map(|m| m.name.as_str()).collect::<Vec<_>>(),
            "models loaded"
        );
        let listener = tokio::net::TcpListener::bind(cfg.addr)
            .await
            .map_err(|e| format!("cannot listen on {}: {e}", cfg.addr))?;
        let local = listener.local_addr().map_err(|e| e.to_string())?;
        #[cfg(unix)]
        {
            let st = state.clone();
            let mut hup = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::hangup())
                .map_err(|e| format!("cannot install the SIGHUP handler: {e}"))?;
            tokio::spawn(async move {
                while hup.recv().await.is_some() {
                    tracing::info!("SIGHUP: reloading models and API keys");
                    if let Err(e) = st.reload().await {
                        tracing::warn!(error = %e, "SIGHUP reload failed; previous models kept");
                    }
                }
            });
        }
        tracing::info!(addr = %local, "listening");
        server::run(listener, state, shutdown_signal())
            .await
            .map_err(|e| e.to_string())
    })
}
