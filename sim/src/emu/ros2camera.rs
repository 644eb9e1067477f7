//! The car's camera as a ROS 2 camera driver would publish it: the frames of
//! a [`CameraFeed`] as `sensor_msgs/CompressedImage` (JPEG), best effort, on
//! a DDS participant of its own (a camera driver is a node of its own).
//!
//! ```text
//!  CameraFeed thread ── put (one slot: a frame not yet published is replaced) ──►
//!  ros2-camera-emu thread ── publish ──► /camera/image_raw/compressed
//! ```

use super::camera::{CameraFeed, CameraFrame, CameraStats};
use super::{Worker, lock};
use crate::camera::CameraParams;
use crate::car::CarProbe;
use crate::scene::Scene;
use drivers::ros2::link::{Delivery, Ros2Error, context, node, publisher, qos};
use drivers::ros2::msgs::{Bytes, CompressedImage, Header, Time};
use std::net::IpAddr;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc;
use std::sync::{Arc, Condvar, Mutex};
use std::time::Duration;

/// Where the emulated camera publishes.
#[derive(Clone, Debug, PartialEq)]
pub struct Ros2CameraConfig {
    /// DDS domain.
    pub domain_id: u16,
    /// Local addresses DDS may use (empty: every interface).
    pub interfaces: Vec<IpAddr>,
    /// The CompressedImage topic.
    pub topic: String,
    /// The frames' `frame_id`.
    pub frame_id: String,
}

impl Default for Ros2CameraConfig {
    /// Loopback only, domain 0, image_transport's compressed topic.
    fn default() -> Self {
        Self {
            domain_id: 0,
            interfaces: vec![IpAddr::from([127, 0, 0, 1])],
            topic: "/camera/image_raw/compressed".into(),
            frame_id: "camera_optical_frame".into(),
        }
    }
}

/// What the emulated camera did.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Ros2CameraStats {
    /// The feed's counters.
    pub feed: CameraStats,
    /// Frames published.
    pub published: u64,
    /// Frames replaced by a newer one before they were published.
    pub replaced: u64,
    /// Publishes DDS refused.
    pub errors: u64,
}

#[derive(Default)]
struct Counters {
    published: AtomicU64,
    replaced: AtomicU64,
    errors: AtomicU64,
}

/// A running ROS 2 camera; stopping (or dropping) it leaves the graph.
pub struct Ros2CameraEmu {
    feed: Option<CameraFeed>,
    worker: Worker,
    counters: Arc<Counters>,
}

impl Ros2CameraEmu {
    /// Join the graph, then capture at `fps` from `probe`'s pose and publish each frame.
    pub fn spawn(
        params: CameraParams,
        fps: f64,
        scene: &Scene,
        probe: CarProbe,
        config: Ros2CameraConfig,
    ) -> Result<Self, Ros2Error> {
        let counters = Arc::new(Counters::default());
        let slot: Arc<(Mutex<Option<CameraFrame>>, Condvar)> = Arc::default();
        let waiting = Arc::clone(&slot);
        let (ready_tx, ready_rx) = mpsc::channel();
        let c = Arc::clone(&counters);
        let worker = Worker::spawn("ros2-camera-emu", move |stop: &AtomicBool| {
            // DDS entities are made on the thread that uses them.
            let made = context(config.domain_id, &config.interfaces).and_then(|ctx| {
                let mut n = node(&ctx, "sim_camera")?;
                let p = publisher::<CompressedImage>(
                    &mut n,
                    &config.topic,
                    ("sensor_msgs", "CompressedImage"),
                    qos(Delivery::BestEffort, 1, false),
                )?;
                Ok((ctx, n, p))
            });
            let (_ctx, _node, images) = match made {
                Ok(m) => {
                    let _ = ready_tx.send(Ok(()));
                    m
                }
                Err(e) => {
                    let _ = ready_tx.send(Err(e));
                    return;
                }
            };
            while !stop.load(Ordering::Relaxed) {
                let (m, ready) = &*waiting;
                let taken = ready
                    .wait_timeout_while(lock(m), Duration::from_millis(50), |f| f.is_none())
                    .map(|(mut g, _)| g.take())
                    .unwrap_or_else(|p| p.into_inner().0.take());
                let Some(f) = taken else { continue };
                let msg = CompressedImage {
                    header: Header {
                        stamp: Time::from_nanos(f.capture_unix_ns),
                        frame_id: config.frame_id.clone(),
                    },
                    format: "jpeg".into(),
                    data: Bytes(f.jpeg),
                };
                match images.publish(msg) {
                    Ok(()) => c.published.fetch_add(1, Ordering::Relaxed),
                    Err(_) => c.errors.fetch_add(1, Ordering::Relaxed),
                };
            }
        })?;
        match ready_rx.recv() {
            Ok(Ok(())) => {}
            Ok(Err(e)) => return Err(e),
            Err(_) => {
                return Err(Ros2Error::Dds(
                    "the ROS 2 camera died while starting".into(),
                ));
            }
        }
        let c = Arc::clone(&counters);
        let feed = CameraFeed::spawn(
            params,
            fps,
            scene,
            probe,
            // At most one frame waits for the publisher: a newer one replaces it.
            Box::new(move |f| {
                let (m, ready) = &*slot;
                if lock(m).replace(f).is_some() {
                    c.replaced.fetch_add(1, Ordering::Relaxed);
                }
                ready.notify_one();
            }),
        )?;
        Ok(Self {
            feed: Some(feed),
            worker,
            counters,
        })
    }

    /// Counters now.
    pub fn stats(&self) -> Ros2CameraStats {
        let c = &self.counters;
        Ros2CameraStats {
            feed: self
                .feed
                .as_ref()
                .map(CameraFeed::stats)
                .unwrap_or_default(),
            published: c.published.load(Ordering::Relaxed),
            replaced: c.replaced.load(Ordering::Relaxed),
            errors: c.errors.load(Ordering::Relaxed),
        }
    }

    /// Stop capturing and leave the graph.
    pub fn stop(mut self) {
        if let Some(f) = self.feed.take() {
            f.stop();
        }
        self.worker.stop();
    }
}
