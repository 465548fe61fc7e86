"""Extra training wordings: more paraphrases of each task's instructions for demonstrations to be
recorded with (``scripts/record_demos.py --wordings extra``), so that the policy learns more than
the four wordings of ``Task.templates``. Disjoint from the evaluation's held-out wordings (a test
checks it) and written with other verbs and sentence shapes where the language allows, so that
the held-out measurement stays a measurement of wordings the policy never saw. Placeholders are
the task's own (see ``Task.templates``)."""
from __future__ import annotations

import numpy as np

EXTRA_TEMPLATES = {
    "pick_place_bowl": (
        "carry the {c} block over to the bowl",
        "bring the {c} block to the bowl",
        "deposit the {c} block in the bowl",
        "pick the {c} cube up and place it in the bowl",
        "relocate the {c} block into the bowl",
        "take the {c} block and leave it in the bowl",
        "get the {c} block into the bowl",
        "the bowl needs the {c} block",
    ),
    "stack_blocks": (
        "place the {a} block on the {b} block",
        "stack the {a} cube on top of the {b} cube",
        "put the {a} block above the {b} block",
        "move the {a} block onto the {b} block",
        "rest the {a} block on the {b} block",
        "pick up the {a} block and place it on the {b} block",
        "build a stack with the {a} block over the {b} block",
        "{a} block on {b} block",
    ),
    "press_button": (
        "depress the {c} button",
        "click the {c} button",
        "press on the {c} button",
        "poke the {c} button",
        "give the {c} button a push",
        "push the {c} colored button",
        "punch the {c} button",
        "the {c} button, press it",
    ),
    "open_drawer": (
        "open up the drawer",
        "pull open the drawer",
        "draw the drawer out",
        "yank the drawer open",
        "pull the drawer out of the cabinet",
        "extend the drawer",
        "please open the drawer",
        "make the drawer open",
    ),
    "pick_any_block": (
        "pick up one {c} block",
        "lift any {c} block",
        "pick up any of the {c} cubes",
        "grasp a {c} block and lift it",
        "hold up a {c} block",
        "elevate one of the {c} blocks",
        "get a {c} block off the table",
        "lift a block that is {c}",
    ),
    "stack_three": (
        "place the {middle} block on the {bottom} block, then the {top} block on the {middle} block",
        "a tower: {bottom} at the bottom, {middle} in the middle, {top} at the top",
        "put {middle} on {bottom}, then {top} on {middle}",
        "stack the {middle} cube onto the {bottom} cube and the {top} cube onto the {middle} cube",
    ),
    "press_two_buttons": (
        "press the {first} button and after it the {second} button",
        "click the {first} button, then click the {second} button",
        "the {first} button first, then the {second} button",
        "depress the {first} button, next the {second} button",
    ),
    "block_in_named_bowl": (
        "carry the {c} block over to the {d} bowl",
        "bring the {c} block to the {d} bowl",
        "deposit the {c} block in the {d} bowl",
        "get the {c} block into the {d} bowl",
    ),
    "open_named_drawer": (
        "open up the {drawer} drawer",
        "pull open the {drawer} drawer",
        "draw the {drawer} drawer out",
        "please open the {drawer} drawer",
    ),
}


def use_extra_wordings(task, seed: int, variant: int = 0) -> None:
    """Make ``task`` instruct its next episode with a wording drawn from its training templates
    and its extra ones together, by a generator of its own seeded with (``seed``, ``variant``):
    the scene's random draws are unchanged (the template draw from the scene's generator is still
    made and discarded), so a seed gives the same scene with either wording set."""
    task.extra_wordings = EXTRA_TEMPLATES[task.name]
    task.wording_rng = np.random.default_rng([seed, variant, 0x3E77])
