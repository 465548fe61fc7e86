"""The robosuite cell's world (scripts/sim/robosuite_world.py + scripts/robosuite_server.py):
its frames against the project's kinematics, its servo, its clouds, its seeded episodes. Runs
robosuite in its own venv (.venv-robosuite); skips without it unless PDFACTOR_REQUIRE_ROBOSUITE
is set (scripts/test.sh sets it), which makes that a failure."""
from __future__ import annotations

import json
import os

import numpy as np
import pytest

import sim  # noqa: F401  (MUJOCO_GL before mujoco)
from sim import kinematics as K
from sim.robosuite_world import RobosuiteWorld, robosuite_python

TABLE_TOP_Z = 0.8 - 0.912  # robosuite's table top (world z 0.8) below the robot's base (0.912)


def _need_robosuite():
    if not robosuite_python().exists():
        msg = f"{robosuite_python()} missing (scripts/setup.sh installs it)"
        if os.environ.get("PDFACTOR_REQUIRE_ROBOSUITE"):
            pytest.fail(msg)
        pytest.skip(msg)


def _world(task: str):
    """A RobosuiteWorld for ``task`` (seed 0), closed when the module's tests are done."""
    _need_robosuite()
    w = RobosuiteWorld(task, seed=0)
    yield w
    w.close()


@pytest.fixture(scope="module")
def lift():
    yield from _world("robosuite_lift")


def test_tool0_is_the_ur5e_kinematics_at_random_configurations(lift):
    """base_link = robosuite's robot0_base, joint zeros the UR's: tool0 = Rz(pi)·DH(q). robosuite's
    link offsets are the UR5e's rounded to the millimetre (0.163 for 0.1625, 0.392 for 0.3922),
    hence the few millimetres; a wrong base turn or joint offset would be decimetres off."""
    rng = np.random.default_rng(7)
    pos_err, rot_err = [], []
    for _ in range(40):
        q = rng.uniform(-np.pi, np.pi, 6)
        q[2] = rng.uniform(-2.8, 2.8)
        lift.set_arm(q)
        p, R = lift.tool0_pose()
        T = K.tool0_in_base_link(q)
        pos_err.append(np.linalg.norm(p - T[:3, 3]))
        rot_err.append(np.degrees(K.rotation_angle(R, T[:3, :3])))
    assert max(pos_err) < 0.003, f"tool0 up to {1e3 * max(pos_err):.2f} mm from the UR5e's FK"
    assert max(rot_err) < 0.01, f"tool0 up to {max(rot_err):.4f} deg from the UR5e's FK"
    p, R = lift.tcp_pose()
    T = K.tcp_in_base_link(q)
    assert np.linalg.norm(p - T[:3, 3]) < 0.003
    # The fingers close along tool0's x axis (the project's convention; robosuite's own mount
    # has them along y, the server turns the adapter).
    left, right = lift.finger_positions()
    axis_in_tool0 = R.T @ (right - left)
    assert abs(axis_in_tool0[0]) > 0.1 and np.abs(axis_in_tool0[1:]).max() < 0.01, axis_in_tool0


def test_the_servo_follows_a_joint_move_and_holds_against_gravity(lift):
    lift.reset(seed=0)
    q0 = lift.arm_q()
    target = q0 + np.array([0.3, -0.2, 0.25, 0.1, 0.3, -0.4])
    lift.controller.move_through([target])
    lift.step(3.0)
    assert np.abs(lift.arm_q() - target).max() < 2e-3, lift.arm_q() - target
    assert np.abs(lift.arm_qd()).max() < 1e-2
    # The forearm stretched out: the computed-torque law carries gravity, no sag while holding.
    stretched = np.array([0.0, -0.6, 0.3, -1.2, -1.57, 0.0])
    lift.controller.move_through([stretched])
    lift.step(4.0)
    before = lift.arm_q()
    lift.step(1.0)
    assert np.abs(lift.arm_q() - stretched).max() < 2e-3
    assert np.abs(lift.arm_q() - before).max() < 1e-4
    assert np.abs(lift.arm_effort()).max() > 1.0  # holding takes torque
    lift.controller.set_gripper_target(K.GRIPPER_CLOSED)
    lift.step(1.0)
    closed = lift.finger_q()
    lift.controller.set_gripper_target(K.GRIPPER_OPEN)
    lift.step(1.0)
    assert closed > 0.4 and lift.finger_q() < 0.05, (closed, lift.finger_q())


def test_the_cloud_puts_the_table_and_the_cube_where_they_are_in_base_link(lift):
    lift.reset(seed=3)
    cube = lift.object_pose("cube")[0]
    cam = lift.config.cameras[0]
    rgb, depth = lift.render_rgbd(cam)
    assert rgb.shape == (cam.height, cam.width, 3) and depth.shape == (cam.height, cam.width)
    pts = lift.depth_to_points(cam, depth).reshape(-1, 3)
    pts = pts[np.isfinite(pts).all(axis=1)]
    d_xy = np.linalg.norm(pts[:, :2] - cube[:2], axis=1)
    on_table = pts[(d_xy > 0.08) & (np.abs(pts[:, 1]) < 0.3) & (pts[:, 0] > 0.3) & (pts[:, 0] < 0.85)]
    assert len(on_table) > 500
    assert abs(lift.table_z - TABLE_TOP_Z) < 1e-9
    assert abs(np.median(on_table[:, 2]) - TABLE_TOP_Z) < 0.002, np.median(on_table[:, 2])
    on_cube = pts[d_xy < 0.01]
    assert len(on_cube) >= 3, "the camera does not see the cube"
    # The cube's top face (half size 2.0-2.2 cm) above its centre.
    top = np.max(on_cube[:, 2]) - cube[2]
    assert 0.017 < top < 0.025, top


def test_episodes_are_seeded(lift):
    ep_a = lift.reset(seed=11)
    q_a = lift.arm_q()
    ep_b = lift.reset(seed=12)
    ep_c = lift.reset(seed=11)
    a, b, c = (e["objects"]["cube"] for e in (ep_a, ep_b, ep_c))
    assert np.allclose(a, c, atol=1e-9) and np.allclose(q_a, lift.arm_q(), atol=1e-9)
    assert ep_a["instruction"] == ep_c["instruction"] and ep_a["instruction"] in lift.task.templates
    assert np.linalg.norm(np.subtract(a, b)) > 1e-3
    # Nothing lifted: robosuite's own check says no.
    assert lift.success() is False


def test_a_bad_task_or_camera_is_a_clear_error():
    _need_robosuite()
    with pytest.raises(ValueError, match="robosuite cameras must be among"):
        RobosuiteWorld("robosuite_lift", cameras=("robot0_eye_in_hand",))
    with pytest.raises(ValueError, match="unknown robosuite task 'Lifting'"):
        RobosuiteWorld("Lifting")
    from sim.robosuite_world import RobosuiteError

    with pytest.raises(RobosuiteError, match="not found: run scripts/setup.sh"):
        RobosuiteWorld("robosuite_lift", python=robosuite_python().parent / "no-such-python")


def test_ik_reaches_the_expert_keyframes_on_the_ur5e_kinematics(lift):
    lift.reset(seed=5)
    q = lift.arm_q()
    for kf in lift.task.expert(lift):
        R = K.matrix_from_quat_xyzw(kf.quat)
        q, ok = lift.ik(kf.pos, R, q)
        assert ok, kf
        p, Rq = lift.fk_tcp(q)
        assert np.linalg.norm(p - kf.pos) < 1e-4 and K.rotation_angle(Rq, R) < 1e-4
    _, ok = lift.ik([2.0, 0.0, 0.0], K.top_down(0.0), lift.arm_q())  # out of reach
    assert not ok


def test_record_demos_records_a_robosuite_expert_episode(tmp_path):
    """record_demos.py --task robosuite_lift: the expert in the loop of robosuite's physics
    (direct execution by the UR5e kinematics), the cloud in agentview's optical frame."""
    _need_robosuite()
    import record_demos as R

    assert R.main(["--task", "robosuite_lift", "--episodes", "1", "--seed", "1000", "--out", str(tmp_path),
                   "--camera-frame", "optical"]) == 0
    (e,) = json.loads((tmp_path / "index.json").read_text())["episodes"]
    assert e["success"] and e["cameras"] == ["agentview"] and e["bag"] == "robosuite_lift_1000"
    assert e["counts"]["/tf_static"] == 1 and e["counts"]["/expert/keyframe"] == 3 and e["counts"]["/points"] >= 10
    assert e["instruction"] in R.ROBOSUITE_TASKS["robosuite_lift"].templates


# PickPlace's bins: robosuite's bin1 at world (0.1, -0.25), bin2 at (0.1, 0.28), each floor box's
# top at world z 0.82; the robot's base at (-0.5, -0.1, 0.912) in that arena.
BIN1_IN_BASE = (0.6, -0.15, 0.82 - 0.912)
BIN2_IN_BASE = (0.6, 0.38, 0.82 - 0.912)


@pytest.fixture(scope="module")
def can():
    yield from _world("robosuite_pick_place_can")


def test_pick_place_can_bins_are_where_the_cloud_sees_them(can):
    """The bins the expert plans with (the server reads them from robosuite's model) are where
    the camera sees their floors; the can's target quadrant lies in bin2."""
    can.reset(seed=4)
    b1, b2 = can.bins["bin1"], can.bins["bin2"]
    assert np.allclose(b1["floor_top"], BIN1_IN_BASE, atol=1e-6)
    assert np.allclose(b2["floor_top"], BIN2_IN_BASE, atol=1e-6)
    assert abs(can.table_z - BIN1_IN_BASE[2]) < 1e-6, "the objects stand on bin1's floor"
    for b in (b1, b2):
        assert np.allclose(b["inner_half"], [0.19, 0.24]) and abs(b["wall_top_z"] - (0.9 - 0.912)) < 1e-6, b
    cam = can.config.cameras[0]
    pts = can.depth_to_points(cam, can.render_rgbd(cam)[1]).reshape(-1, 3)
    pts = pts[np.isfinite(pts).all(axis=1)]
    p_can = can.object_pose("Can")[0]
    for b in (b1, b2):
        c = np.asarray(b["floor_top"])
        inside = np.all(np.abs(pts[:, :2] - c[:2]) < np.asarray(b["inner_half"]) - 0.03, axis=1)
        # Over the floor's footprint the camera sees the floor, the ghost markers in bin2 and,
        # between the legs, the ground under the bins.
        over = pts[inside & (np.linalg.norm(pts[:, :2] - p_can[:2], axis=1) > 0.06)]
        floor = over[np.abs(over[:, 2] - c[2]) < 0.01]
        assert len(floor) > 200 and abs(np.median(floor[:, 2]) - c[2]) < 0.002, (len(floor), len(over))
    near_can = pts[np.linalg.norm(pts[:, :2] - p_can[:2], axis=1) < 0.02]
    assert len(near_can) >= 3 and 0.03 < near_can[:, 2].max() - p_can[2] < 0.045, "the can's top 4 cm above its origin"
    t = np.asarray(can.bins["targets"]["Can"])
    assert np.all(np.abs(t[:2] - BIN2_IN_BASE[:2]) < np.asarray(b2["inner_half"])), t


def test_pick_place_can_expert_grasps_clear_of_the_walls_and_releases_in_the_quadrant(can):
    task = can.task
    for seed in (1, 2, 3, 5):
        can.reset(seed=seed)
        kfs = task.expert(can)
        assert [k.name for k in kfs] == ["pregrasp", "grasp", "lift", "above", "release", "retreat"]
        q = can.arm_q()
        for kf in kfs:
            q, ok = can.ik(kf.pos, K.matrix_from_quat_xyzw(kf.quat), q)
            assert ok, (seed, kf)
        grasp, release = kfs[1], kfs[4]
        yaw = K.yaw_of_top_down(K.matrix_from_quat_xyzw(grasp.quat))
        b1 = can.bins["bin1"]
        assert task.wall_clearance(grasp.pos[:2], yaw, b1["floor_top"][:2], b1["inner_half"]) > 0.01, seed
        t, half = np.asarray(can.bins["targets"]["Can"]), np.asarray(can.bins["quadrant_half"])
        assert np.all(np.abs(release.pos[:2] - t[:2]) <= half - task.RELEASE_MARGIN_M + 1e-9), (seed, release.pos)
        assert release.gripper_open and not kfs[3].gripper_open
