# pdfactor bridge in the simulated UR5e + 2F-85 workcell (scripts/sim_cell.py --no-direct).
# `pdfactor params --bridge` lists every key; absent keys keep their defaults.
pdfactor_bridge:
  ros__parameters:
    base_frame: base_link
    robot:
      model: ur5e
      urdf: urdf/ur5e_2f85.urdf
      tcp_offset_z: 0.152
      gripper_joint: finger_joint
    scene:                       # the node's workspace box (config/sim.yaml)
      min: [0.2, -0.5, -0.05]
      max: [1.0, 0.5, 0.6]
    planner:
      table_z: 0.0               # MuJoCo table top
      clearance_m: 0.015
      contact_clearance_m: 0.003 # a grasp passes the drawer front 5 mm away
      target_radius_m: 0.06
    motion:
      velocity_scale: 0.5
      acceleration: 2.0
    execution:
      arrival_timeout_s: 20.0    # the sim may run slower than real time on a loaded machine
