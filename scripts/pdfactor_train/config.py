"""Model configuration: the Python twin of Rust's ``ModelConfig`` (src/core/model/config.rs).

The JSON written by :meth:`ModelConfig.to_json` is exactly what the Rust side's serde reads
(same field names, ``deny_unknown_fields``), and it is stored in the weights file's metadata
under ``pdfactor_config``. Presets (micro / tiny / small / base) mirror the Rust constructors;
``tests/train/test_parity.py`` checks them against the Rust binary.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from typing import Any

#: Proprioception vector: normalised TCP translation (3) + 6D rotation (6) + gripper opening (1).
PROPRIO_DIM = 10
#: Channels of a point before featurisation: RGB mapped to [-1, 1] + normalised XYZ.
POINT_IN_DIM = 6
#: Action: normalised translation (3) + 6D rotation (6).
ACTION_DIM = 9

SCHEDULES = ("linear", "scaled_linear", "squaredcos_cap_v2")


@dataclass
class DiffusionConfig:
    """Training-time diffusion process (Rust ``diffusion::DiffusionConfig``)."""

    train_steps: int = 100
    schedule: str = "squaredcos_cap_v2"
    beta_start: float = 1e-4
    beta_end: float = 0.02


@dataclass
class ModelConfig:
    """Hyper-parameters of the PDFactor network. Axes: x→H, y→W, z→D; planes HW, DH, WD."""

    name: str
    depth: int
    width: int
    heads: int
    mlp_ratio: int
    plane_res: list[int]
    patch: int
    point_dim: int
    field_upsample: int
    field_dim: int
    denoiser_blocks: int
    denoiser_width: int
    time_freq_dim: int
    max_lang_tokens: int
    lang_dim: int
    rope_theta: float
    ln_eps: float
    diffusion: DiffusionConfig = field(default_factory=DiffusionConfig)

    # ---- presets (same numbers as ModelConfig::preset in Rust) ----------------------------
    @classmethod
    def _preset(cls, name: str, depth: int, width: int, heads: int, plane: int, point_dim: int) -> "ModelConfig":
        return cls(
            name=name,
            depth=depth,
            width=width,
            heads=heads,
            mlp_ratio=4,
            plane_res=[plane, plane, plane],
            patch=4,
            point_dim=point_dim,
            field_upsample=4,
            field_dim=width,
            denoiser_blocks=3,
            denoiser_width=width,
            time_freq_dim=256,
            max_lang_tokens=32,
            lang_dim=384,
            rope_theta=10000.0,
            ln_eps=1e-6,
            diffusion=DiffusionConfig(),
        )

    @classmethod
    def micro(cls) -> "ModelConfig":
        return cls._preset("micro", 4, 128, 4, 32, 32)

    @classmethod
    def tiny(cls) -> "ModelConfig":
        return cls._preset("tiny", 8, 256, 4, 64, 64)

    @classmethod
    def small(cls) -> "ModelConfig":
        return cls._preset("small", 8, 384, 6, 64, 64)

    @classmethod
    def base(cls) -> "ModelConfig":
        return cls._preset("base", 12, 512, 8, 64, 64)

    @classmethod
    def by_name(cls, name: str) -> "ModelConfig":
        presets = {"micro": cls.micro, "tiny": cls.tiny, "small": cls.small, "base": cls.base}
        if name not in presets:
            raise ValueError(f"unknown preset {name!r} (known: {', '.join(presets)})")
        return presets[name]()

    # ---- JSON --------------------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), separators=(",", ":"))

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "ModelConfig":
        d = dict(d)
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = set(d) - names
        if unknown:
            raise ValueError(f"unknown model config fields: {sorted(unknown)}")
        missing = names - set(d)
        if missing:
            raise ValueError(f"missing model config fields: {sorted(missing)}")
        diff = d.pop("diffusion")
        dnames = {f.name for f in dataclasses.fields(DiffusionConfig)}
        if set(diff) - dnames:
            raise ValueError(f"unknown diffusion config fields: {sorted(set(diff) - dnames)}")
        cfg = cls(**d, diffusion=DiffusionConfig(**diff))
        cfg.plane_res = list(cfg.plane_res)
        cfg.validate()
        return cfg

    @classmethod
    def from_json(cls, s: str) -> "ModelConfig":
        return cls.from_dict(json.loads(s))

    # ---- derived sizes (as the Rust methods) -------------------------------------------------
    @property
    def head_dim(self) -> int:
        return self.width // self.heads

    @property
    def rope_axis_dims(self) -> int:
        """Rotary dims per axis, ``2·⌊head_dim/6⌋``; the rest of each head is not rotated."""
        return 2 * (self.head_dim // 6)

    @property
    def token_res(self) -> list[int]:
        return [r // self.patch for r in self.plane_res]

    @property
    def plane_grids(self) -> list[tuple[int, int]]:
        """(rows, cols) of the projected point-feature planes HW, DH, WD."""
        h, w, d = self.plane_res
        return [(h, w), (d, h), (w, d)]

    @property
    def plane_token_grids(self) -> list[tuple[int, int]]:
        h, w, d = self.token_res
        return [(h, w), (d, h), (w, d)]

    @property
    def num_plane_tokens(self) -> int:
        return sum(a * b for a, b in self.plane_token_grids)

    @property
    def field_grids(self) -> list[tuple[int, int]]:
        u = self.field_upsample
        return [(a * u, b * u) for a, b in self.plane_token_grids]

    def validate(self) -> None:
        for n in ("depth", "width", "heads", "mlp_ratio", "patch", "point_dim", "field_upsample", "field_dim",
                  "denoiser_width", "max_lang_tokens", "lang_dim"):
            if getattr(self, n) <= 0:
                raise ValueError(f"{n} must be positive")
        if self.width % self.heads:
            raise ValueError(f"width {self.width} is not a multiple of heads {self.heads}")
        if self.head_dim < 6:
            raise ValueError(f"head dim {self.head_dim} too small for 3D RoPE (need >= 6)")
        if len(self.plane_res) != 3:
            raise ValueError("plane_res needs 3 entries")
        for a, r in enumerate(self.plane_res):
            if r <= 0 or r % self.patch:
                raise ValueError(f"plane_res[{a}] = {r} is not a positive multiple of patch {self.patch}")
        if self.time_freq_dim <= 0 or self.time_freq_dim % 2:
            raise ValueError(f"time_freq_dim must be even and positive, got {self.time_freq_dim}")
        if not self.rope_theta > 1.0:
            raise ValueError(f"rope_theta must be > 1, got {self.rope_theta}")
        if not self.ln_eps > 0.0:
            raise ValueError(f"ln_eps must be > 0, got {self.ln_eps}")
        if self.diffusion.schedule not in SCHEDULES:
            raise ValueError(f"unknown schedule {self.diffusion.schedule!r}")
        if self.diffusion.train_steps < 1:
            raise ValueError("train_steps must be at least 1")
