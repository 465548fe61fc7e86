//! When the node acts: the episode state machine, free of ROS and of clocks (callers pass
//! times in), so the live node and `replay` share it.
//!
//! ```text
//!            instruction "pick ..."                 cloud newer than last action, taken after
//!   Idle ───────────────────────────▶ Active ──────  the arm settled (or trigger) ──▶ Infer
//!    ▲   ◀── "" instruction / max_keyframes ──┘  ▲                                     │
//!    │                                           └──── action published / rejected ◀───┘
//!  new instruction while Active = new episode (keyframe count restarts)
//! ```
//! Inputs older than their staleness limit are not used; every "not now" carries a reason
//! that the node publishes in its status.
//!
//! With an executor that reports ([`ExecutorWait`]), a published action is followed by a wait
//! for its result (`done` or `failed`, [`EpisodeMachine::on_result`]); the next inference uses a
//! cloud received after that result. A failure is retried on such a cloud, up to
//! `max_failures` in a row; one more, or no result within `result_timeout_s`, ends the episode
//! with the reason. The wait outlives the episode: a new instruction while the arm still
//! carries out the last action waits for its result too.

/// Inputs the machine looks at, as seen at time `now_s` (seconds on the caller's clock).
#[derive(Debug, Clone, Default)]
pub struct Snapshot {
    pub now_s: f64,
    /// Latest cloud: (header stamp ns, receipt time s); with several cameras the oldest stamp
    /// and the oldest receipt time of their latest clouds.
    pub cloud: Option<(i64, f64)>,
    /// With several cameras, the topic the cloud figures are about (the one without a cloud,
    /// or the one received longest ago), named in the reasons.
    pub cloud_source: Option<String>,
    /// Receipt time of the latest usable joint state; `None` if none or unusable.
    pub joints_received_s: Option<f64>,
    /// Why the latest joint state is unusable (unknown joint names, ...), if it is.
    pub joints_problem: Option<String>,
    pub at_rest: bool,
    /// Earliest cloud stamp that counts as taken at rest.
    pub settled_from_ns: Option<i64>,
    /// Where the robot is now (latest usable joint state), if known.
    pub posture: Option<Posture>,
}

/// Arm joints (rad) and gripper opening (0 closed ..= 1 open, if the gripper is known).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Posture {
    pub arm_q: [f64; 6],
    pub gripper_opening: Option<f32>,
}

/// Default of [`EpisodeMachine::moved_rad`] (and of the `trigger.moved_rad` parameter).
pub const MOVED_RAD: f64 = 0.01;

/// A gripper opening change that counts as motion (a tenth of its range).
pub const MOVED_GRIPPER: f32 = 0.1;

impl Posture {
    /// Whether `now` is far enough from `self` to count as having moved: a joint more than
    /// `moved_rad` away, or the gripper opening changed by more than [`MOVED_GRIPPER`].
    pub fn moved_to(&self, now: &Posture, moved_rad: f64) -> bool {
        let arm = self.arm_q.iter().zip(now.arm_q.iter()).any(|(a, b)| (a - b).abs() > moved_rad);
        let gripper = matches!((self.gripper_opening, now.gripper_opening), (Some(a), Some(b)) if (a - b).abs() > MOVED_GRIPPER);
        arm || gripper
    }
}

/// An inference the machine started: the rest period and cloud it used and where the robot was.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Pending {
    settled_from_ns: Option<i64>,
    cloud_ns: i64,
    posture: Option<Posture>,
}

#[derive(Debug, Clone, PartialEq)]
pub enum Decision {
    /// Run the policy on the latest cloud (`cloud_stamp_ns`).
    Infer { cloud_stamp_ns: i64, triggered: bool },
    /// No episode is active.
    Idle(String),
    /// The episode ended now for want of its executor's result (the reason, for a warning).
    Ended(String),
    /// An episode is active but some condition is not met.
    Wait(String),
}

#[derive(Debug, Clone, PartialEq)]
pub struct Episode {
    pub id: u32,
    pub instruction: String,
    pub keyframes: u32,
    /// When the instruction arrived (caller's clock): older clouds do not answer it.
    pub started_s: f64,
}

/// How the machine waits for the executor's results (`None` in [`EpisodeMachine::executor`]:
/// it does not, and `retry_s` paces it instead).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ExecutorWait {
    /// No result this long after an action was published ends the episode (s, caller's clock).
    pub result_timeout_s: f64,
    /// Failed actions in a row that are retried; one more ends the episode.
    pub max_failures: u32,
}

/// An action published and not yet answered by the executor.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Awaited {
    sequence: u64,
    since_s: f64,
}

#[derive(Debug, Clone)]
pub struct EpisodeMachine {
    pub auto_trigger: bool,
    pub max_keyframes: u32,
    pub cloud_timeout_s: f64,
    pub joints_timeout_s: f64,
    /// After a published action, wait for the arm to move before the next automatic inference,
    /// at most this long (s, measured on the cloud stamps, so that replay at any rate decides
    /// as the live node); 0 = do not wait. An action the executor refused (the arm stays still)
    /// is retried after it, instead of on every new cloud.
    pub retry_s: f64,
    /// How far a joint must be from where it was when the action was decided for the arm to
    /// count as having moved (rad). Displacement, not speed: a grasped handle or a settling
    /// gripper makes speed blips with the action not yet executed (a queued or refused action),
    /// and inferring on such a blip answers a cloud from before the action ran.
    pub moved_rad: f64,
    /// Wait for the executor's result of each action (see [`ExecutorWait`]).
    pub executor: Option<ExecutorWait>,
    episode: Option<Episode>,
    /// The action whose result is awaited.
    awaiting_result: Option<Awaited>,
    /// The last result's sequence and receipt time: clouds received before it do not count.
    last_result: Option<(u64, f64)>,
    /// Failed results in a row in this episode.
    failures_in_row: u32,
    /// The latest automatic inference (until its outcome).
    inferring: Option<Pending>,
    /// The same, for the last published action while the arm has not moved since.
    awaiting_motion: Option<Pending>,
    next_id: u32,
    last_consumed_cloud_ns: Option<i64>,
    trigger_pending: bool,
    idle_reason: String,
}

impl EpisodeMachine {
    pub fn new(
        auto_trigger: bool,
        max_keyframes: u32,
        cloud_timeout_s: f64,
        joints_timeout_s: f64,
    ) -> Self {
        Self {
            auto_trigger,
            max_keyframes,
            cloud_timeout_s,
            joints_timeout_s,
            retry_s: 0.0,
            moved_rad: MOVED_RAD,
            executor: None,
            episode: None,
            awaiting_result: None,
            last_result: None,
            failures_in_row: 0,
            inferring: None,
            awaiting_motion: None,
            next_id: 1,
            last_consumed_cloud_ns: None,
            trigger_pending: false,
            idle_reason: "no instruction yet".into(),
        }
    }

    pub fn episode(&self) -> Option<&Episode> {
        self.episode.as_ref()
    }

    /// A new instruction starts a new episode; an empty (or blank) one ends the current one.
    /// Returns a line for the log.
    pub fn on_instruction(&mut self, text: &str, now_s: f64) -> String {
        let text = text.trim();
        if text.is_empty() {
            self.trigger_pending = false;
            return match self.episode.take() {
                Some(e) => {
                    self.idle_reason = format!("episode {} ended by an empty instruction", e.id);
                    self.idle_reason.clone()
                }
                None => {
                    self.idle_reason =
                        "empty instruction received; waiting for an instruction".into();
                    self.idle_reason.clone()
                }
            };
        }
        let id = self.next_id;
        self.next_id += 1;
        self.awaiting_motion = None;
        self.failures_in_row = 0;
        self.episode =
            Some(Episode { id, instruction: text.to_string(), keyframes: 0, started_s: now_s });
        format!("episode {id} started: '{text}'")
    }

    pub fn on_trigger(&mut self) {
        self.trigger_pending = true;
    }

    /// What to do now.
    pub fn decide(&mut self, s: &Snapshot) -> Decision {
        let Some(ep) = &self.episode else {
            self.trigger_pending = false;
            return Decision::Idle(self.idle_reason.clone());
        };
        if self.max_keyframes > 0 && ep.keyframes >= self.max_keyframes {
            let msg =
                format!("episode {} ended after max_keyframes = {}", ep.id, self.max_keyframes);
            self.episode = None;
            self.idle_reason = msg.clone();
            return Decision::Idle(msg);
        }
        if let (Some(a), Some(wait)) = (self.awaiting_result, self.executor) {
            let waited_s = s.now_s - a.since_s;
            if waited_s <= wait.result_timeout_s {
                return Decision::Wait(format!(
                    "waiting for the executor's result of action {} ({waited_s:.1} s, limit {:.0} s)",
                    a.sequence, wait.result_timeout_s
                ));
            }
            self.awaiting_result = None;
            let msg = format!(
                "episode {} ended: no result for action {} from the executor within {:.0} s (executor.result_timeout_s; is the executor running and publishing on topics.execution_status?)",
                ep.id, a.sequence, wait.result_timeout_s
            );
            self.end_episode(&msg);
            return Decision::Ended(msg);
        }
        let on = s.cloud_source.as_ref().map_or(String::new(), |t| format!(" on {t}"));
        let Some((cloud_ns, cloud_rx)) = s.cloud else {
            return Decision::Wait(format!("no point cloud received yet{on}"));
        };
        let cloud_age = s.now_s - cloud_rx;
        if cloud_age > self.cloud_timeout_s {
            return Decision::Wait(format!(
                "latest point cloud{on} is stale: {cloud_age:.2} s old (limit {:.2} s)",
                self.cloud_timeout_s
            ));
        }
        if cloud_rx < ep.started_s {
            return Decision::Wait(format!(
                "waiting for a point cloud{on} received after the instruction"
            ));
        }
        if let Some((sequence, at_s)) = self.last_result {
            if cloud_rx < at_s {
                return Decision::Wait(format!(
                    "waiting for a point cloud{on} received after action {sequence} ended"
                ));
            }
        }
        if let Some(problem) = &s.joints_problem {
            return Decision::Wait(format!("joint states unusable: {problem}"));
        }
        let Some(js_rx) = s.joints_received_s else {
            return Decision::Wait("no joint states received yet".into());
        };
        let js_age = s.now_s - js_rx;
        if js_age > self.joints_timeout_s {
            return Decision::Wait(format!(
                "joint states are stale: {js_age:.2} s old (limit {:.2} s)",
                self.joints_timeout_s
            ));
        }
        if self.trigger_pending {
            return Decision::Infer { cloud_stamp_ns: cloud_ns, triggered: true };
        }
        if !self.auto_trigger {
            return Decision::Wait(
                "automatic triggering is off; waiting for the trigger topic".into(),
            );
        }
        if let Some(p) = self.awaiting_motion {
            let moved = match (p.posture, s.posture) {
                // The arm (or gripper) is somewhere else now: the action was executed.
                (Some(then), Some(now)) => then.moved_to(&now, self.moved_rad),
                // Without positions: moving now, or settled again since (a new rest period).
                _ => !s.at_rest || s.settled_from_ns != p.settled_from_ns,
            };
            if moved {
                self.awaiting_motion = None;
            } else if ((cloud_ns - p.cloud_ns) as f64) < self.retry_s * 1e9 {
                return Decision::Wait(format!(
                    "waiting for the arm to move after the last action (retrying {:.1} s after it)",
                    self.retry_s
                ));
            } else {
                self.awaiting_motion = None;
            }
        }
        if self.last_consumed_cloud_ns.is_some_and(|last| cloud_ns <= last) {
            return Decision::Wait(format!(
                "waiting for a point cloud{on} newer than the last one used"
            ));
        }
        if !s.at_rest {
            return Decision::Wait("waiting for the arm to come to rest".into());
        }
        match s.settled_from_ns {
            Some(from) if cloud_ns >= from => {
                self.inferring = Some(Pending {
                    settled_from_ns: s.settled_from_ns,
                    cloud_ns,
                    posture: s.posture,
                });
                Decision::Infer { cloud_stamp_ns: cloud_ns, triggered: false }
            }
            _ => Decision::Wait(format!("latest point cloud{on} was taken before the arm settled")),
        }
    }

    /// Records the outcome of an inference on the cloud stamped `cloud_stamp_ns`: the sequence
    /// of the action published at `now_s`, or `None`. A rejected cloud (undecodable, unsafe
    /// action) is consumed too, so it is not retried forever.
    pub fn on_outcome(&mut self, cloud_stamp_ns: i64, published: Option<u64>, now_s: f64) {
        self.last_consumed_cloud_ns =
            Some(self.last_consumed_cloud_ns.map_or(cloud_stamp_ns, |l| l.max(cloud_stamp_ns)));
        self.trigger_pending = false;
        let inferring = self.inferring.take();
        if let Some(sequence) = published {
            if let Some(ep) = self.episode.as_mut() {
                ep.keyframes += 1;
            }
            if self.executor.is_some() {
                self.awaiting_result = Some(Awaited { sequence, since_s: now_s });
            } else if self.retry_s > 0.0 {
                self.awaiting_motion = inferring;
            }
        }
    }

    /// The executor's result for action `sequence`, received at `at_s`. Results for an action
    /// that is not awaited (an older one, another node's) change nothing and give `None`;
    /// otherwise a line for the log, and whether it ended the episode.
    pub fn on_result(
        &mut self,
        sequence: u64,
        failure: Option<&str>,
        at_s: f64,
    ) -> Option<(String, bool)> {
        let wait = self.executor?;
        if self.awaiting_result.is_none_or(|a| a.sequence != sequence) {
            return None;
        }
        self.awaiting_result = None;
        self.last_result = Some((sequence, at_s));
        let Some(why) = failure else {
            self.failures_in_row = 0;
            return Some((format!("action {sequence} done"), false));
        };
        self.failures_in_row += 1;
        let n = self.failures_in_row;
        match &self.episode {
            Some(ep) if n > wait.max_failures => {
                let msg = format!(
                    "episode {} ended: action {sequence} failed ({why}), {n} failure(s) in a row (executor.max_failures {})",
                    ep.id, wait.max_failures
                );
                self.end_episode(&msg);
                Some((msg, true))
            }
            Some(_) => Some((
                format!(
                    "action {sequence} failed ({why}); retrying on a new cloud (failure {n} of {} allowed in a row)",
                    wait.max_failures
                ),
                false,
            )),
            None => Some((format!("action {sequence} failed ({why}) after its episode ended"), false)),
        }
    }

    fn end_episode(&mut self, reason: &str) {
        self.episode = None;
        self.trigger_pending = false;
        self.idle_reason = reason.to_string();
    }

    /// Forget the last consumed cloud stamp (the cloud publisher restarted with an older clock).
    pub fn on_cloud_clock_reset(&mut self) {
        self.last_consumed_cloud_ns = None;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ready(now: f64, cloud_ns: i64) -> Snapshot {
        Snapshot {
            now_s: now,
            cloud: Some((cloud_ns, now - 0.1)),
            cloud_source: None,
            joints_received_s: Some(now - 0.01),
            joints_problem: None,
            at_rest: true,
            settled_from_ns: Some(0),
            posture: None,
        }
    }

    #[test]
    fn reasons_name_the_camera_when_there_are_several() {
        let mut m = EpisodeMachine::new(true, 0, 2.0, 0.5);
        m.on_instruction("open the drawer", 0.0);
        let left = Some("/left/points".to_string());
        let none = Snapshot { cloud: None, cloud_source: left.clone(), ..ready(1.0, 5) };
        assert_eq!(
            m.decide(&none),
            Decision::Wait("no point cloud received yet on /left/points".into())
        );
        let stale = Snapshot { cloud: Some((5, 0.0)), cloud_source: left, ..ready(3.0, 5) };
        match m.decide(&stale) {
            Decision::Wait(r) => {
                assert!(r.starts_with("latest point cloud on /left/points is stale"), "{r}")
            }
            d => panic!("{d:?}"),
        }
    }

    #[test]
    fn idle_until_instruction_then_infers_once_per_cloud() {
        let mut m = EpisodeMachine::new(true, 0, 2.0, 0.5);
        assert!(matches!(m.decide(&ready(10.0, 5)), Decision::Idle(_)));
        m.on_instruction("pick up the red block", 0.0);
        assert_eq!(
            m.decide(&ready(10.0, 5)),
            Decision::Infer { cloud_stamp_ns: 5, triggered: false }
        );
        m.on_outcome(5, Some(1), 0.0);
        assert!(matches!(m.decide(&ready(10.1, 5)), Decision::Wait(r) if r.contains("newer")));
        assert!(matches!(m.decide(&ready(10.2, 6)), Decision::Infer { cloud_stamp_ns: 6, .. }));
        assert_eq!(m.episode().unwrap().keyframes, 1);
    }

    #[test]
    fn waits_for_rest_and_for_a_cloud_taken_after_settling() {
        let mut m = EpisodeMachine::new(true, 0, 2.0, 0.5);
        m.on_instruction("press the button", 0.0);
        let moving = Snapshot { at_rest: false, settled_from_ns: None, ..ready(1.0, 100) };
        assert!(matches!(m.decide(&moving), Decision::Wait(r) if r.contains("rest")));
        let early = Snapshot { settled_from_ns: Some(200), ..ready(1.0, 100) };
        assert!(
            matches!(m.decide(&early), Decision::Wait(r) if r.contains("before the arm settled"))
        );
        let ok = Snapshot { settled_from_ns: Some(200), ..ready(1.0, 250) };
        assert!(matches!(m.decide(&ok), Decision::Infer { .. }));
    }

    #[test]
    fn stale_inputs_are_not_used() {
        let mut m = EpisodeMachine::new(true, 0, 2.0, 0.5);
        m.on_instruction("open the drawer", 0.0);
        let stale_cloud = Snapshot { cloud: Some((5, 0.0)), ..ready(3.0, 5) };
        assert!(
            matches!(m.decide(&stale_cloud), Decision::Wait(r) if r.contains("stale") && r.contains("cloud"))
        );
        let stale_js = Snapshot { joints_received_s: Some(1.0), ..ready(3.0, 5) };
        assert!(
            matches!(m.decide(&stale_js), Decision::Wait(r) if r.contains("joint states are stale"))
        );
        let bad_js = Snapshot {
            joints_received_s: None,
            joints_problem: Some("lacks wrist_3_joint".into()),
            ..ready(3.0, 5)
        };
        assert!(matches!(m.decide(&bad_js), Decision::Wait(r) if r.contains("wrist_3_joint")));
    }

    #[test]
    fn empty_instruction_and_max_keyframes_end_the_episode() {
        let mut m = EpisodeMachine::new(true, 2, 2.0, 0.5);
        m.on_instruction("stack the blocks", 0.0);
        m.on_outcome(1, Some(1), 0.0);
        m.on_outcome(2, Some(1), 0.0);
        assert!(
            matches!(m.decide(&ready(1.0, 3)), Decision::Idle(r) if r.contains("max_keyframes"))
        );
        assert!(m.episode().is_none());
        m.on_instruction("stack the blocks again", 0.0);
        assert_eq!(m.episode().unwrap().id, 2);
        assert!(matches!(m.decide(&ready(1.0, 3)), Decision::Infer { .. }));
        m.on_instruction("   ", 0.0);
        assert!(
            matches!(m.decide(&ready(1.0, 3)), Decision::Idle(r) if r.contains("empty instruction"))
        );
    }

    #[test]
    fn clouds_received_before_the_instruction_do_not_answer_it() {
        let mut m = EpisodeMachine::new(true, 0, 2.0, 0.5);
        m.on_instruction("pick", 10.0);
        let old = Snapshot { cloud: Some((5, 9.95)), ..ready(10.0, 5) };
        assert!(matches!(m.decide(&old), Decision::Wait(r) if r.contains("after the instruction")));
        let fresh = Snapshot { cloud: Some((6, 10.05)), ..ready(10.1, 6) };
        assert!(matches!(m.decide(&fresh), Decision::Infer { cloud_stamp_ns: 6, .. }));
    }

    #[test]
    fn trigger_infers_while_moving_and_manual_mode_waits_for_it() {
        let mut m = EpisodeMachine::new(false, 0, 2.0, 0.5);
        m.on_instruction("pick", 0.0);
        let moving = Snapshot { at_rest: false, ..ready(1.0, 7) };
        assert!(matches!(m.decide(&moving), Decision::Wait(r) if r.contains("trigger")));
        m.on_trigger();
        assert_eq!(m.decide(&moving), Decision::Infer { cloud_stamp_ns: 7, triggered: true });
        m.on_outcome(7, None, 0.0);
        assert!(matches!(m.decide(&moving), Decision::Wait(_)));
    }

    #[test]
    fn rejected_cloud_is_consumed() {
        let mut m = EpisodeMachine::new(true, 0, 2.0, 0.5);
        m.on_instruction("pick", 0.0);
        m.on_outcome(9, None, 0.0);
        assert!(matches!(m.decide(&ready(1.0, 9)), Decision::Wait(_)));
        assert_eq!(m.episode().unwrap().keyframes, 0);
        m.on_cloud_clock_reset();
        assert!(matches!(m.decide(&ready(1.0, 9)), Decision::Infer { .. }));
    }

    #[test]
    fn after_an_action_it_waits_for_motion_or_retries_after_retry_s() {
        let mut m = EpisodeMachine::new(true, 0, 2.0, 0.5);
        m.retry_s = 2.0;
        const S: i64 = 1_000_000_000;
        m.on_instruction("push the button", 0.0);
        assert!(matches!(m.decide(&ready(1.0, S)), Decision::Infer { cloud_stamp_ns: S, .. }));
        m.on_outcome(S, Some(1), 0.0);
        // The arm has not moved: newer clouds wait, until one stamped retry_s after the action's
        // (the caller's clock does not matter: a replay at any rate decides the same).
        assert!(
            matches!(m.decide(&ready(1.2, S + S / 5)), Decision::Wait(ref r) if r.contains("move after the last action"))
        );
        assert!(matches!(m.decide(&ready(30.0, 2 * S + 9 * S / 10)), Decision::Wait(_)));
        assert!(
            matches!(m.decide(&ready(30.1, 3 * S)), Decision::Infer { cloud_stamp_ns, .. } if cloud_stamp_ns == 3 * S)
        );
        m.on_outcome(3 * S, Some(1), 0.0);
        // It moved and settled again (settled_from changed): the next cloud after settling is used at once.
        assert!(matches!(
            m.decide(&Snapshot {
                at_rest: false,
                settled_from_ns: None,
                ..ready(30.3, 3 * S + S / 5)
            }),
            Decision::Wait(_)
        ));
        let settled =
            Snapshot { settled_from_ns: Some(3 * S + S / 2), ..ready(30.7, 3 * S + 6 * S / 10) };
        assert!(matches!(m.decide(&settled), Decision::Infer { .. }));
        // A rejected (unpublished) inference does not wait; retry_s = 0 never waits.
        m.on_outcome(3 * S + 6 * S / 10, None, 0.0);
        assert!(matches!(
            m.decide(&Snapshot { cloud: Some((4 * S, 30.8)), ..settled.clone() }),
            Decision::Infer { .. }
        ));
        let mut off = EpisodeMachine::new(true, 0, 2.0, 0.5);
        off.on_instruction("push the button", 0.0);
        assert!(matches!(off.decide(&ready(1.0, 100)), Decision::Infer { .. }));
        off.on_outcome(100, Some(1), 0.0);
        assert!(matches!(
            off.decide(&ready(1.2, 120)),
            Decision::Infer { cloud_stamp_ns: 120, .. }
        ));
    }

    #[test]
    fn with_joint_positions_only_displacement_counts_as_the_action_executed() {
        // A speed blip while the action is queued or refused (a new rest period, same place)
        // must not end the wait; the arm arriving elsewhere (or the gripper changing) does.
        let mut m = EpisodeMachine::new(true, 0, 2.0, 0.5);
        m.retry_s = 2.0;
        const S: i64 = 1_000_000_000;
        let here =
            Posture { arm_q: [0.1, -1.2, 1.5, -1.9, -1.6, -0.5], gripper_opening: Some(0.2) };
        let at = |now: f64, cloud_ns: i64, settled: i64, p: Posture| Snapshot {
            settled_from_ns: Some(settled),
            posture: Some(p),
            ..ready(now, cloud_ns)
        };
        m.on_instruction("slide the drawer out", 0.0);
        assert!(matches!(m.decide(&at(1.0, S, 0, here)), Decision::Infer { .. }));
        m.on_outcome(S, Some(1), 0.0);
        let mut jitter = here;
        jitter.arm_q[5] += 0.004;
        jitter.gripper_opening = Some(0.17);
        let blip = at(1.8, S + 8 * S / 10, S + 7 * S / 10, jitter);
        assert!(
            matches!(m.decide(&blip), Decision::Wait(ref r) if r.contains("move after the last action")),
            "{:?}",
            m.decide(&blip)
        );
        // Still there at retry_s: retried.
        assert!(matches!(
            m.decide(&at(3.0, 3 * S, S + 7 * S / 10, jitter)),
            Decision::Infer { .. }
        ));
        m.on_outcome(3 * S, Some(1), 0.0);
        // Executed: the wrist turned 0.05 rad and the arm settled there.
        let mut there = jitter;
        there.arm_q[0] += 0.05;
        assert!(matches!(
            m.decide(&at(3.8, 3 * S + 8 * S / 10, 3 * S + 7 * S / 10, there)),
            Decision::Infer { .. }
        ));
        m.on_outcome(3 * S + 8 * S / 10, Some(1), 0.0);
        // A gripper-only action: the opening changed by more than MOVED_GRIPPER.
        let mut opened = there;
        opened.gripper_opening = Some(0.9);
        assert!(matches!(
            m.decide(&at(4.6, 4 * S + 6 * S / 10, 4 * S + 5 * S / 10, opened)),
            Decision::Infer { .. }
        ));
        assert!(
            here.moved_to(&there, 0.01)
                && !here.moved_to(&jitter, 0.01)
                && !here.moved_to(&there, 0.06)
        );
    }

    fn with_executor(max_failures: u32) -> EpisodeMachine {
        let mut m = EpisodeMachine::new(true, 0, 2.0, 0.5);
        m.retry_s = 2.0;
        m.executor = Some(ExecutorWait { result_timeout_s: 30.0, max_failures });
        m
    }

    #[test]
    fn after_an_action_it_waits_for_the_result_then_for_a_cloud_received_after_it() {
        let mut m = with_executor(2);
        m.on_instruction("press the button", 0.0);
        assert!(matches!(m.decide(&ready(1.0, 10)), Decision::Infer { cloud_stamp_ns: 10, .. }));
        m.on_outcome(10, Some(4), 1.0);
        // At rest, newer clouds, a trigger: all wait for action 4's result.
        m.on_trigger();
        assert!(
            matches!(m.decide(&ready(5.0, 20)), Decision::Wait(ref r) if r.contains("result of action 4")),
            "{:?}",
            m.decide(&ready(5.0, 20))
        );
        assert_eq!(m.on_result(3, None, 5.5), None, "another action's result changes nothing");
        assert!(
            matches!(m.decide(&ready(5.6, 21)), Decision::Wait(ref r) if r.contains("action 4"))
        );
        assert!(m.on_result(4, None, 6.0).is_some_and(|(l, ended)| l.contains("done") && !ended));
        // ready() received its cloud 0.1 s before `now`: at 6.05 that is before the result.
        assert!(
            matches!(m.decide(&ready(6.05, 22)), Decision::Wait(ref r) if r.contains("received after action 4 ended"))
        );
        assert!(matches!(
            m.decide(&ready(6.2, 23)),
            Decision::Infer { cloud_stamp_ns: 23, triggered: true }
        ));
        assert_eq!(m.episode().unwrap().keyframes, 1);
    }

    #[test]
    fn failures_are_retried_on_a_new_cloud_up_to_max_failures_then_end_the_episode() {
        let mut m = with_executor(1);
        m.on_instruction("open the drawer", 0.0);
        assert!(matches!(m.decide(&ready(1.0, 10)), Decision::Infer { .. }));
        m.on_outcome(10, Some(1), 1.0);
        let (line, ended) = m.on_result(1, Some("arrival: short of the goal"), 3.0).unwrap();
        assert!(!ended && line.contains("retrying") && line.contains("arrival"), "{line}");
        assert!(matches!(m.decide(&ready(3.05, 11)), Decision::Wait(_)));
        assert!(matches!(m.decide(&ready(3.2, 12)), Decision::Infer { cloud_stamp_ns: 12, .. }));
        m.on_outcome(12, Some(2), 3.2);
        let (line, ended) = m.on_result(2, Some("safety:collision"), 4.0).unwrap();
        assert!(
            ended && line.contains("max_failures 1") && line.contains("episode 1 ended"),
            "{line}"
        );
        assert!(matches!(m.decide(&ready(5.0, 13)), Decision::Idle(ref r) if *r == line));
        // A done between failures resets the count.
        m.on_instruction("open the drawer again", 6.0);
        for (k, seq) in [(20, 3), (30, 4), (40, 5)] {
            let now = 7.0 + k as f64 * 0.1;
            assert!(matches!(m.decide(&ready(now, k)), Decision::Infer { .. }), "{seq}");
            m.on_outcome(k, Some(seq), now);
            let failure = (seq != 4).then_some("arrival");
            assert!(!m.on_result(seq, failure, now + 0.5).unwrap().1, "{seq}");
        }
        assert!(m.episode().is_some());
    }

    #[test]
    fn no_result_within_the_timeout_ends_the_episode_and_a_new_instruction_waits_for_the_last_result(
    ) {
        let mut m = with_executor(2);
        m.on_instruction("pick", 0.0);
        assert!(matches!(m.decide(&ready(1.0, 10)), Decision::Infer { .. }));
        m.on_outcome(10, Some(1), 1.0);
        // A new episode while action 1 runs still waits for it.
        m.on_instruction("pick the other one", 2.0);
        assert!(
            matches!(m.decide(&ready(3.0, 11)), Decision::Wait(ref r) if r.contains("action 1"))
        );
        assert!(matches!(m.decide(&ready(31.0, 12)), Decision::Wait(_)));
        assert!(
            matches!(m.decide(&ready(31.5, 13)), Decision::Ended(ref r) if r.contains("no result for action 1") && r.contains("30 s"))
        );
        assert!(
            matches!(m.decide(&ready(31.6, 14)), Decision::Idle(ref r) if r.contains("no result"))
        );
        assert_eq!(m.on_result(1, None, 32.0), None, "a late result is not awaited any more");
        m.on_instruction("pick", 33.0);
        assert!(matches!(m.decide(&ready(34.0, 15)), Decision::Infer { .. }));
    }
}
