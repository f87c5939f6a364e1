"""Synthetic wheel signals: each class's spectrum, the speed dependence, sinkage levels, validation."""

import numpy as np
import pytest
from scipy import signal

from pipeline.classes import BEACH
from pipeline.proprio.wheel_signals import BEACH_RESPONSES, IMU_RATE_HZ, wheel_sinkage, wheel_vibration

ROCK, SAND, GRASS = 0, 1, 2


def _one_class(k: int, speed: float, seconds: float = 120.0, seed: int = 0) -> np.ndarray:
    n = int(seconds * IMU_RATE_HZ)
    return wheel_vibration(np.full(n, k), np.full(n, speed), names=BEACH.names, rng=np.random.default_rng(seed))


def _centroid(x: np.ndarray) -> float:
    f, p = signal.welch(x, fs=IMU_RATE_HZ, nperseg=256)
    return float((f * p).sum() / p.sum())


def test_rock_rings_highest_and_hardest_sand_lowest_and_softest():
    rock, sand, grass = (_one_class(k, 0.1) for k in (ROCK, SAND, GRASS))
    assert np.std(rock) > np.std(grass) > np.std(sand)
    assert _centroid(rock) > _centroid(grass) > _centroid(sand)


def test_faster_driving_shakes_harder_and_slides_the_spectrum_up():
    """The roughness is spatial: at 3x the speed its frequencies are 3x higher (through the same leg filter) and
    the amplitude grows (v^0.8 before the filter)."""
    slow, fast = _one_class(SAND, 0.05), _one_class(SAND, 0.15)
    assert np.std(fast) > 1.8 * np.std(slow)
    assert _centroid(fast) > 1.5 * _centroid(slow)


def test_sinkage_levels_follow_the_classes_and_stay_non_negative():
    n = 60_000
    for k, name in enumerate(BEACH.names):
        s = wheel_sinkage(np.full(n, k), names=BEACH.names, rng=np.random.default_rng(k))
        mean, sd = BEACH_RESPONSES[name].sinkage
        assert (s >= 0).all()
        assert abs(s.mean() - mean) < 0.25 * mean + 0.001
        assert 0.5 * sd < s.std() < 1.5 * sd + 0.001


def test_same_seed_same_signal_and_bad_inputs_are_refused():
    classes, speed = np.array([0, 1, 2, 1] * 250), np.full(1000, 0.1)
    a = wheel_vibration(classes, speed, names=BEACH.names, rng=np.random.default_rng(3))
    b = wheel_vibration(classes, speed, names=BEACH.names, rng=np.random.default_rng(3))
    np.testing.assert_array_equal(a, b)
    with pytest.raises(ValueError, match="no wheel response"):
        wheel_vibration(classes, speed, names=("rock", "sand", "ice"), rng=np.random.default_rng(0))
    with pytest.raises(ValueError, match="ids must be 0..2"):
        wheel_sinkage(np.array([0, 3]), names=BEACH.names, rng=np.random.default_rng(0))
    with pytest.raises(ValueError, match="speed"):
        wheel_vibration(classes, speed[:10], names=BEACH.names, rng=np.random.default_rng(0))
