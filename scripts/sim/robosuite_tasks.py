"""robosuite's tasks as the cell's tasks: robosuite's scene and success check, the project's
instructions (robosuite has no language) and a scripted keyframe expert over robosuite's object
poses (privileged state, as the MuJoCo tasks' experts).

Each task is one robosuite environment (``env``); ``success`` is robosuite's own
``_check_success()``; ``expert`` plans TCP keyframes in base_link (``sim.tasks.Keyframe``) that
`pdfactor bridge` executes; ``seed_index`` places its evaluation scenes (scripts/evaluate.py's
``episode_seed``) after the MuJoCo tasks'.
"""
from __future__ import annotations

import numpy as np

from .kinematics import wrap_angle
from .tasks import Keyframe, body_yaw, grasp_yaw

# The TCP is the project's (tool0 + 0.152 m, the node's gripper model); robosuite's 2F-85 is
# shorter: its pads span 0.118-0.152 m from the flange and its fingers have an open linkage (no
# equality constraints), so a pad that meets a cube's top edge rides up over it. With the TCP
# 1 cm below an object's centre the pads close on its sides; 4 mm below it, the right finger
# rode over the cube in 2 of 3 scenes, at 1 cm below 6 of 6 lifts held (robosuite's cubes have
# 2.0-2.5 cm half heights; the fingertips stay 8 mm above the table).
GRASP_ABOVE_CENTRE_M = -0.010
# How far out of the TCP's axis the open fingers reach (robosuite's pads open at 5.8 cm).
FINGER_REACH_M = 0.06


class RobosuiteTask:
    name = ""
    env = ""
    seed_index = -1
    templates: tuple = ()
    max_keyframes = 8
    n_variants = 1
    variant = 0
    heldout: tuple = ()
    heldout_next = 0

    def instruction(self, rng) -> str:
        if self.heldout:
            text = self.heldout[self.heldout_next % len(self.heldout)]
            self.heldout_next += 1
            return text
        return self.templates[rng.integers(len(self.templates))]

    def reset(self, world, rng) -> dict:
        return {"task": self.name, "instruction": self.instruction(rng)}

    def success(self, world) -> bool:
        return world.success()

    def expert(self, world, rng=None) -> list:
        raise NotImplementedError

    @staticmethod
    def grasp_keyframes(world, obj: str, lift_z: float, pregrasp_dz: float = 0.10, avoid: str | None = None,
                        yaw: float | None = None, grasp_above_origin: float = GRASP_ABOVE_CENTRE_M):
        """Pre-grasp above ``obj``, the grasp (fingers across two opposite faces, or at ``yaw``
        when given), the TCP ``grasp_above_origin`` above the object's origin, and the lift to
        ``lift_z`` (base_link z). ``avoid``: another object; of the
        two face pairs, the fingers take the one that keeps them farther from it."""
        p, R = world.object_pose(obj)
        if yaw is None:
            yaw = grasp_yaw(body_yaw(R))
        elif avoid is not None:
            raise ValueError("grasp_keyframes: avoid chooses between face pairs; a given yaw has none")
        if avoid is not None:
            q, _ = world.object_pose(avoid)

            def clearance(y):
                across = np.array([np.cos(y), np.sin(y)]) * FINGER_REACH_M
                return min(np.linalg.norm(p[:2] + across - q[:2]), np.linalg.norm(p[:2] - across - q[:2]))

            yaw = max((yaw, wrap_angle(yaw + np.pi / 2)), key=clearance)
        gz = p[2] + grasp_above_origin
        return [
            Keyframe.top_down([p[0], p[1], gz + pregrasp_dz], yaw, True, True, "pregrasp"),
            Keyframe.top_down([p[0], p[1], gz], yaw, False, False, "grasp"),
            Keyframe.top_down([p[0], p[1], lift_z], yaw, False, False, "lift"),
        ], yaw


class Lift(RobosuiteTask):
    """robosuite Lift: the red cube lifted 4 cm above the table."""

    name = "robosuite_lift"
    env = "Lift"
    seed_index = 100
    templates = ("lift the red cube", "pick up the red block", "raise the cube off the table",
                 "pick the cube up")
    max_keyframes = 5

    def expert(self, world, rng=None):
        kfs, _ = self.grasp_keyframes(world, "cube", lift_z=world.table_z + 0.15)
        return kfs


class Stack(RobosuiteTask):
    """robosuite Stack: the red cube (cubeA, 4 cm) on the green one (cubeB, 5 cm), let go."""

    name = "robosuite_stack"
    env = "Stack"
    seed_index = 101
    templates = ("stack the red cube on the green cube", "put the red block on top of the green block",
                 "place the red cube onto the green one", "stack red on green")
    max_keyframes = 8

    def expert(self, world, rng=None):
        lift_z = world.table_z + 0.18
        kfs, yaw = self.grasp_keyframes(world, "cubeA", lift_z=lift_z, avoid="cubeB")
        pa, _ = world.object_pose("cubeA")
        pb, _ = world.object_pose("cubeB")
        half_a = pa[2] - world.table_z
        half_b = pb[2] - world.table_z
        # Released with the red cube's bottom 1 cm above the green cube's top (the cube's centre
        # is where the grasp put the TCP, GRASP_ABOVE_CENTRE_M below it).
        release_z = pb[2] + half_b + half_a + 0.01 + GRASP_ABOVE_CENTRE_M
        kfs += [
            Keyframe.top_down([pb[0], pb[1], lift_z], yaw, False, True, "above"),
            Keyframe.top_down([pb[0], pb[1], release_z], yaw, True, False, "release"),
            Keyframe.top_down([pb[0], pb[1], lift_z], yaw, True, False, "retreat"),
        ]
        return kfs


class PickPlaceCan(RobosuiteTask):
    """robosuite PickPlaceCan: the can moved from the bin it starts in (bin1) into its quadrant
    of the other bin (bin2), let go, the gripper away from it."""

    name = "robosuite_pick_place_can"
    env = "PickPlaceCan"
    seed_index = 102
    templates = ("put the can in the other bin", "move the soda can into the second bin",
                 "place the can in its spot in the other bin", "pick up the can and drop it in the other bin")
    max_keyframes = 8
    # Grasp yaws tried (the can is round: any yaw holds it), every 15 degrees.
    YAWS = np.deg2rad(np.arange(-90.0, 90.0, 15.0))
    # Carry and retreat height above the bin floor (robosuite's bin walls are 8 cm high, the can
    # 10 cm tall and held 5 cm above its bottom), release height of the can's bottom above it.
    CARRY_ABOVE_FLOOR_M = 0.25
    RELEASE_BOTTOM_ABOVE_FLOOR_M = 0.015
    # How far inside its quadrant's edges the can's centre is released: bin2's dividers are 1 cm
    # thick, so 4 cm from their faces, 1.5 cm from the can's side.
    RELEASE_MARGIN_M = 0.05
    # robosuite's can: its body origin 6 cm above its bottom, 4 cm below its top.
    CAN_BOTTOM_BELOW_ORIGIN_M = 0.06
    # The TCP 1.5 cm above the can's origin (2.5 cm below its top): the pads (3.4 cm above the
    # TCP) hold its upper part and the node's gripper model's linkage stays above its rim (with
    # the cubes' 1 cm below the origin the bridge found the linkage 5-17 mm inside the rim).
    GRASP_ABOVE_ORIGIN_M = 0.015

    @staticmethod
    def wall_clearance(p_xy, yaw, centre_xy, inner_half) -> float:
        """The smaller distance of the two open fingertips (``FINGER_REACH_M`` across the TCP
        at ``yaw``) to the walls of a bin, negative when one is outside it."""
        across = np.array([np.cos(yaw), np.sin(yaw)]) * FINGER_REACH_M
        d = np.asarray(inner_half)
        return min(float(np.min(d - np.abs(tip - np.asarray(centre_xy))))
                   for tip in (np.asarray(p_xy) + across, np.asarray(p_xy) - across))

    def release_xy(self, world) -> np.ndarray:
        """The point of the can's target quadrant of bin2 nearest the robot's base, at least
        ``RELEASE_MARGIN_M`` inside its edges (the quadrant's far corner is near the arm's reach)."""
        target = np.asarray(world.bins["targets"]["Can"][:2])
        half = np.asarray(world.bins["quadrant_half"]) - self.RELEASE_MARGIN_M
        return np.clip(np.zeros(2), target - half, target + half)

    def expert(self, world, rng=None):
        p, _ = world.object_pose("Can")
        bin1, bin2 = world.bins["bin1"], world.bins["bin2"]
        floor1, floor2 = np.asarray(bin1["floor_top"]), np.asarray(bin2["floor_top"])
        yaw = max(self.YAWS, key=lambda y: self.wall_clearance(p[:2], y, floor1[:2], bin1["inner_half"]))
        kfs, _ = self.grasp_keyframes(world, "Can", lift_z=floor1[2] + self.CARRY_ABOVE_FLOOR_M, yaw=yaw,
                                      grasp_above_origin=self.GRASP_ABOVE_ORIGIN_M)
        bottom_below_tcp = self.CAN_BOTTOM_BELOW_ORIGIN_M + self.GRASP_ABOVE_ORIGIN_M
        release_z = floor2[2] + self.RELEASE_BOTTOM_ABOVE_FLOOR_M + bottom_below_tcp
        xy = self.release_xy(world)
        carry_z = floor2[2] + self.CARRY_ABOVE_FLOOR_M
        kfs += [
            Keyframe.top_down([xy[0], xy[1], carry_z], yaw, False, True, "above"),
            Keyframe.top_down([xy[0], xy[1], release_z], yaw, True, False, "release"),
            Keyframe.top_down([xy[0], xy[1], carry_z], yaw, True, False, "retreat"),
        ]
        return kfs


TASKS = {t.name: t for t in (Lift, Stack, PickPlaceCan)}


def make_task(name: str) -> RobosuiteTask:
    if name not in TASKS:
        raise KeyError(f"unknown robosuite task {name!r}; known: {', '.join(TASKS)}")
    return TASKS[name]()
