"""Lockstep replay's bookkeeping: the frames in flight, what ends one, and when a late one is re-sent or given up.

A frame ends when the map has integrated it (its ``FrameDone``) or a stage refused it (a ``FrameDone`` with
``ok = false``), and, when the run shows every frame (``acks``: the view), once that stage has shown it too (its
``FrameDone`` on ``terrain/shown``). Only the run's own session's ``FrameDone``s count: any client can publish on
``terrain/done``, and a spoofed one must neither end a frame nor be counted as mapped.

The budgets follow what the stages report on ``diagnostics`` instead of assuming a fast machine:

- a frame is re-sent once it has waited ``timeout_s``, or :data:`RESEND_FACTOR` times the slowest stage's recent
  p99 processing time per frame in flight, whichever is longer (a loaded machine is slower, not lossy);
- while a stage on the frame's path is silent (no health for :data:`SILENT_S`: it died and is restarting, it is
  stopped, it is still starting), nothing is re-sent and no re-send is counted against the give-up budget: a
  re-send would find no subscriber. Once every silent stage reports again, the frames in flight are re-sent at
  once;
- a frame is given up only after ``max_resends`` re-sends while the whole path was heard, or when a stage has been
  silent for :data:`SILENT_GIVE_UP_S`; the reason names the stage that stopped answering.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from collections.abc import Callable, Collection
from dataclasses import dataclass, field
from typing import Any

from schemas import topics as T
from services.runtime.node import Envelope

log = logging.getLogger(__name__)

SILENT_S = 5.0
"""Seconds without a stage's health after which it counts as not answering (it reports every second)."""
SILENT_GIVE_UP_S = 120.0
"""Seconds a stage may stay silent before the frames waiting for it are given up (with ``max_resends`` set)."""
RESEND_FACTOR = 4.0
"""A frame waits this many times the slowest stage's p99 processing time per frame in flight before a re-send."""
OFF_PATH = frozenset({"record", "view", "learn", "classify_learned", "capture"})
"""Stages no frame's end waits for (unless named in ``acks``): their silence holds nothing."""
TERMINAL_STAGE = "map"
"""The stage whose ``FrameDone`` (``ok = true``) says a frame was mapped."""


@dataclass
class _Pending:
    envelopes: list[Envelope]
    sent: float  # monotonic time of the last send
    ended: str = ""  # "mapped" or "refused by <stage>: <why>" once a FrameDone ended it
    shown: set[str] = field(default_factory=set)  # the ack stages that have shown it


class StageHealth:
    """When each stage last reported on ``diagnostics``, and its recent p99 processing time.

    Parameters
    ----------
    clock : callable
        Monotonic seconds.
    """

    def __init__(self, clock: Callable[[], float] = time.monotonic) -> None:
        self.clock = clock
        self.heard: dict[str, float] = {}
        self.p99_ms: dict[str, float] = {}

    def note(self, msg: Any) -> None:
        """Take one ``DiagnosticArray``."""
        now = self.clock()
        for status in msg.status:
            name = str(status.name)
            self.heard[name] = now
            for kv in status.values:
                if kv.key == "processing_ms_p99":
                    try:
                        value = float(kv.value)
                    except ValueError:
                        continue
                    if value == value:  # not NaN (no frame yet)
                        self.p99_ms[name] = value

    def silent(self, on_path: Callable[[str], bool]) -> dict[str, float]:
        """The stages on the path heard once and not for :data:`SILENT_S`, with the seconds since."""
        now = self.clock()
        return {n: now - t for n, t in self.heard.items() if on_path(n) and now - t > SILENT_S}

    def resend_after(self, timeout_s: float, window: int) -> float:
        """Seconds a frame waits before it is re-sent: ``timeout_s``, or longer when the stages are slow."""
        slowest = max(self.p99_ms.values(), default=0.0) / 1000.0
        return max(timeout_s, RESEND_FACTOR * slowest * max(window, 1))


@dataclass
class LockstepCounts:
    """What the lockstep heard: frames mapped and refused by their ``FrameDone``s, and the ``FrameDone``s of other
    sessions (or of no frame in flight) it did not count."""

    mapped: set[int] = field(default_factory=set)
    refused: dict[int, str] = field(default_factory=dict)
    foreign: int = 0
    stray: int = 0


class Lockstep:
    """The frames in flight of one replay and what answers them (module docstring).

    Parameters
    ----------
    inbox : queue.Queue
        Where ``terrain/done``, ``terrain/shown`` and ``diagnostics`` envelopes arrive.
    stop : threading.Event
    session : int
        The replay's source session: only its ``FrameDone``s count.
    acks : collection of str
        Stages that must show each ended frame (``view``) before it counts as answered.
    expected : collection of str
        Stages known to run (the demo's): one that never reports is silent from the start, not unknown.
    clock : callable
        Monotonic seconds.
    """

    def __init__(self, inbox: queue.Queue, stop: threading.Event, *, session: int, acks: Collection[str] = (),
                 expected: Collection[str] = (), clock: Callable[[], float] = time.monotonic) -> None:
        self.inbox, self.stop, self.session = inbox, stop, session
        self.acks = frozenset(acks)
        self.clock = clock
        self.pending: dict[int, _Pending] = {}
        self.answered = 0
        self.counts = LockstepCounts()
        self.health = StageHealth(clock)
        self.health.heard.update(dict.fromkeys(expected, clock()))
        self._held_for: tuple[str, ...] = ()  # the silent stages re-sends are held for

    def on_path(self, stage: str) -> bool:
        """Whether a frame's end waits for ``stage``."""
        return stage in self.acks or stage not in OFF_PATH

    def sent(self, sequence: int, envs: list[Envelope]) -> None:
        """Frame ``sequence`` was (re-)sent now."""
        old = self.pending.get(sequence)
        self.pending[sequence] = _Pending(envs, self.clock(), *((old.ended, old.shown) if old else ()))

    def take(self, env: Envelope) -> None:
        """One envelope of the inbox: a stage's health, a ``FrameDone`` or a shown frame."""
        if env.topic == T.DIAGNOSTICS:
            self.health.note(env.decode())
            return
        if env.source != self.session:  # any client can publish a FrameDone: only this replay's frames count
            self.counts.foreign += 1
            if self.counts.foreign in (1, 10, 100, 1000):
                log.warning("replay: %d FrameDone of another session (%08x) ignored", self.counts.foreign, env.source)
            return
        frame = self.pending.get(env.sequence)
        if frame is None:
            self.counts.stray += 1
            log.debug("replay: FrameDone %d of no pending frame (ignored)", env.sequence)
            return
        msg = env.decode()
        stage = str(msg.stage)
        if env.topic == T.SHOWN:
            frame.shown.add(stage)
        elif not msg.ok:
            frame.ended = frame.ended or f"refused by {stage}: {msg.message}"
        elif stage == TERMINAL_STAGE:
            frame.ended = frame.ended or "mapped"
        if frame.ended and self.acks <= frame.shown:
            self._answer(env.sequence, frame)

    def _answer(self, sequence: int, frame: _Pending) -> None:
        del self.pending[sequence]
        self.answered += 1
        if frame.ended == "mapped":
            self.counts.mapped.add(sequence)
        else:
            self.counts.refused[sequence] = frame.ended.removeprefix("refused by ")

    def wait_below(self, limit: int, timeout_s: float, window: int) -> tuple[int, str] | None:
        """Take what arrives until fewer than ``limit`` frames are pending. Returns None when there is room (or on
        stop), else ``(oldest pending sequence, why)`` once it is late: ``"late"`` (waited its re-send time with
        every stage answering), ``"back"`` (the stages it was held for report again) or ``"silent"`` (a stage
        has been silent for :data:`SILENT_GIVE_UP_S`; :meth:`silent_stages` names it)."""
        while not self.stop.is_set() and len(self.pending) >= limit:
            oldest = min(self.pending)
            silent = self.health.silent(self.on_path)
            if silent:
                if tuple(sorted(silent)) != self._held_for:
                    self._held_for = tuple(sorted(silent))
                    log.warning("replay: %s not answering (no health for %.0f s): holding re-sends until it is back",
                                ", ".join(self._held_for), max(silent.values()))
                if max(silent.values()) > SILENT_GIVE_UP_S:
                    return oldest, "silent"
            elif self._held_for:
                log.warning("replay: %s answering again: re-sending the frames in flight", ", ".join(self._held_for))
                self._held_for = ()
                return oldest, "back"
            left = self.pending[oldest].sent + self.health.resend_after(timeout_s, window) - self.clock()
            if left <= 0 and not silent:
                return oldest, "late"
            try:
                env = self.inbox.get(timeout=min(max(left, 0.05), 0.2))
            except queue.Empty:
                continue
            self.take(env)
        return None

    def silent_stages(self) -> str:
        """The stages not answering, for a give-up's reason (``"fuse (no health for 121 s)"``)."""
        silent = self.health.silent(self.on_path)
        return ", ".join(f"{n} (no health for {s:.0f} s)" for n, s in sorted(silent.items())) or "none"

    def drop(self, sequence: int) -> None:
        """Stop waiting for frame ``sequence`` (given up)."""
        self.pending.pop(sequence, None)
