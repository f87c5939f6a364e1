"""Tests of schemas.gridmap: world-indexed layers <-> grid_map_msgs/GridMap in grid_map's storage order."""

from __future__ import annotations

import numpy as np
import pytest

from schemas.codec import decode, encode, stamp_ns
from schemas.errors import DecodeError
from schemas.gridmap import grid_map_layers, grid_map_msg

STAMP = 1_700_000_000_000_000_000


def _layers(nx: int = 5, ny: int = 4) -> dict[str, np.ndarray]:
    majority = np.arange(nx * ny, dtype=np.float32).reshape(nx, ny)
    majority[1, 2] = np.nan
    return {"majority": majority, "cost": np.linspace(0, 100, nx * ny, dtype=np.float32).reshape(nx, ny)}


def test_round_trip_through_cdr():
    layers, lo = _layers(), np.array([-7, 3])
    msg = grid_map_msg(layers, lo=lo, resolution=0.2, stamp_ns=STAMP, frame_id="odom")
    back = grid_map_layers(decode(encode(msg), "grid_map_msgs/msg/GridMap"))
    assert list(back.layers) == ["majority", "cost"]
    for name, a in layers.items():
        np.testing.assert_array_equal(back.layers[name], a)
        assert back.layers[name].dtype == np.float32
    np.testing.assert_array_equal(back.lo, lo)
    assert back.resolution == 0.2
    assert stamp_ns(msg.header) == STAMP and msg.header.frame_id == "odom"


def test_storage_order_is_grid_maps():
    """Index (0, 0) at the (max x, max y) corner, column-major; the pose is the centre."""
    nx, ny = 5, 4
    layers = _layers(nx, ny)
    msg = grid_map_msg(layers, lo=np.array([0, 0]), resolution=0.5, stamp_ns=0, frame_id="odom")
    stored = np.asarray(msg.data[0].data)
    assert stored[0] == layers["majority"][nx - 1, ny - 1]  # grid_map index (0, 0)
    assert stored[1] == layers["majority"][nx - 2, ny - 1]  # row index (along -x) runs fastest
    assert [d.label for d in msg.data[0].layout.dim] == ["column_index", "row_index"]
    assert (msg.info.pose.position.x, msg.info.pose.position.y) == (1.25, 1.0)
    assert (msg.info.length_x, msg.info.length_y) == (2.5, 2.0)


def test_circular_buffer_start_is_undone():
    layers = _layers()
    msg = grid_map_msg(layers, lo=np.array([2, 2]), resolution=0.2, stamp_ns=0, frame_id="odom")
    nx, ny = layers["cost"].shape
    matrix = layers["cost"][::-1, ::-1]  # grid_map's (row, column) order
    shifted = np.roll(matrix, (2, 1), axis=(0, 1))  # what a buffer starting at (2, 1) stores
    msg.outer_start_index, msg.inner_start_index = 2, 1
    msg.data[1].data = np.asfortranarray(shifted).ravel(order="F").copy()
    np.testing.assert_array_equal(grid_map_layers(msg).layers["cost"], layers["cost"])


def test_bad_layouts_name_the_field():
    msg = grid_map_msg(_layers(), lo=np.array([0, 0]), resolution=0.2, stamp_ns=0, frame_id="odom")
    msg.data[1].data = np.zeros(3, np.float32)
    with pytest.raises(DecodeError, match=r"terrain/map .*\(field 'data'\): layer 'cost' holds 3 values, layout"):
        grid_map_layers(msg, topic="terrain/map")
    msg.data = msg.data[:1]
    with pytest.raises(DecodeError, match="2 layers but 1 data arrays"):
        grid_map_layers(msg)
    msg = grid_map_msg(_layers(), lo=np.array([0, 0]), resolution=0.2, stamp_ns=0, frame_id="odom")
    msg.info.resolution = 0.0
    with pytest.raises(DecodeError, match="resolution"):
        grid_map_layers(msg)
