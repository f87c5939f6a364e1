"""Wavelet texture features (§2.4.1, App. B): the per-pixel HDV roughness vector from a 3-level Haar transform.

Definition (fixed, so trained models stay compatible):

1. The input is an intensity image in [0, 1] (:func:`pipeline.features.color.intensity`).
2. Haar transform [2]_ with App. B's [1]_ *averaging* normalisation: low-pass (a + b)/2, high-pass (a - b)/2, so
   [10 5 4 3 8 0 7 3] -> [7.5 3.5 4 5 2.5 0.5 4 2] (App. B worked example). PyWavelets' [3]_ 'haar' is orthonormal,
   (a +- b)/sqrt(2), so one 1-D step is pywt x 2^(-1/2). A 2-D level applies the step along rows *and*
   columns (§2.4.1, Fig. 2.6), so level-l 2-D coefficients are ``pywt.wavedec2`` coefficients x 2^(-l):
   LL_l is the mean of its 2^l x 2^l block and every detail lies in [-1/2, 1/2].
3. At level l = 1, 2, 3 the amplitudes |H|, |D|, |V| (pywt's cH, cD, cV) are box-averaged over 11, 9, 7
   coefficients of that level's own grid (``cv2.boxFilter``, normalised, ``BORDER_REFLECT``), then
   upsampled to full resolution with bilinear interpolation (``cv2.INTER_LINEAR``: OpenCV aligns pixel
   centres, so coefficient i lands on the centre of its 2^l block, and the level-3 field shows no 8x8
   blocks that would print the coefficient grid into the patch averages; at 640x480 it was measured no
   slower than nearest-neighbour, 0.1-0.25 ms per level).
4. HDV = the mean over the levels of the (H, D, V) fields. Values lie in [0, 1/2]; 0 is smooth (§2.4.2).

The image is reflect-padded at the bottom/right to a multiple of 2^levels before ``pywt.wavedec2`` (mode
'periodization', which then never wraps real pixels into a block) and the result is cropped back.

References
----------
.. [1] Halatci, L. (2006). Vision-based terrain classification and classifier fusion for planetary exploration rovers.
   S.M. thesis, Department of Mechanical Engineering, Massachusetts Institute of Technology. §2.4, App. B.
.. [2] Mallat, S. G. (1989). A theory for multiresolution signal decomposition: the wavelet representation. IEEE
   Transactions on Pattern Analysis and Machine Intelligence, 11(7), 674-693.
.. [3] Lee, G. R., Gommers, R., Waselewski, F., Wohlfahrt, K., & O'Leary, A. (2019). PyWavelets: a Python package for
   wavelet analysis. Journal of Open Source Software, 4(36), 1237.
"""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np
import pywt

__all__ = [
    "FEATURE_NAMES",
    "LEVELS",
    "WINDOWS",
    "augment_with_distance",
    "haar_decompose_2d",
    "haar_step_1d",
    "texture_features",
]

FEATURE_NAMES: tuple[str, str, str] = ("H", "D", "V")
"""Channel order of :func:`texture_features`: horizontal, diagonal, vertical detail amplitude."""

LEVELS: int = 3
"""Haar decomposition levels of the thesis (§2.4.1)."""

WINDOWS: tuple[int, int, int] = (11, 9, 7)
"""Box-averaging windows (coefficients) for levels 1, 2, 3 (§2.4.1)."""

_WAVELET = "haar"
_MODE = "periodization"


def haar_step_1d(signal: np.ndarray) -> np.ndarray:
    """One level of App. B's averaging Haar transform of a 1-D signal.

    Parameters
    ----------
    signal : (2n,) array of real numbers
        Even length.

    Returns
    -------
    (2n,) float64 array
        [(a0 + a1)/2, (a2 + a3)/2, ..., (a0 - a1)/2, (a2 - a3)/2, ...]: the low-pass half, then the high-pass
        half (App. B: [10 5 4 3 8 0 7 3] -> [7.5 3.5 4 5 2.5 0.5 4 2]). Built on ``pywt.dwt(..., 'haar')``
        whose orthonormal coefficients are scaled by 2^(-1/2).

    Examples
    --------
    App. B's worked example:

    >>> print(haar_step_1d([10, 5, 4, 3, 8, 0, 7, 3]))
    [7.5 3.5 4.  5.  2.5 0.5 4.  2. ]
    """
    x = np.asarray(signal, dtype=np.float64)
    if x.ndim != 1 or x.size == 0 or x.size % 2:
        raise ValueError(f"signal must be 1-D with an even, non-zero length, got shape {x.shape}")
    if not np.isfinite(x).all():
        raise ValueError("signal contains NaN or inf")
    low, high = pywt.dwt(x, _WAVELET, mode=_MODE)
    return np.concatenate([low, high]) * 2.0**-0.5


def haar_decompose_2d(
    image: np.ndarray, *, levels: int = LEVELS
) -> tuple[np.ndarray, list[tuple[np.ndarray, np.ndarray, np.ndarray]]]:
    """Multi-level 2-D Haar transform with App. B's averaging normalisation (§2.4.1, Fig. 2.6).

    Parameters
    ----------
    image : (H, W) float array
        H and W must be multiples of 2^levels (see :func:`texture_features` for padding).
    levels : int
        Number of decomposition levels (>= 1).

    Returns
    -------
    ll : (H / 2^L, W / 2^L) array
        The coarsest approximation: the mean of each 2^L x 2^L block.
    details : list of (H_l, D_l, V_l), l = 1 .. L (finest first)
        Detail coefficients of level l on its (H / 2^l, W / 2^l) grid, pywt's (cH, cD, cV) x 2^(-l); for a
        2x2 block [[a, b], [c, d]]: H = ((a + b) - (c + d))/4, V = ((a + c) - (b + d))/4,
        D = ((a + d) - (b + c))/4. Same float dtype as ``image`` (float32 stays float32).

    Examples
    --------
    One 2x2 block [[1, 1], [0, 0]] (a horizontal edge): LL = 2/4, H = ((1 + 1) - (0 + 0))/4, D = V = 0:

    >>> import numpy as np
    >>> ll, [(h, d, v)] = haar_decompose_2d(np.array([[1.0, 1.0], [0.0, 0.0]]), levels=1)
    >>> print(ll, h, d, v)
    [[0.5]] [[0.5]] [[0.]] [[0.]]
    """
    img = _check_levels_image(image, levels)
    coeffs = haar_wavedec2(img, levels)
    ll = coeffs[0] * img.dtype.type(2.0**-levels)
    details = []
    for level in range(1, levels + 1):
        c_h, c_v, c_d = coeffs[-level]
        s = img.dtype.type(2.0**-level)
        details.append((c_h * s, c_d * s, c_v * s))
    return ll, details


def haar_wavedec2(image: np.ndarray, levels: int) -> list:
    """``pywt.wavedec2(image, "haar", mode="periodization", level=levels)`` by strided slicing (5x faster).

    Each level splits every 2x2 block [[a, b], [c, d]] into A = (a+b+c+d)/2, H = ((a+b) - (c+d))/2,
    V = ((a+c) - (b+d))/2 and D = ((a+d) - (b+c))/2, pywt's orthonormal Haar with its signs (a test checks
    agreement to float32 rounding).

    Parameters
    ----------
    image : (H, W) float array, H and W multiples of 2^levels
    levels : int

    Returns
    -------
    list
        ``[cA_L, (cH_L, cV_L, cD_L), ..., (cH_1, cV_1, cD_1)]`` as pywt orders it, in the image's dtype.
    """
    if image.shape[0] % 2**levels or image.shape[1] % 2**levels:
        raise ValueError(f"image sides must be multiples of 2^{levels}, got {image.shape}")
    half = image.dtype.type(0.5)
    x, details = image, []
    for _ in range(levels):
        a, b, c, d = x[0::2, 0::2], x[0::2, 1::2], x[1::2, 0::2], x[1::2, 1::2]
        top, top_diff, bottom, bottom_diff = a + b, a - b, c + d, c - d
        details.append(((top - bottom) * half, (top_diff + bottom_diff) * half, (top_diff - bottom_diff) * half))
        top += bottom
        top *= half
        x = top
    return [x, *reversed(details)]


def _check_levels_image(image: np.ndarray, levels: int) -> np.ndarray:
    """Validate ``levels`` and a 2-D float ``image`` whose sides are multiples of 2^levels."""
    _check_levels(levels)
    img = np.asarray(image)
    if img.ndim != 2 or not np.issubdtype(img.dtype, np.floating):
        raise ValueError(f"image must be a 2-D float array, got shape {img.shape} dtype {img.dtype}")
    step = 2**levels
    if img.shape[0] == 0 or img.shape[0] % step or img.shape[1] == 0 or img.shape[1] % step:
        raise ValueError(f"image sides must be non-zero multiples of 2^levels = {step}, got {img.shape}")
    return img


def _check_levels(levels: int) -> None:
    if not isinstance(levels, int | np.integer) or isinstance(levels, bool) or levels < 1:
        raise ValueError(f"levels must be an integer >= 1, got {levels!r}")


def _check_windows(windows: Sequence[int], levels: int) -> tuple[int, ...]:
    wins = tuple(windows)
    if len(wins) != levels:
        raise ValueError(f"windows must give one window per level ({levels}), got {wins!r}")
    for w in wins:
        if not isinstance(w, int | np.integer) or isinstance(w, bool) or w < 1 or w % 2 == 0:
            raise ValueError(f"windows must be odd positive integers, got {wins!r}")
    return tuple(int(w) for w in wins)


def _check_intensity(intensity_image: np.ndarray) -> np.ndarray:
    img = np.asarray(intensity_image)
    if img.ndim == 3 and img.shape[2] == 1:
        img = img[:, :, 0]
    if img.ndim != 2 or img.shape[0] == 0 or img.shape[1] == 0:
        raise ValueError(f"intensity_image must be (H, W) with H, W >= 1, got shape {img.shape}")
    if not np.issubdtype(img.dtype, np.floating):
        raise ValueError(
            f"intensity_image must be float in [0, 1], got dtype {img.dtype} (use pipeline.features.color.intensity)"
        )
    lo, hi = img.min(), img.max()
    if not (lo >= 0.0 and hi <= 1.0):  # also false for NaN and inf
        raise ValueError(f"intensity_image must be finite and in [0, 1], got range [{lo}, {hi}]")
    return np.ascontiguousarray(img, dtype=np.float32)


def _pad_to_multiple(img: np.ndarray, step: int) -> np.ndarray:
    """Reflect-pad (``BORDER_REFLECT``: edge pixel repeated) bottom/right to sides that are multiples of step."""
    pad_y = -img.shape[0] % step
    pad_x = -img.shape[1] % step
    if pad_y == 0 and pad_x == 0:
        return img
    return cv2.copyMakeBorder(img, 0, pad_y, 0, pad_x, cv2.BORDER_REFLECT)


def _level_amplitudes(c_h: np.ndarray, c_d: np.ndarray, c_v: np.ndarray, scale: float, window: int) -> np.ndarray:
    """scale x box-mean of (|H|, |D|, |V|) over window x window coefficients; (h, w, 3) float32."""
    stack = np.empty((*c_h.shape, 3), dtype=np.float32)
    for ch, coeff in enumerate((c_h, c_d, c_v)):
        np.abs(coeff, out=stack[:, :, ch])
    stack *= np.float32(scale)
    return cv2.boxFilter(stack, -1, (window, window), normalize=True, borderType=cv2.BORDER_REFLECT).reshape(
        stack.shape
    )


def texture_features(
    intensity_image: np.ndarray, *, levels: int = LEVELS, windows: Sequence[int] = WINDOWS
) -> np.ndarray:
    """Per-pixel HDV texture feature (§2.4.1): mean over Haar levels of box-averaged detail amplitudes.

    HDV(p) = (1/L) sum_l up_l( box_{w_l}( |(cH_l, cD_l, cV_l)| x 2^(-l) ) )(p), with pywt's level-l
    coefficients cH/cD/cV, the averaging normalisation 2^(-l) of App. B, box means over w_l = 11, 9, 7
    coefficients and bilinear upsampling ``up_l`` to full resolution (see the module docstring).

    Parameters
    ----------
    intensity_image : (H, W) or (H, W, 1) float array in [0, 1]
        Any size >= 1 x 1 (reflect-padded internally to a multiple of 2^levels).
    levels : int
        Haar levels L (3 in the thesis).
    windows : sequence of int
        Odd box window per level, finest first ((11, 9, 7) in the thesis).

    Returns
    -------
    (H, W, 3) float32 array, C-contiguous
        Channels (H, D, V) in [0, 1/2]; 0 is a perfectly smooth (constant) surface.

    Notes
    -----
    About 4-5 ms at 640x480 on one core (wavedec2 ~2.5 ms, box filters + resizes ~1.5 ms). With glibc's
    default malloc tuning, the 3.7 MB buffers are often trimmed back to the OS and page-faulted in again
    every call (~2,800 faults, +5 ms); long-running services avoid this with ``MALLOC_TRIM_THRESHOLD_`` /
    ``MALLOC_MMAP_THRESHOLD_`` / ``MALLOC_TOP_PAD_`` set to a few tens of MB in their environment.
    """
    _check_levels(levels)
    wins = _check_windows(windows, levels)
    img = _check_intensity(intensity_image)
    height, width = img.shape
    padded = _pad_to_multiple(img, 2**levels)
    coeffs = haar_wavedec2(padded, levels)
    size = (padded.shape[1], padded.shape[0])  # cv2 wants (width, height)
    hdv = np.empty((*padded.shape, 3), dtype=np.float32)
    scratch = np.empty_like(hdv) if levels > 1 else None
    for level, window in enumerate(wins, start=1):
        c_h, c_v, c_d = coeffs[-level]
        field = _level_amplitudes(c_h, c_d, c_v, 2.0**-level / levels, window)
        # resize into preallocated buffers: fresh 3.7 MB arrays per level cost more in page faults than the resize
        if level == 1:
            cv2.resize(field, size, dst=hdv, interpolation=cv2.INTER_LINEAR)
        else:
            cv2.resize(field, size, dst=scratch, interpolation=cv2.INTER_LINEAR)
            cv2.add(hdv, scratch, dst=hdv)
    # amplitudes are >= 0; OpenCV's fixed-point resize can leave -1e-27 (cv2.max: ~0.08 ms, np.maximum's in-place
    # pass ~0.5 ms)
    cv2.max(hdv, (0.0, 0.0, 0.0, 0.0), dst=hdv)
    if padded.shape != img.shape:
        hdv = np.ascontiguousarray(hdv[:height, :width])
    return hdv


def augment_with_distance(hdv: np.ndarray, distance: np.ndarray) -> np.ndarray:
    """Append the rover-to-surface distance to the HDV vector (§4.2.3's distance-augmented texture).

    Parameters
    ----------
    hdv : (H, W, 3) float array
        Output of :func:`texture_features`.
    distance : (H, W) float array, metres
        Distance from the rover to the imaged point; NaN where unknown (no stereo). Must be >= 0 elsewhere.

    Returns
    -------
    (H, W, 4) float32 array
        Channels (H, D, V, distance); the distance channel keeps the NaNs (such pixels are skipped by
        :func:`pipeline.classify.pixelwise.sample_training_pixels` and get NaN outputs from the pixelwise helpers).
    """
    hdv = np.asarray(hdv)
    distance = np.asarray(distance)
    if hdv.ndim != 3 or hdv.shape[2] != 3:
        raise ValueError(f"hdv must be (H, W, 3), got shape {hdv.shape}")
    if distance.shape != hdv.shape[:2]:
        raise ValueError(f"distance must be (H, W) = {hdv.shape[:2]}, got shape {distance.shape}")
    if not np.issubdtype(distance.dtype, np.floating):
        raise ValueError(f"distance must be a float array (NaN = unknown), got dtype {distance.dtype}")
    known = distance[~np.isnan(distance)]
    if known.size and not (known.min() >= 0.0 and known.max() < np.inf):
        raise ValueError("distance must be finite and >= 0 where known (NaN marks unknown)")
    out = np.empty((*hdv.shape[:2], 4), dtype=np.float32)
    out[:, :, :3] = hdv
    out[:, :, 3] = distance
    return out
