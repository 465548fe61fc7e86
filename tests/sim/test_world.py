"""World geometry and frames: the simulated robot agrees with the UR5e DH model the node uses."""
import numpy as np
import pytest

from sim import kinematics as K
from sim.tasks import make_task
from sim.world import World


@pytest.fixture(scope="module")
def world():
    return World(make_task("pick_place_bowl"))


def test_tcp_site_matches_dh_forward_kinematics(world):
    rng = np.random.default_rng(1)
    for _ in range(50):
        q = rng.uniform(-3.0, 3.0, 6)
        p, R = world.fk_tcp(q)
        T = K.tcp_in_base_link(q)
        assert np.linalg.norm(p - T[:3, 3]) < 1e-9
        assert np.linalg.norm(R - T[:3, :3]) < 1e-9


def test_reference_poses():
    T = K.tcp_in_base_link(K.HOME_Q)
    np.testing.assert_allclose(T[:3, 3], [0.4919, 0.1333, 0.3359], atol=2e-4)
    # Tool pointing straight down at home.
    np.testing.assert_allclose(T[:3, 2], [0, 0, -1], atol=1e-4)
    T2 = K.tcp_in_base_link([0.3, -1.2, 1.4, -1.8, -1.5708, 0.5])
    np.testing.assert_allclose(T2[:3, 3], [0.5772, 0.3181, 0.2321], atol=2e-4)


def test_quaternion_round_trip():
    rng = np.random.default_rng(2)
    for _ in range(100):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        R = K.matrix_from_quat_xyzw(q)
        q2 = K.quat_xyzw_from_matrix(R)
        assert min(np.linalg.norm(q - q2), np.linalg.norm(q + q2)) < 1e-9
        assert q2[3] >= 0


def test_robot_holds_pose_under_gravity_and_tcp_is_between_pads(world):
    world.reset(seed=3)
    world.step(1.0)
    # Servos with gravity compensation: at rest at HOME_Q with negligible error.
    assert np.abs(world.arm_q() - K.HOME_Q).max() < 2e-3
    assert np.abs(world.arm_qd()).max() < 1e-2
    p_sim, _ = world.tcp_pose()
    np.testing.assert_allclose(p_sim, K.tcp_in_base_link(world.arm_q())[:3, 3], atol=1e-6)


def test_tcp_is_midpoint_of_pads_on_a_4cm_grasp(world):

    task = world.task
    world.reset(seed=4)
    kfs = task.expert(world)
    from sim.executor import KeyframeExecutor

    ex = KeyframeExecutor(world)
    for kf in kfs[:2]:  # pregrasp, grasp (closes the gripper)
        ok, why = ex.plan(kf.pos, kf.quat, kf.gripper_open, kf.collision_avoidance)
        assert ok, why
        assert ex.run_until_idle()
    pads = world.data.geom_xpos[world.pad_geoms]
    mid = pads.mean(axis=0)
    p, R = world.tcp_pose()
    # Along the tool axis the pad centres are within 2 mm of the TCP, and centred across.
    d = R.T @ (mid - p)
    assert abs(d[2]) < 2e-3, d
    assert np.linalg.norm(d[:2]) < 3e-3, d
    assert all(world.gripper_touching(task.target))


def test_camera_sees_table_and_objects(world):
    world.reset(seed=5)
    cam = world.config.cameras[0]
    rgb, depth = world.render_rgbd(cam)
    assert rgb.shape == (cam.height, cam.width, 3) and depth.shape == (cam.height, cam.width)
    pts = world.depth_to_points(cam, depth)
    ok = np.isfinite(pts).all(axis=-1)
    assert ok.mean() > 0.9
    # Most of the view is the table top (z = 0) inside its extent.
    on_table = ok & (np.abs(pts[..., 2]) < 2e-3)
    assert on_table.mean() > 0.4


def test_two_cameras_merge_into_one_organized_cloud():
    from sim import cloud as C
    from sim.cell import camera_specs
    from sim.world import WorldConfig

    w = World(make_task("press_button"), WorldConfig(cameras=camera_specs(("front", "left"), 128, 96)))
    w.reset(seed=2)
    xyz, rgb = C.capture(w, w.config.cameras, C.DepthNoise(), np.random.default_rng(0))
    assert xyz.shape == (192, 128, 3) and rgb.shape == (192, 128, 3)
    for half in (xyz[:96], xyz[96:]):
        p = half[np.isfinite(half).all(axis=-1)]
        t = p[(p[:, 0] > 0.3) & (p[:, 0] < 0.8) & (np.abs(p[:, 1]) < 0.3) & (np.abs(p[:, 2]) < 0.01)]
        assert len(t) > 1000 and abs(np.median(t[:, 2])) < 1e-3
    # Both views see the same button cap top (z = 0.03) at the same place in base_link.
    c = w.body_pose(w.task.buttons[0])[0]
    for half in (xyz[:96], xyz[96:]):
        p = half[np.isfinite(half).all(axis=-1)]
        cap = p[(np.linalg.norm(p[:, :2] - c[:2], axis=1) < 0.012) & (p[:, 2] > 0.02)]
        assert len(cap) >= 2 and abs(np.median(cap[:, 2]) - 0.03) < 2e-3
