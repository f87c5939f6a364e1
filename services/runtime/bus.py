"""Zenoh transport for the services: sessions from config, envelopes as CDR payload + attachment, the serve loop.

Key = ``<namespace>/<topic>`` (``tf_static`` stays global), payload = the CDR bytes, attachment = the frame's
sequence number, the source's publish wall time and the ROS 2 type name (``<Qd`` + UTF-8), so a subscriber needs
no schema registry and latency is measured from the source. Publishers are RELIABLE with ``CongestionControl.BLOCK``
(measured here: 300/300 frames of 921,600 B in order), so nothing is dropped silently on the wire; live sources drop
stale frames at the stage queues instead, and count it.
"""

from __future__ import annotations

import functools
import json
import logging
import queue
import struct
import threading
import time
from collections import deque
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import zenoh

from schemas import codec
from schemas import topics as T
from services.runtime.live_inbox import LiveInbox
from services.runtime.node import Envelope, Node, TakeSamples, run, starting_envelope
from services.runtime.process import configure_process, freeze_startup_objects
from services.runtime.ros2 import Ros2Mirror
from services.runtime.sessions import SessionGate
from services.runtime.signals import stop_on_signals
from services.runtime.supervisor import signal_ready

log = logging.getLogger(__name__)

_ATTACHMENT = struct.Struct("<QdI")  # sequence, source time, source session
_SOURCE, _SOURCE_AT = struct.Struct("<I"), 16  # the source session alone
SAMPLE_CAPACITY = 4096
"""Messages one key's channel of a sampled topic holds (:meth:`Bus.subscribe_samples`): 2.7 s of a wheel's 100 Hz
IMU replayed at 15 frames/s (1,500 messages a second) while the loop is busy (it pulls every 10 ms otherwise), ~1.6
MB of IMUs at the most."""
POLL_S = 0.01
"""Seconds between two pulls of the sampled topics' channels while no other input comes and the node waits on them
(:meth:`~services.runtime.node.Node.waits_on_samples`: a frame that waits for the wheels goes at most this late after
they pass it); while it waits on nothing, every :data:`IDLE_S`. Each timed wait costs its wakeup: on this two-core
virtual machine ~130 us of CPU for a ``queue.get`` that times out (65 for a bare ``time.sleep``), so a learner
polling every 10 ms spent 13-15 ms CPU a second idle, the other services 1-2."""
DIAGNOSTICS_PERIOD_S = 1.0
IDLE_S = 0.2
"""Seconds without input after which a served node gets an idle turn (frames waiting for what never comes end)."""
CONNECT_RETRY_S = 60.0
DRAIN_S = 10.0
"""Seconds a sink (:attr:`Node.drains_on_stop`) may take at a stop to handle what it has received."""
WARM_BYTES = 1 << 20
"""Payload of each query of :meth:`Bus.warm_transport`: larger than a frame's largest message (the patch features)."""
WARM_ROUNDS = 2
"""Queries of :meth:`Bus.warm_transport`. Through a loopback router a fresh pair of sessions' first two 0.65 MB
messages took 10-23 and 6-20 ms, the third ~1 ms; warmed, 5-7 and 0.7 ms (``scripts/transport_warmup.py``)."""
WARM_TIMEOUT_S = 2.0


@dataclass(frozen=True)
class BusOptions:
    """How a service reaches the others.

    Attributes
    ----------
    namespace : str
        Topic namespace (default ``rover``).
    zenoh_config : Path or None
        Any zenoh JSON5 configuration file; the fields below override it only where given.
    mode : {"client", "peer", "router"} or None
    connect, listen : tuple of str
        Zenoh endpoints, e.g. ``tcp/127.0.0.1:7447``.
    remap : dict of str -> str
        Another robot's keys a subscriber also takes, as our topics: ``{key: relative topic}``, e.g.
        ``{"camera/left/image_raw": "stereo/left/image_raw"}`` (``--remap``; what ``zenoh-bridge-ros2dds`` names
        a ROS 2 topic).
    session : int
        The source session a served stage takes (``--session``; 0: follow the source,
        :class:`~services.runtime.sessions.SessionGate`).
    ros2_domain : int or None
        Also publish every output on rmw_zenoh's keys of this ROS 2 domain, with its liveliness tokens
        (``--ros2``; :mod:`services.runtime.ros2`); None: off.
    """

    namespace: str = T.DEFAULT_NAMESPACE
    zenoh_config: Path | None = None
    mode: str | None = None
    connect: tuple[str, ...] = ()
    listen: tuple[str, ...] = ()
    extra: dict = field(default_factory=dict)
    remap: dict[str, str] = field(default_factory=dict)
    session: int = 0
    ros2_domain: int | None = None


def _unset(conf: zenoh.Config, key: str) -> bool:
    """Whether ``key`` of ``conf`` is still zenoh's default (a file that does not name it)."""
    return conf.get_json(key) == zenoh.Config().get_json(key)


def zenoh_config(options: BusOptions) -> zenoh.Config:
    """A zenoh Config: the file if given, then mode/endpoints. Whatever the file leaves unset stays on loopback:
    multicast scouting off and a peer listening on ``tcp/127.0.0.1:0`` (zenoh's own defaults are multicast on and
    ``tcp/[::]:0``, every interface) unless the file or ``--listen`` says otherwise."""
    conf = zenoh.Config.from_file(str(options.zenoh_config)) if options.zenoh_config else zenoh.Config()
    if _unset(conf, "scouting/multicast/enabled"):
        conf.insert_json5("scouting/multicast/enabled", "false")
    if options.mode:
        conf.insert_json5("mode", json.dumps(options.mode))
    if options.connect:
        conf.insert_json5("connect/endpoints", json.dumps(list(options.connect)))
    if options.listen:
        conf.insert_json5("listen/endpoints", json.dumps(list(options.listen)))
    elif _unset(conf, "listen/endpoints") and json.loads(conf.get_json("mode")) in ("peer", None):
        # zenoh's peer default listens on every interface (tcp/[::]:0): nothing beyond loopback unless configured
        conf.insert_json5("listen/endpoints", json.dumps(["tcp/127.0.0.1:0"]))
    for key, value in options.extra.items():
        conf.insert_json5(key, json.dumps(value))
    return conf


def open_session(options: BusOptions, *, retry_s: float = CONNECT_RETRY_S) -> zenoh.Session:
    """``zenoh.open`` that keeps trying for ``retry_s`` while the router is not up yet (services may start first)."""
    deadline = time.monotonic() + retry_s
    while True:
        try:
            return zenoh.open(zenoh_config(options))
        except zenoh.ZError as exc:
            if time.monotonic() > deadline:
                where = ", ".join(options.connect) or "the configured endpoints"
                raise ConnectionError(f"cannot reach zenoh at {where} within {retry_s:.0f} s: {exc}") from None
            time.sleep(0.5)


@functools.lru_cache(maxsize=4096)
def key_of(topic: str, namespace: str) -> str:
    """The zenoh key of a relative topic (checked once per name: every message of a replay asks)."""
    return T.topic(topic, namespace)


def attachment(env: Envelope) -> bytes:
    """Sequence, source time, source session and type name of an envelope as zenoh attachment bytes."""
    return _ATTACHMENT.pack(env.sequence, env.source_time, env.source) + env.typename.encode()


def envelope_from_sample(sample: zenoh.Sample, namespace: str, remap: dict[str, str] | None = None) -> Envelope:
    """An envelope from a received zenoh sample (the payload is copied once out of zenoh's buffer); a key of
    ``remap`` arrives as its topic."""
    att = sample.attachment.to_bytes() if sample.attachment is not None else b""
    if len(att) < _ATTACHMENT.size:
        raise ValueError(f"{sample.key_expr}: sample without the terrain attachment (sequence, time, source, type)")
    sequence, source_time, source = _ATTACHMENT.unpack_from(att)
    return Envelope(
        topic_of_key(str(sample.key_expr), namespace, remap),
        att[_ATTACHMENT.size :].decode(errors="replace"),  # not UTF-8: a wrong type, counted bad by the node
        sequence,
        source_time,
        sample.payload.to_bytes(),
        source=source,
    )


def topic_of_key(key: str, namespace: str, remap: dict[str, str] | None = None) -> str:
    """The topic a zenoh key arrives as: its ``remap`` one, a global topic as it is, else relative to the
    namespace."""
    if remap and key in remap:
        return remap[key]
    return T.relative(key, namespace) if key not in T.GLOBAL_TOPICS else key


class Arrivals(deque):
    """An unbounded inbox that wakes nobody (:meth:`Bus.subscribe`'s callbacks ``put`` into it, a plain
    ``deque.append``): for a sink off the frame's path that takes what came every few milliseconds (the recorder)
    instead of being woken for each message, as a ``queue.Queue``'s ``get`` is."""

    def put(self, env: Envelope) -> None:
        self.append(env)


@dataclass(frozen=True)
class _Channel:
    """One key's FIFO channel of :meth:`Bus.subscribe_samples`: its topic, the type names (attachment bytes) the
    topic carries (None: any), the subscriber, and the node's ``take`` and ``admit``."""

    topic: str
    types: frozenset[bytes] | None
    sub: zenoh.Subscriber
    take: TakeSamples
    admit: Callable[[Envelope], bool] | None
    capacity: int


def keys_of(topics: Sequence[str], namespace: str, remap: dict[str, str]) -> list[str]:
    """The zenoh keys that carry ``topics``: each one's own, and every ``remap`` source that arrives as it."""
    return [k for t in topics for k in (key_of(t, namespace), *(src for src, dst in remap.items() if dst == t))]


class Bus:
    """One zenoh session with cached publishers; :meth:`subscribe` feeds a bounded queue. With
    ``options.ros2_domain`` every envelope published also goes out on its rmw_zenoh key, the service being the ROS 2
    node ``node_name`` (:class:`~services.runtime.ros2.Ros2Mirror`). A context manager like ``zenoh.open``:
    ``with Bus(options) as bus:`` closes it at the end of the block."""

    def __init__(self, options: BusOptions, *, node_name: str = "terrain") -> None:
        self.options = options
        self.session = open_session(options)
        self.ros2 = (
            Ros2Mirror(self.session, options.ros2_domain, options.namespace, node_name)
            if options.ros2_domain is not None
            else None
        )
        self._publishers: dict[str, zenoh.Publisher] = {}
        self._lock = threading.Lock()  # the health thread publishes too
        self._subscribers: list = []
        self._channels: list[_Channel] = []  # subscribe_samples's, in pull order
        self.dropped = 0
        self.closed = False

    def __enter__(self) -> Bus:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    def publish(self, env: Envelope) -> None:
        """Put an envelope on its key (RELIABLE, BLOCK), and on its rmw_zenoh key when ROS 2 is on."""
        self.publish_encoded(env.topic, env.typename, env.encode(), env.sequence, env.source_time, env.source)

    def publish_encoded(
        self, topic: str, typename: str, payload: bytes, sequence: int, source_time: float, source: int
    ) -> None:
        """:meth:`publish` of an envelope's parts, its payload already encoded (a replay sends each recorded
        message as it is, without an envelope a message)."""
        key = key_of(topic, self.options.namespace)
        with self._lock:
            pub = self._publishers.get(key)
            if pub is None:
                pub = self._declare(key)
        pub.put(payload, attachment=_ATTACHMENT.pack(sequence, source_time, source) + typename.encode())
        if self.ros2 is not None:
            self.ros2.publish(topic, typename, payload)

    def has_subscribers(self, topic: str) -> bool:
        """Whether any subscriber matches ``topic`` now (zenoh's matching status, kept current by the router): a
        stage skips optional outputs nobody listens to (pixel-wise class images, disparity, point clouds). With ROS
        2 on, a subscriber of the topic's rmw_zenoh key counts too (its publisher and token are declared here)."""
        key = key_of(topic, self.options.namespace)
        with self._lock:
            pub = self._publishers.get(key) or self._declare(key)
        ros2 = self.ros2 is not None and self.ros2.matching(topic, T.TOPIC_TYPES.get(topic))
        return bool(pub.matching_status.matching) or ros2

    def _declare(self, key: str) -> zenoh.Publisher:
        pub = self.session.declare_publisher(
            key, congestion_control=zenoh.CongestionControl.BLOCK, reliability=zenoh.Reliability.RELIABLE
        )
        self._publishers[key] = pub
        return pub

    def subscribe(
        self,
        topics: Sequence[str],
        inbox: queue.Queue | LiveInbox | Arrivals,
        *,
        drop_oldest: bool = False,
        admit: Callable[[Envelope], bool] | None = None,
    ) -> None:
        """Deliver envelopes of ``topics`` into ``inbox``; when it is full, block (lockstep) or drop the oldest
        (``drop_oldest``), counting drops. ``admit`` (a served stage's session check) sees each
        envelope first: one it refuses never takes a place in the queue, however many come. A
        :class:`~services.runtime.live_inbox.LiveInbox` drops whole frames and keeps state (``drop_oldest`` aside)."""
        ns, remap = self.options.namespace, self.options.remap
        live = inbox if isinstance(inbox, LiveInbox) else None

        def deliver(sample: zenoh.Sample) -> None:
            try:
                env = envelope_from_sample(sample, ns, remap)
            except ValueError as exc:
                log.warning("%s", exc)
                return
            if admit is not None and not admit(env):
                return
            if live is not None:
                self.dropped += live.offer(env)
                return
            if not drop_oldest:
                inbox.put(env)
                return
            while True:
                try:
                    inbox.put_nowait(env)
                    return
                except queue.Full:
                    try:
                        inbox.get_nowait()
                        self.dropped += 1
                    except queue.Empty:
                        pass

        for key in keys_of(topics, ns, remap):
            self._subscribers.append(self.session.declare_subscriber(key, deliver))

    def subscribe_samples(
        self,
        topics: Sequence[str],
        take: TakeSamples,
        *,
        admit: Callable[[Envelope], bool] | None = None,
        capacity: int = SAMPLE_CAPACITY,
    ) -> None:
        """Keep each message of ``topics`` in a zenoh FIFO channel (one per key, ``capacity`` messages) until
        :meth:`pull_samples` hands them to ``take(topic, payloads, sources)`` (a node's
        :meth:`~services.runtime.node.Node.take_samples`; :func:`~services.runtime.node.take_each` of a taker of
        one) in the caller's thread, a channel's pull at a time: zenoh's thread runs no Python for them (a callable
        subscriber takes the GIL per message: ~9 us a message against ~2 to drain a channel,
        ``scripts/wheel_intake.py``), and a taker reads a pull's messages in one pass. Nothing is lost: a full
        channel blocks zenoh's receiving thread until it is pulled (the router then holds what comes, and the
        publishers block: RELIABLE, BLOCK). Channels are pulled in the order of ``topics``, each in arrival
        order."""
        ns, remap = self.options.namespace, self.options.remap
        for topic in topics:
            accepted = T.ACCEPTED_TYPES.get(topic)
            types = None if accepted is None else frozenset(a.encode() for a in accepted)
            for key in keys_of((topic,), ns, remap):
                sub = self.session.declare_subscriber(key, zenoh.handlers.FifoChannel(capacity))
                self._subscribers.append(sub)
                self._channels.append(_Channel(topic, types, sub, take, admit, capacity))

    def pull_samples(self) -> tuple[list[Envelope], bool]:
        """Hand what the channels of :meth:`subscribe_samples` hold to their ``take`` (at most a channel's capacity
        each, so a pull ends however fast they fill). Returns the messages that could not be read, as envelopes in
        the order they came (to be counted bad in order by the node's loop: bytes ``take`` could not read, a type
        the topic does not carry), and whether a ``take`` asked for a turn (True: a frame it waits for can go).
        ``admit`` (a pinned stage's check, whose verdict depends on the source session alone) sees the first message
        of a pull from each session and every one it refuses (counted there, let go)."""
        bad: list[Envelope] = []
        wake = False
        ns, remap = self.options.namespace, self.options.remap
        for ch in self._channels:
            recv, topic, types, admit = ch.sub.try_recv, ch.topic, ch.types, ch.admit
            admitted = None  # the source admit let through last: a pinned gate's verdict depends on the source only
            datas: list[bytes] = []
            sources: list[int] = []
            taken: list[tuple[int, zenoh.Sample]] = []  # (arrival index, sample) of each payload handed on
            refused: list[tuple[int, zenoh.Sample]] = []  # of the wrong type
            for i in range(ch.capacity):
                sample = recv()
                if sample is None:
                    break
                att = sample.attachment
                att = att.to_bytes() if att is not None else b""
                if len(att) < _ATTACHMENT.size:
                    log.warning("%s: sample without the terrain attachment (sequence, time, source, type)", topic)
                    continue
                source = _SOURCE.unpack_from(att, _SOURCE_AT)[0]
                if admit is not None and source != admitted:
                    if not admit(Envelope(topic, "", 0, 0.0, None, source=source)):
                        continue
                    admitted = source
                if types is not None and att[_ATTACHMENT.size :] not in types:
                    refused.append((i, sample))
                    continue
                datas.append(sample.payload.to_bytes())
                sources.append(source)
                taken.append((i, sample))
            unread: list[int] = []
            if datas:
                woke, unread = ch.take(topic, datas, sources)
                wake = woke or wake
            if refused or unread:  # counted bad in the order they came
                failed = sorted([*refused, *(taken[k] for k in unread)], key=lambda pair: pair[0])
                bad += [envelope_from_sample(sample, ns, remap) for _, sample in failed]
        return bad, wake

    def unsubscribe(self) -> None:
        """Undeclare every subscriber: nothing more arrives (what is queued stays)."""
        for s in self._subscribers:
            s.undeclare()
        self._subscribers.clear()
        self._channels.clear()

    def warm_transport(self, *, rounds: int = WARM_ROUNDS, nbytes: int = WARM_BYTES) -> float:
        """Send ``rounds`` queries of ``nbytes`` to the router on a key of this session's own that nothing answers
        (``<namespace>/terrain/warmup/<zid>``, remote destinations only): the first large messages of a session
        grow its buffers and the link's, and would otherwise make the first frames of a run 10-40 ms a message
        late at every stage. Nothing is delivered to anyone; a query is what the locked-down router's ACL lets
        every session send. Returns the seconds it took (at most ``rounds`` x :data:`WARM_TIMEOUT_S`)."""
        started = time.perf_counter()
        key = key_of(f"terrain/warmup/{self.session.info.zid()}", self.options.namespace)
        blob = bytes(nbytes)
        for _ in range(rounds):
            for _reply in self.session.get(
                key, payload=blob, timeout=WARM_TIMEOUT_S, allowed_destination=zenoh.Locality.REMOTE
            ):
                pass  # none: no queryable has the key
        return time.perf_counter() - started

    def close(self) -> None:
        """Undeclare and close the session (once: closing a closed bus does nothing)."""
        if self.closed:
            return
        self.closed = True
        self.unsubscribe()
        if self.ros2 is not None:
            self.ros2.close()
        self.session.close()


def _drain_queued(node: Node, bus: Bus, inbox: queue.Queue, *, limit_s: float = DRAIN_S) -> None:
    """At a stop, a sink handles what has arrived: subscribers undeclared, the queue run through to its end (for
    ``limit_s`` at most; what is left then is counted ``dropped.at_stop``)."""
    bad, _ = bus.pull_samples()  # what the sampled topics' channels hold, before they go
    bus.unsubscribe()
    started, queued = time.monotonic(), inbox.qsize()

    def queued_envelopes() -> Iterator[Envelope]:
        yield from bad
        while time.monotonic() - started < limit_s:
            try:
                yield inbox.get_nowait()
            except queue.Empty:
                return

    run(node, queued_envelopes(), bus.publish)
    left = inbox.qsize()
    for _ in range(left):
        node.stats.count("dropped", "at_stop")
    log.info(
        "%s: handled %d queued messages at stop in %.2f s%s",
        node.name,
        queued - left,
        time.monotonic() - started,
        f"; {left} left unhandled" if left else "",
    )


def _prefilter(node: Node) -> Callable[[Envelope], bool] | None:
    """The check a pinned stage makes before queueing (zenoh's thread): another session's message is counted and
    let go at once, so a flood of them takes no place in the stage's queue (None for an open gate: the stage
    judges in order, :meth:`Node.admit`)."""
    if not node.gate.pinned:
        return None

    def admit(env: Envelope) -> bool:
        if node.gate.admits(env.topic, env.source):
            return True
        node.admit(env)  # counts and says it
        return False

    return admit


def _drain(
    inbox: queue.Queue,
    stop: threading.Event,
    idle_timeout: float | None,
    pull: Callable[[], tuple[list[Envelope], bool]] | None = None,
    waits_on_samples: Callable[[], bool] = lambda: True,
) -> Iterator[Envelope | None]:
    """What arrives, and None after each 0.2 s without input (the node's :meth:`~Node.idle` turn). With sampled
    topics (``pull``: :meth:`Bus.pull_samples`), their channels are pulled before each input is handed on, and
    while none comes every :data:`POLL_S` when ``waits_on_samples()`` (else every :data:`IDLE_S`); what they could
    not read is handed on (to be counted bad), and a pull that asks for a turn yields None at once."""
    last = last_turn = time.monotonic()
    while not stop.is_set():
        wait = POLL_S if pull is not None and waits_on_samples() else IDLE_S
        try:
            env = inbox.get(timeout=wait)
        except queue.Empty:
            env = None
        if pull is not None:
            bad, wake = pull()
            yield from bad
            if wake:
                last_turn = time.monotonic()
                yield None
        now = time.monotonic()
        if env is not None:
            last = last_turn = now
            yield env
        elif now - last_turn >= IDLE_S:
            if idle_timeout is not None and now - last > idle_timeout:
                return
            last_turn = now
            yield None


def serve(
    node: Node,
    options: BusOptions,
    *,
    max_messages: int | None = None,
    queue_size: int = 64,
    drop_oldest: bool = False,
    idle_timeout: float | None = None,
    stop: threading.Event | None = None,
) -> int:
    """Run ``node`` behind zenoh until stopped (SIGINT/SIGTERM), ``max_messages`` inputs, or ``idle_timeout`` s
    without input; publishes diagnostics every second. Returns 0.

    The start (session, codecs, the node's warm-up) runs under the process's own signal handling: ``terrain``
    takes SIGTERM as Ctrl-C (:func:`services.cli.main`), so a warm-up that compiles kernels for a minute on a
    cold cache ends at the signal instead of running on to its end. Only serving turns the signals into a stop
    request, which lets the message in hand finish."""
    stop = stop or threading.Event()
    configure_process()  # the node's modules are loaded: limit their thread pools, keep the heap warm
    with Bus(options, node_name=node.name) as bus:
        inbox = _start(node, bus, options, queue_size=queue_size, drop_oldest=drop_oldest)
        with stop_on_signals(stop):
            if not stop.is_set():  # stopped (by its owner, in a thread) while it warmed up: nothing to serve
                _serve(node, bus, inbox, stop, max_messages=max_messages, idle_timeout=idle_timeout)
    return 0


def _start(node: Node, bus: Bus, options: BusOptions, *, queue_size: int, drop_oldest: bool) -> queue.Queue:
    """Declare the node's publishers, build its codecs, warm it up, then subscribe its inputs and say ready;
    returns the queue its inputs arrive on."""
    node.listened = bus.has_subscribers
    # before the first frame: publishers declared (and the optional ones' matching status known), message codecs
    # built; lazily, they cost the first frame tens of milliseconds per stage
    for topic in (*node.outputs, *node.optional_outputs):
        bus.has_subscribers(topic)
    topics = {*node.inputs, *node.outputs, *node.optional_outputs}
    codec.warm_up(sorted({T.TOPIC_TYPES[t] for t in topics if t in T.TOPIC_TYPES}))
    bus.publish(starting_envelope(node.name, "warming up on a synthetic frame"))
    log.info("%s: transport warmed in %.0f ms", node.name, 1000 * bus.warm_transport())
    started = time.perf_counter()
    node.warm_up()
    log.info("%s: warmed up on a synthetic frame in %.0f ms", node.name, 1000 * (time.perf_counter() - started))
    # live: at most queue_size frames wait, whole frames go and state stays; else queue_size messages, then zenoh waits
    inbox = LiveInbox(queue_size, T.STATE_TOPICS) if drop_oldest else queue.Queue(maxsize=queue_size)
    node.gate = SessionGate(options.session)
    queued = tuple(t for t in node.inputs if t not in node.sampled_topics)
    bus.subscribe(queued, inbox, drop_oldest=drop_oldest, admit=_prefilter(node))
    # pulled in the order of the node's inputs (the learner's IMUs before the states: a state that came before the
    # last IMU taken is taken in the same pull)
    bus.subscribe_samples(
        tuple(t for t in node.inputs if t in node.sampled_topics), node.take_samples, admit=_prefilter(node)
    )
    freeze_startup_objects()
    signal_ready()
    return inbox


def _serve(
    node: Node,
    bus: Bus,
    inbox: queue.Queue,
    stop: threading.Event,
    *,
    max_messages: int | None,
    idle_timeout: float | None,
) -> None:
    """:func:`serve` once started, within its signal handlers: the node's loop with its health every second."""
    done = threading.Event()

    def heartbeat() -> None:
        """Health every second, busy or idle: a supervisor sees a service is up (and alive) from its first one."""
        while True:
            node.stats.queue_dropped = bus.dropped
            for health in node.health(time.time_ns()):
                bus.publish(health)
            if done.wait(DIAGNOSTICS_PERIOD_S):
                return

    log.info("%s: serving %s on namespace %r", node.name, ", ".join(node.inputs), bus.options.namespace)
    beat = threading.Thread(target=heartbeat, name=f"{node.name}-health", daemon=True)
    beat.start()
    try:
        pull = bus.pull_samples if node.sampled_topics else None
        inputs = _drain(inbox, stop, idle_timeout, pull, node.waits_on_samples)
        run(node, inputs, bus.publish, max_messages=max_messages)
        if node.drains_on_stop:
            _drain_queued(node, bus, inbox)
    finally:
        done.set()
        beat.join()
        node.stats.queue_dropped = bus.dropped
        for health in node.health(time.time_ns()):
            bus.publish(health)
