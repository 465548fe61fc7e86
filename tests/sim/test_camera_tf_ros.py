"""The cell in optical camera-frame mode over real rclpy/FastDDS: /tf_static is latched (a
subscriber that joins after it was sent still gets it), holds every camera's two transforms in
one message stamped with the cell's time at start, carries the calibration error asked for, and
each camera's cloud arrives on its own topic in its own optical frame."""
import math
import os
import threading
import time

import numpy as np
import pytest
import rclpy

import ros_harness
from sim.cell import SimCell, camera_specs

ERROR_M, ERROR_DEG = 0.02, 1.5
W, H = 64, 48


def quat_matrix(q):
    x, y, z, w = q.x, q.y, q.z, q.w
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def pose(ts):
    T = np.eye(4)
    T[:3, :3] = quat_matrix(ts.transform.rotation)
    t = ts.transform.translation
    T[:3, 3] = [t.x, t.y, t.z]
    return T


@pytest.fixture
def domain_id():
    os.environ.setdefault("ROS_DISTRO", "jazzy")
    return ros_harness.free_domain_id()


def test_tf_static_reaches_a_late_subscriber_with_the_calibration_error(domain_id):
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import PointCloud2
    from tf2_msgs.msg import TFMessage

    cell_ctx, late_ctx = rclpy.Context(), rclpy.Context()
    rclpy.init(context=cell_ctx, domain_id=domain_id)
    cell = SimCell(cell_ctx, None, cameras=camera_specs(("front", "left"), W, H), camera_frame="optical",
                   calib_error_m=ERROR_M, calib_error_deg=ERROR_DEG, seed=3)
    start_ns = cell.clock.ros_ns(cell.world.time)
    cell.start()
    node = None
    try:
        time.sleep(1.0)  # /tf_static went out at start; this subscriber (another participant) comes later
        rclpy.init(context=late_ctx, domain_id=domain_id)
        node = Node("late_tf_listener", context=late_ctx)
        got = {"tf": [], "/front/points": [], "/left/points": []}
        lock = threading.Lock()

        def add(key, m):
            with lock:
                got[key].append(m)

        latched = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL,
                             history=HistoryPolicy.KEEP_LAST, depth=1)
        node.create_subscription(TFMessage, "/tf_static", lambda m: add("tf", m), latched)
        be = QoSProfile(reliability=ReliabilityPolicy.BEST_EFFORT, history=HistoryPolicy.KEEP_LAST, depth=1)
        for topic in ("/front/points", "/left/points"):
            node.create_subscription(PointCloud2, topic, lambda m, k=topic: add(k, m), be)
        ex = SingleThreadedExecutor(context=late_ctx)
        ex.add_node(node)
        end = time.monotonic() + 15.0
        while time.monotonic() < end and not all(got.values()):
            ex.spin_once(timeout_sec=0.05)
        ex.spin_once(timeout_sec=0.5)  # a second /tf_static would show up here
        assert cell.loop_error is None

        assert len(got["tf"]) == 1, "no (or more than one) /tf_static message for a late subscriber"
        msg = got["tf"][0]
        pairs = {(ts.header.frame_id, ts.child_frame_id) for ts in msg.transforms}
        assert pairs == {("base_link", "front_camera_link"), ("front_camera_link", "front_camera_color_optical_frame"),
                         ("base_link", "left_camera_link"), ("left_camera_link", "left_camera_color_optical_frame")}
        assert len(msg.transforms) == 4
        assert {ts.header.stamp.sec * 10**9 + ts.header.stamp.nanosec for ts in msg.transforms} == {start_ns}

        by_child = {ts.child_frame_id: ts for ts in msg.transforms}
        for cam in cell.world.config.cameras:
            link, optical = by_child[f"{cam.name}_camera_link"], by_child[f"{cam.name}_camera_color_optical_frame"]
            published = pose(link) @ pose(optical)
            true_pos, true_R = cell.world.camera_pose_cv(cam)  # the simulator's optical frame
            assert np.linalg.norm(published[:3, 3] - true_pos) == pytest.approx(ERROR_M, abs=1e-6)
            dR = published[:3, :3] @ true_R.T
            angle = math.degrees(math.acos(np.clip((np.trace(dR) - 1) / 2, -1, 1)))
            assert angle == pytest.approx(ERROR_DEG, abs=1e-4)

            (cloud, *_) = got[f"/{cam.name}/points"]
            assert cloud.header.frame_id == f"{cam.name}_camera_color_optical_frame"
            assert (cloud.height, cloud.width) == (H, W)
            assert cloud.header.stamp.sec * 10**9 + cloud.header.stamp.nanosec >= start_ns
    finally:
        if node is not None:
            node.destroy_node()
        late_ctx.try_shutdown()
        cell.stop()
        cell_ctx.try_shutdown()
