//! `pdfactor node`: DDS wiring around the episode state machine and the policy.
//!
//! Threads: one runs the ros2-client spinner and the subscription streams, which only store
//! the newest input of each kind (the cloud slot holds one cloud: no queue can grow); one
//! worker makes the decisions, runs inference and publishes. Inference never blocks DDS.
//! The decisions themselves are [`crate::logic::node::core::NodeCore`]'s, in the node's clock (seconds since
//! start); `replay` runs the same core in bag time.

use std::collections::VecDeque;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Condvar, Mutex};
use std::time::Duration as StdDuration;

use ros2_client::{Node, NodeOptions, ParameterValue, Publisher};
use thiserror::Error;
use tracing::{info, warn};

use crate::core::policy::Policy;
use crate::logic::node::params::{NodeParams, ParamValue as PV};

use super::clock::RosClock;
use super::dds::{
    context_from_env, create_topic, for_each_message, latched_qos, new_node, reliable_qos,
    sensor_qos, spawn_dds_thread, DdsError, PauseRequest, PauseServices,
};
use super::diagnostics::Diagnostics;
use super::transforms::{clock_subscription, TfSubscriptions};
use crate::core::frames::TfBuffer;
use crate::logic::diagnostics::node::{NodeDiagnostics, NodeInput};
use crate::logic::node::core::{Inputs, NodeCore, NodeCoreError, PublishError};
use crate::logic::node::inputs::JointTracker;
use crate::msgs::convert::insert_tf_message;
use crate::msgs::operator::Bool;
use crate::msgs::tf::Clock;
use crate::msgs::{
    Empty, JointState, KeyframeAction, MarkerArray, PointCloud2, PolicyStatus, PoseStamped,
    StringMsg, Time,
};
use std::panic::AssertUnwindSafe;

pub use crate::logic::node::core::State;

#[derive(Debug, Error)]
pub enum NodeError {
    #[error(transparent)]
    Dds(#[from] DdsError),
    #[error(transparent)]
    Core(#[from] NodeCoreError),
    #[error("stopped after a panic: {0}")]
    Panicked(String),
}

struct Inbox {
    /// Each camera's latest cloud and its receipt time (s on the node's clock), in the order
    /// of `topics.points`.
    clouds: Vec<Option<(Arc<PointCloud2>, f64)>>,
    cloud_clock_reset: bool,
    joints: JointTracker,
    instructions: VecDeque<(String, f64)>,
    triggers: u32,
    stop_signals: Vec<bool>,
    /// The executor's statuses (JSON) and their receipt times, in order.
    execution_statuses: VecDeque<(String, f64)>,
    changed: bool,
}

struct Shared {
    inbox: Mutex<Inbox>,
    wake: Condvar,
    /// The node's clock: every time the core sees comes from it.
    clock: Arc<RosClock>,
    /// `/tf` and `/tf_static`, filled by the DDS thread, read at each cloud's decision.
    transforms: Mutex<TfBuffer>,
}

impl Shared {
    fn now_s(&self) -> f64 {
        self.clock.now_s()
    }

    fn with<R>(&self, f: impl FnOnce(&mut Inbox) -> R) -> R {
        // A poisoned lock only means another thread panicked mid-update; the data is plain
        // values, still usable.
        let mut g = self.inbox.lock().unwrap_or_else(|e| e.into_inner());
        let r = f(&mut g);
        g.changed = true;
        drop(g);
        self.wake.notify_one();
        r
    }
}

/// Instructions kept while the worker is busy; older ones are dropped (the newest wins anyway).
const MAX_QUEUED_INSTRUCTIONS: usize = 16;

/// Executor statuses kept while the worker is busy (an inference takes tens of ms; the bridge
/// publishes a few statuses per action).
const MAX_QUEUED_STATUSES: usize = 256;

fn ros_param(v: PV) -> ParameterValue {
    match v {
        PV::Bool(b) => ParameterValue::Boolean(b),
        PV::Integer(i) => ParameterValue::Integer(i),
        PV::Double(d) => ParameterValue::Double(d),
        PV::String(s) => ParameterValue::String(s),
        PV::DoubleArray(a) => ParameterValue::DoubleArray(a),
        PV::StringArray(a) => ParameterValue::StringArray(a),
    }
}

/// Everything the worker publishes on.
struct Outputs {
    action: Publisher<KeyframeAction>,
    target_pose: Publisher<PoseStamped>,
    markers: Publisher<MarkerArray>,
    status: Publisher<PolicyStatus>,
    diagnostics: Diagnostics<NodeDiagnostics>,
}

/// Runs the node until `shutdown` becomes true.
pub fn run_node(
    params: NodeParams,
    policy: Box<dyn Policy>,
    shutdown: Arc<AtomicBool>,
) -> Result<(), NodeError> {
    super::fatal::install_panic_hook();
    let (context, domain_id) = context_from_env()?;

    let mut options = NodeOptions::new().enable_rosout(true).start_parameter_services(true);
    for (key, value) in params.values() {
        options = options.declare_parameter(key, ros_param(value));
    }
    // Parameters are read once at start; refusing changes keeps what ROS shows equal to what runs.
    // The validator also sees the declarations above, so it only starts refusing once the node exists.
    let params_frozen = Arc::new(AtomicBool::new(false));
    let frozen = params_frozen.clone();
    options = options.parameter_validator(Box::new(move |name, _| {
        if frozen.load(Ordering::SeqCst) {
            Err(format!(
                "parameter '{name}' is read-only; edit the params file and restart the node"
            ))
        } else {
            Ok(())
        }
    }));
    let mut node: Node = new_node(&context, "pdfactor", options)?;
    params_frozen.store(true, Ordering::SeqCst);

    let mut t_points = Vec::with_capacity(params.cloud_topics.len());
    for topic in &params.cloud_topics {
        t_points.push(create_topic::<PointCloud2>(&node, topic, &sensor_qos())?);
    }
    let t_instr = create_topic::<StringMsg>(&node, &params.topic_instruction, &reliable_qos(10))?;
    let t_joints = create_topic::<JointState>(&node, &params.topic_joint_states, &sensor_qos())?;
    let t_trigger = create_topic::<Empty>(&node, &params.topic_trigger, &reliable_qos(10))?;
    let t_action = create_topic::<KeyframeAction>(&node, &params.topic_action, &reliable_qos(10))?;
    let t_pose = create_topic::<PoseStamped>(&node, &params.topic_target_pose, &reliable_qos(1))?;
    let t_markers = create_topic::<MarkerArray>(&node, &params.topic_markers, &reliable_qos(1))?;
    let t_status = create_topic::<PolicyStatus>(&node, &params.topic_status, &reliable_qos(10))?;
    let t_stop = create_topic::<Bool>(&node, &params.topic_stop, &latched_qos())?;
    let sub_stop = node
        .create_subscription::<Bool>(&t_stop, Some(latched_qos()))
        .map_err(|e| DdsError::create("the stop subscription", e))?;
    let sub_execution = if params.topic_execution_status.is_empty() {
        warn!("topics.execution_status is '': the node does not wait for its actions to be executed (trigger.retry_s paces it)");
        None
    } else {
        let t =
            create_topic::<StringMsg>(&node, &params.topic_execution_status, &reliable_qos(10))?;
        Some(
            node.create_subscription::<StringMsg>(&t, Some(reliable_qos(50)))
                .map_err(|e| DdsError::create("the execution status subscription", e))?,
        )
    };
    let triggers = PauseServices::new(&mut node, "/pdfactor")?;
    let tf_subscriptions = TfSubscriptions::new(&mut node)?;
    let sub_clock = if params.use_sim_time { Some(clock_subscription(&mut node)?) } else { None };
    let clock = Arc::new(RosClock::new(params.use_sim_time));
    let node_name = node.fully_qualified_name().trim_start_matches('/').to_string();
    let diagnostics = Diagnostics::new(NodeDiagnostics::new(&node_name, &params), clock.clone());
    let pub_diagnostics = super::diagnostics::publisher(&mut node)?;
    let inject = super::fatal::InjectedPanic::from_env(&mut node)?;

    // Best effort for clouds (sensor convention; RustDDS's reliable reassembly of large
    // fragmented samples from FastDDS stalls, measured on loopback) and for joint states, which a
    // reliable publisher can still feed.
    let mut sub_points = Vec::with_capacity(t_points.len());
    for t in &t_points {
        sub_points.push(
            node.create_subscription::<PointCloud2>(t, Some(sensor_qos()))
                .map_err(|e| DdsError::create("the points subscription", e))?,
        );
    }
    let sub_instr = node
        .create_subscription::<StringMsg>(&t_instr, Some(reliable_qos(10)))
        .map_err(|e| DdsError::create("the instruction subscription", e))?;
    let sub_joints = node
        .create_subscription::<JointState>(&t_joints, Some(sensor_qos()))
        .map_err(|e| DdsError::create("the joint_states subscription", e))?;
    let sub_trigger = node
        .create_subscription::<Empty>(&t_trigger, Some(reliable_qos(10)))
        .map_err(|e| DdsError::create("the trigger subscription", e))?;
    let outputs = Outputs {
        action: node
            .create_publisher(&t_action, Some(reliable_qos(10)))
            .map_err(|e| DdsError::create("the action publisher", e))?,
        target_pose: node
            .create_publisher(&t_pose, Some(reliable_qos(1)))
            .map_err(|e| DdsError::create("the target_pose publisher", e))?,
        markers: node
            .create_publisher(&t_markers, Some(reliable_qos(1)))
            .map_err(|e| DdsError::create("the markers publisher", e))?,
        status: node
            .create_publisher(&t_status, Some(reliable_qos(10)))
            .map_err(|e| DdsError::create("the status publisher", e))?,
        diagnostics: diagnostics.clone(),
    };

    let shared = Arc::new(Shared {
        inbox: Mutex::new(Inbox {
            clouds: vec![None; params.cloud_topics.len()],
            cloud_clock_reset: false,
            joints: JointTracker::new(&params),
            instructions: VecDeque::new(),
            triggers: 0,
            stop_signals: Vec::new(),
            execution_statuses: VecDeque::new(),
            changed: false,
        }),
        wake: Condvar::new(),
        clock,
        transforms: Mutex::new(TfBuffer::new(params.tf_history_s)),
    });

    let spinner = node.spinner().map_err(|e| DdsError::create("the spinner", e))?;
    let rx_params = params.clone();
    let rx_shared = shared.clone();
    let diagnostics_rate_hz = params.diagnostics_rate_hz;
    spawn_dds_thread("pdfactor-dds", spinner, move || {
        let mut tasks = Vec::new();
        for (k, sub) in sub_points.into_iter().enumerate() {
            let s = rx_shared.clone();
            let d = diagnostics.clone();
            let mut last_stamp: Option<i64> = None;
            tasks.push(for_each_message("points", sub, move |msg: PointCloud2| {
                let stamp = msg.header.stamp.to_nanos();
                let reset = last_stamp.is_some_and(|l| stamp < l);
                last_stamp = Some(stamp);
                let now = s.now_s();
                d.with(|d| d.on_input(NodeInput::Points(k), now));
                s.with(|i| {
                    i.clouds[k] = Some((Arc::new(msg), now));
                    i.cloud_clock_reset |= reset;
                });
            }));
        }
        let s = rx_shared.clone();
        let d = diagnostics.clone();
        let instruction = for_each_message("instruction", sub_instr, move |msg: StringMsg| {
            let now = s.now_s();
            d.with(|d| d.on_input(NodeInput::Instruction, now));
            s.with(|i| {
                if i.instructions.len() >= MAX_QUEUED_INSTRUCTIONS {
                    i.instructions.pop_front();
                }
                i.instructions.push_back((msg.data, now));
            })
        });
        let s = rx_shared.clone();
        let trigger =
            for_each_message("trigger", sub_trigger, move |_: Empty| s.with(|i| i.triggers += 1));
        let s = rx_shared.clone();
        let d = diagnostics.clone();
        let joints = for_each_message("joint_states", sub_joints, move |msg: JointState| {
            let now = s.now_s();
            d.with(|d| d.on_input(NodeInput::JointStates, now));
            s.with(|i| i.joints.on_joint_state(&msg, now, &rx_params))
        });
        let s = rx_shared.clone();
        let stop = for_each_message("stop", sub_stop, move |msg: Bool| {
            s.with(|i| i.stop_signals.push(msg.data))
        });
        tasks.extend([instruction, trigger, joints, stop]);
        if let Some(sub) = sub_execution {
            let s = rx_shared.clone();
            tasks.push(for_each_message("execution_status", sub, move |msg: StringMsg| {
                let now = s.now_s();
                s.with(|i| {
                    // Statuses are a few per action; a worker stuck for long would lose the oldest.
                    if i.execution_statuses.len() >= MAX_QUEUED_STATUSES {
                        i.execution_statuses.pop_front();
                    }
                    i.execution_statuses.push_back((msg.data, now))
                })
            }));
        }
        let s = rx_shared.clone();
        tasks.extend(tf_subscriptions.tasks(move |msg, is_static| {
            let mut tf = s.transforms.lock().unwrap_or_else(|e| e.into_inner());
            for e in insert_tf_message(&mut tf, &msg, is_static) {
                warn!("transform refused: {e}");
            }
        }));
        if let Some(sub) = sub_clock {
            let s = rx_shared.clone();
            tasks.push(for_each_message("clock", sub, move |msg: Clock| s.clock.on_clock(&msg)));
        }
        tasks.extend(inject.map(super::fatal::InjectedPanic::task));
        tasks.extend(super::diagnostics::task(
            pub_diagnostics,
            diagnostics_rate_hz,
            diagnostics,
            NodeDiagnostics::report,
        ));
        tasks
    })?;

    info!(
        domain_id,
        "pdfactor node up: {} -> {}",
        params.cloud_topics.join(", "),
        params.topic_action
    );
    let mut worker = Worker::new(params, policy, outputs, triggers)?;
    let result = worker.run(&shared, &shutdown);
    if result.is_err() {
        // After a panic the DDS thread may be gone, and dropping its entities waits on it
        // (seconds): leave them to the process exit, which follows at once.
        std::mem::forget(worker);
        std::mem::forget(node);
        return result;
    }
    drop(node);
    result
}

impl crate::logic::node::core::Outputs for Outputs {
    fn action(&mut self, action: &KeyframeAction) -> Result<(), PublishError> {
        self.action.publish(action.clone()).map_err(|e| PublishError(e.to_string()))
    }
    fn target_pose(&mut self, pose: &PoseStamped) {
        // The target pose and markers are for RViz; the action and status carry the decision,
        // so a failed visualisation publish is logged and the node goes on.
        if let Err(e) = self.target_pose.publish(pose.clone()) {
            warn!("target pose publish failed: {e}");
        }
    }
    fn markers(&mut self, markers: &MarkerArray) {
        if let Err(e) = self.markers.publish(markers.clone()) {
            warn!("markers publish failed: {e}");
        }
    }
    fn status(&mut self, status: &PolicyStatus) {
        let at_s = self.diagnostics.now_s();
        self.diagnostics.with(|d| d.on_status(status, at_s));
        if let Err(e) = self.status.publish(status.clone()) {
            warn!("status publish failed: {e}");
        }
    }
}

/// Takes what the DDS thread stored and lets the core decide, in the node's clock.
struct Worker {
    core: NodeCore,
    out: Outputs,
    triggers: PauseServices,
}

impl Worker {
    fn new(
        params: NodeParams,
        policy: Box<dyn Policy>,
        out: Outputs,
        triggers: PauseServices,
    ) -> Result<Self, NodeError> {
        let core = NodeCore::new(params, policy)?;
        info!(policy = %core.policy_description(), "worker ready");
        Ok(Self { core, out, triggers })
    }

    /// Until `shutdown`; a panic anywhere (see [`super::fatal`]) ends it with an error status.
    fn run(&mut self, shared: &Shared, shutdown: &AtomicBool) -> Result<(), NodeError> {
        while !shutdown.load(Ordering::SeqCst) {
            let step = std::panic::catch_unwind(AssertUnwindSafe(|| self.step(shared)));
            let panicked = match step {
                Ok(()) => super::fatal::panic_message(),
                Err(_) => Some(super::fatal::panic_message().unwrap_or_else(|| "worker".into())),
            };
            if let Some(message) = panicked {
                tracing::error!("{message}: publishing an error status and exiting");
                let status = PolicyStatus {
                    header: crate::msgs::Header {
                        stamp: shared.clock.stamp(),
                        frame_id: String::new(),
                    },
                    state: State::Error as u8,
                    state_name: State::Error.name().into(),
                    reason: format!("panic: {message}; the node exits"),
                    ..PolicyStatus::default()
                };
                crate::logic::node::core::Outputs::status(&mut self.out, &status);
                std::thread::sleep(super::fatal::LINGER);
                return Err(NodeError::Panicked(message));
            }
        }
        info!("shutting down");
        Ok(())
    }

    fn step(&mut self, shared: &Shared) {
        {
            // Take what arrived; the lock is held only for copies.
            let (instructions, triggers, clouds, joints, reset, stops, executed) = {
                let mut g = shared.inbox.lock().unwrap_or_else(|e| e.into_inner());
                if !g.changed {
                    let (ng, _) = shared
                        .wake
                        .wait_timeout(g, StdDuration::from_millis(50))
                        .unwrap_or_else(|e| e.into_inner());
                    g = ng;
                }
                g.changed = false;
                let reset = std::mem::take(&mut g.cloud_clock_reset);
                (
                    std::mem::take(&mut g.instructions),
                    std::mem::take(&mut g.triggers),
                    g.clouds.clone(),
                    g.joints.clone(),
                    reset,
                    std::mem::take(&mut g.stop_signals),
                    std::mem::take(&mut g.execution_statuses),
                )
            };
            for (json, at) in executed {
                self.core.on_execution_status(&json, at);
            }
            if reset {
                self.core.on_cloud_clock_reset();
            }
            for (text, at) in instructions {
                self.core.on_instruction(&text, at, shared.clock.stamp(), &mut self.out);
            }
            for _ in 0..triggers {
                self.core.on_trigger();
            }
            let now_s = shared.now_s();
            for stop in stops {
                self.core.on_stop_signal(stop, now_s, shared.clock.stamp(), &mut self.out);
            }
            self.answer_triggers(now_s, shared.clock.stamp());
            let inputs = Inputs {
                now_s,
                stamp: shared.clock.stamp(),
                clouds: &clouds
                    .iter()
                    .map(|c| c.as_ref().map(|(m, t)| (m.as_ref(), *t)))
                    .collect::<Vec<_>>(),
                joints: &joints,
                tf: &shared.transforms,
            };
            self.core.tick(&inputs, &mut self.out);
        }
    }

    /// Answers the pause and resume requests that came.
    fn answer_triggers(&mut self, now_s: f64, stamp: Time) {
        let (core, out) = (&mut self.core, &mut self.out);
        self.triggers.serve(|request| match request {
            PauseRequest::Pause => {
                core.pause("~/pause", now_s, stamp, out);
                Ok(())
            }
            PauseRequest::Resume => core.resume(),
        });
    }
}
