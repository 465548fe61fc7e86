//! BERT encoder forward pass (inference only) on the policy network's layers
//! ([`crate::core::nn::layers`]: faer matmuls, fused layer norm, softmax, attention, GELU).
//!
//! Activations are row-major `[n_tokens, dim]` slices; linear weights keep PyTorch's
//! `[out, in]` layout ([`Linear`]), with the query, key and value projections fused into one
//! `[3·hidden, hidden]` layer.

use crate::core::nn::layers::{
    add_layer_norm, attention, gelu_inplace, layer_norm, AttentionScratch, Linear, Par, StridedRows,
};
use serde::Deserialize;

use super::tensors::{LayerNormWeights, TensorReader};
use super::{ConfigError, TextError};

// ---------------------------------------------------------------------------------------------
// Config and weights
// ---------------------------------------------------------------------------------------------

/// The fields of a Hugging Face `config.json` that a BERT forward needs.
#[derive(Debug, Clone, PartialEq, Deserialize)]
pub struct BertConfig {
    /// Rows of the word-embedding table.
    pub vocab_size: usize,
    /// Width of every token feature.
    pub hidden_size: usize,
    /// Encoder layers.
    pub num_hidden_layers: usize,
    /// Attention heads (divides `hidden_size`).
    pub num_attention_heads: usize,
    /// Width of the feed-forward layer.
    pub intermediate_size: usize,
    /// Rows of the position table: the longest sequence.
    pub max_position_embeddings: usize,
    /// Rows of the token-type table.
    #[serde(default = "default_type_vocab_size")]
    pub type_vocab_size: usize,
    /// ε of every layer norm.
    #[serde(default = "default_layer_norm_eps")]
    pub layer_norm_eps: f64,
    /// Feed-forward activation (only `"gelu"`, exact, is supported).
    #[serde(default = "default_hidden_act")]
    pub hidden_act: String,
    /// Only `"absolute"` is supported.
    #[serde(default = "default_position_embedding_type")]
    pub position_embedding_type: String,
    /// `"bert"` when given.
    #[serde(default)]
    pub model_type: Option<String>,
}

fn default_type_vocab_size() -> usize {
    2
}
fn default_layer_norm_eps() -> f64 {
    1e-12
}
fn default_hidden_act() -> String {
    "gelu".into()
}
fn default_position_embedding_type() -> String {
    "absolute".into()
}

impl BertConfig {
    /// Checks that the forward implemented here applies to this config.
    pub fn validate(&self) -> Result<(), ConfigError> {
        if let Some(mt) = &self.model_type {
            if mt != "bert" {
                return Err(ConfigError(format!(
                    "model_type {mt:?} is not supported (only \"bert\")"
                )));
            }
        }
        if self.hidden_act != "gelu" {
            return Err(ConfigError(format!(
                "hidden_act {:?} is not supported (only exact \"gelu\")",
                self.hidden_act
            )));
        }
        if self.position_embedding_type != "absolute" {
            return Err(ConfigError(format!(
                "position_embedding_type {:?} is not supported (only \"absolute\")",
                self.position_embedding_type
            )));
        }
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
            ("type_vocab_size", self.type_vocab_size),
        ] {
            if v == 0 {
                return Err(ConfigError(format!("{name} is 0")));
            }
        }
        Ok(())
    }

    /// Width of one attention head.
    pub fn head_dim(&self) -> usize {
        self.hidden_size / self.num_attention_heads
    }
}

/// One post-LN encoder layer (`BertLayer`).
#[derive(Debug, Clone)]
pub struct BertLayerWeights {
    /// Query, key and value projections side by side: `hidden → 3·hidden`.
    pub qkv: Linear,
    /// `attention.output.dense`.
    pub attn_out: Linear,
    /// `attention.output.LayerNorm`.
    pub attn_ln: LayerNormWeights,
    /// `intermediate.dense`.
    pub inter: Linear,
    /// `output.dense`.
    pub out: Linear,
    /// `output.LayerNorm`.
    pub out_ln: LayerNormWeights,
}

/// All tensors of a `BertModel` used by the forward (the pooler is not loaded).
#[derive(Debug, Clone)]
pub struct BertWeights {
    /// `[vocab_size, hidden]`.
    pub word_embeddings: Vec<f32>,
    /// `[max_position_embeddings, hidden]`.
    pub position_embeddings: Vec<f32>,
    /// `[type_vocab_size, hidden]`.
    pub token_type_embeddings: Vec<f32>,
    /// `embeddings.LayerNorm`.
    pub emb_ln: LayerNormWeights,
    /// The encoder layers, in order.
    pub layers: Vec<BertLayerWeights>,
}

impl BertWeights {
    /// Loads Hugging Face `BertModel` tensors (optionally prefixed `bert.`) from a safetensors
    /// buffer. `file` names the file in errors.
    pub fn from_safetensors(
        buffer: &[u8],
        config: &BertConfig,
        file: &str,
    ) -> Result<Self, TextError> {
        let mut r = TensorReader::new(buffer, file)?;
        r.detect_prefix(&["", "bert."], "embeddings.word_embeddings.weight");
        let h = config.hidden_size;
        let i = config.intermediate_size;
        let word_embeddings =
            r.get("embeddings.word_embeddings.weight", &[config.vocab_size, h])?;
        let position_embeddings =
            r.get("embeddings.position_embeddings.weight", &[config.max_position_embeddings, h])?;
        let token_type_embeddings =
            r.get("embeddings.token_type_embeddings.weight", &[config.type_vocab_size, h])?;
        let emb_ln = r.layer_norm("embeddings.LayerNorm", h)?;
        let mut layers = Vec::with_capacity(config.num_hidden_layers);
        for l in 0..config.num_hidden_layers {
            let p = format!("encoder.layer.{l}.");
            let qkv_names: Vec<String> = ["query", "key", "value"]
                .iter()
                .map(|part| format!("{p}attention.self.{part}"))
                .collect();
            layers.push(BertLayerWeights {
                qkv: r.fused_linear(&qkv_names, h)?,
                attn_out: r.linear(&format!("{p}attention.output.dense"), h, h)?,
                attn_ln: r.layer_norm(&format!("{p}attention.output.LayerNorm"), h)?,
                inter: r.linear(&format!("{p}intermediate.dense"), h, i)?,
                out: r.linear(&format!("{p}output.dense"), i, h)?,
                out_ln: r.layer_norm(&format!("{p}output.LayerNorm"), h)?,
            });
        }
        Ok(Self { word_embeddings, position_embeddings, token_type_embeddings, emb_ln, layers })
    }
}

// ---------------------------------------------------------------------------------------------
// Model
// ---------------------------------------------------------------------------------------------

/// Scratch buffers for one forward, grown on demand and reused across calls.
#[derive(Debug, Default, Clone)]
pub struct BertScratch {
    emb: Vec<f32>,
    qkv: Vec<f32>,
    ctx: Vec<f32>,
    proj: Vec<f32>,
    inter: Vec<f32>,
    attn: AttentionScratch,
}

/// `buf[..len]`, growing `buf` if needed.
pub(crate) fn ensure(buf: &mut Vec<f32>, len: usize) -> &mut [f32] {
    if buf.len() < len {
        buf.resize(len, 0.0);
    }
    &mut buf[..len]
}

/// A loaded BERT encoder.
#[derive(Debug, Clone)]
pub struct BertModel {
    /// The Hugging Face config it was loaded with.
    pub config: BertConfig,
    /// Its tensors.
    pub weights: BertWeights,
    /// Parallelism of the linear layers (the per-head attention matmuls are tiny and always run
    /// sequentially). Default: sequential.
    pub par: Par,
}

impl BertModel {
    /// A model from a validated config and matching weights.
    pub fn new(config: BertConfig, weights: BertWeights) -> Self {
        Self { config, weights, par: Par::Seq }
    }

    /// Last hidden states `[ids.len(), hidden_size]` (row-major) for one sequence without
    /// padding; token type 0 everywhere. Fails on an empty sequence, one longer than the
    /// position table, or an id outside the vocabulary.
    pub fn forward(&self, ids: &[u32], scratch: &mut BertScratch) -> Result<Vec<f32>, TextError> {
        let c = &self.config;
        let w = &self.weights;
        let n = ids.len();
        let h = c.hidden_size;
        let eps = c.layer_norm_eps as f32;
        check_ids(ids, c.vocab_size, c.max_position_embeddings)?;

        // Embeddings: word + position + token type 0, then LayerNorm.
        let mut hidden = vec![0.0f32; n * h];
        {
            let emb = ensure(&mut scratch.emb, n * h);
            let tt = &w.token_type_embeddings[..h];
            for (pos, (&id, row)) in ids.iter().zip(emb.chunks_exact_mut(h)).enumerate() {
                let word = &w.word_embeddings[id as usize * h..(id as usize + 1) * h];
                let p = &w.position_embeddings[pos * h..(pos + 1) * h];
                for (((o, &a), &b), &t) in row.iter_mut().zip(word).zip(p).zip(tt) {
                    *o = a + t + b;
                }
            }
            layer_norm(emb, &mut hidden, h, Some(&w.emb_ln.weight), Some(&w.emb_ln.bias), eps);
        }

        let heads = c.num_attention_heads;
        let hd = c.head_dim();
        for layer in &w.layers {
            let qkv = ensure(&mut scratch.qkv, n * 3 * h);
            layer.qkv.forward_par(&hidden, n, qkv, self.par);
            let ctx = ensure(&mut scratch.ctx, n * h);
            let rows = |off: usize| StridedRows { data: &qkv[off..], stride: 3 * h };
            attention(
                rows(0),
                rows(h),
                rows(2 * h),
                n,
                n,
                heads,
                hd,
                None,
                ctx,
                &mut scratch.attn,
                Par::Seq,
            );
            let proj = ensure(&mut scratch.proj, n * h);
            layer.attn_out.forward_par(ctx, n, proj, self.par);
            add_layer_norm(&mut hidden, proj, h, &layer.attn_ln.weight, &layer.attn_ln.bias, eps);

            let inter = ensure(&mut scratch.inter, n * c.intermediate_size);
            layer.inter.forward_par(&hidden, n, inter, self.par);
            gelu_inplace(inter);
            layer.out.forward_par(inter, n, proj, self.par);
            add_layer_norm(&mut hidden, proj, h, &layer.out_ln.weight, &layer.out_ln.bias, eps);
        }
        Ok(hidden)
    }

    /// Number of parameters held (embeddings + encoder; the pooler is not loaded).
    pub fn n_params(&self) -> usize {
        let w = &self.weights;
        let mut n = w.word_embeddings.len()
            + w.position_embeddings.len()
            + w.token_type_embeddings.len()
            + w.emb_ln.num_params();
        for l in &w.layers {
            n += l.qkv.num_params()
                + l.attn_out.num_params()
                + l.attn_ln.num_params()
                + l.inter.num_params()
                + l.out.num_params()
                + l.out_ln.num_params();
        }
        n
    }
}

/// Checks a token sequence against a model's vocabulary and position table: non-empty, at
/// most `max_positions` long, every id below `vocab_size`.
pub(crate) fn check_ids(
    ids: &[u32],
    vocab_size: usize,
    max_positions: usize,
) -> Result<(), TextError> {
    if ids.is_empty() {
        return Err(TextError::Empty);
    }
    if ids.len() > max_positions {
        return Err(TextError::TooLong { tokens: ids.len(), max: max_positions });
    }
    if let Some(&bad) = ids.iter().find(|&&id| id as usize >= vocab_size) {
        return Err(TextError::Tokenizer(format!(
            "token id {bad} outside the model's vocabulary of {vocab_size}"
        )));
    }
    Ok(())
}
