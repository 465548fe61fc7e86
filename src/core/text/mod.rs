//! Frozen pretrained text encoders that turn an instruction into per-token features.
//!
//! The policy only sees the [`LanguageEncoder`] trait; implementations load their weights from
//! a local directory (no network access at run time): [`MiniLmEncoder`] (BERT,
//! sentence-transformers; all-MiniLM-L6-v2 by default) and [`ClipTextEncoder`] (Hugging Face
//! CLIP text model). [`load_encoder`] picks one from the directory's `config.json`. Both run on
//! the policy network's layers (`crate::core::nn::layers`).

use thiserror::Error;

pub mod bert;
pub mod cache;
pub mod clip;
pub mod clip_encoder;
pub mod files;
pub mod load;
pub mod minilm;
pub mod tensors;

pub use clip_encoder::ClipTextEncoder;
pub use load::{detect_family, load_encoder, EncoderFamily};
pub use minilm::{default_minilm_dir, MiniLmEncoder, TEXT_ENCODER_DIR_ENV};

/// A text-encoder config that the forward implemented here does not apply to.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
#[error("{0}")]
pub struct ConfigError(pub String);

impl From<String> for ConfigError {
    fn from(s: String) -> Self {
        ConfigError(s)
    }
}

impl From<&str> for ConfigError {
    fn from(s: &str) -> Self {
        ConfigError(s.to_string())
    }
}

/// Per-token features of one instruction: `n_tokens` rows of `dim` numbers, row-major.
#[derive(Debug, Clone, PartialEq)]
pub struct TokenFeatures {
    /// Number of tokens (rows).
    pub n_tokens: usize,
    /// Width of each row.
    pub dim: usize,
    /// `n_tokens × dim` numbers, row-major.
    pub data: Vec<f32>,
}

/// Errors of loading or running a text encoder; each names the file, tensor or field at fault.
#[derive(Debug, Error)]
pub enum TextError {
    #[error("text encoder directory {path}: {reason}")]
    Load { path: String, reason: String },
    #[error("text encoder directory {dir}: missing {file}")]
    MissingFile { dir: String, file: String },
    #[error("{file}: {reason}")]
    Config { file: String, reason: String },
    #[error("{file}: not a valid safetensors file: {reason}")]
    Safetensors { file: String, reason: String },
    #[error("{file}: missing tensor {tensor}")]
    MissingTensor { file: String, tensor: String },
    #[error("{file}: tensor {tensor}: {reason}")]
    BadTensor { file: String, tensor: String, reason: String },
    #[error("tokenizer: {0}")]
    Tokenizer(String),
    #[error("{tokens} tokens exceed the model's {max} positions")]
    TooLong { tokens: usize, max: usize },
    #[error("empty instruction")]
    Empty,
}

/// A frozen text encoder. Implementations cache features per instruction string.
pub trait LanguageEncoder: Send {
    /// Width of each token feature.
    fn dim(&self) -> usize;
    /// Token features for `text` (including special tokens such as [CLS]/[SEP]).
    fn encode(&mut self, text: &str) -> Result<TokenFeatures, TextError>;
    /// E.g. "all-MiniLM-L6-v2 (/path)".
    fn describe(&self) -> String;
}
