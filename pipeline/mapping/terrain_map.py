"""Successive-frame fusion (§4.4.1, Eq. 29-34 [1]_) on a bounded, rover-centred world grid (a circular buffer).

Every frame the fused classifier gives each observed ground cell a posterior row P(C_i | y_t) and a decision
D_t = argmax_i (Eq. 6). :class:`TerrainMap` keeps, for every cell of a window around the rover, the state of
all four successive-frame methods at once:

``majority``            vote counts W(C_i) = sum_t [D_t = C_i] (Eq. 29-30); ties go to the class voted most recently
``weighted_distance``   sum_t [D_t = C_i] / max(|x_rover(t) - x_cell|, min_distance) (Eq. 31)
``weighted_posterior``  sum_t [D_t = C_i] P(C_i | y_t) (Eq. 32)
``confidence``          sum_t P(y_t) P(C_i | y_t) (Eq. 34, total probability over the frames)

The window is a circular buffer in the manner of grid_map [2]_: world cell (i, j) lives at buffer index
(i mod H, j mod W). When the rover moves, the window's origin follows it and only the strips of cells that
leave the window are read out (returned as :class:`EvictedCells` for the caller to write out) and cleared,
so a frame costs O(cells observed) + O(strip area), never O(map) or O(history).

The labels are kept too: every method's decision (:func:`decide_all`) of every buffer cell, re-decided for the
cells a frame observes and reset to UNKNOWN for the cells it evicts, so reading the labels of a region
(:meth:`TerrainMap.region_labels`, :meth:`TerrainMap.lookup`, :meth:`TerrainMap.class_map`) costs a gather of
bytes, not a decision over its votes. They are the labels :func:`decide` gives on the layers, bit for bit (a cell's
decision reads that cell's layers only), and are not part of a checkpoint (:meth:`TerrainMap.from_state` decides
them again).

The distance floor
------------------
Eq. 31's weight 1/d is unbounded as d -> 0, and a cell under the rover is one the mast cameras cannot see:
its registration error (odometry, the cell's centre vs the patch) is of the order of a cell. The distance is
therefore clipped below at ``min_distance`` (default 1 m, roughly the nearest ground the cameras see), so a
single near vote weighs at most 1/min_distance.

P(y_t) (Eq. 34)
---------------
The confidence method's P(y_t) is the classifiers' calibrated confidence (:mod:`pipeline.classify.confidence`),
given to :meth:`TerrainMap.integrate` per patch.

References
----------
.. [1] Halatci, L. (2006). Vision-based terrain classification and classifier fusion for planetary exploration
   rovers. S.M. thesis, Massachusetts Institute of Technology. §4.4.1, Eq. 6, 29-34.
.. [2] Fankhauser, P., & Hutter, M. (2016). A universal grid map library: implementation and use case for rough
   terrain navigation. In A. Koubaa (Ed.), Robot Operating System (ROS): The Complete Reference (Vol. 1), Studies
   in Computational Intelligence 625. Springer.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from pipeline.classes import MAP_METHODS, UNKNOWN

log = logging.getLogger(__name__)

METHODS: tuple[str, ...] = MAP_METHODS  # the names live with the other method names
"""Successive-frame fusion methods (§4.4.1)."""

_CLASS_LAYERS = ("votes", "vote_sequence", "distance_votes", "posterior_votes", "confidence_sums")
_CELL_LAYERS = ("observations", "last_seen")
_METHOD_LAYER = {
    "majority": "votes",
    "weighted_distance": "distance_votes",
    "weighted_posterior": "posterior_votes",
    "confidence": "confidence_sums",
}
_DECIDED_LAYERS = (*_METHOD_LAYER.values(), "vote_sequence")  # the per-class layers decide_all reads


# --------------------------------------------------------------------------------------------------------------
# the map


@dataclass(frozen=True)
class EvictedCells:
    """Cells that left the window this frame (to be written out), and the frame's work counts.

    Attributes
    ----------
    cells : (m, 2) int64
        World cell indices of the evicted (previously observed) cells.
    layers : dict of str -> array
        Their state: ``votes`` (m, K) int32, ``vote_sequence`` (m, K) int64 (-1 = never voted),
        ``distance_votes``, ``posterior_votes``, ``confidence_sums`` (m, K) float64, ``observations`` (m,)
        int32, ``last_seen`` (m,) int64.
    n_integrated : int
        Observations accumulated this frame (rows with a posterior, inside the window).
    n_scanned : int
        Buffer cells read while evicting (the area of the strips that left the window).
    n_outside : int
        Observations dropped because their cell is outside the window even after re-centring (logged).
    decided : (len(METHODS), m) uint8, optional
        Their labels by every method (:func:`decide_all`) as the map held them; decided from ``layers`` if None.
    """

    cells: np.ndarray
    layers: dict[str, np.ndarray] = field(repr=False)
    n_integrated: int = 0
    n_scanned: int = 0
    n_outside: int = 0
    decided: np.ndarray | None = field(default=None, repr=False)

    def __len__(self) -> int:
        return len(self.cells)

    def labels(self, method: str) -> np.ndarray:
        """The evicted cells' fused labels by ``method``. (m,) uint8."""
        if self.decided is None:
            return decide(self.layers, method)
        return self.decided[_method_index(method)].copy()


def decide(layers: dict[str, np.ndarray], method: str) -> np.ndarray:
    """Fused labels from the per-class layers (any leading shape) for ``method`` (Eq. 30-34).

    The class with the largest accumulated vote / weight / confidence; ties go to the class voted most
    recently (Eq. 30's rule, applied to every method). UNKNOWN (255) where the cell was never observed or
    its weights are all 0.
    """
    if method not in _METHOD_LAYER:
        raise ValueError(f"method must be one of {', '.join(METHODS)}, got {method!r}")
    score = layers[_METHOD_LAYER[method]]
    seq = layers["vote_sequence"]
    best = score.max(axis=-1, keepdims=True)
    tied = score == best
    # among the tied classes the one with the latest vote; classes never voted rank below every voted one
    pick = np.argmax(np.where(tied, seq, np.iinfo(np.int64).min), axis=-1)
    labels = pick.astype(np.uint8)
    labels[(layers["observations"] == 0) | (best[..., 0] <= 0)] = UNKNOWN
    return labels


def decide_all(layers: dict[str, np.ndarray]) -> np.ndarray:
    """:func:`decide` for every method of :data:`METHODS` in one pass: (len(METHODS), ...) uint8.

    ``[k]`` equals ``decide(layers, METHODS[k])`` bit for bit: the scores are compared as float64, which holds the
    int32 votes exactly, and the tie rule (the class voted most recently, the first such class if several) and the
    UNKNOWN rule are :func:`decide`'s. The classes are put first: numpy reduces over a leading axis element-wise
    and over a short last axis row by row, ~30 times slower for K = 3. The tie rule's argmax becomes one max of
    an integer key: a tied class ranks ``vote_sequence + 2`` (>= 1), an untied one 0, times K, plus K - 1 - k so
    that of equal ranks the lowest class k wins, as argmax's first maximum does (sequences below 2**62 / K).

    Parameters
    ----------
    layers : dict of str -> array
        ``votes``, ``distance_votes``, ``posterior_votes``, ``confidence_sums``, ``vote_sequence`` (..., K) and
        ``observations`` (...), any leading shape.
    """
    seq = np.moveaxis(layers["vote_sequence"], -1, 0)[:, None]  # (K, 1, ...)
    K = len(seq)
    score = np.stack([layers[_METHOD_LAYER[m]] for m in METHODS])  # (M, ..., K) float64
    score = np.ascontiguousarray(np.moveaxis(score, -1, 0))  # (K, M, ...), C order: the reductions run along rows
    best = score.max(axis=0)  # (M, ...)
    key = np.where(score == best, seq + 2, 0)
    key *= K
    key += np.arange(K - 1, -1, -1).reshape(K, *(1,) * (key.ndim - 1))
    labels = (K - 1 - key.max(axis=0) % K).astype(np.uint8)
    labels[(layers["observations"] == 0) | (best <= 0)] = UNKNOWN
    return labels


def _method_index(method: str) -> int:
    """The index of ``method`` in :data:`METHODS` (ValueError naming the methods for another name)."""
    if method not in _METHOD_LAYER:
        raise ValueError(f"method must be one of {', '.join(METHODS)}, got {method!r}")
    return METHODS.index(method)


class TerrainMap:
    """Successive-frame fusion state for a window of world cells around the rover (module docstring).

    Parameters
    ----------
    class_names : sequence of str
        The fused classes (K <= 255), column order of the posteriors passed to :meth:`integrate`.
    resolution : float
        Cell size in metres (0.2 m: the patch size, §2.5).
    window_cells : (int, int)
        (H, W), the window extent in cells along world x and y. It must exceed twice the sensing range.
    min_distance : float
        Floor on |x_rover - x_cell| in Eq. 31, metres (module docstring).

    Notes
    -----
    Cell (i, j) covers x in [i r, (i+1) r), y in [j r, (j+1) r) with r the resolution. The window covers world
    cells [origin[0], origin[0] + H) x [origin[1], origin[1] + W) and is re-centred on the rover's cell at every
    :meth:`integrate`.
    """

    def __init__(
        self,
        class_names: Sequence[str],
        *,
        resolution: float = 0.2,
        window_cells: tuple[int, int] = (512, 512),
        min_distance: float = 1.0,
    ) -> None:
        names = tuple(class_names)
        if not 1 <= len(names) < UNKNOWN:
            raise ValueError(f"class_names must hold 1..254 classes, got {len(names)}")
        if not resolution > 0:
            raise ValueError(f"resolution must be > 0, got {resolution}")
        if len(window_cells) != 2 or min(window_cells) < 1:
            raise ValueError(f"window_cells must be two positive ints, got {window_cells}")
        if not min_distance > 0:
            raise ValueError(f"min_distance must be > 0, got {min_distance}")
        self.class_names = names
        self.resolution = float(resolution)
        self.window_cells = (int(window_cells[0]), int(window_cells[1]))
        self.min_distance = float(min_distance)
        H, W = self.window_cells
        K = len(names)
        self._layers: dict[str, np.ndarray] = {
            "votes": np.zeros((H, W, K), np.int32),
            "vote_sequence": np.full((H, W, K), -1, np.int64),
            "distance_votes": np.zeros((H, W, K)),
            "posterior_votes": np.zeros((H, W, K)),
            "confidence_sums": np.zeros((H, W, K)),
            "observations": np.zeros((H, W), np.int32),
            "last_seen": np.full((H, W), -1, np.int64),
        }
        # every method's label of every buffer cell (decide_all of the layers, kept current: module docstring)
        self._labels = np.full((len(METHODS), H, W), UNKNOWN, np.uint8)
        self._origin: np.ndarray | None = None  # world cell of the window's low corner; set by the first frame

    # ---- geometry
    @property
    def origin(self) -> np.ndarray:
        """(2,) int64 world cell index of the window's low corner (zeros before the first frame)."""
        return np.zeros(2, np.int64) if self._origin is None else self._origin.copy()

    @property
    def nbytes(self) -> int:
        """Memory held by the layers and the labels kept of them, bytes."""
        return sum(a.nbytes for a in self._layers.values()) + self._labels.nbytes

    def world_to_cell(self, xy: np.ndarray) -> np.ndarray:
        """World coordinates (n, 2) metres -> cell indices (n, 2) int64."""
        return np.floor(np.asarray(xy, dtype=np.float64) / self.resolution).astype(np.int64)

    def _in_window(self, cells: np.ndarray) -> np.ndarray:
        if self._origin is None:
            return np.zeros(len(cells), dtype=bool)
        rel = cells - self._origin
        if rel.dtype != np.int64:  # (uint64 cells: float offsets)
            return ((rel >= 0) & (rel < np.asarray(self.window_cells))).all(axis=1)
        # 0 <= rel < size as one unsigned comparison (a negative offset wraps to >= 2**63), then both axes
        ok = rel.view(np.uint64) < np.array(self.window_cells, np.uint64)
        return ok[:, 0] & ok[:, 1]

    def _clear(self, index: tuple) -> None:
        for name, a in self._layers.items():
            a[index] = -1 if name in ("vote_sequence", "last_seen") else 0
        self._labels[(slice(None), *index)] = UNKNOWN

    def _redecide(self, flat: np.ndarray) -> None:
        """Decide the labels of buffer cells ``flat`` (m,) (flat buffer indices, repeats allowed) again from their
        layers."""
        K = len(self.class_names)
        needed = {n: self._layers[n].reshape(-1, K).take(flat, axis=0) for n in _DECIDED_LAYERS}
        needed["observations"] = self._layers["observations"].reshape(-1).take(flat)
        self._labels.reshape(len(METHODS), -1)[:, flat] = decide_all(needed)

    def _evict_strip(self, axis: int, world: np.ndarray) -> tuple[list, list, int]:
        """Read out and clear the buffer slices of world rows (axis 0) or columns (axis 1) ``world``."""
        H, W = self.window_cells
        size = self.window_cells[axis]
        other = 1 - axis
        other_world = self._origin[other] + np.arange(self.window_cells[other])
        buf = world % size
        index = (buf, slice(None)) if axis == 0 else (slice(None), buf)
        obs = self._layers["observations"][index]  # (len(world), W) or (H, len(world))
        hit = np.nonzero(obs > 0)
        got = {name: a[index][hit] for name, a in self._layers.items()}
        got["decided"] = self._labels[(slice(None), *index)][(slice(None), *hit)]
        if axis == 0:
            wi, wj = world[hit[0]], (other_world[np.argsort(other_world % W)])[hit[1]]
        else:
            wi, wj = (other_world[np.argsort(other_world % H)])[hit[0]], world[hit[1]]
        self._clear(index)
        return [np.column_stack([wi, wj])], [got], obs.size

    def _recentre(self, rover_cell: np.ndarray) -> tuple[np.ndarray, dict[str, np.ndarray], int]:
        half = np.asarray(self.window_cells) // 2
        new = rover_cell - half
        cells, layers, scanned = [], [], 0
        if self._origin is not None:
            for axis in (0, 1):
                old_lo, new_lo, size = self._origin[axis], new[axis], self.window_cells[axis]
                if new_lo == old_lo:
                    continue
                if abs(new_lo - old_lo) >= size:
                    leaving = np.arange(old_lo, old_lo + size)
                elif new_lo > old_lo:
                    leaving = np.arange(old_lo, new_lo)
                else:
                    leaving = np.arange(new_lo + size, old_lo + size)
                c, g, s = self._evict_strip(axis, leaving.astype(np.int64))
                cells += c
                layers += g
                scanned += s
                self._origin[axis] = new_lo  # the next axis's strip spans the rows now in the window
        self._origin = new.astype(np.int64)
        K = len(self.class_names)
        if not cells:
            empty = {n: np.empty((0, K) if n in _CLASS_LAYERS else (0,), a.dtype) for n, a in self._layers.items()}
            empty["decided"] = np.empty((len(METHODS), 0), np.uint8)
            return np.empty((0, 2), np.int64), empty, scanned
        out = {n: np.concatenate([g[n] for g in layers]) for n in self._layers}
        out["decided"] = np.concatenate([g["decided"] for g in layers], axis=1)
        return np.concatenate(cells).astype(np.int64), out, scanned

    # ---- frames
    def integrate(
        self,
        cells: np.ndarray,
        posteriors: np.ndarray,
        *,
        rover_xy: np.ndarray,
        sequence: int,
        confidence: np.ndarray | None = None,
    ) -> EvictedCells:
        """Accumulate one frame's fused cell posteriors into all four methods (Eq. 29-34).

        Parameters
        ----------
        cells : (n, 2) int64
            World cell indices of the observed patches (repeats accumulate).
        posteriors : (n, K) float
            Fused P(C_i | y_t) per patch; NaN rows (no decision) are skipped.
        rover_xy : (2,) float
            The rover's world position at this frame, metres (window centre; Eq. 31's x_rover).
        sequence : int
            The frame's sequence number (most recent wins majority ties).
        confidence : (n,) float, optional
            P(y_t) of each patch (:func:`pipeline.classify.confidence.density_confidence`); 1 if omitted. NaN is 0.

        Returns
        -------
        EvictedCells
            The cells that left the window (never silently dropped) and the frame's work counts.
        """
        cells = np.asarray(cells)
        posteriors = np.asarray(posteriors, dtype=np.float64)
        K = len(self.class_names)
        if cells.ndim != 2 or cells.shape[1] != 2 or not np.issubdtype(cells.dtype, np.integer):
            raise ValueError(f"cells must be (n, 2) integers, got {cells.dtype} {cells.shape}")
        n = len(cells)
        if posteriors.shape != (n, K):
            raise ValueError(f"posteriors must be ({n}, {K}), got {posteriors.shape}")
        rover_xy = np.asarray(rover_xy, dtype=np.float64)
        if rover_xy.shape != (2,) or not np.isfinite(rover_xy).all():
            raise ValueError(f"rover_xy must be a finite (2,) position, got {rover_xy}")
        if confidence is None:
            confidence = np.ones(n)
        confidence = np.asarray(confidence, dtype=np.float64)
        if confidence.shape != (n,) or (confidence < 0).any():
            raise ValueError(f"confidence must be ({n},) non-negative, got shape {confidence.shape}")
        confidence = np.nan_to_num(confidence, nan=0.0)
        sequence = int(sequence)

        cells = cells.astype(np.int64)
        ev_cells, ev_layers, scanned = self._recentre(self.world_to_cell(rover_xy[None])[0])
        valid = ~np.isnan(posteriors).any(axis=1)
        inside = self._in_window(cells)
        outside = int((valid & ~inside).sum())
        if outside:
            log.warning("TerrainMap: %d observations outside the %s-cell window dropped", outside, self.window_cells)
        keep = valid & inside
        c, P, conf = cells[keep], posteriors[keep], confidence[keep]
        self._accumulate(c, P, conf, rover_xy, sequence)
        decided = ev_layers.pop("decided")
        return EvictedCells(ev_cells, ev_layers, int(keep.sum()), scanned, outside, decided)

    def _accumulate(self, c: np.ndarray, P: np.ndarray, conf: np.ndarray, rover_xy: np.ndarray, sequence: int) -> None:
        H, W = self.window_cells
        K = len(self.class_names)
        flat = (c[:, 0] % H) * W + (c[:, 1] % W)  # buffer cell
        label = np.argmax(P, axis=1)
        fk = flat * K + label  # buffer (cell, decided class)
        centre = (c + 0.5) * self.resolution
        dist = np.maximum(np.hypot(*(centre - rover_xy).T), self.min_distance)
        L = self._layers
        # ufunc.at takes its fast path for 1-d operands of the target's dtype (~20x the general one); the sums are
        # accumulated in the same order either way (row by row), so bit for bit the same
        one, seq = np.int32(1), np.int64(sequence)
        np.add.at(L["votes"].reshape(-1), fk, one)  # Eq. 29-30
        np.maximum.at(L["vote_sequence"].reshape(-1), fk, seq)
        np.add.at(L["distance_votes"].reshape(-1), fk, 1.0 / dist)  # Eq. 31
        np.add.at(L["posterior_votes"].reshape(-1), fk, P[np.arange(len(P)), label])  # Eq. 32
        fki = (flat[:, None] * K + np.arange(K)).reshape(-1)  # every class of each row's cell, row-major
        np.add.at(L["confidence_sums"].reshape(-1), fki, (conf[:, None] * P).reshape(-1))  # Eq. 34
        np.add.at(L["observations"].reshape(-1), flat, one)
        np.maximum.at(L["last_seen"].reshape(-1), flat, seq)
        self._redecide(flat)  # a repeated cell is decided twice alike

    # ---- read-out
    def _window_order(self) -> tuple[np.ndarray, np.ndarray]:
        o = self.origin
        H, W = self.window_cells
        return (o[0] + np.arange(H)) % H, (o[1] + np.arange(W)) % W

    def layers(self) -> dict[str, np.ndarray]:
        """Copies of every layer in window order ([a, b] = world cell origin + (a, b)), plus ``origin`` (2,)."""
        rows, cols = self._window_order()
        out = {n: a[np.ix_(rows, cols)] for n, a in self._layers.items()}
        out["origin"] = self.origin
        return out

    def class_map(self, method: str) -> np.ndarray:
        """(H, W) uint8 fused labels of the window by ``method`` (window order); 255 = never observed."""
        labels = self._labels[_method_index(method)]  # in buffer order, then unrolled
        rows, cols = self._window_order()
        return labels[np.ix_(rows, cols)]

    def region_labels(self, lo: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
        """Every method's fused labels of a rectangle of world cells, in one gather.

        Parameters
        ----------
        lo : (2,) int
            World cell index of the rectangle's low corner.
        shape : (int, int)
            (nx, ny), its extent in cells.

        Returns
        -------
        (len(METHODS), nx, ny) uint8
            ``[k, a, b]`` = ``lookup([lo + (a, b)], METHODS[k])``: 255 where outside the window or unobserved.
        """
        nx, ny = (max(int(v), 0) for v in shape)
        if self._origin is None:
            return np.full((len(METHODS), nx, ny), UNKNOWN, np.uint8)
        (H, W), lo = self.window_cells, np.asarray(lo, np.int64)
        rows, cols = lo[0] + np.arange(nx), lo[1] + np.arange(ny)
        out = self._labels.take(rows % H, axis=1).take(cols % W, axis=2)
        # the window is a rectangle: a cell is inside when its row and its column are
        out[:, (rows < self._origin[0]) | (rows >= self._origin[0] + H)] = UNKNOWN
        out[:, :, (cols < self._origin[1]) | (cols >= self._origin[1] + W)] = UNKNOWN
        return out

    def lookup(self, cells: np.ndarray, method: str) -> np.ndarray:
        """Fused labels by ``method`` of world ``cells`` (n, 2); 255 where outside the window or unobserved."""
        cells = np.asarray(cells)
        if cells.ndim != 2 or cells.shape[1] != 2 or not np.issubdtype(cells.dtype, np.integer):
            raise ValueError(f"cells must be (n, 2) integers, got {cells.dtype} {cells.shape}")
        k = _method_index(method)
        out = np.full(len(cells), UNKNOWN, dtype=np.uint8)
        inside = self._in_window(cells)
        H, W = self.window_cells
        out[inside] = self._labels[k, cells[inside, 0] % H, cells[inside, 1] % W]
        return out

    # ---- checkpoints
    def state(self) -> dict[str, np.ndarray]:
        """The whole state as arrays, for a checkpoint (``np.savez``): every layer in buffer order (copies), the
        window origin (``origin_set`` 0 before the first frame), the class names, resolution, window and distance
        floor. :meth:`from_state` rebuilds an identical map (bit for bit: nothing is recomputed)."""
        out = {f"layer_{n}": a.copy() for n, a in self._layers.items()}
        out["origin"] = self.origin
        out["origin_set"] = np.array(self._origin is not None)
        out["class_names"] = np.array(self.class_names, dtype=np.str_)
        out["resolution"] = np.array(self.resolution)
        out["window_cells"] = np.array(self.window_cells, np.int64)
        out["min_distance"] = np.array(self.min_distance)
        return out

    @classmethod
    def from_state(cls, state: dict[str, np.ndarray]) -> TerrainMap:
        """The map saved by :meth:`state` (a dict or an ``np.load`` archive).

        Raises
        ------
        ValueError
            If a layer is missing or its shape or dtype does not match the saved window and classes.
        """
        try:
            names = tuple(str(n) for n in np.asarray(state["class_names"]).tolist())
            m = cls(
                names,
                resolution=float(state["resolution"]),
                window_cells=tuple(int(v) for v in np.asarray(state["window_cells"])),
                min_distance=float(state["min_distance"]),
            )
        except KeyError as exc:
            raise ValueError(f"state: missing {exc.args[0]!r}") from None
        for name, a in m._layers.items():
            key = f"layer_{name}"
            if key not in state:
                raise ValueError(f"state: missing {key!r}")
            saved = np.asarray(state[key])
            if saved.shape != a.shape or saved.dtype != a.dtype:
                raise ValueError(f"state: {key} is {saved.dtype} {saved.shape}, expected {a.dtype} {a.shape}")
            a[...] = saved
        if bool(np.asarray(state["origin_set"])):
            m._origin = np.asarray(state["origin"], dtype=np.int64).copy()
        m._labels[...] = decide_all(m._layers)
        return m
