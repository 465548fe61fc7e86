//! Robot kinematics: forward kinematics from joint states (TCP pose in the base frame) and
//! closed-form inverse kinematics (`ik`).

pub mod ik;
pub mod ur;
