//! Drives the node's core ([`crate::logic::node::core::NodeCore`]: the same state machine, staleness
//! rules, policy and safety checks as the live node) with a bag's messages in bag time.
//!
//! The clock is the bag's log time: a message "arrives" at its log time, and after each one the
//! core decides, as the live worker does after every wake-up. Inference takes no bag time (the
//! next message is fed only after it), so every decision sees exactly the inputs logged before
//! it; latencies are measured in wall time and reported beside. Outputs (actions, target poses,
//! statuses) are stamped and logged at the bag time of the decision. Markers are not written.

use std::path::{Path, PathBuf};
use std::time::Instant;

use tracing::{info, warn};

use crate::adapters::bag::{Bag, BagError, BagWriter, RawMessage, TopicId};
use crate::adapters::extract::{joint_frame, EXPERT_TOPIC};
use crate::core::frames::TfBuffer;
use crate::core::policy::Policy;
use crate::logic::data::keyframes::JointFrame;
use crate::logic::node::core::{Inputs, NodeCore, Outputs, PublishError, State};
use crate::logic::node::inputs::JointTracker;
use crate::logic::node::params::NodeParams;
use crate::msgs::convert::insert_tf_message;
use crate::msgs::tf::{TfMessage, TOPIC_TF, TOPIC_TF_STATIC};
use crate::msgs::{
    Empty, JointState, KeyframeAction, MarkerArray, PointCloud2, PolicyStatus, PoseStamped,
    StringMsg, Time,
};

use super::ReplayError;

/// Latency split of one published action (ms, wall clock), from the status that followed it.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct Latency {
    pub decode_ms: f32,
    pub encode_ms: f32,
    pub sample_ms: f32,
    pub safety_ms: f32,
    /// Bag-time wait from the cloud's arrival to the decision + the wall time of the inference.
    pub total_ms: f32,
}

/// An action the core published during replay.
#[derive(Debug, Clone, PartialEq)]
pub struct ReplayedAction {
    pub action: KeyframeAction,
    /// Bag time of the decision (ns).
    pub decided_ns: i64,
    pub latency: Latency,
}

/// Everything a replay produced, for the report.
#[derive(Debug, Default)]
pub struct ReplayRun {
    pub bag: PathBuf,
    pub policy: String,
    pub actions: Vec<ReplayedAction>,
    /// (bag time ns, reason) of each rejection (unsafe candidates, undecodable cloud, ...).
    pub rejections: Vec<(i64, String)>,
    pub statuses: u64,
    /// Demonstration joint frames (for keyframes) and the expert's keyframes, when present.
    pub frames: Vec<JointFrame>,
    pub experts: Vec<(i64, KeyframeAction)>,
    /// Messages that could not be decoded (skipped, as DDS would drop them).
    pub skipped: Vec<String>,
    /// Bag faults met (truncated file, corrupt chunk): the messages before them were replayed.
    pub faults: Vec<String>,
    pub messages: u64,
    pub bytes: u64,
    pub first_ns: i64,
    pub bag_seconds: f64,
    pub wall_seconds: f64,
    pub out_bag: Option<PathBuf>,
}

struct BagOutputs {
    writer: Option<(BagWriter, [TopicId; 3])>,
    now_ns: i64,
    actions: Vec<ReplayedAction>,
    rejections: Vec<(i64, String)>,
    statuses: u64,
    error: Option<BagError>,
}

impl BagOutputs {
    /// Writes `msg` to the output bag (if any); the first write error is kept for the run's
    /// result, and returned for the core to report.
    fn log<T: crate::msgs::RosType>(&mut self, which: usize, msg: &T) -> Result<(), PublishError> {
        let Some((w, ids)) = self.writer.as_mut() else { return Ok(()) };
        w.write(ids[which], self.now_ns, msg).map_err(|e| {
            let reason = PublishError(e.to_string());
            self.error.get_or_insert(e);
            reason
        })
    }
}

impl Outputs for BagOutputs {
    fn action(&mut self, action: &KeyframeAction) -> Result<(), PublishError> {
        self.log(0, action)?;
        self.actions.push(ReplayedAction {
            action: action.clone(),
            decided_ns: self.now_ns,
            latency: Latency::default(),
        });
        Ok(())
    }
    fn target_pose(&mut self, pose: &PoseStamped) {
        // A failed write is kept in `self.error` and ends the replay with it.
        let _ = self.log(2, pose);
    }
    fn markers(&mut self, _markers: &MarkerArray) {}
    fn status(&mut self, status: &PolicyStatus) {
        // As for the target pose: the error is kept in `self.error`.
        let _ = self.log(1, status);
        self.statuses += 1;
        if status.state == State::ActionPublished as u8 {
            if let Some(a) = self.actions.last_mut() {
                a.latency = Latency {
                    decode_ms: status.latency_decode_ms,
                    encode_ms: status.latency_encode_ms,
                    sample_ms: status.latency_sample_ms,
                    safety_ms: status.latency_safety_ms,
                    total_ms: status.latency_total_ms,
                };
            }
        } else if status.state == State::Rejected as u8 || status.state == State::Error as u8 {
            self.rejections.push((self.now_ns, status.reason.clone()));
        }
    }
}

/// Replays `bag` through the node's core with `policy`; writes actions, statuses and target
/// poses to a new bag at `out` when given. Topic names come from `params`.
pub fn run(
    params: &NodeParams,
    policy: Box<dyn Policy>,
    bag_path: &Path,
    out: Option<&Path>,
) -> Result<ReplayRun, ReplayError> {
    let start = Instant::now();
    let bag = Bag::open(bag_path)?;
    let mut points_present = Vec::with_capacity(params.cloud_topics.len());
    for topic in &params.cloud_topics {
        points_present.push((topic, bag.check_type::<PointCloud2>(topic)?));
    }
    bag.check_type::<JointState>(&params.topic_joint_states)?;
    let has_instruction = bag.check_type::<StringMsg>(&params.topic_instruction)?;
    bag.check_type::<Empty>(&params.topic_trigger)?;
    bag.check_type::<KeyframeAction>(EXPERT_TOPIC)?;
    points_present.push((&params.topic_instruction, has_instruction));
    for (topic, present) in points_present {
        if !present {
            return Err(BagError::MissingTopic {
                path: bag.path.clone(),
                topic: topic.clone(),
                available: bag.topics().map(|t| t.name.clone()).collect(),
            }
            .into());
        }
    }
    let writer = match out {
        Some(dir) => {
            let mut w = BagWriter::create(dir)?;
            let ids = [
                w.add_topic::<KeyframeAction>(&params.topic_action)?,
                w.add_topic::<PolicyStatus>(&params.topic_status)?,
                w.add_topic::<PoseStamped>(&params.topic_target_pose)?,
            ];
            Some((w, ids))
        }
        None => None,
    };
    // A bag holds no executor for the replayed actions (a recorded bridge's statuses answer the
    // recorded actions): the core decides as a node that does not wait for results.
    let mut core_params = params.clone();
    if !core_params.topic_execution_status.is_empty() {
        info!(
            "replay does not wait for execution results ({} is not replayed): as with topics.execution_status ''",
            core_params.topic_execution_status
        );
        core_params.topic_execution_status.clear();
    }
    let mut core = NodeCore::new(core_params, policy)?;
    let mut outs = BagOutputs {
        writer,
        now_ns: 0,
        actions: Vec::new(),
        rejections: Vec::new(),
        statuses: 0,
        error: None,
    };
    let mut run = ReplayRun {
        bag: bag_path.to_path_buf(),
        policy: core.policy_description().to_string(),
        ..ReplayRun::default()
    };

    let mut topics: Vec<&str> = params.cloud_topics.iter().map(String::as_str).collect();
    topics.extend([
        params.topic_joint_states.as_str(),
        params.topic_instruction.as_str(),
        params.topic_trigger.as_str(),
        EXPERT_TOPIC,
        TOPIC_TF,
        TOPIC_TF_STATIC,
    ]);
    let mut stream = bag.stream(Some(&topics));
    let mut joints = JointTracker::new(params);
    // As the live node: the history it would keep, filled in the bag's order.
    let mut transforms = TfBuffer::new(params.tf_history_s);
    // The newest cloud of each camera, in the order of topics.points.
    let mut clouds: Vec<Option<(PointCloud2, f64)>> = vec![None; params.cloud_topics.len()];
    let mut first_ns: Option<i64> = None;
    let mut last_ns = 0i64;
    let skip = |run: &mut ReplayRun, m: &RawMessage, e: BagError| {
        warn!("skipping a message: {e}");
        run.skipped.push(format!("{} at {}: {e}", m.topic, m.at));
    };
    for item in stream.by_ref() {
        let m = match item {
            Ok(m) => m,
            Err(e) => {
                warn!("bag fault: {e}");
                run.faults.push(e.to_string());
                continue;
            }
        };
        run.messages += 1;
        let t0 = *first_ns.get_or_insert(m.log_time_ns);
        last_ns = last_ns.max(m.log_time_ns);
        let now_s = (m.log_time_ns - t0) as f64 * 1e-9;
        let stamp = Time::from_nanos(m.log_time_ns);
        outs.now_ns = m.log_time_ns;
        if let Some(k) = params.cloud_topics.iter().position(|t| *t == m.topic) {
            match m.decode::<PointCloud2>(&bag) {
                Ok(c) => {
                    let reset = clouds[k].as_ref().is_some_and(|(old, _)| {
                        c.header.stamp.to_nanos() < old.header.stamp.to_nanos()
                    });
                    if reset {
                        core.on_cloud_clock_reset();
                    }
                    clouds[k] = Some((c, now_s));
                }
                Err(e) => skip(&mut run, &m, e),
            }
        } else if m.topic == params.topic_joint_states {
            match m.decode::<JointState>(&bag) {
                Ok(js) => {
                    joints.on_joint_state(&js, now_s, params);
                    if let Some(f) = joint_frame(&js, m.log_time_ns, params, run.frames.last()) {
                        run.frames.push(f);
                    }
                }
                Err(e) => skip(&mut run, &m, e),
            }
        } else if m.topic == params.topic_instruction {
            match m.decode::<StringMsg>(&bag) {
                Ok(s) => core.on_instruction(&s.data, now_s, stamp, &mut outs),
                Err(e) => skip(&mut run, &m, e),
            }
        } else if m.topic == params.topic_trigger {
            core.on_trigger();
        } else if m.topic == TOPIC_TF || m.topic == TOPIC_TF_STATIC {
            match m.decode::<TfMessage>(&bag) {
                Ok(tf) => {
                    for e in insert_tf_message(&mut transforms, &tf, m.topic == TOPIC_TF_STATIC) {
                        warn!("{}: {e}", m.topic);
                    }
                }
                Err(e) => skip(&mut run, &m, e),
            }
            continue;
        } else if m.topic == EXPERT_TOPIC {
            match m.decode::<KeyframeAction>(&bag) {
                Ok(k) => run.experts.push((m.log_time_ns, k)),
                Err(e) => skip(&mut run, &m, e),
            }
            // The expert's topic is not a node input: no decision on it.
            continue;
        }
        let latest: Vec<Option<(&PointCloud2, f64)>> =
            clouds.iter().map(|c| c.as_ref().map(|(c, t)| (c, *t))).collect();
        let inputs = Inputs { now_s, stamp, clouds: &latest, joints: &joints, tf: &transforms };
        core.tick(&inputs, &mut outs);
        if let Some(e) = outs.error.take() {
            return Err(ReplayError::Write(e));
        }
    }
    run.bytes = stream.bytes_read();
    run.first_ns = first_ns.unwrap_or(0);
    run.bag_seconds = (last_ns - run.first_ns) as f64 * 1e-9;
    if let Some((w, _)) = outs.writer.take() {
        run.out_bag = Some(w.finish().map_err(ReplayError::Write)?);
    }
    run.actions = outs.actions;
    run.rejections = outs.rejections;
    run.statuses = outs.statuses;
    run.wall_seconds = start.elapsed().as_secs_f64();
    Ok(run)
}
