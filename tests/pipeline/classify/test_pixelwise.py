"""Tests of pipeline.classify.pixelwise: training-pixel sampling and per-pixel posterior / density images."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from pipeline.classes import UNKNOWN
from pipeline.classify.mog import MoGClassifier
from pipeline.classify.mog_fast import MixtureEvaluator
from pipeline.classify.pixelwise import log_density_image, posterior_image, sample_training_pixels


def _tagged_images() -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Two label images and features that record (label, image index, pixel index) of every pixel.

    Image 0 (10 x 20): 100 px label 0, 50 px label 1, 30 px label 2, 20 px unknown.
    Image 1 (15 x 20): 200 px label 0, 40 px label 1, 60 px unknown.
    """
    labels = [np.full(200, UNKNOWN, np.uint8), np.full(300, UNKNOWN, np.uint8)]
    labels[0][:100], labels[0][100:150], labels[0][150:180] = 0, 1, 2
    labels[1][:200], labels[1][200:240] = 0, 1
    rng = np.random.default_rng(0)
    for lab in labels:
        rng.shuffle(lab)
    labels = [labels[0].reshape(10, 20), labels[1].reshape(15, 20)]
    feats = []
    for i, lab in enumerate(labels):
        idx = np.arange(lab.size, dtype=np.float32).reshape(lab.shape)
        feats.append(np.dstack([lab.astype(np.float32), np.full(lab.shape, i, np.float32), idx]))
    return feats, labels


def test_samples_are_capped_per_class_and_never_unknown() -> None:
    feats, labels = _tagged_images()
    X, y = sample_training_pixels(
        feats, labels, class_ids={0: 0, 1: 1}, max_per_class=120, rng=np.random.default_rng(1)
    )
    assert X.dtype == np.float32 and X.shape[1] == 3 and y.dtype == np.int64
    assert np.count_nonzero(y == 0) == 120  # 300 available
    assert np.count_nonzero(y == 1) == 90  # only 50 + 40 available: all of them
    np.testing.assert_array_equal(X[:, 0], y)  # the pixel's label id maps to its class index
    assert not np.isin(X[:, 0], [2, UNKNOWN]).any()
    keys = X[:, 1] * 1000 + X[:, 2]
    assert np.unique(keys).size == keys.size  # without replacement


def test_draw_is_uniform_across_images() -> None:
    """Class 0 has 100 px in image 0 and 200 px in image 1: a draw of 150 takes about 50 / 100."""
    feats, labels = _tagged_images()
    X, y = sample_training_pixels(feats, labels, class_ids={0: 0}, max_per_class=150, rng=np.random.default_rng(2))
    from_first = np.count_nonzero(X[:, 1] == 0)
    assert y.size == 150 and 35 <= from_first <= 65  # hypergeometric mean 50, sd 5.8


def test_class_ids_can_merge_and_renumber_labels() -> None:
    feats, labels = _tagged_images()
    X, y = sample_training_pixels(
        feats, labels, class_ids={2: 0, 0: 1, 1: 1}, max_per_class=1000, rng=np.random.default_rng(3)
    )
    assert np.count_nonzero(y == 0) == 30 and np.all(X[y == 0, 0] == 2)
    assert np.count_nonzero(y == 1) == 390 and np.isin(X[y == 1, 0], [0, 1]).all()


def test_sampling_is_reproducible_with_a_seed() -> None:
    feats, labels = _tagged_images()
    kw = {"class_ids": {0: 0, 1: 1}, "max_per_class": 20}
    a = sample_training_pixels(feats, labels, rng=np.random.default_rng(4), **kw)
    b = sample_training_pixels(feats, labels, rng=np.random.default_rng(4), **kw)
    c = sample_training_pixels(feats, labels, rng=np.random.default_rng(5), **kw)
    np.testing.assert_array_equal(a[0], b[0])
    assert not np.array_equal(a[0], c[0])


def test_pixels_with_non_finite_features_are_never_drawn() -> None:
    feats, labels = _tagged_images()
    feats[1][..., 0] = np.nan  # e.g. unknown distance everywhere in image 1
    X, y = sample_training_pixels(
        feats, labels, class_ids={0: 0, 1: 1}, max_per_class=1000, rng=np.random.default_rng(6)
    )
    assert np.isfinite(X).all() and np.all(X[:, 1] == 0)
    assert np.count_nonzero(y == 0) == 100 and np.count_nonzero(y == 1) == 50


def test_missing_class_gives_no_rows() -> None:
    feats, labels = _tagged_images()
    X, y = sample_training_pixels(feats, labels, class_ids={7: 0, 1: 1}, max_per_class=5, rng=np.random.default_rng(7))
    np.testing.assert_array_equal(y, [1] * 5)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"class_ids": {UNKNOWN: 0}}, "label id"),
        ({"class_ids": {}}, "class_ids"),
        ({"class_ids": {0: -1}}, "class index"),
        ({"max_per_class": 0}, "max_per_class"),
        ({"rng": 0}, "rng"),
    ],
)
def test_sampling_rejects_bad_arguments(kwargs: dict, match: str) -> None:
    feats, labels = _tagged_images()
    args = {"class_ids": {0: 0}, "max_per_class": 5, "rng": np.random.default_rng(0)} | kwargs
    with pytest.raises(ValueError, match=match):
        sample_training_pixels(feats, labels, **args)


def test_sampling_rejects_mismatched_images() -> None:
    feats, labels = _tagged_images()
    rng = np.random.default_rng(0)
    with pytest.raises(ValueError, match="label_images"):
        sample_training_pixels(feats, [labels[1], labels[0]], class_ids={0: 0}, max_per_class=5, rng=rng)
    with pytest.raises(ValueError, match="label_images"):
        sample_training_pixels(
            feats, [lab.astype(np.int32) for lab in labels], class_ids={0: 0}, max_per_class=5, rng=rng
        )
    with pytest.raises(ValueError, match="equal length"):
        sample_training_pixels(feats, labels[:1], class_ids={0: 0}, max_per_class=5, rng=rng)
    with pytest.raises(ValueError, match="dimension"):
        sample_training_pixels([feats[0], feats[1][..., :2]], labels, class_ids={0: 0}, max_per_class=5, rng=rng)


# --- posterior and density images ---------------------------------------------------------------------------


@pytest.fixture(scope="module")
def model() -> MoGClassifier:
    """Two 2-D Gaussian classes at (0.3, 0.3) and (0.7, 0.6)."""
    rng = np.random.default_rng(10)
    X = np.concatenate([rng.normal([0.3, 0.3], 0.05, (400, 2)), rng.normal([0.7, 0.6], 0.08, (400, 2))])
    return MoGClassifier(2, random_state=0).fit(X, np.repeat([0, 1], 400))


def test_posterior_image_matches_predict_proba(model: MoGClassifier) -> None:
    img = np.random.default_rng(11).random((6, 7, 2)).astype(np.float32)
    post = posterior_image(model, img)
    assert post.shape == (6, 7, 2) and post.dtype == np.float32
    np.testing.assert_allclose(post.reshape(-1, 2), model.predict_proba(img.reshape(-1, 2)), atol=1e-6)
    np.testing.assert_allclose(post.sum(axis=2), 1.0, atol=1e-6)  # Eq. 5


def test_posterior_image_classifies_the_class_means(model: MoGClassifier) -> None:
    img = np.array([[[0.3, 0.3], [0.7, 0.6]]], dtype=np.float32)
    post = posterior_image(model, img)
    assert post[0, 0, 0] > 0.99 and post[0, 1, 1] > 0.99


def test_log_density_image_matches_the_model(model: MoGClassifier) -> None:
    img = np.random.default_rng(12).random((5, 4, 2))
    dens = log_density_image(model, img)
    assert dens.shape == (5, 4) and dens.dtype == np.float32
    np.testing.assert_allclose(dens.ravel(), model.log_density(img.reshape(-1, 2)), rtol=1e-5)


def test_fast_evaluator_works_as_model(model: MoGClassifier) -> None:
    img = np.random.default_rng(13).random((8, 8, 2)).astype(np.float32)
    fast = MixtureEvaluator(model)
    np.testing.assert_allclose(posterior_image(fast, img), posterior_image(model, img), atol=1e-4)
    np.testing.assert_allclose(log_density_image(fast, img), log_density_image(model, img), rtol=1e-4)


def test_non_finite_pixels_give_nan_and_the_rest_is_unchanged(model: MoGClassifier) -> None:
    img = np.random.default_rng(14).random((4, 4, 2))
    holes = img.copy()
    holes[1, 2, 0] = np.nan
    holes[3, 0, 1] = np.inf
    post, dens = posterior_image(model, holes), log_density_image(model, holes)
    bad = ~np.isfinite(holes).all(axis=2)
    assert np.isnan(post[bad]).all() and np.isnan(dens[bad]).all()
    np.testing.assert_allclose(post[~bad], posterior_image(model, img)[~bad], atol=1e-6)
    np.testing.assert_allclose(dens[~bad], log_density_image(model, img)[~bad], rtol=1e-6)
    assert np.isnan(posterior_image(model, np.full((2, 2, 2), np.nan))).all()


def test_feature_image_must_be_float_3d(model: MoGClassifier) -> None:
    with pytest.raises(ValueError, match="feature_image"):
        posterior_image(model, np.zeros((2, 2, 2), np.uint8))
    with pytest.raises(ValueError, match="feature_image"):
        log_density_image(model, np.zeros((2, 2, 2, 2)))


@settings(max_examples=25, deadline=None)
@given(
    arrays(np.float32, st.tuples(st.integers(1, 6), st.integers(1, 6), st.just(2)), elements=st.floats(-1, 2, width=32))
)
def test_posteriors_sum_to_one(model: MoGClassifier, img: np.ndarray) -> None:
    post = posterior_image(model, img)
    np.testing.assert_allclose(post.sum(axis=2), 1.0, atol=1e-5)
    assert post.min() >= 0.0
