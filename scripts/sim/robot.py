"""Fake UR5e + 2F-85 robot node, commanded the way the real cell is.

Publishes
  /joint_states      sensor_msgs/JointState (the six UR joints + ``finger_joint``, 0 = open ..
                     0.8 = closed), positions/velocities/efforts from the physics, reliable,
                     depth 10, at ``js_rate_hz`` (sim time; 125 Hz default)
  /instruction       std_msgs/String, reliable + transient local, depth 1: the task instruction,
                     at each episode start (``publish_instruction``)
  /fake_robot/action_result  std_msgs/String (JSON), reliable, depth 50: one per /pdfactor/action
                     received in direct mode: {"sequence", "episode_id", "keyframe_index",
                     "result": executed|rejected, "reason", "stamp_ns", "tcp_error_m"}; an
                     executed action reports when its motion (and gripper) has finished. Each
                     also carries the bridge's final-status keys, "state": done|failed and (failed)
                     "check": "direct", so the node's topics.execution_status can point here. An
                     action cut short by an episode reset or by the cell's end fails ("episode
                     reset while executing", "the cell stopped while executing").
  /clock             rosgraph_msgs/Clock (optional), sim time as ROS time
Action server (in direct and non-direct mode)
  /scaled_joint_trajectory_controller/follow_joint_trajectory   control_msgs/FollowJointTrajectory
                     (the UR driver's; control_msgs is built from interfaces/control_msgs by
                     scripts/setup.sh). Every goal is accepted, then checked like the topic below
                     (``parse_trajectory``): ABORTED with INVALID_JOINTS (missing, unknown or
                     repeated joints, multi-DOF joints, unknown tolerance joints), INVALID_GOAL
                     (no points, bad sizes, non-finite values, time_from_start not increasing,
                     joint limits, bad tolerances) or OLD_HEADER_TIMESTAMP (stamped, and ends in
                     the past). A valid goal replaces the running trajectory; feedback (desired =
                     the controller's reference, actual, error = desired - actual, six joints in
                     ARM_JOINTS order) at ~10 Hz wall time; path_tolerance positions (> 0) are
                     checked while it runs (PATH_TOLERANCE_VIOLATED, the arm holds). After the
                     last point: SUCCEEDED (error_code 0) once every joint is within its goal
                     tolerance (0.01 rad unless goal_tolerance gives a position > 0; -1 =
                     unlimited; velocity only where given), else ABORTED with
                     GOAL_TOLERANCE_VIOLATED (the worst joint in error_string) at the end +
                     goal_time_tolerance (0.5 s sim time when 0). A newer trajectory (goal or
                     topic) ends a running goal ABORTED, INVALID_GOAL, error_string starting
                     "preempted" (as Jazzy's JTC); an episode reset aborts it too. Cancel: the
                     arm holds where it is, CANCELED (error_code 0, "canceled").
                     Goals run as coroutines of the node's executor (no thread blocks on them).
Subscribes
  /scaled_joint_trajectory_controller/joint_trajectory   trajectory_msgs/JointTrajectory:
                     joints matched by name (exactly the six UR joints, any order),
                     time_from_start honoured (relative to header.stamp, or now when the stamp is
                     0), optional velocities (cubic Hermite; else smooth via points). A new
                     trajectory replaces the running one, like ros2_control's JTC. Invalid ones
                     (the action's checks above) are dropped with a warning.
  /gripper_controller/command   std_msgs/Float64: finger_joint target 0 (open) .. 0.8 (closed).
                     (The Robotiq driver's control_msgs/GripperCommand action is not offered:
                     interfaces/control_msgs holds only FollowJointTrajectory.)
  /pdfactor/action   pdfactor_msgs/KeyframeAction (direct mode; best effort so it matches any
                     publisher): IK + straight joint move to the pose, a detour through a safe
                     height when collision_avoidance, then the gripper. Rejected: untrained
                     actions (unless allowed), a frame other than base_link, while busy,
                     duplicates (same sequence), stale ones (stamped before the end of the last
                     motion), unreachable poses.
"""
from __future__ import annotations

import json
import math
import threading
import time

import numpy as np

from .executor import KeyframeExecutor

from .kinematics import ARM_JOINTS, GRIPPER_CLOSED, GRIPPER_JOINT
from .rostime import from_msg_time, to_msg_time


def rclpy_duration(seconds: float):
    from rclpy.duration import Duration

    return Duration(nanoseconds=int(seconds * 1e9))


TRAJECTORY_TOPIC = "/scaled_joint_trajectory_controller/joint_trajectory"
GRIPPER_TOPIC = "/gripper_controller/command"
ACTION_TOPIC = "/pdfactor/action"
RESULT_TOPIC = "/fake_robot/action_result"
FOLLOW_JOINT_TRAJECTORY_ACTION = "/scaled_joint_trajectory_controller/follow_joint_trajectory"
# An action answering a cloud captured this long before the end of the last motion is still
# taken: the arm is at rest during the final settle dwell.
STALE_TOLERANCE_S = 0.2

# FollowJointTrajectory: defaults of the sim's "controller" and the result codes
# (control_msgs/action/FollowJointTrajectory, Result constants).
DEFAULT_GOAL_TOLERANCE_RAD = 0.01
DEFAULT_GOAL_TIME_TOLERANCE_S = 0.5  # sim time, when the goal gives 0
FEEDBACK_PERIOD_S = 0.1  # wall time
SUCCESSFUL = 0
INVALID_GOAL = -1
INVALID_JOINTS = -2
OLD_HEADER_TIMESTAMP = -3
PATH_TOLERANCE_VIOLATED = -4
GOAL_TOLERANCE_VIOLATED = -5


class TrajectoryRejected(Exception):
    """A trajectory (topic message or action goal) the controller refuses: ``code`` is the
    FollowJointTrajectory error_code, ``reason`` says why."""

    def __init__(self, code: int, reason: str):
        super().__init__(reason)
        self.code = code
        self.reason = reason


def duration_s(d) -> float:
    return d.sec + d.nanosec * 1e-9


def parse_trajectory(msg, arm_range):
    """Checks a trajectory_msgs/JointTrajectory like ros2_control's JTC (plus the joint limits)
    and returns (times, positions, velocities or None) in ARM_JOINTS order; raises
    TrajectoryRejected."""
    names = list(msg.joint_names)
    missing = [j for j in ARM_JOINTS if j not in names]
    unknown = [j for j in names if j not in ARM_JOINTS]
    if missing or unknown or len(set(names)) != len(names):
        raise TrajectoryRejected(INVALID_JOINTS, f"joints must be the six UR joints once each: missing {missing}, "
                                                 f"unknown {unknown}, got {names}")
    if not msg.points:
        raise TrajectoryRejected(INVALID_GOAL, "empty trajectory (no points)")
    idx = [names.index(j) for j in ARM_JOINTS]
    times, pos, vel = [], [], []
    for i, pt in enumerate(msg.points):
        p = np.asarray(pt.positions, dtype=np.float64)
        if p.size != len(names) or not np.all(np.isfinite(p)):
            raise TrajectoryRejected(INVALID_GOAL, f"point {i}: {p.size} positions for {len(names)} joints, "
                                                   "or not finite")
        v = np.asarray(pt.velocities, dtype=np.float64)
        if v.size not in (0, len(names)) or not np.all(np.isfinite(v)):
            raise TrajectoryRejected(INVALID_GOAL, f"point {i}: {v.size} velocities for {len(names)} joints, "
                                                   "or not finite")
        times.append(duration_s(pt.time_from_start))
        pos.append(p[idx])
        vel.append(v[idx] if v.size else None)
    if times[0] < 0 or any(t1 <= t0 for t0, t1 in zip(times, times[1:])):
        raise TrajectoryRejected(INVALID_GOAL, f"time_from_start not increasing (or negative): {times}")
    lo, hi = arm_range[:, 0], arm_range[:, 1]
    for i, p in enumerate(pos):
        out = np.flatnonzero((p < lo) | (p > hi))
        if out.size:
            j = int(out[0])
            raise TrajectoryRejected(INVALID_GOAL, f"point {i}: {ARM_JOINTS[j]} = {p[j]:.4f} rad outside its limits "
                                                   f"[{lo[j]:.4f}, {hi[j]:.4f}]")
    velocities = vel if all(v is not None for v in vel) else None
    return times, pos, velocities


def parse_tolerances(entries, what: str, default: float):
    """control_msgs/JointTolerance[] -> (position, velocity) tolerances per ARM_JOINTS joint
    (inf = unlimited). A value > 0 is taken, 0 keeps the default (``default`` for positions,
    unlimited for velocities), -1 is unlimited; acceleration is not checked."""
    pos = np.full(6, default)
    vel = np.full(6, np.inf)
    for e in entries:
        if e.name not in ARM_JOINTS:
            raise TrajectoryRejected(INVALID_JOINTS, f"{what}: unknown joint '{e.name}'")
        j = ARM_JOINTS.index(e.name)
        for arr, v, field in ((pos, e.position, "position"), (vel, e.velocity, "velocity")):
            if not math.isfinite(v) or (v < 0 and v != -1.0):
                raise TrajectoryRejected(INVALID_GOAL,
                                         f"{what}: {e.name} {field} {v} (> 0, 0 = default or -1 = unlimited)")
            if v > 0:
                arr[j] = v
            elif v == -1.0:
                arr[j] = np.inf
    return pos, vel


class RobotNode:
    def __init__(self, context, world, clock, *, js_rate_hz: float = 125.0, direct_mode: bool = True,
                 allow_untrained: bool = False, publish_clock: bool = True, node_name: str = "fake_robot"):
        from rclpy.node import Node
        from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
        from sensor_msgs.msg import JointState
        from std_msgs.msg import Float64, String
        from trajectory_msgs.msg import JointTrajectory

        self.node = Node(node_name, context=context)
        self.world = world
        self.clock = clock
        self.period = 1.0 / js_rate_hz
        self.next_js = -1.0
        self.allow_untrained = allow_untrained
        self.executor = KeyframeExecutor(world)
        self.lock = threading.Lock()
        reliable = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST, depth=10)
        latched = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST, depth=1,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
        best_effort = QoSProfile(reliability=ReliabilityPolicy.BEST_EFFORT, history=HistoryPolicy.KEEP_LAST, depth=10)
        self.js_pub = self.node.create_publisher(JointState, "/joint_states", reliable)
        self.instr_pub = self.node.create_publisher(String, "/instruction", latched)
        self.result_pub = self.node.create_publisher(
            String, RESULT_TOPIC,
            QoSProfile(reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST, depth=50))
        self.clock_pub = None
        if publish_clock:
            from rosgraph_msgs.msg import Clock

            self.clock_pub = self.node.create_publisher(Clock, "/clock", reliable)
        self.node.create_subscription(JointTrajectory, TRAJECTORY_TOPIC, self._on_trajectory, reliable)
        self.node.create_subscription(Float64, GRIPPER_TOPIC, self._on_gripper, reliable)
        if direct_mode:
            from pdfactor_msgs.msg import KeyframeAction

            self.node.create_subscription(KeyframeAction, ACTION_TOPIC, self._on_action, best_effort)
        self._JointState = JointState
        self._String = String
        self.js_published = 0
        self.pending = None  # (info dict, controller generation) of the action being executed
        self.last_sequence = None
        self.last_motion_end = 0.0  # sim time
        self.results = []  # every result dict, in order (evaluation reads them in-process)
        self.result_listeners = []
        self.trajectories = 0  # started, from the topic or the action
        self._episode = 0  # bumps at every reset: aborts running goals
        self._tick_lock = threading.Lock()
        self._tick_waiters = []  # rclpy Futures the goal coroutines wait on
        self._setup_action_server()

    def _setup_action_server(self):
        from rclpy.action import ActionServer

        try:
            from control_msgs.action import FollowJointTrajectory
        except ImportError as e:
            raise ImportError(
                "control_msgs is not in .venv: run scripts/setup.sh (it builds interfaces/control_msgs)") from e
        self._FJT = FollowJointTrajectory
        self.goals_received = 0
        self.goal_results = []  # (error_code, error_string, status word) per finished goal, in order
        self.action_server = ActionServer(
            self.node, FollowJointTrajectory, FOLLOW_JOINT_TRAJECTORY_ACTION,
            execute_callback=self._execute_goal, goal_callback=self._goal_callback,
            cancel_callback=self._cancel_callback)
        # Wakes the goal coroutines (feedback + checks); the executor serves everything else
        # in between.
        self._tick_timer = self.node.create_timer(FEEDBACK_PERIOD_S, self._wake_goals)

    # ------------------------------------------------------------------ episode
    def on_reset(self):
        self._episode += 1
        with self.lock:
            self._fail_pending("episode reset while executing")
            self.last_motion_end = self.world.time
            self.next_js = -1.0

    def publish_instruction(self, text: str):
        self.instr_pub.publish(self._String(data=text))

    # ------------------------------------------------------------------ sim loop hooks
    def tick(self, sim_time: float):
        """Called by the sim loop after each physics chunk (world lock not held)."""
        if sim_time + 1e-9 >= self.next_js:
            self.publish_joint_states(sim_time)
            self.next_js = (sim_time if self.next_js < 0 else self.next_js) + self.period
            if self.next_js < sim_time:
                self.next_js = sim_time + self.period
        with self.lock:
            p = self.pending
            if p is not None:
                info, gen = p
                w = self.world
                with w.lock:
                    busy = w.controller.busy()
                    preempted = w.controller.generation != gen
                    pos, _ = w.tcp_pose()
                if preempted:
                    self.pending = None
                    info.update(result="rejected", reason="preempted by a joint trajectory")
                    self._publish_result(info)
                elif not busy:
                    self.pending = None
                    self.last_motion_end = sim_time
                    info.update(result="executed", reason="",
                                tcp_error_m=float(np.linalg.norm(pos - info.pop("_target"))),
                                done_sim_time=sim_time, done_stamp_ns=self.clock.ros_ns(sim_time))
                    self._publish_result(info)

    def publish_joint_states(self, sim_time: float):
        w = self.world
        with w.lock:
            q, qd, eff = w.arm_q(), w.arm_qd(), w.arm_effort()
            fq, fqd = w.finger_q(), w.finger_qd()
        msg = self._JointState()
        msg.header.stamp = to_msg_time(self.clock.ros_ns(sim_time))
        msg.header.frame_id = ""
        msg.name = list(ARM_JOINTS) + [GRIPPER_JOINT]
        msg.position = [float(v) for v in q] + [float(np.clip(fq, 0.0, GRIPPER_CLOSED))]
        msg.velocity = [float(v) for v in qd] + [float(fqd)]
        msg.effort = [float(v) for v in eff] + [0.0]
        self.js_pub.publish(msg)
        self.js_published += 1
        if self.clock_pub is not None:
            from rosgraph_msgs.msg import Clock

            self.clock_pub.publish(Clock(clock=msg.header.stamp))

    # ------------------------------------------------------------------ commands
    def _on_trajectory(self, msg):
        try:
            self._start_trajectory(msg)
        except TrajectoryRejected as e:
            self.node.get_logger().warn(f"trajectory rejected: {e.reason}")

    def _start_trajectory(self, msg):
        """Checks a JointTrajectory and hands it to the controller (replacing the running
        one). Returns (spline, controller generation, final positions); raises
        TrajectoryRejected."""
        times, pos, velocities = parse_trajectory(msg, self.world.arm_range)
        stamp_ns = from_msg_time(msg.header.stamp)
        start = None if stamp_ns == 0 else self.clock.sim_time(stamp_ns)
        with self.world.lock:
            now = self.world.time
            if start is not None and start + times[-1] < now:
                raise TrajectoryRejected(OLD_HEADER_TIMESTAMP,
                                         f"stamped trajectory ended {now - start - times[-1]:.3f} s ago (sim time)")
            spline = self.world.controller.trajectory(times, pos, velocities, start_time=start)
            gen = self.world.controller.generation
        self.trajectories += 1
        return spline, gen, np.array(pos[-1])

    # ------------------------------------------------------------------ FollowJointTrajectory
    def _goal_callback(self, goal):
        from rclpy.action import GoalResponse

        self.goals_received += 1
        try:  # only what cannot be read is refused; everything else is accepted, then checked
            len(goal.trajectory.joint_names), len(goal.trajectory.points), duration_s(goal.goal_time_tolerance)
        except Exception as e:  # noqa: BLE001
            self.node.get_logger().warn(f"follow_joint_trajectory: goal rejected, unreadable: {e}")
            return GoalResponse.REJECT
        return GoalResponse.ACCEPT

    def _cancel_callback(self, goal_handle):
        from rclpy.action import CancelResponse

        self._wake_goals()  # the goal's coroutine handles it at once
        return CancelResponse.ACCEPT

    def _wake_goals(self):
        with self._tick_lock:
            waiters, self._tick_waiters = self._tick_waiters, []
        for f in waiters:
            if not f.done():
                f.set_result(None)

    def _next_tick(self):
        from rclpy.task import Future

        f = Future()
        with self._tick_lock:
            self._tick_waiters.append(f)
        return f

    def _finish(self, goal_handle, status: str, code: int, why: str = ""):
        getattr(goal_handle, {"succeeded": "succeed", "aborted": "abort", "canceled": "canceled"}[status])()
        self.goal_results.append((code, why, status))
        log = self.node.get_logger()
        (log.info if status == "succeeded" else log.warn)(
            f"follow_joint_trajectory: goal {status} ({code}) {why}".rstrip())
        return self._FJT.Result(error_code=code, error_string=why)

    def _hold_if_current(self, gen):
        with self.world.lock:
            if self.world.controller.generation == gen:
                self.world.controller.hold()

    async def _execute_goal(self, goal_handle):
        goal = goal_handle.request
        episode = self._episode
        if goal_handle.is_cancel_requested:  # canceled before it started
            return self._finish(goal_handle, "canceled", SUCCESSFUL, "canceled")
        try:
            md = goal.multi_dof_trajectory
            if md.joint_names or md.points:
                raise TrajectoryRejected(INVALID_JOINTS, f"no multi-DOF joints here: {list(md.joint_names)}")
            path_tol, _ = parse_tolerances(goal.path_tolerance, "path_tolerance", np.inf)
            goal_tol, goal_vtol = parse_tolerances(goal.goal_tolerance, "goal_tolerance", DEFAULT_GOAL_TOLERANCE_RAD)
            time_tol = duration_s(goal.goal_time_tolerance)
            if not math.isfinite(time_tol) or time_tol < 0:
                raise TrajectoryRejected(INVALID_GOAL, f"goal_time_tolerance {time_tol} s < 0")
            time_tol = time_tol or DEFAULT_GOAL_TIME_TOLERANCE_S
            spline, gen, target = self._start_trajectory(goal.trajectory)
        except TrajectoryRejected as e:
            return self._finish(goal_handle, "aborted", e.code, e.reason)

        w, ctl = self.world, self.world.controller
        while True:
            await self._next_tick()
            if goal_handle.is_cancel_requested:
                self._hold_if_current(gen)
                return self._finish(goal_handle, "canceled", SUCCESSFUL, "canceled")
            with w.lock:
                now, gen_now, running = w.time, ctl.generation, ctl.active(spline)
                t0 = None if spline.t is None else float(spline.t[0])
                t_end = None if spline.t is None else float(spline.t[-1])
                q, qd = w.arm_q(), w.arm_qd()
                q_ref, qd_ref = ctl.q_ref.copy(), ctl.qd_ref.copy()
            if self._episode != episode:
                return self._finish(goal_handle, "aborted", INVALID_GOAL, "aborted: the sim episode was reset")
            if gen_now != gen:
                return self._finish(goal_handle, "aborted", INVALID_GOAL, "preempted by a newer trajectory")
            self._publish_feedback(goal_handle, now, 0.0 if t0 is None else max(0.0, now - t0), q_ref, qd_ref, q, qd)
            if running or t_end is None:
                err = np.abs(q_ref - q)
                bad = np.flatnonzero(err > path_tol)
                if bad.size:
                    j = int(bad[np.argmax(err[bad] / path_tol[bad])])
                    self._hold_if_current(gen)
                    return self._finish(goal_handle, "aborted", PATH_TOLERANCE_VIOLATED,
                                        f"path tolerance violated: {ARM_JOINTS[j]} error {err[j]:.4f} rad > "
                                        f"{path_tol[j]:.4f} rad")
                continue
            err, verr = np.abs(q - target), np.abs(qd)
            if np.all(err <= goal_tol) and np.all(verr <= goal_vtol):
                return self._finish(goal_handle, "succeeded", SUCCESSFUL)
            if now > t_end + time_tol:
                self._hold_if_current(gen)
                ratio = np.maximum(err / goal_tol, verr / goal_vtol)
                j = int(np.argmax(ratio))
                if err[j] > goal_tol[j]:
                    what = f"{ARM_JOINTS[j]} position error {err[j]:.4f} rad > {goal_tol[j]:.4f} rad"
                else:
                    what = f"{ARM_JOINTS[j]} velocity {verr[j]:.4f} rad/s > {goal_vtol[j]:.4f} rad/s"
                return self._finish(goal_handle, "aborted", GOAL_TOLERANCE_VIOLATED,
                                    f"goal tolerance violated {now - t_end:.3f} s after the trajectory end "
                                    f"(goal_time_tolerance {time_tol:.3f} s): {what}")

    def _publish_feedback(self, goal_handle, sim_time, elapsed_s, q_ref, qd_ref, q, qd):
        from builtin_interfaces.msg import Duration

        fb = self._FJT.Feedback()
        fb.header.stamp = to_msg_time(self.clock.ros_ns(sim_time))
        fb.joint_names = list(ARM_JOINTS)
        ns = int(round(elapsed_s * 1e9))
        tfs = Duration(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)
        for pt, p, v in ((fb.desired, q_ref, qd_ref), (fb.actual, q, qd), (fb.error, q_ref - q, qd_ref - qd)):
            pt.positions = [float(x) for x in p]
            pt.velocities = [float(x) for x in v]
            pt.time_from_start = tfs
        goal_handle.publish_feedback(fb)

    def _on_gripper(self, msg):
        v = float(msg.data)
        if not math.isfinite(v):
            return
        with self.world.lock:
            self.world.controller.set_gripper_target(float(np.clip(v, 0.0, GRIPPER_CLOSED)))

    def _on_action(self, msg):
        stamp_ns = from_msg_time(msg.header.stamp)
        p = msg.pose.position
        o = msg.pose.orientation
        info = {
            "sequence": int(msg.sequence),
            "episode_id": int(msg.episode_id),
            "keyframe_index": int(msg.keyframe_index),
            "stamp_ns": stamp_ns,
            "pose": [p.x, p.y, p.z, o.x, o.y, o.z, o.w],
            "gripper_open": bool(msg.gripper_open),
            "collision_avoidance": bool(msg.collision_avoidance),
            "confidence": float(msg.confidence),
            "instruction": msg.instruction,
            "received_sim_time": self.world.time,
            "received_wall": time.monotonic(),
        }

        def reject(reason):
            info.update(result="rejected", reason=reason)
            self._publish_result(info)

        with self.lock:
            if msg.untrained and not self.allow_untrained:
                return reject("untrained policy: not executed")
            if msg.header.frame_id not in ("base_link", ""):
                return reject(f"frame '{msg.header.frame_id}' is not base_link")
            if self.last_sequence is not None and int(msg.sequence) == self.last_sequence:
                return reject("duplicate sequence")
            with self.world.lock:
                busy = self.world.controller.busy()
            if self.pending is not None or busy:
                return reject("busy")
            stamp_sim = self.clock.sim_time(stamp_ns)
            if stamp_sim < self.last_motion_end - STALE_TOLERANCE_S:
                return reject(f"stale: cloud stamp {stamp_sim:.3f} s before the last motion ended "
                              f"({self.last_motion_end:.3f} s)")
            ok, why = self.executor.plan([p.x, p.y, p.z], [o.x, o.y, o.z, o.w], msg.gripper_open,
                                         msg.collision_avoidance)
            self.last_sequence = int(msg.sequence)
            if not ok:
                return reject(why)
            info["_target"] = np.array([p.x, p.y, p.z])
            self.pending = (info, self.world.controller.generation)

    def _fail_pending(self, reason: str) -> bool:
        """The executor answers every action it took: one cut short (a reset, the cell's end)
        fails with ``reason``. Call with ``self.lock`` held; True if there was one."""
        if self.pending is None:
            return False
        info, _ = self.pending
        self.pending = None
        info.update(result="rejected", reason=reason)
        self._publish_result(info)
        return True

    def _publish_result(self, info):
        info = {k: v for k, v in info.items() if not k.startswith("_")}
        info["state"] = "done" if info["result"] == "executed" else "failed"
        if info["state"] == "failed":
            info["check"] = "direct"
        self.results.append(info)
        for f in self.result_listeners:
            f(info)
        self.result_pub.publish(self._String(data=json.dumps(info)))

    def destroy(self):
        with self.lock:
            if self._fail_pending("the cell stopped while executing"):
                self.result_pub.wait_for_all_acked(rclpy_duration(1.0))
        self.action_server.destroy()
        self.node.destroy_node()
