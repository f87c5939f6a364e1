"""``record`` service: zenoh → a rosbag2 folder of MCAP files (or one bare MCAP file), storing each message's CDR
bytes as received (no re-encoding): the topics recorded, the service loop (:func:`record`) and its command line.

The default topics are the pipeline's inputs as received (images, camera_info, odometry, ``tf_static``, ``tf``,
labels), the patch-wise classes, the fused patches, the map topics, ``terrain/done`` and diagnostics; disparity,
point clouds, pixel-wise class images and features only with ``--all`` or ``--topics``.

What is written, and how (log time, order, parts, crash safety, a full disk, bad input), is
:class:`services.io.split_recorder.SplitRecorder`'s; the loop flushes it every ``FLUSH_S`` seconds, publishes the
recorder's health each second (``dropped.disk_full`` once the disk is full, ``bad.undecodable``,
``bad.foreign_session``) and exits 0 at stop, whatever the recording met.
"""

from __future__ import annotations

import argparse
import logging
import threading
import time
from collections import deque
from collections.abc import Sequence
from pathlib import Path

from schemas import topics as T
from services.io.record_clock import OdometryTf, log_time_ns, stamp_of
from services.io.split_recorder import (
    CHECKED_TOPICS,
    CHUNK_BYTES,
    COMPRESSION,
    COMPRESSIONS,
    HOLD_S,
    REORDER_NS,
    RESULT_TOPICS,
    RecordStats,
    SplitRecorder,
    drop_reason,
)
from services.runtime.bus import Arrivals, Bus, BusOptions
from services.runtime.node import Envelope, Node, NodeStats
from services.runtime.process import freeze_startup_objects
from services.runtime.sessions import SessionGate
from services.runtime.signals import stop_on_signals
from services.runtime.topic_names import given_topic

__all__ = [
    "ALL_TOPICS",
    "CHECKED_TOPICS",
    "CHUNK_BYTES",
    "COMPRESSION",
    "COMPRESSIONS",
    "DEFAULT_TOPICS",
    "FLUSH_S",
    "HOLD_S",
    "INPUT_TOPICS",
    "REORDER_NS",
    "RESULT_TOPICS",
    "OdometryTf",
    "RecordStats",
    "SplitRecorder",
    "drop_reason",
    "log_time_ns",
    "main",
    "record",
    "resolve_topics",
    "stamp_of",
]

log = logging.getLogger(__name__)

FLUSH_S = 1.0
"""Seconds between chunk flushes (what a kill -9 of the recorder can lose)."""
TAKE_S = 0.01
"""Seconds between two takes of what arrived while none waits (:class:`~services.runtime.bus.Arrivals`): a wakeup
of a waiting thread costs ~50-60 us of CPU on a two-core virtual machine, and the recorder takes ~30 messages a
frame (``scripts/delivery_cost.py``: a message received 128 -> 97 us, medians of 3 runs). A message waits at most
this long on top of the ``HOLD_S`` it may be held for its log-time order; once nothing came, the wait doubles up to
:data:`QUIET_TAKE_S` (the idle recorder 11 -> 5 ms CPU a second)."""
QUIET_TAKE_S = 0.1
"""Longest wait between two takes while nothing comes."""

INPUT_TOPICS: tuple[str, ...] = (
    T.LEFT_IMAGE,
    T.RIGHT_IMAGE,
    T.LEFT_IMAGE_COMPRESSED,
    T.RIGHT_IMAGE_COMPRESSED,
    T.LEFT_IMAGE_RECT_COLOR,
    T.RIGHT_IMAGE_RECT_COLOR,
    T.LEFT_IMAGE_RECT_COLOR_COMPRESSED,
    T.RIGHT_IMAGE_RECT_COLOR_COMPRESSED,
    T.LEFT_IMAGE_RECT,
    T.RIGHT_IMAGE_RECT,
    T.LEFT_IMAGE_RECT_COMPRESSED,
    T.RIGHT_IMAGE_RECT_COMPRESSED,
    T.LEFT_CAMERA_INFO,
    T.RIGHT_CAMERA_INFO,
    T.ODOM,
    T.TF_STATIC,
    T.TF,
    T.LEFT_LABELS,
    *T.WHEEL_IMU.values(),
    *T.WHEEL_STATE.values(),
)
DEFAULT_TOPICS: tuple[str, ...] = INPUT_TOPICS + RESULT_TOPICS
"""What ``terrain record`` records without ``--topics``/``--all`` (no disparity, point clouds, class images)."""
ALL_TOPICS: tuple[str, ...] = tuple(T.TOPIC_TYPES)


def resolve_topics(
    names: Sequence[str] | None, *, all_topics: bool = False, namespace: str = T.DEFAULT_NAMESPACE
) -> tuple[str, ...]:
    """Relative topics to record: ``names`` (relative or under ``namespace``), every known topic, or the default.

    Raises
    ------
    ValueError
        Naming a topic that is not a valid key.
    """
    if all_topics:
        return ALL_TOPICS
    if not names:
        return DEFAULT_TOPICS
    out = []
    for n in names:
        rel = given_topic(n, namespace)
        T.topic(rel, namespace)  # validates (ValueError naming it)
        if rel not in out:
            out.append(rel)
    return tuple(out)


def _health_of(health: NodeStats, stats: RecordStats) -> None:
    """The recorder's health from what it wrote: in, bad (skipped), dropped by reason once it stopped writing."""
    health.received = stats.messages
    health.duplicates = stats.duplicates
    undecodable = sum(stats.undecodable.values())
    health.bad = sum(stats.skipped.values()) + undecodable
    health.dropped = sum(stats.dropped.values())
    health.reasons = {f"dropped.{k}": v for k, v in stats.dropped.items()}
    if undecodable:
        health.reasons["bad.undecodable"] = undecodable
    if stats.foreign:
        health.bad += stats.foreign
        health.reasons["bad.foreign_session"] = stats.foreign
    health.last_error = stats.stopped or next(reversed(stats.skipped), "")


def record(
    options: BusOptions,
    path: Path,
    *,
    topics: Sequence[str] = DEFAULT_TOPICS,
    split_bytes: int | None = None,
    split_ns: int | None = None,
    max_messages: int | None = None,
    idle_timeout: float | None = None,
    duration_s: float | None = None,
    stop: threading.Event | None = None,
    ready: threading.Event | None = None,
    compression: str = COMPRESSION,
) -> RecordStats:
    """Record ``topics`` from zenoh into ``path`` until stopped, ``max_messages``, ``idle_timeout`` s without a
    message (after the first) or ``duration_s``.

    Parameters
    ----------
    options : BusOptions
        How to reach the others (namespace included).
    path : Path
        Output MCAP (split into ``<stem>_NNNN.mcap`` when ``split_bytes`` or ``split_ns`` is given).
    topics : sequence of str
        Relative topics (see :func:`resolve_topics`).
    ready : threading.Event, optional
        Set once the subscriptions are declared.
    compression : {"lz4", "zstd", "none"}
        The chunks' compression (:data:`COMPRESSION`).

    Returns
    -------
    RecordStats
    """
    stop = stop or threading.Event()
    inbox = Arrivals()  # unbounded: zenoh's callback never blocks, so closing cannot deadlock
    bus = Bus(options)
    recorder = SplitRecorder(
        path,
        namespace=options.namespace,
        topics=topics,
        split_bytes=split_bytes,
        split_ns=split_ns,
        compression=compression,
    )
    t0 = last = time.monotonic()
    gate = SessionGate(options.session)

    def admit(env: Envelope) -> bool:  # a pinned run's recorder keeps another client's messages out of its results
        if gate.admits(env.topic, env.source):
            return True
        recorder.stats.foreign += 1
        return False

    try:
        bus.warm_transport()  # its first frames' large messages arrive on grown buffers
        bus.subscribe(list(topics), inbox, admit=admit if gate.pinned else None)
        freeze_startup_objects()
        if ready is not None:
            ready.set()
        health = Node()
        health.name = "record"
        last_health = 0.0
        last_flush = time.monotonic()
        own: deque[bytes] = deque(maxlen=8)  # our own health messages come back: not recorded
        wait = TAKE_S
        while not stop.is_set():
            now = time.monotonic()
            if now - last_health >= 1.0:  # health each second: a supervisor waits for it to know we subscribed
                _health_of(health.stats, recorder.stats)
                beat = health.diagnostics(time.time_ns())
                own.append(beat.encode())
                bus.publish(beat)
                last_health = now
            if duration_s is not None and now - t0 >= duration_s:
                break
            if now - last_flush >= FLUSH_S:
                recorder.flush()
                last_flush = now
                if max_messages is not None and recorder.stats.messages >= max_messages:
                    break  # the flush wrote the last of them out of the hold
            if not inbox:  # what came is taken every TAKE_S: no wakeup of this loop per message
                if idle_timeout is not None and recorder.stats.messages and now - last > idle_timeout:
                    break
                stop.wait(wait)
                wait = min(2 * wait, QUIET_TAKE_S)  # quiet: fewer wakeups, up to what the old queue's timeout was
                continue
            wait = TAKE_S
            last = time.monotonic()
            if _write_arrived(recorder, inbox, own, max_messages):
                break
    finally:
        bus.close()
        while inbox and (max_messages is None or recorder.stats.messages < max_messages):
            recorder.write(inbox.popleft())  # what arrived before the session closed is still written
        recorder.close()
    return recorder.stats


def _write_arrived(recorder: SplitRecorder, inbox: Arrivals, own: deque[bytes], max_messages: int | None) -> bool:
    """Write what had arrived (in arrival order; our own health left out); True once ``max_messages`` are written."""
    for _ in range(len(inbox)):  # what is there now: the loop's health and flushes come between two takes
        env = inbox.popleft()
        if env.topic == T.DIAGNOSTICS and env.data in own:
            continue
        recorder.write(env, received_ns=time.time_ns())
        if max_messages is not None and recorder.stats.messages >= max_messages:
            return True
    return False


def main(args: argparse.Namespace) -> int:
    from services.runtime.bus_flags import bus_options

    options = bus_options(args)
    topics = resolve_topics(args.topics, all_topics=args.all, namespace=options.namespace)
    split_bytes = int(args.split_size * 1_000_000) if args.split_size else None
    split_ns = int(args.split_time * 1e9) if args.split_time else None
    print(f"terrain record: {len(topics)} topics → {args.out} (Ctrl-C to stop)", flush=True)
    with stop_on_signals(threading.Event()) as stop:
        stats = record(
            options,
            args.out,
            topics=topics,
            split_bytes=split_bytes,
            split_ns=split_ns,
            max_messages=args.max_messages,
            idle_timeout=args.idle_timeout,
            duration_s=args.duration,
            stop=stop,
            compression=args.compression,
        )
    derived = f" and {stats.derived} tf from odometry" if stats.derived else ""
    bag = f" of the rosbag2 folder {stats.bag}" if stats.bag is not None else ""
    print(
        f"terrain record: {stats.messages} messages{derived} ({stats.payload_bytes / 1e6:.1f} MB) in "
        f"{len(stats.files)} file(s){bag}: {', '.join(str(f) for f in stats.files)}"
    )
    if stats.duplicates:
        print(
            f"terrain record: {stats.duplicates} exact re-sends (the same topic, sequence, session and bytes: "
            "re-sent frames) recorded once"
        )
    for topic, n in sorted(stats.per_topic.items()):
        print(f"  {T.topic(topic, options.namespace)}: {n}")
    if stats.stopped:
        dropped = ", ".join(f"{n} {reason}" for reason, n in stats.dropped.items())
        print(f"terrain record: recording stopped: {stats.stopped}; not written: {dropped or 0}")
    return 0
