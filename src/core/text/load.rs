//! Picks the text-encoder implementation for a model directory from its `config.json`.

use std::path::Path;

use serde_json::Value;

use super::clip_encoder::ClipTextEncoder;
use super::files::{check_dir, display, parse_json, required, CONFIG_FILE};
use super::{ConfigError, LanguageEncoder, MiniLmEncoder, TextError};

/// The encoder families this crate implements.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EncoderFamily {
    /// BERT (sentence-transformers directories such as all-MiniLM-L6-v2): `model_type` `"bert"`.
    Bert,
    /// CLIP text transformer: `model_type` `"clip_text_model"`, or `"clip"` with a
    /// `text_config`.
    ClipText,
}

impl EncoderFamily {
    /// The family named by a parsed `config.json`'s `model_type`.
    pub fn from_config_json(v: &Value) -> Result<Self, ConfigError> {
        match v.get("model_type") {
            Some(Value::String(t)) => match t.as_str() {
                "bert" => Ok(Self::Bert),
                "clip_text_model" | "clip" => Ok(Self::ClipText),
                other => Err(ConfigError(format!(
                    "model_type {other:?} is not a supported text encoder (supported: \"bert\", \
                     \"clip_text_model\", \"clip\")"
                ))),
            },
            Some(other) => Err(ConfigError(format!("model_type is {other}, not a string"))),
            None => Err(ConfigError::from(
                "no model_type: cannot tell which text encoder this is (supported: \
                         \"bert\", \"clip_text_model\", \"clip\")",
            )),
        }
    }
}

/// The family of the encoder in `dir` (read from `dir/config.json`).
pub fn detect_family(dir: &Path) -> Result<EncoderFamily, TextError> {
    check_dir(dir)?;
    let path = required(dir, CONFIG_FILE)?;
    let v: Value = parse_json(&path)?;
    EncoderFamily::from_config_json(&v)
        .map_err(|e| TextError::Config { file: display(&path), reason: e.0 })
}

/// Loads the encoder in `dir`, whichever supported family it is.
pub fn load_encoder(dir: &Path) -> Result<Box<dyn LanguageEncoder>, TextError> {
    Ok(match detect_family(dir)? {
        EncoderFamily::Bert => Box::new(MiniLmEncoder::load(dir)?),
        EncoderFamily::ClipText => Box::new(ClipTextEncoder::load(dir)?),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    #[test]
    fn families_from_model_type() {
        let f = |v: Value| EncoderFamily::from_config_json(&v);
        assert_eq!(f(json!({"model_type": "bert"})), Ok(EncoderFamily::Bert));
        assert_eq!(f(json!({"model_type": "clip_text_model"})), Ok(EncoderFamily::ClipText));
        assert_eq!(f(json!({"model_type": "clip"})), Ok(EncoderFamily::ClipText));
        let e = f(json!({"model_type": "t5"})).unwrap_err();
        assert!(e.0.contains("\"t5\"") && e.0.contains("clip_text_model"), "{e}");
        assert!(f(json!({"hidden_size": 8})).unwrap_err().0.contains("no model_type"));
        assert!(f(json!({"model_type": 3})).is_err());
    }

    #[test]
    fn unknown_family_error_names_the_file() {
        let d = tempfile::tempdir().unwrap();
        std::fs::write(d.path().join("config.json"), r#"{"model_type": "roberta"}"#).unwrap();
        let e = load_encoder(d.path()).err().expect("load should fail");
        let s = e.to_string();
        assert!(s.contains("config.json") && s.contains("roberta"), "{s}");
        let e = load_encoder(&d.path().join("missing")).err().expect("load should fail");
        assert!(e.to_string().contains("does not exist"), "{e}");
        std::fs::remove_file(d.path().join("config.json")).unwrap();
        assert!(matches!(
            load_encoder(d.path()).err().expect("load should fail"),
            TextError::MissingFile { .. }
        ));
    }
}
