"""Messages' arrays as Rerun shows them compactly: depth in millimetres as PNG, class ids, patch edges, map layers."""

from __future__ import annotations

from collections.abc import Sequence
from functools import lru_cache
from typing import Any

import cv2
import numpy as np
import pyarrow as pa
import rerun as rr
from rerun.components import ImageBufferBatch, ImageFormat, ImageFormatBatch, OpacityBatch
from rerun.encodings import ChannelDatatype

from pipeline.classes import UNKNOWN

__all__ = [
    "DEPTH_RANGE_M",
    "class_ids",
    "decimate",
    "depth_mm",
    "depth_png",
    "encoded_bytes",
    "media_type",
    "north_up",
    "number",
    "patch_codes",
    "patch_edges",
    "quaternion",
    "rotate",
    "rr_image",
    "segmentation_image",
]

DEPTH_RANGE_M = 8.0
"""Stereo depth shown from 0 to this range (``FeatureConfig.max_range``): beyond it the stereo is not trusted."""

PATCH, EDGE = 1, 2
"""Ids of :func:`patch_edges`: a pixel inside a patch, a pixel on a patch's border (0: in no patch)."""


def depth_mm(disparity: np.ndarray, f_times_baseline: float, max_range_m: float) -> np.ndarray:
    """(H, W) uint16 depth in millimetres Z = f T / d of a disparity image [px], 0 where the disparity is invalid
    or the depth beyond ``max_range_m`` (outliers of thousands of metres would stretch any colour scale)."""
    valid = np.isfinite(disparity) & (disparity > 0)
    depth = np.zeros(disparity.shape, dtype=np.float32)
    np.divide(np.float32(f_times_baseline), disparity, out=depth, where=valid)
    depth[depth > max_range_m] = 0.0
    return np.rint(1000.0 * depth).astype(np.uint16)


def depth_png(
    depth_mm_image: np.ndarray, *, max_range_m: float, step_mm: int = 10, colormap: str = "turbo"
) -> rr.EncodedDepthImage:
    """A uint16 millimetre depth image as a lossless 16-bit PNG of ``step_mm`` steps, shown on the fixed range
    0 .. ``max_range_m``.

    Centimetre steps are finer than stereo resolves (about 7 cm at 5 m for a 0.19 m baseline and 0.25 px of
    disparity error) and halve the PNG: 56 KB a 640x480 frame of the traverse in 12 ms (zlib level 1, run-length
    strategy), against 127 KB at millimetres and 614 KB raw. Every row takes libpng's "sub" filter (its difference
    from the left neighbour) instead of the best of five tried per row: the same size within 1 %, ~40 % less time
    (the half-size disparity of the traverse: 22.8 KB in 1.6 ms against 22.6 KB in 2.9 ms).
    """
    if step_mm > 1:
        depth_mm_image = (np.rint(depth_mm_image / step_mm) * step_mm).astype(np.uint16)
    params = [
        cv2.IMWRITE_PNG_COMPRESSION,
        1,
        cv2.IMWRITE_PNG_STRATEGY,
        cv2.IMWRITE_PNG_STRATEGY_RLE,
        cv2.IMWRITE_PNG_FILTER,
        cv2.IMWRITE_PNG_FILTER_SUB,
    ]
    ok, png = cv2.imencode(".png", depth_mm_image, params)
    if not ok:
        raise ValueError(f"depth image {depth_mm_image.dtype} {depth_mm_image.shape} could not be PNG-encoded")
    return rr.EncodedDepthImage(
        png.tobytes(), media_type="image/png", meter=1000.0, colormap=colormap, depth_range=(0.0, 1000.0 * max_range_m)
    )


def class_ids(values: np.ndarray) -> np.ndarray:
    """uint8 class ids of a float array of ids; NaN / out of range -> 255."""
    v = np.asarray(values, dtype=np.float32)
    ok = np.isfinite(v) & (v >= 0) & (v < UNKNOWN)
    out = np.full(v.shape, UNKNOWN, dtype=np.uint8)
    out[ok] = v[ok].astype(np.uint8)
    return out


def patch_edges(patch_ids: np.ndarray) -> np.ndarray:
    """(H, W) uint8 of a pixel -> patch id image: 0 in no patch, :data:`PATCH` inside one, :data:`EDGE` where the
    right or lower neighbour belongs to another patch (the patch grid drawn over the picture).

    OpenCV's comparisons and a table lookup (~0.3 ms a 640x480 image; numpy's boolean masks took ~1.7 ms)."""
    return patch_codes(patch_ids, _EDGE_CODES)


_EDGE_CODES = np.array([0, PATCH, 0, EDGE], dtype=np.uint8)  # (inside, on an edge) bits -> patch_edges' ids


def patch_codes(patch_ids: np.ndarray, codes: np.ndarray) -> np.ndarray:
    """(H, W) uint8 ``codes[inside + 2 * edge]`` of a pixel -> patch id image: ``codes`` (4,) uint8 of a pixel in no
    patch (0, 2), inside a patch (1) and on its edge (3: its right or lower neighbour is of another patch)."""
    ids = np.asarray(patch_ids)
    if ids.ndim != 2:
        raise ValueError(f"patch ids must be (H, W), got shape {ids.shape}")
    if ids.dtype not in (np.int32, np.int16, np.uint8, np.uint16, np.float32):  # the depths OpenCV compares
        ids = ids.astype(np.int32)
    if ids.size == 0:
        return np.zeros(ids.shape, np.uint8)
    bits = np.zeros(ids.shape, np.uint8)
    if ids.shape[1] > 1:
        cv2.bitwise_or(bits[:, :-1], cv2.compare(ids[:, :-1], ids[:, 1:], cv2.CMP_NE), dst=bits[:, :-1])
    if ids.shape[0] > 1:
        cv2.bitwise_or(bits[:-1], cv2.compare(ids[:-1], ids[1:], cv2.CMP_NE), dst=bits[:-1])
    bits &= 2  # 255 (differs from a neighbour) -> 2
    bits |= ids >= 0  # + 1 inside a patch: the index into codes
    table = np.zeros(256, np.uint8)
    table[:4] = codes
    return cv2.LUT(bits, table)


def decimate(points: np.ndarray, max_points: int) -> np.ndarray:
    """Every k-th row of ``points`` so that at most ``max_points`` remain (order kept, the whole cloud covered)."""
    step = max(1, -(-len(points) // max(1, max_points)))
    return points[::step]


def north_up(layer: np.ndarray) -> np.ndarray:
    """A world-indexed (nx, ny) map layer as an image with +x to the right and +y up (row 0 = largest y)."""
    return layer.T[::-1]


def quaternion(q: Any) -> list[float]:
    return [float(q.x), float(q.y), float(q.z), float(q.w)]


def rotate(q: Sequence[float], v: np.ndarray) -> np.ndarray:
    """``v`` rotated by the unit quaternion ``q`` = (x, y, z, w)."""
    x, y, z, w = q
    u = np.array([x, y, z])
    return v + 2.0 * np.cross(u, np.cross(u, v) + w * v)


def number(text: str) -> float | None:
    """A diagnostics value as a finite float, else None."""
    try:
        value = float(text)
    except (TypeError, ValueError):
        return None
    return value if np.isfinite(value) else None


def rr_image(pixels: np.ndarray, encoding: str) -> rr.Image:
    """An ``rr.Image`` of decoded pixels (RGB order already): mono, RGB, RGBA or a float/int scalar image."""
    if pixels.ndim == 2:
        return rr.Image(np.ascontiguousarray(pixels), color_model="L")
    channels = pixels.shape[2]
    if channels in (3, 4) and pixels.dtype in (np.uint8, np.uint16):
        return rr.Image(np.ascontiguousarray(pixels), color_model="RGB" if channels == 3 else "RGBA")
    if channels == 1:
        return rr.Image(np.ascontiguousarray(pixels[..., 0]), color_model="L")
    raise ValueError(f"image encoding {encoding!r} ({channels} channels) cannot be shown")


def encoded_bytes(topic: str, msg: Any) -> bytes:
    """A ``CompressedImage``'s JPEG / PNG bytes as they came (an empty one refused, naming ``topic``)."""
    data = np.asarray(msg.data, dtype=np.uint8)
    if data.size == 0:
        raise ValueError(f"{topic}: empty compressed image")
    return data.tobytes()


def media_type(topic: str, msg: Any) -> str:
    """The media type of a ``CompressedImage``'s format: ``image/jpeg`` or ``image/png`` (others refused)."""
    fmt = str(msg.format).lower()
    if "jpeg" in fmt or "jpg" in fmt:
        return "image/jpeg"
    if "png" in fmt:
        return "image/png"
    raise ValueError(f"{topic}: unsupported compressed format {msg.format!r} (png or jpeg)")


def segmentation_image(ids: np.ndarray, *, opacity: float | None = None) -> rr.SegmentationImage:
    """``rr.SegmentationImage(ids, opacity=opacity)`` of (H, W) uint8 class ids, the same arrow arrays built for less.

    ``rr.SegmentationImage`` copies the pixels twice and builds its ``ImageFormat`` and opacity arrays in Python on
    every call (~0.4 ms, whatever the size: a frame logs a dozen); here the pixels go to arrow as the array's own
    buffer (one copy when not contiguous) and the format and opacity arrays are made once per size and value.
    """
    ids = np.asarray(ids)
    if ids.ndim != 2 or ids.dtype != np.uint8:
        raise ValueError(f"segmentation ids must be (H, W) uint8, got {ids.dtype} {ids.shape}")
    pixels = pa.array(np.ascontiguousarray(ids).reshape(-1))
    buffer = pa.ListArray.from_arrays(
        pa.array([0, len(pixels)], pa.int32()), pixels, type=ImageBufferBatch._ARROW_DATATYPE
    )
    return rr.SegmentationImage.from_fields(
        buffer=buffer,
        format=_u8_format(ids.shape[1], ids.shape[0]),
        opacity=None if opacity is None else _opacity(float(opacity)),
    )


@lru_cache(maxsize=64)
def _u8_format(width: int, height: int) -> pa.Array:
    return ImageFormatBatch(ImageFormat(width=width, height=height, channel_datatype=ChannelDatatype.U8)).pa_array


@lru_cache(maxsize=64)
def _opacity(value: float) -> pa.Array:
    return OpacityBatch(value).pa_array
