//! Reusable inference primitives on preallocated `f32` buffers (row-major, one row per token).
//!
//! Everything here is allocation-free except [`AttentionScratch`], which grows once to the
//! largest size asked for and is then reused. Matrix products go through faer
//! (`faer::linalg::matmul::matmul`); the element-wise kernels are fused loops dispatched to
//! AVX-512 / AVX2 at run time (see `simd`).
//!
//! Conventions:
//! - An activation matrix of `n` rows and `d` columns is a slice of `n * d` floats, row-major.
//! - [`Linear`] stores its weight as PyTorch's `nn.Linear` does: `[out, in]`, row-major, so a
//!   tensor read from a safetensors file written by torch is used as is.
//! - Layer norms use the biased variance (as torch).
//!
//! Used by the PDFactor network (`model`) and by the BERT text encoder (`text`).

use faer::linalg::matmul::matmul;
use faer::{Accum, MatMut, MatRef};
use rayon::prelude::*;

pub use faer::Par;

use crate::core::nn::simd::{exp_f32, gelu_f32, quick_gelu_f32, silu_f32};
use crate::multiversion;

/// Element counts above which the element-wise kernels split their rows over the rayon pool.
const PAR_ELEMS: usize = 1 << 16;

/// Degree of parallelism to use for a matrix product of this size: sequential below about
/// 2 MFLOP (thread hand-off costs more than it saves there), the whole rayon pool above.
pub fn par_for(m: usize, n: usize, k: usize) -> Par {
    if m.saturating_mul(n).saturating_mul(k) < (1 << 20) || rayon::current_num_threads() <= 1 {
        Par::Seq
    } else {
        Par::rayon(0)
    }
}

/// Threads to use for element-wise kernels over `elems` floats.
fn par_threads(elems: usize) -> usize {
    if elems < PAR_ELEMS {
        1
    } else {
        rayon::current_num_threads().max(1)
    }
}

/// Runs `f` on row blocks of `x` (rows of `dim` floats), in parallel when large.
fn for_row_blocks(x: &mut [f32], dim: usize, f: impl Fn(usize, &mut [f32]) + Sync) {
    let rows = x.len().checked_div(dim).unwrap_or(0);
    let threads = par_threads(x.len());
    if threads <= 1 || rows < 2 {
        f(0, x);
        return;
    }
    let rows_per = rows.div_ceil(threads);
    x.par_chunks_mut(rows_per * dim).enumerate().for_each(|(i, chunk)| f(i * rows_per, chunk));
}

// ---------------------------------------------------------------------------------------------
// Matrix products

/// `out[m×n] (=|+=) alpha · a[m×k] · bᵀ` where `b` is `[n×k]` row-major (the torch weight
/// layout). Row strides are the slices' dense widths unless given by the `*_stride` arguments
/// of [`gemm_strided`].
#[allow(clippy::too_many_arguments)]
pub fn gemm_nt(
    out: &mut [f32],
    a: &[f32],
    b: &[f32],
    m: usize,
    n: usize,
    k: usize,
    accumulate: bool,
    par: Par,
) {
    gemm_strided(out, n, a, k, Op::N, b, k, Op::T, m, n, k, 1.0, accumulate, par);
}

/// `out[m×n] (=|+=) a[m×k] · b[k×n]`, all row-major and dense.
#[allow(clippy::too_many_arguments)]
pub fn gemm_nn(
    out: &mut [f32],
    a: &[f32],
    b: &[f32],
    m: usize,
    n: usize,
    k: usize,
    accumulate: bool,
    par: Par,
) {
    gemm_strided(out, n, a, k, Op::N, b, n, Op::N, m, n, k, 1.0, accumulate, par);
}

/// Whether an operand is used as stored (`N`) or transposed (`T`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Op {
    N,
    T,
}

/// General product on row-major strided operands:
/// `out[m×n] (=|+=) alpha · op(a) · op(b)` where `a` is stored row-major with row stride
/// `a_stride` as `[m×k]` (`Op::N`) or `[k×m]` (`Op::T`), likewise `b` as `[k×n]` or `[n×k]`.
/// Panics if a slice is too short for the shape (a programming error, never data-dependent).
#[allow(clippy::too_many_arguments)]
pub fn gemm_strided(
    out: &mut [f32],
    out_stride: usize,
    a: &[f32],
    a_stride: usize,
    a_op: Op,
    b: &[f32],
    b_stride: usize,
    b_op: Op,
    m: usize,
    n: usize,
    k: usize,
    alpha: f32,
    accumulate: bool,
    par: Par,
) {
    if m == 0 || n == 0 {
        return;
    }
    let dst = row_major_mut(out, m, n, out_stride);
    let lhs = match a_op {
        Op::N => MatRef::from_row_major_slice_with_stride(a, m, k, a_stride),
        Op::T => MatRef::from_row_major_slice_with_stride(a, k, m, a_stride).transpose(),
    };
    let rhs = match b_op {
        Op::N => MatRef::from_row_major_slice_with_stride(b, k, n, b_stride),
        Op::T => MatRef::from_row_major_slice_with_stride(b, n, k, b_stride).transpose(),
    };
    let beta = if accumulate { Accum::Add } else { Accum::Replace };
    matmul(dst, beta, lhs, rhs, alpha, par);
}

/// Row-major mutable view with a row stride. (faer 0.24.4's
/// `MatMut::from_row_major_slice_with_stride_mut` swaps the strides and yields a column-major
/// view: do not use it.)
fn row_major_mut(
    slice: &mut [f32],
    rows: usize,
    cols: usize,
    row_stride: usize,
) -> MatMut<'_, f32> {
    assert!(cols <= row_stride || rows <= 1, "row stride {row_stride} < cols {cols}");
    if rows > 0 && cols > 0 {
        assert!(
            slice.len() >= (rows - 1) * row_stride + cols,
            "slice too short for a {rows}x{cols} view"
        );
    }
    // SAFETY: the bounds were checked above and the view borrows `slice` mutably.
    unsafe {
        MatMut::from_raw_parts_mut(slice.as_mut_ptr(), rows, cols, row_stride as isize, 1isize)
    }
}

/// A fully connected layer, weight `[out, in]` row-major as `torch.nn.Linear`.
#[derive(Debug, Clone, PartialEq)]
pub struct Linear {
    pub in_dim: usize,
    pub out_dim: usize,
    pub weight: Vec<f32>,
    pub bias: Option<Vec<f32>>,
}

impl Linear {
    pub fn zeros(in_dim: usize, out_dim: usize, bias: bool) -> Self {
        Self {
            in_dim,
            out_dim,
            weight: vec![0.0; in_dim * out_dim],
            bias: bias.then(|| vec![0.0; out_dim]),
        }
    }

    pub fn num_params(&self) -> usize {
        self.weight.len() + self.bias.as_ref().map_or(0, |b| b.len())
    }

    /// Multiply-adds × 2 for `n` rows.
    pub fn flops(&self, n: usize) -> u64 {
        2 * (n as u64) * (self.in_dim as u64) * (self.out_dim as u64)
    }

    /// `out[n×out] = x[n×in] · Wᵀ + b`. Parallelism chosen by size ([`par_for`]).
    pub fn forward(&self, x: &[f32], n: usize, out: &mut [f32]) {
        self.forward_par(x, n, out, par_for(n, self.out_dim, self.in_dim));
    }

    /// As [`Linear::forward`] with an explicit degree of parallelism.
    pub fn forward_par(&self, x: &[f32], n: usize, out: &mut [f32], par: Par) {
        let out = &mut out[..n * self.out_dim];
        match &self.bias {
            Some(b) => {
                broadcast_rows(out, b);
                gemm_nt(
                    out,
                    &x[..n * self.in_dim],
                    &self.weight,
                    n,
                    self.out_dim,
                    self.in_dim,
                    true,
                    par,
                );
            }
            None => gemm_nt(
                out,
                &x[..n * self.in_dim],
                &self.weight,
                n,
                self.out_dim,
                self.in_dim,
                false,
                par,
            ),
        }
    }
}

/// Copies `row` into every row of `out` (rows of `row.len()`).
pub fn broadcast_rows(out: &mut [f32], row: &[f32]) {
    for chunk in out.chunks_exact_mut(row.len()) {
        chunk.copy_from_slice(row);
    }
}

// ---------------------------------------------------------------------------------------------
// Element-wise kernels

multiversion! {
    fn gelu_slice(x: &mut [f32]) {
        for v in x.iter_mut() {
            *v = gelu_f32(*v);
        }
    }
}

multiversion! {
    fn quick_gelu_slice(x: &mut [f32]) {
        for v in x.iter_mut() {
            *v = quick_gelu_f32(*v);
        }
    }
}

multiversion! {
    fn silu_slice(x: &mut [f32]) {
        for v in x.iter_mut() {
            *v = silu_f32(*v);
        }
    }
}

multiversion! {
    fn silu_copy(x: &[f32], out: &mut [f32]) {
        for (o, v) in out.iter_mut().zip(x) {
            *o = silu_f32(*v);
        }
    }
}

/// Exact GELU in place (torch `nn.GELU()`).
pub fn gelu_inplace(x: &mut [f32]) {
    for_row_blocks(x, 1, |_, c| gelu_slice(c));
}

/// QuickGELU in place, `x · sigmoid(1.702 x)` (OpenAI CLIP's `quick_gelu`).
pub fn quick_gelu_inplace(x: &mut [f32]) {
    for_row_blocks(x, 1, |_, c| quick_gelu_slice(c));
}

/// SiLU in place.
pub fn silu_inplace(x: &mut [f32]) {
    for_row_blocks(x, 1, |_, c| silu_slice(c));
}

/// `out = SiLU(x)`.
pub fn silu(x: &[f32], out: &mut [f32]) {
    silu_copy(x, &mut out[..x.len()]);
}

multiversion! {
    fn add_assign_slice(x: &mut [f32], y: &[f32]) {
        for (a, b) in x.iter_mut().zip(y) {
            *a += *b;
        }
    }
}

/// `x += y`.
pub fn add_inplace(x: &mut [f32], y: &[f32]) {
    add_assign_slice(x, &y[..x.len()]);
}

multiversion! {
    fn gated_add_rows(x: &mut [f32], y: &[f32], gate: &[f32], gate_stride: usize, dim: usize) {
        for (r, (xr, yr)) in x.chunks_exact_mut(dim).zip(y.chunks_exact(dim)).enumerate() {
            let g = &gate[r * gate_stride..r * gate_stride + dim];
            for ((a, b), g) in xr.iter_mut().zip(yr).zip(g) {
                *a += *g * *b;
            }
        }
    }
}

/// Gated residual: `x[r] += gate[r] ⊙ y[r]` for rows of `dim`; `gate_stride` 0 uses the same
/// gate for every row, otherwise row `r` reads `gate[r*gate_stride .. r*gate_stride+dim]`.
pub fn gated_residual(x: &mut [f32], y: &[f32], gate: &[f32], gate_stride: usize, dim: usize) {
    gated_add_rows(x, &y[..x.len()], gate, gate_stride, dim);
}

// ---------------------------------------------------------------------------------------------
// Normalisation

/// Mean and 1/sqrt(var + eps) of one row (two-pass, biased variance).
#[inline(always)]
fn row_stats(x: &[f32], eps: f32) -> (f32, f32) {
    const L: usize = 16;
    let n = x.len() as f32;
    let mut acc = [0.0f32; L];
    let chunks = x.chunks_exact(L);
    let rest = chunks.remainder();
    for c in chunks {
        for i in 0..L {
            acc[i] += c[i];
        }
    }
    let mut sum: f32 = acc.iter().sum();
    sum += rest.iter().sum::<f32>();
    let mean = sum / n;
    let mut acc = [0.0f32; L];
    let chunks = x.chunks_exact(L);
    let rest = chunks.remainder();
    for c in chunks {
        for i in 0..L {
            let d = c[i] - mean;
            acc[i] += d * d;
        }
    }
    let mut ss: f32 = acc.iter().sum();
    ss += rest.iter().map(|v| (v - mean) * (v - mean)).sum::<f32>();
    (mean, 1.0 / (ss / n + eps).sqrt())
}

multiversion! {
    fn layer_norm_rows(x: &[f32], out: &mut [f32], dim: usize, weight: Option<&[f32]>, bias: Option<&[f32]>, eps: f32) {
        for (xr, or) in x.chunks_exact(dim).zip(out.chunks_exact_mut(dim)) {
            let (mean, rstd) = row_stats(xr, eps);
            match (weight, bias) {
                (Some(w), Some(b)) => {
                    for i in 0..dim {
                        or[i] = (xr[i] - mean) * rstd * w[i] + b[i];
                    }
                }
                (Some(w), None) => {
                    for i in 0..dim {
                        or[i] = (xr[i] - mean) * rstd * w[i];
                    }
                }
                (None, Some(b)) => {
                    for i in 0..dim {
                        or[i] = (xr[i] - mean) * rstd + b[i];
                    }
                }
                (None, None) => {
                    for i in 0..dim {
                        or[i] = (xr[i] - mean) * rstd;
                    }
                }
            }
        }
    }
}

/// Layer norm over rows of `dim` (torch `nn.LayerNorm(dim, eps)`; `weight`/`bias` `None` for
/// `elementwise_affine=False`).
pub fn layer_norm(
    x: &[f32],
    out: &mut [f32],
    dim: usize,
    weight: Option<&[f32]>,
    bias: Option<&[f32]>,
    eps: f32,
) {
    let out = &mut out[..x.len()];
    if par_threads(x.len()) <= 1 {
        layer_norm_rows(x, out, dim, weight, bias, eps);
        return;
    }
    let rows = x.len() / dim;
    let per = rows.div_ceil(rayon::current_num_threads()) * dim;
    out.par_chunks_mut(per)
        .zip(x.par_chunks(per))
        .for_each(|(o, xi)| layer_norm_rows(xi, o, dim, weight, bias, eps));
}

multiversion! {
    fn add_layer_norm_rows(x: &mut [f32], delta: &[f32], dim: usize, weight: &[f32], bias: &[f32], eps: f32) {
        for (xr, dr) in x.chunks_exact_mut(dim).zip(delta.chunks_exact(dim)) {
            for i in 0..dim {
                xr[i] += dr[i];
            }
            let (mean, rstd) = row_stats(xr, eps);
            for i in 0..dim {
                xr[i] = (xr[i] - mean) * rstd * weight[i] + bias[i];
            }
        }
    }
}

/// Post-norm residual in place: `x = LayerNorm(x + delta)` over rows of `dim`, with affine
/// `weight`/`bias` (BERT's `LayerNorm(hidden + sublayer(hidden))`).
pub fn add_layer_norm(
    x: &mut [f32],
    delta: &[f32],
    dim: usize,
    weight: &[f32],
    bias: &[f32],
    eps: f32,
) {
    let delta = &delta[..x.len()];
    let (weight, bias) = (&weight[..dim], &bias[..dim]);
    if par_threads(x.len()) <= 1 {
        add_layer_norm_rows(x, delta, dim, weight, bias, eps);
        return;
    }
    let rows = x.len() / dim;
    let per = rows.div_ceil(rayon::current_num_threads()) * dim;
    x.par_chunks_mut(per)
        .zip(delta.par_chunks(per))
        .for_each(|(xi, di)| add_layer_norm_rows(xi, di, dim, weight, bias, eps));
}

/// adaLN modulation for [`layer_norm_modulate`]: `y = LN(x) · (1 + scale) + shift`.
/// `row_stride` 0 applies the same `shift`/`scale` to every row (one condition per
/// sequence); otherwise row `r` reads `shift[r*row_stride ..]` (one condition per row).
#[derive(Debug, Clone, Copy)]
pub struct Modulation<'a> {
    pub shift: &'a [f32],
    pub scale: &'a [f32],
    pub row_stride: usize,
}

multiversion! {
    fn ln_modulate_rows(x: &[f32], out: &mut [f32], dim: usize, shift: &[f32], scale: &[f32], stride: usize, row0: usize, eps: f32) {
        for (r, (xr, or)) in x.chunks_exact(dim).zip(out.chunks_exact_mut(dim)).enumerate() {
            let (mean, rstd) = row_stats(xr, eps);
            let off = (row0 + r) * stride;
            let sh = &shift[off..off + dim];
            let sc = &scale[off..off + dim];
            for i in 0..dim {
                or[i] = (xr[i] - mean) * rstd * (1.0 + sc[i]) + sh[i];
            }
        }
    }
}

/// Fused layer norm (no affine) + adaLN modulation, rows of `dim`.
pub fn layer_norm_modulate(x: &[f32], out: &mut [f32], dim: usize, m: Modulation<'_>, eps: f32) {
    let out = &mut out[..x.len()];
    if par_threads(x.len()) <= 1 {
        ln_modulate_rows(x, out, dim, m.shift, m.scale, m.row_stride, 0, eps);
        return;
    }
    let rows = x.len() / dim;
    let per_rows = rows.div_ceil(rayon::current_num_threads());
    let per = per_rows * dim;
    out.par_chunks_mut(per).zip(x.par_chunks(per)).enumerate().for_each(|(i, (o, xi))| {
        ln_modulate_rows(xi, o, dim, m.shift, m.scale, m.row_stride, i * per_rows, eps)
    });
}

// ---------------------------------------------------------------------------------------------
// Softmax and attention

multiversion! {
    fn softmax_row(x: &mut [f32]) {
        const L: usize = 16;
        let mut mx = [f32::NEG_INFINITY; L];
        let chunks = x.chunks_exact(L);
        let rest = chunks.remainder();
        for c in chunks {
            for i in 0..L {
                mx[i] = mx[i].max(c[i]);
            }
        }
        let mut m = mx.iter().fold(f32::NEG_INFINITY, |a, &b| a.max(b));
        for &v in rest {
            m = m.max(v);
        }
        if m == f32::NEG_INFINITY {
            m = 0.0;
        }
        let mut acc = [0.0f32; L];
        let mut chunks = x.chunks_exact_mut(L);
        for c in &mut chunks {
            for i in 0..L {
                let e = exp_f32(c[i] - m);
                c[i] = e;
                acc[i] += e;
            }
        }
        let mut s: f32 = acc.iter().sum();
        for v in chunks.into_remainder() {
            let e = exp_f32(*v - m);
            *v = e;
            s += e;
        }
        let inv = 1.0 / s;
        for v in x.iter_mut() {
            *v *= inv;
        }
    }
}

multiversion! {
    fn add_bias_to_rows(x: &mut [f32], ncols: usize, bias: &[f32]) {
        for row in x.chunks_exact_mut(ncols) {
            for (v, b) in row.iter_mut().zip(bias) {
                *v += *b;
            }
        }
    }
}

/// Softmax over each row of `ncols` (numerically stable), in place.
pub fn softmax_rows(x: &mut [f32], ncols: usize) {
    for_row_blocks(x, ncols, |_, block| {
        for row in block.chunks_exact_mut(ncols) {
            softmax_row(row);
        }
    });
}

/// Rows of a row-major matrix with an arbitrary row stride (e.g. the q, k or v part of a
/// fused `[n × 3d]` qkv buffer: `StridedRows { data: &qkv[d..], stride: 3 * d }`).
#[derive(Debug, Clone, Copy)]
pub struct StridedRows<'a> {
    pub data: &'a [f32],
    pub stride: usize,
}

/// Scratch for [`attention`]; grows to the largest size needed, then is reused.
#[derive(Debug, Default, Clone)]
pub struct AttentionScratch {
    buf: Vec<f32>,
}

impl AttentionScratch {
    pub fn new() -> Self {
        Self::default()
    }
}

/// Query rows per work item: a block of scores `QUERY_BLOCK × n_kv` stays in L2 (128 measured
/// ~10% faster than 64 and 32 at tiny sizes).
const QUERY_BLOCK: usize = 128;

struct SyncPtr(*mut f32);
// SAFETY: used only to hand disjoint output regions to worker threads (see `attention`).
unsafe impl Sync for SyncPtr {}
unsafe impl Send for SyncPtr {}

/// Which keys each query may see in [`attention_masked`].
#[derive(Debug, Clone, Copy)]
pub enum AttentionMask<'a> {
    /// Every query sees every key.
    None,
    /// `bias[j]` (length `n_kv`) is added to every query's score for key `j`, e.g. 0 / −∞ (or
    /// −1e4 as BERT) for padded keys.
    KeyBias(&'a [f32]),
    /// Causal (autoregressive, as CLIP's text transformer): the queries are the last `n_q` of
    /// the `n_kv` positions, and query `i` sees keys `0 ..= i + (n_kv − n_q)` only. Masked keys
    /// get a weight of exactly 0 (they are left out of the softmax, not given a large negative
    /// score).
    Causal,
}

/// Multi-head scaled dot-product attention without a mask, or with a key bias:
/// [`attention_masked`] with [`AttentionMask::None`] or [`AttentionMask::KeyBias`].
#[allow(clippy::too_many_arguments)]
pub fn attention(
    q: StridedRows<'_>,
    k: StridedRows<'_>,
    v: StridedRows<'_>,
    n_q: usize,
    n_kv: usize,
    heads: usize,
    head_dim: usize,
    key_bias: Option<&[f32]>,
    out: &mut [f32],
    scratch: &mut AttentionScratch,
    par: Par,
) {
    let mask = match key_bias {
        Some(b) => AttentionMask::KeyBias(b),
        None => AttentionMask::None,
    };
    attention_masked(q, k, v, n_q, n_kv, heads, head_dim, mask, out, scratch, par);
}

/// Multi-head scaled dot-product attention:
/// `out[i, h·hd..(h+1)·hd] = Σ_j softmax_j(q_i·k_j / sqrt(hd) [+ mask]) v_j` per head `h`,
/// for `n_q` query rows and `n_kv` key/value rows, each row holding `heads × head_dim`
/// numbers head after head (torch's `x.view(n, heads, hd)`); see [`AttentionMask`] for the
/// masks. `out` is dense `[n_q × heads·head_dim]`. Work is split over (head, query block)
/// items; with `Par::Rayon` the items are spread over the pool. Panics (programming errors)
/// if `out` is too small or a causal mask has fewer keys than queries.
#[allow(clippy::too_many_arguments)]
pub fn attention_masked(
    q: StridedRows<'_>,
    k: StridedRows<'_>,
    v: StridedRows<'_>,
    n_q: usize,
    n_kv: usize,
    heads: usize,
    head_dim: usize,
    mask: AttentionMask<'_>,
    out: &mut [f32],
    scratch: &mut AttentionScratch,
    par: Par,
) {
    let width = heads * head_dim;
    assert!(out.len() >= n_q * width, "attention: output too small");
    if n_q == 0 || n_kv == 0 {
        return;
    }
    // Keys visible to query row `i` (0-based among the queries) under a causal mask.
    let causal_offset = match mask {
        AttentionMask::Causal => {
            assert!(n_kv >= n_q, "causal attention: {n_kv} keys < {n_q} queries");
            Some(n_kv - n_q)
        }
        _ => None,
    };
    let threads = match par {
        Par::Seq => 1,
        Par::Rayon(t) => t.get(),
    };
    let blocks = n_q.div_ceil(QUERY_BLOCK);
    let items = heads * blocks;
    let threads = threads.min(items).max(1);
    let per = QUERY_BLOCK * n_kv;
    if scratch.buf.len() < threads * per {
        scratch.buf.resize(threads * per, 0.0);
    }
    let scale = 1.0 / (head_dim as f32).sqrt();
    let out_ptr = SyncPtr(out.as_mut_ptr());
    let out_ptr = &out_ptr;
    let run = |t: usize, s: &mut [f32]| {
        let mut item = t;
        while item < items {
            let h = item / blocks;
            let b = item % blocks;
            let q0 = b * QUERY_BLOCK;
            let rows = QUERY_BLOCK.min(n_q - q0);
            // Keys any row of this block may see (all, unless causal).
            let kv = causal_offset.map_or(n_kv, |off| (q0 + rows + off).min(n_kv));
            let scores = &mut s[..rows * kv];
            // scores = scale · Q_blk · K_hᵀ
            gemm_strided(
                scores,
                kv,
                &q.data[q0 * q.stride + h * head_dim..],
                q.stride,
                Op::N,
                &k.data[h * head_dim..],
                k.stride,
                Op::T,
                rows,
                kv,
                head_dim,
                scale,
                false,
                Par::Seq,
            );
            match (mask, causal_offset) {
                (AttentionMask::KeyBias(bias), _) => {
                    add_bias_to_rows(scores, kv, &bias[..kv]);
                    for row in scores.chunks_exact_mut(kv) {
                        softmax_row(row);
                    }
                }
                (_, Some(off)) => {
                    for (r, row) in scores.chunks_exact_mut(kv).enumerate() {
                        let visible = (q0 + r + off + 1).min(kv);
                        softmax_row(&mut row[..visible]);
                        row[visible..].fill(0.0);
                    }
                }
                _ => {
                    for row in scores.chunks_exact_mut(kv) {
                        softmax_row(row);
                    }
                }
            }
            // out[q0.., h·hd..] = P · V_h
            // SAFETY: item (h, b) writes only rows q0..q0+rows, columns h·hd..(h+1)·hd of
            // `out`; items are disjoint and each is processed by exactly one thread; `out` is
            // exclusively borrowed for the whole call and large enough (asserted above).
            let dst = unsafe {
                MatMut::from_raw_parts_mut(
                    out_ptr.0.add(q0 * width + h * head_dim),
                    rows,
                    head_dim,
                    width as isize,
                    1isize,
                )
            };
            let lhs = MatRef::from_row_major_slice(&*scores, rows, kv);
            let rhs = MatRef::from_row_major_slice_with_stride(
                &v.data[h * head_dim..],
                kv,
                head_dim,
                v.stride,
            );
            matmul(dst, Accum::Replace, lhs, rhs, 1.0, Par::Seq);
            item += threads;
        }
    };
    if threads == 1 {
        run(0, &mut scratch.buf[..per]);
    } else {
        scratch.buf[..threads * per].par_chunks_mut(per).enumerate().for_each(|(t, s)| run(t, s));
    }
}

/// FLOPs of [`attention`] (the two products; softmax not counted).
pub fn attention_flops(n_q: usize, n_kv: usize, heads: usize, head_dim: usize) -> u64 {
    4 * (n_q as u64) * (n_kv as u64) * (heads as u64) * (head_dim as u64)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn rand_vec(rng: &mut ChaCha8Rng, n: usize) -> Vec<f32> {
        (0..n).map(|_| rng.random_range(-1.0f32..1.0)).collect()
    }

    #[test]
    fn linear_matches_naive() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        for &(n, i, o) in &[(1, 3, 5), (7, 16, 9), (130, 64, 200)] {
            let lin = Linear {
                in_dim: i,
                out_dim: o,
                weight: rand_vec(&mut rng, i * o),
                bias: Some(rand_vec(&mut rng, o)),
            };
            let x = rand_vec(&mut rng, n * i);
            let mut y = vec![0.0; n * o];
            lin.forward(&x, n, &mut y);
            for r in 0..n {
                for c in 0..o {
                    let mut want = lin.bias.as_ref().unwrap()[c] as f64;
                    for t in 0..i {
                        want += x[r * i + t] as f64 * lin.weight[c * i + t] as f64;
                    }
                    assert!(
                        (y[r * o + c] as f64 - want).abs() < 1e-4,
                        "{n} {i} {o} r{r} c{c} got {} want {want}",
                        y[r * o + c]
                    );
                }
            }
            let mut y2 = vec![0.0; n * o];
            lin.forward_par(&x, n, &mut y2, Par::rayon(2));
            for (a, b) in y.iter().zip(&y2) {
                assert!((a - b).abs() < 1e-4);
            }
        }
    }

    #[test]
    fn layer_norm_and_modulate() {
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        let dim = 37;
        let n = 5;
        let x: Vec<f32> = rand_vec(&mut rng, n * dim).iter().map(|v| v * 3.0 + 1.0).collect();
        let w = rand_vec(&mut rng, dim);
        let b = rand_vec(&mut rng, dim);
        let mut y = vec![0.0; n * dim];
        layer_norm(&x, &mut y, dim, Some(&w), Some(&b), 1e-5);
        let shift = rand_vec(&mut rng, n * dim);
        let scale = rand_vec(&mut rng, n * dim);
        let mut z = vec![0.0; n * dim];
        layer_norm_modulate(
            &x,
            &mut z,
            dim,
            Modulation { shift: &shift, scale: &scale, row_stride: dim },
            1e-5,
        );
        let mut z0 = vec![0.0; n * dim];
        layer_norm_modulate(
            &x,
            &mut z0,
            dim,
            Modulation { shift: &shift[..dim], scale: &scale[..dim], row_stride: 0 },
            1e-5,
        );
        for r in 0..n {
            let row = &x[r * dim..(r + 1) * dim];
            let mean = row.iter().map(|&v| v as f64).sum::<f64>() / dim as f64;
            let var = row.iter().map(|&v| (v as f64 - mean).powi(2)).sum::<f64>() / dim as f64;
            for i in 0..dim {
                let nrm = (row[i] as f64 - mean) / (var + 1e-5).sqrt();
                assert!((y[r * dim + i] as f64 - (nrm * w[i] as f64 + b[i] as f64)).abs() < 1e-5);
                let want = nrm * (1.0 + scale[r * dim + i] as f64) + shift[r * dim + i] as f64;
                assert!((z[r * dim + i] as f64 - want).abs() < 1e-5);
                let want0 = nrm * (1.0 + scale[i] as f64) + shift[i] as f64;
                assert!((z0[r * dim + i] as f64 - want0).abs() < 1e-5);
            }
        }
    }

    #[test]
    fn large_layer_norm_parallel_equals_sequential() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let dim = 256;
        let n = 700;
        let x = rand_vec(&mut rng, n * dim);
        let shift = rand_vec(&mut rng, dim);
        let scale = rand_vec(&mut rng, dim);
        let mut a = vec![0.0; n * dim];
        layer_norm_modulate(
            &x,
            &mut a,
            dim,
            Modulation { shift: &shift, scale: &scale, row_stride: 0 },
            1e-6,
        );
        let mut b = vec![0.0; n * dim];
        ln_modulate_rows(&x, &mut b, dim, &shift, &scale, 0, 0, 1e-6);
        assert_eq!(a, b);
    }

    #[test]
    fn softmax_rows_sum_to_one_and_handle_extremes() {
        let mut x = vec![1.0, 2.0, 3.0, -1e30, 1000.0, 1000.0, f32::NEG_INFINITY, 0.0];
        softmax_rows(&mut x, 4);
        let e = [1f64.exp(), 2f64.exp(), 3f64.exp()];
        let s: f64 = e.iter().sum();
        for i in 0..3 {
            assert!((x[i] as f64 - e[i] / s).abs() < 1e-6);
        }
        assert!(x[3] < 1e-30);
        assert!((x[4] - 0.5).abs() < 1e-6 && (x[5] - 0.5).abs() < 1e-6);
        assert!(x[6] < 1e-30);
        assert!(x.iter().all(|v| v.is_finite()));
    }

    fn naive_attention(
        qkv: &[f32],
        n: usize,
        heads: usize,
        hd: usize,
        bias: Option<&[f32]>,
    ) -> Vec<f32> {
        let w = heads * hd;
        let mut out = vec![0.0f32; n * w];
        for h in 0..heads {
            for i in 0..n {
                let mut s = vec![0.0f64; n];
                for j in 0..n {
                    let mut d = 0.0f64;
                    for t in 0..hd {
                        d += qkv[i * 3 * w + h * hd + t] as f64
                            * qkv[j * 3 * w + w + h * hd + t] as f64;
                    }
                    s[j] = d / (hd as f64).sqrt() + bias.map_or(0.0, |b| b[j] as f64);
                }
                let m = s.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
                let z: f64 = s.iter().map(|v| (v - m).exp()).sum();
                for t in 0..hd {
                    let mut acc = 0.0;
                    for j in 0..n {
                        acc += (s[j] - m).exp() / z * qkv[j * 3 * w + 2 * w + h * hd + t] as f64;
                    }
                    out[i * w + h * hd + t] = acc as f32;
                }
            }
        }
        out
    }

    #[test]
    fn attention_matches_naive() {
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        for &(n, heads, hd, par) in
            &[(5, 2, 8, Par::Seq), (150, 3, 16, Par::rayon(2)), (70, 4, 6, Par::rayon(3))]
        {
            let w = heads * hd;
            let qkv: Vec<f32> = rand_vec(&mut rng, n * 3 * w).iter().map(|v| v * 2.0).collect();
            let bias: Vec<f32> = (0..n).map(|j| if j % 7 == 3 { -1e4 } else { 0.0 }).collect();
            for b in [None, Some(bias.as_slice())] {
                let want = naive_attention(&qkv, n, heads, hd, b);
                let mut out = vec![0.0; n * w];
                let mut scratch = AttentionScratch::new();
                attention(
                    StridedRows { data: &qkv, stride: 3 * w },
                    StridedRows { data: &qkv[w..], stride: 3 * w },
                    StridedRows { data: &qkv[2 * w..], stride: 3 * w },
                    n,
                    n,
                    heads,
                    hd,
                    b,
                    &mut out,
                    &mut scratch,
                    par,
                );
                for (a, b) in out.iter().zip(&want) {
                    assert!((a - b).abs() < 1e-5, "{a} vs {b}");
                }
            }
        }
    }

    /// Causal attention against f64 loops that attend only to keys `j <= i + (n_kv - n_q)`,
    /// for self-attention (n_q = n_kv, several query blocks) and for the last `n_q` queries.
    #[test]
    fn causal_attention_matches_naive() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        for &(n_kv, n_q, heads, hd, par) in &[
            (9, 9, 2, 4, Par::Seq),
            (300, 300, 2, 8, Par::rayon(2)),
            (40, 13, 3, 5, Par::rayon(2)),
        ] {
            let w = heads * hd;
            let qkv: Vec<f32> = rand_vec(&mut rng, n_kv * 3 * w).iter().map(|v| v * 2.0).collect();
            let off = n_kv - n_q;
            let mut want = vec![0.0f32; n_q * w];
            for h in 0..heads {
                for i in 0..n_q {
                    let qi = off + i;
                    let visible = qi + 1;
                    let s: Vec<f64> = (0..visible)
                        .map(|j| {
                            (0..hd)
                                .map(|t| {
                                    qkv[qi * 3 * w + h * hd + t] as f64
                                        * qkv[j * 3 * w + w + h * hd + t] as f64
                                })
                                .sum::<f64>()
                                / (hd as f64).sqrt()
                        })
                        .collect();
                    let m = s.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
                    let z: f64 = s.iter().map(|v| (v - m).exp()).sum();
                    for t in 0..hd {
                        want[i * w + h * hd + t] = (0..visible)
                            .map(|j| {
                                (s[j] - m).exp() / z * qkv[j * 3 * w + 2 * w + h * hd + t] as f64
                            })
                            .sum::<f64>() as f32;
                    }
                }
            }
            let mut out = vec![f32::NAN; n_q * w];
            let mut scratch = AttentionScratch::new();
            attention_masked(
                StridedRows { data: &qkv[off * 3 * w..], stride: 3 * w },
                StridedRows { data: &qkv[w..], stride: 3 * w },
                StridedRows { data: &qkv[2 * w..], stride: 3 * w },
                n_q,
                n_kv,
                heads,
                hd,
                AttentionMask::Causal,
                &mut out,
                &mut scratch,
                par,
            );
            let worst = out.iter().zip(&want).map(|(a, b)| (a - b).abs()).fold(0.0f32, f32::max);
            assert!(worst < 1e-5, "n_kv {n_kv} n_q {n_q}: max abs diff {worst}");
            // The first query of a self-attention sees only itself: its output is its value.
            if off == 0 {
                for t in 0..w {
                    assert!((out[t] - qkv[2 * w + t]).abs() < 1e-6);
                }
            }
        }
    }

    #[test]
    fn add_layer_norm_equals_add_then_layer_norm() {
        let mut rng = ChaCha8Rng::seed_from_u64(6);
        for &(n, dim) in &[(3, 37), (400, 384)] {
            let x = rand_vec(&mut rng, n * dim);
            let d: Vec<f32> = rand_vec(&mut rng, n * dim).iter().map(|v| v * 5.0).collect();
            let w = rand_vec(&mut rng, dim);
            let b = rand_vec(&mut rng, dim);
            let sum: Vec<f32> = x.iter().zip(&d).map(|(a, b)| a + b).collect();
            let mut want = vec![0.0; n * dim];
            layer_norm(&sum, &mut want, dim, Some(&w), Some(&b), 1e-12);
            let mut got = x.clone();
            add_layer_norm(&mut got, &d, dim, &w, &b, 1e-12);
            for (a, b) in got.iter().zip(&want) {
                assert!((a - b).abs() < 1e-5, "{a} vs {b}");
            }
        }
    }

    #[test]
    fn quick_gelu_is_x_sigmoid_1702x() {
        let xs: Vec<f32> = (-400..=400).map(|i| i as f32 * 0.05).collect();
        let mut y = xs.clone();
        quick_gelu_inplace(&mut y);
        for (&x, &g) in xs.iter().zip(&y) {
            let want = x as f64 / (1.0 + (-1.702 * x as f64).exp());
            assert!((g as f64 - want).abs() < 1e-6 * (1.0 + want.abs()), "x {x}: {g} vs {want}");
        }
        // Differs from the exact GELU (the two are not interchangeable).
        let mut e = xs.clone();
        gelu_inplace(&mut e);
        assert!(y.iter().zip(&e).any(|(a, b)| (a - b).abs() > 1e-2));
    }

    #[test]
    fn gated_residual_per_row_and_shared() {
        let mut x = vec![1.0, 1.0, 2.0, 2.0];
        gated_residual(&mut x, &[1.0, 2.0, 3.0, 4.0], &[0.5, 0.0], 0, 2);
        assert_eq!(x, vec![1.5, 1.0, 3.5, 2.0]);
        let mut x = vec![0.0; 4];
        gated_residual(&mut x, &[1.0, 1.0, 1.0, 1.0], &[1.0, 2.0, 3.0, 4.0], 2, 2);
        assert_eq!(x, vec![1.0, 2.0, 3.0, 4.0]);
    }
}
