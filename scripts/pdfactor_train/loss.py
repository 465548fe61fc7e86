"""Training objective (paper §3.4, eq. 10–14):

``L = λ1·L_pose + λ2·BCE_open + λ3·BCE_collision``

- ``L_pose``: DDPM ε-prediction MSE. Per keyframe, ``K`` timesteps ``t ~ U{0..T-1}`` and noises
  ``ε ~ N(0, I)``; ``a_t = √ᾱ_t a_0 + √(1−ᾱ_t) ε``; the latent is read from the field at each
  ``a_t``'s translation; all ``K`` share the keyframe's single encoder pass. Mean over keyframes,
  noise levels and the 9 action numbers, the 3 translation numbers weighted ``translation``
  relative to the 6 rotation numbers (1: the plain MSE; 3D Diffuser Actor weighs position over
  rotation too, 30·L1 against 10·L1).
- The heads read the latent at the target translation ``a_0[:3]`` (the node reads them at the
  chosen sample's translation), binary cross-entropy on logits.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import torch
import torch.nn.functional as F
from torch import Tensor

from .config import ACTION_DIM
from .model import CloudBatch, PDFactor
from .schedule import alphas_cumprod


@dataclass
class LossWeights:
    """λ1, λ2, λ3, and the weight of the translation numbers inside ``L_pose``."""

    pose: float = 1.0
    open: float = 1.0
    collision: float = 1.0
    #: Per-number weight of the 3 translation numbers relative to the 6 rotation numbers in the
    #: ε-MSE, normalised so that ``L_pose`` stays a weighted mean (1 = plain MSE).
    translation: float = 1.0


def pose_mse(eps: Tensor, noise: Tensor, translation: float = 1.0) -> Tensor:
    """ε-MSE over ``[..., 9]``, translation numbers weighted ``translation`` (weighted mean)."""
    if not translation > 0.0:
        raise ValueError(f"translation weight must be > 0, got {translation}")
    sq = (eps - noise).square()
    if translation == 1.0:
        return sq.mean()
    w = torch.ones(ACTION_DIM, dtype=sq.dtype, device=sq.device)
    w[:3] = translation
    return (sq * w).sum(-1).mean() / w.sum()


@dataclass
class Targets:
    """Next-keyframe targets of a batch: ``action [B, 9]`` (normalised translation + 6D
    rotation), ``open [B]`` and ``collision [B]`` in {0, 1}."""

    action: Tensor
    open: Tensor
    collision: Tensor


@dataclass
class LossOutput:
    total: Tensor
    pose: Tensor
    open: Tensor
    collision: Tensor
    #: ``[B, K]`` timesteps and ``[B, K, 9]`` noises used (for tests and diagnostics).
    timesteps: Tensor
    noise: Tensor


def q_sample(a0: Tensor, t: Tensor, noise: Tensor, ab: Tensor) -> Tensor:
    """``a_t = √ᾱ_t a_0 + √(1−ᾱ_t) ε`` for ``a0 [B, 9]``, ``t [B, K]``, ``noise [B, K, 9]``,
    ``ab = ᾱ`` (float64, ``[T]``)."""
    abt = ab.to(a0.device)[t]
    s1 = abt.sqrt().to(a0.dtype)[..., None]
    s2 = (1.0 - abt).sqrt().to(a0.dtype)[..., None]
    return s1 * a0[:, None, :] + s2 * noise


def field_loss(model: PDFactor, field: list[Tensor], targets: Targets, k: int,
               weights: LossWeights = LossWeights(), generator: Optional[torch.Generator] = None,
               ab: Optional[Tensor] = None) -> LossOutput:
    """The loss given the encoder's field for the batch (one encoder pass, ``k`` noise levels)."""
    a0 = targets.action
    b = a0.shape[0]
    if a0.shape != (b, ACTION_DIM):
        raise ValueError(f"target actions must be [B, {ACTION_DIM}], got {tuple(a0.shape)}")
    if ab is None:
        ab = alphas_cumprod(model.cfg.diffusion)
    dev = a0.device
    t = torch.randint(0, ab.shape[0], (b, k), generator=generator, device=dev)
    noise = torch.randn(b, k, ACTION_DIM, generator=generator, device=dev, dtype=a0.dtype)
    a_t = q_sample(a0, t, noise, ab)
    eps = model.denoise(field, a_t, t)
    pose = pose_mse(eps, noise, weights.translation)
    z0 = model.sample_field(field, a0[:, None, :3])[:, 0]
    open_logit, coll_logit = model.heads(z0)
    l_open = F.binary_cross_entropy_with_logits(open_logit, targets.open.to(open_logit.dtype))
    l_coll = F.binary_cross_entropy_with_logits(coll_logit, targets.collision.to(coll_logit.dtype))
    total = weights.pose * pose + weights.open * l_open + weights.collision * l_coll
    return LossOutput(total=total, pose=pose, open=l_open, collision=l_coll, timesteps=t, noise=noise)


def batch_loss(model: PDFactor, cloud: CloudBatch, lang: Tensor, proprio: Tensor, targets: Targets, k: int,
               lang_len: Optional[Tensor] = None, weights: LossWeights = LossWeights(),
               generator: Optional[torch.Generator] = None, ab: Optional[Tensor] = None) -> LossOutput:
    """Encoder once per batch, then :func:`field_loss`."""
    enc = model.encode(cloud, lang, proprio, lang_len=lang_len)
    return field_loss(model, enc.field, targets, k, weights, generator, ab)
