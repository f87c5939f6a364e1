"""Stereo disparity, reprojection, frames, App. C coverage rule and the Middlebury bad-pixel rate."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from pipeline.camera import PinholeCamera, StereoRig
from pipeline.stereo import (
    OPTICAL_TO_BODY,
    StereoConfig,
    bad_pixel_rate,
    compute_disparity,
    passes_coverage,
    reproject,
    stereo_coverage,
    to_frame,
)
from services.stereo_data import BM_CONFIG, load_middlebury


def _shifted_pair(shift: int, rng: np.random.Generator):
    texture = rng.integers(0, 256, (120, 200 + shift), dtype=np.uint8)
    return texture[:, :-shift].copy(), texture[:, shift:].copy()


@pytest.mark.parametrize("config", [StereoConfig(), StereoConfig(mode="sgbm"), BM_CONFIG])
def test_constant_shift_is_recovered(config):
    left, right = _shifted_pair(12, np.random.default_rng(0))
    d = compute_disparity(left, right, config=config)
    assert d.dtype == np.float32 and d.shape == left.shape
    inner = d[10:-10, 30:-10]
    assert stereo_coverage(inner) > 0.95
    assert np.nanmedian(inner) == pytest.approx(12.0, abs=0.1)


def test_margin_padding_fills_the_left_columns():
    left, right = _shifted_pair(8, np.random.default_rng(1))
    padded = compute_disparity(left, right, config=StereoConfig(pad_margin=True))
    plain = compute_disparity(left, right, config=StereoConfig(pad_margin=False))
    assert np.all(np.isnan(plain[:, :60]))
    assert stereo_coverage(padded[10:-10, 10:60]) > 0.9


def test_cones_strip_bad_pixel_rate(test_data):
    """Committed Cones strip (rows 100-249): measured SGBM 0.196 / 0.092, BM 0.289 / 0.184 (all / non-occ)."""
    left, right, gt, occluded = load_middlebury(test_data / "middlebury_cones_strip")
    sgbm = compute_disparity(left, right)
    assert bad_pixel_rate(sgbm, gt) < 0.22
    assert bad_pixel_rate(sgbm, gt, mask=~occluded) < 0.11
    bm = compute_disparity(left, right, config=BM_CONFIG)
    assert bad_pixel_rate(bm, gt, mask=~occluded) < 0.21
    assert passes_coverage(sgbm) and passes_coverage(bm)


def test_reproject_gives_depth_f_b_over_d():
    cam = PinholeCamera(width=64, height=48, fx=400.0, fy=400.0, cx=31.5, cy=23.5)
    rect = StereoRig.parallel(cam, 0.19).rectify_maps()
    disparity = np.full((48, 64), 19.0, np.float32)
    disparity[0, 0] = np.nan
    disparity[0, 1] = 0.0
    pts = reproject(disparity, rect.Q)
    assert pts.shape == (48, 64, 3) and pts.dtype == np.float32
    assert np.all(np.isnan(pts[0, :2]))
    np.testing.assert_allclose(pts[1:, :, 2], 400 * 0.19 / 19, rtol=1e-6)
    np.testing.assert_allclose(pts[23, 63], [(63 - 31.5) * 4 / 400, (23 - 23.5) * 4 / 400, 4.0], rtol=1e-5)


def test_to_frame_optical_to_rep103_and_nan():
    pts = np.array([[[0.0, 0.0, 2.0], [1.0, 0.5, 3.0]], [[np.nan, 0, 0], [0, 0, 0]]], np.float32)
    out = to_frame(pts, OPTICAL_TO_BODY, np.array([0.1, 0.0, 0.5]))
    np.testing.assert_allclose(out[0, 0], [2.1, 0.0, 0.5])  # forward along the optical axis
    np.testing.assert_allclose(out[0, 1], [3.1, -1.0, 0.0])  # right of the camera -> -y, below -> -z
    assert np.all(np.isnan(out[1, 0]))


@settings(max_examples=40, deadline=None)
@given(arrays(np.float32, (6, 7), elements=st.floats(0, 60, width=32)), st.floats(0.0, 3.0))
def test_bad_pixel_rate_properties(gt, threshold):
    gt = gt.copy()
    gt[0, 0] = 5.0  # at least one known pixel
    assert bad_pixel_rate(gt, gt, threshold=threshold) == 0.0  # the truth is never bad
    nothing = np.full(gt.shape, np.nan, np.float32)
    assert bad_pixel_rate(nothing, gt) == 1.0  # invalid estimates count as bad


def test_bad_pixel_rate_counts_only_known_and_masked():
    gt = np.array([[0.0, 10.0, 10.0, 10.0]])
    est = np.array([[99.0, 10.5, 12.0, np.nan]])
    assert bad_pixel_rate(est, gt) == pytest.approx(2 / 3)
    assert bad_pixel_rate(est, gt, mask=np.array([[True, True, True, False]])) == pytest.approx(1 / 2)
    with pytest.raises(ValueError, match="known"):
        bad_pixel_rate(est, np.zeros_like(gt))


def test_coverage_rule_35_percent():
    d = np.full((10, 10), np.nan, np.float32)
    d.flat[:35] = 3.0
    assert stereo_coverage(d) == pytest.approx(0.35)
    assert passes_coverage(d)
    d.flat[34] = np.nan
    assert not passes_coverage(d)


def test_invalid_arguments_raise():
    with pytest.raises(ValueError, match="num_disparities"):
        StereoConfig(num_disparities=40)
    with pytest.raises(ValueError, match="block_size"):
        StereoConfig(algorithm="bm", block_size=3)
    with pytest.raises(ValueError, match="left must be uint8"):
        compute_disparity(np.zeros((8, 8), np.uint16), np.zeros((8, 8), np.uint16))
