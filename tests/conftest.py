"""Shared fixtures: the real data sets (skipped with a reason where absent) and the committed crops."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
from hypothesis import settings

from services.runtime.numerics import cap_numpy_simd
from services.runtime.paths import data_root

# numpy at AVX2, as `terrain` runs it (the committed recordings are its bytes): before anything imports numpy (none of
# the imports above does)
cap_numpy_simd()

# CI is deterministic: the same examples every run (HYPOTHESIS_PROFILE=thorough hunts with many random ones)
settings.register_profile("ci", derandomize=True, deadline=None, print_blob=True)
settings.register_profile("thorough", max_examples=1000, deadline=None, print_blob=True)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))

TEST_DATA = Path(__file__).parent / "data"

# nine services share two cores: keep BLAS single-threaded in tests too
os.environ.setdefault("OMP_NUM_THREADS", "1")


@pytest.fixture
def real_data():
    """Return a function ``real_data("marsscapes") -> Path`` that skips the test if the set is absent."""

    def get(name: str) -> Path:
        path = data_root() / name
        if not path.is_dir():
            pytest.skip(f"real data set {name!r} not at {path} (set TERRAIN_DATA)")
        return path

    return get


@pytest.fixture
def test_data() -> Path:
    """The small real crops committed under ``tests/data/``."""
    return TEST_DATA
