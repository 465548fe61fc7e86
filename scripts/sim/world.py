"""The simulated UR5e workcell in MuJoCo.

The MuJoCo world frame is ROS ``base_link`` (see ``kinematics.py``): the robot's mounting face
sits at the origin on the table top (z = 0), and the table extends in front of the robot
along +x. The Menagerie UR5e's link offsets are patched (sub-millimetre changes) so that the
simulated flange matches the UR5e DH parameters exactly: ``site tool0 == Rz(pi) * DH(q)``.

A ``World`` holds one compiled model (robot + table + the objects of one task), its data, the
joint-space controller, and the cameras. ``World.step`` advances physics; the controller is
applied at every physics step. Nothing here knows about ROS.
"""
from __future__ import annotations

import os
import threading
from dataclasses import dataclass, field

os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco
import numpy as np

from . import assets
from .controller import Controller
from .kinematics import ARM_JOINTS, GRIPPER_CLOSED, HOME_Q, TCP_OFFSET_Z, quat_xyzw_from_matrix
from .render import render_rgbd

TABLE_TOP_Z = 0.0
TABLE_CENTER = (0.35, 0.0)
TABLE_HALF = (0.65, 0.6)
FLOOR_Z = -0.75

# Link offsets making the Menagerie UR5e agree with the UR5e DH parameters.
_DH_PATCH = {
    "shoulder_link": [0.0, 0.0, 0.1625],
    "wrist_1_link": [0.0, 0.0, 0.3922],
    "wrist_2_link": [0.0, 0.1333 - (0.138 - 0.131), 0.0],
    "wrist_3_link": [0.0, 0.0, 0.0997],
}

GRIPPER_PREFIX = "gripper/"
ARM_BODIES = ("shoulder_link", "upper_arm_link", "forearm_link", "wrist_1_link", "wrist_2_link", "wrist_3_link")
GRIPPER_CTRL_MAX = 255.0  # the Menagerie 2F-85 actuator's ctrl range 0..255 maps to 0..0.8 rad


@dataclass
class CameraSpec:
    name: str
    pos: tuple
    lookat: tuple
    fovy: float = 55.0
    width: int = 128
    height: int = 96


FRONT_CAMERA = CameraSpec("front", (1.05, 0.0, 0.55), (0.45, 0.0, 0.03), fovy=45.0)
LEFT_CAMERA = CameraSpec("left", (0.45, 0.9, 0.6), (0.45, 0.0, 0.0))


def _xyaxes(pos, lookat):
    fwd = np.asarray(lookat, float) - np.asarray(pos, float)
    fwd /= np.linalg.norm(fwd)
    right = np.cross(fwd, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, fwd)
    return list(right) + list(up)


@dataclass
class Obstacle:
    """A static box in the world (base_link): seen by the cameras, collides with the robot."""
    name: str
    center: tuple
    half_size: tuple
    rgba: tuple = (0.55, 0.55, 0.6, 1.0)


@dataclass
class WorldConfig:
    cameras: list = field(default_factory=lambda: [FRONT_CAMERA])
    timestep: float = 0.002
    decimate: bool = True
    obstacles: list = field(default_factory=list)  # Obstacle boxes added to the scene


def build_robot_spec(decimate: bool = True) -> mujoco.MjSpec:
    arm = mujoco.MjSpec.from_file(str(assets.ur5e_xml()))
    grip = mujoco.MjSpec.from_file(str(assets.gripper_xml()))
    if decimate:
        assets.decimate_spec_meshes(arm)
        assets.decimate_spec_meshes(grip)
    # The 2F-85 needs these on the parent before attaching.
    arm.option.cone = mujoco.mjtCone.mjCONE_ELLIPTIC
    arm.option.impratio = 10
    # Menagerie rotates the robot by 180 deg about z in its world (world == UR "base");
    # undo it so that the world is base_link.
    arm.body("base").quat = [1.0, 0.0, 0.0, 0.0]
    for name, pos in _DH_PATCH.items():
        arm.body(name).pos = pos
    arm.site("attachment_site").pos = [0.0, 0.0996, 0.0]
    arm.site("attachment_site").name = "tool0"
    arm.site("tool0").attach_body(grip.body("base_mount"), GRIPPER_PREFIX, "")
    # TCP site on the flange frame.
    wrist3 = arm.body("wrist_3_link")
    s = wrist3.add_site()
    s.name = "tcp"
    # tool0 site: pos (0, 0.0996, 0), quat (-1, 1, 0, 0): its z axis is wrist_3's +y.
    s.pos = [0.0, 0.0996 + TCP_OFFSET_Z, 0.0]
    s.quat = [-1.0, 1.0, 0.0, 0.0]
    s.size = [0.004, 0.004, 0.004]
    s.group = 5
    for b in arm.bodies:
        if b.name not in ("world",):
            b.gravcomp = 1.0
    return arm


class World:
    """One task's compiled world. ``task`` (from tasks.py) adds its objects at build time."""

    def __init__(self, task=None, config: WorldConfig | None = None):
        self.config = config or WorldConfig()
        self.task = task
        self.table_z = TABLE_TOP_Z
        spec = build_robot_spec(self.config.decimate)
        spec.option.timestep = self.config.timestep
        spec.visual.quality.offsamples = 0
        spec.visual.map.znear = 0.01
        spec.visual.map.zfar = 10.0
        spec.stat.extent = 1.0  # znear/zfar above are then in metres
        spec.visual.headlight.ambient = [0.3, 0.3, 0.3]
        spec.visual.headlight.diffuse = [0.35, 0.35, 0.35]
        self._add_scene(spec)
        self.objects = {}
        if task is not None:
            task.build(self, spec)
        self.spec = spec
        self.model = spec.compile()
        self.data = mujoco.MjData(self.model)
        m = self.model
        self.arm_qadr = np.array([m.jnt_qposadr[m.joint(n).id] for n in ARM_JOINTS])
        self.arm_dadr = np.array([m.jnt_dofadr[m.joint(n).id] for n in ARM_JOINTS])
        fj = m.joint(GRIPPER_PREFIX + "right_driver_joint")
        self.finger_qadr = m.jnt_qposadr[fj.id]
        self.finger_dadr = m.jnt_dofadr[fj.id]
        self.arm_act = np.array([m.actuator(n).id
                                 for n in ("shoulder_pan", "shoulder_lift", "elbow", "wrist_1", "wrist_2", "wrist_3")])
        self.grip_act = m.actuator(GRIPPER_PREFIX + "fingers_actuator").id
        self.tcp_site = m.site("tcp").id
        self.tool0_site = m.site("tool0").id
        self.pad_geoms = [m.geom(GRIPPER_PREFIX + n).id for n in ("left_pad1", "left_pad2", "right_pad1", "right_pad2")]
        self.gripper_bodies = {i for i in range(m.nbody) if m.body(i).name.startswith(GRIPPER_PREFIX)}
        self.arm_range = m.jnt_range[[m.joint(n).id for n in ARM_JOINTS]].copy()
        # The Menagerie servos: force = kp*(ctrl - q) - kv*qd (per joint).
        self.servo_kv_over_kp = -m.actuator_biasprm[self.arm_act, 2] / m.actuator_gainprm[self.arm_act, 0]
        self.controller = Controller(self)
        self._kin_data = mujoco.MjData(self.model)
        self._renderers = {}
        self._render_thread = None
        self.lock = threading.RLock()
        self.rng = np.random.default_rng(0)
        self.episode = {}
        self.reset(seed=0)

    # ------------------------------------------------------------------ building
    def _add_scene(self, spec: mujoco.MjSpec) -> None:
        wb = spec.worldbody
        floor = wb.add_geom()
        floor.name = "floor"
        floor.type = mujoco.mjtGeom.mjGEOM_PLANE
        floor.size = [3.0, 3.0, 0.1]
        floor.pos = [0.0, 0.0, FLOOR_Z]
        floor.rgba = [0.35, 0.35, 0.38, 1.0]
        table = wb.add_body()
        table.name = "table"
        table.pos = [TABLE_CENTER[0], TABLE_CENTER[1], TABLE_TOP_Z - 0.025]
        g = table.add_geom()
        g.name = "table_top"
        g.type = mujoco.mjtGeom.mjGEOM_BOX
        g.size = [TABLE_HALF[0], TABLE_HALF[1], 0.025]
        g.rgba = [0.62, 0.54, 0.43, 1.0]
        g.friction = [0.8, 0.01, 0.001]
        for sx in (-1, 1):
            for sy in (-1, 1):
                leg = table.add_geom()
                leg.type = mujoco.mjtGeom.mjGEOM_BOX
                leg.size = [0.03, 0.03, (TABLE_TOP_Z - 0.05 - FLOOR_Z) / 2]
                leg.pos = [sx * (TABLE_HALF[0] - 0.05), sy * (TABLE_HALF[1] - 0.05), -0.025 - leg.size[2]]
                leg.rgba = [0.4, 0.33, 0.25, 1.0]
                leg.contype = 0
                leg.conaffinity = 0
        for b in ("base", "shoulder_link"):
            ex = spec.add_exclude()
            ex.bodyname1 = "table"
            ex.bodyname2 = b
        for ob in self.config.obstacles:
            g = wb.add_geom()
            g.name = "obstacle/" + ob.name
            g.type = mujoco.mjtGeom.mjGEOM_BOX
            g.pos = list(ob.center)
            g.size = list(ob.half_size)
            g.rgba = list(ob.rgba)
        light = wb.add_light()
        light.name = "top"
        light.pos = [0.4, 0.0, 2.0]
        light.dir = [0.0, 0.0, -1.0]
        light.diffuse = [0.3, 0.3, 0.3]
        light.castshadow = False
        for cam in self.config.cameras:
            c = wb.add_camera()
            c.name = cam.name
            c.pos = list(cam.pos)
            c.fovy = cam.fovy
            xy = _xyaxes(cam.pos, cam.lookat)
            c.alt.type = mujoco.mjtOrientation.mjORIENTATION_XYAXES
            c.alt.xyaxes = xy

    # ------------------------------------------------------------------ state
    def reset(self, seed: int | None = None) -> dict:
        with self.lock:
            if seed is not None:
                self.rng = np.random.default_rng(seed)
            mujoco.mj_resetData(self.model, self.data)
            self.data.qpos[self.arm_qadr] = HOME_Q
            self.data.ctrl[self.arm_act] = HOME_Q
            self.data.ctrl[self.grip_act] = 0.0
            self.controller.reset(HOME_Q)
            self.episode = {}
            if self.task is not None:
                self.episode = self.task.reset(self, self.rng)
            mujoco.mj_forward(self.model, self.data)
            # Let objects settle onto the table before the episode starts.
            self.step(0.3)
            if self.task is not None:
                self.task.after_settle(self)
            return self.episode

    @property
    def time(self) -> float:
        return float(self.data.time)

    def set_time(self, time_s: float) -> None:
        """Set sim time (the cell keeps it monotonic across episodes)."""
        self.data.time = float(time_s)

    def step(self, duration: float | None = None, nsteps: int | None = None) -> None:
        if nsteps is None:
            nsteps = max(1, int(round((duration or 0.0) / self.model.opt.timestep)))
        with self.lock:
            for _ in range(nsteps):
                self.controller.apply(self.data.time)
                mujoco.mj_step(self.model, self.data)
                if self.task is not None:
                    self.task.on_step(self)

    def arm_q(self) -> np.ndarray:
        return self.data.qpos[self.arm_qadr].copy()

    def arm_qd(self) -> np.ndarray:
        return self.data.qvel[self.arm_dadr].copy()

    def finger_q(self) -> float:
        return float(self.data.qpos[self.finger_qadr])

    def finger_qd(self) -> float:
        return float(self.data.qvel[self.finger_dadr])

    def arm_effort(self) -> np.ndarray:
        return self.data.qfrc_actuator[self.arm_dadr].copy()

    def set_arm_ctrl(self, q) -> None:
        self.data.ctrl[self.arm_act] = q

    def set_gripper_ctrl(self, finger_pos: float) -> None:
        self.data.ctrl[self.grip_act] = float(np.clip(finger_pos / GRIPPER_CLOSED, 0.0, 1.0)) * GRIPPER_CTRL_MAX

    def tcp_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """(position, rotation matrix) of the TCP site in base_link."""
        return self.data.site_xpos[self.tcp_site].copy(), self.data.site_xmat[self.tcp_site].reshape(3, 3).copy()

    def tcp_pose_xyzw(self):
        p, R = self.tcp_pose()
        return p, quat_xyzw_from_matrix(R)

    def body_pose(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        b = self.model.body(name).id
        return self.data.xpos[b].copy(), self.data.xmat[b].reshape(3, 3).copy()

    def gripper_touching(self, body_name: str) -> tuple[bool, bool]:
        """(left pad touches, right pad touches) the given body."""
        bid = self.model.body(body_name).id
        left = right = False
        for i in range(self.data.ncon):
            c = self.data.contact[i]
            g1, g2 = c.geom1, c.geom2
            for ga, gb in ((g1, g2), (g2, g1)):
                if ga in self.pad_geoms and self.model.geom_bodyid[gb] == bid:
                    if ga in self.pad_geoms[:2]:
                        left = True
                    else:
                        right = True
        return left, right

    def move_obstacle(self, name: str, center) -> None:
        """Moves obstacle `name` (a static box) to `center` (base_link, m) at once: what the
        cameras see and what the robot collides with from the next step on (a box dropped into
        the workspace). Call with the world lock held."""
        gid = self.model.geom("obstacle/" + name).id
        self.model.geom_pos[gid] = np.asarray(center, dtype=np.float64)
        mujoco.mj_kinematics(self.model, self.data)

    def obstacle_contacts(self, name: str) -> list:
        """Names of the bodies touching obstacle `name` now (MuJoCo contacts)."""
        gid = self.model.geom("obstacle/" + name).id
        out = []
        for i in range(self.data.ncon):
            c = self.data.contact[i]
            if gid in (c.geom1, c.geom2):
                other = c.geom2 if c.geom1 == gid else c.geom1
                out.append(self.model.body(self.model.geom_bodyid[other]).name)
        return out

    def robot_obstacle_distance(self, name: str, distmax: float = 0.5) -> float:
        """Smallest distance between obstacle `name` and any collision geom of the arm or
        gripper now (m, capped at distmax; negative = penetration), via mj_geomDistance."""
        gid = self.model.geom("obstacle/" + name).id
        if not hasattr(self, "_robot_geoms"):
            m = self.model
            robot_bodies = {i for i in range(m.nbody) if m.body(i).name in ARM_BODIES or i in self.gripper_bodies}
            self._robot_geoms = [g for g in range(m.ngeom)
                                 if m.geom_bodyid[g] in robot_bodies and (m.geom_contype[g] or m.geom_conaffinity[g])]
        fromto = np.zeros(6)
        return min((mujoco.mj_geomDistance(self.model, self.data, gid, g, distmax, fromto) for g in self._robot_geoms),
                   default=distmax)

    # ------------------------------------------------------------------ kinematics
    def fk_tcp(self, q) -> tuple[np.ndarray, np.ndarray]:
        d = self._kin_data
        d.qpos[self.arm_qadr] = q
        mujoco.mj_kinematics(self.model, d)
        return d.site_xpos[self.tcp_site].copy(), d.site_xmat[self.tcp_site].reshape(3, 3).copy()

    def ik(self, pos, R, q_seed, iters: int = 200, tol_pos: float = 5e-4, tol_rot: float = 2e-3):
        """Damped least squares IK for the TCP site. Returns (q, ok)."""
        from .kinematics import rotation_error

        m, d = self.model, self._kin_data
        q = np.array(q_seed, dtype=np.float64)
        jacp = np.zeros((3, m.nv))
        jacr = np.zeros((3, m.nv))
        lam = 0.05
        lo, hi = self.arm_range[:, 0], self.arm_range[:, 1]
        for _ in range(iters):
            d.qpos[self.arm_qadr] = q
            mujoco.mj_kinematics(m, d)
            mujoco.mj_comPos(m, d)
            p = d.site_xpos[self.tcp_site]
            Rc = d.site_xmat[self.tcp_site].reshape(3, 3)
            ep = np.asarray(pos) - p
            er = rotation_error(np.asarray(R), Rc)
            if np.linalg.norm(ep) < tol_pos and np.linalg.norm(er) < tol_rot:
                return q, True
            mujoco.mj_jacSite(m, d, jacp, jacr, self.tcp_site)
            J = np.vstack([jacp[:, self.arm_dadr], jacr[:, self.arm_dadr]])
            e = np.concatenate([ep, er])
            dq = J.T @ np.linalg.solve(J @ J.T + lam**2 * np.eye(6), e)
            n = np.abs(dq).max()
            if n > 0.3:
                dq *= 0.3 / n
            q = np.clip(q + dq, lo, hi)
        d.qpos[self.arm_qadr] = q
        mujoco.mj_kinematics(m, d)
        ep = np.linalg.norm(np.asarray(pos) - d.site_xpos[self.tcp_site])
        er = np.linalg.norm(rotation_error(np.asarray(R), d.site_xmat[self.tcp_site].reshape(3, 3)))
        return q, bool(ep < 3e-3 and er < 1e-2)

    # ------------------------------------------------------------------ cameras
    def _renderer(self, cam: CameraSpec):
        if self._render_thread is not None and self._render_thread != threading.get_ident():
            raise RuntimeError("World.render_* must be called from the thread that rendered first (GL context)")
        self._render_thread = threading.get_ident()
        key = (cam.width, cam.height)
        r = self._renderers.get(key)
        if r is None:
            r = mujoco.Renderer(self.model, cam.height, cam.width)
            self._renderers[key] = r
        return r

    def close_renderers(self) -> None:
        """Free the GL renderers; call from the thread that rendered (its context is current there)."""
        for r in self._renderers.values():
            try:
                r.close()
            except Exception:
                pass
        self._renderers = {}
        self._render_thread = None

    def camera_intrinsics(self, cam: CameraSpec) -> tuple[float, float, float, float]:
        """(fx, fy, cx, cy) in pixels, OpenCV convention, pixel centres at integer + 0.5."""
        fy = 0.5 * cam.height / np.tan(np.deg2rad(cam.fovy) / 2)
        return fy, fy, cam.width / 2.0, cam.height / 2.0

    def camera_pose_cv(self, cam: CameraSpec) -> tuple[np.ndarray, np.ndarray]:
        """(position, R) of the camera's optical frame (x right, y down, z forward) in base_link."""
        cid = self.model.camera(cam.name).id
        R = self.data.cam_xmat[cid].reshape(3, 3) @ np.diag([1.0, -1.0, -1.0])
        return self.data.cam_xpos[cid].copy(), R

    def render_rgbd(self, cam: CameraSpec) -> tuple[np.ndarray, np.ndarray]:
        """(rgb uint8 HxWx3, depth float32 HxW metres along the optical axis; NaN = no return)."""
        return render_rgbd(self._renderer(cam), self.model, self.data, cam.name, lock=self.lock)

    def depth_to_optical_points(self, cam: CameraSpec, depth: np.ndarray) -> np.ndarray:
        """HxWx3 float64 points in the camera's optical frame (x right, y down, z forward; NaN
        where depth is NaN): pixel (v, u) back-projected with the pinhole intrinsics."""
        fx, fy, cx, cy = self.camera_intrinsics(cam)
        h, w = depth.shape
        u = np.arange(w, dtype=np.float64) + 0.5
        v = np.arange(h, dtype=np.float64) + 0.5
        x = (u[None, :] - cx) / fx * depth
        y = (v[:, None] - cy) / fy * depth
        return np.stack([x, y, depth.astype(np.float64)], axis=-1)

    def depth_to_points(self, cam: CameraSpec, depth: np.ndarray) -> np.ndarray:
        """HxWx3 float32 points in base_link (NaN where depth is NaN)."""
        pc = self.depth_to_optical_points(cam, depth)
        pos, R = self.camera_pose_cv(cam)
        pw = pc @ R.T + pos
        return pw.astype(np.float32)
