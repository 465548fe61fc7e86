//! The bridge's execution without DDS and without a clock of its own: which action runs, on
//! which inputs, through check → plan → time ([`BridgeCore::prepare`]) → the controller →
//! arrival → the gripper, and the status of each step.
//!
//! The live bridge (`crate::adapters::ros::bridge_node`) feeds it the inputs with their receipt
//! times and calls [`ExecutionCore::tick`] in a loop, all in seconds on its own clock; the
//! core sends trajectories, gripper commands and statuses through a [`TrajectorySink`] and
//! reads the controller's answers from it. Nothing here sleeps or reads a clock.
//!
//! Rules (each failure is a [`Failure`] whose `check` names it):
//! - an untrained action is refused unless `execution.execute_untrained`; one not in
//!   `base_frame` is refused;
//! - an action that arrives while another waits to start replaces it (`superseded`): both were
//!   decided from the same unmoved arm, and the newer saw the fresher scene;
//! - the cloud must be fresh (`staleness.cloud_s`) and received at least
//!   `execution.cloud_settle_s` after the last motion ended (one taken while the arm moved
//!   shows it elsewhere); the core waits up to `staleness.cloud_s` for one, then goes on
//!   without a cloud, which only actions without collision checks may (`cloud`);
//! - the joint states must be fresh (`staleness.joint_states_s`);
//! - arrived when every joint is within `execution.goal_tolerance_rad` of the goal, judged on
//!   joint states received after the motion started; failed `arrival_timeout_s` after the
//!   trajectory's duration (with the action interface: after the controller's result);
//! - with the action interface, the result must come within duration + `arrival_timeout_s` +
//!   `action_timeout_s` of the acceptance, else the goal is cancelled (`arrival`);
//! - after the arm, the gripper command; when it changes the gripper, wait until the gripper
//!   joint reaches it, or stalls for [`GRIPPER_STALL_S`] (an object), at most
//!   `execution.gripper_time_s`;
//! - done reports the TCP error of the arm at the end against the commanded TCP.

use std::sync::Arc;

use thiserror::Error;
use tracing::{debug, info, warn};

use super::params::BridgeParams;
use super::status::{
    ArrivalError, BridgeState, BridgeStatus, ControllerError, DoneInfo, Failure, PlanInfo,
};
use super::{BridgeCore, Execution, Target};
use crate::core::kinematics::ur::{arm_joints, UR_JOINT_NAMES};
use crate::msgs::control::{duration_from_secs, JointTrajectory, JointTrajectoryPoint};
use crate::msgs::convert::cloud_from_msg;
use crate::msgs::{Header, JointState, KeyframeAction, PointCloud2};

/// A gripper joint that moves less than this fraction of its range for this long has stalled
/// (closed on an object) (s).
pub const GRIPPER_STALL_S: f64 = 0.3;
/// Seconds between idle statuses.
pub const IDLE_PERIOD_S: f64 = 1.0;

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

/// Where the core's commands go: the controller (topic or action), the gripper, the status.
pub trait TrajectorySink {
    fn send_trajectory(&mut self, command: &TrajectoryCommand) -> Result<Dispatch, SendError>;
    /// Cancels the trajectory in progress; true when a goal was cancelled (a published topic
    /// trajectory cannot be called back).
    fn cancel(&mut self) -> bool;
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

/// The bridge's execution state machine.
pub struct ExecutionCore {
    params: BridgeParams,
    core: BridgeCore,
    joints: Option<Joints>,
    cloud: Option<(Arc<PointCloud2>, f64)>,
    pending: Option<KeyframeAction>,
    /// `(replaced, by)` sequences not yet reported.
    superseded: Vec<(u64, u64)>,
    phase: Phase,
    /// When the last trajectory (or gripper motion) ended.
    last_motion_end_s: Option<f64>,
    last_idle_s: Option<f64>,
}

impl ExecutionCore {
    pub fn new(params: BridgeParams, core: BridgeCore) -> Self {
        Self {
            params,
            core,
            joints: None,
            cloud: None,
            pending: None,
            superseded: Vec::new(),
            phase: Phase::Idle,
            last_motion_end_s: None,
            last_idle_s: None,
        }
    }

    /// The state of the action in progress (idle when none).
    pub fn state(&self) -> BridgeState {
        match self.phase {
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

    /// An action received at `_at_s`: waits for the one in progress; replaces one that waits.
    pub fn on_action(&mut self, action: KeyframeAction, _at_s: f64) {
        let by = action.sequence;
        if let Some(old) = self.pending.replace(action) {
            self.superseded.push((old.sequence, by));
        }
    }

    /// A joint state received at `at_s`; ones without the six arm joints are ignored.
    pub fn on_joint_state(&mut self, msg: &JointState, at_s: f64) {
        let gripper = &self.params.gripper_joint;
        let finger = msg
            .name
            .iter()
            .position(|n| !gripper.is_empty() && n == gripper)
            .and_then(|k| msg.position.get(k).copied())
            .filter(|v| v.is_finite());
        match arm_joints(&msg.name, &msg.position) {
            Ok(q) => self.joints = Some(Joints { q, finger, received_s: at_s }),
            Err(e) => debug!("joint state ignored: {e}"),
        }
    }

    /// A cloud received at `at_s` (decoded when an action uses it).
    pub fn on_cloud(&mut self, cloud: Arc<PointCloud2>, at_s: f64) {
        self.cloud = Some((cloud, at_s));
    }

    /// Advances the action in progress, or starts the next, as of `now_s`.
    pub fn tick(&mut self, now_s: f64, sink: &mut dyn TrajectorySink) -> Next {
        self.report_superseded(sink);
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

    /// Stops: a trajectory in progress is cancelled and its action fails with `shutdown`; a
    /// gripper motion is let finish (done); an action waiting to start is dropped.
    pub fn shutdown(&mut self, now_s: f64, sink: &mut dyn TrajectorySink) {
        self.report_superseded(sink);
        if let Some(a) = self.pending.take() {
            info!(sequence = a.sequence, "shutting down: action not started");
        }
        match std::mem::replace(&mut self.phase, Phase::Idle) {
            Phase::Idle => {}
            Phase::AwaitingCloud { action, .. } => {
                self.fail(action.sequence, Failure::ShutdownBeforeExecuting, now_s, sink)
            }
            Phase::Planning { sequence, .. } => {
                self.fail(sequence, Failure::ShutdownBeforeExecuting, now_s, sink)
            }
            Phase::Dispatching { run, .. } => {
                self.fail(run.sequence, Failure::ShutdownBeforeExecuting, now_s, sink)
            }
            Phase::AwaitingAcceptance { run }
            | Phase::AwaitingResult { run, .. }
            | Phase::Arriving { run, .. } => {
                let goal_cancelled = sink.cancel();
                self.last_motion_end_s = Some(now_s);
                self.fail(run.sequence, Failure::Shutdown { goal_cancelled }, now_s, sink);
            }
            Phase::Gripper { run, command, .. } => {
                self.last_motion_end_s = Some(now_s);
                self.finish(*run, command, now_s, sink);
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
                        // Planning took from now until the next tick: go on there.
                        Step::Yield(Phase::Dispatching {
                            run: Box::new(Run { sequence, target, finger, ex, info }),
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
                        self.executing(&run, now_s, sink);
                        let duration_s = run.info.duration_s;
                        Step::Go(Phase::Arriving {
                            run,
                            since_s: now_s,
                            deadline_s: now_s + duration_s + self.params.arrival_timeout_s,
                            duration_s,
                        })
                    }
                    Ok(Dispatch::AwaitingAcceptance) => Step::Go(Phase::AwaitingAcceptance { run }),
                }
            }
            Phase::AwaitingAcceptance { run } => match sink.poll_controller() {
                None => Step::Stay(Phase::AwaitingAcceptance { run }),
                Some(ControllerEvent::Failed(e)) => self.controller_failed(&run, e, now_s, sink),
                Some(ControllerEvent::Accepted) => {
                    self.executing(&run, now_s, sink);
                    let budget_s = run.info.duration_s
                        + self.params.arrival_timeout_s
                        + self.params.action_timeout_s;
                    Step::Go(Phase::AwaitingResult { run, deadline_s: now_s + budget_s, budget_s })
                }
                Some(ControllerEvent::Succeeded) => {
                    warn!(
                        sequence = run.sequence,
                        "the controller reported a result before accepting the goal"
                    );
                    self.executing(&run, now_s, sink);
                    Step::Go(self.confirm_arrival(run, now_s))
                }
            },
            Phase::AwaitingResult { run, deadline_s, budget_s } => match sink.poll_controller() {
                Some(ControllerEvent::Succeeded) => Step::Go(self.confirm_arrival(run, now_s)),
                Some(ControllerEvent::Failed(e)) => self.controller_failed(&run, e, now_s, sink),
                Some(ControllerEvent::Accepted) => {
                    debug!(sequence = run.sequence, "goal accepted twice");
                    Step::Go(Phase::AwaitingResult { run, deadline_s, budget_s })
                }
                None if now_s <= deadline_s => {
                    Step::Stay(Phase::AwaitingResult { run, deadline_s, budget_s })
                }
                None => {
                    sink.cancel();
                    self.last_motion_end_s = Some(now_s);
                    let name = self.params.topic_follow_joint_trajectory.clone();
                    self.failed(
                        run.sequence,
                        Failure::Arrival(ArrivalError::NoResult { name, budget_s }),
                        now_s,
                        sink,
                    )
                }
            },
            Phase::Arriving { run, since_s, deadline_s, duration_s } => {
                let latest = self.joints.filter(|j| j.received_s > since_s).map(|j| j.q);
                let failure = match latest {
                    Some(q) => {
                        let error_rad =
                            (0..6).map(|k| (q[k] - run.ex.goal_q[k]).abs()).fold(0.0, f64::max);
                        if error_rad <= self.params.goal_tolerance_rad {
                            self.last_motion_end_s = Some(now_s);
                            return self.start_gripper(run, now_s, sink);
                        }
                        ArrivalError::NotAtGoal {
                            arrival_timeout_s: self.params.arrival_timeout_s,
                            duration_s,
                            error_rad,
                        }
                    }
                    None => ArrivalError::NoJointStates,
                };
                if now_s <= deadline_s {
                    return Step::Stay(Phase::Arriving { run, since_s, deadline_s, duration_s });
                }
                self.last_motion_end_s = Some(now_s);
                self.failed(run.sequence, Failure::Arrival(failure), now_s, sink)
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

    fn start_next(&mut self, now_s: f64, sink: &mut dyn TrajectorySink) -> Step {
        let Some(action) = self.pending.take() else {
            if self.last_idle_s.is_none_or(|t| now_s - t >= IDLE_PERIOD_S) {
                sink.status(
                    &BridgeStatus::new(BridgeState::Idle, 0).with_reason("waiting for actions"),
                );
                self.last_idle_s = Some(now_s);
            }
            return Step::Stay(Phase::Idle);
        };
        if action.untrained && !self.params.execute_untrained {
            return self.failed(action.sequence, Failure::Untrained, now_s, sink);
        }
        if action.header.frame_id != self.params.base_frame {
            let f = Failure::Frame {
                got: action.header.frame_id.clone(),
                want: self.params.base_frame.clone(),
            };
            return self.failed(action.sequence, f, now_s, sink);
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
            Some(msg) => match cloud_from_msg(&msg, &self.params.base_frame) {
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

    fn executing(&mut self, run: &Run, now_s: f64, sink: &mut dyn TrajectorySink) {
        sink.status(&BridgeStatus {
            plan: Some(run.info.clone()),
            ..BridgeStatus::new(BridgeState::Executing, run.sequence)
        });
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
        };
        info!(
            sequence = run.sequence,
            method = run.info.method,
            planning_ms = run.info.planning_ms,
            duration_s = run.info.duration_s,
            tcp_error_mm = done.tcp_error_mm,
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
        events: VecDeque<ControllerEvent>,
    }

    impl TrajectorySink for Recorder {
        fn send_trajectory(&mut self, command: &TrajectoryCommand) -> Result<Dispatch, SendError> {
            self.trajectories.push(command.clone());
            Ok(if self.action { Dispatch::AwaitingAcceptance } else { Dispatch::Started })
        }
        fn cancel(&mut self) -> bool {
            self.cancels += 1;
            self.action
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
        c.on_joint_state(&joints(HOME, 0.0), t + 0.5);
        assert_eq!(c.tick(t + 0.5, &mut sink), Next::Wait);
        assert_eq!(c.state(), BridgeState::Executing);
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
    fn not_arriving_in_time_fails_with_arrival() {
        let mut c = ExecutionCore::new(params(), core());
        let mut sink = Recorder::default();
        let t = to_executing(&mut c, &mut sink, action(1, SAFE, true), 0.0);
        let duration_s = sink.trajectories[0].duration_s;
        let deadline = t + duration_s + 5.0;
        c.on_joint_state(&joints(HOME, 0.0), deadline - 0.01);
        c.tick(deadline - 0.01, &mut sink);
        assert_eq!(c.state(), BridgeState::Executing);
        c.on_joint_state(&joints(HOME, 0.0), deadline + 0.01);
        c.tick(deadline + 0.01, &mut sink);
        let s = sink.last(1);
        assert_eq!((s.state, s.check.as_deref()), (BridgeState::Failed, Some("arrival")));
        assert!(
            s.reason
                .as_deref()
                .unwrap_or("")
                .starts_with("not at the goal 5.0 s after the trajectory's"),
            "{s:?}"
        );
        assert!(sink.grippers.is_empty());
        // Without any joint state after the start: "no joint states while executing".
        let t = to_executing(&mut c, &mut sink, action(2, SAFE, true), deadline + 1.0);
        c.tick(t + duration_s + 5.1, &mut sink);
        assert_eq!(sink.last(2).reason.as_deref(), Some("no joint states while executing"));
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
        sink.events.push_back(ControllerEvent::Succeeded);
        c.tick(t + duration_s, &mut sink);
        assert_eq!(c.state(), BridgeState::Executing, "the result alone is not the arrival");
        c.on_joint_state(&joints(g, 0.0), t + duration_s + 0.05);
        c.tick(t + duration_s + 0.05, &mut sink);
        assert_eq!(sink.last(1).state, BridgeState::Done);
        // No result within duration + arrival_timeout + action_timeout: cancelled, `arrival`.
        let t = to_executing(&mut c, &mut sink, action(2, SAFE, true), t + 10.0);
        sink.events.push_back(ControllerEvent::Accepted);
        c.tick(t, &mut sink);
        c.tick(t + duration_s + 10.0 - 0.01, &mut sink);
        assert_eq!((c.state(), sink.cancels), (BridgeState::Executing, 0));
        c.tick(t + duration_s + 10.0 + 0.01, &mut sink);
        let s = sink.last(2);
        assert_eq!(
            (s.state, s.check.as_deref(), sink.cancels),
            (BridgeState::Failed, Some("arrival"), 1)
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
