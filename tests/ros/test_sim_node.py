"""The pdfactor node in the loop of the simulated cell (evaluate.py --policy node): it takes the
cell's clouds, joint states and instruction and answers with actions the robot sees. With
config/test.yaml the policy runs random weights, so every action is flagged untrained and the
robot must refuse to execute it (plumbing check; success needs trained weights)."""
from __future__ import annotations

import os

import numpy as np
import pytest

import evaluate as E

PARAMS = "config/test.yaml"


@pytest.mark.timeout(180)
def test_node_answers_sim_clouds_and_untrained_actions_are_not_executed(rclpy_context, ros_domain_id, tmp_path):
    if not E.ROOT.joinpath("target", "release", "pdfactor").exists():
        if os.environ.get("PDFACTOR_REQUIRE_BINARY"):
            pytest.fail("target/release/pdfactor not built")
        pytest.skip("target/release/pdfactor not built")
    rep = E.evaluate(rclpy_context, ["press_button"], 1, seed=5, policy="node", params=PARAMS, realtime_factor=1.0,
                     timeout_s=12.0, max_keyframes=3, domain_id=ros_domain_id, log_dir=tmp_path)
    t = rep["tasks"]["press_button"]
    (ep,) = t["episodes_detail"]
    log = (tmp_path / "pdfactor_node.log").read_text(errors="replace")
    assert ep["actions"] >= 1, f"the node sent no action in 12 s; node log:\n{log[-4000:]}"
    assert all(r.startswith("untrained") for r in ep["rejected"]), ep["rejected"]
    assert ep["keyframes"] == 0 and not ep["success"]
    # Each action answered a cloud the cell published (its stamp), within a sane latency.
    assert len(ep["latency_ms"]) == ep["actions"]
    assert 0 < np.median(ep["latency_ms"]) < 5000
