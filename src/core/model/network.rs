//! The PDFactor network: encoder (cloud, instruction, proprioception → triplane field) and the
//! per-step denoiser and heads that read the field.
//!
//! # Forward pass (what a PyTorch reimplementation must compute)
//!
//! Tensor names are those of `model::weights`. `LN` is a layer norm without affine
//! parameters, eps `ln_eps`; `mod(x, shift, scale) = x·(1 + scale) + shift`; GELU is the exact
//! (erf) one; batch size 1 (one observation).
//!
//! 1. **Points** (`featurize`): inputs `[rgb/127.5 − 1, xyz_norm]`, features `[N, C]` by the
//!    convs (organized) or the point MLP (unorganized).
//! 2. **Planes**: scatter-max of the features into HW `[H, W, C]`, DH `[D, H, C]`,
//!    WD `[W, D, C]` with cell `⌊(v+1)/2·R⌋` clamped; empty cells 0. (Torch: the planes as
//!    `[C, rows, cols]` images.)
//! 3. **Plane tokens**: `patch_embed` (a `Conv2d(C, w, p, stride=p)`) on each plane,
//!    flattened row-major, `+ plane_embed[k]`; token order: HW, DH, WD (`N_v` tokens).
//! 4. **Language tokens**: the first `min(n, max_lang_tokens)` token features (with the
//!    encoder's special tokens) through `lang_proj`, appended after the plane tokens. No
//!    padding: a batched trainer pads to `max_lang_tokens` and masks the padded keys in every
//!    attention (same result).
//! 5. **Condition**: `c = proprio_embed.fc2(SiLU(proprio_embed.fc1(proprio)))` where
//!    `proprio = [t_norm (3), rot6d (6), gripper_open (1)]`; `s = SiLU(c)`.
//! 6. **Blocks** (pre-norm, adaLN as DiT):
//!    `sh1, sc1, g1, sh2, sc2, g2 = adaln(s).chunk(6)`;
//!    `x += g1 · proj(attn(mod(LN(x), sh1, sc1)))`; `x += g2 · fc2(GELU(fc1(mod(LN(x), sh2, sc2))))`.
//!    Attention: `qkv(h).view(L, 3, heads, hd)`, 3D RoPE (module `rope`) on q and k, softmax
//!    of `q·kᵀ/√hd` over all tokens, heads concatenated.
//! 7. **Field**: `sh, sc = final_adaln(s).chunk(2)`; for the plane tokens only
//!    `field_proj(mod(LN(x), sh, sc))` → `[N_v, u·u·f]` → each token to a `u×u` block of cells
//!    (`(ui, uj, f)` order, as DiT's unpatchify) → planes HW `[H'u, W'u, f]`, DH, WD.
//! 8. **Latent** at a normalised point: sum of the bilinear samples (module `field`).
//! 9. **Denoiser** (MAR's SimpleMLPAdaLN): `y = time_embed(t) + cond_proj(z)` where
//!    `time_embed = fc2(SiLU(fc1([cos(t·f_i), sin(t·f_i)])))`, `f_i = 10000^(−i/(F/2))`,
//!    `i < F/2`, t the integer training timestep; `h = input_proj(a_t)`; per block
//!    `sh, sc, g = adaln(SiLU(y)).chunk(3)`, `h += g · fc2(SiLU(fc1(mod(LN(h), sh, sc))))`;
//!    `sh, sc = final_adaln(SiLU(y)).chunk(2)`; `ε = out(mod(LN(h), sh, sc))`. The latent `z`
//!    is taken at the translation part (first 3 numbers) of the noisy action `a_t`.
//! 10. **Heads**: `logit = fc2(GELU(fc1(z)))` for `open_head` and `collision_head`, z at the
//!     final translation.

use std::path::Path;

use crate::core::cloud::Grid;
use crate::core::diffusion::NoiseSchedule;
use crate::core::model::config::{ModelConfig, PROPRIO_DIM};
use crate::core::model::featurize::{
    gather_patches, scatter_max, FeaturizeWorkspace, FeaturizerKernels,
};
use crate::core::model::field::Field;
use crate::core::model::rope::{token_positions, RopeTable};
use crate::core::model::weights::Params;
use crate::core::model::ModelError;
use crate::core::nn::layers::{
    attention, attention_flops, gated_residual, gelu_inplace, layer_norm_modulate, silu,
    silu_inplace, AttentionScratch, Linear, Modulation, Par, StridedRows,
};
use crate::core::pose::ACTION_DIM;

/// Where the weights came from.
#[derive(Debug, Clone, PartialEq)]
pub enum WeightsSource {
    /// Seeded random; `dense = false` is the training initialisation.
    Random {
        seed: u64,
        dense: bool,
    },
    File(String),
}

/// Encoder inputs of one observation.
#[derive(Debug, Clone, Copy)]
pub struct EncoderInput<'a> {
    /// Points normalised to [-1, 1] by the scene bounds.
    pub xyz_norm: &'a [[f32; 3]],
    pub rgb: &'a [[u8; 3]],
    /// Organized layout, if any (height > 1 selects the conv featurizer).
    pub grid: Option<&'a Grid>,
    /// Language token features, `n_lang × lang_dim`, row-major.
    pub lang: &'a [f32],
    pub n_lang: usize,
    /// `[t_norm (3), rot6d (6), gripper_open (1)]`.
    pub proprio: [f32; PROPRIO_DIM],
}

/// Buffers of the encoder, sized once for the config (the featurizer's grow with the cloud).
#[derive(Debug, Clone)]
pub struct EncoderWorkspace {
    pub featurize: FeaturizeWorkspace,
    planes: [Vec<f32>; 3],
    patches: Vec<f32>,
    /// Token matrix written by `embed` (kept, so `transform` can be repeated).
    tokens: Vec<f32>,
    /// Residual stream of `transform`.
    x: Vec<f32>,
    h: Vec<f32>,
    qkv: Vec<f32>,
    attn: Vec<f32>,
    y: Vec<f32>,
    hidden: Vec<f32>,
    cond_hidden: Vec<f32>,
    cond: Vec<f32>,
    silu_cond: Vec<f32>,
    mods: Vec<f32>,
    field_tmp: Vec<f32>,
    scratch: AttentionScratch,
    /// Tokens of the last `embed` call.
    pub n_tokens: usize,
}

impl EncoderWorkspace {
    pub fn new(cfg: &ModelConfig) -> Self {
        let w = cfg.width;
        let l = cfg.num_plane_tokens() + cfg.max_lang_tokens;
        let nv = cfg.num_plane_tokens();
        let u = cfg.field_upsample;
        let patch_k = cfg.patch * cfg.patch * cfg.point_dim;
        Self {
            featurize: FeaturizeWorkspace::default(),
            planes: cfg.plane_grids().map(|(r, c)| vec![0.0; r * c * cfg.point_dim]),
            patches: vec![0.0; nv * patch_k],
            tokens: vec![0.0; l * w],
            x: vec![0.0; l * w],
            h: vec![0.0; l * w],
            qkv: vec![0.0; l * 3 * w],
            attn: vec![0.0; l * w],
            y: vec![0.0; l * w],
            hidden: vec![0.0; l * cfg.mlp_ratio * w],
            cond_hidden: vec![0.0; w],
            cond: vec![0.0; w],
            silu_cond: vec![0.0; w],
            mods: vec![0.0; 6 * w],
            field_tmp: vec![0.0; nv * u * u * cfg.field_dim],
            scratch: AttentionScratch::new(),
            n_tokens: 0,
        }
    }
}

/// Buffers of the denoiser and heads for up to `capacity` rows; grows on demand.
#[derive(Debug, Clone, Default)]
pub struct DenoiserWorkspace {
    capacity: usize,
    z: Vec<f32>,
    cond: Vec<f32>,
    silu: Vec<f32>,
    mods: Vec<f32>,
    h: Vec<f32>,
    y: Vec<f32>,
    y1: Vec<f32>,
    freq: Vec<f32>,
    temb_h: Vec<f32>,
    temb: Vec<f32>,
    logit: Vec<f32>,
}

impl DenoiserWorkspace {
    pub fn new(cfg: &ModelConfig, capacity: usize) -> Self {
        let mut ws = Self::default();
        ws.ensure(cfg, capacity);
        ws
    }

    fn ensure(&mut self, cfg: &ModelConfig, n: usize) {
        if n <= self.capacity && !self.freq.is_empty() {
            return;
        }
        let n = n.max(self.capacity).max(1);
        let dw = cfg.denoiser_width;
        let f = cfg.field_dim;
        let mods = (3 * cfg.denoiser_blocks + 2) * dw;
        self.z = vec![0.0; n * f];
        self.cond = vec![0.0; n * dw];
        self.silu = vec![0.0; n * dw];
        self.mods = vec![0.0; n * mods];
        self.h = vec![0.0; n * dw.max(f)];
        self.y = vec![0.0; n * dw.max(f)];
        self.y1 = vec![0.0; n * dw];
        self.freq = vec![0.0; cfg.time_freq_dim];
        self.temb_h = vec![0.0; dw];
        self.temb = vec![0.0; dw];
        self.logit = vec![0.0; n];
        self.capacity = n;
    }
}

/// Sinusoidal timestep features `[cos(t·f_i), sin(t·f_i)]`, `f_i = 10000^(−i/half)`.
pub fn timestep_features(t: f32, out: &mut [f32]) {
    let half = out.len() / 2;
    for i in 0..half {
        let f = (-(10000f64.ln()) * i as f64 / half as f64).exp();
        let a = t as f64 * f;
        out[i] = a.cos() as f32;
        out[half + i] = a.sin() as f32;
    }
}

/// The network with its parameters and derived compute layouts.
#[derive(Debug, Clone)]
pub struct Model {
    cfg: ModelConfig,
    params: Params,
    featurizer: FeaturizerKernels,
    patch: Linear,
    /// Denoiser adaLN linears of all blocks and the final layer stacked:
    /// `[(3·blocks + 2)·dw, dw]`.
    den_ada: Linear,
    rope: RopeTable,
    schedule: NoiseSchedule,
    source: WeightsSource,
    /// A second stage's zoom factor (`super::zoom`); `None` for a first stage.
    zoom: Option<f32>,
}

impl Model {
    /// Builds the model; errors when `params` does not have the shapes `cfg` implies.
    pub fn new(
        cfg: ModelConfig,
        mut params: Params,
        source: WeightsSource,
    ) -> Result<Self, ModelError> {
        cfg.validate()?;
        let want = Params::tensor_specs(&cfg);
        let mut got = Vec::new();
        params.visit(&mut |name, shape, _, data| got.push((name.to_string(), shape, data.len())));
        if want.len() != got.len() {
            return Err(ModelError::Config(format!(
                "parameters hold {} tensors, the config implies {}",
                got.len(),
                want.len()
            )));
        }
        for ((wn, ws), (gn, gs, len)) in want.iter().zip(&got) {
            if wn != gn || ws != gs || *len != ws.iter().product::<usize>() {
                return Err(ModelError::Tensor {
                    name: gn.clone(),
                    reason: format!("shape {gs:?}, config implies {ws:?}"),
                });
            }
        }
        let fz = &params.featurizer;
        let featurizer = FeaturizerKernels {
            conv1: fz.conv1.to_linear_kkc(),
            conv2: fz.conv2.to_linear_kkc(),
            mlp1: fz.mlp1.clone(),
            mlp2: fz.mlp2.clone(),
        };
        let patch = params.patch_embed.to_linear_kkc();
        let dw = cfg.denoiser_width;
        let mut ada_w = Vec::new();
        let mut ada_b = Vec::new();
        for b in &params.denoiser.blocks {
            ada_w.extend_from_slice(&b.adaln.weight);
            ada_b.extend_from_slice(b.adaln.bias.as_deref().unwrap_or(&[]));
        }
        ada_w.extend_from_slice(&params.denoiser.final_adaln.weight);
        ada_b.extend_from_slice(params.denoiser.final_adaln.bias.as_deref().unwrap_or(&[]));
        let den_ada = Linear { in_dim: dw, out_dim: ada_b.len(), weight: ada_w, bias: Some(ada_b) };
        let rope = RopeTable::new(
            &token_positions(&cfg, cfg.max_lang_tokens),
            cfg.rope_axis_dims(),
            cfg.rope_theta,
        );
        let schedule = NoiseSchedule::new(&cfg.diffusion)?;
        Ok(Self { cfg, params, featurizer, patch, den_ada, rope, schedule, source, zoom: None })
    }

    /// Seeded random weights with the training initialisation (adaLN modulations and the ε
    /// output zero: the blocks start as identities, ε̂ = 0). For plumbing, not for behaviour.
    pub fn random(cfg: ModelConfig, seed: u64) -> Result<Self, ModelError> {
        let p = Params::random(&cfg, seed, false);
        Self::new(cfg, p, WeightsSource::Random { seed, dense: false })
    }

    /// Seeded random weights with every tensor random (all paths carry signal): for tests,
    /// benchmarks and reference comparisons.
    pub fn random_dense(cfg: ModelConfig, seed: u64) -> Result<Self, ModelError> {
        let p = Params::random(&cfg, seed, true);
        Self::new(cfg, p, WeightsSource::Random { seed, dense: true })
    }

    /// Loads a weights file; the config comes from its metadata.
    pub fn load(path: &Path) -> Result<Self, ModelError> {
        let (cfg, p, zoom) = Params::load(path, None)?;
        Ok(Self::new(cfg, p, WeightsSource::File(path.display().to_string()))?.with_zoom(zoom))
    }

    /// Loads a weights file and checks that it holds `expected`.
    pub fn load_expecting(path: &Path, expected: &ModelConfig) -> Result<Self, ModelError> {
        let (cfg, p, zoom) = Params::load(path, Some(expected))?;
        Ok(Self::new(cfg, p, WeightsSource::File(path.display().to_string()))?.with_zoom(zoom))
    }

    /// Writes the weights file (with the zoom factor of a second stage).
    pub fn save(&self, path: &Path) -> Result<(), ModelError> {
        self.params.clone().save(&self.cfg, self.zoom, path)
    }

    /// The same network as a second stage of this zoom factor (`None`: a first stage). The
    /// factor must lie in `zoom::ZOOM_RANGE`; files are checked when read.
    pub fn with_zoom(mut self, zoom: Option<f32>) -> Self {
        self.zoom = zoom;
        self
    }

    /// A second stage's zoom factor; `None` for a first stage.
    pub fn zoom(&self) -> Option<f32> {
        self.zoom
    }

    pub fn config(&self) -> &ModelConfig {
        &self.cfg
    }

    pub fn params(&self) -> &Params {
        &self.params
    }

    pub fn schedule(&self) -> &NoiseSchedule {
        &self.schedule
    }

    pub fn source(&self) -> &WeightsSource {
        &self.source
    }

    pub fn num_params(&self) -> usize {
        self.params.clone().num_params()
    }

    // -----------------------------------------------------------------------------------------
    // Encoder

    /// Steps 1–5: featurize, project, tokenize, condition. Leaves the token matrix and the
    /// condition in `ws`.
    pub fn embed(
        &self,
        input: &EncoderInput<'_>,
        ws: &mut EncoderWorkspace,
    ) -> Result<(), ModelError> {
        let cfg = &self.cfg;
        let (w, c, p) = (cfg.width, cfg.point_dim, cfg.patch);
        if input.n_lang * cfg.lang_dim > input.lang.len() {
            return Err(ModelError::Input(format!(
                "{} language tokens of {} need {} numbers, got {}",
                input.n_lang,
                cfg.lang_dim,
                input.n_lang * cfg.lang_dim,
                input.lang.len()
            )));
        }
        if input.proprio.iter().any(|v| !v.is_finite()) {
            return Err(ModelError::Input("non-finite proprioception".into()));
        }
        self.featurizer.run(input.xyz_norm, input.rgb, input.grid, &mut ws.featurize)?;
        scatter_max(input.xyz_norm, &ws.featurize.feats, c, cfg.plane_res, &mut ws.planes);
        // Plane tokens.
        let pk = p * p * c;
        let mut row = 0;
        for (k, (rows, cols)) in cfg.plane_grids().into_iter().enumerate() {
            let nt = (rows / p) * (cols / p);
            gather_patches(
                &ws.planes[k],
                rows,
                cols,
                c,
                p,
                &mut ws.patches[row * pk..(row + nt) * pk],
            );
            row += nt;
        }
        let nv = row;
        self.patch.forward(&ws.patches[..nv * pk], nv, &mut ws.tokens[..nv * w]);
        let mut row = 0;
        for (k, (rows, cols)) in cfg.plane_grids().into_iter().enumerate() {
            let nt = (rows / p) * (cols / p);
            let emb = &self.params.plane_embed[k * w..(k + 1) * w];
            for t in row..row + nt {
                for (x, e) in ws.tokens[t * w..(t + 1) * w].iter_mut().zip(emb) {
                    *x += *e;
                }
            }
            row += nt;
        }
        // Language tokens.
        let nl = input.n_lang.min(cfg.max_lang_tokens);
        self.params.lang_proj.forward(
            &input.lang[..nl * cfg.lang_dim],
            nl,
            &mut ws.tokens[nv * w..(nv + nl) * w],
        );
        ws.n_tokens = nv + nl;
        // Condition.
        self.params.proprio_fc1.forward(&input.proprio, 1, &mut ws.cond_hidden);
        silu_inplace(&mut ws.cond_hidden);
        self.params.proprio_fc2.forward(&ws.cond_hidden, 1, &mut ws.cond);
        silu(&ws.cond, &mut ws.silu_cond);
        Ok(())
    }

    /// Steps 6–7: the transformer blocks and the field projection, into `field`. Reads the
    /// tokens of the last `embed` (left intact: calling it again gives the same field).
    pub fn transform(&self, ws: &mut EncoderWorkspace, field: &mut Field) {
        let cfg = &self.cfg;
        let (w, l) = (cfg.width, ws.n_tokens);
        let hd = cfg.head_dim();
        let rw = cfg.mlp_ratio * w;
        let eps = cfg.ln_eps;
        let attn_par = if rayon::current_num_threads() > 1 { Par::rayon(0) } else { Par::Seq };
        ws.x[..l * w].copy_from_slice(&ws.tokens[..l * w]);
        for b in &self.params.blocks {
            b.adaln.forward(&ws.silu_cond, 1, &mut ws.mods);
            let (m1, m2) = ws.mods.split_at(3 * w);
            let (sh1, sc1, g1) = (&m1[..w], &m1[w..2 * w], &m1[2 * w..3 * w]);
            let (sh2, sc2, g2) = (&m2[..w], &m2[w..2 * w], &m2[2 * w..3 * w]);
            layer_norm_modulate(
                &ws.x[..l * w],
                &mut ws.h,
                w,
                Modulation { shift: sh1, scale: sc1, row_stride: 0 },
                eps,
            );
            b.qkv.forward(&ws.h[..l * w], l, &mut ws.qkv);
            self.rope.apply(&mut ws.qkv, 3 * w, l, cfg.heads, hd);
            self.rope.apply(&mut ws.qkv[w..], 3 * w, l, cfg.heads, hd);
            attention(
                StridedRows { data: &ws.qkv, stride: 3 * w },
                StridedRows { data: &ws.qkv[w..], stride: 3 * w },
                StridedRows { data: &ws.qkv[2 * w..], stride: 3 * w },
                l,
                l,
                cfg.heads,
                hd,
                None,
                &mut ws.attn,
                &mut ws.scratch,
                attn_par,
            );
            b.proj.forward(&ws.attn[..l * w], l, &mut ws.y);
            gated_residual(&mut ws.x[..l * w], &ws.y, g1, 0, w);
            layer_norm_modulate(
                &ws.x[..l * w],
                &mut ws.h,
                w,
                Modulation { shift: sh2, scale: sc2, row_stride: 0 },
                eps,
            );
            b.fc1.forward(&ws.h[..l * w], l, &mut ws.hidden);
            gelu_inplace(&mut ws.hidden[..l * rw]);
            b.fc2.forward(&ws.hidden[..l * rw], l, &mut ws.y);
            gated_residual(&mut ws.x[..l * w], &ws.y, g2, 0, w);
        }
        let nv = cfg.num_plane_tokens();
        self.params.final_adaln.forward(&ws.silu_cond, 1, &mut ws.mods[..2 * w]);
        let (sh, sc) = ws.mods[..2 * w].split_at(w);
        layer_norm_modulate(
            &ws.x[..nv * w],
            &mut ws.h,
            w,
            Modulation { shift: sh, scale: sc, row_stride: 0 },
            eps,
        );
        self.params.field_proj.forward(&ws.h[..nv * w], nv, &mut ws.field_tmp);
        field.fill_from_tokens(&ws.field_tmp, cfg.field_upsample);
    }

    /// The whole encoder: `embed` then `transform`.
    pub fn encode(
        &self,
        input: &EncoderInput<'_>,
        ws: &mut EncoderWorkspace,
        field: &mut Field,
    ) -> Result<(), ModelError> {
        self.embed(input, ws)?;
        self.transform(ws, field);
        Ok(())
    }

    // -----------------------------------------------------------------------------------------
    // Denoiser and heads

    /// `eps[n × 9] = ε̂(x_t[n × 9], t)` with the latent re-sampled at each row's translation.
    /// Allocation-free once `ws` holds `n` rows.
    pub fn denoise_eps(
        &self,
        field: &Field,
        x_t: &[f32],
        n: usize,
        t: usize,
        ws: &mut DenoiserWorkspace,
        eps: &mut [f32],
    ) {
        let cfg = &self.cfg;
        ws.ensure(cfg, n);
        let d = &self.params.denoiser;
        let (dw, f) = (cfg.denoiser_width, cfg.field_dim);
        let stride = self.den_ada.out_dim;
        let lnp = cfg.ln_eps;
        field.sample_rows(x_t, ACTION_DIM, n, &mut ws.z[..n * f]);
        timestep_features(t as f32, &mut ws.freq);
        d.time_fc1.forward_par(&ws.freq, 1, &mut ws.temb_h, Par::Seq);
        silu_inplace(&mut ws.temb_h);
        d.time_fc2.forward_par(&ws.temb_h, 1, &mut ws.temb, Par::Seq);
        // Sequential: these products are small (batch = candidates) and a thread hand-off
        // costs more than it saves; it also keeps the sampling loop allocation-free.
        let par = Par::Seq;
        d.cond_proj.forward_par(&ws.z[..n * f], n, &mut ws.cond[..n * dw], par);
        for row in ws.cond[..n * dw].chunks_exact_mut(dw) {
            for (c, t) in row.iter_mut().zip(&ws.temb) {
                *c += *t;
            }
        }
        silu(&ws.cond[..n * dw], &mut ws.silu[..n * dw]);
        self.den_ada.forward_par(&ws.silu[..n * dw], n, &mut ws.mods[..n * stride], par);
        d.input_proj.forward_par(&x_t[..n * ACTION_DIM], n, &mut ws.h[..n * dw], Par::Seq);
        for (j, b) in d.blocks.iter().enumerate() {
            let off = j * 3 * dw;
            let m = Modulation {
                shift: &ws.mods[off..],
                scale: &ws.mods[off + dw..],
                row_stride: stride,
            };
            layer_norm_modulate(&ws.h[..n * dw], &mut ws.y[..n * dw], dw, m, lnp);
            b.fc1.forward_par(&ws.y[..n * dw], n, &mut ws.y1[..n * dw], par);
            silu_inplace(&mut ws.y1[..n * dw]);
            b.fc2.forward_par(&ws.y1[..n * dw], n, &mut ws.y[..n * dw], par);
            gated_residual(
                &mut ws.h[..n * dw],
                &ws.y[..n * dw],
                &ws.mods[off + 2 * dw..],
                stride,
                dw,
            );
        }
        let off = 3 * cfg.denoiser_blocks * dw;
        let m =
            Modulation { shift: &ws.mods[off..], scale: &ws.mods[off + dw..], row_stride: stride };
        layer_norm_modulate(&ws.h[..n * dw], &mut ws.y[..n * dw], dw, m, lnp);
        d.out.forward_par(&ws.y[..n * dw], n, &mut eps[..n * ACTION_DIM], Par::Seq);
    }

    /// Gripper-open and collision logits at the translations (first 3 numbers of each row of
    /// `points`, `stride` apart), into `open[n]` and `collision[n]`.
    #[allow(clippy::too_many_arguments)]
    pub fn head_logits(
        &self,
        field: &Field,
        points: &[f32],
        stride: usize,
        n: usize,
        ws: &mut DenoiserWorkspace,
        open: &mut [f32],
        collision: &mut [f32],
    ) {
        let cfg = &self.cfg;
        ws.ensure(cfg, n);
        let f = cfg.field_dim;
        field.sample_rows(points, stride, n, &mut ws.z[..n * f]);
        for (head, out) in
            [(&self.params.open_head, &mut *open), (&self.params.collision_head, &mut *collision)]
        {
            head.fc1.forward_par(&ws.z[..n * f], n, &mut ws.h[..n * f], Par::Seq);
            gelu_inplace(&mut ws.h[..n * f]);
            head.fc2.forward_par(&ws.h[..n * f], n, &mut ws.logit[..n], Par::Seq);
            out[..n].copy_from_slice(&ws.logit[..n]);
        }
    }

    // -----------------------------------------------------------------------------------------
    // Cost model

    /// FLOPs of the transformer part (steps 3–7) for `n_lang` language tokens.
    pub fn encoder_flops(&self, n_lang: usize) -> u64 {
        let cfg = &self.cfg;
        let nv = cfg.num_plane_tokens();
        let l = nv + n_lang.min(cfg.max_lang_tokens);
        let p = &self.params;
        let mut fl = self.patch.flops(nv) + p.lang_proj.flops(n_lang);
        for b in &p.blocks {
            fl += b.qkv.flops(l)
                + b.proj.flops(l)
                + b.fc1.flops(l)
                + b.fc2.flops(l)
                + b.adaln.flops(1);
            fl += attention_flops(l, l, cfg.heads, cfg.head_dim());
        }
        fl + p.final_adaln.flops(1) + p.field_proj.flops(nv)
    }

    /// FLOPs of the featurizer for `n_points`.
    pub fn featurizer_flops(&self, n_points: usize, organized: bool) -> u64 {
        self.featurizer.flops(n_points, organized)
    }

    /// FLOPs of one denoiser step for `n` candidates.
    pub fn denoise_step_flops(&self, n: usize) -> u64 {
        let d = &self.params.denoiser;
        let mut fl = d.time_fc1.flops(1)
            + d.time_fc2.flops(1)
            + d.cond_proj.flops(n)
            + self.den_ada.flops(n);
        fl += d.input_proj.flops(n) + d.out.flops(n);
        for b in &d.blocks {
            fl += b.fc1.flops(n) + b.fc2.flops(n);
        }
        fl
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    pub(crate) fn random_input(
        cfg: &ModelConfig,
        n: usize,
        n_lang: usize,
        seed: u64,
    ) -> (Vec<[f32; 3]>, Vec<[u8; 3]>, Vec<f32>) {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let xyz = (0..n)
            .map(|_| {
                [
                    rng.random_range(-1.0..1.0),
                    rng.random_range(-1.0..1.0),
                    rng.random_range(-1.0..1.0),
                ]
            })
            .collect();
        let rgb = (0..n).map(|_| [rng.random(), rng.random(), rng.random()]).collect();
        let lang = (0..n_lang * cfg.lang_dim).map(|_| rng.random_range(-1.0..1.0)).collect();
        (xyz, rgb, lang)
    }

    #[test]
    fn encoder_is_deterministic_and_finite() {
        let cfg = ModelConfig::micro();
        let model = Model::random_dense(cfg.clone(), 3).unwrap();
        let (xyz, rgb, lang) = random_input(&cfg, 500, 7, 1);
        let input = EncoderInput {
            xyz_norm: &xyz,
            rgb: &rgb,
            grid: None,
            lang: &lang,
            n_lang: 7,
            proprio: [0.1; 10],
        };
        let mut ws = EncoderWorkspace::new(&cfg);
        let mut f1 = Field::new(&cfg);
        model.encode(&input, &mut ws, &mut f1).unwrap();
        let mut f2 = Field::new(&cfg);
        model.encode(&input, &mut ws, &mut f2).unwrap();
        assert_eq!(f1, f2);
        model.transform(&mut ws, &mut f2);
        assert_eq!(f1, f2, "transform is repeatable");
        assert!(f1.planes.iter().all(|p| p.iter().all(|v| v.is_finite())));
        assert!(f1.planes[0].iter().any(|&v| v != 0.0));
        // The instruction changes the field.
        let lang2: Vec<f32> = lang.iter().map(|v| -v).collect();
        let mut f3 = Field::new(&cfg);
        model.encode(&EncoderInput { lang: &lang2, ..input }, &mut ws, &mut f3).unwrap();
        assert_ne!(f1, f3);
        // The proprioception too.
        let mut f4 = Field::new(&cfg);
        model.encode(&EncoderInput { proprio: [0.5; 10], ..input }, &mut ws, &mut f4).unwrap();
        assert_ne!(f1, f4);
    }

    #[test]
    fn training_init_blocks_are_identities() {
        // With zero adaLN the blocks add nothing: the field depends only on the patch tokens.
        let cfg = ModelConfig::micro();
        let model = Model::random(cfg.clone(), 3).unwrap();
        let (xyz, rgb, lang) = random_input(&cfg, 300, 4, 2);
        let mut ws = EncoderWorkspace::new(&cfg);
        let mut fa = Field::new(&cfg);
        let input = EncoderInput {
            xyz_norm: &xyz,
            rgb: &rgb,
            grid: None,
            lang: &lang,
            n_lang: 4,
            proprio: [0.0; 10],
        };
        model.encode(&input, &mut ws, &mut fa).unwrap();
        let mut fb = Field::new(&cfg);
        let lang2 = vec![0.3; lang.len()];
        model.encode(&EncoderInput { lang: &lang2, ..input }, &mut ws, &mut fb).unwrap();
        for (a, b) in fa.planes.iter().flatten().zip(fb.planes.iter().flatten()) {
            assert!((a - b).abs() < 1e-5);
        }
        // And ε̂ = 0.
        let mut dws = DenoiserWorkspace::new(&cfg, 4);
        let x = vec![0.2f32; 4 * 9];
        let mut eps = vec![1.0f32; 4 * 9];
        model.denoise_eps(&fa, &x, 4, 50, &mut dws, &mut eps);
        assert!(eps.iter().all(|&v| v == 0.0));
    }

    #[test]
    fn denoiser_rows_are_independent() {
        let cfg = ModelConfig::micro();
        let model = Model::random_dense(cfg.clone(), 4).unwrap();
        let (xyz, rgb, lang) = random_input(&cfg, 400, 5, 3);
        let mut ws = EncoderWorkspace::new(&cfg);
        let mut field = Field::new(&cfg);
        let input = EncoderInput {
            xyz_norm: &xyz,
            rgb: &rgb,
            grid: None,
            lang: &lang,
            n_lang: 5,
            proprio: [0.0; 10],
        };
        model.encode(&input, &mut ws, &mut field).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let n = 6;
        let x: Vec<f32> = (0..n * 9).map(|_| rng.random_range(-1.0..1.0)).collect();
        let mut dws = DenoiserWorkspace::new(&cfg, n);
        let mut eps = vec![0.0; n * 9];
        model.denoise_eps(&field, &x, n, 37, &mut dws, &mut eps);
        for i in 0..n {
            let mut e1 = vec![0.0; 9];
            model.denoise_eps(&field, &x[i * 9..(i + 1) * 9], 1, 37, &mut dws, &mut e1);
            for j in 0..9 {
                assert!((e1[j] - eps[i * 9 + j]).abs() < 1e-4);
            }
        }
        assert!(eps.iter().any(|&v| v.abs() > 1e-3));
        // Timestep matters.
        let mut e2 = vec![0.0; n * 9];
        model.denoise_eps(&field, &x, n, 3, &mut dws, &mut e2);
        assert_ne!(eps, e2);
        let mut open = vec![0.0; n];
        let mut coll = vec![0.0; n];
        model.head_logits(&field, &x, 9, n, &mut dws, &mut open, &mut coll);
        assert!(open.iter().chain(&coll).all(|v| v.is_finite()));
    }

    #[test]
    fn save_load_round_trip() {
        let cfg = ModelConfig::micro();
        let model = Model::random_dense(cfg.clone(), 11).unwrap();
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("m.safetensors");
        model.save(&path).unwrap();
        let back = Model::load_expecting(&path, &cfg).unwrap();
        assert_eq!(back.params(), model.params());
        assert!(matches!(back.source(), WeightsSource::File(_)));
        assert_eq!(back.zoom(), None);
        // A second stage keeps its zoom factor through the file.
        let fine = dir.path().join("fine.safetensors");
        model.clone().with_zoom(Some(3.5)).save(&fine).unwrap();
        assert_eq!(Model::load(&fine).unwrap().zoom(), Some(3.5));
        let e = Model::load(&dir.path().join("missing.safetensors")).unwrap_err().to_string();
        assert!(e.contains("missing.safetensors"), "{e}");
    }
}
