"""Self-test of scripts/ros_harness.py over real DDS, without the pdfactor node.

Two rclpy contexts (= two DDS participants) on the test's domain: one publishes with the
harness, the other subscribes with plain rclpy (or the harness Recorder), and the decoded
messages are checked field by field. The cloud bytes are checked with struct at fixed
offsets, independently of ros_harness.read_cloud.
"""
from __future__ import annotations

import math
import os
import struct
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
import rclpy
from rclpy.qos import DurabilityPolicy, HistoryPolicy, ReliabilityPolicy
from sensor_msgs.msg import JointState, PointCloud2, PointField
from std_msgs.msg import Empty, String

import ros_harness as rh
from conftest import ENV_SH, ROOT
from pdfactor_msgs.msg import KeyframeAction, PolicyStatus


@pytest.fixture
def second_context(ros_domain_id):
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=ros_domain_id)
    yield ctx
    ctx.try_shutdown()


class Listener:
    """A plain rclpy subscriber node (no harness code) collecting messages of one topic."""

    def __init__(self, ctx, msg_type, topic, qos):
        self.node = rclpy.create_node(f"selftest_listener_{os.getpid()}", context=ctx)
        self.got, self.event = [], threading.Event()
        self.sub = self.node.create_subscription(msg_type, topic, self._cb, qos)
        self.executor = rclpy.executors.SingleThreadedExecutor(context=ctx)
        self.executor.add_node(self.node)

    def _cb(self, m):
        self.got.append(m)
        self.event.set()

    def spin_until(self, publish, timeout=10.0):
        """Call publish() every 50 ms (discovery may drop early ones) until a message arrives."""
        deadline = time.monotonic() + timeout
        while not self.got and time.monotonic() < deadline:
            publish()
            self.executor.spin_once(timeout_sec=0.05)
        assert self.got, f"nothing received on {self.sub.topic_name} within {timeout}s"
        return self.got[0]

    def close(self):
        self.executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()


def test_scene_cloud_round_trip(harness, second_context):
    width, height = 64, 48
    sent = rh.make_cloud(width=width, height=height, stamp=rh.to_time(1700000000.25))
    lis = Listener(second_context, PointCloud2, rh.TOPIC_POINTS, rh.SENSOR_QOS)
    try:
        got = lis.spin_until(lambda: harness.pubs.publish_cloud(sent))
    finally:
        lis.close()

    assert got.header.frame_id == "base_link"
    assert (got.header.stamp.sec, got.header.stamp.nanosec) == (1700000000, 250000000)
    assert (got.height, got.width) == (height, width)
    assert [(f.name, f.offset, f.datatype, f.count) for f in got.fields] == [
        ("x", 0, PointField.FLOAT32, 1), ("y", 4, PointField.FLOAT32, 1),
        ("z", 8, PointField.FLOAT32, 1), ("rgb", 12, PointField.FLOAT32, 1)]
    assert (got.point_step, got.row_step, got.is_bigendian, got.is_dense) == (16, 16 * width, False, True)
    data = bytes(got.data)
    assert len(data) == 16 * width * height

    # Independent decoding with struct at fixed offsets: pixel (r, c) at r*row_step + c*16.
    xyz_ref, rgb_ref = rh.scene_arrays(width, height)
    for r, c in [(0, 0), (height - 1, width - 1), (17, 40)]:
        x, y, z, rgb_u32 = struct.unpack_from("<fffI", data, r * got.row_step + c * 16)
        assert (x, y, z) == tuple(float(v) for v in xyz_ref[r, c])
        assert rgb_u32 >> 24 == 0, "PCL packing leaves the top byte zero"
        assert ((rgb_u32 >> 16) & 255, (rgb_u32 >> 8) & 255, rgb_u32 & 255) == tuple(rgb_ref[r, c])

    # Whole cloud with numpy: geometry of the default scene.
    arr = np.frombuffer(data, dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("rgb", "<u4")])
    arr = arr.reshape(height, width)
    assert np.all((arr["x"] > 0.3) & (arr["x"] < 0.8)) and np.all((arr["y"] > -0.3) & (arr["y"] < 0.3))
    assert np.all(np.diff(arr["x"][:, 0]) > 0) and np.all(np.diff(arr["y"][0, :]) > 0), \
        "rows must run along +x and columns along +y"
    heights = set(np.unique(arr["z"]).tolist())
    assert heights == {0.0, np.float32(0.05).item(), np.float32(0.03).item()}
    colours = {((u >> 16) & 255, (u >> 8) & 255, u & 255) for u in np.unique(arr["rgb"]).tolist()}
    assert colours == {rh.TABLE_RGB} | {b.rgb for b in rh.DEFAULT_BOXES}
    red = rh.DEFAULT_BOXES[0]
    on_red = (arr["rgb"] == (red.rgb[0] << 16 | red.rgb[1] << 8 | red.rgb[2]))
    assert on_red.sum() >= 4
    assert np.all(arr["z"][on_red] == np.float32(red.height))
    assert abs(arr["x"][on_red].mean() - red.center_xy[0]) < 0.01
    assert abs(arr["y"][on_red].mean() - red.center_xy[1]) < 0.01

    # The harness's own decoder agrees with the raw view.
    xyz, rgb = rh.read_cloud(got)
    np.testing.assert_array_equal(xyz, xyz_ref)
    np.testing.assert_array_equal(rgb, rgb_ref)


def test_points_publisher_uses_sensor_qos(harness):
    infos = harness.node.get_publishers_info_by_topic(rh.TOPIC_POINTS)
    assert len(infos) == 1
    qos = infos[0].qos_profile  # as discovered: history/depth are not announced
    assert qos.reliability == ReliabilityPolicy.BEST_EFFORT
    assert qos.durability == DurabilityPolicy.VOLATILE
    local = harness.pubs.cloud.qos_profile
    assert (local.history, local.depth) == (HistoryPolicy.KEEP_LAST, 1)
    for topic in (rh.TOPIC_INSTRUCTION, rh.TOPIC_TRIGGER):
        (info,) = harness.node.get_publishers_info_by_topic(topic)
        assert info.qos_profile.reliability == ReliabilityPolicy.RELIABLE


def test_instruction_trigger_and_joint_states(harness, second_context):
    lis = Listener(second_context, String, rh.TOPIC_INSTRUCTION, rh.RELIABLE_QOS)
    try:
        got = lis.spin_until(lambda: harness.pubs.publish_instruction("pick up the red block"))
        assert got.data == "pick up the red block"
    finally:
        lis.close()

    lis = Listener(second_context, Empty, rh.TOPIC_TRIGGER, rh.RELIABLE_QOS)
    try:
        assert isinstance(lis.spin_until(harness.pubs.trigger), Empty)
    finally:
        lis.close()

    # The rate-driven stream, with the gripper joint and a changed pose.
    pose = [0.1, -1.2, 1.3, -1.4, -1.5, 0.6]
    harness.pubs.set_joints(pose, gripper=0.04)
    harness.pubs.start_joint_states(rate_hz=50)
    lis = Listener(second_context, JointState, rh.TOPIC_JOINT_STATES, rh.RELIABLE_QOS)
    try:
        t0 = time.monotonic()
        while len(lis.got) < 10 and time.monotonic() - t0 < 10:
            lis.executor.spin_once(timeout_sec=0.05)
        elapsed = time.monotonic() - t0
    finally:
        lis.close()
    assert len(lis.got) >= 10, "joint-state stream too slow or absent"
    assert elapsed < 5.0
    js = lis.got[-1]
    assert list(js.name) == list(rh.UR_JOINTS) + [rh.GRIPPER_JOINT]
    assert list(js.position) == pose + [0.04]
    assert list(js.velocity) == [0.0] * 7, "zero velocities = robot at rest"
    stamps = [m.header.stamp.sec + m.header.stamp.nanosec * 1e-9 for m in lis.got]
    assert all(b > a for a, b in zip(stamps, stamps[1:])), "stamps must increase"
    assert abs(stamps[-1] - time.time()) < 5.0, "stamped with the wall clock"


def test_home_pose_default():
    js = rh.make_joint_state()
    assert list(js.name) == list(rh.UR_JOINTS)
    assert list(js.position) == [0.0, -1.57, 1.57, -1.57, -1.57, 0.0]
    assert list(js.velocity) == [0.0] * 6 and list(js.effort) == [0.0] * 6


def test_recorder_receives_node_outputs(second_context, rclpy_context):
    """A stand-in for the Rust node publishes action + status; the Recorder decodes both."""
    rec_node = rh.HarnessNode(context=rclpy_context, publish=False)
    fake = rclpy.create_node("fake_pdfactor", context=second_context)
    try:
        apub = fake.create_publisher(KeyframeAction, rh.TOPIC_ACTION, rh.RELIABLE_QOS)
        spub = fake.create_publisher(PolicyStatus, rh.TOPIC_STATUS, rh.RELIABLE_QOS)
        a = KeyframeAction()
        a.header.frame_id = "base_link"
        a.pose.position.x, a.pose.position.y, a.pose.position.z = 0.5, -0.125, 0.25
        a.pose.orientation.z, a.pose.orientation.w = math.sqrt(0.5), math.sqrt(0.5)
        a.gripper_open, a.collision_avoidance, a.confidence = False, True, 0.75
        a.instruction, a.episode_id, a.keyframe_index, a.sequence = "stack", 3, 1, 2**40 + 7
        s = PolicyStatus(state=PolicyStatus.STATE_REJECTED, state_name="rejected",
                         reason="cloud frame camera_link != base_link", cloud_age_s=-1.0)
        deadline = time.monotonic() + 10
        while apub.get_subscription_count() < 1 or spub.get_subscription_count() < 1:
            assert time.monotonic() < deadline, "recorder never matched"
            time.sleep(0.02)
        for i in range(3):
            a.sequence = 2**40 + i
            apub.publish(a)
        spub.publish(s)
        rec = rec_node.recorder
        got = rec.wait_for_action(lambda m: m.sequence == 2**40 + 2, timeout=10)
        assert [m.sequence for m in rec.wait_for_count("action", 3)] == [2**40, 2**40 + 1, 2**40 + 2]
        assert got.pose.position.y == -0.125 and got.pose.orientation.w == pytest.approx(math.sqrt(0.5))
        assert (got.gripper_open, got.collision_avoidance, got.confidence) == (False, True, 0.75)
        assert (got.instruction, got.episode_id, got.keyframe_index) == ("stack", 3, 1)
        st = rec.wait_for_status(lambda m: m.state == PolicyStatus.STATE_REJECTED, timeout=10)
        assert "camera_link" in st.reason and st.cloud_age_s == -1.0
        # wait_for really times out (and does not see messages that never came).
        t0 = time.monotonic()
        with pytest.raises(TimeoutError):
            rec.wait_for_action(lambda m: m.sequence == 12345, timeout=0.3)
        assert 0.25 < time.monotonic() - t0 < 2.0
        assert rec.wait_for_action(start=2).sequence == 2**40 + 2
    finally:
        fake.destroy_node()
        rec_node.close()


@pytest.mark.parametrize("defect", rh.DEFECTS)
def test_bad_clouds_break_exactly_their_rule(defect):
    good = rh.make_cloud()
    bad = rh.make_cloud(defect=defect)
    if defect == "wrong_point_step":
        assert bad.point_step == 12 and max(f.offset + 4 for f in bad.fields) == 16
        assert len(bad.data) == len(good.data) and bad.row_step == good.row_step
    elif defect == "missing_field":
        assert [f.name for f in bad.fields] == ["x", "y", "rgb"]
        assert bad.point_step == 12 and len(bad.data) == bad.row_step * bad.height
    elif defect == "nan":
        xyz, rgb = rh.read_cloud(bad)
        assert np.isnan(xyz).all() and not bad.is_dense
        np.testing.assert_array_equal(rgb, rh.read_cloud(good)[1])
    elif defect == "wrong_frame":
        assert bad.header.frame_id == "camera_link" and bytes(bad.data) == bytes(good.data)
    elif defect == "truncated":
        assert 0 < len(bad.data) < bad.row_step * bad.height
        assert len(bad.data) % bad.point_step != 0
    if defect in ("wrong_point_step", "missing_field", "truncated"):
        with pytest.raises(ValueError):
            rh.read_cloud(bad)
    if defect != "wrong_frame":
        assert bad.header.frame_id == "base_link"


def test_unorganized_cloud_drops_invalid_points():
    xyz, rgb = rh.scene_arrays(8, 6)
    xyz[0, 0] = np.nan
    msg = rh.make_cloud(xyz, rgb, organized=False)
    assert msg.height == 1 and msg.width == 47 and msg.is_dense
    got, got_rgb = rh.read_cloud(msg)
    np.testing.assert_array_equal(got[0], xyz.reshape(-1, 3)[1:])
    np.testing.assert_array_equal(got_rgb[0], rgb.reshape(-1, 3)[1:])


def test_rgb_packing_matches_pcl():
    packed = rh.pack_rgb(np.array([[255, 0, 0], [0, 255, 0], [0, 0, 255], [1, 2, 3]], np.uint8))
    assert packed.dtype == np.float32
    assert packed.view(np.uint32).tolist() == [0xFF0000, 0x00FF00, 0x0000FF, 0x010203]
    assert rh.unpack_rgb(packed).tolist() == [[255, 0, 0], [0, 255, 0], [0, 0, 255], [1, 2, 3]]


@pytest.mark.timeout(60)
def test_mock_cli_prints_actions(second_context, ros_domain_id):
    """`ros_harness.py mock --count 2` (a scene for a node without the sim) prints each action, exits 0,
    and feeds the node's inputs while it runs."""
    env = dict(os.environ, **ENV_SH, ROS_DOMAIN_ID=str(ros_domain_id))
    proc = subprocess.Popen([sys.executable, str(ROOT / "scripts" / "ros_harness.py"), "mock",
                             "--count", "2", "--timeout", "40", "--instruction", "press the button"],
                            env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    node = rclpy.create_node("fake_pdfactor_cli", context=second_context)
    executor = rclpy.executors.SingleThreadedExecutor(context=second_context)
    executor.add_node(node)
    instructions, clouds = [], []
    node.create_subscription(String, rh.TOPIC_INSTRUCTION, instructions.append, rh.RELIABLE_QOS)
    node.create_subscription(PointCloud2, rh.TOPIC_POINTS, clouds.append, rh.SENSOR_QOS)
    apub = node.create_publisher(KeyframeAction, rh.TOPIC_ACTION, rh.RELIABLE_QOS)
    try:
        deadline = time.monotonic() + 30
        while not (instructions and clouds) and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
        assert instructions and instructions[0].data == "press the button", "mock sent no instruction"
        assert clouds and clouds[0].width == 64 and clouds[0].height == 48
        seq = 100
        while proc.poll() is None and time.monotonic() < deadline:
            a = KeyframeAction(sequence=seq, instruction="press the button", confidence=0.5)
            a.pose.position.x = 0.625
            apub.publish(a)
            seq += 1
            executor.spin_once(timeout_sec=0.2)
        out, err = proc.communicate(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
        executor.shutdown(timeout_sec=1.0)
        node.destroy_node()
    assert proc.returncode == 0, err
    lines = [line for line in out.splitlines() if line.startswith("action ")]
    assert len(lines) == 2, out
    assert "pos=(0.6250," in lines[0] and "instruction='press the button'" in lines[0]
    s0, s1 = (int(line.split("seq=")[1].split()[0]) for line in lines)
    assert s1 == s0 + 1 and s0 >= 100
