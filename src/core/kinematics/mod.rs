//! Robot kinematics: forward kinematics from joint states (TCP pose in the base frame) and
//! closed-form inverse kinematics (`ik`); robot descriptions from URDF (`urdf`); the arm model
//! built from the `robot.*` parameters (`arm`).

pub mod arm;
pub mod ik;
pub mod ur;
pub mod urdf;
