"""Tests of pipeline.features.patches: the patch grid, patch means (Eq. 17, 22-23) and patch truth (Eq. 25)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pipeline.classes import MARS, UNKNOWN
from pipeline.features import patches
from pipeline.features.kernels import moments_by_id
from pipeline.features.patches import (
    block_patches,
    ground_patch_moments,
    ground_patches,
    majority_patch_truth,
    mars_patch_truth,
    paint_patches,
    patch_label_counts,
    patch_mean,
    patch_points,
)

ROCK, SAND, MIXED = MARS.index("rock"), MARS.index("sand"), MARS.index("mixed")


def _points(xy: list[list[tuple[float, float]]]) -> np.ndarray:
    a = np.asarray(xy, dtype=np.float32)
    return np.concatenate([a, np.zeros((*a.shape[:2], 1), np.float32)], axis=2)


# ---------------------------------------------------------------- ground_patches


def test_ground_patches_assigns_floor_cells_and_compacts_ids():
    pts = _points([[(0.05, 0.05), (0.15, 0.19), (0.25, 0.05)], [(-0.05, 0.05), (0.05, -0.01), (0.39, 0.0)]])
    pts[1, 2] = np.nan  # no stereo point
    g = ground_patches(pts, cell_size=0.2)
    # cells (floor(x/.2), floor(y/.2)): (0,0) (0,0) (1,0) / (-1,0) (0,-1) none; numbered lexicographically
    assert g.kind == "ground" and g.n_patches == 4
    np.testing.assert_array_equal(g.cells, [[-1, 0], [0, -1], [0, 0], [1, 0]])
    np.testing.assert_array_equal(g.ids, [[2, 2, 3], [0, 1, -1]])
    np.testing.assert_array_equal(g.counts, [1, 1, 2, 1])
    assert g.ids.dtype == np.int32 and g.cells.dtype == np.int32
    np.testing.assert_allclose(g.cell_centers(), [[-0.1, 0.1], [0.1, -0.1], [0.1, 0.1], [0.3, 0.1]])


def test_ground_patches_valid_mask_and_inf():
    pts = _points([[(0.05, 0.05), (0.45, 0.05)], [(0.05, 0.05), (0.45, 0.05)]])
    pts[0, 0, 2] = np.inf
    valid = np.array([[True, False], [True, True]])
    g = ground_patches(pts, valid=valid)
    np.testing.assert_array_equal(g.ids, [[-1, -1], [0, 1]])
    assert g.n_patches == 2


@settings(max_examples=40, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    scale=st.floats(0.1, 1e4),
    cell=st.floats(0.05, 1.0),
)
def test_ground_patches_property_cells_match_points(seed, scale, cell):
    rng = np.random.default_rng(seed)
    pts = (rng.normal(size=(12, 9, 3)) * scale).astype(np.float32)
    pts[rng.random((12, 9)) < 0.2] = np.nan
    g = ground_patches(pts, cell_size=cell)
    has = np.isfinite(pts).all(axis=2)
    assert ((g.ids >= 0) == has).all()
    expect = np.floor(pts[has][:, :2].astype(np.float64) / cell).astype(np.int64)
    np.testing.assert_array_equal(g.cells[g.ids[has]], expect)
    # compact, every id used, distinct ids <-> distinct cells, lexicographic order
    assert g.counts.sum() == has.sum() and (g.counts > 0).all()
    assert len({tuple(c) for c in g.cells}) == g.n_patches
    order = np.lexsort((g.cells[:, 1], g.cells[:, 0]))
    np.testing.assert_array_equal(order, np.arange(g.n_patches))


def test_ground_patches_dense_and_unique_paths_agree(monkeypatch):
    rng = np.random.default_rng(3)
    pts = rng.uniform(-5, 5, size=(40, 50, 3)).astype(np.float32)
    pts[rng.random((40, 50)) < 0.3] = np.nan
    dense = ground_patches(pts)
    monkeypatch.setattr(patches, "_DENSE_MAX_CELLS", -(10**12))  # force np.unique on the packed key
    unique = ground_patches(pts)
    np.testing.assert_array_equal(dense.ids, unique.ids)
    np.testing.assert_array_equal(dense.cells, unique.cells)
    np.testing.assert_array_equal(dense.counts, unique.counts)


def test_ground_patches_sparse_far_cells_use_unique():
    # two points 1000 km apart: the bounding box is 2.5e13 cells, so the sort path must be taken
    pts = _points([[(0.05, 0.05), (1e6, -1e6)]])
    g = ground_patches(pts)
    np.testing.assert_array_equal(g.cells, [[0, 0], [5_000_000, -5_000_000]])


def test_ground_patches_empty_and_errors():
    g = ground_patches(np.full((3, 4, 3), np.nan, np.float32))
    assert g.n_patches == 0 and (g.ids == -1).all() and g.cells.shape == (0, 2)
    with pytest.raises(ValueError, match="points"):
        ground_patches(np.zeros((3, 4, 2), np.float32))
    with pytest.raises(ValueError, match="cell_size"):
        ground_patches(np.zeros((3, 4, 3), np.float32), cell_size=0)
    with pytest.raises(ValueError, match="valid"):
        ground_patches(np.zeros((3, 4, 3), np.float32), valid=np.ones((4, 3), bool))
    with pytest.raises(ValueError, match="overflows"):
        ground_patches(_points([[(1e9, 0.0)]]))


def _one_by_one(pts: np.ndarray, values: np.ndarray, up: np.ndarray):
    """ground_patches, moments_by_id and patch_mean, one after the other: what ground_patch_moments fuses."""
    grid = ground_patches(pts)
    moments = moments_by_id(pts.reshape(-1, 3), grid.ids.ravel(), grid.n_patches, up)
    return grid, moments, patch_mean(values, grid)


def _assert_same(fused, grid, moments, means):
    for name in ("ids", "n_patches", "cells", "counts", "cell_size", "kind"):
        np.testing.assert_array_equal(getattr(fused.grid, name), getattr(grid, name))
    assert fused.grid.cells.dtype == grid.cells.dtype == np.int32 and fused.grid.ids.dtype == np.int32
    for got, expected in zip((fused.count, fused.mean, fused.cov, fused.h_min, fused.h_max), moments, strict=True):
        np.testing.assert_array_equal(got, expected)
    np.testing.assert_array_equal(fused.value_means, means)


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_ground_patch_moments_equal_the_three_functions(dtype):
    rng = np.random.default_rng(21)
    pts = rng.uniform(-1, 1, size=(40, 50, 3)).astype(dtype)
    pts[rng.random((40, 50)) < 0.3] = np.nan
    pts[3, 4, 2] = np.inf
    values = rng.random((40, 50, 3)).astype(np.float32)
    values[rng.random((40, 50)) < 0.1, 1] = np.nan
    up = np.array([0.0, 0.0, 1.0])
    _assert_same(ground_patch_moments(pts, values, cell_size=0.2, up=up), *_one_by_one(pts, values, up))


def test_ground_patch_moments_spread_out_and_empty(monkeypatch):
    up = np.array([0.0, 0.0, 1.0])
    far = _points([[(0.05, 0.05), (1e6, -1e6), (0.07, 0.01)]])  # the sort path
    values = np.arange(9, dtype=np.float32).reshape(1, 3, 3)
    fused = ground_patch_moments(far, values, up=up)
    _assert_same(fused, *_one_by_one(far, values, up))
    np.testing.assert_array_equal(fused.value_means, [[3.0, 4.0, 5.0], [3.0, 4.0, 5.0]])
    nothing = np.full((3, 4, 3), np.nan, np.float32)
    fused = ground_patch_moments(nothing, np.zeros((3, 4, 2), np.float32))
    assert fused.grid.n_patches == 0 and fused.value_means.shape == (0, 2) and (fused.grid.ids == -1).all()
    with pytest.raises(ValueError, match="overflows"):
        ground_patch_moments(_points([[(1e9, 0.0)]]), np.zeros((1, 1, 3), np.float32))
    with pytest.raises(ValueError, match="values"):
        ground_patch_moments(far, np.zeros((1, 2, 3), np.float32))


# ---------------------------------------------------------------- block_patches


def test_block_patches_includes_partial_edge_blocks():
    g = block_patches((5, 7), block=3)
    assert g.kind == "block" and g.n_patches == 6 and g.cell_size == 3.0
    np.testing.assert_array_equal(g.cells, [[0, 0], [0, 1], [0, 2], [1, 0], [1, 1], [1, 2]])
    np.testing.assert_array_equal(g.counts, [9, 9, 3, 6, 6, 2])
    assert g.ids[4, 6] == 5 and g.ids[0, 3] == 1


def test_block_patches_valid_drops_empty_blocks():
    valid = np.ones((4, 4), bool)
    valid[:2, :2] = False  # block (0, 0) empty
    valid[3, 3] = False
    g = block_patches((4, 4), block=2, valid=valid)
    np.testing.assert_array_equal(g.cells, [[0, 1], [1, 0], [1, 1]])
    np.testing.assert_array_equal(g.counts, [4, 4, 3])
    assert g.ids[0, 0] == -1 and g.ids[3, 3] == -1 and g.ids[3, 2] == 2
    with pytest.raises(ValueError, match="block"):
        block_patches((4, 4), block=0)


# ---------------------------------------------------------------- patch_mean (Eq. 17, 22-23)


def test_patch_mean_eq17_averages_posteriors():
    g = block_patches((2, 4), block=2)
    post = np.zeros((2, 4, 2))
    post[..., 0] = [[1.0, 0.5, 0.2, 0.2], [0.0, 0.5, 0.2, 0.2]]
    post[..., 1] = 1 - post[..., 0]
    pm = patch_mean(post, g)
    # Eq. 17: P_patch = (1/N) sum_k P_k ; patch 0 = (1 + .5 + 0 + .5)/4
    np.testing.assert_allclose(pm, [[0.5, 0.5], [0.2, 0.8]])
    assert pm.dtype == np.float64


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), k=st.integers(2, 5))
def test_patch_mean_of_posteriors_sums_to_one(seed, k):
    rng = np.random.default_rng(seed)
    p = rng.random((13, 11, k))
    p /= p.sum(axis=2, keepdims=True)
    g = block_patches((13, 11), block=4)
    np.testing.assert_allclose(patch_mean(p, g).sum(axis=1), 1.0, rtol=1e-12)


def test_patch_mean_excludes_nan_and_handles_2d():
    g = block_patches((2, 4), block=2)
    v = np.array([[1.0, np.nan, np.nan, np.nan], [3.0, 5.0, np.nan, np.nan]])
    out = patch_mean(v, g)  # (H, W) -> (n_patches,)
    assert out.shape == (2,)
    assert out[0] == pytest.approx(3.0)  # (1 + 3 + 5) / 3: the NaN pixel is not in N
    assert np.isnan(out[1])  # no finite value
    rgb = np.stack([v, np.ones_like(v)], axis=2)
    np.testing.assert_allclose(patch_mean(rgb, g), [[3.0, 1.0], [np.nan, 1.0]])


def test_patch_mean_integer_rgb_and_shape_errors():
    g = ground_patches(_points([[(0.05, 0.05), (0.5, 0.5)], [(0.1, 0.1), (np.nan, 0.0)]]))
    rgb = np.array([[[10, 20, 30], [0, 0, 0]], [[20, 40, 60], [255, 255, 255]]], np.uint8)
    np.testing.assert_allclose(patch_mean(rgb, g), [[15, 30, 45], [0, 0, 0]])  # Eq. 22-23
    with pytest.raises(ValueError, match="values"):
        patch_mean(np.zeros((3, 2)), g)


def test_paint_patches_round_trip():
    g = block_patches((6, 6), block=4)
    vals = np.array([3.0, 1.0, 4.0, 1.5])
    img = paint_patches(vals, g)
    np.testing.assert_array_equal(patch_mean(img, g), vals)
    lab = paint_patches(np.array([0, 1], np.uint8), ground_patches(_points([[(0.0, 0.0), (np.nan, 0), (1, 1)]])))
    np.testing.assert_array_equal(lab, [[0, UNKNOWN, 1]])


def test_patch_points_are_views_with_the_patch_ids():
    pts = _points([[(0.05, 0.05), (np.nan, 0.0), (0.5, 0.5)]])
    g = ground_patches(pts)
    p, ids = patch_points(pts, g)
    assert np.shares_memory(p, pts) and np.shares_memory(ids, g.ids)
    np.testing.assert_allclose(p[[0, 2]], [[0.05, 0.05, 0.0], [0.5, 0.5, 0.0]], rtol=1e-6)
    np.testing.assert_array_equal(ids, [0, -1, 1])


# ---------------------------------------------------------------- label counts and Eq. 25


def test_patch_label_counts_unknown_column():
    g = block_patches((2, 4), block=2)
    labels = np.array([[0, 1, 2, 255], [2, 7, 255, 255]], np.uint8)  # 7 >= n_classes: unknown
    c = patch_label_counts(labels, g, n_classes=3)
    np.testing.assert_array_equal(c, [[1, 1, 1, 1], [0, 0, 1, 3]])
    np.testing.assert_array_equal(c.sum(axis=1), g.counts)
    with pytest.raises(ValueError, match="labels"):
        patch_label_counts(labels.astype(float), g, n_classes=3)


def _counts(r: int, s: int, m: int, u: int) -> list[int]:
    row = [0, 0, 0, u]
    row[ROCK], row[SAND], row[MIXED] = r, s, m
    return row


@pytest.mark.parametrize(
    ("r", "s", "m", "u", "expected"),
    [
        (3, 1, 0, 6, ROCK),  # Eq. 25: r/N = .3 > .25 wins although u/N = .6
        (2, 7, 1, 0, MIXED),  # r/N = .2, (m + r)/N = .3
        (0, 3, 3, 4, MIXED),  # (m + r)/N = .3 outranks u/N = .4
        (1, 3, 0, 6, UNKNOWN),  # r/N = .1, (m + r)/N = .1, u/N = .6
        (0, 7, 0, 3, UNKNOWN),  # u/N = .3
        (0, 10, 0, 0, SAND),  # none of the above
        (1, 2, 0, 1, SAND),  # r/N = (m + r)/N = u/N = .25 exactly: no strict inequality holds
        (0, 3, 1, 0, SAND),  # (m + r)/N = .25 exactly: not mixed
        (0, 3, 0, 1, SAND),  # u/N = .25 exactly: not unknown
        (0, 2, 1, 1, SAND),  # m/N = .25 and u/N = .25: both at the boundary
        (0, 0, 0, 0, UNKNOWN),  # empty patch
    ],
)
def test_mars_patch_truth_eq25_branches(r, s, m, u, expected):
    out = mars_patch_truth(np.array([_counts(r, s, m, u)]))
    assert out.dtype == np.uint8
    assert out[0] == expected


def test_mars_patch_truth_vectorised_and_custom_ids():
    counts = np.array([[6, 0, 4, 0], [5, 5, 0, 0], [0, 0, 0, 10]])  # columns: sand, rock, mixed, unknown
    out = mars_patch_truth(counts, rock=1, sand=0, mixed=2)
    np.testing.assert_array_equal(out, [2, 1, UNKNOWN])
    with pytest.raises(ValueError, match="mixed"):
        mars_patch_truth(np.zeros((1, 3), int), mixed=2)


def test_mars_patch_truth_from_label_image():
    g = block_patches((2, 8), block=2)
    labels = np.array(
        [[ROCK, SAND, MIXED, SAND, SAND, SAND, UNKNOWN, UNKNOWN], [SAND, SAND, SAND, SAND, SAND, SAND, SAND, SAND]],
        np.uint8,
    )
    truth = mars_patch_truth(patch_label_counts(labels, g, n_classes=3))
    # block 0: r/N = .25 not > .25, (m + r)/N = .25 -> sand; block 1: m/N = .25 -> sand;
    # block 2: sand; block 3: u/N = .5 -> unknown
    np.testing.assert_array_equal(truth, [SAND, SAND, SAND, UNKNOWN])


def test_majority_patch_truth():
    counts = np.array([[1, 5, 2, 0], [4, 4, 0, 2], [1, 1, 1, 4], [0, 0, 0, 0], [0, 1, 0, 0]])
    np.testing.assert_array_equal(
        majority_patch_truth(counts),
        [1, 0, UNKNOWN, UNKNOWN, 1],  # tie -> lowest id; u/N = .4 -> unknown
    )
    np.testing.assert_array_equal(majority_patch_truth(counts, unknown_fraction=0.6)[2], 0)
    with pytest.raises(ValueError, match="counts"):
        majority_patch_truth(np.array([[1, -1]]))


def test_cell_keys_are_unique_and_signed_indices_stay_apart():
    from pipeline.features.patches import cell_keys

    cells = np.array([[0, 0], [0, -1], [-1, 0], [1, 0], [0, 1], [-(2**31), 2**31 - 1], [2**31 - 1, -(2**31)]])
    keys = cell_keys(cells)
    assert keys.dtype == np.int64 and len(np.unique(keys)) == len(cells)
    assert cell_keys(np.array([3, -4]))[0] == (3 << 32) ^ ((-4) & 0xFFFFFFFF)
