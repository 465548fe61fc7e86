//! Reading an encoder directory's files, with errors that name the file.

use std::fs;
use std::path::{Path, PathBuf};

use serde::Deserialize;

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
