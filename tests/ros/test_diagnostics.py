"""/diagnostics (diagnostic_msgs/DiagnosticArray) from `pdfactor node` and `pdfactor bridge`,
read by a real rclpy subscriber as rqt_robot_monitor or Foxglove would: the rate of the
reports, the input rates and ages against what the test itself published or received, the
levels (OK while the inputs flow, WARN naming the cloud once it is stale), and the bridge's
outcome counts and last refusal."""
from __future__ import annotations

import threading
import time

import pytest
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy

from bridge_cell import DOWN_XYZW
from conftest import wait_locked

OK, WARN, ERROR = 0, 1, 2
RELIABLE = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST, depth=50)
BEST_EFFORT = QoSProfile(reliability=ReliabilityPolicy.BEST_EFFORT, history=HistoryPolicy.KEEP_LAST, depth=50)
RATE_WINDOW_S = 5.0  # the diagnostics' sliding window


class Diagnostics:
    """Every DiagnosticArray on /diagnostics whose statuses start with `prefix`, with its
    receipt time (monotonic)."""

    def __init__(self, node, prefix: str):
        from diagnostic_msgs.msg import DiagnosticArray

        self.prefix, self.lock, self.arrays = prefix, threading.Lock(), []
        self.sub = node.create_subscription(DiagnosticArray, "/diagnostics", self._on, RELIABLE)

    def _on(self, msg):
        if msg.status and msg.status[0].name.startswith(self.prefix):
            with self.lock:
                self.arrays.append((time.monotonic(), msg))

    def wait(self, pred, timeout: float, after: float = 0.0):
        """The newest array received after `after` for which pred(statuses by name) holds."""
        def find():
            for t, a in reversed(self.arrays):
                if t < after:
                    break
                by_name = statuses(a)
                if pred(by_name):
                    return by_name
            return None
        return wait_locked(self.lock, find, timeout)

    def times(self) -> list[float]:
        with self.lock:
            return [t for t, _ in self.arrays]


def statuses(array) -> dict[str, tuple[int, str, str, dict[str, str]]]:
    """name -> (level, message, hardware_id, values)."""
    return {s.name: (s.level[0] if isinstance(s.level, bytes) else int(s.level), s.message, s.hardware_id,
                     {kv.key: kv.value for kv in s.values}) for s in array.status}


def window_rate(times: list[float], now: float) -> float:
    recent = [t for t in times if t > now - RATE_WINDOW_S]
    return (len(recent) - 1) / (now - recent[0]) if len(recent) >= 2 else 0.0


def assert_reports_at_about_1_hz(diag: Diagnostics, n: int = 5, timeout: float = 15.0):
    assert wait_locked(diag.lock, lambda: len(diag.arrays) >= n, timeout), \
        f"{len(diag.arrays)} diagnostic arrays in {timeout} s"
    t = diag.times()[-n:]
    period = (t[-1] - t[0]) / (n - 1)
    assert 0.75 <= period <= 1.35, f"diagnostics every {period:.2f} s, diagnostics.rate_hz is 1"


@pytest.mark.timeout(120)
def test_node_reports_input_rates_ages_and_warns_on_a_stale_cloud(harness, pdfactor_node):
    node = pdfactor_node()
    diag = Diagnostics(harness.node, "pdfactor: ")
    cloud_times, lock = [], threading.Lock()

    def publish_cloud():
        harness.pubs.publish_cloud()
        with lock:
            cloud_times.append(time.monotonic())

    harness.pubs.start_joint_states(50.0)
    cloud_timer = harness.node.create_timer(0.25, publish_cloud)
    assert harness.wait_for_subscribers(harness.pubs.instruction, 1, timeout=20), "node never subscribed"
    harness.pubs.publish_instruction("pick up the red block")
    assert harness.recorder.wait_for_action(timeout=40) is not None, "no action"
    time.sleep(RATE_WINDOW_S + 0.5)  # the node's rate windows fill with flowing inputs

    assert_reports_at_about_1_hz(diag)
    now = time.monotonic()
    s = diag.wait(lambda s: True, timeout=3.0, after=now)
    assert s is not None, "no diagnostics"
    with lock:
        published_hz = window_rate(cloud_times, time.monotonic())
    assert set(s) == {"pdfactor: policy", "pdfactor: points", "pdfactor: joint_states", "pdfactor: instruction"}
    level, message, hw, v = s["pdfactor: policy"]
    assert level == OK, f"inputs flow, the policy acts: {message} {v}"
    assert hw == "ur5e" and v["untrained"] == "true", (hw, v)
    assert int(v["actions_published"]) >= 1 and int(v["latency_samples"]) >= 1, v
    p50, p95 = float(v["inference_latency_p50_ms"]), float(v["inference_latency_p95_ms"])
    assert 0.0 < p50 <= p95 < float(v["latency_budget_ms"]), v
    assert float(v["decision_latency_p95_ms"]) >= p95 * 0.5, v
    assert v["state"] and v["reason"], v
    _, _, _, pts = s["pdfactor: points"]
    rate = float(pts["rate_hz"])
    assert abs(rate - published_hz) <= 0.25 * published_hz, f"node says {rate} Hz, published {published_hz:.2f} Hz"
    assert float(pts["age_s"]) < 1.0 and pts["topic"] == "/points", pts
    _, _, _, js = s["pdfactor: joint_states"]
    assert 25.0 <= float(js["rate_hz"]) <= 60.0 and float(js["age_s"]) < 0.5, js
    _, _, _, ins = s["pdfactor: instruction"]
    assert ins["received"] == "1" and float(ins["age_s"]) > RATE_WINDOW_S, ins
    node.assert_alive()

    # The camera stops: stale after staleness.cloud_s (2 s in config/test.yaml), by name.
    cloud_timer.cancel()
    stopped = time.monotonic()
    s = diag.wait(lambda s: s["pdfactor: policy"][0] == WARN, timeout=8.0, after=stopped)
    assert s is not None, f"no WARN after the cloud stopped: {diag.arrays[-1][1] if diag.arrays else None}"
    with lock:
        last_cloud = cloud_times[-1]
    assert time.monotonic() - last_cloud >= 2.0, "warned before the cloud was stale"
    level, message, _, _ = s["pdfactor: policy"]
    assert "points: stale" in message and "staleness.cloud_s" in message, message
    assert s["pdfactor: points"][0] == WARN and s["pdfactor: joint_states"][0] == OK, s
    assert float(s["pdfactor: points"][3]["age_s"]) > 2.0
    node.assert_alive()


@pytest.mark.timeout(240)
def test_bridge_reports_joint_state_rate_and_its_outcomes(bridge_env):
    cell, client, proc = bridge_env()
    diag = Diagnostics(client.node, "pdfactor_bridge: ")
    js_times, js_stamp, lock = [], [], threading.Lock()

    def on_joint_state(m):
        with lock:
            js_times.append(time.monotonic())
            js_stamp[:] = [m.header.stamp]

    def send(position, age_s: float) -> int:
        """An action stamped `age_s` before the newest joint state (the sim's clock, which may
        run slower than the wall clock)."""
        a = client.KeyframeAction()
        with lock:
            ns = js_stamp[0].sec * 10**9 + js_stamp[0].nanosec - int(age_s * 1e9)
        a.header.stamp.sec, a.header.stamp.nanosec = divmod(ns, 10**9)
        a.header.frame_id = "base_link"
        a.pose.position.x, a.pose.position.y, a.pose.position.z = position
        a.pose.orientation.x, a.pose.orientation.y, a.pose.orientation.z, a.pose.orientation.w = DOWN_XYZW
        client.sequence += 1
        a.sequence, a.gripper_open, a.confidence = client.sequence, True, 1.0
        client.pub.publish(a)
        return a.sequence

    from sensor_msgs.msg import JointState

    client.node.create_subscription(JointState, "/joint_states", on_joint_state, BEST_EFFORT)
    time.sleep(RATE_WINDOW_S + 0.5)
    assert_reports_at_about_1_hz(diag)
    s = diag.wait(lambda s: True, timeout=3.0, after=time.monotonic())
    assert s is not None, "no bridge diagnostics"
    with lock:
        sim_hz = window_rate(js_times, time.monotonic())
    assert set(s) == {"pdfactor_bridge: execution", "pdfactor_bridge: joint_states", "pdfactor_bridge: points"}
    level, message, hw, v = s["pdfactor_bridge: execution"]
    # Clouds at 5 Hz of sim time may be slower than staleness.cloud_s on a loaded machine (WARN);
    # with joint states flowing the bridge is never in ERROR.
    assert level in (OK, WARN) and "joint_states" not in message, message
    assert v["state"] == "idle" and v["actions_done"] == "0" and hw == "ur5e", v
    _, _, _, js = s["pdfactor_bridge: joint_states"]
    assert sim_hz > 10.0, f"the sim publishes joint states at {sim_hz:.1f} Hz"
    assert abs(float(js["rate_hz"]) - sim_hz) <= 0.25 * sim_hz, \
        f"bridge says {js['rate_hz']} Hz, the test sees {sim_hz:.1f} Hz"
    assert float(js["age_s"]) < 0.5, js

    seq = send((0.55, -0.10, 0.20), age_s=0.0)
    assert client.outcome(seq)["state"] == "done", proc.log_text()[-2000:]
    s = diag.wait(lambda s: s["pdfactor_bridge: execution"][3]["actions_done"] == "1", timeout=5.0)
    assert s is not None, "done count never 1"
    v = s["pdfactor_bridge: execution"][3]
    assert float(v["planning_latency_p50_ms"]) > 0.0 and float(v["execution_time_p50_ms"]) > 0.0, v
    assert v["actions_refused"] == "0" and v["actions_failed"] == "0", v

    # An action whose observation is 10 s older than the arm's state (execution.max_action_age_s 2 s).
    refused = send((0.55, 0.05, 0.25), age_s=10.0)
    out = client.outcome(refused)
    assert (out["state"], out["check"]) == ("failed", "age"), out
    s = diag.wait(lambda s: s["pdfactor_bridge: execution"][3]["actions_refused"] == "1", timeout=5.0)
    assert s is not None, "refusal never counted"
    level, message, _, v = s["pdfactor_bridge: execution"]
    assert v["last_refusal_check"] == "age" and "max_action_age_s" in v["last_refusal"], v
    assert v["last_refusal_sequence"] == str(refused) and v["actions_done"] == "1", v
    assert level in (OK, WARN) and "joint_states" not in message, message
    proc.assert_alive()
