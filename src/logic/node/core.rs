//! The node's behaviour without DDS and without a clock of its own: the episode state machine,
//! inference on the latest inputs, the pre-publication safety checks, and what is published
//! (actions, target poses, markers, statuses). The live node (`crate::adapters::ros::policy_node`) drives it in wall
//! time; `crate::adapters::replay` drives it in bag time. Callers pass times in as seconds on their own
//! clock plus the ROS stamp to put on statuses, and receive outputs through [`Outputs`].

use std::time::Instant;

use thiserror::Error;
use tracing::{info, warn};

use crate::core::kinematics::arm::{ArmModel, ArmModelError};
use crate::core::policy::{Candidate, Observation, Policy, Proprioception};
use crate::logic::halt::{Halt, ResumeError};
use crate::logic::node::episode::{Decision, EpisodeMachine, Posture, Snapshot};
use crate::logic::node::execution_result::{ExecutionResult, Outcome};
use crate::logic::node::params::{NodeParams, ParamError};
use crate::logic::node::select::{first_safe_checked, Nudge};

use super::inputs::{JointSample, JointTracker};
use super::markers::proposal_markers;
use crate::core::cloud::{canonical_frame, PointCloud};
use crate::core::frames::TransformLookup;
use crate::logic::cloud_input::{cloud_in_frame, CloudInputError};
use crate::msgs::convert::pose_msg;
use crate::msgs::{
    Header, KeyframeAction, MarkerArray, PointCloud2, PolicyStatus, PoseStamped, Time,
};

/// PolicyStatus.state values (msg/msg/PolicyStatus.msg).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum State {
    Idle = 0,
    WaitingForInputs = 1,
    Inferring = 2,
    ActionPublished = 3,
    Rejected = 4,
    Error = 5,
    /// `~/pause` or the stop topic: no inference until `~/resume`.
    Paused = 6,
}

impl State {
    /// The `state_name` string of a status.
    pub fn name(self) -> &'static str {
        match self {
            State::Idle => "idle",
            State::WaitingForInputs => "waiting_for_inputs",
            State::Inferring => "inferring",
            State::ActionPublished => "action_published",
            State::Rejected => "rejected",
            State::Error => "error",
            State::Paused => "paused",
        }
    }
}

/// An action that did not go out: the publisher's or the bag writer's reason.
#[derive(Debug, Error)]
#[error("{0}")]
pub struct PublishError(pub String);

/// Why the core could not be built from its parameters.
#[derive(Debug, Error)]
pub enum NodeCoreError {
    #[error(transparent)]
    Arm(#[from] ArmModelError),
    #[error(transparent)]
    Params(#[from] ParamError),
}

/// Where the core's messages go: DDS publishers live, a bag writer in replay.
pub trait Outputs {
    /// Publishes an action; an error means it did not go out (reported as an error status).
    fn action(&mut self, action: &KeyframeAction) -> Result<(), PublishError>;
    fn target_pose(&mut self, pose: &PoseStamped);
    fn markers(&mut self, markers: &MarkerArray);
    fn status(&mut self, status: &PolicyStatus);
}

/// The inputs of one decision, as seen at `now_s`.
pub struct Inputs<'a> {
    /// Caller's clock (s); receipt times below are on the same clock.
    pub now_s: f64,
    /// Stamp for the statuses published now.
    pub stamp: Time,
    /// Latest cloud of each camera and its receipt time, in the order of `topics.points`.
    pub clouds: &'a [Option<(&'a PointCloud2, f64)>],
    pub joints: &'a JointTracker,
    /// The transform tree: a cloud in another frame than `base_frame` is moved along it.
    pub tf: &'a dyn TransformLookup,
}

/// What became of a decision to infer.
enum Inference {
    /// Inferred (or refused the cloud or every candidate); `published`: an action went out.
    Done { published: bool },
    /// The cloud's transform is not there yet; the reason for the status.
    AwaitingTransform(String),
}

/// The longest instruction accepted (bytes of UTF-8). The text encoders read at most 256 tokens
/// (MiniLM) or 77 (CLIP); 4 KiB holds several paragraphs.
pub const MAX_INSTRUCTION_BYTES: usize = 4096;

/// Whether two status reasons say the same thing up to their numbers.
fn same_kind(a: &str, b: &str) -> bool {
    let words = |s: &str| s.chars().filter(|c| !c.is_ascii_digit()).collect::<String>();
    words(a) == words(b)
}

/// The cameras' clouds as the episode machine sees them: the oldest stamp and the oldest receipt
/// time, so that a decision needs every camera's cloud fresh and taken at rest; `None` until
/// every camera has sent one. With several cameras, also the topic the figures are about: the
/// first without a cloud, the first without a cloud newer than the one of the last decision
/// (`used_ns`, per camera; then the stamp shown is the last decision's, which the machine reads
/// as "not new"), or the one received longest ago.
fn oldest_cloud(
    clouds: &[Option<(&PointCloud2, f64)>],
    topics: &[String],
    used_ns: &[i64],
) -> (Option<(i64, f64)>, Option<String>) {
    let name = |k: usize| (clouds.len() > 1).then(|| topics.get(k).cloned().unwrap_or_default());
    let present = match stamps_and_receipts(clouds) {
        Ok(p) => p,
        Err(k) => return (None, name(k)),
    };
    let Some(oldest) = (0..present.len()).min_by(|&a, &b| present[a].1.total_cmp(&present[b].1))
    else {
        return (None, None);
    };
    let received_s = present[oldest].1;
    if clouds.len() > 1 && used_ns.len() == present.len() {
        if let Some(k) = present.iter().zip(used_ns).position(|(c, &used)| c.0 <= used) {
            let last = used_ns.iter().copied().min().unwrap_or(present[k].0);
            return (Some((last, received_s)), name(k));
        }
    }
    let stamp = present.iter().map(|c| c.0).min().unwrap_or(present[oldest].0);
    (Some((stamp, received_s)), name(oldest))
}

/// Each camera's newest cloud as (header stamp ns, receipt time s), or the first camera
/// without one.
fn stamps_and_receipts(clouds: &[Option<(&PointCloud2, f64)>]) -> Result<Vec<(i64, f64)>, usize> {
    clouds
        .iter()
        .enumerate()
        .map(|(k, c)| c.map(|(m, t)| (m.header.stamp.to_nanos(), t)).ok_or(k))
        .collect()
}

/// With several cameras, why a decision waits for clouds of the same moment: a camera whose
/// newest cloud is stamped more than `sync_s` before the newest of them, while that newest was
/// received less than `sync_s` before `now_s` (an approximate-time match whose wait is bounded,
/// so cameras with a lasting offset still get decisions). `None` with one camera, when the
/// stamps match, when the wait is over, or before every camera has a cloud.
fn camera_behind(
    clouds: &[Option<(&PointCloud2, f64)>],
    topics: &[String],
    sync_s: f64,
    now_s: f64,
) -> Option<String> {
    if clouds.len() < 2 || sync_s <= 0.0 {
        return None;
    }
    let present = stamps_and_receipts(clouds).ok()?;
    let newest_ns = present.iter().map(|c| c.0).max()?;
    let newest_received_s = present.iter().map(|c| c.1).fold(f64::NEG_INFINITY, f64::max);
    if now_s - newest_received_s >= sync_s {
        return None;
    }
    let k = present.iter().position(|c| ((newest_ns - c.0) as f64) * 1e-9 > sync_s)?;
    Some(format!(
        "waiting for a cloud on {} stamped within {sync_s:.2} s of the newest (cloud.sync_s)",
        topics.get(k).map_or("?", String::as_str)
    ))
}

/// Decision logic and policy, shared by the live node and replay.
pub struct NodeCore {
    params: NodeParams,
    policy: Box<dyn Policy>,
    machine: EpisodeMachine,
    arm: ArmModel,
    bounds: crate::core::cloud::SceneBounds,
    safety: crate::core::safety::SafetyConfig,
    nudge: Nudge,
    sequence: u64,
    status: PolicyStatus,
    last_status_at_s: Option<f64>,
    last_reason: String,
    last_instruction_at_s: Option<f64>,
    untrained: bool,
    halt: Halt,
    /// Each camera's cloud stamp at the last decision (several cameras: the next one waits for
    /// a newer cloud from every camera).
    used_cloud_ns: Vec<i64>,
}

impl NodeCore {
    /// Builds the core from validated parameters (errors name the bad parameter).
    pub fn new(params: NodeParams, policy: Box<dyn Policy>) -> Result<Self, NodeCoreError> {
        let arm = params.arm_model()?;
        info!("proprioception: {}", arm.describe());
        let bounds = params.scene_bounds()?;
        let info = policy.info();
        let untrained = !info.trained;
        if untrained {
            warn!("UNTRAINED POLICY: {} runs seeded random weights; its actions are for plumbing tests only", info.description);
        }
        let status = PolicyStatus {
            policy: info.description.clone(),
            untrained,
            cloud_age_s: -1.0,
            joint_state_age_s: -1.0,
            instruction_age_s: -1.0,
            ..PolicyStatus::default()
        };
        Ok(Self {
            machine: {
                let mut m = EpisodeMachine::new(
                    params.auto_trigger,
                    params.max_keyframes as u32,
                    params.cloud_timeout_s,
                    params.joint_states_timeout_s,
                );
                m.retry_s = params.retry_s;
                m.moved_rad = params.moved_rad;
                m.executor = params.executor_wait();
                m
            },
            arm,
            bounds,
            safety: params.safety_config(),
            nudge: Nudge::new(params.safety_collision_nudge_m),
            params,
            policy,
            sequence: 0,
            status,
            last_status_at_s: None,
            last_reason: String::new(),
            last_instruction_at_s: None,
            untrained,
            halt: Halt::default(),
            used_cloud_ns: Vec::new(),
        })
    }

    /// `~/pause`: no inference until [`NodeCore::resume`]; says so at once.
    pub fn pause(&mut self, reason: &str, now_s: f64, stamp: Time, out: &mut dyn Outputs) {
        if self.halt.pause(reason) {
            warn!("paused: {reason}");
            self.publish_paused(now_s, stamp, out);
        }
    }

    /// The stop topic's value: true pauses; false alone resumes nothing.
    pub fn on_stop_signal(&mut self, stop: bool, now_s: f64, stamp: Time, out: &mut dyn Outputs) {
        if self.halt.on_stop_signal(stop) {
            warn!("stop signal: paused");
            self.publish_paused(now_s, stamp, out);
        }
    }

    /// `~/resume`: inference goes on, unless the stop topic still says stop.
    pub fn resume(&mut self) -> Result<(), ResumeError> {
        if self.halt.resume()? {
            info!("resumed");
        }
        Ok(())
    }

    pub fn paused(&self) -> bool {
        self.halt.is_paused()
    }

    fn publish_paused(&mut self, now_s: f64, stamp: Time, out: &mut dyn Outputs) {
        let reason = format!("paused: {}", self.halt.reason());
        self.publish_status(State::Paused, &reason, None, false, now_s, stamp, out);
    }

    /// The policy's description (weights file or random seed).
    pub fn policy_description(&self) -> &str {
        &self.status.policy
    }

    /// An instruction received at `at_s`: starts an episode, or ends it when empty. One longer
    /// than [`MAX_INSTRUCTION_BYTES`] is refused with a status and changes nothing.
    pub fn on_instruction(&mut self, text: &str, at_s: f64, stamp: Time, out: &mut dyn Outputs) {
        if text.len() > MAX_INSTRUCTION_BYTES {
            let reason = format!(
                "instruction of {} bytes refused: the limit is {MAX_INSTRUCTION_BYTES} bytes",
                text.len()
            );
            self.publish_status(State::Rejected, &reason, None, true, at_s, stamp, out);
            return;
        }
        let line = self.machine.on_instruction(text, at_s);
        info!("{line}");
        self.last_instruction_at_s = Some(at_s);
        if text.trim().is_empty() {
            // Say it once as a transition, with the reason.
            self.publish_status(State::Idle, &line, None, true, at_s, stamp, out);
        }
    }

    /// A status from the executor (`topics.execution_status`), received at `at_s`: a final
    /// one (done, failed) ends the action it names; progress statuses change nothing. Text that
    /// is not a status is logged and ignored.
    pub fn on_execution_status(&mut self, json: &str, at_s: f64) {
        let result = match ExecutionResult::parse(json) {
            Ok(Some(r)) => r,
            Ok(None) => return,
            Err(e) => {
                warn!("{}: {e}", self.params.topic_execution_status);
                return;
            }
        };
        let failure = match &result.outcome {
            Outcome::Done => None,
            Outcome::Failed { check, reason } => Some(format!("{check}: {reason}")),
        };
        match self.machine.on_result(result.sequence, failure.as_deref(), at_s) {
            Some((line, _)) if failure.is_some() => warn!("{line}"),
            Some((line, _)) => info!("{line}"),
            None => {}
        }
    }

    /// A message on the trigger topic.
    pub fn on_trigger(&mut self) {
        self.machine.on_trigger();
    }

    /// The cloud publisher's clock went backwards.
    pub fn on_cloud_clock_reset(&mut self) {
        self.used_cloud_ns.clear();
        self.machine.on_cloud_clock_reset();
    }

    /// Decides on the inputs as of `now_s`: infers and publishes, or publishes a status when the
    /// reason changed or the periodic status is due.
    pub fn tick(&mut self, inp: &Inputs<'_>, out: &mut dyn Outputs) {
        let now = inp.now_s;
        let age = |t: f64| (now - t) as f32;
        let (cloud, cloud_source) =
            oldest_cloud(inp.clouds, &self.params.cloud_topics, &self.used_cloud_ns);
        self.status.cloud_age_s = cloud.map_or(-1.0, |(_, t)| age(t));
        self.status.joint_state_age_s = inp.joints.joints.map_or(-1.0, |j| age(j.received_s));
        self.status.instruction_age_s = self.last_instruction_at_s.map_or(-1.0, age);
        let at_rest = inp.joints.at_rest();
        self.status.robot_at_rest = at_rest;
        let problem = inp.joints.problem.clone();
        // An unusable joint state gives neither a receipt time nor a posture.
        let joints = if problem.is_some() { None } else { inp.joints.joints };
        let snap = Snapshot {
            now_s: now,
            cloud,
            cloud_source,
            joints_received_s: joints.map(|j| j.received_s),
            joints_problem: problem,
            at_rest,
            settled_from_ns: inp.joints.settled_from_ns(),
            posture: joints
                .map(|j| Posture { arm_q: j.q, gripper_opening: inp.joints.gripper_opening }),
        };
        let period = 1.0 / self.params.status_rate_hz;
        if self.halt.is_paused() {
            let reason = format!("paused: {}", self.halt.reason());
            let changed = reason != self.last_reason;
            if changed || self.last_status_at_s.is_none_or(|t| now - t >= period) {
                self.publish_status(State::Paused, &reason, None, false, now, inp.stamp, out);
            }
            return;
        }
        // Only a decision about to infer waits for clouds of the same moment: every other
        // reason (a stale or missing camera, the executor's timeout) is the machine's.
        let mut decision = self.machine.decide(&snap);
        if matches!(decision, Decision::Infer { .. }) {
            let (topics, sync_s) = (&self.params.cloud_topics, self.params.cloud_sync_s);
            if let Some(reason) = camera_behind(inp.clouds, topics, sync_s, now) {
                decision = Decision::Wait(reason);
            }
        }
        let (state, reason) = match decision {
            Decision::Infer { cloud_stamp_ns, triggered } => {
                let clouds: Vec<(&PointCloud2, f64)> =
                    inp.clouds.iter().flatten().copied().collect();
                let (Some(j), true) = (inp.joints.joints, clouds.len() == inp.clouds.len()) else {
                    return;
                };
                let gripper = inp.joints.gripper_opening.unwrap_or(1.0);
                match self.infer(&clouds, inp.tf, &j, gripper, triggered, now, inp.stamp, out) {
                    Inference::Done { published } => {
                        self.used_cloud_ns =
                            clouds.iter().map(|(m, _)| m.header.stamp.to_nanos()).collect();
                        let sequence = published.then_some(self.sequence);
                        self.machine.on_outcome(cloud_stamp_ns, sequence, now);
                        return;
                    }
                    // The cloud stays the one to decide on; the next tick tries again.
                    Inference::AwaitingTransform(reason) => (State::WaitingForInputs, reason),
                }
            }
            Decision::Idle(r) => (State::Idle, r),
            Decision::Ended(r) => {
                warn!("{r}");
                (State::Idle, r)
            }
            Decision::Wait(r) => (State::WaitingForInputs, r),
        };
        let periodic = self.last_status_at_s.is_none_or(|t| now - t >= period);
        // A transition: another state, or another reason (not the same one with new numbers:
        // "stale: 2.31 s old" every joint state would flood the topic).
        let changed = state as u8 != self.status.state || !same_kind(&reason, &self.last_reason);
        if periodic || changed {
            self.publish_status(state, &reason, None, changed, now, inp.stamp, out);
        }
    }

    /// Decodes, runs the policy, checks and publishes.
    #[allow(clippy::too_many_arguments)]
    fn infer(
        &mut self,
        clouds: &[(&PointCloud2, f64)],
        tf: &dyn TransformLookup,
        joints: &JointSample,
        gripper: f32,
        triggered: bool,
        now_s: f64,
        stamp: Time,
        out: &mut dyn Outputs,
    ) -> Inference {
        let t0 = Instant::now();
        let oldest_received_s = clouds.iter().map(|c| c.1).fold(f64::INFINITY, f64::min);
        let waited_ms = ((now_s - oldest_received_s) * 1e3) as f32;
        let several = clouds.len() > 1;
        let topics = &self.params.cloud_topics;
        let named = |k: usize, e: &dyn std::fmt::Display| -> String {
            if several {
                format!("{}: {e}", topics[k])
            } else {
                e.to_string()
            }
        };
        // A transform still to come is known from the header alone: no decoding on every tick
        // of the wait.
        for (k, (msg, _)) in clouds.iter().enumerate() {
            let cloud_frame = canonical_frame(&msg.header.frame_id);
            if !cloud_frame.is_empty() && cloud_frame != canonical_frame(&self.params.base_frame) {
                if let Err(e) =
                    tf.lookup(&self.params.base_frame, cloud_frame, msg.header.stamp.to_nanos())
                {
                    if e.awaits_newer_transform() {
                        let e = named(k, &e);
                        return Inference::AwaitingTransform(format!(
                            "waiting for a transform: {e}"
                        ));
                    }
                }
            }
        }
        let reduction = self.params.cloud_reduction();
        let mut parts = Vec::with_capacity(clouds.len());
        for (k, (msg, _)) in clouds.iter().enumerate() {
            match cloud_in_frame(msg, &self.params.base_frame, tf, &reduction) {
                Ok(c) => parts.push(c),
                // The cloud is newer than a moving frame's newest transform: it may still come
                // (as tf2_ros's message filter waits); the cloud's staleness bounds the wait.
                Err(CloudInputError::Transform(e)) if e.awaits_newer_transform() => {
                    let e = named(k, &e);
                    return Inference::AwaitingTransform(format!("waiting for a transform: {e}"));
                }
                Err(e) => {
                    let reason = format!("point cloud rejected: {}", named(k, &e));
                    self.publish_status(State::Rejected, &reason, None, true, now_s, stamp, out);
                    return Inference::Done { published: false };
                }
            }
        }
        // Every part is in base_frame now: fusing cannot meet two frames. One camera's cloud is
        // used as it is.
        let fused = if parts.len() == 1 { Ok(parts.remove(0)) } else { PointCloud::fuse(&parts) };
        let cloud = match fused {
            Ok(c) => c,
            Err(e) => {
                let reason = format!("point clouds not fused: {e}");
                self.publish_status(State::Rejected, &reason, None, true, now_s, stamp, out);
                return Inference::Done { published: false };
            }
        };
        drop(parts);
        self.status.latency_decode_ms = t0.elapsed().as_secs_f32() * 1e3;
        self.publish_status(
            State::Inferring,
            if triggered { "inferring (triggered)" } else { "inferring" },
            None,
            false,
            now_s,
            stamp,
            out,
        );
        let proprio = Proprioception {
            tcp_in_base: self.arm.tcp_in_base_link(&joints.q),
            gripper_open: gripper,
        };
        let Some(episode) = self.machine.episode().cloned() else {
            return Inference::Done { published: false };
        };
        let obs =
            Observation { cloud: &cloud, instruction: &episode.instruction, proprio: &proprio };
        let proposal = match self.policy.act(&obs) {
            Ok(p) => p,
            Err(e) => {
                self.publish_status(
                    State::Rejected,
                    &format!("policy: {e}"),
                    None,
                    true,
                    now_s,
                    stamp,
                    out,
                );
                return Inference::Done { published: false };
            }
        };
        let t_safety = Instant::now();
        let checker = crate::core::safety::Checker::new(
            &self.safety,
            self.bounds,
            &self.arm.closed_form,
            joints.q,
            &cloud.xyz,
        );
        let chosen = match first_safe_checked(&proposal.candidates, &checker, &self.nudge) {
            Ok(ch) => (
                ch.index,
                Candidate { position: ch.position, ..ch.candidate.clone() },
                ch.nudged_m,
                ch.best_refusal,
            ),
            Err(refusal) => {
                self.status.latency_encode_ms = proposal.timing.encode_ms;
                self.status.latency_sample_ms = proposal.timing.sample_ms;
                let (n, check) = (proposal.candidates.len(), refusal.check());
                let reason = format!(
                    "no safe candidate among {n}: best one failed the {check} check: {refusal}"
                );
                self.publish_status(State::Rejected, &reason, None, true, now_s, stamp, out);
                return Inference::Done { published: false };
            }
        };
        drop(checker);
        let (idx, c, nudged_m, best_refusal) = chosen;
        let safety_ms = t_safety.elapsed().as_secs_f32() * 1e3;
        let (gripper_open, collision) = if idx == 0 {
            (proposal.gripper_open, proposal.collision_avoidance)
        } else {
            (c.gripper_open_prob >= 0.5, c.collision_prob >= 0.5)
        };
        self.sequence += 1;
        let header = Header {
            stamp: Time::from_nanos(cloud.stamp_ns),
            frame_id: self.params.base_frame.clone(),
        };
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
        if idx != 0 || nudged_m > 0.0 {
            shown.chosen = c.clone();
            shown.gripper_open = gripper_open;
            shown.collision_avoidance = collision;
        }
        if let Err(e) = out.action(&action) {
            self.publish_status(
                State::Error,
                &format!("publishing the action failed: {e}"),
                None,
                true,
                now_s,
                stamp,
                out,
            );
            return Inference::Done { published: false };
        }
        let total_ms = waited_ms + t0.elapsed().as_secs_f32() * 1e3;
        out.target_pose(&PoseStamped {
            header: header.clone(),
            pose: pose_msg(c.position, c.orientation_xyzw),
        });
        out.markers(&proposal_markers(&header, &shown, self.params.publish_candidates));
        self.status.latency_encode_ms = proposal.timing.encode_ms + proposal.timing.prepare_ms;
        self.status.latency_sample_ms = proposal.timing.sample_ms;
        self.status.latency_safety_ms = safety_ms;
        self.status.latency_total_ms = total_ms;
        self.status.last_action_sequence = self.sequence;
        let nudged = if nudged_m > 0.0 {
            format!(", nudged {:.1} mm clear of a collision", nudged_m * 1e3)
        } else {
            String::new()
        };
        let fallback = match (idx, &best_refusal) {
            (0, Some(r)) if nudged_m > 0.0 => format!(" (best candidate{nudged}: {r})"),
            (0, _) => String::new(),
            (_, Some(r)) => format!(" (candidate {idx}{nudged}: better ones failed safety checks; the best failed the {} check: {r})", r.check()),
            (_, None) => format!(" (candidate {idx}{nudged}: better ones failed safety checks)"),
        };
        let reason = format!(
            "action {} for episode {} keyframe {}: ({:.3}, {:.3}, {:.3}) gripper {} confidence {:.2}{}",
            self.sequence, episode.id, episode.keyframes, c.position[0], c.position[1], c.position[2],
            if gripper_open { "open" } else { "closed" }, proposal.confidence, fallback
        );
        info!(total_ms, "{reason}");
        self.publish_status(
            State::ActionPublished,
            &reason,
            Some(episode.keyframes + 1),
            true,
            now_s,
            stamp,
            out,
        );
        Inference::Done { published: true }
    }

    #[allow(clippy::too_many_arguments)]
    fn publish_status(
        &mut self,
        state: State,
        reason: &str,
        keyframes: Option<u32>,
        log_change: bool,
        now_s: f64,
        stamp: Time,
        out: &mut dyn Outputs,
    ) {
        if log_change
            && reason != self.last_reason
            && matches!(state, State::Rejected | State::Error)
        {
            warn!("{}: {reason}", state.name());
        }
        let ep = self.machine.episode();
        self.status.header = Header { stamp, frame_id: self.params.base_frame.clone() };
        self.status.state = state as u8;
        self.status.state_name = state.name().to_string();
        self.status.reason =
            if self.untrained { format!("[UNTRAINED] {reason}") } else { reason.to_string() };
        self.status.instruction = ep.map(|e| e.instruction.clone()).unwrap_or_default();
        self.status.episode_id = ep.map_or(0, |e| e.id);
        self.status.keyframes_in_episode =
            keyframes.unwrap_or_else(|| ep.map_or(0, |e| e.keyframes));
        out.status(&self.status);
        self.last_status_at_s = Some(now_s);
        self.last_reason = reason.to_string();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn several_cameras_are_seen_as_their_oldest_cloud_and_each_must_be_new() {
        let msg = |stamp_ns| PointCloud2 {
            header: Header { stamp: Time::from_nanos(stamp_ns), frame_id: "base_link".into() },
            ..PointCloud2::default()
        };
        let topics = vec!["/front/points".to_string(), "/left/points".to_string()];
        let (a, b) = (msg(100), msg(130));
        // One camera: its cloud, no name (the reasons stay as they were).
        assert_eq!(oldest_cloud(&[Some((&a, 5.0))], &topics[..1], &[]), (Some((100, 5.0)), None));
        // A camera without a cloud: none, and that camera is named.
        let missing = oldest_cloud(&[Some((&a, 5.0)), None], &topics, &[]);
        assert_eq!(missing, (None, Some("/left/points".into())));
        // Both: the oldest stamp and the oldest receipt, that camera named.
        let both = oldest_cloud(&[Some((&a, 5.0)), Some((&b, 4.0))], &topics, &[]);
        assert_eq!(both, (Some((100, 4.0)), Some("/left/points".into())));
        // After a decision on (100, 130), a new front cloud alone is not new: the stamp shown is
        // the last decision's, and the camera still to send is named.
        let c = msg(200);
        let used = [100, 130];
        let half = oldest_cloud(&[Some((&c, 6.0)), Some((&b, 4.0))], &topics, &used);
        assert_eq!(half, (Some((100, 4.0)), Some("/left/points".into())));
        let d = msg(210);
        let new = oldest_cloud(&[Some((&c, 6.0)), Some((&d, 6.1))], &topics, &used);
        assert_eq!(new, (Some((200, 6.0)), Some("/front/points".into())));
    }

    #[test]
    fn several_cameras_wait_a_bounded_time_for_clouds_of_the_same_moment() {
        let msg = |stamp_s: f64| PointCloud2 {
            header: Header {
                stamp: Time::from_nanos((stamp_s * 1e9) as i64),
                frame_id: "base_link".into(),
            },
            ..PointCloud2::default()
        };
        let topics = vec!["/front/points".to_string(), "/left/points".to_string()];
        let (front, left_old, left) = (msg(10.0), msg(9.5), msg(10.0));
        // The front cloud of a frame, the left one of the frame before: wait, naming the left.
        let behind =
            camera_behind(&[Some((&front, 20.0)), Some((&left_old, 19.5))], &topics, 0.1, 20.02);
        let reason = behind.expect("waits for the left camera");
        assert!(reason.contains("/left/points") && reason.contains("cloud.sync_s"), "{reason}");
        // Not longer than cloud.sync_s after the newest cloud's receipt.
        assert_eq!(
            camera_behind(&[Some((&front, 20.0)), Some((&left_old, 19.5))], &topics, 0.1, 20.11),
            None
        );
        // Stamps within the tolerance, one camera, no wait asked, or a camera without a cloud: none.
        assert_eq!(
            camera_behind(&[Some((&front, 20.0)), Some((&left, 20.01))], &topics, 0.1, 20.02),
            None
        );
        assert_eq!(
            camera_behind(&[Some((&front, 20.0)), Some((&msg(9.95), 19.95))], &topics, 0.1, 20.0),
            None
        );
        assert_eq!(camera_behind(&[Some((&front, 20.0))], &topics[..1], 0.1, 20.0), None);
        assert_eq!(
            camera_behind(&[Some((&front, 20.0)), Some((&left_old, 19.5))], &topics, 0.0, 20.0),
            None
        );
        assert_eq!(camera_behind(&[Some((&front, 20.0)), None], &topics, 0.1, 20.0), None);
    }

    #[test]
    fn reasons_that_differ_only_in_their_numbers_are_one_kind() {
        assert!(same_kind(
            "latest point cloud is stale: 2.31 s old (limit 2.00 s)",
            "latest point cloud is stale: 12.05 s old (limit 2.00 s)"
        ));
        assert!(!same_kind("no point cloud received yet", "no joint states received yet"));
        assert!(!same_kind(
            "latest point cloud is stale: 2.31 s old",
            "joint states are stale: 2.31 s old"
        ));
    }
}
