"""The node's operator controls and its failure behaviour against real rclpy peers:
`/pdfactor/pause` and `/pdfactor/resume` (std_srvs/Trigger), the stop topic, and a panic."""
from __future__ import annotations

import time

import pytest

from conftest import call_trigger, latched_qos, resume_after_release
from test_node import ACTION_TIMEOUT, send_instruction, start_inputs

PAUSED = 6  # PolicyStatus.STATE_PAUSED


def test_pause_and_the_stop_topic_hold_inference_until_resume(harness, pdfactor_node):
    """Paused (by the service or the stop topic) the node publishes no action and says
    `paused`; ~/resume is refused while the stop topic says stop; after ~/resume it infers."""
    from std_msgs.msg import Bool

    node = pdfactor_node()
    start_inputs(harness)
    node.wait_for_log("pdfactor node up", timeout=60)
    r = call_trigger(harness.node, "/pdfactor/pause")
    assert r.success and r.message == "paused"
    send_instruction(harness, "pick up the red block")
    st = harness.recorder.wait_for_status(lambda s: s.state == PAUSED, timeout=20)
    assert st is not None and st.state_name == "paused" and "~/pause" in st.reason, st
    time.sleep(3.0)
    assert harness.recorder.actions == [], "an action while paused"
    stop = harness.node.create_publisher(Bool, "/pdfactor/stop", latched_qos())
    stop.publish(Bool(data=True))
    # Latched: delivered once the node discovers this new writer, which can take a while.
    node.wait_for_log("stop signal: paused", timeout=20)
    r = call_trigger(harness.node, "/pdfactor/resume")
    assert not r.success and "stop topic" in r.message, r
    stop.publish(Bool(data=False))
    time.sleep(0.5)
    assert harness.recorder.actions == []
    assert resume_after_release(harness.node, "/pdfactor/resume").success
    a = harness.recorder.wait_for_action(timeout=ACTION_TIMEOUT)
    assert a is not None, "no action after resume"
    node.assert_alive()


@pytest.mark.timeout(120)
def test_a_panic_in_a_dds_task_gives_an_error_status_and_a_nonzero_exit(harness, pdfactor_node):
    """A DDS task that panics (fault injection): an error status naming the panic, then the
    process exits non-zero within 1 s."""
    from rclpy.qos import qos_profile_sensor_data
    from std_msgs.msg import Empty

    node = pdfactor_node(env={"PDFACTOR_INJECT_PANIC_TOPIC": "/test/panic"})
    start_inputs(harness)
    node.wait_for_log("pdfactor node up", timeout=60)
    pub = harness.node.create_publisher(Empty, "/test/panic", qos_profile_sensor_data)
    assert harness.wait_for_subscribers(pub, 1, timeout=20)
    # Repeated until delivered; the panic's status goes out at once and starts the clock.
    st, end = None, time.monotonic() + 10
    while st is None:
        assert time.monotonic() < end, "no panic status"
        pub.publish(Empty())
        st = next((s for s in harness.recorder.statuses if s.state == 5 and "panic" in s.reason), None)
        time.sleep(0.05)
    t0 = time.monotonic()
    assert st is not None and "injected" in st.reason, st
    code = node.proc.wait(5)
    assert code != 0 and time.monotonic() - t0 < 1.0, (code, node.log_text()[-2000:])


def test_statuses_come_at_the_status_rate_plus_transitions_not_per_joint_state(harness, pdfactor_node):
    """Joint states at 125 Hz and a cloud that went stale: the node's status (reason "stale:
    N s old", new numbers every tick) comes at status_rate_hz (5 Hz in config/test.yaml), not
    once per joint state."""
    import ros_harness as rh

    node = pdfactor_node()
    harness.pubs.start_joint_states(125.0)
    node.wait_for_log("pdfactor node up", timeout=60)
    assert harness.wait_for_subscribers(harness.pubs.cloud, 1, timeout=20)
    # Clouds until the node has one (best effort: those sent before the node's reader has
    # matched this writer are lost), then none: stale after 2 s. No episode yet, so that the
    # node does not infer on them; its idle statuses carry the cloud's age.
    end = time.monotonic() + 20
    while not any(s.cloud_age_s >= 0 for s in harness.recorder.statuses):
        assert time.monotonic() < end, "the node never received a cloud"
        harness.pubs.publish_cloud(rh.make_cloud(stamp=harness.pubs.now()))
        time.sleep(0.125)
    send_instruction(harness, "pick up the red block")
    assert harness.recorder.wait_for_status(lambda s: "stale" in s.reason, timeout=20) is not None
    n0 = len(harness.recorder.statuses)
    time.sleep(5.0)
    n = len(harness.recorder.statuses) - n0
    print(f"{n} statuses in 5 s at status_rate_hz 5 with joint states at 125 Hz")
    assert 15 <= n <= 30, f"{n} statuses in 5 s at 5 Hz"
    node.assert_alive()


def test_an_oversized_instruction_is_refused_with_a_status(harness, pdfactor_node):
    """An instruction over the 4096-byte cap (here 100 kB) is refused with a `rejected` status
    naming the limit and starts no episode; a normal one afterwards does."""
    node = pdfactor_node()
    start_inputs(harness)
    node.wait_for_log("pdfactor node up", timeout=60)
    send_instruction(harness, "pick " * 20000)
    st = harness.recorder.wait_for_status(lambda s: "bytes refused" in s.reason, timeout=20)
    assert st is not None and st.state_name == "rejected" and "4096" in st.reason, st
    time.sleep(2.0)
    assert harness.recorder.actions == []
    send_instruction(harness, "pick up the red block")
    assert harness.recorder.wait_for_action(timeout=ACTION_TIMEOUT) is not None
