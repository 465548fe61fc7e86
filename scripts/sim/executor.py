"""Keyframe execution: IK + straight joint-space moves, a detour through a safe height when the
keyframe asks for collision avoidance, then the gripper. Shared by the pure-Python expert loop
and the fake robot's direct mode (``/pdfactor/action``).
"""
from __future__ import annotations

import numpy as np

from .kinematics import GRIPPER_CLOSED, GRIPPER_OPEN, matrix_from_quat_xyzw

# Heights above the world's table top (``world.table_z``: 0 in the MuJoCo cell, -0.112 m in
# robosuite's): the detour height, and the box (base_link) outside which keyframes are refused.
SAFE_Z = 0.22
REACH_MIN = np.array([0.15, -0.6, -0.01])
REACH_MAX = np.array([0.9, 0.6, 0.7])


class KeyframeExecutor:
    def __init__(self, world, safe_z: float = SAFE_Z):
        self.world = world
        table = np.array([0.0, 0.0, world.table_z])
        self.safe_z = safe_z + world.table_z
        self.reach_min, self.reach_max = REACH_MIN + table, REACH_MAX + table

    def plan(self, pos, quat_xyzw, gripper_open: bool, collision_avoidance: bool):
        """Queue the motions for one keyframe on the world's controller.
        Returns (ok, reason). Nothing is queued when not ok."""
        w = self.world
        pos = np.asarray(pos, dtype=np.float64)
        if not np.all(np.isfinite(pos)) or not np.all(np.isfinite(quat_xyzw)) or np.linalg.norm(quat_xyzw) < 1e-6:
            return False, "non-finite pose"
        if np.any(pos < self.reach_min) or np.any(pos > self.reach_max):
            return False, f"target {np.round(pos, 3).tolist()} outside the reachable box"
        R = matrix_from_quat_xyzw(quat_xyzw)
        with w.lock:
            ctl = w.controller
            q0 = ctl.planned_end_q()
            p0, R0 = w.fk_tcp(q0)
            poses = []
            if collision_avoidance:
                if p0[2] < self.safe_z - 0.01:
                    poses.append((np.array([p0[0], p0[1], self.safe_z]), R0))
                top = np.array([pos[0], pos[1], max(self.safe_z, pos[2])])
                poses.append((top, R))
                if np.linalg.norm(top - pos) > 1e-4:
                    poses.append((pos, R))
            else:
                poses.append((pos, R))
            qs, seed = [], q0
            for p, Rw in poses:
                q, ok = w.ik(p, Rw, seed)
                if not ok:
                    return False, f"IK failed for {np.round(p, 3).tolist()}"
                qs.append(q)
                seed = q
            ctl.move_through(qs)
            ctl.settle()
            target = GRIPPER_OPEN if gripper_open else GRIPPER_CLOSED
            if abs(ctl.planned_finger() - target) > 1e-6:
                ctl.gripper(target)
                ctl.settle(dwell=0.2)
        return True, ""

    def run_until_idle(self, max_time: float = 20.0) -> bool:
        """Step the world until the controller is idle (pure-Python use). False on timeout."""
        w = self.world
        t_end = w.time + max_time
        while w.controller.busy():
            if w.time > t_end:
                return False
            w.step(nsteps=10)
        return True
