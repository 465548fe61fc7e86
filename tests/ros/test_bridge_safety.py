"""The bridge refuses, stops and reports: the adversarial cases of safe execution, with the
release binary in the loop of the simulated cell over real rclpy/FastDDS (the `bridge_env`
fixture: an empty table, the cell without direct execution).

Each test states the expected behaviour in its docstring. "Stopped" is judged in MuJoCo: the
arm's joint speeds fall below 0.02 rad/s and its TCP stays short of the target. Stop latencies
are the bridge's own figure (`stop_latency_ms` in the failed status: from the receipt of the
cause to the stop command) and, for the operator's controls, the time from the request to the
failed status as seen here.
"""
from __future__ import annotations

import signal
import time

import numpy as np
import pytest
import yaml

from bridge_cell import DOWN_XYZW, PARAMS, K, ObstacleMonitor, tcp_now
from conftest import call_trigger, latched_qos, resume_after_release, trigger_client
from sim.world import Obstacle

# A long move across the table: from home (y = +0.13) to y = -0.30, 0.84 rad on the base joint,
# 2.0 s at motion.velocity_scale 0.15 by the bridge's `duration_s`, which a loaded machine
# finished before ~/pause arrived. The tests that stop it mid-motion run it at SLOW_SCALE
# (3.9 s), and make their service clients before the motion starts.
FAR = (0.45, -0.30, 0.20)
SLOW_SCALE = 0.07


def arm_speed(cell) -> float:
    with cell.world.lock:
        return float(np.abs(cell.world.arm_qd()).max())


def wait_moving(cell, client, seq, timeout=20.0):
    """Until action `seq` executes and the arm moves (> 0.1 rad/s)."""
    assert client.wait(lambda c: any(s.get("sequence") == seq and s["state"] == "executing"
                                     for s in c.statuses), timeout), client.statuses[-5:]
    end = time.monotonic() + 5.0
    while arm_speed(cell) < 0.1:
        assert time.monotonic() < end, "the arm never moved"
        time.sleep(0.005)


def wait_stopped(cell, timeout=3.0) -> float:
    """Seconds until the arm is at rest (< 0.02 rad/s for 0.2 s)."""
    t0 = time.monotonic()
    still_since = None
    while time.monotonic() - t0 < timeout:
        if arm_speed(cell) < 0.02:
            still_since = still_since or time.monotonic()
            if time.monotonic() - still_since >= 0.2:
                return still_since - t0
        else:
            still_since = None
        time.sleep(0.005)
    raise AssertionError(f"the arm still moves {timeout} s after the stop ({arm_speed(cell):.3f} rad/s)")


def assert_short_of(cell, target, margin_m=0.05):
    p, _ = tcp_now(cell)
    d = float(np.linalg.norm(p - np.asarray(target)))
    assert d > margin_m, f"the arm reached the target ({d * 1e3:.1f} mm) although it was stopped"


def params_with(tmp_path, **execution) -> str:
    """config/sim_bridge.yaml with overrides: `name=v` sets execution.name, `section__name=v` sets section.name."""
    doc = yaml.safe_load(PARAMS.read_text())
    rp = doc["pdfactor_bridge"]["ros__parameters"]
    for key, value in execution.items():
        section, name = key.split("__") if "__" in key else ("execution", key)
        rp.setdefault(section, {})[name] = value
    out = tmp_path / "bridge.yaml"
    out.write_text(yaml.safe_dump(doc))
    return out


@pytest.mark.timeout(240)
def test_old_duplicate_and_replayed_actions_move_nothing(bridge_env):
    """An action stamped 10 s before the joint states (a stale decision, a bag replay) fails with
    `age`; one stamped 10 s ahead (a skewed clock) too; the same sequence again after it ran
    (a duplicate, a replay of a live session) fails with `sequence`. None reaches the
    controller."""
    cell, client, proc = bridge_env()
    now = client.node.get_clock().now()
    for dt_s in (-10.0, 10.0):
        client.sequence += 1
        a = client.KeyframeAction()
        a.header.stamp = (now + rclpy_duration(dt_s)).to_msg()
        a.header.frame_id = "base_link"
        a.pose.position.x, a.pose.position.y, a.pose.position.z = 0.55, -0.10, 0.20
        o = a.pose.orientation
        o.x, o.y, o.z, o.w = DOWN_XYZW
        a.sequence = client.sequence
        client.pub.publish(a)
        s = client.outcome(client.sequence)
        assert s["state"] == "failed" and s["check"] == "age", s
    assert client.trajectories == []
    seq = client.send((0.55, -0.10, 0.20), DOWN_XYZW)
    assert client.outcome(seq)["state"] == "done"
    n = len(client.trajectories)
    client.sequence -= 1  # the same sequence again, freshly stamped
    again = client.send((0.45, 0.10, 0.25), DOWN_XYZW)
    assert again == seq
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline:
        with client.lock:
            s = [x for x in client.statuses if x.get("sequence") == seq and x.get("check") == "sequence"]
        if s:
            break
        time.sleep(0.05)
    assert s, client.statuses[-5:]
    assert "does not follow" in s[0]["reason"]
    time.sleep(0.5)
    assert len(client.trajectories) == n


def rclpy_duration(s: float):
    from rclpy.duration import Duration

    return Duration(nanoseconds=int(s * 1e9))


@pytest.mark.timeout(240)
def test_pause_stops_the_moving_arm_and_nothing_moves_until_resume(bridge_env, tmp_path):
    """~/pause during a motion stops the arm (failed, check `paused`, a hold trajectory on the
    controller topic); an action while paused fails with `paused` and sends nothing; the idle
    status says `paused`; after ~/resume the next action runs."""
    cell, client, proc = bridge_env(params=params_with(tmp_path, motion__velocity_scale=SLOW_SCALE))
    pause = trigger_client(client.node, "/pdfactor_bridge/pause")
    seq = client.send(FAR, DOWN_XYZW)
    wait_moving(cell, client, seq)
    n = len(client.trajectories)
    t0 = time.monotonic()
    r = call_trigger(client.node, "/pdfactor_bridge/pause", client=pause)
    assert r.success and r.message == "paused"
    s = client.outcome(seq, timeout=5)
    seen_ms = 1e3 * (time.monotonic() - t0)
    assert s["state"] == "failed" and s["check"] == "paused" and s["stopped_by"] == "hold_trajectory", s
    stop_s = wait_stopped(cell)
    assert_short_of(cell, FAR)
    with client.lock:
        hold = client.trajectories[n]
    assert len(hold.points) == 1 and list(hold.points[0].velocities) == [0.0] * 6
    print(f"pause: stop command {s['stop_latency_ms']:.1f} ms after the request's receipt, status "
          f"seen {seen_ms:.0f} ms after the call, arm at rest {stop_s:.2f} s after it")
    blocked = client.send((0.55, -0.10, 0.20), DOWN_XYZW)
    s = client.outcome(blocked, timeout=5)
    assert s["state"] == "failed" and s["check"] == "paused", s
    assert client.wait(lambda c: any(x["state"] == "paused" and x["sequence"] == 0 for x in c.statuses), 5)
    assert len(client.trajectories) == n + 1, "nothing but the hold while paused"
    assert resume_after_release(client.node, "/pdfactor_bridge/resume").success
    after = client.send((0.55, -0.10, 0.20), DOWN_XYZW)
    assert client.outcome(after)["state"] == "done"


@pytest.mark.timeout(240)
def test_the_stop_topic_stops_and_only_resume_after_its_release_moves_again(bridge_env, tmp_path):
    """`/pdfactor/stop` true (a PLC, an operator button) stops the moving arm (`paused`);
    ~/resume is refused while it says stop; its release alone resumes nothing; ~/resume then
    does."""
    from std_msgs.msg import Bool

    cell, client, proc = bridge_env(params=params_with(tmp_path, motion__velocity_scale=SLOW_SCALE))
    stop_pub = client.node.create_publisher(Bool, "/pdfactor/stop", latched_qos())
    seq = client.send(FAR, DOWN_XYZW)
    wait_moving(cell, client, seq)
    stop_pub.publish(Bool(data=True))
    s = client.outcome(seq, timeout=5)
    assert s["check"] == "paused" and "stop signal" in s["reason"], s
    print(f"stop topic: stop command {s['stop_latency_ms']:.1f} ms after the signal's receipt")
    wait_stopped(cell)
    assert_short_of(cell, FAR)
    r = call_trigger(client.node, "/pdfactor_bridge/resume")
    assert not r.success and "stop topic" in r.message, r
    stop_pub.publish(Bool(data=False))
    time.sleep(0.3)
    blocked = client.send((0.55, -0.10, 0.20), DOWN_XYZW)
    assert client.outcome(blocked, timeout=5)["check"] == "paused"
    assert resume_after_release(client.node, "/pdfactor_bridge/resume").success
    after = client.send((0.55, -0.10, 0.20), DOWN_XYZW)
    assert client.outcome(after)["state"] == "done"


@pytest.mark.timeout(240)
def test_sigterm_during_a_motion_stops_the_arm_before_exit(bridge_env, tmp_path):
    """SIGTERM while the arm moves: the bridge stops it (failed, `shutdown`) and exits 0."""
    cell, client, proc = bridge_env(params=params_with(tmp_path, motion__velocity_scale=SLOW_SCALE))
    seq = client.send(FAR, DOWN_XYZW)
    wait_moving(cell, client, seq)
    proc.proc.send_signal(signal.SIGTERM)
    s = client.outcome(seq, timeout=5)
    assert s["check"] == "shutdown" and s["stopped_by"] == "hold_trajectory", s
    assert proc.proc.wait(5) == 0
    wait_stopped(cell)
    assert_short_of(cell, FAR)


@pytest.mark.timeout(240)
def test_a_panic_in_a_dds_task_stops_the_arm_and_exits_nonzero_within_a_second(bridge_env, tmp_path):
    """A DDS task that panics (fault injection) while the arm moves: a failed status with check
    `panic` for the action, the arm stopped, the process gone with a non-zero code within 1 s."""
    from rclpy.qos import qos_profile_sensor_data
    from std_msgs.msg import Empty

    # A slow motion (velocity_scale 0.1: ~6 s), so that the injection, repeated until it is
    # delivered, lands while the arm moves.
    params = params_with(tmp_path, motion__velocity_scale=0.1)
    cell, client, proc = bridge_env(params=params, env_extra={"PDFACTOR_INJECT_PANIC_TOPIC": "/test/panic"})
    pub = client.node.create_publisher(Empty, "/test/panic", qos_profile_sensor_data)
    end = time.monotonic() + 10
    while pub.get_subscription_count() == 0:
        assert time.monotonic() < end, "the bridge never subscribed to the injection topic"
        time.sleep(0.05)
    seq = client.send(FAR, DOWN_XYZW)
    wait_moving(cell, client, seq)
    # The clock starts at the panic's status (the injection's first delivery may take a while).
    end = time.monotonic() + 10
    while not client.wait(lambda c: any(x.get("check") == "panic" for x in c.statuses), 0.05):
        assert time.monotonic() < end, "no panic status"
        pub.publish(Empty())
    s = client.outcome(seq, timeout=1)
    t0 = time.monotonic()
    assert s["check"] == "panic" and "injected" in s["reason"], s
    code = proc.proc.wait(5)
    exit_s = time.monotonic() - t0
    assert code != 0 and exit_s < 1.0, (code, exit_s, proc.log_text()[-2000:])
    wait_stopped(cell)
    assert_short_of(cell, FAR)


@pytest.mark.timeout(240)
def test_joint_states_that_stop_during_a_motion_stop_the_arm(bridge_env, tmp_path):
    """The bridge reads joint states through a relay that the test cuts mid-motion: after
    staleness.joint_states_s (0.5 s) it stops the arm (`joint_states_stale`)."""
    from rclpy.qos import qos_profile_sensor_data
    from sensor_msgs.msg import JointState

    params = params_with(tmp_path, topics__joint_states="/relay/joint_states", motion__velocity_scale=SLOW_SCALE)
    cell, client, proc = bridge_env(params=params)
    relay = {"on": True}
    out = client.node.create_publisher(JointState, "/relay/joint_states", qos_profile_sensor_data)

    def forward(m):
        with client.lock:
            on = relay["on"]
        if on:
            out.publish(m)

    client.node.create_subscription(JointState, "/joint_states", forward, qos_profile_sensor_data)
    time.sleep(0.5)
    seq = client.send(FAR, DOWN_XYZW)
    wait_moving(cell, client, seq)
    with client.lock:
        relay["on"] = False
    s = client.outcome(seq, timeout=5)
    assert s["check"] == "joint_states_stale", s
    wait_stopped(cell)
    assert_short_of(cell, FAR)
    print(f"joint states cut: stop command {s['stop_latency_ms']:.1f} ms after they went stale")


# A 6 cm cube parked under the table, dropped into the arm's path mid-motion.
DROP = Obstacle("drop", (0.0, 0.0, -3.0), (0.03, 0.03, 0.03))
PARKED = (0.0, 0.0, -3.0)
SIDES = [(0.45, -0.30, 0.20), (0.45, 0.30, 0.20)]


@pytest.mark.timeout(300)
@pytest.mark.parametrize("interface,trials", [("topic", 3), ("action", 2)])
def test_a_box_dropped_into_the_moving_arms_path_stops_it_untouched(bridge_env, tmp_path, interface, trials):
    """Mid-motion a box appears on the remaining straight joint path (at 75 % of it, the arm
    being at 15-40 %): the next cloud shows it, the bridge stops the arm (`scene`) and MuJoCo
    records no contact with the box, on both interfaces. Prints the stop latencies (cloud
    receipt → stop command)."""
    mon = ObstacleMonitor(DROP.name)
    params = params_with(tmp_path, interface=interface)
    cell, client, proc = bridge_env(obstacles=[DROP], params=params, monitor=mon)
    latencies = []
    for k in range(trials):
        target = SIDES[k % 2]
        with cell.world.lock:
            q0 = cell.world.arm_q().copy()
        seq = client.send(target, DOWN_XYZW)
        st = client.wait(lambda c: next((s for s in c.statuses if s.get("sequence") == seq
                                         and s["state"] in ("executing", "failed")), None), 20)
        assert st and st["state"] == "executing", st
        goal_q = np.asarray(st["goal_q"])
        span = goal_q - q0

        def progress():
            with cell.world.lock:
                q = cell.world.arm_q()
            return float(np.dot(q - q0, span) / np.dot(span, span))

        end = time.monotonic() + 5
        while progress() < 0.15:
            assert time.monotonic() < end, "the arm never moved"
            time.sleep(0.002)
        at = progress()
        assert at < 0.4, f"too late to drop the box ({at:.2f} of the path)"
        center = K.tcp_in_base_link(q0 + 0.75 * span)[:3, 3]
        with cell.world.lock:
            cell.world.move_obstacle(DROP.name, center)
        s = client.outcome(seq, timeout=10)
        assert s["state"] == "failed" and s["check"] == "scene", (s, proc.log_text()[-2000:])
        latencies.append(s["stop_latency_ms"])
        wait_stopped(cell)
        assert_short_of(cell, target)
        assert mon.contacts == [], f"the arm touched the dropped box: {mon.contacts[:3]}"
        with cell.world.lock:
            cell.world.move_obstacle(DROP.name, PARKED)
        time.sleep(0.5)
    print(f"{interface}: scene stops, cloud receipt to stop command (ms): "
          f"{[round(v, 1) for v in latencies]}, median {float(np.median(latencies)):.1f}, "
          f"closest approach {1e3 * mon.min_distance:.0f} mm")
    assert float(np.median(latencies)) <= 100.0


@pytest.mark.timeout(240)
def test_an_action_flood_while_the_arm_moves_runs_one_at_a_time(bridge_env, tmp_path):
    """50 actions in a burst while the arm moves (a trigger flood upstream): the motion in
    progress finishes, every waiting action but the newest fails with `superseded`, the newest
    runs; the controller gets exactly two trajectories. Every action gets a final status.
    (The slow motion outlasts execution.max_action_age_s: the newest action waits for it.)"""
    params = params_with(tmp_path, motion__velocity_scale=SLOW_SCALE, max_action_age_s=10.0)
    cell, client, proc = bridge_env(params=params)
    first = client.send(FAR, DOWN_XYZW)
    wait_moving(cell, client, first)
    burst = [client.send((0.50, 0.0, 0.25), DOWN_XYZW) for _ in range(50)]
    assert client.outcome(first)["state"] == "done"
    assert client.outcome(burst[-1])["state"] == "done"
    finals = {s["sequence"]: s for s in client.statuses if s["state"] in ("done", "failed")}
    assert all(finals[k]["check"] == "superseded" for k in burst[:-1]), [finals.get(k) for k in burst[:3]]
    assert len(client.trajectories) == 2
    proc.assert_alive()


@pytest.mark.timeout(240)
def test_joint_state_fuzz_never_moves_the_arm_or_crashes_the_bridge(bridge_env, tmp_path):
    """The bridge's only joint states are malformed (lengths that do not match, NaN, a joint
    twice, no arm joints) or oddly stamped (zero, 1000 s ahead, jumping back): the malformed ones
    are ignored (an action then fails with `joint_states`), the oddly stamped ones make the
    action fail with `age`. Nothing reaches the controller and the bridge stays up; then valid
    joint states make the same action run."""
    from rclpy.qos import qos_profile_sensor_data
    from sensor_msgs.msg import JointState

    from bridge_cell import K

    cell, client, proc = bridge_env(params=params_with(tmp_path, topics__joint_states="/fuzz/joint_states"))
    pub = client.node.create_publisher(JointState, "/fuzz/joint_states", qos_profile_sensor_data)
    names = list(K.ARM_JOINTS)
    home = [float(v) for v in K.HOME_Q]
    now = client.node.get_clock().now()

    def js(name, position, stamp=None):
        m = JointState(name=name, position=position)
        m.header.stamp = (stamp if stamp is not None else client.node.get_clock().now()).to_msg()
        return m

    malformed = [
        js(names, home[:5]),
        js(names, [float("nan")] + home[1:]),
        js(names + ["elbow_joint"], home + [home[2]]),
        js(["a", "b"], [0.0, 0.0]),
    ]
    for m in malformed:
        for _ in range(20):
            pub.publish(m)
            time.sleep(0.005)
        seq = client.send((0.55, -0.10, 0.20), DOWN_XYZW)
        s = client.outcome(seq, timeout=10)
        assert s["check"] == "joint_states", (m.name, list(m.position), s)
    from rclpy.time import Time

    for stamp in (Time(), now + rclpy_duration(1000.0), now + rclpy_duration(-500.0)):
        for _ in range(20):
            pub.publish(js(names, home, stamp))
            time.sleep(0.005)
        seq = client.send((0.55, -0.10, 0.20), DOWN_XYZW)
        s = client.outcome(seq, timeout=10)
        assert s["check"] == "age", (stamp, s)
    assert client.trajectories == []
    proc.assert_alive()
    # Joint states stamped 1 s behind the camera (clock skew within max_action_age_s) are fine.
    stop = {"on": False}

    def stream():
        while not stop["on"]:
            with cell.world.lock:
                q = [float(v) for v in cell.world.arm_q()]
            pub.publish(js(names, q, client.node.get_clock().now() + rclpy_duration(-1.0)))
            time.sleep(0.01)

    import threading

    t = threading.Thread(target=stream, daemon=True)
    t.start()
    try:
        time.sleep(0.3)
        seq = client.send((0.55, -0.10, 0.20), DOWN_XYZW)
        assert client.outcome(seq)["state"] == "done"
    finally:
        stop["on"] = True
        t.join(2)
