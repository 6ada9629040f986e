"""numpy's OpenBLAS, asked and told through its own C functions (``ctypes``, the standard library).

Found where numpy ships it (the scipy-openblas build of numpy's wheels: ``numpy.libs`` on Linux,
``numpy/.dylibs`` on macOS); elsewhere (another BLAS, a build without these symbols) every
function here answers None or does nothing.

- ``blas_kernel``: the kernel OpenBLAS runs on this CPU ('SkylakeX', 'Haswell' …); the closed
  loop's figures depend on it in the third digit (DESIGN §7.4).
- ``one_blas_thread``: one BLAS thread inside the block, the caller's count restored after it.
  The designs' small BLAS calls wake OpenBLAS's worker threads, which then spin on the core the
  simulation needs (DESIGN §7.4, "One BLAS thread in the command"). The command line sets
  OPENBLAS_NUM_THREADS = 1 before numpy loads; a Python process (the API, a notebook) keeps its own
  count, so the build and the run of ``runner.simulate_config`` go through this block instead.
"""

from __future__ import annotations

import contextlib
import ctypes
import functools
import glob
from pathlib import Path

#: the C names of the functions, newest build first (numpy ≥ 2's scipy-openblas64, then older builds)
_SYMBOLS = {
    "corename": ("scipy_openblas_get_corename64_", "scipy_openblas_get_corename", "openblas_get_corename"),
    "get_threads": ("scipy_openblas_get_num_threads64_", "scipy_openblas_get_num_threads",
                    "openblas_get_num_threads"),
    "set_threads": ("scipy_openblas_set_num_threads64_", "scipy_openblas_set_num_threads",
                    "openblas_set_num_threads"),
}


@functools.lru_cache(maxsize=None)
def _function(name: str):
    """numpy's OpenBLAS function ``name`` (a key of ``_SYMBOLS``), or None."""
    import numpy as np

    root = Path(np.__file__).resolve().parent
    candidates = sorted(glob.glob(str(root.parent / "numpy.libs" / "libscipy_openblas*.so*"))
                        + glob.glob(str(root / ".dylibs" / "libscipy_openblas*.dylib")))
    for lib in candidates:
        try:
            handle = ctypes.CDLL(lib)
        except OSError:
            continue
        for symbol in _SYMBOLS[name]:
            function = getattr(handle, symbol, None)
            if function is not None:
                return function
    return None


def blas_kernel() -> str | None:
    """The OpenBLAS kernel numpy runs on this CPU (the environment variable OPENBLAS_CORETYPE
    forces one), or None where it cannot be asked."""
    function = _function("corename")
    if function is None:
        return None
    function.restype = ctypes.c_char_p
    name = function()
    return name.decode() if name else None


def blas_threads() -> int | None:
    """How many threads numpy's OpenBLAS runs, or None where it cannot be asked."""
    function = _function("get_threads")
    return None if function is None else int(function())


@contextlib.contextmanager
def one_blas_thread():
    """One OpenBLAS thread inside the block; the count before it restored after (module doc)."""
    get, put = _function("get_threads"), _function("set_threads")
    before = None if get is None or put is None else int(get())
    if before is None or before == 1:
        yield
        return
    put(ctypes.c_int(1))
    try:
        yield
    finally:
        put(ctypes.c_int(before))
