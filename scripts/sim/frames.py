"""Camera frames as a real RGB-D driver and a hand-eye calibration give them, and /tf_static.

Each simulated camera ``<name>`` (front, left) has two frames:

  ``<name>_camera_link``                 REP-103 body frame: x forward along the view axis, y left,
                                         z up. Its pose in base_link is the hand-eye calibration.
  ``<name>_camera_color_optical_frame``  child of ``<name>_camera_link``, same origin, the fixed
                                         optical rotation x_opt = -y_link, y_opt = -z_link,
                                         z_opt = x_link (z forward, x right, y down), as the
                                         RealSense and Azure Kinect drivers publish it.

A ``Transform`` is the pose of ``child`` in ``parent``: ``p_parent = rotation @ p_child +
translation_m``. ``camera_transforms`` gives base_link→camera_link and camera_link→optical for
each camera, with the base_link→camera_link one perturbed by a ``CalibrationError`` (an exact
translation and rotation error in seeded random directions, per camera); the simulated points
stay in the true optical frame. ``tf_message`` packs them into one tf2_msgs/TFMessage, as a
tf2_ros StaticTransformBroadcaster sends all its transforms together on /tf_static.
"""
from __future__ import annotations

import math
import zlib
from dataclasses import dataclass

import numpy as np

from .kinematics import quat_xyzw_from_matrix

BASE_FRAME = "base_link"
CAMERA_FRAMES = ("base_link", "optical")  # what CameraNode / SimCell's camera_frame accepts

# Columns: the optical frame's x, y, z axes expressed in camera_link.
LINK_FROM_OPTICAL = np.array([[0.0, 0.0, 1.0],
                              [-1.0, 0.0, 0.0],
                              [0.0, -1.0, 0.0]])


def camera_link_frame(name: str) -> str:
    return f"{name}_camera_link"


def optical_frame(name: str) -> str:
    return f"{name}_camera_color_optical_frame"


def check_camera_frame(camera_frame: str) -> str:
    if camera_frame not in CAMERA_FRAMES:
        raise ValueError(f"camera_frame {camera_frame!r}: expected one of {', '.join(CAMERA_FRAMES)}")
    return camera_frame


def check_camera_options(camera_frame: str, calibration: CalibrationError) -> None:
    """ValueError unless the camera frame is known and a calibration error comes with the
    optical frame (only that mode publishes camera transforms for the error to be in)."""
    check_camera_frame(camera_frame)
    if camera_frame == "base_link" and not calibration.is_zero:
        raise ValueError("a calibration error needs camera_frame 'optical': in base_link the clouds are already "
                         "calibrated and no camera transform is published")


@dataclass(frozen=True)
class Transform:
    """Pose of frame ``child`` in frame ``parent`` (metres, rotation matrix)."""

    parent: str
    child: str
    translation_m: np.ndarray
    rotation: np.ndarray

    def quat_xyzw(self) -> np.ndarray:
        return quat_xyzw_from_matrix(self.rotation)


def rotation_about(axis, angle_rad: float) -> np.ndarray:
    """Rotation matrix of ``angle_rad`` about the unit vector ``axis`` (Rodrigues)."""
    k = np.asarray(axis, dtype=np.float64)
    k = k / np.linalg.norm(k)
    K = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + math.sin(angle_rad) * K + (1.0 - math.cos(angle_rad)) * (K @ K)


@dataclass(frozen=True)
class CalibrationError:
    """Hand-eye calibration error: the published base_link→camera_link transform is off from the
    true one by exactly ``error_m`` metres (a seeded random direction in base_link) and
    ``error_deg`` degrees (about a seeded random axis in base_link), drawn per camera from
    ``seed`` and the camera's name."""

    error_m: float = 0.0
    error_deg: float = 0.0
    seed: int = 0

    def __post_init__(self):
        for name, v in (("error_m", self.error_m), ("error_deg", self.error_deg)):
            if not math.isfinite(v) or v < 0:
                raise ValueError(f"calibration {name} must be finite and >= 0, got {v}")
        if self.error_deg > 180.0:
            raise ValueError(f"calibration error_deg must be <= 180, got {self.error_deg}")

    @property
    def is_zero(self) -> bool:
        return self.error_m == 0.0 and self.error_deg == 0.0

    def draw(self, camera_name: str) -> tuple[np.ndarray, np.ndarray]:
        """(unit translation direction, unit rotation axis), both in base_link, for one camera."""
        rng = np.random.default_rng([int(self.seed) & 0xFFFFFFFF, zlib.crc32(camera_name.encode())])
        direction = rng.normal(size=3)
        axis = rng.normal(size=3)
        return direction / np.linalg.norm(direction), axis / np.linalg.norm(axis)

    def apply(self, camera_name: str, translation_m, rotation) -> tuple[np.ndarray, np.ndarray]:
        """The published (translation, rotation) of a true base_link→camera_link pose."""
        direction, axis = self.draw(camera_name)
        R_error = rotation_about(axis, math.radians(self.error_deg))
        return np.asarray(translation_m) + self.error_m * direction, R_error @ np.asarray(rotation)

    def describe(self, camera_name: str) -> str:
        direction, axis = self.draw(camera_name)
        f = lambda v: "(" + ", ".join(f"{x:+.3f}" for x in v) + ")"  # noqa: E731
        return (f"{camera_link_frame(camera_name)}: calibration error {self.error_m:.4f} m along {f(direction)}, "
                f"{self.error_deg:.3f} deg about {f(axis)} (base_link, seed {self.seed})")


def true_base_from_camera_link(world, cam) -> tuple[np.ndarray, np.ndarray]:
    """(translation m, rotation) of the camera's true camera_link in base_link (its optical
    frame's pose from the simulator, rotated back by the fixed optical rotation)."""
    pos, R_base_from_optical = world.camera_pose_cv(cam)
    return np.asarray(pos, dtype=np.float64), R_base_from_optical @ LINK_FROM_OPTICAL.T


def camera_transforms(world, cameras, calibration: CalibrationError | None = None) -> list[Transform]:
    """base_link→``<name>_camera_link`` (with the calibration error) and
    ``<name>_camera_link``→``<name>_camera_color_optical_frame`` for each camera, in order."""
    calibration = calibration or CalibrationError()
    out = []
    for cam in cameras:
        t, R = true_base_from_camera_link(world, cam)
        t, R = calibration.apply(cam.name, t, R)
        out.append(Transform(BASE_FRAME, camera_link_frame(cam.name), t, R))
        out.append(Transform(camera_link_frame(cam.name), optical_frame(cam.name), np.zeros(3), LINK_FROM_OPTICAL))
    return out


def tf_message(transforms, stamp_ns: int):
    """tf2_msgs/TFMessage (rclpy) holding every transform, all stamped ``stamp_ns``."""
    from geometry_msgs.msg import TransformStamped
    from tf2_msgs.msg import TFMessage

    from .rostime import to_msg_time

    msg = TFMessage()
    for tr in transforms:
        ts = TransformStamped()
        ts.header.stamp = to_msg_time(stamp_ns)
        ts.header.frame_id = tr.parent
        ts.child_frame_id = tr.child
        ts.transform.translation.x, ts.transform.translation.y, ts.transform.translation.z = (
            float(v) for v in tr.translation_m)
        q = tr.quat_xyzw()
        r = ts.transform.rotation
        r.x, r.y, r.z, r.w = (float(v) for v in q)
        msg.transforms.append(ts)
    return msg
