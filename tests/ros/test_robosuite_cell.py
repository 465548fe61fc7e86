"""`pdfactor bridge` drives a robosuite UR5e task (scripts/robosuite_cell.py's cell, robosuite's
physics in its own venv) over the UR driver's topics, exactly as it drives the MuJoCo cell: the
cloud in the camera's optical frame with the calibration on /tf_static, the arm and gripper
through the trajectory and gripper topics. The CI smoke test of the robosuite cell."""
from __future__ import annotations

import math
import os
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

import sim  # noqa: F401  (MUJOCO_GL before mujoco)
from sim import kinematics as K
from sim.robosuite_world import RobosuiteWorld, robosuite_python

from bridge_cell import quat_angle_deg, tcp_now, yawed
from ros_harness import HarnessNode
from conftest import ENV_SH, ROOT, need_binary

PARAMS = ROOT / "config" / "robosuite_bridge.yaml"
# Tool z down, the fingers closing along base_link y.
DOWN_XYZW = K.quat_xyzw_from_matrix(K.top_down(0.0))


def _need_robosuite():
    if not robosuite_python().exists():
        msg = f"{robosuite_python()} missing (scripts/setup.sh installs it)"
        if os.environ.get("PDFACTOR_REQUIRE_ROBOSUITE"):
            pytest.fail(msg)
        pytest.skip(msg)


@pytest.fixture
def lift_world():
    _need_robosuite()
    w = RobosuiteWorld("robosuite_lift", seed=1)
    yield w
    w.close()


@pytest.mark.timeout(240)
def test_the_bridge_moves_the_robosuite_arm_to_commanded_targets(lift_world, bridge_env):
    cell, client, proc = bridge_env(world=lift_world, params=PARAMS)
    cube = lift_world.object_pose("cube")[0]
    # Over robosuite's table (top at z = -0.112), clear of the cube.
    targets = [
        ((0.45, -0.20, 0.05), DOWN_XYZW, True),
        ((0.40, 0.20, 0.00), yawed(DOWN_XYZW, math.radians(40)), False),
        ((0.62, 0.15, 0.15), yawed(DOWN_XYZW, math.radians(-30)), True),
    ]
    errors = []
    for pos, quat, grip_open in targets:
        seq = client.send(pos, quat, gripper_open=grip_open)
        s = client.outcome(seq, timeout=60)
        assert s["state"] == "done", f"action {seq}: {s}\n{proc.log_text()[-3000:]}"
        time.sleep(0.3)
        p, q = tcp_now(cell)
        dt_mm = 1e3 * float(np.linalg.norm(p - np.asarray(pos)))
        dr_deg = quat_angle_deg(q, quat)
        errors.append((round(dt_mm, 2), round(dr_deg, 3)))
        # The bridge's IK is the UR5e's; robosuite's links are the UR5e's rounded to the
        # millimetre (tests/sim/test_robosuite_world.py): a few millimetres, no more.
        assert dt_mm <= 6.0 and dr_deg <= 1.0, f"target {pos}: TCP off by {dt_mm:.2f} mm / {dr_deg:.2f} deg ({s})"
        with cell.world.lock:
            finger = cell.world.finger_q()
        assert (finger < 0.1) if grip_open else (finger > 0.3), \
            f"gripper {'open' if grip_open else 'closed'} expected, finger_joint {finger:.3f}"
    print("tracking (mm, deg):", errors)
    assert len(client.trajectories) == len(targets)
    assert list(client.trajectories[0].joint_names) == list(K.ARM_JOINTS)
    # The arm passed the cube without moving it.
    assert np.linalg.norm(lift_world.object_pose("cube")[0] - cube) < 1e-3
    assert lift_world.success() is False


class Listener:
    """The cloud, /tf_static and /joint_states of a cell in another process."""

    def __init__(self, context):
        from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
        from sensor_msgs.msg import JointState, PointCloud2
        from tf2_msgs.msg import TFMessage

        be = QoSProfile(reliability=ReliabilityPolicy.BEST_EFFORT, history=HistoryPolicy.KEEP_LAST, depth=1)
        rel = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST, depth=10)
        latched = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST, depth=1,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
        # ros_harness spins the node in a thread of its own.
        self.harness = HarnessNode("robosuite_test_listener", context=context, record=False, publish=False)
        self.lock = threading.Lock()
        self.got = {"/points": [], "/tf_static": [], "/joint_states": []}
        for topic, kind, qos in (("/points", PointCloud2, be), ("/tf_static", TFMessage, latched),
                                 ("/joint_states", JointState, rel)):
            self.harness.node.create_subscription(kind, topic, lambda m, t=topic: self._add(t, m), qos)

    def _add(self, topic, msg):
        with self.lock:
            self.got[topic].append(msg)

    def wait(self, counts: dict, timeout: float) -> bool:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            with self.lock:
                if all(len(self.got[t]) >= n for t, n in counts.items()):
                    return True
            time.sleep(0.05)
        return False

    def close(self):
        self.harness.close()


@pytest.mark.timeout(120)
def test_robosuite_cell_publishes_the_cloud_and_its_frames(rclpy_context, ros_domain_id):
    """scripts/robosuite_cell.py as its own process: an organized cloud in the optical frame,
    the calibration on /tf_static, the UR joint names on /joint_states."""
    _need_robosuite()
    env = dict(os.environ)
    env.update(ENV_SH)
    env["ROS_DOMAIN_ID"] = str(ros_domain_id)
    lis = Listener(rclpy_context)
    proc = subprocess.Popen([sys.executable, str(ROOT / "scripts" / "robosuite_cell.py"), "--task", "robosuite_lift",
                             "--seed", "2", "--duration", "60"], env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)
    try:
        assert lis.wait({"/points": 2, "/joint_states": 10, "/tf_static": 1}, timeout=60), \
            {t: len(v) for t, v in lis.got.items()}
        with lis.lock:
            cloud, tf, js = lis.got["/points"][-1], lis.got["/tf_static"][-1], lis.got["/joint_states"][-1]
        assert cloud.header.frame_id == "agentview_camera_color_optical_frame"
        assert (cloud.width, cloud.height) == (128, 96)
        edges = {(t.header.frame_id, t.child_frame_id) for t in tf.transforms}
        assert ("base_link", "agentview_camera_link") in edges
        assert ("agentview_camera_link", "agentview_camera_color_optical_frame") in edges
        assert list(js.name) == list(K.ARM_JOINTS) + [K.GRIPPER_JOINT]
    finally:
        lis.close()
        proc.terminate()
        out, _ = proc.communicate(timeout=30)
    assert proc.returncode == 0, out
    assert "robosuite_lift seed 2: cloud on /points in agentview_camera_color_optical_frame" in out, out


@pytest.mark.timeout(420)
def test_the_scripted_experts_lift_stack_and_pick_place_can_through_the_bridge(rclpy_context):
    """robosuite's Lift, Stack and PickPlaceCan judged by robosuite's _check_success(), the scripted
    expert driving the whole path (cloud → expert node → pdfactor bridge → trajectory topic →
    physics)."""
    _need_robosuite()
    import evaluate as E

    rep = E.evaluate(rclpy_context, ["robosuite_lift", "robosuite_stack", "robosuite_pick_place_can"], 2, seed=42,
                     policy="expert", realtime_factor=2.0, timeout_s=40.0)
    print(E.format_table(rep))
    assert rep["simulator"] == "robosuite 1.5.2" and rep["camera_frame"] == "optical"
    assert rep["cameras"] == ["agentview"]
    assert rep["conditions"]["bridge_params"].endswith("robosuite_bridge.yaml"), rep["conditions"]
    for name, t in rep["tasks"].items():
        assert t["episodes"] == 2 and t["success_rate"] == 1.0, (name, [(e["end"], e["rejected"])
                                                                       for e in t["episodes_detail"]])
        for e in t["episodes_detail"]:
            assert not e["rejected"] and e["instruction"], e
            assert 3 <= e["keyframes"] <= len(e["plan"]), e
    with pytest.raises(ValueError, match="separate evaluations"):
        E.evaluate(rclpy_context, ["robosuite_lift", "press_button"], 1, seed=42)


@pytest.mark.timeout(240)
def test_the_shipped_robosuite_policy_reaches_for_the_cube(rclpy_context, ros_domain_id, tmp_path):
    """The node with config/robosuite.yaml (models/robosuite.safetensors) in the loop of the
    robosuite cell through the bridge: its first action is the pre-grasp over robosuite's cube
    (the MuJoCo cell's weights land 6-8 cm away). Success rates are measured by
    scripts/evaluate.py (models/README.md), not asserted here."""
    _need_robosuite()
    import evaluate as E

    need_binary()
    weights = ROOT / "models" / "robosuite.safetensors"
    rep = E.evaluate(rclpy_context, ["robosuite_lift"], 1, seed=7, policy="node", params="config/robosuite.yaml",
                     realtime_factor=1.0, timeout_s=25.0, max_keyframes=3, domain_id=ros_domain_id,
                     log_dir=tmp_path)
    assert rep["conditions"]["weights_sha256"] == E.sha256_of(weights), rep["conditions"]
    (ep,) = rep["tasks"]["robosuite_lift"]["episodes_detail"]
    log = (tmp_path / "pdfactor_node.log").read_text(errors="replace")
    assert ep["results"], f"no action in episode {ep['seed']}; node log:\n{log[-4000:]}"
    assert not any(r.startswith("untrained") for r in ep["rejected"]), ep["rejected"]
    first = ep["results"][0]
    cube_xy = np.array(ep["plan"][0][:2])  # the expert's pre-grasp: over the cube's centre
    assert first["gripper_open"] and first["result"] == "executed", first
    assert np.linalg.norm(np.array(first["pose"][:2]) - cube_xy) < 0.025, (first["pose"], cube_xy)
