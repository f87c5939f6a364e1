"""Fast per-pixel evaluation of a fitted :class:`~pipeline.classify.mog.MoGClassifier`.

scikit-learn's ``score_samples`` loops over components in float64; a frame of 307,200 pixels costs ~240-350 ms per
classifier. Every component of every class is evaluated through the precision Cholesky factors, ln alpha_k G =
ln alpha_k - d/2 ln 2pi + ln|L| - 1/2 |(y - mu) L|^2 (Eq. 2 [1]_). In float32 (the pixel-wise classifiers) that is one
compiled pass (:mod:`pipeline.classify.mog_kernel`, ~30x scikit-learn); in float64 (the patch-wise classifiers, and
the reference) one GEMM in a *transposed* layout, (components x d, N) with pixels along the contiguous axis, so that
the square, the sum over d, the log-sum-exp and the posteriors of Eq. 5 are SIMD passes over whole rows (3-3.5x the
row-major layout). The float64 posteriors and ln f(y) of finite rows (the patch-wise classifiers and fusion models,
~1,000 rows a frame, where NumPy's per-call cost counts) take fewer passes: every component's term as one GEMM of the
rows' quadratic features, one shared peak, the class sums as another GEMM (:meth:`MixtureEvaluator.
_one_peak_posteriors`). ``terrain bench`` measures the float32 path against scikit-learn; tests check every path.

References
----------
.. [1] Halatci, L. (2006). Vision-based terrain classification and classifier fusion for planetary exploration rovers.
   S.M. thesis, Department of Mechanical Engineering, Massachusetts Institute of Technology. §2.2, Eq. 2 and 5.
"""

from __future__ import annotations

import numpy as np

from pipeline.classify.mog import MoGClassifier
from pipeline.classify.mog_kernel import mixture_posteriors

_LOG_2PI = float(np.log(2.0 * np.pi))


class MixtureEvaluator:
    """Class log-likelihoods ln f(y | x_i), posteriors and ln f(y) of a fitted MoG classifier, pixels on the fast axis.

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
                factors.append((chol / s[:, None]).T)  # (d, d): row j gives coordinate j of (y - mu) L
                offsets.append((m / s + gm.means_[k]) @ chol)
                log_det = np.log(np.diag(chol)).sum() - np.log(s).sum()
                consts.append(np.log(gm.weights_[k]) - 0.5 * d * _LOG_2PI + log_det)
                owner.append(ci)
        self.n_features_in_ = d
        self._n_comp = len(factors)
        self._n_classes = len(classifier.mixtures_)
        self._factors = np.concatenate(factors, axis=0).astype(self.dtype)  # (M*d, d), component-major rows
        self._offsets = np.concatenate(offsets).astype(self.dtype)[:, None]  # (M*d, 1)
        self._consts = np.asarray(consts, dtype=self.dtype)[:, None]  # (M, 1)
        self._owner = np.asarray(owner)
        # the compiled kernel's arguments: per component (d, d) factors, (d,) offsets, one constant, the owning
        # class; and the number of classes
        self.kernel_args = (
            np.ascontiguousarray(self._factors.reshape(self._n_comp, d, d), dtype=np.float32),
            np.ascontiguousarray(self._offsets.reshape(self._n_comp, d), dtype=np.float32),
            np.ascontiguousarray(self._consts[:, 0], dtype=np.float32),
            self._owner.astype(np.int64),
            self._n_classes,
        )
        counts = np.bincount(self._owner, minlength=self._n_classes)
        # equal K per class, classes in order: the log-sum-exp over components is one reshape
        self._equal_k = bool((counts == counts[0]).all()) and bool((np.diff(self._owner) >= 0).all())
        self._center = np.asarray(m, dtype=np.float64)  # the training features' mean: phi's origin (float64 path)
        self._quadratic: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None = None
        self._class_sum_matrix: np.ndarray | None = None

    def _check(self, X: np.ndarray) -> np.ndarray:
        X = np.asarray(X, dtype=self.dtype)
        if X.ndim != 2 or X.shape[1] != self.n_features_in_:
            raise ValueError(f"X must be (N, {self.n_features_in_}), got {X.shape}")
        return X

    def component_log_likelihood_t(self, X: np.ndarray) -> np.ndarray:
        """ln alpha_k G(y, mu_k, Sigma_k) of every component of every class, transposed. Shape (M, N)."""
        X = self._check(X)
        z = self._factors @ X.T  # (M*d, N); X.T is a view, BLAS reads it transposed
        z -= self._offsets
        np.square(z, out=z)
        maha = _sum_middle(z.reshape(self._n_comp, self.n_features_in_, -1))
        maha *= -0.5
        maha += self._consts
        return maha

    def class_log_likelihood_t(self, X: np.ndarray) -> np.ndarray:
        """ln f(y | x_i) (Eq. 1), transposed. Shape (n_classes, N), in the working dtype."""
        comp = self.component_log_likelihood_t(X)
        if self._equal_k:
            per_class = comp.reshape(self._n_classes, -1, comp.shape[1])  # (C, K, N)
            peak = per_class[:, 0].copy()
            for k in range(1, per_class.shape[1]):
                np.maximum(peak, per_class[:, k], out=peak)
            per_class -= peak[:, None]
            np.exp(per_class, out=per_class)
            total = _sum_middle(per_class)
            np.log(total, out=total)
            total += peak
            return total
        out = np.empty((self._n_classes, comp.shape[1]), dtype=self.dtype)
        for ci in range(self._n_classes):
            c = comp[self._owner == ci]
            peak = c.max(axis=0)
            out[ci] = peak + np.log(np.exp(c - peak).sum(axis=0))
        return out

    def class_log_likelihood(self, X: np.ndarray) -> np.ndarray:
        """ln f(y | x_i) (Eq. 1). Shape (N, n_classes) (a transposed view), in the working dtype."""
        return self.class_log_likelihood_t(X).T

    def posterior_density_rows(self, X: np.ndarray) -> np.ndarray:
        """Posteriors with equal priors (Eq. 5) and ln f(y) (its denominator) side by side: (N, n_classes + 1).

        float32: one compiled pass (:func:`pipeline.classify.mog_kernel.mixture_posteriors`, 3-4x faster than the
        NumPy evaluation); float64, or rows that are not all finite: the NumPy evaluation, the reference."""
        X = self._check(X)
        if self._compiled(X):
            return mixture_posteriors(X, *self.kernel_args)
        return np.column_stack(self._numpy_posteriors(X))

    def posteriors_and_log_density(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Posteriors with equal priors (Eq. 5), shape (N, n_classes), and ln f(y) (its denominator), shape (N,)
        (float32: views of :meth:`posterior_density_rows`)."""
        X = self._check(X)
        if self._compiled(X):
            rows = mixture_posteriors(X, *self.kernel_args)
            return rows[:, :-1], rows[:, -1]
        return self._numpy_posteriors(X)

    def _compiled(self, X: np.ndarray) -> bool:
        """Whether the compiled kernel evaluates ``X``: float32, and every row finite (the kernel uses fastmath)."""
        return self.dtype == np.float32 and bool(np.isfinite(X.sum()))

    def _numpy_posteriors(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        if self.dtype == np.float64 and np.isfinite(X.sum()):
            return self._one_peak_posteriors(X)
        ll = self.class_log_likelihood_t(X)  # (C, N)
        peak = np.maximum.reduce(ll, axis=0)
        ll -= peak
        np.exp(ll, out=ll)
        total = _sum_middle(ll[None])[0]
        ll /= total
        log_density = np.log(total)
        log_density += peak
        log_density -= np.log(self._n_classes)
        return np.ascontiguousarray(ll.T), log_density

    def _quadratic_weights(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """ln alpha_k G_k of Eq. 2 as one linear map of quadratic features (made once, float64).

        With u = y - c (c the training mean, so that the terms stay small and cancel little) and z_k = A_k u - o_k
        the whitened coordinates of component k, -1/2 |z_k|^2 + c_k = -1/2 u^T A_k^T A_k u + (A_k^T o_k)^T u
        - 1/2 |o_k|^2 + c_k: a weight matrix W (M, P) on phi(u) = [u_i u_j (i <= j), u_i, 1] (P = d (d + 1) / 2 +
        d + 1). Returns (W, i, j, c), i and j the index pairs of phi's products.
        """
        if self._quadratic is None:
            d, n_comp = self.n_features_in_, self._n_comp
            A = self._factors.astype(np.float64).reshape(n_comp, d, d)
            o = self._offsets.astype(np.float64).reshape(n_comp, d) - A @ self._center  # offsets of u = y - c
            gram = np.einsum("mki,mkj->mij", A, A)  # A_k^T A_k, the precision in y's units
            i, j = np.triu_indices(d)
            pairs = -0.5 * gram[:, i, j] * np.where(i == j, 1.0, 2.0)  # u_i u_j and u_j u_i, i < j, as one term
            linear = np.einsum("mki,mk->mi", A, o)
            const = self._consts[:, 0].astype(np.float64) - 0.5 * np.einsum("mk,mk->m", o, o)
            W = np.ascontiguousarray(np.concatenate([pairs, linear, const[:, None]], axis=1))
            self._quadratic = (W, i, j, self._center)
        return self._quadratic

    def _one_peak_posteriors(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Posteriors (Eq. 5) and ln f(y) of finite float64 rows in a few whole-array passes (the patch-wise path).

        * ln alpha_k G_k of every component: one GEMM of :meth:`_quadratic_weights` on the (P, N) quadratic
          features, instead of a (M d, N) GEMM, its offset, square and the d - 1 adds of :meth:`
          component_log_likelihood_t` (half the products and a fraction of the memory);
        * one shared peak over every component of every class (as the compiled kernel): with equal priors
          P(x_i | y) = sum_{k in i} e^(c_k - c*) / sum_k e^(c_k - c*), c* the largest term, so no per-class
          log-sum-exp is made first; the class sums and their total are one more (tiny) GEMM.

        The values equal the two-stage evaluation (:meth:`class_log_likelihood_t`) within float64 rounding of the
        terms near the peak (tests compare both and scikit-learn's)."""
        W, i, j, center = self._quadratic_weights()
        n, d = X.shape
        u = np.subtract(X.T, center[:, None], order="C")  # (d, N), rows contiguous
        phi = np.empty((W.shape[1], n))
        np.multiply(u[i], u[j], out=phi[: len(i)])
        phi[len(i) : len(i) + d] = u
        phi[-1] = 1.0
        comp = W @ phi  # (M, N)
        peak = np.maximum.reduce(comp, axis=0)
        comp -= peak
        np.exp(comp, out=comp)
        sums = comp.T @ self._class_sums()  # (N, C + 1): the class sums, their total last
        post = sums[:, :-1] / sums[:, -1:]
        log_density = np.log(sums[:, -1])
        log_density += peak
        log_density -= np.log(self._n_classes)
        return post, log_density

    def _class_sums(self) -> np.ndarray:
        """(M, C + 1) float64: column i sums the components of class i, the last one all."""
        if self._class_sum_matrix is None:
            S = np.zeros((self._n_comp, self._n_classes + 1))
            S[np.arange(self._n_comp), self._owner] = 1.0
            S[:, -1] = 1.0
            self._class_sum_matrix = S
        return self._class_sum_matrix

    def predict_proba(self, X: np.ndarray) -> np.ndarray:
        """Posteriors with equal priors (Eq. 5). Shape (N, n_classes); rows sum to 1."""
        return self.posteriors_and_log_density(X)[0]

    def predict(self, X: np.ndarray) -> np.ndarray:
        """ML labels (Eq. 4). Shape (N,)."""
        return self.classes_[np.argmax(self.class_log_likelihood_t(X), axis=0)]

    def log_density(self, X: np.ndarray) -> np.ndarray:
        """ln f(y) with equal class priors (Eq. 5's denominator). Shape (N,)."""
        return self.posteriors_and_log_density(X)[1]


def _sum_middle(a: np.ndarray) -> np.ndarray:
    """Sum of a (A, B, N) array over B as B - 1 adds of contiguous (A, N) slices (numpy's reduction over a middle
    axis runs a short strided loop per element)."""
    out = a[:, 0].copy()
    for b in range(1, a.shape[1]):
        out += a[:, b]
    return out


def posteriors_and_log_density(log_likelihood: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """From class log-likelihoods (N, C): posteriors with equal priors (Eq. 5) and ln f(y) (its denominator), in one
    pass (one exp of the array; scipy's logsumexp plus a softmax would take three)."""
    m = log_likelihood.max(axis=1, keepdims=True)
    e = np.exp(log_likelihood - m)
    total = e.sum(axis=1, keepdims=True)
    e /= total
    log_density = (m + np.log(total))[:, 0] - np.log(log_likelihood.shape[1])
    return e, log_density
