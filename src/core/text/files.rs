//! Reading an encoder directory's files, with errors that name the file.

use std::fs;
use std::path::{Path, PathBuf};

use serde::Deserialize;
use tokenizers::{Tokenizer, TruncationDirection, TruncationParams, TruncationStrategy};

use super::TextError;

/// `config.json`: the Hugging Face model config.
pub const CONFIG_FILE: &str = "config.json";
/// `tokenizer.json`: the fast-tokenizer file.
pub const TOKENIZER_FILE: &str = "tokenizer.json";
/// `model.safetensors`: the weights.
pub const WEIGHTS_FILE: &str = "model.safetensors";

/// `p` for messages.
pub fn display(p: &Path) -> String {
    p.display().to_string()
}

/// Fails with [`TextError::Load`] unless `dir` is an existing directory.
pub fn check_dir(dir: &Path) -> Result<(), TextError> {
    if dir.is_dir() {
        return Ok(());
    }
    let reason = if dir.exists() { "not a directory" } else { "does not exist" };
    Err(TextError::Load { path: display(dir), reason: reason.into() })
}

/// `dir/file`, which must be a file ([`TextError::MissingFile`] otherwise).
pub fn required(dir: &Path, file: &str) -> Result<PathBuf, TextError> {
    let p = dir.join(file);
    if p.is_file() {
        Ok(p)
    } else {
        Err(TextError::MissingFile { dir: display(dir), file: file.to_string() })
    }
}

/// The file as text.
pub fn read_text(path: &Path) -> Result<String, TextError> {
    fs::read_to_string(path)
        .map_err(|e| TextError::Config { file: display(path), reason: e.to_string() })
}

/// The file parsed as JSON into `T`.
pub fn parse_json<T: for<'de> Deserialize<'de>>(path: &Path) -> Result<T, TextError> {
    serde_json::from_str(&read_text(path)?)
        .map_err(|e| TextError::Config { file: display(path), reason: e.to_string() })
}

/// The file's bytes (for safetensors).
pub fn read_weights(path: &Path) -> Result<Vec<u8>, TextError> {
    fs::read(path)
        .map_err(|e| TextError::Safetensors { file: display(path), reason: e.to_string() })
}

/// `tokenizer.json` with its own padding off and right truncation at `max_length` tokens
/// (special tokens included).
pub fn load_tokenizer(path: &Path, max_length: usize) -> Result<Tokenizer, TextError> {
    let mut tokenizer = Tokenizer::from_file(path)
        .map_err(|e| TextError::Tokenizer(format!("{}: {e}", display(path))))?;
    tokenizer.with_padding(None);
    set_truncation(&mut tokenizer, max_length)?;
    Ok(tokenizer)
}

/// Right truncation at `max_length` tokens.
pub fn set_truncation(tokenizer: &mut Tokenizer, max_length: usize) -> Result<(), TextError> {
    tokenizer
        .with_truncation(Some(TruncationParams {
            direction: TruncationDirection::Right,
            max_length,
            strategy: TruncationStrategy::LongestFirst,
            stride: 0,
        }))
        .map_err(|e| TextError::Tokenizer(e.to_string()))?;
    Ok(())
}

/// Fails with [`TextError::Config`] on `config_path` when the tokenizer's vocabulary (special
/// tokens included) has ids past the embedding table's `vocab_size` rows.
pub fn check_vocab(
    tokenizer: &Tokenizer,
    vocab_size: usize,
    config_path: &Path,
) -> Result<(), TextError> {
    let tok_vocab = tokenizer.get_vocab_size(true);
    if tok_vocab > vocab_size {
        return Err(TextError::Config {
            file: display(config_path),
            reason: format!(
                "vocab_size {vocab_size} is smaller than {TOKENIZER_FILE}'s vocabulary of {tok_vocab}"
            ),
        });
    }
    Ok(())
}

/// Token ids of `text`, special tokens added as the tokenizer file's post-processor says.
pub fn token_ids(tokenizer: &Tokenizer, text: &str) -> Result<Vec<u32>, TextError> {
    let enc = tokenizer.encode(text, true).map_err(|e| TextError::Tokenizer(e.to_string()))?;
    Ok(enc.get_ids().to_vec())
}

/// A transformer's line for the logs: `"<name> (<layers> layers, <width> wide, <heads> heads,
/// max <max_tokens> tokens; <dir>)"`.
pub fn describe_transformer(
    name: &str,
    (layers, width, heads): (usize, usize, usize),
    max_tokens: usize,
    dir: &Path,
) -> String {
    format!(
        "{name} ({layers} layers, {width} wide, {heads} heads, max {max_tokens} tokens; {})",
        dir.display()
    )
}
