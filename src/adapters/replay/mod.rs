//! `pdfactor replay`: a recorded bag through the node's own decision logic and policy, in bag
//! time, with the actions and statuses written to a new bag and compared with the
//! demonstration the bag holds ([`report`]).

pub mod driver;
pub mod report;

use std::path::Path;

use thiserror::Error;

use crate::adapters::bag::BagError;
use crate::core::policy::Policy;
use crate::logic::node::params::NodeParams;

pub use driver::{ReplayRun, ReplayedAction};
pub use report::ReplayReport;

#[derive(Debug, Error)]
pub enum ReplayError {
    #[error(transparent)]
    Bag(#[from] BagError),
    #[error("writing the output bag: {0}")]
    Write(BagError),
    #[error(transparent)]
    Core(#[from] crate::logic::node::core::NodeCoreError),
    #[error(transparent)]
    Arm(#[from] crate::core::kinematics::arm::ArmModelError),
}

/// Replays `bag` and evaluates the actions against its demonstration.
pub fn replay(
    params: &NodeParams,
    policy: Box<dyn Policy>,
    bag: &Path,
    out: Option<&Path>,
) -> Result<ReplayReport, ReplayError> {
    let run = driver::run(params, policy, bag, out)?;
    Ok(report::evaluate(&run, params)?)
}
