"""``export-map``: the final terrain class map of a run (last GridMap + every evicted MapCells) as PNG and NPZ.

The map service keeps a bounded window around the rover and writes out the cells that leave it
(``terrain/map/cells``); the window's last state is the last ``terrain/map``. Merged, they are the whole traverse:
where a cell is in both, the GridMap (the later state) wins; among evicted copies of one cell, the latest.
"""

from __future__ import annotations

import argparse
import logging
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from pipeline.classes import BEACH, UNKNOWN, color_table
from pipeline.mapping.terrain_map import METHODS, decide
from schemas import topics as T
from services.io.recording import RecordingError
from services.io.results import FUSED_TOPICS, read_results
from services.nodes.mapping import FRAME_ID

log = logging.getLogger(__name__)

UNOBSERVED_COLOR = (255, 255, 255)


@dataclass
class FinalMap:
    """The merged map: class ids per method over the union extent.

    Attributes
    ----------
    labels : dict of str -> (nx, ny) uint8
        Per method, class ids; 255 = unobserved. ``[i, j]`` is world cell ``lo + (i, j)``.
    lo : (2,) int64
        World cell index of the low corner (cell (i, j) covers x in [i r, (i+1) r), y likewise).
    resolution : float
        Cell size, m.
    class_names : tuple of str
    cost : (nx, ny) float32 or None
        The GridMap's cost layer (NaN where unknown or evicted).
    from_window, from_evicted : int
        Observed cells taken from the last GridMap and from evicted MapCells.
    """

    labels: dict[str, np.ndarray]
    lo: np.ndarray
    resolution: float
    class_names: tuple[str, ...]
    cost: np.ndarray | None = None
    from_window: int = 0
    from_evicted: int = 0
    extra: dict[str, np.ndarray] = field(default_factory=dict)

    @property
    def origin(self) -> np.ndarray:
        """World (x, y) in metres of the low corner of cell ``lo``."""
        return self.lo.astype(np.float64) * self.resolution

    @property
    def shape(self) -> tuple[int, int]:
        return next(iter(self.labels.values())).shape


def load_final_map(path: Path) -> FinalMap:
    """Merge the last GridMap and every MapCells of a results MCAP.

    Raises
    ------
    RecordingError
        If the file has neither a ``terrain/map`` nor any ``terrain/map/cells``.
    """
    results = read_results(path, topics=(T.MAP, T.MAP_CELLS, *FUSED_TOPICS))
    evicted = results.map_cells
    if results.map is None and not evicted:
        raise RecordingError("no terrain/map GridMap and no terrain/map/cells: not a results file", path=path)
    class_names = results.class_names
    if class_names is None:
        log.warning("%s: no class names in the file (no fused topics or map cells); assuming %s", path, BEACH.names)
        class_names = BEACH.names
    K = len(class_names)

    boxes = []
    window = None
    if results.map is not None:
        layers, lo, res = results.map
        window = (layers, lo)
        boxes.append((lo, lo + np.array(next(iter(layers.values())).shape)))
    else:
        res = float(evicted[0].cell_size)
    ev_cells, ev_labels = [], []
    for msg in evicted:
        if not np.isclose(float(msg.cell_size), res):
            raise RecordingError(f"map cells of {msg.cell_size} m in a {res} m map", path=path, topic=T.MAP_CELLS)
        n = int(msg.n_cells)
        if n == 0:
            continue
        cells = np.asarray(msg.cells, dtype=np.int64).reshape(n, 2)
        state = {
            "votes": np.asarray(msg.votes).reshape(n, K),
            "vote_sequence": np.asarray(msg.vote_sequence).reshape(n, K),
            "distance_votes": np.asarray(msg.distance_votes).reshape(n, K),
            "posterior_votes": np.asarray(msg.posterior_votes).reshape(n, K),
            "confidence_sums": np.asarray(msg.confidence_sums).reshape(n, K),
            "observations": np.asarray(msg.observations),
        }
        ev_cells.append(cells)
        ev_labels.append({m: decide(state, m) for m in METHODS})
        boxes.append((cells.min(axis=0), cells.max(axis=0) + 1))
    lo = np.min([b[0] for b in boxes], axis=0).astype(np.int64)
    hi = np.max([b[1] for b in boxes], axis=0).astype(np.int64)
    shape = tuple(int(v) for v in hi - lo)
    labels = {m: np.full(shape, UNKNOWN, np.uint8) for m in METHODS}
    taken = np.zeros(shape, bool)
    for cells, lab in zip(ev_cells, ev_labels, strict=True):  # in message order: later evictions overwrite
        ij = cells - lo
        for m in METHODS:
            labels[m][ij[:, 0], ij[:, 1]] = lab[m]
        taken[ij[:, 0], ij[:, 1]] = True
    from_evicted = int(taken.sum())
    cost = None
    from_window = 0
    if window is not None:
        layers, wlo = window
        off = (wlo - lo).astype(int)
        nx, ny = next(iter(layers.values())).shape
        sl = (slice(off[0], off[0] + nx), slice(off[1], off[1] + ny))
        observed = np.zeros((nx, ny), bool)
        for m in METHODS:
            if m not in layers:
                continue
            a = layers[m]
            ok = np.isfinite(a)
            observed |= ok
            target = labels[m][sl]
            target[ok] = a[ok].astype(np.uint8)
        from_window = int(observed.sum())
        from_evicted -= int((taken[sl] & observed).sum())
        if "cost" in layers:
            cost = np.full(shape, np.nan, np.float32)
            cost[sl] = layers["cost"]
    return FinalMap(labels, lo, float(res), class_names, cost, from_window, from_evicted)


def write_png(fmap: FinalMap, path: Path, *, method: str = "confidence") -> None:
    """The class map of ``method`` with class colours, a legend and axes in metres (world x right, y up)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Patch

    lab = fmap.labels[method]
    lut = color_table(fmap.class_names, unknown=UNOBSERVED_COLOR)
    rgb = lut[lab]  # (nx, ny, 3)
    x0, y0 = fmap.origin
    nx, ny = lab.shape
    extent = (x0, x0 + nx * fmap.resolution, y0, y0 + ny * fmap.resolution)
    aspect = (ny + 8) / (nx + 8)
    fig, ax = plt.subplots(figsize=(10, max(3.0, min(10.0, 10 * aspect)) + 1.0))
    ax.imshow(np.transpose(rgb, (1, 0, 2)), origin="lower", extent=extent, interpolation="nearest")
    ax.set_xlabel(f"x ({FRAME_ID}), m")
    ax.set_ylabel(f"y ({FRAME_ID}), m")
    ax.set_aspect("equal")
    ax.set_title(f"terrain classes ({method}), {fmap.resolution:g} m cells")
    present = sorted(int(v) for v in np.unique(lab) if v != UNKNOWN)
    handles = [Patch(color=lut[i] / 255.0, label=fmap.class_names[i] if i < len(fmap.class_names) else f"class {i}")
               for i in present]
    handles.append(Patch(facecolor=np.array(UNOBSERVED_COLOR) / 255.0, edgecolor="0.5", label="unobserved"))
    ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.01, 1.0), frameon=False)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120, bbox_inches="tight")
    plt.close(fig)


def write_npz(fmap: FinalMap, path: Path, *, method: str = "confidence") -> None:
    """Layers as arrays (``labels_<method>`` uint8, 255 = unobserved; ``class_map`` = the chosen method's;
    ``cost`` float32 if known) plus ``resolution``, ``origin`` (world x, y of the low corner, m), ``lo``,
    ``frame`` ("odom"), ``class_names`` and ``method``; loads with ``allow_pickle=False``."""
    arrays = {f"labels_{m}": a for m, a in fmap.labels.items()}
    arrays["class_map"] = fmap.labels[method]
    if fmap.cost is not None:
        arrays["cost"] = fmap.cost
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(
        path, **arrays, resolution=np.float64(fmap.resolution), origin=fmap.origin, lo=fmap.lo,
        frame=np.str_(FRAME_ID), class_names=np.array(fmap.class_names, dtype=str), method=np.str_(method),
    )


def export_map(results: Path, out_dir: Path, *, method: str = "confidence") -> FinalMap:
    """Merge a results file's map and write ``map.png`` and ``map.npz`` into ``out_dir``; returns the map."""
    if method not in METHODS:
        raise ValueError(f"--method must be one of {', '.join(METHODS)}, got {method!r}")
    fmap = load_final_map(results)
    write_png(fmap, out_dir / "map.png", method=method)
    write_npz(fmap, out_dir / "map.npz", method=method)
    return fmap


def main(args: argparse.Namespace) -> int:
    out = args.out or Path("out") / "map"
    fmap = export_map(args.results, out, method=args.method)
    nx, ny = fmap.shape
    x0, y0 = fmap.origin
    lab = fmap.labels[args.method]
    print(f"terrain export-map: {out / 'map.png'}, {out / 'map.npz'}")
    print(f"  extent x [{x0:.2f}, {x0 + nx * fmap.resolution:.2f}] m, y [{y0:.2f}, {y0 + ny * fmap.resolution:.2f}] m"
          f" ({nx} x {ny} cells of {fmap.resolution:g} m, frame {FRAME_ID})")
    print(f"  observed cells: {int((lab != UNKNOWN).sum())} ({fmap.from_window} from the last map window, "
          f"{fmap.from_evicted} evicted only)")
    for i, name in enumerate(fmap.class_names):
        print(f"  {name}: {int((lab == i).sum())} cells ({args.method})")
    return 0


