//! A stand-in RGB-D camera for trying `depthprior ros2` without a camera or a ROS install:
//! publishes the README's synthetic frame (`synth --seed 13`) as `sensor_msgs/Image` rgb8,
//! aligned depth 16UC1 (mm) and `CameraInfo` on the node's default topics, and prints every
//! `vision_msgs/Detection2DArray` that comes back.
//!
//! ```sh
//! cargo run --release --features ros2 --example ros2_synth_camera -- [FRAMES] [RATE_HZ]
//! ```
//!
//! `ROS_DOMAIN_ID` picks the DDS domain (default 0), as for the node.

use std::time::Duration;

use depthprior::ros2::convert;
use depthprior::ros2::msg::{CameraInfo, Detection2DArray, Header, Image, Time};
use depthprior::ros2::{Qos, Topics};
use depthprior::synth::{generate, SynthConfig};
use futures_util::StreamExt;
use ros2_client::dds::{Context, ContextOptions, Publisher, Subscription};
use ros2_client::{MessageTypeName, Name, NodeName, NodeOptions};

fn main() -> Result<(), String> {
    let mut args = std::env::args().skip(1);
    let frames: u32 = args
        .next()
        .map_or(Ok(10), |s| s.parse())
        .map_err(|e| format!("FRAMES: {e}"))?;
    let rate: f64 = args
        .next()
        .map_or(Ok(2.0), |s| s.parse())
        .map_err(|e| format!("RATE_HZ: {e}"))?;
    let domain: u16 = std::env::var("ROS_DOMAIN_ID")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(0);
    let cfg = SynthConfig {
        seed: 13,
        ..SynthConfig::default()
    };
    let scene = generate(&cfg, 1).remove(0);
    let topics = Topics::default();
    let rt = tokio::runtime::Runtime::new().map_err(|e| e.to_string())?;
    rt.block_on(async move {
        let ctx = Context::with_options(ContextOptions::new().domain_id(domain))
            .map_err(|e| format!("{e:?}"))?;
        let mut node = ctx
            .new_node(
                NodeName::new("/", "synth_camera").map_err(|e| format!("{e:?}"))?,
                NodeOptions::new(),
            )
            .map_err(|e| format!("{e:?}"))?;
        let qos = Qos::RELIABLE.profile();
        let topic = |name: &str, pkg: &str, ty: &str| {
            node.create_topic(
                &Name::parse(name).map_err(|e| format!("{e:?}"))?,
                MessageTypeName::new(pkg, ty),
                &qos,
            )
            .map_err(|e| format!("{e:?}"))
        };
        let ct = topic(&topics.color, "sensor_msgs", "Image")?;
        let dt = topic(&topics.depth, "sensor_msgs", "Image")?;
        let it = topic(&topics.camera_info, "sensor_msgs", "CameraInfo")?;
        let d2t = topic(&topics.detections_2d, "vision_msgs", "Detection2DArray")?;
        let color_p: Publisher<Image> = node
            .create_publisher(&ct, None)
            .map_err(|e| format!("{e:?}"))?;
        let depth_p: Publisher<Image> = node
            .create_publisher(&dt, None)
            .map_err(|e| format!("{e:?}"))?;
        let info_p: Publisher<CameraInfo> = node
            .create_publisher(&it, None)
            .map_err(|e| format!("{e:?}"))?;
        let det_s: Subscription<Detection2DArray> = node
            .create_subscription(&d2t, None)
            .map_err(|e| format!("{e:?}"))?;
        tokio::spawn(node.spinner().map_err(|e| format!("{e:?}"))?.spin());
        tokio::spawn(async move {
            let mut s = Box::pin(det_s.async_stream());
            while let Some(Ok((m, _))) = s.next().await {
                let best = m.detections.first().map(|d| {
                    let (h, b) = (&d.results[0].hypothesis, &d.bbox);
                    format!(
                        "{} {:.3} at x {:.0}-{:.0}, y {:.0}-{:.0}",
                        h.class_id,
                        h.score,
                        b.center.position.x - b.size_x / 2.0,
                        b.center.position.x + b.size_x / 2.0,
                        b.center.position.y - b.size_y / 2.0,
                        b.center.position.y + b.size_y / 2.0
                    )
                });
                println!(
                    "detections for stamp {}.{:09}: {} (best: {})",
                    m.header.stamp.sec,
                    m.header.stamp.nanosec,
                    m.detections.len(),
                    best.unwrap_or_else(|| "none".into())
                );
            }
        });
        let period = Duration::from_secs_f64(1.0 / rate.max(0.01));
        for _ in 0..frames {
            let header = Header {
                stamp: Time::now(),
                frame_id: "camera_color_optical_frame".into(),
            };
            let w = scene.rgb.width();
            let h = scene.rgb.height();
            color_p
                .async_publish(convert::rgb_message(&header, &scene.rgb))
                .await
                .map_err(|e| format!("{e:?}"))?;
            depth_p
                .async_publish(convert::depth_16uc1_message(&header, &scene.depth))
                .await
                .map_err(|e| format!("{e:?}"))?;
            info_p
                .async_publish(convert::camera_info_message(&header, &cfg.camera, w, h))
                .await
                .map_err(|e| format!("{e:?}"))?;
            println!(
                "published frame {}.{:09} ({w}x{h} rgb8 + 16UC1 + camera info)",
                header.stamp.sec, header.stamp.nanosec
            );
            tokio::time::sleep(period).await;
        }
        // Give the last detections time to come back.
        tokio::time::sleep(Duration::from_secs(3)).await;
        Ok(())
    })
}
