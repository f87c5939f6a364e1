"""Tests of services.runtime.process: a process limits its own thread pools and malloc, whatever its environment."""

from __future__ import annotations

import json
import os
import subprocess
import sys

_PROBE = """
import json, cv2, numpy, numba
from threadpoolctl import threadpool_info
from services.runtime.process import configure_process
settings = configure_process()
print(json.dumps({"pools": [p["num_threads"] for p in threadpool_info()], "cv2": cv2.getNumThreads(),
                  "numba": numba.get_num_threads(), "malloc": settings.malloc, "line": settings.describe()}))
"""


def _probe(**env: str) -> dict:
    clean = {k: v for k, v in os.environ.items() if not k.startswith(("OMP_", "OPENBLAS_", "MALLOC_", "NUMBA_"))}
    out = subprocess.run(
        [sys.executable, "-c", _PROBE], env={**clean, **env}, capture_output=True, text=True, check=True, timeout=120
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_a_process_started_without_the_makefiles_variables_runs_one_thread_per_pool_and_a_warm_heap():
    got = _probe(OMP_NUM_THREADS="2", NUMBA_NUM_THREADS="2")
    assert got["pools"] and set(got["pools"]) == {1}
    assert got["cv2"] == 1 and got["numba"] == 1
    assert got["malloc"] == {
        "MALLOC_TRIM_THRESHOLD_": "256 MB (mallopt)",
        "MALLOC_TOP_PAD_": "64 MB (mallopt)",
        "MALLOC_MMAP_THRESHOLD_": "64 MB (mallopt)",
    }
    assert got["line"].startswith("threads per pool: numba 1, opencv 1")


def test_malloc_settings_from_the_environment_are_kept_and_said_so():
    got = _probe(MALLOC_TOP_PAD_="2097152", MALLOC_MMAP_THRESHOLD_="4096")
    assert got["malloc"]["MALLOC_TOP_PAD_"] == "2 MB (environment)"
    assert got["malloc"]["MALLOC_MMAP_THRESHOLD_"] == "4096 (environment)"
    assert got["malloc"]["MALLOC_TRIM_THRESHOLD_"] == "256 MB (mallopt)"


def test_the_objects_alive_at_the_start_leave_the_collectors_passes():
    """What a warmed service holds goes into the permanent generation (no full pass walks it again); what it makes
    afterwards is collected as before."""
    import gc

    from services.runtime.process import freeze_startup_objects

    try:
        kept = [[i] for i in range(1000)]
        freeze_startup_objects()
        frozen = gc.get_freeze_count()
        assert frozen >= len(kept) and all(gc.is_tracked(x) for x in kept[:3])
        cycle: list = []
        cycle.append(cycle)
        del cycle
        assert gc.collect() >= 1 and gc.get_freeze_count() == frozen  # a later cycle is still found and freed
    finally:
        gc.unfreeze()
