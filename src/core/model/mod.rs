//! The PDFactor network: point featurizer, tri-perspective planes, TPV transformer
//! with adaLN and 3D RoPE, triplane field, denoising MLP and heads, on faer matmuls and fused
//! allocation-free kernels.
//!
//! - [`config`]: [`ModelConfig`] and the presets micro / tiny / small / base.
//! - [`layers`]: reusable primitives (linear, layer norm, adaLN modulate, GELU/SiLU, softmax,
//!   attention), also used by the text encoder.
//! - [`weights`]: parameter names and shapes (the contract with the trainer), safetensors IO.
//! - [`network`]: [`Model`] (encoder, denoiser, heads) and the forward pass, documented step by
//!   step.
//! - [`policy`]: [`PdfactorPolicy`], the [`crate::core::policy::Policy`] implementation.
//! - [`inspect`]: parameter/FLOP report and a quick benchmark.
//! - [`zoom`]: PDFactor-2's second-stage view of the scene, zoomed in on the first stage's
//!   translation.
//!
//! ```no_run
//! use pdfactor::core::cloud::SceneBounds;
//! use pdfactor::core::model::{Model, ModelConfig, PdfactorPolicy, PolicyConfig};
//! # fn encoder() -> Box<dyn pdfactor::core::text::LanguageEncoder> { unimplemented!() }
//! let bounds = SceneBounds::new([-0.3, -0.5, 0.6], [0.7, 0.5, 1.6]).unwrap();
//! let mut cfg = PolicyConfig::new(bounds); // 32 candidates, 10 DDIM steps, eta 0, radius 3 cm
//! cfg.seed = 7;
//! // Trained weights (the model config comes from the file's metadata) ...
//! let policy = PdfactorPolicy::from_weights_file("models/tiny.safetensors".as_ref(), encoder(), cfg.clone())?;
//! // ... or seeded random weights for plumbing (`info().trained == false`).
//! let random = PdfactorPolicy::new(Model::random(ModelConfig::micro(), 0)?, encoder(), cfg)?;
//! println!("{}", pdfactor::core::model::inspect_report(&ModelConfig::tiny()));
//! println!("{}", pdfactor::core::model::quick_bench(&ModelConfig::micro(), 16)?);
//! # Ok::<(), pdfactor::core::model::ModelError>(())
//! ```
//!
//! Threads: the encoder's large products and attention use rayon's global pool (all cores;
//! `RAYON_NUM_THREADS` limits it); the denoiser and heads run on the calling thread.

pub mod config;
pub mod featurize;
pub mod field;
pub mod forward_io;
pub mod inspect;
pub mod network;
pub mod pdfactor_policy;
#[cfg(test)]
mod reference;
pub mod rope;
pub mod weights;
pub mod zoom;

use thiserror::Error;

pub use config::{ModelConfig, POINT_IN_DIM, PROPRIO_DIM};
pub use field::Field;
pub use inspect::{inspect_report, quick_bench, BenchReport};
pub use network::{DenoiserWorkspace, EncoderInput, EncoderWorkspace, Model, WeightsSource};
pub use pdfactor_policy::{PdfactorPolicy, PolicyConfig};
pub use weights::Params;
pub use zoom::ZoomView;

#[derive(Debug, Error)]
pub enum ModelError {
    #[error("model config: {0}")]
    Config(String),
    #[error("model config: {0}")]
    Bounds(#[from] crate::core::cloud::BoundsError),
    #[error("model config: {0}")]
    Schedule(#[from] crate::core::diffusion::DiffusionError),
    #[error("weights file {path}: {reason}")]
    Io { path: String, reason: String },
    #[error("weights: {0}")]
    Format(String),
    #[error("tensor {name}: {reason}")]
    Tensor { name: String, reason: String },
    #[error("weights file holds config {found}, expected {expected}")]
    ConfigMismatch { expected: String, found: String },
    #[error("model input: {0}")]
    Input(String),
}

/// Counts heap allocations per thread (test binary only), to check allocation-free loops.
#[cfg(test)]
pub(crate) mod alloc_counter {
    use std::alloc::{GlobalAlloc, Layout, System};
    use std::cell::Cell;

    thread_local!(static COUNT: Cell<usize> = const { Cell::new(0) });

    struct Counting;

    unsafe impl GlobalAlloc for Counting {
        unsafe fn alloc(&self, l: Layout) -> *mut u8 {
            let _ = COUNT.try_with(|c| c.set(c.get() + 1));
            unsafe { System.alloc(l) }
        }
        unsafe fn dealloc(&self, p: *mut u8, l: Layout) {
            unsafe { System.dealloc(p, l) }
        }
        unsafe fn realloc(&self, p: *mut u8, l: Layout, new: usize) -> *mut u8 {
            let _ = COUNT.try_with(|c| c.set(c.get() + 1));
            unsafe { System.realloc(p, l, new) }
        }
    }

    #[global_allocator]
    static ALLOC: Counting = Counting;

    /// Allocations made by the calling thread so far.
    pub fn count() -> usize {
        COUNT.with(|c| c.get())
    }
}
