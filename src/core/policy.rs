//! The policy interface: observation in, keyframe proposal out. No ROS types.
//!
//! The node (live or replay) builds an [`Observation`] from the latest decoded cloud, the
//! active instruction and the proprioception derived from joint states, and asks a
//! [`Policy`] for an [`ActionProposal`]. The PDFactor network implements [`Policy`] in
//! `model`; safety checks run on the proposal afterwards.

use nalgebra::Isometry3;
use thiserror::Error;

use crate::core::cloud::PointCloud;

/// Robot state the policy is conditioned on.
#[derive(Debug, Clone, PartialEq)]
pub struct Proprioception {
    /// TCP pose in the base frame, from forward kinematics of the joint states.
    pub tcp_in_base: Isometry3<f64>,
    /// Gripper opening, 0 = closed, 1 = fully open.
    pub gripper_open: f32,
}

/// Everything the policy sees for one decision.
#[derive(Debug, Clone, Copy)]
pub struct Observation<'a> {
    /// Decoded cloud in the base frame (not yet cropped: the policy crops to its bounds).
    pub cloud: &'a PointCloud,
    pub instruction: &'a str,
    pub proprio: &'a Proprioception,
}

/// One sampled keyframe candidate.
#[derive(Debug, Clone, PartialEq)]
pub struct Candidate {
    /// TCP position in the base frame, metres.
    pub position: [f64; 3],
    /// Unit quaternion, xyzw.
    pub orientation_xyzw: [f64; 4],
    /// Probability that the gripper is open at this candidate.
    pub gripper_open_prob: f32,
    /// Probability that the planner must avoid collisions to reach it.
    pub collision_prob: f32,
    /// Relative density of this candidate's mode (share of candidates near it), 0..1.
    pub density: f32,
}

/// Wall-clock split of one `act` call, milliseconds.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct InferenceTiming {
    /// Cloud preparation, featurisation and language encoding (cache hits are ~0).
    pub prepare_ms: f32,
    /// Transformer encoder pass producing the triplane field.
    pub encode_ms: f32,
    /// Few-step diffusion sampling of all candidates plus mode selection.
    pub sample_ms: f32,
}

/// The policy's answer for one observation.
#[derive(Debug, Clone, PartialEq)]
pub struct ActionProposal {
    /// The chosen candidate (position, orientation, flags) ...
    pub chosen: Candidate,
    pub gripper_open: bool,
    pub collision_avoidance: bool,
    /// Share of candidates in the chosen mode, 0..1.
    pub confidence: f32,
    /// All sampled candidates, best first (the chosen one is `candidates[0]`).
    pub candidates: Vec<Candidate>,
    pub timing: InferenceTiming,
}

/// Static description of a policy, for status messages and logs.
#[derive(Debug, Clone, PartialEq)]
pub struct PolicyInfo {
    /// E.g. "pdfactor micro (models/micro.safetensors)".
    pub description: String,
    /// False when the weights are seeded random (plumbing only).
    pub trained: bool,
}

#[derive(Debug, Error)]
pub enum PolicyError {
    #[error("no points of the cloud lie inside the scene bounds")]
    EmptySceneAfterCrop,
    #[error("empty instruction")]
    EmptyInstruction,
    #[error("invalid observation: {0}")]
    InvalidObservation(String),
    #[error("network produced a non-finite action")]
    NonFiniteAction,
    #[error("language encoder: {0}")]
    Language(#[from] crate::core::text::TextError),
    #[error("language encoder: {0}")]
    LanguageShape(String),
    #[error("{0}")]
    Other(String),
}

/// Something that maps observations to keyframe proposals.
pub trait Policy: Send {
    fn act(&mut self, obs: &Observation<'_>) -> Result<ActionProposal, PolicyError>;
    fn info(&self) -> PolicyInfo;
}
