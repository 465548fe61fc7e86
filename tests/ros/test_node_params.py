"""Start-up parameters: bad files stop the node with an error naming the key; good ones are
declared on the node, visible (and read-only) to an rclpy parameter client."""
from __future__ import annotations

import subprocess
from pathlib import Path

import pytest
from rcl_interfaces.srv import GetParameters, ListParameters, SetParameters
from rcl_interfaces.msg import Parameter as ParamMsg, ParameterValue, ParameterType

from conftest import BINARY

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
    """Calls an idempotent service until it answers. wait_for_service sees the server's request
    reader; the server's reply writer may not have discovered this client's reply reader yet,
    and a reply sent before that match is lost (volatile), so the first call can go unanswered."""
    import time

    cli = harness.node.create_client(srv_type, name)
    assert cli.wait_for_service(timeout_sec=timeout), f"service {name} not offered"
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        fut = cli.call_async(req)
        retry_at = time.monotonic() + 2.0
        while not fut.done() and time.monotonic() < min(retry_at, deadline):
            time.sleep(0.05)
        if fut.done():
            return fut.result()
    raise AssertionError(f"{name} did not answer in {timeout} s")


def test_parameters_are_declared_and_read_only(harness, pdfactor_node):
    node = pdfactor_node()
    node.wait_for_log("pdfactor node up", timeout=30)
    # Every key of `pdfactor params` is declared. Listed a few namespaces at a time: RustDDS
    # fragments a service reply over one datagram (~1.3 kB; all 51 names are more) and rclpy's
    # FastDDS client does not take fragmented replies (docs/node.md, "Parameters").
    keys = {line.split(" (", 1)[0] for line in subprocess.run(
        [str(BINARY), "params"], capture_output=True, text=True, check=True).stdout.splitlines() if line}
    spaces = sorted({k.rsplit(".", 1)[0] for k in keys if "." in k})
    names = set(_call(harness, ListParameters, "/pdfactor/list_parameters",
                      ListParameters.Request(depth=1)).result.names)
    for i in range(0, len(spaces), 4):
        res = _call(harness, ListParameters, "/pdfactor/list_parameters",
                    ListParameters.Request(prefixes=spaces[i:i + 4]))
        names |= set(res.result.names)
    assert names == keys, (sorted(keys - names), sorted(names - keys))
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
