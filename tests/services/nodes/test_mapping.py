"""The map service's per-frame messages on real frames: the GridMap and OccupancyGrid it publishes after each frame
of the bundled traverse are, byte for byte, those of the straightforward computation (each method decided on the
window's layers, the class ids as float32 with NaN for unobserved, the cost by the class -> cost table), and the
evicted cells' labels are decided on their layers."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from pipeline.classes import UNKNOWN
from pipeline.mapping.terrain_map import METHODS, decide
from schemas import codec
from schemas import topics as T
from schemas.gridmap import grid_map_msg
from services.commands.demo import BEACH
from services.commands.results.regress import run_outputs
from services.io.bundles import load_models
from services.nodes.mapping import FRAME_ID, MapNode, occupancy_msg
from services.runtime.config import load_config
from services.runtime.node import Envelope

FRAMES = 10


@pytest.fixture(scope="module")
def fused() -> list[Envelope]:
    """The bayes-fused envelopes of the first FRAMES frames of the bundled traverse (the learner off), as bytes."""
    config = load_config(None)
    config = replace(config, learn=replace(config.learn, enabled=False))
    envs = [e for e in run_outputs(BEACH, config, max_frames=FRAMES) if e.topic == T.FUSED["bayes"]]
    assert [e.sequence for e in envs] == list(range(FRAMES))
    return [Envelope(e.topic, e.typename, e.sequence, e.source_time, data=e.encode()) for e in envs]


def _straightforward_layers(node: MapNode) -> dict[str, np.ndarray]:
    """The observed part of the window computed the plain way: every method decided on the window's layers."""
    L = node.terrain.layers()
    (nx, ny), a = (node.hi - node.lo).tolist(), node.lo - L["origin"]
    sub = {n: v[a[0] : a[0] + nx, a[1] : a[1] + ny] for n, v in L.items() if n != "origin"}
    layers = {}
    for method in METHODS:
        lab = decide(sub, method)
        layers[method] = np.where(lab == UNKNOWN, np.nan, lab).astype(np.float32)
    layers["cost"] = node.lut[decide(sub, node.config.occupancy_method)]
    return layers


@pytest.mark.parametrize(
    "window, occupancy",
    [((512, 512), "confidence"), ((40, 30), "majority")],
    ids=["default", "small-window-majority-cost"],
)
def test_the_published_maps_are_the_straightforward_ones(fused, window, occupancy):
    """The small window leaves part of every frame's ground outside it (the map's box is clipped to it)."""
    config = load_config(None)
    models = load_models(config.models)
    node = MapNode(
        models.setup.classes.names,
        replace(config.map, window_cells=window, occupancy_method=occupancy),
        resolution=models.feature_config.cell_size,
    )
    for env in fused:
        env = Envelope(env.topic, env.typename, env.sequence, env.source_time, data=env.data)
        outs = {o.topic: o for o in node.handle(env)}
        assert set(outs) >= {T.MAP, T.MAP_OCCUPANCY, T.DONE}, env.sequence
        stamp = codec.stamp_ns(env.decode().header)
        layers = _straightforward_layers(node)
        assert list(layers) == [*METHODS, "cost"]
        grid = grid_map_msg(layers, lo=node.lo, resolution=node.resolution, stamp_ns=stamp, frame_id=FRAME_ID)
        occupancy = occupancy_msg(layers["cost"], lo=node.lo, resolution=node.resolution, stamp_ns=stamp)
        assert outs[T.MAP].encode() == codec.encode(grid), env.sequence
        assert outs[T.MAP_OCCUPANCY].encode() == codec.encode(occupancy), env.sequence
        if T.MAP_CELLS in outs:
            cells = outs[T.MAP_CELLS].decode()
            K, n = len(node.class_names), int(cells.n_cells)
            state = {
                name: np.asarray(getattr(cells, name)).reshape(n, K)
                for name in ("votes", "vote_sequence", "distance_votes", "posterior_votes", "confidence_sums")
            }
            state["observations"] = np.asarray(cells.observations)
            np.testing.assert_array_equal(np.asarray(cells.labels), decide(state, "confidence"))
    if window == (40, 30):
        assert (node.hi - node.lo).tolist()[1] == 30  # the ground is wider than the window: clipped
