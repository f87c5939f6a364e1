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
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path

from schemas import codec
from schemas import topics as T
from services.errors import ReplayTimeout
from services.io.frame_groups import DEFAULT_TOLERANCE_NS, LEFT, MATCHED, POSES, FrameGrouper, GroupedFrame
from services.io.recording import open_recording, parse_remaps, parse_time, recording_start_ns
from services.runtime.bus import Bus
from services.runtime.config import load_config
from services.runtime.node import Envelope, frame_done_msg, new_source_id, out
from services.runtime.signals import stop_on_signals

log = logging.getLogger(__name__)

#: Input topics taken also at the root of a recording (another robot's bag: ``/stereo/left/image_raw``, ``/odom``).
ROOT_INPUTS = frozenset({*LEFT, *MATCHED, *POSES})


def _relative(topic: str, prefix: str) -> str | None:
    """The bus topic of a recording topic: global ones as they are, those under the namespace without it, pipeline
    inputs at the root as they are; None for the rest."""
    if topic in T.GLOBAL_TOPICS:
        return topic
    if prefix and topic.startswith(prefix):
        return topic[len(prefix):]
    return topic if topic in ROOT_INPUTS or not prefix else None


def recording_frames(path: Path, *, namespace: str = T.DEFAULT_NAMESPACE, remap: Mapping[str, str] | None = None,
                     start_ns: int | None = None, end_ns: int | None = None,
                     tolerance_ns: int = DEFAULT_TOLERANCE_NS) -> Iterator[GroupedFrame]:
    """The frames of a recording (:class:`~services.io.frame_groups.FrameGrouper`), envelopes with bus topics and
    the frame's sequence; topics outside ``namespace`` (other than ``tf``, ``tf_static`` and pipeline inputs at the
    root) are skipped."""
    rec = open_recording(path, start_ns=start_ns, end_ns=end_ns, remap=remap)
    prefix = namespace + "/" if namespace else ""
    grouper = FrameGrouper(tolerance_ns=tolerance_ns)
    for m in rec.messages():
        topic = _relative(m.topic, prefix)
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
        Lockstep frames given up after ``max_resends`` re-sends, with why.
    """

    frames: int = 0
    resent: int = 0
    seconds: float = 0.0
    messages: int = 0
    unanchored: int = 0
    given_up: dict[int, str] = field(default_factory=dict)


class _InFlight:
    """Lockstep bookkeeping: the frames sent and not yet answered by a ``terrain/done`` FrameDone."""

    def __init__(self, inbox: queue.Queue, stop: threading.Event) -> None:
        self.inbox, self.stop = inbox, stop
        self.pending: dict[int, tuple[list[Envelope], float]] = {}  # sequence -> (envelopes, last send, monotonic)
        self.answered = 0

    def sent(self, sequence: int, envs: list[Envelope]) -> None:
        self.pending[sequence] = (envs, time.monotonic())

    def give_up(self, sequence: int, why: str, path: Path, publish: Callable[[Envelope], None]) -> str:
        """Stop waiting for frame ``sequence`` and end it on ``terrain/done`` (``ok = false``, stage ``replay``: the
        results list it too); returns ``why``.

        Raises
        ------
        ReplayTimeout
            When no frame has been answered at all: nothing answers, every frame would wait as long.
        """
        if not self.answered:
            raise ReplayTimeout(f"{path}: {why}")
        log.warning("replay: %s: giving it up", why)
        self.pending.pop(sequence)
        done = frame_done_msg(sequence, 0, stage="replay", source_time=0.0, ok=False, message=f"given_up: {why}")
        publish(out(T.DONE, done, sequence, 0.0))
        return why

    def wait_below(self, limit: int, timeout_s: float) -> int | None:
        """Take FrameDones until fewer than ``limit`` frames are pending. Returns None when there is room (or on
        stop), else the oldest pending sequence once it has waited ``timeout_s`` since it was last sent."""
        while not self.stop.is_set() and len(self.pending) >= limit:
            oldest = min(self.pending)
            left = self.pending[oldest][1] + timeout_s - time.monotonic()
            if left <= 0:
                return oldest
            try:
                env = self.inbox.get(timeout=min(left, 0.2))
            except queue.Empty:
                continue
            if self.pending.pop(env.sequence, None) is None:
                log.debug("replay: FrameDone %d of no pending frame (ignored)", env.sequence)
            else:
                self.answered += 1
        return None


def _check_pacing(rate: float | None, timeout_s: float, window: int) -> None:
    if rate is not None and not rate > 0:
        raise ValueError(f"rate must be positive (or None for as fast as possible), got {rate}")
    if timeout_s <= 0:
        raise ValueError(f"timeout_s must be positive, got {timeout_s}")
    if window < 1:
        raise ValueError(f"window must be >= 1, got {window}")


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

    Returns
    -------
    ReplayStats
    """
    _check_pacing(rate, timeout_s, window)
    stop = stop or threading.Event()
    bus_ns = bus.options.namespace
    ns = bus_ns if namespace is None else namespace
    stats = ReplayStats()
    t_start = time.monotonic()
    done_inbox: queue.Queue = queue.Queue()
    if lockstep:
        bus.subscribe([T.DONE], done_inbox)
    in_flight = _InFlight(done_inbox, stop)
    source = new_source_id()  # one session for the whole replay (loops included: their sequences count on)
    latched: list[Envelope] = []
    resends: dict[int, int] = {}
    offset = 0  # sequence offset of the current pass (loop)

    def send(envs: list[Envelope], sequence: int, extra: list[Envelope]) -> None:
        now = time.time()
        for e in [*extra, *envs]:
            bus.publish(replace(e, sequence=sequence, source_time=now, msg=None, source=source))
            stats.messages += 1

    def wait_below(limit: int) -> None:
        """Lockstep: re-send the oldest frame each ``timeout_s`` without its FrameDone until there is room."""
        while (late := in_flight.wait_below(limit, timeout_s)) is not None:
            resends[late] = tries = resends.get(late, 0) + 1
            if max_resends is not None and tries > max_resends:
                stats.given_up[late] = in_flight.give_up(late, f"no FrameDone on {T.topic(T.DONE, bus_ns)} for frame "
                                                         f"{late} after {max_resends} re-sends of {timeout_s} s", path,
                                                         bus.publish)
                continue
            # the late frame and every frame in flight after it, in order: a restarted stage then sees the frames
            # (their odometry, calibration) in stamp order, as a fresh one expects
            again = sorted(in_flight.pending)
            log.warning("replay: no FrameDone for frame %d within %.1f s: re-sending frames %s", late, timeout_s,
                        ", ".join(map(str, again)))
            for seq in again:
                envs = in_flight.pending[seq][0]
                send(envs, seq, [] if any(e.topic == T.TF_STATIC for e in envs) else latched)
                in_flight.sent(seq, envs)
                stats.resent += 1

    while not stop.is_set():
        frames_this_pass = 0
        wall0 = stamp0 = None
        for frame in recording_frames(path, namespace=ns, remap=remap, start_ns=start_ns, end_ns=end_ns,
                                      tolerance_ns=tolerance_ns):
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
                    wall0, stamp0 = time.monotonic(), stamp
                delay = wall0 + (stamp - stamp0) / 1e9 / rate - time.monotonic()
                if delay > 0 and stop.wait(delay):
                    break
            send(envs, sequence, [])
            if not frame.anchored:  # no left image: no stage answers it (a tail of odometry, a camera-less file)
                stats.unanchored += 1
                continue
            if lockstep:
                in_flight.sent(sequence, envs)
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
        with stop_on_signals(threading.Event()) as stop:
            stats = replay(path, bus, rate=rate, loop=args.loop, lockstep=args.lockstep, window=window,
                           timeout_s=timeout, start_ns=start, end_ns=end, remap=parse_remaps(args.remap),
                           max_frames=args.max_frames, namespace=args.recording_namespace,
                           tolerance_ns=int(config.features.sync_tolerance_ms * 1e6), max_resends=max_resends,
                           stop=stop)
            time.sleep(args.linger)  # let zenoh deliver what is queued before the session closes
    finally:
        bus.close()
    fps = stats.frames / stats.seconds if stats.seconds > 0 else float("nan")
    print(f"terrain replay: {stats.frames} frames, {stats.messages} messages, {stats.resent} re-sent, "
          f"{stats.seconds:.2f} s ({fps:.1f} frames/s)")
    for seq, why in stats.given_up.items():
        print(f"  frame {seq} given up: {why}")
    return 0


