# pdfactor node in a robosuite UR5e + 2F-85 task (scripts/robosuite_cell.py, docs/robosuite.md).
# base_link = robosuite's robot0_base: the table top at z = -0.112, x 0.16..0.96, y -0.4..0.4.
# The scene box has the MuJoCo cell's size (config/sim.yaml), over robosuite's table.
pdfactor:
  ros__parameters:
    base_frame: base_link
    scene:
      min: [0.16, -0.5, -0.162]
      max: [0.96, 0.5, 0.488]
    robot:
      model: ur5e
      urdf: urdf/ur5e_2f85.urdf
      tcp_offset_z: 0.152
      gripper_joint: finger_joint
      gripper_open_position: 0.0
      gripper_closed_position: 0.8
    trigger:
      rest_velocity: 0.02
      settle_time_s: 0.3
      max_keyframes: 12
      retry_s: 2.0
    safety:
      grasp_radius_m: 0.085   # robosuite's can reaches 7.9 cm from the TCP that holds it
    staleness:
      cloud_s: 2.0
      joint_states_s: 0.5
    policy:
      # The shipped weights fine-tuned on robosuite's Lift, Stack and PickPlaceCan
      # (scripts/train_sim_policy.sh WORK robosuite; models/README.md).
      weights: models/robosuite.safetensors
      seed: 0
      candidates: 32
      steps: 40
