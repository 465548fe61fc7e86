"""Fake RGB-D camera node: publishes the simulated organized cloud on ``/points``.

sensor_msgs/PointCloud2, frame ``base_link`` (already "calibrated"), header.stamp = the sim
time of the render as ROS time, QoS best-effort depth 1 (sensor data). Layout: see cloud.py.
The cell's sim loop calls ``maybe_publish(sim_time)``; rendering happens in that thread.
"""
from __future__ import annotations

import time

import numpy as np

from . import cloud as C
from .rostime import to_msg_time


def make_pointcloud2(xyz, rgb, stamp_ns: int, frame_id: str = "base_link"):
    from sensor_msgs.msg import PointCloud2, PointField

    h, w, _ = xyz.shape
    msg = PointCloud2()
    msg.header.stamp = to_msg_time(stamp_ns)
    msg.header.frame_id = frame_id
    msg.height = h
    msg.width = w
    msg.fields = [PointField(name=n, offset=o, datatype=C.FLOAT32, count=1) for n, o in C.FIELDS]
    msg.is_bigendian = False
    msg.point_step = C.POINT_STEP
    msg.row_step = C.POINT_STEP * w
    msg.data = C.pack_points(xyz, rgb)
    msg.is_dense = False
    return msg


class CameraNode:
    def __init__(self, context, world, clock, *, cameras=None, rate_hz: float = 5.0, noise: C.DepthNoise | None = None,
                 topic: str = "/points", frame_id: str = "base_link", seed: int = 0, node_name: str = "fake_camera"):
        from rclpy.node import Node
        from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
        from sensor_msgs.msg import PointCloud2

        self.node = Node(node_name, context=context)
        self.world = world
        self.clock = clock
        self.cameras = list(cameras or world.config.cameras)
        self.period = 1.0 / rate_hz if rate_hz > 0 else float("inf")
        self.noise = noise or C.DepthNoise()
        self.frame_id = frame_id
        self.rng = np.random.default_rng(seed)
        qos = QoSProfile(reliability=ReliabilityPolicy.BEST_EFFORT, history=HistoryPolicy.KEEP_LAST, depth=1)
        self.pub = self.node.create_publisher(PointCloud2, topic, qos)
        self.next_t = -1.0
        self.published = 0
        self.last_stamp_ns = None
        self.render_ms = []
        self.listeners = []  # callables(stamp_ns, wall_publish_s) — evaluation measures latency

    def reset_schedule(self):
        self.next_t = -1.0

    def capture_msg(self, sim_time: float):
        t0 = time.perf_counter()
        xyz, rgb = C.capture(self.world, self.cameras, self.noise, self.rng)
        stamp = self.clock.ros_ns(sim_time)
        msg = make_pointcloud2(xyz, rgb, stamp, self.frame_id)
        self.render_ms.append((time.perf_counter() - t0) * 1e3)
        del self.render_ms[:-200]
        return msg, stamp

    def maybe_publish(self, sim_time: float) -> bool:
        if sim_time + 1e-9 < self.next_t:
            return False
        msg, stamp = self.capture_msg(sim_time)
        self.pub.publish(msg)
        wall = time.monotonic()
        self.published += 1
        self.last_stamp_ns = stamp
        for f in self.listeners:
            f(stamp, wall)
        self.next_t = (sim_time if self.next_t < 0 else self.next_t) + self.period
        if self.next_t < sim_time:  # fell behind (sim jumped): resynchronise
            self.next_t = sim_time + self.period
        return True

    def destroy(self):
        self.node.destroy_node()
