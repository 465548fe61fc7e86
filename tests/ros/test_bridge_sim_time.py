"""`pdfactor bridge` with `use_sim_time`, against a real rclpy /clock and joint-state publisher:
its /diagnostics are stamped on /clock, joint states do not go stale while the clock stands still
(3 s of wall time), and do once the clock moves on by 3 s without them."""
from __future__ import annotations

import os
import time

import pytest

from conftest import BINARY, ENV_SH, ROOT, NodeProcess
from test_diagnostics import ERROR, OK, Diagnostics
from test_node_frames_time import SimClock

JS = "pdfactor_bridge: joint_states"


def test_bridge_on_sim_time_goes_stale_only_when_the_clock_moves(harness, ros_domain_id, tmp_path, request):
    if not BINARY.exists():
        if os.environ.get("PDFACTOR_REQUIRE_BINARY"):
            pytest.fail(f"{BINARY} not built and PDFACTOR_REQUIRE_BINARY is set")
        pytest.skip(f"{BINARY} not built (cargo build --release)")
    env = dict(os.environ)
    env.update(ENV_SH)
    env["ROS_DOMAIN_ID"] = str(ros_domain_id)
    cmd = [str(BINARY), "bridge", "--params", str(ROOT / "config" / "sim_bridge.yaml"), "-p", "use_sim_time:=true"]
    proc = NodeProcess(cmd, env, tmp_path / "bridge.log")
    request.node._pdfactor_nodes = [proc]
    diag = Diagnostics(harness.node, "pdfactor_bridge: ")
    clock = SimClock(harness)
    try:
        s = diag.wait(lambda s: JS in s and s[JS][0] == OK and float(s[JS][3]["rate_hz"]) > 5.0, timeout=60)
        assert s is not None, f"no OK joint_states diagnostics; bridge log:\n{proc.log_text()[-3000:]}"
        with diag.lock:
            stamp = diag.arrays[-1][1].header.stamp
        assert 1000.0 <= stamp.sec + stamp.nanosec * 1e-9 <= clock.t + 0.5, f"not stamped on /clock: {stamp}"

        clock.running = False
        time.sleep(3.0)
        s = diag.wait(lambda s: JS in s, timeout=3.0, after=time.monotonic())
        assert s is not None, "no diagnostics while the clock stands still"
        level, message, _, values = s[JS]
        assert level == OK and float(values["age_s"]) < 0.5, (message, values)

        clock.jump(3.0)
        s = diag.wait(lambda s: JS in s and s[JS][0] == ERROR, timeout=5.0, after=time.monotonic())
        assert s is not None, "3 s of sim time without joint states left them fresh"
        assert 2.9 < float(s[JS][3]["age_s"]) < 3.6, s[JS]
        proc.assert_alive()
    finally:
        clock.stop = True
        clock.thread.join(2)
        proc.stop()
