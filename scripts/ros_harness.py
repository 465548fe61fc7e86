#!/usr/bin/env python3
"""ROS 2 (rclpy) harness for driving and observing the pdfactor node.

Importable module (tests/ros/ uses it) and a CLI:

    source scripts/env.sh
    python scripts/ros_harness.py mock [--count N]   # fake camera + operator + robot, print actions
    python scripts/ros_harness.py record             # print actions and statuses only
    python scripts/ros_harness.py free-domain        # print a ROS domain id nobody uses now
    python scripts/ros_harness.py --help

Topics (the node's interface, see README.md):
    in : /points (sensor_msgs/PointCloud2, best effort, depth 1, volatile: sensor-data QoS)
         /instruction (std_msgs/String, reliable, depth 10)
         /joint_states (sensor_msgs/JointState, reliable, depth 10)
         /pdfactor/trigger (std_msgs/Empty, reliable, depth 10)
    out: /pdfactor/action (pdfactor_msgs/KeyframeAction, reliable)
         /pdfactor/status (pdfactor_msgs/PolicyStatus, reliable)
         /pdfactor/target_pose (geometry_msgs/PoseStamped), /pdfactor/markers
         (visualization_msgs/MarkerArray): subscribed best effort, which matches a publisher
         of either reliability.

Clouds: x, y, z float32 + rgb float32 (PCL packing: uint32 0x00RRGGBB reinterpreted as
float32), little endian, point_step 16. `make_cloud()` builds the default valid scene (a table
plane at z=0 in base_link over x in [0.3, 0.8], y in [-0.3, 0.3], with a red, a green and a
blue box on it, 64x48 organized) or its bad variants (`defect=`, see DEFECTS).
"""
from __future__ import annotations

import argparse
import itertools
import math
import os
import socket
import sys
import threading
import time
from dataclasses import dataclass
from typing import Callable, Iterable, Sequence

import numpy as np

import rclpy
import rclpy.signals
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import (DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy)

from builtin_interfaces.msg import Time
from geometry_msgs.msg import PoseStamped
from sensor_msgs.msg import JointState, PointCloud2, PointField
from std_msgs.msg import Empty, Header, String
from visualization_msgs.msg import MarkerArray

try:  # built from msg/ by scripts/setup.sh
    from pdfactor_msgs.msg import KeyframeAction, PolicyStatus
except ImportError as e:  # pragma: no cover - only without setup.sh
    raise ImportError(f"pdfactor_msgs not importable ({e}); run scripts/setup.sh") from e

# --------------------------------------------------------------------------- constants

TOPIC_POINTS = "/points"
TOPIC_INSTRUCTION = "/instruction"
TOPIC_JOINT_STATES = "/joint_states"
TOPIC_TRIGGER = "/pdfactor/trigger"
TOPIC_ACTION = "/pdfactor/action"
TOPIC_STATUS = "/pdfactor/status"
TOPIC_TARGET_POSE = "/pdfactor/target_pose"
TOPIC_MARKERS = "/pdfactor/markers"

BASE_FRAME = "base_link"
UR_JOINTS = ("shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint",
             "wrist_1_joint", "wrist_2_joint", "wrist_3_joint")
GRIPPER_JOINT = "finger_joint"
HOME_POSITIONS = (0.0, -1.57, 1.57, -1.57, -1.57, 0.0)

#: the table of the default scene, base_link, metres
TABLE_X = (0.3, 0.8)
TABLE_Y = (-0.3, 0.3)
TABLE_Z = 0.0
TABLE_RGB = (128, 128, 128)


@dataclass(frozen=True)
class Box:
    """An axis-aligned box standing on the table (seen from above by the fake camera)."""
    name: str
    center_xy: tuple[float, float]
    size_xy: tuple[float, float]
    height: float
    rgb: tuple[int, int, int]


DEFAULT_BOXES = (
    Box("red_block", (0.50, 0.10), (0.06, 0.06), 0.05, (220, 30, 30)),
    Box("green_block", (0.65, -0.15), (0.06, 0.06), 0.05, (30, 200, 40)),
    Box("blue_bowl", (0.40, -0.10), (0.10, 0.10), 0.03, (30, 60, 220)),
)

SENSOR_QOS = QoSProfile(reliability=ReliabilityPolicy.BEST_EFFORT, history=HistoryPolicy.KEEP_LAST,
                        depth=1, durability=DurabilityPolicy.VOLATILE)
RELIABLE_QOS = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST,
                          depth=10, durability=DurabilityPolicy.VOLATILE)
BEST_EFFORT_QOS = QoSProfile(reliability=ReliabilityPolicy.BEST_EFFORT,
                             history=HistoryPolicy.KEEP_LAST, depth=10,
                             durability=DurabilityPolicy.VOLATILE)

# --------------------------------------------------------------------------- clouds

#: bad-cloud variants make_cloud() can produce
DEFECTS = ("wrong_point_step", "missing_field", "nan", "wrong_frame", "truncated")

_FIELD_OFFSETS = {"x": 0, "y": 4, "z": 8, "rgb": 12}


def pack_rgb(rgb) -> np.ndarray:
    """uint8 (..., 3) RGB -> float32 (...) with the bits of uint32 0x00RRGGBB (PCL packing)."""
    rgb = np.asarray(rgb, dtype=np.uint32)
    u = (rgb[..., 0] << 16) | (rgb[..., 1] << 8) | rgb[..., 2]
    return u.astype(np.uint32).view(np.float32)


def unpack_rgb(packed) -> np.ndarray:
    """float32 (...) PCL-packed rgb -> uint8 (..., 3); the inverse of pack_rgb."""
    u = np.asarray(packed, dtype=np.float32).view(np.uint32)
    return np.stack([(u >> 16) & 0xFF, (u >> 8) & 0xFF, u & 0xFF], axis=-1).astype(np.uint8)


def scene_arrays(width: int = 64, height: int = 48,
                 boxes: Sequence[Box] = DEFAULT_BOXES) -> tuple[np.ndarray, np.ndarray]:
    """The default valid scene as an organized "image" seen straight from above.

    Returns xyz float32 (height, width, 3) and rgb uint8 (height, width, 3). Row r maps to
    x (TABLE_X[0] at row 0 ... TABLE_X[1] at the last row), column c to y (TABLE_Y), both
    at pixel centres, so every point lies inside the table's footprint; z is TABLE_Z on the
    table and TABLE_Z + box.height on top of a box.
    """
    xs = TABLE_X[0] + (np.arange(height) + 0.5) / height * (TABLE_X[1] - TABLE_X[0])
    ys = TABLE_Y[0] + (np.arange(width) + 0.5) / width * (TABLE_Y[1] - TABLE_Y[0])
    gx, gy = np.meshgrid(xs, ys, indexing="ij")
    z = np.full_like(gx, TABLE_Z)
    rgb = np.empty((height, width, 3), dtype=np.uint8)
    rgb[:] = TABLE_RGB
    for b in boxes:
        inside = ((np.abs(gx - b.center_xy[0]) <= b.size_xy[0] / 2)
                  & (np.abs(gy - b.center_xy[1]) <= b.size_xy[1] / 2))
        z[inside] = TABLE_Z + b.height
        rgb[inside] = b.rgb
    xyz = np.stack([gx, gy, z], axis=-1).astype(np.float32)
    return xyz, rgb


def to_time(t: float | Time | None) -> Time:
    if isinstance(t, Time):
        return t
    if t is None:
        t = time.time()
    sec = int(math.floor(t))
    return Time(sec=sec, nanosec=min(int(round((t - sec) * 1e9)), 999_999_999))


def make_cloud(xyz: np.ndarray | None = None, rgb: np.ndarray | None = None, *,
               organized: bool = True, width: int = 64, height: int = 48,
               frame_id: str = BASE_FRAME, stamp: float | Time | None = None,
               defect: str | None = None, drop_field: str = "z",
               wrong_frame_id: str = "camera_link") -> PointCloud2:
    """Build a sensor_msgs/PointCloud2 (x, y, z float32 + packed rgb float32, 16-byte points).

    xyz/rgb: (H, W, 3) for organized clouds or (N, 3); default: scene_arrays(width, height).
    organized=False flattens to height=1 and drops non-finite points.
    defect (one of DEFECTS) produces a bad cloud, each breaking one rule only:
      wrong_point_step: point_step=12 although the rgb field sits at offset 12..16
                        (row_step and data stay those of 16-byte points)
      missing_field:    the `drop_field` field (default z) is absent; points are 12 bytes
      nan:              every x, y, z is NaN (rgb kept), is_dense=False
      wrong_frame:      header.frame_id = wrong_frame_id (default camera_link)
      truncated:        data is half a row + 3 bytes shorter than row_step * height
    """
    if defect is not None and defect not in DEFECTS:
        raise ValueError(f"unknown defect {defect!r}; one of {DEFECTS}")
    if xyz is None:
        xyz, scene_rgb = scene_arrays(width, height)
        rgb = scene_rgb if rgb is None else rgb
    xyz = np.asarray(xyz, dtype=np.float32)
    if rgb is None:
        rgb = np.full(xyz.shape[:-1] + (3,), 255, dtype=np.uint8)
    rgb = np.asarray(rgb, dtype=np.uint8)
    if xyz.shape[:-1] != rgb.shape[:-1] or xyz.shape[-1] != 3 or rgb.shape[-1] != 3:
        raise ValueError(f"xyz {xyz.shape} and rgb {rgb.shape} do not match")

    if defect == "nan":
        xyz = np.full_like(xyz, np.nan)
    if organized and xyz.ndim == 3:
        h, w = xyz.shape[:2]
    else:
        xyz = xyz.reshape(-1, 3)
        rgb = rgb.reshape(-1, 3)
        if organized:
            raise ValueError("organized=True needs (H, W, 3) arrays")
        if defect != "nan":
            keep = np.isfinite(xyz).all(axis=1)
            xyz, rgb = xyz[keep], rgb[keep]
        h, w = 1, xyz.shape[0]

    names = ["x", "y", "z", "rgb"]
    if defect == "missing_field":
        if drop_field not in names:
            raise ValueError(f"drop_field must be one of {names}")
        names.remove(drop_field)
    columns = {"x": xyz[..., 0], "y": xyz[..., 1], "z": xyz[..., 2], "rgb": pack_rgb(rgb)}
    packed = np.stack([columns[n].astype(np.float32) for n in names], axis=-1)
    data = np.ascontiguousarray(packed, dtype="<f4").tobytes()
    point_step = 4 * len(names)
    fields = [PointField(name=n, offset=4 * i, datatype=PointField.FLOAT32, count=1)
              for i, n in enumerate(names)]

    msg = PointCloud2()
    msg.header = Header(stamp=to_time(stamp),
                        frame_id=wrong_frame_id if defect == "wrong_frame" else frame_id)
    msg.height, msg.width = h, w
    msg.fields = fields
    msg.is_bigendian = False
    msg.point_step = point_step
    msg.row_step = point_step * w
    msg.is_dense = bool(np.isfinite(xyz).all())
    if defect == "wrong_point_step":
        msg.point_step = 12
    if defect == "truncated":
        cut = msg.row_step // 2 + 3
        data = data[: max(0, len(data) - cut)]
    msg.data = data
    return msg


def read_cloud(msg: PointCloud2) -> tuple[np.ndarray, np.ndarray | None]:
    """Decode x, y, z (and rgb when present) of a little-endian float32 cloud with numpy.

    Returns xyz float32 (height, width, 3) and rgb uint8 (height, width, 3) or None.
    Raises ValueError for the inconsistencies make_cloud's defects produce.
    """
    if msg.is_bigendian:
        raise ValueError("big-endian clouds not supported")
    fields = {f.name: f for f in msg.fields}
    for n in ("x", "y", "z"):
        if n not in fields:
            raise ValueError(f"field {n!r} missing")
    for f in msg.fields:
        if f.datatype != PointField.FLOAT32 or f.count != 1:
            raise ValueError(f"field {f.name!r}: only FLOAT32 count 1 supported")
        if f.offset + 4 > msg.point_step:
            raise ValueError(f"field {f.name!r} at {f.offset}..{f.offset + 4} exceeds point_step {msg.point_step}")
    if msg.row_step < msg.width * msg.point_step:
        raise ValueError(f"row_step {msg.row_step} < width*point_step {msg.width * msg.point_step}")
    if len(msg.data) != msg.row_step * msg.height:
        raise ValueError(f"data has {len(msg.data)} bytes, expected row_step*height = {msg.row_step * msg.height}")
    buf = np.frombuffer(bytes(msg.data), dtype=np.uint8).reshape(msg.height, msg.row_step)
    rows = buf[:, : msg.width * msg.point_step].reshape(msg.height, msg.width, msg.point_step)

    def column(name):
        off = fields[name].offset
        return np.ascontiguousarray(rows[:, :, off:off + 4]).view("<f4")[..., 0]

    xyz = np.stack([column("x"), column("y"), column("z")], axis=-1)
    rgb = unpack_rgb(column("rgb")) if "rgb" in fields else None
    return xyz, rgb


# --------------------------------------------------------------------------- messages

def make_joint_state(positions: Sequence[float] = HOME_POSITIONS, *, gripper: float | None = None,
                     velocities: Sequence[float] | None = None, stamp: float | Time | None = None,
                     names: Sequence[str] = UR_JOINTS) -> JointState:
    """sensor_msgs/JointState of the UR joints (+ finger_joint when gripper is not None).

    Zero velocities (the default) mean "at rest"; efforts are zeros.
    """
    names = list(names)
    pos = [float(p) for p in positions]
    if len(pos) != len(names):
        raise ValueError(f"{len(pos)} positions for {len(names)} joints")
    if gripper is not None:
        names.append(GRIPPER_JOINT)
        pos.append(float(gripper))
    vel = [0.0] * len(names) if velocities is None else [float(v) for v in velocities]
    if len(vel) != len(names):
        raise ValueError(f"{len(vel)} velocities for {len(names)} joints")
    msg = JointState()
    msg.header = Header(stamp=to_time(stamp), frame_id="")
    msg.name, msg.position, msg.velocity, msg.effort = names, pos, vel, [0.0] * len(names)
    return msg


def format_action(a: KeyframeAction) -> str:
    """One line describing a KeyframeAction (the CLI's output format)."""
    p, q = a.pose.position, a.pose.orientation
    return (f"action seq={a.sequence} episode={a.episode_id} keyframe={a.keyframe_index} "
            f"frame={a.header.frame_id} stamp={a.header.stamp.sec}.{a.header.stamp.nanosec:09d} "
            f"pos=({p.x:.4f},{p.y:.4f},{p.z:.4f}) quat_xyzw=({q.x:.4f},{q.y:.4f},{q.z:.4f},{q.w:.4f}) "
            f"gripper_open={int(a.gripper_open)} collision_avoidance={int(a.collision_avoidance)} "
            f"confidence={a.confidence:.3f} untrained={int(a.untrained)} instruction={a.instruction!r}")


def format_status(s: PolicyStatus) -> str:
    return (f"status state={s.state_name or s.state} reason={s.reason!r} episode={s.episode_id} "
            f"keyframes={s.keyframes_in_episode} last_seq={s.last_action_sequence} "
            f"ages(cloud={s.cloud_age_s:.2f},joints={s.joint_state_age_s:.2f},"
            f"instr={s.instruction_age_s:.2f}) at_rest={int(s.robot_at_rest)} "
            f"latency_ms(total={s.latency_total_ms:.1f},decode={s.latency_decode_ms:.1f},"
            f"encode={s.latency_encode_ms:.1f},sample={s.latency_sample_ms:.1f},"
            f"safety={s.latency_safety_ms:.1f}) policy={s.policy!r} untrained={int(s.untrained)}")


# --------------------------------------------------------------------------- nodes

class Publishers:
    """The node's inputs: cloud, instruction, joint states, trigger (QoS as in the module doc)."""

    def __init__(self, node: Node):
        self.node = node
        self.cloud = node.create_publisher(PointCloud2, TOPIC_POINTS, SENSOR_QOS)
        self.instruction = node.create_publisher(String, TOPIC_INSTRUCTION, RELIABLE_QOS)
        self.joint_states = node.create_publisher(JointState, TOPIC_JOINT_STATES, RELIABLE_QOS)
        self.trigger_pub = node.create_publisher(Empty, TOPIC_TRIGGER, RELIABLE_QOS)
        self._lock = threading.Lock()
        self._joints = dict(positions=tuple(HOME_POSITIONS), gripper=None, velocities=None)
        self._timers = []

    def now(self) -> Time:
        return self.node.get_clock().now().to_msg()

    def publish_cloud(self, msg: PointCloud2 | None = None, **make_cloud_kwargs) -> PointCloud2:
        """Publish msg (default: make_cloud(**kwargs) stamped now) on /points."""
        if msg is None:
            make_cloud_kwargs.setdefault("stamp", self.now())
            msg = make_cloud(**make_cloud_kwargs)
        self.cloud.publish(msg)
        return msg

    def publish_instruction(self, text: str) -> None:
        self.instruction.publish(String(data=text))

    def set_joints(self, positions: Sequence[float] | None = None, *, gripper: float | None = None,
                   velocities: Sequence[float] | None = None) -> None:
        """Change what the joint-state stream (start_joint_states) publishes from now on."""
        with self._lock:
            if positions is not None:
                self._joints["positions"] = tuple(positions)
            self._joints["gripper"] = gripper
            self._joints["velocities"] = None if velocities is None else tuple(velocities)

    def publish_joint_state(self, positions: Sequence[float] | None = None, *,
                            gripper: float | None = None,
                            velocities: Sequence[float] | None = None) -> JointState:
        """Publish one JointState stamped now: the given values, or (positions=None) the
        current set_joints() values."""
        if positions is None:
            with self._lock:
                positions, gripper, velocities = (self._joints["positions"], self._joints["gripper"],
                                                  self._joints["velocities"])
        msg = make_joint_state(positions, gripper=gripper, velocities=velocities, stamp=self.now())
        self.joint_states.publish(msg)
        return msg

    def trigger(self) -> None:
        self.trigger_pub.publish(Empty())

    def start_joint_states(self, rate_hz: float = 50.0) -> None:
        """Publish set_joints() values at rate_hz (needs a spinning executor: HarnessNode)."""
        self._timers.append(self.node.create_timer(1.0 / rate_hz, lambda: self.publish_joint_state()))

    def start_clouds(self, rate_hz: float = 2.0,
                     factory: Callable[[], PointCloud2] | None = None) -> None:
        """Publish factory() (default: the valid scene, stamped now) at rate_hz."""
        self._timers.append(self.node.create_timer(
            1.0 / rate_hz, lambda: self.publish_cloud(factory() if factory else None)))


class Recorder:
    """Records the node's outputs; thread-safe; wait_* helpers block until a match or timeout."""

    def __init__(self, node: Node):
        self.node = node
        self._cond = threading.Condition()
        self._msgs: dict[str, list] = {"action": [], "status": [], "target_pose": [], "markers": []}
        self.on_action: Callable[[KeyframeAction], None] | None = None
        self.on_status: Callable[[PolicyStatus], None] | None = None
        self._subs = [
            node.create_subscription(KeyframeAction, TOPIC_ACTION, self._cb("action"), RELIABLE_QOS),
            node.create_subscription(PolicyStatus, TOPIC_STATUS, self._cb("status"), RELIABLE_QOS),
            node.create_subscription(PoseStamped, TOPIC_TARGET_POSE, self._cb("target_pose"),
                                     BEST_EFFORT_QOS),
            node.create_subscription(MarkerArray, TOPIC_MARKERS, self._cb("markers"), BEST_EFFORT_QOS),
        ]

    def _cb(self, kind):
        def cb(msg):
            with self._cond:
                self._msgs[kind].append(msg)
                self._cond.notify_all()
            hook = {"action": self.on_action, "status": self.on_status}.get(kind)
            if hook is not None:
                hook(msg)
        return cb

    def messages(self, kind: str) -> list:
        """Copy of what was received on one output: action, status, target_pose or markers."""
        with self._cond:
            return list(self._msgs[kind])

    @property
    def actions(self) -> list[KeyframeAction]:
        return self.messages("action")

    @property
    def statuses(self) -> list[PolicyStatus]:
        return self.messages("status")

    @property
    def target_poses(self) -> list[PoseStamped]:
        return self.messages("target_pose")

    @property
    def markers(self) -> list[MarkerArray]:
        return self.messages("markers")

    def clear(self) -> None:
        with self._cond:
            for v in self._msgs.values():
                v.clear()

    def wait_for(self, predicate: Callable[["Recorder"], bool], timeout: float = 10.0) -> bool:
        """Wait until predicate(self) is true (re-checked on every message); False on timeout."""
        deadline = time.monotonic() + timeout
        with self._cond:
            while True:
                if predicate(self):
                    return True
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self._cond.wait(min(left, 0.1))

    def wait_for_message(self, kind: str, match: Callable | None = None, timeout: float = 10.0,
                         start: int = 0):
        """First message of `kind` with index >= start satisfying match (default: any).

        Raises TimeoutError (listing what did arrive) when none comes within timeout.
        """
        found = []

        def pred(_):
            msgs = self._msgs[kind]
            for m in msgs[start:]:
                if match is None or match(m):
                    found.append(m)
                    return True
            return False

        if not self.wait_for(pred, timeout):
            got = self._msgs[kind]
            raise TimeoutError(f"no matching {kind} message within {timeout}s "
                               f"({len(got)} {kind} messages received)")
        return found[0]

    def wait_for_action(self, match: Callable[[KeyframeAction], bool] | None = None,
                        timeout: float = 10.0, start: int = 0) -> KeyframeAction:
        return self.wait_for_message("action", match, timeout, start)

    def wait_for_status(self, match: Callable[[PolicyStatus], bool] | None = None,
                        timeout: float = 10.0, start: int = 0) -> PolicyStatus:
        return self.wait_for_message("status", match, timeout, start)

    def wait_for_count(self, kind: str, n: int, timeout: float = 10.0) -> list:
        """Wait for at least n messages of kind; returns them; raises TimeoutError."""
        if not self.wait_for(lambda r: len(r._msgs[kind]) >= n, timeout):
            raise TimeoutError(f"{len(self._msgs[kind])}/{n} {kind} messages within {timeout}s")
        return self.messages(kind)


class HarnessNode:
    """An rclpy node spinning in a background thread, with Publishers and (lazily) a Recorder.

        with HarnessNode(context=ctx) as h:
            h.pubs.publish_instruction("pick up the red block")
            action = h.recorder.wait_for_action(timeout=20)
    """

    _names = itertools.count()

    def __init__(self, name: str | None = None, *, context: Context | None = None,
                 record: bool = True, publish: bool = True):
        self.context = context
        name = name or f"pdfactor_harness_{os.getpid()}_{next(self._names)}"
        self.node = rclpy.create_node(name, context=context)
        self.pubs = Publishers(self.node) if publish else None
        self.recorder = Recorder(self.node) if record else None
        self._executor = SingleThreadedExecutor(context=context)
        self._executor.add_node(self.node)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._spin, name=f"spin-{name}", daemon=True)
        self._thread.start()

    def _spin(self):
        ctx = self.context or rclpy.get_default_context()
        while not self._stop.is_set() and ctx.ok():
            try:
                self._executor.spin_once(timeout_sec=0.05)
            except Exception:  # context shut down under us
                if self._stop.is_set() or not ctx.ok():
                    break
                raise

    def wait_for_subscribers(self, publisher, n: int = 1, timeout: float = 10.0) -> bool:
        """Wait until `publisher` is matched with at least n subscriptions (discovery done)."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if publisher.get_subscription_count() >= n:
                return True
            time.sleep(0.02)
        return False

    def close(self):
        self._stop.set()
        self._thread.join(timeout=2.0)
        self._executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


# --------------------------------------------------------------------------- domains

def domain_in_use(domain_id: int) -> bool:
    """True when some DDS participant (FastDDS or RustDDS) of this machine uses domain_id.

    Every participant binds the domain's discovery multicast port 7400 + 250*d with
    SO_REUSEADDR; a bind without it fails while any such socket exists.
    """
    port = 7400 + 250 * domain_id
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        s.bind(("0.0.0.0", port))
        return False
    except OSError:
        return True
    finally:
        s.close()


def free_domain_id(candidates: Iterable[int] | None = None) -> int:
    """A domain id in 1..232 (random order by default) that no participant uses right now."""
    if candidates is None:
        import random
        candidates = random.sample(range(1, 233), 232)
    for d in candidates:
        if not domain_in_use(d):
            return d
    raise RuntimeError("no free ROS domain id")


# --------------------------------------------------------------------------- CLI

def _cloud_factory(args, node: Node):
    def make():
        return make_cloud(organized=not args.unorganized, width=args.width, height=args.height,
                          defect=args.defect, stamp=node.get_clock().now().to_msg())
    return make


def cmd_mock(args) -> int:
    h = HarnessNode("pdfactor_mock")
    pubs, rec = h.pubs, h.recorder
    done = threading.Event()
    count = [0]

    def on_action(a):
        count[0] += 1
        print(format_action(a), flush=True)
        if args.count and count[0] >= args.count:
            done.set()

    rec.on_action = on_action
    if args.status:
        rec.on_status = lambda s: print(format_status(s), flush=True)
    pubs.set_joints(args.joints, gripper=args.gripper)
    pubs.start_joint_states(args.joint_rate)
    pubs.start_clouds(args.cloud_rate, _cloud_factory(args, h.node))
    print(f"mock: domain {os.environ.get('ROS_DOMAIN_ID', '0')}: publishing {TOPIC_POINTS} "
          f"({args.width}x{args.height}{' unorganized' if args.unorganized else ''}"
          f"{', defect ' + args.defect if args.defect else ''}) at {args.cloud_rate} Hz, "
          f"{TOPIC_JOINT_STATES} at {args.joint_rate} Hz, instruction {args.instruction!r}; "
          f"waiting for {args.count or 'unlimited'} actions", file=sys.stderr, flush=True)

    # The instruction is volatile: (re)send it whenever a new subscriber shows up, and
    # optionally every --instruction-every seconds.
    seen_subs, last_instr, last_trigger = -1, 0.0, time.monotonic()
    deadline = time.monotonic() + args.timeout if args.timeout else None
    try:
        while not done.is_set():
            now = time.monotonic()
            subs = pubs.instruction.get_subscription_count()
            if subs > seen_subs or (args.instruction_every and now - last_instr >= args.instruction_every):
                if subs > seen_subs and seen_subs >= 0:
                    time.sleep(0.3)  # let the new subscriber finish matching our writer
                pubs.publish_instruction(args.instruction)
                seen_subs, last_instr = max(subs, seen_subs), now
            if subs < seen_subs:
                seen_subs = subs
            if args.trigger_every and now - last_trigger >= args.trigger_every:
                pubs.trigger()
                last_trigger = now
            if deadline is not None and now > deadline:
                print(f"mock: timeout after {args.timeout}s with {count[0]}/{args.count} actions",
                      file=sys.stderr, flush=True)
                return 1
            done.wait(0.1)
        return 0
    finally:
        h.close()


def cmd_record(args) -> int:
    h = HarnessNode("pdfactor_record", publish=False)
    rec = h.recorder
    done = threading.Event()
    n = [0]

    def on_action(a):
        n[0] += 1
        print(format_action(a), flush=True)
        if args.count and n[0] >= args.count:
            done.set()

    rec.on_action = on_action
    rec.on_status = lambda s: print(format_status(s), flush=True)
    try:
        ok = done.wait(args.timeout) if args.timeout else done.wait()
        return 0 if ok or not args.count else 1
    finally:
        h.close()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter,
                                 epilog="Run with scripts/env.sh sourced (ROS_DISTRO, RMW, FastDDS profile).")
    ap.add_argument("--domain", type=int, help="ROS_DOMAIN_ID (default: $ROS_DOMAIN_ID or 0)")
    sub = ap.add_subparsers(dest="cmd", required=True)

    m = sub.add_parser("mock", help="publish a valid scene, instruction and joint states; print actions")
    m.add_argument("--count", type=int, default=0, help="exit 0 after N actions (0: run forever)")
    m.add_argument("--timeout", type=float, default=0.0, help="exit 1 after S seconds without N actions")
    m.add_argument("--instruction", default="pick up the red block")
    m.add_argument("--instruction-every", type=float, default=0.0,
                   help="re-send the instruction every S seconds (default: on new subscribers only)")
    m.add_argument("--cloud-rate", type=float, default=2.0, help="Hz")
    m.add_argument("--joint-rate", type=float, default=30.0, help="Hz")
    m.add_argument("--width", type=int, default=64)
    m.add_argument("--height", type=int, default=48)
    m.add_argument("--unorganized", action="store_true")
    m.add_argument("--defect", choices=DEFECTS, help="publish this bad cloud instead")
    m.add_argument("--joints", type=float, nargs=6, default=list(HOME_POSITIONS), metavar="RAD")
    m.add_argument("--gripper", type=float, default=None, help="also publish finger_joint at this value")
    m.add_argument("--trigger-every", type=float, default=0.0, help="publish /pdfactor/trigger every S s")
    m.add_argument("--status", action="store_true", help="print statuses too")
    m.set_defaults(func=cmd_mock)

    r = sub.add_parser("record", help="print actions and statuses")
    r.add_argument("--count", type=int, default=0, help="exit 0 after N actions (0: forever)")
    r.add_argument("--timeout", type=float, default=0.0, help="exit 1 after S seconds without N actions")
    r.set_defaults(func=cmd_record)

    f = sub.add_parser("free-domain", help="print a ROS domain id (1..232) nobody on this machine uses")
    f.set_defaults(func=None)

    args = ap.parse_args(argv)
    if args.cmd == "free-domain":
        print(free_domain_id())
        return 0
    if args.domain is not None:
        os.environ["ROS_DOMAIN_ID"] = str(args.domain)
    # Plain KeyboardInterrupt on Ctrl-C (rclpy's own handler would shut the context down
    # under the running loop).
    rclpy.init(domain_id=args.domain,
               signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
    try:
        return args.func(args)
    except KeyboardInterrupt:
        return 130
    finally:
        rclpy.try_shutdown()


if __name__ == "__main__":
    sys.exit(main())
