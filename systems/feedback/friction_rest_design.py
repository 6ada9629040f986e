"""The friction-law rest design (DESIGN §7.5): plain numpy, used by the observer and the servo.

A held motor does not behave like the linear model with one fixed damping. Near zero velocity
the tanh-smoothed Coulomb law F(v) = F_C tanh(v/ε) has the slope F_C sech²(v/ε)/ε, about 1000
times the viscous damping at v = 0 and nothing once the feedback breaks the motor free. So the
rest design predicts through the friction law itself and schedules its gains on the slope the
estimate sits at:

* prediction over one T_s (RK4, ``substeps`` steps, u and d̂ held):
  ẋ = A x + B (u − DmC ∘ tanh(φ'/ε)) + E (−DrC ∘ tanh(q'/ε)) + E_d d̂,
  with (A, B, E) the §3 free model (viscous dampings only) and E_d the disturbance's input;
* joint i's slope s_i = max(sech²(φ̂_i'/ε), sech²(q̂_i'/ε)) ∈ (0, 1] (held when either side is
  held), rounded to the nearest point of ``grid``; the Kalman observer gain L and the LQR gains
  (K_x, K_v) are those designed on the linear model with the dampings D + s_i DC_i/ε on both
  sides of joint i at that grid point (``design_at``), memoized. Per-side slopes were tried:
  joint 2 then recovered from the disturbance step at rest in 0.38 s at T_s = 4 ms (0.18 s with
  the joint's larger slope), and the grid had 5^(2 n_j) points instead of 5^n_j.

Frozen at any grid point the loop is an LQG design on its own model, stable by construction;
the spectral radii of those frozen loops are its certificate (``controllers.frozen_slope_radii``).
"""

from __future__ import annotations

import itertools
from typing import Callable

import numpy as np

#: the Coulomb slopes sech²(v/ε) at which the rest gains are designed (0: free, 1: stuck)
SLOPE_GRID = (0.0, 0.02, 0.1, 0.3, 1.0)
#: RK4 steps per T_s of the friction-law prediction
PREDICTION_SUBSTEPS = 4


def coulomb_slopes(velocities, eps: float) -> np.ndarray:
    """sech²(v/ε): the tanh law's slope at v as a fraction of its slope at 0."""
    a = np.minimum(np.abs(np.asarray(velocities, float)) / eps, 50.0)
    return 1.0 / np.cosh(a) ** 2


def nearest_grid_point(slopes, grid=SLOPE_GRID) -> tuple:
    """Each slope replaced by the nearest point of ``grid`` (a tuple, usable as a cache key)."""
    g = np.asarray(grid, float)
    return tuple(float(g[np.argmin(np.abs(g - s))]) for s in np.ravel(slopes))


def friction_law_prediction(A, B, E, E_d, DmC, DrC, eps: float, period: float, x, u, d,
                            substeps: int = PREDICTION_SUBSTEPS) -> np.ndarray:
    """x(T_s) from x(0) under the module's friction law with u and d held (RK4)."""
    nj = np.asarray(DmC).size
    force = B @ u + E_d @ d

    def rate(z):
        return (A @ z + force - B @ (DmC * np.tanh(z[2 * nj:3 * nj] / eps))
                - E @ (DrC * np.tanh(z[3 * nj:4 * nj] / eps)))

    h = period / substeps
    z = np.array(x, float)
    for _ in range(substeps):
        k1 = rate(z)
        k2 = rate(z + 0.5 * h * k1)
        k3 = rate(z + 0.5 * h * k2)
        k4 = rate(z + h * k3)
        z = z + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    return z


class SlopeScheduledRest:
    """The rest design of the module docstring for one arm and one T_s.

    Args:
        design_at: key → (L, K_x, K_v) at the slopes ``key`` (one per joint).
        A, B, E: the §3 free model; E_d: the disturbance input matrix (n × n_d).
        DmC, DrC: Coulomb torques per joint [N m]; eps: the smoothing velocity ε [rad/s].
        period: T_s [s].
    """

    def __init__(self, design_at: Callable[[tuple], tuple], A, B, E, E_d, DmC, DrC, eps: float,
                 period: float, grid=SLOPE_GRID, substeps: int = PREDICTION_SUBSTEPS):
        self._design_at = design_at
        self.A, self.B, self.E, self.E_d = (np.asarray(M, float) for M in (A, B, E, E_d))
        self.DmC, self.DrC = np.asarray(DmC, float), np.asarray(DrC, float)
        self.eps, self.period, self.grid, self.substeps = float(eps), float(period), tuple(grid), int(substeps)
        self.num_joints = self.DmC.size
        self._designs: dict = {}

    def key(self, x) -> tuple:
        """The grid point of the estimate x (n): one slope per joint, the larger of its two sides."""
        nj = self.num_joints
        s = coulomb_slopes(np.asarray(x)[2 * nj:4 * nj], self.eps)
        return nearest_grid_point(np.maximum(s[:nj], s[nj:]), self.grid)

    def gains(self, key: tuple) -> tuple:
        """(L, K_x, K_v) at ``key`` (designed once)."""
        if key not in self._designs:
            self._designs[key] = self._design_at(key)
        return self._designs[key]

    def predict(self, xa, u) -> np.ndarray:
        """x̂a⁻ = [x(T_s); d̂] from x̂a = [x̂; d̂] and the applied torque u."""
        n = self.A.shape[0]
        xa = np.asarray(xa, float)
        x = friction_law_prediction(self.A, self.B, self.E, self.E_d, self.DmC, self.DrC, self.eps,
                                    self.period, xa[:n], np.asarray(u, float), xa[n:], self.substeps)
        return np.concatenate([x, xa[n:]])

    def grid_keys(self):
        """Every grid point (one slope per joint)."""
        return itertools.product(self.grid, repeat=self.num_joints)
