"""The near-to-far learner: it learns from wheel labels alone, reproducibly, and forgets the oldest cells."""

import numpy as np
import pytest
from sklearn.linear_model import LogisticRegression

from pipeline.proprio.online import NearToFarLearner, softmax_regression


def _terrain(rng: np.random.Generator, n: int, d: int = 6):
    """Cells of 3 classes whose patch features are class means + noise; (cells, features, classes)."""
    classes = rng.integers(0, 3, n)
    means = np.array(
        [[0.4, 0.35, 0.3, 0.08, 0.07, 0.09], [0.8, 0.75, 0.6, 0.02, 0.02, 0.02], [0.3, 0.55, 0.25, 0.05, 0.06, 0.05]]
    )[:, :d]
    features = means[classes] + rng.normal(0, 0.04, (n, d))
    cells = np.column_stack([np.arange(n), np.zeros(n, int)])
    return cells, features, classes


def test_hard_labels_give_scikit_learns_logistic_regression():
    rng = np.random.default_rng(0)
    _, X, y = _terrain(rng, 600)
    X = (X - X.mean(axis=0)) / X.std(axis=0)
    coef, intercept = softmax_regression(X, np.eye(3)[y], np.ones(len(y)), steps=3000, l2=0.01)
    ref = LogisticRegression(C=1 / (0.01 * len(y)), max_iter=2000).fit(X, y)  # the same penalty per sample
    ours = np.argmax(X @ coef + intercept, axis=1)
    assert (ours == ref.predict(X)).mean() > 0.99
    np.testing.assert_allclose(_proba(X, coef, intercept), ref.predict_proba(X), atol=0.02)


def _gradient_steps(X, targets, weights, start, steps, learning_rate=0.5, l2=0.01):
    """The update written out patch-major, the softmax of each row (as before the class-major arrays)."""
    coef, intercept = start[0].copy(), start[1].copy()
    w = weights / weights.sum()
    for _ in range(steps):
        residual = (_proba(X, coef, intercept) - targets) * w[:, None]
        coef -= learning_rate * (X.T @ residual + l2 * coef)
        intercept -= learning_rate * residual.sum(axis=0)
    return coef, intercept


@pytest.mark.parametrize("n", [1, 40, 2000])
def test_the_class_major_steps_equal_the_update_written_out(n):
    """Soft targets, some zero weights, a warm start: the same weights to float64 rounding."""
    rng = np.random.default_rng(n)
    X = rng.normal(size=(n, 9))
    targets = rng.dirichlet(np.ones(3), size=n)
    weights = rng.uniform(0.0, 1.0, n)
    weights[: n // 4] = 0.0
    weights[-1] = 0.5
    start = (rng.normal(0, 0.1, (9, 3)), rng.normal(0, 0.1, 3))
    coef, intercept = softmax_regression(X, targets, weights, start=start, steps=50)
    ref_coef, ref_intercept = _gradient_steps(X, targets, weights, start, 50)
    np.testing.assert_allclose(coef, ref_coef, rtol=0, atol=1e-12)
    np.testing.assert_allclose(intercept, ref_intercept, rtol=0, atol=1e-12)
    assert not np.allclose(coef, start[0], atol=1e-3)  # the steps moved the weights


def _proba(X, coef, intercept):
    z = X @ coef + intercept
    e = np.exp(z - z.max(axis=1, keepdims=True))
    return e / e.sum(axis=1, keepdims=True)


def test_learns_the_far_cells_from_noisy_confident_wheel_labels_only():
    """The wheels label the cells they cross with the proprioceptive posterior (right 90 % of the time, its
    confidence lower when wrong); cells never driven over are then classified from their features alone."""
    rng = np.random.default_rng(1)
    cells, features, classes = _terrain(rng, 2000)
    learner = NearToFarLearner(3)
    learner.observe(cells, features)
    assert learner.update() == 0  # nothing labelled yet: no version
    for i in range(0, 1000):  # the near half is driven over
        right = rng.random() < 0.9
        felt = classes[i] if right else (classes[i] + 1) % 3
        posterior = np.full(3, 0.05)
        posterior[felt] = 0.9
        assert learner.wheel_label(tuple(cells[i]), posterior, 0.9 if right else 0.4)
    assert learner.update() == 1 and learner.n_labelled == 1000
    far = learner.predict_proba(features[1000:]).argmax(axis=1)
    assert (far == classes[1000:]).mean() > 0.95
    assert not learner.wheel_label((10**6, 0), np.full(3, 1 / 3), 0.5)  # never seen by the cameras


def test_the_same_inputs_give_the_same_versions_bit_for_bit_and_state_restores_them():
    def run():
        rng = np.random.default_rng(2)
        cells, features, classes = _terrain(rng, 300)
        learner = NearToFarLearner(3, steps=50)
        learner.observe(cells, features)
        for i in range(200):
            learner.wheel_label(tuple(cells[i]), np.eye(3)[classes[i]], 1.0)
            if i % 50 == 49:
                learner.update()
        return learner, features

    a, features = run()
    b, _ = run()
    assert a.version == b.version == 4
    for key, value in a.state().items():
        np.testing.assert_array_equal(value, b.state()[key])
    restored = NearToFarLearner.head_from_state(a.state())
    np.testing.assert_array_equal(restored.predict_proba(features), a.predict_proba(features))
    assert restored.version == 4


def test_observations_average_per_cell_and_the_oldest_cells_are_forgotten():
    learner = NearToFarLearner(2, max_cells=3)
    learner.observe(np.array([[0, 0], [1, 0]]), np.array([[1.0, 2.0], [3.0, 4.0]]))
    learner.observe(np.array([[0, 0], [2, 0], [3, 0]]), np.array([[3.0, 4.0], [5.0, 6.0], [np.nan, 1.0]]))
    assert learner.n_seen == 3  # (3, 0) had a NaN feature: skipped
    np.testing.assert_array_equal(learner.features_of((0, 0)), [2.0, 3.0])
    learner.observe(np.array([[4, 0]]), np.array([[7.0, 8.0]]))  # (1, 0), seen longest ago, goes
    assert not learner.wheel_label((1, 0), np.array([0.5, 0.5]), 1.0) and learner.features_of((1, 0)) is None
    assert learner.wheel_label((0, 0), np.array([1.0, 0.0]), 1.0)
    with pytest.raises(ValueError, match="posterior"):
        learner.wheel_label((0, 0), np.array([0.7, 0.7]), 1.0)
    for excess in (0.99e-5, 1.02e-5, np.nan):  # a posterior's sum is taken as 1 where np.isclose takes it so
        posterior = np.array([1.0 + excess, 0.0])
        if np.isclose(posterior.sum(), 1.0):
            assert learner.wheel_label((0, 0), posterior, 1.0)
        else:
            with pytest.raises(ValueError, match="summing to 1"):
                learner.wheel_label((0, 0), posterior, 1.0)
    assert np.isclose(1.0 + 0.99e-5, 1.0) and not np.isclose(1.0 + 1.02e-5, 1.0)  # both sides of the edge ran
    with pytest.raises(ValueError, match="no model version"):
        learner.state()
