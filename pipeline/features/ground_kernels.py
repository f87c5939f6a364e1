"""From a stereo frame to its ground cells, compiled with numba: the features stage's per-frame passes over the pixels.

The disparity's points in the left optical frame (:func:`disparity_points`, in float32 as NumPy's formulation rounds
them), each point's cell of the 20 cm ground grid [1]_ (:func:`ground_cell_coordinates`, :func:`ground_cells`), the
occupied cells numbered by a dense table of their bounding box (:func:`dense_cell_ids`) and, in two passes, the cells
with their plane-fit moments (Eq. 7-13) and the sums of per-pixel values over them (Eq. 22-23;
:func:`dense_patch_moments`). In NumPy each is several full-image passes with temporaries (and the cells a sort of
their packed keys by ``np.unique``); here each is one pass over the pixels in their own dtype (ground cells
7.2 -> 3.4 ms a 640x480 frame; ``terrain bench`` shows it in the features stage). Each equals its straightforward
formulation (:func:`dense_patch_moments` the scatter kernels of :mod:`pipeline.features.kernels` one after the other,
bit for bit): a test (tests/pipeline/features/test_ground_kernels.py).

References
----------
.. [1] Halatci, L. (2006). Vision-based terrain classification and classifier fusion for planetary exploration rovers.
   S.M. thesis, Department of Mechanical Engineering, Massachusetts Institute of Technology. §2.5.1, §3.1.1, Eq. 7-13,
   22-23.
"""

from __future__ import annotations

import numba
import numpy as np

__all__ = [
    "dense_cell_ids",
    "dense_patch_moments",
    "disparity_points",
    "ground_cell_coordinates",
    "ground_cells",
    "warm_up",
]


@numba.njit(cache=True, nogil=True)
def _ground_cell_coordinates(points, valid, cell):  # pragma: no cover - compiled
    n = points.shape[0]
    flat = np.empty(n, np.int64)
    fx = np.empty(n, np.float64)
    fy = np.empty(n, np.float64)
    m = 0
    for i in range(n):
        x, y, z = points[i, 0], points[i, 1], points[i, 2]
        if (valid is None or valid[i]) and np.isfinite(x) and np.isfinite(y) and np.isfinite(z):
            flat[m] = i
            fx[m] = np.floor(np.float64(x) / cell)  # float64: the same cell for float32 or 64 input
            fy[m] = np.floor(np.float64(y) / cell)
            m += 1
    return flat[:m], fx[:m], fy[:m]


def ground_cell_coordinates(
    points: np.ndarray, cell: float, valid: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The pixels with a finite point (and ``valid``) and their ground cell (floor(x / cell), floor(y / cell)).

    Parameters
    ----------
    points : (N, 3) float array
    cell : float
        Cell edge (m).
    valid : (N,) bool array, optional

    Returns
    -------
    flat : (M,) int64 indices of the pixels kept, ascending
    ix, iy : (M,) float64 whole numbers (cast by the caller once it has checked their range)
    """
    valid = None if valid is None else np.ascontiguousarray(valid, dtype=np.bool_)
    return _ground_cell_coordinates(np.ascontiguousarray(points), valid, float(cell))


@numba.njit(cache=True, nogil=True)
def _dense_cell_ids(flat, ix, iy, n_pixels):  # pragma: no cover - compiled
    x0, y0 = ix.min(), iy.min()
    nx, ny = ix.max() - x0 + 1, iy.max() - y0 + 1
    lut = np.zeros(nx * ny, np.int32)
    for j in range(flat.shape[0]):
        lut[(ix[j] - x0) * ny + (iy[j] - y0)] = 1
    n = 0
    for key in range(nx * ny):  # cells numbered in lexicographic (ix, iy) order
        if lut[key]:
            lut[key] = n
            n += 1
        else:
            lut[key] = -1
    cells = np.empty((n, 2), np.int64)
    for key in range(nx * ny):
        if lut[key] >= 0:
            cells[lut[key], 0] = key // ny + x0
            cells[lut[key], 1] = key % ny + y0
    ids = np.full(n_pixels, -1, np.int32)
    counts = np.zeros(n, np.int64)
    for j in range(flat.shape[0]):
        k = lut[(ix[j] - x0) * ny + (iy[j] - y0)]
        ids[flat[j]] = k
        counts[k] += 1
    return ids, cells, counts


def dense_cell_ids(
    flat: np.ndarray, ix: np.ndarray, iy: np.ndarray, n_pixels: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Number the occupied cells of a small bounding box in lexicographic (ix, iy) order, by a dense table.

    Parameters
    ----------
    flat : (M,) int64 pixel indices; ix, iy : (M,) int64 cells of those pixels (M >= 1)
    n_pixels : int

    Returns
    -------
    ids : (n_pixels,) int32 cell number of every pixel, -1 for pixels not in ``flat``
    cells : (n, 2) int64 the cells, in their numbering
    counts : (n,) int64 pixels per cell
    """
    return _dense_cell_ids(
        np.ascontiguousarray(flat), np.ascontiguousarray(ix), np.ascontiguousarray(iy), int(n_pixels)
    )


# error_model="numpy": x / 0 is inf, as in NumPy (numba's default raises ZeroDivisionError)
@numba.njit(cache=True, nogil=True, error_model="numpy")
def _disparity_points(disparity, fb, cx, cy, fx, fy, max_range):  # pragma: no cover - compiled
    h, w = disparity.shape
    u = np.empty(w, np.float32)
    for j in range(w):
        u[j] = (np.float32(j) - cx) / fx
    out = np.empty((h * w, 3), np.float32)
    finite = 0
    for i in range(h):
        v = (np.float32(i) - cy) / fy
        for j in range(w):
            d = disparity[i, j]
            k = i * w + j
            if np.isfinite(d):
                finite += 1
            z = fb / d  # float32 / float32, as NumPy divides the float32 image
            if z > 0 and not z > max_range:
                out[k, 0] = u[j] * z
                out[k, 1] = v * z
                out[k, 2] = z
            else:
                out[k, 0] = np.nan
                out[k, 1] = np.nan
                out[k, 2] = np.nan
    return out, finite


def disparity_points(
    disparity: np.ndarray, fb: float, cx: float, cy: float, fx: float, fy: float, max_range: float
) -> tuple[np.ndarray, int]:
    """Points of a rectified disparity in the left optical frame, in float32 as NumPy's float32 formulation rounds them
    (``Z = fb / d``, ``X = ((u - cx) / fx) Z``, ``Y = ((v - cy) / fy) Z``, every operand float32), in one pass.

    Parameters
    ----------
    disparity : (H, W) float32, NaN invalid
    fb : float
        Focal length times baseline (px m).
    cx, cy, fx, fy : float
        Rectified intrinsics (px).
    max_range : float
        Points with ``Z > max_range`` (m), or not ``Z > 0``, are NaN.

    Returns
    -------
    points : (H*W, 3) float32, NaN rows where there is no point
    finite : int
        Pixels with a finite disparity (the stereo coverage's numerator).
    """
    d = np.ascontiguousarray(disparity, dtype=np.float32)
    f32 = np.float32
    return _disparity_points(d, f32(fb), f32(cx), f32(cy), f32(fx), f32(fy), f32(max_range))


@numba.njit(cache=True, nogil=True)
def _ground_cells(points, cell):  # pragma: no cover - compiled
    n = points.shape[0]
    flat = np.empty(n, np.int64)
    fx = np.empty(n, np.float64)
    fy = np.empty(n, np.float64)
    x_lo, x_hi, y_lo, y_hi = np.inf, -np.inf, np.inf, -np.inf  # in registers, not in an array
    m = 0
    for i in range(n):
        x, y, z = points[i, 0], points[i, 1], points[i, 2]
        if np.isfinite(x) and np.isfinite(y) and np.isfinite(z):
            a = np.floor(np.float64(x) / cell)  # as _ground_cell_coordinates
            b = np.floor(np.float64(y) / cell)
            flat[m] = i
            fx[m] = a
            fy[m] = b
            x_lo = min(x_lo, a)
            x_hi = max(x_hi, a)
            y_lo = min(y_lo, b)
            y_hi = max(y_hi, b)
            m += 1
    return flat[:m], fx[:m], fy[:m], np.array([x_lo, x_hi, y_lo, y_hi])


def ground_cells(points: np.ndarray, cell: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """:func:`ground_cell_coordinates` (without ``valid``) and the cells' bounding box, in one pass.

    Parameters
    ----------
    points : (N, 3) float array
    cell : float
        Cell edge (m).

    Returns
    -------
    flat : (M,) int64 indices of the points with finite coordinates, ascending
    ix, iy : (M,) float64 whole numbers ``floor(x / cell)``, ``floor(y / cell)``
    bounds : (4,) float64 ``(min ix, max ix, min iy, max iy)`` (inf, -inf when M = 0)
    """
    return _ground_cells(np.ascontiguousarray(points), float(cell))


@numba.njit(cache=True, nogil=True)
def _dense_patch_moments(points, flat, fx, fy, x0, y0, nx, ny, n_pixels, values, up):  # pragma: no cover - compiled
    m = flat.shape[0]
    key = np.empty(m, np.int64)
    lut = np.zeros(nx * ny, np.int32)
    for j in range(m):
        k = (np.int64(fx[j]) - x0) * ny + (np.int64(fy[j]) - y0)
        key[j] = k
        lut[k] = 1
    n = 0
    for k in range(nx * ny):  # cells numbered in lexicographic (ix, iy) order, as _dense_cell_ids
        if lut[k]:
            lut[k] = n
            n += 1
        else:
            lut[k] = -1
    cells = np.empty((n, 2), np.int64)
    for k in range(nx * ny):
        if lut[k] >= 0:
            cells[lut[k], 0] = k // ny + x0
            cells[lut[k], 1] = k % ny + y0
    ids = np.full(n_pixels, -1, np.int32)
    # Neighbouring pixels mostly share a patch (a 640 px row crosses ~20): the passes below go run by run, each run's
    # sums made in registers from the patch's sums so far and stored when the run ends. The additions are those of
    # _moments_by_id and _sums_by_id, in the same order (the same numbers), without a trip through memory for each
    # (each sum is a chain of dependent additions: in registers the chains of a pass run side by side).
    run_start = np.empty(m + 1, np.int64)
    runs = 0
    previous = -1
    for j in range(m):
        p = lut[key[j]]
        key[j] = p
        ids[flat[j]] = p
        if p != previous:
            run_start[runs] = j
            runs += 1
            previous = p
    run_start[runs] = m
    c = values.shape[1]
    count = np.zeros(n, np.int64)
    mean = np.zeros((n, 3), np.float64)
    vsum = np.zeros((n, c), np.float64)
    for r in range(runs):
        a, b = run_start[r], run_start[r + 1]
        p = key[a]
        count[p] += b - a
        s0, s1, s2 = mean[p, 0], mean[p, 1], mean[p, 2]
        for j in range(a, b):
            i = flat[j]
            s0 += points[i, 0]
            s1 += points[i, 1]
            s2 += points[i, 2]
        mean[p, 0], mean[p, 1], mean[p, 2] = s0, s1, s2
        q = 0
        while q + 3 <= c:  # the values three channels at a time (each in its pixels' order), then one at a time
            t0, t1, t2 = vsum[p, q], vsum[p, q + 1], vsum[p, q + 2]
            for j in range(a, b):
                i = flat[j]
                t0 += values[i, q]
                t1 += values[i, q + 1]
                t2 += values[i, q + 2]
            vsum[p, q], vsum[p, q + 1], vsum[p, q + 2] = t0, t1, t2
            q += 3
        for e in range(q, c):
            t0 = vsum[p, e]
            for j in range(a, b):
                t0 += values[flat[j], e]
            vsum[p, e] = t0
    # Summed without a test per value (half the time): a sum is finite only if every value in it was, and then all of
    # the patch's pixels counted. Where one is not, its patch and channel are summed again leaving those values out.
    vcount = np.empty((n, c), np.int64)
    redo = np.zeros((n, c), np.bool_)
    again = False
    for p in range(n):
        for q in range(c):
            vcount[p, q] = count[p]
            if not np.isfinite(vsum[p, q]):
                redo[p, q] = True
                vsum[p, q] = 0.0
                vcount[p, q] = 0
                again = True
    if again:  # in the pixels' order, as _sums_by_id
        for j in range(m):
            p = key[j]
            for q in range(c):
                if redo[p, q]:
                    v = values[flat[j], q]
                    if np.isfinite(v):
                        vsum[p, q] += v
                        vcount[p, q] += 1
    for p in range(n):
        for a in range(3):
            mean[p, a] /= count[p]
    cov = np.zeros((n, 3, 3), np.float64)
    h_min = np.full(n, np.inf)
    h_max = np.full(n, -np.inf)
    for r in range(runs):  # second pass: centred products (no cancellation), run by run as the first
        a, b = run_start[r], run_start[r + 1]
        p = key[a]
        m0, m1, m2 = mean[p, 0], mean[p, 1], mean[p, 2]
        c00, c01, c02 = cov[p, 0, 0], cov[p, 0, 1], cov[p, 0, 2]
        c11, c12, c22 = cov[p, 1, 1], cov[p, 1, 2], cov[p, 2, 2]
        lo, hi = h_min[p], h_max[p]
        for j in range(a, b):
            i = flat[j]
            x, y, z = points[i, 0], points[i, 1], points[i, 2]
            d0, d1, d2 = x - m0, y - m1, z - m2
            c00 += d0 * d0
            c01 += d0 * d1
            c02 += d0 * d2
            c11 += d1 * d1
            c12 += d1 * d2
            c22 += d2 * d2
            h = x * up[0] + y * up[1] + z * up[2]
            lo = min(lo, h)
            hi = max(hi, h)
        cov[p, 0, 0], cov[p, 0, 1], cov[p, 0, 2] = c00, c01, c02
        cov[p, 1, 1], cov[p, 1, 2], cov[p, 2, 2] = c11, c12, c22
        h_min[p], h_max[p] = lo, hi
    for p in range(n):
        for a in range(3):
            for b in range(a, 3):
                cov[p, a, b] /= count[p]
                cov[p, b, a] = cov[p, a, b]
    return ids, cells, count, mean, cov, h_min, h_max, vsum, vcount


def dense_patch_moments(
    points: np.ndarray,
    flat: np.ndarray,
    ix: np.ndarray,
    iy: np.ndarray,
    bounds: np.ndarray,
    values: np.ndarray,
    up: np.ndarray,
) -> tuple[np.ndarray, ...]:
    """The ground cells of the points (numbered as :func:`dense_cell_ids` numbers them), their plane-fit moments (as
    :func:`~pipeline.features.kernels.moments_by_id`) and the sums of per-pixel values over them (as
    :func:`~pipeline.features.kernels.sums_by_id`), in two passes over the points that have a cell.

    Every sum is made in the order of the pixels, as those three kernels make it, so the results are the same
    numbers.

    Parameters
    ----------
    points : (N, 3) float array
        The points of every pixel (N = H*W).
    flat, ix, iy, bounds : from :func:`ground_cells` (M >= 1; the box small enough for a dense table)
    values : (N, C) float array
        Per-pixel values to sum over each cell (non-finite ones left out, per channel).
    up : (3,) float64 unit vector

    Returns
    -------
    ids : (N,) int32 cell number of every pixel, -1 for a pixel without a point
    cells : (n, 2) int64 the cells, in lexicographic order
    count : (n,) int64 points per cell
    mean : (n, 3) float64
    cov : (n, 3, 3) float64, divided by the count
    h_min, h_max : (n,) float64 extremes of the height along ``up``
    value_sums : (n, C) float64
    value_counts : (n, C) int64
    """
    x0, y0 = int(bounds[0]), int(bounds[2])
    nx, ny = int(bounds[1]) - x0 + 1, int(bounds[3]) - y0 + 1
    return _dense_patch_moments(
        np.ascontiguousarray(points),
        np.ascontiguousarray(flat),
        np.ascontiguousarray(ix),
        np.ascontiguousarray(iy),
        x0,
        y0,
        nx,
        ny,
        int(points.shape[0]),
        np.ascontiguousarray(values),
        np.ascontiguousarray(up, dtype=np.float64),
    )


def warm_up() -> None:
    """Compile (or load from numba's cache) the kernels for the dtypes the features stage uses, so that a service's
    first frame does not pay for it."""
    for dtype in (np.float32, np.float64):
        flat, ix, iy = ground_cell_coordinates(np.zeros((2, 3), dtype), 0.2)
    dense_cell_ids(flat, ix.astype(np.int64), iy.astype(np.int64), 2)
    disparity_points(np.ones((2, 2), np.float32), 1.0, 0.5, 0.5, 1.0, 1.0, 8.0)  # the features stage's frame pass
    points = np.zeros((2, 3), np.float32)
    flat, ix, iy, bounds = ground_cells(points, 0.2)
    dense_patch_moments(points, flat, ix, iy, bounds, np.zeros((2, 3), np.float32), np.array([0.0, 0.0, 1.0]))
