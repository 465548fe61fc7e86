"""Scripted-expert keyframes of the simulated cell with what the node's safety checks see.

For each task, runs one expert episode (scripts/sim/expert.py) and, when each keyframe is
issued, records the arm joints, the merged front+left camera cloud (base_link, finite points,
mm-rounded) and the keyframe's TCP target; writes them as JSON:

    .venv/bin/python tests/sim/expert_safety_dump.py --out kf.json

``tests/kinematics_sim_safety.rs`` checks that every expert keyframe passes the checks with
the default safety parameters (the defaults must not refuse what a competent expert does).
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

import sim  # noqa: F401  (sets MUJOCO_GL before mujoco is imported)

TASKS = ("pick_place_bowl", "stack_blocks", "press_button", "open_drawer", "pick_any_block")


def dump(tasks, seed: int, noise: bool = False) -> dict:
    from sim import cloud as C
    from sim.expert import run_episode
    from sim.kinematics import TCP_OFFSET_Z
    from sim.tasks import make_task
    from sim.world import FRONT_CAMERA, LEFT_CAMERA, World, WorldConfig

    out = []
    for name in tasks:
        world = World(make_task(name), WorldConfig(cameras=[FRONT_CAMERA, LEFT_CAMERA]))
        rng = np.random.default_rng(seed)
        rows = []

        def on_keyframe(w, i, kf):
            xyz, _ = C.capture(w, w.config.cameras, C.DepthNoise(enabled=noise), rng)
            pts = xyz.reshape(-1, 3)
            pts = pts[np.isfinite(pts).all(axis=1)]
            rows.append({
                "index": i,
                "name": kf.name,
                "q": [float(v) for v in w.arm_q()],
                "target_p": [float(v) for v in kf.pos],
                "target_q_xyzw": [float(v) for v in kf.quat],
                "gripper_open": bool(kf.gripper_open),
                "cloud": np.round(pts, 4).astype(float).tolist(),
            })

        res = run_episode(world, seed, on_keyframe=on_keyframe)
        out.append({"task": name, "seed": seed, "success": bool(res.success), "keyframes": rows})
    return {"tcp_offset_z": TCP_OFFSET_Z, "episodes": out}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--tasks", default=",".join(TASKS))
    ap.add_argument("--noise", action="store_true", help="Kinect-like depth noise and dropout (sim/cloud.py)")
    ap.add_argument("--out", required=True)
    a = ap.parse_args()
    Path(a.out).write_text(json.dumps(dump(a.tasks.split(","), a.seed, a.noise)))


if __name__ == "__main__":
    main()
