//! Training data from demonstrations: keyframes (PerAct heuristic) and dataset shards.

pub mod dataset;
pub mod keyframes;
pub mod plot;
