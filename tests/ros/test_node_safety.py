"""The node's safety checks end to end: a candidate that fails a check is never published, and
the status names the check. Tightened `safety.*` parameters make every random-weight candidate
fail one specific check."""
from __future__ import annotations

from pathlib import Path

import pytest

import ros_harness as rh

ACTION_TIMEOUT = 40.0


def _params(tmp_path: Path, extra: str) -> Path:
    root = Path(rh.__file__).resolve().parents[1]
    text = (root / "config" / "test.yaml").read_text()
    p = tmp_path / "safety.yaml"
    p.write_text(text.rstrip() + "\n    safety:\n" + "".join(f"      {line}\n" for line in extra.strip().splitlines()))
    return p


@pytest.mark.parametrize(
    "extra, check",
    [
        ("max_step_m: 0.001", "step"),
        # A 3 m clearance: every cloud point (the harness cloud lies in the scene box) is too close.
        ("max_step_m: 10.0\nmax_step_deg: 180.0\ncollision_margin_m: 3.0\ngrasp_radius_m: 0.0\nself_filter_m: 0.0",
         "collision"),
    ],
)
def test_unsafe_candidates_are_not_published_and_status_names_the_check(harness, pdfactor_node, tmp_path, extra, check):
    node = pdfactor_node(_params(tmp_path, extra))
    harness.pubs.start_joint_states(50.0)
    harness.pubs.start_clouds(4.0)
    assert harness.wait_for_subscribers(harness.pubs.instruction, 1, timeout=20)
    harness.pubs.publish_instruction("pick up the red block")
    st = harness.recorder.wait_for_status(lambda s: s.state_name == "rejected" and "no safe candidate" in s.reason,
                                          timeout=ACTION_TIMEOUT)
    assert st is not None, "no rejection status"
    assert f"failed the {check} check" in st.reason, st.reason
    assert harness.recorder.actions == [], "an unsafe action was published"
    node.assert_alive()
