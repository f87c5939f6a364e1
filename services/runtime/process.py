"""A service process's compute settings, applied by the process itself: one thread per library, a warm heap.

Nine services share two cores: a BLAS, OpenMP, OpenCV or numba pool of one thread per core in each of them only
adds contention. And glibc's malloc returns freed frame-sized buffers (1-4 MB) to the OS by default, so every frame
page-faults them in again (~2,800 faults and ~5 ms per texture image). The Makefile and the supervisor set both
through the environment; a process started any other way (``terrain service`` by hand, in a container, the
benchmark) sets them here at start, so every entry point runs as the benchmark measures.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import gc
import logging
import os
import sys
from dataclasses import dataclass, field
from typing import Any

from services.runtime.start_status import signal_phase

log = logging.getLogger(__name__)

THREADS = 1
"""Threads per library pool in a service process."""
MALLOC: dict[str, tuple[int, int]] = {
    "MALLOC_TRIM_THRESHOLD_": (-1, 256 << 20),  # M_TRIM_THRESHOLD: keep up to 256 MB of free heap
    "MALLOC_TOP_PAD_": (-2, 64 << 20),  # M_TOP_PAD: grow the heap 64 MB at a time
    "MALLOC_MMAP_THRESHOLD_": (-3, 64 << 20),  # M_MMAP_THRESHOLD: frame buffers from the heap, not fresh mmaps
}
"""glibc ``mallopt`` parameter and value per environment variable of the same meaning."""

_LIMITS: list[Any] = []  # the threadpoolctl limiter, kept alive for the process's life


@dataclass
class ProcessSettings:
    """What :func:`configure_process` found and set.

    Attributes
    ----------
    threads : dict of str to int
        Threads per library pool (``openblas``, ``openmp``, ``opencv``, ``numba``) after the settings.
    malloc : dict of str to str
        Per malloc variable, its value and where it came from (``environment`` or ``mallopt``).
    """

    threads: dict[str, int] = field(default_factory=dict)
    malloc: dict[str, str] = field(default_factory=dict)

    def describe(self) -> str:
        """One line for logs and the benchmark's header."""
        threads = ", ".join(f"{k} {v}" for k, v in self.threads.items()) or "none loaded"
        malloc = ", ".join(f"{k.strip('_').removeprefix('MALLOC_').lower()} {v}" for k, v in self.malloc.items())
        return f"threads per pool: {threads}; malloc: {malloc or 'defaults'}"


def configure_process(threads: int = THREADS) -> ProcessSettings:
    """Limit every loaded thread pool to ``threads`` and keep freed buffers in the heap.

    Call it once the process has imported what it runs (threadpoolctl limits the libraries loaded so far; the
    environment variables the supervisor sets cover those loaded later). A malloc variable already in the
    environment wins (glibc read it at start); else ``mallopt`` sets the same value now (a no-op off glibc).
    """
    settings = ProcessSettings()
    if "numba" in sys.modules:  # first: its threading layer may load an OpenMP runtime
        numba = sys.modules["numba"]
        numba.set_num_threads(min(threads, numba.config.NUMBA_NUM_THREADS))
        settings.threads["numba"] = int(numba.get_num_threads())
    if "cv2" in sys.modules:
        cv2 = sys.modules["cv2"]
        cv2.setNumThreads(threads)
        settings.threads["opencv"] = int(cv2.getNumThreads())
    from threadpoolctl import threadpool_info, threadpool_limits

    _LIMITS.append(threadpool_limits(limits=threads))
    for pool in threadpool_info():
        settings.threads[pool["internal_api"]] = int(pool["num_threads"])
    settings.malloc = _configure_malloc()
    log.info("process settings: %s", settings.describe())
    signal_phase("opening its zenoh session")  # serve's next step; the health says what follows
    return settings


def _configure_malloc() -> dict[str, str]:
    name = ctypes.util.find_library("c")
    libc = ctypes.CDLL(name) if name else None
    mallopt = getattr(libc, "mallopt", None)
    out = {}
    for var, (param, value) in MALLOC.items():
        if var in os.environ:
            value = os.environ[var]
            shown = f"{int(value) >> 20} MB" if value.isdigit() and int(value) >= 1 << 20 else value
            out[var] = f"{shown} (environment)"
        elif mallopt is not None and mallopt(param, value) == 1:
            out[var] = f"{value >> 20} MB (mallopt)"
    return out


def freeze_startup_objects() -> None:
    """Collect what start-up left behind, then move every object alive (modules, models, codecs, caches) into the
    collector's permanent generation: a full pass over the ~150,000 objects a warmed service holds takes 30-70 ms,
    a pause of every frame queued behind it, and finds nothing to free among them. Called once a service has warmed
    up, before it serves (the zygote freezes before it forks, for the same reason and copy-on-write)."""
    gc.collect()
    gc.freeze()
