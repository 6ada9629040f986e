"""numpy's and scipy's OpenBLAS, asked and told through their own C functions (``ctypes``).

numpy's and scipy's wheels each bundle an OpenBLAS (``numpy.libs`` / ``scipy.libs`` on Linux,
``.dylibs`` inside the package on macOS; numpy ≥ 2 and scipy as ``libscipy_openblas*``, numpy 1.26
as ``libopenblas64_*``), each with its own thread pool. Elsewhere (another BLAS, other symbol
names) every function here answers None or does nothing.

- ``blas_kernel``: the kernel numpy's OpenBLAS runs on this CPU ('SkylakeX', 'Haswell' …); the
  closed loop's figures depend on it in the third digit (DESIGN §7.4).
- ``one_blas_thread``: one thread in both pools inside the block, the counts before it restored
  after the last block open in the process has closed (the counts are process-wide: another
  Python thread's BLAS calls meanwhile run on one thread too). The designs' calls (mostly
  scipy's: Riccati equations, matrix exponentials) wake the pools' worker threads, which then
  spin on the core the simulation needs (DESIGN §7.4, "One BLAS thread in the command"). The
  command line sets OPENBLAS_NUM_THREADS = 1 before numpy loads; a Python process (the API, a
  notebook) goes through this block in ``build_scenario`` and ``runner.simulate_config`` instead
  (the designs are cached: a build's are a later run's), so that both give
  the same figures (a 7-joint arm's designs differ in their last bits with the thread count).
  Where the user set OPENBLAS_NUM_THREADS, the block leaves the count to it, as the command does.
"""

from __future__ import annotations

import contextlib
import ctypes
import functools
import glob
import os
import threading
from pathlib import Path

#: the C names of the functions, newest build first (scipy-openblas, numpy 1.26's ILP64 build, plain)
_SYMBOLS = {
    "corename": ("scipy_openblas_get_corename64_", "scipy_openblas_get_corename", "openblas_get_corename64_",
                 "openblas_get_corename"),
    "get_threads": ("scipy_openblas_get_num_threads64_", "scipy_openblas_get_num_threads",
                    "openblas_get_num_threads64_", "openblas_get_num_threads"),
    "set_threads": ("scipy_openblas_set_num_threads64_", "scipy_openblas_set_num_threads",
                    "openblas_set_num_threads64_", "openblas_set_num_threads"),
}
#: the bundled libraries' file names
_PATTERNS = ("libscipy_openblas*.so*", "libopenblas*.so*", "libscipy_openblas*.dylib", "libopenblas*.dylib")


def _libraries(package: str) -> list[str]:
    """The OpenBLAS files ``package`` (numpy or scipy) bundles, if it is installed."""
    try:
        module = __import__(package)
    except ImportError:
        return []
    root = Path(module.__file__).resolve().parent
    return sorted({path for folder in (root.parent / f"{package}.libs", root / ".dylibs") for pattern in _PATTERNS
                   for path in glob.glob(str(folder / pattern))})


@functools.lru_cache(maxsize=None)
def _function(name: str, package: str = "numpy"):
    """``package``'s OpenBLAS function ``name`` (a key of ``_SYMBOLS``), or None."""
    for lib in _libraries(package):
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


def blas_threads(package: str = "numpy") -> int | None:
    """How many threads ``package``'s (numpy's or scipy's) OpenBLAS runs, or None where it cannot be asked."""
    function = _function("get_threads", package)
    return None if function is None else int(function())


_lock = threading.Lock()
_open = [0]                  # blocks open in the process
_saved: dict = {}            # package → its count before the first block


@contextlib.contextmanager
def one_blas_thread():
    """One thread in numpy's and scipy's OpenBLAS inside the block (module doc)."""
    if "OPENBLAS_NUM_THREADS" in os.environ:      # the user's (or the command's) choice
        yield
        return
    with _lock:
        if _open[0] == 0:
            for package in ("numpy", "scipy"):
                get, put = _function("get_threads", package), _function("set_threads", package)
                if get is not None and put is not None:
                    _saved[package] = (put, int(get()))
                    put(ctypes.c_int(1))
        _open[0] += 1
    try:
        yield
    finally:
        with _lock:
            _open[0] -= 1
            if _open[0] == 0:
                for put, count in _saved.values():
                    put(ctypes.c_int(count))
                _saved.clear()
