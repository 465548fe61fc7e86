//! `pdfactor node`: DDS wiring around the episode state machine and the policy.
//!
//! Threads: one runs the ros2-client spinner and the subscription streams, which only store
//! the newest input of each kind (the cloud slot holds one cloud: no queue can grow); one
//! worker makes the decisions, runs inference and publishes. Inference never blocks DDS.
//! The decisions themselves are [`super::core::NodeCore`]'s, in the node's clock (seconds since
//! start); `replay` runs the same core in bag time.

use std::collections::VecDeque;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Condvar, Mutex};
use std::time::{Duration as StdDuration, Instant, SystemTime};

use futures::StreamExt;
use ros2_client::qos::{Durability, History, Reliability, WhenFull};
use ros2_client::{
    Context, ContextOptions, MessageTypeName, Name, Node, NodeName, NodeOptions, ParameterValue, Publisher, QosProfile,
};
use thiserror::Error;
use tracing::{info, warn};

use crate::node::params::{NodeParams, ParamValue as PV};
use crate::policy::Policy;

use super::core::{Inputs, NodeCore};
use super::inputs::JointTracker;
use super::msgs::{Empty, JointState, KeyframeAction, MarkerArray, PointCloud2, PolicyStatus, PoseStamped, StringMsg, Time};

pub use super::core::State;

#[derive(Debug, Error)]
pub enum NodeError {
    #[error("ROS setup: {0}")]
    Setup(String),
    #[error("bad topic name '{name}': {reason}")]
    TopicName { name: String, reason: String },
}

struct Inbox {
    /// Latest cloud and its receipt time (s since the node started).
    cloud: Option<(Arc<PointCloud2>, f64)>,
    cloud_clock_reset: bool,
    joints: JointTracker,
    instructions: VecDeque<(String, f64)>,
    triggers: u32,
    changed: bool,
}

struct Shared {
    inbox: Mutex<Inbox>,
    wake: Condvar,
    /// The node's clock: every time the core sees is seconds since this instant.
    started: Instant,
}

impl Shared {
    fn now_s(&self) -> f64 {
        self.started.elapsed().as_secs_f64()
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

fn topic_name(s: &str) -> Result<Name, NodeError> {
    Name::parse(s).map_err(|e| NodeError::TopicName { name: s.to_string(), reason: format!("{e:?}") })
}

fn ros_param(v: PV) -> ParameterValue {
    match v {
        PV::Bool(b) => ParameterValue::Boolean(b),
        PV::Integer(i) => ParameterValue::Integer(i),
        PV::Double(d) => ParameterValue::Double(d),
        PV::String(s) => ParameterValue::String(s),
        PV::DoubleArray(a) => ParameterValue::DoubleArray(a),
    }
}

fn wall_time() -> Time {
    let ns = SystemTime::now().duration_since(SystemTime::UNIX_EPOCH).map(|d| d.as_nanos() as i64).unwrap_or(0);
    Time::from_nanos(ns)
}

fn domain_id_from_env() -> Result<u16, NodeError> {
    match std::env::var("ROS_DOMAIN_ID") {
        Ok(s) if !s.trim().is_empty() => s
            .trim()
            .parse::<u16>()
            .ok()
            .filter(|d| *d <= 232)
            .ok_or_else(|| NodeError::Setup(format!("ROS_DOMAIN_ID '{s}' is not an integer in 0..=232"))),
        _ => Ok(0),
    }
}


fn sensor_qos() -> QosProfile {
    QosProfile::subscription_default()
        .reliability(Reliability::BestEffort)
        .durability(Durability::Volatile)
        .history(History::KeepLast { depth: 1 })
}

fn reliable_qos(depth: usize) -> QosProfile {
    QosProfile::publisher_default()
        .reliability(Reliability::Reliable { when_full: WhenFull::Wait(StdDuration::from_millis(100)) })
        .history(History::KeepLast { depth })
}

/// Everything the worker publishes on.
struct Outputs {
    action: Publisher<KeyframeAction>,
    target_pose: Publisher<PoseStamped>,
    markers: Publisher<MarkerArray>,
    status: Publisher<PolicyStatus>,
}

/// Runs the node until `shutdown` becomes true.
pub fn run_node(params: NodeParams, policy: Box<dyn Policy>, shutdown: Arc<AtomicBool>) -> Result<(), NodeError> {
    let domain_id = domain_id_from_env()?;
    let setup = |what: &str, e: &dyn std::fmt::Debug| NodeError::Setup(format!("{what}: {e:?}"));
    let context = Context::with_options(ContextOptions::new().domain_id(domain_id)).map_err(|e| setup("context", &e))?;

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
            Err(format!("parameter '{name}' is read-only; edit the params file and restart the node"))
        } else {
            Ok(())
        }
    }));
    let node_name = NodeName::new("/", "pdfactor").map_err(|e| setup("node name", &e))?;
    let mut node: Node = context.new_node(node_name, options).map_err(|e| setup("node", &e))?;
    params_frozen.store(true, Ordering::SeqCst);

    macro_rules! topic {
        ($name:expr, $pkg:literal, $ty:literal, $qos:expr) => {
            node.create_topic(&topic_name($name)?, MessageTypeName::new($pkg, $ty), &$qos)
                .map_err(|e| setup(&format!("topic {}", $name), &e))?
        };
    }
    let t_points = topic!(&params.topic_points, "sensor_msgs", "PointCloud2", sensor_qos());
    let t_instr = topic!(&params.topic_instruction, "std_msgs", "String", reliable_qos(10));
    let t_joints = topic!(&params.topic_joint_states, "sensor_msgs", "JointState", sensor_qos());
    let t_trigger = topic!(&params.topic_trigger, "std_msgs", "Empty", reliable_qos(10));
    let t_action = topic!(&params.topic_action, "pdfactor_msgs", "KeyframeAction", reliable_qos(10));
    let t_pose = topic!(&params.topic_target_pose, "geometry_msgs", "PoseStamped", reliable_qos(1));
    let t_markers = topic!(&params.topic_markers, "visualization_msgs", "MarkerArray", reliable_qos(1));
    let t_status = topic!(&params.topic_status, "pdfactor_msgs", "PolicyStatus", reliable_qos(10));

    // Best effort for clouds (sensor convention; RustDDS's reliable reassembly of large
    // fragmented samples from FastDDS stalls, see FINDINGS) and for joint states, which a
    // reliable publisher can still feed.
    let sub_points = node.create_subscription::<PointCloud2>(&t_points, Some(sensor_qos())).map_err(|e| setup("points", &e))?;
    let sub_instr = node.create_subscription::<StringMsg>(&t_instr, Some(reliable_qos(10))).map_err(|e| setup("instruction", &e))?;
    let sub_joints = node.create_subscription::<JointState>(&t_joints, Some(sensor_qos())).map_err(|e| setup("joint_states", &e))?;
    let sub_trigger = node.create_subscription::<Empty>(&t_trigger, Some(reliable_qos(10))).map_err(|e| setup("trigger", &e))?;
    let outputs = Outputs {
        action: node.create_publisher(&t_action, Some(reliable_qos(10))).map_err(|e| setup("action", &e))?,
        target_pose: node.create_publisher(&t_pose, Some(reliable_qos(1))).map_err(|e| setup("target_pose", &e))?,
        markers: node.create_publisher(&t_markers, Some(reliable_qos(1))).map_err(|e| setup("markers", &e))?,
        status: node.create_publisher(&t_status, Some(reliable_qos(10))).map_err(|e| setup("status", &e))?,
    };

    let shared = Arc::new(Shared {
        inbox: Mutex::new(Inbox { cloud: None, cloud_clock_reset: false, joints: JointTracker::new(&params), instructions: VecDeque::new(), triggers: 0, changed: false }),
        wake: Condvar::new(),
        started: Instant::now(),
    });

    let spinner = node.spinner().map_err(|e| setup("spinner", &e))?;
    let rx_params = params.clone();
    let rx_shared = shared.clone();
    let dds_thread = std::thread::Builder::new()
        .name("pdfactor-dds".into())
        .spawn(move || {
            let ex = smol::LocalExecutor::new();
            ex.spawn(async move {
                if let Err(e) = spinner.spin().await {
                    warn!("spinner stopped: {e:?}");
                }
            })
            .detach();
            let s = rx_shared.clone();
            ex.spawn(async move {
                let mut stream = std::pin::pin!(sub_points.async_stream());
                let mut last_stamp: Option<i64> = None;
                while let Some(r) = stream.next().await {
                    match r {
                        Ok((msg, _)) => {
                            let stamp = msg.header.stamp.to_nanos();
                            let reset = last_stamp.is_some_and(|l| stamp < l);
                            last_stamp = Some(stamp);
                            let now = s.now_s();
                            s.with(|i| {
                                i.cloud = Some((Arc::new(msg), now));
                                i.cloud_clock_reset |= reset;
                            });
                        }
                        Err(e) => warn!("points: {e:?}"),
                    }
                }
            })
            .detach();
            let s = rx_shared.clone();
            ex.spawn(async move {
                let mut stream = std::pin::pin!(sub_instr.async_stream());
                while let Some(r) = stream.next().await {
                    match r {
                        Ok((msg, _)) => {
                            let now = s.now_s();
                            s.with(|i| {
                                if i.instructions.len() >= MAX_QUEUED_INSTRUCTIONS {
                                    i.instructions.pop_front();
                                }
                                i.instructions.push_back((msg.data, now));
                            })
                        }
                        Err(e) => warn!("instruction: {e:?}"),
                    }
                }
            })
            .detach();
            let s = rx_shared.clone();
            ex.spawn(async move {
                let mut stream = std::pin::pin!(sub_trigger.async_stream());
                while let Some(r) = stream.next().await {
                    if r.is_ok() {
                        s.with(|i| i.triggers += 1);
                    }
                }
            })
            .detach();
            let s = rx_shared.clone();
            ex.spawn(async move {
                let mut stream = std::pin::pin!(sub_joints.async_stream());
                while let Some(r) = stream.next().await {
                    match r {
                        Ok((msg, _)) => {
                            let now = s.now_s();
                            s.with(|i| i.joints.on_joint_state(&msg, now, &rx_params))
                        }
                        Err(e) => warn!("joint_states: {e:?}"),
                    }
                }
            })
            .detach();
            smol::block_on(ex.run(futures::future::pending::<()>()));
        })
        .map_err(|e| setup("dds thread", &e))?;
    let _ = dds_thread;

    info!(domain_id, "pdfactor node up: {} -> {}", params.topic_points, params.topic_action);
    let mut worker = Worker::new(params, policy, outputs)?;
    worker.run(&shared, &shutdown);
    drop(node);
    Ok(())
}

impl super::core::Outputs for Outputs {
    fn action(&mut self, action: &KeyframeAction) -> Result<(), String> {
        self.action.publish(action.clone()).map_err(|e| format!("{e:?}"))
    }
    fn target_pose(&mut self, pose: &PoseStamped) {
        let _ = self.target_pose.publish(pose.clone());
    }
    fn markers(&mut self, markers: &MarkerArray) {
        let _ = self.markers.publish(markers.clone());
    }
    fn status(&mut self, status: &PolicyStatus) {
        if let Err(e) = self.status.publish(status.clone()) {
            warn!("status publish failed: {e:?}");
        }
    }
}

/// Takes what the DDS thread stored and lets the core decide, in the node's clock.
struct Worker {
    core: NodeCore,
    out: Outputs,
}

impl Worker {
    fn new(params: NodeParams, policy: Box<dyn Policy>, out: Outputs) -> Result<Self, NodeError> {
        let core = NodeCore::new(params, policy).map_err(NodeError::Setup)?;
        info!(policy = %core.policy_description(), "worker ready");
        Ok(Self { core, out })
    }

    fn run(&mut self, shared: &Shared, shutdown: &AtomicBool) {
        while !shutdown.load(Ordering::SeqCst) {
            // Take what arrived; the lock is held only for copies.
            let (instructions, triggers, cloud, joints, reset) = {
                let mut g = shared.inbox.lock().unwrap_or_else(|e| e.into_inner());
                if !g.changed {
                    let (ng, _) = shared.wake.wait_timeout(g, StdDuration::from_millis(50)).unwrap_or_else(|e| e.into_inner());
                    g = ng;
                }
                g.changed = false;
                let reset = std::mem::take(&mut g.cloud_clock_reset);
                (std::mem::take(&mut g.instructions), std::mem::take(&mut g.triggers), g.cloud.clone(), g.joints.clone(), reset)
            };
            if reset {
                self.core.on_cloud_clock_reset();
            }
            for (text, at) in instructions {
                self.core.on_instruction(&text, at, wall_time(), &mut self.out);
            }
            for _ in 0..triggers {
                self.core.on_trigger();
            }
            let inputs = Inputs { now_s: shared.now_s(), stamp: wall_time(), cloud: cloud.as_ref().map(|(m, t)| (m.as_ref(), *t)), joints: &joints };
            self.core.tick(&inputs, &mut self.out);
        }
        info!("shutting down");
    }
}
