//! The planner bridge without ROS: a keyframe action (TCP target, gripper, collision flag)
//! plus the current joints and scene cloud become a checked, timed joint trajectory.
//!
//! Steps, each of which can refuse the action with a named reason:
//! 1. `safety`: the same `safety::Checker` the node runs before publishing (bounds, IK reach
//!    within the joint limits, step size, table, gripper-vs-cloud), on the current joints
//!    and cloud; it returns the IK solution nearest the current joints: the goal.
//! 2. `plan`: a joint path to the goal in the collision world of `scene` (robot primitives
//!    from the URDF vs the cloud, table, self-collision): straight when collision avoidance
//!    is off (refused if it collides), RRT-Connect + shortcuts when it is on (`plan`, `rrt`).
//! 3. `timing`: rest-to-rest trapezoidal profiles under the joint velocity/acceleration
//!    limits, sampled for the trajectory controller (`timing`).

pub mod execution;
pub mod params;
pub mod status;

use nalgebra::Isometry3;
use thiserror::Error;

use crate::core::cloud::SceneBounds;
use crate::core::kinematics::ur::UrKinematics;
use crate::core::safety::{Checker, Refusal, SafetyConfig};

use crate::core::planning::plan::{JointPath, PlanError, PlannerConfig};
use crate::core::planning::scene::{CollisionWorld, RobotShapes, SceneConfig};
use crate::core::planning::timing::{MotionLimits, TimingError, TrajPoint};

/// A target to execute, in base_link.
#[derive(Debug, Clone, PartialEq)]
pub struct Target {
    pub position: [f64; 3],
    pub orientation_xyzw: [f64; 4],
    pub gripper_open: bool,
    pub collision_avoidance: bool,
}

/// Why an action was not executed.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum BridgeError {
    #[error("safety check '{check}' failed: {0}", check = .0.check())]
    Safety(Refusal),
    #[error("planning failed ({kind}): {0}", kind = .0.kind())]
    Plan(PlanError),
    #[error("time parameterisation failed: {0}")]
    Timing(TimingError),
}

impl BridgeError {
    /// Short reason class for the status: `safety:<check>`, `plan:<kind>`, `timing`.
    pub fn class(&self) -> String {
        match self {
            BridgeError::Safety(r) => format!("safety:{}", r.check()),
            BridgeError::Plan(p) => format!("plan:{}", p.kind()),
            BridgeError::Timing(_) => "timing".into(),
        }
    }
}

/// What to send to the controller.
#[derive(Debug, Clone, PartialEq)]
pub struct Execution {
    pub goal_q: [f64; 6],
    pub path: JointPath,
    pub trajectory: Vec<TrajPoint>,
    /// Obstacle points the planner kept.
    pub obstacles: usize,
}

/// Everything fixed for the bridge's lifetime.
pub struct BridgeCore {
    pub kinematics: UrKinematics,
    pub robot: RobotShapes,
    pub safety: SafetyConfig,
    pub bounds: SceneBounds,
    pub scene: SceneConfig,
    pub planner: PlannerConfig,
    pub limits: MotionLimits,
    /// Trajectory sample period (s).
    pub sample_period_s: f64,
}

impl BridgeCore {
    /// Checks, plans and times one target from joints `current_q` with the scene `cloud`.
    pub fn prepare(
        &self,
        target: &Target,
        current_q: &[f64; 6],
        cloud: &[[f32; 3]],
    ) -> Result<Execution, BridgeError> {
        let checker = Checker::new(&self.safety, self.bounds, &self.kinematics, *current_q, cloud);
        let goal_q =
            checker.check(target.position, target.orientation_xyzw).map_err(BridgeError::Safety)?;
        let current_tcp = *checker.current_tcp();
        let goal_tcp: Isometry3<f64> = self.kinematics.tcp_in_base_link(&goal_q);
        let mut world = CollisionWorld::new(
            &self.robot,
            self.scene.clone(),
            cloud,
            current_q,
            &current_tcp,
            &goal_tcp,
        );
        world.allow_target_contact(&goal_q);
        if !target.collision_avoidance {
            world.allow_gripper_contact();
        }
        let path = crate::core::planning::plan::plan(
            &world,
            current_q,
            &goal_q,
            target.collision_avoidance,
            &self.planner,
        )
        .map_err(BridgeError::Plan)?;
        let trajectory = crate::core::planning::timing::time_parameterise(
            &path.waypoints,
            &self.limits,
            self.sample_period_s,
        )
        .map_err(BridgeError::Timing)?;
        Ok(Execution { goal_q, path, trajectory, obstacles: world.obstacle_count() })
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::core::kinematics::ur::UrModel;
    use crate::core::planning::scene::tests::{sim_robot, HOME};
    use crate::core::pose::quat_xyzw_from_rotation;

    pub(crate) fn core() -> BridgeCore {
        BridgeCore {
            kinematics: UrKinematics::new(UrModel::Ur5e, 0.152),
            robot: sim_robot(),
            safety: SafetyConfig::default(),
            bounds: SceneBounds::new([0.2, -0.5, -0.05], [1.0, 0.5, 0.6]).unwrap(),
            scene: SceneConfig::default(),
            planner: PlannerConfig::default(),
            limits: MotionLimits::ur(0.5, 2.0),
            sample_period_s: 0.05,
        }
    }

    #[test]
    fn a_safe_target_becomes_a_trajectory_ending_at_its_ik_solution() {
        let c = core();
        let home = c.kinematics.tcp_in_base_link(&HOME);
        let q = quat_xyzw_from_rotation(&home.rotation.to_rotation_matrix());
        let t = Target {
            position: [0.55, -0.1, 0.2],
            orientation_xyzw: q,
            gripper_open: true,
            collision_avoidance: false,
        };
        let ex = c.prepare(&t, &HOME, &[]).unwrap();
        let end = ex.trajectory.last().unwrap();
        assert_eq!(end.q, ex.goal_q);
        let reached = c.kinematics.tcp_in_base_link(&end.q);
        assert!((reached.translation.vector - nalgebra::Vector3::from(t.position)).norm() < 1e-6);
        assert_eq!(ex.trajectory[0].q, HOME);
    }

    #[test]
    fn each_unsafe_kind_is_refused_before_planning() {
        let c = core();
        let home = c.kinematics.tcp_in_base_link(&HOME);
        let q = quat_xyzw_from_rotation(&home.rotation.to_rotation_matrix());
        let t = |p: [f64; 3]| Target {
            position: p,
            orientation_xyzw: q,
            gripper_open: true,
            collision_avoidance: true,
        };
        let class = |p| c.prepare(&t(p), &HOME, &[]).unwrap_err().class();
        assert_eq!(class([1.5, 0.0, 0.2]), "safety:bounds");
        // Fingertips 8.5 mm below the TCP: below scene.min z (-0.05) for the safety check...
        assert_eq!(class([0.49, 0.13, -0.045]), "safety:table");
        // ...and below the table top (planner.table_z = 0) for the planner.
        assert_eq!(class([0.49, 0.13, 0.0]), "plan:goal_collision");
        let mut far = core();
        far.bounds = SceneBounds::new([-2.0, -2.0, -0.05], [2.0, 2.0, 2.0]).unwrap();
        far.safety.max_step_m = f64::INFINITY;
        assert_eq!(
            far.prepare(&t([1.5, 0.0, 0.3]), &HOME, &[]).unwrap_err().class(),
            "safety:reach"
        );
        let mut tight = core();
        tight.safety.max_step_m = 0.1;
        assert_eq!(
            tight.prepare(&t([0.49, -0.2, 0.3]), &HOME, &[]).unwrap_err().class(),
            "safety:step"
        );
        let block = crate::core::planning::scene::tests::box_points(
            [0.42, -0.12, 0.0],
            [0.58, 0.02, 0.12],
            0.01,
        );
        assert_eq!(
            c.prepare(&t([0.5, -0.05, 0.1]), &HOME, &block).unwrap_err().class(),
            "safety:collision"
        );
    }
}
