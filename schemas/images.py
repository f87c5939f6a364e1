"""numpy <-> ROS 2 image, compressed image, camera info and point cloud messages, zero-copy where possible.

``image_msg`` wraps a contiguous little-endian array's bytes without copying them, and ``image_array`` /
``pointcloud_array`` / ``field_array`` return views on a decoded message's buffer (so on the CDR payload
itself: see :func:`schemas.codec.decode`). Views on a payload received as ``bytes`` are read-only, and float
views may be unaligned in memory (CDR aligns a uint8[] blob to 1 byte); copy before writing or when a library
insists on aligned data (``np.require(a, requirements="AW")``).

Colour order is RGB throughout (as ROS ``rgb8``); OpenCV's BGR appears only inside the compressed-image
functions.
"""

from __future__ import annotations

import logging
import re
from collections.abc import Sequence
from typing import Any

import cv2
import numpy as np

from schemas.codec import header, msg_class, typename_of
from schemas.errors import DecodeError

log = logging.getLogger(__name__)

__all__ = [
    "camera_info_msg",
    "compressed_encodings",
    "compressed_image_array",
    "compressed_image_msg",
    "encoding_layout",
    "encoding_of",
    "field_array",
    "image_array",
    "image_msg",
    "pointcloud_array",
    "pointcloud_msg",
]

# named encodings of sensor_msgs/image_encodings.hpp: name -> (dtype, channels)
_NAMED: dict[str, tuple[str, int]] = {
    "mono8": ("u1", 1),
    "mono16": ("u2", 1),
    "rgb8": ("u1", 3),
    "bgr8": ("u1", 3),
    "rgba8": ("u1", 4),
    "bgra8": ("u1", 4),
    "rgb16": ("u2", 3),
    "bgr16": ("u2", 3),
    "rgba16": ("u2", 4),
    "bgra16": ("u2", 4),
    # Bayer mosaics: one sample a pixel, the pattern names the top-left 2x2 block row by row
    **{
        f"bayer_{p}{bits}": ("u1" if bits == 8 else "u2", 1)
        for p in ("rggb", "bggr", "gbrg", "grbg")
        for bits in (8, 16)
    },
    # YUV 4:2:2, 2 bytes a pixel (chroma shared by pixel pairs): yuv422 is UYVY (as cv_bridge), yuv422_yuy2 YUYV
    "yuv422": ("u1", 2),
    "uyvy": ("u1", 2),
    "yuv422_yuy2": ("u1", 2),
    "yuyv": ("u1", 2),
}
_GENERIC = re.compile(r"^(8U|8S|16U|16S|32S|32F|64F)C(\d+)$")
_GENERIC_DTYPE = {"8U": "u1", "8S": "i1", "16U": "u2", "16S": "i2", "32S": "i4", "32F": "f4", "64F": "f8"}
_DTYPE_GENERIC = {v: k for k, v in _GENERIC_DTYPE.items()}
_BGR = {"bgr8", "bgr16"}
_BGRA = {"bgra8", "bgra16"}

_IMAGE = "sensor_msgs/msg/Image"
_COMPRESSED = "sensor_msgs/msg/CompressedImage"
_CAMERA_INFO = "sensor_msgs/msg/CameraInfo"
_CLOUD = "sensor_msgs/msg/PointCloud2"
_FLOAT32 = 7  # sensor_msgs/PointField.FLOAT32


def _parse_encoding(encoding: str) -> tuple[np.dtype, int] | None:
    """(base little-endian dtype, channels) of a ROS image encoding, or None if unsupported."""
    if encoding in _NAMED:
        code, channels = _NAMED[encoding]
        return np.dtype("<" + code), channels
    m = _GENERIC.match(encoding)
    if m and 1 <= int(m.group(2)) <= 512:
        return np.dtype("<" + _GENERIC_DTYPE[m.group(1)]), int(m.group(2))
    return None


def encoding_layout(encoding: str) -> tuple[np.dtype, int] | None:
    """How :func:`image_array` stores a pixel of a ROS image ``encoding``: (dtype, channels), None if unknown.

    The named encodings of ``sensor_msgs/image_encodings`` (``mono8`` ... ``bgra16``; ``bayer_<pattern>8|16``:
    uint8/uint16 x 1; ``yuv422``/``uyvy``/``yuv422_yuy2``/``yuyv``: uint8 x 2, the byte pair of each pixel) and
    the generic ``<depth><type>C<n>`` (``32FC1``, ``16UC3`` ...). The dtype is little endian (``is_bigendian``
    data is converted by :func:`image_array`).
    """
    return _parse_encoding(str(encoding))


def encoding_of(array: np.ndarray) -> str:
    """The ROS image encoding :func:`image_msg` infers for ``array``.

    uint8: (H, W) ``mono8``, (H, W, 3) ``rgb8``, (H, W, 4) ``rgba8``; uint16 (H, W) ``mono16``; otherwise the
    generic ``<depth><type>C<channels>`` (``32FC1``, ``32FC3``, ``16UC3``, ``32SC1``, ``64FC1`` ...).
    """
    arr = np.asarray(array)
    if arr.ndim not in (2, 3):
        raise ValueError(f"image array must be (H, W) or (H, W, C), got shape {arr.shape}")
    channels = 1 if arr.ndim == 2 else arr.shape[2]
    code = arr.dtype.str[1:]
    if code not in _DTYPE_GENERIC or channels < 1:
        raise ValueError(f"image array dtype {arr.dtype} with {channels} channels has no ROS encoding")
    if code == "u1" and arr.ndim == 2:
        return "mono8"
    if code == "u1" and channels in (3, 4):
        return "rgb8" if channels == 3 else "rgba8"
    if code == "u2" and arr.ndim == 2:
        return "mono16"
    return f"{_DTYPE_GENERIC[code]}C{channels}"


def _little_endian_contiguous(arr: np.ndarray) -> np.ndarray:
    if arr.dtype.byteorder == ">" or (arr.dtype.byteorder == "=" and np.little_endian is False):
        arr = arr.astype(arr.dtype.newbyteorder("<"))
    return np.ascontiguousarray(arr)


def image_msg(array: np.ndarray, *, encoding: str | None = None, stamp_ns: int, frame_id: str) -> Any:
    """A ``sensor_msgs/msg/Image`` holding ``array``'s pixels.

    Parameters
    ----------
    array : (H, W) or (H, W, C) array
        uint8 (H, W, 3) RGB (``rgb8``), uint8 (H, W) (``mono8``), uint16 (H, W) (``mono16``), float32 (H, W)
        (``32FC1``), float32 (H, W, C) (``32FC<C>``), and any other combination of :func:`encoding_of`.
    encoding : str, optional
        ROS encoding; inferred by :func:`encoding_of` when omitted. Must agree with the dtype and channel count
        (e.g. ``"bgr8"`` for a uint8 (H, W, 3) array already in BGR order, ``"16UC1"`` for depth in mm).
    stamp_ns : int
        Header stamp [ns] (the camera's time).
    frame_id : str
        Header frame, e.g. ``"left_camera_optical_frame"``.

    Returns
    -------
    sensor_msgs/msg/Image
        ``is_bigendian = 0``, ``step = W * C * itemsize``. ``data`` is a uint8 view on ``array`` when it is
        C-contiguous and little endian (no copy), else on a contiguous little-endian copy.
    """
    arr = np.asarray(array)
    inferred = encoding_of(arr)
    if encoding is None:
        encoding = inferred
    parsed = _parse_encoding(encoding)
    if parsed is None:
        raise ValueError(f"encoding {encoding!r} is not a supported ROS image encoding")
    dtype, channels = parsed
    got_channels = 1 if arr.ndim == 2 else arr.shape[2]
    if arr.dtype.str[1:] != dtype.str[1:] or got_channels != channels:
        raise ValueError(
            f"encoding {encoding!r} needs {dtype.name} with {channels} channel(s); array is {arr.dtype} "
            f"with shape {arr.shape}"
        )
    arr = _little_endian_contiguous(arr)
    height, width = arr.shape[:2]
    return msg_class(_IMAGE)(
        header=header(stamp_ns, frame_id),
        height=height,
        width=width,
        encoding=encoding,
        is_bigendian=0,
        step=width * channels * dtype.itemsize,
        data=arr.reshape(-1).view(np.uint8),
    )


def _bytes_of(msg: Any, schema: str, topic: str | None) -> np.ndarray:
    data = msg.data
    if isinstance(data, np.ndarray):
        if data.dtype != np.uint8 or data.ndim != 1:
            raise DecodeError(
                f"data must be a 1-D uint8 array, got {data.dtype} {data.shape}",
                schema=schema,
                topic=topic,
                field="data",
            )
        return data
    if isinstance(data, bytes | bytearray | memoryview):
        return np.frombuffer(data, dtype=np.uint8)
    raise DecodeError(
        f"data must be bytes or a uint8 array, got {type(data).__name__}", schema=schema, topic=topic, field="data"
    )


def image_array(msg: Any, *, topic: str | None = None, rgb: bool = True) -> np.ndarray:
    """The pixels of a ``sensor_msgs/msg/Image`` as an array view on ``msg.data``.

    Parameters
    ----------
    msg : sensor_msgs/msg/Image
        Any encoding of ``encoding_of`` plus ``bgr8``/``bgra8``/``rgb16``/``bgr16``/..., ``<d><t>C<n>``, the Bayer
        mosaics ``bayer_<pattern>8|16`` (as stored: (H, W) uint8/uint16, not demosaiced) and YUV 4:2:2
        (``yuv422`` = ``uyvy``, ``yuv422_yuy2`` = ``yuyv``: (H, W, 2) uint8, each pixel's byte pair as stored):
        :func:`encoding_layout`.
    topic : str, optional
        For error messages.
    rgb : bool, keyword-only
        Return ``bgr*`` images in RGB(A) order: ``bgr8``/``bgr16`` as a channel-reversed view (negative
        channel stride, no copy), ``bgra*`` as a reordered copy. False returns the stored channel order.

    Returns
    -------
    (H, W) or (H, W, C) array
        dtype from the encoding (uint8, uint16, float32 ...); single-channel encodings give (H, W). A view on
        ``msg.data`` (padded rows, ``step`` > W * C * itemsize, give a strided view), except for big-endian
        multi-byte data, which is converted to a native copy.

    Raises
    ------
    DecodeError
        Naming the field: an unsupported ``encoding``, a ``step`` shorter than a row, ``data`` whose size is
        not ``step * height``.
    """
    schema = typename_of(msg)
    parsed = _parse_encoding(msg.encoding)
    if parsed is None:
        raise DecodeError(f"unsupported encoding {msg.encoding!r}", schema=schema, topic=topic, field="encoding")
    dtype, channels = parsed
    height, width, step = int(msg.height), int(msg.width), int(msg.step)
    row = width * channels * dtype.itemsize
    if step < row:
        raise DecodeError(
            f"step {step} is shorter than a row of {width} x {channels} x {dtype.itemsize} bytes",
            schema=schema,
            topic=topic,
            field="step",
        )
    data = _bytes_of(msg, schema, topic)
    if data.size != step * height:
        raise DecodeError(
            f"data holds {data.size} bytes, expected step x height = {step} x {height}",
            schema=schema,
            topic=topic,
            field="data",
        )
    if msg.is_bigendian and dtype.itemsize > 1:
        dtype = dtype.newbyteorder(">")
    rows = data.reshape(height, step)
    if step != row:
        rows = rows[:, :row]
    pixels = rows.view(dtype)
    pixels = pixels.reshape(height, width) if channels == 1 else pixels.reshape(height, width, channels)
    if dtype.byteorder == ">":
        pixels = pixels.astype(dtype.newbyteorder("="))
    if rgb and msg.encoding in _BGR:
        pixels = pixels[..., ::-1]
    elif rgb and msg.encoding in _BGRA:
        pixels = pixels[..., [2, 1, 0, 3]]
    return pixels


# ---------------------------------------------------------------------------------------------------------------
# compressed images


def compressed_image_msg(
    array: np.ndarray, *, fmt: str = "png", quality: int = 90, stamp_ns: int, frame_id: str, bgr: bool = False
) -> Any:
    """A ``sensor_msgs/msg/CompressedImage`` of ``array`` (``cv2.imencode``).

    Parameters
    ----------
    array : (H, W) or (H, W, 3|4) array
        uint8 mono (``mono8``), RGB (``rgb8``) or RGBA (``rgba8``, PNG only); uint16 (H, W) (``mono16``, PNG
        only: e.g. depth in millimetres, stored exactly as 16-bit PNG).
    fmt : {"png", "jpeg"}
        Compression.
    quality : int
        JPEG quality 1..100 (ignored for PNG).
    stamp_ns, frame_id
        Header.
    bgr : bool
        A (H, W, 3) ``array`` is in OpenCV's BGR order already (``cv2.imdecode``'s): compressed as it is, with no
        conversion; the message is the one of its RGB twin (``"rgb8; ... compressed bgr8"``).

    Returns
    -------
    sensor_msgs/msg/CompressedImage
        ``format`` follows image_transport: ``"<encoding>; <fmt> compressed <stored>"``, e.g.
        ``"rgb8; jpeg compressed bgr8"``, ``"mono16; png compressed mono16"``.
    """
    fmt = fmt.lower()
    if fmt == "jpg":
        fmt = "jpeg"
    if fmt not in ("png", "jpeg"):
        raise ValueError(f"fmt must be 'png' or 'jpeg', got {fmt!r}")
    if isinstance(quality, bool) or not isinstance(quality, int | np.integer) or not 1 <= quality <= 100:
        raise ValueError(f"quality must be an int in 1..100, got {quality!r}")
    arr = np.asarray(array)
    encoding = encoding_of(arr)
    if encoding not in ("mono8", "rgb8", "rgba8", "mono16"):
        raise ValueError(f"compressed images take mono8, rgb8, rgba8 or mono16 arrays, got {encoding} ({arr.dtype})")
    if fmt == "jpeg" and encoding in ("mono16", "rgba8"):
        raise ValueError(f"JPEG cannot hold {encoding}; use fmt='png'")
    if encoding == "rgb8":
        stored, img = "bgr8", arr if bgr else cv2.cvtColor(arr, cv2.COLOR_RGB2BGR)
    elif encoding == "rgba8":
        stored, img = "bgra8", cv2.cvtColor(arr, cv2.COLOR_RGBA2BGRA)
    else:
        stored, img = encoding, arr
    params = [cv2.IMWRITE_JPEG_QUALITY, int(quality)] if fmt == "jpeg" else []
    ok, buf = cv2.imencode(".jpg" if fmt == "jpeg" else ".png", img, params)
    if not ok:  # pragma: no cover - OpenCV refuses only invalid inputs, checked above
        raise ValueError(f"cv2.imencode failed for a {encoding} {arr.shape} image as {fmt}")
    return msg_class(_COMPRESSED)(
        header=header(stamp_ns, frame_id),
        format=f"{encoding}; {fmt} compressed {stored}",
        data=buf.reshape(-1),
    )


def compressed_encodings(fmt: str) -> tuple[str, str]:
    """The encodings an image_transport ``CompressedImage.format`` names: (the image's, the one compressed).

    ``"rgb8; jpeg compressed bgr8"`` gives ``("rgb8", "bgr8")``, ``"bayer_rggb8; jpeg compressed bgr8"``
    ``("bayer_rggb8", "bgr8")`` (the mosaic was demosaiced before compression), ``"16UC1; compressedDepth png"``
    ``("16UC1", "")``, a plain ``"jpeg"`` / ``"png"`` ``("", "")``: an empty string where the format says nothing.
    """
    text = str(fmt)
    if ";" not in text:
        return "", ""
    original, rest = (part.strip() for part in text.split(";", 1))
    words = rest.split()
    lowered = [w.lower() for w in words]
    stored = words[lowered.index("compressed") + 1] if "compressed" in lowered[:-1] else ""
    return original, stored


def _stores_mosaic_or_yuv(encoding: str) -> bool:
    return encoding.startswith("bayer_") or encoding in ("yuv422", "uyvy", "yuv422_yuy2", "yuyv")


def compressed_image_array(msg: Any, *, topic: str | None = None) -> np.ndarray:
    """Decode a ``sensor_msgs/msg/CompressedImage`` (``cv2.imdecode``) to a new array.

    Returns
    -------
    (H, W) or (H, W, 3|4) array
        uint8 mono, RGB or RGBA (colour images always in RGB order), or uint16 (H, W) or (H, W, 3|4) for 16-bit
        PNG. Also reads the plain ``"jpeg"`` / ``"png"`` formats and compressed_depth_image_transport's
        ``"16UC1; compressedDepth png"``. A Bayer image compressed as its mosaic decodes to that (H, W) mosaic;
        :func:`compressed_encodings` says which.

    Raises
    ------
    DecodeError
        An unknown ``format`` or ``data`` that OpenCV cannot decode, or a result that contradicts the encoding
        ``format`` says was compressed (``... compressed <encoding>``; else the image's own encoding, unless that
        is a Bayer or YUV one, which may be compressed as the mosaic or as colour).
    """
    schema = typename_of(msg)
    fmt = str(msg.format)
    lower = fmt.lower()
    data = _bytes_of(msg, schema, topic)
    original, stored = compressed_encodings(fmt)
    if "compresseddepth" in lower:
        if original not in ("16UC1", "mono16") or "png" not in lower:
            raise DecodeError(
                f"unsupported compressedDepth format {fmt!r} (only 16UC1 png)",
                schema=schema,
                topic=topic,
                field="format",
            )
        data = data[12:]  # compressed_depth_image_transport's ConfigHeader (format, depthQuantA, depthQuantB)
    elif not any(word in lower for word in ("png", "jpeg", "jpg")):
        raise DecodeError(f"unsupported format {fmt!r} (png or jpeg)", schema=schema, topic=topic, field="format")
    img = cv2.imdecode(data, cv2.IMREAD_UNCHANGED) if data.size else None
    if img is None:
        raise DecodeError(
            f"OpenCV cannot decode {data.size} bytes as {fmt!r}", schema=schema, topic=topic, field="data"
        )
    if img.ndim == 3 and img.shape[2] == 3:
        img = cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
    elif img.ndim == 3 and img.shape[2] == 4:
        img = cv2.cvtColor(img, cv2.COLOR_BGRA2RGBA)
    said = stored or ("" if _stores_mosaic_or_yuv(original) else original)
    parsed = _parse_encoding(said) if said else None
    if parsed is not None:
        dtype, channels = parsed
        got = 1 if img.ndim == 2 else img.shape[2]
        if img.dtype.str[1:] != dtype.str[1:] or got != channels:
            raise DecodeError(
                f"format says {said} but the image decodes to {img.dtype} with {got} channel(s)",
                schema=schema,
                topic=topic,
                field="format",
            )
    return img


# ---------------------------------------------------------------------------------------------------------------
# camera info


def camera_info_msg(
    *,
    width: int,
    height: int,
    k: np.ndarray,
    d: Sequence[float] = (),
    stamp_ns: int,
    frame_id: str,
    p: np.ndarray | None = None,
    r: np.ndarray | None = None,
) -> Any:
    """A ``sensor_msgs/msg/CameraInfo`` of plain numbers (``services.io.camera_info`` builds one from a camera).

    Parameters
    ----------
    width, height : int
        Image size [px].
    k : (3, 3) array
        Camera matrix.
    d : sequence of float
        OpenCV distortion coefficients, written as given (``plumb_bob`` for up to 5 coefficients,
        ``rational_polynomial`` for 8 or more); zeros(5) when empty.
    stamp_ns, frame_id
        Header.
    p : (3, 4) array, optional
        Rectified projection (e.g. ``Rectification.P1``/``P2``); default ``[k | 0]``.
    r : (3, 3) array, optional
        Rectification rotation; default identity.

    Raises
    ------
    ValueError
        When ``k``, ``p`` or ``r`` is not a finite matrix of its shape.
    """
    k = np.asarray(k, dtype=np.float64)
    if k.shape != (3, 3) or not np.all(np.isfinite(k)):
        raise ValueError(f"K must be a finite (3, 3) matrix, got shape {k.shape}")
    p = np.hstack((k, np.zeros((3, 1)))) if p is None else np.asarray(p, dtype=np.float64)
    r = np.eye(3) if r is None else np.asarray(r, dtype=np.float64)
    if p.shape != (3, 4) or not np.all(np.isfinite(p)):
        raise ValueError(f"P must be a finite (3, 4) matrix, got shape {p.shape}")
    if r.shape != (3, 3) or not np.all(np.isfinite(r)):
        raise ValueError(f"R must be a finite (3, 3) matrix, got shape {r.shape}")
    d = np.asarray(d, dtype=np.float64).ravel()
    if d.size == 0:
        d = np.zeros(5)
    roi = msg_class("sensor_msgs/msg/RegionOfInterest")(x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)
    return msg_class(_CAMERA_INFO)(
        header=header(stamp_ns, frame_id),
        height=int(height),
        width=int(width),
        distortion_model="plumb_bob" if d.size <= 5 else "rational_polynomial",
        d=d,
        k=k.reshape(-1).copy(),
        r=r.reshape(-1).copy(),
        p=p.reshape(-1).copy(),
        binning_x=0,
        binning_y=0,
        roi=roi,
    )


# ---------------------------------------------------------------------------------------------------------------
# point clouds


def pointcloud_msg(points: np.ndarray, *, stamp_ns: int, frame_id: str, fields: Sequence[str] = ("x", "y", "z")) -> Any:
    """A ``sensor_msgs/msg/PointCloud2`` of float32 points.

    Parameters
    ----------
    points : (N, C) or (H, W, C) array
        One float32 value per field and point [m for x, y, z]; NaN for missing points. An (H, W, C) array
        gives an organised cloud (height H, width W). Non-float32 input is converted (a copy).
    stamp_ns, frame_id
        Header.
    fields : sequence of str
        The C field names, each a FLOAT32 PointField at offset 4 i.

    Returns
    -------
    sensor_msgs/msg/PointCloud2
        ``point_step = 4 C``, little endian, ``is_dense`` when every value is finite; ``data`` a uint8 view on
        the (contiguous float32) points.
    """
    names = list(fields)
    if not names or len(set(names)) != len(names) or not all(isinstance(n, str) and n for n in names):
        raise ValueError(f"fields must be distinct non-empty names, got {fields!r}")
    pts = np.asarray(points)
    if pts.ndim not in (2, 3) or pts.shape[-1] != len(names):
        raise ValueError(f"points must be (N, {len(names)}) or (H, W, {len(names)}), got shape {pts.shape}")
    pts = _little_endian_contiguous(pts.astype(np.float32, copy=False))
    height, width = (1, pts.shape[0]) if pts.ndim == 2 else pts.shape[:2]
    field = msg_class("sensor_msgs/msg/PointField")
    step = 4 * len(names)
    return msg_class(_CLOUD)(
        header=header(stamp_ns, frame_id),
        height=height,
        width=width,
        fields=[field(name=n, offset=4 * i, datatype=_FLOAT32, count=1) for i, n in enumerate(names)],
        is_bigendian=False,
        point_step=step,
        row_step=step * width,
        data=pts.reshape(-1).view(np.uint8),
        is_dense=bool(np.isfinite(pts).all()),
    )


def pointcloud_array(
    msg: Any, *, fields: Sequence[str] = ("x", "y", "z"), organized: bool = False, topic: str | None = None
) -> np.ndarray:
    """The float32 ``fields`` of a ``sensor_msgs/msg/PointCloud2`` as a strided view on ``msg.data``.

    Parameters
    ----------
    msg : sensor_msgs/msg/PointCloud2
        Each requested field must be a single FLOAT32; other fields (rgb, intensity ...) may sit in between.
    fields : sequence of str
        Fields to return, in this order.
    organized : bool, keyword-only
        Return (H, W, C) instead of (N = H W, C).
    topic : str, optional
        For error messages.

    Returns
    -------
    (N, C) or (H, W, C) float32
        A view (no copy) when the fields sit at evenly spaced offsets (x, y, z at 0, 4, 8 as usual) and
        rows are unpadded, else a copy. Big-endian clouds are converted (a copy).
    """
    schema = typename_of(msg)
    by_name = {f.name: f for f in msg.fields}
    offsets = []
    for name in fields:
        f = by_name.get(name)
        if f is None:
            raise DecodeError(f"no field {name!r} (has {sorted(by_name)})", schema=schema, topic=topic, field="fields")
        if f.datatype != _FLOAT32 or f.count != 1:
            raise DecodeError(
                f"field {name!r} is datatype {f.datatype} x {f.count}, expected FLOAT32 x 1",
                schema=schema,
                topic=topic,
                field="fields",
            )
        if f.offset + 4 > msg.point_step:
            raise DecodeError(
                f"field {name!r} at offset {f.offset} lies beyond point_step {msg.point_step}",
                schema=schema,
                topic=topic,
                field="point_step",
            )
        offsets.append(int(f.offset))
    height, width = int(msg.height), int(msg.width)
    point_step, row_step = int(msg.point_step), int(msg.row_step)
    if row_step < point_step * width:
        raise DecodeError(
            f"row_step {row_step} < point_step {point_step} x width {width}",
            schema=schema,
            topic=topic,
            field="row_step",
        )
    data = _bytes_of(msg, schema, topic)
    if data.size != row_step * height:
        raise DecodeError(
            f"data holds {data.size} bytes, expected row_step x height = {row_step} x {height}",
            schema=schema,
            topic=topic,
            field="data",
        )
    dtype = np.dtype(">f4" if msg.is_bigendian else "<f4")
    c = len(offsets)
    if height * width == 0:
        out = np.empty((height, width, c), dtype=np.float32)
    else:
        spacing = offsets[1] - offsets[0] if c > 1 else 4
        if all(b - a == spacing for a, b in zip(offsets, offsets[1:], strict=False)) and spacing != 0:
            out = np.ndarray(
                (height, width, c), dtype=dtype, buffer=data, offset=offsets[0], strides=(row_step, point_step, spacing)
            )
        else:
            out = np.stack(
                [
                    np.ndarray((height, width), dtype=dtype, buffer=data, offset=o, strides=(row_step, point_step))
                    for o in offsets
                ],
                axis=-1,
            )
        if dtype.byteorder == ">":
            out = out.astype(np.float32)
    return out if organized else out.reshape(height * width, c)


# ---------------------------------------------------------------------------------------------------------------
# flat per-patch arrays


def field_array(
    msg: Any, name: str, *, columns: int | None = None, rows: int | None = None, topic: str | None = None
) -> np.ndarray:
    """A flat numeric field of a terrain message as an (n, columns) view (e.g. ``PatchClasses.posteriors``).

    Parameters
    ----------
    msg : message
        E.g. ``terrain_msgs/msg/PatchClasses``, ``PatchFeatures``, ``MapCells``.
    name : str
        Field name, e.g. ``"posteriors"``, ``"cells"``, ``"range_features"``.
    columns : int, optional
        Values per row (k = ``len(msg.class_names)`` for posteriors, 2 for cells ...); None returns the flat
        (n,) array.
    rows : int, optional
        Expected rows; default ``msg.n_patches`` or ``msg.n_cells`` when the message has one.
    topic : str, optional
        For error messages.

    Returns
    -------
    (n, columns) or (n,) array
        A view on the field (reshape, no copy).

    Raises
    ------
    DecodeError
        Naming the field when it is missing, not a numeric array, or its size is not rows x columns.
    """
    schema = typename_of(msg)
    if not hasattr(msg, name):
        raise DecodeError(f"no field {name!r}", schema=schema, topic=topic, field=name)
    values = getattr(msg, name)
    if not isinstance(values, np.ndarray) or values.ndim != 1:
        raise DecodeError(f"not a 1-D numeric array ({type(values).__name__})", schema=schema, topic=topic, field=name)
    if rows is None:
        for count in ("n_patches", "n_cells"):
            if hasattr(msg, count):
                rows = int(getattr(msg, count))
                break
    if columns is not None and (isinstance(columns, bool) or not isinstance(columns, int) or columns < 1):
        raise ValueError(f"columns must be a positive int, got {columns!r}")
    per_row = 1 if columns is None else columns
    if rows is not None and values.size != rows * per_row:
        raise DecodeError(
            f"holds {values.size} values, expected {rows} x {per_row}", schema=schema, topic=topic, field=name
        )
    if values.size % per_row:
        raise DecodeError(
            f"holds {values.size} values, not a multiple of {per_row} columns", schema=schema, topic=topic, field=name
        )
    return values if columns is None else values.reshape(-1, columns)
