"""Frames and kinematics: the one place on the Python side that owns them.

Frames (all right-handed, metres, REP-103):
  * ``base_link`` — the UR's base_link as in ur_description: origin at the centre of the robot's
    mounting face (the table top), z up along the shoulder_pan axis. At q = 0 the arm
    stretches along +x. The MuJoCo world frame of the simulation *is* base_link.
  * ``base`` — the UR controller's base frame = base_link rotated 180 deg about z. The DH chain
    starts there: ``T_base_link_tool0 = Rz(pi) * DH(q)``.
  * ``tool0`` — the flange (DH frame 6): z out of the flange.
  * ``tcp`` — tool0 translated by TCP_OFFSET_Z along tool0's z: the midpoint between the
    2F-85's finger pads when they hold a 4 cm object. The fingers close along tool0's x axis.
So ``tcp_in_base_link = Rz(pi) * DH(q) * Tz(TCP_OFFSET_Z)``.

Quaternions at the ROS boundary are (x, y, z, w).
"""
from __future__ import annotations

import numpy as np

ARM_JOINTS = (
    "shoulder_pan_joint",
    "shoulder_lift_joint",
    "elbow_joint",
    "wrist_1_joint",
    "wrist_2_joint",
    "wrist_3_joint",
)
GRIPPER_JOINT = "finger_joint"  # Robotiq driver convention: 0 = open .. 0.8 = closed
GRIPPER_OPEN = 0.0
GRIPPER_CLOSED = 0.8

# UR5e DH parameters.
DH_D = (0.1625, 0.0, 0.0, 0.1333, 0.0997, 0.0996)
DH_A = (0.0, -0.425, -0.3922, 0.0, 0.0, 0.0)
DH_ALPHA = (np.pi / 2, 0.0, 0.0, np.pi / 2, -np.pi / 2, 0.0)

# Flange (tool0) -> TCP along tool0 z (measured in MuJoCo: pad-centre midpoint is 0.1416 m fully
# open, 0.1524 m closed on a 4 cm block, 0.1547 m fully closed).
TCP_OFFSET_Z = 0.152

HOME_Q = np.array([0.0, -1.5708, 1.5708, -1.5708, -1.5708, 0.0])

RZ_PI = np.diag([-1.0, -1.0, 1.0, 1.0])


def dh_fk(q) -> np.ndarray:
    """4x4 pose of tool0 in the controller's ``base`` frame (standard DH)."""
    T = np.eye(4)
    for i in range(6):
        c, s = np.cos(q[i]), np.sin(q[i])
        ca, sa = np.cos(DH_ALPHA[i]), np.sin(DH_ALPHA[i])
        T = T @ np.array(
            [[c, -s * ca, s * sa, DH_A[i] * c], [s, c * ca, -c * sa, DH_A[i] * s], [0, sa, ca, DH_D[i]], [0, 0, 0, 1]]
        )
    return T


def tool0_in_base_link(q) -> np.ndarray:
    return RZ_PI @ dh_fk(q)


def tcp_in_base_link(q) -> np.ndarray:
    T = tool0_in_base_link(q)
    off = np.eye(4)
    off[2, 3] = TCP_OFFSET_Z
    return T @ off


# ---------------------------------------------------------------- rotations

def quat_xyzw_from_matrix(R) -> np.ndarray:
    R = np.asarray(R, dtype=np.float64)
    tr = np.trace(R)
    if tr > 0:
        s = np.sqrt(tr + 1.0) * 2
        w, x, y, z = 0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s
    elif R[0, 0] > R[1, 1] and R[0, 0] > R[2, 2]:
        s = np.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2]) * 2
        w, x, y, z = (R[2, 1] - R[1, 2]) / s, 0.25 * s, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s
    elif R[1, 1] > R[2, 2]:
        s = np.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2]) * 2
        w, x, y, z = (R[0, 2] - R[2, 0]) / s, (R[0, 1] + R[1, 0]) / s, 0.25 * s, (R[1, 2] + R[2, 1]) / s
    else:
        s = np.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1]) * 2
        w, x, y, z = (R[1, 0] - R[0, 1]) / s, (R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, 0.25 * s
    q = np.array([x, y, z, w])
    q /= np.linalg.norm(q)
    return -q if q[3] < 0 else q


def matrix_from_quat_xyzw(q) -> np.ndarray:
    x, y, z, w = np.asarray(q, dtype=np.float64) / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def rotation_error(R_target, R) -> np.ndarray:
    """Axis-angle vector (world frame) rotating R onto R_target."""
    E = R_target @ R.T
    cos = np.clip((np.trace(E) - 1) / 2, -1.0, 1.0)
    ang = np.arccos(cos)
    v = np.array([E[2, 1] - E[1, 2], E[0, 2] - E[2, 0], E[1, 0] - E[0, 1]])
    if ang < 1e-9:
        return 0.5 * v
    if np.pi - ang < 1e-6:
        # 180 deg: axis from the symmetric part.
        A = (E + np.eye(3)) / 2
        axis = A[:, np.argmax(np.diag(A))]
        return ang * axis / np.linalg.norm(axis)
    return ang / (2 * np.sin(ang)) * v


def rotation_angle(R_a, R_b) -> float:
    return float(np.linalg.norm(rotation_error(R_a, R_b)))


def top_down(yaw: float) -> np.ndarray:
    """TCP orientation pointing straight down, fingers closing along (cos yaw, sin yaw, 0)."""
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, s, 0.0], [s, -c, 0.0], [0.0, 0.0, -1.0]])


def yaw_of_top_down(R) -> float:
    """Yaw of the tool x axis projected onto the table plane."""
    return float(np.arctan2(R[1, 0], R[0, 0]))


def wrap_angle(a: float) -> float:
    return float((a + np.pi) % (2 * np.pi) - np.pi)


def closest_symmetric_yaw(yaw: float, reference: float, period: float) -> float:
    """The yaw + k*period closest to reference."""
    k = np.round((reference - yaw) / period)
    return float(yaw + k * period)
