//! Motion planning without ROS: the collision world of robot primitives against a scene cloud
//! (`scene`), straight and RRT-Connect joint paths (`plan`, `rrt`), and rest-to-rest
//! trapezoidal timing under the joint limits (`timing`).

pub mod plan;
pub mod rrt;
pub mod scene;
pub mod timing;
