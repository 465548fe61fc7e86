# pdfactor node in the simulated UR5e + 2F-85 workcell (scripts/sim_cell.py, scripts/evaluate.py).
# base_link = the MuJoCo world: table top at z = 0, the arm reaches along +x.
pdfactor:
  ros__parameters:
    base_frame: base_link
    scene:
      min: [0.2, -0.5, -0.05]
      max: [1.0, 0.5, 0.6]
    robot:
      model: ur5e
      urdf: urdf/ur5e_2f85.urdf    # proprioception FK from its tcp link (checked against model + tcp_offset_z)
      tcp_offset_z: 0.152        # pad midpoint, measured in the MuJoCo model
      gripper_joint: finger_joint
      gripper_open_position: 0.0
      gripper_closed_position: 0.8
    trigger:
      rest_velocity: 0.02
      settle_time_s: 0.3
      max_keyframes: 14           # the largest of the tasks' own limits (stack_three; scripts/sim/tasks.py), at which the evaluator ends each episode
      retry_s: 2.0               # wait for the arm to move after an action (up to 2 s of clouds); with 0 the node re-inferred on every cloud while the cell was busy (gripper closing, settling) and each refused action counted against max_keyframes
    staleness:
      cloud_s: 2.0
      joint_states_s: 0.5
    policy:
      # Trained on 20 scripted-expert demonstrations per task in this cell: models/README.md.
      # The scene box above must stay the one the training data was extracted with.
      weights: models/micro.safetensors
      seed: 0
      candidates: 32
      steps: 40                  # finer keyframes than 10 (docs/experiments.md, "Node settings": 60.0% vs 53.2% closed loop over two episode sets); ~+12 ms per decision
