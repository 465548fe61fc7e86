//! The PDFactor network (issue 3): point featurizer, tri-perspective planes, TPV transformer
//! with adaLN and 3D RoPE, triplane field, denoising MLP and heads, on faer matmuls and fused
//! allocation-free kernels.

pub mod layers;
pub mod simd;
