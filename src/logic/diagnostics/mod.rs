//! What node and bridge publish on `/diagnostics` (diagnostic_msgs/DiagnosticArray), without
//! DDS and without a clock of their own: the receipt rate and age of every input
//! ([`rate::RateTracker`]), recent latencies with percentiles ([`latency::LatencyWindow`]), and
//! the level rules, per process in [`node`] and [`bridge`]. The adapters record receipts and
//! statuses as they happen and publish [`node::NodeDiagnostics::report`] /
//! [`bridge::BridgeDiagnostics::report`] at `diagnostics.rate_hz`.
//!
//! Levels (diagnostic_msgs/DiagnosticStatus): OK 0, WARN 1, ERROR 2; STALE 3 is left to
//! aggregators (a status that stops coming). A process's main status carries the worst level
//! of its parts, with every problem in its message.

pub mod bridge;
pub mod latency;
pub mod node;
pub mod rate;

use std::fmt::Display;

use crate::msgs::diagnostics::{DiagnosticStatus, KeyValue};

pub use latency::LatencyWindow;
pub use rate::RateTracker;

/// DiagnosticStatus.level values.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum Level {
    Ok = 0,
    Warn = 1,
    Error = 2,
    Stale = 3,
}

/// One DiagnosticStatus in the making: the worst level raised, its problems, its values.
#[derive(Debug, Clone)]
pub struct Report {
    name: String,
    hardware_id: String,
    level: Level,
    problems: Vec<(Level, String)>,
    values: Vec<KeyValue>,
}

impl Report {
    /// A status called `<node_name>: <part>`.
    pub fn new(node_name: &str, part: &str, hardware_id: &str) -> Self {
        Self {
            name: format!("{node_name}: {part}"),
            hardware_id: hardware_id.to_string(),
            level: Level::Ok,
            problems: Vec::new(),
            values: Vec::new(),
        }
    }

    /// Adds a key/value pair.
    pub fn value(&mut self, key: &str, value: impl Display) -> &mut Self {
        self.values.push(KeyValue { key: key.to_string(), value: value.to_string() });
        self
    }

    /// Raises the level to at least `level`, with why.
    pub fn raise(&mut self, level: Level, problem: impl Into<String>) -> &mut Self {
        self.level = self.level.max(level);
        self.problems.push((level, problem.into()));
        self
    }

    pub fn level(&self) -> Level {
        self.level
    }

    /// The status: the message lists the problems (worst first), or is `ok_message` without any.
    pub fn build(mut self, ok_message: &str) -> DiagnosticStatus {
        let message = if self.problems.is_empty() {
            ok_message.to_string()
        } else {
            let mut problems = std::mem::take(&mut self.problems);
            problems.sort_by_key(|p| std::cmp::Reverse(p.0));
            problems.into_iter().map(|(_, p)| p).collect::<Vec<_>>().join("; ")
        };
        DiagnosticStatus {
            level: self.level as u8,
            name: self.name,
            message,
            hardware_id: self.hardware_id,
            values: self.values,
        }
    }
}

/// How an input stream counts towards the level.
#[derive(Debug, Clone, PartialEq)]
pub struct InputRule {
    /// The input's short name: the status is `<node>: <name>` and messages name it.
    pub name: String,
    pub topic: String,
    /// Older than this is stale (s) (None: an event stream, never stale).
    pub stale_after_s: Option<f64>,
    /// The parameter that sets `stale_after_s`, named in the message.
    pub stale_param: &'static str,
    /// The level when nothing was ever received.
    pub missing: Level,
    /// The level when the newest message is older than `stale_after_s`.
    pub stale: Level,
}

/// Every input's status, and the problems they add to the process's main status.
pub fn input_statuses(
    node_name: &str,
    hardware_id: &str,
    rules: &[InputRule],
    trackers: &[RateTracker],
    now_s: f64,
) -> (Vec<DiagnosticStatus>, Vec<(Level, String)>) {
    let mut statuses = Vec::with_capacity(rules.len() + 1);
    let mut problems = Vec::new();
    for (rule, tracker) in rules.iter().zip(trackers) {
        let (status, problem) = input_status(node_name, hardware_id, rule, tracker, now_s);
        statuses.push(status);
        problems.extend(problem);
    }
    (statuses, problems)
}

/// One input's status, and the problem it adds to the process's main status (if any).
pub fn input_status(
    node_name: &str,
    hardware_id: &str,
    rule: &InputRule,
    tracker: &RateTracker,
    now_s: f64,
) -> (DiagnosticStatus, Option<(Level, String)>) {
    let mut r = Report::new(node_name, &rule.name, hardware_id);
    let rate = tracker.rate_hz(now_s);
    let age = tracker.age_s(now_s);
    r.value("topic", &rule.topic)
        .value("rate_hz", format!("{rate:.2}"))
        .value("age_s", age.map_or("never".to_string(), |a| format!("{a:.3}")))
        .value("received", tracker.total())
        .value("rate_window_s", format!("{:.1}", tracker.window_s()));
    if let Some(limit) = rule.stale_after_s {
        r.value("stale_after_s", format!("{limit:.3}"));
    }
    let problem = match (age, rule.stale_after_s) {
        (None, _) => {
            Some((rule.missing, format!("{}: nothing received on {}", rule.name, rule.topic)))
        }
        (Some(a), Some(limit)) if a > limit => Some((
            rule.stale,
            format!(
                "{}: stale, last message {a:.1} s ago ({} {limit} s)",
                rule.name, rule.stale_param
            ),
        )),
        _ => None,
    };
    let problem = problem.filter(|(level, _)| *level > Level::Ok);
    if let Some((level, text)) = &problem {
        r.raise(*level, text.clone());
    }
    let ok = match age {
        None => format!("nothing received on {} yet", rule.topic),
        Some(a) => format!("{rate:.1} Hz, last {a:.2} s ago"),
    };
    (r.build(&ok), problem)
}

/// A latency for the values (ms, one decimal; `none` without samples).
pub(crate) fn ms(v: Option<f64>) -> String {
    v.map_or("none".to_string(), |v| format!("{v:.1}"))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rule(missing: Level, stale: Level) -> InputRule {
        InputRule {
            name: "points".to_string(),
            topic: "/points".into(),
            stale_after_s: Some(2.0),
            stale_param: "staleness.cloud_s",
            missing,
            stale,
        }
    }

    fn value<'a>(s: &'a DiagnosticStatus, key: &str) -> &'a str {
        s.values.iter().find(|kv| kv.key == key).map(|kv| kv.value.as_str()).unwrap_or("<absent>")
    }

    #[test]
    fn an_input_is_ok_fresh_stale_after_its_limit_and_missing_when_never_seen() {
        let mut t = RateTracker::default();
        let r = rule(Level::Error, Level::Warn);
        let (s, p) = input_status("pdfactor", "ur5e", &r, &t, 1.0);
        assert_eq!((s.level, p.as_ref().map(|p| p.0)), (2, Some(Level::Error)));
        assert_eq!(s.name, "pdfactor: points");
        assert!(s.message.contains("nothing received on /points"), "{}", s.message);
        assert_eq!(value(&s, "age_s"), "never");
        for k in 0..=20 {
            t.record(k as f64 * 0.1);
        }
        let (s, p) = input_status("pdfactor", "ur5e", &r, &t, 2.0);
        assert_eq!((s.level, p), (0, None));
        assert_eq!(value(&s, "rate_hz"), "10.00");
        assert_eq!(value(&s, "age_s"), "0.000");
        // Exactly at the limit is still fresh; just past it is stale.
        assert_eq!(input_status("pdfactor", "ur5e", &r, &t, 4.0).0.level, 0);
        let (s, p) = input_status("pdfactor", "ur5e", &r, &t, 4.01);
        assert_eq!((s.level, p.map(|p| p.0)), (1, Some(Level::Warn)));
        assert!(
            s.message.starts_with("points: stale") && s.message.contains("staleness.cloud_s 2 s"),
            "{}",
            s.message
        );
    }

    #[test]
    fn an_optional_input_never_seen_stays_ok() {
        let t = RateTracker::default();
        let (s, p) = input_status("b", "ur5e", &rule(Level::Ok, Level::Warn), &t, 10.0);
        assert_eq!((s.level, p), (0, None));
        assert_eq!(s.message, "nothing received on /points yet");
    }

    #[test]
    fn an_event_stream_is_never_stale() {
        let mut t = RateTracker::default();
        t.record(0.0);
        let r = InputRule { stale_after_s: None, ..rule(Level::Ok, Level::Warn) };
        let (s, p) = input_status("n", "h", &r, &t, 1000.0);
        assert_eq!((s.level, p), (0, None));
        assert_eq!(value(&s, "stale_after_s"), "<absent>");
    }

    #[test]
    fn a_report_keeps_the_worst_level_and_every_problem() {
        let mut r = Report::new("n", "policy", "ur5e");
        r.raise(Level::Warn, "a").raise(Level::Error, "b").raise(Level::Warn, "c");
        let s = r.build("fine");
        assert_eq!((s.level, s.message.as_str()), (2, "b; a; c"));
        assert_eq!(Report::new("n", "p", "h").build("fine").message, "fine");
    }
}
