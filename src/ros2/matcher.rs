//! Pairing the three input streams by time stamp, and the single slot that holds the next
//! frame to detect on.
//!
//! [`FrameMatcher`] is a documented approximation of message_filters' `ApproximateTime`
//! policy for three topics: it keeps only the **latest** colour image, depth image and camera
//! info, and as soon as the three it holds have stamps within `slop` of each other (newest
//! minus oldest ≤ `slop`) it hands them out as one [`MatchedFrame`] and forgets them, so no
//! message is used twice. A message replaced by a newer one of its stream before it was
//! matched is counted as `unmatched`. Unlike `ApproximateTime` it keeps no queue per topic:
//! when the streams arrive out of step by more than one message, the older sets are skipped
//! rather than searched for, which is what a detector that can only keep up with the latest
//! frame wants anyway.
//!
//! [`LatestSlot`] is where a matched frame waits for the detector: one slot, never a queue.
//! A frame put there while another is still waiting replaces it, and the replaced one counts
//! as dropped.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Mutex;
use std::time::Duration;

use super::msg::{CameraInfo, Image, Time};

/// A colour image with its depth image and camera info, stamps within the slop.
#[derive(Clone, Debug, PartialEq)]
pub struct MatchedFrame {
    /// The colour image (its header stamps the outputs).
    pub color: Image,
    /// The aligned depth image.
    pub depth: Image,
    /// The camera info.
    pub info: CameraInfo,
}

impl MatchedFrame {
    /// The colour image's stamp: the frame's stamp.
    pub fn stamp(&self) -> Time {
        self.color.header.stamp
    }
}

/// What the matcher has seen.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct MatchStats {
    /// Frames matched.
    pub matched: u64,
    /// Messages replaced by a newer one of their stream before they were matched.
    pub unmatched: u64,
}

/// The latest message of each stream, matched by stamp (see the module documentation).
#[derive(Debug)]
pub struct FrameMatcher {
    slop_ns: i64,
    color: Option<Image>,
    depth: Option<Image>,
    info: Option<CameraInfo>,
    stats: MatchStats,
}

impl FrameMatcher {
    /// A matcher that pairs messages whose stamps lie within `slop` of each other.
    pub fn new(slop: Duration) -> FrameMatcher {
        FrameMatcher {
            slop_ns: slop.as_nanos().min(i64::MAX as u128) as i64,
            color: None,
            depth: None,
            info: None,
            stats: MatchStats::default(),
        }
    }

    /// Counters so far.
    pub fn stats(&self) -> MatchStats {
        self.stats
    }

    /// A new colour image; the matched frame if it completes one.
    pub fn push_color(&mut self, m: Image) -> Option<MatchedFrame> {
        if self.color.replace(m).is_some() {
            self.stats.unmatched += 1;
        }
        self.try_match()
    }

    /// A new depth image; the matched frame if it completes one.
    pub fn push_depth(&mut self, m: Image) -> Option<MatchedFrame> {
        if self.depth.replace(m).is_some() {
            self.stats.unmatched += 1;
        }
        self.try_match()
    }

    /// A new camera info; the matched frame if it completes one.
    pub fn push_info(&mut self, m: CameraInfo) -> Option<MatchedFrame> {
        if self.info.replace(m).is_some() {
            self.stats.unmatched += 1;
        }
        self.try_match()
    }

    fn try_match(&mut self) -> Option<MatchedFrame> {
        let (c, d, i) = (
            self.color.as_ref()?,
            self.depth.as_ref()?,
            self.info.as_ref()?,
        );
        let stamps = [
            c.header.stamp.as_nanos(),
            d.header.stamp.as_nanos(),
            i.header.stamp.as_nanos(),
        ];
        let lo = stamps.iter().min().copied().unwrap_or(0);
        let hi = stamps.iter().max().copied().unwrap_or(0);
        if hi.saturating_sub(lo) > self.slop_ns {
            return None;
        }
        self.stats.matched += 1;
        Some(MatchedFrame {
            color: self.color.take()?,
            depth: self.depth.take()?,
            info: self.info.take()?,
        })
    }
}

/// One slot for the next frame to detect on (latest wins), with a wake-up for the detector.
#[derive(Debug, Default)]
pub struct LatestSlot<T> {
    slot: Mutex<Option<T>>,
    ready: tokio::sync::Notify,
    dropped: AtomicU64,
}

impl<T> LatestSlot<T> {
    /// An empty slot.
    pub fn new() -> LatestSlot<T> {
        LatestSlot {
            slot: Mutex::new(None),
            ready: tokio::sync::Notify::new(),
            dropped: AtomicU64::new(0),
        }
    }

    /// Put `v` in the slot; `true` when it replaced a frame that was still waiting (that
    /// frame is dropped and counted).
    pub fn put(&self, v: T) -> bool {
        let replaced = self
            .slot
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .replace(v)
            .is_some();
        if replaced {
            self.dropped.fetch_add(1, Ordering::Relaxed);
        }
        self.ready.notify_one();
        replaced
    }

    /// Take the waiting frame, if any.
    pub fn take(&self) -> Option<T> {
        self.slot.lock().unwrap_or_else(|e| e.into_inner()).take()
    }

    /// Wait for a frame and take it.
    pub async fn next(&self) -> T {
        loop {
            if let Some(v) = self.take() {
                return v;
            }
            self.ready.notified().await;
        }
    }

    /// Frames dropped so far: replaced while waiting.
    pub fn dropped(&self) -> u64 {
        self.dropped.load(Ordering::Relaxed)
    }
}
