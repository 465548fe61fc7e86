"""Keyframe datasets written by ``pdfactor extract`` (layout: src/adapters/extract.rs), batching and
the SE(3) augmentation.

A dataset directory holds ``manifest.json`` and ``shard_NNNNN.safetensors``; every sample is one
(observation → next keyframe) pair. Samples are loaded once into memory (a few hundred keyframes
of 96×128 clouds are ~100 MB) and batched into the :class:`~.model.CloudBatch` layout.

Augmentation (paper §4 / PerAct): one rigid motion per sample, a yaw ``θ ~ U(±yaw)`` about the
vertical axis through the scene centre and a translation ``δ ~ U(±shift)`` per axis (x, y; z has
its own, smaller range, see :class:`Augment`), applied to
the cloud points, the proprioceptive TCP pose and the target pose alike (rotations: ``R' = Rz R``,
so both 6D columns rotate). Points that leave the scene box are dropped, as the node's crop
would; a draw that would move the target or the current TCP out of the box is redrawn (up to 10
times, then the sample is used unaugmented).

Calibration error (``--aug-calib-m``, ``--aug-calib-deg``, off by default):
:func:`calibration_error_sample` moves the cloud alone, after the rigid motion above, as a
hand-eye calibration that is off by up to those bounds would; proprioception and target stay.

Second stage (PDFactor-2, ``--zoom``): :func:`zoom_sample` shows a sample as the node's second
stage sees it, the scene box shrunk ``zoom`` times about a centre near the target and stretched
back onto the box (``src/core/model/zoom.rs`` owns the convention; the parity test checks the
two agree). The trainer draws the centre as the target plus ``U(±jitter)`` per axis, standing in
for the first stage's error.
"""

from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Optional

import numpy as np
import torch
from safetensors.numpy import load_file

from .model import CloudBatch, Tiles

FORMAT = "pdfactor-keyframes-v1"


@dataclass
class Sample:
    xyz: np.ndarray  # [P, 3] float32 metres
    rgb: np.ndarray  # [P, 3] uint8
    pixel: np.ndarray  # [P] int32, -1 when unorganized
    grid_hw: tuple[int, int]  # the canvas (height 1 when unorganized)
    lang: np.ndarray  # [T, lang_dim] float32
    proprio: np.ndarray  # [10]
    target_position: np.ndarray  # [3] metres
    target_rot6d: np.ndarray  # [6]
    target_open: float
    target_collision: float
    episode: int
    keyframe: int
    grid_tiles: Tiles = ()  # the cameras' images in the canvas; () = one image, the canvas


def sample_tiles(t: dict, i: int) -> Tiles:
    """Sample ``i``'s camera tiles from a shard's ``grid_tiles [S, T, 3]`` (rows of height 0
    pad shards whose samples have fewer cameras); () for one camera (its image is the canvas)."""
    if "grid_tiles" not in t:
        return ()
    tiles = tuple((int(r0), int(h), int(w)) for r0, h, w in t["grid_tiles"][i] if h > 0)
    return tiles if len(tiles) > 1 else ()


class KeyframeDataset:
    """All samples of one extracted dataset, with its scene bounds and per-episode names."""

    def __init__(self, root: str | Path, episodes: Optional[set[str]] = None,
                 keyframes: Optional[set[int]] = None):
        """``episodes``: keep only these bags' samples; ``keyframes``: only samples whose
        observation is one of these keyframe indices (0 = the episode's first observation)."""
        self.root = Path(root)
        mpath = self.root / "manifest.json"
        if not mpath.is_file():
            raise FileNotFoundError(f"{mpath}: not a dataset written by `pdfactor extract`")
        self.manifest = json.loads(mpath.read_text())
        if self.manifest.get("format") != FORMAT:
            raise ValueError(f"{mpath}: format {self.manifest.get('format')!r}, expected {FORMAT!r}")
        self.scene_min = np.asarray(self.manifest["bounds"]["min"], dtype=np.float32)
        self.scene_max = np.asarray(self.manifest["bounds"]["max"], dtype=np.float32)
        self.episode_names = [e["bag"] for e in self.manifest["episodes"]]
        self.samples: list[Sample] = []
        for shard in self.manifest["shards"]:
            self._load_shard(self.root / shard["file"], episodes, keyframes)
        if not self.samples:
            raise ValueError(f"{self.root}: no samples" + (f" for episodes {sorted(episodes)}" if episodes else "")
                             + (f" at keyframes {sorted(keyframes)}" if keyframes else ""))

    def _load_shard(self, path: Path, episodes: Optional[set[str]], keyframes: Optional[set[int]]) -> None:
        t = load_file(str(path))
        co, lo = t["cloud_offsets"], t["lang_offsets"]
        for i in range(t["proprio"].shape[0]):
            ep = int(t["episode"][i])
            if episodes is not None and self.episode_names[ep] not in episodes:
                continue
            if keyframes is not None and int(t["keyframe"][i]) not in keyframes:
                continue
            a, b = int(co[i]), int(co[i + 1])
            la, lb = int(lo[i]), int(lo[i + 1])
            self.samples.append(Sample(
                xyz=t["xyz"][a:b].copy(), rgb=t["rgb"][a:b].copy(), pixel=t["pixel"][a:b].copy(),
                grid_hw=(int(t["grid_hw"][i, 0]), int(t["grid_hw"][i, 1])),
                lang=t["lang"][la:lb].copy(), proprio=t["proprio"][i].copy(),
                target_position=t["target_position"][i].copy(),
                target_rot6d=t["target_action"][i, 3:].copy(),
                target_open=float(t["target_gripper_open"][i]),
                target_collision=float(t["target_collision"][i]), episode=ep,
                keyframe=int(t["keyframe"][i]), grid_tiles=sample_tiles(t, i),
            ))

    def __len__(self) -> int:
        return len(self.samples)

    def task_of(self, s: Sample) -> str:
        """The task of sample ``s``: its bag name's task (:func:`task_and_scene`)."""
        return task_and_scene(self.episode_names[s.episode])[0]

    # ---- bounds ----------------------------------------------------------------------------
    def normalize(self, p: np.ndarray) -> np.ndarray:
        return (2.0 * (p - self.scene_min) / (self.scene_max - self.scene_min) - 1.0).astype(np.float32)

    def denormalize(self, v: np.ndarray) -> np.ndarray:
        return (self.scene_min + (v + 1.0) * 0.5 * (self.scene_max - self.scene_min)).astype(np.float32)

    def inside(self, p: np.ndarray) -> np.ndarray:
        return np.all((p >= self.scene_min) & (p <= self.scene_max), axis=-1)


@dataclass
class Augment:
    """Ranges of the SE(3) augmentation; zeros switch it off."""

    shift_m: float = 0.125
    yaw_deg: float = 45.0
    #: Vertical shift range. Smaller than ``shift_m`` by default: the table is at z = 0 and the
    #: scene box ends 5 cm below it, so a large downward shift would crop the whole table away,
    #: a scene the node never sees.
    shift_z_m: float = 0.04

    @property
    def enabled(self) -> bool:
        return self.shift_m > 0.0 or self.yaw_deg > 0.0 or self.shift_z_m > 0.0


def rz(theta: float) -> np.ndarray:
    c, s = math.cos(theta), math.sin(theta)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]], dtype=np.float32)


def rotate_rot6d(r: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``Rz·R`` in 6D form: both stored columns (``v[:3]``, ``v[3:]``) rotate."""
    return np.concatenate([r @ v[:3], r @ v[3:]]).astype(np.float32)


def augment_sample(ds: KeyframeDataset, s: Sample, aug: Augment, rng: np.random.Generator) -> Sample:
    """One rigid motion applied to cloud, proprioception and target (see the module docs)."""
    if not aug.enabled:
        return s
    centre = 0.5 * (ds.scene_min + ds.scene_max)
    tcp = ds.denormalize(s.proprio[:3])
    for _ in range(10):
        r = rz(math.radians(rng.uniform(-aug.yaw_deg, aug.yaw_deg)))
        lim = np.array([aug.shift_m, aug.shift_m, aug.shift_z_m], dtype=np.float32)
        d = rng.uniform(-lim, lim).astype(np.float32)

        def move(p: np.ndarray) -> np.ndarray:
            return ((p - centre) @ r.T + centre + d).astype(np.float32)

        target = move(s.target_position[None])[0]
        tcp2 = move(tcp[None])[0]
        if ds.inside(target) and ds.inside(tcp2):
            break
    else:
        return s
    xyz = move(s.xyz)
    keep = ds.inside(xyz)
    proprio = s.proprio.copy()
    proprio[:3] = ds.normalize(tcp2)
    proprio[3:9] = rotate_rot6d(r, s.proprio[3:9])
    return Sample(
        xyz=xyz[keep], rgb=s.rgb[keep], pixel=s.pixel[keep], grid_hw=s.grid_hw, lang=s.lang,
        proprio=proprio, target_position=target, target_rot6d=rotate_rot6d(r, s.target_rot6d),
        target_open=s.target_open, target_collision=s.target_collision, episode=s.episode,
        keyframe=s.keyframe, grid_tiles=s.grid_tiles,
    )


def axis_angle_matrix(axis: np.ndarray, angle_rad: float) -> np.ndarray:
    """Rotation by ``angle_rad`` about the unit vector ``axis`` (Rodrigues)."""
    x, y, z = axis
    k = np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])
    return (np.eye(3) + math.sin(angle_rad) * k + (1.0 - math.cos(angle_rad)) * (k @ k)).astype(np.float32)


def random_unit(rng: np.random.Generator) -> np.ndarray:
    v = rng.normal(size=3)
    return v / np.linalg.norm(v)


def calibration_error_sample(ds: KeyframeDataset, s: Sample, error_m: float, error_deg: float,
                             rng: np.random.Generator) -> Sample:
    """Sample ``s`` as a cell with a wrong hand-eye calibration records it: the cloud alone moved
    by a rotation of ``U(0, error_deg)`` about a random axis through the scene centre and a
    translation of ``U(0, error_m)`` in a random direction; the TCP (joint encoders) and the
    target stay where they are. Points that leave the box are dropped. A camera's rotation
    error also shifts points by about its distance times the angle; ``error_m`` covers that."""
    if error_m <= 0.0 and error_deg <= 0.0:
        return s
    centre = 0.5 * (ds.scene_min + ds.scene_max)
    r = axis_angle_matrix(random_unit(rng), math.radians(rng.uniform(0.0, error_deg)))
    d = (random_unit(rng) * rng.uniform(0.0, error_m)).astype(np.float32)
    xyz = ((s.xyz - centre) @ r.T + centre + d).astype(np.float32)
    keep = ds.inside(xyz)
    return replace(s, xyz=xyz[keep], rgb=s.rgb[keep], pixel=s.pixel[keep])


def zoom_view(ds: KeyframeDataset, center: np.ndarray, zoom: float, p: np.ndarray) -> np.ndarray:
    """Points ``p`` (metres) as the second stage sees them: ``(p − center)·zoom + scene_center``,
    in float32 as the Rust side computes it."""
    scene_center = np.float32(0.5) * (ds.scene_min + ds.scene_max)
    return ((p.astype(np.float32) - center.astype(np.float32)) * np.float32(zoom) + scene_center).astype(np.float32)


def zoom_sample(ds: KeyframeDataset, s: Sample, center: np.ndarray, zoom: float) -> Optional[Sample]:
    """Sample ``s`` as the second stage sees it with the view about ``center`` (metres): points,
    proprioceptive TCP and target moved by :func:`zoom_view`, the points outside the box dropped
    (rotations unchanged). ``None`` when no point is left: the node keeps the first stage's
    answer there, so such views are not trained on."""
    xyz = zoom_view(ds, center, zoom, s.xyz)
    keep = ds.inside(xyz)
    if not keep.any():
        return None
    proprio = s.proprio.copy()
    proprio[:3] = ds.normalize(zoom_view(ds, center, zoom, ds.denormalize(s.proprio[:3])))
    return replace(s, xyz=xyz[keep], rgb=s.rgb[keep], pixel=s.pixel[keep], proprio=proprio,
                   target_position=zoom_view(ds, center, zoom, s.target_position))


def jittered_zoom(ds: KeyframeDataset, s: Sample, zoom: float, jitter_m: float,
                  rng: np.random.Generator) -> Optional[Sample]:
    """:func:`zoom_sample` about the target plus ``U(±jitter_m)`` per axis; ``None`` also when the
    target falls outside the view (a jitter larger than the view), which the sampler could not
    reach."""
    center = s.target_position + rng.uniform(-jitter_m, jitter_m, size=3).astype(np.float32)
    z = zoom_sample(ds, s, center, zoom)
    return z if z is not None and ds.inside(z.target_position) else None


@dataclass
class Batch:
    cloud: CloudBatch
    lang: torch.Tensor  # [B, L, lang_dim]
    lang_len: torch.Tensor  # [B]
    proprio: torch.Tensor  # [B, 10]
    action: torch.Tensor  # [B, 9] normalised translation + 6D rotation
    open: torch.Tensor  # [B]
    collision: torch.Tensor  # [B]
    target_position: torch.Tensor  # [B, 3] metres

    def to(self, device) -> "Batch":
        c = self.cloud
        cloud = CloudBatch(c.xyz.to(device), c.rgb.to(device), c.batch.to(device), c.batch_size, c.grid_hw,
                           None if c.pixel is None else c.pixel.to(device), c.tiles)
        return Batch(cloud, self.lang.to(device), self.lang_len.to(device), self.proprio.to(device),
                     self.action.to(device), self.open.to(device), self.collision.to(device),
                     self.target_position.to(device))


def collate(ds: KeyframeDataset, samples: list[Sample]) -> Batch:
    """Samples → one :class:`Batch`. Organized when every sample comes from one canvas (image
    size, and camera tiles for several cameras)."""
    b = len(samples)
    xyz = np.concatenate([ds.normalize(s.xyz) for s in samples])
    rgb = np.concatenate([s.rgb for s in samples])
    batch = np.concatenate([np.full(len(s.xyz), i, dtype=np.int64) for i, s in enumerate(samples)])
    grids = {(s.grid_hw, s.grid_tiles) for s in samples}
    organized = len(grids) == 1 and all(s.grid_hw[0] > 1 and (s.pixel >= 0).all() for s in samples)
    grid_hw, tiles = next(iter(grids)) if organized else (None, ())
    pixel = torch.from_numpy(np.concatenate([s.pixel for s in samples]).astype(np.int64)) if organized else None
    lmax = max(len(s.lang) for s in samples)
    lang = np.zeros((b, lmax, samples[0].lang.shape[1]), dtype=np.float32)
    for i, s in enumerate(samples):
        lang[i, :len(s.lang)] = s.lang
    action = np.stack([np.concatenate([ds.normalize(s.target_position), s.target_rot6d]) for s in samples])
    return Batch(
        cloud=CloudBatch(torch.from_numpy(xyz), torch.from_numpy(rgb), torch.from_numpy(batch), b, grid_hw, pixel,
                         tiles or None),
        lang=torch.from_numpy(lang),
        lang_len=torch.tensor([len(s.lang) for s in samples], dtype=torch.long),
        proprio=torch.from_numpy(np.stack([s.proprio for s in samples]).astype(np.float32)),
        action=torch.from_numpy(action.astype(np.float32)),
        open=torch.tensor([s.target_open for s in samples], dtype=torch.float32),
        collision=torch.tensor([s.target_collision for s in samples], dtype=torch.float32),
        target_position=torch.from_numpy(np.stack([s.target_position for s in samples]).astype(np.float32)),
    )


_EPISODE_NAME = re.compile(r"^(?P<task>.+)_(?P<seed>\d+)(?:v(?P<variant>\d+))?$")


def task_and_scene(episode_name: str) -> tuple[str, str]:
    """(task, scene) of a bag name written by scripts/record_demos.py: ``<task>_<seed>`` or
    ``<task>_<seed>v<variant>`` (the same scene instructing another object) → (task,
    ``<task>_<seed>``). Any other name is its own task and scene."""
    m = _EPISODE_NAME.match(episode_name)
    if m is None:
        return episode_name, episode_name
    return m["task"], f"{m['task']}_{m['seed']}"


def split_episodes(names: list[str], val_fraction: float, seed: int) -> tuple[set[str], set[str]]:
    """Whole scenes to (train, validation), stratified by task: the variants of one scene (see
    :func:`task_and_scene`) go to the same side, or validation would hold a layout seen in training."""
    by_task: dict[str, dict[str, list[str]]] = {}
    for n in sorted(names):
        task, scene = task_and_scene(n)
        by_task.setdefault(task, {}).setdefault(scene, []).append(n)
    rng = np.random.default_rng(seed)
    train, val = set(), set()
    for scenes in by_task.values():
        keys = sorted(scenes)
        rng.shuffle(keys)
        k = int(round(val_fraction * len(keys)))
        if val_fraction > 0 and len(keys) > 1:
            k = max(1, k)
        for i, key in enumerate(keys):
            (val if i < k else train).update(scenes[key])
    return train, val
