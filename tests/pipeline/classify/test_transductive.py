"""Self-training on one image's confident patches: it recovers what a shift between images costs a trained
model, and leaves alone what it cannot judge."""

from __future__ import annotations

import numpy as np
import pytest
from sklearn.linear_model import LogisticRegression

from pipeline.classify.transductive import SelfTrainConfig, self_train


def _two_blobs(rng: np.random.Generator, n: int, offset: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two classes 3 apart along the first axis, with a second, uninformative axis; all moved by ``offset``."""
    y = np.repeat([0, 1], n)
    X = rng.normal(size=(2 * n, 2))
    X[:, 0] += 3.0 * y
    return X + offset, y


@pytest.fixture
def shifted_image():
    """A model fitted on one image, and another image whose features moved by 1.2 along the class axis (other
    light): the model's boundary now cuts through class 0."""
    rng = np.random.default_rng(7)
    X_train, y_train = _two_blobs(rng, 400, np.zeros(2))
    model = LogisticRegression().fit(X_train, y_train)
    X_test, y_test = _two_blobs(rng, 400, np.array([1.2, 0.0]))
    return X_test, y_test, model.predict_proba(X_test)


def test_self_training_recovers_most_of_what_the_shift_cost(shifted_image):
    X, y, post = shifted_image
    before = (post.argmax(1) == y).mean()
    after = (self_train(X, post, SelfTrainConfig(weight=0.8, keep=0.5)).argmax(1) == y).mean()
    assert before < 0.82  # the shift costs the trained model (the Bayes rate of these blobs is 0.93)
    assert after > before + 0.05


def test_posteriors_stay_distributions_and_weight_zero_changes_nothing(shifted_image):
    X, _, post = shifted_image
    out = self_train(X, post, SelfTrainConfig(weight=0.5))
    np.testing.assert_allclose(out.sum(1), 1.0)
    assert (out > 0).all()
    np.testing.assert_allclose(self_train(X, post, SelfTrainConfig(weight=0.0)), post, atol=1e-6)


def test_an_image_of_one_predicted_class_is_left_as_it_is():
    """Nothing to contrast within the image: the per-image model abstains, the trained posteriors stand."""
    rng = np.random.default_rng(3)
    X = rng.normal(size=(300, 4))
    post = np.column_stack([np.full(300, 0.9), np.full(300, 0.1)])
    np.testing.assert_allclose(self_train(X, post, SelfTrainConfig(weight=0.9)), post)


def test_a_class_without_pseudo_labels_keeps_its_trained_share():
    """Three classes, the image shows two: the third's posterior is the trained model's, not zeroed (abstain, not
    veto)."""
    rng = np.random.default_rng(5)
    X, y = _two_blobs(rng, 200, np.zeros(2))
    post = np.column_stack([0.7 - 0.4 * y, 0.1 + 0.4 * y, np.full(len(y), 0.2)])
    out = self_train(X, post, SelfTrainConfig(weight=0.7))
    np.testing.assert_allclose(out[:, 2], 0.2, rtol=0.35)
    assert out[:, 2].min() > 0.1


def test_rows_must_match():
    with pytest.raises(ValueError, match="differ in rows"):
        self_train(np.zeros((3, 2)), np.full((4, 2), 0.5), SelfTrainConfig(weight=0.5))
