//! Training data from demonstrations: keyframes (PerAct heuristic) and keyframe plots.

pub mod keyframes;
pub mod plot;
