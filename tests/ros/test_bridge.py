"""`pdfactor bridge` (release binary) in the loop of the simulated cell, over real rclpy/FastDDS.

The cell runs in this process without direct action execution (as `sim_cell.py --no-direct`),
on an empty table (no task objects), with the front and left cameras so a box obstacle is seen
from two sides. The test publishes pdfactor_msgs/KeyframeAction on /pdfactor/action, reads the
bridge's JSON status, records everything on the trajectory topic (and the cell counts the
FollowJointTrajectory goals its action server receives), and checks the simulated arm in MuJoCo:
TCP pose after `done`, and contacts / distance between the robot and the obstacle at every sim
chunk (8 ms) while it moves.
"""
from __future__ import annotations

import math
import os
import time

import numpy as np
import pytest

from bridge_cell import DOWN_XYZW, PARAMS, WALL, K, ObstacleMonitor, quat_angle_deg, tcp_now, yawed
from conftest import BINARY, ENV_SH, NodeProcess


@pytest.mark.timeout(240)
def test_bridge_moves_the_simulated_arm_to_commanded_targets(bridge_env):
    cell, client, proc = bridge_env()
    targets = [
        ((0.55, -0.10, 0.20), DOWN_XYZW, True, False),
        ((0.40, 0.20, 0.15), yawed(DOWN_XYZW, math.radians(40)), False, True),
        ((0.60, 0.05, 0.30), yawed(DOWN_XYZW, math.radians(-30)), True, False),
    ]
    errors = []
    for pos, quat, grip_open, avoid in targets:
        seq = client.send(pos, quat, gripper_open=grip_open, collision_avoidance=avoid)
        s = client.outcome(seq)
        assert s["state"] == "done", f"action {seq}: {s}\n{proc.log_text()[-3000:]}"
        time.sleep(0.3)
        p, q = tcp_now(cell)
        dt_mm = 1e3 * float(np.linalg.norm(p - np.asarray(pos)))
        dr_deg = quat_angle_deg(q, quat)
        errors.append((dt_mm, dr_deg, s["planning_ms"], s["duration_s"]))
        assert dt_mm <= 5.0 and dr_deg <= 2.0, f"target {pos}: TCP off by {dt_mm:.2f} mm / {dr_deg:.2f} deg ({s})"
        with cell.world.lock:
            finger = cell.world.finger_q()
        assert (finger < 0.1) if grip_open else (finger > 0.3), \
            f"gripper {'open' if grip_open else 'closed'} expected, finger_joint {finger:.3f}"
    assert len(client.trajectories) == len(targets)
    # Every trajectory: joints by name, increasing times, within motion.velocity_scale (0.5) of
    # the UR's 180 deg/s (finite differences of the positions, from the arm's start), and ending
    # at the IK goal the status reports.
    done = [s for s in client.statuses if s["state"] == "done"]
    vmax = 0.5 * math.pi
    for traj, s in zip(client.trajectories, done):
        assert list(traj.joint_names) == list(K.ARM_JOINTS)
        times = [0.0] + [p.time_from_start.sec + 1e-9 * p.time_from_start.nanosec for p in traj.points]
        assert all(b > a for a, b in zip(times, times[1:]))
        q = np.array([[np.nan] * 6] + [list(p.positions) for p in traj.points])
        fd = np.abs(np.diff(q[1:], axis=0)) / np.diff(times[1:])[:, None]
        assert fd.max() <= vmax * 1.001, fd.max()
        assert np.abs(np.array(traj.points[-1].velocities)).max() == 0.0
        assert np.allclose(traj.points[-1].positions, s["goal_q"], atol=1e-12)
        assert abs(times[-1] - s["duration_s"]) < 1e-6
    print("tracking (mm, deg, planning ms, duration s):", [tuple(round(v, 3) for v in e) for e in errors])

    # Two actions arrive while one executes: the newer replaces the older, which is reported
    # (`superseded`) and never reaches the controller.
    first = client.send((0.55, -0.10, 0.20), DOWN_XYZW)
    assert client.wait(lambda c: any(x.get("sequence") == first and x["state"] == "executing" for x in c.statuses), 20)
    stale, newest = client.send((0.45, 0.10, 0.25), DOWN_XYZW), client.send((0.50, 0.0, 0.25), DOWN_XYZW)
    assert client.outcome(first)["state"] == "done"
    s = client.outcome(stale)
    assert s["state"] == "failed" and s["check"] == "superseded" and f"action {newest}" in s["reason"], s
    assert client.outcome(newest)["state"] == "done"
    p, _ = tcp_now(cell)
    assert np.linalg.norm(p - np.array([0.50, 0.0, 0.25])) < 0.005, p
    assert len(client.trajectories) == len(targets) + 2
    assert not any(x.get("sequence") == stale and x["state"] in ("planning", "executing") for x in client.statuses)


@pytest.mark.timeout(240)
@pytest.mark.parametrize("camera_frame", ["base_link", "optical"])
def test_with_an_obstacle_the_path_goes_around_it_and_never_touches_it(bridge_env, camera_frame):
    """Two calibrated cameras, or the front camera alone in its optical frame with the
    calibration on /tf_static (the wall must land where it is, or the checks below fail)."""
    mon = ObstacleMonitor(WALL.name)
    cell, client, proc = bridge_env(obstacles=[WALL], monitor=mon, camera_frame=camera_frame)
    goal = (0.49, -0.25, 0.15)
    # Without collision avoidance the straight joint path would go through the wall: refused,
    # and nothing is sent to the controller.
    seq = client.send(goal, DOWN_XYZW, collision_avoidance=False)
    s = client.outcome(seq)
    assert s["state"] == "failed" and s["check"] == "plan:path_collision", s
    assert client.trajectories == []
    # With it: RRT-Connect around the wall.
    seq = client.send(goal, DOWN_XYZW, collision_avoidance=True)
    s = client.outcome(seq, timeout=60)
    assert s["state"] == "done", f"{s}\n{proc.log_text()[-3000:]}"
    assert s["method"] == "rrt_connect" and s["obstacles"] > 100, s
    time.sleep(0.3)
    p, q = tcp_now(cell)
    dt_mm = 1e3 * float(np.linalg.norm(p - np.asarray(goal)))
    assert dt_mm <= 5.0 and quat_angle_deg(q, DOWN_XYZW) <= 2.0, (dt_mm, s)
    assert mon.contacts == [], f"the robot touched the wall: {mon.contacts[:5]}"
    assert mon.min_distance > 0.0, mon.min_distance
    print(f"around the wall: planning {s['planning_ms']:.0f} ms, {s['waypoints']} waypoints, "
          f"{s['duration_s']:.2f} s, min robot-wall distance {1e3 * mon.min_distance:.1f} mm, TCP error {dt_mm:.2f} mm")


@pytest.mark.timeout(240)
@pytest.mark.parametrize("interface", ["topic", "action"])
def test_unsafe_actions_never_reach_the_controller(bridge_env, tmp_path, interface):
    # Workspace box extended to x 1.6 so that a reachable-looking target can be out of reach,
    # and a 0.5 m step limit; trajectories go out on the topic or as FollowJointTrajectory goals.
    params = tmp_path / "bridge.yaml"
    params.write_text(PARAMS.read_text().replace("max: [1.0, 0.5, 0.6]", "max: [1.6, 0.5, 0.6]")
                      .replace("    execution:\n", f"    execution:\n      interface: {interface}\n")
                      + "    safety:\n      max_step_m: 0.5\n")
    cell, client, proc = bridge_env(obstacles=[WALL], params=params)
    cases = {
        "safety:bounds": ((1.8, 0.0, 0.3), DOWN_XYZW),
        "safety:reach": ((1.5, 0.0, 0.3), DOWN_XYZW),
        "safety:collision": ((0.50, -0.06, 0.15), DOWN_XYZW),   # inside the wall
        "safety:step": ((0.45, -0.40, 0.30), DOWN_XYZW),        # 0.54 m from the home TCP
        "safety:table": ((0.45, 0.10, -0.045), DOWN_XYZW),      # fingertips below scene.min z
        "safety:pose": ((0.45, 0.10, 0.30), (0.0, 0.0, 0.0, 2.0)),
        "frame": ((0.45, 0.10, 0.30), DOWN_XYZW),
    }
    for check, (pos, quat) in cases.items():
        seq = client.send(pos, quat, collision_avoidance=True, frame="tool0" if check == "frame" else "base_link")
        s = client.outcome(seq)
        assert s["state"] == "failed" and s["check"] == check, (check, s)
        assert not any(x["sequence"] == seq and x["state"] == "executing" for x in client.statuses)
    time.sleep(0.5)
    assert client.trajectories == [], f"{len(client.trajectories)} trajectories reached the controller"
    assert cell.robot.goals_received == 0, f"{cell.robot.goals_received} goals reached the action server"
    with cell.world.lock:
        assert np.abs(cell.world.arm_q() - K.HOME_Q).max() < 0.01, "the arm moved"
    # Control: a safe action does reach it (the subscription / the action server works).
    seq = client.send((0.45, 0.20, 0.30), DOWN_XYZW)
    assert client.outcome(seq)["state"] == "done"
    assert (len(client.trajectories), cell.robot.goals_received) == ((1, 0) if interface == "topic" else (0, 1))


@pytest.mark.timeout(240)
def test_through_the_follow_joint_trajectory_action(bridge_env, tmp_path, ros_domain_id):
    """execution.interface action: goals to the simulated controller's FollowJointTrajectory server
    (as the UR driver's), nothing on the trajectory topic; the result decides the status."""
    params = tmp_path / "bridge_action.yaml"
    text = PARAMS.read_text()
    assert "    execution:\n" in text
    params.write_text(text.replace("    execution:\n", "    execution:\n      interface: action\n"))
    cell, client, proc = bridge_env(params=params)
    before = cell.robot.trajectories
    targets = [((0.55, -0.10, 0.20), DOWN_XYZW), ((0.45, 0.15, 0.25), yawed(DOWN_XYZW, math.radians(30)))]
    for pos, quat in targets:
        seq = client.send(pos, quat)
        s = client.outcome(seq)
        assert s["state"] == "done", f"action {seq}: {s}\n{proc.log_text()[-3000:]}"
        time.sleep(0.3)
        p, q = tcp_now(cell)
        dt_mm = 1e3 * float(np.linalg.norm(p - np.asarray(pos)))
        assert dt_mm <= 5.0 and quat_angle_deg(q, quat) <= 2.0, (pos, dt_mm, s)
    assert client.trajectories == [], "the action interface must not also publish on the topic"
    assert cell.robot.trajectories - before == len(targets)

    # No server under the configured name: refused with check `controller` after
    # action_timeout_s, and the arm stays where it is.
    proc.stop()
    nobody = tmp_path / "bridge_nobody.yaml"
    nobody.write_text(params.read_text()
                      .replace("      interface: action\n", "      interface: action\n      action_timeout_s: 1.0\n")
                      .replace("    base_frame: base_link\n",
                               "    base_frame: base_link\n"
                               "    topics:\n      follow_joint_trajectory: /nobody/follow_joint_trajectory\n"))
    env = dict(os.environ)
    env.update(ENV_SH)
    env["ROS_DOMAIN_ID"] = str(ros_domain_id)
    other = NodeProcess([str(BINARY), "bridge", "--params", str(nobody)], env, tmp_path / "bridge_nobody.log")
    try:
        n_idle = sum(s["state"] == "idle" for s in client.statuses)
        assert client.wait(lambda c: sum(s["state"] == "idle" for s in c.statuses) > n_idle, 20), other.log_text()
        time.sleep(1.0)
        with cell.world.lock:
            q0 = cell.world.arm_q().copy()
        seq = client.send((0.50, 0.0, 0.25), DOWN_XYZW)
        s = client.outcome(seq)
        assert s["state"] == "failed" and s["check"] == "controller" \
            and "/nobody/follow_joint_trajectory" in s["reason"], s
        with cell.world.lock:
            assert np.abs(cell.world.arm_q() - q0).max() < 0.01, "the arm moved"
    finally:
        other.stop()
