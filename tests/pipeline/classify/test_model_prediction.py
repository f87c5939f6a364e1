"""Tests of pipeline.classify.model_prediction: distinct-colour and strided color against every pixel, range, gray."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from pipeline.classes import BLOCK
from pipeline.classify.class_setup import BEACH_SETUP
from pipeline.classify.model_prediction import (
    GRAY_INPUT,
    abstention,
    classify_block,
    classify_pixels,
    classify_pixelwise,
    classify_range,
    classify_strided,
    distinct_colours,
    trained_on_gray,
)
from pipeline.classify.mog_kernel import ColourTable, patch_posteriors
from pipeline.classify.terrain_models import TerrainModels
from pipeline.features.kernels import ColourIndex, distinct_rows
from pipeline.features.patches import patch_mean, patch_mean_of_rows
from tests.pipeline.classify.test_block_model import mono_frames


@pytest.fixture(scope="module")
def trained():
    rng = np.random.default_rng(2)
    frames = mono_frames(rng, 3)
    models = TerrainModels(BEACH_SETUP, n_components=2, max_pixels_per_class=1000).fit(frames)
    return models, mono_frames(rng, 1)[0]


def test_distinct_colours_of_the_left_image_are_those_of_hashing(trained):
    _, f = trained
    rows = f.color.reshape(-1, 3)
    first, inverse = distinct_colours(f, rows, ColourIndex())
    np.testing.assert_array_equal(rows[first][inverse], rows)
    hashed_first, hashed_inverse = distinct_rows(rows)
    assert len(first) == len(hashed_first)
    np.testing.assert_array_equal(rows[hashed_first][hashed_inverse], rows)
    for got, want in zip(distinct_colours(f, rows, None), (hashed_first, hashed_inverse), strict=True):
        np.testing.assert_array_equal(got, want)  # no direct table: hashing


def test_color_by_distinct_colour_equals_every_pixel(trained):
    """By distinct colour (the hashed or direct index, or the compiled pass's table) as on every pixel: the pixel
    kernel's and the compiled pixel pass's posteriors bit for bit, their patch means within float64 rounding."""
    models, f = trained
    ev, ref = models.evaluators_["color"], models.reference_["color"]
    rows = f.color.reshape(-1, 3)
    values = ev.posterior_density_rows(rows)
    every = patch_posteriors(rows, f.grid.ids, f.grid.n_patches, *ev.kernel_args, posteriors=True, labels=True)
    means = patch_mean_of_rows(values, f.grid)
    for table in (ColourTable(), None):
        post, conf, pixel = classify_pixels(ev, ref, "color", f, ColourIndex(), colour_table=table)
        flat = pixel.reshape(-1, pixel.shape[-1])
        np.testing.assert_array_equal(flat, values[:, :-1])
        np.testing.assert_array_equal(flat, every.posteriors)
        np.testing.assert_allclose(post, means[:, :-1], rtol=1e-12, atol=1e-12)
        assert post.shape == (f.grid.n_patches, 3) and conf.shape == (f.grid.n_patches,)
        np.testing.assert_allclose(post.sum(axis=1), 1.0, rtol=1e-5)
        got = classify_pixelwise(ev, ref, "color", f, ColourIndex(), colour_table=table, labels=True)
        np.testing.assert_array_equal(got.labels.ravel(), every.labels)
        assert got.pixel is None and got.feature_means is None
        assert classify_pixels(ev, ref, "color", f, ColourIndex(), pixels=False, colour_table=table)[2] is None


def test_the_compiled_pass_and_the_numpy_side_path_agree(trained):
    """A NaN feature takes the NumPy-side path (posteriors, then their patch means): elsewhere than that pixel's
    patch the compiled pass gives the same patch posteriors, pixel posteriors, labels and confidence within float32
    rounding (the NumPy-side evaluation is another float32 computation) and the same feature means."""
    models, f = trained
    ev, ref = models.evaluators_["texture"], models.reference_["texture"]
    fast = classify_pixelwise(ev, ref, "texture", f, None, posteriors=True, labels=True, feature_means=True)
    nan = f.texture.copy()
    nan[0, 0, 0] = np.nan
    slow = classify_pixelwise(ev, ref, "texture", replace(f, texture=nan), None, posteriors=True, labels=True,
                              feature_means=True)  # fmt: skip
    others = np.arange(f.grid.n_patches) != f.grid.ids[0, 0]
    np.testing.assert_allclose(fast.posteriors[others], slow.posteriors[others], atol=1e-6)
    np.testing.assert_allclose(fast.confidence[others], slow.confidence[others], atol=1e-3)
    np.testing.assert_allclose(fast.pixel.ravel()[3:], slow.pixel.ravel()[3:], rtol=1e-5, atol=1e-6)
    assert fast.labels.shape == f.grid.shape and fast.labels.dtype == np.uint8
    assert (fast.labels.ravel()[1:] != slow.labels.ravel()[1:]).sum() <= 1  # a near-tie may round either way
    np.testing.assert_array_equal(fast.labels, np.argmax(fast.pixel, axis=2))
    np.testing.assert_allclose(fast.feature_means, patch_mean(f.texture, f.grid), rtol=1e-6)
    np.testing.assert_allclose(slow.feature_means, patch_mean(nan, f.grid), rtol=1e-6)


def test_stride_one_equals_every_pixel_and_stride_two_paints_back_full_size(trained):
    models, f = trained
    ev, ref = models.evaluators_["texture"], models.reference_["texture"]
    full = classify_pixels(ev, ref, "texture", f, ColourIndex())
    once = classify_strided(ev, ref, "texture", f, 1)
    np.testing.assert_allclose(once[0], full[0], rtol=1e-5)
    np.testing.assert_allclose(once[2], full[2], rtol=1e-6)
    post, _, pixel = classify_strided(ev, ref, "texture", f, 2)
    assert pixel.shape == full[2].shape and post.shape == full[0].shape
    np.testing.assert_array_equal(pixel[::2, ::2], pixel[1::2, 1::2])  # nearest: each sample covers 2 x 2 pixels


def test_range_without_range_and_block_without_a_model_are_nan_or_refused(trained):
    models, f = trained
    post, conf, pixel = classify_range(None, None, f, 2)
    assert post.shape == (f.grid.n_patches, 2) and np.isnan(post).all() and np.isnan(conf).all() and pixel is None
    with pytest.raises(ValueError, match="no block classifier"):
        classify_block(None, None, f)


def test_gray_input_makes_a_colour_trained_color_model_abstain(trained):
    models, f = trained
    color = models.classifiers_["color"]
    assert trained_on_gray(color) is False and trained_on_gray(None) is None
    gray = np.repeat(f.left[..., :1], 3, axis=2)
    assert abstention("color", gray, color, None)[0] == GRAY_INPUT
    assert abstention("color", f.left, color, None) is None
    assert abstention("texture", gray, color, None) is None
    assert abstention(BLOCK, gray, color, None) is None  # no block model: nothing to abstain
