"""Display conversions: depth PNG round trip on centimetre steps, decimation, patch edges, the cropped ground map."""

from __future__ import annotations

import cv2
import numpy as np

from pipeline.classes import BEACH, UNKNOWN, color_table
from schemas.codec import make
from services.nodes.view import _ground_grid
from services.viewer.convert import EDGE, PATCH, decimate, depth_mm, depth_png, patch_edges


def test_depth_png_is_lossless_on_centimetre_steps_and_keeps_the_range() -> None:
    rng = np.random.default_rng(3)
    disparity = rng.uniform(0.5, 60.0, size=(48, 64)).astype(np.float32)
    disparity[:4] = np.nan
    mm = depth_mm(disparity, 500.0 * 0.19, 8.0)
    image = depth_png(mm, max_range_m=8.0)
    decoded = cv2.imdecode(np.frombuffer(image.blob.as_arrow_array()[0].values.to_numpy(), np.uint8),
                           cv2.IMREAD_UNCHANGED)
    assert decoded.dtype == np.uint16 and decoded.shape == mm.shape
    np.testing.assert_array_equal(decoded, (np.rint(mm / 10) * 10).astype(np.uint16))
    assert (decoded[:4] == 0).all() and np.abs(decoded.astype(int) - mm).max() <= 5
    assert image.depth_range.as_arrow_array().to_pylist() == [[0.0, 8000.0]]


def test_decimate_keeps_at_most_n_rows_spread_over_the_cloud() -> None:
    points = np.arange(30_000 * 3, dtype=np.float32).reshape(-1, 3)
    kept = decimate(points, 4_000)
    assert len(kept) <= 4_000 and kept[0].tolist() == points[0].tolist()
    assert kept[-1, 0] >= points[-8, 0]  # a step of 8: the last row kept is among the cloud's last 8
    assert len(decimate(points[:10], 4_000)) == 10


def test_patch_edges_mark_borders_between_patches() -> None:
    ids = np.array([[0, 0, 1], [0, 0, 1], [-1, -1, 1]], np.int32)
    assert patch_edges(ids).tolist() == [[PATCH, EDGE, PATCH], [EDGE, EDGE, PATCH], [0, 0, PATCH]]


def _map_msg(nx: int, ny: int, resolution: float) -> object:
    pose = make("geometry_msgs/msg/Pose", position=make("geometry_msgs/msg/Point", x=10.0, y=20.0, z=0.0),
                orientation=make("geometry_msgs/msg/Quaternion", w=1.0))
    info = make("grid_map_msgs/msg/GridMapInfo", resolution=resolution, length_x=nx * resolution,
                length_y=ny * resolution, pose=pose)
    return make("grid_map_msgs/msg/GridMap", info=info)


def test_ground_grid_is_cropped_to_the_observed_cells() -> None:
    ids = np.full((10, 8), UNKNOWN, np.uint8)  # rows = y (smallest first), columns = x
    ids[2:5, 3:7] = 1  # sand in y cells 2-4, x cells 3-6
    ids[3, 4] = UNKNOWN  # unobserved inside the box: drawn dark
    grid = _ground_grid(_map_msg(8, 10, 0.5), ids, color_table(BEACH.names))
    fmt = grid.format.as_arrow_array().to_pylist()[0]
    assert (fmt["width"], fmt["height"]) == (4, 3)
    corner = grid.translation.as_arrow_array().to_pylist()[0]
    assert corner == [10.0 - 2.0 + 3 * 0.5, 20.0 - 2.5 + 2 * 0.5, 0.0]  # the box's corner, from the map's centre
    rgba = np.frombuffer(grid.data.as_arrow_array()[0].values.to_numpy(), np.uint8).reshape(3, 4, 4)
    assert rgba[0, 0].tolist() == [*BEACH.colors[1], 255] and rgba[1, 1].tolist() == [50, 50, 50, 255]
    assert _ground_grid(_map_msg(8, 10, 0.5), np.full((10, 8), UNKNOWN, np.uint8), color_table(BEACH.names)) is None


def test_optimize_rrd_merges_chunks_and_keeps_every_row(tmp_path) -> None:
    import rerun as rr
    from rerun.chunk import RrdReader

    from services.viewer.sinks import optimize_rrd

    path = tmp_path / "many.rrd"
    rec = rr.RecordingStream("terrain-fusion-test")
    rec.save(str(path))
    for i in range(50):  # a flush after every row: one chunk each, as a slow live stream gives
        rec.set_time("frame", sequence=i)
        rec.log("series", rr.Scalars(float(i)))
        rec.flush()
    rec.disconnect()
    chunks_before = len([c for c in RrdReader(path).stream().to_chunks() if c.entity_path == "/series"])
    optimize_rrd(path)
    chunks = [c for c in RrdReader(path).stream().to_chunks() if c.entity_path == "/series"]
    assert chunks_before == 50 and len(chunks) < 5 and sum(c.num_rows for c in chunks) == 50
