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
                     executed action reports when its motion (and gripper) has finished
  /clock             rosgraph_msgs/Clock (optional), sim time as ROS time
Subscribes
  /scaled_joint_trajectory_controller/joint_trajectory   trajectory_msgs/JointTrajectory:
                     joints matched by name (all six UR joints required), time_from_start
                     honoured (relative to header.stamp, or now when the stamp is 0), optional
                     velocities (cubic Hermite; else smooth via points). A new trajectory
                     replaces the running one, like ros2_control's JTC.
  /gripper_controller/command   std_msgs/Float64: finger_joint target 0 (open) .. 0.8 (closed).
                     (The Robotiq driver's control_msgs/GripperCommand action is not available
                     here: no PyPI wheel ships control_msgs.)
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

TRAJECTORY_TOPIC = "/scaled_joint_trajectory_controller/joint_trajectory"
GRIPPER_TOPIC = "/gripper_controller/command"
ACTION_TOPIC = "/pdfactor/action"
RESULT_TOPIC = "/fake_robot/action_result"
# An action answering a cloud captured this long before the end of the last motion is still
# taken: the arm is at rest during the final settle dwell.
STALE_TOLERANCE_S = 0.2


class RobotNode:
    def __init__(self, context, world, clock, js_rate_hz: float = 125.0, direct_mode: bool = True,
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
            String, RESULT_TOPIC, QoSProfile(reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST, depth=50))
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
        self.trajectories = 0

    # ------------------------------------------------------------------ episode
    def on_reset(self):
        with self.lock:
            self.pending = None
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
                    info.update(result="executed", reason="", tcp_error_m=float(np.linalg.norm(pos - info.pop("_target"))),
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
        names = list(msg.joint_names)
        missing = [j for j in ARM_JOINTS if j not in names]
        if missing or not msg.points:
            self.node.get_logger().warn(f"trajectory rejected: missing joints {missing} or no points")
            return
        idx = [names.index(j) for j in ARM_JOINTS]
        times, pos, vel = [], [], []
        for pt in msg.points:
            p = np.asarray(pt.positions, dtype=np.float64)
            if p.size != len(names) or not np.all(np.isfinite(p)):
                self.node.get_logger().warn("trajectory rejected: bad positions")
                return
            times.append(pt.time_from_start.sec + pt.time_from_start.nanosec * 1e-9)
            pos.append(p[idx])
            v = np.asarray(pt.velocities, dtype=np.float64)
            vel.append(v[idx] if v.size == len(names) else None)
        if any(t1 <= t0 for t0, t1 in zip(times, times[1:])):
            self.node.get_logger().warn("trajectory rejected: time_from_start not increasing")
            return
        lo, hi = self.world.arm_range[:, 0], self.world.arm_range[:, 1]
        if any(np.any(p < lo) or np.any(p > hi) for p in pos):
            self.node.get_logger().warn("trajectory rejected: joint limits")
            return
        velocities = vel if all(v is not None for v in vel) else None
        stamp_ns = from_msg_time(msg.header.stamp)
        start = None if stamp_ns == 0 else self.clock.sim_time(stamp_ns)
        with self.world.lock:
            self.world.controller.trajectory(times, pos, velocities, start_time=start)
        self.trajectories += 1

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
                return reject(f"stale: cloud stamp {stamp_sim:.3f} s before the last motion ended ({self.last_motion_end:.3f} s)")
            ok, why = self.executor.plan([p.x, p.y, p.z], [o.x, o.y, o.z, o.w], msg.gripper_open, msg.collision_avoidance)
            self.last_sequence = int(msg.sequence)
            if not ok:
                return reject(why)
            info["_target"] = np.array([p.x, p.y, p.z])
            self.pending = (info, self.world.controller.generation)

    def _publish_result(self, info):
        info = {k: v for k, v in info.items() if not k.startswith("_")}
        self.results.append(info)
        for f in self.result_listeners:
            f(info)
        self.result_pub.publish(self._String(data=json.dumps(info)))

    def destroy(self):
        self.node.destroy_node()
