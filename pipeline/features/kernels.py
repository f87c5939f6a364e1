"""Scatter-reductions over patch ids, compiled with numba: the per-patch sums the patch stages repeat every frame.

``np.bincount`` needs one call per channel, a float64 copy of each channel and a boolean gather to drop pixels in
no patch; these kernels make one pass over the pixels in their own dtype, skipping ids < 0 and non-finite values
as they go (6-7 ms -> ~1 ms per 640x480 image; ``terrain bench`` shows it in the color, texture and range stages).
Their agreement with the numpy formulations is a test (tests/pipeline/test_kernels.py).
"""

from __future__ import annotations

import numba
import numpy as np

__all__ = ["moments_by_id", "sums_by_id"]


@numba.njit(cache=True, nogil=True)
def _sums_by_id(ids, values, n):  # pragma: no cover - compiled
    c = values.shape[1]
    sums = np.zeros((n, c), np.float64)
    counts = np.zeros((n, c), np.int64)
    for i in range(ids.shape[0]):
        p = ids[i]
        if p < 0:
            continue
        for j in range(c):
            v = values[i, j]
            if np.isfinite(v):
                sums[p, j] += v
                counts[p, j] += 1
    return sums, counts


def sums_by_id(ids: np.ndarray, values: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Per id the sum and the count of the finite values of each channel.

    Parameters
    ----------
    ids : (N,) integer array
        Group of each row, ``< n``; negative = in no group (skipped).
    values : (N, C) float array
    n : int
        Number of groups.

    Returns
    -------
    sums : (n, C) float64
    counts : (n, C) int64
        Finite values summed per group and channel.
    """
    return _sums_by_id(np.ascontiguousarray(ids), np.ascontiguousarray(values), int(n))


@numba.njit(cache=True, nogil=True)
def _moments_by_id(points, ids, n, up):  # pragma: no cover - compiled
    count = np.zeros(n, np.int64)
    mean = np.zeros((n, 3), np.float64)
    for i in range(ids.shape[0]):
        p = ids[i]
        x, y, z = points[i, 0], points[i, 1], points[i, 2]
        if p < 0 or not (np.isfinite(x) and np.isfinite(y) and np.isfinite(z)):
            continue
        count[p] += 1
        mean[p, 0] += x
        mean[p, 1] += y
        mean[p, 2] += z
    for p in range(n):
        if count[p] > 0:
            for j in range(3):
                mean[p, j] /= count[p]
    cov = np.zeros((n, 3, 3), np.float64)
    h_min = np.full(n, np.inf)
    h_max = np.full(n, -np.inf)
    for i in range(ids.shape[0]):  # second pass: centred products, no cancellation
        p = ids[i]
        x, y, z = points[i, 0], points[i, 1], points[i, 2]
        if p < 0 or not (np.isfinite(x) and np.isfinite(y) and np.isfinite(z)):
            continue
        d0, d1, d2 = x - mean[p, 0], y - mean[p, 1], z - mean[p, 2]
        cov[p, 0, 0] += d0 * d0
        cov[p, 0, 1] += d0 * d1
        cov[p, 0, 2] += d0 * d2
        cov[p, 1, 1] += d1 * d1
        cov[p, 1, 2] += d1 * d2
        cov[p, 2, 2] += d2 * d2
        h = x * up[0] + y * up[1] + z * up[2]
        h_min[p] = min(h_min[p], h)
        h_max[p] = max(h_max[p], h)
    for p in range(n):
        if count[p] == 0:
            continue
        for a in range(3):
            for b in range(a, 3):
                cov[p, a, b] /= count[p]
                cov[p, b, a] = cov[p, a, b]
    return count, mean, cov, h_min, h_max


def moments_by_id(
    points: np.ndarray, ids: np.ndarray, n: int, up: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Per group of points: count, centroid, covariance (divided by the count) and extremes of the height along ``up``.

    Parameters
    ----------
    points : (N, 3) float array
        Rows with a non-finite coordinate are skipped.
    ids : (N,) integer array
        Group of each point, ``< n``; negative = skipped.
    n : int
    up : (3,) float64 unit vector

    Returns
    -------
    count : (n,) int64
    mean : (n, 3) float64 (0 where the count is 0)
    cov : (n, 3, 3) float64 (0 where the count is 0)
    h_min, h_max : (n,) float64 (+inf / -inf where the count is 0)
    """
    up = np.ascontiguousarray(up, dtype=np.float64)
    return _moments_by_id(np.ascontiguousarray(points), np.ascontiguousarray(ids), int(n), up)


def warm_up() -> None:
    """Compile (or load from numba's cache) the kernels for the dtypes the stages use, so that a service's first
    frame does not pay for it (~1 s)."""
    ids = np.zeros(2, np.int32)
    for dtype in (np.float32, np.float64):
        sums_by_id(ids, np.zeros((2, 3), dtype), 1)
        moments_by_id(np.zeros((2, 3), dtype), ids, 1, np.array([0.0, 0.0, 1.0]))
