"""Tests of pipeline.features.texture: App. B's averaging Haar transform and the HDV texture feature (§2.4.1)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import pywt
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from pipeline.classify.mog import MoGClassifier
from pipeline.features.color import intensity
from pipeline.features.texture import (
    augment_with_distance,
    haar_decompose_2d,
    haar_step_1d,
    texture_features,
)

CROP = "marsscapes_527_1_y160_x1312"
# MarsScapes label colours (RGB) -> thesis classes (data README; §4.2)
ROCK_COLORS = ((0, 255, 0), (255, 255, 0))  # bedrock, big rock
SAND_COLORS = ((255, 0, 255), (0, 0, 255))  # sand, soil
MIXED_COLORS = ((255, 0, 0),)  # gravel


# --- App. B: the 1-D averaging Haar step ------------------------------------------------------------------


def test_appendix_b_worked_example() -> None:
    """App. B: [10 5 4 3 8 0 7 3] -> [7.5 3.5 4 5 2.5 0.5 4 2] (low (a+b)/2, then high (a-b)/2)."""
    out = haar_step_1d(np.array([10, 5, 4, 3, 8, 0, 7, 3]))
    np.testing.assert_allclose(out, [7.5, 3.5, 4, 5, 2.5, 0.5, 4, 2], rtol=0, atol=1e-12)


def test_multilevel_1d_is_pywt_times_two_to_minus_half_l() -> None:
    """Level l of the averaging transform equals pywt's orthonormal coefficients x 2^(-l/2)."""
    x = np.array([10, 5, 4, 3, 8, 0, 7, 3], dtype=float)
    level1 = haar_step_1d(x)
    level2 = haar_step_1d(level1[:4])
    np.testing.assert_allclose(level2, [5.5, 4.5, 2.0, -0.5])
    ca2, cd2, cd1 = pywt.wavedec(x, "haar", level=2, mode="periodization")
    np.testing.assert_allclose(ca2 * 2.0**-1, level2[:2])
    np.testing.assert_allclose(cd2 * 2.0**-1, level2[2:])
    np.testing.assert_allclose(cd1 * 2.0**-0.5, level1[4:])


@pytest.mark.parametrize("bad", [np.zeros(3), np.zeros((2, 2)), np.array([]), np.array([1.0, np.nan])])
def test_haar_step_rejects_bad_signals(bad: np.ndarray) -> None:
    with pytest.raises(ValueError, match="signal"):
        haar_step_1d(bad)


# --- 2-D normalisation --------------------------------------------------------------------------------------


def test_2x2_block_gives_mean_and_averaged_differences() -> None:
    a, b, c, d = 0.9, 0.2, 0.4, 0.1
    ll, ((h, dg, v),) = haar_decompose_2d(np.array([[a, b], [c, d]]), levels=1)
    np.testing.assert_allclose(ll, [[(a + b + c + d) / 4]])
    np.testing.assert_allclose(h, [[((a + b) - (c + d)) / 4]])  # rows differ: horizontal detail
    np.testing.assert_allclose(v, [[((a + c) - (b + d)) / 4]])  # columns differ: vertical detail
    np.testing.assert_allclose(dg, [[((a + d) - (b + c)) / 4]])


def test_constant_image_has_ll_equal_to_the_constant_and_zero_details() -> None:
    ll, details = haar_decompose_2d(np.full((16, 24), 0.37), levels=3)
    np.testing.assert_allclose(ll, 0.37, rtol=1e-12)
    for level in details:
        for coeff in level:
            np.testing.assert_allclose(coeff, 0.0, atol=1e-12)


def test_2d_level_is_the_1d_step_along_rows_then_columns() -> None:
    """Fig. 2.6: each 2-D level applies App. B's step horizontally and vertically, so pywt x 2^(-l)."""
    rng = np.random.default_rng(3)
    img = rng.random((8, 8))
    ll, details = haar_decompose_2d(img, levels=2)
    approx = img
    for level in (0, 1):
        rows = np.apply_along_axis(haar_step_1d, 1, approx)
        both = np.apply_along_axis(haar_step_1d, 0, rows)
        n = approx.shape[0] // 2
        h, dg, v = details[level]
        np.testing.assert_allclose(h, both[n:, :n], atol=1e-12)  # low along x, high along y
        np.testing.assert_allclose(v, both[:n, n:], atol=1e-12)
        np.testing.assert_allclose(dg, both[n:, n:], atol=1e-12)
        approx = both[:n, :n]
    np.testing.assert_allclose(ll, approx, atol=1e-12)


def test_rescaled_coefficients_reconstruct_the_image() -> None:
    rng = np.random.default_rng(4)
    img = rng.random((16, 32)).astype(np.float32)
    ll, details = haar_decompose_2d(img, levels=3)
    assert ll.dtype == np.float32
    coeffs = [ll * 2.0**3] + [
        tuple(c * 2.0**lv for c in (h, v, d)) for lv, (h, d, v) in reversed(list(enumerate(details, start=1)))
    ]
    np.testing.assert_allclose(pywt.waverec2(coeffs, "haar", mode="periodization"), img, atol=1e-5)


def test_decompose_requires_multiple_of_two_to_the_levels() -> None:
    with pytest.raises(ValueError, match="multiples"):
        haar_decompose_2d(np.zeros((12, 16)), levels=3)


# --- HDV features -------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("pattern", "channel"),
    [("rows", 0), ("checker", 1), ("cols", 2)],
)
def test_period_two_patterns_hit_one_channel_at_level_one(pattern: str, channel: int) -> None:
    """0/1 pattern of period 2: level-1 detail amplitude 1/2 (App. B scaling), levels 2-3 see a constant.

    HDV = mean over the 3 levels = (1/2 + 0 + 0) / 3 = 1/6 in the pattern's channel, 0 elsewhere.
    """
    yy, xx = np.mgrid[0:32, 0:40]
    img = {"rows": yy % 2, "cols": xx % 2, "checker": (yy + xx) % 2}[pattern].astype(np.float32)
    hdv = texture_features(img)
    expected = np.zeros(3)
    expected[channel] = 1 / 6
    np.testing.assert_allclose(hdv, np.broadcast_to(expected, hdv.shape), atol=1e-6)


def test_period_four_stripes_register_at_level_two_with_the_same_amplitude() -> None:
    """Two rows 0, two rows 1: only level 2 sees them, with amplitude 1/2 (pywt alone would give 1)."""
    yy = np.mgrid[0:32, 0:32][0]
    hdv = texture_features(((yy // 2) % 2).astype(np.float32))
    np.testing.assert_allclose(hdv[..., 0], 1 / 6, atol=1e-6)
    np.testing.assert_allclose(hdv[..., 1:], 0.0, atol=1e-6)


@pytest.mark.parametrize("shape", [(481, 641), (1, 1), (3, 5), (9, 17)])
def test_output_shape_dtype_for_any_size(shape: tuple[int, int]) -> None:
    img = np.random.default_rng(5).random(shape, dtype=np.float32)
    hdv = texture_features(img)
    assert hdv.shape == (*shape, 3) and hdv.dtype == np.float32 and hdv.flags.c_contiguous
    assert np.isfinite(hdv).all()


def test_accepts_single_channel_3d_and_float64() -> None:
    img = np.random.default_rng(6).random((24, 32))
    np.testing.assert_allclose(texture_features(img[:, :, None]), texture_features(img), atol=1e-6)


def test_constant_image_is_perfectly_smooth() -> None:
    np.testing.assert_array_equal(texture_features(np.full((48, 64), 0.6, np.float32)), 0.0)


def _smooth_image(rng: np.random.Generator, shape: tuple[int, int] = (128, 128)) -> np.ndarray:
    """Low-pass noise: white noise blurred with sigma 6 px, rescaled to std 0.1 around 0.5."""
    noise = cv2.GaussianBlur(rng.standard_normal(shape).astype(np.float32), (0, 0), 6.0)
    return np.clip(0.5 + 0.1 * noise / noise.std(), 0, 1)


def _rough_image(rng: np.random.Generator, shape: tuple[int, int] = (128, 128)) -> np.ndarray:
    """High-frequency noise with the same mean and std as the smooth image."""
    return np.clip(0.5 + 0.1 * rng.standard_normal(shape), 0, 1).astype(np.float32)


def test_smooth_image_hdv_is_near_zero_and_below_rough() -> None:
    """§2.4.2: HDV lies in [0, 1] and 0 means smooth."""
    rng = np.random.default_rng(7)
    smooth = texture_features(_smooth_image(rng))
    rough = texture_features(_rough_image(rng))
    # measured: smooth 0.0071 mean (max 0.0177), rough 0.0233 mean (min 0.0185); 1/6 is a 0/1 checkerboard
    assert smooth.mean() < 0.01
    assert rough.mean() > 3 * smooth.mean()
    assert smooth.max() < rough.min()
    assert 0.0 <= rough.min() and rough.max() <= 0.5


def test_mog_separates_smooth_and_rough_held_out_textures() -> None:
    rng = np.random.default_rng(8)

    def feats(make) -> np.ndarray:
        return texture_features(make(rng)).reshape(-1, 3)

    x_train = np.concatenate([feats(_smooth_image), feats(_rough_image)])
    y_train = np.repeat([0, 1], 128 * 128)
    clf = MoGClassifier(3, max_samples_per_class=5000, random_state=0).fit(x_train, y_train)
    x_test = np.concatenate([feats(_smooth_image), feats(_rough_image)])  # new noise draws
    accuracy = (clf.predict(x_test) == y_train).mean()
    assert accuracy > 0.95


@settings(max_examples=30, deadline=None)
@given(arrays(np.float32, st.tuples(st.integers(1, 40), st.integers(1, 40)), elements=st.floats(0, 1, width=32)))
def test_hdv_lies_in_zero_to_one_half(img: np.ndarray) -> None:
    hdv = texture_features(img)
    assert hdv.min() >= 0.0 and hdv.max() <= 0.5 + 1e-6


@pytest.mark.parametrize(
    ("image", "kwargs", "match"),
    [
        (np.zeros((8, 8), np.uint8), {}, "float"),
        (np.full((8, 8), np.nan), {}, "finite"),
        (np.full((8, 8), 1.5), {}, "finite"),
        (np.zeros((8, 8, 3)), {}, "intensity_image"),
        (np.zeros((8, 8)), {"windows": (11, 9)}, "windows"),
        (np.zeros((8, 8)), {"windows": (11, 8, 7)}, "windows"),
        (np.zeros((8, 8)), {"levels": 0, "windows": ()}, "levels"),
    ],
)
def test_texture_rejects_bad_inputs(image: np.ndarray, kwargs: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        texture_features(image, **kwargs)


# --- distance augmentation (§4.2.3) -------------------------------------------------------------------------


def test_augment_with_distance_appends_metres_and_keeps_nan() -> None:
    hdv = np.random.default_rng(9).random((4, 5, 3), dtype=np.float32)
    dist = np.linspace(4.0, 30.0, 20).reshape(4, 5)
    dist[0, 0] = np.nan
    out = augment_with_distance(hdv, dist)
    assert out.shape == (4, 5, 4) and out.dtype == np.float32
    np.testing.assert_array_equal(out[..., :3], hdv)
    np.testing.assert_allclose(out[..., 3], dist.astype(np.float32))
    assert np.isnan(out[0, 0, 3])


@pytest.mark.parametrize(
    ("hdv", "dist", "match"),
    [
        (np.zeros((4, 5, 3)), np.zeros((4, 4)), "distance"),
        (np.zeros((4, 5, 2)), np.zeros((4, 5)), "hdv"),
        (np.zeros((4, 5, 3)), np.full((4, 5), -1.0), "distance"),
        (np.zeros((4, 5, 3)), np.full((4, 5), np.inf), "distance"),
        (np.zeros((4, 5, 3)), np.zeros((4, 5), np.int32), "distance"),
    ],
)
def test_augment_with_distance_rejects_bad_inputs(hdv: np.ndarray, dist: np.ndarray, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        augment_with_distance(hdv, dist)


# --- real pixels --------------------------------------------------------------------------------------------


def _class_masks(label_rgb: np.ndarray) -> dict[str, np.ndarray]:
    def any_of(colors) -> np.ndarray:
        return np.logical_or.reduce([(label_rgb == c).all(axis=2) for c in colors])

    return {"rock": any_of(ROCK_COLORS), "sand": any_of(SAND_COLORS), "mixed": any_of(MIXED_COLORS)}


def test_real_marsscapes_crop_gravel_and_rock_are_rougher_than_sand(test_data) -> None:
    """Curiosity Mastcam crop (MarsScapes 527_1): mean HDV of gravel and big rock > sand (rough vs smooth).

    Measured on this crop: mean over H, D, V of 0.0195 (gravel), 0.0167 (rock), 0.0100 (sand).
    """
    rgb = cv2.cvtColor(cv2.imread(str(test_data / f"{CROP}.png")), cv2.COLOR_BGR2RGB)
    label_rgb = cv2.cvtColor(cv2.imread(str(test_data / f"{CROP}_color.png")), cv2.COLOR_BGR2RGB)
    hdv = texture_features(intensity(rgb))
    assert hdv.shape == (128, 128, 3) and hdv.dtype == np.float32
    assert 0.0 <= hdv.min() and hdv.max() <= 1.0
    masks = _class_masks(label_rgb)
    assert all(m.mean() > 0.25 for m in masks.values())  # about a third each
    rough = {name: float(hdv[m].mean()) for name, m in masks.items()}
    assert rough["mixed"] > 1.5 * rough["sand"]
    assert rough["rock"] > 1.3 * rough["sand"]


@settings(max_examples=20, deadline=None)
@given(
    arrays(
        np.float32,
        st.tuples(st.sampled_from([8, 16, 24]), st.sampled_from([8, 32, 40])),
        elements=st.floats(0, 1, width=32),
    ),
    st.sampled_from([0, 1]),
)
def test_mirroring_the_image_mirrors_the_features(img: np.ndarray, axis: int) -> None:
    """|H|, |D|, |V| are mirror-invariant, so a centre-aligned pipeline commutes with flips (sides % 8 == 0)."""
    np.testing.assert_allclose(texture_features(np.flip(img, axis)), np.flip(texture_features(img), axis), atol=1e-6)


@pytest.mark.parametrize("levels", [1, 3])
def test_haar_by_slicing_equals_pywt_wavedec2(levels):
    import pywt

    from pipeline.features.texture import haar_wavedec2

    rng = np.random.default_rng(3)
    image = rng.random((48, 64)).astype(np.float32)
    mine = haar_wavedec2(image, levels)
    ref = pywt.wavedec2(image, "haar", mode="periodization", level=levels)
    np.testing.assert_allclose(mine[0], ref[0], atol=1e-6)
    for m, r in zip(mine[1:], ref[1:], strict=True):
        for band_m, band_r in zip(m, r, strict=True):
            assert band_m.dtype == np.float32
            np.testing.assert_allclose(band_m, band_r, atol=1e-6)
    with pytest.raises(ValueError, match="multiples"):
        haar_wavedec2(image[:47], levels)
