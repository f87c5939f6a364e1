"""Tests of schemas.images: numpy <-> Image / CompressedImage / CameraInfo / PointCloud2, zero-copy views."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from schemas import images
from schemas.codec import decode, encode, make, stamp_ns
from schemas.errors import DecodeError

STAMP = 1_234_567_890_123_456_789
IMAGE = "sensor_msgs/msg/Image"


def rng(seed: int = 0) -> np.random.Generator:
    return np.random.default_rng(seed)


def through_cdr(msg):
    """Encode and decode; return the decoded message and the payload's bytes as a uint8 array."""
    data = encode(msg)
    return decode(data, msg.__msgtype__), np.frombuffer(data, dtype=np.uint8)


# ---------------------------------------------------------------------------------------------------------------
# Image


@pytest.mark.parametrize(
    ("array", "encoding", "step"),
    [
        (rng(1).integers(0, 256, size=(480, 640, 3), dtype=np.uint8), "rgb8", 1920),
        (rng(2).integers(0, 256, size=(7, 9), dtype=np.uint8), "mono8", 9),
        (rng(3).integers(0, 65536, size=(7, 9), dtype=np.uint16), "mono16", 18),
        (rng(4).normal(size=(7, 9)).astype(np.float32), "32FC1", 36),
        (rng(5).normal(size=(7, 9, 3)).astype(np.float32), "32FC3", 108),
        (rng(6).dirichlet(np.ones(5), size=(7, 9)).astype(np.float32), "32FC5", 180),
        (rng(7).integers(-1, 100, size=(7, 9)).astype(np.int32), "32SC1", 36),
        (rng(8).integers(0, 256, size=(7, 9, 4), dtype=np.uint8), "rgba8", 36),
        (rng(9).normal(size=(7, 9)), "64FC1", 72),
    ],
    ids=lambda v: v if isinstance(v, str) else None,
)
def test_image_round_trip_zero_copy(array, encoding, step):
    msg = images.image_msg(array, stamp_ns=STAMP, frame_id="left_camera_optical_frame")
    assert (msg.encoding, msg.step, msg.height, msg.width, msg.is_bigendian) == (encoding, step, *array.shape[:2], 0)
    assert np.shares_memory(msg.data, array)  # encode side: no copy of the pixels
    assert stamp_ns(msg) == STAMP and msg.header.frame_id == "left_camera_optical_frame"
    back, payload = through_cdr(msg)
    out = images.image_array(back)
    assert out.dtype == array.dtype and out.shape == array.shape
    np.testing.assert_array_equal(out, array)
    assert np.shares_memory(out, payload)  # decode side: a view on the CDR payload


def test_image_explicit_encoding_and_mismatch():
    depth_mm = rng().integers(0, 10_000, size=(4, 6)).astype(np.uint16)
    msg = images.image_msg(depth_mm, encoding="16UC1", stamp_ns=0, frame_id="cam")
    assert msg.encoding == "16UC1"
    np.testing.assert_array_equal(images.image_array(msg), depth_mm)
    with pytest.raises(ValueError, match="'rgb8' needs uint8 with 3 channel"):
        images.image_msg(depth_mm, encoding="rgb8", stamp_ns=0, frame_id="cam")
    with pytest.raises(ValueError, match="not a supported ROS image encoding"):
        images.image_msg(depth_mm, encoding="nv21", stamp_ns=0, frame_id="cam")
    with pytest.raises(ValueError, match="'yuv422' needs uint8 with 2 channel"):
        images.image_msg(depth_mm, encoding="yuv422", stamp_ns=0, frame_id="cam")
    with pytest.raises(ValueError, match="no ROS encoding"):
        images.image_msg(np.zeros((2, 2), dtype=bool), stamp_ns=0, frame_id="cam")
    with pytest.raises(ValueError, match=r"\(H, W\) or \(H, W, C\)"):
        images.encoding_of(np.zeros(5, dtype=np.uint8))


def test_image_non_contiguous_and_big_endian_input():
    base = rng().normal(size=(6, 8)).astype(np.float32)
    msg = images.image_msg(base[:, ::2], stamp_ns=0, frame_id="cam")  # non-contiguous: copied
    np.testing.assert_array_equal(images.image_array(msg), base[:, ::2])
    big = base.astype(">f4")
    msg = images.image_msg(big, stamp_ns=0, frame_id="cam")
    assert msg.is_bigendian == 0
    np.testing.assert_array_equal(images.image_array(through_cdr(msg)[0]), base)


def test_image_padded_step_is_a_strided_view():
    pixels = rng().integers(0, 65536, size=(3, 5), dtype=np.uint16)
    rows = np.zeros((3, 16), dtype=np.uint8)  # 10 bytes of pixels + 6 padding per row
    rows[:, :10] = pixels.view(np.uint8).reshape(3, 10)
    msg = make(IMAGE, height=3, width=5, encoding="mono16", step=16, data=rows.reshape(-1))
    out = images.image_array(msg)
    np.testing.assert_array_equal(out, pixels)
    assert np.shares_memory(out, rows) and out.strides == (16, 2)


def test_big_endian_image_is_converted():
    pixels = np.array([[1, 256, 65535], [2, 3, 4]], dtype=np.uint16)
    msg = make(
        IMAGE,
        height=2,
        width=3,
        encoding="mono16",
        is_bigendian=1,
        step=6,
        data=pixels.astype(">u2").view(np.uint8).reshape(-1),
    )
    out = images.image_array(msg)
    np.testing.assert_array_equal(out, pixels)
    assert out.dtype == np.dtype("=u2")


def test_bgr8_is_returned_in_rgb_order():
    rgb = rng().integers(0, 256, size=(4, 5, 3), dtype=np.uint8)
    bgr = np.ascontiguousarray(rgb[..., ::-1])
    msg = images.image_msg(bgr, encoding="bgr8", stamp_ns=0, frame_id="cam")
    back, payload = through_cdr(msg)
    out = images.image_array(back)
    np.testing.assert_array_equal(out, rgb)
    assert np.shares_memory(out, payload)  # a channel-reversed view
    np.testing.assert_array_equal(images.image_array(back, rgb=False), bgr)
    bgra = np.concatenate([bgr, np.full((4, 5, 1), 7, np.uint8)], axis=2)
    out = images.image_array(images.image_msg(bgra, encoding="bgra8", stamp_ns=0, frame_id="cam"))
    np.testing.assert_array_equal(out[..., :3], rgb)
    assert (out[..., 3] == 7).all()


@pytest.mark.parametrize(
    ("encoding", "dtype", "channels"),
    [
        ("bayer_rggb8", np.uint8, 1),
        ("bayer_bggr8", np.uint8, 1),
        ("bayer_gbrg8", np.uint8, 1),
        ("bayer_grbg8", np.uint8, 1),
        ("bayer_rggb16", np.uint16, 1),
        ("bayer_grbg16", np.uint16, 1),
        ("yuv422", np.uint8, 2),
        ("uyvy", np.uint8, 2),
        ("yuv422_yuy2", np.uint8, 2),
        ("yuyv", np.uint8, 2),
    ],
)
def test_bayer_and_yuv422_are_stored_as_their_bytes(encoding, dtype, channels):
    assert images.encoding_layout(encoding) == (np.dtype(dtype).newbyteorder("<"), channels)
    shape = (6, 8) if channels == 1 else (6, 8, channels)
    pixels = rng(11).integers(0, np.iinfo(dtype).max, size=shape, endpoint=True).astype(dtype)
    msg = images.image_msg(pixels, encoding=encoding, stamp_ns=0, frame_id="cam")
    assert msg.step == 8 * channels * np.dtype(dtype).itemsize
    back, payload = through_cdr(msg)
    out = images.image_array(back)
    np.testing.assert_array_equal(out, pixels)  # as stored: not demosaiced, not converted
    assert out.dtype == dtype and np.shares_memory(out, payload)


def test_encoding_layout_of_generic_and_unknown_encodings():
    assert images.encoding_layout("32FC1") == (np.dtype("<f4"), 1)
    assert images.encoding_layout("8UC2") == (np.dtype("u1"), 2)
    assert images.encoding_layout("bgra16") == (np.dtype("<u2"), 4)
    assert images.encoding_layout("nv21") is None and images.encoding_layout("bayer_rgbg8") is None


def test_image_array_errors_name_field_and_topic():
    msg = images.image_msg(np.zeros((4, 5, 3), np.uint8), stamp_ns=0, frame_id="cam")
    bad = make(IMAGE, height=4, width=5, encoding="nv21", step=5, data=np.zeros(30, np.uint8))
    with pytest.raises(DecodeError, match=r"rover/stereo/left/image_raw as sensor_msgs/msg/Image \(field 'encoding'\)"):
        images.image_array(bad, topic="rover/stereo/left/image_raw")
    short = make(IMAGE, height=4, width=5, encoding="rgb8", step=15, data=msg.data[:-1])
    with pytest.raises(DecodeError, match=r"\(field 'data'\): data holds 59 bytes, expected step x height = 15 x 4"):
        images.image_array(short)
    narrow = make(IMAGE, height=4, width=5, encoding="rgb8", step=12, data=msg.data[:48])
    with pytest.raises(DecodeError, match=r"\(field 'step'\)") as info:
        images.image_array(narrow)
    assert info.value.field == "step" and info.value.schema == IMAGE
    floats = make(IMAGE, height=1, width=1, encoding="mono8", step=1, data=np.zeros(1, np.float32))
    with pytest.raises(DecodeError, match="1-D uint8"):
        images.image_array(floats)


# ---------------------------------------------------------------------------------------------------------------
# CompressedImage


def test_png_rgb_round_trip_is_exact_and_rgb_ordered():
    rgb = rng().integers(0, 256, size=(48, 64, 3), dtype=np.uint8)
    msg = images.compressed_image_msg(rgb, fmt="png", stamp_ns=STAMP, frame_id="cam")
    assert msg.format == "rgb8; png compressed bgr8"
    back, _ = through_cdr(msg)
    out = images.compressed_image_array(back)
    np.testing.assert_array_equal(out, rgb)
    assert stamp_ns(back) == STAMP


def test_png_16bit_depth_round_trip_is_exact():
    depth_mm = rng().integers(0, 65536, size=(48, 64)).astype(np.uint16)
    depth_mm[0, :3] = [0, 1, 65535]
    msg = images.compressed_image_msg(depth_mm, fmt="png", stamp_ns=0, frame_id="cam")
    assert msg.format == "mono16; png compressed mono16"
    out = images.compressed_image_array(through_cdr(msg)[0])
    assert out.dtype == np.uint16
    np.testing.assert_array_equal(out, depth_mm)


def test_jpeg_round_trip_is_close_and_keeps_colour_order():
    y, x = np.mgrid[0:96, 0:128]
    rgb = np.stack([x * 2, y * 2, np.full_like(x, 40)], axis=-1).astype(np.uint8)  # red grows with x
    msg = images.compressed_image_msg(rgb, fmt="jpeg", quality=95, stamp_ns=0, frame_id="cam")
    assert msg.format == "rgb8; jpeg compressed bgr8"
    assert msg.data.size < rgb.nbytes / 4
    out = images.compressed_image_array(through_cdr(msg)[0])
    assert out.shape == rgb.shape and out.dtype == np.uint8
    err = np.abs(out.astype(int) - rgb.astype(int))
    assert err.mean() < 2.0 and err.max() < 24
    red = np.zeros((16, 16, 3), np.uint8)
    red[..., 0] = 255
    out = images.compressed_image_array(images.compressed_image_msg(red, fmt="jpeg", stamp_ns=0, frame_id="c"))
    assert out[..., 0].min() > 240 and out[..., 2].max() < 15


@pytest.mark.parametrize("fmt", ["jpeg", "png"])
def test_a_bgr_array_compresses_to_the_message_of_its_rgb_twin(fmt):
    rgb = rng().integers(0, 256, size=(24, 32, 3), dtype=np.uint8)
    bgr = np.ascontiguousarray(rgb[..., ::-1])
    twin = images.compressed_image_msg(rgb, fmt=fmt, quality=80, stamp_ns=5, frame_id="cam")
    msg = images.compressed_image_msg(bgr, fmt=fmt, quality=80, stamp_ns=5, frame_id="cam", bgr=True)
    assert msg.format == twin.format == f"rgb8; {fmt} compressed bgr8"
    np.testing.assert_array_equal(msg.data, twin.data)
    if fmt == "png":
        np.testing.assert_array_equal(images.compressed_image_array(msg), rgb)


def test_compressed_mono_and_foreign_formats():
    mono = rng().integers(0, 256, size=(10, 12), dtype=np.uint8)
    msg = images.compressed_image_msg(mono, fmt="png", stamp_ns=0, frame_id="cam")
    np.testing.assert_array_equal(images.compressed_image_array(msg), mono)
    msg.format = "png"  # a plain format string, as some drivers write
    np.testing.assert_array_equal(images.compressed_image_array(msg), mono)
    depth = rng().integers(0, 65536, size=(10, 12)).astype(np.uint16)
    png = images.compressed_image_msg(depth, stamp_ns=0, frame_id="cam")
    png.data = np.concatenate([np.zeros(12, np.uint8), png.data])  # compressed_depth_image_transport header
    png.format = "16UC1; compressedDepth png"
    np.testing.assert_array_equal(images.compressed_image_array(png), depth)


@pytest.mark.parametrize(
    ("fmt", "encodings"),
    [
        ("rgb8; jpeg compressed bgr8", ("rgb8", "bgr8")),
        ("mono16; png compressed mono16", ("mono16", "mono16")),
        ("bayer_rggb8; jpeg compressed bgr8", ("bayer_rggb8", "bgr8")),
        ("16UC1; compressedDepth png", ("16UC1", "")),
        ("mono8; jpeg compressed ", ("mono8", "")),
        ("jpeg", ("", "")),
        ("png", ("", "")),
    ],
)
def test_compressed_encodings_of_image_transport_formats(fmt, encodings):
    assert images.compressed_encodings(fmt) == encodings


def test_compressed_check_follows_the_encoding_compressed():
    rgb = rng().integers(0, 256, size=(8, 10, 3), dtype=np.uint8)
    bgr_png = images.compressed_image_msg(rgb, fmt="png", stamp_ns=0, frame_id="cam").data
    mosaic = rgb[..., 1].copy()
    _, mosaic_png = cv2.imencode(".png", mosaic)
    for fmt, data, expected in (
        ("bayer_rggb8; png compressed bgr8", bgr_png, rgb),  # demosaiced, then compressed
        ("bayer_rggb8; png compressed bayer_rggb8", mosaic_png, mosaic),  # the mosaic itself
        ("bayer_rggb8; png compressed ", mosaic_png, mosaic),
        ("yuv422; png compressed bgr8", bgr_png, rgb),
        ("mono16; jpeg compressed mono8", mosaic_png, mosaic),
    ):  # 16 bits sent as 8
        msg = make("sensor_msgs/msg/CompressedImage", format=fmt, data=np.asarray(data).reshape(-1))
        np.testing.assert_array_equal(images.compressed_image_array(through_cdr(msg)[0]), expected)
    rgb16 = rng().integers(0, 65536, size=(8, 10, 3), dtype=np.uint16)
    _, png16 = cv2.imencode(".png", np.ascontiguousarray(rgb16[..., ::-1]))
    msg = make("sensor_msgs/msg/CompressedImage", format="rgb16; png compressed bgr16", data=png16.reshape(-1))
    np.testing.assert_array_equal(images.compressed_image_array(msg), rgb16)  # 16-bit colour PNG, RGB order
    lying = make("sensor_msgs/msg/CompressedImage", format="bayer_rggb8; png compressed bayer_rggb8", data=bgr_png)
    with pytest.raises(DecodeError, match="format says bayer_rggb8 but the image decodes to uint8 with 3 channel"):
        images.compressed_image_array(lying)


def test_compressed_errors():
    rgb = np.zeros((4, 4, 3), np.uint8)
    with pytest.raises(ValueError, match="JPEG cannot hold mono16"):
        images.compressed_image_msg(np.zeros((4, 4), np.uint16), fmt="jpeg", stamp_ns=0, frame_id="cam")
    with pytest.raises(ValueError, match="fmt must be"):
        images.compressed_image_msg(rgb, fmt="webp", stamp_ns=0, frame_id="cam")
    with pytest.raises(ValueError, match="quality"):
        images.compressed_image_msg(rgb, fmt="jpeg", quality=0, stamp_ns=0, frame_id="cam")
    with pytest.raises(ValueError, match="compressed images take"):
        images.compressed_image_msg(np.zeros((4, 4), np.float32), stamp_ns=0, frame_id="cam")
    msg = images.compressed_image_msg(rgb, stamp_ns=0, frame_id="cam")
    garbage = make(
        "sensor_msgs/msg/CompressedImage",
        format="rgb8; png compressed bgr8",
        data=np.frombuffer(b"not a png at all", np.uint8),
    )
    with pytest.raises(DecodeError, match=r"rover/cam as sensor_msgs/msg/CompressedImage \(field 'data'\)"):
        images.compressed_image_array(garbage, topic="rover/cam")
    unknown = make("sensor_msgs/msg/CompressedImage", format="theora", data=msg.data)
    with pytest.raises(DecodeError, match=r"\(field 'format'\): unsupported format 'theora'"):
        images.compressed_image_array(unknown)
    lying = make("sensor_msgs/msg/CompressedImage", format="mono16; png compressed mono16", data=msg.data)
    with pytest.raises(DecodeError, match="format says mono16"):
        images.compressed_image_array(lying)


# ---------------------------------------------------------------------------------------------------------------
# CameraInfo


def test_camera_info_msg_of_plain_arrays():
    k = np.array([[420.5, 0.0, 321.25], [0.0, 421.0, 238.75], [0.0, 0.0, 1.0]])
    msg = images.camera_info_msg(
        width=640,
        height=480,
        k=k,
        d=(-0.21, 0.034, 0.0007, -0.0011, 0.002),
        stamp_ns=STAMP,
        frame_id="left_camera_optical_frame",
    )
    assert (msg.width, msg.height, msg.distortion_model) == (640, 480, "plumb_bob")
    np.testing.assert_array_equal(msg.p.reshape(3, 4), np.hstack((k, np.zeros((3, 1)))))
    np.testing.assert_array_equal(msg.r, np.eye(3).ravel())
    back, _ = through_cdr(msg)
    np.testing.assert_array_equal(back.k.reshape(3, 3), k)
    assert stamp_ns(back) == STAMP
    bare = images.camera_info_msg(width=4, height=3, k=k, stamp_ns=0, frame_id="cam")
    np.testing.assert_array_equal(bare.d, np.zeros(5))
    assert (
        images.camera_info_msg(width=4, height=3, k=k, d=np.ones(8), stamp_ns=0, frame_id="cam").distortion_model
        == "rational_polynomial"
    )
    for bad, match in (
        ({"k": np.eye(2)}, "K must be"),
        ({"p": np.eye(3)}, "P must be"),
        ({"r": np.full((3, 3), np.nan)}, "R must be"),
    ):
        with pytest.raises(ValueError, match=match):
            images.camera_info_msg(**{"width": 4, "height": 3, "k": k, "stamp_ns": 0, "frame_id": "cam", **bad})


# ---------------------------------------------------------------------------------------------------------------
# PointCloud2


def test_pointcloud_round_trip_zero_copy():
    pts = rng().normal(size=(1000, 3)).astype(np.float32)
    msg = images.pointcloud_msg(pts, stamp_ns=STAMP, frame_id="base_link")
    assert (msg.height, msg.width, msg.point_step, msg.row_step, msg.is_dense) == (1, 1000, 12, 12000, True)
    assert [(f.name, f.offset, f.datatype, f.count) for f in msg.fields] == [
        ("x", 0, 7, 1),
        ("y", 4, 7, 1),
        ("z", 8, 7, 1),
    ]
    assert np.shares_memory(msg.data, pts)
    back, payload = through_cdr(msg)
    out = images.pointcloud_array(back)
    assert out.shape == (1000, 3) and out.dtype == np.float32
    np.testing.assert_array_equal(out, pts)
    assert np.shares_memory(out, payload)


def test_organized_pointcloud_with_nans():
    pts = rng().normal(size=(4, 6, 3)).astype(np.float32)
    pts[1, 2] = np.nan
    msg = images.pointcloud_msg(pts, stamp_ns=0, frame_id="left_camera_optical_frame")
    assert (msg.height, msg.width, msg.is_dense) == (4, 6, False)
    back, _ = through_cdr(msg)
    np.testing.assert_array_equal(images.pointcloud_array(back, organized=True), pts)
    np.testing.assert_array_equal(images.pointcloud_array(back), pts.reshape(-1, 3))


def test_pointcloud_with_extra_fields_gives_strided_xyz_view():
    xyzi = rng().normal(size=(50, 4)).astype(np.float32)
    msg = images.pointcloud_msg(xyzi, stamp_ns=0, frame_id="base_link", fields=("x", "y", "z", "intensity"))
    back, payload = through_cdr(msg)
    xyz = images.pointcloud_array(back)
    np.testing.assert_array_equal(xyz, xyzi[:, :3])
    assert np.shares_memory(xyz, payload) and xyz.strides == (16, 4)
    zx = images.pointcloud_array(back, fields=("z", "x"))  # reversed offsets: still a view
    np.testing.assert_array_equal(zx, xyzi[:, [2, 0]])
    mixed = images.pointcloud_array(back, fields=("intensity", "x", "y"))  # uneven offsets: a copy
    np.testing.assert_array_equal(mixed, xyzi[:, [3, 0, 1]])
    empty = images.pointcloud_msg(np.zeros((0, 3), np.float32), stamp_ns=0, frame_id="base_link")
    assert images.pointcloud_array(through_cdr(empty)[0]).shape == (0, 3)


def test_pointcloud_errors():
    msg = images.pointcloud_msg(np.zeros((5, 3), np.float32), stamp_ns=0, frame_id="base_link")
    with pytest.raises(DecodeError, match=r"rover/stereo/points2 as sensor_msgs/msg/PointCloud2 \(field 'fields'\)"):
        images.pointcloud_array(msg, fields=("x", "y", "rgb"), topic="rover/stereo/points2")
    msg.fields[2].datatype = 8  # FLOAT64
    with pytest.raises(DecodeError, match="expected FLOAT32"):
        images.pointcloud_array(msg)
    msg = images.pointcloud_msg(np.zeros((5, 3), np.float32), stamp_ns=0, frame_id="base_link")
    msg.data = msg.data[:-4]
    with pytest.raises(DecodeError, match=r"\(field 'data'\)"):
        images.pointcloud_array(msg)
    msg = images.pointcloud_msg(np.zeros((5, 3), np.float32), stamp_ns=0, frame_id="base_link")
    msg.row_step = 10
    with pytest.raises(DecodeError, match=r"\(field 'row_step'\)"):
        images.pointcloud_array(msg)
    with pytest.raises(ValueError, match=r"points must be \(N, 3\)"):
        images.pointcloud_msg(np.zeros((5, 4), np.float32), stamp_ns=0, frame_id="base_link")
    with pytest.raises(ValueError, match="distinct"):
        images.pointcloud_msg(np.zeros((5, 2), np.float32), stamp_ns=0, frame_id="b", fields=("x", "x"))


# ---------------------------------------------------------------------------------------------------------------
# flat per-patch arrays


def test_field_array_reshapes_patch_classes():
    n, k = 6, 3
    post = rng().dirichlet(np.ones(k), size=n).astype(np.float32)
    msg = make(
        "terrain_msgs/msg/PatchClasses",
        n_patches=n,
        class_names=["rock", "sand", "grass"],
        posteriors=post.ravel(),
        cells=np.arange(2 * n, dtype=np.int32),
        labels=post.argmax(1).astype(np.uint8),
    )
    back, payload = through_cdr(msg)
    out = images.field_array(back, "posteriors", columns=len(back.class_names))
    np.testing.assert_array_equal(out, post)
    assert np.shares_memory(out, payload)
    assert images.field_array(back, "cells", columns=2)[-1].tolist() == [10, 11]
    assert images.field_array(back, "labels").tolist() == post.argmax(1).tolist()
    with pytest.raises(DecodeError, match=r"\(field 'confidence'\): holds 0 values, expected 6 x 1"):
        images.field_array(back, "confidence")
    with pytest.raises(DecodeError, match=r"\(field 'posteriors'\): holds 18 values, expected 6 x 4"):
        images.field_array(back, "posteriors", columns=4)
    with pytest.raises(DecodeError, match="not a 1-D numeric array"):
        images.field_array(back, "class_names")
    with pytest.raises(DecodeError, match="no field 'nope'"):
        images.field_array(back, "nope")
    cells = make("terrain_msgs/msg/MapCells", n_cells=2, cells=np.array([1, 2, 3, 4], dtype=np.int64))
    assert images.field_array(cells, "cells", columns=2).tolist() == [[1, 2], [3, 4]]


def test_class_image_probabilities_round_trip():
    probs = rng().dirichlet(np.ones(4), size=(6, 8)).astype(np.float32)
    msg = make(
        "terrain_msgs/msg/ClassImage",
        modality="texture",
        class_names=["a", "b", "c", "d"],
        probabilities=images.image_msg(probs, stamp_ns=STAMP, frame_id="cam"),
    )
    back, payload = through_cdr(msg)
    out = images.image_array(back.probabilities)
    assert back.probabilities.encoding == "32FC4" and out.shape == (6, 8, 4)
    np.testing.assert_array_equal(out, probs)
    assert np.shares_memory(out, payload)
