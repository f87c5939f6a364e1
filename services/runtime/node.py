"""The shape every streaming service shares: envelopes in, envelopes out, duplicates dropped, health counted.

A service is a :class:`Node`: ``handle(envelope)`` returns the envelopes to publish. :func:`run` drives a node over
any iterable of envelopes (tests pass lists; ``services.runtime.bus.serve`` passes what zenoh delivers), so the same
code runs in one process or behind zenoh. Every envelope carries the source frame's ``sequence`` and the wall-clock time
at which the source published it, so latency is measurable on replayed data whose stamps lie in the past.
"""

from __future__ import annotations

import logging
import random
import time
from collections import OrderedDict, deque
from collections.abc import Callable, Iterable, Iterator, Mapping
from dataclasses import dataclass, field
from typing import Any, TypeVar

import numpy as np

from schemas import codec
from schemas import topics as T
from schemas.errors import DecodeError, SchemaError
from services.runtime.clock import DATA_CLOCK_KEY, WALL_TIME_KEY, DataClock, envelope_stamp_ns, wall_time_text
from services.runtime.sessions import SessionGate, Verdict

log = logging.getLogger(__name__)

R = TypeVar("R")


@dataclass
class Envelope:
    """One message on the bus.

    Attributes
    ----------
    topic : str
        Topic relative to the namespace (``stereo/left/image_raw``), or a global one (``tf_static``).
    typename : str
        ROS 2 type of the payload.
    sequence : int
        Source frame sequence number (0 for messages that belong to no frame, such as camera_info or tf_static).
    source_time : float
        Wall-clock time (s, ``time.time()``) at which the source published the frame.
    data : bytes or None
        CDR payload; built lazily from ``msg`` when needed.
    msg : rosbags message or None
        Decoded message; decoded lazily from ``data`` when needed.
    source : int
        The source session (a replay pass, a capture run; 0 = unknown): sequences count within one, so a new
        one (a second source, a restarted camera starting again at 0) resets what the stages have seen.
    """

    topic: str
    typename: str
    sequence: int = 0
    source_time: float = 0.0
    data: bytes | None = None
    msg: Any = None
    source: int = 0
    _parsed: dict[Callable[[Any], Any], Any] = field(default_factory=dict, init=False, repr=False, compare=False)

    def decode(self) -> Any:
        """The message (decoded once); raises ``schemas.errors.DecodeError`` naming topic and schema, also for bytes
        whose type (as the sender names it) is not one its topic carries (:func:`wrong_type`): a stage then counts
        it bad and ends its frame as for any input it cannot use."""
        if self.msg is None:
            if (wrong := wrong_type(self)) is not None:
                raise DecodeError(wrong, schema=self.typename, topic=self.topic)
            self.msg = codec.decode(self.data, self.typename, topic=self.topic)
        return self.msg

    def parsed(self, parse: Callable[[Any], R]) -> R:
        """``parse(self.decode())``, once per envelope and parser: every stage of a process that this envelope
        reaches shares the record (so none may change it). A parser that raises keeps nothing."""
        if parse not in self._parsed:
            self._parsed[parse] = parse(self.decode())
        return self._parsed[parse]

    def encode(self) -> bytes:
        """The CDR payload (encoded once)."""
        if self.data is None:
            self.data = codec.encode(self.msg, topic=self.topic)
        return self.data


UNMAPPED = "unmapped"
"""The reason key of the map's ``FrameDone`` (``ok = true``) for a frame it has classified but cannot place on the
ground (image-block patches: a camera without range, imported images): ended, scored, not mapped."""


def frame_done_msg(
    sequence: int,
    stamp_ns: int,
    *,
    stage: str,
    source_time: float,
    ok: bool = True,
    message: str = "",
    frame_id: str = "odom",
) -> Any:
    """``terrain_msgs/FrameDone``: ``stage`` has finished frame ``sequence`` (``ok=False``: refused it, ``message``
    says why; lockstep replay moves on either way)."""
    return codec.make(
        "terrain_msgs/msg/FrameDone",
        header=codec.header(stamp_ns, frame_id),
        sequence=sequence,
        stage=stage,
        source_publish_time=source_time,
        ok=ok,
        message=message,
    )


def new_source_id() -> int:
    """A source session id for a replay or a capture run (random, non-zero)."""
    return random.getrandbits(32) | 1


def out(topic: str, msg: Any, sequence: int, source_time: float) -> Envelope:
    """An outgoing envelope for ``msg`` on ``topic`` (relative), typed by the message itself."""
    return Envelope(topic, codec.typename_of(msg), sequence, source_time, None, msg)


@dataclass
class NodeStats:
    """Health of one service, published on ``diagnostics``: ``dropped`` counts the frames the stage itself gave up
    (never paired, no pose, a frame whose other inputs never came), ``queue_dropped`` the inputs its live queue
    let go (the newest wins); diagnostics give both and their sum."""

    received: int = 0
    published: int = 0
    dropped: int = 0
    queue_dropped: int = 0
    duplicates: int = 0
    bad: int = 0
    abstained: int = 0
    waiting: int = 0
    last_error: str = ""
    reasons: dict[str, int] = field(default_factory=dict)
    processing_ms: deque = field(default_factory=lambda: deque(maxlen=500))
    latency_ms: deque = field(default_factory=lambda: deque(maxlen=500))

    #: Frames that may wait (for a right image, a pose) before the health says WARN.
    WAITING_WARN = 4

    @property
    def warn(self) -> bool:
        """Whether the health is WARN rather than OK: input was bad or dropped, or frames wait for what is late."""
        return bool(self.bad or self.dropped or self.queue_dropped or self.waiting >= self.WAITING_WARN)

    def count(self, kind: str, reason: str, message: str = "") -> None:
        """One frame or input ``"dropped"`` or ``"bad"``, or one frame a classifier ``"abstained"`` from, for
        ``reason`` (a short key, e.g. ``unpaired``, ``gray_input``), counted per reason on diagnostics
        (``dropped.unpaired``, ``abstained.gray_input``); ``message`` becomes ``last_error``."""
        setattr(self, kind, getattr(self, kind) + 1)
        key = f"{kind}.{reason}"
        self.reasons[key] = self.reasons.get(key, 0) + 1
        if message:
            self.last_error = message

    def summary(self) -> dict[str, float]:
        """Counters plus median / p99 processing time and latency (ms) over the recent window."""

        def pct(values: deque, q: float) -> float:
            return float(np.percentile(values, q)) if values else float("nan")

        return {
            "in": self.received,
            "out": self.published,
            "dropped": self.dropped + self.queue_dropped,
            "dropped_by_stage": self.dropped,
            "dropped_from_queue": self.queue_dropped,
            "duplicates": self.duplicates,
            "bad": self.bad,
            "abstained": self.abstained,
            "waiting": self.waiting,
            **dict(sorted(self.reasons.items())),
            "processing_ms_p50": pct(self.processing_ms, 50),
            "processing_ms_p99": pct(self.processing_ms, 99),
            "latency_ms_p50": pct(self.latency_ms, 50),
            "latency_ms_p99": pct(self.latency_ms, 99),
        }


class SeenSequences:
    """The sequences a stage has done, bounded (old ones forgotten): for dropping duplicates of re-sent frames."""

    def __init__(self, capacity: int = 4096) -> None:
        self._seen: OrderedDict[int, None] = OrderedDict()
        self.capacity = capacity

    def __contains__(self, sequence: int) -> bool:
        return sequence in self._seen

    def add(self, sequence: int) -> bool:
        """Record ``sequence``; False if it was already done (a duplicate)."""
        if sequence in self._seen:
            return False
        self._seen[sequence] = None
        if len(self._seen) > self.capacity:
            self._seen.popitem(last=False)
        return True


class FrameGather:
    """Collects the envelopes of one frame (by sequence) from several topics until a stage has all it needs.

    Frames already done are duplicates (counted by the caller's stats); incomplete frames beyond ``capacity`` are
    given up, oldest first, and counted as dropped.
    """

    def __init__(self, stats: NodeStats, *, capacity: int = 256) -> None:
        self.stats = stats
        self.capacity = capacity
        self.waiting: dict[int, dict[str, Envelope]] = {}
        self.done = SeenSequences()

    def clear(self) -> None:
        """Forget every frame, waiting or done (a new source session)."""
        self.waiting.clear()
        self.done = SeenSequences(self.done.capacity)

    def add(self, env: Envelope, slot: str, wanted: int) -> dict[str, Envelope] | None:
        """File ``env`` under ``slot`` of its frame; return the frame's slots once ``wanted`` are filled, else None."""
        if env.sequence in self.done:
            self.stats.duplicates += 1
            return None
        frame = self.waiting.setdefault(env.sequence, {})
        frame[slot] = env
        if len(frame) < wanted:
            while len(self.waiting) > self.capacity:  # a frame whose other inputs never came
                self.waiting.pop(min(self.waiting))
                self.stats.count("dropped", "incomplete")
            return None
        del self.waiting[env.sequence]
        self.done.add(env.sequence)
        return frame


TakeSamples = Callable[[str, list[bytes], list[int]], tuple[bool, list[int]]]
"""A taker of sampled messages (:meth:`Node.take_samples`): ``take(topic, payloads, sources)`` -> (whether the
loop should take a turn now, the indices of the payloads it could not read)."""


def take_each(take: Callable[[str, bytes, int], bool]) -> TakeSamples:
    """A :data:`TakeSamples` of a taker of one message (:meth:`Node.take_sample`): each in turn, those it raises
    ``SchemaError`` or ``ValueError`` on not read."""

    def take_samples(topic: str, datas: list[bytes], sources: list[int]) -> tuple[bool, list[int]]:
        wake, unread = False, []
        for i, (data, source) in enumerate(zip(datas, sources, strict=True)):
            try:
                wake = take(topic, data, source) or wake
            except (SchemaError, ValueError):
                unread.append(i)
        return wake, unread

    return take_samples


class Node:
    """Base of every service: subclasses set ``name`` and ``inputs`` and implement :meth:`handle`."""

    name: str = "node"
    #: Every input belongs to one frame (patch features, classes): an input refused as bad ends its frame with a
    #: FrameDone (``ok = false``, the reason), so lockstep moves on at once.
    ends_bad_frames: bool = False
    #: At a stop, what has already arrived is handled before the node closes (a sink: the recording keeps it).
    drains_on_stop: bool = False
    inputs: tuple[str, ...] = ()
    outputs: tuple[str, ...] = ()  # published every frame (declared, and their codecs built, at start)
    optional_outputs: tuple[str, ...] = ()  # made only when someone subscribes (see ``listened``)
    #: High-rate sensor inputs whose stamps do not move the data clock (a wheel's 100 Hz IMU: the frames' stamps
    #: bracket them, and reading each one's header stamp cost 5 us of the learner's ~20 us a message).
    unclocked_topics: frozenset[str] = frozenset()
    #: Inputs of those that, behind zenoh, wait in zenoh's own FIFO channels and reach :meth:`take_sample` as bytes
    #: a batch at a time, from the loop's thread before each input and every 10 ms: no envelope, no queue, no turn
    #: of the loop, no Python in zenoh's thread (a replay's wheels are ~440 messages a frame). They are pulled in
    #: the order of :attr:`inputs`, each topic in arrival order.
    sampled_topics: frozenset[str] = frozenset()

    def __init__(self) -> None:
        self.stats = NodeStats()
        # whether anyone subscribes to a topic: behind zenoh the bus's matching status (optional outputs such as
        # pixel-wise class images are only made when listened to); in one process, always
        self.listened: Callable[[str], bool] = lambda topic: True
        self.source = 0  # the source session of the inputs (0: none seen)
        self.gate = SessionGate()  # which sessions it takes (behind zenoh: the bus's --session pins one)
        self.clock = DataClock()  # the data clock: its health and the frames it refuses are stamped on it

    def handle(self, env: Envelope) -> Iterable[Envelope]:
        """Process one input; return the envelopes to publish."""
        raise NotImplementedError

    def take_sample(self, topic: str, data: bytes, source: int) -> bool:
        """Take one message of :attr:`sampled_topics` (its CDR bytes and source session). Behind zenoh it is called
        from the loop's thread between two inputs (``services.runtime.bus.Bus.pull_samples``), in one process by
        whoever feeds the node; it should only hand the values on (``deque.append``), the next :meth:`handle` or
        :meth:`idle` taking them in. Raises ``SchemaError`` or ``ValueError`` for bytes it cannot read (the bus then
        hands the message to the loop as an envelope, to be counted bad in order). Returns whether the loop should
        take an idle turn now (a frame it waits for can go)."""
        raise NotImplementedError

    def waits_on_samples(self) -> bool:
        """Whether an input waits for messages of :attr:`sampled_topics` now (a frame for the wheels to pass its
        stamp): behind zenoh their channels are then pulled every ``POLL_S``, else only before each input and on
        the idle turns (every wakeup of a thread costs tens of microseconds of CPU on a virtual machine). True by
        default."""
        return True

    def take_samples(self, topic: str, datas: list[bytes], sources: list[int]) -> tuple[bool, list[int]]:
        """:meth:`take_sample` of many messages of one topic (what a pull of its channel gave, in order): whether
        the loop should take a turn now, and the indices of those it could not read. Each in turn by default; a
        node whose messages come at hundreds a frame reads them in one pass."""
        return take_each(self.take_sample)(topic, datas, sources)

    def idle(self) -> Iterable[Envelope]:
        """A turn while no input comes (behind zenoh, every 0.2 s idle); what to publish. Nothing by default."""
        return ()

    def warm_up(self) -> None:
        """Run the stage once on a synthetic frame before serving, its outputs thrown away and its state untouched:
        a process's first calls allocate, page-fault and resolve compiled kernels (the color stage's first frame
        alone took 80 ms), and every frame queued behind a slow first one is late too. Nothing by default."""

    def new_source(self) -> None:
        """A new source session began (:attr:`Envelope.source`): forget the frames seen (their sequences count
        again from 0) and what belongs to the old source (poses, frames waiting). Nothing to forget by default."""

    def admit(self, env: Envelope) -> bool:
        """Whether ``env``'s source session is one this node takes (:class:`~services.runtime.sessions.SessionGate`):
        a refused one is counted ``bad.foreign_session``; a new one (the old one quiet) calls :meth:`new_source`."""
        verdict = self.gate.judge(env.topic, env.source)
        if verdict is Verdict.REFUSE:
            self.stats.count("bad", "foreign_session", f"{env.topic}: {self.gate.why(env.source)}")
            if self.gate.refused in (1, 10, 100, 1000, 10000):  # said, not once per message of a flood
                log.warning(
                    "%s: %d messages of another session refused (%s)",
                    self.name,
                    self.gate.refused,
                    self.stats.last_error,
                )
            return False
        if verdict is Verdict.NEW and self.source:
            log.warning(
                "%s: a new source session (%08x after %08x): frames seen are forgotten",
                self.name,
                env.source,
                self.source,
            )
            self.new_source()
            self.clock.reset()
        if env.source and env.topic != T.DIAGNOSTICS:
            self.source = env.source
        return True

    def diagnostics(self, wall_ns: int | None = None) -> Envelope:
        """This node's health as a ``diagnostic_msgs/DiagnosticArray`` envelope on ``diagnostics``, stamped on its
        data clock, made at wall time ``wall_ns`` (default now)."""
        return diagnostics_envelope(self.name, self.stats, self.clock.now_ns, wall_ns=wall_ns)

    def health(self, wall_ns: int | None = None) -> list[Envelope]:
        """What the serving loop publishes every second: :meth:`diagnostics` (a composition: each hosted stage's,
        :class:`~services.runtime.composed.ComposedNode`)."""
        return [self.diagnostics(wall_ns)]


def diagnostics_envelope(
    name: str, stats: NodeStats, stamp_ns: int, *, wall_ns: int | None = None, extra: Mapping[str, str] | None = None
) -> Envelope:
    """The health of a service as a ``diagnostic_msgs/DiagnosticArray`` envelope on ``diagnostics``.

    Parameters
    ----------
    name : str
        The service (the status's name).
    stats : NodeStats
        Its :meth:`~NodeStats.summary` values (floats with 3 decimals), WARN level when :attr:`~NodeStats.warn`,
        ``last_error`` (else "ok") as the message.
    stamp_ns : int
        Header stamp: the data clock (:class:`~services.runtime.clock.DataClock`; 0 before any data).
    wall_ns : int, optional
        The wall time the health was made at (default now), as :data:`~services.runtime.clock.WALL_TIME_KEY`.
    extra : mapping, optional
        More values after the summary's (e.g. the device of a camera).
    """
    values = [
        codec.make("diagnostic_msgs/msg/KeyValue", key=k, value=f"{v:.3f}" if isinstance(v, float) else str(v))
        for k, v in {**stats.summary(), **(extra or {})}.items()
    ]
    return _health_envelope(name, 1 if stats.warn else 0, stats.last_error or "ok", values, stamp_ns, wall_ns)


def _health_envelope(
    name: str, level: int, message: str, values: list, stamp_ns: int, wall_ns: int | None = None
) -> Envelope:
    """One service's ``DiagnosticStatus`` (``level`` 0 OK / 1 WARN) in a ``DiagnosticArray`` on ``diagnostics``,
    its data clock and the wall time last among its values."""
    values = [
        *values,
        codec.make("diagnostic_msgs/msg/KeyValue", key=DATA_CLOCK_KEY, value=str(stamp_ns)),
        codec.make("diagnostic_msgs/msg/KeyValue", key=WALL_TIME_KEY, value=wall_time_text(wall_ns)),
    ]
    status = codec.make(
        "diagnostic_msgs/msg/DiagnosticStatus",
        level=level,
        name=name,
        message=message,
        hardware_id="terrain-fusion",
        values=values,
    )
    msg = codec.make("diagnostic_msgs/msg/DiagnosticArray", header=codec.header(stamp_ns, ""), status=[status])
    return out(T.DIAGNOSTICS, msg, 0, time.time())


STARTING = "starting"
"""The first word of a service's health message while it is not serving yet (``starting: warming up``)."""


def starting_envelope(name: str, what: str) -> Envelope:
    """The health of a service that is not serving yet (``diagnostics``, level WARN, message ``starting: <what>``):
    a supervisor waiting for it knows it is alive and what it does."""
    return _health_envelope(name, 1, f"{STARTING}: {what}", [], 0)  # no data yet: the clock's 0


def run(
    node: Node,
    inputs: Iterable[Envelope | None],
    publish: Callable[[Envelope], None],
    *,
    max_messages: int | None = None,
) -> NodeStats:
    """Drive ``node`` over ``inputs`` (None: an idle turn, :meth:`Node.idle`); bad input is counted and logged, and
    the loop goes on.

    Returns the node's stats after ``inputs`` ends or ``max_messages`` inputs were handled.
    """
    for env in inputs:
        if env is None:  # an idle turn
            for o in node.idle():
                o.source = o.source or node.source  # a frame ended while idle belongs to the session it came in
                publish(o)
                node.stats.published += 1
            continue
        node.stats.received += 1
        if not node.admit(env):
            continue
        if env.topic != T.DIAGNOSTICS and env.topic not in node.unclocked_topics:
            node.clock.note(env.sequence, envelope_stamp_ns(env.typename, env.data, env.msg))
        t0 = time.perf_counter()
        try:
            outputs = list(node.handle(env))
        except (SchemaError, ValueError) as exc:
            node.stats.count(
                "bad", env.topic.replace("/", "_"), str(exc) if env.topic in str(exc) else f"{env.topic}: {exc}"
            )
            log.warning("%s: bad input on %s (sequence %d): %s", node.name, env.topic, env.sequence, exc)
            outputs = [_refused(node, env)] if node.ends_bad_frames else []
        except Exception as exc:  # no input may stop a stage: bytes that decode yet break a handler
            node.stats.count("bad", "unhandled", f"{env.topic}: {type(exc).__name__}: {exc}")
            log.exception(
                "%s: input on %s (sequence %d) broke the handler; counted bad.unhandled, going on",
                node.name,
                env.topic,
                env.sequence,
            )
            outputs = [_refused(node, env)] if node.ends_bad_frames else []
        if outputs:
            node.stats.processing_ms.append(1000 * (time.perf_counter() - t0))
        for o in outputs:
            o.source = o.source or env.source  # outputs belong to their input's session
            publish(o)
            node.stats.published += 1
            if o.source_time:
                node.stats.latency_ms.append(1000 * (time.time() - o.source_time))
        if max_messages is not None and node.stats.received >= max_messages:
            break
    return node.stats


def wrong_type(env: Envelope) -> str | None:
    """Why ``env`` is not a message its topic carries (its type, as the sender names it, is none of
    :data:`schemas.topics.ACCEPTED_TYPES` of the topic), or None. A stage decodes a topic's bytes as its own type
    only: another type (a CameraInfo on ``terrain/features``) would decode as what it is and break the stage."""
    accepted = T.ACCEPTED_TYPES.get(env.topic)
    if accepted is None or env.typename in accepted:
        return None
    return f"a {env.typename or 'message of no type'} where {' or '.join(accepted)} goes"


def _refused(node: Node, env: Envelope) -> Envelope:
    """The FrameDone (``ok = false``) by which ``node`` ends the frame of a bad input."""
    done = frame_done_msg(
        env.sequence,
        node.clock.frame_ns(env.sequence),
        stage=node.name,
        source_time=env.source_time,
        ok=False,
        message=f"bad_input: {node.stats.last_error}",
    )
    return out(T.DONE, done, env.sequence, env.source_time)


def collect(node: Node, inputs: Iterable[Envelope]) -> list[Envelope]:
    """Run ``node`` over ``inputs`` in this process and return everything it published (tests, chains)."""
    published: list[Envelope] = []
    run(node, inputs, published.append)
    return published


def chain(nodes: Iterable[Node], inputs: Iterable[Envelope]) -> Iterator[Envelope]:
    """Feed ``inputs`` through ``nodes`` in one process, each node seeing every envelope published before it
    (inputs and upstream outputs) on its input topics; yields every envelope in publication order."""
    nodes = list(nodes)

    def feed(env: Envelope) -> Iterator[Envelope]:
        yield env
        for node in nodes:
            if env.topic in node.inputs:
                for o in collect(node, [env]):
                    yield from feed(o)

    for env in inputs:
        yield from feed(env)
