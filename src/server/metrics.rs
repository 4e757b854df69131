//! Prometheus text exposition, hand-written: a few atomic counters and fixed-bucket
//! histograms are all we need, and it avoids the `metrics` 0.25 / exporter 0.18 mismatch that
//! renders an empty page (see DESIGN.md, known traps).

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::sync::atomic::{AtomicI64, AtomicU64, Ordering};
use std::sync::Mutex;

/// Bucket upper bounds, seconds, for every latency histogram.
pub const LATENCY_BUCKETS_S: &[f64] = &[
    0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0, 10.0, 30.0,
];

/// A histogram with fixed buckets (cumulative on render).
#[derive(Debug)]
pub struct Histogram {
    bounds: &'static [f64],
    counts: Vec<AtomicU64>,
    /// Sum in nanoseconds-equivalent units (value × 1e9), to stay atomic.
    sum_nanos: AtomicU64,
    count: AtomicU64,
}

impl Histogram {
    /// A histogram over `bounds` (ascending).
    pub fn new(bounds: &'static [f64]) -> Histogram {
        Histogram {
            bounds,
            counts: (0..bounds.len()).map(|_| AtomicU64::new(0)).collect(),
            sum_nanos: AtomicU64::new(0),
            count: AtomicU64::new(0),
        }
    }

    /// Record one observation, seconds.
    pub fn observe(&self, v: f64) {
        let v = if v.is_finite() && v > 0.0 { v } else { 0.0 };
        if let Some(i) = self.bounds.iter().position(|b| v <= *b) {
            self.counts[i].fetch_add(1, Ordering::Relaxed);
        }
        self.sum_nanos
            .fetch_add((v * 1e9) as u64, Ordering::Relaxed);
        self.count.fetch_add(1, Ordering::Relaxed);
    }

    /// Number of observations.
    pub fn count(&self) -> u64 {
        self.count.load(Ordering::Relaxed)
    }

    fn render(&self, out: &mut String, name: &str, help: &str) {
        let _ = writeln!(out, "# HELP {name} {help}");
        let _ = writeln!(out, "# TYPE {name} histogram");
        let mut cum = 0u64;
        for (b, c) in self.bounds.iter().zip(&self.counts) {
            cum += c.load(Ordering::Relaxed);
            let _ = writeln!(out, "{name}_bucket{{le=\"{b}\"}} {cum}");
        }
        let count = self.count();
        let _ = writeln!(out, "{name}_bucket{{le=\"+Inf\"}} {count}");
        let sum = self.sum_nanos.load(Ordering::Relaxed) as f64 / 1e9;
        let _ = writeln!(out, "{name}_sum {sum}");
        let _ = writeln!(out, "{name}_count {count}");
    }
}

/// A gauge that can go up and down.
#[derive(Debug, Default)]
pub struct Gauge(AtomicI64);

impl Gauge {
    /// Add one.
    pub fn inc(&self) {
        self.0.fetch_add(1, Ordering::Relaxed);
    }
    /// Subtract one.
    pub fn dec(&self) {
        self.0.fetch_sub(1, Ordering::Relaxed);
    }
    /// Current value.
    pub fn get(&self) -> i64 {
        self.0.load(Ordering::Relaxed)
    }
    /// Increment now, decrement when the guard drops.
    pub fn track(&self) -> GaugeGuard<'_> {
        self.inc();
        GaugeGuard(self)
    }
}

/// Decrements its gauge on drop.
#[derive(Debug)]
pub struct GaugeGuard<'a>(&'a Gauge);

impl Drop for GaugeGuard<'_> {
    fn drop(&mut self) {
        self.0.dec();
    }
}

/// All server metrics.
#[derive(Debug)]
pub struct Metrics {
    /// Wait for a compute slot plus the pool queue, seconds.
    pub queue_wait: Histogram,
    /// Image + depth decoding, seconds.
    pub decode: Histogram,
    /// Detection (features + search + NMS), seconds.
    pub detect: Histogram,
    /// Whole request, seconds.
    pub total: Histogram,
    requests: Mutex<BTreeMap<(String, String, u16), u64>>,
    rejections: Mutex<BTreeMap<String, u64>>,
    reloads: Mutex<BTreeMap<&'static str, u64>>,
    /// Requests being handled.
    pub in_flight: Gauge,
    /// Bodies being received.
    pub uploads: Gauge,
    /// Jobs holding a compute slot (queued on the pool or running).
    pub compute: Gauge,
    /// Requests waiting for a compute slot.
    pub waiting: Gauge,
    /// Jobs panicked (each answered 500).
    pub panics: AtomicU64,
    /// Detections stopped mid-way because their client had gone.
    pub cancelled: AtomicU64,
    /// Open connections.
    pub connections: Gauge,
    /// Connections accepted.
    pub connections_accepted: AtomicU64,
    /// Times the accept loop reached `max_connections` and waited for a connection to close.
    pub connection_limit_waits: AtomicU64,
    /// Connections closed because a request's head did not arrive within `header_timeout`
    /// (idle keep-alive connections included).
    pub header_timeouts: AtomicU64,
}

impl Default for Metrics {
    fn default() -> Self {
        Metrics {
            queue_wait: Histogram::new(LATENCY_BUCKETS_S),
            decode: Histogram::new(LATENCY_BUCKETS_S),
            detect: Histogram::new(LATENCY_BUCKETS_S),
            total: Histogram::new(LATENCY_BUCKETS_S),
            requests: Mutex::default(),
            rejections: Mutex::default(),
            reloads: Mutex::default(),
            in_flight: Gauge::default(),
            uploads: Gauge::default(),
            compute: Gauge::default(),
            waiting: Gauge::default(),
            panics: AtomicU64::new(0),
            cancelled: AtomicU64::new(0),
            connections: Gauge::default(),
            connections_accepted: AtomicU64::new(0),
            connection_limit_waits: AtomicU64::new(0),
            header_timeouts: AtomicU64::new(0),
        }
    }
}

fn escape(v: &str) -> String {
    v.replace('\\', "\\\\")
        .replace('"', "\\\"")
        .replace('\n', "\\n")
}

impl Metrics {
    /// Count one finished request.
    pub fn request(&self, route: &str, method: &str, status: u16) {
        let mut m = self.requests.lock().unwrap_or_else(|e| e.into_inner());
        *m.entry((route.to_string(), method.to_string(), status))
            .or_insert(0) += 1;
    }

    /// Count one rejection (`reason` = an error code).
    pub fn reject(&self, reason: &str) {
        let mut m = self.rejections.lock().unwrap_or_else(|e| e.into_inner());
        *m.entry(reason.to_string()).or_insert(0) += 1;
    }

    /// Rejections so far for `reason`.
    pub fn rejections(&self, reason: &str) -> u64 {
        let m = self.rejections.lock().unwrap_or_else(|e| e.into_inner());
        m.get(reason).copied().unwrap_or(0)
    }

    /// Count one reload (`ok` or `failed`).
    pub fn reload(&self, result: &'static str) {
        let mut m = self.reloads.lock().unwrap_or_else(|e| e.into_inner());
        *m.entry(result).or_insert(0) += 1;
    }

    /// Render the text exposition. `models` = (name, class, kind, version, sha256); `ready`
    /// and `pool_threads` are gauges read at render time.
    pub fn render(&self, models: &[[&str; 5]], ready: bool, pool_threads: usize) -> String {
        let mut out = String::with_capacity(8192);
        self.queue_wait.render(
            &mut out,
            "depthprior_queue_wait_seconds",
            "Wait for a compute slot and a pool thread.",
        );
        self.decode.render(
            &mut out,
            "depthprior_decode_seconds",
            "Image and depth decoding.",
        );
        self.detect.render(
            &mut out,
            "depthprior_detect_seconds",
            "Detection: features, search and NMS.",
        );
        self.total.render(
            &mut out,
            "depthprior_request_duration_seconds",
            "Whole detection request, arrival to response.",
        );
        out.push_str("# HELP depthprior_requests_total Requests by route, method and status.\n");
        out.push_str("# TYPE depthprior_requests_total counter\n");
        for ((route, method, status), n) in self
            .requests
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .iter()
        {
            let _ = writeln!(
                out,
                "depthprior_requests_total{{route=\"{}\",method=\"{}\",status=\"{status}\"}} {n}",
                escape(route),
                escape(method)
            );
        }
        out.push_str(
            "# HELP depthprior_rejections_total Rejected requests by reason (error code).\n",
        );
        out.push_str("# TYPE depthprior_rejections_total counter\n");
        for (reason, n) in self
            .rejections
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .iter()
        {
            let _ = writeln!(
                out,
                "depthprior_rejections_total{{reason=\"{}\"}} {n}",
                escape(reason)
            );
        }
        out.push_str("# HELP depthprior_reloads_total Model reloads by result.\n");
        out.push_str("# TYPE depthprior_reloads_total counter\n");
        for (result, n) in self
            .reloads
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .iter()
        {
            let _ = writeln!(out, "depthprior_reloads_total{{result=\"{result}\"}} {n}");
        }
        let _ = writeln!(
            out,
            "# HELP depthprior_job_panics_total Detection jobs that panicked.\n# TYPE depthprior_job_panics_total counter\ndepthprior_job_panics_total {}",
            self.panics.load(Ordering::Relaxed)
        );
        let _ = writeln!(
            out,
            "# HELP depthprior_jobs_cancelled_total Detections stopped mid-way because their client had gone.\n# TYPE depthprior_jobs_cancelled_total counter\ndepthprior_jobs_cancelled_total {}",
            self.cancelled.load(Ordering::Relaxed)
        );
        for (name, help, v) in [
            (
                "depthprior_connections_accepted_total",
                "Connections accepted.",
                &self.connections_accepted,
            ),
            (
                "depthprior_connection_limit_waits_total",
                "Times the server reached --max-connections and stopped accepting until a connection closed.",
                &self.connection_limit_waits,
            ),
            (
                "depthprior_header_timeouts_total",
                "Connections closed because a request head did not arrive within --header-timeout-ms (idle keep-alive included).",
                &self.header_timeouts,
            ),
        ] {
            let _ = writeln!(
                out,
                "# HELP {name} {help}\n# TYPE {name} counter\n{name} {}",
                v.load(Ordering::Relaxed)
            );
        }
        for (name, help, v) in [
            (
                "depthprior_connections_open",
                "Open connections.",
                self.connections.get(),
            ),
            (
                "depthprior_in_flight_requests",
                "Requests being handled.",
                self.in_flight.get(),
            ),
            (
                "depthprior_uploads_in_progress",
                "Request bodies being received.",
                self.uploads.get(),
            ),
            (
                "depthprior_compute_slots_in_use",
                "Jobs holding a compute slot.",
                self.compute.get(),
            ),
            (
                "depthprior_queue_waiting",
                "Requests waiting for a compute slot.",
                self.waiting.get(),
            ),
            (
                "depthprior_ready",
                "1 when models are loaded and warmed up.",
                ready as i64,
            ),
            (
                "depthprior_pool_threads",
                "Threads of the detection pool.",
                pool_threads as i64,
            ),
        ] {
            let _ = writeln!(out, "# HELP {name} {help}\n# TYPE {name} gauge\n{name} {v}");
        }
        out.push_str("# HELP depthprior_model_info Loaded models (value 1).\n");
        out.push_str("# TYPE depthprior_model_info gauge\n");
        for [name, class, kind, version, sha] in models {
            let _ = writeln!(
                out,
                "depthprior_model_info{{name=\"{}\",class=\"{}\",kind=\"{}\",version=\"{}\",sha256=\"{}\"}} 1",
                escape(name),
                escape(class),
                escape(kind),
                escape(version),
                escape(sha)
            );
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn histogram_buckets_are_cumulative() {
        let h = Histogram::new(&[0.1, 1.0]);
        h.observe(0.05);
        h.observe(0.5);
        h.observe(5.0);
        let mut s = String::new();
        h.render(&mut s, "x", "help");
        assert!(s.contains("x_bucket{le=\"0.1\"} 1\n"));
        assert!(s.contains("x_bucket{le=\"1\"} 2\n"));
        assert!(s.contains("x_bucket{le=\"+Inf\"} 3\n"));
        assert!(s.contains("x_count 3\n"));
        assert!(s.contains("x_sum 5.55"));
    }

    #[test]
    fn gauge_guard_restores() {
        let g = Gauge::default();
        {
            let _a = g.track();
            let _b = g.track();
            assert_eq!(g.get(), 2);
        }
        assert_eq!(g.get(), 0);
    }
}
