"""Tests of the pluggable block classifiers: interface, numpy predict == scikit-learn's, state round trip."""

from __future__ import annotations

import json

import numpy as np
import pytest
from sklearn.exceptions import NotFittedError

from pipeline.classify.classifiers import (
    CLASSIFIER_TYPES,
    BoostedTreesClassifier,
    LogisticClassifier,
    MLPBlockClassifier,
    balanced_weights,
    classifier_from_state,
    make_classifier,
)

FAST = {"logistic": {}, "mlp": {"hidden": (16,), "max_iter": 60}, "gbt": {"max_iter": 20}}


def blobs(n_classes: int, n: int = 600, d: int = 5, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    centres = rng.normal(0, 2.0, (n_classes, d))
    y = rng.integers(0, n_classes, n)
    X = centres[y] + rng.normal(0, 1.0, (n, d))
    return X * 10 + 3, np.array([10, 20, 30, 40])[y]  # unstandardised features, non-contiguous labels


@pytest.mark.parametrize("kind", CLASSIFIER_TYPES)
@pytest.mark.parametrize("n_classes", [2, 3])
def test_numpy_predict_matches_sklearn(kind, n_classes):
    X, y = blobs(n_classes)
    clf = make_classifier(kind, **FAST[kind]).fit(X, y)
    ours = clf.predict_proba(X)
    theirs = clf.sklearn_model_.predict_proba(clf._standardize(X))
    np.testing.assert_allclose(ours, theirs, atol=1e-9)
    np.testing.assert_allclose(ours.sum(1), 1.0)
    assert clf.classes_.tolist() == [10, 20, 30][:n_classes]
    assert (clf.predict(X) == y).mean() > 0.8


@pytest.mark.parametrize("kind", CLASSIFIER_TYPES)
def test_state_round_trip_without_pickle(kind, tmp_path):
    X, y = blobs(3, seed=1)
    clf = make_classifier(kind, **FAST[kind]).fit(X, y)
    meta, arrays = clf.to_state()
    assert meta["type"] == kind
    (tmp_path / "m.json").write_text(json.dumps(meta))
    np.savez(tmp_path / "m.npz", **arrays)
    with np.load(tmp_path / "m.npz", allow_pickle=False) as z:
        back = classifier_from_state(json.loads((tmp_path / "m.json").read_text()), dict(z))
    assert type(back) is type(clf)
    assert not hasattr(back, "sklearn_model_")
    np.testing.assert_array_equal(back.predict_proba(X), clf.predict_proba(X))
    np.testing.assert_array_equal(back.classes_, clf.classes_)


def test_balanced_weights_equalise_classes():
    y = np.array([0] * 90 + [1] * 10)
    w = balanced_weights(y)
    assert w[y == 0].sum() == pytest.approx(w[y == 1].sum())
    assert w.mean() == pytest.approx(1.0)


def test_balanced_weighting_raises_minority_recall():
    rng = np.random.default_rng(3)
    X = np.concatenate([rng.normal(0, 1, (900, 2)), rng.normal(1.2, 1, (100, 2))])
    y = np.array([0] * 900 + [1] * 100)
    plain = LogisticClassifier(class_weight=None).fit(X, y).predict(X)
    balanced = LogisticClassifier().fit(X, y).predict(X)
    assert (balanced[y == 1] == 1).mean() > (plain[y == 1] == 1).mean() + 0.2


def test_errors_are_clear():
    X, y = blobs(2)
    with pytest.raises(NotFittedError):
        BoostedTreesClassifier().predict_proba(X)
    with pytest.raises(ValueError, match="at least 2 classes"):
        MLPBlockClassifier().fit(X, np.zeros(len(X)))
    with pytest.raises(ValueError, match="unknown classifier type"):
        make_classifier("svm")
    clf = LogisticClassifier().fit(X, y)
    with pytest.raises(ValueError, match="features"):
        clf.predict(X[:, :3])
    meta, arrays = clf.to_state()
    with pytest.raises(ValueError, match="classifier type"):
        classifier_from_state({**meta, "type": "svm"}, arrays)


def test_mlp_ensemble_averages_its_members():
    X, y = blobs(3, seed=4)
    ens = MLPBlockClassifier(hidden=(8,), max_iter=40, n_models=3).fit(X, y)
    members = [m.predict_proba(ens._standardize(X)) for m in ens.sklearn_models_]
    np.testing.assert_allclose(ens.predict_proba(X), np.mean(members, axis=0), atol=1e-9)
    meta, arrays = ens.to_state()
    assert {k.split("/")[0] for k in arrays if "/" in k} == {"m0", "m1", "m2"}
    np.testing.assert_array_equal(classifier_from_state(meta, arrays).predict_proba(X), ens.predict_proba(X))
