"""The simulated cell over real rclpy/FastDDS: the fake camera's cloud is metrically right, the fake
robot publishes joint states and obeys trajectories, gripper commands and /pdfactor/action."""
from __future__ import annotations

import json
import threading
import time

import numpy as np
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

import sim  # noqa: F401  (MUJOCO_GL before mujoco)
from sim import kinematics as K
from sim.cell import SimCell
from sim.cloud import DepthNoise
from sim.rostime import from_msg_time, to_msg_time
from sim.world import TABLE_TOP_Z

BE1 = QoSProfile(reliability=ReliabilityPolicy.BEST_EFFORT, history=HistoryPolicy.KEEP_LAST, depth=1)
REL = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST, depth=100)
LATCHED = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST, depth=1,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)


class Listener:
    """Collects what the cell publishes; publishes commands to it."""

    def __init__(self, context):
        from pdfactor_msgs.msg import KeyframeAction
        from sensor_msgs.msg import JointState, PointCloud2
        from std_msgs.msg import Float64, String
        from trajectory_msgs.msg import JointTrajectory

        self.node = Node("sim_test_listener", context=context)
        self.lock = threading.Lock()
        self.clouds, self.js, self.results, self.instructions = [], [], [], []
        self.node.create_subscription(PointCloud2, "/points",
                                      lambda m: self._add(self.clouds, (time.monotonic(), m)), BE1)
        self.node.create_subscription(JointState, "/joint_states",
                                      lambda m: self._add(self.js, (time.monotonic(), m)), REL)
        self.node.create_subscription(String, "/fake_robot/action_result",
                                      lambda m: self._add(self.results, json.loads(m.data)), REL)
        self.node.create_subscription(String, "/instruction", lambda m: self._add(self.instructions, m.data), LATCHED)
        self.traj_pub = self.node.create_publisher(JointTrajectory,
                                                   "/scaled_joint_trajectory_controller/joint_trajectory", REL)
        self.grip_pub = self.node.create_publisher(Float64, "/gripper_controller/command", REL)
        self.action_pub = self.node.create_publisher(KeyframeAction, "/pdfactor/action", REL)

    def _add(self, lst, item):
        with self.lock:
            lst.append(item)

    def wait(self, pred, timeout=10.0):
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            with self.lock:
                if pred(self):
                    return True
            time.sleep(0.01)
        return False


def start_cell(context, task="pick_place_bowl", seed=11, **kw):
    cell = SimCell(context, task, **kw)
    lis = Listener(context)
    cell.add_node(lis.node)
    cell.start()
    cell.reset(seed=seed)
    assert lis.wait(lambda rec: len(rec.js) > 5 and len(rec.clouds) > 0, 10), "no joint states / clouds from the cell"
    return cell, lis


def decode_cloud(msg):
    """Generic decode by field name/offset (independent of the sim's packer)."""
    offs = {f.name: (f.offset, f.datatype, f.count) for f in msg.fields}
    raw = np.frombuffer(bytes(msg.data), dtype=np.uint8).reshape(msg.height, msg.row_step)
    pts = raw[:, : msg.width * msg.point_step].reshape(msg.height, msg.width, msg.point_step)

    def col(name, dt):
        o = offs[name][0]
        return pts[..., o : o + 4].copy().view(dt)[..., 0]

    xyz = np.stack([col("x", "<f4"), col("y", "<f4"), col("z", "<f4")], axis=-1)
    rgbu = col("rgb", "<u4")
    rgb = np.stack([(rgbu >> 16) & 255, (rgbu >> 8) & 255, rgbu & 255], axis=-1)
    return xyz, rgb, rgbu


def newest_cloud_after(lis, stamp_ns, timeout=10.0):
    assert lis.wait(lambda rec: any(from_msg_time(m.header.stamp) >= stamp_ns for _, m in rec.clouds), timeout)
    with lis.lock:
        return [m for _, m in lis.clouds if from_msg_time(m.header.stamp) >= stamp_ns][-1]


# ------------------------------------------------------------------------------------- camera

def test_cloud_layout_and_metric_accuracy(rclpy_context):
    cell, lis = start_cell(rclpy_context, "pick_place_bowl", seed=11)
    try:
        w = cell.world
        with w.lock:
            t_now = w.time
            blocks = {b: w.body_pose(b) for b in w.task.blocks}
            colors = {b: w.model.geom_rgba[w.model.geom(b + "_geom").id][:3].copy() for b in w.task.blocks}
        msg = newest_cloud_after(lis, cell.clock.ros_ns(t_now))
        assert msg.header.frame_id == "base_link"
        assert (msg.height, msg.width) == (96, 128)
        assert msg.point_step == 32 and msg.row_step == 32 * 128 and not msg.is_bigendian and not msg.is_dense
        assert [(f.name, f.offset, f.datatype, f.count) for f in msg.fields] == [
            ("x", 0, 7, 1), ("y", 4, 7, 1), ("z", 8, 7, 1), ("rgb", 16, 7, 1)]
        # Stamp = sim time of the render, as ROS time near the wall clock.
        st = cell.clock.sim_time(from_msg_time(msg.header.stamp))
        assert t_now - 1e-6 <= st <= w.time + 1e-6
        assert abs(from_msg_time(msg.header.stamp) - time.time_ns()) < 5e9

        xyz, rgb, _ = decode_cloud(msg)
        ok = np.isfinite(xyz).all(axis=-1)
        assert ok.mean() > 0.95
        p = xyz[ok]
        # Table plane: points on the table top away from every object and the robot.
        on_table = (p[:, 0] > 0.25) & (p[:, 0] < 0.95) & (np.abs(p[:, 1]) < 0.5) & (p[:, 2] < 0.1) & (p[:, 2] > -0.1)
        bowl = w.body_pose("bowl")[0]
        for c in [bowl] + [bp for bp, _ in blocks.values()]:
            on_table &= np.linalg.norm(p[:, :2] - c[:2], axis=1) > 0.1
        t = p[on_table]
        assert len(t) > 2000
        A = np.c_[t[:, 0], t[:, 1], np.ones(len(t))]
        coef, *_ = np.linalg.lstsq(A, t[:, 2], rcond=None)
        assert abs(coef[0]) < 2e-3 and abs(coef[1]) < 2e-3, coef  # level
        assert abs(np.median(t[:, 2]) - TABLE_TOP_Z) < 2e-3
        assert abs(coef[2] + coef[0] * 0.5 - TABLE_TOP_Z) < 2e-3  # plane height at x = 0.5
        # Block top faces: points above each block's footprint lie at its top face height.
        checked = 0
        for b, (c, R) in blocks.items():
            local = (p - c) @ R  # block frame
            top = (np.abs(local[:, 0]) < 0.013) & (np.abs(local[:, 1]) < 0.013) & (local[:, 2] > 0.0)
            if top.sum() < 4:
                continue  # occluded by the arm from this view
            checked += 1
            top_z = c[2] + 0.02
            assert abs(np.median(p[top, 2]) - top_z) < 2e-3, (b, np.median(p[top, 2]), top_z)
            assert np.linalg.norm(p[top, :2].mean(axis=0) - c[:2]) < 6e-3
            # Its colour is its own, not another block's.
            mean = rgb[ok][top].mean(axis=0) / 255.0
            dist = {o: np.linalg.norm(mean / max(mean.max(), 1e-6) - col / col.max()) for o, col in colors.items()}
            assert min(dist, key=dist.get) == b, (b, mean, colors)
        assert checked >= 2
    finally:
        cell.stop()


def test_cloud_rate_noise_and_dropout(rclpy_context):
    cell, lis = start_cell(rclpy_context, "press_button", seed=2, camera_rate_hz=5.0,
                           noise=DepthNoise(enabled=True, dropout=0.03))
    try:
        with lis.lock:
            n0 = len(lis.clouds)
        time.sleep(2.0)
        with lis.lock:
            msgs = [m for _, m in lis.clouds[n0:]]
        assert 7 <= len(msgs) <= 13, len(msgs)  # 5 Hz over 2 s of real time
        stamps = [from_msg_time(m.header.stamp) for m in msgs]
        dt = np.diff(stamps) * 1e-9
        assert np.all(dt > 0) and abs(np.median(dt) - 0.2) < 0.01
        xyz, rgb, rgbu = decode_cloud(msgs[-1])
        bad = ~np.isfinite(xyz).all(axis=-1)
        assert 0.02 < bad.mean() < 0.3
        assert np.all(np.isnan(xyz[bad]).all(axis=-1))  # invalid = NaN x, y and z
        assert np.all(rgbu[bad] == 0)
        # Noisy but unbiased: the table still at its height, with mm-level scatter.
        p = xyz[~bad]
        t = p[(p[:, 0] > 0.3) & (p[:, 0] < 0.9) & (np.abs(p[:, 1]) < 0.45) & (np.abs(p[:, 2]) < 0.02)]
        assert abs(np.median(t[:, 2]) - TABLE_TOP_Z) < 2e-3
        assert 5e-4 < np.std(t[:, 2]) < 6e-3
    finally:
        cell.stop()


# ------------------------------------------------------------------------------------- robot

def js_arrays(items, clock):
    """(sim time s, positions, velocities) of JointState messages."""
    t = np.array([clock.sim_time(from_msg_time(m.header.stamp)) for _, m in items])
    q = np.array([list(m.position) for _, m in items])
    v = np.array([list(m.velocity) for _, m in items])
    return t, q, v


def test_joint_states_rate_names_and_rest(rclpy_context):
    cell, lis = start_cell(rclpy_context, "stack_blocks", seed=1)
    try:
        with lis.lock:
            n0 = len(lis.js)
        time.sleep(1.0)
        with lis.lock:
            items = lis.js[n0:]
        assert len(items) >= 100, len(items)
        m = items[-1][1]
        assert list(m.name) == list(K.ARM_JOINTS) + ["finger_joint"]
        t, q, v = js_arrays(items, cell.clock)
        assert 1.0 / np.median(np.diff(t)) >= 100
        np.testing.assert_allclose(q[-1, :6], K.HOME_Q, atol=3e-3)
        assert abs(q[-1, 6]) < 0.02  # gripper open
        assert np.abs(v).max() < 0.01  # at rest
    finally:
        cell.stop()


def test_trajectory_by_name_with_timing_and_gripper(rclpy_context):
    from builtin_interfaces.msg import Duration
    from std_msgs.msg import Float64
    from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

    cell, lis = start_cell(rclpy_context, "stack_blocks", seed=1)
    try:
        q_mid = K.HOME_Q + np.array([0.2, -0.1, 0.15, 0.1, 0.0, 0.3])
        q_end = K.HOME_Q + np.array([0.4, -0.2, 0.3, 0.2, 0.1, 0.6])
        order = [5, 2, 0, 4, 1, 3]  # joint names deliberately shuffled
        msg = JointTrajectory()
        with cell.world.lock:
            t_start = cell.world.time + 0.3
        msg.header.stamp = to_msg_time(cell.clock.ros_ns(t_start))
        msg.joint_names = [K.ARM_JOINTS[i] for i in order]
        for q, tfs in ((q_mid, 1.0), (q_end, 2.0)):
            pt = JointTrajectoryPoint()
            pt.positions = [float(q[i]) for i in order]
            pt.time_from_start = Duration(sec=int(tfs), nanosec=int((tfs % 1) * 1e9))
            msg.points.append(pt)
        lis.traj_pub.publish(msg)
        end_ns = cell.clock.ros_ns(t_start + 2.6)
        assert lis.wait(lambda rec: rec.js and from_msg_time(rec.js[-1][1].header.stamp) > end_ns, 10)
        with lis.lock:
            t, q, v = js_arrays(lis.js, cell.clock)
        # Not moving before the trajectory's start stamp.
        before = t < t_start - 0.02
        assert np.abs(q[before][-1, :6] - K.HOME_Q).max() < 3e-3
        # At time_from_start = 1 s the arm is at the via point, at 2 s at the end.
        i1 = np.argmin(np.abs(t - (t_start + 1.0)))
        assert np.abs(q[i1, :6] - q_mid).max() < 0.03, q[i1, :6] - q_mid
        assert np.abs(q[-1, :6] - q_end).max() < 5e-3
        # Reported velocities are the real ones (match finite differences) and ~0 at the end.
        moving = (t > t_start + 0.2) & (t < t_start + 1.8)
        fd = np.gradient(q[:, :6], t, axis=0)
        assert np.abs(v[moving, :6]).max() > 0.1
        assert np.abs(fd[moving] - v[moving, :6]).max() < 0.05
        assert np.abs(v[-1]).max() < 0.02

        lis.grip_pub.publish(Float64(data=0.8))
        assert lis.wait(lambda rec: rec.js[-1][1].position[6] > 0.7, 5), "gripper did not close"
        lis.grip_pub.publish(Float64(data=0.0))
        assert lis.wait(lambda rec: rec.js[-1][1].position[6] < 0.05, 5), "gripper did not open"
    finally:
        cell.stop()


def test_an_empty_trajectory_does_not_stop_the_arm_and_a_one_point_hold_does(rclpy_context):
    """As ros2_controllers' JointTrajectoryController: an empty JointTrajectory on the topic is
    refused ("Empty trajectory received.") and the running trajectory goes on; a one-point
    trajectory (the bridge's stop) replaces it and the arm comes to rest there."""
    from builtin_interfaces.msg import Duration
    from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

    cell, lis = start_cell(rclpy_context, "stack_blocks", seed=1)
    try:
        q_end = K.HOME_Q + np.array([0.8, 0.0, 0.0, 0.0, 0.0, 0.0])
        msg = JointTrajectory()
        msg.joint_names = list(K.ARM_JOINTS)
        pt = JointTrajectoryPoint()
        pt.positions = [float(v) for v in q_end]
        pt.time_from_start = Duration(sec=3, nanosec=0)
        msg.points.append(pt)
        lis.traj_pub.publish(msg)
        time.sleep(0.8)
        lis.traj_pub.publish(JointTrajectory(joint_names=list(K.ARM_JOINTS)))
        time.sleep(0.5)
        with cell.world.lock:
            assert float(np.abs(cell.world.arm_qd()).max()) > 0.1, "the empty trajectory stopped the arm"
            q_now = cell.world.arm_q().copy()
        hold = JointTrajectory(joint_names=list(K.ARM_JOINTS))
        hp = JointTrajectoryPoint()
        hp.positions = [float(v) for v in q_now]
        hp.velocities = [0.0] * 6
        hp.time_from_start = Duration(sec=0, nanosec=100_000_000)
        hold.points.append(hp)
        lis.traj_pub.publish(hold)
        time.sleep(1.0)
        with cell.world.lock:
            assert float(np.abs(cell.world.arm_qd()).max()) < 0.02
            q_rest = cell.world.arm_q().copy()
        assert np.abs(q_rest - q_end).max() > 0.2, "stopped short of the trajectory's end"
        assert np.abs(q_rest - q_now).max() < 0.1, q_rest - q_now
    finally:
        cell.stop()


def make_action(cloud_stamp_ns, q_target=None, pos=None, quat=None, gripper_open=True, collision=False, seq=1,
                untrained=False, frame="base_link"):
    from pdfactor_msgs.msg import KeyframeAction

    if q_target is not None:
        T = K.tcp_in_base_link(q_target)
        pos, quat = T[:3, 3], K.quat_xyzw_from_matrix(T[:3, :3])
    m = KeyframeAction()
    m.header.stamp = to_msg_time(cloud_stamp_ns)
    m.header.frame_id = frame
    m.pose.position.x, m.pose.position.y, m.pose.position.z = (float(v) for v in pos)
    m.pose.orientation.x, m.pose.orientation.y, m.pose.orientation.z, m.pose.orientation.w = (float(v) for v in quat)
    m.gripper_open = gripper_open
    m.collision_avoidance = collision
    m.confidence = 0.9
    m.instruction = "test"
    m.sequence = seq
    m.untrained = untrained
    return m


def latest_cloud_stamp(lis):
    with lis.lock:
        return from_msg_time(lis.clouds[-1][1].header.stamp)


def wait_result(lis, seq, timeout=15.0):
    assert lis.wait(lambda rec: any(r["sequence"] == seq for r in rec.results), timeout), f"no result for {seq}"
    with lis.lock:
        return [r for r in lis.results if r["sequence"] == seq][-1]


def test_direct_mode_executes_keyframes_and_rejects_bad_ones(rclpy_context):
    cell, lis = start_cell(rclpy_context, "stack_blocks", seed=1)
    try:
        # Reach a pose given only as a TCP pose (IK inside the robot), and close the gripper.
        q_a = np.array([0.3, -1.2, 1.4, -1.8, -1.5708, 0.5])
        lis.action_pub.publish(make_action(latest_cloud_stamp(lis), q_target=q_a, gripper_open=False, seq=1))
        r = wait_result(lis, 1)
        assert r["result"] == "executed", r
        time.sleep(0.1)
        with lis.lock:
            m = lis.js[-1][1]
        q = np.array(m.position[:6])
        T_reached = K.tcp_in_base_link(q)  # the node's FK on the published joint states
        T_goal = K.tcp_in_base_link(q_a)
        assert np.linalg.norm(T_reached[:3, 3] - T_goal[:3, 3]) < 3e-3
        assert K.rotation_angle(T_reached[:3, :3], T_goal[:3, :3]) < 0.01
        assert m.position[6] > 0.7  # closed (nothing in between)

        # Rejections: untrained, wrong frame, stale cloud, duplicate sequence.
        stamp = latest_cloud_stamp(lis)
        lis.action_pub.publish(make_action(stamp, q_target=K.HOME_Q, seq=2, untrained=True))
        assert wait_result(lis, 2)["reason"].startswith("untrained")
        lis.action_pub.publish(make_action(stamp, q_target=K.HOME_Q, seq=3, frame="world"))
        assert "base_link" in wait_result(lis, 3)["reason"]
        old = cell.episode["start_sim_time"]
        lis.action_pub.publish(make_action(cell.clock.ros_ns(old), q_target=K.HOME_Q, seq=4))
        assert wait_result(lis, 4)["reason"].startswith("stale")
        lis.action_pub.publish(make_action(stamp, pos=[2.0, 0.0, 0.2], quat=[1, 0, 0, 0], seq=5))
        assert wait_result(lis, 5)["result"] == "rejected"
        with lis.lock:
            q_now = np.array(lis.js[-1][1].position[:6])
        np.testing.assert_allclose(q_now, q, atol=3e-3)  # none of them moved the arm

        # Collision avoidance: low-to-low moves detour through the safe height only when asked.
        def tcp_z_during(seq, **kw):
            with lis.lock:
                n0 = len(lis.js)
            lis.action_pub.publish(make_action(latest_cloud_stamp(lis), seq=seq, **kw))
            assert wait_result(lis, seq)["result"] == "executed"
            with lis.lock:
                qs = [np.array(m.position[:6]) for _, m in lis.js[n0:]]
            return max(K.tcp_in_base_link(qq)[2, 3] for qq in qs)

        down = K.quat_xyzw_from_matrix(K.top_down(-np.pi / 2))
        time.sleep(0.3)
        tcp_z_during(6, pos=[0.45, -0.15, 0.08], quat=down)  # only brings the arm to the start (height unchecked)
        time.sleep(0.3)
        z2 = tcp_z_during(7, pos=[0.55, 0.15, 0.08], quat=down, collision=False)
        time.sleep(0.3)
        z3 = tcp_z_during(8, pos=[0.45, -0.15, 0.08], quat=down, collision=True)
        assert z2 < 0.15, z2
        assert z3 > 0.21, z3
    finally:
        cell.stop()


def test_instruction_published_at_episode_start(rclpy_context):
    cell, lis = start_cell(rclpy_context, "press_button", seed=5)
    try:
        assert lis.wait(lambda rec: len(rec.instructions) >= 1, 5)
        first = cell.episode["instruction"]
        with lis.lock:
            assert lis.instructions[-1] == first
        ep = cell.reset(seed=6)
        assert lis.wait(lambda rec: len(rec.instructions) >= 2, 5)
        with lis.lock:
            assert lis.instructions[-1] == ep["instruction"]
        assert "button" in ep["instruction"]
    finally:
        cell.stop()


# ------------------------------------------------------------------- FollowJointTrajectory action

FJT_ACTION = "/scaled_joint_trajectory_controller/follow_joint_trajectory"


class FjtClient:
    """rclpy ActionClient for the cell's FollowJointTrajectory server (spun by the cell's executor)."""

    def __init__(self, context):
        from control_msgs.action import FollowJointTrajectory
        from rclpy.action import ActionClient

        self.FJT = FollowJointTrajectory
        self.node = Node("fjt_test_client", context=context)
        self.client = ActionClient(self.node, FollowJointTrajectory, FJT_ACTION)
        self.lock = threading.Lock()
        self.feedback = []  # (goal uuid bytes, Feedback)

    def goal(self, points, names=K.ARM_JOINTS, **kw):
        """A goal through `points` [(time_from_start s, q in ARM_JOINTS order)], joint names in `names` order."""
        from builtin_interfaces.msg import Duration
        from trajectory_msgs.msg import JointTrajectoryPoint

        g = self.FJT.Goal(**kw)
        g.trajectory.joint_names = list(names)
        for tfs, q in points:
            ns = int(round(tfs * 1e9))
            g.trajectory.points.append(JointTrajectoryPoint(
                positions=[float(q[K.ARM_JOINTS.index(n)]) for n in names],
                time_from_start=Duration(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)))
        return g

    def _on_feedback(self, msg):
        with self.lock:
            self.feedback.append((bytes(msg.goal_id.uuid), msg.feedback))

    def send(self, goal, timeout=5.0):
        """Sends a goal; returns its accepted ClientGoalHandle."""
        assert self.client.wait_for_server(timeout_sec=timeout), "no FollowJointTrajectory server"
        fut = self.client.send_goal_async(goal, feedback_callback=self._on_feedback)
        assert wait_future(fut, timeout), "no goal response"
        handle = fut.result()
        assert handle.accepted
        return handle

    def result(self, handle, timeout=10.0):
        """(GoalStatus status, Result) of an accepted goal."""
        fut = handle.get_result_async()
        assert wait_future(fut, timeout), "no result"
        r = fut.result()
        return r.status, r.result

    def feedback_of(self, handle):
        with self.lock:
            return [f for uid, f in self.feedback if uid == bytes(handle.goal_id.uuid)]


def wait_future(fut, timeout):
    end = time.monotonic() + timeout
    while not fut.done() and time.monotonic() < end:
        time.sleep(0.01)
    return fut.done()


def start_fjt_cell(context):
    cell, lis = start_cell(context, None, seed=0, camera_rate_hz=2.0)
    fjt = FjtClient(context)
    cell.add_node(fjt.node)
    return cell, lis, fjt


def arm_q(cell):
    with cell.world.lock:
        return cell.world.arm_q().copy()


def test_follow_joint_trajectory_action_reaches_the_goal_with_feedback(rclpy_context):
    from action_msgs.msg import GoalStatus

    cell, lis, fjt = start_fjt_cell(rclpy_context)
    try:
        q0 = arm_q(cell)
        q_goal = q0 + np.array([0.3, 0.0, -0.3, 0.0, 0.0, 0.0])
        names = [K.ARM_JOINTS[i] for i in (3, 0, 5, 1, 4, 2)]  # by name, not by position
        n_traj = cell.robot.trajectories
        h = fjt.send(fjt.goal([(0.75, 0.5 * (q0 + q_goal)), (1.5, q_goal)], names=names))
        status, res = fjt.result(h)
        assert status == GoalStatus.STATUS_SUCCEEDED and res.error_code == res.SUCCESSFUL, (status, res)
        np.testing.assert_allclose(arm_q(cell), q_goal, atol=0.01)
        assert cell.robot.trajectories == n_traj + 1
        fb = fjt.feedback_of(h)
        assert len(fb) >= 8, len(fb)  # ~10 Hz over 1.5 s
        assert all(list(f.joint_names) == list(K.ARM_JOINTS) for f in fb)
        mid = [f for f in fb if 0.5 < f.desired.time_from_start.sec + f.desired.time_from_start.nanosec * 1e-9 < 1.0]
        assert mid and abs(mid[0].desired.positions[0] - q0[0]) > 0.05  # the reference moves
        f = fb[-1]
        np.testing.assert_allclose(np.array(f.error.positions),
                                   np.array(f.desired.positions) - np.array(f.actual.positions), atol=1e-9)
    finally:
        cell.stop()


def test_follow_joint_trajectory_action_invalid_goals_abort_without_moving(rclpy_context):
    from action_msgs.msg import GoalStatus
    from control_msgs.msg import JointTolerance

    cell, lis, fjt = start_fjt_cell(rclpy_context)
    try:
        q0 = arm_q(cell)
        R = fjt.FJT.Result
        cases = [
            (fjt.goal([(1.0, q0 + 0.1)], names=K.ARM_JOINTS[:5]), R.INVALID_JOINTS, "missing ['wrist_3_joint']"),
            (fjt.goal([(1.0, q0 + np.array([7.0 - q0[0], 0, 0, 0, 0, 0]))]), R.INVALID_GOAL, "limits"),
            (fjt.goal([]), R.INVALID_GOAL, "empty"),
            (fjt.goal([(1.0, q0), (1.0, q0)]), R.INVALID_GOAL, "increasing"),
            (fjt.goal([(1.0, q0)], goal_tolerance=[JointTolerance(name="finger_joint", position=0.1)]),
             R.INVALID_JOINTS, "finger_joint"),
        ]
        n_traj = cell.robot.trajectories
        for goal, code, words in cases:
            status, res = fjt.result(fjt.send(goal))
            assert status == GoalStatus.STATUS_ABORTED and res.error_code == code and words in res.error_string, \
                (res, words)
        time.sleep(0.2)
        np.testing.assert_allclose(arm_q(cell), q0, atol=2e-3)
        assert cell.robot.trajectories == n_traj
    finally:
        cell.stop()


def test_follow_joint_trajectory_action_preempted_by_a_newer_goal_and_canceled(rclpy_context):
    from action_msgs.msg import GoalStatus

    cell, lis, fjt = start_fjt_cell(rclpy_context)
    try:
        q0 = arm_q(cell)
        q1 = q0 + np.array([0.5, 0, 0, 0, 0, 0])
        q2 = q0 + np.array([0.1, -0.2, 0, 0, 0, 0])
        h1 = fjt.send(fjt.goal([(3.0, q1)]))
        time.sleep(0.5)
        h2 = fjt.send(fjt.goal([(1.0, q2)]))
        s1, r1 = fjt.result(h1, timeout=3.0)
        assert (s1 == GoalStatus.STATUS_ABORTED and r1.error_code == r1.INVALID_GOAL
                and "preempted" in r1.error_string), (s1, r1)
        s2, r2 = fjt.result(h2)
        assert s2 == GoalStatus.STATUS_SUCCEEDED and r2.error_code == 0, (s2, r2)
        np.testing.assert_allclose(arm_q(cell), q2, atol=0.01)

        # Cancel: the arm stops where it is (held), short of the target.
        h3 = fjt.send(fjt.goal([(2.0, q0)]))
        time.sleep(0.6)
        c = h3.cancel_goal_async()
        assert wait_future(c, 3.0) and len(c.result().goals_canceling) == 1
        s3, r3 = fjt.result(h3, timeout=3.0)
        assert s3 == GoalStatus.STATUS_CANCELED, (s3, r3)
        time.sleep(0.3)
        q_a = arm_q(cell)
        time.sleep(0.2)
        np.testing.assert_allclose(arm_q(cell), q_a, atol=2e-3)  # at rest
        assert np.abs(q_a - q0).max() > 0.05 and np.abs(q_a - q2).max() > 0.01  # stopped on the way
    finally:
        cell.stop()
