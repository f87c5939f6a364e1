"""``replay`` service: a recording → zenoh, frame by frame, at real rate, ×N, as fast as possible, or in lockstep.

Messages are grouped into frames by header stamp, whatever their log times (:mod:`services.io.frame_groups`: a left
image with the right image, camera_infos and labels within the tolerance, and the poses up to the first at or after
its stamp); within a frame, calibration and poses go first, then images and labels, so a consumer has what it needs
when the image arrives. Frame ``sequence`` numbers count frames in stamp order and travel with every message of the
frame. Another robot's bag streams through as it is: ROS names with a leading ``/`` and inputs at the root
(``/stereo/left/image_raw``, ``/odom``) are taken, ``--remap`` renames the rest.
"""

from __future__ import annotations

import argparse
import logging
import queue
import threading
import time
from collections import deque
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path

from schemas import codec
from schemas import topics as T
from services.errors import ReplayTimeout
from services.io.frame_groups import DEFAULT_TOLERANCE_NS, LEFT, MATCHED, POSES, FrameGrouper, GroupedFrame
from services.io.recording_reader import open_recording
from services.io.recording_times import parse_time, recording_start_ns
from services.nodes.lockstep import Lockstep, LockstepCounts
from services.runtime.bus import Bus
from services.runtime.config import load_config
from services.runtime.node import Envelope, frame_done_msg, new_source_id, out
from services.runtime.signals import stop_on_signals
from services.runtime.topic_names import parse_remaps, relative_topic

log = logging.getLogger(__name__)

#: Input topics taken also at the root of a recording (another robot's bag: ``/stereo/left/image_raw``, ``/odom``).
ROOT_INPUTS = frozenset({*LEFT, *MATCHED, *POSES})


def recording_frames(
    path: Path,
    *,
    namespace: str = T.DEFAULT_NAMESPACE,
    remap: Mapping[str, str] | None = None,
    start_ns: int | None = None,
    end_ns: int | None = None,
    tolerance_ns: int = DEFAULT_TOLERANCE_NS,
) -> Iterator[GroupedFrame]:
    """The frames of a recording (:class:`~services.io.frame_groups.FrameGrouper`), envelopes with bus topics and
    the frame's sequence; topics outside ``namespace`` (other than ``tf``, ``tf_static`` and pipeline inputs at the
    root) are skipped."""
    rec = open_recording(path, start_ns=start_ns, end_ns=end_ns, remap=remap)
    grouper = FrameGrouper(tolerance_ns=tolerance_ns)
    for m in rec.messages():
        topic = relative_topic(m.topic, namespace, root=ROOT_INPUTS)
        if topic is None:
            continue
        env = Envelope(topic, m.typename, 0, 0.0, m.data)
        yield from grouper.add(env, codec.header_stamp_ns(m.data, m.typename), m.log_time_ns)
    yield from grouper.flush()


def recording_envelopes(path: Path, **kwargs: object) -> Iterator[list[Envelope]]:
    """The envelopes of each frame of :func:`recording_frames` (same arguments), in order."""
    for frame in recording_frames(path, **kwargs):
        yield frame.envelopes


def stamp_envelopes(envelopes: list[Envelope], source_time: float | None = None) -> list[Envelope]:
    """Set the source publish time (now by default) on a frame's envelopes; returns them."""
    t = time.time() if source_time is None else source_time
    for e in envelopes:
        e.source_time = t
    return envelopes


# ------------------------------------------------------------------------------------------------ publishing


@dataclass
class ReplayStats:
    """What a replay did.

    Attributes
    ----------
    frames : int
        Frames published (each counted once, whatever the re-sends; over every loop).
    resent : int
        Lockstep re-sends (frames published again: the one ``timeout_s`` late and those in flight after it).
    seconds : float
        Wall time of the replay.
    messages : int
        Messages published, re-sends included.
    unanchored : int
        Groups of messages sent with no left image (no frame; not waited for).
    given_up : dict of int -> str
        Lockstep frames given up after ``max_resends`` re-sends (or a stage silent too long), with why.
    lockstep : LockstepCounts
        Lockstep: the frames the map's ``FrameDone`` said mapped, those refused (by whom, why), and the
        ``FrameDone``s of other sessions ignored.
    session : int
        The replay's source session.
    """

    frames: int = 0
    resent: int = 0
    seconds: float = 0.0
    messages: int = 0
    unanchored: int = 0
    given_up: dict[int, str] = field(default_factory=dict)
    lockstep: LockstepCounts = field(default_factory=LockstepCounts)
    session: int = 0


def _left_stamp_ns(envs: list[Envelope]) -> int:
    """The stamp of a frame's left image (the frame's stamp: :mod:`services.io.frame_groups`), 0 without one."""
    for e in envs:
        if e.topic in LEFT and e.data is not None:
            return codec.header_stamp_ns(e.data, e.typename) or 0
    return 0


class _Sender:
    """A replay's publishing: a frame's envelopes in its session, and in lockstep the re-sends and give-ups
    :class:`~services.nodes.lockstep.Lockstep` calls for."""

    def __init__(
        self,
        bus: Bus,
        path: Path,
        steps: Lockstep,
        stats: ReplayStats,
        *,
        timeout_s: float,
        window: int,
        max_resends: int | None,
    ) -> None:
        self.bus, self.path, self.steps, self.stats = bus, path, steps, stats
        self.timeout_s, self.window, self.max_resends = timeout_s, window, max_resends
        self.latched: list[Envelope] = []  # tf_static of the first pass, sent again with a re-sent frame
        self.resends: dict[int, int] = {}

    def send(self, envs: list[Envelope], sequence: int, extra: list[Envelope]) -> None:
        """Publish a frame's envelopes (after ``extra``) with its sequence, the wall time and the session."""
        now, session, publish = time.time(), self.stats.session, self.bus.publish_encoded
        for e in [*extra, *envs]:
            publish(e.topic, e.typename, e.encode(), sequence, now, session)
        self.stats.messages += len(extra) + len(envs)

    def give_up(self, sequence: int, why: str) -> None:
        """End frame ``sequence`` on ``terrain/done`` (``ok = false``, stage ``replay``: the results list it).

        Raises
        ------
        ReplayTimeout
            When no frame has been answered at all: nothing answers, every frame would wait as long.
        """
        if not self.steps.answered:
            raise ReplayTimeout(f"{self.path}: {why}")
        log.warning("replay: %s: giving it up", why)
        pending = self.steps.pending.get(sequence)
        stamp_ns = _left_stamp_ns(pending.envelopes) if pending is not None else 0
        self.steps.drop(sequence)
        self.stats.given_up[sequence] = why
        done = frame_done_msg(sequence, stamp_ns, stage="replay", source_time=0.0, ok=False, message=f"given_up: {why}")
        self.bus.publish(replace(out(T.DONE, done, sequence, 0.0), source=self.stats.session))

    def wait_below(self, limit: int) -> None:
        """Lockstep: until fewer than ``limit`` frames are in flight, re-send them when the oldest is late (or the
        stages it waited for are back), and give frames up as :mod:`services.nodes.lockstep` says."""
        steps = self.steps
        while (late := steps.wait_below(limit, self.timeout_s, self.window)) is not None:
            oldest, why = late
            if why == "silent":
                if self.max_resends is not None:
                    for seq in sorted(steps.pending):
                        self.give_up(seq, f"frame {seq}: a stage stopped answering: {steps.silent_stages()}")
                continue
            if why == "late" and self._over_budget(oldest):
                continue
            # the late frame and every frame in flight after it, in order: a restarted stage then sees the frames
            # (their odometry, calibration) in stamp order, as a fresh one expects
            again = sorted(steps.pending)
            log.warning(
                "replay: %s frame %d: re-sending frames %s",
                "no FrameDone for" if why == "late" else "stages back for",
                oldest,
                ", ".join(map(str, again)),
            )
            for seq in again:
                envs = steps.pending[seq].envelopes
                self.send(envs, seq, [] if any(e.topic == T.TF_STATIC for e in envs) else self.latched)
                steps.sent(seq, envs)
                self.stats.resent += 1

    def _over_budget(self, sequence: int) -> bool:
        """Count a re-send of a late frame (every stage answering, yet no FrameDone); give it up and return True
        once it is over ``max_resends``."""
        self.resends[sequence] = tries = self.resends.get(sequence, 0) + 1
        if self.max_resends is None or tries <= self.max_resends:
            return False
        acks = self.steps.acks
        self.give_up(
            sequence,
            f"no FrameDone on {T.topic(T.DONE, self.bus.options.namespace)} for frame {sequence} "
            f"after {self.max_resends} re-sends of "
            f"{self.steps.health.resend_after(self.timeout_s, self.window):.1f} s"
            + (f" (and {', '.join(sorted(acks))} showing it)" if acks else ""),
        )
        return True


def _check_pacing(rate: float | None, timeout_s: float, window: int) -> None:
    if rate is not None and not rate > 0:
        raise ValueError(f"rate must be positive (or None for as fast as possible), got {rate}")
    if timeout_s <= 0:
        raise ValueError(f"timeout_s must be positive, got {timeout_s}")
    if window < 1:
        raise ValueError(f"window must be >= 1, got {window}")


LOOP_CACHE_BYTES = 256 * 2**20
"""A looping replay keeps the first pass's frames (their payloads as read) and sends the later passes from memory
when they fit in this many bytes (the bundled traverse: 44 MB of payloads, 64 frames); a larger recording is read
again each pass."""
READ_AHEAD_BYTES = 64 * 2**20
"""Payload bytes of frames read before the first one is sent, as ``ros2 bag play`` fills its read-ahead queue before
it plays. Reading and grouping an MCAP costs the source ~8 ms CPU a frame of the bundled traverse (its ~440 wheel
messages): read while the first frames are sent, it raised their latency (a paced replay's first pass). The bundled
traverse is read whole before its first frame."""


def _payload_bytes(frame: GroupedFrame) -> int:
    """The bytes of a frame's messages as read."""
    return sum(len(e.data or b"") for e in frame.envelopes)


def _read_ahead(
    frames: Iterator[GroupedFrame], limit_bytes: int, limit_frames: int | None = None
) -> Iterator[GroupedFrame]:
    """``frames``, of which the first are read until ``limit_bytes`` of payload, ``limit_frames`` frames or the end
    before any is given; the rest as they are read."""
    ahead: deque[GroupedFrame] = deque()
    size = 0
    for frame in frames:
        ahead.append(frame)
        size += _payload_bytes(frame)
        if size >= limit_bytes or (limit_frames is not None and len(ahead) >= limit_frames):
            break
    log.debug("replay: read %d frames (%.1f MB) ahead", len(ahead), size / 2**20)
    while ahead:
        yield ahead.popleft()  # given away: a frame the loop cache does not keep is freed as it is sent
    yield from frames


class _LoopPasses:
    """The frames of each pass of a replay: read from the recording, or, once a whole pass fitted in
    :data:`LOOP_CACHE_BYTES`, again from memory (reading and grouping the MCAP cost the source more CPU a frame
    than sending it)."""

    def __init__(
        self,
        read: Callable[[], Iterator[GroupedFrame]],
        *,
        keep: bool,
        ahead_bytes: int = 0,
        ahead_frames: int | None = None,
    ) -> None:
        self.read, self.keep = read, keep
        self.ahead_bytes, self.ahead_frames = ahead_bytes, ahead_frames
        self.kept: list[GroupedFrame] | None = None

    def frames(self) -> Iterator[GroupedFrame]:
        """One pass's frames, in order; the first pass's read ``ahead_bytes`` ahead before its first."""
        if self.kept is not None:
            yield from self.kept
            return
        kept: list[GroupedFrame] | None = [] if self.keep else None
        size = 0
        ahead = self.ahead_bytes > 0
        read = _read_ahead(self.read(), self.ahead_bytes, self.ahead_frames) if ahead else self.read()
        self.ahead_bytes = 0  # a later pass (too large to keep) is read as it goes: its clock is already running
        for frame in read:
            if kept is not None:
                size += _payload_bytes(frame)
                kept.append(frame)
                if size > LOOP_CACHE_BYTES:
                    kept = None
            yield frame
        self.kept = kept  # a whole pass: the next ones come from memory


def replay(
    path: Path,
    bus: Bus,
    *,
    rate: float | None = 1.0,
    loop: bool = False,
    lockstep: bool = False,
    window: int = 1,
    timeout_s: float = 10.0,
    start_ns: int | None = None,
    end_ns: int | None = None,
    remap: Mapping[str, str] | None = None,
    max_frames: int | None = None,
    namespace: str | None = None,
    max_resends: int | None = None,
    tolerance_ns: int = DEFAULT_TOLERANCE_NS,
    stop: threading.Event | None = None,
    session: int | None = None,
    acks: tuple[str, ...] = (),
    expected: tuple[str, ...] = (),
    read_ahead_bytes: int | None = None,
) -> ReplayStats:
    """Publish a recording frame by frame on ``bus``, each message stamped with the wall time it is sent.

    Parameters
    ----------
    path : Path
        The recording (MCAP, ROS 1 bag, rosbag2 folder).
    bus : services.runtime.bus.Bus
        Where to publish (under ``bus.options.namespace``).
    rate : float or None
        1.0 = real rate (frames spaced by their stamp differences), N = N times faster, None = as fast as possible.
    loop : bool
        Start again at the end (until ``stop``/``max_frames``); sequences keep counting up across passes so that
        stages do not take the repeated frames for duplicates.
    lockstep : bool
        Publish frame N+1 only after a ``terrain/done`` FrameDone with sequence N arrived; re-send frame N (same
        sequence, with the latched ``tf_static``), and the frames in flight after it in order, each ``timeout_s``
        without one.
    window : int
        Lockstep with up to ``window`` frames in flight: frame N+window waits for frame N's FrameDone (credit-based
        flow control: the stages work on successive frames at once, and none of their bounded queues overflows).
        1 = strict lockstep.
    timeout_s : float
        Lockstep re-send timeout, s.
    start_ns, end_ns : int, optional
        Time range of the recording (absolute ns).
    remap : mapping, optional
        Topic remappings (name in the file → topic).
    max_frames : int, optional
        Stop after this many frames.
    namespace : str, optional
        The recording's namespace (default: the bus's).
    max_resends : int, optional
        Give a frame up after this many re-sends (listed in ``given_up``; default: keep trying); raise
        :class:`ReplayTimeout` instead when no frame has been answered at all (nothing answers).
    tolerance_ns : int
        Stamp tolerance of a frame's right image, camera_infos and labels (``[features] sync_tolerance_ms``).
    stop : threading.Event, optional
        Set to stop between frames.
    session : int, optional
        The source session of every message (the stages of a run pinned to it take nothing else); a new random
        one by default.
    acks : tuple of str
        Lockstep: stages that must also show each frame (``("view",)``: its ``terrain/shown``) before the next
        one goes, so a viewer's recording misses nothing (:mod:`services.nodes.lockstep`).
    expected : tuple of str
        Lockstep: the stages that run, silent until they report.
    read_ahead_bytes : int, optional
        Payload bytes of frames read before the first is sent (default :data:`READ_AHEAD_BYTES`; 0: none).

    Returns
    -------
    ReplayStats
    """
    _check_pacing(rate, timeout_s, window)
    stop = stop or threading.Event()
    ns = bus.options.namespace if namespace is None else namespace
    source = session or new_source_id()  # one session for the whole replay (loops included: their sequences count on)
    stats = ReplayStats(session=source)
    t_start = time.monotonic()
    inbox: queue.Queue = queue.Queue()
    if lockstep:
        bus.subscribe([T.DONE, T.SHOWN, T.DIAGNOSTICS], inbox)
    steps = Lockstep(inbox, stop, session=source, acks=acks, expected=expected)
    stats.lockstep = steps.counts
    sender = _Sender(bus, path, steps, stats, timeout_s=timeout_s, window=window, max_resends=max_resends)
    latched, send, wait_below = sender.latched, sender.send, sender.wait_below
    offset = 0  # sequence offset of the current pass (loop)
    passes = _LoopPasses(
        lambda: recording_frames(
            path, namespace=ns, remap=remap, start_ns=start_ns, end_ns=end_ns, tolerance_ns=tolerance_ns
        ),
        keep=loop,
        ahead_bytes=READ_AHEAD_BYTES if read_ahead_bytes is None else read_ahead_bytes,
        ahead_frames=max_frames,
    )

    seam = _Seam()  # paced and looped: the next pass's first frame one frame period after the last, as a camera's
    while not stop.is_set():
        frames_this_pass = 0
        wall0 = stamp0 = None
        for frame in passes.frames():
            if stop.is_set() or (max_frames is not None and stats.frames >= max_frames):
                break
            envs, stamp = frame.envelopes, frame.stamp_ns
            if offset == 0:
                latched += [e for e in envs if e.topic == T.TF_STATIC]
            sequence = offset + frame.sequence
            if lockstep and frame.anchored:
                wait_below(window)
            if rate is not None:
                if wall0 is None:
                    wall0, stamp0 = seam.next_due() or time.monotonic(), stamp
                due = wall0 + (stamp - stamp0) / 1e9 / rate
                seam.sent(due)
                delay = due - time.monotonic()
                if delay > 0 and stop.wait(delay):
                    break
            send(envs, sequence, [])
            if not frame.anchored:  # no left image: no stage answers it (a tail of odometry, a camera-less file)
                stats.unanchored += 1
                continue
            if lockstep:
                steps.sent(sequence, envs)
            stats.frames += 1
            frames_this_pass += 1
        offset += frames_this_pass
        if not loop or frames_this_pass == 0 or (max_frames is not None and stats.frames >= max_frames):
            break
        log.info("replay: %s: pass done (%d frames), looping", path, frames_this_pass)
    if lockstep:
        wait_below(1)  # the last frames' FrameDones
    stats.seconds = time.monotonic() - t_start
    return stats


class _Seam:
    """The wall times paced frames were due at, so that a looped pass starts one frame period (the last one's) after
    the pass before ended, not at once: a frame then never comes right behind the one before, as no camera sends
    them."""

    def __init__(self) -> None:
        self.last: float | None = None
        self.step = 0.0

    def sent(self, due: float) -> None:
        if self.last is not None and due > self.last:
            self.step = due - self.last
        self.last = due

    def next_due(self) -> float | None:
        """When the next pass's first frame is due (None before any frame: now)."""
        return None if self.last is None else self.last + self.step


# ------------------------------------------------------------------------------------------------ command line


def main(args: argparse.Namespace) -> int:
    from services.runtime.bus_flags import bus_options

    path = Path(args.file)
    if not path.exists():
        raise FileNotFoundError(f"{path}: no such recording")
    open_recording(path)  # not a recording: said now, before waiting for a router
    start = end = None
    if args.start is not None or args.end is not None:
        origin = recording_start_ns(path)
        start = parse_time(args.start, start_ns=origin) if args.start is not None else None
        end = parse_time(args.end, start_ns=origin) if args.end is not None else None
    config = load_config(args.config)
    section = config.replay
    timeout = section.lockstep_timeout_s if args.timeout is None else args.timeout
    window = section.window if args.window is None else args.window
    max_resends = section.max_resends if args.max_resends is None else args.max_resends
    rate = None if args.fast else args.rate
    bus = Bus(bus_options(args))
    try:
        bus.warm_transport()  # the first frames leave on grown buffers
        with stop_on_signals(threading.Event()) as stop:
            stats = replay(
                path,
                bus,
                rate=rate,
                loop=args.loop,
                lockstep=args.lockstep,
                window=window,
                timeout_s=timeout,
                start_ns=start,
                end_ns=end,
                remap=parse_remaps(args.remap),
                max_frames=args.max_frames,
                namespace=args.recording_namespace,
                tolerance_ns=int(config.features.sync_tolerance_ms * 1e6),
                max_resends=max_resends,
                stop=stop,
                session=bus.options.session or None,
                read_ahead_bytes=None if args.read_ahead is None else round(args.read_ahead * 2**20),
            )
            time.sleep(args.linger)  # let zenoh deliver what is queued before the session closes
    finally:
        bus.close()
    fps = stats.frames / stats.seconds if stats.seconds > 0 else float("nan")
    print(
        f"terrain replay: {stats.frames} frames, {stats.messages} messages, {stats.resent} re-sent, "
        f"{stats.seconds:.2f} s ({fps:.1f} frames/s)"
    )
    for seq, why in stats.given_up.items():
        print(f"  frame {seq} given up: {why}")
    return 0
