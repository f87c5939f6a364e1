"""Window features and labels of the vibration classifier, and its accuracy on a held-out synthetic drive."""

import numpy as np
import pytest
from scipy import signal

from pipeline.classes import BEACH
from pipeline.evaluation.proprio import evaluate_proprio, synthetic_drive
from pipeline.proprio.classifier import VibrationClassifier, window_features, window_labels, window_starts


def test_windows_are_one_second_half_overlapping_and_boundary_windows_unlabelled():
    np.testing.assert_array_equal(window_starts(250), [0, 50, 100, 150])
    np.testing.assert_array_equal(window_starts(99), [])
    classes = np.array([0] * 150 + [1] * 150)
    np.testing.assert_array_equal(window_labels(classes), [0, 0, -1, 1, 1])


def test_features_are_the_log_welch_spectrum_and_the_mean_sinkage_in_mm():
    rng = np.random.default_rng(1)
    vibration, sinkage = rng.standard_normal(300), rng.uniform(0, 0.03, 300)
    X = window_features(vibration, sinkage)
    assert X.shape == (5, 27)
    f, p = signal.welch(vibration[100:200], fs=100.0, nperseg=50)
    assert len(f) == 26 and f[-1] == 50.0
    np.testing.assert_allclose(X[2, :26], np.log10(p + 1e-10))
    np.testing.assert_allclose(X[2, 26], 1000 * sinkage[100:200].mean())
    with pytest.raises(ValueError, match="sinkage"):
        window_features(vibration, sinkage[:10])


def test_held_out_drive_accuracy_speed_normalisation_and_sinkage():
    """Trained on 600 s, scored on 300 s of another seed, speeds 0.05-0.15 m/s: raw spectra slide with speed and
    confuse the classes; brought to 0.1 m/s by the odometry they separate them (the figures of `terrain
    proprio-eval` at its defaults are in docs/results.md)."""
    scores = evaluate_proprio(BEACH.names, train_s=600, test_s=300, seed=0)
    raw, normalised, both = scores.values()
    assert raw["accuracy"] < 0.6
    assert normalised["accuracy"] > 0.85 and both["accuracy"] >= normalised["accuracy"]
    assert min(both["recall"]) > 0.8
    assert np.sum(both["confusion"]) == both["windows"] == raw["windows"]


def test_spectra_at_the_reference_speed_are_the_raw_ones_there():
    rng = np.random.default_rng(2)
    vibration = rng.standard_normal(400)
    np.testing.assert_allclose(window_features(vibration, speed=np.full(400, 0.1)), window_features(vibration))
    slow = window_features(vibration, speed=np.full(400, 0.05))
    assert not np.allclose(slow, window_features(vibration))


def test_classifier_refuses_one_class_and_gives_posteriors():
    drive = synthetic_drive(200, names=BEACH.names, seed=4)
    X, y = window_features(drive.vibration, drive.sinkage), window_labels(drive.classes)
    with pytest.raises(ValueError, match="2 classes"):
        VibrationClassifier().fit(X, np.where(y >= 0, 0, -1))
    p = VibrationClassifier().fit(X, y).predict_proba(X)
    np.testing.assert_allclose(p.sum(axis=1), 1.0)


@pytest.mark.parametrize("classes", [3, 2])
def test_posteriors_are_scikit_learns_pipeline_bit_for_bit(classes):
    """The unchecked arithmetic gives what scikit-learn's pipeline gives, to the bit (softmax for three classes,
    the logistic for two), on a drive's windows and on windows far outside it; an input scikit-learn refuses is
    still refused by it."""
    drive = synthetic_drive(200, names=BEACH.names, seed=4)
    X, y = window_features(drive.vibration, drive.sinkage), window_labels(drive.classes)
    if classes == 2:
        y = np.where(y == 2, 1, y)
    clf = VibrationClassifier().fit(X, y)
    far = np.random.default_rng(5).standard_normal((17, X.shape[1])) * 50
    for batch in (X, X[:1], far):
        got = clf.predict_proba(batch)
        assert got.shape == (len(batch), classes)
        assert np.array_equal(got, clf.model_.predict_proba(batch))
    with pytest.raises(ValueError, match="NaN"):
        clf.predict_proba(np.where(np.arange(X.shape[1]) == 3, np.nan, X[:2]))
    with pytest.raises(ValueError, match="features"):
        clf.predict_proba(X[:2, :-1])


@pytest.mark.parametrize("names", [("rock", "sand", "mixed"), ("soil", "bedrock", "sand")])
def test_the_wheels_tell_the_mars_bundles_classes_apart(names):
    """The ``mars`` and ``navcam`` bundles' classes have wheel responses too (the near-to-far learner runs with
    them): held out, the wheels tell each class from the others."""
    both = evaluate_proprio(names, train_s=600, test_s=300, seed=0)["vibration at 0.1 m/s + sinkage"]
    assert both["balanced"] > 0.85 and min(both["recall"]) > 0.6
