//! `extract` end to end: two sim episodes recorded at test time (press_button, pick_place_bowl)
//! → keyframes matched against the expert's `/expert/keyframe` → shards that load with the
//! `safetensors` crate with consistent shapes and the expert's gripper/collision labels.
//!
//! Needs the project `.venv` (mujoco, rosbags, the MiniLM package). Skipped with a printed reason
//! without it, unless `PDFACTOR_REQUIRE_BINARY` is set.

use std::path::{Path, PathBuf};
use std::process::Command;

use pdfactor::adapters::bag::Bag;
use pdfactor::adapters::extract::{extract, ExtractOptions, EXPERT_TOPIC};
use pdfactor::core::text::{default_minilm_dir, LanguageEncoder, MiniLmEncoder};
use pdfactor::logic::node::params::NodeParams;
use pdfactor::msgs::KeyframeAction;
use safetensors::{Dtype, SafeTensors};

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn python() -> Option<PathBuf> {
    let py = root().join(".venv/bin/python");
    let required = std::env::var_os("PDFACTOR_REQUIRE_BINARY").is_some_and(|v| !v.is_empty());
    if py.exists() && default_minilm_dir().is_some() {
        return Some(py);
    }
    if required {
        panic!(
            "PDFACTOR_REQUIRE_BINARY is set but {} or the MiniLM package is missing",
            py.display()
        );
    }
    eprintln!(
        "SKIPPED: no {} with mujoco/rosbags/MiniLM; set PDFACTOR_REQUIRE_BINARY to fail instead",
        py.display()
    );
    None
}

fn record(py: &Path, task: &str, out: &Path) {
    let o = Command::new(py)
        .args([
            "scripts/record_demos.py",
            "--task",
            task,
            "--episodes",
            "1",
            "--out",
            out.to_str().unwrap(),
        ])
        .current_dir(root())
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
}

fn f32s(st: &SafeTensors<'_>, name: &str, dtype: Dtype) -> (Vec<usize>, Vec<f32>) {
    let t = st.tensor(name).unwrap_or_else(|e| panic!("{name}: {e}"));
    assert_eq!(t.dtype(), dtype, "{name}");
    let v = match dtype {
        Dtype::F32 => {
            t.data().chunks_exact(4).map(|c| f32::from_le_bytes(c.try_into().unwrap())).collect()
        }
        Dtype::I32 => t
            .data()
            .chunks_exact(4)
            .map(|c| i32::from_le_bytes(c.try_into().unwrap()) as f32)
            .collect(),
        Dtype::I64 => t
            .data()
            .chunks_exact(8)
            .map(|c| i64::from_le_bytes(c.try_into().unwrap()) as f32)
            .collect(),
        Dtype::U8 => t.data().iter().map(|&b| b as f32).collect(),
        _ => unreachable!(),
    };
    (t.shape().to_vec(), v)
}

#[test]
fn extract_two_sim_episodes() {
    let Some(py) = python() else { return };
    let dir = tempfile::tempdir().unwrap();
    let bags = dir.path().join("bags");
    record(&py, "press_button", &bags);
    record(&py, "pick_place_bowl", &bags);
    // A non-bag file and a broken bag beside them are reported, not fatal.
    std::fs::write(bags.join("notes.txt"), "not a bag").unwrap();
    std::fs::create_dir(bags.join("zz_broken")).unwrap();
    std::fs::write(bags.join("zz_broken/zz_broken.mcap"), b"\x89MCAP0\r\n\x01\x05").unwrap();

    let params = NodeParams::load(&root().join("config/sim.yaml"), "pdfactor").unwrap();
    let mut enc = MiniLmEncoder::load(&default_minilm_dir().unwrap()).unwrap();
    let mut opts = ExtractOptions::from_params(&params);
    opts.samples_per_shard = 4; // several shards, one partial
    opts.plot_dir = Some(dir.path().join("plots"));
    let out = dir.path().join("ds");
    let report = extract(&bags, &params, &out, &opts, &mut enc).unwrap();
    eprint!("{}", report.table());

    assert_eq!(report.episodes.len(), 3);
    let broken = &report.episodes[2];
    assert!(broken.error.as_deref().is_some_and(|e| e.contains("zz_broken")), "{broken:?}");
    let rate = report.match_rate.unwrap();
    assert!(rate >= 0.95, "match rate {rate}");
    assert_eq!(report.expert_keyframes, 2 + 5);

    // Expert labels per episode, in order.
    let mut expert_flags = Vec::new();
    for name in ["pick_place_bowl_0", "press_button_0"] {
        let bag = Bag::open(bags.join(name)).unwrap();
        let msgs = bag.read(Some(&[EXPERT_TOPIC])).into_result().unwrap();
        expert_flags.push(
            msgs.iter()
                .map(|m| m.decode::<KeyframeAction>(&bag).unwrap())
                .map(|k| (k.gripper_open, k.collision_avoidance))
                .collect::<Vec<_>>(),
        );
    }
    for (e, flags) in report.episodes.iter().zip(&expert_flags) {
        assert!(e.error.is_none(), "{e:?}");
        assert_eq!(e.samples, flags.len(), "{}: one sample per expert keyframe", e.bag);
        assert!(
            e.matched_position_error_m.unwrap() < 0.01,
            "{}: TCP {:?} m from the expert's poses",
            e.bag,
            e.matched_position_error_m
        );
    }

    // --plot: one PNG per readable episode (named for its bag), none for the broken one.
    for e in &report.episodes[..2] {
        let png = PathBuf::from(e.plot.as_deref().unwrap_or_else(|| panic!("{}: no plot", e.bag)));
        assert_eq!(png, dir.path().join("plots").join(format!("{}.png", e.bag)));
        let bytes = std::fs::read(&png).unwrap();
        assert!(
            bytes.starts_with(b"\x89PNG\r\n\x1a\n") && bytes.len() > 2000,
            "{}: {} bytes",
            png.display(),
            bytes.len()
        );
    }
    assert!(broken.plot.is_none());

    let manifest: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("manifest.json")).unwrap()).unwrap();
    assert_eq!(manifest["samples"].as_u64(), Some(report.samples as u64));
    assert_eq!(manifest["bounds"]["min"][0].as_f64().map(|x| (x * 100.0).round()), Some(20.0));
    let lang_dim = enc.dim();
    let (mut all_gripper, mut all_collision, mut total) = (Vec::new(), Vec::new(), 0);
    for shard in manifest["shards"].as_array().unwrap() {
        let bytes = std::fs::read(out.join(shard["file"].as_str().unwrap())).unwrap();
        let st = SafeTensors::deserialize(&bytes).unwrap();
        let s = shard["samples"].as_u64().unwrap() as usize;
        total += s;
        let (xs, xyz) = f32s(&st, "xyz", Dtype::F32);
        let (_, off) = f32s(&st, "cloud_offsets", Dtype::I64);
        assert_eq!(off.len(), s + 1);
        assert_eq!(off[s] as usize, xs[0]);
        assert!(
            off.windows(2).all(|w| w[1] - w[0] > 1000.0),
            "every observation keeps a real cloud: {off:?}"
        );
        assert_eq!(f32s(&st, "rgb", Dtype::U8).0, vec![xs[0], 3]);
        let (_, pix) = f32s(&st, "pixel", Dtype::I32);
        let (_, hw) = f32s(&st, "grid_hw", Dtype::I32);
        assert_eq!(hw.len(), 2 * s);
        assert!(pix.iter().all(|&p| p >= 0.0 && p < hw[0] * hw[1]));
        // Cropped to the scene bounds.
        for p in xyz.chunks_exact(3) {
            assert!(
                p[0] >= 0.2 - 1e-6
                    && p[0] <= 1.0 + 1e-6
                    && p[2] >= -0.05 - 1e-6
                    && p[2] <= 0.6 + 1e-6,
                "{p:?}"
            );
        }
        let (ls, _) = f32s(&st, "lang", Dtype::F32);
        let (_, loff) = f32s(&st, "lang_offsets", Dtype::I64);
        assert_eq!(ls[1], lang_dim);
        assert_eq!(loff[s] as usize, ls[0]);
        assert!(loff.windows(2).all(|w| w[1] - w[0] >= 3.0));
        let (ps, proprio) = f32s(&st, "proprio", Dtype::F32);
        assert_eq!(ps, vec![s, 10]);
        let (as_, act) = f32s(&st, "target_action", Dtype::F32);
        assert_eq!(as_, vec![s, 9]);
        for (a, p) in act.chunks_exact(9).zip(proprio.chunks_exact(10)) {
            assert!(a[..3].iter().all(|x| x.abs() <= 1.0), "{a:?}");
            let c1 = (a[3] * a[3] + a[4] * a[4] + a[5] * a[5]).sqrt();
            assert!((c1 - 1.0).abs() < 1e-4, "rot6d column not unit: {a:?}");
            assert!(p[9] >= 0.0 && p[9] <= 1.0);
        }
        assert_eq!(f32s(&st, "target_position", Dtype::F32).0, vec![s, 3]);
        all_gripper.extend(f32s(&st, "target_gripper_open", Dtype::F32).1);
        all_collision.extend(f32s(&st, "target_collision", Dtype::F32).1);
        assert_eq!(f32s(&st, "episode", Dtype::I32).0, vec![s]);
        assert_eq!(f32s(&st, "keyframe", Dtype::I32).0, vec![s]);
        assert_eq!(f32s(&st, "cloud_stamp_ns", Dtype::I64).0, vec![s]);
    }
    assert_eq!(total, report.samples);
    assert_eq!(report.shards.len(), total.div_ceil(4));
    // Targets carry the expert's gripper state (measured) and collision flag, keyframe by keyframe.
    let want: Vec<(f32, f32)> =
        expert_flags.iter().flatten().map(|&(g, c)| (g as u8 as f32, c as u8 as f32)).collect();
    let got: Vec<(f32, f32)> = all_gripper.into_iter().zip(all_collision).collect();
    assert_eq!(got, want);
}
