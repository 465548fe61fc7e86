"""Few-step DDIM sampling and mode selection in PyTorch, the twin of src/core/diffusion/sampler.rs and
src/core/diffusion/select.rs, used for validation during training (the node samples in Rust).

Timesteps ``round(linspace(T−1, 0, S))``; per step ``x̂0 = (x − √(1−ᾱ)ε̂)/√ᾱ`` clipped to ±clip,
ε re-derived from the clipped x̂0, ``x ← √ᾱ' x̂0 + √(1−ᾱ') ε`` (η = 0); the latent is re-read at
each candidate's current translation every step. Candidates are ranked by the fraction of
candidates within ``radius`` of them (metres), as the node does.
"""

from __future__ import annotations

from typing import Optional

import numpy as np
import torch
from torch import Tensor

from .model import PDFactor
from .schedule import alphas_cumprod


def linspace_timesteps(train_steps: int, steps: int) -> list[int]:
    if steps == 1:
        return [train_steps - 1]
    return [int(round(v)) for v in np.linspace(train_steps - 1, 0, steps)]


@torch.no_grad()
def ddim_sample(model: PDFactor, field: list[Tensor], n: int, steps: int = 10, clip: Optional[float] = 1.0,
                generator: Optional[torch.Generator] = None) -> Tensor:
    """``n`` candidates per observation of the batch: ``[B, n, 9]`` (normalised action space)."""
    ab = alphas_cumprod(model.cfg.diffusion).to(torch.float64)
    b = field[0].shape[0]
    dev, dtype = field[0].device, field[0].dtype
    x = torch.randn(b, n, 9, generator=generator, device="cpu", dtype=torch.float32).to(device=dev, dtype=dtype)
    ts = linspace_timesteps(ab.shape[0], steps)
    for i, t in enumerate(ts):
        a = float(ab[t])
        a_next = float(ab[ts[i + 1]]) if i + 1 < len(ts) else 1.0
        tt = torch.full((b, n), t, dtype=torch.long, device=dev)
        eps = model.denoise(field, x, tt)
        x0 = (x - (1.0 - a) ** 0.5 * eps) / a ** 0.5
        if clip is not None:
            x0 = x0.clamp(-clip, clip)
            eps = (x - a ** 0.5 * x0) / (1.0 - a) ** 0.5
        x = a_next ** 0.5 * x0 + (1.0 - a_next) ** 0.5 * eps
    return x


def density(points: Tensor, radius: float) -> Tensor:
    """``[B, n, 3]`` → ``[B, n]`` fraction of candidates (itself included) within ``radius``."""
    d = torch.cdist(points, points)
    return (d <= radius).to(points.dtype).mean(dim=-1)


def rot6d_to_matrix(v: Tensor) -> Tensor:
    """``[..., 6]`` (first two columns) → ``[..., 3, 3]`` by Gram–Schmidt."""
    a, b = v[..., :3], v[..., 3:]
    c0 = torch.nn.functional.normalize(a, dim=-1)
    b = b - (c0 * b).sum(-1, keepdim=True) * c0
    c1 = torch.nn.functional.normalize(b, dim=-1)
    c2 = torch.cross(c0, c1, dim=-1)
    return torch.stack([c0, c1, c2], dim=-1)


def rotation_error_deg(r_pred: Tensor, r_true: Tensor) -> Tensor:
    """Geodesic angle between rotation matrices, degrees."""
    rel = r_pred.transpose(-1, -2) @ r_true
    cos = ((rel.diagonal(dim1=-2, dim2=-1).sum(-1) - 1.0) * 0.5).clamp(-1.0, 1.0)
    return torch.rad2deg(torch.arccos(cos))
