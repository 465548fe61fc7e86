"""The scripted expert solves every task (pure MuJoCo, no ROS)."""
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
