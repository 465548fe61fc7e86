//! `pdfactor play`: publishes a bag's topics onto ROS 2 at the recorded rate (× `rate`), so a
//! running node can be exercised without the `ros2 bag` CLI.
//!
//! Payloads are passed through as recorded (no decoding): the CDR body after the 4-byte
//! encapsulation header is handed to DDS byte for byte ([`RawCdr`]), so any message type works;
//! the DDS type name is derived from the bag's type (`pkg/msg/Type`). Every topic is published
//! reliable, keep-last 10 (a reliable publisher also feeds best-effort subscribers such as the
//! node's cloud input). Only little-endian payloads (what every ROS 2 recorder writes) are
//! supported; others stop the playback with an error naming the topic and offset.

use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use ros2_client::qos::{Durability, History, Reliability, WhenFull};
use ros2_client::{MessageTypeName, Node, NodeOptions, Publisher, QosProfile};
use serde::ser::{Serialize, SerializeTuple, Serializer};
use thiserror::Error;
use tracing::{info, warn};

use super::dds::{
    context_from_env, create_topic, new_node, spawn_dds_thread, topic_name, DdsError,
};
use crate::adapters::bag::{Bag, BagError};
use crate::msgs::tf::{Clock, TOPIC_TF_STATIC};
use crate::msgs::Time;

#[derive(Debug, Error)]
pub enum PlayError {
    #[error(transparent)]
    Bag(#[from] BagError),
    #[error(transparent)]
    Dds(#[from] DdsError),
    #[error("topic '{topic}': {reason}")]
    Topic { topic: String, reason: String },
    #[error("--clock must be a rate in 0.1 ..= 1000 Hz, not {0}")]
    ClockRate(f64),
    #[error("--rate must be a positive number, not {0}")]
    Rate(f64),
    #[error("--wait-s must be a number of seconds in 0..=86400, not {0}")]
    Wait(f64),
    #[error("a message {0:.0} s into the bag cannot be scheduled at this rate")]
    Span(f64),
}

/// A recorded CDR body, serialised as its bytes (no length prefix, no re-encoding): CDR
/// alignment is relative to the start of the body, which DDS reproduces after its own
/// little-endian encapsulation header.
pub struct RawCdr(pub Vec<u8>);

impl std::fmt::Debug for RawCdr {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "RawCdr({} bytes)", self.0.len())
    }
}

impl Serialize for RawCdr {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        let mut t = s.serialize_tuple(self.0.len())?;
        for b in &self.0 {
            t.serialize_element(b)?;
        }
        t.end()
    }
}

/// Playback settings.
#[derive(Debug, Clone)]
pub struct PlayOptions {
    /// Speed factor: 2 = twice as fast, 0.25 = four times slower.
    pub rate: f64,
    /// Start over at the end until interrupted.
    pub repeat: bool,
    /// Topics to publish (all when empty).
    pub topics: Vec<String>,
    /// Wait up to this long for every topic to have a subscriber before starting (s).
    pub wait_for_subscribers_s: f64,
    /// Publish the bag's time on `/clock` at this rate (Hz; wall clock), for nodes with
    /// `use_sim_time`; None = no clock.
    pub clock_hz: Option<f64>,
}

/// What was published.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct PlayStats {
    pub messages: u64,
    pub loops: u32,
    pub bag_seconds: f64,
    pub wall_seconds: f64,
}

/// `sensor_msgs/msg/PointCloud2` → DDS type name of `sensor_msgs`, `PointCloud2`.
fn type_name(ty: &str) -> Option<MessageTypeName> {
    let mut parts = ty.split('/');
    match (parts.next(), parts.next(), parts.next(), parts.next()) {
        (Some(pkg), Some("msg"), Some(name), None) if !pkg.is_empty() && !name.is_empty() => {
            Some(MessageTypeName::new(pkg, name))
        }
        (Some(pkg), Some(name), None, None) if !pkg.is_empty() && !name.is_empty() => {
            Some(MessageTypeName::new(pkg, name))
        }
        _ => None,
    }
}

/// Publishes the bag until its end (or forever with `repeat`) or until `shutdown`.
pub fn play(
    bag_path: &std::path::Path,
    opts: &PlayOptions,
    shutdown: &AtomicBool,
) -> Result<PlayStats, PlayError> {
    if !(opts.rate.is_finite() && opts.rate > 0.0) {
        return Err(PlayError::Rate(opts.rate));
    }
    if let Some(hz) = opts.clock_hz {
        if !(hz.is_finite() && (0.1..=1000.0).contains(&hz)) {
            return Err(PlayError::ClockRate(hz));
        }
    }
    let wait_s = opts.wait_for_subscribers_s;
    if !(wait_s.is_finite() && (0.0..=86_400.0).contains(&wait_s)) {
        return Err(PlayError::Wait(wait_s));
    }
    let bag = Bag::open(bag_path)?;
    let available: Vec<String> = bag.topics().map(|t| t.name.clone()).collect();
    let selected: Vec<String> =
        if opts.topics.is_empty() { available.clone() } else { opts.topics.clone() };
    for t in &selected {
        if !available.contains(t) {
            return Err(BagError::MissingTopic {
                path: bag.path.clone(),
                topic: t.clone(),
                available: available.clone(),
            }
            .into());
        }
    }
    let (context, _) = context_from_env()?;
    let mut node: Node =
        new_node(&context, "pdfactor_play", NodeOptions::new().enable_rosout(false))?;
    let qos = QosProfile::publisher_default()
        .reliability(Reliability::Reliable {
            when_full: WhenFull::Wait(Duration::from_millis(500)),
        })
        .history(History::KeepLast { depth: 10 });
    let mut pubs: Vec<(String, Publisher<RawCdr>)> = Vec::new();
    for t in &selected {
        let ty = bag.type_of(t).unwrap_or_default();
        let tn = type_name(ty).ok_or_else(|| PlayError::Topic {
            topic: t.clone(),
            reason: format!("cannot derive a ROS type name from '{ty}'"),
        })?;
        let topic = node
            .create_topic(&topic_name(t)?, tn, &qos)
            .map_err(|e| DdsError::create(format!("topic {t}"), e))?;
        // /tf_static as tf2_ros's static broadcaster offers it: a late subscriber still gets it.
        let qos = if t == TOPIC_TF_STATIC {
            qos.clone()
                .durability(Durability::TransientLocal)
                .history(History::KeepLast { depth: 100 })
        } else {
            qos.clone()
        };
        let p = node
            .create_publisher::<RawCdr>(&topic, Some(qos))
            .map_err(|e| DdsError::create(format!("the publisher of {t}"), e))?;
        pubs.push((t.clone(), p));
    }
    let clock = match opts.clock_hz {
        Some(hz) => {
            let t_clock = create_topic::<Clock>(&node, "/clock", &qos)?;
            let p = node
                .create_publisher::<Clock>(&t_clock, Some(qos.clone()))
                .map_err(|e| DdsError::create("the /clock publisher", e))?;
            Some((p, Duration::from_secs_f64(1.0 / hz)))
        }
        None => None,
    };
    // At most one /clock per period of wall time, as `ros2 bag play --clock` does.
    let last_clock = std::cell::Cell::new(None::<Instant>);
    let publish_clock = |bag_ns: i64| {
        if let Some((p, period)) = &clock {
            if last_clock.get().is_some_and(|t| t.elapsed() < *period) {
                return;
            }
            last_clock.set(Some(Instant::now()));
            if let Err(e) = p.publish(Clock { clock: Time::from_nanos(bag_ns) }) {
                warn!("/clock: publish failed: {e}");
            }
        }
    };
    let spinner = node.spinner().map_err(|e| DdsError::create("the spinner", e))?;
    spawn_dds_thread("pdfactor-play-dds", spinner, Vec::new)?;
    let wait_until = Instant::now() + Duration::from_secs_f64(wait_s);
    while Instant::now() < wait_until
        && !shutdown.load(Ordering::SeqCst)
        && pubs.iter().any(|(_, p)| p.get_subscription_count(&node) == 0)
    {
        std::thread::sleep(Duration::from_millis(50));
    }
    let unmatched: Vec<&str> = pubs
        .iter()
        .filter(|(_, p)| p.get_subscription_count(&node) == 0)
        .map(|(t, _)| t.as_str())
        .collect();
    if !unmatched.is_empty() {
        info!("no subscriber yet on {unmatched:?}; playing anyway");
    }
    let refs: Vec<&str> = selected.iter().map(String::as_str).collect();
    let start = Instant::now();
    let mut stats = PlayStats::default();
    loop {
        let loop_start = Instant::now();
        let mut first: Option<i64> = None;
        // With a clock the whole bag's timeline runs (every message paces it), published or not.
        let paced_by = if clock.is_some() { None } else { Some(refs.as_slice()) };
        for item in bag.stream(paced_by) {
            if shutdown.load(Ordering::SeqCst) {
                break;
            }
            let m = item?;
            let t0 = *first.get_or_insert(m.log_time_ns);
            let offset = (m.log_time_ns - t0).max(0) as f64 * 1e-9;
            stats.bag_seconds = stats.bag_seconds.max(offset);
            // A crafted bag can span centuries: a time that cannot be scheduled is an error.
            let due = Duration::try_from_secs_f64(offset / opts.rate)
                .ok()
                .and_then(|d| loop_start.checked_add(d))
                .ok_or(PlayError::Span(offset))?;
            // Sleep until it is due; with a clock, in its periods, telling the bag time.
            loop {
                let now = Instant::now();
                if due <= now || shutdown.load(Ordering::SeqCst) {
                    break;
                }
                match &clock {
                    Some((_, period)) => {
                        std::thread::sleep((*period).min(due - now));
                        let played_s = loop_start.elapsed().as_secs_f64() * opts.rate;
                        publish_clock(t0 + ((played_s * 1e9) as i64).min(m.log_time_ns - t0));
                    }
                    None => std::thread::sleep(due - now),
                }
            }
            publish_clock(m.log_time_ns);
            let Some((_, p)) = pubs.iter().find(|(t, _)| *t == m.topic) else { continue };
            if m.data.len() < 4 || m.data[0] != 0 || m.data[1] != 1 {
                return Err(PlayError::Topic {
                    topic: m.topic.clone(),
                    reason: format!("message at {} is not little-endian plain CDR", m.at),
                });
            }
            if let Err(e) = p.publish(RawCdr(m.data[4..].to_vec())) {
                warn!("{}: publish failed: {e}", m.topic);
            }
            stats.messages += 1;
        }
        stats.loops += 1;
        if !opts.repeat || shutdown.load(Ordering::SeqCst) {
            break;
        }
    }
    // Let reliable samples still in flight reach their readers before the participant goes.
    std::thread::sleep(Duration::from_millis(300));
    stats.wall_seconds = start.elapsed().as_secs_f64();
    info!(messages = stats.messages, loops = stats.loops, "playback done");
    drop(node);
    Ok(stats)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::msgs::{Header, JointState, Time};

    #[test]
    fn raw_cdr_reproduces_the_recorded_body() {
        let js = JointState {
            header: Header { stamp: Time { sec: 3, nanosec: 7 }, frame_id: "x".into() },
            name: vec!["a".into()],
            position: vec![1.5],
            velocity: vec![],
            effort: vec![],
        };
        let body = cdr_encoding::to_vec::<_, byteorder::LittleEndian>(&js).unwrap();
        let again =
            cdr_encoding::to_vec::<_, byteorder::LittleEndian>(&RawCdr(body.clone())).unwrap();
        assert_eq!(again, body);
        assert!(type_name("sensor_msgs/msg/PointCloud2").is_some());
        assert!(type_name("nonsense").is_none());
    }

    #[test]
    fn rates_and_waits_that_cannot_be_scheduled_are_refused_before_anything_starts() {
        let stop = AtomicBool::new(false);
        let opts = |rate: f64, wait: f64| PlayOptions {
            rate,
            repeat: false,
            topics: vec![],
            wait_for_subscribers_s: wait,
            clock_hz: None,
        };
        let nowhere = std::path::Path::new("/nonexistent/bag");
        for rate in [0.0, -1.0, f64::NAN, f64::INFINITY] {
            assert!(matches!(play(nowhere, &opts(rate, 1.0), &stop), Err(PlayError::Rate(_))));
        }
        for wait in [1e30, -1.0, f64::NAN] {
            let e = play(nowhere, &opts(1.0, wait), &stop).unwrap_err();
            assert!(matches!(e, PlayError::Wait(_)), "{e}");
        }
        for hz in [0.0, -5.0, f64::NAN, 1e6] {
            let e = play(nowhere, &PlayOptions { clock_hz: Some(hz), ..opts(1.0, 1.0) }, &stop);
            assert!(matches!(e, Err(PlayError::ClockRate(_))), "{hz}");
        }
    }
}
