"""DDPM noise schedules, as Rust's ``diffusion::NoiseSchedule`` (diffusers' indexing).

Training timesteps ``t = 0 .. T-1``; ``ᾱ_t = Π_{s ≤ t}(1 − β_s)``;
``x_t = √ᾱ_t x_0 + √(1 − ᾱ_t) ε``. Computed in float64, like the Rust side.
"""

from __future__ import annotations

import math

import torch

from .config import DiffusionConfig


def cosine_alpha_bar(s: float) -> float:
    c = math.cos((s + 0.008) / 1.008 * math.pi / 2)
    return c * c


def betas(cfg: DiffusionConfig) -> torch.Tensor:
    t = cfg.train_steps
    if t < 1:
        raise ValueError("train_steps must be at least 1")
    if cfg.schedule in ("linear", "scaled_linear"):
        b0, b1 = cfg.beta_start, cfg.beta_end
        if not (math.isfinite(b0) and math.isfinite(b1) and b0 > 0.0 and b1 < 1.0 and b0 <= b1):
            raise ValueError(f"need 0 < beta_start <= beta_end < 1, got {b0} and {b1}")

        def lin(a: float, b: float, i: int) -> float:
            return a if t == 1 else a + (b - a) * i / (t - 1)

        if cfg.schedule == "linear":
            vals = [lin(b0, b1, i) for i in range(t)]
        else:
            vals = [lin(math.sqrt(b0), math.sqrt(b1), i) ** 2 for i in range(t)]
    elif cfg.schedule == "squaredcos_cap_v2":
        vals = [min(1.0 - cosine_alpha_bar((i + 1) / t) / cosine_alpha_bar(i / t), 0.999) for i in range(t)]
    else:
        raise ValueError(f"unknown schedule {cfg.schedule!r}")
    return torch.tensor(vals, dtype=torch.float64)


def alphas_cumprod(cfg: DiffusionConfig) -> torch.Tensor:
    """``ᾱ_t`` for ``t = 0 .. T-1`` (float64), accumulated left to right as the Rust code."""
    out = []
    acc = 1.0
    for b in betas(cfg).tolist():
        acc *= 1.0 - b
        out.append(acc)
    return torch.tensor(out, dtype=torch.float64)
