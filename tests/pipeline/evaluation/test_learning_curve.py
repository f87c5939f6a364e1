"""Learning-curve draws (seeded, every class present, distinct) and their scoring and summary over draws."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.classes import MARS, UNKNOWN
from pipeline.evaluation.experiment import LabelledFrame, MethodPredictions, mars_protocol
from pipeline.evaluation.learning_curve import (
    class_patches,
    curve_summary,
    draw_training_sets,
    learning_curve,
    point_json,
)

PATCHES = {
    "a": np.array([50, 50, 50]),
    "b": np.array([0, 80, 20]),
    "c": np.array([40, 60, 0]),
    "d": np.array([0, 90, 9]),
    "e": np.array([30, 30, 30]),
}


def test_draws_are_seeded_distinct_and_hold_every_class():
    sets = draw_training_sets(PATCHES, sizes=(1, 2, 0), draws=3, seed=0)
    again = draw_training_sets(PATCHES, sizes=(1, 2, 0), draws=3, seed=0)
    assert sets == again
    singles = [ids for n, _, ids in sets if n == 1]
    # only a and e hold >= 10 patches of every class alone: two distinct draws, the third left out
    assert sorted(singles) == [("a",), ("e",)]
    pairs = [ids for n, _, ids in sets if n == 2]
    assert len(pairs) == 3 and len(set(pairs)) == 3
    for ids in pairs:
        assert np.all(sum(PATCHES[i] for i in ids) >= 10)
    assert sets[-1] == (5, 0, ("a", "b", "c", "d", "e"))  # all = one draw, in the given order
    # a size's draws do not depend on the other sizes asked for
    assert [s for s in draw_training_sets(PATCHES, sizes=(2,), draws=3, seed=0)] == [s for s in sets if s[0] == 2]
    assert draw_training_sets(PATCHES, sizes=(2,), draws=3, seed=1) != [s for s in sets if s[0] == 2]


def test_class_patches_follow_the_protocol():
    labels = np.full((32, 48), 1, np.uint8)  # 2 x 3 patches of 16 px: sand ...
    labels[:16, :16] = 0  # ... one rock patch
    labels[16:, 32:] = UNKNOWN  # one unknown patch
    frame = LabelledFrame("x", np.zeros((32, 48, 3), np.uint8), labels)
    assert class_patches(frame, mars_protocol(["rock", "sand", "mixed"], MARS), 16).tolist() == [1, 4, 0]
    assert class_patches(frame, mars_protocol(["rock", "sand"], MARS), 16).tolist() == [1, 4]


def test_learning_curve_scores_each_draw_and_summarises_over_draws():
    truth = np.array([0, 0, 1, 1, 2, 2], np.uint8)

    def fit_predict(ids):
        mp = MethodPredictions(("rock", "sand", "mixed"))
        good = len(ids)  # more training images: more right (1 -> 2 of 6 right, 2 -> 4, 5 -> 6 of 6)
        pred = truth.copy()
        pred[: max(0, 6 - 2 * good)] = 2
        mp.add("t/0", truth, pred, None)
        return {"m": mp}

    subsets = [(1, 0, ("a",)), (1, 1, ("e",)), (2, 0, ("a", "b")), (5, 0, tuple("abcde"))]
    points = learning_curve(subsets, fit_predict, ["m"])
    assert [p.n_train for p in points] == [1, 1, 2, 5]
    assert points[0].mean_balanced_accuracy == pytest.approx(1 / 3)  # rock 0, sand 0, mixed 1
    assert points[2].pooled_balanced_accuracy == pytest.approx(2 / 3)
    assert points[3].per_class_recall == (1.0, 1.0, 1.0)
    summary = curve_summary(points)["m"]
    assert [r["n_train"] for r in summary] == [1, 2, 5] and [r["draws"] for r in summary] == [2, 1, 1]
    assert summary[0]["mean_balanced_accuracy"] == pytest.approx(1 / 3) and summary[0]["std_over_draws"] == 0.0
    assert point_json(points[0])["train"] == ["a"]
    with pytest.raises(KeyError, match="other"):
        learning_curve(subsets[:1], fit_predict, ["m", "other"])
