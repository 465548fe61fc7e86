//! CLIP text transformer (Hugging Face `CLIPTextModel`) forward pass, inference only, on the
//! policy network's layers ([`crate::core::nn::layers`]).
//!
//! Architecture (as `transformers`' `modeling_clip.py`): token embedding + learned position
//! embedding; pre-LN blocks `x += out_proj(attn(LN1(x)))` with a causal mask, then
//! `x += fc2(act(fc1(LN2(x))))`; a final layer norm. The output is the last hidden state, one
//! row per token (what `CLIPTextModel(...).last_hidden_state` returns; the projection of
//! `CLIPTextModelWithProjection` is not applied).
//!
//! Tensor names: `text_model.embeddings.token_embedding.weight`,
//! `text_model.embeddings.position_embedding.weight`,
//! `text_model.encoder.layers.N.{self_attn.{q,k,v,out}_proj, layer_norm1, mlp.fc1, mlp.fc2,
//! layer_norm2}.{weight,bias}`, `text_model.final_layer_norm.{weight,bias}` (the `text_model.`
//! prefix may be absent). A full `CLIPModel` file (vision tower included) loads too; the other
//! tensors are ignored. F32, F16 and BF16 tensors are read as f32.

use serde::Deserialize;
use serde_json::Value;

use super::bert::{check_ids, ensure};
use super::tensors::{LayerNormWeights, TensorReader};
use super::{ConfigError, TextError};
use crate::core::nn::layers::{
    add_inplace, attention_masked, gelu_inplace, layer_norm, quick_gelu_inplace, AttentionMask,
    AttentionScratch, Linear, Par, StridedRows,
};

/// The fields of a `CLIPTextConfig` the forward needs; missing fields take `transformers`'
/// defaults (those of openai/clip-vit-base-patch32's text tower).
#[derive(Debug, Clone, PartialEq, Deserialize)]
pub struct ClipTextConfig {
    /// Rows of the token-embedding table.
    #[serde(default = "d_vocab")]
    pub vocab_size: usize,
    /// Width of every token feature.
    #[serde(default = "d_hidden")]
    pub hidden_size: usize,
    /// Width of the MLP.
    #[serde(default = "d_inter")]
    pub intermediate_size: usize,
    /// Transformer blocks.
    #[serde(default = "d_layers")]
    pub num_hidden_layers: usize,
    /// Attention heads (divides `hidden_size`).
    #[serde(default = "d_heads")]
    pub num_attention_heads: usize,
    /// Rows of the position table: the longest sequence (77 for OpenAI's models).
    #[serde(default = "d_positions")]
    pub max_position_embeddings: usize,
    /// MLP activation: `"quick_gelu"` (x·sigmoid(1.702x)) or `"gelu"` (exact).
    #[serde(default = "d_act")]
    pub hidden_act: String,
    /// ε of every layer norm.
    #[serde(default = "d_eps")]
    pub layer_norm_eps: f64,
    /// End-of-text token id. `2` is the legacy value of early configs, for which
    /// `transformers` takes the largest id in the sequence as the end of text instead.
    #[serde(default = "d_eos")]
    pub eos_token_id: i64,
}

fn d_vocab() -> usize {
    49408
}
fn d_hidden() -> usize {
    512
}
fn d_inter() -> usize {
    2048
}
fn d_layers() -> usize {
    12
}
fn d_heads() -> usize {
    8
}
fn d_positions() -> usize {
    77
}
fn d_act() -> String {
    "quick_gelu".into()
}
fn d_eps() -> f64 {
    1e-5
}
fn d_eos() -> i64 {
    49407
}

/// The MLP activation of a CLIP text model.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ClipActivation {
    /// `x · sigmoid(1.702 x)` (OpenAI's CLIP).
    QuickGelu,
    /// Exact GELU.
    Gelu,
}

impl ClipTextConfig {
    /// The text config from a parsed `config.json`: the whole object for `model_type`
    /// `"clip_text_model"`, its `text_config` (or legacy `text_config_dict`) for `"clip"`.
    pub fn from_config_json(v: &Value) -> Result<Self, ConfigError> {
        let model_type = v.get("model_type").and_then(Value::as_str);
        let text = match model_type {
            Some("clip_text_model") => v,
            Some("clip") => ["text_config", "text_config_dict"]
                .iter()
                .filter_map(|k| v.get(*k))
                .find(|t| t.is_object())
                .ok_or("model_type \"clip\" without a text_config object")?,
            other => {
                return Err(ConfigError(format!(
                "model_type {} is not a CLIP text model (expected \"clip_text_model\" or \"clip\")",
                other.map_or("(none)".to_string(), |t| format!("{t:?}"))
            )))
            }
        };
        let c: Self = serde_json::from_value(text.clone()).map_err(|e| e.to_string())?;
        c.validate()?;
        Ok(c)
    }

    /// Checks that the forward implemented here applies to this config.
    pub fn validate(&self) -> Result<(), ConfigError> {
        self.activation()?;
        if self.num_attention_heads == 0
            || !self.hidden_size.is_multiple_of(self.num_attention_heads)
        {
            return Err(ConfigError(format!(
                "hidden_size {} is not a multiple of num_attention_heads {}",
                self.hidden_size, self.num_attention_heads
            )));
        }
        for (name, v) in [
            ("vocab_size", self.vocab_size),
            ("hidden_size", self.hidden_size),
            ("num_hidden_layers", self.num_hidden_layers),
            ("intermediate_size", self.intermediate_size),
            ("max_position_embeddings", self.max_position_embeddings),
        ] {
            if v == 0 {
                return Err(ConfigError(format!("{name} is 0")));
            }
        }
        Ok(())
    }

    /// The MLP activation named by `hidden_act`.
    pub fn activation(&self) -> Result<ClipActivation, ConfigError> {
        match self.hidden_act.as_str() {
            "quick_gelu" => Ok(ClipActivation::QuickGelu),
            "gelu" => Ok(ClipActivation::Gelu),
            other => Err(ConfigError(format!(
                "hidden_act {other:?} is not supported (only \"quick_gelu\" and \"gelu\")"
            ))),
        }
    }

    /// Width of one attention head.
    pub fn head_dim(&self) -> usize {
        self.hidden_size / self.num_attention_heads
    }

    /// Index of the end-of-text token in `ids`, as `transformers`' `CLIPTextTransformer`
    /// finds it for pooling: the first `eos_token_id`, or with the legacy `eos_token_id == 2`
    /// the (first) largest id. `None` when the configured end-of-text id does not occur.
    pub fn eos_position(&self, ids: &[u32]) -> Option<usize> {
        if self.eos_token_id == 2 {
            let max = ids.iter().copied().max()?;
            ids.iter().position(|&i| i == max)
        } else {
            ids.iter().position(|&i| i as i64 == self.eos_token_id)
        }
    }
}

/// One pre-LN block (`CLIPEncoderLayer`).
#[derive(Debug, Clone)]
pub struct ClipLayerWeights {
    /// `layer_norm1`.
    pub ln1: LayerNormWeights,
    /// `self_attn.{q,k,v}_proj` side by side: `hidden → 3·hidden`.
    pub qkv: Linear,
    /// `self_attn.out_proj`.
    pub out_proj: Linear,
    /// `layer_norm2`.
    pub ln2: LayerNormWeights,
    /// `mlp.fc1`.
    pub fc1: Linear,
    /// `mlp.fc2`.
    pub fc2: Linear,
}

/// All tensors of a CLIP text transformer.
#[derive(Debug, Clone)]
pub struct ClipTextWeights {
    /// `[vocab_size, hidden]`.
    pub token_embedding: Vec<f32>,
    /// `[max_position_embeddings, hidden]`.
    pub position_embedding: Vec<f32>,
    /// The blocks, in order.
    pub layers: Vec<ClipLayerWeights>,
    /// `final_layer_norm`.
    pub final_ln: LayerNormWeights,
}

impl ClipTextWeights {
    /// Loads the text-model tensors from a safetensors buffer (`file` names it in errors).
    pub fn from_safetensors(
        buffer: &[u8],
        config: &ClipTextConfig,
        file: &str,
    ) -> Result<Self, TextError> {
        let mut r = TensorReader::new(buffer, file)?;
        r.detect_prefix(&["text_model.", ""], "embeddings.token_embedding.weight");
        let h = config.hidden_size;
        let i = config.intermediate_size;
        let token_embedding =
            r.get("embeddings.token_embedding.weight", &[config.vocab_size, h])?;
        let position_embedding =
            r.get("embeddings.position_embedding.weight", &[config.max_position_embeddings, h])?;
        let mut layers = Vec::with_capacity(config.num_hidden_layers);
        for l in 0..config.num_hidden_layers {
            let p = format!("encoder.layers.{l}.");
            let qkv_names: Vec<String> =
                ["q", "k", "v"].iter().map(|x| format!("{p}self_attn.{x}_proj")).collect();
            layers.push(ClipLayerWeights {
                ln1: r.layer_norm(&format!("{p}layer_norm1"), h)?,
                qkv: r.fused_linear(&qkv_names, h)?,
                out_proj: r.linear(&format!("{p}self_attn.out_proj"), h, h)?,
                ln2: r.layer_norm(&format!("{p}layer_norm2"), h)?,
                fc1: r.linear(&format!("{p}mlp.fc1"), h, i)?,
                fc2: r.linear(&format!("{p}mlp.fc2"), i, h)?,
            });
        }
        let final_ln = r.layer_norm("final_layer_norm", h)?;
        Ok(Self { token_embedding, position_embedding, layers, final_ln })
    }
}

/// Scratch buffers for one forward, grown on demand and reused across calls.
#[derive(Debug, Default, Clone)]
pub struct ClipScratch {
    normed: Vec<f32>,
    qkv: Vec<f32>,
    ctx: Vec<f32>,
    proj: Vec<f32>,
    inter: Vec<f32>,
    attn: AttentionScratch,
}

/// A loaded CLIP text transformer.
#[derive(Debug, Clone)]
pub struct ClipTextModel {
    /// The text config it was loaded with (validated).
    pub config: ClipTextConfig,
    /// Its tensors.
    pub weights: ClipTextWeights,
    /// Parallelism of the linear layers. Default: sequential.
    pub par: Par,
    act: ClipActivation,
}

impl ClipTextModel {
    /// A model from a config and matching weights; fails on a config [`ClipTextConfig::validate`]
    /// rejects.
    pub fn new(config: ClipTextConfig, weights: ClipTextWeights) -> Result<Self, ConfigError> {
        config.validate()?;
        let act = config.activation()?;
        Ok(Self { config, weights, par: Par::Seq, act })
    }

    /// Last hidden states `[ids.len(), hidden_size]` (row-major, after the final layer norm)
    /// for one unpadded sequence. Fails on an empty sequence, one longer than the position
    /// table, or an id outside the vocabulary.
    pub fn forward(&self, ids: &[u32], scratch: &mut ClipScratch) -> Result<Vec<f32>, TextError> {
        let c = &self.config;
        let w = &self.weights;
        let n = ids.len();
        let h = c.hidden_size;
        let eps = c.layer_norm_eps as f32;
        check_ids(ids, c.vocab_size, c.max_position_embeddings)?;

        let mut hidden = vec![0.0f32; n * h];
        for (pos, (&id, row)) in ids.iter().zip(hidden.chunks_exact_mut(h)).enumerate() {
            let tok = &w.token_embedding[id as usize * h..(id as usize + 1) * h];
            let p = &w.position_embedding[pos * h..(pos + 1) * h];
            for ((o, &a), &b) in row.iter_mut().zip(tok).zip(p) {
                *o = a + b;
            }
        }

        let heads = c.num_attention_heads;
        let hd = c.head_dim();
        for layer in &w.layers {
            let normed = ensure(&mut scratch.normed, n * h);
            layer_norm(&hidden, normed, h, Some(&layer.ln1.weight), Some(&layer.ln1.bias), eps);
            let qkv = ensure(&mut scratch.qkv, n * 3 * h);
            layer.qkv.forward_par(normed, n, qkv, self.par);
            let ctx = ensure(&mut scratch.ctx, n * h);
            let rows = |off: usize| StridedRows { data: &qkv[off..], stride: 3 * h };
            attention_masked(
                rows(0),
                rows(h),
                rows(2 * h),
                n,
                n,
                heads,
                hd,
                AttentionMask::Causal,
                ctx,
                &mut scratch.attn,
                Par::Seq,
            );
            let proj = ensure(&mut scratch.proj, n * h);
            layer.out_proj.forward_par(ctx, n, proj, self.par);
            add_inplace(&mut hidden, proj);

            layer_norm(&hidden, normed, h, Some(&layer.ln2.weight), Some(&layer.ln2.bias), eps);
            let inter = ensure(&mut scratch.inter, n * c.intermediate_size);
            layer.fc1.forward_par(normed, n, inter, self.par);
            match self.act {
                ClipActivation::QuickGelu => quick_gelu_inplace(inter),
                ClipActivation::Gelu => gelu_inplace(inter),
            }
            layer.fc2.forward_par(inter, n, proj, self.par);
            add_inplace(&mut hidden, proj);
        }
        let mut out = vec![0.0f32; n * h];
        layer_norm(&hidden, &mut out, h, Some(&w.final_ln.weight), Some(&w.final_ln.bias), eps);
        Ok(out)
    }

    /// Number of parameters held.
    pub fn n_params(&self) -> usize {
        let w = &self.weights;
        let mut n = w.token_embedding.len() + w.position_embedding.len() + w.final_ln.num_params();
        for l in &w.layers {
            n += l.ln1.num_params()
                + l.qkv.num_params()
                + l.out_proj.num_params()
                + l.ln2.num_params()
                + l.fc1.num_params()
                + l.fc2.num_params();
        }
        n
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    #[test]
    fn config_forms_and_defaults() {
        let flat = json!({"model_type": "clip_text_model", "hidden_size": 64,
                          "num_attention_heads": 4, "eos_token_id": 9});
        let c = ClipTextConfig::from_config_json(&flat).unwrap();
        assert_eq!((c.hidden_size, c.head_dim(), c.eos_token_id), (64, 16, 9));
        // transformers' defaults for what is not given.
        assert_eq!((c.vocab_size, c.max_position_embeddings, c.num_hidden_layers), (49408, 77, 12));
        assert_eq!(c.activation(), Ok(ClipActivation::QuickGelu));
        assert_eq!(c.layer_norm_eps, 1e-5);
        let nested = json!({"model_type": "clip", "text_config": {"hidden_act": "gelu"},
                            "vision_config": {"hidden_size": 768}});
        let c = ClipTextConfig::from_config_json(&nested).unwrap();
        assert_eq!((c.hidden_size, c.activation()), (512, Ok(ClipActivation::Gelu)));
        let legacy = json!({"model_type": "clip", "text_config": null,
                            "text_config_dict": {"hidden_size": 256, "num_attention_heads": 4}});
        assert_eq!(ClipTextConfig::from_config_json(&legacy).unwrap().hidden_size, 256);
        let e = ClipTextConfig::from_config_json(&json!({"model_type": "bert"})).unwrap_err();
        assert!(e.0.contains("\"bert\""), "{e}");
        let e = ClipTextConfig::from_config_json(&json!({"model_type": "clip_text_model",
                                                         "hidden_act": "gelu_new"}))
        .unwrap_err();
        assert!(e.0.contains("gelu_new"), "{e}");
    }

    #[test]
    fn eos_position_rules() {
        let mut c: ClipTextConfig = serde_json::from_value(json!({})).unwrap();
        assert_eq!(c.eos_position(&[49406, 320, 49407, 5, 49407]), Some(2));
        assert_eq!(c.eos_position(&[49406, 320]), None);
        c.eos_token_id = 2; // legacy: the largest id, first occurrence
        assert_eq!(c.eos_position(&[49406, 320, 49407, 5, 49407]), Some(2));
        assert_eq!(c.eos_position(&[]), None);
    }
}
