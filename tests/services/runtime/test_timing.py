"""services.runtime.timing: one helper times repeated calls."""

from __future__ import annotations

import pytest

from services.runtime.timing import timed


def test_timed_warms_up_then_times_each_call():
    calls = []
    result, seconds = timed(lambda: calls.append(len(calls)) or len(calls), 3)
    assert calls == [0, 1, 2, 3] and result == 4  # one warm-up call, three timed; the last result
    assert len(seconds) == 3 and all(s >= 0 for s in seconds)


def test_timed_without_warm_up_and_bad_repeats():
    calls = []
    _, seconds = timed(lambda: calls.append(1), 2, warm_up=False)
    assert len(calls) == 2 and len(seconds) == 2
    with pytest.raises(ValueError, match="repeats"):
        timed(lambda: None, 0)
