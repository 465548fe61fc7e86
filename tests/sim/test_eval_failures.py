"""scripts/eval_failures.py on real evaluate.py reports (the committed drawer-mirror runs) and on
the fields the expert's plan defines."""
from __future__ import annotations

import json
from pathlib import Path

import eval_failures as F

#: Session 16's reports (its experiments' evaluations, kept with its weights' files).
MICRO = Path(__file__).resolve().parents[2] / "models" / "micro_s16"
#: The session-13 weights' reports, written before evaluate.py kept per-episode plans.
MICRO_S13 = MICRO.parent / "micro_s13"


def _episodes(name, task):
    return json.loads((MICRO / name).read_text())["tasks"][task]["episodes_detail"]


def test_drawer_sides_and_stack_grasps_of_a_committed_report():
    drawer = _episodes("eval_seed1_25_drawer_mirror.json", "open_drawer")
    sides = F.drawer_sides(drawer)
    # Every episode lands on one side; successes add up to the report's own count.
    assert sides["pull -y"][1] + sides["pull +y"][1] == 25
    assert sides["pull -y"][0] + sides["pull +y"][0] == sum(e["success"] for e in drawer)
    assert sides == {"pull -y": [11, 17], "pull +y": [7, 8]}  # models/README.md, "The drawer's two sides"
    stack = _episodes("eval_seed1_25_drawer_mirror.json", "stack_blocks")
    grasps = F.stack_first_grasps(stack)
    assert sum(n for _, n in grasps.values()) == 25
    assert grasps["bottom"][0] == grasps["other"][0] == 0, "a stack cannot succeed after grasping the wrong block first"
    assert grasps["top"] == [4, 14] and grasps["bottom"][1] == 9


def test_a_grasp_is_attributed_to_the_nearest_block_at_the_start():
    ep = {"success": False, "top": "block0", "bottom": "block1",
          "bodies": {"block0": [0.4, 0.0, 0.02], "block1": [0.6, 0.1, 0.02], "block2": [0.5, -0.2, 0.02]},
          "results": [{"result": "executed", "gripper_open": True, "pose": [0.6, 0.1, 0.12]},
                      {"result": "rejected", "gripper_open": False, "pose": [0.4, 0.0, 0.02]},
                      {"result": "executed", "gripper_open": False, "pose": [0.59, 0.11, 0.025]}]}
    assert F.stack_first_grasps([ep])["bottom"] == [0, 1]
    ep["results"] = ep["results"][:2]
    assert F.stack_first_grasps([ep])["no grasp"] == [0, 1]


def test_cli_pools_reports_and_skips_old_ones(tmp_path, capsys):
    assert F.main([str(MICRO / "eval_seed1_25_drawer_mirror.json"), str(MICRO / "eval_seed2_25_drawer_mirror.json"),
                   str(MICRO_S13 / "eval_seed1_25.json")]) == 0
    out, err = capsys.readouterr()
    assert "pull -y: 16/26   pull +y: 18/24" in out and "(50 episodes)" in out
    assert "eval_seed1_25.json: no per-episode plan/results" in err
