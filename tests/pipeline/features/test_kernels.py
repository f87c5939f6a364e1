"""The compiled scatter kernels agree with their numpy formulations (np.bincount, np.minimum.at, np.take, np.unique)."""

import numpy as np
import pytest

from pipeline.features.kernels import (
    blend_by_id,
    distinct_rows,
    moments_by_id,
    paint_by_id,
    sums_by_id,
)


def _with_holes(rng: np.random.Generator, n_rows: int, n: int, dtype) -> tuple[np.ndarray, np.ndarray]:
    ids = rng.integers(-1, n, n_rows).astype(np.int32)
    values = rng.normal(0, 3, (n_rows, 3)).astype(dtype)
    values[rng.random(n_rows) < 0.05, 1] = np.nan
    values[rng.random(n_rows) < 0.01, 2] = np.inf
    return ids, values


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_sums_by_id_match_bincount_per_channel(dtype):
    rng = np.random.default_rng(0)
    ids, values = _with_holes(rng, 20000, 50, dtype)
    sums, counts = sums_by_id(ids, values, 53)  # ids 50..52 never occur: zero rows
    for c in range(3):
        ok = (ids >= 0) & np.isfinite(values[:, c])
        ref = np.bincount(ids[ok], weights=values[ok, c].astype(np.float64), minlength=53)
        np.testing.assert_allclose(sums[:, c], ref, rtol=1e-12, atol=1e-9)
        np.testing.assert_array_equal(counts[:, c], np.bincount(ids[ok], minlength=53))
    assert (sums[50:] == 0).all() and (counts[50:] == 0).all()


def test_moments_by_id_match_the_two_pass_numpy_moments():
    rng = np.random.default_rng(1)
    ids, pts = _with_holes(rng, 30000, 40, np.float32)
    up = np.array([0.0, 0.6, 0.8])
    count, mean, cov, h_min, h_max = moments_by_id(pts, ids, 41, up)
    ok = (ids >= 0) & np.isfinite(pts).all(axis=1)
    p, i = pts[ok].astype(np.float64), ids[ok]
    n_ref = np.bincount(i, minlength=41)
    np.testing.assert_array_equal(count, n_ref)
    denom = np.maximum(n_ref, 1)
    mean_ref = np.stack([np.bincount(i, weights=p[:, k], minlength=41) / denom for k in range(3)], axis=1)
    np.testing.assert_allclose(mean, mean_ref, rtol=1e-10, atol=1e-12)
    d = p - mean_ref[i]
    for a in range(3):
        for b in range(3):
            ref = np.bincount(i, weights=d[:, a] * d[:, b], minlength=41) / denom
            np.testing.assert_allclose(cov[:, a, b], ref, rtol=1e-9, atol=1e-12)
    h = p @ up
    lo, hi = np.full(41, np.inf), np.full(41, -np.inf)
    np.minimum.at(lo, i, h)
    np.maximum.at(hi, i, h)
    np.testing.assert_allclose(h_min, lo)
    np.testing.assert_allclose(h_max, hi)
    assert count[40] == 0 and h_min[40] == np.inf  # an id that never occurs


@pytest.mark.parametrize("dtype", [np.uint8, np.float32, np.float64])
def test_paint_by_id_matches_take_with_the_fill_appended(dtype):
    rng = np.random.default_rng(4)
    ids = rng.integers(-1, 37, size=(30, 41)).astype(np.int32)  # -1: pixels in no patch
    values = rng.integers(0, 200, size=37).astype(dtype)
    expected = np.take(np.concatenate([values, np.array([255], dtype)]), ids, axis=0)
    painted = paint_by_id(values, ids, 255)
    assert painted.dtype == dtype and painted.shape == ids.shape
    np.testing.assert_array_equal(painted, expected)
    np.testing.assert_array_equal(paint_by_id(values, ids[:, ::2], 255), expected[:, ::2])  # a strided view


@pytest.mark.parametrize("step", [1, 2, 3])
def test_blend_by_id_matches_numpy_indexing_of_the_table(step):
    """``table[labels[ids], band, picture]`` at the step, the picture where no patch or no class (fancy indexing)."""
    rng = np.random.default_rng(11)
    h, w, n, k = 31, 45, 37, 4
    ids = rng.integers(-1, n + 2, size=(h, w)).astype(np.int32)  # -1 and ids >= n: no patch
    labels = rng.integers(0, k + 2, size=n).astype(np.uint8)  # k, k + 1: no class of the table
    labels[:3] = 255
    table = rng.integers(0, 256, size=(k, 3, 256)).astype(np.uint8)
    picture = rng.integers(0, 256, size=(-(-h // step), -(-w // step), 3)).astype(np.uint8)
    at = ids[::step, ::step]
    cls = np.where((at >= 0) & (at < n), labels[np.clip(at, 0, n - 1)], 255).astype(np.int64)
    known = cls < k
    expected = picture.copy()
    c, y, x = cls[known], *np.nonzero(known)
    for b in range(3):
        expected[y, x, b] = table[c, b, picture[y, x, b]]
    blended = blend_by_id(picture, ids, labels, table, step=step)
    assert blended.dtype == np.uint8 and blended.shape == picture.shape
    np.testing.assert_array_equal(blended, expected)
    with pytest.raises(ValueError, match="at step"):
        blend_by_id(picture[:-1], ids, labels, table, step=step)
    with pytest.raises(ValueError, match="labels"):
        blend_by_id(picture, ids, labels.astype(np.int32), table, step=step)


def test_warm_up_compiles_the_stage_signatures():
    from pipeline.features.kernels import _blend_by_id, _moments_by_id, _paint_by_id, _sums_by_id, warm_up

    warm_up()
    assert len(_sums_by_id.signatures) >= 2 and len(_moments_by_id.signatures) >= 2
    assert _paint_by_id.signatures and _blend_by_id.signatures


@pytest.mark.parametrize("dtype", [np.uint8, np.float32])
def test_distinct_rows_match_numpy_unique(dtype):
    """The same distinct rows as ``np.unique(axis=0)`` (in order of first appearance), and an inverse that rebuilds
    the input, on a camera image's colours and on rows that collide in no pattern."""
    rng = np.random.default_rng(5)
    x = rng.integers(0, 6, (20_000, 3)).astype(dtype)
    x[::7] = x[0]  # many repeats of one row
    first, inverse = distinct_rows(x)
    expected, index = np.unique(x, axis=0, return_index=True)
    np.testing.assert_array_equal(np.sort(first), np.sort(index))
    np.testing.assert_array_equal(x[first][inverse], x)
    assert len(first) == len(expected) and first[0] == 0 and inverse.dtype == np.int32


def test_distinct_rows_of_all_distinct_rows_and_indexed_sums():
    rng = np.random.default_rng(6)
    x = rng.random((5000, 3)).astype(np.float32)
    first, inverse = distinct_rows(x)
    np.testing.assert_array_equal(first, np.arange(5000))
    ids = rng.integers(-1, 40, 5000).astype(np.int32)
    values = rng.random((300, 2))
    rows = rng.integers(0, 300, 5000)
    sums, counts = sums_by_id(ids, values, 40, rows=rows)
    direct, direct_counts = sums_by_id(ids, values[rows], 40)
    np.testing.assert_array_equal(sums, direct)
    np.testing.assert_array_equal(counts, direct_counts)


def test_colour_index_equals_hashing_and_leaves_its_table_empty():
    from pipeline.features.kernels import ColourIndex

    rng = np.random.default_rng(7)
    rgb = rng.integers(0, 256, (30_000, 3)).astype(np.uint8)
    rgb[::3] = rgb[1]
    index = ColourIndex()
    for image in (rgb, rgb[::-1], rgb[:10]):  # the table is reused: nothing of one image leaks into the next
        first, inverse = index(image)
        expected_first, expected_inverse = distinct_rows(image)
        np.testing.assert_array_equal(first, expected_first)
        np.testing.assert_array_equal(inverse, expected_inverse)
    assert not index._table.any()
    with pytest.raises(ValueError, match="uint8"):
        index(rgb.astype(np.float32))
