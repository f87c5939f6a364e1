"""The scene's fast logging: the same rows in the ``.rrd`` as ``rr.log`` writes, archetype for archetype."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import rerun as rr

from pipeline.classes import BEACH
from schemas import codec
from services.runtime.node import Envelope
from services.viewer import scene as scene_mod
from services.viewer.convert import depth_png, segmentation_image
from services.viewer.layout import annotation_context
from services.viewer.scene import Scene


def _archetypes() -> list[tuple[str, tuple, bool]]:
    """(entity, archetypes, static) of every kind the view logs, with real-looking values."""
    rng = np.random.default_rng(7)
    ids = rng.integers(0, 3, size=(48, 64), dtype=np.uint8)
    points = rng.normal(size=(50, 3)).astype(np.float32)
    return [
        ("a/accuracy", (rr.Scalars(87.5),), False),
        ("a/classes", (segmentation_image(ids, opacity=0.85),), False),
        ("a/labels", (rr.SegmentationImage(ids, opacity=0.5),), False),
        ("a/context", (annotation_context(BEACH.names, unknown_alpha=0),), True),
        ("a/image", (rr.EncodedImage(contents=b"\xff\xd8\xff\xe0fake", media_type="image/jpeg"),), False),
        ("a/depth", (depth_png(rng.integers(0, 8000, (24, 32)).astype(np.uint16), max_range_m=8.0),), False),
        ("a/points", (rr.Points3D(points, radii=0.025, colors=[(120, 180, 255)]), rr.CoordinateFrame("odom")), False),
        (
            "a/boxes",
            (
                rr.Boxes3D(
                    centers=points[:5],
                    half_sizes=np.tile([0.1, 0.1, 0.01], (5, 1)),
                    class_ids=ids[0, :5],
                    fill_mode="solid",
                ),
                rr.CoordinateFrame("base_link"),
            ),
            False,
        ),
        ("a/path", (rr.CoordinateFrame("odom"), rr.LineStrips3D([points[:, :3]], radii=0.03)), False),
        (
            "tf/base_link",
            (
                rr.Transform3D(
                    translation=[1.0, 2.0, 0.0],
                    quaternion=rr.Quaternion(xyzw=[0, 0, 0, 1]),
                    parent_frame="odom",
                    child_frame="base_link",
                ),
            ),
            False,
        ),
        ("a/image", (rr.Clear(recursive=False),), False),
        ("a/map", (rr.DepthImage(rng.random((16, 16), dtype=np.float32), meter=1.0, colormap="inferno"),), False),
    ]


def _rows(path: Path) -> dict[tuple[str, bool], list]:
    """(entity, static) -> its rows: every column but the log time, the row ids and the start time, as text."""
    from rerun.chunk import RrdReader

    rows: dict[tuple[str, bool], list] = {}
    for chunk in RrdReader(path).stream().to_chunks():
        if chunk.entity_path == "/__properties":  # the recording's start time
            continue
        batch = chunk.to_record_batch()
        kept = sorted(n for n in batch.schema.names if "log_time" not in n and "RowId" not in n)
        table = {n: batch.column(n).to_pylist() for n in kept}
        rows.setdefault((chunk.entity_path, chunk.is_static), []).extend(
            tuple((n, repr(table[n][i])) for n in kept) for i in range(batch.num_rows)
        )
    return {k: sorted(v) for k, v in rows.items()}


def _record(path: Path, fast: bool) -> None:
    rec = rr.RecordingStream("test-scene", recording_id="same")
    rec.set_sinks(rr.FileSink(str(path)))
    scene = Scene(rec, namespace="rover", world_frame="odom", label_classes=BEACH)
    if not fast:
        scene._native = None  # Scene.log falls back to rr.log
    header = codec.header(5_000_000_000, "odom")
    msg = codec.make("nav_msgs/msg/Odometry", header=header)
    for frame in (3, 4):
        scene.set_time(Envelope("odom", "nav_msgs/msg/Odometry", frame, 0.0, None, msg), msg)
        for entity, archetypes, static in _archetypes():
            if isinstance(archetypes[0], rr.Scalars):
                scene.scalar(entity, float(archetypes[0].scalars.as_arrow_array()[0].as_py()))
            else:
                scene.log(entity, *archetypes, static=static)
    rec.flush()
    rec.disconnect()


@pytest.mark.skipif(scene_mod._log_arrow_msg is None, reason="rerun without its native log call")
def test_fast_log_writes_the_rows_rr_log_writes(tmp_path: Path) -> None:
    _record(tmp_path / "fast.rrd", fast=True)
    _record(tmp_path / "rr.rrd", fast=False)
    fast, slow = _rows(tmp_path / "fast.rrd"), _rows(tmp_path / "rr.rrd")
    entities = {e for e, _, _ in _archetypes()}
    assert {e.lstrip("/") for e, _ in fast} >= entities
    assert fast == slow
    # each entity's two frames and its components: the scalar's value, the image's pixels
    accuracy = dict(fast[("/a/accuracy", False)][0])
    assert "87.5" in accuracy[next(n for n in accuracy if "Scalars:scalars" in n)]
    assert len(fast[("/a/classes", False)]) == 2
