"""The bridge in the loop of the simulated cell, shared by test_bridge.py and
test_bridge_safety.py: the action client that records the bridge's statuses and the controller
topic, an obstacle monitor run in the sim thread, and `start_bridge`, which the `bridge_env`
fixture (conftest.py) calls.

The cell runs in the test process without direct action execution (as `sim_cell.py
--no-direct`), on an empty table (no task objects), with the front and left cameras.
"""
from __future__ import annotations

import json
import math
import os
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy

import sim  # noqa: F401  (MUJOCO_GL before mujoco)
from sim import kinematics as K
from sim.cell import SimCell, camera_specs
from sim.world import Obstacle

from conftest import BINARY, ENV_SH, ROOT, NodeProcess, wait_locked

REL = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST, depth=100)
TRAJ_TOPIC = "/scaled_joint_trajectory_controller/joint_trajectory"
PARAMS = ROOT / "config" / "sim_bridge.yaml"
# A wall between the home TCP (y = +0.133) and targets at y = -0.25: x 0.35..0.65, y -0.09..-0.03,
# z 0..0.30 (same as the Rust planner test).
WALL = Obstacle("wall", (0.50, -0.06, 0.15), (0.15, 0.03, 0.15))
HOME_TCP = K.tcp_in_base_link(K.HOME_Q)
DOWN_XYZW = K.quat_xyzw_from_matrix(HOME_TCP[:3, :3])


def yawed(q_xyzw, yaw):
    """Rotate an orientation by `yaw` about base_link z."""
    c, s = math.cos(yaw), math.sin(yaw)
    rz = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
    x, y, z, w = q_xyzw
    R = np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])
    return K.quat_xyzw_from_matrix(rz @ R)


def quat_angle_deg(a, b):
    d = abs(float(np.dot(np.asarray(a), np.asarray(b))))
    return math.degrees(2 * math.acos(min(1.0, d)))


class Client:
    """Publishes actions, collects bridge statuses and every trajectory on the controller topic."""

    def __init__(self, context):
        from pdfactor_msgs.msg import KeyframeAction
        from std_msgs.msg import String
        from trajectory_msgs.msg import JointTrajectory

        self.KeyframeAction = KeyframeAction
        self.node = Node("bridge_test_client", context=context)
        self.lock = threading.Lock()
        self.statuses, self.trajectories = [], []
        self.node.create_subscription(String, "/pdfactor/bridge_status", self._on_status, REL)
        self.node.create_subscription(JointTrajectory, TRAJ_TOPIC, self._on_traj, REL)
        self.pub = self.node.create_publisher(KeyframeAction, "/pdfactor/action", REL)
        self.sequence = 0

    def _on_status(self, m):
        with self.lock:
            self.statuses.append(json.loads(m.data))

    def _on_traj(self, m):
        with self.lock:
            self.trajectories.append(m)

    def send(self, position, orientation_xyzw, gripper_open=True, collision_avoidance=False, frame="base_link") -> int:
        self.sequence += 1
        a = self.KeyframeAction()
        # Stamped now, as the node stamps an action with its cloud's time (the bridge refuses
        # actions far from the joint states' clock: execution.max_action_age_s).
        a.header.stamp = self.node.get_clock().now().to_msg()
        a.header.frame_id = frame
        a.pose.position.x, a.pose.position.y, a.pose.position.z = (float(v) for v in position)
        o = a.pose.orientation
        o.x, o.y, o.z, o.w = (float(v) for v in orientation_xyzw)
        a.gripper_open = gripper_open
        a.collision_avoidance = collision_avoidance
        a.confidence = 1.0
        a.sequence = self.sequence
        a.untrained = False
        self.pub.publish(a)
        return self.sequence

    def wait(self, pred, timeout):
        return wait_locked(self.lock, lambda: pred(self), timeout)

    def outcome(self, seq, timeout=40.0):
        """The bridge's final status (done/failed) for action `seq`."""
        def final(c):
            for s in c.statuses:
                if s.get("sequence") == seq and s["state"] in ("done", "failed"):
                    return s
            return None
        s = self.wait(final, timeout)
        assert s is not None, f"no final status for action {seq} in {timeout} s; statuses: {self.statuses[-5:]}"
        return s


class ObstacleMonitor:
    """Runs in the sim thread after every chunk: contacts with and distance to the obstacle."""

    def __init__(self, name):
        self.name, self.contacts, self.min_distance = name, [], math.inf

    def __call__(self, w):
        touching = [b for b in w.obstacle_contacts(self.name) if not b.startswith("table")]
        if touching:
            self.contacts.append((w.time, touching))
        self.min_distance = min(self.min_distance, w.robot_obstacle_distance(self.name))


def tcp_now(cell):
    with cell.world.lock:
        p, q = cell.world.tcp_pose_xyzw()
    return np.asarray(p), np.asarray(q)


def start_bridge(started, rclpy_context, ros_domain_id, tmp_path, obstacles=(), params: Path = PARAMS,
                 monitor=None, env_extra=None, camera_frame="base_link", world=None):
    """A cell, a client and a `pdfactor bridge` process (appended to `started`), once the bridge
    says idle. camera_frame "base_link": the front and left cameras merged into one calibrated
    cloud; "optical": the front camera's cloud in its optical frame, the calibration on
    /tf_static. ``world``: the cell's world instead of an empty MuJoCo table (a RobosuiteWorld;
    its camera in the optical frame; the caller closes it)."""
    if not BINARY.exists():
        msg = f"{BINARY} not built (cargo build --release)"
        if os.environ.get("PDFACTOR_REQUIRE_BINARY"):
            pytest.fail(msg)
        pytest.skip(msg)
    if world is not None:
        camera_frame = "optical"
        cell = SimCell(rclpy_context, None, world=world, direct_mode=False, seed=1, camera_frame=camera_frame)
    else:
        names = ["front", "left"] if camera_frame == "base_link" else ["front"]
        cell = SimCell(rclpy_context, None, cameras=camera_specs(names), direct_mode=False,
                       obstacles=list(obstacles), seed=1, camera_frame=camera_frame)
    if monitor is not None:
        cell.on_chunk.append(monitor)
    client = Client(rclpy_context)
    cell.add_node(client.node)
    cell.start()
    cell.reset(seed=1, publish_instruction=False)
    env = dict(os.environ)
    env.update(ENV_SH)
    env["ROS_DOMAIN_ID"] = str(ros_domain_id)
    env.update(env_extra or {})
    proc = NodeProcess([str(BINARY), "bridge", "--params", str(params)], env,
                       tmp_path / f"bridge_{len(started)}.log")
    started.append((cell, proc))
    # Up when its idle status arrives (its subscriptions are then matched soon after).
    assert client.wait(lambda c: any(s["state"] == "idle" for s in c.statuses), 20), \
        f"no bridge status:\n{proc.log_text()}"
    if camera_frame == "optical":
        # /tf_static is latched; its delivery to a late reader can follow the match by a while.
        camera = cell.world.config.cameras[0].name
        proc.wait_for_log(f"{camera}_camera_color_optical_frame' received", timeout=30)
    time.sleep(1.0)  # joint states and a cloud reach the bridge
    return cell, client, proc
