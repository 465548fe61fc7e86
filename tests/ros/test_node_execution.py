"""The node waits for its executor, against a real rclpy peer speaking the bridge's status
vocabulary (std_msgs/String JSON on /pdfactor/bridge_status): after an action it infers again only
once that action's final status (`done` or `failed`) has come, on a cloud received after it;
progress statuses and other actions' results change nothing; a failure is retried on a new cloud
up to executor.max_failures, one more ends the episode with the failure as its reason; no result
within executor.result_timeout_s ends the episode too."""
from __future__ import annotations

import json
import time

from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy

from test_node import ACTION_TIMEOUT, send_instruction, start_inputs

STATUS_TOPIC = "/pdfactor/bridge_status"
ARGS = ("-p", f"topics.execution_status:={STATUS_TOPIC}", "-p", "executor.max_failures:=1",
        "-p", "executor.result_timeout_s:=4")
IDLE = 0


def ns(t) -> int:
    return t.sec * 1_000_000_000 + t.nanosec


def test_the_node_waits_for_each_result_retries_failures_and_ends_episodes_it_cannot_finish(harness, pdfactor_node):
    from std_msgs.msg import String

    rel = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST, depth=10)
    executor = harness.node.create_publisher(String, STATUS_TOPIC, rel)

    def report(state: str, sequence: int, **kw):
        executor.publish(String(data=json.dumps({"state": state, "sequence": sequence, **kw})))

    node = pdfactor_node(args=ARGS)
    start_inputs(harness)  # clouds at 4 Hz, the arm at rest
    send_instruction(harness, "pick up the red block")
    rec = harness.recorder
    a1 = rec.wait_for_action(timeout=ACTION_TIMEOUT)
    assert a1 is not None and a1.sequence == 1, a1
    assert harness.wait_for_subscribers(executor, 1, timeout=20), "the node never subscribed to the status topic"
    assert rec.wait_for_status(lambda s: "result of action 1" in s.reason, timeout=10) is not None

    # Progress and another action's result: still waiting, over many new clouds at rest.
    report("planning", 1)
    report("executing", 1, duration_s=1.0)
    report("done", 7)
    time.sleep(2.5)
    assert [a.sequence for a in rec.actions] == [1], "an action before the executor's result"

    done_ns = ns(harness.pubs.now())
    report("done", 1)
    a2 = rec.wait_for_action(lambda a: a.sequence == 2, timeout=ACTION_TIMEOUT)
    assert a2 is not None, node.log_text()[-3000:]
    # It answers a cloud taken after the result (the harness stamps clouds when it sends them).
    assert ns(a2.header.stamp) >= done_ns - 100_000_000, (ns(a2.header.stamp) - done_ns) * 1e-9
    assert a2.episode_id == a1.episode_id and a2.keyframe_index == 1
    node.wait_for_log("action 1 done", timeout=5)

    # A failure is retried on a new cloud; a second in a row (max_failures 1) ends the episode.
    report("failed", 2, check="arrival", reason="wrist_3_joint 0.02 rad short of the goal")
    a3 = rec.wait_for_action(lambda a: a.sequence == 3, timeout=ACTION_TIMEOUT)
    assert a3 is not None and a3.keyframe_index == 2
    node.wait_for_log(r"action 2 failed \(arrival: wrist_3_joint .*\); retrying", timeout=5)
    report("failed", 3, check="safety:collision", reason="the gripper hits the cloud")
    st = rec.wait_for_status(lambda s: s.state == IDLE and "ended" in s.reason, timeout=10)
    assert st is not None, node.log_text()[-3000:]
    assert "action 3 failed (safety:collision" in st.reason and "max_failures 1" in st.reason, st.reason
    time.sleep(1.5)
    assert [a.sequence for a in rec.actions] == [1, 2, 3], "an action after the episode ended"

    # A new episode acts at once; its action unanswered, the episode ends after result_timeout_s.
    send_instruction(harness, "pick up the blue block")
    a4 = rec.wait_for_action(lambda a: a.sequence == 4, timeout=ACTION_TIMEOUT)
    assert a4 is not None and a4.episode_id > a1.episode_id and a4.keyframe_index == 0
    st = rec.wait_for_status(lambda s: s.state == IDLE and "no result for action 4" in s.reason, timeout=15)
    assert st is not None and "executor.result_timeout_s" in st.reason, st
    node.wait_for_log("WARN.*no result for action 4", timeout=5)
    assert [a.sequence for a in rec.actions] == [1, 2, 3, 4]
    node.assert_alive()
