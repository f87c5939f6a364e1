"""The compiled gradient steps of the near-to-far head: NumPy's weights to float64 rounding, in place, on any start."""

from __future__ import annotations

import numpy as np
import pytest

import pipeline.proprio.online as online
from pipeline.proprio.online import COMPILED_MAX_CELLS, softmax_regression


@pytest.mark.parametrize("n", [2, 60, COMPILED_MAX_CELLS])
def test_the_compiled_steps_give_numpys_weights(n, monkeypatch):
    """Soft targets, zero weights among them, a warm start: the kernel's weights are NumPy's within 1e-12 (the same
    sums in another order), and the start is left as it was."""
    rng = np.random.default_rng(n)
    X = rng.normal(size=(n, 6))
    targets = rng.dirichlet(np.ones(3), size=n)
    weights = rng.uniform(0.0, 1.0, n)
    weights[: n // 4] = 0.0
    start = (rng.normal(0, 0.1, (6, 3)), rng.normal(0, 0.1, 3))
    kept = (start[0].copy(), start[1].copy())
    compiled = softmax_regression(X, targets, weights, start=start, steps=200)
    monkeypatch.setattr(online, "COMPILED_MAX_CELLS", -1)  # every size through NumPy
    numpy = softmax_regression(X, targets, weights, start=start, steps=200)
    for a, b in zip(compiled, numpy, strict=True):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-12 * np.abs(b).max())
    assert not np.array_equal(compiled[0], numpy[0]) or n == 2  # really the other path (its rounding differs)
    np.testing.assert_array_equal(start[0], kept[0])
    np.testing.assert_array_equal(start[1], kept[1])
    assert not np.allclose(compiled[0], start[0], atol=1e-3)  # the steps moved the weights


def test_the_same_inputs_give_the_same_bits():
    rng = np.random.default_rng(5)
    X, targets, weights = rng.normal(size=(80, 6)), rng.dirichlet(np.ones(3), size=80), rng.uniform(size=80)
    a = softmax_regression(X, targets, weights)
    b = softmax_regression(X.copy(), targets.copy(), weights.copy())
    assert all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))
