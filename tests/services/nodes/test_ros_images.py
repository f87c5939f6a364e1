"""The ``ros-images`` service: class-id images, JPEG overlays and patch clouds, checked by numpy and by Foxglove's own
decoders (``tests/js/decode_results.mjs`` under node) on a results MCAP of the bundled traverse."""

from __future__ import annotations

import json
import shutil
import subprocess
import time
from collections import Counter
from pathlib import Path

import cv2
import numpy as np
import pytest

from pipeline.classes import BEACH, UNKNOWN
from pipeline.features.frame import FrameFeatures
from pipeline.features.patches import PatchGrid
from schemas import topics as T
from schemas.clouds import structured_cloud_array
from schemas.images import compressed_image_array, compressed_image_msg, image_array
from services.io.bundles import BundleInfo
from services.io.messages import classes_msg, features_from_msg, features_msg
from services.io.recording_writer import RecordingWriter
from services.nodes import ros_images
from services.nodes.replay import recording_envelopes, stamp_envelopes
from services.nodes.ros_images import OVERLAY_STEP, RosImagesNode, default_sources
from services.nodes.stages import learning_runs, run_in_process, stream_models
from services.runtime.config import load_config
from services.runtime.node import Envelope, collect, out
from services.runtime.paths import REPO_ROOT
from services.viewer.foxglove import class_overlay

JS = REPO_ROOT / "tests" / "js"
FRAMES = 4
H, W = 8, 12
IDS = np.full((H, W), -1, np.int32)
IDS[4:, :6], IDS[4:, 6:], IDS[2:4, 3:9] = 0, 1, 2
GRID = PatchGrid(
    ids=IDS,
    n_patches=3,
    cells=np.array([[0, 0], [0, 1], [1, 0]], np.int32),
    counts=np.bincount(IDS[IDS >= 0]),
    cell_size=0.2,
    kind="ground",
)


# ---------------------------------------------------------------------------------------------------------------
# the node on a synthetic frame


def _frame_features(grid: PatchGrid, seq: int) -> FrameFeatures:
    """Frame ``seq``'s features on ``grid`` (stamp seq + 1 s): zero colour and texture means, no range."""
    n = grid.n_patches
    return FrameFeatures(
        sequence=seq,
        stamp_ns=(seq + 1) * 10**9,
        grid=grid,
        color=None,
        texture=None,
        patch_color=np.zeros((n, 3)),
        patch_texture=np.zeros((n, 3)),
        patch_range=np.full((n, 3), np.nan),
        has_range=False,
        coverage=1.0,
        cell_centers=grid.cell_centers(),
        rover_xy=np.zeros(2),
        camera_to_world=np.eye(4),
    )


def _frame(seq: int, *, abstain: str = "", sources=("color", "bayes")) -> dict[str, Envelope]:
    f = _frame_features(GRID, seq)
    envs = {"features": out(T.FEATURES, features_msg(f, source_time=1.0), seq, 1.0)}
    left = np.full((H, W, 3), 100, np.uint8)
    envs["left"] = out(
        T.LEFT_IMAGE_COMPRESSED, compressed_image_msg(left, fmt="png", stamp_ns=f.stamp_ns, frame_id="cam"), seq, 1.0
    )
    post = np.array([[0.8, 0.1, 0.1], [0.1, 0.2, 0.7], [0.2, 0.6, 0.2]], np.float32)
    for s in sources:
        msg = classes_msg(
            method=s,
            class_names=BEACH.names,
            features=f,
            posteriors=post,
            confidence=np.array([0.9, 0.5, 0.25], np.float32),
            source_time=1.0,
            abstained=abstain if s == "color" else "",
        )
        envs[s] = out(T.ROS_IMAGE_SOURCES[s], msg, seq, 1.0)
    return envs


def test_a_frame_makes_ids_overlays_and_one_cloud_once_its_sources_came() -> None:
    node = RosImagesNode(("color", "bayes"))
    envs = _frame(0)
    outs = collect(node, [envs["features"], envs["color"], envs["left"], envs["bayes"]])
    counts = Counter(e.topic for e in outs)
    assert counts == {
        T.CLASS_IDS["color"]: 1,
        T.CLASS_OVERLAY["color"]: 1,
        T.CLASS_IDS["bayes"]: 1,
        T.CLASS_OVERLAY["bayes"]: 1,
        T.PATCH_CLOUD: 1,
    }
    ids = image_array(next(e for e in outs if e.topic == T.CLASS_IDS["bayes"]).decode())
    expected = np.full((H, W), UNKNOWN, np.uint8)
    expected[4:, :6], expected[4:, 6:], expected[2:4, 3:9] = 0, 2, 1
    np.testing.assert_array_equal(ids, expected)
    overlay = next(e for e in outs if e.topic == T.CLASS_OVERLAY["bayes"]).decode()
    assert overlay.format == "rgb8; jpeg compressed bgr8" and overlay.header.frame_id == "cam"
    assert compressed_image_array(overlay).shape == (-(-H // OVERLAY_STEP), -(-W // OVERLAY_STEP), 3)
    cloud = structured_cloud_array(next(e for e in outs if e.topic == T.PATCH_CLOUD).decode())
    assert cloud.dtype.names == ("x", "y", "z", "confidence_color", "confidence_bayes", "class_color", "class_bayes")
    np.testing.assert_array_equal(cloud["class_bayes"], [0, 2, 1])
    np.testing.assert_allclose(cloud[["x", "y"]].tolist(), GRID.cell_centers(), rtol=1e-6)
    # a re-sent frame makes nothing again
    assert collect(node, list(envs.values())) == [] and node.stats.duplicates == 4


def test_nothing_is_made_for_topics_nobody_listens_to() -> None:
    node = RosImagesNode(("color", "bayes"))
    node.listened = {T.CLASS_IDS["bayes"]}.__contains__
    outs = collect(node, list(_frame(0).values()))
    assert [e.topic for e in outs] == [T.CLASS_IDS["bayes"]]


def test_whether_a_topic_is_listened_to_is_asked_once_within_listen_s(monkeypatch) -> None:
    node = RosImagesNode(("color", "bayes"))
    asked: Counter = Counter()
    listening = {T.CLASS_IDS["bayes"]}
    node.listened = lambda topic: asked.update([topic]) or topic in listening
    outs = collect(node, [env for seq in range(3) for env in _frame(seq).values()])
    assert {e.topic for e in outs} == {T.CLASS_IDS["bayes"]} and len(outs) == 3
    assert set(asked) == set(node.optional_outputs) and set(asked.values()) == {1}  # 3 frames of 4 inputs each
    listening.add(T.CLASS_OVERLAY["color"])  # a subscriber comes: its frames follow once the status is old
    monkeypatch.setattr(ros_images, "LISTEN_S", 0.0)
    node._listening.clear()
    outs = collect(node, list(_frame(3).values()))
    assert {e.topic for e in outs} == {T.CLASS_IDS["bayes"], T.CLASS_OVERLAY["color"]}


def test_an_abstaining_source_has_no_classes_and_a_missing_one_leaves_its_fields_unknown() -> None:
    node = RosImagesNode(("color", "bayes", "meta"))
    envs = _frame(0, abstain="gray_input: a gray image")
    outs = collect(node, list(envs.values()))
    ids = image_array(next(e for e in outs if e.topic == T.CLASS_IDS["color"]).decode())
    assert (ids == UNKNOWN).all()
    assert T.PATCH_CLOUD not in {e.topic for e in outs}  # meta has not come yet
    later = [env for seq in range(1, 1 + ros_images.KEEP_FRAMES) for env in _frame(seq).values()]
    outs = collect(node, later)
    clouds = [e for e in outs if e.topic == T.PATCH_CLOUD]
    assert sorted(e.sequence for e in clouds)[0] == 0  # frame 0's cloud went when it became too old
    cloud = structured_cloud_array(next(e for e in clouds if e.sequence == 0).decode())
    assert (cloud["class_meta"] == UNKNOWN).all() and np.isnan(cloud["confidence_meta"]).all()
    assert (cloud["class_color"] == UNKNOWN).all()  # abstained
    np.testing.assert_array_equal(cloud["class_bayes"], [0, 2, 1])
    assert node.stats.reasons["dropped.incomplete"] >= 1 and "no meta" in node.stats.last_error


def test_a_source_late_on_a_loaded_machine_still_gets_its_overlay_and_the_cloud_waits_after_the_last_input(
    monkeypatch,
) -> None:
    """Two busy loops beside the demo: the colour stage's first classes came 2.2 s after their features. The frame
    waits :data:`WAIT_S` from its last input, so they still make their overlay and the cloud goes once, complete; a
    source that never comes lets the cloud go without it once that long passed with nothing of the frame coming."""
    clock = [100.0]
    monkeypatch.setattr(ros_images.time, "monotonic", lambda: clock[0])
    node = RosImagesNode(("color", "bayes"))
    envs = _frame(0)
    assert collect(node, [envs["features"], envs["left"], envs["bayes"]])
    clock[0] += 2.2  # the colour stage's first frame on the loaded machine
    assert list(node.idle()) == []
    outs = collect(node, [envs["color"]])
    assert Counter(e.topic for e in outs)[T.CLASS_OVERLAY["color"]] == 1
    assert [e.topic for e in outs].count(T.PATCH_CLOUD) == 1 and "dropped.incomplete" not in node.stats.reasons
    later = _frame(1)
    collect(node, [later["features"], later["left"]])
    clock[0] += ros_images.WAIT_S - 0.1
    assert collect(node, [later["bayes"]])  # its overlay; the frame's wait starts again
    clock[0] += ros_images.WAIT_S - 0.1
    assert list(node.idle()) == []
    clock[0] += 0.2
    clouds = [e for e in node.idle() if e.topic == T.PATCH_CLOUD]
    assert [e.sequence for e in clouds] == [1] and node.stats.reasons["dropped.incomplete"] == 1
    assert "frame 1: no color after" in node.stats.last_error


@pytest.mark.parametrize("step", [1, 2, 3])
def test_an_overlay_is_the_blend_of_the_left_pixels_and_class_ids_at_its_step(step) -> None:
    """Every ``step``-th pixel of the picture blended with the class colour of the same pixel's id (JPEG-lossy)."""
    node = RosImagesNode(("bayes",), overlay_step=step, jpeg_quality=100)
    envs = _frame(0, sources=("bayes",))
    outs = collect(node, [envs["features"], envs["bayes"], envs["left"]])
    ids = image_array(next(e for e in outs if e.topic == T.CLASS_IDS["bayes"]).decode())
    overlay = compressed_image_array(next(e for e in outs if e.topic == T.CLASS_OVERLAY["bayes"]).decode())
    left = compressed_image_array(envs["left"].decode())
    expected = class_overlay(np.ascontiguousarray(left[::step, ::step]), ids[::step, ::step], BEACH.names)
    assert overlay.shape == expected.shape == (-(-H // step), -(-W // step), 3)
    assert np.abs(overlay.astype(int) - expected).mean() < 6  # quality 100: the JPEG's own error only
    with pytest.raises(ValueError, match="overlay_step"):
        RosImagesNode(("bayes",), overlay_step=0)


@pytest.mark.parametrize("step", [2, 4])
def test_a_jpeg_left_is_decoded_at_the_overlay_step(step) -> None:
    """A JPEG that needs no rectification is decoded by libjpeg at the step (each pixel the mean of its block):
    the overlay is the blend of that picture and the class ids at the step."""
    h, w = 64, 96
    ids = np.repeat(np.repeat(np.arange(12, dtype=np.int32).reshape(3, 4), h // 3 + 1, 0), w // 4, 1)[:h]
    grid = PatchGrid(
        ids=ids,
        n_patches=12,
        cells=np.column_stack((np.arange(12) // 4, np.arange(12) % 4)).astype(np.int32),
        counts=np.bincount(ids.ravel()),
        cell_size=0.2,
        kind="ground",
    )
    yy, xx = np.mgrid[:h, :w]
    left = np.dstack((2 * xx, 3 * yy, xx + yy)).clip(0, 255).astype(np.uint8)  # smooth: JPEG keeps it
    f = _frame_features(grid, 0)
    post = np.eye(3, dtype=np.float32)[np.arange(12) % 3]
    classes = classes_msg(
        method="bayes",
        class_names=BEACH.names,
        features=f,
        posteriors=post,
        confidence=np.full(12, 0.9, np.float32),
        source_time=1.0,
    )
    jpeg = compressed_image_msg(left, fmt="jpeg", quality=100, stamp_ns=f.stamp_ns, frame_id="cam")
    node = RosImagesNode(("bayes",), overlay_step=step, jpeg_quality=100)
    outs = collect(
        node,
        [
            out(T.FEATURES, features_msg(f, source_time=1.0), 0, 1.0),
            out(T.FUSED["bayes"], classes, 0, 1.0),
            out(T.LEFT_IMAGE_COMPRESSED, jpeg, 0, 1.0),
        ],
    )
    overlay = compressed_image_array(next(e for e in outs if e.topic == T.CLASS_OVERLAY["bayes"]).decode())
    block_means = cv2.resize(compressed_image_array(jpeg), (w // step, h // step), interpolation=cv2.INTER_AREA)
    expected = class_overlay(block_means, np.ascontiguousarray(paint_ids(ids)[::step, ::step]), BEACH.names)
    assert overlay.shape == expected.shape == (h // step, w // step, 3)
    assert np.abs(overlay.astype(int) - expected).mean() < 4  # the two JPEGs' own error (chroma at half size)


def paint_ids(ids: np.ndarray) -> np.ndarray:
    """The class ids of the patches of the JPEG test (patch i is class i mod 3)."""
    return (ids % 3).astype(np.uint8)


def test_a_left_image_of_another_size_is_refused_by_name() -> None:
    node = RosImagesNode(("bayes",))
    envs = _frame(0, sources=("bayes",))
    envs["left"] = out(
        T.LEFT_IMAGE_COMPRESSED,
        compressed_image_msg(np.zeros((4, 4, 3), np.uint8), fmt="png", stamp_ns=10**9, frame_id="cam"),
        0,
        1.0,
    )
    collect(node, [envs["features"], envs["bayes"], envs["left"]])
    assert node.stats.bad == 1 and "4x4" in node.stats.last_error


def test_sources_must_have_topics() -> None:
    assert default_sources(("color", "range"), ("bayes",), learned=True) == ("color", "range", "learned", "bayes")
    with pytest.raises(ValueError, match="wavelet"):
        default_sources(("wavelet",), ())


# ---------------------------------------------------------------------------------------------------------------
# the bundled traverse through the chain and this node, into a results MCAP


@pytest.fixture(scope="module")
def results(tmp_path_factory) -> tuple[Path, list[Envelope], tuple[str, ...], float]:
    """The first frames of the bundled traverse through every stage and the node, recorded: (file, everything
    published, the sources, the node's CPU seconds a frame)."""
    config = load_config(None)
    models = stream_models(config)
    learned = learning_runs(config, BundleInfo.of(models).class_names)
    sources = default_sources(models.modalities_, config.fuse.methods, learned=learned)
    inputs = []
    for i, envs in enumerate(recording_envelopes(REPO_ROOT / "recordings" / "beach.mcap")):
        if i >= FRAMES:
            break
        inputs += stamp_envelopes(envs)
    published = list(run_in_process(config, inputs, models))
    node = RosImagesNode(sources)
    node.warm_up()
    wanted = [e for e in published if e.topic in node.inputs]
    started = time.process_time()
    mine = collect(node, wanted)
    cpu = (time.process_time() - started) / FRAMES
    path = tmp_path_factory.mktemp("ros_images") / "results.mcap"
    with RecordingWriter(path) as w:
        for env in (*published, *mine):
            if env.topic in (*T.WHEEL_IMU.values(), *T.WHEEL_STATE.values()):
                continue
            w.write_raw(T.topic(env.topic), env.typename, env.encode(), log_time_ns=_stamp(env))
    return path, [*published, *mine], sources, cpu


def _stamp(env: Envelope) -> int:
    header = getattr(env.decode(), "header", None)
    return 0 if header is None else header.stamp.sec * 10**9 + header.stamp.nanosec


def test_every_frame_has_its_images_at_the_left_size_and_one_point_per_patch(results) -> None:
    _, envs, sources, cpu = results
    features = {e.sequence: e.parsed(features_from_msg) for e in envs if e.topic == T.FEATURES}
    assert sorted(features) == list(range(FRAMES))
    for source in sources:
        ids = [e for e in envs if e.topic == T.CLASS_IDS[source]]
        overlays = [e for e in envs if e.topic == T.CLASS_OVERLAY[source]]
        assert sorted(e.sequence for e in ids) == sorted(e.sequence for e in overlays) == list(range(FRAMES)), source
        labels = {e.sequence: np.asarray(e.decode().labels) for e in envs if e.topic == T.ROS_IMAGE_SOURCES[source]}
        for e in ids:
            grid = features[e.sequence].grid
            image = image_array(e.decode())
            assert image.shape == grid.ids.shape == (480, 640)
            inside = grid.ids >= 0
            np.testing.assert_array_equal(image[inside], labels[e.sequence][grid.ids[inside]])
            assert (image[~inside] == UNKNOWN).all()
        for e in overlays:
            assert cv2.imdecode(np.asarray(e.decode().data), cv2.IMREAD_COLOR).shape == (240, 320, 3)  # step 2
    clouds = [e for e in envs if e.topic == T.PATCH_CLOUD]
    assert sorted(e.sequence for e in clouds) == list(range(FRAMES))
    for e in clouds:
        points = structured_cloud_array(e.decode())
        assert len(points) == features[e.sequence].grid.n_patches
        assert e.decode().header.frame_id == "odom"
    assert cpu < 0.5, f"{1000 * cpu:.0f} ms of CPU a frame"  # ~25-40 ms on two shared cores; a loose bound


def _node_modules() -> str | None:
    """Why the node decoders cannot run here, or None."""
    if shutil.which("node") is None:
        return "node is not installed (make js-deps installs nodejs and npm where it can)"
    missing = [
        m
        for m in ("@mcap/core", "@mcap/support", "@foxglove/rosmsg", "@foxglove/rosmsg2-serialization")
        if not (JS / "node_modules" / m / "package.json").is_file()
    ]
    return f"tests/js/node_modules lacks {', '.join(missing)} (run make js-deps)" if missing else None


def test_foxglove_decoders_read_the_class_images_overlays_cloud_and_map(results) -> None:
    if (why := _node_modules()) is not None:
        pytest.skip(why)
    path, envs, sources, _ = results
    run = subprocess.run(
        ["node", str(JS / "decode_results.mjs"), str(path)], capture_output=True, text=True, timeout=120, check=False
    )
    assert run.returncode == 0, run.stderr
    topics = json.loads(run.stdout)["topics"]
    ns = "/" + T.DEFAULT_NAMESPACE + "/"
    features = {str(_stamp(e)): e.parsed(features_from_msg) for e in envs if e.topic == T.FEATURES}
    left = topics[ns + T.LEFT_IMAGE_COMPRESSED]["messages"]
    assert {(m["width"], m["height"]) for m in left} == {(640, 480)}
    for source in sources:
        ids = topics[ns + T.CLASS_IDS[source]]
        assert ids["schema"] == "sensor_msgs/msg/Image" and ids["count"] == FRAMES
        assert {(m["width"], m["height"], m["encoding"], m["step"]) for m in ids["messages"]} == {
            (640, 480, "mono8", 640)
        }
        for m in ids["messages"]:  # the pixels of no patch are 255, as many as the patch map has
            assert m["values"].get("255", 0) >= int((features[m["stamp"]].grid.ids < 0).sum())
        overlay = topics[ns + T.CLASS_OVERLAY[source]]
        assert overlay["schema"] == "sensor_msgs/msg/CompressedImage" and overlay["count"] == FRAMES
        assert {(m["width"], m["height"], m["format"]) for m in overlay["messages"]} == {
            (320, 240, "rgb8; jpeg compressed bgr8")
        }
    cloud = topics[ns + T.PATCH_CLOUD]
    assert cloud["schema"] == "sensor_msgs/msg/PointCloud2" and cloud["count"] == FRAMES
    names = ["x", "y", "z", *(f"confidence_{s}" for s in sources), *(f"class_{s}" for s in sources)]
    classes = {
        (str(_stamp(e)), s): np.asarray(e.decode().labels)
        for s in sources
        for e in envs
        if e.topic == T.ROS_IMAGE_SOURCES[s]
    }
    for m in cloud["messages"]:
        assert [f["name"] for f in m["fields"]] == names and m["frame_id"] == "odom"
        grid = features[m["stamp"]].grid
        assert m["points"] == grid.n_patches
        np.testing.assert_allclose(np.array([m["values"]["x"], m["values"]["y"]]).T, grid.cell_centers(), atol=1e-5)
        for s in sources:
            np.testing.assert_array_equal(m["values"][f"class_{s}"], classes[(m["stamp"], s)])
    grid_map = topics[ns + T.MAP]
    assert grid_map["schema"] == "grid_map_msgs/msg/GridMap" and grid_map["count"] >= 1
    assert "cost" in grid_map["messages"][-1]["layers"]
    occupancy = topics[ns + T.MAP_OCCUPANCY]
    assert occupancy["schema"] == "nav_msgs/msg/OccupancyGrid" and occupancy["count"] == grid_map["count"]
    last = occupancy["messages"][-1]
    assert last["cells"] == last["width"] * last["height"] > 0
    assert all(int(v) == -1 or 0 <= int(v) <= 100 for v in last["values"])


def test_the_foxglove_layout_shows_topics_the_pipeline_publishes() -> None:
    layout = json.loads((REPO_ROOT / "deploy" / "foxglove" / "terrain-layout.json").read_text())
    panels = layout["configById"]

    def relative(full: str) -> str:
        return T.relative(full.lstrip("/"), T.DEFAULT_NAMESPACE)

    images = {relative(c["imageMode"]["imageTopic"]) for k, c in panels.items() if k.startswith("Image!")}
    assert {T.CLASS_OVERLAY[s] for s in T.ROS_IMAGE_SOURCES if s != "block"} <= images
    assert all(T.TOPIC_TYPES[t] == "sensor_msgs/msg/CompressedImage" for t in images)
    scene = {relative(t): c for t, c in panels["3D!map"]["topics"].items()}
    assert scene[T.PATCH_CLOUD]["visible"] and scene[T.PATCH_CLOUD]["colorField"] == "class_bayes"
    assert scene[T.MAP_OCCUPANCY]["visible"] and T.MAP in scene
    tabs = {tab["layout"] for c in panels.values() for tab in c.get("tabs", ())}

    def leaves(node) -> set[str]:
        return {node} if isinstance(node, str) else leaves(node["first"]) | leaves(node["second"])

    assert leaves(layout["layout"]) | tabs == set(panels)  # every panel is placed, and only those
