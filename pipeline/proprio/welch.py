"""Welch's power spectral density of many short windows at once, in NumPy.

``scipy.signal.welch`` gives the same numbers, but for the learner's windows (100 samples, three 50-sample
segments) its set-up is most of its time: ~210 us a call against ~45 us here (1-12 windows). The learner cuts a few
windows a frame for every wheel (:mod:`pipeline.proprio.windows`), so this is on its frame path. Only SciPy's
defaults the classifier uses are implemented (a periodic Hann window, half-overlapping segments, each segment's mean
removed, one-sided density, mean over segments); ``tests/pipeline/proprio/test_welch.py`` holds it equal to SciPy.

References
----------
.. [1] Welch, P. D. (1967). The use of fast Fourier transform for the estimation of power spectra: a method based on
   time averaging over short, modified periodograms. IEEE Transactions on Audio and Electroacoustics, 15(2), 70-73.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

__all__ = ["welch_psd"]


@lru_cache(maxsize=8)
def _hann(nperseg: int) -> np.ndarray:
    """The periodic Hann window of ``nperseg`` samples (SciPy's ``get_window("hann", n)``), read-only."""
    window = 0.5 - 0.5 * np.cos(2.0 * np.pi * np.arange(nperseg) / nperseg)
    window.flags.writeable = False
    return window


def welch_psd(windows: np.ndarray, fs: float, nperseg: int) -> tuple[np.ndarray, np.ndarray]:
    """One-sided PSD of each row by Welch's method: ``scipy.signal.welch(windows, fs, nperseg=nperseg, axis=-1)``.

    Each row is cut into segments of ``nperseg`` samples every ``nperseg // 2``; a segment's mean is removed, it is
    multiplied by the Hann window w and transformed; the density is |X(f)|² / (fs Σ w²), doubled at every frequency
    but 0 and (``nperseg`` even) the Nyquist one, and averaged over the segments.

    Parameters
    ----------
    windows : (W, N) float
        N >= ``nperseg``.
    fs : float
        Sampling rate, Hz.
    nperseg : int
        Samples a segment, >= 2.

    Returns
    -------
    freqs : (nperseg // 2 + 1,) float64
        Hz.
    psd : (W, nperseg // 2 + 1) float64
        Units² / Hz.

    Raises
    ------
    ValueError
        If the rows are shorter than a segment, or ``windows`` is not 2-D.
    """
    windows = np.asarray(windows, dtype=np.float64)
    if windows.ndim != 2 or windows.shape[1] < nperseg or nperseg < 2:
        raise ValueError(f"windows must be (W, N) with N >= nperseg = {nperseg}, got shape {windows.shape}")
    step = nperseg - nperseg // 2
    segments = sliding_window_view(windows, nperseg, axis=1)[:, ::step]  # (W, S, nperseg), a view
    window = _hann(nperseg)
    detrended = segments - segments.mean(axis=2, keepdims=True)
    spectrum = np.fft.rfft(detrended * window, axis=2)
    power = spectrum.real**2 + spectrum.imag**2
    psd = power.mean(axis=1) / (fs * float(window @ window))
    last = None if nperseg % 2 else -1  # the Nyquist bin of an even segment is not doubled
    psd[:, 1:last] *= 2.0
    return np.fft.rfftfreq(nperseg, 1.0 / fs), psd
