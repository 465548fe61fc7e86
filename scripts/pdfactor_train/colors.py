"""Does a policy find the object the instruction names by its colour, or by the scene's layout?

With 20 demonstrations per task every training scene's layout is unique, and a network can learn
"this arrangement of objects → that target" instead of "the object whose colour the instruction
names". :func:`swap_check` tells the two apart: on each object-finding keyframe it swaps, in the
cloud only, the named object's colour with another object's and asks the policy where to go. A
policy that reads the colour follows it to the other object; one that memorised the layout stays.

Colours are found by hue: a point belongs to palette colour ``c`` when its saturation is at least
``min_saturation`` and its hue is within ``hue_tolerance`` of ``c``'s (nearest palette hue wins);
other points (table, robot, grey parts) keep their colour. Recolouring moves a ``c`` point's hue
by ``hue(c') − hue(c)`` and keeps saturation and value, so shading survives. The hues are those
of the *rendered* colours (measured on the clouds, not the material colours), in a JSON palette
(``config/sim_colors.json`` for the simulated cell).
"""

from __future__ import annotations

import itertools
import json
import re
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Optional

import numpy as np

from .data import KeyframeDataset, Sample


@dataclass
class Palette:
    """Colour words and their rendered hues (0..1)."""

    hues: dict[str, float]
    hue_tolerance: float = 0.05
    min_saturation: float = 0.5

    @classmethod
    def load(cls, path: str | Path) -> "Palette":
        d = json.loads(Path(path).read_text())
        unknown = set(d) - {"colors", "hue_tolerance", "min_saturation", "description"}
        if unknown:
            raise ValueError(f"{path}: unknown keys {sorted(unknown)}")
        hues = {str(k).lower(): float(v) for k, v in d["colors"].items()}
        if len(hues) < 2:
            raise ValueError(f"{path}: a palette needs at least two colours")
        if any(not 0.0 <= h < 1.0 for h in hues.values()):
            raise ValueError(f"{path}: hues must be in [0, 1)")
        p = cls(hues, float(d.get("hue_tolerance", 0.05)), float(d.get("min_saturation", 0.5)))
        names = list(hues)
        for a, b in itertools.combinations(names, 2):
            if hue_distance(np.float32(hues[a]), np.float32(hues[b])) < p.hue_tolerance:
                raise ValueError(f"{path}: {a} and {b} are closer than hue_tolerance")
        return p

    @property
    def names(self) -> list[str]:
        return list(self.hues)

    @property
    def centres(self) -> np.ndarray:
        """Hues in :attr:`names` order (float32)."""
        return np.asarray([self.hues[n] for n in self.names], dtype=np.float32)

    def word_pattern(self) -> re.Pattern:
        alt = "|".join(re.escape(n) for n in sorted(self.hues, key=len, reverse=True))
        return re.compile(rf"\b({alt})\b", re.IGNORECASE)


def hue_distance(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    d = np.abs(a - b) % 1.0
    return np.minimum(d, 1.0 - d)


def rgb_to_hsv(rgb: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``[P, 3]`` uint8 → hue, saturation, value in [0, 1] (float32)."""
    x = rgb.astype(np.float32) / 255.0
    r, g, b = x[:, 0], x[:, 1], x[:, 2]
    mx, mn = x.max(axis=1), x.min(axis=1)
    d = mx - mn
    dd = np.where(d > 0, d, 1.0)
    h = np.where(mx == r, ((g - b) / dd) % 6.0, np.where(mx == g, (b - r) / dd + 2.0, (r - g) / dd + 4.0)) / 6.0
    h = np.where(d > 0, h, 0.0) % 1.0
    s = np.where(mx > 0, d / np.maximum(mx, 1e-6), 0.0)
    return h.astype(np.float32), s.astype(np.float32), mx.astype(np.float32)


def hsv_to_rgb(h: np.ndarray, s: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Inverse of :func:`rgb_to_hsv` → ``[P, 3]`` uint8."""
    h6 = (h % 1.0) * 6.0
    i = np.floor(h6).astype(np.int64) % 6
    f = h6 - np.floor(h6)
    p, q, t = v * (1 - s), v * (1 - f * s), v * (1 - (1 - f) * s)
    r = np.choose(i, [v, q, p, p, t, v])
    g = np.choose(i, [t, v, v, q, p, p])
    b = np.choose(i, [p, p, t, v, v, q])
    return np.clip(np.round(np.stack([r, g, b], axis=1) * 255.0), 0, 255).astype(np.uint8)


def classify(rgb: np.ndarray, palette: Palette) -> np.ndarray:
    """Palette index of every point, -1 for points of no palette colour."""
    h, s, _ = rgb_to_hsv(rgb)
    dist = hue_distance(h[:, None], palette.centres[None, :])
    best = dist.argmin(axis=1)
    ok = (s >= palette.min_saturation) & (dist[np.arange(len(h)), best] <= palette.hue_tolerance)
    return np.where(ok, best, -1)


def recolor(rgb: np.ndarray, palette: Palette, perm: np.ndarray, labels: Optional[np.ndarray] = None) -> np.ndarray:
    """Points of palette colour ``i`` take colour ``perm[i]`` (hue shifted, saturation and value
    kept); other points unchanged. ``labels``: :func:`classify` of ``rgb``, if already known."""
    lab = classify(rgb, palette) if labels is None else labels
    idx = np.nonzero(lab >= 0)[0]
    if len(idx) == 0:
        return rgb
    h, s, v = rgb_to_hsv(rgb[idx])
    centres = palette.centres
    out = rgb.copy()
    out[idx] = hsv_to_rgb(h + centres[perm[lab[idx]]] - centres[lab[idx]], s, v)
    return out


def instruction_of(ds: KeyframeDataset, s: Sample) -> str:
    return ds.manifest["episodes"][s.episode]["instruction"]


# ---------------------------------------------------------------------------------------------
# The check (pdfactor_train.breakdown --swap-check)


def colour_blob(s: Sample, palette: Palette, i: int, min_z: float = 0.003, max_spread_m: float = 0.05,
                labels: Optional[np.ndarray] = None) -> Optional[np.ndarray]:
    """Centroid (metres) of the points of palette colour ``i`` above the table, when they form
    one object (all within ``max_spread_m`` of it in x/y); None otherwise. ``labels``:
    :func:`classify` of ``s.rgb``, if already known."""
    lab = classify(s.rgb, palette) if labels is None else labels
    m = (lab == i) & (s.xyz[:, 2] > min_z)
    if m.sum() < 5:
        return None
    c = s.xyz[m].mean(axis=0)
    if np.linalg.norm(s.xyz[m, :2] - c[:2], axis=1).max() > max_spread_m:
        return None
    return c


def policy_predictor(model, ds: KeyframeDataset, candidates: int = 32, steps: int = 10, seed: int = 12345):
    """``sample → position (metres)`` as the node chooses it (:func:`pdfactor_train.train.sample_best`)."""
    import torch

    from .data import collate
    from .train import sample_best

    gen = torch.Generator().manual_seed(seed)

    def predict(s: Sample) -> np.ndarray:
        _, _, p_m = sample_best(model, ds, collate(ds, [s]), candidates, steps, gen)
        return p_m[0].numpy()

    return predict


def swap_check(predict, ds: KeyframeDataset, palette: Palette, keyframe: int = 0, radius_m: float = 0.04,
               seed: int = 12345) -> list[dict]:
    """Per task: in each ``keyframe`` sample whose instruction's first colour word ``c`` is one
    object in the cloud, swap ``c`` with the colour ``o`` of another object (not named by the
    instruction, at least 8 cm away) *in the cloud only*, and ask ``predict`` (e.g.
    :func:`policy_predictor`) where to go. A policy grounded in the colour goes to the object now
    coloured ``c`` (``follows``: within ``radius_m`` in x/y of the old ``o`` object); one that
    memorised the scene's layout stays on the old object (``stays``). Rows: task, samples,
    follows, stays (fractions)."""
    pattern = palette.word_pattern()
    index = {n: i for i, n in enumerate(palette.names)}
    rng = np.random.default_rng(seed)
    by_task: dict[str, list[tuple[bool, bool]]] = {}
    for s in ds.samples:
        if s.keyframe != keyframe:
            continue
        words = [m.group(1).lower() for m in pattern.finditer(instruction_of(ds, s))]
        if not words:
            continue
        c = index[words[0]]
        lab = classify(s.rgb, palette)  # once per cloud: every blob and the recolouring use it
        old = colour_blob(s, palette, c, labels=lab)
        if old is None:
            continue
        others = [(j, colour_blob(s, palette, j, labels=lab)) for j in range(len(palette.names))
                  if palette.names[j] not in words]
        others = [(j, p) for j, p in others if p is not None and np.linalg.norm(p[:2] - old[:2]) >= 0.08]
        if not others:
            continue
        o, new = others[int(rng.integers(len(others)))]
        perm = np.arange(len(palette.names))
        perm[c], perm[o] = o, c
        swapped = replace(s, rgb=recolor(s.rgb, palette, perm, labels=lab))
        p = predict(swapped)
        task = ds.task_of(s)
        by_task.setdefault(task, []).append((bool(np.linalg.norm(p[:2] - new[:2]) < radius_m),
                                             bool(np.linalg.norm(p[:2] - old[:2]) < radius_m)))
    return [{"task": t, "samples": len(v), "follows": float(np.mean([a for a, _ in v])),
             "stays": float(np.mean([b for _, b in v]))} for t, v in sorted(by_task.items())]
