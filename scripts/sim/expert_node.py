"""The scripted expert as a ROS 2 policy: it behaves like the pdfactor node on the wire.

Subscribes /points (best effort; ``cloud_topic`` names another, e.g. /front/points, and only
clouds in ``cloud_frame``, default base_link, count), /joint_states, /instruction and the fake
robot's /fake_robot/action_result; publishes pdfactor_msgs/KeyframeAction on /pdfactor/action
with header.stamp = the stamp of the cloud it answers. It plans from the simulator's privileged
state at the episode start (``new_episode``), then sends keyframe k when the robot is at rest
(joint speeds from /joint_states) and a cloud stamped after the last motion has arrived; it
moves on to k+1 when the robot reports k executed, and re-sends k after busy/stale rejections.
"""
from __future__ import annotations

import json
import threading
import time

import numpy as np

from .rostime import from_msg_time, to_msg_time

REST_SPEED = 0.02  # rad/s, every joint incl. the finger
REST_MSGS = 3


class ExpertPolicyNode:
    def __init__(self, context, node_name: str = "expert_policy", cloud_topic: str = "/points",
                 cloud_frame: str = "base_link", result_topic: str = "/fake_robot/action_result"):
        from pdfactor_msgs.msg import KeyframeAction
        from rclpy.node import Node
        from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
        from sensor_msgs.msg import JointState, PointCloud2
        from std_msgs.msg import String

        self.node = Node(node_name, context=context)
        self.cloud_frame = cloud_frame
        self._Action = KeyframeAction
        be1 = QoSProfile(reliability=ReliabilityPolicy.BEST_EFFORT, history=HistoryPolicy.KEEP_LAST, depth=1)
        rel = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST, depth=10)
        latched = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST, depth=1,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self.pub = self.node.create_publisher(KeyframeAction, "/pdfactor/action", rel)
        self.node.create_subscription(PointCloud2, cloud_topic, self._on_cloud, be1)
        self.node.create_subscription(JointState, "/joint_states", self._on_js, rel)
        self.node.create_subscription(String, "/instruction", self._on_instruction, latched)
        self.node.create_subscription(String, result_topic, self._on_result,
                                      QoSProfile(reliability=ReliabilityPolicy.RELIABLE,
                                                 history=HistoryPolicy.KEEP_LAST, depth=50))
        self.node.create_timer(0.01, self._tick)
        self.lock = threading.Lock()
        self.sequence = 0
        self.episode_id = 0
        self.plan = []
        self.index = 0
        self.instruction = None
        self.expected_instruction = None
        self.cloud = None  # (stamp_ns, wall receipt)
        self.rest_count = 0
        self.js_stamp_ns = 0  # the newest joint state's stamp
        self.waiting = None  # sequence awaiting a result
        self.min_stamp_ns = 0  # only clouds stamped after this answer the next keyframe
        self.latencies_ms = []
        self.failed = None

    def new_episode(self, plan, instruction: str, episode_id: int, start_stamp_ns: int):
        with self.lock:
            self.plan = list(plan)
            self.index = 0
            self.episode_id = episode_id
            self.expected_instruction = instruction
            self.waiting = None
            self.min_stamp_ns = start_stamp_ns
            self.failed = None
            self.rest_count = 0

    def halt(self):
        """Send nothing more this episode (the action sent last still gets its result)."""
        with self.lock:
            self.plan = []
            self.index = 0

    # ------------------------------------------------------------------ callbacks
    def _on_cloud(self, msg):
        if msg.header.frame_id != self.cloud_frame or msg.height * msg.width == 0:
            return
        with self.lock:
            self.cloud = (from_msg_time(msg.header.stamp), time.monotonic())

    def _on_js(self, msg):
        v = np.abs(np.asarray(msg.velocity, dtype=np.float64))
        with self.lock:
            self.rest_count = self.rest_count + 1 if v.size and v.max() < REST_SPEED else 0
            self.js_stamp_ns = from_msg_time(msg.header.stamp)

    def _on_instruction(self, msg):
        with self.lock:
            self.instruction = msg.data

    def _on_result(self, msg):
        r = json.loads(msg.data)
        with self.lock:
            # The fake robot's results and the bridge's statuses share `state` done|failed;
            # the bridge's progress statuses (planning, executing, ...) are not results.
            if self.waiting is None or r.get("sequence") != self.waiting or r.get("state") not in ("done", "failed"):
                return
            self.waiting = None
            reason = r.get("reason", "")
            if r["state"] == "done":
                self.index += 1
                # The bridge's status has no stamp: the newest joint state's is as late.
                self.min_stamp_ns = int(r.get("done_stamp_ns", self.js_stamp_ns))
            elif reason == "busy" or reason.startswith("stale"):
                pass  # send the same keyframe again on a fresh cloud
            else:
                self.failed = f"{r.get('check', '')}: {reason}"

    def _tick(self):
        with self.lock:
            if (self.failed or self.waiting is not None or self.index >= len(self.plan)
                    or self.instruction is None or self.instruction != self.expected_instruction
                    or self.cloud is None or self.rest_count < REST_MSGS):
                return
            stamp, wall = self.cloud
            if stamp < self.min_stamp_ns:
                return
            kf = self.plan[self.index]
            m = self._Action()
            m.header.stamp = to_msg_time(stamp)
            m.header.frame_id = "base_link"
            m.pose.position.x, m.pose.position.y, m.pose.position.z = (float(v) for v in kf.pos)
            (m.pose.orientation.x, m.pose.orientation.y, m.pose.orientation.z,
             m.pose.orientation.w) = (float(v) for v in kf.quat)
            m.gripper_open = bool(kf.gripper_open)
            m.collision_avoidance = bool(kf.collision_avoidance)
            m.confidence = 1.0
            m.instruction = self.instruction
            m.episode_id = self.episode_id
            m.keyframe_index = self.index
            self.sequence += 1
            m.sequence = self.sequence
            m.untrained = False
            self.waiting = self.sequence
            self.pub.publish(m)
            self.latencies_ms.append((time.monotonic() - wall) * 1e3)

    def destroy(self):
        self.node.destroy_node()
