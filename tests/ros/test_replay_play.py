"""`pdfactor replay` and `pdfactor play` on a demonstration recorded by the simulated workcell
(`scripts/record_demos.py`), with seeded random weights (config/test.yaml), so nothing depends on
a trained model.

- replay prints the comparison table (and JSON with --json) and writes an output bag that PyPI
  `rosbags` reads back, building the types from the bag's own schemas, with as many actions as
  the report counts;
- the same recording gives the same actions offline (replay) and live (`pdfactor node` fed by
  `pdfactor play`). The live node keeps only the newest cloud, so it skips a cloud that arrives
  while it is still inferring, and the policy's noise stream then shifts for every later action.
  Played at 0.15× (consecutive clouds at rest, 200 ms apart in the bag, arrive 1.33 s apart; an
  inference takes 20–30 ms on a quiet machine and up to ~1.2 s measured on a 2-core machine under
  a training job and a test suite), every live decision sees the cloud the replay's decision saw,
  so actions are compared per keyframe: same observation cloud (header stamp), same pose (1 mm /
  1e-3 in the quaternion: the live node's latest joint state can differ from the bag-time one by
  a sample, at rest), same flags.
- corrupt bags give an error naming the file and the offset.

Random-weight candidates land at the corners of the scene box, which the reach, step and
collision checks refuse; the test params turn those checks off (this is plumbing, not safety:
tests/ros/test_node_safety.py covers the checks).
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from conftest import BINARY, ENV_SH, ROOT

TASK = "pick_place_bowl"


def _require_binary():
    if not BINARY.exists():
        msg = f"{BINARY} not built (cargo build --release)"
        if os.environ.get("PDFACTOR_REQUIRE_BINARY"):
            pytest.fail(msg)
        pytest.skip(msg)


@pytest.fixture(scope="module")
def demo_bag(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("demos")
    subprocess.run([sys.executable, str(ROOT / "scripts" / "record_demos.py"), "--task", TASK, "--episodes", "1",
                    "--out", str(out)], check=True, cwd=ROOT, capture_output=True)
    bag = out / f"{TASK}_0"
    assert (bag / "metadata.yaml").is_file()
    return bag


def _params(tmp_path: Path) -> Path:
    text = (ROOT / "config" / "test.yaml").read_text().rstrip() + "\n"
    text += ("    safety:\n      check_reach: false\n      check_collision: false\n      max_step_m: 10.0\n"
             "      max_step_deg: 180.0\n")
    p = tmp_path / "replay_params.yaml"
    p.write_text(text)
    return p


def _env(extra: dict[str, str] | None = None) -> dict[str, str]:
    env = dict(os.environ)
    env.update(ENV_SH)
    env.update(extra or {})
    return env


def _replay(bag: Path, params: Path, out: Path | None, *, json_out: bool = False) -> subprocess.CompletedProcess:
    _require_binary()
    cmd = [str(BINARY), "replay", "--bag", str(bag), "--params", str(params)]
    if out is not None:
        cmd += ["--out", str(out)]
    if json_out:
        cmd.append("--json")
    return subprocess.run(cmd, cwd=ROOT, env=_env(), capture_output=True, text=True, timeout=120)


def _bag_messages(bag: Path) -> dict[str, list]:
    from rosbags.highlevel import AnyReader

    out: dict[str, list] = {}
    with AnyReader([bag]) as reader:
        for con, _t, raw in reader.messages():
            out.setdefault(con.topic, []).append(reader.deserialize(raw, con.msgtype))
    return out


def _key(a) -> tuple:
    return (a.episode_id, a.keyframe_index)


def test_replay_prints_the_table_and_writes_a_bag_rosbags_reads(demo_bag, tmp_path):
    params = _params(tmp_path)
    r = _replay(demo_bag, params, tmp_path / "out_table")
    assert r.returncode == 0, r.stderr[-4000:]
    assert "translation error: mean" in r.stdout and "gripper accuracy" in r.stdout, r.stdout
    rj = _replay(demo_bag, params, tmp_path / "out_json", json_out=True)
    assert rj.returncode == 0, rj.stderr[-4000:]
    rep = json.loads(rj.stdout)
    assert rep["actions"] >= 3, rep
    assert rep["expert_keyframes"] == 5 and rep["demo_keyframes"] >= 1, rep
    assert rep["compared"] >= 1 and rep["translation_error_cm"]["n"] == rep["compared"], rep
    assert rep["faults"] == [] and rep["skipped_messages"] == []
    assert f"actions: {rep['actions']} " in r.stdout
    msgs = _bag_messages(tmp_path / "out_json")
    actions = msgs["/pdfactor/action"]
    assert len(actions) == rep["actions"]
    assert len(msgs["/pdfactor/status"]) == rep["statuses"]
    assert len(msgs["/pdfactor/target_pose"]) == rep["actions"]
    assert [a.sequence for a in actions] == list(range(1, len(actions) + 1))
    assert all(a.untrained for a in actions)
    # The table run and the JSON run are the same replay: identical actions.
    again = _bag_messages(tmp_path / "out_table")["/pdfactor/action"]
    assert [(a.header.stamp.sec, a.header.stamp.nanosec, a.pose.position.x, a.gripper_open) for a in again] == \
           [(a.header.stamp.sec, a.header.stamp.nanosec, a.pose.position.x, a.gripper_open) for a in actions]
    rows = rep["rows"]
    assert [row["sequence"] for row in rows] == [a.sequence for a in actions]
    for row, a in zip(rows, actions):
        assert row["position"] == pytest.approx([a.pose.position.x, a.pose.position.y, a.pose.position.z])


def test_replay_refuses_corrupt_and_mistyped_bags(demo_bag, tmp_path):
    params = _params(tmp_path)
    mcap = next(demo_bag.glob("*.mcap"))
    data = mcap.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) * 6 // 10])
    r = _replay(cut, params, None)
    assert r.returncode != 0
    assert "cut.mcap: truncated at offset" in r.stderr, r.stderr[-2000:]
    assert "actions:" in r.stdout, "the messages before the fault are replayed and reported"
    wrong = tmp_path / "wrong.yaml"
    text = params.read_text()
    assert text.count("    topics:\n") == 1
    wrong.write_text(text.replace("    topics:\n", "    topics:\n      points: /expert/keyframe\n"))
    r = _replay(demo_bag, wrong, None)
    assert r.returncode != 0
    assert ("topic '/expert/keyframe' has type pdfactor_msgs/msg/KeyframeAction, not sensor_msgs/msg/PointCloud2"
            in r.stderr), r.stderr[-2000:]
    r = _replay(tmp_path / "nope", params, None)
    assert r.returncode != 0 and "no such file or directory" in r.stderr


@pytest.mark.timeout(300)
def test_live_node_fed_by_play_gives_the_replay_actions(demo_bag, harness, pdfactor_node, ros_domain_id, tmp_path):
    params = _params(tmp_path)
    r = _replay(demo_bag, params, tmp_path / "offline", json_out=True)
    assert r.returncode == 0, r.stderr[-4000:]
    offline = _bag_messages(tmp_path / "offline")["/pdfactor/action"]
    assert len(offline) >= 3

    node = pdfactor_node(params)
    node.wait_for_log("pdfactor node up", timeout=60)
    play = subprocess.run(
        [str(BINARY), "play", "--bag", str(demo_bag), "--rate", "0.15",
         "--topics", "/points", "/joint_states", "/instruction"],
        cwd=ROOT, env=_env({"ROS_DOMAIN_ID": str(ros_domain_id)}), capture_output=True, text=True, timeout=150)
    assert play.returncode == 0, play.stderr[-4000:]
    assert "published 1082 messages" in play.stdout, play.stdout
    harness.recorder.wait_for(lambda rec: len(rec.actions) >= len(offline), timeout=15)
    node.assert_alive()
    live = sorted(harness.recorder.actions, key=_key)
    assert [_key(a) for a in live] == [_key(a) for a in offline], (
        f"live keyframes {[_key(a) for a in live]} vs offline {[_key(a) for a in offline]}\n{node.log_text()[-6000:]}")
    for lv, off in zip(live, offline):
        assert (lv.header.stamp.sec, lv.header.stamp.nanosec) == (off.header.stamp.sec, off.header.stamp.nanosec), \
            "another cloud"
        lp, op = lv.pose.position, off.pose.position
        assert [lp.x, lp.y, lp.z] == pytest.approx([op.x, op.y, op.z], abs=1e-3)
        lq, oq = lv.pose.orientation, off.pose.orientation
        assert [lq.x, lq.y, lq.z, lq.w] == pytest.approx([oq.x, oq.y, oq.z, oq.w], abs=1e-3)
        assert (lv.gripper_open, lv.collision_avoidance) == (off.gripper_open, off.collision_avoidance)


@pytest.mark.timeout(90)
def test_play_loops_filters_topics_and_passes_custom_types_through(demo_bag, harness, ros_domain_id):
    """--loop repeats the bag, --topics selects, and a custom type (pdfactor_msgs/KeyframeAction
    on /expert/keyframe, passed through as recorded CDR) reaches rclpy intact."""
    _require_binary()
    import signal
    import threading
    import time

    from pdfactor_msgs.msg import KeyframeAction
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from std_msgs.msg import String

    got: dict[str, list] = {"expert": [], "instruction": [], "joints": []}
    lock = threading.Lock()

    def keep(kind):
        def cb(msg):
            with lock:
                got[kind].append(msg)
        return cb

    qos = QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE)
    harness.node.create_subscription(KeyframeAction, "/expert/keyframe", keep("expert"), qos)
    harness.node.create_subscription(String, "/instruction", keep("instruction"), qos)
    from sensor_msgs.msg import JointState
    harness.node.create_subscription(JointState, "/joint_states", keep("joints"), qos)
    play = subprocess.Popen(
        [str(BINARY), "play", "--bag", str(demo_bag), "--rate", "20", "--loop",
         "--topics", "/expert/keyframe", "/instruction"],
        cwd=ROOT, env=_env({"ROS_DOMAIN_ID": str(ros_domain_id)}), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
        text=True)
    try:
        deadline = time.monotonic() + 40
        while time.monotonic() < deadline:
            with lock:
                if len(got["expert"]) >= 12:
                    break
            time.sleep(0.05)
    finally:
        play.send_signal(signal.SIGINT)
        out, err = play.communicate(timeout=20)
    assert play.returncode == 0, err[-3000:]
    assert "loop(s)" in out, out
    with lock:
        assert len(got["expert"]) >= 12, f"{len(got['expert'])} expert keyframes received; play said: {out}"
        assert got["joints"] == [], "a topic outside --topics was published"
        assert len(got["instruction"]) >= 2, "the instruction repeats with every loop"
        assert got["instruction"][0].data.startswith("pick up")
        indices = [k.keyframe_index for k in got["expert"]]
    assert indices[:5] == [0, 1, 2, 3, 4], indices
    assert all(k.pose.orientation.w ** 2 + k.pose.orientation.x ** 2 + k.pose.orientation.y ** 2
               + k.pose.orientation.z ** 2 == pytest.approx(1.0, abs=1e-6) for k in got["expert"])


@pytest.mark.timeout(300)
def test_play_of_a_bag_holding_actions_moves_nothing(demo_bag, bridge_env, ros_domain_id, tmp_path):
    """`pdfactor play` of a bag that holds /pdfactor/action (here replay's output) while a bridge
    runs: every replayed action is refused with `age` (its stamp is the recorded cloud's, far
    from the cell's joint states now) and nothing reaches the controller. The bridge executes
    untrained actions in this test so that the age check, not the untrained flag, is what
    refuses them."""
    import yaml

    r = _replay(demo_bag, _params(tmp_path), tmp_path / "out", json_out=True)
    assert r.returncode == 0, r.stderr[-4000:]
    n = json.loads(r.stdout)["actions"]
    assert n >= 3
    doc = yaml.safe_load((ROOT / "config" / "sim_bridge.yaml").read_text())
    doc["pdfactor_bridge"]["ros__parameters"]["execution"]["execute_untrained"] = True
    params = tmp_path / "bridge.yaml"
    params.write_text(yaml.safe_dump(doc))
    cell, client, proc = bridge_env(params=params)
    time.sleep(2.5)  # the recorded stamps are at least this old
    play = subprocess.run([str(BINARY), "play", "--bag", str(tmp_path / "out"), "--topics", "/pdfactor/action"],
                          cwd=ROOT, env=_env({"ROS_DOMAIN_ID": str(ros_domain_id)}), capture_output=True, text=True,
                          timeout=120)
    assert play.returncode == 0, play.stderr[-4000:]

    def refused(c):
        return [s for s in c.statuses if s["state"] == "failed"]

    got = client.wait(lambda c: len(refused(c)) >= n and refused(c), 20)
    assert got, client.statuses[-5:]
    assert {s["check"] for s in got} == {"age"}, got
    time.sleep(0.5)
    assert client.trajectories == []
    assert not any(s["state"] in ("planning", "executing") for s in client.statuses)


def test_play_clock_publishes_the_bag_time(demo_bag, harness, ros_domain_id):
    """--clock 50: /clock carries the bag's time (inside its span, never backwards, at ~50 Hz of
    wall time), for nodes with use_sim_time."""
    _require_binary()
    import threading

    from rclpy.qos import qos_profile_sensor_data
    from rosbags.highlevel import AnyReader
    from rosgraph_msgs.msg import Clock

    with AnyReader([demo_bag]) as reader:
        start_ns, end_ns = reader.start_time, reader.end_time
    got, lock = [], threading.Lock()

    def keep(msg):
        with lock:
            got.append((time.monotonic(), msg.clock.sec * 1_000_000_000 + msg.clock.nanosec))

    harness.node.create_subscription(Clock, "/clock", keep, qos_profile_sensor_data)
    play = subprocess.run(
        [str(BINARY), "play", "--bag", str(demo_bag), "--rate", "4", "--topics", "/instruction", "--clock", "50",
         "--wait-s", "5"],
        cwd=ROOT, env=_env({"ROS_DOMAIN_ID": str(ros_domain_id)}), capture_output=True, text=True, timeout=120)
    assert play.returncode == 0, play.stderr[-3000:]
    time.sleep(0.5)
    with lock:
        stamps = [ns for _, ns in got]
        wall = got[-1][0] - got[0][0] if got else 0.0
    assert len(stamps) > 20, f"{len(stamps)} /clock messages"
    assert all(b >= a for a, b in zip(stamps, stamps[1:])), "the clock went backwards"
    assert start_ns <= stamps[0] and stamps[-1] <= end_ns
    bag_s = (stamps[-1] - stamps[0]) * 1e-9
    assert bag_s == pytest.approx(4 * wall, rel=0.25), (bag_s, wall)
    assert len(stamps) / wall == pytest.approx(50, rel=0.4)
