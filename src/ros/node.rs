//! `pdfactor node`: DDS wiring around the episode state machine and the policy.
//!
//! Threads: one runs the ros2-client spinner and the subscription streams, which only store
//! the newest input of each kind (the cloud slot holds one cloud: no queue can grow); one
//! worker makes the decisions, runs inference and publishes. Inference never blocks DDS.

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

use crate::kinematics::ur::{arm_joints, UrKinematics, UrModel, UR_JOINT_NAMES};
use crate::node::episode::{Decision, EpisodeMachine, Snapshot};
use crate::node::params::{NodeParams, ParamValue as PV};
use crate::node::rest::RestDetector;
use crate::node::safety::first_safe_checked;
use crate::policy::{Observation, Policy, Proprioception};

use super::convert::{cloud_from_msg, pose_msg};
use super::markers::proposal_markers;
use super::msgs::{Empty, Header, JointState, KeyframeAction, MarkerArray, PointCloud2, PolicyStatus, PoseStamped, StringMsg, Time};

#[derive(Debug, Error)]
pub enum NodeError {
    #[error("ROS setup: {0}")]
    Setup(String),
    #[error("bad topic name '{name}': {reason}")]
    TopicName { name: String, reason: String },
}

/// PolicyStatus.state values (msg/msg/PolicyStatus.msg).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum State {
    Idle = 0,
    WaitingForInputs = 1,
    Inferring = 2,
    ActionPublished = 3,
    Rejected = 4,
    Error = 5,
}

impl State {
    pub fn name(self) -> &'static str {
        match self {
            State::Idle => "idle",
            State::WaitingForInputs => "waiting_for_inputs",
            State::Inferring => "inferring",
            State::ActionPublished => "action_published",
            State::Rejected => "rejected",
            State::Error => "error",
        }
    }
}

/// Joint-derived robot state, computed on arrival.
#[derive(Debug, Clone)]
struct JointSample {
    q: [f64; 6],
    received: Instant,
}

#[derive(Default)]
struct Inbox {
    cloud: Option<(Arc<PointCloud2>, Instant)>,
    cloud_clock_reset: bool,
    joints: Option<JointSample>,
    joints_problem: Option<String>,
    gripper_opening: Option<f32>,
    rest: Option<RestDetector>,
    instructions: VecDeque<(String, Instant)>,
    triggers: u32,
    changed: bool,
}

struct Shared {
    inbox: Mutex<Inbox>,
    wake: Condvar,
}

impl Shared {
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
        inbox: Mutex::new(Inbox { rest: Some(RestDetector::new(params.rest_velocity, params.settle_time_s)), ..Inbox::default() }),
        wake: Condvar::new(),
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
                            s.with(|i| {
                                i.cloud = Some((Arc::new(msg), Instant::now()));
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
                        Ok((msg, _)) => s.with(|i| {
                            if i.instructions.len() >= MAX_QUEUED_INSTRUCTIONS {
                                i.instructions.pop_front();
                            }
                            i.instructions.push_back((msg.data, Instant::now()));
                        }),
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
                        Ok((msg, _)) => s.with(|i| on_joint_state(i, &msg, &rx_params)),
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
    let mut worker = Worker::new(params, policy, outputs, domain_id)?;
    worker.run(&shared, &shutdown);
    drop(node);
    Ok(())
}

/// Joint states are parsed on arrival (cheap) so every sample feeds the rest detector.
fn on_joint_state(i: &mut Inbox, msg: &JointState, params: &NodeParams) {
    let now = Instant::now();
    if !params.gripper_joint.is_empty() {
        if let Some(k) = msg.name.iter().position(|n| n == &params.gripper_joint) {
            if let Some(p) = msg.position.get(k).filter(|p| p.is_finite()) {
                i.gripper_opening = Some(params.gripper_opening(*p));
            }
        }
    }
    // A gripper driver publishing only its own joint is not a problem for the arm.
    let has_arm_joint = msg.name.iter().any(|n| UR_JOINT_NAMES.contains(&n.as_str()));
    if !has_arm_joint && msg.name.iter().any(|n| n == &params.gripper_joint) {
        return;
    }
    match arm_joints(&msg.name, &msg.position) {
        Ok(q) => {
            let by_name = msg.velocity.len() == msg.name.len();
            let arm_vel = if by_name { arm_joints(&msg.name, &msg.velocity).ok() } else { None };
            // The gripper joint counts for rest too: a keyframe that only closes the gripper
            // leaves the arm still while the fingers move.
            let gripper_idx = msg.name.iter().position(|n| !params.gripper_joint.is_empty() && n == &params.gripper_joint);
            let mut positions = q.to_vec();
            let mut velocities = arm_vel.map(|v| v.to_vec());
            if let Some(k) = gripper_idx.filter(|k| msg.position.get(*k).is_some_and(|p| p.is_finite())) {
                positions.push(msg.position[k]);
                velocities = match (velocities, by_name) {
                    (Some(mut v), true) => {
                        v.push(msg.velocity[k]);
                        Some(v)
                    }
                    _ => None,
                };
            }
            let stamp = msg.header.stamp.to_nanos();
            if let Some(r) = i.rest.as_mut() {
                r.update(stamp, &positions, velocities.as_deref());
            }
            i.joints = Some(JointSample { q, received: now });
            i.joints_problem = None;
        }
        Err(e) => {
            i.joints_problem = Some(e.to_string());
        }
    }
}

struct Worker {
    params: NodeParams,
    policy: Box<dyn Policy>,
    out: Outputs,
    machine: EpisodeMachine,
    kinematics: UrKinematics,
    bounds: crate::cloud::SceneBounds,
    safety: crate::safety::SafetyConfig,
    started: Instant,
    sequence: u64,
    status: PolicyStatus,
    last_status_at: Instant,
    last_reason: String,
    untrained: bool,
}

impl Worker {
    fn new(params: NodeParams, policy: Box<dyn Policy>, out: Outputs, domain_id: u16) -> Result<Self, NodeError> {
        let model: UrModel = params.robot_model.parse().map_err(NodeError::Setup)?;
        let bounds = params.scene_bounds().map_err(NodeError::Setup)?;
        let info = policy.info();
        let untrained = !info.trained;
        if untrained {
            warn!("UNTRAINED POLICY: {} runs seeded random weights; its actions are for plumbing tests only", info.description);
        }
        let status = PolicyStatus { policy: info.description.clone(), untrained, cloud_age_s: -1.0, joint_state_age_s: -1.0, instruction_age_s: -1.0, ..PolicyStatus::default() };
        info!(domain_id, policy = %info.description, "worker ready");
        Ok(Self {
            machine: EpisodeMachine::new(params.auto_trigger, params.max_keyframes as u32, params.cloud_timeout_s, params.joint_states_timeout_s),
            kinematics: UrKinematics::new(model, params.tcp_offset_z),
            bounds,
            safety: params.safety_config(),
            params,
            policy,
            out,
            started: Instant::now(),
            sequence: 0,
            status,
            last_status_at: Instant::now() - StdDuration::from_secs(3600),
            last_reason: String::new(),
            untrained,
        })
    }

    fn secs(&self, t: Instant) -> f64 {
        t.duration_since(self.started).as_secs_f64()
    }

    fn run(&mut self, shared: &Shared, shutdown: &AtomicBool) {
        let period = StdDuration::from_secs_f64(1.0 / self.params.status_rate_hz);
        let mut last_instruction_at: Option<Instant> = None;
        while !shutdown.load(Ordering::SeqCst) {
            // Take what arrived; the lock is held only for copies.
            let (instructions, triggers, cloud, joints, problem, gripper, at_rest, settled_from, reset) = {
                let mut g = shared.inbox.lock().unwrap_or_else(|e| e.into_inner());
                if !g.changed {
                    let (ng, _) = shared.wake.wait_timeout(g, StdDuration::from_millis(50)).unwrap_or_else(|e| e.into_inner());
                    g = ng;
                }
                g.changed = false;
                let rest = g.rest.as_ref();
                let at_rest = rest.is_some_and(|r| r.at_rest());
                let settled = rest.and_then(|r| r.settled_from_ns());
                let reset = std::mem::take(&mut g.cloud_clock_reset);
                (
                    std::mem::take(&mut g.instructions),
                    std::mem::take(&mut g.triggers),
                    g.cloud.clone(),
                    g.joints.clone(),
                    g.joints_problem.clone(),
                    g.gripper_opening,
                    at_rest,
                    settled,
                    reset,
                )
            };
            if reset {
                self.machine.on_cloud_clock_reset();
            }
            for (text, at) in instructions {
                let line = self.machine.on_instruction(&text, self.secs(at));
                info!("{line}");
                last_instruction_at = Some(at);
                if text.trim().is_empty() {
                    // Say it once as a transition, with the reason.
                    self.publish_status(State::Idle, &line, None, true);
                }
            }
            for _ in 0..triggers {
                self.machine.on_trigger();
            }
            let now = Instant::now();
            self.status.cloud_age_s = cloud.as_ref().map_or(-1.0, |(_, t)| now.duration_since(*t).as_secs_f32());
            self.status.joint_state_age_s = joints.as_ref().map_or(-1.0, |j| now.duration_since(j.received).as_secs_f32());
            self.status.instruction_age_s = last_instruction_at.map_or(-1.0, |t| now.duration_since(t).as_secs_f32());
            self.status.robot_at_rest = at_rest;
            let snap = Snapshot {
                now_s: self.secs(now),
                cloud: cloud.as_ref().map(|(m, t)| (m.header.stamp.to_nanos(), self.secs(*t))),
                joints_received_s: if problem.is_some() { None } else { joints.as_ref().map(|j| self.secs(j.received)) },
                joints_problem: problem,
                at_rest,
                settled_from_ns: settled_from,
            };
            match self.machine.decide(&snap) {
                Decision::Infer { cloud_stamp_ns, triggered } => {
                    let (Some((msg, received)), Some(j)) = (cloud, joints) else { continue };
                    let published = self.infer(&msg, received, &j, gripper.unwrap_or(1.0), triggered);
                    self.machine.on_outcome(cloud_stamp_ns, published);
                }
                Decision::Idle(reason) => {
                    let periodic = self.last_status_at.elapsed() >= period;
                    let changed = reason != self.last_reason;
                    if periodic || changed {
                        self.publish_status(State::Idle, &reason, None, changed);
                    }
                }
                Decision::Wait(reason) => {
                    let periodic = self.last_status_at.elapsed() >= period;
                    let changed = reason != self.last_reason;
                    if periodic || changed {
                        self.publish_status(State::WaitingForInputs, &reason, None, changed);
                    }
                }
            }
        }
        info!("shutting down");
    }

    /// Decodes, runs the policy, checks and publishes. Returns whether an action went out.
    fn infer(&mut self, msg: &PointCloud2, received: Instant, joints: &JointSample, gripper: f32, triggered: bool) -> bool {
        let t0 = Instant::now();
        let cloud = match cloud_from_msg(msg, &self.params.base_frame) {
            Ok(c) => c,
            Err(e) => {
                self.publish_status(State::Rejected, &format!("point cloud rejected: {e}"), None, true);
                return false;
            }
        };
        let decode_ms = t0.elapsed().as_secs_f32() * 1e3;
        self.status.latency_decode_ms = decode_ms;
        self.publish_status(State::Inferring, if triggered { "inferring (triggered)" } else { "inferring" }, None, false);
        let proprio = Proprioception { tcp_in_base: self.kinematics.tcp_in_base_link(&joints.q), gripper_open: gripper };
        let Some(episode) = self.machine.episode().cloned() else { return false };
        let obs = Observation { cloud: &cloud, instruction: &episode.instruction, proprio: &proprio };
        let proposal = match self.policy.act(&obs) {
            Ok(p) => p,
            Err(e) => {
                self.publish_status(State::Rejected, &format!("policy: {e}"), None, true);
                return false;
            }
        };
        let t_safety = Instant::now();
        let checker = crate::safety::Checker::new(&self.safety, self.bounds, &self.kinematics, joints.q, &cloud.xyz);
        let chosen = match first_safe_checked(&proposal.candidates, &checker) {
            Ok(ch) => (ch.index, ch.candidate.clone(), ch.best_refusal),
            Err(refusal) => {
                self.status.latency_encode_ms = proposal.timing.encode_ms;
                self.status.latency_sample_ms = proposal.timing.sample_ms;
                let (n, check) = (proposal.candidates.len(), refusal.check());
                self.publish_status(State::Rejected, &format!("no safe candidate among {n}: best one failed the {check} check: {refusal}"), None, true);
                return false;
            }
        };
        drop(checker);
        let (idx, c, best_refusal) = chosen;
        let safety_ms = t_safety.elapsed().as_secs_f32() * 1e3;
        let (gripper_open, collision) = if idx == 0 { (proposal.gripper_open, proposal.collision_avoidance) } else { (c.gripper_open_prob >= 0.5, c.collision_prob >= 0.5) };
        self.sequence += 1;
        let header = Header { stamp: msg.header.stamp, frame_id: self.params.base_frame.clone() };
        let action = KeyframeAction {
            header: header.clone(),
            pose: pose_msg(c.position, c.orientation_xyzw),
            gripper_open,
            collision_avoidance: collision,
            confidence: if idx == 0 { proposal.confidence } else { c.density },
            instruction: episode.instruction.clone(),
            episode_id: episode.id,
            keyframe_index: episode.keyframes,
            sequence: self.sequence,
            untrained: self.untrained,
        };
        let mut shown = proposal.clone();
        if idx != 0 {
            shown.chosen = c.clone();
            shown.gripper_open = gripper_open;
            shown.collision_avoidance = collision;
        }
        if let Err(e) = self.out.action.publish(action) {
            self.publish_status(State::Error, &format!("publishing the action failed: {e:?}"), None, true);
            return false;
        }
        let total_ms = received.elapsed().as_secs_f32() * 1e3;
        let _ = self.out.target_pose.publish(PoseStamped { header: header.clone(), pose: pose_msg(c.position, c.orientation_xyzw) });
        let _ = self.out.markers.publish(proposal_markers(&header, &shown, self.params.publish_candidates));
        self.status.latency_encode_ms = proposal.timing.encode_ms + proposal.timing.prepare_ms;
        self.status.latency_sample_ms = proposal.timing.sample_ms;
        self.status.latency_safety_ms = safety_ms;
        self.status.latency_total_ms = total_ms;
        self.status.last_action_sequence = self.sequence;
        let fallback = match (idx, &best_refusal) {
            (0, _) => String::new(),
            (_, Some(r)) => format!(" (candidate {idx}: better ones failed safety checks; the best failed the {} check: {r})", r.check()),
            (_, None) => format!(" (candidate {idx}: better ones failed safety checks)"),
        };
        let reason = format!(
            "action {} for episode {} keyframe {}: ({:.3}, {:.3}, {:.3}) gripper {} confidence {:.2}{}",
            self.sequence, episode.id, episode.keyframes, c.position[0], c.position[1], c.position[2],
            if gripper_open { "open" } else { "closed" }, proposal.confidence, fallback
        );
        info!(total_ms, "{reason}");
        self.publish_status(State::ActionPublished, &reason, Some(episode.keyframes + 1), true);
        true
    }

    fn publish_status(&mut self, state: State, reason: &str, keyframes: Option<u32>, log_change: bool) {
        if log_change && reason != self.last_reason && matches!(state, State::Rejected | State::Error) {
            warn!("{}: {reason}", state.name());
        }
        let ep = self.machine.episode();
        self.status.header = Header { stamp: wall_time(), frame_id: self.params.base_frame.clone() };
        self.status.state = state as u8;
        self.status.state_name = state.name().to_string();
        self.status.reason = if self.untrained { format!("[UNTRAINED] {reason}") } else { reason.to_string() };
        self.status.instruction = ep.map(|e| e.instruction.clone()).unwrap_or_default();
        self.status.episode_id = ep.map_or(0, |e| e.id);
        self.status.keyframes_in_episode = keyframes.unwrap_or_else(|| ep.map_or(0, |e| e.keyframes));
        if let Err(e) = self.out.status.publish(self.status.clone()) {
            warn!("status publish failed: {e:?}");
        }
        self.last_status_at = Instant::now();
        self.last_reason = reason.to_string();
    }
}
