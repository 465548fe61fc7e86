//! Robot kinematics: forward kinematics from joint states (TCP pose in the base frame).

pub mod ur;
