#!/usr/bin/env python3
"""Reads failures out of scripts/evaluate.py reports (their per-episode ``plan``, ``bodies`` and
``results``): where open_drawer and stack_blocks go wrong.

    .venv/bin/python scripts/eval_failures.py tests/fixtures/eval/eval_seed1_25_drawer_mirror.json [more.json ...]

- open_drawer, per pull direction of the scene (the expert's grasp → pull keyframes): episodes and
  successes. A policy trained on one side of the table fails the other (docs/experiments.md, "The
  drawer's two sides").
- stack_blocks, per block the first grasp went to (the first executed closed-gripper action below
  ``GRASP_Z_M``, nearest block in xy at the episode's start): the instructed top block, the block
  it should go on, or the third one; episodes and successes.
- stack_blocks after a first grasp of the top block: where the first release went (the first
  executed open-gripper action after that grasp, against where each block stood at the start):
  over the block it should go on, over the third block, back over the pickup spot, or elsewhere
  (farther than ``RELEASE_NEAR_M`` from all three in xy), or none recorded (a successful episode
  ends as its block settles, before the release action is answered). This tells a misread second
  colour word (the third block) from a "just lifted = over the target" release (the pickup spot)
  and from an imprecise one (over the bottom block, failed).

Several reports are pooled. Reports written before evaluate.py kept these fields are skipped
with a message.
"""
from __future__ import annotations

import argparse
import json
import sys
from collections import Counter

import numpy as np

#: A closed-gripper action below this TCP height is a grasp (blocks are 4 cm, their tops at 4 cm).
GRASP_Z_M = 0.05
#: A release within this xy distance of a block's start position (or the pickup spot) is "over" it.
RELEASE_NEAR_M = 0.04


def drawer_sides(episodes) -> dict:
    """{'pull -y' | 'pull +y': [successes, episodes]} from each episode's expert plan."""
    out = {"pull -y": [0, 0], "pull +y": [0, 0]}
    for e in episodes:
        grasp, pull = (np.asarray(e["plan"][i][:3]) for i in (1, 2))
        side = "pull +y" if pull[1] > grasp[1] else "pull -y"
        out[side][0] += int(bool(e["success"]))
        out[side][1] += 1
    return out


def _first_grasp(e):
    """(index in results, start name of the nearest block) of the episode's first grasp, or None."""
    start = {k: np.asarray(v[:2]) for k, v in e["bodies"].items()}
    for i, r in enumerate(e["results"]):
        if r["result"] == "executed" and not r["gripper_open"] and r["pose"][2] < GRASP_Z_M:
            xy = np.asarray(r["pose"][:2])
            return i, min(start, key=lambda b: np.linalg.norm(start[b] - xy))
    return None


def stack_first_grasps(episodes) -> dict:
    """{'top' | 'bottom' | 'other' | 'no grasp': [successes, episodes]}."""
    out = {k: [0, 0] for k in ("top", "bottom", "other", "no grasp")}
    for e in episodes:
        grasp = _first_grasp(e)
        names = {e["top"]: "top", e["bottom"]: "bottom"}
        kind = names.get(grasp[1], "other") if grasp else "no grasp"
        out[kind][0] += int(bool(e["success"]))
        out[kind][1] += 1
    return out


def stack_first_releases(episodes) -> dict:
    """Episodes whose first grasp took the top block, by where the first release after it went:
    {'over bottom' | 'over third' | 'over pickup' | 'elsewhere' | 'none recorded': [successes, episodes]}."""
    out = {k: [0, 0] for k in ("over bottom", "over third", "over pickup", "elsewhere", "none recorded")}
    for e in episodes:
        grasp = _first_grasp(e)
        if grasp is None or grasp[1] != e["top"]:
            continue
        spots = {"over pickup" if k == e["top"] else "over bottom" if k == e["bottom"] else "over third":
                 np.asarray(v[:2]) for k, v in e["bodies"].items()}
        release = next((r for r in e["results"][grasp[0] + 1:] if r["result"] == "executed" and r["gripper_open"]),
                       None)
        if release is None:
            kind = "none recorded"
        else:
            xy = np.asarray(release["pose"][:2])
            kind, d = min(((k, np.linalg.norm(v - xy)) for k, v in spots.items()), key=lambda kv: kv[1])
            if d > RELEASE_NEAR_M:
                kind = "elsewhere"
        out[kind][0] += int(bool(e["success"]))
        out[kind][1] += 1
    return out


def pooled(reports, task):
    eps = []
    for path, rep in reports:
        t = rep["tasks"].get(task)
        if t is None:
            continue
        if t["episodes_detail"] and "plan" not in t["episodes_detail"][0]:
            print(f"{path}: no per-episode plan/results (written before evaluate.py kept them); skipped",
                  file=sys.stderr)
            continue
        eps += t["episodes_detail"]
    return eps


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("reports", nargs="+", help="evaluate.py JSON reports (pooled)")
    a = ap.parse_args(argv)
    reports = []
    for p in a.reports:
        try:
            with open(p) as f:
                reports.append((p, json.load(f)))
        except (OSError, json.JSONDecodeError) as e:
            ap.error(f"{p}: {e}")
    fmt = lambda d: "   ".join(f"{k}: {s}/{n}" for k, (s, n) in d.items() if n)  # noqa: E731
    drawer = pooled(reports, "open_drawer")
    if drawer:
        print(f"open_drawer successes by pull direction ({len(drawer)} episodes): {fmt(drawer_sides(drawer))}")
    stack = pooled(reports, "stack_blocks")
    if stack:
        print(f"stack_blocks successes by the block of the first grasp ({len(stack)} episodes): "
              f"{fmt(stack_first_grasps(stack))}")
        print(f"stack_blocks after grasping the top block, by the first release: {fmt(stack_first_releases(stack))}")
    ends = Counter((t, e["end"]) for _, r in reports for t, v in r["tasks"].items() for e in v["episodes_detail"]
                   if not e["success"])
    for (t, end), n in sorted(ends.items()):
        print(f"{t}: {n} failed ({end})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
