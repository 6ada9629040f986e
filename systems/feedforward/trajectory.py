"""Piecewise-polynomial link trajectories with analytic derivatives (DESIGN §5).

Rest-to-rest profiles p(s), s = (t − t0)/T ∈ [0, 1], p(0) = 0, p(1) = 1, with derivatives
of orders 1..r zero at both ends; held constant before and after the move. Their order of
continuity as functions of t on the whole real line is exactly r (the (r+1)-th derivative
jumps at the ends):

============  =================================================  ====================
profile       p(s)                                               smoothness (C^r)
============  =================================================  ====================
``quintic``   10s³ − 15s⁴ + 6s⁵                                  C² (s''' jumps)
``septic``    35s⁴ − 84s⁵ + 70s⁶ − 20s⁷   (default, §8)          C³ (s'''' jumps)
``nonic``     126s⁵ − 420s⁶ + 540s⁷ − 315s⁸ + 70s⁹               C⁴
============  =================================================  ====================

So the DESIGN's "septic … C⁴" is wrong: a septic rest-to-rest move is C³ (its 4th
derivative jumps by 840/T⁴ at both ends); use ``nonic`` where a continuous 4th derivative
is needed (§5 seed-mode u_r). ``evaluate(t, order)`` refuses orders above the smoothness.
"""

from __future__ import annotations

import math

import numpy as np

from ..errors import UserInputError

#: rest-to-rest profiles: (coefficients of p(s) in increasing powers, smoothness r)
PROFILES: dict[str, tuple[tuple[float, ...], int]] = {
    "quintic": ((0, 0, 0, 10, -15, 6), 2),
    "septic": ((0, 0, 0, 0, 35, -84, 70, -20), 3),
    "nonic": ((0, 0, 0, 0, 0, 126, -420, 540, -315, 70), 4),
}


def _profile(name: str) -> tuple[np.ndarray, int]:
    if name not in PROFILES:
        raise UserInputError(f"trajectory profile '{name}' is unknown; use one of {sorted(PROFILES)}")
    coeffs, r = PROFILES[name]
    return np.asarray(coeffs, dtype=float), r


def _derivative_table(c: np.ndarray, max_order: int) -> np.ndarray:
    """D[r, k] = coefficient of s^k in d^r p/ds^r (zero-padded), r = 0..max_order."""
    deg = len(c) - 1
    D = np.zeros((max_order + 1, deg + 1))
    cur = c.copy()
    for r in range(max_order + 1):
        D[r, :len(cur)] = cur
        cur = cur[1:] * np.arange(1, len(cur)) if len(cur) > 1 else np.zeros(1)
    return D


class PolynomialTrajectory:
    """Link-angle trajectory y_d(t) per joint: rest-to-rest polynomial segments (§5).

    Joint j has breaks b_0 < … < b_K and on [b_k, b_{k+1}] the value
    y_k + Δ_k p((t − b_k)/(b_{k+1} − b_k)); constant y_0 before b_0 and the final value
    after b_K. Use :meth:`rest_to_rest` or :meth:`through_waypoints` to build one.
    """

    def __init__(self, breaks, values, profile: str = "septic"):
        """breaks: per joint a 1-D increasing array; values: per joint the angles at the breaks."""
        coeffs, self._smooth = _profile(profile)
        self.profile = profile
        self.degree = len(coeffs) - 1
        self._D = _derivative_table(coeffs, self.degree)      # (deg+1, deg+1)
        self._breaks, self._y0, self._dy, self._inv_T = [], [], [], []
        if len(breaks) != len(values) or len(breaks) == 0:
            raise UserInputError("trajectory: need one breaks array and one values array per joint (>= 1 joint)")
        for j, (b, y) in enumerate(zip(breaks, values)):
            b = np.asarray(b, dtype=float).ravel()
            y = np.asarray(y, dtype=float).ravel()
            if len(b) < 2 or len(y) != len(b):
                raise UserInputError(f"trajectory joint {j + 1}: needs >= 2 breaks and one angle per break")
            if not (np.all(np.isfinite(b)) and np.all(np.isfinite(y))):
                raise UserInputError(f"trajectory joint {j + 1}: times and angles must be finite")
            if b[0] < 0:
                raise UserInputError(f"trajectory joint {j + 1}: start time {b[0]:g} s must be >= 0")
            if np.any(np.diff(b) <= 0):
                raise UserInputError(f"trajectory joint {j + 1}: times {b.tolist()} must be strictly increasing "
                                     "(every duration > 0)")
            self._breaks.append(b)
            self._y0.append(y[:-1])
            self._dy.append(np.diff(y))
            self._inv_T.append(1.0 / np.diff(b))

    # --- constructors ---------------------------------------------------------
    @classmethod
    def rest_to_rest(cls, start, amplitude, t_start=0.0, duration=1.0, profile: str = "septic"):
        """Rest-to-rest move of each joint from start by amplitude [rad], beginning at
        t_start [s] (>= 0) and lasting duration [s] (> 0); scalars broadcast over joints."""
        start, amplitude, t0, T = np.broadcast_arrays(*(np.atleast_1d(np.asarray(v, dtype=float))
                                                        for v in (start, amplitude, t_start, duration)))
        if start.ndim != 1:
            raise UserInputError("trajectory: start, amplitude, t_start, duration must be scalars or 1-D per joint")
        for j in range(len(start)):
            if not (T[j] > 0 and math.isfinite(T[j])):
                raise UserInputError(f"trajectory joint {j + 1}: duration {T[j]:g} s must be > 0")
            if not (t0[j] >= 0 and math.isfinite(t0[j])):
                raise UserInputError(f"trajectory joint {j + 1}: start time {t0[j]:g} s must be >= 0")
        return cls([(a, a + d) for a, d in zip(t0, T)],
                   [(s, s + a) for s, a in zip(start, amplitude)], profile)

    @classmethod
    def through_waypoints(cls, times, positions, profile: str = "septic"):
        """Point-to-point move through waypoints, at rest at each one (same profile per
        segment). times: (K+1,) increasing, >= 0; positions: (K+1, nj) angles [rad]."""
        times = np.asarray(times, dtype=float).ravel()
        positions = np.asarray(positions, dtype=float)
        if positions.ndim == 1:
            positions = positions[:, None]
        if positions.ndim != 2 or positions.shape[0] != len(times):
            raise UserInputError(f"trajectory waypoints: positions must be ({len(times)}, joints), one row per time; "
                                 f"got shape {positions.shape}")
        if len(times) < 2:
            raise UserInputError("trajectory waypoints: need at least 2 waypoint times")
        if np.any(np.diff(times) <= 0):
            raise UserInputError(f"trajectory waypoints: times {np.asarray(times, dtype=float).tolist()} must be "
                                 "strictly increasing")
        return cls([times] * positions.shape[1], list(positions.T), profile)

    # --- properties -----------------------------------------------------------
    @property
    def num_joints(self) -> int:
        return len(self._breaks)

    @property
    def smoothness(self) -> int:
        """Order r of continuity: derivatives up to r exist and are continuous everywhere."""
        return self._smooth

    @property
    def t_start(self) -> float:
        return float(min(b[0] for b in self._breaks))

    @property
    def t_end(self) -> float:
        return float(max(b[-1] for b in self._breaks))

    @property
    def joint_ends(self) -> tuple:
        """Per joint, the end [s] of its last segment that moves it (None: the joint does not move)."""
        return tuple(float(b[1:][dy != 0][-1]) if np.any(dy != 0) else None
                     for b, dy in zip(self._breaks, self._dy))

    @property
    def breaks(self) -> np.ndarray:
        """Sorted union of all joints' breaks (where some derivative of order > r jumps)."""
        return np.unique(np.concatenate(self._breaks))

    def positions_at_breaks(self, joint: int) -> tuple[np.ndarray, np.ndarray]:
        """(breaks, angles there) of one joint (0-based). Each segment's profile is monotonic, so
        the joint's extreme angles are among these."""
        return self._breaks[joint], np.append(self._y0[joint], self._y0[joint][-1] + self._dy[joint][-1])

    def peak_speed(self, joint: int) -> tuple[float, float]:
        """(max |y_d'| of one joint (0-based) [rad/s], the time of it [s]): each segment peaks where
        its profile's slope does, |Δ| max p' / T (at s = 1/2: p is symmetric about it)."""
        slope = float(np.polyval(self._D[1][::-1], 0.5))
        speeds = np.abs(self._dy[joint]) * self._inv_T[joint] * slope
        k = int(np.argmax(speeds))
        b = self._breaks[joint]
        return float(speeds[k]), float(0.5 * (b[k] + b[k + 1]))

    # --- evaluation -----------------------------------------------------------
    def evaluate(self, t, order: int = 0) -> np.ndarray:
        """y_d and its derivatives up to ``order`` at times t: array (order+1, len(t), nj)."""
        if isinstance(order, bool) or not float(order).is_integer() or order < 0:
            raise UserInputError(f"trajectory derivative order {order} must be an integer >= 0")
        if order > self._smooth:
            raise UserInputError(
                f"trajectory derivative order {int(order)} exceeds the '{self.profile}' profile's "
                f"smoothness C^{self._smooth}; use order <= {self._smooth} or a smoother profile "
                f"({', '.join(k for k, v in PROFILES.items() if v[1] >= order)})")
        return self.evaluate_piecewise(t, int(order))

    def evaluate_piecewise(self, t, order: int, side: str = "right") -> np.ndarray:
        """Like evaluate, but any order, one-sided at breaks (``side`` 'right' or 'left'):
        derivatives of the polynomial piece holding t. Shape (order+1, len(t), nj)."""
        t = np.atleast_1d(np.asarray(t, dtype=float)).ravel()
        out = np.zeros((order + 1, len(t), self.num_joints))
        D = self._D
        for j, b in enumerate(self._breaks):
            k = np.searchsorted(b, t, side=side) - 1
            before, after = k < 0, k >= len(b) - 1
            inside = ~(before | after)
            out[0, before, j] = self._y0[j][0]
            out[0, after, j] = self._y0[j][-1] + self._dy[j][-1]
            if not inside.any():
                continue
            ki = k[inside]
            invT = self._inv_T[j][ki]
            s = (t[inside] - b[ki]) * invT
            scale = self._dy[j][ki].copy()
            for r in range(min(order, self.degree) + 1):
                c = D[r]
                acc = np.full_like(s, c[-1])
                for coef in c[-2::-1]:
                    acc = acc * s + coef
                out[r, inside, j] = scale * acc + (self._y0[j][ki] if r == 0 else 0.0)
                scale = scale * invT
        return out


def rest_to_rest(start, amplitude, t_start=0.0, duration=1.0, profile: str = "septic") -> PolynomialTrajectory:
    """Shorthand for :meth:`PolynomialTrajectory.rest_to_rest`."""
    return PolynomialTrajectory.rest_to_rest(start, amplitude, t_start, duration, profile)


def through_waypoints(times, positions, profile: str = "septic") -> PolynomialTrajectory:
    """Shorthand for :meth:`PolynomialTrajectory.through_waypoints`."""
    return PolynomialTrajectory.through_waypoints(times, positions, profile)


def flagship_move(profile: str = "septic") -> PolynomialTrajectory:
    """§8 flagship: joint 1 by 1 rad, joint 2 by 0.5 rad, from rest at 0, t = 0.1 … 1.1 s."""
    return rest_to_rest([0.0, 0.0], [1.0, 0.5], 0.1, 1.0, profile)
