"""Shared fixtures of the training-pipeline tests: the Rust forward binary, a small model config,
and random model inputs."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

import torch

from pdfactor_train.config import DiffusionConfig, ModelConfig

REPO = Path(__file__).resolve().parents[2]

# Small tensors: one thread is as fast, and immune to the spin-wait slow-down of OpenMP pools
# when other processes load the CPU (measured: docs/training.md).
torch.set_num_threads(1)

EXAMPLE = "pdfactor_forward"


def nano_config(**over) -> ModelConfig:
    """A small config that still exercises every path: non-cubic planes, field upsampling
    neither 1 nor the patch size, field/denoiser widths different from the token width, a head
    dim with unrotated RoPE dims (32 = 3·10 + 2), mlp_ratio ≠ 4."""
    c = ModelConfig(
        name="nano", depth=2, width=64, heads=2, mlp_ratio=3, plane_res=[16, 12, 8], patch=4,
        point_dim=16, field_upsample=2, field_dim=24, denoiser_blocks=2, denoiser_width=40,
        time_freq_dim=32, max_lang_tokens=6, lang_dim=20, rope_theta=10000.0, ln_eps=1e-6,
        diffusion=DiffusionConfig(train_steps=50, schedule="squaredcos_cap_v2"),
    )
    for k, v in over.items():
        setattr(c, k, v)
    c.validate()
    return c


def moved_from_init(model) -> bool:
    """Whether ``model``'s weights differ from the trainer's seeded initialisation (seed 0) of the
    same config: it was trained, or loaded from a trained file."""
    from pdfactor_train.model import PDFactor

    init = PDFactor(model.cfg)
    init.reset_parameters(generator=torch.Generator().manual_seed(0))
    w, w0 = model.state_dict()["lang_proj.weight"], init.state_dict()["lang_proj.weight"]
    return bool(torch.isfinite(w).all()) and not torch.allclose(w, w0)


def _required() -> bool:
    return bool(os.environ.get("PDFACTOR_REQUIRE_BINARY"))


def _unavailable(msg: str):
    if _required():
        pytest.fail(msg + " (PDFACTOR_REQUIRE_BINARY is set)")
    pytest.skip(msg)


@pytest.fixture(scope="session")
def example_bin() -> Path:
    """``target/release/examples/pdfactor_forward``, (re)built by cargo when cargo is there
    (a no-op when up to date; `cargo test --release` also builds it)."""
    path = REPO / "target" / "release" / "examples" / EXAMPLE
    cargo = shutil.which("cargo")
    if cargo:
        r = subprocess.run([cargo, "build", "--release", "--quiet", "--example", EXAMPLE], cwd=REPO,
                           capture_output=True, text=True)
        if r.returncode != 0:
            pytest.fail(f"cargo build --example {EXAMPLE} failed:\n{r.stderr[-4000:]}")
    if not path.exists():
        _unavailable(f"{path} not built and no cargo to build it")
    return path


@pytest.fixture(scope="session")
def forward_cmd(example_bin: Path) -> list[str]:
    """The command that takes ``forward --weights W --inputs I --out O``: $PDFACTOR_FORWARD_BIN,
    else the release ``pdfactor`` binary once it has the subcommand, else the example."""
    env = os.environ.get("PDFACTOR_FORWARD_BIN")
    if env:
        return [env]
    main = REPO / "target" / "release" / "pdfactor"
    if main.exists():
        r = subprocess.run([str(main), "forward", "--help"], capture_output=True, text=True)
        if r.returncode == 0 and "--weights" in r.stdout:
            return [str(main)]
    return [str(example_bin)]


PY = sys.executable


@pytest.fixture(scope="session")
def dataset(tmp_path_factory) -> Path:
    """Two recorded sim demonstrations each of pick_place_bowl and press_button, extracted by the
    release `pdfactor extract` (4 samples per shard, so that several shards are read)."""
    binary = REPO / "target" / "release" / "pdfactor"
    if not binary.exists():
        _unavailable(f"{binary} not built")
    root = tmp_path_factory.mktemp("ds")
    for task in ("pick_place_bowl", "press_button"):
        subprocess.run([PY, str(REPO / "scripts" / "record_demos.py"), "--task", task, "--episodes", "2",
                        "--seed", "7", "--out", str(root / "bags")], check=True, capture_output=True)
    r = subprocess.run([str(binary), "extract", "--bags", str(root / "bags"), "--params",
                        str(REPO / "config" / "sim.yaml"), "--out", str(root / "ds"), "--samples-per-shard", "4"],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    return root / "ds"
