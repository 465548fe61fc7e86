//! Diffusion machinery of the policy: noise schedules (linear, scaled_linear,
//! squaredcos_cap_v2) checked against their closed forms, the DDPM posterior, a strided
//! few-step DDIM-style sampler over a model callback, and densest-mode selection.

pub mod sampler;
pub mod schedule;
pub mod select;

use thiserror::Error;

pub use sampler::{linspace_timesteps, DdimSampler, EpsModel, SamplerConfig, SamplerWorkspace};
pub use schedule::{cosine_alpha_bar, DiffusionConfig, NoiseSchedule, Posterior, ScheduleKind};
pub use select::{rank_by_density, ModeRanking};

#[derive(Debug, Error, Clone, PartialEq)]
pub enum DiffusionError {
    #[error("diffusion config: {0}")]
    Config(String),
}
