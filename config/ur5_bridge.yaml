# pdfactor bridge on the real UR5 cell (ur_robot_driver's scaled_joint_trajectory_controller).
# Review velocity/acceleration before the first run; start with a low speed slider on the pendant.
pdfactor_bridge:
  ros__parameters:
    base_frame: base_link
    robot:
      model: ur5
      urdf: urdf/ur5.urdf
      tcp_offset_z: 0.152
      gripper_joint: finger_joint
    scene:                       # keep equal to the node's config/ur5_workcell.yaml
      min: [0.2, -0.5, -0.05]
      max: [1.0, 0.5, 0.6]
    planner:
      table_z: 0.0
      clearance_m: 0.02
    motion:
      velocity_scale: 0.25
      acceleration: 1.0
    execution:
      # topic: JointTrajectory on scaled_joint_trajectory_controller/joint_trajectory;
      # action: FollowJointTrajectory goals on .../follow_joint_trajectory (the controller's
      # result, e.g. an abort after a protective stop, becomes the bridge's failed status).
      interface: topic
