//! ROS 2 wiring.
