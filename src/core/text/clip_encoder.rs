//! A Hugging Face CLIP text model directory as a [`LanguageEncoder`](super::LanguageEncoder).
//!
//! The directory holds `config.json` (`model_type` `"clip_text_model"`, or `"clip"` with a
//! `text_config`), `model.safetensors` and `tokenizer.json` (the fast CLIP tokenizer: byte-level
//! BPE, `<|startoftext|> … <|endoftext|>`). Features are the last hidden states of every token
//! up to and including the end of text (the first `<|endoftext|>`; see
//! [`ClipTextConfig::eos_position`]), without padding; sequences are truncated to the position
//! table (77 tokens for OpenAI's models), end of text included.
//!
//! Only checked against a random-weight model and an independent PyTorch reference
//! (`scripts/clip_reference.py`, `tests/clip_parity.rs`), and against `transformers`'
//! `CLIPTextModel` on the same files: no released CLIP weights were available to test with.

use std::path::{Path, PathBuf};

use serde_json::Value;
use tokenizers::Tokenizer;

use super::cache::{Cached, TextModel};
use super::clip::{ClipScratch, ClipTextConfig, ClipTextModel, ClipTextWeights};
use super::files::{
    check_dir, check_vocab, describe_transformer, display, load_tokenizer, parse_json,
    read_weights, required, token_ids, CONFIG_FILE, TOKENIZER_FILE, WEIGHTS_FILE,
};
use super::{ConfigError, TextError};
use crate::core::nn::layers::Par;

/// A frozen CLIP text model (no cache: [`ClipTextEncoder`] is the cached one).
pub struct ClipText {
    dir: PathBuf,
    tokenizer: Tokenizer,
    model: ClipTextModel,
    scratch: ClipScratch,
}

/// A frozen CLIP text encoder with a per-instruction feature cache.
pub type ClipTextEncoder = Cached<ClipText>;

impl std::fmt::Debug for ClipText {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ClipText")
            .field("dir", &self.dir)
            .field("config", &self.model.config)
            .finish_non_exhaustive()
    }
}

impl ClipTextEncoder {
    /// Loads a CLIP text model directory. Errors name the missing file or tensor, or the
    /// config field that is not supported.
    pub fn load(dir: &Path) -> Result<Self, TextError> {
        Ok(Cached::new(ClipText::load(dir)?))
    }

    /// Parallelism of the linear layers (default sequential). Clears the cache, although the
    /// features stay the same.
    pub fn set_parallelism(&mut self, par: Par) {
        self.model_mut_clearing_cache().model.par = par;
    }
}

impl ClipText {
    /// Loads a CLIP text model directory (see [`ClipTextEncoder::load`]).
    pub fn load(dir: &Path) -> Result<Self, TextError> {
        check_dir(dir)?;
        let config_path = required(dir, CONFIG_FILE)?;
        let tokenizer_path = required(dir, TOKENIZER_FILE)?;
        let weights_path = required(dir, WEIGHTS_FILE)?;
        let config_err =
            |e: ConfigError| TextError::Config { file: display(&config_path), reason: e.0 };
        let json: Value = parse_json(&config_path)?;
        let config = ClipTextConfig::from_config_json(&json).map_err(config_err)?;

        let tokenizer = load_tokenizer(&tokenizer_path, config.max_position_embeddings)?;
        check_vocab(&tokenizer, config.vocab_size, &config_path)?;

        let bytes = read_weights(&weights_path)?;
        let weights = ClipTextWeights::from_safetensors(&bytes, &config, &display(&weights_path))?;
        drop(bytes);
        let model = ClipTextModel::new(config, weights).map_err(config_err)?;
        Ok(Self { dir: dir.to_path_buf(), tokenizer, model, scratch: ClipScratch::default() })
    }

    /// The text config.
    pub fn config(&self) -> &ClipTextConfig {
        &self.model.config
    }

    /// Number of parameters held.
    pub fn n_params(&self) -> usize {
        self.model.n_params()
    }
}

impl TextModel for ClipText {
    /// Token ids as the model sees them: `<|startoftext|> … <|endoftext|>` (as the tokenizer
    /// file's post-processor adds them), truncated to the position table, cut after the first
    /// end of text.
    fn tokenize(&self, text: &str) -> Result<Vec<u32>, TextError> {
        let mut ids = token_ids(&self.tokenizer, text)?;
        if let Some(eos) = self.model.config.eos_position(&ids) {
            ids.truncate(eos + 1);
        }
        Ok(ids)
    }
    fn hidden_states(&mut self, ids: &[u32]) -> Result<Vec<f32>, TextError> {
        self.model.forward(ids, &mut self.scratch)
    }
    fn hidden_size(&self) -> usize {
        self.model.config.hidden_size
    }
    fn description(&self) -> String {
        let c = &self.model.config;
        describe_transformer(
            &format!("CLIP text model, {}", c.hidden_act),
            (c.num_hidden_layers, c.hidden_size, c.num_attention_heads),
            c.max_position_embeddings,
            &self.dir,
        )
    }
}
