"""The numba kernels compiled once, before the services start, instead of in every service at once.

Each kernel is ``cache=True``: numba stores the machine code beside its source (``__pycache__/*.nbi``, ``*.nbc``) and
a later process loads it in milliseconds. Nothing has compiled them in a fresh clone, and nine services starting
together would each compile the same kernels on two cores (a cold ``make demo`` waited ~30 s for them). The
supervisor compiles them here first, in one process, when their cache is missing; ``make``'s install step does it
too (``python -m services.runtime.kernel_cache``).
"""

from __future__ import annotations

import hashlib
import importlib.util
import logging
import os
import re
import time
from pathlib import Path

__all__ = ["KERNEL_MODULES", "compile_kernels", "compile_kernels_once", "kernels_cached"]

log = logging.getLogger(__name__)

KERNEL_MODULES: tuple[str, ...] = (
    "pipeline.features.kernels",
    "pipeline.features.ground_kernels",
    "pipeline.features.eigh3",
    "pipeline.classify.mog_kernel",
    "pipeline.proprio.softmax_kernel",
)
"""The modules whose ``@numba.njit(cache=True)`` kernels the services run."""
_KERNEL = re.compile(r"^@numba\.njit\(.*cache=True.*\)\s*\ndef (\w+)\(", re.MULTILINE)


def cache_folder(source: Path) -> Path:
    """The folder numba caches the kernels of ``source`` in: ``__pycache__`` beside it, or with ``NUMBA_CACHE_DIR``
    set, the folder numba names in it (``numba.core.caching._CacheLocator.get_suitable_cache_subpath``: the source
    folder's name and the SHA-1 of its absolute path), so that the check below needs no numba import."""
    root = os.environ.get("NUMBA_CACHE_DIR")
    if not root:
        return source.parent / "__pycache__"
    folder = os.path.dirname(os.path.abspath(source))
    return Path(root) / f"{os.path.split(folder)[-1]}_{hashlib.sha1(folder.encode()).hexdigest()}"


def _cached(module: str) -> bool:
    """Whether every cached kernel of ``module`` has an index in numba's cache (:func:`cache_folder`)."""
    origin = Path(importlib.util.find_spec(module).origin)  # type: ignore[union-attr, arg-type]
    names = _KERNEL.findall(origin.read_text())
    cache = cache_folder(origin)
    return all(any(cache.glob(f"{origin.stem}.{name}-*.nbi")) for name in names)


def kernels_cached() -> bool:
    """Whether every kernel of :data:`KERNEL_MODULES` has been compiled into numba's cache, beside the sources or
    under ``NUMBA_CACHE_DIR`` (a source edited since is recompiled by the first process that runs it; numba checks
    the source's time stamp)."""
    return all(_cached(m) for m in KERNEL_MODULES)


def compile_kernels() -> float:
    """Compile (or load) every kernel for the dtypes the stages use; returns the seconds it took."""
    from pipeline.classify import mog_kernel  # numba only when there is something to compile
    from pipeline.features import kernels
    from pipeline.proprio import softmax_kernel

    t0 = time.perf_counter()
    kernels.warm_up()
    mog_kernel.warm_up()
    softmax_kernel.warm_up()
    return time.perf_counter() - t0


def compile_kernels_once() -> float | None:
    """:func:`compile_kernels` when their cache is missing (a fresh clone's first run); the seconds it took, or None
    when every kernel was cached already."""
    if kernels_cached():
        return None
    seconds = compile_kernels()
    log.info("compiled the numba kernels in %.1f s: every service loads them from the cache", seconds)
    return seconds


if __name__ == "__main__":  # make's install step
    took = compile_kernels_once()
    print("numba kernels: " + ("cached already" if took is None else f"compiled in {took:.1f} s"))
