"""Joint-space controller of the simulated arm and gripper.

The arm's Menagerie actuators are position servos; the controller feeds them a reference
q_ref(t) from a queue of motions, evaluated at every physics step (sim time):
  * ``Spline``: piecewise cubic Hermite through joint waypoints (a JointTrajectory, a straight
    joint-space move with zero end velocities, or a detour through via points);
  * ``GripperMove``: sets the gripper servo target and waits until the fingers stop;
  * ``Settle``: holds until the arm is at rest (joint speeds and tracking error small).
``trajectory`` replaces whatever the arm was doing (ros2_control JTC semantics); everything
else is queued.
"""
from __future__ import annotations

from collections import deque

import numpy as np

V_MAX = 1.0  # rad/s, peak joint speed of generated moves
MIN_MOVE_TIME = 0.5


def hermite(t, t0, t1, p0, p1, v0, v1):
    """Cubic Hermite position and velocity at t."""
    h = t1 - t0
    s = np.clip((t - t0) / h, 0.0, 1.0)
    h00 = 2 * s**3 - 3 * s**2 + 1
    h10 = s**3 - 2 * s**2 + s
    h01 = -2 * s**3 + 3 * s**2
    h11 = s**3 - s**2
    p = h00 * p0 + h10 * h * v0 + h01 * p1 + h11 * h * v1
    d00 = (6 * s**2 - 6 * s) / h
    d10 = 3 * s**2 - 4 * s + 1
    d01 = (-6 * s**2 + 6 * s) / h
    d11 = 3 * s**2 - 2 * s
    v = d00 * p0 + d10 * v0 + d01 * p1 + d11 * v1
    return p, v


class Spline:
    """Knots at relative times (first = 0, the reference at start time)."""

    kind = "arm"

    def __init__(self, times, positions, velocities=None, start_time=None, prepend_current=True):
        self.rel_times = np.asarray(times, dtype=np.float64)
        self.positions = np.asarray(positions, dtype=np.float64)
        self.velocities = None if velocities is None else np.asarray(velocities, dtype=np.float64)
        self.start_time = start_time
        self.prepend_current = prepend_current
        self.t = None

    def start(self, t, ctl):
        t0 = t if self.start_time is None else max(t, self.start_time)
        times = list(self.rel_times + t0)
        pos = list(self.positions)
        vel = None if self.velocities is None else list(self.velocities)
        if self.prepend_current and (len(times) == 0 or times[0] > t + 1e-9):
            # Start from the current reference; hold it until a future start time (JTC).
            times.insert(0, t0)
            pos.insert(0, ctl.q_ref.copy())
            if vel is not None:
                vel.insert(0, np.zeros(6))
            if t0 > t + 1e-9:
                times.insert(0, t)
                pos.insert(0, ctl.q_ref.copy())
                if vel is not None:
                    vel.insert(0, np.zeros(6))
        self.t = np.asarray(times)
        self.p = np.asarray(pos)
        if vel is None:
            # Via-point velocities: zero at the ends, mean of adjacent slopes inside (smooth
            # pass-through instead of a stop at each via point).
            n = len(self.t)
            v = np.zeros((n, 6))
            for i in range(1, n - 1):
                s0 = (self.p[i] - self.p[i - 1]) / max(self.t[i] - self.t[i - 1], 1e-9)
                s1 = (self.p[i + 1] - self.p[i]) / max(self.t[i + 1] - self.t[i], 1e-9)
                v[i] = np.where(np.sign(s0) == np.sign(s1), 0.5 * (s0 + s1), 0.0)
            self.v = v
        else:
            self.v = np.asarray(vel)

    def update(self, t, ctl):
        if len(self.t) == 1 or t >= self.t[-1]:
            ctl.q_ref = self.p[-1].copy()
            ctl.qd_ref = np.zeros(6)
            return True
        i = int(np.searchsorted(self.t, t, side="right") - 1)
        i = min(max(i, 0), len(self.t) - 2)
        if t < self.t[0]:
            return False
        ctl.q_ref, ctl.qd_ref = hermite(t, self.t[i], self.t[i + 1], self.p[i], self.p[i + 1], self.v[i], self.v[i + 1])
        return False

    @property
    def end_q(self):
        return self.positions[-1]


class GripperMove:
    kind = "gripper"

    def __init__(self, target, min_time=0.15, max_time=1.5):
        self.target = float(target)
        self.min_time = min_time
        self.max_time = max_time

    def start(self, t, ctl):
        self.t0 = t
        ctl.finger_ref = self.target
        self.still = 0

    def update(self, t, ctl):
        el = t - self.t0
        if abs(ctl.world.finger_qd()) < 0.02:
            self.still += 1
        else:
            self.still = 0
        return el >= self.max_time or (el >= self.min_time and self.still >= 25)


class Settle:
    kind = "arm"

    def __init__(self, dwell=0.15, max_time=2.0, qd_tol=0.005, err_tol=0.01):
        self.dwell, self.max_time, self.qd_tol, self.err_tol = dwell, max_time, qd_tol, err_tol

    def start(self, t, ctl):
        self.t0 = t
        self.rest_since = None

    def update(self, t, ctl):
        w = ctl.world
        rest = np.abs(w.arm_qd()).max() < self.qd_tol and np.abs(w.arm_q() - ctl.q_ref).max() < self.err_tol
        if rest:
            if self.rest_since is None:
                self.rest_since = t
        else:
            self.rest_since = None
        if self.rest_since is not None and t - self.rest_since >= self.dwell:
            return True
        return t - self.t0 >= self.max_time


class Controller:
    def __init__(self, world):
        self.world = world
        # The world's arm servos: force = kp*(ctrl - q) - kv*qd (World: the Menagerie actuators;
        # RobosuiteWorld: a computed-torque law of that form). Commanding
        # ctrl = q_ref + (kv/kp)*qd_ref makes that a PD law with velocity feed-forward.
        self.kv_over_kp = world.servo_kv_over_kp
        self.reset(np.zeros(6))

    def reset(self, q):
        self.q_ref = np.array(q, dtype=np.float64)
        self.qd_ref = np.zeros(6)
        self.finger_ref = 0.0
        self.queue = deque()
        self.current = None
        self.generation = 0  # bumps on every preemption (JTC replace) and reset

    # ---------------------------------------------------------------- queries
    def busy(self) -> bool:
        return self.current is not None or len(self.queue) > 0

    def planned_end_q(self) -> np.ndarray:
        """Arm reference at the end of everything queued (the seed for planning more)."""
        q = self.q_ref.copy()
        items = ([self.current] if self.current is not None else []) + list(self.queue)
        for m in items:
            if isinstance(m, Spline):
                q = m.end_q.copy()
        return q

    def planned_finger(self) -> float:
        f = self.finger_ref
        items = ([self.current] if self.current is not None else []) + list(self.queue)
        for m in items:
            if isinstance(m, GripperMove):
                f = m.target
        return f

    # ---------------------------------------------------------------- commands
    def enqueue(self, motion):
        self.queue.append(motion)

    def move_through(self, waypoints, v_max=V_MAX, min_time=MIN_MOVE_TIME):
        """Queue a move from the planned end through joint waypoints, timed by joint distance."""
        q = self.planned_end_q()
        times, pos, t = [0.0], [q], 0.0
        for w in waypoints:
            w = np.asarray(w, dtype=np.float64)
            dist = np.abs(w - pos[-1]).max()
            # Cubic with zero end velocities peaks at 1.5 * dist / T.
            t += max(min_time if len(waypoints) == 1 else 0.25, 1.5 * dist / v_max)
            times.append(t)
            pos.append(w)
        self.enqueue(Spline(times, pos, prepend_current=False))

    def trajectory(self, times, positions, velocities=None, start_time=None):
        """Replace the arm's current motion (JointTrajectory semantics: starts from the current
        reference; time_from_start relative to start_time or now). Returns the Spline (its
        ``t`` holds the absolute knot times once it has started)."""
        self._drop_arm_motions()
        spline = Spline(times, positions, velocities, start_time=start_time)
        self.queue.appendleft(spline)
        return spline

    def active(self, motion) -> bool:
        """Whether ``motion`` is running or still queued."""
        return self.current is motion or any(m is motion for m in self.queue)

    def hold(self):
        """Stop the arm where it is (JTC cancel: hold the measured position); queued gripper
        moves stay."""
        self._drop_arm_motions()
        self.q_ref = self.world.arm_q()
        self.qd_ref = np.zeros(6)

    def _drop_arm_motions(self):
        self.generation += 1
        if self.current is not None and self.current.kind == "arm":
            self.current = None
        self.queue = deque(m for m in self.queue if m.kind != "arm")

    def set_gripper_target(self, target):
        """Immediate gripper target (independent of the queue, like a separate controller)."""
        self.finger_ref = float(target)

    def gripper(self, target, min_time=0.15, max_time=1.5):
        self.enqueue(GripperMove(target, min_time, max_time))

    def settle(self, **kw):
        self.enqueue(Settle(**kw))

    def stop(self):
        self.generation += 1
        self.queue.clear()
        self.current = None
        self.q_ref = self.world.arm_q()
        self.qd_ref = np.zeros(6)

    # ---------------------------------------------------------------- per step
    def apply(self, t):
        while True:
            if self.current is None:
                if not self.queue:
                    break
                self.current = self.queue.popleft()
                self.current.start(t, self)
            if self.current.update(t, self):
                self.current = None
                continue
            break
        self.world.set_arm_ctrl(self.q_ref + self.kv_over_kp * self.qd_ref)
        self.world.set_gripper_ctrl(self.finger_ref)
