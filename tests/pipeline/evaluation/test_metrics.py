"""Tests of pipeline.evaluation.metrics: hand-computed scores, summaries, baseline, ROC, frame statistics, JSON."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from sklearn.metrics import accuracy_score, balanced_accuracy_score

from pipeline.classes import UNKNOWN
from pipeline.evaluation.metrics import (
    majority_baseline,
    method_json,
    roc_curves,
    score_constant,
    score_image,
    successive_frame_statistics,
    summarize,
)

U = UNKNOWN
# image "a": 6 scored patches, 4 right; truth-1 patch 4 abstains (255), counted wrong; two unknown-truth patches
TRUTH_A = np.array([0, 0, 0, 1, 1, 2, U, U], dtype=np.uint8)
PRED_A = np.array([0, 0, 1, 1, U, 2, 0, U], dtype=np.uint8)
# image "b": only class 1, 3 of 4 right
TRUTH_B = np.array([[1, 1], [1, 1]], dtype=np.uint8)
PRED_B = np.array([[1, 1], [1, 0]], dtype=np.uint8)


def scores() -> dict:
    return {
        "a": score_image(TRUTH_A, PRED_A, n_classes=3),
        "b": score_image(TRUTH_B, PRED_B, n_classes=3),
        "empty": score_image(np.full(5, U, np.uint8), np.zeros(5, np.uint8), n_classes=3),
    }


def test_score_image_hand_computed():
    s = score_image(TRUTH_A, PRED_A, n_classes=3)
    assert s.patches == 6
    assert s.accuracy == pytest.approx(4 / 6)
    np.testing.assert_array_equal(s.confusion, [[2, 1, 0], [0, 1, 0], [0, 0, 1]])
    np.testing.assert_array_equal(s.abstained, [0, 1, 0])
    np.testing.assert_allclose(s.per_class_recall, [2 / 3, 1 / 2, 1.0])
    assert s.balanced_accuracy == pytest.approx((2 / 3 + 1 / 2 + 1) / 3)


def test_balanced_accuracy_only_over_present_classes():
    s = score_image(TRUTH_B, PRED_B, n_classes=3)
    assert s.accuracy == pytest.approx(0.75)
    assert np.isnan(s.per_class_recall[0]) and np.isnan(s.per_class_recall[2])
    assert s.per_class_recall[1] == pytest.approx(0.75)
    assert s.balanced_accuracy == pytest.approx(0.75)
    np.testing.assert_array_equal(s.confusion, [[0, 0, 0], [1, 3, 0], [0, 0, 0]])


def test_image_without_known_truth_is_none():
    assert scores()["empty"] is None


def test_summarize_means_std_and_pooled():
    summary = summarize(scores())
    assert summary.images == 2 and summary.patches == 10 and summary.skipped == ("empty",)
    assert summary.mean_accuracy == pytest.approx(17 / 24)
    assert summary.std == pytest.approx(1 / 24)  # population std of (2/3, 3/4)
    assert summary.mean_balanced_accuracy == pytest.approx(53 / 72)
    assert summary.std_balanced_accuracy == pytest.approx(1 / 72)
    np.testing.assert_array_equal(summary.confusion, [[2, 1, 0], [1, 4, 0], [0, 0, 1]])
    assert summary.pooled_accuracy == pytest.approx(0.7)
    np.testing.assert_allclose(summary.per_class_recall, [2 / 3, 4 / 6, 1.0])
    assert summary.pooled_balanced_accuracy == pytest.approx(7 / 9)


def test_summarize_sample_std():
    summary = summarize(scores(), ddof=1)
    assert summary.std == pytest.approx(math.sqrt(2) / 24)
    assert math.isnan(summarize({"b": scores()["b"]}, ddof=1).std)


def test_summarize_rejects_no_scores():
    with pytest.raises(ValueError, match="per_image"):
        summarize({"empty": None})


def test_majority_baseline_and_constant_score():
    assert majority_baseline(np.array([1, 1, 0, U, U, U, 2]), n_classes=3) == 1
    assert majority_baseline(np.array([1, 0]), n_classes=3) == 0  # tie -> lowest id
    s = score_constant(np.array([0, 1, 1, U]), 1, n_classes=3)
    assert s.accuracy == pytest.approx(2 / 3)
    assert s.balanced_accuracy == pytest.approx(0.5)
    with pytest.raises(ValueError, match="train_truth"):
        majority_baseline(np.full(3, U), n_classes=3)


@pytest.mark.parametrize(
    ("truth", "pred", "match"),
    [
        (np.array([0, 1]), np.array([0]), "shape"),
        (np.array([0, 3]), np.array([0, 1]), "truth"),
        (np.array([0, 1]), np.array([0, 7]), "predicted"),
        (np.array([0.0, 1.5]), np.array([0, 1]), "truth"),
    ],
)
def test_score_image_validates(truth, pred, match):
    with pytest.raises(ValueError, match=match):
        score_image(truth, pred, n_classes=3)


def test_score_image_validates_n_classes():
    with pytest.raises(ValueError, match="n_classes"):
        score_image(np.array([0]), np.array([0]), n_classes=0)


@settings(max_examples=40, deadline=None)
@given(st.lists(st.tuples(st.integers(0, 2), st.integers(0, 2)), min_size=1, max_size=40))
def test_agrees_with_sklearn_without_abstention(pairs):
    truth, pred = np.array(pairs).T
    s = score_image(truth, pred, n_classes=3)
    assert s.accuracy == pytest.approx(accuracy_score(truth, pred))
    present = np.unique(truth)
    expected = np.mean([np.mean(pred[truth == c] == c) for c in present])
    assert s.balanced_accuracy == pytest.approx(expected)
    if set(pred) <= set(truth) and len(present) > 1:  # sklearn uses the union of labels; warns on one
        assert s.balanced_accuracy == pytest.approx(balanced_accuracy_score(truth, pred))
    assert s.confusion.sum() + s.abstained.sum() == s.patches == truth.size


def test_roc_curves_hand_computed_and_exclusions():
    truth = np.array([0, 0, 1, 1, U, 1])
    p0 = np.array([0.9, 0.4, 0.6, 0.1, 0.0, np.nan])
    post = np.column_stack([p0, 1 - p0, np.zeros(6)])
    curves = roc_curves(truth, post, n_classes=3)
    assert set(curves) == {0, 1}  # class 2 is absent from the truth
    # class 0: positives {0.9, 0.4} vs negatives {0.6, 0.1}: 3 of 4 pairs ordered right
    assert curves[0].auc == pytest.approx(0.75)
    assert curves[1].auc == pytest.approx(0.75)
    assert curves[0].fpr[0] == 0 and curves[0].tpr[-1] == 1 and curves[0].fpr[-1] == 1
    assert np.all(np.diff(curves[0].fpr) >= 0)


def test_roc_curves_skip_class_without_negatives_and_check_shape():
    curves = roc_curves(np.array([1, 1]), np.array([[0.2, 0.8], [0.4, 0.6]]), n_classes=2)
    assert curves == {}
    with pytest.raises(ValueError, match="posteriors"):
        roc_curves(np.array([0, 1]), np.ones((2, 3)), n_classes=2)


def test_successive_frame_statistics():
    rows = successive_frame_statistics({"static": [0.5, 0.7, np.nan], "confidence": [0.6, 0.6]})
    assert [r.method for r in rows] == ["static", "confidence"]
    assert rows[0].mean == pytest.approx(0.6) and rows[0].std == pytest.approx(0.1) and rows[0].frames == 2
    assert rows[1].std == 0.0
    with pytest.raises(ValueError, match="static"):
        successive_frame_statistics({"static": [49.3]})  # percent, not a fraction


def test_method_json_structure_and_nan_to_null():
    per_image = scores()
    doc = method_json(per_image, summarize(per_image), class_names=("rock", "sand", "mixed"))
    text = json.dumps(doc, allow_nan=False)
    back = json.loads(text)
    assert back["mean_accuracy"] == pytest.approx(17 / 24)
    assert back["pooled_balanced_accuracy"] == pytest.approx(7 / 9)
    assert back["per_class_recall"] == pytest.approx({"rock": 2 / 3, "sand": 2 / 3, "mixed": 1.0})
    assert back["confusion"] == [[2, 1, 0], [1, 4, 0], [0, 0, 1]]
    assert back["per_image"]["b"] == {"accuracy": 0.75, "balanced_accuracy": 0.75, "patches": 4}
    assert back["per_image"]["empty"] == {"accuracy": None, "balanced_accuracy": None, "patches": 0}
    only_b = {"b": per_image["b"]}
    doc_b = method_json(only_b, summarize(only_b))
    assert doc_b["per_class_recall"] == {"0": None, "1": 0.75, "2": None}
    json.dumps(doc_b, allow_nan=False)
