"""The proprioceptive terrain classifier after Brooks and Iagnemma (2005): vibration spectra (+ sinkage) -> class.

A wheel leg's vertical vibration is cut into windows (1 s, half overlapping); each window's power spectral density
(Welch [3]_, 0.5 s segments: 26 bins over 0-50 Hz at 100 Hz) is log-scaled, and the window's mean sinkage (Brooks
2004 [2]_) is appended. Brooks and Iagnemma [1]_ reduced the log spectra by PCA and classified them with linear
discriminant analysis; here the same chain from scikit-learn [4]_ (standardise, PCA, LDA), whose posteriors give the
confidence that a label from the wheels carries into the online learner.

References
----------
.. [1] Brooks, C. A., & Iagnemma, K. (2005). Vibration-based terrain classification for planetary exploration rovers.
   IEEE Transactions on Robotics, 21(6), 1185-1191.
.. [2] Brooks, C. A. (2004). Terrain identification methods for planetary exploration rovers. S.M. thesis, Massachusetts
   Institute of Technology.
.. [3] Welch, P. D. (1967). The use of fast Fourier transform for the estimation of power spectra: a method based on
   time averaging over short, modified periodograms. IEEE Transactions on Audio and Electroacoustics, 15(2), 70-73.
.. [4] Pedregosa, F., et al. (2011). Scikit-learn: machine learning in Python. Journal of Machine Learning Research, 12,
   2825-2830.
"""

from __future__ import annotations

import numpy as np
from scipy import special
from sklearn.decomposition import PCA
from sklearn.discriminant_analysis import LinearDiscriminantAnalysis
from sklearn.pipeline import Pipeline, make_pipeline
from sklearn.preprocessing import StandardScaler

from pipeline.proprio.welch import welch_psd
from pipeline.proprio.wheel_signals import IMU_RATE_HZ

__all__ = [
    "WINDOW_S",
    "VibrationClassifier",
    "cut_window_features",
    "window_features",
    "window_labels",
    "window_starts",
]

WINDOW_S = 1.0  # seconds a window spans (Brooks and Iagnemma used 1 s)
_SEGMENT_S = 0.5  # Welch segment
_FLOOR = 1e-10  # (m/s²)²/Hz: below any sensor's noise floor, keeps the log finite
_V_REF = 0.1  # m/s, the speed spectra are normalised to


def window_starts(n_samples: int, *, rate_hz: float = IMU_RATE_HZ, window_s: float = WINDOW_S) -> np.ndarray:
    """First sample of every whole window, half overlapping. (W,) int64.

    Examples
    --------
    3.5 s at 100 Hz: 1 s windows every 0.5 s, the last whole one starting at 2.5 s:

    >>> print(window_starts(350))
    [  0  50 100 150 200 250]
    """
    size = int(round(window_s * rate_hz))
    if n_samples < size:
        return np.zeros(0, np.int64)
    return np.arange(0, n_samples - size + 1, size // 2, dtype=np.int64)


def window_features(
    vibration: np.ndarray,
    sinkage: np.ndarray | None = None,
    *,
    speed: np.ndarray | None = None,
    rate_hz: float = IMU_RATE_HZ,
    window_s: float = WINDOW_S,
) -> np.ndarray:
    """Per window the log10 PSD of the vibration (Welch) and, with ``sinkage``, its mean (mm).

    With ``speed`` (the wheel odometry) each window's spectrum is brought to the reference speed v_ref = 0.1 m/s:
    the ground's roughness is spatial, so at speed v a wavelength shows at v / v_ref times its reference frequency
    and with ~(v / v_ref)^1.6 times its power; PSD_ref(f) = PSD(f v / v_ref) / (v / v_ref)^1.6 (log-interpolated,
    held at the Nyquist bin beyond it). Without it, spectra of one terrain at different speeds differ.

    Parameters
    ----------
    vibration : (T,) float, m/s²
    sinkage : (T,) float, m, optional
    speed : (T,) float, m/s, optional
    rate_hz, window_s : float

    Returns
    -------
    (W, F) float64
        F = segment bins (26 at 100 Hz) + 1 with sinkage; W = ``len(window_starts(T))``.
    """
    vibration = np.asarray(vibration, dtype=np.float64)
    if vibration.ndim != 1 or not np.isfinite(vibration).all():
        raise ValueError(f"vibration must be a finite (T,) array, got shape {vibration.shape}")
    for name, other in (("sinkage", sinkage), ("speed", speed)):
        if other is not None and np.shape(other) != vibration.shape:
            raise ValueError(f"{name} must be (T,) = {vibration.shape}, got {np.shape(other)}")
    starts = window_starts(len(vibration), rate_hz=rate_hz, window_s=window_s)
    index = starts[:, None] + np.arange(int(round(window_s * rate_hz)))  # (W, size)

    def window_means(a: np.ndarray | None) -> np.ndarray | None:
        return None if a is None else np.asarray(a, dtype=np.float64)[index].mean(axis=1)

    return cut_window_features(vibration[index], window_means(sinkage), speed=window_means(speed), rate_hz=rate_hz)


def cut_window_features(
    windows: np.ndarray,
    sinkage: np.ndarray | None = None,
    *,
    speed: np.ndarray | None = None,
    rate_hz: float = IMU_RATE_HZ,
) -> np.ndarray:
    """:func:`window_features` of windows already cut (a stream's, :mod:`pipeline.proprio.windows`).

    Parameters
    ----------
    windows : (W, size) float, m/s²
    sinkage, speed : (W,) float, m and m/s, optional
        Each window's mean.
    rate_hz : float

    Returns
    -------
    (W, F) float64
    """
    windows = np.asarray(windows, dtype=np.float64)
    if windows.ndim != 2 or not np.isfinite(windows).all():
        raise ValueError(f"windows must be a finite (W, size) array, got shape {windows.shape}")
    freqs, psd = welch_psd(windows, rate_hz, int(round(_SEGMENT_S * rate_hz)))  # scipy.signal.welch's, faster
    features = np.log10(psd + _FLOOR)
    if speed is not None:
        features = _at_reference_speed(freqs, features, np.asarray(speed, dtype=np.float64))
    if sinkage is None:
        return features
    return np.column_stack([features, 1000.0 * np.asarray(sinkage, dtype=np.float64)])


def _at_reference_speed(freqs: np.ndarray, log_psd: np.ndarray, speed: np.ndarray) -> np.ndarray:
    """(W, F) log10 spectra of windows driven at ``speed`` (W,) as at 0.1 m/s (:func:`window_features`)."""
    ratio = np.maximum(speed, 1e-3) / _V_REF
    out = np.empty_like(log_psd)
    for w, (row, r) in enumerate(zip(log_psd, ratio, strict=True)):
        out[w] = np.interp(freqs * r, freqs, row) - 1.6 * np.log10(r)
    return out


def window_labels(
    classes: np.ndarray, *, rate_hz: float = IMU_RATE_HZ, window_s: float = WINDOW_S, min_share: float = 0.8
) -> np.ndarray:
    """The class of each window: the majority class of its samples when it holds at least ``min_share`` of them,
    else -1 (a window across a class boundary). (W,) int64."""
    classes = np.asarray(classes)
    starts = window_starts(len(classes), rate_hz=rate_hz, window_s=window_s)
    size = int(round(window_s * rate_hz))
    windows = classes[starts[:, None] + np.arange(size)]
    counts = np.stack([(windows == k).sum(axis=1) for k in range(int(classes.max()) + 1)], axis=1)
    label = counts.argmax(axis=1)
    return np.where(counts.max(axis=1) >= min_share * size, label, -1).astype(np.int64)


class VibrationClassifier:
    """Standardise -> PCA -> LDA on window features (Brooks and Iagnemma 2005).

    Parameters
    ----------
    n_components : int
        PCA dimensions kept (at most the feature count).
    """

    def __init__(self, n_components: int = 10) -> None:
        self.n_components = n_components

    def fit(self, features: np.ndarray, labels: np.ndarray) -> VibrationClassifier:
        """Fit on (W, F) window features and (W,) class ids (windows labelled -1 are left out)."""
        features, labels = np.asarray(features, dtype=np.float64), np.asarray(labels)
        keep = labels >= 0
        if len(np.unique(labels[keep])) < 2:
            raise ValueError("labels: at least 2 classes of labelled windows are needed")
        pca = PCA(n_components=min(self.n_components, features.shape[1], int(keep.sum()) - 1), random_state=0)
        self.model_: Pipeline = make_pipeline(StandardScaler(), pca, LinearDiscriminantAnalysis())
        self.model_.fit(features[keep], labels[keep])
        self.classes_ = self.model_.classes_
        return self

    def predict_proba(self, features: np.ndarray) -> np.ndarray:
        """Posteriors (W, n_classes), columns in ``classes_`` order: scikit-learn's pipeline's, bit for bit.

        Finite (W, F) features take :func:`_pipeline_posteriors`, the pipeline's own arithmetic without its input
        checks (the learner asks for a frame's few windows every frame: the checks cost ten times the sums); any
        other input goes to scikit-learn, which raises its own error.
        """
        X = np.asarray(features, dtype=np.float64)
        if X.ndim != 2 or X.shape[1] != self.model_.n_features_in_ or not np.isfinite(X).all():
            return self.model_.predict_proba(X)
        return _pipeline_posteriors(self.model_, X)

    def predict(self, features: np.ndarray) -> np.ndarray:
        """Class ids (W,)."""
        return self.classes_[np.argmax(self.predict_proba(features), axis=1)]


def _pipeline_posteriors(model: Pipeline, X: np.ndarray) -> np.ndarray:
    """``model.predict_proba(X)`` of a fitted standardise -> PCA -> LDA pipeline, the same operations in the same
    order as scikit-learn's (``StandardScaler.transform``, ``PCA.transform`` without whitening,
    ``LinearClassifierMixin.decision_function``, then LDA's softmax, or its logistic for two classes), unchecked.

    Parameters
    ----------
    model : Pipeline
        A fitted :class:`VibrationClassifier` ``model_``.
    X : (W, F) float64, finite

    Returns
    -------
    (W, n_classes) float64
        Bit for bit what ``model.predict_proba(X)`` returns (a test holds them equal).
    """
    scaler, pca, lda = (step for _, step in model.steps)
    Z = X - scaler.mean_
    Z /= scaler.scale_
    P = Z @ pca.components_.T
    P -= pca.mean_.reshape(1, -1) @ pca.components_.T  # the centring after the projection, as scikit-learn does
    scores = P @ lda.coef_.T + lda.intercept_
    if len(lda.classes_) == 2:  # one decision value: the second class's logistic
        p = special.expit(scores.reshape(-1))
        return np.stack([1 - p, p], axis=1)
    scores -= scores.max(axis=1).reshape(-1, 1)
    np.exp(scores, out=scores)
    scores /= scores.sum(axis=1).reshape(-1, 1)
    return scores
