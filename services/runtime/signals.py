"""Ctrl-C and ``kill`` as a stop request: SIGINT/SIGTERM set an event for the length of a block; a supervised
service stops when its supervisor dies, even by SIGKILL."""

from __future__ import annotations

import logging
import os
import signal
import threading
from collections.abc import Iterator
from contextlib import contextmanager

__all__ = ["PARENT_ENV", "stop_on_signals", "stop_with_parent"]

log = logging.getLogger(__name__)

PARENT_ENV = "TERRAIN_PARENT_PID"
"""Set by the supervisor in each service's environment: the pid whose death stops the service."""
PARENT_POLL_S = 0.5

STOP_SIGNALS: tuple[signal.Signals, ...] = (signal.SIGINT, signal.SIGTERM)


@contextmanager
def stop_on_signals(stop: threading.Event) -> Iterator[threading.Event]:
    """Within the block, SIGINT and SIGTERM set ``stop`` (instead of raising KeyboardInterrupt or ending the process);
    the previous handlers come back after it.

    Python delivers signals to the main thread only, so elsewhere (a service run in a test's thread, say) this
    changes nothing and ``stop`` is set by whoever owns it.

    Yields
    ------
    threading.Event
        ``stop``.
    """
    if threading.current_thread() is not threading.main_thread():
        yield stop
        return
    previous = {sig: signal.getsignal(sig) for sig in STOP_SIGNALS}
    for sig in STOP_SIGNALS:
        signal.signal(sig, lambda *_: stop.set())
    try:
        yield stop
    finally:
        for sig, handler in previous.items():
            if handler is not None:  # None: installed outside Python, cannot be put back from here
                signal.signal(sig, handler)


def stop_with_parent(poll_s: float = PARENT_POLL_S) -> threading.Thread | None:
    """When :data:`PARENT_ENV` names this process's parent, watch it: once the parent is gone (killed, even by
    SIGKILL, which no handler sees), send ourselves SIGTERM, so the service stops as on ``kill`` (its recorder
    finalises the file) instead of living on under PID 1. Returns the watching thread, or None."""
    try:
        parent = int(os.environ.get(PARENT_ENV, ""))
    except ValueError:
        return None
    if parent != os.getppid():  # not (or no longer) the one who started us
        return None

    def watch() -> None:
        while os.getppid() == parent:
            threading.Event().wait(poll_s)
        log.warning("parent %d is gone: stopping", parent)
        os.kill(os.getpid(), signal.SIGTERM)

    thread = threading.Thread(target=watch, name="parent-watch", daemon=True)
    thread.start()
    return thread
