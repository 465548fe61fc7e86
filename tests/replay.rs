//! `replay` semantics in bag time on a synthetic bag written with the crate's own MCAP writer:
//! an instruction, joint states at 100 Hz (at rest, a motion, at rest, a 1 s gap), clouds at
//! 2 Hz. The node's rules give a known list of decisions: no cloud from before the
//! instruction, one action per new cloud taken at rest, none while moving or on a cloud taken
//! before the arm settled, none while the joint states are stale — and the cloud that waited for
//! fresh joint states is used once they return. Seeded random weights (config/test.yaml) with
//! the reach/step/collision checks off, so every decision publishes. `policy.stages: 2` replays
//! the same decisions, and the shipped stages refuse to be swapped.
//!
//! Needs the text encoder of the project venv; skipped without it unless
//! PDFACTOR_REQUIRE_TEXT_MODEL is set.

mod common;

use std::path::PathBuf;

use pdfactor::adapters::bag::{Bag, BagWriter};
use pdfactor::core::kinematics::ur::UR_JOINT_NAMES;
use pdfactor::logic::node::params::NodeParams;
use pdfactor::msgs::{
    Header, JointState, KeyframeAction, PointCloud2, PointField, PolicyStatus, StringMsg, Time,
};

const T0: i64 = 1_700_000_000_000_000_000;
const MS: i64 = 1_000_000;

fn params() -> Option<NodeParams> {
    let mut p = common::replay_params()?;
    p.joint_states_timeout_s = 0.5;
    // retry_s 0 (common): one action per new cloud at rest (the rules below); the retry wait
    // is its own test.
    Some(p)
}

fn cloud(t_ms: i64) -> PointCloud2 {
    let mut data = Vec::new();
    for i in 0..20 {
        for j in 0..10 {
            for v in [0.4 + 0.02 * i as f32, -0.2 + 0.04 * j as f32, 0.01f32] {
                data.extend_from_slice(&v.to_le_bytes());
            }
        }
    }
    let f = |name: &str, offset| PointField { name: name.into(), offset, datatype: 7, count: 1 };
    PointCloud2 {
        header: Header { stamp: Time::from_nanos(T0 + t_ms * MS), frame_id: "base_link".into() },
        height: 1,
        width: 200,
        fields: vec![f("x", 0), f("y", 4), f("z", 8)],
        is_bigendian: false,
        point_step: 12,
        row_step: 2400,
        data,
        is_dense: true,
    }
}

/// Moving from 2.0 to 3.0 s (0.5 rad/s on the shoulder pan joint), no messages 4.5–5.5 s.
fn joints(t_ms: i64) -> JointState {
    let moving = (2000..3000).contains(&t_ms);
    let q0 = 0.5 * ((t_ms.clamp(2000, 3000) - 2000) as f64 / 1000.0);
    let home = [q0, -1.57, 1.57, -1.57, -1.57, 0.0];
    JointState {
        header: Header { stamp: Time::from_nanos(T0 + t_ms * MS), frame_id: String::new() },
        name: UR_JOINT_NAMES
            .iter()
            .map(|s| s.to_string())
            .chain(["finger_joint".to_string()])
            .collect(),
        position: home.iter().copied().chain([0.0]).collect(),
        velocity: [if moving { 0.5 } else { 0.0 }, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0].to_vec(),
        effort: vec![],
    }
}

#[test]
fn replay_follows_the_node_rules_in_bag_time() {
    let Some(p) = params() else { return };
    let tmp = tempfile::tempdir().unwrap();
    let bag_dir = tmp.path().join("synthetic");
    let mut w = BagWriter::create(&bag_dir).unwrap();
    let (tc, tj, ti) = (
        w.add_topic::<PointCloud2>(&p.cloud_topics[0]).unwrap(),
        w.add_topic::<JointState>(&p.topic_joint_states).unwrap(),
        w.add_topic::<StringMsg>(&p.topic_instruction).unwrap(),
    );
    for t in (0..6000).step_by(10) {
        if !(4500..5500).contains(&t) {
            w.write(tj, T0 + t * MS, &joints(t)).unwrap();
        }
        if t == 500 {
            w.write(ti, T0 + t * MS, &StringMsg { data: "pick up the red block".into() }).unwrap();
        }
        if t % 500 == 250 {
            // 5 ms after the joint state of the same 10 ms slot.
            w.write(tc, T0 + (t + 5) * MS, &cloud(t + 5)).unwrap();
        }
    }
    w.finish().unwrap();

    let policy = pdfactor::logic::node::build_policy::build_policy(
        &p,
        &PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("config/test.yaml"),
    )
    .unwrap();
    let out = tmp.path().join("out");
    let run = pdfactor::adapters::replay::driver::run(&p, policy, &bag_dir, Some(&out)).unwrap();
    let used: Vec<i64> =
        run.actions.iter().map(|a| (a.action.header.stamp.to_nanos() - T0) / MS).collect();
    let decided: Vec<i64> = run.actions.iter().map(|a| (a.decided_ns - T0) / MS).collect();
    // 255: before the instruction; 2255, 2755: moving; 3255 is taken 255 ms after the motion
    // ended (settled from 3200); 5255 waits for fresh joint states (stale 4490 → 5500).
    assert_eq!(
        used,
        vec![755, 1255, 1755, 3255, 3755, 4255, 4755, 5255, 5755],
        "decided at {decided:?}"
    );
    assert_eq!(decided, vec![755, 1255, 1755, 3255, 3755, 4255, 4755, 5500, 5755]);
    assert_eq!(
        run.actions.iter().map(|a| a.action.keyframe_index).collect::<Vec<_>>(),
        (0..9).collect::<Vec<u32>>()
    );
    assert!(run.rejections.is_empty(), "{:?}", run.rejections);

    let bag = Bag::open(&out).unwrap();
    let msgs = bag.read(None).into_result().unwrap();
    let statuses: Vec<PolicyStatus> = msgs
        .iter()
        .filter(|m| m.topic == p.topic_status)
        .map(|m| m.decode(&bag).unwrap())
        .collect();
    let actions: Vec<KeyframeAction> = msgs
        .iter()
        .filter(|m| m.topic == p.topic_action)
        .map(|m| m.decode(&bag).unwrap())
        .collect();
    assert_eq!(actions.len(), 9);
    assert_eq!(statuses.len() as u64, run.statuses);
    let stale = statuses
        .iter()
        .find(|s| s.reason.contains("joint states are stale"))
        .expect("a stale-joints status");
    let at = (stale.header.stamp.to_nanos() - T0) / MS;
    assert!((4990..5500).contains(&at), "stale reported at {at} ms");
    assert!(statuses.iter().any(|s| s.reason.contains("waiting for the arm to come to rest")));
    assert!(statuses.iter().any(|s| s.reason.contains("after the instruction")));

    let report = pdfactor::adapters::replay::report::evaluate(&run, &p).unwrap();
    assert_eq!(report.actions, 9);
    // Demonstration keyframes from the joint states: the end of the first rest and the last frame.
    assert!(report.demo_keyframes >= 1);
    assert!(
        report.rows[..3].iter().all(|r| r.target_position.is_some()),
        "the first rest's clouds answer the motion"
    );
    assert!(report.table().contains("actions: 9 "));

    // policy.stages 2 (a random second stage): the same decisions. (Training-init random weights
    // answer at the scene box's corners, where the zoomed view is empty and the first stage's
    // answer stands; the second stage's answers are core::model::pdfactor_policy's tests.)
    let mut p3 = p.clone();
    p3.policy_stages = 2;
    let policy = pdfactor::logic::node::build_policy::build_policy(
        &p3,
        &PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("config/test.yaml"),
    )
    .unwrap();
    let info = policy.info().description;
    assert!(info.contains("second stage micro at zoom 4"), "{info}");
    let run2 = pdfactor::adapters::replay::driver::run(&p3, policy, &bag_dir, None).unwrap();
    let decided2: Vec<i64> = run2.actions.iter().map(|a| (a.decided_ns - T0) / MS).collect();
    assert_eq!(decided2, decided);

    // trigger.retry_s = 2: the arm stays still after 755 and 3255, so the next action waits for
    // the motion (2000–3000 ms) or for a cloud stamped 2 s later (5255, used when the joint
    // states return at 5500).
    let mut p2 = p.clone();
    p2.retry_s = 2.0;
    let policy = pdfactor::logic::node::build_policy::build_policy(
        &p2,
        &PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("config/test.yaml"),
    )
    .unwrap();
    let run = pdfactor::adapters::replay::driver::run(&p2, policy, &bag_dir, None).unwrap();
    let used: Vec<i64> =
        run.actions.iter().map(|a| (a.action.header.stamp.to_nanos() - T0) / MS).collect();
    let decided: Vec<i64> = run.actions.iter().map(|a| (a.decided_ns - T0) / MS).collect();
    assert_eq!(used, vec![755, 3255, 5255], "decided at {decided:?}");
    assert_eq!(decided, vec![755, 3255, 5500]);
}

/// The shipped stages cannot be swapped: a second stage as `policy.weights`, or a first stage
/// as `policy.fine_weights`, is refused with the parameter named.
#[test]
fn swapped_stages_are_refused_with_the_parameter_named() {
    let Some(p) = params() else { return };
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    let file = root.join("config/test.yaml");
    let build = |p: &NodeParams| {
        pdfactor::logic::node::build_policy::build_policy(p, &file).err().map(|e| e.to_string())
    };
    let mut fine_first = p.clone();
    fine_first.policy_random_weights = false;
    fine_first.policy_weights = root.join("models/micro_fine.safetensors").display().to_string();
    let e = build(&fine_first).expect("a second stage as the first is refused");
    assert!(e.starts_with("policy.weights:") && e.contains("second stage (zoom 3)"), "{e}");
    let mut first_fine = fine_first.clone();
    first_fine.policy_weights = root.join("models/micro.safetensors").display().to_string();
    first_fine.policy_stages = 2;
    first_fine.policy_fine_weights = first_fine.policy_weights.clone();
    let e = build(&first_fine).expect("a first stage as the second is refused");
    assert!(e.starts_with("policy.fine_weights:") && e.contains("no zoom factor"), "{e}");
    let mut both = first_fine.clone();
    both.policy_fine_weights = fine_first.policy_weights.clone();
    assert_eq!(build(&both), None);
}
