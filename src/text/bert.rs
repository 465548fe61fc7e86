//! BERT encoder forward pass (inference only) on faer.
//!
//! Layout conventions: activations are row-major `[n_tokens, dim]` slices; linear weights are
//! stored as PyTorch stores them, row-major `[out_dim, in_dim]`, so `y = x Wᵀ + b`.
//!
//! The layer functions are shaped `(input, weights…, output, dims)` and allocate nothing; they
//! are meant to be unified with the policy network's layers (`src/model/layers.rs`) later.

use faer::linalg::matmul::matmul;
use faer::{Accum, MatMut, MatRef, Par};
use safetensors::{Dtype, SafeTensors};
use serde::Deserialize;

use super::TextError;

// ---------------------------------------------------------------------------------------------
// Layers
// ---------------------------------------------------------------------------------------------

/// `out[n, out_dim] = x[n, in_dim] · w[out_dim, in_dim]ᵀ + b[out_dim]`.
pub fn linear(
    x: &[f32],
    w: &[f32],
    b: Option<&[f32]>,
    out: &mut [f32],
    n: usize,
    in_dim: usize,
    out_dim: usize,
    par: Par,
) {
    debug_assert_eq!(x.len(), n * in_dim);
    debug_assert_eq!(w.len(), out_dim * in_dim);
    debug_assert_eq!(out.len(), n * out_dim);
    let accum = match b {
        Some(b) => {
            debug_assert_eq!(b.len(), out_dim);
            for row in out.chunks_exact_mut(out_dim) {
                row.copy_from_slice(b);
            }
            Accum::Add
        }
        None => Accum::Replace,
    };
    let lhs = MatRef::from_row_major_slice(x, n, in_dim);
    let rhs = MatRef::from_row_major_slice(w, out_dim, in_dim).transpose();
    let dst = MatMut::from_row_major_slice_mut(out, n, out_dim);
    matmul(dst, accum, lhs, rhs, 1.0f32, par);
}

/// Row-wise layer norm: `out = (x - mean) / sqrt(var + eps) * gamma + beta` (biased variance).
pub fn layer_norm(
    x: &[f32],
    gamma: &[f32],
    beta: &[f32],
    out: &mut [f32],
    n: usize,
    dim: usize,
    eps: f32,
) {
    debug_assert_eq!(x.len(), n * dim);
    debug_assert_eq!(out.len(), n * dim);
    for (xr, or) in x.chunks_exact(dim).zip(out.chunks_exact_mut(dim)) {
        let (mean, inv_std) = mean_inv_std(xr, eps);
        for (((o, &v), &g), &b) in or.iter_mut().zip(xr).zip(gamma).zip(beta) {
            *o = (v - mean) * inv_std * g + b;
        }
    }
}

/// Post-LN residual: `hidden = LayerNorm(hidden + delta)`, in place.
pub fn add_layer_norm(
    hidden: &mut [f32],
    delta: &[f32],
    gamma: &[f32],
    beta: &[f32],
    n: usize,
    dim: usize,
    eps: f32,
) {
    debug_assert_eq!(hidden.len(), n * dim);
    debug_assert_eq!(delta.len(), n * dim);
    for (hr, dr) in hidden.chunks_exact_mut(dim).zip(delta.chunks_exact(dim)) {
        for (h, &d) in hr.iter_mut().zip(dr) {
            *h += d;
        }
        let (mean, inv_std) = mean_inv_std(hr, eps);
        for ((h, &g), &b) in hr.iter_mut().zip(gamma).zip(beta) {
            *h = (*h - mean) * inv_std * g + b;
        }
    }
}

fn mean_inv_std(row: &[f32], eps: f32) -> (f32, f32) {
    // Two-pass in f64: rows are short (hundreds), and this keeps parity with PyTorch tight.
    let len = row.len() as f64;
    let mean = row.iter().map(|&v| v as f64).sum::<f64>() / len;
    let var = row.iter().map(|&v| (v as f64 - mean).powi(2)).sum::<f64>() / len;
    (mean as f32, (1.0 / (var + eps as f64).sqrt()) as f32)
}

/// GELU, exact form `x · Φ(x) = 0.5 x (1 + erf(x / √2))`, in place.
pub fn gelu_erf(x: &mut [f32]) {
    for v in x.iter_mut() {
        *v = 0.5 * *v * (1.0 + erff(*v * std::f32::consts::FRAC_1_SQRT_2));
    }
}

/// Numerically stable softmax over each row of `x[n_rows, n_cols]`, in place.
pub fn softmax_rows(x: &mut [f32], n_rows: usize, n_cols: usize) {
    debug_assert_eq!(x.len(), n_rows * n_cols);
    for row in x.chunks_exact_mut(n_cols) {
        let max = row.iter().copied().fold(f32::NEG_INFINITY, f32::max);
        let mut sum = 0.0f32;
        for v in row.iter_mut() {
            *v = (*v - max).exp();
            sum += *v;
        }
        let inv = 1.0 / sum;
        for v in row.iter_mut() {
            *v *= inv;
        }
    }
}

/// Multi-head self-attention core (no masking, bidirectional).
///
/// `qkv` is `[n, 3·dim]` with the query, key and value projections side by side (each `dim` wide,
/// head `h` at columns `h·head_dim..(h+1)·head_dim` of its block); writes the concatenated head
/// outputs to `out[n, dim]`. `scores` is scratch of at least `n·n`.
pub fn attention(
    qkv: &[f32],
    out: &mut [f32],
    scores: &mut [f32],
    n: usize,
    n_heads: usize,
    head_dim: usize,
    par: Par,
) {
    let dim = n_heads * head_dim;
    debug_assert_eq!(qkv.len(), n * 3 * dim);
    debug_assert_eq!(out.len(), n * dim);
    let scores = &mut scores[..n * n];
    let scale = 1.0 / (head_dim as f32).sqrt();
    let stride = 3 * dim;
    for h in 0..n_heads {
        let q = MatRef::from_row_major_slice_with_stride(&qkv[h * head_dim..], n, head_dim, stride);
        let k = MatRef::from_row_major_slice_with_stride(
            &qkv[dim + h * head_dim..],
            n,
            head_dim,
            stride,
        );
        let v = MatRef::from_row_major_slice_with_stride(
            &qkv[2 * dim + h * head_dim..],
            n,
            head_dim,
            stride,
        );
        {
            let s = MatMut::from_row_major_slice_mut(scores, n, n);
            matmul(s, Accum::Replace, q, k.transpose(), scale, par);
        }
        softmax_rows(scores, n, n);
        let p = MatRef::from_row_major_slice(scores, n, n);
        // Row-major with stride, built as a transposed column-major view: faer 0.24.4's
        // `MatMut::from_row_major_slice_with_stride_mut` lays the data out column-major.
        let o = MatMut::from_column_major_slice_with_stride_mut(
            &mut out[h * head_dim..],
            head_dim,
            n,
            dim,
        )
        .transpose_mut();
        matmul(o, Accum::Replace, p, v, 1.0f32, par);
    }
}

// erff: a port of FreeBSD's s_erff.c (via musl and the `libm` crate).
// ====================================================
// Copyright (C) 1993 by Sun Microsystems, Inc. All rights reserved.
//
// Developed at SunPro, a Sun Microsystems, Inc. business.
// Permission to use, copy, modify, and distribute this
// software is freely granted, provided that this notice
// is preserved.
// ====================================================
// Conversion to float by Ian Lance Taylor, Cygnus Support, ian@cygnus.com.
mod erf_consts {
    pub const ERX: f32 = 8.4506291151e-01;
    pub const EFX8: f32 = 1.0270333290e+00;
    pub const PP: [f32; 5] = [
        1.2837916613e-01,
        -3.2504209876e-01,
        -2.8481749818e-02,
        -5.7702702470e-03,
        -2.3763017452e-05,
    ];
    pub const QQ: [f32; 5] = [
        3.9791721106e-01,
        6.5022252500e-02,
        5.0813062117e-03,
        1.3249473704e-04,
        -3.9602282413e-06,
    ];
    pub const PA: [f32; 7] = [
        -2.3621185683e-03,
        4.1485610604e-01,
        -3.7220788002e-01,
        3.1834661961e-01,
        -1.1089469492e-01,
        3.5478305072e-02,
        -2.1663755178e-03,
    ];
    pub const QA: [f32; 6] = [
        1.0642088205e-01,
        5.4039794207e-01,
        7.1828655899e-02,
        1.2617121637e-01,
        1.3637083583e-02,
        1.1984500103e-02,
    ];
    pub const RA: [f32; 8] = [
        -9.8649440333e-03,
        -6.9385856390e-01,
        -1.0558626175e+01,
        -6.2375331879e+01,
        -1.6239666748e+02,
        -1.8460508728e+02,
        -8.1287437439e+01,
        -9.8143291473e+00,
    ];
    pub const SA: [f32; 8] = [
        1.9651271820e+01,
        1.3765776062e+02,
        4.3456588745e+02,
        6.4538726807e+02,
        4.2900814819e+02,
        1.0863500214e+02,
        6.5702495575e+00,
        -6.0424413532e-02,
    ];
    pub const RB: [f32; 7] = [
        -9.8649431020e-03,
        -7.9928326607e-01,
        -1.7757955551e+01,
        -1.6063638306e+02,
        -6.3756646729e+02,
        -1.0250950928e+03,
        -4.8351919556e+02,
    ];
    pub const SB: [f32; 7] = [
        3.0338060379e+01,
        3.2579251099e+02,
        1.5367296143e+03,
        3.1998581543e+03,
        2.5530502930e+03,
        4.7452853394e+02,
        -2.2440952301e+01,
    ];
}

/// Horner evaluation of `c[0] + s·c[1] + s²·c[2] + …`.
#[inline(always)]
fn poly(s: f32, c: &[f32]) -> f32 {
    c.iter().rev().fold(0.0, |acc, &ci| acc * s + ci)
}

/// Error function, f32 (max error about 1 ulp).
pub fn erff(x: f32) -> f32 {
    use erf_consts::*;
    let bits = x.to_bits();
    let negative = bits >> 31 != 0;
    let ix = bits & 0x7fff_ffff;
    if ix >= 0x7f80_0000 {
        // erf(nan) = nan, erf(±inf) = ±1
        return if x.is_nan() {
            x
        } else if negative {
            -1.0
        } else {
            1.0
        };
    }
    if ix < 0x3f58_0000 {
        // |x| < 0.84375
        if ix < 0x3180_0000 {
            // |x| < 2⁻²⁸
            return 0.125 * (8.0 * x + EFX8 * x);
        }
        let z = x * x;
        let r = poly(z, &PP);
        let s = 1.0 + z * poly(z, &QQ);
        return x + x * (r / s);
    }
    let y = if ix < 0x3fa0_0000 {
        // 0.84375 <= |x| < 1.25
        let s = x.abs() - 1.0;
        let p = poly(s, &PA);
        let q = 1.0 + s * poly(s, &QA);
        ERX + p / q
    } else if ix < 0x40c0_0000 {
        // 1.25 <= |x| < 6: erf = 1 - erfc
        let ax = x.abs();
        let s = 1.0 / (ax * ax);
        let (r, big_s) = if ix < 0x4036_db6d {
            (poly(s, &RA), 1.0 + s * poly(s, &SA))
        } else {
            (poly(s, &RB), 1.0 + s * poly(s, &SB))
        };
        let z = f32::from_bits(ax.to_bits() & 0xffff_e000);
        1.0 - (-z * z - 0.5625).exp() * ((z - ax) * (z + ax) + r / big_s).exp() / ax
    } else {
        1.0
    };
    if negative {
        -y
    } else {
        y
    }
}

// ---------------------------------------------------------------------------------------------
// Config and weights
// ---------------------------------------------------------------------------------------------

/// The fields of a Hugging Face `config.json` that a BERT forward needs.
#[derive(Debug, Clone, PartialEq, Deserialize)]
pub struct BertConfig {
    pub vocab_size: usize,
    pub hidden_size: usize,
    pub num_hidden_layers: usize,
    pub num_attention_heads: usize,
    pub intermediate_size: usize,
    pub max_position_embeddings: usize,
    #[serde(default = "default_type_vocab_size")]
    pub type_vocab_size: usize,
    #[serde(default = "default_layer_norm_eps")]
    pub layer_norm_eps: f64,
    #[serde(default = "default_hidden_act")]
    pub hidden_act: String,
    #[serde(default = "default_position_embedding_type")]
    pub position_embedding_type: String,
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
    pub fn validate(&self) -> Result<(), String> {
        if let Some(mt) = &self.model_type {
            if mt != "bert" {
                return Err(format!(
                    "model_type {mt:?} is not supported (only \"bert\")"
                ));
            }
        }
        if self.hidden_act != "gelu" {
            return Err(format!(
                "hidden_act {:?} is not supported (only exact \"gelu\")",
                self.hidden_act
            ));
        }
        if self.position_embedding_type != "absolute" {
            return Err(format!(
                "position_embedding_type {:?} is not supported (only \"absolute\")",
                self.position_embedding_type
            ));
        }
        if self.num_attention_heads == 0 || self.hidden_size % self.num_attention_heads != 0 {
            return Err(format!(
                "hidden_size {} is not a multiple of num_attention_heads {}",
                self.hidden_size, self.num_attention_heads
            ));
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
                return Err(format!("{name} is 0"));
            }
        }
        Ok(())
    }

    pub fn head_dim(&self) -> usize {
        self.hidden_size / self.num_attention_heads
    }
}

/// One encoder layer; Q, K and V are fused into one `[3·hidden, hidden]` projection.
#[derive(Debug, Clone)]
pub struct BertLayerWeights {
    pub qkv_w: Vec<f32>,
    pub qkv_b: Vec<f32>,
    pub attn_out_w: Vec<f32>,
    pub attn_out_b: Vec<f32>,
    pub attn_ln_w: Vec<f32>,
    pub attn_ln_b: Vec<f32>,
    pub inter_w: Vec<f32>,
    pub inter_b: Vec<f32>,
    pub out_w: Vec<f32>,
    pub out_b: Vec<f32>,
    pub out_ln_w: Vec<f32>,
    pub out_ln_b: Vec<f32>,
}

#[derive(Debug, Clone)]
pub struct BertWeights {
    pub word_embeddings: Vec<f32>,
    pub position_embeddings: Vec<f32>,
    pub token_type_embeddings: Vec<f32>,
    pub emb_ln_w: Vec<f32>,
    pub emb_ln_b: Vec<f32>,
    pub layers: Vec<BertLayerWeights>,
}

/// Reads tensors by name from a safetensors buffer, checking dtype and shape.
struct TensorReader<'a> {
    st: SafeTensors<'a>,
    file: String,
    prefix: String,
}

impl TensorReader<'_> {
    fn get(&self, name: &str, shape: &[usize]) -> Result<Vec<f32>, TextError> {
        let full = format!("{}{}", self.prefix, name);
        let view = self
            .st
            .tensor(&full)
            .map_err(|_| TextError::MissingTensor {
                file: self.file.clone(),
                tensor: full.clone(),
            })?;
        if view.shape() != shape {
            return Err(TextError::BadTensor {
                file: self.file.clone(),
                tensor: full,
                reason: format!("shape {:?}, expected {:?}", view.shape(), shape),
            });
        }
        let data = view.data();
        let bad = |reason: String| TextError::BadTensor {
            file: self.file.clone(),
            tensor: full.clone(),
            reason,
        };
        let values: Vec<f32> = match view.dtype() {
            Dtype::F32 => data
                .chunks_exact(4)
                .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
                .collect(),
            Dtype::F16 => data
                .chunks_exact(2)
                .map(|c| f16_to_f32(u16::from_le_bytes([c[0], c[1]])))
                .collect(),
            Dtype::BF16 => data
                .chunks_exact(2)
                .map(|c| f32::from_bits((u16::from_le_bytes([c[0], c[1]]) as u32) << 16))
                .collect(),
            other => return Err(bad(format!("dtype {other:?}, expected F32, F16 or BF16"))),
        };
        let expected: usize = shape.iter().product();
        if values.len() != expected {
            return Err(bad(format!("{} values, expected {expected}", values.len())));
        }
        if let Some(i) = values.iter().position(|v| !v.is_finite()) {
            return Err(bad(format!("non-finite value at flat index {i}")));
        }
        Ok(values)
    }
}

/// IEEE half to single precision.
fn f16_to_f32(h: u16) -> f32 {
    let sign = ((h >> 15) as u32) << 31;
    let exp = ((h >> 10) & 0x1f) as u32;
    let mant = (h & 0x3ff) as u32;
    let bits = match exp {
        0 if mant == 0 => sign,
        0 => {
            // subnormal: normalise
            let mut e: i32 = -1;
            let mut m = mant;
            while m & 0x400 == 0 {
                m <<= 1;
                e -= 1;
            }
            let exp32 = (127 - 15 + 1 + e) as u32;
            sign | (exp32 << 23) | ((m & 0x3ff) << 13)
        }
        0x1f => sign | 0x7f80_0000 | (mant << 13),
        _ => sign | ((exp + 127 - 15) << 23) | (mant << 13),
    };
    f32::from_bits(bits)
}

impl BertWeights {
    /// Loads Hugging Face `BertModel` tensors (optionally prefixed `bert.`) from a safetensors
    /// buffer. `file` names the file in errors.
    pub fn from_safetensors(
        buffer: &[u8],
        config: &BertConfig,
        file: &str,
    ) -> Result<Self, TextError> {
        let st = SafeTensors::deserialize(buffer).map_err(|e| TextError::Safetensors {
            file: file.to_string(),
            reason: e.to_string(),
        })?;
        let prefix = if st.names().iter().any(|n| n.starts_with("embeddings.")) {
            String::new()
        } else if st.names().iter().any(|n| n.starts_with("bert.embeddings.")) {
            "bert.".to_string()
        } else {
            String::new() // the error will name the first missing tensor
        };
        let r = TensorReader {
            st,
            file: file.to_string(),
            prefix,
        };
        let h = config.hidden_size;
        let i = config.intermediate_size;
        let word_embeddings =
            r.get("embeddings.word_embeddings.weight", &[config.vocab_size, h])?;
        let position_embeddings = r.get(
            "embeddings.position_embeddings.weight",
            &[config.max_position_embeddings, h],
        )?;
        let token_type_embeddings = r.get(
            "embeddings.token_type_embeddings.weight",
            &[config.type_vocab_size, h],
        )?;
        let emb_ln_w = r.get("embeddings.LayerNorm.weight", &[h])?;
        let emb_ln_b = r.get("embeddings.LayerNorm.bias", &[h])?;
        let mut layers = Vec::with_capacity(config.num_hidden_layers);
        for l in 0..config.num_hidden_layers {
            let p = format!("encoder.layer.{l}.");
            let get = |name: &str, shape: &[usize]| r.get(&format!("{p}{name}"), shape);
            let mut qkv_w = Vec::with_capacity(3 * h * h);
            let mut qkv_b = Vec::with_capacity(3 * h);
            for part in ["query", "key", "value"] {
                qkv_w.extend(get(&format!("attention.self.{part}.weight"), &[h, h])?);
                qkv_b.extend(get(&format!("attention.self.{part}.bias"), &[h])?);
            }
            layers.push(BertLayerWeights {
                qkv_w,
                qkv_b,
                attn_out_w: get("attention.output.dense.weight", &[h, h])?,
                attn_out_b: get("attention.output.dense.bias", &[h])?,
                attn_ln_w: get("attention.output.LayerNorm.weight", &[h])?,
                attn_ln_b: get("attention.output.LayerNorm.bias", &[h])?,
                inter_w: get("intermediate.dense.weight", &[i, h])?,
                inter_b: get("intermediate.dense.bias", &[i])?,
                out_w: get("output.dense.weight", &[h, i])?,
                out_b: get("output.dense.bias", &[h])?,
                out_ln_w: get("output.LayerNorm.weight", &[h])?,
                out_ln_b: get("output.LayerNorm.bias", &[h])?,
            });
        }
        Ok(Self {
            word_embeddings,
            position_embeddings,
            token_type_embeddings,
            emb_ln_w,
            emb_ln_b,
            layers,
        })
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
    scores: Vec<f32>,
}

fn ensure(buf: &mut Vec<f32>, len: usize) -> &mut [f32] {
    if buf.len() < len {
        buf.resize(len, 0.0);
    }
    &mut buf[..len]
}

#[derive(Debug, Clone)]
pub struct BertModel {
    pub config: BertConfig,
    pub weights: BertWeights,
    /// Parallelism of the matmuls.
    pub par: Par,
}

impl BertModel {
    pub fn new(config: BertConfig, weights: BertWeights) -> Self {
        Self {
            config,
            weights,
            par: Par::Seq,
        }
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
        if n == 0 {
            return Err(TextError::Empty);
        }
        if n > c.max_position_embeddings {
            return Err(TextError::TooLong {
                tokens: n,
                max: c.max_position_embeddings,
            });
        }
        if let Some(&bad) = ids.iter().find(|&&id| id as usize >= c.vocab_size) {
            return Err(TextError::Tokenizer(format!(
                "token id {bad} outside the model's vocabulary of {}",
                c.vocab_size
            )));
        }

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
            layer_norm(emb, &w.emb_ln_w, &w.emb_ln_b, &mut hidden, n, h, eps);
        }

        let heads = c.num_attention_heads;
        let hd = c.head_dim();
        let inter_dim = c.intermediate_size;
        for layer in &w.layers {
            let qkv = ensure(&mut scratch.qkv, n * 3 * h);
            linear(
                &hidden,
                &layer.qkv_w,
                Some(&layer.qkv_b),
                qkv,
                n,
                h,
                3 * h,
                self.par,
            );
            let ctx = ensure(&mut scratch.ctx, n * h);
            let scores = ensure(&mut scratch.scores, n * n);
            attention(qkv, ctx, scores, n, heads, hd, self.par);
            let proj = ensure(&mut scratch.proj, n * h);
            linear(
                ctx,
                &layer.attn_out_w,
                Some(&layer.attn_out_b),
                proj,
                n,
                h,
                h,
                self.par,
            );
            add_layer_norm(
                &mut hidden,
                proj,
                &layer.attn_ln_w,
                &layer.attn_ln_b,
                n,
                h,
                eps,
            );

            let inter = ensure(&mut scratch.inter, n * inter_dim);
            linear(
                &hidden,
                &layer.inter_w,
                Some(&layer.inter_b),
                inter,
                n,
                h,
                inter_dim,
                self.par,
            );
            gelu_erf(inter);
            linear(
                inter,
                &layer.out_w,
                Some(&layer.out_b),
                proj,
                n,
                inter_dim,
                h,
                self.par,
            );
            add_layer_norm(
                &mut hidden,
                proj,
                &layer.out_ln_w,
                &layer.out_ln_b,
                n,
                h,
                eps,
            );
        }
        Ok(hidden)
    }

    /// Number of parameters held (embeddings + encoder; the pooler is not loaded).
    pub fn n_params(&self) -> usize {
        let w = &self.weights;
        let mut n = w.word_embeddings.len()
            + w.position_embeddings.len()
            + w.token_type_embeddings.len()
            + w.emb_ln_w.len()
            + w.emb_ln_b.len();
        for l in &w.layers {
            n += [
                &l.qkv_w,
                &l.qkv_b,
                &l.attn_out_w,
                &l.attn_out_b,
                &l.attn_ln_w,
                &l.attn_ln_b,
                &l.inter_w,
                &l.inter_b,
                &l.out_w,
                &l.out_b,
                &l.out_ln_w,
                &l.out_ln_b,
            ]
            .iter()
            .map(|v| v.len())
            .sum::<usize>();
        }
        n
    }
}
