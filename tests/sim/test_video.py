"""Episode videos: points project where the camera sees them, and an episode's frames come out
as an animated GIF with the target drawn in."""
import numpy as np
from PIL import Image

from sim.tasks import make_task
from sim.video import TARGET_RGB, VIEW_HEIGHT, VIEW_WIDTH, EpisodeVideo, project
from sim.world import FRONT_CAMERA, World


def test_the_look_at_point_projects_to_the_image_centre_and_points_behind_to_nan():
    w = World(make_task("press_button"))
    video = EpisodeVideo(FRONT_CAMERA, lambda: (None, None))
    uv = project(w, video.view, [FRONT_CAMERA.lookat, 2 * np.array(FRONT_CAMERA.pos) - FRONT_CAMERA.lookat])
    np.testing.assert_allclose(uv[0], [VIEW_WIDTH / 2, VIEW_HEIGHT / 2], atol=0.5)
    assert np.isnan(uv[1]).all()


def test_an_episode_becomes_an_animated_gif_with_the_target_drawn(tmp_path):
    w = World(make_task("press_button"))
    ep = w.reset(seed=3)
    target = w.body_pose(ep["target"])[0]
    video = EpisodeVideo(FRONT_CAMERA, lambda: (target, np.array([target + [0.05, 0, 0]])), fps=10.0)
    video.start("press_button 3", w.time)
    for _ in range(5):
        video.on_chunk(w)
        w.step(0.1)
    path = video.save(tmp_path / "ep.gif", "success")
    img = Image.open(path)
    assert img.n_frames == 5 and img.size == (VIEW_WIDTH, VIEW_HEIGHT)
    (u, v), = project(w, video.view, target)
    rgb = np.asarray(img.convert("RGB"))
    ring = rgb[int(v) - 7:int(v) + 8, int(u) - 7:int(u) + 8].reshape(-1, 3)
    assert (np.abs(ring.astype(int) - TARGET_RGB).sum(axis=1) < 60).any(), "no target marker near the target"
    assert video.save(tmp_path / "empty.gif", "x") is None, "a second save has no frames"
