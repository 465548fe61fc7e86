//! Parameters of the network, their names, and the safetensors file format.
//!
//! # The weights contract (PyTorch trainer ⇄ Rust inference)
//!
//! One safetensors file, every tensor `F32`, little endian, plus metadata:
//! `"format": "pdfactor-v1"` and `"pdfactor_config"`: the [`ModelConfig`] as JSON; a second
//! stage of PDFactor-2 also has `"pdfactor_zoom"`, its zoom factor (`super::zoom`). Linear
//! weights are `[out, in]` and convolution weights `[out, in, kh, kw]`, exactly as
//! `torch.nn.Linear` / `torch.nn.Conv2d` store them. Loading checks that every tensor below is
//! present with this shape and dtype, that no other tensor is present, and that all values are
//! finite; any failure names the tensor.
//!
//! Symbols: `C` = `point_dim`, `w` = `width`, `r·w` = `mlp_ratio·width`, `p` = `patch`,
//! `u` = `field_upsample`, `f` = `field_dim`, `dw` = `denoiser_width`, `F` = `time_freq_dim`,
//! `L` = `lang_dim`. Every `.weight` of a linear layer has a `.bias` of shape `[out]`.
//!
//! | tensor | shape | role |
//! |---|---|---|
//! | `featurizer.conv1.weight` | `[C, 6, 3, 3]` | organized clouds: 3×3 conv (padding 1) on the 6-channel image, then GELU |
//! | `featurizer.conv2.weight` | `[C, C, 3, 3]` | second 3×3 conv (padding 1), no activation |
//! | `featurizer.point_mlp.fc1.weight` | `[C, 6]` | unorganized clouds: per-point MLP, GELU between |
//! | `featurizer.point_mlp.fc2.weight` | `[C, C]` | |
//! | `patch_embed.weight` | `[w, C, p, p]` | patchify, = `Conv2d(C, w, p, stride=p)`, shared by the 3 planes |
//! | `plane_embed` | `[3, w]` | added to the tokens of plane HW, DH, WD (in that order) |
//! | `lang_proj.weight` | `[w, L]` | language token projection |
//! | `proprio_embed.fc1.weight` | `[w, 10]` | proprioception MLP, SiLU between |
//! | `proprio_embed.fc2.weight` | `[w, w]` | → condition `c` |
//! | `blocks.{i}.adaln.weight` | `[6w, w]` | on `SiLU(c)` → shift, scale, gate (attention), shift, scale, gate (MLP) |
//! | `blocks.{i}.attn.qkv.weight` | `[3w, w]` | output split `[q | k | v]`, each `[heads, head_dim]` |
//! | `blocks.{i}.attn.proj.weight` | `[w, w]` | |
//! | `blocks.{i}.mlp.fc1.weight` | `[r·w, w]` | GELU after |
//! | `blocks.{i}.mlp.fc2.weight` | `[w, r·w]` | |
//! | `final_adaln.weight` | `[2w, w]` | on `SiLU(c)` → shift, scale of the final norm |
//! | `field_proj.weight` | `[u·u·f, w]` | token → u×u field cells, output order `(ui, uj, f)` |
//! | `denoiser.time_embed.fc1.weight` | `[dw, F]` | on sinusoidal features `[cos, sin]` of t, SiLU after |
//! | `denoiser.time_embed.fc2.weight` | `[dw, dw]` | |
//! | `denoiser.cond_proj.weight` | `[dw, f]` | latent → condition; `y = time_embed(t) + cond_proj(z)` |
//! | `denoiser.input_proj.weight` | `[dw, 9]` | noisy action → hidden |
//! | `denoiser.blocks.{j}.adaln.weight` | `[3dw, dw]` | on `SiLU(y)` → shift, scale, gate |
//! | `denoiser.blocks.{j}.fc1.weight` | `[dw, dw]` | SiLU after |
//! | `denoiser.blocks.{j}.fc2.weight` | `[dw, dw]` | |
//! | `denoiser.final_adaln.weight` | `[2dw, dw]` | on `SiLU(y)` → shift, scale |
//! | `denoiser.out.weight` | `[9, dw]` | → ε |
//! | `open_head.fc1.weight` | `[f, f]` | on the latent z, GELU after |
//! | `open_head.fc2.weight` | `[1, f]` | → logit of "gripper open" |
//! | `collision_head.fc1.weight` | `[f, f]` | same structure |
//! | `collision_head.fc2.weight` | `[1, f]` | → logit of "use collision avoidance" |
//!
//! `i` runs over `0..depth`, `j` over `0..denoiser_blocks`. The forward pass these tensors
//! define is documented in `model::network` (module docs), step by step, in the terms a
//! PyTorch implementation needs.

use std::collections::HashMap;
use std::path::Path;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use safetensors::tensor::{Dtype, SafeTensors, TensorView};

use crate::core::model::config::{ModelConfig, POINT_IN_DIM, PROPRIO_DIM};
use crate::core::model::zoom::{check_zoom, ZOOM_KEY};
use crate::core::model::ModelError;
use crate::core::nn::layers::Linear;
use crate::core::pose::ACTION_DIM;

/// Value of the `format` metadata entry.
pub const FORMAT_TAG: &str = "pdfactor-v1";
/// Metadata key holding the config JSON.
pub const CONFIG_KEY: &str = "pdfactor_config";

/// A 2D convolution as `torch.nn.Conv2d`: weight `[out, in, k, k]`, bias `[out]`.
#[derive(Debug, Clone, PartialEq)]
pub struct Conv2d {
    pub in_ch: usize,
    pub out_ch: usize,
    pub k: usize,
    pub weight: Vec<f32>,
    pub bias: Vec<f32>,
}

impl Conv2d {
    pub fn zeros(in_ch: usize, out_ch: usize, k: usize) -> Self {
        Self {
            in_ch,
            out_ch,
            k,
            weight: vec![0.0; out_ch * in_ch * k * k],
            bias: vec![0.0; out_ch],
        }
    }

    /// As a [`Linear`] over patches gathered in `(ky, kx, c)` order (channel fastest), which is
    /// how the kernels gather them (contiguous channel vectors).
    pub fn to_linear_kkc(&self) -> Linear {
        let (o, c, k) = (self.out_ch, self.in_ch, self.k);
        let mut w = vec![0.0; o * c * k * k];
        for oi in 0..o {
            for ci in 0..c {
                for ky in 0..k {
                    for kx in 0..k {
                        w[oi * k * k * c + (ky * k + kx) * c + ci] =
                            self.weight[((oi * c + ci) * k + ky) * k + kx];
                    }
                }
            }
        }
        Linear { in_dim: c * k * k, out_dim: o, weight: w, bias: Some(self.bias.clone()) }
    }
}

/// Point featurizer parameters.
#[derive(Debug, Clone, PartialEq)]
pub struct FeaturizerParams {
    pub conv1: Conv2d,
    pub conv2: Conv2d,
    pub mlp1: Linear,
    pub mlp2: Linear,
}

/// One transformer block.
#[derive(Debug, Clone, PartialEq)]
pub struct BlockParams {
    pub adaln: Linear,
    pub qkv: Linear,
    pub proj: Linear,
    pub fc1: Linear,
    pub fc2: Linear,
}

/// One residual block of the denoising MLP.
#[derive(Debug, Clone, PartialEq)]
pub struct DenoiserBlockParams {
    pub adaln: Linear,
    pub fc1: Linear,
    pub fc2: Linear,
}

#[derive(Debug, Clone, PartialEq)]
pub struct DenoiserParams {
    pub time_fc1: Linear,
    pub time_fc2: Linear,
    pub cond_proj: Linear,
    pub input_proj: Linear,
    pub blocks: Vec<DenoiserBlockParams>,
    pub final_adaln: Linear,
    pub out: Linear,
}

/// Two-layer MLP head → one logit.
#[derive(Debug, Clone, PartialEq)]
pub struct HeadParams {
    pub fc1: Linear,
    pub fc2: Linear,
}

/// All parameters, in the torch layouts of the table in the module docs.
#[derive(Debug, Clone, PartialEq)]
pub struct Params {
    pub featurizer: FeaturizerParams,
    pub patch_embed: Conv2d,
    pub plane_embed: Vec<f32>,
    pub lang_proj: Linear,
    pub proprio_fc1: Linear,
    pub proprio_fc2: Linear,
    pub blocks: Vec<BlockParams>,
    pub final_adaln: Linear,
    pub field_proj: Linear,
    pub denoiser: DenoiserParams,
    pub open_head: HeadParams,
    pub collision_head: HeadParams,
}

/// How `Model::random*` initialises a tensor.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Init {
    /// Xavier-uniform with these fans (weights of linear and conv layers).
    Xavier { fan_in: usize, fan_out: usize },
    /// Zero in the training initialisation (adaLN modulations and the ε output, as DiT/MAR);
    /// Xavier in the dense test initialisation.
    ZeroInTraining { fan_in: usize, fan_out: usize },
    /// Normal with this std (embeddings).
    Normal(f32),
    /// Zero (biases).
    Zero,
}

/// Callback of [`Params::visit`]: `(name, torch shape, init, data)`.
pub type TensorVisitor<'a> = dyn FnMut(&str, Vec<usize>, Init, &mut [f32]) + 'a;

/// Part of the network a tensor belongs to (for parameter counts).
pub fn part_of(name: &str) -> &'static str {
    if name.starts_with("featurizer.") {
        "featurizer"
    } else if name.starts_with("patch_embed") || name.starts_with("plane_embed") {
        "patchify"
    } else if name.starts_with("lang_proj") {
        "language projection"
    } else if name.starts_with("proprio_embed") {
        "proprio embedding"
    } else if name.starts_with("blocks.") || name.starts_with("final_adaln") {
        "transformer"
    } else if name.starts_with("field_proj") {
        "field"
    } else if name.starts_with("denoiser.") {
        "denoiser"
    } else {
        "heads"
    }
}

fn lin_visit(prefix: &str, l: &mut Linear, zero_in_training: bool, f: &mut TensorVisitor<'_>) {
    let (fi, fo) = (l.in_dim, l.out_dim);
    let init = if zero_in_training {
        Init::ZeroInTraining { fan_in: fi, fan_out: fo }
    } else {
        Init::Xavier { fan_in: fi, fan_out: fo }
    };
    f(&format!("{prefix}.weight"), vec![fo, fi], init, &mut l.weight);
    if let Some(b) = l.bias.as_mut() {
        let init = if zero_in_training {
            Init::ZeroInTraining { fan_in: 0, fan_out: 0 }
        } else {
            Init::Zero
        };
        f(&format!("{prefix}.bias"), vec![fo], init, b);
    }
}

fn conv_visit(prefix: &str, c: &mut Conv2d, f: &mut TensorVisitor<'_>) {
    let kk = c.k * c.k;
    let init = Init::Xavier { fan_in: c.in_ch * kk, fan_out: c.out_ch * kk };
    f(&format!("{prefix}.weight"), vec![c.out_ch, c.in_ch, c.k, c.k], init, &mut c.weight);
    f(&format!("{prefix}.bias"), vec![c.out_ch], Init::Zero, &mut c.bias);
}

impl Params {
    /// All-zero parameters of the right shapes for `cfg`.
    pub fn zeros(cfg: &ModelConfig) -> Self {
        let (c, w, p) = (cfg.point_dim, cfg.width, cfg.patch);
        let (f, dw) = (cfg.field_dim, cfg.denoiser_width);
        let u = cfg.field_upsample;
        Params {
            featurizer: FeaturizerParams {
                conv1: Conv2d::zeros(POINT_IN_DIM, c, 3),
                conv2: Conv2d::zeros(c, c, 3),
                mlp1: Linear::zeros(POINT_IN_DIM, c, true),
                mlp2: Linear::zeros(c, c, true),
            },
            patch_embed: Conv2d::zeros(c, w, p),
            plane_embed: vec![0.0; 3 * w],
            lang_proj: Linear::zeros(cfg.lang_dim, w, true),
            proprio_fc1: Linear::zeros(PROPRIO_DIM, w, true),
            proprio_fc2: Linear::zeros(w, w, true),
            blocks: (0..cfg.depth)
                .map(|_| BlockParams {
                    adaln: Linear::zeros(w, 6 * w, true),
                    qkv: Linear::zeros(w, 3 * w, true),
                    proj: Linear::zeros(w, w, true),
                    fc1: Linear::zeros(w, cfg.mlp_ratio * w, true),
                    fc2: Linear::zeros(cfg.mlp_ratio * w, w, true),
                })
                .collect(),
            final_adaln: Linear::zeros(w, 2 * w, true),
            field_proj: Linear::zeros(w, u * u * f, true),
            denoiser: DenoiserParams {
                time_fc1: Linear::zeros(cfg.time_freq_dim, dw, true),
                time_fc2: Linear::zeros(dw, dw, true),
                cond_proj: Linear::zeros(f, dw, true),
                input_proj: Linear::zeros(ACTION_DIM, dw, true),
                blocks: (0..cfg.denoiser_blocks)
                    .map(|_| DenoiserBlockParams {
                        adaln: Linear::zeros(dw, 3 * dw, true),
                        fc1: Linear::zeros(dw, dw, true),
                        fc2: Linear::zeros(dw, dw, true),
                    })
                    .collect(),
                final_adaln: Linear::zeros(dw, 2 * dw, true),
                out: Linear::zeros(dw, ACTION_DIM, true),
            },
            open_head: HeadParams {
                fc1: Linear::zeros(f, f, true),
                fc2: Linear::zeros(f, 1, true),
            },
            collision_head: HeadParams {
                fc1: Linear::zeros(f, f, true),
                fc2: Linear::zeros(f, 1, true),
            },
        }
    }

    /// Visits every tensor with its contract name, torch shape and initialisation, in a fixed
    /// order. The single source of truth for names and shapes.
    pub fn visit(&mut self, f: &mut TensorVisitor<'_>) {
        let fz = &mut self.featurizer;
        conv_visit("featurizer.conv1", &mut fz.conv1, f);
        conv_visit("featurizer.conv2", &mut fz.conv2, f);
        lin_visit("featurizer.point_mlp.fc1", &mut fz.mlp1, false, f);
        lin_visit("featurizer.point_mlp.fc2", &mut fz.mlp2, false, f);
        conv_visit("patch_embed", &mut self.patch_embed, f);
        let w = self.plane_embed.len() / 3;
        f("plane_embed", vec![3, w], Init::Normal(0.02), &mut self.plane_embed);
        lin_visit("lang_proj", &mut self.lang_proj, false, f);
        lin_visit("proprio_embed.fc1", &mut self.proprio_fc1, false, f);
        lin_visit("proprio_embed.fc2", &mut self.proprio_fc2, false, f);
        for (i, b) in self.blocks.iter_mut().enumerate() {
            lin_visit(&format!("blocks.{i}.adaln"), &mut b.adaln, true, f);
            lin_visit(&format!("blocks.{i}.attn.qkv"), &mut b.qkv, false, f);
            lin_visit(&format!("blocks.{i}.attn.proj"), &mut b.proj, false, f);
            lin_visit(&format!("blocks.{i}.mlp.fc1"), &mut b.fc1, false, f);
            lin_visit(&format!("blocks.{i}.mlp.fc2"), &mut b.fc2, false, f);
        }
        lin_visit("final_adaln", &mut self.final_adaln, true, f);
        lin_visit("field_proj", &mut self.field_proj, false, f);
        let d = &mut self.denoiser;
        lin_visit("denoiser.time_embed.fc1", &mut d.time_fc1, false, f);
        lin_visit("denoiser.time_embed.fc2", &mut d.time_fc2, false, f);
        lin_visit("denoiser.cond_proj", &mut d.cond_proj, false, f);
        lin_visit("denoiser.input_proj", &mut d.input_proj, false, f);
        for (j, b) in d.blocks.iter_mut().enumerate() {
            lin_visit(&format!("denoiser.blocks.{j}.adaln"), &mut b.adaln, true, f);
            lin_visit(&format!("denoiser.blocks.{j}.fc1"), &mut b.fc1, false, f);
            lin_visit(&format!("denoiser.blocks.{j}.fc2"), &mut b.fc2, false, f);
        }
        lin_visit("denoiser.final_adaln", &mut d.final_adaln, true, f);
        lin_visit("denoiser.out", &mut d.out, true, f);
        lin_visit("open_head.fc1", &mut self.open_head.fc1, false, f);
        lin_visit("open_head.fc2", &mut self.open_head.fc2, false, f);
        lin_visit("collision_head.fc1", &mut self.collision_head.fc1, false, f);
        lin_visit("collision_head.fc2", &mut self.collision_head.fc2, false, f);
    }

    /// `(name, shape)` of every tensor, in file order.
    pub fn tensor_specs(cfg: &ModelConfig) -> Vec<(String, Vec<usize>)> {
        let mut p = Params::zeros(cfg);
        let mut out = Vec::new();
        p.visit(&mut |name, shape, _, _| out.push((name.to_string(), shape)));
        out
    }

    /// Seeded random initialisation. `dense = false` is the training initialisation (adaLN
    /// modulations and the ε output zero, so every block starts as the identity);
    /// `dense = true` makes every tensor random (used by tests and benchmarks so that all
    /// paths carry signal).
    pub fn random(cfg: &ModelConfig, seed: u64, dense: bool) -> Self {
        let mut p = Params::zeros(cfg);
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        p.visit(&mut |_, _, init, data| {
            let xavier = |rng: &mut ChaCha8Rng, data: &mut [f32], fi: usize, fo: usize| {
                let a = (6.0 / (fi + fo).max(1) as f32).sqrt();
                for v in data.iter_mut() {
                    *v = rng.random_range(-a..a);
                }
            };
            match init {
                Init::Xavier { fan_in, fan_out } => xavier(&mut rng, data, fan_in, fan_out),
                Init::ZeroInTraining { fan_in, fan_out } => {
                    if dense && fan_in > 0 {
                        xavier(&mut rng, data, fan_in, fan_out)
                    } else if dense {
                        for v in data.iter_mut() {
                            *v = rng.random_range(-0.1..0.1);
                        }
                    } else {
                        data.fill(0.0)
                    }
                }
                Init::Normal(std) => {
                    let n = Normal::new(0.0, std)
                        .unwrap_or_else(|_| Normal::new(0.0, 0.02).expect("valid std"));
                    for v in data.iter_mut() {
                        *v = n.sample(&mut rng);
                    }
                }
                Init::Zero => {
                    if dense {
                        for v in data.iter_mut() {
                            *v = rng.random_range(-0.05..0.05);
                        }
                    } else {
                        data.fill(0.0)
                    }
                }
            }
        });
        p
    }

    pub fn num_params(&mut self) -> usize {
        let mut n = 0;
        self.visit(&mut |_, _, _, d| n += d.len());
        n
    }

    /// Serialises to safetensors bytes with the config in the metadata.
    pub fn to_safetensors(&mut self, cfg: &ModelConfig) -> Result<Vec<u8>, ModelError> {
        self.to_safetensors_with(cfg, None)
    }

    /// As [`Self::to_safetensors`], a second stage's zoom factor (`zoom::ZOOM_KEY`) too.
    pub fn to_safetensors_with(
        &mut self,
        cfg: &ModelConfig,
        zoom: Option<f32>,
    ) -> Result<Vec<u8>, ModelError> {
        let mut tensors: Vec<(String, Vec<usize>, Vec<u8>)> = Vec::new();
        self.visit(&mut |name, shape, _, data| {
            let mut bytes = Vec::with_capacity(data.len() * 4);
            for v in data.iter() {
                bytes.extend_from_slice(&v.to_le_bytes());
            }
            tensors.push((name.to_string(), shape, bytes));
        });
        let views = tensors
            .iter()
            .map(|(n, s, b)| {
                TensorView::new(Dtype::F32, s.clone(), b)
                    .map(|v| (n.clone(), v))
                    .map_err(|e| ModelError::Tensor { name: n.clone(), reason: e.to_string() })
            })
            .collect::<Result<Vec<_>, _>>()?;
        let config_json =
            serde_json::to_string(cfg).map_err(|e| ModelError::Format(e.to_string()))?;
        let mut meta = HashMap::from([
            ("format".to_string(), FORMAT_TAG.to_string()),
            (CONFIG_KEY.to_string(), config_json),
        ]);
        if let Some(z) = zoom {
            meta.insert(ZOOM_KEY.to_string(), z.to_string());
        }
        safetensors::serialize(views, Some(meta)).map_err(|e| ModelError::Format(e.to_string()))
    }

    /// Parses safetensors bytes: config from the metadata (checked against `expected` when
    /// given), then every tensor by name, shape, dtype and finiteness.
    pub fn from_safetensors(
        bytes: &[u8],
        expected: Option<&ModelConfig>,
    ) -> Result<(ModelConfig, Params), ModelError> {
        let (_, meta) =
            SafeTensors::read_metadata(bytes).map_err(|e| ModelError::Format(e.to_string()))?;
        let md = meta
            .metadata()
            .as_ref()
            .ok_or_else(|| ModelError::Format("no metadata (expected the model config)".into()))?;
        if let Some(tag) = md.get("format") {
            if tag != FORMAT_TAG {
                return Err(ModelError::Format(format!(
                    "format tag {tag:?}, expected {FORMAT_TAG:?}"
                )));
            }
        }
        let cfg_json = md
            .get(CONFIG_KEY)
            .ok_or_else(|| ModelError::Format(format!("metadata lacks {CONFIG_KEY:?}")))?;
        let cfg: ModelConfig = serde_json::from_str(cfg_json)
            .map_err(|e| ModelError::Format(format!("config in metadata: {e}")))?;
        cfg.validate()?;
        if let Some(exp) = expected {
            if exp != &cfg {
                return Err(ModelError::ConfigMismatch {
                    expected: serde_json::to_string(exp).unwrap_or_default(),
                    found: cfg_json.clone(),
                });
            }
        }
        // A config at the sanity limits asks for terabytes: the file must hold its weights
        // before they are allocated.
        // (A margin of 4: one byte per f32 weight; the exact check by tensor follows.)
        let need = cfg.min_weights();
        if need > bytes.len() as u128 {
            return Err(ModelError::Format(format!(
                "the config needs at least {need} f32 weights, far more than the file's {} bytes hold",
                bytes.len()
            )));
        }
        let st = SafeTensors::deserialize(bytes).map_err(|e| ModelError::Format(e.to_string()))?;
        let mut params = Params::zeros(&cfg);
        let mut seen = std::collections::HashSet::new();
        let mut err: Option<ModelError> = None;
        params.visit(&mut |name, shape, _, data| {
            if err.is_some() {
                return;
            }
            seen.insert(name.to_string());
            let t = match st.tensor(name) {
                Ok(t) => t,
                Err(_) => {
                    err = Some(ModelError::Tensor {
                        name: name.into(),
                        reason: format!("missing (expected shape {shape:?})"),
                    });
                    return;
                }
            };
            if t.dtype() != Dtype::F32 {
                err = Some(ModelError::Tensor {
                    name: name.into(),
                    reason: format!("dtype {:?}, expected F32", t.dtype()),
                });
                return;
            }
            if t.shape() != shape.as_slice() {
                err = Some(ModelError::Tensor {
                    name: name.into(),
                    reason: format!("shape {:?}, expected {shape:?}", t.shape()),
                });
                return;
            }
            let raw = t.data();
            for (v, b) in data.iter_mut().zip(raw.chunks_exact(4)) {
                *v = f32::from_le_bytes([b[0], b[1], b[2], b[3]]);
            }
            if let Some(bad) = data.iter().position(|v| !v.is_finite()) {
                err = Some(ModelError::Tensor {
                    name: name.into(),
                    reason: format!("non-finite value at element {bad}"),
                });
            }
        });
        if let Some(e) = err {
            return Err(e);
        }
        let mut extra: Vec<&str> = st.names().into_iter().filter(|n| !seen.contains(*n)).collect();
        extra.sort();
        if let Some(first) = extra.first() {
            return Err(ModelError::Tensor {
                name: first.to_string(),
                reason: format!("unexpected tensor ({} unexpected in all)", extra.len()),
            });
        }
        Ok((cfg, params))
    }

    pub fn save(
        &mut self,
        cfg: &ModelConfig,
        zoom: Option<f32>,
        path: &Path,
    ) -> Result<(), ModelError> {
        let bytes = self.to_safetensors_with(cfg, zoom)?;
        std::fs::write(path, bytes)
            .map_err(|e| ModelError::Io { path: path.display().to_string(), reason: e.to_string() })
    }

    /// Reads a weights file: its config, parameters and second-stage zoom factor (`None` for
    /// a first stage).
    pub fn load(
        path: &Path,
        expected: Option<&ModelConfig>,
    ) -> Result<(ModelConfig, Params, Option<f32>), ModelError> {
        let bytes = std::fs::read(path).map_err(|e| ModelError::Io {
            path: path.display().to_string(),
            reason: e.to_string(),
        })?;
        let io = |e| match e {
            ModelError::Format(m) => ModelError::Io { path: path.display().to_string(), reason: m },
            other => other,
        };
        let (cfg, params) = Self::from_safetensors(&bytes, expected).map_err(io)?;
        let zoom = zoom_of(&bytes).map_err(io)?;
        Ok((cfg, params, zoom))
    }
}

/// The zoom factor in a weights file's metadata (`None` when it has none: a first stage).
pub fn zoom_of(bytes: &[u8]) -> Result<Option<f32>, ModelError> {
    let (_, meta) =
        SafeTensors::read_metadata(bytes).map_err(|e| ModelError::Format(e.to_string()))?;
    let Some(text) = meta.metadata().as_ref().and_then(|m| m.get(ZOOM_KEY)) else {
        return Ok(None);
    };
    let z: f32 = text
        .trim()
        .parse()
        .map_err(|_| ModelError::Format(format!("{ZOOM_KEY} {text:?} is not a number")))?;
    check_zoom(z).map(Some)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_and_errors_name_the_tensor() {
        let cfg = ModelConfig::micro();
        let mut p = Params::random(&cfg, 5, true);
        let bytes = p.to_safetensors(&cfg).unwrap();
        let (cfg2, p2) = Params::from_safetensors(&bytes, Some(&cfg)).unwrap();
        assert_eq!(cfg2, cfg);
        assert_eq!(p2, p);

        // Wrong config expected.
        let mut other = cfg.clone();
        other.depth = 3;
        assert!(matches!(
            Params::from_safetensors(&bytes, Some(&other)),
            Err(ModelError::ConfigMismatch { .. })
        ));

        // A tensor with a wrong shape: write a file whose config says depth 4 but one block's
        // fc1 has a different width.
        let mut bad = p.clone();
        bad.blocks[2].fc1 = Linear::zeros(cfg.width, 100, true);
        let bytes = bad.to_safetensors(&cfg).unwrap();
        let e = Params::from_safetensors(&bytes, None).unwrap_err().to_string();
        assert!(e.contains("blocks.2.mlp.fc1.weight") && e.contains("[100, 128]"), "{e}");

        // Missing tensors: a file written for a shallower net but labelled with this config.
        let mut shallow_cfg = cfg.clone();
        shallow_cfg.depth = 3;
        let mut shallow = Params::random(&shallow_cfg, 1, false);
        let mut bytes = shallow.to_safetensors(&cfg).unwrap();
        let e = Params::from_safetensors(&bytes, None).unwrap_err().to_string();
        assert!(e.contains("blocks.3.adaln.weight") && e.contains("missing"), "{e}");

        // Extra tensors.
        let mut deep_cfg = cfg.clone();
        deep_cfg.depth = 5;
        let mut deep = Params::random(&deep_cfg, 1, false);
        bytes = deep.to_safetensors(&cfg).unwrap();
        let e = Params::from_safetensors(&bytes, None).unwrap_err().to_string();
        assert!(e.contains("blocks.4.") && e.contains("unexpected"), "{e}");

        // Garbage.
        assert!(Params::from_safetensors(b"not a file", None).is_err());
    }

    #[test]
    fn a_config_at_the_size_limits_without_tensors_is_refused_before_allocating() {
        let mut cfg = ModelConfig::micro();
        (cfg.depth, cfg.width, cfg.heads, cfg.mlp_ratio) = (256, 8192, 64, 16);
        (cfg.denoiser_blocks, cfg.denoiser_width) = (64, 8192);
        cfg.validate().expect("within the sanity limits");
        assert!(cfg.min_weights() > 1 << 38, "{}", cfg.min_weights());
        let meta = HashMap::from([
            ("format".to_string(), FORMAT_TAG.to_string()),
            (CONFIG_KEY.to_string(), serde_json::to_string(&cfg).unwrap()),
        ]);
        let views: Vec<(String, TensorView<'_>)> = Vec::new();
        let bytes = safetensors::serialize(views, Some(meta)).unwrap();
        let e = Params::from_safetensors(&bytes, None).unwrap_err().to_string();
        assert!(e.contains("needs at least") && e.contains("f32 weights"), "{e}");
        // Real files pass the bound.
        let small = ModelConfig::micro();
        let bytes = Params::random(&small, 1, false).to_safetensors(&small).unwrap();
        assert!(small.min_weights() * 4 <= bytes.len() as u128);
    }

    #[test]
    fn non_finite_weights_are_rejected() {
        let cfg = ModelConfig::micro();
        let mut p = Params::random(&cfg, 5, false);
        p.lang_proj.weight[7] = f32::NAN;
        let bytes = p.to_safetensors(&cfg).unwrap();
        let e = Params::from_safetensors(&bytes, None).unwrap_err().to_string();
        assert!(e.contains("lang_proj.weight") && e.contains("non-finite"), "{e}");
    }

    #[test]
    fn training_init_zeroes_the_gates() {
        let cfg = ModelConfig::micro();
        let p = Params::random(&cfg, 1, false);
        assert!(p.blocks.iter().all(|b| b.adaln.weight.iter().all(|&v| v == 0.0)));
        assert!(p.denoiser.out.weight.iter().all(|&v| v == 0.0));
        assert!(p.blocks[0].qkv.weight.iter().any(|&v| v != 0.0));
        let q = Params::random(&cfg, 1, true);
        assert!(q.blocks[0].adaln.weight.iter().any(|&v| v != 0.0));
        assert_eq!(Params::random(&cfg, 9, true), Params::random(&cfg, 9, true));
    }

    #[test]
    fn conv_to_linear_kkc_reorders() {
        let mut c = Conv2d::zeros(2, 1, 3);
        for (i, v) in c.weight.iter_mut().enumerate() {
            *v = i as f32; // [1, 2, 3, 3]: index = ci*9 + ky*3 + kx
        }
        let l = c.to_linear_kkc();
        // kkc index (ky*3+kx)*2 + ci
        assert_eq!(l.weight[(3 + 2) * 2 + 1], (9 + 5) as f32); // ky=1, kx=2, ci=1
        assert_eq!(l.weight[0], 0.0);
        assert_eq!(l.weight[1], 9.0);
    }
}
