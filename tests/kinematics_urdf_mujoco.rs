//! The simulated cell's URDF (`urdf/ur5e_2f85.urdf`) against MuJoCo's own forward kinematics:
//! the same dump as `tests/kinematics_mujoco.rs` (100 random configurations of the MuJoCo
//! model built by scripts/sim/world.py), compared at the `tool0` and `tcp` frames
//! (≤ 0.1 mm, ≤ 0.01°). Skipped only when `.venv/bin/python` is missing and
//! PDFACTOR_REQUIRE_BINARY is unset.

use std::path::Path;
use std::process::Command;

use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion};
use pdfactor::core::kinematics::urdf::UrdfModel;
use serde_json::Value;

fn pose(v: &Value) -> Isometry3<f64> {
    let p: Vec<f64> = v["p"].as_array().unwrap().iter().map(|x| x.as_f64().unwrap()).collect();
    let q: Vec<f64> = v["q_xyzw"].as_array().unwrap().iter().map(|x| x.as_f64().unwrap()).collect();
    Isometry3::from_parts(
        Translation3::new(p[0], p[1], p[2]),
        UnitQuaternion::from_quaternion(Quaternion::new(q[3], q[0], q[1], q[2])),
    )
}

#[test]
fn sim_urdf_matches_mujoco_for_100_random_configurations() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let py = root.join(".venv/bin/python");
    if !py.exists() {
        let msg = format!("{} missing (run scripts/setup.sh)", py.display());
        if std::env::var_os("PDFACTOR_REQUIRE_BINARY").is_some() {
            panic!("{msg} and PDFACTOR_REQUIRE_BINARY is set");
        }
        eprintln!("SKIPPED sim_urdf_matches_mujoco: {msg}");
        return;
    }
    let model = UrdfModel::from_file(&root.join("urdf/ur5e_2f85.urdf")).expect("sim URDF loads");
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("fk.json");
    let status = Command::new(&py)
        .arg(root.join("tests/sim/test_fk_mujoco.py"))
        .args(["--n", "100", "--seed", "23", "--out"])
        .arg(&out)
        .env("MUJOCO_GL", "egl")
        .status()
        .expect("run the MuJoCo FK dump");
    assert!(status.success(), "MuJoCo FK dump failed: {status}");
    let doc: Value = serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
    assert_eq!(doc["model"], "ur5e");
    let samples = doc["samples"].as_array().unwrap();
    assert_eq!(samples.len(), 100);
    let (mut max_dt, mut max_dr) = (0.0f64, 0.0f64);
    for s in samples {
        let q: Vec<f64> = s["q"].as_array().unwrap().iter().map(|x| x.as_f64().unwrap()).collect();
        let q: [f64; 6] = q.try_into().unwrap();
        let poses = model.link_poses(&q);
        for name in ["tool0", "tcp"] {
            let got = poses[model.link_index(name).unwrap()];
            let want = pose(&s[name]);
            let dt = (got.translation.vector - want.translation.vector).norm();
            let dr = got.rotation.angle_to(&want.rotation).to_degrees();
            assert!(
                dt <= 1e-4 && dr <= 0.01,
                "{name} at q {q:?}: {dt:.2e} m, {dr:.2e} deg\n urdf {got}\n mujoco {want}"
            );
            max_dt = max_dt.max(dt);
            max_dr = max_dr.max(dr);
        }
    }
    eprintln!(
        "sim URDF vs MuJoCo over {} configurations: max {max_dt:.2e} m, {max_dr:.2e} deg",
        samples.len()
    );
}
