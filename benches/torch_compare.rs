//! `PDFACTOR_TORCH_PYTHON=/path/to/python cargo bench --bench torch_compare [-- PRESET [REPS]]`
//!
//! Same weights (dense random, saved to a temporary safetensors file), same inputs (20k
//! unorganized points, 16 language tokens): times the encoder part `Model::transform` (blocks +
//! final norm + field projection) in Rust and in PyTorch eager (`benches/reference/
//! torch_forward.py`, `torch.set_num_threads(2)`), alternating runs so that both see the same
//! machine load, and prints both medians, the speed-up, the sgemm GFLOP/s of this run (1024³:
//! faer's, the `gemm` crate's and PyTorch's `torch.mm`) and the encoder's share of the best of
//! them, what a 1.5× speed-up over PyTorch would need of that sgemm, and the max abs difference
//! of the field.

use std::collections::HashMap;
use std::path::Path;
use std::process::Command;
use std::time::Instant;

use pdfactor::core::model::inspect::{sgemm_gflops, FlopCounts};
use pdfactor::core::model::{EncoderInput, EncoderWorkspace, Field, Model, ModelConfig};
use safetensors::tensor::{Dtype, SafeTensors, TensorView};

/// The `gemm` crate's sgemm on n×n matrices, row major, all of rayon's threads: GFLOP/s.
fn gemm_crate_gflops(n: usize) -> f64 {
    let a: Vec<f32> = (0..n * n).map(|i| ((i * 7) % 13) as f32 * 0.1).collect();
    let b: Vec<f32> = (0..n * n).map(|i| ((i * 3) % 11) as f32 * 0.1).collect();
    let mut c = vec![0.0f32; n * n];
    let s = n as isize;
    let mut times = Vec::new();
    for _ in 0..16 {
        let t0 = Instant::now();
        // SAFETY: a, b and c hold n×n elements each, addressed row major (column stride 1,
        // row stride n), and c does not alias a or b.
        unsafe {
            gemm::gemm(
                n,
                n,
                n,
                c.as_mut_ptr(),
                1,
                s,
                false,
                a.as_ptr(),
                1,
                s,
                b.as_ptr(),
                1,
                s,
                0.0f32,
                1.0f32,
                false,
                false,
                false,
                gemm::Parallelism::Rayon(0),
            );
        }
        times.push(t0.elapsed().as_secs_f64());
    }
    std::hint::black_box(&c);
    times.sort_by(|a, b| a.total_cmp(b));
    2.0 * (n as f64).powi(3) / times[times.len() / 2] / 1e9
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).filter(|a| a != "--bench").collect();
    let name = args.first().cloned().unwrap_or_else(|| "tiny".into());
    let reps: usize = args.get(1).and_then(|v| v.parse().ok()).unwrap_or(10);
    let Ok(py) = std::env::var("PDFACTOR_TORCH_PYTHON") else {
        eprintln!("set PDFACTOR_TORCH_PYTHON to a python with torch");
        return;
    };
    let cfg = ModelConfig::by_name(&name).expect("preset");
    let model = Model::random_dense(cfg.clone(), 0).expect("model");
    // $PDFACTOR_BENCH_DIR keeps the weights/inputs/outputs for a look afterwards.
    let tmp = tempfile::tempdir().expect("tempdir");
    let dir_path = std::env::var("PDFACTOR_BENCH_DIR")
        .map(std::path::PathBuf::from)
        .unwrap_or_else(|_| tmp.path().to_path_buf());
    let wpath = dir_path.join("w.safetensors");
    model.save(&wpath).expect("save");
    let n = 20_000;
    let tokens = 16;
    let xyz: Vec<[f32; 3]> = (0..n)
        .map(|i| {
            let f = |m: usize| ((i * m) % n) as f32 / n as f32 * 2.0 - 1.0;
            [f(1), f(7919), f(104729)]
        })
        .collect();
    let rgb: Vec<[u8; 3]> = (0..n).map(|i| [(i % 256) as u8, (i / 256 % 256) as u8, 90]).collect();
    let lang: Vec<f32> =
        (0..tokens * cfg.lang_dim).map(|i| ((i * 31) % 200) as f32 / 100.0 - 1.0).collect();
    let proprio = [0.1f32, -0.2, 0.3, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 1.0];
    let input = EncoderInput {
        xyz_norm: &xyz,
        rgb: &rgb,
        grid: None,
        lang: &lang,
        n_lang: tokens,
        proprio,
    };
    let mut ws = EncoderWorkspace::new(&cfg);
    let mut field = Field::new(&cfg);
    model.encode(&input, &mut ws, &mut field).expect("encode");

    let ipath = dir_path.join("in.safetensors");
    let tensors: Vec<(&str, Vec<usize>, Vec<f32>)> = vec![
        ("xyz_norm", vec![n, 3], xyz.iter().flatten().copied().collect()),
        ("rgb", vec![n, 3], rgb.iter().flatten().map(|&v| v as f32).collect()),
        ("lang", vec![tokens, cfg.lang_dim], lang.clone()),
        ("proprio", vec![10], proprio.to_vec()),
    ];
    let bytes: Vec<Vec<u8>> =
        tensors.iter().map(|(_, _, d)| d.iter().flat_map(|v| v.to_le_bytes()).collect()).collect();
    let views: Vec<(String, TensorView<'_>)> = tensors
        .iter()
        .zip(&bytes)
        .map(|((k, s, _), b)| {
            (k.to_string(), TensorView::new(Dtype::F32, s.clone(), b).expect("view"))
        })
        .collect();
    std::fs::write(&ipath, safetensors::serialize(views, Some(HashMap::new())).expect("serialize"))
        .expect("write");

    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("benches/reference/torch_forward.py");
    let opath = dir_path.join("out.safetensors");
    let mut rust = Vec::new();
    let mut torch = Vec::new();
    let mut torch_sgemm = Vec::new();
    // Alternate: a torch run of `reps` reps, then `reps` Rust reps, three rounds.
    for _ in 0..3 {
        let out = Command::new(&py)
            .arg(&script)
            .arg(&wpath)
            .arg(&ipath)
            .arg(&opath)
            .args(["--time", &reps.to_string()])
            .output()
            .expect("run python");
        if !out.status.success() {
            eprintln!("torch failed: {}", String::from_utf8_lossy(&out.stderr));
            return;
        }
        let text = String::from_utf8_lossy(&out.stdout);
        if let Some(v) = text.lines().find_map(|l| l.strip_prefix("torch_encoder_ms: ")) {
            torch.push(v.trim().parse::<f64>().unwrap_or(f64::NAN));
        }
        if let Some(v) = text.lines().find_map(|l| l.strip_prefix("torch_sgemm_gflops: ")) {
            torch_sgemm.push(v.trim().parse::<f64>().unwrap_or(f64::NAN));
        }
        model.transform(&mut ws, &mut field);
        for _ in 0..reps {
            let t = Instant::now();
            model.transform(&mut ws, &mut field);
            rust.push(t.elapsed().as_secs_f64() * 1e3);
        }
    }
    let out_bytes = std::fs::read(&opath).expect("read outputs");
    let st = SafeTensors::deserialize(&out_bytes).expect("outputs");
    let mut diff = 0f32;
    let mut maxv = 0f32;
    for (k, name) in ["field_hw", "field_dh", "field_wd"].iter().enumerate() {
        let t = st.tensor(name).expect("field");
        for (a, b) in field.planes[k].iter().zip(t.data().chunks_exact(4)) {
            diff = diff.max((a - f32::from_le_bytes([b[0], b[1], b[2], b[3]])).abs());
            maxv = maxv.max(a.abs());
        }
    }
    rust.sort_by(|a, b| a.total_cmp(b));
    torch.sort_by(|a, b| a.total_cmp(b));
    let r = rust[rust.len() / 2];
    let t = torch[torch.len() / 2];
    let flops = FlopCounts::new(&cfg, tokens, 0, false).transformer as f64;
    let sg = sgemm_gflops(1024);
    let sg_gemm = gemm_crate_gflops(1024);
    torch_sgemm.sort_by(|a, b| a.total_cmp(b));
    let sg_torch = torch_sgemm.get(torch_sgemm.len() / 2).copied().unwrap_or(f64::NAN);
    let best = sg.max(sg_gemm).max(sg_torch);
    let gf = flops / (r * 1e-3) / 1e9;
    let torch_gf = flops / (t * 1e-3) / 1e9;
    println!("preset: {name} ({} plane + {tokens} language tokens)", cfg.num_plane_tokens());
    println!("rust_encoder_ms: {r:.3}");
    println!("torch_encoder_ms: {t:.3}");
    println!("speedup_vs_torch: {:.2}", t / r);
    println!("encoder_gflops: {gf:.1} (torch {torch_gf:.1})");
    println!("sgemm_gflops: faer {sg:.1}, gemm crate {sg_gemm:.1}, torch.mm {sg_torch:.1}");
    println!("encoder_over_best_sgemm: {:.2} (torch {:.2})", gf / best, torch_gf / best);
    println!("speedup_1.5x_needs: {:.2} of the best sgemm", 1.5 * torch_gf / best);
    println!("field_max_abs_diff: {diff:.2e} (max |field| {maxv:.2e}; dense random weights grow the residual stream)");
}
