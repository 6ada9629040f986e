"""A per-process cache of design computations keyed on their inputs (DESIGN §7.4).

A sweep or a Monte Carlo run builds one diagram per combination, and most combinations share
their designs (a sweep over the disturbance or the friction of the plant leaves the controllers'
model alone): pole placement, the model-compensation tables, the reference table, Riccati and
Kalman designs cost 0.3–0.5 s per build. ``memoize`` keeps the results of a design function per
process for inputs equal value for value: numpy arrays by dtype, shape and a SHA-256 digest of
their bytes (a key holds no copy of the array), numbers and strings as they are, tuples, lists,
dicts, dataclasses and plain objects (``__dict__``) field by field, bound methods by their
function and object. An input it cannot key (e.g. a Drake system)
bypasses the cache. Cached results are shared between callers: the numpy arrays they hold are
made read-only, so that a caller that would modify one fails instead of changing another run's
design; the warnings the design gave are given again on every hit. It keeps at most
``MAX_ENTRIES`` results per function and ``MAX_BYTES`` of arrays in all, dropping the least
recently used. ``clear()`` empties the cache; ``MULTIRATE_ARM_DESIGN_CACHE=0`` turns it off.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import inspect
import os
import warnings
from collections import OrderedDict

import numpy as np

#: designs kept per function (least recently used dropped first)
MAX_ENTRIES = 32
#: bytes of numpy arrays all cached results may hold together (least recently used dropped first,
#: across functions): a design's tables grow with t_final / T_s (measured: 17 MB of cached results
#: for a 60 s flagship at T_s = 2 ms, 233 MB after 8 builds of different 60 s designs at 1 and 2 ms),
#: so MAX_ENTRIES alone would let a sweep of long runs keep about a gigabyte
MAX_BYTES = 256 * 2**20

_caches: list[OrderedDict] = []
_stats = {"hits": 0, "misses": 0, "bypassed": 0}
#: every cached result, least recently used first: (cache index, key) → its arrays' bytes
_usage: OrderedDict = OrderedDict()
_held = [0]


class _Unkeyable(Exception):
    pass


def _key(value, depth: int = 0):
    if depth > 12:
        raise _Unkeyable
    if value is None or isinstance(value, (bool, int, float, complex, str, bytes)):
        return (type(value).__name__, value)
    if isinstance(value, np.generic):
        return ("np", value.dtype.str, value.item())
    if isinstance(value, np.ndarray):
        if value.dtype == object:
            raise _Unkeyable
        # a digest of the bytes, not the bytes: a key holding every table it was made from (the
        # trajectory sampled at each T_s, ...) kept 22 MB alive for a 60 s flagship
        return ("nd", value.dtype.str, value.shape,
                hashlib.sha256(np.ascontiguousarray(value).reshape(-1).view(np.uint8)).digest())
    if isinstance(value, (tuple, list)):
        return (type(value).__name__, tuple(_key(v, depth + 1) for v in value))
    if isinstance(value, dict):
        return ("dict", tuple(sorted((repr(k), _key(v, depth + 1)) for k, v in value.items())))
    if callable(value) and hasattr(value, "__self__") and hasattr(value, "__func__"):
        return ("method", value.__func__.__qualname__, _key(value.__self__, depth + 1))
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return (type(value).__qualname__,
                tuple((f.name, _key(getattr(value, f.name), depth + 1)) for f in dataclasses.fields(value)))
    if type(value).__module__.startswith("multirate_arm.") and hasattr(value, "__dict__"):
        return (type(value).__qualname__, tuple((k, _key(v, depth + 1)) for k, v in sorted(vars(value).items())))
    raise _Unkeyable


def _freeze(value, seen: set, depth: int = 0) -> int:
    """Make the numpy arrays of a cached result read-only (in place); returns their bytes (each
    array once)."""
    if depth > 6 or id(value) in seen:
        return 0
    seen.add(id(value))
    if isinstance(value, np.ndarray):
        value.flags.writeable = False
        return value.nbytes
    if isinstance(value, (tuple, list)):
        return sum(_freeze(v, seen, depth + 1) for v in value)
    if hasattr(value, "__dict__") and type(value).__module__.startswith("multirate_arm."):
        return sum(_freeze(v, seen, depth + 1) for v in vars(value).values())
    return 0


def _forget(slot) -> None:
    """Drop the cached result ``slot`` = (cache index, key)."""
    index, key = slot
    _caches[index].pop(key, None)
    _held[0] -= _usage.pop(slot)


def enabled() -> bool:
    return os.environ.get("MULTIRATE_ARM_DESIGN_CACHE", "1") != "0"


#: appended to the docstring of every cached function (what a caller of it must know)
CACHED_NOTE = ("Cached per process on the value of the arguments (``design_cache.memoize``): the arrays "
               "returned are read-only and shared with later calls; ``.copy()`` one to change it.")


def memoize(function):
    """``function`` with its results cached per process on the value of its arguments; its
    docstring says so (``CACHED_NOTE``)."""
    cache: OrderedDict = OrderedDict()
    index = len(_caches)
    _caches.append(cache)

    @functools.wraps(function)
    def cached(*args, **kwargs):
        if not enabled():
            return function(*args, **kwargs)
        try:
            key = (_key(args), _key(sorted(kwargs.items())))
        except _Unkeyable:
            _stats["bypassed"] += 1
            return function(*args, **kwargs)
        if key in cache:
            cache.move_to_end(key)
            _usage.move_to_end((index, key))
            _stats["hits"] += 1
            result, caught = cache[key]
            for w in caught:   # the warnings of the design, as the first call gave them
                warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
            return result
        _stats["misses"] += 1
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            result = function(*args, **kwargs)
        for w in caught:
            warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
        size = _freeze(result, set())
        if size > MAX_BYTES:      # larger than the whole budget: given, not kept
            return result
        cache[key] = (result, list(caught))
        _usage[(index, key)] = size
        _held[0] += size
        if len(cache) > MAX_ENTRIES:
            _forget((index, next(iter(cache))))
        while _held[0] > MAX_BYTES:
            _forget(next(iter(_usage)))
        return result

    cached.uncached = function
    doc = inspect.cleandoc(function.__doc__ or "")     # its first line unindented, the rest dedented
    cached.__doc__ = f"{doc}\n\n{CACHED_NOTE}" if doc else CACHED_NOTE
    return cached


def clear() -> None:
    for cache in _caches:
        cache.clear()
    _usage.clear()
    _held[0] = 0


def held_bytes() -> int:
    """Bytes of numpy arrays the cached results hold (at most ``MAX_BYTES``)."""
    return _held[0]


def statistics() -> dict:
    """Hits, misses and bypassed calls since the process started (for the benchmark)."""
    return dict(_stats)
