#!/usr/bin/env python3
"""Write small rosbag2 bags with PyPI `rosbags` for the Rust bag-reader tests (tests/bag_reader.rs).

    .venv/bin/python scripts/make_test_bags.py OUT_DIR

Writes, under OUT_DIR:
  mcap/        MCAP storage, plain chunks
  mcap_zstd/   MCAP storage, zstd-compressed chunks (rosbags' storage compression)
  sqlite3/     sqlite3 storage (.db3)
  split/       one bag dir with two .mcap files whose messages interleave in time
                (metadata.yaml lists both), to test time order across files
and OUT_DIR/expected.json with what the reader must find. Every bag holds the same messages:
  /joint_states  sensor_msgs/msg/JointState        N_JS messages, t = T0 + i*8 ms, position[0] = i/100
  /instruction   std_msgs/msg/String               1 message "press the red button" at T0
  /points        sensor_msgs/msg/PointCloud2       N_PTS organized 2x3 xyz+rgb clouds, t = T0 + i*200 ms
  /expert/keyframe pdfactor_msgs/msg/KeyframeAction 2 messages, keyframe_index 0 and 1
"""
from __future__ import annotations

import json
import shutil
import struct
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
T0 = 1_700_000_000_000_000_000
N_JS = 50
N_PTS = 3
TOPICS = {
    "/joint_states": "sensor_msgs/msg/JointState",
    "/instruction": "std_msgs/msg/String",
    "/points": "sensor_msgs/msg/PointCloud2",
    "/expert/keyframe": "pdfactor_msgs/msg/KeyframeAction",
}
JOINTS = ["shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint", "wrist_1_joint", "wrist_2_joint",
          "wrist_3_joint", "finger_joint"]


def typestore():
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    ts = get_typestore(Stores.ROS2_JAZZY)
    text = (ROOT / "msg" / "msg" / "KeyframeAction.msg").read_text()
    ts.register(get_types_from_msg(text, "pdfactor_msgs/msg/KeyframeAction"))
    return ts


def messages(ts):
    """(topic, t_ns, msg) in time order."""
    T = ts.types
    Time, Header = T["builtin_interfaces/msg/Time"], T["std_msgs/msg/Header"]

    def hdr(ns, frame="base_link"):
        return Header(stamp=Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000), frame_id=frame)

    out = [("/instruction", T0, T["std_msgs/msg/String"](data="press the red button"))]
    for i in range(N_JS):
        ns = T0 + i * 8_000_000
        pos = np.array([i / 100, -1.2, 1.5, -1.8, -1.57, 0.0, 0.0])
        out.append(("/joint_states", ns, T["sensor_msgs/msg/JointState"](
            header=hdr(ns, ""), name=JOINTS, position=pos, velocity=np.zeros(7), effort=np.zeros(7))))
    PF = T["sensor_msgs/msg/PointField"]
    fields = [PF(name="x", offset=0, datatype=7, count=1), PF(name="y", offset=4, datatype=7, count=1),
              PF(name="z", offset=8, datatype=7, count=1), PF(name="rgb", offset=12, datatype=7, count=1)]
    for i in range(N_PTS):
        ns = T0 + i * 200_000_000
        data = b""
        for k in range(6):
            rgb = struct.unpack("<f", struct.pack("<I", (10 * k) << 16 | (20 + k) << 8 | 30))[0]
            data += struct.pack("<4f", 0.5 + 0.01 * k, 0.1 * i, 0.05, rgb)
        out.append(("/points", ns, T["sensor_msgs/msg/PointCloud2"](
            header=hdr(ns), height=2, width=3, fields=fields, is_bigendian=False, point_step=16, row_step=48,
            data=np.frombuffer(data, dtype=np.uint8), is_dense=True)))
    for j in range(2):
        ns = T0 + j * 150_000_000 + 1
        pose = T["geometry_msgs/msg/Pose"](position=T["geometry_msgs/msg/Point"](x=0.5, y=0.1 * j, z=0.2),
                                           orientation=T["geometry_msgs/msg/Quaternion"](x=1.0, y=0.0, z=0.0, w=0.0))
        out.append(("/expert/keyframe", ns, T["pdfactor_msgs/msg/KeyframeAction"](
            header=hdr(ns), pose=pose, gripper_open=(j == 0), collision_avoidance=(j == 1), confidence=1.0,
            instruction="press the red button", episode_id=3, keyframe_index=j, sequence=j, untrained=False)))
    out.sort(key=lambda m: m[1])
    return out


def write(path: Path, ts, msgs, storage: str, zstd: bool = False):
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.rosbag2.enums import CompressionFormat, CompressionMode

    if path.exists():
        shutil.rmtree(path)
    plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
    w = Writer(path, version=9, storage_plugin=plugin)
    if zstd:
        w.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
    w.open()
    conns = {t: w.add_connection(t, ty, typestore=ts) for t, ty in TOPICS.items()}
    for topic, ns, m in msgs:
        w.write(conns[topic], ns, ts.serialize_cdr(m, TOPICS[topic]))
    w.close()


def main(argv):
    out = Path(argv[1])
    out.mkdir(parents=True, exist_ok=True)
    ts = typestore()
    msgs = messages(ts)
    write(out / "mcap", ts, msgs, "mcap")
    write(out / "mcap_zstd", ts, msgs, "mcap", zstd=True)
    write(out / "sqlite3", ts, msgs, "sqlite3")
    # Two files with interleaved messages (even / odd), combined under one metadata.yaml.
    write(out / "_a", ts, msgs[0::2], "mcap")
    write(out / "_b", ts, msgs[1::2], "mcap")
    split = out / "split"
    if split.exists():
        shutil.rmtree(split)
    split.mkdir()
    shutil.copy(out / "_a" / "_a.mcap", split / "split_0.mcap")
    shutil.copy(out / "_b" / "_b.mcap", split / "split_1.mcap")
    meta = (out / "mcap" / "metadata.yaml").read_text().replace("- mcap.mcap", "- split_0.mcap\n  - split_1.mcap")
    meta = meta.replace("path: mcap.mcap", "path: split_0.mcap")
    (split / "metadata.yaml").write_text(meta)
    shutil.rmtree(out / "_a")
    shutil.rmtree(out / "_b")
    counts = {t: sum(1 for m in msgs if m[0] == t) for t in TOPICS}
    (out / "expected.json").write_text(json.dumps({
        "t0": T0, "counts": counts, "types": TOPICS, "total": len(msgs),
        "times": [m[1] for m in msgs], "topics": [m[0] for m in msgs]}, indent=1))
    print(f"wrote {out}: {counts}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
