//! The policy node's diagnostics: `<node>: policy` (state, reason, latencies, counts; the
//! worst level of the node) and one status per input (`<node>: points`, `<node>: joint_states`,
//! `<node>: instruction`).
//!
//! Levels:
//! - ERROR: the core's state is `error`; no point cloud or no joint state received at all (the
//!   camera or the robot driver is not there). A node without a policy does not start.
//! - WARN: the newest cloud or joint state is older than `staleness.cloud_s` /
//!   `staleness.joint_states_s` (the node waits; it goes on by itself when they come back);
//!   paused (`~/pause` or the stop topic); inference latency p95 over
//!   `diagnostics.latency_budget_ms`.
//! - OK otherwise. A rejected decision (no safe candidate, a refused instruction) is a decision,
//!   not a fault: it shows in `last_rejection`. The instruction is an event stream: its age is
//!   reported, never judged.

use super::{input_statuses, ms, InputRule, LatencyWindow, Level, RateTracker, Report};
use crate::logic::node::core::State;
use crate::logic::node::params::NodeParams;
use crate::msgs::diagnostics::DiagnosticArray;
use crate::msgs::{Header, PolicyStatus, Time};

/// The node's inputs, each with its receipt-rate tracker.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum NodeInput {
    /// The cloud of the camera at this index of `topics.points`.
    Points(usize),
    JointStates,
    Instruction,
}

/// What the node's diagnostics remember between reports.
#[derive(Debug, Clone)]
pub struct NodeDiagnostics {
    node_name: String,
    hardware_id: String,
    base_frame: String,
    latency_budget_ms: f64,
    /// One per camera, then joint states and instruction.
    rules: Vec<InputRule>,
    rates: Vec<RateTracker>,
    /// The newest status of the core, and when it came.
    status: Option<(PolicyStatus, f64)>,
    /// Decode + encode + sample + safety of each published action (ms).
    inference: LatencyWindow,
    /// Cloud receipt to action (ms).
    decision: LatencyWindow,
    actions_published: u64,
    last_action_sequence: u64,
    rejections: u64,
    last_rejection: Option<(String, f64)>,
}

impl NodeDiagnostics {
    pub fn new(node_name: &str, p: &NodeParams) -> Self {
        let rule = |name: String, topic: &str, stale_after_s, stale_param, missing, stale| {
            InputRule { name, topic: topic.to_string(), stale_after_s, stale_param, missing, stale }
        };
        let several = p.cloud_topics.len() > 1;
        let mut rules: Vec<InputRule> = p
            .cloud_topics
            .iter()
            .map(|topic| {
                rule(
                    if several { format!("points {topic}") } else { "points".to_string() },
                    topic,
                    Some(p.cloud_timeout_s),
                    "staleness.cloud_s",
                    Level::Error,
                    Level::Warn,
                )
            })
            .collect();
        rules.push(rule(
            "joint_states".into(),
            &p.topic_joint_states,
            Some(p.joint_states_timeout_s),
            "staleness.joint_states_s",
            Level::Error,
            Level::Warn,
        ));
        rules.push(rule(
            "instruction".into(),
            &p.topic_instruction,
            None,
            "",
            Level::Ok,
            Level::Ok,
        ));
        Self {
            node_name: node_name.to_string(),
            hardware_id: p.robot_model.clone(),
            base_frame: p.base_frame.clone(),
            latency_budget_ms: p.diagnostics_latency_budget_ms,
            rates: vec![RateTracker::default(); rules.len()],
            rules,
            status: None,
            inference: LatencyWindow::default(),
            decision: LatencyWindow::default(),
            actions_published: 0,
            last_action_sequence: 0,
            rejections: 0,
            last_rejection: None,
        }
    }

    /// A message of `input` received at `at_s` (the node's clock).
    pub fn on_input(&mut self, input: NodeInput, at_s: f64) {
        let cameras = self.rules.len() - 2;
        let k = match input {
            NodeInput::Points(k) => k.min(cameras.saturating_sub(1)),
            NodeInput::JointStates => cameras,
            NodeInput::Instruction => cameras + 1,
        };
        self.rates[k].record(at_s);
    }

    /// A status the core published at `at_s`: its state, and on an action its latencies.
    pub fn on_status(&mut self, status: &PolicyStatus, at_s: f64) {
        if status.state == State::ActionPublished as u8
            && status.last_action_sequence != self.last_action_sequence
        {
            self.last_action_sequence = status.last_action_sequence;
            self.actions_published += 1;
            let inference = status.latency_decode_ms
                + status.latency_encode_ms
                + status.latency_sample_ms
                + status.latency_safety_ms;
            self.inference.record(f64::from(inference));
            self.decision.record(f64::from(status.latency_total_ms));
        }
        if status.state == State::Rejected as u8 || status.state == State::Error as u8 {
            self.rejections += 1;
            self.last_rejection = Some((status.reason.clone(), at_s));
        }
        self.status = Some((status.clone(), at_s));
    }

    /// The array to publish as of `now_s`, stamped `stamp`.
    pub fn report(&self, now_s: f64, stamp: Time) -> DiagnosticArray {
        let (name, hw) = (self.node_name.as_str(), self.hardware_id.as_str());
        let mut main = Report::new(name, "policy", hw);
        let (mut statuses, input_problems) =
            input_statuses(name, hw, &self.rules, &self.rates, now_s);
        let state_name = match &self.status {
            Some((s, _)) => s.state_name.clone(),
            None => "starting".to_string(),
        };
        match &self.status {
            Some((s, _)) if s.state == State::Error as u8 => {
                main.raise(Level::Error, format!("error: {}", s.reason));
            }
            Some((s, _)) if s.state == State::Paused as u8 => {
                main.raise(Level::Warn, s.reason.clone());
            }
            _ => {}
        }
        for (level, text) in input_problems {
            main.raise(level, text);
        }
        let p95 = self.inference.p95();
        if let Some(p95) = p95.filter(|&v| v > self.latency_budget_ms) {
            main.raise(
                Level::Warn,
                format!(
                    "inference latency p95 {p95:.0} ms over the {:.0} ms budget (diagnostics.latency_budget_ms)",
                    self.latency_budget_ms
                ),
            );
        }
        let status = self.status.as_ref();
        let reason = status.map_or(String::new(), |(s, _)| s.reason.clone());
        main.value("state", &state_name)
            .value("reason", &reason)
            .value("policy", status.map_or("", |(s, _)| s.policy.as_str()))
            .value("untrained", status.is_some_and(|(s, _)| s.untrained))
            .value("episode_id", status.map_or(0, |(s, _)| s.episode_id))
            .value("keyframes_in_episode", status.map_or(0, |(s, _)| s.keyframes_in_episode))
            .value("actions_published", self.actions_published)
            .value("last_action_sequence", self.last_action_sequence)
            .value("inference_latency_p50_ms", ms(self.inference.p50()))
            .value("inference_latency_p95_ms", ms(p95))
            .value("decision_latency_p50_ms", ms(self.decision.p50()))
            .value("decision_latency_p95_ms", ms(self.decision.p95()))
            .value("latency_samples", self.inference.len())
            .value("latency_budget_ms", format!("{:.0}", self.latency_budget_ms))
            .value("rejections", self.rejections)
            .value("last_rejection", self.last_rejection.as_ref().map_or("", |(r, _)| r.as_str()))
            .value(
                "last_rejection_age_s",
                self.last_rejection
                    .as_ref()
                    .map_or("never".into(), |(_, t)| format!("{:.1}", now_s - t)),
            )
            .value(
                "status_age_s",
                status.map_or("never".into(), |(_, t)| format!("{:.2}", (now_s - t).max(0.0))),
            );
        let ok = format!("{state_name}: {reason}");
        statuses.insert(0, main.build(&ok));
        DiagnosticArray {
            header: Header { stamp, frame_id: self.base_frame.clone() },
            status: statuses,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn value<'a>(a: &'a DiagnosticArray, status: &str, key: &str) -> &'a str {
        let s = a.status.iter().find(|s| s.name == status).expect(status);
        s.values.iter().find(|kv| kv.key == key).map(|kv| kv.value.as_str()).expect(key)
    }

    fn level(a: &DiagnosticArray, status: &str) -> u8 {
        a.status.iter().find(|s| s.name == status).expect(status).level
    }

    fn status(state: State, reason: &str) -> PolicyStatus {
        PolicyStatus {
            state: state as u8,
            state_name: state.name().into(),
            reason: reason.into(),
            ..PolicyStatus::default()
        }
    }

    fn action(sequence: u64, inference_ms: f32) -> PolicyStatus {
        PolicyStatus {
            last_action_sequence: sequence,
            latency_decode_ms: 0.5 * inference_ms,
            latency_sample_ms: 0.5 * inference_ms,
            latency_total_ms: inference_ms + 10.0,
            ..status(State::ActionPublished, "action")
        }
    }

    /// 10 Hz clouds and 50 Hz joint states from 0 to `until_s`.
    fn flowing(d: &mut NodeDiagnostics, until_s: f64) {
        let mut t = 0.0;
        while t <= until_s + 1e-9 {
            d.on_input(NodeInput::JointStates, t);
            if ((t * 50.0).round() as i64) % 5 == 0 {
                d.on_input(NodeInput::Points(0), t);
            }
            t += 0.02;
        }
    }

    fn diag() -> NodeDiagnostics {
        let p = NodeParams {
            cloud_timeout_s: 2.0,
            joint_states_timeout_s: 0.5,
            ..NodeParams::default()
        };
        NodeDiagnostics::new("pdfactor", &p)
    }

    #[test]
    fn missing_inputs_are_an_error_and_name_themselves() {
        let d = diag();
        let a = d.report(1.0, Time::default());
        let names: Vec<&str> = a.status.iter().map(|s| s.name.as_str()).collect();
        assert_eq!(
            names,
            [
                "pdfactor: policy",
                "pdfactor: points",
                "pdfactor: joint_states",
                "pdfactor: instruction"
            ]
        );
        assert_eq!((level(&a, "pdfactor: policy"), level(&a, "pdfactor: instruction")), (2, 0));
        let msg = &a.status[0].message;
        assert!(
            msg.contains("points: nothing received on /points") && msg.contains("joint_states"),
            "{msg}"
        );
        assert_eq!(value(&a, "pdfactor: policy", "state"), "starting");
    }

    #[test]
    fn flowing_inputs_are_ok_and_a_stale_cloud_warns_by_name() {
        let mut d = diag();
        flowing(&mut d, 10.0);
        d.on_status(&status(State::Idle, "waiting for an instruction"), 10.0);
        let a = d.report(10.0, Time::default());
        assert_eq!(level(&a, "pdfactor: policy"), 0, "{:?}", a.status[0]);
        assert_eq!(a.status[0].message, "idle: waiting for an instruction");
        let rate: f64 = value(&a, "pdfactor: points", "rate_hz").parse().unwrap();
        assert!((rate - 10.0).abs() < 0.3, "{rate}");
        let rate: f64 = value(&a, "pdfactor: joint_states", "rate_hz").parse().unwrap();
        assert!((rate - 50.0).abs() < 1.0, "{rate}");
        // Joint states go on, clouds stop at 10 s: fresh until 12 s, stale after.
        let mut t = 10.02;
        while t < 12.5 {
            d.on_input(NodeInput::JointStates, t);
            t += 0.02;
        }
        assert_eq!(level(&d.report(11.9, Time::default()), "pdfactor: policy"), 0);
        let a = d.report(12.5, Time::default());
        assert_eq!((level(&a, "pdfactor: policy"), level(&a, "pdfactor: points")), (1, 1));
        assert_eq!(level(&a, "pdfactor: joint_states"), 0);
        assert!(a.status[0].message.contains("points: stale"), "{}", a.status[0].message);
    }

    #[test]
    fn the_latency_budget_warns_on_p95_not_on_one_outlier() {
        let mut d = diag();
        flowing(&mut d, 10.0);
        let budget = d.latency_budget_ms as f32;
        for k in 1..=40 {
            d.on_status(&action(k, 0.2 * budget), 10.0);
        }
        d.on_status(&action(41, 3.0 * budget), 10.0);
        let a = d.report(10.0, Time::default());
        assert_eq!(level(&a, "pdfactor: policy"), 0, "{}", a.status[0].message);
        assert_eq!(value(&a, "pdfactor: policy", "actions_published"), "41");
        // The same action's status seen again is not another action.
        d.on_status(&action(41, 3.0 * budget), 10.0);
        for k in 42..=46 {
            d.on_status(&action(k, 3.0 * budget), 10.0);
        }
        let a = d.report(10.0, Time::default());
        assert_eq!(value(&a, "pdfactor: policy", "actions_published"), "46");
        assert_eq!(level(&a, "pdfactor: policy"), 1);
        assert!(
            a.status[0].message.contains("diagnostics.latency_budget_ms"),
            "{}",
            a.status[0].message
        );
        let p50: f64 = value(&a, "pdfactor: policy", "inference_latency_p50_ms").parse().unwrap();
        assert!((p50 - 0.2 * d.latency_budget_ms).abs() < 0.1, "{p50}");
        let d50: f64 = value(&a, "pdfactor: policy", "decision_latency_p50_ms").parse().unwrap();
        assert!((d50 - p50 - 10.0).abs() < 0.1, "{d50}");
    }

    #[test]
    fn error_state_is_an_error_paused_a_warning_and_rejections_are_kept() {
        let mut d = diag();
        flowing(&mut d, 10.0);
        d.on_status(&status(State::Rejected, "no safe candidate among 16"), 9.0);
        d.on_status(&status(State::Idle, "waiting"), 9.5);
        let a = d.report(10.0, Time::default());
        assert_eq!(level(&a, "pdfactor: policy"), 0);
        assert_eq!(value(&a, "pdfactor: policy", "last_rejection"), "no safe candidate among 16");
        assert_eq!(value(&a, "pdfactor: policy", "last_rejection_age_s"), "1.0");
        assert_eq!(value(&a, "pdfactor: policy", "rejections"), "1");
        d.on_status(&status(State::Paused, "paused: ~/pause"), 10.0);
        let a = d.report(10.0, Time::default());
        assert_eq!(
            (level(&a, "pdfactor: policy"), a.status[0].message.as_str()),
            (1, "paused: ~/pause")
        );
        d.on_status(&status(State::Error, "publishing the action failed"), 10.0);
        let a = d.report(10.0, Time::default());
        assert_eq!(level(&a, "pdfactor: policy"), 2);
        assert!(a.status[0].message.starts_with("error: publishing"), "{}", a.status[0].message);
    }
}
