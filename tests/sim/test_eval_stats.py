"""The intervals scripts/evaluate.py reports beside its success rates."""
from __future__ import annotations

import numpy as np
import pytest

import evaluate as E


def test_wilson_interval_known_values():
    # 14 of 25 (56%): the textbook Wilson score interval, z = 1.96
    lo, hi = E.wilson_interval(14, 25)
    assert lo == pytest.approx(0.3707, abs=5e-4) and hi == pytest.approx(0.7334, abs=5e-4)
    # 0 and n successes: not empty, and inside [0, 1] (the normal approximation gives [0, 0])
    lo, hi = E.wilson_interval(0, 25)
    assert lo == 0.0 and hi == pytest.approx(0.1332, abs=5e-4)
    lo, hi = E.wilson_interval(25, 25)
    assert hi == 1.0 and lo == pytest.approx(1 - 0.1332, abs=5e-4)
    assert E.wilson_interval(0, 0) == (0.0, 1.0)


def test_wilson_interval_covers_the_rate_at_95_percent():
    """Simulated coverage: the true rate falls inside ~95% of intervals from 25-episode runs."""
    rng = np.random.default_rng(0)
    for p in (0.2, 0.56, 0.9):
        ks = rng.binomial(25, p, size=4000)
        inside = [lo <= p <= hi for lo, hi in (E.wilson_interval(int(k), 25) for k in ks)]
        assert 0.92 <= np.mean(inside) <= 0.99, (p, np.mean(inside))


def test_mean_rate_interval():
    # five tasks of 25 episodes, the shipped policy's seed-1 run (64.0% mean)
    tasks = [(14, 25), (18, 25), (19, 25), (23, 25), (6, 25)]
    lo, hi = E.mean_rate_interval(tasks)
    rates = np.array([k / n for k, n in tasks])
    se = np.sqrt(np.sum(rates * (1 - rates) / 25)) / 5
    assert lo == pytest.approx(rates.mean() - 1.96 * se, abs=1e-3)
    assert hi == pytest.approx(rates.mean() + 1.96 * se, abs=1e-3)
    assert hi < 0.80  # this run is below the 80% bar beyond its noise
    assert E.mean_rate_interval([(25, 25), (25, 25)]) == (1.0, 1.0)
    assert E.mean_rate_interval([]) == (0.0, 1.0)


def test_evaluation_scenes_that_a_dataset_holds_are_refused(tmp_path):
    import json

    bags = ["demos/press_button_103031", "demos/stack_blocks_1000v2", "/abs/open_drawer_100003"]
    (tmp_path / "manifest.json").write_text(json.dumps({"episodes": [{"bag": b} for b in bags]}))
    assert E.dataset_scenes(tmp_path) == {("press_button", 103031), ("stack_blocks", 1000),
                                          ("open_drawer", 100003)}
    # --seed 1: press_button episode 1 is scene 103031, open_drawer episode 0 is 100003.
    assert E.episode_seed(1, "press_button", 1) == 103031 and E.episode_seed(1, "open_drawer", 0) == 100003
    with pytest.raises(SystemExit, match=r"2 evaluation scene\(s\).*open_drawer 100003, press_button 103031"):
        E.refuse_seen_scenes(["press_button", "open_drawer"], 2, 1, [tmp_path])
    assert E.refuse_seen_scenes(["press_button"], 1, 1, [tmp_path])["dataset_scenes"] == 3
    assert E.refuse_seen_scenes(["press_button", "open_drawer"], 25, 2, [tmp_path])
    (tmp_path / "manifest.json").write_text(json.dumps({"episodes": [{"bag": "my_bag"}]}))
    with pytest.raises(ValueError, match="my_bag"):
        E.dataset_scenes(tmp_path)


def test_adding_tasks_keeps_the_base_tasks_evaluation_scenes():
    """Episode seeds come from each task's fixed seed_index, not its place in the sorted TASKS:
    the five base tasks keep the scenes they had before the harder tasks were added (--seed 1,
    episode 0), and no two tasks share a seed index."""
    from sim.tasks import BASE_TASKS, TASKS

    assert {t: E.episode_seed(1, t, 0) for t in BASE_TASKS} == {
        "open_drawer": 100003, "pick_any_block": 101012, "pick_place_bowl": 102021,
        "press_button": 103030, "stack_blocks": 104039}
    indices = [t.seed_index for t in TASKS.values()]
    assert sorted(indices) == list(range(len(TASKS)))
    assert [TASKS[t].seed_index for t in sorted(BASE_TASKS)] == list(range(5))
    assert len(set(BASE_TASKS)) == 5 and set(BASE_TASKS) <= set(TASKS)


def test_the_demo_runs_the_base_tasks_only():
    """The shipped policy is trained on the five base tasks: scripts/run_demo.sh runs those by
    default, not the harder ones."""
    import re
    from pathlib import Path

    from sim.tasks import BASE_TASKS

    text = (Path(E.ROOT) / "scripts" / "run_demo.sh").read_text()
    default = re.search(r'^TASKS="([^"]*)"', text, re.M)
    assert default and sorted(default[1].split()) == sorted(BASE_TASKS)
