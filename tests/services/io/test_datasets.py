"""The MarsScapes split by sol: its invariants always, its rule against the constant, and against the real labels."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.classes import UNKNOWN
from services.io import datasets
from services.io.datasets import (
    MARSSCAPES_CLASS_PIXELS,
    MARSSCAPES_SOL_SPLIT,
    MARSSCAPES_SPLIT,
    class_pixels,
    sol_folds,
    sol_of,
    sol_split,
)
from tests.synthetic_mars import write_marsscapes

CLASSES = ("rock", "sand", "mixed")


def _dominant(pid: str) -> str:
    return CLASSES[int(np.argmax(MARSSCAPES_CLASS_PIXELS[pid]))]


def test_sol_split_invariants():
    train, test = MARSSCAPES_SOL_SPLIT["train"], MARSSCAPES_SOL_SPLIT["test"]
    assert len(train) == 21 and len(test) == 10
    assert not set(train) & set(test)
    assert sorted(train + test) == sorted(MARSSCAPES_CLASS_PIXELS)  # all 31, once
    assert not {sol_of(p) for p in train} & {sol_of(p) for p in test}  # whole sols
    assert len({sol_of(p) for p in MARSSCAPES_CLASS_PIXELS}) == 28
    for side in (train, test):  # rock-, sand- and gravel-rich (dominant class) panoramas on each side
        assert {_dominant(p) for p in side} == set(CLASSES)
    # the legacy 4/4 split is kept as it was
    assert MARSSCAPES_SPLIT == {
        "train": ("125_1", "340_1", "432_2", "456_1"),
        "test": ("147_1", "388_4", "412_1", "527_1"),
    }
    assert datasets.MARSSCAPES_SPLITS == {"sol": MARSSCAPES_SOL_SPLIT, "legacy": MARSSCAPES_SPLIT}


def test_sol_split_constant_follows_the_rule():
    assert sol_split(MARSSCAPES_CLASS_PIXELS) == MARSSCAPES_SOL_SPLIT
    pixels = np.array([MARSSCAPES_CLASS_PIXELS[p] for p in MARSSCAPES_SOL_SPLIT["test"]]).sum(axis=0)
    total = np.array(list(MARSSCAPES_CLASS_PIXELS.values())).sum(axis=0)
    np.testing.assert_allclose(pixels / total, [0.3320, 0.3331, 0.3333], atol=5e-4)  # rock, sand, mixed


def test_sol_split_rule_on_a_small_case():
    counts = {
        "1_1": (90, 10, 0), "2_1": (80, 20, 0), "2_2": (70, 30, 0),  # rock sols 1, 2
        "3_1": (0, 100, 0), "4_1": (5, 90, 5), "5_1": (0, 95, 5),  # sand sols 3, 4, 5
        "6_1": (0, 10, 90), "7_1": (5, 15, 80),  # mixed sols 6, 7
    }  # fmt: skip
    split = sol_split(counts)
    # one test sol per stratum (2, 3, 2 sols); sol 1 (90 of 250 rock pixels, 1 of 8 panoramas) is nearer a third
    # than sol 2 (150, 2); then sols 3 and 7 (sum of squared relative misses 0.147 against 0.210 for 5 and 7)
    assert split == {"train": ("2_1", "2_2", "4_1", "5_1", "6_1"), "test": ("1_1", "3_1", "7_1")}
    with pytest.raises(ValueError, match="both sides"):
        sol_split({"1_1": (9, 1, 0), "2_1": (0, 9, 1), "3_1": (0, 1, 9)})  # one sol per stratum


def test_sol_folds_keep_sols_whole_and_balance_the_classes():
    train = MARSSCAPES_SOL_SPLIT["train"]
    folds = sol_folds(train, MARSSCAPES_CLASS_PIXELS)
    assert set(folds) == {sol_of(p) for p in train} and len(folds) == 19
    assert folds == sol_folds(tuple(reversed(train)), MARSSCAPES_CLASS_PIXELS)  # the order given does not matter
    # the four rock-richest sols go to four different folds, the two mixed-dominant ones to two
    assert sorted(folds[s] for s in ("125", "401", "412", "438")) == [0, 1, 2, 3]
    assert folds["425"] != folds["515"]
    total = np.array([MARSSCAPES_CLASS_PIXELS[p] for p in train]).sum(axis=0)
    for k in range(4):
        held = [p for p in train if folds[sol_of(p)] == k]
        share = np.array([MARSSCAPES_CLASS_PIXELS[p] for p in held]).sum(axis=0) / total
        assert 5 <= len(held) <= 6 and np.all((share > 0.15) & (share < 0.39)), (k, held, share)
    assert sol_folds(["a", "b_1", "b_2"], {}, n_folds=2) == {"a": 0, "b": 1}


def test_class_pixels_and_sol_of():
    labels = np.array([[0, 0, 1], [2, UNKNOWN, 1]], np.uint8)
    assert class_pixels(labels) == (2, 2, 1)
    assert class_pixels(labels, n_classes=2) == (2, 2)
    assert sol_of("431_2") == "431" and sol_of("plain") == "plain"


def test_roots_and_index_over_two_folders(tmp_path):
    write_marsscapes(tmp_path / "marsscapes", ["125_1"], seed=0)
    write_marsscapes(tmp_path / "marsscapes_more", ["378_1", "431_2"], seed=1)
    roots = datasets.marsscapes_roots(tmp_path)
    assert roots == [tmp_path / "marsscapes", tmp_path / "marsscapes_more"]
    assert datasets.marsscapes_roots(tmp_path / "marsscapes") == [tmp_path / "marsscapes"]
    index = datasets.marsscapes_index(roots)
    assert index == {"125_1": roots[0], "378_1": roots[1], "431_2": roots[1]}
    images = datasets.load_marsscapes_index(index, ["431_2", "125_1"])
    assert [im.id for im in images] == ["431_2", "125_1"] and images[0].labels.shape == (96, 192)
    with pytest.raises(FileNotFoundError, match="527_1"):
        datasets.load_marsscapes_index(index, ["527_1"])
    with pytest.raises(FileNotFoundError, match="neither image/"):
        datasets.marsscapes_roots(tmp_path / "marsscapes" / "semantic")
    write_marsscapes(tmp_path / "marsscapes_more", ["125_1"], seed=2)
    with pytest.raises(ValueError, match="in both"):
        datasets.marsscapes_index(roots)


def test_real_class_pixels_match_the_constant(real_data):
    """The constant (and so the split) is what the rule gives on the real label images."""
    roots = [real_data(name) for name in datasets.MARSSCAPES_SETS]
    counts = datasets.marsscapes_class_pixels(datasets.marsscapes_index(roots))
    assert counts == MARSSCAPES_CLASS_PIXELS
    assert sol_split(counts) == MARSSCAPES_SOL_SPLIT
