"""numpy's SIMD ceiling held at AVX2, so what numpy computes is the same bits on AVX2 and AVX-512 machines.

numpy picks its vector loops when it is imported, by what the CPU has: on a machine with AVX-512 (``X86_V4`` and
beyond, as this project's AMD EPYC ``znver5`` machines) its vectorised maths (``sin``, ``exp`` and the like) can
round otherwise in the last bit than on an AVX2-only one. The bundled traverse is rendered by numpy, and ``terrain
synth`` promises its recording byte for byte: on an AVX-512 machine 57 of the first two frames' 895 messages came
out different (wheel IMU values, two depth pixels) until numpy was held at AVX2, where they are identical.
``NPY_DISABLE_CPU_FEATURES`` is read once, when numpy is imported, so :func:`cap_numpy_simd` must run before
anything imports numpy: the ``terrain`` command line calls it first (every service it starts inherits the setting),
and so do the tests' conftest.

The numba kernels are not held: those built with ``fastmath`` (the MoG evaluation) may round differently on
another CPU, which is why ``terrain regress`` compares the learner's models within a relative tolerance across
machines (:data:`services.commands.results.regress.MODEL_RTOL`).
"""

from __future__ import annotations

import os
import sys

NUMPY_SIMD_ENV = "NPY_DISABLE_CPU_FEATURES"
"""numpy's own variable: the dispatch targets it must not use (read when numpy is imported)."""
NUMPY_ABOVE_AVX2 = "X86_V4 AVX512_SKX AVX512_CLX AVX512_CNL AVX512_ICL AVX512_SPR"
"""numpy's dispatch targets above AVX2: the x86-64-v4 group of numpy >= 2.4 and the AVX-512 names before it
(numpy skips a name it does not dispatch to, so one list serves both)."""


def cap_numpy_simd() -> bool:
    """Hold numpy at AVX2 (:data:`NUMPY_ABOVE_AVX2`) unless the environment already says otherwise.

    Returns
    -------
    bool
        Whether numpy runs with the cap: False when the environment sets ``NPY_DISABLE_CPU_FEATURES`` otherwise
        (``NPY_DISABLE_CPU_FEATURES=`` runs numpy at full width), or numpy was imported before it was set.
    """
    if "numpy" in sys.modules:
        return os.environ.get(NUMPY_SIMD_ENV) == NUMPY_ABOVE_AVX2
    os.environ.setdefault(NUMPY_SIMD_ENV, NUMPY_ABOVE_AVX2)
    return os.environ[NUMPY_SIMD_ENV] == NUMPY_ABOVE_AVX2


def kernel_cpu() -> str:
    """The CPU the numba kernels are compiled for: ``NUMBA_CPU_NAME`` when set, else LLVM's name of this host's
    (``znver4``, ``haswell``, ``skylake-avx512``). Results whose kernels ran for another CPU may differ in the last
    bits, so a regression baseline records it."""
    from llvmlite import binding

    return os.environ.get("NUMBA_CPU_NAME") or binding.get_host_cpu_name()
