"""Stereo to points (§2.5, App. C): OpenCV SGBM / BM disparity, reprojection, frames, coverage, bad pixels.

Semiglobal matching [2]_ (SGBM) or block matching [3]_ (BM), as the thesis's range classifier [1]_ needs them.
Disparities are float32 pixels with NaN where the matcher found nothing (OpenCV's fixed-point
``disparity * 16`` divided out). ``reproject`` turns them into points in the rectified left camera's optical
frame (x right, y down, z forward, the unit of the rig's baseline); ``to_frame`` moves points into the rover
frame with the mast pose. App. C keeps an image only when at least 35 % of it has stereo data
(``passes_coverage``). Matchers are built once per configuration and reused.

Named modes (:data:`PRESETS`, ``StereoConfig.preset(name)``): ``"accurate"`` (3x3 SGBM with tuned penalties,
background hole filling and a 5x5 median; 3.4 % bad pixels > 1 px on Middlebury Cones [4]_, holes counted) and
``"realtime"`` (the same matcher on half-size gray images, disparity upsampled; for 640x480 at 15 frames/s).
``StereoConfig()`` keeps the historical defaults the committed regression baseline was recorded with.

References
----------
.. [1] Halatci, L. (2006). Vision-based terrain classification and classifier fusion for planetary exploration rovers.
   S.M. thesis, Department of Mechanical Engineering, Massachusetts Institute of Technology. §2.5, App. C.
.. [2] Hirschmüller, H. (2008). Stereo processing by semiglobal matching and mutual information. IEEE Transactions on
   Pattern Analysis and Machine Intelligence, 30(2), 328-341.
.. [3] Konolige, K. (1998). Small vision systems: hardware and implementation. In Robotics Research: The Eighth
   International Symposium. Springer.
.. [4] Scharstein, D., & Szeliski, R. (2003). High-accuracy stereo depth maps using structured light. IEEE Conference on
   Computer Vision and Pattern Recognition (CVPR).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from functools import lru_cache
from typing import Literal

import cv2
import numpy as np

log = logging.getLogger(__name__)

#: Rotation from a camera optical frame (x right, y down, z forward) to a REP 103 body frame
#: (x forward, y left, z up): ``X_body = OPTICAL_TO_BODY @ X_optical``.
OPTICAL_TO_BODY = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
#: Rotation from the MER rover / site frames (x forward, y right, z down) to REP 103 (x forward, y left, z up).
MER_TO_REP103 = np.diag([1.0, -1.0, -1.0])

_SGBM_MODES = {
    "sgbm": cv2.STEREO_SGBM_MODE_SGBM,
    "hh": cv2.STEREO_SGBM_MODE_HH,
    "3way": cv2.STEREO_SGBM_MODE_SGBM_3WAY,
    "hh4": cv2.STEREO_SGBM_MODE_HH4,
}


@dataclass(frozen=True)
class StereoConfig:
    """Block-matching parameters (OpenCV names), tuned on Middlebury Cones (see the services report).

    Parameters
    ----------
    algorithm : {"sgbm", "bm"}
        ``cv2.StereoSGBM`` (semi-global) or ``cv2.StereoBM`` (local block matching, faster, sparser).
    num_disparities : int
        Disparity search range in pixels, a positive multiple of 16.
    min_disparity : int
        Smallest disparity searched.
    block_size : int
        Odd matching window side (SGBM >= 1, BM >= 5).
    mode : {"3way", "sgbm", "hh", "hh4"}
        SGBM path mode; 3-way is the fastest here (measured: 2.6x over the 5-path default).
    p1, p2 : int or None
        SGBM smoothness penalties; None gives 8 * channels * block_size**2 and 64 * channels * block_size**2.
    uniqueness_ratio : int
        Percent margin by which the best cost must beat the second best.
    speckle_window_size, speckle_range : int
        Speckle filter: blobs smaller than the window whose disparity varies by more than the range are removed
        (0 window disables it).
    disp12_max_diff : int
        Left-right consistency tolerance in pixels (-1 disables the check).
    pre_filter_cap : int
        Clip of the prefiltered intensity derivative (1..63).
    texture_threshold : int
        BM only: minimum texture for a match.
    pad_margin : bool
        Pad both images on the left by ``min_disparity + num_disparities`` replicated columns (of the matched,
        possibly downscaled, image) before matching, so that OpenCV also matches the left margin it otherwise
        leaves invalid (on Cones, 450 px wide with 64 disparities, that margin is 14 % of the image). Costs
        ``(min_disparity + num_disparities) / width`` more matching time (20 % at 640 px, 128 disparities).
    pad_right : int
        Replicated columns added on the right before matching (and cropped after): OpenCV's SGBM leaves its
        last few columns poor (on Cones the 20 rightmost columns had 15 % bad pixels, 11 % with 8 columns
        of padding). 0 disables.
    grayscale : bool
        Match on gray (``cv2.COLOR_RGB2GRAY``) even when given colour: one channel instead of three costs about
        half the SGBM time and, on Cones and the beach traverse, lost no accuracy. BM always matches on gray.
    downscale : {1, 2}
        Match on images resized by ``1 / downscale`` (``cv2.INTER_AREA``) with ``num_disparities /
        downscale`` disparities, then bring the disparity back to full size (``upsample``) and multiply it by
        ``downscale``. ``block_size``, ``p1`` and ``p2`` apply to the small image.
    upsample : {"nearest", "linear"}
        How a downscaled disparity returns to full size: nearest keeps depth edges sharp (no invented
        in-between depths); linear is NaN-aware (a pixel is interpolated only from valid neighbours).
    fill_holes : bool
        Fill invalid pixels along each row with the smaller (background) of the nearest valid disparities
        to the left and right (:func:`fill_background`): holes are mostly occlusions, which belong to the
        background. Coverage becomes 100 % wherever a row has any valid pixel, so App. C's 35 % rule
        (:func:`passes_coverage`) says nothing about a filled map: apply it with ``fill_holes=False``.
    median_size : {0, 3, 5}
        Median filter window (0: none), run on the hole-filled disparity; without ``fill_holes`` the holes
        are put back afterwards.
    min_coverage : float
        App. C's minimum share of pixels with stereo data for an image to be used (35 %).
    """

    algorithm: Literal["sgbm", "bm"] = "sgbm"
    num_disparities: int = 64
    min_disparity: int = 0
    block_size: int = 5
    mode: Literal["3way", "sgbm", "hh", "hh4"] = "3way"
    p1: int | None = None
    p2: int | None = None
    uniqueness_ratio: int = 5
    speckle_window_size: int = 50
    speckle_range: int = 2
    disp12_max_diff: int = 1
    pre_filter_cap: int = 31
    texture_threshold: int = 10
    pad_margin: bool = True
    pad_right: int = 0
    grayscale: bool = False
    downscale: int = 1
    upsample: Literal["nearest", "linear"] = "nearest"
    fill_holes: bool = False
    median_size: int = 0
    min_coverage: float = 0.35

    def __post_init__(self) -> None:
        if self.algorithm not in ("sgbm", "bm"):
            raise ValueError(f"algorithm must be 'sgbm' or 'bm', got {self.algorithm!r}")
        if self.num_disparities <= 0 or self.num_disparities % 16:
            raise ValueError(f"num_disparities must be a positive multiple of 16, got {self.num_disparities}")
        minimum = 5 if self.algorithm == "bm" else 1
        if self.block_size < minimum or self.block_size % 2 == 0 or (self.algorithm == "bm" and self.block_size > 255):
            raise ValueError(f"block_size must be odd and >= {minimum} for {self.algorithm}, got {self.block_size}")
        if self.mode not in _SGBM_MODES:
            raise ValueError(f"mode must be one of {sorted(_SGBM_MODES)}, got {self.mode!r}")
        if not 1 <= self.pre_filter_cap <= 63:
            raise ValueError(f"pre_filter_cap must be in 1..63, got {self.pre_filter_cap}")
        if not 0.0 <= self.min_coverage <= 1.0:
            raise ValueError(f"min_coverage must be in [0, 1], got {self.min_coverage}")
        if self.p1 is not None and self.p2 is not None and not 0 < self.p1 < self.p2:
            raise ValueError(f"need 0 < p1 < p2, got p1={self.p1}, p2={self.p2}")
        if self.downscale not in (1, 2):
            raise ValueError(f"downscale must be 1 or 2, got {self.downscale}")
        if self.num_disparities % (16 * self.downscale) or self.min_disparity % self.downscale:
            raise ValueError(
                f"with downscale={self.downscale}, num_disparities must be a multiple of {16 * self.downscale} "
                f"and min_disparity of {self.downscale}, got {self.num_disparities} and {self.min_disparity}"
            )
        if self.upsample not in ("nearest", "linear"):
            raise ValueError(f"upsample must be 'nearest' or 'linear', got {self.upsample!r}")
        if self.median_size not in (0, 3, 5):
            raise ValueError(f"median_size must be 0, 3 or 5, got {self.median_size}")
        if self.pad_right < 0:
            raise ValueError(f"pad_right must be >= 0, got {self.pad_right}")

    @classmethod
    def preset(cls, name: str, **overrides: object) -> StereoConfig:
        """A named stereo mode (:data:`PRESETS`), optionally with some fields changed.

        Parameters
        ----------
        name : {"default", "accurate", "realtime", "streaming"}
            ``"accurate"``: the best Middlebury Cones figure within the time budget; ``"realtime"``: the
            640x480, 15 frames/s pipeline's matcher; ``"default"``: ``StereoConfig()``.
        **overrides
            Fields to change, e.g. ``num_disparities=128`` for a wider search range.

        Returns
        -------
        StereoConfig
        """
        if name not in PRESETS:
            raise ValueError(f"unknown stereo mode {name!r}; known: {', '.join(PRESETS)}")
        return cls(**{**PRESETS[name], **overrides})

    @property
    def matched_disparities(self) -> tuple[int, int]:
        """``(min_disparity, num_disparities)`` as searched on the (downscaled) matched image."""
        return self.min_disparity // self.downscale, self.num_disparities // self.downscale


#: Named stereo modes: :class:`StereoConfig` fields over its defaults (``StereoConfig.preset(name)``).
#: Tuned on Middlebury Cones (and checked on its right view, matched mirrored, which behaved the same);
#: figures from ``terrain stereo-eval`` (Cones) and ``terrain stereo-eval --beach`` (the 640x480 traverse).
PRESETS: dict[str, dict] = {
    "default": {},
    # 3x3 SGBM, P1 = 8 * 3², P2 = 16 * 3² (the plateau on Cones was P1 48-72, P2 120-150), uniqueness 10,
    # 8 columns of right padding, background hole filling and a 5x5 median.
    "accurate": {
        "block_size": 3,
        "p1": 72,
        "p2": 144,
        "uniqueness_ratio": 10,
        "speckle_window_size": 100,
        "speckle_range": 2,
        "pad_right": 8,
        "grayscale": True,
        "fill_holes": True,
        "median_size": 5,
    },
}
# The same matcher on half-size gray images (a quarter of the pixels and half the disparities), upsampled
# NaN-aware linearly (on the beach traverse 0.8 points more pixels within 1 px than nearest).
PRESETS["realtime"] = {**PRESETS["accurate"], "num_disparities": 128, "downscale": 2, "upsample": "linear"}
# The streaming pipeline's matcher: realtime's without hole filling or median. A filled hole invents a surface for
# the range features; on the traverse (max_range 8 m) this gave bayes 85.6 % and meta 92.4 % against 85.6 % and
# 90.0 % with filling, and it is ~2 ms cheaper.
PRESETS["streaming"] = {**PRESETS["realtime"], "fill_holes": False, "median_size": 0}


@lru_cache(maxsize=16)
def _matcher(config: StereoConfig, channels: int) -> cv2.StereoMatcher:
    """One OpenCV matcher per (configuration, channel count), built on first use."""
    c = config
    min_disparity, num_disparities = c.matched_disparities
    if c.algorithm == "bm":
        m = cv2.StereoBM.create(numDisparities=num_disparities, blockSize=c.block_size)
        m.setMinDisparity(min_disparity)
        m.setUniquenessRatio(c.uniqueness_ratio)
        m.setSpeckleWindowSize(c.speckle_window_size)
        m.setSpeckleRange(c.speckle_range)
        m.setDisp12MaxDiff(c.disp12_max_diff)
        m.setPreFilterCap(c.pre_filter_cap)
        m.setTextureThreshold(c.texture_threshold)
        return m
    area = channels * c.block_size**2
    return cv2.StereoSGBM.create(
        minDisparity=min_disparity,
        numDisparities=num_disparities,
        blockSize=c.block_size,
        P1=c.p1 if c.p1 is not None else 8 * area,
        P2=c.p2 if c.p2 is not None else 64 * area,
        disp12MaxDiff=c.disp12_max_diff,
        preFilterCap=c.pre_filter_cap,
        uniquenessRatio=c.uniqueness_ratio,
        speckleWindowSize=c.speckle_window_size,
        speckleRange=c.speckle_range,
        mode=_SGBM_MODES[c.mode],
    )


def _as_image(image: np.ndarray, name: str) -> np.ndarray:
    img = np.asarray(image)
    if img.dtype != np.uint8:
        raise ValueError(f"{name} must be uint8 (scale 12/16-bit images to 8 bits first), got {img.dtype}")
    if img.ndim not in (2, 3) or (img.ndim == 3 and img.shape[2] not in (1, 3)):
        raise ValueError(f"{name} must be (H, W) or (H, W, 3), got shape {img.shape}")
    return np.ascontiguousarray(img)


def compute_disparity(left: np.ndarray, right: np.ndarray, *, config: StereoConfig | None = None) -> np.ndarray:
    """Disparity of a rectified pair, left image as reference.

    Parameters
    ----------
    left, right : (H, W) or (H, W, 3) uint8
        Rectified images (same shape; colour in RGB order). BM, and SGBM with ``config.grayscale``, work on
        gray: colour input is converted.
    config : StereoConfig
        Matcher parameters (default ``StereoConfig()``: SGBM 3-way, 64 disparities, 5x5); see
        :data:`PRESETS` for the named modes.

    Returns
    -------
    (H, W) float32
        Disparity in full-size pixels (``x_left - x_right``), NaN where invalid (no match, failed uniqueness
        or left-right check, speckle, or the unsearchable left margin; with ``fill_holes`` only rows without
        any valid pixel stay NaN).
    """
    config = config or StereoConfig()
    lim, rim = _as_image(left, "left"), _as_image(right, "right")
    if lim.shape != rim.shape:
        raise ValueError(f"left and right must have the same shape, got {lim.shape} and {rim.shape}")
    height, width = lim.shape[:2]
    if (config.algorithm == "bm" or config.grayscale) and lim.ndim == 3:
        lim, rim = (cv2.cvtColor(x, cv2.COLOR_RGB2GRAY) if x.shape[2] == 3 else x[..., 0] for x in (lim, rim))
    scale = config.downscale
    if scale > 1:
        size = (max(1, round(width / scale)), max(1, round(height / scale)))
        lim, rim = (cv2.resize(x, size, interpolation=cv2.INTER_AREA) for x in (lim, rim))
    channels = lim.shape[2] if lim.ndim == 3 else 1
    min_disparity, num_disparities = config.matched_disparities
    margin = min_disparity + num_disparities if config.pad_margin else 0
    margin = max(margin, 0)
    if margin or config.pad_right:
        lim, rim = (cv2.copyMakeBorder(x, 0, 0, margin, config.pad_right, cv2.BORDER_REPLICATE) for x in (lim, rim))
    raw = _matcher(config, channels).compute(lim, rim)[:, margin : lim.shape[1] - config.pad_right]
    disparity = raw.astype(np.float32) * np.float32(1 / 16)
    disparity[raw < min_disparity * 16] = np.nan
    if config.fill_holes or config.median_size:
        filled = fill_background(disparity)
        if config.median_size:  # on the filled map, so that holes do not drag the windows around them
            filled = _median(filled, config.median_size)
            if not config.fill_holes:
                filled[np.isnan(disparity)] = np.nan
        disparity = filled
    if scale > 1:
        disparity = upsample_disparity(disparity, (height, width), method=config.upsample)
    return disparity


def fill_background(disparity: np.ndarray) -> np.ndarray:
    """Fill invalid disparities along each row with the background (smaller) of the nearest valid ones.

    Holes left by the left-right check are mostly occlusions: background surface seen by one camera only,
    next to a foreground edge. Each NaN takes ``min(d_left, d_right)`` of the nearest valid pixels on its
    row (the one that exists at an image edge); rows without any valid pixel stay NaN.

    Parameters
    ----------
    disparity : (H, W) float
        NaN where invalid.

    Returns
    -------
    (H, W) float32
    """
    d = np.asarray(disparity, dtype=np.float32)
    if d.ndim != 2:
        raise ValueError(f"disparity must be (H, W), got shape {d.shape}")
    width = d.shape[1]
    flat = d.ravel()
    out = flat.copy()
    valid = np.isfinite(flat)
    holes = np.flatnonzero(~valid)
    good = np.flatnonzero(valid)
    if holes.size == 0 or good.size == 0:
        return out.reshape(d.shape)
    # nearest valid pixel before / after each hole in raster order, kept only when on the hole's row
    after = np.searchsorted(good, holes)
    row = holes // width
    before_i = good[np.maximum(after - 1, 0)]
    after_i = good[np.minimum(after, good.size - 1)]
    from_left = np.where((after > 0) & (before_i // width == row), flat[before_i], np.float32(np.inf))
    from_right = np.where((after < good.size) & (after_i // width == row), flat[after_i], np.float32(np.inf))
    fill = np.minimum(from_left, from_right)
    fill[np.isinf(fill)] = np.nan
    out[holes] = fill
    return out.reshape(d.shape)


def _median(disparity: np.ndarray, size: int) -> np.ndarray:
    """``cv2.medianBlur`` (float32 allows 3 or 5) with NaN kept out of the windows' arithmetic and restored."""
    invalid = np.isnan(disparity)
    if not invalid.any():
        return cv2.medianBlur(disparity, size)
    out = cv2.medianBlur(np.where(invalid, np.float32(0), disparity), size)
    out[invalid] = np.nan
    return out


def upsample_disparity(
    disparity: np.ndarray, shape: tuple[int, int], *, method: Literal["nearest", "linear"] = "nearest"
) -> np.ndarray:
    """Bring a disparity computed on a downscaled pair back to full size, in full-size pixels.

    Parameters
    ----------
    disparity : (h, w) float
        NaN where invalid, in pixels of the small image.
    shape : (H, W)
        Full size; values are multiplied by ``W / w``.
    method : {"nearest", "linear"}
        ``cv2.INTER_NEAREST``, or NaN-aware ``cv2.INTER_LINEAR``: values and validity are interpolated
        separately and a pixel is valid only where all its interpolation neighbours are.

    Returns
    -------
    (H, W) float32
    """
    d = np.asarray(disparity, dtype=np.float32)
    if d.ndim != 2 or len(shape) != 2:
        raise ValueError(f"disparity must be (h, w) and shape (H, W), got {d.shape} and {shape}")
    height, width = int(shape[0]), int(shape[1])
    factor = np.float32(width / d.shape[1])
    if method == "nearest":
        out = cv2.resize(d, (width, height), interpolation=cv2.INTER_NEAREST)
        return np.multiply(out, factor, out=out)
    if method != "linear":
        raise ValueError(f"method must be 'nearest' or 'linear', got {method!r}")
    if (height, width) == (2 * d.shape[0], 2 * d.shape[1]) and not np.isinf(d).any():
        # Twice the size, NaN the only non-finite value: every output pixel weighs its 2 x 2 source pixels by 9/16,
        # 3/16, 3/16, 1/16 (OpenCV leaves the taps of weight 0 at the borders out), so a NaN among them makes it NaN
        # by itself: the pixels of the weights' rule below, and the same values (a test holds them equal), in one
        # resize instead of two
        out = cv2.resize(d, (width, height), interpolation=cv2.INTER_LINEAR)
        return np.multiply(out, factor, out=out)
    valid = np.isfinite(d)
    values = cv2.resize(np.where(valid, d, np.float32(0)), (width, height), interpolation=cv2.INTER_LINEAR)
    weight = cv2.resize(valid.astype(np.float32), (width, height), interpolation=cv2.INTER_LINEAR)
    out = np.multiply(values, factor, out=values)
    out[weight < np.float32(0.999)] = np.nan
    return out


def reproject(disparity: np.ndarray, Q: np.ndarray) -> np.ndarray:  # OpenCV's name
    """Points of a disparity map (``cv2.reprojectImageTo3D``).

    Parameters
    ----------
    disparity : (H, W) float
        Pixels, NaN (or <= 0) where invalid.
    Q : (4, 4) array
        Disparity-to-depth matrix (``Rectification.Q``): ``[x y z w]^T = Q [u v d 1]^T``, point = (x, y, z) / w.

    Returns
    -------
    (H, W, 3) float32
        Points in the rectified left optical frame (unit of the baseline); NaN where the disparity is
        invalid. For a rectified rig z = f b / d.
    """
    d = np.asarray(disparity, dtype=np.float32)
    if d.ndim != 2:
        raise ValueError(f"disparity must be (H, W), got shape {d.shape}")
    q = np.asarray(Q, dtype=np.float64)
    if q.shape != (4, 4):
        raise ValueError(f"Q must be (4, 4), got shape {q.shape}")
    valid = np.isfinite(d) & (d > 0)
    points = cv2.reprojectImageTo3D(np.where(valid, d, 0.0).astype(np.float32), q)
    points[~valid] = np.nan
    return points


def to_frame(points: np.ndarray, rotation: np.ndarray, translation: np.ndarray) -> np.ndarray:
    """Rigidly move points into another frame: ``X' = rotation @ X + translation``.

    Parameters
    ----------
    points : (..., 3) float
        E.g. (H, W, 3) from :func:`reproject`; NaN stays NaN.
    rotation : (3, 3)
        E.g. the mast pose (camera to rover) composed with :data:`OPTICAL_TO_BODY` for REP 103 (x forward,
        y left, z up).
    translation : (3,)
        The camera's origin in the target frame.

    Returns
    -------
    (..., 3) float32
    """
    pts = np.asarray(points)
    if pts.shape[-1:] != (3,):
        raise ValueError(f"points must have a last axis of 3, got shape {pts.shape}")
    rot = np.asarray(rotation, dtype=np.float64)
    if rot.shape != (3, 3):
        raise ValueError(f"rotation must be (3, 3), got shape {rot.shape}")
    t = np.asarray(translation, dtype=np.float64).ravel()
    if t.shape != (3,):
        raise ValueError(f"translation must be a 3-vector, got shape {t.shape}")
    matrix = np.hstack((rot, t[:, None]))
    flat = np.ascontiguousarray(pts, dtype=np.float32).reshape(-1, 1, 3)
    return cv2.transform(flat, matrix).reshape(pts.shape)


def stereo_coverage(disparity: np.ndarray) -> float:
    """Share of pixels with a valid (finite) disparity, in [0, 1] (App. C's "percent of good range data")."""
    d = np.asarray(disparity)
    if d.ndim != 2 or d.size == 0:
        raise ValueError(f"disparity must be a non-empty (H, W) array, got shape {d.shape}")
    return float(np.count_nonzero(np.isfinite(d))) / d.size


def passes_coverage(disparity: np.ndarray, *, minimum: float = 0.35) -> bool:
    """App. C's rule: keep an image only if at least ``minimum`` (35 %) of it has stereo data.

    Examples
    --------
    3 of 8 pixels matched: 37.5 % >= 35 %:

    >>> import numpy as np
    >>> disparity = np.full((2, 4), np.nan)
    >>> disparity[0, :3] = 10.0
    >>> stereo_coverage(disparity), passes_coverage(disparity)
    (0.375, True)
    """
    if not 0.0 <= minimum <= 1.0:
        raise ValueError(f"minimum must be in [0, 1], got {minimum}")
    return stereo_coverage(disparity) >= minimum


def bad_pixel_rate(
    disparity: np.ndarray, ground_truth: np.ndarray, *, threshold: float = 1.0, mask: np.ndarray | None = None
) -> float:
    """Middlebury bad-pixel rate: share of known pixels whose disparity error exceeds ``threshold``.

    Parameters
    ----------
    disparity : (H, W) float
        Estimate, NaN where invalid. **Invalid estimates count as bad** (a matcher cannot score by
        declining to answer).
    ground_truth : (H, W) float
        True disparity; pixels with ``ground_truth > 0`` are known, 0 is unknown.
    threshold : float
        Error tolerance in pixels (Middlebury's standard: 1).
    mask : (H, W) bool, optional
        Restrict to these pixels too (e.g. ``~occluded`` for the non-occluded rate).

    Returns
    -------
    float
        In [0, 1].
    """
    d = np.asarray(disparity, dtype=np.float64)
    gt = np.asarray(ground_truth, dtype=np.float64)
    if d.shape != gt.shape or d.ndim != 2:
        raise ValueError(f"disparity and ground_truth must be equal (H, W) shapes, got {d.shape}, {gt.shape}")
    if threshold < 0:
        raise ValueError(f"threshold must be >= 0, got {threshold}")
    known = gt > 0
    if mask is not None:
        m = np.asarray(mask, dtype=bool)
        if m.shape != d.shape:
            raise ValueError(f"mask must have shape {d.shape}, got {m.shape}")
        known &= m
    n = np.count_nonzero(known)
    if n == 0:
        raise ValueError("ground_truth has no known pixels (gt > 0) inside mask")
    good = np.abs(d[known] - gt[known]) <= threshold  # NaN compares False: invalid counts as bad
    return float((n - np.count_nonzero(good)) / n)
