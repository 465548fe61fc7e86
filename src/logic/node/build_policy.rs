//! Builds the policy a params file asks for: trained weights, or seeded random weights
//! (plumbing tests only), with the frozen text encoder. Shared by `node` and offline tools.

use std::path::{Path, PathBuf};

use thiserror::Error;

use crate::core::diffusion::SamplerConfig;
use crate::core::model::{Model, ModelConfig, ModelError, PdfactorPolicy, PolicyConfig};
use crate::core::policy::Policy;
use crate::core::text::{default_minilm_dir, load_encoder};

use super::params::{NodeParams, ParamError};

#[derive(Debug, Error)]
pub enum BuildPolicyError {
    #[error("policy.weights: {path}: file not found")]
    WeightsMissing { path: String },
    #[error("policy.fine_weights: {path}: file not found")]
    FineWeightsMissing { path: String },
    #[error("policy.fine_weights: {path}: {source}")]
    FineWeights { path: String, source: ModelError },
    #[error("policy.preset: unknown preset '{0}' (micro, tiny, small, base)")]
    Preset(String),
    #[error("text encoder: no directory given (policy.text_encoder_dir) and none found in the project venv; run scripts/setup.sh or set PDFACTOR_TEXT_ENCODER_DIR")]
    NoTextEncoder,
    #[error("text encoder: {0}")]
    TextEncoder(#[from] crate::core::text::TextError),
    #[error("policy.weights: {path}: {source}")]
    Weights { path: String, source: ModelError },
    #[error("policy: {0}")]
    Model(#[from] ModelError),
    #[error(transparent)]
    Params(#[from] ParamError),
}

/// Relative paths in a params file are relative to the file's directory's parent when they do
/// not exist relative to the working directory (so `models/x` works from the repo root and from
/// `config/`).
fn resolve(path: &str, params_file: &Path) -> PathBuf {
    let p = PathBuf::from(path);
    if p.is_absolute() || p.exists() {
        return p;
    }
    let base = params_file.parent().and_then(Path::parent).unwrap_or(Path::new("."));
    let alt = base.join(&p);
    if alt.exists() {
        alt
    } else {
        p
    }
}

/// The zoom factor of a random second stage (`policy.stages` 2 without `policy.fine_weights`).
pub const RANDOM_ZOOM: f32 = 4.0;

pub fn build_policy(
    params: &NodeParams,
    params_file: &Path,
) -> Result<Box<dyn Policy>, BuildPolicyError> {
    let bounds = params.scene_bounds()?;
    let mut cfg = PolicyConfig::new(bounds);
    cfg.candidates = params.policy_candidates as usize;
    cfg.seed = params.policy_seed as u64;
    cfg.sampler = SamplerConfig {
        steps: params.policy_steps as usize,
        eta: params.policy_eta as f32,
        ..SamplerConfig::default()
    };

    // Check the weights before loading the (larger) text encoder, so a wrong path fails fast.
    let weights = if params.policy_weights.is_empty() {
        None
    } else {
        let w = resolve(&params.policy_weights, params_file);
        if !w.is_file() {
            return Err(BuildPolicyError::WeightsMissing { path: w.display().to_string() });
        }
        Some(w)
    };
    let fine_weights = if params.policy_stages < 2 || params.policy_fine_weights.is_empty() {
        None
    } else {
        let w = resolve(&params.policy_fine_weights, params_file);
        if !w.is_file() {
            return Err(BuildPolicyError::FineWeightsMissing { path: w.display().to_string() });
        }
        Some(w)
    };

    let text_dir = if params.text_encoder_dir.is_empty() {
        default_minilm_dir().ok_or(BuildPolicyError::NoTextEncoder)?
    } else {
        resolve(&params.text_encoder_dir, params_file)
    };
    let encoder = load_encoder(&text_dir)?;

    let policy = match weights {
        Some(w) => PdfactorPolicy::from_weights_file(&w, encoder, cfg).map_err(|source| {
            BuildPolicyError::Weights { path: w.display().to_string(), source }
        })?,
        None => {
            let model_cfg = ModelConfig::by_name(&params.policy_preset)
                .ok_or_else(|| BuildPolicyError::Preset(params.policy_preset.clone()))?;
            PdfactorPolicy::random(model_cfg, params.policy_seed as u64, encoder, cfg)?
        }
    };
    if params.policy_stages < 2 {
        return Ok(Box::new(policy));
    }
    let fine = match fine_weights {
        Some(w) => Model::load(&w).map_err(|source| BuildPolicyError::FineWeights {
            path: w.display().to_string(),
            source,
        })?,
        None => {
            // Plumbing only (validate() allows it with policy.random_weights).
            let model_cfg = policy.model().config().clone();
            Model::random(model_cfg, params.policy_seed as u64 + 1)?.with_zoom(Some(RANDOM_ZOOM))
        }
    };
    let path = params.policy_fine_weights.clone();
    let policy = policy
        .with_fine_stage(fine)
        .map_err(|source| BuildPolicyError::FineWeights { path, source })?;
    Ok(Box::new(policy))
}
