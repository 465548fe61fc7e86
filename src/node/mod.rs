//! Node decision logic (no ROS types).
