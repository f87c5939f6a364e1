"""The entities one labelled frame puts in the .rrd, pinned path by path with hand-computed values."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from rerun.chunk import RrdReader

from pipeline.features.patches import paint_patches
from schemas import images
from schemas import topics as T
from schemas.codec import header, make
from services.io.messages import ModelVersionData, model_version_msg
from services.nodes.view import ViewNode
from services.runtime.node import Envelope, out, run
from services.viewer.sinks import open_sink
from tests.services.nodes.test_view import CLASSES, GRID, N_PATCHES, T0, _features, _pose, _wire

TRUTH = (np.arange(N_PATCHES) % 3).astype(np.uint8)  # patch i is class i mod 3
LEARNED = TRUTH.copy()
LEARNED[[0, 5]] = (TRUTH[[0, 5]] + 1) % 3  # two patches wrong: 10 of 12 right
CENTERS = np.column_stack((np.arange(N_PATCHES), np.zeros(N_PATCHES))).astype(np.float32)  # patch i at x = i m
# the rover at the origin: the far field (4-8 m) is patches 4..8, of which patch 5 is wrong: 4 of 5 right
WHEEL_CELLS = np.array([[1, 2], [3, -1]], np.int32)  # the second labelled unknown: not drawn
CELL_SIZE = 0.5


def _learned_classes(stamp: int) -> object:
    post = np.eye(3, dtype=np.float32)[LEARNED]
    return make(
        "terrain_msgs/msg/PatchClasses",
        header=header(stamp, "odom"),
        sequence=1,
        method="learned",
        class_names=CLASSES,
        modalities=["color", "texture"],
        kind="block",
        cell_size=16.0,
        rover_pose=_pose(),
        n_patches=N_PATCHES,
        cells=GRID.cells.ravel(),
        cell_centers=CENTERS.ravel(),
        posteriors=post.ravel(),
        labels=LEARNED,
        confidence=np.full(N_PATCHES, 0.9, np.float32),
        missing=np.zeros(N_PATCHES, np.uint8),
        model_version=1,
    )


def _model(stamp: int) -> object:
    state = {"coef": np.ones((2, 3)), "intercept": np.zeros(3), "mean": np.zeros(2), "scale": np.ones(2)}
    data = ModelVersionData(
        sequence=1,
        stamp_ns=stamp,
        version=1,
        class_names=tuple(CLASSES),
        state=state,
        cell_size=CELL_SIZE,
        n_seen=40,
        n_labelled=2,
        labelled_cells=WHEEL_CELLS,
        labelled_classes=np.array([1, 255], np.uint8),
        labelled_confidence=np.full(2, 0.7),
        update_ms=2.5,
    )
    return model_version_msg(data, source_time=0.0)


def _envelopes() -> list[Envelope]:
    stamp = T0 + 1_000_000_000
    labels = paint_patches(TRUTH, GRID)
    msgs = {
        T.LEFT_LABELS: images.image_msg(labels, stamp_ns=stamp, frame_id="left_camera_optical_frame"),
        T.FEATURES: _features(1, stamp),
        T.CLASS_LEARNED: _learned_classes(stamp),
        T.LEARN_MODEL: _model(stamp),
    }
    return [_wire(out(topic, msg, 1, 0.0)) for topic, msg in msgs.items()]


@pytest.fixture(scope="module")
def rrd(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("view_frame") / "frame.rrd"
    node = ViewNode(open_sink(save=path))
    stats = run(node, _envelopes(), lambda e: None)
    node.close()
    assert stats.bad == 0
    return path


def _chunks(path: Path, entity: str, *, static: bool = False) -> list:
    return [
        c.to_record_batch()
        for c in RrdReader(path).stream().to_chunks()
        if c.entity_path == entity and c.is_static == static
    ]


def _column(path: Path, entity: str, suffix: str) -> list:
    values = []
    for batch in _chunks(path, entity):
        name = next(n for n in batch.schema.names if n.endswith(suffix))
        values += batch.column(name).to_pylist()
    return values


def test_the_frame_logs_exactly_these_entities(rrd: Path) -> None:
    temporal, static = set(), set()
    for chunk in RrdReader(rrd).stream().to_chunks():
        (static if chunk.is_static else temporal).add(chunk.entity_path)
    assert temporal == {
        "/rover/stereo/left/labels",
        "/rover/stereo/left/patches",
        "/rover/stereo/left/classes/learned",
        "/rover/terrain/features/coverage",
        "/rover/terrain/accuracy/learned",
        "/rover/terrain/accuracy/learned_4-8m",
        "/rover/terrain/learning/model_version",
        "/rover/terrain/learning/labelled_cells",
        "/rover/terrain/learning/update_ms",
        "/rover/terrain/learn/model/wheel_labels",
    }
    assert static == {
        "/__properties",
        "/rover/base_link",
        "/rover/legend/names",
        "/rover/legend/swatches",
        "/rover/stereo/left",
        "/rover/stereo/left/patches",
        "/rover/stereo/left/classes/learned",
        "/rover/terrain/learn/model/wheel_labels",
    }


def test_the_frame_logs_these_values(rrd: Path) -> None:
    def scalars(entity: str) -> list[float]:
        return [v[0] for v in _column(rrd, entity, "Scalars:scalars")]

    assert scalars("/rover/terrain/accuracy/learned") == pytest.approx([100.0 * 10 / 12])
    assert scalars("/rover/terrain/accuracy/learned_4-8m") == pytest.approx([80.0])
    assert scalars("/rover/terrain/features/coverage") == pytest.approx([100.0])
    assert scalars("/rover/terrain/learning/model_version") == [1.0]
    assert scalars("/rover/terrain/learning/labelled_cells") == [2.0]
    assert scalars("/rover/terrain/learning/update_ms") == [2.5]
    (overlay,) = _column(rrd, "/rover/stereo/left/classes/learned", "SegmentationImage:buffer")
    h, w = GRID.ids.shape
    np.testing.assert_array_equal(np.asarray(overlay[0], np.uint8).reshape(h, w), paint_patches(LEARNED, GRID))
    (centers,) = _column(rrd, "/rover/terrain/learn/model/wheel_labels", "Boxes3D:centers")
    np.testing.assert_allclose(centers, [[1.5 * CELL_SIZE, 2.5 * CELL_SIZE, 0.02]], rtol=1e-6)  # cell centre, 2 cm up
    (class_ids,) = _column(rrd, "/rover/terrain/learn/model/wheel_labels", "Boxes3D:class_ids")
    assert class_ids == [1]
    opacity = _column(rrd, "/rover/stereo/left/patches", "SegmentationImage:opacity")
    assert [v[0] for v in opacity] == pytest.approx([0.35])
    assert _column(rrd, "/rover/terrain/accuracy/learned", "frame") == [1]


@pytest.mark.parametrize(
    "order",
    [
        (T.FEATURES, T.CLASS_LEARNED, T.LEFT_LABELS),  # the labels last: each message has its own path to the view
        (T.CLASS_LEARNED, T.FEATURES, T.LEFT_LABELS),  # the classes before their grid, the labels after both
        (T.CLASS_LEARNED, T.LEFT_LABELS, T.FEATURES),
    ],
)
def test_the_frame_is_scored_whatever_order_its_labels_grid_and_classes_come_in(tmp_path: Path, order) -> None:
    envs = {e.topic: e for e in _envelopes()}
    path = tmp_path / "frame.rrd"
    node = ViewNode(open_sink(save=path))
    stats = run(node, [envs[T.LEARN_MODEL], *(envs[t] for t in order)], lambda e: None)
    node.close()
    assert stats.bad == 0
    assert [v[0] for v in _column(path, "/rover/terrain/accuracy/learned", "Scalars:scalars")] == pytest.approx(
        [100.0 * 10 / 12]
    )
    assert [v[0] for v in _column(path, "/rover/terrain/accuracy/learned_4-8m", "Scalars:scalars")] == pytest.approx(
        [80.0]
    )
    assert _column(path, "/rover/terrain/accuracy/learned", "frame") == [1]
