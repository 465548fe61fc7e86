"""The colour-swap check (does a policy find the named object by its colour or by the layout?):
palette, hue classification and recolouring, and the check itself on recorded sim scenes."""

from __future__ import annotations

import json

import numpy as np
import pytest

from conftest import REPO
from pdfactor_train.colors import (Palette, classify, colour_blob, hsv_to_rgb, instruction_of, policy_predictor,
                                   recolor, rgb_to_hsv, swap_check)
from pdfactor_train.data import KeyframeDataset

SIM_PALETTE = REPO / "config" / "sim_colors.json"


@pytest.fixture(scope="module")
def palette() -> Palette:
    return Palette.load(SIM_PALETTE)


def perm_of(palette: Palette, mapping: dict[str, str]) -> np.ndarray:
    perm = np.arange(len(palette.names))
    for a, b in mapping.items():
        perm[palette.names.index(a)] = palette.names.index(b)
    assert sorted(perm) == list(range(len(perm)))
    return perm


def test_palette_file_is_checked(tmp_path):
    bad = tmp_path / "p.json"
    bad.write_text(json.dumps({"colors": {"red": 0.0, "pink": 0.98}, "hue_tolerance": 0.05}))
    with pytest.raises(ValueError, match="closer than hue_tolerance"):
        Palette.load(bad)
    bad.write_text(json.dumps({"colors": {"red": 0.0, "blue": 0.6}, "hue_tol": 0.05}))
    with pytest.raises(ValueError, match="unknown keys"):
        Palette.load(bad)
    bad.write_text(json.dumps({"colors": {"red": 0.0}}))
    with pytest.raises(ValueError, match="two colours"):
        Palette.load(bad)


def test_recolor_moves_palette_hues_only(palette):
    rgb = np.array([[230, 20, 20], [120, 10, 10],  # red, lit and shaded
                    [128, 128, 128], [210, 180, 140],  # grey, beige table (low saturation)
                    [20, 40, 240]], dtype=np.uint8)  # blue
    h, s, v = rgb_to_hsv(rgb)
    np.testing.assert_array_equal(hsv_to_rgb(h, s, v), rgb)
    assert list(classify(rgb, palette)) == [0, 0, -1, -1, palette.names.index("blue")]
    out = recolor(rgb, palette, perm_of(palette, {"red": "blue", "blue": "red"}))
    assert list(classify(out, palette)) == [palette.names.index("blue")] * 2 + [-1, -1, 0]
    np.testing.assert_array_equal(out[2:4], rgb[2:4])
    h2, s2, v2 = rgb_to_hsv(out)
    np.testing.assert_allclose(s2, s, atol=0.02)  # shading kept: saturation and value
    np.testing.assert_allclose(v2, v, atol=0.01)
    np.testing.assert_array_equal(recolor(rgb, palette, np.arange(6)), rgb)


def test_swap_check_tells_grounding_from_memorising(dataset, palette):
    """The diagnostic's two answers on recorded scenes, with two privileged predictors: one that
    goes to whatever object carries the named colour follows every swap; one that goes where the
    demonstration went (the layout's answer) stays every time. A real network runs through it too."""
    ds = KeyframeDataset(dataset)
    pattern = palette.word_pattern()

    def by_colour(s):
        word = pattern.search(instruction_of(ds, s)).group(1)
        return colour_blob(s, palette, palette.names.index(word))

    rows = swap_check(by_colour, ds, palette)
    assert {r["task"] for r in rows} == {"pick_place_bowl", "press_button"}
    assert all(r["samples"] >= 1 and r["follows"] == 1.0 and r["stays"] == 0.0 for r in rows), rows
    rows = swap_check(lambda s: s.target_position, ds, palette)
    assert all(r["follows"] == 0.0 and r["stays"] == 1.0 for r in rows), rows

    from pdfactor_train.model import PDFactor
    from test_train_loop import small_config
    model = PDFactor(small_config()).eval()
    rows = swap_check(policy_predictor(model, ds, candidates=4, steps=2), ds, palette)
    assert all(0.0 <= r["follows"] + r["stays"] <= 1.0 for r in rows)


