//! The tokio → rayon bridge. Every CPU-heavy step of a door (decode, detection, overlay
//! encoding) runs on one rayon pool, reached only through [`WorkerPool::run`]: the job is
//! spawned on the pool and its result comes back through a oneshot channel.
//!
//! `rayon::spawn` aborts the process when a job panics, so every job runs under
//! `catch_unwind` and a panic becomes [`JobError::Panicked`] (a 500 from the server, a logged
//! error in the ROS 2 node), and the pool also has a panic handler as a second net.

use std::panic::{catch_unwind, AssertUnwindSafe};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::Instant;

use tokio::sync::oneshot;

/// Why a job produced no result.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum JobError {
    /// The job panicked; the message is for the log only.
    #[error("job panicked: {0}")]
    Panicked(String),
    /// The deadline had passed when a pool thread picked the job up; it was not started.
    #[error("deadline passed before the job started")]
    DeadlineBeforeStart,
    /// The requester had gone when a pool thread picked the job up; it was not started.
    #[error("requester gone before the job started")]
    Cancelled,
    /// The pool dropped the job (only while shutting down).
    #[error("pool dropped the job")]
    Dropped,
}

/// What a job learns when it starts.
#[derive(Clone, Copy, Debug)]
pub struct JobStart {
    /// When the job was submitted.
    pub submitted: Instant,
    /// When a pool thread began it.
    pub started: Instant,
}

/// The detection pool.
#[derive(Debug, Clone)]
pub struct WorkerPool {
    pool: Arc<rayon::ThreadPool>,
    threads: usize,
    panics: Arc<AtomicU64>,
}

impl WorkerPool {
    /// A pool of `threads` threads named `depthprior-worker-N`.
    pub fn new(threads: usize) -> Result<WorkerPool, rayon::ThreadPoolBuildError> {
        let panics = Arc::new(AtomicU64::new(0));
        let p2 = panics.clone();
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads.max(1))
            .thread_name(|i| format!("depthprior-worker-{i}"))
            // Second net: jobs already catch their panics, but a panic escaping anyway must
            // not abort the process.
            .panic_handler(move |_| {
                p2.fetch_add(1, Ordering::Relaxed);
            })
            .build()?;
        Ok(WorkerPool {
            pool: Arc::new(pool),
            threads: threads.max(1),
            panics,
        })
    }

    /// Number of threads.
    pub fn threads(&self) -> usize {
        self.threads
    }

    /// Panics that escaped a job's `catch_unwind` (should stay 0).
    pub fn escaped_panics(&self) -> u64 {
        self.panics.load(Ordering::Relaxed)
    }

    /// Run `job` on the pool and await its result.
    ///
    /// The job is not started (and `job` never called) when, at the moment a pool thread picks
    /// it up, `deadline` has passed ([`JobError::DeadlineBeforeStart`]) or the awaiting future
    /// has been dropped — its client went away ([`JobError::Cancelled`]). The current tracing
    /// span is entered on the pool thread.
    pub async fn run<R, F>(&self, deadline: Option<Instant>, job: F) -> Result<R, JobError>
    where
        R: Send + 'static,
        F: FnOnce(JobStart) -> R + Send + 'static,
    {
        let (tx, rx) = oneshot::channel::<Result<R, JobError>>();
        let span = tracing::Span::current();
        let submitted = Instant::now();
        self.pool.spawn(move || {
            if tx.is_closed() {
                tracing::debug!(parent: &span, "requester gone: job not started");
                return;
            }
            if deadline.is_some_and(|d| Instant::now() >= d) {
                let _ = tx.send(Err(JobError::DeadlineBeforeStart));
                return;
            }
            let start = JobStart {
                submitted,
                started: Instant::now(),
            };
            let r = span.in_scope(|| catch_unwind(AssertUnwindSafe(|| job(start))));
            let r = r.map_err(|p| JobError::Panicked(panic_message(&p)));
            let _ = tx.send(r);
        });
        match rx.await {
            Ok(r) => r,
            Err(_) => Err(JobError::Dropped),
        }
    }
}

fn panic_message(p: &Box<dyn std::any::Any + Send>) -> String {
    if let Some(s) = p.downcast_ref::<&str>() {
        (*s).to_string()
    } else if let Some(s) = p.downcast_ref::<String>() {
        s.clone()
    } else {
        "non-string panic payload".into()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Duration;

    fn rt() -> tokio::runtime::Runtime {
        tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .unwrap()
    }

    #[test]
    fn runs_on_a_pool_thread_and_survives_panics() {
        let pool = WorkerPool::new(1).unwrap();
        rt().block_on(async {
            let name = pool
                .run(None, |_| std::thread::current().name().map(str::to_string))
                .await
                .unwrap();
            assert_eq!(name.as_deref(), Some("depthprior-worker-0"));
            let r: Result<(), _> = pool.run(None, |_| panic!("boom")).await;
            assert_eq!(r, Err(JobError::Panicked("boom".into())));
            assert_eq!(pool.run(None, |_| 7).await, Ok(7));
        });
        assert_eq!(pool.escaped_panics(), 0);
    }

    #[test]
    fn expired_deadline_is_not_started() {
        let pool = WorkerPool::new(1).unwrap();
        let ran = Arc::new(AtomicU64::new(0));
        let r2 = ran.clone();
        rt().block_on(async {
            let past = Instant::now() - Duration::from_millis(1);
            let r = pool
                .run(Some(past), move |_| {
                    r2.fetch_add(1, Ordering::Relaxed);
                })
                .await;
            assert_eq!(r, Err(JobError::DeadlineBeforeStart));
        });
        assert_eq!(ran.load(Ordering::Relaxed), 0);
    }

    #[test]
    fn dropped_requester_is_not_started() {
        let pool = WorkerPool::new(1).unwrap();
        let ran = Arc::new(AtomicU64::new(0));
        rt().block_on(async {
            // Occupy the only thread so the second job queues.
            let (gate_tx, gate_rx) = std::sync::mpsc::channel::<()>();
            let blocker = pool.run(None, move |_| {
                let _ = gate_rx.recv_timeout(Duration::from_secs(5));
            });
            let r2 = ran.clone();
            let victim = pool.run(None, move |_| {
                r2.fetch_add(1, Ordering::Relaxed);
            });
            // Poll the victim once so it is submitted, then drop it.
            let mut victim = Box::pin(victim);
            let mut blocker = Box::pin(blocker);
            let _ = tokio::time::timeout(Duration::from_millis(20), &mut blocker).await;
            let _ = tokio::time::timeout(Duration::from_millis(20), &mut victim).await;
            drop(victim);
            gate_tx.send(()).unwrap();
            blocker.await.unwrap();
            // A job after the victim proves the victim was dequeued.
            pool.run(None, |_| ()).await.unwrap();
        });
        assert_eq!(ran.load(Ordering::Relaxed), 0);
    }
}
