"""Keeps tests/fixtures/cdr honest: regenerating with scripts/cdr_reference.py (real rclpy)
must give the committed bytes, and the committed bytes must decode to values.json."""
from __future__ import annotations

import json

import pytest
from rclpy.serialization import deserialize_message

import cdr_reference as cr
from conftest import ROOT

FIXTURES = ROOT / "tests" / "fixtures" / "cdr"


@pytest.fixture(scope="module")
def regenerated(tmp_path_factory):
    out = tmp_path_factory.mktemp("cdr")
    return cr.generate(out)


def test_committed_files_are_exactly_the_generated_set(regenerated):
    committed = sorted(p.name for p in FIXTURES.iterdir())
    assert committed == sorted(regenerated), "run: .venv/bin/python scripts/cdr_reference.py"
    assert len(regenerated) == len(cr.MESSAGES) + 1


@pytest.mark.parametrize("name", sorted(cr.file_name(p, t) for p, t in cr.MESSAGES) + ["values.json"])
def test_regenerated_bytes_equal_committed(regenerated, name):
    committed = (FIXTURES / name).read_bytes()
    assert regenerated[name] == committed, (
        f"{name} changed; if intended, regenerate with scripts/cdr_reference.py and commit")


@pytest.mark.parametrize("pkg,typ", sorted(cr.MESSAGES))
def test_committed_bytes_decode_to_documented_values(pkg, typ):
    doc = json.loads((FIXTURES / "values.json").read_text())
    entry = doc["messages"][f"{pkg}/msg/{typ}"]
    data = (FIXTURES / entry["file"]).read_bytes()
    assert data[:4] == b"\x00\x01\x00\x00", "CDR little-endian encapsulation header"
    assert len(data) == entry["size"]
    assert all(data[i] == 0 for i in entry["padding_offsets"])
    cls = cr.msg_class(f"{pkg}/{typ}")
    msg = deserialize_message(data, cls)
    assert cr.to_dict(msg) == entry["value"]
    # Stopping at content_size (what a writer without rclpy's trailing bytes emits) decodes too.
    assert deserialize_message(data[:entry["content_size"]], cls) == msg


def test_fixture_values_match_the_brief():
    doc = json.loads((FIXTURES / "values.json").read_text())["messages"]
    assert doc["std_msgs/msg/String"]["value"] == {"data": "pick up the red block"}
    assert doc["std_msgs/msg/Header"]["value"] == {
        "stamp": {"sec": 1700000000, "nanosec": 123456789}, "frame_id": "base_link"}
    js = doc["sensor_msgs/msg/JointState"]["value"]
    assert len(js["name"]) == len(js["position"]) == len(js["velocity"]) == len(js["effort"]) == 7
    pc = doc["sensor_msgs/msg/PointCloud2"]["value"]
    assert (pc["height"], pc["width"], pc["point_step"], pc["row_step"]) == (2, 2, 16, 32)
    assert [f["name"] for f in pc["fields"]] == ["x", "y", "z", "rgb"] and len(pc["data"]) == 64
    arrow, spheres = doc["visualization_msgs/msg/MarkerArray"]["value"]["markers"]
    assert arrow["type"] == 0 and arrow["points"] == []
    assert spheres["type"] == 7 and len(spheres["points"]) == 3 and len(spheres["colors"]) == 3
    assert spheres["lifetime"] != {"sec": 0, "nanosec": 0}
    for t in ("KeyframeAction", "PolicyStatus"):
        v = doc[f"pdfactor_msgs/msg/{t}"]["value"]
        zero = [k for k, x in v.items() if x in (0, 0.0, False, "", [], None)]
        assert not zero, f"{t}: fields left zero: {zero}"
