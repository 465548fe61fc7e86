"""Held-out instruction wordings: enough per task, none of them a training wording, the task's
own placeholders, and the same scene for a seed whichever wording set instructs it."""
import re
import string
from pathlib import Path

import numpy as np
import pytest

from sim.heldout import HELDOUT_TEMPLATES, use_heldout
from sim.tasks import TASKS, make_task
from sim.world import World

ROOT = Path(__file__).resolve().parents[2]


def fields(template: str) -> set:
    return {f for _, f, _, _ in string.Formatter().parse(template) if f}


def normalised(text: str) -> str:
    return re.sub(r"\s+", " ", text.strip().lower())


@pytest.mark.parametrize("name", sorted(TASKS))
def test_every_task_has_five_heldout_wordings_disjoint_from_training(name):
    task = TASKS[name]
    heldout = HELDOUT_TEMPLATES[name]
    assert len(set(heldout)) >= 5
    training = {normalised(t) for t in task.templates}
    assert not training & {normalised(t) for t in heldout}, "a held-out wording is a training one"
    want = {frozenset(fields(t)) for t in task.templates}
    assert len(want) == 1 and all(frozenset(fields(t)) in want for t in heldout), name


def test_nothing_that_records_or_trains_reads_the_heldout_wordings():
    readers = [ROOT / "scripts" / "record_demos.py", *sorted((ROOT / "scripts" / "pdfactor_train").rglob("*.py"))]
    assert len(readers) > 3
    for f in readers:
        assert "heldout" not in f.read_text(), f


def wordings(templates, episode) -> set:
    """Every instruction the templates give for this episode's objects."""
    colors = episode.get("colors", {})
    kw = {"a": colors.get(episode.get("top")), "b": colors.get(episode.get("bottom"))}
    return {t.format(c=c, **kw) for t in templates for c in set(colors.values()) or {None}}


@pytest.mark.parametrize("name", ["stack_blocks", "open_drawer"])
def test_a_seed_gives_the_same_scene_with_heldout_wordings(name):
    plain, heldout = World(make_task(name)), World(make_task(name))
    use_heldout(heldout.task)
    seen = set()
    for seed in (11, 12, 13):
        a, b = plain.reset(seed=seed), heldout.reset(seed=seed)
        assert a["instruction"] in wordings(TASKS[name].templates, a)
        assert b["instruction"] in wordings(HELDOUT_TEMPLATES[name], a), (b["instruction"], a)
        seen.add(b["instruction"])
        assert {k: v for k, v in a.items() if k != "instruction"} == \
            {k: v for k, v in b.items() if k != "instruction"}
        np.testing.assert_array_equal(plain.data.qpos, heldout.data.qpos)
    assert len(seen) == 3, "the held-out wordings are used in turn"
