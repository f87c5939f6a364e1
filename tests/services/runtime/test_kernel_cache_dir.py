"""The kernels' cache check with ``NUMBA_CACHE_DIR``: it looks where numba itself writes (a real compile in a
process of its own, whose numba reads the variable at import)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from services.runtime.kernel_cache import _cached, cache_folder

KERNEL_SOURCE = """
import numba


@numba.njit(cache=True)
def twice(x):
    return 2 * x
"""


def test_with_numba_cache_dir_the_check_finds_the_kernels_numba_compiled_there(tmp_path, monkeypatch):
    source = tmp_path / "src" / "dir_kernels.py"
    source.parent.mkdir()
    source.write_text(KERNEL_SOURCE)
    cache = tmp_path / "cache"
    monkeypatch.syspath_prepend(str(source.parent))
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(cache))
    assert not _cached("dir_kernels")
    code = "import dir_kernels; assert dir_kernels.twice(2) == 4"
    env = {"NUMBA_CACHE_DIR": str(cache), "PYTHONPATH": str(source.parent), "PATH": "/usr/bin:/bin"}
    subprocess.run([sys.executable, "-c", code], env=env, check=True, timeout=120)
    assert _cached("dir_kernels")
    assert not list(source.parent.glob("__pycache__/*.nbi"))  # nothing beside the source: all under the variable's
    written = {p.parent for p in cache.rglob("dir_kernels.twice-*.nbi")}
    assert written == {cache_folder(source)}


def test_the_cache_folder_is_numbas_own(monkeypatch):
    from numba.core.caching import _CacheLocator

    source, root = Path(__file__), Path("/tmp/some numba cache")
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(root))
    assert cache_folder(source) == root / _CacheLocator.get_suitable_cache_subpath(str(source))
    monkeypatch.delenv("NUMBA_CACHE_DIR")
    assert cache_folder(source) == source.parent / "__pycache__"
