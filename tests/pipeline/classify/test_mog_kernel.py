"""The compiled MoG pass against the float64 NumPy evaluation and scikit-learn."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.classify.mog import MoGClassifier
from pipeline.classify.mog_fast import MixtureEvaluator
from pipeline.classify.mog_kernel import ColourTable, colour_patch_posteriors, mixture_posteriors, patch_posteriors


def _three_classes(rng: np.random.Generator, d: int, n: int = 600) -> tuple[np.ndarray, np.ndarray]:
    centres = rng.uniform(0.2, 0.8, (3, d))
    X = np.concatenate([rng.normal(c, 0.05 + 0.05 * i, (n, d)) for i, c in enumerate(centres)])
    return X, np.repeat(np.arange(3), n)


@pytest.mark.parametrize("d, k", [(1, 2), (3, 3), (4, 2)])
def test_compiled_posteriors_equal_the_float64_evaluation(d, k):
    """Posteriors within 1e-5 and ln f(y) within 1e-4 of float64 for every pixel, including ones far from every
    component (their terms fall to the exp floor, the peak keeps the sums finite) and a count that is not a
    multiple of the kernel's block."""
    rng = np.random.default_rng(11 + d)
    X, y = _three_classes(rng, d)
    clf = MoGClassifier(k, random_state=0).fit(X, y)
    pixels = np.concatenate([rng.random((10_001, d)), rng.normal(0.5, 3.0, (300, d))]).astype(np.float32)
    fast, exact = MixtureEvaluator(clf), MixtureEvaluator(clf, dtype=np.float64)
    post, dens = fast.posteriors_and_log_density(pixels)
    post64, dens64 = exact.posteriors_and_log_density(pixels.astype(np.float64))
    assert post.dtype == np.float32 and post.shape == (len(pixels), 3)
    np.testing.assert_array_equal(fast.posterior_density_rows(pixels), np.column_stack([post, dens]))
    np.testing.assert_allclose(post, post64, atol=1e-5)
    np.testing.assert_allclose(dens, dens64, atol=1e-4 * max(1.0, np.abs(dens64).max()))
    np.testing.assert_allclose(post.sum(axis=1), 1.0, atol=1e-6)
    np.testing.assert_allclose(post64, clf.predict_proba(pixels), atol=1e-9)


def test_rows_that_are_not_finite_take_the_numpy_path_and_stay_nan():
    rng = np.random.default_rng(3)
    X, y = _three_classes(rng, 3)
    ev = MixtureEvaluator(MoGClassifier(2, random_state=0).fit(X, y))
    pixels = rng.random((50, 3)).astype(np.float32)
    pixels[7, 1] = np.nan
    post, dens = ev.posteriors_and_log_density(pixels)
    assert np.isnan(post[7]).all() and np.isnan(dens[7])
    assert np.isfinite(np.delete(post, 7, axis=0)).all()


def test_the_kernel_takes_unequal_components_per_class():
    """Owners need not be equal-sized or ordered: a class of one component beside one of three."""
    factors = np.stack([np.eye(2, dtype=np.float32) * s for s in (10.0, 5.0, 20.0, 8.0)])
    means = np.float32([[0.2, 0.2], [0.8, 0.8], [0.5, 0.1], [0.3, 0.9]])
    offsets = np.einsum("kd,kjd->kj", means, factors).astype(np.float32)
    weights = np.float32([1.0, 0.5, 0.3, 0.2])
    consts = (np.log(weights) - np.log(2 * np.pi) + np.log(np.abs(np.linalg.det(factors)))).astype(np.float32)
    owner = np.array([0, 1, 1, 1])
    x = np.random.default_rng(4).random((777, 2)).astype(np.float32)
    rows = mixture_posteriors(x, factors, offsets, consts, owner, 2)
    post, dens = rows[:, :2], rows[:, 2]
    comp = np.stack(
        [
            c - 0.5 * np.sum((x @ f.T - o) ** 2, axis=1)
            for f, o, c in zip(factors.astype(np.float64), offsets, consts, strict=True)
        ]
    )
    per_class = np.stack([np.logaddexp.reduce(comp[owner == c], axis=0) for c in (0, 1)])
    expected = np.exp(per_class - np.logaddexp.reduce(per_class, axis=0))
    np.testing.assert_allclose(post, expected.T, atol=1e-5)
    np.testing.assert_allclose(dens, np.logaddexp.reduce(per_class, axis=0) - np.log(2), atol=1e-4)


def _old_patch_means(values: np.ndarray, ids: np.ndarray, n: int) -> np.ndarray:
    """Patch means of per-pixel rows the straightforward way (np.bincount per column, float64)."""
    keep = ids >= 0
    counts = np.bincount(ids[keep], minlength=n)
    cols = [
        np.bincount(ids[keep], weights=values[keep, j].astype(np.float64), minlength=n) for j in range(values.shape[1])
    ]
    return np.stack(cols, axis=1) / counts[:, None]


def _patch_ids(rng: np.random.Generator, n_pixels: int, n_patches: int) -> np.ndarray:
    """Runs of equal ids (as an image's patches make them) with gaps of -1; every id present."""
    runs = rng.integers(1, 40, n_pixels)
    ids = np.repeat(rng.integers(-1, n_patches, len(runs)), runs)[:n_pixels].astype(np.int32)
    ids[: n_patches * 3] = np.repeat(np.arange(n_patches, dtype=np.int32), 3)
    return ids


@pytest.mark.parametrize("d, k", [(1, 2), (3, 3), (4, 2)])
def test_patch_posteriors_equal_the_patch_means_of_the_pixel_posteriors(d, k):
    """The fused pass against the pixel kernel's rows, their patch means and float64: the pixel posteriors and labels
    bit for bit, their patch means within float64 rounding, ln f(y) within float32 rounding, the features' means
    equal; pixels in no patch change nothing; far pixels (exp floor) and a pixel count that is not a multiple of the
    block included."""
    rng = np.random.default_rng(21 + d)
    X, y = _three_classes(rng, d)
    clf = MoGClassifier(k, random_state=0).fit(X, y)
    pixels = np.concatenate([rng.random((20_001, d)), rng.normal(0.5, 3.0, (300, d))]).astype(np.float32)
    rng.shuffle(pixels)
    ids = _patch_ids(rng, len(pixels), 57)
    fast, exact = MixtureEvaluator(clf), MixtureEvaluator(clf, dtype=np.float64)
    rows = fast.posterior_density_rows(pixels)
    want = _old_patch_means(rows, ids, 57)
    want64 = _old_patch_means(np.column_stack(exact.posteriors_and_log_density(pixels.astype(np.float64))), ids, 57)
    got = patch_posteriors(pixels, ids, 57, *fast.kernel_args, labels=True, posteriors=True, feature_sums=True)
    assert got.means.shape == (57, 3 + 1 + d) and got.labels.dtype == np.uint8 and got.posteriors.dtype == np.float32
    np.testing.assert_allclose(got.means[:, :3], want[:, :3], rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(got.means[:, :3], want64[:, :3], atol=1e-5)
    np.testing.assert_allclose(got.means[:, 3], want[:, 3], rtol=1e-6, atol=1e-5)
    np.testing.assert_allclose(got.means[:, 3], want64[:, 3], rtol=1e-6, atol=1e-4)
    np.testing.assert_allclose(got.means[:, 4:], _old_patch_means(pixels, ids, 57), rtol=1e-6)
    np.testing.assert_array_equal(got.posteriors, rows[:, :3])
    np.testing.assert_array_equal(got.labels, np.argmax(rows[:, :3], axis=1))
    alone = patch_posteriors(pixels, ids, 57, *fast.kernel_args)  # pixels in no patch not evaluated
    assert alone.labels is None and alone.posteriors is None and alone.means.shape == (57, 4)
    np.testing.assert_allclose(alone.means, got.means[:, :4], rtol=1e-12, atol=1e-12)
    inside = ids >= 0
    only = patch_posteriors(pixels[inside], ids[inside], 57, *fast.kernel_args, labels=True, posteriors=True)
    np.testing.assert_array_equal(only.posteriors, got.posteriors[inside])  # each pixel alone: the same values


def test_patch_posteriors_of_a_patch_without_pixels_are_nan():
    rng = np.random.default_rng(5)
    X, y = _three_classes(rng, 3)
    ev = MixtureEvaluator(MoGClassifier(2, random_state=0).fit(X, y))
    ids = np.array([0, 0, -1, 2, 2, 2], np.int32)
    got = patch_posteriors(rng.random((6, 3)).astype(np.float32), ids, 3, *ev.kernel_args)
    assert np.isnan(got.means[1]).all() and np.isfinite(got.means[[0, 2]]).all()
    with pytest.raises(ValueError, match="one id a row"):
        patch_posteriors(np.zeros((6, 3), np.float32), ids[:5], 3, *ev.kernel_args)


def test_colour_patch_posteriors_equal_every_pixel_evaluated():
    """By distinct 8-bit colour as on every pixel, bit for bit per pixel (the same compiled arithmetic); the table is
    left empty for the next image; only the colours of pixels in a patch are evaluated without pixel outputs."""
    rng = np.random.default_rng(8)
    X, y = _three_classes(rng, 3)
    ev = MixtureEvaluator(MoGClassifier(3, random_state=0).fit(X, y))
    rgb = rng.integers(0, 256, (30_000, 3), dtype=np.uint8)
    rgb[10_000:] = rgb[rng.integers(0, 10_000, 20_000)]  # colours repeat, as in a camera image
    rows = rgb.astype(np.float32) * np.float32(1 / 255)
    ids = _patch_ids(rng, len(rgb), 40)
    table = ColourTable()
    every = patch_posteriors(rows, ids, 40, *ev.kernel_args, labels=True, posteriors=True)
    for _ in range(2):  # the second image finds an empty table
        got = colour_patch_posteriors(rgb, rows, ids, 40, table, *ev.kernel_args, labels=True, posteriors=True)
        np.testing.assert_array_equal(got.posteriors, every.posteriors)
        np.testing.assert_array_equal(got.labels, every.labels)
        np.testing.assert_allclose(got.means, every.means, rtol=1e-12, atol=1e-12)
        assert not table.table.any()
    plain = colour_patch_posteriors(rgb, rows, ids, 40, table, *ev.kernel_args)
    assert plain.labels is None and plain.posteriors is None
    np.testing.assert_allclose(plain.means, every.means, rtol=1e-12, atol=1e-12)
    with pytest.raises(ValueError, match="uint8"):
        colour_patch_posteriors(rows, rows, ids, 40, table, *ev.kernel_args)


def test_the_logarithm_of_the_total_is_that_of_numpy():
    """ln f(y) takes ln(total) by range reduction and a polynomial: within 2 float32 ulp of NumPy's over totals from
    1 to 50 components (one pixel's ln f(y) = ln(total) + peak - ln C, the peak chosen 0 here)."""
    m = 50
    factors = np.zeros((m, 1, 1), np.float32)  # every component the same flat density: total = m exactly
    consts = np.zeros(m, np.float32)
    for n_comp in (1, 2, 3, 7, 16, 50):
        mixtures = (factors[:n_comp], np.zeros((n_comp, 1), np.float32), consts[:n_comp], np.zeros(n_comp, np.int64))
        got = patch_posteriors(np.zeros((1, 1), np.float32), np.zeros(1, np.int32), 1, *mixtures, 1)
        ulp = np.spacing(np.float32(max(1.0, np.log(n_comp))))
        assert abs(got.means[0, 1] - np.log(np.float32(n_comp))) <= 2 * ulp
    # totals between the integers: two components, the second exp(-t) below the first
    t = np.linspace(0.0, 20.0, 4001).astype(np.float32)
    x = np.sqrt(2 * t)[:, None].astype(np.float32)
    f2 = np.stack([np.zeros((1, 1), np.float32), np.ones((1, 1), np.float32)])
    mixtures = (f2, np.zeros((2, 1), np.float32), np.zeros(2, np.float32), np.zeros(2, np.int64))
    got = patch_posteriors(x, np.arange(len(x), dtype=np.int32), len(x), *mixtures, 1)
    want = np.log1p(np.exp(-t.astype(np.float64)))
    np.testing.assert_allclose(got.means[:, 1], want, atol=2e-7)
