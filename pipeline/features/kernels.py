"""Scatter-reductions over patch ids, compiled with numba: the per-patch sums the patch stages repeat every frame.

``np.bincount`` needs one call per channel, a float64 copy of each channel and a boolean gather to drop pixels in
no patch; these kernels make one pass over the pixels in their own dtype, skipping ids < 0 and non-finite values
as they go (6-7 ms -> ~1 ms per 640x480 image; ``terrain bench`` shows it in the color, texture and range stages).
Their agreement with the numpy formulations is a test (tests/pipeline/features/test_kernels.py).

The stereo-to-ground-cell passes are in :mod:`pipeline.features.ground_kernels`, the 3x3 eigen-solver of the plane
fits in :mod:`pipeline.features.eigh3`; :func:`warm_up` warms theirs too.
"""

from __future__ import annotations

import threading

import numba
import numpy as np

__all__ = [
    "ColourIndex",
    "distinct_rows",
    "blend_by_id",
    "moments_by_id",
    "paint_by_id",
    "sums_by_id",
    "warm_up",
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
    from pipeline.features import eigh3, ground_kernels

    ids = np.zeros(2, np.int32)
    for dtype in (np.float32, np.float64):
        sums_by_id(ids, np.zeros((2, 3), dtype), 1)
        sums_by_id(ids, np.zeros((2, 3), dtype), 1, rows=ids)
        moments_by_id(np.zeros((2, 3), dtype), ids, 1, np.array([0.0, 0.0, 1.0]))
    distinct_rows(np.zeros((2, 3), np.float32))
    _distinct_colours(np.zeros((2, 3), np.uint8), np.zeros(1 << 24, np.int32))
    ground_kernels.warm_up()
    eigh3.warm_up()
    paint_by_id(np.zeros(2, np.uint8), ids, 255)  # the class ids the viewers paint
    blend_by_id(
        np.zeros((1, 1, 3), np.uint8),
        np.zeros((2, 2), np.int32),
        np.zeros(1, np.uint8),
        np.zeros((1, 3, 256), np.uint8),
        step=2,
    )  # ros-images' overlays
