"""The scripted expert solves every task (pure MuJoCo, no ROS)."""
import numpy as np
import pytest

from sim.expert import run_episode
from sim.tasks import TASKS, make_task
from sim.world import World

EPISODES = 10


@pytest.mark.parametrize("task", sorted(TASKS))
def test_expert_success_rate(task):
    world = World(make_task(task))
    results = [run_episode(world, seed=1000 + s) for s in range(EPISODES)]
    ok = sum(r.success for r in results)
    failures = [(r.seed, r.failure, r.keyframe_log) for r in results if not r.success]
    assert ok / EPISODES >= 0.98, failures
    # Episodes have distinct instructions / layouts (seeded randomisation works).
    assert len({r.instruction for r in results}) > 1 or task == "open_drawer"
    assert all(r.keyframes >= 2 for r in results)


def test_seeding_is_deterministic():
    w = World(make_task("stack_blocks"))
    a = run_episode(w, seed=7)
    pa = w.body_pose("block0")[0]
    b = run_episode(w, seed=7)
    pb = w.body_pose("block0")[0]
    assert a.instruction == b.instruction and a.keyframes == b.keyframes
    assert abs(a.sim_time - b.sim_time) < 1e-9
    assert (abs(pa - pb) < 1e-9).all()


def test_failure_is_detected():
    """The success check is not vacuous: doing nothing fails every task."""
    for name in TASKS:
        w = World(make_task(name))
        w.reset(seed=3)
        w.step(1.0)
        assert not w.task.success(w), name


@pytest.mark.parametrize("task", [n for n, t in sorted(TASKS.items()) if t.n_variants > 1 and n != "open_drawer"])
def test_variants_keep_the_scene_and_name_another_object(task):
    """Task.variant: one seed's layout, colours and template; every variant instructs a
    different object, and the expert solves each one."""
    w = World(make_task(task))
    scenes, instructions, targets = [], set(), set()
    for v in range(w.task.n_variants):
        w.task.variant = v
        ep = w.reset(seed=11)
        scenes.append({b: tuple(w.body_pose(b)[0].round(6)) for b in ep["colors"]})
        instructions.add(ep["instruction"])
        targets.add(tuple(ep[k] for k in ("target", "top", "middle", "bottom", "first", "second", "bowl") if k in ep))
        assert run_episode(w, seed=11, reset=False).success, (task, v)
    assert all(s == scenes[0] for s in scenes[1:])
    assert len(instructions) == len(targets) == w.task.n_variants


def test_drawer_variant_mirrors_the_scene():
    """open_drawer names no object: its variant 1 is the seed's scene mirrored across the xz plane
    (cabinet on the other side, drawer pulled the other way), same instruction, solved by the expert."""
    w = World(make_task("open_drawer"))
    poses, instructions, pulls = [], set(), []
    for v in (0, 1):
        w.task.variant = v
        ep = w.reset(seed=11)
        instructions.add(ep["instruction"])
        p, R = w.body_pose("cabinet")
        poses.append((p.copy(), float(np.arctan2(R[1, 0], R[0, 0]))))
        plan = w.task.expert(w)
        pulls.append(plan[2].pos - plan[1].pos)
        assert run_episode(w, seed=11, reset=False).success, v
    w.task.variant = 0
    (p0, yaw0), (p1, yaw1) = poses
    assert np.allclose(p1, p0 * [1, -1, 1], atol=1e-6) and abs(p0[1]) > 0.1
    assert np.isclose(np.cos(yaw1), np.cos(yaw0), atol=1e-6) and np.isclose(np.sin(yaw1), -np.sin(yaw0), atol=1e-6)
    assert np.allclose(pulls[1], pulls[0] * [1, -1, 1], atol=2e-3) and pulls[0][1] * pulls[1][1] < 0
    assert len(instructions) == 1


def test_the_pose_recorded_while_pressing_presses_the_button_again():
    """A policy learns the press from the arm's measured pose at rest on the button (what
    `pdfactor extract` reads from /joint_states), not from the expert's command. Commanding that
    measured pose must press the button again. The cap used to collide with its own housing (the
    base is welded to the world, so MuJoCo's parent filter does not apply): ~33 N at the 8 mm
    threshold bent the servos back ~6 mm, the measured pose pressed only 7.5 mm and a policy that
    learned it exactly failed (docs/experiments.md, "The button's housing")."""
    from sim.executor import KeyframeExecutor
    from sim.tasks import BUTTON_PRESSED

    w = World(make_task("press_button"))
    for seed in (1000, 1001, 1002):
        w.reset(seed=seed)
        above, press = w.task.expert(w)[:2]
        ex = KeyframeExecutor(w)
        for kf in (above, press):
            ex.plan(kf.pos, kf.quat, kf.gripper_open, kf.collision_avoidance)
            assert ex.run_until_idle()
        measured, _ = w.tcp_pose()
        # The servos give a little against the stop, not centimetres.
        assert 0.0 < measured[2] - press.pos[2] < 0.005, (seed, measured, press.pos)
        w.reset(seed=seed)
        ex = KeyframeExecutor(w)
        ex.plan(above.pos, above.quat, above.gripper_open, above.collision_avoidance)
        assert ex.run_until_idle()
        cap = w.model.jnt_qposadr[w.model.joint(w.task.target + "_press").id]
        ex.plan(measured, press.quat, press.gripper_open, press.collision_avoidance)
        assert ex.run_until_idle()
        w.step(0.3)
        # At least 2 mm past the threshold, held (not only a transient dip).
        assert w.data.qpos[cap] < BUTTON_PRESSED - 0.002, (seed, w.data.qpos[cap])
        w.task.on_step(w)
        assert w.task.success(w), seed


@pytest.mark.parametrize("task", sorted(TASKS))
def test_no_two_expert_states_ask_for_different_next_keyframes(task):
    """The policy sees the cloud and the TCP, not how many keyframes came before. Where the scene
    looks the same again (press_two_buttons: the button springs back), two expert keyframes that
    leave the TCP at the same pose with the gripper the same must be followed by the same target,
    or a policy that imitates them cannot tell which comes next: press_two_buttons' expert used to
    rise after the first press to its approach height, and the trained policy pressed the first
    button again and again. No expert relies on the scene alone to break such a tie."""
    w = World(make_task(task))
    for seed in (1000, 1001, 1002):
        w.reset(seed=seed)
        plan = w.task.expert(w)
        for i in range(len(plan) - 1):
            for j in range(i + 1, len(plan) - 1):
                a, b = plan[i], plan[j]
                same_state = (np.linalg.norm(a.pos - b.pos) < 0.01 and a.gripper_open == b.gripper_open
                              and abs(abs(float(np.dot(a.quat, b.quat))) - 1.0) < 1e-3)
                if same_state:
                    na, nb = plan[i + 1], plan[j + 1]
                    assert np.linalg.norm(na.pos - nb.pos) < 0.01 and na.gripper_open == nb.gripper_open, (
                        seed, a.name, b.name, na.name, nb.name)
