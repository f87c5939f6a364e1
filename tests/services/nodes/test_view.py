"""The Rerun sink: a synthetic 3-frame stream logged to an .rrd and read back entity by entity."""

from __future__ import annotations

import argparse
import socket
import time
from collections import Counter
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import rerun as rr
from rerun.chunk import RrdReader

from pipeline.features.frame import FrameFeatures
from pipeline.features.patches import block_patches, paint_patches
from pipeline.sensors.camera import PinholeCamera
from schemas import images
from schemas import topics as T
from schemas.codec import encode, header, make
from services.cli.streaming import add_view_arguments
from services.io.camera_info import camera_info_for
from services.io.messages import features_msg
from services.nodes.view import ViewNode
from services.runtime.node import Envelope, collect, out, run
from services.viewer.layout import annotation_context
from services.viewer.sinks import open_sink

T0 = 1_700_000_000_000_000_000
W, H = 64, 48
GRID = block_patches((H, W), block=16)  # 3 x 4 image blocks
N_PATCHES = GRID.n_patches
CLASSES = ["rock", "sand", "grass"]


def _pose(x: float = 0.0, y: float = 0.0) -> object:
    return make("geometry_msgs/msg/Pose", position=make("geometry_msgs/msg/Point", x=x, y=y, z=0.0))


def _grid_map(stamp: int, rng: np.random.Generator) -> object:
    rows, cols = 5, 4  # grid_map: rows along x, columns along y
    dims = [
        make("std_msgs/msg/MultiArrayDimension", label="column_index", size=cols, stride=rows * cols),
        make("std_msgs/msg/MultiArrayDimension", label="row_index", size=rows, stride=rows),
    ]
    layout = make("std_msgs/msg/MultiArrayLayout", dim=dims, data_offset=0)
    majority = rng.integers(0, 3, size=rows * cols).astype(np.float32)
    majority[3] = np.nan
    cost = rng.random(rows * cols).astype(np.float32)
    data = [make("std_msgs/msg/Float32MultiArray", layout=layout, data=v) for v in (majority, cost)]
    info = make(
        "grid_map_msgs/msg/GridMapInfo", resolution=0.2, length_x=rows * 0.2, length_y=cols * 0.2, pose=_pose(1.0, 0.5)
    )
    return make(
        "grid_map_msgs/msg/GridMap",
        header=header(stamp, "odom"),
        info=info,
        layers=["majority", "cost"],
        basic_layers=["majority"],
        data=data,
    )


def _diagnostics(stamp: int, frame: int) -> object:
    values = {
        "in": 10 * frame,
        "out": 10 * frame,
        "dropped": 0,
        "bad": 0,
        "bad.no_pose": 1,
        "processing_ms_p50": 12.5,
        "processing_ms_p99": 30.0,
        "latency_ms_p50": 40.0,
        "latency_ms_p99": "nan",
    }
    status = make(
        "diagnostic_msgs/msg/DiagnosticStatus",
        level=0,
        name="fuse",
        message="ok",
        values=[make("diagnostic_msgs/msg/KeyValue", key=k, value=str(v)) for k, v in values.items()],
    )
    return make("diagnostic_msgs/msg/DiagnosticArray", header=header(stamp, ""), status=[status])


def _features(seq: int, stamp: int) -> object:
    n = N_PATCHES
    f = FrameFeatures(
        sequence=seq,
        stamp_ns=stamp,
        grid=GRID,
        color=None,
        texture=None,
        patch_color=np.zeros((n, 3), np.float32),
        patch_texture=np.zeros((n, 3), np.float32),
        patch_range=np.full((n, 3), np.nan, np.float32),
        has_range=False,
        coverage=1.0,
        cell_centers=None,
        rover_xy=None,
        camera_to_world=np.eye(4),
    )
    return features_msg(f, source_time=0.0)


def _frame(seq: int, rng: np.random.Generator) -> list[Envelope]:
    """One frame's messages; the bayes labels are the patch truth but for patch 0 (accuracy (n - 1) / n); in frame
    3 the fused classes come before the features (painted once the grid arrives)."""
    stamp = T0 + seq * 1_000_000_000
    rgb = rng.integers(0, 256, size=(H, W, 3), dtype=np.uint8)
    truth = rng.integers(0, 3, size=N_PATCHES).astype(np.uint8)
    labels = paint_patches(truth, GRID)
    bayes = truth.copy()
    bayes[0] = (truth[0] + 1) % 3
    disparity = rng.uniform(1, 32, size=(H, W)).astype(np.float32)
    disparity[0, 0] = np.nan
    cam = PinholeCamera(width=W, height=H, fx=50.0, fy=50.0, cx=31.5, cy=23.5)
    pts = rng.normal(size=(20, 3)).astype(np.float32)
    pts[0] = np.nan
    post = rng.dirichlet(np.ones(3), size=(H, W)).astype(np.float32)
    patch_post = rng.dirichlet(np.ones(3), size=N_PATCHES).astype(np.float32)
    cells = GRID.cells
    src = 1.0e9  # a source publish time in the past: latency is logged
    msgs = {
        T.LEFT_IMAGE: images.image_msg(rgb, stamp_ns=stamp, frame_id="left_camera_optical_frame"),
        T.RIGHT_IMAGE_COMPRESSED: images.compressed_image_msg(
            rgb, fmt="jpeg", stamp_ns=stamp, frame_id="right_camera_optical_frame"
        ),
        T.LEFT_CAMERA_INFO: camera_info_for(cam, stamp_ns=stamp, frame_id="left_camera_optical_frame"),
        T.LEFT_LABELS: images.image_msg(labels, stamp_ns=stamp, frame_id="left_camera_optical_frame"),
        T.DISPARITY: make(
            "stereo_msgs/msg/DisparityImage",
            header=header(stamp, "left_camera_optical_frame"),
            image=images.image_msg(disparity, stamp_ns=stamp, frame_id="left_camera_optical_frame"),
            f=50.0,
            t=0.19,
            min_disparity=0.0,
            max_disparity=64.0,
        ),
        T.POINTS: images.pointcloud_msg(pts, stamp_ns=stamp, frame_id="base_link"),
        T.FEATURES: _features(seq, stamp),
        T.CLASS_IMAGE["color"]: make(
            "terrain_msgs/msg/ClassImage",
            header=header(stamp, "left_camera_optical_frame"),
            sequence=seq,
            modality="color",
            class_names=CLASSES,
            probabilities=images.image_msg(post, stamp_ns=stamp, frame_id="left_camera_optical_frame"),
            labels=images.image_msg(
                post.argmax(axis=2).astype(np.uint8), stamp_ns=stamp, frame_id="left_camera_optical_frame"
            ),
        ),
        T.FUSED["bayes"]: make(
            "terrain_msgs/msg/PatchClasses",
            header=header(stamp, "odom"),
            sequence=seq,
            method="bayes",
            class_names=CLASSES,
            modalities=["color", "texture", "range"],
            kind="ground",
            cell_size=0.2,
            rover_pose=_pose(0.1 * seq),
            n_patches=N_PATCHES,
            cells=cells.ravel(),
            cell_centers=((cells + 0.5) * 0.2).astype(np.float32).ravel(),
            posteriors=patch_post.ravel(),
            labels=bayes,
            confidence=np.full(N_PATCHES, 0.5, np.float32),
            missing=np.zeros(N_PATCHES, np.uint8),
        ),
        T.MAP: _grid_map(stamp, rng),
        T.ODOM: make(
            "nav_msgs/msg/Odometry",
            header=header(stamp, "odom"),
            child_frame_id="base_link",
            pose=make("geometry_msgs/msg/PoseWithCovariance", pose=_pose(0.1 * seq)),
        ),
        T.DIAGNOSTICS: _diagnostics(stamp, seq),
        T.DONE: make(
            "terrain_msgs/msg/FrameDone",
            header=header(stamp, "odom"),
            sequence=seq,
            stage="map" if seq != 2 else "features",
            ok=seq != 2,
            message="" if seq != 2 else "no_pose: test",
        ),
    }
    if seq == 3:
        msgs[T.FEATURES] = msgs.pop(T.FEATURES)
    envs = [
        out(topic, msg, 0 if topic in (T.LEFT_CAMERA_INFO, T.DIAGNOSTICS) else seq, src) for topic, msg in msgs.items()
    ]
    for env in envs:  # over the wire: CDR bytes only, decoded by the node
        env.encode()
        env.msg = None
    return envs


@pytest.fixture(scope="module")
def recording(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, ViewNode]:
    rng = np.random.default_rng(0)
    path = tmp_path_factory.mktemp("view") / "run.rrd"
    mast = make("geometry_msgs/msg/Transform", translation=make("geometry_msgs/msg/Vector3", z=0.63))
    tf = make(
        "tf2_msgs/msg/TFMessage",
        transforms=[
            make(
                "geometry_msgs/msg/TransformStamped",
                header=header(T0, "base_link"),
                child_frame_id="left_camera_optical_frame",
                transform=mast,
            )
        ],
    )
    envelopes = [out(T.TF_STATIC, tf, 0, 0.0)] + [e for seq in (1, 2, 3) for e in _frame(seq, rng)]
    node = ViewNode(open_sink(save=path))
    assert {e.topic for e in collect(node, envelopes)} <= {"terrain/shown"}  # at most the frames it has shown
    node.close()
    return path, node


def _rows(path: Path) -> tuple[Counter, Counter]:
    temporal, static = Counter(), Counter()
    for chunk in RrdReader(path).stream().to_chunks():
        (static if chunk.is_static else temporal)[chunk.entity_path] += chunk.num_rows
    return temporal, static


def test_every_entity_is_logged_once_per_frame(recording: tuple[Path, ViewNode]) -> None:
    path, node = recording
    assert node.stats.received == 1 + 3 * 13
    assert node.stats.bad == 0
    temporal, static = _rows(path)
    per_frame = [
        "/rover/stereo/left/image_raw",
        "/rover/stereo/right/image_raw/compressed",
        "/rover/stereo/left/labels",
        "/rover/stereo/left/patches",
        "/rover/stereo/left/classes/color",
        "/rover/stereo/left/classes/bayes",
        "/rover/stereo/disparity",
        "/rover/stereo/points2",
        "/rover/terrain/fused/bayes",
        "/rover/terrain/map/layers/majority",
        "/rover/terrain/map/layers/cost",
        "/rover/terrain/map/grid",
        "/rover/terrain/accuracy/bayes",
        "/rover/terrain/features/coverage",
        "/rover/diagnostics/counts/fuse/in",
        "/rover/diagnostics/processing/fuse/processing_ms_p50",
        "/rover/diagnostics/latency/fuse/latency_ms_p50",
        "/rover/diagnostics/problems/fuse/bad",
        "/rover/diagnostics/problems/fuse/bad.no_pose",
        "/rover/diagnostics/latency/view/map_shown_ms",
    ]
    assert {e: temporal[e] for e in per_frame} == dict.fromkeys(per_frame, 3)
    assert temporal["/rover/diagnostics/throughput/fuse/rate_hz"] == 2  # between reports 1-2 and 2-3
    assert temporal["/rover/diagnostics/throughput/pipeline/frames_per_s"] == 2  # from the second ended frame on
    assert "/rover/diagnostics/latency/fuse/latency_ms_p99" not in temporal  # "nan" is not a value
    assert not [e for e in temporal if e.endswith("max_posterior")]  # only on demand (posteriors=True)
    assert temporal["/rover/odom"] == 3  # its frame and the path (the rover moved 10 cm a frame)
    assert temporal["/tf/base_link"] == 3  # odometry's odom -> base_link, where a tf of base_link would go
    # static: the pinhole and the labels' context on the camera (the calibration never changed, so once), the tf,
    # one context per class map, the rover's box, the legend (once per new class set: labels, patch grid)
    assert static["/rover/stereo/left"] == 2
    for entity in (
        "/tf_static/left_camera_optical_frame",
        "/rover/stereo/left/classes/color",
        "/rover/stereo/left/classes/bayes",
        "/rover/terrain/fused/bayes",
        "/rover/terrain/map/layers",
        "/rover/base_link",
    ):
        assert static[entity] == 1, entity
    assert static["/rover/legend/swatches"] >= 1 and static["/rover/legend/names"] >= 1
    assert len(RrdReader(path).blueprints()) == 1


def _scalars(path: Path, entity: str) -> list[float]:
    values = []
    for chunk in RrdReader(path).stream().to_chunks():
        if chunk.entity_path != entity:
            continue
        batch = chunk.to_record_batch()
        col = next(n for n in batch.schema.names if "Scalars:scalars" in n)
        values += [v[0] for v in batch.column(col).to_pylist()]
    return values


def test_accuracy_against_the_labels_and_coverage_per_frame(recording: tuple[Path, ViewNode]) -> None:
    path, _ = recording
    expected = 100.0 * (N_PATCHES - 1) / N_PATCHES  # one patch of the bayes labels is wrong in every frame
    assert _scalars(path, "/rover/terrain/accuracy/bayes") == pytest.approx([expected] * 3)
    assert _scalars(path, "/rover/terrain/features/coverage") == pytest.approx([100.0] * 3)


def test_annotation_context_and_values_are_stored(recording: tuple[Path, ViewNode]) -> None:
    path, _ = recording
    chunks = {c.entity_path: c for c in RrdReader(path).stream().to_chunks() if c.is_static}
    batch = chunks["/rover/terrain/fused/bayes"].to_record_batch()
    column = next(n for n in batch.schema.names if "AnnotationContext" in n)
    text = str(batch.column(column).to_pylist())
    for name in (*CLASSES, "unknown"):
        assert name in text
    assert _scalars(path, "/rover/diagnostics/counts/fuse/in") == [10.0, 20.0, 30.0]
    assert _scalars(path, "/rover/diagnostics/problems/pipeline/frames_refused") == [0.0, 1.0, 1.0]  # frame 2


def test_annotation_context() -> None:
    ctx = annotation_context(["rock", "sand"])
    assert isinstance(ctx, rr.AnnotationContext)
    with pytest.raises(ValueError, match="classes"):
        annotation_context([f"c{i}" for i in range(256)])


def test_bad_input_is_counted_and_the_node_goes_on(tmp_path: Path) -> None:
    path = tmp_path / "bad.rrd"
    node = ViewNode(open_sink(save=path))
    rgb = np.zeros((H, W, 3), np.uint8)
    good = out(T.LEFT_IMAGE, images.image_msg(rgb, stamp_ns=T0, frame_id="cam"), 1, 0.0)
    truncated = Envelope(T.LEFT_IMAGE, "sensor_msgs/msg/Image", 2, 0.0, encode(good.msg)[:40])
    wrong = make(
        "terrain_msgs/msg/PatchClasses",
        header=header(T0, "odom"),
        class_names=CLASSES,
        n_patches=5,
        cells=np.zeros(10, np.int32),
        cell_centers=np.zeros(4, np.float32),
        posteriors=np.full(15, 1 / 3, np.float32),
        labels=np.zeros(5, np.uint8),
        confidence=np.ones(5, np.float32),
        missing=np.zeros(5, np.uint8),
    )  # 2 cell centres short
    short = out(T.FUSED["meta"], wrong, 2, 0.0)
    later = out(T.LEFT_IMAGE, images.image_msg(rgb, stamp_ns=T0 + 2, frame_id="cam"), 3, 0.0)
    stats = run(node, [good, truncated, short, later], lambda env: None)
    node.close()
    assert (stats.received, stats.bad, stats.published) == (4, 2, 0)
    assert "(field 'cell_centers'): holds 4 values, expected 10" in stats.last_error
    temporal, _ = _rows(path)
    assert temporal["/rover/stereo/left/image_raw"] == 2


def test_label_ids_outside_the_classes_are_counted_and_shown_as_unknown(tmp_path: Path) -> None:
    path = tmp_path / "labels.rrd"
    node = ViewNode(open_sink(save=path))
    ids = np.zeros((H, W), np.uint8)
    ids[:2, :3] = 200  # no beach class has id 200 (255 is unknown)
    ids[2, :3] = 255
    env = out(T.LEFT_LABELS, images.image_msg(ids, stamp_ns=T0, frame_id="cam"), 1, 0.0)
    stats = run(node, [env], lambda e: None)
    node.close()
    assert stats.bad == 1 and "class ids [200]" in stats.last_error
    temporal, _ = _rows(path)
    assert temporal["/rover/stereo/left/labels"] == 1  # the image is still shown


def _texts(path: Path, entity: str) -> list[str]:
    """The Boxes2D labels logged at ``entity``, in order."""
    values = []
    for chunk in RrdReader(path).stream().to_chunks():
        if chunk.entity_path != entity:
            continue
        batch = chunk.to_record_batch()
        col = next((n for n in batch.schema.names if n.endswith(":labels") or "Text" in n and "labels" in n), None)
        if col is not None:
            values += [v[0] for v in batch.column(col).to_pylist() if v]
    return values


def test_an_abstaining_method_clears_its_overlay_and_says_why(tmp_path: Path) -> None:
    path = tmp_path / "abstained.rrd"
    node = ViewNode(open_sink(save=path))
    rng = np.random.default_rng(1)
    envs = [e for e in _frame(1, rng) if e.topic in (T.FEATURES, T.FUSED["bayes"], T.LEFT_IMAGE)]
    stamp = T0 + 2_000_000_000
    abstained = make(
        "terrain_msgs/msg/PatchClasses",
        header=header(stamp, "odom"),
        sequence=2,
        method="bayes",
        class_names=CLASSES,
        modalities=["color"],
        kind="ground",
        cell_size=0.2,
        rover_pose=_pose(),
        n_patches=N_PATCHES,
        cells=GRID.cells.ravel(),
        cell_centers=np.zeros(2 * N_PATCHES, np.float32),
        posteriors=np.full(3 * N_PATCHES, np.nan, np.float32),
        labels=np.full(N_PATCHES, 255, np.uint8),
        confidence=np.full(N_PATCHES, np.nan, np.float32),
        missing=np.ones(N_PATCHES, np.uint8),
        abstained="all_abstained: every modality abstained (color: gray_input: test)",
    )
    envs += [out(T.FEATURES, _features(2, stamp), 2, 0.0), out(T.FUSED["bayes"], abstained, 2, 0.0)]
    envs += [e for e in _frame(3, rng) if e.topic in (T.FEATURES, T.FUSED["bayes"])]
    stats = run(node, envs, lambda e: None)
    node.close()
    assert stats.bad == 0
    temporal, _ = _rows(path)
    # frame 1 painted, frame 2 cleared (no older classes over its picture), frame 3 painted again; scored 1 and 3
    assert temporal["/rover/stereo/left/classes/bayes"] == 3
    assert _texts(path, "/rover/stereo/left/classes/bayes/abstained") == [
        "bayes abstained: all_abstained: every modality abstained (color: gray_input: test)"
    ]
    assert temporal["/rover/stereo/left/classes/bayes/abstained"] == 2  # the reason, then cleared on frame 3
    assert len(_scalars(path, "/rover/terrain/accuracy/bayes")) == 0  # no labels here: nothing scored at all


@pytest.mark.parametrize("topic", [T.LEFT_IMAGE, T.LEFT_IMAGE_RECT_COLOR])
def test_a_bayer_camera_is_shown_demosaiced_on_the_left_image(tmp_path: Path, topic: str) -> None:
    from pipeline.sensors.interleave import demosaic
    from tests.services.encodings import mosaic

    path = tmp_path / "bayer.rrd"
    node = ViewNode(open_sink(save=path))
    rgb = np.random.default_rng(2).integers(0, 256, size=(H, W, 3), dtype=np.uint8)
    raw = mosaic(rgb, "rggb")
    msg = images.image_msg(raw, encoding="bayer_rggb8", stamp_ns=T0, frame_id="cam")
    stats = run(node, [out(topic, msg, 1, 0.0)], lambda e: None)
    node.close()
    assert stats.bad == 0
    (chunk,) = [
        c
        for c in RrdReader(path).stream().to_chunks()
        if c.entity_path == "/rover/stereo/left/image_raw" and not c.is_static
    ]
    batch = chunk.to_record_batch()
    col = next(n for n in batch.schema.names if n.endswith("Image:buffer"))
    shown = np.asarray(batch.column(col).to_pylist()[0][0], dtype=np.uint8).reshape(H, W, 3)
    np.testing.assert_array_equal(shown, demosaic(raw, pattern="RGGB"))


def _listening(port: int) -> list[str]:
    """Local addresses (hex, as /proc/net/tcp{,6} give them) listening on ``port``."""
    found = []
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        if not Path(table).exists():
            continue
        for line in Path(table).read_text().splitlines()[1:]:
            local, state = line.split()[1], line.split()[3]
            if state == "0A" and int(local.rsplit(":", 1)[1], 16) == port:
                found.append(local.rsplit(":", 1)[0])
    return found


@pytest.mark.skipif(not Path("/proc/net/tcp").exists(), reason="needs Linux /proc/net/tcp")
def test_serve_binds_loopback_only(tmp_path: Path) -> None:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    node = ViewNode(open_sink(save=tmp_path / "served.rrd", serve=True, serve_port=port))
    try:
        deadline = time.monotonic() + 5
        while not _listening(port) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert _listening(port) == ["0100007F"]  # 127.0.0.1, not 0.0.0.0
    finally:
        node.close()


@pytest.mark.skipif(not Path("/proc/net/tcp").exists(), reason="needs Linux /proc/net/tcp")
def test_web_viewer_binds_loopback_only_and_serves_the_page() -> None:
    import urllib.request

    from services.viewer.sinks import WebViewer, grpc_url

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    with WebViewer(grpc_url("127.0.0.1", 9876), port=port) as viewer:
        assert _listening(port) == ["0100007F"]
        assert viewer.url == f"http://127.0.0.1:{port}/?url=rerun%2Bhttp%3A%2F%2F127.0.0.1%3A9876%2Fproxy"
        with urllib.request.urlopen(f"http://127.0.0.1:{port}/", timeout=5) as page:
            assert b"Rerun" in page.read()
    assert _listening(port) == []


def test_sinks_and_flags(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="no sink"):
        open_sink()
    parser = argparse.ArgumentParser()
    add_view_arguments(parser)
    args = parser.parse_args(["--save", str(tmp_path / "x.rrd"), "--serve"])
    assert (args.save, args.serve, args.serve_host, args.spawn, args.connect) == (
        tmp_path / "x.rrd",
        True,
        "127.0.0.1",
        False,
        None,
    )
    assert args.recording_name is None
    assert parser.parse_args(["--recording-name", "terrain demo: beach"]).recording_name == "terrain demo: beach"
    assert set(ViewNode.inputs) >= {
        T.LEFT_IMAGE,
        T.RIGHT_IMAGE_COMPRESSED,
        T.POINTS,
        T.MAP,
        T.DIAGNOSTICS,
        *T.FUSED.values(),
        *T.CLASS_IMAGE.values(),
    }


def test_main_serves_behind_zenoh_until_idle(tmp_path: Path) -> None:
    import threading

    from services.nodes.view import main
    from services.runtime.bus import BusOptions

    parser = argparse.ArgumentParser()
    add_view_arguments(parser)
    args = parser.parse_args(["--save", str(tmp_path / "live.rrd"), "--idle-timeout", "0.3"])
    result: list[int] = []
    worker = threading.Thread(target=lambda: result.append(main(args, BusOptions(mode="peer"))))
    worker.start()  # off the main thread, so serve() leaves pytest's signal handlers alone
    worker.join(timeout=15)
    assert result == [0]
    assert len(RrdReader(tmp_path / "live.rrd").blueprints()) == 1
    assert _recording_names(tmp_path / "live.rrd") == ["terrain view: live"]  # no --recording-name: the file's stem


def _recording_names(path: Path) -> list[str]:
    """The recording name properties of an .rrd (what the viewers list it as)."""
    names = []
    for chunk in RrdReader(path).stream().to_chunks():
        if chunk.entity_path == "/__properties":
            names += [n for row in chunk.to_record_batch().to_pylist() for n in row.get("RecordingInfo:name") or []]
    return names


def test_the_recording_is_named(tmp_path: Path) -> None:
    from services.viewer.sinks import default_recording_name

    node = ViewNode(open_sink(save=tmp_path / "named.rrd", recording_name="terrain demo: beach"))
    node.close()
    assert _recording_names(tmp_path / "named.rrd") == ["terrain demo: beach"]
    assert default_recording_name(Path("results/beach.rrd")) == "terrain view: beach"
    assert default_recording_name(None) == "terrain view: live"


def _odometry(stamp: int, x: float) -> object:
    return make(
        "nav_msgs/msg/Odometry",
        header=header(stamp, "odom"),
        child_frame_id="base_link",
        pose=make("geometry_msgs/msg/PoseWithCovariance", pose=_pose(x)),
    )


def _tf_message(stamp: int, parent: str, child: str, x: float) -> object:
    transform = make("geometry_msgs/msg/Transform", translation=make("geometry_msgs/msg/Vector3", x=x))
    return make(
        "tf2_msgs/msg/TFMessage",
        transforms=[
            make(
                "geometry_msgs/msg/TransformStamped",
                header=header(stamp, parent),
                child_frame_id=child,
                transform=transform,
            )
        ],
    )


def _child_frames(path: Path) -> dict[str, set[str]]:
    """Child frame -> the entities whose Transform3D defines it."""
    defined: dict[str, set[str]] = {}
    for chunk in RrdReader(path).stream().to_chunks():
        batch = chunk.to_record_batch()
        column = next((n for n in batch.schema.names if n == "Transform3D:child_frame"), None)
        for value in batch.column(column).to_pylist() if column else []:
            for child in value or []:
                defined.setdefault(child, set()).add(chunk.entity_path)
    return defined


def _translations_x(path: Path, entity: str) -> list[float]:
    """The x of every Transform3D translation logged at ``entity`` (in chunk order, not time order)."""
    xs = []
    for chunk in RrdReader(path).stream().to_chunks():
        if chunk.entity_path == entity:
            batch = chunk.to_record_batch()
            xs += [v[0][0] for v in batch.column("Transform3D:translation").to_pylist() if v]
    return xs


@pytest.mark.parametrize("tf_first", [False, True])
def test_each_child_frame_is_defined_by_one_entity(tmp_path: Path, tf_first: bool) -> None:
    """A foreign bag's odometry (child base_link) and its /tf odom -> base_link: Rerun's "two entities define the
    same child frame base_link" must not happen; once /tf has defined base_link, odometry's transform is not logged."""
    path = tmp_path / "bag.rrd"
    node = ViewNode(open_sink(save=path))
    bag = []
    for seq in (1, 2, 3):
        stamp = T0 + seq * 100_000_000
        pair = [
            out(T.ODOM, _odometry(stamp, 0.1 * seq), seq, 0.0),
            out(T.TF, _tf_message(stamp, "odom", "base_link", 10.0 + seq), seq, 0.0),
        ]
        bag += pair[::-1] if tf_first else pair
    bag.append(out(T.TF_STATIC, _tf_message(T0, "base_link", "mast", 0.5), 0, 0.0))
    stats = run(node, bag, lambda e: None)
    node.close()
    assert stats.bad == 0
    defined = _child_frames(path)
    assert defined == {"base_link": {"/tf/base_link"}, "mast": {"/tf_static/mast"}}
    odometry_first = [] if tf_first else [0.1]  # odometry's transform only before /tf named base_link
    assert sorted(_translations_x(path, "/tf/base_link")) == pytest.approx([*odometry_first, 11.0, 12.0, 13.0])
    temporal, _ = _rows(path)
    assert temporal["/rover/odom"] == 3  # the path is drawn all the same


def test_odometry_alone_defines_its_child_frame(tmp_path: Path) -> None:
    path = tmp_path / "odom.rrd"
    node = ViewNode(open_sink(save=path))
    run(node, [out(T.ODOM, _odometry(T0 + i, 0.1 * i), i, 0.0) for i in (1, 2)], lambda e: None)
    node.close()
    assert _child_frames(path) == {"base_link": {"/tf/base_link"}}
    assert sorted(_translations_x(path, "/tf/base_link")) == pytest.approx([0.1, 0.2])


def test_stereo_depth_is_millimetres_on_a_fixed_range() -> None:
    from services.viewer.convert import depth_mm

    disparity = np.array([[50.0 * 0.19 / 2.0, np.nan, -1.0, 50.0 * 0.19 / 9.5, 0.0]], np.float32)  # Z = 2 m, ..., 9.5 m
    got = depth_mm(disparity, 50.0 * 0.19, 8.0)
    assert got.dtype == np.uint16 and got.tolist() == [[2000, 0, 0, 0, 0]]  # 9.5 m is past the 8 m range: shown as none


def test_posteriors_are_logged_only_on_demand(tmp_path: Path) -> None:
    """Without ``posteriors`` the view takes the labels-only ClassImage (``terrain/class/<m>/image``), with it the
    labels-and-posteriors one (``.../posteriors``) in its place; both draw the overlay."""
    rng = np.random.default_rng(5)
    full = next(e for e in _frame(1, rng) if e.topic == T.CLASS_IMAGE["color"])
    msg = full.decode()
    labels_only = replace(full, msg=replace(msg, probabilities=make("sensor_msgs/msg/Image")), data=None)
    with_posteriors = replace(full, topic=T.CLASS_POSTERIORS["color"])
    for posteriors, env, expected in ((False, labels_only, 0), (True, with_posteriors, 1)):
        path = tmp_path / f"posteriors_{posteriors}.rrd"
        node = ViewNode(open_sink(save=path), posteriors=posteriors)
        assert (T.CLASS_POSTERIORS["color"] in node.inputs) == posteriors != (T.CLASS_IMAGE["color"] in node.inputs)
        assert collect(node, [env]) == []
        node.close()
        temporal, _ = _rows(path)
        assert temporal.get("/rover/terrain/class/color/image/max_posterior", 0) == expected
        assert temporal["/rover/stereo/left/classes/color"] == 1


BIG_W, BIG_H = 6000, 4000
TOO_LARGE = "6000x4000 = 24.0 MP > [features] max_image_pixels 3.0 MP"


def _wire(env: Envelope) -> Envelope:
    env.encode()
    env.msg = None  # CDR bytes only, as over the wire
    return env


def _entity_rows(path: Path, entity: str) -> list[tuple[int, list[str]]]:
    """(frame, component columns) of each temporal row of ``entity``, by frame (chunks come in no set order)."""
    rows = []
    for chunk in RrdReader(path).stream().to_chunks():
        if chunk.entity_path == entity and not chunk.is_static:
            batch = chunk.to_record_batch()
            columns = [n for n in batch.schema.names if ":" in n]
            rows += [(frame, columns) for frame in batch.column("frame").to_pylist()]
    return sorted(rows)


def test_images_larger_than_the_pipeline_takes_are_not_decoded(tmp_path: Path, monkeypatch, caplog) -> None:
    """A 6000x4000 raw and JPEG left image and a 6000x4000 left camera_info (24 MP > the 3 MP default): refused from
    their headers (decoding or a rectifier of them fails the test), counted bad.too_large with the size and the
    limit, logged once, the image entities cleared; a normal frame after them is shown, rectified."""
    import logging

    import cv2

    from schemas.codec import stamp_ns
    from services.viewer import cameras as view_mod

    def guarded(real):
        def call(msg, *args, **kwargs):
            if stamp_ns(msg.header) in (T0 + 1, T0 + 2) or int(getattr(msg, "width", 0)) == BIG_W:
                raise AssertionError("decoded (or rectified with) an image the size check should have refused")
            return real(msg, *args, **kwargs)

        return call

    for name in ("image_array", "camera_image", "compressed_image_array", "rectifier_of"):
        monkeypatch.setattr(view_mod, name, guarded(getattr(view_mod, name)))
    cam = PinholeCamera(width=W, height=H, fx=50.0, fy=50.0, cx=31.5, cy=23.5)
    big_cam = PinholeCamera(width=BIG_W, height=BIG_H, fx=4000.0, fy=4000.0, cx=3000.0, cy=2000.0)
    info = out(T.LEFT_CAMERA_INFO, camera_info_for(cam, stamp_ns=T0, frame_id="cam"), 0, 0.0)
    big_info = out(T.LEFT_CAMERA_INFO, camera_info_for(big_cam, stamp_ns=T0 + 3, frame_id="cam"), 3, 0.0)
    big_raw = out(
        T.LEFT_IMAGE, images.image_msg(np.zeros((BIG_H, BIG_W), np.uint8), stamp_ns=T0 + 1, frame_id="cam"), 1, 0.0
    )
    ok, jpeg = cv2.imencode(".jpg", np.full((BIG_H, BIG_W, 3), 90, np.uint8))
    assert ok
    big_jpeg = out(
        T.LEFT_IMAGE_COMPRESSED,
        make("sensor_msgs/msg/CompressedImage", header=header(T0 + 2, "cam"), format="jpeg", data=jpeg.ravel()),
        2,
        0.0,
    )
    rgb = np.random.default_rng(6).integers(0, 256, size=(H, W, 3), dtype=np.uint8)
    normal = out(T.LEFT_IMAGE, images.image_msg(rgb, stamp_ns=T0 + 4, frame_id="cam"), 4, 0.0)

    path = tmp_path / "too_large.rrd"
    node = ViewNode(open_sink(save=path))
    errors = []
    with caplog.at_level(logging.WARNING, logger=view_mod.__name__):
        for envs in ([info, big_raw], [big_jpeg], [big_info], [info, normal]):
            run(node, [_wire(e) for e in envs], lambda e: None)
            errors.append(node.stats.last_error)
    node.close()
    assert node.stats.bad == node.stats.reasons["bad.too_large"] == 3
    assert errors[:3] == [
        f"frame 1: stereo/left/image_raw: {TOO_LARGE} (not decoded, cleared)",
        f"frame 2: stereo/left/image_raw/compressed: {TOO_LARGE} (not decoded, cleared)",
        f"frame 3: stereo/left/camera_info: camera_info says {TOO_LARGE} (no rectifier built)",
    ]
    warned = [r.getMessage() for r in caplog.records if "too_large" in r.getMessage()]
    assert warned == [f"view: {errors[0]}; counted bad.too_large"]  # said once, then counted
    (cleared, c_columns), (shown, s_columns) = _entity_rows(path, "/rover/stereo/left/image_raw")
    assert (cleared, shown) == (1, 4) and "Clear:is_recursive" in c_columns and "Image:buffer" in s_columns
    # no older picture stays on the compressed entity either
    assert _entity_rows(path, "/rover/stereo/left/image_raw/compressed") == [(2, ["Clear:is_recursive"])]
    assert node._cameras.left_info is not None  # the normal calibration again: the normal frame was rectified with it


def test_max_image_pixels_none_takes_any_size(tmp_path: Path) -> None:
    """``max_image_pixels=None`` (as the pipeline's None): a 6 MP left image, beyond the default, is shown."""
    path = tmp_path / "no_limit.rrd"
    node = ViewNode(open_sink(save=path), max_image_pixels=None)
    big = out(T.LEFT_IMAGE, images.image_msg(np.zeros((2000, 3000), np.uint8), stamp_ns=T0, frame_id="cam"), 1, 0.0)
    stats = run(node, [_wire(big)], lambda e: None)
    node.close()
    assert stats.bad == 0
    ((frame, columns),) = _entity_rows(path, "/rover/stereo/left/image_raw")
    assert frame == 1 and "Image:buffer" in columns
