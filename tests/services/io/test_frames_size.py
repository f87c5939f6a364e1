"""Images larger than the pipeline is built for (issue 28, "Safe sizes"): refused from their message's header, before
they are decoded and before any heavy work, the frame ended ``too_large`` with the limit named."""

from __future__ import annotations

import time

import cv2
import numpy as np
import pytest

from pipeline.sensors.camera import PinholeCamera
from schemas import codec
from schemas import topics as T
from schemas.images import image_msg
from services.io import frames as frames_mod
from services.io.camera_info import camera_info_for
from services.io.frames import TOO_LARGE, FrameAssembler, FramePolicy, Refusal, encoded_size, image_size
from services.nodes import features as features_mod
from services.nodes.features import FeaturesNode, serving_policy
from services.runtime.config import FeaturesSection
from services.runtime.node import Envelope, collect

W, H = 6000, 4000
LIMIT_TEXT = "6000x4000 = 24.0 MP > [features] max_image_pixels 3.0 MP"
COMPRESSED = "sensor_msgs/msg/CompressedImage"


def _info(side: str, w: int = W, h: int = H):
    cam = PinholeCamera(w, h, 0.7 * w, 0.7 * w, w / 2, h / 2)
    p = np.array([[0.7 * w, 0, w / 2, 0], [0, 0.7 * w, h / 2, 0], [0, 0, 1, 0]])
    if side == "right":
        p[0, 3] = -0.7 * w * 0.2
    return camera_info_for(cam, stamp_ns=0, frame_id=f"{side}_camera_optical_frame", P=p)


def _raw(stamp: int, w: int = W, h: int = H):
    return image_msg(np.full((h, w, 3), 90, np.uint8), stamp_ns=stamp, frame_id="left_camera_optical_frame")


def _jpeg(stamp: int, w: int = W, h: int = H, **params: int):
    flags = [v for kv in params.items() for v in (getattr(cv2, kv[0]), kv[1])]
    ok, buf = cv2.imencode(".jpg", np.full((h, w, 3), 90, np.uint8), flags)
    assert ok
    return codec.make(
        COMPRESSED,
        header=codec.header(stamp, "left_camera_optical_frame"),
        format="rgb8; jpeg compressed bgr8",
        data=buf.ravel(),
    )


@pytest.fixture
def no_decoding(monkeypatch):
    """Any pixel decoding or rectification of the assembler fails the test: the path taken is the header check."""

    def forbidden(*_args, **_kwargs):
        raise AssertionError("decoded or rectified an image the size check should have refused")

    for name in ("camera_image", "message_pixels", "rectification", "stereo_rectification"):
        monkeypatch.setattr(frames_mod, name, forbidden)


# ------------------------------------------------------------------------------------------------ header sizes


@pytest.mark.parametrize("params", [{}, {"IMWRITE_JPEG_PROGRESSIVE": 1}, {"IMWRITE_JPEG_OPTIMIZE": 1}])
def test_a_jpegs_size_is_read_from_its_header(params):
    msg = _jpeg(0, 1234, 567, **params)
    assert encoded_size(msg.data) == (1234, 567) == image_size(msg, COMPRESSED)


@pytest.mark.parametrize("image", [np.zeros((37, 53), np.uint8), np.zeros((37, 53, 3), np.uint16)])
def test_a_pngs_size_is_read_from_its_header(image):
    ok, buf = cv2.imencode(".png", image)
    assert ok and encoded_size(buf.ravel()) == (53, 37) == encoded_size(buf.tobytes())


def test_a_raw_images_size_is_its_width_and_height_and_garbage_has_none():
    assert image_size(_raw(0, 8, 6), "sensor_msgs/msg/Image") == (8, 6)
    assert encoded_size(b"") is None and encoded_size(b"\xff\xd8\xff") is None and encoded_size(b"GIF89a....") is None
    assert encoded_size(b"\xff\xd8\xff\xe0\x00\x10JFIF") is None  # cut short before any frame header


# ------------------------------------------------------------------------------------------------ frame assembly


@pytest.mark.parametrize("compressed", [False, True], ids=["raw", "jpeg"])
def test_a_6000x4000_pair_is_refused_from_its_header_before_it_is_decoded(no_decoding, compressed):
    a = FrameAssembler(
        FramePolicy(require_pose=False, wait_for_pose=False, wait_for_mount=False, max_image_pixels=3_000_000)
    )
    assert a.add(T.LEFT_CAMERA_INFO, "sensor_msgs/msg/CameraInfo", _info("left")) == []
    assert a.add(T.RIGHT_CAMERA_INFO, "sensor_msgs/msg/CameraInfo", _info("right")) == []
    make, topics = (
        (_jpeg, (T.LEFT_IMAGE_COMPRESSED, T.RIGHT_IMAGE_COMPRESSED))
        if compressed
        else (_raw, (T.LEFT_IMAGE, T.RIGHT_IMAGE))
    )
    (refusal,) = a.add(topics[0], COMPRESSED if compressed else "sensor_msgs/msg/Image", make(5), sequence=7)
    assert isinstance(refusal, Refusal) and (refusal.reason, refusal.sequence, refusal.stamp_ns) == (TOO_LARGE, 7, 5)
    assert refusal.detail == f"{topics[0]}: {LIMIT_TEXT}"
    assert a.add(topics[1], COMPRESSED if compressed else "sensor_msgs/msg/Image", make(5), sequence=7) == []
    assert a.pending == 0 and not a.rights and a.stats.unpaired == 2 and a.flush() == []


def test_a_calibration_beyond_the_limit_is_never_rectified_and_its_frames_are_refused(no_decoding, monkeypatch):
    monkeypatch.setattr(frames_mod, "camera_image", lambda msg, *_: np.zeros((H, W, 3), np.uint8))  # header lies
    a = FrameAssembler(
        FramePolicy(require_pose=False, wait_for_pose=False, wait_for_mount=False, max_image_pixels=3_000_000)
    )
    small = image_msg(np.zeros((6, 8, 3), np.uint8), stamp_ns=5, frame_id="x")
    with pytest.raises(ValueError, match="its compressed header gave no size: refused once decoded"):
        a.add(T.LEFT_IMAGE, "sensor_msgs/msg/Image", small)  # decoded larger than its header said
    monkeypatch.setattr(frames_mod, "camera_image", lambda msg, *_: np.zeros((6, 8, 3), np.uint8))
    small = image_msg(np.zeros((6, 8, 3), np.uint8), stamp_ns=6, frame_id="x")
    assert a.add(T.LEFT_IMAGE, "sensor_msgs/msg/Image", small, sequence=1) == []
    assert a.add(T.RIGHT_IMAGE, "sensor_msgs/msg/Image", small, sequence=1) == []
    a.add(T.LEFT_CAMERA_INFO, "sensor_msgs/msg/CameraInfo", _info("left"))
    (refusal,) = a.add(T.RIGHT_CAMERA_INFO, "sensor_msgs/msg/CameraInfo", _info("right"))
    assert refusal.reason == TOO_LARGE and refusal.detail == f"{T.LEFT_CAMERA_INFO} says {LIMIT_TEXT}"


def test_without_a_limit_offline_assembly_takes_any_size():
    a = FrameAssembler(FramePolicy(stereo=False, require_pose=False, wait_for_pose=False, wait_for_mount=False))
    a.add(T.LEFT_CAMERA_INFO, "sensor_msgs/msg/CameraInfo", _info("left", 80, 60))
    (done,) = a.add(T.LEFT_IMAGE, "sensor_msgs/msg/Image", _raw(5, 80, 60))
    assert done.frame.left.shape == (60, 80, 3)


# ------------------------------------------------------------------------------------------------ the features stage


@pytest.mark.parametrize("compressed", [False, True], ids=["raw", "jpeg"])
def test_the_features_stage_ends_a_6000x4000_frame_too_large_without_extracting_anything(
    no_decoding, monkeypatch, compressed
):
    monkeypatch.setattr(features_mod, "extract_features", lambda *_: pytest.fail("extracted a too large frame"))
    node = FeaturesNode(policy=serving_policy(FeaturesSection(require_pose=False)))
    make, topics = (
        (_jpeg, (T.LEFT_IMAGE_COMPRESSED, T.RIGHT_IMAGE_COMPRESSED))
        if compressed
        else (_raw, (T.LEFT_IMAGE, T.RIGHT_IMAGE))
    )
    items = [
        (T.LEFT_CAMERA_INFO, _info("left")),
        (T.RIGHT_CAMERA_INFO, _info("right")),
        (topics[0], make(5)),
        (topics[1], make(5)),
    ]
    envs = [Envelope(t, codec.typename_of(m), 3, 12.5, msg=m) for t, m in items]
    start = time.monotonic()
    published = collect(node, envs)
    took = time.monotonic() - start
    (done,) = published
    msg = done.decode()
    assert (done.topic, msg.sequence, msg.stage, msg.ok) == (T.DONE, 3, "features", False)
    assert msg.message == f"too_large: {topics[0]}: {LIMIT_TEXT}"
    assert node.stats.reasons == {"dropped.too_large": 1} and LIMIT_TEXT in node.stats.last_error
    assert took < 2.0  # the header check, not 3-14 s of decoding and stereo at 24 MP


def test_a_frame_within_the_limit_still_makes_features():
    node = FeaturesNode(policy=serving_policy(FeaturesSection(require_pose=False, mono=True)))
    items = [(T.LEFT_CAMERA_INFO, _info("left", 640, 480)), (T.LEFT_IMAGE_COMPRESSED, _jpeg(5, 640, 480))]
    published = collect(node, [Envelope(t, codec.typename_of(m), 0, 0.0, msg=m) for t, m in items])
    assert node.stats.reasons.get("dropped.too_large") is None
    assert all(not e.topic == T.DONE or "too_large" not in e.decode().message for e in published)


# ------------------------------------------------------------------------------------------------ the classifiers


def test_a_classifier_drops_a_too_large_left_image_undecoded_instead_of_holding_it(monkeypatch):
    """The features stage ends such a frame, so no PatchFeatures come for it: a classifier that kept the left image
    would hold up to its gather's capacity of them (256 x 72 MB raw at 6000x4000)."""
    from types import SimpleNamespace

    from services.nodes import classify as classify_mod

    monkeypatch.setattr(classify_mod, "decode_image", lambda *_: pytest.fail("read a too large image"))
    setup = SimpleNamespace(modality=lambda m: SimpleNamespace(classes=("rock", "sand")))
    node = classify_mod.ClassifyNode(SimpleNamespace(modalities_=("color",), setup=setup), "color")
    for sequence in (3, 4):
        msg = _raw(5)
        assert list(node.handle(Envelope(T.FEATURES_IMAGE, codec.typename_of(msg), sequence, 0.0, msg=msg))) == []
    assert node.stats.reasons == {"dropped.too_large": 2} and LIMIT_TEXT in node.stats.last_error
    assert not node.frames.waiting
