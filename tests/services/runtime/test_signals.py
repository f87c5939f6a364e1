"""services.runtime.signals: SIGINT/SIGTERM set a stop event inside the block, old handlers come back after it."""

from __future__ import annotations

import os
import signal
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
