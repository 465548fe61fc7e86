//! The planner's collision world: the robot as parry3d primitives from its URDF collision
//! geometry, the scene cloud as obstacle points in a uniform grid (`PointGrid`), and the
//! table plane.
//!
//! A joint configuration collides when
//! * a robot primitive comes closer than the clearance to an obstacle point;
//! * a primitive of a moving link (below the base and shoulder) reaches below the table;
//! * two primitives on links three or more joints apart intersect (simple self-collision:
//!   links closer in the chain touch by construction).
//!
//! Obstacle points are the cloud minus: points below the table top + a band (the table is the
//! plane check), points within the target radius of the goal TCP (the object to grasp), points
//! within the grasp radius of the current TCP (what the gripper holds) and points within the
//! self-filter distance of the robot's own primitives at the current joints (the camera sees
//! the robot).

use nalgebra::{Isometry3, UnitQuaternion, Vector3};
use parry3d::math::{Pose, Vector};
use parry3d::shape::{Ball, Cuboid, Cylinder, Shape};

use crate::core::cloud::PointGrid;
use crate::core::kinematics::urdf::{GeomShape, UrdfModel};

/// Cell size of the obstacle grid (m).
const CELL: f64 = 0.05;

/// Where the obstacle points come from and how they are filtered (m).
#[derive(Debug, Clone, PartialEq)]
pub struct SceneConfig {
    /// z of the table top in base_link.
    pub table_z: f64,
    /// Cloud points below table_z + this are the table itself.
    pub table_band_m: f64,
    /// A robot primitive must stay this far from every obstacle point.
    pub clearance_m: f64,
    /// Cloud points within this radius of the goal TCP are the target object, not obstacles.
    pub target_radius_m: f64,
    /// Cloud points within this radius of the current TCP are what the gripper holds.
    pub grasp_radius_m: f64,
    /// Cloud points within this distance of the robot's primitives at the current joints are
    /// the robot itself.
    pub self_filter_m: f64,
    /// On a contact motion (an action with collision_avoidance false: grasp, push, pull, press)
    /// the gripper's primitives need only this clearance (> 0; a point inside them always
    /// counts); the arm keeps `clearance_m`.
    pub contact_clearance_m: f64,
}

impl Default for SceneConfig {
    fn default() -> Self {
        Self {
            table_z: 0.0,
            table_band_m: 0.01,
            clearance_m: 0.015,
            target_radius_m: 0.06,
            grasp_radius_m: 0.04,
            self_filter_m: 0.03,
            contact_clearance_m: 0.003,
        }
    }
}

/// What a configuration hits.
#[derive(Debug, Clone, PartialEq)]
pub enum Hit {
    /// A primitive of `link` within the clearance of the obstacle point.
    Obstacle { link: String, point: [f32; 3] },
    /// A primitive of `link` reaches z below the table.
    Table { link: String, z: f64 },
    /// Two links intersect.
    SelfCollision { a: String, b: String },
}

impl std::fmt::Display for Hit {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Hit::Obstacle { link, point } => write!(
                f,
                "{link} hits the cloud at ({:.3}, {:.3}, {:.3})",
                point[0], point[1], point[2]
            ),
            Hit::Table { link, z } => write!(f, "{link} reaches z {z:.3} m, below the table"),
            Hit::SelfCollision { a, b } => write!(f, "{a} hits {b}"),
        }
    }
}

struct Primitive {
    link: usize,
    /// Shape pose in the link frame (parry cylinders run along y: URDF's z is rotated onto it).
    local: Isometry3<f64>,
    shape: Box<dyn Shape>,
    /// Whether the table check applies (links that move with the shoulder lift or later).
    table: bool,
    /// Part of the gripper (at or below `tool0`).
    gripper: bool,
}

fn pose(iso: &Isometry3<f64>) -> Pose {
    let t = iso.translation.vector;
    let q = iso.rotation.quaternion();
    Pose::from_parts(
        Vector::new(t.x as f32, t.y as f32, t.z as f32),
        parry3d::math::Rot3::from_xyzw(q.i as f32, q.j as f32, q.k as f32, q.w as f32),
    )
}

/// The robot's collision primitives with the self-collision pairs.
pub struct RobotShapes {
    model: UrdfModel,
    prims: Vec<Primitive>,
    pairs: Vec<(usize, usize)>,
}

impl RobotShapes {
    /// Builds the primitives of every `<collision>` of the model.
    pub fn new(model: UrdfModel) -> Self {
        let y_to_z =
            UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::FRAC_PI_2);
        let prims: Vec<Primitive> = model
            .collisions
            .iter()
            .map(|c| {
                let (shape, local): (Box<dyn Shape>, Isometry3<f64>) = match c.shape {
                    GeomShape::Box { half_extents: h } => (
                        Box::new(Cuboid::new(Vector::new(h[0] as f32, h[1] as f32, h[2] as f32))),
                        c.origin,
                    ),
                    GeomShape::Cylinder { radius, length } => (
                        Box::new(Cylinder::new((length / 2.0) as f32, radius as f32)),
                        c.origin * y_to_z,
                    ),
                    GeomShape::Sphere { radius } => (Box::new(Ball::new(radius as f32)), c.origin),
                };
                Primitive {
                    link: c.link,
                    local,
                    shape,
                    table: model.joint_depth(c.link) >= 2,
                    gripper: model.descends_from(c.link, GRIPPER_ROOT),
                }
            })
            .collect();
        let mut pairs = Vec::new();
        for i in 0..prims.len() {
            for j in i + 1..prims.len() {
                let (a, b) = (model.joint_depth(prims[i].link), model.joint_depth(prims[j].link));
                if a.abs_diff(b) >= 3 {
                    pairs.push((i, j));
                }
            }
        }
        Self { model, prims, pairs }
    }

    pub fn model(&self) -> &UrdfModel {
        &self.model
    }

    fn world_poses(&self, q: &[f64; 6]) -> Vec<(Isometry3<f64>, Pose)> {
        let links = self.model.link_poses(q);
        self.prims
            .iter()
            .map(|p| {
                let w = links[p.link] * p.local;
                (w, pose(&w))
            })
            .collect()
    }
}

/// Cloud points farther than this from base_link's origin (or above it) are out of every
/// robot primitive's reach (a UR5/UR5e reaches 0.85 m, its gripper 0.2 m more): not indexed.
const WORKSPACE_RADIUS_M: f64 = 2.0;

fn vector(p: &[f32; 3]) -> Vector {
    Vector::new(p[0], p[1], p[2])
}

/// The AABB of primitive `pr` at pose `ps`, grown by `margin`.
fn grown_aabb(pr: &Primitive, ps: &Pose, margin: f64) -> ([f64; 3], [f64; 3]) {
    let aabb = pr.shape.compute_aabb(ps);
    (
        [aabb.mins.x as f64 - margin, aabb.mins.y as f64 - margin, aabb.mins.z as f64 - margin],
        [aabb.maxs.x as f64 + margin, aabb.maxs.y as f64 + margin, aabb.maxs.z as f64 + margin],
    )
}

/// Drops the points of `grid` within `radius` of `c`. Returns how many.
fn drop_ball(grid: &mut PointGrid, c: [f64; 3], radius: f64) -> usize {
    let (lo, hi) = ([0, 1, 2].map(|a| c[a] - radius), [0, 1, 2].map(|a| c[a] + radius));
    grid.retain_near(lo, hi, |p| {
        (0..3).map(|a| (p[a] as f64 - c[a]).powi(2)).sum::<f64>().sqrt() >= radius
    })
}

/// The flange frame: the links at or below it are the gripper.
const GRIPPER_ROOT: &str = "tool0";

/// The collision world for one planning request.
pub struct CollisionWorld<'a> {
    robot: &'a RobotShapes,
    config: SceneConfig,
    grid: PointGrid,
    /// Clearance of the gripper's primitives: `clearance_m`, or `contact_clearance_m` after
    /// [`CollisionWorld::allow_gripper_contact`].
    gripper_clearance_m: f64,
}

impl<'a> CollisionWorld<'a> {
    /// Filters `cloud` (base_link points; non-finite ones are skipped) into obstacles for a
    /// robot now at `current_q` going to a TCP at `goal_tcp`.
    pub fn new(
        robot: &'a RobotShapes,
        config: SceneConfig,
        cloud: &[[f32; 3]],
        current_q: &[f64; 6],
        current_tcp: &Isometry3<f64>,
        goal_tcp: &Isometry3<f64>,
    ) -> Self {
        let r = WORKSPACE_RADIUS_M;
        let table_top = config.table_z + config.table_band_m;
        let mut grid = PointGrid::new(cloud, CELL, [-r, -r, table_top], [r, r, r]);
        let at = |iso: &Isometry3<f64>| {
            let t = iso.translation.vector;
            [t.x, t.y, t.z]
        };
        drop_ball(&mut grid, at(goal_tcp), config.target_radius_m);
        drop_ball(&mut grid, at(current_tcp), config.grasp_radius_m);
        let self_m = config.self_filter_m;
        for (pr, (_, ps)) in robot.prims.iter().zip(&robot.world_poses(current_q)) {
            let (lo, hi) = grown_aabb(pr, ps, self_m);
            grid.retain_near(lo, hi, |p| {
                (pr.shape.distance_to_point(ps, vector(p), true) as f64) >= self_m
            });
        }
        let gripper_clearance_m = config.clearance_m;
        Self { robot, config, grid, gripper_clearance_m }
    }

    /// A contact motion: from now on the gripper's primitives need only
    /// `contact_clearance_m` from the obstacle points, anywhere on the path. A grasp descends
    /// between a handle and the drawer front it stands off (the sim's 2F-85 passes the front
    /// 5 mm away, inside `clearance_m`); penetrating a point is still a hit, and the arm keeps
    /// the full clearance.
    pub fn allow_gripper_contact(&mut self) {
        self.gripper_clearance_m = self.config.contact_clearance_m.min(self.config.clearance_m);
    }

    /// Drops the obstacle points that the gripper's primitives (grown by the clearance) cover
    /// at the goal joints `goal_q`: at its target the gripper is meant to touch things (close
    /// on a handle, press a button), and its boxes are coarser than the fingers. The safety
    /// checks judge the gripper at the target against the cloud with the finer finger model
    /// (node and bridge); the planner keeps the arm, and the gripper elsewhere on the path,
    /// clear of these points. Returns how many were dropped.
    pub fn allow_target_contact(&mut self, goal_q: &[f64; 6]) -> usize {
        let poses = self.robot.world_poses(goal_q);
        let margin = self.config.clearance_m;
        let mut dropped = 0;
        for (pr, (_, ps)) in self.robot.prims.iter().zip(&poses).filter(|(pr, _)| pr.gripper) {
            let (lo, hi) = grown_aabb(pr, ps, margin);
            dropped += self.grid.retain_near(lo, hi, |p| {
                (pr.shape.distance_to_point(ps, vector(p), true) as f64) >= margin
            });
        }
        dropped
    }

    /// Drops the obstacle points that are the robot at any of the configurations `qs` (within
    /// `self_filter_m` of its primitives) or what the gripper holds there (within
    /// `grasp_radius_m` of the TCP `tcps[k]` of `qs[k]`). A cloud taken while the arm moves
    /// shows it where it was at the capture, not at the joints of now. Returns how many were
    /// dropped.
    pub fn filter_robot_at(&mut self, qs: &[[f64; 6]], tcps: &[Isometry3<f64>]) -> usize {
        let (self_m, grasp_m) = (self.config.self_filter_m, self.config.grasp_radius_m);
        let mut dropped = 0;
        for q in qs {
            let poses = self.robot.world_poses(q);
            for (pr, (_, ps)) in self.robot.prims.iter().zip(&poses) {
                let (lo, hi) = grown_aabb(pr, ps, self_m);
                dropped += self.grid.retain_near(lo, hi, |p| {
                    (pr.shape.distance_to_point(ps, vector(p), true) as f64) >= self_m
                });
            }
        }
        for tcp in tcps {
            let c = tcp.translation.vector;
            dropped += drop_ball(&mut self.grid, [c.x, c.y, c.z], grasp_m);
        }
        dropped
    }

    /// The first obstacle point (not the table, not the robot itself) that configuration `q`
    /// comes within the clearance of.
    pub fn obstacle_hit(&self, q: &[f64; 6]) -> Option<Hit> {
        if self.grid.is_empty() {
            return None;
        }
        let poses = self.robot.world_poses(q);
        for (i, (pr, (_, ps))) in self.robot.prims.iter().zip(&poses).enumerate() {
            if let Some(point) = self.near_point(pr, ps) {
                let link = self.robot.model.link_name(self.robot.prims[i].link).to_string();
                return Some(Hit::Obstacle { link, point });
            }
        }
        None
    }

    /// The first obstacle point along the joint path `path` (segments checked every
    /// `step_rad` of the largest joint motion), with the index of the segment it is on.
    pub fn path_obstacle_hit(&self, path: &[[f64; 6]], step_rad: f64) -> Option<(usize, Hit)> {
        for (k, w) in path.windows(2).enumerate() {
            let span = (0..6).map(|i| (w[1][i] - w[0][i]).abs()).fold(0.0, f64::max);
            let n = (span / step_rad).ceil().max(1.0) as usize;
            for j in 0..=n {
                if let Some(h) = self.obstacle_hit(&lerp(&w[0], &w[1], j as f64 / n as f64)) {
                    return Some((k, h));
                }
            }
        }
        None
    }

    /// An obstacle point within the clearance of primitive `pr` at pose `ps`.
    fn near_point(&self, pr: &Primitive, ps: &Pose) -> Option<[f32; 3]> {
        let margin = if pr.gripper { self.gripper_clearance_m } else { self.config.clearance_m };
        let (lo, hi) = grown_aabb(pr, ps, margin);
        self.grid.find_near(lo, hi, |p| {
            ((pr.shape.distance_to_point(ps, vector(p), true) as f64) < margin).then_some(*p)
        })
    }

    /// Obstacle points kept.
    pub fn obstacle_count(&self) -> usize {
        self.grid.len()
    }

    pub fn config(&self) -> &SceneConfig {
        &self.config
    }

    /// The first thing configuration `q` hits, if any.
    pub fn collides(&self, q: &[f64; 6]) -> Option<Hit> {
        let poses = self.robot.world_poses(q);
        let name = |i: usize| self.robot.model.link_name(self.robot.prims[i].link).to_string();
        for (i, (pr, (_, ps))) in self.robot.prims.iter().zip(&poses).enumerate() {
            let aabb = pr.shape.compute_aabb(ps);
            if pr.table && (aabb.mins.z as f64) < self.config.table_z {
                return Some(Hit::Table { link: name(i), z: aabb.mins.z as f64 });
            }
            if self.grid.is_empty() {
                continue;
            }
            if let Some(point) = self.near_point(pr, ps) {
                return Some(Hit::Obstacle { link: name(i), point });
            }
        }
        for &(i, j) in &self.robot.pairs {
            let hit = parry3d::query::intersection_test(
                &poses[i].1,
                self.robot.prims[i].shape.as_ref(),
                &poses[j].1,
                self.robot.prims[j].shape.as_ref(),
            );
            if hit.is_ok_and(|h| h.intersecting) {
                return Some(Hit::SelfCollision { a: name(i), b: name(j) });
            }
        }
        None
    }

    /// The first collision along the straight joint-space segment `a → b`, checked every
    /// `step_rad` of the largest joint motion (both ends included).
    pub fn segment_hit(&self, a: &[f64; 6], b: &[f64; 6], step_rad: f64) -> Option<(f64, Hit)> {
        let span = (0..6).map(|i| (b[i] - a[i]).abs()).fold(0.0, f64::max);
        let n = (span / step_rad).ceil().max(1.0) as usize;
        for k in 0..=n {
            let t = k as f64 / n as f64;
            let q = lerp(a, b, t);
            if let Some(h) = self.collides(&q) {
                return Some((t, h));
            }
        }
        None
    }
}

/// Joint-space linear interpolation.
pub fn lerp(a: &[f64; 6], b: &[f64; 6], t: f64) -> [f64; 6] {
    let mut q = [0.0; 6];
    for i in 0..6 {
        q[i] = a[i] + (b[i] - a[i]) * t;
    }
    q
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use nalgebra::Point3;
    use std::f64::consts::FRAC_PI_2;

    pub(crate) const HOME: [f64; 6] = [0.0, -FRAC_PI_2, FRAC_PI_2, -FRAC_PI_2, -FRAC_PI_2, 0.0];

    pub(crate) fn sim_robot() -> RobotShapes {
        let p = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("urdf/ur5e_2f85.urdf");
        RobotShapes::new(UrdfModel::from_file(&p).expect("sim URDF"))
    }

    /// The robot's link frame origins at `q`: points on the robot itself (each within the self
    /// filter of its primitives).
    pub(crate) fn link_origins(robot: &RobotShapes, q: &[f64; 6]) -> Vec<[f32; 3]> {
        robot
            .world_poses(q)
            .iter()
            .map(|(w, _)| {
                let t = w.translation.vector;
                [t.x as f32, t.y as f32, t.z as f32]
            })
            .collect()
    }

    /// Points filling an axis-aligned box on a `step` lattice.
    pub(crate) fn box_points(lo: [f32; 3], hi: [f32; 3], step: f32) -> Vec<[f32; 3]> {
        let mut out = Vec::new();
        let n = |a: usize| ((hi[a] - lo[a]) / step).round() as i32;
        for i in 0..=n(0) {
            for j in 0..=n(1) {
                for k in 0..=n(2) {
                    out.push([
                        lo[0] + i as f32 * step,
                        lo[1] + j as f32 * step,
                        lo[2] + k as f32 * step,
                    ]);
                }
            }
        }
        out
    }

    #[test]
    fn home_is_free_and_the_robot_does_not_see_itself() {
        let robot = sim_robot();
        let tcp = robot.model().frame_pose("tcp", &HOME).unwrap();
        // The robot's own surface in the cloud: points on every primitive's AABB corners near it.
        let own = link_origins(&robot, &HOME);
        let w = CollisionWorld::new(&robot, SceneConfig::default(), &own, &HOME, &tcp, &tcp);
        assert_eq!(w.obstacle_count(), 0);
        assert_eq!(w.collides(&HOME), None);
    }

    #[test]
    fn a_cloud_of_the_moving_arm_is_filtered_at_its_recent_joints_and_obstacles_ahead_are_found() {
        let robot = sim_robot();
        let far = Isometry3::translation(9.0, 9.0, 9.0);
        // The arm was at `before` when the cloud was taken and is at HOME now.
        let mut before = HOME;
        before[0] += 0.4;
        let own = link_origins(&robot, &before);
        let tcp_before = robot.model().frame_pose("tcp", &before).unwrap();
        let tb = tcp_before.translation.vector;
        // And what the gripper held then, 2 cm below its TCP.
        let mut cloud = own.clone();
        cloud.push([tb.x as f32, tb.y as f32, tb.z as f32 - 0.02]);
        let mut w = CollisionWorld::new(&robot, SceneConfig::default(), &cloud, &HOME, &far, &far);
        let n = w.obstacle_count();
        assert!(n > 0, "at HOME's joints the old arm is an obstacle");
        assert_eq!(w.filter_robot_at(&[before], &[tcp_before]), n);
        assert_eq!((w.obstacle_count(), w.path_obstacle_hit(&[HOME, before], 0.01)), (0, None));
        // A box in the way of HOME → lower, on the path's second segment.
        let tcp = robot.model().frame_pose("tcp", &HOME).unwrap();
        let c = tcp.translation.vector;
        let block = box_points(
            [c.x as f32 - 0.05, c.y as f32 - 0.05, c.z as f32 - 0.12],
            [c.x as f32 + 0.05, c.y as f32 + 0.05, c.z as f32 - 0.06],
            0.01,
        );
        let mut w = CollisionWorld::new(&robot, SceneConfig::default(), &block, &HOME, &far, &far);
        let mut lower = HOME;
        lower[1] += 0.25;
        lower[2] -= 0.1;
        assert_eq!(w.path_obstacle_hit(&[HOME], 0.01), None, "no segment, nothing to hit");
        let hit = w.path_obstacle_hit(&[HOME, HOME, lower], 0.01);
        assert!(matches!(hit, Some((1, Hit::Obstacle { .. }))), "{hit:?}");
        // Filtering at configurations far from the box keeps it.
        w.filter_robot_at(&[before], &[tcp_before]);
        assert!(w.path_obstacle_hit(&[HOME, lower], 0.01).is_some());
    }

    #[test]
    fn table_obstacle_and_self_collision_are_found() {
        let robot = sim_robot();
        let tcp = robot.model().frame_pose("tcp", &HOME).unwrap();
        let w = CollisionWorld::new(&robot, SceneConfig::default(), &[], &HOME, &tcp, &tcp);
        // Shoulder lifted down through the table.
        let mut down = HOME;
        down[1] = 0.3;
        assert!(matches!(w.collides(&down), Some(Hit::Table { .. })), "{:?}", w.collides(&down));
        // Elbow folded fully: forearm and wrist into the upper arm.
        let mut folded = HOME;
        folded[2] = 3.1;
        assert!(
            matches!(
                w.collides(&folded),
                Some(Hit::SelfCollision { .. }) | Some(Hit::Table { .. })
            ),
            "{:?}",
            w.collides(&folded)
        );
        // A block around the home TCP 10 cm below it (the fingers are in it).
        let c = tcp.translation.vector;
        let block = box_points(
            [c.x as f32 - 0.05, c.y as f32 - 0.05, c.z as f32 - 0.12],
            [c.x as f32 + 0.05, c.y as f32 + 0.05, c.z as f32 - 0.02],
            0.01,
        );
        let far_goal = Isometry3::translation(0.5, -0.3, 0.3);
        let w = CollisionWorld::new(
            &robot,
            SceneConfig::default(),
            &block,
            &HOME,
            &Isometry3::translation(9.0, 9.0, 9.0),
            &far_goal,
        );
        assert!(w.obstacle_count() > 0);
        let mut lower = HOME;
        lower[1] += 0.25;
        lower[2] -= 0.1;
        let hit = w.segment_hit(&HOME, &lower, 0.02);
        assert!(matches!(hit, Some((_, Hit::Obstacle { .. }))), "{hit:?}");
        // The same block is the target's neighbourhood when the goal is inside it.
        let cfg = SceneConfig { target_radius_m: 0.2, ..SceneConfig::default() };
        let goal = Isometry3::translation(c.x, c.y, c.z - 0.07);
        let w = CollisionWorld::new(
            &robot,
            cfg,
            &block,
            &HOME,
            &Isometry3::translation(9.0, 9.0, 9.0),
            &goal,
        );
        assert_eq!(w.obstacle_count(), 0);
    }

    #[test]
    fn at_the_goal_the_gripper_may_touch_but_the_arm_may_not() {
        let robot = sim_robot();
        let tcp = robot.model().frame_pose("tcp", &HOME).unwrap();
        let c = tcp.translation.vector;
        let far = Isometry3::translation(9.0, 9.0, 9.0);
        // The arm elsewhere now, so that no test point is filtered out as the robot itself.
        let mut away = HOME;
        away[0] += 1.5;
        // A slab just under the fingertips: the open gripper's boxes reach into it at HOME.
        let slab = box_points(
            [c.x as f32 - 0.10, c.y as f32 - 0.10, c.z as f32 - 0.03],
            [c.x as f32 + 0.10, c.y as f32 + 0.10, c.z as f32 - 0.01],
            0.01,
        );
        let mut w = CollisionWorld::new(
            &robot,
            SceneConfig { target_radius_m: 0.0, ..SceneConfig::default() },
            &slab,
            &away,
            &far,
            &far,
        );
        let before = w.obstacle_count();
        assert!(
            matches!(w.collides(&HOME), Some(Hit::Obstacle { ref link, .. }) if link.contains("robotiq")),
            "{:?}",
            w.collides(&HOME)
        );
        let dropped = w.allow_target_contact(&HOME);
        assert!(dropped > 0 && dropped < before, "{dropped} of {before}");
        assert_eq!(w.obstacle_count(), before - dropped);
        assert_eq!(w.collides(&HOME), None);
        // Points the arm would be in stay obstacles: a block around the wrist_1 joint.
        let wrist = robot.model().frame_pose("wrist_1_link", &HOME).unwrap().translation.vector;
        let block = box_points(
            [wrist.x as f32 - 0.02, wrist.y as f32 - 0.02, wrist.z as f32 - 0.02],
            [wrist.x as f32 + 0.02, wrist.y as f32 + 0.02, wrist.z as f32 + 0.02],
            0.01,
        );
        let mut w = CollisionWorld::new(
            &robot,
            SceneConfig { target_radius_m: 0.0, ..SceneConfig::default() },
            &block,
            &away,
            &far,
            &far,
        );
        w.allow_target_contact(&HOME);
        assert!(w.obstacle_count() > 0 && w.collides(&HOME).is_some(), "{}", w.obstacle_count());
    }

    /// Points on a 4 x 4 cm patch of the plane `x = x_link` of the gripper's link frame at
    /// `q`, over the fingers' height (the open fingers' outer faces are at x = ±0.0745).
    fn finger_side_patch(robot: &RobotShapes, q: &[f64; 6], x_link: f64) -> Vec<[f32; 3]> {
        let link = robot.model().frame_pose("robotiq_2f85", q).unwrap();
        let mut out = Vec::new();
        for i in 0..=8 {
            for j in 0..=8 {
                let p =
                    link * Point3::new(x_link, -0.02 + 0.005 * i as f64, 0.11 + 0.005 * j as f64);
                out.push([p.x as f32, p.y as f32, p.z as f32]);
            }
        }
        out
    }

    #[test]
    fn on_a_contact_motion_the_gripper_may_pass_close_but_not_into_points_and_the_arm_keeps_its_clearance(
    ) {
        let robot = sim_robot();
        let far = Isometry3::translation(9.0, 9.0, 9.0);
        let mut away = HOME;
        away[0] += 1.5;
        let cfg = SceneConfig { target_radius_m: 0.0, ..SceneConfig::default() };
        let world =
            |cloud: &[[f32; 3]]| CollisionWorld::new(&robot, cfg.clone(), cloud, &away, &far, &far);
        // 6 mm outside a finger (a drawer front behind the handle): inside clearance_m, outside
        // contact_clearance_m.
        let mut w = world(&finger_side_patch(&robot, &HOME, 0.0745 + 0.006));
        assert_eq!(w.obstacle_count(), 81);
        assert!(
            matches!(w.collides(&HOME), Some(Hit::Obstacle { ref link, .. }) if link == "robotiq_2f85"),
            "{:?}",
            w.collides(&HOME)
        );
        w.allow_gripper_contact();
        assert_eq!(w.collides(&HOME), None);
        // 1 mm outside, and inside the finger: hits either way.
        for x in [0.0745 + 0.001, 0.06] {
            let mut w = world(&finger_side_patch(&robot, &HOME, x));
            w.allow_gripper_contact();
            assert!(w.collides(&HOME).is_some(), "x {x}");
        }
        // The arm keeps the full clearance: points 6 mm from the forearm's collision cylinder.
        let (aabb, wp) = robot
            .prims
            .iter()
            .zip(robot.world_poses(&HOME))
            .find(|(p, _)| robot.model().link_name(p.link) == "forearm_link")
            .map(|(p, (wp, _))| (p.shape.compute_local_aabb(), wp))
            .expect("a forearm primitive");
        let r = aabb.maxs.x as f64;
        let near_arm: Vec<[f32; 3]> = (0..5)
            .map(|k| {
                let p =
                    wp * Point3::new(r + 0.006, aabb.mins.y as f64 * (0.2 + 0.15 * k as f64), 0.0);
                [p.x as f32, p.y as f32, p.z as f32]
            })
            .collect();
        let mut w = world(&near_arm);
        w.allow_gripper_contact();
        assert!(
            matches!(w.collides(&HOME), Some(Hit::Obstacle { ref link, .. }) if link == "forearm_link"),
            "{:?}",
            w.collides(&HOME)
        );
    }
}
