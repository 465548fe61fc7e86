"""record_demos.py writes rosbag2 MCAP bags with exactly the topics of a real recording, right
counts and stamps, and keyframes that a rest-based extraction can find (no ROS needed)."""
import json

import numpy as np
import pytest
from rosbags.rosbag2 import Reader

import record_demos as R
from sim import cloud as C
from sim import kinematics as K


def read_bag(path):
    ts = R.make_typestore()
    out = {t: [] for t in R.TOPICS}
    with Reader(path) as r:
        types = {c.topic: c.msgtype for c in r.connections}
        for conn, t, raw in r.messages():
            out[conn.topic].append((t, ts.deserialize_cdr(raw, conn.msgtype)))
    return types, out


def ns(stamp):
    return stamp.sec * 1_000_000_000 + stamp.nanosec


@pytest.mark.parametrize("task,compress", [("pick_place_bowl", False), ("open_drawer", True)])
def test_recorded_bag_topics_counts_stamps_and_keyframes(tmp_path, task, compress):
    args = ["--task", task, "--episodes", "1", "--seed", "5", "--out", str(tmp_path)] + (
        ["--compress"] if compress else [])
    assert R.main(args) == 0
    index = json.loads((tmp_path / "index.json").read_text())
    (e,) = index["episodes"]
    assert e["success"] and e["bag"] == f"{task}_5"
    bag = tmp_path / e["bag"]
    assert (bag / "metadata.yaml").exists() and list(bag.glob("*.mcap"))
    assert "storage_identifier: mcap" in (bag / "metadata.yaml").read_text()

    types, msgs = read_bag(bag)
    assert types == R.TOPICS  # exactly these four topics, with these types
    counts = {t: len(v) for t, v in msgs.items()}
    assert counts == e["counts"]
    dur = e["sim_time_s"]
    assert counts["/instruction"] == 1
    assert abs(counts["/joint_states"] - dur * 125) <= 3
    assert abs(counts["/points"] - dur * 5) <= 2
    assert counts["/expert/keyframe"] == e["keyframes"] >= 3

    # Log time == header stamp, increasing; the instruction opens the episode.
    for topic in ("/points", "/joint_states", "/expert/keyframe"):
        times = [t for t, _ in msgs[topic]]
        assert all(b > a for a, b in zip(times, times[1:])), topic
    for topic in ("/points", "/joint_states"):
        assert all(t == ns(m.header.stamp) for t, m in msgs[topic])
    t_instr, instr = msgs["/instruction"][0]
    assert instr.data == e["instruction"]
    assert t_instr == min(t for v in msgs.values() for t, _ in v)

    # Clouds: organized, base_link, table at z = 0.
    _, c0 = msgs["/points"][0]
    assert c0.header.frame_id == "base_link" and (c0.height, c0.width) == (96, 128) and c0.point_step == 32
    xyz, _ = C.unpack_points(c0.data.tobytes(), c0.height, c0.width)
    p = xyz[np.isfinite(xyz).all(axis=-1)]
    table = p[(p[:, 0] > 0.3) & (p[:, 0] < 0.9) & (np.abs(p[:, 2]) < 0.01)]
    assert len(table) > 1000 and abs(np.median(table[:, 2])) < 2e-3

    # Keyframes: stamped with a cloud that existed when issued; each one is reached and rested
    # at (joint speeds ~ 0, FK of the joint states = the keyframe pose) with a cloud taken during
    # that rest, before the next keyframe is issued.
    cloud_t = np.array([t for t, _ in msgs["/points"]])
    js_t = np.array([t for t, _ in msgs["/joint_states"]])
    js_q = np.array([m.position[:6] for _, m in msgs["/joint_states"]])
    js_v = np.array([m.velocity for _, m in msgs["/joint_states"]])
    kfs = msgs["/expert/keyframe"]
    issue_times = [t for t, _ in kfs] + [js_t[-1] + 1]
    for k, (t_issue, kf) in enumerate(kfs):
        assert kf.keyframe_index == k and kf.header.frame_id == "base_link"
        assert ns(kf.header.stamp) in set(cloud_t.tolist()) and ns(kf.header.stamp) <= t_issue
        nxt = issue_times[k + 1]
        before = np.where(js_t < nxt)[0][-1]
        assert np.abs(js_v[before]).max() < 0.02, (k, js_v[before])
        T = K.tcp_in_base_link(js_q[before])
        target = np.array([kf.pose.position.x, kf.pose.position.y, kf.pose.position.z])
        assert np.linalg.norm(T[:3, 3] - target) < 0.01, (k, T[:3, 3], target)
        # A cloud was taken while at rest there.
        rest = np.where((js_t <= js_t[before]) & (np.abs(js_v).max(axis=1) < 0.02))[0]
        start = rest[-1]
        while start - 1 in rest:
            start -= 1
        assert np.any((cloud_t >= js_t[start]) & (cloud_t <= js_t[before])), k


def test_variants_record_one_scene_per_named_object(tmp_path):
    assert R.main(["--task", "press_button", "--episodes", "1", "--seed", "5", "--variants", "2",
                   "--out", str(tmp_path)]) == 0
    eps = json.loads((tmp_path / "index.json").read_text())["episodes"]
    assert [(e["bag"], e["variant"], e["episode_id"]) for e in eps] == [("press_button_5", 0, 0),
                                                                        ("press_button_5v1", 1, 1)]
    assert all(e["success"] for e in eps) and eps[0]["instruction"] != eps[1]["instruction"]
    first = {}
    for e in eps:
        _, msgs = read_bag(tmp_path / e["bag"])
        first[e["bag"]] = msgs["/points"][0][1].data.tobytes()
    assert first["press_button_5"] == first["press_button_5v1"]  # the same scene, the same first cloud
    with pytest.raises(SystemExit):
        R.main(["--task", "open_drawer", "--episodes", "1", "--variants", "3", "--out", str(tmp_path)])
