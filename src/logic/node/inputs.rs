//! What the node knows of the robot from its joint states, updated per message. Shared by the
//! live node (DDS callbacks) and `replay` (bag messages), so both see the same rest detection,
//! gripper opening and "unusable joint state" reasons. Times are seconds on the caller's clock.

use crate::core::kinematics::ur::{arm_joints, UR_JOINT_NAMES};
use crate::logic::node::params::NodeParams;
use crate::logic::node::rest::RestDetector;

use crate::msgs::JointState;

/// Latest arm joints with their receipt time (caller's clock, s).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JointSample {
    pub q: [f64; 6],
    pub received_s: f64,
}

/// Joint-state derived inputs of the episode machine.
#[derive(Debug, Clone)]
pub struct JointTracker {
    /// Latest usable arm joints.
    pub joints: Option<JointSample>,
    /// Why the latest arm joint state is unusable (unknown names, ...), if it is.
    pub problem: Option<String>,
    /// Latest gripper opening, 0 (closed) ..= 1 (open).
    pub gripper_opening: Option<f32>,
    rest: RestDetector,
}

impl JointTracker {
    /// A tracker with the rest thresholds of `params` (`trigger.rest_velocity`, `settle_time_s`).
    pub fn new(params: &NodeParams) -> Self {
        Self {
            joints: None,
            problem: None,
            gripper_opening: None,
            rest: RestDetector::new(params.rest_velocity, params.settle_time_s),
        }
    }

    /// True when the arm (and gripper) has been still for the settle time.
    pub fn at_rest(&self) -> bool {
        self.rest.at_rest()
    }

    /// Earliest cloud stamp that counts as taken at rest.
    pub fn settled_from_ns(&self) -> Option<i64> {
        self.rest.settled_from_ns()
    }

    /// Feeds one joint state received at `received_s`. Joints are matched by name; the gripper
    /// joint counts for rest too (a keyframe that only closes the gripper leaves the arm still
    /// while the fingers move).
    pub fn on_joint_state(&mut self, msg: &JointState, received_s: f64, params: &NodeParams) {
        if !params.gripper_joint.is_empty() {
            if let Some(k) = msg.name.iter().position(|n| n == &params.gripper_joint) {
                if let Some(p) = msg.position.get(k).filter(|p| p.is_finite()) {
                    self.gripper_opening = Some(params.gripper_opening(*p));
                }
            }
        }
        // A gripper driver publishing only its own joint is not a problem for the arm.
        let has_arm_joint = msg.name.iter().any(|n| UR_JOINT_NAMES.contains(&n.as_str()));
        if !has_arm_joint && msg.name.iter().any(|n| n == &params.gripper_joint) {
            return;
        }
        match arm_joints(&msg.name, &msg.position) {
            Ok(q) => {
                let by_name = msg.velocity.len() == msg.name.len();
                let arm_vel =
                    if by_name { arm_joints(&msg.name, &msg.velocity).ok() } else { None };
                let gripper_idx = msg
                    .name
                    .iter()
                    .position(|n| !params.gripper_joint.is_empty() && n == &params.gripper_joint);
                let mut positions = q.to_vec();
                let mut velocities = arm_vel.map(|v| v.to_vec());
                if let Some(k) =
                    gripper_idx.filter(|k| msg.position.get(*k).is_some_and(|p| p.is_finite()))
                {
                    positions.push(msg.position[k]);
                    velocities = match (velocities, by_name) {
                        (Some(mut v), true) => {
                            v.push(msg.velocity[k]);
                            Some(v)
                        }
                        _ => None,
                    };
                }
                self.rest.update(msg.header.stamp.to_nanos(), &positions, velocities.as_deref());
                self.joints = Some(JointSample { q, received_s });
                self.problem = None;
            }
            Err(e) => self.problem = Some(e.to_string()),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::msgs::{Header, Time};

    fn js(t_ms: i64, names: &[&str], q: f64) -> JointState {
        JointState {
            header: Header { stamp: Time::from_nanos(t_ms * 1_000_000), frame_id: String::new() },
            name: names.iter().map(|s| s.to_string()).collect(),
            position: vec![q; names.len()],
            velocity: vec![0.0; names.len()],
            effort: vec![],
        }
    }

    #[test]
    fn tracks_joints_gripper_rest_and_problems() {
        let p = NodeParams { settle_time_s: 0.1, ..NodeParams::default() };
        let mut t = JointTracker::new(&p);
        let mut names: Vec<&str> = UR_JOINT_NAMES.to_vec();
        names.push("finger_joint");
        t.on_joint_state(&js(0, &names, 0.0), 1.0, &p);
        t.on_joint_state(&js(150, &names, 0.0), 1.15, &p);
        assert!(t.at_rest());
        assert_eq!(t.joints.map(|j| j.received_s), Some(1.15));
        assert_eq!(t.gripper_opening, Some(1.0));
        // The gripper's own state message is fine; an arm message lacking joints is a problem.
        t.on_joint_state(&js(160, &["finger_joint"], 0.8), 1.16, &p);
        assert_eq!(t.problem, None);
        assert_eq!(t.gripper_opening, Some(0.0));
        t.on_joint_state(&js(170, &names[..3], 0.0), 1.17, &p);
        assert!(t.problem.as_deref().is_some_and(|r| r.contains("joint")), "{:?}", t.problem);
    }
}
