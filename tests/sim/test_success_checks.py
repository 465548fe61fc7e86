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


def stack_at(world, order, xy, start):
    """Blocks ``order`` (bottom first) stacked at ``xy``, every other block back at its
    ``start`` position, let settle."""
    for b, p in start.items():
        if b not in order:
            set_free_pose(world, b, p, BLOCK_HALF + 0.001, 0.0)
    for level, b in enumerate(order):
        set_free_pose(world, b, xy, BLOCK_HALF + 0.001 + level * (2 * BLOCK_HALF + 0.001), 0.0)
    settled(world, 0.5)


def test_stack_three_needs_the_named_order():
    w = World(make_task("stack_three"))
    ep = w.reset(seed=26)
    bottom, middle, top = ep["bottom"], ep["middle"], ep["top"]
    spare = next(b for b in ep["colors"] if b not in (bottom, middle, top))
    start = {b: w.body_pose(b)[0][:2].copy() for b in ep["colors"]}
    at = start[bottom]
    for wrong in ([bottom, top, middle], [middle, bottom, top], [top, middle, bottom]):
        stack_at(w, wrong, at, start)
        assert not w.task.success(w), ("wrong order", wrong)
    stack_at(w, [bottom, middle, spare], at, start)
    assert not w.task.success(w), "the spare block instead of the named top"
    stack_at(w, [bottom, middle], at, start)
    assert not w.task.success(w), "two of three"
    stack_at(w, [bottom, middle, top, spare], at, start)
    assert not w.task.success(w), "the spare block on the tower"
    stack_at(w, [bottom, middle, top], at, start)
    assert w.task.success(w)


def test_two_buttons_in_the_wrong_order_or_with_another_fail():
    w = World(make_task("press_two_buttons"))
    ep = w.reset(seed=27)
    first, second = ep["first"], ep["second"]
    other = next(b for b in ep["colors"] if b not in (first, second))
    press(w, second)
    press(w, first)
    assert not w.task.success(w), "the other order"
    w.reset(seed=27)
    press(w, first)
    assert not w.task.success(w), "only the first"
    press(w, other)
    press(w, second)
    assert not w.task.success(w), "a third button in between"
    w.reset(seed=27)
    press(w, first)
    press(w, second)
    press(w, other)
    assert not w.task.success(w), "a third button after"
    w.reset(seed=27)
    press(w, first)
    press(w, second)
    assert w.task.success(w)


def test_only_the_named_bowl_counts():
    w = World(make_task("block_in_named_bowl"))
    ep = w.reset(seed=28)
    target, bowl = ep["target"], ep["bowl"]
    wrong_bowl = next(b for b in ("bowl0", "bowl1") if b != bowl)
    other = next(b for b in ep["colors"] if b.startswith("block") and b != target)
    start = {b: w.body_pose(b)[0][:2].copy() for b in (target, other)}
    set_free_pose(w, target, w.body_pose(wrong_bowl)[0][:2], BLOCK_HALF + 0.01, 0.0)
    settled(w)
    assert not w.task.success(w), "the named block in the other bowl"
    set_free_pose(w, target, start[target], BLOCK_HALF + 0.001, 0.0)
    set_free_pose(w, other, w.body_pose(bowl)[0][:2], BLOCK_HALF + 0.01, 0.0)
    settled(w)
    assert not w.task.success(w), "another block in the named bowl"
    set_free_pose(w, target, w.body_pose(bowl)[0][:2] + [0.02, 0.0], BLOCK_HALF + 0.01, 0.0)
    set_free_pose(w, other, w.body_pose(wrong_bowl)[0][:2], BLOCK_HALF + 0.01, 0.0)
    settled(w)
    assert not w.task.success(w), "the named block right, another block in the other bowl"
    set_free_pose(w, other, start[other], BLOCK_HALF + 0.001, 0.0)
    settled(w)
    assert w.task.success(w)


def test_the_wrong_drawer_or_two_drawers_fail():
    from sim.tasks import DRAWER_CLOSED_MAX

    w = World(make_task("open_named_drawer"))
    ep = w.reset(seed=29)
    jadr = w.task._jadr
    target = ep["target"]
    others = [d for d in jadr if d != target]
    assert len(others) == 2
    for d in others:
        w.data.qpos[jadr[d]] = DRAWER_OPEN + 0.03
        assert not w.task.success(w), ("the wrong drawer", d)
        w.data.qpos[jadr[d]] = 0.0
    w.data.qpos[jadr[target]] = DRAWER_OPEN - 0.01
    assert not w.task.success(w), "the named drawer short of open"
    w.data.qpos[jadr[target]] = DRAWER_OPEN + 0.01
    assert w.task.success(w)
    w.data.qpos[jadr[others[0]]] = DRAWER_CLOSED_MAX + 0.01
    assert not w.task.success(w), "another drawer opened too"
    w.data.qpos[jadr[others[0]]] = DRAWER_CLOSED_MAX - 0.01
    assert w.task.success(w)


def test_each_drawer_name_is_its_height():
    """open_named_drawer's words mean heights: the top drawer's handle is the highest, the
    bottom's the lowest, whichever lateral slots the episode gave them."""
    w = World(make_task("open_named_drawer"))
    slots = set()
    for seed in range(30, 36):
        ep = w.reset(seed=seed)
        z = {d: w.data.geom_xpos[w.model.geom(d + "_handle").id][2] for d in w.task.drawers}
        assert z["chest_bottom"] < z["chest_middle"] < z["chest_top"]
        assert ep["instruction"].count(ep["target"].split("_")[1]) == 1
        slots.add(tuple(ep["handle_slots"].values()))
    assert len(slots) > 1, "handle slots are shuffled per episode"
