"""Timing a call: the one helper behind the benchmarks' and the stereo evaluations' run times."""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import TypeVar

__all__ = ["timed"]

R = TypeVar("R")


def timed(fn: Callable[[], R], repeats: int, *, warm_up: bool = True) -> tuple[R | None, list[float]]:
    """Call ``fn`` ``repeats`` times and time each call.

    Parameters
    ----------
    fn : callable
        Takes no argument.
    repeats : int
        Timed calls, at least 1.
    warm_up : bool
        Make one untimed call first (matchers built, caches warm); False when the first call's cost is part of
        what is measured.

    Returns
    -------
    result, seconds
        The last call's result and the run time of each timed call [s, ``time.perf_counter``].
    """
    if repeats < 1:
        raise ValueError(f"repeats must be >= 1, got {repeats}")
    result = fn() if warm_up else None
    seconds = []
    for _ in range(repeats):
        start = time.perf_counter()
        result = fn()
        seconds.append(time.perf_counter() - start)
    return result, seconds
