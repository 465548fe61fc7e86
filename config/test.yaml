# Parameters for the pytest suites: random weights (plumbing only), quick staleness limits.
pdfactor:
  ros__parameters:
    base_frame: base_link
    topics:
      execution_status: ""     # no executor reports in these suites (tests/ros/test_node_execution.py sets one)
    scene:
      min: [0.2, -0.5, -0.05]
      max: [1.0, 0.5, 0.6]
    robot:
      model: ur5e
    trigger:
      settle_time_s: 0.2
      max_keyframes: 0
    staleness:
      cloud_s: 2.0
      joint_states_s: 1.0
    status_rate_hz: 5.0
    policy:
      preset: micro
      random_weights: true
      seed: 1
      candidates: 16
