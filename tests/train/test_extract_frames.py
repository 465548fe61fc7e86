"""`pdfactor extract` on recordings made as a real cell records them: the same seeded episode
recorded with the cloud in base_link and with the cloud in the camera's optical frame plus
/tf_static gives the same training samples (points within 1e-4 m, same pixels, colours and
targets); with a calibration error in the recorded TF the points move. Two cameras, each in its
optical frame, extract to fused samples with one image tile per camera, which the trainer's
dataset and collate read and its featurizer convolves tile by tile."""
from __future__ import annotations

import subprocess

import numpy as np
from safetensors.numpy import load_file

from conftest import PY, REPO, _unavailable

TASK = "press_button"


def _record_and_extract(root, name, *frame_args, extract_args=()):
    binary = REPO / "target" / "release" / "pdfactor"
    if not binary.exists():
        _unavailable(f"{binary} not built")
    bags = root / name / "bags"
    subprocess.run([PY, str(REPO / "scripts" / "record_demos.py"), "--task", TASK, "--episodes", "1", "--seed", "11",
                    "--width", "64", "--height", "48", "--out", str(bags), *frame_args],
                   check=True, capture_output=True)
    ds = root / name / "ds"
    r = subprocess.run([str(binary), "extract", "--bags", str(bags), "--params", str(REPO / "config" / "sim.yaml"),
                        "--out", str(ds), *extract_args], capture_output=True, text=True)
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


def test_two_camera_recordings_extract_to_fused_samples_with_one_tile_per_camera(tmp_path):
    import torch

    from pdfactor_train.config import ModelConfig
    from pdfactor_train.data import KeyframeDataset, collate
    from pdfactor_train.model import PDFactor

    one = _record_and_extract(tmp_path, "front", "--camera-frame", "optical")
    two = _record_and_extract(tmp_path, "two", "--camera-frame", "optical", "--cameras", "front,left",
                              extract_args=("-p", "topics.points:=[/front/points,/left/points]"))
    assert "grid_tiles" not in one and two["grid_tiles"].shape[1:] == (2, 3)
    assert (two["grid_tiles"][0] == [[0, 48, 64], [48, 48, 64]]).all(), two["grid_tiles"][0]
    assert (two["grid_hw"][0] == [96, 64]).all()
    # The front camera's points come first and are the one-camera sample's.
    n = int(one["cloud_offsets"][1])
    assert np.abs(two["xyz"][:n] - one["xyz"][:n]).max() < 1e-6
    assert int(two["cloud_offsets"][1]) > n + 500, "the left camera added few points"
    ds = KeyframeDataset(tmp_path / "two" / "ds")
    b = collate(ds, ds.samples[:2])
    assert b.cloud.grid_hw == (96, 64) and b.cloud.tiles == ((0, 48, 64), (48, 48, 64))
    model = PDFactor(ModelConfig.micro())
    enc = model.encode(b.cloud, b.lang, b.proprio, lang_len=b.lang_len)
    assert torch.isfinite(enc.field[0]).all()
