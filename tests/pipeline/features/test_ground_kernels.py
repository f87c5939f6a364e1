"""The compiled stereo-to-ground-cell passes agree with their numpy formulations and with the scatter kernels."""

import numpy as np
import pytest

from pipeline.features.ground_kernels import (
    dense_cell_ids,
    dense_patch_moments,
    disparity_points,
    ground_cell_coordinates,
    ground_cells,
)
from pipeline.features.kernels import moments_by_id, sums_by_id


def _numpy_points(d: np.ndarray, fb: float, cx: float, cy: float, fx: float, fy: float, max_range: float) -> np.ndarray:
    """The straightforward float32 formulation (the features stage's before the kernel)."""
    h, w = d.shape
    with np.errstate(divide="ignore", invalid="ignore"):
        z = fb / d
    z[~(z > 0) | (z > max_range)] = np.nan
    u = (np.arange(w, dtype=np.float32) - cx) / fx
    v = (np.arange(h, dtype=np.float32) - cy) / fy
    out = np.empty((h, w, 3), np.float32)
    out[..., 0] = u[None, :] * z
    out[..., 1] = v[:, None] * z
    out[..., 2] = z
    return out.reshape(-1, 3)


@pytest.mark.parametrize("max_range", [8.0, 7.3, 1e9])
def test_disparity_points_equal_the_float32_numpy_formulation(max_range):
    rng = np.random.default_rng(8)
    d = rng.uniform(-2.0, 130.0, (48, 64)).astype(np.float32)
    d[rng.random(d.shape) < 0.2] = np.nan
    d[0, :4] = [0.0, -0.0, np.inf, -np.inf]
    d[1, :3] = np.float32(640.0 * 0.19 / max_range) if max_range < 1e6 else 1.0  # at the range limit
    args = (640.0 * 0.19, 31.5, 23.5, 640.0, 639.9999999999999)
    points, finite = disparity_points(d, *args, max_range)
    np.testing.assert_array_equal(points, _numpy_points(d, *args, max_range))
    assert finite == np.isfinite(d).sum()


def test_ground_cells_are_the_coordinates_with_their_bounds():
    rng = np.random.default_rng(9)
    pts = rng.normal(0, 3, (5000, 3)).astype(np.float32)
    pts[rng.random(5000) < 0.1, rng.integers(0, 3)] = np.nan
    pts[:3] = [[0.2, -0.2, 0.0], [0.6, 0.4, 1.0], [-0.0, 1e-9, 0.0]]  # on cell edges
    flat, ix, iy, bounds = ground_cells(pts, 0.2)
    ref = ground_cell_coordinates(pts, 0.2)
    for got, expected in zip((flat, ix, iy), ref, strict=True):
        np.testing.assert_array_equal(got, expected)
    np.testing.assert_array_equal(bounds, [ix.min(), ix.max(), iy.min(), iy.max()])
    _, _, _, empty = ground_cells(np.full((4, 3), np.nan, np.float32), 0.2)
    np.testing.assert_array_equal(empty, [np.inf, -np.inf, np.inf, -np.inf])


@pytest.mark.parametrize("channels", [1, 3, 4])
def test_dense_patch_moments_equal_the_three_kernels_one_after_the_other(channels):
    """The same ids, cells and counts as dense_cell_ids, the same moments as moments_by_id and the same sums as
    sums_by_id, bit for bit (every sum in the pixels' order), with non-finite values left out per channel."""
    rng = np.random.default_rng(10)
    h, w = 60, 80
    # a smooth surface seen by a camera: neighbouring pixels share cells, as in a frame
    yy, xx = np.mgrid[0:h, 0:w]
    pts = np.stack([xx * 0.013 - 0.3, yy * 0.011 + 0.1, 0.02 * np.sin(xx / 7.0)], axis=-1).reshape(-1, 3)
    pts = (pts + rng.normal(0, 0.004, pts.shape)).astype(np.float32)
    pts[rng.random(h * w) < 0.15] = np.nan
    values = rng.random((h * w, channels)).astype(np.float32)
    values[rng.random(h * w) < 0.02, 0] = np.nan  # a patch or two with a value left out
    values[7, -1] = np.inf
    up = np.array([0.0, 0.6, 0.8])
    flat, ix, iy, bounds = ground_cells(pts, 0.2)
    fused = dense_patch_moments(pts, flat, ix, iy, bounds, values, up)
    ids, cells, count, mean, cov, h_min, h_max, sums, counts = fused
    ref_ids, ref_cells, ref_counts = dense_cell_ids(flat, ix.astype(np.int64), iy.astype(np.int64), h * w)
    np.testing.assert_array_equal(ids, ref_ids)
    np.testing.assert_array_equal(cells, ref_cells)
    np.testing.assert_array_equal(count, ref_counts)
    for got, expected in zip((count, mean, cov, h_min, h_max), moments_by_id(pts, ids, len(cells), up), strict=True):
        np.testing.assert_array_equal(got, expected)
    ref_sums, ref_value_counts = sums_by_id(ids, values, len(cells))
    np.testing.assert_array_equal(sums, ref_sums)
    np.testing.assert_array_equal(counts, ref_value_counts)
    assert (counts[:, 0] < count).any() and len(cells) > 10  # the case of values left out was met
