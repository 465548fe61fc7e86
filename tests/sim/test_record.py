"""record_demos.py writes rosbag2 MCAP bags with exactly the topics of a real recording, right
counts and stamps, and keyframes that a rest-based extraction can find (no ROS needed)."""
import json

import numpy as np
import pytest
from rosbags.rosbag2 import Reader

import record_demos as R
from sim import cloud as C
from sim import frames as F
from sim import kinematics as K
from sim.cell import camera_specs
from sim.world import World, WorldConfig


def read_bag(path, with_schemas=False):
    ts = R.make_typestore()
    with Reader(path) as r:
        types = {c.topic: c.msgtype for c in r.connections}
        schemas = {c.topic: c.msgdef.data for c in r.connections}
        out = {t: [] for t in types}
        for conn, t, raw in r.messages():
            out[conn.topic].append((t, ts.deserialize_cdr(raw, conn.msgtype)))
    return (types, out, schemas) if with_schemas else (types, out)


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


def test_optical_camera_frame_records_tf_static_first_and_a_cloud_per_camera(tmp_path):
    """--camera-frame optical: one /tf_static at the bag's start (the calibration error in it),
    each camera's cloud on /<name>/points in its optical frame, points in the true frame."""
    w, h = 64, 48
    assert R.main(["--task", "press_button", "--episodes", "1", "--seed", "5", "--out", str(tmp_path),
                   "--width", str(w), "--height", str(h), "--cameras", "front,left", "--camera-frame", "optical",
                   "--calib-error-m", "0.01", "--calib-error-deg", "0.5"]) == 0
    (e,) = json.loads((tmp_path / "index.json").read_text())["episodes"]
    assert e["success"] and e["cameras"] == ["front", "left"] and e["camera_frame"] == "optical"
    assert e["calib_error"] == {"error_m": 0.01, "error_deg": 0.5, "seed": 5}
    types, msgs, schemas = read_bag(tmp_path / e["bag"], with_schemas=True)
    assert types == {"/front/points": "sensor_msgs/msg/PointCloud2", "/left/points": "sensor_msgs/msg/PointCloud2",
                     "/joint_states": "sensor_msgs/msg/JointState", "/instruction": "std_msgs/msg/String",
                     "/expert/keyframe": "pdfactor_msgs/msg/KeyframeAction", "/tf_static": "tf2_msgs/msg/TFMessage"}
    assert "geometry_msgs/TransformStamped[] transforms" in schemas["/tf_static"]
    with Reader(tmp_path / e["bag"]) as r:
        (tf_conn,) = [c for c in r.connections if c.topic == "/tf_static"]
        (qos,) = tf_conn.ext.offered_qos_profiles
    assert (qos.durability.name, qos.reliability.name, qos.depth) == ("TRANSIENT_LOCAL", "RELIABLE", 1)
    counts = {t: len(v) for t, v in msgs.items()}
    assert counts == e["counts"] and counts["/tf_static"] == 1
    assert counts["/front/points"] == counts["/left/points"] >= 3

    (t_tf, tf), = msgs["/tf_static"]
    assert t_tf == min(t for v in msgs.values() for t, _ in v)
    assert {ns(ts.header.stamp) for ts in tf.transforms} == {t_tf}
    by_child = {ts.child_frame_id: ts for ts in tf.transforms}
    assert sorted((ts.header.frame_id, c) for c, ts in by_child.items()) == [
        ("base_link", "front_camera_link"), ("base_link", "left_camera_link"),
        ("front_camera_link", "front_camera_color_optical_frame"),
        ("left_camera_link", "left_camera_color_optical_frame")]

    def pose(ts):
        t, q = ts.transform.translation, ts.transform.rotation
        T = np.eye(4)
        T[:3, :3] = K.matrix_from_quat_xyzw([q.x, q.y, q.z, q.w])
        T[:3, 3] = [t.x, t.y, t.z]
        return T

    cams = camera_specs(("front", "left"), w, h)
    truth = World(None, WorldConfig(cameras=cams))
    for cam in cams:
        recorded = pose(by_child[f"{cam.name}_camera_link"]) @ pose(by_child[f"{cam.name}_camera_color_optical_frame"])
        true_pos, true_R = truth.camera_pose_cv(cam)
        assert np.linalg.norm(recorded[:3, 3] - true_pos) == pytest.approx(0.01, abs=1e-6)
        assert K.rotation_angle(recorded[:3, :3], true_R) == pytest.approx(np.radians(0.5), abs=1e-6)
        # Clouds: stamped as the bag time, in the optical frame; through the TRUE camera pose the
        # table lies at z = 0 (the calibration error is only in the published transform).
        clouds = msgs[f"/{cam.name}/points"]
        assert all(t == ns(c.header.stamp) for t, c in clouds)
        _, c0 = clouds[0]
        assert c0.header.frame_id == F.optical_frame(cam.name) and (c0.height, c0.width) == (h, w)
        xyz, _ = C.unpack_points(c0.data.tobytes(), c0.height, c0.width)
        p = xyz[np.isfinite(xyz).all(axis=-1)].astype(np.float64) @ true_R.T + true_pos
        table = p[(p[:, 0] > 0.3) & (p[:, 0] < 0.9) & (np.abs(p[:, 2]) < 0.01)]
        assert len(table) > 200 and abs(np.median(table[:, 2])) < 2e-3, cam.name
    assert [t for t, _ in msgs["/front/points"]] == [t for t, _ in msgs["/left/points"]]

    # A calibration error without the optical frame (nothing published to carry it) is refused.
    with pytest.raises(SystemExit):
        R.main(["--task", "press_button", "--episodes", "1", "--out", str(tmp_path), "--calib-error-m", "0.01"])
