"""The rows of ``timing.candidates`` checked on their own (DESIGN §9): light, for the
configuration's parse, which must not import the design's scipy modules."""

from __future__ import annotations

import math

import numpy as np

from ..errors import UserInputError


def candidate_rows(entries) -> list[tuple[float, int]]:
    """[[T_s, N], …] checked row by row (a finite T_s > 0 [s], an integer N >= 1) → [(T_s, N)]."""
    if isinstance(entries, (str, bytes)) or not hasattr(entries, "__len__") or len(entries) == 0:
        raise UserInputError(f"timing.candidates = {_plain(entries)!r}: must be a non-empty list of [sub-period s, N]")
    rows = []
    for k, e in enumerate(entries):
        if isinstance(e, (str, bytes)) or not hasattr(e, "__len__") or len(e) != 2:
            raise UserInputError(f"timing.candidates[{k}] = {_plain(e)!r}: must be [sub-period s, N]")
        Ts, Nk = e
        if isinstance(Ts, bool) or not isinstance(Ts, (int, float, np.number)) or not (math.isfinite(Ts) and Ts > 0):
            raise UserInputError(f"timing.candidates[{k}] sub-period = {_plain(Ts)!r}: must be a finite number > 0 [s]")
        if (isinstance(Nk, bool) or not isinstance(Nk, (int, float, np.number)) or not float(Nk).is_integer()
                or Nk < 1):
            raise UserInputError(f"timing.candidates[{k}] N = {_plain(Nk)!r}: must be an integer >= 1")
        rows.append((float(Ts), int(Nk)))
    return rows


def _plain(value):
    """Tuples as lists and numpy scalars as Python numbers, for messages."""
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    return value.item() if isinstance(value, np.generic) else value
