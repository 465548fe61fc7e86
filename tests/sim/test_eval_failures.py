"""scripts/eval_failures.py on real evaluate.py reports (the committed drawer-mirror runs) and on
the fields the expert's plan defines."""
from __future__ import annotations

import json
from pathlib import Path

import eval_failures as F

#: Two committed evaluate.py reports of the mirrored-drawer experiment (docs/experiments.md).
MICRO = Path(__file__).resolve().parents[2] / "tests" / "fixtures" / "eval"
#: A report written before evaluate.py kept per-episode plans.
MICRO_S13 = MICRO / "before_plans"


def _episodes(name, task):
    return json.loads((MICRO / name).read_text())["tasks"][task]["episodes_detail"]


def test_drawer_sides_and_stack_grasps_of_a_committed_report():
    drawer = _episodes("eval_seed1_25_drawer_mirror.json", "open_drawer")
    sides = F.drawer_sides(drawer)
    # Every episode lands on one side; successes add up to the report's own count.
    assert sides["pull -y"][1] + sides["pull +y"][1] == 25
    assert sides["pull -y"][0] + sides["pull +y"][0] == sum(e["success"] for e in drawer)
    assert sides == {"pull -y": [11, 17], "pull +y": [7, 8]}  # docs/experiments.md, "The drawer's two sides"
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


def test_the_first_release_after_a_top_grasp_is_classified_by_the_blocks_start_positions():
    bodies = {"block0": [0.4, 0.0, 0.02], "block1": [0.6, 0.1, 0.02], "block2": [0.5, -0.2, 0.02]}
    grasp = {"result": "executed", "gripper_open": False, "pose": [0.41, 0.0, 0.025]}
    lift = {"result": "executed", "gripper_open": False, "pose": [0.41, 0.0, 0.15]}

    def ep(*after, top="block0", success=False):
        return {"success": success, "top": top, "bottom": "block1", "bodies": bodies,
                "results": [{"result": "executed", "gripper_open": True, "pose": [0.4, 0.0, 0.12]},
                            grasp, lift, *after]}

    def release(x, y, result="executed"):
        return {"result": result, "gripper_open": True, "pose": [x, y, 0.07]}

    got = F.stack_first_releases([
        ep(release(0.61, 0.09)),                                    # over the block it should go on
        ep(release(0.52, -0.19)),                                   # over the third block: the second colour misread
        ep(release(0.5, -0.2, "rejected"), release(0.40, 0.01)),    # a refused action is not a release
        ep(release(0.5, 0.3)),                                      # near no block
        ep(success=True),                                           # ended as the block settled
        ep(release(0.61, 0.09), top="block1"),                      # first grasp was not the top block: not counted
    ])
    assert got == {"over bottom": [0, 1], "over third": [0, 1], "over pickup": [0, 1], "elsewhere": [0, 1],
                   "none recorded": [1, 1]}


def test_first_releases_cover_every_top_grasp_of_a_committed_report():
    stack = _episodes("eval_seed1_25_drawer_mirror.json", "stack_blocks")
    releases = F.stack_first_releases(stack)
    assert sum(n for _, n in releases.values()) == F.stack_first_grasps(stack)["top"][1]
    assert sum(s for s, _ in releases.values()) == F.stack_first_grasps(stack)["top"][0]
