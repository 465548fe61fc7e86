//! The bridge's status (published as JSON on `topics.status`, std_msgs/String) and why an
//! action ended without `done`.
//!
//! The JSON keys are what tests/ros/test_bridge.py, tests/ros/test_closed_loop_bridge.py and
//! the scripts read: `state`, `sequence`, and by state `reason`, `check` (failed), the plan's
//! `method`, `waypoints`, `planning_ms`, `path_planning_ms`, `duration_s`, `obstacles`,
//! `rrt_iterations` (null without RRT), `goal_q` (executing, done), `tcp_error_mm`,
//! `tcp_error_deg`, `gripper_command`, `path_error_max_rad` (done) and, when a failure stopped
//! a moving arm, `stop_latency_ms` (from the cause's receipt to the stop command) and
//! `stopped_by`.

use serde::Serialize;
use thiserror::Error;

use super::BridgeError;
use crate::logic::cloud_input::CloudInputError;

/// `state` of a status.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum BridgeState {
    Idle,
    /// Stopped by `~/pause` or the stop topic; nothing runs until `~/resume`.
    Paused,
    Planning,
    Executing,
    Gripper,
    Done,
    Failed,
}

/// What the planner made of an action (executing and done statuses).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PlanInfo {
    /// `straight` or `rrt_connect` (`PlanMethod::name`).
    pub method: &'static str,
    pub waypoints: usize,
    /// Check → plan → time, on the caller's clock (ms).
    pub planning_ms: f64,
    /// The path planner's own time (ms).
    pub path_planning_ms: f64,
    pub duration_s: f64,
    pub obstacles: usize,
    /// RRT-Connect iterations; null for a straight path.
    pub rrt_iterations: Option<usize>,
    pub goal_q: [f64; 6],
}

/// How the action ended (done statuses).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct DoneInfo {
    /// Arm TCP at the end vs the commanded TCP (mm, degrees).
    pub tcp_error_mm: f64,
    pub tcp_error_deg: f64,
    pub gripper_command: f64,
    /// The largest joint deviation from the trajectory seen while it ran (rad).
    pub path_error_max_rad: f64,
}

/// How a moving arm was stopped (failed statuses of failures during execution).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct StopInfo {
    /// From the receipt of what caused the stop (a cloud, a joint state, a command) to the
    /// stop command's publication (ms).
    pub stop_latency_ms: f64,
    /// `hold_trajectory` (topic) or `goal_cancel` (action).
    pub stopped_by: &'static str,
}

/// One status message.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct BridgeStatus {
    pub state: BridgeState,
    /// The action's sequence; 0 for idle.
    pub sequence: u64,
    /// The failed check (`Failure::check`); failed statuses only.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub check: Option<String>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub reason: Option<String>,
    #[serde(flatten, skip_serializing_if = "Option::is_none")]
    pub plan: Option<PlanInfo>,
    #[serde(flatten, skip_serializing_if = "Option::is_none")]
    pub done: Option<DoneInfo>,
    #[serde(flatten, skip_serializing_if = "Option::is_none")]
    pub stop: Option<StopInfo>,
    /// A failed status whose action ended before the arm moved ([`Failure::is_refusal`]); for
    /// the diagnostics' counts, not in the JSON.
    #[serde(skip)]
    pub refused: bool,
}

impl BridgeStatus {
    pub fn new(state: BridgeState, sequence: u64) -> Self {
        Self {
            state,
            sequence,
            check: None,
            reason: None,
            plan: None,
            done: None,
            stop: None,
            refused: false,
        }
    }

    pub fn with_reason(mut self, reason: impl Into<String>) -> Self {
        self.reason = Some(reason.into());
        self
    }

    /// The failed status of `failure`.
    pub fn failed(sequence: u64, failure: &Failure) -> Self {
        Self {
            check: Some(failure.check()),
            refused: failure.is_refusal(),
            ..Self::new(BridgeState::Failed, sequence).with_reason(failure.to_string())
        }
    }

    /// The JSON text published on the status topic.
    pub fn to_json(&self) -> String {
        // Only strings, numbers, arrays and options: serialising cannot fail (non-finite numbers
        // become null, as serde_json::json! made them before).
        serde_json::to_string(self).unwrap_or_else(|e| format!("{{\"state\":\"failed\",\"sequence\":{},\"check\":\"setup\",\"reason\":\"status not serialisable: {e}\"}}", self.sequence))
    }
}

/// Why the controller did not run a trajectory (FollowJointTrajectory action); check `controller`.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum ControllerError {
    #[error("no FollowJointTrajectory server at {name} within {timeout_s:.1} s")]
    NoServer { name: String, timeout_s: f64 },
    #[error("sending the goal to {name} failed: {reason}")]
    SendGoal { name: String, reason: String },
    #[error("{name} did not answer the goal within {timeout_s:.1} s (goal cancelled)")]
    NoAnswer { name: String, timeout_s: f64 },
    #[error("reading {name}'s answer failed: {reason}")]
    ReadAnswer { name: String, reason: String },
    #[error("{name} rejected the goal")]
    Rejected { name: String },
    #[error("result request to {name} failed: {reason}")]
    ResultRequest { name: String, reason: String },
    /// Any result but SUCCEEDED with error_code SUCCESSFUL.
    #[error("{name}: goal {status}, error_code {error_code} {code_name}: {error_string}")]
    GoalFailed {
        name: String,
        status: String,
        error_code: i32,
        code_name: &'static str,
        error_string: String,
    },
}

/// Why the arm was not seen at the goal; check `arrival`.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum ArrivalError {
    #[error("not at the goal {arrival_timeout_s:.1} s after the trajectory's {duration_s:.1} s: largest joint error {error_rad:.4} rad")]
    NotAtGoal { arrival_timeout_s: f64, duration_s: f64, error_rad: f64 },
    #[error("no joint states while executing")]
    NoJointStates,
    #[error("no result from {name} {budget_s:.1} s after the goal was accepted (goal cancelled)")]
    NoResult { name: String, budget_s: f64 },
}

/// Why an action was refused before it started.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum Refused {
    #[error("the action's stamp is {age_s:.3} s from the newest joint state's (execution.max_action_age_s {max_s:.3} s; negative: stamped ahead)")]
    Age { age_s: f64, max_s: f64 },
    #[error("sequence {sequence} of episode {episode_id} does not follow {last} (a duplicate or a replay)")]
    Sequence { episode_id: u32, sequence: u64, last: u64 },
    #[error("{joint} is {error_rad:.4} rad from the trajectory's start (execution.start_tolerance_rad {tolerance_rad})")]
    StartState { joint: &'static str, error_rad: f64, tolerance_rad: f64 },
}

/// Why a moving arm was stopped.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum Stopped {
    #[error(
        "joint states stopped: the newest is {age_s:.3} s old (staleness.joint_states_s {limit_s})"
    )]
    JointStatesStale { age_s: f64, limit_s: f64 },
    #[error("{joint} is {error_rad:.4} rad off the trajectory at {at_s:.2} s (execution.path_tolerance_rad {tolerance_rad})")]
    PathTolerance { joint: &'static str, error_rad: f64, tolerance_rad: f64, at_s: f64 },
    #[error("obstacle in the remaining path: {hit}")]
    Scene { hit: String },
    #[error("{0}")]
    Paused(String),
}

/// Why an action ended without `done`.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum Failure {
    #[error("the action comes from an untrained policy (execution.execute_untrained is false)")]
    Untrained,
    #[error("action frame '{got}' is not {want}")]
    Frame { got: String, want: String },
    #[error("no fresh joint states")]
    JointStates,
    #[error("no fresh point cloud for the collision checks")]
    NoCloud,
    #[error("point cloud rejected: {0}")]
    CloudRejected(CloudInputError),
    /// Check, plan or time (`safety:<check>`, `plan:<kind>`, `timing`).
    #[error(transparent)]
    Prepare(BridgeError),
    #[error("{what} publish failed: {reason}")]
    Publish { what: &'static str, reason: String },
    #[error(transparent)]
    Controller(ControllerError),
    /// Not at the goal, or no result, by duration × duration_scaling + arrival_timeout_s.
    #[error(transparent)]
    Duration(ArrivalError),
    /// The controller reported success; joint states did not confirm it.
    #[error(transparent)]
    Arrival(ArrivalError),
    #[error(transparent)]
    Refused(Refused),
    #[error(transparent)]
    Stopped(Stopped),
    #[error("paused, not executed: {0}")]
    PausedBeforeExecuting(String),
    #[error("panic: {0}")]
    Panic(String),
    #[error("shut down while executing{}", if *goal_cancelled { " (goal cancelled)" } else { "" })]
    Shutdown { goal_cancelled: bool },
    #[error("shut down before the action was executed")]
    ShutdownBeforeExecuting,
    #[error("not executed: action {by} arrived before it was started")]
    Superseded { by: u64 },
    #[error("no way to the controller")]
    Setup,
}

impl Failure {
    /// Whether the action ended before anything moved: refused by a check (untrained, frame,
    /// age, sequence, joint_states, cloud, safety, plan, timing, start_state), or not started
    /// (paused or shut down before it, superseded). The others failed while or after the arm
    /// was commanded.
    pub fn is_refusal(&self) -> bool {
        match self {
            Failure::Untrained
            | Failure::Frame { .. }
            | Failure::JointStates
            | Failure::NoCloud
            | Failure::CloudRejected(_)
            | Failure::Prepare(_)
            | Failure::Refused(_)
            | Failure::PausedBeforeExecuting(_)
            | Failure::ShutdownBeforeExecuting
            | Failure::Superseded { .. } => true,
            Failure::Publish { .. }
            | Failure::Controller(_)
            | Failure::Duration(_)
            | Failure::Arrival(_)
            | Failure::Stopped(_)
            | Failure::Panic(_)
            | Failure::Shutdown { .. }
            | Failure::Setup => false,
        }
    }

    /// The `check` of the failed status: untrained, frame, age, sequence, joint_states, cloud,
    /// safety:<check>, plan:<kind>, timing, start_state, publish, controller,
    /// joint_states_stale, path_tolerance, scene, duration, arrival, paused, shutdown, panic,
    /// superseded, setup.
    pub fn check(&self) -> String {
        match self {
            Failure::Untrained => "untrained".into(),
            Failure::Frame { .. } => "frame".into(),
            Failure::JointStates => "joint_states".into(),
            Failure::NoCloud | Failure::CloudRejected(_) => "cloud".into(),
            Failure::Prepare(e) => e.class(),
            Failure::Publish { .. } => "publish".into(),
            Failure::Controller(_) => "controller".into(),
            Failure::Arrival(_) => "arrival".into(),
            Failure::Duration(_) => "duration".into(),
            Failure::Refused(Refused::Age { .. }) => "age".into(),
            Failure::Refused(Refused::Sequence { .. }) => "sequence".into(),
            Failure::Refused(Refused::StartState { .. }) => "start_state".into(),
            Failure::Stopped(Stopped::JointStatesStale { .. }) => "joint_states_stale".into(),
            Failure::Stopped(Stopped::PathTolerance { .. }) => "path_tolerance".into(),
            Failure::Stopped(Stopped::Scene { .. }) => "scene".into(),
            Failure::Stopped(Stopped::Paused(_)) | Failure::PausedBeforeExecuting(_) => {
                "paused".into()
            }
            Failure::Panic(_) => "panic".into(),
            Failure::Shutdown { .. } | Failure::ShutdownBeforeExecuting => "shutdown".into(),
            Failure::Superseded { .. } => "superseded".into(),
            Failure::Setup => "setup".into(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn statuses_serialise_to_the_keys_the_ros_tests_read() {
        let idle: serde_json::Value = serde_json::from_str(
            &BridgeStatus::new(BridgeState::Idle, 0).with_reason("waiting for actions").to_json(),
        )
        .unwrap();
        assert_eq!(
            idle,
            serde_json::json!({ "state": "idle", "sequence": 0, "reason": "waiting for actions" })
        );
        let f: serde_json::Value = serde_json::from_str(
            &BridgeStatus::failed(7, &Failure::Superseded { by: 8 }).to_json(),
        )
        .unwrap();
        assert_eq!(
            f,
            serde_json::json!({ "state": "failed", "sequence": 7, "check": "superseded", "reason": "not executed: action 8 arrived before it was started" })
        );
        let plan = PlanInfo {
            method: "straight",
            waypoints: 2,
            planning_ms: 1.5,
            path_planning_ms: 0.5,
            duration_s: 2.0,
            obstacles: 3,
            rrt_iterations: None,
            goal_q: [0.0, 1.0, 2.0, 3.0, 4.0, 5.0],
        };
        let done = BridgeStatus {
            plan: Some(plan),
            done: Some(DoneInfo {
                tcp_error_mm: 0.2,
                tcp_error_deg: 0.1,
                gripper_command: 0.8,
                path_error_max_rad: 0.01,
            }),
            ..BridgeStatus::new(BridgeState::Done, 3)
        };
        let d: serde_json::Value = serde_json::from_str(&done.to_json()).unwrap();
        assert_eq!(
            d,
            serde_json::json!({
                "state": "done", "sequence": 3, "method": "straight", "waypoints": 2, "planning_ms": 1.5, "path_planning_ms": 0.5,
                "duration_s": 2.0, "obstacles": 3, "rrt_iterations": null, "goal_q": [0.0, 1.0, 2.0, 3.0, 4.0, 5.0],
                "tcp_error_mm": 0.2, "tcp_error_deg": 0.1, "gripper_command": 0.8, "path_error_max_rad": 0.01,
            })
        );
        let stopped = BridgeStatus {
            stop: Some(StopInfo { stop_latency_ms: 12.5, stopped_by: "hold_trajectory" }),
            ..BridgeStatus::failed(4, &Failure::Stopped(Stopped::Scene { hit: "x".into() }))
        };
        let v: serde_json::Value = serde_json::from_str(&stopped.to_json()).unwrap();
        assert_eq!(
            (v["check"].as_str(), v["stop_latency_ms"].as_f64(), v["stopped_by"].as_str()),
            (Some("scene"), Some(12.5), Some("hold_trajectory"))
        );
    }

    #[test]
    fn failures_name_their_checks() {
        assert_eq!(
            Failure::Shutdown { goal_cancelled: true }.to_string(),
            "shut down while executing (goal cancelled)"
        );
        assert_eq!(
            Failure::Shutdown { goal_cancelled: false }.to_string(),
            "shut down while executing"
        );
        assert_eq!(Failure::Arrival(ArrivalError::NoJointStates).check(), "arrival");
        assert_eq!(
            Failure::Controller(ControllerError::Rejected { name: "/x".into() }).to_string(),
            "/x rejected the goal"
        );
        assert_eq!(
            Failure::Publish { what: "gripper", reason: "gone".into() }.to_string(),
            "gripper publish failed: gone"
        );
        assert_eq!(
            Failure::Frame { got: "tool0".into(), want: "base_link".into() }.check(),
            "frame"
        );
    }
}
