"""Episode videos: frames from a viewer camera of the simulated cell, with the policy's chosen
target and its sampled candidates drawn in, saved as an animated GIF per episode.

The recorder runs in the sim thread (``SimCell.on_chunk``: the GL context lives there) and
renders every ``1 / fps`` seconds of sim time. What to draw comes from ``overlay()``, called
there too: ``(target_xyz | None, candidates Nx3 | None)`` in base_link.
"""
from __future__ import annotations

import threading
from pathlib import Path

import numpy as np

from .world import CameraSpec

VIEW_WIDTH, VIEW_HEIGHT = 320, 240
TARGET_RGB = (230, 30, 30)
CANDIDATE_RGB = (255, 210, 0)


def project(world, cam: CameraSpec, points) -> np.ndarray:
    """Pixel (u, v) of base_link points in ``cam`` (NaN behind the camera)."""
    p = np.atleast_2d(np.asarray(points, dtype=np.float64))
    pos, R = world.camera_pose_cv(cam)
    pc = (p - pos) @ R
    fx, fy, cx, cy = world.camera_intrinsics(cam)
    z = np.where(pc[:, 2] > 1e-3, pc[:, 2], np.nan)
    return np.stack([fx * pc[:, 0] / z + cx, fy * pc[:, 1] / z + cy], axis=1)


class EpisodeVideo:
    """Frames of one episode at a time; ``start`` clears them, ``save`` writes the GIF."""

    def __init__(self, view: CameraSpec, overlay, fps: float = 5.0):
        self.view = CameraSpec(view.name, view.pos, view.lookat, view.fovy, VIEW_WIDTH, VIEW_HEIGHT)
        self.overlay = overlay
        self.period_s = 1.0 / fps
        self.fps = fps
        self.lock = threading.Lock()
        self.frames = []
        self.caption = ""
        self.recording = False
        self.next_s = 0.0

    def start(self, caption: str, sim_time: float) -> None:
        with self.lock:
            self.frames, self.caption, self.recording, self.next_s = [], caption, True, sim_time

    def on_chunk(self, world) -> None:
        """SimCell.on_chunk hook: a frame when one is due."""
        if not self.recording or world.time < self.next_s:
            return
        self.next_s = world.time + self.period_s
        rgb, _ = world.render_rgbd(self.view)
        target, candidates = self.overlay()
        frame = self.draw(world, rgb, target, candidates)
        with self.lock:
            if self.recording:
                self.frames.append(frame)

    def draw(self, world, rgb, target, candidates):
        from PIL import Image, ImageDraw

        img = Image.fromarray(rgb)
        d = ImageDraw.Draw(img)
        if candidates is not None and len(candidates):
            for u, v in project(world, self.view, candidates):
                if np.isfinite(u) and np.isfinite(v):
                    d.ellipse([u - 1.5, v - 1.5, u + 1.5, v + 1.5], fill=CANDIDATE_RGB)
        if target is not None:
            (u, v), = project(world, self.view, target)
            if np.isfinite(u) and np.isfinite(v):
                d.ellipse([u - 6, v - 6, u + 6, v + 6], outline=TARGET_RGB, width=2)
                d.line([u - 9, v, u + 9, v], fill=TARGET_RGB)
                d.line([u, v - 9, u, v + 9], fill=TARGET_RGB)
        d.rectangle([0, 0, VIEW_WIDTH, 13], fill=(0, 0, 0))
        d.text((3, 1), f"{self.caption}  t={world.time:5.1f}s", fill=(255, 255, 255))
        return img

    def save(self, path: Path, result: str) -> Path | None:
        """Writes the frames as an animated GIF (the last frame labelled with ``result``); None
        without frames."""
        from PIL import ImageDraw

        with self.lock:
            frames, self.frames, self.recording = self.frames, [], False
        if not frames:
            return None
        last = frames[-1].copy()
        ImageDraw.Draw(last).text((3, VIEW_HEIGHT - 14), result, fill=(255, 255, 255))
        frames[-1] = last
        path.parent.mkdir(parents=True, exist_ok=True)
        frames[0].save(path, save_all=True, append_images=frames[1:], duration=int(1000 / self.fps), loop=0,
                       optimize=False)
        return path
