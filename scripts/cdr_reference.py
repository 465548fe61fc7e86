#!/usr/bin/env python3
"""Reference CDR bytes of the messages pdfactor speaks, made by real ROS 2 (rclpy + FastDDS).

    .venv/bin/python scripts/cdr_reference.py [--out tests/fixtures/cdr]

For each message in MESSAGES it builds the message from fixed values, serialises it with
rclpy.serialization.serialize_message and writes the raw bytes to
<out>/<pkg>__<Type>.bin (e.g. sensor_msgs__PointCloud2.bin). Each file starts with the 4-byte
encapsulation header 00 01 00 00 (plain CDR, little endian) followed by the CDR body; that is
exactly what a DDS sample / rosbag2 payload holds. FastCDR leaves alignment padding
uninitialised, so those bytes are zeroed (after checking every other byte against an
independent re-encoding, see canonical()). <out>/values.json describes every field of
every message (defaults included) so the Rust tests can build the same values and compare
bytes both ways. All floating-point values are dyadic (exact in float32 and in decimal).

tests/ros/test_cdr_fixtures.py regenerates the files and checks they equal the committed ones.
"""
from __future__ import annotations

import argparse
import array
import hashlib
import importlib
import json
import struct
import sys
from pathlib import Path

from rclpy.serialization import deserialize_message, serialize_message

ROOT = Path(__file__).resolve().parent.parent
DEFAULT_OUT = ROOT / "tests" / "fixtures" / "cdr"

STAMP = {"sec": 1700000000, "nanosec": 123456789}
HEADER = {"stamp": STAMP, "frame_id": "base_link"}
POSE = {"position": {"x": 0.5, "y": -0.125, "z": 0.25},
        "orientation": {"x": 0.5, "y": -0.5, "z": 0.5, "w": 0.5}}
INSTRUCTION = "pick up the red block"

# 2x2 organized cloud: (x, y, z, (r, g, b)) row-major; rgb is PCL-packed uint32 0x00RRGGBB
# stored in a float32 field.
CLOUD_POINTS = [
    (0.5, -0.25, 0.125, (255, 0, 0)),
    (0.625, -0.125, 0.25, (0, 255, 0)),
    (0.75, 0.125, 0.375, (0, 0, 255)),
    (0.875, 0.25, 0.5, (10, 20, 30)),
]


def _rgb_u32(rgb):
    r, g, b = rgb
    return (r << 16) | (g << 8) | b


def _cloud_data() -> list[int]:
    out = b"".join(struct.pack("<fffI", x, y, z, _rgb_u32(c)) for x, y, z, c in CLOUD_POINTS)
    return list(out)


FIELDS = [
    {"name": "x", "offset": 0, "datatype": 7, "count": 1},
    {"name": "y", "offset": 4, "datatype": 7, "count": 1},
    {"name": "z", "offset": 8, "datatype": 7, "count": 1},
    {"name": "rgb", "offset": 12, "datatype": 7, "count": 1},
]

JOINT_NAMES = ["shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint", "wrist_1_joint",
               "wrist_2_joint", "wrist_3_joint", "finger_joint"]

# (package, Type) -> the values set on a default-constructed message (nested dicts; lists
# for sequences). Whatever is not named keeps its default; values.json lists every field.
MESSAGES: dict[tuple[str, str], dict] = {
    ("std_msgs", "String"): {"data": INSTRUCTION},
    ("std_msgs", "Header"): HEADER,
    ("std_msgs", "Empty"): {},
    ("builtin_interfaces", "Time"): STAMP,
    ("sensor_msgs", "JointState"): {
        "header": HEADER,
        "name": JOINT_NAMES,
        "position": [0.0, -1.5, 1.5, -1.25, -1.5625, 0.25, 0.5],
        "velocity": [0.125, -0.25, 0.375, -0.5, 0.625, -0.75, 0.875],
        "effort": [1.0, -2.0, 3.0, -4.0, 5.0, -6.0, 7.5],
    },
    ("sensor_msgs", "PointField"): {"name": "rgb", "offset": 12, "datatype": 7, "count": 1},
    ("sensor_msgs", "PointCloud2"): {
        "header": HEADER,
        "height": 2, "width": 2,
        "fields": FIELDS,
        "is_bigendian": False,
        "point_step": 16, "row_step": 32,
        "data": _cloud_data(),
        "is_dense": True,
    },
    ("geometry_msgs", "Pose"): POSE,
    ("geometry_msgs", "PoseStamped"): {"header": HEADER, "pose": POSE},
    ("visualization_msgs", "MarkerArray"): {"markers": [
        {
            "header": HEADER, "ns": "pdfactor/action", "id": 1, "type": 0, "action": 0,  # ARROW, ADD
            "pose": POSE,
            "scale": {"x": 0.125, "y": 0.015625, "z": 0.03125},
            "color": {"r": 1.0, "g": 0.5, "b": 0.25, "a": 0.75},
            "lifetime": {"sec": 1, "nanosec": 250000000},
            "frame_locked": True,
            "text": "best",
        },
        {
            "header": HEADER, "ns": "pdfactor/candidates", "id": 2, "type": 7, "action": 0,  # SPHERE_LIST
            "pose": {"position": {"x": 0.0, "y": 0.0, "z": 0.0},
                     "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}},
            "scale": {"x": 0.015625, "y": 0.015625, "z": 0.015625},
            "color": {"r": 0.0, "g": 1.0, "b": 0.0, "a": 1.0},
            "lifetime": {"sec": 2, "nanosec": 500000000},
            "points": [{"x": 0.5, "y": 0.0, "z": 0.125},
                       {"x": 0.625, "y": -0.0625, "z": 0.25},
                       {"x": 0.75, "y": 0.0625, "z": 0.375}],
            "colors": [{"r": 1.0, "g": 0.0, "b": 0.0, "a": 1.0},
                       {"r": 0.0, "g": 1.0, "b": 0.0, "a": 0.5},
                       {"r": 0.0, "g": 0.0, "b": 1.0, "a": 0.25}],
        },
    ]},
    ("pdfactor_msgs", "KeyframeAction"): {
        "header": HEADER,
        "pose": POSE,
        "gripper_open": True,
        "collision_avoidance": True,
        "confidence": 0.8125,
        "instruction": INSTRUCTION,
        "episode_id": 7,
        "keyframe_index": 2,
        "sequence": 8589934593,  # 2^33 + 1: exercises the upper half of the uint64
        "untrained": True,
    },
    ("tf2_msgs", "TFMessage"): {"transforms": [
        {"header": HEADER, "child_frame_id": "front_camera_link",
         "transform": {"translation": {"x": 1.25, "y": -0.0625, "z": 0.5},
                       "rotation": {"x": 0.5, "y": -0.5, "z": 0.5, "w": -0.5}}},
        {"header": {"stamp": STAMP, "frame_id": "front_camera_link"},
         "child_frame_id": "front_camera_color_optical_frame",
         "transform": {"translation": {"x": 0.0, "y": 0.015625, "z": 0.0},
                       "rotation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}}},
    ]},
    ("rosgraph_msgs", "Clock"): {"clock": STAMP},
    ("std_msgs", "Float64"): {"data": 0.0390625},
    ("std_msgs", "Bool"): {"data": True},
    ("diagnostic_msgs", "DiagnosticArray"): {"header": HEADER, "status": [
        {"level": 1, "name": "pdfactor: points", "message": "stale: 2.5 s old (staleness.cloud_s 2)",
         "hardware_id": "ur5e", "values": [{"key": "topic", "value": "/points"},
                                           {"key": "rate_hz", "value": "0.00"}]},
        {"level": 2, "name": "pdfactor: policy", "message": "no joint states received", "hardware_id": "ur5e",
         "values": []},
    ]},
    ("pdfactor_msgs", "PolicyStatus"): {
        "header": HEADER,
        "state": 3,  # STATE_ACTION_PUBLISHED
        "state_name": "action_published",
        "reason": "published keyframe 2 of episode 7",
        "instruction": INSTRUCTION,
        "episode_id": 7,
        "keyframes_in_episode": 3,
        "last_action_sequence": 8589934593,
        "cloud_age_s": 0.125,
        "joint_state_age_s": 0.015625,
        "instruction_age_s": 2.5,
        "robot_at_rest": True,
        "latency_decode_ms": 1.5,
        "latency_encode_ms": 40.25,
        "latency_sample_ms": 12.75,
        "latency_safety_ms": 0.5,
        "latency_total_ms": 56.0,
        "policy": "tiny seed=0 (random weights)",
        "untrained": True,
    },
}


def msg_class(type_name: str):
    """'geometry_msgs/Point' or 'geometry_msgs/msg/Point' -> the rclpy class."""
    parts = type_name.split("/")
    return getattr(importlib.import_module(f"{parts[0]}.msg"), parts[-1])


def _element_type(field_type: str) -> str | None:
    """'sequence<geometry_msgs/Point>' / 'geometry_msgs/Point[3]' -> 'geometry_msgs/Point'."""
    t = field_type
    if t.startswith("sequence<"):
        t = t[len("sequence<"):].split(",")[0].rstrip(">")
    t = t.split("[")[0]
    return t if "/" in t else None


def from_dict(cls, values: dict):
    """Build a message of class cls from nested dicts (unknown keys are an error)."""
    msg = cls()
    types = cls.get_fields_and_field_types()
    for name, v in values.items():
        if name not in types:
            raise KeyError(f"{cls.__name__} has no field {name!r}")
        elem = _element_type(types[name])
        if types[name] == "octet" and isinstance(v, int):
            v = bytes([v])
        elif isinstance(v, dict):
            v = from_dict(msg_class(types[name]), v)
        elif isinstance(v, list) and elem is not None:
            v = [from_dict(msg_class(elem), e) for e in v]
        setattr(msg, name, v)
    return msg


def to_dict(msg) -> dict:
    """Every field of msg as plain JSON-able values (uint8[] as a list of ints)."""
    out = {}
    for name, typ in msg.get_fields_and_field_types().items():
        v = getattr(msg, name)
        # A single byte (diagnostic_msgs' level) as its number.
        out[name] = v[0] if typ == "octet" and isinstance(v, bytes) else _plain(v)
    return out


def _plain(v):
    if hasattr(v, "get_fields_and_field_types"):
        return to_dict(v)
    if isinstance(v, (bytes, bytearray)):
        return list(v)
    if isinstance(v, (list, tuple, array.array)) or type(v).__name__ == "ndarray":
        return [_plain(e) for e in v]
    if type(v).__module__ == "numpy":
        return v.item()
    return v


def _check_subset(spec, full, path="") -> None:
    """Every value in spec must be what the message really holds (catches float32 rounding)."""
    if isinstance(spec, dict):
        for k, v in spec.items():
            _check_subset(v, full[k], f"{path}.{k}")
    elif isinstance(spec, list):
        if len(spec) != len(full):
            raise ValueError(f"{path}: length {len(full)} != {len(spec)}")
        for i, (a, b) in enumerate(zip(spec, full)):
            _check_subset(a, b, f"{path}[{i}]")
    elif spec != full or type(spec) is bool and type(full) is not bool:
        raise ValueError(f"{path}: message holds {full!r}, spec says {spec!r}")


# --------------------------------------------------------------------------- canonical CDR
# FastCDR leaves alignment padding (and the trailing bytes it adds to some messages, e.g.
# std_msgs/Empty) uninitialised, so serialize_message's bytes vary run to run in exactly those
# positions. CdrWriter re-encodes the message (plain CDR, little endian, alignment relative
# to the body start) with zero padding and records where the padding is; canonical() checks
# that every other byte equals rclpy's and returns rclpy's bytes with the padding zeroed.

_PRIMITIVES = {
    "boolean": ("?", 1), "octet": ("B", 1), "uint8": ("B", 1), "int8": ("b", 1),
    "char": ("B", 1), "int16": ("h", 2), "uint16": ("H", 2), "int32": ("i", 4),
    "uint32": ("I", 4), "int64": ("q", 8), "uint64": ("Q", 8), "float": ("f", 4),
    "double": ("d", 8),
}
ENCAPSULATION = b"\x00\x01\x00\x00"


class CdrWriter:
    def __init__(self):
        self.body = bytearray()
        self.padding: list[int] = []  # offsets in the file (header included)

    def align(self, n: int) -> None:
        while len(self.body) % n:
            self.padding.append(len(ENCAPSULATION) + len(self.body))
            self.body.append(0)

    def prim(self, typename: str, v) -> None:
        fmt, size = _PRIMITIVES[typename]
        self.align(size)
        self.body += struct.pack("<" + fmt, v[0] if isinstance(v, bytes) else v)

    def string(self, s: str) -> None:
        raw = s.encode() + b"\0"
        self.prim("uint32", len(raw))
        self.body += raw

    def value(self, t, v) -> None:
        from rosidl_parser import definition as d
        if isinstance(t, d.BasicType):
            self.prim(t.typename, v)
        elif isinstance(t, (d.UnboundedString, d.BoundedString)):
            self.string(v)
        elif isinstance(t, d.NamespacedType):
            self.struct(v)
        elif isinstance(t, (d.UnboundedSequence, d.BoundedSequence, d.Array)):
            if not isinstance(t, d.Array):
                self.prim("uint32", len(v))
            for e in v:
                self.value(t.value_type, e)
        else:
            raise TypeError(f"unsupported IDL type {t!r}")

    def struct(self, msg) -> None:
        types = type(msg).SLOT_TYPES
        if not types:  # C struct of an empty message: uint8 structure_needs_at_least_one_member
            self.prim("uint8", 0)
        for name, t in zip(msg.get_fields_and_field_types(), types):
            self.value(t, getattr(msg, name))


def canonical(msg) -> tuple[bytes, list[int], int]:
    """serialize_message(msg) with padding zeroed; also the padding offsets and the length
    of the CDR content proper (header + body without rclpy's trailing bytes)."""
    raw = serialize_message(msg)
    w = CdrWriter()
    w.struct(msg)
    mine = ENCAPSULATION + bytes(w.body)
    trailing = len(raw) - len(mine)
    if raw[:4] != ENCAPSULATION or not 0 <= trailing < 4:
        raise AssertionError(f"{type(msg).__name__}: rclpy gave {len(raw)} bytes, "
                             f"re-encoding {len(mine)}; header {raw[:4].hex()}")
    pad = set(w.padding)
    bad = [i for i in range(len(mine)) if i not in pad and raw[i] != mine[i]]
    if bad:
        raise AssertionError(f"{type(msg).__name__}: re-encoding differs from rclpy at {bad[:8]}")
    padding = w.padding + list(range(len(mine), len(raw)))
    return mine + bytes(trailing), padding, len(mine)


def file_name(pkg: str, typ: str) -> str:
    return f"{pkg}__{typ}.bin"


def build(pkg: str, typ: str):
    cls = msg_class(f"{pkg}/{typ}")
    msg = from_dict(cls, MESSAGES[(pkg, typ)])
    _check_subset(MESSAGES[(pkg, typ)], to_dict(msg), f"{pkg}/{typ}")
    return msg


def generate(out: Path) -> dict[str, bytes]:
    """Write every .bin and values.json into out; returns {file name: bytes} (json included)."""
    out.mkdir(parents=True, exist_ok=True)
    files: dict[str, bytes] = {}
    described = {}
    for (pkg, typ) in MESSAGES:
        msg = build(pkg, typ)
        data, padding, content_len = canonical(msg)
        again = deserialize_message(data, type(msg))
        if again != msg:
            raise AssertionError(f"{pkg}/{typ}: deserialize(serialize(m)) != m")
        name = file_name(pkg, typ)
        files[name] = data
        described[f"{pkg}/msg/{typ}"] = {
            "file": name,
            "size": len(data),
            "content_size": content_len,
            "padding_offsets": padding,
            "sha256": hashlib.sha256(data).hexdigest(),
            "value": to_dict(msg),
        }
    doc = {
        "generator": "scripts/cdr_reference.py (rclpy.serialization.serialize_message, "
                     "ROS 2 Jazzy, rmw_fastrtps_cpp)",
        "encapsulation": "each .bin = 4-byte header 00 01 00 00 (CDR little endian, options 0) "
                         "+ plain (XCDR1) CDR body, alignment relative to the body start",
        "padding": "alignment padding is zeroed (FastCDR leaves it uninitialised); "
                   "padding_offsets lists those file offsets. Bytes from content_size to size "
                   "are trailing bytes rclpy/FastCDR appends (std_msgs/Empty: 3); a writer "
                   "that stops at content_size is equally valid",
        "notes": {
            "floats": "all float32/float64 values are dyadic rationals: exact in binary and decimal",
            "uint8_arrays": "uint8[] fields (PointCloud2.data) are lists of byte values",
            "pointcloud2_points": [
                {"x": x, "y": y, "z": z, "rgb": list(c), "rgb_uint32": _rgb_u32(c)}
                for x, y, z, c in CLOUD_POINTS
            ],
            "pointcloud2_rgb": "rgb field = bits of uint32 0x00RRGGBB stored as float32 (PCL packing)",
        },
        "messages": described,
    }
    files["values.json"] = (json.dumps(doc, indent=1, sort_keys=False) + "\n").encode()
    for name, data in files.items():
        (out / name).write_bytes(data)
    return files


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, default=DEFAULT_OUT, help=f"default {DEFAULT_OUT.relative_to(ROOT)}")
    args = ap.parse_args(argv)
    files = generate(args.out)
    for name, data in files.items():
        print(f"{args.out / name}: {len(data)} bytes")
    return 0


if __name__ == "__main__":
    sys.exit(main())
