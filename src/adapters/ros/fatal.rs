//! Panics that must not go unseen: a hook records the first panic of any thread (a DDS task, the
//! main loop) so that the node's and the bridge's loops stop the arm, publish an error status
//! and exit non-zero instead of running on without a dead thread's work.

use std::sync::{Mutex, Once};

use ros2_client::{Node, Subscription};
use tracing::warn;

use super::dds::{create_topic, for_each_message, sensor_qos, DdsError, DdsTask};
use crate::msgs::Empty;

static INSTALL: Once = Once::new();
static FIRST_PANIC: Mutex<Option<String>> = Mutex::new(None);

/// Installs the hook once per process. It prints the panic (with a backtrace when
/// `RUST_BACKTRACE` is set, resolved before stderr is locked, so that the loop that stops the
/// arm and exits is not held up by the printing) and records it.
pub fn install_panic_hook() {
    INSTALL.call_once(|| {
        std::panic::set_hook(Box::new(move |info| {
            let thread = std::thread::current().name().unwrap_or("unnamed").to_string();
            let what = info
                .payload()
                .downcast_ref::<&str>()
                .map(|s| s.to_string())
                .or_else(|| info.payload().downcast_ref::<String>().cloned())
                .unwrap_or_else(|| "(no message)".into());
            let at = info.location().map(|l| format!(" at {}:{}", l.file(), l.line()));
            let message = format!("thread '{thread}' panicked{}: {what}", at.unwrap_or_default());
            FIRST_PANIC.lock().unwrap_or_else(|e| e.into_inner()).get_or_insert(message.clone());
            tracing::error!("{message}");
            let backtrace = if std::env::var_os("RUST_BACKTRACE").is_some_and(|v| v != "0") {
                format!("\n{}", std::backtrace::Backtrace::force_capture())
            } else {
                String::new()
            };
            if !backtrace.is_empty() {
                eprintln!("{message}{backtrace}");
            }
        }));
    });
}

/// How long a process lingers after its last messages (the panic's status, the stop) before it
/// exits, so that DDS sends them: well inside the second in which a panic must end the process.
pub const LINGER: std::time::Duration = std::time::Duration::from_millis(200);

/// The first panic seen since the hook was installed.
pub fn panic_message() -> Option<String> {
    FIRST_PANIC.lock().unwrap_or_else(|e| e.into_inner()).clone()
}

/// Fault injection for the test suite: with `PDFACTOR_INJECT_PANIC_TOPIC=<topic>` in the
/// environment, the process subscribes to that std_msgs/Empty topic and its DDS task panics on
/// the first message (how the ROS tests show that a dead DDS task stops the arm and ends the
/// process). Without the variable, nothing is created.
pub struct InjectedPanic(Subscription<Empty>);

impl InjectedPanic {
    pub fn from_env(node: &mut Node) -> Result<Option<Self>, DdsError> {
        let Ok(topic) = std::env::var("PDFACTOR_INJECT_PANIC_TOPIC") else { return Ok(None) };
        warn!("fault injection: a message on {topic} makes a DDS task panic");
        // Best effort: the message arrives as soon as the publisher has matched (reliable
        // delivery of a first sample can wait for a heartbeat, seconds).
        let t = create_topic::<Empty>(node, &topic, &sensor_qos())?;
        let sub = node
            .create_subscription::<Empty>(&t, Some(sensor_qos()))
            .map_err(|e| DdsError::create("the fault injection subscription", e))?;
        Ok(Some(Self(sub)))
    }

    /// The DDS task that panics on the first message.
    pub fn task(self) -> DdsTask {
        for_each_message("inject_panic", self.0, |_: Empty| {
            panic!("injected through PDFACTOR_INJECT_PANIC_TOPIC")
        })
    }
}
