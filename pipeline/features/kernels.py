"""Scatter-reductions over patch ids, compiled with numba: the per-patch sums the patch stages repeat every frame.

``np.bincount`` needs one call per channel, a float64 copy of each channel and a boolean gather to drop pixels in
no patch; these kernels make one pass over the pixels in their own dtype, skipping ids < 0 and non-finite values
as they go (6-7 ms -> ~1 ms per 640x480 image; ``terrain bench`` shows it in the color, texture and range stages).
Their agreement with the numpy formulations is a test (tests/pipeline/test_kernels.py).
"""

from __future__ import annotations

import threading

import numba
import numpy as np

__all__ = [
    "ColourIndex",
    "dense_cell_ids",
    "dense_patch_moments",
    "disparity_points",
    "distinct_rows",
    "eigh_3x3",
    "ground_cell_coordinates",
    "ground_cells",
    "blend_by_id",
    "moments_by_id",
    "paint_by_id",
    "sums_by_id",
]


@numba.njit(cache=True, nogil=True)
def _sums_by_id(ids, values, n, rows):  # pragma: no cover - compiled
    c = values.shape[1]
    sums = np.zeros((n, c), np.float64)
    counts = np.zeros((n, c), np.int64)
    for i in range(ids.shape[0]):
        p = ids[i]
        if p < 0:
            continue
        r = i
        if rows is not None:  # numba compiles one version per case: no test in the None one
            r = rows[i]
        for j in range(c):
            v = values[r, j]
            if np.isfinite(v):
                sums[p, j] += v
                counts[p, j] += 1
    return sums, counts


def sums_by_id(
    ids: np.ndarray, values: np.ndarray, n: int, *, rows: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Per id the sum and the count of the finite values of each channel.

    Parameters
    ----------
    ids : (N,) integer array
        Group of each row, ``< n``; negative = in no group (skipped).
    values : (N, C) float array, or (U, C) with ``rows``
    n : int
        Number of groups.
    rows : (N,) integer array, optional
        Row ``i`` takes its values from ``values[rows[i]]`` (the ``inverse`` of :func:`distinct_rows`): the sums of
        ``values[rows]`` without making that (N, C) array.

    Returns
    -------
    sums : (n, C) float64
    counts : (n, C) int64
        Finite values summed per group and channel.
    """
    rows = None if rows is None else np.ascontiguousarray(rows)
    return _sums_by_id(np.ascontiguousarray(ids), np.ascontiguousarray(values), int(n), rows)


@numba.njit(cache=True, nogil=True)
def _distinct_rows(words, table_bits):  # pragma: no cover - compiled
    n, d = words.shape
    mask = (1 << table_bits) - 1
    table = np.full(1 << table_bits, -1, np.int32)  # slot -> distinct row number, open addressing
    first = np.empty(n, np.int64)
    inverse = np.empty(n, np.int32)
    u = 0
    for i in range(n):
        h = np.uint64(0x9E3779B97F4A7C15)
        for j in range(d):
            h = (h ^ np.uint64(words[i, j])) * np.uint64(0xBF58476D1CE4E5B9)
        slot = np.int64(h >> np.uint64(64 - table_bits))
        while True:
            k = table[slot]
            if k < 0:
                table[slot] = u
                first[u] = i
                inverse[i] = u
                u += 1
                break
            r = first[k]
            same = True
            for j in range(d):
                if words[r, j] != words[i, j]:
                    same = False
                    break
            if same:
                inverse[i] = k
                break
            slot = (slot + 1) & mask
    return first[:u], inverse


def distinct_rows(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The distinct rows of ``x`` (bit for bit) and the distinct row of every row, in one hashed pass.

    A 640x480 camera image holds ~30,000 distinct colours: a per-pixel function of the colour alone (the color
    classifier) is evaluated once per colour. ~3 ms per 640x480 image of float32 colours where ``np.unique`` on the
    packed colours sorts in ~18 ms (:class:`ColourIndex` does 8-bit RGB in ~0.9 ms).

    Parameters
    ----------
    x : (N, d) array of a 1, 2, 4 or 8 byte dtype

    Returns
    -------
    first : (U,) int64
        Index of the first row of each distinct row, in order of first appearance (``x[first]`` are the distinct
        rows).
    inverse : (N,) int32
        ``x[first][inverse]`` equals ``x``.
    """
    x = np.ascontiguousarray(x)
    if x.ndim != 2 or x.dtype.itemsize not in (1, 2, 4, 8):
        raise ValueError(f"x must be (N, d) of a 1, 2, 4 or 8 byte dtype, got {x.dtype} {x.shape}")
    words = x.view(f"u{x.dtype.itemsize}")
    table_bits = max(4, int(2 * len(x) - 1).bit_length())  # at least twice as many slots as rows
    return _distinct_rows(words, table_bits)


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


@numba.njit(cache=True, nogil=True)
def _distinct_colours(rgb, table):  # pragma: no cover - compiled
    n = rgb.shape[0]
    first = np.empty(n, np.int64)
    inverse = np.empty(n, np.int32)
    u = 0
    for i in range(n):
        code = (np.int32(rgb[i, 0]) << 16) | (np.int32(rgb[i, 1]) << 8) | np.int32(rgb[i, 2])
        k = table[code] - 1  # 0 = not seen in this image
        if k < 0:
            k = u
            table[code] = u + 1
            first[u] = i
            u += 1
        inverse[i] = k
    for j in range(u):  # leave the table empty for the next image
        r = first[j]
        table[(np.int32(rgb[r, 0]) << 16) | (np.int32(rgb[r, 1]) << 8) | np.int32(rgb[r, 2])] = 0
    return first[:u], inverse


class ColourIndex:
    """:func:`distinct_rows` of 8-bit RGB pixels by a direct table of all 2^24 colours: ~0.8 ms per 640x480 image
    against ~3 ms hashing.

    The table (64 MB of address space) is zeroed memory that only the pages of the colours met are ever written:
    a camera's colours cluster, so a few MB are resident. One instance serves one thread at a time (a lock).
    """

    def __init__(self) -> None:
        self._table: np.ndarray | None = None
        self._lock = threading.Lock()

    def __call__(self, rgb: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(first, inverse)`` of the (N, 3) uint8 rows ``rgb``, as :func:`distinct_rows` returns them."""
        rgb = np.ascontiguousarray(rgb)
        if rgb.ndim != 2 or rgb.shape[1] != 3 or rgb.dtype != np.uint8:
            raise ValueError(f"rgb must be (N, 3) uint8, got {rgb.dtype} {rgb.shape}")
        with self._lock:
            if self._table is None:
                self._table = np.zeros(1 << 24, np.int32)  # calloc: pages appear as colours are met
            return _distinct_colours(rgb, self._table)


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
    :func:`moments_by_id`) and the sums of per-pixel values over them (as :func:`sums_by_id`), in two passes over
    the points that have a cell.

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


@numba.njit(cache=True, nogil=True)
def _paint_by_id(values, ids, fill):  # pragma: no cover - compiled
    out = np.empty(ids.size, values.dtype)
    flat = ids.ravel()
    for i in range(flat.shape[0]):
        p = flat[i]
        out[i] = values[p] if p >= 0 else fill
    return out


def paint_by_id(values: np.ndarray, ids: np.ndarray, fill: float | int) -> np.ndarray:
    """Per pixel the value of its id: ``values[ids]``, ``fill`` where the id is negative, in one pass.

    ``np.take`` on a table with the fill appended does the same but first converts the (H, W) int32 ids to intp
    (an 8-byte copy of every id): ~0.5 ms a 640x480 image against ~0.13 ms here, and the ``ros-images`` stage
    paints seven sources a frame.

    Parameters
    ----------
    values : (n,) array
    ids : (H, W) integer array, each ``< n``; negative = no value
    fill : scalar, cast to ``values.dtype``

    Returns
    -------
    (H, W) array of ``values.dtype``
    """
    values = np.ascontiguousarray(values)
    ids = np.ascontiguousarray(ids)
    return _paint_by_id(values, ids, values.dtype.type(fill)).reshape(ids.shape)


@numba.njit(cache=True, nogil=True)
def _blend_by_id(picture, ids, step, labels, table):  # pragma: no cover - compiled
    h, w = picture.shape[0], picture.shape[1]
    out = np.empty_like(picture)
    n, k = labels.shape[0], table.shape[0]
    for y in range(h):
        row = ids[y * step]
        for x in range(w):
            p = row[x * step]
            c = labels[p] if 0 <= p < n else k
            if c < k:
                for b in range(3):
                    out[y, x, b] = table[c, b, picture[y, x, b]]
            else:
                for b in range(3):
                    out[y, x, b] = picture[y, x, b]
    return out


def blend_by_id(
    picture: np.ndarray, ids: np.ndarray, labels: np.ndarray, table: np.ndarray, *, step: int = 1
) -> np.ndarray:
    """Each pixel of a picture through its class's table: ``table[labels[ids], band, picture]``, in one pass.

    What painting the labels through the ids (:func:`paint_by_id`), three table lookups of the class colours, a
    blend and a masked copy make in six passes over the picture (``services.viewer.foxglove.class_overlay``),
    made in one: the blend of every (class, band, value) is the (k, 3, 256) ``table``.

    Parameters
    ----------
    picture : (h, w, 3) uint8
        The picture at the ids' ``step``: ``h = ceil(H / step)``, ``w = ceil(W / step)``.
    ids : (H, W) integer array
        Patch id of each full-size pixel (negative or ``>= n``: no patch); pixel ``(y, x)`` of the picture is
        pixel ``(step y, step x)`` of the ids.
    labels : (n,) uint8
        Class id of each patch; ids ``>= k`` (255: unknown) keep the picture.
    table : (k, 3, 256) uint8
        ``table[c, b, v]``: the value of band ``b`` of a pixel of class ``c`` whose picture value is ``v``.
    step : int
        The picture's pixel step in the ids.

    Returns
    -------
    (h, w, 3) uint8
        ``table[c, b, picture[y, x, b]]`` where the pixel's patch has class ``c < k``, else the picture's pixel.

    Raises
    ------
    ValueError
        For arrays of other dtypes or shapes (a picture larger than the ids at the step).
    """
    picture, ids = np.ascontiguousarray(picture), np.ascontiguousarray(ids)
    labels, table, step = np.ascontiguousarray(labels), np.ascontiguousarray(table), int(step)
    if picture.dtype != np.uint8 or picture.ndim != 3 or picture.shape[2] != 3:
        raise ValueError(f"picture must be (h, w, 3) uint8, got {picture.dtype} {picture.shape}")
    if step < 1 or ids.ndim != 2 or ids.dtype.kind not in "iu":
        raise ValueError(f"ids must be (H, W) integers and step >= 1, got {ids.dtype} {ids.shape}, step {step}")
    if picture.shape[:2] != (-(-ids.shape[0] // step), -(-ids.shape[1] // step)):
        raise ValueError(f"picture {picture.shape[:2]} is not the ids {ids.shape} at step {step}")
    if labels.dtype != np.uint8 or labels.ndim != 1:
        raise ValueError(f"labels must be (n,) uint8, got {labels.dtype} {labels.shape}")
    if table.dtype != np.uint8 or table.ndim != 3 or table.shape[1:] != (3, 256):
        raise ValueError(f"table must be (k, 3, 256) uint8, got {table.dtype} {table.shape}")
    return _blend_by_id(picture, ids, step, labels, table)


def warm_up() -> None:
    """Compile (or load from numba's cache) the kernels for the dtypes the stages use, so that a service's first
    frame does not pay for it (~1 s)."""
    ids = np.zeros(2, np.int32)
    for dtype in (np.float32, np.float64):
        sums_by_id(ids, np.zeros((2, 3), dtype), 1)
        sums_by_id(ids, np.zeros((2, 3), dtype), 1, rows=ids)
        moments_by_id(np.zeros((2, 3), dtype), ids, 1, np.array([0.0, 0.0, 1.0]))
    distinct_rows(np.zeros((2, 3), np.float32))
    _distinct_colours(np.zeros((2, 3), np.uint8), np.zeros(1 << 24, np.int32))
    for dtype in (np.float32, np.float64):
        flat, ix, iy = ground_cell_coordinates(np.zeros((2, 3), dtype), 0.2)
    dense_cell_ids(flat, ix.astype(np.int64), iy.astype(np.int64), 2)
    disparity_points(np.ones((2, 2), np.float32), 1.0, 0.5, 0.5, 1.0, 1.0, 8.0)  # the features stage's frame pass
    points = np.zeros((2, 3), np.float32)
    flat, ix, iy, bounds = ground_cells(points, 0.2)
    dense_patch_moments(points, flat, ix, iy, bounds, np.zeros((2, 3), np.float32), np.array([0.0, 0.0, 1.0]))
    eigh_3x3(np.eye(3)[None])
    paint_by_id(np.zeros(2, np.uint8), ids, 255)  # the class ids the viewers paint
    blend_by_id(
        np.zeros((1, 1, 3), np.uint8),
        np.zeros((2, 2), np.int32),
        np.zeros(1, np.uint8),
        np.zeros((1, 3, 256), np.uint8),
        step=2,
    )  # ros-images' overlays
