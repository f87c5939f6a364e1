"""Start services as processes, restart one that dies, stop the run when one keeps dying, stop all on Ctrl-C."""

from __future__ import annotations

import logging
import os
import signal
import subprocess
import sys
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path

from services.errors import ServiceFailed
from services.runtime.kernel_cache import compile_kernels_once
from services.runtime.process import MALLOC
from services.runtime.signals import DEATHSIG_ENV, PARENT_ENV
from services.runtime.start_status import STATUS_FILE_ENV, read_phase
from services.runtime.zygote import ForkedProcess, Zygote

log = logging.getLogger(__name__)

READY_FILE_ENV = "TERRAIN_READY_FILE"
"""Environment variable naming the file a supervised service creates once it serves (subscribed, publishers
declared): see :func:`signal_ready`."""
FORK_ENV = "TERRAIN_FORK_SERVICES"
"""``0`` in the environment: every service starts as a fresh interpreter (``python -m services.cli``), not forked
from the zygote (:mod:`services.runtime.zygote`)."""
READY_TIMEOUT_S = 60.0
"""How long a restart waits for the restarted service to be ready before it starts the rest of its group."""


def signal_ready() -> None:
    """Tell the supervisor (if any) that this process now serves: create the file :data:`READY_FILE_ENV` names.

    A restart group starts the dead service first and its upstream stages only once it is ready: a fresh upstream
    stage re-publishes the frames in flight at once, and a zenoh put that finds no subscriber is gone (the stage then
    drops the next re-send as a duplicate, so the frame would never complete)."""
    path = os.environ.get(READY_FILE_ENV)
    if path:
        Path(path).touch()


@dataclass
class ServiceSpec:
    """One supervised process: a name and its ``terrain`` arguments.

    Attributes
    ----------
    name : str
    argv : list of str
        Arguments of ``terrain`` (``["service", "map", ...]``).
    restart : bool
        Restart it when it dies (False: it may exit, e.g. a one-shot job).
    restart_with : tuple of str
        Services restarted together with this one when it dies (they are stopped and started again, not counted as
        deaths), listed from the source: the first is the stage that takes input from outside the group, started
        last. A stage drops re-sent frames it has already handled, so when a stage dies the stages upstream of it
        are restarted too: the frames that were in flight are re-sent by lockstep replay and must flow through
        again (``services.commands.demo.service_specs``).
    env : dict, optional
        Extra environment of this process only (e.g. the map's checkpoint folder).
    """

    name: str
    argv: list[str]
    restart: bool = True
    restart_with: tuple[str, ...] = ()
    env: dict | None = None


@dataclass
class _Running:
    spec: ServiceSpec
    process: subprocess.Popen | ForkedProcess
    log_path: Path
    deaths: deque = field(default_factory=deque)
    restarts: int = 0
    last_exit: int | None = None


#: glibc malloc tuning for the services (:data:`services.runtime.process.MALLOC`), in their environment so that it
#: holds from their first allocation. Set only where the environment does not set it already.
SERVICE_MALLOC = {k: os.environ.get(k, str(value)) for k, (_, value) in MALLOC.items()}


class Supervisor:
    """Processes of ``terrain service ...``, each logging to ``log_dir/<name>.log``.

    Parameters
    ----------
    specs : list of ServiceSpec
    log_dir : Path
    max_restarts : int
        Deaths within ``window_s`` after which the run stops with the service's last error.
    env : dict, optional
        Extra environment (one BLAS thread per process is always set).
    fork : bool, optional
        Fork the services from a zygote that has imported what they import (:mod:`services.runtime.zygote`; a
        start without their imports, ~1.5-3.5 CPU s each); False: each a fresh interpreter. Default: unless
        :data:`FORK_ENV` is ``0``. A zygote that fails to load falls back to fresh interpreters.
    """

    def __init__(
        self,
        specs: list[ServiceSpec],
        *,
        log_dir: Path,
        max_restarts: int = 3,
        window_s: float = 60.0,
        env: dict | None = None,
        fork: bool | None = None,
    ) -> None:
        self.specs = specs
        self.fork = os.environ.get(FORK_ENV, "1") != "0" if fork is None else fork
        self.zygote: Zygote | None = None
        self.log_dir = Path(log_dir)
        self.max_restarts = max_restarts
        self.window_s = window_s
        self.env = {
            **os.environ,
            "OMP_NUM_THREADS": "1",
            "OPENBLAS_NUM_THREADS": "1",
            "PYTHONUNBUFFERED": "1",
            **SERVICE_MALLOC,
            **(env or {}),
        }
        self.running: dict[str, _Running] = {}
        self.compiled_s: float | None = None
        self.spawned: dict[str, float] = {}  # when each service's process was last started (time.monotonic)
        self.exit_codes: dict[str, int | None] = {}  # of every service stopped so far (stop), by name

    def _ready_file(self, spec: ServiceSpec) -> Path:
        return self.log_dir / f"{spec.name}.ready"

    def _status_file(self, name: str) -> Path:
        return self.log_dir / f"{name}.status"

    def phase(self, name: str) -> str | None:
        """What service ``name`` last said it does while starting (its status file,
        :func:`services.runtime.start_status.signal_phase`); None before its first word."""
        return read_phase(self._status_file(name))

    def _parent_env(self) -> dict[str, str]:
        """The environment that stops a process we start when we die, however we die."""
        env = {PARENT_ENV: str(os.getpid())}
        if threading.current_thread() is threading.main_thread():  # the kernel's signal follows the forking thread
            env[DEATHSIG_ENV] = "1"
        return env

    def forked(self, name: str) -> bool:
        """Whether service ``name`` runs forked from the zygote (else as a fresh interpreter)."""
        return isinstance(self.running[name].process, ForkedProcess) if name in self.running else False

    def _spawn(self, spec: ServiceSpec) -> subprocess.Popen | ForkedProcess:
        self.spawned[spec.name] = time.monotonic()
        path = self.log_dir / f"{spec.name}.log"
        self._ready_file(spec).unlink(missing_ok=True)
        self._status_file(spec.name).unlink(missing_ok=True)
        env = {
            **self.env,
            **(spec.env or {}),
            READY_FILE_ENV: str(self._ready_file(spec)),
            STATUS_FILE_ENV: str(self._status_file(spec.name)),
        }
        if self.zygote is not None and self.zygote.alive():
            try:  # the zygote is its parent: it stops when the zygote does, and the zygote when we do
                return self.zygote.spawn(
                    spec.argv, {**env, PARENT_ENV: str(self.zygote.process.pid), DEATHSIG_ENV: "1"}, path
                )
            except OSError as exc:
                log.warning("%s: not forked (%s); starting it as a process of its own", spec.name, exc)
        env.update(self._parent_env())
        handle = path.open("ab")
        cmd = [sys.executable, "-m", "services.cli", *spec.argv]
        try:
            return subprocess.Popen(cmd, stdout=handle, stderr=subprocess.STDOUT, env=env, start_new_session=True)
        finally:
            handle.close()  # the child has its own descriptor

    def start(self) -> None:
        """Start every service, once the kernels they share are compiled (:attr:`compiled_s`: the seconds that took in
        this process, None when they were cached)."""
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self.compiled_s = compile_kernels_once()
        if self.fork and self.zygote is None:
            self.zygote = Zygote({**self.env, **self._parent_env()}, self.log_dir / "zygote.log")
            if not self.zygote.wait_loaded():
                log.warning(
                    "the zygote did not load (%s): each service starts as a process of its own",
                    self.log_dir / "zygote.log",
                )
                self.zygote.close(timeout=1.0)
                self.zygote = None
        for spec in self.specs:
            self.running[spec.name] = _Running(spec, self._spawn(spec), self.log_dir / f"{spec.name}.log")
            log.info("started %s (pid %d)", spec.name, self.running[spec.name].process.pid)

    def last_lines(self, name: str, n: int = 5) -> str:
        """The last ``n`` lines a service wrote."""
        path = self.running[name].log_path
        lines = path.read_text(errors="replace").splitlines() if path.is_file() else []
        return "\n".join(lines[-n:])

    def last_error(self, name: str) -> str:
        """The last error a service logged: the last line of its last traceback, else its last ERROR/CRITICAL line,
        else its last non-empty line ("" if it wrote nothing)."""
        path = self.running[name].log_path
        lines = [ln for ln in (path.read_text(errors="replace").splitlines() if path.is_file() else []) if ln.strip()]
        for i in range(len(lines) - 1, -1, -1):
            if lines[i].startswith("Traceback (most recent call last)"):
                tail = [ln for ln in lines[i + 1 :] if not ln.startswith((" ", "\t"))]
                return tail[0] if tail else lines[-1]
        for line in reversed(lines):
            if "ERROR" in line or "CRITICAL" in line or line.startswith("terrain: error"):
                return line
        return lines[-1] if lines else ""

    def poll(self) -> None:
        """Restart services that died (counted) with their ``restart_with`` group; raise ServiceFailed, naming the
        service, its exit code and its last error, for one that died ``max_restarts`` times within ``window_s``."""
        now = time.monotonic()
        for name, r in self.running.items():
            code = r.process.poll()
            if code is None or not r.spec.restart:
                continue
            r.last_exit = code
            r.deaths.append(now)
            while r.deaths and now - r.deaths[0] > self.window_s:
                r.deaths.popleft()
            if len(r.deaths) >= self.max_restarts:
                raise ServiceFailed(
                    f"service {name} died {len(r.deaths)} times within {self.window_s:.0f} s "
                    f"(exit {code}); last error: {self.last_error(name) or '(no output)'}\n"
                    f"last output:\n{self.last_lines(name)}"
                )
            group = [g for g in r.spec.restart_with if g in self.running and g != name]
            log.warning(
                "service %s exited with %s; restarting it%s", name, code, f" with {', '.join(group)}" if group else ""
            )
            self._terminate([self.running[g] for g in group])
            self._restart_in_order(r, [self.running[g] for g in group])

    def _restart_in_order(self, dead: _Running, group: list[_Running]) -> None:
        """Start ``dead`` again, then its group from the consumers to the source, each wave once the one before
        serves: ``group[0]`` (the stage that takes input from outside the group) last. A fresh stage re-publishes
        the frames in flight at once, and a zenoh put that finds no subscriber is gone; the stage then drops the
        next re-send as a duplicate, so a consumer that was not yet listening would never get that frame."""
        waves = [w for w in ([dead], group[1:], group[:1]) if w]
        for before, wave in zip([[], *waves], waves, strict=False):
            for member in before:
                self._wait_ready(member)
            for member in wave:
                member.process = self._spawn(member.spec)
                member.restarts += 1

    def _wait_ready(self, r: _Running, timeout: float = READY_TIMEOUT_S) -> None:
        """Wait until ``r`` serves (its ready file exists), exits, or ``timeout`` passes (then go on, logged)."""
        deadline = time.monotonic() + timeout
        while not self._ready_file(r.spec).exists():
            if r.process.poll() is not None or time.monotonic() > deadline:
                log.warning(
                    "%s not ready after its restart; starting the services restarted with it anyway", r.spec.name
                )
                return
            time.sleep(0.05)

    @staticmethod
    def _terminate(targets: list[_Running], timeout: float = 5.0) -> None:
        """SIGTERM live processes, SIGKILL those still there after ``timeout``, reap them all."""
        for t in targets:
            if t.process.poll() is None:
                t.process.send_signal(signal.SIGTERM)
        deadline = time.monotonic() + timeout
        for t in targets:
            try:
                t.process.wait(timeout=max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                t.process.kill()
                t.process.wait()

    def kill(self, name: str, sig: int = signal.SIGKILL) -> int:
        """Send ``sig`` (default SIGKILL) to one service (fault injection); returns its pid. The next
        :meth:`poll` restarts it."""
        pid = self.running[name].process.pid
        os.kill(pid, sig)
        return pid

    def pids(self) -> dict[str, int]:
        """The current process id of every service."""
        return {n: r.process.pid for n, r in self.running.items()}

    def cpu_seconds(self) -> dict[str, float]:
        """CPU time (user + system, s) each live service has used so far (Linux ``/proc``; NaN where unknown):
        a service still importing or compiling shows it is working by this growing."""
        tick = os.sysconf("SC_CLK_TCK")
        out = {}
        for name, r in self.running.items():
            try:
                fields = Path(f"/proc/{r.process.pid}/stat").read_text().rsplit(")", 1)[1].split()
                out[name] = (int(fields[11]) + int(fields[12])) / tick  # utime, stime (fields 14, 15 of stat)
            except (OSError, IndexError, ValueError):
                out[name] = float("nan")
        return out

    def restarts(self) -> dict[str, int]:
        """Restarts per service so far."""
        return {n: r.restarts for n, r in self.running.items()}

    def stop(self, names: list[str] | None = None, *, timeout: float = 15.0) -> dict[str, int | None]:
        """SIGTERM the services (all by default), wait, then kill stragglers; returns their exit codes (also kept in
        :attr:`exit_codes`).

        SIGTERM, not SIGINT: a process started from a background shell inherits SIGINT ignored, so a service still
        starting (before its own handlers) would never see it; ``terrain`` takes SIGTERM as Ctrl-C from the start."""
        targets = [self.running[n] for n in (names or list(self.running)) if n in self.running]
        for r in targets:
            r.spec.restart = False
            if r.process.poll() is None:
                r.process.send_signal(signal.SIGTERM)
        deadline = time.monotonic() + timeout
        codes = {}
        for r in targets:
            try:
                codes[r.spec.name] = r.process.wait(timeout=max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                log.warning("%s did not stop in %.0f s: killing it", r.spec.name, timeout)
                r.process.kill()
                codes[r.spec.name] = r.process.wait()
        self.exit_codes.update(codes)
        if self.zygote is not None and all(r.process.poll() is not None for r in self.running.values()):
            self.zygote.close()
            self.zygote = None
        return codes
