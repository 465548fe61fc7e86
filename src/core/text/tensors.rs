//! Reading text-encoder tensors from a safetensors buffer by name, with dtype conversion
//! (F32, F16, BF16 → f32) and shape checks; shared by the BERT and CLIP loaders.

use safetensors::{Dtype, SafeTensors};

use super::TextError;
use crate::core::nn::layers::Linear;

/// Reads tensors by name (after an optional prefix) from a safetensors buffer, checking dtype,
/// shape and finiteness. Errors name the file and the full tensor name.
pub struct TensorReader<'a> {
    st: SafeTensors<'a>,
    file: String,
    prefix: String,
}

impl<'a> TensorReader<'a> {
    /// Parses `buffer` (`file` names it in errors); tensor names are looked up as
    /// `prefix + name`.
    pub fn new(buffer: &'a [u8], file: &str) -> Result<Self, TextError> {
        let st = SafeTensors::deserialize(buffer).map_err(|e| TextError::Safetensors {
            file: file.to_string(),
            reason: e.to_string(),
        })?;
        Ok(Self { st, file: file.to_string(), prefix: String::new() })
    }

    /// Sets the name prefix to the first of `candidates` under which a tensor named `probe`
    /// exists (e.g. `["", "bert."]` with `"embeddings.word_embeddings.weight"`); leaves it
    /// empty when none matches, so that the first missing tensor is named in the error.
    pub fn detect_prefix(&mut self, candidates: &[&str], probe: &str) {
        let names = self.st.names();
        self.prefix = candidates
            .iter()
            .find(|p| names.iter().any(|n| **n == format!("{p}{probe}")))
            .map(|p| p.to_string())
            .unwrap_or_default();
    }

    /// The prefix in use.
    pub fn prefix(&self) -> &str {
        &self.prefix
    }

    /// The tensor `prefix + name` as f32, which must have exactly `shape`.
    pub fn get(&self, name: &str, shape: &[usize]) -> Result<Vec<f32>, TextError> {
        let full = format!("{}{}", self.prefix, name);
        let view = self.st.tensor(&full).map_err(|_| TextError::MissingTensor {
            file: self.file.clone(),
            tensor: full.clone(),
        })?;
        let bad = |reason: String| TextError::BadTensor {
            file: self.file.clone(),
            tensor: full.clone(),
            reason,
        };
        if view.shape() != shape {
            return Err(bad(format!("shape {:?}, expected {:?}", view.shape(), shape)));
        }
        let data = view.data();
        let values: Vec<f32> = match view.dtype() {
            Dtype::F32 => {
                data.chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect()
            }
            Dtype::F16 => {
                data.chunks_exact(2).map(|c| f16_to_f32(u16::from_le_bytes([c[0], c[1]]))).collect()
            }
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

    /// A `torch.nn.Linear` stored as `{name}.weight` `[out, in]` and `{name}.bias` `[out]`.
    pub fn linear(&self, name: &str, in_dim: usize, out_dim: usize) -> Result<Linear, TextError> {
        Ok(Linear {
            in_dim,
            out_dim,
            weight: self.get(&format!("{name}.weight"), &[out_dim, in_dim])?,
            bias: Some(self.get(&format!("{name}.bias"), &[out_dim])?),
        })
    }

    /// Several `[dim, dim]` linears (e.g. the query, key and value projections) fused into one
    /// `[parts·dim, dim]` layer whose outputs are the parts side by side.
    pub fn fused_linear(&self, names: &[String], dim: usize) -> Result<Linear, TextError> {
        let mut weight = Vec::with_capacity(names.len() * dim * dim);
        let mut bias = Vec::with_capacity(names.len() * dim);
        for name in names {
            let part = self.linear(name, dim, dim)?;
            weight.extend(part.weight);
            bias.extend(part.bias.unwrap_or_default());
        }
        Ok(Linear { in_dim: dim, out_dim: names.len() * dim, weight, bias: Some(bias) })
    }

    /// A layer norm's `{name}.weight` and `{name}.bias`, each `[dim]`.
    pub fn layer_norm(&self, name: &str, dim: usize) -> Result<LayerNormWeights, TextError> {
        Ok(LayerNormWeights {
            weight: self.get(&format!("{name}.weight"), &[dim])?,
            bias: self.get(&format!("{name}.bias"), &[dim])?,
        })
    }
}

/// Affine parameters of a `torch.nn.LayerNorm`.
#[derive(Debug, Clone, PartialEq)]
pub struct LayerNormWeights {
    /// γ, `[dim]`.
    pub weight: Vec<f32>,
    /// β, `[dim]`.
    pub bias: Vec<f32>,
}

impl LayerNormWeights {
    /// Number of parameters.
    pub fn num_params(&self) -> usize {
        self.weight.len() + self.bias.len()
    }
}

/// IEEE half to single precision (exact; subnormals, infinities and NaN included).
pub fn f16_to_f32(h: u16) -> f32 {
    let sign = ((h >> 15) as u32) << 31;
    let exp = ((h >> 10) & 0x1f) as u32;
    let mant = (h & 0x3ff) as u32;
    let bits = match exp {
        0 if mant == 0 => sign,
        0 => {
            // subnormal: mant · 2⁻²⁴, exact in f32
            let v = mant as f32 * (1.0 / 16_777_216.0);
            return if sign != 0 { -v } else { v };
        }
        0x1f => sign | 0x7f80_0000 | (mant << 13),
        _ => sign | ((exp + 127 - 15) << 23) | (mant << 13),
    };
    f32::from_bits(bits)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn f16_conversion_known_values() {
        assert_eq!(f16_to_f32(0x0000), 0.0);
        assert!(f16_to_f32(0x8000).is_sign_negative());
        assert_eq!(f16_to_f32(0x3c00), 1.0);
        assert_eq!(f16_to_f32(0xc000), -2.0);
        assert_eq!(f16_to_f32(0x3555), 0.333_251_95);
        assert_eq!(f16_to_f32(0x7bff), 65504.0);
        assert_eq!(f16_to_f32(0x0001), 2f32.powi(-24)); // smallest subnormal
        assert_eq!(f16_to_f32(0x03ff), 1023.0 * 2f32.powi(-24)); // largest subnormal
        assert_eq!(f16_to_f32(0x7c00), f32::INFINITY);
        assert!(f16_to_f32(0x7e00).is_nan());
    }
}
