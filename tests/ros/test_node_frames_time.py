"""The node against real rclpy peers as a camera driver, a calibration and a simulator publish:
clouds in a camera's optical frame with the calibration on /tf_static (a late static
broadcaster too), and `use_sim_time` with /clock (nothing goes stale while the clock stands
still; staleness follows it when it moves on)."""
from __future__ import annotations

import threading
import time

import numpy as np

import ros_harness as rh
from conftest import latched_qos
from sim.kinematics import quat_xyzw_from_matrix
from test_node import ACTION_TIMEOUT, assert_valid_action, rh_root, send_instruction

OPTICAL = "front_camera_color_optical_frame"
LINK = "front_camera_link"
# The simulated cell's front camera, roughly: 1.2 m in front of the robot, 0.6 m up, looking back
# and down at the table.
BASE_FROM_LINK_T = np.array([1.2, 0.05, 0.6])
PITCH = 0.6  # rad, about the link's y axis (down)
YAW = np.pi  # looking back at the robot


def base_from_link_rotation() -> np.ndarray:
    cy, sy, cp, sp = np.cos(YAW), np.sin(YAW), np.cos(PITCH), np.sin(PITCH)
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    return rz @ ry


LINK_FROM_OPTICAL = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


def optical_cloud(stamp):
    """The harness's default scene, expressed in the optical frame."""
    xyz, rgb = rh.scene_arrays(64, 48)
    r = base_from_link_rotation() @ LINK_FROM_OPTICAL
    in_optical = (xyz.reshape(-1, 3).astype(np.float64) - BASE_FROM_LINK_T) @ r
    return rh.make_cloud(in_optical.reshape(xyz.shape).astype(np.float32), rgb, frame_id=OPTICAL, stamp=stamp)


def static_transforms(stamp):
    from geometry_msgs.msg import Quaternion, Transform, TransformStamped, Vector3
    from tf2_msgs.msg import TFMessage

    def ts(parent, child, t, r):
        m = TransformStamped()
        m.header.stamp, m.header.frame_id, m.child_frame_id = stamp, parent, child
        q = [float(v) for v in quat_xyzw_from_matrix(r)]
        m.transform = Transform(translation=Vector3(x=float(t[0]), y=float(t[1]), z=float(t[2])),
                                rotation=Quaternion(x=q[0], y=q[1], z=q[2], w=q[3]))
        return m

    return TFMessage(transforms=[ts("base_link", LINK, BASE_FROM_LINK_T, base_from_link_rotation()),
                                 ts(LINK, OPTICAL, (0.0, 0.0, 0.0), LINK_FROM_OPTICAL)])


def test_optical_frame_clouds_wait_for_tf_static_and_then_give_actions(harness, pdfactor_node):
    """Without a transform every cloud is refused with a status naming both frames; once a
    (late) static broadcaster publishes the calibration the node answers with base_link
    actions inside the scene."""
    from tf2_msgs.msg import TFMessage

    node = pdfactor_node()
    harness.pubs.start_joint_states(50.0)
    harness.pubs.start_clouds(4.0, factory=lambda: optical_cloud(harness.pubs.now()))
    send_instruction(harness, "press the green button")
    st = harness.recorder.wait_for_status(lambda s: s.state == 4, timeout=ACTION_TIMEOUT)
    assert st is not None, "no rejected status for a cloud without its transform"
    assert f"from '{OPTICAL}' to 'base_link'" in st.reason and "never been published" in st.reason, st.reason
    time.sleep(1.0)
    assert harness.recorder.actions == [], "an action from a cloud that could not be placed"
    # A static broadcaster that comes late: transient local, so the node still gets it.
    pub = harness.node.create_publisher(TFMessage, "/tf_static", latched_qos())
    pub.publish(static_transforms(harness.pubs.now()))
    a = harness.recorder.wait_for_action(timeout=ACTION_TIMEOUT)
    assert a is not None, f"no action after /tf_static; node log:\n{node.log_text()[-3000:]}"
    assert_valid_action(a)
    node.assert_alive()


def sim_time_params(tmp_path):
    params = tmp_path / "sim_time.yaml"
    text = (rh_root() / "config" / "test.yaml").read_text()
    text = text.replace("settle_time_s: 0.2", "settle_time_s: 0.2\n      auto: false")
    params.write_text(text.replace("    base_frame: base_link", "    base_frame: base_link\n    use_sim_time: true"))
    return params


class SimClock:
    """Publishes /clock at 100 Hz from 1000 s on, joint states (50 Hz) and clouds (4 Hz)
    stamped with it, while `running`; `jump(s)` moves the clock alone."""

    def __init__(self, h: rh.HarnessNode):
        from rclpy.qos import qos_profile_sensor_data
        from rosgraph_msgs.msg import Clock

        self.h, self.t, self.running, self.stop = h, 1000.0, True, False
        self.clock_pub = h.node.create_publisher(Clock, "/clock", qos_profile_sensor_data)
        self.Clock = Clock
        self.thread = threading.Thread(target=self.loop, daemon=True)
        self.thread.start()

    def publish_clock(self):
        self.clock_pub.publish(self.Clock(clock=rh.to_time(self.t)))

    def jump(self, dt_s: float):
        self.t += dt_s
        self.publish_clock()

    def loop(self):
        k = 0
        while not self.stop:
            time.sleep(0.01)
            if not self.running:
                continue
            self.t += 0.01
            k += 1
            self.publish_clock()
            if k % 2 == 0:
                self.h.pubs.joint_states.publish(rh.make_joint_state(rh.HOME_POSITIONS, stamp=rh.to_time(self.t)))
            if k % 25 == 0:
                self.h.pubs.cloud.publish(rh.make_cloud(stamp=rh.to_time(self.t)))


def test_use_sim_time_nothing_goes_stale_while_the_clock_stands_still(harness, pdfactor_node, tmp_path):
    """use_sim_time: statuses are stamped with /clock; 3 s of wall time with the clock and the
    inputs stopped give no stale input; 3 s more of sim time without inputs does."""
    node = pdfactor_node(sim_time_params(tmp_path))
    clock = SimClock(harness)
    try:
        node.wait_for_log("pdfactor node up", timeout=60)
        send_instruction(harness, "open the drawer")
        fresh = harness.recorder.wait_for_status(lambda s: "trigger topic" in s.reason, timeout=30)
        assert fresh is not None, [s.reason for s in harness.recorder.statuses][-5:]
        stamp_s = fresh.header.stamp.sec + fresh.header.stamp.nanosec * 1e-9
        assert 1000.0 <= stamp_s <= clock.t + 0.5, f"status stamped {stamp_s}, not on /clock ({clock.t})"
        assert 0.0 <= fresh.cloud_age_s < 0.5 and 0.0 <= fresh.joint_state_age_s < 0.2, fresh
        clock.running = False
        time.sleep(0.3)
        n = len(harness.recorder.statuses)
        time.sleep(3.0)
        during = harness.recorder.statuses[n:]
        assert not [s.reason for s in during if "stale" in s.reason], [s.reason for s in during]
        clock.jump(3.0)
        st = harness.recorder.wait_for_status(lambda s: "stale" in s.reason, timeout=10)
        assert st is not None, "3 s of sim time without inputs left nothing stale"
        assert 2.9 < st.cloud_age_s < 3.5 or 2.9 < st.joint_state_age_s < 3.5, st
        node.assert_alive()
    finally:
        clock.stop = True
        clock.thread.join(2)
