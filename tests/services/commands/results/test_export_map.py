"""export-map: last GridMap + evicted MapCells merged into one class map, PNG and NPZ."""

from __future__ import annotations

import numpy as np

from pipeline.classes import BEACH, UNKNOWN
from pipeline.features.frame import FrameFeatures
from pipeline.features.patches import PatchGrid
from schemas import topics as T
from services.cli import build_parser
from services.commands.results.export_map import export_map, load_final_map
from services.commands.results.regress import run_outputs, write_results
from services.io.messages import classes_msg
from services.nodes.mapping import MapNode
from services.runtime.config import MapSection, load_config
from services.runtime.node import collect, out
from services.runtime.paths import REPO_ROOT

BEACH_MCAP = REPO_ROOT / "recordings" / "beach.mcap"


def _fused(seq: int, cells: np.ndarray, label: int, rover_x: float) -> object:
    n = len(cells)
    grid = PatchGrid(ids=np.zeros((2, 2), np.int32), n_patches=n, cells=cells.astype(np.int32),
                     counts=np.ones(n, np.int64), cell_size=0.2, kind="ground")
    pose = np.eye(4)
    pose[0, 3] = rover_x
    feats = FrameFeatures(sequence=seq, stamp_ns=seq * 1_000_000_000, grid=grid, color=None, texture=None,
                          patch_color=np.zeros((n, 3)), patch_texture=np.zeros((n, 3)), patch_range=np.zeros((n, 3)),
                          has_range=False, coverage=0.0, cell_centers=None, rover_xy=pose[:2, 3],
                          camera_to_world=pose)
    post = np.full((n, 3), 0.1)
    post[:, label] = 0.8
    msg = classes_msg(method="bayes", class_names=BEACH.names, features=feats, posteriors=post,
                      confidence=np.full(n, 0.5), source_time=0.0)
    return out(T.FUSED["bayes"], msg, seq, 0.0)


def test_evicted_cells_and_window_merge(tmp_path):
    # a 10 x 10-cell window driven 1 m (5 cells) per frame along x: cells behind the rover are written out
    node = MapNode(BEACH.names, MapSection(window_cells=(10, 10)), resolution=0.2)
    envs = []
    for seq in range(6):
        x = seq * 1.0
        ci = int(np.floor(x / 0.2))
        cells = np.array([(ci + di, dj) for di in range(-2, 3) for dj in range(-2, 3)])
        envs.append(_fused(seq, cells, seq % 3, x))
    outputs = collect(node, envs)
    assert any(o.topic == T.MAP_CELLS for o in outputs)
    path = tmp_path / "synthetic.mcap"
    write_results(outputs, path)
    fmap = export_map(path, tmp_path / "out")
    lab = fmap.labels["confidence"]
    assert fmap.from_evicted > 0 and fmap.from_window > 0
    # every observed world cell is in the merged map, with the label of the frame that saw it
    x_cells = np.arange(lab.shape[0]) + fmap.lo[0]
    for seq in range(6):
        ci = seq * 5
        cols = np.isin(x_cells, np.arange(ci - 2, ci + 3))
        assert (lab[cols][:, (np.arange(lab.shape[1]) + fmap.lo[1] >= -2)
                          & (np.arange(lab.shape[1]) + fmap.lo[1] <= 2)] == seq % 3).all()
    assert (lab != UNKNOWN).sum() == 6 * 25
    with np.load(tmp_path / "out" / "map.npz", allow_pickle=False) as z:
        assert z["resolution"] == 0.2 and str(z["frame"]) == "odom"
        np.testing.assert_allclose(z["origin"], fmap.lo * 0.2)
        assert tuple(z["class_names"]) == BEACH.names
        np.testing.assert_array_equal(z["class_map"], lab)
    assert (tmp_path / "out" / "map.png").stat().st_size > 5000


def test_export_of_an_in_process_run(tmp_path, capsys):
    path = tmp_path / "results.mcap"
    write_results(run_outputs(BEACH_MCAP, load_config(None), max_frames=3), path)
    fmap = load_final_map(path)
    assert fmap.class_names == BEACH.names and fmap.from_evicted == 0
    args = build_parser().parse_args(["export-map", str(path), "--out", str(tmp_path / "m"), "--method", "majority"])
    assert args.func(args) == 0
    text = capsys.readouterr().out
    assert "extent x [" in text and "cells of 0.2 m" in text and "rock:" in text
    with np.load(tmp_path / "m" / "map.npz", allow_pickle=False) as z:
        assert str(z["method"]) == "majority"
        observed = int((z["class_map"] != UNKNOWN).sum())
    assert observed > 500
    assert f"observed cells: {observed}" in text

