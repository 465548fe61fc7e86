"""The training loop on a real extracted dataset: sim demonstrations recorded by
scripts/record_demos.py, turned into shards by the release `pdfactor extract`, loaded, augmented,
trained on, checkpointed and resumed, exported for the Rust loader."""

from __future__ import annotations

import argparse
import csv
import json
import math
import re
import subprocess
from pathlib import Path

import numpy as np
import pytest
import torch

from conftest import PY, moved_from_init
from pdfactor_train.config import DiffusionConfig, ModelConfig
from pdfactor_train.data import (Augment, KeyframeDataset, augment_sample, calibration_error_sample, collate, rz,
                                 split_episodes)
from pdfactor_train.export import load_safetensors
from pdfactor_train.sample import density, linspace_timesteps, rot6d_to_matrix, rotation_error_deg
from pdfactor_train.train import lr_factor, main as train_main, parse_keyframes


def small_config() -> ModelConfig:
    """Small enough for seconds per run; lang_dim 384 as the real text encoder's features."""
    c = ModelConfig(
        name="test", depth=1, width=32, heads=1, mlp_ratio=2, plane_res=[8, 8, 8], patch=4,
        point_dim=8, field_upsample=2, field_dim=16, denoiser_blocks=1, denoiser_width=16,
        time_freq_dim=16, max_lang_tokens=8, lang_dim=384, rope_theta=10000.0, ln_eps=1e-6,
        diffusion=DiffusionConfig(train_steps=20),
    )
    c.validate()
    return c


def test_dataset_matches_manifest(dataset):
    ds = KeyframeDataset(dataset)
    m = json.loads((dataset / "manifest.json").read_text())
    assert len(ds) == m["samples"] > 4  # more than one shard was read
    assert len(m["shards"]) > 1
    for s in ds.samples:
        assert s.xyz.shape[0] == s.rgb.shape[0] == s.pixel.shape[0] > 1000
        assert ds.inside(s.xyz).all()
        assert s.grid_hw == (96, 128) and (s.pixel >= 0).all() and s.pixel.max() < 96 * 128
        assert s.lang.shape[1] == 384 and s.lang.shape[0] >= 3
        assert ds.inside(s.target_position)
    b = collate(ds, ds.samples[:3])
    # the batch's target translation is the shard's normalised one, i.e. the Rust normalisation
    from safetensors.numpy import load_file
    shard = load_file(str(dataset / m["shards"][0]["file"]))
    np.testing.assert_allclose(b.action.numpy(), shard["target_action"][:3], atol=1e-6)
    assert b.cloud.grid_hw == (96, 128) and b.cloud.batch_size == 3
    assert int(b.cloud.batch.max()) == 2


def test_episode_filter_and_split(dataset):
    ds = KeyframeDataset(dataset)
    train, val = split_episodes(ds.episode_names, 0.5, seed=0)
    assert not train & val and train | val == set(ds.episode_names)
    # stratified: one of the two episodes of each task is held out
    assert sorted(n.rsplit("_", 1)[0] for n in val) == ["pick_place_bowl", "press_button"]
    sub = KeyframeDataset(dataset, val)
    assert {sub.episode_names[s.episode] for s in sub.samples} == val
    with pytest.raises(ValueError, match="no samples"):
        KeyframeDataset(dataset, {"nope"})


def test_keyframe_filter(dataset):
    """``--keyframes 0,2`` keeps exactly the samples observed at those keyframes, in every episode."""
    ds = KeyframeDataset(dataset)
    sub = KeyframeDataset(dataset, keyframes={0, 2})
    want = [(s.episode, s.keyframe) for s in ds.samples if s.keyframe in (0, 2)]
    assert [(s.episode, s.keyframe) for s in sub.samples] == want
    assert {k for _, k in want} == {0, 2} and len(want) < len(ds)
    with pytest.raises(ValueError, match="at keyframes"):
        KeyframeDataset(dataset, keyframes={99})
    assert parse_keyframes("3,0") == [0, 3]
    for bad in ("", "a", "-1", "1,1"):
        with pytest.raises(argparse.ArgumentTypeError):
            parse_keyframes(bad)


def test_augmentation_is_one_rigid_motion(dataset):
    """Cloud, TCP and target move together: distances between them and the TCP→target rotation
    are unchanged, every kept point is inside the box, and the motion is within the ranges."""
    ds = KeyframeDataset(dataset)
    rng = np.random.default_rng(3)
    aug = Augment(shift_m=0.125, yaw_deg=45.0, shift_z_m=0.04)
    moved = 0
    for s in ds.samples:
        a = augment_sample(ds, s, aug, rng)
        assert ds.inside(a.xyz).all() and ds.inside(a.target_position)
        tcp0, tcp1 = ds.denormalize(s.proprio[:3]), ds.denormalize(a.proprio[:3])
        assert abs(np.linalg.norm(tcp0 - s.target_position) - np.linalg.norm(tcp1 - a.target_position)) < 1e-5
        r0 = rot6d_to_matrix(torch.tensor(s.proprio[3:9])).T @ rot6d_to_matrix(torch.tensor(s.target_rot6d))
        r1 = rot6d_to_matrix(torch.tensor(a.proprio[3:9])).T @ rot6d_to_matrix(torch.tensor(a.target_rot6d))
        assert torch.allclose(r0, r1, atol=1e-5)
        # the nearest cloud point to the target keeps its distance unless it was cropped away
        d0 = np.linalg.norm(s.xyz - s.target_position, axis=1).min()
        d1 = np.linalg.norm(a.xyz - a.target_position, axis=1).min()
        assert d1 >= d0 - 1e-5
        # recover the motion from the TCP: yaw from the rotation, shift within range
        rot = (rot6d_to_matrix(torch.tensor(a.proprio[3:9])) @ rot6d_to_matrix(torch.tensor(s.proprio[3:9])).T).numpy()
        yaw = math.degrees(math.atan2(rot[1, 0], rot[0, 0]))
        assert abs(yaw) <= 45.0 + 1e-3 and abs(rot[2, 2] - 1.0) < 1e-5
        centre = 0.5 * (ds.scene_min + ds.scene_max)
        shift = tcp1 - ((tcp0 - centre) @ rz(math.radians(yaw)).T + centre)
        assert np.all(np.abs(shift) <= np.array([0.125, 0.125, 0.04]) + 1e-4)
        moved += np.abs(shift).max() > 1e-3
        assert a.lang is s.lang and a.target_open == s.target_open
    assert moved >= len(ds.samples) - 1
    off = augment_sample(ds, ds.samples[0], Augment(0.0, 0.0, 0.0), rng)
    assert off is ds.samples[0]


def test_lr_schedule():
    f = [lr_factor(s, 10, 100, 0.1) for s in range(100)]
    assert f[0] == pytest.approx(0.1) and f[9] == pytest.approx(1.0)
    assert all(b >= a for a, b in zip(f[:10], f[1:10]))
    assert all(b <= a + 1e-12 for a, b in zip(f[10:], f[11:]))
    assert lr_factor(100, 10, 100, 0.1) == pytest.approx(0.1)
    assert lr_factor(55, 10, 100, 0.1) == pytest.approx(0.1 + 0.9 * 0.5)


def test_sampling_helpers():
    assert linspace_timesteps(100, 10) == [99, 88, 77, 66, 55, 44, 33, 22, 11, 0]
    assert linspace_timesteps(100, 1) == [99]
    a = torch.tensor(rz(math.radians(30.0)))
    eye = torch.eye(3)
    assert rotation_error_deg(a, eye).item() == pytest.approx(30.0, abs=1e-3)
    assert torch.allclose(rot6d_to_matrix(torch.cat([a[:, 0], a[:, 1]])), a, atol=1e-6)
    pts = torch.tensor([[[0.0, 0, 0], [0.01, 0, 0], [0.02, 0, 0], [1.0, 0, 0]]])
    d = density(pts, 0.015)
    assert d.argmax().item() == 1 and d[0, 3].item() == pytest.approx(0.25)


def _run(dataset: Path, out: Path, cfg: Path, *extra: str) -> None:
    train_main(["--data", str(dataset), "--val-fraction", "0.5", "--out", str(out), "--config", str(cfg),
                "--steps", "6", "--batch", "3", "--k", "2", "--warmup", "2", "--eval-every", "3",
                "--ckpt-every", "2", "--val-candidates", "4", "--val-steps", "2", "--threads", "1",
                "--no-progress", *extra])


def _losses(out: Path) -> list[list[str]]:
    with open(out / "metrics.csv") as f:
        return [[r["step"], r["loss"], r["pose"], r["lr"]] for r in csv.DictReader(f)]


def test_train_resume_export(dataset, tmp_path):
    cfg = tmp_path / "model.json"
    cfg.write_text(small_config().to_json())
    whole, split = tmp_path / "whole", tmp_path / "split"
    _run(dataset, whole, cfg, "--export", str(tmp_path / "whole.safetensors"))
    _run(dataset, split, cfg, "--stop-after", "3")
    assert len(_losses(split)) == 3 and not (tmp_path / "split.safetensors").exists()
    # a crash after the checkpoint left rows of steps that will be redone: resume drops them
    with open(split / "metrics.csv", "a") as f:
        f.write("4,0.1,9.9,9.9,9.9,9.9,9.9,1.0\n")
    _run(dataset, split, cfg, "--resume", "--export", str(tmp_path / "split.safetensors"))
    # the resumed run continues the same curve: same batches, noise, augmentation and optimiser
    assert _losses(split) == _losses(whole)
    a, b = load_safetensors(tmp_path / "whole.safetensors"), load_safetensors(tmp_path / "split.safetensors")
    for (n, x), (_, y) in zip(a.state_dict().items(), b.state_dict().items()):
        assert torch.equal(x, y), n
    # training moved the weights away from the seeded initialisation
    assert moved_from_init(a)
    with open(whole / "val.csv") as f:
        rows = list(csv.DictReader(f))
    assert [r["step"] for r in rows] == ["3", "6"]
    for r in rows:
        assert 0.0 <= float(r["open_acc"]) <= 1.0 and float(r["trans_cm_mean"]) >= 0.0
    png = (whole / "loss.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 2000
    # --init starts from exported weights (with lr 0 they come back out unchanged)
    _run(dataset, tmp_path / "init", cfg, "--init", str(tmp_path / "whole.safetensors"), "--lr", "0",
         "--export", str(tmp_path / "init.safetensors"))
    c = load_safetensors(tmp_path / "init.safetensors")
    for (n, x), (_, y) in zip(a.state_dict().items(), c.state_dict().items()):
        assert torch.equal(x, y), n
    other = tmp_path / "other.json"
    other.write_text(ModelConfig.micro().to_json())
    with pytest.raises(ValueError, match="--init"):
        _run(dataset, tmp_path / "init2", other, "--init", str(tmp_path / "whole.safetensors"))


def test_schedule_steps_stops_a_longer_schedule_early(dataset, tmp_path):
    """--steps 4 --schedule-steps 6 is the first four steps of the 6-step run (same LR, batches and
    losses), exported: how a shorter stage reuses a longer run's schedule."""
    cfg = tmp_path / "model.json"
    cfg.write_text(small_config().to_json())
    _run(dataset, tmp_path / "whole", cfg)
    _run(dataset, tmp_path / "early", cfg, "--steps", "4", "--schedule-steps", "6",
         "--export", str(tmp_path / "early.safetensors"))
    whole, early = _losses(tmp_path / "whole"), _losses(tmp_path / "early")
    assert early == whole[:4] and float(early[-1][3]) > float(whole[-1][3])
    assert (tmp_path / "early.safetensors").is_file()
    # without it the 4-step run decays over its own 4 steps: another LR by step 4
    _run(dataset, tmp_path / "own", cfg, "--steps", "4")
    assert _losses(tmp_path / "own")[3][3] != early[3][3]
    with pytest.raises(SystemExit):
        _run(dataset, tmp_path / "bad", cfg, "--schedule-steps", "5")


def test_resume_before_the_first_evaluation_keeps_val_csv_readable(dataset, tmp_path):
    """Stopped before any evaluation, a run has an empty val.csv; the resumed run writes its
    header (it used to append headerless rows, which broke loss.png and every reader)."""
    cfg = tmp_path / "model.json"
    cfg.write_text(small_config().to_json())
    out = tmp_path / "run"
    _run(dataset, out, cfg, "--stop-after", "2")  # first evaluation at step 3
    assert (out / "val.csv").read_text() == ""
    _run(dataset, out, cfg, "--resume")
    with open(out / "val.csv") as f:
        rows = list(csv.DictReader(f))
    assert [r["step"] for r in rows] == ["3", "6"] and all(float(r["trans_cm_mean"]) >= 0 for r in rows)


def test_bf16_autocast_trains_the_same_model_in_fp32_weights(dataset, tmp_path):
    """--precision bf16 runs the training forward under bfloat16 autocast: the same batches and
    noise give losses within bf16 rounding of the fp32 run's, the weights move and are exported
    as fp32, and a checkpoint does not resume under the other precision."""
    cfg = tmp_path / "model.json"
    cfg.write_text(small_config().to_json())
    _run(dataset, tmp_path / "fp32", cfg, "--stop-after", "3")
    _run(dataset, tmp_path / "bf16", cfg, "--stop-after", "3", "--precision", "bf16")
    _run(dataset, tmp_path / "bf16", cfg, "--resume", "--precision", "bf16",
         "--export", str(tmp_path / "bf16.safetensors"))
    a, b = _losses(tmp_path / "fp32"), _losses(tmp_path / "bf16")
    assert len(b) == 6 and all(math.isfinite(float(r[1])) for r in b)
    # step 1 is before any update: the same loss up to bf16's ~3 significant digits, but not bit-equal
    assert float(b[0][1]) == pytest.approx(float(a[0][1]), rel=0.03) and b[0][1] != a[0][1]
    m = load_safetensors(tmp_path / "bf16.safetensors")
    assert all(t.dtype == torch.float32 for t in m.state_dict().values())
    assert moved_from_init(m)
    with pytest.raises(ValueError, match="--precision"):
        _run(dataset, tmp_path / "fp32", cfg, "--resume", "--precision", "bf16")


def test_calibration_error_moves_the_cloud_alone_within_its_bounds(dataset):
    """The cloud moves rigidly (pairwise distances kept) by at most the bounds; TCP and target
    stay; zero bounds leave the sample as it is."""
    ds = KeyframeDataset(dataset)
    rng = np.random.default_rng(5)
    centre = 0.5 * (ds.scene_min + ds.scene_max)
    moved = 0
    for s in ds.samples:
        keep = ds.inside(s.xyz)
        a = calibration_error_sample(ds, s, 0.02, 2.0, rng)
        assert ds.inside(a.xyz).all() and 0 < len(a.xyz) <= len(s.xyz)
        np.testing.assert_array_equal(a.proprio, s.proprio)
        np.testing.assert_array_equal(a.target_position, s.target_position)
        # recover the motion from three kept points (matched by pixel index): a rotation within
        # 2 degrees and a translation of the centre within 2 cm
        src = {int(p): x for p, x in zip(s.pixel[keep], s.xyz[keep])}
        pairs = [(src[int(p)], x) for p, x in zip(a.pixel, a.xyz) if int(p) in src]
        assert len(pairs) >= 3
        p0 = np.array([q for q, _ in pairs]) - centre
        p1 = np.array([q for _, q in pairs]) - centre
        m0, m1 = p0.mean(0), p1.mean(0)
        u, _, vt = np.linalg.svd((p0 - m0).T @ (p1 - m1))
        r = (u @ vt).T
        assert np.linalg.det(r) > 0
        np.testing.assert_allclose((p0 - m0) @ r.T, p1 - m1, atol=1e-4)
        angle = math.degrees(math.acos(np.clip((np.trace(r) - 1) / 2, -1, 1)))
        assert angle <= 2.0 + 1e-2
        assert np.linalg.norm(m1 - m0 @ r.T) <= 0.02 + 1e-4
        moved += angle > 0.01
    assert moved >= len(ds.samples) - 1
    assert calibration_error_sample(ds, ds.samples[0], 0.0, 0.0, rng) is ds.samples[0]


def test_calibration_error_is_checked_and_part_of_a_resumed_run(dataset, tmp_path):
    cfg = tmp_path / "model.json"
    cfg.write_text(small_config().to_json())
    out = tmp_path / "run"
    with pytest.raises(SystemExit):
        _run(dataset, out, cfg, "--aug-calib-deg", "45")
    _run(dataset, out, cfg, "--stop-after", "2", "--aug-calib-m", "0.01", "--aug-calib-deg", "1")
    with pytest.raises(ValueError, match="--aug-calib-m"):
        _run(dataset, out, cfg, "--resume", "--aug-calib-deg", "1")
    _run(dataset, out, cfg, "--resume", "--aug-calib-m", "0.01", "--aug-calib-deg", "1")


def test_refuses_to_clobber_or_resume_a_different_run(dataset, tmp_path):
    cfg = tmp_path / "model.json"
    cfg.write_text(small_config().to_json())
    out = tmp_path / "run"
    _run(dataset, out, cfg, "--stop-after", "2")
    with pytest.raises(FileExistsError, match="--resume"):
        _run(dataset, out, cfg)
    with pytest.raises(ValueError, match="--lr"):
        _run(dataset, out, cfg, "--resume", "--lr", "1e-2")
    with pytest.raises(FileNotFoundError, match="does not exist"):
        _run(dataset, tmp_path / "fresh", cfg, "--resume")


def _ddp(dataset: Path, out: Path, cfg: Path, *extra: str) -> subprocess.CompletedProcess:
    env = dict(__import__("os").environ, OMP_NUM_THREADS="1")
    r = subprocess.run([PY, "-m", "torch.distributed.run", "--standalone", "--nproc-per-node", "2",
                        "-m", "pdfactor_train.train", "--data", str(dataset), "--val-fraction", "0.5",
                        "--out", str(out), "--config", str(cfg), "--steps", "4", "--batch", "2", "--k", "2",
                        "--eval-every", "4", "--ckpt-every", "2", "--val-candidates", "4", "--val-steps", "2",
                        "--threads", "1", "--no-progress", *extra],
                       capture_output=True, text=True, env=env, timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    return r


def test_ddp_two_processes_on_cpu(dataset, tmp_path):
    """`torchrun --nproc-per-node 2` (gloo on CPU): both ranks train in step, rank 0 logs,
    checkpoints (with each rank's random state) and exports weights the loader accepts; a run
    stopped and resumed continues the uninterrupted run's curve to the same weights."""
    cfg = tmp_path / "model.json"
    cfg.write_text(small_config().to_json())
    whole, split = tmp_path / "whole", tmp_path / "split"
    r = _ddp(dataset, whole, cfg, "--export", str(tmp_path / "whole.safetensors"))
    assert r.stdout.count("stopped (steps) at step 4/4") == 1  # rank 0 only
    assert len(_losses(whole)) == 4
    ranks = torch.load(whole / "checkpoint.pt", weights_only=False)["ranks"]
    assert len(ranks) == 2 and ranks[0]["rng"] != ranks[1]["rng"]  # the ranks draw different batches
    _ddp(dataset, split, cfg, "--stop-after", "2")
    assert len(_losses(split)) == 2
    _ddp(dataset, split, cfg, "--resume", "--export", str(tmp_path / "split.safetensors"))
    # rank 1 resumed its own streams too: with rank 0's it would draw rank 0's batches
    assert _losses(split) == _losses(whole)
    a, b = load_safetensors(tmp_path / "whole.safetensors"), load_safetensors(tmp_path / "split.safetensors")
    for (n, x), (_, y) in zip(a.state_dict().items(), b.state_dict().items()):
        assert torch.equal(x, y), n


def test_ddp_ranks_stop_together_at_the_time_limit(dataset, tmp_path):
    """Each rank's clock passes --time-limit-min at its own moment; rank 0 decides for all
    (`Trainer.agreed`), so no rank is left waiting for gradients that never come (the run would
    hang, not fail). Checked where the ranks disagree, then end to end."""
    script = tmp_path / "agree.py"
    script.write_text(
        "import sys, types, torch, torch.distributed as dist\n"
        "from pdfactor_train.train import Trainer\n"
        "dist.init_process_group('gloo')\n"
        "rank = dist.get_rank()\n"
        "me = types.SimpleNamespace(world=2, device=torch.device('cpu'))\n"
        # One file per rank: two ranks printing to one stdout interleave their lines.
        "open(sys.argv[1] + f'.{rank}', 'w')"
        ".write(f'{Trainer.agreed(me, rank == 0)} {Trainer.agreed(me, rank == 1)}')\n"
        "dist.destroy_process_group()\n")
    env = dict(__import__("os").environ, OMP_NUM_THREADS="1")
    answers = tmp_path / "agreed"
    r = subprocess.run([PY, "-m", "torch.distributed.run", "--standalone", "--nproc-per-node", "2", str(script),
                        str(answers)], capture_output=True, text=True, env=env, timeout=120)
    assert r.returncode == 0, r.stderr[-3000:]
    # rank 0 says stop and rank 1 not: both stop; rank 1 says stop and rank 0 not: neither
    assert [Path(f"{answers}.{rank}").read_text() for rank in (0, 1)] == ["True False", "True False"]
    cfg = tmp_path / "model.json"
    cfg.write_text(small_config().to_json())
    r = _ddp(dataset, tmp_path / "run", cfg, "--time-limit-min", "1e-9", "--export", str(tmp_path / "w.safetensors"))
    assert r.stdout.count("stopped (time-limit) at step 1/4") == 1
    load_safetensors(tmp_path / "w.safetensors")


def test_breakdown_groups_every_sample_by_task_and_keyframe(dataset, tmp_path):
    from pdfactor_train.breakdown import breakdown
    from pdfactor_train.data import task_and_scene
    from pdfactor_train.model import PDFactor
    from pdfactor_train.train import score_keyframes

    assert task_and_scene("pick_any_block_1003")[0] == "pick_any_block" and task_and_scene("custom")[0] == "custom"
    ds = KeyframeDataset(dataset)
    model = PDFactor(small_config()).eval()
    model.reset_parameters(generator=torch.Generator().manual_seed(0))
    rows = breakdown(model, ds, candidates=4, steps=2)
    want = {(ds.task_of(s), s.keyframe) for s in ds.samples}
    assert {(r["task"], r["keyframe"]) for r in rows} == want
    assert {r["task"] for r in rows} == {"pick_place_bowl", "press_button"}
    assert sum(r["samples"] for r in rows) == len(ds)
    # The groups partition the same scores that validation averages (same seed, same order).
    overall = score_keyframes(model, ds, 4, 2, "cpu")["trans_cm"]
    weighted = sum(r["trans_cm_mean"] * r["samples"] for r in rows) / len(ds)
    assert math.isclose(weighted, overall.mean().item(), rel_tol=1e-5)
    for r in rows:
        assert 0.0 <= r["within_2cm"] <= 1.0 and r["trans_cm_median"] >= 0.0


def test_variants_of_a_scene_stay_on_one_side_of_the_split():
    from pdfactor_train.data import task_and_scene

    assert task_and_scene("pick_place_bowl_1000") == ("pick_place_bowl", "pick_place_bowl_1000")
    assert task_and_scene("pick_place_bowl_1000v2") == ("pick_place_bowl", "pick_place_bowl_1000")
    assert task_and_scene("my_bag") == ("my_bag", "my_bag")
    names = [f"{t}_{s}{v}" for t in ("press_button", "stack_blocks") for s in range(10) for v in ("", "v1", "v2")]
    train, val = split_episodes(names, 0.2, seed=3)
    assert train | val == set(names) and not train & val
    scenes_val = {task_and_scene(n)[1] for n in val}
    assert len(scenes_val) == 4  # 2 of 10 scenes per task
    assert all(task_and_scene(n)[1] not in scenes_val for n in train)


def test_bench_step_times_both_precisions_of_the_trainer_step(dataset, capsys, tmp_path, monkeypatch):
    from pdfactor_train import bench_step

    monkeypatch.chdir(tmp_path)
    assert bench_step.main(["--data", str(dataset), "--batch", "2", "--k", "2", "--steps", "1", "--rounds", "1",
                            "--threads", "1"]) == 0
    out = capsys.readouterr().out
    for p in ("fp32", "bf16"):
        m = re.search(rf"{p}: median ([0-9.]+) s/step", out)
        assert m and float(m[1]) > 0, out
    assert re.search(r"fp32 / bf16 = [0-9.]+", out) and not list(tmp_path.iterdir())  # nothing written


def test_task_balance_gives_every_task_an_equal_share_of_the_batches(dataset, tmp_path):
    """--balance task: the fixture holds 10 pick_place_bowl keyframes and 4 press_button ones;
    uniform draws give press_button 4/14 of a batch, task balance 1/2 (1/20 per bowl keyframe,
    1/8 per button keyframe). The run trains and a checkpoint does not resume under the other mode."""
    from pdfactor_train.train import Trainer, parse_args, sample_probabilities

    ds = KeyframeDataset(dataset)
    tasks = np.array([ds.task_of(s) for s in ds.samples])
    assert sorted(set(tasks)) == ["pick_place_bowl", "press_button"] and (tasks == "press_button").sum() == 4
    assert sample_probabilities(ds, "sample") is None
    p = sample_probabilities(ds, "task")
    assert np.allclose(p[tasks == "pick_place_bowl"], 1 / 20) and np.allclose(p[tasks == "press_button"], 1 / 8)
    cfg = tmp_path / "model.json"
    cfg.write_text(small_config().to_json())
    t = Trainer(parse_args(["--data", str(dataset), "--val-fraction", "0", "--out", str(tmp_path / "x"),
                            "--config", str(cfg), "--balance", "task", "--batch", "4000"]))
    assert len(t.train_ds) == len(ds)
    share = (tasks[t.draw_indices()] == "press_button").mean()  # a batch of 4000, as training draws it
    assert 0.45 < share < 0.55, share
    _run(dataset, tmp_path / "bal", cfg, "--stop-after", "2", "--balance", "task")
    assert len(_losses(tmp_path / "bal")) == 2
    with pytest.raises(ValueError, match="--balance"):
        _run(dataset, tmp_path / "bal", cfg, "--resume")


def test_task_weight_scales_a_task_share(dataset, tmp_path):
    """--task-weight press_button=3 with --balance task: press_button gets 3/4 of the draws (3/16
    per button keyframe, 1/40 per bowl keyframe); bad weights, unknown tasks and weights without
    task balance are refused."""
    from pdfactor_train.train import Trainer, parse_args, parse_task_weights, sample_probabilities

    ds = KeyframeDataset(dataset)
    tasks = np.array([ds.task_of(s) for s in ds.samples])
    p = sample_probabilities(ds, "task", parse_task_weights(["press_button=3"]))
    assert np.allclose(p[tasks == "pick_place_bowl"], 1 / 40) and np.allclose(p[tasks == "press_button"], 3 / 16)
    for bad in (["press_button"], ["press_button=0"], ["press_button=nan"], ["=2"]):
        with pytest.raises(ValueError, match="TASK=W"):
            parse_task_weights(bad)
    with pytest.raises(ValueError, match="twice"):
        parse_task_weights(["press_button=2", "press_button=3"])
    with pytest.raises(ValueError, match="stack_blocks"):
        sample_probabilities(ds, "task", {"stack_blocks": 2.0})
    with pytest.raises(ValueError, match="--balance task"):
        sample_probabilities(ds, "sample", {"press_button": 2.0})
    cfg = tmp_path / "model.json"
    cfg.write_text(small_config().to_json())
    t = Trainer(parse_args(["--data", str(dataset), "--val-fraction", "0", "--out", str(tmp_path / "x"), "--config",
                            str(cfg), "--balance", "task", "--task-weight", "press_button=3", "--batch", "4000"]))
    share = (tasks[t.draw_indices()] == "press_button").mean()
    assert 0.70 < share < 0.80, share


def test_keyframe_weight_moves_draws_within_a_task(dataset, tmp_path):
    """--keyframe-weight pick_place_bowl:3=4: the bowl's keyframe 3 (its place keyframe) gets 4
    times the draws of another bowl keyframe, the bowl keeps half of all draws and press_button's
    keyframes stay as they were; malformed weights, keyframes the data lacks and weights without
    task balance are refused, and a checkpoint does not resume under other keyframe weights."""
    from pdfactor_train.train import Trainer, parse_args, parse_keyframe_weights, sample_probabilities

    ds = KeyframeDataset(dataset)
    tasks = np.array([ds.task_of(s) for s in ds.samples])
    kfs = np.array([s.keyframe for s in ds.samples])
    bowl, place = tasks == "pick_place_bowl", (tasks == "pick_place_bowl") & (kfs == 3)
    assert place.sum() == 2 and bowl.sum() == 10, (place.sum(), bowl.sum())
    weights = parse_keyframe_weights(["pick_place_bowl:3=4"])
    assert weights == {("pick_place_bowl", 3): 4.0}
    p = sample_probabilities(ds, "task", None, weights)
    assert np.isclose(p[bowl].sum(), 0.5) and np.allclose(p[tasks == "press_button"], 1 / 8)
    assert np.allclose(p[place], 0.5 * 4 / 16) and np.allclose(p[bowl & ~place], 0.5 / 16)
    for bad in (["pick_place_bowl=2"], ["pick_place_bowl:x=2"], ["pick_place_bowl:-1=2"], [":3=2"],
                ["pick_place_bowl:3=0"], ["pick_place_bowl:3"]):
        with pytest.raises(ValueError, match="TASK:I=W"):
            parse_keyframe_weights(bad)
    with pytest.raises(ValueError, match="twice"):
        parse_keyframe_weights(["pick_place_bowl:3=2", "pick_place_bowl:3=3"])
    with pytest.raises(ValueError, match="press_button:7"):
        sample_probabilities(ds, "task", None, {("press_button", 7): 2.0})
    with pytest.raises(ValueError, match="--balance task"):
        sample_probabilities(ds, "sample", None, weights)
    cfg = tmp_path / "model.json"
    cfg.write_text(small_config().to_json())
    t = Trainer(parse_args(["--data", str(dataset), "--val-fraction", "0", "--out", str(tmp_path / "x"), "--config",
                            str(cfg), "--balance", "task", "--keyframe-weight", "pick_place_bowl:3=4",
                            "--batch", "4000"]))
    drawn = t.draw_indices()
    share = place[drawn].mean()  # 1/4 of the draws, against 1/10 without the weight
    assert 0.21 < share < 0.29, share
    _run(dataset, tmp_path / "kw", cfg, "--stop-after", "2", "--balance", "task", "--keyframe-weight",
         "pick_place_bowl:3=4")
    with pytest.raises(ValueError, match="--keyframe-weight"):
        _run(dataset, tmp_path / "kw", cfg, "--resume", "--balance", "task")



def test_second_stage_views_and_training(dataset, tmp_path):
    """--zoom: every view keeps the target inside the box, stretched about it by the factor; the
    run trains, validates in base-frame centimetres and exports the factor for the node."""
    from pdfactor_train.data import jittered_zoom, zoom_sample
    from pdfactor_train.export import read_zoom

    ds = KeyframeDataset(dataset)
    rng = np.random.default_rng(0)
    s = ds.samples[0]
    on_target = zoom_sample(ds, s, s.target_position, 3.0)
    centre = 0.5 * (ds.scene_min + ds.scene_max)
    np.testing.assert_allclose(on_target.target_position, centre, atol=1e-6)
    # A point 1 cm from the target appears 3 cm from the box's centre; points farther than the
    # view's half size are gone.
    d = np.abs(on_target.xyz - centre)
    assert (d <= 0.5 * (ds.scene_max - ds.scene_min) + 1e-6).all() and 0 < len(on_target.xyz) < len(s.xyz)
    for s in ds.samples:
        z = jittered_zoom(ds, s, 3.0, 0.04, rng)
        if z is not None:
            assert ds.inside(z.target_position)
            np.testing.assert_array_equal(z.target_rot6d, s.target_rot6d)
    cfg = tmp_path / "model.json"
    cfg.write_text(small_config().to_json())
    out = tmp_path / "fine"
    _run(dataset, out, cfg, "--zoom", "3", "--export", str(tmp_path / "fine.safetensors"))
    assert read_zoom(tmp_path / "fine.safetensors") == 3.0
    with open(out / "val.csv") as f:
        rows = list(csv.DictReader(f))
    assert [r["step"] for r in rows] == ["3", "6"]
    # An untrained second stage misses by about a third of the view (21 cm in the base frame on
    # this data); read in the view's metres, without the division by the factor, it is 3× that.
    assert 0.0 < float(rows[-1]["trans_cm_mean"]) < 40.0
    with pytest.raises(ValueError, match="--zoom"):
        _run(dataset, tmp_path / "bad", cfg, "--zoom", "1")
