//! Clouds in a camera's own frame: the same scene recorded once in base_link and once in an
//! optical frame with the calibration on `/tf_static` (and a mount on `/tf`) gives the same
//! actions through `replay` (the node's core, fed in bag order as live); a calibration 2 cm off
//! gives other actions; without the transforms the node refuses, naming both frames.
//!
//! Needs the text encoder of the project venv; skipped without it unless
//! PDFACTOR_REQUIRE_TEXT_MODEL is set.

mod common;

use std::path::{Path, PathBuf};

use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
use pdfactor::adapters::bag::BagWriter;
use pdfactor::adapters::replay::driver::{run, ReplayRun};
use pdfactor::core::kinematics::ur::UR_JOINT_NAMES;
use pdfactor::logic::node::params::NodeParams;
use pdfactor::msgs::tf::{TfMessage, Transform, TransformStamped};
use pdfactor::msgs::{
    Header, JointState, PointCloud2, PointField, Quaternion, StringMsg, Time, Vector3 as V3,
};

const T0: i64 = 1_700_000_000_000_000_000;
const MS: i64 = 1_000_000;
const OPTICAL: &str = "front_camera_color_optical_frame";

fn params() -> Option<NodeParams> {
    let mut p = common::replay_params()?;
    // The shipped weights: actions that depend on the scene.
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    p.policy_weights = root.join("models/micro.safetensors").display().to_string();
    p.policy_random_weights = false;
    Some(p)
}

/// A table with two blocks, in base_link (m), off any regular grid.
fn scene_in_base() -> Vec<[f64; 3]> {
    let mut pts = Vec::new();
    for i in 0..48 {
        for j in 0..40 {
            let (x, y) = (0.3137 + 0.01473 * i as f64, -0.2911 + 0.01391 * j as f64);
            let block = ((0.52..0.58).contains(&x) && (-0.05..0.01).contains(&y)) as u8 as f64
                + ((0.70..0.74).contains(&x) && (0.12..0.16).contains(&y)) as u8 as f64;
            pts.push([x, y, 0.0031 + 0.0517 * block]);
        }
    }
    pts
}

fn iso(t: [f64; 3], axis: [f64; 3], angle: f64) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(t[0], t[1], t[2]),
        UnitQuaternion::from_axis_angle(&nalgebra::Unit::new_normalize(Vector3::from(axis)), angle),
    )
}

/// The camera: base_link -> front_camera_mount (on /tf) -> front_camera_link -> optical.
fn base_from_mount() -> Isometry3<f64> {
    iso([1.21, 0.07, 0.55], [0.0, 0.0, 1.0], 3.0)
}
fn mount_from_link() -> Isometry3<f64> {
    iso([0.02, 0.0, 0.03], [0.1, 1.0, 0.0], 0.6)
}
fn link_from_optical() -> Isometry3<f64> {
    // REP-103: optical z = link x, optical x = -link y, optical y = -link z.
    Isometry3::from_parts(
        Translation3::identity(),
        UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(0.5, -0.5, 0.5, -0.5)),
    )
}

fn cloud(t_ms: i64, frame: &str, points: &[[f64; 3]]) -> PointCloud2 {
    let mut data = Vec::new();
    for p in points {
        for v in p {
            data.extend_from_slice(&(*v as f32).to_le_bytes());
        }
    }
    let f = |name: &str, offset| PointField { name: name.into(), offset, datatype: 7, count: 1 };
    PointCloud2 {
        header: Header { stamp: Time::from_nanos(T0 + t_ms * MS), frame_id: frame.into() },
        height: 1,
        width: points.len() as u32,
        fields: vec![f("x", 0), f("y", 4), f("z", 8)],
        is_bigendian: false,
        point_step: 12,
        row_step: 12 * points.len() as u32,
        data,
        is_dense: true,
    }
}

fn joints(t_ms: i64) -> JointState {
    JointState {
        header: Header { stamp: Time::from_nanos(T0 + t_ms * MS), frame_id: String::new() },
        name: UR_JOINT_NAMES.iter().map(|s| s.to_string()).collect(),
        position: vec![0.0, -1.57, 1.57, -1.57, -1.57, 0.0],
        velocity: vec![0.0; 6],
        effort: vec![],
    }
}

fn transform(
    t_ms: i64,
    parent: &str,
    child: &str,
    parent_from_child: &Isometry3<f64>,
) -> TransformStamped {
    let (v, q) = (parent_from_child.translation.vector, parent_from_child.rotation);
    TransformStamped {
        header: Header { stamp: Time::from_nanos(T0 + t_ms * MS), frame_id: parent.into() },
        child_frame_id: child.into(),
        transform: Transform {
            translation: V3 { x: v.x, y: v.y, z: v.z },
            rotation: Quaternion { x: q.i, y: q.j, z: q.k, w: q.w },
        },
    }
}

enum Frames {
    /// Clouds in base_link, no transforms.
    Base,
    /// Clouds in the optical frame; the static calibration published is `base_from_mount`
    /// followed by `published_mount_from_link`; none at all when None.
    Optical(Option<Isometry3<f64>>),
    /// Two cameras, each seeing part of the scene: the near half in base_link on the first
    /// topic, the far half in the optical frame (exact calibration) on `LEFT`.
    Two,
}

/// The second camera's topic in the two-camera bags.
const LEFT: &str = "/left/points";

/// The near half of the scene, for the first of two cameras.
fn near(p: &[f64; 3]) -> bool {
    p[0] < 0.55
}

fn write_bag(dir: &Path, p: &NodeParams, frames: Frames) {
    let mut w = BagWriter::create(dir).unwrap();
    let tc = w.add_topic::<PointCloud2>(&p.cloud_topics[0]).unwrap();
    let tc_left = w.add_topic::<PointCloud2>(LEFT).unwrap();
    let tj = w.add_topic::<JointState>(&p.topic_joint_states).unwrap();
    let ti = w.add_topic::<StringMsg>(&p.topic_instruction).unwrap();
    let tf = w.add_topic::<TfMessage>("/tf").unwrap();
    let tf_static = w.add_topic::<TfMessage>("/tf_static").unwrap();
    let base_from_optical = base_from_mount() * mount_from_link() * link_from_optical();
    let in_base = scene_in_base();
    let in_optical: Vec<[f64; 3]> = in_base
        .iter()
        .map(|p| {
            let q = base_from_optical.inverse() * Point3::new(p[0], p[1], p[2]);
            [q.x, q.y, q.z]
        })
        .collect();
    let exact = mount_from_link();
    let published = match &frames {
        Frames::Optical(Some(m)) => Some(m),
        Frames::Two => Some(&exact),
        _ => None,
    };
    if let Some(mount_from_link) = published {
        let msg = TfMessage {
            transforms: vec![
                transform(0, "front_camera_mount", "front_camera_link", mount_from_link),
                transform(0, "front_camera_link", OPTICAL, &link_from_optical()),
            ],
        };
        w.write(tf_static, T0, &msg).unwrap();
    }
    for t in (0..3000).step_by(10) {
        w.write(tj, T0 + t * MS, &joints(t)).unwrap();
        if t % 100 == 0 && published.is_some() {
            let msg = TfMessage {
                transforms: vec![transform(
                    t,
                    "base_link",
                    "front_camera_mount",
                    &base_from_mount(),
                )],
            };
            w.write(tf, T0 + t * MS, &msg).unwrap();
        }
        if t == 300 {
            w.write(ti, T0 + t * MS, &StringMsg { data: "pick up the red block".into() }).unwrap();
        }
        if t % 500 == 250 {
            // Stamped 5 ms after the TF sample before it, so the mount is interpolated.
            let c = match frames {
                Frames::Base => cloud(t + 5, "base_link", &in_base),
                Frames::Optical(_) => cloud(t + 5, OPTICAL, &in_optical),
                Frames::Two => {
                    let (near_base, far_optical): (Vec<[f64; 3]>, Vec<[f64; 3]>) = (
                        in_base.iter().copied().filter(near).collect(),
                        in_base
                            .iter()
                            .zip(&in_optical)
                            .filter(|(b, _)| !near(b))
                            .map(|x| *x.1)
                            .collect(),
                    );
                    // The second camera's cloud comes 7 ms later, as unsynchronised cameras do.
                    w.write(tc_left, T0 + (t + 12) * MS, &cloud(t + 12, OPTICAL, &far_optical))
                        .unwrap();
                    cloud(t + 5, "base_link", &near_base)
                }
            };
            w.write(tc, T0 + (t + 5) * MS, &c).unwrap();
        }
    }
    w.finish().unwrap();
}

fn replay(p: &NodeParams, bag: &Path) -> ReplayRun {
    let config = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("config/test.yaml");
    let policy = pdfactor::logic::node::build_policy::build_policy(p, &config).unwrap();
    run(p, policy, bag, None).unwrap()
}

fn positions(r: &ReplayRun) -> Vec<[f64; 3]> {
    r.actions
        .iter()
        .map(|a| {
            let q = &a.action.pose.position;
            [q.x, q.y, q.z]
        })
        .collect()
}

fn max_distance_m(a: &[[f64; 3]], b: &[[f64; 3]]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| {
            ((x[0] - y[0]).powi(2) + (x[1] - y[1]).powi(2) + (x[2] - y[2]).powi(2)).sqrt()
        })
        .fold(0.0, f64::max)
}

#[test]
fn an_optical_frame_cloud_with_its_transforms_gives_the_base_link_actions() {
    let Some(p) = params() else { return };
    let tmp = tempfile::tempdir().unwrap();
    let bag = |name: &str, frames| {
        let dir = tmp.path().join(name);
        write_bag(&dir, &p, frames);
        dir
    };
    let base = replay(&p, &bag("base", Frames::Base));
    let optical = replay(&p, &bag("optical", Frames::Optical(Some(mount_from_link()))));
    assert!(
        base.rejections.is_empty() && optical.rejections.is_empty(),
        "{:?}",
        optical.rejections
    );
    assert_eq!(base.actions.len(), 5, "clouds at 755 .. 2755 ms after the instruction");
    assert_eq!(optical.actions.len(), base.actions.len());
    let (a, b) = (positions(&base), positions(&optical));
    let d = max_distance_m(&a, &b);
    assert!(d < 1e-4, "base_link vs optical + TF: {d} m apart ({a:?} vs {b:?})");
    for (x, y) in base.actions.iter().zip(&optical.actions) {
        let (qa, qb) = (&x.action.pose.orientation, &y.action.pose.orientation);
        let dot = qa.x * qb.x + qa.y * qb.y + qa.z * qb.z + qa.w * qb.w;
        assert!(dot.abs() > 1.0 - 1e-6, "orientation differs: {qa:?} vs {qb:?}");
        assert_eq!(x.action.header.frame_id, "base_link");
    }

    // The calibration 2 cm off: another cloud in base_link, other actions.
    let off =
        iso([0.02, 0.0, 0.03], [0.1, 1.0, 0.0], 0.6) * iso([0.0, 0.02, 0.0], [1.0, 0.0, 0.0], 0.0);
    let miscalibrated = replay(&p, &bag("off", Frames::Optical(Some(off))));
    let d_off = max_distance_m(&a, &positions(&miscalibrated));
    println!("base_link vs optical + TF: {d:.2e} m; calibration 2 cm off: {d_off:.4} m");
    assert!(d_off > 3e-4, "a 2 cm calibration error changed the actions by only {d_off} m");

    // No transforms: every cloud refused, naming both frames; no action.
    let none = replay(&p, &bag("no_tf", Frames::Optical(None)));
    assert!(none.actions.is_empty());
    let (_, reason) = none.rejections.first().expect("a rejection");
    assert!(
        reason.contains(&format!("from '{OPTICAL}' to 'base_link'"))
            && reason.contains("never been published"),
        "{reason}"
    );
}

#[test]
fn two_cameras_each_seeing_part_of_the_scene_give_the_one_camera_actions() {
    let Some(p) = params() else { return };
    let tmp = tempfile::tempdir().unwrap();
    let one_dir = tmp.path().join("one");
    write_bag(&one_dir, &p, Frames::Base);
    let one = replay(&p, &one_dir);
    let two_dir = tmp.path().join("two");
    write_bag(&two_dir, &p, Frames::Two);
    let mut p2 = p.clone();
    p2.cloud_topics.push(LEFT.into());
    let two = replay(&p2, &two_dir);
    assert!(two.rejections.is_empty(), "{:?}", two.rejections);
    assert_eq!(two.actions.len(), one.actions.len());
    // The fused cloud holds the same points (in another order): the same actions.
    let d = max_distance_m(&positions(&one), &positions(&two));
    println!("one camera vs two cameras fused: {d:.2e} m");
    assert!(d < 1e-4, "one camera vs two cameras fused: {d} m apart");
    // The action is stamped with the older of the two clouds.
    let first = &two.actions[0].action.header.stamp;
    assert_eq!(first.to_nanos(), T0 + 755 * MS);
    // Only the first camera's half of the scene: other actions.
    let half = replay(&p, &two_dir);
    let d_half = max_distance_m(&positions(&one), &positions(&half));
    assert!(d_half > 3e-4, "half the scene gave the same actions ({d_half} m)");
}
