"""The services around a zenoh router, started under a supervisor, waited for and stopped: ``running_pipeline``.

``terrain demo``, ``terrain up``, the end-to-end benchmark, the overload run and the tests over real services all
run the same sequence: start the processes, wait until the router listens, open a bus on it, wait until every
service serves, do their work, close the bus, stop the processes. :func:`running_pipeline` is that sequence once;
the stop runs however the work ends (an error, Ctrl-C).
"""

from __future__ import annotations

import logging
import queue
import socket
import threading
import time
from collections.abc import Callable, Collection, Iterator
from contextlib import contextmanager, nullcontext
from dataclasses import dataclass

from schemas import topics as T
from services.errors import ServiceFailed
from services.runtime.bus import Bus, BusOptions
from services.runtime.node import STARTING
from services.runtime.signals import stop_on_signals
from services.runtime.start_status import FIRST_SLOW_S, StartHistory
from services.runtime.supervisor import Supervisor

log = logging.getLogger(__name__)

ROUTER = "router"
"""The name of the router's service: the one not waited for as serving (it has no health)."""
STALL_S = 60.0
"""A service still starting that shows no progress (no word, no CPU) for this long is taken as hung."""
READY_LIMIT_S = 900.0
"""The longest the services may take to start, in all, however busy the machine."""
READY_REPORT_S = 15.0
"""Seconds between the lines naming the services still starting."""
START_TIMES = "start_times.json"
"""The usual seconds of each service's start phases, in the run's log folder (:class:`StartHistory`)."""


@dataclass(frozen=True)
class RunningPipeline:
    """What the body of :func:`running_pipeline` works with.

    Attributes
    ----------
    supervisor : Supervisor
        The services' processes (restarts, pids, fault injection, the exit codes once stopped).
    bus : Bus
        A client of the router, open until the body ends.
    ready_s : float
        Seconds from the start of the processes (the numba kernels compiled first where their cache is missing, the
        zygote's loading, :mod:`services.runtime.zygote`) to every service waited for serving: the cold or warm start
        a user waits through.
    """

    supervisor: Supervisor
    bus: Bus
    ready_s: float = 0.0


@contextmanager
def running_pipeline(
    supervisor: Supervisor,
    endpoint: str,
    *,
    ready: Collection[str] | None = None,
    bus: BusOptions | None = None,
    node_name: str = "terrain",
    started: Callable[[Supervisor], None] | None = None,
    stop: threading.Event | None = None,
) -> Iterator[RunningPipeline]:
    """Start ``supervisor``'s services, wait until the router listens on ``endpoint`` and the services serve, and
    yield them with a bus on the router; at the end, even when the body raises, close the bus, then stop every
    service (:meth:`Supervisor.stop`: its exit codes in :attr:`Supervisor.exit_codes`).

    Parameters
    ----------
    supervisor : Supervisor
        Not started yet: its specs are the router (``--listen endpoint``) and the services.
    endpoint : str
        The router's ``tcp/HOST:PORT``.
    ready : collection of str, optional
        The services waited for as serving (:func:`wait_ready`); default every one but the :data:`ROUTER`; empty:
        none (``terrain up``, whose services may start while its user connects a source).
    bus : BusOptions, optional
        The bus's options (default: a client of ``endpoint``).
    node_name : str
        The bus's ROS 2 node name (with ``bus.ros2_domain``).
    started : callable, optional
        Called with the supervisor once the processes are started, before the waiting (what a command says then).
    stop : threading.Event, optional
        Set by SIGINT and SIGTERM after ``started`` until the bus is closed (:func:`stop_on_signals`), in place of
        KeyboardInterrupt: ``terrain up``, which Ctrl-C ends (None: the signals raise as they do elsewhere).

    Raises
    ------
    ServiceFailed
        The router made no progress for :data:`STALL_S` before it listened, a service did not come up
        (:func:`wait_ready`), or one kept dying (the supervisor).
    """
    names = {s.name for s in supervisor.specs if s.name != ROUTER} if ready is None else set(ready)
    t0 = time.monotonic()
    supervisor.start()
    try:
        if started is not None:
            started(supervisor)
        with stop_on_signals(stop) if stop is not None else nullcontext():
            wait_listening(endpoint, supervisor)
            with Bus(bus or BusOptions(mode="client", connect=(endpoint,)), node_name=node_name) as client:
                client.warm_transport()  # the source's first frames leave on grown buffers
                if names:
                    wait_ready(client, names, supervisor, history=StartHistory(supervisor.log_dir / START_TIMES))
                yield RunningPipeline(supervisor, client, time.monotonic() - t0)
    finally:
        supervisor.stop()


def wait_listening(endpoint: str, supervisor: Supervisor, *, stall_s: float = STALL_S) -> None:
    """Block until the router accepts TCP connections on ``endpoint`` (``tcp/HOST:PORT``).

    No fixed timeout: the router may take long on a loaded machine, as long as its CPU time grows; it fails when
    it showed no progress for ``stall_s``."""
    host, port = endpoint.removeprefix("tcp/").rsplit(":", 1)
    last = time.monotonic()
    cpu = supervisor.cpu_seconds().get(ROUTER, float("nan"))
    while True:
        supervisor.poll()
        try:
            with socket.create_connection((host, int(port)), timeout=0.5):
                return
        except OSError:
            now = time.monotonic()
            seconds = supervisor.cpu_seconds().get(ROUTER, float("nan"))
            if seconds > cpu:  # NaN (not started through the supervisor, or gone): no progress seen
                last, cpu = now, seconds
            if now - last > stall_s:
                raise ServiceFailed(
                    f"the zenoh router did not listen on {endpoint}: no progress for {stall_s:.0f} s "
                    f"({cpu:.1f} s of CPU)"
                ) from None
            time.sleep(0.2)


class _Starts:
    """What each service waited for does while it starts, and since when: its phase (its status file, then its
    ``starting: ...`` health), its CPU time, and its last progress (a new phase, a health, more CPU)."""

    def __init__(self, names: set[str], supervisor: Supervisor, history: StartHistory | None) -> None:
        self.supervisor = supervisor
        self.history = history
        now = time.monotonic()
        self.progress = dict.fromkeys(names, now)
        self.phase: dict[str, str] = {}
        self.since = {n: supervisor.spawned.get(n, now) for n in names}  # when the current phase began
        # a forked service's phases and a fresh interpreter's are timed apart (importing: ~0 s or seconds)
        self.key = {n: n if supervisor.forked(n) else f"{n} (own process)" for n in names}
        self.slow_said: set[tuple[str, str]] = set()
        self.said: dict[str, set[str]] = {}  # the phases read from each status file (a later health moves on)
        self.cpu = supervisor.cpu_seconds()

    def doing(self, name: str) -> str:
        return self.phase.get(name, "importing")

    def enter(self, name: str, phase: str, now: float) -> None:
        """``name`` is now in ``phase`` (a new one ends the one before: its time kept, and said when slow)."""
        self.progress[name] = now
        if phase == self.phase.get(name):
            return
        self._close(name, now)
        self.phase[name], self.since[name] = phase, now

    def _close(self, name: str, now: float) -> None:
        seconds = now - self.since[name]
        self.check_slow(name, now)
        if self.history is not None:
            self.history.record(self.key[name], self.doing(name), seconds)

    def ready(self, name: str, now: float) -> None:
        self._close(name, now)
        self.progress.pop(name, None)

    def poll(self, now: float) -> None:
        """Read the CPU times and status files: progress and new phases."""
        for name, seconds in self.supervisor.cpu_seconds().items():
            if name in self.progress and seconds > self.cpu.get(name, 0.0):  # NaN compares False: none seen
                self.progress[name], self.cpu[name] = now, seconds
        for name in list(self.progress):
            phase = self.supervisor.phase(name)
            if phase is not None and phase not in self.said.setdefault(name, set()):
                self.said[name].add(phase)
                self.enter(name, phase, now)
            self.check_slow(name, now)

    def check_slow(self, name: str, now: float) -> None:
        """Log once when ``name`` has been longer in its phase than usual (:class:`StartHistory`)."""
        phase, seconds = self.doing(name), now - self.since[name]
        key = self.key[name]
        bound = self.history.slow_bound(key, phase) if self.history is not None else FIRST_SLOW_S
        if seconds > bound and (name, phase) not in self.slow_said:
            self.slow_said.add((name, phase))
            usual = self.history.usual_text(key, phase) if self.history is not None else "no earlier start known"
            log.warning("%s is slow to start: %s for %.1f s (%s)", name, phase, seconds, usual)

    def stalled(self, now: float, stall_s: float) -> list[str]:
        return sorted(n for n, t in self.progress.items() if now - t > stall_s)

    def describe(self, names: list[str], now: float) -> str:
        """``features (warming up for 3 s, 12 s of CPU), map (importing for 5 s, 3 s of CPU)``."""
        return ", ".join(
            f"{n} ({self.doing(n)} for {now - self.since[n]:.0f} s, {self.cpu.get(n, float('nan')):.0f} s of CPU)"
            for n in names
        )


def wait_ready(
    bus: Bus,
    names: set[str],
    supervisor: Supervisor,
    *,
    stall_s: float = STALL_S,
    limit_s: float = READY_LIMIT_S,
    report_s: float = READY_REPORT_S,
    history: StartHistory | None = None,
) -> None:
    """Block until every service in ``names`` serves (its first health that is not ``starting: ...``).

    No fixed timeout: a cold start on a loaded machine takes minutes, and it is fine as long as every service
    still starting shows progress: a new phase in its status file (:func:`services.runtime.start_status.signal_phase`:
    ``forked: loading its models``, ``opening its zenoh session``), a ``starting: <what>`` health (``warming up``),
    or CPU time that grows while it imports and compiles. Every ``report_s`` the services still starting are named,
    with their phase; a phase that takes longer than usual (``history``; without one, over 10 s) is logged, naming
    the service and the phase, and with a ``history`` this run's phase times are kept for the next.

    Raises
    ------
    ServiceFailed
        A service made no progress for ``stall_s`` (hung: named with its phase), the services took over
        ``limit_s`` in all, or one kept dying (from the supervisor).
    """
    inbox: queue.Queue = queue.Queue()
    bus.subscribe([T.DIAGNOSTICS], inbox)
    ready: set[str] = set()
    starts = _Starts(names, supervisor, history)
    t0 = time.monotonic()
    next_report = t0 + report_s
    while not names <= ready:
        supervisor.poll()
        now = time.monotonic()
        starts.poll(now)
        waiting = sorted(names - ready)
        stalled = starts.stalled(now, stall_s)
        if now - t0 > limit_s or stalled:
            why = (
                f"{', '.join(stalled)} made no progress for {stall_s:.0f} s"
                if stalled
                else f"still starting after {limit_s:.0f} s"
            )
            raise ServiceFailed(f"services not ready: {why}: {starts.describe(stalled or waiting, now)}")
        if now > next_report:
            print(f"still starting after {now - t0:.0f} s: {starts.describe(waiting, now)}", flush=True)
            next_report = now + report_s
        try:
            env = inbox.get(timeout=0.2)
        except queue.Empty:
            continue
        for status in env.decode().status:
            name, message = str(status.name), str(status.message)
            if name not in names or name in ready:
                continue
            if message.startswith(STARTING):
                starts.enter(name, message.partition(": ")[2], time.monotonic())
            else:
                ready.add(name)
                starts.ready(name, time.monotonic())
    if history is not None:
        history.save()
