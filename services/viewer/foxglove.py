"""The classes as Foxglove's panels draw them: class-id images, colour overlays and patch clouds (numpy in, numpy out).

What :mod:`services.nodes.ros_images` turns into standard messages:

* :func:`class_id_image`: a frame's patch labels painted through its pixel -> patch map (the features'
  ``patch_ids``, :func:`pipeline.features.patches.paint_patches`): (H, W) uint8 class ids, 255 where no patch;
* :func:`class_overlay`: the classes' colours (:func:`pipeline.classes.color_table`, as the Rerun view paints them)
  blended over the left picture with weight ``alpha``; pixels of no patch (or unknown class) keep the picture;
  :func:`patch_overlay` makes the same from the patch labels and the pixel -> patch map in one pass (what
  ``ros-images`` sends), at a pixel step and in either channel order;
* :func:`patch_cloud`: one point per patch at its ground cell centre with, per source (modality or fusion method),
  ``class_<source>`` (uint8, 255 unknown) and ``confidence_<source>`` (float32, NaN unknown): the structured array
  :func:`schemas.clouds.structured_cloud_msg` sends as a ``PointCloud2``. The float fields come first (x, y, z at
  0, 4, 8, then the confidences), the uint8 classes after them, the point padded to a multiple of 4 bytes.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from functools import lru_cache

import cv2
import numpy as np

from pipeline.classes import UNKNOWN, color_table
from pipeline.features.kernels import blend_by_id
from pipeline.features.patches import PatchGrid, paint_patches

__all__ = [
    "DEFAULT_ALPHA",
    "blend_table",
    "class_id_image",
    "class_overlay",
    "cloud_dtype",
    "patch_cloud",
    "patch_labels",
    "patch_overlay",
]

DEFAULT_ALPHA = 0.6
"""Weight of the class colour in an overlay: the class colours are those of the terrain itself (sand is
sand-coloured), so a faint overlay vanishes into the picture, and a full one hides it."""


def class_id_image(labels: np.ndarray, grid: PatchGrid) -> np.ndarray:
    """(H, W) uint8 class ids of a frame's patch labels painted through its pixel -> patch map.

    Parameters
    ----------
    labels : (n_patches,) integer array
        Class id per patch (``PatchClasses.labels``); 255 (or any id beyond 254) = unknown.
    grid : PatchGrid
        The frame's patches (``PatchFeatures``: ``ids`` (H, W), -1 = no patch).

    Returns
    -------
    (H, W) uint8
        The patch's class id in each of its pixels, 255 in pixels of no patch.

    Raises
    ------
    ValueError
        When ``labels`` has not one value per patch.
    """
    return paint_patches(patch_labels(labels, grid), grid)


def patch_labels(labels: np.ndarray, grid: PatchGrid) -> np.ndarray:
    """(n_patches,) uint8 class ids of a frame's patch labels: 255 for any id outside 0 .. 254.

    Raises
    ------
    ValueError
        When ``labels`` has not one value per patch.
    """
    ids = np.asarray(labels)
    if ids.ndim != 1 or ids.shape[0] != grid.n_patches:
        raise ValueError(f"labels must be ({grid.n_patches},) for the frame's patches, got shape {ids.shape}")
    if ids.dtype == np.uint8:  # as PatchClasses carry them: 0 .. 254 and 255 = unknown already
        return ids
    return np.where((ids >= 0) & (ids < UNKNOWN), ids, UNKNOWN).astype(np.uint8)


def class_overlay(
    left: np.ndarray, ids: np.ndarray, class_names: Sequence[str], *, alpha: float = DEFAULT_ALPHA
) -> np.ndarray:
    """The left picture with each classified pixel blended towards its class colour.

    Parameters
    ----------
    left : (H, W, 3) uint8
        RGB picture (rectified: the pixels of the patch ids).
    ids : (H, W) uint8
        Class ids (:func:`class_id_image`); 255 and ids beyond the classes keep the picture.
    class_names : sequence of str
        The classes of the ids, coloured by :func:`pipeline.classes.color_table`.
    alpha : float
        Weight of the class colour, 0 (the picture) .. 1 (the class colour alone).

    Returns
    -------
    (H, W, 3) uint8 RGB
        ``round((1 - alpha) left + alpha colour)`` where a pixel has a class, ``left`` elsewhere.

    Raises
    ------
    ValueError
        For a picture and ids of other shapes, or ``alpha`` outside 0 .. 1.
    """
    left = np.asarray(left)
    if left.dtype != np.uint8 or left.ndim != 3 or left.shape[2] != 3 or np.shape(ids) != left.shape[:2]:
        raise ValueError(
            f"left must be (H, W, 3) uint8 and ids (H, W) of the same size, got {left.dtype} "
            f"{left.shape} and {np.shape(ids)}"
        )
    if not 0.0 <= alpha <= 1.0:
        raise ValueError(f"alpha must be in 0 .. 1, got {alpha!r}")
    ids = np.ascontiguousarray(ids, dtype=np.uint8)
    left = np.ascontiguousarray(left)
    # table lookups and the blend in OpenCV: numpy's fancy indexing took 9 ms a 640x480 frame, these take 1; one
    # single-band LUT per colour band, merged: a third of the time of one three-band LUT, the same bytes
    colours = cv2.merge([cv2.LUT(ids, band) for band in _colour_bands(tuple(map(str, class_names)))])
    blended = cv2.addWeighted(left, 1.0 - alpha, colours, alpha, 0.0)
    cv2.copyTo(left, cv2.compare(ids, len(class_names), cv2.CMP_GE), blended)  # pixels of no class keep the picture
    return blended


def patch_overlay(
    picture: np.ndarray,
    patch_ids: np.ndarray,
    labels: np.ndarray,
    class_names: Sequence[str],
    *,
    alpha: float = DEFAULT_ALPHA,
    step: int = 1,
    bgr: bool = False,
) -> np.ndarray:
    """:func:`class_overlay` of a picture and its patches' labels, in one pass (:func:`blend_by_id`).

    The same pixels as ``class_overlay(picture, paint_by_id(patch_labels(labels, grid), patch_ids[::step,
    ::step], 255), class_names, alpha=alpha)`` (a test), without the (h, w) class-id image, the colour image and
    the blend's and the mask's passes: each pixel's band is read from :func:`blend_table`, which holds the blend
    of every class colour with every picture value (made once per class set).

    Parameters
    ----------
    picture : (h, w, 3) uint8
        The left picture at ``step`` (``h = ceil(H / step)``, ``w = ceil(W / step)``), RGB (or BGR with ``bgr``).
    patch_ids : (H, W) integer array
        The frame's pixel -> patch map (``PatchGrid.ids``, -1 = no patch).
    labels : (n_patches,) integer array
        Class id per patch (``PatchClasses.labels``); 255, ids outside 0 .. 254 and ids beyond the classes keep the
        picture.
    class_names : sequence of str
        The classes of the ids.
    alpha : float
        Weight of the class colour, 0 .. 1.
    step : int
        The picture's pixel step in ``patch_ids``.
    bgr : bool
        ``picture`` (and so the result) is in OpenCV's BGR order: what ``cv2.imdecode`` gives and
        ``cv2.imencode`` takes, so neither needs a conversion.

    Returns
    -------
    (h, w, 3) uint8
        In the picture's channel order.

    Raises
    ------
    ValueError
        For a picture that is not ``patch_ids`` at ``step``, or ``alpha`` outside 0 .. 1.
    """
    if not 0.0 <= alpha <= 1.0:
        raise ValueError(f"alpha must be in 0 .. 1, got {alpha!r}")
    ids = np.asarray(labels)
    if ids.dtype != np.uint8:
        ids = np.where((ids >= 0) & (ids < UNKNOWN), ids, UNKNOWN).astype(np.uint8)
    table = blend_table(tuple(map(str, class_names)), float(alpha), bool(bgr))
    return blend_by_id(picture, patch_ids, ids, table, step=step)


@lru_cache(maxsize=64)
def blend_table(class_names: tuple[str, ...], alpha: float, bgr: bool = False) -> np.ndarray:
    """(k, 3, 256) uint8: band ``b`` of a pixel of class ``c`` whose picture value is ``v`` in an overlay, for the
    k classes (:func:`pipeline.classes.color_table`; RGB bands, BGR with ``bgr``; read-only, made once per set).

    Made by ``cv2.addWeighted`` itself, as :func:`class_overlay` blends, so the two round alike.
    """
    ramp = np.arange(256, dtype=np.uint8)
    colours = color_table(class_names)[: len(class_names)].astype(np.uint8)
    if bgr:
        colours = colours[:, ::-1]
    table = np.empty((len(class_names), 3, 256), np.uint8)
    for c, colour in enumerate(colours):
        for b in range(3):
            flat = cv2.addWeighted(ramp, 1.0 - alpha, np.full(256, colour[b], np.uint8), alpha, 0.0)
            table[c, b] = flat.reshape(-1)
    table.flags.writeable = False
    return table


@lru_cache(maxsize=64)
def _colour_bands(class_names: tuple[str, ...]) -> tuple[np.ndarray, ...]:
    """The three (256,) uint8 bands of :func:`pipeline.classes.color_table`, made once per class set (read-only)."""
    table = color_table(class_names)
    bands = tuple(np.ascontiguousarray(table[:, band]) for band in range(3))
    for band in bands:
        band.flags.writeable = False
    return bands


def cloud_dtype(sources: Sequence[str]) -> np.dtype:
    """The point of :func:`patch_cloud`: x, y, z and ``confidence_<source>`` float32, then ``class_<source>``
    uint8 per source, padded to a multiple of 4 bytes (so every float32 is aligned).

    Raises
    ------
    ValueError
        For a repeated or empty source name.
    """
    if len(set(sources)) != len(sources) or not all(sources):
        raise ValueError(f"sources must be distinct non-empty names, got {list(sources)}")
    names = ["x", "y", "z", *(f"confidence_{s}" for s in sources), *(f"class_{s}" for s in sources)]
    formats = ["<f4"] * (3 + len(sources)) + ["u1"] * len(sources)
    offsets = [4 * i for i in range(3 + len(sources))]
    offsets += [offsets[-1] + 4 + i for i in range(len(sources))]
    itemsize = -(-(4 * (3 + len(sources)) + len(sources)) // 4) * 4
    return np.dtype({"names": names, "formats": formats, "offsets": offsets, "itemsize": itemsize})


def patch_cloud(
    centers: np.ndarray,
    results: Mapping[str, tuple[np.ndarray, np.ndarray] | None],
    *,
    sources: Sequence[str],
    z: float = 0.0,
) -> np.ndarray:
    """One point per patch at its cell centre, with each source's class and confidence.

    Parameters
    ----------
    centers : (n, 2) float array
        The patches' cell centres (x, y) [m] in the cloud's frame.
    results : mapping of str to (labels, confidence) or None
        Per source its (n,) class ids and (n,) confidences; a source missing (or None: it did not come, it
        abstained) gets class 255 and confidence NaN in every point.
    sources : sequence of str
        The sources of the cloud's fields, in field order (a fixed list: the fields stay the same every frame).
    z : float
        Height of every point [m] (the ground plane of the frame, where the map's GridMap lies).

    Returns
    -------
    (n,) structured array of :func:`cloud_dtype`

    Raises
    ------
    ValueError
        For results of another length than the patches, or of a source not in ``sources``.
    """
    xy = np.asarray(centers, dtype=np.float32)
    if xy.ndim != 2 or xy.shape[1] != 2:
        raise ValueError(f"centers must be (n, 2), got shape {xy.shape}")
    n = len(xy)
    if unknown := set(results) - set(sources):
        raise ValueError(f"results of {sorted(unknown)}, which are not among the sources {list(sources)}")
    points = np.zeros(n, dtype=cloud_dtype(sources))
    points["x"], points["y"], points["z"] = xy[:, 0], xy[:, 1], np.float32(z)
    for s in sources:
        got = results.get(s)
        labels, confidence = (np.full(n, UNKNOWN), np.full(n, np.nan)) if got is None else got
        labels, confidence = np.asarray(labels), np.asarray(confidence)
        if labels.shape != (n,) or confidence.shape != (n,):
            raise ValueError(f"{s}: labels {labels.shape} and confidence {confidence.shape} must be ({n},)")
        points[f"class_{s}"] = np.where((labels >= 0) & (labels < UNKNOWN), labels, UNKNOWN)
        points[f"confidence_{s}"] = confidence
    return points
