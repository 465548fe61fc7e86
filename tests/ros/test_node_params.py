"""Start-up parameters: bad files stop the node with an error naming the key; good ones are
declared on the node, visible (and read-only) to an rclpy parameter client."""
from __future__ import annotations

from pathlib import Path

import pytest
from rcl_interfaces.srv import GetParameters, ListParameters, SetParameters
from rcl_interfaces.msg import Parameter as ParamMsg, ParameterValue, ParameterType

ROOT = Path(__file__).resolve().parents[2]
BASE = (ROOT / "config" / "test.yaml").read_text()


@pytest.mark.parametrize("edit,needle", [
    (("candidates: 16", "candidatez: 16"), "policy.candidatez"),
    (("candidates: 16", "candidates: lots"), "policy.candidates"),
    (("model: ur5e", "model: ur10"), "robot.model"),
    (("random_weights: true", "random_weights: false"), "policy.weights"),
    (("pdfactor:", "someone_else:"), "ros__parameters"),
    # The URDF must exist, and its tcp link must be the TCP of robot.model + robot.tcp_offset_z.
    (("model: ur5e", "model: ur5e\n      urdf: /nonexistent/robot.urdf"), "/nonexistent/robot.urdf"),
    (("model: ur5e", "model: ur5\n      urdf: urdf/ur5e_2f85.urdf"), "disagrees with robot.model ur5"),
])
def test_bad_params_file_stops_with_error_naming_the_key(pdfactor_node, tmp_path, edit, needle):
    p = tmp_path / "bad.yaml"
    p.write_text(BASE.replace(*edit))
    node = pdfactor_node(p)
    rc = node.proc.wait(30)
    assert rc != 0
    assert needle in node.log_text(), node.log_text()
    assert "panicked" not in node.log_text()


def test_missing_weights_file_is_a_clear_error(pdfactor_node, tmp_path):
    p = tmp_path / "w.yaml"
    p.write_text(BASE.replace("random_weights: true",
                              "random_weights: false\n      weights: /nonexistent/micro.safetensors"))
    node = pdfactor_node(p)
    assert node.proc.wait(30) != 0
    assert "/nonexistent/micro.safetensors" in node.log_text()
    assert "panicked" not in node.log_text()


def _call(harness, srv_type, name, req, timeout=20.0):
    cli = harness.node.create_client(srv_type, name)
    assert cli.wait_for_service(timeout_sec=timeout), f"service {name} not offered"
    fut = cli.call_async(req)
    import time
    deadline = time.monotonic() + timeout
    while not fut.done() and time.monotonic() < deadline:
        time.sleep(0.05)
    assert fut.done(), f"{name} did not answer"
    return fut.result()


def test_parameters_are_declared_and_read_only(harness, pdfactor_node):
    node = pdfactor_node()
    node.wait_for_log("pdfactor node up", timeout=30)
    res = _call(harness, ListParameters, "/pdfactor/list_parameters", ListParameters.Request())
    names = set(res.result.names)
    for key in ("base_frame", "topics.points", "scene.min", "policy.random_weights", "trigger.settle_time_s"):
        assert key in names, sorted(names)
    got = _call(harness, GetParameters, "/pdfactor/get_parameters",
                GetParameters.Request(names=["policy.candidates", "scene.max", "base_frame"]))
    assert got.values[0].integer_value == 16
    assert list(got.values[1].double_array_value) == [1.0, 0.5, 0.6]
    assert got.values[2].string_value == "base_link"
    req = SetParameters.Request(parameters=[ParamMsg(
        name="policy.candidates", value=ParameterValue(type=ParameterType.PARAMETER_INTEGER, integer_value=3))])
    res = _call(harness, SetParameters, "/pdfactor/set_parameters", req)
    assert not res.results[0].successful and "read-only" in res.results[0].reason
    node.assert_alive()
