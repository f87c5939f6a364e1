"""``map`` service: successive-frame fusion (§4.4.1) of one fused stream on a bounded window around the rover.

Integrates each frame's fused patches (``terrain/fused/<stream>``, default ``bayes``) into a
:class:`pipeline.mapping.terrain_map.TerrainMap` of 512 x 512 cells of 20 cm (102 m square, default) and publishes:

* ``terrain/map``: ``grid_map_msgs/GridMap`` over the observed part of the window, with the four methods
  (``majority``, ``weighted_distance``, ``weighted_posterior``, ``confidence``; class ids, NaN = unobserved), a
  ``cost`` layer from the class → cost table of the configuration, and ``observations``;
* ``terrain/map/occupancy``: ``nav_msgs/OccupancyGrid`` of the traversability cost (0-100, −1 unknown) of the
  configured method's class map (default ``confidence``);
* ``terrain/map/cells``: ``MapCells`` for cells that left the window (written out, never lost);
* ``terrain/done``: ``FrameDone`` after each frame is integrated, which paces lockstep replay.

Checkpoints (nothing is lost in lockstep, even when the map is killed)
-------------------------------------------------
With a checkpoint folder (``checkpoint_dir``, or the ``TERRAIN_MAP_CHECKPOINT`` environment variable that
``services.commands.demo.service_specs`` sets per run) the map survives a kill -9: before a frame's FrameDone leaves,
the frame's fused message is appended to a journal (``map_journal.bin``, flushed to the OS, so a killed process loses
nothing; not fsynced, so a power cut may), and every ``checkpoint_every`` frames the whole state is written as a
snapshot (``map_state.npz``, atomically) and the journal restarts. A restarted map loads the snapshot and
re-integrates the journal (the same inputs in the same order: the same state, bit for bit); frames that had their
FrameDone are then duplicates (confirmed again, not integrated twice), and lockstep replay re-sends the frames that
had not. The outputs of the last journalled frame are kept and published again if that frame is re-sent (it may
have been killed between journal and publication). A new run needs an empty folder.

A checkpoint that cannot be written (a full disk, any ``OSError`` appending to the journal, writing, syncing or
renaming the snapshot) stops checkpointing, not mapping: one ERROR names the folder and the error, the journal is
cut back to its last whole record, and the map goes on integrating and confirming every frame; its diagnostics say
``checkpoint = stopped: No space left on device`` (level WARN) and count the frames mapped since
(``checkpoint_unsaved_frames``). The checkpoint keeps what it held before the error: a restarted map resumes from
those frames (the frames after them are not in it).
"""

from __future__ import annotations

import logging
import os
import struct
from collections import deque
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from pipeline.classes import UNKNOWN
from pipeline.mapping.terrain_map import METHODS, EvictedCells, TerrainMap
from schemas import codec
from schemas import topics as T
from schemas.gridmap import grid_map_msg
from services.io.messages import abstention_reason, checked_classes_from_msg
from services.runtime.config import ConfigError, MapSection
from services.runtime.node import (
    UNMAPPED,
    Envelope,
    Node,
    SeenSequences,
    diagnostics_envelope,
    frame_done_msg,
    out,
)

log = logging.getLogger(__name__)

FRAME_ID = "odom"
CHECKPOINT_ENV = "TERRAIN_MAP_CHECKPOINT"
"""Environment variable naming the map's checkpoint folder (when ``MapNode.checkpoint_dir`` is not given)."""
_RECORD = struct.Struct("<IqdH")  # payload length, sequence, source time, type-name length


LABEL_VALUE = np.where(np.arange(256) == UNKNOWN, np.nan, np.arange(256)).astype(np.float32)
"""(256,) float32 class id -> its value in a method's GridMap layer: the id, NaN for UNKNOWN (unobserved)."""


def cost_lut(class_names: tuple[str, ...], cost: dict) -> np.ndarray:
    """(256,) float32 class id → traversability cost (0-100); unknown classes and 255 → NaN."""
    lut = np.full(256, np.nan, np.float32)
    for i, name in enumerate(class_names):
        if name in cost:
            lut[i] = float(cost[name])
    return lut


def occupancy_msg(cost: np.ndarray, *, lo: np.ndarray, resolution: float, stamp_ns: int) -> object:
    """``nav_msgs/OccupancyGrid`` of a (nx, ny) cost grid (NaN → −1): row-major with x along a row, as ROS has it."""
    nx, ny = cost.shape
    data = np.where(np.isfinite(cost), np.clip(np.rint(cost), 0, 100), -1).astype(np.int8).T.ravel()
    origin = codec.make(
        "geometry_msgs/msg/Pose",
        position=codec.make("geometry_msgs/msg/Point", x=float(lo[0] * resolution), y=float(lo[1] * resolution), z=0.0),
    )
    info = codec.make(
        "nav_msgs/msg/MapMetaData",
        map_load_time=codec.stamp(stamp_ns),
        resolution=float(resolution),
        width=nx,
        height=ny,
        origin=origin,
    )
    return codec.make("nav_msgs/msg/OccupancyGrid", header=codec.header(stamp_ns, FRAME_ID), info=info, data=data)


def map_cells_msg(
    evicted: EvictedCells,
    *,
    class_names: tuple[str, ...],
    resolution: float,
    stamp_ns: int,
    sequence: int,
    source_time: float,
) -> object:
    """``MapCells`` holding the evicted cells with every layer (the map's state for them)."""
    L = evicted.layers
    return codec.make(
        "terrain_msgs/msg/MapCells",
        header=codec.header(stamp_ns, FRAME_ID),
        sequence=sequence,
        source_publish_time=source_time,
        reason="evicted",
        cell_size=resolution,
        class_names=list(class_names),
        methods=list(METHODS),
        n_cells=len(evicted.cells),
        cells=evicted.cells.astype(np.int64).ravel(),
        observations=L["observations"].astype(np.int32),
        last_seen=L["last_seen"].astype(np.int64),
        votes=L["votes"].astype(np.int32).ravel(),
        vote_sequence=L["vote_sequence"].astype(np.int64).ravel(),
        distance_votes=L["distance_votes"].astype(np.float64).ravel(),
        posterior_votes=L["posterior_votes"].astype(np.float64).ravel(),
        confidence_sums=L["confidence_sums"].astype(np.float64).ravel(),
        labels=evicted.labels("confidence").astype(np.uint8),
    )


class MapCheckpoint:
    """The map's journal of integrated frames and its last snapshot, in one folder (module docstring).

    Parameters
    ----------
    folder : Path
        Created if missing.
    topic : str
        The fused topic the map integrates (named in decoding errors of journalled frames).
    """

    def __init__(self, folder: Path, *, topic: str = T.FUSED["bayes"]) -> None:
        self.folder = Path(folder)
        self.topic = topic
        self.folder.mkdir(parents=True, exist_ok=True)
        self.snapshot_path = self.folder / "map_state.npz"
        self.journal_path = self.folder / "map_journal.bin"
        self._journal = None
        self._end = 0  # bytes of whole records in the journal

    def load(self) -> tuple[dict[str, np.ndarray] | None, list[Envelope]]:
        """The snapshot (None if there is none) and the journalled frames after it, in order; a record cut by
        a kill is dropped (and cut from the file). Opens the journal for appending."""
        snapshot = None
        if self.snapshot_path.is_file():
            with np.load(self.snapshot_path, allow_pickle=False) as z:
                snapshot = {k: z[k] for k in z.files}
        records: list[Envelope] = []
        good = 0
        if self.journal_path.is_file():
            raw = self.journal_path.read_bytes()
            while good + _RECORD.size <= len(raw):
                n, seq, t, tn = _RECORD.unpack_from(raw, good)
                end = good + _RECORD.size + tn + n
                if end > len(raw):
                    break
                name = raw[good + _RECORD.size : good + _RECORD.size + tn].decode()
                records.append(Envelope(self.topic, name, seq, t, raw[end - n : end]))
                good = end
            if good < len(raw):
                log.warning("map: %s: dropping a journal record cut at byte %d", self.journal_path, good)
        self._journal = self.journal_path.open("ab", buffering=0)  # unbuffered: each write goes to the OS
        self._journal.truncate(good)
        self._end = good
        return snapshot, records

    def append(self, env: Envelope) -> None:
        """Journal one integrated frame's fused message (written to the OS before its FrameDone leaves); on an
        ``OSError`` (a full disk) the journal is cut back to its last whole record and the error raised."""
        data, name = env.encode(), env.typename.encode()
        record = _RECORD.pack(len(data), env.sequence, env.source_time, len(name)) + name + data
        left = memoryview(record)
        try:
            while left:  # an unbuffered write may take part of it
                left = left[self._journal.write(left) :]
        except OSError:
            self._cut_back()
            raise
        self._end += len(record)

    def _cut_back(self) -> None:
        """Cut the journal back to its whole records (best effort: a truncation needs no space)."""
        try:
            self._journal.truncate(self._end)
        except OSError as exc:
            log.warning(
                "map: %s: cannot cut the journal back to byte %d: %s (a restart drops the cut record)",
                self.journal_path,
                self._end,
                exc,
            )

    def save(self, state: dict[str, np.ndarray]) -> None:
        """Write a snapshot atomically (synced, then renamed), then empty the journal (frames in both are skipped on
        load); on an ``OSError`` (a full disk) the partial snapshot is removed, the last one and the journal kept,
        and the error raised."""
        tmp = self.folder / "map_state.tmp.npz"
        try:
            with tmp.open("wb") as f:
                np.savez(f, **state)
                f.flush()
                os.fsync(f.fileno())
            os.replace(tmp, self.snapshot_path)
        except OSError:
            tmp.unlink(missing_ok=True)
            raise
        self._journal.truncate(0)
        self._journal.seek(0)
        self._end = 0

    def close(self) -> None:
        """Close the journal."""
        if self._journal is not None:
            self._journal.close()
            self._journal = None


@dataclass
class MapNode(Node):
    """Successive-frame fusion of one fused stream, optionally checkpointed (module docstring).

    Parameters
    ----------
    class_names : tuple of str
    config : MapSection
    resolution : float
        Cell size, m.
    checkpoint_dir : Path, optional
        Checkpoint folder (default: ``$TERRAIN_MAP_CHECKPOINT`` if set, else no checkpoints); an existing
        checkpoint in it is resumed. One that cannot be written stops checkpointing, not mapping (module docstring).
    checkpoint_every : int
        Frames between snapshots (the journal holds at most this many frames).
    """

    class_names: tuple[str, ...]
    config: MapSection = field(default_factory=MapSection)
    resolution: float = 0.2
    checkpoint_dir: Path | None = None
    checkpoint_every: int = 100

    name = "map"
    ends_bad_frames = True

    def __post_init__(self) -> None:
        super().__init__()
        if self.checkpoint_every < 1:
            raise ValueError(f"checkpoint_every must be >= 1, got {self.checkpoint_every}")
        self.inputs = (T.map_stream_topic(self.config.stream),)
        self.outputs = (T.MAP, T.MAP_OCCUPANCY, T.MAP_CELLS, T.DONE)
        self.terrain = TerrainMap(
            self.class_names, resolution=self.resolution, window_cells=tuple(self.config.window_cells)
        )
        self.done = SeenSequences()
        self._done_order: deque[int] = deque(maxlen=self.done.capacity)
        uncosted = [name for name in self.class_names if name not in self.config.cost]
        if uncosted:  # their cells would have no cost: the occupancy grid would lie about them
            raise ConfigError(
                f"map.cost: no cost for the models' classes {uncosted} (costs are given for {sorted(self.config.cost)})"
            )
        self.lut = cost_lut(self.class_names, self.config.cost)
        self.lo: np.ndarray | None = None
        self.hi: np.ndarray | None = None
        self.frames = 0
        self.last_xy: np.ndarray | None = None  # the rover's position at the last frame mapped
        self.restored = 0  # frames re-integrated from the journal at start
        self._since_snapshot = 0
        self._unconfirmed: tuple[int, list[Envelope]] | None = None
        folder = self.checkpoint_dir or os.environ.get(CHECKPOINT_ENV) or None
        self.checkpoint_folder = Path(folder) if folder else None
        self.checkpoint_stopped = ""  # why checkpointing stopped ("" while it goes on, or without a checkpoint)
        self.unsaved = 0  # frames integrated since the checkpoint stopped (not in it)
        self.checkpoint: MapCheckpoint | None = None
        if self.checkpoint_folder is not None:
            self._open_checkpoint(self.checkpoint_folder)

    # ---- checkpoints
    def state(self) -> dict[str, np.ndarray]:
        """Everything a restarted map needs: the TerrainMap's state, the frames done, the bounding box, the count."""
        st = {f"map_{k}": v for k, v in self.terrain.state().items()}
        st["node_done"] = np.array(self._done_order, np.int64)
        st["node_frames"] = np.array(self.frames, np.int64)
        st["node_has_bbox"] = np.array(self.lo is not None)
        st["node_lo"] = np.zeros(2, np.int64) if self.lo is None else np.asarray(self.lo, np.int64)
        st["node_hi"] = np.zeros(2, np.int64) if self.hi is None else np.asarray(self.hi, np.int64)
        return st

    def _open_checkpoint(self, folder: Path) -> None:
        """Open the checkpoint in ``folder`` and resume what it holds; one that cannot be opened (``OSError``: a
        full disk, no permission) is not used, said."""
        try:
            checkpoint = MapCheckpoint(folder, topic=self.inputs[0])
            snapshot, journal = checkpoint.load()
        except OSError as exc:
            self._stop_checkpoint(exc, "opening")
            return
        self.checkpoint = checkpoint
        self._resume(snapshot, journal)

    def _checkpointed(self, write: Callable[[], None], what: str) -> bool:
        """Run one checkpoint write (``what``: for the error); False when it failed and checkpointing stopped."""
        try:
            write()
        except OSError as exc:
            self._stop_checkpoint(exc, what)
            return False
        return True

    def _stop_checkpoint(self, exc: OSError, what: str) -> None:
        """Stop checkpointing after ``exc`` (one ERROR naming the folder and the error); the map goes on."""
        reason = exc.strerror or str(exc)
        self.checkpoint_stopped = f"stopped: {reason}"
        self.stats.last_error = f"checkpoint {self.checkpoint_folder}: {what}: {reason}: checkpointing stopped"
        if self.checkpoint is None:  # it could not be opened: nothing of it is resumed
            log.error(
                "map: checkpoint folder %s: %s failed: %s; this run is not checkpointed, mapping goes on",
                self.checkpoint_folder,
                what,
                exc,
            )
            return
        held = self.frames - 1 if what == "journal" else self.frames  # a journal append follows its integration
        log.error(
            "map: checkpoint folder %s: %s failed: %s; checkpointing stopped, mapping goes on (a restart "
            "resumes from the %d frames the checkpoint holds)",
            self.checkpoint_folder,
            what,
            exc,
            held,
        )
        self.checkpoint.close()
        self.checkpoint = None

    def diagnostics(self, wall_ns: int | None = None) -> Envelope:
        """The map's health plus its checkpoint's: ``checkpoint`` (``off``, ``on`` or ``stopped: <error>``, then
        level WARN) and ``checkpoint_unsaved_frames`` (frames mapped since it stopped)."""
        state = self.checkpoint_stopped or ("on" if self.checkpoint is not None else "off")
        env = diagnostics_envelope(
            self.name,
            self.stats,
            self.clock.now_ns,
            wall_ns=wall_ns,
            extra={"checkpoint": state, "checkpoint_unsaved_frames": str(self.unsaved)},
        )
        if self.checkpoint_stopped:
            status = env.msg.status[0]
            status.level = max(int(status.level), 1)  # DiagnosticStatus.WARN: the map is no longer kill-proof
        return env

    def _resume(self, snapshot: dict[str, np.ndarray] | None, journal: list[Envelope]) -> None:
        if snapshot is not None:
            terrain = TerrainMap.from_state({k[4:]: v for k, v in snapshot.items() if k.startswith("map_")})
            if terrain.class_names != tuple(self.class_names) or terrain.window_cells != self.terrain.window_cells:
                raise ValueError(
                    f"{self.checkpoint.snapshot_path}: a checkpoint of another map (classes {terrain.class_names}, "
                    f"window {terrain.window_cells}); give this run an empty checkpoint folder"
                )
            self.terrain = terrain
            for seq in snapshot["node_done"].tolist():
                self.done.add(seq)
                self._done_order.append(seq)
            self.frames = int(snapshot["node_frames"])
            if bool(snapshot["node_has_bbox"]):
                self.lo, self.hi = snapshot["node_lo"].copy(), snapshot["node_hi"].copy()
        last: tuple[int, list[Envelope]] | None = None
        for env in journal:
            if env.sequence in self.done:
                continue  # already in the snapshot (killed between snapshot and journal reset)
            self._mark_done(env.sequence)
            last = (env.sequence, self._integrate(env, checked_classes_from_msg(env.decode())))
            self.restored += 1
        self._since_snapshot = self.restored
        self._unconfirmed = last
        if snapshot is not None or journal:
            log.warning(
                "map: resumed from %s: %d frames in the snapshot, %d re-integrated from the journal",
                self.checkpoint.folder,
                int(snapshot["node_frames"]) if snapshot is not None else 0,
                self.restored,
            )

    def _mark_done(self, seq: int) -> None:
        self.done.add(seq)
        self._done_order.append(seq)

    # ---- frames
    def _check(self, fused: object) -> None:
        """Refuse (ValueError: counted bad, the frame ended) another bundle's classes, and a rover pose that is not
        finite or jumped farther than the map window from the last frame's (it would evict every cell)."""
        if tuple(fused.class_names) != tuple(self.class_names):
            raise ValueError(
                f"{self.inputs[0]}: class_names {list(fused.class_names)} are not the map's {list(self.class_names)}"
            )
        xy = fused.camera_to_world[:2, 3]
        reach = max(self.config.window_cells) * self.resolution
        if not np.isfinite(xy).all() or (self.last_xy is not None and np.hypot(*(xy - self.last_xy)) > reach):
            raise ValueError(
                f"{self.inputs[0]}: rover at ({xy[0]:.6g}, {xy[1]:.6g}) m, "
                f"{np.hypot(*(xy - self.last_xy)) if self.last_xy is not None else float('nan'):.6g} m "
                f"from the last frame's: beyond the {reach:g} m map window (field rover_pose)"
            )
        self.last_xy = xy.copy()

    def new_source(self) -> None:
        """A new source session: its sequences count again, so the frames done are forgotten (the map is kept:
        a second camera, or a restarted one, goes on mapping the same ground)."""
        self.done = SeenSequences(self.done.capacity)
        self._done_order.clear()

    def handle(self, env: Envelope) -> Iterable[Envelope]:
        seq, t = env.sequence, env.source_time
        if seq in self.done:
            self.stats.duplicates += 1
            if self._unconfirmed is not None and self._unconfirmed[0] == seq:
                # the last frame journalled before a restart: its outputs may never have left
                outs, self._unconfirmed = self._unconfirmed[1], None
                return outs
            # re-sent frame already integrated: confirm it again so lockstep can go on, change nothing
            return [self._done(seq, t, codec.stamp_ns(env.decode().header), "duplicate")]
        fused = checked_classes_from_msg(env.decode())
        self._check(fused)
        if fused.abstained:  # no modality could judge the frame: it ends refused, the map unchanged
            self._mark_done(seq)
            self.stats.count("dropped", abstention_reason(fused.abstained), fused.abstained)
            return [self._done(seq, t, fused.stamp_ns, fused.abstained, ok=False)]
        if fused.kind != "ground":
            self._mark_done(seq)
            return [
                self._done(
                    seq,
                    t,
                    fused.stamp_ns,
                    f"{UNMAPPED}: image-block patches (a camera without range): no ground registration",
                )
            ]
        if self.checkpoint is not None and self._since_snapshot >= self.checkpoint_every:
            # every earlier frame's outputs have left (run() publishes them before the next input)
            if self._checkpointed(lambda: self.checkpoint.save(self.state()), "snapshot"):
                self._since_snapshot = 0
        self._mark_done(seq)
        outs = self._integrate(env, fused)
        if self.checkpoint is not None and self._checkpointed(lambda: self.checkpoint.append(env), "journal"):
            self._since_snapshot += 1
        if self.checkpoint_stopped:
            self.unsaved += 1
        return outs

    def _integrate(self, env: Envelope, fused: object) -> list[Envelope]:
        """Integrate one ground frame; its outputs (evicted cells, maps, FrameDone)."""
        seq, t = env.sequence, env.source_time
        cells = fused.cells.astype(np.int64)
        evicted = self.terrain.integrate(
            cells, fused.posteriors, confidence=fused.confidence, rover_xy=fused.camera_to_world[:2, 3], sequence=seq
        )
        self.frames += 1
        outs = []
        if len(evicted.cells):
            outs.append(
                out(
                    T.MAP_CELLS,
                    map_cells_msg(
                        evicted,
                        class_names=self.class_names,
                        resolution=self.resolution,
                        stamp_ns=fused.stamp_ns,
                        sequence=seq,
                        source_time=t,
                    ),
                    seq,
                    t,
                )
            )
        self._grow_bbox(cells)
        if self.frames % self.config.publish_every == 0:
            outs += self._map_messages(fused.stamp_ns, seq, t)
        outs.append(self._done(seq, t, fused.stamp_ns, ""))
        return outs

    def _grow_bbox(self, cells: np.ndarray) -> None:
        if len(cells) == 0:
            return
        x, y = cells[:, 0], cells[:, 1]  # a column's min is one pass; (n, 2).min(axis=0) strides across rows
        lo, hi = np.array([x.min(), y.min()]), np.array([x.max(), y.max()]) + 1
        self.lo = lo if self.lo is None else np.minimum(self.lo, lo)
        self.hi = hi if self.hi is None else np.maximum(self.hi, hi)
        origin, size = self.terrain.origin, np.asarray(self.terrain.window_cells)
        self.lo, self.hi = np.maximum(self.lo, origin), np.minimum(self.hi, origin + size)

    def current_layers(self) -> tuple[dict[str, np.ndarray], np.ndarray]:
        """The observed part of the window: ({layer: (nx, ny) float32}, lo world cell).

        One gather of every method's labels (:meth:`TerrainMap.region_labels`, kept current by the map), turned into
        the methods' layers (class id, NaN = unobserved) by one table look-up and into ``cost`` (the occupancy
        method's class -> cost) by another."""
        if self.lo is None:
            return {}, np.zeros(2, np.int64)
        labels = self.terrain.region_labels(self.lo, tuple((self.hi - self.lo).tolist()))  # (M, nx, ny) uint8
        layers = dict(zip(METHODS, LABEL_VALUE[labels], strict=True))
        layers["cost"] = self.lut[labels[METHODS.index(self.config.occupancy_method)]]
        return layers, self.lo.copy()

    def _map_messages(self, stamp_ns: int, seq: int, t: float) -> list[Envelope]:
        layers, lo = self.current_layers()
        if not layers:
            return []
        grid = grid_map_msg(layers, lo=lo, resolution=self.resolution, stamp_ns=stamp_ns, frame_id=FRAME_ID)
        occupancy = occupancy_msg(layers["cost"], lo=lo, resolution=self.resolution, stamp_ns=stamp_ns)
        return [out(T.MAP, grid, seq, t), out(T.MAP_OCCUPANCY, occupancy, seq, t)]

    def _done(self, seq: int, t: float, stamp_ns: int, message: str, *, ok: bool = True) -> Envelope:
        msg = frame_done_msg(seq, stamp_ns, stage="map", source_time=t, ok=ok, message=message, frame_id=FRAME_ID)
        return out(T.DONE, msg, seq, t)
