"""Where the real data sets live: one setting, ``TERRAIN_DATA`` (default ``../shared/data`` beside the repo)."""

from __future__ import annotations

import os
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parents[2]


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
