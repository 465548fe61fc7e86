"""Each task's success check says no to the near misses a policy makes: the wrong block in the
bowl, the blocks stacked the other way round, the wrong button (or two), a drawer not open far
enough, a block of the wrong colour lifted. Each case sets the world's state directly, then the
same state with the instructed object says yes, so a check that always fails cannot pass."""
import mujoco
import numpy as np

from sim.tasks import BLOCK_HALF, BUTTON_PRESSED, DRAWER_OPEN, set_free_pose
from sim.world import World
from sim.tasks import make_task
from sim.expert import run_episode


def settled(world, seconds=0.3):
    mujoco.mj_forward(world.model, world.data)
    world.step(seconds)


def test_only_the_instructed_block_in_the_bowl_counts():
    w = World(make_task("pick_place_bowl"))
    ep = w.reset(seed=21)
    bowl, _ = w.body_pose("bowl")
    other = next(b for b in ep["colors"] if b != ep["target"])
    set_free_pose(w, other, bowl[:2], BLOCK_HALF + 0.01, 0.0)
    settled(w)
    assert not w.task.success(w), "a block of another colour in the bowl"
    set_free_pose(w, ep["target"], bowl[:2] + [0.03, 0.0], BLOCK_HALF + 0.01, 0.0)
    settled(w)
    assert w.task.success(w)


def test_stacking_the_other_way_round_fails():
    w = World(make_task("stack_blocks"))
    ep = w.reset(seed=22)
    top, bottom = ep["top"], ep["bottom"]
    at = w.body_pose(bottom)[0][:2].copy()
    set_free_pose(w, bottom, at, 3 * BLOCK_HALF + 0.002, 0.0)  # the bottom block on ...
    set_free_pose(w, top, at, BLOCK_HALF + 0.001, 0.0)  # ... the top one
    settled(w, 0.5)
    assert not w.task.success(w), "wrong order"
    set_free_pose(w, top, at, 3 * BLOCK_HALF + 0.002, 0.0)
    set_free_pose(w, bottom, at, BLOCK_HALF + 0.001, 0.0)
    settled(w, 0.5)
    assert w.task.success(w)


def press(world, button):
    a = world.model.jnt_qposadr[world.model.joint(button + "_press").id]
    world.data.qpos[a] = BUTTON_PRESSED - 0.002
    world.task.on_step(world)


def test_the_wrong_button_or_two_buttons_fail():
    w = World(make_task("press_button"))
    ep = w.reset(seed=23)
    other = next(b for b in ep["colors"] if b != ep["target"])
    press(w, other)
    assert not w.task.success(w), "the wrong button"
    press(w, ep["target"])
    assert not w.task.success(w), "the right button after a wrong one"
    w.reset(seed=23)
    press(w, ep["target"])
    assert w.task.success(w)


def test_a_drawer_short_of_the_opening_fails():
    w = World(make_task("open_drawer"))
    w.reset(seed=24)
    a = w.task._jadr
    w.data.qpos[a] = DRAWER_OPEN - 0.01
    assert not w.task.success(w)
    w.data.qpos[a] = DRAWER_OPEN + 0.01
    assert w.task.success(w)


def test_lifting_a_block_of_another_colour_fails():
    w = World(make_task("pick_any_block"))
    ep = w.reset(seed=25)
    wrong = next(b for b in ep["colors"] if b not in ep["targets"])
    w.task.choice = wrong  # the expert grasps and lifts this block
    r = run_episode(w, seed=25, reset=False)
    assert w.task.lifted(w, wrong), r.failure
    assert not r.success and not w.task.success(w)
    w.reset(seed=25)
    w.task.choice = ep["targets"][1]
    assert run_episode(w, seed=25, reset=False).success
    assert np.isfinite(w.body_pose(ep["targets"][1])[0]).all()
