//! Neural-network layers shared by the policy network and the text encoders: linear, layer
//! norm, adaLN modulate, GELU/SiLU, softmax, attention (`layers`) on SIMD kernels with runtime
//! CPU dispatch (`simd`).

pub mod layers;
pub mod simd;
