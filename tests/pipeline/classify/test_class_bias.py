"""Per-class log offsets fitted for balanced accuracy: they restore a class a model under-calls."""

from __future__ import annotations

import numpy as np

from pipeline.classify.class_bias import apply_class_bias, fit_class_bias


def _under_called(rng: np.random.Generator, n: int = 600) -> tuple[np.ndarray, np.ndarray]:
    """Posteriors of three classes in which class 2's own column is scaled by 0.3 (a model that calls it seldom)."""
    truth = rng.integers(0, 3, n)
    logits = rng.normal(size=(n, 3)) + 2.0 * np.eye(3)[truth]
    p = np.exp(logits) * np.array([1.0, 1.0, 0.3])
    return p / p.sum(1, keepdims=True), truth


def _balanced(post: np.ndarray, truth: np.ndarray) -> float:
    pred = post.argmax(1)
    return float(np.mean([np.mean(pred[truth == c] == c) for c in np.unique(truth)]))


def test_offsets_lift_balanced_accuracy_and_undo_the_scaling():
    post, truth = _under_called(np.random.default_rng(11))
    bias = fit_class_bias(post, truth)
    assert bias[0] == 0.0
    assert bias[2] > 0.6  # ln(1 / 0.3) = 1.2 undoes the scaling; the grid search gets most of it
    assert _balanced(apply_class_bias(post, bias), truth) > _balanced(post, truth) + 0.04
    fresh, fresh_truth = _under_called(np.random.default_rng(12))  # and on patches it did not see
    assert _balanced(apply_class_bias(fresh, bias), fresh_truth) > _balanced(fresh, fresh_truth) + 0.03


def test_one_class_present_gives_no_offsets_and_rows_stay_distributions():
    post, _ = _under_called(np.random.default_rng(1))
    np.testing.assert_array_equal(fit_class_bias(post, np.zeros(len(post), int)), 0.0)
    out = apply_class_bias(post, np.array([0.0, -1.0, 2.0]))
    np.testing.assert_allclose(out.sum(1), 1.0)
    np.testing.assert_allclose(apply_class_bias(post, np.zeros(3)), post, rtol=1e-9)
