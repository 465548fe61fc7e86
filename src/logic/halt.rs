//! The operator's pause, shared by the node and the bridge: `~/pause` (a latched reason) and the
//! stop topic (std_msgs/Bool, true = stop). Either one pauses; only `~/resume` ends a pause, and
//! only while the stop topic no longer says stop (releasing an emergency stop resets nothing by
//! itself, as on a robot controller).

use thiserror::Error;

/// Why `~/resume` did not resume.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum ResumeError {
    #[error("the stop topic still says stop: release it first")]
    StopSignal,
}

/// Whether, and why, a process is paused.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Halt {
    paused: Option<String>,
    stop_signal: bool,
}

impl Halt {
    pub fn is_paused(&self) -> bool {
        self.paused.is_some() || self.stop_signal
    }

    /// `~/pause` with a reason; true when this newly paused.
    pub fn pause(&mut self, reason: &str) -> bool {
        let newly = !self.is_paused();
        self.paused.get_or_insert_with(|| reason.to_string());
        newly
    }

    /// The stop topic's value; true when it newly says stop. Its release leaves the pause on.
    pub fn on_stop_signal(&mut self, stop: bool) -> bool {
        let newly = stop && !self.stop_signal;
        if !stop && self.stop_signal {
            self.paused.get_or_insert_with(|| "stop signal released, waiting for ~/resume".into());
        }
        self.stop_signal = stop;
        newly
    }

    /// `~/resume`: Ok(true) when a pause ended, Ok(false) when there was none.
    pub fn resume(&mut self) -> Result<bool, ResumeError> {
        if self.stop_signal {
            return Err(ResumeError::StopSignal);
        }
        Ok(self.paused.take().is_some())
    }

    /// Why paused (for statuses).
    pub fn reason(&self) -> String {
        match (&self.paused, self.stop_signal) {
            (_, true) => "stop signal".into(),
            (Some(r), false) => r.clone(),
            (None, false) => "not paused".into(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_resume_ends_a_pause_and_not_while_the_stop_signal_holds() {
        let mut h = Halt::default();
        assert!(!h.is_paused() && h.resume() == Ok(false));
        assert!(h.pause("operator") && !h.pause("again"));
        assert_eq!(h.reason(), "operator");
        assert_eq!(h.resume(), Ok(true));
        assert!(!h.is_paused());
        assert!(h.on_stop_signal(true) && !h.on_stop_signal(true));
        assert_eq!(
            (h.reason().as_str(), h.resume()),
            ("stop signal", Err(ResumeError::StopSignal))
        );
        assert!(!h.on_stop_signal(false));
        assert!(h.is_paused(), "releasing the stop signal resumes nothing");
        assert_eq!(h.resume(), Ok(true));
        assert!(!h.is_paused());
    }
}
