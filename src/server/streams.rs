//! Named streams of `/v1/detect` requests (issue 28): a client that names its `stream` (the
//! camera's name, say) gets a `track_id` on each detection, kept by the stream's
//! [`Tracker`] across its requests.
//!
//! The state is bounded: at most [`MAX_STREAMS`] streams are remembered (when another one
//! arrives, the least recently used is forgotten), and a stream no request has named for
//! [`STREAM_IDLE`] is forgotten. A forgotten stream starts again from track id 1.
//!
//! Order: each request takes its stream's next ticket when its parameters are resolved (when
//! its job starts), and the stream's tracker sees the answers in ticket order, one at a time
//! (a mutex per stream). An answer that finishes early waits, on the tokio side and never on a
//! pool thread, for the earlier tickets; a request that fails or whose client goes away gives
//! its ticket up, and the next one goes on. The tracker's step itself is a few dozen distance
//! comparisons, cheap enough for a tokio thread.

use std::collections::{BTreeSet, HashMap};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant};

use crate::detect::track::{TrackParams, Tracker};
use crate::detect::Detection;

/// At most this many streams are remembered; a new one beyond it forgets the least recently
/// used.
pub const MAX_STREAMS: usize = 256;

/// A stream that no request has named for this long is forgotten (10 minutes).
pub const STREAM_IDLE: Duration = Duration::from_secs(10 * 60);

/// The longest stream name, in characters.
pub const MAX_STREAM_NAME: usize = 64;

/// Check a stream name: 1 to [`MAX_STREAM_NAME`] ASCII letters, digits, `-`, `_` or `.`. The
/// error says what is wrong (the caller names the field).
pub fn check_stream_name(name: &str) -> Result<(), String> {
    const RULE: &str = "must be 1 to 64 ASCII letters, digits, '-', '_' or '.'";
    let n = name.chars().count();
    if n == 0 || n > MAX_STREAM_NAME {
        return Err(format!("{RULE} (got {n} characters)"));
    }
    match name
        .chars()
        .enumerate()
        .find(|(_, c)| !(c.is_ascii_alphanumeric() || matches!(c, '-' | '_' | '.')))
    {
        Some((i, c)) => Err(format!("{RULE} (got {c:?} at character {})", i + 1)),
        None => Ok(()),
    }
}

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    // The guarded steps do not panic; should one ever, its state is still consistent.
    m.lock().unwrap_or_else(|e| e.into_inner())
}

struct StreamState {
    tracker: Tracker,
    /// The next ticket to hand out.
    issued: u64,
    /// The ticket whose turn it is.
    next: u64,
    /// Tickets given up before their turn.
    abandoned: BTreeSet<u64>,
}

impl StreamState {
    /// Move the turn on past `next` and every given-up ticket after it.
    fn advance(&mut self) {
        self.next += 1;
        while self.abandoned.remove(&self.next) {
            self.next += 1;
        }
    }
}

/// One stream: its tracker and whose turn it is.
struct Stream {
    state: Mutex<StreamState>,
    turn: tokio::sync::Notify,
}

/// A request's place in its stream's order. [`StreamTicket::apply`] runs the tracker on the
/// answer when the ticket's turn comes; dropping the ticket unused gives its turn up.
pub struct StreamTicket {
    stream: Arc<Stream>,
    n: u64,
    done: bool,
}

impl std::fmt::Debug for StreamTicket {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "StreamTicket({})", self.n)
    }
}

impl StreamTicket {
    /// Wait for this ticket's turn, then the stream's track ids of `detections`, in their
    /// order.
    pub async fn apply(mut self, detections: &[Detection]) -> Vec<u64> {
        loop {
            let mut notified = std::pin::pin!(self.stream.turn.notified());
            // Registered before the check, so a turn that passes between the two is not missed.
            notified.as_mut().enable();
            {
                let mut s = lock(&self.stream.state);
                if s.next == self.n {
                    let ids = s.tracker.update(detections);
                    s.advance();
                    self.done = true;
                    drop(s);
                    self.stream.turn.notify_waiters();
                    return ids;
                }
            }
            notified.await;
        }
    }
}

impl Drop for StreamTicket {
    fn drop(&mut self) {
        if self.done {
            return;
        }
        let mut s = lock(&self.stream.state);
        if s.next == self.n {
            s.advance();
        } else {
            s.abandoned.insert(self.n);
        }
        drop(s);
        self.stream.turn.notify_waiters();
    }
}

struct Entry {
    stream: Arc<Stream>,
    last_used: Instant,
    /// Order of last use (the least recently used is the smallest).
    seq: u64,
}

/// Every remembered stream, bounded by [`MAX_STREAMS`] and [`STREAM_IDLE`].
pub struct Streams {
    map: Mutex<(HashMap<String, Entry>, u64)>,
    params: TrackParams,
    max_streams: usize,
    idle: Duration,
}

impl std::fmt::Debug for Streams {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "Streams({} remembered)", self.len())
    }
}

impl Default for Streams {
    /// [`MAX_STREAMS`], [`STREAM_IDLE`] and the default [`TrackParams`].
    fn default() -> Self {
        Streams::new(TrackParams::default(), MAX_STREAMS, STREAM_IDLE)
    }
}

impl Streams {
    /// No streams yet; each new one tracks with `params`.
    ///
    /// # Panics
    /// If `max_streams` is 0 (programmer error).
    pub fn new(params: TrackParams, max_streams: usize, idle: Duration) -> Streams {
        assert!(max_streams > 0, "Streams needs room for one stream");
        Streams {
            map: Mutex::new((HashMap::new(), 0)),
            params,
            max_streams,
            idle,
        }
    }

    /// How many streams are remembered.
    pub fn len(&self) -> usize {
        lock(&self.map).0.len()
    }

    /// Whether no stream is remembered.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Whether `name` is remembered.
    pub fn contains(&self, name: &str) -> bool {
        lock(&self.map).0.contains_key(name)
    }

    /// The next ticket of stream `name` (created if new), as of now.
    pub fn ticket(&self, name: &str) -> StreamTicket {
        self.ticket_at(name, Instant::now())
    }

    /// The next ticket of stream `name` at time `now`: streams idle for longer than the limit
    /// are forgotten first, then, if `name` is new and the map is full, the least recently
    /// used one.
    pub fn ticket_at(&self, name: &str, now: Instant) -> StreamTicket {
        let mut g = lock(&self.map);
        let (map, seq) = &mut *g;
        map.retain(|_, e| now.saturating_duration_since(e.last_used) <= self.idle);
        if !map.contains_key(name) && map.len() >= self.max_streams {
            let oldest = map
                .iter()
                .min_by_key(|(_, e)| e.seq)
                .map(|(k, _)| k.clone());
            if let Some(k) = oldest {
                map.remove(&k);
            }
        }
        *seq += 1;
        let params = self.params;
        let e = map.entry(name.to_string()).or_insert_with(|| Entry {
            stream: Arc::new(Stream {
                state: Mutex::new(StreamState {
                    tracker: Tracker::new(params),
                    issued: 0,
                    next: 0,
                    abandoned: BTreeSet::new(),
                }),
                turn: tokio::sync::Notify::new(),
            }),
            last_used: now,
            seq: *seq,
        });
        e.last_used = now;
        e.seq = *seq;
        let stream = e.stream.clone();
        drop(g);
        let n = {
            let mut s = lock(&stream.state);
            let n = s.issued;
            s.issued += 1;
            n
        };
        StreamTicket {
            stream,
            n,
            done: false,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::detect::track::tests::det as at;

    /// A mug at `x` metres, 1 m away.
    fn det(x: f32) -> Detection {
        at("mug", x, 1.0)
    }

    fn block_on<F: std::future::Future>(f: F) -> F::Output {
        tokio::runtime::Builder::new_current_thread()
            .build()
            .unwrap()
            .block_on(f)
    }

    #[test]
    fn names_are_checked_by_length_and_character() {
        for ok in ["a", "kitchen-cam_2.left", &"x".repeat(64)] {
            assert_eq!(check_stream_name(ok), Ok(()), "{ok}");
        }
        for bad in ["", &"x".repeat(65), "has space", "ümlaut", "a/b"] {
            let e = check_stream_name(bad).unwrap_err();
            assert!(e.contains("64"), "{e}");
        }
    }

    #[test]
    fn tickets_apply_in_their_order_whatever_order_answers_finish() {
        let s = Streams::default();
        let first = s.ticket("cam");
        let second = s.ticket("cam");
        let frame = [det(-0.2), det(0.2)];
        block_on(async {
            // The second answer is ready first: it waits for the first's turn.
            let late = tokio::spawn({
                let frame = frame.clone();
                async move { second.apply(&frame).await }
            });
            tokio::task::yield_now().await;
            assert!(!late.is_finished());
            assert_eq!(first.apply(&frame).await, vec![1, 2]);
            assert_eq!(late.await.unwrap(), vec![1, 2]);
        });
    }

    #[test]
    fn a_ticket_given_up_lets_the_next_one_go() {
        let s = Streams::default();
        let gone = s.ticket("cam");
        let mid = s.ticket("cam");
        let last = s.ticket("cam");
        drop(mid);
        drop(gone);
        let ids = block_on(last.apply(&[det(-0.2)]));
        assert_eq!(ids, vec![1]);
        // And the turn is free for the next.
        assert_eq!(block_on(s.ticket("cam").apply(&[det(-0.19)])), vec![1]);
    }

    #[test]
    fn streams_have_their_own_ids() {
        let s = Streams::default();
        assert_eq!(block_on(s.ticket("a").apply(&[det(-0.2)])), vec![1]);
        assert_eq!(block_on(s.ticket("b").apply(&[det(0.3)])), vec![1]);
        assert_eq!(
            block_on(s.ticket("a").apply(&[det(0.3), det(-0.2)])),
            vec![2, 1]
        );
    }

    #[test]
    fn the_least_recently_used_and_the_idle_are_forgotten() {
        let s = Streams::new(TrackParams::default(), 3, Duration::from_secs(60));
        let t0 = Instant::now();
        for (i, name) in ["a", "b", "c"].iter().enumerate() {
            drop(s.ticket_at(name, t0 + Duration::from_secs(i as u64)));
        }
        // `a` is used again, so `b` is now the least recently used.
        drop(s.ticket_at("a", t0 + Duration::from_secs(3)));
        drop(s.ticket_at("d", t0 + Duration::from_secs(4)));
        assert_eq!(s.len(), 3);
        assert!(s.contains("a") && !s.contains("b") && s.contains("c") && s.contains("d"));
        // 61 s after its last use, `c` is idle too long; `a` (60 s) and `d` are not.
        drop(s.ticket_at("d", t0 + Duration::from_secs(63)));
        assert!(s.contains("a") && !s.contains("c") && s.contains("d"));
        assert_eq!(s.len(), 2);
    }

    #[test]
    fn a_forgotten_stream_starts_again() {
        let s = Streams::new(TrackParams::default(), 1, Duration::from_secs(60));
        assert_eq!(block_on(s.ticket("a").apply(&[det(-0.2)])), vec![1]);
        assert_eq!(block_on(s.ticket("a").apply(&[det(0.3)])), vec![2]);
        assert_eq!(block_on(s.ticket("b").apply(&[det(-0.2)])), vec![1]);
        assert!(!s.contains("a"));
        assert_eq!(block_on(s.ticket("a").apply(&[det(0.3)])), vec![1]);
    }
}
