//! `cargo bench --bench ops [-- PRESET]`: time of each kernel of one transformer block at the
//! preset's sizes (16 language tokens), to see where the encoder time goes.

mod common;

use common::med;
use pdfactor::core::model::ModelConfig;
use pdfactor::core::nn::layers::*;

fn main() {
    let name = std::env::args().skip(1).find(|a| a != "--bench").unwrap_or_else(|| "tiny".into());
    let cfg = ModelConfig::by_name(&name).expect("preset");
    let (w, heads) = (cfg.width, cfg.heads);
    let hd = w / heads;
    let l = cfg.num_plane_tokens() + 16;
    let rw = cfg.mlp_ratio * w;
    let lin = |i: usize, o: usize| Linear {
        in_dim: i,
        out_dim: o,
        weight: vec![0.01; i * o],
        bias: Some(vec![0.0; o]),
    };
    let (qkv, proj, fc1, fc2) = (lin(w, 3 * w), lin(w, w), lin(w, rw), lin(rw, w));
    let x = vec![0.1f32; l * w];
    let mut h = vec![0.0f32; l * w];
    let mut q = vec![0.0f32; l * 3 * w];
    let mut hid = vec![0.3f32; l * rw];
    let mut out = vec![0.0f32; l * w];
    let mut scratch = AttentionScratch::new();
    let sh = vec![0.0; w];
    let fl = |m: usize, n: usize, k: usize, ms: f64| 2.0 * (m * n * k) as f64 / ms / 1e6;
    let mut total = 0.0;
    let mut row = |label: &str, ms: f64, gf: Option<f64>| {
        total += ms;
        match gf {
            Some(g) => println!("{label:<12} {ms:8.3} ms  {g:6.1} GFLOP/s"),
            None => println!("{label:<12} {ms:8.3} ms"),
        }
    };
    println!(
        "# {name}: {l} tokens, width {w}, {heads} heads, rayon threads {}",
        rayon::current_num_threads()
    );
    let t = med(|| {
        layer_norm_modulate(
            &x,
            &mut h,
            w,
            Modulation { shift: &sh, scale: &sh, row_stride: 0 },
            1e-6,
        )
    });
    row("ln_mod x2", 2.0 * t, None);
    let t = med(|| qkv.forward(&x, l, &mut q));
    row("qkv", t, Some(fl(l, 3 * w, w, t)));
    for par in [Par::rayon(0), Par::Seq] {
        let t = med(|| {
            attention(
                StridedRows { data: &q, stride: 3 * w },
                StridedRows { data: &q[w..], stride: 3 * w },
                StridedRows { data: &q[2 * w..], stride: 3 * w },
                l,
                l,
                heads,
                hd,
                None,
                &mut out,
                &mut scratch,
                par,
            )
        });
        let g = attention_flops(l, l, heads, hd) as f64 / t / 1e6;
        if matches!(par, Par::Seq) {
            println!("{:<12} {t:8.3} ms  {g:6.1} GFLOP/s (not counted)", "attn seq");
        } else {
            row("attention", t, Some(g));
        }
    }
    let t = med(|| proj.forward(&x, l, &mut out));
    row("proj", t, Some(fl(l, w, w, t)));
    let t = med(|| fc1.forward(&x, l, &mut hid));
    row("fc1", t, Some(fl(l, rw, w, t)));
    let t = med(|| gelu_inplace(&mut hid));
    row("gelu", t, None);
    let t = med(|| fc2.forward(&hid, l, &mut out));
    row("fc2", t, Some(fl(l, w, rw, t)));
    let t = med(|| gated_residual(&mut h, &x, &sh, 0, w));
    row("residual x2", 2.0 * t, None);
    let mut scores = vec![0.5f32; 64 * l];
    let t = med(|| softmax_rows(&mut scores, l));
    println!(
        "{:<12} {:8.3} ms (per 64-row block; x{} blocks/head in attention)",
        "softmax",
        t,
        l.div_ceil(64)
    );
    println!(
        "block total  {total:8.3} ms  x {} layers = {:.1} ms",
        cfg.depth,
        total * cfg.depth as f64
    );
    println!("sgemm 1024^3 {:.1} GFLOP/s", pdfactor::core::model::inspect::sgemm_gflops(1024));
}
