"""The pdfactor node against real rclpy peers: valid scenes give actions; every bad input gives
a status with its reason and no action, and the node goes on serving."""
from __future__ import annotations

import math
import time

import pytest

import ros_harness as rh

SCENE_MIN = (0.2, -0.5, -0.05)  # config/test.yaml
SCENE_MAX = (1.0, 0.5, 0.6)
ACTION_TIMEOUT = 40.0


def start_inputs(h: rh.HarnessNode, *, cloud_factory=None, joints=None, cloud_rate=4.0):
    if joints is not None:
        h.pubs.set_joints(joints)
    h.pubs.start_joint_states(50.0)
    h.pubs.start_clouds(cloud_rate, factory=cloud_factory)


def send_instruction(h: rh.HarnessNode, text: str):
    assert h.wait_for_subscribers(h.pubs.instruction, 1, timeout=20), "node never subscribed to /instruction"
    h.pubs.publish_instruction(text)


def assert_valid_action(a):
    p, q = a.pose.position, a.pose.orientation
    for v in (p.x, p.y, p.z, q.x, q.y, q.z, q.w):
        assert math.isfinite(v)
    for v, lo, hi in zip((p.x, p.y, p.z), SCENE_MIN, SCENE_MAX):
        assert lo - 1e-6 <= v <= hi + 1e-6, f"action {v} outside [{lo}, {hi}]"
    norm = math.sqrt(q.x ** 2 + q.y ** 2 + q.z ** 2 + q.w ** 2)
    assert abs(norm - 1.0) < 1e-4, norm
    assert a.header.frame_id == "base_link"
    assert 0.0 <= a.confidence <= 1.0


def test_valid_scene_gives_action_pose_markers_and_latency(harness, pdfactor_node):
    node = pdfactor_node()
    start_inputs(harness)
    send_instruction(harness, "pick up the red block")
    a = harness.recorder.wait_for_action(timeout=ACTION_TIMEOUT)
    assert a is not None, "no KeyframeAction within the timeout"
    assert_valid_action(a)
    assert a.instruction == "pick up the red block"
    assert a.sequence == 1 and a.keyframe_index == 0 and a.episode_id >= 1
    assert a.untrained, "config/test.yaml runs random weights: actions must say untrained"
    st = harness.recorder.wait_for_status(lambda s: s.state == 3 and s.last_action_sequence >= 1, timeout=10)
    assert st is not None and st.state_name == "action_published"
    assert st.latency_total_ms > 0.0 and st.latency_decode_ms > 0.0
    assert st.untrained and "UNTRAINED" in st.reason
    assert harness.recorder.wait_for(lambda r: r.target_poses and r.markers, timeout=10)
    tp = harness.recorder.target_poses[0]
    assert (tp.pose.position.x, tp.pose.position.y) == (a.pose.position.x, a.pose.position.y)
    assert any(m.type == 7 and len(m.points) >= 1 for m in harness.recorder.markers[0].markers), "candidate markers"
    # A second cloud taken at rest gives the next keyframe of the same episode.
    a2 = harness.recorder.wait_for_action(lambda x: x.sequence == 2, timeout=ACTION_TIMEOUT)
    assert a2 is not None and a2.keyframe_index == 1 and a2.episode_id == a.episode_id
    node.assert_alive()


@pytest.mark.parametrize("defect,reason", [
    ("wrong_point_step", "point_step"),
    ("missing_field", "no 'z' field"),
    ("nan", "no finite point"),
    ("wrong_frame", "from 'camera_link' to 'base_link'"),
    ("truncated", "data holds"),
])
def test_malformed_cloud_is_rejected_with_reason_then_valid_cloud_served(harness, pdfactor_node, defect, reason):
    node = pdfactor_node()
    bad = {"on": True}

    def factory():
        return rh.make_cloud(stamp=harness.pubs.now(), defect=defect if bad["on"] else None)

    start_inputs(harness, cloud_factory=factory)
    send_instruction(harness, "press the green button")
    st = harness.recorder.wait_for_status(lambda s: s.state == 4, timeout=ACTION_TIMEOUT)
    assert st is not None, "no rejected status for a malformed cloud"
    assert st.state_name == "rejected" and reason in st.reason, st.reason
    time.sleep(1.0)
    assert harness.recorder.actions == [], "a malformed cloud produced an action"
    node.assert_alive()
    bad["on"] = False
    a = harness.recorder.wait_for_action(timeout=ACTION_TIMEOUT)
    assert a is not None, "node did not serve the valid cloud after the malformed ones"
    assert_valid_action(a)


def test_empty_instruction_gives_idle_status_and_no_action(harness, pdfactor_node):
    node = pdfactor_node()
    start_inputs(harness)
    send_instruction(harness, "")
    st = harness.recorder.wait_for_status(lambda s: s.state == 0 and "empty instruction" in s.reason, timeout=20)
    assert st is not None, [s.reason for s in harness.recorder.statuses]
    time.sleep(1.5)
    assert harness.recorder.actions == []
    # An instruction then ends the wait; an empty one ends the episode again.
    harness.pubs.publish_instruction("open the drawer")
    assert harness.recorder.wait_for_action(timeout=ACTION_TIMEOUT) is not None
    harness.pubs.publish_instruction("")
    st = harness.recorder.wait_for_status(lambda s: s.state == 0 and "ended by an empty instruction" in s.reason,
                                          timeout=20)
    assert st is not None
    node.assert_alive()


def test_unknown_joint_names_give_status_and_no_action(harness, pdfactor_node):
    node = pdfactor_node()
    harness.pubs.start_clouds(4.0)
    names = ["joint_a", "joint_b", "joint_c", "joint_d", "joint_e", "joint_f"]
    stop = {"bad": True}

    def publish_bad():
        if stop["bad"]:
            msg = rh.make_joint_state(rh.HOME_POSITIONS, stamp=harness.pubs.now())
            msg.name = names
            harness.pubs.joint_states.publish(msg)
        else:
            harness.pubs.publish_joint_state()

    harness.node.create_timer(0.02, publish_bad)
    send_instruction(harness, "stack the blue block on the yellow block")
    st = harness.recorder.wait_for_status(lambda s: "joint states unusable" in s.reason, timeout=ACTION_TIMEOUT)
    assert st is not None, [s.reason for s in harness.recorder.statuses[-5:]]
    assert "shoulder_pan_joint" in st.reason and st.state == 1
    time.sleep(1.0)
    assert harness.recorder.actions == []
    stop["bad"] = False
    a = harness.recorder.wait_for_action(timeout=ACTION_TIMEOUT)
    assert a is not None
    assert_valid_action(a)
    node.assert_alive()


def test_publisher_restart_is_survived(rclpy_context, pdfactor_node):
    node = pdfactor_node()
    first = rh.HarnessNode(context=rclpy_context)
    try:
        start_inputs(first)
        send_instruction(first, "pick up the red block")
        assert first.recorder.wait_for_action(timeout=ACTION_TIMEOUT) is not None
    finally:
        first.close()
    time.sleep(1.0)
    second = rh.HarnessNode(context=rclpy_context)
    try:
        start_inputs(second)
        send_instruction(second, "press the red button")
        a = second.recorder.wait_for_action(lambda x: x.instruction == "press the red button", timeout=ACTION_TIMEOUT)
        assert a is not None, "no action after the publishers restarted"
        assert_valid_action(a)
    finally:
        second.close()
    node.assert_alive()


def test_trigger_topic_when_auto_trigger_is_off(harness, pdfactor_node, tmp_path):
    params = tmp_path / "manual.yaml"
    text = (rh_root() / "config" / "test.yaml").read_text()
    params.write_text(text.replace("settle_time_s: 0.2", "settle_time_s: 0.2\n      auto: false"))
    node = pdfactor_node(params)
    start_inputs(harness)
    send_instruction(harness, "open the drawer")
    st = harness.recorder.wait_for_status(lambda s: "trigger" in s.reason, timeout=ACTION_TIMEOUT)
    assert st is not None
    assert harness.recorder.actions == []
    harness.pubs.trigger()
    a = harness.recorder.wait_for_action(timeout=ACTION_TIMEOUT)
    assert a is not None
    node.assert_alive()


def rh_root():
    from pathlib import Path
    return Path(rh.__file__).resolve().parents[1]
