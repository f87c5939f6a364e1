"""The NumPy Welch PSD against SciPy's ``signal.welch`` (its defaults), the oracle it replaces."""

import numpy as np
import pytest
from scipy import signal

from pipeline.proprio.welch import welch_psd


@pytest.mark.parametrize(
    ("rows", "size", "nperseg", "fs"),
    [
        (7, 100, 50, 100.0),  # the learner's windows: 1 s at 100 Hz, 0.5 s segments (3 of them)
        (3, 250, 64, 200.0),  # segments that do not tile the row
        (4, 101, 33, 50.0),  # odd segment: no Nyquist bin
        (2, 50, 50, 100.0),  # one segment
    ],
)
def test_equals_scipy_welch(rows, size, nperseg, fs):
    rng = np.random.default_rng(rows * size + nperseg)
    x = rng.standard_normal((rows, size)) * 3.0 + rng.uniform(-5, 5, (rows, 1))  # offsets: the detrend matters
    x[:, : size // 3] += np.sin(2 * np.pi * 7.0 * np.arange(size // 3) / fs)  # a tone in part of each row
    freqs, psd = welch_psd(x, fs, nperseg)
    ref_freqs, ref_psd = signal.welch(x, fs=fs, nperseg=nperseg, axis=-1)
    np.testing.assert_array_equal(freqs, ref_freqs)
    assert psd.shape == ref_psd.shape == (rows, nperseg // 2 + 1)
    np.testing.assert_allclose(psd, ref_psd, rtol=1e-12, atol=1e-15)


def test_no_window_gives_no_row_of_the_same_bins():
    """SciPy answers an empty input with empty arrays of the input's shape; the features of no window keep the
    bins' width, as every other count of windows."""
    freqs, psd = welch_psd(np.zeros((0, 100)), 100.0, 50)
    np.testing.assert_array_equal(freqs, np.arange(26) * 2.0)
    assert psd.shape == (0, 26)


def test_a_tone_peaks_at_its_bin_with_its_power():
    """Parseval: the one-sided density of a sine of amplitude A sums (times the bin width) to about A²/2."""
    fs, n = 100.0, 1000
    x = 2.0 * np.sin(2 * np.pi * 10.0 * np.arange(n) / fs)[None]
    freqs, psd = welch_psd(x, fs, 100)
    assert freqs[psd[0].argmax()] == 10.0
    assert psd[0].sum() * (freqs[1] - freqs[0]) == pytest.approx(2.0, rel=0.01)


def test_rows_shorter_than_a_segment_are_refused():
    with pytest.raises(ValueError, match="nperseg = 50"):
        welch_psd(np.zeros((2, 49)), 100.0, 50)
    with pytest.raises(ValueError, match="shape"):
        welch_psd(np.zeros(100), 100.0, 50)
