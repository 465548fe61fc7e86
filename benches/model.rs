//! Criterion benchmarks of the network (dense random weights; timings do not depend on the
//! values). Throughput is given in "elements" = FLOPs, so criterion's `Gelem/s` reads as
//! GFLOP/s. The faer sgemm of the same machine is measured in the same run (`sgemm/1024`),
//! so the ratio to the machine's limit is visible.
//!
//! `cargo bench --bench model` (all), or e.g. `cargo bench --bench model -- encoder/tiny`.
//! Presets: micro and tiny by default; set `PDFACTOR_BENCH_PRESETS=micro,tiny,small,base`.

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use faer::linalg::matmul::matmul;
use faer::{Accum, Mat, Par};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use pdfactor::core::diffusion::{DdimSampler, SamplerConfig, SamplerWorkspace};
use pdfactor::core::model::inspect::FlopCounts;
use pdfactor::core::model::pdfactor_policy::FieldEps;
use pdfactor::core::model::{
    DenoiserWorkspace, EncoderInput, EncoderWorkspace, Field, Model, ModelConfig,
};
use pdfactor::core::pose::ACTION_DIM;

const TOKENS: usize = 16;

fn presets() -> Vec<ModelConfig> {
    let names = std::env::var("PDFACTOR_BENCH_PRESETS").unwrap_or_else(|_| "micro,tiny".into());
    names.split(',').filter_map(|n| ModelConfig::by_name(n.trim())).collect()
}

fn encoded(cfg: &ModelConfig) -> (Model, EncoderWorkspace, Field) {
    let model = Model::random_dense(cfg.clone(), 0).expect("model");
    let n = 20_000;
    let xyz: Vec<[f32; 3]> = (0..n)
        .map(|i| {
            let f = i as f32 / n as f32;
            [
                f * 2.0 - 1.0,
                ((i * 7919) % n) as f32 / n as f32 * 2.0 - 1.0,
                ((i * 104729) % n) as f32 / n as f32 * 2.0 - 1.0,
            ]
        })
        .collect();
    let rgb = vec![[120u8, 60, 200]; n];
    let lang: Vec<f32> =
        (0..TOKENS * cfg.lang_dim).map(|i| ((i * 31) % 200) as f32 / 100.0 - 1.0).collect();
    let input = EncoderInput {
        xyz_norm: &xyz,
        rgb: &rgb,
        grid: None,
        lang: &lang,
        n_lang: TOKENS,
        proprio: [0.1; 10],
    };
    let mut ws = EncoderWorkspace::new(cfg);
    let mut field = Field::new(cfg);
    model.encode(&input, &mut ws, &mut field).expect("encode");
    (model, ws, field)
}

fn bench_sgemm(c: &mut Criterion) {
    let n = 1024;
    println!(
        "sgemm 1024^3 (faer, rayon {} threads): {:.1} GFLOP/s",
        rayon::current_num_threads(),
        pdfactor::core::model::inspect::sgemm_gflops(n)
    );
    let a = Mat::<f32>::from_fn(n, n, |i, j| ((i + j) % 7) as f32);
    let b = Mat::<f32>::from_fn(n, n, |i, j| ((i * j) % 5) as f32);
    let mut out = Mat::<f32>::zeros(n, n);
    let mut g = c.benchmark_group("sgemm");
    g.throughput(Throughput::Elements(2 * (n as u64).pow(3)));
    g.bench_function(BenchmarkId::from_parameter(n), |bch| {
        bch.iter(|| {
            matmul(out.as_mut(), Accum::Replace, a.as_ref(), b.as_ref(), 1.0, Par::rayon(0))
        })
    });
    g.finish();
}

fn bench_encoder(c: &mut Criterion) {
    let mut g = c.benchmark_group("encoder");
    g.sample_size(10);
    for cfg in presets() {
        let (model, mut ws, mut field) = encoded(&cfg);
        g.throughput(Throughput::Elements(FlopCounts::new(&cfg, TOKENS, 0, false).transformer));
        g.bench_function(BenchmarkId::from_parameter(&cfg.name), |b| {
            b.iter(|| model.transform(&mut ws, &mut field))
        });
    }
    g.finish();
}

fn bench_denoiser(c: &mut Criterion) {
    let mut g = c.benchmark_group("denoise_step");
    for cfg in presets() {
        let (model, _, field) = encoded(&cfg);
        let f = FlopCounts::new(&cfg, TOKENS, 0, false);
        for n in [1usize, 32] {
            let mut dws = DenoiserWorkspace::new(&cfg, n);
            let x: Vec<f32> =
                (0..n * ACTION_DIM).map(|i| ((i * 37) % 100) as f32 / 50.0 - 1.0).collect();
            let mut eps = vec![0.0; n * ACTION_DIM];
            g.throughput(Throughput::Elements(
                f.time_mlp + n as u64 * f.denoise_step_per_candidate,
            ));
            g.bench_function(BenchmarkId::new(&cfg.name, format!("x{n}")), |b| {
                b.iter(|| model.denoise_eps(&field, &x, n, 50, &mut dws, &mut eps))
            });
        }
    }
    g.finish();
}

fn bench_sample(c: &mut Criterion) {
    let mut g = c.benchmark_group("sample_10_steps");
    for cfg in presets() {
        let (model, _, field) = encoded(&cfg);
        let f = FlopCounts::new(&cfg, TOKENS, 0, false);
        let sampler =
            DdimSampler::new(model.schedule(), &SamplerConfig::default()).expect("sampler");
        for n in [1usize, 32] {
            let mut dws = DenoiserWorkspace::new(&cfg, n);
            let mut sws = SamplerWorkspace::default();
            let mut rng = ChaCha8Rng::seed_from_u64(0);
            let mut x = vec![0.0; n * ACTION_DIM];
            g.throughput(Throughput::Elements(
                10 * (f.time_mlp + n as u64 * f.denoise_step_per_candidate),
            ));
            g.bench_function(BenchmarkId::new(&cfg.name, format!("x{n}")), |b| {
                b.iter(|| {
                    let mut m = FieldEps { model: &model, field: &field, ws: &mut dws };
                    sampler.sample(&mut m, &mut x, n, &mut rng, &mut sws)
                })
            });
        }
    }
    g.finish();
}

criterion_group!(benches, bench_sgemm, bench_encoder, bench_denoiser, bench_sample);
criterion_main!(benches);
