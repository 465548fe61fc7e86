//! Joint paths from the current joints to a goal configuration: the straight joint-space
//! segment (checked) when collision avoidance is off; RRT-Connect plus shortcut smoothing
//! when it is on. Every returned segment has been checked against the collision world.

use std::time::{Duration, Instant};

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use thiserror::Error;

use crate::core::kinematics::ik::JointLimits;

use super::rrt::{rrt_connect, RrtConfig, RrtStats};
use super::scene::{CollisionWorld, Hit};

/// Planner settings.
#[derive(Debug, Clone, PartialEq)]
pub struct PlannerConfig {
    pub limits: JointLimits,
    /// Collision checks along a segment every this much of the largest joint motion (rad).
    pub check_step_rad: f64,
    pub rrt: RrtConfig,
    /// Random shortcut attempts after RRT-Connect.
    pub shortcut_attempts: usize,
}

impl Default for PlannerConfig {
    fn default() -> Self {
        Self {
            limits: JointLimits::ur(),
            check_step_rad: 0.01,
            rrt: RrtConfig::default(),
            shortcut_attempts: 150,
        }
    }
}

/// How a path was found.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PlanMethod {
    /// The straight joint-space segment.
    Straight,
    /// RRT-Connect, then shortcuts.
    RrtConnect,
}

impl PlanMethod {
    pub fn name(self) -> &'static str {
        match self {
            PlanMethod::Straight => "straight",
            PlanMethod::RrtConnect => "rrt_connect",
        }
    }
}

/// A collision-checked joint path.
#[derive(Debug, Clone, PartialEq)]
pub struct JointPath {
    /// Waypoints, the start first and the goal last (exactly the given ones).
    pub waypoints: Vec<[f64; 6]>,
    pub method: PlanMethod,
    /// Wall time spent planning.
    pub planning_time: Duration,
    /// RRT-Connect statistics and the waypoint count before smoothing.
    pub rrt: Option<(RrtStats, usize)>,
}

#[derive(Debug, Error, Clone, PartialEq)]
pub enum PlanError {
    #[error("non-finite joints")]
    NonFinite,
    #[error("goal joints outside the joint limits")]
    GoalOutsideLimits,
    #[error("the current configuration is in collision: {0}")]
    StartInCollision(Hit),
    #[error("the goal configuration is in collision: {0}")]
    GoalInCollision(Hit),
    #[error("the straight joint path collides at {:.0}% of the way: {hit} (collision_avoidance is off)", .at * 100.0)]
    StraightBlocked { at: f64, hit: Hit },
    #[error("RRT-Connect found no collision-free path in {iterations} iterations / {ms:.0} ms")]
    NoPath { iterations: usize, ms: f64 },
}

impl PlanError {
    /// Short name, as the bridge status reports it.
    pub fn kind(&self) -> &'static str {
        match self {
            PlanError::NonFinite | PlanError::GoalOutsideLimits => "joints",
            PlanError::StartInCollision(_) => "start_collision",
            PlanError::GoalInCollision(_) => "goal_collision",
            PlanError::StraightBlocked { .. } => "path_collision",
            PlanError::NoPath { .. } => "no_path",
        }
    }
}

/// Plans from `start` to `goal` in `world`.
pub fn plan(
    world: &CollisionWorld<'_>,
    start: &[f64; 6],
    goal: &[f64; 6],
    collision_avoidance: bool,
    cfg: &PlannerConfig,
) -> Result<JointPath, PlanError> {
    let t0 = Instant::now();
    if !(start.iter().chain(goal).all(|v| v.is_finite())) {
        return Err(PlanError::NonFinite);
    }
    if !cfg.limits.contains(goal) {
        return Err(PlanError::GoalOutsideLimits);
    }
    if let Some(h) = world.collides(start) {
        return Err(PlanError::StartInCollision(h));
    }
    if let Some(h) = world.collides(goal) {
        return Err(PlanError::GoalInCollision(h));
    }
    let step = cfg.check_step_rad;
    let straight = world.segment_hit(start, goal, step);
    match straight {
        None => {
            return Ok(JointPath {
                waypoints: vec![*start, *goal],
                method: PlanMethod::Straight,
                planning_time: t0.elapsed(),
                rrt: None,
            })
        }
        Some((at, hit)) if !collision_avoidance => {
            return Err(PlanError::StraightBlocked { at, hit })
        }
        Some(_) => {}
    }
    let free = |a: &[f64; 6], b: &[f64; 6]| world.segment_hit(a, b, step).is_none();
    let (path, stats) = rrt_connect(start, goal, &cfg.limits, &cfg.rrt, free);
    let Some(path) = path else {
        return Err(PlanError::NoPath {
            iterations: stats.iterations,
            ms: t0.elapsed().as_secs_f64() * 1e3,
        });
    };
    let raw = path.len();
    let mut rng = ChaCha8Rng::seed_from_u64(cfg.rrt.seed ^ 0x5eed);
    let smooth = shortcut(path, cfg.shortcut_attempts, &mut rng, |a, b| {
        world.segment_hit(a, b, step).is_none()
    });
    Ok(JointPath {
        waypoints: smooth,
        method: PlanMethod::RrtConnect,
        planning_time: t0.elapsed(),
        rrt: Some((stats, raw)),
    })
}

/// Random shortcutting: `attempts` times, pick two waypoints and replace what lies between
/// them by the straight segment when `free` accepts it; then drop waypoints whose neighbours
/// connect directly (greedy, from the start). The ends never change.
pub fn shortcut(
    mut path: Vec<[f64; 6]>,
    attempts: usize,
    rng: &mut impl Rng,
    free: impl Fn(&[f64; 6], &[f64; 6]) -> bool,
) -> Vec<[f64; 6]> {
    for _ in 0..attempts {
        if path.len() <= 2 {
            break;
        }
        let i = rng.random_range(0..path.len() - 2);
        let j = rng.random_range(i + 2..path.len());
        if free(&path[i], &path[j]) {
            path.drain(i + 1..j);
        }
    }
    let mut out = vec![path[0]];
    let mut i = 0;
    while i < path.len() - 1 {
        // Farthest waypoint reachable straight from path[i].
        let mut j = path.len() - 1;
        while j > i + 1 && !free(&path[i], &path[j]) {
            j -= 1;
        }
        out.push(path[j]);
        i = j;
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::kinematics::ur::{UrKinematics, UrModel};
    use crate::core::planning::scene::tests::{box_points, sim_robot, HOME};
    use crate::core::planning::scene::{lerp, SceneConfig};
    use crate::core::pose::isometry;

    /// Goal: TCP pointing down at (0.49, -0.25, 0.15); obstacle: a wall between the home TCP
    /// (y = 0.133) and the goal, x 0.35..0.65, y -0.09..-0.03, z 0..0.30.
    fn wall_scene() -> (Vec<[f32; 3]>, [f64; 6]) {
        let k = UrKinematics::new(UrModel::Ur5e, 0.152);
        let home_tcp = k.tcp_in_base_link(&HOME);
        let q = home_tcp.rotation.quaternion();
        let target = isometry([0.49, -0.25, 0.15], [q.i, q.j, q.k, q.w]).unwrap();
        let goal = k.ik_nearest(&target, &HOME, &JointLimits::ur()).expect("reachable");
        // The wall's surface, as a camera would see it (a shell, 1 cm spacing).
        let solid = box_points([0.35, -0.09, 0.0], [0.65, -0.03, 0.30], 0.01);
        let shell: Vec<[f32; 3]> = solid
            .into_iter()
            .filter(|p| {
                (p[0] - 0.35).abs() < 1e-4
                    || (p[0] - 0.65).abs() < 1e-4
                    || (p[1] + 0.09).abs() < 1e-4
                    || (p[1] + 0.03).abs() < 1e-4
                    || (p[2] - 0.30).abs() < 1e-4
            })
            .collect();
        (shell, goal)
    }

    #[test]
    fn straight_path_into_the_wall_is_refused_without_avoidance_and_rrt_goes_around() {
        let robot = sim_robot();
        let (cloud, goal) = wall_scene();
        let m = robot.model();
        let tcp = m.frame_pose("tcp", &HOME).unwrap();
        let goal_tcp = m.frame_pose("tcp", &goal).unwrap();
        let world =
            CollisionWorld::new(&robot, SceneConfig::default(), &cloud, &HOME, &tcp, &goal_tcp);
        assert!(world.obstacle_count() > 1000, "{}", world.obstacle_count());
        let cfg = PlannerConfig::default();
        let e = plan(&world, &HOME, &goal, false, &cfg).unwrap_err();
        assert!(matches!(e, PlanError::StraightBlocked { .. }), "{e}");
        // The bridge plans a collision_avoidance = false action as a contact motion: the
        // gripper may pass close to points, not through a wall.
        let mut contact =
            CollisionWorld::new(&robot, SceneConfig::default(), &cloud, &HOME, &tcp, &goal_tcp);
        contact.allow_gripper_contact();
        let e = plan(&contact, &HOME, &goal, false, &cfg).unwrap_err();
        assert!(matches!(e, PlanError::StraightBlocked { .. }), "{e}");
        let p = plan(&world, &HOME, &goal, true, &cfg).expect("a path around the wall");
        assert_eq!(p.method, PlanMethod::RrtConnect);
        assert_eq!(p.waypoints[0], HOME);
        assert_eq!(*p.waypoints.last().unwrap(), goal);
        // Independently re-check the smoothed path densely (5x finer than the planner).
        for w in p.waypoints.windows(2) {
            for k in 0..=400 {
                let q = lerp(&w[0], &w[1], k as f64 / 400.0);
                assert_eq!(world.collides(&q), None, "path collides at {q:?}");
            }
        }
        let (stats, raw) = p.rrt.unwrap();
        assert!(p.waypoints.len() <= raw, "smoothing never adds waypoints");
        eprintln!(
            "RRT-Connect around the wall: {} iterations, {} nodes, {raw} -> {} waypoints, {:.1} ms",
            stats.iterations,
            stats.nodes,
            p.waypoints.len(),
            p.planning_time.as_secs_f64() * 1e3
        );
    }

    #[test]
    fn free_space_goal_takes_the_straight_path_either_way() {
        let robot = sim_robot();
        let (_, goal) = wall_scene();
        let m = robot.model();
        let tcp = m.frame_pose("tcp", &HOME).unwrap();
        let world = CollisionWorld::new(&robot, SceneConfig::default(), &[], &HOME, &tcp, &tcp);
        for avoid in [false, true] {
            let p = plan(&world, &HOME, &goal, avoid, &PlannerConfig::default()).unwrap();
            assert_eq!(p.method, PlanMethod::Straight);
            assert_eq!(p.waypoints, vec![HOME, goal]);
        }
        let mut bad = goal;
        bad[2] = 4.0;
        assert_eq!(
            plan(&world, &HOME, &bad, true, &PlannerConfig::default()),
            Err(PlanError::GoalOutsideLimits)
        );
    }

    #[test]
    fn shortcut_keeps_ends_and_only_takes_free_segments() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let zig: Vec<[f64; 6]> = (0..10)
            .map(|i| [i as f64 * 0.1, if i % 2 == 0 { 0.0 } else { 0.2 }, 0.0, 0.0, 0.0, 0.0])
            .collect();
        let out = shortcut(zig.clone(), 50, &mut rng, |_, _| true);
        assert_eq!(out, vec![zig[0], zig[9]]);
        // Nothing is free but consecutive waypoints: unchanged.
        let adjacent = |a: &[f64; 6], b: &[f64; 6]| (a[0] - b[0]).abs() < 0.15;
        assert_eq!(shortcut(zig.clone(), 50, &mut rng, adjacent), zig);
    }
}
