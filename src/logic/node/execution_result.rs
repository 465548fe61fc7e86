//! What the executor says became of an action: the final statuses on `topics.execution_status`
//! (std_msgs/String JSON). The vocabulary is the bridge's status (`crate::logic::bridge::status`):
//! `state` `done` or `failed` ends the action with that `sequence`; every other state (`idle`,
//! `planning`, `executing`, `gripper`, `paused`) is progress and is not a result. A failed status
//! names its `check` and `reason`.

use serde::Deserialize;
use thiserror::Error;

/// The end of one action, as the executor reported it.
#[derive(Debug, Clone, PartialEq)]
pub struct ExecutionResult {
    /// The `KeyframeAction.sequence` it answers.
    pub sequence: u64,
    /// `done`: carried out; otherwise the failed check and its reason.
    pub outcome: Outcome,
}

#[derive(Debug, Clone, PartialEq)]
pub enum Outcome {
    Done,
    Failed { check: String, reason: String },
}

#[derive(Debug, Error)]
pub enum ExecutionStatusError {
    #[error("not an execution status (JSON with `state` and `sequence`): {0}")]
    Json(#[from] serde_json::Error),
}

#[derive(Deserialize)]
struct Wire {
    state: String,
    sequence: u64,
    #[serde(default)]
    check: Option<String>,
    #[serde(default)]
    reason: Option<String>,
}

impl ExecutionResult {
    /// The result in a status message; `Ok(None)` for a status that is progress, not a result.
    pub fn parse(json: &str) -> Result<Option<Self>, ExecutionStatusError> {
        let w: Wire = serde_json::from_str(json)?;
        let outcome = match w.state.as_str() {
            "done" => Outcome::Done,
            "failed" => Outcome::Failed {
                check: w.check.unwrap_or_else(|| "unknown".into()),
                reason: w.reason.unwrap_or_default(),
            },
            _ => return Ok(None),
        };
        Ok(Some(Self { sequence: w.sequence, outcome }))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::logic::bridge::status::{BridgeState, BridgeStatus, Failure};

    #[test]
    fn reads_the_bridges_final_statuses_and_skips_progress() {
        let done = BridgeStatus::new(BridgeState::Done, 7).to_json();
        assert_eq!(
            ExecutionResult::parse(&done).unwrap(),
            Some(ExecutionResult { sequence: 7, outcome: Outcome::Done })
        );
        let failure = Failure::Frame { got: "camera_link".into(), want: "base_link".into() };
        let failed = BridgeStatus::failed(8, &failure).to_json();
        let r = ExecutionResult::parse(&failed).unwrap().unwrap();
        assert_eq!(r.sequence, 8);
        assert!(
            matches!(&r.outcome, Outcome::Failed { check, reason } if *check == failure.check() && reason.contains("camera_link")),
            "{r:?}"
        );
        for state in [BridgeState::Planning, BridgeState::Executing, BridgeState::Idle] {
            assert_eq!(
                ExecutionResult::parse(&BridgeStatus::new(state, 8).to_json()).unwrap(),
                None
            );
        }
    }

    #[test]
    fn malformed_statuses_are_errors() {
        assert!(ExecutionResult::parse("not json").is_err());
        assert!(ExecutionResult::parse(r#"{"state": "done"}"#).is_err());
        assert!(ExecutionResult::parse(r#"{"state": "done", "sequence": -1}"#).is_err());
    }
}
