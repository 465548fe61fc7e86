//! BERT encoder forward pass (inference only) on faer.
//!
//! Layout conventions: activations are row-major `[n_tokens, dim]` slices; linear weights are
//! held transposed from PyTorch's `[out_dim, in_dim]`, i.e. row-major `[in_dim, out_dim]`, so
//! `y = x · wt + b` (transposed once at load; see [`linear`]).
//!
//! Note for faer 0.24.4: `MatMut::from_row_major_slice_with_stride_mut` builds a column-major
//! view (its strides are swapped); [`attention`] builds the strided row-major output view as a
//! transposed column-major one instead.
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

/// `out[n, out_dim] = x[n, in_dim] · wt[in_dim, out_dim] + b[out_dim]`.
///
/// `wt` is PyTorch's `weight` transposed (row-major `[in_dim, out_dim]`): done once at load, it
/// makes the small-`n` matmuls about 25% faster than multiplying by a transposed view.
#[allow(clippy::too_many_arguments)]
pub fn linear(
    x: &[f32],
    wt: &[f32],
    b: Option<&[f32]>,
    out: &mut [f32],
    n: usize,
    in_dim: usize,
    out_dim: usize,
    par: Par,
) {
    debug_assert_eq!(x.len(), n * in_dim);
    debug_assert_eq!(wt.len(), in_dim * out_dim);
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
    let rhs = MatRef::from_row_major_slice(wt, in_dim, out_dim);
    let dst = MatMut::from_row_major_slice_mut(out, n, out_dim);
    matmul(dst, accum, lhs, rhs, 1.0f32, par);
}

/// Row-major `[rows, cols]` to row-major `[cols, rows]`.
pub fn transpose(w: &[f32], rows: usize, cols: usize) -> Vec<f32> {
    let mut t = vec![0.0f32; w.len()];
    for r in 0..rows {
        for c in 0..cols {
            t[c * rows + r] = w[r * cols + c];
        }
    }
    t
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
        *v = 0.5 * *v * (1.0 + erf(*v * std::f32::consts::FRAC_1_SQRT_2));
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

/// Error function, f32: the rational approximation `x·P(x²)/Q(x²)` on `[-4, 4]` used by Eigen
/// (and XLA/MLIR) for single precision; branch-free so the GELU loop vectorises (plain `*`/`+`:
/// `mul_add` would be a libm call without the `fma` target feature). Max abs error
/// about 2e-7 (checked against a double-precision series in the tests).
#[inline(always)]
#[allow(clippy::excessive_precision)]
pub fn erf(x: f32) -> f32 {
    const ALPHA: [f32; 7] = [
        -2.72614225801306e-10,
        2.77068142495902e-08,
        -2.10102402082508e-06,
        -5.69250639462346e-05,
        -7.34990630326855e-04,
        -2.95459980854025e-03,
        -1.60960333262415e-02,
    ];
    const BETA: [f32; 5] = [
        -1.45660718464996e-05,
        -2.13374055278905e-04,
        -1.68282697438203e-03,
        -7.37332916720468e-03,
        -1.42647390514189e-02,
    ];
    let x = x.clamp(-4.0, 4.0);
    let x2 = x * x;
    let mut p = ALPHA[0];
    for &a in &ALPHA[1..] {
        p = p * x2 + a;
    }
    let mut q = BETA[0];
    for &b in &BETA[1..] {
        q = q * x2 + b;
    }
    (x * p / q).clamp(-1.0, 1.0)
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
        if self.num_attention_heads == 0
            || !self.hidden_size.is_multiple_of(self.num_attention_heads)
        {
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

/// One encoder layer. Linear weights are stored transposed, `[in, out]` (see [`linear`]); Q, K
/// and V are fused into one `[hidden, 3·hidden]` projection.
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
            // PyTorch [out, in] → [in, out]; Q, K, V side by side.
            let mut qkv_w = vec![0.0f32; h * 3 * h];
            let mut qkv_b = Vec::with_capacity(3 * h);
            for (k, part) in ["query", "key", "value"].iter().enumerate() {
                let wt = transpose(
                    &get(&format!("attention.self.{part}.weight"), &[h, h])?,
                    h,
                    h,
                );
                for (dst, src) in qkv_w.chunks_exact_mut(3 * h).zip(wt.chunks_exact(h)) {
                    dst[k * h..(k + 1) * h].copy_from_slice(src);
                }
                qkv_b.extend(get(&format!("attention.self.{part}.bias"), &[h])?);
            }
            layers.push(BertLayerWeights {
                qkv_w,
                qkv_b,
                attn_out_w: transpose(&get("attention.output.dense.weight", &[h, h])?, h, h),
                attn_out_b: get("attention.output.dense.bias", &[h])?,
                attn_ln_w: get("attention.output.LayerNorm.weight", &[h])?,
                attn_ln_b: get("attention.output.LayerNorm.bias", &[h])?,
                inter_w: transpose(&get("intermediate.dense.weight", &[i, h])?, i, h),
                inter_b: get("intermediate.dense.bias", &[i])?,
                out_w: transpose(&get("output.dense.weight", &[h, i])?, h, i),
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
    /// Parallelism of the linear layers (the per-head attention matmuls are tiny and always run
    /// sequentially). Default: rayon on all of its threads.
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
            attention(qkv, ctx, scores, n, heads, hd, Par::Seq);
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
