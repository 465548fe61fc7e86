#!/usr/bin/env python3
"""The physics of a robosuite UR5e task, served to the project's cell over a pipe.

robosuite 1.5.2 needs mujoco 3.3.0 while the project's simulator uses mujoco 4, so robosuite
lives in its own venv (``.venv-robosuite``, scripts/requirements-robosuite.txt) and runs in this
process; ``sim.robosuite_world.RobosuiteWorld`` (the project's venv, with rclpy) starts it and
speaks to it through ``multiprocessing.connection`` on an inherited pipe. Only plain Python
values cross the pipe (floats, lists, bytes): the two venvs have different numpy versions.

Frames: everything sent back is in the UR's ``base_link``, which is robosuite's ``robot0_base``
body frame (x towards the table, z up along shoulder_pan; robosuite's UR5e joint zero is the
UR's, so ``tool0 = Rz(pi)·DH(q)`` holds to about 2 mm, tests/sim/test_robosuite_world.py).
robosuite's world frame (origin under the table centre) never leaves this file.

Control: robosuite's UR5e has torque actuators. The cell's controller sends, once per chunk of
physics steps, a servo target ``ctrl = q_ref + (kv/kp)·qd_ref`` (the same form as the MuJoCo
cell's position servos) and this file turns it into torques at every physics step,
``tau = M(q)·(kp·(ctrl - q) - kv·qd) + bias(q, qd)``, clipped to the actuators' limits. The
Robotiq 2F-85's two actuators are position servos on ``finger_joint`` (0 open .. 0.8 closed),
the same scale as the Robotiq driver's.

    .venv-robosuite/bin/python scripts/robosuite_server.py --fd N   (started by RobosuiteWorld)
"""
from __future__ import annotations

import argparse
import os
import sys
import traceback
from multiprocessing.connection import Connection

os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from sim.render import render_rgbd  # noqa: E402  (mujoco and numpy only: safe in this venv)

# Servo gains of the computed-torque law (1/s^2 and 1/s): a 20 rad/s, critically damped loop.
KP = 400.0
KV = 40.0
# The gripper adapter's rotation in robosuite's flange (robot0_right_hand): 90 deg about z.
MOUNT_QUAT_WXYZ = (np.sqrt(0.5), 0.0, 0.0, np.sqrt(0.5))


def _array(a, dtype=np.float64) -> tuple[str, tuple, bytes]:
    a = np.ascontiguousarray(a, dtype=dtype)
    return (a.dtype.str, tuple(a.shape), a.tobytes())


class Server:
    def __init__(self, task: str, cameras: list[dict], seed: int):
        import robosuite as suite

        self.env = suite.make(task, robots="UR5e", has_renderer=False, has_offscreen_renderer=False,
                              use_camera_obs=False, use_object_obs=True, control_freq=20, horizon=10**9,
                              ignore_done=True, hard_reset=False, seed=seed)
        self.env.reset()
        self.cameras = cameras
        self._bind()
        self._renderers = {}
        # What robosuite's own cameras show: the visual geoms (group 1), neither the collision
        # geoms nor the sites (robosuite marks the grip axis with a long cylinder site).
        self._visual_only = mujoco.MjvOption()
        self._visual_only.geomgroup[:] = 0
        self._visual_only.geomgroup[1] = 1
        self._visual_only.sitegroup[:] = 0

    def _bind(self):
        """Model indices; after every reset (robosuite may rebuild the model)."""
        env = self.env
        self.m, self.d = env.sim.model._model, env.sim.data._data
        m = self.m
        robot = env.robots[0]
        self.arm_joints = [m.joint(n).id for n in robot.robot_joints]
        self.arm_qadr = np.array([m.jnt_qposadr[j] for j in self.arm_joints])
        self.arm_dadr = np.array([m.jnt_dofadr[j] for j in self.arm_joints])
        self.arm_act = np.array([m.actuator(f"robot0_torq_j{i + 1}").id for i in range(6)])
        self.tau_lo, self.tau_hi = m.actuator_ctrlrange[self.arm_act, 0], m.actuator_ctrlrange[self.arm_act, 1]
        fj = m.joint("gripper0_right_finger_joint")
        self.finger_qadr, self.finger_dadr = m.jnt_qposadr[fj.id], m.jnt_dofadr[fj.id]
        self.grip_act = np.array([m.actuator(n).id for n in ("gripper0_right_finger_1", "gripper0_right_finger_2")])
        self.base = m.body("robot0_base").id
        self.hand = m.body("robot0_right_hand").id
        self.grip_site = m.site("gripper0_right_grip_site").id
        # robosuite mounts the 2F-85 with its fingers closing along the flange's y axis; the
        # project's cells (and the node's gripper model) close them along tool0's x: the adapter
        # turned 90 deg about the flange's z, as a real cell's mount would be.
        adapter = m.body("gripper0_right_robotiq_85_adapter_link").id
        m.body_quat[adapter] = MOUNT_QUAT_WXYZ
        mujoco.mj_forward(m, self.d)
        self.fingers = [m.body(f"gripper0_right_{s}_inner_finger").id for s in ("left", "right")]
        self.ctrl = self.d.qpos[self.arm_qadr].copy()
        self.finger_target = 0.0
        self._M = np.zeros((m.nv, m.nv))

    # ------------------------------------------------------------------ frames
    def _base(self):
        return self.d.xpos[self.base].copy(), self.d.xmat[self.base].reshape(3, 3).copy()

    def _in_base(self, p_world, R_world=None):
        pb, Rb = self._base()
        p = Rb.T @ (np.asarray(p_world) - pb)
        return p if R_world is None else (p, Rb.T @ R_world)

    # ------------------------------------------------------------------ commands
    def describe(self, _msg):
        m = self.m
        robot = self.env.robots[0]
        cams = {}
        for c in self.cameras:
            cid = m.camera(c["name"]).id
            cams[c["name"]] = {"fovy_deg": float(m.cam_fovy[cid])}
        return {
            "timestep_s": float(m.opt.timestep),
            "arm_joints": list(robot.robot_joints),
            "arm_range": _array(m.jnt_range[self.arm_joints]),
            "grip_site_in_hand": _array(self._grip_site_in_hand()[0]),
            "cameras": cams,
            "kv_over_kp": KV / KP,
            "table_z": float(self._table_top_in_base()),
            "bins": self._bins(),
        }

    def _table_top_in_base(self) -> float:
        """Height of the surface the objects stand on: the table's top (robosuite's TableArena
        tasks) or the floor of the bin that holds them (the bins of PickPlace)."""
        arena = self.env.model.mujoco_arena
        if hasattr(arena, "table_offset"):
            return float(self._in_base(arena.table_offset)[2])
        return float(self._bins()["bin1"]["floor_top"][2])

    def _bins(self) -> dict:
        """PickPlace's two bins in base_link: each one's floor centre (the top of its floor
        box), inner half extents (x, y) and wall top; where robosuite's success check wants each
        of the task's objects (``targets``: the centre of its quadrant of bin2, which dividers
        split into four) and the quadrants' half size. Empty for the other tasks."""
        env, m = self.env, self.m
        if not hasattr(env, "bin2_pos"):
            return {}
        out = {}
        for name in ("bin1", "bin2"):
            body = m.body(name).id
            geoms = [g for g in range(m.ngeom)
                     if m.geom_bodyid[g] == body and m.geom_type[g] == mujoco.mjtGeom.mjGEOM_BOX]
            floor = min(geoms, key=lambda g: m.geom_pos[g][2])
            walls = [g for g in geoms if m.geom_pos[g][2] > m.geom_pos[floor][2]]
            top_world = self.d.geom_xpos[floor] + np.array([0.0, 0.0, m.geom_size[floor][2]])
            wall_top = max(self.d.geom_xpos[g][2] + m.geom_size[g][2] for g in walls)
            # The outer walls' inner faces (bin2 also has two dividers through its centre).
            inner = [max(abs(m.geom_pos[g][a]) - m.geom_size[g][a] for g in walls if m.geom_size[g][a] < 0.05)
                     for a in (0, 1)]
            out[name] = {"floor_top": self._in_base(top_world).tolist(), "inner_half": inner,
                         "wall_top_z": float(self._in_base([0.0, 0.0, wall_top])[2])}
        out["targets"] = {obj.name: self._in_base(env.target_bin_placements[i]).tolist()
                          for i, obj in enumerate(env.objects)}
        out["quadrant_half"] = [float(env.bin_size[0]) / 4.0, float(env.bin_size[1]) / 4.0]
        return out

    def _grip_site_in_hand(self):
        Rh = self.d.xmat[self.hand].reshape(3, 3)
        return Rh.T @ (self.d.site_xpos[self.grip_site] - self.d.xpos[self.hand]), \
            Rh.T @ self.d.site_xmat[self.grip_site].reshape(3, 3)

    def reset(self, msg):
        """A new episode: robosuite's placement sampler and initial-joint noise drawn from ``seed``
        (the env's generator is reseeded in place: the sampler holds a reference to it)."""
        env = self.env
        env.rng.bit_generator.state = np.random.default_rng(int(msg["seed"])).bit_generator.state
        env.reset()
        self._bind()
        self.finger_target = 0.0
        self.d.ctrl[self.grip_act] = 0.0
        self._step(int(round(float(msg.get("settle_s", 0.3)) / self.m.opt.timestep)))
        self.ctrl = self.d.qpos[self.arm_qadr].copy()
        return dict(self.state(None), **self.objects(None))

    def set_time(self, msg):
        self.d.time = float(msg["time_s"])
        return {}

    def _step(self, nsteps: int):
        m, d = self.m, self.d
        dadr = self.arm_dadr
        for _ in range(nsteps):
            q, qd = d.qpos[self.arm_qadr], d.qvel[dadr]
            acc = KP * (self.ctrl - q) - KV * qd
            mujoco.mj_fullM(m, self._M, d.qM)
            tau = self._M[np.ix_(dadr, dadr)] @ acc + d.qfrc_bias[dadr]
            d.ctrl[self.arm_act] = np.clip(tau, self.tau_lo, self.tau_hi)
            d.ctrl[self.grip_act] = self.finger_target
            mujoco.mj_step(m, d)

    def step(self, msg):
        self.ctrl = np.frombuffer(msg["ctrl"], dtype=np.float64).copy()
        self.finger_target = float(np.clip(msg["finger"], 0.0, 0.8))
        self._step(int(msg["nsteps"]))
        return self.state(None)

    def state(self, _msg):
        d = self.d
        p_hand, R_hand = self._in_base(d.xpos[self.hand], d.xmat[self.hand].reshape(3, 3))
        return {
            "time_s": float(d.time),
            "arm_q": _array(d.qpos[self.arm_qadr]),
            "arm_qd": _array(d.qvel[self.arm_dadr]),
            "arm_effort": _array(d.qfrc_actuator[self.arm_dadr]),
            "finger_q": float(d.qpos[self.finger_qadr]),
            "finger_qd": float(d.qvel[self.finger_dadr]),
            "tool0_pos": _array(p_hand),
            "tool0_R": _array(R_hand),
            "fingers_pos": _array([self._in_base(d.xpos[b]) for b in self.fingers]),
        }

    def objects(self, _msg):
        """Pose (position, rotation) of each of the task's objects (robosuite's mujoco_objects,
        by name: cube, cubeA, ...) in base_link, from its root body."""
        out = {}
        for obj in self.env.model.mujoco_objects:
            b = self.m.body(obj.root_body).id
            p, R = self._in_base(self.d.xpos[b], self.d.xmat[b].reshape(3, 3))
            out[obj.name] = {"pos": _array(p), "R": _array(R)}
        return {"objects": out}

    def success(self, _msg):
        return {"success": bool(self.env._check_success())}

    def set_arm(self, msg):
        """Put the arm at ``q`` at rest (tests; kinematics only until the next step)."""
        q = np.frombuffer(msg["q"], dtype=np.float64)
        self.d.qpos[self.arm_qadr] = q
        self.d.qvel[self.arm_dadr] = 0.0
        self.ctrl = q.copy()
        mujoco.mj_forward(self.m, self.d)
        return self.state(None)

    def render(self, msg):
        """RGB (uint8 HxWx3) and metric depth along the optical axis (float32 HxW, NaN = no
        return) of one camera, with its optical frame's pose in base_link."""
        name, w, h = msg["name"], int(msg["width"]), int(msg["height"])
        key = (w, h)
        r = self._renderers.get(key)
        if r is None:
            r = mujoco.Renderer(self.m, h, w)
            self._renderers[key] = r
        rgb, depth = render_rgbd(r, self.m, self.d, name, scene_option=self._visual_only)
        cid = self.m.camera(name).id
        R_cv = self.d.cam_xmat[cid].reshape(3, 3) @ np.diag([1.0, -1.0, -1.0])
        p, R = self._in_base(self.d.cam_xpos[cid], R_cv)
        return {"rgb": _array(rgb, np.uint8), "depth": _array(depth, np.float32), "pos": _array(p), "R": _array(R)}

    def close(self):
        for r in self._renderers.values():
            r.close()
        self._renderers = {}


REQUESTS = ("reset", "set_time", "step", "state", "objects", "success", "set_arm", "render", "describe")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--fd", type=int, required=True, help="the inherited pipe's file descriptor")
    a = ap.parse_args(argv)
    conn = Connection(a.fd)
    server = None
    try:
        while True:
            try:
                msg = conn.recv()
            except EOFError:
                return 0
            op = msg.get("op")
            try:
                if op == "make":
                    server = Server(msg["task"], list(msg["cameras"]), int(msg["seed"]))
                    reply = server.describe(msg)
                elif op == "close":
                    conn.send({"ok": True})
                    return 0
                elif server is None:
                    raise RuntimeError(f"{op!r} before 'make'")
                elif op in REQUESTS:
                    reply = getattr(server, op)(msg)
                else:
                    raise ValueError(f"unknown request {op!r}")
                conn.send({"ok": True, **reply})
            except Exception as e:  # the caller raises it with the traceback text
                conn.send({"ok": False, "error": f"{type(e).__name__}: {e}", "traceback": traceback.format_exc()})
    finally:
        if server is not None:
            server.close()
        conn.close()


if __name__ == "__main__":
    sys.exit(main())
