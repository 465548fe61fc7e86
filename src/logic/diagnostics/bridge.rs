//! The bridge's diagnostics: `<node>: execution` (state, counts, the last refusal, failure and
//! stop, planning and execution times; the worst level of the bridge) and one status per input
//! (`<node>: joint_states`, `<node>: points`).
//!
//! Levels:
//! - ERROR: no joint states, or none newer than `staleness.joint_states_s`: the bridge refuses
//!   every action and stops any motion without them (the robot driver is gone); the last
//!   action failed with check `setup` (no way to the controller).
//! - WARN: paused (`~/pause` or the stop topic; the operator's choice, recoverable with
//!   `~/resume`); the newest cloud older than `staleness.cloud_s` once clouds came (actions
//!   that need collision checks are refused); the last action failed with check `controller`
//!   (the controller unreachable or refusing), until an action is done.
//! - OK otherwise: refusals are decisions, counted and shown; no clouds at all is a cell
//!   without a camera for the bridge (only actions without collision checks run).

use super::{input_statuses, ms, InputRule, LatencyWindow, Level, RateTracker, Report};
use crate::logic::bridge::params::BridgeParams;
use crate::logic::bridge::status::{BridgeState, BridgeStatus};
use crate::msgs::diagnostics::DiagnosticArray;
use crate::msgs::{Header, Time};

/// The bridge's inputs, each with its receipt-rate tracker.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BridgeInput {
    JointStates,
    Points,
}

/// The newest of a kind of outcome: check, reason, sequence, when.
#[derive(Debug, Clone, PartialEq)]
struct Outcome {
    check: String,
    reason: String,
    sequence: u64,
    at_s: f64,
}

/// What the bridge's diagnostics remember between reports.
#[derive(Debug, Clone)]
pub struct BridgeDiagnostics {
    node_name: String,
    hardware_id: String,
    base_frame: String,
    rules: [InputRule; 2],
    rates: [RateTracker; 2],
    state: BridgeState,
    /// The reason of the newest paused status.
    pause_reason: String,
    done: u64,
    failed: u64,
    refused: u64,
    last_refusal: Option<Outcome>,
    last_failure: Option<Outcome>,
    /// A failure that stopped a moving arm, with the stop's latency (ms) and how.
    last_stop: Option<(Outcome, f64, &'static str)>,
    /// A `controller` (WARN) or `setup` (ERROR) failure not yet followed by a done action.
    controller_fault: Option<(Level, String)>,
    /// Check → plan → time of each executed action (ms).
    planning: LatencyWindow,
    /// Executing status to done (ms).
    execution: LatencyWindow,
    executing: Option<(u64, f64)>,
}

impl BridgeDiagnostics {
    pub fn new(node_name: &str, p: &BridgeParams) -> Self {
        let rule =
            |name: &str, topic: &str, stale_after_s, stale_param, missing, stale| InputRule {
                name: name.to_string(),
                topic: topic.to_string(),
                stale_after_s: Some(stale_after_s),
                stale_param,
                missing,
                stale,
            };
        Self {
            node_name: node_name.to_string(),
            hardware_id: p.robot_model.clone(),
            base_frame: p.base_frame.clone(),
            rules: [
                rule(
                    "joint_states",
                    &p.topic_joint_states,
                    p.joint_states_timeout_s,
                    "staleness.joint_states_s",
                    Level::Error,
                    Level::Error,
                ),
                rule(
                    "points",
                    &p.topic_points,
                    p.cloud_timeout_s,
                    "staleness.cloud_s",
                    Level::Ok,
                    Level::Warn,
                ),
            ],
            rates: Default::default(),
            state: BridgeState::Idle,
            pause_reason: String::new(),
            done: 0,
            failed: 0,
            refused: 0,
            last_refusal: None,
            last_failure: None,
            last_stop: None,
            controller_fault: None,
            planning: LatencyWindow::default(),
            execution: LatencyWindow::default(),
            executing: None,
        }
    }

    /// A message of `input` received at `at_s` (the bridge's clock).
    pub fn on_input(&mut self, input: BridgeInput, at_s: f64) {
        self.rates[input as usize].record(at_s);
    }

    /// The execution core's state now.
    pub fn on_state(&mut self, state: BridgeState) {
        self.state = state;
    }

    /// A status the bridge published at `at_s`.
    pub fn on_status(&mut self, s: &BridgeStatus, at_s: f64) {
        let outcome = || Outcome {
            check: s.check.clone().unwrap_or_default(),
            reason: s.reason.clone().unwrap_or_default(),
            sequence: s.sequence,
            at_s,
        };
        match s.state {
            BridgeState::Paused => self.pause_reason = s.reason.clone().unwrap_or_default(),
            BridgeState::Executing => {
                // The first executing status of an action (the action interface sends another
                // on acceptance) starts its clock and carries its planning time.
                if self.executing.is_none_or(|(seq, _)| seq != s.sequence) {
                    self.executing = Some((s.sequence, at_s));
                    if let Some(plan) = &s.plan {
                        self.planning.record(plan.planning_ms);
                    }
                }
            }
            BridgeState::Done => {
                self.done += 1;
                self.controller_fault = None;
                if let Some((seq, since)) = self.executing.take() {
                    if seq == s.sequence {
                        self.execution.record((at_s - since) * 1e3);
                    }
                }
            }
            BridgeState::Failed => {
                let o = outcome();
                match o.check.as_str() {
                    "controller" => self.controller_fault = Some((Level::Warn, o.reason.clone())),
                    "setup" => self.controller_fault = Some((Level::Error, o.reason.clone())),
                    _ => {}
                }
                if self.executing.is_some_and(|(seq, _)| seq == s.sequence) {
                    self.executing = None;
                }
                if let Some(stop) = &s.stop {
                    self.last_stop = Some((o.clone(), stop.stop_latency_ms, stop.stopped_by));
                }
                if s.refused {
                    self.refused += 1;
                    self.last_refusal = Some(o);
                } else {
                    self.failed += 1;
                    self.last_failure = Some(o);
                }
            }
            BridgeState::Idle | BridgeState::Planning | BridgeState::Gripper => {}
        }
    }

    /// The array to publish as of `now_s`, stamped `stamp`.
    pub fn report(&self, now_s: f64, stamp: Time) -> DiagnosticArray {
        let (name, hw) = (self.node_name.as_str(), self.hardware_id.as_str());
        let mut main = Report::new(name, "execution", hw);
        let (mut statuses, input_problems) =
            input_statuses(name, hw, &self.rules, &self.rates, now_s);
        let state = state_name(self.state);
        if self.state == BridgeState::Paused {
            let why = if self.pause_reason.is_empty() { "paused" } else { &self.pause_reason };
            main.raise(Level::Warn, format!("paused: {why} (~/resume to go on)"));
        }
        for (level, text) in input_problems {
            main.raise(level, text);
        }
        if let Some((level, reason)) = &self.controller_fault {
            let what = if *level == Level::Error { "setup" } else { "controller" };
            main.raise(*level, format!("{what}: {reason}"));
        }
        let text =
            |o: &Option<Outcome>, f: fn(&Outcome) -> String| o.as_ref().map_or(String::new(), f);
        let age = |o: &Option<Outcome>| {
            o.as_ref().map_or("never".into(), |o| format!("{:.1}", now_s - o.at_s))
        };
        main.value("state", state)
            .value("paused", self.state == BridgeState::Paused)
            .value("actions_done", self.done)
            .value("actions_failed", self.failed)
            .value("actions_refused", self.refused)
            .value("last_refusal_check", text(&self.last_refusal, |o| o.check.clone()))
            .value("last_refusal", text(&self.last_refusal, |o| o.reason.clone()))
            .value("last_refusal_sequence", text(&self.last_refusal, |o| o.sequence.to_string()))
            .value("last_refusal_age_s", age(&self.last_refusal))
            .value("last_failure_check", text(&self.last_failure, |o| o.check.clone()))
            .value("last_failure", text(&self.last_failure, |o| o.reason.clone()))
            .value("last_failure_age_s", age(&self.last_failure));
        let stop = self.last_stop.as_ref();
        main.value("last_stop_check", stop.map_or("", |(o, _, _)| o.check.as_str()))
            .value("last_stop_cause", stop.map_or("", |(o, _, _)| o.reason.as_str()))
            .value("last_stop_latency_ms", ms(stop.map(|(_, l, _)| *l)))
            .value("last_stopped_by", stop.map_or("", |(_, _, by)| by))
            .value("planning_latency_p50_ms", ms(self.planning.p50()))
            .value("planning_latency_p95_ms", ms(self.planning.p95()))
            .value("execution_time_p50_ms", ms(self.execution.p50()))
            .value("execution_time_p95_ms", ms(self.execution.p95()));
        let ok = format!(
            "{state}: {} done, {} failed, {} refused",
            self.done, self.failed, self.refused
        );
        statuses.insert(0, main.build(&ok));
        DiagnosticArray {
            header: Header { stamp, frame_id: self.base_frame.clone() },
            status: statuses,
        }
    }
}

/// `state` as the bridge's JSON status spells it.
fn state_name(s: BridgeState) -> &'static str {
    match s {
        BridgeState::Idle => "idle",
        BridgeState::Paused => "paused",
        BridgeState::Planning => "planning",
        BridgeState::Executing => "executing",
        BridgeState::Gripper => "gripper",
        BridgeState::Done => "done",
        BridgeState::Failed => "failed",
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::logic::bridge::status::{
        ControllerError, Failure, PlanInfo, Refused, StopInfo, Stopped,
    };

    fn value<'a>(a: &'a DiagnosticArray, status: &str, key: &str) -> &'a str {
        let s = a.status.iter().find(|s| s.name == status).expect(status);
        s.values.iter().find(|kv| kv.key == key).map(|kv| kv.value.as_str()).expect(key)
    }

    const MAIN: &str = "pdfactor_bridge: execution";

    fn diag() -> BridgeDiagnostics {
        let p = BridgeParams {
            joint_states_timeout_s: 0.5,
            cloud_timeout_s: 2.0,
            ..BridgeParams::default()
        };
        let mut d = BridgeDiagnostics::new("pdfactor_bridge", &p);
        for k in 0..=500 {
            d.on_input(BridgeInput::JointStates, k as f64 * 0.02);
        }
        d
    }

    fn plan(planning_ms: f64) -> PlanInfo {
        PlanInfo {
            method: "straight",
            waypoints: 2,
            planning_ms,
            path_planning_ms: 1.0,
            duration_s: 1.0,
            obstacles: 0,
            rrt_iterations: None,
            goal_q: [0.0; 6],
        }
    }

    #[test]
    fn state_follows_the_core_and_paused_is_a_warning() {
        let mut d = diag();
        let a = d.report(10.0, Time::default());
        let names: Vec<&str> = a.status.iter().map(|s| s.name.as_str()).collect();
        assert_eq!(names, [MAIN, "pdfactor_bridge: joint_states", "pdfactor_bridge: points"]);
        assert_eq!(
            a.status[0].level, 0,
            "no clouds is fine for the bridge: {}",
            a.status[0].message
        );
        assert_eq!(a.status[0].message, "idle: 0 done, 0 failed, 0 refused");
        d.on_status(&BridgeStatus::new(BridgeState::Paused, 0).with_reason("~/pause"), 10.0);
        d.on_state(BridgeState::Paused);
        let a = d.report(10.0, Time::default());
        assert_eq!((a.status[0].level, value(&a, MAIN, "state")), (1, "paused"));
        assert!(a.status[0].message.contains("~/pause"), "{}", a.status[0].message);
        d.on_state(BridgeState::Executing);
        assert_eq!(d.report(10.0, Time::default()).status[0].level, 0);
    }

    #[test]
    fn joint_states_stale_or_missing_are_an_error_stale_clouds_a_warning() {
        let d = diag();
        assert_eq!(d.report(10.4, Time::default()).status[0].level, 0);
        let a = d.report(10.6, Time::default());
        assert_eq!(a.status[0].level, 2);
        assert!(a.status[0].message.starts_with("joint_states: stale"), "{}", a.status[0].message);
        let p = BridgeParams::default();
        let a = BridgeDiagnostics::new("b", &p).report(0.0, Time::default());
        assert_eq!(a.status[0].level, 2);
        let mut d = diag();
        d.on_input(BridgeInput::Points, 7.0);
        assert_eq!(d.report(9.0, Time::default()).status[0].level, 0);
        let a = d.report(9.01, Time::default());
        assert_eq!((a.status[0].level, a.status[2].level), (1, 1), "{}", a.status[0].message);
    }

    #[test]
    fn outcomes_are_counted_by_kind_with_the_newest_of_each() {
        let mut d = diag();
        let exec =
            BridgeStatus { plan: Some(plan(12.0)), ..BridgeStatus::new(BridgeState::Executing, 1) };
        d.on_status(&exec, 1.0);
        d.on_status(&exec, 1.2); // the action interface's second executing status
        let done =
            BridgeStatus { plan: Some(plan(12.0)), ..BridgeStatus::new(BridgeState::Done, 1) };
        d.on_status(&done, 3.5);
        let age = Failure::Refused(Refused::Age { age_s: 5.0, max_s: 2.0 });
        d.on_status(&BridgeStatus::failed(2, &age), 4.0);
        let exec =
            BridgeStatus { plan: Some(plan(40.0)), ..BridgeStatus::new(BridgeState::Executing, 3) };
        d.on_status(&exec, 5.0);
        let stopped = BridgeStatus {
            stop: Some(StopInfo { stop_latency_ms: 6.5, stopped_by: "hold_trajectory" }),
            ..BridgeStatus::failed(3, &Failure::Stopped(Stopped::Scene { hit: "box".into() }))
        };
        d.on_status(&stopped, 6.0);
        let a = d.report(10.0, Time::default());
        let v = |k| value(&a, MAIN, k);
        assert_eq!((v("actions_done"), v("actions_failed"), v("actions_refused")), ("1", "1", "1"));
        assert_eq!((v("last_refusal_check"), v("last_refusal_sequence")), ("age", "2"));
        assert!(v("last_refusal").contains("execution.max_action_age_s"), "{}", v("last_refusal"));
        assert_eq!(
            (v("last_stop_check"), v("last_stop_latency_ms"), v("last_stopped_by")),
            ("scene", "6.5", "hold_trajectory")
        );
        assert_eq!(v("last_stop_cause"), "obstacle in the remaining path: box");
        assert_eq!((v("planning_latency_p50_ms"), v("planning_latency_p95_ms")), ("12.0", "40.0"));
        assert_eq!(v("execution_time_p50_ms"), "2500.0", "from the first executing status");
        assert_eq!(
            a.status[0].level, 0,
            "refusals and stops are decisions: {}",
            a.status[0].message
        );
    }

    #[test]
    fn a_controller_failure_warns_until_an_action_is_done() {
        let mut d = diag();
        let f =
            Failure::Controller(ControllerError::NoServer { name: "/fjt".into(), timeout_s: 5.0 });
        d.on_status(&BridgeStatus::failed(1, &f), 1.0);
        // A refusal after it says nothing about the controller.
        let age = Failure::Refused(Refused::Age { age_s: 5.0, max_s: 2.0 });
        d.on_status(&BridgeStatus::failed(2, &age), 1.5);
        let a = d.report(10.0, Time::default());
        assert_eq!(a.status[0].level, 1);
        assert!(
            a.status[0].message.starts_with("controller: no FollowJointTrajectory server"),
            "{}",
            a.status[0].message
        );
        d.on_status(&BridgeStatus::new(BridgeState::Done, 3), 2.0);
        assert_eq!(d.report(10.0, Time::default()).status[0].level, 0);
        d.on_status(&BridgeStatus::failed(4, &Failure::Setup), 3.0);
        assert_eq!(d.report(10.0, Time::default()).status[0].level, 2);
    }
}
