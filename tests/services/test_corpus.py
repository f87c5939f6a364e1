"""The recording corpus (tests/services/corpus.py) is what recorders write: read back by rosbags' AnyReader and ours."""

from __future__ import annotations

from collections import Counter, defaultdict
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
from mcap.reader import make_reader
from rosbags.highlevel import AnyReader
from rosbags.interfaces import QosDurability

from schemas import codec
from schemas import topics as T
from services.io.recording_reader import open_recording
from tests.services.corpus import (
    DELAY_NS,
    ENCODING_VARIANTS,
    IMAGE_TRANSPORT_JPEG,
    LATE_NS,
    N_FRAMES,
    ODOM_PERIOD_NS,
    ROI_ROWS,
    ROS2,
    T0_NS,
    TF_STATIC_LEAD_NS,
    VARIANTS,
    ZED_TOPICS,
    distorted,
    raw_camera,
    remaps_for,
    rgb_of,
    traverse,
)
from tests.services.encodings import pixels_in_encoding

NAMES = sorted(n for n, v in VARIANTS.items() if v.names is None)  # the ROS names (the ZED variant: its own test)
ODOM_COUNT = 261  # 50 Hz from 7 ms before the first frame to 200 ms after the last (5 s later)
#: What ``rosbag record`` writes as each ROS 1 type's md5sum (roslib's, of the Noetic definitions).
ROS1_MD5 = {
    "sensor_msgs/msg/Image": "060021388200f6f0f447d0fcd9c64743",
    "sensor_msgs/msg/CompressedImage": "8f7a12909da2c9d3332d540a0977563f",
    "sensor_msgs/msg/CameraInfo": "c9a58c1b0b154e0e6da7578cb991d214",
    "nav_msgs/msg/Odometry": "cd5e73d190d741a2f92e81eda573aca7",
    "tf2_msgs/msg/TFMessage": "94810edda583a504dfda3829e70d7eec",
}


@dataclass(frozen=True)
class Read:
    """One message as rosbags' AnyReader gives it back."""

    topic: str
    log_ns: int
    stamp_ns: int
    msg: Any


@dataclass(frozen=True)
class Back:
    """A corpus recording read back: its path, connections and messages in log-time order."""

    path: Path
    connections: list
    messages: list[Read]

    def on(self, topic: str) -> list[Read]:
        return [m for m in self.messages if m.topic == topic]


def _stamp(msg: Any) -> int:
    return codec.stamp_ns(msg.header if hasattr(msg, "header") else msg.transforms[0].header)


def read_back(path: Path) -> Back:
    with AnyReader([path], default_typestore=ROS2) as reader:
        messages = []
        for conn, t, raw in reader.messages():
            msg = reader.deserialize(raw, conn.msgtype)
            messages.append(Read(conn.topic, t, _stamp(msg), msg))
        return Back(path, list(reader.connections), messages)


@pytest.fixture(scope="module")
def built(corpus_recordings) -> dict[str, Path]:
    """Every recording of :data:`VARIANTS`, built once per session (tests/services/conftest.py)."""
    return {name: corpus_recordings(name) for name in VARIANTS}


@pytest.fixture(scope="module")
def back(built) -> dict[str, Back]:
    return {name: read_back(path) for name, path in built.items()}


def _size(path: Path) -> int:
    return path.stat().st_size if path.is_file() else sum(f.stat().st_size for f in path.rglob("*"))


# ------------------------------------------------------------------------------------------------ the corpus


def test_corpus_covers_every_kind_of_recording():
    kinds = [(v.container, v.images, v.pose) for v in VARIANTS.values()]
    assert {c for c, _, _ in kinds} == {"sqlite3", "mcap", "ros1"}
    assert {i for _, i, _ in kinds} == {"rgb8", "bgr8", "mono8", "rgba8", "bgra8", "16UC1", "gray_rgb8", "compressed"}
    assert {p for _, _, p in kinds} == {"odom50", "tf50", "odom_late"}
    assert {v.jpeg_format for v in VARIANTS.values() if v.images == "compressed"} == {IMAGE_TRANSPORT_JPEG, "jpeg"}
    assert {v.distortion for v in VARIANTS.values()} == {None, "plumb_bob", "rational_polynomial"}
    assert not all(v.stereo for v in VARIANTS.values()) and any(v.names for v in VARIANTS.values())
    every = {**VARIANTS, **ENCODING_VARIANTS}
    assert len(VARIANTS) == 18 and len({v.seed for v in every.values()}) == len(every) == 28
    assert {v.images for v in every.values()} >= {
        "rgb8",
        "bgr8",
        "rgba8",
        "bgra8",
        "mono8",
        "mono16",
        "16UC1",
        "bayer_rggb8",
        "bayer_bggr8",
        "bayer_gbrg8",
        "bayer_grbg8",
        "yuv422",
        "uyvy",
        "yuv422_yuy2",
        "compressed",
        "png16",
    }
    assert not all(v.mount for v in VARIANTS.values())
    assert any(v.odometry_until_s for v in VARIANTS.values()) and any(v.lost_right for v in VARIANTS.values())


def test_corpus_builds_small(built):
    paths = built
    sizes = {name: _size(p) for name, p in paths.items()}
    assert all(0.5e6 < s < 8e6 for s in sizes.values()), sizes


@pytest.mark.parametrize("name", NAMES)
def test_container_is_the_recorders(built, name):
    path, variant = built[name], VARIANTS[name]
    if variant.container == "ros1":
        assert path.suffix == ".bag" and path.read_bytes().startswith(b"#ROSBAG V2.0")
        return
    store = {"sqlite3": "db3", "mcap": "mcap"}[variant.container]
    assert sorted(f.name for f in path.iterdir()) == sorted(["metadata.yaml", f"{name}.{store}"])
    meta = (path / "metadata.yaml").read_text()
    assert "version: 9" in meta and f"storage_identifier: {variant.container}" in meta
    if variant.container == "mcap":  # ros2 bag record -s mcap: zstd chunks, ros2 profile
        with open(path / f"{name}.mcap", "rb") as f:
            reader = make_reader(f)
            assert reader.get_header().profile == "ros2"
            assert {c.compression for c in reader.get_summary().chunk_indexes} == {"zstd"}


@pytest.mark.parametrize("name", NAMES)
def test_topics_are_ros_names_without_a_namespace(back, name):
    variant = VARIANTS[name]
    topics = {c.topic for c in back[name].connections}
    assert topics == variant.topics
    assert all(t.startswith("/") and not t.startswith("/rover") for t in topics)
    assert ("/odom" in topics) == (variant.pose != "tf50") and ("/tf" in topics) == (variant.pose == "tf50")


def test_ros1_bags_carry_ros1_types_seq_and_latching(back):
    for name in (n for n in NAMES if VARIANTS[n].container == "ros1"):
        raw = back[name].path.read_bytes()
        assert b"type=sensor_msgs/CameraInfo" in raw and b"type=tf2_msgs/TFMessage" in raw
        for conn in back[name].connections:
            assert conn.digest == ROS1_MD5[conn.msgtype], conn.topic
            assert conn.ext.latching == (1 if conn.topic == "/tf_static" else 0)
        for topic in {c.topic for c in back[name].connections} - {"/tf", "/tf_static"}:
            seqs = [m.msg.header.seq for m in back[name].on(topic)]
            assert seqs == list(range(len(seqs))), topic
        info = back[name].on("/stereo/left/camera_info")[0].msg
        assert info.K[0] == pytest.approx(640.0) and len(info.D) == len(traverse().infos["left"].d)  # d -> D


def test_rosbag2_tf_static_offered_latched(back):
    for name in (n for n in NAMES if VARIANTS[n].container != "ros1" and VARIANTS[n].mount):
        (conn,) = [c for c in back[name].connections if c.topic == "/tf_static"]
        assert [q.durability for q in conn.ext.offered_qos_profiles] == [QosDurability.TRANSIENT_LOCAL]
        assert conn.digest.startswith("RIHS01_")


# ------------------------------------------------------------------------------------------------ times


def test_an_unstamped_camera_says_0_in_every_header_and_is_logged_when_received(back):
    (name,) = [n for n in NAMES if VARIANTS[n].unstamped]
    camera = [m for m in back[name].messages if m.topic in _camera(VARIANTS[name])]
    assert {m.stamp_ns for m in camera} == {0} and min(m.log_ns for m in camera) > T0_NS


def _camera(variant) -> set[str]:
    return variant.topics - {"/odom", "/tf", "/tf_static"}


@pytest.mark.parametrize("name", [n for n in NAMES if not VARIANTS[n].unstamped])
def test_each_message_logged_at_its_stamp_plus_a_transport_delay(back, name):
    variant, msgs = VARIANTS[name], back[name].messages
    late = variant.pose == "odom_late"
    delays = [m.log_ns - m.stamp_ns for m in msgs if m.topic != "/tf_static" and not (late and m.topic == "/odom")]
    assert DELAY_NS[0] <= min(delays) and max(delays) <= DELAY_NS[1]
    assert np.std(delays) > 4e6  # jitter, not a constant offset
    by_frame = defaultdict(list)
    for m in msgs:
        if m.topic in _camera(variant):
            by_frame[m.stamp_ns].append(m.log_ns)
    assert len(by_frame) == N_FRAMES
    assert all(len(set(logs)) == len(logs) for logs in by_frame.values())  # left, right, infos: each its own time
    for topic in variant.topics:  # each topic delivered in stamp order
        stamps = [m.stamp_ns for m in back[name].on(topic)]
        assert stamps == sorted(stamps), topic


@pytest.mark.parametrize("name", [n for n in NAMES if VARIANTS[n].mount])
def test_tf_static_once_just_before_the_first_image(back, name):
    variant, b = VARIANTS[name], back[name]
    (tf_static,) = b.on("/tf_static")
    first_image = min(m.log_ns for m in b.messages if m.topic in (variant.topic("left"), variant.topic("right")))
    assert tf_static.log_ns == first_image - TF_STATIC_LEAD_NS
    early = [m.topic for m in b.messages if m.log_ns < tf_static.log_ns]
    assert set(early) <= {
        "/odom",
        "/tf",
        "/stereo/left/camera_info",
        "/stereo/right/camera_info",
        "/stereo/left/labels",
    }  # what a recorder may receive before the latched message
    assert len(early) <= 4 and tf_static.log_ns - b.messages[0].log_ns < DELAY_NS[1]  # at the start
    mounts = {(t.header.frame_id, t.child_frame_id) for t in tf_static.msg.transforms}
    assert mounts == {
        ("base_link", "left_camera_optical_frame"),
        ("base_link", "right_camera_optical_frame"),
        *(("base_link", f"{w}_wheel") for w in T.WHEELS),
    }  # the traverse's: its cameras and wheels


def _pose_topic(variant) -> str:
    return "/tf" if variant.pose == "tf50" else "/odom"


def _xyz(msg: Any) -> np.ndarray:
    p = msg.transforms[0].transform.translation if hasattr(msg, "transforms") else msg.pose.pose.position
    return np.array([p.x, p.y, p.z])


STEADY_POSES = [n for n in NAMES if VARIANTS[n].pose != "odom_late" and not VARIANTS[n].odometry_until_s]


@pytest.mark.parametrize("name", STEADY_POSES)
def test_poses_at_50_hz_on_their_own_clock(back, name):
    variant, b = VARIANTS[name], back[name]
    poses = b.on(_pose_topic(variant))
    stamps = np.array([m.stamp_ns for m in poses])
    assert len(poses) == ODOM_COUNT
    assert set(np.diff(stamps)) == {ODOM_PERIOD_NS}
    image_stamps = {m.stamp_ns for m in b.on(variant.topic("left"))}
    assert not image_stamps & set(stamps.tolist())
    assert stamps[0] == T0_NS - 7_000_000 and stamps[-1] > max(image_stamps)
    # interpolated between the traverse's per-frame poses: linear in position
    src = traverse()
    rel = np.clip(stamps - T0_NS, src.pose_stamps[0], src.pose_stamps[-1])
    want = np.stack([np.interp(rel, src.pose_stamps, src.positions[:, k]) for k in range(3)], axis=1)
    np.testing.assert_allclose(np.array([_xyz(m.msg) for m in poses]), want, atol=1e-9)
    assert _xyz(poses[1].msg)[0] == pytest.approx(1.0 + 0.101 * 0.013, abs=1e-6)  # 13 ms into the first second


def test_tf_only_variants_have_odom_to_base_link(back):
    for name in (n for n in NAMES if VARIANTS[n].pose == "tf50"):
        frames = {(t.header.frame_id, t.child_frame_id) for m in back[name].on("/tf") for t in m.msg.transforms}
        assert frames == {("odom", "base_link")}


def test_late_odometry_logged_1ms_after_its_image_at_its_stamp(back):
    (name,) = [n for n in NAMES if VARIANTS[n].pose == "odom_late"]
    variant, b = VARIANTS[name], back[name]
    lefts, odoms = b.on(variant.topic("left")), b.on("/odom")
    assert [o.stamp_ns for o in odoms] == [m.stamp_ns for m in lefts]
    assert [o.log_ns - m.log_ns for o, m in zip(odoms, lefts, strict=True)] == [LATE_NS] * N_FRAMES
    np.testing.assert_allclose([_xyz(o.msg) for o in odoms], traverse().positions[:N_FRAMES], atol=1e-12)


# ------------------------------------------------------------------------------------------------ images


def _pixels(msg: Any) -> np.ndarray:
    channels = {
        "mono8": 1,
        "16UC1": 1,
        "mono16": 1,
        "rgba8": 4,
        "bgra8": 4,
        "yuv422": 2,
        "uyvy": 2,
        "yuv422_yuy2": 2,
    }.get(msg.encoding, 1 if msg.encoding.startswith("bayer_") else 3)
    dtype = "<u2" if msg.encoding in ("16UC1", "mono16") else np.uint8
    return np.asarray(msg.data).view(dtype).reshape(msg.height, msg.width, channels).squeeze()


def _expected_pixels(variant, jpeg: np.ndarray, side: str = "left") -> np.ndarray:
    rgb = rgb_of(jpeg)
    if variant.distortion is not None:
        rgb = distorted(rgb, variant.distortion, side, cv2.INTER_LINEAR)
    if variant.images == "gray_rgb8":
        want = np.repeat(cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)[..., None], 3, axis=2)
    else:
        want = pixels_in_encoding(rgb, variant.images)
    return want if variant.rows is None else want[variant.rows[0] : variant.rows[1]]


@pytest.mark.parametrize("name", NAMES)
def test_images_are_encoded_as_named(back, name):
    variant, b = VARIANTS[name], back[name]
    src = traverse()
    for i, m in enumerate(b.on(variant.topic("left"))):
        jpeg = src.jpegs["left"][i]
        if variant.images == "compressed":
            assert m.msg.format == variant.jpeg_format
            np.testing.assert_array_equal(m.msg.data, jpeg)  # image_transport's bytes, untouched
            continue
        want = _expected_pixels(variant, jpeg)
        encoding = "rgb8" if variant.images == "gray_rgb8" else variant.images
        assert m.msg.encoding == encoding and m.msg.step == want[0].nbytes
        np.testing.assert_array_equal(_pixels(m.msg), want)
    if variant.images == "rgb8" and variant.distortion is None:  # the traverse's own pixels (OpenCV's decoder)
        bgr = cv2.imdecode(src.jpegs["left"][0], cv2.IMREAD_COLOR)[variant.rows[0] : variant.rows[1]]
        np.testing.assert_array_equal(_pixels(b.on(variant.topic("left"))[0].msg), bgr[..., ::-1])


@pytest.mark.parametrize("name", sorted(ENCODING_VARIANTS))
def test_each_camera_encoding_is_recorded_as_its_driver_publishes_it(corpus_recordings, name):
    variant = ENCODING_VARIANTS[name]
    b = read_back(corpus_recordings(name))
    (left,) = [m for m in b.on(variant.topic("left"))][:1]
    if variant.images == "png16":  # image_transport's 16-bit PNG of a mono16 camera
        assert left.msg.format == "mono16; png compressed mono16"
        png = cv2.imdecode(np.asarray(left.msg.data), cv2.IMREAD_UNCHANGED)
        assert png.dtype == np.uint16
        np.testing.assert_array_equal(
            png, _expected_pixels(replace(variant, images="mono16"), traverse().jpegs["left"][0])
        )
        return
    assert left.msg.encoding == variant.images and left.msg.is_bigendian == 0
    np.testing.assert_array_equal(_pixels(left.msg), _expected_pixels(variant, traverse().jpegs["left"][0]))


@pytest.mark.parametrize("name", ["ros2_mcap_raw_plumb_bob", "ros2_mcap_raw_rational_polynomial"])
def test_raw_distorted_images_rectify_with_opencv_to_the_traverse(back, name):
    """The oracle of the raw pairs: OpenCV's own rectification (initUndistortRectifyMap with the recorded K, D, R, P)
    of each raw image gives back the traverse's rectified image, inside the part the raw camera sees."""
    variant, b = VARIANTS[name], back[name]
    for side in ("left", "right"):
        info = b.on(f"/stereo/{side}/camera_info")[0].msg
        assert info.distortion_model == variant.distortion
        k, d, r, p = (np.array(getattr(info, f), np.float64) for f in "kdrp")
        raw = _pixels(b.on(variant.topic(side))[0].msg)
        mx, my = cv2.initUndistortRectifyMap(
            k.reshape(3, 3), d, r.reshape(3, 3), p.reshape(3, 4), (info.width, info.height), cv2.CV_32FC1
        )
        rectified = cv2.remap(raw, mx, my, cv2.INTER_LINEAR)
        want = rgb_of(traverse().jpegs[side][0])[variant.rows[0] : variant.rows[1]]
        inside = (mx > 2) & (mx < info.width - 3) & (my > 2) & (my < info.height - 3)
        inside &= (rectified > 0).all(axis=2)
        assert inside.mean() > 0.8
        diff = np.abs(rectified.astype(int) - want.astype(int))[inside]
        assert np.median(diff) <= 2 and np.percentile(diff, 95) <= 20, side
        assert np.abs(raw.astype(int) - want.astype(int)).mean() > 3 * diff.mean()  # the raw image is distorted


def test_the_zed_topic_set_takes_a_remap_per_input(built, back):
    variant, b = VARIANTS["ros2_mcap_zed_bgra8_remap"], back["ros2_mcap_zed_bgra8_remap"]
    assert {c.topic for c in b.connections} == {ZED_TOPICS[r] for r in variant.roles}
    assert b.on(ZED_TOPICS["left"])[0].msg.encoding == "bgra8"
    assert variant.remaps() == [
        "/zed/zed_node/left/image_rect_color=rover/stereo/left/image_raw",
        "/zed/zed_node/left/camera_info=rover/stereo/left/camera_info",
        "/zed/zed_node/right/image_rect_color=rover/stereo/right/image_raw",
        "/zed/zed_node/right/camera_info=rover/stereo/right/camera_info",
        "/zed/zed_node/odom=rover/odom",
        "/zed/zed_node/left/labels=rover/stereo/left/labels",
    ]


@pytest.mark.parametrize("name", NAMES)
def test_camera_info_matches_the_images(back, name):
    variant, b = VARIANTS[name], back[name]
    info = b.on("/stereo/left/camera_info")[0].msg
    k = info.K if hasattr(info, "K") else info.k
    height = 480 if variant.rows is None else ROI_ROWS[1] - ROI_ROWS[0]
    assert (info.width, info.height) == (640, height)
    assert k[5] == pytest.approx(239.5 - (0 if variant.rows is None else ROI_ROWS[0]))
    if variant.images != "compressed":
        image = b.on(variant.topic("left"))[0].msg
        assert (image.width, image.height) == (info.width, info.height)
    if variant.distortion is None:
        assert not np.any(info.D if hasattr(info, "D") else info.d)
    else:
        _, d, r, _ = raw_camera(traverse().infos["left"], variant.distortion, "left")
        np.testing.assert_array_equal(info.d, d)
        np.testing.assert_array_equal(np.reshape(info.r, (3, 3)), r)
    if variant.labels:
        labels = b.on("/stereo/left/labels")[0].msg
        assert (labels.encoding, labels.width, labels.height) == ("mono8", info.width, info.height)
        assert set(np.unique(np.asarray(labels.data))) <= {0, 1, 2, 255}


# ------------------------------------------------------------------------------------------------ read by ours


@pytest.mark.parametrize("name", NAMES)
def test_open_recording_summary_counts_every_topic(built, name):
    variant = VARIANTS[name]
    summary = open_recording(built[name]).summary()
    assert summary.format == ("ros1" if variant.container == "ros1" else "rosbag2")
    counts = {t: s.count for t, s in summary.topics.items()}
    poses = {"tf50": ("tf", ODOM_COUNT), "odom50": ("odom", ODOM_COUNT), "odom_late": ("odom", N_FRAMES)}
    cameras = ("left", "right", "left_info", "right_info") if variant.stereo else ("left", "left_info")
    want = {variant.topic(r).lstrip("/"): N_FRAMES for r in cameras}
    if variant.stereo:
        want[variant.topic("right").lstrip("/")] -= len(variant.lost_right)
        want[variant.topic("right_info").lstrip("/")] -= len(variant.lost_right)
    if variant.odometry_until_s:  # 50 Hz from 7 ms before the first frame to the stop
        poses["odom50"] = ("odom", int(np.ceil((variant.odometry_until_s * 1e9 + 7_000_000) / ODOM_PERIOD_NS)))
    want |= {"tf_static": 1} if variant.mount else {}
    want |= {poses[variant.pose][0]: poses[variant.pose][1]}
    if variant.labels:
        want["stereo/left/labels"] = N_FRAMES
    assert counts == want
    assert summary.message_count == sum(want.values())


def test_remaps_put_the_topics_under_the_namespace(built):
    assert remaps_for(built["ros2_mcap_compressed_tf_only"]) == [
        "/stereo/left/camera_info=rover/stereo/left/camera_info",
        "/stereo/left/image_raw/compressed=rover/stereo/left/image_raw/compressed",
        "/stereo/left/labels=rover/stereo/left/labels",
        "/stereo/right/camera_info=rover/stereo/right/camera_info",
        "/stereo/right/image_raw/compressed=rover/stereo/right/image_raw/compressed",
    ]
    assert "/odom=rover/odom" in remaps_for(built["ros1_bgr8_odom50"])
    assert Counter(r.split("=")[0] for n in NAMES for r in remaps_for(built[n]))["/tf_static"] == 0
