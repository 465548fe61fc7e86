//! `pdfactor inspect` and `pdfactor bench`: parameter counts, FLOPs, and a quick benchmark.

use std::collections::BTreeMap;
use std::fmt;
use std::time::Instant;

use faer::linalg::matmul::matmul;
use faer::{Accum, Mat, Par};

use crate::core::cloud::{Grid, PointCloud, SceneBounds};
use crate::core::diffusion::{DdimSampler, SamplerConfig, SamplerWorkspace};
use crate::core::model::config::ModelConfig;
use crate::core::model::network::{DenoiserWorkspace, EncoderInput, EncoderWorkspace, Model};
use crate::core::model::pdfactor_policy::{FieldEps, PdfactorPolicy, PolicyConfig};
use crate::core::model::weights::{part_of, Params};
use crate::core::model::{Field, ModelError};
use crate::core::policy::{Observation, Policy, Proprioception};
use crate::core::pose::ACTION_DIM;
use crate::core::text::{LanguageEncoder, TextError, TokenFeatures};

/// Paper Table 1 parameter counts.
pub fn paper_params(name: &str) -> Option<f64> {
    match name {
        "tiny" => Some(16e6),
        "small" => Some(34e6),
        "base" => Some(83e6),
        _ => None,
    }
}

/// Parameter count per part, in the order of `weights::part_of`'s parts.
pub fn param_counts(cfg: &ModelConfig) -> BTreeMap<&'static str, usize> {
    let mut m = BTreeMap::new();
    for (name, shape) in Params::tensor_specs(cfg) {
        *m.entry(part_of(&name)).or_insert(0) += shape.iter().product::<usize>();
    }
    m
}

/// FLOPs (2 per multiply-add, matrix products only) of the parts of one decision.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FlopCounts {
    /// Featurizer for the given points (organized: convs; else point MLP).
    pub featurizer: u64,
    /// Patchify + language projection.
    pub tokenize: u64,
    /// Transformer blocks, final norm and field projection (what `Model::transform` runs).
    pub transformer: u64,
    /// One denoiser step for one candidate (time MLP counted once per step, excluded here).
    pub denoise_step_per_candidate: u64,
    /// Time MLP, once per step.
    pub time_mlp: u64,
    /// Both heads, one candidate.
    pub heads_per_candidate: u64,
}

impl FlopCounts {
    pub fn new(cfg: &ModelConfig, n_lang: usize, n_points: usize, organized: bool) -> Self {
        let f = |m: usize, n: usize, k: usize| 2 * (m as u64) * (n as u64) * (k as u64);
        let (c, w, p) = (cfg.point_dim, cfg.width, cfg.patch);
        let nv = cfg.num_plane_tokens();
        let nl = n_lang.min(cfg.max_lang_tokens);
        let l = nv + nl;
        let rw = cfg.mlp_ratio * w;
        let featurizer = if organized {
            f(n_points, c, 54) + f(n_points, c, 9 * c)
        } else {
            f(n_points, c, 6) + f(n_points, c, c)
        };
        let tokenize = f(nv, w, p * p * c) + f(nl, w, cfg.lang_dim);
        let block = f(l, 3 * w, w)
            + f(l, w, w)
            + f(l, rw, w)
            + f(l, w, rw)
            + f(1, 6 * w, w)
            + 4 * (l * l * w) as u64;
        let u = cfg.field_upsample;
        let transformer =
            cfg.depth as u64 * block + f(1, 2 * w, w) + f(nv, u * u * cfg.field_dim, w);
        let (dw, fd, b) = (cfg.denoiser_width, cfg.field_dim, cfg.denoiser_blocks);
        let denoise = f(1, dw, fd)
            + f(1, (3 * b + 2) * dw, dw)
            + f(1, dw, 9)
            + b as u64 * 2 * f(1, dw, dw)
            + f(1, 9, dw);
        let time_mlp = f(1, dw, cfg.time_freq_dim) + f(1, dw, dw);
        let heads = 2 * (f(1, fd, fd) + f(1, 1, fd));
        Self {
            featurizer,
            tokenize,
            transformer,
            denoise_step_per_candidate: denoise,
            time_mlp,
            heads_per_candidate: heads,
        }
    }

    /// One whole decision: encoder + `steps` steps × `n` candidates + heads.
    pub fn decision(&self, n: usize, steps: usize) -> u64 {
        self.featurizer
            + self.tokenize
            + self.transformer
            + steps as u64 * (self.time_mlp + n as u64 * self.denoise_step_per_candidate)
            + n as u64 * self.heads_per_candidate
    }
}

fn human(n: f64) -> String {
    if n >= 1e9 {
        format!("{:.2} G", n / 1e9)
    } else if n >= 1e6 {
        format!("{:.2} M", n / 1e6)
    } else if n >= 1e3 {
        format!("{:.1} k", n / 1e3)
    } else {
        format!("{n:.0}")
    }
}

/// Parameter count per part, FLOPs of one forward, and the comparison with paper Table 1.
pub fn inspect_report(cfg: &ModelConfig) -> String {
    use std::fmt::Write;
    let mut s = String::new();
    let _ = writeln!(
        s,
        "pdfactor {}: {} layers, width {}, {} heads (head dim {}), MLP ratio {}",
        cfg.name,
        cfg.depth,
        cfg.width,
        cfg.heads,
        cfg.head_dim(),
        cfg.mlp_ratio
    );
    let [h, w, d] = cfg.plane_res;
    let [th, tw, td] = cfg.token_res();
    let _ = writeln!(s, "planes {h}x{w}x{d} (x,y,z), patch {}, tokens {}x{}+{}x{}+{}x{} = {} plane + up to {} language",
        cfg.patch, th, tw, td, th, tw, td, cfg.num_plane_tokens(), cfg.max_lang_tokens);
    let [(fr, fc), ..] = cfg.field_grids();
    let _ = writeln!(s, "field: {} channels, upsample x{} (HW plane {fr}x{fc}); denoiser {} blocks of width {}; T = {} ({:?})",
        cfg.field_dim, cfg.field_upsample, cfg.denoiser_blocks, cfg.denoiser_width, cfg.diffusion.train_steps, cfg.diffusion.schedule);
    if let Err(e) = cfg.validate() {
        let _ = writeln!(s, "INVALID CONFIG: {e}");
        return s;
    }
    let counts = param_counts(cfg);
    let total: usize = counts.values().sum();
    let _ = writeln!(s, "\nparameters:");
    for (part, n) in &counts {
        let _ = writeln!(
            s,
            "  {part:<22} {:>10}  ({:>5.1}%)",
            human(*n as f64),
            100.0 * *n as f64 / total as f64
        );
    }
    let _ = writeln!(s, "  {:<22} {:>10}  ({total})", "total", human(total as f64));
    if let Some(paper) = paper_params(&cfg.name) {
        let dev = (total as f64 - paper) / paper * 100.0;
        let verdict = if dev.abs() <= 25.0 { "within" } else { "OUTSIDE" };
        let _ = writeln!(s, "  paper Table 1: {} -> {dev:+.1}% ({verdict} +-25%)", human(paper));
        let _ = writeln!(s, "  (the paper gives no per-part breakdown; ours: DiT blocks with adaLN from the proprio\n   condition, 18w^2 each, and a MAR-style denoiser with no hidden expansion, ~20w^2; the\n   remaining gap is parts the paper leaves unspecified, e.g. a wider denoiser or decoder)");
    }
    let _ = writeln!(s, "\nFLOPs (2 per multiply-add, products only):");
    for (label, n_lang, n_points, organized) in [
        ("16 tokens, 20k organized points", 16, 20_000, true),
        ("16 tokens, 20k unorganized points", 16, 20_000, false),
    ] {
        let f = FlopCounts::new(cfg, n_lang, n_points, organized);
        let _ = writeln!(s, "  [{label}]");
        let _ = writeln!(s, "    featurizer           {}", human(f.featurizer as f64));
        let _ = writeln!(s, "    tokenize             {}", human(f.tokenize as f64));
        let _ = writeln!(s, "    transformer+field    {}", human(f.transformer as f64));
        let _ =
            writeln!(s, "    denoise step / cand. {}", human(f.denoise_step_per_candidate as f64));
        let _ = writeln!(s, "    heads / cand.        {}", human(f.heads_per_candidate as f64));
        let _ = writeln!(
            s,
            "    one forward (encoder + 1 step, 1 candidate) {}",
            human(f.decision(1, 1) as f64)
        );
        let _ = writeln!(
            s,
            "    one decision (32 candidates x 10 steps)     {}",
            human(f.decision(32, 10) as f64)
        );
    }
    s
}

/// Medians of [`quick_bench`], milliseconds and GFLOP/s.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BenchReport {
    /// `Model::transform` (blocks + field) with `tokens` language tokens.
    pub encoder_ms: f64,
    /// One denoiser step for a batch of 32 candidates.
    pub denoise_step_ms: f64,
    /// 10 sampling steps × 32 candidates.
    pub sample_10x32_ms: f64,
    /// `PdfactorPolicy::act` on an organized 20k-point cloud (32 candidates, 10 steps).
    pub end_to_end_ms: f64,
    pub encoder_gflops: f64,
    /// faer sgemm 1024³ in the same run.
    pub sgemm_gflops: f64,
}

impl fmt::Display for BenchReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(f, "encoder_ms: {:.3}", self.encoder_ms)?;
        writeln!(f, "denoise_step_ms: {:.3}", self.denoise_step_ms)?;
        writeln!(f, "sample_10x32_ms: {:.3}", self.sample_10x32_ms)?;
        writeln!(f, "end_to_end_ms: {:.3}", self.end_to_end_ms)?;
        writeln!(f, "encoder_gflops: {:.1}", self.encoder_gflops)?;
        write!(f, "sgemm_gflops: {:.1}", self.sgemm_gflops)
    }
}

/// Median of repeated runs: at least 5, until ~`budget_s` seconds, at most 50.
fn median_ms(budget_s: f64, mut f: impl FnMut()) -> f64 {
    f();
    let start = Instant::now();
    let mut times = Vec::new();
    while times.len() < 5 || (start.elapsed().as_secs_f64() < budget_s && times.len() < 50) {
        let t = Instant::now();
        f();
        times.push(t.elapsed().as_secs_f64() * 1e3);
    }
    times.sort_by(|a, b| a.total_cmp(b));
    times[times.len() / 2]
}

/// faer `f32` matmul GFLOP/s at `n³` on the rayon pool (median).
pub fn sgemm_gflops(n: usize) -> f64 {
    let a = Mat::<f32>::from_fn(n, n, |i, j| ((i * 7 + j) % 13) as f32 * 0.1);
    let b = Mat::<f32>::from_fn(n, n, |i, j| ((i + j * 3) % 11) as f32 * 0.1);
    let mut c = Mat::<f32>::zeros(n, n);
    let ms = median_ms(1.0, || {
        matmul(c.as_mut(), Accum::Replace, a.as_ref(), b.as_ref(), 1.0, Par::rayon(0))
    });
    2.0 * (n as f64).powi(3) / (ms * 1e-3) / 1e9
}

/// Bench-only stand-in for the text encoder: `tokens` fixed pseudo-random token features
/// (not a language model; the real encoder lives in `text`).
struct SyntheticTokens {
    dim: usize,
    tokens: usize,
}

impl LanguageEncoder for SyntheticTokens {
    fn dim(&self) -> usize {
        self.dim
    }
    fn encode(&mut self, _text: &str) -> Result<TokenFeatures, TextError> {
        let data = (0..self.tokens * self.dim)
            .map(|i| ((i * 2654435761usize) % 1000) as f32 / 500.0 - 1.0)
            .collect();
        Ok(TokenFeatures { n_tokens: self.tokens, dim: self.dim, data })
    }
    fn describe(&self) -> String {
        "synthetic bench tokens".into()
    }
}

/// An organized synthetic scene of about `n` points inside `bounds`.
pub fn synthetic_cloud(bounds: &SceneBounds, n: usize) -> PointCloud {
    let w = ((n as f64 * 1.25).sqrt()).ceil() as usize;
    let h = n.div_ceil(w);
    let mut c = PointCloud { frame_id: "base_link".into(), ..Default::default() };
    let mut pixel = Vec::with_capacity(n);
    let (lo, size) = (bounds.min, bounds.size());
    for i in 0..n {
        let (r, col) = (i / w, i % w);
        let u = col as f32 / w as f32;
        let v = r as f32 / h as f32;
        let z = 0.1 + 0.3 * (((r / 8) + (col / 8)) % 2) as f32;
        c.xyz.push([lo[0] + size[0] * u, lo[1] + size[1] * v, lo[2] + size[2] * z]);
        c.rgb.push([(u * 255.0) as u8, (v * 255.0) as u8, 100]);
        pixel.push(i as u32);
    }
    c.grid = Some(Grid::single(h, w, pixel));
    c
}

/// Quick medians with dense random weights (the numbers do not depend on the values).
pub fn quick_bench(cfg: &ModelConfig, tokens: usize) -> Result<BenchReport, ModelError> {
    quick_bench_with_budget(cfg, tokens, 1.0)
}

/// [`quick_bench`] with the time budget of each measurement scaled by `budget`.
pub fn quick_bench_with_budget(
    cfg: &ModelConfig,
    tokens: usize,
    budget: f64,
) -> Result<BenchReport, ModelError> {
    let model = Model::random_dense(cfg.clone(), 0)?;
    let tokens = tokens.clamp(1, cfg.max_lang_tokens);
    let bounds = SceneBounds::new([-0.3, -0.5, 0.6], [0.7, 0.5, 1.6])?;
    let cloud = synthetic_cloud(&bounds, 20_000);
    let xyz: Vec<[f32; 3]> = cloud.xyz.iter().map(|p| bounds.normalize(*p)).collect();
    let mut enc = SyntheticTokens { dim: cfg.lang_dim, tokens };
    let lang = enc.encode("bench").map_err(|e| ModelError::Input(e.to_string()))?;
    let input = EncoderInput {
        xyz_norm: &xyz,
        rgb: &cloud.rgb,
        grid: cloud.grid.as_ref(),
        lang: &lang.data,
        n_lang: tokens,
        proprio: [0.1; 10],
    };
    let mut ws = EncoderWorkspace::new(cfg);
    let mut field = Field::new(cfg);
    model.embed(&input, &mut ws)?;
    let encoder_ms = median_ms(3.0 * budget, || model.transform(&mut ws, &mut field));
    let flops = FlopCounts::new(cfg, tokens, 0, false).transformer as f64;
    let n = 32;
    let mut dws = DenoiserWorkspace::new(cfg, n);
    let x: Vec<f32> = (0..n * ACTION_DIM).map(|i| ((i * 37) % 100) as f32 / 50.0 - 1.0).collect();
    let mut eps = vec![0.0; n * ACTION_DIM];
    let denoise_step_ms =
        median_ms(budget, || model.denoise_eps(&field, &x, n, 50, &mut dws, &mut eps));
    let sampler = DdimSampler::new(model.schedule(), &SamplerConfig::default())?;
    let mut rng = <rand_chacha::ChaCha8Rng as rand::SeedableRng>::seed_from_u64(0);
    let mut sws = SamplerWorkspace::default();
    let mut actions = vec![0.0; n * ACTION_DIM];
    let sample_10x32_ms = median_ms(budget, || {
        let mut m = FieldEps { model: &model, field: &field, ws: &mut dws };
        sampler.sample(&mut m, &mut actions, n, &mut rng, &mut sws);
    });
    let mut pcfg = PolicyConfig::new(bounds);
    pcfg.candidates = n;
    let mut policy = PdfactorPolicy::new(model, Box::new(enc), pcfg)?;
    let proprio = Proprioception {
        tcp_in_base: nalgebra::Isometry3::translation(0.2, 0.0, 1.1),
        gripper_open: 1.0,
    };
    let obs = Observation { cloud: &cloud, instruction: "bench", proprio: &proprio };
    let mut failed = None;
    let end_to_end_ms = median_ms(3.0 * budget, || {
        if let Err(e) = policy.act(&obs) {
            failed = Some(e);
        }
    });
    if let Some(e) = failed {
        return Err(ModelError::Input(format!("bench act failed: {e}")));
    }
    let sgemm = sgemm_gflops(1024);
    Ok(BenchReport {
        encoder_ms,
        denoise_step_ms,
        sample_10x32_ms,
        end_to_end_ms,
        encoder_gflops: flops / (encoder_ms * 1e-3) / 1e9,
        sgemm_gflops: sgemm,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn presets_are_within_25_percent_of_table_1() {
        for name in ["tiny", "small", "base"] {
            let cfg = ModelConfig::by_name(name).unwrap();
            let total: usize = param_counts(&cfg).values().sum();
            let paper = paper_params(name).unwrap();
            let dev = (total as f64 - paper) / paper;
            assert!(dev.abs() <= 0.25, "{name}: {total} vs {paper} ({:+.1}%)", dev * 100.0);
        }
        let r = inspect_report(&ModelConfig::tiny());
        assert!(r.contains("within") && r.contains("transformer") && r.contains("FLOPs"), "{r}");
    }

    #[test]
    fn flop_model_matches_the_network() {
        let cfg = ModelConfig::micro();
        let model = Model::random(cfg.clone(), 0).unwrap();
        let f = FlopCounts::new(&cfg, 16, 1000, true);
        assert_eq!(f.featurizer, model.featurizer_flops(1000, true));
        assert_eq!(f.tokenize + f.transformer, model.encoder_flops(16));
        assert_eq!(f.time_mlp + 32 * f.denoise_step_per_candidate, model.denoise_step_flops(32));
    }

    #[test]
    fn quick_bench_runs_on_micro() {
        let mut cfg = ModelConfig::micro();
        cfg.depth = 1;
        let r = quick_bench_with_budget(&cfg, 8, 0.0).unwrap();
        let text = r.to_string();
        for key in [
            "encoder_ms",
            "denoise_step_ms",
            "sample_10x32_ms",
            "end_to_end_ms",
            "encoder_gflops",
            "sgemm_gflops",
        ] {
            assert!(text.contains(&format!("{key}: ")), "{text}");
        }
        assert!(r.encoder_ms > 0.0 && r.sgemm_gflops > 0.0);
    }
}
