"""Depth camera → organized point cloud (base_link or the camera's optical frame), Kinect-like
noise, PointCloud2 packing.

Layout (what PCL's ``toROSMsg`` and the Azure Kinect driver's
``setPointCloud2FieldsByString(2, "xyz", "rgb")`` produce): x, y, z FLOAT32 at offsets 0, 4, 8,
rgb FLOAT32 at offset 16 whose bits are 0x00RRGGBB, point_step 32, row_step = 32 * width,
little endian, is_dense = False, NaN x/y/z (and rgb 0) for pixels without a depth return.
``capture`` merges several cameras into one base_link cloud by stacking their organized images
vertically (same width), so the cloud stays organized: height = sum of the cameras' heights.
``capture_each`` keeps one organized cloud per camera (in base_link or its own optical frame).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

POINT_STEP = 32
FIELDS = (("x", 0), ("y", 4), ("z", 8), ("rgb", 16))  # all FLOAT32 (datatype 7), count 1
FLOAT32 = 7


@dataclass
class DepthNoise:
    """Kinect-like depth noise. ``sigma = base + quad * (z - 0.4)^2`` metres along the ray
    (Nguyen et al. 2012's axial model), random pixel dropout, and dropout at depth edges
    (mixed pixels), plus a maximum range."""

    enabled: bool = False
    base: float = 0.0012
    quad: float = 0.0019
    dropout: float = 0.01
    edge_dropout: float = 0.5
    edge_jump: float = 0.02
    max_range: float = 4.0

    def apply(self, depth: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        d = depth.copy()
        d[d > self.max_range] = np.nan
        if not self.enabled:
            return d
        z = np.nan_to_num(d, nan=0.0)
        sigma = self.base + self.quad * (z - 0.4) ** 2
        d = d + rng.normal(size=d.shape) * sigma
        drop = rng.uniform(size=d.shape) < self.dropout
        # Edge pixels: a depth jump to a 4-neighbour (or a neighbour without return).
        pad = np.pad(depth, 1, mode="edge")
        c = pad[1:-1, 1:-1]
        jump = np.zeros_like(drop)
        for nb in (pad[:-2, 1:-1], pad[2:, 1:-1], pad[1:-1, :-2], pad[1:-1, 2:]):
            with np.errstate(invalid="ignore"):
                jump |= ~(np.abs(nb - c) <= self.edge_jump)
        drop |= jump & (rng.uniform(size=d.shape) < self.edge_dropout)
        d[drop] = np.nan
        return d


def pack_rgb_float(rgb: np.ndarray) -> np.ndarray:
    """uint8 (..., 3) → float32 whose bits are 0x00RRGGBB (PCL's packing)."""
    rgb = rgb.astype(np.uint32)
    u = (rgb[..., 0] << 16) | (rgb[..., 1] << 8) | rgb[..., 2]
    return u.astype(np.uint32).view(np.float32)


def unpack_rgb_float(f: np.ndarray) -> np.ndarray:
    u = np.asarray(f, dtype=np.float32).view(np.uint32)
    return np.stack([(u >> 16) & 255, (u >> 8) & 255, u & 255], axis=-1).astype(np.uint8)


def pack_points(xyz: np.ndarray, rgb: np.ndarray) -> bytes:
    """(H, W, 3) float32 xyz (NaN = invalid) and (H, W, 3) uint8 → PointCloud2 data bytes."""
    h, w, _ = xyz.shape
    buf = np.zeros((h, w, POINT_STEP // 4), dtype=np.float32)
    invalid = ~np.isfinite(xyz).all(axis=-1)
    buf[..., 0:3] = np.where(invalid[..., None], np.float32(np.nan), xyz)
    # rgb is set by bit pattern through a uint32 view (no float conversion of the packed bits).
    rgbu = pack_rgb_float(rgb).view(np.uint32)
    buf.view(np.uint32)[..., 4] = np.where(invalid, np.uint32(0), rgbu)
    return buf.tobytes()


def unpack_points(data: bytes, height: int, width: int, point_step: int = POINT_STEP):
    a = np.frombuffer(data, dtype=np.float32).reshape(height, width, point_step // 4)
    return a[..., 0:3].copy(), unpack_rgb_float(a[..., 4])


def capture_each(world, cameras, noise: DepthNoise, rng: np.random.Generator, frame: str = "base_link"):
    """Render every camera: a list of (xyz HxWx3 float32, rgb HxWx3 uint8), one per camera, with
    xyz in base_link (``frame="base_link"``) or in that camera's own optical frame
    (``frame="optical"``, x right, y down, z forward). Noise is drawn from ``rng`` camera by
    camera in order, so both frames see the same noise for the same rng state."""
    if frame not in ("base_link", "optical"):
        raise ValueError(f"frame {frame!r}: expected 'base_link' or 'optical'")
    out = []
    for cam in cameras:
        rgb, depth = world.render_rgbd(cam)
        depth = noise.apply(depth, rng)
        if frame == "optical":
            xyz = world.depth_to_optical_points(cam, depth).astype(np.float32)
        else:
            xyz = world.depth_to_points(cam, depth)
        out.append((xyz, rgb))
    return out


def capture(world, cameras, noise: DepthNoise, rng: np.random.Generator):
    """Render every camera and merge: (xyz HxWx3 float32 in base_link, rgb HxWx3 uint8)."""
    clouds = capture_each(world, cameras, noise, rng)
    if len({x.shape[1] for x, _ in clouds}) != 1:
        raise ValueError("merged cameras must have the same width")
    return np.concatenate([x for x, _ in clouds], axis=0), np.concatenate([c for _, c in clouds], axis=0)
