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
        targets.add(tuple(ep[k] for k in ("target", "top", "bottom") if k in ep))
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
