"""Calibrated confidence P(y_t) of Eq. 34: a model's density of a feature as its rank among the training densities.

P(y_t) is "the confidence of the classifier model on the observed feature": the density of the feature the
fused decision was made from.

* ``meta`` and ``data``: the MoG mixture density of the fused feature, f(y) = sum_i P(C_i) f(y | C_i) with equal
  priors (:meth:`pipeline.classify.fusion.MetaClassifier.log_density`).
* ``bayes``: there is no fused feature; under the independence that Eq. 18 assumes, the joint density of the
  modality features is the product f(y_c, y_t, y_r) = prod_m f_m(y_m) of the low-level classifiers' densities.

Densities are in arbitrary units (per unit of feature volume; the dimension differs between methods and
between modality subsets) and vary over orders of magnitude, so raw f(y) would let a handful of frames dominate
the sum. The calibrated P(y_t) used here is the density's rank among the training densities of the same model,
:func:`density_confidence`: u = F_train(ln f(y)) in [0, 1] -- about 0 for a feature unlike anything the model
was trained on, 1/2 for a typical one, and uniformly distributed on data like the training data, whatever the
method. For ``bayes`` each modality's density is ranked against its own training densities and the ranks are
combined by :func:`product_confidence` (the distribution function of a product of independent uniforms), which
keeps the result uniform on training-like data whether 1, 2 or 3 modalities are present.
"""

from __future__ import annotations

import numpy as np


class DensityReference:
    """A model's training log densities, sorted once, to rate many features against (:func:`density_confidence`).

    A fusion model rates every frame's patches against the same reference: sorting it (and dropping its non-finite
    values) on every call cost more than the ranking itself.

    Parameters
    ----------
    reference_log_densities : (r,) float array
        ln f(y) of the model's training features (sorted or not; non-finite values are ignored).
    """

    def __init__(self, reference_log_densities: np.ndarray) -> None:
        ref = np.asarray(reference_log_densities, dtype=np.float64).ravel()
        ref = np.sort(ref[np.isfinite(ref)])
        if ref.size == 0:
            raise ValueError("reference_log_densities has no finite value")
        self.sorted = ref
        # without ties a value's count of equal references is 0 or 1: one search and a look at the value found
        self._distinct = bool((ref[1:] > ref[:-1]).all())

    def confidence(self, log_density: np.ndarray) -> np.ndarray:
        """The mid-rank empirical distribution function of ``log_density`` (n,): (#{ref < v} + #{ref <= v}) / (2 r)
        in [0, 1], float64; NaN where the input is NaN."""
        ld = np.asarray(log_density, dtype=np.float64)
        if ld.ndim != 1:
            raise ValueError(f"log_density must be (n,), got shape {ld.shape}")
        lo = np.searchsorted(self.sorted, ld, side="left")
        if self._distinct:  # lo = r (every reference below, or NaN) looks at ref[r - 1] < v: not equal
            hi = lo + (self.sorted.take(lo, mode="clip") == ld)
        else:
            hi = np.searchsorted(self.sorted, ld, side="right")
        out = lo + hi
        out = out / (2.0 * self.sorted.size)
        out[np.isnan(ld)] = np.nan
        return out


def density_confidence(log_density: np.ndarray, reference_log_densities: np.ndarray) -> np.ndarray:
    """Calibrated P(y_t): the rank of ln f(y) among the training log densities (module docstring).

    Parameters
    ----------
    log_density : (n,) float array
        ln f(y_t) of the features to rate; NaN allowed.
    reference_log_densities : (r,) float array or DensityReference
        ln f(y) of the model's training features (sorted or not; non-finite values are ignored), or those sorted
        once (:class:`DensityReference`, for repeated calls).

    Returns
    -------
    (n,) float64 in [0, 1]
        The mid-rank empirical distribution function (#{ref < v} + #{ref <= v}) / (2 r); NaN where the input is
        NaN.
    """
    if not isinstance(reference_log_densities, DensityReference):
        ld = np.asarray(log_density)
        if ld.ndim != 1:  # the shape error first, as before the reference is looked at
            raise ValueError(f"log_density must be (n,), got shape {ld.shape}")
        reference_log_densities = DensityReference(reference_log_densities)
    return reference_log_densities.confidence(log_density)


def product_confidence(confidences: np.ndarray) -> np.ndarray:
    """Combine per-modality calibrated confidences of independent modalities (Bayesian fusion's P(y_t)).

    For k independent U(0, 1) ranks, P(prod U <= p) = p sum_{j<k} (-ln p)^j / j!; applying it to the observed
    product gives a value that is again uniform on training-like data, whatever k (missing modalities are NaN).

    Parameters
    ----------
    confidences : (n, m) float array
        Per patch and modality, :func:`density_confidence` of that modality's density; NaN = missing.

    Returns
    -------
    (n,) float64 in [0, 1]; NaN where every modality is missing.
    """
    u = np.asarray(confidences, dtype=np.float64)
    if u.ndim != 2:
        raise ValueError(f"confidences must be (n, m), got shape {u.shape}")
    if ((u < 0) | (u > 1)).any():  # NaN compares false: only the values present are checked
        raise ValueError("confidences must lie in [0, 1]")
    n, m = u.shape
    # per modality (m <= a few) one pass over the patches, on contiguous columns: a reduction over the short rows,
    # or a log of a strided column, is several times slower
    columns = np.ascontiguousarray(u.T)
    k = np.zeros(n, dtype=np.int64)
    log_p = np.zeros(n)
    with np.errstate(divide="ignore"):
        for col in columns:
            ok = ~np.isnan(col)
            k += ok
            log_p += np.where(ok, np.log(col), 0.0)
    with np.errstate(all="ignore"):
        t = -log_p
        out = np.zeros(n)
        term = np.ones(n)
        for j in range(m):
            out += np.where(j < k, term, 0.0)
            term = term * t / (j + 1)
        out = np.where(np.isfinite(log_p), np.exp(log_p) * out, 0.0)
    out[k == 0] = np.nan
    return np.clip(out, 0.0, 1.0)
