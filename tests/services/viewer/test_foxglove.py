"""The Foxglove conversions on known values: a patch map painted into ids, overlay colours, the packed patch cloud."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.classes import BEACH, UNKNOWN, color_table
from pipeline.features.kernels import paint_by_id
from pipeline.features.patches import PatchGrid
from services.viewer.foxglove import (
    blend_table,
    class_id_image,
    class_overlay,
    cloud_dtype,
    patch_cloud,
    patch_labels,
    patch_overlay,
)

#: a 4 x 6 picture cut into three patches, the top-right corner in none
IDS = np.array([[0, 0, 1, 1, -1, -1], [0, 0, 1, 1, -1, -1], [2, 2, 2, 1, 1, -1], [2, 2, 2, 1, 1, 1]], np.int32)


def _grid(ids: np.ndarray = IDS) -> PatchGrid:
    n = int(ids.max()) + 1
    return PatchGrid(
        ids=ids,
        n_patches=n,
        cells=np.array([[i, 0] for i in range(n)], np.int32),
        counts=np.bincount(ids[ids >= 0], minlength=n),
        cell_size=0.2,
        kind="ground",
    )


def test_patch_labels_paint_the_patch_map_with_255_where_no_patch() -> None:
    ids = class_id_image(np.array([2, 255, 0], np.uint8), _grid())
    assert ids.dtype == np.uint8 and ids.shape == IDS.shape
    expected = np.array(
        [[2, 2, 255, 255, 255, 255], [2, 2, 255, 255, 255, 255], [0, 0, 0, 255, 255, 255], [0, 0, 0, 255, 255, 255]],
        np.uint8,
    )
    np.testing.assert_array_equal(ids, expected)


def test_labels_of_another_patch_count_are_refused() -> None:
    with pytest.raises(ValueError, match=r"\(3,\)"):
        class_id_image(np.array([0, 1], np.uint8), _grid())


def test_overlay_is_the_class_colour_at_full_alpha_and_the_picture_where_no_class() -> None:
    rng = np.random.default_rng(3)
    left = rng.integers(0, 256, (*IDS.shape, 3), dtype=np.uint8)
    ids = class_id_image(np.array([2, 255, 0], np.uint8), _grid())
    ids[0, 5] = 7  # an id beyond the three classes: no colour of a class, the picture stays
    colours = color_table(BEACH.names)
    full = class_overlay(left, ids, BEACH.names, alpha=1.0)
    classified = ids < len(BEACH.names)
    np.testing.assert_array_equal(full[classified], colours[ids[classified]])
    np.testing.assert_array_equal(full[~classified], left[~classified])
    assert tuple(full[0, 0]) == BEACH.colors[2] and tuple(full[2, 0]) == BEACH.colors[0]  # grass, rock
    half = class_overlay(left, ids, BEACH.names, alpha=0.5)
    mixed = (left[classified].astype(float) + colours[ids[classified]]) / 2
    assert np.abs(half[classified] - mixed).max() <= 0.5 + 1e-9  # rounded to the nearest
    np.testing.assert_array_equal(half[~classified], left[~classified])
    np.testing.assert_array_equal(class_overlay(left, ids, BEACH.names, alpha=0.0), left)


@pytest.mark.parametrize("step", [1, 2, 3])
@pytest.mark.parametrize("alpha", [0.6, 0.25, 1.0])
def test_patch_overlay_is_the_class_overlay_of_the_painted_ids_pixel_for_pixel(step, alpha) -> None:
    """The one-pass overlay of ``ros-images`` against the class-id image, its colours and OpenCV's blend."""
    rng = np.random.default_rng(7)
    patch_ids = np.kron(rng.integers(-1, 40, size=(12, 16)), np.ones((8, 8), np.int64)).astype(np.int32)
    patch_ids[5, 7] = -1
    grid = _grid(np.where(patch_ids < 40, patch_ids, -1))
    grid = PatchGrid(**{**grid.__dict__, "n_patches": 40})
    labels = rng.integers(0, 3, size=40).astype(np.uint8)
    labels[:4] = [255, 7, 254, 3]  # unknown, and ids beyond the three classes: the picture stays
    left = rng.integers(0, 256, size=(-(-96 // step), -(-128 // step), 3), dtype=np.uint8)
    ids = paint_by_id(patch_labels(labels, grid), np.ascontiguousarray(grid.ids[::step, ::step]), UNKNOWN)
    expected = class_overlay(left, ids, BEACH.names, alpha=alpha)
    rgb = patch_overlay(left, grid.ids, labels, BEACH.names, alpha=alpha, step=step)
    np.testing.assert_array_equal(rgb, expected)
    bgr = patch_overlay(
        np.ascontiguousarray(left[..., ::-1]), grid.ids, labels, BEACH.names, alpha=alpha, step=step, bgr=True
    )
    np.testing.assert_array_equal(bgr, expected[..., ::-1])
    wide = patch_overlay(left, grid.ids, labels.astype(np.int64) - 1, BEACH.names, alpha=alpha, step=step)
    np.testing.assert_array_equal(
        wide,
        class_overlay(
            left,
            paint_by_id(patch_labels(labels.astype(np.int64) - 1, grid), grid.ids[::step, ::step], UNKNOWN),
            BEACH.names,
            alpha=alpha,
        ),
    )


def test_blend_table_rows_are_the_blend_of_each_class_colour() -> None:
    table = blend_table(BEACH.names, 0.6)
    colours = color_table(BEACH.names)[:3].astype(float)
    values = np.arange(256, dtype=float)
    mixed = 0.4 * values[None, None, :] + 0.6 * colours[:, :, None]
    assert table.shape == (3, 3, 256) and np.abs(table - mixed).max() <= 0.5 + 1e-6
    np.testing.assert_array_equal(blend_table(BEACH.names, 0.6, True), table[:, ::-1])
    assert not table.flags.writeable


def test_overlay_refuses_mismatched_sizes_and_alpha() -> None:
    left = np.zeros((4, 6, 3), np.uint8)
    with pytest.raises(ValueError, match="same size"):
        class_overlay(left, np.zeros((4, 5), np.uint8), BEACH.names)
    with pytest.raises(ValueError, match="alpha"):
        class_overlay(left, np.zeros((4, 6), np.uint8), BEACH.names, alpha=1.5)


def test_cloud_points_carry_each_sources_class_and_confidence_and_unknowns_for_a_missing_one() -> None:
    centers = np.array([[0.1, 0.3], [0.5, -0.1], [2.1, 0.7]])
    results = {
        "color": (np.array([0, 1, 255], np.uint8), np.array([0.9, 0.4, np.nan], np.float32)),
        "bayes": (np.array([2, 2, 0], np.uint8), np.array([0.8, 0.7, 0.6], np.float32)),
    }
    points = patch_cloud(centers, results, sources=("color", "range", "bayes"), z=0.0)
    assert points.dtype.names == (
        "x",
        "y",
        "z",
        "confidence_color",
        "confidence_range",
        "confidence_bayes",
        "class_color",
        "class_range",
        "class_bayes",
    )
    assert points.dtype.itemsize == 28  # 6 float32 + 3 uint8, padded to a multiple of 4
    assert [points.dtype.fields[n][1] for n in points.dtype.names] == [0, 4, 8, 12, 16, 20, 24, 25, 26]
    np.testing.assert_allclose(points["x"], [0.1, 0.5, 2.1], rtol=1e-6)
    np.testing.assert_allclose(points["y"], [0.3, -0.1, 0.7], rtol=1e-6)
    np.testing.assert_array_equal(points["z"], 0)
    np.testing.assert_array_equal(points["class_color"], [0, 1, UNKNOWN])
    np.testing.assert_array_equal(points["class_bayes"], [2, 2, 0])
    np.testing.assert_array_equal(points["class_range"], [UNKNOWN] * 3)  # no range classes came
    assert np.isnan(points["confidence_range"]).all() and np.isnan(points["confidence_color"][2])
    np.testing.assert_allclose(points["confidence_bayes"], [0.8, 0.7, 0.6], rtol=1e-6)


def test_cloud_refuses_an_unknown_source_and_wrong_lengths() -> None:
    with pytest.raises(ValueError, match="not among the sources"):
        patch_cloud(np.zeros((1, 2)), {"meta": (np.zeros(1), np.zeros(1))}, sources=("bayes",))
    with pytest.raises(ValueError, match=r"must be \(2,\)"):
        patch_cloud(np.zeros((2, 2)), {"bayes": (np.zeros(3), np.zeros(3))}, sources=("bayes",))
    with pytest.raises(ValueError, match="distinct"):
        cloud_dtype(("bayes", "bayes"))
