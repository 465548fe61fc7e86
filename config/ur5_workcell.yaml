# pdfactor node on the real UR5 workcell (ur_robot_driver + calibrated depth camera).
# Edit scene bounds to your table, point policy.weights at your trained model.
pdfactor:
  ros__parameters:
    base_frame: base_link          # the camera cloud must be transformed into this frame
    topics:
      points: /points              # e.g. remap from /camera/points after a TF transform into base_link
      instruction: /instruction
      joint_states: /joint_states  # ur_robot_driver's joint_state_broadcaster
    scene:
      min: [0.2, -0.5, -0.05]      # metres in base_link: the part of the table the policy sees
      max: [1.0, 0.5, 0.6]
    robot:
      model: ur5
      urdf: urdf/ur5.urdf          # proprioception FK from its tcp link (must match model + tcp_offset_z)
      tcp_offset_z: 0.152          # Robotiq 2F-85 pad midpoint from tool0 (the collision boxes assume it); measure yours
      gripper_joint: finger_joint
      gripper_open_position: 0.0
      gripper_closed_position: 0.8
    trigger:
      rest_velocity: 0.02
      settle_time_s: 0.5           # real arms ring a little after a move
      max_keyframes: 20
    staleness:
      cloud_s: 1.0
      joint_states_s: 0.5
    policy:
      weights: models/micro.safetensors
      candidates: 32
      steps: 10
