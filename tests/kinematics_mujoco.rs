//! Rust forward kinematics against MuJoCo's own, for the simulated UR5e cell.
//!
//! Runs `tests/sim/test_fk_mujoco.py` with the project venv (100 random configurations:
//! qpos set, `mj_forward`, site/body poses dumped to JSON) and compares the `tool0` and `tcp`
//! sites with `UrKinematics` (≤ 0.1 mm, ≤ 0.01°). Skipped, with the reason printed, only when
//! `.venv/bin/python` is missing and PDFACTOR_REQUIRE_BINARY is unset.

use std::path::Path;
use std::process::Command;

use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion, Vector3};
use pdfactor::core::kinematics::ur::{UrKinematics, UrModel};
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
fn fk_matches_mujoco_for_100_random_configurations() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let py = root.join(".venv/bin/python");
    if !py.exists() {
        let msg = format!("{} missing (run scripts/setup.sh)", py.display());
        if std::env::var_os("PDFACTOR_REQUIRE_BINARY").is_some() {
            panic!("{msg} and PDFACTOR_REQUIRE_BINARY is set");
        }
        eprintln!("SKIPPED fk_matches_mujoco: {msg}");
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("fk.json");
    let status = Command::new(&py)
        .arg(root.join("tests/sim/test_fk_mujoco.py"))
        .args(["--n", "100", "--seed", "7", "--out"])
        .arg(&out)
        .env("MUJOCO_GL", "egl")
        .status()
        .expect("run the MuJoCo FK dump");
    assert!(status.success(), "MuJoCo FK dump failed: {status}");
    let doc: Value = serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
    assert_eq!(doc["model"], "ur5e");
    let tcp_z = doc["tcp_offset_z"].as_f64().unwrap();
    let tcp = UrKinematics::new(UrModel::Ur5e, tcp_z);
    let flange = UrKinematics::new(UrModel::Ur5e, 0.0);
    let samples = doc["samples"].as_array().unwrap();
    assert_eq!(samples.len(), 100);
    let (mut max_dt, mut max_dr) = (0.0f64, 0.0f64);
    let mut spread = 0.0f64;
    for s in samples {
        let q: Vec<f64> = s["q"].as_array().unwrap().iter().map(|x| x.as_f64().unwrap()).collect();
        let q: [f64; 6] = q.try_into().unwrap();
        for (name, k) in [("tool0", &flange), ("tcp", &tcp)] {
            let want = pose(&s[name]);
            let got = k.tcp_in_base_link(&q);
            let dt = (got.translation.vector - want.translation.vector).norm();
            let dr = got.rotation.angle_to(&want.rotation).to_degrees();
            assert!(
                dt <= 1e-4 && dr <= 0.01,
                "{name} at q {q:?}: {dt:.2e} m, {dr:.2e} deg\n rust {got}\n mujoco {want}"
            );
            max_dt = max_dt.max(dt);
            max_dr = max_dr.max(dr);
        }
        // wrist_3_link's origin is d6 behind the flange along the flange z.
        let f = flange.tcp_in_base_link(&q);
        let w3 = f.translation.vector - f.rotation * Vector3::z() * flange.dh.d[5];
        let dw = (w3 - pose(&s["wrist_3_link"]).translation.vector).norm();
        assert!(dw <= 1e-4, "wrist_3_link at q {q:?}: {dw:.2e} m");
        spread = spread
            .max((f.translation.vector - pose(&samples[0]["tool0"]).translation.vector).norm());
    }
    // The samples must actually cover the workspace (a dump that ignored q would fail here).
    assert!(spread > 0.3, "samples barely move the flange: {spread} m");
    eprintln!(
        "FK vs MuJoCo over {} configurations: max {max_dt:.2e} m, {max_dr:.2e} deg",
        samples.len()
    );
}
