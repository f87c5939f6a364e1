"""The patch grid: pixel -> terrain-patch assignment, patch averages and patch ground truth (§3.1.1, §3.4, §4.2.1).

Range features are defined over 20 cm x 20 cm ground patches (the rover's wheel diameter, §2.5.1 [1]_), so every
pixel-wise quantity is brought onto the same patches before fusion: posteriors are averaged (Eq. 17), colour and
texture features are averaged (Eq. 22-23), and hand-labelled pixels are turned into patch truth (Eq. 25).

A :class:`PatchGrid` is the one shared description of the patches of an image: an ``(H, W)`` int32 map of patch
ids (``-1`` = pixel in no patch) with ids ``0 .. n_patches-1`` compact, plus each patch's cell index and pixel
count. :func:`ground_patches` builds it from 3-D points (ground cells), :func:`block_patches` from image blocks
where there is no range data. Everything here is vectorised with ``np.bincount``; there is no loop per patch.

References
----------
.. [1] Halatci, L. (2006). Vision-based terrain classification and classifier fusion for planetary exploration rovers.
   S.M. thesis, Department of Mechanical Engineering, Massachusetts Institute of Technology. §2.5.1, §3.1.1, §3.4,
   §4.2.1, Eq. 17, 22-23, 25.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Literal

import numpy as np

from pipeline.classes import UNKNOWN
from pipeline.features.ground_kernels import (
    dense_cell_ids,
    dense_patch_moments,
    ground_cell_coordinates,
    ground_cells,
)
from pipeline.features.kernels import moments_by_id, paint_by_id, sums_by_id

log = logging.getLogger(__name__)

__all__ = [
    "cell_keys",
    "GroundPatchMoments",
    "PatchGrid",
    "block_patches",
    "ground_patch_moments",
    "ground_patches",
    "majority_patch_truth",
    "mars_patch_truth",
    "paint_patches",
    "patch_label_counts",
    "patch_mean",
    "patch_mean_of_rows",
    "patch_points",
]

_INT32_MAX = np.iinfo(np.int32).max
# a dense cell-key table is used instead of sorting when the cells' bounding box is at most this many cells
# (plus a multiple of the pixel count); both give identical ids
_DENSE_MAX_CELLS = 4_000_000


@dataclass(frozen=True)
class PatchGrid:
    """The patches of one image.

    Attributes
    ----------
    ids : (H, W) int32 array
        Patch id of each pixel, ``0 .. n_patches-1``; ``-1`` for a pixel in no patch (no 3-D point, masked out).
    n_patches : int
        Number of patches; every id in ``0 .. n_patches-1`` has at least one pixel.
    cells : (n_patches, 2) int32 array
        For ``kind == "ground"`` the ground-cell index ``(floor(x / cell_size), floor(y / cell_size))`` of each
        patch; for ``kind == "block"`` the block ``(row, col)``. Patches are numbered in lexicographic order of
        ``cells``.
    counts : (n_patches,) int64 array
        Pixels per patch (``N`` of Eq. 17, 23, 25).
    cell_size : float
        Cell edge: metres for ``kind == "ground"``, pixels for ``kind == "block"``.
    kind : {"ground", "block"}
        How the patches were made.
    """

    ids: np.ndarray
    n_patches: int
    cells: np.ndarray
    counts: np.ndarray
    cell_size: float
    kind: Literal["ground", "block"]

    @property
    def shape(self) -> tuple[int, int]:
        """Image shape ``(H, W)``."""
        return (int(self.ids.shape[0]), int(self.ids.shape[1]))

    def cell_centers(self) -> np.ndarray:
        """Centres of the ground cells, ``(n_patches, 2)`` float64 ``(x, y)`` metres (``kind == "ground"`` only)."""
        if self.kind != "ground":
            raise ValueError(f"cell_centers: grid kind is {self.kind!r}, not 'ground'")
        return (self.cells.astype(np.float64) + 0.5) * self.cell_size


def cell_keys(cells: np.ndarray) -> np.ndarray:
    """One int64 per ground cell index (n, 2) -> (n,): x in the high 32 bits, y's 32 bits in the low ones (unique
    for int32 indices; a key to match, sort or look cells up by)."""
    c = np.asarray(cells, dtype=np.int64).reshape(-1, 2)
    return (c[:, 0] << 32) ^ (c[:, 1] & 0xFFFFFFFF)


def _valid_mask(valid: np.ndarray | None, shape: tuple[int, ...]) -> np.ndarray | None:
    if valid is None:
        return None
    valid = np.asarray(valid)
    if valid.shape != shape:
        raise ValueError(f"valid must have shape {shape}, got {valid.shape}")
    if valid.dtype != bool:
        raise ValueError(f"valid must be a bool array, got dtype {valid.dtype}")
    return valid


def _compact(ix: np.ndarray, iy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Compact ids of the cells ``(ix, iy)`` (int64, 1-D, not empty), numbered in lexicographic cell order, by
    ``np.unique(return_inverse=True)`` on the packed key ``(ix << 32) + (iy + 2**31)``: for cells too spread out for
    :func:`~pipeline.features.ground_kernels.dense_cell_ids`'s table (the same numbering). Returns
    ``(inverse (N,) int64, cells (n, 2) int64)``."""
    key = (ix << 32) + (iy + 2**31)
    ukey, inverse = np.unique(key, return_inverse=True)
    cells = np.stack([ukey >> 32, (ukey & 0xFFFFFFFF) - 2**31], axis=1)
    return inverse.ravel(), cells


def _grid(
    shape: tuple[int, int],
    flat_pixels: np.ndarray,
    ix: np.ndarray,
    iy: np.ndarray,
    cell_size: float,
    kind: Literal["ground", "block"],
) -> PatchGrid:
    n_pixels = shape[0] * shape[1]
    if ix.size == 0:
        ids, cells, counts = np.full(n_pixels, -1, np.int32), np.zeros((0, 2), np.int64), np.zeros(0, np.int64)
    elif _dense_box(ix, iy):  # one compiled pass over a dense cell table (O(N), ~5x faster than sorting)
        ids, cells, counts = dense_cell_ids(flat_pixels, ix, iy, n_pixels)
    else:
        inverse, cells = _compact(ix, iy)
        ids = np.full(n_pixels, -1, np.int32)
        ids[flat_pixels] = inverse
        counts = np.bincount(inverse, minlength=int(cells.shape[0])).astype(np.int64)
    return PatchGrid(ids.reshape(shape), int(cells.shape[0]), cells.astype(np.int32), counts, float(cell_size), kind)


def _dense_box(ix: np.ndarray, iy: np.ndarray, bounds: np.ndarray | None = None) -> bool:
    """Whether the cells' bounding box (``(min ix, max ix, min iy, max iy)``, else found) is small enough for a dense
    key table (else sorting is cheaper)."""
    if bounds is None:
        bounds = np.array([ix.min(), ix.max(), iy.min(), iy.max()], dtype=np.float64)
    if max(-bounds[0], bounds[1], -bounds[2], bounds[3]) >= _INT32_MAX:
        return False  # ground_patches refuses these
    nx, ny = int(bounds[1]) - int(bounds[0]) + 1, int(bounds[3]) - int(bounds[2]) + 1
    return nx * ny <= _DENSE_MAX_CELLS + 4 * ix.size


def ground_patches(points: np.ndarray, *, cell_size: float = 0.2, valid: np.ndarray | None = None) -> PatchGrid:
    """Assign each pixel with a 3-D point to its ground cell (§2.5.1: 20 cm x 20 cm grid patches).

    Parameters
    ----------
    points : (H, W, 3) float array
        Point of each pixel in metres in a ground-aligned frame (rover or world frame, REP 103: x forward, y left,
        z up). A pixel with any non-finite coordinate (NaN = no stereo match) has no point.
    cell_size : float, keyword-only
        Cell edge in metres; 0.2 is the thesis's wheel diameter.
    valid : (H, W) bool array, optional, keyword-only
        Extra mask; pixels where it is False get no patch.

    Returns
    -------
    PatchGrid
        ``kind == "ground"``; pixel ``(u, v)`` with point ``(x, y, z)`` is in cell
        ``(floor(x / cell_size), floor(y / cell_size))``; cells numbered in lexicographic order.

    Raises
    ------
    ValueError
        If ``points`` is not ``(H, W, 3)``, ``cell_size`` is not positive, ``valid`` does not match, or a cell index
        overflows int32 (points ~4e8 cell sizes away: a bad frame).
    """
    points = np.asarray(points)
    if points.ndim != 3 or points.shape[2] != 3:
        raise ValueError(f"points must be (H, W, 3), got shape {points.shape}")
    if not np.issubdtype(points.dtype, np.floating):
        raise ValueError(f"points must be a float array, got dtype {points.dtype}")
    if not (np.isfinite(cell_size) and cell_size > 0):
        raise ValueError(f"cell_size must be a positive number of metres, got {cell_size}")
    shape = (int(points.shape[0]), int(points.shape[1]))
    valid = _valid_mask(valid, shape)
    flat, ix, iy = ground_cell_coordinates(points.reshape(-1, 3), cell_size, None if valid is None else valid.ravel())
    reach = max(-ix.min(), ix.max(), -iy.min(), iy.max()) if flat.size else 0.0
    if reach >= _INT32_MAX:
        raise ValueError(f"points: cell index overflows int32 (|x| or |y| up to {reach * cell_size:.3g} m)")
    grid = _grid(shape, flat, ix.astype(np.int64), iy.astype(np.int64), cell_size, "ground")
    log.debug("ground_patches: %d pixels in %d cells of %.3g m", flat.size, grid.n_patches, cell_size)
    return grid


@dataclass(frozen=True)
class GroundPatchMoments:
    """The ground patches of one image with their points' moments and the patch means of per-pixel values.

    Attributes
    ----------
    grid : PatchGrid
        As :func:`ground_patches` makes it.
    count : (n_patches,) int64
        Points per patch (``grid.counts``).
    mean : (n_patches, 3) float64
        Centroid of each patch's points (Eq. 15).
    cov : (n_patches, 3, 3) float64
        Their covariance, divided by the count (Eq. 14).
    h_min, h_max : (n_patches,) float64
        Extremes of the points' height along ``up``.
    value_means : (n_patches, C) float64
        :func:`patch_mean` of the per-pixel values.
    """

    grid: PatchGrid
    count: np.ndarray
    mean: np.ndarray
    cov: np.ndarray
    h_min: np.ndarray
    h_max: np.ndarray
    value_means: np.ndarray


def ground_patch_moments(
    points: np.ndarray, values: np.ndarray, *, cell_size: float = 0.2, up: np.ndarray | None = None
) -> GroundPatchMoments:
    """:func:`ground_patches`, the moments of each patch's points (the plane fits' input,
    :func:`pipeline.features.range_features.patch_moments`) and :func:`patch_mean` of ``values``, together.

    One compiled pass finds the pixels with a point and their cells' bounding box, and a second numbers the cells,
    assigns the pixels and sums the points and the values; a third makes the centred second moments. Only pixels with
    a point are visited after the first pass. The numbers are those of the three functions run one after the other
    (every sum is made in the same order; a test holds them equal on the bundled traverse). Cells too spread out for
    a dense table (see :func:`ground_patches`) take those three functions.

    Parameters
    ----------
    points : (H, W, 3) float array
        As :func:`ground_patches` takes it; a pixel with a non-finite coordinate has no point.
    values : (H, W, C) float array
        Per-pixel values (e.g. the color features) to average over each patch.
    cell_size : float, keyword-only
    up : (3,) float64 unit vector, optional, keyword-only
        Direction of the heights (default z).

    Returns
    -------
    GroundPatchMoments

    Raises
    ------
    ValueError
        As :func:`ground_patches`; or if ``values`` is not (H, W, C) of the points' image.
    """
    points = np.asarray(points)
    values = np.asarray(values)
    if points.ndim != 3 or points.shape[2] != 3 or not np.issubdtype(points.dtype, np.floating):
        raise ValueError(f"points must be (H, W, 3) floats, got {points.dtype} {points.shape}")
    if values.ndim != 3 or values.shape[:2] != points.shape[:2] or not np.issubdtype(values.dtype, np.floating):
        raise ValueError(f"values must be (H, W, C) floats like the points' image, got {values.dtype} {values.shape}")
    if not (np.isfinite(cell_size) and cell_size > 0):
        raise ValueError(f"cell_size must be a positive number of metres, got {cell_size}")
    up = np.array([0.0, 0.0, 1.0]) if up is None else np.asarray(up, dtype=np.float64)
    shape = (int(points.shape[0]), int(points.shape[1]))
    flat_points = points.reshape(-1, 3)
    flat_values = values.reshape(shape[0] * shape[1], -1)
    flat, ix, iy, bounds = ground_cells(flat_points, cell_size)
    if flat.size == 0 or not _dense_box(ix, iy, bounds):  # no point, or spread out: the functions one by one
        grid = ground_patches(points, cell_size=cell_size)
        count, mean, cov, h_min, h_max = moments_by_id(flat_points, grid.ids.ravel(), grid.n_patches, up)
        return GroundPatchMoments(grid, count, mean, cov, h_min, h_max, patch_mean_of_rows(flat_values, grid))
    ids, cells, count, mean, cov, h_min, h_max, sums, counts = dense_patch_moments(
        flat_points, flat, ix, iy, bounds, flat_values, up
    )
    grid = PatchGrid(ids.reshape(shape), int(cells.shape[0]), cells.astype(np.int32), count, float(cell_size), "ground")
    log.debug("ground_patch_moments: %d pixels in %d cells of %.3g m", flat.size, grid.n_patches, cell_size)
    return GroundPatchMoments(grid, count, mean, cov, h_min, h_max, _means(sums, counts))


def _means(sums: np.ndarray, counts: np.ndarray) -> np.ndarray:
    """Sums over counts, NaN where the count is 0."""
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(counts > 0, sums / np.maximum(counts, 1), np.nan)


def block_patches(shape: tuple[int, int], *, block: int = 16, valid: np.ndarray | None = None) -> PatchGrid:
    """Square image blocks as patches, for data without range (§3.1.1 conversion on an image grid).

    Partial blocks at the right and bottom edges are *included* (smaller patches), so every pixel belongs to a
    patch unless ``valid`` excludes it; their ``counts`` are smaller.

    Parameters
    ----------
    shape : (int, int)
        Image shape ``(H, W)``.
    block : int, keyword-only
        Block edge in pixels.
    valid : (H, W) bool array, optional, keyword-only
        Pixels where it is False get no patch; a block with no valid pixel is no patch.

    Returns
    -------
    PatchGrid
        ``kind == "block"``, ``cells`` = block ``(row, col)``, ``cell_size = block`` (pixels), patches numbered
        row-major over the blocks that have pixels.
    """
    if len(shape) != 2 or min(shape) < 0:
        raise ValueError(f"shape must be (H, W) with H, W >= 0, got {shape}")
    if isinstance(block, bool) or not isinstance(block, int | np.integer) or block < 1:
        raise ValueError(f"block must be a positive int of pixels, got {block!r}")
    shape = (int(shape[0]), int(shape[1]))
    valid = _valid_mask(valid, shape)
    rows = np.arange(shape[0], dtype=np.int64) // block
    cols = np.arange(shape[1], dtype=np.int64) // block
    br = np.broadcast_to(rows[:, None], shape).ravel()
    bc = np.broadcast_to(cols[None, :], shape).ravel()
    flat = np.arange(shape[0] * shape[1]) if valid is None else np.flatnonzero(valid)
    return _grid(shape, flat, br[flat], bc[flat], float(block), "block")


def _check_grid_image(values: np.ndarray, grid: PatchGrid, name: str) -> None:
    if values.shape[:2] != grid.shape:
        raise ValueError(f"{name} has shape {values.shape}, the grid's image is {grid.shape}")


def patch_mean(values: np.ndarray, grid: PatchGrid) -> np.ndarray:
    """Mean of per-pixel values over each patch (Eq. 17 for posteriors, Eq. 22-23 for RGB / HDV features).

    ``P_patch = (1/N) sum_k P_k`` over the ``N`` pixels of the patch. A NaN (or infinite) pixel value is left out
    of that channel's mean for its patch (``N`` counts only the finite values of that channel); a patch with no
    finite value in a channel gets NaN there.

    Parameters
    ----------
    values : (H, W) or (H, W, C) array
        Per-pixel values (any real dtype).
    grid : PatchGrid

    Returns
    -------
    (n_patches,) or (n_patches, C) float64 array
        One row per patch; the rank follows ``values`` (a 2-D image gives a 1-D result).

    Examples
    --------
    A 2x4 image in 2x2 blocks: patch 0 holds the values 0, 1, 4, 5 and patch 1 the values 2, 3, 6, 7.

    >>> import numpy as np
    >>> grid = block_patches((2, 4), block=2)
    >>> print(grid.ids)
    [[0 0 1 1]
     [0 0 1 1]]
    >>> print(patch_mean(np.arange(8.0).reshape(2, 4), grid))
    [2.5 4.5]
    """
    values = np.asarray(values)
    if values.ndim not in (2, 3):
        raise ValueError(f"values must be (H, W) or (H, W, C), got shape {values.shape}")
    _check_grid_image(values, grid, "values")
    if not (np.issubdtype(values.dtype, np.floating) or np.issubdtype(values.dtype, np.integer)):
        raise ValueError(f"values must be real numbers, got dtype {values.dtype}")
    squeeze = values.ndim == 2
    out = patch_mean_of_rows(values.reshape(grid.shape[0] * grid.shape[1], -1), grid)
    return out[:, 0] if squeeze else out


def patch_mean_of_rows(values: np.ndarray, grid: PatchGrid, rows: np.ndarray | None = None) -> np.ndarray:
    """:func:`patch_mean` of pixel values given as rows: ``values[rows]`` (rows = each pixel's distinct value, the
    inverse of :func:`pipeline.features.kernels.distinct_rows`), or ``values`` itself, one row per pixel.

    Parameters
    ----------
    values : (U, C) or, without ``rows``, (H*W, C) real array
    grid : PatchGrid
    rows : (H*W,) integer array, optional

    Returns
    -------
    (n_patches, C) float64
    """
    if not np.issubdtype(values.dtype, np.floating):
        values = values.astype(np.float64)
    # one compiled pass, NaN/inf left out
    sums, counts = sums_by_id(grid.ids.ravel(), values, grid.n_patches, rows=rows)
    return _means(sums, counts)


def patch_points(points: np.ndarray, grid: PatchGrid) -> tuple[np.ndarray, np.ndarray]:
    """The points of every pixel and their patch ids: the input of ``range_features``, as views (no copy).

    Parameters
    ----------
    points : (H, W, 3) float array
    grid : PatchGrid

    Returns
    -------
    points : (H*W, 3) view of ``points``
    patch_ids : (H*W,) int32 view of ``grid.ids``; -1 for a pixel in no patch (``range_features`` skips those, and
        points with a non-finite coordinate).
    """
    points = np.asarray(points)
    if points.ndim != 3 or points.shape[2] != 3:
        raise ValueError(f"points must be (H, W, 3), got shape {points.shape}")
    _check_grid_image(points, grid, "points")
    return points.reshape(-1, 3), grid.ids.ravel()


def paint_patches(patch_values: np.ndarray, grid: PatchGrid, *, fill: float | int = UNKNOWN) -> np.ndarray:
    """Per-pixel image of per-patch values (e.g. patch labels for Fig. 4.2-style displays).

    Parameters
    ----------
    patch_values : (n_patches,) or (n_patches, C) array
    grid : PatchGrid
    fill : scalar, keyword-only
        Value of pixels in no patch (default ``UNKNOWN`` = 255).

    Returns
    -------
    (H, W) or (H, W, C) array of ``patch_values.dtype``.
    """
    patch_values = np.asarray(patch_values)
    if patch_values.ndim not in (1, 2) or patch_values.shape[0] != grid.n_patches:
        raise ValueError(
            f"patch_values must be ({grid.n_patches},) or ({grid.n_patches}, C), got shape {patch_values.shape}"
        )
    if patch_values.ndim == 1 and grid.ids.dtype == np.int32:  # one compiled pass (class ids: the viewers)
        return paint_by_id(patch_values, grid.ids, fill)
    table = np.concatenate([patch_values, np.full((1, *patch_values.shape[1:]), fill, patch_values.dtype)])
    return np.take(table, grid.ids, axis=0)  # id -1 picks the appended fill row; take: ~2x numpy's fancy indexing


def patch_label_counts(labels: np.ndarray, grid: PatchGrid, *, n_classes: int) -> np.ndarray:
    """Pixels of each class in each patch (the ``r``, ``m``, ``u``, ``N`` of Eq. 25).

    Parameters
    ----------
    labels : (H, W) integer array
        Class id per pixel; an id ``>= n_classes`` (e.g. ``UNKNOWN`` = 255) or negative counts as unknown.
    grid : PatchGrid
    n_classes : int, keyword-only
        Number of known classes.

    Returns
    -------
    (n_patches, n_classes + 1) int64 array
        Column ``k < n_classes`` counts class ``k``; the last column counts unknown pixels. Rows sum to
        ``grid.counts``.
    """
    labels = np.asarray(labels)
    if labels.ndim != 2:
        raise ValueError(f"labels must be (H, W), got shape {labels.shape}")
    _check_grid_image(labels, grid, "labels")
    if not np.issubdtype(labels.dtype, np.integer):
        raise ValueError(f"labels must be an integer array, got dtype {labels.dtype}")
    if isinstance(n_classes, bool) or not isinstance(n_classes, int | np.integer) or n_classes < 1:
        raise ValueError(f"n_classes must be a positive int, got {n_classes!r}")
    ids = grid.ids.ravel()
    in_patch = ids >= 0
    lab = labels.ravel()[in_patch].astype(np.int64)
    lab = np.where((lab < 0) | (lab >= n_classes), n_classes, lab)
    k = n_classes + 1
    counts = np.bincount(ids[in_patch].astype(np.int64) * k + lab, minlength=grid.n_patches * k)
    return counts.reshape(grid.n_patches, k).astype(np.int64)


def _check_counts(counts: np.ndarray) -> np.ndarray:
    counts = np.asarray(counts)
    if counts.ndim != 2 or counts.shape[1] < 2:
        raise ValueError(f"counts must be (n_patches, n_classes + 1), got shape {counts.shape}")
    if not np.issubdtype(counts.dtype, np.integer) or (counts < 0).any():
        raise ValueError("counts must be non-negative integers")
    return counts


def mars_patch_truth(
    counts: np.ndarray, *, rock: int = 0, sand: int = 1, mixed: int = 2, threshold: float = 0.25
) -> np.ndarray:
    """Patch ground truth by the thesis's rule, Eq. 25, checked in its priority order.

    rock if r/N > .25, else mixed if (m + r)/N > .25, else unknown if u/N > .25, else sand; ``N`` is every
    pixel of the patch, unknown included. The inequalities are strict (exactly 0.25 does not pass). A patch with
    ``N = 0`` is unknown.

    Parameters
    ----------
    counts : (n_patches, n_classes + 1) integer array
        From :func:`patch_label_counts`; the last column is the unknown count ``u``.
    rock, sand, mixed : int, keyword-only
        Class ids (columns of ``counts``, and the labels written); defaults are ``pipeline.classes.MARS``.
    threshold : float, keyword-only
        The 0.25 of Eq. 25.

    Returns
    -------
    (n_patches,) uint8 array
        ``rock``, ``mixed``, ``sand`` or ``UNKNOWN`` (255).

    Examples
    --------
    Columns rock, sand, mixed, unknown; 100 pixels a patch. 30 % rock is rock; 20 % rock + 10 % mixed is mixed;
    10 % rock (and rock + mixed) fails both and 30 % unknown makes it unknown; 25 % rock is exactly the threshold,
    not above it, so sand:

    >>> import numpy as np
    >>> print(mars_patch_truth(np.array([[30, 70, 0, 0], [20, 70, 10, 0], [10, 60, 0, 30], [25, 75, 0, 0]])))
    [  0   2 255   1]
    """
    counts = _check_counts(counts)
    n_known = counts.shape[1] - 1
    for name, cid in (("rock", rock), ("sand", sand), ("mixed", mixed)):
        if not 0 <= cid < n_known:
            raise ValueError(f"{name}={cid} is not a class column of counts (n_classes = {n_known})")
    if not 0.0 <= threshold < 1.0:
        raise ValueError(f"threshold must be in [0, 1), got {threshold}")
    total = counts.sum(axis=1)
    n = np.maximum(total, 1).astype(np.float64)
    r, m, u = counts[:, rock] / n, counts[:, mixed] / n, counts[:, -1] / n
    out = np.full(counts.shape[0], sand, np.uint8)
    # assign lowest priority first so that higher priorities overwrite: the result is Eq. 25's if-else chain
    out[u > threshold] = UNKNOWN
    out[(m + r) > threshold] = mixed
    out[r > threshold] = rock
    out[total == 0] = UNKNOWN
    return out


def majority_patch_truth(counts: np.ndarray, *, unknown_fraction: float = 0.25) -> np.ndarray:
    """Patch ground truth for class sets other than Mars (e.g. the beach set): the majority known class.

    unknown if u/N > ``unknown_fraction`` (strict) or the patch has no known pixel, else the most frequent known
    class (ties go to the lowest class id).

    Parameters
    ----------
    counts : (n_patches, n_classes + 1) integer array
        From :func:`patch_label_counts`; the last column counts unknown pixels.
    unknown_fraction : float, keyword-only

    Returns
    -------
    (n_patches,) uint8 array of class ids or ``UNKNOWN`` (255).
    """
    counts = _check_counts(counts)
    if not 0.0 <= unknown_fraction <= 1.0:
        raise ValueError(f"unknown_fraction must be in [0, 1], got {unknown_fraction}")
    known = counts[:, :-1]
    total = counts.sum(axis=1)
    out = np.argmax(known, axis=1).astype(np.uint8)
    unknown = (counts[:, -1] / np.maximum(total, 1) > unknown_fraction) | (known.sum(axis=1) == 0)
    out[unknown] = UNKNOWN
    return out
