"""The scripted expert through the whole ROS 2 path, as on a real cell: fake camera → /points,
/joint_states, /instruction → expert policy node → /pdfactor/action → `pdfactor bridge` (on the
cell's /clock) → the UR driver's trajectory topic and gripper command → physics. The experts'
"≥ 98 % through ROS 2", on fewer episodes."""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import evaluate as E
from sim.tasks import TASKS

ROOT = Path(__file__).resolve().parents[2]
EPISODES = 2
REALTIME_FACTOR = 3.0  # the expert needs no wall-clock time to think: run the cell 3x faster


@pytest.mark.timeout(400)
def test_expert_succeeds_on_every_task_through_ros(rclpy_context):
    rep = E.evaluate(rclpy_context, sorted(TASKS), EPISODES, seed=42, policy="expert",
                     realtime_factor=REALTIME_FACTOR, timeout_s=40.0)
    print(E.format_table(rep))
    for name, t in rep["tasks"].items():
        detail = [(e["seed"], e["end"], e["rejected"]) for e in t["episodes_detail"]]
        assert t["episodes"] == EPISODES
        assert len({e["seed"] for e in t["episodes_detail"]}) == EPISODES, name
        assert t["success_rate"] >= 0.98, (name, detail)
        # Every episode took real keyframe actions, answered real clouds.
        assert t["keyframes_per_episode"] >= 1, name
        assert t["latency_ms_median"] is not None and 0 < t["latency_ms_median"] < 500, (name, t["latency_ms_median"])
        for e in t["episodes_detail"]:
            assert e["end"] == "success"
            # The protocol is clean: no action had to be rejected.
            assert not e["rejected"], (name, e)
            # The failure-reading record: every answered action, the expert's plan it followed.
            executed = [r for r in e["results"] if r["result"] == "executed"]
            assert len(executed) == len(e["results"]) and 1 <= len(executed) <= len(e["plan"]), (name, e)
            last_plan = np.array(e["plan"][len(executed) - 1][:3])
            assert np.linalg.norm(np.array(executed[-1]["pose"][:3]) - last_plan) < 1e-3, (name, e)
            if name == "open_drawer":
                assert e["opening"] > 0.1, e
            if name == "stack_blocks":
                assert {e["top"], e["bottom"]} <= set(e["bodies"]) and len(e["bodies"]) == 3, e
    assert rep["mean_success_rate"] >= 0.98


@pytest.mark.timeout(150)
def test_evaluate_cli_writes_table_and_json(ros_domain_id, tmp_path):
    """The CLI over two tasks of one episode each: the second task's expert starts its sequence
    again, and the run's one bridge still takes its actions (episodes are numbered across the
    run, not per task)."""
    out = tmp_path / "eval.json"
    env = dict(os.environ, ROS_DOMAIN_ID=str(ros_domain_id))
    p = subprocess.run([sys.executable, str(ROOT / "scripts" / "evaluate.py"), "--tasks", "press_button",
                        "pick_place_bowl", "--episodes", "1", "--seed", "3", "--realtime-factor", "3",
                        "--json", str(out)],
                       cwd=ROOT, env=env, capture_output=True, text=True, timeout=140)
    assert p.returncode == 0, p.stdout + p.stderr
    assert "press_button" in p.stdout and "mean" in p.stdout
    rep = json.loads(out.read_text())
    assert rep["policy"] == "expert" and rep["executor"] == "bridge", rep["executor"]
    for task in ("press_button", "pick_place_bowl"):
        t = rep["tasks"][task]
        assert t["episodes"] == 1 and t["success_rate"] == 1.0, (task, t["episodes_detail"])
        assert not t["episodes_detail"][0]["rejected"], t["episodes_detail"][0]
