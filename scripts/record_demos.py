#!/usr/bin/env python3
"""Record scripted-expert demonstrations as rosbag2 MCAP bags (one bag per episode).

    .venv/bin/python scripts/record_demos.py --task pick_place_bowl --episodes 10 --out demos/ [--seed 0]
        [--cameras front,left] [--camera-frame base_link|optical] [--calib-error-m M --calib-error-deg D]

Each episode is simulated with the expert in the loop and written, straight from the sim loop
(no DDS in between, nothing lost), to ``OUT/<task>_<seed>/`` (metadata.yaml + .mcap), with what
a real teleoperated recording of the cell has:
  /points          sensor_msgs/msg/PointCloud2   organized, base_link, xyz + packed rgb (5 Hz)
  /joint_states    sensor_msgs/msg/JointState    six UR joints + finger_joint (125 Hz)
  /instruction     std_msgs/msg/String           once, at the episode start
plus, for checking keyframe extraction,
  /expert/keyframe pdfactor_msgs/msg/KeyframeAction  one per expert keyframe, logged when the
                   expert commands it; header.stamp = the stamp of the latest /points cloud then
                   (the observation it answers, as the policy's actions do), pose = TCP target in
                   base_link, gripper_open / collision_avoidance as the expert sets them,
                   keyframe_index = its index, confidence 1.
With ``--camera-frame optical`` the clouds are recorded as a real camera driver publishes them:
  /points          (one camera) or /<name>/points per camera (several: /front/points,
                   /left/points)  sensor_msgs/msg/PointCloud2, organized, each in its camera's
                   ``<name>_camera_color_optical_frame`` (z forward, x right, y down)
  /tf_static       tf2_msgs/msg/TFMessage  one message, the first of the bag (bag time = its
                   stamp = the episode start): base_link -> ``<name>_camera_link`` (the hand-eye
                   calibration, off by exactly ``--calib-error-m`` metres and ``--calib-error-deg``
                   degrees in directions seeded by ``--calib-seed``, default ``--seed``, the same
                   for every episode of a run) and ``<name>_camera_link`` ->
                   ``<name>_camera_color_optical_frame`` for each camera; offered QoS in
                   metadata.yaml: reliable, transient local, depth 1 (so a replay latches it)
instead of the merged base_link /points; the points themselves stay in the true optical frame.
Every message's bag timestamp equals its header stamp (sim time mapped to ROS time; /instruction:
the episode start). After each keyframe the expert holds still until a cloud at rest has been
captured, and at the end for ``--tail`` seconds. ``OUT/index.json`` lists the episodes (task, seed,
variant, instruction, success, message counts, bag path, cameras, camera_frame, calib_error).
Failed episodes are kept only with --keep-failed.

``--variants N`` records each seed's scene N times, instructing a different object each time
(``Task.variant``: same layout, colours and noise; only the named object changes). Variant 0 is
the seed's own episode, ``OUT/<task>_<seed>``; variant v > 0 is ``OUT/<task>_<seed>v<v>``.
stack_blocks offers 6: variants 3–5 swap the top and bottom blocks of variants 0–2. open_drawer
offers 2: variant 1 mirrors the scene (the cabinet on the other side of the table, the drawer
pulled the other way).

``--wordings extra`` draws each instruction from the task's training wordings and the extra
training paraphrases of ``sim/extra_wordings.py`` together (by a generator of its own, so the
scenes are those of ``--wordings training``).
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

import sim  # noqa: F401  (sets MUJOCO_GL before mujoco is imported)
from sim import cloud as C
from sim import frames as F
from sim.camera import TF_STATIC_TOPIC, capture_streams, cloud_streams
from sim.camera_options import add_camera_args, camera_options
from sim.expert import run_episode
from sim.extra_wordings import use_extra_wordings
from sim.kinematics import ARM_JOINTS, GRIPPER_CLOSED, GRIPPER_JOINT
from sim.robosuite_tasks import TASKS as ROBOSUITE_TASKS
from sim.tasks import TASKS, make_task
from sim.world import World, WorldConfig

ROOT = Path(__file__).resolve().parents[1]

KEYFRAME_MSG = ROOT / "msg" / "msg" / "KeyframeAction.msg"
CLOUD_TYPE = "sensor_msgs/msg/PointCloud2"
TF_TYPE = "tf2_msgs/msg/TFMessage"
TOPICS = {  # the default (base_link) recording
    "/points": CLOUD_TYPE,
    "/joint_states": "sensor_msgs/msg/JointState",
    "/instruction": "std_msgs/msg/String",
    "/expert/keyframe": "pdfactor_msgs/msg/KeyframeAction",
}


def bag_topics(streams, camera_frame: str = "base_link") -> dict:
    """Topic -> type of a recording: the cloud streams (sim.camera.cloud_streams), the other
    topics of TOPICS and, in optical mode, /tf_static."""
    out = {s.topic: CLOUD_TYPE for s in streams}
    out.update((t, ty) for t, ty in TOPICS.items() if t != "/points")
    if camera_frame == "optical":
        out[TF_STATIC_TOPIC] = TF_TYPE
    return out


def latched_qos():
    """Reliable, transient local, keep last 1 (tf2_ros's static broadcaster), as rosbags Qos."""
    from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime

    never = QosTime(sec=0, nsec=0)
    return Qos(history=QosHistory.KEEP_LAST, depth=1, reliability=QosReliability.RELIABLE,
               durability=QosDurability.TRANSIENT_LOCAL, deadline=never, lifespan=never,
               liveliness=QosLiveliness.AUTOMATIC, liveliness_lease_duration=never,
               avoid_ros_namespace_conventions=False)


def make_typestore():
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    ts = get_typestore(Stores.ROS2_JAZZY)
    ts.register(get_types_from_msg(KEYFRAME_MSG.read_text(), "pdfactor_msgs/msg/KeyframeAction"))
    return ts


class BagEpisodeWriter:
    """Serialises sim state into one rosbag2 bag with the rosbags typestore."""

    def __init__(self, path: Path, typestore, compress: bool = False, topics: dict | None = None):
        from rosbags.rosbag2 import StoragePlugin, Writer
        from rosbags.rosbag2.enums import CompressionFormat, CompressionMode

        self.ts = typestore
        self.topics = dict(topics or TOPICS)
        self.writer = Writer(path, version=9, storage_plugin=StoragePlugin.MCAP)
        if compress:
            self.writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
        self.writer.open()
        # add_connection takes each type's message definition (the MCAP schema) from the typestore.
        # /tf_static is offered latched, as its static broadcaster offers it (ros2 bag play then
        # republishes it transient local).
        qos = {TF_STATIC_TOPIC: [latched_qos()]}
        self.conns = {t: self.writer.add_connection(t, ty, typestore=typestore, offered_qos_profiles=qos.get(t, ()))
                      for t, ty in self.topics.items()}
        self.counts = {t: 0 for t in self.topics}
        T = typestore.types
        self.Time = T["builtin_interfaces/msg/Time"]
        self.Header = T["std_msgs/msg/Header"]
        self.T = T

    def _time(self, ns):
        return self.Time(sec=int(ns // 1_000_000_000), nanosec=int(ns % 1_000_000_000))

    def _write(self, topic, msg, ns):
        self.writer.write(self.conns[topic], int(ns), self.ts.serialize_cdr(msg, self.topics[topic]))
        self.counts[topic] += 1

    def cloud(self, xyz, rgb, ns, topic: str = "/points", frame_id: str = "base_link"):
        T = self.T
        h, w, _ = xyz.shape
        fields = [T["sensor_msgs/msg/PointField"](name=n, offset=o, datatype=C.FLOAT32, count=1) for n, o in C.FIELDS]
        msg = T[CLOUD_TYPE](
            header=self.Header(stamp=self._time(ns), frame_id=frame_id), height=h, width=w, fields=fields,
            is_bigendian=False, point_step=C.POINT_STEP, row_step=C.POINT_STEP * w,
            data=np.frombuffer(C.pack_points(xyz, rgb), dtype=np.uint8), is_dense=False)
        self._write(topic, msg, ns)

    def tf_static(self, transforms, ns):
        """One tf2_msgs/TFMessage with every sim.frames.Transform, all stamped ns."""
        T = self.T
        out = []
        for tr in transforms:
            tx, ty, tz = (float(v) for v in tr.translation_m)
            qx, qy, qz, qw = (float(v) for v in tr.quat_xyzw())
            out.append(T["geometry_msgs/msg/TransformStamped"](
                header=self.Header(stamp=self._time(ns), frame_id=tr.parent), child_frame_id=tr.child,
                transform=T["geometry_msgs/msg/Transform"](
                    translation=T["geometry_msgs/msg/Vector3"](x=tx, y=ty, z=tz),
                    rotation=T["geometry_msgs/msg/Quaternion"](x=qx, y=qy, z=qz, w=qw))))
        self._write(TF_STATIC_TOPIC, T[TF_TYPE](transforms=out), ns)

    def joint_state(self, world, ns):
        q, qd, eff = world.arm_q(), world.arm_qd(), world.arm_effort()
        msg = self.T["sensor_msgs/msg/JointState"](
            header=self.Header(stamp=self._time(ns), frame_id=""),
            name=list(ARM_JOINTS) + [GRIPPER_JOINT],
            position=np.array(list(q) + [float(np.clip(world.finger_q(), 0.0, GRIPPER_CLOSED))], dtype=np.float64),
            velocity=np.array(list(qd) + [world.finger_qd()], dtype=np.float64),
            effort=np.array(list(eff) + [0.0], dtype=np.float64))
        self._write("/joint_states", msg, ns)

    def instruction(self, text, ns):
        self._write("/instruction", self.T["std_msgs/msg/String"](data=text), ns)

    def keyframe(self, kf, index, episode_id, instruction, cloud_ns, ns):
        T = self.T
        pose = T["geometry_msgs/msg/Pose"](
            position=T["geometry_msgs/msg/Point"](x=float(kf.pos[0]), y=float(kf.pos[1]), z=float(kf.pos[2])),
            orientation=T["geometry_msgs/msg/Quaternion"](x=float(kf.quat[0]), y=float(kf.quat[1]), z=float(kf.quat[2]),
                                                          w=float(kf.quat[3])))
        msg = T["pdfactor_msgs/msg/KeyframeAction"](
            header=self.Header(stamp=self._time(cloud_ns), frame_id="base_link"), pose=pose,
            gripper_open=bool(kf.gripper_open), collision_avoidance=bool(kf.collision_avoidance), confidence=1.0,
            instruction=instruction, episode_id=int(episode_id), keyframe_index=int(index), sequence=int(index),
            untrained=False)
        self._write("/expert/keyframe", msg, ns)

    def close(self):
        self.writer.close()


def episode_name(task: str, seed: int, variant: int = 0) -> str:
    """The bag's directory name; what follows the last ``_`` is the scene (the seed) and, for
    variant v > 0, ``v<v>``."""
    return f"{task}_{seed}" if variant == 0 else f"{task}_{seed}v{variant}"


def record_episode(world, out_dir: Path, seed: int, episode_id: int, typestore, epoch_ns: int, *, camera_rate=5.0,
                   js_rate=125.0, noise: C.DepthNoise | None = None, tail_s=0.5, compress=False, keep_failed=False,
                   variant: int = 0, camera_frame: str = "base_link", calibration: F.CalibrationError | None = None,
                   extra_wordings: bool = False):
    """Simulate one expert episode (the scene of ``seed``, instructing its ``variant``-th target)
    and write it as a bag; ``extra_wordings``: its instruction drawn from the task's training
    templates and ``sim.extra_wordings`` together. Returns the index entry."""
    noise = noise or C.DepthNoise()
    calibration = calibration or F.CalibrationError()
    cams = world.config.cameras
    streams = cloud_streams(cams, camera_frame)
    rng = np.random.default_rng(seed + 7)
    world.task.variant = variant
    if extra_wordings:
        use_extra_wordings(world.task, seed, variant)
    world.reset(seed=seed)
    ep = world.episode
    name = episode_name(world.task.name, seed, variant)
    bag_path = out_dir / name
    if bag_path.exists():
        import shutil

        shutil.rmtree(bag_path)
    bw = BagEpisodeWriter(bag_path, typestore, compress, bag_topics(streams, camera_frame))
    t0 = world.time
    ns = lambda t: epoch_ns + int(round((t - t0) * 1e9))  # noqa: E731
    if camera_frame == "optical":  # what a static broadcaster latches, first in the bag
        bw.tf_static(F.camera_transforms(world, cams, calibration), ns(t0))
    state = {"next_cloud": t0, "next_js": t0, "last_cloud_ns": None, "clouds_at": []}
    cam_period, js_period = 1.0 / camera_rate, 1.0 / js_rate

    def sample(w):
        t = w.time
        if t + 1e-9 >= state["next_js"]:
            bw.joint_state(w, ns(t))
            state["next_js"] += js_period
        if t + 1e-9 >= state["next_cloud"]:
            for s, xyz, rgb in capture_streams(w, streams, camera_frame, noise, rng):
                bw.cloud(xyz, rgb, ns(t), s.topic, s.frame_id)
            state["last_cloud_ns"] = ns(t)
            state["clouds_at"].append(t)
            state["next_cloud"] += cam_period

    def hold_until_cloud(w):
        n = len(state["clouds_at"])
        while len(state["clouds_at"]) == n:
            w.step(nsteps=2)
            sample(w)
        w.step(nsteps=2)
        sample(w)

    # Episode start: first cloud + joint state, then the instruction.
    sample(world)
    bw.instruction(ep["instruction"], ns(world.time))

    def on_keyframe(w, i, kf):
        bw.keyframe(kf, i, episode_id, ep["instruction"], state["last_cloud_ns"], ns(w.time))

    def after_keyframe(w, i, kf):
        hold_until_cloud(w)

    res = run_episode(world, seed, on_keyframe=on_keyframe, step_hook=sample, after_keyframe=after_keyframe,
                      chunk=2, reset=False)
    t_end = world.time + tail_s
    while world.time < t_end:
        world.step(nsteps=2)
        sample(world)
    bw.close()
    entry = {"task": world.task.name, "seed": seed, "variant": variant, "episode_id": episode_id,
             "instruction": ep["instruction"], "success": res.success, "keyframes": res.keyframes,
             "sim_time_s": round(world.time - t0, 3), "bag": name, "counts": dict(bw.counts), "start_ns": epoch_ns,
             "cameras": [c.name for c in cams], "camera_frame": camera_frame,
             "calib_error": ({"error_m": calibration.error_m, "error_deg": calibration.error_deg,
                              "seed": calibration.seed} if camera_frame == "optical" else None)}
    if not res.success and not keep_failed:
        import shutil

        shutil.rmtree(bag_path)
        entry["bag"] = None
    return entry


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--task", required=True, choices=sorted(TASKS) + sorted(ROBOSUITE_TASKS),
                    help="robosuite_*: robosuite's scene and physics (docs/robosuite.md), its agentview camera")
    ap.add_argument("--episodes", type=int, required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("--seed", type=int, default=0, help="first episode seed; episode i uses seed + i")
    ap.add_argument("--camera-rate", type=float, default=5.0)
    ap.add_argument("--js-rate", type=float, default=125.0)
    ap.add_argument("--width", type=int, default=128)
    ap.add_argument("--height", type=int, default=96)
    add_camera_args(ap)
    ap.add_argument("--noise", action="store_true", help="Kinect-like depth noise and dropout")
    ap.add_argument("--compress", action="store_true", help="zstd-compressed MCAP chunks")
    ap.add_argument("--keep-failed", action="store_true")
    ap.add_argument("--variants", type=int, default=1,
                    help="record each scene this many times, each instructing a different object "
                         "(1..n_variants of the task)")
    ap.add_argument("--wordings", choices=("training", "extra"), default="training",
                    help="extra: each instruction drawn from the task's training wordings and the "
                         "extra training paraphrases of sim/extra_wordings.py together")
    a = ap.parse_args(argv)
    if a.wordings == "extra" and a.task in ROBOSUITE_TASKS:
        ap.error(f"--wordings extra: robosuite's task {a.task} has no extra wordings")
    n_variants = {**TASKS, **ROBOSUITE_TASKS}[a.task].n_variants
    if not 1 <= a.variants <= n_variants:
        ap.error(f"--variants {a.variants}: task {a.task} offers 1..{n_variants} (objects an instruction can name)")
    cam = camera_options(ap, a)

    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    if a.task in ROBOSUITE_TASKS:
        from sim.robosuite_world import RobosuiteWorld

        if a.cameras != "front":
            ap.error(f"--cameras {a.cameras}: robosuite's tasks record their agentview camera")
        world = RobosuiteWorld(a.task, width=a.width, height=a.height, seed=a.seed)
        cam["cameras"] = world.config.cameras
    else:
        world = World(make_task(a.task), WorldConfig(cameras=cam["cameras"]))
    if cam["camera_frame"] == "optical":
        for c in cam["cameras"]:
            print(cam["calibration"].describe(c.name))
    ts = make_typestore()
    index_path = out / "index.json"
    index = json.loads(index_path.read_text()) if index_path.exists() else {"episodes": []}
    epoch = time.time_ns()
    t_wall = time.perf_counter()
    runs = [(a.seed + i, v) for i in range(a.episodes) for v in range(a.variants)]
    try:
        for episode_id, (seed, v) in enumerate(runs):
            e = record_episode(world, out, seed, episode_id, ts, epoch, camera_rate=a.camera_rate, js_rate=a.js_rate,
                               noise=C.DepthNoise(enabled=a.noise), compress=a.compress, keep_failed=a.keep_failed,
                               variant=v, camera_frame=cam["camera_frame"], calibration=cam["calibration"],
                               extra_wordings=a.wordings == "extra")
            epoch += int((e["sim_time_s"] + 1.0) * 1e9)  # episodes follow each other in time
            index["episodes"] = [x for x in index["episodes"]
                                 if (x["task"], x["seed"], x.get("variant", 0)) != (e["task"], e["seed"], v)]
            index["episodes"].append(e)
            print(f"{a.task} seed {seed}{f' variant {v}' if v else ''}: {'OK' if e['success'] else 'FAILED'} "
                  f"kf {e['keyframes']} {e['sim_time_s']:.1f}s sim  counts {e['counts']}  '{e['instruction']}'")
    finally:
        if a.task in ROBOSUITE_TASKS:
            world.close()
    index_path.write_text(json.dumps(index, indent=1))
    ok = sum(1 for x in index["episodes"][-len(runs):] if x["success"])
    print(f"{ok}/{len(runs)} successful, {time.perf_counter() - t_wall:.1f}s wall, index: {index_path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
