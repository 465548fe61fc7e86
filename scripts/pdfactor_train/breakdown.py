"""Held-out error per task and keyframe index: which keyframes a policy gets right.

    .venv/bin/python -m pdfactor_train.breakdown --weights models/micro.safetensors \\
        --data DATASET [--candidates 32] [--steps 10] [--threads 2] [--swap-check config/sim_colors.json]

Samples every keyframe of DATASET (a ``pdfactor extract`` output) as the node does and as
training's validation does (:func:`pdfactor_train.train.score_keyframes`), then prints, per task
(the episode name before ``_<seed>``) and keyframe index, the median and mean translation error,
the share within 2 cm, the median rotation error and the gripper / collision accuracy. The first
keyframe of a task has to find the instructed object in the cloud; later ones mostly move relative
to the gripper, so the table separates grounding from motion.

``--swap-check PALETTE`` adds the colour test of :func:`pdfactor_train.colors.swap_check`: on
each first keyframe, the named object's colour is swapped with another object's in the cloud
only; a policy that reads the colour follows it to the other object, one that memorised the
scene stays.
"""
from __future__ import annotations

import argparse
import json
from collections import defaultdict

import torch

from .data import KeyframeDataset
from .export import load_safetensors
from .train import score_keyframes


def breakdown(model, ds: KeyframeDataset, candidates: int, steps: int, device="cpu") -> list[dict]:
    sc = score_keyframes(model, ds, candidates, steps, device)
    groups = defaultdict(list)
    for i, s in enumerate(ds.samples):
        groups[(ds.task_of(s), s.keyframe)].append(i)
    rows = []
    for (task, kf), idx in sorted(groups.items()):
        ix = torch.tensor(idx)
        te = sc["trans_cm"][ix]
        rows.append({"task": task, "keyframe": kf, "samples": len(idx),
                     "trans_cm_median": te.median().item(), "trans_cm_mean": te.mean().item(),
                     "within_2cm": (te < 2.0).float().mean().item(),
                     "rot_deg_median": sc["rot_deg"][ix].median().item(),
                     "open_acc": sc["open_ok"][ix].mean().item(),
                     "collision_acc": sc["collision_ok"][ix].mean().item()})
    return rows


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--weights", required=True, help="safetensors exported for the node")
    ap.add_argument("--data", required=True, help="dataset directory (pdfactor extract --out)")
    ap.add_argument("--candidates", type=int, default=32)
    ap.add_argument("--steps", type=int, default=10)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--swap-check", metavar="PALETTE_JSON", help="also run the colour-swap test with this palette")
    ap.add_argument("--json",
                    help="also write the rows here (with --swap-check: {\"keyframes\": rows, \"swap_check\": rows})")
    a = ap.parse_args(argv)
    torch.set_num_threads(a.threads)
    model = load_safetensors(a.weights).eval()
    ds = KeyframeDataset(a.data)
    rows = breakdown(model, ds, a.candidates, a.steps)
    print(f"{'task':16s} {'kf':>2s} {'n':>4s} {'median cm':>9s} {'mean cm':>8s} {'<2 cm':>6s} {'rot° med':>8s} "
          f"{'open':>5s} {'coll':>5s}")
    for r in rows:
        print(f"{r['task']:16s} {r['keyframe']:2d} {r['samples']:4d} {r['trans_cm_median']:9.2f} "
              f"{r['trans_cm_mean']:8.2f} {100 * r['within_2cm']:5.0f}% {r['rot_deg_median']:8.2f} "
              f"{100 * r['open_acc']:4.0f}% {100 * r['collision_acc']:4.0f}%")
    swap = None
    if a.swap_check:
        from .colors import Palette, policy_predictor, swap_check
        swap = swap_check(policy_predictor(model, ds, a.candidates, a.steps), ds, Palette.load(a.swap_check))
        print("\ncolour swap on keyframe 0 (named object's colour moved to another object, cloud only):")
        print(f"{'task':16s} {'n':>4s} {'follows':>8s} {'stays':>6s}")
        for r in swap:
            print(f"{r['task']:16s} {r['samples']:4d} {100 * r['follows']:7.0f}% {100 * r['stays']:5.0f}%")
    if a.json:
        with open(a.json, "w") as f:
            json.dump(rows if swap is None else {"keyframes": rows, "swap_check": swap}, f, indent=2)


if __name__ == "__main__":
    main()
