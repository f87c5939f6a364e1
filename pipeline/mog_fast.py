"""Fast per-pixel evaluation of a fitted :class:`~pipeline.mog.MoGClassifier` (DESIGN §6).

scikit-learn's ``score_samples`` loops over components in float64; a frame of 307,200 pixels costs
~150 ms per classifier. Here every component of every class is evaluated with one float32 matrix product
through the precision Cholesky factors: ln G = -d/2 ln 2pi + ln|L| - 1/2 |(y - mu) L|^2 (Eq. 2).
Its agreement with ``score_samples`` is a test; ``terrain bench`` measures the gain.
"""

from __future__ import annotations

import numpy as np

from pipeline.mog import MoGClassifier

_LOG_2PI = float(np.log(2.0 * np.pi))


class MixtureEvaluator:
    """Class log-likelihoods ln f(y | x_i) of a fitted MoG classifier, in one GEMM.

    Parameters
    ----------
    classifier : MoGClassifier
        A fitted classifier.
    dtype : numpy dtype
        Working precision (float32 by default; float64 for reference checks).
    """

    def __init__(self, classifier: MoGClassifier, *, dtype: type = np.float32) -> None:
        if not hasattr(classifier, "mixtures_"):
            raise ValueError("classifier is not fitted")
        self.dtype = np.dtype(dtype)
        self.classes_ = classifier.classes_
        d = classifier.n_features_in_
        # fold the classifier's standardisation z = (y - m) / s into the factors
        m, s = classifier.feature_mean_, classifier.feature_scale_
        factors, offsets, consts, owner = [], [], [], []
        for ci, gm in enumerate(classifier.mixtures_):
            for k in range(gm.n_components):
                chol = gm.precisions_cholesky_[k]  # (d, d), precision = chol @ chol.T
                factors.append(chol / s[:, None])
                offsets.append((m / s + gm.means_[k]) @ chol)
                log_det = np.log(np.diag(chol)).sum() - np.log(s).sum()
                consts.append(np.log(gm.weights_[k]) - 0.5 * d * _LOG_2PI + log_det)
                owner.append(ci)
        self.n_features_in_ = d
        self._n_comp = len(factors)
        self._factors = np.concatenate(factors, axis=1).astype(self.dtype)  # (d, M*d)
        self._offsets = np.concatenate(offsets).astype(self.dtype)  # (M*d,)
        self._consts = np.asarray(consts, dtype=self.dtype)  # (M,)
        self._owner = np.asarray(owner)
        self._n_classes = len(classifier.mixtures_)
        counts = np.bincount(self._owner, minlength=self._n_classes)
        self._equal_k = bool((counts == counts[0]).all()) and bool((np.diff(self._owner) >= 0).all())

    def component_log_likelihood(self, X: np.ndarray) -> np.ndarray:
        """ln alpha_k G(y, mu_k, Sigma_k) for every component of every class. Shape (N, M)."""
        X = np.asarray(X, dtype=self.dtype)
        if X.ndim != 2 or X.shape[1] != self.n_features_in_:
            raise ValueError(f"X must be (N, {self.n_features_in_}), got {X.shape}")
        z = X @ self._factors
        z -= self._offsets
        z *= z
        # sum over each component's d columns with d strided adds: numpy reduces a short inner axis slowly
        d = self.n_features_in_
        maha = z[:, 0::d].copy()
        for j in range(1, d):
            maha += z[:, j::d]
        maha *= -0.5
        maha += self._consts
        return maha

    def class_log_likelihood(self, X: np.ndarray) -> np.ndarray:
        """ln f(y | x_i) (Eq. 1). Shape (N, n_classes), in the working dtype."""
        comp = self.component_log_likelihood(X)
        if self._equal_k:  # (N, C*K) with class c's components at c*K + k: log-sum-exp over k by strided slices
            k = self._n_comp // self._n_classes
            m = comp[:, 0::k].copy()
            for j in range(1, k):
                np.maximum(m, comp[:, j::k], out=m)
            total = np.zeros_like(m)
            for j in range(k):
                total += np.exp(comp[:, j::k] - m)
            return m + np.log(total)
        out = np.empty((comp.shape[0], self._n_classes), dtype=self.dtype)
        for ci in range(self._n_classes):
            c = comp[:, self._owner == ci]
            m = c.max(axis=1)
            out[:, ci] = m + np.log(np.exp(c - m[:, None]).sum(axis=1))
        return out

    def predict_proba(self, X: np.ndarray) -> np.ndarray:
        """Posteriors with equal priors (Eq. 5). Shape (N, n_classes); rows sum to 1."""
        return softmax_rows(self.class_log_likelihood(X))

    def predict(self, X: np.ndarray) -> np.ndarray:
        """ML labels (Eq. 4). Shape (N,)."""
        return self.classes_[np.argmax(self.class_log_likelihood(X), axis=1)]

    def log_density(self, X: np.ndarray) -> np.ndarray:
        """ln f(y) with equal class priors (Eq. 5's denominator). Shape (N,)."""
        ll = self.class_log_likelihood(X)
        m = ll.max(axis=1)
        return m + np.log(np.exp(ll - m[:, None]).sum(axis=1)) - np.log(self._n_classes)


def posteriors_and_log_density(log_likelihood: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """From class log-likelihoods (N, C): posteriors with equal priors (Eq. 5) and ln f(y) (its denominator), in one
    pass (one exp of the array; scipy's logsumexp plus a softmax would take three)."""
    m = log_likelihood.max(axis=1, keepdims=True)
    e = np.exp(log_likelihood - m)
    total = e.sum(axis=1, keepdims=True)
    e /= total
    log_density = (m + np.log(total))[:, 0] - np.log(log_likelihood.shape[1])
    return e, log_density


def softmax_rows(log_values: np.ndarray) -> np.ndarray:
    """Row-normalised exp of ``log_values`` (N, C), computed stably; rows sum to 1."""
    e = np.exp(log_values - log_values.max(axis=1, keepdims=True))
    e /= e.sum(axis=1, keepdims=True)
    return e
