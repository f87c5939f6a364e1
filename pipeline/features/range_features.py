"""Range features of terrain patches (§2.5): plane slope and step height (Eq. 7-13), Vandapel-Hebert [2]_ (Eq. 14-16).

All patches are processed at once: per-patch moments come from ``np.bincount`` (two passes, centred, so a
world frame far from the origin loses no precision), z extremes from ``np.minimum.at`` / ``np.maximum.at``
(0.9 ms for 307k points, 30x faster than an argsort + ``reduceat`` here), and the 3x3 systems and eigenproblems
are solved batched. There is no Python loop per patch.

Frames. Points come in a ground-aligned frame (the frame the patches were cut in: rover/world, z up). The
features of Eq. 13 are angles of the normal in that frame. The thesis's [1]_ least-squares plane (Eq. 8-12) needs the
fitting frame's origin off the ground plane (A4 != 0); the camera frame satisfies that. Eq. 12 is
rotation-equivariant (rotating the points rotates Theta), so fitting in the camera frame and rotating the normals
into the ground frame is *identical* to fitting the ground-frame points relative to the camera's position:
:func:`fit_planes_lsq` takes that position as ``origin`` and no rotation is needed anywhere.

References
----------
.. [1] Halatci, L. (2006). Vision-based terrain classification and classifier fusion for planetary exploration rovers.
   S.M. thesis, Department of Mechanical Engineering, Massachusetts Institute of Technology. §2.5, Eq. 7-16.
.. [2] Vandapel, N., Huber, D. F., Kapuria, A., & Hebert, M. (2004). Natural terrain classification using 3-D ladar
   data. IEEE International Conference on Robotics and Automation (ICRA).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Literal

import numpy as np
from scipy.ndimage import minimum_filter

from pipeline.features.eigh3 import eigh_3x3
from pipeline.features.kernels import moments_by_id

log = logging.getLogger(__name__)

__all__ = [
    "EXTENDED_RANGE_NAMES",
    "RANGE_FEATURE_NAMES",
    "VH_FEATURE_NAMES",
    "PatchMoments",
    "RangeFeatures",
    "extended_range_features",
    "extended_range_features_of_moments",
    "fit_planes_lsq",
    "fit_planes_svd",
    "ground_rotation",
    "local_minimum",
    "patch_moments",
    "range_features",
    "range_features_of_moments",
    "vandapel_hebert_features",
]

RANGE_FEATURE_NAMES: tuple[str, str, str] = ("azimuth", "inclination", "step_height")
EXTENDED_RANGE_NAMES: tuple[str, ...] = (*RANGE_FEATURE_NAMES, "roughness", "curvature", "height_above_ground")
"""The thesis's Eq. 13 features, then roughness sqrt(lambda_min) (m), curvature lambda_min / sum lambda, and the
centroid's height above the lowest centroid within 2 cells (m): :func:`extended_range_features`."""
"""Columns of :func:`range_features` (Eq. 13): radians, radians, metres."""

VH_FEATURE_NAMES: tuple[str, str, str] = ("point_ness", "curve_ness", "surface_ness")
"""Columns of :func:`vandapel_hebert_features` (Eq. 16): square metres."""

_DEGENERATE = 1e-10  # lambda_mid / lambda_max below this: points collinear or coincident, no plane


@dataclass(frozen=True)
class PatchMoments:
    """Per-patch point statistics.

    Attributes
    ----------
    count : (n_patches,) int64 array
        Points per patch.
    mean : (n_patches, 3) float64 array
        Centroid, Eq. 15 (NaN for an empty patch).
    cov : (n_patches, 3, 3) float64 array
        Covariance M with 1/N normalisation, Eq. 14 (NaN for an empty patch).
    z_min, z_max : (n_patches,) float64 arrays
        Extremes of the height ``p . up`` in metres (NaN for an empty patch).
    """

    count: np.ndarray
    mean: np.ndarray
    cov: np.ndarray
    z_min: np.ndarray
    z_max: np.ndarray


@dataclass(frozen=True)
class RangeFeatures:
    """Per-patch range features.

    Attributes
    ----------
    features : (n_patches, 3) float32 array
        One row per patch, columns named by ``names``; NaN rows where ``valid`` is False.
    valid : (n_patches,) bool array
        Enough points and a well-posed fit.
    normals : (n_patches, 3) float64 array
        Unit plane normal in the input frame, oriented up (NaN where invalid).
    counts : (n_patches,) int64 array
        Points per patch.
    names : tuple of str
    heights : (n_patches,) float64 array or None
        Centroid height along ``up`` (NaN for an empty patch), when computed.
    """

    features: np.ndarray
    valid: np.ndarray
    normals: np.ndarray
    counts: np.ndarray
    names: tuple[str, ...]
    heights: np.ndarray | None = None


def _unit(v: np.ndarray | tuple[float, float, float], name: str) -> np.ndarray:
    v = np.asarray(v, dtype=np.float64)
    if v.shape != (3,) or not np.isfinite(v).all() or np.linalg.norm(v) == 0:
        raise ValueError(f"{name} must be a finite non-zero 3-vector, got {v}")
    return v / np.linalg.norm(v)


def _prepare(points: np.ndarray, patch_ids: np.ndarray, n_patches: int) -> tuple[np.ndarray, np.ndarray, int]:
    """Validate; the kernel skips points with a negative id or a non-finite coordinate itself."""
    points = np.asarray(points)
    patch_ids = np.asarray(patch_ids)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"points must be (N, 3), got shape {points.shape}")
    if not np.issubdtype(points.dtype, np.floating):
        raise ValueError(f"points must be a float array, got dtype {points.dtype}")
    if patch_ids.shape != (points.shape[0],):
        raise ValueError(f"patch_ids must be ({points.shape[0]},) like points, got shape {patch_ids.shape}")
    if not np.issubdtype(patch_ids.dtype, np.integer):
        raise ValueError(f"patch_ids must be an integer array, got dtype {patch_ids.dtype}")
    if isinstance(n_patches, bool) or not isinstance(n_patches, int | np.integer) or n_patches < 0:
        raise ValueError(f"n_patches must be a non-negative int, got {n_patches!r}")
    n_patches = int(n_patches)
    if patch_ids.size and patch_ids.max() >= n_patches:
        raise ValueError(f"patch_ids go up to {patch_ids.max()}, but n_patches is {n_patches}")
    return points, patch_ids, n_patches


def _moments(points: np.ndarray, ids: np.ndarray, n: int, up: np.ndarray) -> PatchMoments:
    """One compiled two-pass scatter over the points (centred second moments: no cancellation)."""
    return _marked(*moments_by_id(points, ids, n, up))


def _marked(count: np.ndarray, mean: np.ndarray, cov: np.ndarray, z_min: np.ndarray, z_max: np.ndarray) -> PatchMoments:
    """The kernel's moments as :class:`PatchMoments`: NaN for the empty patches (in place)."""
    empty = count == 0
    mean[empty] = np.nan
    cov[empty] = np.nan
    z_min[empty] = np.nan
    z_max[empty] = np.nan
    return PatchMoments(count, mean, cov, z_min, z_max)


def patch_moments(
    points: np.ndarray, patch_ids: np.ndarray, n_patches: int, *, up: tuple[float, float, float] = (0, 0, 1)
) -> PatchMoments:
    """Count, centroid (Eq. 15), covariance (Eq. 14) and height extremes of every patch, vectorised.

    Parameters
    ----------
    points : (N, 3) float array
        Points in metres. Points with a non-finite coordinate are ignored.
    patch_ids : (N,) integer array
        Patch of each point, ``< n_patches``; a negative id means "in no patch" and the point is ignored.
    n_patches : int
    up : 3-vector, keyword-only
        Direction along which ``z_min`` / ``z_max`` are measured (normalised; default the z axis).

    Returns
    -------
    PatchMoments
    """
    up_v = _unit(up, "up")
    pts, ids, n = _prepare(points, patch_ids, n_patches)
    return _moments(pts, ids, n, up_v)


def _orient(normals: np.ndarray, up: np.ndarray) -> np.ndarray:
    return normals * np.where(normals @ up < 0, -1.0, 1.0)[:, None]


def _svd(m: PatchMoments, up: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Eigen-decomposition of M: (eigenvalues descending (n, 3), up-oriented normals (n, 3), valid (n,))."""
    n = m.count.size
    ok = m.count >= 3
    cov = np.where((m.count > 0)[:, None, None], m.cov, np.eye(3))  # empty patches have NaN moments
    w, v = eigh_3x3(cov)  # ascending, as np.linalg.eigh (a test holds them equal): ~10x faster on 900 patches
    w = np.maximum(w[:, ::-1], 0.0)  # lambda_0 >= lambda_1 >= lambda_2 >= 0 (round-off can give -1e-20)
    normals = _orient(v[:, :, 0], up)
    ok &= (w[:, 0] > 0) & (w[:, 1] > _DEGENERATE * w[:, 0])
    normals[~ok] = np.nan
    w[m.count == 0] = np.nan
    log.debug("plane fits (svd): %d of %d patches valid", int(ok.sum()), n)
    return w, normals, ok


def _lsq(
    m: PatchMoments, up: np.ndarray, origin: np.ndarray, min_offset: float, max_cond: float
) -> tuple[np.ndarray, np.ndarray]:
    """Eq. 12 from the moments: Theta = (Psi^T Psi)^-1 Psi^T Y with Psi^T Psi = N (M + c c^T), Psi^T Y = -N c."""
    n = m.count.size
    _, tls_normals, ok = _svd(m, up)
    c = m.mean - origin  # centroid relative to the fitting origin
    # A4 != 0: the origin must be off the patch's plane, else Eq. 8 cannot describe it (and Eq. 12 silently
    # returns a plane perpendicular to the terrain)
    offset = np.abs(np.einsum("ij,ij->i", np.nan_to_num(tls_normals), np.nan_to_num(c)))
    ok &= offset >= min_offset
    s = np.where(ok[:, None, None], m.cov + c[:, :, None] * c[:, None, :], np.eye(3))  # (1/N) Psi^T Psi
    w = np.linalg.eigvalsh(s)
    ok &= w[:, 0] > w[:, 2] / max_cond
    s[~ok] = np.eye(3)
    theta = np.linalg.solve(s, np.where(ok[:, None], -c, 0.0)[:, :, None])[:, :, 0]
    norm = np.linalg.norm(theta, axis=1)
    ok &= np.isfinite(norm) & (norm > 0)
    normals = _orient(theta / np.where(ok, norm, 1.0)[:, None], up)
    normals[~ok] = np.nan
    log.debug("plane fits (lsq): %d of %d patches valid", int(ok.sum()), n)
    return normals, ok


def fit_planes_svd(
    points: np.ndarray, patch_ids: np.ndarray, n_patches: int, *, up: tuple[float, float, float] = (0, 0, 1)
) -> tuple[np.ndarray, np.ndarray]:
    """Total-least-squares plane of every patch: the normal is M's eigenvector of the smallest eigenvalue.

    The plane passes through the centroid (Eq. 15) and its normal minimises the sum of squared *orthogonal*
    distances; unlike Eq. 12 it is independent of the frame's origin, so it is the robust default.

    Parameters
    ----------
    points : (N, 3) float array
        Points in metres; non-finite points are ignored.
    patch_ids : (N,) integer array
        Patch of each point (negative = none).
    n_patches : int
    up : 3-vector, keyword-only
        Normals are flipped so that ``normal . up >= 0``.

    Returns
    -------
    normals : (n_patches, 3) float64 array
        Unit normals; NaN where invalid.
    valid : (n_patches,) bool array
        At least 3 points that are neither coincident nor collinear.
    """
    up_v = _unit(up, "up")
    pts, ids, n = _prepare(points, patch_ids, n_patches)
    _, normals, ok = _svd(_moments(pts, ids, n, up_v), up_v)
    return normals, ok


def fit_planes_lsq(
    points: np.ndarray,
    patch_ids: np.ndarray,
    n_patches: int,
    *,
    origin: tuple[float, float, float] | np.ndarray = (0, 0, 0),
    up: tuple[float, float, float] = (0, 0, 1),
    min_offset: float = 0.1,
    max_cond: float = 1e12,
) -> tuple[np.ndarray, np.ndarray]:
    """The thesis's least-squares plane A1 x + A2 y + A3 z = -1 of every patch (Eq. 7-12), batched.

    With ``Psi`` the (n, 3) matrix of a patch's points relative to ``origin`` (Eq. 10) and ``Y = -1`` (Eq. 11),
    ``Theta = (Psi^T Psi)^-1 Psi^T Y`` (Eq. 12, written with the transposes the thesis's Eq. 12 drops) is solved
    from the moments with one batched ``np.linalg.solve``; the normal is ``Theta / |Theta|``.

    Eq. 8 assumes A4 != 0, i.e. the plane does not pass through the fitting origin. Fit relative to a point off
    the ground: the camera centre expressed in the points' frame (identical to fitting in the camera frame, since
    Eq. 12 is rotation-equivariant). A patch whose best plane passes within ``min_offset`` of ``origin``, or whose
    system is ill-conditioned, is flagged invalid rather than returned wrong.

    Parameters
    ----------
    points : (N, 3) float array
        Points in metres; non-finite points are ignored.
    patch_ids : (N,) integer array
        Patch of each point (negative = none).
    n_patches : int
    origin : 3-vector, keyword-only
        Fitting origin in the points' frame, metres (e.g. the camera position in the rover frame).
    up : 3-vector, keyword-only
        Normals are flipped so that ``normal . up >= 0``.
    min_offset : float, keyword-only
        Least distance in metres between ``origin`` and the patch's plane.
    max_cond : float, keyword-only
        Largest accepted condition number of ``Psi^T Psi``.

    Returns
    -------
    normals : (n_patches, 3) float64 array
        Unit normals; NaN where invalid.
    valid : (n_patches,) bool array
    """
    up_v = _unit(up, "up")
    origin_v = np.asarray(origin, dtype=np.float64)
    if origin_v.shape != (3,) or not np.isfinite(origin_v).all():
        raise ValueError(f"origin must be a finite 3-vector, got {origin}")
    if not min_offset >= 0:
        raise ValueError(f"min_offset must be >= 0 metres, got {min_offset}")
    if not max_cond > 1:
        raise ValueError(f"max_cond must be > 1, got {max_cond}")
    pts, ids, n = _prepare(points, patch_ids, n_patches)
    return _lsq(_moments(pts, ids, n, up_v), up_v, origin_v, min_offset, max_cond)


def ground_rotation(up: tuple[float, float, float] | np.ndarray = (0, 0, 1)) -> np.ndarray:
    """Rotation (3, 3) from the points' frame to the ground frame whose z axis is ``up``.

    The ground x axis is the input x axis projected onto the plane normal to ``up`` (the input y axis if x is
    parallel to ``up``); ground y = z x x. ``up = (0, 0, 1)`` gives the identity. Rows are the ground axes, so
    ``v_ground = R @ v``.
    """
    z = _unit(up, "up")
    x = np.array([1.0, 0.0, 0.0]) - z[0] * z
    if np.linalg.norm(x) < 1e-6:
        x = np.array([0.0, 1.0, 0.0]) - z[1] * z
    x /= np.linalg.norm(x)
    return np.stack([x, np.cross(z, x), z])


def range_features(
    points: np.ndarray,
    patch_ids: np.ndarray,
    n_patches: int,
    *,
    method: Literal["svd", "lsq"] = "svd",
    min_points: int = 10,
    up: tuple[float, float, float] = (0, 0, 1),
    origin: tuple[float, float, float] | np.ndarray = (0, 0, 0),
    min_offset: float = 0.1,
) -> RangeFeatures:
    """The range feature v = [azimuth, inclination, step height] of every patch (Eq. 13).

    With the unit normal ``(A1, A2, A3)`` oriented up and expressed in the ground frame
    (:func:`ground_rotation` of ``up``; the identity for z up):

    - azimuth ``alpha = arctan2(A1, A2)`` in radians, (-pi, pi] (the thesis's atan(A1/A2), full-quadrant; it is
      noise for a near-level patch);
    - inclination ``beta = arctan(A3 / sqrt(A1^2 + A2^2))`` in radians, [0, pi/2]; pi/2 for a level patch;
    - step height ``|z_max - z_min|`` in metres along ``up``.

    Parameters
    ----------
    points : (N, 3) float array
        Points in metres in a ground-aligned frame (the patches' frame); non-finite points are ignored.
        ``patches.patch_points(points_image, grid)`` gives this and ``patch_ids``.
    patch_ids : (N,) integer array
        Patch of each point (negative = none), ``< n_patches``.
    n_patches : int
    method : {"svd", "lsq"}, keyword-only
        Plane fit: :func:`fit_planes_svd` (default) or the thesis's :func:`fit_planes_lsq` relative to ``origin``.
    min_points : int, keyword-only
        Patches with fewer points are invalid (>= 3).
    up : 3-vector, keyword-only
        Up direction in the points' frame.
    origin, min_offset : keyword-only
        Passed to :func:`fit_planes_lsq` (``method="lsq"`` only): the camera position in the points' frame.

    Returns
    -------
    RangeFeatures
        ``features`` (n_patches, 3) float32, columns ``RANGE_FEATURE_NAMES``; NaN rows where invalid.

    Examples
    --------
    A 20 cm patch on the plane z = 0.1 x (25 points): the upward normal (-0.1, 0, 1) / |.| gives azimuth
    atan2(-0.0995, 0) = -pi/2, inclination atan(1 / 0.1) = 1.4711 rad (84.3 deg) and a step of 0.1 * 0.2 m:

    >>> import numpy as np
    >>> x, y = np.meshgrid(np.linspace(0.0, 0.2, 5), np.linspace(0.0, 0.2, 5))
    >>> points = np.column_stack([x.ravel(), y.ravel(), 0.1 * x.ravel()])
    >>> features = range_features(points, np.zeros(25, dtype=np.int64), 1)
    >>> print(np.round(features.features.astype(np.float64), 4))
    [[-1.5708  1.4711  0.02  ]]
    """
    up_v, origin_v = _check_fit(method, min_points, up, origin)
    pts, ids, n = _prepare(points, patch_ids, n_patches)
    return _from_moments(_moments(pts, ids, n, up_v), up_v, origin_v, method, min_points, min_offset)


def range_features_of_moments(
    count: np.ndarray,
    mean: np.ndarray,
    cov: np.ndarray,
    h_min: np.ndarray,
    h_max: np.ndarray,
    *,
    method: Literal["svd", "lsq"] = "svd",
    min_points: int = 10,
    up: tuple[float, float, float] = (0, 0, 1),
    origin: tuple[float, float, float] | np.ndarray = (0, 0, 0),
    min_offset: float = 0.1,
) -> RangeFeatures:
    """:func:`range_features` from the patches' moments, as :func:`pipeline.features.kernels.moments_by_id` and
    :func:`pipeline.features.patches.ground_patch_moments` give them (``h_min``, ``h_max`` along the same ``up``).

    Parameters
    ----------
    count : (n,) int64
    mean : (n, 3) float64
    cov : (n, 3, 3) float64
    h_min, h_max : (n,) float64
        Of the points along ``up``; the moments of empty patches are ignored (made NaN here, in place).
    method, min_points, up, origin, min_offset : keyword-only
        As :func:`range_features`.

    Returns
    -------
    RangeFeatures
    """
    up_v, origin_v = _check_fit(method, min_points, up, origin)
    m = _marked(count, mean, cov, h_min, h_max)
    return _from_moments(m, up_v, origin_v, method, min_points, min_offset)


def _check_fit(method: str, min_points: int, up, origin) -> tuple[np.ndarray, np.ndarray]:
    """Validate the plane-fit options; the unit ``up`` and the ``origin`` as float64 3-vectors."""
    if method not in ("svd", "lsq"):
        raise ValueError(f"method must be 'svd' or 'lsq', got {method!r}")
    if isinstance(min_points, bool) or not isinstance(min_points, int | np.integer) or min_points < 3:
        raise ValueError(f"min_points must be an int >= 3, got {min_points!r}")
    origin_v = np.asarray(origin, dtype=np.float64)
    if origin_v.shape != (3,) or not np.isfinite(origin_v).all():
        raise ValueError(f"origin must be a finite 3-vector, got {origin}")
    return _unit(up, "up"), origin_v


def _from_moments(
    m: PatchMoments, up_v: np.ndarray, origin_v: np.ndarray, method: str, min_points: int, min_offset: float
) -> RangeFeatures:
    """Eq. 13's features from the patch moments."""
    if method == "svd":
        _, normals, ok = _svd(m, up_v)
    else:
        normals, ok = _lsq(m, up_v, origin_v, min_offset, 1e12)
    ok = ok & (m.count >= min_points)
    g = normals @ ground_rotation(up_v).T
    feats = np.stack(
        [np.arctan2(g[:, 0], g[:, 1]), np.arctan2(g[:, 2], np.hypot(g[:, 0], g[:, 1])), m.z_max - m.z_min],
        axis=1,
    ).astype(np.float32)
    feats[~ok] = np.nan
    normals = np.where(ok[:, None], normals, np.nan)
    return RangeFeatures(feats, ok, normals, m.count, RANGE_FEATURE_NAMES, heights=m.mean @ up_v)


def extended_range_features(
    points: np.ndarray,
    patch_ids: np.ndarray,
    cells: np.ndarray,
    *,
    radius: int = 2,
    method: Literal["svd", "lsq"] = "svd",
    min_points: int = 10,
    up: tuple[float, float, float] = (0, 0, 1),
    origin: tuple[float, float, float] | np.ndarray = (0, 0, 0),
    min_offset: float = 0.1,
) -> RangeFeatures:
    """Eq. 13's features plus roughness, curvature and height above the local ground (issue 8's range options).

    - roughness ``sqrt(lambda_2)``: RMS distance of the patch's points to their plane (m), lambda_2 the smallest
      eigenvalue of M (Eq. 14);
    - curvature ``lambda_2 / (lambda_0 + lambda_1 + lambda_2)``: 0 for a plane, 1/3 for isotropic scatter;
    - height above ground: the centroid's height minus the lowest centroid height among the patches within
      ``radius`` cells (m): a rock stands above its neighbours, a slope does not (the step height sees both).

    Parameters
    ----------
    points, patch_ids : as :func:`range_features`
    cells : (n_patches, 2) int
        Ground-cell index of each patch (``PatchGrid.cells``); ``n_patches = len(cells)``.
    radius : int
        Neighbourhood half-width in cells.
    method, min_points, up, origin, min_offset
        As :func:`range_features`.

    Returns
    -------
    RangeFeatures
        ``features`` (n_patches, 6) float32, columns :data:`EXTENDED_RANGE_NAMES`; NaN rows where invalid.
    """
    cells = np.asarray(cells)
    up_v, origin_v = _check_fit(method, min_points, up, origin)
    pts, ids, n = _prepare(points, patch_ids, len(cells))
    m = _moments(pts, ids, n, up_v)  # one scatter pass for both feature sets
    return _extended(m, cells, radius, up_v, origin_v, method, min_points, min_offset)


def extended_range_features_of_moments(
    count: np.ndarray,
    mean: np.ndarray,
    cov: np.ndarray,
    h_min: np.ndarray,
    h_max: np.ndarray,
    cells: np.ndarray,
    *,
    radius: int = 2,
    method: Literal["svd", "lsq"] = "svd",
    min_points: int = 10,
    up: tuple[float, float, float] = (0, 0, 1),
    origin: tuple[float, float, float] | np.ndarray = (0, 0, 0),
    min_offset: float = 0.1,
) -> RangeFeatures:
    """:func:`extended_range_features` from the patches' moments (as :func:`range_features_of_moments` takes them)
    and their ``cells`` ((n, 2) int)."""
    cells = np.asarray(cells)
    if len(cells) != len(count):
        raise ValueError(f"cells must have one row per patch ({len(count)}), got {len(cells)}")
    up_v, origin_v = _check_fit(method, min_points, up, origin)
    m = _marked(count, mean, cov, h_min, h_max)
    return _extended(m, cells, radius, up_v, origin_v, method, min_points, min_offset)


def _extended(
    m: PatchMoments,
    cells: np.ndarray,
    radius: int,
    up_v: np.ndarray,
    origin_v: np.ndarray,
    method: str,
    min_points: int,
    min_offset: float,
) -> RangeFeatures:
    """The extended features of :func:`extended_range_features` from the moments."""
    base = _from_moments(m, up_v, origin_v, method, min_points, min_offset)
    w, _, _ = _svd(m, up_v)  # descending eigenvalues of M
    with np.errstate(invalid="ignore", divide="ignore"):
        roughness = np.sqrt(w[:, 2])
        curvature = w[:, 2] / w.sum(axis=1)
    above = base.heights - local_minimum(cells, base.heights, radius=radius)
    feats = np.column_stack([base.features, roughness, curvature, above]).astype(np.float32)
    feats[~base.valid] = np.nan
    return RangeFeatures(feats, base.valid, base.normals, base.counts, EXTENDED_RANGE_NAMES, heights=base.heights)


def local_minimum(cells: np.ndarray, values: np.ndarray, *, radius: int) -> np.ndarray:
    """Per cell, the smallest finite value among the cells within ``radius`` (a (2r+1)^2 window), itself included.

    Parameters
    ----------
    cells : (n, 2) int cell indices
    values : (n,) float, NaN = none
    radius : int

    Returns
    -------
    (n,) float64; NaN where the window holds no finite value.
    """
    if len(cells) == 0:
        return np.empty(0)
    lo = cells.min(axis=0)
    ij = cells - lo
    grid = np.full(tuple(ij.max(axis=0) + 1), np.inf)
    ok = np.isfinite(values)
    grid[ij[ok, 0], ij[ok, 1]] = values[ok]
    low = minimum_filter(grid, size=2 * radius + 1, mode="constant", cval=np.inf)[ij[:, 0], ij[:, 1]]
    return np.where(np.isfinite(low), low, np.nan)


def vandapel_hebert_features(
    points: np.ndarray,
    patch_ids: np.ndarray,
    n_patches: int,
    *,
    min_points: int = 10,
    up: tuple[float, float, float] = (0, 0, 1),
) -> RangeFeatures:
    """Vandapel-Hebert features of every patch (Eq. 14-16).

    The eigenvalues ``lambda_0 >= lambda_1 >= lambda_2`` of the covariance ``M = (1/N) sum (phi - phi_bar)
    (phi - phi_bar)^T`` (Eq. 14-15) give ``[point-ness, curve-ness, surface-ness] = [lambda_2, lambda_0 -
    lambda_1, lambda_1 - lambda_2]`` (Eq. 16), in square metres. Eigenvalues are invariant to the frame.

    Parameters
    ----------
    points : (N, 3) float array
        Points in metres; non-finite points are ignored.
    patch_ids : (N,) integer array
        Patch of each point (negative = none).
    n_patches : int
    min_points : int, keyword-only
        Patches with fewer points are invalid (>= 3).
    up : 3-vector, keyword-only
        Orientation of the returned normals (eigenvector of ``lambda_2``).

    Returns
    -------
    RangeFeatures
        ``features`` (n_patches, 3) float32, columns ``VH_FEATURE_NAMES``; NaN rows where fewer than
        ``min_points`` points.

    Examples
    --------
    Five points on a line along x, 10 cm apart: lambda_0 = (0.2^2 + 0.1^2 + 0 + 0.1^2 + 0.2^2) / 5 = 0.02 m^2 and
    lambda_1 = lambda_2 = 0, so the patch is all curve-ness:

    >>> import numpy as np
    >>> points = np.column_stack([np.arange(-2, 3) * 0.1, np.zeros(5), np.zeros(5)])
    >>> vh = vandapel_hebert_features(points, np.zeros(5, dtype=np.int64), 1, min_points=5)
    >>> print(vh.names, np.round(vh.features.astype(np.float64), 6))
    ('point_ness', 'curve_ness', 'surface_ness') [[0.   0.02 0.  ]]
    """
    if isinstance(min_points, bool) or not isinstance(min_points, int | np.integer) or min_points < 3:
        raise ValueError(f"min_points must be an int >= 3, got {min_points!r}")
    up_v = _unit(up, "up")
    pts, ids, n = _prepare(points, patch_ids, n_patches)
    m = _moments(pts, ids, n, up_v)
    w, normals, plane_ok = _svd(m, up_v)
    ok = m.count >= min_points
    feats = np.stack([w[:, 2], w[:, 0] - w[:, 1], w[:, 1] - w[:, 2]], axis=1).astype(np.float32)
    feats[~ok] = np.nan
    normals = np.where((ok & plane_ok)[:, None], normals, np.nan)
    return RangeFeatures(feats, ok, normals, m.count, VH_FEATURE_NAMES)
