"""services.runtime.signals: SIGINT/SIGTERM set a stop event inside the block, old handlers come back after it."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading

from services.runtime.signals import stop_on_signals


def test_signals_set_the_event_and_the_old_handlers_come_back():
    before = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}
    for sig in (signal.SIGINT, signal.SIGTERM):
        with stop_on_signals(threading.Event()) as stop:
            os.kill(os.getpid(), sig)
            assert stop.wait(5.0)
        assert {s: signal.getsignal(s) for s in before} == before


def test_outside_the_main_thread_nothing_changes():
    before = signal.getsignal(signal.SIGTERM)
    seen = []

    def body() -> None:
        with stop_on_signals(threading.Event()) as stop:
            seen.append((signal.getsignal(signal.SIGTERM), stop.is_set()))

    t = threading.Thread(target=body)
    t.start()
    t.join()
    assert seen == [(before, False)]


def test_a_signal_inside_the_events_own_lock_does_not_hang_the_service():
    """Two SIGTERMs in a row (a supervised service gets the kernel's parent-death signal and its own watch's), or one
    landing while the main thread is inside ``stop.wait``: the handler runs where the main thread is, and a handler
    that took the event's lock there waited for ever (a classifier hung after its demo was killed). Run in a child
    process, so a hang fails the test instead of stopping the run."""
    code = """
import signal, threading
from services.runtime.signals import stop_on_signals
with stop_on_signals(threading.Event()) as stop:
    handler = signal.getsignal(signal.SIGTERM)
    with stop._cond:  # the main thread inside the event's lock, as inside a first handler's set() or stop.wait()
        handler(signal.SIGTERM, None)
        handler(signal.SIGINT, None)
    assert stop.wait(5.0)
print("stopped")
"""
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=30)
    assert done.returncode == 0 and done.stdout.strip() == "stopped", done.stderr
