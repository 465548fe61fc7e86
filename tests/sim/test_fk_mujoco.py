"""MuJoCo's own forward kinematics of the simulated UR5e, for the Rust FK test.

Run as a script, it samples random arm configurations, sets them as qpos of the simulated cell
(scripts/sim/world.py: MuJoCo world == base_link), runs ``mj_forward`` and writes, per sample,
q and the world poses MuJoCo computes for the ``tool0`` and ``tcp`` sites and the
``wrist_3_link`` body (position + xyzw quaternion) as JSON:

    .venv/bin/python tests/sim/test_fk_mujoco.py --n 100 --seed 0 --out fk.json

``tests/kinematics_mujoco.rs`` runs it and compares with ``UrKinematics``. The pytest
functions below only check the dump itself (that the poses really depend on q).
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

import sim  # noqa: F401  (sets MUJOCO_GL before mujoco is imported)


def _quat_xyzw(xmat) -> list:
    import mujoco

    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.asarray(xmat, dtype=np.float64).reshape(9))
    w, x, y, z = q
    return [float(x), float(y), float(z), float(w)]


def dump(n: int, seed: int) -> dict:
    import mujoco

    from sim.kinematics import ARM_JOINTS, TCP_OFFSET_Z
    from sim.world import build_robot_spec

    model = build_robot_spec(decimate=False).compile()
    data = mujoco.MjData(model)
    qadr = [model.jnt_qposadr[model.joint(j).id] for j in ARM_JOINTS]
    rng = np.random.default_rng(seed)
    sites = {"tool0": model.site("tool0").id, "tcp": model.site("tcp").id}
    wrist3 = model.body("wrist_3_link").id
    samples = []
    for _ in range(n):
        q = rng.uniform(-np.pi, np.pi, size=6)
        mujoco.mj_resetData(model, data)
        data.qpos[qadr] = q
        mujoco.mj_forward(model, data)
        s = {"q": [float(v) for v in q]}
        for name, sid in sites.items():
            s[name] = {"p": [float(v) for v in data.site_xpos[sid]], "q_xyzw": _quat_xyzw(data.site_xmat[sid])}
        s["wrist_3_link"] = {"p": [float(v) for v in data.xpos[wrist3]], "q_xyzw": _quat_xyzw(data.xmat[wrist3])}
        samples.append(s)
    return {"model": "ur5e", "tcp_offset_z": TCP_OFFSET_Z, "mujoco": mujoco.__version__, "samples": samples}


def test_dump_poses_follow_q():
    d = dump(3, seed=1)
    assert len(d["samples"]) == 3
    p = [np.array(s["tcp"]["p"]) for s in d["samples"]]
    assert np.linalg.norm(p[0] - p[1]) > 1e-3, "TCP did not move with q: qpos not applied before mj_forward"
    for s in d["samples"]:
        off = np.linalg.norm(np.array(s["tcp"]["p"]) - np.array(s["tool0"]["p"]))
        assert abs(off - d["tcp_offset_z"]) < 1e-9


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=100)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", required=True)
    a = ap.parse_args()
    Path(a.out).write_text(json.dumps(dump(a.n, a.seed)))


if __name__ == "__main__":
    main()
