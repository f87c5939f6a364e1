"""The recorder's writer: envelopes → a rosbag2 folder of MCAP files (or one bare MCAP file), each message's CDR
bytes as received (:class:`SplitRecorder`; the ``record`` service, :mod:`services.nodes.record`, feeds it from zenoh).

A message without a stamp (none, or 0: a refused frame's ``FrameDone`` of an older service) is logged at the latest
data log time, as health is, never at 1970 (the clock: :mod:`services.io.record_clock`).

An output without the ``.mcap`` suffix is a rosbag2 folder as ``ros2 bag record -s mcap -o <name>`` writes it:
``<name>/metadata.yaml`` and ``<name>/<name>_0.mcap``, split by size or by time into ``<name>_1.mcap`` ...; an
output ``FILE.mcap`` is one bare file, split into ``FILE_0000.mcap`` .... Each file starts with a ``terrain record``
metadata record (start time, namespace, topics, part).

A re-sent message (the same topic, sequence, session and bytes: lockstep re-sends refused or slow frames) is
recorded once and counted (:attr:`RecordStats.duplicates`).

In log-time order: messages of one frame come from several services, so a frame's results can arrive after the next
frame's inputs; each message is held up to ``HOLD_S`` seconds (or until the log time has moved ``REORDER_NS`` past
it) and written in log-time order, so chunks do not overlap in time (``rerun mcap info``: no overlapping time
ranges) and readers see one ordered stream.

Crash safety: the current chunk is closed and written out at each :meth:`SplitRecorder.flush` (the service's every
``FLUSH_S`` second) and whenever it reaches ``CHUNK_BYTES``, and a folder's ``metadata.yaml`` rewritten at each
part's opening and closing (and every ``METADATA_S`` at a flush), so a recorder killed mid-run leaves a recording
readable up to its last flush: at most about ``FLUSH_S + HOLD_S`` (3.5 s) of messages is lost
(``services.io.recording_reader`` reads a truncated file up to the last complete chunk). A restarted recorder does
not overwrite what a killed one left: in a folder it writes the next part (``<name>_<N+1>.mcap``, its ``terrain
record`` metadata naming the cut part it ``continues``) and lists both; a bare file is moved aside as
``<stem>.crashed-N.mcap`` and, when it was cut (no footer: a killed recorder's), the new file continues it. The
readers (:func:`services.io.recording_parts.recording_parts`, :func:`services.io.results.read_results`) read every
part of the run, oldest first.

A full disk (or any ``OSError`` writing, flushing or closing) stops the recording, not the recorder: one ERROR names
the file and the error, the file is kept readable up to its last complete chunk (and ends with a ``recording
stopped`` metadata record when the disk takes it), and every message that comes after is consumed and counted
(:attr:`RecordStats.dropped`).

What anyone on the bus sends cannot break the recorder: a type that is not the topic's is counted and skipped
(:attr:`RecordStats.skipped`); a payload of a results topic (:data:`CHECKED_TOPICS`, what :mod:`services.io.results`
reads) that does not decode is recorded as it came, at the recording's latest log time (its stamp cannot be trusted),
and counted (:attr:`RecordStats.undecodable`), so the readers, which count and skip it, can say so; the inputs'
bytes are recorded unread.
"""

from __future__ import annotations

import datetime as _dt
import errno
import heapq
import logging
import time
import zlib
from collections import OrderedDict, deque
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

from schemas import topics as T
from services.errors import RecordingError
from services.io.record_clock import OdometryTf, health_on_the_clock, stamp_of
from services.io.recording_bags import BAG_METADATA, DUPLICATES_KEY, PartStats, bag_parts, write_bag_metadata
from services.io.recording_format import CONTINUES_KEY, LIBRARY, MCAP_MAGIC, RECORD_METADATA
from services.io.recording_parts import part_stats_of
from services.io.recording_writer import RecordingWriteError, RecordingWriter
from services.runtime.node import Envelope

log = logging.getLogger(__name__)

METADATA_S = 30.0
"""Seconds between rewrites of a folder's ``metadata.yaml`` at a flush: each is 0.1-0.2 s of pure-Python YAML
(ruamel's emitter; 36 topics), which every 10 s was 11 % of the demo recorder's CPU (py-spy). It is also rewritten
at each part's opening and closing and at the end, so it always lists every part; a killed recorder's counts are
at most this old (the parts themselves are readable up to their last flush)."""
CHUNK_BYTES = 1 << 20
"""Largest uncompressed chunk, bytes."""
COMPRESSIONS: tuple[str, ...] = ("lz4", "zstd", "none")
COMPRESSION = "lz4"
"""The chunks' default compression: lz4 takes half zstd's CPU (the demo's results: 5.7 vs 12-13 ms a frame, the
recorder's second-largest cost) for 40 % more disk (0.60 vs 0.43 MB a frame); ``--compression zstd`` writes what
``ros2 bag record -s mcap`` does by default. Every reader here, mcap's, rosbags', Foxglove's and Rerun's read
both."""


RESULT_TOPICS: tuple[str, ...] = (
    *T.CLASS.values(),
    *T.FUSED.values(),
    T.CLASS_LEARNED,
    T.LEARN_MODEL,
    T.MAP,
    T.MAP_OCCUPANCY,
    T.MAP_CELLS,
    T.DONE,
    T.DIAGNOSTICS,
)
"""The pipeline's results (and its health) the recorder records by default, beside the inputs."""
CHECKED_TOPICS: frozenset[str] = frozenset((*RESULT_TOPICS, T.FEATURES, T.LEFT_LABELS))
"""Topics whose payloads are decoded before they are recorded (the results read back, about 15 messages a frame);
one that does not decode is recorded at the latest log time and counted. The inputs (images, the wheels' 400 samples
a second) are recorded unread."""

HOLD_S = 2.5
"""Wall seconds a message may wait to be written in log-time order: longer than a frame's results can lag the next
frames' inputs at the start of a lockstep run (1.0 s let a 3-frame demo on a quiet machine write a frame's late
result after a later frame's messages, now and then)."""
REORDER_NS = 5_000_000_000
"""A message is written once the recording's log time is this far past it (or it has waited ``HOLD_S``): longer
than the frames a lockstep replay keeps in flight (``terrain demo --window 3`` of the 1 Hz traverse puts frame N+2's
inputs 2 s after frame N's, before frame N's results)."""

HELD_HEALTH = 256
"""Health messages kept while no data has come (the oldest go first): about 30 s of nine services' heartbeats."""
SEEN_KEPT = 1 << 16
"""Messages remembered to record a re-sent one once (about two minutes of a 30 Hz run's every topic)."""


@dataclass
class RecordStats:
    """What a recorder wrote: the messages received (``messages``), the ``tf`` it derived from odometry
    (``derived``), the messages it could not record by reason (``skipped``: a type it has no schema for, another
    type than the topic's), the results recorded although they do not decode by topic (``undecodable``), messages
    per topic in the files (both kinds) and the files (in order); once a write failed, ``stopped`` says why and
    ``dropped`` counts by reason (``disk_full``, ``write_error``) the messages not written (those of the chunk lost
    with the failed write included); ``foreign`` counts the messages of another session than a pinned run's, kept
    out (``--session``); ``duplicates`` the exact re-sends recorded once (the same topic, sequence, session and
    bytes: a lockstep re-send of a frame, a restarted stage's same answer); ``bag`` is the rosbag2 folder written
    (None for a bare ``.mcap``)."""

    messages: int = 0
    derived: int = 0
    skipped: dict[str, int] = field(default_factory=dict)
    per_topic: dict[str, int] = field(default_factory=dict)
    files: list[Path] = field(default_factory=list)
    payload_bytes: int = 0
    dropped: dict[str, int] = field(default_factory=dict)
    stopped: str = ""
    undecodable: dict[str, int] = field(default_factory=dict)
    foreign: int = 0
    duplicates: int = 0
    bag: Path | None = None


def _ended(path: Path) -> bool:
    """Whether an MCAP file ends with its closing magic (closed by its writer, not cut by a kill)."""
    with open(path, "rb") as f:
        f.seek(0, 2)
        if f.tell() < 2 * len(MCAP_MAGIC):
            return False
        f.seek(-len(MCAP_MAGIC), 2)
        return f.read() == MCAP_MAGIC


def _move_aside(path: Path) -> Path | None:
    """Move a non-empty ``path`` to ``<stem>.crashed-N.mcap`` (the first free N); returns where, or None."""
    if not path.exists() or path.stat().st_size == 0:
        return None
    n = 0
    while (aside := path.with_name(f"{path.stem}.crashed-{n}{path.suffix or '.mcap'}")).exists():
        n += 1
    path.rename(aside)
    return aside


def drop_reason(exc: OSError) -> str:
    """``disk_full`` for a full disk or quota (``ENOSPC``, ``EDQUOT``), else ``write_error``."""
    return "disk_full" if exc.errno in (errno.ENOSPC, errno.EDQUOT) else "write_error"


def _move_folder_aside(folder: Path) -> Path:
    """Move ``folder`` to ``<name>.crashed-N`` (the first free N); returns where."""
    n = 0
    while (aside := folder.with_name(f"{folder.name}.crashed-{n}")).exists():
        n += 1
    folder.rename(aside)
    return aside


class SplitRecorder:
    """Writes envelopes to a rosbag2 folder (``<name>/metadata.yaml``, ``<name>/<name>_0.mcap``, ``_1.mcap`` ... when
    splitting), or to one bare MCAP file (``path`` ending ``.mcap``; ``<stem>_0000.mcap`` ... when splitting).

    A folder is what ``ros2 bag record -s mcap -o <name>`` writes: its ``metadata.yaml``
    (:func:`services.io.recording_bags.bag_metadata`) is rewritten at each part's opening and closing, every
    ``METADATA_S`` at a flush and at the end, so a killed recorder leaves a folder every reader opens. A restarted
    recorder that finds a killed one's folder (its last part cut: no footer) continues it with the next part
    (``<name>_<N+1>.mcap``, its ``terrain record`` metadata's ``continues`` naming the cut one) and lists both; a
    finished recording's folder there is moved aside as ``<name>.crashed-N``.

    Parameters
    ----------
    path : Path
        Output folder (a rosbag2 bag), or file (``.mcap``).
    namespace : str
        Namespace under which topics are written (``rover/terrain/done``; ``tf_static`` stays global).
    topics : sequence of str
        The recorded topics (for the metadata record).
    split_bytes : int, optional
        Start a new file once this many bytes of message data (CDR, before compression, so the file on disk is
        at most about this size) have gone into the current one.
    split_ns : int, optional
        Start a new file when a message's log time is this far past the first log time of the current file.
    compression : {"lz4", "zstd", "none"}
        The chunks' compression (:data:`COMPRESSION`).
    """

    def __init__(
        self,
        path: Path,
        *,
        namespace: str = T.DEFAULT_NAMESPACE,
        topics: Sequence[str] = (),
        split_bytes: int | None = None,
        split_ns: int | None = None,
        compression: str = COMPRESSION,
    ) -> None:
        if compression not in COMPRESSIONS:
            raise ValueError(f"compression must be one of {', '.join(COMPRESSIONS)}, got {compression!r}")
        self.compression = compression
        if split_bytes is not None and split_bytes <= 0:
            raise ValueError(f"split size must be positive, got {split_bytes} bytes")
        if split_ns is not None and split_ns <= 0:
            raise ValueError(f"split time must be positive, got {split_ns} ns")
        self.path = Path(path)
        self.folder = None if self.path.suffix == ".mcap" else self.path  # a rosbag2 bag, as ros2 bag record -o
        self._base = 0  # the first part index this recorder writes (after a killed recorder's parts, in a folder)
        self._parts: list[PartStats] = []  # the parts closed (and a killed recorder's), for metadata.yaml
        self._continues = ""  # the killed recorder's cut part this one's first part continues (in a folder)
        self._seen: OrderedDict[tuple[str, int, int, int, int], None] = OrderedDict()
        self._held_data: list[tuple[Envelope, int, bool]] = []  # (env, received, stamped 0) before any data
        self._metadata_error = ""
        self._metadata_at = 0.0  # monotonic time metadata.yaml was last written
        self.namespace = namespace
        self.topics = tuple(topics)
        self.split_bytes, self.split_ns = split_bytes, split_ns
        self.splitting = split_bytes is not None or split_ns is not None
        self.stats = RecordStats()
        self.started = _dt.datetime.now(_dt.UTC).isoformat()
        self._writer: RecordingWriter | None = None
        self._first_ns: int | None = None
        self._data_ns: int | None = None  # the latest log time of a data message: the recording's clock
        self._held: deque[tuple[Envelope, int]] = deque(maxlen=HELD_HEALTH)
        self._odometry_tf = OdometryTf()
        self._order: list[tuple[int, int, float, Envelope, bool]] = []  # (log time, arrival, held since, env, derived)
        self._full_topics: dict[str, str] = {}  # relative topic -> the recorded one
        self._arrivals = 0
        self._drop_reason = "write_error"

    def _part_path(self, index: int) -> Path:
        if self.folder is not None:  # the bag-split convention: <name>_0.mcap, <name>_1.mcap ...
            return self.folder / f"{self.folder.name}_{self._base + index}.mcap"
        if not self.splitting:
            return self.path
        return self.path.with_name(f"{self.path.stem}_{index:04d}{self.path.suffix or '.mcap'}")

    def _claim_folder(self) -> None:
        """Before the first part: a killed recorder's folder is continued (its parts kept and listed, the new parts
        numbered after them), a finished recording's moved aside (class docstring)."""
        folder = self.folder
        if folder.exists() and not folder.is_dir():  # a file where the bag goes: kept, moved aside
            aside = _move_folder_aside(folder)
            log.warning("record: %s exists and is not a folder: moved to %s", folder, aside)
        parts = bag_parts(folder) if folder.is_dir() else []
        if parts and _ended(parts[-1]):
            aside = _move_folder_aside(folder)
            log.warning("record: %s exists (an earlier, finished recording): moved to %s", folder, aside)
            parts = []
        elif parts:
            for part in parts:
                try:
                    self._parts.append(part_stats_of(part))
                except (RecordingError, OSError) as exc:  # listed empty: the readers say what it holds
                    log.warning("record: %s: %s", part, exc)
                    self._parts.append(PartStats(part.name, 0, None, None, ()))
            indices = [int(i) for p in parts if (i := p.stem.rpartition("_")[2]).isdigit()]
            self._base = max(indices, default=len(parts) - 1) + 1
            self._continues = parts[-1].name
            log.warning(
                "record: %s was cut (left by a killed recorder): continued by %s", parts[-1], self._part_path(0).name
            )
        folder.mkdir(parents=True, exist_ok=True)
        self.stats.bag = folder

    def _open(self) -> RecordingWriter:
        """The next file: a killed recorder's file there is moved aside and continued (module docstring); in a
        folder, the next part (class docstring)."""
        index = len(self.stats.files)
        continues = ""
        if self.folder is not None:
            if index == 0:
                self._claim_folder()
                continues = self._continues
            path = self._part_path(index)
        else:
            path = self._part_path(index)
            cut = path.exists() and path.stat().st_size > 0 and not _ended(path)
            aside = _move_aside(path)
            if aside is not None and cut:
                log.warning(
                    "record: %s was cut (left by a killed recorder): moved to %s, continued by the new %s",
                    path,
                    aside,
                    path.name,
                )
                continues = aside.name
            elif aside is not None:
                log.warning("record: %s exists (an earlier, finished recording): moved to %s", path, aside)
        writer = RecordingWriter(path, chunk_size=CHUNK_BYTES, compression=self.compression)
        self.stats.files.append(path)
        writer.add_metadata(
            RECORD_METADATA,
            {
                "started": self.started,
                "namespace": self.namespace,
                "topics": ",".join(self.topics),
                "part": str(self._base + index),
                "split_bytes": str(self.split_bytes or ""),
                "split_ns": str(self.split_ns or ""),
                CONTINUES_KEY: continues,
            },
        )
        self._first_ns = None
        log.info("record: writing %s", path)
        self._write_metadata(writer)
        return writer

    def _write_metadata(self, writer: RecordingWriter | None = None) -> None:
        """Rewrite the folder's ``metadata.yaml``: the closed parts and the open one (``writer``, else the current
        one) as they stand; a disk that refuses it is said once, never raised (no-op for a bare file)."""
        if self.folder is None or not self.stats.files:
            return
        writer = writer or self._writer
        parts = self._parts + ([writer.part_stats()] if writer is not None else [])
        self._metadata_at = time.monotonic()
        try:  # the exact re-sends recorded once, for the run's summary (the recorder's own health is not recorded)
            write_bag_metadata(
                self.folder, parts, custom_data={"recorded_by": LIBRARY, DUPLICATES_KEY: str(self.stats.duplicates)}
            )
        except OSError as exc:  # a full disk: said once by the failed write (ERROR), here only warned
            if not self._metadata_error:
                log.warning(
                    "record: cannot write %s (the one written before stays): %s", self.folder / BAG_METADATA, exc
                )
            self._metadata_error = str(exc)

    def _part_closed(self, stats: PartStats | None = None) -> None:
        """The current part is closed (``stats``: as its writer counted; None: as read back from the file, after a
        failed write); listed once in ``metadata.yaml``."""
        if self.folder is None or not self.stats.files:
            return
        path = self.stats.files[-1]
        if any(p.path == path.name for p in self._parts):
            return
        if stats is None:
            try:
                stats = part_stats_of(path)
            except (RecordingError, OSError) as exc:
                log.warning("record: %s: %s", path, exc)
                stats = PartStats(path.name, 0, None, None, ())
        self._parts.append(stats)
        self._write_metadata()

    def _first_time(self, env: Envelope) -> bool:
        """Whether ``env`` is not an exact re-send of a message recorded (the same topic, sequence, session and
        bytes, among the last :data:`SEEN_KEPT`); a re-send is counted in :attr:`RecordStats.duplicates`."""
        data = env.encode()
        key = (env.topic, env.sequence, env.source, len(data), zlib.crc32(data))
        if key in self._seen:
            self.stats.duplicates += 1
            return False
        self._seen[key] = None
        if len(self._seen) > SEEN_KEPT:
            self._seen.popitem(last=False)
        return True

    def write(self, env: Envelope, *, received_ns: int | None = None) -> None:
        """Record one envelope's CDR bytes as they are.

        Data messages are logged at their header stamp. Health (``diagnostics``, stamped with the wall clock, which
        the message keeps) and a message without a stamp (none, or 0) are logged at the latest data log time, so a
        replayed run's file stays on the recording's clock (and a live run's on the camera's); those that come
        before any data wait for it. An exact re-send of a recorded message is recorded once (counted
        ``duplicates``). An odometry is followed by the ``tf`` it states (see the module docstring), at its log
        time, once per stamp."""
        received_ns = time.time_ns() if received_ns is None else received_ns
        accepted = T.ACCEPTED_TYPES.get(env.topic)
        if accepted is not None and env.typename not in accepted:  # an intruder's type must not claim our topic
            self._skip(env.topic, f"{env.typename} is not a type of this topic ({' or '.join(accepted)})")
            return
        if not self._first_time(env):
            return
        if env.topic == T.DIAGNOSTICS or (env.topic in CHECKED_TOPICS and not self._decodes(env)):
            self._at_the_clock(env, received_ns)
            return
        t = stamp_of(env)
        if t is None or (t == 0 and not self._zero_is_data()):  # at the recording's clock, never at 1970
            self._at_the_clock(env, received_ns, zero=t == 0)
            return
        self._data_ns = t if self._data_ns is None else max(self._data_ns, t)
        while self._held:
            self._hold(self._held.popleft()[0], t)
        held, self._held_data = self._held_data, []
        for before, _, zero in held:  # a stamp of 0 is the clock's start when the recording's clock starts there
            self._hold_data(before, 0 if zero and t <= REORDER_NS else t)
        self._hold_data(env, t)
        self._release()

    def _zero_is_data(self) -> bool:
        """Whether a stamp of 0 is the recording's clock (a replay of a traverse stamped from 0, whose first frame
        is at 0: the recording's clock is within ``REORDER_NS`` of it) rather than an unset stamp (a refused
        frame's ``FrameDone`` of an older service, a ``tf_static`` stamped 0 on a live run)."""
        return self._data_ns is not None and self._data_ns <= REORDER_NS

    def _hold_data(self, env: Envelope, t: int) -> None:
        """Hold a data message at log time ``t`` and the ``tf`` it states (odometry), at the same log time."""
        self._hold(env, t)
        derived = self._odometry_tf.derive(env)
        if derived is not None:
            self._hold(derived, t, derived=True)

    def _at_the_clock(self, env: Envelope, received_ns: int, *, zero: bool = False) -> None:
        """Hold ``env`` at the latest data log time (health, an undecodable result, a message without a stamp or
        stamped 0: ``zero``); before any data, until some comes."""
        if self._data_ns is None:
            if env.topic == T.DIAGNOSTICS:
                self._held.append((env, received_ns))
            else:
                self._held_data.append((env, received_ns, zero))
            return
        self._hold(env, self._data_ns)
        if env.topic != T.DIAGNOSTICS:
            self._release()

    def _decodes(self, env: Envelope) -> bool:
        """Whether ``env``'s payload decodes (kept decoded); one that does not is counted in
        :attr:`RecordStats.undecodable` (the first of each topic logged with its error)."""
        try:
            env.decode()
        except Exception as exc:  # anyone on the bus can send any bytes
            if env.topic not in self.stats.undecodable:
                log.warning(
                    "record: %s: recorded as it came, at the latest log time, although it does not decode "
                    "(the like from now on only counted): %s",
                    env.topic,
                    exc,
                )
            self.stats.undecodable[env.topic] = self.stats.undecodable.get(env.topic, 0) + 1
            return False
        return True

    def _hold(self, env: Envelope, t: int, *, derived: bool = False) -> None:
        heapq.heappush(self._order, (t, self._arrivals, time.monotonic(), env, derived))
        self._arrivals += 1

    def _release(self, *, everything: bool = False) -> None:
        """Write, in log-time order, the held messages that have waited ``HOLD_S`` or that the log time has left
        ``REORDER_NS`` behind (every one with ``everything``)."""
        now = time.monotonic()
        while self._order:
            t, _, since, env, derived = self._order[0]
            if not (everything or now - since >= HOLD_S or t <= self._data_ns - REORDER_NS):
                return
            heapq.heappop(self._order)
            self._write(env, t, derived=derived)

    def _write(self, env: Envelope, t: int, *, derived: bool = False) -> None:
        """Write ``env`` at log time ``t`` (opening the next part first when splitting); once a write has failed,
        count it dropped instead."""
        if self.stats.stopped:
            self._drop(1)
            return
        try:
            self._next_part(t)
        except RecordingWriteError as exc:
            self._stop_writing(exc, t)
            self._drop(1)
            return
        if self._first_ns is None:
            self._first_ns = t
        data = health_on_the_clock(env, t) if env.topic == T.DIAGNOSTICS else env.encode()
        topic = self._full_topics.get(env.topic)
        if topic is None:  # validated once per topic (the wheels' IMU alone are 400 messages a second)
            topic = self._full_topics[env.topic] = T.topic(env.topic, self.namespace)
        try:
            # publish time on the data clock too (the log time): the wall clock of the source stays on the bus
            self._writer.write_raw(topic, env.typename, data, log_time_ns=t, publish_time_ns=t)
        except RecordingWriteError as exc:  # a full disk: the recording stops, the recorder goes on
            self._stop_writing(exc, t)
            self._drop(1)
            return
        except RecordingError as exc:  # anyone on the bus can send anything: skip it, count it, go on
            self._skip(env.topic, exc.reason)
            return
        if derived:
            self.stats.derived += 1
        else:
            self.stats.messages += 1
        self.stats.payload_bytes += len(data)
        self.stats.per_topic[env.topic] = self.stats.per_topic.get(env.topic, 0) + 1

    def _next_part(self, t: int) -> None:
        """Close the current part when it is full or long enough (splitting), and open the next if none is open."""
        if self._writer is not None and self.splitting:
            full = self.split_bytes is not None and self._writer.payload_bytes >= self.split_bytes
            late = self.split_ns is not None and self._first_ns is not None and t - self._first_ns >= self.split_ns
            if full or late:
                writer, self._writer = self._writer, None
                writer.close()
                self._part_closed(writer.part_stats())
        if self._writer is None:
            self._writer = self._open()

    def _stop_writing(self, exc: RecordingWriteError, t: int | None = None) -> None:
        """A write failed: say so once (ERROR naming the file and the error), count what the failed write lost and
        write nothing more."""
        reason = self._drop_reason = drop_reason(exc.os_error)
        self.stats.stopped = str(exc)
        self._writer = None
        self._part_closed()
        self._drop(exc.lost_messages)
        at = "" if t is None else f" (log time {t * 1e-9:.3f} s)"
        log.error(
            "record: %s%s; the recorder goes on without writing, counting what comes as dropped.%s", exc, at, reason
        )

    def _drop(self, n: int) -> None:
        """Count ``n`` messages not written since the recording stopped (by the reason it stopped)."""
        if n > 0:
            self.stats.dropped[self._drop_reason] = self.stats.dropped.get(self._drop_reason, 0) + n

    def _skip(self, topic: str, why: str) -> None:
        """Count a message that cannot be recorded (logged the first time for each reason)."""
        reason = f"{topic}: {why}"
        if reason not in self.stats.skipped:
            log.warning("record: not recorded (the like from now on only counted): %s", reason)
        self.stats.skipped[reason] = self.stats.skipped.get(reason, 0) + 1

    def flush(self) -> None:
        """Close the chunk being filled and write it out (to the OS), so a crash loses nothing held longer than
        ``HOLD_S``."""
        self._release()
        if self._writer is None:
            return
        try:
            self._writer.flush()
        except RecordingWriteError as exc:
            self._stop_writing(exc)
            return
        if time.monotonic() - self._metadata_at >= METADATA_S:
            self._write_metadata()

    def close(self) -> None:
        """Finish the current file (idempotent); health that never saw data is written at its receipt time. A
        failed write (now or before) is said and counted, never raised."""
        self._release(everything=True)
        held = sorted([*self._held, *((e, r) for e, r, _ in self._held_data)], key=lambda item: item[1])
        self._held.clear()
        self._held_data.clear()
        for env, received_ns in held:
            self._write(env, received_ns)
        if self._writer is not None:
            writer, self._writer = self._writer, None
            try:
                writer.close()
            except RecordingWriteError as exc:
                self._stop_writing(exc)
            else:
                self._part_closed(writer.part_stats())
