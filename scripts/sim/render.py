"""One camera's RGB and metric depth from a MuJoCo renderer: the MuJoCo cell's World and the
robosuite server (its own venv, mujoco 3.3) render the same way. Only mujoco and numpy here."""
from __future__ import annotations

import contextlib

import mujoco
import numpy as np


def render_rgbd(renderer, model, data, camera: str, *, scene_option=None, lock=None):
    """(rgb uint8 HxWx3, depth float32 HxW metres along the optical axis; NaN = no return) of
    ``camera``, without shadows, reflections or skybox. ``lock`` (optional) is held while the
    scene is read from ``data``."""
    with lock if lock is not None else contextlib.nullcontext():
        if scene_option is None:
            renderer.update_scene(data, camera)
        else:
            renderer.update_scene(data, camera, scene_option=scene_option)
    fl = renderer.scene.flags
    fl[mujoco.mjtRndFlag.mjRND_SHADOW] = 0
    fl[mujoco.mjtRndFlag.mjRND_REFLECTION] = 0
    fl[mujoco.mjtRndFlag.mjRND_SKYBOX] = 0
    renderer.disable_depth_rendering()
    rgb = renderer.render().copy()
    renderer.enable_depth_rendering()
    depth = renderer.render().copy()
    renderer.disable_depth_rendering()
    far = model.vis.map.zfar * model.stat.extent
    depth[~np.isfinite(depth) | (depth >= 0.99 * far) | (depth <= 0)] = np.nan
    return rgb, depth
