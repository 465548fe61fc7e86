"""Extra training wordings: disjoint from the held-out evaluation wordings and from the task's
own templates, with the task's placeholders, recorded into the bags, and the same scene for a
seed with either wording set."""
import json

import numpy as np
import pytest

import record_demos
from sim.extra_wordings import EXTRA_TEMPLATES, use_extra_wordings
from sim.heldout import HELDOUT_TEMPLATES
from sim.tasks import COLORS, TASKS, make_task
from sim.world import World
from test_heldout import fields, normalised, wordings


@pytest.mark.parametrize("name", sorted(TASKS))
def test_extra_wordings_are_new_and_none_is_held_out(name):
    extra = [normalised(t) for t in EXTRA_TEMPLATES[name]]
    assert len(set(extra)) == len(extra) >= 4
    assert not set(extra) & {normalised(t) for t in TASKS[name].templates}, "an extra wording is a template"
    assert not set(extra) & {normalised(t) for t in HELDOUT_TEMPLATES[name]}, "an extra wording is held out"
    want = {frozenset(fields(t)) for t in TASKS[name].templates}
    assert all(frozenset(fields(t)) in want for t in EXTRA_TEMPLATES[name]), name


@pytest.mark.parametrize("name", ["stack_blocks", "open_drawer"])
def test_a_seed_gives_the_same_scene_with_extra_wordings(name):
    plain, extra = World(make_task(name)), World(make_task(name))
    union = TASKS[name].templates + EXTRA_TEMPLATES[name]
    extra_drawn = 0
    for seed in range(20, 32):
        use_extra_wordings(extra.task, seed)
        a, b = plain.reset(seed=seed), extra.reset(seed=seed)
        assert b["instruction"] in wordings(union, a), (b["instruction"], a)
        extra_drawn += b["instruction"] not in wordings(TASKS[name].templates, a)
        assert {k: v for k, v in a.items() if k != "instruction"} == \
            {k: v for k, v in b.items() if k != "instruction"}
        np.testing.assert_array_equal(plain.data.qpos, extra.data.qpos)
    assert extra_drawn > 0, "no extra wording drawn in 12 episodes"


def test_record_demos_writes_the_extra_wordings(tmp_path):
    out = tmp_path / "demos"
    assert record_demos.main(["--task", "press_button", "--episodes", "3", "--seed", "40",
                              "--wordings", "extra", "--out", str(out)]) == 0
    episodes = json.loads((out / "index.json").read_text())["episodes"]
    union = TASKS["press_button"].templates + EXTRA_TEMPLATES["press_button"]
    for e in episodes:
        assert e["success"], e
        assert any(e["instruction"] == t.format(c=c) for t in union for c in COLORS), e
    with pytest.raises(SystemExit):
        record_demos.main(["--task", "robosuite_lift", "--episodes", "1", "--wordings", "extra",
                           "--out", str(tmp_path / "rs")])
