"""The rover's drawn path: a point every 5 cm, halved when full, as the straightforward list of points would be."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import rerun as rr

from pipeline.classes import BEACH
from schemas import codec
from services.runtime.node import Envelope
from services.viewer import transforms
from services.viewer.scene import Scene
from services.viewer.transforms import TransformLogger


def _reference_path(positions: list[tuple[float, float, float]]) -> list[tuple[float, float, float]]:
    """The path as a list: a point once the rover moved 5 cm from the last one drawn, every other one kept when
    more than the maximum."""
    path: list[tuple[float, float, float]] = []
    for p in positions:
        if path and np.hypot(*np.subtract(p, path[-1])[:2]) < transforms._PATH_STEP_M:
            continue
        path.append(p)
        if len(path) > transforms._MAX_PATH:
            path = path[::2]
    return path


def test_the_drawn_path_is_the_straightforward_one(tmp_path: Path, monkeypatch) -> None:
    monkeypatch.setattr(transforms, "_MAX_PATH", 300)  # halved several times in a short run
    rng = np.random.default_rng(11)
    steps = rng.normal(0.0, 0.04, size=(1500, 3))  # some below 5 cm (not drawn), some above
    positions = [tuple(float(v) for v in p) for p in np.cumsum(steps, axis=0)]
    rec = rr.RecordingStream("test-transforms")
    rec.set_sinks(rr.FileSink(str(tmp_path / "t.rrd")))
    logger = TransformLogger(Scene(rec, namespace="rover", world_frame="odom", label_classes=BEACH))
    for i, (x, y, z) in enumerate(positions):
        msg = codec.make("nav_msgs/msg/Odometry", header=codec.header(i * 10**8, "odom"), child_frame_id="base_link")
        msg.pose.pose.position.x, msg.pose.pose.position.y, msg.pose.pose.position.z = x, y, z
        msg.pose.pose.orientation.w = 1.0
        logger.odometry(Envelope("odom", "nav_msgs/msg/Odometry", i, 0.0, None, msg), msg)
    rec.flush()
    expected = np.array(_reference_path(positions), dtype=np.float32)
    assert 150 < len(expected) <= 300
    np.testing.assert_array_equal(logger._path[: logger._n], expected)
