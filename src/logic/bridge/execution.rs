//! The bridge's execution without DDS and without a clock of its own: which action runs, on
//! which inputs, through check → plan → time ([`BridgeCore::prepare`]) → the controller →
//! monitoring → arrival → the gripper, and the status of each step.
//!
//! The live bridge (`crate::adapters::ros::bridge_node`) feeds it the inputs with their receipt
//! times and calls [`ExecutionCore::tick`] in a loop, all in seconds on its own clock; the
//! core sends trajectories, stops, gripper commands and statuses through a [`TrajectorySink`]
//! and reads the controller's answers from it. Nothing here sleeps or reads a clock.
//!
//! Refused before anything moves (each failure is a [`Failure`] whose `check` names it):
//! - while paused (`paused`); an untrained action unless `execution.execute_untrained`
//!   (`untrained`); one not in `base_frame` (`frame`);
//! - a sequence that does not increase within its episode: a duplicate, or a replayed bag
//!   (`sequence`);
//! - an action whose stamp (its observation) is further than `execution.max_action_age_s` from
//!   the newest joint state's stamp, either way (`age`): both stamps come from the cell's
//!   clock, so this holds in simulated time at any rate, and for bag replays;
//! - an action that arrives while another waits to start replaces it (`superseded`): both were
//!   decided from the same unmoved arm, and the newer saw the fresher scene;
//! - the cloud must be fresh (`staleness.cloud_s`) and received at least
//!   `execution.cloud_settle_s` after the last motion ended (one taken while the arm moved
//!   shows it elsewhere); the core waits up to `staleness.cloud_s` for one, then goes on
//!   without a cloud, which only actions without collision checks may (`cloud`);
//! - the joint states must be fresh (`staleness.joint_states_s`, `joint_states`), and within
//!   `execution.start_tolerance_rad` of the trajectory's start when it is sent (`start_state`).
//!
//! Stopped while the arm moves (topic: a hold trajectory, see [`hold_trajectory`]; action: the
//! goal is cancelled and the controller holds), with `stop_latency_ms` in the failed status:
//! - joint states older than `staleness.joint_states_s` (`joint_states_stale`);
//! - the arm further than `execution.path_tolerance_rad` from the trajectory at the joint
//!   state's time, allowing it to lag by up to `execution.path_lag_s` (`path_tolerance`);
//! - an obstacle from a cloud received during the motion within the clearance of the
//!   remaining path (`scene`, with `execution.scene_monitoring`);
//! - not at the goal (topic) or no result (action) by duration × `execution.duration_scaling`
//!   + `execution.arrival_timeout_s` (`duration`);
//! - `~/pause` or the stop topic (`paused`), shutdown (`shutdown`), a panic (`panic`).
//!
//! Arrived when every joint is within `execution.goal_tolerance_rad` of the goal, judged on
//! joint states received after the motion started (with the action interface: after the
//! controller's success, within `arrival_timeout_s`, else `arrival`). Then the gripper
//! command; when it changes the gripper, wait until the gripper joint reaches it, or stalls for
//! [`GRIPPER_STALL_S`] (an object), at most `execution.gripper_time_s`. Done reports the TCP
//! error of the arm at the end against the commanded TCP and the largest path deviation.

use std::sync::Arc;

use thiserror::Error;
use tracing::{debug, info, warn};

use super::params::BridgeParams;
use super::status::{
    ArrivalError, BridgeState, BridgeStatus, ControllerError, DoneInfo, Failure, PlanInfo, Refused,
    StopInfo, Stopped,
};
use super::{BridgeCore, Execution, Target};
use crate::core::cloud::CloudReduction;
use crate::core::frames::TfBuffer;
use crate::core::kinematics::ur::{arm_joints, UR_JOINT_NAMES};
use crate::core::planning::scene::CollisionWorld;
use crate::core::planning::timing::TrajPoint;
use crate::logic::cloud_input::{cloud_in_frame, CloudInputError};
use crate::logic::halt::Halt;
pub use crate::logic::halt::ResumeError;
use crate::msgs::control::{duration_from_secs, JointTrajectory, JointTrajectoryPoint};
use crate::msgs::convert::insert_tf_message;
use crate::msgs::tf::TfMessage;
use crate::msgs::{Header, JointState, KeyframeAction, PointCloud2};

/// A gripper joint that moves less than this fraction of its range for this long has stalled
/// (closed on an object) (s).
pub const GRIPPER_STALL_S: f64 = 0.3;
/// Seconds between idle (and paused) statuses.
pub const IDLE_PERIOD_S: f64 = 1.0;
/// A cloud received during the motion shows the arm where it was up to this long before its
/// receipt (capture, transport): the scene monitor filters the robot out at the trajectory's
/// configurations over that window (s).
pub const CAPTURE_WINDOW_S: f64 = 0.3;

/// A trajectory for the controller.
#[derive(Debug, Clone, PartialEq)]
pub struct TrajectoryCommand {
    /// Joints by name; the first point is after t = 0 (the arm's current joints are the start).
    pub trajectory: JointTrajectory,
    pub duration_s: f64,
    /// For a FollowJointTrajectory goal: per-joint goal tolerance and goal_time_tolerance.
    pub goal_tolerance_rad: f64,
    pub goal_time_tolerance_s: f64,
}

/// What became of a trajectory handed to the sink.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Dispatch {
    /// It went out and runs from now (a topic).
    Started,
    /// It was offered to the controller, whose answer comes as [`ControllerEvent`]s (an action).
    AwaitingAcceptance,
}

/// A message that did not go out, with its publisher's reason.
#[derive(Debug, Clone, PartialEq, Error)]
#[error("{reason}")]
pub struct SendError {
    pub reason: String,
}

impl SendError {
    pub fn new(reason: impl std::fmt::Display) -> Self {
        Self { reason: reason.to_string() }
    }
}

/// The controller's answers about the trajectory last sent ([`Dispatch::AwaitingAcceptance`]).
#[derive(Debug, Clone, PartialEq)]
pub enum ControllerEvent {
    Accepted,
    /// The goal succeeded (the core then confirms the arrival from joint states).
    Succeeded,
    /// Not found, no answer in time, rejected, or a failed result.
    Failed(ControllerError),
}

/// What a stop did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StopReport {
    /// `hold_trajectory` (topic) or `goal_cancel` (action).
    pub stopped_by: &'static str,
    /// From `cause_s` to the stop's publication, on the caller's clock (s).
    pub latency_s: f64,
}

/// Where the core's commands go: the controller (topic or action), the gripper, the status.
pub trait TrajectorySink {
    fn send_trajectory(&mut self, command: &TrajectoryCommand) -> Result<Dispatch, SendError>;
    /// Stops the arm: on the topic by publishing `hold` (JointTrajectoryController rejects an
    /// empty trajectory, so a one-point hold is what stops it), on the action by cancelling
    /// the goal in progress (the controller then holds). `cause_s` is when the reason for the
    /// stop was received, on the caller's clock.
    fn stop(&mut self, hold: &JointTrajectory, cause_s: f64) -> StopReport;
    fn send_gripper(&mut self, command: f64) -> Result<(), SendError>;
    fn status(&mut self, status: &BridgeStatus);
    /// The controller's next answer, if one came.
    fn poll_controller(&mut self) -> Option<ControllerEvent>;
}

/// What the caller should do after [`ExecutionCore::tick`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Next {
    /// Tick again at once (a step was announced and the next one is due).
    Now,
    /// Tick again when an input arrives or after a short poll period.
    Wait,
}

#[derive(Debug, Clone, Copy, PartialEq)]
struct Joints {
    q: [f64; 6],
    /// Gripper joint position, when the message has it.
    finger: Option<f64>,
    /// The message's header stamp (ns, the cell's clock).
    stamp_ns: i64,
    received_s: f64,
}

/// An action past planning.
struct Run {
    sequence: u64,
    target: Target,
    /// The gripper joint when the action started.
    finger: Option<f64>,
    ex: Execution,
    info: PlanInfo,
    /// When the trajectory started (topic: sent; action: accepted).
    started_s: f64,
    path_error_max_rad: f64,
}

enum Phase {
    Idle,
    AwaitingCloud {
        action: KeyframeAction,
        give_up_s: f64,
    },
    Planning {
        sequence: u64,
        target: Target,
        q_now: [f64; 6],
        finger: Option<f64>,
        xyz: Vec<[f32; 3]>,
    },
    Dispatching {
        run: Box<Run>,
        planned_from_s: f64,
    },
    AwaitingAcceptance {
        run: Box<Run>,
    },
    AwaitingResult {
        run: Box<Run>,
        deadline_s: f64,
        budget_s: f64,
    },
    Arriving {
        run: Box<Run>,
        since_s: f64,
        deadline_s: f64,
        duration_s: f64,
        /// After the controller's success (action): a miss is `arrival`, not `duration`.
        confirming: bool,
    },
    Gripper {
        run: Box<Run>,
        command: f64,
        start_s: f64,
        end_s: f64,
        last: Option<(f64, f64)>,
    },
}

enum Step {
    /// Go on with this phase in the same tick.
    Go(Phase),
    /// Stay here until the next tick.
    Stay(Phase),
    /// Next tick at once.
    Yield(Phase),
}

/// Why the motion must stop, and when its cause was received.
struct StopCause {
    failure: Failure,
    cause_s: f64,
}

/// The bridge's execution state machine.
pub struct ExecutionCore {
    params: BridgeParams,
    core: BridgeCore,
    joints: Option<Joints>,
    cloud: Option<(Arc<PointCloud2>, f64)>,
    /// A cloud received while the arm moves, for the scene monitor.
    monitor_cloud: Option<(Arc<PointCloud2>, f64)>,
    /// `/tf` and `/tf_static`: clouds in a camera frame are moved into base_frame along them.
    transforms: TfBuffer,
    pending: Option<KeyframeAction>,
    /// `(replaced, by)` sequences not yet reported.
    superseded: Vec<(u64, u64)>,
    /// The newest `(episode_id, sequence)` taken from the input.
    last_sequence: Option<(u32, u64)>,
    halt: Halt,
    /// A pause or stop received at this time that the phase has not yet acted on.
    halt_pending_s: Option<f64>,
    phase: Phase,
    /// When the last trajectory (or gripper motion) ended.
    last_motion_end_s: Option<f64>,
    last_idle_s: Option<f64>,
}

impl ExecutionCore {
    pub fn new(params: BridgeParams, core: BridgeCore) -> Self {
        let transforms = TfBuffer::new(params.tf_history_s);
        Self {
            params,
            core,
            joints: None,
            cloud: None,
            monitor_cloud: None,
            transforms,
            pending: None,
            superseded: Vec::new(),
            last_sequence: None,
            halt: Halt::default(),
            halt_pending_s: None,
            phase: Phase::Idle,
            last_motion_end_s: None,
            last_idle_s: None,
        }
    }

    /// The state of the action in progress (idle or paused when none).
    pub fn state(&self) -> BridgeState {
        match self.phase {
            Phase::Idle if self.paused() => BridgeState::Paused,
            Phase::Idle => BridgeState::Idle,
            Phase::AwaitingCloud { .. } | Phase::Planning { .. } | Phase::Dispatching { .. } => {
                BridgeState::Planning
            }
            Phase::AwaitingAcceptance { .. }
            | Phase::AwaitingResult { .. }
            | Phase::Arriving { .. } => BridgeState::Executing,
            Phase::Gripper { .. } => BridgeState::Gripper,
        }
    }

    /// The arm joints of the newest usable joint state (kept through a panic that lost the
    /// action in progress).
    pub fn last_joints(&self) -> Option<[f64; 6]> {
        self.joints.map(|j| j.q)
    }

    /// Whether a pause or the stop topic holds the bridge.
    pub fn paused(&self) -> bool {
        self.halt.is_paused()
    }

    /// Whether a trajectory may be moving the arm (sent and neither arrived nor stopped).
    pub fn moving(&self) -> bool {
        matches!(
            self.phase,
            Phase::AwaitingAcceptance { .. }
                | Phase::AwaitingResult { .. }
                | Phase::Arriving { .. }
        )
    }

    /// An action received at `_at_s`: waits for the one in progress; replaces one that waits.
    pub fn on_action(&mut self, action: KeyframeAction, _at_s: f64) {
        let by = action.sequence;
        if let Some(old) = self.pending.replace(action) {
            self.superseded.push((old.sequence, by));
        }
    }

    /// A joint state received at `at_s`; ones without the six arm joints, each once and finite,
    /// are ignored.
    pub fn on_joint_state(&mut self, msg: &JointState, at_s: f64) {
        let gripper = &self.params.gripper_joint;
        let finger = msg
            .name
            .iter()
            .position(|n| !gripper.is_empty() && n == gripper)
            .and_then(|k| msg.position.get(k).copied())
            .filter(|v| v.is_finite());
        match arm_joints(&msg.name, &msg.position) {
            Ok(q) => {
                let stamp_ns = msg.header.stamp.to_nanos();
                self.joints = Some(Joints { q, finger, stamp_ns, received_s: at_s })
            }
            Err(e) => debug!("joint state ignored: {e}"),
        }
    }

    /// A tf2_msgs/TFMessage from `/tf`, or `/tf_static` when `is_static`.
    pub fn on_tf(&mut self, msg: &TfMessage, is_static: bool) {
        for e in insert_tf_message(&mut self.transforms, msg, is_static) {
            warn!("transform refused: {e}");
        }
    }

    /// A cloud received at `at_s` (decoded when an action or the scene monitor uses it).
    pub fn on_cloud(&mut self, cloud: Arc<PointCloud2>, at_s: f64) {
        if self.moving() && self.params.scene_monitoring {
            self.monitor_cloud = Some((cloud.clone(), at_s));
        }
        self.cloud = Some((cloud, at_s));
    }

    /// The stop topic's value, received at `at_s`: true stops the motion and pauses; false
    /// releases the signal, and the bridge stays paused until [`ExecutionCore::resume`].
    pub fn on_stop_signal(&mut self, stop: bool, at_s: f64) {
        if self.halt.on_stop_signal(stop) {
            warn!("stop signal: stopping and pausing");
            self.halt_pending_s = Some(at_s);
        }
    }

    /// `~/pause` received at `at_s`: stops the motion; nothing runs until `~/resume`.
    pub fn pause(&mut self, reason: &str, at_s: f64) {
        if self.halt.pause(reason) {
            warn!("paused: {reason}");
        }
        self.halt_pending_s = Some(at_s);
    }

    /// `~/resume`: ends the pause unless the stop topic still says stop.
    pub fn resume(&mut self) -> Result<(), ResumeError> {
        if self.halt.resume()? {
            info!("resumed");
            self.last_idle_s = None;
        }
        Ok(())
    }

    fn halt_reason(&self) -> String {
        self.halt.reason()
    }

    /// Advances the action in progress, or starts the next, as of `now_s`.
    pub fn tick(&mut self, now_s: f64, sink: &mut dyn TrajectorySink) -> Next {
        self.report_superseded(sink);
        if let Some(at_s) = self.halt_pending_s.take() {
            let reason = self.halt_reason();
            self.abort(Failure::Stopped(Stopped::Paused(reason.clone())), at_s, now_s, sink);
            sink.status(&BridgeStatus::new(BridgeState::Paused, 0).with_reason(reason));
            self.last_idle_s = Some(now_s);
        }
        loop {
            let phase = std::mem::replace(&mut self.phase, Phase::Idle);
            match self.step(phase, now_s, sink) {
                Step::Go(p) => self.phase = p,
                Step::Stay(p) => {
                    self.phase = p;
                    return Next::Wait;
                }
                Step::Yield(p) => {
                    self.phase = p;
                    return Next::Now;
                }
            }
        }
    }

    /// Stops: a trajectory in progress is stopped and its action fails with `shutdown`; a
    /// gripper motion is let finish (done); an action waiting to start is dropped.
    pub fn shutdown(&mut self, now_s: f64, sink: &mut dyn TrajectorySink) {
        self.report_superseded(sink);
        if let Some(a) = self.pending.take() {
            info!(sequence = a.sequence, "shutting down: action not started");
        }
        self.abort(Failure::Shutdown { goal_cancelled: false }, now_s, now_s, sink);
    }

    /// A panic elsewhere in the process: the motion is stopped and the action fails with
    /// `panic`; when nothing runs, a failed status with `panic` says why the bridge exits.
    pub fn panicked(&mut self, message: &str, now_s: f64, sink: &mut dyn TrajectorySink) {
        let sequence = self.sequence_in_progress().unwrap_or(0);
        self.pending = None;
        self.abort(Failure::Panic(message.to_string()), now_s, now_s, sink);
        if sequence == 0 {
            sink.status(&BridgeStatus::failed(0, &Failure::Panic(message.to_string())));
        }
    }

    fn sequence_in_progress(&self) -> Option<u64> {
        match &self.phase {
            Phase::Idle => None,
            Phase::AwaitingCloud { action, .. } => Some(action.sequence),
            Phase::Planning { sequence, .. } => Some(*sequence),
            Phase::Dispatching { run, .. }
            | Phase::AwaitingAcceptance { run }
            | Phase::AwaitingResult { run, .. }
            | Phase::Arriving { run, .. }
            | Phase::Gripper { run, .. } => Some(run.sequence),
        }
    }

    /// Ends the action in progress with `failure` (a moving arm is stopped, `cause_s` being
    /// when the cause was received); a gripper motion is let finish, except for a pause, and
    /// an action waiting to start fails with `paused` when paused.
    fn abort(&mut self, failure: Failure, cause_s: f64, now_s: f64, sink: &mut dyn TrajectorySink) {
        if self.paused() {
            if let Some(a) = self.pending.take() {
                let f = Failure::PausedBeforeExecuting(self.halt_reason());
                self.fail(a.sequence, f, now_s, sink);
            }
        }
        let before = |f: &Failure| match f {
            Failure::Shutdown { .. } => Failure::ShutdownBeforeExecuting,
            Failure::Stopped(Stopped::Paused(r)) => Failure::PausedBeforeExecuting(r.clone()),
            other => other.clone(),
        };
        match std::mem::replace(&mut self.phase, Phase::Idle) {
            Phase::Idle => {}
            Phase::AwaitingCloud { action, .. } => {
                self.fail(action.sequence, before(&failure), now_s, sink)
            }
            Phase::Planning { sequence, .. } => self.fail(sequence, before(&failure), now_s, sink),
            Phase::Dispatching { run, .. } => {
                self.fail(run.sequence, before(&failure), now_s, sink)
            }
            Phase::AwaitingAcceptance { run }
            | Phase::AwaitingResult { run, .. }
            | Phase::Arriving { run, .. } => {
                let cause = StopCause { failure, cause_s };
                let _ = self.stop_run(run, cause, now_s, sink);
            }
            Phase::Gripper { run, command, .. } => {
                if matches!(failure, Failure::Stopped(Stopped::Paused(_)) | Failure::Panic(_)) {
                    self.fail(run.sequence, failure, now_s, sink);
                } else {
                    self.last_motion_end_s = Some(now_s);
                    self.finish(*run, command, now_s, sink);
                }
            }
        }
    }

    fn report_superseded(&mut self, sink: &mut dyn TrajectorySink) {
        for (sequence, by) in std::mem::take(&mut self.superseded) {
            let f = Failure::Superseded { by };
            warn!(sequence, "{f}");
            sink.status(&BridgeStatus::failed(sequence, &f));
        }
    }

    fn fail(&mut self, sequence: u64, failure: Failure, now_s: f64, sink: &mut dyn TrajectorySink) {
        warn!(sequence, "failed ({}): {failure}", failure.check());
        sink.status(&BridgeStatus::failed(sequence, &failure));
        self.last_idle_s = Some(now_s);
    }

    /// Fails the action and goes idle.
    fn failed(
        &mut self,
        sequence: u64,
        failure: Failure,
        now_s: f64,
        sink: &mut dyn TrajectorySink,
    ) -> Step {
        self.fail(sequence, failure, now_s, sink);
        Step::Go(Phase::Idle)
    }

    /// Stops the moving arm, fails the action with the cause and the stop's latency.
    fn stop_run(
        &mut self,
        run: Box<Run>,
        cause: StopCause,
        now_s: f64,
        sink: &mut dyn TrajectorySink,
    ) -> Step {
        let t_s = (now_s - run.started_s).max(0.0);
        let q = self.joints.map_or_else(|| sample(&run.ex.trajectory, t_s).0, |j| j.q);
        let qd = sample(&run.ex.trajectory, t_s).1;
        let hold = hold_trajectory(&q, &qd, self.params.stop_time_s);
        let report = sink.stop(&hold, cause.cause_s);
        self.last_motion_end_s = Some(now_s);
        let mut failure = cause.failure;
        if let Failure::Shutdown { goal_cancelled } = &mut failure {
            *goal_cancelled = report.stopped_by == "goal_cancel";
        }
        let stop =
            StopInfo { stop_latency_ms: report.latency_s * 1e3, stopped_by: report.stopped_by };
        warn!(
            sequence = run.sequence,
            stop_latency_ms = stop.stop_latency_ms,
            "stopped ({}, {}): {failure}",
            failure.check(),
            stop.stopped_by
        );
        sink.status(&BridgeStatus {
            stop: Some(stop),
            ..BridgeStatus::failed(run.sequence, &failure)
        });
        self.last_idle_s = Some(now_s);
        Step::Go(Phase::Idle)
    }

    fn fresh_joints(&self, now_s: f64) -> Option<Joints> {
        self.joints.filter(|j| now_s - j.received_s <= self.params.joint_states_timeout_s)
    }

    /// The newest cloud if it is fresh and was received `cloud_settle_s` after the last motion.
    fn settled_cloud(&self, now_s: f64) -> Option<Arc<PointCloud2>> {
        let (msg, at_s) = self.cloud.as_ref()?;
        let not_before_s = self.last_motion_end_s.map(|t| t + self.params.cloud_settle_s);
        (now_s - at_s <= self.params.cloud_timeout_s && not_before_s.is_none_or(|nb| *at_s >= nb))
            .then(|| msg.clone())
    }

    /// Checks the moving arm: fresh joint states, on the path, no obstacle ahead.
    fn monitor(&mut self, run: &mut Run, now_s: f64) -> Option<StopCause> {
        let limit_s = self.params.joint_states_timeout_s;
        let Some(j) = self.joints else {
            let failure =
                Failure::Stopped(Stopped::JointStatesStale { age_s: f64::INFINITY, limit_s });
            return (now_s - run.started_s > limit_s)
                .then_some(StopCause { failure, cause_s: run.started_s + limit_s });
        };
        let age_s = now_s - j.received_s;
        if age_s > limit_s {
            let failure = Failure::Stopped(Stopped::JointStatesStale { age_s, limit_s });
            return Some(StopCause { failure, cause_s: j.received_s + limit_s });
        }
        if j.received_s > run.started_s {
            let at_s = j.received_s - run.started_s;
            let (k, error_rad) = path_error(&run.ex.trajectory, &j.q, at_s, self.params.path_lag_s);
            run.path_error_max_rad = run.path_error_max_rad.max(error_rad);
            let tolerance_rad = self.params.path_tolerance_rad;
            if error_rad > tolerance_rad {
                let joint = UR_JOINT_NAMES[k];
                let failure = Failure::Stopped(Stopped::PathTolerance {
                    joint,
                    error_rad,
                    tolerance_rad,
                    at_s,
                });
                return Some(StopCause { failure, cause_s: j.received_s });
            }
        }
        let (cloud, at_s) = self.monitor_cloud.take()?;
        if at_s <= run.started_s {
            return None;
        }
        match self.scene_hit(run, &cloud, &j, at_s, now_s) {
            Ok(None) => None,
            Ok(Some(hit)) => {
                Some(StopCause { failure: Failure::Stopped(Stopped::Scene { hit }), cause_s: at_s })
            }
            Err(e) => {
                warn!(sequence = run.sequence, "cloud not monitored: {e}");
                None
            }
        }
    }

    /// The first obstacle of `cloud` (received at `at_s`) along the rest of the run's path.
    fn scene_hit(
        &self,
        run: &Run,
        cloud: &PointCloud2,
        j: &Joints,
        at_s: f64,
        now_s: f64,
    ) -> Result<Option<String>, CloudInputError> {
        // The bridge checks paths against every measured point: no reduction.
        let c = cloud_in_frame(
            cloud,
            &self.params.base_frame,
            &self.transforms,
            &CloudReduction::NONE,
        )?;
        let kin = &self.core.kinematics;
        let traj = &run.ex.trajectory;
        let (t_cloud, t_now) = (at_s - run.started_s, now_s - run.started_s);
        // Where the arm was while the cloud was taken (as planned) and is now (as measured).
        let mut recent: Vec<[f64; 6]> = traj
            .iter()
            .filter(|p| p.t >= t_cloud - CAPTURE_WINDOW_S && p.t <= t_now)
            .map(|p| p.q)
            .collect();
        recent.push(sample(traj, t_cloud - CAPTURE_WINDOW_S).0);
        recent.push(sample(traj, t_cloud).0);
        recent.push(j.q);
        let tcps: Vec<_> = recent.iter().map(|q| kin.tcp_in_base_link(q)).collect();
        let goal_tcp = kin.tcp_in_base_link(&run.ex.goal_q);
        let mut world = CollisionWorld::new(
            &self.core.robot,
            self.core.scene.clone(),
            &c.xyz,
            &j.q,
            &kin.tcp_in_base_link(&j.q),
            &goal_tcp,
        );
        world.filter_robot_at(&recent, &tcps);
        world.allow_target_contact(&run.ex.goal_q);
        if !run.target.collision_avoidance {
            world.allow_gripper_contact();
        }
        let mut rest = vec![j.q];
        rest.extend(traj.iter().filter(|p| p.t > t_now).map(|p| p.q));
        Ok(world
            .path_obstacle_hit(&rest, self.core.planner.check_step_rad)
            .map(|(_, hit)| hit.to_string()))
    }

    fn step(&mut self, phase: Phase, now_s: f64, sink: &mut dyn TrajectorySink) -> Step {
        match phase {
            Phase::Idle => self.start_next(now_s, sink),
            Phase::AwaitingCloud { action, give_up_s } => {
                let cloud = self.settled_cloud(now_s);
                if cloud.is_none() && now_s <= give_up_s {
                    return Step::Stay(Phase::AwaitingCloud { action, give_up_s });
                }
                self.after_cloud(action, cloud, now_s, sink)
            }
            Phase::Planning { sequence, target, q_now, finger, xyz } => {
                match self.core.prepare(&target, &q_now, &xyz) {
                    Ok(ex) => {
                        let info = PlanInfo {
                            method: ex.path.method.name(),
                            waypoints: ex.path.waypoints.len(),
                            planning_ms: 0.0,
                            path_planning_ms: ex.path.planning_time.as_secs_f64() * 1e3,
                            duration_s: ex.trajectory.last().map_or(0.0, |p| p.t),
                            obstacles: ex.obstacles,
                            rrt_iterations: ex.path.rrt.map(|(s, _)| s.iterations),
                            goal_q: ex.goal_q,
                        };
                        let run = Run {
                            sequence,
                            target,
                            finger,
                            ex,
                            info,
                            started_s: now_s,
                            path_error_max_rad: 0.0,
                        };
                        // Planning took from now until the next tick: go on there.
                        Step::Yield(Phase::Dispatching {
                            run: Box::new(run),
                            planned_from_s: now_s,
                        })
                    }
                    Err(e) => self.failed(sequence, Failure::Prepare(e), now_s, sink),
                }
            }
            Phase::Dispatching { mut run, planned_from_s } => {
                run.info.planning_ms = (now_s - planned_from_s).max(0.0) * 1e3;
                if run.ex.trajectory.len() <= 1 {
                    // Already at the goal: only the gripper.
                    return self.start_gripper(run, now_s, sink);
                }
                let Some(j) = self.fresh_joints(now_s) else {
                    return self.failed(run.sequence, Failure::JointStates, now_s, sink);
                };
                let start = run.ex.trajectory[0].q;
                let (k, error_rad) = (0..6)
                    .map(|k| (k, (j.q[k] - start[k]).abs()))
                    .fold((0, 0.0), |a, b| if b.1 > a.1 { b } else { a });
                let tolerance_rad = self.params.start_tolerance_rad;
                if error_rad > tolerance_rad {
                    let joint = UR_JOINT_NAMES[k];
                    let r = Refused::StartState { joint, error_rad, tolerance_rad };
                    return self.failed(run.sequence, Failure::Refused(r), now_s, sink);
                }
                let command = TrajectoryCommand {
                    trajectory: trajectory_msg(&run.ex),
                    duration_s: run.info.duration_s,
                    goal_tolerance_rad: self.params.goal_tolerance_rad,
                    goal_time_tolerance_s: self.params.arrival_timeout_s,
                };
                match sink.send_trajectory(&command) {
                    Err(e) => self.failed(
                        run.sequence,
                        Failure::Publish { what: "trajectory", reason: e.reason },
                        now_s,
                        sink,
                    ),
                    Ok(Dispatch::Started) => {
                        self.executing(&mut run, now_s, sink);
                        let duration_s = run.info.duration_s;
                        Step::Go(Phase::Arriving {
                            run,
                            since_s: now_s,
                            deadline_s: now_s + self.allowed_s(duration_s),
                            duration_s,
                            confirming: false,
                        })
                    }
                    Ok(Dispatch::AwaitingAcceptance) => Step::Go(Phase::AwaitingAcceptance { run }),
                }
            }
            Phase::AwaitingAcceptance { mut run } => match sink.poll_controller() {
                None => Step::Stay(Phase::AwaitingAcceptance { run }),
                Some(ControllerEvent::Failed(e)) => self.controller_failed(&run, e, now_s, sink),
                Some(ControllerEvent::Accepted) => {
                    self.executing(&mut run, now_s, sink);
                    let budget_s =
                        self.allowed_s(run.info.duration_s) + self.params.action_timeout_s;
                    Step::Go(Phase::AwaitingResult { run, deadline_s: now_s + budget_s, budget_s })
                }
                Some(ControllerEvent::Succeeded) => {
                    warn!(
                        sequence = run.sequence,
                        "the controller reported a result before accepting the goal"
                    );
                    self.executing(&mut run, now_s, sink);
                    Step::Go(self.confirm_arrival(run, now_s))
                }
            },
            Phase::AwaitingResult { mut run, deadline_s, budget_s } => {
                if let Some(cause) = self.monitor(&mut run, now_s) {
                    return self.stop_run(run, cause, now_s, sink);
                }
                match sink.poll_controller() {
                    Some(ControllerEvent::Succeeded) => Step::Go(self.confirm_arrival(run, now_s)),
                    Some(ControllerEvent::Failed(e)) => {
                        self.controller_failed(&run, e, now_s, sink)
                    }
                    Some(ControllerEvent::Accepted) => {
                        debug!(sequence = run.sequence, "goal accepted twice");
                        Step::Go(Phase::AwaitingResult { run, deadline_s, budget_s })
                    }
                    None if now_s <= deadline_s => {
                        Step::Stay(Phase::AwaitingResult { run, deadline_s, budget_s })
                    }
                    None => {
                        let name = self.params.topic_follow_joint_trajectory.clone();
                        let failure = Failure::Duration(ArrivalError::NoResult { name, budget_s });
                        self.stop_run(run, StopCause { failure, cause_s: deadline_s }, now_s, sink)
                    }
                }
            }
            Phase::Arriving { mut run, since_s, deadline_s, duration_s, confirming } => {
                if let Some(cause) = self.monitor(&mut run, now_s) {
                    return self.stop_run(run, cause, now_s, sink);
                }
                let latest = self.joints.filter(|j| j.received_s > since_s).map(|j| j.q);
                let miss = match latest {
                    Some(q) => {
                        let error_rad =
                            (0..6).map(|k| (q[k] - run.ex.goal_q[k]).abs()).fold(0.0, f64::max);
                        if error_rad <= self.params.goal_tolerance_rad {
                            self.last_motion_end_s = Some(now_s);
                            return self.start_gripper(run, now_s, sink);
                        }
                        ArrivalError::NotAtGoal {
                            arrival_timeout_s: deadline_s - since_s - duration_s,
                            duration_s,
                            error_rad,
                        }
                    }
                    None => ArrivalError::NoJointStates,
                };
                if now_s <= deadline_s {
                    return Step::Stay(Phase::Arriving {
                        run,
                        since_s,
                        deadline_s,
                        duration_s,
                        confirming,
                    });
                }
                let failure =
                    if confirming { Failure::Arrival(miss) } else { Failure::Duration(miss) };
                self.stop_run(run, StopCause { failure, cause_s: deadline_s }, now_s, sink)
            }
            Phase::Gripper { run, command, start_s, end_s, last } => {
                let range =
                    (self.params.gripper_closed_position - self.params.gripper_open_position).abs();
                let finger = self.joints.filter(|j| j.received_s > start_s).and_then(|j| j.finger);
                let mut last = last;
                let settled = now_s >= end_s
                    || match finger {
                        None => false,
                        Some(f) if (f - command).abs() <= 0.02 * range => true,
                        Some(f) => match last {
                            Some((p, since_s)) if (f - p).abs() <= 1e-3 * range => {
                                now_s - since_s >= GRIPPER_STALL_S
                                    && now_s - start_s >= GRIPPER_STALL_S
                            }
                            _ => {
                                last = Some((f, now_s));
                                false
                            }
                        },
                    };
                if !settled {
                    return Step::Stay(Phase::Gripper { run, command, start_s, end_s, last });
                }
                self.last_motion_end_s = Some(now_s);
                self.finish(*run, command, now_s, sink);
                Step::Go(Phase::Idle)
            }
        }
    }

    /// How long a trajectory of `duration_s` may take to arrive (s).
    fn allowed_s(&self, duration_s: f64) -> f64 {
        duration_s * self.params.duration_scaling + self.params.arrival_timeout_s
    }

    fn start_next(&mut self, now_s: f64, sink: &mut dyn TrajectorySink) -> Step {
        let Some(action) = self.pending.take() else {
            if self.last_idle_s.is_none_or(|t| now_s - t >= IDLE_PERIOD_S) {
                let status = if self.paused() {
                    BridgeStatus::new(BridgeState::Paused, 0).with_reason(self.halt_reason())
                } else {
                    BridgeStatus::new(BridgeState::Idle, 0).with_reason("waiting for actions")
                };
                sink.status(&status);
                self.last_idle_s = Some(now_s);
            }
            return Step::Stay(Phase::Idle);
        };
        let seq = action.sequence;
        if self.paused() {
            let f = Failure::PausedBeforeExecuting(self.halt_reason());
            return self.failed(seq, f, now_s, sink);
        }
        if action.untrained && !self.params.execute_untrained {
            return self.failed(seq, Failure::Untrained, now_s, sink);
        }
        if action.header.frame_id != self.params.base_frame {
            let f = Failure::Frame {
                got: action.header.frame_id.clone(),
                want: self.params.base_frame.clone(),
            };
            return self.failed(seq, f, now_s, sink);
        }
        let episode_id = action.episode_id;
        match self.last_sequence {
            Some((ep, last)) if ep == episode_id && seq <= last => {
                let r = Refused::Sequence { episode_id, sequence: seq, last };
                return self.failed(seq, Failure::Refused(r), now_s, sink);
            }
            _ => self.last_sequence = Some((episode_id, seq)),
        }
        let Some(j) = self.fresh_joints(now_s) else {
            return self.failed(seq, Failure::JointStates, now_s, sink);
        };
        let stamp_gap_ns = j.stamp_ns.saturating_sub(action.header.stamp.to_nanos());
        let age_s = stamp_gap_ns as f64 * 1e-9 + (now_s - j.received_s);
        let max_s = self.params.max_action_age_s;
        if age_s.is_nan() || age_s.abs() > max_s {
            return self.failed(seq, Failure::Refused(Refused::Age { age_s, max_s }), now_s, sink);
        }
        Step::Go(Phase::AwaitingCloud { action, give_up_s: now_s + self.params.cloud_timeout_s })
    }

    fn after_cloud(
        &mut self,
        a: KeyframeAction,
        cloud: Option<Arc<PointCloud2>>,
        now_s: f64,
        sink: &mut dyn TrajectorySink,
    ) -> Step {
        let seq = a.sequence;
        let Some(joints) = self.fresh_joints(now_s) else {
            return self.failed(seq, Failure::JointStates, now_s, sink);
        };
        let xyz = match cloud {
            Some(msg) => match cloud_in_frame(
                &msg,
                &self.params.base_frame,
                &self.transforms,
                &CloudReduction::NONE,
            ) {
                Ok(c) => c.xyz,
                Err(e) => return self.failed(seq, Failure::CloudRejected(e), now_s, sink),
            },
            None if self.params.safety_check_collision || a.collision_avoidance => {
                return self.failed(seq, Failure::NoCloud, now_s, sink)
            }
            None => Vec::new(),
        };
        let p = &a.pose;
        let target = Target {
            position: [p.position.x, p.position.y, p.position.z],
            orientation_xyzw: [p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w],
            gripper_open: a.gripper_open,
            collision_avoidance: a.collision_avoidance,
        };
        sink.status(
            &BridgeStatus::new(BridgeState::Planning, seq)
                .with_reason(format!("collision_avoidance {}", a.collision_avoidance)),
        );
        // Plan in the next tick, so that the planning status goes out first.
        Step::Yield(Phase::Planning {
            sequence: seq,
            target,
            q_now: joints.q,
            finger: joints.finger,
            xyz,
        })
    }

    fn executing(&mut self, run: &mut Run, now_s: f64, sink: &mut dyn TrajectorySink) {
        sink.status(&BridgeStatus {
            plan: Some(run.info.clone()),
            ..BridgeStatus::new(BridgeState::Executing, run.sequence)
        });
        run.started_s = now_s;
        self.monitor_cloud = None;
        self.last_motion_end_s = Some(now_s);
    }

    fn controller_failed(
        &mut self,
        run: &Run,
        e: ControllerError,
        now_s: f64,
        sink: &mut dyn TrajectorySink,
    ) -> Step {
        self.last_motion_end_s = Some(now_s);
        self.failed(run.sequence, Failure::Controller(e), now_s, sink)
    }

    /// After the controller's success, joint states confirm the arrival within
    /// `arrival_timeout_s` (the controller's tolerance is ours).
    fn confirm_arrival(&self, run: Box<Run>, now_s: f64) -> Phase {
        Phase::Arriving {
            run,
            since_s: now_s,
            deadline_s: now_s + self.params.arrival_timeout_s,
            duration_s: 0.0,
            confirming: true,
        }
    }

    fn start_gripper(&mut self, run: Box<Run>, now_s: f64, sink: &mut dyn TrajectorySink) -> Step {
        let p = &self.params;
        let command = if run.target.gripper_open {
            p.gripper_open_position
        } else {
            p.gripper_closed_position
        };
        if let Err(e) = sink.send_gripper(command) {
            return self.failed(
                run.sequence,
                Failure::Publish { what: "gripper", reason: e.reason },
                now_s,
                sink,
            );
        }
        let range = (p.gripper_closed_position - p.gripper_open_position).abs();
        let changes = run.finger.is_none_or(|f| (f - command).abs() > 0.05 * range);
        if changes && p.gripper_time_s > 0.0 {
            let reason = if run.target.gripper_open { "opening" } else { "closing" };
            sink.status(&BridgeStatus::new(BridgeState::Gripper, run.sequence).with_reason(reason));
            let end_s = now_s + p.gripper_time_s;
            return Step::Go(Phase::Gripper { run, command, start_s: now_s, end_s, last: None });
        }
        self.finish(*run, command, now_s, sink);
        Step::Go(Phase::Idle)
    }

    /// The done status: the plan and the arm's TCP error at the end.
    fn finish(&mut self, run: Run, command: f64, now_s: f64, sink: &mut dyn TrajectorySink) {
        let q_end = self.joints.map_or(run.ex.goal_q, |j| j.q);
        let reached = self.core.kinematics.tcp_in_base_link(&q_end);
        let want = crate::core::pose::isometry(run.target.position, run.target.orientation_xyzw)
            .unwrap_or(reached);
        let (dt_m, dr_rad) = crate::core::kinematics::ik::pose_error(&reached, &want);
        let done = DoneInfo {
            tcp_error_mm: dt_m * 1e3,
            tcp_error_deg: dr_rad.to_degrees(),
            gripper_command: command,
            path_error_max_rad: run.path_error_max_rad,
        };
        info!(
            sequence = run.sequence,
            method = run.info.method,
            planning_ms = run.info.planning_ms,
            duration_s = run.info.duration_s,
            tcp_error_mm = done.tcp_error_mm,
            path_error_max_rad = done.path_error_max_rad,
            "done"
        );
        sink.status(&BridgeStatus {
            plan: Some(run.info),
            done: Some(done),
            ..BridgeStatus::new(BridgeState::Done, run.sequence)
        });
        self.last_idle_s = Some(now_s);
    }
}

/// The trajectory's joints and velocities at `t_s` from its start (linear between its points,
/// which are `motion.sample_period_s` apart; clamped to its ends).
pub fn sample(trajectory: &[TrajPoint], t_s: f64) -> ([f64; 6], [f64; 6]) {
    let (Some(first), Some(last)) = (trajectory.first(), trajectory.last()) else {
        return ([0.0; 6], [0.0; 6]);
    };
    if t_s.is_nan() || t_s <= first.t {
        return (first.q, first.qd);
    }
    if t_s >= last.t {
        return (last.q, [0.0; 6]);
    }
    let i = trajectory.partition_point(|p| p.t <= t_s).clamp(1, trajectory.len() - 1);
    let (a, b) = (&trajectory[i - 1], &trajectory[i]);
    let u = if b.t > a.t { (t_s - a.t) / (b.t - a.t) } else { 1.0 };
    let mut q = [0.0; 6];
    let mut qd = [0.0; 6];
    for k in 0..6 {
        q[k] = a.q[k] + u * (b.q[k] - a.q[k]);
        qd[k] = a.qd[k] + u * (b.qd[k] - a.qd[k]);
    }
    (q, qd)
}

/// How far `q` is from the trajectory at `at_s`, allowing a lag of up to `lag_s`: the smallest,
/// over the trajectory's points in `[at_s - lag_s, at_s]` (and at both ends of that window), of
/// the largest joint error, with that joint's index.
pub fn path_error(trajectory: &[TrajPoint], q: &[f64; 6], at_s: f64, lag_s: f64) -> (usize, f64) {
    let worst = |p: &[f64; 6]| {
        (0..6)
            .map(|k| (k, (q[k] - p[k]).abs()))
            .fold((0, 0.0), |a: (usize, f64), b| if b.1 > a.1 { b } else { a })
    };
    let from_s = at_s - lag_s;
    let mut best = worst(&sample(trajectory, at_s).0);
    for p in trajectory.iter().filter(|p| p.t >= from_s && p.t <= at_s) {
        let e = worst(&p.q);
        if e.1 < best.1 {
            best = e;
        }
    }
    let e = worst(&sample(trajectory, from_s).0);
    if e.1 < best.1 {
        best = e;
    }
    best
}

/// The stop command of the topic interface: one point, `stop_time_s` ahead, where an arm at `q`
/// moving with `qd` comes to rest decelerating uniformly (`q + qd·stop_time_s/2`), velocity
/// zero. JointTrajectoryController refuses an empty trajectory ("Empty trajectory received"), so
/// this is how a topic stops it (the controller's own hold is a one-point trajectory too).
pub fn hold_trajectory(q: &[f64; 6], qd: &[f64; 6], stop_time_s: f64) -> JointTrajectory {
    let t = stop_time_s.max(0.0);
    JointTrajectory {
        header: Header::default(),
        joint_names: UR_JOINT_NAMES.iter().map(|s| s.to_string()).collect(),
        points: vec![JointTrajectoryPoint {
            positions: (0..6).map(|k| q[k] + qd[k] * t / 2.0).collect(),
            velocities: vec![0.0; 6],
            accelerations: vec![],
            effort: vec![],
            time_from_start: duration_from_secs(t),
        }],
    }
}

/// The trajectory as trajectory_msgs/JointTrajectory (joints by name; stamp 0 = start now).
pub fn trajectory_msg(ex: &Execution) -> JointTrajectory {
    JointTrajectory {
        header: Header::default(),
        joint_names: UR_JOINT_NAMES.iter().map(|s| s.to_string()).collect(),
        points: ex
            .trajectory
            .iter()
            .skip(1) // the first point is where the arm is now, at t = 0
            .map(|p| JointTrajectoryPoint {
                positions: p.q.to_vec(),
                velocities: p.qd.to_vec(),
                accelerations: vec![],
                effort: vec![],
                time_from_start: duration_from_secs(p.t),
            })
            .collect(),
    }
}

#[cfg(test)]
mod tests {
    use std::collections::VecDeque;

    use super::*;
    use crate::core::planning::scene::tests::HOME;
    use crate::core::pose::quat_xyzw_from_rotation;
    use crate::logic::bridge::tests::core;
    use crate::msgs::{Point, PointField, Pose, Quaternion};

    /// Records what the core sends; answers as a topic, or as an action with scripted events.
    #[derive(Default)]
    struct Recorder {
        action: bool,
        trajectories: Vec<TrajectoryCommand>,
        grippers: Vec<f64>,
        statuses: Vec<BridgeStatus>,
        cancels: usize,
        holds: Vec<JointTrajectory>,
        events: VecDeque<ControllerEvent>,
    }

    impl TrajectorySink for Recorder {
        fn send_trajectory(&mut self, command: &TrajectoryCommand) -> Result<Dispatch, SendError> {
            self.trajectories.push(command.clone());
            Ok(if self.action { Dispatch::AwaitingAcceptance } else { Dispatch::Started })
        }
        fn stop(&mut self, hold: &JointTrajectory, _cause_s: f64) -> StopReport {
            self.cancels += 1;
            self.holds.push(hold.clone());
            let stopped_by = if self.action { "goal_cancel" } else { "hold_trajectory" };
            StopReport { stopped_by, latency_s: 0.0 }
        }
        fn send_gripper(&mut self, command: f64) -> Result<(), SendError> {
            self.grippers.push(command);
            Ok(())
        }
        fn status(&mut self, status: &BridgeStatus) {
            self.statuses.push(status.clone());
        }
        fn poll_controller(&mut self) -> Option<ControllerEvent> {
            self.events.pop_front()
        }
    }

    impl Recorder {
        fn states(&self, sequence: u64) -> Vec<BridgeState> {
            self.statuses.iter().filter(|s| s.sequence == sequence).map(|s| s.state).collect()
        }
        fn last(&self, sequence: u64) -> &BridgeStatus {
            self.statuses
                .iter()
                .rev()
                .find(|s| s.sequence == sequence)
                .expect("a status for the action")
        }
    }

    fn params() -> BridgeParams {
        BridgeParams { safety_check_collision: false, ..BridgeParams::default() }
    }

    fn joints(q: [f64; 6], finger: f64) -> JointState {
        let mut name: Vec<String> = UR_JOINT_NAMES.iter().map(|s| s.to_string()).collect();
        name.push("finger_joint".into());
        let mut position = q.to_vec();
        position.push(finger);
        JointState { name, position, ..JointState::default() }
    }

    /// An unorganised xyz float32 cloud in base_link.
    fn cloud(points: &[[f32; 3]]) -> Arc<PointCloud2> {
        let fields = ["x", "y", "z"]
            .iter()
            .enumerate()
            .map(|(i, n)| PointField {
                name: n.to_string(),
                offset: 4 * i as u32,
                datatype: 7,
                count: 1,
            })
            .collect();
        let data = points.iter().flat_map(|p| p.iter().flat_map(|v| v.to_le_bytes())).collect();
        let n = points.len() as u32;
        Arc::new(PointCloud2 {
            header: Header { frame_id: "base_link".into(), ..Header::default() },
            height: 1,
            width: n,
            fields,
            point_step: 12,
            row_step: 12 * n,
            data,
            ..PointCloud2::default()
        })
    }

    /// A point on the table, far from everything.
    fn far_cloud() -> Arc<PointCloud2> {
        cloud(&[[0.95, 0.45, 0.002]])
    }

    fn action(sequence: u64, position: [f64; 3], gripper_open: bool) -> KeyframeAction {
        let c = core();
        let home = c.kinematics.tcp_in_base_link(&HOME);
        let q = quat_xyzw_from_rotation(&home.rotation.to_rotation_matrix());
        KeyframeAction {
            header: Header { frame_id: "base_link".into(), ..Header::default() },
            pose: Pose {
                position: Point { x: position[0], y: position[1], z: position[2] },
                orientation: Quaternion { x: q[0], y: q[1], z: q[2], w: q[3] },
            },
            gripper_open,
            sequence,
            ..KeyframeAction::default()
        }
    }

    const SAFE: [f64; 3] = [0.55, -0.1, 0.2];

    /// Fresh joints at HOME and a settled cloud at `t_s`, then the action: ticks until the
    /// trajectory went out. Returns the time of that tick.
    fn to_executing(
        c: &mut ExecutionCore,
        sink: &mut Recorder,
        a: KeyframeAction,
        t_s: f64,
    ) -> f64 {
        c.on_joint_state(&joints(HOME, 0.0), t_s);
        c.on_cloud(far_cloud(), t_s);
        c.on_action(a, t_s);
        let mut now = t_s;
        let sent = sink.trajectories.len();
        while sink.trajectories.len() == sent {
            now += 0.01;
            assert!(now < t_s + 1.0, "no trajectory: {:?}", sink.statuses);
            c.tick(now, sink);
        }
        now
    }

    /// The last trajectory sent, at `t_s` from its start (linear between its points; HOME at 0).
    fn planned_at(sink: &Recorder, t_s: f64) -> [f64; 6] {
        let traj = &sink.trajectories.last().expect("a trajectory").trajectory;
        let secs = |d: crate::msgs::Duration| d.sec as f64 + d.nanosec as f64 * 1e-9;
        let mut prev = (0.0, HOME);
        for p in &traj.points {
            let (t, q): (f64, [f64; 6]) =
                (secs(p.time_from_start), p.positions.clone().try_into().expect("six joints"));
            if t >= t_s {
                let u = ((t_s - prev.0) / (t - prev.0)).clamp(0.0, 1.0);
                return std::array::from_fn(|k| prev.1[k] + u * (q[k] - prev.1[k]));
            }
            prev = (t, q);
        }
        prev.1
    }

    /// Joint states on the last trajectory sent (started at `t0_s`) every 0.05 s from
    /// `from_s` to `to_s`, ticking after each.
    fn follow(c: &mut ExecutionCore, sink: &mut Recorder, t0_s: f64, from_s: f64, to_s: f64) {
        let mut now = from_s;
        while now <= to_s + 1e-9 {
            c.on_joint_state(&joints(planned_at(sink, now - t0_s), 0.0), now);
            c.tick(now, sink);
            now += 0.05;
        }
    }

    fn goal(sink: &Recorder) -> [f64; 6] {
        let p = sink
            .trajectories
            .last()
            .expect("a trajectory")
            .trajectory
            .points
            .last()
            .expect("points")
            .positions
            .clone();
        p.try_into().expect("six joints")
    }

    #[test]
    fn untrained_actions_are_refused() {
        let mut c = ExecutionCore::new(params(), core());
        let mut sink = Recorder::default();
        c.on_joint_state(&joints(HOME, 0.0), 0.0);
        c.on_cloud(far_cloud(), 0.0);
        c.on_action(KeyframeAction { untrained: true, ..action(1, SAFE, true) }, 0.0);
        c.tick(0.01, &mut sink);
        let s = sink.last(1);
        assert_eq!((s.state, s.check.as_deref()), (BridgeState::Failed, Some("untrained")));
        assert!(sink.trajectories.is_empty() && sink.grippers.is_empty());
        // A frame other than base_frame is refused too.
        c.on_action(
            KeyframeAction {
                header: Header { frame_id: "tool0".into(), ..Header::default() },
                ..action(2, SAFE, true)
            },
            0.02,
        );
        c.tick(0.03, &mut sink);
        assert_eq!(sink.last(2).check.as_deref(), Some("frame"));
    }

    #[test]
    fn stale_joint_states_are_refused() {
        let mut c = ExecutionCore::new(params(), core());
        let mut sink = Recorder::default();
        c.on_joint_state(&joints(HOME, 0.0), 0.0);
        c.on_cloud(far_cloud(), 1.0);
        c.on_action(action(1, SAFE, true), 1.0);
        c.tick(1.0, &mut sink);
        let s = sink.last(1);
        assert_eq!(
            (s.state, s.check.as_deref(), s.reason.as_deref()),
            (BridgeState::Failed, Some("joint_states"), Some("no fresh joint states"))
        );
        assert!(sink.trajectories.is_empty());
    }

    #[test]
    fn a_safe_action_plans_executes_arrives_grips_and_is_done() {
        let mut c = ExecutionCore::new(params(), core());
        let mut sink = Recorder::default();
        c.tick(0.0, &mut sink);
        assert_eq!(sink.states(0), [BridgeState::Idle]);
        let t = to_executing(&mut c, &mut sink, action(1, SAFE, false), 0.0);
        assert_eq!(sink.states(1), [BridgeState::Planning, BridgeState::Executing]);
        let exec = sink.last(1).plan.clone().expect("plan info");
        assert_eq!(exec.method, "straight");
        assert!(
            (exec.planning_ms - 10.0).abs() < 1e-6,
            "planning from one tick to the next: {}",
            exec.planning_ms
        );
        let cmd = sink.trajectories[0].clone();
        assert_eq!(cmd.trajectory.joint_names, UR_JOINT_NAMES);
        assert_eq!(goal(&sink), exec.goal_q);
        assert!(exec.duration_s > 0.1 && (cmd.duration_s - exec.duration_s).abs() < 1e-12);
        // Still on the way: executing.
        follow(&mut c, &mut sink, t, t + 0.05, t + 0.5);
        assert_eq!(c.tick(t + 0.5, &mut sink), Next::Wait);
        assert_eq!(c.state(), BridgeState::Executing);
        follow(&mut c, &mut sink, t, t + 0.55, t + exec.duration_s - 0.05);
        // At the goal: the gripper closes (0.8), until its joint gets there.
        c.on_joint_state(&joints(exec.goal_q, 0.0), t + exec.duration_s);
        c.tick(t + exec.duration_s, &mut sink);
        assert_eq!(sink.grippers, [0.8]);
        assert_eq!(c.state(), BridgeState::Gripper);
        c.on_joint_state(&joints(exec.goal_q, 0.4), t + exec.duration_s + 0.1);
        c.tick(t + exec.duration_s + 0.1, &mut sink);
        assert_eq!(c.state(), BridgeState::Gripper);
        c.on_joint_state(&joints(exec.goal_q, 0.8), t + exec.duration_s + 0.2);
        c.tick(t + exec.duration_s + 0.2, &mut sink);
        assert_eq!(
            sink.states(1),
            [
                BridgeState::Planning,
                BridgeState::Executing,
                BridgeState::Gripper,
                BridgeState::Done
            ]
        );
        let done = sink.last(1).done.expect("done info");
        assert!(done.tcp_error_mm < 1e-3 && done.tcp_error_deg < 1e-3, "{done:?}");
        assert_eq!(done.gripper_command, 0.8);
        assert_eq!(c.state(), BridgeState::Idle);
        // The done status carries the plan too.
        let json: serde_json::Value = serde_json::from_str(&sink.last(1).to_json()).unwrap();
        for key in [
            "state",
            "sequence",
            "method",
            "waypoints",
            "planning_ms",
            "path_planning_ms",
            "duration_s",
            "obstacles",
            "rrt_iterations",
            "goal_q",
            "tcp_error_mm",
            "tcp_error_deg",
            "gripper_command",
            "path_error_max_rad",
        ] {
            assert!(json.get(key).is_some(), "{key} missing in {json}");
        }
    }

    #[test]
    fn a_stalled_gripper_holds_an_object_and_ends_the_wait() {
        let mut c = ExecutionCore::new(params(), core());
        let mut sink = Recorder::default();
        let t = to_executing(&mut c, &mut sink, action(1, SAFE, false), 0.0);
        let g = goal(&sink);
        c.on_joint_state(&joints(g, 0.0), t + 3.0);
        c.tick(t + 3.0, &mut sink);
        assert_eq!(c.state(), BridgeState::Gripper);
        for k in 1..=2 {
            let now = t + 3.0 + 0.15 * k as f64;
            c.on_joint_state(&joints(g, 0.5), now);
            c.tick(now, &mut sink);
        }
        assert_eq!(
            c.state(),
            BridgeState::Gripper,
            "0.3 s of stall from the first 0.5 not yet over"
        );
        c.on_joint_state(&joints(g, 0.5), t + 3.8);
        c.tick(t + 3.8, &mut sink);
        assert_eq!(sink.last(1).state, BridgeState::Done);
    }

    #[test]
    fn a_cloud_taken_during_motion_is_not_used() {
        let p = BridgeParams { safety_check_collision: true, ..params() };
        let mut c = ExecutionCore::new(p, core());
        let mut sink = Recorder::default();
        // Action 1 (gripper stays open): the motion ends when the arm arrives.
        let t = to_executing(&mut c, &mut sink, action(1, SAFE, true), 0.0);
        let g = goal(&sink);
        let end = t + 3.0;
        c.on_joint_state(&joints(g, 0.0), end);
        c.tick(end, &mut sink);
        assert_eq!(sink.last(1).state, BridgeState::Done);
        // A cloud 0.1 s after the motion (settle 0.25 s) is not used: action 2 waits...
        c.on_cloud(far_cloud(), end + 0.1);
        c.on_action(action(2, [0.5, 0.0, 0.25], true), end + 0.2);
        for k in 0..5 {
            let now = end + 0.2 + 0.3 * k as f64;
            c.on_joint_state(&joints(g, 0.0), now);
            c.tick(now, &mut sink);
        }
        assert!(sink.states(2).is_empty(), "waits for a settled cloud");
        assert_eq!(c.state(), BridgeState::Planning);
        // ...and fails with `cloud` when none came within staleness.cloud_s.
        let now = end + 0.2 + 2.0 + 0.01;
        c.on_joint_state(&joints(g, 0.0), now);
        c.tick(now, &mut sink);
        let s = sink.last(2);
        assert_eq!((s.state, s.check.as_deref()), (BridgeState::Failed, Some("cloud")), "{s:?}");
        assert_eq!(sink.trajectories.len(), 1);
        // A settled cloud that comes while an action waits is used.
        c.on_action(action(3, [0.5, 0.0, 0.25], true), now);
        c.tick(now + 0.01, &mut sink);
        assert!(sink.states(3).is_empty());
        c.on_cloud(far_cloud(), now + 0.05);
        c.tick(now + 0.06, &mut sink);
        assert_eq!(sink.states(3), [BridgeState::Planning]);
    }

    #[test]
    fn not_arriving_in_time_stops_the_arm_with_duration() {
        let mut c = ExecutionCore::new(params(), core());
        let mut sink = Recorder::default();
        let t = to_executing(&mut c, &mut sink, action(1, SAFE, true), 0.0);
        let duration_s = sink.trajectories[0].duration_s;
        follow(&mut c, &mut sink, t, t + 0.05, t + duration_s - 0.05);
        // The arm stops 0.05 rad short: on the path within its tolerance, not at the goal.
        let mut short = goal(&sink);
        short[0] -= 0.05;
        let deadline = t + duration_s * 1.2 + 5.0;
        let mut now = t + duration_s;
        while now < deadline - 0.01 {
            c.on_joint_state(&joints(short, 0.0), now);
            c.tick(now, &mut sink);
            now += 0.1;
        }
        assert_eq!((c.state(), sink.cancels), (BridgeState::Executing, 0));
        c.on_joint_state(&joints(short, 0.0), deadline + 0.01);
        c.tick(deadline + 0.01, &mut sink);
        let s = sink.last(1);
        assert_eq!((s.state, s.check.as_deref()), (BridgeState::Failed, Some("duration")));
        assert!(
            s.reason.as_deref().unwrap_or("").starts_with("not at the goal")
                && s.stop.is_some_and(|st| st.stopped_by == "hold_trajectory"),
            "{s:?}"
        );
        assert!(sink.grippers.is_empty() && sink.cancels == 1);
    }

    #[test]
    fn the_moving_arm_is_stopped_off_its_path_without_joint_states_and_by_an_obstacle() {
        // Off the path: the arm does not follow (held at HOME).
        let mut c = ExecutionCore::new(params(), core());
        let mut sink = Recorder::default();
        let t = to_executing(&mut c, &mut sink, action(1, SAFE, true), 0.0);
        let mut now = t;
        while sink.holds.is_empty() {
            now += 0.02;
            assert!(now < t + 2.0, "never stopped: {:?}", sink.statuses);
            c.on_joint_state(&joints(HOME, 0.0), now);
            c.tick(now, &mut sink);
        }
        let s = sink.last(1);
        assert_eq!(s.check.as_deref(), Some("path_tolerance"), "{s:?}");
        let off = (0..6).map(|k| (planned_at(&sink, now - t)[k] - HOME[k]).abs());
        assert!(off.fold(0.0, f64::max) > 0.1, "stopped only past the tolerance");
        // The hold: one point, stop_time_s ahead, at rest, near where the arm is.
        let hold = &sink.holds[0];
        assert_eq!(hold.points.len(), 1);
        assert_eq!(hold.points[0].velocities, vec![0.0; 6]);
        assert_eq!(hold.points[0].time_from_start, duration_from_secs(0.1));
        assert!(hold.points[0].positions.iter().zip(HOME).all(|(a, b)| (a - b).abs() < 0.2));
        assert_eq!(c.state(), BridgeState::Idle);

        // Joint states stop coming: stopped after staleness.joint_states_s.
        let mut c = ExecutionCore::new(params(), core());
        let mut sink = Recorder::default();
        let t = to_executing(&mut c, &mut sink, action(1, SAFE, true), 0.0);
        follow(&mut c, &mut sink, t, t + 0.05, t + 0.3);
        c.tick(t + 0.3 + 0.49, &mut sink);
        assert!(sink.holds.is_empty());
        c.tick(t + 0.3 + 0.51, &mut sink);
        assert_eq!(sink.last(1).check.as_deref(), Some("joint_states_stale"));
        assert_eq!(sink.holds.len(), 1);

        // An obstacle appears on the remaining path.
        let mut c = ExecutionCore::new(params(), core());
        let mut sink = Recorder::default();
        let t = to_executing(&mut c, &mut sink, action(1, SAFE, true), 0.0);
        let duration_s = sink.trajectories[0].duration_s;
        follow(&mut c, &mut sink, t, t + 0.05, t + 0.2);
        let kin = &core().kinematics;
        let (tcp_now, tcp_goal) = (
            kin.tcp_in_base_link(&planned_at(&sink, 0.2)).translation.vector,
            kin.tcp_in_base_link(&goal(&sink)).translation.vector,
        );
        let ahead = (1..20)
            .map(|k| kin.tcp_in_base_link(&planned_at(&sink, duration_s * k as f64 / 20.0)))
            .map(|tcp| tcp.translation.vector)
            .find(|p| (p - tcp_now).norm() > 0.1 && (p - tcp_goal).norm() > 0.1)
            .expect("a TCP on the way, away from both ends");
        // The arm itself in the cloud (at its planned joints now) and a far point: no stop.
        let own = crate::core::planning::scene::tests::link_origins(
            &c.core.robot,
            &planned_at(&sink, 0.2),
        );
        c.on_cloud(cloud(&[own.as_slice(), &[[0.95, 0.45, 0.3]]].concat()), t + 0.2);
        follow(&mut c, &mut sink, t, t + 0.25, t + 0.3);
        assert!(sink.holds.is_empty(), "{:?}", sink.statuses);
        let a = ahead.map(|v| v as f32);
        let block = crate::core::planning::scene::tests::box_points(
            [a.x - 0.04, a.y - 0.04, a.z - 0.03],
            [a.x + 0.04, a.y + 0.04, a.z + 0.03],
            0.01,
        );
        c.on_cloud(cloud(&block), t + 0.32);
        follow(&mut c, &mut sink, t, t + 0.35, t + 0.35);
        let s = sink.last(1);
        assert_eq!((s.check.as_deref(), sink.holds.len()), (Some("scene"), 1), "{s:?}");
        assert!(s.reason.as_deref().unwrap_or("").contains("hits the cloud"), "{s:?}");
        assert!(s.stop.is_some());
    }

    #[test]
    fn old_repeated_or_displaced_actions_are_refused() {
        let mut c = ExecutionCore::new(params(), core());
        let mut sink = Recorder::default();
        let stamped = |sequence: u64, episode_id: u32, stamp_s: f64| KeyframeAction {
            header: Header {
                stamp: crate::msgs::Time::from_nanos((stamp_s * 1e9) as i64),
                frame_id: "base_link".into(),
            },
            episode_id,
            ..action(sequence, SAFE, true)
        };
        let js = |t_s: f64| JointState {
            header: Header {
                stamp: crate::msgs::Time::from_nanos((t_s * 1e9) as i64),
                ..Header::default()
            },
            ..joints(HOME, 0.0)
        };
        // The newest joint state is stamped 100 s: an action decided on a 97 s cloud is old,
        // one stamped 102.5 s is ahead of the robot's clock.
        for (seq, stamp_s) in [(1, 97.0), (2, 102.5)] {
            c.on_joint_state(&js(100.0), 1.0);
            c.on_cloud(far_cloud(), 1.0);
            c.on_action(stamped(seq, 0, stamp_s), 1.0);
            c.tick(1.01, &mut sink);
            let s = sink.last(seq);
            assert_eq!(s.check.as_deref(), Some("age"), "{s:?}");
        }
        // A fresh one runs; the same sequence again (a duplicate, a replayed bag) does not.
        c.on_joint_state(&js(100.0), 2.0);
        c.on_cloud(far_cloud(), 2.0);
        c.on_action(stamped(3, 0, 99.5), 2.0);
        c.tick(2.01, &mut sink);
        assert_eq!(sink.states(3), [BridgeState::Planning]);
        c.shutdown(2.02, &mut sink);
        let mut c2 = ExecutionCore::new(params(), core());
        let mut sink = Recorder::default();
        for (seq, episode, want) in
            [(3, 0, None), (3, 0, Some("sequence")), (2, 0, Some("sequence"))]
        {
            c2.on_joint_state(&js(100.0), 3.0);
            c2.on_cloud(far_cloud(), 3.0);
            c2.on_action(stamped(seq, episode, 99.9), 3.0);
            c2.tick(3.01, &mut sink);
            let s = sink.statuses.last().expect("a status").clone();
            assert_eq!((s.sequence, s.check.as_deref()), (seq, want), "{s:?}");
            c2.shutdown(3.02, &mut sink);
        }
        // A new episode starts its own sequence.
        c2.on_joint_state(&js(100.0), 4.0);
        c2.on_cloud(far_cloud(), 4.0);
        c2.on_action(stamped(1, 1, 99.9), 4.0);
        c2.tick(4.01, &mut sink);
        assert_eq!(sink.statuses.last().map(|s| s.state), Some(BridgeState::Planning));
        // The arm moved between planning and sending: start_state.
        let mut c = ExecutionCore::new(params(), core());
        let mut sink = Recorder::default();
        c.on_joint_state(&joints(HOME, 0.0), 0.0);
        c.on_cloud(far_cloud(), 0.0);
        c.on_action(action(1, SAFE, true), 0.0);
        c.tick(0.01, &mut sink);
        assert_eq!(sink.states(1), [BridgeState::Planning]);
        let mut moved = HOME;
        moved[3] += 0.02;
        c.on_joint_state(&joints(moved, 0.0), 0.02);
        c.tick(0.02, &mut sink); // plans
        c.tick(0.03, &mut sink); // would send
        let s = sink.last(1);
        assert_eq!(s.check.as_deref(), Some("start_state"), "{s:?}");
        assert!(s.reason.as_deref().unwrap_or("").starts_with("wrist_1_joint is 0.0200 rad"));
        assert!(sink.trajectories.is_empty());
    }

    #[test]
    fn pause_and_the_stop_signal_stop_the_arm_and_hold_until_resume() {
        let mut c = ExecutionCore::new(params(), core());
        let mut sink = Recorder::default();
        let t = to_executing(&mut c, &mut sink, action(1, SAFE, true), 0.0);
        follow(&mut c, &mut sink, t, t + 0.05, t + 0.2);
        c.pause("operator", t + 0.21);
        c.tick(t + 0.22, &mut sink);
        assert_eq!(sink.holds.len(), 1);
        assert_eq!(sink.last(1).check.as_deref(), Some("paused"));
        assert_eq!((c.state(), sink.last(0).state), (BridgeState::Paused, BridgeState::Paused));
        // Nothing runs while paused.
        c.on_joint_state(&joints(HOME, 0.0), t + 1.0);
        c.on_cloud(far_cloud(), t + 1.0);
        c.on_action(action(2, SAFE, true), t + 1.0);
        c.tick(t + 1.01, &mut sink);
        assert_eq!(sink.last(2).check.as_deref(), Some("paused"));
        assert_eq!(sink.trajectories.len(), 1);
        // The stop signal: resume is refused while it says stop, and its release alone
        // resumes nothing.
        c.on_stop_signal(true, t + 1.1);
        c.tick(t + 1.11, &mut sink);
        assert_eq!(c.resume(), Err(ResumeError::StopSignal));
        c.on_stop_signal(false, t + 1.2);
        assert!(c.paused());
        assert_eq!(c.resume(), Ok(()));
        assert!(!c.paused());
        let t2 = to_executing(&mut c, &mut sink, action(3, SAFE, true), t + 2.0);
        // A stop signal while moving stops it at once.
        c.on_stop_signal(true, t2 + 0.01);
        c.tick(t2 + 0.02, &mut sink);
        assert_eq!((sink.last(3).check.as_deref(), sink.holds.len()), (Some("paused"), 2));
    }

    #[test]
    fn sampling_interpolates_and_clamps_and_the_hold_decelerates_to_rest() {
        let p = |t: f64, q0: f64, qd0: f64| TrajPoint { t, q: [q0; 6], qd: [qd0; 6] };
        let traj = [p(0.0, 0.0, 0.0), p(1.0, 1.0, 2.0), p(2.0, 3.0, 0.0)];
        assert_eq!(sample(&traj, -1.0), ([0.0; 6], [0.0; 6]));
        assert_eq!(sample(&traj, 0.5), ([0.5; 6], [1.0; 6]));
        assert_eq!(sample(&traj, 1.5), ([2.0; 6], [1.0; 6]));
        assert_eq!(sample(&traj, 9.0), ([3.0; 6], [0.0; 6]));
        assert_eq!(sample(&[], 1.0), ([0.0; 6], [0.0; 6]));
        // Lagging 0.5 s behind on the path is within a 0.5 s lag; off the path is not.
        assert_eq!(path_error(&traj, &[2.0; 6], 2.0, 0.5), (0, 0.0));
        assert!((path_error(&traj, &[2.0; 6], 2.0, 0.2).1 - 0.6).abs() < 1e-9);
        let mut off = [2.0; 6];
        off[4] = 2.3;
        let (joint, error_rad) = path_error(&traj, &off, 2.0, 0.5);
        assert!(joint == 4 && (error_rad - 0.3).abs() < 1e-9, "{joint} {error_rad}");
        let hold = hold_trajectory(&[1.0; 6], &[0.4; 6], 0.5);
        assert_eq!(hold.joint_names, UR_JOINT_NAMES);
        assert_eq!(hold.points.len(), 1);
        assert!(hold.points[0].positions.iter().all(|v| (v - 1.1).abs() < 1e-12));
        assert_eq!(hold.points[0].time_from_start, duration_from_secs(0.5));
    }

    #[test]
    fn a_newer_action_supersedes_a_pending_one() {
        let mut c = ExecutionCore::new(params(), core());
        let mut sink = Recorder::default();
        let t = to_executing(&mut c, &mut sink, action(1, SAFE, true), 0.0);
        // Two arrive while 1 executes: 2 is replaced by 3 before it starts.
        c.on_action(action(2, [0.5, 0.0, 0.25], true), t + 0.1);
        c.on_action(action(3, [0.5, 0.05, 0.25], true), t + 0.2);
        c.tick(t + 0.3, &mut sink);
        let s = sink.last(2);
        assert_eq!((s.state, s.check.as_deref()), (BridgeState::Failed, Some("superseded")));
        assert_eq!(
            s.reason.as_deref(),
            Some("not executed: action 3 arrived before it was started")
        );
        assert_eq!(sink.states(2), [BridgeState::Failed], "never planned");
        // 1 finishes, then 3 runs.
        let g = goal(&sink);
        c.on_joint_state(&joints(g, 0.0), t + 3.0);
        c.tick(t + 3.0, &mut sink);
        assert_eq!(sink.last(1).state, BridgeState::Done);
        assert!(sink.states(3).is_empty(), "waits for a cloud taken after the motion");
        c.on_joint_state(&joints(g, 0.0), t + 3.5);
        c.on_cloud(far_cloud(), t + 3.5);
        c.tick(t + 3.5, &mut sink);
        assert_eq!(sink.states(3), [BridgeState::Planning]);
    }

    #[test]
    fn shutdown_while_executing_cancels_the_goal() {
        let mut c = ExecutionCore::new(params(), core());
        let mut sink = Recorder { action: true, ..Recorder::default() };
        let t = to_executing(&mut c, &mut sink, action(1, SAFE, true), 0.0);
        assert_eq!(sink.states(1), [BridgeState::Planning], "offered, not yet accepted");
        sink.events.push_back(ControllerEvent::Accepted);
        c.tick(t + 0.01, &mut sink);
        assert_eq!(sink.states(1), [BridgeState::Planning, BridgeState::Executing]);
        c.shutdown(t + 0.5, &mut sink);
        assert_eq!(sink.cancels, 1);
        let s = sink.last(1);
        assert_eq!(
            (s.state, s.check.as_deref(), s.reason.as_deref()),
            (
                BridgeState::Failed,
                Some("shutdown"),
                Some("shut down while executing (goal cancelled)")
            )
        );
        // On the topic there is nothing to call back: the same failure, without "(goal cancelled)".
        let mut c = ExecutionCore::new(params(), core());
        let mut sink = Recorder::default();
        let t = to_executing(&mut c, &mut sink, action(1, SAFE, true), 0.0);
        c.shutdown(t + 0.5, &mut sink);
        assert_eq!(
            (sink.cancels, sink.last(1).reason.as_deref()),
            (1, Some("shut down while executing"))
        );
    }

    #[test]
    fn a_rejected_goal_fails_with_controller() {
        let mut c = ExecutionCore::new(params(), core());
        let mut sink = Recorder { action: true, ..Recorder::default() };
        let t = to_executing(&mut c, &mut sink, action(1, SAFE, true), 0.0);
        sink.events.push_back(ControllerEvent::Failed(ControllerError::Rejected {
            name: "/c/follow_joint_trajectory".into(),
        }));
        c.tick(t + 0.01, &mut sink);
        let s = sink.last(1);
        assert_eq!(
            (s.state, s.check.as_deref(), s.reason.as_deref()),
            (
                BridgeState::Failed,
                Some("controller"),
                Some("/c/follow_joint_trajectory rejected the goal")
            )
        );
        assert!(sink.grippers.is_empty());
        assert!(!sink.states(1).contains(&BridgeState::Executing));
    }

    #[test]
    fn through_the_action_the_result_decides_then_joint_states_confirm() {
        let mut c = ExecutionCore::new(params(), core());
        let mut sink = Recorder { action: true, ..Recorder::default() };
        let t = to_executing(&mut c, &mut sink, action(1, SAFE, true), 0.0);
        let (g, duration_s) = (goal(&sink), sink.trajectories[0].duration_s);
        assert_eq!(
            (sink.trajectories[0].goal_tolerance_rad, sink.trajectories[0].goal_time_tolerance_s),
            (0.005, 5.0)
        );
        sink.events.push_back(ControllerEvent::Accepted);
        c.tick(t, &mut sink);
        follow(&mut c, &mut sink, t, t + 0.05, t + duration_s - 0.05);
        sink.events.push_back(ControllerEvent::Succeeded);
        c.tick(t + duration_s, &mut sink);
        assert_eq!(c.state(), BridgeState::Executing, "the result alone is not the arrival");
        c.on_joint_state(&joints(g, 0.0), t + duration_s + 0.05);
        c.tick(t + duration_s + 0.05, &mut sink);
        assert_eq!(sink.last(1).state, BridgeState::Done);
        // No result within duration × 1.2 + arrival_timeout + action_timeout: cancelled,
        // `duration`.
        let t = to_executing(&mut c, &mut sink, action(2, SAFE, true), t + 10.0);
        sink.events.push_back(ControllerEvent::Accepted);
        c.tick(t, &mut sink);
        let budget_s = duration_s * 1.2 + 10.0;
        follow(&mut c, &mut sink, t, t + 0.05, t + budget_s - 0.05);
        assert_eq!((c.state(), sink.cancels), (BridgeState::Executing, 0));
        c.on_joint_state(&joints(g, 0.0), t + budget_s + 0.01);
        c.tick(t + budget_s + 0.01, &mut sink);
        let s = sink.last(2);
        assert_eq!(
            (s.state, s.check.as_deref(), sink.cancels),
            (BridgeState::Failed, Some("duration"), 1)
        );
        assert!(
            s.reason
                .as_deref()
                .unwrap_or("")
                .contains("after the goal was accepted (goal cancelled)"),
            "{s:?}"
        );
    }
}
