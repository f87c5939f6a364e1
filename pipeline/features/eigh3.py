"""Eigen-decomposition of a stack of symmetric 3x3 matrices by cyclic Jacobi rotations [1]_, compiled with numba.

The range features' plane fits (§2.5, Eq. 7-13 [2]_) take each patch's normal from the eigenvectors of its points'
covariance. ``np.linalg.eigh`` on an (n, 3, 3) stack pays LAPACK's per-matrix set-up (~1.4 us each: 1.3 ms for a
frame's 900 patches); the compiled rotations take ~0.1 us a matrix. Their agreement with ``np.linalg.eigh`` is a
test (tests/pipeline/features/test_eigh3.py).

References
----------
.. [1] Golub, G. H. and Van Loan, C. F. (2013). Matrix Computations, 4th ed. Johns Hopkins University Press. §8.5
   (Algorithm 8.5.1, sym.schur2).
.. [2] Halatci, L. (2006). Vision-based terrain classification and classifier fusion for planetary exploration rovers.
   S.M. thesis, Department of Mechanical Engineering, Massachusetts Institute of Technology. §2.5, Eq. 7-13.
"""

from __future__ import annotations

import numba
import numpy as np

__all__ = ["eigh_3x3", "warm_up"]


# inlined into _eigh_3x3 (and cached with it): no cache of its own, which kernel_cache would look for
@numba.njit(nogil=True, inline="always")
def _rotate(a, v, p, q):  # pragma: no cover - compiled
    """One Jacobi rotation zeroing a[p, q] (Golub & Van Loan, Algorithm 8.5.1 sym.schur2), applied to a and v."""
    apq = a[p, q]
    if apq == 0.0:
        return
    tau = (a[q, q] - a[p, p]) / (2.0 * apq)
    if tau >= 0.0:
        t = 1.0 / (tau + np.sqrt(1.0 + tau * tau))
    else:
        t = -1.0 / (-tau + np.sqrt(1.0 + tau * tau))
    c = 1.0 / np.sqrt(1.0 + t * t)
    s = t * c
    for k in range(3):  # a J
        akp, akq = a[k, p], a[k, q]
        a[k, p] = c * akp - s * akq
        a[k, q] = s * akp + c * akq
    for k in range(3):  # J^T a
        apk, aqk = a[p, k], a[q, k]
        a[p, k] = c * apk - s * aqk
        a[q, k] = s * apk + c * aqk
    a[p, q] = 0.0
    a[q, p] = 0.0
    for k in range(3):  # v J
        vkp, vkq = v[k, p], v[k, q]
        v[k, p] = c * vkp - s * vkq
        v[k, q] = s * vkp + c * vkq


@numba.njit(cache=True, nogil=True)
def _eigh_3x3(matrices):  # pragma: no cover - compiled
    n = matrices.shape[0]
    w = np.empty((n, 3), np.float64)
    vectors = np.empty((n, 3, 3), np.float64)
    a = np.empty((3, 3), np.float64)
    v = np.empty((3, 3), np.float64)
    eps2 = np.finfo(np.float64).eps ** 2
    for i in range(n):
        total = 0.0
        for r in range(3):
            for s in range(3):
                a[r, s] = 0.5 * (matrices[i, r, s] + matrices[i, s, r])  # the lower and upper triangles alike
                v[r, s] = 1.0 if r == s else 0.0
                total += a[r, s] * a[r, s]
        for _ in range(32):  # cyclic Jacobi: quadratic convergence, 3-6 sweeps for a 3x3
            off = a[0, 1] * a[0, 1] + a[0, 2] * a[0, 2] + a[1, 2] * a[1, 2]
            if not off > eps2 * total:  # also stops on NaN
                break
            _rotate(a, v, 0, 1)
            _rotate(a, v, 0, 2)
            _rotate(a, v, 1, 2)
        d0, d1, d2 = a[0, 0], a[1, 1], a[2, 2]
        o0, o1, o2 = 0, 1, 2  # sort ascending
        if d1 < d0:
            d0, d1, o0, o1 = d1, d0, o1, o0
        if d2 < d1:
            d1, d2, o1, o2 = d2, d1, o2, o1
            if d1 < d0:
                d0, d1, o0, o1 = d1, d0, o1, o0
        w[i, 0], w[i, 1], w[i, 2] = d0, d1, d2
        for r in range(3):
            vectors[i, r, 0] = v[r, o0]
            vectors[i, r, 1] = v[r, o1]
            vectors[i, r, 2] = v[r, o2]
    return w, vectors


def eigh_3x3(matrices: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Eigenvalues (ascending) and eigenvectors (columns) of a stack of symmetric 3x3 matrices, as
    ``np.linalg.eigh`` returns them, by cyclic Jacobi rotations (Golub & Van Loan §8.5).

    ``np.linalg.eigh`` on an (n, 3, 3) stack pays LAPACK's per-matrix set-up (~1.4 us each: 1.3 ms for a frame's 900
    patches); this takes ~0.1 us. Jacobi's eigenvalues are accurate to a few ulps of the largest; an eigenvector to
    that over its eigenvalue's gap (as LAPACK's): where two eigenvalues coincide the vectors of that pair are any
    orthonormal basis of their plane, as LAPACK's are. Signs are arbitrary (as LAPACK's).

    Parameters
    ----------
    matrices : (n, 3, 3) float array
        Symmetric (the mean of each matrix and its transpose is decomposed).

    Returns
    -------
    w : (n, 3) float64 ascending
    v : (n, 3, 3) float64, ``v[i, :, k]`` the unit eigenvector of ``w[i, k]``
    """
    m = np.ascontiguousarray(matrices, dtype=np.float64)
    if m.ndim != 3 or m.shape[1:] != (3, 3):
        raise ValueError(f"matrices must be (n, 3, 3), got shape {m.shape}")
    return _eigh_3x3(m)


def warm_up() -> None:
    """Compile (or load from numba's cache) the solver for the float64 stacks the range features pass it."""
    eigh_3x3(np.eye(3)[None])
