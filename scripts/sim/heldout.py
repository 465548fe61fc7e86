"""Held-out instruction wordings: paraphrases of each task's instructions that no recorded
demonstration uses (``Task.templates`` are the training wordings; scripts/record_demos.py and
the trainer never read this module). ``scripts/evaluate.py --paraphrases held-out`` instructs
with these, to measure whether the policy follows the meaning rather than the training words.
Placeholders are the task's own (``{c}`` colour; ``{a}`` top and ``{b}`` bottom block)."""
from __future__ import annotations

HELDOUT_TEMPLATES = {
    "pick_place_bowl": (
        "drop the {c} block into the bowl",
        "the {c} cube goes in the bowl",
        "transfer the {c} block to the bowl",
        "put the {c} cube inside the bowl",
        "grab the {c} block and put it in the bowl",
    ),
    "stack_blocks": (
        "set the {a} block on the {b} one",
        "put {a} onto {b}",
        "the {a} cube goes on top of the {b} cube",
        "pile the {a} block onto the {b} block",
        "lay the {a} block on top of the {b} block",
    ),
    "press_button": (
        "press down on the {c} button",
        "tap the {c} button",
        "activate the {c} button",
        "push the button that is {c}",
        "smash the {c} button",
    ),
    "open_drawer": (
        "open the cabinet drawer",
        "pull the handle to open the drawer",
        "drag the drawer out",
        "get the drawer open",
        "slide open the drawer",
    ),
    "pick_any_block": (
        "pick one {c} block up",
        "lift a {c} cube",
        "grab one of the {c} cubes",
        "take any {c} block",
        "raise a {c} block",
    ),
}


def use_heldout(task) -> None:
    """Make ``task`` instruct with its held-out wordings, in turn, one per episode. The scene's
    random draws are unchanged: the training wording is still drawn (and discarded), so the same
    seed gives the same scene with either wording set."""
    task.heldout = HELDOUT_TEMPLATES[task.name]
    task.heldout_next = 0
