//! Keyframes from a demonstration's joint-state stream (PerAct's heuristic, debounced).
//!
//! A frame's *speed* is the largest arm-joint speed (the JointState `velocity` when the driver
//! fills it, else finite differences of the positions). A frame is *moving* when its speed is
//! at least `rest_velocity`. Debouncing, in frames derived from the median frame period:
//! - a run of moving frames shorter than `motion_min_s` is jitter (contact, settling) and
//!   counts as rest;
//! - a gap between motions shorter than `rest_min_s` is a slow-down, not a rest.
//!
//! What remains is an alternation of rest periods and motions. Then:
//! - **origin**: the last frame of the rest period the bag starts in (the robot at rest before
//!   it moves is not a keyframe, but the origin is the first observation of the episode; frame 0
//!   when the bag starts moving);
//! - **rest keyframe**: each later rest period gives exactly one keyframe, at its *last* frame,
//!   i.e. the state just before the next motion starts (a cloud taken at or before it was taken
//!   at rest; the expert commands its next keyframe at that moment);
//! - **gripper keyframe**: the gripper opening (0 closed … 1 open) crosses `gripper_threshold`
//!   and the new state holds for `rest_min_s`; a change while the arm moves is a keyframe at
//!   the crossing, a change while at rest is covered by that rest period's keyframe (a change
//!   during the initial rest moves the origin to frame 0 and makes that rest a keyframe);
//! - **last**: the last frame.

use serde::Serialize;

/// One joint-state sample.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JointFrame {
    pub t_ns: i64,
    /// The six UR joints in `UR_JOINT_NAMES` order.
    pub q: [f64; 6],
    /// Arm joint velocities when the message carries them (finite).
    pub qd: Option<[f64; 6]>,
    /// Gripper opening 0 (closed) ..= 1 (open).
    pub gripper_open: f32,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct KeyframeConfig {
    /// rad/s; the node's `trigger.rest_velocity`.
    pub rest_velocity: f64,
    /// Minimum rest duration (s) between two motions.
    pub rest_min_s: f64,
    /// Minimum duration (s) of a motion; shorter runs of moving frames are jitter.
    pub motion_min_s: f64,
    /// Opening at which the gripper counts as open.
    pub gripper_threshold: f32,
}

impl Default for KeyframeConfig {
    fn default() -> Self {
        Self { rest_velocity: 0.02, rest_min_s: 0.04, motion_min_s: 0.1, gripper_threshold: 0.5 }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum KeyframeReason {
    Rest,
    Gripper,
    Last,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct Keyframe {
    /// Index into the frames.
    pub frame: usize,
    pub t_ns: i64,
    pub reason: KeyframeReason,
}

#[derive(Debug, Clone, PartialEq, Eq, Default, Serialize)]
pub struct Keyframes {
    /// First observation of the episode (not a keyframe).
    pub origin: usize,
    pub keyframes: Vec<Keyframe>,
}

/// Largest arm-joint speed per frame.
pub fn frame_speeds(frames: &[JointFrame]) -> Vec<f64> {
    let mut s = Vec::with_capacity(frames.len());
    for (i, f) in frames.iter().enumerate() {
        let v = match f.qd {
            Some(qd) if qd.iter().any(|x| !x.is_finite()) => f64::INFINITY,
            Some(qd) => qd.iter().fold(0.0f64, |m, x| m.max(x.abs())),
            None if i == 0 => 0.0,
            None => {
                let p = &frames[i - 1];
                let dt = (f.t_ns - p.t_ns) as f64 * 1e-9;
                if dt <= 0.0 {
                    s.last().copied().unwrap_or(0.0)
                } else {
                    (0..6).fold(0.0f64, |m, j| m.max(((f.q[j] - p.q[j]) / dt).abs()))
                }
            }
        };
        s.push(if v.is_finite() { v } else { f64::INFINITY });
    }
    if frames.len() > 1 && frames[0].qd.is_none() {
        s[0] = s[1];
    }
    s
}

/// Median frame period (s); 1/125 when unknown.
pub fn median_period_s(frames: &[JointFrame]) -> f64 {
    let mut d: Vec<i64> =
        frames.windows(2).map(|w| w[1].t_ns - w[0].t_ns).filter(|d| *d > 0).collect();
    if d.is_empty() {
        return 1.0 / 125.0;
    }
    d.sort_unstable();
    d[d.len() / 2] as f64 * 1e-9
}

/// Debounced motions as inclusive frame ranges.
pub fn motions(frames: &[JointFrame], cfg: &KeyframeConfig) -> Vec<(usize, usize)> {
    let dt = median_period_s(frames);
    let motion_frames = ((cfg.motion_min_s / dt).round() as usize).max(2);
    let rest_frames = ((cfg.rest_min_s / dt).round() as usize).max(2);
    let speeds = frame_speeds(frames);
    let mut runs: Vec<(usize, usize)> = Vec::new();
    let mut start = None;
    for (i, s) in speeds.iter().enumerate() {
        let moving = *s >= cfg.rest_velocity;
        match (moving, start) {
            (true, None) => start = Some(i),
            (false, Some(st)) => {
                runs.push((st, i - 1));
                start = None;
            }
            _ => {}
        }
    }
    if let Some(st) = start {
        runs.push((st, speeds.len() - 1));
    }
    // A run touching the end of the bag counts even when short (the recording stopped).
    let n = speeds.len();
    runs.retain(|&(a, b)| b - a + 1 >= motion_frames || b + 1 == n);
    let mut merged: Vec<(usize, usize)> = Vec::new();
    for r in runs {
        match merged.last_mut() {
            Some(last) if r.0 - last.1 - 1 < rest_frames => last.1 = r.1,
            _ => merged.push(r),
        }
    }
    merged
}

/// Finds the origin and the keyframes (sorted, one per frame at most).
pub fn find_keyframes(frames: &[JointFrame], cfg: &KeyframeConfig) -> Keyframes {
    if frames.is_empty() {
        return Keyframes::default();
    }
    let last = frames.len() - 1;
    let dt = median_period_s(frames);
    let hold = ((cfg.rest_min_s / dt).round() as usize).max(1);
    let moves = motions(frames, cfg);
    let in_motion = |i: usize| moves.iter().any(|&(a, b)| a <= i && i <= b);
    let mut kf: Vec<Keyframe> = Vec::new();
    let at = |frame: usize, reason| Keyframe { frame, t_ns: frames[frame].t_ns, reason };

    // Gripper state changes that hold.
    let open = |i: usize| frames[i].gripper_open >= cfg.gripper_threshold;
    let mut changes = Vec::new();
    let mut state = open(0);
    for i in 1..frames.len() {
        if open(i) != state {
            let end = (i + hold).min(frames.len());
            if (i..end).all(|k| open(k) != state) {
                state = !state;
                changes.push(i);
            }
        }
    }

    let first_motion = moves.first().map(|m| m.0);
    let mut origin = match first_motion {
        Some(0) | None => 0,
        Some(s) => s - 1,
    };
    if let Some(s) = first_motion {
        if s > 0 && changes.iter().any(|&c| c < s) {
            // The gripper acted before the arm moved: that rest is a keyframe of its own.
            kf.push(at(s - 1, KeyframeReason::Rest));
            origin = 0;
        }
    }
    for w in moves.windows(2) {
        kf.push(at(w[1].0 - 1, KeyframeReason::Rest));
    }
    for &c in &changes {
        if in_motion(c) {
            kf.push(at(c, KeyframeReason::Gripper));
        }
    }
    kf.push(at(last, KeyframeReason::Last));
    kf.sort_by_key(|k| k.frame);
    kf.dedup_by_key(|k| k.frame);
    kf.retain(|k| k.frame > origin || (k.frame == last && last == origin));
    Keyframes { origin, keyframes: kf }
}

#[cfg(test)]
mod tests {
    use super::*;

    const DT: i64 = 8_000_000; // 125 Hz

    /// Builds a stream from segments of (frames, joint-0 speed, gripper opening).
    fn stream(segments: &[(usize, f64, f32)], with_velocity: bool) -> Vec<JointFrame> {
        let mut out = Vec::new();
        let mut q0 = 0.0;
        for &(n, v, g) in segments {
            for _ in 0..n {
                q0 += v * DT as f64 * 1e-9;
                let t_ns = out.len() as i64 * DT;
                let mut qd = [0.0; 6];
                qd[0] = v;
                out.push(JointFrame {
                    t_ns,
                    q: [q0, -1.0, 1.0, 0.0, 0.0, 0.0],
                    qd: with_velocity.then_some(qd),
                    gripper_open: g,
                });
            }
        }
        out
    }

    fn frames_of(k: &Keyframes) -> Vec<(usize, KeyframeReason)> {
        k.keyframes.iter().map(|k| (k.frame, k.reason)).collect()
    }

    #[test]
    fn rest_periods_give_one_keyframe_each_at_their_end_and_the_start_is_ignored() {
        for vel in [true, false] {
            // rest 50, move 60, rest 40, move 60, rest 30
            let f = stream(
                &[(50, 0.0, 1.0), (60, 0.5, 1.0), (40, 0.0, 1.0), (60, -0.5, 1.0), (30, 0.0, 1.0)],
                vel,
            );
            let k = find_keyframes(&f, &KeyframeConfig::default());
            let lag = 0;
            assert_eq!(k.origin, 49 + lag, "velocity field: {vel}");
            assert_eq!(
                frames_of(&k),
                vec![(149 + lag, KeyframeReason::Rest), (239, KeyframeReason::Last)],
                "velocity field: {vel}"
            );
        }
    }

    #[test]
    fn jitter_does_not_split_a_rest_and_slowdowns_do_not_make_one() {
        // A rest with 4 frames of contact jitter inside; a motion with a 2-frame dip below threshold.
        let f = stream(
            &[
                (20, 0.0, 1.0),
                (50, 0.5, 1.0),
                (20, 0.0, 1.0),
                (4, 0.05, 1.0),
                (20, 0.0, 1.0),
                (30, 0.5, 1.0),
                (2, 0.01, 1.0),
                (30, 0.5, 1.0),
                (20, 0.0, 1.0),
            ],
            true,
        );
        let k = find_keyframes(&f, &KeyframeConfig::default());
        assert_eq!(k.origin, 19);
        // One keyframe for the jittery rest (its last frame: 20+50+20+4+20-1 = 113), none at the dip.
        assert_eq!(
            frames_of(&k),
            vec![(113, KeyframeReason::Rest), (f.len() - 1, KeyframeReason::Last)]
        );
    }

    #[test]
    fn gripper_change_while_moving_is_a_keyframe_at_rest_it_is_covered() {
        // Move with the gripper closing mid-motion at frame 20+30 = 50; later a close at rest.
        let f = stream(
            &[
                (20, 0.0, 1.0),
                (30, 0.5, 1.0),
                (30, 0.5, 0.2),
                (40, 0.0, 0.2),
                (20, 0.0, 0.9),
                (40, 0.5, 0.9),
                (20, 0.0, 0.9),
            ],
            true,
        );
        let k = find_keyframes(&f, &KeyframeConfig::default());
        assert_eq!(k.origin, 19);
        assert_eq!(
            frames_of(&k),
            vec![
                (50, KeyframeReason::Gripper),
                (139, KeyframeReason::Rest),
                (f.len() - 1, KeyframeReason::Last)
            ]
        );
    }

    #[test]
    fn gripper_flicker_at_threshold_is_ignored_and_closing_before_moving_counts() {
        // Opening flickers around 0.5 for single frames while moving: no keyframe.
        let mut f = stream(&[(20, 0.0, 1.0), (60, 0.5, 0.6), (20, 0.0, 0.6)], true);
        for i in (30..70).step_by(7) {
            f[i].gripper_open = 0.45;
        }
        let k = find_keyframes(&f, &KeyframeConfig::default());
        assert_eq!(frames_of(&k), vec![(99, KeyframeReason::Last)]);
        // The gripper closes during the initial rest: origin 0 and that rest is a keyframe.
        let f = stream(&[(10, 0.0, 1.0), (20, 0.0, 0.0), (60, 0.5, 0.0), (20, 0.0, 0.0)], true);
        let k = find_keyframes(&f, &KeyframeConfig::default());
        assert_eq!(k.origin, 0);
        assert_eq!(frames_of(&k), vec![(29, KeyframeReason::Rest), (109, KeyframeReason::Last)]);
    }

    #[test]
    fn degenerate_streams() {
        assert_eq!(find_keyframes(&[], &KeyframeConfig::default()), Keyframes::default());
        let f = stream(&[(30, 0.0, 1.0)], true);
        let k = find_keyframes(&f, &KeyframeConfig::default());
        assert_eq!((k.origin, frames_of(&k)), (0, vec![(29, KeyframeReason::Last)]));
        // A bag that ends while moving: the last frame is still a keyframe.
        let f = stream(&[(10, 0.0, 1.0), (40, 0.5, 1.0)], true);
        let k = find_keyframes(&f, &KeyframeConfig::default());
        assert_eq!((k.origin, frames_of(&k)), (9, vec![(49, KeyframeReason::Last)]));
        // NaN velocity counts as motion, not rest.
        let mut f = stream(&[(20, 0.0, 1.0), (20, 0.0, 1.0)], true);
        for x in f.iter_mut().skip(20) {
            x.qd = Some([f64::NAN; 6]);
        }
        assert_eq!(motions(&f, &KeyframeConfig::default()), vec![(20, 39)]);
    }
}
