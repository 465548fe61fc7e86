# pdfactor bridge in a robosuite UR5e + Robotiq 2F-85 task (scripts/robosuite_cell.py).
# `pdfactor params --bridge` lists every key; absent keys keep their defaults. base_link is
# robosuite's robot0_base frame: its table top is 0.112 m below the robot's mounting face and
# spans x 0.16..0.96 m in front of it.
pdfactor_bridge:
  ros__parameters:
    use_sim_time: true           # the cell's /clock: a loaded machine slows the sim, not the checks
    base_frame: base_link
    robot:
      model: ur5e
      urdf: urdf/ur5e_2f85.urdf
      tcp_offset_z: 0.152
      gripper_joint: finger_joint
    scene:                       # the table and what stands on it
      min: [0.15, -0.45, -0.13]
      max: [1.0, 0.45, 0.5]
    safety:
      grasp_radius_m: 0.085      # the object held at the current TCP and grasped at the target: robosuite's can reaches 7.9 cm from the TCP
    planner:
      table_z: -0.112            # robosuite's table top in base_link
      clearance_m: 0.015
      contact_clearance_m: 0.003
      target_radius_m: 0.06
      grasp_radius_m: 0.085      # the held object, as safety.grasp_radius_m
    motion:
      velocity_scale: 0.5
      acceleration: 2.0
    execution:
      arrival_timeout_s: 20.0    # the sim may run slower than real time on a loaded machine
