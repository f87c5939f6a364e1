"""Tests of the Mixture-of-Gaussians classifier (§2.2, App. A) and its fast evaluation path."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from sklearn.exceptions import NotFittedError
from sklearn.mixture import GaussianMixture

from pipeline.classify.mog import MoGClassifier, fit_thesis_mixture, gaussian_log_density
from pipeline.classify.mog_fast import MixtureEvaluator

MODES = np.array([[0.2, 0.2, 0.2], [0.5, 0.4, 0.3], [0.8, 0.7, 0.6]])


def three_mode_class(rng: np.random.Generator, n: int = 1000, sigma: float = 0.03) -> np.ndarray:
    return np.vstack([rng.normal(m, sigma, (n, 3)) for m in MODES])


def two_classes(rng: np.random.Generator, n: int = 3000):
    a = rng.normal([0.3, 0.3, 0.3], 0.05, (n, 3))
    b = rng.normal([0.5, 0.45, 0.4], 0.08, (n, 3))
    return np.vstack([a, b]), np.r_[np.zeros(n, int), np.ones(n, int)]


def test_eq3_initialisation_and_eq_a11_stopping_rule():
    X = three_mode_class(np.random.default_rng(1)) * 10
    gm, trace = fit_thesis_mixture(X, n_components=3, max_iter=20)
    errors = np.array(trace.errors)
    # E_0 is Eq. A.1 at the Eq. 3 start (k-means means, weights 1/K, identity covariance)
    assert trace.n_iter <= 20
    # Eq. A.11: every step before the last changed E by at least 1 % of |E_old|; the last by less (or hit 20)
    rel = np.abs(np.diff(errors)) / np.abs(errors[:-1])
    assert (rel[:-1] >= 0.01).all()
    assert trace.converged == (rel[-1] < 0.01)
    # the final error is exactly -sum ln f(y) of the fitted model (Eq. A.1)
    assert errors[-1] == pytest.approx(-gm.score_samples(X).sum(), rel=1e-9)
    # EM never increases the error (monotone likelihood)
    assert (np.diff(errors) <= 1e-6 * np.abs(errors[:-1])).all()
    # the three modes are found
    found = np.sort(gm.means_[:, 0] / 10)
    np.testing.assert_allclose(found, MODES[:, 0], atol=0.01)


def test_initial_error_is_eq_a1_at_identity_covariance():
    rng = np.random.default_rng(2)
    X = rng.normal(0, 1, (500, 2))
    means = np.array([[0.0, 0.0], [1.0, 1.0]])
    covs = np.broadcast_to(np.eye(2), (2, 2, 2))
    w = np.array([0.5, 0.5])
    # reference: sklearn's own density with the same parameters
    gm = GaussianMixture(2, covariance_type="full")
    gm.weights_, gm.means_, gm.covariances_ = w, means, covs.copy()
    gm.precisions_cholesky_ = np.linalg.cholesky(np.linalg.inv(covs))
    np.testing.assert_allclose(gaussian_log_density(X, means, covs, w), gm.score_samples(X), rtol=1e-12)


def test_identity_init_collapses_modes_in_raw_unit_range_so_classifier_standardises():
    """Eq. 3's Sigma = I is far wider than [0, 1]-scaled features: the modes collapse and the 1 % rule stops."""
    X = three_mode_class(np.random.default_rng(0))
    raw, _ = fit_thesis_mixture(X, n_components=3)
    z = (X - X.mean(0)) / X.std(0)
    std, _ = fit_thesis_mixture(z, n_components=3)
    raw_ll = raw.score(X)
    std_ll = std.score(z) - np.log(X.std(0)).sum()
    assert std_ll > raw_ll + 1.0  # nats per sample: standardising recovers the three modes
    assert np.ptp(raw.means_[:, 0]) < 0.2  # collapsed towards the global mean (modes span 0.6)
    clf = MoGClassifier(3).fit(X, np.zeros(len(X), int) + (X[:, 0] > 0.65))
    assert clf.traces_[0].n_iter >= 2


def test_classifier_labels_posteriors_density():
    rng = np.random.default_rng(3)
    X, y = two_classes(rng)
    clf = MoGClassifier(3, random_state=0).fit(X, y)
    Xt, yt = two_classes(np.random.default_rng(4), 1000)
    assert (clf.predict(Xt) == yt).mean() > 0.9
    p = clf.predict_proba(Xt)
    np.testing.assert_allclose(p.sum(1), 1.0, atol=1e-12)
    # Eq. 4 (ML) and Eq. 6 (MAP with equal priors) give the same label
    np.testing.assert_array_equal(clf.classes_[p.argmax(1)], clf.predict(Xt))
    # Eq. 5: P(x_i|y) = f(y|x_i) P(x_i) / f(y) with P(x_i) = 1/2
    ll = clf.class_log_likelihood(Xt)
    np.testing.assert_allclose(p[:, 0], np.exp(ll[:, 0]) * 0.5 / clf.density(Xt), rtol=1e-9)
    # f(y) integrates to ~1 over a grid covering the data (a density, in the caller's units)
    g = np.linspace(-0.2, 1.0, 41)
    cell = (g[1] - g[0]) ** 3
    grid = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
    assert clf.density(grid).sum() * cell == pytest.approx(1.0, abs=0.03)


def test_estimator_conventions():
    clf = MoGClassifier(2)
    with pytest.raises(NotFittedError):
        clf.predict(np.zeros((3, 3)))
    X, y = two_classes(np.random.default_rng(5), 200)
    assert clf.fit(X, y) is clf
    with pytest.raises(ValueError, match="features"):
        clf.predict(np.zeros((3, 2)))
    with pytest.raises(ValueError, match="at least 2 classes"):
        MoGClassifier(2).fit(X, np.zeros(len(X)))
    with pytest.raises(ValueError, match="NaN"):
        MoGClassifier(2).fit(np.full((10, 3), np.nan), np.r_[np.zeros(5), np.ones(5)])
    assert MoGClassifier(4).get_params()["n_components"] == 4
    # string labels work as in scikit-learn
    names = np.where(y == 0, "rock", "sand")
    assert set(MoGClassifier(2).fit(X, names).predict(X[:5])) <= {"rock", "sand"}


def test_fast_evaluation_agrees_with_score_samples():
    rng = np.random.default_rng(6)
    X, y = two_classes(rng)
    clf = MoGClassifier(3).fit(X, y)
    ev = MixtureEvaluator(clf)
    pixels = rng.random((307200 // 8, 3))
    exact = clf.class_log_likelihood(pixels)
    fast = ev.class_log_likelihood(pixels)
    assert fast.dtype == np.float32
    np.testing.assert_allclose(fast, exact, atol=5e-3 * np.abs(exact).max())
    assert np.abs(ev.predict_proba(pixels) - clf.predict_proba(pixels)).max() < 1e-3
    assert (ev.predict(pixels) != clf.predict(pixels)).mean() < 1e-3
    np.testing.assert_allclose(ev.log_density(pixels), clf.log_density(pixels), atol=1e-2)
    exact64 = MixtureEvaluator(clf, dtype=np.float64).class_log_likelihood(pixels)
    np.testing.assert_allclose(exact64, exact, rtol=1e-9, atol=1e-9)


@settings(max_examples=15, deadline=None)
@given(st.integers(0, 2**31 - 1), st.integers(1, 4))
def test_posteriors_sum_to_one(seed, k):
    rng = np.random.default_rng(seed)
    X, y = two_classes(rng, 60)
    clf = MoGClassifier(k, random_state=seed % 1000).fit(X, y)
    p = clf.predict_proba(rng.normal(0.4, 0.5, (50, 3)))
    assert np.isfinite(p).all()
    np.testing.assert_allclose(p.sum(1), 1.0, atol=1e-9)


def test_posteriors_and_log_density_in_one_pass_match_the_classifier():
    from pipeline.classify.mog_fast import posteriors_and_log_density

    rng = np.random.default_rng(7)
    X, y = two_classes(rng, 500)
    clf = MoGClassifier(2).fit(X, y)
    ll = clf.class_log_likelihood(X)
    post, log_density = posteriors_and_log_density(ll)
    np.testing.assert_allclose(post, clf.predict_proba(X), rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(log_density, clf.log_density(X), rtol=1e-12)


def test_fast_evaluation_paths_agree_and_return_posteriors_with_density():
    """The one-reshape log-sum-exp (equal K per class) and the per-class loop give the same values; the fused
    posteriors/density method equals predict_proba and log_density of the classifier."""
    rng = np.random.default_rng(8)
    X, y = two_classes(rng, 400)
    clf = MoGClassifier(3).fit(X, y)
    pixels = rng.random((5000, 3))
    ev = MixtureEvaluator(clf, dtype=np.float64)
    assert ev._equal_k
    general = MixtureEvaluator(clf, dtype=np.float64)
    general._equal_k = False
    np.testing.assert_allclose(ev.class_log_likelihood(pixels), general.class_log_likelihood(pixels), rtol=1e-12)
    post, dens = ev.posteriors_and_log_density(pixels)
    assert post.shape == (5000, 2) and post.flags.c_contiguous and dens.shape == (5000,)
    np.testing.assert_allclose(post, clf.predict_proba(pixels), atol=1e-12)
    np.testing.assert_allclose(dens, clf.log_density(pixels), rtol=1e-10)


def _two_stage(ev: MixtureEvaluator, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The reference float64 evaluation: per-class log-sum-exp over the components, then Eq. 5 over the classes."""
    from pipeline.classify.mog_fast import posteriors_and_log_density

    return posteriors_and_log_density(np.ascontiguousarray(ev.class_log_likelihood(X)))


@pytest.mark.parametrize("d, k, n_classes", [(3, 3, 2), (9, 3, 3), (4, 2, 3), (6, 1, 4)])
def test_float64_one_peak_quadratic_path_equals_the_two_stage_evaluation_and_scikit_learn(d, k, n_classes):
    """The float64 path (one GEMM of quadratic features, one shared peak) gives the two-stage log-sum-exp's and the
    classifier's posteriors and ln f(y), overlapping classes of very different feature scales, rows far from the
    mean too: to ~1e-11 (the quadratic terms cancel a little; the two-stage path is within ~1e-13 of scikit-learn)."""
    rng = np.random.default_rng(20 + d)
    centres = rng.normal(0.0, 0.7, (n_classes, d))
    y = rng.integers(0, n_classes, 3000)
    scales = np.array([1.0, 40.0, 0.01, 5.0, 1.0, 2.0, 1.0, 1.0, 100.0])[:d]
    X = (centres[y] + rng.standard_normal((3000, d))) * scales + 50.0
    clf = MoGClassifier(k).fit(X, y)
    ev = MixtureEvaluator(clf, dtype=np.float64)
    test = np.vstack([X[:500], X[:200] + rng.normal(0.0, 4.0, (200, d)) * scales])  # training-like, far rows
    post, dens = ev.posteriors_and_log_density(test)
    assert post.shape == (700, n_classes) and post.flags.c_contiguous and dens.shape == (700,)
    ref_post, ref_dens = _two_stage(ev, test)
    assert 0.05 < np.median(ref_post.max(axis=1)) < 0.999  # the classes overlap: posteriors are not all 0 or 1
    np.testing.assert_allclose(post, ref_post, rtol=0, atol=1e-11)
    np.testing.assert_allclose(dens, ref_dens, rtol=0, atol=1e-10)
    np.testing.assert_allclose(post, clf.predict_proba(test), rtol=0, atol=1e-11)
    np.testing.assert_allclose(dens, clf.log_density(test), rtol=0, atol=1e-10)
    np.testing.assert_allclose(post.sum(axis=1), 1.0, rtol=0, atol=1e-14)
    assert (post.argmax(axis=1) == ref_post.argmax(axis=1)).all()


def test_float64_path_on_saturated_posterior_features_and_unequal_components():
    """Meta fusion's features are posteriors, many at 0 or 1: some components are very narrow (precisions ~1e6),
    the quadratic terms large; the values still equal the two-stage evaluation's to ~1e-9. A class with fewer
    components (the per-class loop of the two-stage path) gives the same too."""
    rng = np.random.default_rng(31)
    y = rng.integers(0, 3, 4000)
    p = np.clip(np.array([0.9, 0.2, 0.5])[y] + 0.2 * rng.standard_normal(4000), 0.0, 1.0)
    q = np.clip(np.array([0.1, 0.8, 0.5])[y] + 0.2 * rng.standard_normal(4000), 0.0, 1.0)
    X = np.column_stack([p, q, 1 - p])
    clf = MoGClassifier(3).fit(X, y)
    ev = MixtureEvaluator(clf, dtype=np.float64)
    post, dens = ev.posteriors_and_log_density(X)
    ref_post, ref_dens = _two_stage(ev, X)
    np.testing.assert_allclose(post, ref_post, rtol=0, atol=1e-9)
    np.testing.assert_allclose(dens, ref_dens, rtol=0, atol=1e-8)
    assert (post.argmax(axis=1) == ref_post.argmax(axis=1)).all()
    # drop one component of class 0: K = 2, 3, 3
    keep = np.flatnonzero(~((ev._owner == 0) & (np.arange(ev._n_comp) == 0)))
    d = ev.n_features_in_
    rows = (keep[:, None] * d + np.arange(d)).ravel()
    ev._factors, ev._offsets = ev._factors[rows], ev._offsets[rows]
    ev._consts, ev._owner, ev._n_comp = ev._consts[keep], ev._owner[keep], len(keep)
    ev._equal_k, ev._quadratic, ev._class_sum_matrix = False, None, None
    post, dens = ev.posteriors_and_log_density(X)
    ref_post, ref_dens = _two_stage(ev, X)
    np.testing.assert_allclose(post, ref_post, rtol=0, atol=1e-9)
    np.testing.assert_allclose(dens, ref_dens, rtol=0, atol=1e-8)


def test_float64_rows_that_are_not_finite_take_the_two_stage_path():
    rng = np.random.default_rng(9)
    X, y = two_classes(rng, 300)
    ev = MixtureEvaluator(MoGClassifier(2).fit(X, y), dtype=np.float64)
    test = X[:6].copy()
    test[2, 1] = np.nan
    test[4, 0] = np.inf
    post, dens = ev.posteriors_and_log_density(test)
    ref_post, ref_dens = _two_stage(ev, test)
    np.testing.assert_array_equal(post, ref_post)
    np.testing.assert_array_equal(dens, ref_dens)
    assert np.isnan(post[2]).all() and np.isnan(dens[2])
    np.testing.assert_allclose(post[[0, 1, 3, 5]], ev.posteriors_and_log_density(test[[0, 1, 3, 5]])[0], atol=1e-12)
