"""`pdfactor extract` on recordings made as a real cell records them: the same seeded episode
recorded with the cloud in base_link and with the cloud in the camera's optical frame plus
/tf_static gives the same training samples (points within 1e-4 m, same pixels, colours and
targets); with a calibration error in the recorded TF the points move."""
from __future__ import annotations

import subprocess

import numpy as np
from safetensors.numpy import load_file

from conftest import PY, REPO, _unavailable

TASK = "press_button"


def _record_and_extract(root, name, *frame_args):
    binary = REPO / "target" / "release" / "pdfactor"
    if not binary.exists():
        _unavailable(f"{binary} not built")
    bags = root / name / "bags"
    subprocess.run([PY, str(REPO / "scripts" / "record_demos.py"), "--task", TASK, "--episodes", "1", "--seed", "11",
                    "--width", "64", "--height", "48", "--out", str(bags), *frame_args],
                   check=True, capture_output=True)
    ds = root / name / "ds"
    r = subprocess.run([str(binary), "extract", "--bags", str(bags), "--params", str(REPO / "config" / "sim.yaml"),
                        "--out", str(ds)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    shards = sorted(ds.glob("shard_*.safetensors"))
    assert shards, f"no shards in {ds}"
    tensors = [load_file(str(s)) for s in shards]
    return {k: np.concatenate([t[k] for t in tensors]) for k in tensors[0]}


def test_optical_frame_recordings_extract_to_the_base_link_samples(tmp_path):
    base = _record_and_extract(tmp_path, "base_link", "--camera-frame", "base_link")
    optical = _record_and_extract(tmp_path, "optical", "--camera-frame", "optical")
    assert set(base) == set(optical)
    assert base["xyz"].shape == optical["xyz"].shape and len(base["xyz"]) > 1000
    err = np.abs(base["xyz"] - optical["xyz"]).max()
    assert err < 1e-4, f"points differ by {err} m"
    for k in ("pixel", "rgb", "target_action"):
        assert np.array_equal(base[k], optical[k]) or np.allclose(base[k], optical[k], atol=1e-6), k
    off = _record_and_extract(tmp_path, "off", "--camera-frame", "optical", "--calib-error-m", "0.02")
    n = min(len(off["xyz"]), len(base["xyz"]))
    moved = np.linalg.norm(off["xyz"][:n].mean(axis=0) - base["xyz"][:n].mean(axis=0))
    assert moved > 0.01, f"a 2 cm calibration error moved the points' centroid by {moved} m"
