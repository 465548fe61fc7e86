"""Held-out instruction wordings: paraphrases of each task's instructions that no recorded
demonstration uses (``Task.templates`` are the training wordings; scripts/record_demos.py and
the trainer never read this module). ``scripts/evaluate.py --paraphrases held-out`` instructs
with these, to measure whether the policy follows the meaning rather than the training words.
Placeholders are the task's own (``{c}`` colour; ``{a}`` top and ``{b}`` bottom block; stack_three's
``{bottom}``, ``{middle}``, ``{top}``; press_two_buttons' ``{first}``, ``{second}``; block_in_named_bowl's
``{c}`` block and ``{d}`` bowl colour; open_named_drawer's ``{drawer}``: top, middle or bottom)."""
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
    "stack_three": (
        "stack {middle} onto {bottom}, and then {top} onto {middle}",
        "make a tower of three: {bottom} first, then {middle}, then {top}",
        "the {middle} block goes on the {bottom} block and the {top} block goes on top of it",
        "pile the {middle} cube on the {bottom} cube and finish with the {top} cube",
        "first set the {middle} block on the {bottom} block, then the {top} block above them",
    ),
    "press_two_buttons": (
        "press {first} first and {second} second",
        "tap the {first} button, after that the {second} button",
        "start with the {first} button, then push the {second} button",
        "push the {second} button after pushing the {first} button",
        "activate the {first} button and afterwards the {second} one",
    ),
    "block_in_named_bowl": (
        "drop the {c} block into the {d} bowl",
        "the {c} cube goes in the {d} bowl",
        "transfer the {c} block to the bowl that is {d}",
        "put the {c} cube inside the {d} bowl",
        "grab the {c} block and put it in the {d} bowl",
    ),
    "open_named_drawer": (
        "open the cabinet's {drawer} drawer",
        "get the {drawer} drawer open",
        "drag the {drawer} drawer out",
        "pull the handle of the {drawer} drawer to open it",
        "slide open the {drawer} drawer",
    ),
}


def use_heldout(task) -> None:
    """Make ``task`` instruct with its held-out wordings, in turn, one per episode. The scene's
    random draws are unchanged: the training wording is still drawn (and discarded), so the same
    seed gives the same scene with either wording set."""
    task.heldout = HELDOUT_TEMPLATES[task.name]
    task.heldout_next = 0
