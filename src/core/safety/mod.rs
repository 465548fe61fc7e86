//! Safety checks every proposed TCP target must pass before the node publishes it (and, later,
//! before the bridge executes it). No ROS types.
//!
//! In order, a target is refused when:
//! 1. it is not finite or its quaternion is not unit;
//! 2. it is outside the workspace box (the scene bounds);
//! 3. no IK solution within the joint limits reaches it from the current joints (`reach`);
//! 4. the step from the current TCP exceeds the maximum translation or rotation (`step`);
//! 5. the gripper at the target reaches below the table (`table`: z of the scene minimum);
//! 6. the gripper at the target comes closer than the margin to a scene-cloud point
//!    (`collision`), ignoring points near the TCP's grasp region (the object to grasp) and the
//!    points of the robot itself at its current pose (gripper boxes and arm-link capsules).

pub mod collision;

use std::cell::OnceCell;

use nalgebra::Isometry3;
use thiserror::Error;

use crate::core::cloud::SceneBounds;
use crate::core::kinematics::ik::{IkError, JointLimits};
use crate::core::kinematics::ur::UrKinematics;

pub use collision::{Contact, GripperBox, GripperModel, Obstacles, SelfFilter};

/// Thresholds and switches of the checks.
#[derive(Debug, Clone, PartialEq)]
pub struct SafetyConfig {
    pub limits: JointLimits,
    /// Check IK reachability within `limits`.
    pub check_reach: bool,
    /// Largest TCP translation from the current TCP (m); infinite disables.
    pub max_step_m: f64,
    /// Largest TCP rotation from the current TCP (rad); ≥ π disables.
    pub max_step_rad: f64,
    /// Check the gripper against the table plane and the scene cloud.
    pub check_collision: bool,
    /// A cloud point collides when its signed distance to a gripper box is below this (m):
    /// 0 = only points inside the boxes (which enclose the real gripper geometry); > 0 demands
    /// clearance; < 0 tolerates that much penetration. Default −3 mm, for depth noise: the
    /// simulated expert grasps a drawer handle with a finger 0.5 mm from the drawer front, and
    /// with Kinect-like noise (σ ≈ 1–2 mm) those points land up to ~1 mm inside the finger box
    /// (tests/kinematics_sim_safety.rs).
    pub collision_margin_m: f64,
    /// Cloud points within this radius of the target TCP are the object to grasp (m).
    pub grasp_radius_m: f64,
    /// Cloud points within this distance of the gripper or arm at the current joints are the
    /// robot itself and are dropped (m).
    pub self_filter_m: f64,
    pub gripper: GripperModel,
}

impl Default for SafetyConfig {
    fn default() -> Self {
        Self {
            limits: JointLimits::ur(),
            check_reach: true,
            max_step_m: 0.75,
            max_step_rad: 2.62,
            check_collision: true,
            collision_margin_m: -0.003,
            grasp_radius_m: 0.04,
            self_filter_m: 0.01,
            gripper: GripperModel::robotiq_2f85(),
        }
    }
}

/// Why a target was refused; `check()` names the check for the status.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum Refusal {
    #[error("non-finite pose")]
    NonFinite,
    #[error("target ({:.3}, {:.3}, {:.3}) outside the scene bounds", .0[0], .0[1], .0[2])]
    OutsideBounds([f64; 3]),
    #[error("orientation quaternion norm {0:.4} is not 1")]
    NotUnitQuaternion(f64),
    #[error("unreachable: {0}")]
    Unreachable(IkError),
    #[error("step too large: {translation_m:.3} m / {rotation_deg:.1}° from the current TCP (max {max_m:.3} m / {max_deg:.1}°)")]
    StepTooLarge { translation_m: f64, rotation_deg: f64, max_m: f64, max_deg: f64 },
    #[error("gripper {part} reaches z {z:.3} m, below the table at {table_z:.3} m")]
    BelowTable { part: &'static str, z: f64, table_z: f64 },
    #[error("gripper {} within {:.1} mm of a cloud point at ({:.3}, {:.3}, {:.3}) (margin {:.1} mm)", .contact.part, .contact.distance_m * 1e3, .contact.point[0], .contact.point[1], .contact.point[2], .margin_m * 1e3)]
    Collision { contact: Contact, margin_m: f64 },
}

impl Refusal {
    /// Short name of the failed check, as the status reports it.
    pub fn check(&self) -> &'static str {
        match self {
            Refusal::NonFinite | Refusal::NotUnitQuaternion(_) => "pose",
            Refusal::OutsideBounds(_) => "bounds",
            Refusal::Unreachable(_) => "reach",
            Refusal::StepTooLarge { .. } => "step",
            Refusal::BelowTable { .. } => "table",
            Refusal::Collision { .. } => "collision",
        }
    }
}

/// Everything the checks need about one decision: the robot's current state and the scene.
/// The cloud is indexed lazily, on the first target that gets as far as the collision check.
pub struct Checker<'a> {
    pub config: &'a SafetyConfig,
    pub bounds: SceneBounds,
    pub kinematics: &'a UrKinematics,
    pub current_q: [f64; 6],
    current_tcp: Isometry3<f64>,
    cloud: &'a [[f32; 3]],
    obstacles: OnceCell<Obstacles>,
}

impl<'a> Checker<'a> {
    pub fn new(
        config: &'a SafetyConfig,
        bounds: SceneBounds,
        kinematics: &'a UrKinematics,
        current_q: [f64; 6],
        cloud: &'a [[f32; 3]],
    ) -> Self {
        let current_tcp = kinematics.tcp_in_base_link(&current_q);
        Self {
            config,
            bounds,
            kinematics,
            current_q,
            current_tcp,
            cloud,
            obstacles: OnceCell::new(),
        }
    }

    pub fn current_tcp(&self) -> &Isometry3<f64> {
        &self.current_tcp
    }

    /// Runs every check on a TCP target (`base_link`, quaternion xyzw). On success returns the
    /// IK solution nearest the current joints (or the current joints when reach is not checked).
    pub fn check(
        &self,
        position: [f64; 3],
        orientation_xyzw: [f64; 4],
    ) -> Result<[f64; 6], Refusal> {
        if !(position.iter().all(|v| v.is_finite())
            && orientation_xyzw.iter().all(|v| v.is_finite()))
        {
            return Err(Refusal::NonFinite);
        }
        if !self.bounds.contains_f64(&position) {
            return Err(Refusal::OutsideBounds(position));
        }
        let n = orientation_xyzw.iter().map(|v| v * v).sum::<f64>().sqrt();
        if (n - 1.0).abs() > 1e-3 {
            return Err(Refusal::NotUnitQuaternion(n));
        }
        let target =
            crate::core::pose::isometry(position, orientation_xyzw).ok_or(Refusal::NonFinite)?;
        let cfg = self.config;
        let q = if cfg.check_reach {
            self.kinematics
                .ik_nearest(&target, &self.current_q, &cfg.limits)
                .map_err(Refusal::Unreachable)?
        } else {
            self.current_q
        };
        let dt = (target.translation.vector - self.current_tcp.translation.vector).norm();
        let dr = target.rotation.angle_to(&self.current_tcp.rotation);
        if dt > cfg.max_step_m || dr > cfg.max_step_rad {
            return Err(Refusal::StepTooLarge {
                translation_m: dt,
                rotation_deg: dr.to_degrees(),
                max_m: cfg.max_step_m,
                max_deg: cfg.max_step_rad.to_degrees(),
            });
        }
        if cfg.check_collision {
            let table_z = self.bounds.min[2] as f64;
            for (i, c) in cfg.gripper.corners(&target).enumerate() {
                if c.z < table_z {
                    return Err(Refusal::BelowTable {
                        part: cfg.gripper.boxes[i / 8].name,
                        z: c.z,
                        table_z,
                    });
                }
            }
            let obstacles = self.obstacles.get_or_init(|| {
                let filter = SelfFilter {
                    tcp: self.current_tcp,
                    arm: collision::arm_capsules(self.kinematics, &self.current_q),
                    padding: cfg.self_filter_m,
                    grasp_radius: cfg.grasp_radius_m,
                };
                // Only points a gripper at a target inside the bounds can reach matter.
                let reach = cfg.gripper.reach() + cfg.collision_margin_m.max(0.0);
                let (lo, hi) = (self.bounds.min, self.bounds.max);
                Obstacles::new(
                    self.cloud,
                    [0, 1, 2].map(|a| lo[a] as f64 - reach),
                    [0, 1, 2].map(|a| hi[a] as f64 + reach),
                    &cfg.gripper,
                    Some(&filter),
                )
            });
            if let Some(contact) = obstacles.first_contact(
                &cfg.gripper,
                &target,
                cfg.collision_margin_m,
                cfg.grasp_radius_m,
            ) {
                return Err(Refusal::Collision { contact, margin_m: cfg.collision_margin_m });
            }
        }
        Ok(q)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::kinematics::ur::UrModel;
    use crate::core::pose::quat_xyzw_from_rotation;
    use nalgebra::{Rotation3, Vector3};
    use std::f64::consts::{FRAC_PI_2, PI};

    const HOME: [f64; 6] = [0.0, -FRAC_PI_2, FRAC_PI_2, -FRAC_PI_2, -FRAC_PI_2, 0.0];

    fn setup() -> (SafetyConfig, SceneBounds, UrKinematics) {
        (
            SafetyConfig::default(),
            SceneBounds::new([0.2, -0.5, -0.05], [1.0, 0.5, 0.6]).unwrap(),
            UrKinematics::new(UrModel::Ur5e, 0.152),
        )
    }

    /// Target near the home TCP: same orientation, translated by `d`.
    fn near_home(k: &UrKinematics, d: [f64; 3]) -> ([f64; 3], [f64; 4]) {
        let t = k.tcp_in_base_link(&HOME);
        let p = t.translation.vector + Vector3::from(d);
        ([p.x, p.y, p.z], quat_xyzw_from_rotation(&t.rotation.to_rotation_matrix()))
    }

    #[test]
    fn safe_target_passes_and_returns_a_reaching_ik_solution() {
        let (cfg, b, k) = setup();
        let c = Checker::new(&cfg, b, &k, HOME, &[]);
        let (p, q) = near_home(&k, [0.05, -0.05, -0.1]);
        let sol = c.check(p, q).expect("a 12 cm move in free space is safe");
        let reached = k.tcp_in_base_link(&sol).translation.vector;
        assert!((reached - Vector3::from(p)).norm() < 1e-6);
        assert!(
            (0..6).all(|i| (sol[i] - HOME[i]).abs() < 0.5),
            "nearest branch expected, got {sol:?}"
        );
    }

    #[test]
    fn each_unsafe_kind_is_refused_with_its_reason() {
        let (cfg, b, k) = setup();
        let c = Checker::new(&cfg, b, &k, HOME, &[]);
        let (p, q) = near_home(&k, [0.0, 0.0, 0.0]);
        assert_eq!(c.check([f64::NAN, 0.0, 0.1], q).unwrap_err().check(), "pose");
        assert_eq!(c.check(p, [0.0, 0.0, 0.0, 2.0]).unwrap_err().check(), "pose");
        assert_eq!(c.check([1.5, 0.0, 0.1], q).unwrap_err().check(), "bounds");
        // Steps, with tighter limits: 35 cm away (reachable, in bounds), and turned 90°.
        let mut tight = cfg.clone();
        tight.max_step_m = 0.3;
        tight.max_step_rad = 1.0;
        let ct = Checker::new(&tight, b, &k, HOME, &[]);
        let (pf, qf) = near_home(&k, [0.0, -0.35, 0.0]);
        assert!(c.check(pf, qf).is_ok(), "reachable and in bounds with the default limits");
        let r = ct.check(pf, qf).unwrap_err();
        assert!(
            matches!(r, Refusal::StepTooLarge { translation_m, .. } if (translation_m - 0.35).abs() < 1e-9),
            "{r}"
        );
        let t = k.tcp_in_base_link(&HOME);
        let rot = Rotation3::from_axis_angle(&Vector3::z_axis(), PI / 2.0)
            * t.rotation.to_rotation_matrix();
        let r = ct.check(p, quat_xyzw_from_rotation(&rot)).unwrap_err();
        assert!(
            matches!(r, Refusal::StepTooLarge { rotation_deg, .. } if (rotation_deg - 90.0).abs() < 1e-6),
            "{r}"
        );
        assert!(c.check(p, quat_xyzw_from_rotation(&rot)).is_ok(), "90° is within the default");
        // Table: TCP pointing down 1 cm above the scene floor: the fingertips are below it.
        let down = quat_xyzw_from_rotation(&Rotation3::from_axis_angle(&Vector3::x_axis(), PI));
        let r = c.check([0.45, 0.1, -0.045], down).unwrap_err();
        assert!(matches!(r, Refusal::BelowTable { .. }), "{r}");
    }

    #[test]
    fn unreachable_target_is_refused() {
        // A workspace box larger than the arm's reach, and no step limit: only IK can refuse.
        let (mut cfg, _, k) = setup();
        cfg.max_step_m = f64::INFINITY;
        let b = SceneBounds::new([-2.0, -2.0, -0.05], [2.0, 2.0, 2.0]).unwrap();
        let c = Checker::new(&cfg, b, &k, HOME, &[]);
        let down = quat_xyzw_from_rotation(&Rotation3::from_axis_angle(&Vector3::x_axis(), PI));
        let r = c.check([1.6, 0.0, 0.3], down).unwrap_err();
        assert!(matches!(r, Refusal::Unreachable(IkError::Unreachable(_))), "{r}");
        assert!(r.to_string().starts_with("unreachable"));
        // Joint limits that exclude every branch.
        cfg.limits.lower[0] = 2.0;
        cfg.limits.upper[0] = 2.1;
        let c = Checker::new(&cfg, b, &k, HOME, &[]);
        let (p, q) = near_home(&k, [0.0, 0.0, -0.05]);
        assert!(matches!(c.check(p, q), Err(Refusal::Unreachable(IkError::OutsideLimits { .. }))));
        cfg.check_reach = false;
        let c = Checker::new(&cfg, b, &k, HOME, &[]);
        assert!(c.check(p, q).is_ok(), "reach disabled");
    }

    #[test]
    fn target_gripper_inside_a_cloud_obstacle_is_refused_but_the_grasped_object_is_not() {
        let (cfg, b, k) = setup();
        let down = quat_xyzw_from_rotation(&Rotation3::from_axis_angle(&Vector3::x_axis(), PI));
        let start = k
            .ik_nearest(
                &crate::core::pose::isometry([0.45, 0.1, 0.3], down).unwrap(),
                &HOME,
                &cfg.limits,
            )
            .unwrap();
        // A block of points 10 cm wide, centred at (0.45, 0.1, 0.1).
        let mut block = Vec::new();
        for i in -10..=10 {
            for j in -10..=10 {
                for l in -10..=10 {
                    block.push([
                        0.45 + i as f32 * 0.005,
                        0.1 + j as f32 * 0.005,
                        0.1 + l as f32 * 0.005,
                    ]);
                }
            }
        }
        let c = Checker::new(&cfg, b, &k, start, &block);
        let r = c.check([0.45, 0.1, 0.1], down).unwrap_err();
        assert!(matches!(r, Refusal::Collision { .. }), "{r}");
        assert_eq!(r.check(), "collision");
        // Just above the block: clear.
        assert!(c.check([0.45, 0.1, 0.17], down).is_ok());
        // A 3 cm cube to be grasped: the target between the fingers is fine.
        let cube: Vec<[f32; 3]> = block
            .iter()
            .filter(|p| {
                (p[0] - 0.45).abs() <= 0.015
                    && (p[1] - 0.1).abs() <= 0.015
                    && (p[2] - 0.1).abs() <= 0.015
            })
            .copied()
            .collect();
        let c = Checker::new(&cfg, b, &k, start, &cube);
        assert!(c.check([0.45, 0.1, 0.1], down).is_ok());
        // …but not when the palm would come down on it.
        assert_eq!(c.check([0.45, 0.1, 0.04], down).unwrap_err().check(), "collision");
    }
}
