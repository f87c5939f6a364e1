"""Ctrl-C and ``kill`` as a stop request: SIGINT/SIGTERM set an event for the length of a block."""

from __future__ import annotations

import signal
import threading
from collections.abc import Iterator
from contextlib import contextmanager

__all__ = ["stop_on_signals"]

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
