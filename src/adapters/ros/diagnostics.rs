//! `/diagnostics` for node and bridge: the [`Diagnostics`] handle that the DDS callbacks and
//! the status publishers record into, and the DDS-thread task that publishes its report at
//! `diagnostics.rate_hz`. The task runs on the DDS thread, not in the worker or the bridge's
//! loop, so a long inference or planning does not stop the reports (it shows in their state
//! and `status_age_s` instead). What is reported and at which level is
//! [`crate::logic::diagnostics`]'s.

use std::sync::{Arc, Mutex};
use std::time::Duration;

use futures::StreamExt;
use ros2_client::{Node, Publisher};
use tracing::warn;

use super::clock::RosClock;
use super::dds::{create_topic, reliable_qos, DdsError, DdsTask};
use crate::msgs::diagnostics::DiagnosticArray;
use crate::msgs::Time;

/// The topic diagnostic_aggregator, rqt_robot_monitor and Foxglove read.
pub const TOPIC: &str = "/diagnostics";

/// The process's diagnostics state `T`, shared by the threads that record into it, with the
/// process's clock (the one every receipt time of the process uses: monotonic, or `/clock`).
pub struct Diagnostics<T> {
    inner: Arc<Mutex<T>>,
    clock: Arc<RosClock>,
}

impl<T> Clone for Diagnostics<T> {
    fn clone(&self) -> Self {
        Self { inner: self.inner.clone(), clock: self.clock.clone() }
    }
}

impl<T> Diagnostics<T> {
    pub fn new(state: T, clock: Arc<RosClock>) -> Self {
        Self { inner: Arc::new(Mutex::new(state)), clock }
    }

    /// Seconds on the process's clock.
    pub fn now_s(&self) -> f64 {
        self.clock.now_s()
    }

    /// The stamp for what is published now.
    pub fn stamp(&self) -> Time {
        self.clock.stamp()
    }

    /// Runs `f` on the state (a poisoned lock still holds plain values: it is used).
    pub fn with<R>(&self, f: impl FnOnce(&mut T) -> R) -> R {
        f(&mut self.inner.lock().unwrap_or_else(|e| e.into_inner()))
    }
}

/// The `/diagnostics` publisher (reliable, depth 10, as diagnostic_updater's).
pub fn publisher(node: &mut Node) -> Result<Publisher<DiagnosticArray>, DdsError> {
    let topic = create_topic::<DiagnosticArray>(node, TOPIC, &reliable_qos(10))?;
    node.create_publisher(&topic, Some(reliable_qos(10)))
        .map_err(|e| DdsError::create("the diagnostics publisher", e))
}

/// The DDS-thread task publishing `report(state, now_s, stamp)` every 1 / `rate_hz` seconds;
/// None when `rate_hz` is 0 (off).
pub fn task<T: 'static>(
    publisher: Publisher<DiagnosticArray>,
    rate_hz: f64,
    diagnostics: Diagnostics<T>,
    report: impl Fn(&T, f64, Time) -> DiagnosticArray + 'static,
) -> Option<DdsTask> {
    if !(rate_hz.is_finite() && rate_hz > 0.0) {
        return None;
    }
    let period = Duration::from_secs_f64(1.0 / rate_hz);
    Some(Box::pin(async move {
        let mut ticks = smol::Timer::interval(period);
        let mut failing = false;
        while ticks.next().await.is_some() {
            let now_s = diagnostics.now_s();
            let stamp = diagnostics.stamp();
            let array = diagnostics.with(|d| report(d, now_s, stamp));
            match publisher.publish(array) {
                Ok(()) => failing = false,
                // Once per run of failures: the next report says the same.
                Err(e) if !failing => {
                    warn!("diagnostics publish failed: {e}");
                    failing = true;
                }
                Err(_) => {}
            }
        }
    }))
}
