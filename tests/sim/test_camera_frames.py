"""Camera frames as a real driver publishes them (real MuJoCo renders, no ROS here): the optical
clouds mapped back through the published TF chain are the base_link clouds, the optical axes
point where REP-103 says (z ahead, x to the image's right, y down), and a calibration error
moves the published camera_link by exactly the requested metres and degrees."""
import math

import mujoco
import numpy as np
import pytest

from sim import cloud as C
from sim import frames as F
from sim.camera import CloudStream, cloud_streams
from sim.cell import SimCell, camera_specs
from sim.world import Obstacle, World, WorldConfig

W, H = 64, 48
# A green box on the table, in front camera's lower right (nearer the camera than its look-at
# point, on its right-hand side: the front camera looks along -x, so its right is +y).
MARKER = Obstacle("marker", (0.72, 0.2, 0.03), (0.03, 0.03, 0.03), rgba=(0.0, 1.0, 0.0, 1.0))


@pytest.fixture(scope="module")
def world():
    return World(None, WorldConfig(cameras=camera_specs(("front", "left"), W, H), obstacles=[MARKER]))


def matrix_of(transform_stamped) -> np.ndarray:
    """4x4 pose of child in parent from a geometry_msgs/TransformStamped (MuJoCo's quaternion
    conversion, independent of sim.frames)."""
    t, q = transform_stamped.transform.translation, transform_stamped.transform.rotation
    R = np.zeros(9)
    mujoco.mju_quat2Mat(R, np.array([q.w, q.x, q.y, q.z]))
    T = np.eye(4)
    T[:3, :3] = R.reshape(3, 3)
    T[:3, 3] = [t.x, t.y, t.z]
    return T


def base_from_optical(tf_msg, name: str) -> np.ndarray:
    """Composes the published chain base_link -> <name>_camera_link -> optical frame."""
    by_child = {ts.child_frame_id: ts for ts in tf_msg.transforms}
    link, opt = by_child[f"{name}_camera_link"], by_child[f"{name}_camera_color_optical_frame"]
    assert link.header.frame_id == "base_link" and opt.header.frame_id == f"{name}_camera_link"
    return matrix_of(link) @ matrix_of(opt)


def apply(T, p):
    return np.asarray(p, dtype=np.float64) @ T[:3, :3].T + T[:3, 3]


def published_tf(world, calibration=None, stamp_ns=1_700_000_000_123_456_789):
    return F.tf_message(F.camera_transforms(world, world.config.cameras, calibration), stamp_ns)


def test_one_message_holds_both_transforms_of_every_camera(world):
    msg = published_tf(world)
    pairs = [(ts.header.frame_id, ts.child_frame_id) for ts in msg.transforms]
    assert pairs == [("base_link", "front_camera_link"), ("front_camera_link", "front_camera_color_optical_frame"),
                     ("base_link", "left_camera_link"), ("left_camera_link", "left_camera_color_optical_frame")]
    assert {(ts.header.stamp.sec, ts.header.stamp.nanosec) for ts in msg.transforms} == {(1_700_000_000, 123_456_789)}
    # camera_link -> optical is the drivers' fixed rotation (x_opt = -y_link, y_opt = -z_link, z_opt = x_link).
    R = matrix_of(msg.transforms[1])[:3, :3]
    np.testing.assert_allclose(R @ [1, 0, 0], [0, -1, 0], atol=1e-12)
    np.testing.assert_allclose(R @ [0, 1, 0], [0, 0, -1], atol=1e-12)
    np.testing.assert_allclose(R @ [0, 0, 1], [1, 0, 0], atol=1e-12)


@pytest.mark.parametrize("noisy", [False, True])
def test_optical_clouds_mapped_back_through_the_tf_are_the_base_link_clouds(world, noisy):
    cams = world.config.cameras
    noise = C.DepthNoise(enabled=noisy)
    optical = C.capture_each(world, cams, noise, np.random.default_rng(4), frame="optical")
    merged, _ = C.capture(world, cams, noise, np.random.default_rng(4))  # today's base_link cloud
    tf = published_tf(world)
    for i, (cam, (xyz, _)) in enumerate(zip(cams, optical)):
        base = merged[i * H:(i + 1) * H]
        valid = np.isfinite(xyz).all(axis=-1)
        assert (valid == np.isfinite(base).all(axis=-1)).all()
        assert valid.sum() > 0.5 * W * H
        back = apply(base_from_optical(tf, cam.name), xyz[valid])
        assert np.abs(back - base[valid]).max() < 1e-5, cam.name
        # And the optical cloud is not just base_link under another name.
        assert np.abs(xyz[valid] - base[valid]).max() > 0.1


def test_optical_axes_point_ahead_right_and_down(world):
    tf = published_tf(world)
    for cam in world.config.cameras:
        optical_from_base = np.linalg.inv(base_from_optical(tf, cam.name))
        pos, lookat = np.array(cam.pos), np.array(cam.lookat)
        ahead = (lookat - pos) / np.linalg.norm(lookat - pos)
        right = np.cross(ahead, [0.0, 0.0, 1.0])  # a viewer standing upright: right-hand side
        right /= np.linalg.norm(right)
        down = np.cross(ahead, right)
        x, y, z = apply(optical_from_base, lookat)
        assert abs(x) < 1e-9 and abs(y) < 1e-9 and z == pytest.approx(np.linalg.norm(lookat - pos))
        x, y, z = apply(optical_from_base, lookat + 0.1 * right)
        assert x == pytest.approx(0.1) and abs(y) < 1e-9
        x, y, z = apply(optical_from_base, lookat + 0.1 * down)
        assert y == pytest.approx(0.1) and abs(x) < 1e-9

    # In the rendered image: the green box sits right of and below the image centre, and its
    # optical points have x > 0 and y > 0; the centre pixel's point is straight ahead.
    front = world.config.cameras[0]
    ((xyz, rgb),) = C.capture_each(world, [front], C.DepthNoise(), np.random.default_rng(0), frame="optical")
    g = rgb.astype(int)
    box = (g[..., 1] > 2 * g[..., 0] + 20) & (g[..., 1] > 2 * g[..., 2] + 20) & np.isfinite(xyz).all(axis=-1)
    assert box.sum() >= 10
    rows, cols = np.nonzero(box)
    assert cols.min() > W / 2 and rows.min() > H / 2
    assert (xyz[box][:, 0] > 0).all() and (xyz[box][:, 1] > 0).all() and (xyz[box][:, 2] > 0).all()
    tf_box = apply(np.linalg.inv(base_from_optical(tf, "front")), MARKER.center)
    assert tf_box[0] > 0 and tf_box[1] > 0
    cx, cy, cz = xyz[H // 2 - 1:H // 2 + 1, W // 2 - 1:W // 2 + 1].reshape(-1, 3).T
    assert (np.abs(cx) < 0.02 * cz).all() and (np.abs(cy) < 0.02 * cz).all() and (cz > 0).all()


@pytest.mark.parametrize("error_m,error_deg", [(0.0, 0.0), (0.015, 0.0), (0.0, 2.5), (0.02, 1.0)])
def test_calibration_error_moves_the_published_camera_link_by_exactly_that(world, error_m, error_deg):
    cams = world.config.cameras
    true_tf = published_tf(world)
    tf = published_tf(world, F.CalibrationError(error_m, error_deg, seed=7))
    directions = []
    for cam in cams:
        true_link = next(matrix_of(t) for t in true_tf.transforms if t.child_frame_id == f"{cam.name}_camera_link")
        link = next(matrix_of(t) for t in tf.transforms if t.child_frame_id == f"{cam.name}_camera_link")
        offset_m = link[:3, 3] - true_link[:3, 3]
        assert np.linalg.norm(offset_m) == pytest.approx(error_m, abs=1e-9)
        dR = link[:3, :3] @ true_link[:3, :3].T
        angle_deg = math.degrees(math.acos(np.clip((np.trace(dR) - 1) / 2, -1, 1)))
        assert angle_deg == pytest.approx(error_deg, abs=1e-5)
        directions.append(offset_m)
        # The optical child transform stays the fixed rotation.
        opt = next(matrix_of(t) for t in tf.transforms if t.child_frame_id == f"{cam.name}_camera_color_optical_frame")
        np.testing.assert_allclose(opt, matrix_of(true_tf.transforms[1]), atol=1e-12)
    if error_m:
        assert not np.allclose(directions[0], directions[1])  # each camera its own error
    # Seeded: the same seed gives the same error, another seed another one.
    again = published_tf(world, F.CalibrationError(error_m, error_deg, seed=7))
    other = published_tf(world, F.CalibrationError(error_m, error_deg, seed=8))
    np.testing.assert_array_equal(matrix_of(again.transforms[0]), matrix_of(tf.transforms[0]))
    if error_m or error_deg:
        assert not np.allclose(matrix_of(other.transforms[0]), matrix_of(tf.transforms[0]))


def test_cloud_streams_topics_and_frames():
    front, left = camera_specs(("front", "left"), W, H)
    assert cloud_streams([front, left]) == [CloudStream("/points", "base_link", (front, left))]
    (one,) = cloud_streams([left], "optical")
    assert (one.topic, one.frame_id, one.cameras) == ("/points", "left_camera_color_optical_frame", (left,))
    both = cloud_streams([front, left], "optical")
    assert [(s.topic, s.frame_id) for s in both] == [("/front/points", "front_camera_color_optical_frame"),
                                                    ("/left/points", "left_camera_color_optical_frame")]


def test_bad_camera_options_are_refused_with_the_reason():
    with pytest.raises(ValueError, match="unknown camera 'back'"):
        camera_specs(("front", "back"))
    with pytest.raises(ValueError, match="distinct"):
        camera_specs(("front", "front"))
    with pytest.raises(ValueError, match="error_m must be finite and >= 0"):
        F.CalibrationError(-0.01, 0.0)
    with pytest.raises(ValueError, match="error_deg must be finite and >= 0"):
        F.CalibrationError(0.0, float("nan"))
    with pytest.raises(ValueError, match="<= 180"):
        F.CalibrationError(0.0, 181.0)
    # The cell refuses before it builds the world (no ROS context needed to get there).
    with pytest.raises(ValueError, match="camera_frame 'camera'"):
        SimCell(None, None, camera_frame="camera")
    with pytest.raises(ValueError, match="needs camera_frame 'optical'"):
        SimCell(None, None, calib_error_m=0.01)
