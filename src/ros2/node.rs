//! The running node: subscriptions → [`FrameMatcher`] → [`LatestSlot`] → detection on the
//! engine's pool ([`process_frame`]) → publications.
//!
//! Three subscription tasks feed the matcher; a matched frame goes into the single slot
//! (replacing, and counting as dropped, one that is still waiting). One detection loop takes
//! the slot's frame, converts and detects on the [`Engine`]'s pool (the server's pool, models
//! and detection function), and publishes the `Detection2DArray`, the `Detection3DArray` and,
//! when asked, the overlay. So at most one frame waits and one is being detected, whatever
//! the input rate.

use std::future::Future;
use std::pin::pin;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use futures_util::StreamExt;
use ros2_client::dds::{Context, ContextOptions, Publisher, Subscription};
use ros2_client::qos::{Durability, History, QosProfile, WhenFull};
use ros2_client::{MessageTypeName, Name, NodeName, NodeOptions};

use super::convert::{self, ConvertError, ReadOptions};
use super::matcher::{FrameMatcher, LatestSlot, MatchedFrame};
use super::msg::{CameraInfo, Detection2DArray, Detection3DArray, Image, MarkerArray, RosMessage};
use crate::detect::track::{TrackParams, Tracker};
use crate::detect::{DetectError, DetectParams, StageTiming};
use crate::engine::{DetectFn, Engine};
use crate::model::Registry;

/// Reliability of a topic.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Reliability {
    /// Samples may be lost; never waits (sensor data).
    BestEffort,
    /// Lost samples are resent.
    Reliable,
}

/// The QoS settings the node exposes: reliability, history depth (keep last), durability.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Qos {
    /// Reliability.
    pub reliability: Reliability,
    /// Keep the last this many samples.
    pub depth: usize,
    /// Whether late joiners get past samples.
    pub transient_local: bool,
}

impl Qos {
    /// ROS 2's sensor-data profile (`rmw_qos_profile_sensor_data`): best effort, keep last 5,
    /// volatile. A best-effort subscription matches both best-effort and reliable publishers.
    pub const SENSOR_DATA: Qos = Qos {
        reliability: Reliability::BestEffort,
        depth: 5,
        transient_local: false,
    };

    /// The same but reliable (ROS 2's default profile, with keep last 5): a reliable
    /// publisher matches both reliable and best-effort subscriptions.
    pub const RELIABLE: Qos = Qos {
        reliability: Reliability::Reliable,
        ..Qos::SENSOR_DATA
    };

    /// As a `ros2-client` profile.
    pub fn profile(&self) -> QosProfile {
        let p = QosProfile::subscription_default()
            .history(History::KeepLast {
                depth: self.depth.max(1),
            })
            .durability(if self.transient_local {
                Durability::TransientLocal
            } else {
                Durability::Volatile
            });
        match self.reliability {
            Reliability::BestEffort => p.reliability_best_effort(),
            // Never hold the detection loop long for a slow reader.
            Reliability::Reliable => {
                p.reliability_reliable(WhenFull::Wait(Duration::from_millis(20)))
            }
        }
    }
}

/// Topic names (absolute, or relative to the node's namespace).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Topics {
    /// `sensor_msgs/Image`: colour.
    pub color: String,
    /// `sensor_msgs/Image`: depth aligned to the colour image.
    pub depth: String,
    /// `sensor_msgs/CameraInfo` of the colour image.
    pub camera_info: String,
    /// `vision_msgs/Detection2DArray` out.
    pub detections_2d: String,
    /// `vision_msgs/Detection3DArray` out.
    pub detections_3d: String,
    /// `sensor_msgs/Image` out: the overlay (when enabled).
    pub overlay: String,
    /// `visualization_msgs/MarkerArray` out: the 3D boxes as RViz markers (when enabled).
    pub markers: String,
}

impl Default for Topics {
    /// The RealSense driver's names for colour and aligned depth; outputs under `depthprior/`.
    fn default() -> Self {
        Topics {
            color: "/camera/color/image_raw".into(),
            depth: "/camera/aligned_depth_to_color/image_raw".into(),
            camera_info: "/camera/color/camera_info".into(),
            detections_2d: "/depthprior/detections_2d".into(),
            detections_3d: "/depthprior/detections_3d".into(),
            overlay: "/depthprior/overlay".into(),
            markers: "/depthprior/markers".into(),
        }
    }
}

/// Everything the node needs to know.
#[derive(Clone, Debug, PartialEq)]
pub struct NodeConfig {
    /// Node name.
    pub name: String,
    /// Node namespace (`/` = none).
    pub namespace: String,
    /// DDS domain (`ROS_DOMAIN_ID`).
    pub domain_id: u16,
    /// Topic names.
    pub topics: Topics,
    /// QoS of the three subscriptions.
    pub input_qos: Qos,
    /// QoS of the publications.
    pub output_qos: Qos,
    /// Colour, depth and camera info match when their stamps lie within this.
    pub slop: Duration,
    /// Publish the overlay image.
    pub overlay: bool,
    /// Publish the 3D boxes as a `MarkerArray`.
    pub markers: bool,
    /// Track the objects across frames, and give each detection its track's id
    /// (`Detection2D.id`, `Detection3D.id`); `None` = ids are indices in the array.
    pub track: Option<TrackParams>,
    /// Largest accepted image, pixels.
    pub max_pixels: u64,
    /// Metres per step of a `16UC1` depth image ([`convert::MILLIMETRE`] by default).
    pub depth_unit_m: f32,
    /// Detection settings (the defaults are [`DetectParams::default`]).
    pub params: DetectParams,
}

impl Default for NodeConfig {
    fn default() -> Self {
        NodeConfig {
            name: "depthprior".into(),
            namespace: "/".into(),
            domain_id: 0,
            topics: Topics::default(),
            input_qos: Qos::SENSOR_DATA,
            output_qos: Qos::RELIABLE,
            slop: Duration::from_millis(20),
            overlay: false,
            markers: false,
            track: Some(TrackParams::default()),
            max_pixels: 4 * 1024 * 1024,
            depth_unit_m: convert::MILLIMETRE,
            params: DetectParams::default(),
        }
    }
}

/// Why a frame produced no output.
#[derive(Debug, thiserror::Error)]
pub enum FrameError {
    /// The messages could not become a frame.
    #[error(transparent)]
    Convert(#[from] ConvertError),
    /// The detector failed.
    #[error("detection failed: {0}")]
    Detect(#[from] DetectError),
}

/// What one frame produced.
#[derive(Clone, Debug)]
pub struct FrameOutput {
    /// The 2D detections, stamped with the colour image's header.
    pub detections_2d: Detection2DArray,
    /// The detections with a 3D position.
    pub detections_3d: Detection3DArray,
    /// The overlay, when asked for.
    pub overlay: Option<Image>,
    /// The 3D boxes as markers, when asked for.
    pub markers: Option<MarkerArray>,
    /// Stage times of the detection.
    pub timing: StageTiming,
    /// Conversion time, milliseconds.
    pub convert_ms: f64,
}

/// What [`process_frame`] makes of a frame besides the detections.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FrameOptions {
    /// How the input messages are read.
    pub read: ReadOptions,
    /// Draw the overlay image.
    pub overlay: bool,
    /// Make the marker array.
    pub markers: bool,
}

/// One matched frame through conversion and detection into the output messages: the pure
/// part of the node (no network), run on the pool. With a `tracker`, each detection's id is
/// its track's (the tracker moves on to this frame); without, its index in the array.
pub fn process_frame(
    registry: &Registry,
    detector: &DetectFn,
    frame: &MatchedFrame,
    params: &DetectParams,
    opts: &FrameOptions,
    tracker: Option<&mut Tracker>,
) -> Result<FrameOutput, FrameError> {
    let (read, overlay) = (&opts.read, opts.overlay);
    let t = Instant::now();
    let conv = convert::frame_in(&frame.color, Some(&frame.depth), Some(&frame.info), read)?;
    let convert_ms = t.elapsed().as_secs_f64() * 1e3;
    let mut out = detector(registry, &[], &conv.frame, params)?;
    out.detections.sort_by(|a, b| b.score.total_cmp(&a.score));
    let header = &frame.color.header;
    let segments = out.scene.as_ref().map_or(&[][..], |g| &g.segments[..]);
    let ids: Vec<String> = match tracker {
        Some(t) => t
            .update(&out.detections)
            .iter()
            .map(u64::to_string)
            .collect(),
        None => convert::index_ids(out.detections.len()),
    };
    let cam = &conv.frame.camera;
    Ok(FrameOutput {
        detections_2d: convert::detection_2d_array_with_ids(header, &out.detections, &ids),
        detections_3d: convert::detection_3d_array_with_ids(header, &out.detections, cam, &ids),
        markers: opts
            .markers
            .then(|| convert::marker_array(header, &out.detections, &ids)),
        overlay: overlay.then(|| {
            convert::overlay_message(
                header,
                &conv.rgb,
                segments,
                &out.detections,
                &conv.frame.camera,
            )
        }),
        timing: out.timing,
        convert_ms,
    })
}

/// Counters of a running node.
#[derive(Debug, Default)]
pub struct NodeStats {
    /// Frames matched (colour + depth + info).
    pub matched: AtomicU64,
    /// Frames dropped: replaced in the slot while a detection ran.
    pub dropped: AtomicU64,
    /// Messages never matched (replaced by a newer one of their stream).
    pub unmatched: AtomicU64,
    /// Frames detected and published.
    pub published: AtomicU64,
    /// Frames that failed (bad message, detector error, panic).
    pub failed: AtomicU64,
}

/// A topic name as `ros2-client` wants it: absolute as given, or relative to `namespace`.
fn topic_name(namespace: &str, topic: &str) -> Result<Name, String> {
    let full = if topic.starts_with('/') {
        topic.to_string()
    } else if namespace == "/" || namespace.is_empty() {
        format!("/{topic}")
    } else {
        format!("{}/{topic}", namespace.trim_end_matches('/'))
    };
    Name::parse(&full).map_err(|e| format!("bad topic name {topic:?}: {e:?}"))
}

fn type_name<M: RosMessage>() -> MessageTypeName {
    MessageTypeName::new(M::PACKAGE, M::NAME)
}

/// Log at most the first 10 occurrences, then every 100th: a misconfigured input fails on
/// every frame.
fn worth_logging(n: u64) -> bool {
    n <= 10 || n.is_multiple_of(100)
}

/// Feed one subscription's messages to `f` until the stream ends.
async fn pump<M, F>(sub: Subscription<M>, what: &'static str, f: F)
where
    M: serde::de::DeserializeOwned + 'static,
    F: Fn(M),
{
    let mut stream = pin!(sub.async_stream());
    let mut errors = 0u64;
    while let Some(r) = stream.next().await {
        match r {
            Ok((m, _info)) => f(m),
            Err(e) => {
                errors += 1;
                if worth_logging(errors) {
                    tracing::warn!(topic = what, error = ?e, errors, "cannot read a message");
                }
            }
        }
    }
}

/// A running node's handle: its counters.
#[derive(Clone, Debug)]
pub struct NodeHandle {
    /// Counters.
    pub stats: Arc<NodeStats>,
}

/// Run the node until `shutdown` resolves: create the DDS participant, subscriptions and
/// publishers, and detect on every matched frame that the detector can keep up with (see
/// the module documentation). `started` is called once the topics exist.
pub async fn run<F, S>(
    engine: Arc<Engine>,
    cfg: NodeConfig,
    shutdown: F,
    started: S,
) -> Result<(), String>
where
    F: Future<Output = ()>,
    S: FnOnce(NodeHandle),
{
    let ctx = Context::with_options(ContextOptions::new().domain_id(cfg.domain_id))
        .map_err(|e| format!("cannot start DDS (domain {}): {e:?}", cfg.domain_id))?;
    let node_name = NodeName::new(&cfg.namespace, &cfg.name)
        .map_err(|e| format!("bad node name {:?} / {:?}: {e:?}", cfg.namespace, cfg.name))?;
    let mut node = ctx
        .new_node(
            node_name,
            // No parameter services: ros2-client serves them only in the "enhanced" request
            // mapping (Fast DDS's), so a Cyclone DDS client's `ListParameters` request failed
            // to deserialise and `ros2 param list` waited forever (issue 28). Without them,
            // `ros2 param` finds no service and says so. The node is configured by flags.
            NodeOptions::new()
                .enable_rosout(false)
                .start_parameter_services(false),
        )
        .map_err(|e| format!("cannot create the node: {e:?}"))?;
    let ns = cfg.namespace.as_str();
    let t = &cfg.topics;
    let (iq, oq) = (cfg.input_qos.profile(), cfg.output_qos.profile());
    macro_rules! topic {
        ($name:expr, $ty:ty, $qos:expr) => {
            node.create_topic(&topic_name(ns, $name)?, type_name::<$ty>(), &$qos)
                .map_err(|e| format!("cannot create topic {}: {e:?}", $name))?
        };
    }
    let color_t = topic!(&t.color, Image, iq);
    let depth_t = topic!(&t.depth, Image, iq);
    let info_t = topic!(&t.camera_info, CameraInfo, iq);
    let color_s: Subscription<Image> = node
        .create_subscription(&color_t, Some(iq.clone()))
        .map_err(|e| format!("cannot subscribe to {}: {e:?}", t.color))?;
    let depth_s: Subscription<Image> = node
        .create_subscription(&depth_t, Some(iq.clone()))
        .map_err(|e| format!("cannot subscribe to {}: {e:?}", t.depth))?;
    let info_s: Subscription<CameraInfo> = node
        .create_subscription(&info_t, Some(iq.clone()))
        .map_err(|e| format!("cannot subscribe to {}: {e:?}", t.camera_info))?;
    // A publisher on an output topic; the optional outputs get one only when asked for.
    macro_rules! publisher {
        ($name:expr, $ty:ty) => {{
            let topic = topic!($name, $ty, oq);
            node.create_publisher::<$ty>(&topic, Some(oq.clone()))
                .map_err(|e| format!("cannot publish {}: {e:?}", $name))?
        }};
    }
    let d2_p: Publisher<Detection2DArray> = publisher!(&t.detections_2d, Detection2DArray);
    let d3_p: Publisher<Detection3DArray> = publisher!(&t.detections_3d, Detection3DArray);
    let overlay_p: Option<Publisher<Image>> = if cfg.overlay {
        Some(publisher!(&t.overlay, Image))
    } else {
        None
    };
    let markers_p: Option<Publisher<MarkerArray>> = if cfg.markers {
        Some(publisher!(&t.markers, MarkerArray))
    } else {
        None
    };
    // The tracker moves on frame by frame; one detection runs at a time, so the lock is
    // never contended (it is a Mutex only to cross into the pool's closure).
    let tracker = cfg.track.map(|p| Arc::new(Mutex::new(Tracker::new(p))));
    let spinner = node
        .spinner()
        .map_err(|e| format!("cannot start the node's spinner: {e:?}"))?;
    let mut spin = tokio::spawn(spinner.spin());

    let stats = Arc::new(NodeStats::default());
    let matcher = Arc::new(Mutex::new(FrameMatcher::new(cfg.slop)));
    let slot: Arc<LatestSlot<MatchedFrame>> = Arc::new(LatestSlot::new());
    let offer = {
        let (stats, slot) = (stats.clone(), slot.clone());
        move |m: Option<MatchedFrame>, unmatched: u64| {
            stats.unmatched.store(unmatched, Ordering::Relaxed);
            let Some(m) = m else { return };
            stats.matched.fetch_add(1, Ordering::Relaxed);
            let stamp = m.stamp();
            if slot.put(m) {
                let dropped = stats.dropped.fetch_add(1, Ordering::Relaxed) + 1;
                tracing::debug!(
                    sec = stamp.sec,
                    nanosec = stamp.nanosec,
                    dropped,
                    "frame dropped: a newer frame replaced it while a detection ran"
                );
            }
        }
    };
    macro_rules! feed {
        ($sub:expr, $what:expr, $push:ident) => {{
            let (matcher, offer) = (matcher.clone(), offer.clone());
            tokio::spawn(async move {
                pump($sub, $what, move |m| {
                    let mut g = matcher.lock().unwrap_or_else(|e| e.into_inner());
                    let r = g.$push(m);
                    let unmatched = g.stats().unmatched;
                    drop(g);
                    offer(r, unmatched);
                })
                .await
            })
        }};
    }
    let feeds = [
        feed!(color_s, "color", push_color),
        feed!(depth_s, "depth", push_depth),
        feed!(info_s, "camera_info", push_info),
    ];
    tracing::info!(
        node = %format!("{}/{}", cfg.namespace.trim_end_matches('/'), cfg.name),
        domain = cfg.domain_id,
        color = %t.color, depth = %t.depth, camera_info = %t.camera_info,
        detections_2d = %t.detections_2d, detections_3d = %t.detections_3d,
        overlay = %if cfg.overlay { t.overlay.as_str() } else { "(off)" },
        markers = %if cfg.markers { t.markers.as_str() } else { "(off)" },
        tracking = cfg.track.is_some(),
        input_qos = ?cfg.input_qos, output_qos = ?cfg.output_qos,
        slop_ms = cfg.slop.as_secs_f64() * 1e3,
        "ros2 node up"
    );
    started(NodeHandle {
        stats: stats.clone(),
    });

    let mut shutdown = pin!(shutdown);
    loop {
        let frame = tokio::select! {
            f = slot.next() => f,
            _ = &mut shutdown => break,
        };
        let stamp = frame.stamp();
        let registry = engine.registry();
        let detector = engine.detector();
        let params = cfg.params.clone();
        let opts = FrameOptions {
            read: ReadOptions {
                max_pixels: cfg.max_pixels,
                depth_unit_m: cfg.depth_unit_m,
            },
            overlay: cfg.overlay,
            markers: cfg.markers,
        };
        let tracker = tracker.clone();
        let t0 = Instant::now();
        let r = engine
            .pool()
            .run(None, move |_| {
                let mut guard = tracker
                    .as_ref()
                    .map(|t| t.lock().unwrap_or_else(|e| e.into_inner()));
                process_frame(
                    &registry,
                    &detector,
                    &frame,
                    &params,
                    &opts,
                    guard.as_deref_mut(),
                )
            })
            .await;
        let out = match r {
            Ok(Ok(out)) => out,
            Ok(Err(e)) => {
                let n = stats.failed.fetch_add(1, Ordering::Relaxed) + 1;
                if worth_logging(n) {
                    tracing::warn!(sec = stamp.sec, nanosec = stamp.nanosec, error = %e, failed = n, "frame skipped");
                }
                continue;
            }
            Err(e) => {
                let n = stats.failed.fetch_add(1, Ordering::Relaxed) + 1;
                tracing::error!(sec = stamp.sec, nanosec = stamp.nanosec, error = %e, failed = n, "detection job failed");
                continue;
            }
        };
        let n2 = out.detections_2d.detections.len();
        let n3 = out.detections_3d.detections.len();
        let best = out
            .detections_2d
            .detections
            .first()
            .and_then(|d| d.results.first())
            .map(|h| format!("{} {:.3}", h.hypothesis.class_id, h.hypothesis.score))
            .unwrap_or_default();
        // A failed publication is logged, and the other topics still get theirs.
        macro_rules! publish {
            ($p:expr, $msg:expr, $topic:expr) => {
                if let Err(e) = $p.async_publish($msg).await {
                    tracing::warn!(error = ?e, topic = %$topic, "publish failed");
                }
            };
        }
        publish!(d2_p, out.detections_2d, t.detections_2d);
        publish!(d3_p, out.detections_3d, t.detections_3d);
        if let (Some(p), Some(img)) = (&overlay_p, out.overlay) {
            publish!(p, img, t.overlay);
        }
        if let (Some(p), Some(m)) = (&markers_p, out.markers) {
            publish!(p, m, t.markers);
        }
        let published = stats.published.fetch_add(1, Ordering::Relaxed) + 1;
        let tm = out.timing;
        tracing::info!(
            sec = stamp.sec,
            nanosec = stamp.nanosec,
            detections = n2,
            with_3d = n3,
            best = %best,
            convert_ms = out.convert_ms,
            detect_ms = tm.features_ms + tm.scene_ms + tm.search_ms + tm.nms_ms,
            total_ms = t0.elapsed().as_secs_f64() * 1e3,
            published,
            matched = stats.matched.load(Ordering::Relaxed),
            dropped = stats.dropped.load(Ordering::Relaxed),
            unmatched = stats.unmatched.load(Ordering::Relaxed),
            "frame detected"
        );
    }
    // Tear down in order, entities before their participant: the aborted tasks own the
    // subscriptions and the spinner, and are dropped only when awaited. Left to the
    // runtime's shutdown, they were dropped after the DDS participant, and RustDDS logged an
    // ERROR line for every reader and writer ("Cannot remove Reader ...: Disconnected").
    for f in feeds {
        f.abort();
        let _ = f.await;
    }
    drop((d2_p, d3_p, overlay_p, markers_p));
    // Dropping the node tells its spinner to stop; wait for it (bounded) before the
    // participant goes.
    drop(node);
    if tokio::time::timeout(Duration::from_secs(2), &mut spin)
        .await
        .is_err()
    {
        spin.abort();
    }
    drop(ctx);
    tracing::info!(
        published = stats.published.load(Ordering::Relaxed),
        dropped = stats.dropped.load(Ordering::Relaxed),
        failed = stats.failed.load(Ordering::Relaxed),
        "ros2 node stopped"
    );
    Ok(())
}
