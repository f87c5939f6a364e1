"""numpy held at AVX2 for the same bits on every x86-64 machine; the CPU a baseline's kernels were compiled for."""

from __future__ import annotations

import os
import subprocess
import sys

from services.runtime.numerics import NUMPY_ABOVE_AVX2, NUMPY_SIMD_ENV, cap_numpy_simd
from services.runtime.paths import REPO_ROOT

PROBE = """
import os, sys
from services.runtime.numerics import cap_numpy_simd
capped = cap_numpy_simd()
import numpy
from numpy._core._multiarray_umath import __cpu_features__ as cpu
above = [name for name in ("X86_V4", "AVX512_SKX", "AVX512_ICL", "AVX512_SPR") if cpu.get(name)]
print(capped, os.environ.get("NPY_DISABLE_CPU_FEATURES"), above)
"""


def _probe(env: dict[str, str], code: str = PROBE) -> str:
    done = subprocess.run(
        [sys.executable, "-c", code], env={**env, "PYTHONPATH": str(REPO_ROOT)}, capture_output=True, text=True
    )
    assert done.returncode == 0, done.stderr
    return done.stdout.strip()


def _without_the_variable() -> dict[str, str]:
    return {k: v for k, v in os.environ.items() if k != NUMPY_SIMD_ENV}


def test_a_fresh_process_runs_numpy_with_no_dispatch_target_above_avx2():
    assert _probe(_without_the_variable()) == f"True {NUMPY_ABOVE_AVX2} []"


def test_the_environment_wins_and_is_reported_as_not_the_cap():
    out = _probe({**_without_the_variable(), NUMPY_SIMD_ENV: ""})
    assert out.startswith("False  [")


def test_numpy_imported_first_is_reported_as_it_is():
    code = "import numpy\nfrom services.runtime.numerics import cap_numpy_simd\nprint(cap_numpy_simd())"
    assert _probe(_without_the_variable(), code) == "False"
    # this test process: the conftest capped numpy before it was imported
    assert cap_numpy_simd() and os.environ[NUMPY_SIMD_ENV] == NUMPY_ABOVE_AVX2


def test_the_command_line_caps_numpy_before_any_command_runs():
    code = (
        "import os\nfrom services.cli import main\ntry:\n    main(['regress', '--help'])\nexcept SystemExit:\n"
        "    pass\nimport sys\nprint(os.environ.get('NPY_DISABLE_CPU_FEATURES'), 'numpy' in sys.modules)"
    )
    assert _probe(_without_the_variable(), code).endswith(f"{NUMPY_ABOVE_AVX2} False")


def test_kernel_cpu_is_llvms_host_name_unless_numba_is_told_another():
    code = "from services.runtime.numerics import kernel_cpu\nprint(kernel_cpu())"
    host = _probe({}, "from llvmlite import binding\nprint(binding.get_host_cpu_name())")
    assert host and _probe({k: v for k, v in os.environ.items() if k != "NUMBA_CPU_NAME"}, code) == host
    assert _probe({**os.environ, "NUMBA_CPU_NAME": "haswell"}, code) == "haswell"
