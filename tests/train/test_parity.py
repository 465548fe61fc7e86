"""PyTorch ⇄ Rust parity: the same weights file and inputs give the same numbers.

A randomly initialised torch model (every tensor random, the zero-initialised adaLN gates and
ε output included, so every path carries signal) is exported with ``export.py``; the Rust side
(``model::forward_io::forward_from_files`` through the ``pdfactor_forward`` example or
``pdfactor forward``) runs one observation at a time; torch runs the same observations as one
padded batch and alone. Encoder outputs (field planes), sampled latents, ε and head logits
must agree to 1e-4 (float32 torch, and float64 torch as the exact reference).
"""

from __future__ import annotations

import copy
import math
import subprocess
from pathlib import Path

import numpy as np
import pytest
import torch
from safetensors.torch import load_file, save_file

from conftest import nano_config
from pdfactor_train.config import DiffusionConfig, ModelConfig
from pdfactor_train.data import KeyframeDataset, Sample, zoom_sample
from pdfactor_train.export import export_safetensors, load_safetensors, read_zoom
from pdfactor_train.model import PLANE_NAMES, CloudBatch, PDFactor, tensor_specs
from pdfactor_train.schedule import alphas_cumprod

TOL = 1e-4
#: Compared outputs: the check of the issue (encoder output, latents, ε, heads) + intermediates.
KEYS = ["point_feats", "planes.hw", "planes.dh", "planes.wd", "cond", "field.hw", "field.dh", "field.wd",
        "latents", "action_latents", "eps", "open_logit", "collision_logit"]


@torch.no_grad()
def perturb_(model: PDFactor, gen: torch.Generator) -> None:
    """Every tensor random: Xavier-uniform weights (adaLN and ε output too), biases U(±0.1),
    plane_embed N(0, 0.3) (large enough that a plane-order mix-up shows)."""
    for name, p in model.named_parameters():
        if name == "plane_embed":
            p.normal_(0.0, 0.3, generator=gen)
        elif p.dim() >= 2:
            rf = p[0, 0].numel() if p.dim() > 2 else 1
            a = math.sqrt(6.0 / (p[0].numel() + p.shape[0] * rf))
            p.uniform_(-a, a, generator=gen)
        else:
            p.uniform_(-0.1, 0.1, generator=gen)


def make_obs(cfg: ModelConfig, gen: torch.Generator, n_points: int, n_lang: int, grid_hw=None,
             n_act: int = 7, n_query: int = 9) -> dict[str, torch.Tensor]:
    """Inputs of one observation, named as forward_io reads them. Points reach slightly outside
    the box (clamped cells, border sampling); timesteps repeat (batched denoiser calls)."""
    obs = {
        "xyz_norm": torch.rand(n_points, 3, generator=gen) * 2.2 - 1.1,
        "rgb": torch.randint(0, 256, (n_points, 3), generator=gen, dtype=torch.uint8),
        "lang": torch.randn(n_lang, cfg.lang_dim, generator=gen),
        "proprio": torch.randn(10, generator=gen) * 0.5,
        "actions": torch.randn(n_act, 9, generator=gen) * 0.7,
        "timesteps": torch.randint(0, cfg.diffusion.train_steps, (n_act,), generator=gen, dtype=torch.int64),
        "query_points": torch.rand(n_query, 3, generator=gen) * 2.4 - 1.2,
    }
    if n_act > 4:
        obs["timesteps"][1] = obs["timesteps"][4]
    obs["timesteps"][0] = cfg.diffusion.train_steps - 1
    if grid_hw is not None:
        h, w, *tiles = grid_hw
        valid = torch.arange(h * w)
        if tiles:
            # Several cameras: only pixels inside a tile (each is as wide as its camera).
            (tiles,) = tiles
            obs["grid_tiles"] = torch.tensor(tiles, dtype=torch.int64)
            row, col = valid // w, valid % w
            inside = torch.zeros(h * w, dtype=torch.bool)
            for r0, th, tw in tiles:
                inside |= (row >= r0) & (row < r0 + th) & (col < tw)
            valid = valid[inside]
        assert n_points <= len(valid)
        obs["grid_hw"] = torch.tensor([h, w], dtype=torch.int64)
        obs["grid_pixel"] = valid[torch.randperm(len(valid), generator=gen)[:n_points]].to(torch.int64)
    return obs


def run_rust(forward_cmd: list[str], weights: Path, obs: dict, tmp: Path, tag: str) -> dict[str, torch.Tensor]:
    inp, out = tmp / f"in_{tag}.safetensors", tmp / f"out_{tag}.safetensors"
    save_file({k: v.contiguous() for k, v in obs.items()}, str(inp))
    r = subprocess.run(forward_cmd + ["forward", "--weights", str(weights), "--inputs", str(inp), "--out", str(out)],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, f"rust forward failed:\n{r.stderr}"
    return load_file(str(out))


@torch.no_grad()
def run_torch(model: PDFactor, batch: list[dict], device: str = "cpu") -> list[dict[str, torch.Tensor]]:
    """Runs the observations as one batch (language padded to the longest, masked); outputs on
    the CPU."""
    dt = model.plane_embed.dtype
    if device != "cpu":
        model = copy.deepcopy(model).to(device)
        batch = [{k: v.to(device) for k, v in o.items()} for o in batch]
    b = len(batch)
    xyz = torch.cat([o["xyz_norm"] for o in batch]).to(dt)
    rgb = torch.cat([o["rgb"] for o in batch])
    counts = [o["xyz_norm"].shape[0] for o in batch]
    bidx = torch.cat([torch.full((n,), i, dtype=torch.long, device=xyz.device) for i, n in enumerate(counts)])
    grid_hw, pixel, tiles = None, None, None
    if "grid_hw" in batch[0]:
        grid_hw = tuple(int(v) for v in batch[0]["grid_hw"])
        assert all(tuple(int(v) for v in o["grid_hw"]) == grid_hw for o in batch)
        pixel = torch.cat([o["grid_pixel"] for o in batch])
    if "grid_tiles" in batch[0]:
        tiles = tuple(tuple(int(v) for v in row) for row in batch[0]["grid_tiles"])
    cloud = CloudBatch(xyz, rgb, bidx, b, grid_hw, pixel, tiles)
    lens = [o["lang"].shape[0] for o in batch]
    lang = torch.zeros(b, max(lens), model.cfg.lang_dim, dtype=dt, device=xyz.device)
    for i, o in enumerate(batch):
        lang[i, :lens[i]] = o["lang"].to(dt)
        lang[i, lens[i]:] = 1e3  # padding garbage must not leak through the mask
    proprio = torch.stack([o["proprio"] for o in batch]).to(dt)
    enc = model.encode(cloud, lang, proprio, lang_len=torch.tensor(lens))
    actions = torch.stack([o["actions"] for o in batch]).to(dt)
    t = torch.stack([o["timesteps"] for o in batch])
    q = torch.stack([o["query_points"] for o in batch]).to(dt)
    eps = model.denoise(enc.field, actions, t)
    lat = model.sample_field(enc.field, q)
    alat = model.sample_field(enc.field, actions[..., :3])
    open_l, coll_l = model.heads(lat)
    feats = torch.split(enc.point_feats, counts)
    outs = []
    for i in range(b):
        o = {"point_feats": feats[i], "cond": enc.cond[i], "latents": lat[i], "action_latents": alat[i],
             "eps": eps[i], "open_logit": open_l[i], "collision_logit": coll_l[i]}
        for k, name in enumerate(PLANE_NAMES):
            o[f"planes.{name}"] = enc.planes[k][i].permute(1, 2, 0)
            o[f"field.{name}"] = enc.field[k][i].permute(1, 2, 0)
        outs.append({k: v.cpu() for k, v in o.items()})
    return outs


def compare(torch_out: dict, rust_out: dict) -> dict[str, float]:
    diffs = {}
    for k in KEYS:
        a, r = torch_out[k].to(torch.float64), rust_out[k].to(torch.float64)
        assert a.shape == r.shape, f"{k}: torch {tuple(a.shape)} vs rust {tuple(r.shape)}"
        diffs[k] = float((a - r).abs().max()) if a.numel() else 0.0
    return diffs


def report(title: str, diffs: dict[str, float]) -> None:
    print(f"\n{title}: " + ", ".join(f"{k} {v:.2e}" for k, v in diffs.items()))


@pytest.fixture(scope="module")
def nano_model(tmp_path_factory):
    cfg = nano_config()
    torch.manual_seed(0)
    model = PDFactor(cfg)
    perturb_(model, torch.Generator().manual_seed(1))
    path = tmp_path_factory.mktemp("parity") / "nano.safetensors"
    export_safetensors(model, path)
    return model, path


CASES = {
    # name: (n_points, lang lengths of the two observations, organized grid)
    "unorganized": ((300, 170), (4, 2), None),
    "organized": ((90, 120), (9, 3), (10, 14)),  # 9 > max_lang_tokens = 6: truncation
    # Two cameras fused: a 6×14 and a 5×9 image stacked in one 11×14 canvas.
    "two cameras": ((100, 110), (5, 3), (11, 14, ((0, 6, 14), (6, 5, 9)))),
}


@pytest.mark.parametrize("case", list(CASES))
def test_torch_and_rust_forward_agree(case, nano_model, forward_cmd, tmp_path):
    model, weights = nano_model
    cfg = model.cfg
    npts, nlang, grid = CASES[case]
    gen = torch.Generator().manual_seed(100 + len(case))
    obs = [make_obs(cfg, gen, npts[i], nlang[i], grid) for i in range(2)]
    rust = [run_rust(forward_cmd, weights, o, tmp_path, f"{case}{i}") for i, o in enumerate(obs)]
    model64 = copy.deepcopy(model).double()
    runs = {
        "float32 batch of 2": run_torch(model, obs),
        "float32 alone": run_torch(model, obs[:1]),
        "float64 batch of 2": run_torch(model64, obs),
    }
    worst = {}
    for label, outs in runs.items():
        for i, o in enumerate(outs):
            d = compare(o, rust[i])
            report(f"[{case}] {label}, observation {i}", d)
            for k, v in d.items():
                worst[k] = max(worst.get(k, 0.0), v)
    bad = {k: v for k, v in worst.items() if not v < TOL}
    assert not bad, f"torch and rust differ by more than {TOL}: {bad}"
    # Non-vacuous: the compared outputs carry signal and vary between rows / observations.
    for k in ("field.hw", "field.dh", "field.wd", "latents", "eps", "open_logit", "collision_logit"):
        assert float(rust[0][k].abs().max()) > 1e-2, f"{k} is ~0: the comparison says nothing"
    assert float(rust[0]["eps"].std(dim=0).min()) > 1e-3
    assert float((rust[0]["field.hw"] - rust[1]["field.hw"]).abs().max()) > 1e-2
    # Rust's padding-free single observation = torch's padded batch: the padding was masked.
    assert (rust[1]["latents"] - runs["float32 batch of 2"][1]["latents"]).abs().max() < TOL
    if "grid_tiles" in obs[0]:
        # The tiles matter: read as one image, the canvas mixes the cameras at their edges.
        one_image = [{k: v for k, v in o.items() if k != "grid_tiles"} for o in obs]
        mixed = run_torch(model, one_image)[0]["point_feats"]
        assert float((mixed - rust[0]["point_feats"]).abs().max()) > 1e-2


@pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device")
def test_cuda_forward_agrees_with_rust(nano_model, forward_cmd, tmp_path):
    """The torch model on the GPU (where training runs) against Rust. TF32 off for the check."""
    model, weights = nano_model
    prev = (torch.backends.cuda.matmul.allow_tf32, torch.backends.cudnn.allow_tf32)
    torch.backends.cuda.matmul.allow_tf32 = torch.backends.cudnn.allow_tf32 = False
    try:
        for case, (npts, nlang, grid) in CASES.items():
            gen = torch.Generator().manual_seed(200 + len(case))
            obs = [make_obs(model.cfg, gen, npts[i], nlang[i], grid) for i in range(2)]
            rust = [run_rust(forward_cmd, weights, o, tmp_path, f"cuda{case}{i}") for i, o in enumerate(obs)]
            for i, o in enumerate(run_torch(model, obs, device="cuda")):
                d = compare(o, rust[i])
                report(f"[{case}] cuda float32, observation {i}", d)
                assert max(d.values()) < TOL, d
    finally:
        torch.backends.cuda.matmul.allow_tf32, torch.backends.cudnn.allow_tf32 = prev


def test_parity_check_is_sensitive(nano_model, forward_cmd, tmp_path):
    """A small change of one adaLN gate bias (zero in the training init) must show: the gates
    carry signal, and the tolerance is tight enough to see a real mismatch."""
    model, weights = nano_model
    cfg = model.cfg
    obs = make_obs(cfg, torch.Generator().manual_seed(7), 200, 3)
    rust = run_rust(forward_cmd, weights, obs, tmp_path, "sens")
    changed = copy.deepcopy(model)
    w = cfg.width
    with torch.no_grad():
        changed.blocks[1].adaln.bias[2 * w:3 * w] += 0.01  # attention gate of the last block
    before = compare(run_torch(model, [obs])[0], rust)
    after = compare(run_torch(changed, [obs])[0], rust)
    assert before["field.hw"] < TOL
    assert after["field.hw"] > 10 * TOL, after
    assert after["planes.hw"] < TOL  # upstream of the transformer: unchanged


@pytest.mark.parametrize("schedule", ["linear", "scaled_linear", "squaredcos_cap_v2"])
def test_noise_schedule_matches_rust(schedule, forward_cmd, tmp_path):
    cfg = nano_config(diffusion=DiffusionConfig(train_steps=37, schedule=schedule, beta_start=2e-4, beta_end=0.03))
    model = PDFactor(cfg)
    path = tmp_path / "m.safetensors"
    export_safetensors(model, path)
    obs = make_obs(cfg, torch.Generator().manual_seed(3), 20, 1, n_act=2, n_query=1)
    rust = run_rust(forward_cmd, path, obs, tmp_path, schedule)
    ours = alphas_cumprod(cfg.diffusion)
    assert rust["alphas_cumprod"].dtype == torch.float64
    assert torch.allclose(ours, rust["alphas_cumprod"], rtol=0, atol=1e-12)
    assert bool((ours[1:] < ours[:-1]).all()) and 0 < float(ours[-1]) < float(ours[0]) < 1


def test_training_init_round_trips_through_rust(forward_cmd, tmp_path):
    """The training initialisation (zero gates, ε̂ = 0) as Rust reads it: ε is exactly 0 and the
    field does not depend on the instruction (blocks are identities)."""
    cfg = nano_config()
    model = PDFactor(cfg)
    path = tmp_path / "init.safetensors"
    export_safetensors(model, path)
    gen = torch.Generator().manual_seed(5)
    obs = make_obs(cfg, gen, 150, 4)
    a = run_rust(forward_cmd, path, obs, tmp_path, "a")
    obs["lang"] = torch.randn(obs["lang"].shape, generator=gen)
    b = run_rust(forward_cmd, path, obs, tmp_path, "b")
    assert bool((a["eps"] == 0).all())
    assert float((a["field.wd"] - b["field.wd"]).abs().max()) < 1e-6
    assert float(a["field.wd"].abs().max()) > 1e-3
    torch_out = run_torch(model, [obs])[0]
    assert max(compare(torch_out, b).values()) < TOL


@pytest.mark.parametrize("preset", ["micro", "tiny", "small", "base"])
def test_presets_and_tensor_names_match_rust(preset, example_bin):
    import json

    r = subprocess.run([str(example_bin), "preset", preset], capture_output=True, text=True, check=True)
    rust_cfg = json.loads(r.stdout)
    ours = ModelConfig.by_name(preset)
    assert rust_cfg == ours.to_dict()
    r = subprocess.run([str(example_bin), "specs", ours.to_json()], capture_output=True, text=True, check=True)
    rust_specs = [(n, s) for n, s in json.loads(r.stdout)]
    assert rust_specs == tensor_specs(ours)
    sd = PDFactor(ours).state_dict() if preset == "micro" else None
    if sd is not None:
        assert {k: list(v.shape) for k, v in sd.items()} == dict(tensor_specs(ours))


def test_nano_specs_match_rust_and_export_round_trips(example_bin, nano_model, tmp_path):
    import json

    model, path = nano_model
    r = subprocess.run([str(example_bin), "specs", model.cfg.to_json()], capture_output=True, text=True, check=True)
    assert [(n, s) for n, s in json.loads(r.stdout)] == tensor_specs(model.cfg)
    back = load_safetensors(path)
    assert back.cfg == model.cfg
    for (k, v), (k2, v2) in zip(model.state_dict().items(), back.state_dict().items()):
        assert k == k2 and torch.equal(v, v2), k


def scene_dataset(scene_min, scene_max) -> KeyframeDataset:
    """A dataset object holding only a scene box (what the zoom functions read)."""
    ds = KeyframeDataset.__new__(KeyframeDataset)
    ds.scene_min = np.asarray(scene_min, dtype=np.float32)
    ds.scene_max = np.asarray(scene_max, dtype=np.float32)
    return ds


@pytest.mark.parametrize("organized", [False, True])
def test_second_stage_view_matches_rust(organized, nano_model, forward_cmd, tmp_path):
    """PDFactor-2's second stage: the trainer's zoomed view (``data.zoom_sample``) and the node's
    (``core::model::zoom``, through ``forward --inputs`` with ``zoom``) give the same points,
    proprioception and network outputs, and Rust reads the factor the export writes."""
    model, _ = nano_model
    weights = tmp_path / "fine.safetensors"
    export_safetensors(model, weights, zoom=2.0)
    assert read_zoom(weights) == 2.0
    cfg = model.cfg
    gen = torch.Generator().manual_seed(11 + organized)
    n = 600
    obs = make_obs(cfg, gen, n, 4, (30, 25) if organized else None)
    obs["xyz_norm"] = torch.rand(n, 3, generator=gen) * 2.0 - 1.0  # inside the box, as extract crops
    ds = scene_dataset([0.2, -0.5, -0.05], [1.0, 0.5, 0.6])
    xyz = ds.denormalize(obs["xyz_norm"].numpy())
    center = ds.denormalize(np.array([0.2, -0.3, 0.1], dtype=np.float32))
    pixel = obs["grid_pixel"].numpy().astype(np.int32) if organized else np.full(n, -1, np.int32)
    s = Sample(xyz=xyz, rgb=obs["rgb"].numpy(), pixel=pixel, grid_hw=(30, 25) if organized else (1, n),
               lang=obs["lang"].numpy(), proprio=obs["proprio"].numpy(), target_position=center,
               target_rot6d=np.zeros(6, np.float32), target_open=1.0, target_collision=0.0, episode=0, keyframe=0)
    z = zoom_sample(ds, s, center, 2.0)
    assert z is not None and 40 < len(z.xyz) < n / 2, len(z.xyz)
    seen = dict(obs, xyz_norm=torch.from_numpy(ds.normalize(z.xyz)), rgb=torch.from_numpy(z.rgb),
                proprio=torch.from_numpy(z.proprio))
    if organized:
        seen["grid_pixel"] = torch.from_numpy(z.pixel.astype(np.int64))
    zoom_in = dict(obs, zoom=torch.tensor([*center.tolist(), 2.0]),
                   scene_bounds=torch.from_numpy(np.stack([ds.scene_min, ds.scene_max])))
    rust = run_rust(forward_cmd, weights, zoom_in, tmp_path, f"zoom{organized}")
    assert torch.equal(rust["zoom.xyz_norm"], seen["xyz_norm"])
    assert float((rust["zoom.proprio"] - seen["proprio"]).abs().max()) < 1e-6
    # The view moved the TCP (it is not the first stage's proprioception).
    assert float((seen["proprio"][:3] - obs["proprio"][:3]).abs().min()) > 1e-2
    d = compare(run_torch(model, [seen])[0], rust)
    report(f"[zoom, organized={organized}]", d)
    assert max(d.values()) < TOL, d
    assert float(rust["field.hw"].abs().max()) > 1e-2
    # Without the view the network sees another scene: the comparison is not vacuous.
    plain = run_rust(forward_cmd, weights, obs, tmp_path, f"plain{organized}")
    assert float((plain["field.hw"] - rust["field.hw"]).abs().max()) > 1e-2


def test_rust_refuses_a_zoom_factor_out_of_range(nano_model, forward_cmd, tmp_path):
    model, _ = nano_model
    weights = tmp_path / "bad.safetensors"
    export_safetensors(model, weights, zoom=1.0)
    obs = make_obs(model.cfg, torch.Generator().manual_seed(2), 20, 2)
    inp, out = tmp_path / "in.safetensors", tmp_path / "out.safetensors"
    save_file({k: v.contiguous() for k, v in obs.items()}, str(inp))
    r = subprocess.run(forward_cmd + ["forward", "--weights", str(weights), "--inputs", str(inp), "--out", str(out)],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode != 0 and "zoom factor 1 outside" in r.stderr, r.stderr
