"""Extra training wordings: disjoint from the held-out evaluation wordings and from the task's
own templates, with the task's placeholders, recorded into the bags, and the same scene for a
seed with either wording set."""
import json
import string

import numpy as np
import pytest

import record_demos
from sim.extra_wordings import EXTRA_TEMPLATES, use_extra_wordings
from sim.heldout import HELDOUT_TEMPLATES
from sim.tasks import COLORS, TASKS, make_task
from sim.world import World


def fields(template: str) -> frozenset:
    return frozenset(f for _, f, _, _ in string.Formatter().parse(template) if f)


def normalised(text: str) -> str:
    return " ".join(text.lower().split())


@pytest.mark.parametrize("name", sorted(TASKS))
def test_extra_wordings_are_new_and_none_is_held_out(name):
    extra = [normalised(t) for t in EXTRA_TEMPLATES[name]]
    assert len(set(extra)) == len(extra) >= 4
    assert not set(extra) & {normalised(t) for t in TASKS[name].templates}, "an extra wording is a template"
    assert not set(extra) & {normalised(t) for t in HELDOUT_TEMPLATES[name]}, "an extra wording is held out"
    want = {fields(t) for t in TASKS[name].templates}
    assert all(fields(t) in want for t in EXTRA_TEMPLATES[name]), name


def possible(templates, episode) -> set:
    colors = episode.get("colors", {})
    kw = {"a": colors.get(episode.get("top")), "b": colors.get(episode.get("bottom"))}
    return {t.format(c=c, **kw) for t in templates for c in set(colors.values()) or {None}}


@pytest.mark.parametrize("name", ["stack_blocks", "open_drawer"])
def test_a_seed_gives_the_same_scene_with_extra_wordings(name):
    plain, extra = World(make_task(name)), World(make_task(name))
    union = TASKS[name].templates + EXTRA_TEMPLATES[name]
    seen = set()
    for seed in range(20, 32):
        use_extra_wordings(extra.task, seed)
        a, b = plain.reset(seed=seed), extra.reset(seed=seed)
        assert b["instruction"] in possible(union, a), (b["instruction"], a)
        seen.add(b["instruction"])
        assert {k: v for k, v in a.items() if k != "instruction"} == \
            {k: v for k, v in b.items() if k != "instruction"}
        np.testing.assert_array_equal(plain.data.qpos, extra.data.qpos)
    assert seen - possible(TASKS[name].templates, a), "no extra wording drawn in 12 episodes"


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
