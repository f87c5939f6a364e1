"""One process that imports what every service imports, then forks the services: their start without the imports.

A service's start is mostly imports: numpy, scipy, scikit-learn, numba, OpenCV, zenoh, the message types and the
numba kernels loaded from their cache, ~1.5-3.5 CPU s per process, ~24 CPU s for the demo's eleven processes on two
cores (its services were ready after ~12 s, warm caches). The zygote pays them once (~4 CPU s): the supervisor starts
it first (``python -m services.runtime.zygote``), and it forks each service from that state, whose own start is then
its bundle, its zenoh session and its warm-up (a few tenths of a CPU second). The pages stay shared copy-on-write.

Nothing that starts a thread is imported before a fork (rerun does, so the viewer imports it itself): a forked
child has only the thread that forked it. The zygote stays until its children are gone, and reports their exit
codes: the supervisor's handle of a forked service (:class:`ForkedProcess`) answers ``poll`` / ``wait`` from them.
When the supervisor dies, the zygote stops (:func:`services.runtime.signals.guard_orphan`, and a watch of its
parent), and its children with it (each asks for the kernel's parent-death signal and watches its parent).

Protocol, one JSON object a line: the supervisor writes ``{"argv": [...], "env": {...}, "log": PATH}`` on the
zygote's stdin; the zygote answers ``{"pid": N}`` on its stdout, later ``{"exit": N, "code": C}`` (negative: the
signal), and while it loads, ``{"loading": MODULE}`` then ``{"ready": CPU_S}``.
"""

from __future__ import annotations

import atexit
import gc
import importlib
import json
import logging
import os
import queue
import runpy
import select
import signal
import subprocess
import sys
import threading
import time
import traceback
from pathlib import Path
from typing import Any

from services.runtime.kernel_cache import compile_kernels
from services.runtime.start_status import signal_phase

log = logging.getLogger(__name__)

PRELOAD: tuple[str, ...] = (
    "services.cli",
    "services.commands.service",
    "services.runtime.bus",
    "services.runtime.router",
    "services.nodes.features",
    "services.nodes.classify",
    "services.nodes.fuse",
    "services.nodes.mapping",
    "services.nodes.learn",
    "services.nodes.learned",
    "services.nodes.record",
    "services.nodes.ros_images",
    "pipeline.evaluation.metrics",  # the viewer's scikit-learn (the viewer itself imports rerun, which starts threads)
    "threadpoolctl",
)
"""Modules the zygote imports before forking: every service's but the viewer's (rerun starts threads on import)."""
STALL_S = 60.0
"""The zygote loading without a word (a module imported) for this long is taken as hung: the services start as
processes of their own."""
SPAWN_TIMEOUT_S = 10.0
"""Seconds a fork request may wait for its pid."""


def _preload() -> None:
    """Import :data:`PRELOAD`, then load the numba kernels and build every message type's codec, saying each step."""
    for name in PRELOAD:
        _say(loading=name)
        importlib.import_module(name)
    _say(loading="numba kernels")
    compile_kernels()  # loaded from the cache the install step (or the supervisor) filled
    _say(loading="codecs")
    from schemas import codec
    from schemas import topics as T

    codec.warm_up(sorted(set(T.TOPIC_TYPES.values())))


def _say(**message: Any) -> None:
    sys.stdout.write(json.dumps(message) + "\n")
    sys.stdout.flush()


def _child(request: dict) -> int:
    """In the forked child: become the service ``request`` asks for (its session, log, environment, argv); its exit
    status."""
    os.setsid()
    fd = os.open(request["log"], os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
    null = os.open(os.devnull, os.O_RDONLY)
    os.dup2(null, 0)
    os.dup2(fd, 1)
    os.dup2(fd, 2)
    os.close(fd)
    os.close(null)
    for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGCHLD, signal.SIGPIPE):
        signal.signal(sig, signal.SIG_DFL if sig != signal.SIGPIPE else signal.SIG_IGN)  # as a fresh interpreter
    os.environ.clear()
    os.environ.update(request["env"])
    signal_phase("forked: loading its configuration and models")
    sys.argv = ["terrain", *request["argv"]]
    runpy.run_module("services.cli", run_name="__main__")  # as ``python -m services.cli ARGV``: it exits
    return 0


def _fork(request: dict) -> int:
    """Fork the service ``request`` asks for; its pid (in the child, never returns)."""
    sys.stdout.flush()
    sys.stderr.flush()
    pid = os.fork()
    if pid:
        return pid
    code = 1
    try:
        code = _child(request)
    except SystemExit as exc:
        code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
    except BaseException:  # the service's own error: in its log, as an interpreter would print it
        traceback.print_exc()
    finally:
        try:
            atexit._run_exitfuncs()  # as an interpreter's exit does (rerun's flush, logging's shutdown ...)
            sys.stdout.flush()
            sys.stderr.flush()
        finally:
            os._exit(code)
    raise AssertionError("unreachable")


def serve() -> int:
    """The zygote's loop: load, then fork on each request and report each child's exit, until stdin closes and
    every child is gone, or the supervisor dies."""
    from services.runtime.signals import guard_orphan

    guard_orphan()  # stopped by the kernel when the supervisor dies (its main thread started us)
    parent = os.getppid()
    started = time.process_time()
    _preload()
    gc.collect()
    gc.freeze()  # the loaded objects out of the collector's reach: its passes in a child do not copy their pages
    _say(ready=round(time.process_time() - started, 3))
    children: set[int] = set()
    open_ = True
    buffer = b""
    while open_ or children:
        if os.getppid() != parent:  # the supervisor is gone: so are we (the children get their parent-death signal)
            return 1
        ready, _, _ = select.select([0] if open_ else [], [], [], 0.1)
        if ready:
            chunk = os.read(0, 65536)
            if not chunk:
                open_ = False
            buffer += chunk
            while b"\n" in buffer:
                line, buffer = buffer.split(b"\n", 1)
                pid = _fork(json.loads(line))
                children.add(pid)
                _say(pid=pid)
        while children:
            try:
                pid, status = os.waitpid(-1, os.WNOHANG)
            except ChildProcessError:
                children.clear()
                break
            if pid == 0:
                break
            children.discard(pid)
            _say(exit=pid, code=os.waitstatus_to_exitcode(status))
    return 0


def _alive(pid: int) -> bool:
    """Whether ``pid`` runs (a zombie no one reaps, as under a container's init, does not)."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except (OSError, IndexError):
        return False


class ForkedProcess:
    """A service the zygote forked, handled as a :class:`subprocess.Popen` is: ``pid``, ``poll``, ``wait``,
    ``send_signal``, ``kill``, ``returncode`` (the exit codes come from the zygote, its parent)."""

    def __init__(self, zygote: Zygote, pid: int) -> None:
        self.zygote = zygote
        self.pid = pid
        self.returncode: int | None = None

    def poll(self) -> int | None:
        """The exit code once the service has exited (negative: the signal), else None."""
        if self.returncode is None:
            self.returncode = self.zygote.exit_code(self.pid)
        return self.returncode

    def wait(self, timeout: float | None = None) -> int:
        """Wait for the exit (raises :class:`subprocess.TimeoutExpired` after ``timeout`` s)."""
        deadline = None if timeout is None else time.monotonic() + timeout
        while (code := self.poll()) is None:
            if deadline is not None and time.monotonic() > deadline:
                raise subprocess.TimeoutExpired(["terrain", str(self.pid)], timeout or 0.0)
            time.sleep(0.02)
        return code

    def send_signal(self, sig: int) -> None:
        """``sig`` to the service, unless it has exited (its pid may be another process's by now)."""
        if self.poll() is None:
            try:
                os.kill(self.pid, sig)
            except ProcessLookupError:
                pass

    def terminate(self) -> None:
        self.send_signal(signal.SIGTERM)

    def kill(self) -> None:
        self.send_signal(signal.SIGKILL)


class Zygote:
    """The supervisor's side of a zygote: starts it, forks services from it, knows their exit codes.

    Parameters
    ----------
    env : dict
        The zygote's environment (the services' common one: thread counts, malloc tuning, which every fork keeps).
    log_path : Path
        Where the zygote's own output goes (an error while it loads).
    """

    def __init__(self, env: dict, log_path: Path) -> None:
        self._codes: dict[int, int] = {}
        self._pids: queue.Queue = queue.Queue()
        self._lock = threading.Lock()
        self.ready_cpu_s: float | None = None
        self.loading = ""
        self._loaded = threading.Event()
        with Path(log_path).open("ab") as handle:
            self.process = subprocess.Popen(
                [sys.executable, "-m", "services.runtime.zygote"],
                stdin=subprocess.PIPE,
                stdout=subprocess.PIPE,
                stderr=handle,
                env=env,
                start_new_session=True,
            )
        self._reader = threading.Thread(target=self._read, name="zygote-reader", daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.process.stdout is not None
        for line in self.process.stdout:
            try:
                message = json.loads(line)
            except ValueError:
                continue
            if "exit" in message:
                self._codes[int(message["exit"])] = int(message["code"])
            elif "pid" in message:
                self._pids.put(int(message["pid"]))
            elif "loading" in message:
                self.loading = str(message["loading"])
            elif "ready" in message:
                self.ready_cpu_s = float(message["ready"])
                self._loaded.set()
        self._loaded.set()  # ended: whoever waits sees it is not ready

    def wait_loaded(self, stall_s: float = STALL_S) -> bool:
        """Wait until the zygote has loaded (True), or it died or showed no progress (a new module, more CPU time:
        a kernel compiling says nothing for a while) for ``stall_s`` (False)."""
        last, seen, cpu = time.monotonic(), None, 0.0
        while not self._loaded.wait(0.2):
            now_cpu = self.cpu_seconds()
            if self.loading != seen or now_cpu > cpu:  # NaN (gone) compares False
                last, seen, cpu = time.monotonic(), self.loading, now_cpu
            elif time.monotonic() - last > stall_s:
                log.warning("the zygote loaded nothing for %.0f s (at %s)", stall_s, self.loading)
                return False
        return self.ready_cpu_s is not None and self.alive()

    def alive(self) -> bool:
        return self.process.poll() is None

    def spawn(self, argv: list[str], env: dict, log_path: Path) -> ForkedProcess:
        """Fork ``terrain ARGV`` with ``env`` (its whole environment), its output appended to ``log_path``.

        Raises
        ------
        OSError
            The zygote is gone or did not answer within :data:`SPAWN_TIMEOUT_S`.
        """
        request = json.dumps({"argv": list(argv), "env": dict(env), "log": str(log_path)}) + "\n"
        with self._lock:
            if not self.alive():
                raise OSError("the zygote has exited")
            assert self.process.stdin is not None
            self.process.stdin.write(request.encode())
            self.process.stdin.flush()
            try:
                pid = self._pids.get(timeout=SPAWN_TIMEOUT_S)
            except queue.Empty:
                raise OSError("the zygote did not fork within its time") from None
        return ForkedProcess(self, pid)

    def exit_code(self, pid: int) -> int | None:
        """The exit code of the forked ``pid`` once known; a child of a zygote that died is taken as killed."""
        code = self._codes.get(pid)
        if code is None and not self.alive():
            self._reader.join(timeout=1.0)  # its last words
            code = self._codes.get(pid)
            if code is None and not _alive(pid):  # its exit status went to whoever adopted it
                return -signal.SIGKILL
        return code

    def cpu_seconds(self) -> float:
        """The zygote's own CPU time so far (its loading: what every service then does not spend)."""
        try:
            fields = Path(f"/proc/{self.process.pid}/stat").read_text().rsplit(")", 1)[1].split()
            return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
        except (OSError, IndexError, ValueError):
            return float("nan")

    def close(self, timeout: float = 5.0) -> None:
        """Let the zygote end (once its children are gone); kill it after ``timeout``."""
        with self._lock:
            if self.process.stdin is not None and not self.process.stdin.closed:
                try:
                    self.process.stdin.close()
                except OSError:
                    pass
        try:
            self.process.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            self.process.kill()
            self.process.wait()
        self._reader.join(timeout=1.0)


if __name__ == "__main__":
    sys.exit(serve())
