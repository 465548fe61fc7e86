"""A robosuite UR5e task as the cell's world: what ``World`` offers the cell's nodes (state,
servo targets, stepping, cameras), with the physics in a child process in robosuite's own venv
(scripts/robosuite_server.py: robosuite 1.5.2 needs mujoco 3.3.0, the project's MuJoCo cell
mujoco 4).

    world = RobosuiteWorld("robosuite_lift", seed=3)   # starts the server, builds the task
    cell = SimCell(context, None, world=world)     # the same ROS 2 interfaces as the MuJoCo cell
    ...
    world.close()

One request per chunk of physics steps: the cell's ``Controller`` computes its servo target at
the chunk's start and the server holds it for the chunk (4 steps, 8 ms), so the state read
between chunks (``arm_q`` ...) is the last reply's. Frames are ``base_link`` (robosuite's
``robot0_base`` body), see the server's docstring.
"""
from __future__ import annotations

import os
import subprocess
import threading
from dataclasses import dataclass, field
from multiprocessing.connection import Connection
from pathlib import Path

import numpy as np

from .controller import Controller
from .kinematics import TCP_OFFSET_Z, quat_xyzw_from_matrix, rotation_error, tcp_in_base_link
from .robosuite_tasks import make_task
from .world import CameraSpec, World

ROOT = Path(__file__).resolve().parents[2]
SERVER = ROOT / "scripts" / "robosuite_server.py"
DEFAULT_PYTHON = ROOT / ".venv-robosuite" / "bin" / "python"
# robosuite's fixed cameras that look at the table (robot0_robotview and eye_in_hand move or
# look elsewhere).
CAMERAS = ("agentview", "frontview", "sideview", "birdview")


class RobosuiteError(RuntimeError):
    """The robosuite server failed a request (its traceback is in the message) or is missing."""


def robosuite_python() -> Path:
    """The robosuite venv's interpreter: $PDFACTOR_ROBOSUITE_PYTHON or .venv-robosuite (setup.sh)."""
    return Path(os.environ.get("PDFACTOR_ROBOSUITE_PYTHON", DEFAULT_PYTHON))


def _decode(t) -> np.ndarray:
    dtype, shape, data = t
    return np.frombuffer(data, dtype=np.dtype(dtype)).reshape(shape).copy()


@dataclass
class RobosuiteConfig:
    cameras: list = field(default_factory=list)
    obstacles: list = field(default_factory=list)


class RobosuiteWorld:
    """``task``: a name of sim.robosuite_tasks.TASKS (robosuite_lift, robosuite_stack: robosuite's
    scene and success check, the project's instructions and expert). ``cameras``: names of
    robosuite cameras (default agentview) rendered at ``width``×``height``."""

    CHUNK_STEPS = 4

    def __init__(self, task: str, *, cameras=("agentview",), width: int = 128, height: int = 96, seed: int = 0,
                 python: Path | None = None, settle_s: float = 0.3):
        try:
            self.task = make_task(task)
        except KeyError as e:
            raise ValueError(e.args[0]) from None
        unknown = [c for c in cameras if c not in CAMERAS]
        if unknown or not cameras:
            raise ValueError(f"robosuite cameras must be among {', '.join(CAMERAS)}, got {list(cameras)}")
        python = Path(python or robosuite_python())
        if not python.exists():
            raise RobosuiteError(f"{python} not found: run scripts/setup.sh (it installs the robosuite venv "
                                 "from scripts/requirements-robosuite.txt)")
        self.settle_s = settle_s
        self.lock = threading.RLock()
        self._pipe_lock = threading.Lock()
        parent, child = _socketpair()
        self._proc = subprocess.Popen([str(python), str(SERVER), "--fd", str(child.fileno())],
                                      pass_fds=(child.fileno(),), cwd=str(ROOT))
        child.close()
        self._conn = parent
        try:
            self._start(seed, cameras, width, height)
        except Exception:
            self.close()  # no server left behind
            raise

    def _start(self, seed: int, cameras, width: int, height: int) -> None:
        info = self._call("make", task=self.task.env, seed=int(seed),
                          cameras=[{"name": c, "width": width, "height": height} for c in cameras])
        self.timestep_s = info["timestep_s"]
        self.arm_range = _decode(info["arm_range"])
        self.grip_site_in_tool0 = _decode(info["grip_site_in_hand"])
        self.servo_kv_over_kp = float(info["kv_over_kp"])
        self._camera_fovy = {n: c["fovy_deg"] for n, c in info["cameras"].items()}
        self._camera_pose = {}
        self.table_z = float(info["table_z"])
        # PickPlace's bins (the server's ``_bins``); empty for the table tasks.
        self.bins = info.get("bins", {})
        self._objects = {}
        self.controller = Controller(self)
        self._ctrl = np.zeros(6)
        self._finger = 0.0
        self._state = {}
        self.episode = {}
        self.reset(seed)
        self.config = RobosuiteConfig(cameras=[self._camera_spec(c, width, height) for c in cameras])

    # ------------------------------------------------------------------ pipe
    def _call(self, op: str, **kw) -> dict:
        with self._pipe_lock:
            if self._proc.poll() is not None:
                raise RobosuiteError(f"the robosuite server exited with status {self._proc.returncode}")
            try:
                self._conn.send({"op": op, **kw})
                reply = self._conn.recv()
            except (EOFError, OSError) as e:
                raise RobosuiteError(f"the robosuite server went away during {op!r}: {e}") from e
        if not reply.get("ok"):
            raise RobosuiteError(f"robosuite {op!r} failed: {reply.get('error')}\n{reply.get('traceback', '')}")
        return reply

    def close(self) -> None:
        try:
            self._call("close")
        except RobosuiteError:
            pass
        self._conn.close()
        try:
            self._proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self._proc.kill()
            self._proc.wait()

    def _take(self, reply: dict) -> dict:
        self._state = {
            "time_s": reply["time_s"],
            "arm_q": _decode(reply["arm_q"]),
            "arm_qd": _decode(reply["arm_qd"]),
            "arm_effort": _decode(reply["arm_effort"]),
            "finger_q": reply["finger_q"],
            "finger_qd": reply["finger_qd"],
            "tool0_pos": _decode(reply["tool0_pos"]),
            "tool0_R": _decode(reply["tool0_R"]),
            "fingers_pos": _decode(reply["fingers_pos"]),
        }
        return reply

    # ------------------------------------------------------------------ episodes
    def reset(self, seed: int | None = None) -> dict:
        """A new episode: robosuite's placement drawn from ``seed``, the instruction from the
        same seed (a generator of its own, so robosuite's draws do not shift it)."""
        with self.lock:
            seed = int(seed or 0)
            reply = self._take(self._call("reset", seed=seed, settle_s=self.settle_s))
            self._take_objects(reply)
            self.controller.reset(self._state["arm_q"])
            self._finger = 0.0
            self.episode = dict(self.task.reset(self, np.random.default_rng([seed, 1])),
                                objects={k: p.round(4).tolist() for k, (p, _) in self._objects.items()})
            return self.episode

    def _take_objects(self, reply: dict) -> None:
        self._objects = {k: (_decode(v["pos"]), _decode(v["R"])) for k, v in reply["objects"].items()}

    def set_time(self, time_s: float) -> None:
        with self.lock:
            self._call("set_time", time_s=float(time_s))
            self._state["time_s"] = float(time_s)

    def success(self) -> bool:
        """robosuite's own ``_check_success()`` on the current state."""
        with self.lock:
            return bool(self._call("success")["success"])

    def object_pose(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        """(position, rotation) of one of the task's objects (robosuite's names: cube, cubeA,
        cubeB, ...) in base_link, now."""
        with self.lock:
            self._take_objects(self._call("objects"))
            if name not in self._objects:
                raise KeyError(f"no object {name!r} in {self.task.env}: {', '.join(self._objects)}")
            p, R = self._objects[name]
        return p.copy(), R.copy()

    body_pose = object_pose

    def set_arm(self, q) -> None:
        """Teleport the arm to ``q`` at rest and hold it there (tests)."""
        with self.lock:
            self._take(self._call("set_arm", q=np.asarray(q, dtype=np.float64).tobytes()))
            self.controller.reset(self._state["arm_q"])

    # ------------------------------------------------------------------ physics
    @property
    def time(self) -> float:
        return float(self._state["time_s"])

    def step(self, duration: float | None = None, nsteps: int | None = None) -> None:
        if nsteps is None:
            nsteps = max(1, int(round((duration or 0.0) / self.timestep_s)))
        with self.lock:
            while nsteps > 0:
                n = min(nsteps, self.CHUNK_STEPS)
                self.controller.apply(self.time)
                self._take(self._call("step", nsteps=n, ctrl=self._ctrl.tobytes(), finger=float(self._finger)))
                nsteps -= n

    def arm_q(self) -> np.ndarray:
        return self._state["arm_q"].copy()

    def arm_qd(self) -> np.ndarray:
        return self._state["arm_qd"].copy()

    def finger_q(self) -> float:
        return float(self._state["finger_q"])

    def finger_qd(self) -> float:
        return float(self._state["finger_qd"])

    def arm_effort(self) -> np.ndarray:
        return self._state["arm_effort"].copy()

    def set_arm_ctrl(self, q) -> None:
        self._ctrl = np.asarray(q, dtype=np.float64).copy()

    def set_gripper_ctrl(self, finger_pos: float) -> None:
        self._finger = float(finger_pos)

    def tool0_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """(position, rotation) of the flange (robosuite's ``robot0_right_hand``) in base_link."""
        return self._state["tool0_pos"].copy(), self._state["tool0_R"].copy()

    def finger_positions(self) -> np.ndarray:
        """2x3: the left and right inner finger bodies' origins in base_link."""
        return self._state["fingers_pos"].copy()

    def tcp_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """(position, rotation) of the TCP in base_link: tool0 + TCP_OFFSET_Z along its z, the
        project's convention and the node's gripper model. robosuite's 2F-85 is shorter: its
        pads centre 0.134 m from the flange, its grip site (``grip_site_in_tool0``) 0.145 m
        (sim/robosuite_tasks.py grasps accordingly)."""
        p, R = self.tool0_pose()
        return p + R[:, 2] * TCP_OFFSET_Z, R

    def fk_tcp(self, q) -> tuple[np.ndarray, np.ndarray]:
        """The TCP at ``q`` by the UR5e's kinematics (the node's and the bridge's; robosuite's
        own links are within 2.6 mm of it)."""
        T = tcp_in_base_link(q)
        return T[:3, 3].copy(), T[:3, :3].copy()

    def ik(self, pos, R, q_seed, iters: int = 100, tol_pos: float = 1e-5, tol_rot: float = 1e-5):
        """Damped least squares on the UR5e's kinematics (finite-difference Jacobian) from
        ``q_seed``, within the joint ranges. Returns (q, ok)."""
        q = np.array(q_seed, dtype=np.float64)
        lo, hi = self.arm_range[:, 0], self.arm_range[:, 1]
        pos, R = np.asarray(pos, dtype=np.float64), np.asarray(R, dtype=np.float64)
        h = 1e-6
        for _ in range(iters):
            T = tcp_in_base_link(q)
            e = np.concatenate([pos - T[:3, 3], rotation_error(R, T[:3, :3])])
            if np.linalg.norm(e[:3]) < tol_pos and np.linalg.norm(e[3:]) < tol_rot:
                return q, True
            J = np.empty((6, 6))
            for j in range(6):
                dq = np.zeros(6)
                dq[j] = h
                Tj = tcp_in_base_link(q + dq)
                J[:, j] = np.concatenate([(Tj[:3, 3] - T[:3, 3]) / h, rotation_error(Tj[:3, :3], T[:3, :3]) / h])
            step = J.T @ np.linalg.solve(J @ J.T + 1e-4 * np.eye(6), e)
            n = np.abs(step).max()
            if n > 0.3:
                step *= 0.3 / n
            q = np.clip(q + step, lo, hi)
        T = tcp_in_base_link(q)
        ok = np.linalg.norm(pos - T[:3, 3]) < 3e-3 and np.linalg.norm(rotation_error(R, T[:3, :3])) < 1e-2
        return q, bool(ok)

    def tcp_pose_xyzw(self):
        p, R = self.tcp_pose()
        return p, quat_xyzw_from_matrix(R)

    # ------------------------------------------------------------------ cameras
    def _render(self, cam: CameraSpec) -> dict:
        reply = self._call("render", name=cam.name, width=cam.width, height=cam.height)
        self._camera_pose[cam.name] = (_decode(reply["pos"]), _decode(reply["R"]))
        return reply

    def _camera_spec(self, name: str, width: int, height: int) -> CameraSpec:
        spec = CameraSpec(name, (0.0, 0.0, 0.0), (0.0, 0.0, 1.0), self._camera_fovy[name], width, height)
        pos, R = self.camera_pose_cv(spec)
        return CameraSpec(name, tuple(pos), tuple(pos + R[:, 2]), spec.fovy, width, height)

    camera_intrinsics = World.camera_intrinsics
    depth_to_optical_points = World.depth_to_optical_points
    depth_to_points = World.depth_to_points

    def camera_pose_cv(self, cam: CameraSpec) -> tuple[np.ndarray, np.ndarray]:
        """(position, R) of the camera's optical frame in base_link (robosuite's cameras are fixed)."""
        if cam.name not in self._camera_pose:
            with self.lock:
                self._render(cam)
        p, R = self._camera_pose[cam.name]
        return p.copy(), R.copy()

    def render_rgbd(self, cam: CameraSpec) -> tuple[np.ndarray, np.ndarray]:
        """(rgb uint8 HxWx3, depth float32 HxW metres along the optical axis; NaN = no return)."""
        with self.lock:
            reply = self._render(cam)
        return _decode(reply["rgb"]), _decode(reply["depth"])

    def close_renderers(self) -> None:
        """The renderers live in the server (freed by ``close``)."""


def _socketpair() -> tuple[Connection, Connection]:
    import socket

    a, b = socket.socketpair()
    ca, cb = Connection(a.detach()), Connection(b.detach())
    return ca, cb
