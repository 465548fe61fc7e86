//! Builds the policy the params ask for.
//! DEV ONLY (not committed): a fixed-pose policy to exercise DDS until the network lands.
use std::path::Path;
use anyhow::Result;
use pdfactor::node::params::NodeParams;
use pdfactor::policy::*;

struct DevPolicy;
impl Policy for DevPolicy {
    fn act(&mut self, obs: &Observation<'_>) -> Result<ActionProposal, PolicyError> {
        let c = Candidate { position: [0.5, 0.0, 0.2], orientation_xyzw: [1.0, 0.0, 0.0, 0.0], gripper_open_prob: 0.9, collision_prob: 0.1, density: 1.0 };
        let _ = obs;
        Ok(ActionProposal { chosen: c.clone(), gripper_open: true, collision_avoidance: false, confidence: 1.0, candidates: vec![c], timing: InferenceTiming::default() })
    }
    fn info(&self) -> PolicyInfo { PolicyInfo { description: "dev".into(), trained: false } }
}

pub fn build_policy(_p: &NodeParams, _path: &Path) -> Result<Box<dyn Policy>> {
    Ok(Box::new(DevPolicy))
}
