"""PDFactor in PyTorch: the training twin of the Rust network (src/core/model/network.rs).

Every module name below is the tensor-name contract of src/core/model/weights.rs (``state_dict()``
keys are exactly the Rust names, weights ``[out, in]`` / ``[out, in, kh, kw]``), and the forward
pass is the one documented step by step in the module docs of src/core/model/network.rs:

1. points ``[rgb/127.5 − 1, xyz_norm]`` → features ``[P, C]``: two 3×3 convs (padding 1, GELU
   between) on the organized 6-channel image (pixels without a point are 0; read at the kept
   pixels), or the per-point MLP for unorganized clouds;
2. scatter-max onto planes HW ``[H, W]``, DH ``[D, H]``, WD ``[W, D]`` (cell
   ``⌊(v+1)/2·R⌋`` clamped, empty cells 0);
3. ``patch_embed`` (shared Conv2d, stride p) per plane, row-major, ``+ plane_embed[k]``;
4. the first ``max_lang_tokens`` language tokens through ``lang_proj`` (a batch pads and masks
   padded keys; Rust runs one observation without padding: same numbers);
5. ``c = proprio_embed(proprio)``, ``s = SiLU(c)``;
6. DiT blocks with adaLN on ``s``, attention with 3D RoPE (rotate-half per axis chunk);
7. final adaLN + ``field_proj`` on the plane tokens → ``u×u`` cells per token → 3 field planes;
8. latent = sum of bilinear samples (``grid_sample``, border, ``align_corners=False``);
9. denoiser (MAR's SimpleMLPAdaLN) predicts ε from ``(a_t, t, z(a_t[:3]))``;
10. heads ``fc2(GELU(fc1(z)))`` → gripper-open and collision logits.

Tensors are batched: a batch of ``B`` observations holds its points flat (``[P, ·]`` with a
sample index per point), language tokens padded to ``[B, L, lang_dim]`` with lengths.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Optional

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from .config import ACTION_DIM, POINT_IN_DIM, PROPRIO_DIM, ModelConfig

# Camera images stacked in an organized canvas: ``(row0, height, width)`` each.
Tiles = tuple[tuple[int, int, int], ...]

PLANE_NAMES = ("hw", "dh", "wd")


# ---------------------------------------------------------------------------------------------
# Small pieces


def modulate(x: Tensor, shift: Tensor, scale: Tensor) -> Tensor:
    """adaLN: ``x·(1 + scale) + shift``."""
    return x * (1.0 + scale) + shift


def layer_norm(x: Tensor, eps: float) -> Tensor:
    """Layer norm without affine parameters (biased variance, as Rust)."""
    return F.layer_norm(x, (x.shape[-1],), eps=eps)


def cell_index(v: Tensor, res: int) -> Tensor:
    """``⌊(v+1)/2 · res⌋`` clamped to ``0..res`` (NaN → 0), as ``featurize::cell_index``."""
    i = torch.floor((v + 1.0) * 0.5 * res)
    i = torch.nan_to_num(i, nan=0.0).clamp(0, res - 1)
    return i.long()


def token_positions(cfg: ModelConfig, n_lang: int) -> Tensor:
    """Per-token ``(h, w, d)`` RoPE positions: HW (i, j, 0), DH (j, 0, i), WD (0, i, j), then
    language token n at ``M + n`` on all axes (``M = max(H', W', D')``). float64 ``[L, 3]``."""
    th, tw, td = cfg.token_res
    pos = []
    pos += [(i, j, 0) for i in range(th) for j in range(tw)]
    pos += [(j, 0, i) for i in range(td) for j in range(th)]
    pos += [(0, i, j) for i in range(tw) for j in range(td)]
    m = max(th, tw, td)
    pos += [(m + n, m + n, m + n) for n in range(n_lang)]
    return torch.tensor(pos, dtype=torch.float64).reshape(-1, 3)


def rope_tables(positions: Tensor, axis_dims: int, theta: float) -> tuple[Tensor, Tensor]:
    """cos, sin ``[L, 3, r/2]`` (float64): angle ``pos_axis · θ^(−2k/r)``."""
    half = axis_dims // 2
    k = torch.arange(half, dtype=torch.float64)
    freq = torch.tensor(float(theta), dtype=torch.float64) ** (-2.0 * k / axis_dims)
    ang = positions.to(torch.float64)[:, :, None] * freq
    return torch.cos(ang), torch.sin(ang)


def apply_rope(x: Tensor, cos: Tensor, sin: Tensor, axis_dims: int) -> Tensor:
    """Rotates ``x [B, L, heads, hd]``: per axis chunk of ``r`` dims, pairs ``(k, k + r/2)``."""
    r, half = axis_dims, axis_dims // 2
    parts = []
    for a in range(3):
        chunk = x[..., a * r:(a + 1) * r]
        lo, hi = chunk[..., :half], chunk[..., half:]
        c = cos[None, :, None, a, :]
        s = sin[None, :, None, a, :]
        parts += [lo * c - hi * s, hi * c + lo * s]
    parts.append(x[..., 3 * r:])
    return torch.cat(parts, dim=-1)


def timestep_features(t: Tensor, dim: int, dtype: torch.dtype) -> Tensor:
    """``[cos(t·f_i), sin(t·f_i)]``, ``f_i = 10000^(−i/half)``, computed in float64 as Rust."""
    half = dim // 2
    i = torch.arange(half, dtype=torch.float64, device=t.device)
    f = torch.exp(-math.log(10000.0) * i / half)
    a = t.to(torch.float32).to(torch.float64)[..., None] * f
    return torch.cat([torch.cos(a), torch.sin(a)], dim=-1).to(dtype)


class MLP2(nn.Module):
    """``fc2(act(fc1(x)))``."""

    def __init__(self, d_in: int, d_hidden: int, d_out: int, act: str):
        super().__init__()
        self.fc1 = nn.Linear(d_in, d_hidden)
        self.fc2 = nn.Linear(d_hidden, d_out)
        self.act = {"gelu": nn.GELU(), "silu": nn.SiLU()}[act]

    def forward(self, x: Tensor) -> Tensor:
        return self.fc2(self.act(self.fc1(x)))


# ---------------------------------------------------------------------------------------------
# Featurizer


class Featurizer(nn.Module):
    def __init__(self, c: int):
        super().__init__()
        self.conv1 = nn.Conv2d(POINT_IN_DIM, c, 3, padding=1)
        self.conv2 = nn.Conv2d(c, c, 3, padding=1)
        self.point_mlp = MLP2(POINT_IN_DIM, c, c, "gelu")

    @staticmethod
    def point_inputs(xyz: Tensor, rgb: Tensor, dtype: torch.dtype) -> Tensor:
        return torch.cat([rgb.to(dtype) / 127.5 - 1.0, xyz.to(dtype)], dim=-1)

    def forward(self, inputs: Tensor, batch: Tensor, batch_size: int,
                grid_hw: Optional[tuple[int, int]] = None, pixel: Optional[Tensor] = None,
                tiles: Optional[Tiles] = None) -> Tensor:
        """``inputs [P, 6]`` → ``[P, C]``. Organized when ``grid_hw`` is given with height > 1
        (all samples share the canvas); ``pixel[P]`` = ``row * width + col`` in the canvas.
        ``tiles``: the cameras' images ``(row0, height, width)`` stacked in the canvas (default:
        one image), each convolved as its own image (zero padding at its edges)."""
        if grid_hw is None or grid_hw[0] <= 1:
            return self.point_mlp(inputs)
        h, w = grid_hw
        if pixel is None:
            raise ValueError("an organized cloud needs pixel indices")
        tiles = tiles or ((0, h, w),)
        row, col = pixel // w, pixel % w
        out = inputs.new_zeros(inputs.shape[0], self.conv2.out_channels)
        for row0, th, tw in tiles:
            sel = torch.nonzero((row >= row0) & (row < row0 + th), as_tuple=True)[0]
            if sel.numel() == 0:
                continue
            if bool((col[sel] >= tw).any()):
                raise ValueError(f"a pixel lies right of its {th}x{tw} tile")
            flat = batch[sel] * (th * tw) + (row[sel] - row0) * tw + col[sel]
            img = inputs.new_zeros(batch_size * th * tw, POINT_IN_DIM)
            img = img.index_put((flat,), inputs[sel])
            img = img.view(batch_size, th, tw, POINT_IN_DIM).permute(0, 3, 1, 2)
            y = self.conv2(F.gelu(self.conv1(img)))  # [B, C, th, tw]
            y = y.permute(0, 2, 3, 1).reshape(batch_size * th * tw, -1)
            out = out.index_copy(0, sel, y[flat])
        return out

def scatter_max_planes(xyz: Tensor, feats: Tensor, batch: Tensor, batch_size: int,
                       plane_res: list[int]) -> list[Tensor]:
    """Max-pools ``feats [P, C]`` into planes HW ``[B, C, H, W]``, DH ``[B, C, D, H]``,
    WD ``[B, C, W, D]``; empty cells 0. Differentiable (``scatter_reduce(amax)``)."""
    rh, rw, rd = plane_res
    hi, wi, di = cell_index(xyz[:, 0], rh), cell_index(xyz[:, 1], rw), cell_index(xyz[:, 2], rd)
    c = feats.shape[1]
    specs = [((rh, rw), hi * rw + wi), ((rd, rh), di * rh + hi), ((rw, rd), wi * rd + di)]
    planes = []
    for (rows, cols), cell in specs:
        n = batch_size * rows * cols
        idx = batch * (rows * cols) + cell
        init = feats.new_full((n, c), float("-inf"))
        pooled = init.scatter_reduce(0, idx[:, None].expand(-1, c), feats, reduce="amax", include_self=True)
        occupied = torch.zeros(n, dtype=torch.bool, device=feats.device)
        occupied[idx] = True
        pooled = torch.where(occupied[:, None], pooled, torch.zeros((), dtype=feats.dtype, device=feats.device))
        planes.append(pooled.view(batch_size, rows, cols, c).permute(0, 3, 1, 2))
    return planes


# ---------------------------------------------------------------------------------------------
# Transformer


class Attention(nn.Module):
    def __init__(self, width: int, heads: int):
        super().__init__()
        self.heads = heads
        self.qkv = nn.Linear(width, 3 * width)
        self.proj = nn.Linear(width, width)

    def forward(self, x: Tensor, cos: Tensor, sin: Tensor, axis_dims: int, key_mask: Optional[Tensor]) -> Tensor:
        b, n, w = x.shape
        hd = w // self.heads
        q, k, v = self.qkv(x).view(b, n, 3, self.heads, hd).unbind(2)
        q = apply_rope(q, cos, sin, axis_dims)
        k = apply_rope(k, cos, sin, axis_dims)
        mask = None if key_mask is None else key_mask[:, None, None, :]
        q, k, v = q.transpose(1, 2), k.transpose(1, 2), v.transpose(1, 2)
        if x.device.type == "cpu":
            o = explicit_attention(q, k, v, mask)
        else:
            o = F.scaled_dot_product_attention(q, k, v, attn_mask=mask)
        return self.proj(o.transpose(1, 2).reshape(b, n, w))


def explicit_attention(q: Tensor, k: Tensor, v: Tensor, key_mask: Optional[Tensor]) -> Tensor:
    """``softmax(q kᵀ / √d) v`` with masked keys at −∞: the numbers of SDPA. On the CPU, at the
    presets' few hundred tokens, PyTorch's fused flash kernel is the slower one (its backward
    was ~16% of a micro training step); this path made the step ~10% faster (batch 8, bf16,
    2 threads: 0.20 → 0.18 s, medians measured side by side)."""
    s = (q @ k.transpose(-1, -2)) * (1.0 / math.sqrt(q.shape[-1]))
    if key_mask is not None:
        s = s.masked_fill(~key_mask, float("-inf"))
    return torch.softmax(s, dim=-1) @ v


class Block(nn.Module):
    """Pre-norm transformer block with adaLN (DiT): shift, scale, gate for attention and MLP."""

    def __init__(self, cfg: ModelConfig):
        super().__init__()
        w = cfg.width
        self.eps = cfg.ln_eps
        self.adaln = nn.Linear(w, 6 * w)
        self.attn = Attention(w, cfg.heads)
        self.mlp = MLP2(w, cfg.mlp_ratio * w, w, "gelu")

    def forward(self, x: Tensor, s: Tensor, cos: Tensor, sin: Tensor, axis_dims: int,
                key_mask: Optional[Tensor]) -> Tensor:
        sh1, sc1, g1, sh2, sc2, g2 = self.adaln(s)[:, None, :].chunk(6, dim=-1)
        x = x + g1 * self.attn(modulate(layer_norm(x, self.eps), sh1, sc1), cos, sin, axis_dims, key_mask)
        x = x + g2 * self.mlp(modulate(layer_norm(x, self.eps), sh2, sc2))
        return x


# ---------------------------------------------------------------------------------------------
# Denoiser


class DenoiserBlock(nn.Module):
    def __init__(self, dw: int):
        super().__init__()
        self.adaln = nn.Linear(dw, 3 * dw)
        self.fc1 = nn.Linear(dw, dw)
        self.fc2 = nn.Linear(dw, dw)

    def forward(self, h: Tensor, s: Tensor, eps: float) -> Tensor:
        sh, sc, g = self.adaln(s).chunk(3, dim=-1)
        return h + g * self.fc2(F.silu(self.fc1(modulate(layer_norm(h, eps), sh, sc))))


class Denoiser(nn.Module):
    """ε̂(a_t, t, z): ``y = time_embed(t) + cond_proj(z)``; residual adaLN blocks on SiLU(y)."""

    def __init__(self, cfg: ModelConfig):
        super().__init__()
        dw = cfg.denoiser_width
        self.freq_dim = cfg.time_freq_dim
        self.eps = cfg.ln_eps
        self.time_embed = MLP2(cfg.time_freq_dim, dw, dw, "silu")
        self.cond_proj = nn.Linear(cfg.field_dim, dw)
        self.input_proj = nn.Linear(ACTION_DIM, dw)
        self.blocks = nn.ModuleList(DenoiserBlock(dw) for _ in range(cfg.denoiser_blocks))
        self.final_adaln = nn.Linear(dw, 2 * dw)
        self.out = nn.Linear(dw, ACTION_DIM)

    def forward(self, a_t: Tensor, t: Tensor, z: Tensor) -> Tensor:
        """``a_t [..., 9]``, integer timesteps ``t [...]``, latents ``z [..., f]`` → ε ``[..., 9]``."""
        y = self.time_embed(timestep_features(t, self.freq_dim, z.dtype)) + self.cond_proj(z)
        s = F.silu(y)
        h = self.input_proj(a_t)
        for b in self.blocks:
            h = b(h, s, self.eps)
        sh, sc = self.final_adaln(s).chunk(2, dim=-1)
        return self.out(modulate(layer_norm(h, self.eps), sh, sc))


# ---------------------------------------------------------------------------------------------
# The network


@dataclass
class CloudBatch:
    """Points of ``batch_size`` observations, flat. ``xyz`` normalised to [-1, 1] by the scene
    bounds, ``rgb`` 0..255 (uint8 or float), ``batch[P]`` the observation of each point. An
    organized batch (one canvas for all) gives ``grid_hw``, ``pixel[P]`` and, for several
    cameras, their image ``tiles``."""

    xyz: Tensor
    rgb: Tensor
    batch: Tensor
    batch_size: int
    grid_hw: Optional[tuple[int, int]] = None
    pixel: Optional[Tensor] = None
    tiles: Optional[Tiles] = None

    @classmethod
    def single(cls, xyz: Tensor, rgb: Tensor, grid_hw=None, pixel=None, tiles=None) -> "CloudBatch":
        return cls(xyz, rgb, torch.zeros(xyz.shape[0], dtype=torch.long, device=xyz.device), 1, grid_hw, pixel,
                   tiles)


@dataclass
class Encoded:
    """Encoder output and intermediates. ``field``: planes HW ``[B, f, H'u, W'u]``, DH, WD."""

    field: list[Tensor]
    point_feats: Tensor
    planes: list[Tensor]
    cond: Tensor
    tokens: Tensor


class PDFactor(nn.Module):
    def __init__(self, cfg: ModelConfig):
        super().__init__()
        cfg.validate()
        self.cfg = cfg
        w, c, p = cfg.width, cfg.point_dim, cfg.patch
        u, f = cfg.field_upsample, cfg.field_dim
        self.featurizer = Featurizer(c)
        self.patch_embed = nn.Conv2d(c, w, p, stride=p)
        self.plane_embed = nn.Parameter(torch.zeros(3, w))
        self.lang_proj = nn.Linear(cfg.lang_dim, w)
        self.proprio_embed = MLP2(PROPRIO_DIM, w, w, "silu")
        self.blocks = nn.ModuleList(Block(cfg) for _ in range(cfg.depth))
        self.final_adaln = nn.Linear(w, 2 * w)
        self.field_proj = nn.Linear(w, u * u * f)
        self.denoiser = Denoiser(cfg)
        self.open_head = MLP2(f, f, 1, "gelu")
        self.collision_head = MLP2(f, f, 1, "gelu")
        self._rope_cache: dict = {}
        self.reset_parameters()

    # ---- initialisation (Rust Params::random with dense = false) -----------------------------
    def zero_init_names(self) -> list[str]:
        """Tensors that start at zero in training (adaLN modulations and the ε output)."""
        names = []
        for i in range(self.cfg.depth):
            names += [f"blocks.{i}.adaln.weight", f"blocks.{i}.adaln.bias"]
        names += ["final_adaln.weight", "final_adaln.bias"]
        for j in range(self.cfg.denoiser_blocks):
            names += [f"denoiser.blocks.{j}.adaln.weight", f"denoiser.blocks.{j}.adaln.bias"]
        names += ["denoiser.final_adaln.weight", "denoiser.final_adaln.bias",
                  "denoiser.out.weight", "denoiser.out.bias"]
        return names

    @torch.no_grad()
    def reset_parameters(self, generator: Optional[torch.Generator] = None) -> None:
        """Xavier-uniform weights, zero biases, ``plane_embed ~ N(0, 0.02)``, adaLN modulations
        and the ε output zero (every block starts as the identity, ε̂ = 0)."""
        zero = set(self.zero_init_names())
        for name, prm in self.named_parameters():
            if name in zero or name.endswith(".bias"):
                prm.zero_()
            elif name == "plane_embed":
                prm.normal_(0.0, 0.02, generator=generator)
            else:
                fan_out, fan_in = prm.shape[0], prm[0].numel()
                rf = prm[0, 0].numel() if prm.dim() > 2 else 1
                fan_out *= rf
                a = math.sqrt(6.0 / (fan_in + fan_out))
                prm.uniform_(-a, a, generator=generator)

    # ---- encoder ------------------------------------------------------------------------------
    def _rope(self, n_tokens: int, n_lang: int, device, dtype) -> tuple[Tensor, Tensor]:
        key = (n_lang, str(device), dtype)
        if key not in self._rope_cache:
            pos = token_positions(self.cfg, n_lang)
            cos, sin = rope_tables(pos, self.cfg.rope_axis_dims, self.cfg.rope_theta)
            self._rope_cache[key] = (cos.to(device=device, dtype=dtype), sin.to(device=device, dtype=dtype))
        cos, sin = self._rope_cache[key]
        assert cos.shape[0] == n_tokens
        return cos, sin

    def encode(self, cloud: CloudBatch, lang: Tensor, proprio: Tensor, lang_len: Optional[Tensor] = None) -> Encoded:
        """Steps 1–7. ``lang [B, L_in, lang_dim]`` (real tokens first; ``lang_len[B]`` of them,
        all when None), ``proprio [B, 10]``."""
        cfg = self.cfg
        dtype = self.plane_embed.dtype
        b = cloud.batch_size
        inputs = Featurizer.point_inputs(cloud.xyz, cloud.rgb, dtype)
        feats = self.featurizer(inputs, cloud.batch, b, cloud.grid_hw, cloud.pixel, cloud.tiles)
        planes = scatter_max_planes(cloud.xyz.to(dtype), feats, cloud.batch, b, cfg.plane_res)
        toks = []
        for k, plane in enumerate(planes):
            t = self.patch_embed(plane).flatten(2).transpose(1, 2)  # [B, r'·c', w]
            toks.append(t + self.plane_embed[k])
        nl = min(lang.shape[1], cfg.max_lang_tokens)
        lang = lang[:, :nl].to(dtype)
        toks.append(self.lang_proj(lang))
        x = torch.cat(toks, dim=1)
        nv = cfg.num_plane_tokens
        key_mask = None
        if lang_len is not None:
            lang_len = lang_len.to(x.device).clamp(max=nl)
            if bool((lang_len < nl).any()):
                lang_ok = torch.arange(nl, device=x.device)[None, :] < lang_len[:, None]
                key_mask = torch.cat([torch.ones(b, nv, dtype=torch.bool, device=x.device), lang_ok], dim=1)
        cond = self.proprio_embed(proprio.to(dtype))
        s = F.silu(cond)
        cos, sin = self._rope(x.shape[1], nl, x.device, dtype)
        for blk in self.blocks:
            x = blk(x, s, cos, sin, cfg.rope_axis_dims, key_mask)
        sh, sc = self.final_adaln(s)[:, None, :].chunk(2, dim=-1)
        cells = self.field_proj(modulate(layer_norm(x[:, :nv], cfg.ln_eps), sh, sc))  # [B, Nv, u·u·f]
        u, f = cfg.field_upsample, cfg.field_dim
        field, start = [], 0
        for tr, tc in cfg.plane_token_grids:
            t = cells[:, start:start + tr * tc].reshape(b, tr, tc, u, u, f)
            field.append(t.permute(0, 5, 1, 3, 2, 4).reshape(b, f, tr * u, tc * u))
            start += tr * tc
        return Encoded(field=field, point_feats=feats, planes=planes, cond=cond, tokens=x)

    # ---- field, denoiser, heads ----------------------------------------------------------------
    @staticmethod
    def sample_field(field: list[Tensor], points: Tensor) -> Tensor:
        """Latents at normalised ``points [B, M, 3]`` → ``[B, M, f]``: HW at (row x, col y) +
        DH at (z, x) + WD at (y, z); ``grid_sample``'s grid is (col, row)."""
        x, y, z = points.unbind(-1)

        def s(plane: Tensor, row: Tensor, col: Tensor) -> Tensor:
            # At least fp32 even under bf16 autocast: a bf16 coordinate is ~4 mm coarse in the scene.
            dt = torch.promote_types(plane.dtype, torch.float32)
            grid = torch.stack([col, row], dim=-1)[:, None].to(dt)  # [B, 1, M, 2]
            out = F.grid_sample(plane.to(dt), grid, mode="bilinear", padding_mode="border", align_corners=False)
            return out[:, :, 0].transpose(1, 2)

        return s(field[0], x, y) + s(field[1], z, x) + s(field[2], y, z)

    def denoise(self, field: list[Tensor], a_t: Tensor, t: Tensor) -> Tensor:
        """ε̂ for noisy actions ``a_t [B, M, 9]`` at timesteps ``t [B, M]``; the latent is read at
        each row's translation."""
        z = self.sample_field(field, a_t[..., :3])
        return self.denoiser(a_t, t, z)

    def heads(self, z: Tensor) -> tuple[Tensor, Tensor]:
        """Gripper-open and collision logits ``[...]`` from latents ``[..., f]``."""
        return self.open_head(z).squeeze(-1), self.collision_head(z).squeeze(-1)


def tensor_specs(cfg: ModelConfig) -> list[tuple[str, list[int]]]:
    """Names and shapes in the Rust file order (``Params::visit``)."""
    c, w, p = cfg.point_dim, cfg.width, cfg.patch
    f, dw, u = cfg.field_dim, cfg.denoiser_width, cfg.field_upsample
    out: list[tuple[str, list[int]]] = []

    def lin(name: str, o: int, i: int) -> None:
        out.extend([(f"{name}.weight", [o, i]), (f"{name}.bias", [o])])

    def conv(name: str, o: int, i: int, k: int) -> None:
        out.extend([(f"{name}.weight", [o, i, k, k]), (f"{name}.bias", [o])])

    conv("featurizer.conv1", c, POINT_IN_DIM, 3)
    conv("featurizer.conv2", c, c, 3)
    lin("featurizer.point_mlp.fc1", c, POINT_IN_DIM)
    lin("featurizer.point_mlp.fc2", c, c)
    conv("patch_embed", w, c, p)
    out.append(("plane_embed", [3, w]))
    lin("lang_proj", w, cfg.lang_dim)
    lin("proprio_embed.fc1", w, PROPRIO_DIM)
    lin("proprio_embed.fc2", w, w)
    for i in range(cfg.depth):
        lin(f"blocks.{i}.adaln", 6 * w, w)
        lin(f"blocks.{i}.attn.qkv", 3 * w, w)
        lin(f"blocks.{i}.attn.proj", w, w)
        lin(f"blocks.{i}.mlp.fc1", cfg.mlp_ratio * w, w)
        lin(f"blocks.{i}.mlp.fc2", w, cfg.mlp_ratio * w)
    lin("final_adaln", 2 * w, w)
    lin("field_proj", u * u * f, w)
    lin("denoiser.time_embed.fc1", dw, cfg.time_freq_dim)
    lin("denoiser.time_embed.fc2", dw, dw)
    lin("denoiser.cond_proj", dw, f)
    lin("denoiser.input_proj", dw, ACTION_DIM)
    for j in range(cfg.denoiser_blocks):
        lin(f"denoiser.blocks.{j}.adaln", 3 * dw, dw)
        lin(f"denoiser.blocks.{j}.fc1", dw, dw)
        lin(f"denoiser.blocks.{j}.fc2", dw, dw)
    lin("denoiser.final_adaln", 2 * dw, dw)
    lin("denoiser.out", ACTION_DIM, dw)
    lin("open_head.fc1", f, f)
    lin("open_head.fc2", 1, f)
    lin("collision_head.fc1", f, f)
    lin("collision_head.fc2", 1, f)
    return out
