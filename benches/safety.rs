//! `cargo bench --bench safety [-- WIDTH HEIGHT]`: the cloud-dependent safety work of one
//! decision at a camera's full resolution (default 640×576, the Azure Kinect NFOV size, 369 k
//! points), medians of 15 runs:
//!
//! - `grid`: indexing the cloud (`PointGrid::new` over the node's region);
//! - `node checks`: the node's `Checker` on 32 targets 2-20 cm above the table, every check
//!   (reach, step, table, gripper vs cloud), the cloud indexed once;
//! - `bridge world`: the planner's `CollisionWorld::new` (grid + robot self-filter);
//! - `bridge path`: one straight joint path from HOME to a grasp 2 cm above the table, checked
//!   every 0.02 rad against the cloud, the table and itself.
//!
//! The scene is the ROS tests' table (`scripts/ros_harness.py` scene_arrays): x 0.3..0.8,
//! y -0.3..0.3 at z 0, with three blocks, seen from above, every pixel valid.

mod common;

use std::f64::consts::FRAC_PI_2;

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use pdfactor::core::cloud::{PointGrid, SceneBounds};
use pdfactor::core::kinematics::ur::{UrKinematics, UrModel};
use pdfactor::core::kinematics::urdf::UrdfModel;
use pdfactor::core::planning::scene::{CollisionWorld, RobotShapes, SceneConfig};
use pdfactor::core::pose::quat_xyzw_from_rotation;
use pdfactor::core::safety::{Checker, SafetyConfig};

use common::med;

const HOME: [f64; 6] = [0.0, -FRAC_PI_2, FRAC_PI_2, -FRAC_PI_2, -FRAC_PI_2, 0.0];

/// The table scene, `height` rows along x, `width` columns along y.
fn table_scene(width: usize, height: usize) -> Vec<[f32; 3]> {
    // (centre x, centre y, half size, height) of the three blocks.
    let blocks = [(0.45, -0.1, 0.025, 0.05), (0.6, 0.1, 0.03, 0.06), (0.7, -0.2, 0.025, 0.05)];
    let mut out = Vec::with_capacity(width * height);
    for r in 0..height {
        let x = 0.3 + (r as f64 + 0.5) / height as f64 * 0.5;
        for c in 0..width {
            let y = -0.3 + (c as f64 + 0.5) / width as f64 * 0.6;
            let z = blocks
                .iter()
                .find(|b| (x - b.0).abs() <= b.2 && (y - b.1).abs() <= b.2)
                .map_or(0.0, |b| b.3);
            out.push([x as f32, y as f32, z as f32]);
        }
    }
    out
}

fn main() {
    let args: Vec<usize> = std::env::args().skip(1).filter_map(|a| a.parse().ok()).collect();
    let (w, h) = (args.first().copied().unwrap_or(640), args.get(1).copied().unwrap_or(576));
    let cloud = table_scene(w, h);
    let bounds = SceneBounds::new([0.2, -0.5, -0.05], [1.0, 0.5, 0.6]).expect("bounds");
    let kin = UrKinematics::new(UrModel::Ur5e, 0.152);
    let cfg = SafetyConfig::default();
    let down = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI);
    let q_down = quat_xyzw_from_rotation(&down.to_rotation_matrix());
    let targets: Vec<[f64; 3]> = (0..32)
        .map(|i| {
            let t = i as f64 / 32.0;
            [0.35 + 0.4 * t, -0.25 + 0.5 * ((7.0 * t) % 1.0), 0.02 + 0.18 * ((3.0 * t) % 1.0)]
        })
        .collect();
    println!("{w}×{h} cloud, {} points", cloud.len());

    let grid_ms = med(|| {
        std::hint::black_box(PointGrid::new(&cloud, 0.05, [0.0, -0.7, -0.25], [1.2, 0.7, 0.8]));
    });
    let mut passed = 0;
    let node_ms = med(|| {
        let checker = Checker::new(&cfg, bounds, &kin, HOME, &cloud);
        passed = targets.iter().filter(|p| checker.check(**p, q_down).is_ok()).count();
    });
    println!("grid          {grid_ms:8.2} ms");
    println!("node checks   {node_ms:8.2} ms  (32 targets, {passed} pass)");

    let urdf = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("urdf/ur5e_2f85.urdf");
    let robot = RobotShapes::new(UrdfModel::from_file(&urdf).expect("sim URDF"));
    let home_tcp = kin.tcp_in_base_link(&HOME);
    let goal_tcp = Isometry3::from_parts(Translation3::new(0.55, 0.0, 0.02), down);
    let goal_q = kin.ik_nearest(&goal_tcp, &HOME, &cfg.limits).expect("a reachable grasp");
    let mut world = None;
    let world_ms = med(|| {
        world = Some(CollisionWorld::new(
            &robot,
            SceneConfig::default(),
            &cloud,
            &HOME,
            &home_tcp,
            &goal_tcp,
        ));
    });
    let world = world.expect("built");
    let mut hit = None;
    let path_ms = med(|| hit = world.segment_hit(&HOME, &goal_q, 0.02));
    println!("bridge world  {world_ms:8.2} ms  ({} obstacle points)", world.obstacle_count());
    println!(
        "bridge path   {path_ms:8.2} ms  ({})",
        hit.map_or("free".to_string(), |(t, h)| format!("hit at {t:.2}: {h}"))
    );
}
