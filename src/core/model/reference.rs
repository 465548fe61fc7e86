//! Cross-check of the Rust forward against the independent numpy implementation in
//! `benches/reference/numpy_forward.py` (written from the documented contract), on the same
//! safetensors weights and inputs. Needs a Python with numpy: `$PDFACTOR_PYTHON`, else
//! `.venv/bin/python`, else `python3`; the test is skipped (with a message) when none has numpy.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::process::Command;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use safetensors::tensor::{Dtype, SafeTensors, TensorView};

use crate::core::cloud::Grid;
use crate::core::model::{
    DenoiserWorkspace, EncoderInput, EncoderWorkspace, Field, Model, ModelConfig,
};
use crate::core::pose::ACTION_DIM;

/// First of `$env_var`, `.venv/bin/python`, `python3` (when `fallback`) that can import `module`.
fn python_with(module: &str, env_var: &str, fallback: bool) -> Option<PathBuf> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut candidates: Vec<PathBuf> = Vec::new();
    if let Ok(p) = std::env::var(env_var) {
        candidates.push(p.into());
    }
    candidates.push(root.join(".venv/bin/python"));
    if fallback {
        candidates.push("python3".into());
    }
    candidates.into_iter().find(|py| {
        Command::new(py)
            .args(["-c", &format!("import {module}")])
            .output()
            .map(|o| o.status.success())
            .unwrap_or(false)
    })
}

fn write_st(path: &Path, tensors: &[(&str, Vec<usize>, Vec<f32>)], meta: HashMap<String, String>) {
    let bytes: Vec<Vec<u8>> =
        tensors.iter().map(|(_, _, d)| d.iter().flat_map(|v| v.to_le_bytes()).collect()).collect();
    let views: Vec<(String, TensorView<'_>)> = tensors
        .iter()
        .zip(&bytes)
        .map(|((n, s, _), b)| (n.to_string(), TensorView::new(Dtype::F32, s.clone(), b).unwrap()))
        .collect();
    std::fs::write(path, safetensors::serialize(views, Some(meta)).unwrap()).unwrap();
}

fn read_f32(st: &SafeTensors<'_>, name: &str) -> Vec<f32> {
    let t = st.tensor(name).unwrap();
    t.data().chunks_exact(4).map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])).collect()
}

fn max_abs_diff(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len());
    a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, f32::max)
}

fn check(organized: bool, python: &Path, script: &str) {
    let mut cfg = ModelConfig::micro();
    cfg.name = "reference".into();
    cfg.depth = 2;
    cfg.width = 48; // head dim 12: r = 4 per axis
    cfg.plane_res = [16, 8, 12];
    cfg.point_dim = 8;
    cfg.field_upsample = 2;
    cfg.field_dim = 16;
    cfg.denoiser_width = 40;
    cfg.denoiser_blocks = 2;
    cfg.time_freq_dim = 32;
    cfg.lang_dim = 24;
    cfg.max_lang_tokens = 6;
    cfg.rope_theta = 100.0;
    let model = Model::random_dense(cfg.clone(), 21).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let wpath = dir.path().join("w.safetensors");
    model.save(&wpath).unwrap();

    let mut rng = ChaCha8Rng::seed_from_u64(if organized { 1 } else { 2 });
    let (gh, gw) = (9, 13);
    let pixels: Vec<u32> = (0..(gh * gw) as u32).filter(|_| rng.random_bool(0.6)).collect();
    let n = pixels.len();
    let xyz: Vec<[f32; 3]> = (0..n)
        .map(|_| {
            [rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0)]
        })
        .collect();
    let rgb: Vec<[u8; 3]> = (0..n).map(|_| [rng.random(), rng.random(), rng.random()]).collect();
    let n_lang = 8; // more than max_lang_tokens: truncated to 6
    let lang: Vec<f32> = (0..n_lang * cfg.lang_dim).map(|_| rng.random_range(-1.0..1.0)).collect();
    let proprio: [f32; 10] = std::array::from_fn(|_| rng.random_range(-1.0..1.0));
    let k = 5;
    let mut x_t: Vec<f32> = (0..k * ACTION_DIM).map(|_| rng.random_range(-1.2..1.2)).collect();
    x_t[0] = 1.7; // outside the box: border padding
    let t = 37usize;

    let grid = Grid::single(gh, gw, pixels.clone());
    let input = EncoderInput {
        xyz_norm: &xyz,
        rgb: &rgb,
        grid: organized.then_some(&grid),
        lang: &lang,
        n_lang,
        proprio,
    };
    let mut ws = EncoderWorkspace::new(&cfg);
    let mut field = Field::new(&cfg);
    model.encode(&input, &mut ws, &mut field).unwrap();
    let mut dws = DenoiserWorkspace::new(&cfg, k);
    let mut eps = vec![0.0; k * ACTION_DIM];
    model.denoise_eps(&field, &x_t, k, t, &mut dws, &mut eps);
    let mut open = vec![0.0; k];
    let mut coll = vec![0.0; k];
    model.head_logits(&field, &x_t, ACTION_DIM, k, &mut dws, &mut open, &mut coll);

    let ipath = dir.path().join("in.safetensors");
    let mut tensors = vec![
        ("xyz_norm", vec![n, 3], xyz.iter().flatten().copied().collect::<Vec<f32>>()),
        ("rgb", vec![n, 3], rgb.iter().flatten().map(|&v| v as f32).collect()),
        ("lang", vec![n_lang, cfg.lang_dim], lang.clone()),
        ("proprio", vec![10], proprio.to_vec()),
        ("x_t", vec![k, ACTION_DIM], x_t.clone()),
    ];
    if organized {
        tensors.push(("pixel", vec![n], pixels.iter().map(|&p| p as f32).collect()));
    }
    let meta = HashMap::from([
        ("grid_h".to_string(), gh.to_string()),
        ("grid_w".to_string(), gw.to_string()),
        ("t".to_string(), t.to_string()),
    ]);
    write_st(&ipath, &tensors, meta);
    let opath = dir.path().join("out.safetensors");
    let script_path = Path::new(env!("CARGO_MANIFEST_DIR")).join("benches/reference").join(script);
    let out = Command::new(python)
        .arg(&script_path)
        .arg(&wpath)
        .arg(&ipath)
        .arg(&opath)
        .output()
        .unwrap();
    assert!(out.status.success(), "reference failed: {}", String::from_utf8_lossy(&out.stderr));
    let bytes = std::fs::read(&opath).unwrap();
    let st = SafeTensors::deserialize(&bytes).unwrap();
    for (k, name) in ["field_hw", "field_dh", "field_wd"].iter().enumerate() {
        let d = max_abs_diff(&field.planes[k], &read_f32(&st, name));
        assert!(d < 1e-4, "{script} organized={organized} {name}: max abs diff {d}");
    }
    for (name, got) in [("eps", &eps), ("open_logit", &open), ("collision_logit", &coll)] {
        let d = max_abs_diff(got, &read_f32(&st, name));
        eprintln!(
            "{script} organized={organized} {name}: max abs diff {d:.2e} (max |value| {:.2})",
            got.iter().fold(0f32, |a, v| a.max(v.abs()))
        );
        assert!(d < 1e-4, "{script} organized={organized} {name}: max abs diff {d}");
    }
}

#[test]
fn numpy_reference_agrees() {
    let Some(py) = python_with("numpy", "PDFACTOR_PYTHON", true) else {
        eprintln!("SKIPPED numpy_reference_agrees: no python with numpy (set PDFACTOR_PYTHON)");
        return;
    };
    check(true, &py, "numpy_forward.py");
    check(false, &py, "numpy_forward.py");
}

#[test]
fn torch_reference_agrees() {
    let Some(py) = python_with("torch", "PDFACTOR_TORCH_PYTHON", false) else {
        eprintln!(
            "SKIPPED torch_reference_agrees: no python with torch (set PDFACTOR_TORCH_PYTHON)"
        );
        return;
    };
    check(true, &py, "torch_forward.py");
    check(false, &py, "torch_forward.py");
}
