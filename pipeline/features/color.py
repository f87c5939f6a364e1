"""Per-pixel color features (§2.3, §4.2.2): RGB, one band or N spectral bands scaled to [0, 1] in float32.

The thesis's color feature is the [R G B] vector of every pixel (§2.3 [1]_); for MER imagery the three channels are
left-eye filters near red, green and blue (§4.2.2), and single filters were tried alone (Table 4-1). Here any
band count is accepted: an RGB image, one band, or a stack of N filters. The intensity of an RGB image (the
input of the texture features) is its BT.601 luma [2]_, Y = 0.299 R + 0.587 G + 0.114 B.

References
----------
.. [1] Halatci, L. (2006). Vision-based terrain classification and classifier fusion for planetary exploration rovers.
   S.M. thesis, Department of Mechanical Engineering, Massachusetts Institute of Technology. §2.3, §4.2.2, Table 4-1.
.. [2] ITU-R Recommendation BT.601-7 (2011). Studio encoding parameters of digital television for standard 4:3 and
   wide-screen 16:9 aspect ratios.
"""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np

__all__ = ["color_features", "intensity", "is_gray", "luminance"]


def _as_hwc(image: np.ndarray) -> np.ndarray:
    """View ``image`` as (H, W, C); raises ``ValueError`` naming ``image`` for other shapes."""
    image = np.asarray(image)
    if image.ndim == 2:
        image = image[:, :, None]
    if image.ndim != 3 or image.shape[0] == 0 or image.shape[1] == 0 or image.shape[2] == 0:
        raise ValueError(f"image must be (H, W), (H, W, 1) or (H, W, N) with H, W, N >= 1, got {image.shape}")
    return image


def _select_bands(image: np.ndarray, bands: Sequence[int] | None) -> np.ndarray:
    """The channels ``bands`` of an (H, W, C) image, in that order (all when None)."""
    if bands is None:
        return image
    idx = np.asarray(bands)
    if idx.ndim != 1 or idx.size == 0 or not np.issubdtype(idx.dtype, np.integer):
        raise ValueError(f"bands must be a non-empty sequence of channel indices, got {bands!r}")
    n = image.shape[2]
    if idx.min() < -n or idx.max() >= n:
        raise ValueError(f"bands {list(bands)} out of range for an image with {n} channels")
    return image[:, :, idx]


def _scale_to_unit(image: np.ndarray, max_value: float | None) -> np.ndarray:
    """``image`` as float32 in [0, 1]: integers divided by ``max_value``, floats checked and passed through."""
    if image.dtype == np.bool_:
        raise ValueError("image must be an integer or float array, got bool")
    if np.issubdtype(image.dtype, np.integer):
        top = float(np.iinfo(image.dtype).max) if max_value is None else float(max_value)
        if not np.isfinite(top) or top <= 0:
            raise ValueError(f"max_value must be a positive finite number, got {max_value!r}")
        full_range = np.issubdtype(image.dtype, np.unsignedinteger) and top >= np.iinfo(image.dtype).max
        if not full_range:  # an 8-bit camera image at full scale cannot be out of range: no two passes to check it
            lo, hi = int(image.min()), int(image.max())
            if lo < 0:
                raise ValueError(f"image holds negative values (min {lo}); integer images must be >= 0")
            if hi > top:
                raise ValueError(f"image holds values up to {hi}, above max_value={top:g} (12-bit MER data: 4095)")
        return np.multiply(image, np.float32(1.0 / top), dtype=np.float32)  # one pass: cast and scale
    if not np.issubdtype(image.dtype, np.floating):
        raise ValueError(f"image must be an integer or float array, got dtype {image.dtype}")
    if max_value is not None:
        raise ValueError("max_value applies to integer images only; float images must already be in [0, 1]")
    lo, hi = image.min(), image.max()
    if not (lo >= 0.0 and hi <= 1.0):  # also false for NaN and inf
        raise ValueError(f"float image must be finite and in [0, 1], got range [{lo}, {hi}]")
    return np.ascontiguousarray(image, dtype=np.float32)


def color_features(
    image: np.ndarray, *, bands: Sequence[int] | None = None, max_value: float | None = None
) -> np.ndarray:
    """Per-pixel color feature vectors (§2.3): every band of every pixel scaled to [0, 1].

    Parameters
    ----------
    image : (H, W), (H, W, 1), (H, W, 3) or (H, W, N) array
        RGB (channel order R, G, B), one band, or N spectral bands. ``uint8`` is divided by 255, other
        unsigned/signed integers by ``max_value`` (default: the dtype's maximum, e.g. 65535 for ``uint16``;
        pass 4095 for MER 12-bit data); floats must already be finite and in [0, 1] and are passed through.
    bands : sequence of int, optional
        Channels to keep, in this order (e.g. ``(0, 1, 2)`` of a filter stack); all by default.
    max_value : float, optional
        Full-scale value of integer images.

    Returns
    -------
    (H, W, C) float32 array in [0, 1]
        C = ``len(bands)`` or the input channel count. A new array, or the input itself when it is already
        float32 in [0, 1] and no bands are selected.

    Raises
    ------
    ValueError
        On a bad shape or dtype, out-of-range ``bands``, negative or above-``max_value`` integers, or float
        values outside [0, 1] (including NaN).
    """
    hwc = _select_bands(_as_hwc(image), bands)
    return _scale_to_unit(hwc, max_value)


def intensity(image: np.ndarray, *, band: int | None = None, max_value: float | None = None) -> np.ndarray:
    """Grayscale intensity in [0, 1], the input of the texture features (§2.4, §4.2.3).

    Parameters
    ----------
    image : (H, W), (H, W, 1), (H, W, 3) or (H, W, N) array
        As for :func:`color_features`.
    band : int, optional
        Use this channel as the intensity (the thesis used the 753 nm left-eye filter L2 for MER, §4.2.3).
        Required for N-band images with N not in (1, 3).
    max_value : float, optional
        Full-scale value of integer images.

    Returns
    -------
    (H, W) float32 array in [0, 1]
        The band itself, or for RGB the luminance Y = 0.299 R + 0.587 G + 0.114 B (``cv2.COLOR_RGB2GRAY``),
        computed in float32 so 8-bit input is not re-quantised.

    Examples
    --------
    Pure red, green, blue and white (8-bit) give the three luma weights and 1:

    >>> import numpy as np
    >>> rgb = np.array([[[255, 0, 0], [0, 255, 0], [0, 0, 255], [255, 255, 255]]], dtype=np.uint8)
    >>> print(np.round(intensity(rgb), 3))
    [[0.299 0.587 0.114 1.   ]]
    """
    hwc = _as_hwc(image)
    if band is not None:
        return _scale_to_unit(_select_bands(hwc, [band]), max_value)[:, :, 0]
    if hwc.shape[2] == 1:
        return _scale_to_unit(hwc, max_value)[:, :, 0]
    if hwc.shape[2] != 3:
        raise ValueError(f"image has {hwc.shape[2]} bands: pass band= to choose the intensity band")
    return luminance(_scale_to_unit(hwc, max_value))


def luminance(rgb: np.ndarray) -> np.ndarray:
    """The luminance of an RGB image already in [0, 1] (:func:`color_features` of it), unchecked: what
    :func:`intensity` gives for the image it was scaled from, without scaling it again (one pass fewer a frame in
    the features stage, which has the colour features already).

    Parameters
    ----------
    rgb : (H, W, 3) float32 in [0, 1]

    Returns
    -------
    (H, W) float32 in [0, 1]
        Y = 0.299 R + 0.587 G + 0.114 B (``cv2.COLOR_RGB2GRAY``).
    """
    gray = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
    # rounding can lift a saturated pixel a few ulp above 1
    return np.clip(gray, 0.0, 1.0, out=gray)


def is_gray(image: np.ndarray, *, step: int = 8) -> bool:
    """Whether an RGB image is gray: R = G = B on every ``step``-th pixel of every ``step``-th row (a gray camera's
    frames reach the pipeline as three equal bands).

    Parameters
    ----------
    image : (H, W, 3) or (H, W) array
        A 2-D image is gray.
    step : int
        Sampling stride [px] (8: 1/64 of the pixels, enough for a camera image).
    """
    if image.ndim == 2:
        return True
    sample = image[::step, ::step]
    return bool(np.array_equal(sample[..., 0], sample[..., 1]) and np.array_equal(sample[..., 1], sample[..., 2]))
