"""The near-to-far head's gradient steps compiled: every step of :func:`pipeline.proprio.online.softmax_regression`
in one call, for the few hundred labelled cells a traverse has.

NumPy's version costs ~16 us a step in call overhead whatever the size (17 array operations): 3-4 ms for the 200
steps of one update on the bundled traverse's 60 labelled cells, where this loop takes 0.75 ms. It costs ~65 ns a
cell and step (three ``exp`` and the d x k products, unvectorised), so NumPy wins beyond ~450 cells:
:func:`pipeline.proprio.online.softmax_regression` takes it up to ``COMPILED_MAX_CELLS``. The same arithmetic in
another order (no BLAS): the weights agree with NumPy's to ~1e-15 relative (a test holds them within 1e-12). No
fastmath: the same inputs give the same bits on every run.
"""

from __future__ import annotations

import numba
import numpy as np

__all__ = ["gradient_steps", "warm_up"]


@numba.njit(cache=True, nogil=True)
def gradient_steps(
    X: np.ndarray,
    weighted_targets: np.ndarray,
    w: np.ndarray,
    coef: np.ndarray,
    intercept: np.ndarray,
    steps: int,
    learning_rate: float,
    l2: float,
) -> None:
    """``steps`` full-batch gradient steps of the weighted soft-target cross-entropy, updating ``coef`` and
    ``intercept`` in place (NumPy's :func:`pipeline.proprio.online.softmax_regression`, its arrays contiguous).

    Parameters
    ----------
    X : (n, d) float64, standardised features (finite)
    weighted_targets : (n, k) float64, the targets times the normalised weights ``w``
    w : (n,) float64, the cell weights, summing to 1
    coef : (d, k) float64, updated in place
    intercept : (k,) float64, updated in place
    steps, learning_rate, l2 : int, float, float
    """
    n, d = X.shape
    k = intercept.shape[0]
    p = np.empty(k)
    grad = np.empty((d, k))
    grad_b = np.empty(k)
    for _ in range(steps):
        grad[:, :] = 0.0
        grad_b[:] = 0.0
        for i in range(n):
            peak = -np.inf
            for c in range(k):
                s = intercept[c]
                for j in range(d):
                    s += X[i, j] * coef[j, c]
                p[c] = s
                peak = max(peak, s)
            total = 0.0
            for c in range(k):
                p[c] = np.exp(p[c] - peak)
                total += p[c]
            scale = w[i] / total
            for c in range(k):
                r = p[c] * scale - weighted_targets[i, c]  # (softmax - targets) * w: d loss / d logit
                grad_b[c] += r
                for j in range(d):
                    grad[j, c] += X[i, j] * r
        for j in range(d):
            for c in range(k):
                coef[j, c] -= learning_rate * (grad[j, c] + l2 * coef[j, c])
        for c in range(k):
            intercept[c] -= learning_rate * grad_b[c]


def warm_up() -> None:
    """Compile (or load from numba's cache) the kernel for the float64 arrays the learner passes."""
    coef, intercept = np.zeros((2, 2)), np.zeros(2)
    gradient_steps(np.ones((3, 2)), np.full((3, 2), 1 / 6), np.full(3, 1 / 3), coef, intercept, 1, 0.5, 0.01)
