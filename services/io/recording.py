"""MCAP recordings: write ours (ROS 2 profile, CDR, zstd chunks); read ours, others' MCAP, ROS 1 bags, rosbag2 folders.

Writing goes through :class:`RecordingWriter` (``mcap.writer.Writer``, profile ``ros2``, schema encoding ``ros2msg``,
message encoding ``cdr``, one channel per topic, named and described as rosbag2 writes it: ``/rover/odom``, with
``offered_qos_profiles`` and ``topic_type_hash`` metadata).  Reading goes through :func:`open_recording`, which
returns a :class:`Recording` whatever the source format, with topic remapping, a time range and lazy decoding.  Every
message comes out as ROS 2 CDR bytes (ROS 1 payloads are converted), so consumers see one format (ARCHITECTURE.md,
"Messages and topics").  Topics come out without their leading ``/`` (:func:`normalize_topic`), so files written
before channels had one (``rover/odom``) read the same as today's (``/rover/odom``).

MCAP files are read sequentially with ``mcap.stream_reader.StreamReader`` (never the seeking reader, which reads
nothing of a truncated file): a file cut short by a crash delivers every message before the cut and
reports where it stopped in :attr:`Recording.truncation`; a corrupted chunk delivers the messages before it and then
raises :class:`RecordingError` naming the file and the byte offset.

A write that fails (a full disk: ``ENOSPC``, or any ``OSError``) stops the writer with :class:`RecordingWriteError`:
the file is cut back to its last complete record (every chunk written before is kept) and, when the disk allows, ends
with a ``recording stopped`` metadata record (the error, the messages kept) and a footer. A recording continued by a
restarted recorder names the part it continues in its ``terrain record`` metadata (``continues``);
:func:`recording_parts` lists every part of such a run, oldest first.
"""

from __future__ import annotations

import copy
import datetime as _dt
import decimal
import logging
import os
import re
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from functools import cache
from io import StringIO
from pathlib import Path
from typing import Any

from mcap.data_stream import RecordBuilder
from mcap.reader import make_reader
from mcap.records import Channel, Chunk, DataEnd, Footer, Message, Metadata, Schema
from mcap.stream_reader import StreamReader, breakup_chunk
from mcap.summary import Summary
from mcap.writer import CompressionType, Writer
from rosbags.typesys import get_types_from_msg, get_typestore
from rosbags.typesys.stores import Stores
from ruamel.yaml import YAML

from schemas import codec
from schemas import topics as T
from schemas.errors import DecodeError, SchemaError
from services.errors import RecordingError

log = logging.getLogger(__name__)

MCAP_MAGIC = b"\x89MCAP0\r\n"
ROS1_MAGIC = b"#ROSBAG V2.0"
LIBRARY = "terrain-fusion"
_COMPRESSION = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}
_RECORD_HEADER = 9  # opcode (1 byte) + record length (8 bytes)


# --------------------------------------------------------------------------------------------------------- writer

_RMW_DURATION_INFINITE = {"sec": 9223372036, "nsec": 854775807}
"""What ``ros2 bag record`` stores for a publisher's unset deadline, lifespan and liveliness lease."""
VOLATILE_DEPTH = 10
"""History depth offered on every topic but the latched ones (rclcpp's default, ``rclcpp::QoS(10)``)."""


def ros2_topic(name: str) -> str:
    """A topic as ROS 2 names it in a bag: one leading ``/`` (``rover/odom`` and ``/rover/odom`` → ``/rover/odom``).

    Raises
    ------
    ValueError
        For a name that is empty once its slashes and whitespace are stripped.
    """
    norm = normalize_topic(name)
    if not norm:
        raise ValueError(f"topic name {name!r} is empty")
    return "/" + norm


@cache
def offered_qos_profiles(topic: str) -> str:
    """The ``offered_qos_profiles`` channel metadata of ``topic``, YAML text as rosbag2 (Jazzy) writes it.

    One profile, the ROS 2 profile's required channel metadata: reliable, keep last, liveliness automatic, unset
    durations as ``RMW_DURATION_INFINITE``; a latched topic (:data:`schemas.topics.LATCHED_TOPICS`, ``tf_static``)
    transient local with depth 1, so ``ros2 bag play`` offers it latched again and a late tf2 listener still gets
    the cameras; every other topic volatile with depth :data:`VOLATILE_DEPTH`. Enumerations are names, as rosbag2's
    metadata version 9 (Jazzy) writes them; Humble's wrote integers (``durability: 1``). rosbags reads both.

    Parameters
    ----------
    topic : str
        The topic, with or without its leading ``/`` (``tf_static``, ``/rover/odom``).
    """
    latched = normalize_topic(topic) in T.LATCHED_TOPICS
    profile = {
        "history": "keep_last",
        "depth": 1 if latched else VOLATILE_DEPTH,
        "reliability": "reliable",
        "durability": "transient_local" if latched else "volatile",
        "deadline": dict(_RMW_DURATION_INFINITE),
        "lifespan": dict(_RMW_DURATION_INFINITE),
        "liveliness": "automatic",
        "liveliness_lease_duration": dict(_RMW_DURATION_INFINITE),
        "avoid_ros_namespace_conventions": False,
    }
    yaml = YAML(typ="safe", pure=True)
    yaml.default_flow_style = False
    yaml.sort_base_mapping_type_on_output = False  # rosbag2's key order (yaml-cpp keeps insertion order)
    text = StringIO()
    yaml.dump([profile], text)
    return text.getvalue().rstrip("\n")


def _channel_metadata(topic: str, typename: str) -> dict[str, str]:
    """The channel metadata rosbag2 (Jazzy) writes: ``offered_qos_profiles`` and ``topic_type_hash`` (RIHS01)."""
    meta = {"offered_qos_profiles": offered_qos_profiles(topic)}
    try:
        meta["topic_type_hash"] = codec.TYPESTORE.hash_rihs01(typename)
    except Exception as exc:  # noqa: BLE001 - a type the store cannot hash is still recorded, without its hash
        log.debug("no RIHS01 hash for %s: %s", typename, exc)
    return meta


STOPPED_METADATA = "recording stopped"
"""Name of the metadata record a writer stopped by a failed write ends its file with (``error``, ``messages``)."""
RECORD_METADATA = "terrain record"
"""Name of the metadata record the recorder starts each file with; its ``continues`` names the part it continues."""
CONTINUES_KEY = "continues"


class RecordingWriteError(RecordingError):
    """A write to a recording failed (``os_error``: a full disk, an I/O error); the writer is stopped, its file cut
    back to its last complete record (``saved_messages`` messages, ``lost_messages`` of the chunk being filled lost)."""

    def __init__(self, message: str, *, path: str | Path, os_error: OSError, saved_messages: int = 0,
                 lost_messages: int = 0) -> None:
        super().__init__(message, path=path)
        self.os_error = os_error
        self.saved_messages = saved_messages
        self.lost_messages = lost_messages


class _RecordFile:
    """The writer's output file: every ``write`` goes whole to the OS or raises, and :attr:`position` counts only
    the whole ones, so it is always the end of a complete record (the mcap writer writes whole records)."""

    def __init__(self, path: Path) -> None:
        self._fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o666)
        self.position = 0

    def write(self, data: bytes | memoryview) -> int:
        view = memoryview(data).cast("B")
        done = 0
        while done < len(view):
            done += os.write(self._fd, view[done:])
        self.position += len(view)
        return len(view)

    def tell(self) -> int:
        return self.position

    def flush(self) -> None:
        """Nothing is buffered here (every write went to the OS)."""

    def cut(self) -> None:
        """Drop whatever a failed write left after the last complete record."""
        os.ftruncate(self._fd, self.position)
        os.lseek(self._fd, self.position, os.SEEK_SET)

    def close(self) -> None:
        if self._fd >= 0:
            fd, self._fd = self._fd, -1
            os.close(fd)


def _stop_records(error: str, saved: int) -> bytes:
    """A ``recording stopped`` metadata record, a data end and a footer (no summary), and the closing magic."""
    builder = RecordBuilder()
    Metadata(name=STOPPED_METADATA, metadata={"error": error, "messages": str(saved)}).write(builder)
    DataEnd(0).write(builder)
    Footer(summary_start=0, summary_offset_start=0, summary_crc=0).write(builder)
    return builder.end() + MCAP_MAGIC


def _header_stamp_ns(msg: Any) -> int | None:
    """The header stamp of ``msg`` in ns, or None when it has no ``header``."""
    header = getattr(msg, "header", None)
    if header is None or not hasattr(header, "stamp"):
        return None
    return codec.stamp_ns(header)


class RecordingWriter:
    """Write an MCAP recording readable by ``ros2 bag``, Foxglove, Rerun and :func:`open_recording`.

    Parameters
    ----------
    path : str or Path
        The ``.mcap`` file to create (parent folders are created).
    chunk_size : int
        Target uncompressed chunk size in bytes.  A crash loses at most the chunk being filled, so smaller chunks
        lose less and compress slightly worse.
    compression : {"zstd", "lz4", "none"}
        Chunk compression.

    Raises
    ------
    RecordingWriteError
        From any method, when writing to the file failed (a full disk): the writer is stopped and its file cut back
        to its last complete record (see the module docstring); ``error`` then holds the ``OSError``.

    Notes
    -----
    Channels are named as ROS 2 names them (:func:`ros2_topic`): ``rover/odom`` and ``/rover/odom`` both write
    ``/rover/odom``. Each carries the metadata rosbag2 writes (:func:`offered_qos_profiles`, ``topic_type_hash``).
    Every chunk goes to the OS as it is closed (nothing waits in a Python buffer), so a killed process loses only
    the chunk being filled.

    Examples
    --------
    >>> with RecordingWriter("run.mcap") as rec:                    # doctest: +SKIP
    ...     rec.write("rover/stereo/left/image_raw", image_msg)     # log time = header stamp
    ...     rec.add_metadata("training segment", {"start_ns": "0", "end_ns": "5000000000"})
    """

    def __init__(self, path: str | Path, *, chunk_size: int = 1 << 20, compression: str = "zstd"):
        if compression not in _COMPRESSION:
            raise ValueError(f"compression must be one of {sorted(_COMPRESSION)}, got {compression!r}")
        if chunk_size <= 0:
            raise ValueError(f"chunk_size must be positive, got {chunk_size}")
        self.path = Path(path)
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, tuple[int, str]] = {}
        self._sequence: dict[int, int] = {}
        self.message_count = 0
        self.saved_messages = 0  # messages in complete chunks on disk (the rest wait in the chunk being filled)
        self.payload_bytes = 0
        self._counts: dict[int, int] = {}  # channel id -> messages written
        self._topic_info: dict[int, TopicInfo] = {}  # channel id -> its topic as a bag's metadata.yaml names it
        self.first_ns: int | None = None
        self.last_ns: int | None = None
        self.error: OSError | None = None
        self._closed = False
        self._file: _RecordFile | None = None
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._file = _RecordFile(self.path)
            self._writer = Writer(self._file, chunk_size=chunk_size, compression=_COMPRESSION[compression])
            self._writer.start(profile="ros2", library=LIBRARY)
        except OSError as exc:
            raise self._failed(exc) from exc

    def __enter__(self) -> RecordingWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _channel(self, topic: str, typename: str) -> int:
        try:
            name = ros2_topic(topic)
        except ValueError as exc:
            raise RecordingError(str(exc), path=self.path, topic=topic) from None
        known = self._channels.get(name)
        if known is not None:
            if known[1] != typename:
                raise RecordingError(
                    f"topic already carries {known[1]}, cannot also record {typename}", path=self.path, topic=name
                )
            return known[0]
        schema_id = self._schemas.get(typename)
        if schema_id is None:
            try:
                text = codec.msgdef(typename)
            except SchemaError as exc:
                raise RecordingError(f"no schema for {typename}: {exc}", path=self.path, topic=topic) from exc
            schema_id = self._writer.register_schema(name=typename, encoding="ros2msg", data=text.encode())
            self._schemas[typename] = schema_id
        metadata = _channel_metadata(name, typename)
        channel_id = self._writer.register_channel(
            topic=name, message_encoding="cdr", schema_id=schema_id, metadata=metadata
        )
        self._channels[name] = (channel_id, typename)
        self._topic_info[channel_id] = TopicInfo.of_channel(name, typename, "cdr", metadata)
        self._counts[channel_id] = 0
        return channel_id

    def write(
        self, topic: str, msg: Any, *, log_time_ns: int | None = None, publish_time_ns: int | None = None
    ) -> None:
        """Encode a rosbags message to CDR and record it.

        Parameters
        ----------
        topic : str
            Topic, zenoh key style (``rover/stereo/left/image_raw``) or ROS 2 style (``/rover/...``).
        msg : rosbags message
            Any type the codec knows.
        log_time_ns : int, optional
            Log time in ns; defaults to the message's header stamp and is required for types without a header.
        publish_time_ns : int, optional
            Publish time in ns; defaults to the log time.
        """
        if log_time_ns is None:
            log_time_ns = _header_stamp_ns(msg)
            if log_time_ns is None:
                raise RecordingError(
                    f"{codec.typename_of(msg)} has no header: pass log_time_ns", path=self.path, topic=topic
                )
        data = codec.encode(msg, topic=topic)
        self.write_raw(topic, codec.typename_of(msg), data, log_time_ns=log_time_ns, publish_time_ns=publish_time_ns)

    def write_raw(
        self,
        topic: str,
        typename: str,
        data: bytes | memoryview,
        *,
        log_time_ns: int,
        publish_time_ns: int | None = None,
    ) -> None:
        """Record CDR bytes as received (the recorder stores what zenoh delivers, without re-encoding).

        Parameters
        ----------
        topic : str
            Topic, with or without its leading ``/``.
        typename : str
            ROS 2 type of the payload, e.g. ``sensor_msgs/msg/Image``.
        data : bytes
            CDR payload, including its 4-byte encapsulation header.
        log_time_ns, publish_time_ns : int
            Log time (the header stamp by convention) and publish time (defaults to the log time), ns.
        """
        if self._closed:
            raise RecordingError("the recording is closed", path=self.path, topic=topic)
        if log_time_ns < 0:
            raise RecordingError(f"negative log time {log_time_ns}", path=self.path, topic=topic)
        written = self._file.position
        try:
            channel_id = self._channel(topic, typename)
            seq = self._sequence.get(channel_id, 0)
            self._sequence[channel_id] = seq + 1
            self._writer.add_message(
                channel_id=channel_id,
                log_time=int(log_time_ns),
                data=bytes(data),
                publish_time=int(log_time_ns if publish_time_ns is None else publish_time_ns),
                sequence=seq & 0xFFFFFFFF,
            )
        except OSError as exc:
            raise self._failed(exc) from exc
        self.message_count += 1
        self.payload_bytes += len(data)
        self._counts[channel_id] += 1
        self.first_ns = log_time_ns if self.first_ns is None else min(self.first_ns, log_time_ns)
        self.last_ns = log_time_ns if self.last_ns is None else max(self.last_ns, log_time_ns)
        if self._file.position != written:  # the chunk (this message included) went out
            self.saved_messages = self.message_count

    def part_stats(self) -> PartStats:
        """What this file holds so far, as a rosbag2 folder's ``metadata.yaml`` lists a file and its topics."""
        return PartStats(
            self.path.name, self.message_count, self.first_ns, self.last_ns,
            tuple((self._topic_info[c], n) for c, n in self._counts.items()),
        )

    def add_metadata(self, name: str, data: Mapping[str, str]) -> None:
        """Add a metadata record, e.g. ``add_metadata("training segment", {"start_ns": ..., "end_ns": ...})``."""
        bad = [k for k, v in data.items() if not isinstance(k, str) or not isinstance(v, str)]
        if bad:
            raise RecordingError(f"metadata {name!r}: keys and values must be str (bad: {bad})", path=self.path)
        if self._closed:
            raise RecordingError("the recording is closed", path=self.path)
        try:
            self._writer.add_metadata(name, dict(data))
        except OSError as exc:
            raise self._failed(exc) from exc

    def flush(self) -> None:
        """Close the chunk being filled and write it out to the OS (not fsynced): a crash after it loses nothing
        written before (no-op once closed)."""
        if self._closed:
            return
        try:
            self._writer.flush()
        except OSError as exc:
            raise self._failed(exc) from exc
        self.saved_messages = self.message_count

    def close(self) -> None:
        """Write the last chunk, the summary and the footer, and close the file (idempotent; a writer stopped by
        a failed write is already closed)."""
        if self._closed:
            return
        self._closed = True
        try:
            self._writer.finish()
        except OSError as exc:
            raise self._failed(exc) from exc
        self.saved_messages = self.message_count
        self._file.close()

    def _failed(self, exc: OSError) -> RecordingWriteError:
        """Stop after a failed write: cut the file back to its last complete record, end it with the stop records
        when the disk takes them, close it; returns the error to raise."""
        self._closed = True
        self.error = exc
        where = "" if self._file is None else f" at byte {self._file.position}"
        if self._file is not None:
            self._end_cut(f"{exc.strerror or exc}")
        lost = self.message_count - self.saved_messages
        return RecordingWriteError(
            f"{exc.strerror or exc}: recording stopped{where}; the file keeps its {self.saved_messages} messages in "
            f"complete chunks ({lost} of the chunk being written lost)",
            path=self.path, os_error=exc, saved_messages=self.saved_messages, lost_messages=lost,
        )

    def _end_cut(self, error: str) -> None:
        """Cut the file at its last complete record and try to end it readably (stop records); closes it."""
        f = self._file
        try:
            f.cut()
            f.write(_stop_records(error, self.saved_messages))
        except OSError as again:  # still no room: the file ends at a record boundary, read as cut there
            log.debug("%s: cannot end the file after the failed write: %s", self.path, again)
            try:
                f.cut()
            except OSError:
                log.debug("%s: cannot cut the file either", self.path)
        finally:
            f.close()


# --------------------------------------------------------------------------------------------------------- rosbag2

BAG_VERSION = 9
"""``rosbag2_bagfile_information`` version written: 9, Jazzy's (QoS profiles as a YAML list with enum names;
rosbags' ``Writer.VERSION_LATEST`` and the newest its reader accepts, ``rosbags.rosbag2.reader``: "Version 9:
Changed QoS metadata serialization and enums")."""
BAG_ROS_DISTRO = "jazzy"
"""``ros_distro`` written: the distribution whose bag format (version 9, QoS enum names) the folder follows."""
BAG_METADATA = "metadata.yaml"
DUPLICATES_KEY = "duplicates"
"""The ``custom_data`` key of the recorder's ``metadata.yaml`` counting the exact re-sends it recorded once."""


@dataclass(frozen=True, slots=True)
class TopicInfo:
    """A topic as a rosbag2 ``metadata.yaml`` describes it (``topic_metadata``)."""

    name: str
    type: str
    serialization_format: str
    offered_qos_profiles: str  # the channel's YAML text (empty: none offered)
    type_description_hash: str

    @classmethod
    def of_channel(cls, topic: str, typename: str, encoding: str, metadata: Mapping[str, str]) -> TopicInfo:
        """From an MCAP channel: its topic, schema name, message encoding and rosbag2 channel metadata."""
        return cls(topic, typename, encoding, metadata.get("offered_qos_profiles", ""),
                   metadata.get("topic_type_hash", ""))


@dataclass(frozen=True, slots=True)
class PartStats:
    """One file of a rosbag2 folder as ``metadata.yaml`` lists it: its name, messages, first and last log time (None
    when empty) and the messages per topic."""

    path: str
    message_count: int
    first_ns: int | None
    last_ns: int | None
    topics: tuple[tuple[TopicInfo, int], ...]


def _qos_list(text: str) -> list[dict[str, Any]]:
    """A channel's ``offered_qos_profiles`` YAML text as version 9 writes it in ``metadata.yaml`` (a list; enum
    names, also from a Humble file's integers), through rosbags' own parser and dumper; a new copy each call (the
    dumper would write a shared one as YAML aliases)."""
    return copy.deepcopy(_parsed_qos(text))


@cache
def _parsed_qos(text: str) -> list[dict[str, Any]]:
    """:func:`_qos_list`, parsed once per text (a YAML load per topic each time metadata.yaml is written is slow)."""
    from rosbags.rosbag2.metadata import dump_qos_v9, parse_qos

    try:
        return [dict(q) for q in dump_qos_v9(parse_qos(text))]
    except Exception as exc:  # noqa: BLE001 - a foreign channel's unreadable QoS: listed without profiles
        log.debug("offered_qos_profiles not read (%s): %r", exc, text[:80])
        return []


def bag_metadata(parts: Sequence[PartStats], *, custom_data: Mapping[str, str] | None = None) -> dict[str, Any]:
    """The ``metadata.yaml`` content of a rosbag2 folder of MCAP ``parts`` (oldest first), field for field as
    ``ros2 bag record -s mcap`` and rosbags' ``Writer`` write it (version :data:`BAG_VERSION`): the span and count
    of every message, per topic its metadata and count, per file its span and count, no bag-level compression
    (the MCAP chunks are zstd-compressed inside each file, as rosbag2's mcap plugin does)."""
    topics: dict[tuple[str, str], list] = {}
    for part in parts:
        for info, n in part.topics:
            entry = topics.setdefault((info.name, info.type), [info, 0])
            entry[1] += n
    firsts = [p.first_ns for p in parts if p.first_ns is not None and p.message_count]
    lasts = [p.last_ns for p in parts if p.last_ns is not None and p.message_count]
    start = min(firsts, default=0)
    files = []
    for p in parts:
        empty = p.first_ns is None or not p.message_count
        files.append({
            "path": p.path,
            "starting_time": {"nanoseconds_since_epoch": 0 if empty else p.first_ns},
            "duration": {"nanoseconds": 0 if empty else max(0, p.last_ns - p.first_ns)},
            "message_count": p.message_count,
        })
    return {"rosbag2_bagfile_information": {
        "version": BAG_VERSION,
        "storage_identifier": "mcap",
        "relative_file_paths": [p.path for p in parts],
        "duration": {"nanoseconds": max(0, max(lasts, default=start) - start)},
        "starting_time": {"nanoseconds_since_epoch": start},
        "message_count": sum(p.message_count for p in parts),
        "topics_with_message_count": [
            {
                "topic_metadata": {
                    "name": info.name,
                    "type": info.type,
                    "serialization_format": info.serialization_format,
                    "offered_qos_profiles": _qos_list(info.offered_qos_profiles),
                    "type_description_hash": info.type_description_hash,
                },
                "message_count": n,
            }
            for info, n in topics.values()
        ],
        "compression_format": "",
        "compression_mode": "",
        "files": files,
        "custom_data": dict(custom_data) if custom_data else {"recorded_by": LIBRARY},
        "ros_distro": BAG_ROS_DISTRO,
    }}


def write_bag_metadata(folder: str | Path, parts: Sequence[PartStats], **kwargs: Any) -> Path:
    """Write ``folder/metadata.yaml`` for ``parts`` (:func:`bag_metadata`), as rosbags' ``Writer`` dumps it (ruamel
    safe dumper, block style) and atomically (a temporary file renamed over it: a crash leaves the old one or the
    new one, never half of one). Returns its path; ``OSError`` when the disk refuses it."""
    folder = Path(folder)
    yaml = YAML(typ="safe")
    yaml.default_flow_style = False
    text = StringIO()
    yaml.dump(bag_metadata(parts, **kwargs), text)
    path = folder / BAG_METADATA
    tmp = path.with_suffix(".yaml.tmp")
    try:
        tmp.write_text(text.getvalue(), "utf8")
        tmp.replace(path)
    except OSError:
        tmp.unlink(missing_ok=True)  # a full disk: the metadata.yaml written before stays
        raise
    return path


def part_stats_of(path: str | Path) -> PartStats:
    """What an MCAP file on disk holds, for ``metadata.yaml``: from its summary's statistics when it has them, else
    (a file cut by a kill) from one pass over its messages, up to the cut.

    Raises
    ------
    RecordingError
        For a file that is not MCAP or cannot be read.
    """
    path = Path(path)
    with open(path, "rb") as f:
        summary = read_summary(f)
    stats = summary.statistics if summary is not None else None
    if stats is not None:
        infos = {cid: TopicInfo.of_channel(ch.topic, summary.schemas[ch.schema_id].name if ch.schema_id in
                                           summary.schemas else "", ch.message_encoding, ch.metadata)
                 for cid, ch in summary.channels.items()}
        counts = tuple((infos[cid], n) for cid, n in stats.channel_message_counts.items() if cid in infos)
        empty = stats.message_count == 0
        return PartStats(path.name, stats.message_count, None if empty else stats.message_start_time,
                         None if empty else stats.message_end_time, counts)
    per: dict[tuple[str, str], int] = {}
    first = last = None
    count = 0
    for m in Recording(path, "mcap", topics=None, start_ns=None, end_ns=None, remap=None).messages():
        per[(m.source, m.typename)] = per.get((m.source, m.typename), 0) + 1
        first = m.log_time_ns if first is None else min(first, m.log_time_ns)
        last = m.log_time_ns if last is None else max(last, m.log_time_ns)
        count += 1
    topics = tuple((TopicInfo.of_channel(t, ty, "cdr", _channel_metadata(t, ty)), n) for (t, ty), n in per.items())
    return PartStats(path.name, count, first, last, topics)


def bag_info(folder: str | Path) -> dict[str, Any]:
    """A rosbag2 folder's ``metadata.yaml`` (its ``rosbag2_bagfile_information``); {} when it is missing or does not
    read."""
    try:
        info = YAML(typ="safe").load((Path(folder) / BAG_METADATA).read_text())["rosbag2_bagfile_information"]
    except Exception as exc:  # noqa: BLE001 - missing, unreadable, not YAML, not a bag's
        log.debug("%s: no readable %s: %s", folder, BAG_METADATA, exc)
        return {}
    return info if isinstance(info, dict) else {}


_PART_INDEX = re.compile(r"_(\d+)\.mcap$")


def _part_index(path: Path) -> tuple[int, str]:
    """Where a bag's file goes among its files: ``<name>_<N>.mcap`` by N (the bag-split convention), else last."""
    m = _PART_INDEX.search(path.name)
    return (int(m.group(1)), path.name) if m else (1 << 62, path.name)


def bag_parts(folder: str | Path) -> list[Path]:
    """The MCAP files of a rosbag2 folder, oldest first: those its ``metadata.yaml`` lists (``relative_file_paths``,
    the missing ones warned and left out), then any other ``*.mcap`` in it by its ``_<N>`` index (a part a crash
    left before the metadata named it)."""
    folder = Path(folder)
    listed = [folder / Path(str(name)).name for name in bag_info(folder).get("relative_file_paths") or []]
    for p in listed:
        if not p.exists():
            log.warning("%s: %s lists %s, which is missing: its messages are not read", folder, BAG_METADATA, p.name)
    parts = [p for p in listed if p.exists()]
    known = set(parts)
    parts += sorted((p for p in folder.glob("*.mcap") if p not in known and p.is_file()), key=_part_index)
    return parts


def rebuild_bag_metadata(folder: str | Path) -> Path:
    """Write ``folder/metadata.yaml`` anew from the MCAP files in it (:func:`bag_parts`, each read by
    :func:`part_stats_of`: a cut one up to its cut), keeping the ``custom_data`` of the one there; returns its
    path."""
    folder = Path(folder)
    custom = bag_info(folder).get("custom_data") or None
    return write_bag_metadata(folder, [part_stats_of(p) for p in bag_parts(folder)],
                              custom_data={str(k): str(v) for k, v in custom.items()} if custom else None)


def mcap_bag(folder: str | Path) -> bool:
    """Whether ``folder`` is a rosbag2 folder of plain MCAP files (storage ``mcap``, no bag-level compression), read
    with this module's own MCAP reader (a part cut by a crash reads up to its cut); others go through rosbags."""
    info = bag_info(folder)
    if str(info.get("storage_identifier", "")) != "mcap" or str(info.get("compression_mode") or "") not in ("", "none"):
        return False
    return all(p.suffix == ".mcap" for p in bag_parts(folder))


# --------------------------------------------------------------------------------------------------------- reading


def normalize_topic(name: str) -> str:
    """A topic as a zenoh key: surrounding whitespace and leading/trailing ``/`` removed (``/tf`` → ``tf``)."""
    return name.strip().strip("/")


def parse_remaps(items: Sequence[str]) -> dict[str, str]:
    """Parse CLI-style remappings ``FROM=TO`` into ``{normalized FROM: normalized TO}``.

    Raises
    ------
    ValueError
        Naming the bad item when it is not exactly one ``=`` between two non-empty topic names.
    """
    remap: dict[str, str] = {}
    for item in items:
        parts = item.split("=")
        if len(parts) != 2 or not normalize_topic(parts[0]) or not normalize_topic(parts[1]):
            raise ValueError(
                f"bad remapping {item!r}: expected FROM=TO, e.g. /camera/left/image_raw=rover/stereo/left/image_raw"
            )
        src, dst = normalize_topic(parts[0]), normalize_topic(parts[1])
        if src in remap and remap[src] != dst:
            raise ValueError(f"bad remapping {item!r}: {src!r} is already remapped to {remap[src]!r}")
        remap[src] = dst
    return remap


_ABS_NS = re.compile(r"^@?(\d+)ns$")


def _seconds_ns(text: str) -> int | None:
    """Decimal seconds text as exact integer ns (no float rounding), or None if it is not a number."""
    try:
        value = decimal.Decimal(text)
    except decimal.InvalidOperation:
        return None
    if not value.is_finite():
        return None
    return int((value * 1_000_000_000).to_integral_value(rounding=decimal.ROUND_HALF_EVEN))


def parse_time(text: str, *, start_ns: int | None = None) -> int:
    """Parse a time into absolute ns (the recording's clock).

    Accepted forms: ``12.5`` (seconds from the recording start, needs ``start_ns``), ``@1765650000.25`` (absolute
    seconds), ``1765650000250000000ns`` (absolute ns), or an ISO 8601 date-time (``2026-12-13T18:00:00Z``; naive
    times are UTC).

    Raises
    ------
    ValueError
        For text that is none of these, or a relative time without ``start_ns``.
    """
    s = text.strip()
    if m := _ABS_NS.match(s):
        return int(m.group(1))
    if s.startswith("@"):
        seconds = _seconds_ns(s[1:])
        if seconds is None:
            raise ValueError(f"bad time {text!r}: '@' must be followed by seconds, e.g. @1765650000.25")
        return seconds
    rel = _seconds_ns(s)
    if rel is not None:
        if start_ns is None:
            raise ValueError(f"time {text!r} is relative to the recording start, which is not known here")
        return start_ns + rel
    try:
        when = _dt.datetime.fromisoformat(s.replace("Z", "+00:00"))
    except ValueError:
        raise ValueError(
            f"bad time {text!r}: give seconds from the start (12.5), absolute seconds (@1765650000.25), "
            "absolute ns (1765650000250000000ns) or ISO 8601 (2026-12-13T18:00:00Z)"
        ) from None
    if when.tzinfo is None:
        when = when.replace(tzinfo=_dt.UTC)
    delta = when - _dt.datetime(1970, 1, 1, tzinfo=_dt.UTC)
    return (delta.days * 86400 + delta.seconds) * 1_000_000_000 + delta.microseconds * 1000


@dataclass(frozen=True, slots=True)
class RecordedMessage:
    """One recorded message: ROS 2 CDR bytes with their topic, type and time.

    Attributes
    ----------
    topic : str
        Topic after normalisation and remapping.
    typename : str
        ROS 2 type, e.g. ``sensor_msgs/msg/Image``.
    log_time_ns : int
        Log time (our recordings: the header stamp), ns.
    data : bytes
        CDR payload (converted from ROS 1 serialisation for ``.bag`` files).
    source : str
        The topic as named in the file, before normalisation and remapping.
    publish_time_ns : int
        Publish time as recorded (MCAP), else the log time.
    """

    topic: str
    typename: str
    log_time_ns: int
    data: bytes
    source: str
    publish_time_ns: int = 0
    _typestore: Any = field(default=None, repr=False, compare=False)

    def decode(self) -> Any:
        """The rosbags message (numeric arrays are numpy views), decoded now.

        Raises
        ------
        schemas.errors.DecodeError
            Naming the topic, when the payload does not decode.
        """
        if self._typestore is not None:
            try:
                return self._typestore.deserialize_cdr(self.data, self.typename)
            except Exception as exc:  # rosbags raises assorted errors on bad bytes
                raise DecodeError(f"{exc} ({len(self.data)} bytes)", schema=self.typename, topic=self.topic) from exc
        return codec.decode(self.data, self.typename, topic=self.topic)


@dataclass(frozen=True, slots=True)
class Truncation:
    """Where reading a truncated recording stopped.

    Attributes
    ----------
    offset : int
        Byte offset of the end of the last complete record; everything after it was unreadable.
    file_size : int
        Size of the file in bytes.
    messages : int
        Messages delivered before the cut (after topic/time filtering).
    reason : str
        What was found at ``offset``.
    """

    offset: int
    file_size: int
    messages: int
    reason: str


@dataclass(frozen=True, slots=True)
class TopicSummary:
    """Per-topic figures of a recording (after remapping and filtering)."""

    topic: str
    typename: str
    count: int
    first_ns: int
    last_ns: int
    source: str

    @property
    def rate_hz(self) -> float | None:
        """Messages per second over the topic's span, or None for fewer than two messages or a zero span."""
        span = self.last_ns - self.first_ns
        return (self.count - 1) / (span * 1e-9) if self.count > 1 and span > 0 else None


@dataclass(frozen=True, slots=True)
class RecordingSummary:
    """What a recording holds: topics, types, counts, time span, metadata, and truncation if any."""

    path: Path
    format: str
    file_size: int
    topics: dict[str, TopicSummary]
    message_count: int
    start_ns: int | None
    end_ns: int | None
    metadata: list[tuple[str, dict[str, str]]]
    truncation: Truncation | None

    @property
    def duration_s(self) -> float:
        """Span from the first to the last message, s (0 when empty)."""
        return 0.0 if self.start_ns is None or self.end_ns is None else (self.end_ns - self.start_ns) * 1e-9


def read_summary(f: Any) -> Summary | None:
    """The summary section of a complete MCAP file, or None (no summary, or a truncated or damaged file)."""
    try:
        return make_reader(f).get_summary()
    except Exception as exc:  # any damage at the end of the file: fall back to the data section alone
        log.debug("no usable MCAP summary: %s", exc)
        return None


def _path_size(path: Path) -> int:
    if path.is_dir():
        return sum(p.stat().st_size for p in path.rglob("*") if p.is_file())
    return path.stat().st_size


def detect_format(path: Path) -> str:
    """``mcap``, ``ros1`` or ``rosbag2`` by what ``path`` holds; RecordingError for a missing, empty or other file."""
    if not path.exists():
        raise RecordingError("no such file or folder", path=path)
    if path.is_dir():
        if (path / "metadata.yaml").is_file():
            return "rosbag2"
        raise RecordingError("a folder but not a rosbag2 recording (no metadata.yaml)", path=path)
    with open(path, "rb") as f:
        head = f.read(16)
    if not head:
        raise RecordingError("empty file (0 bytes)", path=path)
    if head.startswith(MCAP_MAGIC):
        return "mcap"
    if head.startswith(ROS1_MAGIC):
        return "ros1"
    if MCAP_MAGIC.startswith(head[:8]) and len(head) < 8:
        raise RecordingError(f"truncated inside the MCAP magic ({len(head)} bytes)", path=path)
    raise RecordingError(
        f"not an MCAP file, ROS 1 bag or rosbag2 folder (starts with {head[:8]!r})", path=path, offset=0
    )


class Recording:
    """A recording opened for reading; see :func:`open_recording`.

    Attributes
    ----------
    path : Path
    format : {"mcap", "ros1", "rosbag2"}
    truncation : Truncation or None
        Set once :meth:`messages` has reached the cut of a truncated MCAP file.
    metadata : list of (name, dict)
        MCAP metadata records met so far (all of them after a full :meth:`messages` pass or :meth:`summary`).
    """

    def __init__(
        self,
        path: Path,
        fmt: str,
        *,
        topics: Sequence[str] | None,
        start_ns: int | None,
        end_ns: int | None,
        remap: Mapping[str, str] | None,
    ):
        self.path = path
        self.format = fmt
        self.remap = {normalize_topic(k): normalize_topic(v) for k, v in (remap or {}).items()}
        self.topics = None if topics is None else {normalize_topic(t) for t in topics}
        if start_ns is not None and end_ns is not None and end_ns <= start_ns:
            raise ValueError(f"end_ns ({end_ns}) must be after start_ns ({start_ns})")
        self.start_ns = start_ns
        self.end_ns = end_ns
        self.truncation: Truncation | None = None
        self.metadata: list[tuple[str, dict[str, str]]] = []
        self._foreign: dict[str, Any] = {}

    def __repr__(self) -> str:
        return f"Recording({str(self.path)!r}, format={self.format!r})"

    # ---- shared helpers

    def _route(self, source: str) -> str | None:
        """Output topic for a topic named ``source`` in the file, or None when filtered out."""
        norm = normalize_topic(source)
        out = self.remap.get(norm, norm)
        if self.topics is not None and out not in self.topics and norm not in self.topics:
            return None
        return out

    def _in_range(self, t: int) -> bool:
        return (self.start_ns is None or t >= self.start_ns) and (self.end_ns is None or t < self.end_ns)

    def _spans_range(self, first: int, last: int) -> bool:
        """Whether [first, last] overlaps the time range."""
        return (self.end_ns is None or first < self.end_ns) and (self.start_ns is None or last >= self.start_ns)

    def _typestore_for(self, typename: str, schema_text: str | None) -> Any:
        """None when the codec's ``typename`` is the file's, else a private typestore built from the file's schema
        text: a foreign type, or another version of one of ours (a results file recorded before a field was added
        decodes with the fields it has)."""
        if typename in self._foreign:
            return self._foreign[typename]
        known = typename in codec.TYPESTORE.fielddefs
        if known and not schema_text:
            return None
        store = None
        try:
            types = get_types_from_msg(schema_text, typename) if schema_text else {}
            if known and _field_names(types.get(typename)) == _field_names(codec.TYPESTORE.fielddefs[typename]):
                types = {}  # the codec's own version: its typestore (and its fast paths) decode it
            if types:
                store = get_typestore(Stores.EMPTY)
                store.register(types)
                if known:
                    log.info("%s: %s recorded with other fields than this version's: decoded with its own schema",
                             self.path, typename)
        except Exception as exc:  # rosbags parser errors are not one class
            if not known:
                log.warning("%s: cannot parse the schema of %s (%s); decode() will fail", self.path, typename, exc)
            store = None
        self._foreign[typename] = store
        return store

    # ---- public

    def messages(self) -> Iterator[RecordedMessage]:
        """Messages in file order (log-time order for our recordings), filtered by topic and time range.

        Raises
        ------
        RecordingError
            On a corrupted record (after delivering every message before it) or an unreadable file.
        """
        if self.format == "mcap" or (self.format == "rosbag2" and mcap_bag(self.path)):
            return self._mcap_messages()
        return self._rosbags_messages()

    def summary(self) -> RecordingSummary:
        """Topics, types, counts, first/last times, metadata and truncation, from one pass over the messages."""
        stats: dict[str, list] = {}
        for m in self.messages():
            s = stats.get(m.topic)
            if s is None:
                stats[m.topic] = [m.typename, 1, m.log_time_ns, m.log_time_ns, m.source]
            else:
                s[1] += 1
                s[2] = min(s[2], m.log_time_ns)
                s[3] = max(s[3], m.log_time_ns)
        topics = {
            t: TopicSummary(topic=t, typename=s[0], count=s[1], first_ns=s[2], last_ns=s[3], source=s[4])
            for t, s in sorted(stats.items())
        }
        return RecordingSummary(
            path=self.path,
            format=self.format,
            file_size=_path_size(self.path),
            topics=topics,
            message_count=sum(t.count for t in topics.values()),
            start_ns=min((t.first_ns for t in topics.values()), default=None),
            end_ns=max((t.last_ns for t in topics.values()), default=None),
            metadata=list(self.metadata),
            truncation=self.truncation,
        )

    # ---- MCAP

    def _classify_stop(self, f: Any, offset: int, size: int, exc: BaseException) -> str | None:
        """Why reading stopped at ``offset``: a truncation reason, or None when the record there is whole (corrupt)."""
        if offset + _RECORD_HEADER > size:
            return f"file ends {size - offset} bytes into a record header"
        f.seek(offset)
        head = f.read(_RECORD_HEADER)
        length = int.from_bytes(head[1:9], "little")
        if offset + _RECORD_HEADER + length > size:
            return f"record (opcode 0x{head[0]:02x}) of {length} bytes cut after {size - offset - _RECORD_HEADER}"
        return None

    def _open_chunk(self, chunk: Chunk, offset: int, path: Path) -> list:
        """The records of ``chunk`` (at byte ``offset`` of ``path``), CRC checked; RecordingError naming it if it is
        damaged."""
        try:
            return breakup_chunk(chunk, validate_crc=True)
        except Exception as exc:  # ZstdError, CRCValidationError, lz4 errors, short data
            raise RecordingError(
                f"corrupted {chunk.compression or 'uncompressed'} chunk ({len(chunk.data)} bytes, times "
                f"{chunk.message_start_time}..{chunk.message_end_time}): {exc}; `terrain recover` keeps the "
                "messages of the other chunks",
                path=path,
                offset=offset,
            ) from exc

    def _stopped_at(self, f: Any, offset: int, size: int, count: int, exc: Exception, path: Path) -> None:
        """The reader stopped at byte ``offset`` of ``path``: record the truncation (a cut file), or raise for a
        corrupted one."""
        reason = self._classify_stop(f, offset, size, exc)
        if reason is None:
            raise RecordingError(f"corrupted record: {exc}", path=path, offset=offset) from exc
        if offset <= len(MCAP_MAGIC):
            raise RecordingError(f"truncated before the MCAP header: {reason}", path=path) from exc
        self.truncation = Truncation(offset=offset, file_size=size, messages=count, reason=reason)
        log.warning("%s: truncated at byte %d of %d (%s); %d messages read before the cut", path, offset, size,
                    reason, count)

    def _mcap_messages(self) -> Iterator[RecordedMessage]:
        """Every message of an MCAP file, or of each MCAP file of a rosbag2 folder in turn (:func:`bag_parts`), in
        file order; see :meth:`_mcap_file_messages`."""
        self.truncation = None
        self.metadata = []
        for path in bag_parts(self.path) if self.path.is_dir() else [self.path]:
            yield from self._mcap_file_messages(path)

    def _mcap_file_messages(self, path: Path) -> Iterator[RecordedMessage]:
        """Every message of one MCAP file in file order, read with the streaming reader up to a cut (see
        :attr:`truncation`); chunks outside the time range are skipped unread when the summary allows."""
        size = path.stat().st_size
        schemas: dict[int, Schema] = {}
        channels: dict[int, tuple[str, str, str, Any] | None] = {}
        count = 0
        skipped: set[int] = set()

        def channel_info(ch: Channel) -> tuple[str, str, str, Any] | None:
            out = self._route(ch.topic)
            if out is None:
                return None
            if ch.message_encoding != "cdr":
                log.warning("%s: skipping topic %r (message encoding %r, not cdr)", path, ch.topic, ch.message_encoding)
                return None
            schema = schemas.get(ch.schema_id)
            if schema is None:
                raise RecordingError(
                    f"channel {ch.id} refers to unknown schema {ch.schema_id}", path=path, topic=ch.topic
                )
            text = schema.data.decode("utf-8", "replace") if schema.encoding == "ros2msg" else None
            return out, schema.name, ch.topic, self._typestore_for(schema.name, text)

        def handle(rec: Any, offset: int) -> Iterator[RecordedMessage]:
            nonlocal count
            if isinstance(rec, Message):
                if rec.channel_id not in channels:
                    if rec.channel_id not in skipped:
                        skipped.add(rec.channel_id)
                        log.warning("%s: byte %d: message on unknown channel %d skipped", path, offset, rec.channel_id)
                    return
                info = channels[rec.channel_id]
                if info is None or not self._in_range(rec.log_time):
                    return
                count += 1
                yield RecordedMessage(info[0], info[1], rec.log_time, rec.data, info[2], rec.publish_time, info[3])
            elif isinstance(rec, Schema):
                schemas[rec.id] = rec
            elif isinstance(rec, Channel):
                if rec.id not in channels:
                    channels[rec.id] = channel_info(rec)

        with open(path, "rb") as f:
            # a complete file's summary lists every schema and channel, so chunks outside the time range can be
            # skipped unread; without one (truncated file) every chunk must be opened for the channels it defines
            preload = read_summary(f)
            if preload is not None:
                schemas.update(preload.schemas)
                for ch in preload.channels.values():
                    channels[ch.id] = channel_info(ch)
            may_skip = preload is not None and len(preload.channels) > 0
            f.seek(0)
            reader = StreamReader(f, emit_chunks=True, record_size_limit=None)
            records = reader.records
            offset = f.tell()  # end of the last complete record
            while True:
                try:
                    rec = next(records)
                except StopIteration:
                    return
                except Exception as exc:  # EndOfFile, struct.error, McapError ...: where it stopped tells which
                    self._stopped_at(f, offset, size, count, exc, path)
                    return
                rec_offset, offset = offset, f.tell()
                if isinstance(rec, Chunk):
                    if may_skip and not self._spans_range(rec.message_start_time, rec.message_end_time):
                        continue
                    for r in self._open_chunk(rec, rec_offset, path):
                        yield from handle(r, rec_offset)
                elif isinstance(rec, Metadata):
                    self.metadata.append((rec.name, dict(rec.metadata)))
                elif isinstance(rec, DataEnd | Footer):
                    return  # the summary section only repeats what the data section held
                else:
                    yield from handle(rec, rec_offset)

    # ---- ROS 1 bags and rosbag2 folders (rosbags)

    def _rosbags_messages(self) -> Iterator[RecordedMessage]:
        from rosbags.highlevel import AnyReader

        path = self.path
        self.truncation = None
        self.metadata = []
        try:
            reader = AnyReader([path], default_typestore=codec.TYPESTORE)
            reader.open()
        except Exception as exc:  # rosbags raises several unrelated classes (reader, typesys, sqlite, yaml)
            raise RecordingError(f"cannot open {self.format} recording: {exc}", path=path) from exc
        try:
            convert = {}
            for conn in reader.connections:
                out = self._route(conn.topic)
                if out is None:
                    continue
                convert[conn.id] = (out, *self._converter(reader, conn))
            selected = [c for c in reader.connections if c.id in convert]
            if not selected:
                return
            stream = reader.messages(connections=selected, start=self.start_ns, stop=self.end_ns)
            while True:
                try:
                    conn, t, raw = next(stream)
                except StopIteration:
                    return
                except Exception as exc:
                    raise RecordingError(f"cannot read {self.format} recording: {exc}", path=path) from exc
                out, typename, fn, store = convert[conn.id]
                try:
                    data = bytes(fn(raw))
                except Exception as exc:
                    raise RecordingError(
                        f"cannot convert a ROS 1 {conn.msgtype} message to CDR: {exc}", path=path, topic=conn.topic
                    ) from exc
                yield RecordedMessage(out, typename, t, data, conn.topic, t, store)
        finally:
            reader.close()

    def _converter(self, reader: Any, conn: Any) -> tuple[str, Any, Any]:
        """(ROS 2 typename, raw → CDR function, private typestore or None) for one rosbags connection."""
        from rosbags.convert.converter import STATIC_MSGTYPE_RENAMES, is_same_wireformat, migrate_bytes

        if reader.is2:
            text = conn.msgdef.data if conn.msgdef.format.name == "MSG" else None
            store = self._typestore_for(conn.msgtype, text) if text else None
            if store is None and conn.msgtype not in codec.TYPESTORE.fielddefs:
                store = reader.typestore  # IDL or no definition: rosbags' own store holds the type
            return conn.msgtype, (lambda raw: raw), store
        typename = STATIC_MSGTYPE_RENAMES.get(conn.msgtype, conn.msgtype)
        src = reader.typestore
        dst = codec.TYPESTORE
        store = None
        if typename not in dst.fielddefs:
            # a type of the bag's own: register it, with the ROS 2 header, in a private ROS 2 store
            store = get_typestore(Stores.EMPTY)
            store.register({**src.fielddefs, "std_msgs/msg/Header": dst.fielddefs["std_msgs/msg/Header"]})
            dst = store
        if is_same_wireformat(src, dst, conn.msgtype, typename):
            return typename, (lambda raw, d=dst, n=typename: d.ros1_to_cdr(raw, n)), store
        cache: dict[str, object] = {}
        log.info("%s: %s on %r migrated field by field to %s", self.path, conn.msgtype, conn.topic, typename)

        def migrate(raw: bytes) -> memoryview:
            return migrate_bytes(src, dst, conn.msgtype, typename, cache, raw, src_is2=False, dst_is2=True)

        return typename, migrate, store


def open_recording(
    path: str | Path,
    *,
    topics: Sequence[str] | None = None,
    start_ns: int | None = None,
    end_ns: int | None = None,
    remap: Mapping[str, str] | None = None,
) -> Recording:
    """Open an MCAP file, ROS 1 ``.bag`` or rosbag2 folder (sqlite3 or mcap storage) for reading.

    Parameters
    ----------
    path : str or Path
        The recording.
    topics : sequence of str, optional
        Keep only these topics (matched after remapping, or by their name in the file; leading ``/`` ignored).
    start_ns, end_ns : int, optional
        Keep messages with ``start_ns <= log time < end_ns`` (absolute ns; see :func:`parse_time`).
    remap : dict, optional
        ``{name in the file: topic to deliver it on}``, e.g.
        ``{"/camera/left/image_raw": "rover/stereo/left/image_raw"}``; leading ``/`` normalised.

    Returns
    -------
    Recording

    Raises
    ------
    RecordingError
        If the path is missing, empty or not a recording.
    """
    path = Path(path)
    return Recording(path, detect_format(path), topics=topics, start_ns=start_ns, end_ns=end_ns, remap=remap)


def head_metadata(path: str | Path) -> dict[str, dict[str, str]]:
    """The metadata records at the head of an MCAP file (before its first chunk or message), by name; {} for a
    file that is not MCAP or holds none there (read without opening a chunk, whole or cut short)."""
    found: dict[str, dict[str, str]] = {}
    try:
        with open(path, "rb") as f:
            if f.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
                return found
            f.seek(0)
            for rec in StreamReader(f, emit_chunks=True, record_size_limit=None).records:
                if isinstance(rec, Metadata):
                    found[rec.name] = dict(rec.metadata)
                elif isinstance(rec, Chunk | Message | DataEnd | Footer):
                    break
    except Exception as exc:  # noqa: BLE001 - a file cut inside its head: what came before the cut
        log.debug("%s: head metadata read up to %s", path, exc)
    return found


def _split_parts(path: Path) -> list[Path]:
    """``<stem>_0000.mcap``, ``<stem>_0001.mcap`` ... next to ``path`` (a split recording), in order."""
    parts, index = [], 0
    while (part := path.with_name(f"{path.stem}_{index:04d}{path.suffix or '.mcap'}")).exists():
        parts.append(part)
        index += 1
    return parts


def _continued(path: Path) -> list[Path]:
    """``path`` preceded by the parts it continues (its ``terrain record`` metadata's ``continues``, followed
    back), oldest first; a named part that is missing ends the chain (warned)."""
    chain, seen = [path], {path.resolve()}
    while name := head_metadata(chain[0]).get(RECORD_METADATA, {}).get(CONTINUES_KEY, ""):
        before = chain[0].with_name(name)
        if before.resolve() in seen:
            break
        if not before.exists():
            log.warning("%s continues %s, which is missing: its messages are not read", chain[0], before)
            break
        seen.add(before.resolve())
        chain.insert(0, before)
    return chain


def recording_parts(path: str | Path) -> list[Path]:
    """Every file of one recorded run, oldest first: a rosbag2 folder of MCAP files (the results of ``terrain
    demo``) its files (:func:`bag_parts`: its splits and a restarted recorder's continuations are its next parts);
    for a bare MCAP file the parts a restarted recorder continued (``<stem>.crashed-N.mcap``, named by each file's
    ``continues``) before ``path``; for a split run (``path`` itself absent) ``<stem>_0000.mcap`` ... each with the
    parts it continues. ``[path]`` for any other recording (a bag, a rosbag2 folder of sqlite3, a missing path)."""
    path = Path(path)
    if path.is_dir():
        parts = bag_parts(path) if (path / BAG_METADATA).is_file() and mcap_bag(path) else []
        return parts or [path]
    if path.suffix not in (".mcap", ""):
        return [path]
    parts = [path] if path.exists() else _split_parts(path)
    if not parts:
        return [path]
    return [p for part in parts for p in _continued(part)]


def recording_start_ns(path: str | Path) -> int | None:
    """The earliest log time in a recording (for relative :func:`parse_time`), or None when it has no messages.

    Read from the statistics of a complete MCAP file; otherwise from one pass over the messages.
    """
    rec = open_recording(path)
    if rec.format == "mcap":
        with open(rec.path, "rb") as f:
            summary = read_summary(f)
        stats = summary.statistics if summary is not None else None
        if stats is not None and stats.message_count > 0:
            return stats.message_start_time
    return rec.summary().start_ns


__all__ = [
    "BAG_METADATA",
    "BAG_VERSION",
    "DUPLICATES_KEY",
    "PartStats",
    "TopicInfo",
    "bag_info",
    "bag_metadata",
    "bag_parts",
    "mcap_bag",
    "part_stats_of",
    "rebuild_bag_metadata",
    "write_bag_metadata",
    "RecordedMessage",
    "Recording",
    "RecordingError",
    "RecordingSummary",
    "RecordingWriteError",
    "RecordingWriter",
    "CONTINUES_KEY",
    "RECORD_METADATA",
    "STOPPED_METADATA",
    "TopicSummary",
    "Truncation",
    "normalize_topic",
    "head_metadata",
    "open_recording",
    "parse_remaps",
    "recording_parts",
    "offered_qos_profiles",
    "parse_time",
    "recording_start_ns",
    "ros2_topic",
]


def _field_names(fielddef: Any) -> tuple[str, ...] | None:
    """The field names of a rosbags type definition (constants, fields), None without one."""
    return None if fielddef is None else tuple(name for name, _ in fielddef[1])
