"""The shipped trained policy (models/micro.safetensors, config/sim.yaml) in the loop of the
simulated cell through ROS 2: its actions are not flagged untrained, the robot executes them, and
on the two-answer task the node's sampled candidates are recorded against both answers. Success
rates are measured by scripts/evaluate.py (models/README.md), not asserted here: a handful of
episodes is too few to bound a success rate."""
from __future__ import annotations

import os

import numpy as np
import pytest

import evaluate as E

PARAMS = "config/sim.yaml"
WEIGHTS = E.ROOT / "models" / "micro.safetensors"


@pytest.mark.timeout(240)
def test_trained_policy_acts_in_the_sim_cell(rclpy_context, ros_domain_id, tmp_path):
    binary = E.ROOT / "target" / "release" / "pdfactor"
    if not binary.exists():
        if os.environ.get("PDFACTOR_REQUIRE_BINARY"):
            pytest.fail("target/release/pdfactor not built")
        pytest.skip("target/release/pdfactor not built")
    assert WEIGHTS.is_file(), "the shipped policy models/micro.safetensors is missing"
    rep = E.evaluate(rclpy_context, ["pick_any_block"], 2, seed=7, policy="node", params=PARAMS,
                     realtime_factor=1.0, timeout_s=25.0, domain_id=ros_domain_id, log_dir=tmp_path)
    t = rep["tasks"]["pick_any_block"]
    log = (tmp_path / "pdfactor_node.log").read_text(errors="replace")
    for ep in t["episodes_detail"]:
        assert ep["actions"] >= 1, f"no action in episode {ep['seed']}; node log:\n{log[-4000:]}"
        assert not any(r.startswith("untrained") for r in ep["rejected"]), ep["rejected"]
        # trained weights: the robot executed at least the first keyframe
        assert ep["keyframes"] >= 1, ep
        assert 0 < np.median(ep["latency_ms"]) < 5000
        cov = ep["coverage"]
        assert cov is not None and cov["candidates"] == 32 and len(cov["near_each_answer"]) == 2
    assert 0.0 <= t["candidates_cover_all_answers"] <= 1.0


@pytest.mark.timeout(240)
def test_two_stage_policy_acts_in_the_sim_cell(rclpy_context, ros_domain_id, tmp_path):
    """policy.stages 2 with the shipped second stage (models/micro_fine.safetensors): the node
    loads both stages and the robot executes its actions."""
    binary = E.ROOT / "target" / "release" / "pdfactor"
    if not binary.exists():
        if os.environ.get("PDFACTOR_REQUIRE_BINARY"):
            pytest.fail("target/release/pdfactor not built")
        pytest.skip("target/release/pdfactor not built")
    fine = E.ROOT / "models" / "micro_fine.safetensors"
    assert fine.is_file(), "the shipped second stage models/micro_fine.safetensors is missing"
    rep = E.evaluate(rclpy_context, ["pick_place_bowl"], 1, seed=7, policy="node", params=PARAMS,
                     realtime_factor=1.0, timeout_s=25.0, domain_id=ros_domain_id, log_dir=tmp_path,
                     node_args=["-p", "policy.stages:=2", "-p", f"policy.fine_weights:={fine}"])
    log = (tmp_path / "pdfactor_node.log").read_text(errors="replace")
    assert "second stage micro at zoom 3" in log, log[-4000:]
    (ep,) = rep["tasks"]["pick_place_bowl"]["episodes_detail"]
    assert not any(r.startswith("untrained") for r in ep["rejected"]), ep["rejected"]
    assert ep["keyframes"] >= 2, ep
