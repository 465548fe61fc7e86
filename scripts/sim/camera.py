"""Fake RGB-D camera node: publishes the simulated organized clouds, and the camera frames on
/tf_static.

sensor_msgs/PointCloud2, header.stamp = the sim time of the render as ROS time, QoS best-effort
depth 1 (sensor data). Layout: see cloud.py. Two camera-frame modes (``camera_frame``):

  ``"base_link"`` (default)  one cloud on ``topic`` (``/points``), frame ``base_link`` (already
                             "calibrated"); several cameras are stacked into one organized cloud.
  ``"optical"``              what a real driver publishes: each camera's cloud in its own
                             ``<name>_camera_color_optical_frame`` (z forward, x right, y down),
                             on ``topic`` with one camera, on ``/<name>`` + ``topic``
                             (``/front/points``, ``/left/points``) with several; and, once, one
                             tf2_msgs/TFMessage on /tf_static (reliable, transient local, depth 1,
                             as tf2_ros's StaticTransformBroadcaster) with base_link →
                             ``<name>_camera_link`` (the hand-eye calibration, off by
                             ``calibration``) and ``<name>_camera_link`` → the optical frame.
The cell's sim loop calls ``maybe_publish(sim_time)``; rendering happens in that thread.
"""
from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from . import cloud as C
from . import frames as F
from .rostime import to_msg_time

TF_STATIC_TOPIC = "/tf_static"


@dataclass(frozen=True)
class CloudStream:
    """One published cloud: its topic, header.frame_id and the cameras it holds (in order)."""

    topic: str
    frame_id: str
    cameras: tuple


def cloud_streams(cameras, camera_frame: str = "base_link", topic: str = "/points") -> list[CloudStream]:
    """Which cloud goes where: base_link mode merges every camera on ``topic``; optical mode gives
    each camera its own stream in its optical frame (``topic``, or ``/<name>`` + ``topic`` when
    there are several cameras)."""
    F.check_camera_frame(camera_frame)
    cameras = tuple(cameras)
    if not cameras:
        raise ValueError("no cameras")
    names = [c.name for c in cameras]
    if len(set(names)) != len(names):
        raise ValueError(f"camera names must be unique, got {names}")
    if camera_frame == "base_link":
        return [CloudStream(topic, F.BASE_FRAME, cameras)]
    if len(cameras) == 1:
        return [CloudStream(topic, F.optical_frame(cameras[0].name), cameras)]
    return [CloudStream(f"/{c.name}{topic}", F.optical_frame(c.name), (c,)) for c in cameras]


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


def tf_static_qos():
    """Reliable, transient local, keep last 1: tf2_ros's StaticBroadcasterQoS."""
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    return QoSProfile(reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL,
                      history=HistoryPolicy.KEEP_LAST, depth=1)


def capture_streams(world, streams, camera_frame: str, noise: C.DepthNoise, rng: np.random.Generator):
    """Render every stream's cameras: [(stream, xyz, rgb)], base_link clouds merged per stream."""
    if camera_frame == "base_link":
        return [(s, *C.capture(world, s.cameras, noise, rng)) for s in streams]
    out = []
    for s in streams:
        (xyz, rgb), = C.capture_each(world, s.cameras, noise, rng, frame="optical")
        out.append((s, xyz, rgb))
    return out


class CameraNode:
    def __init__(self, context, world, clock, *, cameras=None, rate_hz: float = 5.0, noise: C.DepthNoise | None = None,
                 topic: str = "/points", camera_frame: str = "base_link",
                 calibration: F.CalibrationError | None = None, seed: int = 0, node_name: str = "fake_camera"):
        from rclpy.node import Node
        from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
        from sensor_msgs.msg import PointCloud2

        self.calibration = calibration or F.CalibrationError()
        F.check_camera_options(camera_frame, self.calibration)
        self.camera_frame = camera_frame
        self.world = world
        self.clock = clock
        self.cameras = list(cameras or world.config.cameras)
        self.streams = cloud_streams(self.cameras, self.camera_frame, topic)
        self.node = Node(node_name, context=context)
        self.period = 1.0 / rate_hz if rate_hz > 0 else float("inf")
        self.noise = noise or C.DepthNoise()
        self.rng = np.random.default_rng(seed)
        qos = QoSProfile(reliability=ReliabilityPolicy.BEST_EFFORT, history=HistoryPolicy.KEEP_LAST, depth=1)
        self.pubs = [self.node.create_publisher(PointCloud2, s.topic, qos) for s in self.streams]
        self.pub = self.pubs[0]
        self.tf_pub = None
        self.static_transforms = []
        if self.camera_frame == "optical":
            from tf2_msgs.msg import TFMessage

            self.tf_pub = self.node.create_publisher(TFMessage, TF_STATIC_TOPIC, tf_static_qos())
        self.next_t = -1.0
        self.published = 0  # captures (each publishes one cloud per stream)
        self.last_stamp_ns = None
        self.render_ms = []
        self.listeners = []  # callables(stamp_ns, wall_publish_s) — evaluation measures latency

    @property
    def topics(self) -> list[str]:
        return [s.topic for s in self.streams]

    def publish_static_tf(self, stamp_ns: int):
        """Optical mode: publishes every camera's two transforms in one /tf_static message
        (latched) and logs the calibration error applied. Returns the message (None in
        base_link mode)."""
        if self.tf_pub is None:
            return None
        self.static_transforms = F.camera_transforms(self.world, self.cameras, self.calibration)
        msg = F.tf_message(self.static_transforms, stamp_ns)
        self.tf_pub.publish(msg)
        log = self.node.get_logger()
        for cam in self.cameras:
            log.info(self.calibration.describe(cam.name))
        return msg

    def reset_schedule(self):
        self.next_t = -1.0

    def capture_msgs(self, sim_time: float):
        """Renders every camera now: ([PointCloud2 per stream], stamp_ns)."""
        t0 = time.perf_counter()
        clouds = capture_streams(self.world, self.streams, self.camera_frame, self.noise, self.rng)
        stamp = self.clock.ros_ns(sim_time)
        msgs = [make_pointcloud2(xyz, rgb, stamp, s.frame_id) for s, xyz, rgb in clouds]
        self.render_ms.append((time.perf_counter() - t0) * 1e3)
        del self.render_ms[:-200]
        return msgs, stamp

    def maybe_publish(self, sim_time: float) -> bool:
        if sim_time + 1e-9 < self.next_t:
            return False
        msgs, stamp = self.capture_msgs(sim_time)
        for pub, msg in zip(self.pubs, msgs):
            pub.publish(msg)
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
