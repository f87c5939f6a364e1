"""Near-to-far learning (thesis §5.2): the wheels label the cells the cameras saw, and a remote classifier learns.

The thesis's future work [1]_, in the manner of self-supervised terrain classification [2]_. The learner keeps, per
ground cell, the mean of the patch features the cameras measured there (bounded: the oldest cells are forgotten first).
When a wheel crosses a cell it has seen, the proprioceptive classifier's posterior and confidence label it (several
crossings: their confidence-weighted mean). :meth:`NearToFarLearner.update` then fits a softmax (multinomial logistic)
head on every labelled cell: soft targets (the wheels' posterior), each cell weighted by the wheels' mean confidence,
features standardised by the statistics of all the cells seen, a fixed number of full-batch gradient steps from the
previous weights (warm start, L2 0.01). Each update makes a new, numbered model version; the same inputs in the same
order give the same weights bit for bit (no randomness, float64, a fixed order by cell).

scikit-learn's logistic regression takes hard labels and no warm start from given weights with soft targets: the
head is these few lines of NumPy (compiled for the few hundred cells of a traverse:
:mod:`pipeline.proprio.softmax_kernel`); a test checks that on hard labels it agrees with ``LogisticRegression``.

References
----------
.. [1] Halatci, L. (2006). Vision-based terrain classification and classifier fusion for planetary exploration rovers.
   S.M. thesis, Department of Mechanical Engineering, Massachusetts Institute of Technology. §5.2.
.. [2] Brooks, C. A., & Iagnemma, K. (2012). Self-supervised terrain classification for planetary surface exploration
   rovers. Journal of Field Robotics, 29(3).
"""

from __future__ import annotations

import numpy as np

from pipeline.features.patches import cell_keys
from pipeline.proprio.softmax_kernel import gradient_steps

__all__ = ["FAR_FIELD_M", "NearToFarLearner", "softmax_regression"]

COMPILED_MAX_CELLS = 400
"""Up to this many labelled cells an update runs its steps in the compiled kernel
(:mod:`pipeline.proprio.softmax_kernel`: 0.75 vs 4.3 ms at 60 cells, 6.8 vs 6.2 at 500), beyond it in NumPy (whose
vectorised ``exp`` then wins)."""
FAR_FIELD_M = (4.0, 8.0)
"""Distances from the rover (m) of the far field whose accuracy near-to-far learning is judged by."""


def _softmax(z: np.ndarray) -> np.ndarray:
    z = z - z.max(axis=1, keepdims=True)
    e = np.exp(z)
    return e / e.sum(axis=1, keepdims=True)


def softmax_regression(
    X: np.ndarray,
    targets: np.ndarray,
    weights: np.ndarray,
    *,
    start: tuple[np.ndarray, np.ndarray] | None = None,
    steps: int = 200,
    learning_rate: float = 0.5,
    l2: float = 0.01,
) -> tuple[np.ndarray, np.ndarray]:
    """Full-batch gradient descent on the weighted soft-target cross-entropy of a softmax head.

    Parameters
    ----------
    X : (n, d) float, standardised features
    targets : (n, k) float, rows summing to 1 (the wheels' posteriors)
    weights : (n,) float >= 0 (the wheels' confidences)
    start : ((d, k), (k,)), optional
        Weights to continue from (the previous version); zeros otherwise.
    steps, learning_rate, l2 : int, float, float

    Returns
    -------
    coef : (d, k) float64
    intercept : (k,) float64
    """
    n, d = X.shape
    k = targets.shape[1]
    coef, intercept = (np.zeros((d, k)), np.zeros(k)) if start is None else (start[0].copy(), start[1].copy())
    w = weights / max(weights.sum(), 1e-12)
    if n <= COMPILED_MAX_CELLS:  # few cells: NumPy's per-call overhead is the cost; one compiled call does all steps
        coef, intercept = np.ascontiguousarray(coef, np.float64), np.ascontiguousarray(intercept, np.float64)
        X, w = np.ascontiguousarray(X, np.float64), np.ascontiguousarray(w, np.float64)
        weighted = np.ascontiguousarray(targets * w[:, None], np.float64)
        gradient_steps(X, weighted, w, coef, intercept, int(steps), float(learning_rate), float(l2))
        return coef, intercept
    # class-major (k, n) arrays: the softmax's max and sum over the k classes are then k - 1 whole-row operations,
    # not reductions along a short axis (2-3x faster a step; the same values to ~1e-16)
    xt = np.ascontiguousarray(X.T)
    weighted_targets = np.ascontiguousarray(targets.T) * w
    residual, peak, total = np.empty((k, n)), np.empty(n), np.empty(n)
    for _ in range(steps):
        np.matmul(coef.T, xt, out=residual)
        residual += intercept[:, None]
        np.max(residual, axis=0, out=peak)
        residual -= peak
        np.exp(residual, out=residual)
        np.sum(residual, axis=0, out=total)
        np.divide(w, total, out=total)  # the sum is >= 1 (the peak's exp): no division by zero
        residual *= total
        residual -= weighted_targets  # (softmax - targets) * w: d loss / d logits
        coef -= learning_rate * (xt @ residual.T + l2 * coef)
        intercept -= learning_rate * residual.sum(axis=1)
    return coef, intercept


class NearToFarLearner:
    """What the cameras saw, what the wheels felt, and the remote head learned from them (module docstring).

    The cells' features are arrays (a row per remembered cell, found through the sorted cell keys), so a frame's
    ~1,000 patches go in with a few vectorised operations.

    Parameters
    ----------
    n_classes : int
    max_cells : int
        Cells remembered (those seen longest ago are forgotten first; among them the lower cell key).
    steps : int
        Gradient steps per update.
    """

    def __init__(self, n_classes: int, *, max_cells: int = 50_000, steps: int = 200) -> None:
        if n_classes < 2:
            raise ValueError(f"n_classes must be >= 2, got {n_classes}")
        self.n_classes = n_classes
        self.max_cells = max_cells
        self.steps = steps
        self._keys = np.zeros(0, np.int64)  # sorted keys of the remembered cells
        self._rows = np.zeros(0, np.int64)  # the row of each sorted key
        # per row, the first self._n in use (the arrays grow by doubling, not by a copy every frame):
        self._n = 0
        self._row_keys = np.zeros(0, np.int64)  # the cell's key
        self._sums: np.ndarray | None = None  # (rows, d) sum of the patch features seen in the cell
        self._counts = np.zeros(0, np.int64)
        self._seen_at = np.zeros(0, np.int64)  # the observe() call that last saw the cell
        self._frames = 0
        # cell key -> (sum of confidence x posterior, sum of confidence, crossings)
        self._labels: dict[int, tuple[np.ndarray, float, int]] = {}
        self.version = 0
        self.coef_: np.ndarray | None = None
        self.intercept_: np.ndarray | None = None
        self.mean_: np.ndarray | None = None
        self.scale_: np.ndarray | None = None

    @property
    def n_seen(self) -> int:
        """Cells whose features are remembered."""
        return len(self._keys)

    @property
    def n_labelled(self) -> int:
        """Remembered cells a wheel has labelled."""
        return len(self._labels)  # a forgotten cell's label goes with it

    def _rows_of(self, keys: np.ndarray) -> np.ndarray:
        """The row of each key (n,), -1 where the cell is not remembered."""
        if not len(self._keys):
            return np.full(len(keys), -1, np.int64)
        pos = np.minimum(np.searchsorted(self._keys, keys), len(self._keys) - 1)
        return np.where(self._keys[pos] == keys, self._rows[pos], -1)

    def features_of(self, cell: tuple[int, int]) -> np.ndarray | None:
        """The mean patch feature (d,) the cameras measured in ``cell``; None when it is not remembered."""
        row = int(self._rows_of(cell_keys(np.array(cell)))[0])
        return None if row < 0 else self._sums[row] / self._counts[row]

    def observe(self, cells: np.ndarray, features: np.ndarray) -> None:
        """Add one frame's patch features (n, d) of the world cells (n, 2); rows that are not finite are skipped."""
        cells, features = np.asarray(cells), np.asarray(features, dtype=np.float64)
        if cells.ndim != 2 or cells.shape[1] != 2 or features.ndim != 2 or len(features) != len(cells):
            raise ValueError(f"cells (n, 2) and features (n, d) must match, got {cells.shape} and {features.shape}")
        if self._sums is not None and features.shape[1] != self._sums.shape[1]:
            raise ValueError(f"features have {features.shape[1]} columns, the cells seen so far {self._sums.shape[1]}")
        ok = np.isfinite(features).all(axis=1)
        keys, features = cell_keys(cells[ok]), features[ok]
        if self._sums is None:
            self._sums = np.zeros((0, features.shape[1]))
        unique, inverse = np.unique(keys, return_inverse=True)
        rows = self._rows_of(unique)
        new = rows < 0
        rows[new] = self._n + np.arange(int(new.sum()))
        at = np.searchsorted(self._keys, unique[new])  # new keys are sorted: one insert keeps the index sorted
        self._keys, self._rows = np.insert(self._keys, at, unique[new]), np.insert(self._rows, at, rows[new])
        self._add_rows(unique[new])
        rows = rows[inverse]
        np.add.at(self._sums, rows, features)  # in patch order: the sums of adding them one by one
        np.add.at(self._counts, rows, 1)
        self._seen_at[rows] = self._frames
        self._frames += 1
        if self._n > self.max_cells:
            self._forget(self._n - self.max_cells)

    def _add_rows(self, keys: np.ndarray) -> None:
        """Rows for new cells ``keys``, zeroed; the arrays double when full."""
        end = self._n + len(keys)
        if end > len(self._row_keys):
            capacity = max(end, 2 * len(self._row_keys), 1024)

            def grown(a: np.ndarray) -> np.ndarray:
                out = np.zeros((capacity, *a.shape[1:]), a.dtype)
                out[: self._n] = a[: self._n]
                return out

            self._row_keys, self._sums, self._counts, self._seen_at = (
                grown(a) for a in (self._row_keys, self._sums, self._counts, self._seen_at)
            )
        self._row_keys[self._n : end] = keys
        self._sums[self._n : end], self._counts[self._n : end], self._seen_at[self._n : end] = 0.0, 0, 0
        self._n = end

    def _forget(self, n: int) -> None:
        """Drop the ``n`` cells seen longest ago (ties: the lower key) and their labels."""
        m = self._n
        drop = np.lexsort((self._row_keys[:m], self._seen_at[:m]))[:n]
        keep = np.ones(m, bool)
        keep[drop] = False
        for key in self._row_keys[drop].tolist():
            self._labels.pop(key, None)
        self._n = int(keep.sum())
        for a in (self._row_keys, self._sums, self._counts, self._seen_at):
            a[: self._n] = a[:m][keep]  # rows stay in the order cells were first seen
        self._rows = np.argsort(self._row_keys[: self._n])
        self._keys = self._row_keys[self._rows]

    def wheel_label(self, cell: tuple[int, int], posterior: np.ndarray, confidence: float) -> bool:
        """A wheel crossed ``cell``: label it with the proprioceptive ``posterior`` (k,) and ``confidence`` in [0, 1].
        Crossings add up: the cell's target is the confidence-weighted mean posterior, its weight the mean
        confidence. False when the cameras never saw the cell (nothing to learn from)."""
        posterior = np.asarray(posterior, dtype=np.float64)
        # np.isclose(sum, 1)'s test (rtol 1e-5, atol 1e-8) without its array machinery: ~20 us a window
        sums_to_one = abs(float(posterior.sum()) - 1.0) <= 1e-8 + 1e-5
        if posterior.shape != (self.n_classes,) or not sums_to_one or (posterior < 0).any():
            raise ValueError(f"posterior must be ({self.n_classes},), non-negative, summing to 1, got {posterior}")
        if not 0.0 <= confidence <= 1.0:
            raise ValueError(f"confidence must be in [0, 1], got {confidence}")
        key = int(cell_keys(np.array(cell))[0])
        if self._rows_of(np.array([key]))[0] < 0:
            return False
        total, weight, crossings = self._labels.get(key, (np.zeros(self.n_classes), 0.0, 0))
        self._labels[key] = (total + confidence * posterior, weight + float(confidence), crossings + 1)
        return True

    def update(self) -> int:
        """Fit the head on every labelled cell (warm start); the new version number, or the old one when fewer than
        2 classes carry labels (no model to learn yet)."""
        keys = sorted(k for k, (_, weight, _) in self._labels.items() if weight > 0)
        labels = [self._labels[k] for k in keys]
        targets = np.array([total / weight for total, weight, _ in labels]).reshape(len(keys), self.n_classes)
        if len(keys) < 2 or len(np.unique(targets.argmax(axis=1))) < 2:
            return self.version
        X_all = self._sums[: self._n] / self._counts[: self._n, None]
        self.mean_, self.scale_ = X_all.mean(axis=0), np.maximum(X_all.std(axis=0), 1e-9)
        X = (X_all[self._rows_of(np.array(keys, np.int64))] - self.mean_) / self.scale_
        weights = np.array([weight / crossings for _, weight, crossings in labels])
        start = None if self.coef_ is None or self.coef_.shape[0] != X.shape[1] else (self.coef_, self.intercept_)
        self.coef_, self.intercept_ = softmax_regression(X, targets, weights, start=start, steps=self.steps)
        self.version += 1
        return self.version

    def predict_proba(self, features: np.ndarray) -> np.ndarray:
        """Posteriors (n, k) of patch features (n, d) under the current version; NaN rows before the first one or
        where a feature is not finite."""
        features = np.asarray(features, dtype=np.float64)
        out = np.full((len(features), self.n_classes), np.nan)
        ok = np.isfinite(features).all(axis=1)
        if self.coef_ is not None and ok.any():
            out[ok] = _softmax(((features[ok] - self.mean_) / self.scale_) @ self.coef_ + self.intercept_)
        return out

    def state(self) -> dict[str, np.ndarray]:
        """The current version's model as arrays (a version message, a checkpoint); :meth:`from_state` restores
        exactly these weights."""
        if self.coef_ is None:
            raise ValueError("no model version yet (no update with labels of 2 classes)")
        return {
            "version": np.array(self.version),
            "coef": self.coef_.copy(),
            "intercept": self.intercept_.copy(),
            "mean": self.mean_.copy(),
            "scale": self.scale_.copy(),
        }

    @classmethod
    def head_from_state(cls, state: dict[str, np.ndarray], n_classes: int | None = None) -> NearToFarLearner:
        """A learner that predicts with a stored version (a classify stage swapping in a published model)."""
        coef = np.asarray(state["coef"], dtype=np.float64)
        learner = cls(n_classes or coef.shape[1])
        learner.version = int(state["version"])
        learner.coef_, learner.intercept_ = coef, np.asarray(state["intercept"], dtype=np.float64)
        learner.mean_, learner.scale_ = (np.asarray(state[k], dtype=np.float64) for k in ("mean", "scale"))
        return learner
