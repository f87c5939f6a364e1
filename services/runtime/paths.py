"""Where things live: the repository, its bundled traverse and results, the real data sets (one setting,
``TERRAIN_DATA``, default ``../shared/data`` beside the repository) and the work folder for caches."""

from __future__ import annotations

import os
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parents[2]
BUNDLED_TRAVERSE = REPO_ROOT / "recordings" / "beach.mcap"
"""The bundled beach traverse: the demo's input, the benchmark's and the regression's."""
RESULTS_DIR = REPO_ROOT / "results"
"""Where ``terrain demo`` and ``terrain up`` write their recordings, Rerun files and logs."""


def data_root() -> Path:
    """The folder holding ``marsscapes/``, ``ai4mars_msl_gold256/``, ``mer_pds/``, ``middlebury_cones/``.

    ``$TERRAIN_DATA`` if set, else ``../shared/data`` relative to the repository root.
    """
    env = os.environ.get("TERRAIN_DATA")
    return Path(env).expanduser().resolve() if env else (REPO_ROOT.parent / "shared" / "data").resolve()


def data_set(name: str) -> Path:
    """Path of data set ``name`` under :func:`data_root`; raises ``FileNotFoundError`` saying where it looked."""
    path = data_root() / name
    if not path.is_dir():
        raise FileNotFoundError(f"data set {name!r} not found at {path} (set TERRAIN_DATA to the folder that holds it)")
    return path


def work_dir() -> Path:
    """Writable folder inside the clone for caches and outputs (``../shared`` is read-only in CI)."""
    path = REPO_ROOT / ".terrain-work"
    path.mkdir(exist_ok=True)
    return path
