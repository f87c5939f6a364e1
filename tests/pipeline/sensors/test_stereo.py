"""Stereo disparity and its named modes, half-size matching, hole filling, reprojection, frames, App. C coverage
rule and the Middlebury bad-pixel rate."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from pipeline.sensors.camera import PinholeCamera, StereoRig
from pipeline.sensors.stereo import (
    OPTICAL_TO_BODY,
    PRESETS,
    StereoConfig,
    bad_pixel_rate,
    compute_disparity,
    fill_background,
    passes_coverage,
    reproject,
    stereo_coverage,
    to_frame,
    upsample_disparity,
)
from services.io.stereo_data import BM_CONFIG, load_middlebury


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


# --- named modes, half-size matching, hole filling, upsampling (issue 8, issue 6) ---


def test_presets_are_named_configs_with_overrides():
    accurate = StereoConfig.preset("accurate")
    assert (accurate.block_size, accurate.p1, accurate.p2, accurate.fill_holes) == (3, 72, 144, True)
    realtime = StereoConfig.preset("realtime")
    assert (realtime.downscale, realtime.num_disparities, realtime.grayscale) == (2, 128, True)
    assert StereoConfig.preset("accurate", num_disparities=128).num_disparities == 128
    assert StereoConfig.preset("default") == StereoConfig()
    assert set(PRESETS) == {"default", "accurate", "realtime", "streaming"}
    streaming = StereoConfig.preset("streaming")
    assert streaming.downscale == 2 and not streaming.fill_holes and streaming.median_size == 0
    with pytest.raises(ValueError, match="unknown stereo mode 'fast'"):
        StereoConfig.preset("fast")


@pytest.mark.parametrize("method", ["nearest", "linear"])
def test_downscale_2_recovers_a_constant_shift_at_full_size(method):
    left, right = _shifted_pair(12, np.random.default_rng(2))
    left, right = left[:, :-1], right[:, :-1]  # odd width: the full size must still come back
    config = StereoConfig(num_disparities=64, downscale=2, upsample=method)
    assert config.matched_disparities == (0, 32)
    d = compute_disparity(left, right, config=config)
    assert d.shape == left.shape and d.dtype == np.float32
    inner = d[10:-10, 30:-10]
    assert stereo_coverage(inner) > 0.95
    assert np.nanmedian(inner) == pytest.approx(12.0, abs=0.15)


def test_fill_background_takes_the_farther_neighbour_on_the_row():
    nan = np.nan
    d = np.array(
        [[nan, 5.0, nan, nan, 9.0, nan], [nan, nan, nan, nan, nan, nan], [7.0, nan, 3.0, 3.0, nan, 8.0]], np.float32
    )
    out = fill_background(d)
    np.testing.assert_array_equal(out[0], [5, 5, 5, 5, 9, 9])
    assert np.all(np.isnan(out[1]))  # nothing on the row to fill from
    np.testing.assert_array_equal(out[2], [7, 3, 3, 3, 3, 8])
    assert out.dtype == np.float32 and np.isnan(d[0, 0])  # input untouched


@settings(max_examples=40, deadline=None)
@given(arrays(np.float32, (5, 9), elements=st.one_of(st.just(np.nan), st.floats(0, 60, width=32))))
def test_fill_background_properties(d):
    out = fill_background(d)
    valid = np.isfinite(d)
    np.testing.assert_array_equal(out[valid], d[valid])  # valid pixels kept
    for y, x in zip(*np.nonzero(~valid), strict=True):
        row = d[y][np.isfinite(d[y])]
        if row.size == 0:
            assert np.isnan(out[y, x])
        else:
            left, right = d[y, :x][np.isfinite(d[y, :x])], d[y, x + 1 :][np.isfinite(d[y, x + 1 :])]
            nearest = [v[i] for v, i in ((left, -1), (right, 0)) if v.size]
            assert out[y, x] == min(nearest)


def test_upsample_disparity_scales_values_and_keeps_holes_local():
    d = np.full((4, 5), 10.0, np.float32)
    d[1, 2] = np.nan
    near = upsample_disparity(d, (8, 10))
    assert near.shape == (8, 10) and np.nanmax(near) == 20.0
    np.testing.assert_array_equal(np.isnan(near), np.kron(np.isnan(d), np.ones((2, 2))).astype(bool))
    lin = upsample_disparity(d, (8, 10), method="linear")
    assert np.nanmin(lin) == np.nanmax(lin) == 20.0  # no NaN or zero leaks into the interpolation
    assert np.isnan(lin[2:4, 4:6]).all() and np.isfinite(lin[0, :]).all() and np.isfinite(lin[:, 0]).all()


def test_median_ignores_holes_and_keeps_them_without_fill():
    left, right = _shifted_pair(12, np.random.default_rng(3))
    plain = compute_disparity(left, right, config=StereoConfig(median_size=5))
    raw = compute_disparity(left, right)
    np.testing.assert_array_equal(np.isnan(plain), np.isnan(raw))
    assert np.nanmedian(plain[10:-10, 30:-10]) == pytest.approx(12.0, abs=0.1)


def test_cones_strip_named_modes(test_data):
    """Committed Cones strip: measured accurate 5.3 % non-occluded (holes = errors, 100 % coverage), realtime
    14.4 %, against 9.2 % for StereoConfig()."""
    left, right, gt, occluded = load_middlebury(test_data / "middlebury_cones_strip")
    accurate = compute_disparity(left, right, config=StereoConfig.preset("accurate"))
    assert bad_pixel_rate(accurate, gt, mask=~occluded) == pytest.approx(0.0529, abs=0.005)
    assert stereo_coverage(accurate) == 1.0
    realtime = compute_disparity(left, right, config=StereoConfig.preset("realtime", num_disparities=64))
    assert bad_pixel_rate(realtime, gt, mask=~occluded) == pytest.approx(0.144, abs=0.01)


@pytest.mark.data
def test_full_cones_accurate_mode_meets_issue_8(real_data):
    """Full Cones 450x375: measured 3.4 % non-occluded (holes = errors), 9.1 % all, 100 % coverage (issue 8: <= 6 %)."""
    left, right, gt, occluded = load_middlebury(real_data("middlebury_cones"))
    d = compute_disparity(left, right, config=StereoConfig.preset("accurate"))
    assert bad_pixel_rate(d, gt, mask=~occluded) == pytest.approx(0.0342, abs=0.003)
    assert bad_pixel_rate(d, gt) < 0.10
    # the mirrored right view (right image as reference, disp_right.tif) was not tuned on: 3.3 % there


def test_new_options_are_validated():
    with pytest.raises(ValueError, match="downscale must be 1 or 2"):
        StereoConfig(downscale=3)
    with pytest.raises(ValueError, match="multiple of 32"):
        StereoConfig(num_disparities=48, downscale=2)
    with pytest.raises(ValueError, match="median_size"):
        StereoConfig(median_size=7)
    with pytest.raises(ValueError, match="upsample"):
        StereoConfig(upsample="cubic")
    with pytest.raises(ValueError, match="pad_right"):
        StereoConfig(pad_right=-1)


def _weights_rule(d: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """The NaN-aware linear upsample written out: values and validity resized apart, a pixel valid only where all
    its interpolation taps are (the general path of ``upsample_disparity``)."""
    import cv2

    valid = np.isfinite(d)
    size = (shape[1], shape[0])
    values = cv2.resize(np.where(valid, d, np.float32(0)), size, interpolation=cv2.INTER_LINEAR)
    weight = cv2.resize(valid.astype(np.float32), size, interpolation=cv2.INTER_LINEAR)
    out = values * np.float32(shape[1] / d.shape[1])
    out[weight < np.float32(0.999)] = np.nan
    return out


@pytest.mark.parametrize("size", [(240, 320), (17, 23), (1, 6), (5, 1)])
@pytest.mark.parametrize("holes", [0.0, 0.05, 0.3, 0.9])
def test_linear_upsample_at_twice_the_size_equals_the_weights_rule(size, holes):
    """The one-resize path (NaN carried by the interpolation itself) gives the numbers of the two-resize rule, holes
    at the borders and corners included."""
    rng = np.random.default_rng(int(holes * 100) + size[0])
    d = rng.uniform(0.5, 64.0, size).astype(np.float32)
    d[rng.random(size) < holes] = np.nan
    d[0, 0] = np.nan if holes else d[0, 0]
    shape = (2 * size[0], 2 * size[1])
    np.testing.assert_array_equal(upsample_disparity(d, shape, method="linear"), _weights_rule(d, shape))


def test_linear_upsample_keeps_the_weights_rule_for_other_sizes_and_infinities():
    rng = np.random.default_rng(11)
    d = rng.uniform(0.5, 64.0, (24, 31)).astype(np.float32)
    d[rng.random(d.shape) < 0.2] = np.nan
    np.testing.assert_array_equal(upsample_disparity(d, (49, 61), method="linear"), _weights_rule(d, (49, 61)))
    d[3, 4] = np.inf  # not a disparity: an invalid pixel, as in the rule
    np.testing.assert_array_equal(upsample_disparity(d, (48, 62), method="linear"), _weights_rule(d, (48, 62)))
