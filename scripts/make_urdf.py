"""Writes the robot descriptions in urdf/ (run from the repository root; no dependencies):

    python3 scripts/make_urdf.py            # writes urdf/ur5.urdf and urdf/ur5e_2f85.urdf

The arm follows ur_description's URDF layout for the default kinematics (BSD-3, see
urdf/PROVENANCE.md): base_link -> base_link_inertia (Rz(pi)) -> shoulder_pan_joint (z = d1)
-> shoulder_lift_joint (Rx(pi/2)) -> elbow_joint (x = a2) -> wrist_1_joint (x = a3, z = d4)
-> wrist_2_joint (y = -d5, Rx(pi/2)) -> wrist_3_joint (y = d6, rpy (pi/2, pi, pi)) -> flange
-> tool0, plus `base` (Rz(pi), the controller frame). The numbers are the UR DH parameters of
src/core/kinematics/ur.rs (ur_description's default_kinematics.yaml converts them to exactly these
joint origins, up to ~1e-11 m of rounding). Collision geometry: cylinders around the link
tubes and joint housings (no meshes). The sim description adds the Robotiq 2F-85 (fully open)
as boxes - the same boxes as `GripperModel::robotiq_2f85` - and the `tcp` frame 0.152 m out of
tool0 between the finger pads.
"""
from __future__ import annotations

import math
from pathlib import Path

PI = math.pi
HALF = PI / 2

# d1, a2, a3, d4, d5, d6 and the upper-arm / forearm tube offsets along the joint axes
# (ur_description's visual origins: 0.13585 / 0.0165 on the UR5, 0.138 / 0.007 on the UR5e).
ARMS = {
    "ur5": dict(d1=0.089159, a2=-0.425, a3=-0.39225, d4=0.10915, d5=0.09465, d6=0.0823, up=0.13585, fore=0.0165),
    "ur5e": dict(d1=0.1625, a2=-0.425, a3=-0.3922, d4=0.1333, d5=0.0997, d6=0.0996, up=0.138, fore=0.007),
}

# 2F-85 boxes in the TCP frame (lo, hi), as GripperModel::robotiq_2f85 in src/core/safety/collision.rs.
GRIPPER_BOXES = {
    "palm": ((-0.0425, -0.0375, -0.152), (0.0425, 0.0375, -0.051)),
    "linkage": ((-0.0745, -0.0195, -0.097), (0.0745, 0.0195, -0.031)),
    "left_finger": ((-0.0745, -0.011, -0.049), (-0.0425, 0.011, 0.0085)),
    "right_finger": ((0.0425, -0.011, -0.049), (0.0745, 0.011, 0.0085)),
}
TCP_OFFSET_Z = 0.152


def f(x: float) -> str:
    """Shortest decimal that reads back as the same double."""
    x = float(x)
    if x == 0.0:
        return "0"
    return repr(x)


def v3(a) -> str:
    return " ".join(f(x) for x in a)


def cyl(xyz, rpy, radius, length) -> str:
    return (f'    <collision>\n      <origin xyz="{v3(xyz)}" rpy="{v3(rpy)}"/>\n'
            f'      <geometry><cylinder radius="{f(radius)}" length="{f(length)}"/></geometry>\n    </collision>\n')


def box(name, lo, hi, z_shift) -> str:
    c = [(a + b) / 2 for a, b in zip(lo, hi)]
    c[2] += z_shift
    size = [b - a for a, b in zip(lo, hi)]
    return (f'    <collision name="{name}">\n      <origin xyz="{v3(c)}" rpy="0 0 0"/>\n'
            f'      <geometry><box size="{v3(size)}"/></geometry>\n    </collision>\n')


def link(name, collisions: str = "") -> str:
    if not collisions:
        return f'  <link name="{name}"/>\n'
    return f'  <link name="{name}">\n{collisions}  </link>\n'


def joint(name, kind, parent, child, xyz=(0, 0, 0), rpy=(0, 0, 0), lower=None, upper=None) -> str:
    s = f'  <joint name="{name}" type="{kind}">\n    <parent link="{parent}"/>\n    <child link="{child}"/>\n'
    s += f'    <origin xyz="{v3(xyz)}" rpy="{v3(rpy)}"/>\n'
    if kind == "revolute":
        s += '    <axis xyz="0 0 1"/>\n'
        s += f'    <limit lower="{f(lower)}" upper="{f(upper)}" effort="150" velocity="{f(PI)}"/>\n'
    return s + "  </joint>\n"


def arm(m: dict) -> str:
    d1, a2, a3, d4, d5, d6, up, fore = (m[k] for k in ("d1", "a2", "a3", "d4", "d5", "d6", "up", "fore"))
    tau = 2 * PI
    out = link("base_link")
    out += link("base_link_inertia", cyl((0, 0, d1 / 2 - 0.01), (0, 0, 0), 0.075, d1 - 0.02))
    out += link("shoulder_link", cyl((0, 0, 0), (0, 0, 0), 0.065, 0.15))
    # Upper arm: shoulder housing along the lift axis (z, -0.02 .. up + 0.07: its cap sticks
    # out past the tube), the tube along -x at z = up, the elbow housing along z at x = a2.
    out += link("upper_arm_link",
                cyl((0, 0, (up + 0.05) / 2), (0, 0, 0), 0.062, up + 0.09)
                + cyl((a2 / 2, 0, up), (0, HALF, 0), 0.055, -a2 - 0.12)
                + cyl((a2, 0, (up + fore + 0.02) / 2), (0, 0, 0), 0.055, up - fore + 0.12))
    out += link("forearm_link", cyl((a3 / 2, 0, fore), (0, HALF, 0), 0.042, -a3 - 0.09))
    # wrist_1's housing runs along its axis from the forearm tube (z = -d4) out past the joint.
    out += link("wrist_1_link", cyl((0, 0, (-d4 - 0.05 + 0.055) / 2), (0, 0, 0), 0.045, d4 + 0.105))
    out += link("wrist_2_link", cyl((0, 0, 0), (0, 0, 0), 0.046, 0.12))
    out += link("wrist_3_link", cyl((0, 0, -0.02), (0, 0, 0), 0.042, 0.04))
    out += link("flange") + link("tool0") + link("base")
    out += joint("base_link-base_link_inertia", "fixed", "base_link", "base_link_inertia", rpy=(0, 0, PI))
    out += joint("shoulder_pan_joint", "revolute", "base_link_inertia", "shoulder_link", xyz=(0, 0, d1),
                 lower=-tau, upper=tau)
    out += joint("shoulder_lift_joint", "revolute", "shoulder_link", "upper_arm_link", rpy=(HALF, 0, 0),
                 lower=-tau, upper=tau)
    out += joint("elbow_joint", "revolute", "upper_arm_link", "forearm_link", xyz=(a2, 0, 0), lower=-PI, upper=PI)
    out += joint("wrist_1_joint", "revolute", "forearm_link", "wrist_1_link", xyz=(a3, 0, d4), lower=-tau, upper=tau)
    out += joint("wrist_2_joint", "revolute", "wrist_1_link", "wrist_2_link", xyz=(0, -d5, 0), rpy=(HALF, 0, 0),
                 lower=-tau, upper=tau)
    out += joint("wrist_3_joint", "revolute", "wrist_2_link", "wrist_3_link", xyz=(0, d6, 0), rpy=(HALF, PI, PI),
                 lower=-tau, upper=tau)
    out += joint("wrist_3-flange", "fixed", "wrist_3_link", "flange", rpy=(0, -HALF, -HALF))
    out += joint("flange-tool0", "fixed", "flange", "tool0", rpy=(HALF, 0, HALF))
    out += joint("base_link-base_fixed_joint", "fixed", "base_link", "base", rpy=(0, 0, PI))
    return out


def gripper() -> str:
    shift = TCP_OFFSET_Z  # boxes are given in the TCP frame; the gripper link is tool0
    boxes = "".join(box(n, lo, hi, shift) for n, (lo, hi) in GRIPPER_BOXES.items())
    out = link("robotiq_2f85", boxes) + link("tcp")
    out += joint("tool0-robotiq_2f85", "fixed", "tool0", "robotiq_2f85")
    out += joint("robotiq_2f85-tcp", "fixed", "robotiq_2f85", "tcp", xyz=(0, 0, TCP_OFFSET_Z))
    return out


HEADER = """<?xml version="1.0"?>
<!-- {title}
     Generated by scripts/make_urdf.py; provenance and licence in urdf/PROVENANCE.md (BSD-3-Clause,
     Universal Robots A/S / ur_description). Frames as in ur_description: base_link (REP-103),
     base = base_link rotated pi about z (controller frame), tool0 = flange, tcp between the pads. -->
<robot name="{name}">
"""


def main() -> None:
    out = Path("urdf")
    out.mkdir(exist_ok=True)
    ur5 = HEADER.format(title="UR5 of the real cell, gripper TCP frame 0.152 m out of tool0 (2F-85 pads).", name="ur5")
    # The real cell carries the same 2F-85: the same boxes and tcp frame.
    ur5 += arm(ARMS["ur5"]) + gripper() + "</robot>\n"
    (out / "ur5.urdf").write_text(ur5)
    sim = HEADER.format(title="Simulated cell: UR5e + Robotiq 2F-85 (scripts/sim/, MuJoCo Menagerie models).",
                        name="ur5e_2f85")
    sim += arm(ARMS["ur5e"]) + gripper() + "</robot>\n"
    (out / "ur5e_2f85.urdf").write_text(sim)


if __name__ == "__main__":
    main()
