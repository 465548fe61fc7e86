"""Tasks: objects, seeded randomisation, instructions, success checks and scripted experts.

Every task builds its objects into the world spec once, re-randomises poses and colours on each
``reset(world, rng)``, and answers ``success(world)``. ``expert(world)`` plans the episode as a
list of ``Keyframe`` (TCP pose in base_link, gripper state to reach there, and whether the way
there needs collision avoidance), computed from the privileged state after the reset.
"""
from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from .kinematics import closest_symmetric_yaw, quat_xyzw_from_matrix, top_down, wrap_angle

# Named colours (RGB 0..1). Shades are jittered per episode.
COLORS = {
    "red": (0.85, 0.08, 0.08),
    "green": (0.10, 0.65, 0.15),
    "blue": (0.10, 0.25, 0.90),
    "yellow": (0.95, 0.85, 0.10),
    "purple": (0.55, 0.15, 0.75),
    "orange": (1.00, 0.50, 0.05),
}

WORKSPACE_X = (0.38, 0.62)
WORKSPACE_Y = (-0.22, 0.22)
BLOCK_HALF = 0.02
HOME_YAW = -np.pi / 2  # tool x axis at HOME_Q points along -y
SAFE_Z = 0.22  # TCP height for collision-avoiding detours
# Pad tips sit this far below the TCP along the tool axis when the gripper is closed.
FINGERTIP_BELOW_TCP = 0.021


@dataclass
class Keyframe:
    pos: np.ndarray  # (3,) TCP position, base_link, metres
    quat: np.ndarray  # (4,) TCP orientation, xyzw
    gripper_open: bool
    collision_avoidance: bool
    name: str = ""

    @staticmethod
    def top_down(pos, yaw, gripper_open, collision_avoidance, name=""):
        return Keyframe(np.asarray(pos, float), quat_xyzw_from_matrix(top_down(yaw)), bool(gripper_open),
                        bool(collision_avoidance), name)


def jitter_color(rng, name):
    c = np.clip(np.asarray(COLORS[name]) + rng.uniform(-0.05, 0.05, 3), 0, 1)
    return [*c, 1.0]


def sample_positions(rng, radii, x=WORKSPACE_X, y=WORKSPACE_Y, tries=5000):
    """Positions with clearance: objects i and j at least radii[i] + radii[j] apart."""
    for _ in range(50):
        pts = []
        for r in radii:
            for _ in range(tries):
                p = np.array([rng.uniform(*x), rng.uniform(*y)])
                if all(np.linalg.norm(p - q) >= r + rq for q, rq in zip(pts, radii)):
                    pts.append(p)
                    break
            else:
                break
        if len(pts) == len(radii):
            return pts
    raise RuntimeError("could not place objects")


# Clearance radii for placement: a block plus the open fingers around it, the bowl plus fingers.
R_BLOCK = 0.05
R_BOWL = 0.115
R_BUTTON = 0.06


def grasp_yaw(block_yaw):
    """Fingers close across two opposite faces; the 4-fold symmetric yaw closest to HOME_YAW."""
    return closest_symmetric_yaw(block_yaw, HOME_YAW, np.pi / 2)


def body_yaw(R):
    return float(np.arctan2(R[1, 0], R[0, 0]))


def _quat_wxyz_z(yaw):
    return [np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)]


# ---------------------------------------------------------------------------- object builders

def add_block(spec, name):
    b = spec.worldbody.add_body()
    b.name = name
    b.pos = [0.5, 0.0, BLOCK_HALF]
    j = b.add_freejoint()
    j.name = name + "_joint"
    g = b.add_geom()
    g.name = name + "_geom"
    g.type = mujoco.mjtGeom.mjGEOM_BOX
    g.size = [BLOCK_HALF] * 3
    g.mass = 0.05
    g.friction = [1.0, 0.01, 0.001]
    g.condim = 4
    g.rgba = [0.8, 0.1, 0.1, 1]
    return b


def add_bowl(spec, name="bowl", radius=0.08, height=0.045, n_walls=16):
    b = spec.worldbody.add_body()
    b.name = name
    g = b.add_geom()
    g.name = name + "_bottom"
    g.type = mujoco.mjtGeom.mjGEOM_CYLINDER
    g.size = [radius, 0.003, 0]
    g.pos = [0, 0, 0.003]
    g.rgba = [0.9, 0.9, 0.88, 1]
    seg = 2 * radius * np.tan(np.pi / n_walls) + 0.004
    for k in range(n_walls):
        a = 2 * np.pi * k / n_walls
        w = b.add_geom()
        w.name = f"{name}_wall{k}"
        w.type = mujoco.mjtGeom.mjGEOM_BOX
        w.size = [0.004, seg / 2, height / 2]
        w.pos = [radius * np.cos(a), radius * np.sin(a), height / 2]
        w.quat = _quat_wxyz_z(a)
        w.rgba = [0.9, 0.9, 0.88, 1]
    return b


BUTTON_CAP_REST_TOP = 0.03
BUTTON_PRESSED = -0.008


def add_button(spec, name):
    base = spec.worldbody.add_body()
    base.name = name
    g = base.add_geom()
    g.name = name + "_base"
    g.type = mujoco.mjtGeom.mjGEOM_CYLINDER
    g.size = [0.035, 0.005, 0]
    g.pos = [0, 0, 0.005]
    g.rgba = [0.2, 0.2, 0.2, 1]
    cap = base.add_body()
    cap.name = name + "_cap"
    cap.pos = [0, 0, 0.02]
    j = cap.add_joint()
    j.name = name + "_press"
    j.type = mujoco.mjtJoint.mjJNT_SLIDE
    j.axis = [0, 0, 1]
    j.range = [-0.012, 0.0]
    j.limited = mujoco.mjtLimited.mjLIMITED_TRUE
    j.stiffness = [200.0, 0.0, 0.0]
    j.springref = 0.005
    j.damping = [2.0, 0.0, 0.0]
    j.solref_limit = [0.005, 1.0]  # a hard stop at 12 mm (the default lets a press sink ~4 mm past it)
    c = cap.add_geom()
    c.name = name + "_cap_geom"
    c.type = mujoco.mjtGeom.mjGEOM_CYLINDER
    c.size = [0.022, 0.01, 0]
    c.mass = 0.02
    c.rgba = [0.8, 0.1, 0.1, 1]
    # The cap sinks into its housing. The base is welded to the world, so MuJoCo's parent-child
    # filter does not apply and, without this, every millimetre of travel is a millimetre of
    # penetration: ~33 N at the 8 mm threshold instead of the spring's 2.6 N, enough to bend the
    # arm's servos back ~6 mm, so that the pose a demonstration recorded while pressing no longer
    # pressed the button when commanded (docs/experiments.md, "The button's housing").
    # The table top is the housing's floor, 10 mm below the cap: the same holds for it past 10 mm.
    for other in (name, "table"):
        ex = spec.add_exclude()
        ex.bodyname1 = other
        ex.bodyname2 = name + "_cap"
    return base


CAB_HALF = (0.10, 0.13, 0.07)  # cabinet outer half sizes (x depth, y width, z height)
DRAWER_TRAVEL = 0.16
HANDLE_STANDOFF = 0.075
DRAWER_OPEN = 0.10


WALL = 0.01  # cabinet and chest wall thickness (m)
GREY = (0.75, 0.75, 0.72, 1)


def box(body, nm, size, pos, rgba=GREY, **kw):
    """A box geom on ``body`` (``size``: half extents)."""
    g = body.add_geom()
    g.name = nm
    g.type = mujoco.mjtGeom.mjGEOM_BOX
    g.size = list(size)
    g.pos = list(pos)
    g.rgba = list(rgba)
    for k, v in kw.items():
        setattr(g, k, v)
    return g


def carcass(spec, name, half):
    """A body with top, bottom, side and back walls (open at -x) of half extents ``half``."""
    hx, hy, hz = half
    t = WALL
    cab = spec.worldbody.add_body()
    cab.name = name
    box(cab, name + "_top", (hx, hy, t / 2), (0, 0, 2 * hz - t / 2))
    box(cab, name + "_bottom", (hx, hy, t / 2), (0, 0, t / 2))
    box(cab, name + "_left", (hx, t / 2, hz), (0, hy - t / 2, hz))
    box(cab, name + "_right", (hx, t / 2, hz), (0, -hy + t / 2, hz))
    box(cab, name + "_back", (t / 2, hy, hz), (hx - t / 2, 0, hz))
    return cab


def add_cabinet(spec, name="cabinet"):
    hx, hy, hz = CAB_HALF
    t = WALL
    cab = carcass(spec, name, (hx, hy, hz))
    dr = cab.add_body()
    dr.name = name + "_drawer"
    dr.pos = [0, 0, hz]
    j = dr.add_joint()
    j.name = name + "_slide"
    j.type = mujoco.mjtJoint.mjJNT_SLIDE
    j.axis = [-1, 0, 0]
    j.range = [0.0, DRAWER_TRAVEL]
    j.limited = mujoco.mjtLimited.mjLIMITED_TRUE
    j.damping = [4.0, 0.0, 0.0]
    j.frictionloss = 0.3
    ix, iy, iz = hx - t - 0.004, hy - t - 0.004, hz - t - 0.006
    front_rgba = [0.3, 0.5, 0.7, 1]
    # in front of the carcass
    box(dr, name + "_front", (0.006, hy - 0.002, hz - 0.003), (-hx - 0.006, 0, 0), front_rgba)
    box(dr, name + "_dbottom", (ix, iy, 0.004), (0.0, 0, -iz), mass=0.3)
    box(dr, name + "_dleft", (ix, 0.004, iz), (0.0, iy - 0.004, 0), mass=0.05)
    box(dr, name + "_dright", (ix, 0.004, iz), (0.0, -iy + 0.004, 0), mass=0.05)
    box(dr, name + "_dback", (0.004, iy, iz), (ix - 0.004, 0, 0), mass=0.05)
    hxp = -hx - 0.012 - HANDLE_STANDOFF
    metal = [0.55, 0.55, 0.58, 1]
    box(dr, name + "_handle", (0.007, 0.05, 0.007), (hxp, 0, 0), metal, friction=[1.0, 0.01, 0.001])
    for s in (-1, 1):
        box(dr, name + f"_standoff{s}", (HANDLE_STANDOFF / 2, 0.005, 0.006),
            (-hx - 0.012 - HANDLE_STANDOFF / 2, s * 0.045, 0), metal)
    return cab


# A chest of three drawers (open_named_drawer): drawer 0 at the bottom. Each drawer's handle
# stands off its front like the single drawer's; the handles sit in different lateral slots
# (shuffled per episode), so that a top-down grasp of a lower handle does not pass an upper one.
CHEST_HALF = (0.10, 0.15, 0.10)  # outer half sizes (x depth, y width, z height)
CHEST_DRAWERS = ("bottom", "middle", "top")
CHEST_SLOT = 0.06  # height of each drawer's slot
CHEST_HANDLE_SLOTS = (-0.10, 0.0, 0.10)  # lateral handle positions on a drawer front (cabinet y)
CHEST_HANDLE_HALF = 0.035  # half-length of a handle bar
CHEST_STANDOFF_Y = 0.028  # lateral offset of the bar's two standoffs from its centre
DRAWER_CLOSED_MAX = 0.03  # a drawer open by less counts as closed (open_named_drawer)


def chest_drawer_z(i):
    """Height of drawer i's centre (and handle) above the table."""
    return 0.01 + CHEST_SLOT * i + CHEST_SLOT / 2


def add_chest(spec, name="chest"):
    hx, hy, hz = CHEST_HALF
    t = WALL
    cab = carcass(spec, name, (hx, hy, hz))
    dh = CHEST_SLOT / 2 - 0.003  # drawer box half height: 6 mm between drawers
    ix, iy, iz = hx - t - 0.004, hy - t - 0.004, dh
    front_rgba = [0.3, 0.5, 0.7, 1]
    metal = [0.55, 0.55, 0.58, 1]
    for i, which in enumerate(CHEST_DRAWERS):
        dr = cab.add_body()
        dr.name = f"{name}_{which}"
        dr.pos = [0, 0, chest_drawer_z(i)]
        j = dr.add_joint()
        j.name = f"{name}_{which}_slide"
        j.type = mujoco.mjtJoint.mjJNT_SLIDE
        j.axis = [-1, 0, 0]
        j.range = [0.0, DRAWER_TRAVEL]
        j.limited = mujoco.mjtLimited.mjLIMITED_TRUE
        j.damping = [4.0, 0.0, 0.0]
        j.frictionloss = 0.3
        nm = f"{name}_{which}"
        box(dr, nm + "_front", (0.006, hy - 0.002, CHEST_SLOT / 2 - 0.002), (-hx - 0.006, 0, 0), front_rgba)
        box(dr, nm + "_dbottom", (ix, iy, 0.004), (0.0, 0, -iz + 0.004), mass=0.3)
        box(dr, nm + "_dleft", (ix, 0.004, iz), (0.0, iy - 0.004, 0), mass=0.05)
        box(dr, nm + "_dright", (ix, 0.004, iz), (0.0, -iy + 0.004, 0), mass=0.05)
        box(dr, nm + "_dback", (0.004, iy, iz), (ix - 0.004, 0, 0), mass=0.05)
        # The handle is a body of its own, welded to the drawer: its lateral slot is set per
        # episode through body_pos (moving geoms would leave their compiled bounding volumes).
        hb = dr.add_body()
        hb.name = nm + "_handle_body"
        hxp = -hx - 0.012 - HANDLE_STANDOFF
        box(hb, nm + "_handle", (0.007, CHEST_HANDLE_HALF, 0.007), (hxp, 0, 0), metal, friction=[1.0, 0.01, 0.001])
        for s in (-1, 1):
            box(hb, nm + f"_standoff{s}", (HANDLE_STANDOFF / 2, 0.005, 0.006),
                (-hx - 0.012 - HANDLE_STANDOFF / 2, s * CHEST_STANDOFF_Y, 0), metal)
    return cab


def set_free_pose(world, body, xy, z, yaw):
    m, d = world.model, world.data
    jid = m.body(body).jntadr[0]
    a = m.jnt_qposadr[jid]
    d.qpos[a : a + 3] = [xy[0], xy[1], z]
    d.qpos[a + 3 : a + 7] = _quat_wxyz_z(yaw)
    d.qvel[m.jnt_dofadr[jid] : m.jnt_dofadr[jid] + 6] = 0


def add_blocks(spec, n: int) -> list:
    """Blocks ``block0`` .. ``block{n-1}``; returns their names."""
    names = [f"block{i}" for i in range(n)]
    for b in names:
        add_block(spec, b)
    return names


def place_blocks(world, rng, blocks, colors, positions):
    """Each block on the table at its position with a random yaw and its colour (jittered)."""
    for b, c, p in zip(blocks, colors, positions):
        set_free_pose(world, b, p, BLOCK_HALF + 0.001, rng.uniform(-np.pi, np.pi))
        set_rgba(world, b + "_geom", jitter_color(rng, c))


def add_buttons(spec, n: int) -> list:
    """Buttons ``button0`` .. ``button{n-1}``; returns their names."""
    names = [f"button{i}" for i in range(n)]
    for b in names:
        add_button(spec, b)
    return names


def place_buttons(world, rng, buttons) -> list:
    """Draws a distinct colour and a table position for each button and puts it there; returns
    the colours, in button order."""
    colors = list(rng.choice(list(COLORS), len(buttons), replace=False))
    pts = sample_positions(rng, [R_BUTTON] * len(buttons))
    for b, c, p in zip(buttons, colors, pts):
        set_static_pose(world, b, p, 0.0)
        set_rgba(world, b + "_cap_geom", jitter_color(rng, c))
    return colors


def set_static_pose(world, body, xy, yaw, z=0.0):
    b = world.model.body(body).id
    world.model.body_pos[b] = [xy[0], xy[1], z]
    world.model.body_quat[b] = _quat_wxyz_z(yaw)


def set_rgba(world, geom, rgba):
    world.model.geom_rgba[world.model.geom(geom).id] = rgba


def set_bowl_rgba(world, bowl, rgba):
    """Colour a bowl's bottom and every wall."""
    m = world.model
    prefix = bowl + "_wall"
    for g in range(m.ngeom):
        n = m.geom(g).name
        if n == bowl + "_bottom" or (n.startswith(prefix) and n[len(prefix):].isdigit()):
            m.geom_rgba[g] = rgba


# ---------------------------------------------------------------------------- tasks

class Task:
    name = ""
    #: Fixed place of the task in evaluation scene seeds (scripts/evaluate.py ``episode_seed``):
    #: the five base tasks keep the indices they had in the sorted task list, later tasks follow,
    #: so that adding a task changes no existing task's evaluation scenes.
    seed_index: int = -1
    templates: tuple = ()
    max_keyframes = 10
    #: How many different instructed targets one scene offers (see ``variant``); 1 where the
    #: instruction does not pick an object.
    n_variants = 1
    #: Which of them ``reset`` instructs: 0 is the seed's own draw, v > 0 shifts the drawn target
    #: index by v (mod the object count) after every random draw is made, so that the layout,
    #: colours, template and sensor noise of a seed stay the same and only the named object
    #: changes. Demonstrations recorded this way take away the shortcut "this arrangement → that
    #: object" (see docs/experiments.md). open_drawer, which names nothing, mirrors its scene instead.
    variant = 0

    def build(self, world, spec):
        raise NotImplementedError

    def reset(self, world, rng) -> dict:
        raise NotImplementedError

    def after_settle(self, world):
        pass

    def on_step(self, world):
        pass

    def success(self, world) -> bool:
        raise NotImplementedError

    def expert(self, world, rng=None) -> list:
        raise NotImplementedError

    #: Held-out wordings used instead of ``templates`` (``sim.heldout.use_heldout``), in turn.
    heldout: tuple = ()
    heldout_next = 0
    #: Extra training wordings drawn with ``templates`` by ``wording_rng``
    #: (``sim.extra_wordings.use_extra_wordings``).
    extra_wordings: tuple = ()
    wording_rng = None

    def instruction(self, rng, **kw):
        template = self.templates[rng.integers(len(self.templates))]
        if self.extra_wordings:
            choices = self.templates + self.extra_wordings
            template = choices[self.wording_rng.integers(len(choices))]
        if self.heldout:
            template = self.heldout[self.heldout_next % len(self.heldout)]
            self.heldout_next += 1
        return template.format(**kw)

    # shared expert pieces
    @staticmethod
    def block_grasp_keyframes(world, block, lift_z=0.15, pregrasp_z=0.12):
        p, R = world.body_pose(block)
        yaw = grasp_yaw(body_yaw(R))
        gz = p[2] + 0.005
        return [
            Keyframe.top_down([p[0], p[1], pregrasp_z], yaw, True, True, "pregrasp"),
            Keyframe.top_down([p[0], p[1], gz], yaw, False, False, "grasp"),
            Keyframe.top_down([p[0], p[1], lift_z], yaw, False, False, "lift"),
        ], yaw


class PickPlaceBowl(Task):
    name = "pick_place_bowl"
    seed_index = 2
    templates = (
        "put the {c} block in the bowl",
        "place the {c} block into the bowl",
        "pick up the {c} block and drop it in the bowl",
        "move the {c} cube to the bowl",
    )
    n_blocks = 3
    n_variants = 3
    max_keyframes = 8

    def build(self, world, spec):
        self.blocks = add_blocks(spec, self.n_blocks)
        add_bowl(spec)

    def reset(self, world, rng):
        colors = list(rng.choice(list(COLORS), self.n_blocks, replace=False))
        pts = sample_positions(rng, [R_BOWL] + [R_BLOCK] * self.n_blocks)
        set_static_pose(world, "bowl", pts[0], 0.0)
        place_blocks(world, rng, self.blocks, colors, pts[1:])
        k = (int(rng.integers(self.n_blocks)) + self.variant) % self.n_blocks
        self.target = self.blocks[k]
        return {"task": self.name, "instruction": self.instruction(rng, c=colors[k]), "target": self.target,
                "colors": dict(zip(self.blocks, colors))}

    def success(self, world):
        p, _ = world.body_pose(self.target)
        c, _ = world.body_pose("bowl")
        inside = np.linalg.norm(p[:2] - c[:2]) < 0.07 and p[2] < 0.05
        held = any(world.gripper_touching(self.target))
        return bool(inside and not held)

    def expert(self, world, rng=None):
        kfs, yaw = self.block_grasp_keyframes(world, self.target)
        c, _ = world.body_pose("bowl")
        kfs += [
            Keyframe.top_down([c[0], c[1], 0.15], yaw, False, True, "above_bowl"),
            Keyframe.top_down([c[0], c[1], 0.10], yaw, True, False, "release"),
            Keyframe.top_down([c[0], c[1], 0.18], yaw, True, False, "retreat"),
        ]
        return kfs


class Stack(Task):
    name = "stack_blocks"
    seed_index = 4
    templates = (
        "stack the {a} block on the {b} block",
        "put the {a} block on top of the {b} block",
        "place the {a} cube onto the {b} cube",
        "stack {a} on {b}",
    )
    n_blocks = 3
    #: Variants 0-2: the drawn (top, bottom) pair rotated through the three blocks; 3-5: the
    #: same three pairs with top and bottom swapped, so that "red on blue" and "blue on red"
    #: share a layout and only the word order tells them apart.
    n_variants = 6
    max_keyframes = 8

    def build(self, world, spec):
        self.blocks = add_blocks(spec, self.n_blocks)

    def reset(self, world, rng):
        colors = list(rng.choice(list(COLORS), self.n_blocks, replace=False))
        pts = sample_positions(rng, [R_BLOCK] * self.n_blocks)
        place_blocks(world, rng, self.blocks, colors, pts)
        i, j = ((int(x) + self.variant % self.n_blocks) % self.n_blocks
                for x in rng.choice(self.n_blocks, 2, replace=False))
        if self.variant >= self.n_blocks:
            i, j = j, i
        self.top, self.bottom = self.blocks[i], self.blocks[j]
        return {
            "task": self.name,
            "instruction": self.instruction(rng, a=colors[i], b=colors[j]),
            "top": self.top,
            "bottom": self.bottom,
            "colors": dict(zip(self.blocks, colors)),
        }

    def success(self, world):
        pt, _ = world.body_pose(self.top)
        pb, _ = world.body_pose(self.bottom)
        ok = np.linalg.norm(pt[:2] - pb[:2]) < 0.02 and 0.035 < pt[2] - pb[2] < 0.045 and pb[2] < 0.025
        return bool(ok and not any(world.gripper_touching(self.top)))

    def expert(self, world, rng=None):
        kfs, yaw = self.block_grasp_keyframes(world, self.top)
        pb, Rb = world.body_pose(self.bottom)
        # Align the carried block's faces with the bottom block's (4-fold symmetric).
        yaw_place = closest_symmetric_yaw(body_yaw(Rb), yaw, np.pi / 2)
        place_z = pb[2] + BLOCK_HALF + BLOCK_HALF + 0.005 + 0.004
        kfs += [
            Keyframe.top_down([pb[0], pb[1], 0.15], yaw_place, False, True, "above_bottom"),
            Keyframe.top_down([pb[0], pb[1], place_z], yaw_place, True, False, "release"),
            Keyframe.top_down([pb[0], pb[1], 0.18], yaw_place, True, False, "retreat"),
        ]
        return kfs


class PressButton(Task):
    name = "press_button"
    seed_index = 3
    templates = (
        "press the {c} button",
        "push the {c} button",
        "push down the {c} button",
        "hit the {c} button",
    )
    n_buttons = 3
    n_variants = 3
    max_keyframes = 6

    def build(self, world, spec):
        self.buttons = add_buttons(spec, self.n_buttons)

    def reset(self, world, rng):
        colors = place_buttons(world, rng, self.buttons)
        k = (int(rng.integers(self.n_buttons)) + self.variant) % self.n_buttons
        self.target = self.buttons[k]
        self.pressed = {b: False for b in self.buttons}
        self._jadr = {b: world.model.jnt_qposadr[world.model.joint(b + "_press").id] for b in self.buttons}
        return {"task": self.name, "instruction": self.instruction(rng, c=colors[k]), "target": self.target,
                "colors": dict(zip(self.buttons, colors))}

    def after_settle(self, world):
        self.pressed = {b: False for b in self.buttons}

    def on_step(self, world):
        for b, a in self._jadr.items():
            if world.data.qpos[a] < BUTTON_PRESSED:
                self.pressed[b] = True

    def success(self, world):
        return bool(self.pressed[self.target] and sum(self.pressed.values()) == 1)

    def expert(self, world, rng=None):
        p, _ = world.body_pose(self.target)
        top = BUTTON_CAP_REST_TOP
        press_z = top + FINGERTIP_BELOW_TCP - 0.016  # 4 mm past the 12 mm stop: the servos give ~3 mm against it
        return [
            Keyframe.top_down([p[0], p[1], top + 0.08], HOME_YAW, False, True, "above_button"),
            Keyframe.top_down([p[0], p[1], press_z], HOME_YAW, False, False, "press"),
            Keyframe.top_down([p[0], p[1], top + 0.08], HOME_YAW, False, False, "release"),
        ]


class OpenDrawer(Task):
    name = "open_drawer"
    seed_index = 0
    templates = (
        "open the drawer",
        "pull the drawer open",
        "slide the drawer out",
        "pull out the drawer",
    )
    max_keyframes = 6
    #: No object to name: variant 1 is the seed's scene mirrored, the cabinet on the other side
    #: of the table (same distances, angles, colour and template). Random draws put the cabinet
    #: on one side 15 times in the 20 training seeds; recording both variants balances the two
    #: pull directions (docs/experiments.md, "The drawer's two sides").
    n_variants = 2

    def build(self, world, spec):
        add_cabinet(spec)

    def reset(self, world, rng):
        # The cabinet stands to one side, its drawer facing the middle of the table and turned
        # towards the camera, so that both the robot and the front camera see the drawer front.
        side = 1 if rng.uniform() < 0.5 else -1
        if self.variant == 1:
            side = -side  # after the draw, so that every later draw is the seed's own
        xy = np.array([rng.uniform(0.50, 0.60), side * rng.uniform(0.17, 0.23)])
        normal = -side * np.pi / 2 + side * rng.uniform(0.25, 0.6)  # drawer front normal angle
        yaw = wrap_angle(normal + np.pi)  # the cabinet's -x axis is the front normal
        set_static_pose(world, "cabinet", xy, yaw)
        self.yaw = yaw
        cname = list(COLORS)[int(rng.integers(len(COLORS)))]
        set_rgba(world, "cabinet_front", jitter_color(rng, cname))
        self._jadr = world.model.jnt_qposadr[world.model.joint("cabinet_slide").id]
        return {"task": self.name, "instruction": self.instruction(rng), "cabinet_yaw": yaw}

    def opening(self, world):
        return float(world.data.qpos[self._jadr])

    def success(self, world):
        return self.opening(world) > DRAWER_OPEN

    def expert(self, world, rng=None):
        hid = world.model.geom("cabinet_handle").id
        h = world.data.geom_xpos[hid].copy()
        pull = -np.array([np.cos(self.yaw), np.sin(self.yaw), 0.0])  # drawer opens along -x_cabinet
        # Fingers close along the pull axis, across the handle bar.
        yaw = closest_symmetric_yaw(self.yaw, HOME_YAW, np.pi)
        pulled = h + 0.14 * pull
        return [
            Keyframe.top_down([h[0], h[1], h[2] + 0.10], yaw, True, True, "above_handle"),
            Keyframe.top_down(h + [0, 0, 0.002], yaw, False, False, "grasp_handle"),
            Keyframe.top_down(pulled + [0, 0, 0.002], yaw, False, False, "pull"),
            Keyframe.top_down(pulled + [0, 0, 0.002], yaw, True, False, "release"),
            Keyframe.top_down(pulled + [0, 0, 0.10], yaw, True, False, "retreat"),
        ]


class PickAny(Task):
    """Two equally valid answers: two blocks share the named colour."""

    name = "pick_any_block"
    seed_index = 1
    templates = (
        "pick up a {c} block",
        "lift one of the {c} blocks",
        "grab a {c} cube",
        "pick any {c} block",
    )
    max_keyframes = 6

    def build(self, world, spec):
        self.blocks = [f"block{i}" for i in range(4)]
        for b in self.blocks:
            add_block(spec, b)

    def reset(self, world, rng):
        names = list(rng.choice(list(COLORS), 3, replace=False))
        colors = [names[0], names[0], names[1], names[2]]
        pts = sample_positions(rng, [R_BLOCK] * 4)
        place_blocks(world, rng, self.blocks, colors, pts)
        self.targets = self.blocks[:2]
        self.choice = self.targets[int(rng.integers(2))]
        return {"task": self.name, "instruction": self.instruction(rng, c=names[0]), "targets": list(self.targets),
                "colors": dict(zip(self.blocks, colors))}

    def lifted(self, world, b):
        p, _ = world.body_pose(b)
        left, right = world.gripper_touching(b)
        return p[2] > 0.08 and left and right

    def success(self, world):
        return bool(any(self.lifted(world, b) for b in self.targets)
                    and not any(self.lifted(world, b) for b in self.blocks[2:]))

    def expert(self, world, rng=None):
        kfs, _ = self.block_grasp_keyframes(world, self.choice)
        return kfs


# ---------------------------------------------------------------------------- harder tasks
# Multi-step memory (an order to keep across actions) and precise grounding (two colour words
# bound to two nouns, a drawer named by its height). The shipped policy is trained on the five
# tasks above (BASE_TASKS); these are for evaluation.


class StackThree(Task):
    """Three named blocks in a named order on the table, a fourth block as a distractor."""

    name = "stack_three"
    seed_index = 5
    templates = (
        "put the {middle} block on the {bottom} block and the {top} block on top",
        "stack the {middle} block on the {bottom} block, then the {top} block on the {middle} block",
        "build a tower of the {bottom} block, then the {middle} block, then the {top} block",
        "place the {middle} cube onto the {bottom} cube, then put the {top} cube on top of them",
    )
    n_blocks = 4
    #: Variant v shifts the three drawn roles (bottom, middle, top) by v through the four blocks.
    n_variants = 4
    max_keyframes = 14

    def build(self, world, spec):
        self.blocks = add_blocks(spec, self.n_blocks)

    def reset(self, world, rng):
        colors = list(rng.choice(list(COLORS), self.n_blocks, replace=False))
        pts = sample_positions(rng, [R_BLOCK] * self.n_blocks)
        place_blocks(world, rng, self.blocks, colors, pts)
        i, j, k = ((int(x) + self.variant) % self.n_blocks for x in rng.choice(self.n_blocks, 3, replace=False))
        self.bottom, self.middle, self.top = self.blocks[i], self.blocks[j], self.blocks[k]
        return {
            "task": self.name,
            "instruction": self.instruction(rng, bottom=colors[i], middle=colors[j], top=colors[k]),
            "bottom": self.bottom,
            "middle": self.middle,
            "top": self.top,
            "colors": dict(zip(self.blocks, colors)),
        }

    @staticmethod
    def on_block(world, upper, lower):
        pu, _ = world.body_pose(upper)
        pl, _ = world.body_pose(lower)
        return bool(np.linalg.norm(pu[:2] - pl[:2]) < 0.02 and 0.035 < pu[2] - pl[2] < 0.045)

    def success(self, world):
        pb, _ = world.body_pose(self.bottom)
        others = [b for b in self.blocks if b not in (self.bottom, self.middle, self.top)]
        ok = (pb[2] < 0.025 and self.on_block(world, self.middle, self.bottom)
              and self.on_block(world, self.top, self.middle)
              and all(world.body_pose(b)[0][2] < 0.03 for b in others))
        return bool(ok and not any(world.gripper_touching(self.top)))

    def expert(self, world, rng=None):
        pb, Rb = world.body_pose(self.bottom)
        kfs = []
        for block, level, name in ((self.middle, 1, "middle"), (self.top, 2, "top")):
            grasp, yaw = self.block_grasp_keyframes(world, block)
            for kf in grasp:
                kf.name = f"{kf.name}_{name}"
            # Faces aligned with the bottom block's (4-fold symmetric); the middle block is put
            # down aligned with it, so the top one is aligned with both.
            yaw_place = closest_symmetric_yaw(body_yaw(Rb), yaw, np.pi / 2)
            place_z = pb[2] + 2 * level * BLOCK_HALF + 0.005 + 0.004
            kfs += grasp + [
                Keyframe.top_down([pb[0], pb[1], place_z + 0.08], yaw_place, False, True, f"above_stack_{name}"),
                Keyframe.top_down([pb[0], pb[1], place_z], yaw_place, True, False, f"release_{name}"),
                Keyframe.top_down([pb[0], pb[1], place_z + 0.10], yaw_place, True, False, f"retreat_{name}"),
            ]
        return kfs


RELEASE_ABOVE_CAP_M = 0.12  # press_two_buttons' release height over the cap: 4 cm over its approach


class PressTwoButtons(Task):
    """Two named buttons in a named order; the third is not to be pressed."""

    name = "press_two_buttons"
    seed_index = 6
    templates = (
        "press the {first} button, then the {second} one",
        "push the {first} button and then the {second} button",
        "first press the {first} button, then press the {second} button",
        "hit the {first} button followed by the {second} button",
    )
    n_buttons = 3
    #: Variants 0-2: the drawn (first, second) pair rotated through the three buttons; 3-5: the
    #: same pairs in the other order, so that only the word order tells them apart.
    n_variants = 6
    max_keyframes = 9

    def build(self, world, spec):
        self.buttons = add_buttons(spec, self.n_buttons)

    def reset(self, world, rng):
        colors = place_buttons(world, rng, self.buttons)
        i, j = ((int(x) + self.variant % self.n_buttons) % self.n_buttons
                for x in rng.choice(self.n_buttons, 2, replace=False))
        if self.variant >= self.n_buttons:
            i, j = j, i
        self.first, self.second = self.buttons[i], self.buttons[j]
        self.order = []
        self._jadr = {b: world.model.jnt_qposadr[world.model.joint(b + "_press").id] for b in self.buttons}
        return {"task": self.name, "instruction": self.instruction(rng, first=colors[i], second=colors[j]),
                "first": self.first, "second": self.second, "colors": dict(zip(self.buttons, colors))}

    def after_settle(self, world):
        self.order = []

    def on_step(self, world):
        for b, a in self._jadr.items():
            if world.data.qpos[a] < BUTTON_PRESSED and b not in self.order:
                self.order.append(b)

    def success(self, world):
        """The two named buttons were pressed, in that order, and no other button was."""
        return self.order == [self.first, self.second]

    def expert(self, world, rng=None):
        """Above, press and release each button in turn. The release rises 4 cm higher than the
        approach: a policy that sees only the current cloud and TCP (the button springs back)
        could not otherwise tell "above the first button, about to press it" from "the first
        button pressed, go to the second"."""
        top = BUTTON_CAP_REST_TOP
        press_z = top + FINGERTIP_BELOW_TCP - 0.016  # as PressButton's
        kfs = []
        for b, name in ((self.first, "first"), (self.second, "second")):
            p, _ = world.body_pose(b)
            kfs += [
                Keyframe.top_down([p[0], p[1], top + 0.08], HOME_YAW, False, True, f"above_{name}"),
                Keyframe.top_down([p[0], p[1], press_z], HOME_YAW, False, False, f"press_{name}"),
                Keyframe.top_down([p[0], p[1], top + RELEASE_ABOVE_CAP_M], HOME_YAW, False, False,
                                  f"release_{name}"),
            ]
        return kfs


SMALL_BOWL_RADIUS = 0.07
R_SMALL_BOWL = 0.105


class BlockInNamedBowl(Task):
    """Two bowls of different colours and three blocks: the named block into the bowl of the
    named colour. Bowl colours are drawn apart from the blocks' (a bowl may share a block's
    colour), so each colour word has to be bound to its noun."""

    name = "block_in_named_bowl"
    seed_index = 7
    templates = (
        "put the {c} block in the {d} bowl",
        "place the {c} block into the {d} bowl",
        "pick up the {c} block and drop it in the {d} bowl",
        "move the {c} cube to the {d} bowl",
    )
    n_blocks = 3
    n_bowls = 2
    #: Variants 0-2: the drawn block rotated through the three; 3-5: the same with the other bowl.
    n_variants = 6
    max_keyframes = 8

    def build(self, world, spec):
        self.blocks = [f"block{i}" for i in range(self.n_blocks)]
        self.bowls = [f"bowl{i}" for i in range(self.n_bowls)]
        for b in self.blocks:
            add_block(spec, b)
        for b in self.bowls:
            add_bowl(spec, b, radius=SMALL_BOWL_RADIUS)

    def reset(self, world, rng):
        colors = list(rng.choice(list(COLORS), self.n_blocks, replace=False))
        bowl_colors = list(rng.choice(list(COLORS), self.n_bowls, replace=False))
        pts = sample_positions(rng, [R_SMALL_BOWL] * self.n_bowls + [R_BLOCK] * self.n_blocks)
        for b, c, p in zip(self.bowls, bowl_colors, pts):
            set_static_pose(world, b, p, 0.0)
            set_bowl_rgba(world, b, jitter_color(rng, c))
        place_blocks(world, rng, self.blocks, colors, pts[self.n_bowls:])
        k = (int(rng.integers(self.n_blocks)) + self.variant) % self.n_blocks
        j = (int(rng.integers(self.n_bowls)) + self.variant // self.n_blocks) % self.n_bowls
        self.target, self.bowl = self.blocks[k], self.bowls[j]
        return {"task": self.name, "instruction": self.instruction(rng, c=colors[k], d=bowl_colors[j]),
                "target": self.target, "bowl": self.bowl,
                "colors": {**dict(zip(self.blocks, colors)), **dict(zip(self.bowls, bowl_colors))}}

    def in_bowl(self, world, block, bowl):
        p, _ = world.body_pose(block)
        c, _ = world.body_pose(bowl)
        return bool(np.linalg.norm(p[:2] - c[:2]) < SMALL_BOWL_RADIUS - 0.01 and p[2] < 0.05)

    def success(self, world):
        """The named block in the named bowl, let go of, and no other block in a bowl."""
        others = [b for b in self.blocks if b != self.target]
        return bool(self.in_bowl(world, self.target, self.bowl)
                    and not any(self.in_bowl(world, b, w) for b in others for w in self.bowls)
                    and not any(world.gripper_touching(self.target)))

    def expert(self, world, rng=None):
        kfs, yaw = self.block_grasp_keyframes(world, self.target)
        c, _ = world.body_pose(self.bowl)
        kfs += [
            Keyframe.top_down([c[0], c[1], 0.15], yaw, False, True, "above_bowl"),
            Keyframe.top_down([c[0], c[1], 0.10], yaw, True, False, "release"),
            Keyframe.top_down([c[0], c[1], 0.18], yaw, True, False, "retreat"),
        ]
        return kfs


class OpenNamedDrawer(Task):
    """A chest of three drawers: open the one named by its height (top, middle, bottom) and leave
    the other two closed."""

    name = "open_named_drawer"
    seed_index = 8
    templates = (
        "open the {drawer} drawer",
        "pull the {drawer} drawer open",
        "slide out the {drawer} drawer",
        "pull out the {drawer} drawer of the cabinet",
    )
    #: Variant v names the drawer v places up from the drawn one (same chest, same handle slots).
    n_variants = 3
    max_keyframes = 6

    def build(self, world, spec):
        add_chest(spec)
        self.drawers = [f"chest_{w}" for w in CHEST_DRAWERS]

    def reset(self, world, rng):
        # Placed as open_drawer's cabinet: to one side, its front facing the middle of the table
        # and turned towards the camera.
        side = 1 if rng.uniform() < 0.5 else -1
        xy = np.array([rng.uniform(0.50, 0.60), side * rng.uniform(0.18, 0.24)])
        normal = -side * np.pi / 2 + side * rng.uniform(0.25, 0.6)
        yaw = wrap_angle(normal + np.pi)
        set_static_pose(world, "chest", xy, yaw)
        self.yaw = yaw
        cname = list(COLORS)[int(rng.integers(len(COLORS)))]
        rgba = jitter_color(rng, cname)
        slots = rng.permutation(len(CHEST_HANDLE_SLOTS))
        m = world.model
        for d, slot in zip(self.drawers, slots):
            set_rgba(world, d + "_front", rgba)
            m.body_pos[m.body(d + "_handle_body").id] = [0.0, CHEST_HANDLE_SLOTS[slot], 0.0]
        k = (int(rng.integers(len(self.drawers))) + self.variant) % len(self.drawers)
        self.target = self.drawers[k]
        self._jadr = {d: m.jnt_qposadr[m.joint(d + "_slide").id] for d in self.drawers}
        return {"task": self.name, "instruction": self.instruction(rng, drawer=CHEST_DRAWERS[k]),
                "target": self.target, "cabinet_yaw": yaw, "colors": {"chest": cname},
                "handle_slots": {d: float(CHEST_HANDLE_SLOTS[s]) for d, s in zip(self.drawers, slots)}}

    def openings(self, world):
        return {d: float(world.data.qpos[a]) for d, a in self._jadr.items()}

    def opening(self, world):
        return self.openings(world)[self.target]

    def success(self, world):
        """The named drawer open past DRAWER_OPEN, the others under DRAWER_CLOSED_MAX."""
        o = self.openings(world)
        return bool(o[self.target] > DRAWER_OPEN
                    and all(v < DRAWER_CLOSED_MAX for d, v in o.items() if d != self.target))

    def expert(self, world, rng=None):
        hid = world.model.geom(self.target + "_handle").id
        h = world.data.geom_xpos[hid].copy()
        pull = -np.array([np.cos(self.yaw), np.sin(self.yaw), 0.0])
        yaw = closest_symmetric_yaw(self.yaw, HOME_YAW, np.pi)
        pulled = h + 0.14 * pull
        return [
            Keyframe.top_down([h[0], h[1], h[2] + 0.10], yaw, True, True, "above_handle"),
            Keyframe.top_down(h + [0, 0, 0.002], yaw, False, False, "grasp_handle"),
            Keyframe.top_down(pulled + [0, 0, 0.002], yaw, False, False, "pull"),
            Keyframe.top_down(pulled + [0, 0, 0.002], yaw, True, False, "release"),
            Keyframe.top_down(pulled + [0, 0, 0.10], yaw, True, False, "retreat"),
        ]


TASKS = {t.name: t for t in (PickPlaceBowl, PressButton, Stack, OpenDrawer, PickAny,
                             StackThree, PressTwoButtons, BlockInNamedBowl, OpenNamedDrawer)}
#: The five tasks the shipped sim policy is trained on (scripts/train_sim_policy.sh), and the
#: default of scripts/evaluate.py --tasks.
BASE_TASKS = ("open_drawer", "pick_any_block", "pick_place_bowl", "press_button", "stack_blocks")


def make_task(name):
    if name not in TASKS:
        raise KeyError(f"unknown task {name!r}; known: {', '.join(TASKS)}")
    return TASKS[name]()
