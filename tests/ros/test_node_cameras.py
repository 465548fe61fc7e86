"""Two cameras on the node (`topics.points` a list), against real rclpy publishers: a decision
waits for both, naming the camera still to come; once both send, actions follow, and
/diagnostics reports each camera as its own input."""
from __future__ import annotations

import time

from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import PointCloud2

import ros_harness as rh
from test_diagnostics import OK, Diagnostics
from test_node import ACTION_TIMEOUT, assert_valid_action, send_instruction

LEFT = "/left/points"
CAMERAS = ("-p", f"topics.points:=[{rh.TOPIC_POINTS},{LEFT}]")


def left_cloud(stamp):
    """The second camera sees the same table from another side: its own (smaller) image of it."""
    xyz, rgb = rh.scene_arrays(40, 30)
    return rh.make_cloud(xyz, rgb, width=40, height=30, stamp=stamp)


def test_a_decision_waits_for_every_camera_and_names_the_missing_one(harness, pdfactor_node):
    node = pdfactor_node(args=CAMERAS)
    diagnostics = Diagnostics(harness.node, "pdfactor:")
    harness.pubs.start_joint_states(50.0)
    harness.pubs.start_clouds(4.0)
    send_instruction(harness, "press the green button")
    st = harness.recorder.wait_for_status(lambda s: "on /left/points" in s.reason, timeout=ACTION_TIMEOUT)
    assert st is not None, f"no status naming the missing camera; node log:\n{node.log_text()[-3000:]}"
    assert st.reason.endswith("no point cloud received yet on /left/points"), st.reason
    time.sleep(1.0)
    assert harness.recorder.actions == [], "an action without the second camera's cloud"

    left = harness.node.create_publisher(PointCloud2, LEFT, qos_profile_sensor_data)
    harness.node.create_timer(0.25, lambda: left.publish(left_cloud(harness.pubs.now())))
    a = harness.recorder.wait_for_action(timeout=ACTION_TIMEOUT)
    assert a is not None, f"no action with both cameras; node log:\n{node.log_text()[-3000:]}"
    assert_valid_action(a)
    assert "/points, /left/points" in node.log_text(), "the node did not say it listens to both cameras"

    # One diagnostics status per camera, both flowing at about 4 Hz.
    names = (f"pdfactor: points {rh.TOPIC_POINTS}", f"pdfactor: points {LEFT}")
    by_name = diagnostics.wait(
        lambda s: all(n in s and s[n][0] == OK and float(s[n][3]["rate_hz"]) > 2.0 for n in names),
        timeout=12.0)
    assert by_name is not None, "no OK diagnostics status for each camera"
    assert by_name[names[1]][3]["topic"] == LEFT
    node.assert_alive()
