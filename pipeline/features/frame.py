"""One stereo frame through the chain: stereo → world points → 20 cm ground patches → color, texture, range features.

The chain of the thesis [1]_ for one frame. This is the per-frame work of the ``features`` stage, pure: a
:class:`StereoInput` in, a :class:`FrameFeatures` out. Without a right image (mono recordings) the patches are square
image blocks and range is absent, marked by ``has_range = False``.

References
----------
.. [1] Halatci, L. (2006). Vision-based terrain classification and classifier fusion for planetary exploration rovers.
   S.M. thesis, Department of Mechanical Engineering, Massachusetts Institute of Technology. §2.3-2.5, §3.1.1, Eq. 13,
   17, 22-23.
"""

from __future__ import annotations

import logging
from dataclasses import asdict, dataclass, field, fields
from typing import Any

import cv2
import numpy as np

from pipeline.features.color import color_features, luminance
from pipeline.features.ground_kernels import disparity_points
from pipeline.features.patches import (
    PatchGrid,
    block_patches,
    ground_patch_moments,
    majority_patch_truth,
    patch_label_counts,
    patch_mean,
)
from pipeline.features.range_features import (
    RANGE_FEATURE_NAMES,
    extended_range_features_of_moments,
    range_features_of_moments,
)
from pipeline.features.texture import texture_features
from pipeline.sensors.camera import PinholeCamera
from pipeline.sensors.stereo import PRESETS, StereoConfig, compute_disparity

log = logging.getLogger(__name__)

_UP = np.array([0.0, 0.0, 1.0])  # the world frame's up (REP 103): the heights of the step feature, the normals' side


@dataclass(frozen=True)
class FeatureConfig:
    """How features are made; stored in every model bundle so a mismatched model is refused.

    Attributes
    ----------
    stereo_mode : {"streaming", "realtime", "accurate", "default"}
        The named stereo mode (:data:`pipeline.sensors.stereo.PRESETS`): ``streaming`` (half-size SGBM without hole
        filling, ~10 ms per 640x480 pair) is what the pipeline runs at 15 frames/s; ``accurate`` (full size,
        ~70 ms) is the better matcher; ``default`` the plain SGBM of bundles made before modes existed.
    num_disparities : int
        SGBM search range (px at full size, multiple of 16); 128 px at fx = 640, b = 0.19 m reaches 0.95 m, about
        the nearest ground the TORTOISE mast camera sees.
    block_size : int or None
        SGBM window; None keeps the mode's own.
    max_range : float
        Points farther than this (m, along the optical axis) are not used: stereo depth error grows as Z².
    cell_size : float
        Ground patch edge (m); 0.2 m is the wheel diameter (§2.5.1).
    min_points : int
        Fewest points for a patch's plane fit.
    range_method : {"svd", "lsq"}
        Plane fit (centred total least squares, or the thesis's Eq. 8-12).
    range_set : {"thesis", "extended"}
        Range features: Eq. 13's [azimuth, inclination, step height], or those plus roughness, curvature and height
        above the local ground (:func:`pipeline.features.range_features.extended_range_features`).
    block_px : int
        Image block edge for mono frames (no range).
    texture_levels : int
    texture_windows : tuple of int
    """

    stereo_mode: str = "streaming"
    num_disparities: int = 128
    block_size: int | None = None
    max_range: float = 8.0
    cell_size: float = 0.2
    min_points: int = 10
    range_method: str = "svd"
    range_set: str = "thesis"
    block_px: int = 16
    texture_levels: int = 3
    texture_windows: tuple[int, ...] = (11, 9, 7)

    def __post_init__(self) -> None:
        if self.range_method not in ("svd", "lsq"):
            raise ValueError(f"range_method must be 'svd' or 'lsq', got {self.range_method!r}")
        if self.cell_size <= 0 or self.max_range <= 0:
            raise ValueError("cell_size and max_range must be positive")
        if self.range_set not in ("thesis", "extended"):
            raise ValueError(f"range_set must be 'thesis' or 'extended', got {self.range_set!r}")
        if self.stereo_mode not in PRESETS:
            raise ValueError(f"stereo_mode must be one of {', '.join(PRESETS)}, got {self.stereo_mode!r}")

    @property
    def stereo(self) -> StereoConfig:
        """The matcher configuration: the named mode with this search range (and window, when set)."""
        overrides = {"num_disparities": self.num_disparities}
        if self.block_size is not None:
            overrides["block_size"] = self.block_size
        return StereoConfig.preset(self.stereo_mode, **overrides)

    def to_dict(self) -> dict:
        """Plain JSON-able form (tuples as lists)."""
        d = asdict(self)
        d["texture_windows"] = list(self.texture_windows)
        return d

    @classmethod
    def from_dict(cls, values: dict) -> FeatureConfig:
        """Build from a plain dict; unknown keys are refused by name."""
        known = {f.name for f in fields(cls)}
        unknown = set(values) - known
        if unknown:
            raise ValueError(f"unknown feature configuration keys: {', '.join(sorted(unknown))}")
        v = dict(values)
        v.setdefault("stereo_mode", "default")  # written before stereo modes existed: the plain SGBM
        v.setdefault("range_set", "thesis")
        if "texture_windows" in v:
            v["texture_windows"] = tuple(v["texture_windows"])
        return cls(**v)


@dataclass(frozen=True)
class StereoInput:
    """One synchronised frame as the features stage receives it.

    Attributes
    ----------
    sequence : int
        Source frame sequence number.
    stamp_ns : int
        Header stamp of the left image.
    left : (H, W, 3) uint8 RGB
        Rectified left image.
    right : (H, W, 3) uint8 RGB or None
        Rectified right image; None for a mono recording.
    camera : PinholeCamera
        Rectified left intrinsics (no distortion).
    baseline : float
        Metres between the rectified optical centres.
    camera_to_world : (4, 4) float64
        Pose of the left optical frame in the world (odom) frame: odometry ∘ base_link → optical (REP 103/105).
    labels : (H, W) uint8 or None
        Ground-truth class ids of the left image, when the recording has them.
    """

    sequence: int
    stamp_ns: int
    left: np.ndarray
    right: np.ndarray | None
    camera: PinholeCamera
    baseline: float
    camera_to_world: np.ndarray
    labels: np.ndarray | None = None


@dataclass
class FrameFeatures:
    """Per-pixel and per-patch features of one frame.

    ``patch_range`` rows are NaN where a patch has too few points (or always, in mono mode). What travels between
    the streaming stages (a ``PatchFeatures`` message) is this record without its pixel feature images: a stage
    computes the pixel features it needs from the left image.
    """

    sequence: int
    stamp_ns: int
    grid: PatchGrid
    color: np.ndarray | None  # (H, W, C) float32 in [0, 1]; None where not computed
    texture: np.ndarray | None  # (H, W, 3) float32 HDV; None where not computed
    patch_color: np.ndarray  # (n, C)
    patch_texture: np.ndarray | None  # (n, 3); None where the texture stage computes it (``texture=False``)
    patch_range: np.ndarray  # (n, 3) [azimuth, inclination, step] (Eq. 13), NaN rows where missing
    has_range: bool
    coverage: float
    cell_centers: np.ndarray | None  # (n, 2) world x, y of each ground patch (None for image blocks)
    rover_xy: np.ndarray | None  # (2,) camera position in the world
    labels: np.ndarray | None = None
    extras: dict = field(default_factory=dict)
    range_names: tuple[str, ...] = RANGE_FEATURE_NAMES  # columns of patch_range
    camera_to_world: np.ndarray | None = None  # (4, 4) float64 pose of the left optical frame in the world
    left: np.ndarray | None = None  # (H, W, 3) uint8 left image (block classifier; color's distinct colours)
    camera_info: Any = None  # the left camera's calibration as the source gave it (services fill it; opaque here)

    def patch_blocks(self) -> dict[str, np.ndarray]:
        """Patch features per modality (``color``, ``texture``, ``range``), for data fusion (Eq. 22-24)."""
        return {"color": self.patch_color, "texture": self.patch_texture, "range": self.patch_range}


def disparity_to_points(
    disparity: np.ndarray, camera: PinholeCamera, baseline: float, *, max_range: float
) -> np.ndarray:
    """Points in the left optical frame from a rectified disparity: Z = f b / d, X = (u - cx) Z / fx, ...

    In float32 throughout, as NumPy's float32 formulation (``z = (fx * b) / d``, ``x = ((u - cx) / fx) * z``) rounds
    it, in one compiled pass (:func:`pipeline.features.ground_kernels.disparity_points`; a test holds the two equal).

    Parameters
    ----------
    disparity : (H, W) float32, NaN invalid
    camera : PinholeCamera (rectified)
    baseline : float (m)
    max_range : float (m); farther points become NaN

    Returns
    -------
    (H, W, 3) float32, NaN where there is no point.
    """
    return _points(disparity, camera, baseline, max_range)[0]


def _points(disparity: np.ndarray, camera: PinholeCamera, baseline: float, max_range: float) -> tuple[np.ndarray, int]:
    """:func:`disparity_to_points` and the number of finite disparities."""
    d = np.asarray(disparity)
    if d.ndim != 2:
        raise ValueError(f"disparity must be (H, W), got shape {d.shape}")
    fb = float(camera.fx) * float(baseline)
    points, finite = disparity_points(d, fb, camera.cx, camera.cy, camera.fx, camera.fy, max_range)
    return points.reshape(*d.shape, 3), finite


def transform_points(points: np.ndarray, pose: np.ndarray) -> np.ndarray:
    """Apply a 4x4 rigid transform to (..., 3) float32 points (NaN stays NaN), by ``cv2.transform`` (0.3 ms on
    640x480 where NumPy's (N, 3) x (3, 3) product takes 3.5 ms; equal within float32 rounding)."""
    points = np.asarray(points)
    if points.dtype != np.float32 or points.shape[-1] != 3:
        raise ValueError(f"points must be (..., 3) float32, got {points.dtype} {points.shape}")
    flat = np.ascontiguousarray(points.reshape(-1, 1, 3))
    return cv2.transform(flat, _pose_matrix(pose)).reshape(points.shape)


def _pose_matrix(pose: np.ndarray) -> np.ndarray:
    """The (3, 4) float32 matrix ``cv2.transform`` applies to float32 points."""
    return np.asarray(pose, np.float64)[:3].astype(np.float32)


def extract_features(frame: StereoInput, config: FeatureConfig | None = None, *, texture: bool = True) -> FrameFeatures:
    """Features of one frame: ground patches from stereo (or image blocks in mono), patch means and range features.

    Parameters
    ----------
    frame : StereoInput
    config : FeatureConfig
    texture : bool
        Whether to compute the texture features and their patch means (§2.4, Eq. 23). A stream that runs a texture
        classifier leaves them to it (it computes the pixel features anyway and sends their patch means), so the
        ``features`` stage passes False: ``texture`` and ``patch_texture`` are then None.

    Returns
    -------
    FrameFeatures
    """
    config = config or FeatureConfig()
    if frame.left.ndim != 3 or frame.left.shape[2] != 3 or frame.left.dtype != np.uint8:
        raise ValueError(f"left must be (H, W, 3) uint8, got {frame.left.dtype} {frame.left.shape}")
    color = color_features(frame.left)
    # the texture's intensity from the colour features: the left image is scaled to [0, 1] once
    hdv = (
        texture_features(luminance(color), levels=config.texture_levels, windows=config.texture_windows)
        if texture
        else None
    )
    camera_to_world = np.asarray(frame.camera_to_world, dtype=np.float64)
    rover_xy = camera_to_world[:2, 3]
    if frame.right is not None:
        if frame.right.shape != frame.left.shape:
            raise ValueError(f"left {frame.left.shape} and right {frame.right.shape} images differ in size")
        disparity = compute_disparity(frame.left, frame.right, config=config.stereo)
        points, finite = _points(disparity, frame.camera, frame.baseline, config.max_range)
        coverage = finite / disparity.size  # stereo_coverage
        flat = points.reshape(-1, 1, 3)
        world = cv2.transform(flat, _pose_matrix(camera_to_world), dst=flat).reshape(points.shape)  # in place
        # the grid, the plane fits' moments and the colour means (Eq. 22) in one compiled scatter
        patches = ground_patch_moments(world, color, cell_size=config.cell_size, up=_UP)
        grid = patches.grid
        moments = (patches.count, patches.mean, patches.cov, patches.h_min, patches.h_max)
        fit = {
            "method": config.range_method,
            "min_points": config.min_points,
            "origin": tuple(np.asarray(frame.camera_to_world)[:3, 3]),
        }
        if config.range_set == "extended":
            rf = extended_range_features_of_moments(*moments, grid.cells, **fit)
        else:
            rf = range_features_of_moments(*moments, **fit)
        range_names = rf.names
        patch_range = rf.features.astype(np.float64)
        patch_color = patches.value_means
        centers = grid.cell_centers()
        has_range = True
        extras = {"disparity": disparity, "points": world}
    else:
        grid = block_patches(frame.left.shape[:2], block=config.block_px)
        patch_color = patch_mean(color, grid)
        range_names = RANGE_FEATURE_NAMES
        patch_range = np.full((grid.n_patches, len(range_names)), np.nan)
        coverage, centers, has_range, extras = 0.0, None, False, {}
    return FrameFeatures(
        sequence=frame.sequence,
        stamp_ns=frame.stamp_ns,
        grid=grid,
        color=color,
        texture=hdv,
        patch_color=patch_color,
        patch_texture=None if hdv is None else patch_mean(hdv, grid),
        patch_range=patch_range,
        has_range=has_range,
        coverage=coverage,
        cell_centers=centers,
        rover_xy=rover_xy,
        labels=frame.labels,
        extras=extras,
        range_names=tuple(range_names),
        camera_to_world=camera_to_world,
        left=frame.left,
    )


def patch_truth(features: FrameFeatures, *, n_classes: int, unknown_fraction: float = 0.25) -> np.ndarray:
    """Ground truth of each patch from the frame's label image: the majority class, unknown (255) where more than
    ``unknown_fraction`` of its pixels are unlabelled (the beach analogue of Eq. 25's unknown rule). Shape (n,)."""
    if features.labels is None:
        raise ValueError("features: the frame has no labels")
    counts = patch_label_counts(features.labels, features.grid, n_classes=n_classes)
    return majority_patch_truth(counts, unknown_fraction=unknown_fraction)
